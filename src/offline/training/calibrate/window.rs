//! The per-window thresholds ([`calibrate`]): the (1 − p/2) quantiles of the consistency
//! ratio and the residue norm over independent healthy windows, identified as the
//! service identifies them.

use super::{CONSISTENCY_FLOOR, RESIDUE_FLOOR, TRACKED_CONSISTENCY_FLOOR, upper_quantile};
use crate::config::Config;
use crate::estimator::detect::{Thresholds, residue_norm};
use crate::estimator::fit::fit_markov_count;
use crate::numeric::error::IdentError;
use crate::numeric::ident::{IdentPath, Identification, Identifier, SlidingIdentifier};
use crate::numeric::model::{Markov, MarkovScratch};
use crate::numeric::residue::Residue;
use crate::numeric::window::SampleRows;
use crate::offline::parallel::map_indexed;
use crate::offline::training::progress::{Progress, Stage};
use crate::offline::training::sbt::window_seed;

/// Windows the per-window calibration of a tracked config identifies both ways before it
/// decides whether batch windows may stand for the tracked ones ([`calibrate`]).
pub const TRACKED_CHECK_WINDOWS: usize = 10;

/// Largest difference between a tracked window's statistic and the batch one's, relative
/// to the statistic's spread over the checked windows, for batch windows to stand for
/// tracked ones.
pub const TRACKED_CHECK_SPREAD: f64 = 0.01;

/// A window's (consistency ratio, residue norm).
type Stats = (f64, f64);

/// A window's [`Stats`] and its ĥ_1..ĥ_K of the fit (K = [`fit_markov_count`], flat as
/// [`crate::estimator::fit::FitWeights::reference`]).
type Window = (Stats, Vec<f64>);

/// One calibration window's [`Stats`], either way.
struct WindowStats<'a> {
    config: &'a Config,
    nominal: &'a Markov,
    batch: Identifier,
    sliding: Option<SlidingIdentifier>,
    markov: Markov,
    scratch: MarkovScratch,
    residue: Residue,
}

impl<'a> WindowStats<'a> {
    fn new(config: &'a Config, nominal: &'a Markov, tracked: bool) -> Result<Self, IdentError> {
        let (m, l, k) = (
            config.model().n_inputs(),
            config.model().n_outputs(),
            config.markov(),
        );
        let k_fit = fit_markov_count(config);
        Ok(Self {
            config,
            nominal,
            batch: Identifier::new(config.ident().clone())?,
            sliding: if tracked {
                Some(SlidingIdentifier::new(config.ident().clone())?)
            } else {
                None
            },
            markov: Markov::new(l, m, k_fit),
            scratch: MarkovScratch::default(),
            residue: Residue::new(l, m, k),
        })
    }

    /// Window `w`'s run: 2T samples of the healthy plant from x(0) = 0 with its seed.
    fn run(&self, w: usize) -> Result<Vec<f64>, IdentError> {
        let det = self.config.detection();
        let mut plant = self
            .config
            .unscheduled_plant(window_seed(det.seed, w))
            .map_err(|e| IdentError::Settings(e.to_string()))?;
        Ok(plant.run(2 * self.config.ident().window_len()))
    }

    /// The last T samples of `data` identified on the batch path.
    fn batch(&mut self, data: &[f64]) -> Result<Window, IdentError> {
        let (m, l) = (
            self.config.model().n_inputs(),
            self.config.model().n_outputs(),
        );
        let id = self.batch.identify(&SampleRows::new(m, l, data))?;
        Ok(stats(
            id,
            self.nominal,
            &mut self.markov,
            &mut self.scratch,
            &mut self.residue,
        ))
    }

    /// `data` followed by the service's sliding identifier on the tracked path: every
    /// window identified (the first from scratch, then T slides tracked), the last kept.
    fn tracked(&mut self, data: &[f64]) -> Result<Window, IdentError> {
        let (m, l) = (
            self.config.model().n_inputs(),
            self.config.model().n_outputs(),
        );
        let Some(sliding) = self.sliding.as_mut() else {
            return self.batch(data);
        };
        sliding.reset();
        let samples = data.len() / (m + l);
        for (t, row) in data.chunks_exact(m + l).enumerate() {
            sliding.push(&row[..m], &row[m..])?;
            if sliding.is_full() && t + 1 < samples {
                sliding.identify()?;
            }
        }
        let id = sliding.identify()?;
        Ok(stats(
            id,
            self.nominal,
            &mut self.markov,
            &mut self.scratch,
            &mut self.residue,
        ))
    }
}

