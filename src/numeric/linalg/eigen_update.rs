//! A symmetric eigendecomposition kept up to date under rank-one changes, A ← A + ρ a aᵀ,
//! without ever decomposing A again: the classical secular-equation update (Bunch,
//! Nielsen and Sorensen 1978) with the eigenvectors computed as Gu and Eisenstat (1994)
//! do, from a ẑ recomputed out of the computed eigenvalues, so that they come out
//! orthogonal to working precision however close the eigenvalues are, and with
//! deflation (LAPACK `dlaed2`): components of z below the tolerance, and eigenvalues
//! closer than it (after a Givens rotation of their vectors), leave the secular equation
//! and keep their pair. One update costs rows·K² multiply–adds for the new vectors
//! (V ← V U, U the K × K eigenvectors of the secular problem, K the pairs not deflated)
//! and O(K²) for the rest.
//!
//! The decomposition may hold fewer vectors than rows (A of rank ≤ the vectors it
//! holds, the rest of the space its null space): an update whose vector leaves their span
//! adds the leaving direction as a vector of eigenvalue 0 first, which is exact (A is zero
//! on everything orthogonal to the span and to that direction), and
//! [`UpdatedEigen::remove_smallest`] drops a pair whose eigenvalue fell to rounding.
//!
//! Everything runs in buffers sized at construction, but for an update's U, gathered
//! columns and V U, which are the thread's ([`crate::numeric::pool`]), sized at its first
//! update of the shape: after that an update allocates nothing.

use std::cell::RefCell;

use super::kernels::{dot_fast, gemv_t, mat_mul, orthonormalize};
use crate::numeric::pool::{self, Pool};

/// Relative size of the part of an added vector outside the held vectors' span below
/// which it is dropped (rounding) instead of adding a vector.
const NEW_DIRECTION: f64 = 1e-12;

/// An eigendecomposition A = V Λ Vᵀ (V `rows × len` orthonormal, Λ ascending) with room
/// for `cap` ≤ `rows` vectors, updated in place.
#[derive(Debug, Clone)]
pub struct UpdatedEigen {
    rows: usize,
    cap: usize,
    len: usize,
    /// V (rows × cap, the first `len` columns used) and Λ, ascending.
    vectors: Vec<f64>,
    values: Vec<f64>,
    /// The next V and Λ (swapped in after an update).
    next_vectors: Vec<f64>,
    next_values: Vec<f64>,
    /// z = Vᵀ a, and a's part outside span V.
    z: Vec<f64>,
    outside: Vec<f64>,
    /// The secular problem in ascending order (values negated for ρ < 0): eigenvalue,
    /// z component, the column of V it belongs to, and whether it is deflated.
    d: Vec<f64>,
    zz: Vec<f64>,
    col: Vec<usize>,
    deflated: Vec<bool>,
    /// The K pairs not deflated: their values, ρ z², columns; each root's origin (the
    /// index of the pole it is computed from) and its distance τ from it; Gu–Eisenstat's ẑ.
    kd: Vec<f64>,
    kw: Vec<f64>,
    kcol: Vec<usize>,
    origin: Vec<usize>,
    tau: Vec<f64>,
    zhat: Vec<f64>,
    delta: Vec<f64>,
    /// U, the gathered columns of V and V U: the thread's, lent to each update.
    lent: UpdateScratch,
    /// Output order (indices into the pairs of the secular problem), and for each pair
    /// not deflated its column of V U.
    order: Vec<usize>,
    src: Vec<usize>,
    coef: Vec<f64>,
}

/// An update's K × K rotation U, the gathered columns of V (rows × K) and V U: scratch
/// of one update, kept per thread and shape ([`pool`]).
#[derive(Debug, Clone, Default)]
struct UpdateScratch {
    u: Vec<f64>,
    gathered: Vec<f64>,
    product: Vec<f64>,
}

impl UpdateScratch {
    fn new(rows: usize, cap: usize) -> Self {
        Self {
            u: vec![0.0; cap * cap],
            gathered: vec![0.0; rows * cap],
            product: vec![0.0; rows * cap],
        }
    }
}

thread_local! {
    /// This thread's [`UpdateScratch`] per (rows, capacity).
    static UPDATE_POOL: Pool<(usize, usize), UpdateScratch> = const { RefCell::new(Vec::new()) };
}

