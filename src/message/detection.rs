//! The detection vocabulary shared by the Estimate, the alarm, the status and the model
//! file: the state of a window, the calibrated thresholds that decide it, the rule in
//! force, and the alarm message.

use std::sync::Arc;

use serde::{Deserialize, Serialize};

use super::{Estimate, Schema};
use crate::numeric::ident::IdentPath;

/// Which rule raises and clears alarms (`[detection] rule`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DetectionRule {
    /// The calibrated sequential test of `estimator::sequential`.
    #[default]
    Sequential,
    /// The per-window thresholds of `estimator::detect`.
    Window,
}

impl DetectionRule {
    /// The name used in the config and in messages.
    pub fn as_str(self) -> &'static str {
        match self {
            DetectionRule::Sequential => "sequential",
            DetectionRule::Window => "window",
        }
    }
}

/// What an [`Alarm`] announces.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AlarmEvent {
    /// A new alarm: its `id` is the sample of this message.
    Raise,
    /// The state of an active alarm changed (`transient` ↔ `faulty`): new evidence, e.g.
    /// the first δ̂ of a window that holds post-change data only.
    Update,
    /// The alarm `id` is over.
    Clear,
    /// The plant's liveliness token is gone (with the `id` of the alarm then active).
    Stale,
}

impl AlarmEvent {
    /// Every event.
    pub const ALL: [AlarmEvent; 4] = [
        AlarmEvent::Raise,
        AlarmEvent::Update,
        AlarmEvent::Clear,
        AlarmEvent::Stale,
    ];

    /// The name used in messages: "raise", "update", "clear" or "stale".
    pub fn as_str(self) -> &'static str {
        match self {
            AlarmEvent::Raise => "raise",
            AlarmEvent::Update => "update",
            AlarmEvent::Clear => "clear",
            AlarmEvent::Stale => "stale",
        }
    }
}

/// `<prefix>/<plant>/alarm`: an alarm raised, updated or cleared, with its evidence.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Alarm {
    /// Message schema version.
    #[serde(default)]
    pub schema: Schema,
    /// Sample of the event.
    pub k: u64,
    /// What happened.
    pub event: AlarmEvent,
    /// The alarm's id: the sample at which it was raised (unique per plant); the clear
    /// and the updates carry the id of their raise. Null for a stale plant without an
    /// active alarm.
    pub id: Option<u64>,
    /// The rule that decided.
    pub rule: Option<DetectionRule>,
    /// Previous state.
    pub from: Option<HealthState>,
    /// New state.
    pub to: Option<HealthState>,
    /// Isolated direction at that sample.
    pub direction: Option<Arc<str>>,
    /// The runner-up direction.
    pub runner_up: Option<Arc<str>>,
    /// √(ssr runner-up / ssr winner).
    pub margin: Option<f64>,
    /// The decided direction (as the Estimate's `isolated`: from the accumulated evidence
    /// where calibrated); null when undecided (or not calibrated).
    pub isolated: Option<Arc<str>>,
    /// Model-based δ̂ along `direction` at that sample.
    pub delta_model: Option<f64>,
    /// Its standard error.
    pub delta_model_stderr: Option<f64>,
    /// Network δ̂ at that sample.
    pub delta_ann: Option<f64>,
    /// Faulty windows of accumulated evidence at that sample (as the Estimate's).
    #[serde(default)]
    pub evidence_windows: Option<u64>,
    /// The direction of the accumulated evidence.
    #[serde(default)]
    pub direction_accumulated: Option<Arc<str>>,
    /// Its accumulated margin.
    #[serde(default)]
    pub margin_accumulated: Option<f64>,
    /// Mean δ̂ along it over the accumulated windows.
    #[serde(default)]
    pub delta_accumulated: Option<f64>,
    /// Its standard error.
    #[serde(default)]
    pub delta_accumulated_stderr: Option<f64>,
    /// The detection score of the window (sequential rule: −ln of its healthy exceedance
    /// probability; window rule: the largest statistic / threshold ratio).
    pub score: Option<f64>,
    /// The score at which an alarm is raised.
    pub threshold: Option<f64>,
    /// The id of the diagnoser that made it (null offline).
    #[serde(default)]
    pub diagnoser: Option<Arc<str>>,
    /// Why, where the event needs a word: the clear of an alarm whose fault ended while
    /// its diagnoser was away (a restart, a hand-over). Absent otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub note: Option<Arc<str>>,
}

impl Alarm {
    /// An alarm for `event` at the Estimate's sample, with its numbers.
    pub fn of_estimate(
        event: AlarmEvent,
        id: Option<u64>,
        from: Option<HealthState>,
        estimate: &Estimate,
        threshold: Option<f64>,
    ) -> Self {
        let mut a = Self::stale(estimate.k, None, None);
        a.fill(event, id, from, estimate, threshold);
        a
    }

