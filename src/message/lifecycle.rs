//! The alarm lifecycle (ISA-18.2 / IEC 62682): an operator acknowledges an alarm, shelves
//! a plant for a while or takes it out of service, through the privileged control key
//! `<prefix>/<plant>/control/alarm/<operator>`; the diagnoser answers with the state it
//! now holds and journals the action with who and when.

use serde::{Deserialize, Serialize};

use super::{Alarm, Schema};

/// What an operator does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AlarmAction {
    /// "Seen, I am on it": one alarm (`id`), or every unacknowledged alarm of the plant.
    Ack,
    /// Silence the plant's alarms for `for_s` seconds (it still diagnoses and journals).
    Shelve,
    /// End a shelve or an out-of-service before its time.
    Unshelve,
    /// Silence the plant's alarms until it is returned to service (maintenance).
    OutOfService,
    /// Return an out-of-service plant to service (as `unshelve`).
    InService,
    /// A shelve ran out (written by the diagnoser, never sent).
    Expire,
}

impl AlarmAction {
    /// Every action.
    pub const ALL: [AlarmAction; 6] = [
        AlarmAction::Ack,
        AlarmAction::Shelve,
        AlarmAction::Unshelve,
        AlarmAction::OutOfService,
        AlarmAction::InService,
        AlarmAction::Expire,
    ];

    /// The name used in messages.
    pub fn as_str(self) -> &'static str {
        match self {
            AlarmAction::Ack => "ack",
            AlarmAction::Shelve => "shelve",
            AlarmAction::Unshelve => "unshelve",
            AlarmAction::OutOfService => "out_of_service",
            AlarmAction::InService => "in_service",
            AlarmAction::Expire => "expire",
        }
    }
}

/// `<prefix>/<plant>/control/alarm/<operator>` query payload.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AlarmCommand {
    /// Message schema version.
    #[serde(default)]
    pub schema: Schema,
    /// What to do.
    pub action: AlarmAction,
    /// `ack`: the alarm (its id); absent: every unacknowledged alarm of the plant.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub id: Option<u64>,
    /// `shelve`: for how long, in seconds (required; at most the diagnoser's longest
    /// shelve).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub for_s: Option<u64>,
    /// Why (kept in the journal).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
}

impl AlarmCommand {
    /// Most bytes of an encoded command, on the bus and over HTTP (a note is short).
    pub const MAX_BYTES: usize = 4096;

    /// `action` without id, duration or note.
    pub fn new(action: AlarmAction) -> Self {
        Self {
            schema: Schema,
            action,
            id: None,
            for_s: None,
            note: None,
        }
    }
}

/// Why a plant's alarms are not published.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SuppressionKind {
    /// Shelved until `until_ms`.
    Shelved,
    /// Out of service until returned to service.
    OutOfService,
}

/// A plant's alarms silenced by an operator.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Suppression {
    /// The plant.
    pub plant: String,
    /// Shelved or out of service.
    pub kind: SuppressionKind,
    /// The operator who did it.
    pub by: String,
    /// Since when (ms since the Unix epoch).
    pub since_ms: u64,
    /// Until when (a shelve); null out of service.
    pub until_ms: Option<u64>,
    /// The operator's note.
    pub note: Option<String>,
}

/// An alarm's place in the lifecycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AlarmState {
    /// Active, not acknowledged (ISA-18.2 "unacknowledged").
    Unacknowledged,
    /// Active and acknowledged.
    Acknowledged,
    /// Cleared (returned to normal) before anyone acknowledged it.
    ClearedUnacknowledged,
    /// Cleared and acknowledged: over.
    Normal,
}

impl AlarmState {
    /// Every state.
    pub const ALL: [AlarmState; 4] = [
        AlarmState::Unacknowledged,
        AlarmState::Acknowledged,
        AlarmState::ClearedUnacknowledged,
        AlarmState::Normal,
    ];

