//! `markov-fdi watch`: live estimates and alarms of one plant or of all, through the
//! library's client ([`markov_fdi::service::client`]), printed a line per plant at most
//! every `--every-s` and optionally recorded as JSON lines. With `--since`, the alarms
//! the diagnosers' journals hold from then come first, then the live ones, without a
//! gap or a repeat at the seam ([`AlarmSeam`]).

use std::collections::{BTreeMap, HashMap};
use std::io::Write;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Args;
use tokio_util::sync::CancellationToken;

use markov_fdi::message::{Estimate, JournalEntry};
use markov_fdi::service::client::{AlarmSeam, Client, Event};
use markov_fdi::service::keys::PlantKeys;
use markov_fdi::service::session;
use markov_fdi::service::shutdown::cancel_on_signal;

use super::net::runtime;
use super::zargs::ZenohArgs;

/// Arguments of `watch`.
#[derive(Debug, Args)]
pub struct WatchArgs {
    /// Plant to watch (default: all).
    #[arg(long, default_value = "*", value_parser = plant_or_all)]
    plant: String,
    /// Also write every estimate and alarm as JSON lines to this file, and each change
    /// of a simulated plant's truth (the δ in force), for `markov-fdi report`.
    #[arg(long)]
    record: Option<PathBuf>,
    /// Stop after this many estimates.
    #[arg(long)]
    count: Option<u64>,
    /// Stop after this long.
    #[arg(long)]
    duration_ms: Option<u64>,
    /// First replay the alarms journaled since then (`30s`, `10m`, `2h`, `1d` ago, or
    /// ms since the Unix epoch), from every diagnoser that keeps a journal (those it
    /// published: not those of a shelved plant).
    #[arg(long, value_parser = since_ms)]
    since: Option<u64>,
    /// Seconds between live lines per plant.
    #[arg(long, default_value = "0.5", value_parser = super::args::seconds)]
    every_s: Duration,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

/// `--since`: a time ago (`<n>s`, `m`, `h`, `d`) or ms since the Unix epoch, as ms since
/// the epoch.
fn since_ms(s: &str) -> Result<u64, String> {
    let s = s.trim();
    if let Ok(ms) = s.parse::<u64>() {
        return Ok(ms);
    }
    let ago = super::args::span(s).map_err(|_| {
        format!("'{s}': give a time ago (30s, 10m, 2h, 1d) or ms since the Unix epoch")
    })?;
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64);
    Ok(now.saturating_sub(ago.as_millis() as u64))
}

/// The journal's entries that went on the bus (not those a shelve kept off it), in
/// their order.
fn on_the_bus(history: Vec<JournalEntry>) -> impl Iterator<Item = JournalEntry> {
    history.into_iter().filter(|e| e.published)
}

/// `*` (every plant) or a plant name.
fn plant_or_all(s: &str) -> Result<String, String> {
    if s == "*" {
        Ok(s.to_string())
    } else {
        super::args::name(s).map(|n| n.to_string())
    }
}

/// Run `watch`.
pub fn watch(args: &WatchArgs) -> anyhow::Result<()> {
    let record = match &args.record {
        Some(p) => Some(std::io::BufWriter::new(
            std::fs::File::create(p).with_context(|| format!("cannot create {}", p.display()))?,
        )),
        None => None,
    };
    let mut watcher = Watcher {
        record,
        last_truth: HashMap::new(),
        last_line: HashMap::new(),
        every: args.every_s,
        seen: 0,
        count: args.count,
        seam: None,
    };
    runtime()?.block_on(async {
        let session = session::open(&args.zenoh.session_options()).await?;
        let client = Client::new(session.clone(), &args.zenoh.prefix)?;
        let mut watch = if watcher.record.is_some() {
            client.watch_with_truth(&args.plant).await?
        } else {
            client.watch(&args.plant).await?
        };
        // Subscribed first: what the history misses, the subscription has.
        if let Some(since) = args.since {
            let mut seam = AlarmSeam::default();
            let history = client
                .alarm_history(&args.plant, since, Duration::from_secs(2))
                .await?;
            let mut stdout = std::io::stdout();
            // What the bus carried: not the alarms a shelve kept off it (their plant's
            // silence was the point; the page and `report --journal` show them).
            for entry in on_the_bus(history) {
                seam.replayed(&entry.plant, &entry.alarm);
                let key = PlantKeys::new(&args.zenoh.prefix, &entry.plant).alarm();
                watcher.alarm(&key, &entry.alarm, &mut stdout)?;
            }
            watcher.seam = Some(seam);
        }
        let cancel = CancellationToken::new();
        cancel_on_signal(&cancel);
        let deadline = args
            .duration_ms
            .map(|ms| tokio::time::Instant::now() + Duration::from_millis(ms));
        let mut stdout = std::io::stdout();
        loop {
            let sleep = async {
                match deadline {
                    Some(d) => tokio::time::sleep_until(d).await,
                    None => std::future::pending().await,
                }
            };
            let event = tokio::select! {
                _ = cancel.cancelled() => break,
                _ = sleep => break,
                e = watch.next() => match e {
                    Some(e) => e,
                    None => break,
                },
            };
            if watcher.take(event, &mut stdout)? {
                break;
            }
        }
        if let Some(r) = watcher.record.as_mut() {
            r.flush()?;
        }
        let _ = session.close().await;
        Ok(())
    })
}

