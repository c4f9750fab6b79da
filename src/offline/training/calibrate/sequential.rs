//! The sequential rule calibrated on healthy streams of the configured plant
//! ([`calibrate_sequential`]); [`from_streams`] is the method, shared with the record's
//! own windows ([`super::record`]).

use nalgebra::{DMatrix, DVector};

use super::weights::Moments;
use super::{CONSISTENCY_FLOOR, RESIDUE_FLOOR, TRACKED_CONSISTENCY_FLOOR};
use crate::config::Config;
use crate::estimator::features::features_into;
use crate::estimator::fit::fit_markov_count;
use crate::estimator::sequential::{
    BASE_QUANTILE, Directional, LOWER_BASE_QUANTILES, MIN_EPISODES, SequentialCalibration, TailMap,
    episode_maxima, extrapolate_threshold,
};
use crate::numeric::error::IdentError;
use crate::numeric::ident::{IdentPath, SlidingIdentifier};
use crate::numeric::model::{Markov, MarkovScratch};
use crate::numeric::residue::Residue;
use crate::offline::parallel::map_indexed;
use crate::offline::training::progress::{Progress, Stage};
use crate::offline::training::sbt::window_seed;

/// Floor of the directional residue statistic (in units of its healthy standard
/// deviation): noise-free rounding sits far below it, any noise above it.
pub const DIRECTIONAL_FLOOR: f64 = 1.0;

/// Seed offset of the calibration streams of the sequential rule.
const STREAM_SEED_OFFSET: u64 = 0x5345_5143;

/// Streams simulated for the sequential calibration (the first half for the healthy
/// distributions, the second for the episodes), run on the worker threads.
const STREAMS: usize = 4;

/// The statistics of every window of one healthy stream: consistency ratios, and the
/// flat residues (K·l·m numbers each).
pub(super) struct StreamStats {
    pub(super) consistency: Vec<f64>,
    pub(super) residue: Vec<f64>,
    /// The moments over the kept windows of ĥ_1..ĥ_K of the fit (K =
    /// [`fit_markov_count`], flat as [`crate::estimator::fit::FitWeights::reference`]).
    pub(super) moments: Moments,
}

/// The statistics of every window of a stream identified by the service's sliding
/// identifier: `step(t, u, y)` writes sample t; the stream has `len(2T)` samples, and
/// the windows of the first 2T (the burn-in) are not kept.
pub(super) fn stream_stats(
    config: &Config,
    second_moment: bool,
    len: impl FnOnce(usize) -> usize,
    progress: &dyn Progress,
    mut step: impl FnMut(usize, &mut [f64], &mut [f64]) -> Result<(), IdentError>,
) -> Result<StreamStats, IdentError> {
    let mut identifier = SlidingIdentifier::new(config.ident().clone())?;
    let (m, l, k) = (
        config.model().n_inputs(),
        config.model().n_outputs(),
        config.markov(),
    );
    let nominal = config.model().markov(k);
    let k_fit = fit_markov_count(config);
    let mut markov = Markov::new(l, m, k_fit);
    let mut scratch = MarkovScratch::default();
    let mut residue = Residue::new(l, m, k);
    let burn_in = 2 * identifier.window_len();
    let total = len(burn_in);
    let kept = total.saturating_sub(burn_in);
    let mut out = StreamStats {
        consistency: Vec::with_capacity(kept),
        residue: Vec::with_capacity(kept * k * l * m),
        moments: Moments::new(k_fit * l * m, second_moment),
    };
    let mut hat = Vec::with_capacity(k_fit * l * m);
    let (mut u, mut y) = (vec![0.0; m], vec![0.0; l]);
    let mut flat = Vec::with_capacity(k * l * m);
    for t in 0..total {
        if t % PROGRESS_EVERY == PROGRESS_EVERY - 1 {
            progress.advance(PROGRESS_EVERY as u64);
        }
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
        hat.clear();
        hat.extend(markov.h[1..].iter().flat_map(|h| h.as_slice().iter()));
        out.moments.add(&hat);
    }
    progress.advance((total % PROGRESS_EVERY) as u64);
    Ok(out)
}

/// Samples of a stream between two progress reports.
const PROGRESS_EVERY: usize = 64;

/// The samples [`stream_stats`] runs for `kept` kept windows: the 2T burn-in and them.
pub(super) fn stream_samples(config: &Config, kept: usize) -> usize {
    2 * config.ident().window_len() + kept
}

