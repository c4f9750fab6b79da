//! Validated identification settings.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::numeric::error::IdentError;

/// The model order n: given, or chosen from the data up to a maximum.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Order {
    /// Use exactly this order.
    Fixed(usize),
    /// Choose n ≤ max: exact from the rank on noise-free data, else the largest
    /// singular-value gap of H after the 2mi input directions (see [`crate::numeric::ident`]).
    Auto {
        /// Largest order considered.
        max: usize,
    },
}

impl FromStr for Order {
    type Err = String;
    /// `"auto"` (maximum set later from the sizes), `"auto:5"`, or a positive integer.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let s = s.trim();
        if s == "auto" {
            return Ok(Order::Auto { max: usize::MAX });
        }
        if let Some(max) = s.strip_prefix("auto:") {
            return max
                .parse()
                .map(|max| Order::Auto { max })
                .map_err(|_| format!("'{s}': expected auto:<max order>"));
        }
        match s.parse::<usize>() {
            Ok(n) if n > 0 => Ok(Order::Fixed(n)),
            _ => Err(format!(
                "'{s}' is not an order: give a positive integer, 'auto' or 'auto:<max>'"
            )),
        }
    }
}

impl fmt::Display for Order {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Order::Fixed(n) => write!(f, "{n}"),
            Order::Auto { max } => write!(f, "auto:{max}"),
        }
    }
}

/// Per-channel scaling of the data before the Hankel matrix is built.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Scaling {
    /// Use the data as they are (the paper's algorithm).
    #[default]
    None,
    /// Divide each input and output channel by its RMS over the window (the model is
    /// mapped back, so it is exact on noise-free data); helps when channels differ in
    /// scale by orders of magnitude.
    Rms,
}

/// The subspace algorithm that turns a window into (A, B, C, D).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// The paper's SVD intersection algorithm of Moonen et al. (deterministic: exact on
    /// noise-free data, biased under noise).
    #[default]
    Intersection,
    /// PO-MOESP ([`crate::numeric::ident::po_moesp`]): the past inputs and outputs as
    /// instruments, consistent under white output noise; B and D by least squares on the
    /// window's samples.
    PoMoesp,
}

impl Method {
    /// The name used in messages and config: "intersection" or "po_moesp".
    pub fn as_str(self) -> &'static str {
        match self {
            Method::Intersection => "intersection",
            Method::PoMoesp => "po_moesp",
        }
    }
}

/// Which computation identifies the windows of a stream ([`crate::numeric::ident::SlidingIdentifier`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum IdentPath {
    /// Track the signal subspace of H Hᵀ from one window to the next (cost flat in j), and
    /// fall back to the batch computation wherever the tracked one cannot be trusted (see
    /// [`crate::numeric::ident::sliding`]). Needs a fixed order.
    #[default]
    Tracked,
    /// Householder + Jacobi SVD of every window from scratch.
    Batch,
}

impl IdentPath {
    /// The name used in messages and config: "tracked" or "batch".
    pub fn as_str(self) -> &'static str {
        match self {
            IdentPath::Tracked => "tracked",
            IdentPath::Batch => "batch",
        }
    }
}

/// What the tracked path does on windows without a clean gap after s_r, where plain
/// subspace iteration converges slowly (s²_(r+1)/s²_r > 10 · `guard_rate` at the last
/// batch window: real records).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SlowWindows {
    /// Keep the whole eigendecomposition of G (its min(2p, j) vectors) and update it by
    /// the slide's two rank-one changes (secular equation, Gu–Eisenstat vectors): exact,
    /// no iteration, no dependence on the gap; 2p·K² multiply–adds per change (K ≤
    /// min(2p, j) the pairs not deflated).
    #[default]
    EigenUpdate,
    /// Iterate on r + g vectors (guard vectors, `guard_rate`) and extract the r signal
    /// ones by Rayleigh–Ritz every window.
    GuardVectors,
}

