//! A client of the service for Rust programs: send fault commands to a plant, follow
//! estimates and alarms, and read status — each message parsed into its
//! [`crate::message`] type. `markov-fdi inject` and `watch`, the demo and the tests use
//! it; a program of your own can too:
//!
//! ```no_run
//! # async fn f(session: zenoh::Session) -> Result<(), Box<dyn std::error::Error>> {
//! use markov_fdi::message::FaultCommand;
//! use markov_fdi::service::client::{Client, Event};
//! use std::time::Duration;
//!
//! let client = Client::new(session, "fdi")?;
//! let mut watch = client.watch("p1").await?;
//! let ack = client
//!     .inject("p1", &FaultCommand::set("a_row1", 0.3), Duration::from_secs(5))
//!     .await?;
//! while let Some(event) = watch.next().await {
//!     if let Event::Estimates { estimates, .. } = event {
//!         if estimates.iter().any(|e| e.k > ack.from_k + 30) {
//!             break;
//!         }
//!     }
//! }
//! # Ok(()) }
//! ```

use std::collections::BTreeMap;
use std::time::Duration;

use zenoh::Session;
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::Subscriber;
use zenoh::sample::Sample;

use super::keys::{self, PlantKeys, check_name, check_prefix};
use super::{ServiceError, encode, zenoh_err};
use crate::message::{
    Alarm, AlarmCommand, AlarmCommandReply, AlarmHistory, DiagnoserStatus, ErrorReply, Estimate,
    FaultAck, FaultCommand, JournalEntry, PlantStatus, Truth,
};

/// Why a query got no usable answer.
#[derive(Debug, thiserror::Error)]
pub enum QueryError {
    /// The other side refused, with its reason ([`ErrorReply`]).
    #[error("{key} refused: {reason}")]
    Refused {
        /// The key asked.
        key: String,
        /// The reason given.
        reason: String,
    },
    /// Nobody answered in time.
    #[error("no answer on {key} within {timeout_ms} ms")]
    NoAnswer {
        /// The key asked.
        key: String,
        /// The time waited.
        timeout_ms: u128,
    },
    /// An answer came that is not the expected message.
    #[error("unreadable answer on {key}: {reason}")]
    BadReply {
        /// The key asked.
        key: String,
        /// What was wrong with it.
        reason: String,
    },
    /// zenoh, a name or the encoding failed.
    #[error(transparent)]
    Service(#[from] ServiceError),
}

/// One thing seen by a [`Watch`].
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    /// The estimates of one io message (one, or one per sample of a batch).
    Estimates {
        /// Plant name.
        plant: String,
        /// The key they came on.
        key: String,
        /// The estimates, in sample order.
        estimates: Vec<Estimate>,
    },
    /// A change of detection state.
    Alarm {
        /// Plant name.
        plant: String,
        /// The key it came on.
        key: String,
        /// The alarm (boxed: it is the largest event by far).
        alarm: Box<Alarm>,
    },
    /// The δ in force at a simulated plant's sample ([`Client::watch_with_truth`] only).
    Truth {
        /// Plant name.
        plant: String,
        /// The key it came on.
        key: String,
        /// The truth.
        truth: Truth,
    },
    /// A message on an estimate, alarm or truth key that is not a valid message of this
    /// schema: reported, not dropped silently.
    Unreadable {
        /// The key it came on.
        key: String,
        /// Why it could not be read.
        reason: String,
    },
}

/// A subscription to the estimates and alarms of one plant or of all (`"*"`).
pub struct Watch {
    prefix: String,
    estimates: Subscriber<FifoChannelHandler<Sample>>,
    alarms: Subscriber<FifoChannelHandler<Sample>>,
    truth: Option<Subscriber<FifoChannelHandler<Sample>>>,
}

impl Watch {
    /// The next event; `None` once the session is closed.
    pub async fn next(&mut self) -> Option<Event> {
        tokio::select! {
            s = self.alarms.recv_async() => s.ok().map(|s| {
                self.event(&s, |b| serde_json::from_slice(b), |plant, key, alarm| {
                    Event::Alarm { plant, key, alarm: Box::new(alarm) }
                })
            }),
            s = self.estimates.recv_async() => s.ok().map(|s| {
                self.event(&s, parse_estimates, |plant, key, estimates| {
                    Event::Estimates { plant, key, estimates }
                })
            }),
            s = async {
                match &self.truth {
                    Some(t) => t.recv_async().await,
                    None => std::future::pending().await,
                }
            } => s.ok().map(|s| {
                self.event(&s, |b| serde_json::from_slice(b), |plant, key, truth| {
                    Event::Truth { plant, key, truth }
                })
            }),
        }
    }

