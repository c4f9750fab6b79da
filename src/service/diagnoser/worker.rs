//! The worker threads: each owns the Estimators of its plants, decodes their messages,
//! runs the pipeline and publishes the estimates and alarms.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use zenoh::key_expr::KeyExpr;

use crate::config::Config;
use crate::estimator::model_file::FaultModel;
use crate::estimator::pipeline::Estimator;
use crate::message::{Alarm, AlarmEvent, HealthState, WindowReset};
use crate::numeric::error::IdentError;
use crate::service::ServiceError;
use crate::service::ident_time::PushTime;
use crate::service::keys::PlantKeys;
use crate::service::stats::{PlantEntry, Reject};
use crate::service::wire::{Form, IoDecoder, WireError, count_samples};

use super::outbox::Outbox;
use super::registry::Shared;
use super::router::{BufferPool, Job, Task};

/// One plant's pipeline and keys. The keys are not declared to zenoh (no publisher per
/// plant): each zenoh declaration costs time proportional to the resources the session
/// already has, and every resource makes the routing of undeclared keys slower, so
/// per-plant declarations grow quadratically with the plants (with 10 000 plants the
/// setup stalled the link for seconds and zenoh closed it). With no per-plant
/// resource, routing a put matches its key against the session's few resources.
pub(super) struct Slot {
    pub(super) estimator: Estimator,
    pub(super) estimate_key: KeyExpr<'static>,
    pub(super) alarm_key: KeyExpr<'static>,
    pub(super) state: Option<HealthState>,
    pub(super) last_k: Option<u64>,
    /// Samples of this plant were shed since its last processed one: the next sample
    /// resets the window, stated as an overload.
    pub(super) shed: bool,
    /// The messages held while the plant's history is fetched.
    pub(super) held: Option<Held>,
    /// The history was just tried for the next message: do not ask again for it.
    pub(super) history_tried: bool,
    /// The plant's `queue_full` count when last looked at: a gap after the router
    /// dropped messages is an overload (no history query).
    pub(super) drops_seen: u64,
    /// The id of an alarm continued from the journal or another member that no live
    /// window of this diagnoser has seen active yet: its clear says the fault ended
    /// while the diagnoser was away.
    pub(super) resumed: Option<u64>,
}

/// The note of the clear of a continued alarm whose fault ended while its diagnoser was
/// away: `alarm` with it, once (`resumed` is taken), or `None` for any other event.
fn noted(resumed: &mut Option<u64>, alarm: &Alarm, found: &str) -> Option<Alarm> {
    let id = (*resumed)?;
    if alarm.event != AlarmEvent::Clear || alarm.id != Some(id) {
        return None;
    }
    *resumed = None;
    let note = format!(
        "the fault ended while this alarm's diagnoser was away (a restart or a hand-over): {found}"
    );
    Some(Alarm {
        note: Some(note.into()),
        ..alarm.clone()
    })
}

/// io messages of a plant held while its history is fetched: they run once the history
/// has filled the window (or brought nothing).
pub(super) struct Held {
    pub(super) plant: Arc<PlantEntry>,
    /// k of the first held sample: the history fills the window up to just before it.
    pub(super) until: u64,
    pub(super) messages: Vec<Vec<u8>>,
}

/// A history query for the diagnoser's async side to make (`<prefix>/<plant>/history`,
/// `from=<k>`); its reply comes back to the worker as a [`Task::History`] job.
pub(super) struct HistoryRequest {
    pub(super) plant: Arc<PlantEntry>,
    /// First k wanted.
    pub(super) from: u64,
}

/// Most io messages of one plant held while its history is fetched; one more starts the
/// plant cold (the held messages run at once, without the history).
pub(super) const MAX_HELD: usize = 256;

pub(super) fn key(k: String) -> Result<KeyExpr<'static>, ServiceError> {
    KeyExpr::try_from(k).map_err(|e| ServiceError::Name(e.to_string()))
}

