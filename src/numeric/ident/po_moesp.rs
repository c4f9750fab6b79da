//! PO-MOESP (past-outputs multivariable output-error state-space identification,
//! Verhaegen 1994), the noise-consistent option beside the paper's intersection
//! algorithm (`identification.method = "po_moesp"`), computed from the window's Gram
//! matrix G = H Hᵀ so that the batch path (G from the window) and the tracked path (G
//! slid by one column per sample, [`super::SlidingIdentifier`]) run the same code.
//!
//! # Method
//!
//! The rows of H (block row b = [u(t+b); y(t+b)], b < 2i) are regrouped as future inputs
//! U_f, the past P = [u; y] of blocks 0..i (the instruments) and future outputs Y_f. The
//! LQ factorisation [U_f; P; Y_f] = L Q, L lower triangular in blocks
//!
//! ```text
//! L = [ L11          ]
//!     [ L21 L22      ]
//!     [ L31 L32 L33  ]
//! ```
//!
//! is the Cholesky factor of the regrouped G (L Lᵀ = Z Zᵀ), computed here as such (a
//! semidefinite Cholesky: a pivot below [`PIVOT_TOLERANCE`] of the largest diagonal
//! zeroes its column, the row being in the span of the rows before it — noise-free data
//! make the past rank-deficient). L32 is the part of Y_f that the past explains once U_f
//! is projected out; with output noise white (or any noise uncorrelated with the past
//! inputs and outputs' instruments beyond i lags) its column space tends to that of the
//! extended observability matrix Γ_i as j grows: the estimate is consistent where the
//! paper's deterministic intersection is biased. Then:
//!
//! 1. the left singular vectors of L32 (from the eigendecomposition of L32 L32ᵀ, li × li):
//!    Γ = the first n, the order from their singular values as the batch path's (fixed,
//!    or the largest gap up to the maximum);
//! 2. A from the shift invariance of Γ (least squares, Γ[0 : l(i−1)] A = Γ[l : li]) and
//!    C = Γ[0 : l];
//! 3. B, D and the window's initial state x₀ by linear least squares on the window's own
//!    samples: y(t) = C Aᵗ x₀ + Σ_(k<t) C A^(t−1−k) B u(k) + D u(t), linear in (x₀, B, D)
//!    (the output-error fit of Verhaegen and Verdult's book, §9.2.4; the regressors are
//!    functions of the inputs only, so white output noise leaves it unbiased). Normal
//!    equations, equilibrated, solved by Cholesky.
//!
//! Everything runs on the channel-scaled data where scaling is on, and the model is
//! mapped back as the paper's path does. The report's `singular_values` are those of
//! L32 (the state's, then the noise's), `consistency` = s_(n+1)/s₁ of them, `rank` the
//! rank of the regrouped G. Allocation-free once the buffers are sized.

use super::{IdentReport, Order, OrderCriterion, write_model};
use crate::numeric::error::IdentError;
use crate::numeric::linalg::{
    EigenScratch, ORTHOGONAL_CLUSTER, cholesky, cholesky_solve, symmetric_eigen,
    symmetric_eigen_top,
};
use crate::numeric::model::StateSpace;
use crate::numeric::window::Samples;

/// A pivot of the semidefinite Cholesky below this fraction of G's largest diagonal
/// entry counts as zero (its row lies in the span of the rows before it). Noise-free
/// windows leave the dependent rows' pivots at rounding, ~1e-15 relative; noise of 1e-5
/// of a channel's RMS leaves them at ~1e-10.
pub const PIVOT_TOLERANCE: f64 = 1e-12;

