//! Column-major slice kernels of the tracked path. A matrix is a `&[f64]` of `rows · cols`
//! values, column c at `c·rows..(c+1)·rows`.
//!
//! The products are register-blocked (4 rows × 4 columns of the result kept in local
//! arrays that the compiler maps onto SIMD registers) and written without reassociating
//! a single running sum, so that they vectorise without fast-math. Every kernel is
//! `#[inline(always)]`: the tracker's AVX2 entry points (`#[target_feature(enable =
//! "avx2")]` in `ident::tracker`, chosen at run time) get them compiled for that width.
//! Above [`blocked::LARGE`] multiply–adds (plant sizes, not the paper's), the products and
//! the Gram–Schmidt hand over to the tiled AVX2/FMA kernels of [`blocked`] where the CPU
//! has them.

use super::blocked;
pub use super::blocked::orthonormalize_scratch;

/// x · y with four partial sums (a different rounding order than a plain loop).
#[inline(always)]
pub fn dot_fast(x: &[f64], y: &[f64]) -> f64 {
    let len = x.len().min(y.len());
    let (x, y) = (&x[..len], &y[..len]);
    let split = len - len % 4;
    let mut acc = [0.0f64; 4];
    for (a, b) in x[..split].chunks_exact(4).zip(y[..split].chunks_exact(4)) {
        for t in 0..4 {
            acc[t] += a[t] * b[t];
        }
    }
    let mut tail = 0.0;
    for k in split..len {
        tail += x[k] * y[k];
    }
    (acc[0] + acc[2]) + (acc[1] + acc[3]) + tail
}

/// y ← y + α x.
#[inline(always)]
pub fn axpy(alpha: f64, x: &[f64], y: &mut [f64]) {
    for (yi, xi) in y.iter_mut().zip(x) {
        *yi += alpha * xi;
    }
}

/// C ← A B with A `rows × inner`, B `inner × cols`, C `rows × cols`.
#[inline(always)]
pub fn mat_mul(c: &mut [f64], a: &[f64], b: &[f64], rows: usize, inner: usize, cols: usize) {
    mat_mul_from(c, a, b, rows, inner, cols, |_| 0);
}

/// C ← A L with L `n × n` lower triangular, its upper part zero (as [`cholesky`] leaves
/// it): a tile of columns j..j+w sums k ≥ j, so it reads a few entries above the
/// diagonal, and the columns after the last full tile only k ≥ their own index.
#[inline(always)]
pub fn mat_mul_lower(c: &mut [f64], a: &[f64], l: &[f64], rows: usize, n: usize) {
    mat_mul_from(c, a, l, rows, n, n, |j| j);
}

/// C ← A B where column j of B is zero above row `first(j)` (non-decreasing in j).
#[inline(always)]
fn mat_mul_from(
    c: &mut [f64],
    a: &[f64],
    b: &[f64],
    rows: usize,
    inner: usize,
    cols: usize,
    first: impl Fn(usize) -> usize,
) {
    #[cfg(target_arch = "x86_64")]
    if rows * inner * cols >= blocked::LARGE && blocked::available() {
        // SAFETY: the CPU has AVX2 and FMA (checked just above).
        unsafe { blocked::mat_mul(c, a, b, (rows, inner, cols), first, false) };
        return;
    }
    let a = &a[..rows * inner];
    let b = &b[..inner * cols];
    let c = &mut c[..rows * cols];
    let rows4 = rows - rows % 4;
    let mut j = 0;
    while j + 4 <= cols {
        let k0 = first(j);
        let bj = [
            &b[j * inner..(j + 1) * inner],
            &b[(j + 1) * inner..(j + 2) * inner],
            &b[(j + 2) * inner..(j + 3) * inner],
            &b[(j + 3) * inner..(j + 4) * inner],
        ];
        let mut i = 0;
        while i < rows4 {
            let mut acc = [[0.0f64; 4]; 4];
            for k in k0..inner {
                let ak = &a[k * rows + i..k * rows + i + 4];
                for jj in 0..4 {
                    let bkj = bj[jj][k];
                    for ii in 0..4 {
                        acc[jj][ii] += ak[ii] * bkj;
                    }
                }
            }
            for jj in 0..4 {
                c[(j + jj) * rows + i..(j + jj) * rows + i + 4].copy_from_slice(&acc[jj]);
            }
            i += 4;
        }
        for i in rows4..rows {
            for jj in 0..4 {
                let mut s = 0.0;
                for k in k0..inner {
                    s += a[k * rows + i] * bj[jj][k];
                }
                c[(j + jj) * rows + i] = s;
            }
        }
        j += 4;
    }
    while j < cols {
        let k0 = first(j);
        let cj = &mut c[j * rows..(j + 1) * rows];
        cj.fill(0.0);
        for k in k0..inner {
            axpy(b[j * inner + k], &a[k * rows..(k + 1) * rows], cj);
        }
        j += 1;
    }
}

