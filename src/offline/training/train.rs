//! Training the paper's network for every fault direction: SBT sweep over each
//! direction's range, Levenberg–Marquardt training, and the accuracy on fresh held-out δ
//! values; [`train_model`] does that, calibrates the thresholds and assembles the model
//! file.

use crate::config::{Config, FaultSpec, Training};
use crate::estimator::model_file::{
    DirectionModel, FaultModel, FeatureSpec, HeldOut, IdentRecord, MODEL_FORMAT, MODEL_VERSION,
};
use crate::numeric::error::IdentError;
use crate::numeric::model::matrix_to_rows;
use crate::numeric::nn::{self, EpochRecord, Mlp, NnError, TrainReport};
use crate::offline::data::IoData;
use crate::offline::parallel::map_indexed;
use crate::offline::training::calibrate::{
    RecordCalibration, calibrate, calibrate_isolation, calibrate_sequential,
    calibrate_sequential_on_record, fit_weights, record_moments,
};
use crate::offline::training::progress::{Epochs, Progress, Stage};
use crate::offline::training::sbt::{Simulator, Sweep, grid, midpoints, window_seed};

/// A trained network and how it came about.
#[derive(Debug, Clone)]
pub struct TrainedDirection {
    /// The network (features h_1..h_K → δ).
    pub network: Mlp,
    /// Levenberg–Marquardt report (per-epoch mse, stop reason).
    pub report: TrainReport,
    /// Training patterns used.
    pub patterns: usize,
    /// Sweep windows that could not be identified.
    pub skipped: usize,
    /// Held-out accuracy.
    pub heldout: HeldOut,
}

/// Why a direction could not be trained.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TrainError {
    /// Too many sweep windows failed identification.
    #[error(
        "fault {direction}: only {got} of {asked} sweep windows could be identified (need 3); first failure at delta {delta}: {reason}"
    )]
    TooFewPatterns {
        /// Direction.
        direction: String,
        /// Identified windows.
        got: usize,
        /// Windows asked for.
        asked: usize,
        /// δ of the first failure.
        delta: f64,
        /// Its error.
        reason: IdentError,
    },
    /// Every sweep window identified, but the grid holds fewer than the 3 the network
    /// needs (`[training] points`).
    #[error(
        "fault {direction}: the sweep asked for only {asked} windows ([training] points); the network needs 3"
    )]
    TooFewPoints {
        /// Direction.
        direction: String,
        /// Windows asked for (all identified).
        asked: usize,
    },
    /// The network could not be trained.
    #[error("fault {direction}: {source}")]
    Network {
        /// Direction.
        direction: String,
        /// The network's error.
        source: NnError,
    },
}

/// Seed offset of the held-out windows, so that they differ from the training windows.
const HELDOUT_SEED_OFFSET: u64 = 0x4845_4c44;

/// The SBT windows of one direction: the training grid and the held-out midpoints.
struct DirectionSweeps {
    training: Sweep,
    heldout: Sweep,
}

