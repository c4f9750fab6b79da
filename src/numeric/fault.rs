//! Fault directions and the stable fault interval (the paper's Step 1).
//!
//! A fault of magnitude δ along a direction adds δ·E to one of A, B or C. The paper's
//! fault is `a_row1`: δ added to the first row of A, E = [[1, 1], [0, 0]].

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use crate::numeric::error::ModelError;
use crate::numeric::model::{StateSpace, spectral_radius};

/// Which matrix a fault acts on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FaultTarget {
    /// System matrix (parameter fault); changes stability.
    A,
    /// Input matrix (actuator fault).
    B,
    /// Output matrix (sensor fault).
    C,
}

/// A named fault direction: δ adds δ·E to its target matrix.
#[derive(Debug, Clone, PartialEq)]
pub struct FaultDirection {
    /// Name used in config, commands and estimates (e.g. `a_row1`).
    pub name: String,
    /// Matrix the fault acts on.
    pub target: FaultTarget,
    /// E, of the target's shape.
    pub e: DMatrix<f64>,
}

impl FaultDirection {
    /// A direction checked against the model's shapes.
    ///
    /// # Errors
    /// [`ModelError::Shape`] when E is not the target's shape, [`ModelError::NonFinite`].
    pub fn new(
        name: impl Into<String>,
        target: FaultTarget,
        e: DMatrix<f64>,
        model: &StateSpace,
    ) -> Result<Self, ModelError> {
        check_e(target, &e, model)?;
        let name = name.into();
        if let Some(idx) = e.iter().position(|v| !v.is_finite()) {
            return Err(ModelError::NonFinite {
                name: format!("E of {name}"),
                row: idx % e.nrows(),
                col: idx / e.nrows(),
            });
        }
        Ok(Self { name, target, e })
    }

    /// The paper's direction: δ on the first row of A.
    ///
    /// # Errors
    /// As [`FaultDirection::new`].
    pub fn a_row1(model: &StateSpace) -> Result<Self, ModelError> {
        let n = model.n_states();
        let e = DMatrix::from_fn(n, n, |r, _| if r == 0 { 1.0 } else { 0.0 });
        Self::new("a_row1", FaultTarget::A, e, model)
    }

    /// The model with δ·E added to the target matrix.
    ///
    /// # Errors
    /// [`ModelError::Shape`] when E does not fit `model` (a direction made for another
    /// model), [`ModelError::NonFinite`] when δ is not finite or δ·E overflows.
    pub fn apply(&self, model: &StateSpace, delta: f64) -> Result<StateSpace, ModelError> {
        check_e(self.target, &self.e, model)?;
        let (mut a, mut b, mut c) = (model.a().clone(), model.b().clone(), model.c().clone());
        let label = match self.target {
            FaultTarget::A => {
                a += &self.e * delta;
                "A"
            }
            FaultTarget::B => {
                b += &self.e * delta;
                "B"
            }
            FaultTarget::C => {
                c += &self.e * delta;
                "C"
            }
        };
        StateSpace::new(a, b, c, model.d().clone()).map_err(|e| match e {
            ModelError::NonFinite { row, col, .. } => ModelError::NonFinite {
                name: format!("{label} + δ·E of {} (δ = {delta})", self.name),
                row,
                col,
            },
            other => other,
        })
    }

    /// The largest open interval (low, high) around 0 on which the faulty model stays
    /// Schur stable (spectral radius < 1). B and C faults never change stability, so
    /// their interval is (−∞, ∞); so is an A fault that cannot destabilise within
    /// `search_limit`.
    ///
    /// The boundary is found by scanning |δ| outwards in steps of `search_limit / 20000`
    /// and refining the first unstable step by bisection to 1e-12 (relative); an
    /// instability window narrower than a step could be missed.
    ///
    /// # Errors
    /// [`ModelError::NominalUnstable`] when the nominal model itself is unstable.
    pub fn stable_interval(
        &self,
        model: &StateSpace,
        search_limit: f64,
    ) -> Result<Interval, ModelError> {
        let rho0 = model.spectral_radius();
        if rho0 >= 1.0 {
            return Err(ModelError::NominalUnstable {
                spectral_radius: rho0,
            });
        }
        if self.target != FaultTarget::A {
            return Ok(Interval::unbounded());
        }
        let unstable = |delta: f64| spectral_radius(&(model.a() + &self.e * delta)) >= 1.0;
        let boundary = |sign: f64| -> f64 {
            const STEPS: usize = 20_000;
            let step = search_limit / STEPS as f64;
            let mut prev = 0.0;
            for k in 1..=STEPS {
                let d = sign * step * k as f64;
                if unstable(d) {
                    let (mut lo, mut hi) = (prev, d); // lo stable, hi unstable
                    while (hi - lo).abs() > 1e-12 * hi.abs().max(1.0) {
                        let mid = 0.5 * (lo + hi);
                        if unstable(mid) {
                            hi = mid;
                        } else {
                            lo = mid;
                        }
                    }
                    return 0.5 * (lo + hi);
                }
                prev = d;
            }
            sign * f64::INFINITY
        };
        Ok(Interval {
            low: boundary(-1.0),
            high: boundary(1.0),
        })
    }
}

