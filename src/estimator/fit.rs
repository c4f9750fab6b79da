//! Model-based fault estimate (beyond the paper): for each fault direction, the δ whose
//! Markov parameters best match the identified ones.
//!
//! # Notation
//!
//! | symbol | meaning | shape |
//! |---|---|---|
//! | n, m, l | states, inputs, outputs of the nominal model | |
//! | E | fault direction: δ·E is added to A, B or C | target's shape |
//! | E_A, E_B, E_C | E when the direction targets that matrix, else 0 | |
//! | K | Markov parameters fitted (`k_max`) | |
//! | ĥ_k | identified Markov parameters, k = 1..K | l × m |
//! | h_k(δ) | C(δ) A(δ)^(k−1) B(δ) | l × m |
//! | g_k | dh_k/dδ | l × m |
//! | r_k | ĥ_k − h_k(δ) | l × m |
//! | N | K·l·m, scalar residuals | |
//! | ν | min(N, n(m+l)) − 1, residual degrees of freedom | |
//!
//! # Fit
//!
//! For each direction, δ̂ minimises S(δ) = Σ_k ‖ĥ_k − h_k(δ)‖²_F over the search interval
//! [lo, hi]: S is evaluated on a grid of [`GRID_POINTS`] points, and one-dimensional
//! Levenberg–Marquardt starts from the best one, δ ← clamp(δ + Σ g·r / (Σ g² + μ), lo, hi),
//! μ ÷ 10 after a step that lowers S and × 10 after one that does not, until the step is
//! below [`STEP_TOLERANCE`] (relative) or after [`MAX_ITERATIONS`]. The derivative is
//! analytic (see [`MarkovFitter::markov_and_derivative`]). A minimum on the edge of the
//! interval stops there, as converged.
//!
//! **Warm start.** On a stream, consecutive windows share all but one column, so the
//! identified ĥ moves little and so does δ̂. [`MarkovFitter::fit`] therefore starts LM
//! from the previous δ̂ of each direction instead of the grid when ĥ changed by at most
//! [`WARM_CHANGE`] (relative, ‖ĥ − ĥ_prev‖ / ‖ĥ‖) since the last fit, and runs the grid
//! anyway every [`GRID_EVERY`] fits (and after [`MarkovFitter::reset`]). A larger change —
//! a transient, an independent window — always gets the grid. Both starts end at the same
//! minimiser unless S has two minima whose order swapped within those fits; the test
//! `warm_start_matches_the_grid_on_streams` compares them on noise-free and noisy
//! streams with faults.
//!
//! # Standard error
//!
//! The naive least-squares standard error, √((S(δ̂)/(N − 1)) / Σ_k ‖g_k‖²), treats the N
//! residuals as independent with one variance. They are not: ĥ comes from an identified
//! model of order n, so its error lies (to first order) in the tangent space of the
//! manifold of order-n impulse responses, whose dimension is n(m+l) (that of the l×m
//! transfer functions of McMillan degree n), not N. Measured on the paper plant
//! (σ = 0.01, i = 4, j = 100, K = 8, 2000 runs per δ; the ignored test
//! `markov_error_covariance_has_rank_n_m_plus_l`), the covariance of ĥ − h has rank
//! 4 = n(m+l) (the fifth eigenvalue is over 1000 times below the fourth), and inside that
//! space it is nearly isotropic: the variance along g is 0.99–1.19 times the mean variance
//! of the three directions orthogonal to g at δ = −1.2, −0.6, 0, 0.3, and 2.7 times at
//! δ = 0.42, next to the instability at 0.45. Since g lies in that space too, the
//! residual ĥ − h(δ̂) has ν = n(m+l) − 1 degrees of freedom, and
//!
//! ```text
//! s = √( (S(δ̂) / ν) / Σ_k ‖g_k‖² ),   stderr = s · t_(ν, 0.975) / z_0.975
//! ```
//!
//! (δ̂ − δ)/s is then Student-t with ν degrees of freedom. ν is small (3 for a SISO
//! second-order plant, whatever K): the identified Markov parameters carry only n(m+l)
//! numbers. So the reported `stderr` includes the small-sample factor t_(ν, 0.975)/1.96
//! (1.62 for ν = 3, 1.04 for ν = 30), which makes δ̂ ± 1.96·stderr the 95 % t interval.
//! ν assumes that the identification uses the nominal order n.
//!
//! Coverage of δ̂ ± 2·stderr (paper plant, a_row1, σ = 0.01 white output noise, i = 4,
//! j = 100, n = 2, δ uniform in (−1.3, 0.45); the test `coverage_of_two_stderr` gives the
//! first row, the ignored `coverage_study` the others, 1000 runs each). "naive" uses N − 1,
//! "s" uses ν but no t factor (t_3 theory: 0.861), "stderr" is the reported one (t_3
//! theory: 0.952):
//!
//! | input | K | runs | naive | s | stderr | median stderr | median \|δ̂ − δ\| |
//! |---|---|---|---|---|---|---|---|
//! | uniform [−0.5, 0.5) | 8 | 200 | 0.705 | 0.845 | 0.950 | 2.66e-3 | 1.07e-3 |
//! | uniform [−0.5, 0.5) | 4 | 1000 | 0.772 | 0.772 | 0.897 | 2.71e-3 | 1.47e-3 |
//! | uniform [−0.5, 0.5) | 8 | 1000 | 0.707 | 0.856 | 0.946 | 2.57e-3 | 1.07e-3 |
//! | uniform [−0.5, 0.5) | 16 | 1000 | 0.555 | 0.855 | 0.948 | 2.52e-3 | 1.05e-3 |
//! | uniform [0, 1) | 8 | 1000 | 0.717 | 0.858 | 0.954 | 2.85e-3 | 1.20e-3 |
//!
//! The naive interval narrows as K grows (N − 1 grows, S does not) and covers less. The
//! reported stderr is about 2.4 median errors, against 1.48 for an oracle that knew the
//! sd of a Gaussian δ̂: the price of estimating the noise from ν = 3 numbers. K = 4 =
//! n(m+l) fits too few parameters near δ = −1.3, where h_k decays slowly; K = 2i = 8 is
//! used here.
//!
//! All buffers live in the [`MarkovFitter`]; [`MarkovFitter::fit`] allocates nothing.