/// The [`Window`] of identification `id` against the `nominal` Markov parameters.
fn stats(
    id: &Identification,
    nominal: &Markov,
    markov: &mut Markov,
    scratch: &mut MarkovScratch,
    residue: &mut Residue,
) -> Window {
    id.model.markov_into(markov, scratch);
    residue.compute_into(nominal, markov);
    let flat = markov.h[1..]
        .iter()
        .flat_map(|h| h.as_slice().iter().copied())
        .collect();
    ((id.report.consistency, residue_norm(residue)), flat)
}

/// Threshold windows [`calibrate`] identifies both ways before it decides: the first
/// [`TRACKED_CHECK_WINDOWS`] on the tracked path, none on the batch path.
pub fn checked_windows(config: &Config) -> usize {
    if config.ident().path == IdentPath::Tracked {
        TRACKED_CHECK_WINDOWS.min(config.detection().calibration_windows)
    } else {
        0
    }
}

/// Whether batch windows carry the tracked windows' statistics: over the `checked`
/// (tracked, batch) pairs, every difference within [`TRACKED_CHECK_SPREAD`] of the batch
/// statistic's standard deviation, or within its threshold `floors` (consistency,
/// residue norm), below which a difference cannot move a threshold off its floor
/// (noise-free windows, whose spread is rounding).
fn batch_stands_for_tracked(checked: &[(Stats, Stats)], floors: Stats) -> bool {
    let agree = |pick: fn(&Stats) -> f64| {
        let b: Vec<f64> = checked.iter().map(|c| pick(&c.1)).collect();
        let mean = b.iter().sum::<f64>() / b.len() as f64;
        let sd = (b.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (b.len().max(2) - 1) as f64)
            .sqrt();
        let tolerance = (TRACKED_CHECK_SPREAD * sd).max(pick(&floors));
        checked
            .iter()
            .all(|c| (pick(&c.0) - pick(&c.1)).abs() <= tolerance)
    };
    checked.len() >= 2 && agree(|s| s.0) && agree(|s| s.1)
}

/// How [`calibrate`] identified its windows, for output.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WindowsIdentified {
    /// Each followed by the tracker through its run (the tracked path's statistics
    /// differ from the batch path's: at the paper size its λ_(r+1) is the Rayleigh
    /// quotient of one complement vector).
    Tracked,
    /// Each on the batch path, after the checked windows showed them equal to the
    /// tracked ones (or the configured path is the batch path).
    Batch,
}

/// What [`calibrate`] gives.
#[derive(Debug, Clone)]
pub struct WindowCalibration {
    /// The per-window thresholds.
    pub thresholds: Thresholds,
    /// How the windows were identified.
    pub how: WindowsIdentified,
    /// ĥ_1..ĥ_K of the fit (K = [`fit_markov_count`]) of every window, flat (K·l·m
    /// numbers each, as [`crate::estimator::fit::FitWeights::reference`]): independent
    /// healthy windows, from which `train` estimates the fit's weights.
    pub markov: Vec<f64>,
}

