//! Training the paper's network for one fault direction: SBT sweep over the direction's
//! range, Levenberg–Marquardt training, and the accuracy on fresh held-out δ values; and
//! [`train_model`], which trains every direction, calibrates the thresholds and assembles
//! the model file.

use crate::config::{Config, FaultSpec, Training};
use crate::estimator::model_file::{
    DirectionModel, FaultModel, FeatureSpec, HeldOut, IdentRecord, MODEL_FORMAT, MODEL_VERSION,
};
use crate::numeric::error::IdentError;
use crate::numeric::model::matrix_to_rows;
use crate::numeric::nn::{self, EpochRecord, Mlp, NnError, TrainReport};
use crate::offline::data::IoData;
use crate::offline::training::calibrate::{
    RecordCalibration, calibrate, calibrate_isolation, calibrate_sequential,
    calibrate_sequential_on_record,
};
use crate::offline::training::sbt::{Simulator, grid, midpoints};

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

/// Sweep `spec.range`, train a network on the patterns, and measure it on held-out δ.
///
/// # Errors
/// [`TrainError`] when too few windows identify or training fails.
pub fn train_direction(
    sim: &mut Simulator,
    spec: &FaultSpec,
    training: &Training,
    on_epoch: impl FnMut(&EpochRecord),
) -> Result<TrainedDirection, TrainError> {
    let name = spec.direction.name.clone();
    let (lo, hi) = spec.range;
    let sweep = sim.sweep(
        &spec.direction,
        &grid(lo, hi, training.points),
        training.seed,
    );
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
    let heldout = evaluate(sim, spec, &network, training.heldout_points, training.seed);
    Ok(TrainedDirection {
        network,
        report,
        patterns: sweep.patterns.len(),
        skipped: sweep.skipped.len(),
        heldout,
    })
}

/// The network's accuracy on `points` held-out δ (midpoints of the training grid's
/// span, fresh windows); windows that do not identify are left out of the figure.
pub fn evaluate(
    sim: &mut Simulator,
    spec: &FaultSpec,
    network: &Mlp,
    points: usize,
    seed: u64,
) -> HeldOut {
    let (lo, hi) = spec.range;
    let deltas = midpoints(lo, hi, points);
    let sweep = sim.sweep(&spec.direction, &deltas, seed ^ HELDOUT_SEED_OFFSET);
    let mut features = Vec::new();
    let mut out = [0.0];
    let (mut max, mut sum2) = (0.0f64, 0.0);
    for p in &sweep.patterns {
        features.clear();
        features.extend_from_slice(&p.features);
        network.predict_into(&features, &mut out);
        let e = (out[0] - p.delta).abs();
        max = max.max(e);
        sum2 += e * e;
    }
    let n = sweep.patterns.len();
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
/// `markov-fdi train`. `on_epoch(direction, record)` reports progress.
///
/// # Errors
/// [`ModelBuildError`].
pub fn train_model(
    config: &Config,
    on_epoch: impl FnMut(&str, &EpochRecord),
) -> Result<FaultModel, ModelBuildError> {
    Ok(train_model_with_record(config, None, on_epoch)?.0)
}

/// [`train_model`], with the sequential rule calibrated on the healthy `record`'s own
/// windows where it is long enough
/// ([`crate::offline::training::calibrate::calibrate_sequential_on_record`]; the simulated
/// calibration otherwise, and always for the per-window thresholds and the isolation
/// level, which need faults or independent windows a record does not have). Returns the
/// record's outcome (why it was used or not) beside the model.
///
/// # Errors
/// [`ModelBuildError`].
pub fn train_model_with_record(
    config: &Config,
    record: Option<&IoData>,
    mut on_epoch: impl FnMut(&str, &EpochRecord),
) -> Result<(FaultModel, Option<RecordCalibration>), ModelBuildError> {
    let mut sim = Simulator::from_config(config)?;
    let mut directions = Vec::with_capacity(config.faults().len());
    for spec in config.faults() {
        let name = spec.direction.name.clone();
        let trained = train_direction(&mut sim, spec, config.training(), |r| on_epoch(&name, r))?;
        directions.push(DirectionModel {
            name,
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
    let thresholds = calibrate(config)?;
    let from_record = record
        .map(|data| calibrate_sequential_on_record(config, data))
        .transpose()?;
    let sequential = match from_record.as_ref().and_then(|r| r.calibration.clone()) {
        Some(cal) => Some(cal),
        None => Some(calibrate_sequential(config)?),
    };
    let isolation = calibrate_isolation(config)?;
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
    };
    Ok((model, from_record))
}
