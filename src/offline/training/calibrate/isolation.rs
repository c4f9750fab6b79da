//! The abstaining isolation level ([`calibrate_isolation`]) from fresh faulty windows
//! of every direction.

use crate::config::Config;
use crate::config::{ACCUMULATION_COUNTS, ACCUMULATION_WINDOWS};
use crate::estimator::fit::{FitWeights, MARGIN_CAP, MarkovFitter};
use crate::estimator::model_file::{AccumulatedLevel, IsolationCalibration};
use crate::numeric::error::IdentError;
use crate::numeric::sim::Plant;
use crate::offline::parallel::{map_indexed, workers};
use crate::offline::training::progress::{Progress, Stage};
use crate::offline::training::sbt::window_seed;

/// Seed offset of the isolation calibration windows (apart from the healthy ones).
const ISOLATION_SEED_OFFSET: u64 = 0x150_1a7e;

/// (true direction, isolated direction, margin) of `trials` fresh faulty windows per
/// direction of `config` with δ = ±`size` (alternating signs; sizes outside a
/// direction's range are clipped to it), each identified on the batch path after T
/// samples of warm-up and fitted with `weights` where given (as the Estimator of a model
/// file with them), on the worker threads. Windows that do not identify are left out.
///
/// # Errors
/// A fault that cannot be applied or simulated.
pub fn isolation_trials(
    config: &Config,
    size: f64,
    trials: usize,
    seed: u64,
    weights: Option<&FitWeights>,
    progress: &dyn Progress,
) -> Result<Vec<(usize, usize, f64)>, IdentError> {
    use crate::Identifier;
    use crate::estimator::fit::{fit_markov_count, isolate};
    use crate::numeric::window::SampleRows;
    let dirs = config.faults();
    let k_fit = fit_markov_count(config);
    let (m, l) = (config.model().n_inputs(), config.model().n_outputs());
    let big_t = config.ident().window_len();
    let out = map_indexed(
        trials * dirs.len(),
        || {
            Ok::<_, IdentError>((
                fitter(config, weights)?,
                Identifier::new(config.ident().clone())?,
            ))
        },
        |(fitter, id), t| {
            let d = t % dirs.len();
            let data = faulty_plant(config, size, seed, t)?.run(2 * big_t);
            progress.advance(1);
            let Ok(r) = id.identify(&SampleRows::new(m, l, &data)) else {
                return Ok(None);
            };
            let markov = r.model.markov(k_fit);
            let iso = isolate(fitter.fit(&markov));
            Ok(Some((d, iso.winner, iso.margin.unwrap_or(MARGIN_CAP))))
        },
    )?;
    out.into_iter().filter_map(Result::transpose).collect()
}

/// The fitter of `config`, weighted by `weights` where given (as the Estimator of a model
/// file with them).
fn fitter(config: &Config, weights: Option<&FitWeights>) -> Result<MarkovFitter, IdentError> {
    let settings = |e: &dyn std::fmt::Display| IdentError::Settings(e.to_string());
    let fitter = MarkovFitter::for_config(config).map_err(|e| settings(&e))?;
    match weights {
        Some(w) => fitter.with_weights(w).map_err(|e| settings(&e)),
        None => Ok(fitter),
    }
}

/// Trial `t`'s fault: direction t mod p and δ = ±`size` (the sign alternating every p
/// trials; clipped to the direction's range).
pub fn trial_fault(config: &Config, size: f64, t: usize) -> (usize, f64) {
    let dirs = config.faults();
    let d = t % dirs.len();
    let (lo, hi) = dirs[d].range;
    let delta = if (t / dirs.len()).is_multiple_of(2) {
        size.min(hi)
    } else {
        (-size).max(lo)
    };
    (d, delta)
}

