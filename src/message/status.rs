//! Status replies: the plant's, the diagnoser's per plant, and the diagnoser's own.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::{Alarm, AlarmCounts, HealthState, Schema, Suppression, Thresholds};

/// What a plant did, for its status and its final report.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PlantStatus {
    /// Message schema version.
    #[serde(default)]
    pub schema: Schema,
    /// "plant".
    pub role: String,
    /// Plant name.
    pub plant: String,
    /// Next sample index.
    pub k: u64,
    /// Samples published.
    pub published: u64,
    /// Measured publishing rate since the first sample (samples/s).
    pub rate_hz: f64,
    /// δ in force per direction.
    pub deltas: BTreeMap<String, f64>,
    /// Fault commands applied.
    pub commands_applied: u64,
    /// Fault commands refused.
    pub commands_rejected: u64,
    /// The sample at which the plant diverged (an output beyond ±1e12 or not finite)
    /// and stopped publishing; null while it runs.
    #[serde(default)]
    pub diverged_at_k: Option<u64>,
}

/// The counts of samples and messages, per plant and summed over plants.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Counts {
    /// io messages received on the plant's key (a batch is one message).
    pub messages: u64,
    /// Samples received: one per one-sample message, n per batch of n, and one for a
    /// message that could not be decoded. received = processed + Σ rejected once the
    /// queues are empty.
    pub received: u64,
    /// Samples that went through the pipeline (one Estimate made each: published, or
    /// counted in `unsent`).
    pub processed: u64,
    /// Of those, windows that were identified (full window, no identification error).
    pub identified: u64,
    /// Alarms (state changes) published.
    pub alarms: u64,
    /// Gaps in k (each resets the window).
    pub gaps: u64,
    /// Samples taken from the plant's history (`<prefix>/<plant>/history`) to fill the
    /// window after a start mid-stream or a gap; no Estimate is published for them.
    #[serde(default)]
    pub replayed: u64,
    /// Times the window was filled from the plant's history.
    #[serde(default)]
    pub history_fills: u64,
    /// Replies to the plant's history query that could not be decoded: the plant
    /// started cold (logged with the reason).
    #[serde(default)]
    pub history_malformed: u64,
    /// Samples of the plant's history refused on their way into the window (out of
    /// order, or by the estimator: logged with the reason); not in `received`.
    #[serde(default)]
    pub replay_rejected: u64,
    /// Of the processed samples, Estimates not published because the worker's outbox
    /// was full: a subscriber read too slowly (see `service::diagnoser::outbox`).
    #[serde(default)]
    pub unsent: u64,
    /// Samples refused, per reason.
    pub rejected: BTreeMap<String, u64>,
    /// Receive rate since the plant's first message (samples/s; summed for totals).
    pub rate_hz: f64,
}

impl Counts {
    /// Add another's counts (saturating: counts read from the bus may be anything).
    pub fn add(&mut self, o: &Counts) {
        let add = |a: &mut u64, b: u64| *a = a.saturating_add(b);
        add(&mut self.messages, o.messages);
        add(&mut self.received, o.received);
        add(&mut self.processed, o.processed);
        add(&mut self.identified, o.identified);
        add(&mut self.alarms, o.alarms);
        add(&mut self.gaps, o.gaps);
        add(&mut self.replayed, o.replayed);
        add(&mut self.history_fills, o.history_fills);
        add(&mut self.history_malformed, o.history_malformed);
        add(&mut self.replay_rejected, o.replay_rejected);
        add(&mut self.unsent, o.unsent);
        for (r, n) in &o.rejected {
            add(self.rejected.entry(r.clone()).or_default(), *n);
        }
        self.rate_hz += o.rate_hz;
    }

    /// Σ rejected (saturating).
    pub fn rejected_total(&self) -> u64 {
        self.rejected
            .values()
            .fold(0u64, |a, &n| a.saturating_add(n))
    }

    /// Whether every received sample is accounted for: received = processed + Σ
    /// rejected.
    pub fn accounted(&self) -> bool {
        Some(self.received) == self.processed.checked_add(self.rejected_total())
    }
}

/// Counters of one plant, as reported.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PlantCounters {
    /// Message schema version.
    #[serde(default)]
    pub schema: Schema,
    /// Samples and messages (their fields sit at the top level of the JSON object).
    #[serde(flatten)]
    pub counts: Counts,
    /// Last k processed.
    pub last_k: Option<u64>,
    /// Samples in the window.
    pub window_fill: usize,
    /// Window length T.
    pub window_len: usize,
    /// Detection state of the last window.
    pub state: Option<HealthState>,
    /// The active alarm (its raise, or its latest update), null when none is.
    #[serde(default)]
    pub active_alarm: Option<Alarm>,
    /// Its alarms silenced by an operator (shelved or out of service), null when not.
    #[serde(default)]
    pub suppression: Option<Suppression>,
}

