//! One event stream (`GET /events?select=a,b&filter=x&limit=200`): a task that wakes
//! every [`TICK`](super::limits::TICK) and sends what changed since its last event:
//! the new chart points of the selected plants, the active alarms when they change,
//! and twice a second the summary and the table rows (the plants changed since the last
//! rows sent, oldest change first, at most
//! [`ROWS_PER_EVENT`](super::limits::ROWS_PER_EVENT) a time). A client that stops
//! reading for [`SEND_TIMEOUT`](super::limits::SEND_TIMEOUT) loses its stream.

use std::collections::HashMap;
use std::sync::Arc;
use std::sync::atomic::Ordering::Relaxed;

use bytes::Bytes;
use http_body_util::channel::Sender;
use serde::Serialize;
use tokio_util::sync::CancellationToken;

use super::board::Plants;
use super::limits::{
    KEEPALIVE_TICKS, MAX_ROWS, MAX_SELECTED, ROW_TICKS, ROWS_PER_EVENT, SEND_TIMEOUT, TICK,
};
use super::{Board, Source};
use crate::message::HealthState;

/// What a client asked for (from the query string; anything unreadable is ignored).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Ask {
    /// Plants to chart (at most [`MAX_SELECTED`]).
    pub select: Vec<String>,
    /// Only plants whose name contains this.
    pub filter: Option<String>,
}

impl Ask {
    /// From a query string `a=b&c=d` (percent-decoded; bad escapes kept as they are).
    pub fn from_query(query: Option<&str>) -> Self {
        let mut ask = Ask::default();
        for (key, value) in query
            .unwrap_or("")
            .split('&')
            .filter_map(|kv| kv.split_once('='))
        {
            let value = decode(value);
            match key {
                "select" => {
                    ask.select = value
                        .split(',')
                        .filter(|s| !s.is_empty())
                        .take(MAX_SELECTED)
                        .map(str::to_string)
                        .collect();
                }
                "filter" if !value.is_empty() => ask.filter = Some(value),
                _ => {}
            }
        }
        ask
    }
}

/// Percent-decoding (`+` as a space); an invalid escape or UTF-8 is kept as it is.
pub fn decode(s: &str) -> String {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        match b[i] {
            b'+' => out.push(b' '),
            b'%' if i + 2 < b.len() => {
                let hex = std::str::from_utf8(&b[i + 1..i + 3]).ok();
                match hex.and_then(|h| u8::from_str_radix(h, 16).ok()) {
                    Some(v) => {
                        out.push(v);
                        i += 2;
                    }
                    None => out.push(b'%'),
                }
            }
            c => out.push(c),
        }
        i += 1;
    }
    String::from_utf8(out).unwrap_or_else(|e| String::from_utf8_lossy(e.as_bytes()).into_owned())
}

#[derive(Serialize)]
struct Hello<'a> {
    id: &'a str,
    workers: usize,
    select: &'a [String],
    filter: Option<&'a str>,
    max_rows: usize,
    chart_points: usize,
    consistency_threshold: Option<f64>,
}

#[derive(Serialize, Default)]
struct Summary {
    plants: usize,
    by_state: HashMap<&'static str, usize>,
    alarms: usize,
    uptime_s: f64,
    dropped: u64,
}

#[derive(Serialize)]
struct Row<'a> {
    plant: &'a str,
    served_by: Option<&'a str>,
    k: u64,
    state: &'static str,
    delta: Option<f64>,
    stderr: Option<f64>,
    delta_ann: Option<f64>,
    direction: Option<&'a str>,
    isolated: Option<&'a str>,
    consistency: Option<f64>,
    score: Option<f64>,
    alarm_id: Option<u64>,
    rate_hz: Option<f64>,
    received: Option<u64>,
    processed: Option<u64>,
    rejected: Option<u64>,
}

#[derive(Serialize)]
struct AlarmRow<'a> {
    plant: &'a str,
    id: Option<u64>,
    k: u64,
    to: Option<&'static str>,
    direction: Option<&'a str>,
    isolated: Option<&'a str>,
    delta: Option<f64>,
    stderr: Option<f64>,
}

#[derive(Serialize)]
struct Points {
    plant: String,
    k: Vec<u64>,
    delta: Vec<Option<f32>>,
    stderr: Vec<Option<f32>>,
    ratio: Vec<Option<f32>>,
}

#[derive(Serialize, Default)]
struct Tick<'a> {
    /// With the rows' turn only (a pass over every plant).
    #[serde(skip_serializing_if = "Option::is_none")]
    summary: Option<Summary>,
    #[serde(skip_serializing_if = "Option::is_none")]
    rows: Option<Vec<Row<'a>>>,
    /// More changed rows wait for the next events.
    more_rows: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    alarms: Option<Vec<AlarmRow<'a>>>,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    points: Vec<Points>,
}

