use super::*;
use crate::numeric::excitation::Excitation;
use crate::numeric::ident::{IdentSettings, Identifier, Order};
use crate::numeric::model::paper_model;
use crate::numeric::sim::{Noise, Plant};
use crate::numeric::window::SampleRows;
use nalgebra::DVector;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// The paper's stable interval of a_row1 (NOTES.md), used as the search interval.
const STABLE: (f64, f64) = (-1.3, 0.45);

fn gaussian(rows: usize, cols: usize, rng: &mut ChaCha8Rng) -> DMatrix<f64> {
    DMatrix::from_fn(rows, cols, |_, _| rng.sample::<f64, _>(StandardNormal))
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let k = v.len() / 2;
    if v.len().is_multiple_of(2) {
        0.5 * (v[k - 1] + v[k])
    } else {
        v[k]
    }
}

/// Identified Markov parameters h_0..h_K of `plant` (faults already set), i block rows,
/// j columns, order 2.
fn identified(plant: &mut Plant, id: &mut Identifier, k_max: usize) -> Markov {
    let data = plant.run(id.window_len());
    id.identify(&SampleRows::new(1, 1, &data))
        .unwrap()
        .model
        .markov(k_max)
}

/// The four directions of the isolation figures on the paper plant.
fn four_directions() -> (Vec<FaultDirection>, Vec<(f64, f64)>) {
    let model = paper_model();
    let m = |r: usize, c: usize, v: &[f64]| DMatrix::from_row_slice(r, c, v);
    let dirs = vec![
        FaultDirection::new(
            "a11",
            FaultTarget::A,
            m(2, 2, &[1.0, 0.0, 0.0, 0.0]),
            &model,
        )
        .unwrap(),
        FaultDirection::new(
            "a12",
            FaultTarget::A,
            m(2, 2, &[0.0, 1.0, 0.0, 0.0]),
            &model,
        )
        .unwrap(),
        FaultDirection::new("b2", FaultTarget::B, m(2, 1, &[0.0, 1.0]), &model).unwrap(),
        FaultDirection::new("c1", FaultTarget::C, m(1, 2, &[1.0, 0.0]), &model).unwrap(),
    ];
    let ranges = vec![(-1.1, 0.6), (-0.5, 1.0), (-1.0, 1.0), (-1.0, 1.0)];
    (dirs, ranges)
}

#[test]
fn warm_start_matches_the_grid_on_streams() {
    // A stream whose plant jumps between faults along each direction (and back to
    // healthy) every 150 samples, identified window by window as the service does;
    // every window is fitted twice: warm (the service's fitter) and from the grid (a
    // fitter reset before each fit). Noise-free and with σ = 0.01 output noise.
    use crate::numeric::ident::SlidingIdentifier;
    let model = paper_model();
    let (dirs, ranges) = four_directions();
    for (j, sigma) in [(16, 0.0), (100, 0.01)] {
        let mut warm = MarkovFitter::new(&model, &dirs, &ranges, 8).unwrap();
        let mut cold = warm.clone();
        let mut plant = Plant::new(
            model.clone(),
            dirs.clone(),
            Excitation::uniform(0.0, 1.0),
            Noise::measurement(sigma),
            5,
        )
        .unwrap();
        let mut id =
            SlidingIdentifier::new(IdentSettings::new(1, 1, 4, j, Order::Fixed(2))).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(17);
        let (mut u, mut y) = ([0.0], [0.0]);
        let (mut fits, mut warm_fits, mut worst) = (0, 0, 0.0f64);
        for k in 0..3000 {
            if k % 150 == 0 {
                for d in &dirs {
                    plant.set_fault(&d.name, 0.0).unwrap();
                }
                let which = (k / 150) % 5;
                if which < 4 {
                    let (lo, hi) = ranges[which];
                    let delta = rng.random_range(0.8 * lo..0.8 * hi);
                    plant.set_fault(&dirs[which].name, delta).unwrap();
                }
            }
            plant.step(&mut u, &mut y);
            id.push(&u, &y).unwrap();
            if !id.is_full() {
                continue;
            }
            let markov = id.identify().unwrap().model.markov(8);
            let w = warm.fit(&markov).to_vec();
            cold.reset();
            let c = cold.fit(&markov);
            for (a, b) in w.iter().zip(c) {
                assert!(b.grid);
                // The same minimiser, to the resolution of S in floating point: where
                // the direction does not fit (large ssr) S is flat at its minimum to
                // ~eps·ssr, which leaves δ̂ free by ~1e-7·stderr (~1e-8 here); where
                // it fits, S is sharp and both agree to ~1e-15. No larger sum of
                // squares in any case (beyond the rounding of S, ~1e-30 noise-free).
                let scale = b.delta.abs().max(1.0);
                let resolution = 1e-12 * scale + 1e-6 * b.stderr;
                worst = worst.max((a.delta - b.delta).abs() / resolution);
                assert!(
                    a.ssr <= b.ssr * (1.0 + 1e-9) + 1e-24,
                    "k={k} sigma={sigma}: warm ssr {:e} > grid ssr {:e} ({} vs {})",
                    a.ssr,
                    b.ssr,
                    a.delta,
                    b.delta
                );
            }
            fits += 1;
            warm_fits += usize::from(!w[0].grid);
        }
        assert!(
            worst <= 1.0,
            "sigma {sigma}: largest δ difference {worst:e} resolutions"
        );
        // Most windows of a stream skip the grid.
        assert!(warm_fits * 10 >= fits * 8, "{warm_fits} warm of {fits}");
    }
}

