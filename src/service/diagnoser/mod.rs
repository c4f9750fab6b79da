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
//!
//! The workers do not publish themselves: each hands its estimates and alarms to its
//! own publisher thread through a bounded outbox ([`outbox`]), so that a subscriber
//! that reads slowly holds up the publication of estimates, never the diagnosis; an
//! Estimate that finds the outbox full is dropped and counted as `unsent`.
//!
//! Warm starts: when a plant's samples come mid-stream — its first message has k > 0
//! (this diagnoser restarted, or the plant started earlier), or a gap not caused by
//! shedding — its worker holds the message and asks the plant's `<prefix>/<plant>/history`
//! queryable for the samples it lacks (an async query made by the diagnoser's loop, at
//! most [`HISTORY_IN_FLIGHT`] at a time). The reply's samples fill the window without
//! publishing Estimates (counted in `replayed`), then the held messages run: the first
//! Estimate after a restart has a full window. No reply within the history timeout, or
//! none that joins the held samples, and the plant starts cold as before.

mod dashboard;
pub mod fleet;
mod history;
mod operator;
pub mod outbox;
mod registry;
mod router;
mod view;
mod worker;

use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use tokio_util::sync::CancellationToken;
use zenoh::Session;

use super::alarm_book::{AlarmBook, MAX_RECORDS, MAX_SHELVE};
use super::journal::{JournalOptions, SharedJournal};
use super::keys::{self, Name, Prefix};
use super::wire::IoDecoder;
use super::{ServiceError, reply_json, zenoh_err};
use crate::config::Config;
use crate::estimator::model_file::FaultModel;
use crate::estimator::pipeline::Estimator;
use crate::message::{Alarm, DiagnoserStatus, ModelInfo, PlantCounters};
use crate::service::stats::PlantEntry;

use outbox::{OUTBOX_BYTES, OUTBOX_MESSAGES, Outbox};
use registry::{Registry, Shared, StatusQuery, reply_plant_status};
use router::{BufferPool, Job, Router, Task};
use worker::{HistoryRequest, Worker};

/// How the diagnoser runs.
#[derive(Debug, Clone)]
pub struct DiagnoserOptions {
    /// Key prefix (checked when made).
    pub prefix: Prefix,
    /// Diagnoser id (in its status and liveliness keys; checked when made).
    pub id: Name,
    /// Worker threads.
    pub workers: usize,
    /// Capacity of each worker's queue (messages).
    pub queue_capacity: usize,
    /// How long the router waits for room in a full queue before dropping the message
    /// (its samples counted as `queue_full`). The wait holds zenoh's receive thread, so
    /// it is kept short.
    pub enqueue_timeout: Duration,
    /// The most a message may wait in its worker's queue: older ones are shed when the
    /// worker reaches them (counted as `late`, the plant's window reset and the next
    /// Estimate saying `reset: overload`), so that an overloaded diagnoser keeps its
    /// latency near the budget instead of letting it grow. `None`: no budget.
    pub latency_budget: Option<Duration>,
    /// Most plants served at once: messages for a new plant beyond it are refused
    /// (counted as `refused_plants`), so a flood of forged plant ids cannot grow the
    /// diagnoser's memory without bound.
    pub max_plants: usize,
    /// Evict a plant after this long without a message (its pipeline and counters are
    /// dropped; a later message starts it afresh); `None` keeps plants for ever.
    pub idle_timeout: Option<Duration>,
    /// Count a message's wait against the latency budget from its publication when its
    /// sender time-stamped it (plants and `bench` do), so that time spent in zenoh's
    /// queues upstream counts as well; false: from its arrival in the diagnoser. Needs
    /// the senders' clocks synchronised well within the budget (one machine, or NTP);
    /// a stamp over a minute old or in the future is taken for a clock problem and the
    /// arrival is used.
    pub age_from_publication: bool,
    /// How long to wait for a plant's history when its samples come mid-stream (see the
    /// module doc); `None`: no history queries, cold starts only.
    pub history_timeout: Option<Duration>,
    /// Serve the live dashboard and `/metrics` on this address ([`crate::service::http`]);
    /// `None` (the default): no HTTP. A non-loopback address is bound with a warning.
    pub http: Option<SocketAddr>,
    /// Share the prefix's plants with the other diagnosers on it (the default): each
    /// serves the plants that rendezvous hashing over the live members gives it
    /// ([`fleet`]). False: serve every plant, whatever the others do (a hot standby).
    pub share_plants: bool,
    /// This diagnoser's weight in the fleet: its share of the plants relative to the
    /// others' (1 by default; must be a positive finite number).
    pub weight: f64,
    /// Keep an alarm journal ([`journal`]): every alarm is written to it before it is
    /// published, a restart continues the alarms it left active, and
    /// `<prefix>/<plant>/alarms` answers from it. `None` (the default): no journal.
    pub journal: Option<JournalOptions>,
    /// The longest shelve an operator may ask for (`diagnose --max-shelve`).
    pub max_shelve: Duration,
    /// The operators the dashboard takes alarm commands from (`--http-operators`);
    /// `None`: the page is read-only.
    pub http_operators: Option<Arc<crate::service::http::Operators>>,
}

