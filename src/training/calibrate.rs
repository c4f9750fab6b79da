//! Threshold calibration: the detection thresholds of the model file, from healthy
//! windows of the configured plant run through the per-sample functions of
//! [`crate::estimator::detect`] (the per-window rule, [`calibrate`]) and
//! [`crate::estimator::sequential`] (the sequential rule, [`calibrate_sequential`], on
//! healthy streams; its method is in that module's doc).
//!
//! Each threshold is the (1 − p/2) quantile of its statistic over healthy windows, so the
//! per-window false-alarm probability is at most p (less when the two are correlated).
//! Floors keep noise-free thresholds above rounding: [`CONSISTENCY_FLOOR`],
//! [`TRACKED_CONSISTENCY_FLOOR`] and [`RESIDUE_FLOOR`] (relative to the largest |h_k| of
//! the nominal model).

use nalgebra::{DMatrix, DVector};

use crate::config::Config;
use crate::data::IoData;
use crate::error::IdentError;
use crate::estimator::detect::{Thresholds, residue_norm};
use crate::estimator::features::features_into;
use crate::estimator::model_file::IsolationCalibration;
use crate::estimator::pipeline::MARGIN_CAP;
use crate::estimator::sequential::{
    BASE_QUANTILE, Directional, SequentialCalibration, TailMap, episode_maxima,
    extrapolate_threshold,
};
use crate::ident::{IdentPath, SlidingIdentifier};
use crate::model::{Markov, MarkovScratch};
use crate::residue::Residue;
use crate::training::sbt::window_seed;
use crate::window::Samples;

/// Lowest consistency threshold on the batch path: noise-free healthy windows sit near
/// 1e-16 there.
pub const CONSISTENCY_FLOOR: f64 = 1e-12;

/// Lowest consistency threshold on the tracked path, which reads the ratio from H Hᵀ:
/// rounding puts noise-free healthy windows near 1e-8 (largest of 2·10⁵ windows of the
/// paper plant at j = 16, 100, 1000: 4.3e-8, 3.6e-8, 5.1e-8; `cargo run --release
/// --example sliding_equivalence -- 200000 J 0 2000`), while the first sample after a
/// change gives ~1e-3..1e-1 there. Without this floor a noise-free plant would raise
/// rounding-driven alarms at the false-alarm rate.
pub const TRACKED_CONSISTENCY_FLOOR: f64 = 1e-6;
/// Lowest residue threshold, relative to max_k |h_k| of the nominal model.
pub const RESIDUE_FLOOR: f64 = 1e-9;

/// The (1 − q) quantile of `values` (sorted in place), by the nearest rank.
fn upper_quantile(values: &mut [f64], q: f64) -> f64 {
    values.sort_by(f64::total_cmp);
    let rank = ((1.0 - q) * values.len() as f64).ceil() as usize;
    values[rank.clamp(1, values.len()) - 1]
}