#[test]
fn derivative_matches_central_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(17);
    let (n, m, l, k_max) = (3, 2, 2, 7);
    for trial in 0..3 {
        // A scaled to spectral radius 0.8 so that h_k neither explodes nor vanishes.
        let mut a = gaussian(n, n, &mut rng);
        a *= 0.8 / crate::numeric::model::spectral_radius(&a);
        let model = StateSpace::new(
            a,
            gaussian(n, m, &mut rng),
            gaussian(l, n, &mut rng),
            gaussian(l, m, &mut rng),
        )
        .unwrap();
        let dirs: Vec<FaultDirection> = [
            ("a", FaultTarget::A, n, n),
            ("b", FaultTarget::B, n, m),
            ("c", FaultTarget::C, l, n),
        ]
        .into_iter()
        .map(|(name, target, r, c)| {
            FaultDirection::new(name, target, gaussian(r, c, &mut rng), &model).unwrap()
        })
        .collect();
        let mut fitter = MarkovFitter::new(&model, &dirs, &[(-1.0, 1.0); 3], k_max).unwrap();
        for (d, dir) in dirs.iter().enumerate() {
            let delta = rng.random_range(-0.2..0.2);
            let (h, g) = fitter.markov_and_derivative(d, delta);
            let (h, g) = (h.to_vec(), g.to_vec());
            // h agrees with the model's own Markov parameters.
            let want = dir.apply(&model, delta).unwrap().markov(k_max);
            for k in 1..=k_max {
                assert!((&h[k - 1] - &want.h[k]).amax() < 1e-12 * want.h[k].amax().max(1.0));
            }
            let step = 1e-5;
            let plus = fitter.markov_and_derivative(d, delta + step).0.to_vec();
            let minus = fitter.markov_and_derivative(d, delta - step).0.to_vec();
            let scale = g.iter().map(DMatrix::amax).fold(0.0, f64::max);
            for k in 0..k_max {
                let fd = (&plus[k] - &minus[k]) / (2.0 * step);
                let err = (&fd - &g[k]).amax() / scale;
                // Central differences with step 1e-5: truncation ~step²·h''' ≈ 1e-10,
                // rounding ~eps/step ≈ 1e-11, both far below 1e-7.
                assert!(
                    err < 1e-7,
                    "trial {trial} {} k={}: {err:e}",
                    dir.name,
                    k + 1
                );
            }
        }
    }
}