use nalgebra::DMatrix;
use serde::Serialize;

use crate::fault::{FaultDirection, FaultTarget};
use crate::model::{Markov, StateSpace};

/// Points of the coarse grid over [lo, hi] that picks the Gauss–Newton start.
pub const GRID_POINTS: usize = 41;

/// Most Levenberg–Marquardt iterations per direction.
pub const MAX_ITERATIONS: usize = 50;

/// The fit stops when |Δδ| ≤ `STEP_TOLERANCE` · max(|δ|, 1).
pub const STEP_TOLERANCE: f64 = 1e-14;

/// Largest relative change of ĥ since the previous fit for which LM starts from the
/// previous δ̂ instead of the grid.
pub const WARM_CHANGE: f64 = 1e-2;

/// The grid runs at least once every this many fits.
pub const GRID_EVERY: u32 = 64;

/// The fit along one direction. Soft outcomes (no convergence, a flat direction) are
/// reported here, not as errors.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DirectionFit {
    /// δ̂, the minimiser of S(δ) in the search interval.
    pub delta: f64,
    /// Standard error of δ̂ including the small-sample t factor, so that δ̂ ± 1.96·stderr
    /// is a 95 % interval (see the module doc); ∞ when S does not depend on δ.
    pub stderr: f64,
    /// S(δ̂) = Σ_k ‖ĥ_k − h_k(δ̂)‖²_F, the sum of squared residuals.
    pub ssr: f64,
    /// Levenberg–Marquardt iterations used (steps tried, accepted or not).
    pub iterations: usize,
    /// Whether the step criterion was met within [`MAX_ITERATIONS`].
    pub converged: bool,
    /// Whether LM started from the grid (false: from the previous δ̂).
    pub grid: bool,
}

/// Why a [`MarkovFitter`] cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FitError {
    /// One search interval is needed per direction.
    #[error("got {got} search intervals for {want} fault directions; give one per direction")]
    IntervalCount {
        /// Intervals given.
        got: usize,
        /// Directions given.
        want: usize,
    },
    /// A search interval is not finite or empty.
    #[error(
        "search interval [{lo}, {hi}] of direction '{direction}' must be finite with lo < hi \
         (an unbounded stable interval needs a configured search range)"
    )]
    Interval {
        /// Direction name.
        direction: String,
        /// Lower end.
        lo: f64,
        /// Upper end.
        hi: f64,
    },
    /// No Markov parameter to fit.
    #[error("the fit needs at least one Markov parameter (k_max = 0)")]
    NoMarkovParameters,
    /// E does not have the shape of its target matrix in the nominal model.
    #[error(
        "direction '{direction}': E is {got_rows}x{got_cols}, its target needs \
         {want_rows}x{want_cols}"
    )]
    DirectionShape {
        /// Direction name.
        direction: String,
        /// Rows of E.
        got_rows: usize,
        /// Columns of E.
        got_cols: usize,
        /// Rows of the target matrix.
        want_rows: usize,
        /// Columns of the target matrix.
        want_cols: usize,
    },
}

/// One direction as the fitter needs it.
#[derive(Debug, Clone)]
struct Direction {
    target: FaultTarget,
    lo: f64,
    hi: f64,
}

/// Flat column-major copies of the nominal model and the per-δ work of the hot path
/// (the products are 2×2-sized on the paper plant: plain loops beat matrix calls).
#[derive(Debug, Clone)]
struct Flat {
    n: usize,
    m: usize,
    l: usize,
    a: Vec<f64>,
    b: Vec<f64>,
    c: Vec<f64>,
    /// E of each direction, flat.
    e: Vec<Vec<f64>>,
    a_d: Vec<f64>,
    b_d: Vec<f64>,
    c_d: Vec<f64>,
    p: Vec<f64>,
    dp: Vec<f64>,
    p_next: Vec<f64>,
    dp_next: Vec<f64>,
    h: Vec<f64>,
    dh: Vec<f64>,
}

/// h_k(δ) and dh_k/dδ for k = 1..=K along direction `d`, each passed to `per_k(k − 1,
/// h_k, dh_k)` (flat l × m, column-major). Recursion: P₁ = B(δ), dP₁ = E_B;
/// P_(k+1) = A(δ) P_k, dP_(k+1) = E_A P_k + A(δ) dP_k; h_k = C(δ) P_k,
/// dh_k = E_C P_k + C(δ) dP_k. Allocation-free.
#[inline(always)]
fn recurse(
    f: &mut Flat,
    target: FaultTarget,
    d: usize,
    delta: f64,
    k_max: usize,
    mut per_k: impl FnMut(usize, &[f64], &[f64]),
) {
    let (n, m, l) = (f.n, f.m, f.l);
    let e = &f.e[d];
    f.a_d.copy_from_slice(&f.a);
    f.b_d.copy_from_slice(&f.b);
    f.c_d.copy_from_slice(&f.c);
    let faulty = match target {
        FaultTarget::A => &mut f.a_d,
        FaultTarget::B => &mut f.b_d,
        FaultTarget::C => &mut f.c_d,
    };
    for (x, &ex) in faulty.iter_mut().zip(e.iter()) {
        *x += delta * ex;
    }
    f.p.copy_from_slice(&f.b_d);
    match target {
        FaultTarget::B => f.dp.copy_from_slice(e),
        _ => f.dp.fill(0.0),
    }
    for k in 0..k_max {
        small_mul(&mut f.h, &f.c_d, &f.p, l, n, m);
        small_mul(&mut f.dh, &f.c_d, &f.dp, l, n, m);
        if target == FaultTarget::C {
            small_mul_add(&mut f.dh, e, &f.p, l, n, m);
        }
        per_k(k, &f.h, &f.dh);
        if k + 1 < k_max {
            small_mul(&mut f.p_next, &f.a_d, &f.p, n, n, m);
            small_mul(&mut f.dp_next, &f.a_d, &f.dp, n, n, m);
            if target == FaultTarget::A {
                small_mul_add(&mut f.dp_next, e, &f.p, n, n, m);
            }
            std::mem::swap(&mut f.p, &mut f.p_next);
            std::mem::swap(&mut f.dp, &mut f.dp_next);
        }
    }
}