    /// The event of sample `s`: `parse` reads its payload, `make` wraps the message
    /// with the plant and the key; an unreadable payload is an [`Event::Unreadable`].
    fn event<T>(
        &self,
        s: &Sample,
        parse: impl FnOnce(&[u8]) -> Result<T, serde_json::Error>,
        make: impl FnOnce(String, String, T) -> Event,
    ) -> Event {
        let key = s.key_expr().to_string();
        match parse(&s.payload().to_bytes()) {
            // The subscribed keys are <prefix>/<plant>/…: the plant is always found.
            Ok(m) => make(
                keys::plant_of(&self.prefix, &key)
                    .unwrap_or("?")
                    .to_string(),
                key,
                m,
            ),
            Err(e) => Event::Unreadable {
                key,
                reason: e.to_string(),
            },
        }
    }
}

/// The payload of an estimate key: one Estimate, or an array of them (a batch).
///
/// # Errors
/// serde_json's reason when it is neither.
pub fn parse_estimates(payload: &[u8]) -> Result<Vec<Estimate>, serde_json::Error> {
    let first = payload.iter().find(|b| !b.is_ascii_whitespace());
    if first == Some(&b'[') {
        serde_json::from_slice(payload)
    } else {
        serde_json::from_slice(payload).map(|e| vec![e])
    }
}

/// Where a replay of the journals' alarm history meets the live alarms (`watch
/// --since`): subscribe first, then read the history, and let this drop the live alarms
/// the history already gave. An alarm is journaled before it is published, so none
/// falls between the two: journaled after the history was read, it is published after
/// the subscription.
#[derive(Debug, Default)]
pub struct AlarmSeam {
    seen: std::collections::HashSet<AlarmIdentity>,
}

