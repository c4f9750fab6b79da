//! The diagnosis service. It subscribes to `<prefix>/*/io`, and a dedicated thread drains
//! the subscription: it only parses each sample and routes it — by plant, so that each
//! plant's samples stay in order — to one of N worker threads through a bounded channel.
//! The drain is a thread of its own, not a tokio task, so that publishers blocked in a
//! Block-mode `put` on runtime threads (in-process plants) can never starve it. Each
//! worker owns the [`Estimator`]s of its plants (created on a plant's first sample),
//! runs the per-sample pipeline and publishes every Estimate on `<prefix>/<plant>/estimate`
//! and each change of state on `<prefix>/<plant>/alarm`. Nothing heavy runs in a zenoh
//! callback or on the draining task.
//!
//! Every sample is accounted for: per plant, `received` = `processed` + the sum of
//! `rejected` (malformed JSON, wrong dimensions, non-finite values, out-of-order or
//! duplicate k, a full worker queue). A gap in k resets that plant's window (counted in
//! `gaps`): a window must hold consecutive samples.

use std::collections::{BTreeMap, HashMap};
use std::hash::{Hash, Hasher};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use serde::Serialize;
use tokio_util::sync::CancellationToken;
use zenoh::Session;
use zenoh::Wait;
use zenoh::handlers::FifoChannel;
use zenoh::pubsub::Publisher;

use super::keys::{self, PlantKeys, check_name, check_prefix};
use super::messages::{Alarm, IoSample};
use super::{ServiceError, json_publisher, reply_error, reply_json, zenoh_err};
use crate::config::Config;
use crate::error::IdentError;
use crate::estimator::detect::{HealthState, Thresholds};
use crate::estimator::model_file::FaultModel;
use crate::estimator::pipeline::Estimator;

/// How the diagnoser runs.
#[derive(Debug, Clone)]
pub struct DiagnoserOptions {
    /// Key prefix.
    pub prefix: String,
    /// Diagnoser id (in its status and liveliness keys).
    pub id: String,
    /// Worker threads.
    pub workers: usize,
    /// Capacity of each worker's queue (samples).
    pub queue_capacity: usize,
    /// How long the draining task waits for room in a full queue before dropping the
    /// sample (counted as `queue_full`).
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

/// Counters of one plant.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct PlantCounters {
    /// Messages received on the plant's io key.
    pub received: u64,
    /// Samples that went through the pipeline (one Estimate published each).
    pub processed: u64,
    /// Of those, windows that were identified (full window, no identification error).
    pub identified: u64,
    /// Alarms (state changes) published.
    pub alarms: u64,
    /// Gaps in k (each resets the window).
    pub gaps: u64,
    /// Samples refused, per reason.
    pub rejected: BTreeMap<String, u64>,
    /// Last k processed.
    pub last_k: Option<u64>,
    /// Samples in the window.
    pub window_fill: usize,
    /// Window length T.
    pub window_len: usize,
    /// Detection state of the last window.
    pub state: Option<HealthState>,
    /// Receive rate over the plant's lifetime (samples/s).
    pub rate_hz: f64,
    #[serde(skip)]
    first_seen: Option<Instant>,
}

impl PlantCounters {
    fn reject(&mut self, reason: &str) {
        *self.rejected.entry(reason.to_string()).or_default() += 1;
    }
}

/// The model in use, as reported in the status.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ModelInfo {
    /// Writer of the model file.
    pub created_by: String,
    /// Fault directions.
    pub directions: Vec<String>,
    /// Detection thresholds.
    pub thresholds: Thresholds,
}

/// The diagnoser's status (its status queryable and its final report).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DiagnoserStatus {
    /// "diagnoser".
    pub role: &'static str,
    /// Id.
    pub id: String,
    /// Worker threads.
    pub workers: usize,
    /// Seconds since start.
    pub uptime_s: f64,
    /// Messages on io keys outside any plant (cannot happen with the wildcard; kept
    /// so that every message is counted).
    pub unroutable: u64,
    /// Per plant.
    pub plants: BTreeMap<String, PlantCounters>,
    /// The model.
    pub model: ModelInfo,
}

struct Shared {
    status: Mutex<DiagnoserStatus>,
    started: Instant,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, DiagnoserStatus> {
        // A poisoned lock only means a worker panicked mid-update; the counters are
        // still the best information there is.
        self.status.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn snapshot(&self) -> DiagnoserStatus {
        let mut s = self.lock().clone();
        s.uptime_s = self.started.elapsed().as_secs_f64();
        for c in s.plants.values_mut() {
            if let Some(t0) = c.first_seen {
                let dt = t0.elapsed().as_secs_f64();
                c.rate_hz = if dt > 0.0 {
                    c.received as f64 / dt
                } else {
                    0.0
                };
            }
        }
        s
    }
}

struct Job {
    plant: Arc<str>,
    sample: IoSample,
}

struct Slot {
    estimator: Estimator,
    estimate_pub: Publisher<'static>,
    alarm_pub: Publisher<'static>,
    state: Option<HealthState>,
    last_k: Option<u64>,
}

fn declare(session: &Session, key: String) -> Result<Publisher<'static>, ServiceError> {
    json_publisher(session, key)
        .wait()
        .map_err(zenoh_err("declare publisher"))
}