    /// The alarm of a change from `from` to the state of `estimate` (raise from healthy,
    /// clear to healthy, update otherwise), without id or threshold.
    pub fn of_change(from: Option<HealthState>, estimate: &Estimate) -> Self {
        let bad = |s: Option<HealthState>| s.is_some_and(|s| s != HealthState::Healthy);
        let event = match (bad(from), bad(estimate.state)) {
            (false, true) => AlarmEvent::Raise,
            (true, false) => AlarmEvent::Clear,
            _ => AlarmEvent::Update,
        };
        Self::of_estimate(event, None, from, estimate, None)
    }

    /// The final alarm of a plant gone stale, from state `from`, `id` the active alarm.
    pub fn stale(k: u64, from: Option<HealthState>, id: Option<u64>) -> Self {
        Self {
            schema: Schema,
            k,
            event: AlarmEvent::Stale,
            id,
            rule: None,
            from,
            to: Some(HealthState::Stale),
            direction: None,
            runner_up: None,
            margin: None,
            isolated: None,
            delta_model: None,
            delta_model_stderr: None,
            delta_ann: None,
            evidence_windows: None,
            direction_accumulated: None,
            margin_accumulated: None,
            delta_accumulated: None,
            delta_accumulated_stderr: None,
            score: None,
            threshold: None,
            diagnoser: None,
            note: None,
        }
    }

    /// Overwrite with `event` at the Estimate's sample (no allocation: the names are
    /// shared).
    pub fn fill(
        &mut self,
        event: AlarmEvent,
        id: Option<u64>,
        from: Option<HealthState>,
        estimate: &Estimate,
        threshold: Option<f64>,
    ) {
        self.k = estimate.k;
        self.event = event;
        self.id = id;
        self.from = from;
        self.to = estimate.state;
        self.direction.clone_from(&estimate.direction);
        self.runner_up.clone_from(&estimate.runner_up);
        self.margin = estimate.margin;
        self.isolated.clone_from(&estimate.isolated);
        self.delta_model = estimate.delta_model;
        self.delta_model_stderr = estimate.delta_model_stderr;
        self.delta_ann = estimate.delta_ann;
        self.evidence_windows = estimate.evidence_windows;
        self.direction_accumulated
            .clone_from(&estimate.direction_accumulated);
        self.margin_accumulated = estimate.margin_accumulated;
        self.delta_accumulated = estimate.delta_accumulated;
        self.delta_accumulated_stderr = estimate.delta_accumulated_stderr;
        self.score = estimate.score;
        self.threshold = threshold;
        self.diagnoser.clone_from(&estimate.diagnoser);
        self.note = None;
    }
}

/// The detection state of one window.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HealthState {
    /// Both statistics below threshold.
    Healthy,
    /// The window mixes two systems (a change inside the window).
    Transient,
    /// The window holds one system that differs from the nominal model.
    Faulty,
    /// Not a window's state: the plant's liveliness token is gone (it died, or it left
    /// the network), so no estimate will come until it is back. Set by the diagnoser,
    /// announced by a final alarm, left by the next estimate.
    Stale,
}

impl HealthState {
    /// The name used in messages: "healthy", "transient" or "faulty".
    pub fn as_str(self) -> &'static str {
        match self {
            HealthState::Healthy => "healthy",
            HealthState::Transient => "transient",
            HealthState::Faulty => "faulty",
            HealthState::Stale => "stale",
        }
    }
}

/// Calibrated thresholds (stored in the model file).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Thresholds {
    /// Target false-alarm probability per window.
    pub false_alarm: f64,
    /// Consistency-ratio threshold.
    pub consistency: f64,
    /// Residue-norm threshold.
    pub residue: f64,
    /// Healthy windows used.
    pub windows: usize,
    /// Measurement noise std of the calibration plant.
    pub measurement_std: f64,
    /// Process noise std of the calibration plant.
    pub process_std: f64,
    /// Block rows i of the identification calibrated for.
    pub block_rows: usize,
    /// Columns j of the identification calibrated for.
    pub columns: usize,
    /// The identification path the statistics were calibrated on (their distributions
    /// differ: the tracked path reads the consistency ratio from H Hᵀ). Model files
    /// written before the tracked path existed were calibrated on the batch path.
    #[serde(default = "batch_path")]
    pub path: IdentPath,
}

fn batch_path() -> IdentPath {
    IdentPath::Batch
}

impl Thresholds {
    /// The state of a window with these statistics.
    pub fn classify(&self, consistency: f64, residue_norm: f64) -> HealthState {
        if consistency > self.consistency {
            HealthState::Transient
        } else if residue_norm > self.residue {
            HealthState::Faulty
        } else {
            HealthState::Healthy
        }
    }
}