/// Calibrate on `config.detection.calibration_windows` independent healthy windows:
/// each a fresh run of the configured plant (its excitation and noise, no faults) from
/// x(0) = 0 with its own seed, long enough to fill one window. Independent windows
/// estimate the per-window distribution directly; overlapping windows of one run are
/// correlated over T samples and would need ~T times more of them.
///
/// Each run goes through the [`SlidingIdentifier`] the service uses, on the configured
/// path: with the tracked path every window of the 2T-sample run is identified (the
/// first from scratch, then T slides tracked) and the statistics of the last one are
/// kept, so that the thresholds describe a tracker in steady state.
///
/// # Errors
/// The first [`IdentError`] of a healthy window (healthy data must identify).
pub fn calibrate(config: &Config) -> Result<Thresholds, IdentError> {
    let det = &config.detection();
    let mut identifier = SlidingIdentifier::new(config.ident().clone())?;
    let tracked = config.ident().path == IdentPath::Tracked;
    let (m, l) = (config.model().n_inputs(), config.model().n_outputs());
    let big_t = identifier.window_len();
    let nominal = config.model().markov(config.markov());
    let mut markov = Markov::new(l, m, config.markov());
    let mut scratch = MarkovScratch::default();
    let mut residue = Residue::new(l, m, config.markov());
    let mut cons = Vec::with_capacity(det.calibration_windows);
    let mut res = Vec::with_capacity(det.calibration_windows);
    for w in 0..det.calibration_windows {
        let mut plant = config
            .unscheduled_plant(window_seed(det.seed, w))
            .map_err(|e| IdentError::Settings(e.to_string()))?;
        // A burn-in of T samples lets the state leave x(0) = 0, as in a running plant.
        let data = plant.run(2 * big_t);
        identifier.reset();
        for (t, row) in data.chunks_exact(m + l).enumerate() {
            identifier.push(&row[..m], &row[m..])?;
            if tracked && identifier.is_full() && t + 1 < 2 * big_t {
                identifier.identify()?;
            }
        }
        let id = identifier.identify()?;
        cons.push(id.report.consistency);
        id.model.markov_into(&mut markov, &mut scratch);
        residue.compute_into(&nominal, &markov);
        res.push(residue_norm(&residue));
    }
    let scale = nominal.h[1..].iter().map(|h| h.amax()).fold(1.0, f64::max);
    let half = det.false_alarm / 2.0;
    Ok(Thresholds {
        false_alarm: det.false_alarm,
        consistency: upper_quantile(&mut cons, half).max(if tracked {
            TRACKED_CONSISTENCY_FLOOR
        } else {
            CONSISTENCY_FLOOR
        }),
        residue: upper_quantile(&mut res, half).max(RESIDUE_FLOOR * scale),
        windows: det.calibration_windows,
        measurement_std: config.noise().measurement_std,
        process_std: config.noise().process_std,
        block_rows: config.ident().block_rows,
        columns: config.ident().columns,
        path: config.ident().path,
    })
}

/// Floor of the directional residue statistic (in units of its healthy standard
/// deviation): noise-free rounding sits far below it, any noise above it.
pub const DIRECTIONAL_FLOOR: f64 = 1.0;

/// Seed offset of the calibration streams of the sequential rule.
const STREAM_SEED_OFFSET: u64 = 0x5345_5143;

/// Streams simulated for the sequential calibration (the first half for the healthy
/// distributions, the second for the episodes), run on as many threads.
const STREAMS: usize = 4;

/// The statistics of every window of one healthy stream: consistency ratios, and the
/// flat residues (K·l·m numbers each).
struct StreamStats {
    consistency: Vec<f64>,
    residue: Vec<f64>,
}

/// The statistics of every window of a stream identified by the service's sliding
/// identifier: `step(t, u, y)` writes sample t; the stream has `len(2T)` samples, and
/// the windows of the first 2T (the burn-in) are not kept.
fn stream_stats(
    config: &Config,
    len: impl FnOnce(usize) -> usize,
    mut step: impl FnMut(usize, &mut [f64], &mut [f64]) -> Result<(), IdentError>,
) -> Result<StreamStats, IdentError> {
    let mut identifier = SlidingIdentifier::new(config.ident().clone())?;
    let (m, l, k) = (
        config.model().n_inputs(),
        config.model().n_outputs(),
        config.markov(),
    );
    let nominal = config.model().markov(k);
    let mut markov = Markov::new(l, m, k);
    let mut scratch = MarkovScratch::default();
    let mut residue = Residue::new(l, m, k);
    let burn_in = 2 * identifier.window_len();
    let total = len(burn_in);
    let kept = total.saturating_sub(burn_in);
    let mut out = StreamStats {
        consistency: Vec::with_capacity(kept),
        residue: Vec::with_capacity(kept * k * l * m),
    };
    let (mut u, mut y) = (vec![0.0; m], vec![0.0; l]);
    let mut flat = Vec::with_capacity(k * l * m);
    for t in 0..total {
        step(t, &mut u, &mut y)?;
        identifier.push(&u, &y)?;
        if !identifier.is_full() {
            continue;
        }
        let id = identifier.identify()?;
        if t < burn_in {
            continue;
        }
        out.consistency.push(id.report.consistency);
        id.model.markov_into(&mut markov, &mut scratch);
        residue.compute_into(&nominal, &markov);
        residue.flatten_into(&mut flat);
        out.residue.extend_from_slice(&flat);
    }
    Ok(out)
}

