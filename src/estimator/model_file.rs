//! The trained model file (`markov-fdi train --out MODEL.json`): versioned JSON with the
//! networks, their scaling and training curves, the fault directions and ranges, the
//! nominal model they were trained for, and the detection thresholds. Loading checks the
//! format, the version, the nominal model and the feature layout against the config.
//!
//! This is the schema only (the serde types, load and validation): [`crate::offline::training`]
//! writes it and the [`crate::estimator::pipeline::Estimator`] reads it.

use serde::{Deserialize, Serialize};

use crate::config::Config;
use crate::config::DetectionRule;
use crate::estimator::detect::Thresholds;
use crate::estimator::fit::{FitWeights, fit_markov_count};
use crate::estimator::sequential::SequentialCalibration;
use crate::numeric::fault::FaultTarget;
use crate::numeric::ident::Scaling;
use crate::numeric::model::{ModelRows, matrix_to_rows};
use crate::numeric::nn::{Mlp, TrainReport};

/// The `format` field of every model file.
pub const MODEL_FORMAT: &str = "markov-fdi/fault-model";
/// The version this build writes and reads.
pub const MODEL_VERSION: u32 = 1;

/// What the networks read: h_1..h_K of the identified model, flattened k-major then
/// row-major (K·l·m numbers).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FeatureSpec {
    /// Always "markov" in version 1.
    pub kind: String,
    /// K.
    pub k_max: usize,
    /// m.
    pub n_inputs: usize,
    /// l.
    pub n_outputs: usize,
    /// K·l·m.
    pub count: usize,
}

/// The identification the model was trained and calibrated with.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IdentRecord {
    /// i.
    pub block_rows: usize,
    /// j.
    pub columns: usize,
    /// n or "auto:max".
    pub order: String,
    /// Channel scaling.
    pub scaling: Scaling,
}

/// One fault direction with its network.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DirectionModel {
    /// Name.
    pub name: String,
    /// Matrix the fault acts on.
    pub target: FaultTarget,
    /// E, row-major.
    pub e: Vec<Vec<f64>>,
    /// δ range trained on.
    pub range: [f64; 2],
    /// Whether the range may cross instability.
    pub allow_unstable: bool,
    /// The network features → δ.
    pub network: Mlp,
    /// Training patterns used and sweep windows skipped.
    pub patterns: usize,
    /// Sweep windows that failed identification.
    pub skipped: usize,
    /// Accuracy on held-out δ.
    pub heldout: HeldOut,
    /// The Levenberg–Marquardt report with its per-epoch mse curves.
    pub training: TrainReport,
}

/// Accuracy of a trained network on δ values it was not trained on.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct HeldOut {
    /// Held-out δ values evaluated (midpoints of an even grid, fresh input windows).
    pub points: usize,
    /// max |δ̂ − δ|.
    pub max_abs_error: f64,
    /// √(mean (δ̂ − δ)²).
    pub rms_error: f64,
}

/// A trained model file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaultModel {
    /// [`MODEL_FORMAT`].
    pub format: String,
    /// [`MODEL_VERSION`].
    pub version: u32,
    /// Program and version that wrote the file.
    pub created_by: String,
    /// The nominal model the networks and thresholds belong to.
    pub nominal: ModelRows,
    /// Identification settings.
    pub identification: IdentRecord,
    /// Network inputs.
    pub features: FeatureSpec,
    /// One entry per fault direction.
    pub directions: Vec<DirectionModel>,
    /// Detection thresholds of the per-window rule.
    pub thresholds: Thresholds,
    /// The calibrated sequential rule (null in files written before it existed, which
    /// serve only `[detection] rule = "window"`).
    #[serde(default)]
    pub sequential: Option<SequentialCalibration>,
    /// The calibrated abstaining level of isolation (null in files written before it
    /// existed and with one direction: the Estimate's `isolated` is then null).
    #[serde(default)]
    pub isolation: Option<IsolationCalibration>,
    /// The weights of the generalised least-squares fault estimate: the healthy mean of
    /// ĥ and the whitening by its healthy covariance (absent in files written before it
    /// existed and for noise-free plants: the fit is then the plain least squares).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fit_weights: Option<FitWeights>,
}

