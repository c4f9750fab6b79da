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
//! interval stops there, as converged. Where the direction targets B or C (the gain
//! faults commissioning proposes), h_k(δ) = h_k(0) + δ g_k is affine in δ and S a parabola:
//! δ̂ is then ⟨ĥ − h(0), g⟩ / Σ‖g_k‖² clamped to [lo, hi], in closed form
//! ([`MarkovFitter::fit_affine`]; `iterations` is 0) — the minimiser the iteration
//! converges to, at the cost of one pass over the residuals.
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
//! (σ = 0.01, i = 4, j = 100, K = 8, 2000 runs per δ; the test
//! `markov_error_covariance_has_rank_n_m_plus_l` checks these figures), the covariance of ĥ − h has rank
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
//! first row, `coverage_matches_the_module_doc_table` checks the others, 1000 runs each).
//! "naive" uses N − 1, "s" uses ν but no t factor (t_3 theory: 0.861), "stderr" is the
//! reported one (t_3 theory: 0.952):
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
//! # Weighted fit
//!
//! Everything above weighs each entry of h alike, in the plant's units. With a model file
//! that carries [`FitWeights`] (`train` estimates them for any noisy plant) the Estimator's
//! fitter is [`MarkovFitter::with_weights`]: the generalised least squares
//! S_W(δ) = ‖W(ĥ − μ − (h(δ) − h(0)))‖², with μ the healthy mean of ĥ and W the whitening
//! by its healthy covariance in its top r ≤ n(m+l) eigenpairs (of the correlation matrix,
//! so the cut does not depend on units; [`weights`](FitWeights) has the reasons). δ̂, its
//! standard error (the formula above with S_W and ‖Wg‖², ν = r − 1) and the ssr that
//! [`isolate`] compares are then all whitened: each entry counts by its information. The
//! tests `weighted_isolation_sees_the_small_valued_output` (an output 1000 times smaller
//! than the other: the plain fit isolates its sensor gain in at most 70 % of windows, the
//! weighted one in 95 %) and `weighted_stderr_covers_and_healthy_windows_are_unbiased`
//! (coverage ≥ 0.93 along every direction, median δ̂ within 0.5 stderr of 0 on healthy
//! windows) show it; `bash scripts/gls_effect.sh` measures it on real records.
//!
//! All buffers live in the [`MarkovFitter`]; [`MarkovFitter::fit`] allocates nothing.

use nalgebra::DMatrix;
use serde::Serialize;
use statrs::distribution::{ContinuousCDF, StudentsT};

use crate::config::Config;
use crate::estimator::model_file::FaultModel;
use crate::numeric::fault::{FaultDirection, FaultTarget};
use crate::numeric::model::{Markov, StateSpace};

mod isolation;
mod kernel;
mod weights;

pub use isolation::{Isolation, MARGIN_CAP, isolate, isolate_sums};
use kernel::{Flat, recurse};
pub use weights::{EIGEN_FLOOR, FitWeights};

/// Markov parameters in the model-based fit: max(K, 2i). The identified model carries
/// only n(m+l) numbers, but more terms weigh the slowly decaying modes; the fit's
/// standard error was validated with K = 2i = 8 on the paper plant (see
/// this module's doc).
pub fn fit_markov_count(config: &Config) -> usize {
    config.markov().max(2 * config.ident().block_rows)
}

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
    /// The GLS weights do not fit this fit.
    #[error("fit weights: {0}")]
    Weights(String),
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
    /// h_1..h_K of the nominal model (flat, k-major), and per direction its constant
    /// dh/dδ where the direction targets B or C (h is affine in δ there: h(δ) = h(0) +
    /// δ g), None for A (h is a polynomial in δ).
    nominal_h: Vec<f64>,
    slope: Vec<Option<Vec<f64>>>,
    /// The GLS weights and their buffers (None: the plain fit).
    weighted: Option<Weighted>,
    /// ν, the residual degrees of freedom.
    dof: usize,
    /// t_(ν, 0.975) / z_0.975.
    t_factor: f64,
}

/// The generalised least-squares fit's state ([`MarkovFitter::with_weights`]).
#[derive(Debug, Clone)]
struct Weighted {
    /// W, r × N row-major (r = the length of `target`).
    w: Vec<f64>,
    /// μ, the healthy mean of ĥ (N).
    reference: Vec<f64>,
    /// W g per direction where h is affine in δ.
    slope: Vec<Option<Vec<f64>>>,
    /// W(ĥ − μ) of the current fit (r).
    target: Vec<f64>,
    /// h(δ) − h(0) and dh/dδ at one δ (N each), and W times each (r each).
    step: Vec<f64>,
    grad: Vec<f64>,
    w_step: Vec<f64>,
    w_grad: Vec<f64>,
}

