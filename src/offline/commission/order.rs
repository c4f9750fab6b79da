//! Steps 1–3 of commissioning: the operating point (channel means and spreads), the
//! held-out order (the crate's one rule, [`crate::offline::validation::choose_order`], with
//! [`ORDER_VAF_TOLERANCE`] among stable models) and the nominal model with its held-out
//! fit and output noise.

use nalgebra::DMatrix;

use super::{
    CommissionError, CommissionSettings, MIN_EXCITATION, MIN_VAF, ORDER_VAF_TOLERANCE,
    block_rows_for_order,
};
use crate::IdentSettings;
use crate::numeric::ident::{Identifier, Order};
use crate::numeric::model::StateSpace;
use crate::numeric::window::Samples;
use crate::offline::data::IoData;
use crate::offline::validation::{
    OrderCandidate, OrderRule, choose_order, held_out_orders, simulate_fitted, vaf,
};

/// The channel means and standard deviations over the whole record, inputs then
/// outputs.
///
/// # Errors
/// [`CommissionError::NotExciting`] for a constant column.
pub(super) fn operating_point(data: &IoData) -> Result<(Vec<f64>, Vec<f64>), CommissionError> {
    let (len, m) = (data.len(), data.n_inputs());
    let mean = data.channel_means(len);
    let mut var = vec![0.0; mean.len()];
    for t in 0..len {
        for ((acc, v), mu) in var.iter_mut().zip(data.sample(t)).zip(&mean) {
            *acc += (v - mu).powi(2) / len as f64;
        }
    }
    let std: Vec<f64> = var.into_iter().map(f64::sqrt).collect();
    let scale = mean.iter().map(|v| v.abs().max(1.0));
    for (c, (sd, sc)) in std.iter().zip(scale).enumerate() {
        if *sd <= 1e-12 * sc {
            let what = if c < m { "input" } else { "output" };
            return Err(CommissionError::NotExciting(format!(
                "{what} column {} is constant",
                if c < m { c } else { c - m }
            )));
        }
    }
    Ok((mean, std))
}

/// Identification settings for order n on `len` samples (block rows as the settings say
/// or [`block_rows_for_order`]).
fn settings_for(s: &CommissionSettings, len: usize, n: usize) -> IdentSettings {
    let i = s.block_rows.unwrap_or_else(|| block_rows_for_order(n));
    let mut settings = IdentSettings::for_samples(s.n_inputs, s.n_outputs, i, len, Order::Fixed(n));
    settings.method = s.method;
    settings
}

/// The held-out choice among 1..=`max_order` on the centred record: every order tried,
/// and the chosen one.
///
/// # Errors
/// [`CommissionError::Unstable`] when every identified model is unstable,
/// [`CommissionError::TooShort`] when none could be identified (each candidate keeps
/// its error), [`CommissionError::NoClearOrder`] when the best fit is below [`MIN_VAF`].
pub(super) fn held_out_order(
    data: &IoData,
    ident_len: usize,
    s: &CommissionSettings,
) -> Result<(Vec<OrderCandidate>, usize), CommissionError> {
    let orders = held_out_orders(data, ident_len, 1..=s.max_order, |n| {
        settings_for(s, ident_len, n)
    });
    let rule = OrderRule {
        tolerance: ORDER_VAF_TOLERANCE,
        stable_only: true,
    };
    let Some(choice) = choose_order(&orders, rule) else {
        return Err(
            match orders
                .iter()
                .find_map(|c| c.spectral_radius.map(|r| (c.n, r)))
            {
                Some((n, spectral_radius)) => CommissionError::Unstable { n, spectral_radius },
                None => CommissionError::TooShort {
                    got: data.len(),
                    need: 2 * (s.n_inputs + s.n_outputs) * block_rows_for_order(1) * 2,
                    why: "no order could be identified".into(),
                },
            },
        );
    };
    if choice.best_vaf < MIN_VAF {
        return Err(CommissionError::NoClearOrder {
            best_vaf: choice.best_vaf,
            n: choice.best_n,
        });
    }
    Ok((orders, choice.n))
}

/// The nominal model and what the held-out part says of it.
#[derive(Debug, Clone)]
pub(super) struct Nominal {
    /// The model of the chosen order (on centred data).
    pub model: StateSpace,
    /// Block rows i it was identified with.
    pub block_rows: usize,
    /// Held-out VAF per output (percent).
    pub vaf: Vec<f64>,
    /// Held-out residual std per output.
    pub noise_std: Vec<f64>,
}

/// The model of order n identified on the first `ident_len` samples, checked for
/// stability, excitation and fit, with its held-out noise.
///
/// # Errors
/// [`CommissionError::Unstable`], [`CommissionError::NotExciting`],
/// [`CommissionError::NoClearOrder`], or the identification's error.
pub(super) fn nominal(
    data: &IoData,
    ident_len: usize,
    n: usize,
    s: &CommissionSettings,
) -> Result<Nominal, CommissionError> {
    let (m, l) = (s.n_inputs, s.n_outputs);
    let settings = settings_for(s, ident_len, n);
    let block_rows = settings.block_rows;
    let model = Identifier::new(settings)?
        .identify(&data.rows(0, ident_len))?
        .model
        .clone();
    let rho = model.spectral_radius();
    if rho >= 1.0 {
        return Err(CommissionError::Unstable {
            n,
            spectral_radius: rho,
        });
    }
    let ratio = excitation_ratio(data, ident_len, 2 * block_rows);
    if ratio < MIN_EXCITATION {
        return Err(CommissionError::NotExciting(format!(
            "the inputs' block Hankel matrix of {} block rows has singular-value ratio \
             {ratio:.1e} < {MIN_EXCITATION:.0e}: the inputs are not persistently exciting \
             of the order the window needs",
            2 * block_rows
        )));
    }
    let total = data.len();
    let sim = simulate_fitted(&model, data, ident_len, total - ident_len);
    let vaf = vaf(data, ident_len, &sim);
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
    Ok(Nominal {
        model,
        block_rows,
        vaf,
        noise_std,
    })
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
