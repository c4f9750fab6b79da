//! The K:H:q network itself: tansig hidden layer, purelin output, the min/max scalers
//! of its inputs and targets, validation of a stored model, and allocation-free
//! prediction (notation in [`super`]).

use serde::{Deserialize, Serialize};

use super::NnError;

/// Largest hidden layer supported; [`Mlp::predict_into`] keeps the activations in a stack
/// buffer of this size so that prediction never allocates.
pub const MAX_HIDDEN: usize = 64;

/// a · b over the common length.
pub(super) fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(a_i, b_i)| a_i * b_i).sum()
}

/// Per-feature min/max scaling to [-1, 1] (MATLAB's `mapminmax`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct MinMax {
    pub(super) min: Vec<f64>,
    pub(super) max: Vec<f64>,
}

impl MinMax {
    /// Fits on `rows` (non-empty, all of length n, finite: checked by the caller).
    pub(super) fn fit(rows: &[Vec<f64>]) -> Self {
        let n = rows.first().map_or(0, Vec::len);
        let mut min = vec![f64::INFINITY; n];
        let mut max = vec![f64::NEG_INFINITY; n];
        for row in rows {
            for ((lo, hi), &v) in min.iter_mut().zip(max.iter_mut()).zip(row) {
                *lo = lo.min(v);
                *hi = hi.max(v);
            }
        }
        Self { min, max }
    }

    pub(super) fn len(&self) -> usize {
        self.min.len()
    }

    /// x ↦ 2(x − min)/(max − min) − 1; a constant feature (max = min) maps to 0.
    pub(super) fn forward(&self, i: usize, x: f64) -> f64 {
        let r = self.max[i] - self.min[i];
        if r > 0.0 {
            2.0 * (x - self.min[i]) / r - 1.0
        } else {
            0.0
        }
    }

    /// y ↦ min + (y + 1)(max − min)/2; a constant feature gives min.
    pub(super) fn reverse(&self, i: usize, y: f64) -> f64 {
        self.min[i] + 0.5 * (y + 1.0) * (self.max[i] - self.min[i])
    }
}

/// A trained K:H:q network with its input and target scalers. Every value satisfies
/// [`Mlp::validate`]: deserialisation runs it, and training builds only valid models.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "MlpParts")]
pub struct Mlp {
    pub(super) input_scaling: MinMax,
    pub(super) target_scaling: MinMax,
    /// W1, H rows of K.
    pub(super) hidden_weights: Vec<Vec<f64>>,
    /// b1, H.
    pub(super) hidden_biases: Vec<f64>,
    /// W2, q rows of H.
    pub(super) output_weights: Vec<Vec<f64>>,
    /// b2, q.
    pub(super) output_biases: Vec<f64>,
}

/// The serialised fields of [`Mlp`], before validation.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct MlpParts {
    pub(super) input_scaling: MinMax,
    pub(super) target_scaling: MinMax,
    pub(super) hidden_weights: Vec<Vec<f64>>,
    pub(super) hidden_biases: Vec<f64>,
    pub(super) output_weights: Vec<Vec<f64>>,
    pub(super) output_biases: Vec<f64>,
}

impl TryFrom<MlpParts> for Mlp {
    type Error = NnError;
    fn try_from(p: MlpParts) -> Result<Self, NnError> {
        let mlp = Mlp {
            input_scaling: p.input_scaling,
            target_scaling: p.target_scaling,
            hidden_weights: p.hidden_weights,
            hidden_biases: p.hidden_biases,
            output_weights: p.output_weights,
            output_biases: p.output_biases,
        };
        mlp.validate()?;
        Ok(mlp)
    }
}

impl Mlp {
    /// Number of inputs K.
    pub fn n_inputs(&self) -> usize {
        self.input_scaling.len()
    }

    /// Number of outputs q.
    pub fn n_outputs(&self) -> usize {
        self.target_scaling.len()
    }

    /// Number of hidden neurons H.
    pub fn hidden(&self) -> usize {
        self.hidden_biases.len()
    }

