//! Per-plant counters the diagnoser updates on every sample without a shared lock:
//! each plant has its own atomics (written by the one router or worker that handles the
//! plant, read by status queries), and the status is aggregated only when asked.

use std::sync::atomic::{AtomicU8, AtomicU64, Ordering::Relaxed};
use std::sync::{Arc, Mutex};
use std::time::Instant;

#[cfg(test)]
use crate::message::Totals;
use crate::message::{Alarm, AlarmEvent, Counts, HealthState, PlantCounters, Schema};

/// Why a sample was refused (the keys of `rejected` in the status).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reject {
    /// The payload could not be decoded.
    Malformed,
    /// Wrong number of inputs or outputs.
    Dimension,
    /// NaN or infinite values.
    NonFinite,
    /// k not above the last k processed.
    OutOfOrder,
    /// The worker queue stayed full for the enqueue timeout.
    QueueFull,
    /// The message waited in the worker queue longer than the latency budget: shed,
    /// and the plant's window reset.
    Late,
    /// No estimator could be built for the plant.
    Setup,
    /// Any other refusal of the estimator.
    Invalid,
}

impl Reject {
    /// Every reason, in the order of their indices.
    pub const ALL: [Reject; 8] = [
        Reject::Malformed,
        Reject::Dimension,
        Reject::NonFinite,
        Reject::OutOfOrder,
        Reject::QueueFull,
        Reject::Late,
        Reject::Setup,
        Reject::Invalid,
    ];

    /// The name in the status.
    pub fn as_str(self) -> &'static str {
        match self {
            Reject::Malformed => "malformed",
            Reject::Dimension => "dimension",
            Reject::NonFinite => "non_finite",
            Reject::OutOfOrder => "out_of_order",
            Reject::QueueFull => "queue_full",
            Reject::Late => "late",
            Reject::Setup => "setup",
            Reject::Invalid => "invalid",
        }
    }

    fn index(self) -> usize {
        self as usize
    }
}

/// Counters of one plant (see [`PlantCounters`] for their meaning).
#[derive(Debug)]
pub struct PlantStats {
    messages: AtomicU64,
    received: AtomicU64,
    processed: AtomicU64,
    identified: AtomicU64,
    alarms: AtomicU64,
    gaps: AtomicU64,
    replayed: AtomicU64,
    history_fills: AtomicU64,
    history_malformed: AtomicU64,
    replay_rejected: AtomicU64,
    unsent: AtomicU64,
    rejected: [AtomicU64; Reject::ALL.len()],
    /// u64::MAX = none yet.
    last_k: AtomicU64,
    window_fill: AtomicU64,
    window_len: AtomicU64,
    /// 0 = none, 1 + HealthState index otherwise.
    state: AtomicU8,
    /// Nanoseconds after the diagnoser's start of the first message + 1 (0 = none yet).
    first_seen_ns: AtomicU64,
    /// Nanoseconds after the diagnoser's start of the last message.
    last_seen_ns: AtomicU64,
    /// The raise (or latest update) of the active alarm: set and cleared by its worker
    /// on alarm events only, so the lock is taken on those and on status queries.
    active_alarm: Mutex<Option<Alarm>>,
}

fn state_code(s: Option<HealthState>) -> u8 {
    match s {
        None => 0,
        Some(HealthState::Healthy) => 1,
        Some(HealthState::Transient) => 2,
        Some(HealthState::Faulty) => 3,
        Some(HealthState::Stale) => 4,
    }
}

fn state_of(code: u8) -> Option<HealthState> {
    match code {
        1 => Some(HealthState::Healthy),
        2 => Some(HealthState::Transient),
        3 => Some(HealthState::Faulty),
        4 => Some(HealthState::Stale),
        _ => None,
    }
}

impl Default for PlantStats {
    fn default() -> Self {
        Self {
            messages: AtomicU64::new(0),
            received: AtomicU64::new(0),
            processed: AtomicU64::new(0),
            identified: AtomicU64::new(0),
            alarms: AtomicU64::new(0),
            gaps: AtomicU64::new(0),
            replayed: AtomicU64::new(0),
            history_fills: AtomicU64::new(0),
            history_malformed: AtomicU64::new(0),
            replay_rejected: AtomicU64::new(0),
            unsent: AtomicU64::new(0),
            rejected: Default::default(),
            last_k: AtomicU64::new(u64::MAX),
            window_fill: AtomicU64::new(0),
            window_len: AtomicU64::new(0),
            state: AtomicU8::new(0),
            first_seen_ns: AtomicU64::new(0),
            last_seen_ns: AtomicU64::new(0),
            active_alarm: Mutex::new(None),
        }
    }
}

