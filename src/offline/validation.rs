//! How well an identified model reproduces held-out data: simulation with a
//! least-squares initial state, the variance accounted for (VAF) per output, and the
//! held-out choice of the model order that `identify --holdout` and `commission` share.
//!
//! Held-out order choice: for each n tried, a model is identified on the first part of
//! the record and simulated over the rest ([`held_out_orders`]); the mean VAF over the
//! outputs scores it, and [`choose_order`] takes the smallest n within
//! [`OrderRule::tolerance`] points of the best (optionally among stable models only).

use std::ops::RangeInclusive;

use nalgebra::{DMatrix, DVector};

use crate::numeric::error::IdentError;
use crate::numeric::ident::{IdentSettings, Identifier, Order};
use crate::numeric::model::StateSpace;
use crate::numeric::window::Samples;
use crate::offline::data::IoData;

/// Simulated outputs of `model` over samples `start..start + len` of `data`, from the
/// initial state that best explains the measured outputs in least squares
/// (y(t) = C Aᵗ x₀ + forced response). Returns `len` rows of l outputs.
pub fn simulate_fitted<S: Samples + ?Sized>(
    model: &StateSpace,
    data: &S,
    start: usize,
    len: usize,
) -> Vec<Vec<f64>> {
    let (n, m, l) = (model.n_states(), model.n_inputs(), model.n_outputs());
    let inputs: Vec<Vec<f64>> = (start..start + len)
        .map(|t| data.sample(t)[..m].to_vec())
        .collect();
    let forced = model.simulate(&DVector::zeros(n), &inputs);
    // Φ stacks C Aᵗ (l×n) for t = 0..len−1; r = y − forced.
    let mut phi = DMatrix::zeros(len * l, n);
    let mut resid = DVector::zeros(len * l);
    let mut cat = model.c().clone();
    for t in 0..len {
        let y = &data.sample(start + t)[m..];
        for o in 0..l {
            phi.row_mut(t * l + o).copy_from(&cat.row(o));
            resid[t * l + o] = y[o] - forced[t][o];
        }
        cat = &cat * model.a();
    }
    // `solve` fails only when U or V was not computed, and both are: the zero state
    // is never used.
    let x0 = phi
        .svd(true, true)
        .solve(&resid, 1e-12)
        .unwrap_or_else(|_| DVector::zeros(n));
    model.simulate(&x0, &inputs)
}

/// Variance accounted for, in percent, per output: max(0, 1 − var(y − ŷ)/var(y))·100.
pub fn vaf<S: Samples + ?Sized>(data: &S, start: usize, simulated: &[Vec<f64>]) -> Vec<f64> {
    let m = data.n_inputs();
    let l = data.n_outputs();
    (0..l)
        .map(|o| {
            let y: Vec<f64> = (0..simulated.len())
                .map(|t| data.sample(start + t)[m + o])
                .collect();
            let e: Vec<f64> = y.iter().zip(simulated).map(|(y, s)| y - s[o]).collect();
            let var = |v: &[f64]| {
                let mean = v.iter().sum::<f64>() / v.len() as f64;
                v.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / v.len() as f64
            };
            let vy = var(&y);
            if vy == 0.0 {
                return 0.0;
            }
            (100.0 * (1.0 - var(&e) / vy)).max(0.0)
        })
        .collect()
}

/// One order tried by [`held_out_orders`].
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct OrderCandidate {
    /// n.
    pub n: usize,
    /// Mean held-out VAF over outputs (percent), `None` where identification failed.
    pub vaf_mean: Option<f64>,
    /// Spectral radius of the model, `None` where identification failed.
    pub spectral_radius: Option<f64>,
    /// Why identification at this order failed (written as the error's text in JSON);
    /// `None` when it did not.
    #[serde(
        serialize_with = "serialize_display",
        skip_serializing_if = "Option::is_none"
    )]
    pub failed: Option<IdentError>,
}

fn serialize_display<S: serde::Serializer>(
    e: &Option<IdentError>,
    s: S,
) -> Result<S::Ok, S::Error> {
    match e {
        Some(e) => s.collect_str(e),
        None => s.serialize_none(),
    }
}