/// Trial `t`'s plant: the fault of [`trial_fault`], from x(0) = 0, seeded by `seed` and t.
///
/// # Errors
/// A fault that cannot be applied or simulated.
pub fn faulty_plant(config: &Config, size: f64, seed: u64, t: usize) -> Result<Plant, IdentError> {
    let settings = |e: &dyn std::fmt::Display| IdentError::Settings(e.to_string());
    let (d, delta) = trial_fault(config, size, t);
    let mut plant = config
        .unscheduled_plant(window_seed(seed, t))
        .map_err(|e| settings(&e))?;
    plant
        .set_fault(&config.faults()[d].direction.name, delta)
        .map_err(|e| settings(&e))?;
    Ok(plant)
}

/// The smallest margin level ℓ such that of the `trials` (true, isolated, margin) with
/// margin ≥ ℓ at most a fraction `error` is wrong; 1 (decide everything: margins are ≥
/// 1) when all of them pass. Returns (ℓ, decided, wrong).
pub fn margin_level(trials: &[(usize, usize, f64)], error: f64) -> (f64, usize, usize) {
    let mut best = level_scan(trials, |wrong, decided| {
        wrong as f64 <= error * decided as f64
    });
    if best.1 == trials.len() {
        best.0 = 1.0;
    }
    best
}

/// The smallest margin level ℓ such that among the `trials` (true, isolated, margin) with
/// margin ≥ ℓ the one-sided 95 % upper confidence bound of the wrong fraction is at most
/// `error` (the Poisson bound of the wrong count, χ²_0.95(2w + 2)/2: 3.0 for none wrong,
/// so at least 3/`error` decisions are needed); ∞ (decide nothing) when no level gets
/// there. Returns (ℓ, decided, wrong). Where [`margin_level`] takes the point estimate —
/// fine with thousands of windows — a level from a few hundred streams needs the bound:
/// with 80 streams it left 3 % wrong on fresh ones for a 1 % target.
pub fn confident_margin_level(trials: &[(usize, usize, f64)], error: f64) -> (f64, usize, usize) {
    let (level, decided, wrong) = level_scan(trials, |wrong, decided| {
        poisson_upper_95(wrong) <= error * decided as f64
    });
    (level.max(1.0), decided, wrong)
}

/// [`confident_margin_level`] chosen on each half of `trials` (alternate blocks of
/// `block` consecutive trials, so that each half holds every direction and sign), the
/// larger of the two kept; (ℓ, decided, wrong) of all the trials at ℓ. One scan over the
/// levels finds, somewhere, a stretch of trials luckier than the rest — the bound holds
/// at a fixed level, not at the level a scan picks — and two halves must both be lucky
/// there. Measured on the four directions at σ = 0.01, j = 100 (calibration sets of 2400
/// windows, 12 000 fresh; `detection_figures levels 200`): on `train`'s set one scan
/// chose 2.06, which left 1.37 % of the fresh decided windows wrong, the halves 2.72
/// (0.71 %); on two other sets one scan 3.16 and 2.96 (0.55 %, 0.61 %), the halves 4.40
/// and 3.80 (0.20 %, 0.34 %). The level varies this much between calibration sets.
pub fn split_margin_level(
    trials: &[(usize, usize, f64)],
    block: usize,
    error: f64,
) -> (f64, usize, usize) {
    let block = block.max(1);
    let half = |h: usize| -> Vec<(usize, usize, f64)> {
        trials
            .iter()
            .enumerate()
            .filter(|(i, _)| (i / block) % 2 == h)
            .map(|(_, t)| *t)
            .collect()
    };
    let level = confident_margin_level(&half(0), error)
        .0
        .max(confident_margin_level(&half(1), error).0);
    let at: Vec<_> = trials.iter().filter(|t| t.2 >= level).collect();
    let wrong = at.iter().filter(|t| t.0 != t.1).count();
    (level, at.len(), wrong)
}