/// out (r × c) ← x (r × k) y (k × c), column-major.
#[inline(always)]
fn small_mul(out: &mut [f64], x: &[f64], y: &[f64], r: usize, k: usize, c: usize) {
    for j in 0..c {
        for i in 0..r {
            let mut acc = 0.0;
            for t in 0..k {
                acc += x[t * r + i] * y[j * k + t];
            }
            out[j * r + i] = acc;
        }
    }
}

/// out (r × c) += x (r × k) y (k × c).
#[inline(always)]
fn small_mul_add(out: &mut [f64], x: &[f64], y: &[f64], r: usize, k: usize, c: usize) {
    for j in 0..c {
        for i in 0..r {
            let mut acc = 0.0;
            for t in 0..k {
                acc += x[t * r + i] * y[j * k + t];
            }
            out[j * r + i] += acc;
        }
    }
}

/// Fits δ along every configured direction to identified Markov parameters, in buffers
/// allocated once at construction.
#[derive(Debug, Clone)]
pub struct MarkovFitter {
    directions: Vec<Direction>,
    /// h_k(δ) and dh_k/dδ for k = 1..=K at index k − 1 (l×m each), for
    /// [`MarkovFitter::markov_and_derivative`].
    h: Vec<DMatrix<f64>>,
    dh: Vec<DMatrix<f64>>,
    fits: Vec<DirectionFit>,
    flat: Flat,
    /// ĥ_1..ĥ_K of the current fit and of the previous one, flat (k-major).
    target: Vec<f64>,
    previous: Vec<f64>,
    /// Whether `previous` holds the ĥ of a previous fit, and fits since the grid.
    warm: bool,
    since_grid: u32,
    /// ν, the residual degrees of freedom.
    dof: usize,
    /// t_(ν, 0.975) / z_0.975.
    t_factor: f64,
}

/// S, Σ g·r and Σ g² at one δ (r = ĥ − h(δ)).
#[derive(Debug, Clone, Copy)]
struct Eval {
    s: f64,
    jtr: f64,
    jtj: f64,
}