/// Reusable buffers of one PO-MOESP identification.
#[derive(Debug, Default)]
pub(crate) struct PoMoespWorkspace {
    /// The row order [U_f, P, Y_f] as indices into H's rows.
    order: Vec<usize>,
    /// The regrouped G, then its Cholesky factor in its lower triangle (d × d).
    l: Vec<f64>,
    /// L32 L32ᵀ (li × li), destroyed by the eigensolver; eigenvalues; top vectors.
    n_mat: Vec<f64>,
    eig_w: Vec<f64>,
    eig_v: Vec<f64>,
    /// Full li × li vectors for the Jacobi fallback.
    eig_full: Vec<f64>,
    eig: Option<EigenScratch>,
    eig_size: (usize, usize),
    /// The sizes [`PoMoespWorkspace::reserve`] made room for.
    reserved: (usize, usize, usize, usize),
    /// A (n × n, column-major), its normal equations, C A^t (l × n), the B sensitivities
    /// Ξ (n × nm) and C Ξ (l × nm), one regressor row, the normal matrix and right side
    /// of the (x₀, B, D) fit.
    a: Vec<f64>,
    ata: Vec<f64>,
    atb: Vec<f64>,
    cat: Vec<f64>,
    cat_next: Vec<f64>,
    xi: Vec<f64>,
    xi_next: Vec<f64>,
    cxi: Vec<f64>,
    phi: Vec<f64>,
    normal: Vec<f64>,
    /// The Cholesky factor of the last normal matrix (or of Γ_upᵀ Γ_up for A).
    factor: Vec<f64>,
    rhs: Vec<f64>,
    equil: Vec<f64>,
    /// The scaled sample.
    sample: Vec<f64>,
    /// [`fit_b_d_from_l`]: L31 L11⁻¹, P⊥, P⊥ L31 L11⁻¹, C A^k, one block row's
    /// regressors and the right sides.
    tz_r: Vec<f64>,
    proj: Vec<f64>,
    tz_pr: Vec<f64>,
    tz_cak: Vec<f64>,
    tz_xi: Vec<f64>,
    tz_rhs: Vec<f64>,
}

impl PoMoespWorkspace {
    /// Room for every buffer at these sizes (n up to `n_max`), fallbacks included, so
    /// that no identification at them allocates.
    fn reserve(&mut self, (m, l, i, n_max): (usize, usize, usize, usize)) {
        if self.reserved == (m, l, i, n_max) {
            return;
        }
        self.reserved = (m, l, i, n_max);
        let (d, li, mi, n) = (2 * (m + l) * i, l * i, m * i, n_max);
        let q = (n + n * m + l * m).max(l + n);
        let grow = |v: &mut Vec<f64>, len: usize| v.reserve(len.saturating_sub(v.len()));
        self.order.reserve(d);
        grow(&mut self.l, d * d);
        grow(&mut self.n_mat, li * li);
        grow(&mut self.eig_w, li);
        grow(&mut self.eig_v, li * li);
        grow(&mut self.eig_full, li * li);
        for v in [&mut self.a, &mut self.ata, &mut self.atb] {
            grow(v, n * n);
        }
        grow(&mut self.cat, l * n);
        grow(&mut self.cat_next, l * n);
        grow(&mut self.xi, n * n * m);
        grow(&mut self.xi_next, n * n * m);
        grow(&mut self.cxi, l * n * m);
        grow(&mut self.phi, q);
        grow(&mut self.normal, q * q);
        grow(&mut self.factor, q.max(n) * q.max(n));
        grow(&mut self.rhs, q);
        grow(&mut self.equil, q);
        grow(&mut self.sample, m + l);
        grow(&mut self.tz_r, li * mi);
        grow(&mut self.proj, li * li);
        grow(&mut self.tz_pr, li * mi);
        grow(&mut self.tz_cak, l * n * i);
        grow(&mut self.tz_xi, li * q);
        grow(&mut self.tz_rhs, q * m);
    }
}

fn sized(v: &mut Vec<f64>, len: usize) {
    v.clear();
    v.resize(len, 0.0);
}

