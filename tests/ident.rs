//! Identification: the paper's example, golden values from the independent NumPy
//! reference (scripts/golden.py), Table II, MIMO property tests, noise, bad input.

mod common;

use common::*;
use markov_fdi::numeric::excitation::PAPER_INPUTS;
use markov_fdi::numeric::fault::FaultDirection;
use markov_fdi::numeric::ident::{OrderCriterion, Scaling};
use markov_fdi::numeric::sim::{Noise, Plant, paper_model};
use markov_fdi::numeric::window::SampleRows;
use markov_fdi::{IdentError, IdentSettings, Identifier, Order, StateSpace, Window};
use nalgebra::{DMatrix, DVector};
use proptest::prelude::*;
use proptest::test_runner::{Config as PropConfig, RngAlgorithm, TestRng, TestRunner};
use rand::Rng;
use serde_json::Value;

fn paper_settings(order: Order) -> IdentSettings {
    IdentSettings::new(1, 1, 4, 16, order)
}

fn paper_data() -> Vec<f64> {
    simulate_siso(&paper_model(), &PAPER_INPUTS)
}

#[test]
fn paper_outputs_match_eq19() {
    // Eq. 19 as printed (two decimals).
    let eq19 = [
        0.00, 0.95, -0.91, 0.84, -0.56, 0.77, -0.45, 0.02, -0.58, 0.92, -0.73, 0.59, -0.16, 0.34,
        -0.30, -0.40, 0.22, 0.37, -0.03, -0.39, 0.55, -1.06, 0.67,
    ];
    let data = paper_data();
    for (k, want) in eq19.iter().enumerate() {
        // Two printed decimals plus four-decimal inputs: 0.005 is the rounding bound.
        assert!(
            (data[2 * k + 1] - want).abs() <= 0.005,
            "y({k}) = {}",
            data[2 * k + 1]
        );
    }
}

#[test]
fn paper_example_is_recovered_to_machine_precision() {
    let data = paper_data();
    let mut id = Identifier::new(paper_settings(Order::Fixed(2))).unwrap();
    let result = id.identify(&SampleRows::new(1, 1, &data)).unwrap();
    let ev = result.model.eigenvalues();
    let root = 0.31f64.sqrt(); // λ = −0.1 ± √0.31 = 0.456776…, −0.656776…
    assert!(
        (ev[0].re - (-0.1 + root)).abs() < 1e-9 && ev[0].im.abs() < 1e-9,
        "{ev:?}"
    );
    assert!(
        (ev[1].re - (-0.1 - root)).abs() < 1e-9 && ev[1].im.abs() < 1e-9,
        "{ev:?}"
    );
    assert!(result.model.d()[(0, 0)].abs() < 1e-9);
    let truth = paper_model().markov(20);
    let got = result.model.markov(20);
    let err = truth.max_abs_diff(&got, 0);
    assert!(err < 1e-9, "max Markov error {err:e}");
    // Table I's row 12 is really −0.014681 (NOTES.md), and h20 = −0.00050539.
    assert!((got.h[12][(0, 0)] + 0.014681).abs() < 5e-7);
    assert!((got.h[20][(0, 0)] + 0.00050539).abs() < 5e-9);
    let rep = &result.report;
    assert_eq!((rep.n_states, rep.r, rep.rank), (2, 10, 10));
    assert!(rep.consistency < 1e-14, "consistency {:e}", rep.consistency);
    assert!(rep.order_gap > 1e12);
    assert_eq!(rep.singular_values.len(), 16);
    let svd = rep.svd.expect("the batch path reports its SVDs");
    assert!(svd.converged && svd.sweeps >= 1, "{svd:?}");
}

fn matrix3(v: &Value) -> Vec<DMatrix<f64>> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|h| {
            let rows: Vec<Vec<f64>> = serde_json::from_value(h.clone()).unwrap();
            DMatrix::from_fn(rows.len(), rows[0].len(), |r, c| rows[r][c])
        })
        .collect()
}

fn floats(v: &Value) -> Vec<f64> {
    serde_json::from_value(v.clone()).unwrap()
}

/// A golden case's sizes (m, l, n, i) and its samples as row-major [u, y] rows.
fn golden_case(case: &Value) -> ((usize, usize, usize, usize), Vec<f64>) {
    let size = |k: &str| case[k].as_u64().unwrap() as usize;
    let u: Vec<Vec<f64>> = serde_json::from_value(case["u"].clone()).unwrap();
    let y: Vec<Vec<f64>> = serde_json::from_value(case["y"].clone()).unwrap();
    let data = u
        .iter()
        .zip(&y)
        .flat_map(|(u, y)| u.iter().chain(y).copied().collect::<Vec<_>>())
        .collect();
    ((size("m"), size("l"), size("n"), size("block_rows")), data)
}

#[test]
fn golden_cases_match_numpy_reference() {
    let text = include_str!("data/golden_ident.json");
    let golden: Value = serde_json::from_str(text).unwrap();
    for case in golden["cases"].as_array().unwrap() {
        let name = case["name"].as_str().unwrap();
        let ((m, l, n, i), data) = golden_case(case);
        let samples = SampleRows::new(m, l, &data);
        let settings = IdentSettings::for_samples(m, l, i, data.len() / (m + l), Order::Fixed(n));
        let mut id = Identifier::new(settings).unwrap();
        let result = id.identify(&samples).unwrap();
        let rep = &result.report;
        let sv = floats(&case["singular_values"]);
        let s1 = sv[0];
        for (k, (a, b)) in rep.singular_values.iter().zip(&sv).enumerate() {
            // Two backward-stable SVDs agree to a small multiple of eps·s₁.
            assert!((a - b).abs() < 1e-13 * s1, "{name}: s[{k}] {a} vs {b}");
        }
        let isv = floats(&case["intersection_singular_values"]);
        for (k, (a, b)) in rep
            .intersection_singular_values
            .iter()
            .zip(&isv)
            .enumerate()
        {
            assert!(
                (a - b).abs() < 1e-11 * isv[0],
                "{name}: intersection s[{k}] {a} vs {b}"
            );
        }
        let want = matrix3(&case["markov_identified"]);
        let got = result.model.markov(want.len() - 1);
        let scale = want.iter().map(|h| h.amax()).fold(1.0, f64::max);
        for (k, (w, g)) in want.iter().zip(&got.h).enumerate() {
            // Noise-free cases are exact to ~1e-15; the noisy case is the same
            // computation on the same data, so it agrees to rounding as well.
            assert!((w - g).amax() < 1e-9 * scale, "{name}: h{k}");
        }
        let ev: Vec<[f64; 2]> =
            serde_json::from_value(case["eigenvalues_identified"].clone()).unwrap();
        let got_ev = result.model.eigenvalues();
        for (w, g) in ev.iter().zip(&got_ev) {
            assert!(
                (w[0] - g.re).abs() < 1e-7 && (w[1] - g.im).abs() < 1e-7,
                "{name}: {w:?} vs {g}"
            );
        }
        let cons = case["consistency"].as_f64().unwrap();
        if name == "paper_noisy" {
            assert!((rep.consistency - cons).abs() < 1e-9 * cons, "{name}");
        } else {
            assert!(
                rep.consistency < 1e-13 && cons < 1e-13,
                "{name}: {}",
                rep.consistency
            );
        }
    }
}

