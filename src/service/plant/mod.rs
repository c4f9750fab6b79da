//! Plants on zenoh, simulated ([`run_plant`]) or played from a record
//! ([`run_recorded_plant`], [`crate::offline::recorded`]): each publishes its samples on
//! `<prefix>/<plant>/io` (and the δ in force on `.../truth`), takes fault commands on the
//! `.../control/fault` queryable — applied from the next sample, or refused with the
//! reason and the plant unchanged — answers `.../status/plant`, keeps its last samples
//! for `.../history` (a diagnoser that starts or loses samples mid-stream fills its
//! window from them), and holds a liveliness token.
//!
//! - `history`: the ring of the last samples and the history queryable's reply.
//! - `commands`: the plant's state between samples; fault commands applied or refused.
//! - `source`: a simulation or a record behind one face.
//! - `task`: the zenoh entities and the loop that publishes and answers.

mod commands;
mod history;
mod source;
mod task;

use std::sync::Arc;

use tokio_util::sync::CancellationToken;
use zenoh::Session;

use super::ServiceError;
use super::keys::Prefix;
use super::wire::MAX_BATCH;
use crate::config::Config;
use crate::message::PlantStatus;
use crate::offline::data::IoData;
use crate::offline::recorded::RecordedPlant;

pub use commands::apply_command;
pub use history::{History, history_from};
use source::Source;
use task::run_source;

/// How a plant runs.
#[derive(Debug, Clone)]
pub struct PlantOptions {
    /// Key prefix (checked when made).
    pub prefix: Prefix,
    /// Samples per second; `None` = as fast as possible.
    pub rate_hz: Option<f64>,
    /// Stop after this many samples; `None` = until cancelled.
    pub samples: Option<u64>,
    /// Wait until a subscriber matches the io key before the first sample (samples
    /// published before a match are lost).
    pub wait_for_subscriber: bool,
    /// Publish `.../truth` with every sample.
    pub publish_truth: bool,
    /// Samples kept for the `.../history` queryable (at most [`MAX_BATCH`]); 0 declares
    /// no history queryable. A diagnoser needs the window length T − 1 of them to
    /// publish a full-window estimate at once after a (re)start.
    pub history: usize,
}

/// The history a plant keeps unless told otherwise: the window length T, plus 2048
/// samples so that the T − 1 a diagnoser asks for are still there when its query
/// arrives (the plant goes on publishing meanwhile) and a short outage can be filled.
pub fn default_history(config: &Config) -> usize {
    (config.ident().window_len() + 2048).min(MAX_BATCH)
}

/// Run the plants `names` (plant i with seed `seed + i`) on one session until each has
/// published `opts.samples` or `cancel` fires; their final statuses in the order of
/// `names`.
///
/// # Errors
/// Per plant, as [`run_plant`] (a task that panicked gives [`ServiceError::Config`]).
pub async fn run_plants(
    session: &Session,
    names: &[String],
    config: &Config,
    seed: u64,
    opts: &PlantOptions,
    cancel: &CancellationToken,
) -> Vec<Result<PlantStatus, ServiceError>> {
    let tasks: Vec<_> = names
        .iter()
        .enumerate()
        .map(|(i, name)| {
            tokio::spawn(run_plant(
                session.clone(),
                name.clone(),
                config.clone(),
                seed.wrapping_add(i as u64),
                opts.clone(),
                cancel.clone(),
            ))
        })
        .collect();
    join_all(tasks).await
}

/// Run the recorded plants `names`, each playing `data` (once or `looping`), on one
/// session until each has published `opts.samples`, reached the end of a record played
/// once, or `cancel` fires; their final statuses in the order of `names`.
///
/// # Errors
/// Per plant, as [`run_recorded_plant`].
pub async fn run_recorded_plants(
    session: &Session,
    names: &[String],
    config: &Config,
    data: Arc<IoData>,
    looping: bool,
    opts: &PlantOptions,
    cancel: &CancellationToken,
) -> Vec<Result<PlantStatus, ServiceError>> {
    let tasks: Vec<_> = names
        .iter()
        .map(|name| {
            tokio::spawn(run_recorded_plant(
                session.clone(),
                name.clone(),
                config.clone(),
                data.clone(),
                looping,
                opts.clone(),
                cancel.clone(),
            ))
        })
        .collect();
    join_all(tasks).await
}

async fn join_all(
    tasks: Vec<tokio::task::JoinHandle<Result<PlantStatus, ServiceError>>>,
) -> Vec<Result<PlantStatus, ServiceError>> {
    let mut out = Vec::with_capacity(tasks.len());
    for t in tasks {
        out.push(match t.await {
            Ok(r) => r,
            Err(e) => Err(ServiceError::Config(format!("plant task failed: {e}"))),
        });
    }
    out
}

/// Largest |y| a simulated plant publishes. A plant driven unstable on purpose (a δ
/// outside the stable interval with `allow_unstable`) grows geometrically; once an
/// output passes this bound (or is not finite) the plant stops publishing, its status
/// says `diverged_at_k`, and [`run_plant`] returns.
pub const DIVERGENCE_LIMIT: f64 = 1e12;

/// Run one simulated plant until `opts.samples` are published, `cancel` fires, or it
/// diverges (see [`DIVERGENCE_LIMIT`]).
///
/// # Errors
/// [`ServiceError`] when the plant or its zenoh entities cannot be made.
pub async fn run_plant(
    session: Session,
    name: String,
    config: Config,
    seed: u64,
    opts: PlantOptions,
    cancel: CancellationToken,
) -> Result<PlantStatus, ServiceError> {
    let plant = Source::Sim(Box::new(config.plant(seed)?));
    run_source(session, name, config, plant, opts, cancel).await
}

/// Run one recorded plant ([`crate::offline::recorded`]): `data`'s rows, in the plant's units,
/// published as its samples with the same topics, queryables and token as a simulated
/// plant, once (it returns at the end of the record) or `looping` (k skips one index at
/// each wrap), until `opts.samples` are published or `cancel` fires. Fault commands and
/// the config's schedule act as [`crate::offline::recorded`] says; along a direction a record
/// cannot apply (an A direction) they are refused with the reason.
///
/// # Errors
/// [`ServiceError::Recorded`] when the record does not fit the config or the schedule
/// names a direction it cannot apply; [`ServiceError`] for the zenoh entities.
pub async fn run_recorded_plant(
    session: Session,
    name: String,
    config: Config,
    data: Arc<IoData>,
    looping: bool,
    opts: PlantOptions,
    cancel: CancellationToken,
) -> Result<PlantStatus, ServiceError> {
    let plant = Source::Recorded(Box::new(RecordedPlant::new(&config, data, looping)?));
    run_source(session, name, config, plant, opts, cancel).await
}