/// The abstaining isolation rule, calibrated by `train` on simulated faulty windows: a
/// detected fault is isolated to the direction of smallest residual when the margin
/// √(ssr of the runner-up / ssr of the winner) reaches `level`, else left undecided.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IsolationCalibration {
    /// The margin level: the smallest at which at most `error` of the decided
    /// calibration windows are wrong (1 when none needs leaving undecided).
    pub level: f64,
    /// The target fraction of wrong decisions (`[detection] isolation_error`).
    pub error: f64,
    /// Fault sizes |δ| simulated (each direction, both signs).
    pub deltas: Vec<f64>,
    /// Faulty windows simulated (all directions and sizes).
    pub windows: usize,
    /// Of those, decided (margin at or above `level`) ...
    pub decided: usize,
    /// ... and wrongly decided.
    pub wrong: usize,
    /// Output noise standard deviation of the simulated windows.
    pub measurement_std: f64,
    /// The levels of the accumulated margin √(Σ ssr of the runner-up / Σ ssr of the
    /// winner) over an alarm's first c faulty windows, per calibrated count c (empty in
    /// files written before them, or with `isolation_streams` = 0).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub accumulated: Vec<AccumulatedLevel>,
}

/// The isolation level of the evidence of `windows` consecutive faulty windows.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AccumulatedLevel {
    /// c, the windows accumulated.
    pub windows: usize,
    /// The margin level at c (as [`IsolationCalibration::level`]); infinite (written as
    /// null) where the calibration streams could not show the wrong-decision bound.
    #[serde(with = "level_or_null")]
    pub level: f64,
    /// Calibration streams, of which decided at c and wrongly decided.
    pub streams: usize,
    /// Decided at c.
    pub decided: usize,
    /// Wrongly decided at c.
    pub wrong: usize,
}

/// An infinite level as JSON null (JSON has no infinity).
mod level_or_null {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
        if v.is_finite() {
            s.serialize_f64(*v)
        } else {
            s.serialize_none()
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::INFINITY))
    }
}

impl IsolationCalibration {
    /// The level for an accumulated margin over `windows` windows: the level of the
    /// largest calibrated count at or below it (the one-window level below the first).
    pub fn level_for(&self, windows: usize) -> f64 {
        self.accumulated
            .iter()
            .filter(|a| a.windows <= windows)
            .max_by_key(|a| a.windows)
            .map_or(self.level, |a| a.level)
    }

    /// Check the numbers (a hand-edited file).
    ///
    /// # Errors
    /// A description of the first bad number.
    pub fn check(&self) -> Result<(), String> {
        if !(self.level.is_finite() && self.level >= 1.0) {
            return Err(format!("level {} must be finite and >= 1", self.level));
        }
        for a in &self.accumulated {
            if a.level.is_nan() || a.level < 1.0 || a.windows == 0 {
                return Err(format!(
                    "accumulated level {} at {} windows must be >= 1 (infinite: undecided), \
                     at >= 1 window",
                    a.level, a.windows
                ));
            }
        }
        if !(self.error > 0.0 && self.error < 0.5) {
            return Err(format!("error {} must lie in (0, 0.5)", self.error));
        }
        if self.decided > self.windows || self.wrong > self.decided {
            return Err(format!(
                "wrong {} <= decided {} <= windows {} does not hold",
                self.wrong, self.decided, self.windows
            ));
        }
        Ok(())
    }
}

/// Why a model file cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ModelFileError {
    /// Not JSON, or not of the expected structure.
    #[error("model file is not valid: {0}")]
    Malformed(String),
    /// Another file format.
    #[error("not a markov-fdi model file (format '{0}', expected '{MODEL_FORMAT}')")]
    Format(String),
    /// Another version.
    #[error(
        "model file version {found} is not supported (this build reads version {MODEL_VERSION}); retrain with `markov-fdi train`"
    )]
    Version {
        /// Version in the file.
        found: u64,
    },
    /// Trained for another plant.
    #[error("model file was trained for another nominal model ({0}); retrain for this config")]
    Nominal(String),
    /// Feature layout differs.
    #[error("model file features do not fit: {0}")]
    Features(String),
    /// Fault directions differ.
    #[error("model file fault directions do not match the config: {0}")]
    Directions(String),
    /// Identification or calibration settings differ.
    #[error("model file was calibrated for other identification settings: {0}; retrain")]
    Identification(String),
}

