//! Fault residues (the paper's eq. 16): R_k = h_k(nominal) − h_k(identified), k = 1..K,
//! each l×m. They are zero (to rounding) for a healthy noise-free plant.

use nalgebra::DMatrix;

use crate::numeric::linalg::ensure_shape;
use crate::numeric::model::Markov;

/// Residues R₁..R_K; `r[k-1]` is R_k.
#[derive(Debug, Clone, PartialEq)]
pub struct Residue {
    /// R_k for k = 1..=K.
    pub r: Vec<DMatrix<f64>>,
}

impl Residue {
    /// Zero residues R₁..R_K of an l×m system.
    pub fn new(l: usize, m: usize, k_max: usize) -> Self {
        Self {
            r: vec![DMatrix::zeros(l, m); k_max],
        }
    }

    /// R_k = `nominal.h[k] − identified.h[k]` for k = 1..=K, in place.
    /// Panics if either holds fewer than K + 1 parameters (a programming error).
    pub fn compute_into(&mut self, nominal: &Markov, identified: &Markov) {
        for (k, rk) in self.r.iter_mut().enumerate() {
            let (hn, hi) = (&nominal.h[k + 1], &identified.h[k + 1]);
            ensure_shape(rk, hn.nrows(), hn.ncols());
            rk.copy_from(hn);
            *rk -= hi;
        }
    }

    /// R₁..R_K from two sets of Markov parameters.
    pub fn between(nominal: &Markov, identified: &Markov, k_max: usize) -> Self {
        let h1 = &nominal.h[1];
        let mut out = Self::new(h1.nrows(), h1.ncols(), k_max);
        out.compute_into(nominal, identified);
        out
    }

    /// All entries, k-major then row-major: the feature vector of the estimators.
    pub fn flatten_into(&self, out: &mut Vec<f64>) {
        out.clear();
        for rk in &self.r {
            for row in 0..rk.nrows() {
                out.extend((0..rk.ncols()).map(|c| rk[(row, c)]));
            }
        }
    }

    /// Largest |entry| over all k.
    pub fn max_abs(&self) -> f64 {
        self.r.iter().map(DMatrix::amax).fold(0.0, f64::max)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::numeric::model::StateSpace;

    #[test]
    fn residue_is_difference_of_markov_parameters() {
        let a = DMatrix::from_row_slice(2, 2, &[-0.2, 0.3, 1.0, 0.0]);
        let b = DMatrix::from_row_slice(2, 1, &[1.0, 0.0]);
        let c = DMatrix::from_row_slice(1, 2, &[1.0, -1.0]);
        let d = DMatrix::zeros(1, 1);
        let nominal = StateSpace::new(a.clone(), b.clone(), c.clone(), d.clone()).unwrap();
        let mut a_f = a.clone();
        a_f[(0, 0)] += 0.2;
        a_f[(0, 1)] += 0.2;
        let faulty = StateSpace::new(a_f, b, c, d).unwrap();
        let res = Residue::between(&nominal.markov(5), &faulty.markov(5), 5);
        // h2 = −1.2 + δ, so R₂ = −δ; h1 = CB does not change.
        assert!(res.r[0][(0, 0)].abs() < 1e-15);
        assert!((res.r[1][(0, 0)] + 0.2).abs() < 1e-15);
        let mut flat = Vec::new();
        res.flatten_into(&mut flat);
        assert_eq!(flat.len(), 5);
    }
}
