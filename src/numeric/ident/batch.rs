//! The batch path: one window from scratch. Block Hankel H (rows scaled per channel) and
//! its SVD, the order, the intersection U12ᵀ U11 S11 and its SVD, then the shared least
//! squares ([`super::least_squares`]). Notation: the table of [`crate::numeric::ident`].
//!
//! Two ways to the SVDs, chosen by the size of H (d = 2p rows, [`DENSE_MIN_ROWS`]): the
//! paper's windows (d = 16) take Hᵀ's R factor by Householder and the one-sided Jacobi
//! SVD of R, for its high relative accuracy (unstable short windows need it); larger ones
//! (plant sizes: d in the hundreds, where Jacobi's sweeps cost tens of milliseconds) take
//! faer's SVD of H and of the intersection matrix ([`crate::numeric::linalg::dense`]),
//! backward stable (singular values to a small multiple of eps·s₁).

use std::cell::RefCell;

use nalgebra::{DMatrix, DVector};

use super::least_squares::{LsWorkspace, least_squares};
use super::po_moesp::{PoMoespWorkspace, identify_from_gram};
use super::{
    IdentPath, IdentReport, IdentSettings, Identification, Method, Order, OrderCriterion, Scaling,
};
use crate::numeric::error::IdentError;
use crate::numeric::linalg::dense::{DenseScratch, block, mat_mul_views, svd_left};
use crate::numeric::linalg::{JacobiReport, ensure_len, ensure_shape, householder_r, jacobi_svd};
use crate::numeric::model::StateSpace;
use crate::numeric::pool::{self, Pool};
use crate::numeric::window::Samples;

/// The number of rows of H (d = 2(m + l)i) from which the batch path takes faer's SVDs
/// instead of Householder + one-sided Jacobi: every window larger than the paper's
/// d = 16. Jacobi stays there for its high relative accuracy: with faer at d = 16 the
/// unstable rows of Table II (data growing like 3.7^k over the 23 samples) lose their
/// small singular values and `table_ii_regenerated_by_the_sbt_code` fails (h5 of row 35
/// off by 124), while from d = 20 on every test passes either way. faer is the faster
/// from d = 24 on by 3× and more (`cargo bench --bench ident -- svd_of_hankel`: 87 against
/// 274 µs at d = 24, 1.4 against 15.5 ms at d = 96), and at the plant sizes d = 168 and
/// 252 a window takes ~10 instead of 50–100 ms (docs/performance.md, *Plant sizes*).
pub const DENSE_MIN_ROWS: usize = 20;

/// What fixes the shapes of a [`Workspace`]'s buffers: (m, l, i, j), the order (or the
/// largest automatic one, marked by the flag) and the method.
type ShapeKey = (usize, usize, usize, usize, usize, bool, Method);

thread_local! {
    /// The batch workspaces of this thread, one per window shape ([`pool`]): every
    /// [`Identifier`] (every plant a worker thread serves) shares them.
    static POOL: Pool<ShapeKey, Workspace> = const { RefCell::new(Vec::new()) };
}

/// Reusable buffers of one identification, shared by the identifiers of a thread
/// ([`POOL`]): nothing in them outlives a call.
#[derive(Debug, Default)]
struct Workspace {
    scale: Vec<f64>,
    /// Jacobi path: Hᵀ, then R in its top rows, then W·… after Jacobi. Dense path: H.
    ht: DMatrix<f64>,
    /// U of H.
    u: DMatrix<f64>,
    s: DVector<f64>,
    /// (U12ᵀ U11 S11)ᵀ, its Jacobi rotations and singular values.
    mt: DMatrix<f64>,
    v2: DMatrix<f64>,
    s2: DVector<f64>,
    /// U12ᵀ U11 S11 itself and its r × r rotations, for the wide case (q > r).
    m_wide: DMatrix<f64>,
    v_wide: DMatrix<f64>,
    /// Dense path: M = U12ᵀ U11 S11 (q × r) and faer's scratch.
    m_dense: DMatrix<f64>,
    dense: DenseScratch,
    /// 𝒯 = Uqᵀ U12ᵀ.
    t: DMatrix<f64>,
    /// W = U[:, 0:r] S11.
    w: DMatrix<f64>,
    ls: LsWorkspace,
    /// PO-MOESP: G = H Hᵀ of the (scaled) window and the method's buffers.
    gram: Vec<f64>,
    column: Vec<f64>,
    po: PoMoespWorkspace,
}

