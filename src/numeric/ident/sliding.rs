//! Identification of a stream, window after window: the [`SlidingIdentifier`].
//!
//! A sliding window changes H by one column in and one out, and the algorithm needs only
//! the dominant r-dimensional left singular subspace of H (with its complement) — the
//! invariant subspaces of G = H Hᵀ. So the identifier keeps G (2p × 2p) up to date with a
//! rank-two change per sample, G ← G + h_new h_newᵀ − h_old h_oldᵀ, and follows the
//! subspace by subspace iteration from the previous sample's basis (module
//! `ident::tracker`, which also explains why the result is the batch algorithm's). The
//! cost per sample does not depend on j.
//!
//! # Staying exact
//!
//! - **Round-off in G** cannot accumulate: beside G a second sum collects h_new h_newᵀ
//!   only; after j samples it holds exactly the j columns of the current window, computed
//!   without a subtraction, and replaces G ("shadow refresh"). G is never older than j
//!   slides of updates.
//! - **Trust test**: each sample the tracker bounds the angle between its basis and the
//!   dominant subspace of G (Davis–Kahan, from the residual ‖G Q − Q B‖). When the bound
//!   stays above its tolerance after `max_steps` steps, when Gram–Schmidt or the Cholesky
//!   factor of Qᵀ G Q breaks down, or when the least squares is singular, that sample is
//!   identified by the batch computation instead, and the tracker restarts from its SVD.
//!   Because G squares the condition number, the bound (which cannot fall below
//!   ~eps·λ₁/λ_r) sends windows of large dynamic range — unstable plants — to the batch
//!   path by itself.
//! - **Refresh**: every `refresh_interval` tracked samples the window is identified both
//!   ways; the largest difference of h₀..h_2i is recorded in [`SlidingStats`] and the
//!   tracker restarts from the batch SVD.
//!
//! Every report says which path produced it ([`crate::numeric::ident::IdentReport::path`], and
//! [`crate::numeric::ident::IdentReport::fallback`] for the batch path), and [`SlidingStats`] counts them.
//!
//! # What the tracked path reports differently
//!
//! The consistency ratio is read from G: its noise-free floor is ~1e-8 instead of the
//! batch path's ~1e-16, so detection thresholds must be calibrated on the path in use.
//! Only s₁, s_r, s_(r+1) are computed (s_2..s_(r−1) are Rayleigh quotients), and the rank
//! is not computed (reported as r). [`Order::Auto`] needs every singular value: it always
//! uses the batch path.

use serde::Serialize;

use crate::numeric::error::IdentError;
use crate::numeric::ident::po_moesp::{PoMoespWorkspace, identify_from_gram};
use crate::numeric::ident::tracker::{Tracker, Untrusted};
use crate::numeric::ident::{
    IdentPath, IdentSettings, Identification, Identifier, Method, Order, Scaling, SlowWindows,
};
use crate::numeric::model::{Markov, MarkovScratch, StateSpace};
use crate::numeric::window::{Samples, Window};

/// Why a [`SlidingIdentifier`] used the batch path for a window.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Fallback {
    /// The settings ask for the batch path.
    Configured,
    /// Automatic order selection needs every singular value.
    AutoOrder,
    /// No tracked subspace yet (first full window, after a reset or an error).
    Start,
    /// The angle bound stayed above its tolerance.
    NotConverged,
    /// Gram–Schmidt or the Cholesky factor of Qᵀ G Q broke down.
    Breakdown,
    /// The tracked least squares was singular.
    Singular,
    /// The periodic refresh (both paths ran; see [`SlidingStats`]).
    Refresh,
}

impl Fallback {
    fn of(u: Untrusted) -> Self {
        match u {
            Untrusted::NotConverged => Fallback::NotConverged,
            Untrusted::Breakdown => Fallback::Breakdown,
            Untrusted::Singular => Fallback::Singular,
        }
    }
}

/// What the tracked path did for one window.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TrackingReport {
    /// Subspace-iteration steps (each a product with G).
    pub steps: usize,
    /// Bound on the angle between the tracked basis and the dominant subspace of G.
    pub bound: f64,
    /// The tolerance the bound had to meet.
    pub tolerance: f64,
    /// Whether it met it. Not converged is accepted only where s_(r+1)/s_r is close to
    /// one (`ill_separated`): windows that do not hold an order-n system.
    pub converged: bool,
    /// Iteration steps of the intersection's eigenvectors (0: full decomposition).
    pub intersection_steps: usize,
    /// Guard vectors iterated beside the r signal ones (chosen at the last batch window
    /// for [`crate::numeric::ident::TrackingSettings::guard_rate`]).
    pub guard_vectors: usize,
    /// Whether the subspace came from the updated eigendecomposition of G
    /// ([`crate::numeric::ident::SlowWindows::EigenUpdate`]; `steps` is then 1 where G was
    /// decomposed afresh, else 0).
    pub eigen_update: bool,
    /// Directions the augmented Rayleigh–Ritz step added to Q where it decided the window
    /// without a subspace step (`steps` is then 0; 0: not used).
    pub augmented: usize,
}

