//! What a plant task runs: a simulation of the config's model, or a record; one face
//! for both (k, directions, δ, faults, the next sample).

use crate::config::OperatingPoint;
use crate::numeric::sim::Plant;
use crate::offline::recorded::RecordedPlant;

/// What a plant task runs: a simulation of the config's model, or a record.
#[derive(Debug, Clone)]
pub(super) enum Source {
    Sim(Box<Plant>),
    Recorded(Box<RecordedPlant>),
}

/// The dynamics behind a plant's samples, as a fault command's ack judges them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Dynamics {
    /// A simulated model: the spectral radius of A(δ) in force (≥ 1: unstable).
    Model {
        /// max |λ(A(δ))|.
        spectral_radius: f64,
    },
    /// A record: its values are played as they are, whatever the faults (a record's
    /// dynamics are not changed by them), so there is no stability to judge.
    Recorded,
}

impl Dynamics {
    /// The spectral radius when the model in force is unstable (≥ 1); `None` when it
    /// is stable or the plant is a record.
    pub(super) fn unstable(self) -> Option<f64> {
        match self {
            Self::Model { spectral_radius } if spectral_radius >= 1.0 => Some(spectral_radius),
            _ => None,
        }
    }
}

impl Source {
    /// The next sample's k.
    pub(super) fn k(&self) -> u64 {
        match self {
            Self::Sim(p) => p.k(),
            Self::Recorded(p) => p.k(),
        }
    }

    /// The fault directions' names, in their order.
    pub(super) fn names(&self) -> impl Iterator<Item = &str> {
        let dirs = match self {
            Self::Sim(p) => p.directions(),
            Self::Recorded(p) => p.directions(),
        };
        dirs.iter().map(|d| d.name.as_str())
    }

    /// δ in force per direction, in the order of [`Source::names`].
    pub(super) fn deltas(&self) -> &[f64] {
        match self {
            Self::Sim(p) => p.deltas(),
            Self::Recorded(p) => p.deltas(),
        }
    }

    pub(super) fn direction_index(&self, name: &str) -> Result<usize, String> {
        match self {
            Self::Sim(p) => p.direction_index(name).map_err(|e| e.to_string()),
            Self::Recorded(p) => p.direction_index(name).map_err(|e| e.to_string()),
        }
    }

    pub(super) fn set_fault(&mut self, name: &str, delta: f64) -> Result<(), String> {
        match self {
            Self::Sim(p) => p.set_fault(name, delta).map_err(|e| e.to_string()),
            Self::Recorded(p) => p.set_fault(name, delta).map_err(|e| e.to_string()),
        }
    }

    /// The dynamics in force.
    pub(super) fn dynamics(&self) -> Dynamics {
        match self {
            Self::Sim(p) => Dynamics::Model {
                spectral_radius: p.current().spectral_radius(),
            },
            Self::Recorded(_) => Dynamics::Recorded,
        }
    }

    /// The next sample in the plant's units into `u`, `y`: its k, or `None` at the end
    /// of a record played once.
    pub(super) fn step(
        &mut self,
        op: &OperatingPoint,
        u: &mut [f64],
        y: &mut [f64],
    ) -> Option<u64> {
        match self {
            Self::Sim(p) => {
                let k = p.step(u, y);
                // The model's deviations plus the configured operating point (zero
                // unless commissioned).
                for (v, o) in u.iter_mut().zip(&op.input) {
                    *v += o;
                }
                for (v, o) in y.iter_mut().zip(&op.output) {
                    *v += o;
                }
                Some(k)
            }
            // Recorded values hold the operating point already.
            Self::Recorded(p) => {
                let (pass, k) = (p.passes(), p.step(u, y)?);
                if p.passes() != pass {
                    tracing::info!(
                        k,
                        pass = p.passes(),
                        rows = p.rows(),
                        "the record wrapped: k skips one index, so a diagnoser resets its window"
                    );
                }
                Some(k)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_an_unstable_model_warns() {
        assert_eq!(
            Dynamics::Model {
                spectral_radius: 0.9
            }
            .unstable(),
            None
        );
        assert_eq!(
            Dynamics::Model {
                spectral_radius: 1.0
            }
            .unstable(),
            Some(1.0)
        );
        assert_eq!(Dynamics::Recorded.unstable(), None, "a record has no model");
    }
}
