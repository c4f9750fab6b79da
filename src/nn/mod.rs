//! The fault-magnitude network: a K:H:q multilayer perceptron (tansig hidden layer,
//! purelin output) that maps residues or Markov parameters to the fault magnitude δ,
//! trained by Levenberg–Marquardt much as MATLAB's `trainlm` does (see [`train`]).
//!
//! Inputs and targets are scaled to [-1, 1] per feature by min/max scaling (MATLAB's
//! `mapminmax`), fitted when training; the scalers are part of the [`Mlp`] and applied by
//! [`Mlp::predict_into`], so callers give and get unscaled values.
//!
//! Notation (used inside the kernels):
//!
//! | symbol            | meaning                                         | shape        |
//! |-------------------|-------------------------------------------------|--------------|
//! | K, H, q           | inputs, hidden neurons, outputs                 |              |
//! | x                 | scaled input of one pattern                     | K            |
//! | W1, b1            | hidden weights and biases                       | H×K, H       |
//! | a = tanh(W1x+b1)  | hidden activations (tansig)                     | H            |
//! | W2, b2            | output weights and biases                       | q×H, q       |
//! | ŷ = W2a + b2      | scaled network output (purelin)                 | q            |
//! | t, e = t − ŷ      | scaled target and residual                      | q            |
//! | θ                 | [W1 row-major, b1, W2 row-major, b2]            | H(K+1)+q(H+1)|
//! | J = ∂e/∂θ         | Jacobian, one row per (pattern, output)         | Pq × len θ   |
//! | μ                 | Levenberg–Marquardt damping                     |              |

mod lm;

use serde::{Deserialize, Serialize};
use thiserror::Error;

pub use lm::train;

/// Largest hidden layer supported; [`Mlp::predict_into`] keeps the activations in a stack
/// buffer of this size so that prediction never allocates.
pub const MAX_HIDDEN: usize = 64;

/// Training data, configuration or a stored model that cannot be used.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum NnError {
    /// Too few patterns remain for training after the validation split. Fewer patterns
    /// than parameters is allowed: JᵀJ is then singular and the μI term regularises it.
    #[error(
        "got {got} training patterns after the validation split, need at least {need}; \
         give more data or lower validation_fraction"
    )]
    TooFewPatterns {
        /// Training patterns available.
        got: usize,
        /// Training patterns needed.
        need: usize,
    },
    /// Inputs and targets hold different numbers of patterns.
    #[error("{inputs} input patterns but {targets} target patterns; give one target per input")]
    CountMismatch {
        /// Number of input patterns.
        inputs: usize,
        /// Number of target patterns.
        targets: usize,
    },
    /// The patterns have no features (empty input or target vectors).
    #[error("the {what} have no features; each pattern needs at least one value")]
    NoFeatures {
        /// `"inputs"` or `"targets"`.
        what: &'static str,
    },
    /// A pattern has another length than the first one.
    #[error("{what} of pattern {pattern} have {got} values, pattern 0 has {want}")]
    Dimension {
        /// `"inputs"` or `"targets"`.
        what: &'static str,
        /// Index of the offending pattern.
        pattern: usize,
        /// Its length.
        got: usize,
        /// Length of pattern 0.
        want: usize,
    },
    /// An input or target is NaN or infinite.
    #[error("{what} of pattern {pattern}, feature {feature}, is not finite (NaN or infinity)")]
    NonFinite {
        /// `"inputs"` or `"targets"`.
        what: &'static str,
        /// Index of the offending pattern.
        pattern: usize,
        /// Index of the feature within the pattern.
        feature: usize,
    },
    /// A [`TrainConfig`] value is out of range.
    #[error("training config: {0}")]
    Config(String),
    /// A stored model has inconsistent shapes or non-finite values.
    #[error("invalid network model: {0}")]
    BadModel(String),
}

