//! Levenberg–Marquardt training of an [`Mlp`], after MATLAB's `trainlm`: Nguyen–Widrow
//! initialisation, the analytic Jacobian J = ∂e/∂θ, μ adaptation and early stopping on a
//! held-out validation set. Notation as in the [`crate::numeric::nn`] module table.

use nalgebra::{DMatrix, DVector};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use super::mlp::{MinMax, dot};
use super::{EpochRecord, Mlp, NnError, StopReason, TrainConfig, TrainReport};

/// Fewest training patterns left after the validation split.
const MIN_TRAIN: usize = 2;

/// Floor on μ after successful steps (as `trainlm`), so that μI never vanishes and
/// JᵀJ + μI stays positive definite when there are fewer patterns than parameters.
const MU_MIN: f64 = 1e-20;

/// Layer sizes K, H, q and the layout of θ = [W1 row-major, b1, W2 row-major, b2].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Shape {
    k: usize,
    h: usize,
    q: usize,
}

impl Shape {
    /// Length of θ: H(K+1) + q(H+1).
    fn len(self) -> usize {
        self.h * (self.k + 1) + self.q * (self.h + 1)
    }

    /// Offsets of b1, W2 and b2 in θ (W1 starts at 0).
    fn offsets(self) -> (usize, usize, usize) {
        let b1 = self.h * self.k;
        let w2 = b1 + self.h;
        (b1, w2, w2 + self.q * self.h)
    }
}

/// Scaled patterns, row-major: x is n×K, t is n×q.
struct Patterns {
    x: Vec<f64>,
    t: Vec<f64>,
    n: usize,
}

impl Patterns {
    fn gather(
        inputs: &[Vec<f64>],
        targets: &[Vec<f64>],
        idx: &[usize],
        sx: &MinMax,
        st: &MinMax,
    ) -> Self {
        let scale = |rows: &[Vec<f64>], s: &MinMax| -> Vec<f64> {
            idx.iter()
                .flat_map(|&p| rows[p].iter().enumerate().map(|(i, &v)| s.forward(i, v)))
                .collect()
        };
        Self {
            x: scale(inputs, sx),
            t: scale(targets, st),
            n: idx.len(),
        }
    }
}

/// a = tanh(W1 x + b1).
fn hidden(s: Shape, theta: &[f64], x: &[f64], a: &mut [f64]) {
    let (b1, _, _) = s.offsets();
    for (j, a_j) in a.iter_mut().enumerate() {
        let w_j = &theta[j * s.k..(j + 1) * s.k];
        *a_j = (theta[b1 + j] + dot(w_j, x)).tanh();
    }
}

/// Residuals e = t − ŷ into `e` (pattern-major, n·q entries); returns their mse.
fn residuals(s: Shape, theta: &[f64], d: &Patterns, e: &mut [f64]) -> f64 {
    let (_, w2, b2) = s.offsets();
    let mut a = vec![0.0; s.h];
    for p in 0..d.n {
        hidden(s, theta, &d.x[p * s.k..(p + 1) * s.k], &mut a);
        for o in 0..s.q {
            let w_o = &theta[w2 + o * s.h..w2 + (o + 1) * s.h];
            let y_o = theta[b2 + o] + dot(w_o, &a);
            e[p * s.q + o] = d.t[p * s.q + o] - y_o;
        }
    }
    dot(e, e) / e.len() as f64
}

/// J = ∂e/∂θ into `jac` ((n·q) × len θ), row p·q + o. With d_j = W2_oj (1 − a_j²):
/// ∂e_o/∂W1_ji = −d_j x_i, ∂e_o/∂b1_j = −d_j, ∂e_o/∂W2_oj = −a_j, ∂e_o/∂b2_o = −1.
fn jacobian(s: Shape, theta: &[f64], d: &Patterns, jac: &mut DMatrix<f64>) {
    let (b1, w2, b2) = s.offsets();
    let mut a = vec![0.0; s.h];
    jac.fill(0.0);
    for p in 0..d.n {
        let x = &d.x[p * s.k..(p + 1) * s.k];
        hidden(s, theta, x, &mut a);
        for o in 0..s.q {
            let r = p * s.q + o;
            for (j, a_j) in a.iter().enumerate() {
                let d_j = theta[w2 + o * s.h + j] * (1.0 - a_j * a_j);
                for (i, x_i) in x.iter().enumerate() {
                    jac[(r, j * s.k + i)] = -d_j * x_i;
                }
                jac[(r, b1 + j)] = -d_j;
                jac[(r, w2 + o * s.h + j)] = -a_j;
            }
            jac[(r, b2 + o)] = -1.0;
        }
    }
}

