//! The abstaining isolation level ([`calibrate_isolation`]) from fresh faulty windows
//! of every direction.

use crate::config::Config;
use crate::estimator::fit::{FitWeights, MARGIN_CAP};
use crate::estimator::model_file::IsolationCalibration;
use crate::numeric::error::IdentError;
use crate::offline::parallel::map_indexed;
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
    use crate::estimator::fit::MarkovFitter;
    use crate::estimator::fit::{fit_markov_count, isolate};
    use crate::numeric::window::SampleRows;
    let settings = |e: &dyn std::fmt::Display| IdentError::Settings(e.to_string());
    let dirs = config.faults();
    let k_fit = fit_markov_count(config);
    let (m, l) = (config.model().n_inputs(), config.model().n_outputs());
    let big_t = config.ident().window_len();
    let out = map_indexed(
        trials * dirs.len(),
        || {
            let fitter = MarkovFitter::for_config(config).map_err(|e| settings(&e))?;
            let fitter = match weights {
                Some(w) => fitter.with_weights(w).map_err(|e| settings(&e))?,
                None => fitter,
            };
            Ok::<_, IdentError>((fitter, Identifier::new(config.ident().clone())?))
        },
        |(fitter, id), t| {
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
            let data = plant.run(2 * big_t);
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