/// h_k of the paper system with δ on the first row of A.
fn faulty_markov(delta: f64, k: usize) -> markov_fdi::Markov {
    let model = paper_model();
    FaultDirection::a_row1(&model)
        .unwrap()
        .apply(&model, delta)
        .unwrap()
        .markov(k)
}

#[test]
fn table_ii_direction_and_identification() {
    let table: Value = serde_json::from_str(include_str!("data/table2.json")).unwrap();
    let mut id = Identifier::new(paper_settings(Order::Fixed(2))).unwrap();
    let mut rng = rng(2);
    println!("row  delta     h1      h2      h3      h4       h5   (h2 = -1.2 + delta)");
    for row in table["rows"].as_array().unwrap() {
        let r = row["row"].as_u64().unwrap();
        let delta = row["delta"].as_f64().unwrap();
        let paper = floats(&row["paper"]);
        let exact = faulty_markov(delta, 5);
        let h: Vec<f64> = (1..=5).map(|k| exact.h[k][(0, 0)]).collect();
        println!(
            "{r:>3} {delta:>5.1} {:>7.2} {:>7.2} {:>7.2} {:>7.2} {:>8.2}",
            h[0], h[1], h[2], h[3], h[4]
        );
        assert!((h[1] - (-1.2 + delta)).abs() < 1e-12, "h2 = -1.2 + delta");
        for k in 2..5 {
            if r <= 37 {
                // Two printed decimals plus the paper's own identification error.
                assert!((paper[k] - h[k]).abs() <= 0.006, "row {r} Inp{}", k + 1);
            } else {
                assert!(
                    (paper[k] - h[k]).abs() <= 0.02 * h[k].abs(),
                    "row {r} Inp{}",
                    k + 1
                );
            }
        }
        // Identify from a fresh 23-sample random window of the faulty plant.
        if delta <= 3.0 + 1e-9 {
            let model = paper_model();
            let faulty = FaultDirection::a_row1(&model)
                .unwrap()
                .apply(&model, delta)
                .unwrap();
            let u: Vec<f64> = (0..23).map(|_| rng.random_range(0.0..1.0)).collect();
            let data = simulate_siso(&faulty, &u);
            let got = id
                .identify(&SampleRows::new(1, 1, &data))
                .unwrap()
                .model
                .markov(5);
            let stable = faulty.spectral_radius() < 1.0;
            // Stable data are exact to ~1e-14; unstable data grow like 3.7^k over the
            // window, which costs about log10(3.7^23) ≈ 13 digits of the smallest terms.
            let tol = if stable { 1e-9 } else { 1e-5 };
            for k in 1..=5 {
                let e = (got.h[k][(0, 0)] - h[k - 1]).abs() / h[k - 1].abs().max(1.0);
                assert!(
                    e <= tol,
                    "delta {delta}: h{k} relative error {e:e} (tol {tol:e})"
                );
            }
        }
    }
}

/// One MIMO case of the property test; returns the relative Markov error.
fn mimo_case(
    seed: u64,
    n: usize,
    m: usize,
    l: usize,
    extra_i: usize,
    extra_j: usize,
) -> (f64, f64) {
    let mut rng = rng(seed);
    let model = random_stable(n, m, l, &mut rng);
    let i = n / l + 1 + extra_i; // l·i > n
    let j = 2 * (m + l) * i + extra_j;
    let big_t = j + 2 * i - 1;
    let x0 = gaussian(n, 1, &mut rng).column(0).into_owned();
    let mut input_rng = rng.clone();
    let data = simulate_gaussian(&model, &x0, big_t, &mut rng);
    let mut id = Identifier::new(IdentSettings::new(m, l, i, j, Order::Fixed(n))).unwrap();
    let got = id
        .identify(&SampleRows::new(m, l, &data))
        .unwrap()
        .model
        .markov(10);
    let truth = model.markov(10);
    let err = markov_rel_error(&truth, &got, 0);
    // The same plant in other coordinates, started from the transformed state, gives the
    // same data and so the same Markov parameters.
    let t = gaussian(n, n, &mut rng) + DMatrix::identity(n, n) * 3.0;
    let other = model.similarity(&t).unwrap();
    let data2 = simulate_gaussian(&other, &(&t * &x0), big_t, &mut input_rng);
    let got2 = id
        .identify(&SampleRows::new(m, l, &data2))
        .unwrap()
        .model
        .markov(10);
    (err, markov_rel_error(&truth, &got2, 0))
}

#[test]
fn mimo_property_random_minimal_stable_systems() {
    let config = PropConfig {
        cases: 96,
        failure_persistence: None,
        ..PropConfig::default()
    };
    let mut runner =
        TestRunner::new_with_rng(config, TestRng::from_seed(RngAlgorithm::ChaCha, &[7; 32]));
    let strategy = (
        any::<u64>(),
        1usize..=6,
        1usize..=3,
        1usize..=3,
        0usize..=1,
        0usize..=10,
    );
    runner
        .run(&strategy, |(seed, n, m, l, extra_i, extra_j)| {
            let (err, err_similar) = mimo_case(seed, n, m, l, extra_i, extra_j);
            // Noise-free identification is exact up to the conditioning of the random
            // system; 1e-8 leaves room for weakly excited modes.
            prop_assert!(err < 1e-8, "n={n} m={m} l={l}: error {err:e}");
            prop_assert!(err_similar < 1e-8, "similar: error {err_similar:e}");
            Ok(())
        })
        .unwrap();
}

#[test]
fn wide_intersection_is_exact_too() {
    // (l − m)·i > n makes the intersection matrix wide (q = 2p − r > r): the batch path
    // then rotates its transpose (ident::Identifier::intersect). 1 input, 3 outputs,
    // n = 2, i = 3: q = 16, r = 8.
    for seed in 0..8 {
        let (err, err_similar) = mimo_case(seed, 2, 1, 3, 2, 5);
        assert!(
            err < 1e-8 && err_similar < 1e-8,
            "seed {seed}: {err:e} {err_similar:e}"
        );
    }
}