#[test]
fn noise_free_fit_recovers_delta() {
    let model = paper_model();
    let dir = FaultDirection::a_row1(&model).unwrap();
    let k_max = 8;
    let mut fitter =
        MarkovFitter::new(&model, std::slice::from_ref(&dir), &[STABLE], k_max).unwrap();
    let mut id = Identifier::new(IdentSettings::new(1, 1, 4, 16, Order::Fixed(2))).unwrap();
    for q in 0..15u32 {
        let delta = -1.25 + 1.65 * f64::from(q) / 14.0;
        let mut plant = Plant::new(
            model.clone(),
            vec![dir.clone()],
            Excitation::uniform(0.0, 1.0),
            Noise::default(),
            100 + u64::from(q),
        )
        .unwrap();
        plant.set_fault("a_row1", delta).unwrap();
        let mk = identified(&mut plant, &mut id, k_max);
        let f = fitter.fit(&mk)[0];
        // Noise-free identification is exact to ~1e-13 (NOTES.md: 1e-15 on the paper
        // data), and δ̂ inherits that error divided by ‖g‖ ≥ 1; 1e-8 is the brief's bound.
        assert!(
            f.converged && (f.delta - delta).abs() <= 1e-8,
            "δ = {delta}: {f:?}"
        );
        // stderr ∝ √S with S ~ (1e-13)²: anything above 1e-8 would mean a wrong fit.
        assert!(f.stderr < 1e-8 && f.ssr < 1e-20, "δ = {delta}: {f:?}");
    }
}

/// Coverage statistics of δ̂ ± 2·stderr over `trials` seeded runs.
#[derive(Debug)]
struct Coverage {
    naive: f64,
    raw: f64,
    reported: f64,
    median_stderr: f64,
    median_error: f64,
}

/// Paper plant, a_row1 with δ uniform in the stable interval, σ = 0.01 white output
/// noise, i = 4, j = 100, n = 2, input uniform in [low, high).
fn coverage(trials: u64, k_max: usize, low: f64, high: f64) -> Coverage {
    let model = paper_model();
    let dir = FaultDirection::a_row1(&model).unwrap();
    let mut fitter =
        MarkovFitter::new(&model, std::slice::from_ref(&dir), &[STABLE], k_max).unwrap();
    let mut id = Identifier::new(IdentSettings::new(1, 1, 4, 100, Order::Fixed(2))).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    let naive_over_raw = (fitter.dof as f64 / (k_max - 1) as f64).sqrt() / fitter.t_factor;
    let raw_over_reported = 1.0 / fitter.t_factor;
    let (mut naive, mut raw, mut reported) = (0, 0, 0);
    let (mut stderrs, mut errors) = (Vec::new(), Vec::new());
    for trial in 0..trials {
        let delta = rng.random_range(STABLE.0..STABLE.1);
        let mut plant = Plant::new(
            model.clone(),
            vec![dir.clone()],
            Excitation::Uniform { low, high },
            Noise::measurement(0.01),
            7000 + trial,
        )
        .unwrap();
        plant.set_fault("a_row1", delta).unwrap();
        let mk = identified(&mut plant, &mut id, k_max);
        let f = fitter.fit(&mk)[0];
        let err = (f.delta - delta).abs();
        naive += usize::from(err <= 2.0 * f.stderr * naive_over_raw);
        raw += usize::from(err <= 2.0 * f.stderr * raw_over_reported);
        reported += usize::from(err <= 2.0 * f.stderr);
        stderrs.push(f.stderr);
        errors.push(err);
    }
    let frac = |c: usize| c as f64 / trials as f64;
    Coverage {
        naive: frac(naive),
        raw: frac(raw),
        reported: frac(reported),
        median_stderr: median(&mut stderrs),
        median_error: median(&mut errors),
    }
}

#[test]
fn coverage_of_two_stderr() {
    let c = coverage(200, 8, -0.5, 0.5);
    println!(
        "K = 8, input uniform [-0.5, 0.5), 200 runs: coverage naive {:.3}, s (nu) {:.3}, \
         stderr {:.3}; median stderr {:.3e}, median |error| {:.3e}",
        c.naive, c.raw, c.reported, c.median_stderr, c.median_error
    );
    // The requirement; 200 runs give a binomial sd of 1.5 % around the
    // 95 % measured in 1000 runs, so 90 % is 3 sd away.
    assert!(c.reported >= 0.90, "{c:?}");
    // Not absurdly wide: a t_3 interval is at most ~2.5 median errors per unit of 2σ.
    assert!(c.median_stderr < 4.0 * c.median_error, "{c:?}");
}

