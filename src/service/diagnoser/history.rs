//! The queryable of the alarm journal, `<prefix>/<plant>/alarms`: a page of the alarms
//! this diagnoser journaled, selected by the query's parameters.
//!
//! Parameters (all optional): `since` and `until` (ms since the Unix epoch, written at
//! or after / before), `from_k` and `to_k` (k at or after / before), `event` (`raise`,
//! `update`, `clear` or `stale`), `after` (the previous page's `next`) and `limit` (page
//! size, 100 by default, at most [`MAX_PAGE`]), `diagnoser` (only that diagnoser
//! answers: the pages after the first go to the diagnoser whose `next` they follow). An
//! unreadable value is refused with the reason. The reply is one [`AlarmHistory`] per
//! plant of the page, on the plant's own key; every member of a fleet answers from its
//! own journal, so a client asks with consolidation off and follows each diagnoser's
//! `next`.

use std::collections::BTreeMap;
use std::sync::Arc;

use zenoh::key_expr::KeyExpr;
use zenoh::query::{Parameters, Query};

use crate::message::{AlarmEvent, AlarmHistory, JournalEntry, Schema};
use crate::service::journal::{HistoryQuery, MAX_PAGE, SharedJournal};
use crate::service::keys::{self, PlantKeys};
use crate::service::{reply_error, reply_json};

/// The page size when the query gives none.
pub const DEFAULT_PAGE: usize = 100;

/// The history query that `parameters` ask for, on plant `plant` (`None`: all).
///
/// # Errors
/// The reason, for a value that cannot be read.
pub(super) fn parse(
    parameters: &Parameters<'_>,
    plant: Option<&str>,
) -> Result<HistoryQuery, String> {
    let number = |name: &str| -> Result<Option<u64>, String> {
        parameters
            .get(name)
            .map(|v| {
                v.trim()
                    .parse::<u64>()
                    .map_err(|_| format!("{name}={v}: give a whole number"))
            })
            .transpose()
    };
    let event = match parameters.get("event") {
        None => None,
        Some(name) => Some(
            AlarmEvent::ALL
                .into_iter()
                .find(|e| e.as_str() == name)
                .ok_or_else(|| format!("event={name}: give raise, update, clear or stale"))?,
        ),
    };
    let limit = number("limit")?.map_or(DEFAULT_PAGE, |n| n as usize);
    if limit == 0 || limit > MAX_PAGE {
        return Err(format!("limit={limit}: give 1 to {MAX_PAGE}"));
    }
    Ok(HistoryQuery {
        plant: plant.map(str::to_string),
        since_ms: number("since")?,
        until_ms: number("until")?,
        from_k: number("from_k")?,
        to_k: number("to_k")?,
        event,
        after: number("after")?,
        limit,
    })
}

/// Answer one history query from `journal`.
pub(super) async fn answer(q: &Query, journal: &Arc<SharedJournal>, prefix: &str, id: &str) {
    if q.parameters().get("diagnoser").is_some_and(|d| d != id) {
        return; // a page of another diagnoser's journal
    }
    let key = q.key_expr().as_str().to_string();
    let Some(chunk) = keys::plant_of(prefix, &key) else {
        return reply_error(q, format!("{key}: not a plant's alarms key")).await;
    };
    let concrete = !chunk.contains(['*', '$']);
    let query = match parse(q.parameters(), concrete.then_some(chunk)) {
        Ok(query) => query,
        Err(reason) => return reply_error(q, reason).await,
    };
    let j = journal.clone();
    let page = match tokio::task::spawn_blocking(move || j.history(&query)).await {
        Ok(Ok(page)) => page,
        Ok(Err(e)) => return reply_error(q, e.to_string()).await,
        Err(e) => return reply_error(q, format!("history query failed: {e}")).await,
    };
    // A pattern other than `*` (e.g. `p*`): the plants it covers.
    let wanted = KeyExpr::try_from(key.as_str()).ok();
    let mut by_plant = BTreeMap::<String, Vec<JournalEntry>>::new();
    for e in page.entries {
        let plant_key = PlantKeys::new(prefix, &e.plant).alarms();
        let covered = concrete
            || chunk == "*"
            || KeyExpr::try_from(plant_key.as_str())
                .ok()
                .zip(wanted.as_ref())
                .is_some_and(|(k, w)| k.intersects(w));
        if covered {
            by_plant.entry(e.plant.clone()).or_default().push(e);
        }
    }
    if by_plant.is_empty() {
        let empty = AlarmHistory {
            schema: Schema,
            diagnoser: id.to_string(),
            plant: chunk.to_string(),
            entries: Vec::new(),
            next: page.next,
        };
        return reply_json(q, &key, &empty).await;
    }
    for (plant, entries) in by_plant {
        let reply = AlarmHistory {
            schema: Schema,
            diagnoser: id.to_string(),
            plant: plant.clone(),
            entries,
            next: page.next,
        };
        reply_json(q, &PlantKeys::new(prefix, &plant).alarms(), &reply).await;
    }
}
