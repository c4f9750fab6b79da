//! `/metrics`: the diagnoser's counters in the Prometheus text format (version 0.0.4),
//! read from the registry's atomics at the moment of the scrape, plus δ̂ and the
//! consistency ratio of each plant's latest Estimate from the board.
//!
//! Per-plant families carry a `plant` label; rejected samples carry `reason` (the keys
//! of `rejected` in the status), and per plant only the reasons that occurred are
//! written (the diagnoser-wide `fdi_rejected_samples_total` has every reason): a scrape
//! of 10⁴ plants is about 13 lines a plant, 7 MB, rendered in ~25 ms.
//!
//! **Why by hand, not `prometheus-client`.** The text format is `# HELP`, `# TYPE` and
//! one line a sample; the values already live in the registry's atomics and are read
//! once per scrape. prometheus-client 0.24 would keep a second copy of every per-plant
//! counter in its own `Family` maps (kept in step with plants that come and go, 10⁴ of
//! them), or need a custom collector that writes the same lines as here. Measured on a
//! throwaway hyper server (same versions; `cargo build --release -j2` from cold on this
//! 2-core VM): 38 crates against 29, 176 s against 84 s of build, +59 KB of binary. The
//! format is checked by a real parser in `tests/dashboard.rs` (`prometheus-parse`).
//! Kept; label values are escaped by `esc`, floats written by `num`.

use std::collections::BTreeMap;
use std::fmt::Write;
use std::sync::atomic::Ordering::Relaxed;

use crate::message::{HealthState, PlantCounters};
use crate::service::ident_time::BOUNDS_NS;
use crate::service::stats::Reject;

use super::board::PlantView;
use super::{Board, ServiceNumbers, Source};

/// The content type of the text format.
pub const CONTENT_TYPE: &str = "text/plain; version=0.0.4; charset=utf-8";

/// The states a plant can be in, as `state` label values (`none`: the window fills).
pub const STATES: [&str; 5] = ["none", "healthy", "transient", "faulty", "stale"];

fn state_label(s: Option<HealthState>) -> &'static str {
    s.map_or("none", HealthState::as_str)
}

/// A label value with `\`, `"` and newlines escaped.
fn esc(v: &str) -> Cow<'_> {
    if v.contains(['\\', '"', '\n']) {
        Cow::Owned(
            v.replace('\\', "\\\\")
                .replace('"', "\\\"")
                .replace('\n', "\\n"),
        )
    } else {
        Cow::Borrowed(v)
    }
}

type Cow<'a> = std::borrow::Cow<'a, str>;

/// A float as Prometheus writes it.
fn num(v: f64) -> String {
    if v.is_nan() {
        "NaN".into()
    } else if v == f64::INFINITY {
        "+Inf".into()
    } else if v == f64::NEG_INFINITY {
        "-Inf".into()
    } else {
        format!("{v}")
    }
}

/// A per-plant counter family: name, help, and how to read it.
type Family = (&'static str, &'static str, fn(&PlantCounters) -> u64);

/// The per-plant counters that are one number a plant (`rejected` has reasons).
const PER_PLANT: [Family; 10] = [
    ("fdi_plant_messages_total", "io messages received.", |c| {
        c.counts.messages
    }),
    (
        "fdi_plant_received_samples_total",
        "Samples received (= processed + rejected once the queues are empty).",
        |c| c.counts.received,
    ),
    (
        "fdi_plant_processed_samples_total",
        "Samples through the pipeline.",
        |c| c.counts.processed,
    ),
    (
        "fdi_plant_identified_samples_total",
        "Samples whose window was identified.",
        |c| c.counts.identified,
    ),
    ("fdi_plant_alarms_total", "Alarm events published.", |c| {
        c.counts.alarms
    }),
    (
        "fdi_plant_gaps_total",
        "Window resets by a jump in k.",
        |c| c.counts.gaps,
    ),
    (
        "fdi_plant_replayed_samples_total",
        "Samples of the plant's history put into its window.",
        |c| c.counts.replayed,
    ),
    (
        "fdi_plant_history_malformed_total",
        "Replies to the plant's history query that could not be decoded (the plant started cold).",
        |c| c.counts.history_malformed,
    ),
    (
        "fdi_plant_replay_rejected_samples_total",
        "Samples of the plant's history refused on their way into its window.",
        |c| c.counts.replay_rejected,
    ),
    (
        "fdi_plant_unsent_estimates_total",
        "Estimates made but not published (the worker's outbox was full, or they aged past the latency budget in it).",
        |c| c.counts.unsent,
    ),
];