/// Levenberg–Marquardt training settings; names follow MATLAB's `trainlm`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// Hidden neurons H, 1..=[`MAX_HIDDEN`] (default 10).
    pub hidden: usize,
    /// Maximum number of epochs (LM steps) (default 1000).
    pub max_epochs: usize,
    /// Stop when the training mse (on scaled targets) is ≤ this (default 0: only on an exact fit).
    pub goal: f64,
    /// Stop when ‖Jᵀe‖ falls below this (default 1e-10).
    pub min_grad: f64,
    /// Initial damping μ (default 1e-3).
    pub mu_init: f64,
    /// Factor on μ after a step that does not lower the mse (default 10).
    pub mu_inc: f64,
    /// Divisor of μ after a step that lowers the mse (default 10).
    pub mu_dec: f64,
    /// Stop when μ exceeds this (default 1e10).
    pub mu_max: f64,
    /// Share of the patterns held out for validation, in [0, 1) (default 0.15; 0 disables).
    pub validation_fraction: f64,
    /// Stop after this many consecutive epochs without a new best validation mse (default 6).
    pub max_fail: usize,
    /// Seed of the ChaCha8 generator for the split and the initial weights (default 0).
    pub seed: u64,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            hidden: 10,
            max_epochs: 1000,
            goal: 0.0,
            min_grad: 1e-10,
            mu_init: 1e-3,
            mu_inc: 10.0,
            mu_dec: 10.0,
            mu_max: 1e10,
            validation_fraction: 0.15,
            max_fail: 6,
            seed: 0,
        }
    }
}

impl TrainConfig {
    /// Checks every value's range.
    ///
    /// # Errors
    /// [`NnError::Config`] naming the first bad value and its allowed range.
    pub fn validate(&self) -> Result<(), NnError> {
        let bad = |msg: String| Err(NnError::Config(msg));
        if self.hidden == 0 || self.hidden > MAX_HIDDEN {
            return bad(format!(
                "hidden = {}, must be in 1..={MAX_HIDDEN}",
                self.hidden
            ));
        }
        if self.max_epochs == 0 {
            return bad("max_epochs = 0, must be at least 1".into());
        }
        if !(self.goal.is_finite() && self.goal >= 0.0) {
            return bad(format!("goal = {}, must be finite and >= 0", self.goal));
        }
        if !(self.min_grad.is_finite() && self.min_grad >= 0.0) {
            return bad(format!(
                "min_grad = {}, must be finite and >= 0",
                self.min_grad
            ));
        }
        if !(self.mu_init.is_finite() && self.mu_init > 0.0) {
            return bad(format!(
                "mu_init = {}, must be finite and > 0",
                self.mu_init
            ));
        }
        if !(self.mu_inc.is_finite() && self.mu_inc > 1.0) {
            return bad(format!("mu_inc = {}, must be finite and > 1", self.mu_inc));
        }
        if !(self.mu_dec.is_finite() && self.mu_dec > 1.0) {
            return bad(format!("mu_dec = {}, must be finite and > 1", self.mu_dec));
        }
        if !(self.mu_max.is_finite() && self.mu_max > self.mu_init) {
            return bad(format!(
                "mu_max = {}, must be finite and > mu_init = {}",
                self.mu_max, self.mu_init
            ));
        }
        if !(0.0..1.0).contains(&self.validation_fraction) {
            return bad(format!(
                "validation_fraction = {}, must be in [0, 1)",
                self.validation_fraction
            ));
        }
        if self.max_fail == 0 {
            return bad("max_fail = 0, must be at least 1".into());
        }
        Ok(())
    }
}

/// Why training stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// The training mse reached [`TrainConfig::goal`].
    Goal,
    /// [`TrainConfig::max_epochs`] steps were taken.
    MaxEpochs,
    /// The validation mse did not improve for [`TrainConfig::max_fail`] epochs.
    ValidationStop,
    /// μ exceeded [`TrainConfig::mu_max`]: no damped step lowers the mse.
    MuMax,
    /// ‖Jᵀe‖ fell below [`TrainConfig::min_grad`].
    MinGradient,
}

/// Progress after one epoch, passed to the `on_epoch` callback of [`train`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct EpochRecord {
    /// Epoch number, from 1.
    pub epoch: usize,
    /// Training mse on scaled targets.
    pub train_mse: f64,
    /// Validation mse on scaled targets; `None` without validation.
    pub val_mse: Option<f64>,
    /// μ after this epoch's update.
    pub mu: f64,
}

