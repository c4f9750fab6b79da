//! Step 5 of commissioning: the window trade-off. For each candidate j, the healthy
//! windows of the identification part are identified as the service would, and the
//! spread of each direction's linearised least-squares δ̂ over them gives the smallest
//! gain change one window resolves ([`WindowOption`]); [`choose`] picks j by the rule of
//! the module doc ([`WindowChoice`]).

use nalgebra::DMatrix;

use super::faults::{Isolability, ProposedFault, direction_gradient};
use super::order::Nominal;
use super::{COLUMN_CANDIDATES, CommissionError, CommissionSettings, MARKOV};
use crate::IdentSettings;
use crate::config::ACCUMULATION_COUNTS;
use crate::numeric::ident::{IdentPath, Method, Order, SlidingIdentifier};
use crate::numeric::model::{Markov, MarkovScratch};
use crate::numeric::window::Samples;
use crate::offline::data::IoData;
use crate::offline::training::calibrate::record_calibration_samples;

/// One window size tried.
#[derive(Debug, Clone, serde::Serialize)]
pub struct WindowOption {
    /// j.
    pub columns: usize,
    /// T = j + 2i − 1: the delay before δ can be estimated from post-fault data alone.
    pub window_samples: usize,
    /// Healthy windows identified.
    pub windows: usize,
    /// RMS over windows of ‖ĥ − h‖ (h_1..h_K, Frobenius).
    pub residue_rms: f64,
    /// Per proposed direction (in the order of [`propose_faults`]): 3 × the RMS over the
    /// windows of the linearised least-squares δ̂ along it, ⟨ĥ − h, g⟩ / ‖g‖² with
    /// g = ∂h/∂δ — the smallest gain change along that direction one window shows. The
    /// model-based fit minimises Σ‖ĥ − h(δ)‖² along each direction, so this is its spread
    /// on healthy windows to first order; it is at most 3·residue_rms/‖g‖ (Cauchy–Schwarz)
    /// and much less for a direction whose rows or columns are quieter than the rest.
    pub resolvable: Vec<f64>,
    /// `told_apart[d][e]`, d ≠ e: the smallest gain change along d one window tells from
    /// a change along e, 3 × the RMS of ⟨ĥ − h, g⊥⟩ / ‖g⊥‖² with g⊥ = g_d − (⟨g_d, g_e⟩ /
    /// ‖g_e‖²) g_e, the part of a fault along d that a fit along e leaves in the residual
    /// (so the isolation margin has something to weigh); ∞ (null in JSON) where g⊥ = 0,
    /// NaN (null) on the diagonal. In a one-input plant an actuator gain is the sum of the
    /// sensor gains, so `sensor_y2` is told from `actuator_u1` only as well as `sensor_y1`
    /// is resolved.
    pub told_apart: Vec<Vec<f64>>,
    /// Mean wall-clock seconds one window took to identify on the tracked path here (the
    /// service's per-sample cost per plant on this machine; informational, not a
    /// benchmark).
    pub seconds_per_window: f64,
    /// Mean wall-clock seconds of the windows among them that the batch path identified
    /// (the first, the refreshes, any fallback): what `train`'s SBT, threshold and
    /// isolation windows cost each.
    pub seconds_per_batch_window: f64,
    /// The largest of `resolvable` among the directions this window resolves inside the δ
    /// range (the smallest of them when it resolves none): the smallest gain change it
    /// resolves along every direction it can monitor.
    pub resolvable_delta: f64,
    /// What the evidence of c consecutive windows resolves, for each c of
    /// [`ACCUMULATION_COUNTS`] the record has windows for (c = 1 repeats `resolvable` and
    /// `told_apart`).
    pub accumulated: Vec<AccumulatedFigures>,
}

/// [`WindowOption::resolvable`] and [`WindowOption::told_apart`] for the mean δ̂ of c
/// consecutive windows (what an alarm's accumulated δ̂ and summed ssr weigh): 3 × the RMS
/// over the record's positions of that mean. Measured on the record, so whatever of the
/// spread is a slow drift or the model's bias stays in it, where independent noise would
/// fall with the samples the windows span.
#[derive(Debug, Clone, serde::Serialize)]
pub struct AccumulatedFigures {
    /// c.
    pub windows: usize,
    /// Samples the c windows span: T + c − 1.
    pub samples: usize,
    /// Positions of c consecutive windows the record had: the RMS is over these, and
    /// they overlap, so the record holds only about (positions + samples) / samples
    /// independent ones — a figure from a short record is itself uncertain.
    pub positions: usize,
    /// Per direction, as [`WindowOption::resolvable`].
    pub resolvable: Vec<f64>,
    /// As [`WindowOption::told_apart`].
    pub told_apart: Vec<Vec<f64>>,
}