/// Most history queries in flight at once; beyond, a plant starts cold (so that a flood
/// of new plant ids cannot make the diagnoser query without bound).
pub const HISTORY_IN_FLIGHT: usize = 64;

impl Default for DiagnoserOptions {
    fn default() -> Self {
        Self {
            prefix: "fdi".into(),
            id: "diagnoser".into(),
            workers: std::thread::available_parallelism().map_or(2, |n| n.get()),
            queue_capacity: 1024,
            enqueue_timeout: Duration::from_millis(10),
            latency_budget: Some(Duration::from_millis(100)),
            max_plants: 10_000,
            idle_timeout: Some(Duration::from_secs(600)),
            history_timeout: Some(Duration::from_millis(500)),
            age_from_publication: true,
            http: None,
            share_plants: true,
            weight: 1.0,
            journal: None,
            max_shelve: MAX_SHELVE,
            http_operators: None,
        }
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
    // Fail before subscribing if the model does not belong to the config.
    Estimator::new(&config, &model)?;
    if !(opts.weight.is_finite() && opts.weight > 0.0) {
        return Err(ServiceError::Config(format!(
            "the diagnoser's weight must be a positive number, not {}",
            opts.weight
        )));
    }
    // Bind first: a taken port fails the start before anything runs.
    let listener = match opts.http {
        Some(addr) => Some(dashboard::bind(addr).await?),
        None => None,
    };
    let workers = opts.workers.max(1);
    let journal = opts
        .journal
        .as_ref()
        .map(|j| Arc::new(SharedJournal::open(j)));
    let shared = Arc::new(Shared::new(&opts, workers, &model, journal));
    // The alarms this diagnoser left active: a plant's first message continues its
    // alarm (same id, no second raise), as for a plant taken over from a fleet member.
    if let Some(journal) = &shared.journal {
        let active = journal.active();
        for (plant, alarm) in &active {
            shared.fleet.follow_alarm(plant, alarm, shared.max_plants);
        }
        tracing::info!(alarms = active.len(), "active alarms read from the journal");
        // Their lifecycle: acknowledged or not, the plants shelved or out of service.
        let (alarms, actions) = journal.lifecycle(MAX_RECORDS);
        shared.book.restore(alarms, &actions);
    }
    let (history_tx, history_rx) = flume::bounded::<HistoryRequest>(HISTORY_IN_FLIGHT);
    let history = opts.history_timeout.map(|_| history_tx);
    let pool = Workers::start(&session, &config, &model, &opts, &shared, history)?;
    let http = match listener {
        Some(listener) => {
            let view = pool.view(&shared, opts.queue_capacity.max(1), &session, &opts.prefix);
            Some(dashboard::start(&session, &opts, listener, view, cancel.child_token()).await?)
        }
        None => None,
    };
    // The fleet before the first message: a member that starts serving alone would
    // take every plant of the prefix for a moment.
    let members = match opts.share_plants {
        true => Some(join_fleet(&session, &opts.prefix, &shared).await?),
        false => None,
    };
    // A fleet member follows every alarm of the prefix, so that a plant it takes over
    // (its owner gone, even killed) continues its active alarm instead of raising one.
    let _alarms = match opts.share_plants {
        true => Some(follow_alarms(&session, &opts.prefix, &shared).await?),
        false => None,
    };
    let router = pool.router(&shared, &config, &opts);
    let subscriber = session
        .declare_subscriber(keys::all_io(&opts.prefix))
        .callback(move |sample| router.route(sample))
        .await
        .map_err(zenoh_err("declare io subscriber"))?;
    let fetch = opts.history_timeout.map(|timeout| HistoryFetch {
        session: session.clone(),
        prefix: opts.prefix.to_string(),
        timeout,
        in_flight: Arc::new(tokio::sync::Semaphore::new(HISTORY_IN_FLIGHT)),
        rx: history_rx,
    });
    let serving = Serving {
        shared: shared.clone(),
        queues: pool.senders.clone(),
        fetch,
        prefix: opts.prefix.to_string(),
        idle_timeout: opts.idle_timeout,
    };
    serving.run(&session, &opts, members, cancel).await?;
    // No more messages after the undeclaration; each worker finishes what its queue
    // holds, sees the stop flag once idle, and stops.
    if let Err(e) = subscriber.undeclare().await {
        tracing::warn!(error = %e, "undeclare io subscriber");
    }
    if let Some(http) = http {
        http.stop().await;
    }
    pool.stop().await;
    Ok(shared.snapshot(&StatusQuery::default()))
}

impl Shared {
    /// The registry of a diagnoser of `workers` workers serving `model`, empty.
    fn new(
        opts: &DiagnoserOptions,
        workers: usize,
        model: &FaultModel,
        journal: Option<Arc<SharedJournal>>,
    ) -> Self {
        Shared {
            registry: Mutex::new(Registry::default()),
            started: Instant::now(),
            push_ns: (0..workers).map(|_| AtomicU64::new(0)).collect(),
            ident_time: (0..workers).map(|_| Default::default()).collect(),
            unroutable: AtomicU64::new(0),
            max_plants: opts.max_plants,
            refused_plants: AtomicU64::new(0),
            evicted_plants: AtomicU64::new(0),
            evicted_samples: AtomicU64::new(0),
            id: opts.id.to_string(),
            workers,
            fleet: registry::FleetState::new(&opts.id, opts.share_plants, opts.weight),
            journal,
            book: Arc::new(AlarmBook::new(opts.max_shelve)),
            model: ModelInfo {
                created_by: model.created_by.clone(),
                directions: model.directions.iter().map(|d| d.name.clone()).collect(),
                thresholds: model.thresholds,
            },
        }
    }
}

/// The worker threads, their queues and their publisher threads.
struct Workers {
    senders: Vec<flume::Sender<Job>>,
    threads: Vec<std::thread::JoinHandle<()>>,
    publishers: Vec<std::thread::JoinHandle<()>>,
    pool: Arc<BufferPool>,
    stop: Arc<AtomicBool>,
}

impl Workers {
    /// Start `shared.workers` workers, each with its queue and its publisher thread;
    /// `history`: where they ask for histories (`None`: cold starts only).
    fn start(
        session: &Session,
        config: &Arc<Config>,
        model: &Arc<FaultModel>,
        opts: &DiagnoserOptions,
        shared: &Arc<Shared>,
        history: Option<flume::Sender<HistoryRequest>>,
    ) -> Result<Self, ServiceError> {
        let workers = shared.workers;
        let capacity = opts.queue_capacity.max(1);
        let mut me = Workers {
            senders: Vec::with_capacity(workers),
            threads: Vec::with_capacity(workers),
            publishers: Vec::with_capacity(workers),
            pool: Arc::new(BufferPool::new(workers * capacity + 2 * workers)),
            stop: Arc::new(AtomicBool::new(false)),
        };
        for w in 0..workers {
            let (tx, rx) = flume::bounded(capacity);
            me.senders.push(tx);
            let (outbox, publisher) = Outbox::start(
                session.clone(),
                format!("fdi-publish-{w}"),
                (OUTBOX_MESSAGES, OUTBOX_BYTES),
                opts.latency_budget,
                shared.journal.clone(),
                shared.book.clone(),
            )
            .map_err(|e| ServiceError::Config(format!("cannot start publisher thread: {e}")))?;
            me.publishers.push(publisher);
            let worker = Worker {
                index: w,
                pool: me.pool.clone(),
                shared: shared.clone(),
                outbox,
                config: config.clone(),
                model: model.clone(),
                prefix: opts.prefix.to_string(),
                slots: Vec::new(),
                latency_budget: opts.latency_budget,
                decoder: IoDecoder::new(),
                out: Vec::new(),
                history: history.clone(),
                diagnoser: Arc::from(opts.id.as_str()),
            };
            let stop = me.stop.clone();
            let handle = std::thread::Builder::new()
                .name(format!("fdi-worker-{w}"))
                .spawn(move || worker.run(rx, stop))
                .map_err(|e| ServiceError::Config(format!("cannot start worker thread: {e}")))?;
            me.threads.push(handle);
        }
        Ok(me)
    }

