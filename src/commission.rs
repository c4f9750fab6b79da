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
//!    ([`record_calibration_samples`]), the one resolving the most directions (then the
//!    smallest worst figure); else the best window ([`WindowChoice`]). A direction the
//!    chosen window does not resolve inside the δ range is left out (and reported in
//!    [`Commissioning::dropped`]); the record is refused when none is left.
//!
//! Refused, with the reason: too few samples, inputs that do not excite the plant, no
//! stable model, no order that explains the held-out data, no direction a window resolves.

use nalgebra::DMatrix;

use crate::IdentSettings;
use crate::config::Config;
use crate::data::IoData;
use crate::error::IdentError;
use crate::fit::{simulate_fitted, vaf};
use crate::ident::{IdentPath, Identifier, Order, SlidingIdentifier};
use crate::model::{Markov, MarkovScratch, StateSpace};
use crate::training::calibrate::record_calibration_samples;
use crate::window::Samples;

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

/// One order tried.
#[derive(Debug, Clone, serde::Serialize)]
pub struct OrderCandidate {
    /// n.
    pub n: usize,
    /// Mean held-out VAF over outputs (percent), `None` where identification failed.
    pub vaf_mean: Option<f64>,
    /// Spectral radius of the model.
    pub spectral_radius: Option<f64>,
}

/// One window size tried.
#[derive(Debug, Clone, serde::Serialize)]
pub struct WindowOption {
    /// j.
    pub columns: usize,
    /// T = j + 2i − 1: the delay before δ can be estimated from post-fault data alone.
    pub window_samples: usize,
    /// Healthy windows identified.
    pub windows: usize,
    /// RMS over windows of ‖ĥ − h‖ (h_1..h_K, Frobenius).
    pub residue_rms: f64,
    /// Per proposed direction (in the order of [`propose_faults`]): 3 × the RMS over the
    /// windows of the linearised least-squares δ̂ along it, ⟨ĥ − h, g⟩ / ‖g‖² with
    /// g = ∂h/∂δ — the smallest gain change along that direction one window shows. The
    /// model-based fit minimises Σ‖ĥ − h(δ)‖² along each direction, so this is its spread
    /// on healthy windows to first order; it is at most 3·residue_rms/‖g‖ (Cauchy–Schwarz)
    /// and much less for a direction whose rows or columns are quieter than the rest.
    pub resolvable: Vec<f64>,
    /// `told_apart[d][e]`, d ≠ e: the smallest gain change along d one window tells from
    /// a change along e, 3 × the RMS of ⟨ĥ − h, g⊥⟩ / ‖g⊥‖² with g⊥ = g_d − (⟨g_d, g_e⟩ /
    /// ‖g_e‖²) g_e, the part of a fault along d that a fit along e leaves in the residual
    /// (so the isolation margin has something to weigh); ∞ (null in JSON) where g⊥ = 0,
    /// NaN (null) on the diagonal. In a one-input plant an actuator gain is the sum of the
    /// sensor gains, so `sensor_y2` is told from `actuator_u1` only as well as `sensor_y1`
    /// is resolved.
    pub told_apart: Vec<Vec<f64>>,
    /// Mean wall-clock seconds one window took to identify on the tracked path here (the
    /// service's per-sample cost per plant on this machine; informational, not a
    /// benchmark).
    pub seconds_per_window: f64,
    /// The largest of `resolvable` among the directions this window resolves inside the δ
    /// range (the smallest of them when it resolves none): the smallest gain change it
    /// resolves along every direction it can monitor.
    pub resolvable_delta: f64,
}

/// How well one direction is told from its nearest other.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Isolability {
    /// The nearest other kept direction.
    pub told_from: String,
    /// The smallest gain change one window tells from it ([`WindowOption::told_apart`];
    /// ∞, null in JSON, when the two change h alike).
    pub at: f64,
}

/// How the window j was chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum WindowChoice {
    /// The smallest j that resolves `target_delta` along every direction some window
    /// resolves inside the δ range.
    Target,
    /// None does: the best-resolving j whose T still lets the record calibrate on its
    /// own windows ([`record_calibration_samples`]).
    RecordCalibration,
    /// None does, and no j lets the record calibrate: the best-resolving j.
    Best,
    /// Given (`--window-columns`).
    Fixed,
}

