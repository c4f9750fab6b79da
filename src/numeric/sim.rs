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

use crate::numeric::error::ModelError;
use crate::numeric::excitation::{Excitation, ExcitationError, InputGenerator};
use crate::numeric::fault::FaultDirection;
use crate::numeric::model::StateSpace;

/// The paper's nominal model (eq. 17), owned by [`crate::numeric::model`] so that the tests of the
/// lower modules need not import `sim`; re-exported here where plants are built.
pub use crate::numeric::model::paper_model;

/// A random stable system of order n with m inputs and l outputs (seeded): A
/// block-diagonal of damped rotations and real poles of modulus in [0.3, 0.85), B and C
/// uniform in [−1, 1), D = 0. The MIMO systems of the benches, the NumPy comparison's
/// sizes and the equivalence example.
pub fn random_stable_model(n: usize, m: usize, l: usize, seed: u64) -> StateSpace {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut a = DMatrix::zeros(n, n);
    let mut k = 0;
    while k < n {
        let radius = rng.random_range(0.3..0.85);
        if k + 1 < n {
            let angle: f64 = rng.random_range(0.2..2.8);
            a[(k, k)] = radius * angle.cos();
            a[(k, k + 1)] = radius * angle.sin();
            a[(k + 1, k)] = -radius * angle.sin();
            a[(k + 1, k + 1)] = radius * angle.cos();
            k += 2;
        } else {
            a[(k, k)] = -radius;
            k += 1;
        }
    }
    let b = DMatrix::from_fn(n, m, |_, _| rng.random_range(-1.0..1.0));
    let c = DMatrix::from_fn(l, n, |_, _| rng.random_range(-1.0..1.0));
    // Invariant: the shapes agree and every entry is finite.
    StateSpace::new(a, b, c, DMatrix::zeros(l, m)).expect("a valid model")
}

/// Gaussian noise levels (standard deviations); zero means none.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Noise {
    /// Std of w(k), added to every state.
    #[serde(default)]
    pub process_std: f64,
    /// Std of v(k), added to every output that has no entry in `output_std`.
    #[serde(default)]
    pub measurement_std: f64,
    /// Std of v(k) per output (empty: `measurement_std` for all). A plant's outputs are
    /// in their own units, so one level for all drowns the small-valued ones.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub output_std: Vec<f64>,
}

impl Noise {
    /// Measurement noise of std `std` on every output, no process noise.
    pub fn measurement(std: f64) -> Self {
        Self {
            process_std: 0.0,
            measurement_std: std,
            output_std: Vec::new(),
        }
    }

    /// Measurement noise of std `std[i]` on output i, no process noise.
    pub fn per_output(std: &[f64]) -> Self {
        Self {
            process_std: 0.0,
            measurement_std: std.iter().copied().fold(0.0, f64::max),
            output_std: std.to_vec(),
        }
    }

    /// The measurement std of output `i`.
    pub fn output(&self, i: usize) -> f64 {
        self.output_std
            .get(i)
            .copied()
            .unwrap_or(self.measurement_std)
    }

