//! The fault-magnitude network: a K:H:q multilayer perceptron (tansig hidden layer,
//! purelin output) that maps residues or Markov parameters to the fault magnitude δ,
//! trained by Levenberg–Marquardt much as MATLAB's `trainlm` does (see [`train`]).
//!
//! Inputs and targets are scaled to [-1, 1] per feature by min/max scaling (MATLAB's
//! `mapminmax`), fitted when training; the scalers are part of the [`Mlp`] and applied by
//! [`Mlp::predict_into`], so callers give and get unscaled values.
//!
//! The network itself is in `mlp.rs`, the training settings and report types in
//! `config.rs`, Levenberg–Marquardt in `lm.rs`; this file keeps the shared [`NnError`].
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

mod config;
mod lm;
mod mlp;

use thiserror::Error;

pub use config::{EpochRecord, StopReason, TrainConfig, TrainReport};
pub use lm::train;
pub use mlp::{MAX_HIDDEN, Mlp};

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

#[cfg(test)]
mod tests;