impl UpdatedEigen {
    /// An empty decomposition (A = 0) of `rows × rows` matrices holding at most `cap`
    /// vectors (at most `rows`).
    pub fn new(rows: usize, cap: usize) -> Self {
        let cap = cap.min(rows);
        let n = cap + 1;
        if cap > 0 {
            pool::ensure(&UPDATE_POOL, (rows, cap), || UpdateScratch::new(rows, cap));
        }
        Self {
            rows,
            cap,
            len: 0,
            vectors: vec![0.0; rows * cap],
            values: vec![0.0; cap],
            next_vectors: vec![0.0; rows * cap],
            next_values: vec![0.0; cap],
            z: vec![0.0; n],
            outside: vec![0.0; rows],
            d: vec![0.0; n],
            zz: vec![0.0; n],
            col: vec![0; n],
            deflated: vec![false; n],
            kd: vec![0.0; n],
            kw: vec![0.0; n],
            kcol: vec![0; n],
            origin: vec![0; n],
            tau: vec![0.0; n],
            zhat: vec![0.0; n],
            delta: vec![0.0; n],
            lent: UpdateScratch::default(),
            order: vec![0; n],
            src: vec![0; n],
            coef: vec![0.0; super::orthonormalize_scratch(cap)],
        }
    }

    /// Rows of the matrices.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Most vectors it can hold.
    pub fn capacity(&self) -> usize {
        self.cap
    }

    /// Vectors held (A's rank at most this).
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether no vector is held (A = 0).
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The eigenvalues, ascending.
    pub fn values(&self) -> &[f64] {
        &self.values[..self.len]
    }

    /// The eigenvectors (`rows × len`, column-major), in the order of [`Self::values`].
    pub fn vectors(&self) -> &[f64] {
        &self.vectors[..self.rows * self.len]
    }

    /// Replace the decomposition by `count` (≤ cap) pairs given in decreasing order of
    /// eigenvalue, as an SVD or [`super::symmetric_eigen_top`] gives them: vector `c` is
    /// `vector(row, c)`. The vectors are orthonormalized (Gram–Schmidt) — the updates
    /// need them orthogonal to working precision. False if they are not independent or
    /// not finite.
    pub fn set_descending(
        &mut self,
        count: usize,
        value: impl Fn(usize) -> f64,
        vector: impl Fn(usize, usize) -> f64,
    ) -> bool {
        let (rows, count) = (self.rows, count.min(self.cap));
        for c in 0..count {
            let dst = count - 1 - c;
            self.next_values[dst] = value(c);
            for k in 0..rows {
                self.next_vectors[dst * rows + k] = vector(k, c);
            }
        }
        let ok = self.next_values[..count].iter().all(|v| v.is_finite())
            && orthonormalize(
                &mut self.vectors,
                &self.next_vectors,
                rows,
                count,
                &mut self.coef,
            );
        self.values[..count].copy_from_slice(&self.next_values[..count]);
        self.len = if ok { count } else { 0 };
        ok
    }

    /// Drop the pair of smallest |eigenvalue| (whose value fell to rounding: the caller
    /// knows A's rank fell).
    pub fn remove_smallest(&mut self) {
        if self.len == 0 {
            return;
        }
        let rows = self.rows;
        let mut at = 0;
        for (k, v) in self.values[..self.len].iter().enumerate() {
            if v.abs() < self.values[at].abs() {
                at = k;
            }
        }
        self.values.copy_within(at + 1..self.len, at);
        self.vectors
            .copy_within((at + 1) * rows..self.len * rows, at * rows);
        self.len -= 1;
    }

    /// ‖A x − V Λ Vᵀ x‖ for the matrix `a` (rows × rows, column-major) this decomposition
    /// should be of, and a unit vector `x`: with x random, √rows times it estimates the
    /// Frobenius norm of the difference. Uses `out` (rows) as scratch.
    pub fn residual(&mut self, a: &[f64], x: &[f64], out: &mut [f64]) -> f64 {
        let (rows, len) = (self.rows, self.len);
        mat_mul(out, a, x, rows, rows, 1);
        gemv_t(&mut self.z[..len], &self.vectors, x, rows, len);
        for (z, v) in self.z[..len].iter_mut().zip(&self.values) {
            *z *= v;
        }
        for (c, &zc) in self.z[..len].iter().enumerate() {
            let col = &self.vectors[c * rows..(c + 1) * rows];
            for (o, v) in out.iter_mut().zip(col) {
                *o -= zc * v;
            }
        }
        dot_fast(out, out).sqrt()
    }

    /// A ← A + ρ a aᵀ. With `grow`, a direction of `a` outside the held vectors' span
    /// (if there is room) becomes a vector of eigenvalue 0 first; without, that part of
    /// `a` is ignored (the caller knows it is rounding: a downdate by a vector of A's
    /// range). False, with the decomposition unchanged, if `a` or ρ is not finite.
    pub fn update(&mut self, a: &[f64], rho: f64, grow: bool) -> bool {
        let key = (self.rows, self.cap);
        self.lent = pool::check_out(&UPDATE_POOL, &key)
            .unwrap_or_else(|| UpdateScratch::new(self.rows, self.cap));
        let updated = self.update_lent(a, rho, grow);
        pool::check_in(&UPDATE_POOL, key, std::mem::take(&mut self.lent));
        updated
    }