/// Identifies (A, B, C, D) from windows of T samples. Its buffers (Hᵀ or H, U, the
/// intersection's, faer's scratch: 0.1–3 MB at plant sizes) belong to the thread, one
/// set per window shape ([`crate::numeric::pool`]), and are lent to the identification
/// in progress: the identifiers of the plants a worker thread serves share them, and
/// once a thread has identified a shape it allocates nothing for it again.
#[derive(Debug)]
pub struct Identifier {
    settings: IdentSettings,
    /// The thread's workspace while an identification runs; empty between calls.
    ws: Workspace,
    result: Identification,
}

impl Identifier {
    /// An identifier for the given settings.
    ///
    /// # Errors
    /// [`IdentError::Settings`] when the sizes cannot identify the asked order.
    pub fn new(mut settings: IdentSettings) -> Result<Self, IdentError> {
        settings.validate()?;
        let (m, l) = (settings.n_inputs, settings.n_outputs);
        let n = match settings.order {
            Order::Fixed(n) => n,
            Order::Auto { max } => max,
        };
        let report = IdentReport {
            n_states: n,
            r: 0,
            rank: 0,
            singular_values: Vec::with_capacity(settings.hankel_rows()),
            intersection_singular_values: Vec::with_capacity(settings.hankel_rows()),
            ls_condition: f64::NAN,
            consistency: f64::NAN,
            order_gap: f64::NAN,
            order_criterion: OrderCriterion::Given,
            order_gaps: Vec::with_capacity(settings.max_order()),
            path: IdentPath::Batch,
            tracking: None,
            fallback: None,
            svd: None,
        };
        Ok(Self {
            ws: Workspace::default(),
            result: Identification {
                model: StateSpace::zeros(n, m, l),
                report,
            },
            settings,
        })
    }

    /// The settings in use.
    pub fn settings(&self) -> &IdentSettings {
        &self.settings
    }

    /// T = j + 2i − 1, the samples one identification uses.
    pub fn window_len(&self) -> usize {
        self.settings.window_len()
    }

    /// The last successful identification (zeros before the first).
    pub fn last(&self) -> &Identification {
        &self.result
    }

    /// The last identification, to annotate its report.
    pub(crate) fn last_mut(&mut self) -> &mut Identification {
        &mut self.result
    }

    /// Identify from the most recent T samples of `data`, in four steps: the block
    /// Hankel matrix and its SVD (`decompose`), the order (`choose_order`), the
    /// intersection of past and future (`intersect`), and the least squares for
    /// (A, B, C, D) (`least_squares`).
    ///
    /// # Errors
    /// [`IdentError::NotEnoughSamples`], [`IdentError::Dimension`], [`IdentError::NonFinite`],
    /// [`IdentError::NotExciting`], [`IdentError::OrderTooHigh`], [`IdentError::Singular`],
    /// [`IdentError::NoConvergence`] (plant sizes only, [`DENSE_MIN_ROWS`]).
    pub fn identify<S: Samples + ?Sized>(
        &mut self,
        data: &S,
    ) -> Result<&Identification, IdentError> {
        self.identify_then(data, |_, _, _| ())?;
        Ok(&self.result)
    }

    /// [`Self::identify`], then — on success, while the thread's workspace is lent to
    /// it — `then(U, s, scales)`: U of the identified H (of the channel-scaled H with
    /// scaling), its singular values and the channel scales, what the tracked path
    /// starts from.
    pub(crate) fn identify_then<S: Samples + ?Sized>(
        &mut self,
        data: &S,
        then: impl FnOnce(&DMatrix<f64>, &DVector<f64>, &[f64]),
    ) -> Result<(), IdentError> {
        let st = &self.settings;
        let (order, auto) = match st.order {
            Order::Fixed(n) => (n, false),
            Order::Auto { max } => (max, true),
        };
        let key = (
            st.n_inputs,
            st.n_outputs,
            st.block_rows,
            st.columns,
            order,
            auto,
            st.method,
        );
        if let Some(ws) = pool::check_out(&POOL, &key) {
            self.ws = ws;
        }
        let result = self.identify_here(data);
        if result.is_ok() {
            then(&self.ws.u, &self.ws.s, &self.ws.scale);
        }
        pool::check_in(&POOL, key, std::mem::take(&mut self.ws));
        result
    }

