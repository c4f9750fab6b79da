//! A recorded plant: the samples of a data file played back as a plant
//! (`markov-fdi plant --data FILE`), with synthetic faults applied on the way out.
//!
//! The record holds the plant's own units, operating point included; the config's
//! `[plant] input_offset`/`output_offset` say what that point is (what `commission`
//! removed). Every fault direction of the config is defined on the deviations from it
//! (the nominal model's A, B, C), and so are the synthetic faults:
//!
//! - **sensor gain** on output c (target C, E = row c of the nominal C, as `commission`
//!   writes `sensor_yc` and the SISO `gain`): the deviation of output c is scaled,
//!   y_c ← o_c + (1 + δ)(y_c − o_c). Exact: a real sensor whose gain changes about the
//!   operating point reads exactly that, and every h_k (k ≥ 1) of output c is scaled by
//!   1 + δ as the direction says. (A gain about zero would add the step δ·o_c, which no
//!   LTI direction around the operating point describes.)
//! - **any B direction** (an actuator gain on input c: E = column c of B): the record
//!   cannot replay the plant with another input matrix, so the fault's share is
//!   re-simulated through the nominal model and added: x_f(k+1) = A x_f(k) + δ(k) E
//!   (u(k) − u₀), y(k) ← y(k) + C x_f(k), with x_f = 0 until the first fault. Exact for
//!   a plant that is its model (linearity); for a real plant the share carries the
//!   model's error on top of the fault, a documented approximation. A fault set at k
//!   first shows in y(k + 1), as in the simulated plant.
//! - **A directions and other C directions** need the plant's state, which a record does
//!   not have: commands and schedule entries along them are refused with that reason.
//!
//! With both kinds active the sensor scales the output the actuator fault changed. The
//! published inputs are the recorded ones (an actuator gain changes what the plant
//! receives, not the command).
//!
//! **Looping.** Row r of pass p is published as sample k = p·(N + 1) + r for a record of
//! N rows: one index is skipped at each wrap. The data jump there (the last row and the
//! first are not one LTI record), and a diagnoser resets its window on a gap in k rather
//! than mixing them; the plant's history restarts too (it keeps consecutive samples).
//! The re-simulated fault share restarts from rest with each pass, as the record does
//! from its own (unknown) first state.
//!
//! Per sample: a copy of one row, two n×n and n×m products when a B direction exists;
//! nothing is allocated after [`RecordedPlant::new`].

use std::sync::Arc;

use nalgebra::{DMatrix, DVector};

use crate::config::Config;
use crate::numeric::fault::{FaultDirection, FaultTarget};
use crate::numeric::model::StateSpace;
use crate::numeric::sim::ScheduledFault;
use crate::numeric::window::Samples;
use crate::offline::data::IoData;

/// Relative tolerance of "E is row c of C" (the config stores E with 17 digits).
const ROW_TOLERANCE: f64 = 1e-9;

/// How a direction acts on a recorded plant.
#[derive(Debug, Clone, PartialEq)]
pub enum Application {
    /// y_c scaled about the operating point (exact).
    SensorGain {
        /// 0-based output.
        output: usize,
    },
    /// The model's response to δ·E·(u − u₀) added (an approximation, module doc).
    ModelShare,
    /// Not applicable to a record, with the reason.
    Refused(String),
}

/// Why a recorded plant cannot be built or a fault applied.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RecordedError {
    /// The record does not fit the config.
    #[error(
        "the record has {got_inputs} inputs and {got_outputs} outputs, the config's plant {inputs} and {outputs}"
    )]
    Shape {
        /// m of the record.
        got_inputs: usize,
        /// l of the record.
        got_outputs: usize,
        /// m of the config.
        inputs: usize,
        /// l of the config.
        outputs: usize,
    },
    /// An empty record.
    #[error("the record holds no samples")]
    Empty,
    /// A direction the record cannot apply.
    #[error("direction '{name}' cannot be applied to a recorded plant: {reason}")]
    Refused {
        /// Direction.
        name: String,
        /// Why.
        reason: String,
    },
    /// An unknown direction.
    #[error("unknown direction '{name}' (known: {known})")]
    Unknown {
        /// Requested.
        name: String,
        /// Configured names, comma separated.
        known: String,
    },
    /// δ is not finite.
    #[error("fault magnitude {0} is not finite")]
    NonFinite(f64),
}

