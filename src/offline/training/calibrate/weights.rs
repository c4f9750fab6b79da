//! The weights of the generalised least-squares fault estimate ([`fit_weights`]) from
//! the threshold calibration's healthy windows, and what a healthy record adds: its
//! reference and the spread the simulation lacks ([`Moments`]).

use super::RESIDUE_FLOOR;
use super::window::WindowCalibration;
use crate::config::Config;
use crate::estimator::fit::{FitWeights, fit_markov_count};

/// First and second moments of ĥ over a stream's windows (flat as
/// [`FitWeights::reference`]); the second (N × N, lower triangle) only where asked for.
#[derive(Debug, Clone, PartialEq)]
pub struct Moments {
    windows: usize,
    sum: Vec<f64>,
    outer: Vec<f64>,
}

impl Moments {
    /// Empty moments of vectors of `count` numbers, with the second moment if `outer`.
    pub fn new(count: usize, outer: bool) -> Self {
        Self {
            windows: 0,
            sum: vec![0.0; count],
            outer: if outer {
                vec![0.0; count * count]
            } else {
                Vec::new()
            },
        }
    }

    /// Add one window's ĥ (`count` numbers).
    pub fn add(&mut self, x: &[f64]) {
        debug_assert_eq!(x.len(), self.sum.len());
        self.windows += 1;
        for (s, v) in self.sum.iter_mut().zip(x) {
            *s += v;
        }
        if !self.outer.is_empty() {
            let n = self.sum.len();
            for (c, &xc) in x.iter().enumerate() {
                let col = &mut self.outer[c * n..(c + 1) * n];
                for (o, &xr) in col[c..].iter_mut().zip(&x[c..]) {
                    *o += xr * xc;
                }
            }
        }
    }

    /// Both streams' windows together (moments of the same size and kind).
    pub fn merge(&mut self, other: &Moments) {
        debug_assert!(self.sum.len() == other.sum.len() && self.outer.len() == other.outer.len());
        self.windows += other.windows;
        for (a, b) in self.sum.iter_mut().zip(&other.sum) {
            *a += b;
        }
        for (a, b) in self.outer.iter_mut().zip(&other.outer) {
            *a += b;
        }
    }

    /// Windows added.
    pub fn windows(&self) -> usize {
        self.windows
    }

    /// The mean ĥ (None without a window).
    pub fn mean(&self) -> Option<Vec<f64>> {
        (self.windows > 0).then(|| self.sum.iter().map(|s| s / self.windows as f64).collect())
    }

    /// wᵀ C w, C the sample covariance of the windows (None without the second moment or
    /// with fewer than two windows).
    pub fn variance_along(&self, w: &[f64]) -> Option<f64> {
        if self.outer.is_empty() || self.windows < 2 || w.len() != self.sum.len() {
            return None;
        }
        let (n, k) = (self.sum.len(), self.windows as f64);
        // Σ (wᵀx)² from the lower triangle of Σ x xᵀ, and (wᵀ Σx)².
        let mut square = 0.0;
        for c in 0..n {
            let col = &self.outer[c * n..(c + 1) * n];
            square += w[c] * w[c] * col[c];
            let off: f64 = col[c + 1..]
                .iter()
                .zip(&w[c + 1..])
                .map(|(o, wr)| o * wr)
                .sum();
            square += 2.0 * w[c] * off;
        }
        let along: f64 = self.sum.iter().zip(w).map(|(s, w)| s * w).sum();
        Some(((square - along * along / k) / (k - 1.0)).max(0.0))
    }
}

/// The fit's [`FitWeights`]: the covariance of ĥ from the independent healthy windows of
/// the threshold calibration (simulated with the configured noise, per output), its
/// rank cut at n(m+l), and the reference μ from the same windows. Given `record`, the
/// moments of a healthy record's own windows (with the second moment), the record adds
/// what the simulation lacks:
/// - **the reference** μ is the record's mean ĥ: a real plant's healthy windows land
///   where the plant is, not where its model is;
/// - **the spread**: each whitened coordinate w_iᵀĥ has variance 1 on the simulated
///   windows by construction; where its variance v_i over the record's windows is above
///   1 (model error, coloured noise, drift), the row is divided by √v_i, so that
///   coordinate counts by the real plant's spread. Only inflation: a record too short
///   to estimate v_i well may lose weight it should keep, never claim precision the
///   simulation did not show. r variances need far fewer windows than the rank-r
///   covariance itself, which a record of a few window lengths cannot give.
///
/// `None` for a noise-free plant (the healthy spread is rounding: the plain fit is exact
/// there) or too few windows.
pub fn fit_weights(
    config: &Config,
    windows: &WindowCalibration,
    record: Option<&Moments>,
) -> Option<FitWeights> {
    let model = config.model();
    let (n, m, l) = (model.n_states(), model.n_inputs(), model.n_outputs());
    let k = fit_markov_count(config);
    let count = k * l * m;
    let nominal = model.markov(k);
    let scale = nominal.h[1..].iter().map(|h| h.amax()).fold(1.0, f64::max);
    let mut weights = FitWeights::estimate(
        &windows.markov,
        count,
        k,
        n * (m + l),
        1e3 * RESIDUE_FLOOR * scale,
        "",
    )?;
    let simulated = format!(
        "covariance of {} simulated healthy windows ({} eigenpairs)",
        weights.windows,
        weights.rank()
    );
    let Some(record) = record.filter(|r| r.sum.len() == count && r.windows > 0) else {
        weights.source = format!("{simulated}; reference: their mean");
        return Some(weights);
    };
    if let Some(mean) = record.mean().filter(|m| m.iter().all(|v| v.is_finite())) {
        weights.reference = mean;
    }
    let (mut inflated, mut largest) = (0, 1.0f64);
    for row in &mut weights.whitening {
        let Some(v) = record.variance_along(row).filter(|v| v.is_finite()) else {
            continue;
        };
        if v > 1.0 {
            inflated += 1;
            largest = largest.max(v.sqrt());
            let f = 1.0 / v.sqrt();
            row.iter_mut().for_each(|x| *x *= f);
        }
    }
    weights.source = format!(
        "{simulated}; reference: the mean of the record's {} healthy windows; spread: \
         {inflated} of {} coordinates widened to the record's (up to {largest:.2}x)",
        record.windows,
        weights.rank()
    );
    Some(weights)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn moments_give_the_variance_along_a_direction() {
        let xs = [
            [1.0, 2.0, 0.5],
            [3.0, -1.0, 0.0],
            [0.0, 0.5, 2.0],
            [2.0, 2.0, -1.0],
        ];
        let mut all = Moments::new(3, true);
        let (mut a, mut b) = (Moments::new(3, true), Moments::new(3, true));
        for (i, x) in xs.iter().enumerate() {
            all.add(x);
            if i < 2 { a.add(x) } else { b.add(x) }
        }
        a.merge(&b);
        assert_eq!(a, all);
        let w = [0.3, -1.0, 2.0];
        let proj: Vec<f64> = xs
            .iter()
            .map(|x| x.iter().zip(&w).map(|(x, w)| x * w).sum())
            .collect();
        let mean = proj.iter().sum::<f64>() / 4.0;
        let var = proj.iter().map(|p| (p - mean).powi(2)).sum::<f64>() / 3.0;
        let got = all.variance_along(&w).unwrap();
        assert!((got - var).abs() < 1e-12 * var, "{got} vs {var}");
        assert_eq!(all.mean().unwrap(), vec![1.5, 0.875, 0.375]);
        assert!(Moments::new(3, false).variance_along(&w).is_none());
        assert!(Moments::new(3, true).mean().is_none());
    }
}
