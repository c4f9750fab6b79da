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
//!
//! One file per calibration: [`window`] (the per-window thresholds), [`sequential`] (the
//! sequential rule on simulated streams), [`record`] (the same on a healthy record's own
//! windows) and [`isolation`] (the abstaining isolation level).

mod isolation;
mod record;
mod sequential;
mod weights;
mod window;

pub use isolation::{
    StreamTrial, accumulated_levels, accumulated_streams_at_least, calibrate_isolation,
    calibration_trials, confident_margin_level, faulty_plant, isolation_streams, isolation_trials,
    level_reachable, margin_level, split_margin_level, trial_fault,
};
pub use record::{
    RECORD_SPANS, RecordCalibration, calibrate_sequential_on_record, record_calibration_samples,
    record_moments,
};
pub use sequential::{DIRECTIONAL_FLOOR, calibrate_sequential, simulated_samples};
pub use weights::{Moments, fit_weights};
pub use window::{
    TRACKED_CHECK_SPREAD, TRACKED_CHECK_WINDOWS, WindowCalibration, WindowsIdentified, calibrate,
    checked_windows,
};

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

#[cfg(test)]
mod tests {
    use super::record::record_stream;
    use super::*;
    use crate::config::{Config, Detection};
    use crate::estimator::sequential::{Detector, Step};
    use crate::numeric::ident::IdentPath;
    use crate::numeric::ident::IdentSettings;
    use crate::numeric::window::Samples;
    use crate::offline::data::IoData;
    use crate::offline::training::progress::Silent;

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
        let t = calibrate(&config, &Silent).unwrap().thresholds;
        assert_eq!(t.consistency, CONSISTENCY_FLOOR);
        assert_eq!(t.residue, RESIDUE_FLOOR * 1.2);
        assert_eq!(t.path, IdentPath::Batch);
    }

    #[test]
    fn noise_free_tracked_calibration_sits_on_its_floors() {
        // The tracked path reads s_(r+1)/s₁ from H Hᵀ: rounding keeps it far below the
        // floor, which in turn is far below any real change.
        let config = quick(Config::paper());
        let t = calibrate(&config, &Silent).unwrap().thresholds;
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

    /// At the paper size with noise the tracked consistency ratio (λ_(r+1) read from one
    /// complement vector) is not the batch one — measured: differences up to half its
    /// spread over windows — so the threshold windows stay tracked there.
    #[test]
    fn paper_size_thresholds_stay_on_tracked_windows() {
        let config = quick(noisy_paper());
        assert_eq!(config.ident().path, IdentPath::Tracked);
        let WindowCalibration {
            thresholds: t, how, ..
        } = calibrate(&config, &Silent).unwrap();
        assert_eq!(how, WindowsIdentified::Tracked);
        assert!(t.consistency > TRACKED_CONSISTENCY_FLOOR, "{t:?}");
    }

    fn run(config: &Config, seed: u64, samples: usize) -> IoData {
        let mut plant = config.unscheduled_plant(seed).unwrap();
        IoData::from_values(1, 1, plant.run(samples)).unwrap()
    }

    #[test]
    fn a_long_record_calibrates_on_its_own_windows_and_a_short_one_falls_back() {
        let config = noisy_paper();
        let short = run(&config, 1, 500);
        let r = calibrate_sequential_on_record(&config, &short, &Silent).unwrap();
        assert!(r.calibration.is_none());
        assert!(
            r.reason.contains("too few") && r.reason.contains("552"),
            "{}",
            r.reason
        );
        let record = run(&config, 2, 8000);
        let r = calibrate_sequential_on_record(&config, &record, &Silent).unwrap();
        let cal = r.calibration.expect("8000 samples are enough at T = 23");
        assert!(cal.method.starts_with("record windows"), "{}", cal.method);
        assert!(cal.threshold.is_finite() && cal.threshold > cal.base_level);
        // Raises on 40000 fresh healthy samples, scored as the estimator scores them:
        // 20 expected at ARL₀ = 2000; the bound allows the extrapolation from 4000
        // windows to err by a factor 2 (and 5 more for the count's own scatter).
        let fresh = run(&config, 3, 40_000);
        let stream = record_stream(&config, &fresh, 0..fresh.len(), &Silent).unwrap();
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
        let again = calibrate_sequential_on_record(&offset, &shifted, &Silent).unwrap();
        let again = again.calibration.unwrap();
        assert!((again.threshold - cal.threshold).abs() < 1e-3 * cal.threshold);
    }
}