/// Calibrate on `config.detection.calibration_windows` independent healthy windows:
/// each a fresh run of the configured plant (its excitation and noise, no faults) from
/// x(0) = 0 with its own seed, 2T samples long (a burn-in of T lets the state leave
/// x(0) = 0, as in a running plant), of which the last T are the window. Independent
/// windows estimate the per-window distribution directly; overlapping windows of one run
/// are correlated over T samples and would need ~T times more of them. The windows run on
/// the worker threads.
///
/// On the tracked path the statistics are those of the service's sliding identifier
/// followed through the run (the first window from scratch, then T slides tracked), the
/// tracker in steady state. That costs T + 1 identifications per window — 1000 windows
/// of T = 427 at ~4 ms a slide are half an hour — so the first [`TRACKED_CHECK_WINDOWS`]
/// are identified both ways, and where the batch windows carry the tracked ones'
/// statistics (within [`TRACKED_CHECK_SPREAD`] of their spread: on the real records,
/// whose tracker runs guard vectors and equals the batch windows to 1e-6, but not at the
/// paper size, whose tracked consistency ratio is read from one complement vector) the
/// rest is identified once each on the batch path. Either way the thresholds keep
/// [`TRACKED_CONSISTENCY_FLOOR`] when the configured path is the tracked one (its
/// noise-free floor, ~1e-8). Returns how the windows were identified and their Markov
/// parameters beside the thresholds.
///
/// # Errors
/// The first [`IdentError`] of a healthy window (healthy data must identify).
pub fn calibrate(
    config: &Config,
    progress: &dyn Progress,
) -> Result<WindowCalibration, IdentError> {
    let det = &config.detection();
    let tracked = config.ident().path == IdentPath::Tracked;
    let nominal = &config.model().markov(config.markov());
    let windows = det.calibration_windows;
    progress.stage(Stage::Thresholds, windows as u64);
    let init = |tracked| move || WindowStats::new(config, nominal, tracked);
    let checked = checked_windows(config);
    let pairs = map_indexed(checked, init(true), |ws, w| {
        let data = ws.run(w)?;
        let pair = (ws.tracked(&data)?, ws.batch(&data)?);
        progress.advance(1);
        Ok(pair)
    })?
    .into_iter()
    .collect::<Result<Vec<_>, IdentError>>()?;
    let scale = nominal.h[1..].iter().map(|h| h.amax()).fold(1.0, f64::max);
    let floors = (TRACKED_CONSISTENCY_FLOOR, RESIDUE_FLOOR * scale);
    let checked_stats: Vec<(Stats, Stats)> = pairs.iter().map(|p| (p.0.0, p.1.0)).collect();
    let how = if !tracked || batch_stands_for_tracked(&checked_stats, floors) {
        WindowsIdentified::Batch
    } else {
        WindowsIdentified::Tracked
    };
    if tracked {
        progress.note(match how {
            WindowsIdentified::Batch => {
                format!("batch windows: they equal the tracked ones on the {checked} checked")
            }
            WindowsIdentified::Tracked => {
                format!("tracked windows: batch ones differ from them on the {checked} checked")
            }
        });
    }
    let rest = map_indexed(
        windows - checked,
        init(how == WindowsIdentified::Tracked),
        |ws, i| {
            let data = ws.run(checked + i)?;
            let stats = match how {
                WindowsIdentified::Tracked => ws.tracked(&data),
                WindowsIdentified::Batch => ws.batch(&data),
            };
            progress.advance(1);
            stats
        },
    )?
    .into_iter()
    .collect::<Result<Vec<_>, IdentError>>()?;
    let mut markov = Vec::new();
    let (mut cons, mut res): (Vec<f64>, Vec<f64>) = pairs
        .into_iter()
        .map(|p| p.0)
        .chain(rest)
        .map(|(stats, flat)| {
            markov.extend(flat);
            stats
        })
        .unzip();
    let half = det.false_alarm / 2.0;
    let thresholds = Thresholds {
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
    };
    Ok(WindowCalibration {
        thresholds,
        how,
        markov,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn batch_stands_for_tracked_only_within_a_hundredth_of_the_spread() {
        let batch: Vec<(f64, f64)> = (0..10).map(|i| (0.01 * i as f64, 1.0 + i as f64)).collect();
        // sd of 0..9 steps is 3.03: of the consistency 0.0303, of the residue 3.03.
        let same: Vec<_> = batch.iter().map(|&b| (b, b)).collect();
        let none = (0.0, 0.0);
        assert!(batch_stands_for_tracked(&same, none));
        let close: Vec<_> = batch
            .iter()
            .map(|&b| ((b.0 + 2e-4, b.1 - 2e-2), b))
            .collect();
        assert!(batch_stands_for_tracked(&close, none));
        let off: Vec<_> = batch.iter().map(|&b| ((b.0 + 1e-3, b.1), b)).collect();
        assert!(!batch_stands_for_tracked(&off, none));
        // Within the floor a difference does not count (noise-free windows).
        assert!(batch_stands_for_tracked(&off, (2e-3, 0.0)));
        let off: Vec<_> = batch.iter().map(|&b| ((b.0, b.1 + 0.1), b)).collect();
        assert!(!batch_stands_for_tracked(&off, none));
        assert!(!batch_stands_for_tracked(&same[..1], none));
    }
}
