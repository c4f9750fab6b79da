//! The per-window thresholds ([`calibrate`]): the (1 − p/2) quantiles of the consistency
//! ratio and the residue norm over independent healthy windows.

use super::{CONSISTENCY_FLOOR, RESIDUE_FLOOR, TRACKED_CONSISTENCY_FLOOR, upper_quantile};
use crate::config::Config;
use crate::estimator::detect::{Thresholds, residue_norm};
use crate::numeric::error::IdentError;
use crate::numeric::ident::{IdentPath, SlidingIdentifier};
use crate::numeric::model::{Markov, MarkovScratch};
use crate::numeric::residue::Residue;
use crate::offline::training::sbt::window_seed;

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