/// out\[i\] ← q_iᵀ z for the first `k` columns of Q (`rows × ≥k`).
#[inline(always)]
pub fn gemv_t(out: &mut [f64], q: &[f64], z: &[f64], rows: usize, k: usize) {
    let rows4 = rows - rows % 4;
    let z = &z[..rows];
    let mut i = 0;
    while i + 4 <= k {
        let cols = [
            &q[i * rows..(i + 1) * rows],
            &q[(i + 1) * rows..(i + 2) * rows],
            &q[(i + 2) * rows..(i + 3) * rows],
            &q[(i + 3) * rows..(i + 4) * rows],
        ];
        let mut acc = [[0.0f64; 4]; 4];
        let mut t = 0;
        while t < rows4 {
            let zt = &z[t..t + 4];
            for c in 0..4 {
                let qc = &cols[c][t..t + 4];
                for lane in 0..4 {
                    acc[c][lane] += qc[lane] * zt[lane];
                }
            }
            t += 4;
        }
        for c in 0..4 {
            let mut s = (acc[c][0] + acc[c][2]) + (acc[c][1] + acc[c][3]);
            for t in rows4..rows {
                s += cols[c][t] * z[t];
            }
            out[i + c] = s;
        }
        i += 4;
    }
    while i < k {
        out[i] = dot_fast(&q[i * rows..(i + 1) * rows], z);
        i += 1;
    }
}

/// z ← z − Σ_{i<k} coef\[i\] q_i.
#[inline(always)]
pub fn gemv_sub(z: &mut [f64], q: &[f64], coef: &[f64], rows: usize, k: usize) {
    let z = &mut z[..rows];
    let mut i = 0;
    while i + 4 <= k {
        let (c0, c1, c2, c3) = (coef[i], coef[i + 1], coef[i + 2], coef[i + 3]);
        let q0 = &q[i * rows..(i + 1) * rows];
        let q1 = &q[(i + 1) * rows..(i + 2) * rows];
        let q2 = &q[(i + 2) * rows..(i + 3) * rows];
        let q3 = &q[(i + 3) * rows..(i + 4) * rows];
        for t in 0..rows {
            z[t] -= (c0 * q0[t] + c1 * q1[t]) + (c2 * q2[t] + c3 * q3[t]);
        }
        i += 4;
    }
    while i < k {
        axpy(-coef[i], &q[i * rows..(i + 1) * rows], z);
        i += 1;
    }
}

/// C ← Aᵀ B with A `rows × ca`, B `rows × cb`, C `ca × cb`.
#[inline(always)]
pub fn mat_tmul(c: &mut [f64], a: &[f64], b: &[f64], rows: usize, ca: usize, cb: usize) {
    #[cfg(target_arch = "x86_64")]
    if rows * ca * cb >= blocked::LARGE && blocked::available() {
        // SAFETY: the CPU has AVX2 and FMA (checked just above).
        unsafe { blocked::mat_tmul(c, a, b, (rows, ca, cb), false) };
        return;
    }
    for j in 0..cb {
        gemv_t(
            &mut c[j * ca..(j + 1) * ca],
            a,
            &b[j * rows..(j + 1) * rows],
            rows,
            ca,
        );
    }
}