/// y = W x for W r × N row-major.
fn apply_rows(w: &[f64], x: &[f64], y: &mut [f64]) {
    for (yi, row) in y.iter_mut().zip(w.chunks_exact(x.len())) {
        *yi = row.iter().zip(x).map(|(a, b)| a * b).sum();
    }
}

/// S, Σ g·r and Σ g² at one δ (r = ĥ − h(δ)).
#[derive(Debug, Clone, Copy)]
struct Eval {
    s: f64,
    jtr: f64,
    jtj: f64,
}

impl MarkovFitter {
    /// The fitter of `config`'s fault directions and search intervals over its first
    /// [`fit_markov_count`] Markov
    /// parameters: the one the Estimator, the isolation calibration and the figures use.
    ///
    /// # Errors
    /// As [`MarkovFitter::new`].
    pub fn for_config(config: &Config) -> Result<Self, FitError> {
        let directions: Vec<_> = config
            .faults()
            .iter()
            .map(|f| f.direction.clone())
            .collect();
        let ranges: Vec<(f64, f64)> = config.faults().iter().map(|f| f.range).collect();
        let k_fit = fit_markov_count(config);
        Self::new(config.model(), &directions, &ranges, k_fit)
    }

    /// [`MarkovFitter::for_config`], weighted by `model`'s [`FitWeights`] where it has
    /// them (the plain fit otherwise): the fitter of the Estimator.
    ///
    /// # Errors
    /// As [`MarkovFitter::new`] and [`MarkovFitter::with_weights`].
    pub fn for_model(config: &Config, model: &FaultModel) -> Result<Self, FitError> {
        let fitter = Self::for_config(config)?;
        match &model.fit_weights {
            Some(w) => fitter.with_weights(w),
            None => Ok(fitter),
        }
    }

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
        let mut flat = Flat::new(nominal, directions);
        let lm = l * m;
        let mut nominal_h = vec![0.0; k_max * lm];
        let slope = dirs
            .iter()
            .enumerate()
            .map(|(d, dir)| {
                let mut g = vec![0.0; k_max * lm];
                recurse(&mut flat, dir.target, d, 0.0, k_max, |k, h, dh| {
                    nominal_h[k * lm..(k + 1) * lm].copy_from_slice(h);
                    g[k * lm..(k + 1) * lm].copy_from_slice(dh);
                });
                (dir.target != FaultTarget::A).then_some(g)
            })
            .collect();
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
            nominal_h,
            slope,
            weighted: None,
            h: vec![DMatrix::zeros(l, m); k_max],
            dh: vec![DMatrix::zeros(l, m); k_max],
        })
    }

    /// This fitter as a generalised least-squares fit with `weights`: every direction
    /// fits ĥ − μ against h(δ) − h(0) in the whitened coordinates W, the standard error
    /// and the isolation residuals are whitened too, and ν = r − 1 ([`FitWeights`] has
    /// the reasons).
    ///
    /// # Errors
    /// [`FitError::Weights`] when the weights are for other sizes or not finite.
    pub fn with_weights(mut self, weights: &FitWeights) -> Result<Self, FitError> {
        let (k_max, l, m) = (self.h.len(), self.flat.l, self.flat.m);
        weights.check(k_max, l, m).map_err(FitError::Weights)?;
        let count = k_max * l * m;
        let rank = weights.rank();
        let w: Vec<f64> = weights.whitening.iter().flatten().copied().collect();
        let slope = self
            .slope
            .iter()
            .map(|g| {
                g.as_ref().map(|g| {
                    let mut wg = vec![0.0; rank];
                    apply_rows(&w, g, &mut wg);
                    wg
                })
            })
            .collect();
        self.weighted = Some(Weighted {
            w,
            reference: weights.reference.clone(),
            slope,
            target: vec![0.0; rank],
            step: vec![0.0; count],
            grad: vec![0.0; count],
            w_step: vec![0.0; rank],
            w_grad: vec![0.0; rank],
        });
        self.dof = rank - 1;
        self.t_factor = if self.dof == 0 {
            f64::INFINITY
        } else {
            t_quantile_975(self.dof) / Z_975
        };
        self.warm = false;
        Ok(self)
    }

    /// Whether the fit is weighted ([`MarkovFitter::with_weights`]).
    pub fn is_weighted(&self) -> bool {
        self.weighted.is_some()
    }

    /// ν, the residual degrees of freedom of one fit.
    pub fn dof(&self) -> usize {
        self.dof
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
        if let Some(wt) = self.weighted.as_mut() {
            let (step, grad, h0) = (&mut wt.step, &mut wt.grad, &self.nominal_h);
            recurse(
                &mut self.flat,
                self.directions[d].target,
                d,
                delta,
                self.h.len(),
                |k, h, dh| {
                    let at = k * lm..(k + 1) * lm;
                    for ((s, &hk), &h0k) in step[at.clone()].iter_mut().zip(h).zip(&h0[at.clone()])
                    {
                        *s = hk - h0k;
                    }
                    grad[at].copy_from_slice(dh);
                },
            );
            apply_rows(&wt.w, &wt.step, &mut wt.w_step);
            apply_rows(&wt.w, &wt.grad, &mut wt.w_grad);
            for ((&t, &hs), &g) in wt.target.iter().zip(&wt.w_step).zip(&wt.w_grad) {
                let r = t - hs;
                out.s += r * r;
                out.jtr += g * r;
                out.jtj += g * g;
            }
            return out;
        }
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
        if let Some(wt) = self.weighted.as_mut() {
            for ((s, &t), &mu) in wt.step.iter_mut().zip(&self.target).zip(&wt.reference) {
                *s = t - mu;
            }
            apply_rows(&wt.w, &wt.step, &mut wt.target);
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

    /// Grid start (or `start`), then 1-D Levenberg–Marquardt clamped to [lo, hi]; in
    /// closed form where h is affine in δ ([`MarkovFitter::fit_affine`]).
    fn fit_one(&mut self, d: usize, start: Option<f64>) -> DirectionFit {
        let (lo, hi) = (self.directions[d].lo, self.directions[d].hi);
        let mut delta = f64::NAN;
        let grid = start.is_none();
        if let Some(wt) = &self.weighted {
            if let Some(wg) = wt.slope[d].as_deref() {
                return self.fit_affine_weighted(d, wt, wg, grid);
            }
        } else if let Some(g) = self.slope[d].as_deref() {
            return self.fit_affine(d, g, grid);
        }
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

    /// The fit along a direction that targets B or C, where h(δ) = h(0) + δ g: S is a
    /// parabola in δ, its minimiser over [lo, hi] is ⟨ĥ − h(0), g⟩ / ‖g‖² clamped to the
    /// interval — what the grid and Levenberg–Marquardt converge to, in one pass over
    /// the N residuals instead of ~50 evaluations of the recursion. A flat direction
    /// (g = 0) stays at lo, as the grid leaves it; non-finite ĥ gives a NaN fit.
    fn fit_affine(&self, d: usize, g: &[f64], grid: bool) -> DirectionFit {
        let pairs = self
            .target
            .iter()
            .zip(&self.nominal_h)
            .zip(g)
            .map(|((&t, &h0), &gk)| (t - h0, gk));
        self.fit_parabola(d, pairs, grid)
    }

    /// [`MarkovFitter::fit_affine`] in the whitened coordinates: W(h(δ) − h(0)) = δ Wg,
    /// so δ̂ = ⟨W(ĥ − μ), Wg⟩ / ‖Wg‖² clamped to [lo, hi], in r numbers per direction
    /// (W(ĥ − μ) is computed once per fit for all directions).
    fn fit_affine_weighted(&self, d: usize, wt: &Weighted, wg: &[f64], grid: bool) -> DirectionFit {
        let pairs = wt.target.iter().copied().zip(wg.iter().copied());
        self.fit_parabola(d, pairs, grid)
    }

    /// The least squares of residuals y − δ x over `pairs` (y, x), δ clamped to the
    /// direction's interval.
    fn fit_parabola(
        &self,
        d: usize,
        pairs: impl Iterator<Item = (f64, f64)> + Clone,
        grid: bool,
    ) -> DirectionFit {
        let (lo, hi) = (self.directions[d].lo, self.directions[d].hi);
        let (mut gr, mut gg) = (0.0, 0.0);
        for (y, x) in pairs.clone() {
            gr += x * y;
            gg += x * x;
        }
        let delta = if gg > 0.0 {
            (gr / gg).clamp(lo, hi)
        } else {
            lo
        };
        let s: f64 = pairs.map(|(y, x)| (y - delta * x).powi(2)).sum();
        if !(s.is_finite() && delta.is_finite()) {
            return DirectionFit {
                delta: f64::NAN,
                stderr: f64::NAN,
                ssr: f64::NAN,
                iterations: 0,
                converged: false,
                grid,
            };
        }
        DirectionFit {
            delta,
            stderr: self.stderr(Eval {
                s,
                jtr: 0.0,
                jtj: gg,
            }),
            ssr: s,
            iterations: 0,
            converged: true,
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

/// t_(ν, 0.975), the 97.5 % quantile of Student's t with ν ≥ 1 degrees of freedom
/// (statrs: the inverse regularised incomplete beta function). Called once per
/// [`MarkovFitter`], at construction: ν is fixed by the sizes, so the per-sample fit
/// reads the stored factor and pays nothing.
fn t_quantile_975(nu: usize) -> f64 {
    // Invariant: ν ≥ 1 (the caller handles ν = 0), so the distribution exists.
    let t = StudentsT::new(0.0, 1.0, nu as f64).expect("ν ≥ 1 degrees of freedom");
    t.inverse_cdf(0.975)
}

#[cfg(test)]
mod tests;

#[cfg(test)]
mod weighted_tests;