/// What training did. All mse values are on the targets scaled to [-1, 1] (as MATLAB
/// reports them): multiply by ((max − min)/2)² of a target to get its unscaled mse.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainReport {
    /// Epochs run (accepted LM steps).
    pub epochs: usize,
    /// Training mse per epoch; entry 0 is the initial network, so `epochs + 1` entries.
    pub train_mse: Vec<f64>,
    /// Validation mse per epoch, indexed like `train_mse`; empty without validation.
    pub val_mse: Vec<f64>,
    /// Epoch of the returned network: best validation mse, or the last epoch without validation.
    pub best_epoch: usize,
    /// μ when training stopped.
    pub final_mu: f64,
    /// ‖Jᵀe‖ at the last iterate.
    pub gradient_norm: f64,
    /// Patterns used for training.
    pub n_train: usize,
    /// Patterns held out for validation.
    pub n_validation: usize,
    /// Why training stopped.
    pub stop: StopReason,
}

/// a · b over the common length.
fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(a_i, b_i)| a_i * b_i).sum()
}

/// Per-feature min/max scaling to [-1, 1] (MATLAB's `mapminmax`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct MinMax {
    min: Vec<f64>,
    max: Vec<f64>,
}

impl MinMax {
    /// Fits on `rows` (non-empty, all of length n, finite: checked by the caller).
    fn fit(rows: &[Vec<f64>]) -> Self {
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

    fn len(&self) -> usize {
        self.min.len()
    }

    /// x ↦ 2(x − min)/(max − min) − 1; a constant feature (max = min) maps to 0.
    fn forward(&self, i: usize, x: f64) -> f64 {
        let r = self.max[i] - self.min[i];
        if r > 0.0 {
            2.0 * (x - self.min[i]) / r - 1.0
        } else {
            0.0
        }
    }

    /// y ↦ min + (y + 1)(max − min)/2; a constant feature gives min.
    fn reverse(&self, i: usize, y: f64) -> f64 {
        self.min[i] + 0.5 * (y + 1.0) * (self.max[i] - self.min[i])
    }
}

/// A trained K:H:q network with its input and target scalers. Every value satisfies
/// [`Mlp::validate`]: deserialisation runs it, and training builds only valid models.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "MlpParts")]
pub struct Mlp {
    input_scaling: MinMax,
    target_scaling: MinMax,
    /// W1, H rows of K.
    hidden_weights: Vec<Vec<f64>>,
    /// b1, H.
    hidden_biases: Vec<f64>,
    /// W2, q rows of H.
    output_weights: Vec<Vec<f64>>,
    /// b2, q.
    output_biases: Vec<f64>,
}

/// The serialised fields of [`Mlp`], before validation.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct MlpParts {
    input_scaling: MinMax,
    target_scaling: MinMax,
    hidden_weights: Vec<Vec<f64>>,
    hidden_biases: Vec<f64>,
    output_weights: Vec<Vec<f64>>,
    output_biases: Vec<f64>,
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
        for (name, s) in [
            ("input", &self.input_scaling),
            ("target", &self.target_scaling),
        ] {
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
        }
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

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny() -> Mlp {
        let p = MlpParts {
            input_scaling: MinMax {
                min: vec![0.0, 1.0],
                max: vec![2.0, 1.0],
            },
            target_scaling: MinMax {
                min: vec![-3.0],
                max: vec![5.0],
            },
            hidden_weights: vec![vec![0.5, -1.0], vec![0.25, 2.0], vec![-0.7, 0.1]],
            hidden_biases: vec![0.1, -0.2, 0.3],
            output_weights: vec![vec![1.0, -0.5, 0.25]],
            output_biases: vec![0.05],
        };
        Mlp::try_from(p).unwrap()
    }

    #[test]
    fn scaler_maps_to_unit_interval_and_constant_to_zero() {
        let s = MinMax::fit(&[vec![1.0, 4.0], vec![3.0, 4.0], vec![2.0, 4.0]]);
        // Exact: the endpoints and midpoint are representable and the arithmetic is exact.
        assert_eq!(
            (s.forward(0, 1.0), s.forward(0, 3.0), s.forward(0, 2.0)),
            (-1.0, 1.0, 0.0)
        );
        assert_eq!(s.forward(1, 4.0), 0.0);
        assert_eq!(s.forward(1, 9.0), 0.0);
        assert_eq!(s.reverse(0, s.forward(0, 2.5)), 2.5);
        assert_eq!(s.reverse(1, 0.3), 4.0);
    }

    #[test]
    fn predict_matches_hand_computation() {
        let m = tiny();
        let x = [1.5, 7.0];
        // Scaled input: (0.5, 0) (feature 1 is constant).
        let a: Vec<f64> = [(0.5, 0.1), (0.25, -0.2), (-0.7, 0.3)]
            .iter()
            .map(|(w, b): &(f64, f64)| (w * 0.5 + b).tanh())
            .collect();
        let y = 0.05 + a[0] - 0.5 * a[1] + 0.25 * a[2];
        let want = -3.0 + 0.5 * (y + 1.0) * 8.0;
        // Same operations in another order: a few ulps.
        assert!((m.predict(&x)[0] - want).abs() < 1e-14);
    }

