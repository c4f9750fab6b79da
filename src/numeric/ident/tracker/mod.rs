//! The numerics of the tracked path: the signal subspace of G = H Hᵀ followed from one
//! window to the next by subspace (orthogonal) iteration, and the identification done
//! in that subspace's r-dimensional coordinates.
//!
//! # Why this is the same algorithm
//!
//! The batch computation uses, of H = U S Vᵀ, only the dominant r-dimensional left
//! singular subspace (through W = U[:, 0:r] S11) and its complement restricted to the past
//! rows (through U12). Let Q (2p × r) be any orthonormal basis of the dominant subspace and
//! B = Qᵀ G Q = C Cᵀ (Cholesky). Then W' = Q C satisfies W' W'ᵀ = W Wᵀ, so W' = W O for an
//! orthogonal O, and the least squares is unchanged by O. With Q_p = Q[0:p, :] and
//! K = Q_pᵀ Q_p, the complement enters only through U12 U12ᵀ = I − Q_p Q_pᵀ, so
//!
//! ```text
//! M = U12ᵀ W_p,   MᵀM = Cᵀ (K − K²) C,   𝒯' = Vqᵀ Cᵀ (I − K) Q_pᵀ
//! ```
//!
//! with Vq the n dominant eigenvectors of MᵀM; 𝒯' = Σ 𝒯 differs from the batch 𝒯 by an
//! invertible n × n factor (a change of state coordinates), which leaves the Markov
//! parameters unchanged. Everything after G Q is r × r or smaller.
//!
//! # Tracking and its trust test
//!
//! Each step is Q ← orth(G Q) (classical Gram–Schmidt, a second pass where the first
//! cancelled more than 1 − 1/√2 of a column), then Y = G Q, B = Qᵀ Y and
//! the residual ‖Y − Q B‖_F. A Davis–Kahan bound turns the residual into a bound on the
//! angle between Q and the dominant subspace of G:
//!
//! ```text
//! sin θ ≤ ‖G Q − Q B‖_F / (λ_min(B) − λ_(r+1))
//! ```
//!
//! λ_(r+1) comes from one vector v kept in the complement and power-iterated there (its
//! Rayleigh quotient), λ_min(B) and λ_max(B) from inverse and direct power iteration on B.
//! Steps repeat until the bound is below max(absolute, relative · s_(r+1)/s_r) (see
//! [`crate::numeric::ident::TrackingSettings`]), or the caller falls back to the batch path. Step
//! 0 tries the previous Q first, bounding its residual through the rank-two change of G
//! without a product with G ([`Tracker::advance`]); where plain iteration takes two or
//! more steps per window, the augmented Rayleigh–Ritz step ([`augmented`]) comes next,
//! under the same bound, before any subspace step. In
//! floating point the residual cannot fall below ~eps·λ₁, so the bound itself refuses the
//! windows whose dynamic range G cannot resolve (G squares the condition number).

mod augmented;

use std::cell::RefCell;

use nalgebra::{DMatrix, DVector};

use crate::numeric::ident::{IdentPath, IdentReport, OrderCriterion, write_model};
use crate::numeric::ident::{TrackingReport, TrackingSettings};
use crate::numeric::linalg::{
    EigenScratch, ORTHOGONAL_CLUSTER, UpdatedEigen, axpy, cholesky, cholesky_solve, dot_fast,
    gemv_sub, gemv_t, gram, lcg_uniform, mat_mul, mat_mul_lower, mat_tmul, orthonormalize,
    orthonormalize_scratch, project_out, symmetric_eigen, symmetric_eigen_largest,
    symmetric_eigen_top, symmetric_eigenvalues,
};
use crate::numeric::model::StateSpace;
use crate::numeric::pool::{self, Pool};

use augmented::{Augmented, Outcome};

/// Smallest λ_r/λ₁ of G for which an ill-separated window is accepted unconverged: below
/// it λ_r and λ_(r+1) are not resolved in G at all (a window whose output grows by orders
/// of magnitude), and the batch path decides.
const RESOLVABLE: f64 = 1e-8;

/// Largest condition number of the least squares the tracked path accepts (it computes
/// it from RᵀR, which resolves no more).
const MAX_TRACKED_LS_CONDITION: f64 = 1e7;

/// Eigenvalues of Q_kᵀ G Q_k closer than this fraction of the largest have their Ritz
/// vectors orthogonalized to each other during inverse iteration (the others come out
/// orthogonal to ~eps/`RITZ_CLUSTER`, and Gram–Schmidt finishes them).
const RITZ_CLUSTER: f64 = 1e-8;

/// Guard vectors are used only where plain subspace iteration converges more than this
/// many times slower per step than the rate they buy: where it is fast enough (a clean
/// gap after s_r, e.g. random systems at σ = 0.01 relative, where one step suffices)
/// their Rayleigh–Ritz would only cost.
const GUARD_TRIGGER: f64 = 10.0;

/// Longest wait between two attempts of step 0 (samples): under noise the subspace moves
/// every slide and step 0 rarely passes.
const STEP0_MAX_BACKOFF: u32 = 64;

/// Exponential back-off of an attempt that rarely pays: after a miss it waits 1, 2, 4, …
/// up to `max` windows before the next try; a pass brings the wait back to one.
#[derive(Debug, Clone, Copy)]
struct Backoff {
    wait: u32,
    next: u32,
    max: u32,
}

impl Backoff {
    const fn new(max: u32) -> Self {
        Self {
            wait: 0,
            next: 1,
            max,
        }
    }

    /// Whether to try this window (else one window of the wait is counted off).
    #[inline(always)]
    fn ready(&mut self) -> bool {
        if self.wait == 0 {
            return true;
        }
        self.wait -= 1;
        false
    }

    #[inline(always)]
    fn missed(&mut self) {
        self.wait = self.next;
        self.next = (2 * self.next).min(self.max);
    }

    #[inline(always)]
    fn passed(&mut self) {
        self.next = 1;
    }
}

/// Rows of H from which the plain tracker tries the augmented Rayleigh–Ritz step before
/// a subspace step ([`augmented`]); below it a subspace step costs no more than the step.
const AUGMENTED_MIN_ROWS: usize = 24;

/// Why the tracked computation was not used for a window.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Untrusted {
    /// The angle bound stayed above the tolerance.
    NotConverged,
    /// G Q lost rank (Gram–Schmidt broke down) or B was not positive definite.
    Breakdown,
    /// The least squares was singular.
    Singular,
}

/// A decomposition of G afresh (more than one sample since the last window): a copy of
/// G, its eigenvalues and vectors and the eigensolver's scratch — the thread's, per
/// (d, pairs) ([`pool`]).
#[derive(Debug)]
struct FreshScratch {
    g: Vec<f64>,
    w: Vec<f64>,
    v: Vec<f64>,
    scratch: EigenScratch,
}

impl FreshScratch {
    fn new(d: usize, cap: usize) -> Self {
        Self {
            g: vec![0.0; d * d],
            w: vec![0.0; d],
            v: vec![0.0; d * cap],
            scratch: EigenScratch::new(d, cap),
        }
    }
}