/// How the window j was chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum WindowChoice {
    /// The smallest j that resolves `target_delta` along every direction some window
    /// resolves inside the δ range.
    Target,
    /// None does: the best-resolving j whose T still lets the record calibrate on its
    /// own windows ([`record_calibration_samples`]).
    RecordCalibration,
    /// None does, and no j lets the record calibrate: the best-resolving j.
    Best,
    /// Given (`--window-columns`).
    Fixed,
}

/// The probes the healthy windows are projected on: each direction's g, then for each
/// ordered pair (d, e), d ≠ e, the part of g_d that a fit along e cannot take up,
/// g_d − (⟨g_d, g_e⟩/‖g_e‖²) g_e.
struct Probes {
    /// p, the number of directions.
    p: usize,
    /// g, then g⊥ per ordered pair, each h_1..h_K.
    g: Vec<Vec<DMatrix<f64>>>,
    /// ‖g‖² of each.
    g2: Vec<f64>,
    /// Whether each is (numerically) zero: the two directions change h alike.
    flat: Vec<bool>,
}

impl Probes {
    fn new(gradients: &[Vec<DMatrix<f64>>]) -> Self {
        let p = gradients.len();
        let mut g: Vec<Vec<DMatrix<f64>>> = gradients.to_vec();
        for d in 0..p {
            for e in (0..p).filter(|&e| e != d) {
                let c = inner(&gradients[d], &gradients[e]) / inner(&gradients[e], &gradients[e]);
                g.push(
                    gradients[d]
                        .iter()
                        .zip(&gradients[e])
                        .map(|(gd, ge)| gd - ge * c)
                        .collect(),
                );
            }
        }
        let g2: Vec<f64> = g.iter().map(|g| inner(g, g)).collect();
        let flat = (0..g.len())
            .map(|q| {
                let d = if q < p { q } else { (q - p) / (p - 1) };
                let tiny = 1e-20 * inner(&gradients[d], &gradients[d]);
                g2[q].is_nan() || g2[q] <= tiny
            })
            .collect();
        Self { p, g, g2, flat }
    }

    /// `told_apart[d][e]` from the per-probe figures (NaN on the diagonal).
    fn told_apart(&self, figure: &dyn Fn(usize) -> f64) -> Vec<Vec<f64>> {
        let p = self.p;
        (0..p)
            .map(|d| {
                (0..p)
                    .map(|e| match e.cmp(&d) {
                        std::cmp::Ordering::Equal => f64::NAN,
                        std::cmp::Ordering::Less => figure(p + d * (p - 1) + e),
                        std::cmp::Ordering::Greater => figure(p + d * (p - 1) + e - 1),
                    })
                    .collect()
            })
            .collect()
    }
}

/// Healthy windows of the identification part (samples `0..len`) for each candidate j
/// the record and the block rows allow.
///
/// # Errors
/// The identification's error for settings it refuses.
pub(super) fn options(
    data: &IoData,
    len: usize,
    nominal: &Nominal,
    (n, method): (usize, Method),
    proposed: &[ProposedFault],
) -> Result<Vec<WindowOption>, CommissionError> {
    let gradients: Vec<Vec<DMatrix<f64>>> = proposed
        .iter()
        .map(|f| direction_gradient(&nominal.model, f))
        .collect();
    let probes = Probes::new(&gradients);
    let mut out = Vec::new();
    for &j in &COLUMN_CANDIDATES {
        let mut settings = IdentSettings::new(
            data.n_inputs(),
            data.n_outputs(),
            nominal.block_rows,
            j,
            Order::Fixed(n),
        );
        settings.path = IdentPath::Tracked;
        settings.method = method;
        // At least two disjoint windows, so the spread is not one window's bias.
        if settings.validate().is_err() || 2 * settings.window_len() > len {
            continue;
        }
        out.extend(measure(data, len, nominal, settings, &probes)?);
    }
    Ok(out)
}

