//! The workers' way out. Each worker hands its encoded estimates and alarms to its own
//! publisher thread through a bounded outbox, and the publisher thread puts them on
//! zenoh with congestion control `Block` (lossless towards every subscriber).
//!
//! Why a thread between them: `Block` waits for room in the transmission queue of the
//! slowest subscriber's link. Put from the worker, a subscriber that reads slowly (a
//! starved process, a slow link) would hold the worker, the worker's queue would fill,
//! and every sample would end up older than the latency budget — a slow reader would
//! stop the diagnosis of every plant. With the outbox the worker never waits for
//! subscribers: an Estimate that finds the outbox full (more than [`OUTBOX_MESSAGES`]
//! messages or [`OUTBOX_BYTES`] bytes waiting) is dropped and counted as `unsent` in its
//! plant's counters, while identification, detection, the alarms and the status go on.
//!
//! An Estimate still waiting in the outbox when it is older than the latency budget
//! (counted from when it was made) is dropped too and counted as `unsent`: the budget
//! bounds what a reader sees, not only what the workers start on.
//!
//! Alarms are never dropped: the worker waits for room for them (alarms are rare
//! events; the wait is bounded by zenoh's own `Block` timeout on the stalled link). An
//! alarm goes through the same outbox as the estimates, so a subscriber sees a plant's
//! estimates and alarms in the order they were made.
//!
//! The journal ([`crate::service::journal`]) is written by the publisher thread, not
//! the worker: it takes every message waiting in the outbox at once, writes the alarms
//! among them in one transaction, then puts them in order. An alarm is on disk before
//! it is on the bus, and a storm of alarms (every plant changing state at once) costs
//! one commit per batch, not one per alarm, and never holds the diagnosis
//! (`scripts/alarm_storm.sh`; docs/service.md *The alarm journal*).

use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant, SystemTime};

use zenoh::Session;
use zenoh::Wait;
use zenoh::bytes::Encoding;
use zenoh::key_expr::KeyExpr;
use zenoh::qos::CongestionControl;

use crate::message::Alarm;
use crate::service::alarm_book::AlarmBook;
use crate::service::journal::{Pending, SharedJournal, ms_of};
use crate::service::stats::PlantEntry;

/// Most messages waiting in one worker's outbox: 200 ms of a publisher thread's 10 000
/// messages/s, room for a journal commit's wait in an alarm storm (256 was 25 ms, and
/// `scripts/alarm_storm.sh --rate-hz 20` lost up to 389 estimates to it); the latency
/// budget, not this count, bounds how old a waiting estimate gets.
pub const OUTBOX_MESSAGES: usize = 2048;

/// Most payload bytes waiting in one worker's outbox (batches make large messages).
pub const OUTBOX_BYTES: usize = 16 << 20;

/// One message for the publisher thread.
struct Outgoing {
    key: KeyExpr<'static>,
    body: Vec<u8>,
    plant: Arc<PlantEntry>,
    what: &'static str,
    /// Estimates in the message (0 for an alarm: never dropped for its age).
    estimates: u64,
    made: Instant,
    /// An alarm: it, to journal, and whether it goes on the bus (false: its plant is
    /// silenced, journaled only).
    alarm: Option<(Alarm, bool)>,
}

/// A worker's end of its outbox.
pub(super) struct Outbox {
    tx: flume::Sender<Outgoing>,
    /// Payload bytes waiting (taken off by the publisher thread once put).
    bytes: Arc<AtomicUsize>,
    max_bytes: usize,
    /// Whether the publisher thread journals the alarms.
    journaled: bool,
    /// The alarms' lifecycle: whether an alarm is published (its plant not silenced).
    book: Arc<AlarmBook>,
}

impl Outbox {
    /// An outbox of at most `max_messages` messages and `max_bytes` bytes, and the
    /// publisher thread that empties it onto `session`, dropping estimates older than
    /// `max_age` when their turn comes. The thread ends once the outbox is dropped and
    /// emptied.
    pub(super) fn start(
        session: Session,
        name: String,
        (max_messages, max_bytes): (usize, usize),
        max_age: Option<Duration>,
        journal: Option<Arc<SharedJournal>>,
        book: Arc<AlarmBook>,
    ) -> std::io::Result<(Self, std::thread::JoinHandle<()>)> {
        let (tx, rx) = flume::bounded::<Outgoing>(max_messages.max(1));
        let bytes = Arc::new(AtomicUsize::new(0));
        let waiting = bytes.clone();
        let journaled = journal.is_some();
        let most = max_messages.max(1);
        let thread = std::thread::Builder::new().name(name).spawn(move || {
            publish_all(&session, &rx, &waiting, max_age, journal.as_deref(), most)
        })?;
        Ok((
            Self {
                tx,
                bytes,
                max_bytes,
                journaled,
                book,
            },
            thread,
        ))
    }

