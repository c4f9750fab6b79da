//! The detection vocabulary shared by the Estimate, the alarm, the status and the model
//! file: the state of a window and the calibrated thresholds that decide it.

use serde::{Deserialize, Serialize};

use crate::ident::IdentPath;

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
