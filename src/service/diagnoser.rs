//! The diagnosis service. It subscribes to `<prefix>/*/io` with a callback that only
//! routes: it looks the plant up (its name is the key's chunk after the prefix), counts
//! the message, and hands the undecoded sample — by plant, so that each plant's samples
//! stay in order — to one of N worker threads through a bounded channel. Each worker owns
//! the [`Estimator`]s of its plants (created on a plant's first message), decodes the
//! payload into buffers it reuses ([`super::wire`]: one sample in JSON, or a batch in
//! JSON or binary), runs the per-sample pipeline and publishes every Estimate on
//! `<prefix>/<plant>/estimate` (one JSON object per one-sample message, one JSON array
//! per batch) and each change of state on `<prefix>/<plant>/alarm`. Nothing heavy runs
//! in the zenoh callback; a full queue makes it wait (for at most the enqueue timeout),
//! which is the same back-pressure a subscriber FIFO would apply to zenoh's RX thread.
//! Once a wait has timed out, messages for that worker are dropped at once (counted as
//! `queue_full`) until its queue has room again, so that an overloaded diagnoser sheds
//! load instead of stalling the link.
//!
//! Counters live per plant in atomics ([`super::stats`]), written by the router and the
//! plant's worker and summed only when the status is queried: no lock is shared per
//! sample. Every sample is accounted for: per plant, `received` = `processed` + the sum
//! of `rejected` (malformed payload, wrong dimensions, non-finite values, out-of-order
//! or duplicate k, a full worker queue) once the queues are empty. A gap in k resets
//! that plant's window (counted in `gaps`): a window must hold consecutive samples.

use std::collections::{BTreeMap, HashMap};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use tokio_util::sync::CancellationToken;
use zenoh::Session;
use zenoh::Wait;
use zenoh::bytes::Encoding;
use zenoh::key_expr::KeyExpr;
use zenoh::qos::CongestionControl;
use zenoh::sample::Sample;

use super::keys::{self, PlantKeys, check_name, check_prefix};
use super::stats::{PlantEntry, PlantStats, Reject, process_usage};
use super::wire::{Form, IoDecoder, WireError, count_samples};
use super::{ServiceError, reply_error, reply_json, zenoh_err};
use crate::config::Config;
use crate::error::IdentError;
use crate::estimator::model_file::FaultModel;
use crate::estimator::pipeline::Estimator;
use crate::message::{
    Alarm, DiagnoserStatus, HealthState, ModelInfo, PlantCounters, Schema, Totals,
};

/// How the diagnoser runs.
#[derive(Debug, Clone)]
pub struct DiagnoserOptions {
    /// Key prefix.
    pub prefix: String,
    /// Diagnoser id (in its status and liveliness keys).
    pub id: String,
    /// Worker threads.
    pub workers: usize,
    /// Capacity of each worker's queue (messages).
    pub queue_capacity: usize,
    /// How long the router waits for room in a full queue before dropping the message
    /// (its samples counted as `queue_full`).
    pub enqueue_timeout: Duration,
}

impl Default for DiagnoserOptions {
    fn default() -> Self {
        Self {
            prefix: "fdi".into(),
            id: "diagnoser".into(),
            workers: std::thread::available_parallelism().map_or(2, |n| n.get()),
            queue_capacity: 1024,
            enqueue_timeout: Duration::from_millis(500),
        }
    }
}

/// Which plants a status covers (query parameters `plants=none` and `plants_prefix=P`).
#[derive(Debug, Clone, Default)]
struct StatusQuery {
    omit_plants: bool,
    name_prefix: Option<String>,
}

impl StatusQuery {
    fn from_parameters(p: &zenoh::query::Parameters<'_>) -> Self {
        Self {
            omit_plants: p.get("plants") == Some("none"),
            name_prefix: p.get("plants_prefix").map(str::to_string),
        }
    }
}

/// Plants by name, in the order first seen.
#[derive(Default)]
struct Registry {
    by_name: HashMap<Arc<str>, Arc<PlantEntry>>,
    per_worker: Vec<usize>,
}

struct Shared {
    registry: Mutex<Registry>,
    started: Instant,
    /// Nanoseconds inside `Estimator::push`, per worker.
    push_ns: Vec<AtomicU64>,
    unroutable: AtomicU64,
    id: String,
    workers: usize,
    model: ModelInfo,
}

