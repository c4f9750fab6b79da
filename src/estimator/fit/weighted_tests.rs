//! The generalised least-squares fit ([`MarkovFitter::with_weights`]).

use super::*;
use crate::numeric::excitation::Excitation;
use crate::numeric::ident::{IdentSettings, Identifier, Order};
use crate::numeric::model::paper_model;
use crate::numeric::sim::{Noise, Plant, random_stable_model};
use crate::numeric::window::SampleRows;

/// ĥ_1..ĥ_K of `markov`, flat as [`FitWeights::reference`].
fn flat(markov: &Markov, k_max: usize) -> Vec<f64> {
    markov.h[1..=k_max]
        .iter()
        .flat_map(|h| h.as_slice().iter().copied())
        .collect()
}

#[test]
fn identity_weights_about_the_nominal_are_the_plain_fit() {
    // W = I and μ = h(0): the same δ̂ and ssr (A by LM, B/C in closed form), only ν
    // differs (N − 1 = 7 against n(m+l) − 1 = 3), and the stderr with it.
    let model = paper_model();
    let m = |r: usize, c: usize, v: &[f64]| DMatrix::from_row_slice(r, c, v);
    let dirs = vec![
        FaultDirection::a_row1(&model).unwrap(),
        FaultDirection::new("b2", FaultTarget::B, m(2, 1, &[0.0, 1.0]), &model).unwrap(),
    ];
    let ranges = [(-1.3, 0.45), (-1.0, 1.0)];
    let k = 8;
    let mut plain = MarkovFitter::new(&model, &dirs, &ranges, k).unwrap();
    let weights = FitWeights {
        k_max: k,
        reference: plain.nominal_h.clone(),
        whitening: (0..k)
            .map(|i| (0..k).map(|j| f64::from(u8::from(i == j))).collect())
            .collect(),
        windows: 0,
        source: "identity".into(),
    };
    let mut weighted = plain.clone().with_weights(&weights).unwrap();
    assert!(weighted.is_weighted() && weighted.dof() == 7 && plain.dof() == 3);
    let mut id = Identifier::new(IdentSettings::new(1, 1, 4, 100, Order::Fixed(2))).unwrap();
    for trial in 0..12u64 {
        let d = (trial % 2) as usize;
        let delta = [0.3, -0.4, 0.1][(trial / 2 % 3) as usize];
        let mut plant = Plant::new(
            model.clone(),
            dirs.clone(),
            Excitation::uniform(-0.5, 0.5),
            Noise::measurement(0.01),
            trial,
        )
        .unwrap();
        plant.set_fault(&dirs[d].name, delta).unwrap();
        let data = plant.run(id.window_len());
        let markov = id
            .identify(&SampleRows::new(1, 1, &data))
            .unwrap()
            .model
            .markov(k);
        let (a, b) = (plain.fit(&markov).to_vec(), weighted.fit(&markov).to_vec());
        for (a, b) in a.iter().zip(&b) {
            assert!(
                (a.delta - b.delta).abs() <= 1e-9 * a.delta.abs().max(1.0),
                "{a:?} {b:?}"
            );
            assert!((a.ssr - b.ssr).abs() <= 1e-9 * a.ssr + 1e-24, "{a:?} {b:?}");
        }
    }
}

#[test]
fn the_reference_takes_a_healthy_offset_out() {
    // ĥ = h(0) + b + δ g: the plain fit reads the offset b as a fault, the weighted one
    // with μ = h(0) + b recovers δ exactly.
    let model = random_stable_model(3, 2, 2, 11);
    let e = DMatrix::from_row_slice(2, 3, &[0.0, 0.0, 0.0, 1.0, 1.0, 1.0]);
    let dir = FaultDirection::new("c2", FaultTarget::C, e, &model).unwrap();
    let k = 6;
    let mut plain =
        MarkovFitter::new(&model, std::slice::from_ref(&dir), &[(-1.0, 1.0)], k).unwrap();
    let count = k * 4;
    let offset: Vec<f64> = (0..count).map(|i| 1e-3 * ((i * 7) % 5) as f64).collect();
    let reference: Vec<f64> = plain
        .nominal_h
        .iter()
        .zip(&offset)
        .map(|(h, b)| h + b)
        .collect();
    let g = plain.slope[0].clone().unwrap();
    let weights = FitWeights {
        k_max: k,
        reference: reference.clone(),
        whitening: (0..count)
            .map(|i| {
                (0..count)
                    .map(|j| if i == j { 100.0 } else { 0.0 })
                    .collect()
            })
            .collect(),
        windows: 0,
        source: "test".into(),
    };
    let mut weighted = plain.clone().with_weights(&weights).unwrap();
    let delta = 0.123;
    let mut markov = Markov::new(2, 2, k);
    for kk in 0..k {
        for (q, v) in markov.h[kk + 1].as_mut_slice().iter_mut().enumerate() {
            let i = kk * 4 + q;
            *v = reference[i] + delta * g[i];
        }
    }
    let w = weighted.fit(&markov)[0];
    assert!((w.delta - delta).abs() < 1e-12 && w.ssr < 1e-20, "{w:?}");
    let p = plain.fit(&markov)[0];
    assert!((p.delta - delta).abs() > 1e-4 && p.ssr > 1e-8, "{p:?}");
}