    /// Checks shapes (K, q ≥ 1, 1 ≤ H ≤ [`MAX_HIDDEN`], consistent weight matrices), that
    /// every number is finite and that each scaler has min ≤ max.
    ///
    /// # Errors
    /// [`NnError::BadModel`] describing the first inconsistency.
    pub fn validate(&self) -> Result<(), NnError> {
        let bad = |msg: String| Err(NnError::BadModel(msg));
        let (k, h, q) = (self.n_inputs(), self.hidden(), self.n_outputs());
        check_scaling("input", &self.input_scaling)?;
        check_scaling("target", &self.target_scaling)?;
        if h == 0 || h > MAX_HIDDEN {
            return bad(format!(
                "hidden_biases has {h} entries; the hidden layer needs 1..={MAX_HIDDEN} neurons"
            ));
        }
        let layers = [
            (
                "hidden_weights",
                &self.hidden_weights,
                h,
                k,
                "hidden neuron",
                "input",
            ),
            (
                "output_weights",
                &self.output_weights,
                q,
                h,
                "output",
                "hidden neuron",
            ),
        ];
        for (name, w, rows, cols, row_what, col_what) in layers {
            if w.len() != rows {
                return bad(format!(
                    "{name} has {} rows, expected {rows} (one per {row_what})",
                    w.len()
                ));
            }
            if let Some((r, row)) = w.iter().enumerate().find(|(_, row)| row.len() != cols) {
                return bad(format!(
                    "{name} row {r} has {} entries, expected {cols} (one per {col_what})",
                    row.len()
                ));
            }
        }
        if self.output_biases.len() != q {
            return bad(format!(
                "output_biases has {} entries, expected {q} (one per output)",
                self.output_biases.len()
            ));
        }
        let all = self
            .hidden_weights
            .iter()
            .chain(&self.output_weights)
            .flatten();
        if all
            .chain(&self.hidden_biases)
            .chain(&self.output_biases)
            .any(|v| !v.is_finite())
        {
            return bad("a weight or bias is not finite (NaN or infinity)".into());
        }
        Ok(())
    }

    /// Predicts the unscaled outputs for the unscaled input `x`: out = rev(W2 tanh(W1 fwd(x) + b1) + b2).
    /// Does not allocate.
    ///
    /// # Panics
    /// When `x.len() != n_inputs()` or `out.len() != n_outputs()`.
    pub fn predict_into(&self, x: &[f64], out: &mut [f64]) {
        assert_eq!(x.len(), self.n_inputs(), "Mlp::predict_into: input length");
        assert_eq!(
            out.len(),
            self.n_outputs(),
            "Mlp::predict_into: output length"
        );
        let mut buf = [0.0; MAX_HIDDEN];
        // Invariant: validate() (run by every constructor) ensures hidden() <= MAX_HIDDEN.
        let a = &mut buf[..self.hidden()];
        for ((a_j, w_j), b_j) in a
            .iter_mut()
            .zip(&self.hidden_weights)
            .zip(&self.hidden_biases)
        {
            let scaled = x
                .iter()
                .enumerate()
                .map(|(i, &x_i)| self.input_scaling.forward(i, x_i));
            *a_j = (b_j + w_j.iter().zip(scaled).map(|(w, x_i)| w * x_i).sum::<f64>()).tanh();
        }
        for (o, ((y_o, w_o), b_o)) in out
            .iter_mut()
            .zip(&self.output_weights)
            .zip(&self.output_biases)
            .enumerate()
        {
            let s = b_o + dot(w_o, a);
            *y_o = self.target_scaling.reverse(o, s);
        }
    }

    /// Allocating convenience around [`Mlp::predict_into`].
    ///
    /// # Panics
    /// When `x.len() != n_inputs()`.
    pub fn predict(&self, x: &[f64]) -> Vec<f64> {
        let mut out = vec![0.0; self.n_outputs()];
        self.predict_into(x, &mut out);
        out
    }
}

/// A scaler has as many minima as maxima, at least one, all finite with min ≤ max.
fn check_scaling(name: &str, s: &MinMax) -> Result<(), NnError> {
    let bad = |msg: String| Err(NnError::BadModel(msg));
    if s.min.len() != s.max.len() {
        return bad(format!(
            "{name}_scaling has {} minima but {} maxima",
            s.min.len(),
            s.max.len()
        ));
    }
    if s.min.is_empty() {
        return bad(format!(
            "{name}_scaling is empty: the network needs at least one {name}"
        ));
    }
    if let Some(i) = (0..s.len())
        .find(|&i| !(s.min[i].is_finite() && s.max[i].is_finite() && s.min[i] <= s.max[i]))
    {
        return bad(format!(
            "{name}_scaling feature {i}: min {} and max {} must be finite with min <= max",
            s.min[i], s.max[i]
        ));
    }
    Ok(())
}