fn close(a: &[Vec<f64>], b: &[Vec<f64>]) -> bool {
    a.len() == b.len()
        && a.iter().zip(b).all(|(ra, rb)| {
            ra.len() == rb.len()
                && ra
                    .iter()
                    .zip(rb)
                    .all(|(x, y)| (x - y).abs() <= 1e-12 * (1.0 + x.abs().max(y.abs())))
        })
}

impl FaultModel {
    /// Parse a model file, checking its format and version first so that an old or
    /// foreign file gets a clear message rather than a field error.
    ///
    /// # Errors
    /// [`ModelFileError`].
    pub fn from_json(text: &str) -> Result<Self, ModelFileError> {
        let value: serde_json::Value =
            serde_json::from_str(text).map_err(|e| ModelFileError::Malformed(e.to_string()))?;
        let format = value.get("format").and_then(|v| v.as_str()).unwrap_or("");
        if format != MODEL_FORMAT {
            return Err(ModelFileError::Format(format.to_string()));
        }
        match value.get("version").and_then(serde_json::Value::as_u64) {
            Some(v) if v == u64::from(MODEL_VERSION) => {}
            Some(found) => return Err(ModelFileError::Version { found }),
            None => return Err(ModelFileError::Malformed("no numeric 'version'".into())),
        }
        let model: Self =
            serde_json::from_value(value).map_err(|e| ModelFileError::Malformed(e.to_string()))?;
        model.check_self()?;
        Ok(model)
    }

    /// The file as pretty JSON.
    ///
    /// # Errors
    /// serde_json's, which plain data such as this (no map with non-string keys) never
    /// gives; it is passed on rather than written as an empty file.
    pub fn to_json(&self) -> Result<String, serde_json::Error> {
        serde_json::to_string_pretty(self)
    }

    fn check_self(&self) -> Result<(), ModelFileError> {
        let f = &self.features;
        // Checked: the sizes are the file's, and K·m·l of hostile ones overflows.
        let count = f
            .k_max
            .checked_mul(f.n_inputs)
            .and_then(|x| x.checked_mul(f.n_outputs));
        if f.kind != "markov" || count != Some(f.count) || f.count == 0 {
            return Err(ModelFileError::Features(format!(
                "kind '{}', count {} for K={}, m={}, l={}",
                f.kind, f.count, f.k_max, f.n_inputs, f.n_outputs
            )));
        }
        for d in &self.directions {
            if d.network.n_inputs() != f.count || d.network.n_outputs() != 1 {
                return Err(ModelFileError::Features(format!(
                    "network of {} takes {} inputs and gives {} outputs, the features are {}",
                    d.name,
                    d.network.n_inputs(),
                    d.network.n_outputs(),
                    f.count
                )));
            }
        }
        if self.directions.is_empty() {
            return Err(ModelFileError::Directions("the file has none".into()));
        }
        if let Some(seq) = &self.sequential {
            seq.check(f.count, self.directions.len())
                .map_err(|e| ModelFileError::Malformed(format!("sequential detection: {e}")))?;
        }
        if let Some(iso) = &self.isolation {
            iso.check()
                .map_err(|e| ModelFileError::Malformed(format!("isolation: {e}")))?;
        }
        if let Some(w) = &self.fit_weights {
            w.check(w.k_max, f.n_outputs, f.n_inputs)
                .map_err(|e| ModelFileError::Malformed(format!("fit weights: {e}")))?;
        }
        Ok(())
    }

    /// Check that this file belongs to `config`: same nominal model, feature layout,
    /// directions and identification sizes.
    ///
    /// # Errors
    /// [`ModelFileError`] naming the mismatch.
    pub fn check_against(&self, config: &Config) -> Result<(), ModelFileError> {
        self.check_nominal(config)?;
        self.check_features(config)?;
        self.check_directions(config)?;
        self.check_detection(config)?;
        self.check_identification(config)?;
        if let Some(w) = &self.fit_weights {
            let k = fit_markov_count(config);
            if w.k_max != k {
                return Err(ModelFileError::Malformed(format!(
                    "fit weights for K = {}, the config's fit uses K = {k}",
                    w.k_max
                )));
            }
        }
        Ok(())
    }