    /// [`Self::update`] with the thread's scratch in `lent`.
    fn update_lent(&mut self, a: &[f64], rho: f64, grow: bool) -> bool {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU supports AVX2 and FMA (checked just above).
            return unsafe { self.update_avx2(a, rho, grow) };
        }
        self.update_inline(a, rho, grow)
    }

    /// [`Self::update`] compiled for AVX2 and FMA, its loops inlined into it.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    fn update_avx2(&mut self, a: &[f64], rho: f64, grow: bool) -> bool {
        self.update_inline(a, rho, grow)
    }

    #[inline(always)]
    fn update_inline(&mut self, a: &[f64], rho: f64, grow: bool) -> bool {
        let (rows, len) = (self.rows, self.len);
        if !rho.is_finite() || a.iter().any(|x| !x.is_finite()) {
            return false;
        }
        if rho == 0.0 {
            return true;
        }
        gemv_t(&mut self.z[..len], &self.vectors, a, rows, len);
        let mut n = len;
        let mut added = false;
        if grow && len < self.cap {
            // a − V z, twice (classical Gram–Schmidt with one reorthogonalisation).
            self.outside.copy_from_slice(a);
            for pass in 0..2 {
                if pass == 1 {
                    gemv_t(
                        &mut self.delta[..len],
                        &self.vectors,
                        &self.outside,
                        rows,
                        len,
                    );
                    for (z, c) in self.z[..len].iter_mut().zip(&self.delta[..len]) {
                        *z += c;
                    }
                }
                let coef = if pass == 0 {
                    &self.z[..len]
                } else {
                    &self.delta[..len]
                };
                for (c, &zc) in coef.iter().enumerate() {
                    let col = &self.vectors[c * rows..(c + 1) * rows];
                    for (o, v) in self.outside.iter_mut().zip(col) {
                        *o -= zc * v;
                    }
                }
            }
            let norm = dot_fast(&self.outside, &self.outside).sqrt();
            let a_norm = dot_fast(a, a).sqrt();
            if norm > NEW_DIRECTION * a_norm {
                for o in self.outside.iter_mut() {
                    *o /= norm;
                }
                self.vectors[len * rows..(len + 1) * rows].copy_from_slice(&self.outside);
                self.values[len] = 0.0;
                self.z[len] = norm;
                n = len + 1;
                added = true;
            }
        }
        self.len = n;
        if !self.solve(rho) && added {
            self.len = len;
        }
        true
    }

    /// The update of the `len` pairs with z = Vᵀ a in `self.z`: secular problem,
    /// deflation, roots, vectors, and the new pairs in ascending order. False if nothing
    /// changed (z = 0).
    #[inline(always)]
    fn solve(&mut self, rho: f64) -> bool {
        let (rows, n) = (self.rows, self.len);
        // Ascending values of the problem with ρ > 0: for ρ < 0, −A = −D + |ρ| z zᵀ.
        let flip = rho < 0.0;
        for k in 0..n {
            self.order[k] = k;
        }
        {
            let values = &self.values;
            self.order[..n].sort_unstable_by(|&x, &y| values[x].total_cmp(&values[y]));
        }
        for k in 0..n {
            let c = if flip {
                self.order[n - 1 - k]
            } else {
                self.order[k]
            };
            self.col[k] = c;
            self.d[k] = if flip {
                -self.values[c]
            } else {
                self.values[c]
            };
            self.zz[k] = self.z[c];
        }
        let z2: f64 = self.zz[..n].iter().map(|x| x * x).sum();
        if z2 == 0.0 {
            return false;
        }
        let rho = rho.abs() * z2;
        let z_norm = z2.sqrt();
        for x in self.zz[..n].iter_mut() {
            *x /= z_norm;
        }
        let d_max = self.d[..n].iter().fold(0.0f64, |m, x| m.max(x.abs()));
        let tol = 8.0 * f64::EPSILON * d_max.max(rho);
        self.deflate(n, rho, tol);
        // The pairs left in the secular problem.
        let mut kn = 0;
        for k in 0..n {
            if !self.deflated[k] {
                self.kd[kn] = self.d[k];
                self.kw[kn] = rho * self.zz[k] * self.zz[k];
                self.zhat[kn] = self.zz[k];
                self.kcol[kn] = self.col[k];
                kn += 1;
            }
        }
        for i in 0..kn {
            let (o, t) = secular_root(i, &self.kd[..kn], &self.kw[..kn], rho, &mut self.delta);
            self.origin[i] = o;
            self.tau[i] = t;
        }
        self.recompute_zhat(kn, rho);
        let sign = if flip { -1.0 } else { 1.0 };
        if kn == n {
            // Nothing deflated (the usual case): V U straight into the next V, U's rows
            // placed at the columns of V they belong to and its columns in ascending
            // order of the new eigenvalues (reversed for ρ < 0).
            self.secular_vectors(kn, Some(flip));
            mat_mul(
                &mut self.next_vectors,
                &self.vectors,
                &self.lent.u,
                rows,
                n,
                n,
            );
            for i in 0..n {
                let at = if flip { n - 1 - i } else { i };
                self.next_values[at] = sign * (self.kd[self.origin[i]] + self.tau[i]);
            }
            std::mem::swap(&mut self.vectors, &mut self.next_vectors);
            std::mem::swap(&mut self.values, &mut self.next_values);
            return true;
        }
        self.secular_vectors(kn, None);
        // V U for the columns not deflated (none: a change below the tolerance in every
        // direction leaves every pair as it is).
        for (j, &c) in self.kcol[..kn].iter().enumerate() {
            self.lent.gathered[j * rows..(j + 1) * rows]
                .copy_from_slice(&self.vectors[c * rows..(c + 1) * rows]);
        }
        if kn > 0 {
            mat_mul(
                &mut self.lent.product,
                &self.lent.gathered,
                &self.lent.u,
                rows,
                kn,
                kn,
            );
        }
        // New pairs: deflated ones keep value and (rotated) vector; the others from the
        // roots. Collected, then written in ascending order of the true eigenvalue.
        let mut root = 0;
        for k in 0..n {
            // Pair k's eigenvalue (into `zz`, no longer needed) and where its vector is:
            // column `col[k]` of V if deflated, else column `src[k]` of V U.
            if self.deflated[k] {
                self.zz[k] = sign * self.d[k];
            } else {
                let o = self.origin[root];
                self.zz[k] = sign * (self.kd[o] + self.tau[root]);
                self.src[k] = root;
                root += 1;
            }
        }
        for k in 0..n {
            self.order[k] = k;
        }
        {
            let vals = &self.zz;
            self.order[..n].sort_unstable_by(|&x, &y| vals[x].total_cmp(&vals[y]));
        }
        for (dst, &k) in self.order[..n].iter().enumerate() {
            self.next_values[dst] = self.zz[k];
            let out = &mut self.next_vectors[dst * rows..(dst + 1) * rows];
            if self.deflated[k] {
                let c = self.col[k];
                out.copy_from_slice(&self.vectors[c * rows..(c + 1) * rows]);
            } else {
                let j = self.src[k];
                out.copy_from_slice(&self.lent.product[j * rows..(j + 1) * rows]);
            }
        }
        std::mem::swap(&mut self.vectors, &mut self.next_vectors);
        std::mem::swap(&mut self.values, &mut self.next_values);
        true
    }

    /// Deflation (`dlaed2`): pairs whose ρ|z| is below `tol`, and of two neighbours
    /// whose values are closer than the tolerance allows after rotating z onto one of
    /// them, the other (its vector rotated, its value the rotated diagonal's).
    #[inline(always)]
    fn deflate(&mut self, n: usize, rho: f64, tol: f64) {
        let rows = self.rows;
        let mut prev: Option<usize> = None;
        for k in 0..n {
            self.deflated[k] = false;
            if rho * self.zz[k].abs() <= tol {
                self.deflated[k] = true;
                continue;
            }
            if let Some(p) = prev {
                let (s, c) = (self.zz[p], self.zz[k]);
                let t = s.hypot(c);
                let (c, s) = (c / t, s / t);
                if ((self.d[k] - self.d[p]) * c * s).abs() <= tol {
                    let (d1, d2) = (self.d[p], self.d[k]);
                    self.d[p] = c * c * d1 + s * s * d2;
                    self.d[k] = s * s * d1 + c * c * d2;
                    self.zz[p] = 0.0;
                    self.zz[k] = t;
                    self.deflated[p] = true;
                    let (cp, ck) = (self.col[p], self.col[k]);
                    for row in 0..rows {
                        let (vp, vk) =
                            (self.vectors[cp * rows + row], self.vectors[ck * rows + row]);
                        self.vectors[cp * rows + row] = c * vp - s * vk;
                        self.vectors[ck * rows + row] = s * vp + c * vk;
                    }
                }
            }
            prev = Some(k);
        }
    }

    /// Gu–Eisenstat: the ẑ for which the computed roots are the exact eigenvalues of
    /// D + ρ ẑ ẑᵀ (sign of z kept), from differences λ_i − d_k = (d_o − d_k) + τ_i:
    ///
    /// ```text
    /// ẑ_k² = (λ_(K−1) − d_k)/ρ · Π_(i<k) (λ_i − d_k)/(d_i − d_k) · Π_(k≤i<K−1) (λ_i − d_k)/(d_(i+1) − d_k)
    /// ```
    ///
    /// (every factor positive), accumulated root by root so that the loop over k runs in
    /// vectors.
    #[inline(always)]
    fn recompute_zhat(&mut self, kn: usize, rho: f64) {
        if kn == 0 {
            return;
        }
        let d = &self.kd[..kn];
        let prod = &mut self.delta[..kn];
        let (o, t) = (d[self.origin[kn - 1]], self.tau[kn - 1]);
        for (p, &dk) in prod.iter_mut().zip(d) {
            *p = ((o - dk) + t) / rho;
        }
        for i in 0..kn - 1 {
            let (o, t, di, dn) = (d[self.origin[i]], self.tau[i], d[i], d[i + 1]);
            let (head, tail) = prod.split_at_mut(i + 1);
            for (p, &dk) in head.iter_mut().zip(&d[..=i]) {
                *p *= ((o - dk) + t) / (dn - dk);
            }
            for (p, &dk) in tail.iter_mut().zip(&d[i + 1..]) {
                *p *= ((o - dk) + t) / (di - dk);
            }
        }
        for (z, p) in self.zhat[..kn].iter_mut().zip(prod.iter()) {
            *z = p.max(0.0).sqrt().copysign(*z);
        }
    }

    /// Column i of U: ẑ_k / (d_k − λ_i), normalized. `placed = Some(flip)` (nothing
    /// deflated): entry k at row `kcol[k]` (the column of V it multiplies), column i at
    /// K−1−i where `flip`; `None`: as computed.
    #[inline(always)]
    fn secular_vectors(&mut self, kn: usize, placed: Option<bool>) {
        for i in 0..kn {
            let base = self.kd[self.origin[i]];
            let t = self.tau[i];
            let at = if placed == Some(true) { kn - 1 - i } else { i };
            let col = &mut self.lent.u[at * kn..(at + 1) * kn];
            if placed.is_some() {
                for ((&row, &dk), &zk) in self.kcol[..kn]
                    .iter()
                    .zip(&self.kd[..kn])
                    .zip(&self.zhat[..kn])
                {
                    col[row] = zk / ((dk - base) - t);
                }
            } else {
                for ((u, &dk), &zk) in col.iter_mut().zip(&self.kd[..kn]).zip(&self.zhat[..kn]) {
                    *u = zk / ((dk - base) - t);
                }
            }
            let scale = 1.0 / dot_fast(col, col).sqrt();
            for u in col.iter_mut() {
                *u *= scale;
            }
        }
    }
}

