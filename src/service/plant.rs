//! Plants on zenoh, simulated ([`run_plant`]) or played from a record
//! ([`run_recorded_plant`], [`crate::recorded`]): each publishes its samples on
//! `<prefix>/<plant>/io` (and the δ in force on `.../truth`), takes fault commands on the
//! `.../control/fault` queryable — applied from the next sample, or refused with the
//! reason and the plant unchanged — answers `.../status/plant`, keeps its last samples
//! for `.../history` (a diagnoser that starts or loses samples mid-stream fills its
//! window from them), and holds a liveliness token.
//!
//! The publishing path reuses its sample, truth message and encoding buffer: one
//! allocation per message, the payload zenoh must own.

use std::collections::{BTreeMap, VecDeque};
use std::sync::Arc;
use std::time::{Duration, Instant};

use tokio_util::sync::CancellationToken;
use zenoh::Session;
use zenoh::query::Query;

use super::keys::{PlantKeys, check_name};
use super::wire::{MAX_BATCH, binary_encoding, write_binary_batch};
use super::{ServiceError, encode_into, json_publisher, reply_error, reply_json, zenoh_err};
use crate::config::{Config, OperatingPoint};
use crate::data::IoData;
use crate::message::{FaultAck, FaultCommand, IoSample, PlantStatus, Schema, Truth};
use crate::recorded::RecordedPlant;
use crate::sim::Plant;

/// How a plant runs.
#[derive(Debug, Clone)]
pub struct PlantOptions {
    /// Key prefix.
    pub prefix: String,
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

/// The last samples a plant published, for its `.../history` queryable: a ring of at
/// most `cap` consecutive samples.
#[derive(Debug, Clone)]
pub struct History {
    cap: usize,
    m: usize,
    l: usize,
    /// k of the oldest sample kept.
    k0: u64,
    /// Sample by sample: u then y.
    values: VecDeque<f64>,
    /// The reply being encoded (reused).
    out: Vec<u8>,
}

impl History {
    /// An empty history of at most `cap` samples of m inputs and l outputs.
    pub fn new(cap: usize, m: usize, l: usize) -> Self {
        Self {
            cap: cap.min(MAX_BATCH),
            m,
            l,
            k0: 0,
            values: VecDeque::with_capacity(cap.min(MAX_BATCH) * (m + l)),
            out: Vec::new(),
        }
    }

    /// Samples kept.
    pub fn len(&self) -> usize {
        self.values.len() / (self.m + self.l).max(1)
    }

    /// Whether none is kept.
    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }

    /// Keep sample k (the oldest goes when full). A k that does not follow the last one
    /// starts the history afresh: it holds consecutive samples only.
    pub fn push(&mut self, k: u64, u: &[f64], y: &[f64]) {
        if self.cap == 0 {
            return;
        }
        if !self.is_empty() && self.k0 + self.len() as u64 != k {
            self.values.clear();
        }
        if self.is_empty() {
            self.k0 = k;
        }
        if self.len() == self.cap {
            self.values.drain(..self.m + self.l);
            self.k0 += 1;
        }
        self.values.extend(u.iter().chain(y));
    }

    /// The samples with k ≥ `from` as one binary io batch
    /// ([`crate::service::wire`]), or `None` when there are none.
    pub fn encode_from(&mut self, from: u64) -> Option<&[u8]> {
        let w = self.m + self.l;
        let skip = from.saturating_sub(self.k0).min(self.len() as u64) as usize;
        if skip == self.len() {
            return None;
        }
        self.out.clear();
        let values = &self.values.make_contiguous()[skip * w..];
        write_binary_batch(&mut self.out, self.k0 + skip as u64, self.m, self.l, values);
        Some(&self.out)
    }
}

/// The `from` parameter of a history query (`from=<k>`; 0 when absent).
///
/// # Errors
/// The reason, when `from` is not an unsigned integer.
pub fn history_from(parameters: &str) -> Result<u64, String> {
    for pair in parameters.split(['&', ';']).filter(|p| !p.is_empty()) {
        let (name, value) = pair.split_once('=').unwrap_or((pair, ""));
        if name == "from" {
            return value.parse().map_err(|_| {
                format!("from={value:?}: expected a sample index (an unsigned integer)")
            });
        }
    }
    Ok(0)
}