/// Totals over plants (the sums of their [`Counts`]).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Totals {
    /// Plants summed.
    pub plants: usize,
    /// Their summed counts (at the top level of the JSON object).
    #[serde(flatten)]
    pub counts: Counts,
}

impl Totals {
    /// Sum `plants`.
    pub fn of<'a>(plants: impl IntoIterator<Item = &'a PlantCounters>) -> Self {
        let mut t = Totals::default();
        for p in plants {
            t.counts.add(&p.counts);
            t.plants += 1;
        }
        t
    }
}

/// The model in use, as reported in the status.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelInfo {
    /// Writer of the model file.
    pub created_by: String,
    /// Fault directions.
    pub directions: Vec<String>,
    /// Detection thresholds.
    pub thresholds: Thresholds,
}

/// One live diagnoser of the prefix.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FleetMember {
    /// Its id.
    pub id: String,
    /// Its weight: its share of the plants relative to the others'.
    pub weight: f64,
}

/// A diagnoser's view of its fleet: the diagnosers of one prefix share the plants by
/// weighted rendezvous hashing over their liveliness tokens.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FleetStatus {
    /// The plants are shared among the members (false: this diagnoser serves every plant
    /// whatever the others do).
    pub shared: bool,
    /// This diagnoser's weight.
    pub weight: f64,
    /// The live members, this one included, sorted by id.
    pub members: Vec<FleetMember>,
    /// io messages of plants another member serves (not processed here).
    pub not_owned: u64,
    /// Plants this diagnoser stopped serving because another member now owns them.
    pub released_plants: u64,
}

impl Default for FleetStatus {
    /// A diagnoser alone (what a status without the field meant).
    fn default() -> Self {
        FleetStatus {
            shared: false,
            weight: 1.0,
            members: Vec::new(),
            not_owned: 0,
            released_plants: 0,
        }
    }
}

/// How the diagnoser's alarm journal fares (`diagnose --journal`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct JournalStatus {
    /// The journal's file.
    pub path: String,
    /// "normal" (a committed alarm survives the process dying) or "full" (a power loss
    /// too).
    pub synchronous: String,
    /// Open, and its last write went in.
    pub ok: bool,
    /// Alarms written since the start.
    pub written: u64,
    /// Alarms not written (published all the same), and a failure to open.
    pub failures: u64,
    /// Entries in the file (null when it cannot be read).
    pub entries: Option<u64>,
    /// The last error, while the journal fails.
    pub last_error: Option<String>,
}

/// The diagnoser's status (its status queryable and its final report).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DiagnoserStatus {
    /// Message schema version.
    #[serde(default)]
    pub schema: Schema,
    /// "diagnoser".
    pub role: String,
    /// Id.
    pub id: String,
    /// Worker threads.
    pub workers: usize,
    /// Seconds since start.
    pub uptime_s: f64,
    /// CPU time of the whole process (user + system, seconds; null off Linux).
    pub cpu_s: Option<f64>,
    /// Resident set size of the process (bytes; null off Linux).
    pub rss_bytes: Option<u64>,
    /// Wall time the workers spent inside `Estimator::push` (seconds, all workers):
    /// `cpu_s − push_s` is the service's own cost (decode, route, encode, zenoh),
    /// up to preemption inside push on a loaded machine.
    pub push_s: f64,
    /// Messages on io keys outside any plant (cannot happen with the wildcard; kept
    /// so that every message is counted).
    pub unroutable: u64,
    /// Most plants served at once.
    #[serde(default)]
    pub max_plants: usize,
    /// io messages refused because a new plant would have exceeded `max_plants`.
    #[serde(default)]
    pub refused_plants: u64,
    /// Plants evicted after no message for the idle timeout (their counters leave the
    /// status with them).
    #[serde(default)]
    pub evicted_plants: u64,
    /// Samples that reached their worker just as their plant was evicted, not processed.
    #[serde(default)]
    pub evicted_samples: u64,
    /// The fleet of diagnosers on the prefix as this one sees it, and what it owns.
    #[serde(default)]
    pub fleet: FleetStatus,
    /// The alarm journal (null when the diagnoser keeps none).
    #[serde(default)]
    pub journal: Option<JournalStatus>,
    /// Its alarms by lifecycle state, and the plants silenced.
    #[serde(default)]
    pub alarms: AlarmCounts,
    /// Sums over the plants reported (all, or those the query selected).
    pub totals: Totals,
    /// Per plant (left out of a reply to a query with `plants=none`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub plants: Option<BTreeMap<String, PlantCounters>>,
    /// The model.
    pub model: ModelInfo,
}