/// Identify by PO-MOESP from `g` (d × d column-major, G = H Hᵀ of the window starting at
/// sample `start` of `data`, channel-scaled by `scale`), writing the model (mapped back
/// through `scale`) and the report.
///
/// # Errors
/// [`IdentError::NotExciting`] when the future inputs' rows of H are dependent,
/// [`IdentError::OrderTooHigh`] when L32 has fewer than n singular values above the
/// rank tolerance or n > l(i − 1), [`IdentError::Singular`] when the (x₀, B, D) fit is.
#[allow(clippy::too_many_arguments)]
pub(crate) fn identify_from_gram<S: Samples + ?Sized>(
    ws: &mut PoMoespWorkspace,
    g: &[f64],
    data: &S,
    start: usize,
    window_len: usize,
    scale: &[f64],
    (m, l, i): (usize, usize, usize),
    order: Order,
    rank_tolerance: f64,
    model: &mut StateSpace,
    report: &mut IdentReport,
) -> Result<(), IdentError> {
    let p = (m + l) * i;
    let d = 2 * p;
    let (mi, li) = (m * i, l * i);
    debug_assert_eq!(g.len(), d * d);
    let n_max = match order {
        Order::Fixed(n) => n,
        Order::Auto { max } => max,
    };
    ws.reserve((m, l, i, n_max));
    // 1. The regrouped G and its semidefinite Cholesky factor.
    ws.order.clear();
    ws.order
        .extend((i..2 * i).flat_map(|b| (0..m).map(move |c| (m + l) * b + c)));
    ws.order.extend(0..p);
    ws.order
        .extend((i..2 * i).flat_map(|b| (0..l).map(move |o| (m + l) * b + m + o)));
    sized(&mut ws.l, d * d);
    for (c, &oc) in ws.order.iter().enumerate() {
        for (r, &or) in ws.order.iter().enumerate() {
            ws.l[c * d + r] = g[oc * d + or];
        }
    }
    let max_diag = (0..d).map(|k| ws.l[k * d + k]).fold(0.0f64, f64::max);
    if !(max_diag > 0.0 && max_diag.is_finite()) {
        return Err(IdentError::NotExciting {
            input_rank: 0,
            need: 2 * mi,
        });
    }
    let tol = PIVOT_TOLERANCE * max_diag;
    let rank = semidefinite_cholesky(&mut ws.l, d, tol);
    // The future inputs must be independent (the past ones are among the instruments:
    // a dependent past input only removes an instrument).
    let input_rank = (0..mi).filter(|&k| ws.l[k * d + k] > 0.0).count();
    if input_rank < mi {
        return Err(IdentError::NotExciting {
            input_rank,
            need: 2 * mi,
        });
    }
    report.rank = rank;
    // 2. N = L32 L32ᵀ (rows mi + p.. of L, columns mi..mi + p) and its eigenpairs.
    sized(&mut ws.n_mat, li * li);
    l32_gram(ws, (mi, p, li));
    if n_max + l > li {
        return Err(IdentError::OrderTooHigh {
            requested: n_max,
            supported: li.saturating_sub(l),
            rank,
        });
    }
    let vectors = (n_max + 1).min(li);
    sized(&mut ws.eig_w, li);
    sized(&mut ws.eig_v, li * vectors);
    if ws.eig_size != (li, vectors) {
        ws.eig = Some(EigenScratch::new(li, vectors));
        ws.eig_size = (li, vectors);
    }
    // Invariant: set just above.
    let scratch = ws.eig.as_mut().expect("the eigen scratch is sized");
    let ok = symmetric_eigen_top(
        &mut ws.n_mat,
        li,
        vectors,
        ORTHOGONAL_CLUSTER,
        &mut ws.eig_w,
        &mut ws.eig_v,
        scratch,
    );
    if !ok {
        // The QL iteration did not converge (or N is not finite): cyclic Jacobi on N
        // again (rare).
        l32_gram(ws, (mi, p, li));
        sized(&mut ws.eig_full, li * li);
        symmetric_eigen(&mut ws.n_mat, li, &mut ws.eig_full, &mut ws.eig_w);
        ws.eig_v.copy_from_slice(&ws.eig_full[..li * vectors]);
    }
    report.singular_values.clear();
    report
        .singular_values
        .extend(ws.eig_w.iter().map(|w| w.max(0.0).sqrt()));
    report.intersection_singular_values.clear();
    let s = &report.singular_values;
    let s1 = s[0];
    let significant = s.iter().filter(|&&v| v > rank_tolerance * s1).count();
    let n = match order {
        Order::Fixed(n) => {
            report.order_criterion = OrderCriterion::Given;
            n
        }
        Order::Auto { max } => {
            report.order_gaps.clear();
            report
                .order_gaps
                .extend((1..=max).map(|k| s[k - 1] / s[k].max(f64::MIN_POSITIVE)));
            report.order_criterion = OrderCriterion::LargestGap;
            (1..=max)
                .max_by(|&a, &b| report.order_gaps[a - 1].total_cmp(&report.order_gaps[b - 1]))
                .unwrap_or(1)
        }
    };
    if n == 0 || significant < n || s1.is_nan() || s1 <= 0.0 {
        return Err(IdentError::OrderTooHigh {
            requested: n,
            supported: significant.min(li.saturating_sub(l)),
            rank,
        });
    }
    report.n_states = n;
    report.r = 2 * mi + n;
    report.consistency = if n < li { s[n] / s1 } else { 0.0 };
    report.order_gap = if n < li {
        s[n - 1] / s[n].max(f64::MIN_POSITIVE)
    } else {
        f64::INFINITY
    };
    // 3. A from Γ's shift: (Γ_upᵀ Γ_up) A = Γ_upᵀ Γ_down, Γ = eig_v[:, 0..n] (li × n).
    let gamma = &ws.eig_v;
    sized(&mut ws.ata, n * n);
    sized(&mut ws.atb, n * n);
    for a in 0..n {
        for b in 0..n {
            let (mut up, mut cross) = (0.0, 0.0);
            for r in 0..li - l {
                up += gamma[a * li + r] * gamma[b * li + r];
                cross += gamma[a * li + r] * gamma[b * li + r + l];
            }
            ws.ata[b * n + a] = up;
            ws.atb[b * n + a] = cross;
        }
    }
    if !cholesky_solve_into(&ws.ata, n, &mut ws.atb, n, &mut ws.factor) {
        return Err(IdentError::Singular {
            condition: f64::INFINITY,
        });
    }
    sized(&mut ws.a, n * n);
    ws.a.copy_from_slice(&ws.atb);
    // 4. (x₀, B, D) by least squares on the window's samples (scaled).
    // Where that fit is singular — an A estimated unstable, from a window that mixes two
    // systems or a mode at the noise level, makes the regressors grow like its power
    // over T samples — B and D come from the factor L instead (MOESP's formula).
    if fit_b_d(ws, data, start, window_len, scale, (m, l, n, li), report).is_err() {
        fit_b_d_from_l(ws, (m, l, n, i), report)?;
    }
    let (a, gamma, rhs) = (&ws.a, &ws.eig_v, &ws.rhs);
    // θ = [x₀ (n), vec B (column-major, n·m), vec D (column-major, l·m)].
    let x = |row: usize, col: usize| -> f64 {
        match (row < n, col < n) {
            (true, true) => a[col * n + row],
            (true, false) => rhs[n + (col - n) * n + row],
            (false, true) => gamma[col * li + (row - n)],
            (false, false) => rhs[n + n * m + (col - n) * l + (row - n)],
        }
    };
    write_model(x, (m, l, n), scale, model);
    Ok(())
}