/// One worker thread: the pipelines of the plants routed to it.
pub(super) struct Worker {
    pub(super) index: usize,
    pub(super) pool: Arc<BufferPool>,
    pub(super) shared: Arc<Shared>,
    /// Where the estimates and alarms go out (the worker's publisher thread).
    pub(super) outbox: Outbox,
    pub(super) config: Arc<Config>,
    pub(super) model: Arc<FaultModel>,
    pub(super) prefix: String,
    /// By [`PlantEntry::slot`]; `None` until the plant's first message (or when its
    /// estimator could not be built).
    pub(super) slots: Vec<Option<Slot>>,
    /// Shed messages that waited longer (see `DiagnoserOptions::latency_budget`).
    pub(super) latency_budget: Option<Duration>,
    pub(super) decoder: IoDecoder,
    /// The encoded estimate(s) of the message in hand.
    pub(super) out: Vec<u8>,
    /// Where to ask for a plant's history when it starts mid-stream or after a gap;
    /// `None`: cold starts only.
    pub(super) history: Option<flume::Sender<HistoryRequest>>,
    /// The diagnoser's id, named in every Estimate and Alarm.
    pub(super) diagnoser: Arc<str>,
}

/// How often an idle worker looks at the stop flag.
pub(super) const IDLE_POLL: Duration = Duration::from_millis(50);

impl Worker {
    pub(super) fn run(mut self, rx: flume::Receiver<Job>, stop: Arc<AtomicBool>) {
        loop {
            match rx.recv_timeout(IDLE_POLL) {
                Ok(job) => self.handle(job),
                Err(flume::RecvTimeoutError::Timeout) => {
                    if stop.load(Ordering::Acquire) {
                        break;
                    }
                }
                Err(flume::RecvTimeoutError::Disconnected) => break,
            }
        }
        // Histories still on their way are not waited for: run what is held.
        for i in 0..self.slots.len() {
            if let Some(held) = self.slots[i].as_mut().and_then(|s| s.held.take()) {
                self.release(held);
            }
        }
    }

    /// A plant's pipeline; it continues the alarm that was active on the plant's alarm
    /// topic when this diagnoser took the plant over.
    pub(super) fn make_slot(&self, plant: &PlantEntry) -> Result<Slot, ServiceError> {
        let keys = PlantKeys::new(&self.prefix, &plant.name);
        let mut estimator = Estimator::new(&self.config, &self.model)?;
        estimator.set_diagnoser(self.diagnoser.clone());
        if let Some(alarm) = &plant.resumed
            && let Some(id) = alarm.id
        {
            estimator.resume_alarm(id, alarm.to);
            plant.stats.alarm_state(alarm);
            tracing::info!(plant = %plant.name, id, "plant taken over with its alarm active: continued");
        }
        Ok(Slot {
            estimator,
            estimate_key: key(keys.estimate())?,
            alarm_key: key(keys.alarm())?,
            state: None,
            last_k: None,
            shed: false,
            held: None,
            history_tried: false,
            drops_seen: 0,
            resumed: plant.resumed.as_ref().and_then(|a| a.id),
        })
    }