    #[test]
    fn serde_round_trip_keeps_predictions() {
        let m = tiny();
        let json = serde_json::to_string(&m).unwrap();
        let back: Mlp = serde_json::from_str(&json).unwrap();
        assert_eq!(back, m);
        for x in [[0.0, 1.0], [1.3, -2.0], [5.0, 0.5]] {
            // serde_json writes floats in shortest round-trip form, so the model is exact.
            assert_eq!(back.predict(&x), m.predict(&x));
        }
    }

    #[test]
    fn bad_models_are_rejected_with_reasons() {
        let good = serde_json::to_value(tiny()).unwrap();
        let cases: [(&str, serde_json::Value, &str); 5] = [
            (
                "hidden_weights",
                serde_json::json!([[0.5, -1.0], [0.25, 2.0]]),
                "hidden_weights has 2 rows, expected 3",
            ),
            (
                "output_weights",
                serde_json::json!([[1.0, -0.5]]),
                "output_weights row 0 has 2 entries, expected 3",
            ),
            (
                "output_biases",
                serde_json::json!([0.0, 1.0]),
                "output_biases has 2 entries, expected 1",
            ),
            (
                "hidden_biases",
                serde_json::json!(vec![0.0; 65]),
                "1..=64 neurons",
            ),
            (
                "target_scaling",
                serde_json::json!({"min": [1.0], "max": [0.0]}),
                "min <= max",
            ),
        ];
        for (field, value, needle) in cases {
            let mut v = good.clone();
            v[field] = value;
            let err = serde_json::from_value::<Mlp>(v.clone())
                .unwrap_err()
                .to_string();
            assert!(err.contains(needle), "{field}: {err}");
            let parts: MlpParts = serde_json::from_value(v).unwrap();
            assert!(
                matches!(Mlp::try_from(parts), Err(NnError::BadModel(m)) if m.contains(needle))
            );
        }
        let mut parts: MlpParts = serde_json::from_value(good.clone()).unwrap();
        parts.hidden_biases[1] = f64::NAN;
        let err = Mlp::try_from(parts).unwrap_err();
        assert!(
            matches!(&err, NnError::BadModel(m) if m.contains("not finite")),
            "{err}"
        );
        let mut v = good;
        v["extra"] = serde_json::json!(1);
        assert!(serde_json::from_value::<Mlp>(v).is_err());
    }

    #[test]
    fn bad_configs_are_rejected() {
        let d = TrainConfig::default();
        assert_eq!(d.validate(), Ok(()));
        let cases = [
            (
                TrainConfig {
                    hidden: 0,
                    ..d.clone()
                },
                "hidden = 0",
            ),
            (
                TrainConfig {
                    hidden: 65,
                    ..d.clone()
                },
                "hidden = 65",
            ),
            (
                TrainConfig {
                    max_epochs: 0,
                    ..d.clone()
                },
                "max_epochs",
            ),
            (
                TrainConfig {
                    validation_fraction: 1.0,
                    ..d.clone()
                },
                "validation_fraction",
            ),
            (
                TrainConfig {
                    validation_fraction: -0.1,
                    ..d.clone()
                },
                "validation_fraction",
            ),
            (
                TrainConfig {
                    mu_inc: 1.0,
                    ..d.clone()
                },
                "mu_inc",
            ),
            (
                TrainConfig {
                    goal: f64::NAN,
                    ..d.clone()
                },
                "goal",
            ),
            (
                TrainConfig {
                    max_fail: 0,
                    ..d.clone()
                },
                "max_fail",
            ),
        ];
        for (c, needle) in cases {
            let err = c.validate().unwrap_err();
            assert!(
                matches!(&err, NnError::Config(m) if m.contains(needle)),
                "{err}"
            );
        }
        let parsed: TrainConfig = serde_json::from_str(r#"{"hidden": 4}"#).unwrap();
        assert_eq!(parsed, TrainConfig { hidden: 4, ..d });
        assert!(serde_json::from_str::<TrainConfig>(r#"{"hiden": 4}"#).is_err());
    }
}