/// The coverage table of the module doc (1000 runs per row, about a second).
#[test]
fn coverage_matches_the_module_doc_table() {
    // K, input range, then the table's naive, s, stderr coverage, median stderr and
    // median |δ̂ − δ|.
    let table = [
        (4, -0.5, 0.5, [0.772, 0.772, 0.897, 2.71e-3, 1.47e-3]),
        (8, -0.5, 0.5, [0.707, 0.856, 0.946, 2.57e-3, 1.07e-3]),
        (16, -0.5, 0.5, [0.555, 0.855, 0.948, 2.52e-3, 1.05e-3]),
        (8, 0.0, 1.0, [0.717, 0.858, 0.954, 2.85e-3, 1.20e-3]),
    ];
    for (k_max, low, high, want) in table {
        let c = coverage(1000, k_max, low, high);
        let got = [c.naive, c.raw, c.reported, c.median_stderr, c.median_error];
        // The runs are seeded, so the figures reproduce; the tolerances only absorb
        // rounding (another libm) that moves a run across an interval's edge: 0.01 is 10
        // of 1000 runs, below the binomial sd (0.007..0.015), so a real change shows; the
        // medians are printed to three digits, 2 % covers their rounding.
        for (i, (g, w)) in got.iter().zip(want).enumerate() {
            let tol = if i < 3 { 0.01 } else { 0.02 * w };
            assert!(
                (g - w).abs() <= tol,
                "K = {k_max}, input [{low}, {high}): column {i} is {g:.3e}, the table {w:.3e}: {c:?}"
            );
        }
    }
}

/// The error covariance of the module doc (2000 runs per δ, about a second).
#[test]
fn markov_error_covariance_has_rank_n_m_plus_l() {
    let model = paper_model();
    let dir = FaultDirection::a_row1(&model).unwrap();
    let (k_max, runs) = (8, 2000);
    let mut fitter =
        MarkovFitter::new(&model, std::slice::from_ref(&dir), &[STABLE], k_max).unwrap();
    let mut id = Identifier::new(IdentSettings::new(1, 1, 4, 100, Order::Fixed(2))).unwrap();
    for delta in [-1.2, -0.6, 0.0, 0.3, 0.42] {
        let (h, g) = fitter.markov_and_derivative(0, delta);
        let h = DVector::from_iterator(k_max, h.iter().map(|h| h[(0, 0)]));
        let g = DVector::from_iterator(k_max, g.iter().map(|g| g[(0, 0)]));
        let mut errors = DMatrix::zeros(k_max, runs);
        for run in 0..runs {
            let mut plant = Plant::new(
                model.clone(),
                vec![dir.clone()],
                Excitation::uniform(-0.5, 0.5),
                Noise::measurement(0.01),
                9000 + run as u64,
            )
            .unwrap();
            plant.set_fault("a_row1", delta).unwrap();
            let mk = identified(&mut plant, &mut id, k_max);
            for k in 0..k_max {
                errors[(k, run)] = mk.h[k + 1][(0, 0)] - h[k];
            }
        }
        let mean = errors.column_mean();
        for mut col in errors.column_iter_mut() {
            col -= &mean;
        }
        let cov = &errors * errors.transpose() / runs as f64;
        let along_g = (g.transpose() * &cov * &g)[(0, 0)] / g.norm_squared();
        let perp = cov.trace() - along_g;
        let mut eig: Vec<f64> = cov.symmetric_eigenvalues().iter().copied().collect();
        eig.sort_by(|x, y| y.total_cmp(x));
        let ratio = along_g / (perp / 3.0);
        // Rank n(m + l) = 4: the doc's "fifth eigenvalue over 1000 times below the fourth"
        // (measured 1.2e3 at δ = 0.42, next to the instability, 5e3..2e6 elsewhere). The
        // runs are seeded, so the figures reproduce; the bound is the doc's claim.
        assert!(eig[3] > 1000.0 * eig[4], "δ = {delta}: eigenvalues {eig:?}");
        // Isotropy inside that space: 0.99..1.19 measured away from the instability, 2.66
        // at δ = 0.42. A variance from 2000 runs has a relative sd of √(2/2000) ≈ 3 %, so
        // the bands sit 3 sd or more outside the measured values.
        let band = if delta == 0.42 {
            (2.3, 3.1)
        } else {
            (0.9, 1.3)
        };
        assert!(
            band.0 < ratio && ratio < band.1,
            "δ = {delta}: variance along g / mean of the 3 others {ratio:.2}, want {band:?}"
        );
    }
}