/// Every order in `orders`: the model [`Identifier`] finds with `settings_for(n)` (its
/// order forced to n) on samples `0..ident_len` of `data`, scored by its mean VAF on
/// samples `ident_len..` ([`simulate_fitted`], [`vaf`]). A failed order is kept, with
/// its error.
pub fn held_out_orders(
    data: &IoData,
    ident_len: usize,
    orders: RangeInclusive<usize>,
    settings_for: impl Fn(usize) -> IdentSettings,
) -> Vec<OrderCandidate> {
    let held_out = data.len() - ident_len;
    orders
        .map(|n| {
            let mut settings = settings_for(n);
            settings.order = Order::Fixed(n);
            let fit = Identifier::new(settings)
                .and_then(|mut id| Ok(id.identify(&data.rows(0, ident_len))?.model.clone()));
            match fit {
                Ok(model) => {
                    let sim = simulate_fitted(&model, data, ident_len, held_out);
                    let v = vaf(data, ident_len, &sim);
                    OrderCandidate {
                        n,
                        vaf_mean: Some(v.iter().sum::<f64>() / v.len() as f64),
                        spectral_radius: Some(model.spectral_radius()),
                        failed: None,
                    }
                }
                Err(e) => OrderCandidate {
                    n,
                    vaf_mean: None,
                    spectral_radius: None,
                    failed: Some(e),
                },
            }
        })
        .collect()
}

/// How [`choose_order`] picks among the candidates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OrderRule {
    /// Orders within this many VAF points of the best count as equally good; the
    /// smallest of them wins (0: the best).
    pub tolerance: f64,
    /// Only models of spectral radius < 1 compete.
    pub stable_only: bool,
}

impl OrderRule {
    /// The best held-out fit, stable or not (`identify --order auto --holdout F`).
    pub const BEST_FIT: Self = Self {
        tolerance: 0.0,
        stable_only: false,
    };
}

/// What [`choose_order`] chose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OrderChoice {
    /// The chosen order.
    pub n: usize,
    /// The order of the best mean VAF among those competing.
    pub best_n: usize,
    /// That best mean VAF (percent).
    pub best_vaf: f64,
}

/// The smallest order within `rule.tolerance` VAF points of the best among the
/// candidates that compete (identified, and stable when `rule.stable_only`); `None` when
/// none competes.
pub fn choose_order(candidates: &[OrderCandidate], rule: OrderRule) -> Option<OrderChoice> {
    let competing = || {
        candidates
            .iter()
            .filter(move |c| !rule.stable_only || c.spectral_radius.is_some_and(|r| r < 1.0))
            .filter_map(|c| c.vaf_mean.map(|v| (c.n, v)))
    };
    let (best_n, best_vaf) = competing().max_by(|a, b| a.1.total_cmp(&b.1))?;
    let n = competing()
        .filter(|&(_, v)| v >= best_vaf - rule.tolerance)
        .map(|(n, _)| n)
        .min()
        .unwrap_or(best_n);
    Some(OrderChoice {
        n,
        best_n,
        best_vaf,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::numeric::model::paper_model;
    use crate::numeric::window::SampleRows;

    #[test]
    fn exact_model_has_full_vaf_from_any_initial_state() {
        let model = paper_model();
        let u: Vec<Vec<f64>> = (0..50)
            .map(|k| vec![((k * 7919) % 13) as f64 / 13.0])
            .collect();
        let x0 = DVector::from_vec(vec![0.7, -1.1]);
        let y = model.simulate(&x0, &u);
        let data: Vec<f64> = u.iter().zip(&y).flat_map(|(u, y)| [u[0], y[0]]).collect();
        let rows = SampleRows::new(1, 1, &data);
        let sim = simulate_fitted(&model, &rows, 10, 40);
        let v = vaf(&rows, 10, &sim);
        // The true model and the LS initial state reproduce the data to rounding.
        assert!(v[0] > 100.0 - 1e-9, "{v:?}");
    }

    fn candidate(n: usize, vaf: Option<f64>, radius: f64) -> OrderCandidate {
        OrderCandidate {
            n,
            vaf_mean: vaf,
            spectral_radius: vaf.map(|_| radius),
            failed: vaf
                .is_none()
                .then(|| IdentError::Settings("refused".into())),
        }
    }

    #[test]
    fn the_smallest_order_within_the_tolerance_of_the_best_wins() {
        let c = [
            candidate(1, Some(80.0), 0.5),
            candidate(2, Some(99.2), 0.9),
            candidate(3, None, 0.0),
            candidate(4, Some(99.9), 1.2),
            candidate(5, Some(99.5), 0.9),
        ];
        // The best fit, stable or not.
        let best = choose_order(&c, OrderRule::BEST_FIT).unwrap();
        assert_eq!((best.n, best.best_n), (4, 4));
        // Among stable models the best is n = 5, and n = 2 is within 1 point of it.
        let rule = OrderRule {
            tolerance: 1.0,
            stable_only: true,
        };
        let choice = choose_order(&c, rule).unwrap();
        assert_eq!((choice.n, choice.best_n, choice.best_vaf), (2, 5, 99.5));
        assert_eq!(choose_order(&c[2..3], rule), None);
    }
}
