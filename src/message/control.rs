//! The control topic: fault commands, their acknowledgement, and the error reply of any
//! refused query.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::Schema;

/// A δ in a command: a JSON number, or a string such as "NaN" or "inf" (JSON has no
/// non-finite numbers; they are accepted as text only to be refused with a clear reason).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum DeltaValue {
    /// A number.
    Number(f64),
    /// Text.
    Text(String),
}

impl DeltaValue {
    /// The value as f64: a number, or text that parses as one (such as "NaN" or
    /// "inf", which the plant then refuses as not finite).
    ///
    /// # Errors
    /// Text that is not a number, with the reason.
    pub fn value(&self) -> Result<f64, String> {
        match self {
            DeltaValue::Number(v) => Ok(*v),
            DeltaValue::Text(s) => s
                .trim()
                .parse()
                .map_err(|_| format!("delta '{s}' is not a number")),
        }
    }

    /// A finite number as a number, anything else (NaN, inf, text) as text, so that
    /// the receiver sees what was asked and refuses it with its reason.
    pub fn from_text(text: &str) -> Self {
        match text.trim().parse::<f64>() {
            Ok(x) if x.is_finite() => DeltaValue::Number(x),
            _ => DeltaValue::Text(text.to_string()),
        }
    }
}

/// `<prefix>/<plant>/control/fault` query payload: set a fault, or clear faults.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaultCommand {
    /// Message schema version.
    #[serde(default)]
    pub schema: Schema,
    /// Direction name (required unless `clear` is true; with `clear`, only that one).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub direction: Option<String>,
    /// Magnitude.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub delta: Option<DeltaValue>,
    /// Clear the fault after this many samples (default: until changed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub duration_samples: Option<u64>,
    /// Clear faults instead of setting one.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub clear: bool,
}

impl FaultCommand {
    /// Set `direction` to `delta` (until changed).
    pub fn set(direction: impl Into<String>, delta: f64) -> Self {
        Self {
            direction: Some(direction.into()),
            delta: Some(DeltaValue::Number(delta)),
            ..Self::default()
        }
    }

    /// Clear every fault.
    pub fn clear_all() -> Self {
        Self {
            clear: true,
            ..Self::default()
        }
    }

    /// The same command, cleared again after `samples` samples.
    pub fn for_samples(mut self, samples: u64) -> Self {
        self.duration_samples = Some(samples);
        self
    }
}

/// The ack of an applied command.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FaultAck {
    /// Message schema version.
    #[serde(default)]
    pub schema: Schema,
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
    /// Set when the plant is unstable after the change (a δ outside the stable interval,
    /// allowed by `allow_unstable`): what will happen (it diverges and stops publishing).
    #[serde(default)]
    pub warning: Option<String>,
}

/// The `reply_err` payload of a refused command or query.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ErrorReply {
    /// Message schema version.
    #[serde(default)]
    pub schema: Schema,
    /// Always false.
    pub ok: bool,
    /// What was wrong and what to change.
    pub error: String,
}

impl ErrorReply {
    /// An error reply.
    pub fn new(error: impl Into<String>) -> Self {
        Self {
            schema: Schema,
            ok: false,
            error: error.into(),
        }
    }
}
