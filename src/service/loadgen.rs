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

use std::sync::atomic::{AtomicU64, Ordering::Relaxed};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde::Serialize;
use serde::de::{self, DeserializeSeed, IgnoredAny, MapAccess, SeqAccess, Visitor};
use zenoh::Session;
use zenoh::Wait;
use zenoh::bytes::Encoding;
use zenoh::key_expr::KeyExpr;
use zenoh::qos::CongestionControl;

use super::keys::{self, PlantKeys};
use super::wire::{self, MAX_BATCH};
use super::{ServiceError, zenoh_err};
use crate::config::Config;
use crate::estimator::model_file::FaultModel;
use crate::estimator::pipeline::Estimator;
use hdrhistogram::Histogram;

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
    /// Key prefix.
    pub prefix: String,
    /// Plant names are `names` + index.
    pub names: String,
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

/// Ring of publication times per plant: slot k mod C holds (k, t_ns).
struct Ring {
    ks: Vec<AtomicU64>,
    ts: Vec<AtomicU64>,
    mask: usize,
}

impl Ring {
    fn new(capacity: usize) -> Self {
        let c = capacity.next_power_of_two().max(16);
        Self {
            ks: (0..c).map(|_| AtomicU64::new(u64::MAX)).collect(),
            ts: (0..c).map(|_| AtomicU64::new(0)).collect(),
            mask: c - 1,
        }
    }
    fn set(&self, k: u64, t: u64) {
        let i = k as usize & self.mask;
        self.ts[i].store(t, Relaxed);
        self.ks[i].store(k, std::sync::atomic::Ordering::Release);
    }
    fn get(&self, k: u64) -> Option<u64> {
        let i = k as usize & self.mask;
        (self.ks[i].load(std::sync::atomic::Ordering::Acquire) == k)
            .then(|| self.ts[i].load(Relaxed))
    }
}

/// Per plant: publication times, estimates received, next k expected.
struct Track {
    ring: Ring,
    published: AtomicU64,
    estimated: AtomicU64,
    /// Next k whose estimate is expected (estimates of a plant arrive in k order).
    next_k: AtomicU64,
}

/// Largest latency the histogram resolves: an hour.
const LATENCY_MAX_NS: u64 = 3_600_000_000_000;

struct Receiver {
    prefix: String,
    names: String,
    tracks: Arc<Vec<Track>>,
    t0: Instant,
    /// Latencies in ns: 3 significant digits, up to an hour; larger values are
    /// recorded as the largest (saturating).
    hist: Mutex<Histogram<u64>>,
    unexpected: AtomicU64,
    unmatched: AtomicU64,
    last_arrival_ns: AtomicU64,
}

impl Receiver {
    fn on_estimate(&self, sample: zenoh::sample::Sample) {
        let now = self.t0.elapsed().as_nanos() as u64;
        let key = sample.key_expr().as_str();
        let Some(track) = keys::plant_of(&self.prefix, key)
            .and_then(|p| p.strip_prefix(self.names.as_str()))
            .and_then(|i| i.parse::<usize>().ok())
            .and_then(|i| self.tracks.get(i))
        else {
            return; // another run's or another client's plant
        };
        let payload = sample.payload().to_bytes();
        let mut hist = self.hist.lock().unwrap_or_else(|p| p.into_inner());
        let mut each_k = |k: u64| {
            let expected = track.next_k.load(Relaxed);
            if k < expected {
                self.unexpected.fetch_add(1, Relaxed);
                return;
            }
            track.next_k.store(k + 1, Relaxed);
            track.estimated.fetch_add(1, Relaxed);
            match track.ring.get(k) {
                Some(t) => hist.saturating_record(now.saturating_sub(t)),
                None => {
                    self.unmatched.fetch_add(1, Relaxed);
                }
            }
        };
        if !scan_ks(&payload, &mut each_k) {
            // Not the layout the scan expects (k first in each object): parse it.
            let mut de = serde_json::Deserializer::from_slice(&payload);
            if de::Deserializer::deserialize_any(&mut de, KVisitor(&mut each_k)).is_err() {
                self.unexpected.fetch_add(1, Relaxed);
            }
        }
        self.last_arrival_ns.fetch_max(now, Relaxed);
    }
}