    /// What the HTTP side reads.
    fn view(
        &self,
        shared: &Arc<Shared>,
        queue_capacity: usize,
        session: &Session,
        prefix: &str,
    ) -> view::View {
        view::View {
            shared: shared.clone(),
            queues: self.senders.clone(),
            queue_capacity,
            session: session.clone(),
            prefix: prefix.to_string(),
        }
    }

    /// The io subscriber's callback state, routing to these workers.
    fn router(&self, shared: &Arc<Shared>, config: &Config, opts: &DiagnoserOptions) -> Router {
        Router {
            shared: shared.clone(),
            overflowing: self
                .senders
                .iter()
                .map(|_| AtomicBool::new(false))
                .collect(),
            pool: self.pool.clone(),
            senders: self.senders.clone(),
            prefix: opts.prefix.to_string(),
            enqueue_timeout: opts.enqueue_timeout,
            m: config.model().n_inputs(),
            l: config.model().n_outputs(),
            age_from_publication: opts.age_from_publication,
        }
    }

    /// Raise the stop flag and join the workers, then their publishers (a worker's end
    /// drops its outbox: its publisher puts what is left and stops).
    async fn stop(self) {
        let Workers {
            threads,
            publishers,
            stop,
            ..
        } = self;
        stop.store(true, Ordering::Release);
        let joined = tokio::task::spawn_blocking(move || {
            for (w, t) in threads.into_iter().enumerate() {
                if t.join().is_err() {
                    tracing::error!(worker = w, "a worker thread panicked: its plants stopped");
                }
            }
            for (w, t) in publishers.into_iter().enumerate() {
                if t.join().is_err() {
                    tracing::error!(worker = w, "a publisher thread panicked");
                }
            }
        })
        .await;
        if joined.is_err() {
            tracing::error!("a worker thread panicked");
        }
    }
}

/// The history queries of warm starts (present when the diagnoser makes them).
struct HistoryFetch {
    session: Session,
    prefix: String,
    /// How long a query waits for its reply.
    timeout: Duration,
    /// At most [`HISTORY_IN_FLIGHT`] at once.
    in_flight: Arc<tokio::sync::Semaphore>,
    /// The workers' requests.
    rx: flume::Receiver<HistoryRequest>,
}

impl HistoryFetch {
    /// Query the plant's history for `request` and hand the reply (empty when none) to
    /// the plant's worker `to`, on a task of its own.
    fn spawn(&self, request: HistoryRequest, to: flume::Sender<Job>) {
        // The channel is as deep as the permits: one is free unless a query outlived
        // its timeout; then this plant starts cold.
        let permit = self.in_flight.clone().try_acquire_owned().ok();
        let (session, prefix, timeout) = (self.session.clone(), self.prefix.clone(), self.timeout);
        tokio::spawn(async move {
            let payload = match permit {
                Some(_permit) => fetch_history(&session, &prefix, &request, timeout).await,
                None => Vec::new(),
            };
            let job = Job {
                plant: request.plant,
                payload,
                task: Task::History,
                arrived: Instant::now(),
            };
            // Waits for room; fails only once the worker has stopped.
            let _ = to.send_async(job).await;
        });
    }
}

/// The next history request (never, without history queries).
async fn next_request(fetch: Option<&HistoryFetch>) -> Result<HistoryRequest, flume::RecvError> {
    match fetch {
        Some(f) => f.rx.recv_async().await,
        None => std::future::pending().await,
    }
}

/// The subscriber to the fleet's liveliness tokens.
type TokenSubscriber =
    zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

/// How long a diagnoser waits, at its start, for the liveliness tokens of the fleet
/// that is already there (the query ends as soon as every peer and router answered).
pub const FLEET_QUERY_TIMEOUT: Duration = Duration::from_secs(2);

/// Subscribe to the prefix's diagnoser tokens and read those already declared into the
/// roster. The subscriber comes first, so that no change between the two is missed
/// (the roster takes a token twice alike).
async fn join_fleet(
    session: &Session,
    prefix: &Prefix,
    shared: &Shared,
) -> Result<TokenSubscriber, ServiceError> {
    let key = keys::all_diagnoser_tokens(prefix);
    let members = session
        .liveliness()
        .declare_subscriber(&key)
        .await
        .map_err(zenoh_err("declare fleet liveliness subscriber"))?;
    let replies = session
        .liveliness()
        .get(&key)
        .timeout(FLEET_QUERY_TIMEOUT)
        .await
        .map_err(zenoh_err("query the fleet's liveliness tokens"))?;
    let mut twin = false;
    while let Ok(reply) = replies.recv_async().await {
        if let Ok(sample) = reply.result() {
            // This diagnoser has declared no token yet: an `alive` of its id is another's.
            twin |= keys::diagnoser_token(prefix, sample.key_expr().as_str())
                == Some(keys::DiagnoserToken::Alive(&shared.id));
            fleet_token(shared, prefix, sample);
        }
    }
    if twin {
        tracing::warn!(
            id = %shared.id,
            "another diagnoser on this prefix has this id: the two count as one member and both serve its plants (give each its own --id)"
        );
    }
    let ids = shared.fleet.roster().members().ids().join(", ");
    tracing::info!(members = %ids, "fleet joined: plants shared by rendezvous hashing");
    Ok(members)
}

/// Subscribe to the prefix's alarms into `shared`'s table of active ones (a callback:
/// alarms are rare, the table's lock is held for one insertion).
async fn follow_alarms(
    session: &Session,
    prefix: &Prefix,
    shared: &Arc<Shared>,
) -> Result<zenoh::pubsub::Subscriber<()>, ServiceError> {
    let (shared_cb, prefix_s) = (shared.clone(), prefix.to_string());
    let warned = AtomicBool::new(false);
    let subscriber = session
        .declare_subscriber(keys::all_alarms(prefix))
        .callback(move |sample| {
            let key = sample.key_expr().as_str();
            let Some(plant) = keys::plant_of(&prefix_s, key) else {
                return;
            };
            let Ok(alarm) = serde_json::from_slice::<Alarm>(&sample.payload().to_bytes()) else {
                tracing::debug!(key, "unreadable alarm on the bus: not followed");
                return;
            };
            if !shared_cb
                .fleet
                .follow_alarm(plant, &alarm, shared_cb.max_plants)
                && !warned.swap(true, Ordering::Relaxed)
            {
                tracing::warn!(
                    max_plants = shared_cb.max_plants,
                    "alarms of more plants than max_plants active: the others are not followed"
                );
            }
        })
        .await
        .map_err(zenoh_err("declare alarm subscriber"))?;
    // And the alarms already active (raised before this member started): every member
    // answers for the plants it serves that have one.
    let replies = session
        .get(format!("{}?alarmed", keys::all_diagnoser_status(prefix)))
        .timeout(FLEET_QUERY_TIMEOUT)
        .await
        .map_err(zenoh_err("query the fleet's active alarms"))?;
    let mut active = 0;
    while let Ok(reply) = replies.recv_async().await {
        let Ok(sample) = reply.result() else {
            continue; // a member without plants says so
        };
        let counters = serde_json::from_slice::<PlantCounters>(&sample.payload().to_bytes());
        if let (
            Some(plant),
            Ok(PlantCounters {
                active_alarm: Some(alarm),
                ..
            }),
        ) = (keys::plant_of(prefix, sample.key_expr().as_str()), counters)
        {
            active += usize::from(shared.fleet.follow_alarm(plant, &alarm, shared.max_plants));
        }
    }
    tracing::debug!(active, "active alarms of the fleet learnt");
    Ok(subscriber)
}

/// Apply one diagnoser token to the roster; true if the members changed.
fn fleet_token(shared: &Shared, prefix: &str, sample: &zenoh::sample::Sample) -> bool {
    let Some(token) = keys::diagnoser_token(prefix, sample.key_expr().as_str()) else {
        return false;
    };
    let present = sample.kind() == zenoh::sample::SampleKind::Put;
    shared.fleet.roster_mut().apply(token, present)
}

/// The next change of the fleet's tokens (never, when the plants are not shared).
async fn next_token(
    members: Option<&TokenSubscriber>,
) -> Result<zenoh::sample::Sample, zenoh::Error> {
    match members {
        Some(m) => m.recv_async().await,
        None => std::future::pending().await,
    }
}

/// The next query of an optional queryable (never, without one).
async fn next_query(
    q: Option<&zenoh::query::Queryable<zenoh::handlers::FifoChannelHandler<zenoh::query::Query>>>,
) -> Result<zenoh::query::Query, zenoh::Error> {
    match q {
        Some(q) => q.recv_async().await,
        None => std::future::pending().await,
    }
}

/// The next tick of the idle sweep (never, without one).
async fn next_sweep(sweep: Option<&mut tokio::time::Interval>) {
    match sweep {
        Some(t) => {
            t.tick().await;
        }
        None => std::future::pending().await,
    }
}

/// The diagnoser's own loop: status queries, history requests, plants' liveliness and
/// the idle sweep, until cancelled.
struct Serving {
    shared: Arc<Shared>,
    queues: Vec<flume::Sender<Job>>,
    fetch: Option<HistoryFetch>,
    prefix: String,
    idle_timeout: Option<Duration>,
}

impl Serving {
    /// Declare the diagnoser's queryables, token and liveliness subscriber, and serve
    /// them until `cancel` fires.
    async fn run(
        &self,
        session: &Session,
        opts: &DiagnoserOptions,
        members: Option<TokenSubscriber>,
        cancel: CancellationToken,
    ) -> Result<(), ServiceError> {
        let prefix = self.prefix.as_str();
        let id = opts.id.as_str();
        let status_q = session
            .declare_queryable(keys::diagnoser_status(prefix, id))
            .await
            .map_err(zenoh_err("declare status queryable"))?;
        let plant_status_q = session
            .declare_queryable(keys::all_diagnoser_status(prefix))
            .await
            .map_err(zenoh_err("declare plant status queryable"))?;
        // The operators' alarm commands (acknowledge, shelve).
        let operator_q = session
            .declare_queryable(keys::all_alarm_controls(prefix))
            .await
            .map_err(zenoh_err("declare alarm command queryable"))?;
        // Shelves run out: looked at every second.
        let mut expiry = tokio::time::interval(Duration::from_secs(1));
        expiry.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        // The alarm history, where the diagnoser keeps a journal.
        let history_q = match &self.shared.journal {
            Some(_) => Some(
                session
                    .declare_queryable(keys::all_alarm_histories(prefix))
                    .await
                    .map_err(zenoh_err("declare alarm history queryable"))?,
            ),
            None => None,
        };
        // The weight first: a member that sees the alive token knows the weight by then
        // (one session's declarations arrive in order).
        let _weight = match opts.share_plants {
            true => Some(
                session
                    .liveliness()
                    .declare_token(keys::diagnoser_weight(prefix, id, opts.weight))
                    .await
                    .map_err(zenoh_err("declare weight token"))?,
            ),
            false => None,
        };
        // Declared after the io subscriber: the others hand their plants over only once
        // this diagnoser already receives them (duplicates at the hand-over, not a gap).
        let _token = session
            .liveliness()
            .declare_token(keys::diagnoser_alive(prefix, id))
            .await
            .map_err(zenoh_err("declare liveliness token"))?;
        // Plants' liveliness: a token that goes away makes its plant stale.
        let alive = session
            .liveliness()
            .declare_subscriber(keys::all_plants_alive(prefix))
            .await
            .map_err(zenoh_err("declare liveliness subscriber"))?;
        tracing::info!(prefix = %prefix, workers = self.shared.workers, "diagnoser running");
        // The idle sweep: a few times per idle timeout (at most once per second).
        let mut sweep = self.idle_timeout.map(|idle| {
            let every = (idle / 4).clamp(Duration::from_millis(10), Duration::from_secs(1));
            tokio::time::interval(every)
        });
        let shared = &self.shared;
        let status_key = keys::diagnoser_status(prefix, id);
        loop {
            tokio::select! {
                _ = cancel.cancelled() => break,
                () = next_sweep(sweep.as_mut()) => self.evict_idle().await,
                q = status_q.recv_async() => if let Ok(q) = q { answer_status(&q, shared, &status_key).await },
                q = plant_status_q.recv_async() => if let Ok(q) = q { reply_plant_status(&q, shared, prefix).await },
                q = operator_q.recv_async() => if let Ok(q) = q { operator::answer(&q, shared, session, prefix).await },
                _ = expiry.tick() => operator::expire(session, shared, prefix).await,
                q = next_query(history_q.as_ref()) => if let (Ok(q), Some(j)) = (q, &shared.journal) { history::answer(&q, j, prefix, id).await },
                r = next_request(self.fetch.as_ref()) => if let Ok(r) = r { self.history(r) },
                a = alive.recv_async() => if let Ok(a) = a { self.liveliness(&a).await },
                t = next_token(members.as_ref()) => if let Ok(t) = t { self.fleet_changed(&t).await },
            }
        }
        Ok(())
    }