fn head(out: &mut String, name: &str, kind: &str, help: &str) {
    let _ = writeln!(out, "# HELP {name} {help}");
    let _ = writeln!(out, "# TYPE {name} {kind}");
}

/// A family of one unlabelled sample.
fn single(out: &mut String, name: &str, kind: &str, help: &str, value: impl std::fmt::Display) {
    head(out, name, kind, help);
    let _ = writeln!(out, "{name} {value}");
}

/// The plants served, by name.
type Plants = [(std::sync::Arc<str>, PlantCounters)];

/// Render every family.
pub fn render(source: &dyn Source, board: &Board) -> String {
    let svc = source.service();
    let mut plants: Vec<_> = source.plants();
    plants.sort_by(|a, b| a.0.cmp(&b.0));
    let mut out = String::with_capacity(4096 + plants.len() * 600);
    service_gauges(&mut out, &svc, &plants);
    plant_counters(&mut out, &plants);
    plant_gauges(&mut out, &plants);
    estimate_gauges(&mut out, board);
    identification_time(&mut out, &svc);
    service_counters(&mut out, &svc, board);
    out
}

/// Uptime, workers, plants and plants by state.
fn service_gauges(o: &mut String, svc: &ServiceNumbers, plants: &Plants) {
    let uptime = num(svc.uptime_s);
    single(
        o,
        "fdi_uptime_seconds",
        "gauge",
        "Seconds since the diagnoser started.",
        uptime,
    );
    single(o, "fdi_workers", "gauge", "Worker threads.", svc.workers);
    single(o, "fdi_plants", "gauge", "Plants served.", plants.len());
    let max = svc.max_plants;
    single(
        o,
        "fdi_max_plants",
        "gauge",
        "Most plants served at once.",
        max,
    );
    let mut by_state: BTreeMap<&str, usize> = STATES.iter().map(|s| (*s, 0)).collect();
    for (_, c) in plants {
        *by_state.entry(state_label(c.state)).or_default() += 1;
    }
    head(
        o,
        "fdi_plants_by_state",
        "gauge",
        "Plants per detection state (none: window filling).",
    );
    for s in STATES {
        let _ = writeln!(o, "fdi_plants_by_state{{state=\"{s}\"}} {}", by_state[s]);
    }
}

/// The per-plant counters, and the rejected samples per plant and in all.
fn plant_counters(o: &mut String, plants: &Plants) {
    for (name, help, get) in PER_PLANT {
        head(o, name, "counter", help);
        for (p, c) in plants {
            let _ = writeln!(o, "{name}{{plant=\"{}\"}} {}", esc(p), get(c));
        }
    }
    head(
        o,
        "fdi_plant_rejected_samples_total",
        "counter",
        "Samples refused, by reason (reasons that occurred).",
    );
    let mut rejected: BTreeMap<&str, u64> = Reject::ALL.iter().map(|r| (r.as_str(), 0)).collect();
    for (p, c) in plants {
        for (reason, n) in &c.counts.rejected {
            let _ = writeln!(
                o,
                "fdi_plant_rejected_samples_total{{plant=\"{}\",reason=\"{}\"}} {n}",
                esc(p),
                esc(reason)
            );
            if let Some(total) = rejected.get_mut(reason.as_str()) {
                *total += n;
            }
        }
    }
    head(
        o,
        "fdi_rejected_samples_total",
        "counter",
        "Samples refused by all plants, by reason.",
    );
    for (reason, n) in &rejected {
        let _ = writeln!(o, "fdi_rejected_samples_total{{reason=\"{reason}\"}} {n}");
    }
}

