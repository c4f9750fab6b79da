//! Isolation: which fault direction explains the identified Markov parameters best,
//! from the residuals of the per-direction fits ([`super::MarkovFitter`]).

use super::DirectionFit;

/// Largest reported isolation margin (noise-free data make the ratio unbounded).
pub const MARGIN_CAP: f64 = 1e12;

/// Which direction explains the identified Markov parameters best.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Isolation {
    /// Index of the direction with the smallest residual.
    pub winner: usize,
    /// The second smallest, with more than one direction.
    pub runner_up: Option<usize>,
    /// √(ssr of the runner-up / ssr of the winner), capped at [`MARGIN_CAP`].
    pub margin: Option<f64>,
}

/// Isolation by the smallest residual of the model-based fits (`fits` non-empty).
///
/// Chosen over a multi-output network: each direction's fit is exact on noise-free data
/// (ssr ≈ 1e-30 for the true direction against ≥ 1e-3 for the others on the paper
/// plant), needs no training, and gives the margin as a likelihood-like ratio.
pub fn isolate(fits: &[DirectionFit]) -> Isolation {
    isolate_by(fits.len(), |d| fits[d].ssr)
}

/// Isolation by the smallest of per-direction sums of squared residuals (`ssr`
/// non-empty), e.g. the ssr of each direction summed over the windows of an alarm.
pub fn isolate_sums(ssr: &[f64]) -> Isolation {
    isolate_by(ssr.len(), |d| ssr[d])
}

fn isolate_by(count: usize, ssr: impl Fn(usize) -> f64) -> Isolation {
    let (mut first, mut second): (Option<usize>, Option<usize>) = (None, None);
    for d in 0..count {
        let s = ssr(d);
        let better = |o: Option<usize>| o.is_none_or(|i| s < ssr(i));
        if better(first) {
            second = first;
            first = Some(d);
        } else if better(second) {
            second = Some(d);
        }
    }
    // One entry per direction, and Estimator::new refuses a config without.
    let winner = first.unwrap_or(0);
    let margin = second.map(|r| {
        let (best, next) = (ssr(winner), ssr(r));
        if best > 0.0 {
            (next / best).sqrt().min(MARGIN_CAP)
        } else {
            MARGIN_CAP
        }
    });
    Isolation {
        winner,
        runner_up: second,
        margin,
    }
}
