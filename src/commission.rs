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
//!    identified as the service would and the spread of their Markov parameters around
//!    the nominal ones is turned into the smallest gain change one window resolves
//!    (3 spreads over the sensitivity ‖∂h/∂δ‖); the smallest j that resolves
//!    `target_delta` is chosen, the table printed. A direction that even the best window
//!    cannot resolve inside the δ range is left out (and reported in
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
            target_delta: 0.1,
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
        "not monitorable: the best window the record allows (j = {columns}, T = {window_samples}) \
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
    /// 3·residue_rms / min over directions of ‖∂h/∂δ‖: the smallest gain change a window
    /// resolves.
    pub resolvable_delta: f64,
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
    /// Windows tried.
    pub windows: Vec<WindowOption>,
    /// The chosen j.
    pub columns: usize,
    /// Whether the chosen j resolves `target_delta`.
    pub resolves_target: bool,
    /// Fault directions.
    pub faults: Vec<ProposedFault>,
    /// Proposed directions left out, with the smallest gain change the best window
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
    let sensitivities: Vec<f64> = proposed
        .iter()
        .map(|f| direction_sensitivity(&model, f))
        .collect();
    // Unit sensitivity first: resolvable_delta is then 3·RMS, divided per direction below.
    let mut windows = window_options(&data, ident_len, &model, block_rows, n, 1.0)?;
    let widest = lo.abs().max(hi);
    // A direction no window resolves inside the δ range cannot be monitored: it is left
    // out (and reported); the plant is refused only when no direction is left.
    let best_rms = windows
        .iter()
        .map(|w| w.residue_rms)
        .fold(f64::INFINITY, f64::min);
    let (mut faults, mut dropped) = (Vec::new(), Vec::new());
    for (f, &sens) in proposed.into_iter().zip(&sensitivities) {
        let resolvable = 3.0 * best_rms / sens;
        if resolvable <= widest {
            faults.push(f);
        } else {
            dropped.push((f.name, resolvable));
        }
    }
    let sensitivity = if faults.is_empty() {
        // Refused below: report the most sensitive direction's figure.
        sensitivities.iter().copied().fold(0.0, f64::max)
    } else {
        faults
            .iter()
            .map(|f| direction_sensitivity(&model, f))
            .fold(f64::INFINITY, f64::min)
    };
    for w in &mut windows {
        w.resolvable_delta = 3.0 * w.residue_rms / sensitivity;
    }
    let chosen = windows
        .iter()
        .find(|w| w.resolvable_delta <= s.target_delta)
        .or_else(|| {
            windows
                .iter()
                .min_by(|a, b| a.resolvable_delta.total_cmp(&b.resolvable_delta))
        })
        .ok_or_else(|| CommissionError::TooShort {
            got: ident_len,
            need: 2 * (COLUMN_CANDIDATES[0] + 2 * block_rows),
            why: format!("identification samples for two windows at i = {block_rows}"),
        })?;
    if chosen.resolvable_delta > widest {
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

/// ‖∂h/∂δ‖ over h_1..h_K: for a gain direction, the norm of the scaled part of h.
fn direction_sensitivity(model: &StateSpace, f: &ProposedFault) -> f64 {
    let h = model.markov(MARKOV);
    let (mut b, mut c) = (DMatrix::zeros(0, 0), DMatrix::zeros(0, 0));
    if f.target == "b" {
        b = f.e.clone();
    } else {
        c = f.e.clone();
    }
    let mut sum = 0.0;
    let mut ak = DMatrix::identity(model.n_states(), model.n_states());
    for _ in 1..=MARKOV {
        let d = if f.target == "b" {
            model.c() * &ak * &b
        } else {
            &c * &ak * model.b()
        };
        sum += d.norm_squared();
        ak = &ak * model.a();
    }
    debug_assert!(h.h.len() == MARKOV + 1);
    sum.sqrt()
}

/// Healthy windows of the identification part for each candidate j.
fn window_options(
    data: &IoData,
    len: usize,
    model: &StateSpace,
    block_rows: usize,
    n: usize,
    sensitivity: f64,
) -> Result<Vec<WindowOption>, CommissionError> {
    let (m, l) = (data.n_inputs(), data.n_outputs());
    let nominal = model.markov(MARKOV);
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
        let mut markov = Markov::new(l, m, MARKOV);
        let mut scratch = MarkovScratch::default();
        let (mut sum, mut count) = (0.0, 0usize);
        for t in 0..len {
            let sample = data.sample(t);
            sliding.push(&sample[..m], &sample[m..])?;
            if !sliding.is_full() {
                continue;
            }
            if let Ok(id) = sliding.identify() {
                id.model.markov_into(&mut markov, &mut scratch);
                let r2: f64 = (1..=MARKOV)
                    .map(|k| (&nominal.h[k] - &markov.h[k]).norm_squared())
                    .sum();
                sum += r2;
                count += 1;
            }
        }
        if count == 0 {
            continue;
        }
        let rms = (sum / count as f64).sqrt();
        out.push(WindowOption {
            columns: j,
            window_samples: big_t,
            windows: count,
            residue_rms: rms,
            resolvable_delta: 3.0 * rms / sensitivity,
        });
    }
    Ok(out)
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
                "# {name} left out: the best window resolves only gain changes of {r:.3} along it\n"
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
        o += "# j trade-off measured on the record's healthy windows (resolvable delta = 3 x RMS\n";
        o += "# of |h - h_nominal| / |dh/ddelta|, the smallest gain change one window shows):\n";
        for w in &self.windows {
            o += &format!(
                "#   j = {:4}  T = {:4}  windows {:5}  residue RMS {:.3e}  resolvable delta {:.3}\n",
                w.columns, w.window_samples, w.windows, w.residue_rms, w.resolvable_delta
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

    /// The paper's plant around an operating point, with white output noise.
    fn record(len: usize, noise: f64, seed: u64) -> IoData {
        let model = paper_model();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let u: Vec<Vec<f64>> = (0..len)
            .map(|_| vec![rng.random_range(-1.0..1.0)])
            .collect();
        let y = model.simulate(&nalgebra::DVector::zeros(2), &u);
        let values = u
            .iter()
            .zip(&y)
            .flat_map(|(u, y)| {
                let v: f64 = rng.random_range(-1.0..1.0);
                [u[0] + 5.0, y[0] + 20.0 + noise * v]
            })
            .collect();
        IoData::from_values(1, 1, values).unwrap()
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