    /// [`Self::identify`] in the workspace checked out.
    fn identify_here<S: Samples + ?Sized>(&mut self, data: &S) -> Result<(), IdentError> {
        let start = self.check_window(data)?;
        self.ws
            .scale
            .resize(self.settings.n_inputs + self.settings.n_outputs, 1.0);
        let report = &mut self.result.report;
        report.path = IdentPath::Batch;
        report.tracking = None;
        report.fallback = None;
        if self.settings.method == Method::PoMoesp {
            return self.identify_po_moesp(data, start);
        }
        let mut svd = self.decompose(data, start)?;
        let n = self.choose_order(data, start)?;
        svd = svd.and(self.intersect(n)?);
        let st = &self.settings;
        let (m, l, i) = (st.n_inputs, st.n_outputs, st.block_rows);
        let (ws, report) = (&mut self.ws, &mut self.result.report);
        let r = report.r;
        // W = U[:, 0:r] S11, then the least squares for [A B; C D].
        ensure_shape(&mut ws.w, 2 * (m + l) * i, r);
        for col in 0..r {
            for k in 0..ws.w.nrows() {
                ws.w[(k, col)] = ws.u[(k, col)] * ws.s[col];
            }
        }
        // Recorded before the least squares so that a singular one still reports it.
        report.svd = Some(svd);
        let ls = least_squares(
            &mut ws.ls,
            &ws.w,
            &ws.t,
            (m, l, i, n),
            &ws.scale,
            &mut self.result.model,
            report,
        )?;
        let svd = svd.and(ls);
        report.svd = Some(svd);
        if !svd.converged {
            tracing::debug!(sweeps = svd.sweeps, "a Jacobi SVD did not converge");
        }
        Ok(())
    }

    /// PO-MOESP on the window from `start`: the channel scales, G = H Hᵀ of the scaled
    /// window, then [`identify_from_gram`] (the tracked path's code on its slid G).
    fn identify_po_moesp<S: Samples + ?Sized>(
        &mut self,
        data: &S,
        start: usize,
    ) -> Result<(), IdentError> {
        let st = &self.settings;
        let (m, l, i, j) = (st.n_inputs, st.n_outputs, st.block_rows, st.columns);
        let d = st.hankel_rows();
        let ws = &mut self.ws;
        channel_scales(data, start, st.window_len(), st.scaling, &mut ws.scale)?;
        ws.gram.clear();
        ws.gram.resize(d * d, 0.0);
        ws.column.resize(d, 0.0);
        let column = ws.column.as_mut_slice();
        for t in 0..j {
            for b in 0..2 * i {
                let sample = data.sample(start + t + b);
                let dst = &mut column[b * (m + l)..(b + 1) * (m + l)];
                for ((dv, value), scale) in dst.iter_mut().zip(sample).zip(&ws.scale) {
                    *dv = value / scale;
                }
            }
            for c in 0..d {
                let a_c = column[c];
                for (g, a) in ws.gram[c * d..(c + 1) * d].iter_mut().zip(column.iter()) {
                    *g += a * a_c;
                }
            }
        }
        let report = &mut self.result.report;
        report.svd = Some(JacobiReport {
            sweeps: 0,
            converged: true,
        });
        identify_from_gram(
            &mut ws.po,
            &ws.gram,
            data,
            start,
            st.window_len(),
            &ws.scale,
            (m, l, i),
            st.order,
            st.rank_tolerance,
            &mut self.result.model,
            report,
        )
    }