/// C ← Aᵀ B for a product known to be symmetric (`n × n`; A, B `rows × n`): the upper
/// triangle is computed and mirrored.
#[inline(always)]
pub fn gram(c: &mut [f64], a: &[f64], b: &[f64], rows: usize, n: usize) {
    #[cfg(target_arch = "x86_64")]
    if rows * n * n >= blocked::LARGE && blocked::available() {
        // SAFETY: the CPU has AVX2 and FMA (checked just above).
        unsafe { blocked::mat_tmul(c, a, b, (rows, n, n), true) };
        for j in 0..n {
            for i in 0..j {
                c[i * n + j] = c[j * n + i];
            }
        }
        return;
    }
    for j in 0..n {
        gemv_t(
            &mut c[j * n..j * n + j + 1],
            a,
            &b[j * rows..(j + 1) * rows],
            rows,
            j + 1,
        );
        for i in 0..j {
            c[i * n + j] = c[j * n + i];
        }
    }
}

/// The second Gram–Schmidt pass is skipped when the first kept more than 1/√2 of the
/// norm (Daniel, Gragg, Kaufman & Stewart): the result is then orthogonal to working
/// precision already.
pub(crate) const REORTHOGONALIZE_BELOW: f64 = std::f64::consts::FRAC_1_SQRT_2;

/// Orthonormalise the `cols` columns of `z` (`rows × cols`) into `q` by classical
/// Gram–Schmidt with selective reorthogonalisation, keeping the column order (so that
/// repeated `q ← orth(G q)` is simultaneous iteration). `c` is scratch of `cols` values;
/// given [`orthonormalize_scratch`]`(cols)` at plant sizes, the block version
/// ([`blocked::orthonormalize`], same results to rounding) runs on CPUs with AVX2 and FMA.
/// Returns false when a column loses all but `1e-10` of its norm to the ones before it
/// (numerically rank deficient); `q` is then unusable.
#[inline(always)]
pub fn orthonormalize(q: &mut [f64], z: &[f64], rows: usize, cols: usize, c: &mut [f64]) -> bool {
    #[cfg(target_arch = "x86_64")]
    if rows * cols * cols >= blocked::LARGE
        && c.len() >= orthonormalize_scratch(cols)
        && blocked::available()
    {
        // SAFETY: the CPU has AVX2 and FMA (checked just above); c is large enough.
        return unsafe { blocked::orthonormalize(q, z, rows, cols, c) };
    }
    q[..rows * cols].copy_from_slice(&z[..rows * cols]);
    for k in 0..cols {
        let (done, rest) = q.split_at_mut(k * rows);
        if !project_out(&mut rest[..rows], done, rows, k, c) {
            return false;
        }
    }
    true
}

/// v ← (I − Q Qᵀ) v (Q `rows × cols`, orthonormal), normalised; false if nothing but
/// `1e-10` of v is left.
#[inline(always)]
pub fn project_out(v: &mut [f64], q: &[f64], rows: usize, cols: usize, coef: &mut [f64]) -> bool {
    let original = dot_fast(v, v).sqrt();
    if !(original > 0.0 && original.is_finite()) {
        return false;
    }
    let (mut before, mut after) = (original, original);
    for _pass in 0..2 {
        gemv_t(coef, q, v, rows, cols);
        gemv_sub(v, q, coef, rows, cols);
        after = dot_fast(v, v).sqrt();
        if after > REORTHOGONALIZE_BELOW * before {
            break;
        }
        before = after;
    }
    if after.is_nan() || after <= 1e-10 * original {
        return false;
    }
    let inv = 1.0 / after;
    for x in v.iter_mut() {
        *x *= inv;
    }
    true
}

