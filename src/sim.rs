//! A simulated plant: the nominal model plus faults along named directions, driven by an
//! excitation, with optional Gaussian process and measurement noise and a scripted
//! fault schedule. Deterministic for a given seed.
//!
//! At step k the plant draws u(k), outputs y(k) = C(k) x(k) + D u(k) + v(k) and moves to
//! x(k+1) = A(k) x(k) + B(k) u(k) + w(k), where (A, B, C)(k) include the faults active at
//! k. An A or B fault starting at k₀ therefore first shows in y(k₀ + 1); a C fault in y(k₀).

use nalgebra::{DMatrix, DVector};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::excitation::{Excitation, ExcitationError, InputGenerator};
use crate::fault::FaultDirection;
use crate::model::StateSpace;

/// Gaussian noise levels (standard deviations); zero means none.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Noise {
    /// Std of w(k), added to every state.
    #[serde(default)]
    pub process_std: f64,
    /// Std of v(k), added to every output.
    #[serde(default)]
    pub measurement_std: f64,
}

/// One scripted fault: δ along `fault` from sample `start` until `end` (exclusive; none =
/// for good).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScheduledFault {
    /// Direction name.
    pub fault: String,
    /// First sample with the fault.
    pub start: u64,
    /// First sample without it again.
    #[serde(default)]
    pub end: Option<u64>,
    /// Magnitude.
    pub delta: f64,
}

/// Why a plant cannot be built or a fault applied.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlantError {
    /// Bad excitation parameters.
    #[error(transparent)]
    Excitation(#[from] ExcitationError),
    /// A fault names a direction the plant does not have.
    #[error("unknown fault direction '{name}' (known: {known})")]
    UnknownDirection {
        /// Requested name.
        name: String,
        /// Configured names, comma separated.
        known: String,
    },
    /// δ is NaN or infinite.
    #[error("fault magnitude {0} is not finite")]
    NonFiniteDelta(f64),
    /// Noise level negative or non-finite.
    #[error("noise std must be finite and >= 0 (got process {process}, measurement {measurement})")]
    Noise {
        /// Process std.
        process: f64,
        /// Measurement std.
        measurement: f64,
    },
    /// A scheduled fault ends before it starts.
    #[error("scheduled fault '{fault}' ends at {end} before it starts at {start}")]
    Schedule {
        /// Direction.
        fault: String,
        /// Start.
        start: u64,
        /// End.
        end: u64,
    },
}

/// A simulated plant.
#[derive(Debug, Clone)]
pub struct Plant {
    nominal: StateSpace,
    directions: Vec<FaultDirection>,
    deltas: Vec<f64>,
    current: StateSpace,
    x: DVector<f64>,
    scratch: DVector<f64>,
    input: InputGenerator,
    noise: Noise,
    noise_rng: ChaCha8Rng,
    schedule: Vec<(usize, ScheduledFault)>,
    k: u64,
}

impl Plant {
    /// A plant at x(0) = 0 with no fault active.
    ///
    /// # Errors
    /// [`PlantError::Excitation`] or [`PlantError::Noise`].
    pub fn new(
        nominal: StateSpace,
        directions: Vec<FaultDirection>,
        excitation: Excitation,
        noise: Noise,
        seed: u64,
    ) -> Result<Self, PlantError> {
        let ok = |s: f64| s.is_finite() && s >= 0.0;
        if !ok(noise.process_std) || !ok(noise.measurement_std) {
            return Err(PlantError::Noise {
                process: noise.process_std,
                measurement: noise.measurement_std,
            });
        }
        let input = InputGenerator::new(excitation, nominal.n_inputs(), seed)?;
        let n = nominal.n_states();
        Ok(Self {
            current: nominal.clone(),
            deltas: vec![0.0; directions.len()],
            directions,
            nominal,
            x: DVector::zeros(n),
            scratch: DVector::zeros(n),
            input,
            noise,
            // A separate stream, so that adding noise does not change the input.
            noise_rng: ChaCha8Rng::seed_from_u64(seed ^ 0x6e6f_6973_655f_7631),
            schedule: Vec::new(),
            k: 0,
        })
    }

    /// Script faults; each entry sets its δ at `start` and clears it at `end`.
    ///
    /// # Errors
    /// [`PlantError::UnknownDirection`], [`PlantError::NonFiniteDelta`], [`PlantError::Schedule`].
    pub fn with_schedule(mut self, schedule: &[ScheduledFault]) -> Result<Self, PlantError> {
        for entry in schedule {
            let idx = self.direction_index(&entry.fault)?;
            if !entry.delta.is_finite() {
                return Err(PlantError::NonFiniteDelta(entry.delta));
            }
            if let Some(end) = entry.end.filter(|&e| e < entry.start) {
                return Err(PlantError::Schedule {
                    fault: entry.fault.clone(),
                    start: entry.start,
                    end,
                });
            }
            self.schedule.push((idx, entry.clone()));
        }
        Ok(self)
    }

    /// Index of a direction by name.
    ///
    /// # Errors
    /// [`PlantError::UnknownDirection`].
    pub fn direction_index(&self, name: &str) -> Result<usize, PlantError> {
        self.directions
            .iter()
            .position(|d| d.name == name)
            .ok_or_else(|| PlantError::UnknownDirection {
                name: name.to_string(),
                known: self
                    .directions
                    .iter()
                    .map(|d| d.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", "),
            })
    }