#[test]
fn the_faulty_direction_has_the_smallest_residual() {
    let model = paper_model();
    let e = |r, c, v: &[f64]| DMatrix::from_row_slice(r, c, v);
    let dirs = vec![
        FaultDirection::new(
            "a11",
            FaultTarget::A,
            e(2, 2, &[1.0, 0.0, 0.0, 0.0]),
            &model,
        )
        .unwrap(),
        FaultDirection::new(
            "a12",
            FaultTarget::A,
            e(2, 2, &[0.0, 1.0, 0.0, 0.0]),
            &model,
        )
        .unwrap(),
        FaultDirection::new("b2", FaultTarget::B, e(2, 1, &[0.0, 1.0]), &model).unwrap(),
        FaultDirection::new("c1", FaultTarget::C, e(1, 2, &[1.0, 0.0]), &model).unwrap(),
    ];
    let k_max = 8;
    let mut fitter = MarkovFitter::new(&model, &dirs, &[(-1.0, 1.0); 4], k_max).unwrap();
    let mut id = Identifier::new(IdentSettings::new(1, 1, 4, 16, Order::Fixed(2))).unwrap();
    for (faulty, delta) in [(0, 0.25), (1, -0.3), (2, 0.4), (3, -0.5)] {
        let mut plant = Plant::new(
            model.clone(),
            dirs.clone(),
            Excitation::uniform(-0.5, 0.5),
            Noise::default(),
            5,
        )
        .unwrap();
        plant.set_fault(&dirs[faulty].name, delta).unwrap();
        let mk = identified(&mut plant, &mut id, k_max);
        let fits = fitter.fit(&mk);
        let f = fits[faulty];
        // Noise-free: exact up to the identification's ~1e-13 (see the test above).
        assert!(f.ssr < 1e-20 && (f.delta - delta).abs() < 1e-8, "{f:?}");
        for (d, other) in fits.iter().enumerate().filter(|&(d, _)| d != faulty) {
            // A wrong direction cannot reproduce h_k: its S stays at the size of the
            // fault's own effect on h (here ≥ 1e-3), 17 orders above the right one.
            assert!(
                other.ssr > 1e-4,
                "fault {} but {} fits with S = {:e}",
                dirs[faulty].name,
                dirs[d].name,
                other.ssr
            );
        }
    }
}

#[test]
fn construction_errors() {
    let model = paper_model();
    let dir = FaultDirection::a_row1(&model).unwrap();
    let ok = std::slice::from_ref(&dir);
    assert!(matches!(
        MarkovFitter::new(&model, ok, &[], 8),
        Err(FitError::IntervalCount { got: 0, want: 1 })
    ));
    for bad in [
        (0.0, 0.0),
        (1.0, -1.0),
        (f64::NEG_INFINITY, 0.45),
        (-1.3, f64::NAN),
    ] {
        let err = MarkovFitter::new(&model, ok, &[bad], 8).unwrap_err();
        assert!(matches!(err, FitError::Interval { .. }), "{bad:?}: {err}");
    }
    assert!(matches!(
        MarkovFitter::new(&model, ok, &[STABLE], 0),
        Err(FitError::NoMarkovParameters)
    ));
    // A direction built for another model (3 states) does not fit the paper's.
    let wrong = FaultDirection {
        name: "a3".into(),
        target: FaultTarget::A,
        e: DMatrix::identity(3, 3),
    };
    assert!(matches!(
        MarkovFitter::new(&model, &[wrong], &[STABLE], 8),
        Err(FitError::DirectionShape {
            got_rows: 3,
            want_rows: 2,
            ..
        })
    ));
}