    /// Evict the plants idle for the idle timeout (their workers drop their pipelines).
    async fn evict_idle(&self) {
        let Some(idle) = self.idle_timeout else {
            return;
        };
        let idle = self.shared.evict_idle(idle);
        self.drop_plants(idle, "idle").await;
    }

    /// A diagnoser token came or went: where the members changed, hand the plants
    /// another member now owns over (their workers drop them; that member's first
    /// message of each starts it warm from the plant's history).
    async fn fleet_changed(&self, sample: &zenoh::sample::Sample) {
        if !fleet_token(&self.shared, &self.prefix, sample) {
            return;
        }
        let released = self.shared.release_unowned();
        let members = self.shared.fleet.roster().members().ids().join(", ");
        tracing::info!(%members, released = released.len(), "fleet changed");
        self.drop_plants(released, "hand-over").await;
    }

    /// Tell the workers of `plants` (taken out of the registry) to drop them.
    async fn drop_plants(&self, plants: Vec<Arc<PlantEntry>>, why: &str) {
        for plant in plants {
            let w = plant.worker;
            // Waits for room: the worker is draining its queue.
            if self.queues[w]
                .send_async(Job::of(plant, Task::Evict))
                .await
                .is_err()
            {
                tracing::error!(worker = w, why, "worker gone: plant not dropped");
            }
        }
    }