/// The fast path of reading estimates: an Estimate object, or an array of them, each
/// serialised with `k` as its first field (as serde writes the struct). Calls `f` with
/// each k and returns true, or returns false without calling `f` when the payload does
/// not have that shape (the caller then parses it properly).
fn scan_ks(p: &[u8], f: &mut impl FnMut(u64)) -> bool {
    let mut ks = [0u64; 256];
    let mut n = 0usize;
    let (mut depth, mut in_str, mut esc) = (0usize, false, false);
    let base = match p.first() {
        Some(b'{') => 0,
        Some(b'[') => 1,
        _ => return false,
    };
    let mut i = 0;
    while i < p.len() {
        let c = p[i];
        if in_str {
            if esc {
                esc = false;
            } else if c == b'\\' {
                esc = true;
            } else if c == b'"' {
                in_str = false;
            }
        } else {
            match c {
                b'"' => in_str = true,
                b'{' | b'[' => {
                    if c == b'{' && depth == base {
                        let Some(rest) = p[i + 1..].strip_prefix(b"\"k\":") else {
                            return false;
                        };
                        let digits = rest.iter().take_while(|d| d.is_ascii_digit()).count();
                        let Some(k) = std::str::from_utf8(&rest[..digits])
                            .ok()
                            .and_then(|d| d.parse::<u64>().ok())
                        else {
                            return false;
                        };
                        if n == ks.len() {
                            return false;
                        }
                        ks[n] = k;
                        n += 1;
                    }
                    depth += 1;
                }
                b'}' | b']' => depth = depth.saturating_sub(1),
                _ => {}
            }
        }
        i += 1;
    }
    if n == 0 || depth != 0 {
        return false;
    }
    ks[..n].iter().for_each(|&k| f(k));
    true
}

/// Calls the closure with the `k` of an Estimate object, or of each object of an array.
struct KVisitor<'a, F: FnMut(u64)>(&'a mut F);

impl<'de, F: FnMut(u64)> Visitor<'de> for KVisitor<'_, F> {
    type Value = ();
    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str("an Estimate object or an array of them")
    }
    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<(), A::Error> {
        let mut k = None;
        while let Some(key) = map.next_key::<std::borrow::Cow<'de, str>>()? {
            if key == "k" {
                k = Some(map.next_value::<u64>()?);
            } else {
                map.next_value::<IgnoredAny>()?;
            }
        }
        let k = k.ok_or_else(|| de::Error::missing_field("k"))?;
        (self.0)(k);
        Ok(())
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<(), A::Error> {
        while seq.next_element_seed(KSeed(&mut *self.0))?.is_some() {}
        Ok(())
    }
}

struct KSeed<'a, F: FnMut(u64)>(&'a mut F);

