//! Threshold calibration: the detection thresholds of the model file, from healthy
//! windows of the configured plant run through the per-sample functions of
//! [`crate::estimator::detect`].
//!
//! Each threshold is the (1 − p/2) quantile of its statistic over healthy windows, so the
//! per-window false-alarm probability is at most p (less when the two are correlated).
//! Floors keep noise-free thresholds above rounding: [`CONSISTENCY_FLOOR`],
//! [`TRACKED_CONSISTENCY_FLOOR`] and [`RESIDUE_FLOOR`] (relative to the largest |h_k| of
//! the nominal model).

use crate::config::Config;
use crate::error::IdentError;
use crate::estimator::detect::{Thresholds, residue_norm};
use crate::ident::{IdentPath, SlidingIdentifier};
use crate::model::{Markov, MarkovScratch};
use crate::residue::Residue;
use crate::sim::Plant;
use crate::training::sbt::window_seed;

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
        let mut plant = Plant::new(
            config.model().clone(),
            Vec::new(),
            config.excitation().clone(),
            config.noise(),
            window_seed(det.seed, w),
        )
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Detection;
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
}
