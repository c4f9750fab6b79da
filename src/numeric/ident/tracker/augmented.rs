//! The augmented Rayleigh–Ritz step of the plain tracker: the new window's dominant
//! subspace sought in span(Q, P), where P is an orthonormal basis of the slide's two
//! columns and of `depth − 1` block-Krylov steps of G from them, all orthogonal to Q —
//! without any product of G with Q.
//!
//! # The step
//!
//! With S = [Q P] (d × (r+k)) and Y_s = G Q (the slid product, 4dr operations),
//!
//! ```text
//! M = Sᵀ G S = [ B'  c ]     B' = Qᵀ G Q = B + α αᵀ − β βᵀ,  c = Qᵀ W,  E = Pᵀ W,  W = G P
//!              [ cᵀ  E ]
//! ```
//!
//! The k smallest eigen-directions of M (the noise the search space holds) span
//! [Z; I] where Z (r × k) solves B' Z + c = Z (cᵀ Z + E) — iterated as
//! Z ← B'⁻¹ (Z (cᵀZ + E) − c), which converges at the rate λ_max(E)/λ_min(B') — and the r
//! dominant ones span their complement [I; −Zᵀ]. Orthonormalised by
//! N = (I + Z Zᵀ)^(−1/2) = I + Z Φ Zᵀ (Φ from the k × k ZᵀZ), the new basis and its products are
//! rank-k corrections of the old ones (no d × r × r product anywhere):
//!
//! ```text
//! Q⁺ = (Q − P Zᵀ) N          Y⁺ = G Q⁺ = (Y_s − W Zᵀ) N
//! B⁺ = N (B' − Z cᵀ − c Zᵀ + Z E Zᵀ) N
//! R⁺ = G Q⁺ − Q⁺ B⁺ = ([R − P PᵀR, W − Q c − P E] [I; −Zᵀ]) N + R_in
//! ```
//!
//! R = G Q − Q B of the last window is kept exactly (recomputed by every subspace step).
//! R_in, the part of R⁺ inside span(S), is what the Riccati iteration leaves: with its
//! residual Res = B'Z + c − Z(cᵀZ + E) (known from two iterates without a product),
//! R_in = (Q Z + P)(I + ZᵀZ)⁻¹ (N Res)ᵀ, one more rank-k term; so R⁺ is exact too, and
//! only the rounding of the recurrence is carried as `slack` (a few ulps of tr B per window,
//! reset where R is recomputed). The Davis–Kahan test of the tracker then decides on
//! ‖R⁺‖ exactly as after a subspace step; where it fails, the subspace steps start from
//! Q⁺ (their first product then from Y⁺, which is exact), and the next windows search
//! one Krylov block deeper.
//!
//! Why it works: if G's complement were a multiple of the identity, span(Q, P) would hold
//! the new dominant subspace exactly; under noise the complement is nearly so and each
//! Krylov block multiplies the miss by about (spread of the complement)/(λ_r − λ_(r+1)).

use std::cell::RefCell;

use crate::numeric::linalg::{
    axpy, cholesky, gemv_sub, mat_mul, mat_tmul, project_out, symmetric_eigen,
};
use crate::numeric::pool::{self, Pool};

use super::{Backoff, symmetrize};

/// Krylov depth the step starts with (blocks of the slide's two columns).
const START_DEPTH: usize = 2;
/// Deepest search space (2 · `MAX_DEPTH` added directions).
const MAX_DEPTH: usize = 4;
/// Most iterations of the Riccati fixed point.
const RICCATI_MAX: usize = 30;
/// The fixed point stops when an iteration moves Z by less than this, relative (what is
/// left is measured by its residual and counted in the bound).
const RICCATI_TOL: f64 = 1e-12;
/// A Z this large (relative to 1) means the search space has no gap: not used.
const RICCATI_DIVERGED: f64 = 1e6;
/// Smallest |det| of Woodbury's 2 × 2 capacitance, relative to its terms, for which B'
/// is solved through B's factor (else B' is factored).
const WOODBURY_MIN_DET: f64 = 1e-8;
/// Longest wait (windows) between two attempts after the deepest search failed.
const MAX_BACKOFF: u32 = 64;
/// The step is used only where plain subspace iteration takes at least this many steps
/// per window on average (a moving average over the windows without the step, weight
/// `PLAIN_WEIGHT`): with one step, one step costs less than this one where it was
/// measured (docs/performance.md). Every `PROBE_INTERVAL` windows one window goes
/// without it, to see.
const WORTH_FROM_STEPS: f64 = 1.5;
const PLAIN_WEIGHT: f64 = 0.125;
const PROBE_INTERVAL: u32 = 256;

/// What the step did to the tracker's basis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Outcome {
    /// Not applicable this window: Q and Y are as they were (B may hold B').
    Skipped,
    /// Q and Y = G Q moved to the augmented basis (exactly); B and its factor were not
    /// completed: the subspace steps start from Y.
    Moved,
    /// Q, Y, B and its Cholesky factor are those of the augmented basis; ‖G Q − Q B‖_F is
    /// at most `residual`.
    Done { residual: f64, added: usize },
}