/// Every direction's SBT windows (training grid over its range, and `heldout_points`
/// held-out midpoints with their own seeds), identified on the worker threads with one
/// [`Simulator`] each: window i of a sweep seeded s is the one [`Simulator::sweep`] makes.
fn sweep_all(config: &Config, progress: &dyn Progress) -> Result<Vec<DirectionSweeps>, IdentError> {
    let training = config.training();
    // (direction, held out, δ, seed) of every window.
    let mut units = Vec::new();
    for (d, spec) in config.faults().iter().enumerate() {
        let (lo, hi) = spec.range;
        for (i, delta) in grid(lo, hi, training.points).into_iter().enumerate() {
            units.push((d, false, delta, window_seed(training.seed, i)));
        }
        let held = training.seed ^ HELDOUT_SEED_OFFSET;
        for (i, delta) in midpoints(lo, hi, training.heldout_points)
            .into_iter()
            .enumerate()
        {
            units.push((d, true, delta, window_seed(held, i)));
        }
    }
    progress.stage(Stage::Sweep, units.len() as u64);
    let faults = config.faults();
    let results = map_indexed(
        units.len(),
        || Simulator::from_config(config),
        |sim, u| {
            let (d, _, delta, seed) = units[u];
            let out = sim.pattern(&faults[d].direction, delta, seed);
            progress.advance(1);
            out
        },
    )?;
    let mut sweeps: Vec<DirectionSweeps> = faults
        .iter()
        .map(|_| DirectionSweeps {
            training: Sweep::default(),
            heldout: Sweep::default(),
        })
        .collect();
    for (&(d, held, delta, _), result) in units.iter().zip(results) {
        let sweep = if held {
            &mut sweeps[d].heldout
        } else {
            &mut sweeps[d].training
        };
        match result {
            Ok(p) => sweep.patterns.push(p),
            Err(e) => sweep.skipped.push((delta, e)),
        }
    }
    Ok(sweeps)
}

/// Train a network on a direction's training sweep and measure it on its held-out one.
///
/// # Errors
/// [`TrainError`] when too few windows identified or training fails.
fn train_direction(
    spec: &FaultSpec,
    sweeps: &DirectionSweeps,
    training: &Training,
    on_epoch: impl FnMut(&EpochRecord),
) -> Result<TrainedDirection, TrainError> {
    let name = spec.direction.name.clone();
    let sweep = &sweeps.training;
    if sweep.patterns.len() < 3 {
        return Err(match sweep.skipped.first().cloned() {
            Some((delta, reason)) => TrainError::TooFewPatterns {
                direction: name,
                got: sweep.patterns.len(),
                asked: training.points,
                delta,
                reason,
            },
            None => TrainError::TooFewPoints {
                direction: name,
                asked: training.points,
            },
        });
    }
    let inputs: Vec<Vec<f64>> = sweep.patterns.iter().map(|p| p.features.clone()).collect();
    let targets: Vec<Vec<f64>> = sweep.patterns.iter().map(|p| vec![p.delta]).collect();
    let (network, report) =
        nn::train(&inputs, &targets, &training.network, on_epoch).map_err(|source| {
            TrainError::Network {
                direction: name.clone(),
                source,
            }
        })?;
    let heldout = evaluate(&network, &sweeps.heldout);
    Ok(TrainedDirection {
        network,
        report,
        patterns: sweep.patterns.len(),
        skipped: sweep.skipped.len(),
        heldout,
    })
}

/// The network's accuracy on a held-out sweep (midpoints of the training grid's span,
/// fresh windows); windows that did not identify are left out of the figure.
pub fn evaluate(network: &Mlp, heldout: &Sweep) -> HeldOut {
    let mut out = [0.0];
    let (mut max, mut sum2) = (0.0f64, 0.0);
    for p in &heldout.patterns {
        network.predict_into(&p.features, &mut out);
        let e = (out[0] - p.delta).abs();
        max = max.max(e);
        sum2 += e * e;
    }
    let n = heldout.patterns.len();
    HeldOut {
        points: n,
        max_abs_error: max,
        rms_error: if n > 0 {
            (sum2 / n as f64).sqrt()
        } else {
            f64::NAN
        },
    }
}

