//! The diagnoser's side: the per-sample Estimate (the alarm is in `detection`).

use std::sync::Arc;

use serde::de::Error as _;
use serde::ser::{SerializeSeq, Serializer};
use serde::{Deserialize, Deserializer, Serialize};

use super::{HealthState, Schema};
use crate::numeric::ident::IdentPath;

/// A list of K matrices of one shape, stored flat (k-major, row-major) and serialised
/// as nested arrays `[[[..]..]..]`, one l×m array per k.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct MatrixList {
    rows: usize,
    cols: usize,
    data: Vec<f64>,
}

impl MatrixList {
    /// Copy `mats` in (all of one shape), reusing the buffer.
    pub fn set_from(&mut self, mats: &[nalgebra::DMatrix<f64>]) {
        self.data.clear();
        if let Some(first) = mats.first() {
            self.rows = first.nrows();
            self.cols = first.ncols();
        }
        for m in mats {
            for r in 0..m.nrows() {
                self.data.extend((0..m.ncols()).map(|c| m[(r, c)]));
            }
        }
    }

    /// Entry (row, col) of matrix k.
    pub fn get(&self, k: usize, row: usize, col: usize) -> f64 {
        self.data[(k * self.rows + row) * self.cols + col]
    }

    /// The shape (rows, cols) of each matrix.
    pub fn shape(&self) -> (usize, usize) {
        (self.rows, self.cols)
    }

    /// Number of matrices.
    pub fn len(&self) -> usize {
        self.data
            .len()
            .checked_div(self.rows * self.cols)
            .unwrap_or(0)
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

impl Serialize for MatrixList {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        struct Row<'a>(&'a [f64]);
        impl Serialize for Row<'_> {
            fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                s.collect_seq(self.0)
            }
        }
        struct Mat<'a>(&'a [f64], usize);
        impl Serialize for Mat<'_> {
            fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                s.collect_seq(self.0.chunks(self.1).map(Row))
            }
        }
        let mut seq = serializer.serialize_seq(Some(self.len()))?;
        let per = (self.rows * self.cols).max(1);
        for chunk in self.data.chunks(per) {
            seq.serialize_element(&Mat(chunk, self.cols.max(1)))?;
        }
        seq.end()
    }
}

impl<'de> Deserialize<'de> for MatrixList {
    /// Nested arrays `[[[..]..]..]` of K matrices, all of one shape.
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let nested: Vec<Vec<Vec<f64>>> = Vec::deserialize(d)?;
        let rows = nested.first().map_or(0, Vec::len);
        let cols = nested.first().and_then(|m| m.first()).map_or(0, Vec::len);
        let mut data = Vec::with_capacity(nested.len() * rows * cols);
        if !nested.is_empty() && rows * cols == 0 {
            return Err(D::Error::custom(
                "matrix 0 is empty: each one is l×m with l, m ≥ 1",
            ));
        }
        for (k, m) in nested.iter().enumerate() {
            if m.len() != rows || m.iter().any(|r| r.len() != cols) {
                return Err(D::Error::custom(format!(
                    "matrix {k} is not {rows}×{cols} like the first one"
                )));
            }
            data.extend(m.iter().flatten());
        }
        Ok(Self { rows, cols, data })
    }
}

/// The per-sample Estimate message (`replay` output, `fdi/<plant>/estimate` payload).
/// Fields that are not defined yet (before the window is full, or when the window could
/// not be identified) are `null`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct Estimate {
    /// Message schema version.
    #[serde(default)]
    pub schema: Schema,
    /// Index of the newest sample.
    pub k: u64,
    /// Detection state of the window.
    pub state: Option<HealthState>,
    /// Consistency ratio s_(r+1)/s₁.
    pub consistency: Option<f64>,
    /// Order of the identified model.
    pub n: Option<usize>,
    /// Which computation identified this window: "tracked" (the subspace followed from
    /// the previous window) or "batch" (SVD from scratch: the first window, or where the
    /// tracked one could not be trusted).
    pub path: Option<IdentPath>,
    /// Identified h_0..h_K (h_0 = D), each l×m.
    pub markov: Option<MatrixList>,
    /// Residues R_1..R_K = h_k(nominal) − ĥ_k, each l×m.
    pub residue: Option<MatrixList>,
    /// ‖R‖ (the detection statistic).
    pub residue_norm: Option<f64>,
    /// The network's δ for the isolated direction.
    pub delta_ann: Option<f64>,
    /// The model-based δ for the isolated direction.
    pub delta_model: Option<f64>,
    /// Its standard error.
    pub delta_model_stderr: Option<f64>,
    /// The direction whose model explains ĥ best (smallest residual).
    pub direction: Option<Arc<str>>,
    /// √(ssr of the runner-up / ssr of the winner), capped at
    /// [`MARGIN_CAP`](crate::estimator::fit::MARGIN_CAP); null with
    /// one direction. Above ~3 the isolation is clear.
    pub margin: Option<f64>,
    /// The runner-up direction.
    pub runner_up: Option<Arc<str>>,
    /// The decided direction: while an alarm holds accumulated evidence and the model
    /// file has a (finite) level for `evidence_windows` windows, `direction_accumulated`
    /// when `margin_accumulated` reaches it; else `direction` when the window is not
    /// healthy and `margin` reaches the one-window level; null otherwise (undecided, a
    /// healthy window, one direction, or a model file without that calibration).
    #[serde(default)]
    pub isolated: Option<Arc<str>>,
    /// While an alarm is active: the faulty (not transient) windows whose evidence is
    /// accumulated since its raise, c; null otherwise.
    #[serde(default)]
    pub evidence_windows: Option<u64>,
    /// The direction of smallest ssr summed over those c windows.
    #[serde(default)]
    pub direction_accumulated: Option<Arc<str>>,
    /// √(Σ ssr of the runner-up / Σ ssr of the winner) over the c windows; `isolated`
    /// names `direction_accumulated` when it reaches the level `train` calibrated for c
    /// windows.
    #[serde(default)]
    pub margin_accumulated: Option<f64>,
    /// The mean δ̂ along `direction_accumulated` over the c windows.
    #[serde(default)]
    pub delta_accumulated: Option<f64>,
    /// Its standard error: the windows' mean stderr² times the overlap factor R(c) of c
    /// windows of T samples (falls as 1/c once c ≫ T; `estimator::pipeline`).
    #[serde(default)]
    pub delta_accumulated_stderr: Option<f64>,
    /// The detection score of the window: sequential rule, z = −ln of the healthy
    /// exceedance probability of its most extreme statistic; window rule, the largest
    /// ratio statistic / per-window threshold.
    #[serde(default)]
    pub score: Option<f64>,
    /// The id of the alarm active at this sample (the sample of its raise), if any.
    #[serde(default)]
    pub alarm_id: Option<u64>,
    /// Why this window could not be identified.
    pub error: Option<String>,
    /// Set on the first Estimate after the plant's window was emptied: why (the window
    /// then fills again over T − 1 samples, with null numbers meanwhile).
    #[serde(default)]
    pub reset: Option<WindowReset>,
    /// The id of the diagnoser that made it (null offline): in a fleet, two Estimates of
    /// one k at a hand-over say which member made each.
    #[serde(default)]
    pub diagnoser: Option<Arc<str>>,
}

/// Why a plant's window was emptied.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WindowReset {
    /// A jump in k: samples are missing, and a window must hold consecutive ones.
    Gap,
    /// Samples were shed under overload (they waited longer than the latency budget).
    Overload,
}