    pub(super) fn handle(&mut self, job: Job) {
        let Job {
            plant,
            payload,
            task,
            arrived,
        } = job;
        match task {
            Task::Evict => {
                if let Some(slot) = self.slots.get_mut(plant.slot) {
                    if let Some(held) = slot.as_mut().and_then(|s| s.held.take()) {
                        let (m, l) = (
                            self.config.model().n_inputs(),
                            self.config.model().n_outputs(),
                        );
                        let n: usize = held.messages.iter().map(|p| count_samples(p, m, l)).sum();
                        self.shared
                            .evicted_samples
                            .fetch_add(n as u64, Ordering::Relaxed);
                    }
                    *slot = None;
                }
                self.shared.free_slot(self.index, plant.slot);
                tracing::info!(plant = %plant.name, "plant dropped (idle, or handed to another member)");
                return;
            }
            Task::Stale => {
                if !plant.evicted.load(Ordering::Acquire)
                    && let Some(Some(slot)) = self.slots.get_mut(plant.slot)
                {
                    slot.go_stale(&self.outbox, &plant);
                }
                return;
            }
            Task::History => {
                self.fill_from_history(&plant, &payload);
                self.pool.give_back(payload);
                return;
            }
            Task::Io => {}
        }
        let (m, l) = (
            self.config.model().n_inputs(),
            self.config.model().n_outputs(),
        );
        if plant.evicted.load(Ordering::Acquire) {
            // Routed just before the eviction: its slot may already serve another plant.
            let n = count_samples(&payload, m, l) as u64;
            self.shared.evicted_samples.fetch_add(n, Ordering::Relaxed);
        } else if self.latency_budget.is_some_and(|b| arrived.elapsed() > b) {
            // Shed: the samples are late, and the window cannot skip them.
            let n = count_samples(&payload, m, l) as u64;
            plant.stats.refuse(Reject::Late, n);
            if let Some(Some(slot)) = self.slots.get_mut(plant.slot) {
                slot.shed = true;
            }
        } else if let Some(Some(Slot {
            held: Some(held), ..
        })) = self.slots.get_mut(plant.slot)
        {
            // Waiting for the plant's history: hold the message (its own buffer).
            held.messages.push(payload);
            if held.messages.len() > MAX_HELD {
                tracing::warn!(plant = %plant.name, "history too slow: the plant starts cold");
                if let Some(held) = self.slots[plant.slot].as_mut().and_then(|s| s.held.take()) {
                    self.release(held);
                }
            }
            return;
        } else {
            self.handle_payload(&plant, &payload);
        }
        self.pool.give_back(payload);
    }

    /// Ask for the plant's history when its message starting at `k0` comes mid-stream
    /// (a new plant at k0 > 0, or a gap not caused by shedding): true when the message
    /// is held until the history's reply.
    fn ask_history(&mut self, plant: &Arc<PlantEntry>, k0: u64, payload: &[u8]) -> bool {
        let Some(tx) = &self.history else {
            return false;
        };
        let Some(Some(slot)) = self.slots.get_mut(plant.slot) else {
            return false;
        };
        if let Some(held) = slot.held.as_mut() {
            // Already waiting (a message released from an earlier hold): keep the order.
            held.messages.push(self.pool.copy(payload));
            return true;
        }
        let tried = std::mem::take(&mut slot.history_tried);
        let back = slot.estimator.window_len().saturating_sub(1) as u64;
        let from = match slot.last_k {
            None if k0 > 0 => k0.saturating_sub(back),
            Some(last) if k0 > last.saturating_add(1) => (last + 1).max(k0.saturating_sub(back)),
            _ => return false,
        };
        // Dropped here (a full worker queue) rather than lost upstream: an overload.
        let drops = plant.stats.rejected(Reject::QueueFull);
        if drops != slot.drops_seen {
            slot.drops_seen = drops;
            slot.shed = true;
        }
        if tried || slot.shed {
            return false;
        }
        let request = HistoryRequest {
            plant: plant.clone(),
            from,
        };
        if tx.try_send(request).is_err() {
            return false; // too many queries in flight: this one starts cold
        }
        slot.held = Some(Held {
            plant: plant.clone(),
            until: k0,
            messages: vec![self.pool.copy(payload)],
        });
        true
    }

