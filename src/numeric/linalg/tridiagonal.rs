//! The dominant eigenpairs of a symmetric matrix through its tridiagonal form: Householder
//! tridiagonalization (n³ multiply-adds), every eigenvalue by implicit QL (O(n²)), and
//! only the k wanted eigenvectors by inverse iteration on the tridiagonal matrix,
//! re-orthogonalized within clusters of close eigenvalues, then transformed back (k n²).
//!
//! This is the EISPACK route (tred1, tql1, tinvit, trbak1), for when a few eigenvectors of
//! a matrix of several dozen rows are needed: cyclic Jacobi costs ~6n³ per sweep and needs
//! several sweeps, so at n = 91 (the intersection of a 3-input window with i = 14) it was
//! three quarters of a window's time. The accuracy is the same as Jacobi's for the
//! quantities used (eigenvalues to ~eps‖A‖, eigenvectors to ~eps‖A‖/gap).

use super::kernels::{axpy, dot_fast, mat_mul, mat_tmul};

/// Buffers of [`symmetric_eigen_top`] for matrices up to `n × n` and up to `vectors`
/// eigenvectors.
#[derive(Debug, Clone)]
pub struct EigenScratch {
    n: usize,
    vectors: usize,
    /// Diagonal, off-diagonal and the reflectors' scalars of the tridiagonal form.
    diag: Vec<f64>,
    off: Vec<f64>,
    tau: Vec<f64>,
    /// A v and the rank-two update's second vector, during the reduction.
    p: Vec<f64>,
    /// The LU factors of T − σI (reciprocal pivots, two superdiagonals, multipliers, row
    /// swaps).
    u0: Vec<f64>,
    u1: Vec<f64>,
    u2: Vec<f64>,
    mult: Vec<f64>,
    swapped: Vec<bool>,
    /// One eigenvector of T during inverse iteration.
    x: Vec<f64>,
    /// The back-transformation's blocks: Y, T, a column of T's recurrence, V's rows,
    /// Yᵀ V, T Yᵀ V and Y T Yᵀ V.
    wy: Vec<f64>,
    wt: Vec<f64>,
    ww: Vec<f64>,
    wv: Vec<f64>,
    w1: Vec<f64>,
    w2: Vec<f64>,
    wp: Vec<f64>,
}

impl EigenScratch {
    /// Buffers for matrices up to `n × n` and up to `vectors` eigenvectors.
    pub fn new(n: usize, vectors: usize) -> Self {
        let vectors = vectors.min(n);
        let block = BLOCK.min(n);
        Self {
            n,
            vectors,
            diag: vec![0.0; n],
            off: vec![0.0; n],
            tau: vec![0.0; n],
            p: vec![0.0; n],
            u0: vec![0.0; n],
            u1: vec![0.0; n],
            u2: vec![0.0; n],
            mult: vec![0.0; n],
            swapped: vec![false; n],
            x: vec![0.0; n],
            wy: vec![0.0; n * block],
            wt: vec![0.0; block * block],
            ww: vec![0.0; block],
            wv: vec![0.0; n * vectors],
            w1: vec![0.0; block * vectors],
            w2: vec![0.0; block * vectors],
            wp: vec![0.0; n * vectors],
        }
    }
}

/// Most implicit-QL iterations per eigenvalue before giving up.
const MAX_QL_ITERATIONS: usize = 60;
/// Inverse-iteration steps per eigenvector: with a shift accurate to eps‖T‖ the first
/// grows the wanted component by ~1/eps, the second removes what the start vector's
/// other components left.
const INVERSE_STEPS: usize = 2;
/// EISPACK tinvit's cluster width: eigenvalues closer than 10⁻³ ‖A‖ have their
/// eigenvectors made orthogonal to each other, and all come out orthonormal to ~eps·10³.
pub const ORTHOGONAL_CLUSTER: f64 = 1e-3;

