//! The weights of the generalised least-squares fault estimate ([`fit_weights`]) from
//! the threshold calibration's healthy windows, and the record's reference.

use super::RESIDUE_FLOOR;
use super::window::WindowCalibration;
use crate::config::Config;
use crate::estimator::fit::{FitWeights, fit_markov_count};

/// The fit's [`FitWeights`]: the covariance of ĥ from the independent healthy windows of
/// the threshold calibration (simulated with the configured noise, per output), its
/// rank cut at n(m+l), and the reference μ from the same windows — or, given
/// `record_reference` (the mean ĥ of a healthy record's own windows), from the record:
/// a real plant's healthy windows land where the plant is, not where its model is.
/// `None` for a noise-free plant (the healthy spread is rounding: the plain fit is exact
/// there) or too few windows.
pub fn fit_weights(
    config: &Config,
    windows: &WindowCalibration,
    record_reference: Option<&[f64]>,
) -> Option<FitWeights> {
    let model = config.model();
    let (n, m, l) = (model.n_states(), model.n_inputs(), model.n_outputs());
    let k = fit_markov_count(config);
    let count = k * l * m;
    let nominal = model.markov(k);
    let scale = nominal.h[1..].iter().map(|h| h.amax()).fold(1.0, f64::max);
    let mut weights = FitWeights::estimate(
        &windows.markov,
        count,
        k,
        n * (m + l),
        1e3 * RESIDUE_FLOOR * scale,
        "",
    )?;
    let simulated = format!(
        "covariance of {} simulated healthy windows ({} eigenpairs)",
        weights.windows,
        weights.rank()
    );
    weights.source = match record_reference {
        Some(r) if r.len() == count && r.iter().all(|v| v.is_finite()) => {
            weights.reference = r.to_vec();
            format!("{simulated}; reference: the record's healthy windows")
        }
        _ => format!("{simulated}; reference: their mean"),
    };
    Some(weights)
}