impl<'de, F: FnMut(u64)> DeserializeSeed<'de> for KSeed<'_, F> {
    type Value = ();
    fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> Result<(), D::Error> {
        d.deserialize_map(KVisitor(self.0))
    }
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
    let (m, l) = (config.model().n_inputs(), config.model().n_outputs());
    let encoding = match opts.form {
        WireForm::Json => Encoding::APPLICATION_JSON,
        WireForm::Binary => wire::binary_encoding(),
    };
    // Publication times are kept for ~4 s of samples per plant (and the grace period).
    let ring = ((opts.rate_hz * (4.0 + opts.grace.as_secs_f64())) as usize).max(4 * batch);
    let tracks: Arc<Vec<Track>> = Arc::new(
        (0..opts.plants)
            .map(|_| Track {
                ring: Ring::new(ring),
                published: AtomicU64::new(0),
                estimated: AtomicU64::new(0),
                next_k: AtomicU64::new(0),
            })
            .collect(),
    );
    let t0 = Instant::now();
    let receiver = Arc::new(Receiver {
        prefix: opts.prefix.clone(),
        names: opts.names.clone(),
        tracks: tracks.clone(),
        t0,
        hist: Mutex::new(
            Histogram::new_with_bounds(1, LATENCY_MAX_NS, 3)
                .map_err(|e| ServiceError::Config(format!("latency histogram: {e}")))?,
        ),
        unexpected: AtomicU64::new(0),
        unmatched: AtomicU64::new(0),
        last_arrival_ns: AtomicU64::new(0),
    });
    let sub = {
        let r = receiver.clone();
        session
            .declare_subscriber(format!("{}/*/estimate", opts.prefix))
            .callback(move |s| r.on_estimate(s))
            .await
            .map_err(zenoh_err("declare estimate subscriber"))?
    };
    // No publisher per plant (see the diagnoser's Slot: per-plant zenoh declarations
    // grow quadratically); one publisher on plant 0's key waits until the diagnoser's
    // wildcard subscription matches, which then covers every plant.
    let mut plants = Vec::with_capacity(opts.plants);
    let mut keys = Vec::with_capacity(opts.plants);
    for i in 0..opts.plants {
        plants.push(config.plant(opts.seed.wrapping_add(i as u64))?);
        let k = PlantKeys::new(&opts.prefix, &format!("{}{i}", opts.names)).io();
        keys.push(KeyExpr::try_from(k).map_err(|e| ServiceError::Name(e.to_string()))?);
    }
    {
        let probe = session
            .declare_publisher(keys[0].clone())
            .await
            .map_err(zenoh_err("declare io publisher"))?;
        let deadline = Instant::now() + Duration::from_secs(20);
        while !probe
            .matching_status()
            .await
            .map_err(zenoh_err("matching status"))?
            .matching()
        {
            if Instant::now() > deadline {
                return Err(ServiceError::Config(format!(
                    "no diagnoser subscribes to {} (is one running on this prefix?)",
                    probe.key_expr()
                )));
            }
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
    }
    let cpu0 = super::stats::process_usage().0;
    let opts2 = opts.clone();
    let tracks2 = tracks.clone();
    let start = Instant::now();
    let start_ns = t0.elapsed().as_nanos() as u64;
    let session2 = session.clone();
    let published = tokio::task::spawn_blocking(move || {
        let out = Output {
            session: &session2,
            keys: &keys,
            encoding,
        };
        publish_loop(&opts2, batch, m, l, plants, &out, &tracks2, t0, start)
    })
    .await
    .map_err(|e| ServiceError::Config(format!("publisher thread: {e}")))??;
    let publish_s = start.elapsed().as_secs_f64();
    // Wait for the last estimates (every published sample answered) or the grace.
    let grace_end = Instant::now() + opts.grace;
    loop {
        let estimated: u64 = tracks.iter().map(|t| t.estimated.load(Relaxed)).sum();
        if estimated >= published.samples || Instant::now() >= grace_end {
            break;
        }
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
    let cpu1 = super::stats::process_usage().0;
    drop(sub);
    let estimated: u64 = tracks.iter().map(|t| t.estimated.load(Relaxed)).sum();
    let lost: u64 = tracks
        .iter()
        .map(|t| {
            t.published
                .load(Relaxed)
                .saturating_sub(t.estimated.load(Relaxed))
        })
        .sum();
    let last = receiver.last_arrival_ns.load(Relaxed);
    let span = last.saturating_sub(start_ns) as f64 * 1e-9;
    let hist = receiver
        .hist
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .clone();
    Ok(LoadReport {
        plants: opts.plants,
        rate_hz: opts.rate_hz,
        batch,
        offered_per_s: opts.plants as f64 * opts.rate_hz,
        scheduled: published.scheduled,
        published: published.samples,
        messages: published.messages,
        publish_s,
        estimated,
        sustained_per_s: if span > 0.0 {
            estimated as f64 / span.max(opts.duration.as_secs_f64())
        } else {
            0.0
        },
        lost,
        unexpected: receiver.unexpected.load(Relaxed),
        unmatched: receiver.unmatched.load(Relaxed),
        latency: Latency::of(&hist),
        max_lag_ms: published.max_lag_ns as f64 / 1e6,
        generator_cpu_s: cpu0.zip(cpu1).map(|(a, b)| b - a),
    })
}

/// Where the publishing thread puts its messages.
struct Output<'a> {
    session: &'a Session,
    keys: &'a [KeyExpr<'static>],
    encoding: Encoding,
}

struct Published {
    scheduled: u64,
    samples: u64,
    messages: u64,
    max_lag_ns: u64,
}

/// The publishing thread: message j (all plants in turn) is due at start + j·period/P,
/// where period = batch / rate is one plant's message period.
#[allow(clippy::too_many_arguments)]
fn publish_loop(
    opts: &LoadOptions,
    batch: usize,
    m: usize,
    l: usize,
    mut plants: Vec<crate::sim::Plant>,
    out: &Output<'_>,
    tracks: &[Track],
    t0: Instant,
    start: Instant,
) -> Result<Published, ServiceError> {
    let p = opts.plants as u64;
    let step_ns = (batch as f64 / opts.rate_hz * 1e9 / p as f64).max(1.0);
    let duration_ns = opts.duration.as_nanos() as f64;
    // Messages due within the duration (each carries `batch` samples).
    let total = (duration_ns / step_ns).floor() as u64;
    let mut values = vec![0.0; batch * (m + l)];
    let (mut u, mut y) = (vec![0.0; m], vec![0.0; l]);
    let mut buf: Vec<u8> = Vec::with_capacity(64 + values.len() * 24);
    let mut ks = vec![0u64; plants.len()];
    let mut max_lag = 0u64;
    let mut samples = 0u64;
    let mut j = 0u64;
    let period_s = batch as f64 / opts.rate_hz;
    while j < total {
        let due = (j as f64 * step_ns) as u64;
        let now = start.elapsed().as_nanos() as u64;
        // Sleep only for gaps of 0.2 ms or more (a message may go up to 0.2 ms early):
        // a wake-up per message would cost the generator more than the message.
        if due > now + 200_000 {
            std::thread::sleep(Duration::from_nanos(due - now));
            continue;
        }
        max_lag = max_lag.max(now.saturating_sub(due));
        let i = (j % p) as usize;
        let k0 = ks[i];
        for s in 0..batch {
            plants[i].step(&mut u, &mut y);
            let row = &mut values[s * (m + l)..(s + 1) * (m + l)];
            row[..m].copy_from_slice(&u);
            row[m..].copy_from_slice(&y);
        }
        buf.clear();
        match (opts.form, batch) {
            (WireForm::Json, 1) => {
                let t = k0 as f64 * period_s;
                write_json_sample(&mut buf, k0, t, &values[..m], &values[m..m + l]);
            }
            (WireForm::Json, _) => wire::write_json_batch(&mut buf, k0, m, l, &values),
            (WireForm::Binary, _) => wire::write_binary_batch(&mut buf, k0, m, l, &values),
        }
        let t_pub = t0.elapsed().as_nanos() as u64;
        for s in 0..batch as u64 {
            tracks[i].ring.set(k0 + s, t_pub);
        }
        tracks[i].published.fetch_add(batch as u64, Relaxed);
        out.session
            .put(&out.keys[i], buf.clone())
            .encoding(out.encoding.clone())
            .timestamp(out.session.new_timestamp())
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(zenoh_err("publish sample"))?;
        ks[i] += batch as u64;
        samples += batch as u64;
        j += 1;
    }
    Ok(Published {
        scheduled: total * batch as u64,
        samples,
        messages: j,
        max_lag_ns: max_lag,
    })
}

