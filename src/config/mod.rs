//! The configuration file (TOML, see `config/paper.toml`): raw serde types, then
//! validation into a [`Config`] the rest of the program can trust. Unknown keys,
//! wrong shapes and non-finite values are rejected with the key path in the message.
//!
//! Rooms: [`raw`] is the serde schema of the file as written, `tables` the public
//! `[training]` and `[detection]` tables, `validate` the checks that make a [`Config`]
//! (on loading and after every `with_*` change); this file holds the validated
//! [`Config`], its accessors and builders.

mod raw;
mod tables;
mod validate;

use crate::numeric::error::{IdentError, ModelError};
use crate::numeric::excitation::{Excitation, ExcitationError};
use crate::numeric::fault::{FaultDirection, Interval};
use crate::numeric::ident::IdentSettings;
use crate::numeric::model::StateSpace;
use crate::numeric::sim::{Noise, Plant, PlantError, ScheduledFault};

pub use tables::{
    ACCUMULATION_COUNTS, ACCUMULATION_WINDOWS, ClearReference, Detection, DetectionRule,
    MIN_CALIBRATION_SAMPLES, Training,
};

/// The default configuration: the paper's benchmark.
pub const PAPER_TOML: &str = include_str!("../../config/paper.toml");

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

impl ConfigError {
    /// [`ConfigError::Invalid`] at `key`.
    fn invalid(key: impl Into<String>, message: impl Into<String>) -> Self {
        ConfigError::Invalid {
            key: key.into(),
            message: message.into(),
        }
    }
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

impl Config {
    /// Parse and validate TOML text.
    ///
    /// # Errors
    /// [`ConfigError`] naming the key and what is wrong.
    pub fn from_toml(text: &str) -> Result<Self, ConfigError> {
        let raw: raw::RawConfig =
            toml::from_str(text).map_err(|e| ConfigError::Parse(e.to_string()))?;
        validate::build(raw)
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
    pub fn noise(&self) -> &Noise {
        &self.noise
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
            return Err(ConfigError::invalid(
                "training.margin",
                "it sets the fault ranges when the file is loaded: change it in the file",
            ));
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
        let invalid = |message: String| ConfigError::invalid(format!("fault {name}"), message);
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
            self.noise.clone(),
            seed,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::numeric::ident::Order;

    /// The error text of a refused change, which must name `want`.
    fn refused(r: Result<Config, ConfigError>, want: &str) {
        let e = r.unwrap_err().to_string();
        assert!(e.contains(want), "want '{want}' in: {e}");
    }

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
        refused(
            paper.clone().with_schedule(vec![fault(0.6)]),
            "stable interval",
        );
        let wrong_plant = IdentSettings::new(2, 1, 4, 16, Order::Fixed(2));
        refused(
            paper.clone().with_ident(wrong_plant),
            "the plant has 1 and 1",
        );
        let too_high = IdentSettings {
            order: Order::Fixed(9),
            ..paper.ident().clone()
        };
        assert!(paper.clone().with_ident(too_high).is_err());
        let margin = Training {
            margin: 0.2,
            ..paper.training().clone()
        };
        refused(paper.clone().with_training(margin), "training.margin");
        let windows = Detection {
            calibration_windows: 100,
            ..paper.detection().clone()
        };
        refused(paper.clone().with_detection(windows), "calibration_windows");
        let fewer = paper
            .with_training(Training {
                points: 40,
                ..Training::default()
            })
            .unwrap();
        assert_eq!(fewer.training().points, 40);
    }

    #[test]
    fn plant_names_follow_the_key_rule() {
        let named =
            |name: &str| PAPER_TOML.replacen("name = \"paper\"", &format!("name = {name:?}"), 1);
        assert_eq!(Config::from_toml(&named("p-1_x")).unwrap().name(), "p-1_x");
        // A space and `@` were accepted here once and refused only when `plant` started.
        for name in ["two words", "x@y", "a/b", ""] {
            let e = Config::from_toml(&named(name)).unwrap_err().to_string();
            let rule = crate::message::names::check_name(name).unwrap_err();
            assert_eq!(e, format!("config plant.name: plant {rule}"), "{name}");
        }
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
