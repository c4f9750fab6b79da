//! The plant task on zenoh: declare the plant's keys, wait for a subscriber if asked,
//! then one loop that answers the queryables between samples and publishes each sample
//! (and its truth) on time. The loop's `select!` only names the event; small functions
//! handle each one (rustfmt does not format inside the macro).
//!
//! The publishing path reuses its sample, truth message and encoding buffer: one
//! allocation per message, the payload zenoh must own.

use std::time::{Duration, Instant};

use tokio_util::sync::CancellationToken;
use zenoh::Session;
use zenoh::handlers::FifoChannelHandler;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::Publisher;
use zenoh::query::{Query, Queryable};

use super::commands::Runner;
use super::history::answer_history;
use super::source::Source;
use super::{DIVERGENCE_LIMIT, PlantOptions};
use crate::config::{Config, OperatingPoint};
use crate::message::{IoSample, PlantStatus, Schema, Truth};
use crate::service::keys::{PlantKeys, check_name};
use crate::service::wire::MAX_BATCH;
use crate::service::{ServiceError, encode_into, json_publisher, reply_json, zenoh_err};

type Queries = Queryable<FifoChannelHandler<Query>>;

/// The zenoh entities of one plant (dropping them undeclares them).
struct Entities {
    io: Publisher<'static>,
    truth: Publisher<'static>,
    control: Queries,
    status: Queries,
    /// `None` when the plant keeps no history.
    history: Option<Queries>,
    _token: LivelinessToken,
}

impl Entities {
    async fn declare(
        session: &Session,
        keys: &PlantKeys,
        history: bool,
    ) -> Result<Self, ServiceError> {
        let io = json_publisher(session, keys.io())
            .await
            .map_err(zenoh_err("declare io publisher"))?;
        let truth = json_publisher(session, keys.truth())
            .await
            .map_err(zenoh_err("declare truth publisher"))?;
        let control = queryable(session, keys.control_fault(), "declare control queryable").await?;
        let status = queryable(session, keys.plant_status(), "declare status queryable").await?;
        let history = match history {
            true => Some(queryable(session, keys.history(), "declare history queryable").await?),
            false => None,
        };
        let _token = session
            .liveliness()
            .declare_token(keys.plant_alive())
            .await
            .map_err(zenoh_err("declare liveliness token"))?;
        Ok(Self {
            io,
            truth,
            control,
            status,
            history,
            _token,
        })
    }

    /// Wait until a subscriber matches the io key, answering fault commands meanwhile;
    /// false when `cancel` fired first.
    async fn wait_for_subscriber(
        &self,
        runner: &mut Runner,
        cancel: &CancellationToken,
    ) -> Result<bool, ServiceError> {
        tracing::info!(key = %self.io.key_expr(), "waiting for a subscriber");
        let listener = self
            .io
            .matching_listener()
            .await
            .map_err(zenoh_err("matching listener"))?;
        let status = self.io.matching_status().await;
        if status.map_err(zenoh_err("matching status"))?.matching() {
            return Ok(true);
        }
        loop {
            tokio::select! {
                _ = cancel.cancelled() => return Ok(false),
                s = listener.recv_async() => match s {
                    Ok(s) if !s.matching() => {}
                    // Matched, or the listener is gone: publish.
                    _ => return Ok(true),
                },
                q = self.control.recv_async() => if let Ok(q) = q { runner.command(&q, self.control.key_expr()).await },
            }
        }
    }
}

async fn queryable(
    session: &Session,
    key: String,
    context: &'static str,
) -> Result<Queries, ServiceError> {
    session
        .declare_queryable(key)
        .await
        .map_err(zenoh_err(context))
}

/// The key of an optional queryable ("" without one: then no query arrives).
fn history_key(q: Option<&Queries>) -> &str {
    q.map_or("", |q| q.key_expr().as_str())
}

/// The next query of an optional queryable (never, without one).
async fn next_query(q: Option<&Queries>) -> Result<Query, zenoh::Error> {
    match q {
        Some(h) => h.recv_async().await,
        None => std::future::pending().await,
    }
}

/// The next sample's turn: the ticker's next tick, or at once (after yielding) with no
/// rate.
async fn turn(ticker: Option<&mut tokio::time::Interval>) {
    match ticker {
        Some(t) => {
            t.tick().await;
        }
        None => tokio::task::yield_now().await,
    }
}

/// Answer `.../status/plant` on the queryable's own (concrete) key, not the query's: a
/// default, consolidated `get` of `<prefix>/*/status/plant` keeps one reply per key.
async fn answer_status(runner: &mut Runner, query: &Query, key: &str) {
    let s = runner.snapshot();
    reply_json(query, key, &s).await;
}

/// The publishing side of the loop: the buffers reused on every sample.
struct Publishing {
    op: OperatingPoint,
    period: Option<Duration>,
    publish_truth: bool,
    sample: IoSample,
    truth: Truth,
    buf: Vec<u8>,
}