fn state_str(s: Option<HealthState>) -> &'static str {
    s.map_or("none", HealthState::as_str)
}

fn finite(v: f32) -> Option<f32> {
    v.is_finite().then_some(v)
}

/// An SSE frame `event: <name>` with one line of JSON data.
fn frame(name: &str, data: &str) -> Bytes {
    Bytes::from(format!("event: {name}\ndata: {data}\n\n"))
}

/// The stream's task: until the client goes, the diagnoser stops or `tx` fails.
pub async fn run(
    mut tx: Sender<Bytes>,
    board: Arc<Board>,
    source: Arc<dyn Source>,
    ask: Ask,
    cancel: CancellationToken,
) {
    board.clients.fetch_add(1, Relaxed);
    let svc = source.service();
    let hello = Hello {
        id: &svc.id,
        workers: svc.workers,
        select: &ask.select,
        filter: ask.filter.as_deref(),
        max_rows: MAX_ROWS,
        chart_points: super::CHART_POINTS,
        consistency_threshold: svc.consistency_threshold,
    };
    let mut ok = match serde_json::to_string(&hello) {
        Ok(h) => tx.send_data(frame("hello", &h)).await.is_ok(),
        Err(_) => false,
    };
    let mut interval = tokio::time::interval(TICK);
    interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let (mut row_seq, mut alarm_seq) = (0u64, u64::MAX);
    let mut sent_k: HashMap<String, u64> = HashMap::new();
    let mut tick = 0u64;
    let mut idle = 0u64;
    while ok {
        tokio::select! {
            _ = cancel.cancelled() => break,
            _ = interval.tick() => {}
        }
        let rows_due = tick.is_multiple_of(ROW_TICKS);
        tick += 1;
        let event = build(
            &board,
            source.as_ref(),
            &ask,
            rows_due,
            &mut row_seq,
            &mut alarm_seq,
            &mut sent_k,
        );
        let bytes = match event {
            Some(json) => {
                idle = 0;
                frame("tick", &json)
            }
            None => {
                idle += 1;
                if !idle.is_multiple_of(KEEPALIVE_TICKS) {
                    continue;
                }
                Bytes::from_static(b": keep-alive\n\n")
            }
        };
        // A client that stopped reading (its socket full) loses its stream.
        ok = matches!(
            tokio::time::timeout(SEND_TIMEOUT, tx.send_data(bytes)).await,
            Ok(Ok(()))
        );
    }
    board.clients.fetch_sub(1, Relaxed);
}

/// One event's JSON, or `None` when nothing changed.
fn build(
    board: &Board,
    source: &dyn Source,
    ask: &Ask,
    rows_due: bool,
    row_seq: &mut u64,
    alarm_seq: &mut u64,
    sent_k: &mut HashMap<String, u64>,
) -> Option<String> {
    let plants = board.lock();
    let mut t = Tick::default();
    let mut changed = false;
    if rows_due {
        let (summary, due) = summary_and_due(&plants, board, source, ask, *row_seq);
        t.summary = Some(summary);
        match rows(&plants, source, due, row_seq) {
            Some((rows, more)) => {
                (t.rows, t.more_rows, changed) = (Some(rows), more, true);
            }
            // Only plants outside the filter changed.
            None => *row_seq = plants.seq,
        }
    }
    if plants.alarm_seq != *alarm_seq {
        *alarm_seq = plants.alarm_seq;
        t.alarms = Some(alarm_rows(&plants));
        changed = true;
    }
    t.points = new_points(&plants, ask, sent_k);
    changed |= !t.points.is_empty();
    // The summary goes out on the rows' turn even when no row changed (twice a second).
    if !changed && !rows_due {
        return None;
    }
    serde_json::to_string(&t).ok()
}

