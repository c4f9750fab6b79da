//! Commissioning: from a recorded file of healthy input/output data to a configuration
//! the diagnoser can run (`markov-fdi commission`).
//!
//! The steps, each reported:
//! 1. channel means removed (the operating point, recorded in the config);
//! 2. for n = 1..=max_order, a model identified on the first 1 − holdout of the data with
//!    i = [`block_rows_for_order`] block rows, and its simulation fit (VAF) on the rest;
//!    the order is the smallest n within [`ORDER_VAF_TOLERANCE`] points of the best fit;
//! 3. the output noise level: the std of the held-out simulation residual per output
//!    (model error included: a real plant is not its model plus white noise);
//! 4. fault directions with physical meaning: an actuator gain per input (column c of B
//!    scaled by 1 + δ, that is δ·E with E = B's column c) and a sensor gain per output
//!    (row r of C scaled by 1 + δ). In a SISO plant both change every h_k = C A^(k−1) B
//!    by the same factor, so they cannot be told apart: one `gain` direction stands for
//!    both;
//! 5. the window: for candidate j, healthy windows of the identification part are
//!    identified as the service would and, per direction, the spread of the linearised
//!    least-squares δ̂ = ⟨ĥ − h, g⟩/‖g‖² (g = ∂h/∂δ) over them is turned into the smallest
//!    gain change along it one window resolves (3 × its RMS,
//!    [`WindowOption::resolvable`]). Chosen: the smallest j that resolves `target_delta`
//!    along every direction some window resolves inside the δ range; else, of the
//!    windows short enough for the record to calibrate the thresholds on its own windows
//!    ([`record_calibration_samples`](crate::offline::training::calibrate::record_calibration_samples)), the one resolving the most directions (then the
//!    smallest worst figure); else the best window ([`WindowChoice`]). A direction the
//!    chosen window does not resolve inside the δ range is left out (and reported in
//!    [`Commissioning::dropped`]); the record is refused when none is left.
//!
//! Refused, with the reason: too few samples, inputs that do not excite the plant, no
//! stable model, no order that explains the held-out data, no direction a window resolves.
//!
//! One file per step: [`order`] (operating point, held-out order, nominal fit and noise),
//! [`faults`] (the gain directions and which are kept), [`window`] (the j trade-off and
//! its choice) and [`toml`] (the written configuration).

mod faults;
mod order;
mod toml;
mod window;

use crate::numeric::error::IdentError;
use crate::numeric::ident::Method;
use crate::numeric::model::StateSpace;
use crate::numeric::window::Samples;
use crate::offline::data::IoData;

pub use crate::offline::validation::OrderCandidate;
pub use faults::{Isolability, ProposedFault, propose_faults};
pub use window::{WindowChoice, WindowOption};

/// Orders within this many VAF points of the best count as equally good (the smallest
/// wins): held-out VAF of real records moves by less than that between neighbouring
/// orders once the dynamics are captured (README, DaISy table).
pub const ORDER_VAF_TOLERANCE: f64 = 1.0;
/// Below this mean held-out VAF (percent) no order explains the data.
pub const MIN_VAF: f64 = 50.0;
/// Fewest samples accepted: enough for a held-out part and several windows.
pub const MIN_SAMPLES: usize = 200;
/// Smallest input Hankel singular-value ratio still counted as exciting.
pub const MIN_EXCITATION: f64 = 1e-8;
/// Markov parameters compared (K).
pub const MARKOV: usize = 5;
/// Candidate window columns j (those that fit the data and the block rows are tried).
pub const COLUMN_CANDIDATES: [usize; 8] = [25, 50, 75, 100, 150, 200, 300, 400];