/// Buffers of a window's solve, per (p, p + m + l, r): rows 0..p of Q (for K), rows
/// 0..p+m+l (what the least squares reads) and W = Q C on those rows.
#[derive(Debug, Clone, Default)]
struct SolveScratch {
    q_p: Vec<f64>,
    q_top: Vec<f64>,
    w: Vec<f64>,
}

impl SolveScratch {
    fn new(p: usize, top: usize, r: usize) -> Self {
        Self {
            q_p: vec![0.0; p * r],
            q_top: vec![0.0; top * r],
            w: vec![0.0; top * r],
        }
    }
}

thread_local! {
    static SOLVE_POOL: Pool<(usize, usize, usize), SolveScratch> = const { RefCell::new(Vec::new()) };
    static FRESH_POOL: Pool<(usize, usize), FreshScratch> = const { RefCell::new(Vec::new()) };
}

/// Buffers and state of the tracker (sizes fixed at construction).
#[derive(Debug, Clone)]
pub(crate) struct Tracker {
    d: usize,
    r: usize,
    n: usize,
    p: usize,
    m: usize,
    l: usize,
    /// Guard vectors in use (0: the iteration runs on the r signal vectors alone; chosen
    /// at each seed, at most `max_guard`) and the iterated block's width r + g.
    guard: usize,
    max_guard: usize,
    kb: usize,
    /// With guard vectors: the iterated block Q_k (d × (r+g)), G Q_k, the next product's
    /// input, and whether G Q_k is valid for the current G.
    qk: Vec<f64>,
    yk: Vec<f64>,
    zk: Vec<f64>,
    yk_valid: bool,
    alpha_k: Vec<f64>,
    beta_k: Vec<f64>,
    /// Rayleigh–Ritz: Q_kᵀ G Q_k, its eigenvalues and its r dominant eigenvectors.
    tk: Vec<f64>,
    tw: Vec<f64>,
    tv_raw: Vec<f64>,
    tv: Vec<f64>,
    t_scratch: EigenScratch,
    /// The updated eigendecomposition of G ([`crate::numeric::ident::SlowWindows::EigenUpdate`]):
    /// whether it is in use (chosen at each seed), whether it is G's, whether the window's
    /// rank is j (then a downdate leaves a pair at rounding, dropped); a full
    /// decomposition of G, where the slide's columns are not known (more than one sample
    /// since the last window), works in the thread's [`FreshScratch`]. `probe` is a fixed
    /// random unit vector for the residual estimate.
    eigen: UpdatedEigen,
    eigen_mode: bool,
    eigen_valid: bool,
    eigen_rank_is_j: bool,
    probe: Vec<f64>,
    /// Plain steps to take before the first Rayleigh–Ritz of the next window, and the
    /// last Rayleigh–Ritz's estimate of the steps its bound still needs.
    predicted: usize,
    steps_needed: f64,
    /// Orthonormal basis of the signal subspace (d × r).
    q: Vec<f64>,
    /// G Q of the last step (d × r), valid for the G it was computed with.
    y: Vec<f64>,
    y_valid: bool,
    z: Vec<f64>,
    /// Qᵀ G Q (r × r) and its Cholesky factor.
    b: Vec<f64>,
    chol: Vec<f64>,
    /// Complement vector (unit, ⊥ Q) and G v.
    v: Vec<f64>,
    gv: Vec<f64>,
    /// Power-iteration vectors of B's largest and smallest eigenvalues.
    x1: Vec<f64>,
    xr: Vec<f64>,
    tmp_r: Vec<f64>,
    coef: Vec<f64>,
    alpha: Vec<f64>,
    beta: Vec<f64>,
    /// ‖G Q − Q B‖_F of the last accepted basis (an upper bound after step-0 slides).
    residual: f64,
    /// Estimates of λ₁, λ_r, λ_(r+1) of G after the last step.
    lambda_1: f64,
    lambda_r: f64,
    lambda_next: f64,
    /// The last step's bound, tolerance and step count.
    bound: f64,
    tolerance: f64,
    steps: usize,
    converged: bool,
    /// When to try step 0 again (under noise it rarely passes); whether this window's
    /// step 0 left the Cholesky factor of the slid B.
    step0: Backoff,
    step0_factored: bool,
    /// The augmented Rayleigh–Ritz step and the residual matrix it follows.
    aug: Augmented,
    // Intersection (r × r and r × n).
    k: Vec<f64>,
    /// K − K².
    kn: Vec<f64>,
    mtm: Vec<f64>,
    rr: Vec<f64>,
    eig_v: Vec<f64>,
    eig_w: Vec<f64>,
    eig_scratch: EigenScratch,
    vq: Vec<f64>,
    vq_z: Vec<f64>,
    vq_valid: bool,
    k_valid: bool,
    bq: Vec<f64>,
    bq_work: Vec<f64>,
    bq_v: Vec<f64>,
    bq_w: Vec<f64>,
    intersection: Vec<f64>,
    intersection_steps: usize,
    f1: Vec<f64>,
    f2: Vec<f64>,
    qf: Vec<f64>,
    /// Rows of Q the least squares reads (p + m + l), and the thread's buffers while a
    /// window is solved (empty otherwise).
    top: usize,
    ss: SolveScratch,
    /// Least squares: RHSᵀ (r × (n+m)), LHSᵀ (r × (n+l)), X ((n+l) × (n+m)), and the
    /// SVD of the triangular factor for the condition number.
    rhs_t: Vec<f64>,
    lhs_t: Vec<f64>,
    x: Vec<f64>,
    rtr: Vec<f64>,
    rtr_v: Vec<f64>,
    rtr_w: Vec<f64>,
    ls_condition: f64,
}