/// Root i of the secular equation 1 + Σ w_k/(d_k − λ) = 0 (d ascending, w_k = ρ z_k² > 0,
/// Σ w = ρ): the index o of the pole it is computed from and τ = λ − d_o, which keeps
/// the differences λ − d_k accurate. For i < K − 1 the root lies in (d_i, d_(i+1)) and o
/// is the nearer end; the last root lies in (d_(K−1), d_(K−1) + ρ]. Each iteration fits
/// the two sums on either side of the root by one pole each (Bunch–Nielsen–Sorensen)
/// and solves the model, bisecting where the model's root leaves the bracket.
#[inline(always)]
fn secular_root(i: usize, d: &[f64], w: &[f64], rho: f64, delta: &mut [f64]) -> (usize, f64) {
    let kn = d.len();
    if kn == 1 {
        return (0, rho);
    }
    let last = i + 1 == kn;
    // The bracket, the origin, and (interior roots) the value at the middle less the
    // two nearest poles' terms, for the first guess.
    let (o, mut lo, mut hi, rest) = if last {
        (i, 0.0, rho, f64::NAN)
    } else {
        let gap = d[i + 1] - d[i];
        let mid = d[i] + 0.5 * gap;
        let f = 1.0 + pole_sums(d, w, mid).0;
        let rest = f - w[i] / (d[i] - mid) - w[i + 1] / (d[i + 1] - mid);
        if f >= 0.0 {
            (i, 0.0, 0.5 * gap, rest)
        } else {
            (i + 1, -0.5 * gap, 0.0, rest)
        }
    };
    let base = d[o];
    for (dl, dk) in delta[..kn].iter_mut().zip(d) {
        *dl = dk - base;
    }
    let delta = &delta[..kn];
    // First guess (LAPACK dlaed4): the two nearest poles exact, the rest constant at its
    // value in the middle: rest + w_i/(δ_i − τ) + w_(i+1)/(δ_(i+1) − τ) = 0.
    let mut tau = if last {
        0.5 * (lo + hi)
    } else {
        let (d1, d2) = (delta[i], delta[i + 1]);
        let (qa, qb, qc) = (
            rest,
            rest * (d1 + d2) + w[i] + w[i + 1],
            rest * d1 * d2 + w[i] * d2 + w[i + 1] * d1,
        );
        let guess = model_root(qa, qb, qc, lo.max(d1), hi.min(d2));
        if guess > lo && guess < hi {
            guess
        } else {
            0.5 * (lo + hi)
        }
    };
    for _ in 0..80 {
        let (psi, dpsi) = pole_sums(&delta[..=i], &w[..=i], tau);
        let (phi, dphi) = pole_sums(&delta[i + 1..], &w[i + 1..], tau);
        let g = 1.0 + psi + phi;
        let err = 8.0 * (phi - psi) + 2.0 + 3.0 * tau.abs() * (dpsi + dphi);
        if g.abs() <= f64::EPSILON * err {
            break;
        }
        if g < 0.0 {
            lo = tau;
        } else {
            hi = tau;
        }
        if hi - lo <= 2.0 * f64::EPSILON * lo.abs().max(hi.abs()) {
            break;
        }
        let d1 = delta[i] - tau;
        let eta = if last {
            // g ≈ c + b1/(d1 − η): one pole.
            let c = g - dpsi * d1;
            let b1 = dpsi * d1 * d1;
            if c > 0.0 { d1 + b1 / c } else { f64::NAN }
        } else {
            let d2 = delta[i + 1] - tau;
            let c = g - dpsi * d1 - dphi * d2;
            let b1 = dpsi * d1 * d1;
            let b2 = dphi * d2 * d2;
            // c (d1 − η)(d2 − η) + b1 (d2 − η) + b2 (d1 − η) = 0, the root in (d1, d2).
            let (qa, qb, qc) = (c, c * (d1 + d2) + b1 + b2, g * d1 * d2);
            model_root(qa, qb, qc, d1, d2)
        };
        let next = tau + eta;
        if next > lo && next < hi {
            tau = next;
            // A model step this small leaves an error of its square: converged without
            // another evaluation.
            if eta.abs() <= 1e-10 * tau.abs() {
                break;
            }
        } else {
            tau = 0.5 * (lo + hi);
        }
    }
    (o, tau)
}

