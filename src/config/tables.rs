//! The `[training]` and `[detection]` tables: public types that serde reads as they
//! stand (each key optional, defaults below) and that [`super::validate`] checks.

use serde::{Deserialize, Serialize};

pub use crate::message::DetectionRule;
use crate::numeric::nn::TrainConfig;
use crate::numeric::sim::Noise;

/// The `[training]` table: Simulation-Before-Test sweep and network training.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Training {
    /// δ values per direction in the sweep (evenly spaced over the range).
    pub points: usize,
    /// Fraction of the stable interval's width kept clear of each open stable bound.
    pub margin: f64,
    /// Seed of the sweep's excitation windows (each δ gets its own stream).
    pub seed: u64,
    /// Measurement noise std in the sweep's windows (0 = noise-free SBT), for every
    /// output without an entry in `output_std`.
    pub measurement_std: f64,
    /// Measurement noise std per output in the sweep's windows (empty: `measurement_std`
    /// for all).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub output_std: Vec<f64>,
    /// Held-out δ values drawn for the accuracy figure stored in the model file.
    pub heldout_points: usize,
    /// Network and Levenberg–Marquardt settings.
    pub network: TrainConfig,
}

impl Default for Training {
    fn default() -> Self {
        Self {
            points: 200,
            margin: 0.01,
            seed: 1,
            measurement_std: 0.0,
            output_std: Vec::new(),
            heldout_points: 200,
            network: TrainConfig::default(),
        }
    }
}

impl Training {
    /// The sweep windows' noise: measurement noise only, per output where given.
    pub fn noise(&self) -> Noise {
        Noise {
            process_std: 0.0,
            measurement_std: self.measurement_std,
            output_std: self.output_std.clone(),
        }
    }
}

/// The `[detection]` table: which detection rule decides, and the calibration of its
/// thresholds on simulated healthy data.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Detection {
    /// The rule that raises and clears alarms: `sequential` (the default; its one knob is
    /// `mean_samples_between_false_alarms`) or `window` (each window on its own, with
    /// the per-window probability `false_alarm`; kept for comparison).
    pub rule: DetectionRule,
    /// Target mean run length between false alarms of the sequential rule, ARL₀, in
    /// samples (e.g. 1e6 is one false alarm in about 17 minutes at 1 kHz).
    pub mean_samples_between_false_alarms: f64,
    /// Healthy stream samples simulated to calibrate the sequential rule (half for the
    /// statistics' healthy distributions, half for the run lengths).
    pub calibration_samples: usize,
    /// Target false-alarm probability per window of the `window` rule (split evenly
    /// between the consistency test and the residue test); its consistency threshold
    /// also tells `transient` from `faulty` inside a sequential alarm.
    pub false_alarm: f64,
    /// Healthy windows simulated to calibrate the per-window thresholds.
    pub calibration_windows: usize,
    /// Isolation may abstain: the Estimate's `isolated` names a direction only when the
    /// window's isolation margin reaches a level calibrated by `train` so that at most
    /// this fraction of the decided calibration windows is wrong.
    pub isolation_error: f64,
    /// Fault sizes |δ| of the isolation calibration (each direction, both signs).
    pub isolation_deltas: Vec<f64>,
    /// Faulty windows simulated per direction and size for the isolation calibration.
    pub isolation_trials: usize,
    /// Faulty streams simulated per direction and size for the accumulated isolation
    /// levels (each [`ACCUMULATION_WINDOWS`] consecutive windows long; 0: none, the
    /// alarm's `isolated` then follows the one-window rule).
    pub isolation_streams: usize,
    /// Seed of the calibration runs.
    pub seed: u64,
    /// What an active sequential alarm's evidence drifts against: `threshold` (κ, the
    /// default) or `base` (the calibration's base level, the healthy score's 99.5 %
    /// quantile: one alarm per fault episode for a fault scoring near κ; ARL₀ holds,
    /// [`crate::estimator::sequential`]). `commission` writes `base`.
    pub clear_reference: ClearReference,
}

/// `[detection] clear_reference` (see [`Detection::clear_reference`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ClearReference {
    /// κ, the raise threshold.
    #[default]
    Threshold,
    /// The calibration's base level u₀.
    Base,
}

impl Default for Detection {
    fn default() -> Self {
        Self {
            rule: DetectionRule::Sequential,
            mean_samples_between_false_alarms: 1e6,
            calibration_samples: 400_000,
            false_alarm: 1e-3,
            calibration_windows: 20_000,
            isolation_error: 0.01,
            isolation_deltas: vec![0.02, 0.05, 0.1],
            isolation_trials: 200,
            isolation_streams: 200,
            seed: 7,
            clear_reference: ClearReference::Threshold,
        }
    }
}

/// Consecutive windows of each accumulated-isolation calibration stream: the levels are
/// calibrated at 1, 10 and this many windows of an alarm's evidence.
pub const ACCUMULATION_WINDOWS: usize = 100;

/// The window counts at which the accumulated isolation levels are calibrated.
pub const ACCUMULATION_COUNTS: [usize; 3] = [1, 10, ACCUMULATION_WINDOWS];

/// Fewest calibration samples of the sequential rule.
pub const MIN_CALIBRATION_SAMPLES: usize = 20_000;