#[test]
fn plant_size_batch_path_is_exact_too() {
    // The commissioned DaISy windows' shapes (evaporator 168 × 400, glassfurnace
    // 252 × 150): d ≥ DENSE_MIN_ROWS, so H and the intersection go through faer's SVDs.
    for (seed, m, l, n, i, j) in [(1, 3, 3, 7, 14, 400), (2, 3, 6, 7, 14, 150)] {
        let mut rng = rng(seed);
        let model = random_stable(n, m, l, &mut rng);
        let x0 = gaussian(n, 1, &mut rng).column(0).into_owned();
        let data = simulate_gaussian(&model, &x0, j + 2 * i - 1, &mut rng);
        let mut id = Identifier::new(IdentSettings::new(m, l, i, j, Order::Fixed(n))).unwrap();
        let result = id.identify(&SampleRows::new(m, l, &data)).unwrap();
        let rep = &result.report;
        let err = markov_rel_error(&model.markov(10), &result.model.markov(10), 0);
        assert!(err < 1e-8, "m={m} l={l} j={j}: error {err:e}");
        // Noise-free: H has rank 2mi + n exactly, and a backward-stable SVD puts the rest
        // at rounding level.
        assert_eq!(rep.rank, 2 * m * i + n, "m={m} l={l} j={j}");
        assert!(rep.consistency < 1e-13, "consistency {:e}", rep.consistency);
        assert_eq!(rep.singular_values.len(), 2 * (m + l) * i);
        assert_eq!(
            rep.intersection_singular_values.len(),
            (2 * l * i - n).min(2 * m * i + n)
        );
        assert!(rep.svd.is_some_and(|s| s.converged));
    }
}

/// Median over 20 seeds of max_k |h_k − h_k,true| (k = 1..5), σ = 0.01 output noise.
fn noisy_median(j: usize) -> f64 {
    let truth = paper_model().markov(5);
    let mut id = Identifier::new(IdentSettings::new(1, 1, 4, j, Order::Fixed(2))).unwrap();
    let errors: Vec<f64> = (0..20)
        .map(|seed| {
            let mut plant = Plant::new(
                paper_model(),
                vec![],
                markov_fdi::numeric::excitation::Excitation::uniform(-0.5, 0.5),
                Noise::measurement(0.01),
                1000 + seed,
            )
            .unwrap();
            let data = plant.run(j + 7);
            let got = id
                .identify(&SampleRows::new(1, 1, &data))
                .unwrap()
                .model
                .markov(5);
            truth.max_abs_diff(&got, 1)
        })
        .collect();
    median(&errors)
}

#[test]
fn noise_error_shrinks_with_window() {
    let (e16, e100, e400) = (noisy_median(16), noisy_median(100), noisy_median(400));
    println!(
        "sigma 0.01: median max|h_k - h_k,true| j=16 {e16:.2e}, j=100 {e100:.2e}, j=400 {e400:.2e}"
    );
    assert!(e400 <= 5e-3, "{e400}");
    assert!(e16 > e100 && e100 > e400, "{e16} {e100} {e400}");
}

#[test]
fn auto_order_is_exact_on_noise_free_data_and_finds_two_on_noisy() {
    let data = paper_data();
    let mut id = Identifier::new(paper_settings(Order::Auto { max: usize::MAX })).unwrap();
    let rep = &id.identify(&SampleRows::new(1, 1, &data)).unwrap().report;
    assert_eq!(
        (rep.n_states, rep.order_criterion),
        (2, OrderCriterion::Rank)
    );
    let mut rng = rng(5);
    for (n, m, l) in [(3, 1, 2), (5, 2, 2), (1, 3, 1)] {
        let model = random_stable(n, m, l, &mut rng);
        let i = n / l + 2;
        let j = 2 * (m + l) * i + 5;
        let data = simulate_gaussian(&model, &DVector::zeros(n), j + 2 * i - 1, &mut rng);
        let mut id =
            Identifier::new(IdentSettings::new(m, l, i, j, Order::Auto { max: 99 })).unwrap();
        let r = id.identify(&SampleRows::new(m, l, &data)).unwrap();
        assert_eq!(r.report.n_states, n, "{:?}", r.report.order_gaps);
        assert!(markov_rel_error(&model.markov(10), &r.model.markov(10), 0) < 1e-8);
    }
    // With σ = 0.01 noise H has full rank and the largest gap picks n = 2.
    let mut plant = Plant::new(
        paper_model(),
        vec![],
        markov_fdi::numeric::excitation::Excitation::uniform(-0.5, 0.5),
        Noise::measurement(0.01),
        3,
    )
    .unwrap();
    let data = plant.run(407);
    let mut id = Identifier::new(IdentSettings::new(1, 1, 4, 400, Order::Auto { max: 4 })).unwrap();
    let rep = &id.identify(&SampleRows::new(1, 1, &data)).unwrap().report;
    assert_eq!(rep.order_criterion, OrderCriterion::LargestGap);
    assert_eq!(rep.n_states, 2, "gaps {:?}", rep.order_gaps);
}

#[test]
fn rms_scaling_is_exact_too() {
    let data: Vec<f64> = paper_data()
        .chunks(2)
        .flat_map(|s| [s[0] * 1e3, s[1] * 1e-3])
        .collect();
    let mut settings = paper_settings(Order::Fixed(2));
    settings.scaling = Scaling::Rms;
    let mut id = Identifier::new(settings).unwrap();
    let got = id
        .identify(&SampleRows::new(1, 1, &data))
        .unwrap()
        .model
        .markov(10);
    // Input ×1e3 and output ×1e-3 scale h_k by 1e-6.
    let mut truth = paper_model().markov(10);
    truth.h.iter_mut().for_each(|h| *h *= 1e-6);
    assert!(
        truth.max_abs_diff(&got, 0) < 1e-15,
        "{}",
        truth.max_abs_diff(&got, 0)
    );
}

#[test]
fn sliding_window_consistency_jumps_at_first_sample_after_a_change() {
    let model = paper_model();
    let dir = FaultDirection::a_row1(&model).unwrap();
    let mut plant = Plant::new(
        model,
        vec![dir],
        markov_fdi::numeric::excitation::Excitation::uniform(0.0, 1.0),
        Noise::default(),
        11,
    )
    .unwrap();
    let onset = 60u64;
    let mut id = Identifier::new(paper_settings(Order::Fixed(2))).unwrap();
    let mut window = Window::new(1, 1, id.window_len());
    let (mut u, mut y) = ([0.0], [0.0]);
    for _ in 0..120 {
        if plant.k() == onset {
            plant.set_fault("a_row1", 0.3).unwrap();
        }
        let k = plant.step(&mut u, &mut y);
        window.push(&u, &y).unwrap();
        if !window.is_full() {
            continue;
        }
        let cons = id.identify(&window).unwrap().report.consistency;
        // An A fault set at `onset` first shows in y(onset + 1); the window (T = 23) is
        // again one system once its oldest sample is y(onset), i.e. from k = onset + 22.
        let mixed = k > onset && k < onset + 22;
        if mixed {
            assert!(
                cons > 1e-6,
                "k={k}: consistency {cons:e} should show the change"
            );
        } else {
            assert!(cons < 1e-13, "k={k}: consistency {cons:e} should be ~0");
        }
    }
}