/// One pass over every plant, on the rows' turn: the summary, and the plants the
/// client wants that changed since `row_seq` (with their change's seq).
fn summary_and_due<'a>(
    plants: &'a Plants,
    board: &Board,
    source: &dyn Source,
    ask: &Ask,
    row_seq: u64,
) -> (Summary, Vec<(u64, &'a str)>) {
    let mut due = Vec::new();
    let mut by_state: HashMap<&'static str, usize> = HashMap::new();
    let mut alarms = 0;
    for (name, v) in &plants.by_name {
        *by_state.entry(state_str(v.latest.state)).or_default() += 1;
        alarms += usize::from(v.alarm.is_some());
        let wanted = ask.filter.as_deref().is_none_or(|f| name.contains(f));
        if v.seq > row_seq && wanted {
            due.push((v.seq, &**name));
        }
    }
    let summary = Summary {
        plants: plants.by_name.len(),
        by_state,
        alarms,
        uptime_s: source.uptime_s(),
        dropped: board.dropped.load(Relaxed),
    };
    (summary, due)
}

/// The rows of the `due` plants, oldest change first, at most [`ROWS_PER_EVENT`], and
/// whether more wait; `row_seq` moves to the last one sent. `None` when none is due.
fn rows<'a>(
    plants: &'a Plants,
    source: &dyn Source,
    mut due: Vec<(u64, &'a str)>,
    row_seq: &mut u64,
) -> Option<(Vec<Row<'a>>, bool)> {
    if due.is_empty() {
        return None;
    }
    due.sort_unstable();
    let more = due.len() > ROWS_PER_EVENT;
    due.truncate(ROWS_PER_EVENT);
    if let Some(&(last, _)) = due.last() {
        *row_seq = if more { last } else { plants.seq };
    }
    let rows = due
        .iter()
        .filter_map(|&(_, name)| {
            let v = plants.by_name.get(name)?;
            let c = source.plant(name);
            Some(Row {
                plant: name,
                served_by: v.latest.diagnoser.as_deref(),
                k: v.latest.k,
                state: state_str(v.latest.state),
                delta: v.latest.delta,
                stderr: v.latest.stderr,
                delta_ann: v.latest.delta_ann,
                direction: v.latest.direction.as_deref(),
                isolated: v.latest.isolated.as_deref(),
                consistency: v.latest.consistency,
                score: v.latest.score,
                alarm_id: v.alarm.as_ref().and_then(|a| a.id),
                rate_hz: c.as_ref().map(|c| c.counts.rate_hz),
                received: c.as_ref().map(|c| c.counts.received),
                processed: c.as_ref().map(|c| c.counts.processed),
                rejected: c.as_ref().map(|c| c.counts.rejected_total()),
            })
        })
        .collect();
    Some((rows, more))
}

/// The active alarms, by plant name.
fn alarm_rows(plants: &Plants) -> Vec<AlarmRow<'_>> {
    let mut list: Vec<AlarmRow<'_>> = plants
        .by_name
        .iter()
        .filter_map(|(name, v)| {
            let a = v.alarm.as_ref()?;
            Some(AlarmRow {
                plant: name,
                id: a.id,
                k: a.k,
                to: a.to.map(HealthState::as_str),
                direction: a.direction.as_deref(),
                isolated: a.isolated.as_deref(),
                delta: a.delta_model,
                stderr: a.delta_model_stderr,
            })
        })
        .collect();
    list.sort_by(|a, b| a.plant.cmp(b.plant));
    list
}