impl Shared {
    fn registry(&self) -> std::sync::MutexGuard<'_, Registry> {
        // A poisoned lock only means a thread panicked while inserting a plant; the
        // map is still usable.
        self.registry.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The plant's entry, made (and given the next worker in turn) on first sight.
    fn entry(&self, name: &str) -> Arc<PlantEntry> {
        let mut reg = self.registry();
        if let Some(e) = reg.by_name.get(name) {
            return e.clone();
        }
        let worker = reg.by_name.len() % self.workers;
        if reg.per_worker.len() < self.workers {
            reg.per_worker.resize(self.workers, 0);
        }
        let slot = reg.per_worker[worker];
        reg.per_worker[worker] += 1;
        let name: Arc<str> = Arc::from(name);
        let e = Arc::new(PlantEntry {
            name: name.clone(),
            worker,
            slot,
            stats: PlantStats::default(),
        });
        reg.by_name.insert(name, e.clone());
        e
    }

    fn entries(&self) -> Vec<Arc<PlantEntry>> {
        self.registry().by_name.values().cloned().collect()
    }

    fn find(&self, name: &str) -> Option<Arc<PlantEntry>> {
        self.registry().by_name.get(name).cloned()
    }

    fn snapshot(&self, q: &StatusQuery) -> DiagnoserStatus {
        let plants: BTreeMap<String, PlantCounters> = self
            .entries()
            .iter()
            .filter(|e| {
                q.name_prefix
                    .as_deref()
                    .is_none_or(|p| e.name.starts_with(p))
            })
            .map(|e| (e.name.to_string(), e.stats.snapshot(self.started)))
            .collect();
        let (cpu_s, rss_bytes) = process_usage();
        DiagnoserStatus {
            schema: Schema,
            role: "diagnoser".into(),
            id: self.id.clone(),
            workers: self.workers,
            uptime_s: self.started.elapsed().as_secs_f64(),
            cpu_s,
            rss_bytes,
            push_s: self
                .push_ns
                .iter()
                .map(|n| n.load(Ordering::Relaxed) as f64 * 1e-9)
                .sum(),
            unroutable: self.unroutable.load(Ordering::Relaxed),
            totals: Totals::of(plants.values()),
            plants: (!q.omit_plants).then_some(plants),
            model: self.model.clone(),
        }
    }
}

/// A message on its way to its plant's worker.
struct Job {
    plant: Arc<PlantEntry>,
    /// The payload, copied out of zenoh's receive buffer (see [`Router::route`]).
    payload: Vec<u8>,
}

/// Payload buffers handed back by the workers for the router to reuse, so that the
/// copy of each payload allocates nothing in steady state.
struct BufferPool {
    tx: flume::Sender<Vec<u8>>,
    rx: flume::Receiver<Vec<u8>>,
}

impl BufferPool {
    fn new(capacity: usize) -> Self {
        let (tx, rx) = flume::bounded(capacity);
        Self { tx, rx }
    }

    /// A copy of `bytes` in a reused buffer.
    fn copy(&self, bytes: &[u8]) -> Vec<u8> {
        let mut b = self.rx.try_recv().unwrap_or_default();
        b.clear();
        b.extend_from_slice(bytes);
        b
    }

    /// Hand a buffer back (dropped if the pool is full, or if it grew past 64 KiB for
    /// an unusually large message, so that the pool's memory stays bounded).
    fn give_back(&self, b: Vec<u8>) {
        if b.capacity() <= 1 << 16 {
            let _ = self.tx.try_send(b);
        }
    }
}

/// The subscriber callback's state: find the plant, count, enqueue.
struct Router {
    shared: Arc<Shared>,
    senders: Vec<flume::Sender<Job>>,
    /// Per worker: its queue stayed full for a whole enqueue timeout, and has not had
    /// room since. While set, messages for that worker are dropped at once instead of
    /// each waiting the timeout: waiting per message would hold zenoh's RX thread for
    /// seconds, the sender's Block puts would stall, and zenoh would close the link.
    overflowing: Vec<AtomicBool>,
    pool: Arc<BufferPool>,
    prefix: String,
    enqueue_timeout: Duration,
    m: usize,
    l: usize,
}