/// Σ w_k/(δ_k − τ) and its derivative Σ w_k/(δ_k − τ)² (the secular solver's inner loop:
/// two 256-bit lanes of divisions where the CPU has AVX2).
#[inline(always)]
fn pole_sums(delta: &[f64], w: &[f64], tau: f64) -> (f64, f64) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
        // SAFETY: the CPU supports AVX2 and FMA (checked just above).
        return unsafe { pole_sums_avx2(delta, w, tau) };
    }
    pole_sums_portable(delta, w, tau)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn pole_sums_avx2(delta: &[f64], w: &[f64], tau: f64) -> (f64, f64) {
    use std::arch::x86_64::{
        __m256d, _mm256_add_pd, _mm256_div_pd, _mm256_fmadd_pd, _mm256_loadu_pd, _mm256_mul_pd,
        _mm256_set1_pd, _mm256_setzero_pd, _mm256_storeu_pd, _mm256_sub_pd,
    };
    let n = delta.len().min(w.len());
    let (tv, one) = (_mm256_set1_pd(tau), _mm256_set1_pd(1.0));
    let (mut s0, mut s1) = (_mm256_setzero_pd(), _mm256_setzero_pd());
    let (mut d0, mut d1) = (_mm256_setzero_pd(), _mm256_setzero_pd());
    let mut k = 0;
    while k + 8 <= n {
        // SAFETY: k + 8 ≤ n ≤ both lengths: the eight loads are in bounds.
        let (x0, x1, w0, w1) = unsafe {
            (
                _mm256_loadu_pd(delta.as_ptr().add(k)),
                _mm256_loadu_pd(delta.as_ptr().add(k + 4)),
                _mm256_loadu_pd(w.as_ptr().add(k)),
                _mm256_loadu_pd(w.as_ptr().add(k + 4)),
            )
        };
        let t0 = _mm256_div_pd(one, _mm256_sub_pd(x0, tv));
        let t1 = _mm256_div_pd(one, _mm256_sub_pd(x1, tv));
        let (wt0, wt1) = (_mm256_mul_pd(w0, t0), _mm256_mul_pd(w1, t1));
        s0 = _mm256_add_pd(s0, wt0);
        s1 = _mm256_add_pd(s1, wt1);
        d0 = _mm256_fmadd_pd(wt0, t0, d0);
        d1 = _mm256_fmadd_pd(wt1, t1, d1);
        k += 8;
    }
    let lanes = |v: __m256d| {
        let mut out = [0.0f64; 4];
        // SAFETY: `out` holds four doubles.
        unsafe { _mm256_storeu_pd(out.as_mut_ptr(), v) };
        (out[0] + out[1]) + (out[2] + out[3])
    };
    let (tail_s, tail_d) = pole_sums_portable(&delta[k..n], &w[k..n], tau);
    (
        lanes(_mm256_add_pd(s0, s1)) + tail_s,
        lanes(_mm256_add_pd(d0, d1)) + tail_d,
    )
}

