//! Step 4 of commissioning: the gain directions (an actuator gain per input, a sensor
//! gain per output; one `gain` direction for a SISO plant), their gradients g = ∂h/∂δ,
//! and which of them the chosen window keeps.

use nalgebra::DMatrix;

use super::MARKOV;
use crate::numeric::model::StateSpace;

/// A proposed fault direction.
#[derive(Debug, Clone)]
pub struct ProposedFault {
    /// Name.
    pub name: String,
    /// What it means.
    pub meaning: String,
    /// "b" or "c".
    pub target: &'static str,
    /// E.
    pub e: DMatrix<f64>,
}

/// How well one direction is told from its nearest other.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Isolability {
    /// The nearest other kept direction.
    pub told_from: String,
    /// The smallest gain change one window tells from it ([`WindowOption::told_apart`](super::WindowOption::told_apart);
    /// ∞, null in JSON, when the two change h alike).
    pub at: f64,
}

/// Gain directions of `model`: per input a B column, per output a C row; one `gain`
/// direction for a SISO plant (the two are indistinguishable there).
pub fn propose_faults(model: &StateSpace) -> Vec<ProposedFault> {
    let (n, m, l) = (model.n_states(), model.n_inputs(), model.n_outputs());
    // Input c: B's column c; output o: C's row o (the rest zero).
    let gain = |input: bool, i: usize| {
        let (name, what, part, matrix, target) = if input {
            ("actuator_u", "input", "column", "B", "b")
        } else {
            ("sensor_y", "output", "row", "C", "c")
        };
        let e = if input {
            DMatrix::from_fn(n, m, |r, k| if k == i { model.b()[(r, k)] } else { 0.0 })
        } else {
            DMatrix::from_fn(l, n, |r, k| if r == i { model.c()[(r, k)] } else { 0.0 })
        };
        ProposedFault {
            name: format!("{name}{}", i + 1),
            meaning: format!(
                "gain of {what} {} ({part} {} of {matrix}) scaled by 1 + delta",
                i + 1,
                i + 1
            ),
            target,
            e,
        }
    };
    if m == 1 && l == 1 {
        let mut f = gain(false, 0);
        f.name = "gain".into();
        f.meaning = "loop gain scaled by 1 + delta: a sensor gain (row of C) or an actuator \
                     gain (column of B), indistinguishable in a SISO plant's h_k"
            .into();
        return vec![f];
    }
    (0..m)
        .map(|c| gain(true, c))
        .chain((0..l).map(|o| gain(false, o)))
        .collect()
}

/// g_k = ∂h_k/∂δ, k = 1..K, of a gain direction: C A^(k−1) E for a B column, E A^(k−1) B
/// for a C row (h is linear in δ along either).
pub(super) fn direction_gradient(model: &StateSpace, f: &ProposedFault) -> Vec<DMatrix<f64>> {
    let mut ak = DMatrix::identity(model.n_states(), model.n_states());
    let mut g = Vec::with_capacity(MARKOV);
    for _ in 1..=MARKOV {
        g.push(if f.target == "b" {
            model.c() * &ak * &f.e
        } else {
            &f.e * &ak * model.b()
        });
        ak = &ak * model.a();
    }
    g
}
