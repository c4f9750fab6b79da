//! The run cut into segments of constant truth, and the numbers of each: the true δ,
//! the mean estimates over the settled part, the detection delay, the settling sample
//! and the false alarms (the same definitions as the demo's table).

use std::collections::BTreeMap;

use crate::config::Config;
use crate::message::{Estimate, HealthState};
use crate::numeric::error::ModelError;
use crate::numeric::model::{Markov, StateSpace};

use super::run::Run;

/// A stretch of samples `[start, end)` over which the truth did not change.
#[derive(Debug, Clone, PartialEq)]
pub struct Segment {
    /// First sample.
    pub start: u64,
    /// One past the last sample.
    pub end: u64,
    /// δ per direction in force; `None` where the run does not say (no truth line yet).
    pub deltas: Option<BTreeMap<String, f64>>,
}

impl Segment {
    /// The segment's fault: the direction of largest |δ| with its δ, `(None, 0)` when
    /// every δ is 0, `None` when the truth is unknown.
    pub fn fault(&self) -> Option<(Option<&str>, f64)> {
        let deltas = self.deltas.as_ref()?;
        Some(
            deltas
                .iter()
                .filter(|(_, d)| **d != 0.0)
                .max_by(|a, b| a.1.abs().total_cmp(&b.1.abs()))
                .map_or((None, 0.0), |(n, d)| (Some(n.as_str()), *d)),
        )
    }

    /// The true δ (of [`Segment::fault`]).
    pub fn true_delta(&self) -> Option<f64> {
        self.fault().map(|(_, d)| d)
    }

    /// The model with every δ of the segment applied to `config`'s nominal model.
    ///
    /// # Errors
    /// [`TruthError`] for a direction the config does not have, or a δ the model
    /// cannot take.
    pub fn true_model(&self, config: &Config) -> Result<Option<StateSpace>, TruthError> {
        let Some(deltas) = &self.deltas else {
            return Ok(None);
        };
        let mut model = config.model().clone();
        for (name, &delta) in deltas.iter().filter(|(_, d)| **d != 0.0) {
            let spec = config.fault(name).ok_or_else(|| TruthError::Direction {
                k: self.start,
                name: name.clone(),
            })?;
            model = spec
                .direction
                .apply(&model, delta)
                .map_err(|e| TruthError::Model {
                    k: self.start,
                    source: e,
                })?;
        }
        Ok(Some(model))
    }

    /// h₀..h_K of [`Segment::true_model`].
    ///
    /// # Errors
    /// As [`Segment::true_model`].
    pub fn true_markov(&self, config: &Config, k_max: usize) -> Result<Option<Markov>, TruthError> {
        Ok(self.true_model(config)?.map(|m| m.markov(k_max)))
    }
}

/// Why the truth of a run does not fit the config.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TruthError {
    /// A truth line names a direction the config does not define.
    #[error("the truth from k={k} names fault direction '{name}', which the config does not have")]
    Direction {
        /// Start of the segment.
        k: u64,
        /// The name.
        name: String,
    },
    /// The faulty model cannot be built.
    #[error("the truth from k={k}: {source}")]
    Model {
        /// Start of the segment.
        k: u64,
        /// Why.
        source: ModelError,
    },
}

/// Cut the run at every change of the truth. Repeated truth lines with the same δ (a
/// plant's truth topic recorded every sample) do not cut; samples before the first
/// truth line form a segment of unknown truth.
pub fn segments(run: &Run) -> Vec<Segment> {
    let (Some(first), Some(last)) = (run.estimates.first(), run.estimates.last()) else {
        return Vec::new();
    };
    let (first, end) = (first.k, last.k.saturating_add(1));
    let mut out: Vec<Segment> = Vec::new();
    let mut current: Option<&BTreeMap<String, f64>> = None;
    let mut start = first;
    for t in &run.truth {
        let k = t.k.max(first);
        if k >= end {
            break;
        }
        if current == Some(&t.deltas) {
            continue;
        }
        if k > start {
            out.push(Segment {
                start,
                end: k,
                deltas: current.cloned(),
            });
        }
        start = k;
        current = Some(&t.deltas);
    }
    out.push(Segment {
        start,
        end,
        deltas: current.cloned(),
    });
    out
}