    /// Check the data's shape and length; the first sample of the window.
    fn check_window<S: Samples + ?Sized>(&self, data: &S) -> Result<usize, IdentError> {
        let st = &self.settings;
        if data.n_inputs() != st.n_inputs || data.n_outputs() != st.n_outputs {
            return Err(IdentError::Dimension {
                got_inputs: data.n_inputs(),
                got_outputs: data.n_outputs(),
                want_inputs: st.n_inputs,
                want_outputs: st.n_outputs,
            });
        }
        let big_t = st.window_len();
        if data.len() < big_t {
            return Err(IdentError::NotEnoughSamples {
                got: data.len(),
                need: big_t,
            });
        }
        Ok(data.len() - big_t)
    }

    /// Whether this window size takes faer's SVDs ([`DENSE_MIN_ROWS`]).
    fn dense(&self) -> bool {
        2 * (self.settings.n_inputs + self.settings.n_outputs) * self.settings.block_rows
            >= DENSE_MIN_ROWS
    }

    /// The (channel-scaled) window's H and its SVD — by Householder triangle of Hᵀ and
    /// Jacobi, or by faer ([`DENSE_MIN_ROWS`]): U and s of H, the singular values and the
    /// rank in the report.
    fn decompose<S: Samples + ?Sized>(
        &mut self,
        data: &S,
        start: usize,
    ) -> Result<JacobiReport, IdentError> {
        let dense = self.dense();
        let st = &self.settings;
        let (m, l, i, j) = (st.n_inputs, st.n_outputs, st.block_rows, st.columns);
        let p = (m + l) * i;
        let ws = &mut self.ws;
        channel_scales(data, start, st.window_len(), st.scaling, &mut ws.scale)?;
        ensure_shape(&mut ws.u, 2 * p, 2 * p);
        ensure_len(&mut ws.s, 2 * p);
        let svd = if dense {
            // H itself, column t the samples t..t+2i stacked.
            ensure_shape(&mut ws.ht, 2 * p, j);
            for t in 0..j {
                let col = &mut ws.ht.as_mut_slice()[t * 2 * p..(t + 1) * 2 * p];
                for b in 0..2 * i {
                    let sample = data.sample(start + t + b);
                    let dst = &mut col[b * (m + l)..(b + 1) * (m + l)];
                    for ((d, value), scale) in dst.iter_mut().zip(sample).zip(&ws.scale) {
                        *d = value / scale;
                    }
                }
            }
            let k = j.min(2 * p);
            svd_left(&ws.ht, ws.s.as_mut_slice(), &mut ws.u, &mut ws.dense)
                .map_err(|_| IdentError::NoConvergence { matrix: "H" })?;
            ws.s.as_mut_slice()[k..].fill(0.0);
            // No sweeps: the dense path reports a converged SVD.
            JacobiReport {
                sweeps: 0,
                converged: true,
            }
        } else {
            ensure_shape(&mut ws.ht, j, 2 * p);
            for t in 0..j {
                for b in 0..2 * i {
                    let sample = data.sample(start + t + b);
                    for (c, value) in sample.iter().enumerate() {
                        ws.ht[(t, b * (m + l) + c)] = value / ws.scale[c];
                    }
                }
            }
            householder_r(&mut ws.ht);
            jacobi_svd(&mut ws.ht, j.min(2 * p), &mut ws.u, &mut ws.s)
        };
        let report = &mut self.result.report;
        report.singular_values.clear();
        report.singular_values.extend(ws.s.iter());
        let s1 = ws.s[0];
        if s1.is_nan() || s1 <= 0.0 {
            return Err(IdentError::NotExciting {
                input_rank: 0,
                need: 2 * m * i,
            });
        }
        report.rank = ws.s.iter().filter(|&&x| x > st.rank_tolerance * s1).count();
        Ok(svd)
    }

