//! A load generator for the diagnoser (the engine of `markov-fdi bench`): P simulated
//! plants at R Hz each — the library's plant simulator from the config, so the
//! diagnoser identifies real data — publish on `<prefix>/<plant>/io` in one of the
//! [`super::wire`] forms; the generator subscribes to the estimates, matches each to
//! its (plant, k) and measures the latency from the `put` of the message that carried
//! the sample to the arrival of its estimate. Samples are scheduled at fixed times
//! (plant i's messages are spread evenly over the period) and never published ahead of
//! schedule; when the generator falls behind, the lag is reported.
//!
//! Plant names are `<names><index>` (e.g. `b4711t0p17`), so several runs against one
//! diagnoser never reuse a plant (a reused name would continue at k = 0 and be refused
//! as out of order).
//!
//! - `generator`: the plants and the publishing thread on its schedule.
//! - `matcher`: the estimate subscription, matching each Estimate to its publication.
//! - `push_time`: [`time_push`], `Estimator::push` alone, for comparison.
//!
//! The io encoders the generator uses live with the decoders, in [`super::wire`].

mod generator;
mod matcher;
mod push_time;

use std::sync::Arc;
use std::sync::atomic::Ordering::Relaxed;
use std::time::{Duration, Instant};

use hdrhistogram::Histogram;
use serde::Serialize;
use zenoh::Session;

use super::keys::{Name, Prefix};
use super::wire::MAX_BATCH;
use super::{ServiceError, zenoh_err};
use crate::config::Config;
use generator::{Generator, Published};
use matcher::Receiver;

pub use push_time::time_push;

/// How samples are put on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum WireForm {
    /// One JSON sample per message (batch 1), or JSON batches.
    Json,
    /// Binary batches.
    Binary,
}

/// One load run.
#[derive(Debug, Clone)]
pub struct LoadOptions {
    /// Key prefix (checked when made).
    pub prefix: Prefix,
    /// Plant names are `names` + index (checked when made).
    pub names: Name,
    /// Plants.
    pub plants: usize,
    /// Samples per second per plant.
    pub rate_hz: f64,
    /// Samples per message (1 with JSON = the default one-sample form).
    pub batch: usize,
    /// JSON or binary.
    pub form: WireForm,
    /// How long to publish.
    pub duration: Duration,
    /// How long to wait after the last publication for the last estimates.
    pub grace: Duration,
    /// Seed of plant 0 (plant i uses seed + i).
    pub seed: u64,
}

/// Latency percentiles (microseconds) of the estimates received.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Latency {
    /// Estimates measured.
    pub count: u64,
    /// Median.
    pub p50_us: f64,
    /// 99th percentile.
    pub p99_us: f64,
    /// 99.9th percentile.
    pub p999_us: f64,
    /// Largest.
    pub max_us: f64,
    /// Mean.
    pub mean_us: f64,
}

impl Latency {
    fn of(h: &Histogram<u64>) -> Self {
        let us = |ns: u64| ns as f64 / 1e3;
        Self {
            count: h.len(),
            p50_us: us(h.value_at_quantile(0.5)),
            p99_us: us(h.value_at_quantile(0.99)),
            p999_us: us(h.value_at_quantile(0.999)),
            max_us: us(h.max()),
            mean_us: h.mean() / 1e3,
        }
    }
}

/// What the generator saw.
#[derive(Debug, Clone, Default, Serialize)]
pub struct LoadReport {
    /// Plants.
    pub plants: usize,
    /// Rate per plant (Hz).
    pub rate_hz: f64,
    /// Samples per message.
    pub batch: usize,
    /// Offered load P·R (samples/s).
    pub offered_per_s: f64,
    /// Samples due by the schedule over the duration.
    pub scheduled: u64,
    /// Samples published.
    pub published: u64,
    /// Messages published.
    pub messages: u64,
    /// Publishing time (s).
    pub publish_s: f64,
    /// Samples whose estimate arrived.
    pub estimated: u64,
    /// Estimates per second from the first publication to the last estimate.
    pub sustained_per_s: f64,
    /// Published samples without an estimate at the end of the grace period.
    pub lost: u64,
    /// Estimates that arrived for a k never published, or twice.
    pub unexpected: u64,
    /// Estimates too late to match (their publication time was overwritten).
    pub unmatched: u64,
    /// Latency from publication to estimate arrival.
    pub latency: Latency,
    /// How far publication fell behind the schedule at worst (ms).
    pub max_lag_ms: f64,
    /// The generator process's CPU time over the run (s).
    pub generator_cpu_s: Option<f64>,
}

