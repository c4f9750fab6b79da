//! The discrete LTI model x(k+1) = A x(k) + B u(k), y(k) = C x(k) + D u(k): validation,
//! simulation, Markov parameters, eigenvalues.

use nalgebra::{Complex, DMatrix, DVector};
use serde::{Deserialize, Serialize};

use crate::numeric::error::ModelError;
use crate::numeric::linalg::{ensure_shape, mat_mul_into};

/// A state-space model (A, B, C, D) with n states, m inputs and l outputs.
///
/// The fields are private so that every `StateSpace` has consistent shapes and finite
/// entries; build one with [`StateSpace::new`] or [`StateSpace::from_rows`].
#[derive(Debug, Clone, PartialEq)]
pub struct StateSpace {
    a: DMatrix<f64>,
    b: DMatrix<f64>,
    c: DMatrix<f64>,
    d: DMatrix<f64>,
}

/// Row-major nested-array form of a model, as in config and JSON output.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelRows {
    /// A, n×n.
    pub a: Vec<Vec<f64>>,
    /// B, n×m.
    pub b: Vec<Vec<f64>>,
    /// C, l×n.
    pub c: Vec<Vec<f64>>,
    /// D, l×m.
    pub d: Vec<Vec<f64>>,
}

/// Build a matrix from row-major nested rows, checking raggedness and finiteness.
///
/// # Errors
/// [`ModelError::Ragged`] or [`ModelError::NonFinite`].
pub fn matrix_from_rows(name: &str, rows: &[Vec<f64>]) -> Result<DMatrix<f64>, ModelError> {
    let ncols = rows.first().map_or(0, Vec::len);
    for (r, row) in rows.iter().enumerate() {
        if row.len() != ncols {
            return Err(ModelError::Ragged {
                name: name.to_string(),
                row: r,
                got: row.len(),
                want: ncols,
            });
        }
        if let Some(c) = row.iter().position(|v| !v.is_finite()) {
            return Err(ModelError::NonFinite {
                name: name.to_string(),
                row: r,
                col: c,
            });
        }
    }
    Ok(DMatrix::from_fn(rows.len(), ncols, |r, c| rows[r][c]))
}

/// Row-major nested rows of a matrix (for JSON).
pub fn matrix_to_rows(m: &DMatrix<f64>) -> Vec<Vec<f64>> {
    (0..m.nrows())
        .map(|r| (0..m.ncols()).map(|c| m[(r, c)]).collect())
        .collect()
}

fn check_shape(
    name: &'static str,
    m: &DMatrix<f64>,
    want_rows: usize,
    want_cols: usize,
) -> Result<(), ModelError> {
    if m.shape() != (want_rows, want_cols) {
        return Err(ModelError::Shape {
            name,
            got_rows: m.nrows(),
            got_cols: m.ncols(),
            want_rows,
            want_cols,
        });
    }
    Ok(())
}

fn check_finite(name: &'static str, m: &DMatrix<f64>) -> Result<(), ModelError> {
    for c in 0..m.ncols() {
        for r in 0..m.nrows() {
            if !m[(r, c)].is_finite() {
                return Err(ModelError::NonFinite {
                    name: name.to_string(),
                    row: r,
                    col: c,
                });
            }
        }
    }
    Ok(())
}

impl StateSpace {
    /// A model from its four matrices; n, m, l are taken from A (n×n), B (n×m), C (l×n).
    ///
    /// # Errors
    /// [`ModelError::Shape`] when D is not l×m or the others disagree,
    /// [`ModelError::Empty`] for a zero dimension, [`ModelError::NonFinite`] for NaN/∞.
    pub fn new(
        a: DMatrix<f64>,
        b: DMatrix<f64>,
        c: DMatrix<f64>,
        d: DMatrix<f64>,
    ) -> Result<Self, ModelError> {
        let n = a.nrows();
        let m = b.ncols();
        let l = c.nrows();
        if n == 0 || m == 0 || l == 0 {
            return Err(ModelError::Empty { n, m, l });
        }
        check_shape("A", &a, n, n)?;
        check_shape("B", &b, n, m)?;
        check_shape("C", &c, l, n)?;
        check_shape("D", &d, l, m)?;
        for (name, mat) in [("A", &a), ("B", &b), ("C", &c), ("D", &d)] {
            check_finite(name, mat)?;
        }
        Ok(Self { a, b, c, d })
    }