#[inline(always)]
fn pole_sums_portable(delta: &[f64], w: &[f64], tau: f64) -> (f64, f64) {
    let (mut s, mut ds) = ([0.0f64; 4], [0.0f64; 4]);
    let (dc, wc) = (delta.chunks_exact(4), w.chunks_exact(4));
    let (dr, wr) = (dc.remainder(), wc.remainder());
    for (dl, wl) in dc.zip(wc) {
        for k in 0..4 {
            let t = 1.0 / (dl[k] - tau);
            let wt = wl[k] * t;
            s[k] += wt;
            ds[k] += wt * t;
        }
    }
    for (dk, wk) in dr.iter().zip(wr) {
        let t = 1.0 / (dk - tau);
        let wt = wk * t;
        s[0] += wt;
        ds[0] += wt * t;
    }
    (
        (s[0] + s[1]) + (s[2] + s[3]),
        (ds[0] + ds[1]) + (ds[2] + ds[3]),
    )
}

/// The root in (lo, hi) of a x² − b x + c = 0, NaN if none.
fn model_root(a: f64, b: f64, c: f64, lo: f64, hi: f64) -> f64 {
    let inside = |x: f64| x > lo && x < hi;
    if a == 0.0 {
        let x = c / b;
        return if inside(x) { x } else { f64::NAN };
    }
    let disc = (b * b - 4.0 * a * c).max(0.0).sqrt();
    let (x1, x2) = if b >= 0.0 {
        ((b + disc) / (2.0 * a), 2.0 * c / (b + disc))
    } else {
        (2.0 * c / (b - disc), (b - disc) / (2.0 * a))
    };
    match (inside(x1), inside(x2)) {
        (true, true) => {
            if x1.abs() < x2.abs() {
                x1
            } else {
                x2
            }
        }
        (true, false) => x1,
        (false, true) => x2,
        (false, false) => f64::NAN,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::numeric::linalg::symmetric_eigen;

    use crate::numeric::linalg::lcg_uniform as noise;

    /// A = Σ h hᵀ over `cols` random columns of `rows` entries (rank min(rows, cols)).
    fn gram_of(h: &[Vec<f64>], rows: usize) -> Vec<f64> {
        let mut a = vec![0.0; rows * rows];
        for col in h {
            for c in 0..rows {
                for r in 0..rows {
                    a[c * rows + r] += col[r] * col[c];
                }
            }
        }
        a
    }

    /// max |A − V Λ Vᵀ| / max |A| and max |VᵀV − I|.
    fn errors(e: &UpdatedEigen, a: &[f64]) -> (f64, f64) {
        let (rows, len) = (e.rows(), e.len());
        let (v, w) = (e.vectors(), e.values());
        let scale = a.iter().fold(0.0f64, |m, x| m.max(x.abs())).max(1e-300);
        let mut recon: f64 = 0.0;
        for c in 0..rows {
            for r in 0..rows {
                let s: f64 = (0..len)
                    .map(|k| v[k * rows + r] * w[k] * v[k * rows + c])
                    .sum();
                recon = recon.max((s - a[c * rows + r]).abs());
            }
        }
        let mut orth: f64 = 0.0;
        for i in 0..len {
            for j in 0..len {
                let s: f64 = (0..rows).map(|r| v[i * rows + r] * v[j * rows + r]).sum();
                orth = orth.max((s - if i == j { 1.0 } else { 0.0 }).abs());
            }
        }
        (recon / scale, orth)
    }

    /// Every eigenpair of `a` by cyclic Jacobi: (eigenvalues decreasing, vectors).
    fn full_eigen(a: &[f64], rows: usize) -> (Vec<f64>, Vec<f64>) {
        let mut work = a.to_vec();
        let mut v = vec![0.0; rows * rows];
        let mut w = vec![0.0; rows];
        symmetric_eigen(&mut work, rows, &mut v, &mut w);
        (w, v)
    }

    /// `cols` pseudo-random columns of `rows` entries.
    fn columns(rows: usize, cols: usize, seed: &mut u64) -> Vec<Vec<f64>> {
        (0..cols)
            .map(|_| (0..rows).map(|_| noise(seed)).collect())
            .collect()
    }

    #[test]
    fn a_sliding_gram_matrix_is_followed_to_rounding_over_many_slides() {
        let (rows, cols) = (24, 60);
        let mut seed = 7;
        let mut window = columns(rows, cols, &mut seed);
        let a = gram_of(&window, rows);
        let mut e = UpdatedEigen::new(rows, rows);
        let (w, v) = full_eigen(&a, rows);
        assert!(e.set_descending(rows, |c| w[c], |r, c| v[c * rows + r]));
        for slide in 0..500 {
            // A column with a scale that varies, so that eigenvalues cross.
            let scale = 1.0 + 3.0 * ((slide as f64) * 0.1).sin().abs();
            let new: Vec<f64> = columns(rows, 1, &mut seed)[0]
                .iter()
                .map(|x| scale * x)
                .collect();
            let old = window.remove(0);
            assert!(e.update(&old, -1.0, false));
            assert!(e.update(&new, 1.0, true));
            window.push(new);
        }
        let a = gram_of(&window, rows);
        let (recon, orth) = errors(&e, &a);
        assert!(recon < 1e-12, "reconstruction {recon:e}");
        assert!(orth < 1e-12, "orthogonality {orth:e}");
        let (exact, _) = full_eigen(&a, rows);
        let lambda_1 = exact[0];
        for (k, x) in exact.iter().enumerate() {
            let got = e.values()[rows - 1 - k];
            assert!((got - x).abs() <= 1e-12 * lambda_1, "λ{k}: {got} vs {x}");
        }
    }

    #[test]
    fn a_rank_deficient_window_grows_and_drops_vectors_and_stays_exact() {
        // cols < rows: A has rank `cols`; the decomposition holds cols vectors.
        let (rows, cols) = (30, 12);
        let mut seed = 11;
        let mut window = columns(rows, cols, &mut seed);
        let mut e = UpdatedEigen::new(rows, cols);
        // Built from zero by rank-one additions alone.
        for col in &window {
            assert!(e.update(col, 1.0, true));
        }
        assert_eq!(e.len(), cols);
        for _ in 0..300 {
            let new = columns(rows, 1, &mut seed).remove(0);
            let old = window.remove(0);
            assert!(e.update(&old, -1.0, false));
            e.remove_smallest();
            assert!(e.update(&new, 1.0, true));
            window.push(new);
            assert_eq!(e.len(), cols);
        }
        let a = gram_of(&window, rows);
        let (recon, orth) = errors(&e, &a);
        assert!(recon < 1e-12, "reconstruction {recon:e}");
        assert!(orth < 1e-12, "orthogonality {orth:e}");
    }

    #[test]
    fn deflation_keeps_repeated_and_untouched_eigenvalues_exact() {
        // A = diag with a repeated eigenvalue and a zero block; a touches only some axes.
        let rows = 8;
        let diag = [0.0, 0.0, 0.0, 1.0, 2.0, 2.0, 2.0, 5.0];
        let mut e = UpdatedEigen::new(rows, rows);
        assert!(e.set_descending(
            rows,
            |c| diag[rows - 1 - c],
            |r, c| f64::from(u8::from(r == rows - 1 - c))
        ));
        let a_vec = [0.0, 0.3, 0.0, 0.0, 1.0, 1.0, 0.0, 0.5];
        assert!(e.update(&a_vec, 0.7, true));
        let mut a = vec![0.0; rows * rows];
        for k in 0..rows {
            a[k * rows + k] = diag[k];
        }
        for c in 0..rows {
            for r in 0..rows {
                a[c * rows + r] += 0.7 * a_vec[r] * a_vec[c];
            }
        }
        let (recon, orth) = errors(&e, &a);
        assert!(recon < 1e-14, "reconstruction {recon:e}");
        assert!(orth < 1e-14, "orthogonality {orth:e}");
        // A change below the tolerance in every direction deflates every pair: the same
        // eigenvalues, the same matrix (vectors of a repeated eigenvalue may trade places).
        let before = e.values().to_vec();
        assert!(e.update(&[1e-20, 0.0, 1e-20, 0.0, 0.0, 0.0, 1e-20, 0.0], 1.0, false));
        assert!(e.update(&[1e-20; 8], -1.0, false));
        assert_eq!(before, e.values());
        let (recon, orth) = errors(&e, &a);
        assert!(recon < 1e-14 && orth < 1e-14, "{recon:e} {orth:e}");
        // Untouched axes keep their eigenvalue exactly: 0 (axes 0, 2 and the zero
        // block's rotated remainder), 2 (axis 6, and the rotated pair of 4 and 5).
        let w = e.values();
        assert_eq!(w.iter().filter(|&&x| x == 0.0).count(), 2, "{w:?}");
        assert!(
            w.iter().filter(|&&x| (x - 2.0).abs() < 1e-15).count() >= 2,
            "{w:?}"
        );
    }

    #[test]
    fn non_finite_updates_are_refused_and_change_nothing() {
        let rows = 4;
        let mut e = UpdatedEigen::new(rows, rows);
        assert!(e.update(&[1.0, 2.0, 0.0, 0.0], 1.0, true));
        let before = (e.values().to_vec(), e.vectors().to_vec());
        assert!(!e.update(&[f64::NAN, 0.0, 0.0, 0.0], 1.0, true));
        assert!(!e.update(&[1.0, 0.0, 0.0, 0.0], f64::INFINITY, true));
        assert_eq!(before, (e.values().to_vec(), e.vectors().to_vec()));
    }
}
