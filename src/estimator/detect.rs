//! Detection: per window a state `healthy`, `transient` or `faulty` from two statistics
//! with thresholds calibrated on simulated healthy data.
//!
//! - The **consistency ratio** s_(r+1)/s₁ of the identification: ~1e-16 while the window
//!   holds one LTI system, away from zero from the first sample after a change until the
//!   window holds post-change data only. Above its threshold: `transient`.
//! - The **residue norm** ‖R‖ = (Σ_k ‖h_k(nominal) − ĥ_k‖²)^½: above its threshold (and
//!   the window consistent): `faulty`.
//!
//! The thresholds are calibrated by [`crate::offline::training::calibrate`]: each the (1 − p/2)
//! quantile of its statistic over healthy windows, so the per-window false-alarm
//! probability is at most p (less when the two are correlated).

pub use crate::message::{HealthState, Thresholds};
use crate::numeric::residue::Residue;

/// ‖R‖ over k = 1..K.
pub fn residue_norm(residue: &Residue) -> f64 {
    residue
        .r
        .iter()
        .map(|r| r.iter().map(|v| v * v).sum::<f64>())
        .sum::<f64>()
        .sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::numeric::ident::IdentPath;

    #[test]
    fn state_names_match_the_serialised_form() {
        for s in [
            HealthState::Healthy,
            HealthState::Transient,
            HealthState::Faulty,
            HealthState::Stale,
        ] {
            assert_eq!(serde_json::to_value(s).unwrap(), s.as_str());
        }
    }

    #[test]
    fn classify_orders_transient_before_faulty() {
        let t = Thresholds {
            false_alarm: 1e-3,
            consistency: 1e-12,
            residue: 1e-9,
            windows: 1,
            measurement_std: 0.0,
            process_std: 0.0,
            block_rows: 4,
            columns: 16,
            path: IdentPath::Tracked,
        };
        assert_eq!(t.classify(1e-16, 1e-12), HealthState::Healthy);
        assert_eq!(t.classify(1e-3, 1.0), HealthState::Transient);
        assert_eq!(t.classify(1e-16, 0.2), HealthState::Faulty);
    }
}