    /// The plant's history arrived (`payload`, empty when none): put its samples before
    /// the first held one into the window, then run the held messages.
    fn fill_from_history(&mut self, plant: &Arc<PlantEntry>, payload: &[u8]) {
        if plant.evicted.load(Ordering::Acquire) {
            return;
        }
        let (m, l) = (
            self.config.model().n_inputs(),
            self.config.model().n_outputs(),
        );
        let Self {
            slots,
            decoder,
            outbox,
            ..
        } = self;
        let Some(Some(slot)) = slots.get_mut(plant.slot) else {
            return;
        };
        let Some(held) = slot.held.take() else {
            return; // given up waiting: the plant started cold
        };
        let (mut n, mut gap, mut last) = (0u64, false, 0u64);
        // The replayed samples' alarm events go to the status; the last one is published
        // if its alarm is still active at the end (a restarted diagnoser announces it).
        let mut event = None;
        // A continued alarm (the plant taken over) that the replay cleared: published,
        // or the alarm would stay active for its readers.
        let resumed = slot
            .estimator
            .active_alarm()
            .filter(|_| plant.resumed.is_some());
        let mut resumed_clear = None;
        // Refused samples of the reply: how many, and the first one's reason.
        let (mut refused, mut first_refusal) = (0u64, None);
        if readable_history(plant, decoder, payload, (m, l)) {
            for i in 0..decoder.len() {
                let k = decoder.k(i);
                if k >= held.until {
                    break;
                }
                match slot.replay((k, decoder.u(i), decoder.y(i))) {
                    Ok(g) => {
                        (n, gap, last) = (n + 1, gap || g, k);
                        if let Some(alarm) = slot.estimator.alarm() {
                            plant.stats.alarm_state(alarm);
                            if alarm.event == AlarmEvent::Clear && alarm.id == resumed {
                                resumed_clear = Some(alarm.clone());
                            }
                            event = Some(alarm.clone());
                        }
                    }
                    Err(why) => {
                        refused += 1;
                        first_refusal.get_or_insert(why);
                    }
                }
            }
        }
        if let Some(why) = first_refusal {
            plant.stats.replay_rejected(refused);
            tracing::warn!(plant = %plant.name, samples = refused, first = %why, "samples of the plant's history refused (counted as replay_rejected)");
        }
        if let Some(clear) = resumed_clear {
            let found = format!("cleared by the plant's history at k = {}", clear.k);
            let clear = noted(&mut slot.resumed, &clear, &found).unwrap_or(clear);
            slot.publish_alarm(outbox, plant, &clear);
            plant.stats.alarm();
        }
        if let Some(alarm) = event.filter(|_| slot.estimator.active_alarm().is_some()) {
            slot.publish_alarm(outbox, plant, &alarm);
            plant.stats.alarm();
        }
        if n > 0 {
            plant.stats.replayed(last, n, gap);
            tracing::debug!(plant = %plant.name, samples = n, until = held.until, "window filled from the plant's history");
        }
        slot.history_tried = true;
        self.release(held);
    }

    /// Run held messages in order. If one of them starts a new hold (a gap among the held
    /// messages: the router dropped some meanwhile, or the history stopped short), the
    /// rest join that hold, in order.
    fn release(&mut self, held: Held) {
        if let Some(Some(slot)) = self.slots.get_mut(held.plant.slot) {
            slot.history_tried = true;
        }
        let mut messages = held.messages.into_iter();
        for p in messages.by_ref() {
            self.handle_payload(&held.plant, &p);
            self.pool.give_back(p);
            if let Some(Some(Slot {
                held: Some(again), ..
            })) = self.slots.get_mut(held.plant.slot)
            {
                again.messages.extend(messages.by_ref());
                break;
            }
        }
    }

    /// Decode one io message, run its samples through the plant's pipeline, publish the
    /// estimates (one object, or one array for a batch) and the alarms.
    pub(super) fn handle_payload(&mut self, plant: &Arc<PlantEntry>, payload: &[u8]) {
        let stats = &plant.stats;
        let (m, l) = (
            self.config.model().n_inputs(),
            self.config.model().n_outputs(),
        );
        if !self.ensure_slot(plant, payload, m, l) {
            return;
        }
        let form = match self.decoder.decode(payload, m, l) {
            Ok(form) => form,
            Err(e) => {
                let (why, n) = match &e {
                    WireError::Malformed(_) => (Reject::Malformed, 1),
                    WireError::Dimension { n, .. } => (Reject::Dimension, *n as u64),
                };
                tracing::debug!(plant = %plant.name, error = %e, "io message refused");
                stats.refuse(why, n);
                return;
            }
        };
        if !self.decoder.is_empty() && self.ask_history(plant, self.decoder.k(0), payload) {
            return; // counted when it runs
        }
        stats.received(self.decoder.len() as u64);
        let Self {
            slots,
            decoder,
            out,
            outbox,
            shared,
            index,
            ..
        } = self;
        // Made by ensure_slot above.
        let Some(slot) = slots[plant.slot].as_mut() else {
            return;
        };
        let batch = form != Form::Sample;
        let mut push_ns = PushTime::default();
        out.clear();
        let mut in_batch = 0usize;
        for i in 0..decoder.len() {
            let separator = if batch {
                Some(if in_batch == 0 { b'[' } else { b',' })
            } else {
                None
            };
            let sample = (decoder.k(i), decoder.u(i), decoder.y(i));
            if slot.step(outbox, plant, sample, separator, out, &mut push_ns) {
                in_batch += 1;
                if !batch {
                    outbox.estimates(&slot.estimate_key, out, plant, 1, "estimate");
                }
            }
        }
        if batch && in_batch > 0 {
            out.push(b']');
            outbox.estimates(&slot.estimate_key, out, plant, in_batch as u64, "estimates");
        }
        push_ns.flush(&shared.push_ns[*index], &shared.ident_time[*index]);
        stats.window(
            slot.estimator.window_fill(),
            slot.estimator.window_len(),
            slot.state,
        );
    }