/// N = L32 L32ᵀ into `ws.n_mat` (li × li) from the factor in `ws.l`: L32 is rows
/// mi + p.. and columns mi..mi + p of L (d = 2p).
fn l32_gram(ws: &mut PoMoespWorkspace, (mi, p, li): (usize, usize, usize)) {
    let d = 2 * p;
    for c in 0..li {
        for r in c..li {
            let (rr, cc) = (mi + p + r, mi + p + c);
            let s: f64 = (mi..mi + p)
                .map(|k| ws.l[k * d + rr] * ws.l[k * d + cc])
                .sum();
            ws.n_mat[c * li + r] = s;
            ws.n_mat[r * li + c] = s;
        }
    }
}

/// The (x₀, B, D) least squares of the module doc into `ws.rhs` (θ), from A in `ws.a`
/// and C = Γ[0 : l] in `ws.eig_v`.
fn fit_b_d<S: Samples + ?Sized>(
    ws: &mut PoMoespWorkspace,
    data: &S,
    start: usize,
    window_len: usize,
    scale: &[f64],
    (m, l, n, li): (usize, usize, usize, usize),
    report: &mut IdentReport,
) -> Result<(), IdentError> {
    let q = n + n * m + l * m;
    let nm = n * m;
    sized(&mut ws.cat, l * n);
    sized(&mut ws.cat_next, l * n);
    sized(&mut ws.xi, n * nm);
    sized(&mut ws.xi_next, n * nm);
    sized(&mut ws.cxi, l * nm);
    sized(&mut ws.phi, q);
    sized(&mut ws.normal, q * q);
    sized(&mut ws.rhs, q);
    sized(&mut ws.sample, m + l);
    // C A⁰ = C.
    for col in 0..n {
        for o in 0..l {
            ws.cat[col * l + o] = ws.eig_v[col * li + o];
        }
    }
    for t in 0..window_len {
        for ((dst, v), s) in ws.sample.iter_mut().zip(data.sample(start + t)).zip(scale) {
            *dst = v / s;
        }
        // C Ξ(t).
        for col in 0..nm {
            for o in 0..l {
                ws.cxi[col * l + o] = (0..n)
                    .map(|k| ws.eig_v[k * li + o] * ws.xi[col * n + k])
                    .sum();
            }
        }
        for o in 0..l {
            ws.phi[..n]
                .iter_mut()
                .enumerate()
                .for_each(|(k, f)| *f = ws.cat[k * l + o]);
            for col in 0..nm {
                ws.phi[n + col] = ws.cxi[col * l + o];
            }
            ws.phi[n + nm..].fill(0.0);
            for c in 0..m {
                ws.phi[n + nm + c * l + o] = ws.sample[c];
            }
            let y = ws.sample[m + o];
            for c in 0..q {
                let fc = ws.phi[c];
                if fc == 0.0 {
                    continue;
                }
                ws.rhs[c] += fc * y;
                let column = &mut ws.normal[c * q..c * q + q];
                for (nr, fr) in column[..=c].iter_mut().zip(&ws.phi[..=c]) {
                    *nr += fr * fc;
                }
            }
        }
        // Ξ(t + 1) = A Ξ(t) + E(t), E(t)[a, b n + a] = u_b(t); C A^(t+1) = (C Aᵗ) A.
        for col in 0..nm {
            for r in 0..n {
                ws.xi_next[col * n + r] =
                    (0..n).map(|k| ws.a[k * n + r] * ws.xi[col * n + k]).sum();
            }
        }
        for b in 0..m {
            for a in 0..n {
                ws.xi_next[(b * n + a) * n + a] += ws.sample[b];
            }
        }
        std::mem::swap(&mut ws.xi, &mut ws.xi_next);
        for col in 0..n {
            for o in 0..l {
                ws.cat_next[col * l + o] =
                    (0..n).map(|k| ws.cat[k * l + o] * ws.a[col * n + k]).sum();
            }
        }
        std::mem::swap(&mut ws.cat, &mut ws.cat_next);
    }
    // Symmetrise, equilibrate and solve.
    for c in 0..q {
        for r in 0..c {
            ws.normal[r * q + c] = ws.normal[c * q + r];
        }
    }
    sized(&mut ws.equil, q);
    for k in 0..q {
        let dk = ws.normal[k * q + k];
        ws.equil[k] = if dk > 0.0 { 1.0 / dk.sqrt() } else { 1.0 };
    }
    for c in 0..q {
        for r in 0..q {
            ws.normal[c * q + r] *= ws.equil[r] * ws.equil[c];
        }
        ws.rhs[c] *= ws.equil[c];
    }
    solve_normal(&ws.normal, q, &mut ws.rhs, 1, &mut ws.factor, report)?;
    for (x, e) in ws.rhs.iter_mut().zip(&ws.equil) {
        *x *= e;
    }
    Ok(())
}