/// One candidate window: every healthy window of samples `0..len` identified on the
/// tracked path and projected on the probes; `None` when no window was identified.
fn measure(
    data: &IoData,
    len: usize,
    nominal: &Nominal,
    settings: IdentSettings,
    probes: &Probes,
) -> Result<Option<WindowOption>, CommissionError> {
    let (m, l) = (data.n_inputs(), data.n_outputs());
    let (j, big_t) = (settings.columns, settings.window_len());
    let h0 = nominal.model.markov(MARKOV);
    let mut sliding = SlidingIdentifier::new(settings)?;
    let mut identifying = std::time::Duration::ZERO;
    let (mut batch_time, mut batch_count) = (std::time::Duration::ZERO, 0u32);
    let mut markov = Markov::new(l, m, MARKOV);
    let mut scratch = MarkovScratch::default();
    let (mut sum, mut count) = (0.0, 0usize);
    let mut along = vec![0.0; probes.g.len()];
    let mut dots = vec![0.0; probes.g.len()];
    // The last max(c) windows' δ̂ per probe (a ring), and per count c the sum of squares
    // of the c-window means and how many positions had c windows.
    let longest = ACCUMULATION_COUNTS.iter().copied().max().unwrap_or(1);
    let mut ring = vec![vec![0.0; probes.g.len()]; longest];
    let mut means = vec![(vec![0.0; probes.g.len()], 0usize); ACCUMULATION_COUNTS.len()];
    for t in 0..len {
        let sample = data.sample(t);
        sliding.push(&sample[..m], &sample[m..])?;
        if !sliding.is_full() {
            continue;
        }
        let started = std::time::Instant::now();
        let identified = sliding.identify();
        let took = started.elapsed();
        identifying += took;
        if identified
            .as_ref()
            .is_ok_and(|id| id.report.path == IdentPath::Batch)
        {
            batch_time += took;
            batch_count += 1;
        }
        if let Ok(id) = identified {
            id.model.markov_into(&mut markov, &mut scratch);
            dots.fill(0.0);
            for k in 1..=MARKOV {
                let r = &markov.h[k] - &h0.h[k];
                sum += r.norm_squared();
                for (dot, g) in dots.iter_mut().zip(&probes.g) {
                    *dot += r.dot(&g[k - 1]);
                }
            }
            let slot = &mut ring[count % longest];
            for (((acc, dot), g2), v) in along.iter_mut().zip(&dots).zip(&probes.g2).zip(slot) {
                *v = dot / g2;
                *acc += v.powi(2);
            }
            count += 1;
            for (&c, (sums, positions)) in ACCUMULATION_COUNTS.iter().zip(&mut means) {
                if count < c {
                    continue;
                }
                for (q, acc) in sums.iter_mut().enumerate() {
                    let mean = (count - c..count)
                        .map(|w| ring[w % longest][q])
                        .sum::<f64>();
                    *acc += (mean / c as f64).powi(2);
                }
                *positions += 1;
            }
        }
    }
    if count == 0 {
        return Ok(None);
    }
    let spread = |sums: &[f64], positions: usize, q: usize| {
        if probes.flat[q] {
            f64::INFINITY
        } else {
            3.0 * (sums[q] / positions as f64).sqrt()
        }
    };
    let figure = |q: usize| spread(&along, count, q);
    let accumulated = ACCUMULATION_COUNTS
        .iter()
        .zip(&means)
        .filter(|(_, (_, positions))| *positions > 0)
        .map(|(&c, (sums, positions))| {
            let figure = |q: usize| spread(sums, *positions, q);
            AccumulatedFigures {
                windows: c,
                samples: big_t + c - 1,
                positions: *positions,
                resolvable: (0..probes.p).map(figure).collect(),
                told_apart: probes.told_apart(&figure),
            }
        })
        .collect();
    Ok(Some(WindowOption {
        columns: j,
        window_samples: big_t,
        windows: count,
        residue_rms: (sum / count as f64).sqrt(),
        resolvable: (0..probes.p).map(figure).collect(),
        told_apart: probes.told_apart(&figure),
        seconds_per_window: identifying.as_secs_f64() / count as f64,
        seconds_per_batch_window: batch_time.as_secs_f64() / f64::from(batch_count),
        resolvable_delta: f64::NAN,
        accumulated,
    }))
}

/// Σ_k ⟨a_k, b_k⟩.
fn inner(a: &[DMatrix<f64>], b: &[DMatrix<f64>]) -> f64 {
    a.iter().zip(b).map(|(a, b)| a.dot(b)).sum()
}

/// The directions some window resolves inside the δ range (|δ| ≤ `widest`); fills each
/// window's [`WindowOption::resolvable_delta`]: the worst figure among the directions it
/// resolves there (the most resolvable one's when none).
fn monitorable(windows: &mut [WindowOption], widest: f64) -> Vec<usize> {
    let p = windows.first().map_or(0, |w| w.resolvable.len());
    let monitorable = (0..p)
        .filter(|&d| windows.iter().any(|w| w.resolvable[d] <= widest))
        .collect();
    for w in windows.iter_mut() {
        let inside = w.resolvable.iter().copied().filter(|&r| r <= widest);
        w.resolvable_delta = inside
            .reduce(f64::max)
            .unwrap_or_else(|| w.resolvable.iter().copied().fold(f64::INFINITY, f64::min));
    }
    monitorable
}

