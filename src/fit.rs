//! How well an identified model reproduces held-out data: simulation with a
//! least-squares initial state, and the variance accounted for (VAF) per output.

use nalgebra::{DMatrix, DVector};

use crate::model::StateSpace;
use crate::window::Samples;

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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::paper_model;
    use crate::window::SampleRows;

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
}