impl Tracker {
    /// A tracker for H with d = 2(m+l)i rows, j columns and order n (r = 2mi + n), with
    /// room for up to `max_guard` guard vectors (at most d − r are used) and, with
    /// `eigen_update`, for the updated eigendecomposition of G (min(d, j) pairs).
    pub(crate) fn new(
        (m, l, i, j): (usize, usize, usize, usize),
        n: usize,
        max_guard: usize,
        eigen_update: bool,
    ) -> Self {
        let p = (m + l) * i;
        let d = 2 * p;
        let r = 2 * m * i + n;
        let max_guard = max_guard.min(d - r);
        let wide = if max_guard > 0 { r + max_guard } else { 0 };
        let kb = r;
        let cap = if eigen_update { d.min(j) } else { 0 };
        // This thread's first window then allocates nothing for them.
        pool::ensure(&SOLVE_POOL, (p, p + m + l, r), || {
            SolveScratch::new(p, p + m + l, r)
        });
        if cap > 0 {
            // This thread's first decomposition of G afresh then allocates nothing.
            pool::ensure(&FRESH_POOL, (d, cap), || FreshScratch::new(d, cap));
        }
        let mut seed = 0x9e37_79b9_7f4a_7c15_u64;
        let mut probe: Vec<f64> = (0..d).map(|_| lcg_uniform(&mut seed)).collect();
        let norm = dot_fast(&probe, &probe).sqrt();
        probe.iter_mut().for_each(|x| *x /= norm);
        Self {
            eigen: UpdatedEigen::new(d, cap),
            eigen_mode: false,
            eigen_valid: false,
            eigen_rank_is_j: cap == j,
            probe,
            guard: 0,
            max_guard,
            kb,
            qk: vec![0.0; d * wide],
            yk: vec![0.0; d * wide],
            zk: vec![0.0; d * wide],
            yk_valid: false,
            alpha_k: vec![0.0; wide],
            beta_k: vec![0.0; wide],
            tk: vec![0.0; wide * wide],
            tw: vec![0.0; wide],
            tv_raw: vec![0.0; wide * r],
            tv: vec![0.0; wide * r],
            predicted: 1,
            steps_needed: 1.0,
            t_scratch: EigenScratch::new(wide, if wide > 0 { r } else { 0 }),
            d,
            r,
            n,
            p,
            m,
            l,
            q: vec![0.0; d * r],
            y: vec![0.0; d * r],
            y_valid: false,
            z: vec![0.0; d * r],
            b: vec![0.0; r * r],
            chol: vec![0.0; r * r],
            v: vec![0.0; d],
            gv: vec![0.0; d],
            x1: vec![0.0; r],
            xr: vec![0.0; r],
            tmp_r: vec![0.0; r],
            coef: vec![0.0; orthonormalize_scratch((r + max_guard).max(n))],
            alpha: vec![0.0; r],
            beta: vec![0.0; r],
            residual: f64::NAN,
            lambda_1: f64::NAN,
            lambda_r: f64::NAN,
            lambda_next: f64::NAN,
            bound: f64::NAN,
            tolerance: f64::NAN,
            steps: 0,
            converged: false,
            step0: Backoff::new(STEP0_MAX_BACKOFF),
            step0_factored: false,
            aug: Augmented::new(d, r, d >= AUGMENTED_MIN_ROWS && r < d),
            k: vec![0.0; r * r],
            kn: vec![0.0; r * r],
            mtm: vec![0.0; r * r],
            rr: vec![0.0; r * r],
            eig_v: vec![0.0; r * r],
            eig_w: vec![0.0; r],
            eig_scratch: EigenScratch::new(r, n),
            vq: vec![0.0; r * n],
            vq_z: vec![0.0; r * n],
            vq_valid: false,
            k_valid: false,
            bq: vec![0.0; n * n],
            bq_work: vec![0.0; n * n],
            bq_v: vec![0.0; n * n],
            bq_w: vec![0.0; n],
            intersection: vec![0.0; n],
            intersection_steps: 0,
            f1: vec![0.0; r * n],
            f2: vec![0.0; r * n],
            qf: vec![0.0; (p + m + l) * n],
            top: p + m + l,
            ss: SolveScratch::default(),
            rhs_t: vec![0.0; r * (n + m)],
            lhs_t: vec![0.0; r * (n + l)],
            x: vec![0.0; (n + l) * (n + m)],
            rtr: vec![0.0; (n + m) * (n + m)],
            rtr_v: vec![0.0; (n + m) * (n + m)],
            rtr_w: vec![0.0; n + m],
            ls_condition: f64::NAN,
        }
    }

    /// Start from a batch SVD: Q = U[:, 0:r], v = U[:, r]. Where plain iteration is slow
    /// (s²_(r+1)/s²_r above [`GUARD_TRIGGER`] · `guard_rate`), guard vectors: as many as
    /// make s²_(r+g+1)/s²_r ≤ `guard_rate` (the rate of convergence per step), at most the
    /// room made for them, and Q_k = U[:, 0:r+g].
    pub(crate) fn seed(&mut self, u: &DMatrix<f64>, s: &DVector<f64>, guard_rate: f64) {
        let (d, r) = (self.d, self.r);
        self.guard = 0;
        let s_r = s[r - 1];
        let slow = r < s.len() && s[r] * s[r] > GUARD_TRIGGER * guard_rate * s_r * s_r;
        self.eigen_mode = false;
        if slow && self.eigen.capacity() > 0 {
            let count = s.len().min(u.ncols());
            self.eigen_valid =
                self.eigen
                    .set_descending(count, |c| s[c] * s[c], |row, c| u[(row, c)]);
            self.eigen_mode = self.eigen_valid && self.eigen.len() >= r;
        }
        while slow
            && !self.eigen_mode
            && self.guard < self.max_guard
            && r + self.guard < s.len()
            && s[r + self.guard] * s[r + self.guard] > guard_rate * s_r * s_r
        {
            self.guard += 1;
        }
        self.kb = r + self.guard;
        for c in 0..r {
            for k in 0..d {
                self.q[c * d + k] = u[(k, c)];
            }
        }
        if r < d {
            for k in 0..d {
                self.v[k] = u[(k, r)];
            }
        } else {
            self.v.fill(0.0);
        }
        self.x1.fill(0.0);
        self.x1[0] = 1.0;
        self.xr.fill(0.0);
        self.xr[r - 1] = 1.0;
        self.lambda_1 = s[0] * s[0];
        if self.guard > 0 {
            // The block starts from the r + g leading singular vectors; where the SVD has
            // fewer (non-zero) ones, from fixed pseudo-random vectors (the first step
            // orthonormalizes G Q_k).
            let kb = self.kb;
            let have = kb.min(u.ncols()).min(s.len());
            let mut seed = 0x2545_f491_4f6c_dd1d_u64;
            for c in 0..kb {
                let col = &mut self.qk[c * d..(c + 1) * d];
                if c < have && s[c] > 0.0 {
                    for (k, x) in col.iter_mut().enumerate() {
                        *x = u[(k, c)];
                    }
                } else {
                    for x in col.iter_mut() {
                        *x = lcg_uniform(&mut seed);
                    }
                }
            }
            self.yk_valid = false;
        }
        self.y_valid = false;
        self.vq_valid = false;
        self.k_valid = false;
        self.aug.reset();
    }