/// Fills each window's [`WindowOption::resolvable_delta`] and picks one: the index in
/// `windows` and why.
///
/// # Errors
/// [`CommissionError::Settings`] for a `columns` the record does not allow,
/// [`CommissionError::TooShort`] when no window could be measured.
pub(super) fn choose(
    windows: &mut [WindowOption],
    s: &CommissionSettings,
    total: usize,
    ident_len: usize,
    n: usize,
    block_rows: usize,
) -> Result<(usize, WindowChoice), CommissionError> {
    let widest = s.delta_range.0.abs().max(s.delta_range.1);
    let monitorable = monitorable(windows, widest);
    let windows = &*windows;
    let resolved = |w: &WindowOption| w.resolvable.iter().filter(|&&r| r <= widest).count();
    // Most directions inside the range, then the smallest worst figure.
    let best_of = |pick: &dyn Fn(&WindowOption) -> bool| {
        (0..windows.len())
            .filter(|&i| pick(&windows[i]))
            .min_by(|&a, &b| {
                let (a, b) = (&windows[a], &windows[b]);
                resolved(b)
                    .cmp(&resolved(a))
                    .then(a.resolvable_delta.total_cmp(&b.resolvable_delta))
            })
    };
    let chosen = match s.columns {
        Some(j) => Some((
            windows.iter().position(|w| w.columns == j).ok_or_else(|| {
                CommissionError::Settings(format!(
                    "--window-columns {j}: the record allows j in {:?} at i = {block_rows}",
                    windows.iter().map(|w| w.columns).collect::<Vec<_>>()
                ))
            })?,
            WindowChoice::Fixed,
        )),
        // The smallest j that resolves the target along every monitorable direction;
        // else the best window short enough for the record to calibrate on its own
        // windows (a simulated calibration misjudges a real plant's false-alarm rate);
        // else the best.
        None => windows
            .iter()
            .position(|w| {
                !monitorable.is_empty()
                    && monitorable
                        .iter()
                        .all(|&d| w.resolvable[d] <= s.target_delta)
            })
            .map(|i| (i, WindowChoice::Target))
            .or_else(|| {
                best_of(&|w| {
                    resolved(w) > 0 && total >= record_calibration_samples(w.window_samples)
                })
                .map(|i| (i, WindowChoice::RecordCalibration))
            })
            .or_else(|| best_of(&|_| true).map(|i| (i, WindowChoice::Best))),
    };
    chosen.ok_or_else(|| {
        // The smallest candidate j the identification accepts (j ≥ 2mi + n + 1),
        // and two windows of it.
        let m = s.n_inputs;
        let j = COLUMN_CANDIDATES
            .iter()
            .copied()
            .find(|&j| j > 2 * m * block_rows + n)
            .unwrap_or(2 * m * block_rows + n + 1);
        CommissionError::TooShort {
            got: ident_len,
            need: 2 * (j + 2 * block_rows - 1),
            why: format!(
                "identification samples for two windows of j = {j} columns at n = {n}, \
                 i = {block_rows}"
            ),
        }
    })
}

/// The directions the chosen window keeps, and what it says of them.
#[derive(Debug, Clone)]
pub(super) struct Kept {
    /// The kept directions.
    pub faults: Vec<ProposedFault>,
    /// Left out, with the smallest gain change the window resolves along each.
    pub dropped: Vec<(String, f64)>,
    /// Per kept direction, the kept one it is hardest to tell from.
    pub isolation: Vec<Option<Isolability>>,
}

/// A direction the chosen window does not resolve inside the δ range (|δ| ≤ `widest`)
/// cannot be monitored: it is left out (and reported).
///
/// # Errors
/// [`CommissionError::NotMonitorable`] when none is left.
pub(super) fn keep(
    proposed: Vec<ProposedFault>,
    chosen: &WindowOption,
    widest: f64,
) -> Result<Kept, CommissionError> {
    let names: Vec<String> = proposed.iter().map(|f| f.name.clone()).collect();
    let (mut faults, mut dropped, mut kept) = (Vec::new(), Vec::new(), Vec::new());
    for (d, (f, &r)) in proposed.into_iter().zip(&chosen.resolvable).enumerate() {
        if r <= widest {
            faults.push(f);
            kept.push(d);
        } else {
            dropped.push((f.name, r));
        }
    }
    if faults.is_empty() {
        return Err(CommissionError::NotMonitorable {
            columns: chosen.columns,
            window_samples: chosen.window_samples,
            resolvable: chosen.resolvable_delta,
            range: widest,
        });
    }
    // Per kept direction, the kept direction it is hardest to tell from.
    let isolation = kept
        .iter()
        .map(|&d| {
            kept.iter()
                .filter(|&&e| e != d)
                .map(|&e| (names[e].clone(), chosen.told_apart[d][e]))
                .max_by(|a, b| a.1.total_cmp(&b.1))
                .map(|(told_from, at)| Isolability { told_from, at })
        })
        .collect();
    Ok(Kept {
        faults,
        dropped,
        isolation,
    })
}