/// Mean and population standard deviation of some numbers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stats {
    /// Mean.
    pub mean: f64,
    /// √(mean (x − mean)²).
    pub sd: f64,
    /// How many numbers.
    pub count: usize,
}

impl Stats {
    /// The stats of `xs`, `None` when it is empty.
    pub fn of(xs: &[f64]) -> Option<Self> {
        if xs.is_empty() {
            return None;
        }
        let n = xs.len() as f64;
        let mean = xs.iter().sum::<f64>() / n;
        let sd = (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n).sqrt();
        Some(Self {
            mean,
            sd,
            count: xs.len(),
        })
    }
}

/// What the summary needs to know of the identification.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SummaryOptions {
    /// T, the samples of a window: a window holds post-change data only from T − 1
    /// samples after a change on.
    pub window_len: usize,
    /// |δ̂ − δ| that counts as settled.
    pub settle_tolerance: f64,
}

/// The numbers of one segment.
#[derive(Debug, Clone, PartialEq)]
pub struct SegmentSummary {
    /// The segment.
    pub segment: Segment,
    /// Whether the truth changed at its start (every segment but the first).
    pub after_change: bool,
    /// First sample of the settled part, `start + T − 1`: the first window that holds
    /// samples of this segment only (for the first segment, the first full window).
    pub settled_from: u64,
    /// δ̂ model-based over the settled part.
    pub delta_model: Option<Stats>,
    /// δ̂ of the network over the settled part.
    pub delta_ann: Option<Stats>,
    /// After a change: the first sample after the start whose window is not healthy.
    pub detected_at: Option<u64>,
    /// The first sample from which |δ̂ model − δ| ≤ tolerance to the end of the segment.
    pub settled_at: Option<u64>,
    /// In a healthy segment: non-healthy windows that hold no change (from the start of
    /// the first segment, from `settled_from` after a change).
    pub false_alarms: Option<usize>,
}

/// The estimates with `start <= k < end` (the run's estimates are sorted by k).
pub fn in_range(estimates: &[Estimate], start: u64, end: u64) -> &[Estimate] {
    let lo = estimates.partition_point(|e| e.k < start);
    let hi = estimates.partition_point(|e| e.k < end);
    &estimates[lo..hi.max(lo)]
}

fn not_healthy(e: &Estimate) -> bool {
    e.state.is_some_and(|s| s != HealthState::Healthy)
}

/// The numbers of every segment of the run.
pub fn summarise(run: &Run, options: SummaryOptions) -> Vec<SegmentSummary> {
    let lag = options.window_len.saturating_sub(1) as u64;
    segments(run)
        .into_iter()
        .enumerate()
        .map(|(i, segment)| {
            let after_change = i > 0;
            let settled_from = segment.start.saturating_add(lag).min(segment.end);
            let settled = in_range(&run.estimates, settled_from, segment.end);
            let stats = |f: fn(&Estimate) -> Option<f64>| {
                Stats::of(&settled.iter().filter_map(f).collect::<Vec<_>>())
            };
            let all = in_range(&run.estimates, segment.start, segment.end);
            let truth = segment.true_delta();
            let detected_at = after_change
                .then(|| all.iter().find(|e| e.k > segment.start && not_healthy(e)))
                .flatten()
                .map(|e| e.k);
            let settled_at = truth.and_then(|delta| {
                let mut at = None;
                for e in all.iter().rev() {
                    match e.delta_model {
                        Some(d) if (d - delta).abs() <= options.settle_tolerance => at = Some(e.k),
                        _ => break,
                    }
                }
                at
            });
            let false_alarms = (truth == Some(0.0)).then(|| {
                let from = if after_change {
                    settled_from
                } else {
                    segment.start
                };
                in_range(&run.estimates, from, segment.end)
                    .iter()
                    .filter(|e| not_healthy(e))
                    .count()
            });
            SegmentSummary {
                delta_model: stats(|e| e.delta_model),
                delta_ann: stats(|e| e.delta_ann),
                segment,
                after_change,
                settled_from,
                detected_at,
                settled_at,
                false_alarms,
            }
        })
        .collect()
}
