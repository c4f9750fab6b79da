//! Small dense kernels that work in caller-owned buffers, so that the per-sample path
//! allocates nothing: Householder triangularisation and a one-sided Jacobi SVD (batch
//! path), and column-major slice kernels (module `kernels`: products, Gram–Schmidt,
//! Cholesky, a small symmetric eigen-solver) for the tracked path, which hand the
//! products of plant-sized windows to the register-tiled AVX-512 / AVX2 kernels of
//! module `blocked`.
//!
//! nalgebra's own `SVD` allocates its factors on every call; these kernels are a few dozen
//! lines, accurate to the last digits (one-sided Jacobi has high relative accuracy), and
//! fast at the sizes identification uses (a few dozen columns). Above that (plant-sized
//! windows, H with hundreds of rows) the batch path takes faer's SVD instead (module
//! `dense`), with its scratch kept in the caller's workspace.

use nalgebra::{DMatrix, DVector};

mod blocked;
pub mod dense;
mod eigen_update;
mod kernels;
mod tridiagonal;

pub use eigen_update::UpdatedEigen;
pub use kernels::{
    axpy, cholesky, cholesky_solve, dot_fast, gemv_sub, gemv_t, gram, mat_mul, mat_mul_lower,
    mat_tmul, orthonormalize, orthonormalize_scratch, project_out, symmetric_eigen,
    symmetric_eigenvalues,
};
pub use tridiagonal::{
    EigenScratch, ORTHOGONAL_CLUSTER, symmetric_eigen_largest, symmetric_eigen_top,
};

/// The largest dimension for which nalgebra's `gemm` multiplies by itself (nalgebra 0.35,
/// `SMALL_DIM` in `base/blas_uninit.rs`): when every dimension of a product exceeds it,
/// nalgebra hands it to `matrixmultiply`, which allocates a packing buffer per call.
const NALGEBRA_SMALL: usize = 5;

/// C ← A B into C's existing storage (C already `A.nrows() × B.ncols()`), allocating
/// nothing at any size: nalgebra's `gemm` where it multiplies by itself (small products,
/// its speed there), [`mat_mul`] where nalgebra would hand the product to
/// `matrixmultiply`.
pub(crate) fn mat_mul_into(c: &mut DMatrix<f64>, a: &DMatrix<f64>, b: &DMatrix<f64>) {
    let (rows, inner, cols) = (a.nrows(), a.ncols(), b.ncols());
    if rows.min(inner).min(cols) > NALGEBRA_SMALL {
        mat_mul(
            c.as_mut_slice(),
            a.as_slice(),
            b.as_slice(),
            rows,
            inner,
            cols,
        );
    } else {
        c.gemm(1.0, a, b, 0.0);
    }
}

/// The next number of a deterministic pseudo-random sequence (Knuth's 64-bit LCG,
/// the top 53 bits), uniform in [−0.5, 0.5): start vectors and probes that must not
/// depend on the data or on a random source.
pub(crate) fn lcg_uniform(state: &mut u64) -> f64 {
    *state = state
        .wrapping_mul(6_364_136_223_846_793_005)
        .wrapping_add(1_442_695_040_888_963_407);
    ((*state >> 11) as f64 / (1u64 << 53) as f64) - 0.5
}

/// Resize `m` to `rows`x`cols` only if its shape differs (the only allocation here).
pub fn ensure_shape(m: &mut DMatrix<f64>, rows: usize, cols: usize) {
    if m.shape() != (rows, cols) {
        *m = DMatrix::zeros(rows, cols);
    }
}

/// Resize `v` to `len` only if its length differs.
pub fn ensure_len(v: &mut DVector<f64>, len: usize) {
    if v.len() != len {
        *v = DVector::zeros(len);
    }
}

/// Householder triangularisation in place: on return the upper triangle of the first
/// `min(rows, cols)` rows of `a` holds R with A = Q R, and everything below is zero.
/// Q is not formed (only R is needed: Aᵀ A = Rᵀ R).
pub fn householder_r(a: &mut DMatrix<f64>) {
    let (rows, cols) = a.shape();
    for k in 0..rows.min(cols) {
        let norm = (k..rows).map(|r| a[(r, k)] * a[(r, k)]).sum::<f64>().sqrt();
        if norm == 0.0 {
            continue;
        }
        let x0 = a[(k, k)];
        let alpha = if x0 >= 0.0 { -norm } else { norm };
        // v = x - alpha e1, kept in column k; ‖v‖² = 2 norm (norm + |x0|).
        a[(k, k)] = x0 - alpha;
        let v_norm2 = 2.0 * norm * (norm + x0.abs());
        for c in (k + 1)..cols {
            let dot: f64 = (k..rows).map(|r| a[(r, k)] * a[(r, c)]).sum();
            let tau = 2.0 * dot / v_norm2;
            for r in k..rows {
                a[(r, c)] -= tau * a[(r, k)];
            }
        }
        a[(k, k)] = alpha;
        for r in (k + 1)..rows {
            a[(r, k)] = 0.0;
        }
    }
}