/// Nguyen–Widrow hidden layer for inputs in [-1, 1]: rows of W1 random with norm
/// 0.7·H^(1/K), b1 spread evenly over [-mag, mag]; W2 uniform in [-0.5, 0.5], b2 = 0.
fn init(s: Shape, rng: &mut ChaCha8Rng) -> Vec<f64> {
    let mut theta = vec![0.0; s.len()];
    let (b1, w2, b2) = s.offsets();
    let mag = 0.7 * (s.h as f64).powf(1.0 / s.k as f64);
    for j in 0..s.h {
        let row = &mut theta[j * s.k..(j + 1) * s.k];
        row.iter_mut().for_each(|w| *w = rng.sample(StandardNormal));
        let norm = dot(row, row).sqrt();
        if norm > 0.0 {
            row.iter_mut().for_each(|w| *w *= mag / norm);
        } else {
            row[0] = mag;
        }
        let spread = if s.h == 1 {
            0.0
        } else {
            2.0 * j as f64 / (s.h - 1) as f64 - 1.0
        };
        theta[b1 + j] = mag * spread * theta[j * s.k].signum();
    }
    theta[w2..b2]
        .iter_mut()
        .for_each(|w| *w = rng.random_range(-0.5..0.5));
    theta
}

/// Checks counts, lengths and finiteness; returns (K, q).
fn check_data(inputs: &[Vec<f64>], targets: &[Vec<f64>]) -> Result<(usize, usize), NnError> {
    if inputs.len() != targets.len() {
        return Err(NnError::CountMismatch {
            inputs: inputs.len(),
            targets: targets.len(),
        });
    }
    if inputs.len() < MIN_TRAIN {
        return Err(NnError::TooFewPatterns {
            got: inputs.len(),
            need: MIN_TRAIN,
        });
    }
    let mut dims = [0; 2];
    for (dim, (what, rows)) in dims
        .iter_mut()
        .zip([("inputs", inputs), ("targets", targets)])
    {
        let want = rows[0].len();
        if want == 0 {
            return Err(NnError::NoFeatures { what });
        }
        for (pattern, row) in rows.iter().enumerate() {
            if row.len() != want {
                return Err(NnError::Dimension {
                    what,
                    pattern,
                    got: row.len(),
                    want,
                });
            }
            if let Some(feature) = row.iter().position(|v| !v.is_finite()) {
                return Err(NnError::NonFinite {
                    what,
                    pattern,
                    feature,
                });
            }
        }
        *dim = want;
    }
    Ok((dims[0], dims[1]))
}

impl Mlp {
    fn from_theta(s: Shape, theta: &[f64], input_scaling: MinMax, target_scaling: MinMax) -> Self {
        let (b1, w2, b2) = s.offsets();
        Mlp {
            input_scaling,
            target_scaling,
            hidden_weights: theta[..b1].chunks(s.k).map(<[f64]>::to_vec).collect(),
            hidden_biases: theta[b1..w2].to_vec(),
            output_weights: theta[w2..b2].chunks(s.h).map(<[f64]>::to_vec).collect(),
            output_biases: theta[b2..].to_vec(),
        }
    }
}

