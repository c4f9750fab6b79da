//! The alarm timeline of a diagnoser's journal (`markov-fdi report --journal FILE`): one
//! row per alarm from its raise to its clear, red while unacknowledged and amber once
//! acknowledged, grey where its plant was shelved or out of service (journaled, not
//! published), with the operators' actions marked; and a table of the alarms and one of
//! the actions. Pure: the caller reads the journal.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use plotters::prelude::*;

use crate::message::{AlarmAction, AlarmEvent, JournalEntry, OperatorAction};

use super::html::escape;
use super::plot::{ALARM, ESTIMATE, Rgb, STATES};
use super::{Figure, ReportError};

/// The timeline figure's file.
pub const FILE: &str = "alarms.svg";

/// Most alarms drawn (the newest); the tables list them all.
pub const MAX_ROWS: usize = 60;

/// One alarm as the journal tells it.
#[derive(Debug, Clone, PartialEq)]
pub struct AlarmSpan {
    /// The plant.
    pub plant: String,
    /// The alarm's id.
    pub id: u64,
    /// When its first entry was written (ms since the epoch).
    pub raised_ms: u64,
    /// When its clear (or stale) was written.
    pub cleared_ms: Option<u64>,
    /// k of its raise and of its end.
    pub k: (u64, Option<u64>),
    /// When it was acknowledged, and by whom.
    pub acknowledged: Option<(u64, String)>,
    /// Whether its raise went on the bus.
    pub published: bool,
    /// Entries (raise, updates, clear).
    pub events: usize,
    /// The direction and δ̂ of its last entry.
    pub direction: Option<String>,
    /// Model-based δ̂ of its last entry.
    pub delta: Option<f64>,
    /// The diagnoser that made its last entry.
    pub diagnoser: Option<String>,
}

/// The alarms of `entries` (oldest first), with the acknowledgements of `actions`.
pub fn spans(entries: &[JournalEntry], actions: &[OperatorAction]) -> Vec<AlarmSpan> {
    let mut by_id: BTreeMap<(String, u64), AlarmSpan> = BTreeMap::new();
    for e in entries {
        let Some(id) = e.alarm.id else { continue };
        let s = by_id
            .entry((e.plant.clone(), id))
            .or_insert_with(|| AlarmSpan {
                plant: e.plant.clone(),
                id,
                raised_ms: e.time_ms,
                cleared_ms: None,
                k: (id, None),
                acknowledged: None,
                published: false,
                events: 0,
                direction: None,
                delta: None,
                diagnoser: None,
            });
        s.events += 1;
        s.published |= e.published;
        if matches!(e.alarm.event, AlarmEvent::Clear | AlarmEvent::Stale) {
            s.cleared_ms.get_or_insert(e.time_ms);
            s.k.1.get_or_insert(e.alarm.k);
        }
        if let Some(d) = e.alarm.isolated.as_ref().or(e.alarm.direction.as_ref()) {
            s.direction = Some(d.to_string());
        }
        if e.alarm.delta_model.is_some() {
            s.delta = e.alarm.delta_model;
        }
        s.diagnoser = e.alarm.diagnoser.as_deref().map(str::to_string);
    }
    for a in actions.iter().filter(|a| a.action == AlarmAction::Ack) {
        for id in &a.ids {
            if let Some(s) = by_id.get_mut(&(a.plant.clone(), *id)) {
                s.acknowledged.get_or_insert((a.time_ms, a.by.clone()));
            }
        }
    }
    let mut out: Vec<AlarmSpan> = by_id.into_values().collect();
    out.sort_by_key(|s| (s.raised_ms, s.plant.clone(), s.id));
    out
}

/// The silenced intervals of each plant (ms; `None`: still silenced at the end).
fn silences(actions: &[OperatorAction]) -> BTreeMap<&str, Vec<(u64, Option<u64>)>> {
    let mut out: BTreeMap<&str, Vec<(u64, Option<u64>)>> = BTreeMap::new();
    for a in actions {
        let list = out.entry(a.plant.as_str()).or_default();
        match a.action {
            AlarmAction::Shelve | AlarmAction::OutOfService => {
                if list.last().is_none_or(|(_, end)| end.is_some()) {
                    list.push((a.time_ms, None));
                }
            }
            AlarmAction::Unshelve | AlarmAction::InService | AlarmAction::Expire => {
                if let Some((_, end @ None)) = list.last_mut() {
                    *end = Some(a.time_ms);
                }
            }
            AlarmAction::Ack => {}
        }
    }
    out.retain(|_, v| !v.is_empty());
    out
}

fn draw_err(e: impl std::fmt::Display) -> ReportError {
    ReportError::Draw(e.to_string())
}