/// What `watch` does with the events: live lines, and the record file.
struct Watcher {
    /// `--record`.
    record: Option<std::io::BufWriter<std::fs::File>>,
    /// The last truth recorded per plant: a truth comes with every sample, a line is
    /// written when it changes (the report takes a truth as in force until the next).
    last_truth: HashMap<String, BTreeMap<String, f64>>,
    /// When each plant's last live line was printed.
    last_line: HashMap<String, Instant>,
    /// `--every-s`.
    every: Duration,
    /// Estimates seen.
    seen: u64,
    /// `--count`.
    count: Option<u64>,
    /// `--since`: the history's alarms, not to be shown again live.
    seam: Option<AlarmSeam>,
}

impl Watcher {
    /// Print and record one alarm.
    fn alarm(
        &mut self,
        key: &str,
        alarm: &markov_fdi::message::Alarm,
        stdout: &mut impl Write,
    ) -> anyhow::Result<()> {
        let text = serde_json::to_string(alarm)?;
        writeln!(stdout, "ALARM {key} {text}")?;
        if let Some(r) = self.record.as_mut() {
            writeln!(
                r,
                "{{\"key\":{},\"alarm\":{text}}}",
                serde_json::to_string(key)?
            )?;
        }
        Ok(())
    }

    /// Print and record one event; `true` once `--count` estimates have been seen.
    fn take(&mut self, event: Event, stdout: &mut impl Write) -> anyhow::Result<bool> {
        match event {
            Event::Alarm { plant, key, alarm } => {
                if self.seam.as_mut().is_none_or(|s| s.is_new(&plant, &alarm)) {
                    self.alarm(&key, &alarm, stdout)?;
                }
            }
            Event::Truth { plant, key, truth } => {
                if let Some(r) = self.record.as_mut()
                    && self.last_truth.get(&plant) != Some(&truth.deltas)
                {
                    writeln!(
                        r,
                        "{{\"key\":{},\"truth\":{}}}",
                        serde_json::to_string(&key)?,
                        serde_json::to_string(&truth)?
                    )?;
                    self.last_truth.insert(plant, truth.deltas);
                }
            }
            Event::Unreadable { key, reason } => {
                tracing::warn!(%key, %reason, "unreadable message");
                eprintln!("watch: unreadable message on {key}: {reason}");
            }
            // A batch of samples is answered with an array of estimates: one
            // recorded line and one count per estimate either way.
            Event::Estimates {
                plant,
                key,
                estimates,
            } => {
                for e in &estimates {
                    self.seen += 1;
                    if let Some(r) = self.record.as_mut() {
                        writeln!(
                            r,
                            "{{\"key\":{},\"estimate\":{}}}",
                            serde_json::to_string(&key)?,
                            serde_json::to_string(e)?
                        )?;
                    }
                    if self
                        .last_line
                        .get(&plant)
                        .is_none_or(|t| t.elapsed() >= self.every)
                    {
                        self.last_line.insert(plant.clone(), Instant::now());
                        writeln!(stdout, "{}", live_line(&plant, e))?;
                    }
                    if self.count.is_some_and(|n| self.seen >= n) {
                        return Ok(true);
                    }
                }
            }
        }
        Ok(false)
    }
}

/// One live line of `watch`.
fn live_line(plant: &str, e: &Estimate) -> String {
    let signed = |x: Option<f64>| x.map_or("-".to_string(), |x| format!("{x:+.4}"));
    let small = |x: Option<f64>| x.map_or("-".to_string(), |x| format!("{x:.1e}"));
    format!(
        "{plant:<12} k={:<8} {:<9} dir={:<8} delta_model={} ±{} delta_ann={} cons={}",
        e.k,
        e.state.map_or("-", |s| s.as_str()),
        e.direction.as_deref().unwrap_or("-"),
        signed(e.delta_model),
        small(e.delta_model_stderr),
        signed(e.delta_ann),
        small(e.consistency),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use markov_fdi::message::{Alarm, AlarmEvent};

    #[test]
    fn the_replay_leaves_out_what_a_shelve_kept_off_the_bus() {
        let entry = |seq: u64, published: bool| {
            let mut alarm = Alarm::stale(seq, None, Some(seq));
            alarm.event = AlarmEvent::Raise;
            JournalEntry {
                seq,
                plant: "p1".into(),
                time_ms: seq,
                published,
                alarm,
            }
        };
        let kept: Vec<u64> = on_the_bus(vec![entry(1, true), entry(2, false), entry(3, true)])
            .map(|e| e.seq)
            .collect();
        assert_eq!(kept, [1, 3]);
    }
}