#[test]
fn too_few_samples_is_an_error() {
    let data = paper_data();
    let mut id = Identifier::new(paper_settings(Order::Fixed(2))).unwrap();
    let err = id
        .identify(&SampleRows::new(1, 1, &data[..40]))
        .unwrap_err();
    assert_eq!(err, IdentError::NotEnoughSamples { got: 20, need: 23 });
    assert!(err.to_string().contains("need 23"));
    // Settings that cannot hold 2mi + n + 1 columns are refused up front.
    let err = Identifier::new(IdentSettings::new(1, 1, 4, 10, Order::Fixed(2))).unwrap_err();
    assert!(matches!(err, IdentError::NotEnoughSamples { .. }), "{err}");
}

#[test]
fn constant_input_is_not_exciting() {
    let u = [0.7; 23];
    let data = simulate_siso(&paper_model(), &u);
    let mut id = Identifier::new(paper_settings(Order::Fixed(2))).unwrap();
    let err = id.identify(&SampleRows::new(1, 1, &data)).unwrap_err();
    assert!(
        matches!(
            err,
            IdentError::NotExciting {
                input_rank: 1,
                need: 8
            }
        ),
        "{err}"
    );
    assert!(err.to_string().contains("persistently exciting"));
    let zeros = vec![0.0; 46];
    let err = id.identify(&SampleRows::new(1, 1, &zeros)).unwrap_err();
    assert!(matches!(err, IdentError::NotExciting { .. }), "{err}");
}

#[test]
fn non_finite_data_is_an_error() {
    let mut data = paper_data();
    data[21] = f64::NAN;
    let mut id = Identifier::new(paper_settings(Order::Fixed(2))).unwrap();
    let err = id.identify(&SampleRows::new(1, 1, &data)).unwrap_err();
    assert_eq!(err, IdentError::NonFinite { index: 10 });
    data[21] = f64::INFINITY;
    assert!(id.identify(&SampleRows::new(1, 1, &data)).is_err());
    let mut window = Window::new(1, 1, 23);
    assert!(window.push(&[f64::NEG_INFINITY], &[0.0]).is_err());
}

#[test]
fn exploding_data_is_a_dynamic_range_error_not_a_model() {
    // δ = 4: the output grows ~1e15 over the 23-sample window.
    let model = paper_model();
    let faulty = FaultDirection::a_row1(&model)
        .unwrap()
        .apply(&model, 4.0)
        .unwrap();
    let mut rng = rng(1);
    let u: Vec<f64> = (0..23).map(|_| rng.random_range(0.0..1.0)).collect();
    let data = simulate_siso(&faulty, &u);
    let mut id = Identifier::new(paper_settings(Order::Fixed(2))).unwrap();
    let err = id.identify(&SampleRows::new(1, 1, &data)).unwrap_err();
    assert!(
        matches!(err, IdentError::DynamicRange { need: 10, .. }),
        "{err}"
    );
    assert!(err.to_string().contains("unstable or badly scaled"));
}

#[test]
fn order_the_data_cannot_support_is_an_error() {
    let data = paper_data();
    let mut id = Identifier::new(paper_settings(Order::Fixed(3))).unwrap();
    let err = id.identify(&SampleRows::new(1, 1, &data)).unwrap_err();
    assert_eq!(
        err,
        IdentError::OrderTooHigh {
            requested: 3,
            supported: 2,
            rank: 10
        }
    );
    assert!(err.to_string().contains("--order 2"));
    // n > l·i can never work.
    let err = Identifier::new(IdentSettings::new(1, 1, 2, 30, Order::Fixed(3))).unwrap_err();
    assert!(matches!(err, IdentError::Settings(_)), "{err}");
    assert!(err.to_string().contains("block rows"));
}

#[test]
fn wrong_dimensions_are_an_error() {
    let data = paper_data();
    let mut id = Identifier::new(IdentSettings::new(2, 1, 4, 30, Order::Fixed(2))).unwrap();
    let err = id.identify(&SampleRows::new(1, 1, &data)).unwrap_err();
    assert!(matches!(
        err,
        IdentError::Dimension {
            got_inputs: 1,
            want_inputs: 2,
            ..
        }
    ));
}

#[test]
fn identification_does_not_depend_on_the_model_it_replaced() {
    // Reusing one identifier across different plants gives the same result as a fresh one.
    let mut rng = rng(9);
    let mut shared = Identifier::new(IdentSettings::new(2, 2, 3, 30, Order::Fixed(3))).unwrap();
    for _ in 0..5 {
        let model: StateSpace = random_stable(3, 2, 2, &mut rng);
        let data = simulate_gaussian(&model, &DVector::zeros(3), 35, &mut rng);
        let mut fresh = Identifier::new(IdentSettings::new(2, 2, 3, 30, Order::Fixed(3))).unwrap();
        let a = shared
            .identify(&SampleRows::new(2, 2, &data))
            .unwrap()
            .model
            .markov(6);
        let b = fresh
            .identify(&SampleRows::new(2, 2, &data))
            .unwrap()
            .model
            .markov(6);
        assert_eq!(a, b);
    }
}

// ---------------------------------------------------------------------------------------
// The sliding identifier: the tracked path against the batch computation on streams.
// ---------------------------------------------------------------------------------------

use markov_fdi::SlidingIdentifier;
use markov_fdi::numeric::ident::{Fallback, IdentPath};

/// A stream of the paper plant (input uniform in [0, 1)) whose `a_row1` fault jumps to a
/// new stable δ every `hold` samples; `slides` windows are identified both ways. Returns
/// (one-system differences, transient differences, errors vs truth tracked, batch).
struct StreamComparison {
    one_system: Vec<f64>,
    transient: Vec<f64>,
    error_tracked: Vec<f64>,
    error_batch: Vec<f64>,
    stats: markov_fdi::numeric::ident::SlidingStats,
}

