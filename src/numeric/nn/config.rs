//! What training takes and gives: the Levenberg–Marquardt settings ([`TrainConfig`]),
//! the per-epoch progress record and the final report with its stop reason.

use serde::{Deserialize, Serialize};

use super::{MAX_HIDDEN, NnError};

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

/// Progress after one epoch, passed to the `on_epoch` callback of [`train`](super::train).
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