/// What tells one published alarm from another: its plant, sample, event, id and maker.
type AlarmIdentity = (String, u64, &'static str, Option<u64>, Option<String>);

impl AlarmSeam {
    fn identity(plant: &str, a: &Alarm) -> AlarmIdentity {
        (
            plant.to_string(),
            a.k,
            a.event.as_str(),
            a.id,
            a.diagnoser.as_deref().map(str::to_string),
        )
    }

    /// Note an alarm of the history.
    pub fn replayed(&mut self, plant: &str, alarm: &Alarm) {
        self.seen.insert(Self::identity(plant, alarm));
    }

    /// Whether a live alarm is new (false: the history gave it already).
    pub fn is_new(&mut self, plant: &str, alarm: &Alarm) -> bool {
        !self.seen.remove(&Self::identity(plant, alarm))
    }
}

/// A client on an open zenoh session, for the plants and diagnosers under one prefix.
#[derive(Clone)]
pub struct Client {
    session: Session,
    prefix: String,
}

impl Client {
    /// A client for `prefix` on `session`.
    ///
    /// # Errors
    /// [`ServiceError::Name`] for a bad prefix.
    pub fn new(session: Session, prefix: &str) -> Result<Self, ServiceError> {
        check_prefix(prefix)?;
        Ok(Self {
            session,
            prefix: prefix.to_string(),
        })
    }

    /// The session.
    pub fn session(&self) -> &Session {
        &self.session
    }

    /// Send `command` to `plant` and wait for its answer.
    ///
    /// # Errors
    /// [`QueryError::Refused`] with the plant's reason (the plant is then unchanged),
    /// [`QueryError::NoAnswer`] after `timeout`, or another [`QueryError`].
    pub async fn inject(
        &self,
        plant: &str,
        command: &FaultCommand,
        timeout: Duration,
    ) -> Result<FaultAck, QueryError> {
        self.inject_raw(plant, encode("fault command", command)?, timeout)
            .await
    }

    /// Send `payload` as the command (for testing the plant's checks with text that
    /// is not a valid [`FaultCommand`]).
    ///
    /// # Errors
    /// As [`Client::inject`].
    pub async fn inject_raw(
        &self,
        plant: &str,
        payload: Vec<u8>,
        timeout: Duration,
    ) -> Result<FaultAck, QueryError> {
        check_name("plant", plant)?;
        let key = PlantKeys::new(&self.prefix, plant).control_fault();
        self.query(&key, Some(payload), timeout).await
    }

    /// The status of `plant` (its `status/plant` queryable).
    ///
    /// # Errors
    /// As [`Client::inject`].
    pub async fn plant_status(
        &self,
        plant: &str,
        timeout: Duration,
    ) -> Result<PlantStatus, QueryError> {
        check_name("plant", plant)?;
        let key = PlantKeys::new(&self.prefix, plant).plant_status();
        self.query(&key, None, timeout).await
    }

    /// The status of diagnoser `id`; `parameters` as in the README (`plants=none`,
    /// `plants_prefix=P`, joined by `;`), or empty.
    ///
    /// # Errors
    /// As [`Client::inject`].
    pub async fn diagnoser_status(
        &self,
        id: &str,
        parameters: &str,
        timeout: Duration,
    ) -> Result<DiagnoserStatus, QueryError> {
        check_name("diagnoser id", id)?;
        let mut key = keys::diagnoser_status(&self.prefix, id);
        if !parameters.is_empty() {
            key = format!("{key}?{parameters}");
        }
        self.query(&key, None, timeout).await
    }

    /// The alarms that the diagnosers' journals hold for `plant` (or every plant with
    /// `"*"`), written at or after `since_ms` (ms since the Unix epoch), oldest first:
    /// every page of every diagnoser that answers within `timeout` (per page).
    ///
    /// # Errors
    /// [`QueryError`] for a bad name, a refused query or an unreadable reply; no answer
    /// at all (no diagnoser keeps a journal) is an empty history.
    pub async fn alarm_history(
        &self,
        plant: &str,
        since_ms: u64,
        timeout: Duration,
    ) -> Result<Vec<JournalEntry>, QueryError> {
        if plant != "*" {
            check_name("plant", plant)?;
        }
        let key = PlantKeys::new(&self.prefix, plant).alarms();
        let mut out = Vec::new();
        // (diagnoser, after) still to ask; None: the first query, to every diagnoser.
        let mut asks: Vec<Option<(String, u64)>> = vec![None];
        let mut pages = 0usize;
        while let Some(ask) = asks.pop() {
            pages += 1;
            if pages > 100_000 {
                break; // a diagnoser that pages without end
            }
            let selector = match &ask {
                None => format!("{key}?since={since_ms}"),
                Some((d, after)) => format!("{key}?since={since_ms}&diagnoser={d}&after={after}"),
            };
            let replies = self
                .session
                .get(selector)
                .consolidation(zenoh::query::ConsolidationMode::None)
                .timeout(timeout)
                .await
                .map_err(zenoh_err("query alarm history"))?;
            // One next per diagnoser and page (the page's replies, one per plant, all
            // carry it).
            let mut next = BTreeMap::<String, u64>::new();
            while let Ok(reply) = replies.recv_async().await {
                match reply.result() {
                    Ok(sample) => {
                        let h: AlarmHistory = serde_json::from_slice(&sample.payload().to_bytes())
                            .map_err(|e| QueryError::BadReply {
                                key: key.clone(),
                                reason: e.to_string(),
                            })?;
                        if let Some(n) = h.next {
                            next.insert(h.diagnoser.clone(), n);
                        }
                        out.extend(h.entries);
                    }
                    Err(err) => {
                        let reason = refusal(err);
                        return Err(QueryError::Refused { key, reason });
                    }
                }
            }
            asks.extend(next.into_iter().map(Some));
        }
        out.sort_by(|a, b| {
            (a.time_ms, &a.alarm.diagnoser, a.seq).cmp(&(b.time_ms, &b.alarm.diagnoser, b.seq))
        });
        Ok(out)
    }

    /// Send an alarm command (acknowledge, shelve, ...) on `plant` as `operator`, to every
    /// diagnoser (each member of a fleet applies it; the plant's owner answers).
    ///
    /// # Errors
    /// [`QueryError::Refused`] with the diagnoser's reason (nothing changed),
    /// [`QueryError::NoAnswer`] when no diagnoser serves the plant (or the router's
    /// access control let the command through to none), or another [`QueryError`].
    pub async fn alarm_command(
        &self,
        plant: &str,
        operator: &str,
        command: &AlarmCommand,
        timeout: Duration,
    ) -> Result<AlarmCommandReply, QueryError> {
        check_name("plant", plant)?;
        check_name("operator", operator)?;
        let key = PlantKeys::new(&self.prefix, plant).control_alarm(operator);
        let replies = self
            .session
            .get(&key)
            .target(zenoh::query::QueryTarget::All)
            .consolidation(zenoh::query::ConsolidationMode::None)
            .payload(encode("alarm command", command)?)
            .timeout(timeout)
            .await
            .map_err(zenoh_err("alarm command"))?;
        let reply = tokio::time::timeout(timeout + Duration::from_secs(1), replies.recv_async())
            .await
            .ok()
            .and_then(Result::ok)
            .ok_or_else(|| QueryError::NoAnswer {
                key: key.clone(),
                timeout_ms: timeout.as_millis(),
            })?;
        match reply.result() {
            Ok(sample) => serde_json::from_slice(&sample.payload().to_bytes()).map_err(|e| {
                QueryError::BadReply {
                    key,
                    reason: e.to_string(),
                }
            }),
            Err(err) => Err(QueryError::Refused {
                key,
                reason: refusal(err),
            }),
        }
    }

    /// Follow the estimates and alarms of `plant`, or of every plant with `"*"`.
    ///
    /// # Errors
    /// [`ServiceError`] for a bad name or when zenoh cannot subscribe.
    pub async fn watch(&self, plant: &str) -> Result<Watch, ServiceError> {
        self.watch_inner(plant, false).await
    }

    /// [`Client::watch`], and the truth a simulated plant publishes with every sample
    /// (`<prefix>/<plant>/truth`) as [`Event::Truth`].
    ///
    /// # Errors
    /// As [`Client::watch`].
    pub async fn watch_with_truth(&self, plant: &str) -> Result<Watch, ServiceError> {
        self.watch_inner(plant, true).await
    }

    async fn watch_inner(&self, plant: &str, truth: bool) -> Result<Watch, ServiceError> {
        if plant != "*" {
            check_name("plant", plant)?;
        }
        let keys = PlantKeys::new(&self.prefix, plant);
        let estimates = self
            .session
            .declare_subscriber(keys.estimate())
            .await
            .map_err(zenoh_err("subscribe to estimates"))?;
        let alarms = self
            .session
            .declare_subscriber(keys.alarm())
            .await
            .map_err(zenoh_err("subscribe to alarms"))?;
        let truth = if truth {
            Some(
                self.session
                    .declare_subscriber(keys.truth())
                    .await
                    .map_err(zenoh_err("subscribe to truth"))?,
            )
        } else {
            None
        };
        Ok(Watch {
            prefix: self.prefix.clone(),
            estimates,
            alarms,
            truth,
        })
    }

    /// One query answered by one message of type `T` (or an [`ErrorReply`]); the first
    /// answer counts.
    async fn query<T: serde::de::DeserializeOwned>(
        &self,
        selector: &str,
        payload: Option<Vec<u8>>,
        timeout: Duration,
    ) -> Result<T, QueryError> {
        let key = selector.split('?').next().unwrap_or(selector).to_string();
        let get = self.session.get(selector).timeout(timeout);
        let replies = match payload {
            Some(p) => get.payload(p).await,
            None => get.await,
        }
        .map_err(zenoh_err("query"))?;
        let no_answer = || QueryError::NoAnswer {
            key: key.clone(),
            timeout_ms: timeout.as_millis(),
        };
        // zenoh ends the reply channel at the query's timeout; the outer timeout is
        // only a guard with slack above it.
        let reply = tokio::time::timeout(timeout + Duration::from_secs(1), replies.recv_async())
            .await
            .map_err(|_| no_answer())?
            .map_err(|_| no_answer())?;
        match reply.result() {
            Ok(sample) => serde_json::from_slice(&sample.payload().to_bytes()).map_err(|e| {
                QueryError::BadReply {
                    key: key.clone(),
                    reason: e.to_string(),
                }
            }),
            Err(err) => Err(QueryError::Refused {
                key,
                reason: refusal(err),
            }),
        }
    }
}

/// The reason of an error reply: its [`ErrorReply`], or its bytes as text.
fn refusal(err: &zenoh::query::ReplyError) -> String {
    let bytes = err.payload().to_bytes();
    match serde_json::from_slice::<ErrorReply>(&bytes) {
        Ok(r) => r.error,
        Err(_) => String::from_utf8_lossy(&bytes).into_owned(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::message::AlarmEvent;

    #[test]
    fn the_seam_drops_a_live_alarm_the_history_gave_once_and_nothing_else() {
        let alarm = |k: u64, event: AlarmEvent| Alarm {
            k,
            event,
            id: Some(10),
            diagnoser: Some("d1".into()),
            ..Alarm::stale(k, None, None)
        };
        let mut seam = AlarmSeam::default();
        seam.replayed("p1", &alarm(10, AlarmEvent::Raise));
        seam.replayed("p1", &alarm(15, AlarmEvent::Update));
        // Journaled and published around the history query: given by both.
        assert!(!seam.is_new("p1", &alarm(15, AlarmEvent::Update)));
        // The same alarm of another plant, or the next event: new.
        assert!(seam.is_new("p2", &alarm(15, AlarmEvent::Update)));
        assert!(seam.is_new("p1", &alarm(20, AlarmEvent::Clear)));
        // Each replayed alarm is dropped once only.
        assert!(seam.is_new("p1", &alarm(15, AlarmEvent::Update)));
    }
}