/// Run one healthy stream of `samples` windows (after a burn-in of two windows) through
/// the service's sliding identifier.
fn healthy_stream(config: &Config, seed: u64, samples: usize) -> Result<StreamStats, IdentError> {
    let mut plant = config
        .unscheduled_plant(seed)
        .map_err(|e| IdentError::Settings(e.to_string()))?;
    stream_stats(
        config,
        |burn_in| burn_in + samples,
        |_, u, y| {
            plant.step(u, y);
            Ok(())
        },
    )
}

/// ∂h/∂δ at δ = 0 of each direction, flat like the residue (central differences, step
/// 1e-6: their error, ~1e-12 relative, is far below the noise the weights whiten).
fn directions_gradient(config: &Config) -> Vec<Vec<f64>> {
    let k = config.markov();
    let eps = 1e-6;
    config
        .faults()
        .iter()
        .map(|f| {
            let at = |d: f64| {
                let mut v = Vec::new();
                if let Ok(model) = f.direction.apply(config.model(), d) {
                    features_into(&model.markov(k), k, &mut v);
                }
                v
            };
            let (plus, minus) = (at(eps), at(-eps));
            if plus.len() != minus.len() {
                return vec![0.0; plus.len().max(minus.len())];
            }
            plus.iter()
                .zip(&minus)
                .map(|(p, m)| (p - m) / (2.0 * eps))
                .collect()
        })
        .collect()
}

/// μ and the whitened direction weights from healthy residues (flat, `count` each).
fn directional(residues: &[f64], count: usize, floor: f64, gradients: &[Vec<f64>]) -> Directional {
    let windows = residues.len() / count;
    let mut mean = DVector::<f64>::zeros(count);
    for r in residues.chunks_exact(count) {
        mean += DVector::from_column_slice(r);
    }
    mean /= windows.max(1) as f64;
    let mut cov = DMatrix::<f64>::zeros(count, count);
    for r in residues.chunks_exact(count) {
        let d = DVector::from_column_slice(r) - &mean;
        cov.ger(1.0, &d, &d, 1.0);
    }
    cov /= (windows.max(2) - 1) as f64;
    // The floor keeps Σ invertible for noise-free data (rounding is far below it).
    for i in 0..count {
        cov[(i, i)] += floor * floor;
    }
    let eig = nalgebra::SymmetricEigen::new(cov);
    let top = eig.eigenvalues.amax();
    let inv_diag = eig
        .eigenvalues
        .map(|l| if l > top * 1e-12 { 1.0 / l } else { 0.0 });
    let pinv = &eig.eigenvectors * DMatrix::from_diagonal(&inv_diag) * eig.eigenvectors.transpose();
    let weights = gradients
        .iter()
        .map(|g| {
            if g.len() != count {
                return vec![0.0; count];
            }
            let g = DVector::from_column_slice(g);
            let sg = &pinv * &g;
            let norm2 = g.dot(&sg);
            if norm2 > 0.0 && norm2.is_finite() {
                (sg / norm2.sqrt()).as_slice().to_vec()
            } else {
                vec![0.0; count]
            }
        })
        .collect();
    Directional {
        mean: mean.as_slice().to_vec(),
        weights,
    }
}

/// Calibrate the sequential rule on `config.detection.calibration_samples` samples of
/// healthy streams of the configured plant (its excitation and noise, no faults),
/// identified through the [`SlidingIdentifier`] on the configured path like the
/// service's: the first half fits μ, the direction weights and the two tail maps, the
/// second half runs the detector at the base level and extrapolates κ for the target
/// ARL₀ ([`crate::estimator::sequential`] has the method).
///
/// # Errors
/// The first [`IdentError`] of a healthy window (healthy data must identify).
pub fn calibrate_sequential(config: &Config) -> Result<SequentialCalibration, IdentError> {
    let det = config.detection();
    let per_stream = det.calibration_samples.div_ceil(STREAMS);
    let seeds: Vec<u64> = (0..STREAMS)
        .map(|s| window_seed(det.seed ^ STREAM_SEED_OFFSET, s))
        .collect();
    let streams: Vec<Result<StreamStats, IdentError>> = std::thread::scope(|scope| {
        let handles: Vec<_> = seeds
            .iter()
            .map(|&seed| scope.spawn(move || healthy_stream(config, seed, per_stream)))
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join().unwrap_or_else(|_| {
                    Err(IdentError::Settings("calibration thread panicked".into()))
                })
            })
            .collect()
    });
    let streams = streams.into_iter().collect::<Result<Vec<_>, _>>()?;
    let (fit_half, test_half) = streams.split_at(STREAMS / 2);
    Ok(from_streams(config, fit_half, test_half, ""))
}