/// B and D from the factor L (Verhaegen's MOESP formula) into `ws.rhs` (θ as
/// [`fit_b_d`] lays it out, x₀ = 0): with U_f = L11 Q1 and Y_f = Γ X + T_u U_f, the
/// projection P⊥ = I − Γ Γᵀ off Γ gives P⊥ L31 L11⁻¹ = P⊥ T_u, T_u the block Toeplitz of
/// D, C B, C A B, … — linear in (D, B): for each block column c,
/// P⊥[:, c] D + Σ_(r>c) P⊥[:, r] C A^(r−c−1) B = (P⊥ L31 L11⁻¹)[:, c], solved in least
/// squares over c (normal equations). No simulation: an unstable A only enters through
/// its first i − 1 powers.
fn fit_b_d_from_l(
    ws: &mut PoMoespWorkspace,
    (m, l, n, i): (usize, usize, usize, usize),
    report: &mut IdentReport,
) -> Result<(), IdentError> {
    let (mi, li, p) = (m * i, l * i, (m + l) * i);
    let d = 2 * p;
    let q = l + n;
    // R = L31 L11⁻¹ (li × mi), row by row: R L11 = L31, L11 lower triangular.
    sized(&mut ws.tz_r, li * mi);
    for r in 0..li {
        for c in (0..mi).rev() {
            let mut v = ws.l[c * d + mi + p + r];
            for k in c + 1..mi {
                v -= ws.tz_r[k * li + r] * ws.l[c * d + k];
            }
            ws.tz_r[c * li + r] = v / ws.l[c * d + c];
        }
    }
    // P⊥ (li × li) and P⊥ R.
    let gamma = &ws.eig_v;
    sized(&mut ws.proj, li * li);
    for c in 0..li {
        for r in 0..li {
            let g: f64 = (0..n).map(|k| gamma[k * li + r] * gamma[k * li + c]).sum();
            ws.proj[c * li + r] = f64::from(u8::from(r == c)) - g;
        }
    }
    sized(&mut ws.tz_pr, li * mi);
    for c in 0..mi {
        for r in 0..li {
            ws.tz_pr[c * li + r] = (0..li)
                .map(|k| ws.proj[k * li + r] * ws.tz_r[c * li + k])
                .sum();
        }
    }
    // C A^k, k = 0..i − 2 (l × n each, column-major, one after the other).
    sized(&mut ws.tz_cak, l * n * i.max(1));
    for col in 0..n {
        for o in 0..l {
            ws.tz_cak[col * l + o] = gamma[col * li + o];
        }
    }
    for k in 1..i.saturating_sub(1) {
        let (before, after) = ws.tz_cak.split_at_mut(k * l * n);
        let prev = &before[(k - 1) * l * n..];
        for col in 0..n {
            for o in 0..l {
                after[col * l + o] = (0..n).map(|t| prev[t * l + o] * ws.a[col * n + t]).sum();
            }
        }
    }
    // Normal equations over the block columns: Ξ_c = [P⊥[:, c], Σ_(r>c) P⊥[:, r] C A^(r−c−1)].
    sized(&mut ws.tz_xi, li * q);
    sized(&mut ws.normal, q * q);
    sized(&mut ws.tz_rhs, q * m);
    for c in 0..i {
        ws.tz_xi.fill(0.0);
        for o in 0..l {
            for row in 0..li {
                ws.tz_xi[o * li + row] = ws.proj[(c * l + o) * li + row];
            }
        }
        for r in c + 1..i {
            let cak = &ws.tz_cak[(r - c - 1) * l * n..(r - c) * l * n];
            for col in 0..n {
                for row in 0..li {
                    let v: f64 = (0..l)
                        .map(|o| ws.proj[(r * l + o) * li + row] * cak[col * l + o])
                        .sum();
                    ws.tz_xi[(l + col) * li + row] += v;
                }
            }
        }
        for a in 0..q {
            for b in 0..=a {
                let v: f64 = (0..li)
                    .map(|row| ws.tz_xi[a * li + row] * ws.tz_xi[b * li + row])
                    .sum();
                ws.normal[a * q + b] += v;
            }
            for u in 0..m {
                let v: f64 = (0..li)
                    .map(|row| ws.tz_xi[a * li + row] * ws.tz_pr[(c * m + u) * li + row])
                    .sum();
                ws.tz_rhs[u * q + a] += v;
            }
        }
    }
    // The sums sit in the upper triangle (column a, rows b ≤ a): mirror them.
    for c in 0..q {
        for r in 0..c {
            ws.normal[r * q + c] = ws.normal[c * q + r];
        }
    }
    solve_normal(&ws.normal, q, &mut ws.tz_rhs, m, &mut ws.factor, report)?;
    // θ = [x₀ = 0, vec B, vec D].
    sized(&mut ws.rhs, n + n * m + l * m);
    for u in 0..m {
        for a in 0..n {
            ws.rhs[n + u * n + a] = ws.tz_rhs[u * q + l + a];
        }
        for o in 0..l {
            ws.rhs[n + n * m + u * l + o] = ws.tz_rhs[u * q + o];
        }
    }
    Ok(())
}