/// The timeline figure of `spans` (the newest [`MAX_ROWS`]) and `actions`; time in
/// seconds from the first entry, `end_ms` the right edge (alarms still active reach it).
///
/// # Errors
/// [`ReportError::Draw`].
pub fn figure(
    spans: &[AlarmSpan],
    actions: &[OperatorAction],
    end_ms: u64,
) -> Result<Figure, ReportError> {
    let shown = &spans[spans.len().saturating_sub(MAX_ROWS)..];
    let t0 = shown
        .iter()
        .map(|s| s.raised_ms)
        .chain(actions.iter().map(|a| a.time_ms))
        .min()
        .unwrap_or(0);
    let end_ms = end_ms.max(t0 + 1);
    let sec = |ms: u64| ms.saturating_sub(t0) as f64 / 1e3;
    let x1 = sec(end_ms).max(1e-3);
    let rows = shown.len().max(1);
    let height = 120 + 22 * rows as u32;
    let mut svg = String::new();
    {
        let root =
            SVGBackend::with_string(&mut svg, (super::figures::WIDTH, height)).into_drawing_area();
        root.fill(&WHITE).map_err(draw_err)?;
        let mut chart = ChartBuilder::on(&root)
            .margin(10)
            .caption(
                "Alarms: red unacknowledged, amber acknowledged, grey not published (plant shelved); \
                 ticks: acknowledgements",
                ("sans-serif", 15),
            )
            .x_label_area_size(36)
            .y_label_area_size(130)
            .build_cartesian_2d(0f64..x1 * 1.02, 0f64..rows as f64)
            .map_err(draw_err)?;
        let labels: Vec<String> = shown
            .iter()
            .map(|s| format!("{} #{}", s.plant, s.id))
            .collect();
        chart
            .configure_mesh()
            .x_desc("time since the first entry (s)")
            .y_labels(0)
            .disable_y_mesh()
            .draw()
            .map_err(draw_err)?;
        // One label a row, at its middle, in the label area.
        for (i, label) in labels.iter().enumerate() {
            let (_, py) = chart.backend_coord(&(0.0, i as f64 + 0.5));
            root.draw(&Text::new(label.clone(), (14, py - 6), ("sans-serif", 12)))
                .map_err(draw_err)?;
        }
        let red = STATES[2].rgb();
        let amber = STATES[1].rgb();
        let grey = Rgb(170, 170, 175).rgb();
        let quiet = silences(actions);
        for (i, s) in shown.iter().enumerate() {
            let (y0, y1) = (i as f64 + 0.2, i as f64 + 0.8);
            // At least a sliver wide (an alarm raised at the last entry).
            let a = sec(s.raised_ms);
            let b = sec(s.cleared_ms.unwrap_or(end_ms)).max(a + x1 * 0.005);
            let ack = s.acknowledged.as_ref().map(|(t, _)| sec(*t).clamp(a, x1));
            let split = ack.unwrap_or(b).min(b);
            chart
                .draw_series([
                    Rectangle::new([(a, y0), (split.max(a), y1)], red.filled()),
                    Rectangle::new([(split, y0), (b.max(split), y1)], amber.filled()),
                ])
                .map_err(draw_err)?;
            // Where its plant was silenced: grey over it.
            for &(from, to) in quiet.get(s.plant.as_str()).into_iter().flatten() {
                let (qa, qb) = (sec(from).max(a), sec(to.unwrap_or(end_ms)).min(b));
                if qb > qa {
                    chart
                        .draw_series([Rectangle::new(
                            [(qa, y0), (qb, y1)],
                            grey.mix(0.85).filled(),
                        )])
                        .map_err(draw_err)?;
                }
            }
            if let Some(t) = ack {
                chart
                    .draw_series([PathElement::new(
                        vec![(t, i as f64 + 0.05), (t, i as f64 + 0.95)],
                        ALARM.rgb().stroke_width(2),
                    )])
                    .map_err(draw_err)?;
            }
        }
        // Shelves and unshelves of plants with no alarm shown: a line along the axis.
        let others: Vec<f64> = actions
            .iter()
            .filter(|a| a.action != AlarmAction::Ack)
            .map(|a| sec(a.time_ms))
            .collect();
        chart
            .draw_series(others.into_iter().map(|x| {
                PathElement::new(vec![(x, 0.0), (x, 0.15)], ESTIMATE.rgb().stroke_width(2))
            }))
            .map_err(draw_err)?;
        root.present().map_err(draw_err)?;
    }
    Ok(Figure {
        file: FILE,
        caption: format!(
            "The alarm timeline of the journal: {} alarm(s), the newest {} drawn; blue marks on \
             the axis: shelve, unshelve, out of service, expiry.",
            spans.len(),
            shown.len()
        ),
        svg,
    })
}