/// Every eigenvalue of the symmetric `n × n` matrix `a` (column-major; destroyed) in
/// decreasing order into `w[..n]`, and the eigenvectors of the `k` largest into the columns
/// of `v` (n × k). Eigenvalues closer than `cluster · ‖A‖` form a cluster whose vectors are
/// made orthogonal to each other; vectors of eigenvalues further apart are orthogonal to
/// ~eps/`cluster` ([`ORTHOGONAL_CLUSTER`]: to ~eps·10³; a smaller `cluster` is cheaper
/// when many vectors are wanted and the caller orthonormalizes them itself — their span
/// is as accurate either way). False when the QL iteration did not converge or `a` is not
/// finite (the caller then uses [`super::symmetric_eigen`]).
///
/// # Panics
/// When `n` or `k` exceed the scratch's sizes or the buffers are too short (programming
/// errors).
#[allow(clippy::too_many_arguments)]
pub fn symmetric_eigen_top(
    a: &mut [f64],
    n: usize,
    k: usize,
    cluster: f64,
    w: &mut [f64],
    v: &mut [f64],
    s: &mut EigenScratch,
) -> bool {
    eigen_dispatch(a, n, k, cluster, w, v, s, true)
}

/// [`symmetric_eigen_top`] where only the `k` largest eigenvalues are wanted (into
/// `w[..k]`, decreasing; the rest of `w` is scratch): for k ≤ n/4 they come from
/// bisection on Sturm counts, the k bisections run side by side (independent chains of
/// divisions, in vectors), instead of all n by implicit QL, whose chain of square roots
/// and divisions is latency-bound.
///
/// # Panics
/// As [`symmetric_eigen_top`].
#[allow(clippy::too_many_arguments)]
pub fn symmetric_eigen_largest(
    a: &mut [f64],
    n: usize,
    k: usize,
    cluster: f64,
    w: &mut [f64],
    v: &mut [f64],
    s: &mut EigenScratch,
) -> bool {
    eigen_dispatch(a, n, k, cluster, w, v, s, false)
}

/// [`eigen_top`] compiled for AVX2 and FMA where the CPU has them (`all`: every
/// eigenvalue by QL, else only the k largest by bisection where k ≤ n/4).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn eigen_dispatch(
    a: &mut [f64],
    n: usize,
    k: usize,
    cluster: f64,
    w: &mut [f64],
    v: &mut [f64],
    s: &mut EigenScratch,
    all: bool,
) -> bool {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
        // SAFETY: the CPU supports AVX2 and FMA (checked just above).
        return unsafe { eigen_top_avx2(a, n, k, cluster, w, v, s, all) };
    }
    eigen_top(a, n, k, cluster, w, v, s, all)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