/// The smallest margin m of `trials` such that the trials with margin ≥ m, `decided` of
/// them `wrong`ly, pass `accept(wrong, decided)` (ties decided together); (∞, 0, 0) when
/// none does.
fn level_scan(
    trials: &[(usize, usize, f64)],
    accept: impl Fn(usize, usize) -> bool,
) -> (f64, usize, usize) {
    let mut sorted: Vec<(f64, bool)> = trials.iter().map(|&(d, w, m)| (m, d == w)).collect();
    sorted.sort_by(|a, b| b.0.total_cmp(&a.0));
    let mut wrong = 0usize;
    let mut best = (f64::INFINITY, 0, 0);
    for (i, &(m, ok)) in sorted.iter().enumerate() {
        wrong += usize::from(!ok);
        // Only where the margin changes: ties are decided together.
        let closed = sorted.get(i + 1).is_none_or(|n| n.0 < m);
        if closed && accept(wrong, i + 1) {
            best = (m, i + 1, wrong);
        }
    }
    best
}

/// Whether [`confident_margin_level`] could still find a level once `remaining` more
/// trials join `trials`, whatever they show: at any level the joined trials decide at
/// most `remaining` more and are wrong at least as often, and the bound grows with the
/// wrong count, so a level of the joined set passes here too. False means the joined
/// set's level is ∞, exactly.
pub fn level_reachable(trials: &[(usize, usize, f64)], remaining: usize, error: f64) -> bool {
    // The level above every margin so far: nothing decided yet, nothing wrong.
    poisson_upper_95(0) <= error * remaining as f64
        || level_scan(trials, |wrong, decided| {
            poisson_upper_95(wrong) <= error * (decided + remaining) as f64
        })
        .1 > 0
}

/// The fewest of `total` accumulated streams [`accumulated_levels`] runs: while
/// `remaining` streams could still all decide rightly, a level stays reachable
/// ([`level_reachable`]'s first test), so the stage cannot stop before this many. Where
/// no count reaches a level (the DaISy records' configs) it stops within a chunk of it.
pub fn accumulated_streams_at_least(total: usize, error: f64) -> usize {
    let zero_wrong = poisson_upper_95(0);
    (0..=total)
        .find(|&done| zero_wrong > error * (total - done) as f64)
        .unwrap_or(total)
}

/// The one-sided 95 % upper confidence bound of a Poisson mean after `k` events.
fn poisson_upper_95(k: usize) -> f64 {
    use statrs::distribution::{ContinuousCDF, Gamma};
    // Invariant: shape k + 1 ≥ 1 and rate 1 are valid.
    Gamma::new(k as f64 + 1.0, 1.0)
        .expect("a valid gamma distribution")
        .inverse_cdf(0.95)
}

/// The windows [`calibrate_isolation`] calibrates on: [`isolation_trials`] of every size
/// of `isolation_deltas` in turn, with the calibration's seeds.
///
/// # Errors
/// A fault that cannot be simulated.
pub fn calibration_trials(
    config: &Config,
    weights: Option<&FitWeights>,
    progress: &dyn Progress,
) -> Result<Vec<(usize, usize, f64)>, IdentError> {
    let det = config.detection();
    let mut trials = Vec::new();
    for (i, &size) in det.isolation_deltas.iter().enumerate() {
        trials.extend(isolation_trials(
            config,
            size,
            det.isolation_trials,
            window_seed(det.seed ^ ISOLATION_SEED_OFFSET, i),
            weights,
            progress,
        )?);
    }
    Ok(trials)
}