fn state_name(s: Option<HealthState>) -> Option<String> {
    s.map(|s| s.as_str().to_string())
}

/// One worker thread: the pipelines of the plants routed to it.
fn worker(
    rx: flume::Receiver<Job>,
    session: Session,
    config: Arc<Config>,
    model: Arc<FaultModel>,
    prefix: String,
    shared: Arc<Shared>,
) {
    let mut slots: HashMap<Arc<str>, Slot> = HashMap::new();
    while let Ok(job) = rx.recv() {
        let Job { plant, sample } = job;
        if !slots.contains_key(&plant) {
            let keys = PlantKeys::new(&prefix, &plant);
            let made = Estimator::new(&config, &model)
                .map_err(ServiceError::from)
                .and_then(|estimator| {
                    Ok(Slot {
                        estimator,
                        estimate_pub: declare(&session, keys.estimate())?,
                        alarm_pub: declare(&session, keys.alarm())?,
                        state: None,
                        last_k: None,
                    })
                });
            match made {
                Ok(slot) => {
                    slots.insert(plant.clone(), slot);
                }
                Err(e) => {
                    tracing::error!(plant = %plant, error = %e, "cannot serve plant");
                    shared
                        .lock()
                        .plants
                        .entry(plant.to_string())
                        .or_default()
                        .reject("setup");
                    continue;
                }
            }
        }
        let Some(slot) = slots.get_mut(&plant) else {
            continue;
        };
        let mut gap = false;
        if let Some(last) = slot.last_k {
            if sample.k <= last {
                shared
                    .lock()
                    .plants
                    .entry(plant.to_string())
                    .or_default()
                    .reject("out_of_order");
                continue;
            }
            if sample.k > last + 1 {
                slot.estimator.reset();
                gap = true;
            }
        }
        let estimate = match slot.estimator.push(sample.k, &sample.u, &sample.y) {
            Ok(e) => e,
            Err(e) => {
                let reason = match e {
                    IdentError::Dimension { .. } => "dimension",
                    IdentError::NonFinite { .. } => "non_finite",
                    _ => "invalid",
                };
                tracing::debug!(plant = %plant, k = sample.k, error = %e, "sample refused");
                shared
                    .lock()
                    .plants
                    .entry(plant.to_string())
                    .or_default()
                    .reject(reason);
                continue;
            }
        };
        let body = serde_json::to_vec(estimate).unwrap_or_default();
        if let Err(e) = slot.estimate_pub.put(body).wait() {
            tracing::warn!(plant = %plant, error = %e, "publish estimate failed");
        }
        let new_state = estimate.state;
        let changed = new_state != slot.state;
        if changed {
            let alarm = Alarm {
                k: sample.k,
                from: state_name(slot.state),
                to: state_name(new_state),
                direction: estimate.direction.as_deref().map(str::to_string),
                delta_model: estimate.delta_model,
                delta_ann: estimate.delta_ann,
            };
            if new_state.is_some() || slot.state.is_some() {
                tracing::info!(plant = %plant, k = sample.k, from = ?alarm.from, to = ?alarm.to, "state change");
            }
            if let Err(e) = slot
                .alarm_pub
                .put(serde_json::to_vec(&alarm).unwrap_or_default())
                .wait()
            {
                tracing::warn!(plant = %plant, error = %e, "publish alarm failed");
            }
            slot.state = new_state;
        }
        let identified = estimate.state.is_some();
        slot.last_k = Some(sample.k);
        let mut st = shared.lock();
        let c = st.plants.entry(plant.to_string()).or_default();
        c.gaps += u64::from(gap);
        c.processed += 1;
        c.identified += u64::from(identified);
        c.alarms += u64::from(changed);
        c.last_k = Some(sample.k);
        c.window_fill = slot.estimator.window_fill();
        c.window_len = slot.estimator.window_len();
        c.state = new_state;
    }
}

/// How often the drain thread looks at the cancellation token while idle.
const DRAIN_POLL: Duration = Duration::from_millis(50);