    /// Advance the subspace to the dominant one of `g` (d × d, column-major). `columns`
    /// gives the columns that entered and left H since the last call when exactly one
    /// sample slid the window, and `exact` whether G changed by exactly
    /// h_new h_newᵀ − h_old h_oldᵀ (not after G was recomputed from the window: then
    /// G Q_prev costs 4dr instead of d²r; the eigendecomposition follows the slide either
    /// way).
    pub(crate) fn advance(
        &mut self,
        g: &[f64],
        columns: Option<(&[f64], &[f64])>,
        exact: bool,
        settings: &TrackingSettings,
    ) -> Result<(), Untrusted> {
        if self.eigen_mode {
            return self.advance_eigen(g, columns, settings);
        }
        let slide = columns.filter(|_| exact);
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2 (checked just above).
            return unsafe { self.advance_avx2(g, slide, settings) };
        }
        self.advance_inline(g, slide, settings)
    }

    /// [`Tracker::advance`] with the updated eigendecomposition of G: the slide's
    /// downdate by h_old and update by h_new (a full decomposition of G where the columns
    /// are not known), Q the r dominant eigenvectors, B their eigenvalues (diagonal), and
    /// for the bound the residual ‖G − V Λ Vᵀ‖_F estimated as √d ‖(G − V Λ Vᵀ) x‖ for the
    /// fixed random unit x (an estimate, not a bound: the decomposition is exact to the
    /// rounding of its updates, and this measures their drift from G, which is itself
    /// recomputed from the window every j samples).
    fn advance_eigen(
        &mut self,
        g: &[f64],
        columns: Option<(&[f64], &[f64])>,
        settings: &TrackingSettings,
    ) -> Result<(), Untrusted> {
        let (d, r) = (self.d, self.r);
        self.steps = 0;
        let updated = match columns {
            Some((h_new, h_old)) if self.eigen_valid => {
                let full = self.eigen.len() == self.eigen.capacity();
                let down = self.eigen.update(h_old, -1.0, false);
                if self.eigen_rank_is_j && full {
                    // G had rank ≤ j − 1 between the two changes: the smallest pair is
                    // at rounding (with fewer pairs than j, there is room to grow).
                    self.eigen.remove_smallest();
                }
                down && self.eigen.update(h_new, 1.0, true)
            }
            _ => false,
        };
        if !updated {
            self.eigen_valid = false;
            let cap = self.eigen.capacity();
            let mut fresh = pool::check_out(&FRESH_POOL, &(d, cap))
                .unwrap_or_else(|| FreshScratch::new(d, cap));
            fresh.g.copy_from_slice(&g[..d * d]);
            let decomposed = symmetric_eigen_top(
                &mut fresh.g,
                d,
                cap,
                ORTHOGONAL_CLUSTER,
                &mut fresh.w,
                &mut fresh.v,
                &mut fresh.scratch,
            ) && {
                let (w, v) = (&fresh.w, &fresh.v);
                self.eigen
                    .set_descending(cap, |c| w[c], |row, c| v[c * d + row])
            };
            pool::check_in(&FRESH_POOL, (d, cap), fresh);
            if !decomposed {
                return Err(Untrusted::Breakdown);
            }
            self.steps = 1;
        }
        self.eigen_valid = true;
        let len = self.eigen.len();
        if len < r {
            self.eigen_valid = false;
            return Err(Untrusted::Breakdown);
        }
        self.b.fill(0.0);
        self.chol.fill(0.0);
        {
            let (values, vectors) = (self.eigen.values(), self.eigen.vectors());
            for c in 0..r {
                let src = len - 1 - c;
                let lambda = values[src];
                if lambda.is_nan() || lambda <= 0.0 {
                    return Err(Untrusted::Breakdown);
                }
                self.q[c * d..(c + 1) * d].copy_from_slice(&vectors[src * d..(src + 1) * d]);
                self.b[c * r + c] = lambda;
                self.chol[c * r + c] = lambda.sqrt();
            }
            self.lambda_1 = values[len - 1];
            self.lambda_r = values[len - r];
            self.lambda_next = if len > r { values[len - 1 - r] } else { 0.0 };
        }
        self.residual = self.eigen.residual(g, &self.probe, &mut self.gv) * (d as f64).sqrt();
        self.k_valid = false;
        self.y_valid = false;
        self.set_bound(settings);
        if self.converged {
            Ok(())
        } else {
            self.unconverged(settings)
        }
    }

    /// [`Tracker::advance`] compiled for AVX2: the kernels are inlined into it, so that
    /// their loops use 256-bit vectors.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn advance_avx2(
        &mut self,
        g: &[f64],
        slide: Option<(&[f64], &[f64])>,
        settings: &TrackingSettings,
    ) -> Result<(), Untrusted> {
        self.advance_inline(g, slide, settings)
    }

    #[inline(always)]
    fn advance_inline(
        &mut self,
        g: &[f64],
        slide: Option<(&[f64], &[f64])>,
        settings: &TrackingSettings,
    ) -> Result<(), Untrusted> {
        if self.guard > 0 {
            return self.advance_guarded(g, slide, settings);
        }
        let (d, r) = (self.d, self.r);
        self.aug.idle();
        match slide {
            Some((h_new, h_old)) if self.y_valid => {
                // G = G_prev + a aᵀ − b bᵀ, so G Q_prev = Y_prev + a αᵀ − b βᵀ with
                // α = Qᵀa, β = Qᵀb: 4dr operations instead of d²r.
                slide_product(
                    &mut self.y,
                    &self.q,
                    (&mut self.alpha, &mut self.beta),
                    (h_new, h_old),
                    d,
                    r,
                );
                let mut slid = (false, false);
                if self.step0.ready() {
                    self.steps = 0;
                    if self.step_zero(g, h_new, h_old, settings) {
                        self.step0.passed();
                        self.aug.forget();
                        return Ok(());
                    }
                    slid = (true, self.step0_factored);
                    self.step0.missed();
                }
                if settings.augmented
                    && self.aug.ready()
                    && self.augmented_step(g, (h_new, h_old), slid, settings)
                {
                    return Ok(());
                }
                self.z.copy_from_slice(&self.y);
            }
            _ => mat_mul(&mut self.z, g, &self.q, d, d, r),
        }
        self.y_valid = false;
        for step in 1..=settings.max_steps {
            self.steps = step;
            self.k_valid = false;
            if !orthonormalize(&mut self.q, &self.z, d, r, &mut self.coef) {
                return Err(Untrusted::Breakdown);
            }
            mat_mul(&mut self.y, g, &self.q, d, d, r);
            self.y_valid = true;
            if self.evaluate(g, true, settings)? {
                self.aug.observe(step);
                return Ok(());
            }
            self.z.copy_from_slice(&self.y);
        }
        self.unconverged(settings)
    }

    /// The augmented Rayleigh–Ritz step ([`augmented`]) after step 0 did not keep Q:
    /// true if its basis meets the bound (the window is done, without a product of G
    /// with Q). Otherwise Q and Y are the step's basis where it got that far (the
    /// subspace steps start from it) or as they were.
    #[inline(always)]
    fn augmented_step(
        &mut self,
        g: &[f64],
        columns: (&[f64], &[f64]),
        slid: (bool, bool),
        settings: &TrackingSettings,
    ) -> bool {
        // The Riccati residual enters the bound: a hundredth of what the last window's
        // bound allowed is small enough.
        let allowed = self.tolerance * (self.lambda_r - self.lambda_next.abs());
        let target = if allowed.is_finite() && allowed > 0.0 {
            0.01 * allowed
        } else {
            0.0
        };
        let outcome = self.aug.step(
            g,
            columns,
            &mut self.q,
            &mut self.y,
            (&self.alpha, &self.beta),
            &mut self.b,
            &mut self.chol,
            slid,
            target,
        );
        match outcome {
            Outcome::Skipped => {
                self.aug.missed();
                false
            }
            Outcome::Moved => {
                self.k_valid = false;
                self.aug.missed();
                false
            }
            Outcome::Done { residual, added } => {
                self.k_valid = false;
                self.residual = residual;
                self.complement_step(g, true);
                self.extreme_eigenvalues(2);
                self.set_bound(settings);
                if self.converged {
                    self.steps = 0;
                    self.y_valid = true;
                    self.aug.passed(added);
                    return true;
                }
                self.aug.missed();
                false
            }
        }
    }

    /// After `max_steps` without meeting the tolerance: accepted, marked not converged,
    /// where the window has no gap after s_r; otherwise refused.
    #[inline(always)]
    fn unconverged(&mut self, settings: &TrackingSettings) -> Result<(), Untrusted> {
        self.converged = false;
        let ill = settings.ill_separated * settings.ill_separated;
        let resolved = self.lambda_r >= RESOLVABLE * self.lambda_1;
        if resolved && self.lambda_next.abs() >= ill * self.lambda_r {
            // No gap after the r-th singular value: the window is not of order n (a
            // change inside it, or noise at the signal's level). The dominant subspace is
            // then ill-determined for the batch computation as well; accept the tracked
            // one, reported as not converged with its bound.
            return Ok(());
        }
        Err(Untrusted::NotConverged)
    }

    /// [`Tracker::advance`] with guard vectors: subspace iteration on the r + g vectors of
    /// Q_k, so that the r dominant directions converge at the rate λ_(r+g+1)/λ_r instead
    /// of λ_(r+1)/λ_r (on real records s_(r+1)/s_r is 0.5–0.96), and after every step the
    /// signal basis Q is extracted from Q_k by Rayleigh–Ritz (the r dominant eigenvectors of
    /// Q_kᵀ G Q_k). Then B = Qᵀ G Q is the diagonal of Ritz values (its Cholesky factor
    /// their square roots), λ_(r+1) is estimated by the largest guard Ritz value, and the
    /// bound is Davis–Kahan's as without guard vectors. Step 0 is the Rayleigh–Ritz of the
    /// previous Q_k with G Q_k updated by the slide (4d(r+g) operations, no product with G).
    #[inline(always)]
    fn advance_guarded(
        &mut self,
        g: &[f64],
        slide: Option<(&[f64], &[f64])>,
        settings: &TrackingSettings,
    ) -> Result<(), Untrusted> {
        let (d, kb) = (self.d, self.kb);
        self.y_valid = false;
        let mut updated = false;
        if let (Some((h_new, h_old)), true) = (slide, self.yk_valid) {
            slide_product(
                &mut self.yk,
                &self.qk,
                (&mut self.alpha_k, &mut self.beta_k),
                (h_new, h_old),
                d,
                kb,
            );
            updated = true;
            if self.step0.ready() {
                self.steps = 0;
                // A breakdown here (B of the slid G not positive definite) only means
                // step 0 did not pass: the steps below start from G Q_k again.
                if let Ok(true) = self.rayleigh_ritz(settings) {
                    self.step0.passed();
                    return Ok(());
                }
                self.step0.missed();
            }
        }
        let block = d * kb;
        if updated {
            self.zk[..block].copy_from_slice(&self.yk[..block]);
        } else {
            mat_mul(&mut self.zk, g, &self.qk, d, d, kb);
            self.predicted = 1;
        }
        self.yk_valid = false;
        let mut step = 0;
        let mut plain = self.predicted.clamp(1, settings.max_steps);
        while step < settings.max_steps {
            for k in 0..plain {
                step += 1;
                if !orthonormalize(&mut self.qk, &self.zk, d, kb, &mut self.coef) {
                    return Err(Untrusted::Breakdown);
                }
                mat_mul(&mut self.yk, g, &self.qk, d, d, kb);
                if k + 1 < plain {
                    self.zk[..block].copy_from_slice(&self.yk[..block]);
                }
            }
            self.steps = step;
            self.yk_valid = true;
            if self.rayleigh_ritz(settings)? {
                // The next window starts with as many plain steps as this one needed
                // (those it took less those it had to spare): one Rayleigh–Ritz per
                // window where the subspace moves alike.
                let spare = (-self.steps_needed).floor().max(0.0) as usize;
                self.predicted = step.saturating_sub(spare).max(1);
                return Ok(());
            }
            plain = (self.steps_needed.ceil().max(1.0) as usize)
                .min((settings.max_steps - step).max(1));
            self.zk[..block].copy_from_slice(&self.yk[..block]);
        }
        self.unconverged(settings)
    }

    /// Rayleigh–Ritz of Q_k (orthonormal) with Y_k = G Q_k: Q (an orthonormal basis of
    /// the r dominant Ritz vectors), Y = G Q, B = Qᵀ Y, its Cholesky factor, λ₁, λ_r,
    /// λ_(r+1) (Ritz values), the residual ‖Y − Q B‖ and the bound; and how many plain
    /// steps the bound needs to meet the tolerance at the rate θ_(r+g)/θ_r. Whether it
    /// meets it now.
    #[inline(always)]
    fn rayleigh_ritz(&mut self, settings: &TrackingSettings) -> Result<bool, Untrusted> {
        let (d, r, kb) = (self.d, self.r, self.kb);
        self.k_valid = false;
        gram(&mut self.tk, &self.qk, &self.yk, d, kb);
        // Only the span of the r vectors is used: separately computed vectors are
        // orthogonal to ~eps/RITZ_CLUSTER, and Gram–Schmidt makes them orthonormal.
        if !symmetric_eigen_top(
            &mut self.tk,
            kb,
            r,
            RITZ_CLUSTER,
            &mut self.tw,
            &mut self.tv_raw,
            &mut self.t_scratch,
        ) || !orthonormalize(&mut self.tv, &self.tv_raw, kb, r, &mut self.coef)
        {
            return Err(Untrusted::Breakdown);
        }
        mat_mul(&mut self.q, &self.qk, &self.tv, d, kb, r);
        mat_mul(&mut self.y, &self.yk, &self.tv, d, kb, r);
        self.factor_basis()?;
        self.lambda_1 = self.tw[0];
        self.lambda_r = self.tw[r - 1];
        self.lambda_next = self.tw[r];
        self.set_bound(settings);
        // Steps the bound needs at the rate θ_(r+g)/θ_r (negative: steps it had to spare).
        let rate = self.tw[kb - 1].abs() / self.lambda_r;
        self.steps_needed = if rate > 0.0 && rate < 1.0 && self.bound.is_finite() {
            ((self.tolerance / self.bound).ln() / rate.ln()).clamp(-64.0, 64.0)
        } else {
            1.0
        };
        Ok(self.converged)
    }

    /// Step 0: keep Q for the new G if the bound still holds, updated without any product
    /// with G. With R = (I − QQᵀ) G Q, the slide changes R by P a αᵀ − P b βᵀ (P = I − QQᵀ),
    /// so ‖R‖ ≤ ‖R_prev‖ + ‖P a‖ ‖α‖ + ‖P b‖ ‖β‖; B = Qᵀ G Q changes by α αᵀ − β βᵀ; v is
    /// kept and λ_(r+1) ≈ vᵀ G v recomputed (d² operations). For noise-free data of one system
    /// P a = P b = 0 to rounding and every slide passes; the bound only grows (by
    /// rounding) until the next full evaluation, at the latest when G is refreshed.
    /// Expects Y, α, β already updated for the new G.
    #[inline(always)]
    fn step_zero(
        &mut self,
        g: &[f64],
        h_new: &[f64],
        h_old: &[f64],
        settings: &TrackingSettings,
    ) -> bool {
        let (d, r) = (self.d, self.r);
        let mut grow = 0.0;
        for (h, coef) in [(h_new, &self.alpha), (h_old, &self.beta)] {
            self.gv.copy_from_slice(h);
            gemv_sub(&mut self.gv, &self.q, coef, d, r);
            grow += dot_fast(&self.gv, &self.gv).sqrt() * dot_fast(coef, coef).sqrt();
        }
        let residual = self.residual + grow;
        self.step0_factored = false;
        for j in 0..r {
            let (aj, bj) = (self.alpha[j], self.beta[j]);
            let col = &mut self.b[j * r..(j + 1) * r];
            axpy(aj, &self.alpha, col);
            axpy(-bj, &self.beta, col);
        }
        if !cholesky(&mut self.chol, &self.b, r) {
            return false;
        }
        self.step0_factored = true;
        // λ_(r+1) ≈ vᵀ G v with v kept (it is ⊥ Q, which did not move).
        mat_mul(&mut self.gv, g, &self.v, d, d, 1);
        let lambda_next = dot_fast(&self.v, &self.gv);
        self.extreme_eigenvalues(1);
        let next = lambda_next.abs();
        let gap = self.lambda_r - next;
        let bound = if gap > 0.0 {
            residual / gap
        } else {
            f64::INFINITY
        };
        let tolerance = settings
            .absolute_tolerance
            .max(settings.relative_tolerance * (next / self.lambda_r).sqrt());
        if bound > tolerance {
            return false;
        }
        self.residual = residual;
        self.lambda_next = lambda_next;
        self.bound = bound;
        self.tolerance = tolerance;
        self.converged = true;
        true
    }

    /// With Y = G Q: B = Qᵀ Y, its Cholesky factor, the residual ‖Y − Q B‖, λ_(r+1),
    /// λ₁ and λ_r, and the angle bound. Whether the bound meets the tolerance.
    #[inline(always)]
    fn evaluate(
        &mut self,
        g: &[f64],
        q_moved: bool,
        settings: &TrackingSettings,
    ) -> Result<bool, Untrusted> {
        self.factor_basis()?;
        self.complement_step(g, q_moved);
        self.extreme_eigenvalues(2);
        self.set_bound(settings);
        Ok(self.converged)
    }

    /// With Y = G Q: B = Qᵀ Y (symmetric up to rounding: the upper triangle, mirrored),
    /// the residual ‖Y − Q B‖_F and B's Cholesky factor.
    #[inline(always)]
    fn factor_basis(&mut self) -> Result<(), Untrusted> {
        let (d, r) = (self.d, self.r);
        gram(&mut self.b, &self.q, &self.y, d, r);
        mat_mul(&mut self.z, &self.q, &self.b, d, r, r);
        self.residual = self.aug.residual_of(&self.y, &self.z);
        if !cholesky(&mut self.chol, &self.b, r) {
            return Err(Untrusted::Breakdown);
        }
        Ok(())
    }

    /// The Davis–Kahan bound ‖G Q − Q B‖ / (λ_r − λ_(r+1)), its tolerance and whether
    /// it meets it, from the residual and the λ estimates.
    #[inline(always)]
    fn set_bound(&mut self, settings: &TrackingSettings) {
        let next = self.lambda_next.abs();
        let gap = self.lambda_r - next;
        self.bound = if gap > 0.0 {
            self.residual / gap
        } else {
            f64::INFINITY
        };
        self.tolerance = settings
            .absolute_tolerance
            .max(settings.relative_tolerance * (next / self.lambda_r).sqrt());
        self.converged = self.bound <= self.tolerance;
    }

    /// One power step of v in the complement of Q; λ_(r+1) ≈ vᵀ G v. `q_moved`: Q changed
    /// since v was last made orthogonal to it.
    #[inline(always)]
    fn complement_step(&mut self, g: &[f64], q_moved: bool) {
        let (d, r) = (self.d, self.r);
        if r == d {
            self.lambda_next = 0.0;
            return;
        }
        if q_moved && !project_out(&mut self.v, &self.q, d, r, &mut self.coef) {
            // v fell into span(Q): restart from the coordinate Q represents least.
            let mut best = 0;
            let mut best_norm = f64::INFINITY;
            for row in 0..d {
                let norm: f64 = (0..r).map(|c| self.q[c * d + row].powi(2)).sum();
                if norm < best_norm {
                    best_norm = norm;
                    best = row;
                }
            }
            self.v.fill(0.0);
            self.v[best] = 1.0;
            project_out(&mut self.v, &self.q, d, r, &mut self.coef);
        }
        mat_mul(&mut self.gv, g, &self.v, d, d, 1);
        self.lambda_next = dot_fast(&self.v, &self.gv);
        // v ← (I − QQᵀ) G v, normalised; if nothing is left (G v ∈ span Q), keep v.
        std::mem::swap(&mut self.v, &mut self.gv);
        if !project_out(&mut self.v, &self.q, d, r, &mut self.coef) {
            std::mem::swap(&mut self.v, &mut self.gv);
        }
    }

    /// λ_max(B) by power iteration and λ_min(B) by inverse iteration (`iterations` steps
    /// each, warm-started from the last vectors); Rayleigh quotients.
    #[inline(always)]
    fn extreme_eigenvalues(&mut self, iterations: usize) {
        let r = self.r;
        for _ in 0..iterations {
            mat_mul(&mut self.tmp_r, &self.b, &self.x1, r, r, 1);
            normalize_into(&mut self.x1, &self.tmp_r);
        }
        mat_mul(&mut self.tmp_r, &self.b, &self.x1, r, r, 1);
        self.lambda_1 = dot_fast(&self.x1, &self.tmp_r);
        for _ in 0..iterations {
            cholesky_solve(&self.chol, &mut self.xr, r);
            let norm = dot_fast(&self.xr, &self.xr).sqrt();
            if norm > 0.0 && norm.is_finite() {
                for x in self.xr.iter_mut() {
                    *x /= norm;
                }
            } else {
                self.xr.fill(0.0);
                self.xr[r - 1] = 1.0;
            }
        }
        mat_mul(&mut self.tmp_r, &self.b, &self.xr, r, r, 1);
        self.lambda_r = dot_fast(&self.xr, &self.tmp_r);
    }

    /// Identify (A, B, C, D) from the tracked subspace into `model` and fill `report`.
    pub(crate) fn solve(
        &mut self,
        scale: &[f64],
        settings: &TrackingSettings,
        model: &mut StateSpace,
        report: &mut IdentReport,
    ) -> Result<(), Untrusted> {
        let key = (self.p, self.top, self.r);
        self.ss = pool::check_out(&SOLVE_POOL, &key)
            .unwrap_or_else(|| SolveScratch::new(key.0, key.1, key.2));
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2 (checked just above).
            unsafe { self.subspace_products_avx2(settings) };
        } else {
            self.subspace_products(settings);
        }
        #[cfg(not(target_arch = "x86_64"))]
        self.subspace_products(settings);
        let solved = self.least_squares();
        pool::check_in(&SOLVE_POOL, key, std::mem::take(&mut self.ss));
        solved?;
        let nl = self.n + self.l;
        let x = &self.x;
        write_model(
            |row, col| x[col * nl + row],
            (self.m, self.l, self.n),
            scale,
            model,
        );
        self.fill_report(report);
        Ok(())
    }

    /// The least squares of the reference form,
    ///
    /// ```text
    /// [ 𝒯' W[(m+l) : p+(m+l), :] ]   [A B] [ 𝒯' W[0:p, :]   ]
    /// [ W[p+m : p+m+l, :]        ] = [C D] [ W[p : p+m, :]  ]
    /// ```
    ///
    /// X · RHS = LHS, by a Householder QR of RHSᵀ (r × (n+m)): X = (R⁻¹ Q₁ᵀ LHSᵀ)ᵀ. Its
    /// condition number (σmax/σmin of R) is reported as the batch path reports it; above
    /// [`MAX_TRACKED_LS_CONDITION`] the window goes to the batch path.
    fn least_squares(&mut self) -> Result<(), Untrusted> {
        let (top, r, n, m, l, p) = (self.top, self.r, self.n, self.m, self.l, self.p);
        let (nm, nl) = (n + m, n + l);
        let w = self.ss.w.as_slice();
        for col in 0..r {
            let wc = &w[col * top..(col + 1) * top];
            for a in 0..n {
                let ta = &self.qf[a * top..a * top + p];
                self.rhs_t[a * r + col] = dot_fast(ta, &wc[..p]);
                self.lhs_t[a * r + col] = dot_fast(ta, &wc[m + l..m + l + p]);
            }
            for c in 0..m {
                self.rhs_t[(n + c) * r + col] = wc[p + c];
            }
            for o in 0..l {
                self.lhs_t[(n + o) * r + col] = wc[p + m + o];
            }
        }
        // Householder QR of RHSᵀ, the reflections applied to LHSᵀ as well.
        for k in 0..nm {
            let (head, tail) = self.rhs_t.split_at_mut((k + 1) * r);
            let v = &mut head[k * r + k..(k + 1) * r];
            let norm = dot_fast(v, v).sqrt();
            if norm == 0.0 || !norm.is_finite() {
                return Err(Untrusted::Singular);
            }
            let x0 = v[0];
            let alpha = if x0 >= 0.0 { -norm } else { norm };
            v[0] = x0 - alpha;
            let v_norm2 = 2.0 * norm * (norm + x0.abs());
            for c in 0..nm - k - 1 {
                let col = &mut tail[c * r + k..(c + 1) * r];
                let tau = 2.0 * dot_fast(v, col) / v_norm2;
                axpy(-tau, v, col);
            }
            for c in 0..nl {
                let col = &mut self.lhs_t[c * r + k..(c + 1) * r];
                let tau = 2.0 * dot_fast(v, col) / v_norm2;
                axpy(-tau, v, col);
            }
            v[0] = alpha;
        }
        // Condition of R (upper nm × nm of rhs_t) from the eigenvalues of RᵀR. Squared,
        // it resolves condition numbers up to ~1e7 only: anything beyond goes to the batch
        // path, whose SVD-based least squares decides.
        for c in 0..nm {
            for row in 0..=c {
                let v: f64 = (0..=row)
                    .map(|k| self.rhs_t[row * r + k] * self.rhs_t[c * r + k])
                    .sum();
                self.rtr[c * nm + row] = v;
                self.rtr[row * nm + c] = v;
            }
        }
        symmetric_eigenvalues(&mut self.rtr, nm, &mut self.rtr_v, &mut self.rtr_w);
        let (l_max, l_min) = (self.rtr_w[0], self.rtr_w[nm - 1]);
        self.ls_condition = (l_max / l_min).sqrt();
        if l_min.is_nan() || l_min <= 0.0 || self.ls_condition > MAX_TRACKED_LS_CONDITION {
            return Err(Untrusted::Singular);
        }
        // Xᵀ = R⁻¹ (Q₁ᵀ LHSᵀ)[0:nm, :], stored as X (nl × nm, column-major).
        for o in 0..nl {
            for row in (0..nm).rev() {
                let mut acc = self.lhs_t[o * r + row];
                for c in (row + 1)..nm {
                    acc -= self.rhs_t[c * r + row] * self.x[c * nl + o];
                }
                self.x[row * nl + o] = acc / self.rhs_t[row * r + row];
            }
        }
        Ok(())
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn subspace_products_avx2(&mut self, settings: &TrackingSettings) {
        self.subspace_products(settings);
    }

    /// K, the intersection's eigenvectors, 𝒯' and W from Q and C.
    #[inline(always)]
    fn subspace_products(&mut self, settings: &TrackingSettings) {
        let (d, r, n, p) = (self.d, self.r, self.n, self.p);
        if !self.k_valid {
            // K = Q_pᵀ Q_p and K − K² (they depend on Q only).
            for c in 0..r {
                self.ss.q_p[c * p..(c + 1) * p].copy_from_slice(&self.q[c * d..c * d + p]);
            }
            gram(&mut self.k, &self.ss.q_p, &self.ss.q_p, p, r);
            mat_mul(&mut self.kn, &self.k, &self.k, r, r, r);
            for (kn, k) in self.kn.iter_mut().zip(&self.k) {
                *kn = k - *kn;
            }
            self.k_valid = true;
        }
        // The n dominant eigenvectors of MᵀM = Cᵀ (K − K²) C. Warm-started iteration
        // needs Q to move continuously from window to window; the eigenvectors of the
        // updated decomposition do not (their signs and order are the decomposition's).
        let warm = self.vq_valid && !self.eigen_mode;
        if !(warm && self.intersection_iterate(settings)) {
            self.intersection_full();
        }
        // Only rows 0..p+m+l of Q enter the least squares: 𝒯' and W on those.
        let top = self.top;
        for c in 0..r {
            self.ss.q_top[c * top..(c + 1) * top].copy_from_slice(&self.q[c * d..c * d + top]);
        }
        // 𝒯'ᵀ = Q_p (I − K) C Vq  (p × n; rows p..top unused).
        mat_mul(&mut self.f1, &self.chol, &self.vq, r, r, n);
        mat_mul(&mut self.f2, &self.k, &self.f1, r, r, n);
        for (f2, f1) in self.f2.iter_mut().zip(&self.f1) {
            *f2 = f1 - *f2;
        }
        mat_mul(&mut self.qf, &self.ss.q_top, &self.f2, top, r, n);
        // W = Q C.
        if self.eigen_mode {
            // C is diagonal (Q holds eigenvectors of G): W scales Q's columns.
            for c in 0..r {
                let s = self.chol[c * r + c];
                let col = &self.ss.q_top[c * top..(c + 1) * top];
                for (wv, qv) in self.ss.w[c * top..(c + 1) * top].iter_mut().zip(col) {
                    *wv = s * qv;
                }
            }
        } else {
            mat_mul_lower(&mut self.ss.w, &self.ss.q_top, &self.chol, top, r);
        }
    }

    /// Warm-started subspace iteration for the n dominant eigenvectors of MᵀM; false if
    /// it does not reach its tolerance (the caller then decomposes MᵀM fully).
    #[inline(always)]
    fn intersection_iterate(&mut self, settings: &TrackingSettings) -> bool {
        let (r, n) = (self.r, self.n);
        // tr(MᵀM) = tr((K − K²) C Cᵀ) = Σ (K − K²) ∘ B.
        let trace: f64 = self.kn.iter().zip(&self.b).map(|(x, y)| x * y).sum();
        for step in 1..=settings.max_steps {
            self.intersection_steps = step;
            // From the second step on, vq_z holds MᵀM Vq of the last one.
            if step == 1 {
                self.apply_mtm();
            }
            if !orthonormalize(&mut self.vq, &self.vq_z, r, n, &mut self.coef) {
                return false;
            }
            self.apply_mtm();
            mat_tmul(&mut self.bq, &self.vq, &self.vq_z, r, n, n);
            mat_mul(&mut self.f1, &self.vq, &self.bq, r, n, n);
            let res2: f64 = self
                .vq_z
                .iter()
                .zip(&self.f1)
                .map(|(z, qb)| (z - qb) * (z - qb))
                .sum();
            let kept: f64 = (0..n).map(|k| self.bq[k * n + k]).sum();
            self.bq_work.copy_from_slice(&self.bq);
            symmetric_eigenvalues(&mut self.bq_work, n, &mut self.bq_v, &mut self.bq_w);
            let mu_n = self.bq_w[n - 1];
            let rest = (trace - kept).max(0.0);
            let gap = mu_n - rest;
            let bound = if gap > 0.0 {
                res2.sqrt() / gap
            } else {
                f64::INFINITY
            };
            let tol = settings
                .absolute_tolerance
                .max(settings.relative_tolerance * (rest / mu_n).sqrt());
            if bound <= tol {
                for k in 0..n {
                    self.intersection[k] = self.bq_w[k].max(0.0).sqrt();
                }
                return true;
            }
        }
        false
    }

    /// vq_z ← MᵀM Vq = Cᵀ ((K − K²) (C Vq)), without forming MᵀM.
    #[inline(always)]
    fn apply_mtm(&mut self) {
        let (r, n) = (self.r, self.n);
        mat_mul(&mut self.f1, &self.chol, &self.vq, r, r, n);
        mat_mul(&mut self.f2, &self.kn, &self.f1, r, r, n);
        mat_tmul(&mut self.vq_z, &self.chol, &self.f2, r, r, n);
    }

    /// The n dominant eigenpairs of MᵀM, from its tridiagonal form (first window, or when
    /// iteration is not enough: on real records, where subspace iteration cannot separate
    /// the n dominant vectors, this runs every window); cyclic Jacobi where that fails.
    fn intersection_full(&mut self) {
        let (r, n) = (self.r, self.n);
        self.intersection_steps = 0;
        if self.eigen_mode {
            // C diagonal: (MᵀM)_ij = c_i (K − K²)_ij c_j.
            for j in 0..r {
                let cj = self.chol[j * r + j];
                for i in 0..r {
                    self.mtm[j * r + i] = self.chol[i * r + i] * self.kn[j * r + i] * cj;
                }
            }
        } else {
            mat_mul_lower(&mut self.rr, &self.kn, &self.chol, r, r);
            mat_tmul(&mut self.mtm, &self.chol, &self.rr, r, r, r);
        }
        symmetrize(&mut self.mtm, r);
        self.rr.copy_from_slice(&self.mtm);
        let top = symmetric_eigen_largest(
            &mut self.rr,
            r,
            n,
            ORTHOGONAL_CLUSTER,
            &mut self.eig_w,
            &mut self.vq,
            &mut self.eig_scratch,
        );
        if !top {
            self.rr.copy_from_slice(&self.mtm);
            symmetric_eigen(&mut self.rr, r, &mut self.eig_v, &mut self.eig_w);
            self.vq.copy_from_slice(&self.eig_v[..r * n]);
        }
        for k in 0..n {
            self.intersection[k] = self.eig_w[k].max(0.0).sqrt();
        }
        self.vq_valid = true;
    }

    fn fill_report(&self, report: &mut IdentReport) {
        let (d, r) = (self.d, self.r);
        report.n_states = self.n;
        report.r = r;
        report.rank = r;
        report.singular_values.clear();
        // s₁ and s_r from B's extreme eigenvalues, s_2..s_(r−1) from the Rayleigh
        // quotients of the basis, s_(r+1) from the complement vector.
        report.singular_values.push(self.lambda_1.max(0.0).sqrt());
        for k in 1..r.saturating_sub(1) {
            report
                .singular_values
                .push(self.b[k * r + k].max(0.0).sqrt());
        }
        if r > 1 {
            report.singular_values.push(self.lambda_r.max(0.0).sqrt());
        }
        let next = self.lambda_next.abs();
        if r < d {
            report.singular_values.push(next.sqrt());
        }
        report.intersection_singular_values.clear();
        report
            .intersection_singular_values
            .extend_from_slice(&self.intersection);
        report.consistency = (next / self.lambda_1).sqrt();
        report.order_gap = if next > 0.0 {
            (self.lambda_r / next).sqrt()
        } else {
            f64::INFINITY
        };
        report.order_criterion = OrderCriterion::Given;
        report.order_gaps.clear();
        report.ls_condition = self.ls_condition;
        report.path = IdentPath::Tracked;
        report.tracking = Some(TrackingReport {
            steps: self.steps,
            bound: self.bound,
            tolerance: self.tolerance,
            converged: self.converged,
            intersection_steps: self.intersection_steps,
            guard_vectors: self.guard,
            eigen_update: self.eigen_mode,
            augmented: self.aug.added,
        });
        report.fallback = None;
        report.svd = None;
    }
}