/// Trains a K:H:q network on `inputs` (patterns of K values) and `targets` (patterns of q
/// values), calling `on_epoch` after every epoch.
///
/// The scalers are fitted on all the patterns given (as MATLAB's processing functions,
/// which run before the data division). A seeded shuffle holds out
/// round(P · `validation_fraction`) patterns (at least one when the fraction is > 0) for
/// validation. Each epoch solves (JᵀJ + μI) δ = Jᵀe by Cholesky and tries θ − δ (the
/// Gauss–Newton step for J = ∂e/∂θ): μ is divided by `mu_dec` when the training mse falls
/// (down to 1e-20) and multiplied by `mu_inc` until it does. The returned network is the
/// one with the best validation mse, or the last one without validation; the report's mse
/// values are on the scaled targets. Fewer patterns than parameters is allowed: μI keeps
/// the step regularised.
///
/// Its ~95 lines are the epoch loop of the algorithm above, kept whole so that μ, the
/// best network and the stop rule read in one place (the step and the split are
/// `Trial::step` and `Split`).
///
/// # Errors
/// [`NnError::Config`] for a bad `config`; [`NnError::CountMismatch`],
/// [`NnError::NoFeatures`], [`NnError::Dimension`] or [`NnError::NonFinite`] for bad data;
/// [`NnError::TooFewPatterns`] when fewer than 2 training patterns remain after the split.
pub fn train(
    inputs: &[Vec<f64>],
    targets: &[Vec<f64>],
    config: &TrainConfig,
    mut on_epoch: impl FnMut(&EpochRecord),
) -> Result<(Mlp, TrainReport), NnError> {
    config.validate()?;
    let (k, q) = check_data(inputs, targets)?;
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let Split {
        train: train_set,
        val: val_set,
        sx,
        st,
    } = Split::shuffled(inputs, targets, config.validation_fraction, &mut rng)?;
    let (n_train, n_val) = (train_set.n, val_set.n);
    let s = Shape {
        k,
        h: config.hidden,
        q,
    };
    let mut theta = init(s, &mut rng);

    let mut e = vec![0.0; n_train * q];
    let mut e_trial = e.clone();
    let mut e_val = vec![0.0; n_val * q];
    let mut jac = DMatrix::zeros(n_train * q, s.len());
    let mut mse = residuals(s, &theta, &train_set, &mut e);
    let mut train_mse = vec![mse];
    let mut val_mse = Vec::new();
    if n_val > 0 {
        val_mse.push(residuals(s, &theta, &val_set, &mut e_val));
    }
    let mut best = (
        0,
        theta.clone(),
        val_mse.first().copied().unwrap_or(f64::INFINITY),
    );
    let (mut mu, mut epoch, mut fails) = (config.mu_init, 0, 0);

    let (stop, gradient_norm) = loop {
        jacobian(s, &theta, &train_set, &mut jac);
        let g = jac.tr_mul(&DVector::from_column_slice(&e));
        let g_norm = g.norm();
        if let Some(stop) = stop_reason(config, mse, g_norm, fails, epoch) {
            break (stop, g_norm);
        }
        let jtj = jac.tr_mul(&jac);
        let trial = Trial {
            s,
            train: &train_set,
            e_trial: &mut e_trial,
        };
        match trial.step(config, &jtj, &g, &theta, mse, &mut mu) {
            Some((next, mse_next)) => {
                (theta, mse) = (next, mse_next);
                std::mem::swap(&mut e, &mut e_trial);
            }
            None => break (StopReason::MuMax, g_norm),
        }
        epoch += 1;
        train_mse.push(mse);
        let v = (n_val > 0).then(|| residuals(s, &theta, &val_set, &mut e_val));
        if let Some(v) = v {
            val_mse.push(v);
            if v < best.2 {
                best = (epoch, theta.clone(), v);
                fails = 0;
            } else {
                fails += 1;
            }
        }
        on_epoch(&EpochRecord {
            epoch,
            train_mse: mse,
            val_mse: v,
            mu,
        });
    };

    if n_val == 0 {
        best = (epoch, theta, mse);
    }
    let report = TrainReport {
        epochs: epoch,
        train_mse,
        val_mse,
        best_epoch: best.0,
        final_mu: mu,
        gradient_norm,
        n_train,
        n_validation: n_val,
        stop,
    };
    Ok((Mlp::from_theta(s, &best.1, sx, st), report))
}

/// Patterns held out for validation: the fraction of `p`, at least 1 when it is > 0.
fn validation_count(p: usize, fraction: f64) -> usize {
    if fraction > 0.0 {
        ((p as f64 * fraction).round() as usize).max(1)
    } else {
        0
    }
}