/// Run one load against the diagnoser reachable through `session`.
///
/// # Errors
/// [`ServiceError`] when the plants or the zenoh entities cannot be made, or the
/// diagnoser's subscription never matches the plants' keys.
pub async fn run_load(
    session: &Session,
    config: &Config,
    opts: &LoadOptions,
) -> Result<LoadReport, ServiceError> {
    let batch = opts.batch.clamp(1, MAX_BATCH);
    if !(opts.rate_hz > 0.0 && opts.rate_hz.is_finite()) || opts.plants == 0 {
        return Err(ServiceError::Config(format!(
            "a load needs plants >= 1 and a rate > 0 (got {} plants at {} Hz)",
            opts.plants, opts.rate_hz
        )));
    }
    let receiver = Arc::new(Receiver::new(opts, batch, Instant::now())?);
    let sub = {
        let r = receiver.clone();
        session
            .declare_subscriber(format!("{}/*/estimate", opts.prefix))
            .callback(move |s| r.on_estimate(s))
            .await
            .map_err(zenoh_err("declare estimate subscriber"))?
    };
    let generator = Generator::new(config, opts, batch)?;
    generator.wait_for_diagnoser(session).await?;
    let cpu0 = super::stats::process_usage().0;
    let start = Instant::now();
    let start_ns = receiver.t0.elapsed().as_nanos() as u64;
    let (session2, receiver2) = (session.clone(), receiver.clone());
    let published =
        tokio::task::spawn_blocking(move || generator.run(&session2, &receiver2, start))
            .await
            .map_err(|e| ServiceError::Config(format!("publisher thread: {e}")))??;
    let publish_s = start.elapsed().as_secs_f64();
    // Wait for the last estimates (every published sample answered) or the grace.
    let grace_end = Instant::now() + opts.grace;
    while receiver.estimated() < published.samples && Instant::now() < grace_end {
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
    let cpu1 = super::stats::process_usage().0;
    drop(sub);
    let mut report = LoadReport::of(opts, batch, &published, &receiver, start_ns);
    report.publish_s = publish_s;
    report.generator_cpu_s = cpu0.zip(cpu1).map(|(a, b)| b - a);
    Ok(report)
}

impl LoadReport {
    /// The report of a run of `opts` that published `published` from `start_ns` on
    /// (the receiver's clock), without its publishing time and CPU.
    fn of(
        opts: &LoadOptions,
        batch: usize,
        published: &Published,
        receiver: &Receiver,
        start_ns: u64,
    ) -> Self {
        let estimated = receiver.estimated();
        let last = receiver.last_arrival_ns.load(Relaxed);
        let span = last.saturating_sub(start_ns) as f64 * 1e-9;
        LoadReport {
            plants: opts.plants,
            rate_hz: opts.rate_hz,
            batch,
            offered_per_s: opts.plants as f64 * opts.rate_hz,
            scheduled: published.scheduled,
            published: published.samples,
            messages: published.messages,
            publish_s: 0.0,
            estimated,
            sustained_per_s: if span > 0.0 {
                estimated as f64 / span.max(opts.duration.as_secs_f64())
            } else {
                0.0
            },
            lost: receiver.lost(),
            unexpected: receiver.unexpected.load(Relaxed),
            unmatched: receiver.unmatched.load(Relaxed),
            latency: receiver.latency(),
            max_lag_ms: published.max_lag_ns as f64 / 1e6,
            generator_cpu_s: None,
        }
    }
}