/// The sequential calibration from healthy streams: `fit_half` fits μ, the direction
/// weights and the tail maps, `test_half` runs the detector and extrapolates κ;
/// `source` prefixes the method (empty for simulated streams).
fn from_streams(
    config: &Config,
    fit_half: &[StreamStats],
    test_half: &[StreamStats],
    source: &str,
) -> SequentialCalibration {
    let det = config.detection();
    let (m, l) = (config.model().n_inputs(), config.model().n_outputs());
    let count = config.markov() * m * l;
    let nominal = config.model().markov(config.markov());
    let scale = nominal.h[1..].iter().map(|h| h.amax()).fold(1.0, f64::max);
    let residues: Vec<f64> = fit_half
        .iter()
        .flat_map(|s| s.residue.iter().copied())
        .collect();
    let directional = directional(
        &residues,
        count,
        RESIDUE_FLOOR * scale,
        &directions_gradient(config),
    );
    let tracked = config.ident().path == IdentPath::Tracked;
    let consistency_floor = if tracked {
        TRACKED_CONSISTENCY_FLOOR
    } else {
        CONSISTENCY_FLOOR
    };
    let mut cons: Vec<f64> = fit_half
        .iter()
        .flat_map(|s| s.consistency.iter().copied())
        .collect();
    let mut t: Vec<f64> = residues
        .chunks_exact(count)
        .map(|r| directional.statistic(r.iter().copied()))
        .collect();
    let mut cal = SequentialCalibration {
        mean_samples_between_false_alarms: det.mean_samples_between_false_alarms,
        threshold: 1.0,
        consistency: TailMap::fit(&mut cons, consistency_floor),
        residue: TailMap::fit(&mut t, DIRECTIONAL_FLOOR),
        directional,
        samples: 0,
        episodes: 0,
        base_level: 0.0,
        tail_rate: None,
        method: String::new(),
    };
    let scores: Vec<Vec<f64>> = test_half
        .iter()
        .map(|s| {
            s.consistency
                .iter()
                .zip(s.residue.chunks_exact(count))
                .map(|(&c, r)| cal.score(c, r.iter().copied()))
                .collect()
        })
        .collect();
    let mut all: Vec<f64> = scores.iter().flatten().copied().collect();
    let samples = all.len();
    all.sort_by(f64::total_cmp);
    let base = all[((BASE_QUANTILE * samples as f64) as usize).min(samples - 1)];
    let max_score = all[samples - 1];
    let mut maxima = Vec::new();
    if base > 0.0 {
        for s in &scores {
            episode_maxima(s, base, &mut maxima);
        }
    }
    let episodes = maxima.len();
    let (kappa, theta) = extrapolate_threshold(
        &mut maxima,
        samples,
        det.mean_samples_between_false_alarms,
        base,
        max_score,
    );
    cal.threshold = kappa;
    cal.samples = samples + cons.len();
    cal.episodes = episodes;
    cal.base_level = base;
    cal.tail_rate = theta;
    cal.method = if theta.is_some() {
        "exponential tail of the episode maxima".into()
    } else {
        "too few episodes: above every healthy score".into()
    };
    cal.method.insert_str(0, source);
    cal
}

/// Fewest window lengths T each half of a record must span, after its burn-in of 2T
/// samples, for [`calibrate_sequential_on_record`]: windows T apart share no sample, so
/// each half then holds at least this many nearly independent windows.
pub const RECORD_SPANS: usize = 10;

/// Samples a healthy record needs for [`calibrate_sequential_on_record`] to calibrate on
/// its own windows of T samples: two halves of a 2T burn-in and [`RECORD_SPANS`] windows
/// each.
pub fn record_calibration_samples(window_samples: usize) -> usize {
    2 * (RECORD_SPANS + 2) * window_samples
}

/// The outcome of [`calibrate_sequential_on_record`].
#[derive(Debug, Clone)]
pub struct RecordCalibration {
    /// The calibration from the record's own windows, or `None` when the record is too
    /// short (then the simulated one is used).
    pub calibration: Option<SequentialCalibration>,
    /// Why it was used or not, for the output.
    pub reason: String,
    /// Healthy windows scored (both halves).
    pub windows: usize,
}