impl MarkovFitter {
    /// A fitter for `directions` of `nominal`, fitting h_1..h_K with K = `k_max`.
    /// `search[d]` is a finite interval [lo, hi] for direction d (the caller passes the
    /// stable interval, or a configured one when that is unbounded).
    ///
    /// # Errors
    /// [`FitError::IntervalCount`], [`FitError::Interval`], [`FitError::NoMarkovParameters`],
    /// [`FitError::DirectionShape`].
    pub fn new(
        nominal: &StateSpace,
        directions: &[FaultDirection],
        search: &[(f64, f64)],
        k_max: usize,
    ) -> Result<Self, FitError> {
        if search.len() != directions.len() {
            return Err(FitError::IntervalCount {
                got: search.len(),
                want: directions.len(),
            });
        }
        if k_max == 0 {
            return Err(FitError::NoMarkovParameters);
        }
        let (n, m, l) = (nominal.n_states(), nominal.n_inputs(), nominal.n_outputs());
        let mut dirs = Vec::with_capacity(directions.len());
        for (dir, &(lo, hi)) in directions.iter().zip(search) {
            let (want_rows, want_cols) = match dir.target {
                FaultTarget::A => (n, n),
                FaultTarget::B => (n, m),
                FaultTarget::C => (l, n),
            };
            if dir.e.shape() != (want_rows, want_cols) {
                return Err(FitError::DirectionShape {
                    direction: dir.name.clone(),
                    got_rows: dir.e.nrows(),
                    got_cols: dir.e.ncols(),
                    want_rows,
                    want_cols,
                });
            }
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return Err(FitError::Interval {
                    direction: dir.name.clone(),
                    lo,
                    hi,
                });
            }
            dirs.push(Direction {
                target: dir.target,
                lo,
                hi,
            });
        }
        let unset = DirectionFit {
            delta: f64::NAN,
            stderr: f64::NAN,
            ssr: f64::NAN,
            iterations: 0,
            converged: false,
            grid: false,
        };
        let flat = Flat {
            n,
            m,
            l,
            a: nominal.a().as_slice().to_vec(),
            b: nominal.b().as_slice().to_vec(),
            c: nominal.c().as_slice().to_vec(),
            e: directions.iter().map(|d| d.e.as_slice().to_vec()).collect(),
            a_d: vec![0.0; n * n],
            b_d: vec![0.0; n * m],
            c_d: vec![0.0; l * n],
            p: vec![0.0; n * m],
            dp: vec![0.0; n * m],
            p_next: vec![0.0; n * m],
            dp_next: vec![0.0; n * m],
            h: vec![0.0; l * m],
            dh: vec![0.0; l * m],
        };
        let dof = (k_max * l * m).min(n * (m + l)) - 1;
        let t_factor = if dof == 0 {
            f64::INFINITY
        } else {
            t_quantile_975(dof) / Z_975
        };
        Ok(Self {
            dof,
            t_factor,
            fits: vec![unset; dirs.len()],
            flat,
            target: vec![0.0; k_max * l * m],
            previous: vec![0.0; k_max * l * m],
            warm: false,
            since_grid: 0,
            directions: dirs,
            h: vec![DMatrix::zeros(l, m); k_max],
            dh: vec![DMatrix::zeros(l, m); k_max],
        })
    }

    /// K, the number of Markov parameters fitted.
    pub fn k_max(&self) -> usize {
        self.h.len()
    }

    /// The latest fits, one per direction (NaN before the first [`MarkovFitter::fit`]).
    pub fn fits(&self) -> &[DirectionFit] {
        &self.fits
    }

    /// h_1..h_K and dh_k/dδ at δ along direction `d`; entry k − 1 holds h_k.
    ///
    /// Recursion: P₁ = B(δ), dP₁ = E_B; P_(k+1) = A(δ) P_k, dP_(k+1) = E_A P_k + A(δ) dP_k;
    /// h_k = C(δ) P_k, dh_k = E_C P_k + C(δ) dP_k, where E_X is E when the direction
    /// targets X and 0 otherwise.
    ///
    /// Panics if `d` is not a direction index (a programming error).
    pub fn markov_and_derivative(
        &mut self,
        d: usize,
        delta: f64,
    ) -> (&[DMatrix<f64>], &[DMatrix<f64>]) {
        self.evaluate(d, delta);
        (&self.h, &self.dh)
    }

    /// Fill `h` and `dh` at δ along direction `d` (the same recursion as the fit).
    fn evaluate(&mut self, d: usize, delta: f64) {
        let k_max = self.h.len();
        let (h, dh) = (&mut self.h, &mut self.dh);
        recurse(
            &mut self.flat,
            self.directions[d].target,
            d,
            delta,
            k_max,
            |k, hk, dhk| {
                h[k].as_mut_slice().copy_from_slice(hk);
                dh[k].as_mut_slice().copy_from_slice(dhk);
            },
        );
    }

    /// S(δ), Σ g·r and Σ g² along direction `d` against ĥ (`target`).
    fn objective(&mut self, d: usize, delta: f64) -> Eval {
        let mut out = Eval {
            s: 0.0,
            jtr: 0.0,
            jtj: 0.0,
        };
        let lm = self.flat.l * self.flat.m;
        let target = &self.target;
        recurse(
            &mut self.flat,
            self.directions[d].target,
            d,
            delta,
            self.h.len(),
            |k, h, dh| {
                let h_hat = &target[k * lm..(k + 1) * lm];
                for ((&hh, &hk), &g) in h_hat.iter().zip(h).zip(dh) {
                    let r = hh - hk;
                    out.s += r * r;
                    out.jtr += g * r;
                    out.jtj += g * g;
                }
            },
        );
        out
    }

    /// Forget the previous fit: the next [`MarkovFitter::fit`] starts every direction
    /// from the grid (e.g. after a gap in the stream).
    pub fn reset(&mut self) {
        self.warm = false;
    }

    /// Fit every direction to ĥ_1..ĥ_K (`identified.h[1..=K]`); one [`DirectionFit`] per
    /// direction, in order. Allocation-free.
    ///
    /// Panics if `identified` holds fewer than K + 1 parameters or they are not l×m
    /// (a programming error: identify with the plant's sizes and call
    /// `markov(k_max)` with at least this fitter's K).
    pub fn fit(&mut self, identified: &Markov) -> &[DirectionFit] {
        let k_max = self.h.len();
        assert!(
            identified.h.len() > k_max,
            "identified Markov parameters h_0..h_{} cannot feed a fit of h_1..h_{k_max}",
            identified.h.len().saturating_sub(1)
        );
        assert!(
            identified.h[1..=k_max]
                .iter()
                .all(|h| h.shape() == self.h[0].shape()),
            "identified Markov parameters are not {:?}",
            self.h[0].shape()
        );
        let lm = self.flat.l * self.flat.m;
        for k in 0..k_max {
            self.target[k * lm..(k + 1) * lm].copy_from_slice(identified.h[k + 1].as_slice());
        }
        let (mut change2, mut norm2) = (0.0, 0.0);
        for (x, y) in self.target.iter().zip(&self.previous) {
            change2 += (x - y) * (x - y);
            norm2 += x * x;
        }
        let warm = self.warm
            && self.since_grid + 1 < GRID_EVERY
            && change2 <= WARM_CHANGE * WARM_CHANGE * norm2;
        self.since_grid = if warm { self.since_grid + 1 } else { 0 };
        for d in 0..self.directions.len() {
            let start = self.fits[d].delta;
            let start = (warm && start.is_finite()).then_some(start);
            self.fits[d] = self.fit_one(d, start);
        }
        self.previous.copy_from_slice(&self.target);
        self.warm = self.fits.iter().all(|f| f.delta.is_finite());
        &self.fits
    }

    /// Grid start (or `start`), then 1-D Levenberg–Marquardt clamped to [lo, hi].
    fn fit_one(&mut self, d: usize, start: Option<f64>) -> DirectionFit {
        let (lo, hi) = (self.directions[d].lo, self.directions[d].hi);
        let mut delta = f64::NAN;
        let grid = start.is_none();
        if let Some(x) = start {
            delta = x.clamp(lo, hi);
        } else {
            let mut best = f64::INFINITY;
            for g in 0..GRID_POINTS {
                let t = g as f64 / (GRID_POINTS - 1) as f64;
                let x = lo + t * (hi - lo);
                let s = self.objective(d, x).s;
                if s < best {
                    best = s;
                    delta = x;
                }
            }
        }
        if delta.is_nan() {
            // Every S is NaN or ∞ (non-finite ĥ): nothing to fit.
            return DirectionFit {
                delta,
                stderr: f64::NAN,
                ssr: f64::NAN,
                iterations: 0,
                converged: false,
                grid,
            };
        }
        let mut cur = self.objective(d, delta);
        // μ in the units of Σ g²; a direction that does not move h (Σ g² = 0) is flat.
        let mut mu = 1e-3 * cur.jtj;
        let mut iterations = 0;
        let mut converged = cur.jtj.is_nan() || cur.jtj <= 0.0;
        while !converged && iterations < MAX_ITERATIONS {
            let step = cur.jtr / (cur.jtj + mu);
            let cand = (delta + step).clamp(lo, hi);
            let taken = cand - delta;
            if taken.is_nan() || taken.abs() <= STEP_TOLERANCE * delta.abs().max(1.0) {
                converged = true;
                break;
            }
            iterations += 1;
            let next = self.objective(d, cand);
            if next.s <= cur.s {
                delta = cand;
                cur = next;
                mu *= 0.1;
            } else {
                mu = (mu * 10.0).max(f64::MIN_POSITIVE);
            }
        }
        DirectionFit {
            delta,
            stderr: self.stderr(cur),
            ssr: cur.s,
            iterations,
            converged,
            grid,
        }
    }

    /// Standard error of δ̂ from S(δ̂) and Σ‖g_k‖² (see the module doc): ∞ when S does
    /// not depend on δ or there is no residual degree of freedom.
    fn stderr(&self, at: Eval) -> f64 {
        if self.dof == 0 || at.jtj.is_nan() || at.jtj <= 0.0 {
            return f64::INFINITY;
        }
        self.t_factor * (at.s / self.dof as f64 / at.jtj).sqrt()
    }
}