/// State of the augmented step, per tracker; its work buffers ([`Scratch`]) belong to
/// the thread ([`pool`]) and are lent to each step.
#[derive(Debug, Clone)]
pub(super) struct Augmented {
    d: usize,
    r: usize,
    /// Largest number of added directions (0: the step is off for this tracker).
    kmax: usize,
    /// Krylov blocks searched.
    depth: usize,
    /// When to try again after the deepest search missed.
    backoff: Backoff,
    /// Steps the windows without this step took (plain subspace iteration, moving
    /// average), windows since such a window, and whether the current window tried it.
    plain_steps: f64,
    since_plain: u32,
    tried: bool,
    /// Directions the window's step added, where its bound held (for the report).
    pub(super) added: usize,
    /// R = G Q − Q B (d × r) of the current basis, while valid, and an upper bound of
    /// what it leaves out (the rounding of its recurrence since it was recomputed).
    res: Vec<f64>,
    res_valid: bool,
    slack: f64,
    /// Woodbury's formula for B' from B's factor: whether in use this window, and the
    /// capacitance's inverse (c00, c01, c11).
    woodbury: bool,
    cap_inv: [f64; 3],
    /// The thread's buffers while a step runs (empty otherwise).
    sc: Scratch,
}

/// Work buffers of one step, per (d, r, k_max): P, W = G P and the products with the
/// old basis (d × k); c = Qᵀ W, Z, Zᵀ, cᵀ, T and the other r × k blocks; E, Λ, ZᵀZ, Φ,
/// M1, M2, (I + ZᵀZ)⁻¹, eigenvectors and work (k × k); B⁻¹ [α β] (as its transpose,
/// 2 × r).
#[derive(Debug, Clone, Default)]
struct Scratch {
    p: Vec<f64>,
    w: Vec<f64>,
    c: Vec<f64>,
    z: Vec<f64>,
    z_next: Vec<f64>,
    zt: Vec<f64>,
    ct: Vec<f64>,
    tt: Vec<f64>,
    tt_prev: Vec<f64>,
    t: Vec<f64>,
    u: Vec<f64>,
    rt: Vec<f64>,
    e: Vec<f64>,
    lam: Vec<f64>,
    zz: Vec<f64>,
    phi: Vec<f64>,
    m1: Vec<f64>,
    m2: Vec<f64>,
    inv1: Vec<f64>,
    vk: Vec<f64>,
    work_k: Vec<f64>,
    wk: Vec<f64>,
    qz: Vec<f64>,
    yz: Vec<f64>,
    rz: Vec<f64>,
    x2: Vec<f64>,
    tmp: Vec<f64>,
    tmp2: Vec<f64>,
    coef: Vec<f64>,
    vt: Vec<f64>,
}

impl Scratch {
    fn new((d, r, kmax): (usize, usize, usize)) -> Self {
        let (dk, rk, kk) = (d * kmax, r * kmax, kmax * kmax);
        Self {
            p: vec![0.0; dk],
            w: vec![0.0; dk],
            c: vec![0.0; rk],
            z: vec![0.0; rk],
            z_next: vec![0.0; rk],
            zt: vec![0.0; rk],
            ct: vec![0.0; rk],
            tt: vec![0.0; rk],
            tt_prev: vec![0.0; rk],
            t: vec![0.0; rk],
            u: vec![0.0; rk],
            rt: vec![0.0; rk],
            e: vec![0.0; kk],
            lam: vec![0.0; kk],
            zz: vec![0.0; kk],
            phi: vec![0.0; kk],
            m1: vec![0.0; kk],
            m2: vec![0.0; kk],
            inv1: vec![0.0; kk],
            vk: vec![0.0; kk],
            work_k: vec![0.0; kk],
            wk: vec![0.0; kmax],
            qz: vec![0.0; dk],
            yz: vec![0.0; dk],
            rz: vec![0.0; dk],
            x2: vec![0.0; dk],
            tmp: vec![0.0; dk.max(d)],
            tmp2: vec![0.0; dk],
            coef: vec![0.0; r.max(kmax)],
            vt: vec![0.0; 2 * r],
        }
    }
}

thread_local! {
    static SCRATCH_POOL: Pool<(usize, usize, usize), Scratch> = const { RefCell::new(Vec::new()) };
}

impl Augmented {
    /// Room for a d × r basis; `on`: whether the step is used at all (else nothing is
    /// allocated).
    pub(super) fn new(d: usize, r: usize, on: bool) -> Self {
        let kmax = if on { (2 * MAX_DEPTH).min(d - r) } else { 0 };
        if kmax > 0 {
            // This thread's first step then allocates nothing.
            pool::ensure(&SCRATCH_POOL, (d, r, kmax), || Scratch::new((d, r, kmax)));
        }
        Self {
            d,
            r,
            kmax,
            depth: START_DEPTH,
            backoff: Backoff::new(MAX_BACKOFF),
            plain_steps: f64::NAN,
            since_plain: 0,
            tried: false,
            added: 0,
            res: vec![0.0; if kmax > 0 { d * r } else { 0 }],
            res_valid: false,
            slack: 0.0,
            woodbury: false,
            cap_inv: [0.0; 3],
            sc: Scratch::default(),
        }
    }

    /// Back to the first depth, R unknown (a new seed; what plain iteration takes is
    /// kept).
    pub(super) fn reset(&mut self) {
        self.depth = START_DEPTH;
        self.backoff = Backoff::new(MAX_BACKOFF);
        self.since_plain = 0;
        self.res_valid = false;
        self.added = 0;
    }

    /// Q or G moved without R being followed.
    pub(super) fn forget(&mut self) {
        self.res_valid = false;
    }

