//! The operators' alarm commands, `<prefix>/<plant>/control/alarm/<operator>`: acknowledge,
//! shelve, unshelve, out of service, in service ([`crate::service::alarm_book`]).
//!
//! The last chunk of the key names the operator. Under the router of `config/security/`
//! only the operator role may query these keys, and each operator user only with its own
//! name as that chunk, so the name the journal records is the authenticated one.
//!
//! Every member of a fleet receives the command (the client asks every queryable) and
//! applies it to its own book, so that a plant handed over keeps its state; only the
//! plant's owner answers. Each action is journaled with who and when before the answer;
//! alarms that a shelve kept off the bus and that are still active are announced when
//! the silence ends.

use std::sync::Arc;
use std::time::SystemTime;

use zenoh::Session;
use zenoh::bytes::Encoding;
use zenoh::qos::CongestionControl;
use zenoh::query::Query;

use crate::message::{Alarm, AlarmCommand, AlarmCommandReply, OperatorAction, Schema, names};
use crate::service::journal::ms_of;
use crate::service::keys::{self, PlantKeys};
use crate::service::{reply_error, reply_json};

use super::registry::Shared;

/// Answer one operator command.
pub(super) async fn answer(q: &Query, shared: &Arc<Shared>, session: &Session, prefix: &str) {
    let key = q.key_expr().as_str().to_string();
    let Some((plant, operator)) = keys::alarm_control_of(prefix, &key) else {
        return reply_error(
            q,
            format!("{key}: not <prefix>/<plant>/control/alarm/<operator>"),
        )
        .await;
    };
    for (what, name) in [("plant", plant), ("operator", operator)] {
        if let Err(e) = names::check_name(name) {
            return reply_error(q, format!("{what} '{name}': {e}")).await;
        }
    }
    let command = match parse(q) {
        Ok(c) => c,
        Err(reason) => {
            shared.book.refuse();
            return reply_error(q, reason).await;
        }
    };
    let owner = shared.fleet.owns(&shared.id, plant);
    let now_ms = ms_of(SystemTime::now()) as u64;
    match shared.book.apply(plant, &command, operator, now_ms) {
        Err(reason) => {
            if owner {
                reply_error(q, format!("plant {plant}: {reason}")).await;
            }
        }
        Ok(applied) => {
            tracing::info!(plant, operator, action = applied.action.action.as_str(), ids = ?applied.acknowledged, "alarm command");
            journal(shared, &applied.action);
            announce(session, shared, prefix, plant, applied.announce).await;
            if owner {
                let reply = AlarmCommandReply {
                    schema: Schema,
                    ok: true,
                    plant: plant.to_string(),
                    action: command.action,
                    by: operator.to_string(),
                    time_ms: now_ms,
                    diagnoser: shared.id.clone(),
                    acknowledged: applied.acknowledged,
                    suppression: applied.suppression,
                    alarms: applied.alarms,
                };
                reply_json(q, &key, &reply).await;
            }
        }
    }
}

fn parse(q: &Query) -> Result<AlarmCommand, String> {
    let Some(payload) = q.payload() else {
        return Err(
            "an alarm command needs a JSON payload, e.g. {\"action\":\"ack\",\"id\":24}".into(),
        );
    };
    if payload.len() > AlarmCommand::MAX_BYTES {
        return Err(format!(
            "alarm command of {} bytes: at most {}",
            payload.len(),
            AlarmCommand::MAX_BYTES
        ));
    }
    let command: AlarmCommand =
        serde_json::from_slice(&payload.to_bytes()).map_err(|e| format!("alarm command: {e}"))?;
    if let Some(note) = &command.note
        && note.chars().any(char::is_control)
    {
        return Err("alarm command: the note holds control characters".into());
    }
    Ok(command)
}

fn journal(shared: &Shared, action: &OperatorAction) {
    if let Some(j) = &shared.journal {
        j.record_action(action);
    }
}

/// End the shelves that ran out: journal each and announce its alarms.
pub(super) async fn expire(session: &Session, shared: &Arc<Shared>, prefix: &str) {
    let now_ms = ms_of(SystemTime::now()) as u64;
    for e in shared.book.expire(now_ms) {
        tracing::info!(plant = %e.action.plant, "shelve ran out");
        journal(shared, &e.action);
        let plant = e.action.plant.clone();
        announce(session, shared, prefix, &plant, e.announce).await;
    }
}

/// Publish the active alarms of `plant` that its silence kept off the bus (journaled
/// again, as published).
async fn announce(
    session: &Session,
    shared: &Shared,
    prefix: &str,
    plant: &str,
    alarms: Vec<Alarm>,
) {
    if alarms.is_empty() {
        return;
    }
    let key = PlantKeys::new(prefix, plant).alarm();
    for alarm in alarms {
        let body = match crate::service::encode("alarm", &alarm) {
            Ok(b) => b,
            Err(e) => {
                tracing::warn!(plant, error = %e, "alarm not announced");
                continue;
            }
        };
        if let Some(j) = &shared.journal {
            j.record(plant, &alarm, &body, true);
        }
        if let Err(e) = session
            .put(&key, body)
            .encoding(Encoding::APPLICATION_JSON)
            .congestion_control(CongestionControl::Block)
            .await
        {
            tracing::warn!(plant, error = %e, "alarm not announced");
        }
    }
}