/// What to commission.
#[derive(Debug, Clone)]
pub struct CommissionSettings {
    /// m.
    pub n_inputs: usize,
    /// l.
    pub n_outputs: usize,
    /// A fixed order, or `None` for the held-out choice.
    pub order: Option<usize>,
    /// Largest order tried by the held-out choice.
    pub max_order: usize,
    /// Block rows i, or `None` for [`block_rows_for_order`].
    pub block_rows: Option<usize>,
    /// Fraction of the data held out for the fit.
    pub holdout: f64,
    /// δ range of every gain direction.
    pub delta_range: (f64, f64),
    /// The gain change one window should resolve (picks j).
    pub target_delta: f64,
    /// A fixed window j instead of the choice by `target_delta` (one of
    /// [`COLUMN_CANDIDATES`] the record allows).
    pub columns: Option<usize>,
    /// Plant name in the config.
    pub name: String,
    /// Sample rate, for the delays in seconds (optional).
    pub rate_hz: Option<f64>,
    /// The subspace algorithm of the nominal model, of every candidate window and of the
    /// written config (a PO-MOESP window needs j ≥ 2(m + l)i: shorter candidates are
    /// left out).
    pub method: Method,
}

impl CommissionSettings {
    /// Defaults for an m-input, l-output record.
    pub fn new(n_inputs: usize, n_outputs: usize) -> Self {
        Self {
            n_inputs,
            n_outputs,
            order: None,
            max_order: 8,
            block_rows: None,
            holdout: 0.3,
            delta_range: (-0.5, 0.5),
            target_delta: 0.05,
            columns: None,
            name: "plant".into(),
            rate_hz: None,
            method: Method::Intersection,
        }
    }
}

/// Why a record cannot be commissioned.
#[derive(Debug, thiserror::Error)]
pub enum CommissionError {
    /// Too few samples.
    #[error("too short: {got} samples, need at least {need} ({why})")]
    TooShort {
        /// Samples in the record.
        got: usize,
        /// Samples needed.
        need: usize,
        /// For what.
        why: String,
    },
    /// The inputs do not excite the plant.
    #[error("not exciting: {0}")]
    NotExciting(String),
    /// Every candidate model is unstable.
    #[error(
        "unstable fit: the model of order {n} has spectral radius {spectral_radius:.4} >= 1 \
         (an integrator or unstable plant cannot be commissioned around an operating point)"
    )]
    Unstable {
        /// Order.
        n: usize,
        /// Its spectral radius.
        spectral_radius: f64,
    },
    /// No order explains the held-out data.
    #[error(
        "no clear order: the best held-out fit is {best_vaf:.1} % (n = {n}), below {MIN_VAF} %; \
         the data may be nonlinear, too noisy or not from one operating point"
    )]
    NoClearOrder {
        /// Best mean VAF.
        best_vaf: f64,
        /// At which order.
        n: usize,
    },
    /// No window the record allows resolves a gain change inside the δ range.
    #[error(
        "not monitorable: the chosen window (j = {columns}, T = {window_samples}) \
         resolves only gain changes of {resolvable:.3}, beyond the delta range (largest |delta| \
         {range:.3}): healthy windows spread too far around the model (try a fixed --order, \
         --block-rows, or a longer record)"
    )]
    NotMonitorable {
        /// j.
        columns: usize,
        /// T.
        window_samples: usize,
        /// Its resolvable δ.
        resolvable: f64,
        /// max |δ| of the range.
        range: f64,
    },
    /// Bad settings.
    #[error("{0}")]
    Settings(String),
    /// Identification failed.
    #[error("identification: {0}")]
    Ident(#[from] IdentError),
}