/// Each plant's state, active alarm and last k.
fn plant_gauges(o: &mut String, plants: &Plants) {
    head(
        o,
        "fdi_plant_state",
        "gauge",
        "1 for the plant's detection state (one series per plant).",
    );
    for (p, c) in plants {
        let state = state_label(c.state);
        let _ = writeln!(
            o,
            "fdi_plant_state{{plant=\"{}\",state=\"{state}\"}} 1",
            esc(p)
        );
    }
    head(
        o,
        "fdi_plant_alarm_active",
        "gauge",
        "1 while the plant has an active alarm.",
    );
    for (p, c) in plants {
        let active = u8::from(c.active_alarm.is_some());
        let _ = writeln!(o, "fdi_plant_alarm_active{{plant=\"{}\"}} {active}", esc(p));
    }
    head(
        o,
        "fdi_plant_last_k",
        "gauge",
        "k of the plant's last processed sample.",
    );
    for (p, c) in plants {
        if let Some(k) = c.last_k {
            let _ = writeln!(o, "fdi_plant_last_k{{plant=\"{}\"}} {k}", esc(p));
        }
    }
}

/// δ̂, its standard error and the consistency ratio of each plant's latest Estimate on
/// the board.
fn estimate_gauges(o: &mut String, board: &Board) {
    let board = board.lock();
    let mut views: Vec<_> = board.by_name.iter().collect();
    views.sort_by(|a, b| a.0.cmp(b.0));
    let fits = [
        (
            "fdi_plant_delta",
            "δ̂ of the model fit of the latest Estimate, for its best direction.",
            (|v| v.latest.delta) as fn(&PlantView) -> Option<f64>,
        ),
        (
            "fdi_plant_delta_stderr",
            "Standard error of that δ̂.",
            |v| v.latest.stderr,
        ),
    ];
    for (name, help, get) in fits {
        head(o, name, "gauge", help);
        for (p, v) in &views {
            if let (Some(d), Some(dir)) = (get(v), v.latest.direction.as_deref()) {
                let (p, dir, d) = (esc(p), esc(dir), num(d));
                let _ = writeln!(o, "{name}{{plant=\"{p}\",direction=\"{dir}\"}} {d}");
            }
        }
    }
    head(
        o,
        "fdi_plant_consistency_ratio",
        "gauge",
        "Consistency ratio s_(r+1)/s_1 of the latest Estimate.",
    );
    for (p, v) in &views {
        if let Some(r) = v.latest.consistency {
            let (p, r) = (esc(p), num(r));
            let _ = writeln!(o, "fdi_plant_consistency_ratio{{plant=\"{p}\"}} {r}");
        }
    }
}

/// The histogram of `Estimator::push` times.
fn identification_time(o: &mut String, svc: &ServiceNumbers) {
    head(
        o,
        "fdi_identification_seconds",
        "histogram",
        "Time of each Estimator::push (identification, residue, detection, fit).",
    );
    for (i, b) in BOUNDS_NS.iter().enumerate() {
        let (le, n) = (num(*b as f64 * 1e-9), svc.ident.cumulative[i]);
        let _ = writeln!(o, "fdi_identification_seconds_bucket{{le=\"{le}\"}} {n}");
    }
    let n = svc.ident.count;
    let _ = writeln!(o, "fdi_identification_seconds_bucket{{le=\"+Inf\"}} {n}");
    let _ = writeln!(o, "fdi_identification_seconds_sum {}", num(svc.ident.sum_s));
    let _ = writeln!(o, "fdi_identification_seconds_count {n}");
}

