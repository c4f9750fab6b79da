//! The configuration file (TOML, see `config/paper.toml`): raw serde types, then
//! validation into a [`Config`] the rest of the program can trust. Unknown keys,
//! wrong shapes and non-finite values are rejected with the key path in the message.

use serde::{Deserialize, Serialize};

use crate::error::{IdentError, ModelError};
use crate::excitation::{Excitation, ExcitationError};
use crate::fault::{FaultDirection, FaultTarget, Interval};
use crate::ident::{IdentPath, IdentSettings, Order, Scaling, TrackingSettings};
use crate::model::{StateSpace, matrix_from_rows};
use crate::nn::TrainConfig;
use crate::sim::{Noise, Plant, PlantError, ScheduledFault};

/// The default configuration: the paper's benchmark.
pub const PAPER_TOML: &str = include_str!("../config/paper.toml");

/// Why a configuration is unusable.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// Not TOML, unknown key, wrong type (message includes the location).
    #[error("config: {0}")]
    Parse(String),
    /// Bad model matrices.
    #[error("config [plant]: {0}")]
    Model(#[from] ModelError),
    /// Bad identification sizes.
    #[error("config [identification]: {0}")]
    Ident(#[from] IdentError),
    /// Bad excitation.
    #[error("config [excitation]: {0}")]
    Excitation(#[from] ExcitationError),
    /// Bad noise or schedule.
    #[error("config: {0}")]
    Plant(#[from] PlantError),
    /// Anything else, with the key.
    #[error("config {key}: {message}")]
    Invalid {
        /// Where.
        key: String,
        /// What.
        message: String,
    },
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawConfig {
    #[serde(default)]
    seed: u64,
    plant: RawPlant,
    #[serde(default)]
    fault: Vec<RawFault>,
    identification: RawIdent,
    excitation: Excitation,
    #[serde(default)]
    noise: Noise,
    #[serde(default)]
    schedule: Vec<ScheduledFault>,
    #[serde(default)]
    training: Training,
    #[serde(default)]
    detection: Detection,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPlant {
    #[serde(default = "default_name")]
    name: String,
    a: Vec<Vec<f64>>,
    b: Vec<Vec<f64>>,
    c: Vec<Vec<f64>>,
    d: Vec<Vec<f64>>,
    #[serde(default)]
    input_offset: Option<Vec<f64>>,
    #[serde(default)]
    output_offset: Option<Vec<f64>>,
}

/// The operating point the model describes: channel means of the commissioning record,
/// subtracted from every sample before it enters a window (zeros when not configured).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct OperatingPoint {
    /// Per input.
    pub input: Vec<f64>,
    /// Per output.
    pub output: Vec<f64>,
}

fn offset(key: &str, given: Option<Vec<f64>>, len: usize) -> Result<Vec<f64>, ConfigError> {
    let v = given.unwrap_or_else(|| vec![0.0; len]);
    if v.len() != len {
        return Err(ConfigError::Invalid {
            key: format!("plant.{key}"),
            message: format!("{} values for {len} channels", v.len()),
        });
    }
    if let Some(x) = v.iter().find(|x| !x.is_finite()) {
        return Err(ConfigError::Invalid {
            key: format!("plant.{key}"),
            message: format!("{x} is not finite"),
        });
    }
    Ok(v)
}

fn default_name() -> String {
    "plant".into()
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFault {
    name: String,
    target: FaultTarget,
    e: Vec<Vec<f64>>,
    #[serde(default)]
    allow_unstable: bool,
    #[serde(default)]
    interval: Option<[f64; 2]>,
}

#[derive(Debug, Deserialize)]
#[serde(untagged)]
enum RawOrder {
    Number(usize),
    Text(String),
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawIdent {
    block_rows: usize,
    columns: usize,
    order: RawOrder,
    #[serde(default)]
    max_order: Option<usize>,
    #[serde(default = "default_markov")]
    markov: usize,
    #[serde(default = "default_rank_tolerance")]
    rank_tolerance: f64,
    #[serde(default)]
    scaling: Scaling,
    #[serde(default)]
    path: IdentPath,
    #[serde(default)]
    tracking: RawTracking,
}

/// `[identification.tracking]`: tuning of the tracked path (every key optional).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTracking {
    #[serde(default = "default_max_steps")]
    max_steps: usize,
    #[serde(default = "default_relative_tolerance")]
    relative_tolerance: f64,
    #[serde(default = "default_absolute_tolerance")]
    absolute_tolerance: f64,
    #[serde(default = "default_ill_separated")]
    ill_separated: f64,
    #[serde(default = "default_refresh_interval")]
    refresh_interval: u64,
}

impl Default for RawTracking {
    fn default() -> Self {
        let t = TrackingSettings::default();
        Self {
            max_steps: t.max_steps,
            relative_tolerance: t.relative_tolerance,
            absolute_tolerance: t.absolute_tolerance,
            ill_separated: t.ill_separated,
            refresh_interval: t.refresh_interval,
        }
    }
}

fn default_max_steps() -> usize {
    crate::ident::DEFAULT_TRACKING_MAX_STEPS
}
fn default_relative_tolerance() -> f64 {
    crate::ident::DEFAULT_TRACKING_RELATIVE_TOLERANCE
}
fn default_absolute_tolerance() -> f64 {
    crate::ident::DEFAULT_TRACKING_ABSOLUTE_TOLERANCE
}
fn default_ill_separated() -> f64 {
    crate::ident::DEFAULT_TRACKING_ILL_SEPARATED
}
fn default_refresh_interval() -> u64 {
    crate::ident::DEFAULT_TRACKING_REFRESH_INTERVAL
}

fn default_markov() -> usize {
    5
}
fn default_rank_tolerance() -> f64 {
    crate::ident::DEFAULT_RANK_TOLERANCE
}

/// A configured fault direction with its admissible interval.
#[derive(Debug, Clone)]
pub struct FaultSpec {
    /// Name, target and E.
    pub direction: FaultDirection,
    /// Whether magnitudes outside the stable interval may be injected or trained on.
    pub allow_unstable: bool,
    /// The stable interval (paper Step 1); (−∞, ∞) for B and C faults.
    pub stable: Interval,
    /// The finite δ range for training and fitting: the configured `interval`, or the
    /// stable interval shrunk by [`Training::margin`] of its width at each open end.
    pub range: (f64, f64),
}

/// The `[training]` table: Simulation-Before-Test sweep and network training.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Training {
    /// δ values per direction in the sweep (evenly spaced over the range).
    pub points: usize,
    /// Fraction of the stable interval's width kept clear of each open stable bound.
    pub margin: f64,
    /// Seed of the sweep's excitation windows (each δ gets its own stream).
    pub seed: u64,
    /// Measurement noise std in the sweep's windows (0 = noise-free SBT).
    pub measurement_std: f64,
    /// Held-out δ values drawn for the accuracy figure stored in the model file.
    pub heldout_points: usize,
    /// Network and Levenberg–Marquardt settings.
    pub network: TrainConfig,
}

impl Default for Training {
    fn default() -> Self {
        Self {
            points: 200,
            margin: 0.01,
            seed: 1,
            measurement_std: 0.0,
            heldout_points: 200,
            network: TrainConfig::default(),
        }
    }
}

/// The `[detection]` table: which detection rule decides, and the calibration of its
/// thresholds on simulated healthy data.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Detection {
    /// The rule that raises and clears alarms: `sequential` (the default; its one knob is
    /// `mean_samples_between_false_alarms`) or `window` (each window on its own, with
    /// the per-window probability `false_alarm`; kept for comparison).
    pub rule: DetectionRule,
    /// Target mean run length between false alarms of the sequential rule, ARL₀, in
    /// samples (e.g. 1e6 is one false alarm in about 17 minutes at 1 kHz).
    pub mean_samples_between_false_alarms: f64,
    /// Healthy stream samples simulated to calibrate the sequential rule (half for the
    /// statistics' healthy distributions, half for the run lengths).
    pub calibration_samples: usize,
    /// Target false-alarm probability per window of the `window` rule (split evenly
    /// between the consistency test and the residue test); its consistency threshold
    /// also tells `transient` from `faulty` inside a sequential alarm.
    pub false_alarm: f64,
    /// Healthy windows simulated to calibrate the per-window thresholds.
    pub calibration_windows: usize,
    /// Isolation may abstain: the Estimate's `isolated` names a direction only when the
    /// window's isolation margin reaches a level calibrated by `train` so that at most
    /// this fraction of the decided calibration windows is wrong.
    pub isolation_error: f64,
    /// Fault sizes |δ| of the isolation calibration (each direction, both signs).
    pub isolation_deltas: Vec<f64>,
    /// Faulty windows simulated per direction and size for the isolation calibration.
    pub isolation_trials: usize,
    /// Seed of the calibration runs.
    pub seed: u64,
    /// What an active sequential alarm's evidence drifts against: `threshold` (κ, the
    /// default) or `base` (the calibration's base level, the healthy score's 99.5 %
    /// quantile: one alarm per fault episode for a fault scoring near κ; ARL₀ holds,
    /// [`crate::estimator::sequential`]). `commission` writes `base`.
    pub clear_reference: ClearReference,
}

/// `[detection] clear_reference` (see [`Detection::clear_reference`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ClearReference {
    /// κ, the raise threshold.
    #[default]
    Threshold,
    /// The calibration's base level u₀.
    Base,
}

pub use crate::message::DetectionRule;

impl Default for Detection {
    fn default() -> Self {
        Self {
            rule: DetectionRule::Sequential,
            mean_samples_between_false_alarms: 1e6,
            calibration_samples: 400_000,
            false_alarm: 1e-3,
            calibration_windows: 20_000,
            isolation_error: 0.01,
            isolation_deltas: vec![0.02, 0.05, 0.1],
            isolation_trials: 200,
            seed: 7,
            clear_reference: ClearReference::Threshold,
        }
    }
}

/// Fewest calibration samples of the sequential rule.
pub const MIN_CALIBRATION_SAMPLES: usize = 20_000;

/// A validated configuration: built only by [`Config::from_toml`] (or
/// [`Config::paper`]) and changed only through the `with_*` builders, each of which
/// validates again, so that a `Config` in hand is always a valid one.
#[derive(Debug, Clone)]
pub struct Config {
    /// Plant name (the key in topics).
    name: String,
    /// The nominal model.
    model: StateSpace,
    /// Channel offsets removed before identification.
    operating_point: OperatingPoint,
    /// Fault directions.
    faults: Vec<FaultSpec>,
    /// Identification settings (sizes, order, tolerance).
    ident: IdentSettings,
    /// K, the number of Markov parameters compared.
    markov: usize,
    /// Input signal.
    excitation: Excitation,
    /// Noise levels.
    noise: Noise,
    /// Seed of the simulation.
    seed: u64,
    /// Scripted faults.
    schedule: Vec<ScheduledFault>,
    /// SBT sweep and network training.
    training: Training,
    /// Threshold calibration.
    detection: Detection,
}

/// How far out the stable-interval search looks, in units of δ.
const STABLE_SEARCH_LIMIT: f64 = 100.0;

/// The training/fitting range of one direction (see [`FaultSpec::range`]).
fn fault_range(
    key: &str,
    stable: Interval,
    interval: Option<[f64; 2]>,
    allow_unstable: bool,
    training: &Training,
) -> Result<(f64, f64), ConfigError> {
    let invalid = |message: String| ConfigError::Invalid {
        key: key.to_string(),
        message,
    };
    match interval {
        Some([lo, hi]) => {
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return Err(invalid(format!("[{lo}, {hi}] must be finite with lo < hi")));
            }
            let inside = stable.contains(lo) && stable.contains(hi);
            if !inside && !allow_unstable {
                return Err(invalid(format!(
                    "[{lo}, {hi}] leaves the stable interval ({:.6}, {:.6}); set allow_unstable = true to train on unstable plants",
                    stable.low, stable.high
                )));
            }
            Ok((lo, hi))
        }
        None => {
            if !(stable.low.is_finite() && stable.high.is_finite()) {
                return Err(invalid(
                    "stability does not bound this direction: give interval = [lo, hi]".into(),
                ));
            }
            let pad = training.margin * (stable.high - stable.low);
            Ok((stable.low + pad, stable.high - pad))
        }
    }
}

fn validate_training(training: &Training, detection: &Detection) -> Result<(), ConfigError> {
    let invalid = |key: &str, message: String| {
        Err(ConfigError::Invalid {
            key: key.to_string(),
            message,
        })
    };
    if training.points < 3 {
        return invalid("training.points", format!("{} < 3", training.points));
    }
    if !(training.measurement_std >= 0.0 && training.measurement_std.is_finite()) {
        return invalid(
            "training.measurement_std",
            format!("{} must be finite and >= 0", training.measurement_std),
        );
    }
    if let Err(e) = training.network.validate() {
        return invalid("training.network", e.to_string());
    }
    if !(detection.false_alarm > 0.0 && detection.false_alarm < 0.5) {
        return invalid(
            "detection.false_alarm",
            format!("{} must lie in (0, 0.5)", detection.false_alarm),
        );
    }
    let arl = detection.mean_samples_between_false_alarms;
    if !(arl.is_finite() && (10.0..=1e15).contains(&arl)) {
        return invalid(
            "detection.mean_samples_between_false_alarms",
            format!("{arl} must be a finite number of samples in [10, 1e15]"),
        );
    }
    if detection.calibration_samples < MIN_CALIBRATION_SAMPLES {
        return invalid(
            "detection.calibration_samples",
            format!(
                "{} samples are too few to calibrate the sequential rule: need at least \
                 {MIN_CALIBRATION_SAMPLES}",
                detection.calibration_samples
            ),
        );
    }
    if !(detection.isolation_error > 0.0 && detection.isolation_error < 0.5) {
        return invalid(
            "detection.isolation_error",
            format!("{} must lie in (0, 0.5)", detection.isolation_error),
        );
    }
    if detection.isolation_deltas.is_empty()
        || detection
            .isolation_deltas
            .iter()
            .any(|d| !(d.is_finite() && *d > 0.0))
    {
        return invalid(
            "detection.isolation_deltas",
            format!(
                "{:?} must be a non-empty list of finite sizes > 0",
                detection.isolation_deltas
            ),
        );
    }
    let need = (1.0 / detection.isolation_error).ceil() as usize;
    if detection.isolation_trials * detection.isolation_deltas.len() < need {
        return invalid(
            "detection.isolation_trials",
            format!(
                "{} trials per size cannot calibrate an isolation error of {}: need at least \
                 {need} windows per direction in all",
                detection.isolation_trials, detection.isolation_error
            ),
        );
    }
    let need = (10.0 / detection.false_alarm).ceil() as usize;
    if detection.calibration_windows < need {
        return invalid(
            "detection.calibration_windows",
            format!(
                "{} windows cannot calibrate a false-alarm probability of {}: need at least {need}",
                detection.calibration_windows, detection.false_alarm
            ),
        );
    }
    Ok(())
}

impl Config {
    /// Parse and validate TOML text.
    ///
    /// # Errors
    /// [`ConfigError`] naming the key and what is wrong.
    pub fn from_toml(text: &str) -> Result<Self, ConfigError> {
        let raw: RawConfig = toml::from_str(text).map_err(|e| ConfigError::Parse(e.to_string()))?;
        if !(raw.training.margin >= 0.0 && raw.training.margin < 0.5) {
            return Err(ConfigError::Invalid {
                key: "training.margin".into(),
                message: format!("{} must lie in [0, 0.5)", raw.training.margin),
            });
        }
        let p = raw.plant;
        let model = StateSpace::new(
            matrix_from_rows("a", &p.a)?,
            matrix_from_rows("b", &p.b)?,
            matrix_from_rows("c", &p.c)?,
            matrix_from_rows("d", &p.d)?,
        )?;
        let operating_point = OperatingPoint {
            input: offset("input_offset", p.input_offset, model.n_inputs())?,
            output: offset("output_offset", p.output_offset, model.n_outputs())?,
        };
        if p.name.is_empty() || p.name.contains(['/', '*', '$', '?', '#']) {
            return Err(ConfigError::Invalid {
                key: "plant.name".into(),
                message: format!("'{}' must be non-empty without / * $ ? #", p.name),
            });
        }
        let mut faults: Vec<FaultSpec> = Vec::new();
        for f in raw.fault {
            if faults.iter().any(|g| g.direction.name == f.name) {
                return Err(ConfigError::Invalid {
                    key: format!("fault.{}", f.name),
                    message: "defined twice".into(),
                });
            }
            let e = matrix_from_rows(&format!("fault {} e", f.name), &f.e)?;
            let key = format!("fault.{}.interval", f.name);
            let direction = FaultDirection::new(f.name, f.target, e, &model)?;
            let stable = direction.stable_interval(&model, STABLE_SEARCH_LIMIT)?;
            let range = fault_range(&key, stable, f.interval, f.allow_unstable, &raw.training)?;
            faults.push(FaultSpec {
                direction,
                allow_unstable: f.allow_unstable,
                stable,
                range,
            });
        }
        let id = raw.identification;
        let order = match id.order {
            RawOrder::Number(n) => Order::Fixed(n),
            RawOrder::Text(t) if t == "auto" => Order::Auto {
                max: id.max_order.unwrap_or(usize::MAX),
            },
            RawOrder::Text(t) => {
                return Err(ConfigError::Invalid {
                    key: "identification.order".into(),
                    message: format!("'{t}': give a positive integer or \"auto\""),
                });
            }
        };
        if id.markov == 0 {
            return Err(ConfigError::Invalid {
                key: "identification.markov".into(),
                message: "K must be at least 1".into(),
            });
        }
        let mut ident = IdentSettings::new(
            model.n_inputs(),
            model.n_outputs(),
            id.block_rows,
            id.columns,
            order,
        );
        ident.rank_tolerance = id.rank_tolerance;
        ident.scaling = id.scaling;
        ident.path = id.path;
        ident.tracking = TrackingSettings {
            max_steps: id.tracking.max_steps,
            relative_tolerance: id.tracking.relative_tolerance,
            absolute_tolerance: id.tracking.absolute_tolerance,
            ill_separated: id.tracking.ill_separated,
            refresh_interval: id.tracking.refresh_interval,
        };
        raw.excitation.validate(model.n_inputs())?;
        Self {
            name: p.name,
            model,
            operating_point,
            faults,
            ident,
            markov: id.markov,
            excitation: raw.excitation,
            noise: raw.noise,
            seed: raw.seed,
            schedule: raw.schedule,
            training: raw.training,
            detection: raw.detection,
        }
        .validated()
    }

    /// The checks every configuration passes, after parsing or after a `with_*` change.
    fn validated(mut self) -> Result<Self, ConfigError> {
        if self.ident.n_inputs != self.model.n_inputs()
            || self.ident.n_outputs != self.model.n_outputs()
        {
            return Err(ConfigError::Invalid {
                key: "identification".into(),
                message: format!(
                    "settings for {} inputs and {} outputs, the plant has {} and {}",
                    self.ident.n_inputs,
                    self.ident.n_outputs,
                    self.model.n_inputs(),
                    self.model.n_outputs()
                ),
            });
        }
        self.ident.validate()?;
        validate_training(&self.training, &self.detection)?;
        for s in &self.schedule {
            self.check_delta(&s.fault, s.delta)?;
        }
        // Builds the plant once to check noise and schedule.
        self.plant(self.seed)?;
        Ok(self)
    }

    /// Plant name (the key in topics).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The nominal model.
    pub fn model(&self) -> &StateSpace {
        &self.model
    }

    /// The operating point (`[plant] input_offset`, `output_offset`; zeros by default).
    pub fn operating_point(&self) -> &OperatingPoint {
        &self.operating_point
    }

    /// Fault directions, in the order of the file.
    pub fn faults(&self) -> &[FaultSpec] {
        &self.faults
    }

    /// Identification settings (sizes, order, tolerance, path).
    pub fn ident(&self) -> &IdentSettings {
        &self.ident
    }

    /// K, the number of Markov parameters compared.
    pub fn markov(&self) -> usize {
        self.markov
    }

    /// Input signal of the simulated plant.
    pub fn excitation(&self) -> &Excitation {
        &self.excitation
    }

    /// Noise levels of the simulated plant.
    pub fn noise(&self) -> Noise {
        self.noise
    }

    /// Seed of the simulation.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// Scripted faults of the simulated plant.
    pub fn schedule(&self) -> &[ScheduledFault] {
        &self.schedule
    }

    /// SBT sweep and network training.
    pub fn training(&self) -> &Training {
        &self.training
    }

    /// Threshold calibration.
    pub fn detection(&self) -> &Detection {
        &self.detection
    }

    /// The same configuration with another fault schedule.
    ///
    /// # Errors
    /// [`ConfigError`] for an unknown direction or a δ outside its stable interval.
    pub fn with_schedule(mut self, schedule: Vec<ScheduledFault>) -> Result<Self, ConfigError> {
        self.schedule = schedule;
        self.validated()
    }

    /// The same configuration with other identification settings (for the same plant
    /// dimensions).
    ///
    /// # Errors
    /// [`ConfigError`] for settings that cannot identify this plant.
    pub fn with_ident(mut self, ident: IdentSettings) -> Result<Self, ConfigError> {
        self.ident = ident;
        self.validated()
    }

    /// The same configuration with other training settings.
    ///
    /// # Errors
    /// [`ConfigError`] for invalid training settings.
    pub fn with_training(mut self, training: Training) -> Result<Self, ConfigError> {
        if training.margin != self.training.margin {
            return Err(ConfigError::Invalid {
                key: "training.margin".into(),
                message: "it sets the fault ranges when the file is loaded: change it in the file"
                    .into(),
            });
        }
        self.training = training;
        self.validated()
    }

    /// The same configuration with other calibration settings.
    ///
    /// # Errors
    /// [`ConfigError`] for invalid detection settings.
    pub fn with_detection(mut self, detection: Detection) -> Result<Self, ConfigError> {
        self.detection = detection;
        self.validated()
    }

    /// The paper's benchmark (`config/paper.toml`).
    pub fn paper() -> Self {
        Self::from_toml(PAPER_TOML).expect("config/paper.toml is valid (tested)")
    }

    /// The fault spec called `name`.
    pub fn fault(&self, name: &str) -> Option<&FaultSpec> {
        self.faults.iter().find(|f| f.direction.name == name)
    }

    /// Check that δ may be applied along `name`: known direction, finite, and inside
    /// the stable interval unless that direction allows unstable faults.
    ///
    /// # Errors
    /// [`ConfigError::Invalid`] with the reason.
    pub fn check_delta(&self, name: &str, delta: f64) -> Result<(), ConfigError> {
        let invalid = |message: String| ConfigError::Invalid {
            key: format!("fault {name}"),
            message,
        };
        let spec = self.fault(name).ok_or_else(|| {
            invalid(format!(
                "unknown direction (known: {})",
                self.faults
                    .iter()
                    .map(|f| f.direction.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            ))
        })?;
        if !delta.is_finite() {
            return Err(invalid(format!("delta {delta} is not finite")));
        }
        if !spec.allow_unstable && delta != 0.0 && !spec.stable.contains(delta) {
            return Err(invalid(format!(
                "delta {delta} leaves the stable interval ({:.6}, {:.6}); set allow_unstable = true to permit it",
                spec.stable.low, spec.stable.high
            )));
        }
        Ok(())
    }

    /// A simulated plant for this configuration, with its fault schedule.
    ///
    /// # Errors
    /// [`PlantError`] for bad noise or schedule.
    pub fn plant(&self, seed: u64) -> Result<Plant, PlantError> {
        self.unscheduled_plant(seed)?.with_schedule(&self.schedule)
    }

    /// A simulated plant for this configuration without its schedule: healthy until a
    /// fault is set ([`Plant::set_fault`]), as the calibrations simulate it.
    ///
    /// # Errors
    /// [`PlantError`] for bad noise.
    pub fn unscheduled_plant(&self, seed: u64) -> Result<Plant, PlantError> {
        Plant::new(
            self.model.clone(),
            self.faults.iter().map(|f| f.direction.clone()).collect(),
            self.excitation.clone(),
            self.noise,
            seed,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_builders_validate_again() {
        let paper = Config::paper();
        let fault = |delta: f64| ScheduledFault {
            fault: "a_row1".into(),
            start: 5,
            end: Some(10),
            delta,
        };
        let ok = paper.clone().with_schedule(vec![fault(0.2)]).unwrap();
        assert_eq!(ok.schedule().len(), 1);
        let e = paper.clone().with_schedule(vec![fault(0.6)]).unwrap_err();
        assert!(e.to_string().contains("stable interval"), "{e}");
        let wrong_plant = IdentSettings::new(2, 1, 4, 16, Order::Fixed(2));
        let e = paper.clone().with_ident(wrong_plant).unwrap_err();
        assert!(e.to_string().contains("the plant has 1 and 1"), "{e}");
        let too_high = IdentSettings {
            order: Order::Fixed(9),
            ..paper.ident().clone()
        };
        assert!(paper.clone().with_ident(too_high).is_err());
        let e = paper
            .clone()
            .with_training(Training {
                margin: 0.2,
                ..paper.training().clone()
            })
            .unwrap_err();
        assert!(e.to_string().contains("training.margin"), "{e}");
        let e = paper
            .clone()
            .with_detection(Detection {
                calibration_windows: 100,
                ..paper.detection().clone()
            })
            .unwrap_err();
        assert!(e.to_string().contains("calibration_windows"), "{e}");
        let fewer = paper
            .with_training(Training {
                points: 40,
                ..Training::default()
            })
            .unwrap();
        assert_eq!(fewer.training().points, 40);
    }

    #[test]
    fn offsets_default_to_zero_and_are_checked() {
        let paper = Config::paper();
        assert_eq!(paper.operating_point().input, vec![0.0]);
        assert_eq!(paper.operating_point().output, vec![0.0]);
        let with = |line: &str| PAPER_TOML.replace("d = [[0.0]]", &format!("d = [[0.0]]\n{line}"));
        let c = Config::from_toml(&with("input_offset = [5.0]\noutput_offset = [-2.5]")).unwrap();
        assert_eq!(c.operating_point().input, vec![5.0]);
        assert_eq!(c.operating_point().output, vec![-2.5]);
        let e = Config::from_toml(&with("output_offset = [1.0, 2.0]")).unwrap_err();
        assert!(e.to_string().contains("plant.output_offset"), "{e}");
        assert!(e.to_string().contains("2 values for 1 channels"), "{e}");
    }
}