    /// Make the plant's slot on its first message; false (the message's samples refused
    /// as `setup`) when its estimator cannot be built.
    pub(super) fn ensure_slot(
        &mut self,
        plant: &PlantEntry,
        payload: &[u8],
        m: usize,
        l: usize,
    ) -> bool {
        if self.slots.len() <= plant.slot {
            self.slots.resize_with(plant.slot + 1, || None);
        }
        if self.slots[plant.slot].is_some() {
            return true;
        }
        match self.make_slot(plant) {
            Ok(slot) => {
                self.slots[plant.slot] = Some(slot);
                true
            }
            Err(e) => {
                tracing::error!(plant = %plant.name, error = %e, "cannot serve plant");
                plant
                    .stats
                    .refuse(Reject::Setup, count_samples(payload, m, l) as u64);
                false
            }
        }
    }
}

/// Whether a history reply (`payload`, empty when none came) decoded into `decoder`;
/// one that does not is logged and counted as `history_malformed` (the plant then
/// starts cold).
fn readable_history(
    plant: &PlantEntry,
    decoder: &mut IoDecoder,
    payload: &[u8],
    (m, l): (usize, usize),
) -> bool {
    if payload.is_empty() {
        return false;
    }
    match decoder.decode(payload, m, l) {
        Ok(_) => true,
        Err(error) => {
            plant.stats.history_malformed();
            tracing::warn!(plant = %plant.name, %error, "the plant's history reply is malformed: the plant starts cold (counted as history_malformed)");
            false
        }
    }
}

/// Why a sample of a plant's history did not go into its window (counted as
/// `replay_rejected`).
#[derive(Debug, thiserror::Error)]
pub(super) enum ReplayRefused {
    /// Not after the last sample in the window.
    #[error("k = {k} is not after the window's last k = {last}")]
    OutOfOrder {
        /// The sample's k.
        k: u64,
        /// The window's last k.
        last: u64,
    },
    /// The estimator refused it (wrong dimensions, non-finite values, ...).
    #[error("k = {k}: {error}")]
    Estimator {
        /// The sample's k.
        k: u64,
        /// The estimator's reason.
        error: IdentError,
    },
}

impl Slot {
    /// Put sample k of the plant's history into the window without publishing (the
    /// state and the estimator's alarm follow): true when it came after a gap (the
    /// window reset).
    ///
    /// # Errors
    /// [`ReplayRefused`]: out of order, or refused by the estimator (the window is as
    /// the estimator leaves it after a refusal).
    fn replay(&mut self, (k, u, y): (u64, &[f64], &[f64])) -> Result<bool, ReplayRefused> {
        let gap = match self.last_k {
            Some(last) if k <= last => return Err(ReplayRefused::OutOfOrder { k, last }),
            Some(last) => k > last + 1,
            None => false,
        };
        if gap {
            self.estimator.reset_for(WindowReset::Gap);
        }
        let estimate = self
            .estimator
            .push(k, u, y)
            .map_err(|error| ReplayRefused::Estimator { k, error })?;
        self.state = estimate.state;
        self.last_k = Some(k);
        Ok(gap)
    }