impl SlowWindows {
    /// The name used in config: "eigen_update" or "guard_vectors".
    pub fn as_str(self) -> &'static str {
        match self {
            SlowWindows::EigenUpdate => "eigen_update",
            SlowWindows::GuardVectors => "guard_vectors",
        }
    }
}

/// Tuning of the tracked path ([`IdentPath::Tracked`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackingSettings {
    /// Most subspace-iteration steps per sample before the sample falls back to batch.
    pub max_steps: usize,
    /// Relative tolerance: the bound on the tracked subspace's angle must be below
    /// `relative_tolerance · s_(r+1)/s_r` (a fraction of the subspace's own statistical
    /// spread under noise) or below `absolute_tolerance`, whichever is larger.
    pub relative_tolerance: f64,
    /// Absolute tolerance on the angle bound (noise-free data).
    pub absolute_tolerance: f64,
    /// A window whose s_(r+1)/s_r is at least this has no gap at the order: it does not
    /// hold an order-n system (a change inside it, or noise at the signal's level), its
    /// r-dimensional dominant subspace is ill-determined for any computation, and the
    /// tracked result is accepted, marked not converged, instead of falling back to the
    /// batch path. Above 1 such windows go to the batch path too (exact, at the batch
    /// cost for the T − 1 samples after every change).
    pub ill_separated: f64,
    /// Convergence rate per subspace step that guard vectors buy: at each batch window
    /// where plain iteration would converge more than ten times slower than this
    /// (s²_(r+1)/s²_r > 10 · `guard_rate`: no clean gap after s_r, as on real records),
    /// the tracker adds guard vectors until s²_(r+g+1)/s²_r ≤ `guard_rate` (at most r of
    /// them, fewer than j − r), iterates on r + g vectors and extracts the r signal ones by
    /// Rayleigh–Ritz. 1 or more: never.
    pub guard_rate: f64,
    /// The remedy for those slow windows (`guard_rate` ≥ 1: neither, plain iteration).
    pub slow_windows: SlowWindows,
    /// Where plain iteration takes two or more steps per window (a clean gap after s_r,
    /// but a slide moves the subspace by more than one step corrects): first try the
    /// augmented Rayleigh–Ritz step — the new subspace sought in span(Q, the slide's
    /// columns, G times them), without any product of G with Q — under the same bound.
    pub augmented: bool,
    /// Every this many tracked samples, the window is also identified by the batch
    /// computation, the difference of the Markov parameters is recorded, and the tracker
    /// restarts from the batch subspace (0: never).
    pub refresh_interval: u64,
}

/// Default [`TrackingSettings::max_steps`].
pub const DEFAULT_TRACKING_MAX_STEPS: usize = 6;
/// Default [`TrackingSettings::relative_tolerance`]: the tracking error stays three orders
/// below the statistical error of the subspace under noise.
pub const DEFAULT_TRACKING_RELATIVE_TOLERANCE: f64 = 1e-3;
/// Default [`TrackingSettings::absolute_tolerance`]: noise-free windows converge in one
/// step to ~1e-13 at the paper's sizes; 1e-11 keeps the Markov parameters within ~1e-10
/// of the batch computation.
pub const DEFAULT_TRACKING_ABSOLUTE_TOLERANCE: f64 = 1e-11;
/// Default [`TrackingSettings::ill_separated`]: subspace iteration gains less than a
/// factor 9 per step there.
pub const DEFAULT_TRACKING_ILL_SEPARATED: f64 = 1.0 / 3.0;
/// Default [`TrackingSettings::guard_rate`]: a hundredth per step (on the DaISy records
/// two steps per window, the Markov parameters within ~1e-7 of the batch path;
/// `python3 scripts/tracked_vs_batch.py`).
pub const DEFAULT_TRACKING_GUARD_RATE: f64 = 0.01;
/// Default [`TrackingSettings::refresh_interval`].
pub const DEFAULT_TRACKING_REFRESH_INTERVAL: u64 = 10_000;