/// The result of commissioning.
#[derive(Debug, Clone)]
pub struct Commissioning {
    /// The settings used.
    pub settings: CommissionSettings,
    /// Samples in the record.
    pub samples: usize,
    /// Of which identify.
    pub identification_samples: usize,
    /// Input means (removed).
    pub input_mean: Vec<f64>,
    /// Output means (removed).
    pub output_mean: Vec<f64>,
    /// Input std after mean removal.
    pub input_std: Vec<f64>,
    /// Orders tried (empty with a fixed order).
    pub orders: Vec<OrderCandidate>,
    /// The nominal model (on mean-removed data).
    pub model: StateSpace,
    /// Block rows i.
    pub block_rows: usize,
    /// Held-out VAF per output (percent).
    pub vaf: Vec<f64>,
    /// Held-out residual std per output.
    pub noise_std: Vec<f64>,
    /// Names of the proposed directions, in the order of [`WindowOption::resolvable`].
    pub proposed: Vec<String>,
    /// Windows tried.
    pub windows: Vec<WindowOption>,
    /// The chosen j.
    pub columns: usize,
    /// Whether the chosen j resolves `target_delta`.
    pub resolves_target: bool,
    /// Why that j.
    pub choice: WindowChoice,
    /// Per kept direction (as `faults`), the other kept direction it is hardest to tell
    /// from at the chosen window, and the gain change that takes (None: the only one).
    pub isolation: Vec<Option<Isolability>>,
    /// Fault directions.
    pub faults: Vec<ProposedFault>,
    /// Proposed directions left out, with the smallest gain change the chosen window
    /// resolves along each (beyond the δ range).
    pub dropped: Vec<(String, f64)>,
}

/// Default block rows for order n: 2n (the paper's i = 4 for n = 2), at least n + 2.
pub fn block_rows_for_order(n: usize) -> usize {
    (2 * n).max(n + 2)
}

impl CommissionSettings {
    /// The settings checked against the record: its width, the hold-out fraction, the δ
    /// range and the record's length.
    fn check(&self, data: &IoData) -> Result<(), CommissionError> {
        if data.n_inputs() != self.n_inputs || data.n_outputs() != self.n_outputs {
            return Err(CommissionError::Settings(format!(
                "data of {} inputs and {} outputs, settings for {} and {}",
                data.n_inputs(),
                data.n_outputs(),
                self.n_inputs,
                self.n_outputs
            )));
        }
        if !(self.holdout > 0.0 && self.holdout < 0.9) {
            return Err(CommissionError::Settings(format!(
                "hold-out fraction {} must lie in (0, 0.9)",
                self.holdout
            )));
        }
        let (lo, hi) = self.delta_range;
        if !(lo.is_finite() && hi.is_finite() && lo < 0.0 && hi > 0.0 && lo > -1.0) {
            return Err(CommissionError::Settings(format!(
                "delta range [{lo}, {hi}] must hold 0 and stay above -1 (a gain of 0)"
            )));
        }
        if data.len() < MIN_SAMPLES {
            return Err(CommissionError::TooShort {
                got: data.len(),
                need: MIN_SAMPLES,
                why: "a held-out part and several windows".into(),
            });
        }
        Ok(())
    }
}

/// Commission `data` (raw, with its means): the steps of the module doc, in order.
///
/// # Errors
/// [`CommissionError`] saying why the record cannot be commissioned.
pub fn commission(
    data: &IoData,
    settings: &CommissionSettings,
) -> Result<Commissioning, CommissionError> {
    let s = settings;
    s.check(data)?;
    let total = data.len();
    let ident_len = total - (total as f64 * s.holdout).round() as usize;
    let m = s.n_inputs;
    let (mean, std) = order::operating_point(data)?;
    let data = data.centred(&mean);
    let (orders, n) = match s.order {
        Some(n) => (Vec::new(), n),
        None => order::held_out_order(&data, ident_len, s)?,
    };
    let nominal = order::nominal(&data, ident_len, n, s)?;
    let proposed = propose_faults(&nominal.model);
    let mut windows = window::options(&data, ident_len, &nominal, (n, s.method), &proposed)?;
    let widest = s.delta_range.0.abs().max(s.delta_range.1);
    let (chosen, choice) =
        window::choose(&mut windows, s, total, ident_len, n, nominal.block_rows)?;
    let names: Vec<String> = proposed.iter().map(|f| f.name.clone()).collect();
    let kept = window::keep(proposed, &windows[chosen], widest)?;
    Ok(Commissioning {
        settings: s.clone(),
        samples: total,
        identification_samples: ident_len,
        input_mean: mean[..m].to_vec(),
        output_mean: mean[m..].to_vec(),
        input_std: std[..m].to_vec(),
        orders,
        block_rows: nominal.block_rows,
        vaf: nominal.vaf,
        noise_std: nominal.noise_std,
        columns: windows[chosen].columns,
        resolves_target: windows[chosen].resolvable_delta <= s.target_delta,
        choice,
        isolation: kept.isolation,
        proposed: names,
        windows,
        faults: kept.faults,
        dropped: kept.dropped,
        model: nominal.model,
    })
}