/// The statistics of every window of `data`'s rows `rows` (the operating point taken
/// off as the estimator does), after a burn-in of 2T samples.
fn record_stream(
    config: &Config,
    data: &IoData,
    rows: std::ops::Range<usize>,
) -> Result<StreamStats, IdentError> {
    let m = config.model().n_inputs();
    let op = config.operating_point();
    let first = rows.start;
    stream_stats(
        config,
        |_| rows.len(),
        |t, u, y| {
            let sample = data.sample(first + t);
            for ((v, s), o) in u.iter_mut().zip(&sample[..m]).zip(&op.input) {
                *v = s - o;
            }
            for ((v, s), o) in y.iter_mut().zip(&sample[m..]).zip(&op.output) {
                *v = s - o;
            }
            Ok(())
        },
    )
}

/// Calibrate the sequential rule on a healthy record's own sliding windows (in the
/// plant's units; the config's operating point is taken off): its first half, a stream
/// identified as the service does, fits μ, the direction weights and the tail maps; its
/// second half runs the detector and gives κ, by the method of
/// [`calibrate_sequential`]. A real plant is not its model plus white noise: its model
/// error, coloured noise and drift are in these windows and not in the simulated ones.
///
/// Used only when each half spans [`RECORD_SPANS`] window lengths after its burn-in;
/// otherwise `calibration` is `None` and `reason` says how long the record would have to
/// be. Give it the commissioning data only: false alarms must be counted on other
/// samples than the ones that set κ.
///
/// # Errors
/// [`IdentError`] of a window of the record (or of its shape).
pub fn calibrate_sequential_on_record(
    config: &Config,
    data: &IoData,
) -> Result<RecordCalibration, IdentError> {
    let (m, l) = (config.model().n_inputs(), config.model().n_outputs());
    if data.n_inputs() != m || data.n_outputs() != l {
        return Err(IdentError::Settings(format!(
            "the calibration record has {} inputs and {} outputs, the plant {m} and {l}",
            data.n_inputs(),
            data.n_outputs()
        )));
    }
    let big_t = config.ident().window_len();
    let half = data.len() / 2;
    if data.len() < record_calibration_samples(big_t) {
        return Ok(RecordCalibration {
            calibration: None,
            reason: format!(
                "the record's {} samples are too few for its own windows: each half must span \
                 2T + {RECORD_SPANS}T = {} samples at T = {big_t} (burn-in and {RECORD_SPANS} \
                 independent windows), so at least {} samples; the simulated calibration is used",
                data.len(),
                record_calibration_samples(big_t) / 2,
                record_calibration_samples(big_t)
            ),
            windows: 0,
        });
    }
    let fit = record_stream(config, data, 0..half)?;
    let test = record_stream(config, data, half..data.len())?;
    let windows = fit.consistency.len() + test.consistency.len();
    let cal = from_streams(config, &[fit], &[test], "record windows: ");
    Ok(RecordCalibration {
        reason: format!(
            "{windows} healthy windows of the record's {} samples ({:.1} window lengths per half)",
            data.len(),
            (half - 2 * big_t) as f64 / big_t as f64
        ),
        calibration: Some(cal),
        windows,
    })
}

/// Seed offset of the isolation calibration windows (apart from the healthy ones).
const ISOLATION_SEED_OFFSET: u64 = 0x150_1a7e;