/// Cholesky factor L (lower, column-major, upper part zeroed) of the symmetric `n × n`
/// matrix `a`: A = L Lᵀ. Returns false if A is not numerically positive definite.
#[inline(always)]
pub fn cholesky(l: &mut [f64], a: &[f64], n: usize) -> bool {
    if n >= CHOLESKY_UNROLLED {
        return cholesky_unrolled(l, a, n);
    }
    l[..n * n].fill(0.0);
    for j in 0..n {
        let mut d = a[j * n + j];
        for k in 0..j {
            d -= l[k * n + j] * l[k * n + j];
        }
        if d.is_nan() || d <= 0.0 {
            return false;
        }
        let djj = d.sqrt();
        l[j * n + j] = djj;
        let inv = 1.0 / djj;
        // Column j below the diagonal: a[j+1.., j] − Σ_k l[j+1.., k] l[j, k].
        let (left, right) = l.split_at_mut(j * n);
        let lj = &mut right[j + 1..n];
        lj.copy_from_slice(&a[j * n + j + 1..(j + 1) * n]);
        for k in 0..j {
            let ljk = left[k * n + j];
            axpy(-ljk, &left[k * n + j + 1..(k + 1) * n], lj);
        }
        for x in lj.iter_mut() {
            *x *= inv;
        }
    }
    true
}

/// From this size [`cholesky`] updates each column by four earlier ones at a time (one
/// pass over the column per four instead of one per column); below it the order of the
/// sums is the plain one's, bit for bit as before.
const CHOLESKY_UNROLLED: usize = 32;

/// [`cholesky`] for n ≥ [`CHOLESKY_UNROLLED`]: column j of L is
/// a[j.., j] − Σ_k L[j.., k] L[j, k], the sum taken over four columns k per pass.
#[inline(always)]
fn cholesky_unrolled(l: &mut [f64], a: &[f64], n: usize) -> bool {
    l[..n * n].fill(0.0);
    for j in 0..n {
        let (left, right) = l.split_at_mut(j * n);
        let lj = &mut right[j..n];
        lj.copy_from_slice(&a[j * n + j..(j + 1) * n]);
        let mut k = 0;
        while k + 4 <= j {
            let (c0, c1, c2, c3) = (
                left[k * n + j],
                left[(k + 1) * n + j],
                left[(k + 2) * n + j],
                left[(k + 3) * n + j],
            );
            let q0 = &left[k * n + j..(k + 1) * n];
            let q1 = &left[(k + 1) * n + j..(k + 2) * n];
            let q2 = &left[(k + 2) * n + j..(k + 3) * n];
            let q3 = &left[(k + 3) * n + j..(k + 4) * n];
            for t in 0..lj.len() {
                lj[t] -= (c0 * q0[t] + c1 * q1[t]) + (c2 * q2[t] + c3 * q3[t]);
            }
            k += 4;
        }
        while k < j {
            axpy(-left[k * n + j], &left[k * n + j..(k + 1) * n], lj);
            k += 1;
        }
        let d = lj[0];
        if d.is_nan() || d <= 0.0 {
            return false;
        }
        let djj = d.sqrt();
        lj[0] = djj;
        let inv = 1.0 / djj;
        for x in lj[1..].iter_mut() {
            *x *= inv;
        }
    }
    true
}

/// x ← (L Lᵀ)⁻¹ x for the Cholesky factor L of [`cholesky`].
#[inline(always)]
pub fn cholesky_solve(l: &[f64], x: &mut [f64], n: usize) {
    // L y = x, column-oriented.
    for k in 0..n {
        x[k] /= l[k * n + k];
        let xk = x[k];
        let (_, tail) = x.split_at_mut(k + 1);
        axpy(-xk, &l[k * n + k + 1..(k + 1) * n], tail);
    }
    // Lᵀ x = y, row-oriented over the columns of L.
    for i in (0..n).rev() {
        let s = dot_fast(&l[i * n + i + 1..(i + 1) * n], &x[i + 1..n]);
        x[i] = (x[i] - s) / l[i * n + i];
    }
}

