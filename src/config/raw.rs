//! The serde schema of the TOML file, as written: every table with
//! `deny_unknown_fields` and its defaults. Nothing here is checked beyond its shape;
//! [`super::validate`] turns it into a [`super::Config`].

use serde::Deserialize;

use crate::numeric::excitation::Excitation;
use crate::numeric::fault::FaultTarget;
use crate::numeric::ident::{IdentPath, Method, Scaling, SlowWindows, TrackingSettings};
use crate::numeric::sim::{Noise, ScheduledFault};

use super::{Detection, Training};

/// The whole file.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawConfig {
    #[serde(default)]
    pub(super) seed: u64,
    pub(super) plant: RawPlant,
    #[serde(default)]
    pub(super) fault: Vec<RawFault>,
    pub(super) identification: RawIdent,
    pub(super) excitation: Excitation,
    #[serde(default)]
    pub(super) noise: Noise,
    #[serde(default)]
    pub(super) schedule: Vec<ScheduledFault>,
    #[serde(default)]
    pub(super) training: Training,
    #[serde(default)]
    pub(super) detection: Detection,
}

/// `[plant]`: name, (A, B, C, D) by rows, the operating point.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawPlant {
    #[serde(default = "default_name")]
    pub(super) name: String,
    pub(super) a: Vec<Vec<f64>>,
    pub(super) b: Vec<Vec<f64>>,
    pub(super) c: Vec<Vec<f64>>,
    pub(super) d: Vec<Vec<f64>>,
    #[serde(default)]
    pub(super) input_offset: Option<Vec<f64>>,
    #[serde(default)]
    pub(super) output_offset: Option<Vec<f64>>,
}

fn default_name() -> String {
    "plant".into()
}

/// One `[[fault]]` direction.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawFault {
    pub(super) name: String,
    pub(super) target: FaultTarget,
    pub(super) e: Vec<Vec<f64>>,
    #[serde(default)]
    pub(super) allow_unstable: bool,
    #[serde(default)]
    pub(super) interval: Option<[f64; 2]>,
}

/// `order`: a number or `"auto"`.
#[derive(Debug, Deserialize)]
#[serde(untagged)]
pub(super) enum RawOrder {
    Number(usize),
    Text(String),
}

/// `[identification]`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawIdent {
    pub(super) block_rows: usize,
    pub(super) columns: usize,
    pub(super) order: RawOrder,
    #[serde(default)]
    pub(super) max_order: Option<usize>,
    #[serde(default = "default_markov")]
    pub(super) markov: usize,
    #[serde(default = "default_rank_tolerance")]
    pub(super) rank_tolerance: f64,
    #[serde(default)]
    pub(super) scaling: Scaling,
    #[serde(default)]
    pub(super) method: Method,
    #[serde(default)]
    pub(super) path: IdentPath,
    #[serde(default)]
    pub(super) tracking: RawTracking,
}

/// `[identification.tracking]`: tuning of the tracked path (every key optional).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawTracking {
    #[serde(default = "default_max_steps")]
    pub(super) max_steps: usize,
    #[serde(default = "default_relative_tolerance")]
    pub(super) relative_tolerance: f64,
    #[serde(default = "default_absolute_tolerance")]
    pub(super) absolute_tolerance: f64,
    #[serde(default = "default_ill_separated")]
    pub(super) ill_separated: f64,
    #[serde(default = "default_guard_rate")]
    pub(super) guard_rate: f64,
    #[serde(default)]
    pub(super) slow_windows: SlowWindows,
    #[serde(default = "default_augmented")]
    pub(super) augmented: bool,
    #[serde(default = "default_refresh_interval")]
    pub(super) refresh_interval: u64,
}

impl Default for RawTracking {
    fn default() -> Self {
        let t = TrackingSettings::default();
        Self {
            max_steps: t.max_steps,
            relative_tolerance: t.relative_tolerance,
            absolute_tolerance: t.absolute_tolerance,
            ill_separated: t.ill_separated,
            guard_rate: t.guard_rate,
            slow_windows: t.slow_windows,
            augmented: t.augmented,
            refresh_interval: t.refresh_interval,
        }
    }
}

fn default_max_steps() -> usize {
    crate::numeric::ident::DEFAULT_TRACKING_MAX_STEPS
}
fn default_relative_tolerance() -> f64 {
    crate::numeric::ident::DEFAULT_TRACKING_RELATIVE_TOLERANCE
}
fn default_absolute_tolerance() -> f64 {
    crate::numeric::ident::DEFAULT_TRACKING_ABSOLUTE_TOLERANCE
}
fn default_ill_separated() -> f64 {
    crate::numeric::ident::DEFAULT_TRACKING_ILL_SEPARATED
}
fn default_guard_rate() -> f64 {
    crate::numeric::ident::DEFAULT_TRACKING_GUARD_RATE
}
fn default_augmented() -> bool {
    TrackingSettings::default().augmented
}
fn default_refresh_interval() -> u64 {
    crate::numeric::ident::DEFAULT_TRACKING_REFRESH_INTERVAL
}

fn default_markov() -> usize {
    5
}
fn default_rank_tolerance() -> f64 {
    crate::numeric::ident::DEFAULT_RANK_TOLERANCE
}