/// The chart points of the selected plants not sent yet (`sent_k`: the last k sent).
fn new_points(plants: &Plants, ask: &Ask, sent_k: &mut HashMap<String, u64>) -> Vec<Points> {
    let mut out = Vec::new();
    for name in &ask.select {
        let Some(v) = plants.by_name.get(name.as_str()) else {
            continue;
        };
        let from = sent_k.get(name).copied();
        let new: Vec<_> = v
            .ring
            .iter()
            .filter(|p| from.is_none_or(|k| p.k > k))
            .collect();
        if let Some(last) = new.last() {
            sent_k.insert(name.clone(), last.k);
            out.push(Points {
                plant: name.clone(),
                k: new.iter().map(|p| p.k).collect(),
                delta: new.iter().map(|p| finite(p.delta)).collect(),
                stderr: new.iter().map(|p| finite(p.stderr)).collect(),
                ratio: new.iter().map(|p| finite(p.ratio)).collect(),
            });
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::message::PlantCounters;
    use crate::service::http::ServiceNumbers;

    struct NoCounters;

    impl Source for NoCounters {
        fn plant(&self, _: &str) -> Option<PlantCounters> {
            None
        }
        fn plants(&self) -> Vec<(Arc<str>, PlantCounters)> {
            Vec::new()
        }
        fn service(&self) -> ServiceNumbers {
            ServiceNumbers::default()
        }
    }

    fn estimate(k: u64) -> String {
        format!(r#"{{"k":{k},"state":"healthy","delta_model":0.1,"consistency":0.01}}"#)
    }

    /// The rows the first event of a new stream asking `ask` sends.
    fn first_rows(board: &Board, ask: &Ask) -> serde_json::Value {
        let (mut row_seq, mut alarm_seq) = (0, u64::MAX);
        let json = build(
            board,
            &NoCounters,
            ask,
            true,
            &mut row_seq,
            &mut alarm_seq,
            &mut HashMap::new(),
        )
        .unwrap();
        let v: serde_json::Value = serde_json::from_str(&json).unwrap();
        v["rows"].clone()
    }

    /// Every row of the board (no selection, no filter).
    fn all_rows(board: &Board) -> serde_json::Value {
        let ask = Ask {
            select: Vec::new(),
            filter: None,
        };
        first_rows(board, &ask)
    }

    #[test]
    fn a_row_says_which_diagnoser_serves_its_plant() {
        // In a fleet the board shows every member's plants: each row names the member
        // that made its latest Estimate (null where the Estimate did not say).
        let board = Board::new("fdi", 100);
        let t0 = std::time::Instant::now();
        let by_d2 = r#"{"k":5,"state":"healthy","diagnoser":"d2"}"#;
        assert!(board.feed_one("a", by_d2, t0));
        assert!(board.feed_one("b", &estimate(3), t0));
        let served: HashMap<String, serde_json::Value> = all_rows(&board)
            .as_array()
            .unwrap()
            .iter()
            .map(|r| {
                (
                    r["plant"].as_str().unwrap().to_string(),
                    r["served_by"].clone(),
                )
            })
            .collect();
        assert_eq!(served["a"], "d2");
        assert!(served["b"].is_null(), "{served:?}");
    }

    #[test]
    fn rows_in_turns_and_points_once() {
        let board = Board::new("fdi", 10_000);
        let n = ROWS_PER_EVENT + 100;
        let t0 = std::time::Instant::now();
        for i in 0..n {
            board.feed_one(&format!("p{i:04}"), &estimate(1), t0);
        }
        let ask = Ask {
            select: vec!["p0007".into()],
            filter: None,
        };
        let (mut row_seq, mut alarm_seq, mut sent) = (0, u64::MAX, HashMap::new());
        let mut event = |rows_due| {
            let json = build(
                &board,
                &NoCounters,
                &ask,
                rows_due,
                &mut row_seq,
                &mut alarm_seq,
                &mut sent,
            );
            json.map(|j| serde_json::from_str::<serde_json::Value>(&j).unwrap())
        };
        let first = event(true).unwrap();
        assert_eq!(first["rows"].as_array().unwrap().len(), ROWS_PER_EVENT);
        assert_eq!(first["more_rows"], true);
        assert_eq!(first["summary"]["plants"], n);
        assert_eq!(first["points"][0]["k"], serde_json::json!([1]));
        assert!(first["alarms"].as_array().unwrap().is_empty());
        let second = event(true).unwrap();
        assert_eq!(second["rows"].as_array().unwrap().len(), 100, "the rest");
        assert!(second.get("points").is_none(), "points go once");
        assert!(
            second.get("alarms").is_none(),
            "alarms only when they change"
        );
        assert!(event(false).is_none(), "nothing changed");
        // One plant changes: its row (next turn) and, being selected, its new point.
        board.feed_one(
            "p0007",
            &estimate(2),
            t0 + super::super::board::POINT_SPACING,
        );
        let points = event(false).unwrap();
        assert!(points.get("rows").is_none() && points.get("summary").is_none());
        assert_eq!(points["points"][0]["k"], serde_json::json!([2]));
        let rows = event(true).unwrap();
        let rows = rows["rows"].as_array().unwrap();
        assert_eq!(rows.len(), 1);
        assert_eq!(
            (rows[0]["plant"].as_str(), rows[0]["k"].as_u64()),
            (Some("p0007"), Some(2))
        );
        // A filter: only its plants.
        let ask = Ask {
            select: Vec::new(),
            filter: Some("p01".into()),
        };
        let rows = first_rows(&board, &ask);
        let rows = rows.as_array().unwrap();
        assert_eq!(rows.len(), 100, "p0100..p0199");
        assert!(
            rows.iter()
                .all(|r| r["plant"].as_str().unwrap().contains("p01"))
        );
    }

    #[test]
    fn queries() {
        assert_eq!(decode("a%20b+c"), "a b c");
        assert_eq!(decode("%"), "%");
        assert_eq!(decode("%z1"), "%z1");
        assert_eq!(decode("%4"), "%4");
        assert_eq!(decode("%ff"), "\u{fffd}");
        let a = Ask::from_query(Some("select=p1,p2,,&filter=p%31&junk&x=y"));
        assert_eq!(a.select, ["p1", "p2"]);
        assert_eq!(a.filter.as_deref(), Some("p1"));
        let many = (0..50)
            .map(|i| format!("p{i}"))
            .collect::<Vec<_>>()
            .join(",");
        let a = Ask::from_query(Some(&format!("select={many}")));
        assert_eq!(a.select.len(), MAX_SELECTED);
        assert_eq!(Ask::from_query(None), Ask::default());
    }
}