/// The training and validation patterns, scaled to [−1, 1] by the min–max of all data.
struct Split {
    train: Patterns,
    val: Patterns,
    sx: MinMax,
    st: MinMax,
}

impl Split {
    /// Shuffle the patterns with `rng` and hold out `fraction` of them for validation.
    ///
    /// # Errors
    /// [`NnError::TooFewPatterns`] when fewer than 2 training patterns remain.
    fn shuffled(
        inputs: &[Vec<f64>],
        targets: &[Vec<f64>],
        fraction: f64,
        rng: &mut ChaCha8Rng,
    ) -> Result<Self, NnError> {
        let p = inputs.len();
        let n_val = validation_count(p, fraction);
        let n_train = p.saturating_sub(n_val);
        if n_train < MIN_TRAIN {
            return Err(NnError::TooFewPatterns {
                got: n_train,
                need: MIN_TRAIN,
            });
        }
        let mut order: Vec<usize> = (0..p).collect();
        order.shuffle(rng);
        let (val_idx, train_idx) = order.split_at(n_val);
        let (sx, st) = (MinMax::fit(inputs), MinMax::fit(targets));
        Ok(Split {
            train: Patterns::gather(inputs, targets, train_idx, &sx, &st),
            val: Patterns::gather(inputs, targets, val_idx, &sx, &st),
            sx,
            st,
        })
    }
}

/// Why training stops before this epoch's step, if it does.
fn stop_reason(
    config: &TrainConfig,
    mse: f64,
    g_norm: f64,
    fails: usize,
    epoch: usize,
) -> Option<StopReason> {
    if mse <= config.goal {
        Some(StopReason::Goal)
    } else if g_norm < config.min_grad {
        Some(StopReason::MinGradient)
    } else if fails >= config.max_fail {
        Some(StopReason::ValidationStop)
    } else if epoch >= config.max_epochs {
        Some(StopReason::MaxEpochs)
    } else {
        None
    }
}

/// One Levenberg–Marquardt step's trials on the training set.
struct Trial<'a> {
    s: Shape,
    train: &'a Patterns,
    /// The residuals of the last trial (of the accepted one when `step` returns it).
    e_trial: &'a mut Vec<f64>,
}