    /// The largest measurement std of any output.
    pub fn largest_output(&self) -> f64 {
        self.output_std
            .iter()
            .copied()
            .fold(self.measurement_std, f64::max)
    }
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
    /// `output_std` does not give one std per output.
    #[error("noise.output_std has {got} entries for {want} outputs (give one per output, or none)")]
    OutputNoise {
        /// Entries given.
        got: usize,
        /// Outputs of the model.
        want: usize,
    },
    /// A fault direction does not fit the nominal model, or δ along it (with the other
    /// faults in force then) makes a model that is not finite.
    #[error("fault '{fault}' at delta {delta}: {source}")]
    Fault {
        /// Direction.
        fault: String,
        /// Magnitude.
        delta: f64,
        /// Why the faulty model is not valid.
        source: ModelError,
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
    /// [`PlantError::Excitation`], [`PlantError::Noise`], or [`PlantError::Fault`] when a
    /// direction does not fit the nominal model.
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
        if let Some(&bad) = noise.output_std.iter().find(|&&s| !ok(s)) {
            return Err(PlantError::Noise {
                process: noise.process_std,
                measurement: bad,
            });
        }
        if !noise.output_std.is_empty() && noise.output_std.len() != nominal.n_outputs() {
            return Err(PlantError::OutputNoise {
                got: noise.output_std.len(),
                want: nominal.n_outputs(),
            });
        }
        for dir in &directions {
            dir.apply(&nominal, 0.0)
                .map_err(|source| PlantError::Fault {
                    fault: dir.name.clone(),
                    delta: 0.0,
                    source,
                })?;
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
    /// [`PlantError::UnknownDirection`], [`PlantError::NonFiniteDelta`],
    /// [`PlantError::Schedule`], or [`PlantError::Fault`] when a model the schedule passes
    /// through is not finite.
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
        self.check_ahead(&self.deltas)?;
        Ok(self)
    }

    /// Index of a direction by name.
    ///
    /// # Errors
    /// [`PlantError::UnknownDirection`].
    pub fn direction_index(&self, name: &str) -> Result<usize, PlantError> {
        crate::numeric::fault::find_direction(&self.directions, name).map_err(|known| {
            PlantError::UnknownDirection {
                name: name.to_string(),
                known,
            }
        })
    }

    /// Set δ along a direction from the next sample on.
    ///
    /// # Errors
    /// [`PlantError::UnknownDirection`], [`PlantError::NonFiniteDelta`], or
    /// [`PlantError::Fault`] when δ, with the other faults now in force or later
    /// scheduled, makes a model that is not finite; the plant is then left as it was.
    pub fn set_fault(&mut self, name: &str, delta: f64) -> Result<(), PlantError> {
        let idx = self.direction_index(name)?;
        if !delta.is_finite() {
            return Err(PlantError::NonFiniteDelta(delta));
        }
        if self.deltas[idx] == delta {
            return Ok(());
        }
        let mut deltas = self.deltas.clone();
        deltas[idx] = delta;
        let model = self.model_for(&deltas)?;
        self.check_ahead(&deltas)?;
        self.current = model;
        self.deltas = deltas;
        Ok(())
    }

    /// The nominal model with δ along each direction (in order; zeros skipped).
    fn model_for(&self, deltas: &[f64]) -> Result<StateSpace, PlantError> {
        let mut model = self.nominal.clone();
        for (dir, &delta) in self.directions.iter().zip(deltas) {
            if delta != 0.0 {
                model = dir
                    .apply(&model, delta)
                    .map_err(|source| PlantError::Fault {
                        fault: dir.name.clone(),
                        delta,
                        source,
                    })?;
            }
        }
        Ok(model)
    }

    /// Check every model the schedule will put in force from sample k on, starting from
    /// `deltas` and applying the entries of each sample as [`Plant::step`] does. With
    /// this check in [`Plant::with_schedule`] and [`Plant::set_fault`] (the only other
    /// changes of δ), no scheduled change in `step` can give an invalid model.
    fn check_ahead(&self, deltas: &[f64]) -> Result<(), PlantError> {
        let mut times: Vec<u64> = self
            .schedule
            .iter()
            .flat_map(|(_, e)| std::iter::once(e.start).chain(e.end))
            .filter(|&t| t >= self.k)
            .collect();
        times.sort_unstable();
        times.dedup();
        let mut deltas = deltas.to_vec();
        for t in times {
            for (idx, entry) in &self.schedule {
                if entry.start == t {
                    deltas[*idx] = entry.delta;
                } else if entry.end == Some(t) {
                    deltas[*idx] = 0.0;
                }
            }
            // Only the validity is needed here; the model is rebuilt when the time comes.
            self.model_for(&deltas)?;
        }
        Ok(())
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
        let mut changed = false;
        for (idx, entry) in &self.schedule {
            let delta = if entry.start == k {
                entry.delta
            } else if entry.end == Some(k) {
                0.0
            } else {
                continue;
            };
            changed |= self.deltas[*idx] != delta;
            self.deltas[*idx] = delta;
        }
        if changed {
            // Invariant: `check_ahead` (run by `with_schedule` and `set_fault`, the only
            // other changes of δ) built the models of every later scheduled sample from
            // the δ then in force, this one included, and found them valid.
            self.current = self
                .model_for(&self.deltas)
                .expect("check_ahead validated every scheduled model");
        }
        self.input.next_into(u);
        self.current.step(&mut self.x, u, y, &mut self.scratch);
        if self.noise.largest_output() > 0.0 {
            for (i, v) in y.iter_mut().enumerate() {
                let z: f64 = self.noise_rng.sample(StandardNormal);
                *v += self.noise.output(i) * z;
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

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::DMatrix;

    fn plant(seed: u64, noise: f64) -> Plant {
        let model = paper_model();
        let dir = FaultDirection::a_row1(&model).unwrap();
        Plant::new(
            model,
            vec![dir],
            Excitation::uniform(0.0, 1.0),
            Noise {
                process_std: noise,
                measurement_std: noise,
                output_std: Vec::new(),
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
    fn output_noise_is_per_output_and_checked() {
        let model = crate::numeric::sim::random_stable_model(3, 1, 2, 5);
        let run = |noise: Noise| {
            Plant::new(
                model.clone(),
                Vec::new(),
                Excitation::uniform(0.0, 1.0),
                noise,
                7,
            )
            .map(|mut p| p.run(4000))
        };
        let clean = run(Noise::default()).unwrap();
        let noisy = run(Noise::per_output(&[0.0, 0.5])).unwrap();
        // Sum of squared differences per output (columns u, y1, y2).
        let mut ss = [0.0; 2];
        for (c, n) in clean.chunks(3).zip(noisy.chunks(3)) {
            for i in 0..2 {
                ss[i] += (c[1 + i] - n[1 + i]).powi(2);
            }
        }
        assert_eq!(ss[0], 0.0, "output 1 has no noise");
        let sd = (ss[1] / 4000.0).sqrt();
        assert!((sd - 0.5).abs() < 0.03, "output 2 noise sd {sd}");
        // One std for all outputs draws as before the per-output field existed.
        let one = run(Noise::measurement(0.5)).unwrap();
        let both = run(Noise::per_output(&[0.5, 0.5])).unwrap();
        assert_eq!(one, both);
        let e = run(Noise::per_output(&[0.1])).unwrap_err().to_string();
        assert!(e.contains("1 entries for 2 outputs"), "{e}");
        let e = run(Noise::per_output(&[0.1, f64::NAN])).unwrap_err();
        assert!(matches!(e, PlantError::Noise { .. }), "{e}");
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

    #[test]
    fn faults_that_give_no_valid_model_are_refused() {
        // Two directions on A(0, 0): each alone at f64::MAX is finite, both overflow.
        let model = paper_model();
        let a11 = FaultDirection::new(
            "a11",
            crate::numeric::fault::FaultTarget::A,
            DMatrix::from_row_slice(2, 2, &[1.0, 0.0, 0.0, 0.0]),
            &model,
        )
        .unwrap();
        let dirs = vec![FaultDirection::a_row1(&model).unwrap(), a11];
        let make = || {
            Plant::new(
                model.clone(),
                dirs.clone(),
                Excitation::uniform(0.0, 1.0),
                Noise::default(),
                1,
            )
            .unwrap()
        };
        let mut p = make();
        p.set_fault("a_row1", f64::MAX).unwrap();
        let before = p.current().clone();
        assert!(matches!(
            p.set_fault("a11", f64::MAX),
            Err(PlantError::Fault { ref fault, .. }) if fault == "a11"
        ));
        // Refused: the plant is as it was.
        assert_eq!((p.deltas(), p.current()), (&[f64::MAX, 0.0][..], &before));
        let at = |fault: &str, start, end| ScheduledFault {
            fault: fault.into(),
            start,
            end,
            delta: f64::MAX,
        };
        // A schedule that puts both in force at once.
        assert!(matches!(
            make().with_schedule(&[at("a_row1", 2, None), at("a11", 5, None)]),
            Err(PlantError::Fault { .. })
        ));
        // One that never does is accepted, but a fault set now that would meet a later
        // scheduled one is refused before the schedule gets there.
        let mut p = make()
            .with_schedule(&[at("a_row1", 2, Some(4)), at("a11", 5, None)])
            .unwrap();
        assert!(matches!(
            p.set_fault("a11", f64::MAX),
            Err(PlantError::Fault { .. })
        ));
        let (mut u, mut y) = ([0.0], [0.0]);
        for _ in 0..8 {
            p.step(&mut u, &mut y);
        }
        assert_eq!(p.deltas(), [0.0, f64::MAX]);
        // A direction made for another model is refused at construction.
        let wrong = FaultDirection {
            name: "a3".into(),
            target: crate::numeric::fault::FaultTarget::A,
            e: DMatrix::identity(3, 3),
        };
        let err = Plant::new(
            model.clone(),
            vec![wrong],
            Excitation::uniform(0.0, 1.0),
            Noise::default(),
            1,
        )
        .unwrap_err();
        assert!(matches!(err, PlantError::Fault { .. }), "{err}");
    }
}