#[cfg(test)]
mod tests {
    use super::faults::direction_gradient;
    use super::*;
    use crate::numeric::model::paper_model;
    use nalgebra::DMatrix;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// The paper's plant driven by u ~ U(−1, 1): one data row per sample from
    /// `row(rng, u, y)` (its outputs: `outputs` numbers after u).
    fn paper_record(
        len: usize,
        seed: u64,
        outputs: usize,
        row: impl Fn(&mut ChaCha8Rng, f64, f64) -> Vec<f64>,
    ) -> IoData {
        let model = paper_model();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let u: Vec<Vec<f64>> = (0..len)
            .map(|_| vec![rng.random_range(-1.0..1.0)])
            .collect();
        let y = model.simulate(&nalgebra::DVector::zeros(2), &u);
        let values = u
            .iter()
            .zip(&y)
            .flat_map(|(u, y)| row(&mut rng, u[0], y[0]))
            .collect();
        IoData::from_values(1, outputs, values).unwrap()
    }

    /// The paper's plant around an operating point, with white output noise.
    fn record(len: usize, noise: f64, seed: u64) -> IoData {
        paper_record(len, seed, 1, |rng, u, y| {
            let v: f64 = rng.random_range(-1.0..1.0);
            vec![u + 5.0, y + 20.0 + noise * v]
        })
    }

    #[test]
    fn commissions_the_paper_plant_and_writes_a_valid_config() {
        let data = record(2000, 0.01, 3);
        let c = commission(&data, &CommissionSettings::new(1, 1)).unwrap();
        assert_eq!(c.model.n_states(), 2, "orders {:?}", c.orders);
        // Means of u ~ U(-1, 1) + 5 and y + 20 over 2000 samples: within 0.1.
        assert!((c.input_mean[0] - 5.0).abs() < 0.1);
        assert!((c.output_mean[0] - 20.0).abs() < 0.1);
        assert!(c.vaf[0] > 99.0, "{:?}", c.vaf);
        // Uniform noise of half-width 0.01 has std 0.0058; model error adds little.
        assert!(
            c.noise_std[0] > 0.004 && c.noise_std[0] < 0.01,
            "{:?}",
            c.noise_std
        );
        let config = c.config().unwrap();
        assert_eq!(config.faults().len(), 1);
        assert_eq!(config.operating_point().output, vec![c.output_mean[0]]);
        // The gain direction scales h_k by 1 + δ.
        let f = &config.faults()[0].direction;
        let h0 = c.model.markov(3);
        let h = f.apply(&c.model, 0.2).unwrap().markov(3);
        for k in 1..=3 {
            assert!((&h.h[k] - &h0.h[k] * 1.2).amax() < 1e-12);
        }
    }

    /// `--method po-moesp`: the nominal model, every candidate window and the config are
    /// PO-MOESP's, and the windows it cannot take (j < 2(m + l)i) are not offered.
    #[test]
    fn commissions_with_po_moesp_where_asked() {
        let data = record(2000, 0.02, 5);
        let mut s = CommissionSettings::new(1, 1);
        s.method = Method::PoMoesp;
        let c = commission(&data, &s).unwrap();
        assert_eq!(c.model.n_states(), 2, "orders {:?}", c.orders);
        assert!(c.vaf[0] > 99.0, "{:?}", c.vaf);
        let config = c.config().unwrap();
        assert_eq!(config.ident().method, Method::PoMoesp);
        assert!(c.to_toml().contains("method = \"po_moesp\""));
        let floor = 2 * 2 * c.block_rows;
        assert!(!c.windows.is_empty());
        assert!(
            c.windows.iter().all(|w| w.columns >= floor),
            "{:?}",
            c.windows.iter().map(|w| w.columns).collect::<Vec<_>>()
        );
        // The default stays the paper's algorithm, and says nothing of a method.
        let plain = commission(&data, &CommissionSettings::new(1, 1)).unwrap();
        assert_eq!(plain.config().unwrap().ident().method, Method::Intersection);
        assert!(!plain.to_toml().contains("method ="));
    }