    /// After a subspace step: R = Y − Q B, with `qb` = Q B (kept where the step is on);
    /// returns ‖R‖_F.
    #[inline(always)]
    pub(super) fn residual_of(&mut self, y: &[f64], qb: &[f64]) -> f64 {
        let mut res2 = 0.0;
        if self.kmax == 0 {
            for (y, qb) in y.iter().zip(qb) {
                let e = y - qb;
                res2 += e * e;
            }
        } else {
            for ((rv, y), qb) in self.res.iter_mut().zip(y).zip(qb) {
                let e = y - qb;
                *rv = e;
                res2 += e * e;
            }
            self.res_valid = true;
            self.slack = 0.0;
        }
        res2.sqrt()
    }

    /// A new window: nothing added or tried yet.
    #[inline(always)]
    pub(super) fn idle(&mut self) {
        self.added = 0;
        self.tried = false;
    }

    /// Whether the step applies to this window (counts waits down): R is known, plain
    /// iteration was seen to take at least [`WORTH_FROM_STEPS`] steps, and this is not a
    /// window to look at plain iteration again.
    #[inline(always)]
    pub(super) fn ready(&mut self) -> bool {
        // (`plain_steps` is NaN until a plain window was seen.)
        let worth = self.plain_steps >= WORTH_FROM_STEPS;
        if self.kmax == 0 || !self.res_valid || !worth {
            return false;
        }
        self.since_plain += 1;
        if self.since_plain >= PROBE_INTERVAL {
            return false;
        }
        if !self.backoff.ready() {
            return false;
        }
        self.tried = true;
        true
    }

    /// A window converged by `steps` subspace steps: what plain iteration takes, where
    /// this step was not tried first.
    #[inline(always)]
    pub(super) fn observe(&mut self, steps: usize) {
        if !self.tried {
            let steps = steps as f64;
            self.plain_steps = if self.plain_steps.is_nan() {
                steps
            } else {
                self.plain_steps + PLAIN_WEIGHT * (steps - self.plain_steps)
            };
            self.since_plain = 0;
        }
    }

    /// The step's bound held.
    pub(super) fn passed(&mut self, added: usize) {
        self.added = added;
        self.backoff.passed();
    }

    /// The step's bound failed (or it could not finish): search deeper next time; at the
    /// deepest, wait before trying again. R no longer follows Q.
    pub(super) fn missed(&mut self) {
        self.added = 0;
        self.res_valid = false;
        if 2 * (self.depth + 1) <= self.kmax {
            self.depth += 1;
        } else {
            self.backoff.missed();
        }
    }

    /// Directions the next [`Augmented::step`] may add.
    fn columns(&self) -> usize {
        (2 * self.depth).min(self.kmax)
    }

    /// Make `tmp[..d]` orthonormal to Q and to P's first k columns and store it as P's
    /// column k; false if nothing is left of it.
    #[inline(always)]
    fn append(&mut self, q: &[f64], k: usize) -> bool {
        let (d, r) = (self.d, self.r);
        let v = &mut self.sc.tmp[..d];
        if !project_out(v, q, d, r, &mut self.sc.coef) {
            return false;
        }
        if k > 0 && !project_out(v, &self.sc.p[..k * d], d, k, &mut self.sc.coef) {
            return false;
        }
        self.sc.p[k * d..(k + 1) * d].copy_from_slice(v);
        true
    }

    /// With L the Cholesky factor of B and U = [α β]: V = B⁻¹ U (as Vᵀ, 2 × r) and the
    /// inverse of the capacitance diag(1, −1) + Uᵀ V, so that
    /// B'⁻¹ X = B⁻¹ X − V C⁻¹ Uᵀ B⁻¹ X. False where the capacitance is too close to
    /// singular for that (B' then gets its own factor).
    #[inline(always)]
    fn prepare_woodbury(&mut self, chol: &[f64], alpha: &[f64], beta: &[f64]) -> bool {
        let r = self.r;
        for i in 0..r {
            self.sc.vt[2 * i] = alpha[i];
            self.sc.vt[2 * i + 1] = beta[i];
        }
        solve_rows(chol, &mut self.sc.vt, r, 2);
        let (mut aa, mut ab, mut ba, mut bb) = (0.0, 0.0, 0.0, 0.0);
        for i in 0..r {
            let (va, vb) = (self.sc.vt[2 * i], self.sc.vt[2 * i + 1]);
            aa += alpha[i] * va;
            ab += alpha[i] * vb;
            ba += beta[i] * va;
            bb += beta[i] * vb;
        }
        let (c00, c01, c11) = (1.0 + aa, 0.5 * (ab + ba), bb - 1.0);
        let det = c00 * c11 - c01 * c01;
        let scale = c00.abs() * c11.abs() + c01 * c01;
        if !(det.is_finite() && det.abs() > WOODBURY_MIN_DET * scale) {
            return false;
        }
        self.cap_inv = [c11 / det, -c01 / det, c00 / det];
        self.woodbury = true;
        true
    }