/// (true direction, isolated direction, margin) of `trials` fresh faulty windows per
/// direction of `config` with δ = ±`size` (alternating signs; sizes outside a
/// direction's range are clipped to it), each identified on the batch path after T
/// samples of warm-up. Windows that do not identify are left out.
///
/// # Errors
/// A fault that cannot be applied or simulated.
pub fn isolation_trials(
    config: &Config,
    size: f64,
    trials: usize,
    seed: u64,
) -> Result<Vec<(usize, usize, f64)>, IdentError> {
    use crate::Identifier;
    use crate::estimator::fit::MarkovFitter;
    use crate::estimator::pipeline::{fit_markov_count, isolate};
    use crate::window::SampleRows;
    let settings = |e: &dyn std::fmt::Display| IdentError::Settings(e.to_string());
    let dirs = config.faults();
    let k_fit = fit_markov_count(config);
    let mut fitter = MarkovFitter::for_config(config).map_err(|e| settings(&e))?;
    let mut id = Identifier::new(config.ident().clone())?;
    let (m, l) = (config.model().n_inputs(), config.model().n_outputs());
    let mut out = Vec::with_capacity(trials * dirs.len());
    for t in 0..trials * dirs.len() {
        let d = t % dirs.len();
        let (lo, hi) = dirs[d].range;
        let delta = if (t / dirs.len()).is_multiple_of(2) {
            size.min(hi)
        } else {
            (-size).max(lo)
        };
        let mut plant = config
            .unscheduled_plant(window_seed(seed, t))
            .map_err(|e| settings(&e))?;
        plant
            .set_fault(&dirs[d].direction.name, delta)
            .map_err(|e| settings(&e))?;
        let data = plant.run(2 * id.window_len());
        let Ok(r) = id.identify(&SampleRows::new(m, l, &data)) else {
            continue;
        };
        let markov = r.model.markov(k_fit);
        let iso = isolate(fitter.fit(&markov));
        out.push((d, iso.winner, iso.margin.unwrap_or(MARGIN_CAP)));
    }
    Ok(out)
}

/// The smallest margin level ℓ such that of the `trials` (true, isolated, margin) with
/// margin ≥ ℓ at most a fraction `error` is wrong; 1 (decide everything: margins are ≥
/// 1) when all of them pass. Returns (ℓ, decided, wrong).
pub fn margin_level(trials: &[(usize, usize, f64)], error: f64) -> (f64, usize, usize) {
    let mut sorted: Vec<(f64, bool)> = trials.iter().map(|&(d, w, m)| (m, d == w)).collect();
    sorted.sort_by(|a, b| b.0.total_cmp(&a.0));
    let mut wrong = 0usize;
    let mut best = (f64::INFINITY, 0, 0);
    for (i, &(m, ok)) in sorted.iter().enumerate() {
        wrong += usize::from(!ok);
        // Only where the margin changes: ties are decided together.
        let closed = sorted.get(i + 1).is_none_or(|n| n.0 < m);
        if closed && wrong as f64 <= error * (i + 1) as f64 {
            best = (m, i + 1, wrong);
        }
    }
    if best.1 == sorted.len() {
        best.0 = 1.0;
    }
    best
}