/// The workers' queues, the diagnoser-wide counters, the dashboard's and the process's.
fn service_counters(o: &mut String, svc: &ServiceNumbers, board: &Board) {
    head(
        o,
        "fdi_worker_queue_depth",
        "gauge",
        "Messages waiting in the worker's queue.",
    );
    for (w, d) in svc.queue_depth.iter().enumerate() {
        let _ = writeln!(o, "fdi_worker_queue_depth{{worker=\"{w}\"}} {d}");
    }
    let capacity = svc.queue_capacity;
    let help = "Capacity of each worker's queue (messages).";
    single(o, "fdi_worker_queue_capacity", "gauge", help, capacity);
    let counters = [
        (
            "fdi_unroutable_messages_total",
            "Messages on keys that name no plant.",
            svc.unroutable,
        ),
        (
            "fdi_refused_plant_messages_total",
            "Messages refused because a new plant would exceed the cap.",
            svc.refused_plants,
        ),
        (
            "fdi_evicted_plants_total",
            "Plants evicted for idleness.",
            svc.evicted_plants,
        ),
        (
            "fdi_evicted_samples_total",
            "Samples that reached their worker just after their plant's eviction.",
            svc.evicted_samples,
        ),
        (
            "fdi_not_owned_messages_total",
            "Messages of plants another member of the fleet serves (not processed here).",
            svc.not_owned,
        ),
        (
            "fdi_released_plants_total",
            "Plants handed over to another member of the fleet.",
            svc.released_plants,
        ),
        (
            "fdi_dashboard_dropped_messages_total",
            "Estimate and alarm messages the dashboard's queue had no room for.",
            board.dropped.load(Relaxed),
        ),
    ];
    for (name, help, v) in counters {
        single(o, name, "counter", help, v);
    }
    let help = "Live members of the fleet as this diagnoser sees them (0: not sharing).";
    single(o, "fdi_fleet_members", "gauge", help, svc.fleet_members);
    if let Some(j) = &svc.journal {
        let help = "1 while the alarm journal is open and its last write went in, else 0.";
        single(o, "fdi_journal_ok", "gauge", help, u8::from(j.ok));
        let help = "Alarms written to the journal.";
        single(o, "fdi_journal_written_total", "counter", help, j.written);
        let help = "Alarms not journaled (published all the same), and a failure to open.";
        single(o, "fdi_journal_failures_total", "counter", help, j.failures);
    }
    let a = &svc.alarms;
    let _ = writeln!(
        o,
        "# HELP fdi_alarms Alarms not over by lifecycle state (ISA-18.2).\n# TYPE fdi_alarms gauge"
    );
    for (state, n) in [
        ("unacknowledged", a.unacknowledged),
        ("acknowledged", a.acknowledged),
        ("cleared_unacknowledged", a.cleared_unacknowledged),
    ] {
        let _ = writeln!(o, "fdi_alarms{{state=\"{state}\"}} {n}");
    }
    let _ = writeln!(
        o,
        "# HELP fdi_silenced_plants Plants whose alarms an operator silenced.\n# TYPE fdi_silenced_plants gauge"
    );
    for (kind, n) in [("shelved", a.shelved), ("out_of_service", a.out_of_service)] {
        let _ = writeln!(o, "fdi_silenced_plants{{kind=\"{kind}\"}} {n}");
    }
    let help = "Alarm events journaled but not published (their plant silenced).";
    single(
        o,
        "fdi_alarm_events_unpublished_total",
        "counter",
        help,
        a.unpublished,
    );
    let help = "Operator alarm commands refused.";
    single(
        o,
        "fdi_alarm_commands_refused_total",
        "counter",
        help,
        a.refused_commands,
    );
    let help = "Alarms not over let go by the full alarm book (the journal keeps them).";
    single(
        o,
        "fdi_alarm_book_dropped_total",
        "counter",
        help,
        a.dropped,
    );
    let clients = board.clients.load(Relaxed);
    single(
        o,
        "fdi_dashboard_clients",
        "gauge",
        "Event streams open.",
        clients,
    );
    if let Some(cpu) = svc.cpu_s {
        let help = "User and system CPU time of the process.";
        single(o, "process_cpu_seconds_total", "counter", help, num(cpu));
    }
    if let Some(rss) = svc.rss_bytes {
        let help = "Resident set size of the process.";
        single(o, "process_resident_memory_bytes", "gauge", help, rss);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_journal_is_in_the_metrics_only_when_kept() {
        let board = Board::new("fdi", 10);
        let mut o = String::new();
        service_counters(&mut o, &ServiceNumbers::default(), &board);
        assert!(!o.contains("fdi_journal"), "{o}");
        let svc = ServiceNumbers {
            journal: Some(crate::message::JournalStatus {
                path: "j.sqlite".into(),
                synchronous: "normal".into(),
                ok: false,
                written: 7,
                failures: 2,
                entries: Some(7),
                last_error: Some("database or disk is full".into()),
            }),
            ..Default::default()
        };
        let mut o = String::new();
        service_counters(&mut o, &svc, &board);
        for line in [
            "fdi_journal_ok 0",
            "fdi_journal_written_total 7",
            "fdi_journal_failures_total 2",
        ] {
            assert!(o.lines().any(|l| l == line), "{line} in {o}");
        }
    }

    #[test]
    fn escapes_and_numbers() {
        assert_eq!(esc(r#"a"b\c"#), r#"a\"b\\c"#);
        assert_eq!(esc("plain"), "plain");
        assert_eq!(num(f64::NAN), "NaN");
        assert_eq!(num(f64::INFINITY), "+Inf");
        assert_eq!(num(1e-6), "0.000001");
    }
}