impl PlantStats {
    /// One io message arrived, `at_ns` nanoseconds after the diagnoser's start.
    pub fn message(&self, at_ns: u64) {
        self.messages.fetch_add(1, Relaxed);
        self.last_seen_ns.store(at_ns, Relaxed);
        if self.first_seen_ns.load(Relaxed) == 0 {
            // The first writer wins; a concurrent second one is a later message.
            let _ = self
                .first_seen_ns
                .compare_exchange(0, at_ns + 1, Relaxed, Relaxed);
        }
    }

    /// Nanoseconds after the diagnoser's start of the last message.
    pub fn last_seen_ns(&self) -> u64 {
        self.last_seen_ns.load(Relaxed)
    }

    /// `n` samples arrived (decoded, or one for an undecodable message).
    pub fn received(&self, n: u64) {
        self.received.fetch_add(n, Relaxed);
    }

    /// `n` samples refused for `why`.
    pub fn reject(&self, why: Reject, n: u64) {
        self.rejected[why.index()].fetch_add(n, Relaxed);
    }

    /// Samples refused so far for `why`.
    pub fn rejected(&self, why: Reject) -> u64 {
        self.rejected[why.index()].load(Relaxed)
    }

    /// `n` samples arrived and were refused for `why` without entering the pipeline
    /// (undecodable, wrong dimensions, no estimator, a full queue).
    pub fn refuse(&self, why: Reject, n: u64) {
        self.received(n);
        self.reject(why, n);
    }

    /// One sample went through the pipeline. Released, and read first (acquired) by
    /// [`PlantStats::snapshot`]: a status that counts the sample also shows the window
    /// the worker stored before it ([`PlantStats::window`]).
    pub fn processed(&self, k: u64, identified: bool, alarm: bool, gap: bool) {
        self.processed
            .fetch_add(1, std::sync::atomic::Ordering::Release);
        self.identified.fetch_add(u64::from(identified), Relaxed);
        self.alarms.fetch_add(u64::from(alarm), Relaxed);
        self.gaps.fetch_add(u64::from(gap), Relaxed);
        self.last_k.store(k, Relaxed);
    }

    /// `n` samples of the plant's history went into its window (`gap`: one of them
    /// followed a gap and reset the window).
    pub fn replayed(&self, k: u64, n: u64, gap: bool) {
        self.replayed.fetch_add(n, Relaxed);
        self.history_fills.fetch_add(1, Relaxed);
        self.gaps.fetch_add(u64::from(gap), Relaxed);
        self.last_k.store(k, Relaxed);
    }

    /// A reply to the plant's history query could not be decoded (the plant started
    /// cold).
    pub fn history_malformed(&self) {
        self.history_malformed.fetch_add(1, Relaxed);
    }

    /// `n` samples of the plant's history were refused on their way into its window
    /// (out of order, or by the estimator).
    pub fn replay_rejected(&self, n: u64) {
        self.replay_rejected.fetch_add(n, Relaxed);
    }

    /// `n` Estimates were made but not published: their worker's outbox was full (a
    /// subscriber reads slowly).
    pub fn unsent(&self, n: u64) {
        self.unsent.fetch_add(n, Relaxed);
    }

    /// An alarm published outside the pipeline (the plant went stale).
    pub fn alarm(&self) {
        self.alarms.fetch_add(1, Relaxed);
    }

    /// Whether the plant has an active alarm.
    pub fn alarmed(&self) -> bool {
        self.active_alarm
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .is_some()
    }

    /// An alarm was published: a raise or update is the plant's active alarm, a clear
    /// ends it.
    pub fn alarm_state(&self, alarm: &Alarm) {
        let mut active = self.active_alarm.lock().unwrap_or_else(|p| p.into_inner());
        match alarm.event {
            AlarmEvent::Raise | AlarmEvent::Update => *active = Some(alarm.clone()),
            AlarmEvent::Clear => *active = None,
            AlarmEvent::Stale => {}
        }
    }

    /// The window and state after the last sample of a message.
    pub fn window(&self, fill: usize, len: usize, state: Option<HealthState>) {
        self.window_fill.store(fill as u64, Relaxed);
        self.window_len.store(len as u64, Relaxed);
        self.state.store(state_code(state), Relaxed);
    }