    /// Queue `n` encoded estimates of `plant` (one message: an object, or an array for
    /// a batch), copied from the reused buffer `body`; when the outbox is full they are
    /// dropped and counted as the plant's `unsent`.
    pub(super) fn estimates(
        &self,
        key: &KeyExpr<'static>,
        body: &[u8],
        plant: &Arc<PlantEntry>,
        n: u64,
        what: &'static str,
    ) {
        let len = body.len();
        // One message larger than the whole outbox still goes when the outbox is empty.
        let before = self.bytes.fetch_add(len, Ordering::AcqRel);
        if before > 0 && before + len > self.max_bytes {
            self.bytes.fetch_sub(len, Ordering::AcqRel);
            plant.stats.unsent(n);
            return;
        }
        let message = Outgoing {
            key: key.clone(),
            body: body.to_vec(),
            plant: plant.clone(),
            what,
            estimates: n,
            made: Instant::now(),
            alarm: None,
        };
        if let Err(e) = self.tx.try_send(message) {
            self.bytes.fetch_sub(len, Ordering::AcqRel);
            plant.stats.unsent(n);
            if matches!(e, flume::TrySendError::Disconnected(_)) {
                tracing::warn!(plant = %plant.name, "publisher thread gone: {what} not published");
            }
        }
    }

    /// Queue `alarm` of `plant` (encoded: `body`) to be journaled and published, waiting
    /// for room (alarms are not dropped); an alarm of a silenced plant is journaled
    /// only.
    pub(super) fn alarm(
        &self,
        key: &KeyExpr<'static>,
        alarm: &Alarm,
        body: Vec<u8>,
        plant: &Arc<PlantEntry>,
    ) {
        let publish = self
            .book
            .on_alarm(&plant.name, alarm, ms_of(SystemTime::now()) as u64);
        if !publish && !self.journaled {
            return;
        }
        let len = body.len();
        self.bytes.fetch_add(len, Ordering::AcqRel);
        let message = Outgoing {
            key: key.clone(),
            body,
            plant: plant.clone(),
            what: "alarm",
            estimates: 0,
            made: Instant::now(),
            alarm: Some((alarm.clone(), publish)),
        };
        if self.tx.send(message).is_err() {
            self.bytes.fetch_sub(len, Ordering::AcqRel);
            tracing::warn!(plant = %plant.name, "publisher thread gone: alarm not published");
        }
    }
}

/// The publisher thread: take what waits in the outbox (at most `most` messages),
/// journal its alarms in one transaction, put every message in order; until the outbox
/// is dropped and empty. Estimates older than `max_age` are counted as unsent instead,
/// alarms of a silenced plant are journaled only.
fn publish_all(
    session: &Session,
    rx: &flume::Receiver<Outgoing>,
    waiting: &AtomicUsize,
    max_age: Option<Duration>,
    journal: Option<&SharedJournal>,
    most: usize,
) {
    let mut batch: Vec<Outgoing> = Vec::with_capacity(most);
    while let Ok(first) = rx.recv() {
        batch.push(first);
        while batch.len() < most {
            match rx.try_recv() {
                Ok(m) => batch.push(m),
                Err(_) => break,
            }
        }
        if let Some(journal) = journal
            && batch.iter().any(|m| m.alarm.is_some())
        {
            let pending: Vec<Pending<'_>> = batch
                .iter()
                .filter_map(|m| {
                    m.alarm.as_ref().map(|(alarm, published)| Pending {
                        plant: &m.plant.name,
                        alarm,
                        body: &m.body,
                        published: *published,
                    })
                })
                .collect();
            journal.record_batch(&pending);
        }
        for m in batch.drain(..) {
            put(session, m, waiting, max_age);
        }
    }
}

/// Put one message (or count it: an estimate too old, an alarm journaled only).
fn put(session: &Session, m: Outgoing, waiting: &AtomicUsize, max_age: Option<Duration>) {
    let Outgoing {
        key,
        body,
        plant,
        what,
        estimates,
        made,
        alarm,
    } = m;
    {
        let len = body.len();
        if alarm.as_ref().is_some_and(|(_, published)| !published) {
            waiting.fetch_sub(len, Ordering::AcqRel);
            return;
        }
        if estimates > 0 && max_age.is_some_and(|age| made.elapsed() > age) {
            waiting.fetch_sub(len, Ordering::AcqRel);
            plant.stats.unsent(estimates);
            return;
        }
        let put = session
            .put(&key, body)
            .encoding(Encoding::APPLICATION_JSON)
            .congestion_control(CongestionControl::Block)
            .wait();
        waiting.fetch_sub(len, Ordering::AcqRel);
        if let Err(e) = put {
            tracing::warn!(plant = %plant.name, error = %e, "publish {what} failed");
        }
    }
}