/// Eigenvalues of the symmetric `n × n` matrix `a` (destroyed), in decreasing order, into
/// `w`: closed forms for n ≤ 3 (the 3 × 3 one trigonometric, absolute accuracy ~eps·‖A‖),
/// cyclic Jacobi beyond (`v`, n × n, is then its scratch).
pub fn symmetric_eigenvalues(a: &mut [f64], n: usize, v: &mut [f64], w: &mut [f64]) {
    match n {
        0 => {}
        1 => w[0] = a[0],
        2 => {
            let (p, q, c) = (a[0], a[2], a[3]);
            let mean = 0.5 * (p + c);
            let radius = (0.5 * (p - c)).hypot(q);
            w[0] = mean + radius;
            w[1] = mean - radius;
        }
        3 => {
            let (a11, a22, a33) = (a[0], a[4], a[8]);
            let (a12, a13, a23) = (a[3], a[6], a[7]);
            let off = a12 * a12 + a13 * a13 + a23 * a23;
            if off == 0.0 {
                w[..3].copy_from_slice(&[a11, a22, a33]);
                w[..3].sort_by(|x, y| y.total_cmp(x));
                return;
            }
            let q = (a11 + a22 + a33) / 3.0;
            let (b11, b22, b33) = (a11 - q, a22 - q, a33 - q);
            let p = ((b11 * b11 + b22 * b22 + b33 * b33 + 2.0 * off) / 6.0).sqrt();
            let det = b11 * (b22 * b33 - a23 * a23) - a12 * (a12 * b33 - a23 * a13)
                + a13 * (a12 * a23 - b22 * a13);
            let half = (det / (2.0 * p * p * p)).clamp(-1.0, 1.0);
            let phi = half.acos() / 3.0;
            let l1 = q + 2.0 * p * phi.cos();
            let l3 = q + 2.0 * p * (phi + 2.0 * std::f64::consts::FRAC_PI_3).cos();
            w[0] = l1;
            w[1] = 3.0 * q - l1 - l3;
            w[2] = l3;
        }
        _ => {
            symmetric_eigen(a, n, v, w);
        }
    }
}

/// (eps/4)²: the squared ratio below which [`symmetric_eigen`] leaves an off-diagonal
/// entry alone.
const NEGLIGIBLE: f64 = (f64::EPSILON / 4.0) * (f64::EPSILON / 4.0);

