//! `<prefix>/<plant>/alarms`: the alarm history a diagnoser's journal holds.

use serde::{Deserialize, Serialize};

use super::{Alarm, Schema};

/// One alarm as the diagnoser journaled it before publishing it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JournalEntry {
    /// Its place in the diagnoser's journal (increasing; the paging cursor).
    pub seq: u64,
    /// The plant of the alarm.
    pub plant: String,
    /// When it was written (ms since the Unix epoch, the diagnoser's clock).
    pub time_ms: u64,
    /// Whether it went on the bus (false: its plant was shelved or out of service).
    #[serde(default = "published")]
    pub published: bool,
    /// The alarm as it was published (or would have been).
    pub alarm: Alarm,
}

fn published() -> bool {
    true
}

/// One reply to a history query: one diagnoser's entries of one plant in one page,
/// oldest first. A query over several plants gets one reply per plant of the page
/// (each with the page's `next`), a query no entry matches one reply without entries.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AlarmHistory {
    /// Message schema version.
    #[serde(default)]
    pub schema: Schema,
    /// The diagnoser whose journal answered.
    pub diagnoser: String,
    /// The plant (the query's plant chunk, possibly a wildcard, when there are no
    /// entries).
    pub plant: String,
    /// The entries.
    pub entries: Vec<JournalEntry>,
    /// Ask again with `after=<next>` for the next page; null on the last page.
    pub next: Option<u64>,
}