impl Trial<'_> {
    /// Solve (JᵀJ + μI) Δ = g for growing μ until θ − Δ lowers the mse; returns the new
    /// θ and its mse, with μ lowered for the next step, or `None` once μ passes μmax.
    fn step(
        self,
        config: &TrainConfig,
        jtj: &DMatrix<f64>,
        g: &DVector<f64>,
        theta: &[f64],
        mse: f64,
        mu: &mut f64,
    ) -> Option<(Vec<f64>, f64)> {
        while *mu <= config.mu_max {
            let mut m = jtj.clone();
            for i in 0..m.nrows() {
                m[(i, i)] += *mu;
            }
            if let Some(chol) = m.cholesky() {
                let delta = chol.solve(g);
                let trial: Vec<f64> = theta.iter().zip(delta.iter()).map(|(t, d)| t - d).collect();
                let mse_trial = residuals(self.s, &trial, self.train, self.e_trial);
                // A NaN mse compares false and counts as a failed step.
                if mse_trial < mse {
                    *mu = (*mu / config.mu_dec).max(MU_MIN);
                    return Some((trial, mse_trial));
                }
            }
            *mu *= config.mu_inc;
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn random_patterns(s: Shape, n: usize, rng: &mut ChaCha8Rng) -> Patterns {
        let mut u = |len| {
            (0..len)
                .map(|_| rng.random_range(-1.0..1.0))
                .collect::<Vec<f64>>()
        };
        Patterns {
            x: u(n * s.k),
            t: u(n * s.q),
            n,
        }
    }

    #[test]
    fn jacobian_matches_central_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for q in [1, 2] {
            let s = Shape { k: 3, h: 4, q };
            let theta: Vec<f64> = (0..s.len()).map(|_| rng.sample(StandardNormal)).collect();
            let d = random_patterns(s, 5, &mut rng);
            let mut jac = DMatrix::zeros(d.n * q, s.len());
            jacobian(s, &theta, &d, &mut jac);
            let (mut e_plus, mut e_minus) = (vec![0.0; d.n * q], vec![0.0; d.n * q]);
            let h = 1e-6;
            for c in 0..s.len() {
                let mut th = theta.clone();
                th[c] = theta[c] + h;
                residuals(s, &th, &d, &mut e_plus);
                th[c] = theta[c] - h;
                residuals(s, &th, &d, &mut e_minus);
                for r in 0..d.n * q {
                    let fd = (e_plus[r] - e_minus[r]) / (2.0 * h);
                    // Central differences: O(h²) ≈ 1e-12 truncation plus ≈ ε/h ≈ 1e-10 rounding.
                    let tol = 1e-6 * jac[(r, c)].abs().max(1.0);
                    assert!(
                        (jac[(r, c)] - fd).abs() < tol,
                        "q={q} J[{r},{c}] = {} vs {fd}",
                        jac[(r, c)]
                    );
                }
            }
        }
    }

    /// The paper's plant A = [[-0.2+δ, 0.3+δ], [1, 0]], B = [1, 0]ᵀ, C = [1, -1]:
    /// h_k(δ) = C A^(k-1) B for k = 1..=5 (h_1 = 1 is constant, h_2 = -1.2 + δ).
    fn markov(delta: f64) -> Vec<f64> {
        let a = [[-0.2 + delta, 0.3 + delta], [1.0, 0.0]];
        let mut v = [1.0, 0.0];
        (0..5)
            .map(|_| {
                let h = v[0] - v[1];
                v = [
                    a[0][0] * v[0] + a[0][1] * v[1],
                    a[1][0] * v[0] + a[1][1] * v[1],
                ];
                h
            })
            .collect()
    }

    /// δ on a grid of `n` points over [-1, 0.4] (inside the stable interval (-1.3, 0.45)).
    fn grid(n: usize) -> Vec<f64> {
        (0..n)
            .map(|i| -1.0 + 1.4 * i as f64 / (n - 1) as f64)
            .collect()
    }

    fn data(n: usize) -> (Vec<Vec<f64>>, Vec<Vec<f64>>) {
        let d = grid(n);
        (
            d.iter().map(|&d| markov(d)).collect(),
            d.iter().map(|&d| vec![d]).collect(),
        )
    }

    #[test]
    fn fits_fault_magnitude_from_markov_parameters() {
        let (x, t) = data(60);
        let mut calls = 0;
        let (mlp, report) = train(&x, &t, &TrainConfig::default(), |_| calls += 1).unwrap();
        assert_eq!(calls, report.epochs);
        assert_eq!((report.n_train, report.n_validation), (51, 9));
        let max_err = grid(200)
            .iter()
            .map(|&d| (mlp.predict(&markov(d))[0] - d).abs())
            .fold(0.0, f64::max);
        eprintln!(
            "epochs {} stop {:?} best {} max err {max_err:e}",
            report.epochs, report.stop, report.best_epoch
        );
        assert!(
            report.epochs <= 1000 && report.stop != StopReason::MuMax,
            "{report:?}"
        );
        // Measured 3.2e-7 for seed 0 and at most 1.5e-5 over seeds 0..20 (1000 epochs or a
        // validation stop); 1e-4 leaves margin for libm tanh differences across platforms.
        assert!(max_err < 1e-4, "held-out max error {max_err}");
    }

    #[test]
    fn without_validation_returns_last_network_and_scaled_mse() {
        let (x, t) = data(20);
        let config = TrainConfig {
            validation_fraction: 0.0,
            max_epochs: 30,
            ..TrainConfig::default()
        };
        let (mlp, report) = train(&x, &t, &config, |_| {}).unwrap();
        assert!(report.val_mse.is_empty());
        assert_eq!(
            (report.best_epoch, report.train_mse.len()),
            (report.epochs, report.epochs + 1)
        );
        // Report mse is on targets scaled by 2/(max − min) = 2/1.4.
        let mse: f64 = x
            .iter()
            .zip(&t)
            .map(|(x, t)| (mlp.predict(x)[0] - t[0]).powi(2))
            .sum::<f64>()
            / 20.0;
        let scaled = mse * (2.0f64 / 1.4).powi(2);
        // Same sums via scaled and unscaled arithmetic: agreement to rounding.
        assert!((scaled - report.train_mse[report.epochs]).abs() <= 1e-9 * scaled.max(1e-12));
    }

    #[test]
    fn same_seed_same_result_other_seed_other_start() {
        let (x, t) = data(30);
        let config = TrainConfig {
            max_epochs: 40,
            seed: 7,
            ..TrainConfig::default()
        };
        let (mut rec1, mut rec2) = (Vec::new(), Vec::new());
        let (m1, r1) = train(&x, &t, &config, |r| rec1.push(*r)).unwrap();
        let (m2, r2) = train(&x, &t, &config, |r| rec2.push(*r)).unwrap();
        assert_eq!((&m1, &r1, &rec1), (&m2, &r2, &rec2));
        let s = Shape { k: 5, h: 10, q: 1 };
        let init_of = |seed| init(s, &mut ChaCha8Rng::seed_from_u64(seed));
        assert_eq!(init_of(7), init_of(7));
        assert_ne!(init_of(7), init_of(8));
        let (m3, _) = train(&x, &t, &TrainConfig { seed: 8, ..config }, |_| {}).unwrap();
        assert_ne!(m1, m3);
    }

    #[test]
    fn nguyen_widrow_rows_have_the_right_norm() {
        let s = Shape { k: 5, h: 10, q: 1 };
        let theta = init(s, &mut ChaCha8Rng::seed_from_u64(3));
        let mag = 0.7 * 10f64.powf(0.2);
        for j in 0..s.h {
            let norm = theta[j * 5..(j + 1) * 5]
                .iter()
                .map(|w| w * w)
                .sum::<f64>()
                .sqrt();
            // Normalised then scaled: a few ulps.
            assert!((norm - mag).abs() < 1e-12);
            assert!(theta[50 + j].abs() <= mag + 1e-12);
        }
        assert_eq!((theta[50].abs(), theta[59].abs()), (mag, mag));
    }

    #[test]
    fn bad_data_gives_typed_errors() {
        let cfg = TrainConfig::default();
        let run =
            |x: &[Vec<f64>], t: &[Vec<f64>], c: &TrainConfig| train(x, t, c, |_| {}).unwrap_err();
        let (x, t) = data(10);
        let few = TrainConfig {
            validation_fraction: 0.5,
            ..cfg.clone()
        };
        assert_eq!(
            run(&x[..3], &t[..3], &few),
            NnError::TooFewPatterns { got: 1, need: 2 }
        );
        let err = run(&x[..1], &t[..1], &cfg);
        assert_eq!(err, NnError::TooFewPatterns { got: 1, need: 2 });
        assert!(err.to_string().contains("validation_fraction"), "{err}");
        assert_eq!(
            run(&x, &t[..9], &cfg),
            NnError::CountMismatch {
                inputs: 10,
                targets: 9
            }
        );
        let mut nan = x.clone();
        nan[4][2] = f64::NAN;
        let err = run(&nan, &t, &cfg);
        assert_eq!(
            err,
            NnError::NonFinite {
                what: "inputs",
                pattern: 4,
                feature: 2
            }
        );
        assert!(err.to_string().contains("pattern 4, feature 2"), "{err}");
        let mut ragged = x.clone();
        ragged[3].pop();
        let err = run(&ragged, &t, &cfg);
        assert_eq!(
            err,
            NnError::Dimension {
                what: "inputs",
                pattern: 3,
                got: 4,
                want: 5
            }
        );
        assert!(
            err.to_string()
                .contains("pattern 3 have 4 values, pattern 0 has 5"),
            "{err}"
        );
        let empty = vec![Vec::new(); 10];
        assert_eq!(
            run(&x, &empty, &cfg),
            NnError::NoFeatures { what: "targets" }
        );
        let bad = TrainConfig { hidden: 0, ..cfg };
        assert!(matches!(run(&x, &t, &bad), NnError::Config(m) if m.contains("hidden")));
    }
}
