//! The sequential rule calibrated on a healthy record's own windows
//! ([`calibrate_sequential_on_record`]), where the record is long enough.

use super::sequential::{StreamStats, from_streams, stream_stats};
use super::weights::Moments;
use crate::config::Config;
use crate::estimator::sequential::SequentialCalibration;
use crate::numeric::error::IdentError;
use crate::numeric::window::Samples;
use crate::offline::data::IoData;
use crate::offline::training::progress::{Progress, Stage};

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
    /// The moments of ĥ_1..ĥ_K of the fit over those windows (K = `fit_markov_count`),
    /// for the fit's weights ([`super::fit_weights`]). `None` when the record is too
    /// short.
    pub moments: Option<Moments>,
}

/// The statistics of every window of `data`'s rows `rows` (the operating point taken
/// off as the estimator does), after a burn-in of 2T samples.
pub(super) fn record_stream(
    config: &Config,
    data: &IoData,
    rows: std::ops::Range<usize>,
    progress: &dyn Progress,
) -> Result<StreamStats, IdentError> {
    let m = config.model().n_inputs();
    let op = config.operating_point();
    let first = rows.start;
    stream_stats(
        config,
        true,
        |_| rows.len(),
        progress,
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
    progress: &dyn Progress,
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
            moments: None,
        });
    }
    progress.stage(Stage::Sequential, data.len() as u64);
    // The halves side by side, on two threads.
    let (fit, test) = std::thread::scope(|scope| {
        let fit = scope.spawn(|| record_stream(config, data, 0..half, progress));
        let test = record_stream(config, data, half..data.len(), progress);
        (
            fit.join().unwrap_or_else(|p| std::panic::resume_unwind(p)),
            test,
        )
    });
    let (fit, test) = (fit?, test?);
    let windows = fit.consistency.len() + test.consistency.len();
    let mut moments = fit.moments.clone();
    moments.merge(&test.moments);
    let cal = from_streams(config, &[fit], &[test], "record windows: ");
    Ok(RecordCalibration {
        reason: format!(
            "{windows} healthy windows of the record's {} samples ({:.1} window lengths per half)",
            data.len(),
            (half - 2 * big_t) as f64 / big_t as f64
        ),
        calibration: Some(cal),
        windows,
        moments: Some(moments),
    })
}

/// The moments of ĥ_1..ĥ_K of the fit (K = `fit_markov_count`) over every window of a
/// healthy `data` after its burn-in of 2T samples, for the fit's weights where the record
/// is too short for [`calibrate_sequential_on_record`] (a mean and r variances need far
/// fewer windows than a tail). `None` when no window is left after the burn-in or the
/// record is not the plant's width.
///
/// # Errors
/// [`IdentError`] of a window of the record.
pub fn record_moments(
    config: &Config,
    data: &IoData,
    progress: &dyn Progress,
) -> Result<Option<Moments>, IdentError> {
    let (m, l) = (config.model().n_inputs(), config.model().n_outputs());
    if data.n_inputs() != m || data.n_outputs() != l {
        return Ok(None);
    }
    progress.stage(Stage::Reference, data.len() as u64);
    let stream = record_stream(config, data, 0..data.len(), progress)?;
    Ok((stream.moments.windows() > 0).then_some(stream.moments))
}