/// Counters of a [`SlidingIdentifier`] since it was made.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct SlidingStats {
    /// Windows identified by the tracked path.
    pub tracked: u64,
    /// Of those, accepted without meeting the tolerance (no gap after s_r).
    pub unconverged: u64,
    /// Subspace-iteration steps over all tracked windows (0 when the previous basis
    /// already met the tolerance).
    pub steps: u64,
    /// Windows identified by the batch path, in all.
    pub batch: u64,
    /// Of those, by reason.
    pub start: u64,
    /// Angle bound above tolerance.
    pub not_converged: u64,
    /// Gram–Schmidt or Cholesky breakdown.
    pub breakdown: u64,
    /// Singular tracked least squares.
    pub singular: u64,
    /// Periodic refreshes.
    pub refresh: u64,
    /// Batch by configuration or automatic order.
    pub configured: u64,
    /// Shadow refreshes of G.
    pub gram_refreshes: u64,
    /// Largest max_k |h_k(tracked) − h_k(batch)| / max(1, max_k |h_k(batch)|), k = 0..2i,
    /// over the refreshes so far.
    pub refresh_max_difference: f64,
    /// The same, at the last refresh.
    pub refresh_last_difference: f64,
}

/// Identifies every window of a stream: the tracked path where it can be trusted, the
/// batch [`Identifier`] elsewhere (module doc). Allocation-free per sample once built.
#[derive(Debug)]
pub struct SlidingIdentifier {
    settings: IdentSettings,
    /// The last T + 1 samples: the window and the sample that just left it.
    ring: Window,
    batch: Identifier,
    tracker: Tracker,
    tracked: Identification,
    /// Whether [`SlidingIdentifier::last`] is the batch identifier's result.
    last_is_batch: bool,
    /// Whether the tracked path is used at all.
    tracking: bool,
    seeded: bool,
    /// G = H Hᵀ of the current window (unscaled), the shadow sum, and its count.
    g: Vec<f64>,
    shadow: Vec<f64>,
    shadow_count: usize,
    /// G scaled by the channel RMS (with [`Scaling::Rms`]).
    g_scaled: Vec<f64>,
    gram_valid: bool,
    h_new: Vec<f64>,
    h_old: Vec<f64>,
    /// Slides of G since the last identification, and whether G was replaced by the
    /// shadow sum since then.
    slides: u64,
    gram_swapped: bool,
    /// Per-channel sums of squares over the window, and the scales.
    sumsq: Vec<f64>,
    scale: Vec<f64>,
    since_refresh: u64,
    stats: SlidingStats,
    markov_a: Markov,
    markov_b: Markov,
    scratch: MarkovScratch,
    /// PO-MOESP's buffers (its tracked path: the method on the slid G).
    po: PoMoespWorkspace,
}