fn compare_on_stream(j: usize, sigma: f64, hold: usize, slides: usize) -> StreamComparison {
    let nominal = paper_model();
    let dir = FaultDirection::a_row1(&nominal).unwrap();
    let mut plant = Plant::new(
        nominal.clone(),
        vec![dir.clone()],
        markov_fdi::numeric::excitation::Excitation::uniform(0.0, 1.0),
        Noise::measurement(sigma),
        3,
    )
    .unwrap();
    let settings = IdentSettings::new(1, 1, 4, j, Order::Fixed(2));
    let big_t = settings.window_len();
    let mut sliding = SlidingIdentifier::new(settings.clone()).unwrap();
    let mut batch = Identifier::new(settings).unwrap();
    let mut rng = rng(11);
    let (mut delta, mut last_change) = (0.0, 0usize);
    let mut out = StreamComparison {
        one_system: Vec::new(),
        transient: Vec::new(),
        error_tracked: Vec::new(),
        error_batch: Vec::new(),
        stats: Default::default(),
    };
    let (mut u, mut y) = ([0.0], [0.0]);
    for k in 0..slides + big_t - 1 {
        if k > 0 && k % hold == 0 {
            delta = rng.random_range(-1.25..0.40);
            plant.set_fault("a_row1", delta).unwrap();
            last_change = k;
        }
        plant.step(&mut u, &mut y);
        sliding.push(&u, &y).unwrap();
        if !sliding.is_full() {
            continue;
        }
        let tracked = sliding.identify().unwrap().model.markov(8);
        let reference = batch.identify(&sliding.window()).unwrap().model.markov(8);
        let diff = markov_rel_error(&reference, &tracked, 0);
        if last_change + big_t <= k + 1 {
            out.one_system.push(diff);
            if sigma > 0.0 {
                let truth = dir.apply(&nominal, delta).unwrap().markov(8);
                out.error_tracked.push(truth.max_abs_diff(&tracked, 1));
                out.error_batch.push(truth.max_abs_diff(&reference, 1));
            }
        } else {
            out.transient.push(diff);
        }
    }
    out.stats = *sliding.stats();
    out
}