/// z_0.975, the two-sided 95 % normal quantile.
const Z_975: f64 = 1.959_963_984_540_054;

/// t_(ν, 0.975) for ν = 1..=30 (mpmath 1.3: findroot of 1 − I_(ν/(ν+t²))(ν/2, 1/2)/2 = 0.975,
/// 30 digits, rounded to 6).
const T_975: [f64; 30] = [
    12.706205, 4.302653, 3.182446, 2.776445, 2.570582, 2.446912, 2.364624, 2.306004, 2.262157,
    2.228139, 2.200985, 2.178813, 2.160369, 2.144787, 2.131450, 2.119905, 2.109816, 2.100922,
    2.093024, 2.085963, 2.079614, 2.073873, 2.068658, 2.063899, 2.059539, 2.055529, 2.051831,
    2.048407, 2.045230, 2.042272,
];

/// t_(ν, 0.975): the table up to ν = 30, then the Cornish–Fisher expansion in 1/ν to the
/// fourth order (its error is 3e-8 at ν = 30 and falls as ν⁻⁵). `nu` must be ≥ 1.
fn t_quantile_975(nu: usize) -> f64 {
    if let Some(&t) = T_975.get(nu.wrapping_sub(1)) {
        return t;
    }
    cornish_fisher_975(nu as f64)
}