/// How `dir` acts on a record of `model`'s plant.
pub fn application(dir: &FaultDirection, model: &StateSpace) -> Application {
    match dir.target {
        FaultTarget::B => Application::ModelShare,
        FaultTarget::C => {
            let c = model.c();
            let rows: Vec<usize> = (0..dir.e.nrows())
                .filter(|&r| dir.e.row(r).iter().any(|v| *v != 0.0))
                .collect();
            if let [r] = rows[..] {
                let scale = c.row(r).amax().max(f64::MIN_POSITIVE);
                if (dir.e.row(r) - c.row(r)).amax() <= ROW_TOLERANCE * scale {
                    return Application::SensorGain { output: r };
                }
            }
            Application::Refused(
                "a C direction other than a sensor gain (E = one row of the nominal C) \
                 needs the plant's state, which a record does not have"
                    .into(),
            )
        }
        FaultTarget::A => Application::Refused(
            "an A direction changes the plant's dynamics, which a record of the healthy plant \
             cannot replay (its state is unknown); use a sensor or actuator direction, or a \
             simulated plant"
                .into(),
        ),
    }
}

/// A recorded file played back as a plant (module doc).
#[derive(Debug, Clone)]
pub struct RecordedPlant {
    data: Arc<IoData>,
    looping: bool,
    /// Next row.
    row: usize,
    /// Passes completed.
    pass: u64,
    /// Next k.
    k: u64,
    a: DMatrix<f64>,
    c: DMatrix<f64>,
    input_offset: Vec<f64>,
    output_offset: Vec<f64>,
    directions: Vec<FaultDirection>,
    applications: Vec<Application>,
    deltas: Vec<f64>,
    schedule: Vec<(usize, ScheduledFault)>,
    /// Whether any direction is re-simulated (the share is computed only then).
    shares: bool,
    x: DVector<f64>,
    x_next: DVector<f64>,
    du: DVector<f64>,
    y_share: DVector<f64>,
}

impl RecordedPlant {
    /// Play `data` (raw, in the plant's units) as the plant of `config`, once or
    /// `looping`, with the config's fault schedule.
    ///
    /// # Errors
    /// [`RecordedError`] for a record that does not fit, or a schedule entry along a
    /// direction the record cannot apply.
    pub fn new(config: &Config, data: Arc<IoData>, looping: bool) -> Result<Self, RecordedError> {
        let model = config.model();
        let (n, m, l) = (model.n_states(), model.n_inputs(), model.n_outputs());
        if data.n_inputs() != m || data.n_outputs() != l {
            return Err(RecordedError::Shape {
                got_inputs: data.n_inputs(),
                got_outputs: data.n_outputs(),
                inputs: m,
                outputs: l,
            });
        }
        if data.is_empty() {
            return Err(RecordedError::Empty);
        }
        let directions: Vec<FaultDirection> = config
            .faults()
            .iter()
            .map(|f| f.direction.clone())
            .collect();
        let applications: Vec<Application> =
            directions.iter().map(|d| application(d, model)).collect();
        let mut plant = Self {
            data,
            looping,
            row: 0,
            pass: 0,
            k: 0,
            a: model.a().clone(),
            c: model.c().clone(),
            input_offset: config.operating_point().input.clone(),
            output_offset: config.operating_point().output.clone(),
            shares: applications.contains(&Application::ModelShare),
            deltas: vec![0.0; directions.len()],
            directions,
            applications,
            schedule: Vec::new(),
            x: DVector::zeros(n),
            x_next: DVector::zeros(n),
            du: DVector::zeros(m),
            y_share: DVector::zeros(l),
        };
        for entry in config.schedule() {
            let idx = plant.direction_index(&entry.fault)?;
            plant.applicable(idx)?;
            plant.schedule.push((idx, entry.clone()));
        }
        Ok(plant)
    }

    /// Index of a direction by name.
    ///
    /// # Errors
    /// [`RecordedError::Unknown`].
    pub fn direction_index(&self, name: &str) -> Result<usize, RecordedError> {
        crate::numeric::fault::find_direction(&self.directions, name).map_err(|known| {
            RecordedError::Unknown {
                name: name.to_string(),
                known,
            }
        })
    }

    fn applicable(&self, idx: usize) -> Result<(), RecordedError> {
        match &self.applications[idx] {
            Application::Refused(reason) => Err(RecordedError::Refused {
                name: self.directions[idx].name.clone(),
                reason: reason.clone(),
            }),
            _ => Ok(()),
        }
    }

    /// Set δ along a direction from the next sample on (0 always succeeds).
    ///
    /// # Errors
    /// [`RecordedError::Unknown`], [`RecordedError::NonFinite`], or
    /// [`RecordedError::Refused`] for a direction the record cannot apply; the plant is
    /// then unchanged.
    pub fn set_fault(&mut self, name: &str, delta: f64) -> Result<(), RecordedError> {
        let idx = self.direction_index(name)?;
        if !delta.is_finite() {
            return Err(RecordedError::NonFinite(delta));
        }
        if delta != 0.0 {
            self.applicable(idx)?;
        }
        self.deltas[idx] = delta;
        Ok(())
    }