    /// A worker asks for a plant's history.
    fn history(&self, request: HistoryRequest) {
        if let Some(fetch) = &self.fetch {
            let to = self.queues[request.plant.worker].clone();
            fetch.spawn(request, to);
        }
    }

    /// A plant's liveliness token came or went: a plant gone goes stale.
    async fn liveliness(&self, a: &zenoh::sample::Sample) {
        if a.kind() != zenoh::sample::SampleKind::Delete {
            return;
        }
        let Some(plant) =
            keys::plant_of(&self.prefix, a.key_expr().as_str()).and_then(|n| self.shared.find(n))
        else {
            return;
        };
        let w = plant.worker;
        if self.queues[w]
            .send_async(Job::of(plant, Task::Stale))
            .await
            .is_err()
        {
            tracing::error!(worker = w, "worker gone: stale alarm not delivered");
        }
    }
}

/// Answer the diagnoser's status query (`plants=none`, `plants_prefix=P`) on its own key
/// `<prefix>/_diagnoser/<id>/status`, never the query's: a `get` of
/// `<prefix>/_diagnoser/*/status` with the default consolidation keeps one reply per key,
/// so replies on the query's key would hide all diagnosers but one.
async fn answer_status(q: &zenoh::query::Query, shared: &Shared, key: &str) {
    let sq = StatusQuery::from_parameters(q.parameters());
    reply_json(q, key, &shared.snapshot(&sq)).await;
}

/// Ask the plant's history queryable for its samples from `request.from`: the first
/// good reply's payload, or empty (no reply in time, or an error reply).
async fn fetch_history(
    session: &Session,
    prefix: &str,
    request: &HistoryRequest,
    timeout: Duration,
) -> Vec<u8> {
    let key = keys::PlantKeys::new(prefix, &request.plant.name).history();
    let replies = match session
        .get(format!("{key}?from={}", request.from))
        .timeout(timeout)
        .await
    {
        Ok(replies) => replies,
        Err(e) => {
            tracing::debug!(%key, error = %e, "history query failed");
            return Vec::new();
        }
    };
    while let Ok(reply) = replies.recv_async().await {
        match reply.result() {
            Ok(sample) => return sample.payload().to_bytes().into_owned(),
            Err(e) => {
                tracing::debug!(%key, reply = %String::from_utf8_lossy(&e.payload().to_bytes()), "history refused");
            }
        }
    }
    Vec::new()
}