impl SlidingIdentifier {
    /// A sliding identifier for `settings` (sizes, order, path, tracking tuning).
    ///
    /// # Errors
    /// [`IdentError::Settings`] when the sizes cannot identify the asked order.
    pub fn new(settings: IdentSettings) -> Result<Self, IdentError> {
        let batch = Identifier::new(settings.clone())?;
        let settings = batch.settings().clone();
        let (m, l, i) = (settings.n_inputs, settings.n_outputs, settings.block_rows);
        let n = match settings.order {
            Order::Fixed(n) => n,
            Order::Auto { max } => max,
        };
        let tracking =
            settings.path == IdentPath::Tracked && matches!(settings.order, Order::Fixed(_));
        let d = settings.hankel_rows();
        let big_t = settings.window_len();
        let k = 2 * i;
        // Room for guard vectors: at most r of them, and fewer than j − r, so that the
        // block stays within H's rank.
        let r = 2 * m * i + n;
        // The remedy for slow windows: the updated eigendecomposition of G (it follows the
        // slides, so not with per-window scaling), or guard vectors.
        // PO-MOESP needs no subspace: its tracked path is the method on the slid G.
        let po_moesp = settings.method == Method::PoMoesp;
        let slow = tracking && !po_moesp && settings.tracking.guard_rate < 1.0;
        let eigen_update = slow
            && settings.tracking.slow_windows == SlowWindows::EigenUpdate
            && settings.scaling == Scaling::None;
        let max_guard = if slow && !eigen_update {
            r.min(settings.columns.saturating_sub(r + 1))
        } else {
            0
        };
        Ok(Self {
            ring: Window::new(m, l, big_t + 1),
            tracker: Tracker::new((m, l, i, settings.columns), n, max_guard, eigen_update),
            tracked: Identification {
                model: StateSpace::zeros(n, m, l),
                report: batch.last().report.clone(),
            },
            batch,
            last_is_batch: true,
            tracking,
            seeded: false,
            g: vec![0.0; if tracking { d * d } else { 0 }],
            shadow: vec![0.0; if tracking { d * d } else { 0 }],
            shadow_count: 0,
            g_scaled: vec![
                0.0;
                if tracking && settings.scaling == Scaling::Rms {
                    d * d
                } else {
                    0
                }
            ],
            gram_valid: false,
            h_new: vec![0.0; d],
            h_old: vec![0.0; d],
            slides: 0,
            gram_swapped: false,
            sumsq: vec![0.0; m + l],
            scale: vec![1.0; m + l],
            since_refresh: 0,
            stats: SlidingStats::default(),
            markov_a: Markov::new(l, m, k),
            markov_b: Markov::new(l, m, k),
            scratch: MarkovScratch::for_model(n, m),
            po: PoMoespWorkspace::default(),
            settings,
        })
    }

    /// The settings in use (validated).
    pub fn settings(&self) -> &IdentSettings {
        &self.settings
    }

    /// T = j + 2i − 1, the samples of one window.
    pub fn window_len(&self) -> usize {
        self.settings.window_len()
    }

    /// Samples held, up to T.
    pub fn window_fill(&self) -> usize {
        self.ring.len().min(self.window_len())
    }

    /// Whether a whole window is held.
    pub fn is_full(&self) -> bool {
        self.ring.len() >= self.window_len()
    }

    /// Counters since creation.
    pub fn stats(&self) -> &SlidingStats {
        &self.stats
    }