/// The drain thread: parse, count and route every sample to its plant's worker.
fn drain(
    subscriber: zenoh::pubsub::Subscriber<
        zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>,
    >,
    senders: Vec<flume::Sender<Job>>,
    shared: Arc<Shared>,
    prefix: String,
    enqueue_timeout: Duration,
    cancel: CancellationToken,
) {
    let workers = senders.len();
    let mut names: HashMap<String, Arc<str>> = HashMap::new();
    while !cancel.is_cancelled() {
        let sample = match subscriber.recv_timeout(DRAIN_POLL) {
            Ok(Some(s)) => s,
            Ok(None) => continue,
            Err(_) => break,
        };
        let key = sample.key_expr().as_str();
        let Some(plant) = keys::plant_of(&prefix, key) else {
            shared.lock().unroutable += 1;
            continue;
        };
        let plant: Arc<str> = match names.get(plant) {
            Some(p) => p.clone(),
            None => {
                let p: Arc<str> = Arc::from(plant);
                names.insert(plant.to_string(), p.clone());
                p
            }
        };
        let parsed: Result<IoSample, _> = serde_json::from_slice(&sample.payload().to_bytes());
        {
            let mut st = shared.lock();
            let c = st.plants.entry(plant.to_string()).or_default();
            c.received += 1;
            c.first_seen.get_or_insert_with(Instant::now);
            if parsed.is_err() {
                c.reject("malformed");
            }
        }
        let Ok(sample) = parsed else {
            tracing::debug!(plant = %plant, "malformed sample");
            continue;
        };
        let w = worker_of(&plant, workers);
        let job = Job {
            plant: plant.clone(),
            sample,
        };
        if senders[w].send_timeout(job, enqueue_timeout).is_err() {
            tracing::warn!(plant = %plant, "worker queue full: sample dropped");
            shared
                .lock()
                .plants
                .entry(plant.to_string())
                .or_default()
                .reject("queue_full");
        }
    }
    drop(subscriber);
}

fn worker_of(plant: &str, workers: usize) -> usize {
    let mut h = std::collections::hash_map::DefaultHasher::new();
    plant.hash(&mut h);
    (h.finish() % workers as u64) as usize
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
        status: Mutex::new(DiagnoserStatus {
            role: "diagnoser",
            id: opts.id.clone(),
            workers,
            uptime_s: 0.0,
            unroutable: 0,
            plants: BTreeMap::new(),
            model: ModelInfo {
                created_by: model.created_by.clone(),
                directions: model.directions.iter().map(|d| d.name.clone()).collect(),
                thresholds: model.thresholds,
            },
        }),
        started: Instant::now(),
    });
    let mut senders = Vec::with_capacity(workers);
    let mut threads = Vec::with_capacity(workers);
    for w in 0..workers {
        let (tx, rx) = flume::bounded(opts.queue_capacity.max(1));
        senders.push(tx);
        let (session, config, model, prefix, shared) = (
            session.clone(),
            config.clone(),
            model.clone(),
            opts.prefix.clone(),
            shared.clone(),
        );
        let handle = std::thread::Builder::new()
            .name(format!("fdi-worker-{w}"))
            .spawn(move || worker(rx, session, config, model, prefix, shared))
            .map_err(|e| ServiceError::Config(format!("cannot start worker thread: {e}")))?;
        threads.push(handle);
    }
    let subscriber = session
        .declare_subscriber(keys::all_io(&opts.prefix))
        .with(FifoChannel::new(4096))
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
    let drain = {
        let (shared, prefix, cancel) = (shared.clone(), opts.prefix.clone(), cancel.clone());
        let timeout = opts.enqueue_timeout;
        std::thread::Builder::new()
            .name("fdi-drain".into())
            .spawn(move || drain(subscriber, senders, shared, prefix, timeout, cancel))
            .map_err(|e| ServiceError::Config(format!("cannot start the drain thread: {e}")))?
    };
    loop {
        tokio::select! {
            _ = cancel.cancelled() => break,
            q = status_q.recv_async() => if let Ok(q) = q {
                let key = q.key_expr().to_string();
                reply_json(&q, &key, &shared.snapshot()).await;
            },
            q = plant_status_q.recv_async() => if let Ok(q) = q {
                let key = q.key_expr().to_string();
                let snap = shared.snapshot();
                let mut any = false;
                for (plant, counters) in &snap.plants {
                    let concrete = PlantKeys::new(&opts.prefix, plant).diagnoser_status();
                    let matches = zenoh::key_expr::KeyExpr::try_from(concrete.as_str())
                        .is_ok_and(|k| q.key_expr().intersects(&k));
                    if matches {
                        any = true;
                        reply_json(&q, &concrete, counters).await;
                    }
                }
                if !any {
                    reply_error(&q, format!("no plant seen for {key}")).await;
                }
            },
        }
    }
    // The drain thread sees the cancellation within its poll period, drops the queues'
    // senders, and each worker finishes what it holds, then stops.
    let joined = tokio::task::spawn_blocking(move || {
        let _ = drain.join();
        for t in threads {
            let _ = t.join();
        }
    })
    .await;
    if joined.is_err() {
        tracing::error!("a worker thread panicked");
    }
    Ok(shared.snapshot())
}