/// Run one healthy stream of `samples` windows (after a burn-in of two windows) through
/// the service's sliding identifier.
fn healthy_stream(
    config: &Config,
    seed: u64,
    samples: usize,
    progress: &dyn Progress,
) -> Result<StreamStats, IdentError> {
    let mut plant = config
        .unscheduled_plant(seed)
        .map_err(|e| IdentError::Settings(e.to_string()))?;
    stream_stats(
        config,
        false,
        |burn_in| burn_in + samples,
        progress,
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

/// Samples [`calibrate_sequential`] simulates and identifies: `calibration_samples`
/// split over its streams, each with its burn-in of 2T.
pub fn simulated_samples(config: &Config) -> usize {
    let per_stream = config.detection().calibration_samples.div_ceil(STREAMS);
    STREAMS * stream_samples(config, per_stream)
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
pub fn calibrate_sequential(
    config: &Config,
    progress: &dyn Progress,
) -> Result<SequentialCalibration, IdentError> {
    let det = config.detection();
    let per_stream = det.calibration_samples.div_ceil(STREAMS);
    progress.stage(Stage::Sequential, simulated_samples(config) as u64);
    let seeds: Vec<u64> = (0..STREAMS)
        .map(|s| window_seed(det.seed ^ STREAM_SEED_OFFSET, s))
        .collect();
    // On the worker threads (not one thread per stream: at plant sizes each stream's
    // identifier holds megabytes, and more streams than cores share the caches).
    let streams = map_indexed(
        STREAMS,
        || Ok::<_, IdentError>(()),
        |(), s| healthy_stream(config, seeds[s], per_stream, progress),
    )?;
    let streams = streams.into_iter().collect::<Result<Vec<_>, _>>()?;
    let (fit_half, test_half) = streams.split_at(STREAMS / 2);
    Ok(from_streams(config, fit_half, test_half, ""))
}

/// The sequential calibration from healthy streams: `fit_half` fits μ, the direction
/// weights and the tail maps, `test_half` runs the detector and extrapolates κ;
/// `source` prefixes the method (empty for simulated streams).
pub(super) fn from_streams(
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
    let windows = cons.len();
    set_threshold(
        &mut cal,
        test_half,
        count,
        det.mean_samples_between_false_alarms,
    );
    cal.samples += windows;
    cal.method.insert_str(0, source);
    cal
}

/// κ of `cal` (its healthy maps already fitted) from the scores of `test_half`: the
/// base level (the [`BASE_QUANTILE`] of the scores, or the first of
/// [`LOWER_BASE_QUANTILES`] above which the streams hold [`MIN_EPISODES`]), the maxima of
/// the episodes above it and their exponential tail extrapolated to the target ARL₀; sets `threshold`,
/// `samples` (the scores), `episodes`, `base_level`, `tail_rate` and `method`.
fn set_threshold(
    cal: &mut SequentialCalibration,
    test_half: &[StreamStats],
    count: usize,
    mean_samples_between_false_alarms: f64,
) {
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
    let max_score = all[samples - 1];
    let episodes_above = |q: f64, maxima: &mut Vec<f64>| {
        let base = all[((q * samples as f64) as usize).min(samples - 1)];
        maxima.clear();
        if base > 0.0 {
            for s in &scores {
                episode_maxima(s, base, maxima);
            }
        }
        base
    };
    let mut maxima = Vec::new();
    // The first level with enough episodes; the default one (and the fallback below)
    // when none has.
    let quantile = std::iter::once(BASE_QUANTILE)
        .chain(LOWER_BASE_QUANTILES)
        .find(|&q| {
            episodes_above(q, &mut maxima);
            maxima.len() >= MIN_EPISODES
        })
        .unwrap_or(BASE_QUANTILE);
    let base = episodes_above(quantile, &mut maxima);
    let episodes = maxima.len();
    let (kappa, theta) = extrapolate_threshold(
        &mut maxima,
        samples,
        mean_samples_between_false_alarms,
        base,
        max_score,
    );
    cal.threshold = kappa;
    cal.samples = samples;
    cal.episodes = episodes;
    cal.base_level = base;
    cal.tail_rate = theta;
    cal.method = match theta {
        Some(_) if quantile == BASE_QUANTILE => "exponential tail of the episode maxima".into(),
        Some(_) => format!("exponential tail of the episode maxima above the {quantile} quantile"),
        None => "too few episodes: above every healthy score".into(),
    };
}