/// What a plant task runs: a simulation of the config's model, or a record.
#[derive(Debug, Clone)]
enum Source {
    Sim(Box<Plant>),
    Recorded(Box<RecordedPlant>),
}

impl Source {
    fn k(&self) -> u64 {
        match self {
            Self::Sim(p) => p.k(),
            Self::Recorded(p) => p.k(),
        }
    }

    fn names(&self) -> impl Iterator<Item = &str> {
        let dirs = match self {
            Self::Sim(p) => p.directions(),
            Self::Recorded(p) => p.directions(),
        };
        dirs.iter().map(|d| d.name.as_str())
    }

    fn deltas(&self) -> &[f64] {
        match self {
            Self::Sim(p) => p.deltas(),
            Self::Recorded(p) => p.deltas(),
        }
    }

    fn direction_index(&self, name: &str) -> Result<usize, String> {
        match self {
            Self::Sim(p) => p.direction_index(name).map_err(|e| e.to_string()),
            Self::Recorded(p) => p.direction_index(name).map_err(|e| e.to_string()),
        }
    }

    fn set_fault(&mut self, name: &str, delta: f64) -> Result<(), String> {
        match self {
            Self::Sim(p) => p.set_fault(name, delta).map_err(|e| e.to_string()),
            Self::Recorded(p) => p.set_fault(name, delta).map_err(|e| e.to_string()),
        }
    }

    /// Of the model in force (a record's dynamics are not changed by its faults).
    fn spectral_radius(&self) -> Option<f64> {
        match self {
            Self::Sim(p) => Some(p.current().spectral_radius()),
            Self::Recorded(_) => None,
        }
    }

    /// The next sample in the plant's units into `u`, `y`: its k, or `None` at the end
    /// of a record played once.
    fn step(&mut self, op: &OperatingPoint, u: &mut [f64], y: &mut [f64]) -> Option<u64> {
        match self {
            Self::Sim(p) => {
                let k = p.step(u, y);
                // The model's deviations plus the configured operating point (zero
                // unless commissioned).
                for (v, o) in u.iter_mut().zip(&op.input) {
                    *v += o;
                }
                for (v, o) in y.iter_mut().zip(&op.output) {
                    *v += o;
                }
                Some(k)
            }
            // Recorded values hold the operating point already.
            Self::Recorded(p) => {
                let (pass, k) = (p.passes(), p.step(u, y)?);
                if p.passes() != pass {
                    tracing::info!(
                        k,
                        pass = p.passes(),
                        rows = p.rows(),
                        "the record wrapped: k skips one index, so a diagnoser resets its window"
                    );
                }
                Some(k)
            }
        }
    }
}

struct Runner {
    name: String,
    config: Config,
    plant: Source,
    /// Commanded faults that end at a sample: direction index → first sample without.
    until: BTreeMap<usize, u64>,
    status: PlantStatus,
    started: Option<Instant>,
    history: History,
}

impl Runner {
    fn deltas(&self) -> BTreeMap<String, f64> {
        self.plant
            .names()
            .zip(self.plant.deltas())
            .map(|(d, &v)| (d.to_string(), v))
            .collect()
    }

    /// Apply a command from the next sample on, or say why not (plant unchanged).
    fn apply(&mut self, payload: Option<&[u8]>) -> Result<FaultAck, String> {
        let bytes = payload.ok_or(
            "empty command: send JSON such as {\"direction\": \"a_row1\", \"delta\": 0.3}",
        )?;
        let cmd: FaultCommand = serde_json::from_slice(bytes).map_err(|e| {
            format!("malformed command ({e}); expected {{\"direction\": NAME, \"delta\": NUMBER, \"duration_samples\": N}} or {{\"clear\": true}}")
        })?;
        let from_k = self.plant.k();
        let names: Vec<String> = self.plant.names().map(str::to_string).collect();
        if cmd.clear {
            if cmd.delta.is_some() {
                return Err("a clear command takes no delta".into());
            }
            let targets: Vec<usize> = match &cmd.direction {
                Some(name) => vec![self.plant.direction_index(name)?],
                None => (0..names.len()).collect(),
            };
            for idx in targets {
                self.plant.set_fault(&names[idx], 0.0)?;
                self.until.remove(&idx);
            }
            return Ok(self.ack(from_k, None));
        }
        let name = cmd.direction.ok_or("missing \"direction\"")?;
        let delta = cmd.delta.ok_or("missing \"delta\"")?.value()?;
        self.config
            .check_delta(&name, delta)
            .map_err(|e| e.to_string())?;
        if cmd.duration_samples == Some(0) {
            return Err("duration_samples must be at least 1".into());
        }
        let until_k = match cmd.duration_samples {
            Some(d) => Some(from_k.checked_add(d).ok_or_else(|| {
                format!("duration_samples {d} from sample {from_k} runs past the last sample index")
            })?),
            None => None,
        };
        let idx = self.plant.direction_index(&name)?;
        self.plant.set_fault(&name, delta)?;
        match until_k {
            Some(u) => self.until.insert(idx, u),
            None => self.until.remove(&idx),
        };
        Ok(self.ack(from_k, until_k))
    }