/// The Cornish–Fisher expansion of t_(ν, 0.975) in 1/ν, to the fourth order.
fn cornish_fisher_975(v: f64) -> f64 {
    let z = Z_975;
    let z2 = z * z;
    let g1 = (z2 + 1.0) * z / 4.0;
    let g2 = ((5.0 * z2 + 16.0) * z2 + 3.0) * z / 96.0;
    let g3 = (((3.0 * z2 + 19.0) * z2 + 17.0) * z2 - 15.0) * z / 384.0;
    let g4 = ((((79.0 * z2 + 776.0) * z2 + 1482.0) * z2 - 1920.0) * z2 - 945.0) * z / 92160.0;
    z + g1 / v + g2 / (v * v) + g3 / (v * v * v) + g4 / (v * v * v * v)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::excitation::Excitation;
    use crate::ident::{IdentSettings, Identifier, Order};
    use crate::model::paper_model;
    use crate::sim::{Noise, Plant};
    use crate::window::SampleRows;
    use nalgebra::DVector;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::StandardNormal;

    /// The paper's stable interval of a_row1 (NOTES.md), used as the search interval.
    const STABLE: (f64, f64) = (-1.3, 0.45);

    fn gaussian(rows: usize, cols: usize, rng: &mut ChaCha8Rng) -> DMatrix<f64> {
        DMatrix::from_fn(rows, cols, |_, _| rng.sample::<f64, _>(StandardNormal))
    }

    fn median(v: &mut [f64]) -> f64 {
        v.sort_by(f64::total_cmp);
        let k = v.len() / 2;
        if v.len().is_multiple_of(2) {
            0.5 * (v[k - 1] + v[k])
        } else {
            v[k]
        }
    }

    /// Identified Markov parameters h_0..h_K of `plant` (faults already set), i block rows,
    /// j columns, order 2.
    fn identified(plant: &mut Plant, id: &mut Identifier, k_max: usize) -> Markov {
        let data = plant.run(id.window_len());
        id.identify(&SampleRows::new(1, 1, &data))
            .unwrap()
            .model
            .markov(k_max)
    }

    /// The four directions of the isolation figures on the paper plant.
    fn four_directions() -> (Vec<FaultDirection>, Vec<(f64, f64)>) {
        let model = paper_model();
        let m = |r: usize, c: usize, v: &[f64]| DMatrix::from_row_slice(r, c, v);
        let dirs = vec![
            FaultDirection::new(
                "a11",
                FaultTarget::A,
                m(2, 2, &[1.0, 0.0, 0.0, 0.0]),
                &model,
            )
            .unwrap(),
            FaultDirection::new(
                "a12",
                FaultTarget::A,
                m(2, 2, &[0.0, 1.0, 0.0, 0.0]),
                &model,
            )
            .unwrap(),
            FaultDirection::new("b2", FaultTarget::B, m(2, 1, &[0.0, 1.0]), &model).unwrap(),
            FaultDirection::new("c1", FaultTarget::C, m(1, 2, &[1.0, 0.0]), &model).unwrap(),
        ];
        let ranges = vec![(-1.1, 0.6), (-0.5, 1.0), (-1.0, 1.0), (-1.0, 1.0)];
        (dirs, ranges)
    }

    #[test]
    fn warm_start_matches_the_grid_on_streams() {
        // A stream whose plant jumps between faults along each direction (and back to
        // healthy) every 150 samples, identified window by window as the service does;
        // every window is fitted twice: warm (the service's fitter) and from the grid (a
        // fitter reset before each fit). Noise-free and with σ = 0.01 output noise.
        use crate::ident::SlidingIdentifier;
        let model = paper_model();
        let (dirs, ranges) = four_directions();
        for (j, sigma) in [(16, 0.0), (100, 0.01)] {
            let mut warm = MarkovFitter::new(&model, &dirs, &ranges, 8).unwrap();
            let mut cold = warm.clone();
            let mut plant = Plant::new(
                model.clone(),
                dirs.clone(),
                Excitation::Uniform {
                    low: 0.0,
                    high: 1.0,
                },
                Noise {
                    process_std: 0.0,
                    measurement_std: sigma,
                },
                5,
            )
            .unwrap();
            let mut id =
                SlidingIdentifier::new(IdentSettings::new(1, 1, 4, j, Order::Fixed(2))).unwrap();
            let mut rng = ChaCha8Rng::seed_from_u64(17);
            let (mut u, mut y) = ([0.0], [0.0]);
            let (mut fits, mut warm_fits, mut worst) = (0, 0, 0.0f64);
            for k in 0..3000 {
                if k % 150 == 0 {
                    for d in &dirs {
                        plant.set_fault(&d.name, 0.0).unwrap();
                    }
                    let which = (k / 150) % 5;
                    if which < 4 {
                        let (lo, hi) = ranges[which];
                        let delta = rng.random_range(0.8 * lo..0.8 * hi);
                        plant.set_fault(&dirs[which].name, delta).unwrap();
                    }
                }
                plant.step(&mut u, &mut y);
                id.push(&u, &y).unwrap();
                if !id.is_full() {
                    continue;
                }
                let markov = id.identify().unwrap().model.markov(8);
                let w = warm.fit(&markov).to_vec();
                cold.reset();
                let c = cold.fit(&markov);
                for (a, b) in w.iter().zip(c) {
                    assert!(b.grid);
                    // The same minimiser, to the resolution of S in floating point: where
                    // the direction does not fit (large ssr) S is flat at its minimum to
                    // ~eps·ssr, which leaves δ̂ free by ~1e-7·stderr (~1e-8 here); where
                    // it fits, S is sharp and both agree to ~1e-15. No larger sum of
                    // squares in any case (beyond the rounding of S, ~1e-30 noise-free).
                    let scale = b.delta.abs().max(1.0);
                    let resolution = 1e-12 * scale + 1e-6 * b.stderr;
                    worst = worst.max((a.delta - b.delta).abs() / resolution);
                    assert!(
                        a.ssr <= b.ssr * (1.0 + 1e-9) + 1e-24,
                        "k={k} sigma={sigma}: warm ssr {:e} > grid ssr {:e} ({} vs {})",
                        a.ssr,
                        b.ssr,
                        a.delta,
                        b.delta
                    );
                }
                fits += 1;
                warm_fits += usize::from(!w[0].grid);
            }
            assert!(
                worst <= 1.0,
                "sigma {sigma}: largest δ difference {worst:e} resolutions"
            );
            // Most windows of a stream skip the grid.
            assert!(warm_fits * 10 >= fits * 8, "{warm_fits} warm of {fits}");
        }
    }

    #[test]
    fn derivative_matches_central_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(17);
        let (n, m, l, k_max) = (3, 2, 2, 7);
        for trial in 0..3 {
            // A scaled to spectral radius 0.8 so that h_k neither explodes nor vanishes.
            let mut a = gaussian(n, n, &mut rng);
            a *= 0.8 / crate::model::spectral_radius(&a);
            let model = StateSpace::new(
                a,
                gaussian(n, m, &mut rng),
                gaussian(l, n, &mut rng),
                gaussian(l, m, &mut rng),
            )
            .unwrap();
            let dirs: Vec<FaultDirection> = [
                ("a", FaultTarget::A, n, n),
                ("b", FaultTarget::B, n, m),
                ("c", FaultTarget::C, l, n),
            ]
            .into_iter()
            .map(|(name, target, r, c)| {
                FaultDirection::new(name, target, gaussian(r, c, &mut rng), &model).unwrap()
            })
            .collect();
            let mut fitter = MarkovFitter::new(&model, &dirs, &[(-1.0, 1.0); 3], k_max).unwrap();
            for (d, dir) in dirs.iter().enumerate() {
                let delta = rng.random_range(-0.2..0.2);
                let (h, g) = fitter.markov_and_derivative(d, delta);
                let (h, g) = (h.to_vec(), g.to_vec());
                // h agrees with the model's own Markov parameters.
                let want = dir.apply(&model, delta).unwrap().markov(k_max);
                for k in 1..=k_max {
                    assert!((&h[k - 1] - &want.h[k]).amax() < 1e-12 * want.h[k].amax().max(1.0));
                }
                let step = 1e-5;
                let plus = fitter.markov_and_derivative(d, delta + step).0.to_vec();
                let minus = fitter.markov_and_derivative(d, delta - step).0.to_vec();
                let scale = g.iter().map(DMatrix::amax).fold(0.0, f64::max);
                for k in 0..k_max {
                    let fd = (&plus[k] - &minus[k]) / (2.0 * step);
                    let err = (&fd - &g[k]).amax() / scale;
                    // Central differences with step 1e-5: truncation ~step²·h''' ≈ 1e-10,
                    // rounding ~eps/step ≈ 1e-11, both far below 1e-7.
                    assert!(
                        err < 1e-7,
                        "trial {trial} {} k={}: {err:e}",
                        dir.name,
                        k + 1
                    );
                }
            }
        }
    }

    #[test]
    fn noise_free_fit_recovers_delta() {
        let model = paper_model();
        let dir = FaultDirection::a_row1(&model).unwrap();
        let k_max = 8;
        let mut fitter =
            MarkovFitter::new(&model, std::slice::from_ref(&dir), &[STABLE], k_max).unwrap();
        let mut id = Identifier::new(IdentSettings::new(1, 1, 4, 16, Order::Fixed(2))).unwrap();
        for q in 0..15u32 {
            let delta = -1.25 + 1.65 * f64::from(q) / 14.0;
            let mut plant = Plant::new(
                model.clone(),
                vec![dir.clone()],
                Excitation::Uniform {
                    low: 0.0,
                    high: 1.0,
                },
                Noise::default(),
                100 + u64::from(q),
            )
            .unwrap();
            plant.set_fault("a_row1", delta).unwrap();
            let mk = identified(&mut plant, &mut id, k_max);
            let f = fitter.fit(&mk)[0];
            // Noise-free identification is exact to ~1e-13 (NOTES.md: 1e-15 on the paper
            // data), and δ̂ inherits that error divided by ‖g‖ ≥ 1; 1e-8 is the brief's bound.
            assert!(
                f.converged && (f.delta - delta).abs() <= 1e-8,
                "δ = {delta}: {f:?}"
            );
            // stderr ∝ √S with S ~ (1e-13)²: anything above 1e-8 would mean a wrong fit.
            assert!(f.stderr < 1e-8 && f.ssr < 1e-20, "δ = {delta}: {f:?}");
        }
    }

    /// Coverage statistics of δ̂ ± 2·stderr over `trials` seeded runs.
    #[derive(Debug)]
    struct Coverage {
        naive: f64,
        raw: f64,
        reported: f64,
        median_stderr: f64,
        median_error: f64,
    }

    /// Paper plant, a_row1 with δ uniform in the stable interval, σ = 0.01 white output
    /// noise, i = 4, j = 100, n = 2, input uniform in [low, high).
    fn coverage(trials: u64, k_max: usize, low: f64, high: f64) -> Coverage {
        let model = paper_model();
        let dir = FaultDirection::a_row1(&model).unwrap();
        let mut fitter =
            MarkovFitter::new(&model, std::slice::from_ref(&dir), &[STABLE], k_max).unwrap();
        let mut id = Identifier::new(IdentSettings::new(1, 1, 4, 100, Order::Fixed(2))).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(42);
        let naive_over_raw = (fitter.dof as f64 / (k_max - 1) as f64).sqrt() / fitter.t_factor;
        let raw_over_reported = 1.0 / fitter.t_factor;
        let (mut naive, mut raw, mut reported) = (0, 0, 0);
        let (mut stderrs, mut errors) = (Vec::new(), Vec::new());
        for trial in 0..trials {
            let delta = rng.random_range(STABLE.0..STABLE.1);
            let mut plant = Plant::new(
                model.clone(),
                vec![dir.clone()],
                Excitation::Uniform { low, high },
                Noise {
                    process_std: 0.0,
                    measurement_std: 0.01,
                },
                7000 + trial,
            )
            .unwrap();
            plant.set_fault("a_row1", delta).unwrap();
            let mk = identified(&mut plant, &mut id, k_max);
            let f = fitter.fit(&mk)[0];
            let err = (f.delta - delta).abs();
            naive += usize::from(err <= 2.0 * f.stderr * naive_over_raw);
            raw += usize::from(err <= 2.0 * f.stderr * raw_over_reported);
            reported += usize::from(err <= 2.0 * f.stderr);
            stderrs.push(f.stderr);
            errors.push(err);
        }
        let frac = |c: usize| c as f64 / trials as f64;
        Coverage {
            naive: frac(naive),
            raw: frac(raw),
            reported: frac(reported),
            median_stderr: median(&mut stderrs),
            median_error: median(&mut errors),
        }
    }

    #[test]
    fn coverage_of_two_stderr() {
        let c = coverage(200, 8, -0.5, 0.5);
        println!(
            "K = 8, input uniform [-0.5, 0.5), 200 runs: coverage naive {:.3}, s (nu) {:.3}, \
             stderr {:.3}; median stderr {:.3e}, median |error| {:.3e}",
            c.naive, c.raw, c.reported, c.median_stderr, c.median_error
        );
        // The issue's requirement; 200 runs give a binomial sd of 1.5 % around the
        // 95 % measured in 1000 runs, so 90 % is 3 sd away.
        assert!(c.reported >= 0.90, "{c:?}");
        // Not absurdly wide: a t_3 interval is at most ~2.5 median errors per unit of 2σ.
        assert!(c.median_stderr < 4.0 * c.median_error, "{c:?}");
    }

    #[test]
    #[ignore = "coverage study of the module doc, 1000 runs per row (a few seconds)"]
    fn coverage_study() {
        for (k_max, low, high) in [
            (4, -0.5, 0.5),
            (8, -0.5, 0.5),
            (16, -0.5, 0.5),
            (8, 0.0, 1.0),
        ] {
            let c = coverage(1000, k_max, low, high);
            println!(
                "K = {k_max}, input uniform [{low}, {high}): coverage naive {:.3}, s (nu) {:.3}, \
                 stderr {:.3}; median stderr {:.3e}, median |error| {:.3e}",
                c.naive, c.raw, c.reported, c.median_stderr, c.median_error
            );
        }
    }

    #[test]
    #[ignore = "error covariance study of the module doc, 2000 runs per δ (a few seconds)"]
    fn markov_error_covariance_has_rank_n_m_plus_l() {
        let model = paper_model();
        let dir = FaultDirection::a_row1(&model).unwrap();
        let (k_max, runs) = (8, 2000);
        let mut fitter =
            MarkovFitter::new(&model, std::slice::from_ref(&dir), &[STABLE], k_max).unwrap();
        let mut id = Identifier::new(IdentSettings::new(1, 1, 4, 100, Order::Fixed(2))).unwrap();
        for delta in [-1.2, -0.6, 0.0, 0.3, 0.42] {
            let (h, g) = fitter.markov_and_derivative(0, delta);
            let h = DVector::from_iterator(k_max, h.iter().map(|h| h[(0, 0)]));
            let g = DVector::from_iterator(k_max, g.iter().map(|g| g[(0, 0)]));
            let mut errors = DMatrix::zeros(k_max, runs);
            for run in 0..runs {
                let mut plant = Plant::new(
                    model.clone(),
                    vec![dir.clone()],
                    Excitation::Uniform {
                        low: -0.5,
                        high: 0.5,
                    },
                    Noise {
                        process_std: 0.0,
                        measurement_std: 0.01,
                    },
                    9000 + run as u64,
                )
                .unwrap();
                plant.set_fault("a_row1", delta).unwrap();
                let mk = identified(&mut plant, &mut id, k_max);
                for k in 0..k_max {
                    errors[(k, run)] = mk.h[k + 1][(0, 0)] - h[k];
                }
            }
            let mean = errors.column_mean();
            for mut col in errors.column_iter_mut() {
                col -= &mean;
            }
            let cov = &errors * errors.transpose() / runs as f64;
            let along_g = (g.transpose() * &cov * &g)[(0, 0)] / g.norm_squared();
            let perp = cov.trace() - along_g;
            let mut eig: Vec<f64> = cov.symmetric_eigenvalues().iter().copied().collect();
            eig.sort_by(|x, y| y.total_cmp(x));
            let eig: Vec<String> = eig.iter().map(|e| format!("{e:.1e}")).collect();
            println!(
                "δ = {delta}: eigenvalues {eig:?}; variance along g / mean of the 3 others \
                 {:.2}",
                along_g / (perp / 3.0)
            );
        }
    }

    #[test]
    fn the_faulty_direction_has_the_smallest_residual() {
        let model = paper_model();
        let e = |r, c, v: &[f64]| DMatrix::from_row_slice(r, c, v);
        let dirs = vec![
            FaultDirection::new(
                "a11",
                FaultTarget::A,
                e(2, 2, &[1.0, 0.0, 0.0, 0.0]),
                &model,
            )
            .unwrap(),
            FaultDirection::new(
                "a12",
                FaultTarget::A,
                e(2, 2, &[0.0, 1.0, 0.0, 0.0]),
                &model,
            )
            .unwrap(),
            FaultDirection::new("b2", FaultTarget::B, e(2, 1, &[0.0, 1.0]), &model).unwrap(),
            FaultDirection::new("c1", FaultTarget::C, e(1, 2, &[1.0, 0.0]), &model).unwrap(),
        ];
        let k_max = 8;
        let mut fitter = MarkovFitter::new(&model, &dirs, &[(-1.0, 1.0); 4], k_max).unwrap();
        let mut id = Identifier::new(IdentSettings::new(1, 1, 4, 16, Order::Fixed(2))).unwrap();
        for (faulty, delta) in [(0, 0.25), (1, -0.3), (2, 0.4), (3, -0.5)] {
            let mut plant = Plant::new(
                model.clone(),
                dirs.clone(),
                Excitation::Uniform {
                    low: -0.5,
                    high: 0.5,
                },
                Noise::default(),
                5,
            )
            .unwrap();
            plant.set_fault(&dirs[faulty].name, delta).unwrap();
            let mk = identified(&mut plant, &mut id, k_max);
            let fits = fitter.fit(&mk);
            let f = fits[faulty];
            // Noise-free: exact up to the identification's ~1e-13 (see the test above).
            assert!(f.ssr < 1e-20 && (f.delta - delta).abs() < 1e-8, "{f:?}");
            for (d, other) in fits.iter().enumerate().filter(|&(d, _)| d != faulty) {
                // A wrong direction cannot reproduce h_k: its S stays at the size of the
                // fault's own effect on h (here ≥ 1e-3), 17 orders above the right one.
                assert!(
                    other.ssr > 1e-4,
                    "fault {} but {} fits with S = {:e}",
                    dirs[faulty].name,
                    dirs[d].name,
                    other.ssr
                );
            }
        }
    }

    #[test]
    fn construction_errors() {
        let model = paper_model();
        let dir = FaultDirection::a_row1(&model).unwrap();
        let ok = std::slice::from_ref(&dir);
        assert!(matches!(
            MarkovFitter::new(&model, ok, &[], 8),
            Err(FitError::IntervalCount { got: 0, want: 1 })
        ));
        for bad in [
            (0.0, 0.0),
            (1.0, -1.0),
            (f64::NEG_INFINITY, 0.45),
            (-1.3, f64::NAN),
        ] {
            let err = MarkovFitter::new(&model, ok, &[bad], 8).unwrap_err();
            assert!(matches!(err, FitError::Interval { .. }), "{bad:?}: {err}");
        }
        assert!(matches!(
            MarkovFitter::new(&model, ok, &[STABLE], 0),
            Err(FitError::NoMarkovParameters)
        ));
        // A direction built for another model (3 states) does not fit the paper's.
        let wrong = FaultDirection {
            name: "a3".into(),
            target: FaultTarget::A,
            e: DMatrix::identity(3, 3),
        };
        assert!(matches!(
            MarkovFitter::new(&model, &[wrong], &[STABLE], 8),
            Err(FitError::DirectionShape {
                got_rows: 3,
                want_rows: 2,
                ..
            })
        ));
    }

    #[test]
    fn t_quantile_is_continuous_at_the_table_end() {
        // The expansion's own error at ν = 30 is 3e-8 (mpmath); the table is rounded to 1e-6.
        assert!((cornish_fisher_975(30.0) - t_quantile_975(30)).abs() < 1e-6);
        // mpmath: t_(31, 0.975) = 2.03951344640, t_(1000, 0.975) = 1.96233908083.
        assert!((t_quantile_975(31) - 2.039_513_446_4).abs() < 1e-7);
        assert!((t_quantile_975(1000) - 1.962_339_080_83).abs() < 1e-10);
    }
}