impl Router {
    fn route(&self, sample: Sample) {
        let Some(name) = keys::plant_of(&self.prefix, sample.key_expr().as_str()) else {
            self.shared.unroutable.fetch_add(1, Ordering::Relaxed);
            return;
        };
        let plant = self.shared.entry(name);
        plant.stats.message(self.shared.started);
        let w = plant.worker;
        // Copy the payload and drop the sample here: a sample keeps zenoh's whole
        // 64 KiB receive buffer alive, and the link has one such buffer in its pool, so
        // a queued sample made zenoh allocate (and zero) a new 64 KiB buffer for the
        // next read — most of the receive cost of a small message, and up to 64 MiB
        // per full queue.
        let payload = self.pool.copy(&sample.payload().to_bytes());
        drop(sample);
        let job = Job { plant, payload };
        let was_overflowing = self.overflowing[w].load(Ordering::Relaxed);
        let sent = if was_overflowing {
            self.senders[w].try_send(job).map_err(|e| e.into_inner())
        } else {
            self.senders[w]
                .send_timeout(job, self.enqueue_timeout)
                .map_err(|e| e.into_inner())
        };
        self.overflowing[w].store(sent.is_err(), Ordering::Relaxed);
        if let Err(job) = sent {
            let n = count_samples(&job.payload, self.m, self.l) as u64;
            if was_overflowing {
                tracing::debug!(plant = %job.plant.name, samples = n, "worker queue full: message dropped");
            } else {
                tracing::warn!(worker = w, plant = %job.plant.name, samples = n,
                    "worker queue full: dropping its messages until it has room (counted as queue_full)");
            }
            job.plant.stats.refuse(Reject::QueueFull, n);
        }
    }
}

/// One plant's pipeline and keys. The keys are not declared to zenoh (no publisher per
/// plant): each zenoh declaration costs time proportional to the resources the session
/// already has, and every resource makes the routing of undeclared keys slower, so
/// per-plant declarations grow quadratically with the plants (with 10 000 plants the
/// setup stalled the link for seconds and zenoh closed it). With no per-plant
/// resource, routing a put matches its key against the session's few resources.
struct Slot {
    estimator: Estimator,
    estimate_key: KeyExpr<'static>,
    alarm_key: KeyExpr<'static>,
    state: Option<HealthState>,
    last_k: Option<u64>,
}

fn key(k: String) -> Result<KeyExpr<'static>, ServiceError> {
    KeyExpr::try_from(k).map_err(|e| ServiceError::Name(e.to_string()))
}

/// Publish JSON on `key` with congestion control Block (lossless), from a worker thread.
fn put_json(session: &Session, key: &KeyExpr<'static>, body: Vec<u8>) -> zenoh::Result<()> {
    session
        .put(key, body)
        .encoding(Encoding::APPLICATION_JSON)
        .congestion_control(CongestionControl::Block)
        .wait()
}

/// One worker thread: the pipelines of the plants routed to it.
struct Worker {
    index: usize,
    pool: Arc<BufferPool>,
    shared: Arc<Shared>,
    session: Session,
    config: Arc<Config>,
    model: Arc<FaultModel>,
    prefix: String,
    /// By [`PlantEntry::slot`]; `None` until the plant's first message (or when its
    /// estimator could not be built).
    slots: Vec<Option<Slot>>,
    decoder: IoDecoder,
    /// The encoded estimate(s) of the message in hand.
    out: Vec<u8>,
}

/// How often an idle worker looks at the stop flag.
const IDLE_POLL: Duration = Duration::from_millis(50);

impl Worker {
    fn run(mut self, rx: flume::Receiver<Job>, stop: Arc<AtomicBool>) {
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
    }

    fn make_slot(&self, name: &str) -> Result<Slot, ServiceError> {
        let keys = PlantKeys::new(&self.prefix, name);
        Ok(Slot {
            estimator: Estimator::new(&self.config, &self.model)?,
            estimate_key: key(keys.estimate())?,
            alarm_key: key(keys.alarm())?,
            state: None,
            last_k: None,
        })
    }

    fn handle(&mut self, job: Job) {
        let Job { plant, payload } = job;
        self.handle_payload(&plant, &payload);
        self.pool.give_back(payload);
    }

    /// Decode one io message, run its samples through the plant's pipeline, publish the
    /// estimates (one object, or one array for a batch) and the alarms.
    fn handle_payload(&mut self, plant: &PlantEntry, payload: &[u8]) {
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
        stats.received(self.decoder.len() as u64);
        let Self {
            slots,
            decoder,
            out,
            session,
            shared,
            index,
            ..
        } = self;
        // Made by ensure_slot above.
        let Some(slot) = slots[plant.slot].as_mut() else {
            return;
        };
        let batch = form != Form::Sample;
        let mut push_ns = 0u64;
        out.clear();
        let mut in_batch = 0usize;
        for i in 0..decoder.len() {
            let separator = if batch {
                Some(if in_batch == 0 { b'[' } else { b',' })
            } else {
                None
            };
            let sample = (decoder.k(i), decoder.u(i), decoder.y(i));
            if slot.step(session, plant, sample, separator, out, &mut push_ns) {
                in_batch += 1;
                if !batch {
                    publish(session, &slot.estimate_key, out, &plant.name, "estimate");
                }
            }
        }
        if batch && in_batch > 0 {
            out.push(b']');
            publish(session, &slot.estimate_key, out, &plant.name, "estimates");
        }
        shared.push_ns[*index].fetch_add(push_ns, Ordering::Relaxed);
        stats.window(
            slot.estimator.window_fill(),
            slot.estimator.window_len(),
            slot.state,
        );
    }