/// Eigen-decomposition of the symmetric `n × n` matrix `a` (destroyed) by cyclic Jacobi:
/// on return `w` holds the eigenvalues in decreasing order and the columns of `v` the
/// eigenvectors. Returns the sweeps used (at most 50).
pub fn symmetric_eigen(a: &mut [f64], n: usize, v: &mut [f64], w: &mut [f64]) -> usize {
    v[..n * n].fill(0.0);
    for k in 0..n {
        v[k * n + k] = 1.0;
    }
    let mut sweeps = 0;
    for _ in 0..50 {
        let mut off = 0.0;
        let mut diag = 0.0;
        for j in 0..n {
            diag += a[j * n + j] * a[j * n + j];
            for i in 0..j {
                off += a[j * n + i] * a[j * n + i];
            }
        }
        if off == 0.0 || off <= (f64::EPSILON * f64::EPSILON) * diag {
            break;
        }
        sweeps += 1;
        let mut rotated = false;
        for p in 0..n {
            for q in (p + 1)..n {
                let apq = a[q * n + p];
                let (app, aqq) = (a[p * n + p], a[q * n + q]);
                // Negligible against its diagonal (below eps · √|a_pp a_qq|, so that
                // zeroing it moves the eigenvalues by less than rounding): no rotation.
                // Nearly diagonal matrices (a warm start) skip most pairs this way.
                if apq == 0.0 || apq * apq <= NEGLIGIBLE * (app * aqq).abs() {
                    continue;
                }
                let theta = (aqq - app) / (2.0 * apq);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                rotated = true;
                // A ← Jᵀ A J with J the rotation in the (p, q) plane.
                for k in 0..n {
                    let (akp, akq) = (a[p * n + k], a[q * n + k]);
                    a[p * n + k] = c * akp - s * akq;
                    a[q * n + k] = s * akp + c * akq;
                }
                for k in 0..n {
                    let (apk, aqk) = (a[k * n + p], a[k * n + q]);
                    a[k * n + p] = c * apk - s * aqk;
                    a[k * n + q] = s * apk + c * aqk;
                }
                for k in 0..n {
                    let (vkp, vkq) = (v[p * n + k], v[q * n + k]);
                    v[p * n + k] = c * vkp - s * vkq;
                    v[q * n + k] = s * vkp + c * vkq;
                }
            }
        }
        if !rotated {
            break;
        }
    }
    for k in 0..n {
        w[k] = a[k * n + k];
    }
    // Selection sort by decreasing eigenvalue, swapping eigenvector columns.
    for k in 0..n {
        let mut best = k;
        for c in (k + 1)..n {
            if w[c] > w[best] {
                best = c;
            }
        }
        if best != k {
            w.swap(k, best);
            for r in 0..n {
                v.swap(k * n + r, best * n + r);
            }
        }
    }
    sweeps
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::numeric::linalg::tests::pseudo_random;
    use nalgebra::{DMatrix, DVector};

    #[test]
    fn products_match_nalgebra_for_every_remainder() {
        for (rows, inner, cols) in [(7, 5, 3), (16, 16, 10), (4, 4, 4), (9, 6, 5), (1, 3, 7)] {
            let a = pseudo_random(rows, inner, 21 + rows as u64);
            let b = pseudo_random(inner, cols, 22 + cols as u64);
            let mut c = vec![0.0; rows * cols];
            mat_mul(&mut c, a.as_slice(), b.as_slice(), rows, inner, cols);
            assert!((DMatrix::from_vec(rows, cols, c) - &a * &b).amax() < 1e-14);
            let d = pseudo_random(rows, cols, 23);
            let mut e = vec![0.0; inner * cols];
            mat_tmul(&mut e, a.as_slice(), d.as_slice(), rows, inner, cols);
            assert!((DMatrix::from_vec(inner, cols, e) - a.transpose() * &d).amax() < 1e-14);
            let mut g = vec![0.0; inner * inner];
            gram(&mut g, a.as_slice(), a.as_slice(), rows, inner);
            assert!((DMatrix::from_vec(inner, inner, g) - a.transpose() * &a).amax() < 1e-14);
        }
        let a = pseudo_random(9, 6, 5);
        let l = pseudo_random(6, 6, 6).lower_triangle();
        let mut c = vec![0.0; 54];
        // The columns after the last full tile do not read above the diagonal.
        let mut l_dirty = l.clone();
        l_dirty[(0, 5)] = f64::NAN;
        mat_mul_lower(&mut c, a.as_slice(), l_dirty.as_slice(), 9, 6);
        assert!((DMatrix::from_vec(9, 6, c) - &a * &l).amax() < 1e-14);
    }

    #[test]
    fn orthonormalize_keeps_the_column_spaces_nested() {
        for (rows, cols) in [(9, 4), (16, 10), (5, 5)] {
            let z = pseudo_random(rows, cols, 31);
            let mut q = vec![0.0; rows * cols];
            let mut c = vec![0.0; cols];
            assert!(orthonormalize(&mut q, z.as_slice(), rows, cols, &mut c));
            let qm = DMatrix::from_vec(rows, cols, q.clone());
            assert!((qm.transpose() * &qm - DMatrix::identity(cols, cols)).amax() < 1e-15);
            // Z = Q R with R upper triangular: Qᵀ Z is upper triangular.
            let r = qm.transpose() * &z;
            for j in 0..cols {
                for i in (j + 1)..cols {
                    assert!(r[(i, j)].abs() < 1e-14, "({i}, {j})");
                }
            }
            // A repeated column is refused.
            let mut dup = z.as_slice().to_vec();
            let first: Vec<f64> = dup[..rows].to_vec();
            dup[rows..2 * rows].copy_from_slice(&first);
            assert!(!orthonormalize(&mut q, &dup, rows, cols, &mut c));
        }
        // Nearly dependent columns need the second pass: still orthogonal.
        let mut z = pseudo_random(12, 3, 8);
        for t in 0..12 {
            z[(t, 2)] = z[(t, 0)] + 1e-9 * z[(t, 2)];
        }
        let (mut q, mut c) = (vec![0.0; 36], vec![0.0; 3]);
        assert!(orthonormalize(&mut q, z.as_slice(), 12, 3, &mut c));
        let qm = DMatrix::from_vec(12, 3, q);
        assert!((qm.transpose() * &qm - DMatrix::identity(3, 3)).amax() < 1e-15);
    }

    #[test]
    fn project_out_leaves_the_complement() {
        let z = pseudo_random(10, 4, 61);
        let (mut q, mut c) = (vec![0.0; 40], vec![0.0; 4]);
        assert!(orthonormalize(&mut q, z.as_slice(), 10, 4, &mut c));
        let mut v = pseudo_random(10, 1, 62).as_slice().to_vec();
        assert!(project_out(&mut v, &q, 10, 4, &mut c));
        let qm = DMatrix::from_vec(10, 4, q.clone());
        let vm = DVector::from_column_slice(&v);
        assert!((qm.transpose() * &vm).amax() < 1e-15);
        assert!((vm.norm() - 1.0).abs() < 1e-15);
        // A vector inside span(Q) leaves nothing.
        let mut inside = q[..10].to_vec();
        assert!(!project_out(&mut inside, &q, 10, 4, &mut c));
    }

    #[test]
    fn cholesky_solves_and_refuses_indefinite() {
        let a = pseudo_random(7, 5, 41);
        let spd = a.transpose() * &a;
        let mut l = vec![0.0; 25];
        assert!(cholesky(&mut l, spd.as_slice(), 5));
        let lm = DMatrix::from_vec(5, 5, l.clone());
        assert!((&lm * lm.transpose() - &spd).amax() < 1e-14);
        let rhs = [1.0, -2.0, 0.5, 3.0, 0.25];
        let mut x = rhs;
        cholesky_solve(&l, &mut x, 5);
        let back = &spd * DVector::from_column_slice(&x);
        for k in 0..5 {
            assert!((back[k] - rhs[k]).abs() < 1e-11);
        }
        let mut indefinite = spd.clone();
        indefinite[(2, 2)] = -1.0;
        assert!(!cholesky(&mut l, indefinite.as_slice(), 5));
    }

    #[test]
    fn closed_form_eigenvalues_match_jacobi() {
        for n in 1..=4 {
            for seed in 0..20u64 {
                let a = pseudo_random(n + 2, n, 70 + seed);
                let mut sym = a.transpose() * &a;
                if seed == 0 && n > 1 {
                    sym = DMatrix::from_diagonal(&DVector::from_fn(n, |k, _| (k + 1) as f64));
                }
                let mut work = sym.as_slice().to_vec();
                let (mut v, mut w) = (vec![0.0; n * n], vec![0.0; n]);
                symmetric_eigen(&mut work, n, &mut v, &mut w);
                let mut work2 = sym.as_slice().to_vec();
                let mut w2 = vec![0.0; n];
                symmetric_eigenvalues(&mut work2, n, &mut v, &mut w2);
                for k in 0..n {
                    assert!(
                        (w[k] - w2[k]).abs() <= 1e-13 * w[0].abs().max(1e-300),
                        "n={n} {k}"
                    );
                }
            }
        }
    }

    #[test]
    fn symmetric_eigen_matches_nalgebra() {
        let a = pseudo_random(8, 6, 51);
        let sym = a.transpose() * &a;
        let mut work = sym.as_slice().to_vec();
        let (mut v, mut w) = (vec![0.0; 36], vec![0.0; 6]);
        symmetric_eigen(&mut work, 6, &mut v, &mut w);
        let mut reference: Vec<f64> = sym
            .clone()
            .symmetric_eigenvalues()
            .iter()
            .copied()
            .collect();
        reference.sort_by(|x, y| y.total_cmp(x));
        for k in 0..6 {
            assert!((w[k] - reference[k]).abs() < 1e-13 * reference[0], "{k}");
        }
        let vm = DMatrix::from_vec(6, 6, v);
        let lam = DMatrix::from_diagonal(&DVector::from_column_slice(&w));
        assert!((&sym * &vm - &vm * lam).amax() < 1e-12 * reference[0]);
    }
}