    /// The name used in messages and metrics.
    pub fn as_str(self) -> &'static str {
        match self {
            AlarmState::Unacknowledged => "unacknowledged",
            AlarmState::Acknowledged => "acknowledged",
            AlarmState::ClearedUnacknowledged => "cleared_unacknowledged",
            AlarmState::Normal => "normal",
        }
    }

    /// The state of an alarm active or not, acknowledged or not.
    pub fn of(active: bool, acknowledged: bool) -> Self {
        match (active, acknowledged) {
            (true, false) => AlarmState::Unacknowledged,
            (true, true) => AlarmState::Acknowledged,
            (false, false) => AlarmState::ClearedUnacknowledged,
            (false, true) => AlarmState::Normal,
        }
    }
}

/// One alarm as the diagnoser keeps it: its lifecycle state and its last event.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AlarmRecord {
    /// The plant.
    pub plant: String,
    /// The alarm's id (the sample of its raise).
    pub id: u64,
    /// Its lifecycle state.
    pub state: AlarmState,
    /// When it was raised (ms since the Unix epoch; the journal's time after a restart).
    pub raised_ms: u64,
    /// When it cleared (ms), if it did.
    pub cleared_ms: Option<u64>,
    /// Who acknowledged it.
    pub acknowledged_by: Option<String>,
    /// When (ms).
    pub acknowledged_ms: Option<u64>,
    /// Whether its raise went on the bus (false: raised while the plant was shelved or
    /// out of service, journaled only).
    pub published: bool,
    /// Its last event (raise, update, clear or stale) with the evidence.
    pub last: Alarm,
}

/// The reply to an [`AlarmCommand`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AlarmCommandReply {
    /// Message schema version.
    #[serde(default)]
    pub schema: Schema,
    /// Always true.
    pub ok: bool,
    /// The plant.
    pub plant: String,
    /// What was done.
    pub action: AlarmAction,
    /// By whom (the operator chunk of the key).
    pub by: String,
    /// When (ms since the Unix epoch, the diagnoser's clock).
    pub time_ms: u64,
    /// The diagnoser that answered (the plant's owner).
    pub diagnoser: String,
    /// The ids acknowledged by this command (`ack`).
    pub acknowledged: Vec<u64>,
    /// The plant's suppression now in force (null: its alarms are published).
    pub suppression: Option<Suppression>,
    /// The plant's alarms that are not over, after the action.
    pub alarms: Vec<AlarmRecord>,
}

/// An operator's action as the journal holds it (and the alarm timeline draws it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OperatorAction {
    /// The plant.
    pub plant: String,
    /// What was done.
    pub action: AlarmAction,
    /// By whom.
    pub by: String,
    /// When (ms since the Unix epoch).
    pub time_ms: u64,
    /// `ack`: the ids acknowledged.
    #[serde(default)]
    pub ids: Vec<u64>,
    /// `shelve`: until when (ms).
    #[serde(default)]
    pub until_ms: Option<u64>,
    /// The note.
    #[serde(default)]
    pub note: Option<String>,
}

/// `GET /alarms` of the diagnoser's HTTP side and the `alarms` of its status: every alarm
/// not over, the latest ones over, and the plants silenced.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct AlarmList {
    /// Message schema version.
    #[serde(default)]
    pub schema: Schema,
    /// Alarms not over (active, or cleared and not acknowledged), oldest first.
    pub alarms: Vec<AlarmRecord>,
    /// The latest alarms over (cleared and acknowledged), newest first.
    pub recent: Vec<AlarmRecord>,
    /// The plants whose alarms are silenced, by name.
    pub suppressed: Vec<Suppression>,
    /// Whether this HTTP side takes alarm commands (`diagnose --http-operators`); false:
    /// read-only.
    #[serde(default)]
    pub commands: bool,
}

/// The diagnoser's alarms by lifecycle state (its status's `alarms`, `/metrics`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct AlarmCounts {
    /// Active, not acknowledged.
    pub unacknowledged: u64,
    /// Active and acknowledged.
    pub acknowledged: u64,
    /// Cleared, not acknowledged.
    pub cleared_unacknowledged: u64,
    /// Plants shelved.
    pub shelved: u64,
    /// Plants out of service.
    pub out_of_service: u64,
    /// Alarm events journaled but not published since the start (their plant silenced).
    pub unpublished: u64,
    /// Operator commands refused since the start (unreadable, or not applicable).
    pub refused_commands: u64,
    /// Alarms not over that the book let go because it held its most (10 000; the
    /// oldest cleared ones first); the journal still has them.
    #[serde(default)]
    pub dropped: u64,
}