    /// Zᵀ ← (B'⁻¹ Z)ᵀ for the k columns of Z stored as Zᵀ.
    #[inline(always)]
    fn solve_bp(&mut self, chol: &[f64], alpha: &[f64], beta: &[f64], k: usize) {
        let r = self.r;
        let zt = &mut self.sc.zt[..r * k];
        solve_rows(chol, zt, r, k);
        if !self.woodbury {
            return;
        }
        // Uᵀ (B⁻¹ X) (2 × k), then C⁻¹ of it, then X −= V (that).
        let (mut ua, mut ub) = ([0.0f64; 2 * MAX_DEPTH], [0.0f64; 2 * MAX_DEPTH]);
        for i in 0..r {
            let xi = &zt[i * k..(i + 1) * k];
            for t in 0..k {
                ua[t] += alpha[i] * xi[t];
                ub[t] += beta[i] * xi[t];
            }
        }
        let [i00, i01, i11] = self.cap_inv;
        let (mut ga, mut gb) = ([0.0f64; 2 * MAX_DEPTH], [0.0f64; 2 * MAX_DEPTH]);
        for t in 0..k {
            ga[t] = i00 * ua[t] + i01 * ub[t];
            gb[t] = i01 * ua[t] + i11 * ub[t];
        }
        for i in 0..r {
            let (va, vb) = (self.sc.vt[2 * i], self.sc.vt[2 * i + 1]);
            let xi = &mut zt[i * k..(i + 1) * k];
            for t in 0..k {
                xi[t] -= va * ga[t] + vb * gb[t];
            }
        }
    }

    /// Λ = cᵀ Z + E (k × k) from cᵀ and Zᵀ (k × r).
    #[inline(always)]
    fn lambda_of_z(&mut self, k: usize) {
        let r = self.r;
        self.sc.lam[..k * k].copy_from_slice(&self.sc.e[..k * k]);
        for i in 0..r {
            let (ci, zi) = (
                &self.sc.ct[i * k..(i + 1) * k],
                &self.sc.zt[i * k..(i + 1) * k],
            );
            for (col, z) in self.sc.lam[..k * k].chunks_exact_mut(k).zip(zi) {
                for (x, c) in col.iter_mut().zip(ci) {
                    *x += c * z;
                }
            }
        }
    }

    /// Tᵀ = (Z Λ)ᵀ (k × r) from Zᵀ and Λ.
    #[inline(always)]
    fn t_of_z(&mut self, k: usize) {
        let r = self.r;
        for i in 0..r {
            let zi = &self.sc.zt[i * k..(i + 1) * k];
            let ti = &mut self.sc.tt[i * k..(i + 1) * k];
            for (tv, col) in ti.iter_mut().zip(self.sc.lam[..k * k].chunks_exact(k)) {
                *tv = zi.iter().zip(col).map(|(z, c)| z * c).sum();
            }
        }
    }