    /// Make the plant's slot on its first message; false (the message's samples refused
    /// as `setup`) when its estimator cannot be built.
    fn ensure_slot(&mut self, plant: &PlantEntry, payload: &[u8], m: usize, l: usize) -> bool {
        if self.slots.len() <= plant.slot {
            self.slots.resize_with(plant.slot + 1, || None);
        }
        if self.slots[plant.slot].is_some() {
            return true;
        }
        match self.make_slot(&plant.name) {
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

impl Slot {
    /// Take one sample: refuse it (out of order, or refused by the estimator), or run
    /// the pipeline, append its Estimate to `out` (after `separator`, inside a batch)
    /// and publish an alarm on a change of state. True when an Estimate was appended.
    fn step(
        &mut self,
        session: &Session,
        plant: &PlantEntry,
        (k, u, y): (u64, &[f64], &[f64]),
        separator: Option<u8>,
        out: &mut Vec<u8>,
        push_ns: &mut u64,
    ) -> bool {
        let stats = &plant.stats;
        let mut gap = false;
        if let Some(last) = self.last_k {
            if k <= last {
                stats.reject(Reject::OutOfOrder, 1);
                return false;
            }
            if k > last + 1 {
                self.estimator.reset();
                gap = true;
            }
        }
        let t_push = Instant::now();
        let pushed = self.estimator.push(k, u, y);
        *push_ns += t_push.elapsed().as_nanos() as u64;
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
        let changed = new_state != self.state;
        if changed {
            let alarm = Alarm::of_change(self.state, estimate);
            if new_state.is_some() || self.state.is_some() {
                tracing::info!(plant = %plant.name, k, from = ?alarm.from, to = ?alarm.to, "state change");
            }
            match super::encode("alarm", &alarm) {
                Ok(body) => {
                    if let Err(e) = put_json(session, &self.alarm_key, body) {
                        tracing::warn!(plant = %plant.name, error = %e, "publish alarm failed");
                    }
                }
                Err(e) => tracing::warn!(plant = %plant.name, error = %e, "alarm not published"),
            }
            self.state = new_state;
        }
        self.last_k = Some(k);
        stats.processed(k, new_state.is_some(), changed, gap);
        true
    }
}

/// Publish the encoded `body` on `key` (one copy of the reused buffer: zenoh must own
/// the payload); a failure is logged, the service goes on.
fn publish(session: &Session, key: &KeyExpr<'static>, body: &[u8], plant: &str, what: &str) {
    if let Err(e) = put_json(session, key, body.to_vec()) {
        tracing::warn!(plant, error = %e, "publish {what} failed");
    }
}

/// Run the diagnoser until `cancel` fires; returns the final status (every counter).
///
/// # Errors
/// [`ServiceError`] when the model does not fit the config or zenoh entities cannot be
/// declared.
pub async fn run_diagnoser(
    session: Session,
    config: Arc<Config>,
    model: Arc<FaultModel>,
    opts: DiagnoserOptions,
    cancel: CancellationToken,
) -> Result<DiagnoserStatus, ServiceError> {
    check_prefix(&opts.prefix)?;
    check_name("diagnoser id", &opts.id)?;
    // Fail before subscribing if the model does not belong to the config.
    Estimator::new(&config, &model)?;
    let workers = opts.workers.max(1);
    let shared = Arc::new(Shared {
        registry: Mutex::new(Registry::default()),
        started: Instant::now(),
        push_ns: (0..workers).map(|_| AtomicU64::new(0)).collect(),
        unroutable: AtomicU64::new(0),
        id: opts.id.clone(),
        workers,
        model: ModelInfo {
            created_by: model.created_by.clone(),
            directions: model.directions.iter().map(|d| d.name.clone()).collect(),
            thresholds: model.thresholds,
        },
    });
    let stop = Arc::new(AtomicBool::new(false));
    let pool = Arc::new(BufferPool::new(
        workers * opts.queue_capacity.max(1) + 2 * workers,
    ));
    let mut senders = Vec::with_capacity(workers);
    let mut threads = Vec::with_capacity(workers);
    for w in 0..workers {
        let (tx, rx) = flume::bounded(opts.queue_capacity.max(1));
        senders.push(tx);
        let worker = Worker {
            index: w,
            pool: pool.clone(),
            shared: shared.clone(),
            session: session.clone(),
            config: config.clone(),
            model: model.clone(),
            prefix: opts.prefix.clone(),
            slots: Vec::new(),
            decoder: IoDecoder::new(),
            out: Vec::new(),
        };
        let stop = stop.clone();
        let handle = std::thread::Builder::new()
            .name(format!("fdi-worker-{w}"))
            .spawn(move || worker.run(rx, stop))
            .map_err(|e| ServiceError::Config(format!("cannot start worker thread: {e}")))?;
        threads.push(handle);
    }
    let router = Router {
        shared: shared.clone(),
        overflowing: senders.iter().map(|_| AtomicBool::new(false)).collect(),
        pool,
        senders,
        prefix: opts.prefix.clone(),
        enqueue_timeout: opts.enqueue_timeout,
        m: config.model().n_inputs(),
        l: config.model().n_outputs(),
    };
    let subscriber = session
        .declare_subscriber(keys::all_io(&opts.prefix))
        .callback(move |sample| router.route(sample))
        .await
        .map_err(zenoh_err("declare io subscriber"))?;
    let status_q = session
        .declare_queryable(keys::diagnoser_status(&opts.prefix, &opts.id))
        .await
        .map_err(zenoh_err("declare status queryable"))?;
    let plant_status_q = session
        .declare_queryable(keys::all_diagnoser_status(&opts.prefix))
        .await
        .map_err(zenoh_err("declare plant status queryable"))?;
    let _token = session
        .liveliness()
        .declare_token(keys::diagnoser_alive(&opts.prefix, &opts.id))
        .await
        .map_err(zenoh_err("declare liveliness token"))?;
    tracing::info!(prefix = %opts.prefix, workers, "diagnoser running");
    loop {
        tokio::select! {
            _ = cancel.cancelled() => break,
            q = status_q.recv_async() => if let Ok(q) = q {
                let key = q.key_expr().to_string();
                let sq = StatusQuery::from_parameters(q.parameters());
                reply_json(&q, &key, &shared.snapshot(&sq)).await;
            },
            q = plant_status_q.recv_async() => if let Ok(q) = q {
                reply_plant_status(&q, &shared, &opts.prefix).await;
            },
        }
    }
    // No more messages after the undeclaration; each worker finishes what its queue
    // holds, sees the stop flag once idle, and stops.
    if let Err(e) = subscriber.undeclare().await {
        tracing::warn!(error = %e, "undeclare io subscriber");
    }
    stop.store(true, Ordering::Release);
    let joined = tokio::task::spawn_blocking(move || {
        for (w, t) in threads.into_iter().enumerate() {
            if t.join().is_err() {
                tracing::error!(worker = w, "a worker thread panicked: its plants stopped");
            }
        }
    })
    .await;
    if joined.is_err() {
        tracing::error!("a worker thread panicked");
    }
    Ok(shared.snapshot(&StatusQuery::default()))
}

/// Answer `<prefix>/<plant>/status/diagnoser`: one reply per plant the key covers.
async fn reply_plant_status(q: &zenoh::query::Query, shared: &Shared, prefix: &str) {
    let key = q.key_expr().to_string();
    let concrete = keys::plant_of(prefix, &key).filter(|p| !p.contains(['*', '$']));
    let mut any = false;
    match concrete {
        // One plant named: a direct look-up, not a scan of every plant.
        Some(name) => {
            if let Some(e) = shared.find(name) {
                any = true;
                reply_json(q, &key, &e.stats.snapshot(shared.started)).await;
            }
        }
        None => {
            for e in shared.entries() {
                let k = PlantKeys::new(prefix, &e.name).diagnoser_status();
                let matches = zenoh::key_expr::KeyExpr::try_from(k.as_str())
                    .is_ok_and(|ke| q.key_expr().intersects(&ke));
                if matches {
                    any = true;
                    reply_json(q, &k, &e.stats.snapshot(shared.started)).await;
                }
            }
        }
    }
    if !any {
        reply_error(q, format!("no plant seen for {key}")).await;
    }
}
