//! The wire format: JSON payloads of every topic and reply (documented in the README).

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// `fdi/<plant>/io`: one input/output sample.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IoSample {
    /// Sample index, consecutive from 0.
    pub k: u64,
    /// Time in seconds (k / rate, or k when the plant runs as fast as possible).
    pub t: f64,
    /// Inputs u(k), m values.
    pub u: Vec<f64>,
    /// Outputs y(k), l values.
    pub y: Vec<f64>,
}

/// `fdi/<plant>/truth`: the fault magnitudes in force at sample k (simulated plants only).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Truth {
    /// Sample index.
    pub k: u64,
    /// δ per direction name.
    pub deltas: BTreeMap<String, f64>,
}

/// A δ in a command: a JSON number, or a string such as "NaN" or "inf" (JSON has no
/// non-finite numbers; they are accepted as text only to be refused with a clear reason).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(untagged)]
pub enum DeltaValue {
    /// A number.
    Number(f64),
    /// Text.
    Text(String),
}

impl DeltaValue {
    /// The value as f64 (text that is not a number gives NaN).
    pub fn value(&self) -> f64 {
        match self {
            DeltaValue::Number(v) => *v,
            DeltaValue::Text(s) => s.trim().parse().unwrap_or(f64::NAN),
        }
    }
}

/// `fdi/<plant>/control/fault` query payload: set a fault, or clear faults.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaultCommand {
    /// Direction name (required unless `clear` is true; with `clear`, only that one).
    #[serde(default)]
    pub direction: Option<String>,
    /// Magnitude.
    #[serde(default)]
    pub delta: Option<DeltaValue>,
    /// Clear the fault after this many samples (default: until changed).
    #[serde(default)]
    pub duration_samples: Option<u64>,
    /// Clear faults instead of setting one.
    #[serde(default)]
    pub clear: bool,
}

/// The ack of an applied command.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FaultAck {
    /// Always true.
    pub ok: bool,
    /// Plant name.
    pub plant: String,
    /// What is in force from `from_k` on: δ per direction (0 = cleared).
    pub applied: BTreeMap<String, f64>,
    /// First sample with the change.
    pub from_k: u64,
    /// First sample without it again, with `duration_samples`.
    pub until_k: Option<u64>,
}

/// The `reply_err` payload of a refused command or query.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ErrorReply {
    /// Always false.
    pub ok: bool,
    /// What was wrong and what to change.
    pub error: String,
}

impl ErrorReply {
    /// An error reply.
    pub fn new(error: impl Into<String>) -> Self {
        Self {
            ok: false,
            error: error.into(),
        }
    }
}

/// `fdi/<plant>/alarm`: a change of detection state (published on changes only).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Alarm {
    /// Sample of the change.
    pub k: u64,
    /// Previous state ("healthy", "transient", "faulty", or null before the first window).
    pub from: Option<String>,
    /// New state.
    pub to: Option<String>,
    /// Isolated direction at that sample.
    pub direction: Option<String>,
    /// Model-based δ̂ at that sample.
    pub delta_model: Option<f64>,
    /// Network δ̂ at that sample.
    pub delta_ann: Option<f64>,
}