    fn ack(&self, from_k: u64, until_k: Option<u64>) -> FaultAck {
        let rho = self.plant.spectral_radius().unwrap_or(0.0);
        let warning = (rho >= 1.0).then(|| {
            format!(
                "the plant is now unstable (spectral radius {rho:.4}): its outputs will grow \
                 until |y| > {DIVERGENCE_LIMIT:e}, where it stops publishing (status: diverged_at_k)"
            )
        });
        if let Some(w) = &warning {
            tracing::warn!(plant = %self.name, "{w}");
        }
        FaultAck {
            schema: Schema,
            ok: true,
            plant: self.name.clone(),
            applied: self.deltas(),
            from_k,
            until_k,
            warning,
        }
    }

    fn snapshot(&mut self) -> PlantStatus {
        self.status.k = self.plant.k();
        self.status.deltas = self.deltas();
        self.status.rate_hz = match self.started {
            Some(t0) if self.status.published > 1 => {
                (self.status.published - 1) as f64 / t0.elapsed().as_secs_f64().max(1e-9)
            }
            _ => 0.0,
        };
        self.status.clone()
    }
}

/// What the control queryable of `plant` (built from `config`) answers to the command
/// `payload` at sample `plant.k()`: the ack, with the command applied to `plant`, or the
/// reason it was refused, with `plant` unchanged. The plant task's own path, without
/// zenoh (for tests and fuzzing).
///
/// # Errors
/// The refusal's reason, as sent in the `reply_err`.
pub fn apply_command(
    config: &Config,
    plant: &mut Plant,
    payload: &[u8],
) -> Result<FaultAck, String> {
    let mut runner = Runner {
        name: config.name().to_string(),
        config: config.clone(),
        plant: Source::Sim(Box::new(plant.clone())),
        until: BTreeMap::new(),
        status: PlantStatus::default(),
        started: None,
        history: History::new(0, 0, 0),
    };
    let result = runner.apply(Some(payload));
    if let Source::Sim(p) = runner.plant {
        *plant = *p;
    }
    result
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

/// Run one recorded plant ([`crate::recorded`]): `data`'s rows, in the plant's units,
/// published as its samples with the same topics, queryables and token as a simulated
/// plant, once (it returns at the end of the record) or `looping` (k skips one index at
/// each wrap), until `opts.samples` are published or `cancel` fires. Fault commands and
/// the config's schedule act as [`crate::recorded`] says; along a direction a record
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

async fn run_source(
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
    let keys = PlantKeys::new(&opts.prefix, &name);
    let io = json_publisher(&session, keys.io())
        .await
        .map_err(zenoh_err("declare io publisher"))?;
    let truth = json_publisher(&session, keys.truth())
        .await
        .map_err(zenoh_err("declare truth publisher"))?;
    let control = session
        .declare_queryable(keys.control_fault())
        .await
        .map_err(zenoh_err("declare control queryable"))?;
    let status_q = session
        .declare_queryable(keys.plant_status())
        .await
        .map_err(zenoh_err("declare status queryable"))?;
    let history_q = if opts.history > 0 {
        Some(
            session
                .declare_queryable(keys.history())
                .await
                .map_err(zenoh_err("declare history queryable"))?,
        )
    } else {
        None
    };
    let _token = session
        .liveliness()
        .declare_token(keys.plant_alive())
        .await
        .map_err(zenoh_err("declare liveliness token"))?;
    let history = History::new(
        opts.history,
        config.model().n_inputs(),
        config.model().n_outputs(),
    );
    let mut runner = Runner {
        status: PlantStatus {
            role: "plant".into(),
            plant: name.clone(),
            ..PlantStatus::default()
        },
        name,
        config,
        plant,
        until: BTreeMap::new(),
        started: None,
        history,
    };
    if opts.wait_for_subscriber {
        tracing::info!(key = %keys.io(), "waiting for a subscriber");
        let listener = io
            .matching_listener()
            .await
            .map_err(zenoh_err("matching listener"))?;
        let matched = io
            .matching_status()
            .await
            .map_err(zenoh_err("matching status"))?
            .matching();
        if !matched {
            loop {
                tokio::select! {
                    _ = cancel.cancelled() => return Ok(runner.snapshot()),
                    s = listener.recv_async() => match s {
                        Ok(s) if s.matching() => break,
                        Ok(_) => {}
                        Err(_) => break,
                    },
                    q = control.recv_async() => if let Ok(q) = q {
                        let r = runner.apply(q.payload().map(|p| p.to_bytes()).as_deref());
                        answer(&mut runner, &q, r).await;
                    },
                }
            }
        }
    }
    let (m, l) = (
        runner.config.model().n_inputs(),
        runner.config.model().n_outputs(),
    );
    let op = runner.config.operating_point().clone();
    let period = opts.rate_hz.map(|hz| Duration::from_secs_f64(1.0 / hz));
    let mut ticker = period.map(tokio::time::interval);
    // Reused on every sample: the message, the truth and the encoding buffer.
    let mut sample = IoSample {
        schema: Schema,
        k: 0,
        t: 0.0,
        u: vec![0.0; m],
        y: vec![0.0; l],
    };
    let mut truth_msg = Truth {
        schema: Schema,
        k: 0,
        deltas: runner.deltas(),
    };
    let mut buf = Vec::new();
    loop {
        if opts.samples.is_some_and(|n| runner.status.published >= n) {
            break;
        }
        tokio::select! {
            biased;
            _ = cancel.cancelled() => break,
            q = control.recv_async() => if let Ok(q) = q {
                let r = runner.apply(q.payload().map(|p| p.to_bytes()).as_deref());
                answer(&mut runner, &q, r).await;
            },
            q = status_q.recv_async() => if let Ok(q) = q {
                let s = runner.snapshot();
                let key = q.key_expr().to_string();
                reply_json(&q, &key, &s).await;
            },
            q = async {
                match &history_q {
                    Some(h) => h.recv_async().await,
                    None => std::future::pending().await,
                }
            } => if let Ok(q) = q {
                answer_history(&mut runner.history, &q).await;
            },
            _ = async {
                match ticker.as_mut() {
                    Some(t) => { t.tick().await; }
                    None => tokio::task::yield_now().await,
                }
            } => {
                let k = runner.plant.k();
                if !runner.until.is_empty() {
                    let expired: Vec<usize> = runner.until.iter().filter(|&(_, &u)| u == k).map(|(&d, _)| d).collect();
                    for d in expired {
                        runner.until.remove(&d);
                        let name = runner.plant.names().nth(d).unwrap_or_default().to_string();
                        // A known direction set to 0: cannot be refused.
                        if let Err(e) = runner.plant.set_fault(&name, 0.0) {
                            tracing::error!(plant = %runner.name, error = %e, "cannot clear an expired fault");
                        }
                    }
                }
                let Some(k) = runner.plant.step(&op, &mut sample.u, &mut sample.y) else {
                    tracing::info!(plant = %runner.name, "the record ends: the plant stops publishing");
                    break;
                };
                if !sample.y.iter().all(|v| v.abs() <= DIVERGENCE_LIMIT) {
                    // NaN fails the test too. The sample is not published: JSON has no
                    // inf or NaN, and a reader would only see the plant blow up.
                    tracing::warn!(plant = %runner.name, k, "the plant diverged: it stops publishing");
                    runner.status.diverged_at_k = Some(k);
                    break;
                }
                sample.k = k;
                sample.t = period.map_or(k as f64, |p| k as f64 * p.as_secs_f64());
                if opts.publish_truth {
                    truth_msg.k = k;
                    for (name, &v) in runner.plant.names().zip(runner.plant.deltas()) {
                        if let Some(d) = truth_msg.deltas.get_mut(name) {
                            *d = v;
                        }
                    }
                    encode_into(&mut buf, "truth", &truth_msg)?;
                    truth.put(buf.clone()).await
                        .map_err(zenoh_err("publish truth"))?;
                }
                encode_into(&mut buf, "sample", &sample)?;
                // Time-stamped, so that a diagnoser ages the sample from its publication.
                io.put(buf.clone()).timestamp(session.new_timestamp()).await
                    .map_err(zenoh_err("publish sample"))?;
                runner.history.push(k, &sample.u, &sample.y);
                runner.started.get_or_insert_with(Instant::now);
                runner.status.published += 1;
            }
        }
    }
    Ok(runner.snapshot())
}

/// Answer a history query: the samples from `from` as one binary batch, or an error
/// reply when there are none (or `from` is unreadable).
async fn answer_history(history: &mut History, query: &Query) {
    let from = match history_from(query.parameters().as_str()) {
        Ok(from) => from,
        Err(message) => return reply_error(query, message).await,
    };
    let Some(body) = history.encode_from(from) else {
        return reply_error(query, format!("no samples kept from k = {from}")).await;
    };
    let key = query.key_expr().to_string();
    if let Err(e) = query
        .reply(key, body.to_vec())
        .encoding(binary_encoding())
        .await
    {
        tracing::warn!(error = %e, "history reply failed");
    }
}

async fn answer(runner: &mut Runner, query: &Query, result: Result<FaultAck, String>) {
    match result {
        Ok(ack) => {
            runner.status.commands_applied += 1;
            tracing::info!(plant = %runner.name, applied = ?ack.applied, from_k = ack.from_k, "fault command applied");
            let key = query.key_expr().to_string();
            reply_json(query, &key, &ack).await;
        }
        Err(message) => {
            runner.status.commands_rejected += 1;
            tracing::warn!(plant = %runner.name, %message, "fault command refused");
            reply_error(query, message).await;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::service::wire::IoDecoder;

    #[test]
    fn the_history_keeps_the_last_consecutive_samples() {
        let mut h = History::new(3, 1, 2);
        assert!(h.encode_from(0).is_none(), "nothing kept yet");
        for k in 0..5 {
            h.push(k, &[k as f64], &[10.0 + k as f64, -(k as f64)]);
        }
        assert_eq!(h.len(), 3);
        let mut d = IoDecoder::new();
        d.decode(h.encode_from(0).unwrap(), 1, 2).unwrap();
        assert_eq!((d.len(), d.k(0)), (3, 2), "the oldest two went");
        assert_eq!((d.u(2), d.y(2)), (&[4.0][..], &[14.0, -4.0][..]));
        d.decode(h.encode_from(4).unwrap(), 1, 2).unwrap();
        assert_eq!((d.len(), d.k(0)), (1, 4));
        assert!(h.encode_from(5).is_none(), "nothing from k = 5 on");
        // A k that does not follow starts the history afresh (consecutive samples only).
        h.push(9, &[9.0], &[0.5, 0.25]);
        assert_eq!(h.len(), 1);
        d.decode(h.encode_from(0).unwrap(), 1, 2).unwrap();
        assert_eq!((d.len(), d.k(0), d.y(0)), (1, 9, &[0.5, 0.25][..]));
        let mut none = History::new(0, 1, 2);
        none.push(0, &[1.0], &[1.0, 1.0]);
        assert!(none.is_empty() && none.encode_from(0).is_none());
    }

    #[test]
    fn the_history_query_parameter_is_read_or_refused() {
        assert_eq!(history_from(""), Ok(0));
        assert_eq!(history_from("from=12"), Ok(12));
        assert_eq!(history_from("x=1;from=3"), Ok(3));
        assert!(
            history_from("from=-1")
                .unwrap_err()
                .contains("unsigned integer")
        );
        assert!(history_from("from").is_err());
    }
}