    /// A consistent-enough copy (each counter is read once; counters of a sample in
    /// flight may be seen half-updated, never lost).
    pub fn snapshot(&self, started: Instant) -> PlantCounters {
        let rejected = Reject::ALL
            .iter()
            .filter_map(|r| {
                let n = self.rejected[r.index()].load(Relaxed);
                (n > 0).then(|| (r.as_str().to_string(), n))
            })
            .collect();
        let received = self.received.load(Relaxed);
        let first = self.first_seen_ns.load(Relaxed);
        let rate_hz = if first == 0 {
            0.0
        } else {
            let dt = started.elapsed().as_secs_f64() - (first - 1) as f64 * 1e-9;
            if dt > 0.0 { received as f64 / dt } else { 0.0 }
        };
        let last_k = self.last_k.load(Relaxed);
        PlantCounters {
            schema: Schema,
            counts: Counts {
                messages: self.messages.load(Relaxed),
                received,
                // Acquired: the window stored before the count is seen with it.
                processed: self.processed.load(std::sync::atomic::Ordering::Acquire),
                identified: self.identified.load(Relaxed),
                alarms: self.alarms.load(Relaxed),
                gaps: self.gaps.load(Relaxed),
                replayed: self.replayed.load(Relaxed),
                history_fills: self.history_fills.load(Relaxed),
                history_malformed: self.history_malformed.load(Relaxed),
                replay_rejected: self.replay_rejected.load(Relaxed),
                unsent: self.unsent.load(Relaxed),
                rejected,
                rate_hz,
            },
            last_k: (last_k != u64::MAX).then_some(last_k),
            window_fill: self.window_fill.load(Relaxed) as usize,
            window_len: self.window_len.load(Relaxed) as usize,
            state: state_of(self.state.load(Relaxed)),
            active_alarm: self
                .active_alarm
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .clone(),
            suppression: None,
        }
    }
}

/// A plant known to the diagnoser: its name, the worker that owns it, its slot in that
/// worker, and its counters.
#[derive(Debug)]
pub struct PlantEntry {
    /// Plant name.
    pub name: Arc<str>,
    /// Worker index.
    pub worker: usize,
    /// Index of the plant among its worker's plants.
    pub slot: usize,
    /// Counters.
    pub stats: PlantStats,
    /// Set when the plant is evicted (idle too long): a message still on its way to the
    /// worker with this entry is then not processed (see the diagnoser's `evicted_samples`).
    pub evicted: std::sync::atomic::AtomicBool,
    /// The last event of the plant's alarm that was active on the bus when this
    /// diagnoser took the plant (raised by the member that served it before): the
    /// pipeline continues it.
    pub resumed: Option<Alarm>,
}

/// Process CPU time (user + system, seconds) and resident set size (bytes), from
/// `/proc/self/stat` and `/proc/self/status`; `None` where they cannot be read (not
/// Linux).
pub fn process_usage() -> (Option<f64>, Option<u64>) {
    (cpu_seconds(), rss_bytes())
}

/// Clock ticks per second of `/proc/<pid>/stat` (USER_HZ, 100 on Linux).
const USER_HZ: f64 = 100.0;

fn cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the parenthesised command name (which may contain spaces): state is
    // field 3, utime field 14, stime field 15.
    let rest = &stat[stat.rfind(')')? + 1..];
    let mut f = rest.split_whitespace().skip(11);
    let utime: f64 = f.next()?.parse().ok()?;
    let stime: f64 = f.next()?.parse().ok()?;
    Some((utime + stime) / USER_HZ)
}

fn rss_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmRSS:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counters_and_usage() {
        let s = PlantStats::default();
        s.message(1);
        s.received(3);
        s.reject(Reject::OutOfOrder, 1);
        s.processed(7, true, true, false);
        s.processed(8, false, false, true);
        let c = s.snapshot(Instant::now());
        assert_eq!(
            (c.counts.messages, c.counts.received, c.counts.processed),
            (1, 3, 2)
        );
        assert_eq!(c.counts.rejected["out_of_order"], 1);
        assert_eq!(
            (
                c.counts.identified,
                c.counts.alarms,
                c.counts.gaps,
                c.last_k
            ),
            (1, 1, 1, Some(8))
        );
        let t = Totals::of([&c, &c]);
        assert_eq!(
            (
                t.plants,
                t.counts.received,
                t.counts.rejected["out_of_order"]
            ),
            (2, 6, 2)
        );
        let (cpu, rss) = process_usage();
        if cfg!(target_os = "linux") {
            assert!(cpu.is_some_and(|c| c >= 0.0));
            assert!(rss.is_some_and(|r| r > 0));
        }
    }
}