    /// The order n (given, or from the rank or the largest gap), checked against the
    /// rank; n, r, the consistency ratio and the gap in the report.
    fn choose_order<S: Samples + ?Sized>(
        &mut self,
        data: &S,
        start: usize,
    ) -> Result<usize, IdentError> {
        let st = &self.settings;
        let (m, i, j) = (st.n_inputs, st.block_rows, st.columns);
        let p = (m + st.n_outputs) * i;
        let (s, report) = (&self.ws.s, &mut self.result.report);
        let rank = report.rank;
        report.order_gaps.clear();
        let n = match st.order {
            Order::Fixed(n) => {
                report.order_criterion = OrderCriterion::Given;
                n
            }
            Order::Auto { max } => {
                let max = max.min(st.max_order());
                for k in 1..=max {
                    let r = 2 * m * i + k;
                    report.order_gaps.push(s[r - 1] / s[r]);
                }
                // Noise-free data leave H rank deficient: the order is then exact.
                if rank > 2 * m * i && rank < j.min(2 * p) {
                    report.order_criterion = OrderCriterion::Rank;
                    (rank - 2 * m * i).min(max)
                } else {
                    report.order_criterion = OrderCriterion::LargestGap;
                    let mut best = 1;
                    for k in 1..=max {
                        if report.order_gaps[k - 1] > report.order_gaps[best - 1] {
                            best = k;
                        }
                    }
                    best
                }
            }
        };
        let r = 2 * m * i + n;
        if rank < r {
            return Err(rank_deficiency(
                data,
                start,
                st,
                &self.ws.scale,
                s[0],
                rank,
                n,
            ));
        }
        report.n_states = n;
        report.r = r;
        report.consistency = s[r] / s[0];
        report.order_gap = s[r - 1] / s[r];
        Ok(n)
    }

    /// The intersection of the past and future row spaces: the SVD of U12ᵀ U11 S11 and
    /// 𝒯 = Uqᵀ U12ᵀ (n × p), whose rows span the state sequence's row space.
    ///
    /// # Errors
    /// [`IdentError::NoConvergence`] when faer's SVD of the intersection does not converge.
    fn intersect(&mut self, n: usize) -> Result<JacobiReport, IdentError> {
        if self.dense() {
            return self.intersect_dense(n);
        }
        let st = &self.settings;
        let p = (st.n_inputs + st.n_outputs) * st.block_rows;
        let r = self.result.report.r;
        let ws = &mut self.ws;
        // U12ᵀ U11 S11, transposed: mt[a, b] = s_a Σ_k U[k, a] U[k, r + b].
        let q = 2 * p - r;
        ensure_shape(&mut ws.mt, r, q);
        for a in 0..r {
            for b in 0..q {
                let mut acc = 0.0;
                for k in 0..p {
                    acc += ws.u[(k, a)] * ws.u[(k, r + b)];
                }
                ws.mt[(a, b)] = ws.s[a] * acc;
            }
        }
        let svd = if q > r {
            // Wide (q > r, MIMO plants with many block rows): the right singular vectors
            // of mt are the normalised columns W Σ⁻¹ of the one-sided Jacobi of mtᵀ,
            // which rotates r columns instead of q and accumulates an r × r V instead of
            // q × q (glassfurnace, r = 91, q = 161: the intersection was most of a window's
            // time). Only the leading n of them are used.
            ensure_shape(&mut ws.m_wide, q, r);
            for a in 0..r {
                for b in 0..q {
                    ws.m_wide[(b, a)] = ws.mt[(a, b)];
                }
            }
            ensure_shape(&mut ws.v_wide, r, r);
            ensure_len(&mut ws.s2, r);
            let svd = jacobi_svd(&mut ws.m_wide, q, &mut ws.v_wide, &mut ws.s2);
            ensure_shape(&mut ws.v2, q, n);
            for a in 0..n {
                let sigma = ws.s2[a];
                let inv = if sigma > 0.0 { 1.0 / sigma } else { 0.0 };
                for b in 0..q {
                    ws.v2[(b, a)] = ws.m_wide[(b, a)] * inv;
                }
            }
            svd
        } else {
            ensure_shape(&mut ws.v2, q, q);
            ensure_len(&mut ws.s2, q);
            jacobi_svd(&mut ws.mt, r, &mut ws.v2, &mut ws.s2)
        };
        let report = &mut self.result.report;
        report.intersection_singular_values.clear();
        report
            .intersection_singular_values
            .extend(ws.s2.iter().take(q.min(r)));
        ensure_shape(&mut ws.t, n, p);
        for a in 0..n {
            for k in 0..p {
                let mut acc = 0.0;
                for b in 0..q {
                    acc += ws.v2[(b, a)] * ws.u[(k, r + b)];
                }
                ws.t[(a, k)] = acc;
            }
        }
        Ok(svd)
    }