/// In place, lower triangle of the symmetric positive semidefinite `a` (d × d,
/// column-major): L with L Lᵀ = A, a pivot at most `tol` zeroing its column. Returns the
/// count of positive pivots (the rank).
fn semidefinite_cholesky(a: &mut [f64], d: usize, tol: f64) -> usize {
    let mut rank = 0;
    for k in 0..d {
        // Column k: a[k.., k] −= L[k.., 0..k] L[k, 0..k]ᵀ (left-looking).
        for j in 0..k {
            let lkj = a[j * d + k];
            if lkj == 0.0 {
                continue;
            }
            let (done, rest) = a.split_at_mut(k * d);
            let src = &done[j * d + k..j * d + d];
            for (dst, s) in rest[k..d].iter_mut().zip(src) {
                *dst -= s * lkj;
            }
        }
        let pivot = a[k * d + k];
        if pivot > tol {
            let root = pivot.sqrt();
            let inv = 1.0 / root;
            a[k * d + k] = root;
            for v in &mut a[k * d + k + 1..k * d + d] {
                *v *= inv;
            }
            rank += 1;
        } else {
            a[k * d + k..k * d + d].fill(0.0);
        }
        // The strict upper triangle is not referenced; keep it zero for the readers.
        a[k * d..k * d + k].fill(0.0);
    }
    rank
}