/// Calibrate the abstaining isolation level on `[detection] isolation_trials` faulty
/// windows per direction and size in `isolation_deltas`, with the configured excitation
/// and noise, fitted with `weights` where given; the level holds the wrong decisions to `isolation_error` of the decided
/// windows, pooled over the sizes. None with fewer than two directions (no margin).
///
/// # Errors
/// A fault that cannot be simulated.
pub fn calibrate_isolation(
    config: &Config,
    weights: Option<&FitWeights>,
    progress: &dyn Progress,
) -> Result<Option<IsolationCalibration>, IdentError> {
    let det = config.detection();
    if config.faults().len() < 2 {
        return Ok(None);
    }
    progress.stage(
        Stage::Isolation,
        (det.isolation_trials * det.isolation_deltas.len() * config.faults().len()) as u64,
    );
    let trials = calibration_trials(config, weights, progress)?;
    // The bound, not the point estimate: a record's config decided 5 of 1200 windows at
    // the point-estimate level (0 wrong), and that level then isolated the real record's
    // actuator fault to the sensor for 50 samples; on the paper plant the point estimate
    // left 4.6 % of the decided windows wrong at |δ| = 0.05. And the bound on two
    // halves ([`split_margin_level`]): on this set of 2400 windows one scan of the bound
    // chose 2.06, which left 1.37 % of 12 000 fresh windows wrong.
    let (level, decided, wrong) =
        split_margin_level(&trials, 2 * config.faults().len(), det.isolation_error);
    let accumulated = accumulated_levels(config, weights, progress)?;
    Ok(Some(IsolationCalibration {
        level: level.min(MARGIN_CAP),
        error: det.isolation_error,
        deltas: det.isolation_deltas.clone(),
        windows: trials.len(),
        decided,
        wrong,
        measurement_std: config.noise().measurement_std,
        accumulated,
    }))
}

/// Per stream of [`isolation_streams`], (true direction, winner, accumulated margin) at
/// each count of [`ACCUMULATION_COUNTS`].
pub type StreamTrial = [(usize, usize, f64); ACCUMULATION_COUNTS.len()];

/// `streams` faulty streams per direction of `config`: stream t has δ = ±size along
/// direction t mod p (alternating signs; the sizes of `sizes` in turn), from the first
/// sample; after a burn-in of T samples the service's sliding identifier runs
/// [`ACCUMULATION_WINDOWS`] consecutive windows (the first from scratch, then tracked),
/// each fitted (with `weights` where given), and the ssr of every direction summed; at
/// each count c of [`ACCUMULATION_COUNTS`] the winner and the margin √(Σ ssr runner-up /
/// Σ ssr winner) of the first c windows are kept. Streams whose windows do not all
/// identify are left out. On the worker threads.
///
/// # Errors
/// A fault that cannot be applied or simulated.
pub fn isolation_streams(
    config: &Config,
    sizes: &[f64],
    streams: usize,
    seed: u64,
    weights: Option<&FitWeights>,
    progress: &dyn Progress,
) -> Result<Vec<StreamTrial>, IdentError> {
    let trials = 0..streams * config.faults().len();
    isolation_streams_in(config, sizes, trials, seed, weights, progress)
}

/// [`isolation_streams`]' streams t of `trials` only (t as there).
fn isolation_streams_in(
    config: &Config,
    sizes: &[f64],
    trials: std::ops::Range<usize>,
    seed: u64,
    weights: Option<&FitWeights>,
    progress: &dyn Progress,
) -> Result<Vec<StreamTrial>, IdentError> {
    use crate::estimator::fit::{fit_markov_count, isolate_sums};
    use crate::numeric::ident::SlidingIdentifier;
    use crate::numeric::model::{Markov, MarkovScratch};
    let dirs = config.faults();
    let p = dirs.len();
    let k_fit = fit_markov_count(config);
    let (m, l) = (config.model().n_inputs(), config.model().n_outputs());
    let big_t = config.ident().window_len();
    let out = map_indexed(
        trials.len(),
        || {
            Ok::<_, IdentError>((
                fitter(config, weights)?,
                SlidingIdentifier::new(config.ident().clone())?,
                Markov::new(l, m, k_fit),
                MarkovScratch::default(),
            ))
        },
        |(fitter, id, markov, scratch), t| {
            let t = trials.start + t;
            let d = t % p;
            let size = sizes[(t / (2 * p)) % sizes.len().max(1)];
            let data =
                faulty_plant(config, size, seed, t)?.run(2 * big_t + ACCUMULATION_WINDOWS - 1);
            id.reset();
            fitter.reset();
            let mut sums = vec![0.0; p];
            let mut kept: StreamTrial = [(d, d, 1.0); ACCUMULATION_COUNTS.len()];
            let mut windows = 0;
            for row in data.chunks_exact(m + l).skip(big_t) {
                id.push(&row[..m], &row[m..])?;
                if !id.is_full() {
                    continue;
                }
                let Ok(r) = id.identify() else {
                    progress.advance((ACCUMULATION_WINDOWS - windows) as u64);
                    return Ok(None);
                };
                r.model.markov_into(markov, scratch);
                for (s, f) in sums.iter_mut().zip(fitter.fit(markov)) {
                    *s += f.ssr;
                }
                windows += 1;
                progress.advance(1);
                if let Some(q) = ACCUMULATION_COUNTS.iter().position(|&c| c == windows) {
                    let iso = isolate_sums(&sums);
                    kept[q] = (d, iso.winner, iso.margin.unwrap_or(MARGIN_CAP));
                }
            }
            Ok(Some(kept))
        },
    )?;
    out.into_iter().filter_map(Result::transpose).collect()
}