/// Outcome of [`jacobi_svd`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct JacobiReport {
    /// Sweeps used.
    pub sweeps: usize,
    /// Whether the off-diagonal criterion was met within the sweep limit.
    pub converged: bool,
}

impl JacobiReport {
    /// The report of two SVDs together: the most sweeps, and converged if both did.
    pub fn and(self, other: JacobiReport) -> JacobiReport {
        JacobiReport {
            sweeps: self.sweeps.max(other.sweeps),
            converged: self.converged && other.converged,
        }
    }
}

/// Maximum number of Jacobi sweeps (quadratic convergence needs 6-10 in practice).
const MAX_SWEEPS: usize = 60;

/// One-sided (Hestenes) Jacobi SVD of the top `rows` rows of `g`.
///
/// Plane rotations are applied to the columns of G until they are mutually orthogonal:
/// G V = W with WᵀW = Σ². On return `g` holds W (columns sorted by decreasing norm),
/// `v` the orthogonal V, and `s` the column norms σ₁ ≥ σ₂ ≥ … (so G = (WΣ⁻¹) Σ Vᵀ).
/// The left singular vectors of Gᵀ are the columns of V: this is how the identification
/// gets the full U of a wide matrix H from the triangular factor of Hᵀ.
///
/// `v` and `s` must already have `cols` columns/entries (see [`ensure_shape`]).
///
/// Its ~85 lines are one sweep loop kept whole: the rotation and the final ordering are
/// functions of their own, and what remains is the convergence test that needs both.
pub fn jacobi_svd(
    g: &mut DMatrix<f64>,
    rows: usize,
    v: &mut DMatrix<f64>,
    s: &mut DVector<f64>,
) -> JacobiReport {
    let cols = g.ncols();
    debug_assert!(rows <= g.nrows());
    debug_assert_eq!(v.shape(), (cols, cols));
    debug_assert_eq!(s.len(), cols);
    v.fill_with_identity();
    let ld = g.nrows();
    let gs = g.as_mut_slice();
    let vs = v.as_mut_slice();
    let col = |c: usize| c * ld..c * ld + rows;
    // LAPACK's dgesvj uses the same kind of tolerance: sqrt(rows)·eps.
    let tol = (rows.max(1) as f64).sqrt() * f64::EPSILON;
    // Squared column norms, kept up to date through the rotations and refreshed each
    // sweep so that rounding does not drift.
    for c in 0..cols {
        s[c] = dot(&gs[col(c)], &gs[col(c)]);
    }
    let frob2: f64 = s.iter().sum();
    // Below eps²·‖G‖_F a column is zero for every purpose: a wide or rank-deficient G
    // drives its extra columns there (each rotation against a larger column moves their
    // content into it), and their direction is then pure rounding that no rotation could
    // make orthogonal. Every larger column is still rotated against every other: small
    // but meaningful singular values (1e-15·s₁ for the exponentially growing data of an
    // unstable plant) need their vectors cleaned of the null columns' noise.
    let zero = frob2 * f64::EPSILON.powi(4);
    let mut report = JacobiReport {
        sweeps: 0,
        converged: cols < 2,
    };
    for sweep in 0..MAX_SWEEPS {
        let mut rotated = false;
        for p in 0..cols.saturating_sub(1) {
            // de Rijk's pivoting: the largest remaining column goes first.
            let mut best = p;
            for c in (p + 1)..cols {
                if s[c] > s[best] {
                    best = c;
                }
            }
            if best != p {
                s.swap_rows(p, best);
                swap_ranges(gs, col(p), col(best));
                swap_ranges(vs, p * cols..(p + 1) * cols, best * cols..(best + 1) * cols);
            }
            for q in (p + 1)..cols {
                let (alpha, beta) = (s[p], s[q]);
                if alpha.min(beta) <= zero {
                    continue;
                }
                let gamma = dot(&gs[col(p)], &gs[col(q)]);
                if gamma == 0.0 || gamma.abs() <= tol * (alpha * beta).sqrt() {
                    continue;
                }
                rotated = true;
                let (c, sn, t) = jacobi_rotation(alpha, beta, gamma);
                rotate(gs, col(p), col(q), c, sn);
                rotate(
                    vs,
                    p * cols..(p + 1) * cols,
                    q * cols..(q + 1) * cols,
                    c,
                    sn,
                );
                // The rotation moves t·γ of squared norm from column p to column q.
                s[p] = alpha - t * gamma;
                s[q] = beta + t * gamma;
            }
        }
        report.sweeps = sweep + 1;
        for c in 0..cols {
            s[c] = dot(&gs[col(c)], &gs[col(c)]);
        }
        if !rotated {
            report.converged = true;
            break;
        }
    }
    for c in 0..cols {
        s[c] = s[c].sqrt();
    }
    sort_by_decreasing_norm(g, v, s);
    report
}