    /// A model from row-major nested arrays.
    ///
    /// # Errors
    /// As [`StateSpace::new`], plus [`ModelError::Ragged`].
    pub fn from_rows(rows: &ModelRows) -> Result<Self, ModelError> {
        Self::new(
            matrix_from_rows("A", &rows.a)?,
            matrix_from_rows("B", &rows.b)?,
            matrix_from_rows("C", &rows.c)?,
            matrix_from_rows("D", &rows.d)?,
        )
    }

    /// Row-major nested arrays of the four matrices.
    pub fn to_rows(&self) -> ModelRows {
        ModelRows {
            a: matrix_to_rows(&self.a),
            b: matrix_to_rows(&self.b),
            c: matrix_to_rows(&self.c),
            d: matrix_to_rows(&self.d),
        }
    }

    /// A zero model of the given size (used as a reusable output buffer).
    pub(crate) fn zeros(n: usize, m: usize, l: usize) -> Self {
        Self {
            a: DMatrix::zeros(n, n),
            b: DMatrix::zeros(n, m),
            c: DMatrix::zeros(l, n),
            d: DMatrix::zeros(l, m),
        }
    }

    /// Reshape the buffers in place (allocates only when the order changes).
    pub(crate) fn reshape(&mut self, n: usize, m: usize, l: usize) {
        ensure_shape(&mut self.a, n, n);
        ensure_shape(&mut self.b, n, m);
        ensure_shape(&mut self.c, l, n);
        ensure_shape(&mut self.d, l, m);
    }

    /// Mutable access for the identification, which writes all four in place.
    pub(crate) fn parts_mut(
        &mut self,
    ) -> (
        &mut DMatrix<f64>,
        &mut DMatrix<f64>,
        &mut DMatrix<f64>,
        &mut DMatrix<f64>,
    ) {
        (&mut self.a, &mut self.b, &mut self.c, &mut self.d)
    }

    /// Number of states n.
    pub fn n_states(&self) -> usize {
        self.a.nrows()
    }
    /// Number of inputs m.
    pub fn n_inputs(&self) -> usize {
        self.b.ncols()
    }
    /// Number of outputs l.
    pub fn n_outputs(&self) -> usize {
        self.c.nrows()
    }
    /// A (n×n).
    pub fn a(&self) -> &DMatrix<f64> {
        &self.a
    }
    /// B (n×m).
    pub fn b(&self) -> &DMatrix<f64> {
        &self.b
    }
    /// C (l×n).
    pub fn c(&self) -> &DMatrix<f64> {
        &self.c
    }
    /// D (l×m).
    pub fn d(&self) -> &DMatrix<f64> {
        &self.d
    }

    /// The same system in other state coordinates: (T A T⁻¹, T B, C T⁻¹, D).
    /// Returns `None` when `t` is not square of size n or is singular.
    pub fn similarity(&self, t: &DMatrix<f64>) -> Option<Self> {
        if t.shape() != self.a.shape() {
            return None;
        }
        let t_inv = t.clone().try_inverse()?;
        Self::new(
            t * &self.a * &t_inv,
            t * &self.b,
            &self.c * &t_inv,
            self.d.clone(),
        )
        .ok()
    }

    /// One step: writes y(k) = C x + D u into `y` and replaces x by A x + B u.
    /// `scratch` must have length n. Panics on wrong slice lengths (a programming error).
    pub fn step(&self, x: &mut DVector<f64>, u: &[f64], y: &mut [f64], scratch: &mut DVector<f64>) {
        let (n, m, l) = (self.n_states(), self.n_inputs(), self.n_outputs());
        assert!(u.len() == m && y.len() == l && x.len() == n && scratch.len() == n);
        for (r, yr) in y.iter_mut().enumerate() {
            let mut acc = 0.0;
            for c in 0..n {
                acc += self.c[(r, c)] * x[c];
            }
            for (c, uc) in u.iter().enumerate() {
                acc += self.d[(r, c)] * uc;
            }
            *yr = acc;
        }
        for r in 0..n {
            let mut acc = 0.0;
            for c in 0..n {
                acc += self.a[(r, c)] * x[c];
            }
            for (c, uc) in u.iter().enumerate() {
                acc += self.b[(r, c)] * uc;
            }
            scratch[r] = acc;
        }
        x.copy_from(scratch);
    }