    /// Set δ along a direction from the next sample on.
    ///
    /// # Errors
    /// [`PlantError::UnknownDirection`], [`PlantError::NonFiniteDelta`].
    pub fn set_fault(&mut self, name: &str, delta: f64) -> Result<(), PlantError> {
        let idx = self.direction_index(name)?;
        if !delta.is_finite() {
            return Err(PlantError::NonFiniteDelta(delta));
        }
        self.set_delta(idx, delta);
        Ok(())
    }

    fn set_delta(&mut self, idx: usize, delta: f64) {
        if self.deltas[idx] == delta {
            return;
        }
        self.deltas[idx] = delta;
        let mut model = self.nominal.clone();
        for (dir, &d) in self.directions.iter().zip(&self.deltas) {
            if d != 0.0 {
                model = dir.apply(&model, d);
            }
        }
        self.current = model;
    }

    /// The next sample index k.
    pub fn k(&self) -> u64 {
        self.k
    }

    /// δ per direction (in configuration order) currently active.
    pub fn deltas(&self) -> &[f64] {
        &self.deltas
    }

    /// The fault directions.
    pub fn directions(&self) -> &[FaultDirection] {
        &self.directions
    }

    /// The model in force now (nominal plus active faults).
    pub fn current(&self) -> &StateSpace {
        &self.current
    }

    /// The nominal model.
    pub fn nominal(&self) -> &StateSpace {
        &self.nominal
    }

    /// Produce sample k into `u` (m) and `y` (l); returns k.
    pub fn step(&mut self, u: &mut [f64], y: &mut [f64]) -> u64 {
        let k = self.k;
        for e in 0..self.schedule.len() {
            let (idx, ref entry) = self.schedule[e];
            if entry.start == k {
                let delta = entry.delta;
                self.set_delta(idx, delta);
            } else if entry.end == Some(k) {
                self.set_delta(idx, 0.0);
            }
        }
        self.input.next_into(u);
        self.current.step(&mut self.x, u, y, &mut self.scratch);
        if self.noise.measurement_std > 0.0 {
            for v in y.iter_mut() {
                let z: f64 = self.noise_rng.sample(StandardNormal);
                *v += self.noise.measurement_std * z;
            }
        }
        if self.noise.process_std > 0.0 {
            for v in self.x.iter_mut() {
                let z: f64 = self.noise_rng.sample(StandardNormal);
                *v += self.noise.process_std * z;
            }
        }
        self.k += 1;
        k
    }

    /// Run `samples` steps; returns row-major rows of m inputs then l outputs.
    pub fn run(&mut self, samples: usize) -> Vec<f64> {
        let (m, l) = (self.nominal.n_inputs(), self.nominal.n_outputs());
        let mut out = vec![0.0; samples * (m + l)];
        for row in out.chunks_exact_mut(m + l) {
            let (u, y) = row.split_at_mut(m);
            self.step(u, y);
        }
        out
    }
}

/// Convenience: the nominal paper model (eq. 17).
pub fn paper_model() -> StateSpace {
    StateSpace::new(
        DMatrix::from_row_slice(2, 2, &[-0.2, 0.3, 1.0, 0.0]),
        DMatrix::from_row_slice(2, 1, &[1.0, 0.0]),
        DMatrix::from_row_slice(1, 2, &[1.0, -1.0]),
        DMatrix::zeros(1, 1),
    )
    .expect("the paper model is well formed")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fault::FaultDirection;

    fn plant(seed: u64, noise: f64) -> Plant {
        let model = paper_model();
        let dir = FaultDirection::a_row1(&model).unwrap();
        Plant::new(
            model,
            vec![dir],
            Excitation::Uniform {
                low: 0.0,
                high: 1.0,
            },
            Noise {
                process_std: noise,
                measurement_std: noise,
            },
            seed,
        )
        .unwrap()
    }

    #[test]
    fn same_seed_same_data_other_seed_other_data() {
        assert_eq!(plant(3, 0.1).run(50), plant(3, 0.1).run(50));
        assert_ne!(plant(3, 0.1).run(50), plant(4, 0.1).run(50));
        // Noise draws from its own stream: the inputs do not change with the noise level.
        let (a, b) = (plant(3, 0.0).run(50), plant(3, 0.1).run(50));
        for (ra, rb) in a.chunks(2).zip(b.chunks(2)) {
            assert_eq!(ra[0], rb[0]);
        }
    }

    #[test]
    fn schedule_sets_and_clears_faults() {
        let schedule = [ScheduledFault {
            fault: "a_row1".into(),
            start: 5,
            end: Some(8),
            delta: 0.2,
        }];
        let mut p = plant(1, 0.0).with_schedule(&schedule).unwrap();
        let (mut u, mut y) = ([0.0], [0.0]);
        let mut seen = Vec::new();
        for _ in 0..10 {
            p.step(&mut u, &mut y);
            seen.push(p.deltas()[0]);
        }
        assert_eq!(seen, [0.0, 0.0, 0.0, 0.0, 0.0, 0.2, 0.2, 0.2, 0.0, 0.0]);
        let bad = ScheduledFault {
            fault: "nope".into(),
            ..schedule[0].clone()
        };
        assert!(matches!(
            plant(1, 0.0).with_schedule(&[bad]),
            Err(PlantError::UnknownDirection { .. })
        ));
        assert!(matches!(
            plant(1, 0.0).set_fault("a_row1", f64::NAN),
            Err(PlantError::NonFiniteDelta(_))
        ));
    }
}