/// `{"k":k,"t":t,"u":[..],"y":[..]}` (the default one-sample form).
pub fn write_json_sample(out: &mut Vec<u8>, k: u64, t: f64, u: &[f64], y: &[f64]) {
    use std::io::Write;
    let _ = write!(out, "{{\"k\":{k},\"t\":");
    let _ = serde_json::to_writer(&mut *out, &t);
    out.extend_from_slice(b",\"u\":");
    let _ = serde_json::to_writer(&mut *out, u);
    out.extend_from_slice(b",\"y\":");
    let _ = serde_json::to_writer(&mut *out, y);
    out.push(b'}');
}

/// Time of `Estimator::push` alone on this machine for `config` (µs per sample, min and
/// median of 5 rounds of at least `round` each, on simulated data with a full window).
///
/// # Errors
/// [`ServiceError`] when the estimator or plant cannot be built.
pub fn time_push(
    config: &Config,
    model: &FaultModel,
    round: Duration,
) -> Result<(f64, f64), ServiceError> {
    let mut est = Estimator::new(config, model)?;
    let mut plant = config.plant(config.seed())?;
    let (m, l) = (config.model().n_inputs(), config.model().n_outputs());
    let (mut u, mut y) = (vec![0.0; m], vec![0.0; l]);
    let mut k = 0u64;
    let mut refused = 0u64;
    let mut step = |est: &mut Estimator| {
        plant.step(&mut u, &mut y);
        refused += u64::from(est.push(k, &u, &y).is_err());
        k += 1;
    };
    for _ in 0..est.window_len() * 2 {
        step(&mut est);
    }
    let mut per = Vec::new();
    for _ in 0..5 {
        let t = Instant::now();
        let mut n = 0u64;
        while t.elapsed() < round {
            for _ in 0..64 {
                step(&mut est);
            }
            n += 64;
        }
        per.push(t.elapsed().as_secs_f64() * 1e6 / n as f64);
    }
    if refused > 0 {
        return Err(ServiceError::Config(format!(
            "the push timing is void: the estimator refused {refused} simulated samples"
        )));
    }
    per.sort_by(f64::total_cmp);
    Ok((per[0], per[2]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_k_scan_reads_objects_and_arrays_or_declines() {
        let mut got = Vec::new();
        assert!(scan_ks(
            br#"{"k":12,"state":null,"error":"a { \" ] b"}"#,
            &mut |k| got.push(k)
        ));
        assert_eq!(got, [12]);
        got.clear();
        let arr = br#"[{"k":3,"markov":[[[1.0]]],"e":"}"},{"k":4,"x":{"k":99}}]"#;
        assert!(scan_ks(arr, &mut |k| got.push(k)));
        assert_eq!(got, [3, 4]);
        got.clear();
        assert!(!scan_ks(br#"{"state":null,"k":1}"#, &mut |k| got.push(k)));
        assert!(!scan_ks(b"[]", &mut |k| got.push(k)));
        assert!(!scan_ks(b"{\"k\":1", &mut |k| got.push(k)));
        assert!(got.is_empty());
        // The slow path agrees.
        let mut de = serde_json::Deserializer::from_slice(arr);
        de::Deserializer::deserialize_any(&mut de, KVisitor(&mut |k| got.push(k))).unwrap();
        assert_eq!(got, [3, 4]);
    }
}
