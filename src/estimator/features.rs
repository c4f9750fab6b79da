//! The network's input pattern: h_1..h_K of an identified model, flattened k-major then
//! row-major (the layout [`crate::estimator::model_file::FeatureSpec`] records). The SBT
//! sweep writes training patterns with it and the per-sample pipeline reads the same
//! layout, so both sides share this one function.

use crate::numeric::model::Markov;

/// h_1..h_K of `markov` (K = `k_max`, at most its last index), flattened k-major then
/// row-major, into `out`.
pub fn features_into(markov: &Markov, k_max: usize, out: &mut Vec<f64>) {
    out.clear();
    for h in &markov.h[1..=k_max.min(markov.k_max())] {
        for r in 0..h.nrows() {
            out.extend((0..h.ncols()).map(|c| h[(r, c)]));
        }
    }
}