    /// The nominal (A, B, C, D) is the config's.
    fn check_nominal(&self, config: &Config) -> Result<(), ModelFileError> {
        let nominal = config.model().to_rows();
        for (name, a, b) in [
            ("A", &self.nominal.a, &nominal.a),
            ("B", &self.nominal.b, &nominal.b),
            ("C", &self.nominal.c, &nominal.c),
            ("D", &self.nominal.d, &nominal.d),
        ] {
            if !close(a, b) {
                return Err(ModelFileError::Nominal(format!(
                    "{name} is {a:?} in the file, {b:?} in the config"
                )));
            }
        }
        Ok(())
    }

    /// The feature count and K are the config's.
    fn check_features(&self, config: &Config) -> Result<(), ModelFileError> {
        let want = config.markov() * config.model().n_inputs() * config.model().n_outputs();
        if self.features.count != want || self.features.k_max != config.markov() {
            return Err(ModelFileError::Features(format!(
                "the file has {} features (K = {}), the config needs {want} (K = {})",
                self.features.count,
                self.features.k_max,
                config.markov()
            )));
        }
        Ok(())
    }

    /// The directions are the config's, in its order, with its targets and E.
    fn check_directions(&self, config: &Config) -> Result<(), ModelFileError> {
        let names = |v: Vec<&str>| v.join(", ");
        let file_names: Vec<&str> = self.directions.iter().map(|d| d.name.as_str()).collect();
        let config_names: Vec<&str> = config
            .faults()
            .iter()
            .map(|f| f.direction.name.as_str())
            .collect();
        if file_names != config_names {
            return Err(ModelFileError::Directions(format!(
                "file: [{}], config: [{}]",
                names(file_names),
                names(config_names)
            )));
        }
        for (d, f) in self.directions.iter().zip(config.faults()) {
            if d.target != f.direction.target || !close(&d.e, &matrix_to_rows(&f.direction.e)) {
                return Err(ModelFileError::Directions(format!(
                    "{} has another target or E",
                    d.name
                )));
            }
        }
        Ok(())
    }

    /// The thresholds fit the config's path and detection rule.
    fn check_detection(&self, config: &Config) -> Result<(), ModelFileError> {
        if self.thresholds.path != config.ident().path {
            return Err(ModelFileError::Identification(format!(
                "the thresholds were calibrated on the {} identification path, the config \
                 uses the {} path; retrain (`markov-fdi train`) or set \
                 [identification] path = \"{}\"",
                self.thresholds.path.as_str(),
                config.ident().path.as_str(),
                self.thresholds.path.as_str()
            )));
        }
        let det = config.detection();
        if det.rule == DetectionRule::Sequential {
            let Some(seq) = &self.sequential else {
                return Err(ModelFileError::Identification(
                    "the file has no calibration of the sequential detection rule; retrain \
                     (`markov-fdi train`) or set [detection] rule = \"window\""
                        .into(),
                ));
            };
            let (got, want) = (
                seq.mean_samples_between_false_alarms,
                det.mean_samples_between_false_alarms,
            );
            if (got - want).abs() > 1e-9 * want {
                return Err(ModelFileError::Identification(format!(
                    "the sequential rule was calibrated for {got:e} samples between false \
                     alarms, the config asks for {want:e}; retrain (`markov-fdi train`)"
                )));
            }
        }
        Ok(())
    }

    /// The identification sizes are the config's.
    fn check_identification(&self, config: &Config) -> Result<(), ModelFileError> {
        let id = &self.identification;
        if id.block_rows != config.ident().block_rows || id.columns != config.ident().columns {
            return Err(ModelFileError::Identification(format!(
                "i = {}, j = {} in the file, i = {}, j = {} in the config",
                id.block_rows,
                id.columns,
                config.ident().block_rows,
                config.ident().columns
            )));
        }
        Ok(())
    }
}