#[test]
fn weights_that_do_not_fit_are_refused() {
    let model = paper_model();
    let dir = FaultDirection::a_row1(&model).unwrap();
    let plain = MarkovFitter::new(&model, &[dir], &[(-1.3, 0.45)], 8).unwrap();
    let good = FitWeights {
        k_max: 8,
        reference: vec![0.0; 8],
        whitening: vec![vec![1.0; 8]],
        windows: 1,
        source: String::new(),
    };
    assert!(plain.clone().with_weights(&good).is_ok());
    let cases = [
        (
            FitWeights {
                k_max: 4,
                ..good.clone()
            },
            "K = 4",
        ),
        (
            FitWeights {
                reference: vec![0.0; 7],
                ..good.clone()
            },
            "7 numbers",
        ),
        (
            FitWeights {
                whitening: vec![],
                ..good.clone()
            },
            "at least one row",
        ),
        (
            FitWeights {
                whitening: vec![vec![1.0; 3]],
                ..good.clone()
            },
            "at least one row",
        ),
        (
            FitWeights {
                reference: vec![f64::NAN; 8],
                ..good.clone()
            },
            "not finite",
        ),
    ];
    for (w, want) in cases {
        let e = plain.clone().with_weights(&w).unwrap_err().to_string();
        assert!(e.contains(want), "want '{want}' in: {e}");
    }
}

/// A two-output plant whose second output is in other units (1000 times smaller, with
/// noise 1000 times smaller), its sensor and actuator gain directions, and i = 4, j = 100.
struct Units {
    model: StateSpace,
    dirs: Vec<FaultDirection>,
    noise: Noise,
    id: Identifier,
    k: usize,
}

impl Units {
    fn new() -> Self {
        let base = random_stable_model(2, 1, 2, 3);
        let mut c = base.c().clone();
        c.row_mut(1).scale_mut(1e-3);
        let model =
            StateSpace::new(base.a().clone(), base.b().clone(), c, base.d().clone()).unwrap();
        let row = |r: usize| {
            let mut e = DMatrix::zeros(2, 2);
            e.row_mut(r).copy_from(&model.c().row(r));
            e
        };
        let dirs = vec![
            FaultDirection::new("sensor_y1", FaultTarget::C, row(0), &model).unwrap(),
            FaultDirection::new("sensor_y2", FaultTarget::C, row(1), &model).unwrap(),
            FaultDirection::new("actuator_u1", FaultTarget::B, model.b().clone(), &model).unwrap(),
        ];
        Self {
            model,
            dirs,
            noise: Noise::per_output(&[1e-2, 1e-5]),
            id: Identifier::new(IdentSettings::new(1, 2, 4, 100, Order::Fixed(2))).unwrap(),
            k: 8,
        }
    }

    /// ĥ of a fresh window with δ along direction `d` (None: healthy).
    fn window(&mut self, fault: Option<(usize, f64)>, seed: u64) -> Markov {
        let mut plant = Plant::new(
            self.model.clone(),
            self.dirs.clone(),
            Excitation::uniform(-0.5, 0.5),
            self.noise.clone(),
            seed,
        )
        .unwrap();
        if let Some((d, delta)) = fault {
            plant.set_fault(&self.dirs[d].name, delta).unwrap();
        }
        let data = plant.run(2 * self.id.window_len());
        let rows = &data[3 * self.id.window_len()..];
        self.id
            .identify(&SampleRows::new(1, 2, rows))
            .unwrap()
            .model
            .markov(self.k)
    }

    fn fitters(&mut self) -> (MarkovFitter, MarkovFitter) {
        let ranges = vec![(-0.5, 0.5); 3];
        let plain = MarkovFitter::new(&self.model, &self.dirs, &ranges, self.k).unwrap();
        let mut healthy = Vec::new();
        for seed in 0..600 {
            let markov = self.window(None, 10_000 + seed);
            healthy.extend(flat(&markov, self.k));
        }
        let count = self.k * 2;
        let weights = FitWeights::estimate(&healthy, count, self.k, 2 * 3, 1e-12, "test").unwrap();
        assert_eq!(weights.rank(), 6, "n(m+l) = 6 eigenpairs");
        let weighted = plain.clone().with_weights(&weights).unwrap();
        (plain, weighted)
    }
}