/// Calibrate the abstaining isolation level on `[detection] isolation_trials` faulty
/// windows per direction and size in `isolation_deltas`, with the configured excitation
/// and noise; the level holds the wrong decisions to `isolation_error` of the decided
/// windows, pooled over the sizes. None with fewer than two directions (no margin).
///
/// # Errors
/// A fault that cannot be simulated.
pub fn calibrate_isolation(config: &Config) -> Result<Option<IsolationCalibration>, IdentError> {
    let det = config.detection();
    if config.faults().len() < 2 {
        return Ok(None);
    }
    let mut trials = Vec::new();
    for (i, &size) in det.isolation_deltas.iter().enumerate() {
        trials.extend(isolation_trials(
            config,
            size,
            det.isolation_trials,
            window_seed(det.seed ^ ISOLATION_SEED_OFFSET, i),
        )?);
    }
    let (level, decided, wrong) = margin_level(&trials, det.isolation_error);
    Ok(Some(IsolationCalibration {
        level: level.min(MARGIN_CAP),
        error: det.isolation_error,
        deltas: det.isolation_deltas.clone(),
        windows: trials.len(),
        decided,
        wrong,
        measurement_std: config.noise().measurement_std,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Detection;
    use crate::estimator::sequential::{Detector, Step};
    use crate::ident::IdentSettings;

    #[test]
    fn quantile_by_nearest_rank() {
        let mut v: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(upper_quantile(&mut v, 0.01), 99.0);
        assert_eq!(upper_quantile(&mut v, 0.5), 50.0);
        assert_eq!(upper_quantile(&mut v, 0.0), 100.0);
    }

    /// 2000 calibration windows (enough for a false-alarm target of 5e-3; noise-free
    /// thresholds sit on their floors whatever the target).
    fn quick(config: Config) -> Config {
        let detection = Detection {
            false_alarm: 5e-3,
            calibration_windows: 2000,
            ..config.detection().clone()
        };
        config.with_detection(detection).unwrap()
    }

    #[test]
    fn noise_free_calibration_sits_on_the_floors() {
        let config = quick(Config::paper());
        let ident = IdentSettings {
            path: IdentPath::Batch,
            ..config.ident().clone()
        };
        let config = config.with_ident(ident).unwrap();
        let t = calibrate(&config).unwrap();
        assert_eq!(t.consistency, CONSISTENCY_FLOOR);
        assert_eq!(t.residue, RESIDUE_FLOOR * 1.2);
        assert_eq!(t.path, IdentPath::Batch);
    }

    #[test]
    fn noise_free_tracked_calibration_sits_on_its_floors() {
        // The tracked path reads s_(r+1)/s₁ from H Hᵀ: rounding keeps it far below the
        // floor, which in turn is far below any real change.
        let config = quick(Config::paper());
        let t = calibrate(&config).unwrap();
        assert_eq!(t.path, IdentPath::Tracked);
        assert_eq!(t.consistency, TRACKED_CONSISTENCY_FLOOR);
        assert_eq!(t.residue, RESIDUE_FLOOR * 1.2);
    }

    /// The paper plant with white output noise of std 0.02 and ARL₀ = 2000 samples.
    fn noisy_paper() -> Config {
        let text = crate::config::PAPER_TOML
            .replace("measurement_std = 0.0", "measurement_std = 0.02")
            .replace(
                "mean_samples_between_false_alarms = 1e6",
                "mean_samples_between_false_alarms = 2e3",
            );
        Config::from_toml(&text).unwrap()
    }

    fn run(config: &Config, seed: u64, samples: usize) -> IoData {
        let mut plant = config.unscheduled_plant(seed).unwrap();
        IoData::from_values(1, 1, plant.run(samples)).unwrap()
    }

    #[test]
    fn a_long_record_calibrates_on_its_own_windows_and_a_short_one_falls_back() {
        let config = noisy_paper();
        let short = run(&config, 1, 500);
        let r = calibrate_sequential_on_record(&config, &short).unwrap();
        assert!(r.calibration.is_none());
        assert!(
            r.reason.contains("too few") && r.reason.contains("552"),
            "{}",
            r.reason
        );
        let record = run(&config, 2, 8000);
        let r = calibrate_sequential_on_record(&config, &record).unwrap();
        let cal = r.calibration.expect("8000 samples are enough at T = 23");
        assert!(cal.method.starts_with("record windows"), "{}", cal.method);
        assert!(cal.threshold.is_finite() && cal.threshold > cal.base_level);
        // Raises on 40000 fresh healthy samples, scored as the estimator scores them:
        // 20 expected at ARL₀ = 2000; the bound allows the extrapolation from 4000
        // windows to err by a factor 2 (and 5 more for the count's own scatter).
        let fresh = run(&config, 3, 40_000);
        let stream = record_stream(&config, &fresh, 0..fresh.len()).unwrap();
        let count = config.markov();
        let mut det = Detector::with_clear_reference(cal.threshold, cal.threshold);
        let raises = stream
            .consistency
            .iter()
            .zip(stream.residue.chunks_exact(count))
            .filter(|(c, r)| det.step(cal.score(**c, r.iter().copied())) == Step::Raise)
            .count();
        assert!(
            raises <= 45,
            "{raises} raises, 20 expected ({})",
            cal.method
        );
        // The record's offsets are taken off: the same record 5 above its operating
        // point, with the offset configured, calibrates alike.
        let shifted: Vec<f64> = record.values().iter().map(|v| v + 5.0).collect();
        let shifted = IoData::from_values(1, 1, shifted).unwrap();
        let text = crate::config::PAPER_TOML
            .replace("measurement_std = 0.0", "measurement_std = 0.02")
            .replace(
                "mean_samples_between_false_alarms = 1e6",
                "mean_samples_between_false_alarms = 2e3",
            )
            .replace(
                "d = [[0.0]]",
                "d = [[0.0]]\ninput_offset = [5.0]\noutput_offset = [5.0]",
            );
        let offset = Config::from_toml(&text).unwrap();
        let again = calibrate_sequential_on_record(&offset, &shifted).unwrap();
        let again = again.calibration.unwrap();
        assert!((again.threshold - cal.threshold).abs() < 1e-3 * cal.threshold);
    }
}