fn max(v: &[f64]) -> f64 {
    v.iter().copied().fold(0.0, f64::max)
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

#[test]
fn sliding_matches_batch_over_ten_thousand_noise_free_slides() {
    let c = compare_on_stream(16, 0.0, 200, 10_000);
    assert_eq!(c.one_system.len() + c.transient.len(), 10_000);
    // Windows of one system: the same Markov parameters as the batch computation (the
    // issue's bound is 1e-9; measured ~1e-13 at most).
    assert!(max(&c.one_system) < 1e-9, "{:e}", max(&c.one_system));
    // Everything but the first window and the periodic refresh was tracked.
    assert_eq!(c.stats.start, 1);
    assert_eq!(c.stats.batch, c.stats.start + c.stats.refresh);
    assert!(c.stats.tracked >= 9_990, "{:?}", c.stats);
    // G was refreshed from its shadow sum every j slides.
    assert!(c.stats.gram_refreshes >= 10_000 / 16 - 1, "{:?}", c.stats);
}

#[test]
fn sliding_under_noise_is_as_accurate_as_batch() {
    let c = compare_on_stream(100, 0.01, 2_000, 10_000);
    let (t, b) = (mean(&c.error_tracked), mean(&c.error_batch));
    // The tracked basis stops within 1e-3 of the subspace's own statistical spread: the
    // error against the true h_k is the batch one to three digits.
    assert!((t - b).abs() <= 1e-3 * b, "tracked {t:e}, batch {b:e}");
    assert!(
        max(&c.one_system) < 1e-2 * b,
        "largest tracked-vs-batch difference {:e} against a mean error {b:e}",
        max(&c.one_system)
    );
    assert!(
        c.stats.not_converged + c.stats.breakdown + c.stats.singular == 0,
        "{:?}",
        c.stats
    );
}

#[test]
fn sliding_tracks_random_mimo_systems() {
    let mut tracked = 0u64;
    let mut windows = 0u64;
    for seed in 0..24u64 {
        let mut rng = rng(100 + seed);
        let (m, l) = (1 + (seed % 3) as usize, 1 + ((seed / 3) % 3) as usize);
        let n = 1 + (seed % 4) as usize;
        let model = random_stable(n, m, l, &mut rng);
        let i = n / l + 2;
        let j = 2 * (m + l) * i + 20;
        let settings = IdentSettings::new(m, l, i, j, Order::Fixed(n));
        let big_t = settings.window_len();
        let data = simulate_gaussian(&model, &DVector::zeros(n), big_t + 300, &mut rng);
        let truth = model.markov(10);
        let mut id = SlidingIdentifier::new(settings).unwrap();
        for row in data.chunks_exact(m + l) {
            id.push(&row[..m], &row[m..]).unwrap();
            if id.is_full() {
                let result = id.identify().unwrap();
                // Only the batch path runs Jacobi SVDs, and each one converged.
                let report = &result.report;
                assert_eq!(report.svd.is_some(), report.path == IdentPath::Batch);
                assert!(report.svd.is_none_or(|s| s.converged), "{:?}", report.svd);
                let got = result.model.markov(10);
                let err = markov_rel_error(&truth, &got, 0);
                // The batch bound of the MIMO property test.
                assert!(err < 1e-8, "seed {seed} (n={n}, m={m}, l={l}): {err:e}");
            }
        }
        tracked += id.stats().tracked;
        windows += id.stats().tracked + id.stats().batch;
    }
    assert!(
        tracked * 100 >= windows * 95,
        "{tracked} of {windows} tracked"
    );
}

#[test]
fn sliding_with_rms_scaling_matches_batch() {
    // Outputs a thousand times larger than the inputs; per-channel RMS scaling.
    let model = paper_model();
    let mut rng = rng(5);
    let mut settings = IdentSettings::new(1, 1, 4, 40, Order::Fixed(2));
    settings.scaling = Scaling::Rms;
    let mut sliding = SlidingIdentifier::new(settings.clone()).unwrap();
    let mut batch = Identifier::new(settings).unwrap();
    let data = simulate_gaussian(&model, &DVector::zeros(2), 2_000, &mut rng);
    let mut compared = 0;
    for row in data.chunks_exact(2) {
        sliding.push(&row[..1], &[1e3 * row[1]]).unwrap();
        if sliding.is_full() {
            let got = sliding.identify().unwrap().model.markov(8);
            let want = batch.identify(&sliding.window()).unwrap().model.markov(8);
            assert!(markov_rel_error(&want, &got, 0) < 1e-9);
            compared += 1;
        }
    }
    assert!(compared > 1_900);
    assert!(sliding.stats().tracked > 1_900, "{:?}", sliding.stats());
}

#[test]
fn sliding_sends_unstable_windows_to_the_batch_path() {
    // δ = 3 makes A + δE unstable (ρ ≈ 3.7): the output grows by ~1e13 over a window,
    // which H Hᵀ cannot resolve. The trust test sends those windows to the batch path,
    // whose model is then the batch one exactly.
    let nominal = paper_model();
    let faulty = FaultDirection::a_row1(&nominal)
        .unwrap()
        .apply(&nominal, 3.0)
        .unwrap();
    let mut sliding = SlidingIdentifier::new(paper_settings(Order::Fixed(2))).unwrap();
    let mut batch = Identifier::new(paper_settings(Order::Fixed(2))).unwrap();
    let mut rng = rng(9);
    let mut fallbacks = 0;
    for start in 0..20 {
        // Each window restarts the unstable plant from x = 0 (it would overflow otherwise).
        let u: Vec<f64> = (0..23).map(|_| rng.random_range(0.0..1.0)).collect();
        let data = simulate_siso(&faulty, &u);
        if start == 0 {
            sliding.reset();
        }
        for row in data.chunks_exact(2) {
            sliding.push(&row[..1], &row[1..]).unwrap();
        }
        let got = sliding.identify().unwrap();
        let (path, fallback) = (got.report.path, got.report.fallback);
        let got = got.model.markov(5);
        let want = batch
            .identify(&SampleRows::new(1, 1, &data))
            .unwrap()
            .model
            .markov(5);
        assert_eq!(got.max_abs_diff(&want, 0), 0.0, "window {start}");
        if start > 0 {
            assert_eq!(path, IdentPath::Batch, "window {start}");
            assert!(
                matches!(
                    fallback,
                    Some(Fallback::NotConverged | Fallback::Breakdown | Fallback::Singular)
                ),
                "{fallback:?}"
            );
            fallbacks += 1;
        }
    }
    assert_eq!(fallbacks, 19);
}

#[test]
fn sliding_with_automatic_order_or_batch_setting_uses_the_batch_path() {
    let data: Vec<f64> = simulate_siso(&paper_model(), &PAPER_INPUTS);
    for (settings, reason) in [
        (paper_settings(Order::Auto { max: 3 }), Fallback::AutoOrder),
        (
            IdentSettings {
                path: IdentPath::Batch,
                ..paper_settings(Order::Fixed(2))
            },
            Fallback::Configured,
        ),
    ] {
        let mut id = SlidingIdentifier::new(settings).unwrap();
        for row in data.chunks_exact(2) {
            id.push(&row[..1], &row[1..]).unwrap();
        }
        let rep = &id.identify().unwrap().report;
        assert_eq!(rep.path, IdentPath::Batch);
        assert_eq!(rep.fallback, Some(reason));
        assert_eq!(rep.n_states, 2);
    }
}

#[test]
fn sliding_refuses_bad_samples_unchanged_and_restarts_after_reset() {
    let model = paper_model();
    let mut rng = rng(21);
    let data = simulate_gaussian(&model, &DVector::zeros(2), 200, &mut rng);
    let mut id = SlidingIdentifier::new(paper_settings(Order::Fixed(2))).unwrap();
    for row in data[..100 * 2].chunks_exact(2) {
        id.push(&row[..1], &row[1..]).unwrap();
        if id.is_full() {
            id.identify().unwrap();
        }
    }
    let before = id.identify().unwrap().model.markov(5);
    assert!(matches!(
        id.push(&[f64::NAN], &[0.0]),
        Err(IdentError::NonFinite { .. })
    ));
    assert!(matches!(
        id.push(&[0.0, 1.0], &[0.0]),
        Err(IdentError::Dimension { .. })
    ));
    let after = id.identify().unwrap().model.markov(5);
    assert!(before.max_abs_diff(&after, 0) < 1e-12);
    id.reset();
    assert!(matches!(
        id.identify(),
        Err(IdentError::NotEnoughSamples { got: 0, .. })
    ));
    for row in data[100 * 2..].chunks_exact(2) {
        id.push(&row[..1], &row[1..]).unwrap();
        if id.is_full() {
            id.identify().unwrap();
        }
    }
    assert_eq!(id.stats().start, 2, "{:?}", id.stats());
    let truth = model.markov(5);
    assert!(markov_rel_error(&truth, &id.last().model.markov(5), 0) < 1e-9);
}

#[test]
fn sliding_refresh_compares_both_paths() {
    let mut settings = paper_settings(Order::Fixed(2));
    settings.tracking.refresh_interval = 100;
    let model = paper_model();
    let mut rng = rng(31);
    let data = simulate_gaussian(&model, &DVector::zeros(2), 1_023, &mut rng);
    let mut id = SlidingIdentifier::new(settings).unwrap();
    for row in data.chunks_exact(2) {
        id.push(&row[..1], &row[1..]).unwrap();
        if id.is_full() {
            id.identify().unwrap();
        }
    }
    let st = id.stats();
    // 1001 windows: the first from scratch, then a refresh after every 100 tracked ones.
    assert_eq!(st.start, 1);
    assert_eq!(st.refresh, 9, "{st:?}");
    assert_eq!(st.tracked + st.batch, 1_001);
    assert!(st.refresh_max_difference < 1e-12, "{st:?}");
    assert!(st.refresh_max_difference > 0.0 || st.refresh_last_difference == 0.0);
}

/// Windows without a gap after s_r (noise at the signal's level) take the updated
/// eigendecomposition of G: it gives the batch windows' Markov parameters to rounding,
/// with j ≥ 2p (all 2p pairs kept) and j < 2p (j pairs: a pair dropped and one added per
/// slide), through G's recomputation every j slides, two samples between windows (G
/// decomposed afresh) and the periodic refresh.
#[test]
fn sliding_windows_without_a_gap_follow_the_batch_windows_by_eigen_updates() {
    use markov_fdi::Samples;
    for (j, seed) in [(60usize, 41u64), (24, 42)] {
        let (m, l, n, i) = (2, 2, 3, 4);
        let mut rng = rng(seed);
        let model = random_stable(n, m, l, &mut rng);
        let mut settings = IdentSettings::new(m, l, i, j, Order::Fixed(n));
        settings.tracking.refresh_interval = 97;
        let big_t = settings.window_len();
        let data = noisy_stream(&model, big_t + 400, 3.0, &mut rng);
        let mut sliding = SlidingIdentifier::new(settings.clone()).unwrap();
        let mut batch = Identifier::new(settings).unwrap();
        let (mut diffs, mut updated, mut afresh) = (Vec::new(), 0, 0);
        for (t, row) in data.chunks_exact(m + l).enumerate() {
            sliding.push(&row[..m], &row[m..]).unwrap();
            // Every 50th window waits for a second sample.
            if !sliding.is_full() || t % 50 == 49 {
                continue;
            }
            let tracked = sliding.identify().unwrap();
            if let Some(tr) = tracked.report.tracking {
                updated += usize::from(tr.eigen_update);
                afresh += usize::from(tr.eigen_update && tr.steps == 1);
                assert!(tr.converged, "j={j} t={t}: {tr:?}");
            }
            let tracked = tracked.model.markov(8);
            let window = sliding.window();
            assert_eq!(window.len(), big_t);
            let reference = batch.identify(&window).unwrap().model.markov(8);
            diffs.push(markov_rel_error(&reference, &tracked, 0));
        }
        let stats = *sliding.stats();
        assert!(
            updated >= 350,
            "j={j}: {updated} updated windows, {stats:?}"
        );
        assert!(afresh >= 5, "j={j}: {afresh} windows decomposed afresh");
        assert!(stats.gram_refreshes >= 400 / j as u64 - 1, "{stats:?}");
        assert_eq!(
            stats.not_converged + stats.breakdown + stats.singular,
            0,
            "{stats:?}"
        );
        let worst = max(&diffs);
        assert!(worst <= 1e-9, "j={j}: tracked vs batch up to {worst:e}");
    }
}

/// `samples` rows of `model` driven by Gaussian input from x = 0, each output plus noise
/// uniform in ±`amplitude`.
fn noisy_stream(
    model: &StateSpace,
    samples: usize,
    amplitude: f64,
    rng: &mut rand_chacha::ChaCha8Rng,
) -> Vec<f64> {
    let (m, l, n) = (model.n_inputs(), model.n_outputs(), model.n_states());
    let mut data = simulate_gaussian(model, &DVector::zeros(n), samples, rng);
    for (t, v) in data.iter_mut().enumerate() {
        if t % (m + l) >= m && amplitude > 0.0 {
            *v += rng.random_range(-amplitude..amplitude);
        }
    }
    data
}

/// The tracked path on real multi-channel records, where s_(r+1)/s_r is close to one:
/// with guard vectors it converges to the batch windows (docs/performance.md, *Plant
/// sizes*; `python3 scripts/tracked_vs_batch.py evaporator` for the figures over 374
/// windows).
#[test]
fn sliding_on_real_records_converges_to_the_batch_windows() {
    use markov_fdi::Samples;
    use markov_fdi::offline::data::{DataOptions, IoData, parse_columns};
    let Some(shared) = daisy_or_skip("the test reads evaporator.dat and glassfurnace.dat") else {
        return;
    };
    let daisy = shared.join("data/daisy");
    for (file, m, l, columns, window) in [
        ("evaporator.dat", 3, 3, None, 427),
        ("glassfurnace.dat", 3, 6, Some("1-9"), 177),
    ] {
        let text = std::fs::read_to_string(daisy.join(file)).unwrap();
        let opts = DataOptions {
            n_inputs: m,
            n_outputs: l,
            columns: columns.map(|c| parse_columns(c).unwrap()),
            skip_rows: 0,
        };
        let rows = window + 40;
        let raw = IoData::parse(&text, &opts).unwrap().first_rows(rows);
        let data = raw.centred(&raw.channel_means(rows));
        let settings = IdentSettings::new(m, l, 14, window + 1 - 28, Order::Fixed(7));
        let mut sliding = SlidingIdentifier::new(settings.clone()).unwrap();
        let mut batch = Identifier::new(settings).unwrap();
        let (mut diffs, mut steps) = (Vec::new(), Vec::new());
        for t in 0..data.len() {
            let sample = data.sample(t);
            sliding.push(&sample[..m], &sample[m..]).unwrap();
            if !sliding.is_full() {
                continue;
            }
            let tracked = sliding.identify().unwrap();
            if let Some(tr) = tracked.report.tracking {
                steps.push(tr.steps as f64);
            }
            let tracked = tracked.model.markov(8);
            let reference = batch.identify(&sliding.window()).unwrap().model.markov(8);
            diffs.push(markov_rel_error(&reference, &tracked, 0));
        }
        let stats = sliding.stats();
        assert_eq!(diffs.len(), 41, "{file}");
        assert_eq!((stats.tracked, stats.batch), (40, 1), "{file}: {stats:?}");
        let mut sorted = diffs.clone();
        sorted.sort_by(f64::total_cmp);
        let (med, p99) = (median(&diffs), sorted[sorted.len() * 99 / 100]);
        assert!(
            med <= 1e-6 && p99 <= 1e-4,
            "{file}: median {med:e}, p99 {p99:e}"
        );
        assert!(median(&steps) <= 2.0, "{file}: steps {steps:?}");
    }
}

/// PO-MOESP against its independent NumPy implementation (`python3 scripts/po_moesp.py
/// golden`: LQ by QR of the regrouped H, SVD of L32, x₀/B/D by lstsq on regressors built
/// by simulation — where markov-fdi takes the Cholesky factor of the regrouped G, an
/// eigendecomposition of L32 L32ᵀ and normal equations): the paper plant noise-free and
/// with σ = 0.01 / 0.05, two random MIMO systems with σ = 0.01.
#[test]
fn po_moesp_matches_its_numpy_reference() {
    use markov_fdi::numeric::ident::Method;
    let text = include_str!("data/golden_po_moesp.json");
    let golden: Value = serde_json::from_str(text).unwrap();
    let cases = golden["cases"].as_array().unwrap();
    assert_eq!(cases.len(), 5);
    for case in cases {
        let name = case["name"].as_str().unwrap();
        let ((m, l, n, i), data) = golden_case(case);
        let mut settings =
            IdentSettings::for_samples(m, l, i, data.len() / (m + l), Order::Fixed(n));
        settings.method = Method::PoMoesp;
        let mut id = Identifier::new(settings).unwrap();
        let result = id.identify(&SampleRows::new(m, l, &data)).unwrap();
        let want = matrix3(&case["markov"]);
        let got = result.model.markov(want.len() - 1);
        let scale = want.iter().map(|h| h.amax()).fold(1.0, f64::max);
        for (k, (w, g)) in want.iter().zip(&got.h).enumerate() {
            let diff = (w - g).amax();
            assert!(diff < 1e-9 * scale, "{name}: h{k} differs by {diff:e}");
        }
        let sv = floats(&case["l32_singular_values"]);
        let s = &result.report.singular_values;
        assert_eq!(s.len(), l * i, "{name}");
        for (k, (a, b)) in s.iter().zip(&sv).enumerate() {
            if *b > 1e-6 * sv[0] {
                assert!((a - b).abs() < 1e-10 * sv[0], "{name}: s[{k}] {a} vs {b}");
            } else {
                // Noise-free null values: at the eigen route's √eps · s₁.
                assert!(*a < 1e-7 * sv[0], "{name}: s[{k}] {a}");
            }
        }
        assert_eq!(result.report.n_states, n);
    }
    // Its domain, refused with the reason outside it: j < 2(m+l)i (the glassfurnace
    // record's window, j = 150 < 252) and l(i − 1) < n.
    for (m, l, n, i, j, says) in [
        (3, 6, 7, 14, 150, "at least as many columns"),
        (1, 1, 3, 3, 100, "l·(i − 1) >= n"),
    ] {
        let mut settings = IdentSettings::new(m, l, i, j, Order::Fixed(n));
        settings.method = Method::PoMoesp;
        let err = Identifier::new(settings.clone()).unwrap_err().to_string();
        assert!(err.contains(says), "{err}");
        settings.method = Method::Intersection;
        assert!(Identifier::new(settings).is_ok());
    }
}

/// PO-MOESP's tracked path (the method on the slid G) gives the batch path's windows —
/// noise-free (rank-deficient past, dependent pivots) and noisy, SISO and MIMO (also with
/// channels scaled by their RMS), across
/// G's recomputation every j slides, two samples between windows and the refresh; and the
/// same stream identified by the paper's method differs (the option is really taken).
#[test]
fn sliding_po_moesp_follows_its_batch_windows() {
    use markov_fdi::Samples;
    use markov_fdi::numeric::ident::Method;
    for (m, l, n, i, j, sigma, seed, scaling) in [
        (1, 1, 2, 4, 16, 0.0, 51u64, Scaling::None),
        (1, 1, 2, 4, 100, 0.05, 52, Scaling::None),
        (2, 2, 3, 4, 60, 0.01, 53, Scaling::None),
        (2, 2, 3, 4, 60, 0.01, 54, Scaling::Rms),
    ] {
        let mut rng = rng(seed);
        // The paper's plant for SISO (a random one's weaker mode can sit at the noise
        // level, where A comes out unstable and the x₀/B/D fit is singular).
        let model = if m == 1 {
            paper_model()
        } else {
            random_stable(n, m, l, &mut rng)
        };
        let mut settings = IdentSettings::new(m, l, i, j, Order::Fixed(n));
        settings.method = Method::PoMoesp;
        settings.scaling = scaling;
        settings.tracking.refresh_interval = 97;
        let big_t = settings.window_len();
        let data = noisy_stream(&model, big_t + 400, 1.7 * sigma, &mut rng);
        let mut sliding = SlidingIdentifier::new(settings.clone()).unwrap();
        let mut batch = Identifier::new(settings.clone()).unwrap();
        let mut paper = Identifier::new(IdentSettings {
            method: Method::Intersection,
            ..settings
        })
        .unwrap();
        let (mut diffs, mut methods) = (Vec::new(), Vec::new());
        for (t, row) in data.chunks_exact(m + l).enumerate() {
            sliding.push(&row[..m], &row[m..]).unwrap();
            if !sliding.is_full() || t % 50 == 49 {
                continue;
            }
            let tracked = sliding.identify().unwrap().model.markov(8);
            let window = sliding.window();
            assert_eq!(window.len(), big_t);
            let reference = batch.identify(&window).unwrap().model.markov(8);
            diffs.push(markov_rel_error(&reference, &tracked, 0));
            let other = paper.identify(&window).unwrap().model.markov(8);
            methods.push(markov_rel_error(&reference, &other, 0));
        }
        let stats = *sliding.stats();
        assert!(stats.tracked >= 350, "{stats:?}");
        assert!(stats.gram_refreshes >= 400 / j as u64 - 1, "{stats:?}");
        assert_eq!(stats.singular, 0, "{stats:?}");
        let worst = max(&diffs);
        assert!(
            worst <= 1e-9,
            "j={j} σ={sigma}: tracked vs batch up to {worst:e}"
        );
        if sigma > 0.0 {
            let median = {
                let mut v = methods.clone();
                v.sort_by(f64::total_cmp);
                v[v.len() / 2]
            };
            assert!(
                median > 1e-6,
                "σ={sigma}: the two methods agree to {median:e}"
            );
        }
    }
}

/// Tracked windows against batch windows of one noisy stream at a plant size where plain
/// subspace iteration takes two steps per window: the relative Markov differences, the
/// windows the augmented Rayleigh–Ritz step decided and the subspace steps taken.
fn augmented_against_batch(augmented: bool, seed: u64, sigma: f64) -> (Vec<f64>, u64, u64, u64) {
    let (n, m, l, i, j) = (7, 3, 3, 14, 400);
    let mut rng = rng(seed);
    let model = random_stable(n, m, l, &mut rng);
    let mut settings = IdentSettings::new(m, l, i, j, Order::Fixed(n));
    settings.tracking.augmented = augmented;
    // Plain iteration throughout: the default would send windows with this gap
    // (s²_(r+1)/s²_r just above 0.1) to the eigen-update, although plain iteration
    // converges there in about two steps.
    settings.tracking.guard_rate = 1.0;
    let mut sliding = SlidingIdentifier::new(settings.clone()).unwrap();
    let mut batch = Identifier::new(settings).unwrap();
    let big_t = sliding.window_len();
    let data = simulate_uniform(&model, big_t + 160, sigma, &mut rng);
    let (mut diffs, mut decided, mut steps, mut windows) = (Vec::new(), 0, 0, 0);
    for row in data.chunks_exact(m + l) {
        sliding.push(&row[..m], &row[m..]).unwrap();
        if !sliding.is_full() {
            continue;
        }
        let result = sliding.identify().unwrap();
        if let Some(t) = result.report.tracking {
            windows += 1;
            steps += t.steps as u64;
            if t.augmented > 0 {
                decided += 1;
                assert_eq!(t.steps, 0);
                assert!(t.converged && t.bound <= t.tolerance, "{t:?}");
            }
        }
        let got = result.model.markov(8);
        let want = batch.identify(&sliding.window()).unwrap().model.markov(8);
        diffs.push(markov_rel_error(&want, &got, 0));
    }
    (diffs, decided, steps, windows)
}

#[test]
fn the_augmented_step_decides_plant_size_windows_as_the_batch_path_does() {
    // A 168-row H, output noise σ = 0.003: a gap after s_r, but a slide moves the
    // subspace by more than one subspace step corrects.
    let (plain, plain_decided, plain_steps, plain_windows) =
        augmented_against_batch(false, 11, 0.003);
    let (aug, decided, steps, windows) = augmented_against_batch(true, 11, 0.003);
    assert_eq!(plain_decided, 0);
    assert!(
        plain_steps as f64 >= 1.5 * plain_windows as f64,
        "plain iteration took {plain_steps} steps in {plain_windows} windows: this case does not need the step"
    );
    // The first windows learn what plain iteration takes; then the step decides nearly
    // every window, with (almost) no subspace step.
    assert!(
        decided * 10 >= windows * 8,
        "{decided} of {windows} windows"
    );
    assert!(steps * 5 <= windows, "{steps} steps in {windows} windows");
    let median = |v: &[f64]| {
        let mut s = v.to_vec();
        s.sort_by(f64::total_cmp);
        s[s.len() / 2]
    };
    let worst = |v: &[f64]| v.iter().cloned().fold(0.0, f64::max);
    // Within the tracker's tolerance of the batch windows, as plain iteration is.
    assert!(
        median(&aug) < 1e-6 && worst(&aug) < 1e-4,
        "{:e} {:e}",
        median(&aug),
        worst(&aug)
    );
    assert!(median(&plain) < 1e-6 && worst(&plain) < 1e-4);
    eprintln!(
        "augmented: {decided} of {windows} windows, {steps} steps; vs batch median {:.1e} max {:.1e} (plain {:.1e} {:.1e}, {plain_steps} steps)",
        median(&aug),
        worst(&aug),
        median(&plain),
        worst(&plain)
    );
}