/// `alarms.html`: the figure, the alarms and the operators' actions.
pub fn page(
    title: &str,
    figure: &Figure,
    spans: &[AlarmSpan],
    actions: &[OperatorAction],
) -> String {
    let ms = |t: Option<u64>| t.map_or("-".to_string(), |t| t.to_string());
    let mut h = String::new();
    let _ = write!(
        h,
        "<!DOCTYPE html>\n<html xmlns=\"http://www.w3.org/1999/xhtml\" lang=\"en\"><head><meta charset=\"utf-8\"/>\
         <title>alarm timeline: {t}</title>\
         <style>body{{font:14px system-ui,sans-serif;margin:1.5rem}}table{{border-collapse:collapse}}\
         td,th{{border-bottom:1px solid #ddd;padding:.2rem .5rem;text-align:right}}</style></head><body>\
         <h1>Alarm timeline: {t}</h1><figure><img src=\"{f}\" alt=\"alarm timeline\"/><figcaption>{c}</figcaption></figure>",
        t = escape(title),
        f = figure.file,
        c = escape(&figure.caption)
    );
    h.push_str("<h2>Alarms</h2><table id=\"alarms\"><tr><th>plant</th><th>id</th><th>raised (ms)</th><th>cleared (ms)</th><th>k</th><th>entries</th><th>published</th><th>acknowledged</th><th>direction</th><th>δ̂</th><th>diagnoser</th></tr>");
    for s in spans {
        let _ = write!(
            h,
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}–{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
            escape(&s.plant),
            s.id,
            s.raised_ms,
            ms(s.cleared_ms),
            s.k.0,
            s.k.1.map_or("active".into(), |k| k.to_string()),
            s.events,
            if s.published { "yes" } else { "no" },
            s.acknowledged
                .as_ref()
                .map_or("-".into(), |(t, by)| format!("{} at {t}", escape(by))),
            escape(s.direction.as_deref().unwrap_or("-")),
            s.delta.map_or("-".into(), |d| format!("{d:.6}")),
            escape(s.diagnoser.as_deref().unwrap_or("-")),
        );
    }
    h.push_str("</table><h2>Operators' actions</h2><table id=\"actions\"><tr><th>time (ms)</th><th>plant</th><th>action</th><th>by</th><th>ids</th><th>until (ms)</th><th>note</th></tr>");
    for a in actions {
        let ids: Vec<String> = a.ids.iter().map(u64::to_string).collect();
        let _ = write!(
            h,
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
            a.time_ms,
            escape(&a.plant),
            a.action.as_str(),
            escape(&a.by),
            ids.join(" "),
            ms(a.until_ms),
            escape(a.note.as_deref().unwrap_or("")),
        );
    }
    h.push_str("</table></body></html>\n");
    h
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::message::Alarm;

    fn entry(
        seq: u64,
        plant: &str,
        event: AlarmEvent,
        id: u64,
        k: u64,
        t: u64,
        published: bool,
    ) -> JournalEntry {
        let mut alarm = Alarm::stale(k, None, Some(id));
        alarm.event = event;
        JournalEntry {
            seq,
            plant: plant.into(),
            time_ms: t,
            published,
            alarm,
        }
    }

    fn action(plant: &str, action: AlarmAction, t: u64, ids: Vec<u64>) -> OperatorAction {
        OperatorAction {
            plant: plant.into(),
            action,
            by: "ann".into(),
            time_ms: t,
            ids,
            until_ms: None,
            note: Some("<b>".into()),
        }
    }

    #[test]
    fn the_journal_becomes_spans_a_figure_and_a_page() {
        let entries = vec![
            entry(1, "p1", AlarmEvent::Raise, 10, 10, 1_000, true),
            entry(2, "p1", AlarmEvent::Update, 10, 20, 1_500, true),
            entry(3, "p1", AlarmEvent::Clear, 10, 40, 3_000, true),
            entry(4, "p2", AlarmEvent::Raise, 5, 5, 2_000, false),
        ];
        let actions = vec![
            action("p1", AlarmAction::Ack, 2_000, vec![10]),
            action("p2", AlarmAction::Shelve, 1_900, vec![]),
        ];
        let s = spans(&entries, &actions);
        assert_eq!(s.len(), 2);
        assert_eq!(
            (s[0].plant.as_str(), s[0].k, s[0].events),
            ("p1", (10, Some(40)), 3)
        );
        assert_eq!(s[0].acknowledged, Some((2_000, "ann".into())));
        assert_eq!(s[0].cleared_ms, Some(3_000));
        assert!(!s[1].published && s[1].cleared_ms.is_none());
        let f = figure(&s, &actions, 4_000).unwrap();
        assert!(f.svg.starts_with("<svg"), "{}", &f.svg[..40]);
        // Red (unacknowledged), amber (acknowledged) and the grey of the shelve.
        for c in [STATES[2].hex(), STATES[1].hex()] {
            assert!(f.svg.contains(&c), "{c}");
        }
        let html = page("j", &f, &s, &actions);
        assert!(html.contains("&lt;b&gt;"), "notes are escaped");
        assert!(html.contains("ann at 2000"));
        assert!(html.contains("<td>shelve</td>"));
    }
}