/// Solve the normal equations `a` X = `b` (q × q, k right sides; [`cholesky_solve_into`]) of
/// a least-squares fit, its condition in the report: the spread of the Cholesky
/// factor's diagonal, a lower estimate of the regressors' condition (the normal
/// matrix's is its square).
///
/// # Errors
/// [`IdentError::Singular`] where a pivot is not positive or the condition leaves fewer
/// than ~2 digits.
fn solve_normal(
    a: &[f64],
    q: usize,
    b: &mut [f64],
    k: usize,
    l: &mut Vec<f64>,
    report: &mut IdentReport,
) -> Result<(), IdentError> {
    let solved = cholesky_solve_into(a, q, b, k, l);
    let (mut pmin, mut pmax) = (f64::INFINITY, 0.0f64);
    for c in 0..q {
        let v = l[c * q + c];
        pmin = pmin.min(v);
        pmax = pmax.max(v);
    }
    report.ls_condition = if solved { pmax / pmin } else { f64::INFINITY };
    if !solved || report.ls_condition.powi(2) * (q as f64) * f64::EPSILON > 1e-2 {
        return Err(IdentError::Singular {
            condition: report.ls_condition,
        });
    }
    Ok(())
}

/// Solve A X = B for the symmetric positive definite `a` (n × n, column-major) and `b`
/// (n × k, column-major; replaced by X) by the kernels' Cholesky, its factor into `l`.
/// False when a pivot is not positive.
fn cholesky_solve_into(a: &[f64], n: usize, b: &mut [f64], k: usize, l: &mut Vec<f64>) -> bool {
    sized(l, n * n);
    if !cholesky(l, a, n) {
        return false;
    }
    for x in b[..n * k].chunks_exact_mut(n) {
        cholesky_solve(l, x, n);
    }
    true
}