/// Selection sort of the columns of `g` and `v` by decreasing `s`, swapping whole
/// columns (cols is small).
fn sort_by_decreasing_norm(g: &mut DMatrix<f64>, v: &mut DMatrix<f64>, s: &mut DVector<f64>) {
    let cols = s.len();
    for k in 0..cols {
        let mut best = k;
        for c in (k + 1)..cols {
            if s[c] > s[best] {
                best = c;
            }
        }
        if best != k {
            s.swap_rows(k, best);
            g.swap_columns(k, best);
            v.swap_columns(k, best);
        }
    }
}

/// The Jacobi rotation (c, s, t = s/c) that makes two columns of squared norms α, β and
/// inner product γ ≠ 0 orthogonal (Golub & Van Loan, Algorithm 8.4.1).
#[inline]
fn jacobi_rotation(alpha: f64, beta: f64, gamma: f64) -> (f64, f64, f64) {
    let zeta = (beta - alpha) / (2.0 * gamma);
    let t = zeta.signum() / (zeta.abs() + (1.0 + zeta * zeta).sqrt());
    let c = 1.0 / (1.0 + t * t).sqrt();
    (c, c * t, t)
}

fn swap_ranges(data: &mut [f64], p: std::ops::Range<usize>, q: std::ops::Range<usize>) {
    let (head, tail) = data.split_at_mut(q.start);
    head[p].swap_with_slice(&mut tail[..q.end - q.start]);
}

fn dot(x: &[f64], y: &[f64]) -> f64 {
    x.iter().zip(y).map(|(a, b)| a * b).sum()
}

/// Columns (p, q) ← (c·p − s·q, s·p + c·q), given as index ranges of one slice (p < q).
fn rotate(data: &mut [f64], p: std::ops::Range<usize>, q: std::ops::Range<usize>, c: f64, s: f64) {
    let (head, tail) = data.split_at_mut(q.start);
    let xp = &mut head[p];
    let xq = &mut tail[..q.end - q.start];
    for (a, b) in xp.iter_mut().zip(xq.iter_mut()) {
        let (u, w) = (*a, *b);
        *a = c * u - s * w;
        *b = s * u + c * w;
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A seeded pseudo-random matrix with entries in [−0.5, 0.5).
    pub(crate) fn pseudo_random(rows: usize, cols: usize, seed: u64) -> DMatrix<f64> {
        // A tiny LCG is enough for a kernel test and keeps it independent of rand.
        let mut state = seed.wrapping_mul(6364136223846793005).wrapping_add(1);
        DMatrix::from_fn(rows, cols, |_, _| {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 11) as f64 / (1u64 << 53) as f64) - 0.5
        })
    }

    #[test]
    fn jacobi_matches_nalgebra_singular_values_and_reconstructs() {
        for (rows, cols, seed) in [(7, 4, 1), (4, 7, 2), (16, 16, 3), (30, 9, 4)] {
            let a = pseudo_random(rows, cols, seed);
            let mut g = a.clone();
            let mut v = DMatrix::zeros(cols, cols);
            let mut s = DVector::zeros(cols);
            let rep = jacobi_svd(&mut g, rows, &mut v, &mut s);
            assert!(rep.converged, "{rep:?}");
            let reference = a.clone().svd(false, false).singular_values;
            for k in 0..rows.min(cols) {
                // Backward-stable SVDs agree to a few eps times the largest singular value.
                assert!((s[k] - reference[k]).abs() < 1e-13 * reference[0], "{k}");
            }
            // V orthogonal and A V = W.
            let vtv = v.transpose() * &v;
            assert!((vtv - DMatrix::identity(cols, cols)).amax() < 1e-13);
            assert!((&a * &v - &g).amax() < 1e-13);
            for k in 1..cols {
                assert!(s[k - 1] >= s[k]);
            }
        }
    }

    #[test]
    fn householder_r_preserves_gram_matrix() {
        let a = pseudo_random(20, 6, 9);
        let mut r = a.clone();
        householder_r(&mut r);
        for row in 6..20 {
            for col in 0..6 {
                assert_eq!(r[(row, col)], 0.0);
            }
        }
        for row in 0..6 {
            for col in 0..row {
                assert_eq!(r[(row, col)], 0.0);
            }
        }
        let gram = a.transpose() * &a;
        let gram_r = r.transpose() * &r;
        assert!((gram - gram_r).amax() < 1e-13);
    }

    #[test]
    fn householder_r_handles_wide_and_zero_columns() {
        let mut a = pseudo_random(3, 5, 11);
        a.column_mut(1).fill(0.0);
        let reference = a.transpose() * &a;
        householder_r(&mut a);
        assert!((a.transpose() * &a - reference).amax() < 1e-14);
    }
}
