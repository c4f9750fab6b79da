//! Detection: per window a state `healthy`, `transient` or `faulty` from two statistics
//! with thresholds calibrated on simulated healthy data.
//!
//! - The **consistency ratio** s_(r+1)/s₁ of the identification: ~1e-16 while the window
//!   holds one LTI system, away from zero from the first sample after a change until the
//!   window holds post-change data only. Above its threshold: `transient`.
//! - The **residue norm** ‖R‖ = (Σ_k ‖h_k(nominal) − ĥ_k‖²)^½: above its threshold (and
//!   the window consistent): `faulty`.
//!
//! The thresholds are calibrated by [`crate::training::calibrate`]: each the (1 − p/2)
//! quantile of its statistic over healthy windows, so the per-window false-alarm
//! probability is at most p (less when the two are correlated).

use serde::{Deserialize, Serialize};

use crate::ident::IdentPath;
use crate::residue::Residue;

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
}

impl HealthState {
    /// The name used in messages: "healthy", "transient" or "faulty".
    pub fn as_str(self) -> &'static str {
        match self {
            HealthState::Healthy => "healthy",
            HealthState::Transient => "transient",
            HealthState::Faulty => "faulty",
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

/// ‖R‖ over k = 1..K.
pub fn residue_norm(residue: &Residue) -> f64 {
    residue
        .r
        .iter()
        .map(|r| r.iter().map(|v| v * v).sum::<f64>())
        .sum::<f64>()
        .sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn state_names_match_the_serialised_form() {
        for s in [
            HealthState::Healthy,
            HealthState::Transient,
            HealthState::Faulty,
        ] {
            assert_eq!(serde_json::to_value(s).unwrap(), s.as_str());
        }
    }

    #[test]
    fn classify_orders_transient_before_faulty() {
        let t = Thresholds {
            false_alarm: 1e-3,
            consistency: 1e-12,
            residue: 1e-9,
            windows: 1,
            measurement_std: 0.0,
            process_std: 0.0,
            block_rows: 4,
            columns: 16,
            path: IdentPath::Tracked,
        };
        assert_eq!(t.classify(1e-16, 1e-12), HealthState::Healthy);
        assert_eq!(t.classify(1e-3, 1.0), HealthState::Transient);
        assert_eq!(t.classify(1e-16, 0.2), HealthState::Faulty);
    }
}
