//! The wire contract: every payload that markov-fdi publishes, takes or answers, as one
//! typed struct each (`Serialize + Deserialize`), in one place. The service encodes and
//! decodes these, the client library ([`crate::service::client`]) and the CLI parse
//! them, and the README's message tables are checked against them by a test.
//!
//! | topic or reply | type |
//! |---|---|
//! | `<prefix>/<plant>/io` | [`IoSample`] (or a batch, [`crate::service::wire`]) |
//! | `<prefix>/<plant>/truth` | [`Truth`] |
//! | `<prefix>/<plant>/control/fault` query / reply / `reply_err` | [`FaultCommand`] / [`FaultAck`] / [`ErrorReply`] |
//! | `<prefix>/<plant>/estimate` | [`Estimate`] (an array of them for a batch) |
//! | `<prefix>/<plant>/alarm` | [`Alarm`] |
//! | `<prefix>/<plant>/status/plant` | [`PlantStatus`] |
//! | `<prefix>/<plant>/status/diagnoser` | [`PlantCounters`] |
//! | `<prefix>/_diagnoser/<id>/status` | [`DiagnoserStatus`] |
//! | `<prefix>/<plant>/alarms` (a diagnoser's journal) | [`AlarmHistory`] |
//!
//! Every message carries `"schema": 1` ([`SCHEMA_VERSION`]). A reader takes a message
//! without the field as the current version (writers before the field existed) and
//! refuses any other version with a reason, so that a changed contract fails loudly at
//! the first message instead of being misread.
//!
//! The module holds data only: no zenoh, no I/O. The detection vocabulary that the
//! messages share with the model file ([`HealthState`], [`Thresholds`]) lives here too,
//! so that the estimator, the service and the model file all depend on this room and it
//! on none of them. So does the rule for the names that become key chunks (plant
//! names, diagnoser ids, prefix chunks: [`names`]), which the configuration, the
//! command line and the service all apply.

mod control;
mod detection;
mod estimate;
mod history;
mod io;
mod lifecycle;
pub mod names;
mod status;

use serde::{Deserialize, Deserializer, Serialize, Serializer};

pub use control::{DeltaValue, ErrorReply, FaultAck, FaultCommand};
pub use detection::{Alarm, AlarmEvent, DetectionRule, HealthState, Thresholds};
pub use estimate::{Estimate, MatrixList, WindowReset};
pub use history::{AlarmHistory, JournalEntry};
pub use io::{IoSample, Truth};
pub use lifecycle::{
    AlarmAction, AlarmCommand, AlarmCommandReply, AlarmCounts, AlarmList, AlarmRecord, AlarmState,
    OperatorAction, Suppression, SuppressionKind,
};
pub use status::{
    Counts, DiagnoserStatus, FleetMember, FleetStatus, JournalStatus, ModelInfo, PlantCounters,
    PlantStatus, Totals,
};

/// The version of the message schema this build reads and writes.
pub const SCHEMA_VERSION: u32 = 1;

/// The `schema` field of every message: written as [`SCHEMA_VERSION`]; read as any
/// absent field (the current version) or exactly [`SCHEMA_VERSION`], and refused with a
/// reason otherwise.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash)]
pub struct Schema;

impl Serialize for Schema {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_u32(SCHEMA_VERSION)
    }
}

impl<'de> Deserialize<'de> for Schema {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let v = u64::deserialize(d)?;
        check_schema(v).map_err(serde::de::Error::custom)
    }
}

/// `Ok` for the version this build speaks, or the reason it cannot read `v`.
///
/// # Errors
/// A message naming both versions.
pub fn check_schema(v: u64) -> Result<Schema, String> {
    if v == u64::from(SCHEMA_VERSION) {
        Ok(Schema)
    } else {
        Err(format!(
            "schema version {v} is not supported: this build reads and writes version {SCHEMA_VERSION}"
        ))
    }
}

#[cfg(test)]
mod tests;
