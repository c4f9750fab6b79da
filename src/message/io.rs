//! The plant's side: samples and the truth of a simulated plant.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::Schema;

/// `<prefix>/<plant>/io`: one input/output sample.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IoSample {
    /// Message schema version.
    #[serde(default)]
    pub schema: Schema,
    /// Sample index, consecutive from 0.
    pub k: u64,
    /// Time in seconds (k / rate, or k when the plant runs as fast as possible).
    pub t: f64,
    /// Inputs u(k), m values.
    pub u: Vec<f64>,
    /// Outputs y(k), l values.
    pub y: Vec<f64>,
}

/// `<prefix>/<plant>/truth`: the fault magnitudes in force at sample k (simulated
/// plants only).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Truth {
    /// Message schema version.
    #[serde(default)]
    pub schema: Schema,
    /// Sample index.
    pub k: u64,
    /// δ per direction name.
    pub deltas: BTreeMap<String, f64>,
}