/// Why a model could not be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ModelBuildError {
    /// A direction failed.
    #[error(transparent)]
    Train(#[from] TrainError),
    /// Identification settings or calibration failed.
    #[error("calibration: {0}")]
    Calibration(#[from] IdentError),
}

/// Train every configured direction and calibrate the thresholds: the whole
/// `markov-fdi train`. `on_epoch(direction, record)` reports the networks' epochs
/// (directions train side by side, on the worker threads).
///
/// # Errors
/// [`ModelBuildError`].
pub fn train_model(
    config: &Config,
    on_epoch: impl Fn(&str, &EpochRecord) + Sync,
) -> Result<FaultModel, ModelBuildError> {
    Ok(train_model_with_record(config, None, &Epochs(on_epoch))?.0)
}

/// [`train_model`], with the sequential rule calibrated on the healthy `record`'s own
/// windows where it is long enough
/// ([`crate::offline::training::calibrate::calibrate_sequential_on_record`]; the simulated
/// calibration otherwise, and always for the per-window thresholds and the isolation
/// level, which need faults or independent windows a record does not have), and every
/// stage reported to `progress`. Returns the record's outcome (why it was used or not)
/// beside the model.
///
/// The stages ([`Stage`]) run one after the other, each on the worker threads of
/// [`crate::offline::parallel`]; the model is the same whatever their number.
///
/// # Errors
/// [`ModelBuildError`].
pub fn train_model_with_record(
    config: &Config,
    record: Option<&IoData>,
    progress: &dyn Progress,
) -> Result<(FaultModel, Option<RecordCalibration>), ModelBuildError> {
    let sweeps = sweep_all(config, progress)?;
    let faults = config.faults();
    progress.stage(Stage::Networks, faults.len() as u64);
    let trained = map_indexed(
        faults.len(),
        || Ok::<_, ModelBuildError>(()),
        |(), d| {
            let spec = &faults[d];
            let name = &spec.direction.name;
            let t = train_direction(spec, &sweeps[d], config.training(), |r| {
                progress.epoch(name, r);
            });
            progress.advance(1);
            t
        },
    )?;
    let mut directions = Vec::with_capacity(faults.len());
    for (spec, trained) in faults.iter().zip(trained) {
        let trained = trained?;
        directions.push(DirectionModel {
            name: spec.direction.name.clone(),
            target: spec.direction.target,
            e: matrix_to_rows(&spec.direction.e),
            range: [spec.range.0, spec.range.1],
            allow_unstable: spec.allow_unstable,
            network: trained.network,
            patterns: trained.patterns,
            skipped: trained.skipped,
            heldout: trained.heldout,
            training: trained.report,
        });
    }
    let windows = calibrate(config, progress)?;
    let from_record = record
        .map(|data| calibrate_sequential_on_record(config, data, progress))
        .transpose()?;
    // The record's moments from its sequential calibration, or one pass of their own
    // where the record was too short for it.
    let streamed;
    let moments = match (
        record,
        from_record.as_ref().and_then(|r| r.moments.as_ref()),
    ) {
        (_, Some(m)) => Some(m),
        (Some(data), None) => {
            streamed = record_moments(config, data, progress)?;
            streamed.as_ref()
        }
        (None, None) => None,
    };
    let fit_weights = fit_weights(config, &windows, moments);
    let thresholds = windows.thresholds;
    let sequential = match from_record.as_ref().and_then(|r| r.calibration.clone()) {
        Some(cal) => Some(cal),
        None => Some(calibrate_sequential(config, progress)?),
    };
    let isolation = calibrate_isolation(config, fit_weights.as_ref(), progress)?;
    let (m, l) = (config.model().n_inputs(), config.model().n_outputs());
    let model = FaultModel {
        format: MODEL_FORMAT.to_string(),
        version: MODEL_VERSION,
        created_by: format!("markov-fdi {}", env!("CARGO_PKG_VERSION")),
        nominal: config.model().to_rows(),
        identification: IdentRecord {
            block_rows: config.ident().block_rows,
            columns: config.ident().columns,
            order: config.ident().order.to_string(),
            scaling: config.ident().scaling,
        },
        features: FeatureSpec {
            kind: "markov".into(),
            k_max: config.markov(),
            n_inputs: m,
            n_outputs: l,
            count: config.markov() * m * l,
        },
        directions,
        thresholds,
        sequential,
        isolation,
        fit_weights,
    };
    Ok((model, from_record))
}