    /// The step for G (`g`, d × d) after the slide (h_new, h_old), given Q, Y = G Q (slid),
    /// α = Qᵀ h_new, β = Qᵀ h_old, and B (Qᵀ G_prev Q, or B' already where `b_slid`) with
    /// its Cholesky factor (of B' where `chol_slid`). `target`: a Riccati residual small
    /// enough (it is added to the bound). See the module's text.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    pub(super) fn step(
        &mut self,
        g: &[f64],
        columns: (&[f64], &[f64]),
        q: &mut [f64],
        y: &mut [f64],
        slide: (&[f64], &[f64]),
        b: &mut [f64],
        chol: &mut [f64],
        slid: (bool, bool),
        target: f64,
    ) -> Outcome {
        let key = (self.d, self.r, self.kmax);
        self.sc = pool::check_out(&SCRATCH_POOL, &key).unwrap_or_else(|| Scratch::new(key));
        let outcome = self.step_in(g, columns, q, y, slide, b, chol, slid, target);
        pool::check_in(&SCRATCH_POOL, key, std::mem::take(&mut self.sc));
        outcome
    }

    /// [`Augmented::step`] with the scratch lent.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn step_in(
        &mut self,
        g: &[f64],
        (h_new, h_old): (&[f64], &[f64]),
        q: &mut [f64],
        y: &mut [f64],
        (alpha, beta): (&[f64], &[f64]),
        b: &mut [f64],
        chol: &mut [f64],
        (b_slid, chol_slid): (bool, bool),
        target: f64,
    ) -> Outcome {
        let (d, r) = (self.d, self.r);
        // B' = Qᵀ G Q = B + α αᵀ − β βᵀ, and how to solve with it: by its factor where
        // step 0 made it, else by B's factor and Woodbury's formula.
        self.woodbury = false;
        if b_slid {
            if !chol_slid {
                return Outcome::Skipped;
            }
        } else {
            for j in 0..r {
                let col = &mut b[j * r..(j + 1) * r];
                axpy(alpha[j], alpha, col);
                axpy(-beta[j], beta, col);
            }
            if !self.prepare_woodbury(chol, alpha, beta) && !cholesky(chol, b, r) {
                return Outcome::Skipped;
            }
        }
        // P: the slide's columns, then Krylov blocks G P, each orthonormal to Q and to
        // the columns before it; W = G P.
        let kmax = self.columns();
        let mut k = 0;
        for h in [h_new, h_old] {
            self.sc.tmp[..d].copy_from_slice(h);
            if k < kmax && self.append(q, k) {
                k += 1;
            }
        }
        let mut level = (0, k);
        while level.1 > level.0 {
            let (from, to) = level;
            mat_mul(
                &mut self.sc.w[from * d..to * d],
                g,
                &self.sc.p[from * d..to * d],
                d,
                d,
                to - from,
            );
            for col in from..to {
                if k < kmax {
                    let (w, tmp) = (&self.sc.w, &mut self.sc.tmp);
                    tmp[..d].copy_from_slice(&w[col * d..(col + 1) * d]);
                    if self.append(q, k) {
                        k += 1;
                    }
                }
            }
            level = (to, k);
        }
        if k == 0 {
            return Outcome::Skipped;
        }
        let (kk, rk, dk) = (k * k, r * k, d * k);
        // c = Qᵀ W, E = Pᵀ W.
        mat_tmul(&mut self.sc.c[..rk], q, &self.sc.w[..dk], d, r, k);
        mat_tmul(
            &mut self.sc.e[..kk],
            &self.sc.p[..dk],
            &self.sc.w[..dk],
            d,
            k,
            k,
        );
        symmetrize(&mut self.sc.e[..kk], k);
        // The Riccati fixed point Z ← B'⁻¹ (Z Λ(Z) − c), Λ(Z) = cᵀZ + E, from Z = −B'⁻¹ c,
        // on Zᵀ (k × r: the k right-hand sides of each row side by side). With
        // T = Z Λ(Z), B' Z_t = T_(t−1) − c, so Z_t's residual B'Z_t + c − T_t is
        // T_(t−1) − T_t: known without a product with B'.
        transpose(&mut self.sc.ct[..rk], &self.sc.c[..rk], r, k);
        for (z, c) in self.sc.zt[..rk].iter_mut().zip(&self.sc.ct[..rk]) {
            *z = -c;
        }
        self.solve_bp(chol, alpha, beta, k);
        self.sc.tt_prev[..rk].fill(0.0);
        let mut inside = f64::INFINITY;
        for iteration in 0..RICCATI_MAX {
            self.lambda_of_z(k);
            self.t_of_z(k);
            let (mut moved, mut size) = (0.0, 0.0);
            for (a, b) in self.sc.tt_prev[..rk].iter().zip(&self.sc.tt[..rk]) {
                moved += (a - b) * (a - b);
                size += b * b;
            }
            if !(moved.is_finite() && size.is_finite()) {
                return Outcome::Skipped;
            }
            inside = moved.sqrt();
            if inside <= target
                || moved <= RICCATI_TOL * RICCATI_TOL * size
                || iteration + 1 == RICCATI_MAX
            {
                break;
            }
            for ((zn, t), c) in self.sc.zt[..rk]
                .iter_mut()
                .zip(&self.sc.tt[..rk])
                .zip(&self.sc.ct[..rk])
            {
                *zn = t - c;
            }
            self.solve_bp(chol, alpha, beta, k);
            std::mem::swap(&mut self.sc.tt, &mut self.sc.tt_prev);
        }
        let size2: f64 = self.sc.zt[..rk].iter().map(|z| z * z).sum();
        if !inside.is_finite() || size2 > RICCATI_DIVERGED * RICCATI_DIVERGED {
            return Outcome::Skipped;
        }
        transpose(&mut self.sc.z[..rk], &self.sc.zt[..rk], k, r);
        // N = I + Z Φ Zᵀ: with ZᵀZ = V diag(s) Vᵀ, Φ = V diag(f(s)) Vᵀ,
        // f(s) = ((1 + s)^(−1/2) − 1)/s = −1/(√(1+s) (1 + √(1+s))); M1 = I + ZᵀZ Φ.
        mat_tmul(
            &mut self.sc.zz[..kk],
            &self.sc.z[..rk],
            &self.sc.z[..rk],
            r,
            k,
            k,
        );
        symmetrize(&mut self.sc.zz[..kk], k);
        self.sc.work_k[..kk].copy_from_slice(&self.sc.zz[..kk]);
        symmetric_eigen(
            &mut self.sc.work_k[..kk],
            k,
            &mut self.sc.vk[..kk],
            &mut self.sc.wk[..k],
        );
        self.sc.phi[..kk].fill(0.0);
        self.sc.inv1[..kk].fill(0.0);
        for t in 0..k {
            let s = self.sc.wk[t].max(0.0);
            let root = (1.0 + s).sqrt();
            let f = -1.0 / (root * (1.0 + root));
            let v = &self.sc.vk[t * k..(t + 1) * k];
            for j in 0..k {
                for i in 0..k {
                    self.sc.phi[j * k + i] += f * v[i] * v[j];
                    self.sc.inv1[j * k + i] += v[i] * v[j] / (1.0 + s);
                }
            }
        }
        mat_mul(
            &mut self.sc.m1[..kk],
            &self.sc.zz[..kk],
            &self.sc.phi[..kk],
            k,
            k,
            k,
        );
        for t in 0..k {
            self.sc.m1[t * k + t] += 1.0;
        }
        // Products with the old basis, before it moves.
        mat_mul(&mut self.sc.qz[..dk], q, &self.sc.z[..rk], d, r, k);
        mat_mul(&mut self.sc.yz[..dk], y, &self.sc.z[..rk], d, r, k);
        mat_mul(&mut self.sc.rz[..dk], &self.res, &self.sc.z[..rk], d, r, k);
        // PᵀR (k × r) into rt.
        mat_tmul(&mut self.sc.rt[..rk], &self.sc.p[..dk], &self.res, d, k, r);
        // X2 = W − Q c − P E: the part of W outside span(S).
        mat_mul(&mut self.sc.x2[..dk], q, &self.sc.c[..rk], d, r, k);
        mat_mul(
            &mut self.sc.tmp[..dk],
            &self.sc.p[..dk],
            &self.sc.e[..kk],
            d,
            k,
            k,
        );
        for ((x, w), pe) in self.sc.x2[..dk]
            .iter_mut()
            .zip(&self.sc.w[..dk])
            .zip(&self.sc.tmp[..dk])
        {
            *x = w - *x - pe;
        }
        // Q⁺ = Q + (QZ Φ − P M1) Zᵀ and Y⁺ = Y + (YZ Φ − W M1) Zᵀ.
        self.lift(Lifted::Q, k);
        add_product(q, &self.sc.tmp2[..dk], &self.sc.zt[..rk], (d, k, r));
        self.lift(Lifted::Y, k);
        add_product(y, &self.sc.tmp2[..dk], &self.sc.zt[..rk], (d, k, r));
        // R⁺ = R − P (PᵀR) + L_R Zᵀ, L_R = (RZ − P (PᵀR Z) − X2 ZᵀZ) Φ − X2.
        mat_mul(
            &mut self.sc.lam[..kk],
            &self.sc.rt[..rk],
            &self.sc.z[..rk],
            k,
            r,
            k,
        );
        mat_mul(
            &mut self.sc.tmp[..dk],
            &self.sc.p[..dk],
            &self.sc.lam[..kk],
            d,
            k,
            k,
        );
        mat_mul(
            &mut self.sc.tmp2[..dk],
            &self.sc.x2[..dk],
            &self.sc.zz[..kk],
            d,
            k,
            k,
        );
        for ((rz, ppz), xzz) in self.sc.rz[..dk]
            .iter_mut()
            .zip(&self.sc.tmp[..dk])
            .zip(&self.sc.tmp2[..dk])
        {
            *rz -= ppz + xzz;
        }
        mat_mul(
            &mut self.sc.tmp[..dk],
            &self.sc.rz[..dk],
            &self.sc.phi[..kk],
            d,
            k,
            k,
        );
        for ((l, t), x2) in self.sc.tmp2[..dk]
            .iter_mut()
            .zip(&self.sc.tmp[..dk])
            .zip(&self.sc.x2[..dk])
        {
            *l = t - x2;
        }
        for v in self.sc.rt[..rk].iter_mut() {
            *v = -*v;
        }
        add_product(
            &mut self.res,
            &self.sc.p[..dk],
            &self.sc.rt[..rk],
            (d, k, r),
        );
        add_product(
            &mut self.res,
            &self.sc.tmp2[..dk],
            &self.sc.zt[..rk],
            (d, k, r),
        );
        // The part inside span(S): R_in = (Q Z + P) (I + ZᵀZ)⁻¹ (N Res)ᵀ, with the Riccati
        // residual Res = T_(t−1) − T_t (kept as Resᵀ) and (N Res)ᵀ = Resᵀ + (ZᵀRes)ᵀ Φ Zᵀ.
        for (v, t) in self.sc.tt_prev[..rk].iter_mut().zip(&self.sc.tt[..rk]) {
            *v -= t;
        }
        // (Zᵀ Res)ᵀ = Resᵀ Z (k × k), from the rows of Zᵀ and Resᵀ.
        self.sc.work_k[..kk].fill(0.0);
        for i in 0..r {
            let (zi, ri) = (
                &self.sc.zt[i * k..(i + 1) * k],
                &self.sc.tt_prev[i * k..(i + 1) * k],
            );
            for (col, z) in self.sc.work_k[..kk].chunks_exact_mut(k).zip(zi) {
                for (x, res) in col.iter_mut().zip(ri) {
                    *x += res * z;
                }
            }
        }
        mat_mul(
            &mut self.sc.m2[..kk],
            &self.sc.work_k[..kk],
            &self.sc.phi[..kk],
            k,
            k,
            k,
        );
        mat_mul(
            &mut self.sc.rt[..rk],
            &self.sc.m2[..kk],
            &self.sc.zt[..rk],
            k,
            k,
            r,
        );
        for (v, res) in self.sc.rt[..rk].iter_mut().zip(&self.sc.tt_prev[..rk]) {
            *v += res;
        }
        for (x, (qz, p)) in self.sc.tmp[..dk]
            .iter_mut()
            .zip(self.sc.qz[..dk].iter().zip(&self.sc.p[..dk]))
        {
            *x = qz + p;
        }
        mat_mul(
            &mut self.sc.tmp2[..dk],
            &self.sc.tmp[..dk],
            &self.sc.inv1[..kk],
            d,
            k,
            k,
        );
        add_product(
            &mut self.res,
            &self.sc.tmp2[..dk],
            &self.sc.rt[..rk],
            (d, k, r),
        );
        let mut res2 = 0.0;
        for x in &self.res {
            res2 += x * x;
        }
        // B̃ = B' + Z (E Zᵀ − cᵀ) − c Zᵀ.
        mat_mul(
            &mut self.sc.rt[..rk],
            &self.sc.e[..kk],
            &self.sc.zt[..rk],
            k,
            k,
            r,
        );
        for (v, c) in self.sc.rt[..rk].iter_mut().zip(&self.sc.ct[..rk]) {
            *v -= c;
        }
        add_product(b, &self.sc.z[..rk], &self.sc.rt[..rk], (r, k, r));
        for (v, z) in self.sc.rt[..rk].iter_mut().zip(&self.sc.zt[..rk]) {
            *v = -z;
        }
        add_product(b, &self.sc.c[..rk], &self.sc.rt[..rk], (r, k, r));
        // B⁺ = B̃ + U Zᵀ + Z Uᵀ, U = B̃ Z Φ + ½ Z Φ (Zᵀ B̃ Z) Φ.
        mat_mul(&mut self.sc.t[..rk], b, &self.sc.z[..rk], r, r, k);
        mat_tmul(
            &mut self.sc.lam[..kk],
            &self.sc.z[..rk],
            &self.sc.t[..rk],
            r,
            k,
            k,
        );
        symmetrize(&mut self.sc.lam[..kk], k);
        mat_mul(
            &mut self.sc.work_k[..kk],
            &self.sc.lam[..kk],
            &self.sc.phi[..kk],
            k,
            k,
            k,
        );
        mat_mul(
            &mut self.sc.lam[..kk],
            &self.sc.phi[..kk],
            &self.sc.work_k[..kk],
            k,
            k,
            k,
        );
        for x in self.sc.lam[..kk].iter_mut() {
            *x *= 0.5;
        }
        mat_mul(
            &mut self.sc.u[..rk],
            &self.sc.t[..rk],
            &self.sc.phi[..kk],
            r,
            k,
            k,
        );
        mat_mul(
            &mut self.sc.z_next[..rk],
            &self.sc.z[..rk],
            &self.sc.lam[..kk],
            r,
            k,
            k,
        );
        for (u, zs) in self.sc.u[..rk].iter_mut().zip(&self.sc.z_next[..rk]) {
            *u += zs;
        }
        add_product(b, &self.sc.u[..rk], &self.sc.zt[..rk], (r, k, r));
        transpose(&mut self.sc.rt[..rk], &self.sc.u[..rk], r, k);
        add_product(b, &self.sc.z[..rk], &self.sc.rt[..rk], (r, k, r));
        symmetrize(b, r);
        if !cholesky(chol, b, r) {
            self.res_valid = false;
            return Outcome::Moved;
        }
        // Rounding of the recurrence: a few ulps of B's scale per window.
        let scale: f64 = (0..r).map(|c| b[c * r + c]).sum();
        self.slack += 8.0 * f64::EPSILON * scale;
        let residual = res2.sqrt() + self.slack;
        Outcome::Done { residual, added: k }
    }

    /// tmp2 ← X Z Φ − V M1 for (X Z, V) = (Q Z, P) or (Y Z, W).
    #[inline(always)]
    fn lift(&mut self, which: Lifted, k: usize) {
        let (d, kk, dk) = (self.d, k * k, self.d * k);
        let (xz, v) = match which {
            Lifted::Q => (&self.sc.qz, &self.sc.p),
            Lifted::Y => (&self.sc.yz, &self.sc.w),
        };
        mat_mul(
            &mut self.sc.tmp2[..dk],
            &xz[..dk],
            &self.sc.phi[..kk],
            d,
            k,
            k,
        );
        mat_mul(&mut self.sc.tmp[..dk], &v[..dk], &self.sc.m1[..kk], d, k, k);
        for (l, vm) in self.sc.tmp2[..dk].iter_mut().zip(&self.sc.tmp[..dk]) {
            *l -= vm;
        }
    }
}