    #[test]
    fn mimo_directions_scale_one_column_or_row() {
        let model = StateSpace::new(
            DMatrix::from_row_slice(2, 2, &[0.5, 0.1, 0.0, 0.3]),
            DMatrix::from_row_slice(2, 2, &[1.0, 0.0, 0.5, 1.0]),
            DMatrix::from_row_slice(2, 2, &[1.0, 0.0, 0.0, 1.0]),
            DMatrix::zeros(2, 2),
        )
        .unwrap();
        let faults = propose_faults(&model);
        let names: Vec<_> = faults.iter().map(|f| f.name.as_str()).collect();
        assert_eq!(
            names,
            ["actuator_u1", "actuator_u2", "sensor_y1", "sensor_y2"]
        );
        let h0 = model.markov(3);
        let dir = |f: &ProposedFault| {
            let target = if f.target == "b" {
                crate::numeric::fault::FaultTarget::B
            } else {
                crate::numeric::fault::FaultTarget::C
            };
            crate::numeric::fault::FaultDirection::new(&f.name, target, f.e.clone(), &model)
                .unwrap()
        };
        let h = dir(&faults[1]).apply(&model, 0.5).unwrap().markov(3);
        for k in 1..=3 {
            assert!((h.h[k].column(0) - h0.h[k].column(0)).amax() < 1e-12);
            assert!((h.h[k].column(1) - h0.h[k].column(1) * 1.5).amax() < 1e-12);
        }
        let h = dir(&faults[2]).apply(&model, -0.5).unwrap().markov(3);
        for k in 1..=3 {
            assert!((h.h[k].row(0) - h0.h[k].row(0) * 0.5).amax() < 1e-12);
            assert!((h.h[k].row(1) - h0.h[k].row(1)).amax() < 1e-12);
        }
    }