    /// The current window (the last T samples).
    pub fn window(&self) -> WindowView<'_> {
        WindowView {
            ring: &self.ring,
            len: self.window_fill(),
        }
    }

    /// Forget the window (e.g. after a gap in the stream).
    pub fn reset(&mut self) {
        self.ring.clear();
        self.gram_valid = false;
        self.seeded = false;
        self.slides = 0;
    }

    /// Append one sample (m inputs, l outputs), updating G when the window is full. The
    /// state is unchanged on error.
    ///
    /// # Errors
    /// [`IdentError::Dimension`] or [`IdentError::NonFinite`].
    pub fn push(&mut self, u: &[f64], y: &[f64]) -> Result<(), IdentError> {
        self.ring.push(u, y)?;
        if !self.tracking {
            return Ok(());
        }
        let big_t = self.window_len();
        let len = self.ring.len();
        if len < big_t {
            self.gram_valid = false;
            return Ok(());
        }
        if !self.gram_valid {
            self.gram_from_scratch();
            return Ok(());
        }
        // The ring holds T + 1 samples: sample 0 just left the window.
        let two_i = 2 * self.settings.block_rows;
        column_into(&self.ring, 0, two_i, &mut self.h_old);
        column_into(&self.ring, len - two_i, two_i, &mut self.h_new);
        let d = self.h_new.len();
        for c in 0..d {
            let (a_c, b_c) = (self.h_new[c], self.h_old[c]);
            let gc = &mut self.g[c * d..(c + 1) * d];
            for ((g, a), b) in gc.iter_mut().zip(&self.h_new).zip(&self.h_old) {
                *g += a * a_c - b * b_c;
            }
            let sc = &mut self.shadow[c * d..(c + 1) * d];
            for (s, a) in sc.iter_mut().zip(&self.h_new) {
                *s += a * a_c;
            }
        }
        let (leaving, entering) = (self.ring.sample(0), self.ring.sample(len - 1));
        for ((acc, o), n) in self.sumsq.iter_mut().zip(leaving).zip(entering) {
            *acc += n * n - o * o;
        }
        self.shadow_count += 1;
        if self.shadow_count == self.settings.columns {
            std::mem::swap(&mut self.g, &mut self.shadow);
            self.shadow.fill(0.0);
            self.shadow_count = 0;
            self.stats.gram_refreshes += 1;
            // G changed by more than the rank-two slide: the tracker recomputes G Q.
            self.gram_swapped = true;
            self.sumsq_from_scratch();
        }
        self.slides += 1;
        Ok(())
    }

    /// G, the channel sums and the shadow from the current window, from scratch.
    fn gram_from_scratch(&mut self) {
        let big_t = self.window_len();
        let start = self.ring.len() - big_t;
        let two_i = 2 * self.settings.block_rows;
        let d = self.h_new.len();
        self.g.fill(0.0);
        for t in 0..self.settings.columns {
            column_into(&self.ring, start + t, two_i, &mut self.h_new);
            for c in 0..d {
                let a_c = self.h_new[c];
                let gc = &mut self.g[c * d..(c + 1) * d];
                for (g, a) in gc.iter_mut().zip(&self.h_new) {
                    *g += a * a_c;
                }
            }
        }
        self.shadow.fill(0.0);
        self.shadow_count = 0;
        self.sumsq_from_scratch();
        self.gram_valid = true;
        self.slides = 0;
        // The subspace no longer follows G by one slide.
        self.seeded = false;
    }

    fn sumsq_from_scratch(&mut self) {
        let big_t = self.window_len();
        let start = self.ring.len() - big_t;
        self.sumsq.fill(0.0);
        for t in start..self.ring.len() {
            for (acc, v) in self.sumsq.iter_mut().zip(self.ring.sample(t)) {
                *acc += v * v;
            }
        }
    }

    /// The last identification (zeros before the first).
    pub fn last(&self) -> &Identification {
        if self.last_is_batch {
            self.batch.last()
        } else {
            &self.tracked
        }
    }

    /// Identify the current window (the last T samples pushed).
    ///
    /// # Errors
    /// [`IdentError::NotEnoughSamples`] before the window is full, and the batch path's
    /// errors ([`Identifier::identify`]) where the batch path is used.
    pub fn identify(&mut self) -> Result<&Identification, IdentError> {
        let big_t = self.window_len();
        if self.ring.len() < big_t {
            return Err(IdentError::NotEnoughSamples {
                got: self.ring.len(),
                need: big_t,
            });
        }
        let slides = std::mem::take(&mut self.slides);
        let one_slide = slides == 1 && !std::mem::take(&mut self.gram_swapped);
        if !self.tracking {
            let reason = if self.settings.path == IdentPath::Batch {
                Fallback::Configured
            } else {
                Fallback::AutoOrder
            };
            self.run_batch(reason)?;
            return Ok(self.batch.last());
        }
        if !self.seeded {
            self.run_batch(Fallback::Start)?;
            return Ok(self.batch.last());
        }
        let refresh_due = self.settings.tracking.refresh_interval > 0
            && self.since_refresh >= self.settings.tracking.refresh_interval;
        match self.run_tracked(slides == 1, one_slide) {
            Ok(()) if !refresh_due => {
                self.since_refresh += 1;
                self.stats.tracked += 1;
                if let Some(t) = self.tracked.report.tracking {
                    self.stats.unconverged += u64::from(!t.converged);
                    self.stats.steps += t.steps as u64;
                }
                self.last_is_batch = false;
                Ok(&self.tracked)
            }
            Ok(()) => {
                self.tracked
                    .model
                    .markov_into(&mut self.markov_a, &mut self.scratch);
                self.run_batch(Fallback::Refresh)?;
                let batch = &self.batch.last().model;
                batch.markov_into(&mut self.markov_b, &mut self.scratch);
                let diff = markov_difference(&self.markov_a, &self.markov_b);
                self.stats.refresh_last_difference = diff;
                self.stats.refresh_max_difference = self.stats.refresh_max_difference.max(diff);
                Ok(self.batch.last())
            }
            Err(u) => {
                self.run_batch(Fallback::of(u))?;
                Ok(self.batch.last())
            }
        }
    }

    /// The tracked path on the current G.
    fn run_tracked(&mut self, slid_once: bool, exact: bool) -> Result<(), Untrusted> {
        if self.settings.method == Method::PoMoesp {
            return self.run_tracked_po_moesp();
        }
        let settings = self.settings.tracking;
        self.rescale_gram();
        let g = if self.settings.scaling == Scaling::Rms {
            &self.g_scaled
        } else {
            &self.g
        };
        let columns = (slid_once && self.settings.scaling == Scaling::None)
            .then_some((self.h_new.as_slice(), self.h_old.as_slice()));
        self.tracker.advance(g, columns, exact, &settings)?;
        self.tracker.solve(
            &self.scale,
            &settings,
            &mut self.tracked.model,
            &mut self.tracked.report,
        )
    }

    /// PO-MOESP on the slid G: the batch path's computation, without building G. Any
    /// error (a singular fit, a dependent input on this window) leaves the window to the
    /// batch path, which reports it.
    fn run_tracked_po_moesp(&mut self) -> Result<(), Untrusted> {
        self.rescale_gram();
        let g = if self.settings.scaling == Scaling::Rms {
            &self.g_scaled
        } else {
            &self.g
        };
        let st = &self.settings;
        let big_t = st.window_len();
        let window = WindowView {
            ring: &self.ring,
            len: big_t,
        };
        let report = &mut self.tracked.report;
        report.path = IdentPath::Tracked;
        report.tracking = None;
        report.fallback = None;
        report.svd = None;
        identify_from_gram(
            &mut self.po,
            g,
            &window,
            0,
            big_t,
            &self.scale,
            (st.n_inputs, st.n_outputs, st.block_rows),
            st.order,
            st.rank_tolerance,
            &mut self.tracked.model,
            report,
        )
        .map_err(|_| Untrusted::Singular)
    }

    /// With [`Scaling::Rms`], the channel RMS of the window into `scale` and G scaled by
    /// them into `g_scaled`.
    fn rescale_gram(&mut self) {
        if self.settings.scaling == Scaling::Rms {
            let big_t = self.window_len() as f64;
            for (s, acc) in self.scale.iter_mut().zip(&self.sumsq) {
                let rms = (acc.max(0.0) / big_t).sqrt();
                *s = if rms > 0.0 { rms } else { 1.0 };
            }
            let d = self.h_new.len();
            let w = self.scale.len();
            for c in 0..d {
                for r in 0..d {
                    self.g_scaled[c * d + r] =
                        self.g[c * d + r] / (self.scale[r % w] * self.scale[c % w]);
                }
            }
        }
    }

    /// The batch path on the current window; on success the tracker restarts from it.
    fn run_batch(&mut self, reason: Fallback) -> Result<(), IdentError> {
        self.last_is_batch = true;
        self.stats.batch += 1;
        match reason {
            Fallback::Configured | Fallback::AutoOrder => self.stats.configured += 1,
            Fallback::Start => self.stats.start += 1,
            Fallback::NotConverged => self.stats.not_converged += 1,
            Fallback::Breakdown => self.stats.breakdown += 1,
            Fallback::Singular => self.stats.singular += 1,
            Fallback::Refresh => self.stats.refresh += 1,
        }
        let window = WindowView {
            ring: &self.ring,
            len: self.settings.window_len(),
        };
        let (tracking, method) = (self.tracking, self.settings.method);
        let guard_rate = self.settings.tracking.guard_rate;
        let (tracker, scale) = (&mut self.tracker, &mut self.scale);
        let seeded = self.batch.identify_then(&window, |u, s, scales| {
            if tracking {
                if method == Method::Intersection {
                    tracker.seed(u, s, guard_rate);
                }
                scale.copy_from_slice(scales);
            }
        });
        if let Err(e) = seeded {
            self.seeded = false;
            return Err(e);
        }
        if self.tracking {
            self.seeded = true;
            self.since_refresh = 0;
        }
        self.batch.last_mut().report.fallback = Some(reason);
        Ok(())
    }
}