/// Which basis [`Augmented::lift`] corrects.
#[derive(Clone, Copy)]
enum Lifted {
    Q,
    Y,
}

/// C (`rows × cols`) += L (`rows × k`) · Rt (`k × cols`), column-major, k ≤ 2 · MAX_DEPTH.
#[inline(always)]
fn add_product(c: &mut [f64], l: &[f64], rt: &[f64], (rows, k, cols): (usize, usize, usize)) {
    let mut neg = [0.0f64; 2 * MAX_DEPTH];
    for j in 0..cols {
        for t in 0..k {
            neg[t] = -rt[j * k + t];
        }
        gemv_sub(&mut c[j * rows..(j + 1) * rows], l, &neg[..k], rows, k);
    }
}

/// out (`cols × rows`) ← aᵀ for a `rows × cols`, column-major.
#[inline(always)]
fn transpose(out: &mut [f64], a: &[f64], rows: usize, cols: usize) {
    for c in 0..rows {
        for t in 0..cols {
            out[c * cols + t] = a[t * rows + c];
        }
    }
}

/// X ← (L Lᵀ)⁻¹ X for the Cholesky factor L (`n × n`, as [`cholesky`] leaves it) and
/// `k` ≤ 2 · `MAX_DEPTH` right-hand sides stored side by side (row i of X is
/// `xt[i·k..(i+1)·k]`).
#[inline(always)]
fn solve_rows(l: &[f64], xt: &mut [f64], n: usize, k: usize) {
    match k {
        1 => solve_rows_k::<1>(l, xt, n),
        2 => solve_rows_k::<2>(l, xt, n),
        3 => solve_rows_k::<3>(l, xt, n),
        4 => solve_rows_k::<4>(l, xt, n),
        5 => solve_rows_k::<5>(l, xt, n),
        6 => solve_rows_k::<6>(l, xt, n),
        7 => solve_rows_k::<7>(l, xt, n),
        _ => solve_rows_k::<8>(l, xt, n),
    }
}