/// A proposed fault direction.
#[derive(Debug, Clone)]
pub struct ProposedFault {
    /// Name.
    pub name: String,
    /// What it means.
    pub meaning: String,
    /// "b" or "c".
    pub target: &'static str,
    /// E.
    pub e: DMatrix<f64>,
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

fn mean_std(data: &IoData, len: usize) -> (Vec<f64>, Vec<f64>) {
    let w = data.n_inputs() + data.n_outputs();
    let mut mean = vec![0.0; w];
    for t in 0..len {
        for (acc, v) in mean.iter_mut().zip(data.sample(t)) {
            *acc += v / len as f64;
        }
    }
    let mut var = vec![0.0; w];
    for t in 0..len {
        for ((acc, v), m) in var.iter_mut().zip(data.sample(t)).zip(&mean) {
            *acc += (v - m).powi(2) / len as f64;
        }
    }
    (mean, var.into_iter().map(f64::sqrt).collect())
}

/// `data` less per-channel `mean`.
pub fn remove_mean(data: &IoData, mean: &[f64]) -> IoData {
    let values = data
        .values()
        .chunks(mean.len())
        .flat_map(|row| row.iter().zip(mean).map(|(v, m)| v - m).collect::<Vec<_>>())
        .collect();
    IoData::from_values(data.n_inputs(), data.n_outputs(), values)
        .expect("invariant: same width as the input data")
}

/// Smallest/largest singular value of the inputs' block Hankel matrix with `rows` block
/// rows (persistent excitation of that order when well above 0).
fn excitation_ratio(data: &IoData, len: usize, rows: usize) -> f64 {
    let m = data.n_inputs();
    let cols = len.saturating_sub(rows) + 1;
    let h = DMatrix::from_fn(m * rows, cols, |r, c| data.sample(c + r / m)[r % m]);
    let s = h.singular_values();
    let max = s.max();
    if max > 0.0 { s.min() / max } else { 0.0 }
}

/// Commission `data` (raw, with its means).
///
/// # Errors
/// [`CommissionError`] saying why the record cannot be commissioned.
pub fn commission(
    data: &IoData,
    settings: &CommissionSettings,
) -> Result<Commissioning, CommissionError> {
    let s = settings;
    if data.n_inputs() != s.n_inputs || data.n_outputs() != s.n_outputs {
        return Err(CommissionError::Settings(format!(
            "data of {} inputs and {} outputs, settings for {} and {}",
            data.n_inputs(),
            data.n_outputs(),
            s.n_inputs,
            s.n_outputs
        )));
    }
    if !(s.holdout > 0.0 && s.holdout < 0.9) {
        return Err(CommissionError::Settings(format!(
            "hold-out fraction {} must lie in (0, 0.9)",
            s.holdout
        )));
    }
    let (lo, hi) = s.delta_range;
    if !(lo.is_finite() && hi.is_finite() && lo < 0.0 && hi > 0.0 && lo > -1.0) {
        return Err(CommissionError::Settings(format!(
            "delta range [{lo}, {hi}] must hold 0 and stay above -1 (a gain of 0)"
        )));
    }
    let total = data.len();
    if total < MIN_SAMPLES {
        return Err(CommissionError::TooShort {
            got: total,
            need: MIN_SAMPLES,
            why: "a held-out part and several windows".into(),
        });
    }
    let ident_len = total - (total as f64 * s.holdout).round() as usize;
    let (m, l) = (s.n_inputs, s.n_outputs);
    let (mean, std) = mean_std(data, total);
    let (input_mean, output_mean) = (mean[..m].to_vec(), mean[m..].to_vec());
    let scale: Vec<f64> = mean.iter().map(|v| v.abs().max(1.0)).collect();
    for (c, (sd, sc)) in std.iter().zip(&scale).enumerate() {
        if *sd <= 1e-12 * sc {
            let what = if c < m { "input" } else { "output" };
            return Err(CommissionError::NotExciting(format!(
                "{what} column {} is constant",
                if c < m { c } else { c - m }
            )));
        }
    }
    let data = remove_mean(data, &mean);
    let held_out = |model: &StateSpace| {
        let sim = simulate_fitted(model, &data, ident_len, total - ident_len);
        (vaf(&data, ident_len, &sim), sim)
    };
    let fits = |n: usize| -> Result<(StateSpace, usize), CommissionError> {
        let i = s.block_rows.unwrap_or_else(|| block_rows_for_order(n));
        let settings = IdentSettings::for_samples(m, l, i, ident_len, Order::Fixed(n));
        let mut id = Identifier::new(settings)?;
        Ok((id.identify(&data.rows(0, ident_len))?.model.clone(), i))
    };
    let mut orders = Vec::new();
    let n = match s.order {
        Some(n) => n,
        None => {
            for n in 1..=s.max_order {
                let fit = fits(n).ok();
                orders.push(OrderCandidate {
                    n,
                    vaf_mean: fit.as_ref().map(|(model, _)| {
                        let v = held_out(model).0;
                        v.iter().sum::<f64>() / v.len() as f64
                    }),
                    spectral_radius: fit.as_ref().map(|(model, _)| model.spectral_radius()),
                });
            }
            let stable = |c: &&OrderCandidate| c.spectral_radius.is_some_and(|r| r < 1.0);
            let Some(best) = orders
                .iter()
                .filter(stable)
                .filter_map(|c| c.vaf_mean.map(|v| (c.n, v)))
                .max_by(|a, b| a.1.total_cmp(&b.1))
            else {
                return match orders.iter().find(|c| c.spectral_radius.is_some()) {
                    Some(c) => Err(CommissionError::Unstable {
                        n: c.n,
                        spectral_radius: c.spectral_radius.unwrap_or(f64::NAN),
                    }),
                    None => Err(CommissionError::TooShort {
                        got: total,
                        need: 2 * (m + l) * block_rows_for_order(1) * 2,
                        why: "no order could be identified".into(),
                    }),
                };
            };
            if best.1 < MIN_VAF {
                return Err(CommissionError::NoClearOrder {
                    best_vaf: best.1,
                    n: best.0,
                });
            }
            orders
                .iter()
                .filter(stable)
                .filter(|c| {
                    c.vaf_mean
                        .is_some_and(|v| v >= best.1 - ORDER_VAF_TOLERANCE)
                })
                .map(|c| c.n)
                .min()
                .unwrap_or(best.0)
        }
    };
    let (model, block_rows) = fits(n)?;
    let rho = model.spectral_radius();
    if rho >= 1.0 {
        return Err(CommissionError::Unstable {
            n,
            spectral_radius: rho,
        });
    }
    let ratio = excitation_ratio(&data, ident_len, 2 * block_rows);
    if ratio < MIN_EXCITATION {
        return Err(CommissionError::NotExciting(format!(
            "the inputs' block Hankel matrix of {} block rows has singular-value ratio \
             {ratio:.1e} < {MIN_EXCITATION:.0e}: the inputs are not persistently exciting \
             of the order the window needs",
            2 * block_rows
        )));
    }
    let (vaf, sim) = held_out(&model);
    if vaf.iter().sum::<f64>() / (l as f64) < MIN_VAF {
        return Err(CommissionError::NoClearOrder {
            best_vaf: vaf.iter().sum::<f64>() / l as f64,
            n,
        });
    }
    let noise_std: Vec<f64> = (0..l)
        .map(|o| {
            let e: Vec<f64> = sim
                .iter()
                .enumerate()
                .map(|(t, yhat)| data.sample(ident_len + t)[m + o] - yhat[o])
                .collect();
            let mu = e.iter().sum::<f64>() / e.len() as f64;
            (e.iter().map(|v| (v - mu).powi(2)).sum::<f64>() / e.len() as f64).sqrt()
        })
        .collect();
    let proposed = propose_faults(&model);
    let gradients: Vec<Vec<DMatrix<f64>>> = proposed
        .iter()
        .map(|f| direction_gradient(&model, f))
        .collect();
    let mut windows = window_options(&data, ident_len, &model, block_rows, n, &gradients)?;
    let widest = lo.abs().max(hi);
    let names: Vec<String> = proposed.iter().map(|f| f.name.clone()).collect();
    // Directions some window resolves inside the δ range; per window, the worst figure
    // among the directions it resolves there (the most resolvable one's when none).
    let monitorable: Vec<usize> = (0..proposed.len())
        .filter(|&d| windows.iter().any(|w| w.resolvable[d] <= widest))
        .collect();
    for w in &mut windows {
        let inside = w.resolvable.iter().copied().filter(|&r| r <= widest);
        w.resolvable_delta = inside
            .reduce(f64::max)
            .unwrap_or_else(|| w.resolvable.iter().copied().fold(f64::INFINITY, f64::min));
    }
    let resolved = |w: &WindowOption| w.resolvable.iter().filter(|&&r| r <= widest).count();
    // Most directions inside the range, then the smallest worst figure.
    let best_of = |pick: &dyn Fn(&WindowOption) -> bool| {
        windows.iter().filter(|w| pick(w)).min_by(|a, b| {
            resolved(b)
                .cmp(&resolved(a))
                .then(a.resolvable_delta.total_cmp(&b.resolvable_delta))
        })
    };
    let chosen = match s.columns {
        Some(j) => Some((
            windows.iter().find(|w| w.columns == j).ok_or_else(|| {
                CommissionError::Settings(format!(
                    "--window-columns {j}: the record allows j in {:?} at i = {block_rows}",
                    windows.iter().map(|w| w.columns).collect::<Vec<_>>()
                ))
            })?,
            WindowChoice::Fixed,
        )),
        // The smallest j that resolves the target along every monitorable direction;
        // else the best window short enough for the record to calibrate on its own
        // windows (a simulated calibration misjudges a real plant's false-alarm rate);
        // else the best.
        None => windows
            .iter()
            .find(|w| {
                !monitorable.is_empty()
                    && monitorable
                        .iter()
                        .all(|&d| w.resolvable[d] <= s.target_delta)
            })
            .map(|w| (w, WindowChoice::Target))
            .or_else(|| {
                best_of(&|w| {
                    resolved(w) > 0 && total >= record_calibration_samples(w.window_samples)
                })
                .map(|w| (w, WindowChoice::RecordCalibration))
            })
            .or_else(|| best_of(&|_| true).map(|w| (w, WindowChoice::Best))),
    };
    let (chosen, choice) = chosen.ok_or_else(|| {
        // The smallest candidate j the identification accepts (j ≥ 2mi + n + 1),
        // and two windows of it.
        let j = COLUMN_CANDIDATES
            .iter()
            .copied()
            .find(|&j| j > 2 * m * block_rows + n)
            .unwrap_or(2 * m * block_rows + n + 1);
        CommissionError::TooShort {
            got: ident_len,
            need: 2 * (j + 2 * block_rows - 1),
            why: format!(
                "identification samples for two windows of j = {j} columns at n = {n}, \
                 i = {block_rows}"
            ),
        }
    })?;
    // A direction the chosen window does not resolve inside the δ range cannot be
    // monitored: it is left out (and reported); the plant is refused when none is left.
    let (mut faults, mut dropped, mut kept) = (Vec::new(), Vec::new(), Vec::new());
    for (d, (f, &r)) in proposed.into_iter().zip(&chosen.resolvable).enumerate() {
        if r <= widest {
            faults.push(f);
            kept.push(d);
        } else {
            dropped.push((f.name, r));
        }
    }
    // Per kept direction, the kept direction it is hardest to tell from.
    let isolation = kept
        .iter()
        .map(|&d| {
            kept.iter()
                .filter(|&&e| e != d)
                .map(|&e| (names[e].clone(), chosen.told_apart[d][e]))
                .max_by(|a, b| a.1.total_cmp(&b.1))
                .map(|(told_from, at)| Isolability { told_from, at })
        })
        .collect();
    if faults.is_empty() {
        return Err(CommissionError::NotMonitorable {
            columns: chosen.columns,
            window_samples: chosen.window_samples,
            resolvable: chosen.resolvable_delta,
            range: widest,
        });
    }
    Ok(Commissioning {
        settings: s.clone(),
        samples: total,
        identification_samples: ident_len,
        input_mean,
        output_mean,
        input_std: std[..m].to_vec(),
        orders,
        block_rows,
        vaf,
        noise_std,
        columns: chosen.columns,
        resolves_target: chosen.resolvable_delta <= s.target_delta,
        choice,
        isolation,
        proposed: names,
        windows,
        faults,
        dropped,
        model,
    })
}

/// Gain directions of `model`: per input a B column, per output a C row; one `gain`
/// direction for a SISO plant (the two are indistinguishable there).
pub fn propose_faults(model: &StateSpace) -> Vec<ProposedFault> {
    let (n, m, l) = (model.n_states(), model.n_inputs(), model.n_outputs());
    let actuator = |c: usize| ProposedFault {
        name: format!("actuator_u{}", c + 1),
        meaning: format!(
            "gain of input {} (column {} of B) scaled by 1 + delta",
            c + 1,
            c + 1
        ),
        target: "b",
        e: DMatrix::from_fn(n, m, |r, k| if k == c { model.b()[(r, k)] } else { 0.0 }),
    };
    let sensor = |o: usize| ProposedFault {
        name: format!("sensor_y{}", o + 1),
        meaning: format!(
            "gain of output {} (row {} of C) scaled by 1 + delta",
            o + 1,
            o + 1
        ),
        target: "c",
        e: DMatrix::from_fn(l, n, |r, k| if r == o { model.c()[(r, k)] } else { 0.0 }),
    };
    if m == 1 && l == 1 {
        let mut f = sensor(0);
        f.name = "gain".into();
        f.meaning = "loop gain scaled by 1 + delta: a sensor gain (row of C) or an actuator \
                     gain (column of B), indistinguishable in a SISO plant's h_k"
            .into();
        return vec![f];
    }
    (0..m).map(actuator).chain((0..l).map(sensor)).collect()
}

/// g_k = ∂h_k/∂δ, k = 1..K, of a gain direction: C A^(k−1) E for a B column, E A^(k−1) B
/// for a C row (h is linear in δ along either).
fn direction_gradient(model: &StateSpace, f: &ProposedFault) -> Vec<DMatrix<f64>> {
    let mut ak = DMatrix::identity(model.n_states(), model.n_states());
    let mut g = Vec::with_capacity(MARKOV);
    for _ in 1..=MARKOV {
        g.push(if f.target == "b" {
            model.c() * &ak * &f.e
        } else {
            &f.e * &ak * model.b()
        });
        ak = &ak * model.a();
    }
    g
}

/// Healthy windows of the identification part for each candidate j.
fn window_options(
    data: &IoData,
    len: usize,
    model: &StateSpace,
    block_rows: usize,
    n: usize,
    gradients: &[Vec<DMatrix<f64>>],
) -> Result<Vec<WindowOption>, CommissionError> {
    let (m, l) = (data.n_inputs(), data.n_outputs());
    let nominal = model.markov(MARKOV);
    let p = gradients.len();
    // The probes: each direction's g, then for each ordered pair (d, e), d ≠ e, the part
    // of g_d that a fit along e cannot take up, g_d − (⟨g_d, g_e⟩/‖g_e‖²) g_e.
    let mut probes: Vec<Vec<DMatrix<f64>>> = gradients.to_vec();
    for d in 0..p {
        for e in (0..p).filter(|&e| e != d) {
            let c = inner(&gradients[d], &gradients[e]) / inner(&gradients[e], &gradients[e]);
            probes.push(
                gradients[d]
                    .iter()
                    .zip(&gradients[e])
                    .map(|(gd, ge)| gd - ge * c)
                    .collect(),
            );
        }
    }
    let g2: Vec<f64> = probes.iter().map(|g| inner(g, g)).collect();
    // A probe that is (numerically) zero: the two directions change h alike.
    let flat = |q: usize| {
        let d = if q < p { q } else { (q - p) / (p - 1) };
        let tiny = 1e-20 * inner(&gradients[d], &gradients[d]);
        g2[q].is_nan() || g2[q] <= tiny
    };
    let mut out = Vec::new();
    for &j in &COLUMN_CANDIDATES {
        let mut settings = IdentSettings::new(m, l, block_rows, j, Order::Fixed(n));
        settings.path = IdentPath::Tracked;
        let big_t = settings.window_len();
        // At least two disjoint windows, so the spread is not one window's bias.
        if settings.validate().is_err() || 2 * big_t > len {
            continue;
        }
        let mut sliding = SlidingIdentifier::new(settings)?;
        let mut identifying = std::time::Duration::ZERO;
        let mut markov = Markov::new(l, m, MARKOV);
        let mut scratch = MarkovScratch::default();
        let (mut sum, mut count) = (0.0, 0usize);
        let mut along = vec![0.0; probes.len()];
        let mut dots = vec![0.0; probes.len()];
        for t in 0..len {
            let sample = data.sample(t);
            sliding.push(&sample[..m], &sample[m..])?;
            if !sliding.is_full() {
                continue;
            }
            let started = std::time::Instant::now();
            let identified = sliding.identify();
            identifying += started.elapsed();
            if let Ok(id) = identified {
                id.model.markov_into(&mut markov, &mut scratch);
                dots.fill(0.0);
                for k in 1..=MARKOV {
                    let r = &markov.h[k] - &nominal.h[k];
                    sum += r.norm_squared();
                    for (dot, g) in dots.iter_mut().zip(&probes) {
                        *dot += r.dot(&g[k - 1]);
                    }
                }
                for ((acc, dot), g2) in along.iter_mut().zip(&dots).zip(&g2) {
                    *acc += (dot / g2).powi(2);
                }
                count += 1;
            }
        }
        if count == 0 {
            continue;
        }
        let figure = |q: usize| {
            if flat(q) {
                f64::INFINITY
            } else {
                3.0 * (along[q] / count as f64).sqrt()
            }
        };
        let told_apart = (0..p)
            .map(|d| {
                (0..p)
                    .map(|e| match e.cmp(&d) {
                        std::cmp::Ordering::Equal => f64::NAN,
                        std::cmp::Ordering::Less => figure(p + d * (p - 1) + e),
                        std::cmp::Ordering::Greater => figure(p + d * (p - 1) + e - 1),
                    })
                    .collect()
            })
            .collect();
        out.push(WindowOption {
            columns: j,
            window_samples: big_t,
            windows: count,
            residue_rms: (sum / count as f64).sqrt(),
            resolvable: (0..p).map(figure).collect(),
            told_apart,
            seconds_per_window: identifying.as_secs_f64() / count as f64,
            resolvable_delta: f64::NAN,
        });
    }
    Ok(out)
}

/// Σ_k ⟨a_k, b_k⟩.
fn inner(a: &[DMatrix<f64>], b: &[DMatrix<f64>]) -> f64 {
    a.iter().zip(b).map(|(a, b)| a.dot(b)).sum()
}

fn fmt_row(v: &[f64]) -> String {
    let items: Vec<String> = v.iter().map(|x| format!("{x:?}")).collect();
    format!("[{}]", items.join(", "))
}

fn fmt_matrix(a: &DMatrix<f64>) -> String {
    let rows: Vec<String> = (0..a.nrows())
        .map(|r| fmt_row(&a.row(r).iter().copied().collect::<Vec<_>>()))
        .collect();
    format!("[{}]", rows.join(", "))
}

impl Commissioning {
    /// The configuration file (commented TOML); [`Config::from_toml`] accepts it.
    pub fn to_toml(&self) -> String {
        let s = &self.settings;
        let (m, l) = (s.n_inputs, s.n_outputs);
        let t = self.columns + 2 * self.block_rows - 1;
        let noise = self.noise_std.iter().copied().fold(0.0, f64::max);
        let mut o = String::new();
        let rate = s
            .rate_hz
            .map(|r| format!(" ({:.3} s at {r} Hz)", t as f64 / r))
            .unwrap_or_default();
        o += "# markov-fdi configuration written by `markov-fdi commission` from recorded healthy data.\n";
        o += &format!(
            "# {} samples; the first {} identified the model, the last {} validated it.\n",
            self.samples,
            self.identification_samples,
            self.samples - self.identification_samples
        );
        o += "# The model is linear time-invariant around the operating point below: the diagnoser\n";
        o += "# must see samples with these means removed (`replay` removes them; see README).\n";
        o += &format!(
            "# Held-out fit (VAF %, per output): {}\n",
            fmt_row(
                &self
                    .vaf
                    .iter()
                    .map(|v| (v * 10.0).round() / 10.0)
                    .collect::<Vec<_>>()
            )
        );
        o += &format!(
            "# Output noise (std of the held-out residual, per output): {}\n\n",
            fmt_row(&self.noise_std)
        );
        o += "seed = 0\n\n[plant]\n";
        o += &format!("name = {:?}\n", s.name);
        o += &format!("# order n = {} (held-out choice)\n", self.model.n_states());
        o += &format!("a = {}\n", fmt_matrix(self.model.a()));
        o += &format!("b = {}\n", fmt_matrix(self.model.b()));
        o += &format!("c = {}\n", fmt_matrix(self.model.c()));
        o += &format!("d = {}\n", fmt_matrix(self.model.d()));
        o += "# Operating point: channel means of the record, removed before identification.\n";
        o += &format!("input_offset = {}\n", fmt_row(&self.input_mean));
        o += &format!("output_offset = {}\n\n", fmt_row(&self.output_mean));
        o += "# Fault directions: delta adds delta * e to the target matrix. e = a column of B\n";
        o += "# (or a row of C) of the nominal model, so B's column (C's row) is scaled by 1 + delta.\n";
        for (name, r) in &self.dropped {
            o += &format!(
                "# {name} left out: the chosen window resolves only gain changes of {r:.3} along it\n"
            );
        }
        for f in &self.faults {
            o += &format!(
                "[[fault]]\n# {}\nname = {:?}\ntarget = {:?}\n",
                f.meaning, f.name, f.target
            );
            o += &format!("e = {}\n", fmt_matrix(&f.e));
            o += &format!(
                "interval = [{:?}, {:?}]\n\n",
                s.delta_range.0, s.delta_range.1
            );
        }
        o += "[identification]\n";
        o += &format!(
            "block_rows = {}                   # i, from the order\n",
            self.block_rows
        );
        o += &format!(
            "columns = {}                     # j: window T = {t} samples{rate}\n",
            self.columns
        );
        o += "# j trade-off measured on the record's healthy windows (resolvable delta per direction\n";
        o += "# = 3 x RMS of the linearised least-squares delta <h - h_nominal, g> / |g|^2, g =\n";
        o += "# dh/ddelta: the smallest gain change along it one window shows; first the worst of those\n";
        o += "# inside the delta range, then each direction's):\n";
        for w in &self.windows {
            o += &format!(
                "#   j = {:4}  T = {:4}  windows {:5}  residue RMS {:.3e}  resolvable delta {:.3}  ({})\n",
                w.columns,
                w.window_samples,
                w.windows,
                w.residue_rms,
                w.resolvable_delta,
                self.per_direction(w)
            );
        }
        o += &format!("order = {}\n", self.model.n_states());
        o += &format!("markov = {MARKOV}\n");
        o += "path = \"tracked\"\n\n";
        o += "# Simulated plant for `train` (calibration) and `simulate`: Gaussian inputs of the\n";
        o += "# record's input std (a single std: the largest over inputs), output noise of the\n";
        o += "# largest held-out residual std. `train --calibration-data` calibrates the sequential\n";
        o += "# rule on the record's own windows instead where the record is long enough.\n";
        let ustd = self.input_std.iter().copied().fold(0.0, f64::max);
        o += &format!("[excitation]\nkind = \"gaussian\"\nmean = 0.0\nstd = {ustd:?}\n\n");
        o += &format!("[noise]\nprocess_std = 0.0\nmeasurement_std = {noise:?}\n\n");
        o += "[training]\npoints = 100\nheldout_points = 50\n";
        o += &format!(
            "measurement_std = {noise:?}       # SBT windows carry the measured noise\n\n"
        );
        o += "[detection]\nrule = \"sequential\"\n";
        o += "# an active alarm clears against the healthy base level, not the raise threshold:\n";
        o += "# one alarm per fault episode for a fault scoring near the threshold (README)\n";
        o += "clear_reference = \"base\"\n";
        o += "mean_samples_between_false_alarms = 1e4\n";
        o += "calibration_samples = 200000\n";
        o += "# per-window level (also tells transient from faulty inside an alarm); 1000\n";
        o += "# windows of 2T tracked slides each keep `train` to seconds at this window size\n";
        o += "false_alarm = 1e-2\ncalibration_windows = 1000\nseed = 7\n";
        let _ = (m, l);
        o
    }

    /// `name figure, …` of one window option, every proposed direction.
    pub fn per_direction(&self, w: &WindowOption) -> String {
        self.proposed
            .iter()
            .zip(&w.resolvable)
            .map(|(n, r)| format!("{n} {r:.3}"))
            .collect::<Vec<_>>()
            .join(", ")
    }

    /// The written text parsed back: the check that the file is valid.
    ///
    /// # Errors
    /// The [`crate::config::ConfigError`] of an invalid file (a bug).
    pub fn config(&self) -> Result<Config, crate::config::ConfigError> {
        Config::from_toml(&self.to_toml())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::paper_model;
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
                crate::fault::FaultTarget::B
            } else {
                crate::fault::FaultTarget::C
            };
            crate::fault::FaultDirection::new(&f.name, target, f.e.clone(), &model).unwrap()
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