    /// [`Self::intersect`] by faer's products and SVD: M = U12ᵀ U11 S11 (q × r), its
    /// leading n left singular vectors Uq, and 𝒯 = Uqᵀ U12ᵀ.
    fn intersect_dense(&mut self, n: usize) -> Result<JacobiReport, IdentError> {
        let st = &self.settings;
        let p = (st.n_inputs + st.n_outputs) * st.block_rows;
        let r = self.result.report.r;
        let ws = &mut self.ws;
        let q = 2 * p - r;
        let k = q.min(r);
        ensure_shape(&mut ws.m_dense, q, r);
        mat_mul_views(
            &mut ws.m_dense,
            block(&ws.u, 0..p, r..2 * p).transpose(),
            block(&ws.u, 0..p, 0..r),
        );
        for a in 0..r {
            ws.m_dense.column_mut(a).scale_mut(ws.s[a]);
        }
        ensure_shape(&mut ws.v2, q, k);
        ensure_len(&mut ws.s2, k);
        svd_left(&ws.m_dense, ws.s2.as_mut_slice(), &mut ws.v2, &mut ws.dense).map_err(|_| {
            IdentError::NoConvergence {
                matrix: "the intersection",
            }
        })?;
        let report = &mut self.result.report;
        report.intersection_singular_values.clear();
        report
            .intersection_singular_values
            .extend(ws.s2.iter().take(k));
        ensure_shape(&mut ws.t, n, p);
        mat_mul_views(
            &mut ws.t,
            block(&ws.v2, 0..q, 0..n).transpose(),
            block(&ws.u, 0..p, r..2 * p).transpose(),
        );
        Ok(JacobiReport {
            sweeps: 0,
            converged: true,
        })
    }
}

/// Per-channel scale factors (1, or the RMS over the window) and the finiteness check.
fn channel_scales<S: Samples + ?Sized>(
    data: &S,
    start: usize,
    len: usize,
    scaling: Scaling,
    scale: &mut [f64],
) -> Result<(), IdentError> {
    scale.fill(0.0);
    for t in start..start + len {
        let sample = data.sample(t);
        if sample.iter().any(|v| !v.is_finite()) {
            return Err(IdentError::NonFinite { index: t });
        }
        for (acc, v) in scale.iter_mut().zip(sample) {
            *acc += v * v;
        }
    }
    for acc in scale.iter_mut() {
        let rms = (*acc / len as f64).sqrt();
        *acc = match scaling {
            Scaling::Rms if rms > 0.0 => rms,
            // An all-zero channel keeps scale 1; the rank test reports it.
            _ => 1.0,
        };
    }
    Ok(())
}

/// Explain why H has rank below 2mi + n: a poor input, or an order the data lack.
/// Runs only on the error path, so it may allocate.
fn rank_deficiency<S: Samples + ?Sized>(
    data: &S,
    start: usize,
    st: &IdentSettings,
    scale: &[f64],
    s1: f64,
    rank: usize,
    n: usize,
) -> IdentError {
    let (m, i, j) = (st.n_inputs, st.block_rows, st.columns);
    let need = 2 * m * i;
    let inputs = DMatrix::from_fn(j, need, |t, col| {
        let (b, c) = (col / m, col % m);
        data.sample(start + t + b)[c] / scale[c]
    });
    let sv = inputs.singular_values();
    let own_s1 = sv.iter().copied().fold(0.0, f64::max);
    let input_rank = sv
        .iter()
        .filter(|&&x| x > st.rank_tolerance * own_s1)
        .count();
    let rank_in_h = sv.iter().filter(|&&x| x > st.rank_tolerance * s1).count();
    if input_rank < need {
        IdentError::NotExciting { input_rank, need }
    } else if rank_in_h < need {
        IdentError::DynamicRange {
            ratio: s1 / own_s1,
            rank,
            need: 2 * m * i + n,
        }
    } else {
        IdentError::OrderTooHigh {
            requested: n,
            supported: rank.saturating_sub(need),
            rank,
        }
    }
}
