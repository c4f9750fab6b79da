//! Weights of the generalised least-squares fit ([`super::MarkovFitter::with_weights`]):
//! the healthy mean of ĥ as the reference, and a whitening of ĥ − reference by the
//! healthy covariance of ĥ, in its range.
//!
//! # Why
//!
//! The plain fit weighs every entry of h alike, in the plant's units: an output in
//! millivolts beside one in bar counts for nothing, and a direction that differs from
//! another only in that output's row cannot be told apart, whatever the noise there.
//! Healthy windows say how much each entry (and each combination) of ĥ moves by noise
//! alone: Σ = Cov(ĥ) on healthy data. The fit then minimises the whitened residual
//! ‖W(ĥ − μ − (h(δ) − h(0)))‖² with W = Λ_r^(−1/2) V_rᵀ D⁻¹ from the top r eigenpairs of
//! the healthy correlation matrix D⁻¹ΣD⁻¹ (D the entries' sd; [`FitWeights`]): each
//! entry counts by its information. r = n(m+l) at most: the identified ĥ carries n(m+l)
//! numbers (the tangent space of order-n impulse responses, see [`super`]), so Σ has
//! that rank to first order and the rest of its spectrum is curvature and rounding,
//! which whitening would blow up.
//!
//! **The reference μ.** Under noise the identification is biased (the paper's
//! deterministic algorithm), and on a real plant the nominal model is not the plant: the
//! healthy mean of ĥ is where a healthy window lands. Fitting ĥ − μ against h(δ) − h(0)
//! instead of ĥ against h(δ) takes that offset out, so δ̂ is 0 on average on healthy
//! windows, to first order (the derivative of the bias in δ is left). The same μ is the
//! one the directional statistic of [`crate::estimator::sequential`] already uses.

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

/// Smallest eigenvalue of the healthy covariance kept, relative to the largest (the
/// rest is rounding: its whitening would amplify noise-free error).
pub const EIGEN_FLOOR: f64 = 1e-10;

/// The GLS weights of a fit of h_1..h_K.
///
/// The eigenpairs are those of the healthy *correlation* matrix: with D the entries'
/// standard deviations, W = Λ_r^(−1/2) V_rᵀ D⁻¹ for the top r eigenpairs (Λ_r, V_r) of
/// D⁻¹ΣD⁻¹, so that the rank cut does not depend on the outputs' units.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FitWeights {
    /// K: the Markov parameters h_1..h_K they weigh.
    pub k_max: usize,
    /// μ, the healthy mean of ĥ_1..ĥ_K, flat: k-major, each l × m column-major (K·l·m).
    pub reference: Vec<f64>,
    /// W, r rows of K·l·m: row i = v_iᵀ / √λ_i for the top r eigenpairs of the healthy
    /// covariance of ĥ.
    pub whitening: Vec<Vec<f64>>,
    /// Healthy windows the covariance was estimated from.
    pub windows: usize,
    /// Where the windows came from (simulated, or the record's for the reference).
    pub source: String,
}

impl FitWeights {
    /// Mean and whitening from healthy ĥ (`samples`, `count` = K·l·m numbers each, as
    /// [`FitWeights::reference`]), keeping at most `rank` eigenpairs. `None` when fewer
    /// than two windows are given, or when the healthy spread is below `floor` (a
    /// standard deviation: noise-free windows, whose spread is rounding — the plain fit
    /// is exact there).
    pub fn estimate(
        samples: &[f64],
        count: usize,
        k_max: usize,
        rank: usize,
        floor: f64,
        source: &str,
    ) -> Option<Self> {
        if count == 0 {
            return None;
        }
        let windows = samples.len() / count;
        if windows < 2 {
            return None;
        }
        let mut mean = DVector::<f64>::zeros(count);
        for r in samples.chunks_exact(count) {
            mean += DVector::from_column_slice(r);
        }
        mean /= windows as f64;
        let mut cov = DMatrix::<f64>::zeros(count, count);
        let mut d = DVector::<f64>::zeros(count);
        for r in samples.chunks_exact(count) {
            d.copy_from_slice(r);
            d -= &mean;
            cov.syger(1.0, &d, &d, 1.0);
        }
        cov.fill_upper_triangle_with_lower_triangle();
        cov /= (windows - 1) as f64;
        if !cov.iter().all(|v| v.is_finite()) {
            return None;
        }
        // The eigenpairs of the correlation matrix D⁻¹ΣD⁻¹ (D the entries' sd), so
        // that which r to keep does not depend on the units: on the covariance itself
        // the curvature of a large-valued output's rows outranks the first-order
        // spread of a small-valued one's.
        let sd: Vec<f64> = (0..count).map(|i| cov[(i, i)].sqrt()).collect();
        let top_sd = sd.iter().copied().fold(0.0, f64::max);
        if top_sd.is_nan() || top_sd <= floor {
            return None;
        }
        let tiny = top_sd * EIGEN_FLOOR;
        let scale: Vec<f64> = sd
            .iter()
            .map(|&s| if s > tiny { 1.0 / s } else { 0.0 })
            .collect();
        for c in 0..count {
            for r in 0..count {
                cov[(r, c)] *= scale[r] * scale[c];
            }
        }
        let eig = nalgebra::SymmetricEigen::new(cov);
        let mut order: Vec<usize> = (0..count).collect();
        order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
        let top = eig.eigenvalues[order[0]];
        let whitening = order
            .iter()
            .take(rank.min(count))
            .filter(|&&i| eig.eigenvalues[i] > top * EIGEN_FLOOR)
            .map(|&i| {
                let s = eig.eigenvalues[i].sqrt();
                eig.eigenvectors
                    .column(i)
                    .iter()
                    .zip(&scale)
                    .map(|(v, d)| v * d / s)
                    .collect()
            })
            .collect();
        Some(Self {
            k_max,
            reference: mean.as_slice().to_vec(),
            whitening,
            windows,
            source: source.to_string(),
        })
    }

    /// r, the whitened residuals per window.
    pub fn rank(&self) -> usize {
        self.whitening.len()
    }

    /// Whether the weights fit a fit of h_1..h_K of l × m parameters: the sizes agree,
    /// at least one row, every number finite.
    ///
    /// # Errors
    /// What does not fit, in words.
    pub fn check(&self, k_max: usize, l: usize, m: usize) -> Result<(), String> {
        // Checked: the sizes may be a file's, and hostile ones overflow.
        let count = k_max.checked_mul(l).and_then(|x| x.checked_mul(m));
        let Some(count) = count.filter(|&c| self.k_max == k_max && self.reference.len() == c)
        else {
            return Err(format!(
                "weights for K = {} and {} numbers; the fit has K = {k_max} and {} numbers",
                self.k_max,
                self.reference.len(),
                count.map_or_else(|| "too many".to_string(), |c| c.to_string())
            ));
        };
        if self.whitening.is_empty() || self.whitening.iter().any(|w| w.len() != count) {
            return Err(format!(
                "the whitening needs at least one row of {count} numbers"
            ));
        }
        let finite = self
            .reference
            .iter()
            .chain(self.whitening.iter().flatten())
            .all(|v| v.is_finite());
        if !finite {
            return Err("the weights hold a number that is not finite".into());
        }
        Ok(())
    }
}