    /// Simulate from `x0` over the inputs `u` (T rows of m); returns T rows of l outputs.
    pub fn simulate(&self, x0: &DVector<f64>, u: &[Vec<f64>]) -> Vec<Vec<f64>> {
        let mut x = x0.clone();
        let mut scratch = DVector::zeros(self.n_states());
        u.iter()
            .map(|uk| {
                let mut y = vec![0.0; self.n_outputs()];
                self.step(&mut x, uk, &mut y, &mut scratch);
                y
            })
            .collect()
    }

    /// Markov parameters h₀ = D, h_k = C A^(k−1) B for k = 1..=k_max (each l×m).
    pub fn markov(&self, k_max: usize) -> Markov {
        let mut out = Markov::new(self.n_outputs(), self.n_inputs(), k_max);
        let mut scratch = MarkovScratch::default();
        self.markov_into(&mut out, &mut scratch);
        out
    }

    /// [`StateSpace::markov`] into reused buffers: no allocation once the shapes settle.
    pub fn markov_into(&self, out: &mut Markov, scratch: &mut MarkovScratch) {
        let (n, m, l) = (self.n_states(), self.n_inputs(), self.n_outputs());
        out.reshape(l, m);
        ensure_shape(&mut scratch.x, n, m);
        ensure_shape(&mut scratch.next, n, m);
        out.h[0].copy_from(&self.d);
        scratch.x.copy_from(&self.b); // A^(k-1) B for k = 1
        for k in 1..out.h.len() {
            mat_mul_into(&mut out.h[k], &self.c, &scratch.x);
            mat_mul_into(&mut scratch.next, &self.a, &scratch.x);
            std::mem::swap(&mut scratch.x, &mut scratch.next);
        }
    }

    /// Eigenvalues of A, sorted by real part then imaginary part, both descending.
    pub fn eigenvalues(&self) -> Vec<Complex<f64>> {
        eigenvalues(&self.a)
    }

    /// Spectral radius of A (max |λ|).
    pub fn spectral_radius(&self) -> f64 {
        spectral_radius(&self.a)
    }
}

/// Eigenvalues of a square matrix, sorted by real part then imaginary part, descending.
pub fn eigenvalues(a: &DMatrix<f64>) -> Vec<Complex<f64>> {
    let mut ev: Vec<Complex<f64>> = a.complex_eigenvalues().iter().copied().collect();
    ev.sort_by(|x, y| y.re.total_cmp(&x.re).then(y.im.total_cmp(&x.im)));
    ev
}

/// Spectral radius max |λ| of a square matrix.
pub fn spectral_radius(a: &DMatrix<f64>) -> f64 {
    a.complex_eigenvalues()
        .iter()
        .map(|z| z.norm())
        .fold(0.0, f64::max)
}

/// Markov parameters h₀ … h_K of a model, each an l×m matrix.
#[derive(Debug, Clone, PartialEq)]
pub struct Markov {
    /// `h[k]` for k = 0..=K; `h[0]` = D.
    pub h: Vec<DMatrix<f64>>,
}

/// Scratch buffers for [`StateSpace::markov_into`].
#[derive(Debug, Clone, Default)]
pub struct MarkovScratch {
    x: DMatrix<f64>,
    next: DMatrix<f64>,
}

impl MarkovScratch {
    /// Scratch already shaped for models of n states and m inputs (so that even the first
    /// [`StateSpace::markov_into`] allocates nothing).
    pub fn for_model(n: usize, m: usize) -> Self {
        Self {
            x: DMatrix::zeros(n, m),
            next: DMatrix::zeros(n, m),
        }
    }
}

impl Markov {
    /// Zero Markov parameters h₀..h_K of an l×m system.
    pub fn new(l: usize, m: usize, k_max: usize) -> Self {
        Self {
            h: vec![DMatrix::zeros(l, m); k_max + 1],
        }
    }