impl Default for TrackingSettings {
    fn default() -> Self {
        Self {
            max_steps: DEFAULT_TRACKING_MAX_STEPS,
            relative_tolerance: DEFAULT_TRACKING_RELATIVE_TOLERANCE,
            absolute_tolerance: DEFAULT_TRACKING_ABSOLUTE_TOLERANCE,
            ill_separated: DEFAULT_TRACKING_ILL_SEPARATED,
            guard_rate: DEFAULT_TRACKING_GUARD_RATE,
            slow_windows: SlowWindows::EigenUpdate,
            augmented: true,
            refresh_interval: DEFAULT_TRACKING_REFRESH_INTERVAL,
        }
    }
}

/// Everything the identification needs to know before it sees data.
#[derive(Debug, Clone, PartialEq)]
pub struct IdentSettings {
    /// m.
    pub n_inputs: usize,
    /// l.
    pub n_outputs: usize,
    /// i.
    pub block_rows: usize,
    /// j.
    pub columns: usize,
    /// n or automatic.
    pub order: Order,
    /// Singular values below `rank_tolerance · s₁` count as zero.
    pub rank_tolerance: f64,
    /// Channel scaling.
    pub scaling: Scaling,
    /// The subspace algorithm.
    pub method: Method,
    /// How a stream's windows are identified (the batch [`crate::numeric::ident::Identifier`]
    /// ignores it).
    pub path: IdentPath,
    /// Tuning of the tracked path.
    pub tracking: TrackingSettings,
}

/// Default relative rank tolerance. Noise-free data put the null singular values of H
/// below ~1e-15 · s₁ (the Jacobi kernel leaves columns under 2p·eps·‖H‖ as they are),
/// while meaningful ones can be far smaller than s₁: ~5e-2 · s₁ in the paper example,
/// but ~1e-12 · s₁ for an unstable faulty plant whose output grows 3.7× per sample.
pub const DEFAULT_RANK_TOLERANCE: f64 = 1e-13;

impl IdentSettings {
    /// Settings with the default tolerance and no scaling.
    pub fn new(
        n_inputs: usize,
        n_outputs: usize,
        block_rows: usize,
        columns: usize,
        order: Order,
    ) -> Self {
        Self {
            n_inputs,
            n_outputs,
            block_rows,
            columns,
            order,
            rank_tolerance: DEFAULT_RANK_TOLERANCE,
            scaling: Scaling::None,
            method: Method::Intersection,
            path: IdentPath::default(),
            tracking: TrackingSettings::default(),
        }
    }

    /// Settings whose j uses all of `samples` (j = T − 2i + 1), for offline data.
    pub fn for_samples(
        n_inputs: usize,
        n_outputs: usize,
        block_rows: usize,
        samples: usize,
        order: Order,
    ) -> Self {
        let columns = (samples + 1).saturating_sub(2 * block_rows);
        Self::new(n_inputs, n_outputs, block_rows, columns, order)
    }

    /// T = j + 2i − 1.
    pub fn window_len(&self) -> usize {
        self.columns + 2 * self.block_rows - 1
    }

    /// 2p = 2(m+l)i, the rows of H.
    pub fn hankel_rows(&self) -> usize {
        2 * (self.n_inputs + self.n_outputs) * self.block_rows
    }

    /// Largest order these sizes can identify: n ≤ l·i (so that U12ᵀU11S11 has rank n)
    /// and 2mi + n < j (so that s_(r+1) exists).
    pub fn max_order(&self) -> usize {
        let li = self.n_outputs * self.block_rows;
        let by_columns = self
            .columns
            .saturating_sub(2 * self.n_inputs * self.block_rows + 1);
        li.min(by_columns)
    }