impl Publishing {
    fn new(runner: &Runner, opts: &PlantOptions) -> Self {
        let model = runner.config.model();
        Self {
            op: runner.config.operating_point().clone(),
            period: opts.rate_hz.map(|hz| Duration::from_secs_f64(1.0 / hz)),
            publish_truth: opts.publish_truth,
            sample: IoSample {
                schema: Schema,
                k: 0,
                t: 0.0,
                u: vec![0.0; model.n_inputs()],
                y: vec![0.0; model.n_outputs()],
            },
            truth: Truth {
                schema: Schema,
                k: 0,
                deltas: runner.deltas(),
            },
            buf: Vec::new(),
        }
    }

    /// Make and publish the next sample; false when the plant stops (the record ended,
    /// or the plant diverged: see [`DIVERGENCE_LIMIT`]).
    async fn next(
        &mut self,
        session: &Session,
        e: &Entities,
        runner: &mut Runner,
    ) -> Result<bool, ServiceError> {
        runner.expire_faults(runner.plant.k());
        let s = &mut self.sample;
        let Some(k) = runner.plant.step(&self.op, &mut s.u, &mut s.y) else {
            tracing::info!(plant = %runner.name, "the record ends: the plant stops publishing");
            return Ok(false);
        };
        if !s.y.iter().all(|v| v.abs() <= DIVERGENCE_LIMIT) {
            // NaN fails the test too. The sample is not published: JSON has no inf or
            // NaN, and a reader would only see the plant blow up.
            tracing::warn!(plant = %runner.name, k, "the plant diverged: it stops publishing");
            runner.status.diverged_at_k = Some(k);
            return Ok(false);
        }
        s.k = k;
        s.t = self.period.map_or(k as f64, |p| k as f64 * p.as_secs_f64());
        if self.publish_truth {
            self.put_truth(e, runner, k).await?;
        }
        encode_into(&mut self.buf, "sample", &self.sample)?;
        // Time-stamped, so that a diagnoser ages the sample from its publication.
        e.io.put(self.buf.clone())
            .timestamp(session.new_timestamp())
            .await
            .map_err(zenoh_err("publish sample"))?;
        runner.history.push(k, &self.sample.u, &self.sample.y);
        runner.started.get_or_insert_with(Instant::now);
        runner.status.published += 1;
        Ok(true)
    }

    /// Publish the δ in force at sample k.
    async fn put_truth(
        &mut self,
        e: &Entities,
        runner: &Runner,
        k: u64,
    ) -> Result<(), ServiceError> {
        self.truth.k = k;
        for (name, &v) in runner.plant.names().zip(runner.plant.deltas()) {
            if let Some(d) = self.truth.deltas.get_mut(name) {
                *d = v;
            }
        }
        encode_into(&mut self.buf, "truth", &self.truth)?;
        e.truth
            .put(self.buf.clone())
            .await
            .map_err(zenoh_err("publish truth"))
    }
}

/// Run `plant` as the plant `name` until `opts.samples` are published, `cancel` fires,
/// a record played once ends, or the plant diverges.
pub(super) async fn run_source(
    session: Session,
    name: String,
    config: Config,
    plant: Source,
    opts: PlantOptions,
    cancel: CancellationToken,
) -> Result<PlantStatus, ServiceError> {
    check_name("plant", &name)?;
    if opts.history > MAX_BATCH {
        return Err(ServiceError::Config(format!(
            "a plant keeps at most {MAX_BATCH} samples of history (asked: {})",
            opts.history
        )));
    }
    let keys = PlantKeys::new(opts.prefix.as_str(), &name);
    let e = Entities::declare(&session, &keys, opts.history > 0).await?;
    let mut runner = Runner::new(name, config, plant, opts.history);
    if opts.wait_for_subscriber && !e.wait_for_subscriber(&mut runner, &cancel).await? {
        return Ok(runner.snapshot());
    }
    let mut out = Publishing::new(&runner, &opts);
    let mut ticker = out.period.map(tokio::time::interval);
    while opts.samples.is_none_or(|n| runner.status.published < n) {
        tokio::select! {
            biased;
            _ = cancel.cancelled() => break,
            q = e.control.recv_async() => if let Ok(q) = q { runner.command(&q, e.control.key_expr()).await },
            q = e.status.recv_async() => if let Ok(q) = q { answer_status(&mut runner, &q, e.status.key_expr().as_str()).await },
            q = next_query(e.history.as_ref()) => if let Ok(q) = q { answer_history(&mut runner.history, &q, history_key(e.history.as_ref())).await },
            () = turn(ticker.as_mut()) => if !out.next(&session, &e, &mut runner).await? { break },
        }
    }
    Ok(runner.snapshot())
}