    /// One input, two outputs: the paper plant's output seen by a quiet sensor (y1, noise
    /// half-width 0.001) and, 100 times larger, by a noisy one (y2, noise half-width 5:
    /// 20 times noisier relative to its signal).
    fn two_sensor_record(len: usize, seed: u64) -> IoData {
        paper_record(len, seed, 2, |rng, u, y| {
            let (e1, e2): (f64, f64) = (rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
            vec![u, y + 0.001 * e1, 100.0 * y + 5.0 * e2]
        })
    }

    #[test]
    fn each_direction_is_resolved_by_the_spread_of_its_own_least_squares_delta() {
        let data = two_sensor_record(3000, 4);
        let mut s = CommissionSettings::new(1, 2);
        s.order = Some(2);
        let c = commission(&data, &s).unwrap();
        assert_eq!(c.proposed, ["actuator_u1", "sensor_y1", "sensor_y2"]);
        let g: Vec<f64> = propose_faults(&c.model)
            .iter()
            .map(|f| {
                direction_gradient(&c.model, f)
                    .iter()
                    .map(DMatrix::norm_squared)
                    .sum::<f64>()
                    .sqrt()
            })
            .collect();
        for w in &c.windows {
            // |<r, g>| / |g|^2 <= |r| / |g| (Cauchy-Schwarz), window by window, so the
            // per-direction figure is at most the residue-norm bound.
            for (r, g) in w.resolvable.iter().zip(&g) {
                assert!(*r <= 3.0 * w.residue_rms / g * (1.0 + 1e-12), "{w:?}");
            }
            // The quiet sensor's gain is resolved far finer than the residue norm (the
            // noisy row's error) allows: its least-squares delta ignores that row.
            assert!(
                w.resolvable[1] < 0.2 * 3.0 * w.residue_rms / g[1],
                "sensor_y1 {} against the bound {}",
                w.resolvable[1],
                3.0 * w.residue_rms / g[1]
            );
        }
        for w in &c.windows {
            // The evidence of c windows: c = 1 is the one-window figure; the mean of more
            // windows is no noisier than one (Jensen: the mean's square is at most the
            // mean of squares, position by position, up to the edges' positions).
            let counts: Vec<usize> = w.accumulated.iter().map(|a| a.windows).collect();
            assert_eq!(counts[0], 1, "{counts:?}");
            assert!(counts.windows(2).all(|c| c[0] < c[1]), "{counts:?}");
            let one = &w.accumulated[0];
            assert_eq!(one.samples, w.window_samples);
            for (a, b) in one.resolvable.iter().zip(&w.resolvable) {
                assert!((a - b).abs() <= 1e-12 * b, "{a} against {b}");
            }
            for a in &w.accumulated[1..] {
                assert_eq!(a.samples, w.window_samples + a.windows - 1);
                for (r, r1) in a.resolvable.iter().zip(&w.resolvable) {
                    assert!(
                        r.is_finite() && *r <= 1.05 * r1,
                        "{} windows: {r} against {r1}",
                        a.windows
                    );
                }
            }
        }
        for w in &c.windows {
            // h is linear in each gain: the actuator's g is the sum of the sensors' (rows
            // 1 and 2 of h, orthogonal), so what a fit along sensor_y2 leaves of an
            // actuator fault is exactly sensor_y1's g.
            let (a, s1) = (w.told_apart[0][2], w.resolvable[1]);
            assert!((a - s1).abs() <= 1e-9 * s1, "{a} against {s1}");
            let (a, s2) = (w.told_apart[0][1], w.resolvable[2]);
            assert!((a - s2).abs() <= 1e-9 * s2, "{a} against {s2}");
            assert!(
                w.told_apart
                    .iter()
                    .enumerate()
                    .all(|(d, row)| row[d].is_nan())
            );
        }
        // The actuator is hardest to tell from the quiet sensor: what is left then is
        // the noisy sensor's row.
        let iso = c.isolation[0].as_ref().expect("three directions kept");
        assert_eq!(iso.told_from, "sensor_y1");
        assert_eq!(c.choice, WindowChoice::Target, "{:?}", c.windows);
        // A given j is used as it is; one the record does not allow is refused, naming
        // those it allows.
        s.columns = Some(300);
        let fixed = commission(&data, &s).unwrap();
        assert_eq!((fixed.columns, fixed.choice), (300, WindowChoice::Fixed));
        s.columns = Some(77);
        let e = commission(&data, &s).unwrap_err().to_string();
        assert!(
            e.contains("--window-columns 77") && e.contains("300"),
            "{e}"
        );
    }

    #[test]
    fn refuses_what_it_cannot_commission() {
        let short = record(100, 0.0, 1);
        let e = commission(&short, &CommissionSettings::new(1, 1)).unwrap_err();
        assert!(matches!(e, CommissionError::TooShort { .. }), "{e}");
        let mut flat = record(1000, 0.01, 1).values().to_vec();
        for row in flat.chunks_mut(2) {
            row[0] = 3.0;
        }
        let flat = IoData::from_values(1, 1, flat).unwrap();
        let e = commission(&flat, &CommissionSettings::new(1, 1)).unwrap_err();
        assert!(e.to_string().starts_with("not exciting"), "{e}");
        // Pure noise: nothing explains the held-out outputs.
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let noise: Vec<f64> = (0..2000).map(|_| rng.random_range(-1.0..1.0)).collect();
        let noise = IoData::from_values(1, 1, noise).unwrap();
        let e = commission(&noise, &CommissionSettings::new(1, 1)).unwrap_err();
        assert!(
            matches!(
                e,
                CommissionError::NoClearOrder { .. } | CommissionError::Unstable { .. }
            ),
            "{e}"
        );
    }
}
