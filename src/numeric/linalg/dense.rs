//! faer's dense SVD (Householder bidiagonalisation, divide and conquer) and product on
//! nalgebra's column-major storage, for the batch path's large windows
//! ([`crate::numeric::ident::Identifier`]), where the one-sided Jacobi SVD costs tens of
//! milliseconds. faer allocates nothing in these calls: its scratch lives in a
//! [`DenseScratch`] that grows on first use and is kept.

use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::linalg::svd::{ComputeSvdVectors, SvdParams, svd, svd_scratch};
use faer::{Accum, MatMut, MatRef, Par, Spec};
use nalgebra::DMatrix;

/// faer's SVD reached its iteration limit (it then leaves no usable result).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NoConvergence;

/// Scratch memory of faer's decompositions, kept across calls: it is reallocated only
/// when a call needs more than every earlier one did.
#[derive(Default)]
pub struct DenseScratch {
    buf: Option<(StackReq, MemBuffer)>,
}

impl std::fmt::Debug for DenseScratch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DenseScratch")
            .field("req", &self.buf.as_ref().map(|(req, _)| *req))
            .finish()
    }
}

impl DenseScratch {
    /// A stack of at least `req`, grown (once per new maximum) if needed.
    fn stack(&mut self, req: StackReq) -> &mut MemStack {
        let grown = match &self.buf {
            Some((have, _)) if have.or(req) == *have => None,
            Some((have, _)) => Some(have.or(req)),
            None => Some(req),
        };
        if let Some(req) = grown {
            self.buf = Some((req, MemBuffer::new(req)));
        }
        let (_, buf) = self.buf.as_mut().expect("just sized");
        MemStack::new(buf)
    }
}

fn view(a: &DMatrix<f64>) -> MatRef<'_, f64> {
    MatRef::from_column_major_slice(a.as_slice(), a.nrows(), a.ncols())
}

fn view_mut(a: &mut DMatrix<f64>) -> MatMut<'_, f64> {
    let (rows, cols) = a.shape();
    MatMut::from_column_major_slice_mut(a.as_mut_slice(), rows, cols)
}

/// The singular values of `a` (rows × cols) into `s[..min(rows, cols)]`, nonincreasing,
/// and its left singular vectors into `u`: all `rows` of them when `u` is rows × rows
/// (an orthonormal basis of the null space of aᵀ completes the leading ones), the
/// leading min(rows, cols) when it is rows × min(rows, cols).
///
/// # Errors
/// [`NoConvergence`] when faer's bidiagonal SVD does not converge.
pub fn svd_left(
    a: &DMatrix<f64>,
    s: &mut [f64],
    u: &mut DMatrix<f64>,
    scratch: &mut DenseScratch,
) -> Result<(), NoConvergence> {
    let (rows, cols) = a.shape();
    let k = rows.min(cols);
    debug_assert!(s.len() >= k);
    debug_assert!(u.nrows() == rows && (u.ncols() == rows || u.ncols() == k));
    let which = if u.ncols() == rows {
        ComputeSvdVectors::Full
    } else {
        ComputeSvdVectors::Thin
    };
    let params: Spec<SvdParams, f64> = Default::default();
    let req = svd_scratch::<f64>(rows, cols, which, ComputeSvdVectors::No, Par::Seq, params);
    let stack = scratch.stack(req);
    let s = faer::ColMut::from_slice_mut(&mut s[..k]).as_diagonal_mut();
    svd(view(a), s, Some(view_mut(u)), None, Par::Seq, stack, params).map_err(|_| NoConvergence)
}

/// C = A B into C's storage (already A.nrows() × B.ncols()), by faer's product,
/// sequential; allocates nothing. Pass `.transpose()` views for Aᵀ or Bᵀ.
pub fn mat_mul_views(c: &mut DMatrix<f64>, a: MatRef<'_, f64>, b: MatRef<'_, f64>) {
    faer::linalg::matmul::matmul(view_mut(c), Accum::Replace, a, b, 1.0, Par::Seq);
}

/// The column-major view of rows `rows` and columns `cols` of `a`.
pub fn block(
    a: &DMatrix<f64>,
    rows: std::ops::Range<usize>,
    cols: std::ops::Range<usize>,
) -> MatRef<'_, f64> {
    view(a).submatrix(rows.start, cols.start, rows.len(), cols.len())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::numeric::linalg::tests::pseudo_random;

    #[test]
    fn svd_left_reconstructs_and_keeps_its_scratch() {
        let mut scratch = DenseScratch::default();
        for (rows, cols) in [(40usize, 25usize), (25, 40), (30, 30)] {
            let a = pseudo_random(rows, cols, 3);
            let k = rows.min(cols);
            let mut s = vec![0.0; k];
            let mut u = DMatrix::zeros(rows, rows);
            svd_left(&a, &mut s, &mut u, &mut scratch).unwrap();
            assert!(s.windows(2).all(|w| w[0] >= w[1]));
            // U orthogonal, and ‖Uᵀ A‖ row norms are the singular values.
            let utu = u.transpose() * &u;
            assert!((utu - DMatrix::<f64>::identity(rows, rows)).amax() < 1e-13);
            let ua = u.transpose() * &a;
            for (r, s) in s.iter().enumerate() {
                assert!((ua.row(r).norm() - s).abs() < 1e-12 * s.max(1.0));
            }
            for r in k..rows {
                assert!(ua.row(r).norm() < 1e-12);
            }
        }
        let before = scratch.buf.as_ref().map(|(req, _)| *req);
        let a = pseudo_random(30, 30, 4);
        let (mut s, mut u) = (vec![0.0; 30], DMatrix::zeros(30, 30));
        svd_left(&a, &mut s, &mut u, &mut scratch).unwrap();
        assert_eq!(before, scratch.buf.as_ref().map(|(req, _)| *req));
    }
}