fn eigen_top_avx2(
    a: &mut [f64],
    n: usize,
    k: usize,
    cluster: f64,
    w: &mut [f64],
    v: &mut [f64],
    s: &mut EigenScratch,
    all: bool,
) -> bool {
    eigen_top(a, n, k, cluster, w, v, s, all)
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn eigen_top(
    a: &mut [f64],
    n: usize,
    k: usize,
    cluster: f64,
    w: &mut [f64],
    v: &mut [f64],
    s: &mut EigenScratch,
    all: bool,
) -> bool {
    assert!(
        n <= s.n
            && k <= n
            && k <= s.vectors
            && a.len() >= n * n
            && w.len() >= n
            && v.len() >= n * k
    );
    if n == 0 {
        return true;
    }
    tridiagonalize(a, n, s);
    if all || 4 * k > n {
        // Eigenvalues of T, from copies of its diagonals.
        w[..n].copy_from_slice(&s.diag[..n]);
        s.u0[..n].copy_from_slice(&s.off[..n]);
        if !tridiagonal_eigenvalues(&mut w[..n], &mut s.u0[..n]) {
            return false;
        }
        w[..n].sort_by(|x, y| y.total_cmp(x));
    } else if !largest_by_bisection(n, k, &mut w[..k], s) {
        return false;
    }
    let norm = (0..n)
        .map(|i| {
            s.diag[i].abs()
                + if i + 1 < n { s.off[i].abs() } else { 0.0 }
                + if i > 0 { s.off[i - 1].abs() } else { 0.0 }
        })
        .fold(0.0, f64::max);
    if !norm.is_finite() {
        return false;
    }
    if norm == 0.0 {
        // The zero matrix: any orthonormal vectors.
        v[..n * k].fill(0.0);
        for c in 0..k {
            v[c * n + c] = 1.0;
        }
        return true;
    }
    let floor = f64::EPSILON * norm.max(f64::MIN_POSITIVE);
    let mut group_start = 0;
    let mut shift_prev = f64::INFINITY;
    for c in 0..k {
        if c > 0 && w[c - 1] - w[c] > cluster * norm {
            group_start = c;
        }
        // Equal (or rounding-equal) eigenvalues get shifts apart by eps‖T‖, so that the
        // factorizations differ.
        let mut shift = w[c];
        if c > group_start && shift_prev - shift < floor {
            shift = shift_prev - floor;
        }
        shift_prev = shift;
        factor_shifted(n, shift, floor, s);
        let mut seed = 0x9e37_79b9_7f4a_7c15_u64 ^ (c as u64);
        for x in s.x[..n].iter_mut() {
            *x = super::lcg_uniform(&mut seed);
        }
        for _ in 0..INVERSE_STEPS {
            solve_shifted(n, s);
            // Orthogonal to the cluster's vectors found so far (in T's coordinates, kept
            // in v's columns until the back-transformation at the end).
            for _pass in 0..2 {
                for o in group_start..c {
                    let vo = &v[o * n..(o + 1) * n];
                    let dot = dot_fast(vo, &s.x[..n]);
                    axpy(-dot, vo, &mut s.x[..n]);
                }
            }
            let norm_x = dot_fast(&s.x[..n], &s.x[..n]).sqrt();
            if !(norm_x > 0.0 && norm_x.is_finite()) {
                return false;
            }
            for x in s.x[..n].iter_mut() {
                *x /= norm_x;
            }
        }
        v[c * n..(c + 1) * n].copy_from_slice(&s.x[..n]);
    }
    back_transform(a, n, k, v, s);
    true
}

/// Reflectors applied together by [`back_transform`].
const BLOCK: usize = 16;

/// v ← H₀ H₁ … H_(n−3) v for the k columns of v (n × k), in blocks of [`BLOCK`]
/// reflectors from the last: P = H_j … H_(j+b−1) = I − Y T Yᵀ (compact WY, LAPACK's
/// dlarft), so that each block is two products (Yᵀ V and Y (T Yᵀ V)) on the tiled kernels
/// instead of 2k level-1 sweeps per reflector.
#[inline(always)]
fn back_transform(a: &[f64], n: usize, k: usize, v: &mut [f64], s: &mut EigenScratch) {
    let reflectors = n.saturating_sub(2);
    let mut end = reflectors;
    while end > 0 {
        let start = end.saturating_sub(BLOCK);
        let b = end - start;
        // Rows start+1..n are touched: m of them.
        let m = n - start - 1;
        // Y (m × b): reflector start+t has its 1 at row t, zeros above.
        let y = &mut s.wy[..m * b];
        y.fill(0.0);
        for t in 0..b {
            let j = start + t;
            let col = &mut y[t * m..(t + 1) * m];
            col[t] = 1.0;
            col[t + 1..].copy_from_slice(&a[j * n + j + 2..(j + 1) * n]);
        }
        // T (b × b, upper): T[t,t] = τ_t, T[0:t, t] = −τ_t T[0:t, 0:t] Y[:, 0:t]ᵀ Y[:, t].
        let tt = &mut s.wt[..b * b];
        tt.fill(0.0);
        for t in 0..b {
            let tau = s.tau[start + t];
            let (head, col) = y.split_at(t * m);
            let col = &col[..m];
            for i in 0..t {
                s.ww[i] = -tau * dot_fast(&head[i * m..(i + 1) * m], col);
            }
            for i in 0..t {
                let mut acc = 0.0;
                for q in i..t {
                    acc += tt[q * b + i] * s.ww[q];
                }
                tt[t * b + i] = acc;
            }
            tt[t * b + t] = tau;
        }
        // Vs = V[start+1.., :] (m × k, contiguous), W = Yᵀ Vs, W ← T W, Vs ← Vs − Y W.
        let vs = &mut s.wv[..m * k];
        for c in 0..k {
            vs[c * m..(c + 1) * m].copy_from_slice(&v[c * n + start + 1..(c + 1) * n]);
        }
        mat_tmul(&mut s.w1[..b * k], y, vs, m, b, k);
        mat_mul(&mut s.w2[..b * k], tt, &s.w1[..b * k], b, b, k);
        mat_mul(&mut s.wp[..m * k], y, &s.w2[..b * k], m, b, k);
        for c in 0..k {
            let dst = &mut v[c * n + start + 1..(c + 1) * n];
            for (d, (x, p)) in dst
                .iter_mut()
                .zip(vs[c * m..(c + 1) * m].iter().zip(&s.wp[c * m..(c + 1) * m]))
            {
                *d = x - p;
            }
        }
        end = start;
    }
}

/// A = Q T Qᵀ by Householder reflections H_j = I − τ_j v_j v_jᵀ from the left and right
/// (LAPACK's dsytd2, lower, on full storage so that every update is a column axpy): T's
/// diagonals into `s.diag`, `s.off`; v_j below the diagonal of column j of `a` (its first
/// entry, 1, implicit).
#[inline(always)]
fn tridiagonalize(a: &mut [f64], n: usize, s: &mut EigenScratch) {
    for j in 0..n.saturating_sub(2) {
        let m = n - j - 1;
        let (head, trailing) = a.split_at_mut((j + 1) * n);
        let x = &mut head[j * n + j + 1..(j + 1) * n];
        let alpha = x[0];
        let tail_norm = dot_fast(&x[1..], &x[1..]).sqrt();
        if tail_norm == 0.0 {
            s.tau[j] = 0.0;
            s.off[j] = alpha;
            continue;
        }
        let beta = -alpha.signum() * alpha.hypot(tail_norm);
        let tau = (beta - alpha) / beta;
        let inv = 1.0 / (alpha - beta);
        for v in x[1..].iter_mut() {
            *v *= inv;
        }
        x[0] = 1.0;
        s.tau[j] = tau;
        s.off[j] = beta;
        // p = τ A22 v, then w = p − (τ/2)(pᵀv) v, A22 ← A22 − v wᵀ − w vᵀ.
        let p = &mut s.p[..m];
        p.fill(0.0);
        for c in 0..m {
            axpy(tau * x[c], &trailing[c * n + j + 1..c * n + n], p);
        }
        let k = -0.5 * tau * dot_fast(p, x);
        axpy(k, x, p);
        for c in 0..m {
            let col = &mut trailing[c * n + j + 1..c * n + n];
            let (vc, wc) = (x[c], p[c]);
            for ((ai, vi), wi) in col.iter_mut().zip(x.iter()).zip(p.iter()) {
                *ai -= vi * wc + wi * vc;
            }
        }
        // The reduced column: β in the subdiagonal (kept in `off`), v below it.
        x[0] = 1.0;
    }
    for i in 0..n {
        s.diag[i] = a[i * n + i];
    }
    // Columns 0..n−3 hold reflectors (their subdiagonals were set above); the last
    // subdiagonal entry is A's own.
    if n >= 2 {
        s.off[n - 2] = a[(n - 2) * n + n - 1];
    }
    s.off[n - 1] = 0.0;
    for j in n.saturating_sub(2)..n {
        s.tau[j] = 0.0;
    }
}

/// Most bisection steps: from the Gershgorin interval to eps‖T‖ takes ~53.
const MAX_BISECTION_STEPS: usize = 120;

/// The k largest eigenvalues of T (`s.diag`, `s.off`) into `w` (decreasing), by
/// bisection on Sturm counts to eps‖T‖ (LAPACK dlaebz's count, with its pivot floor),
/// the k intervals halved side by side. Uses `s.u0` (e²), `s.u1`, `s.u2` (the intervals),
/// `s.mult` (the midpoints), `s.x` (the pivots) and `s.p` (the counts). False if T is
/// not finite.
#[inline(always)]
fn largest_by_bisection(n: usize, k: usize, w: &mut [f64], s: &mut EigenScratch) -> bool {
    let (d, e) = (&s.diag[..n], &s.off[..n]);
    let (mut gl, mut gu, mut e2_max) = (f64::INFINITY, f64::NEG_INFINITY, 0.0f64);
    for i in 0..n {
        let below = if i > 0 { e[i - 1].abs() } else { 0.0 };
        let above = if i + 1 < n { e[i].abs() } else { 0.0 };
        gl = gl.min(d[i] - below - above);
        gu = gu.max(d[i] + below + above);
        s.u0[i] = if i + 1 < n { e[i] * e[i] } else { 0.0 };
        e2_max = e2_max.max(s.u0[i]);
    }
    if !(gl.is_finite() && gu.is_finite() && e2_max.is_finite()) {
        return false;
    }
    let t_norm = gl.abs().max(gu.abs());
    let pivmin = f64::MIN_POSITIVE * e2_max.max(1.0);
    let tol = (2.0 * f64::EPSILON * t_norm).max(pivmin);
    let widen = 2.0 * f64::EPSILON * t_norm + 2.0 * pivmin;
    let (lo, hi) = (&mut s.u1[..k], &mut s.u2[..k]);
    lo.fill(gl - widen);
    hi.fill(gu + widen);
    let (mid, q, count) = (&mut s.mult[..k], &mut s.x[..k], &mut s.p[..k]);
    let e2 = &s.u0[..n];
    for _ in 0..MAX_BISECTION_STEPS {
        let mut open = false;
        for j in 0..k {
            mid[j] = 0.5 * (lo[j] + hi[j]);
            open |= hi[j] - lo[j] > tol;
        }
        if !open {
            break;
        }
        // Sturm counts: eigenvalues of T below each midpoint.
        for j in 0..k {
            let mut t = d[0] - mid[j];
            if t.abs() < pivmin {
                t = -pivmin;
            }
            q[j] = t;
            count[j] = if t < 0.0 { 1.0 } else { 0.0 };
        }
        for i in 1..n {
            let (di, e2i) = (d[i], e2[i - 1]);
            for j in 0..k {
                let mut t = (di - mid[j]) - e2i / q[j];
                if t.abs() < pivmin {
                    t = -pivmin;
                }
                q[j] = t;
                count[j] += if t < 0.0 { 1.0 } else { 0.0 };
            }
        }
        // The j-th largest is below the midpoint iff at least n − j eigenvalues are.
        for j in 0..k {
            if count[j] >= (n - j) as f64 {
                hi[j] = mid[j];
            } else {
                lo[j] = mid[j];
            }
        }
    }
    for j in 0..k {
        w[j] = 0.5 * (lo[j] + hi[j]);
    }
    true
}

/// Eigenvalues of the symmetric tridiagonal matrix (diagonal `d`, off-diagonal `e`,
/// e[i] between rows i and i + 1; both destroyed) by implicit QL with Wilkinson shifts
/// (Numerical Recipes' tqli without the vectors); into `d`, unordered.
#[inline(always)]
fn tridiagonal_eigenvalues(d: &mut [f64], e: &mut [f64]) -> bool {
    let n = d.len();
    if n == 0 {
        return true;
    }
    e[n - 1] = 0.0;
    for l in 0..n {
        let mut iterations = 0;
        loop {
            let mut m = l;
            while m + 1 < n {
                let dd = d[m].abs() + d[m + 1].abs();
                if e[m].abs() <= f64::EPSILON * dd {
                    break;
                }
                m += 1;
            }
            if m == l {
                break;
            }
            iterations += 1;
            if iterations > MAX_QL_ITERATIONS {
                return false;
            }
            let mut g = (d[l + 1] - d[l]) / (2.0 * e[l]);
            let mut r = hypot(g, 1.0);
            g = d[m] - d[l] + e[l] / (g + r.copysign(g));
            let (mut s, mut c, mut p) = (1.0, 1.0, 0.0);
            let mut i = m;
            let mut underflow = false;
            while i > l {
                i -= 1;
                let f = s * e[i];
                let b = c * e[i];
                r = hypot(f, g);
                e[i + 1] = r;
                if r == 0.0 {
                    d[i + 1] -= p;
                    e[m] = 0.0;
                    underflow = true;
                    break;
                }
                s = f / r;
                c = g / r;
                g = d[i + 1] - p;
                r = (d[i] - g) * s + 2.0 * c * b;
                p = s * r;
                d[i + 1] = g + p;
                g = c * r - b;
            }
            if underflow {
                continue;
            }
            d[l] -= p;
            e[l] = g;
            e[m] = 0.0;
        }
        if !d[l].is_finite() {
            return false;
        }
    }
    true
}

/// √(x² + y²) without libm's care where neither square can overflow or underflow (the
/// QL sweep calls it O(n²) times; libm's hypot was a tenth of a window's time).
#[inline(always)]
fn hypot(x: f64, y: f64) -> f64 {
    let big = x.abs().max(y.abs());
    if big > 1e-150 && big < 1e150 {
        (x * x + y * y).sqrt()
    } else {
        x.hypot(y)
    }
}

/// LU factors of T − σI with partial pivoting (row i swapped with i + 1 where the
/// subdiagonal is larger); zero pivots replaced by `floor`.
fn factor_shifted(n: usize, shift: f64, floor: f64, s: &mut EigenScratch) {
    // Row i of the working matrix: (lower, u0, u1, u2) at columns (i−1, i, i+1, i+2).
    let mut diag = s.diag[0] - shift;
    let mut sup = if n > 1 { s.off[0] } else { 0.0 };
    let mut sup2 = 0.0;
    for i in 0..n {
        if i + 1 == n {
            s.u0[i] = 1.0 / if diag == 0.0 { floor } else { diag };
            s.u1[i] = 0.0;
            s.u2[i] = 0.0;
            s.swapped[i] = false;
            s.mult[i] = 0.0;
            break;
        }
        let below = s.off[i];
        let next_diag = s.diag[i + 1] - shift;
        let next_sup = if i + 2 < n { s.off[i + 1] } else { 0.0 };
        if below.abs() > diag.abs() {
            // Swap rows i and i + 1.
            s.swapped[i] = true;
            s.u0[i] = 1.0 / below;
            s.u1[i] = next_diag;
            s.u2[i] = next_sup;
            let m = diag / below;
            s.mult[i] = m;
            diag = sup - m * next_diag;
            sup = sup2 - m * next_sup;
            sup2 = 0.0;
        } else {
            s.swapped[i] = false;
            let pivot = if diag == 0.0 { floor } else { diag };
            s.u0[i] = 1.0 / pivot;
            s.u1[i] = sup;
            s.u2[i] = sup2;
            let m = below / pivot;
            s.mult[i] = m;
            diag = next_diag - m * sup;
            sup = next_sup - m * sup2;
            sup2 = 0.0;
        }
    }
}

/// x ← (T − σI)⁻¹ x with the factors of [`factor_shifted`].
fn solve_shifted(n: usize, s: &mut EigenScratch) {
    let x = &mut s.x[..n];
    for i in 0..n.saturating_sub(1) {
        if s.swapped[i] {
            x.swap(i, i + 1);
        }
        x[i + 1] -= s.mult[i] * x[i];
    }
    for i in (0..n).rev() {
        let mut acc = x[i];
        if i + 1 < n {
            acc -= s.u1[i] * x[i + 1];
        }
        if i + 2 < n {
            acc -= s.u2[i] * x[i + 2];
        }
        x[i] = acc * s.u0[i];
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::{DMatrix, DVector};

    use super::*;
    use crate::numeric::linalg::symmetric_eigen;
    use crate::numeric::linalg::tests::pseudo_random;

    fn check(sym: &DMatrix<f64>, k: usize) {
        let n = sym.nrows();
        let mut work = sym.as_slice().to_vec();
        let (mut jv, mut jw) = (vec![0.0; n * n], vec![0.0; n]);
        symmetric_eigen(&mut work, n, &mut jv, &mut jw);
        // Both entry points: all eigenvalues, and only the k largest.
        for all in [true, false] {
            check_one(sym, k, &jw, all);
        }
    }

    fn check_one(sym: &DMatrix<f64>, k: usize, jw: &[f64], all: bool) {
        let n = sym.nrows();
        let mut a = sym.as_slice().to_vec();
        let (mut w, mut v) = (vec![0.0; n], vec![0.0; n * k]);
        let mut s = EigenScratch::new(n + 3, k);
        let entry = if all {
            symmetric_eigen_top
        } else {
            symmetric_eigen_largest
        };
        assert!(entry(
            &mut a,
            n,
            k,
            ORTHOGONAL_CLUSTER,
            &mut w,
            &mut v,
            &mut s
        ));
        let scale = jw.iter().fold(0.0f64, |m, x| m.max(x.abs())).max(1e-300);
        for c in 0..if all { n } else { k } {
            assert!(
                (w[c] - jw[c]).abs() <= 1e-13 * scale,
                "n={n} eigenvalue {c}: {} vs {}",
                w[c],
                jw[c]
            );
        }
        let vm = DMatrix::from_column_slice(n, k, &v);
        let lam = DMatrix::from_diagonal(&DVector::from_column_slice(&w[..k]));
        let residual = (sym * &vm - &vm * lam).amax();
        assert!(
            residual <= 1e-12 * scale,
            "n={n} k={k}: residual {residual:e}"
        );
        let orth = (vm.transpose() * &vm - DMatrix::identity(k, k)).amax();
        assert!(orth <= 1e-12, "n={n} k={k}: orthogonality {orth:e}");
    }

    #[test]
    fn top_eigenpairs_match_jacobi_on_random_matrices() {
        for (n, k, seed) in [
            (1, 1, 1),
            (2, 1, 2),
            (3, 3, 3),
            (5, 2, 4),
            (17, 7, 5),
            (40, 40, 6),
            (91, 7, 7),
            (91, 22, 8),
            (168, 7, 9),
        ] {
            let a = pseudo_random(n + 4, n, 300 + seed);
            check(&(a.transpose() * &a), k);
            let b = pseudo_random(n, n, 400 + seed);
            check(&(&b + b.transpose()), k);
        }
    }

    #[test]
    fn clusters_and_repeated_eigenvalues_give_orthonormal_vectors() {
        // Q diag(λ) Qᵀ with λ = 5, 5, 5, 4, 4 + 1e-9, 1, …: exact and near ties.
        let n = 30;
        let q = pseudo_random(n, n, 77).qr().q();
        let lambda = DVector::from_fn(n, |i, _| match i {
            0..=2 => 5.0,
            3 => 4.0,
            4 => 4.0 + 1e-9,
            _ => 1.0 / (i as f64),
        });
        let sym = &q * DMatrix::from_diagonal(&lambda) * q.transpose();
        let sym = 0.5 * (&sym + sym.transpose());
        check(&sym, 8);
        // A diagonal matrix (nothing to reduce) and the zero matrix.
        check(
            &DMatrix::from_diagonal(&DVector::from_fn(6, |i, _| (i % 3) as f64)),
            6,
        );
        check(&DMatrix::zeros(4, 4), 4);
        // Rank one.
        let x = pseudo_random(12, 1, 9);
        check(&(&x * x.transpose()), 3);
    }

    #[test]
    fn non_finite_input_is_refused() {
        let mut a = vec![1.0, f64::NAN, f64::NAN, 1.0];
        let (mut w, mut v) = (vec![0.0; 2], vec![0.0; 2]);
        let mut s = EigenScratch::new(2, 1);
        assert!(!symmetric_eigen_top(
            &mut a,
            2,
            1,
            ORTHOGONAL_CLUSTER,
            &mut w,
            &mut v,
            &mut s
        ));
    }
}