#[inline(always)]
fn solve_rows_k<const K: usize>(l: &[f64], xt: &mut [f64], n: usize) {
    // L Y = X, by the columns of L.
    for j in 0..n {
        let inv = 1.0 / l[j * n + j];
        let mut xj = [0.0f64; K];
        for t in 0..K {
            xj[t] = xt[j * K + t] * inv;
            xt[j * K + t] = xj[t];
        }
        let col = &l[j * n + j + 1..(j + 1) * n];
        let tail = &mut xt[(j + 1) * K..n * K];
        for (lij, xi) in col.iter().zip(tail.chunks_exact_mut(K)) {
            for t in 0..K {
                xi[t] -= lij * xj[t];
            }
        }
    }
    // Lᵀ X = Y, from the last row (two sums per row: half the dependency chain).
    for i in (0..n).rev() {
        let col = &l[i * n + i + 1..(i + 1) * n];
        let (head, tail) = xt.split_at_mut((i + 1) * K);
        let (mut acc0, mut acc1) = ([0.0f64; K], [0.0f64; K]);
        let mut pairs = col.chunks_exact(2).zip(tail.chunks_exact(2 * K));
        for (lj, xj) in &mut pairs {
            for t in 0..K {
                acc0[t] += lj[0] * xj[t];
                acc1[t] += lj[1] * xj[K + t];
            }
        }
        if col.len() % 2 == 1 {
            let last = col.len() - 1;
            for t in 0..K {
                acc0[t] += col[last] * tail[last * K + t];
            }
        }
        let inv = 1.0 / l[i * n + i];
        let xi = &mut head[i * K..(i + 1) * K];
        for t in 0..K {
            xi[t] = (xi[t] - (acc0[t] + acc1[t])) * inv;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::Tracker;
    use crate::numeric::ident::TrackingSettings;
    use nalgebra::{DMatrix, DVector};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A stream of columns h = A x + σ e (A d × r fixed, x, e standard normal): G, the sum
    /// of h hᵀ over the last j, has a gap after λ_r, and each slide changes it by
    /// h_new h_newᵀ − h_old h_oldᵀ — what the tracker sees.
    #[test]
    fn the_step_keeps_q_y_b_and_r_exact_and_its_bound_above_the_true_residual() {
        let (d, r, j, sigma) = (40, 12, 120, 0.3);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut normal = || -> f64 {
            // Box–Muller (the test needs no distribution crate).
            let (u, v): (f64, f64) = (rng.random_range(1e-12..1.0), rng.random_range(0.0..1.0));
            (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
        };
        let a = DMatrix::from_fn(d, r, |_, _| normal());
        let total = j + 400;
        let cols: Vec<DVector<f64>> = (0..total)
            .map(|_| {
                let x = DVector::from_fn(r, |_, _| normal());
                &a * x + DVector::from_fn(d, |_, _| sigma * normal())
            })
            .collect();
        let mut g = DMatrix::zeros(d, d);
        for h in &cols[..j] {
            g += h * h.transpose();
        }
        // (m, l, i) with 2(m+l)i = d = 40 and 2mi + n = r = 12: m = 1, l = 4, i = 4, n = 4.
        let mut tracker = Tracker::new((1, 4, 4, j), 4, 0, false);
        assert_eq!((tracker.d, tracker.r), (d, r));
        let h0 = DMatrix::from_columns(&cols[..j]);
        let svd = h0.svd(true, false);
        let mut order: Vec<usize> = (0..svd.singular_values.len()).collect();
        order.sort_by(|&x, &y| svd.singular_values[y].total_cmp(&svd.singular_values[x]));
        let u_all = svd.u.unwrap();
        let u = DMatrix::from_fn(d, order.len(), |row, c| u_all[(row, order[c])]);
        let s = DVector::from_fn(order.len(), |c, _| svd.singular_values[order[c]]);
        tracker.seed(&u, &s, 1.0);
        let settings = TrackingSettings::default();
        tracker
            .advance(g.as_slice(), None, false, &settings)
            .unwrap();
        // Plain iteration is taken to need two steps here, so the step is tried.
        tracker.aug.plain_steps = 2.0;
        let scale = g.norm();
        let mut decided = 0;
        for t in j..total {
            let (h_new, h_old) = (&cols[t], &cols[t - j]);
            g += h_new * h_new.transpose() - h_old * h_old.transpose();
            tracker
                .advance(
                    g.as_slice(),
                    Some((h_new.as_slice(), h_old.as_slice())),
                    true,
                    &settings,
                )
                .unwrap();
            tracker.aug.plain_steps = 2.0;
            if tracker.aug.added == 0 {
                continue;
            }
            decided += 1;
            let q = DMatrix::from_column_slice(d, r, &tracker.q);
            let y = DMatrix::from_column_slice(d, r, &tracker.y);
            let b = DMatrix::from_column_slice(r, r, &tracker.b);
            let gq = &g * &q;
            let exact_b = q.transpose() * &gq;
            let exact_r = &gq - &q * &exact_b;
            let kept = DMatrix::from_column_slice(d, r, &tracker.aug.res);
            assert!((q.transpose() * &q - DMatrix::identity(r, r)).amax() < 1e-12);
            assert!((&y - &gq).amax() < 1e-12 * scale, "Y at {t}");
            assert!((&b - &exact_b).amax() < 1e-12 * scale, "B at {t}");
            assert!(
                (&kept - &exact_r).norm() <= tracker.aug.slack + 1e-12 * scale,
                "R at {t}: {:e} off, slack {:e}",
                (&kept - &exact_r).norm(),
                tracker.aug.slack
            );
            assert!(
                tracker.residual >= exact_r.norm(),
                "the bound's residual {:e} below the true {:e} at {t}",
                tracker.residual,
                exact_r.norm()
            );
        }
        assert!(decided >= 300, "the step decided {decided} of 400 windows");
    }
}