    /// Check the sizes; with [`Order::Auto`] a too large maximum is lowered to
    /// [`IdentSettings::max_order`].
    ///
    /// # Errors
    /// [`IdentError::Settings`] with what to change, or [`IdentError::NotEnoughSamples`]
    /// when j is too small for the order.
    pub fn validate(&mut self) -> Result<(), IdentError> {
        let bad = |msg: String| Err(IdentError::Settings(msg));
        if self.n_inputs == 0 || self.n_outputs == 0 {
            return bad(format!(
                "need at least one input and one output (got {} and {})",
                self.n_inputs, self.n_outputs
            ));
        }
        if self.block_rows == 0 {
            return bad("block rows i must be at least 1".into());
        }
        if !(self.rank_tolerance > 0.0 && self.rank_tolerance < 1.0) {
            return bad(format!(
                "rank tolerance {} must lie in (0, 1)",
                self.rank_tolerance
            ));
        }
        let t = &self.tracking;
        if t.max_steps == 0 {
            return bad("tracking max_steps must be at least 1".into());
        }
        for (name, v) in [
            ("relative_tolerance", t.relative_tolerance),
            ("absolute_tolerance", t.absolute_tolerance),
        ] {
            if !(v > 0.0 && v < 1.0) {
                return bad(format!("tracking {name} {v} must lie in (0, 1)"));
            }
        }
        if !(t.ill_separated > 0.0 && t.ill_separated.is_finite()) {
            return bad(format!(
                "tracking ill_separated {} must be positive (above 1: never accept an \
                 unconverged window)",
                t.ill_separated
            ));
        }
        if !(t.guard_rate > 0.0 && t.guard_rate.is_finite()) {
            return bad(format!(
                "tracking guard_rate {} must be positive (1 or more: no guard vectors)",
                t.guard_rate
            ));
        }
        let (m, l, i) = (self.n_inputs, self.n_outputs, self.block_rows);
        // The sizes below (l·i, 2mi + n + 1, T = j + 2i − 1, the 2(m+l)i rows of H) are
        // usize: i and j that overflow them are refused here rather than wrapping.
        let fits = m
            .checked_add(l)
            .and_then(|w| w.checked_mul(2)?.checked_mul(i))
            .and_then(|rows| rows.checked_add(self.columns)?.checked_add(2 * i));
        if fits.is_none() {
            return bad(format!(
                "block rows i = {i} and columns j = {} are too large to size the window",
                self.columns
            ));
        }
        let n = match self.order {
            Order::Fixed(0) | Order::Auto { max: 0 } => {
                return bad("order must be at least 1".into());
            }
            Order::Fixed(n) => n,
            Order::Auto { max } => {
                self.order = Order::Auto {
                    max: max.min(self.max_order()).max(1),
                };
                1
            }
        };
        if n > l * i {
            return bad(format!(
                "order {n} needs l·i >= n, but l·i = {}; raise the block rows to at least {}",
                l * i,
                n.div_ceil(l)
            ));
        }
        if self.method == Method::PoMoesp && self.columns < self.hankel_rows() {
            // With j < 2p the regrouped G has rank ≤ j < 2p: which of its near-zero
            // pivots count as zero is decided by rounding (a sliding G and a recomputed
            // one then part by up to 7e-2 on the glassfurnace record), and the past
            // instruments interpolate the window rather than average its noise.
            return bad(format!(
                "po_moesp needs at least as many columns j as Hankel rows 2(m+l)i = {}, \
                 got j = {}: lengthen the window or lower the block rows",
                self.hankel_rows(),
                self.columns
            ));
        }
        if self.method == Method::PoMoesp && n + l > l * i {
            return bad(format!(
                "po_moesp: order {n} needs l·(i − 1) >= n (the shift of the observability \
                 matrix), but l·(i − 1) = {}; raise the block rows to at least {}",
                l * (i - 1),
                n.div_ceil(l) + 1
            ));
        }
        let need_columns = 2 * m * i + n + 1;
        if self.columns < need_columns {
            return Err(IdentError::NotEnoughSamples {
                got: self.window_len().max(self.columns),
                need: need_columns + 2 * i - 1,
            });
        }
        Ok(())
    }
}