/// Y ← G Q for G = G_prev + a aᵀ − b bᵀ, given Y = G_prev Q (`rows × cols`): with
/// α = Qᵀa, β = Qᵀb (left in `coef`), Y + a αᵀ − b βᵀ — 4·rows·cols operations instead of
/// rows²·cols.
#[inline(always)]
fn slide_product(
    y: &mut [f64],
    q: &[f64],
    coef: (&mut [f64], &mut [f64]),
    (a, b): (&[f64], &[f64]),
    rows: usize,
    cols: usize,
) {
    let (alpha, beta) = coef;
    gemv_t(alpha, q, a, rows, cols);
    gemv_t(beta, q, b, rows, cols);
    for c in 0..cols {
        let yc = &mut y[c * rows..(c + 1) * rows];
        axpy(alpha[c], a, yc);
        axpy(-beta[c], b, yc);
    }
}

/// A ← (A + Aᵀ)/2 for an `n × n` matrix symmetric up to rounding.
#[inline(always)]
fn symmetrize(a: &mut [f64], n: usize) {
    for j in 0..n {
        for i in 0..j {
            let v = 0.5 * (a[j * n + i] + a[i * n + j]);
            a[j * n + i] = v;
            a[i * n + j] = v;
        }
    }
}

fn normalize_into(dst: &mut [f64], src: &[f64]) {
    let norm = dot_fast(src, src).sqrt();
    if norm > 0.0 && norm.is_finite() {
        for (x, s) in dst.iter_mut().zip(src) {
            *x = s / norm;
        }
    }
}