/// The last T samples of a [`SlidingIdentifier`] (fewer before its window is full).
#[derive(Debug, Clone, Copy)]
pub struct WindowView<'a> {
    ring: &'a Window,
    len: usize,
}

impl Samples for WindowView<'_> {
    fn n_inputs(&self) -> usize {
        self.ring.n_inputs()
    }
    fn n_outputs(&self) -> usize {
        self.ring.n_outputs()
    }
    fn len(&self) -> usize {
        self.len
    }
    fn sample(&self, t: usize) -> &[f64] {
        self.ring.sample(self.ring.len() - self.len + t)
    }
}

/// Column of H that starts at sample `start`: 2i samples stacked.
fn column_into(ring: &Window, start: usize, two_i: usize, out: &mut [f64]) {
    let w = ring.n_inputs() + ring.n_outputs();
    for b in 0..two_i {
        out[b * w..(b + 1) * w].copy_from_slice(ring.sample(start + b));
    }
}

/// max_k |a_k − b_k| / max(1, max_k |b_k|).
fn markov_difference(a: &Markov, b: &Markov) -> f64 {
    let scale = b.h.iter().map(|h| h.amax()).fold(1.0, f64::max);
    // Entry by entry: `x - y` on matrices would allocate.
    let diff =
        a.h.iter()
            .zip(&b.h)
            .flat_map(|(x, y)| x.iter().zip(y.iter()).map(|(p, q)| (p - q).abs()))
            .fold(0.0, f64::max);
    diff / scale
}