/// Check that E has the shape of its target matrix in `model`.
fn check_e(target: FaultTarget, e: &DMatrix<f64>, model: &StateSpace) -> Result<(), ModelError> {
    let (want_rows, want_cols, name) = match target {
        FaultTarget::A => (model.n_states(), model.n_states(), "E (on A)"),
        FaultTarget::B => (model.n_states(), model.n_inputs(), "E (on B)"),
        FaultTarget::C => (model.n_outputs(), model.n_states(), "E (on C)"),
    };
    if e.shape() != (want_rows, want_cols) {
        return Err(ModelError::Shape {
            name,
            got_rows: e.nrows(),
            got_cols: e.ncols(),
            want_rows,
            want_cols,
        });
    }
    Ok(())
}

/// An open interval of fault magnitudes (bounds may be infinite).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Interval {
    /// Lower bound (exclusive).
    pub low: f64,
    /// Upper bound (exclusive).
    pub high: f64,
}

/// Index of the direction named `name` among `directions`, or the list of the known
/// names (comma-separated) for the error message.
pub fn find_direction(directions: &[FaultDirection], name: &str) -> Result<usize, String> {
    directions
        .iter()
        .position(|d| d.name == name)
        .ok_or_else(|| {
            directions
                .iter()
                .map(|d| d.name.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        })
}

impl Interval {
    /// (−∞, ∞).
    pub fn unbounded() -> Self {
        Self {
            low: f64::NEG_INFINITY,
            high: f64::INFINITY,
        }
    }

    /// Whether low < δ < high.
    pub fn contains(&self, delta: f64) -> bool {
        self.low < delta && delta < self.high
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper() -> StateSpace {
        crate::numeric::model::paper_model()
    }

    #[test]
    fn paper_stable_interval_is_minus_1_3_to_0_45() {
        let model = paper();
        let dir = FaultDirection::a_row1(&model).unwrap();
        let iv = dir.stable_interval(&model, 100.0).unwrap();
        // Exact: at δ = 0.45 an eigenvalue is 1; at δ = −1.3 a complex pair has |λ| = 1.
        assert!((iv.low + 1.3).abs() < 1e-9, "{iv:?}");
        assert!((iv.high - 0.45).abs() < 1e-9, "{iv:?}");
        assert!(iv.contains(0.44) && !iv.contains(0.46) && !iv.contains(-1.31));
    }

    #[test]
    fn b_and_c_faults_keep_stability() {
        let model = paper();
        let dir = FaultDirection::new(
            "b1",
            FaultTarget::B,
            DMatrix::from_element(2, 1, 1.0),
            &model,
        )
        .unwrap();
        assert_eq!(
            dir.stable_interval(&model, 10.0).unwrap(),
            Interval::unbounded()
        );
        let wrong = FaultDirection::new("c", FaultTarget::C, DMatrix::zeros(2, 2), &model);
        assert!(matches!(wrong, Err(ModelError::Shape { .. })));
    }

    #[test]
    fn apply_adds_delta_times_e() {
        let model = paper();
        let dir = FaultDirection::a_row1(&model).unwrap();
        let f = dir.apply(&model, 0.2).unwrap();
        assert!((f.a()[(0, 0)] - 0.0).abs() < 1e-15 && (f.a()[(0, 1)] - 0.5).abs() < 1e-15);
        let h = f.markov(2);
        assert!((h.h[2][(0, 0)] - (-1.2 + 0.2)).abs() < 1e-15);
    }

    #[test]
    fn apply_reports_what_it_cannot_build() {
        let model = paper();
        let dir = FaultDirection::a_row1(&model).unwrap();
        let err = dir.apply(&model, f64::NAN).unwrap_err();
        assert!(
            matches!(err, ModelError::NonFinite { row: 0, col: 0, .. }),
            "{err}"
        );
        assert!(err.to_string().contains("a_row1"), "{err}");
        // A finite δ whose δ·E overflows (E = 2 on A(0, 0)).
        let twice = FaultDirection::new(
            "a11x2",
            FaultTarget::A,
            DMatrix::from_row_slice(2, 2, &[2.0, 0.0, 0.0, 0.0]),
            &model,
        )
        .unwrap();
        let err = twice.apply(&model, f64::MAX).unwrap_err();
        assert!(matches!(err, ModelError::NonFinite { .. }), "{err}");
        // A direction made for a three-state model does not fit the paper's.
        let wrong = FaultDirection {
            name: "a3".into(),
            target: FaultTarget::A,
            e: DMatrix::identity(3, 3),
        };
        assert!(matches!(
            wrong.apply(&model, 0.1),
            Err(ModelError::Shape {
                got_rows: 3,
                want_rows: 2,
                ..
            })
        ));
    }
}