    /// Encode `alarm` and queue it for the plant's alarm key; a failure is logged.
    fn publish_alarm(&self, outbox: &Outbox, plant: &Arc<PlantEntry>, alarm: &Alarm) {
        match crate::service::encode("alarm", alarm) {
            Ok(body) => outbox.alarm(&self.alarm_key, alarm, body, plant),
            Err(e) => tracing::warn!(plant = %plant.name, error = %e, "alarm not published"),
        }
    }

    /// The plant is gone: publish the final alarm to `stale` (once) and show the state.
    fn go_stale(&mut self, outbox: &Outbox, plant: &Arc<PlantEntry>) {
        if self.state == Some(HealthState::Stale) {
            return;
        }
        let active = self.estimator.active_alarm();
        let alarm = Alarm {
            diagnoser: self.estimator.diagnoser(),
            ..Alarm::stale(self.last_k.unwrap_or(0), self.state, active)
        };
        tracing::info!(plant = %plant.name, k = alarm.k, from = ?alarm.from, "plant gone: stale");
        // The status first: whoever sees the alarm and then asks finds the plant stale.
        self.state = Some(HealthState::Stale);
        plant.stats.alarm();
        plant.stats.window(
            self.estimator.window_fill(),
            self.estimator.window_len(),
            self.state,
        );
        self.publish_alarm(outbox, plant, &alarm);
    }

    /// Take one sample: refuse it (out of order, or refused by the estimator), or run
    /// the pipeline, append its Estimate to `out` (after `separator`, inside a batch)
    /// and publish an alarm on a change of state. True when an Estimate was appended.
    pub(super) fn step(
        &mut self,
        outbox: &Outbox,
        plant: &Arc<PlantEntry>,
        (k, u, y): (u64, &[f64], &[f64]),
        separator: Option<u8>,
        out: &mut Vec<u8>,
        push_ns: &mut PushTime,
    ) -> bool {
        let stats = &plant.stats;
        let mut gap = false;
        if let Some(last) = self.last_k {
            if k <= last {
                stats.reject(Reject::OutOfOrder, 1);
                return false;
            }
            if k > last + 1 {
                let why = if self.shed {
                    WindowReset::Overload
                } else {
                    WindowReset::Gap
                };
                self.estimator.reset_for(why);
                gap = true;
            }
        }
        self.shed = false;
        let t_push = Instant::now();
        let pushed = self.estimator.push(k, u, y);
        push_ns.add(t_push.elapsed());
        let estimate = match pushed {
            Ok(e) => e,
            Err(e) => {
                let reason = match e {
                    IdentError::Dimension { .. } => Reject::Dimension,
                    IdentError::NonFinite { .. } => Reject::NonFinite,
                    _ => Reject::Invalid,
                };
                tracing::debug!(plant = %plant.name, k, error = %e, "sample refused");
                stats.reject(reason, 1);
                return false;
            }
        };
        out.extend(separator);
        if let Err(e) = serde_json::to_writer(&mut *out, estimate) {
            tracing::warn!(plant = %plant.name, error = %e, "cannot encode the estimate");
        }
        let new_state = estimate.state;
        // The estimator decides raise, update and clear; the service publishes them.
        if matches!(
            new_state,
            Some(HealthState::Faulty | HealthState::Transient)
        ) {
            self.resumed = None; // seen active here: its clear is an ordinary one
        }
        let alarm = self.estimator.alarm();
        if let Some(alarm) = alarm {
            tracing::info!(plant = %plant.name, k, event = ?alarm.event, id = ?alarm.id, to = ?alarm.to, "alarm");
            let found = "no window since saw it active";
            match noted(&mut self.resumed, alarm, found) {
                Some(clear) => self.publish_alarm(outbox, plant, &clear),
                None => self.publish_alarm(outbox, plant, alarm),
            }
            stats.alarm_state(alarm);
        }
        self.state = new_state;
        self.last_k = Some(k);
        // The window before the count: a status that counts this sample shows it.
        let (fill, len) = (self.estimator.window_fill(), self.estimator.window_len());
        stats.window(fill, len, self.state);
        stats.processed(k, new_state.is_some(), alarm.is_some(), gap);
        true
    }
}