#[test]
fn weighted_isolation_sees_the_small_valued_output() {
    // A 10 % gain of the small-valued output's sensor: in the plant's units its change of
    // h is 1e-4 of the first output's noise, so the plain fit's residuals cannot tell the
    // directions apart; whitened, each entry counts by its own noise.
    let mut u = Units::new();
    let (mut plain, mut weighted) = u.fitters();
    let (mut right_plain, mut right_weighted, trials) = (0usize, 0usize, 60u64);
    for t in 0..trials {
        let delta = if t % 2 == 0 { 0.1 } else { -0.1 };
        let markov = u.window(Some((1, delta)), t);
        right_plain += usize::from(isolate(plain.fit(&markov)).winner == 1);
        let fits = weighted.fit(&markov);
        right_weighted += usize::from(isolate(fits).winner == 1);
        assert!(
            (fits[1].delta - delta).abs() < 0.03,
            "trial {t}: {:?}",
            fits[1]
        );
    }
    assert!(
        right_weighted as u64 >= trials * 95 / 100,
        "weighted: {right_weighted} of {trials} right"
    );
    assert!(
        right_plain as u64 <= trials * 70 / 100,
        "plain: {right_plain} of {trials} right (the weighting would show nothing)"
    );
}

#[test]
fn weighted_stderr_covers_and_healthy_windows_are_unbiased() {
    // Coverage of δ̂ ± 2·stderr along each direction (δ uniform in ±0.3) at least 0.93;
    // on fresh healthy windows, the median δ̂ of every direction within 0.5 stderr of 0.
    let mut u = Units::new();
    let (_, mut weighted) = u.fitters();
    let trials = 150;
    for d in 0..3 {
        let mut covered = 0;
        for t in 0..trials {
            let delta = -0.3 + 0.6 * (t as f64 + 0.5) / trials as f64;
            let markov = u.window(Some((d, delta)), 50_000 + 1000 * d as u64 + t as u64);
            let f = weighted.fit(&markov)[d];
            covered += usize::from((f.delta - delta).abs() <= 2.0 * f.stderr);
        }
        let coverage = covered as f64 / trials as f64;
        assert!(coverage >= 0.93, "direction {d}: coverage {coverage}");
    }
    let mut z: Vec<Vec<f64>> = vec![Vec::new(); 3];
    for t in 0..150 {
        let markov = u.window(None, 90_000 + t);
        for (d, f) in weighted.fit(&markov).iter().enumerate() {
            z[d].push(f.delta / f.stderr);
        }
    }
    for (d, z) in z.iter_mut().enumerate() {
        z.sort_by(f64::total_cmp);
        let median = z[z.len() / 2];
        assert!(
            median.abs() <= 0.5,
            "direction {d}: median δ̂/stderr {median}"
        );
    }
}

#[test]
fn the_whitening_does_not_depend_on_units_and_skips_noise_free_windows() {
    // Samples of rank 3 in 6 numbers (plus a little full-rank noise), and the same with
    // the entries in other units: the whitened length of any vector is the same.
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let units = [1.0, 1e-4, 1e3, 1.0, 1e-6, 10.0];
    let basis: Vec<[f64; 6]> = (0..3)
        .map(|_| std::array::from_fn(|_| rng.random_range(-1.0..1.0)))
        .collect();
    let (mut a, mut b) = (Vec::new(), Vec::new());
    for _ in 0..400 {
        let c: [f64; 3] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
        for i in 0..6 {
            let x = (0..3).map(|q| c[q] * basis[q][i]).sum::<f64>()
                + 1e-3 * rng.random_range(-1.0..1.0);
            a.push(x);
            b.push(x * units[i]);
        }
    }
    let wa = FitWeights::estimate(&a, 6, 3, 3, 0.0, "").unwrap();
    let wb = FitWeights::estimate(&b, 6, 3, 3, 0.0, "").unwrap();
    assert_eq!((wa.rank(), wb.rank()), (3, 3));
    let length = |w: &FitWeights, x: &[f64]| -> f64 {
        w.whitening
            .iter()
            .map(|row| row.iter().zip(x).map(|(r, v)| r * v).sum::<f64>().powi(2))
            .sum()
    };
    for _ in 0..5 {
        let x: [f64; 6] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
        let y: Vec<f64> = x.iter().zip(&units).map(|(v, u)| v * u).collect();
        let (la, lb) = (length(&wa, &x), length(&wb, &y));
        assert!((la - lb).abs() <= 1e-6 * la, "{la} vs {lb}");
    }
    // Healthy windows that do not spread beyond the floor give no weights.
    let flat: Vec<f64> = (0..60).map(|i| f64::from(i % 6)).collect();
    assert!(FitWeights::estimate(&flat, 6, 1, 3, 1e-9, "").is_none());
    assert!(FitWeights::estimate(&a[..6], 6, 1, 3, 0.0, "").is_none());
}
