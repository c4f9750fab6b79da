//! Subspace identification by the SVD intersection algorithm of Moonen et al. (the paper's
//! eqs. 2–11, in the consistent form of `shared/paper/NOTES.md`), MIMO.
//!
//! # Notation
//!
//! | symbol | meaning | shape |
//! |---|---|---|
//! | m, l, n | inputs, outputs, states | |
//! | i | block rows of the past (and of the future) | |
//! | p | (m+l)·i, height of the past block | |
//! | j | columns of H | |
//! | T | j + 2i − 1 samples in the window | |
//! | H | block Hankel matrix: block row b is [u(t+b); y(t+b)], t = 0..j−1 | 2p × j |
//! | U, S | H = U S Vᵀ | 2p × 2p, 2p |
//! | r | 2mi + n, the rank of H for noise-free data of an order-n system | |
//! | U11, U12 | U[0:p, 0:r], U[0:p, r:2p] | p × r, p × (2p−r) |
//! | S11 | diag(s₁..s_r) | r × r |
//! | Uq | first n left singular vectors of U12ᵀ U11 S11 | (2p−r) × n |
//! | 𝒯 | Uqᵀ U12ᵀ, maps a past column to the state x(t+i) | n × p |
//! | W | U[:, 0:r] S11 = H V[:, 0:r], the compressed data | 2p × r |
//!
//! The model solves, in least squares,
//!
//! ```text
//! [ 𝒯 W[(m+l) : p+(m+l), :] ]   [A B] [ 𝒯 W[0:p, :]   ]
//! [ W[p+m : p+m+l, :]       ] = [C D] [ W[p : p+m, :] ]
//! ```
//!
//! # Numerics
//!
//! Hᵀ (j × 2p) is triangularised by Householder (Hᵀ = Q R, so H Hᵀ = Rᵀ R and H has the
//! left singular vectors of Rᵀ); a one-sided Jacobi SVD of R then gives U and S to full
//! accuracy. The factor R is the seam for an incremental formulation: a sliding window
//! adds one column to H and drops one, which is a rank-one update and downdate of R.
//! Everything runs in buffers owned by the [`Identifier`]: once the shapes are set, an
//! identification allocates nothing.
//!
//! The **consistency ratio** s_(r+1)/s₁ is zero to rounding while the window holds data of
//! one LTI system of order ≤ n, and leaves zero from the first sample after a change.

mod batch;
mod least_squares;
pub mod po_moesp;
mod settings;
pub mod sliding;
mod tracker;

pub use batch::Identifier;
use least_squares::write_model;

pub use settings::{
    DEFAULT_RANK_TOLERANCE, DEFAULT_TRACKING_ABSOLUTE_TOLERANCE, DEFAULT_TRACKING_GUARD_RATE,
    DEFAULT_TRACKING_ILL_SEPARATED, DEFAULT_TRACKING_MAX_STEPS, DEFAULT_TRACKING_REFRESH_INTERVAL,
    DEFAULT_TRACKING_RELATIVE_TOLERANCE, IdentPath, IdentSettings, Method, Order, Scaling,
    SlowWindows, TrackingSettings,
};
pub use sliding::{Fallback, SlidingIdentifier, SlidingStats, TrackingReport};

use serde::Serialize;

use crate::numeric::linalg::JacobiReport;
use crate::numeric::model::StateSpace;

/// How the order was chosen when [`Order::Auto`] was asked for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum OrderCriterion {
    /// The order was given.
    Given,
    /// Noise-free data: H is rank deficient and n = rank(H) − 2mi exactly.
    Rank,
    /// H has full rank (noise): n maximises the gap s_(2mi+n) / s_(2mi+n+1).
    LargestGap,
}

/// What the identification found besides the model. Soft outcomes are data, not errors.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct IdentReport {
    /// Order n of the model.
    pub n_states: usize,
    /// r = 2mi + n.
    pub r: usize,
    /// Numerical rank of H (singular values above `rank_tolerance · s₁`).
    pub rank: usize,
    /// Singular values of H (of the channel-scaled H when scaling is on), descending.
    pub singular_values: Vec<f64>,
    /// Singular values of U12ᵀ U11 S11; the first n carry the state, the rest are ~0.
    pub intersection_singular_values: Vec<f64>,
    /// Condition number of the least-squares step (σmax/σmin of its right-hand factor).
    pub ls_condition: f64,
    /// s_(r+1) / s₁: ~1e-16 for one LTI system of order ≤ n in the window.
    pub consistency: f64,
    /// s_r / s_(r+1), the singular-value gap at the order used.
    pub order_gap: f64,
    /// How n was chosen.
    pub order_criterion: OrderCriterion,
    /// For automatic order: s_(2mi+k) / s_(2mi+k+1) for k = 1..=max order (the evidence).
    pub order_gaps: Vec<f64>,
    /// Which computation produced this model. The batch path reports every singular
    /// value and the rank; the tracked path (see [`sliding`]) reports estimates of
    /// s₁..s_(r+1) only, and `rank` = r.
    pub path: IdentPath,
    /// The tracked path: steps and the bound on the subspace angle it reached.
    pub tracking: Option<TrackingReport>,
    /// A sliding identifier that used the batch path: why.
    pub fallback: Option<Fallback>,
    /// The batch path's Jacobi SVDs (of H, of the intersection and of the least
    /// squares): the most sweeps one needed and whether all converged within the
    /// sweep limit (a result that did not is the best one found, not an exact SVD).
    /// `None` on the tracked path, which runs none, and before the SVDs ran.
    pub svd: Option<JacobiReport>,
}

/// The latest identified model and its report, owned by the [`Identifier`].
#[derive(Debug, Clone)]
pub struct Identification {
    /// The identified (A, B, C, D), in arbitrary state coordinates.
    pub model: StateSpace,
    /// What the algorithm saw.
    pub report: IdentReport,
}