    /// K, the index of the last parameter.
    pub fn k_max(&self) -> usize {
        self.h.len() - 1
    }

    fn reshape(&mut self, l: usize, m: usize) {
        for h in &mut self.h {
            ensure_shape(h, l, m);
        }
    }

    /// Row-major nested arrays, one l×m array per k (for JSON).
    pub fn to_rows(&self) -> Vec<Vec<Vec<f64>>> {
        self.h.iter().map(matrix_to_rows).collect()
    }

    /// Largest entry-wise difference over k = from..=K.
    pub fn max_abs_diff(&self, other: &Markov, from: usize) -> f64 {
        self.h
            .iter()
            .zip(&other.h)
            .skip(from)
            .map(|(a, b)| (a - b).amax())
            .fold(0.0, f64::max)
    }
}

/// The paper's nominal model (eq. 17): A = [[−0.2, 0.3], [1, 0]], B = [1, 0]ᵀ,
/// C = [1, −1], D = 0. The fixture of the tests, examples and benchmarks; its
/// excitation is [`crate::numeric::excitation::PAPER_INPUTS`].
pub fn paper_model() -> StateSpace {
    StateSpace::new(
        DMatrix::from_row_slice(2, 2, &[-0.2, 0.3, 1.0, 0.0]),
        DMatrix::from_row_slice(2, 1, &[1.0, 0.0]),
        DMatrix::from_row_slice(1, 2, &[1.0, -1.0]),
        DMatrix::zeros(1, 1),
    )
    // Invariant: fixed 2×2, 2×1, 1×2, 1×1 matrices of finite entries, a valid model.
    .expect("the paper model is well formed")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper() -> StateSpace {
        paper_model()
    }

    #[test]
    fn markov_of_paper_system() {
        let h = paper().markov(8);
        let want = [
            0.0, 1.0, -1.2, 0.54, -0.468, 0.2556, -0.19152, 0.114984, -0.0804528,
        ];
        for (k, w) in want.iter().enumerate() {
            assert!((h.h[k][(0, 0)] - w).abs() < 1e-15, "h{k}");
        }
    }

    #[test]
    fn eigenvalues_of_paper_system() {
        let ev = paper().eigenvalues();
        let root = 0.31f64.sqrt();
        assert!((ev[0].re - (-0.1 + root)).abs() < 1e-15);
        assert!((ev[1].re - (-0.1 - root)).abs() < 1e-15);
        assert!((paper().spectral_radius() - (0.1 + root)).abs() < 1e-15);
    }

    #[test]
    fn shapes_are_checked() {
        let err = StateSpace::new(
            DMatrix::zeros(2, 2),
            DMatrix::zeros(2, 1),
            DMatrix::zeros(1, 2),
            DMatrix::zeros(2, 1),
        )
        .unwrap_err();
        assert!(matches!(err, ModelError::Shape { name: "D", .. }), "{err}");
        let err = StateSpace::new(
            DMatrix::zeros(2, 3),
            DMatrix::zeros(2, 1),
            DMatrix::zeros(1, 2),
            DMatrix::zeros(1, 1),
        )
        .unwrap_err();
        assert!(matches!(err, ModelError::Shape { name: "A", .. }), "{err}");
        let mut a = DMatrix::zeros(2, 2);
        a[(1, 0)] = f64::NAN;
        let err = StateSpace::new(
            a,
            DMatrix::zeros(2, 1),
            DMatrix::zeros(1, 2),
            DMatrix::zeros(1, 1),
        )
        .unwrap_err();
        assert!(matches!(err, ModelError::NonFinite { row: 1, col: 0, .. }));
        let rows = ModelRows {
            a: vec![vec![1.0, 2.0], vec![3.0]],
            b: vec![],
            c: vec![],
            d: vec![],
        };
        assert!(matches!(
            StateSpace::from_rows(&rows),
            Err(ModelError::Ragged { row: 1, .. })
        ));
    }

    #[test]
    fn similarity_keeps_markov_parameters() {
        let t = DMatrix::from_row_slice(2, 2, &[2.0, 1.0, -0.5, 3.0]);
        let other = paper().similarity(&t).unwrap();
        assert!(paper().markov(10).max_abs_diff(&other.markov(10), 0) < 1e-14);
    }
}