/// The accumulated isolation levels: `[detection] isolation_streams` streams per
/// direction ([`isolation_streams`], the sizes of `isolation_deltas` in turn), and at
/// each count c the margin level holding the wrong decisions to `isolation_error` with
/// 95 % confidence ([`confident_margin_level`]; ∞, decide nothing, where the streams
/// are too few to show it). Empty with `isolation_streams` = 0.
///
/// # Errors
/// A fault that cannot be simulated.
pub fn accumulated_levels(
    config: &Config,
    weights: Option<&FitWeights>,
    progress: &dyn Progress,
) -> Result<Vec<AccumulatedLevel>, IdentError> {
    let det = config.detection();
    if det.isolation_streams == 0 {
        return Ok(Vec::new());
    }
    let p = config.faults().len();
    progress.stage(
        Stage::Accumulation,
        (det.isolation_streams * p * ACCUMULATION_WINDOWS) as u64,
    );
    // In chunks that hold every direction, sign and size alike; stopped where no count
    // can reach a level whatever the remaining streams show ([`level_reachable`]): the
    // levels are then ∞ as the full run would leave them (the glassfurnace and
    // evaporator configs decide nothing at these sizes; the stage took half of `train`).
    let total = det.isolation_streams * p;
    let chunk = (2 * p * det.isolation_deltas.len().max(1)).max(2 * workers());
    let seed = window_seed(det.seed ^ ACCUMULATION_SEED_OFFSET, 0);
    let mut trials = Vec::with_capacity(total);
    let mut done = 0;
    while done < total {
        let next = (done + chunk).min(total);
        trials.extend(isolation_streams_in(
            config,
            &det.isolation_deltas,
            done..next,
            seed,
            weights,
            progress,
        )?);
        done = next;
        let reachable = (0..ACCUMULATION_COUNTS.len()).any(|q| {
            let at: Vec<_> = trials.iter().map(|t| t[q]).collect();
            level_reachable(&at, total - done, det.isolation_error)
        });
        if !reachable && done < total {
            progress.note(format!(
                "stopped after {done} of {total} streams: no count can reach a level"
            ));
            break;
        }
    }
    Ok(ACCUMULATION_COUNTS
        .iter()
        .enumerate()
        .map(|(q, &windows)| {
            let at: Vec<_> = trials.iter().map(|t| t[q]).collect();
            let (level, decided, wrong) = confident_margin_level(&at, det.isolation_error);
            AccumulatedLevel {
                windows,
                level,
                streams: at.len(),
                decided,
                wrong,
            }
        })
        .collect())
}

/// Seed offset of the accumulated isolation streams.
const ACCUMULATION_SEED_OFFSET: u64 = 0xacc_0111;
