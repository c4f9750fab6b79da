//! Validation: the raw file ([`super::raw`]) into a [`Config`], and the checks every
//! configuration passes again after a `with_*` change ([`Config::validated`]). Each
//! refusal names the key and what is wrong ([`ConfigError::Invalid`]).

use crate::message::names;
use crate::numeric::fault::{FaultDirection, Interval};
use crate::numeric::ident::{IdentSettings, Order, TrackingSettings};
use crate::numeric::model::{StateSpace, matrix_from_rows};

use super::raw::{RawConfig, RawFault, RawIdent, RawOrder};
use super::{
    Config, ConfigError, Detection, FaultSpec, MIN_CALIBRATION_SAMPLES, OperatingPoint, Training,
};

/// How far out the stable-interval search looks, in units of δ.
const STABLE_SEARCH_LIMIT: f64 = 100.0;

/// The configuration a parsed file describes, validated.
///
/// # Errors
/// [`ConfigError`] naming the key and what is wrong.
pub(super) fn build(raw: RawConfig) -> Result<Config, ConfigError> {
    if !(raw.training.margin >= 0.0 && raw.training.margin < 0.5) {
        return Err(ConfigError::invalid(
            "training.margin",
            format!("{} must lie in [0, 0.5)", raw.training.margin),
        ));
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
    // The rule of the key space, as `plant --name` and the service apply it.
    names::check_name(&p.name)
        .map_err(|e| ConfigError::invalid("plant.name", format!("plant {e}")))?;
    let faults = fault_specs(raw.fault, &model, &raw.training)?;
    let markov = raw.identification.markov;
    let ident = ident_settings(raw.identification, &model)?;
    raw.excitation.validate(model.n_inputs())?;
    Config {
        name: p.name,
        model,
        operating_point,
        faults,
        ident,
        markov,
        excitation: raw.excitation,
        noise: raw.noise,
        seed: raw.seed,
        schedule: raw.schedule,
        training: raw.training,
        detection: raw.detection,
    }
    .validated()
}

/// `[plant] input_offset` or `output_offset`: `len` finite values (zeros when absent).
fn offset(key: &str, given: Option<Vec<f64>>, len: usize) -> Result<Vec<f64>, ConfigError> {
    let v = given.unwrap_or_else(|| vec![0.0; len]);
    let key = format!("plant.{key}");
    if v.len() != len {
        return Err(ConfigError::invalid(
            key,
            format!("{} values for {len} channels", v.len()),
        ));
    }
    if let Some(x) = v.iter().find(|x| !x.is_finite()) {
        return Err(ConfigError::invalid(key, format!("{x} is not finite")));
    }
    Ok(v)
}

/// The `[[fault]]` directions, each with its stable interval and range; a name given
/// twice is refused.
fn fault_specs(
    raw: Vec<RawFault>,
    model: &StateSpace,
    training: &Training,
) -> Result<Vec<FaultSpec>, ConfigError> {
    let mut faults: Vec<FaultSpec> = Vec::new();
    for f in raw {
        if faults.iter().any(|g| g.direction.name == f.name) {
            return Err(ConfigError::invalid(
                format!("fault.{}", f.name),
                "defined twice",
            ));
        }
        let e = matrix_from_rows(&format!("fault {} e", f.name), &f.e)?;
        let key = format!("fault.{}.interval", f.name);
        let direction = FaultDirection::new(f.name, f.target, e, model)?;
        let stable = direction.stable_interval(model, STABLE_SEARCH_LIMIT)?;
        let range = fault_range(&key, stable, f.interval, f.allow_unstable, training)?;
        faults.push(FaultSpec {
            direction,
            allow_unstable: f.allow_unstable,
            stable,
            range,
        });
    }
    Ok(faults)
}

/// `[identification]` into the identification settings of this plant (checked in full
/// by [`Config::validated`]).
fn ident_settings(id: RawIdent, model: &StateSpace) -> Result<IdentSettings, ConfigError> {
    let order = match id.order {
        RawOrder::Number(n) => Order::Fixed(n),
        RawOrder::Text(t) if t == "auto" => Order::Auto {
            max: id.max_order.unwrap_or(usize::MAX),
        },
        RawOrder::Text(t) => {
            return Err(ConfigError::invalid(
                "identification.order",
                format!("'{t}': give a positive integer or \"auto\""),
            ));
        }
    };
    if id.markov == 0 {
        return Err(ConfigError::invalid(
            "identification.markov",
            "K must be at least 1",
        ));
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
    ident.method = id.method;
    ident.path = id.path;
    ident.tracking = TrackingSettings {
        max_steps: id.tracking.max_steps,
        relative_tolerance: id.tracking.relative_tolerance,
        absolute_tolerance: id.tracking.absolute_tolerance,
        ill_separated: id.tracking.ill_separated,
        guard_rate: id.tracking.guard_rate,
        slow_windows: id.tracking.slow_windows,
        augmented: id.tracking.augmented,
        refresh_interval: id.tracking.refresh_interval,
    };
    Ok(ident)
}

/// The training/fitting range of one direction (see [`FaultSpec::range`]).
fn fault_range(
    key: &str,
    stable: Interval,
    interval: Option<[f64; 2]>,
    allow_unstable: bool,
    training: &Training,
) -> Result<(f64, f64), ConfigError> {
    let invalid = |message: String| ConfigError::invalid(key, message);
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

/// `[training]`: sweep size, noise and network settings.
fn validate_training(training: &Training) -> Result<(), ConfigError> {
    if training.points < 3 {
        return Err(ConfigError::invalid(
            "training.points",
            format!("{} < 3", training.points),
        ));
    }
    if !(training.measurement_std >= 0.0 && training.measurement_std.is_finite()) {
        return Err(ConfigError::invalid(
            "training.measurement_std",
            format!("{} must be finite and >= 0", training.measurement_std),
        ));
    }
    if let Some(bad) = training
        .output_std
        .iter()
        .find(|s| !(**s >= 0.0 && s.is_finite()))
    {
        return Err(ConfigError::invalid(
            "training.output_std",
            format!("{bad} must be finite and >= 0"),
        ));
    }
    training
        .network
        .validate()
        .map_err(|e| ConfigError::invalid("training.network", e.to_string()))
}

/// `[detection]`: targets in range, and enough calibration data for them.
fn validate_detection(detection: &Detection) -> Result<(), ConfigError> {
    let invalid = |key: &str, message: String| Err(ConfigError::invalid(key, message));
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
    /// The checks every configuration passes, after parsing or after a `with_*` change.
    pub(super) fn validated(mut self) -> Result<Self, ConfigError> {
        if self.ident.n_inputs != self.model.n_inputs()
            || self.ident.n_outputs != self.model.n_outputs()
        {
            return Err(ConfigError::invalid(
                "identification",
                format!(
                    "settings for {} inputs and {} outputs, the plant has {} and {}",
                    self.ident.n_inputs,
                    self.ident.n_outputs,
                    self.model.n_inputs(),
                    self.model.n_outputs()
                ),
            ));
        }
        self.ident.validate()?;
        validate_training(&self.training)?;
        let outputs = self.model.n_outputs();
        if !self.training.output_std.is_empty() && self.training.output_std.len() != outputs {
            return Err(ConfigError::invalid(
                "training.output_std",
                format!(
                    "{} entries for {outputs} outputs (give one per output, or none)",
                    self.training.output_std.len()
                ),
            ));
        }
        validate_detection(&self.detection)?;
        for s in &self.schedule {
            self.check_delta(&s.fault, s.delta)?;
        }
        // Builds the plant once to check noise and schedule.
        self.plant(self.seed)?;
        Ok(self)
    }
}