#[test]
fn t_quantile_matches_known_values() {
    // mpmath 1.3 (findroot of 1 − I_(ν/(ν+t²))(ν/2, 1/2)/2 = 0.975, 30 digits), rounded to
    // 6 decimals: the old table's rounding, so 1e-6 holds whatever the last digit.
    for (nu, want) in [
        (1, 12.706205),
        (2, 4.302653),
        (3, 3.182446),
        (10, 2.228139),
        (30, 2.042272),
    ] {
        let t = t_quantile_975(nu);
        assert!((t - want).abs() < 1e-6, "ν = {nu}: {t} vs {want}");
    }
    // mpmath: t_(31, 0.975) = 2.03951344640, t_(1000, 0.975) = 1.96233908083.
    assert!((t_quantile_975(31) - 2.039_513_446_4).abs() < 1e-7);
    assert!((t_quantile_975(1000) - 1.962_339_080_83).abs() < 1e-10);
}

/// B and C directions are fitted in closed form: the same δ̂ as the grid and
/// Levenberg–Marquardt (the iteration forced by dropping the slope), to the iteration's
/// step tolerance, and no larger sum of squares; inside the interval and clamped to
/// its ends; NaN for non-finite ĥ. Noisy windows of the paper plant with b2 and c1
/// faults, and deltas beyond the search interval.
#[test]
fn affine_directions_fit_in_closed_form_as_the_iteration_does() {
    let (dirs, ranges) = four_directions();
    let model = paper_model();
    let mut closed = MarkovFitter::new(&model, &dirs, &ranges, 8).unwrap();
    let mut iterated = closed.clone();
    for d in 2..4 {
        assert!(closed.slope[d].is_some() && closed.slope[0].is_none());
        iterated.slope[d] = None;
    }
    let mut id = Identifier::new(IdentSettings::new(1, 1, 4, 100, Order::Fixed(2))).unwrap();
    let (mut inside, mut clamped) = (0, 0);
    for trial in 0..40u64 {
        let d = 2 + (trial % 2) as usize;
        let (lo, hi) = ranges[d];
        // Every fourth δ beyond the interval: the fit stops on its edge.
        let delta = match trial % 4 {
            3 => hi + 0.5 * (hi - lo),
            _ => lo + (hi - lo) * (0.1 + 0.8 * (trial as f64 / 40.0)),
        };
        let mut plant = Plant::new(
            model.clone(),
            dirs.clone(),
            Excitation::uniform(-0.5, 0.5),
            Noise::measurement(0.01),
            trial,
        )
        .unwrap();
        plant.set_fault(&dirs[d].name, delta).unwrap();
        let markov = identified(&mut plant, &mut id, 8);
        let (a, b) = (closed.fit(&markov)[d], iterated.fit(&markov)[d]);
        assert_eq!(a.iterations, 0);
        assert!(a.converged && b.converged, "{a:?} {b:?}");
        assert!(
            (a.delta - b.delta).abs() <= 1e-6 * a.delta.abs().max(1.0),
            "trial {trial}: closed {a:?}, iterated {b:?}"
        );
        assert!(a.ssr <= b.ssr * (1.0 + 1e-9) + 1e-24, "{a:?} {b:?}");
        assert!(
            (a.stderr - b.stderr).abs() <= 1e-6 * b.stderr,
            "{a:?} {b:?}"
        );
        if a.delta == hi {
            clamped += 1;
        } else {
            inside += 1;
        }
    }
    assert!(
        inside >= 20 && clamped >= 5,
        "{inside} inside, {clamped} clamped"
    );
    let mut bad = Markov::new(1, 1, 8);
    bad.h[3][(0, 0)] = f64::NAN;
    let f = closed.fit(&bad)[2];
    assert!(f.delta.is_nan() && f.ssr.is_nan() && !f.converged, "{f:?}");
}