    /// The fault directions (the config's).
    pub fn directions(&self) -> &[FaultDirection] {
        &self.directions
    }

    /// How each direction acts (in the config's order).
    pub fn applications(&self) -> &[Application] {
        &self.applications
    }

    /// δ per direction in force.
    pub fn deltas(&self) -> &[f64] {
        &self.deltas
    }

    /// The next sample index.
    pub fn k(&self) -> u64 {
        self.k
    }

    /// Passes through the record completed (wraps, when looping).
    pub fn passes(&self) -> u64 {
        self.pass
    }

    /// Rows of the record.
    pub fn rows(&self) -> usize {
        self.data.len()
    }

    /// Whether a once-through record has been published to its end.
    pub fn finished(&self) -> bool {
        !self.looping && self.row == self.data.len()
    }

    /// Produce the next sample into `u` (m) and `y` (l), in the plant's units; its k, or
    /// `None` at the end of a record played once.
    pub fn step(&mut self, u: &mut [f64], y: &mut [f64]) -> Option<u64> {
        if self.row == self.data.len() {
            if !self.looping {
                return None;
            }
            self.row = 0;
            self.pass += 1;
            self.k += 1; // the skipped index: a gap in k at the wrap (module doc)
            self.x.fill(0.0);
        }
        let k = self.k;
        for (idx, entry) in &self.schedule {
            if entry.start == k {
                self.deltas[*idx] = entry.delta;
            } else if entry.end == Some(k) {
                self.deltas[*idx] = 0.0;
            }
        }
        let m = u.len();
        let sample = self.data.sample(self.row);
        u.copy_from_slice(&sample[..m]);
        y.copy_from_slice(&sample[m..]);
        if self.shares {
            // y(k) gets C x_f(k); x_f(k+1) = A x_f(k) + Σ δ_d E_d (u(k) − u₀).
            self.y_share.gemv(1.0, &self.c, &self.x, 0.0);
            for (d, (v, o)) in self.du.iter_mut().zip(u.iter().zip(&self.input_offset)) {
                *d = v - o;
            }
            self.x_next.gemv(1.0, &self.a, &self.x, 0.0);
            for ((dir, app), &delta) in self
                .directions
                .iter()
                .zip(&self.applications)
                .zip(&self.deltas)
            {
                if delta != 0.0 && *app == Application::ModelShare {
                    self.x_next.gemv(delta, &dir.e, &self.du, 1.0);
                }
            }
            std::mem::swap(&mut self.x, &mut self.x_next);
            for (v, s) in y.iter_mut().zip(self.y_share.iter()) {
                *v += s;
            }
        }
        for (app, &delta) in self.applications.iter().zip(&self.deltas) {
            if let (Application::SensorGain { output }, true) = (app, delta != 0.0) {
                let o = *output;
                y[o] += delta * (y[o] - self.output_offset[o]);
            }
        }
        self.row += 1;
        self.k += 1;
        Some(k)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 2-input, 1-output plant around an operating point, and its commissioned-style
    /// directions (actuator gains, a sensor gain) plus an A direction.
    fn config() -> Config {
        let text = r#"
seed = 0
[plant]
a = [[0.5, 0.2], [0.0, 0.3]]
b = [[1.0, 0.0], [0.5, 1.0]]
c = [[1.0, -1.0]]
d = [[0.0, 0.0]]
input_offset = [2.0, -1.0]
output_offset = [10.0]
[[fault]]
name = "actuator_u2"
target = "b"
e = [[0.0, 0.0], [0.0, 1.0]]
interval = [-0.5, 0.5]
[[fault]]
name = "sensor_y1"
target = "c"
e = [[1.0, -1.0]]
interval = [-0.5, 0.5]
[[fault]]
name = "a11"
target = "a"
e = [[1.0, 0.0], [0.0, 0.0]]
interval = [-0.1, 0.1]
[identification]
block_rows = 4
columns = 40
order = 2
[excitation]
kind = "uniform"
low = 0.0
high = 1.0
"#;
        Config::from_toml(text).unwrap()
    }

    /// Rows of the config's model simulated from rest with inputs `u` (deviations),
    /// published with the operating point.
    fn record(model: &StateSpace, u: &[Vec<f64>]) -> IoData {
        let y = model.simulate(&DVector::zeros(model.n_states()), u);
        let values = u
            .iter()
            .zip(&y)
            .flat_map(|(u, y)| [u[0] + 2.0, u[1] - 1.0, y[0] + 10.0])
            .collect();
        IoData::from_values(2, 1, values).unwrap()
    }

    fn inputs(len: usize) -> Vec<Vec<f64>> {
        (0..len)
            .map(|t| vec![(t as f64 * 0.7).sin(), (t as f64 * 1.3).cos()])
            .collect()
    }

    fn play(plant: &mut RecordedPlant, len: usize) -> Vec<(u64, f64)> {
        let (mut u, mut y) = ([0.0; 2], [0.0; 1]);
        (0..len)
            .map_while(|_| plant.step(&mut u, &mut y).map(|k| (k, y[0])))
            .collect()
    }

    #[test]
    fn healthy_playback_is_the_record_and_the_wrap_skips_one_index() {
        let cfg = config();
        let data = Arc::new(record(cfg.model(), &inputs(5)));
        let mut once = RecordedPlant::new(&cfg, data.clone(), false).unwrap();
        let out = play(&mut once, 10);
        assert_eq!(out.len(), 5, "stops at the end");
        assert!(once.finished());
        for (t, (k, y)) in out.iter().enumerate() {
            assert_eq!((*k, *y), (t as u64, data.sample(t)[2]), "bit for bit");
        }
        let mut looped = RecordedPlant::new(&cfg, data.clone(), true).unwrap();
        let ks: Vec<u64> = play(&mut looped, 12).iter().map(|s| s.0).collect();
        assert_eq!(ks, [0, 1, 2, 3, 4, 6, 7, 8, 9, 10, 12, 13]);
        assert_eq!(looped.passes(), 2);
    }

    #[test]
    fn faults_match_the_faulty_model_and_an_a_direction_is_refused() {
        let cfg = config();
        let u = inputs(60);
        let data = Arc::new(record(cfg.model(), &u));
        // The actuator gain from k = 20 and the sensor gain from k = 40, against the
        // faulty models simulated through the switch (a record of the model itself:
        // the re-simulated share is then exact).
        let mut plant = RecordedPlant::new(&cfg, data, false).unwrap();
        let out = play(&mut plant, 20);
        plant.set_fault("actuator_u2", 0.3).unwrap();
        let mut out2 = play(&mut plant, 20);
        plant.set_fault("sensor_y1", -0.2).unwrap();
        out2.extend(play(&mut plant, 20));
        let nominal = cfg.model();
        let act = cfg.faults()[0].direction.apply(nominal, 0.3).unwrap();
        let both = cfg.faults()[1].direction.apply(&act, -0.2).unwrap();
        let mut x = DVector::zeros(2);
        let mut scratch = DVector::zeros(2);
        let mut want = Vec::new();
        for (t, ut) in u.iter().enumerate() {
            let model = match t {
                0..20 => nominal,
                20..40 => &act,
                _ => &both,
            };
            let mut y = [0.0];
            model.step(&mut x, ut, &mut y, &mut scratch);
            want.push(y[0] + 10.0);
        }
        for (t, (_, y)) in out.iter().chain(&out2).enumerate() {
            // Rounding of the two summed simulations.
            assert!((y - want[t]).abs() < 1e-12, "t {t}: {y} vs {}", want[t]);
        }
        let e = plant.set_fault("a11", 0.05).unwrap_err();
        assert!(
            e.to_string().contains("changes the plant's dynamics"),
            "{e}"
        );
        assert_eq!(plant.deltas(), &[0.3, -0.2, 0.0], "unchanged");
        plant.set_fault("a11", 0.0).unwrap();
        assert!(plant.set_fault("nope", 0.1).is_err());
        assert!(plant.set_fault("sensor_y1", f64::NAN).is_err());
    }

    #[test]
    fn a_schedule_along_an_a_direction_is_refused_at_the_start() {
        let cfg = config()
            .with_schedule(vec![ScheduledFault {
                fault: "a11".into(),
                start: 3,
                end: None,
                delta: 0.05,
            }])
            .unwrap();
        let data = Arc::new(record(cfg.model(), &inputs(5)));
        let e = RecordedPlant::new(&cfg, data, false).unwrap_err();
        assert!(matches!(e, RecordedError::Refused { .. }), "{e}");
    }

    #[test]
    fn a_record_of_another_shape_is_refused() {
        let cfg = config();
        let data = Arc::new(IoData::from_values(1, 1, vec![1.0, 2.0]).unwrap());
        let e = RecordedPlant::new(&cfg, data, false).unwrap_err();
        assert!(
            e.to_string()
                .contains("1 inputs and 1 outputs, the config's plant 2 and 1"),
            "{e}"
        );
    }
}
