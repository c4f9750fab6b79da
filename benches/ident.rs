//! Per-sample cost of the diagnosis core: push one sample into the window, re-identify
//! (A, B, C, D) and compute h_1..h_5, for the paper's size and larger windows. Also the
//! SVD step alone, ours (Householder + one-sided Jacobi, in place) against nalgebra's
//! allocating SVD of the same Hankel matrix.
//!
//! Then the whole per-sample pipeline of the fault estimator, with one and four fault
//! directions.
//!
//! Run: `cargo bench --bench ident` (reports in target/criterion).

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use markov_fdi::numeric::excitation::Excitation;
use markov_fdi::numeric::model::MarkovScratch;
use markov_fdi::numeric::sim::{Noise, Plant, paper_model, random_stable_model};
use markov_fdi::{IdentSettings, Identifier, Markov, Order, SlidingIdentifier, StateSpace, Window};
use nalgebra::{DMatrix, DVector};

fn data(model: &StateSpace, samples: usize) -> Vec<f64> {
    let mut plant = Plant::new(
        model.clone(),
        vec![],
        Excitation::uniform(-0.5, 0.5),
        Noise::measurement(0.01),
        1,
    )
    .expect("valid plant");
    plant.run(samples)
}

fn mimo_model() -> StateSpace {
    // A 4-state, 2-input, 2-output stable system (two damped oscillators).
    let a = DMatrix::from_row_slice(
        4,
        4,
        &[
            0.6, 0.5, 0.0, 0.0, -0.5, 0.6, 0.0, 0.0, 0.0, 0.0, -0.3, 0.7, 0.0, 0.0, -0.7, -0.3,
        ],
    );
    let b = DMatrix::from_row_slice(4, 2, &[1.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.5, -1.0]);
    let c = DMatrix::from_row_slice(2, 4, &[1.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0, 1.0]);
    StateSpace::new(a, b, c, DMatrix::zeros(2, 2)).expect("valid model")
}

fn per_sample(c: &mut Criterion) {
    let mut group = c.benchmark_group("per_sample");
    let cases: Vec<(&str, StateSpace, usize, usize, usize)> = vec![
        ("siso_n2_i4_j16", paper_model(), 4, 16, 2),
        ("siso_n2_i4_j100", paper_model(), 4, 100, 2),
        ("siso_n2_i4_j400", paper_model(), 4, 400, 2),
        ("mimo2x2_n4_i4_j100", mimo_model(), 4, 100, 4),
    ];
    for (name, model, i, j, n) in cases {
        bench_batch_window(&mut group, name, &model, i, j, n);
    }
    group.finish();
}

/// One batch identification per iteration (`Identifier::identify`, then h_1..h_5), the
/// window sliding by one sample of 1000 + T simulated ones.
fn bench_batch_window(
    group: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>,
    name: &str,
    model: &StateSpace,
    i: usize,
    j: usize,
    n: usize,
) {
    let (m, l) = (model.n_inputs(), model.n_outputs());
    let mut id =
        Identifier::new(IdentSettings::new(m, l, i, j, Order::Fixed(n))).expect("valid settings");
    let big_t = id.window_len();
    let len = big_t + 1000;
    let samples = data(model, len);
    let mut window = Window::new(m, l, big_t);
    let mut markov = Markov::new(l, m, 5);
    let mut scratch = MarkovScratch::default();
    let mut t = 0usize;
    let push = |window: &mut Window, t: &mut usize| {
        let row = &samples[*t * (m + l)..(*t + 1) * (m + l)];
        window.push(&row[..m], &row[m..]).expect("finite sample");
        *t = (*t + 1) % len;
    };
    while !window.is_full() {
        push(&mut window, &mut t);
    }
    group.bench_function(BenchmarkId::from_parameter(name), |bench| {
        bench.iter(|| {
            push(&mut window, &mut t);
            let result = id.identify(&window).expect("identifiable");
            result.model.markov_into(&mut markov, &mut scratch);
            std::hint::black_box(&markov);
        })
    });
}

/// Per sample through the path the service uses (`SlidingIdentifier`: push, identify —
/// tracked, with its trust test — and h_1..h_5), noise σ = 0.01, for the sizes of the
/// NumPy comparison (m, l, n, i, j).
fn sliding(c: &mut Criterion) {
    let mut group = c.benchmark_group("sliding_per_sample");
    let cases: Vec<(usize, usize, usize, usize, usize)> = vec![
        (1, 1, 2, 4, 16),
        (1, 1, 2, 4, 100),
        (1, 1, 2, 4, 400),
        (1, 1, 2, 4, 1000),
        (2, 2, 4, 4, 100),
        (2, 2, 4, 6, 200),
        (3, 3, 6, 8, 400),
        // Evaporator's and glassfurnace's windows as commissioned (random systems).
        (3, 3, 7, 14, 400),
        (3, 6, 7, 14, 150),
    ];
    for (m, l, n, i, j) in cases {
        let model = if (m, l, n) == (1, 1, 2) {
            paper_model()
        } else if (m, l, n) == (2, 2, 4) && i == 4 {
            mimo_model()
        } else {
            random_stable_model(n, m, l, 11)
        };
        let mut id = SlidingIdentifier::new(IdentSettings::new(m, l, i, j, Order::Fixed(n)))
            .expect("valid settings");
        let big_t = id.window_len();
        let len = big_t + 5000;
        let samples = data(&model, len);
        let mut markov = Markov::new(l, m, 5);
        let mut scratch = MarkovScratch::default();
        let mut t = 0usize;
        let push = |id: &mut SlidingIdentifier, t: &mut usize| {
            let row = &samples[*t * (m + l)..(*t + 1) * (m + l)];
            id.push(&row[..m], &row[m..]).expect("finite sample");
            *t = (*t + 1) % len;
        };
        while !id.is_full() {
            push(&mut id, &mut t);
        }
        let name = format!("m{m}_l{l}_n{n}_i{i}_j{j}");
        group.bench_function(BenchmarkId::from_parameter(&name), |bench| {
            bench.iter(|| {
                push(&mut id, &mut t);
                let result = id.identify().expect("identifiable");
                result.model.markov_into(&mut markov, &mut scratch);
                std::hint::black_box(&markov);
            })
        });
        // Which path the measured samples took (the figure is only the tracked path's
        // if nearly all of them were tracked).
        let st = id.stats();
        eprintln!(
            "{name}: tracked {}, batch {} (not converged {}, breakdown {}, singular {}), \
             steps per tracked sample {:.2}",
            st.tracked,
            st.batch,
            st.not_converged,
            st.breakdown,
            st.singular,
            st.steps as f64 / st.tracked.max(1) as f64
        );
    }
    group.finish();
}

fn svd_step(c: &mut Criterion) {
    let mut group = c.benchmark_group("svd_of_hankel");
    for j in [16usize, 100, 400] {
        let samples = data(&paper_model(), j + 7);
        // Hᵀ: j × 16 (i = 4, m = l = 1).
        let ht = DMatrix::from_fn(j, 16, |t, c| samples[2 * t + c]);
        let mut work = ht.clone();
        let mut v = DMatrix::zeros(16, 16);
        let mut s = DVector::zeros(16);
        group.bench_function(BenchmarkId::new("householder_jacobi", j), |bench| {
            bench.iter(|| {
                work.copy_from(&ht);
                markov_fdi::numeric::linalg::householder_r(&mut work);
                markov_fdi::numeric::linalg::jacobi_svd(&mut work, j.min(16), &mut v, &mut s);
                std::hint::black_box(&s);
            })
        });
        let h = ht.transpose();
        group.bench_function(BenchmarkId::new("nalgebra_svd", j), |bench| {
            bench.iter(|| std::hint::black_box(h.clone().svd(true, false)))
        });
    }
    // Where the batch path switches from Jacobi to faer (ident::batch::DENSE_MIN_ROWS):
    // the SVD with all of U of the paper plant's d × 2d block Hankel H (i = d/4 block
    // rows, σ = 0.01), both ways.
    use markov_fdi::numeric::linalg::dense::{DenseScratch, svd_left};
    for d in [16usize, 24, 32, 48, 96] {
        let samples = data(&paper_model(), 3 * d);
        let h = DMatrix::from_fn(d, 2 * d, |r, c| samples[2 * c + r]);
        let ht = h.transpose();
        let mut work = ht.clone();
        let (mut u, mut s) = (DMatrix::zeros(d, d), DVector::zeros(d));
        group.bench_function(BenchmarkId::new("jacobi_d", d), |bench| {
            bench.iter(|| {
                work.copy_from(&ht);
                markov_fdi::numeric::linalg::householder_r(&mut work);
                markov_fdi::numeric::linalg::jacobi_svd(&mut work, d, &mut u, &mut s);
                std::hint::black_box(&s);
            })
        });
        let mut scratch = DenseScratch::default();
        group.bench_function(BenchmarkId::new("faer_d", d), |bench| {
            bench.iter(|| {
                svd_left(&h, s.as_mut_slice(), &mut u, &mut scratch).expect("converges");
                std::hint::black_box(&s);
            })
        });
    }
    group.finish();
}

/// The whole per-sample pipeline of one plant (`Estimator::push`: identify, Markov,
/// residue, detection, model-based fit of every direction, network) with the paper's
/// window, for one fault direction and for four.
fn estimator(c: &mut Criterion) {
    use markov_fdi::config::{Config, PAPER_TOML, Training};
    use markov_fdi::estimator::pipeline::Estimator;
    use markov_fdi::offline::training::train::train_model;
    let four = PAPER_TOML.replace(
        "[identification]",
        "[[fault]]\nname = \"a11\"\ntarget = \"a\"\ne = [[1.0, 0.0], [0.0, 0.0]]\n\n\
         [[fault]]\nname = \"b2\"\ntarget = \"b\"\ne = [[0.0], [1.0]]\ninterval = [-1.0, 1.0]\n\n\
         [[fault]]\nname = \"c1\"\ntarget = \"c\"\ne = [[1.0, 0.0]]\ninterval = [-1.0, 1.0]\n\n\
         [identification]",
    );
    let mut group = c.benchmark_group("estimator_push");
    for (name, text) in [
        ("paper_1_direction", PAPER_TOML.to_string()),
        ("paper_4_directions", four),
    ] {
        let config = Config::from_toml(&text).expect("valid config");
        let training = Training {
            points: 60,
            ..config.training().clone()
        };
        let config = config.with_training(training).expect("valid training");
        let model = train_model(&config, |_, _| {}).expect("trains");
        let mut est = Estimator::new(&config, &model).expect("fits the config");
        let mut plant = config.plant(1).expect("valid plant");
        let (mut u, mut y) = ([0.0], [0.0]);
        group.bench_function(BenchmarkId::from_parameter(name), |bench| {
            bench.iter(|| {
                let k = plant.step(&mut u, &mut y);
                std::hint::black_box(est.push(k, &u, &y).expect("finite sample"));
            })
        });
    }
    group.finish();
}

/// The tracked path's products at the commissioned DaISy windows' sizes, d = 2p by
/// r = 2mi + n (evaporator 168 × 91, glassfurnace 252 × 91): G Q, the symmetric Qᵀ Y, Q B
/// and the Gram–Schmidt of G Q, as `linalg` runs them (the tiled kernels on CPUs with
/// AVX2/FMA or AVX-512). Flops: 2d²r, d·r² (half of Qᵀ Y), 2d·r², about 2d·r².
fn products(c: &mut Criterion) {
    use markov_fdi::numeric::linalg::{gram, mat_mul, orthonormalize, orthonormalize_scratch};
    use rand::{Rng, SeedableRng};
    let mut group = c.benchmark_group("tracked_products");
    for (d, r) in [(168usize, 91usize), (252, 91)] {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let h: Vec<f64> = (0..d * d).map(|_| rng.random_range(-1.0..1.0)).collect();
        // G = H Hᵀ (symmetric positive definite), Q random, Y = G Q.
        let mut g = vec![0.0; d * d];
        let mut ht = vec![0.0; d * d];
        for row in 0..d {
            for col in 0..d {
                ht[row * d + col] = h[col * d + row];
            }
        }
        mat_mul(&mut g, &h, &ht, d, d, d);
        let q: Vec<f64> = (0..d * r).map(|_| rng.random_range(-1.0..1.0)).collect();
        let (mut y, mut z, mut b) = (vec![0.0; d * r], vec![0.0; d * r], vec![0.0; r * r]);
        mat_mul(&mut y, &g, &q, d, d, r);
        let mut scratch = vec![0.0; orthonormalize_scratch(r)];
        let name = format!("d{d}_r{r}");
        group.bench_function(BenchmarkId::new("g_times_q", &name), |bench| {
            bench.iter(|| mat_mul(&mut z, &g, &q, d, d, r))
        });
        group.bench_function(BenchmarkId::new("qt_y", &name), |bench| {
            bench.iter(|| gram(&mut b, &q, &y, d, r))
        });
        group.bench_function(BenchmarkId::new("q_times_b", &name), |bench| {
            bench.iter(|| mat_mul(&mut z, &q, &b, d, r, r))
        });
        group.bench_function(BenchmarkId::new("gram_schmidt", &name), |bench| {
            bench.iter(|| assert!(orthonormalize(&mut z, &y, d, r, &mut scratch)))
        });
    }
    // The updated eigendecomposition's V U (d × K by K × K; K = 168 pairs at evaporator,
    // 150 at glassfurnace): the tiles against faer's product.
    for (d, k) in [(168usize, 168usize), (252, 150)] {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(6);
        let v: Vec<f64> = (0..d * k).map(|_| rng.random_range(-1.0..1.0)).collect();
        let u: Vec<f64> = (0..k * k).map(|_| rng.random_range(-1.0..1.0)).collect();
        let mut out = vec![0.0; d * k];
        let name = format!("d{d}_k{k}");
        group.bench_function(BenchmarkId::new("v_times_u_tiles", &name), |bench| {
            bench.iter(|| mat_mul(&mut out, &v, &u, d, k, k))
        });
        group.bench_function(BenchmarkId::new("v_times_u_faer", &name), |bench| {
            bench.iter(|| {
                faer::linalg::matmul::matmul(
                    faer::MatMut::from_column_major_slice_mut(&mut out, d, k),
                    faer::Accum::Replace,
                    faer::MatRef::from_column_major_slice(&v, d, k),
                    faer::MatRef::from_column_major_slice(&u, k, k),
                    1.0,
                    faer::Par::Seq,
                )
            })
        });
    }
    group.finish();
}

/// The parts of a window without a clean gap (the records), on random data of the
/// records' sizes: one slide's two rank-one updates of G's eigendecomposition
/// (`UpdatedEigen`: the downdate by the leaving column, the update by the entering one;
/// d = 168 with all 168 pairs as at evaporator, d = 252 with j = 150 pairs as at
/// glassfurnace, where the downdate's pair at rounding is dropped), and the intersection's
/// 7 largest eigenpairs of a 91 × 91 matrix (`symmetric_eigen_largest`, bisection) against
/// `symmetric_eigen_top` (every eigenvalue by QL). Run: `cargo bench --bench ident --
/// eigen_update`.
fn eigen_update(c: &mut Criterion) {
    use markov_fdi::numeric::linalg::{
        EigenScratch, ORTHOGONAL_CLUSTER, UpdatedEigen, symmetric_eigen_largest,
        symmetric_eigen_top,
    };
    use rand::{Rng, SeedableRng};
    let mut group = c.benchmark_group("eigen_update");
    for (d, j) in [(168usize, 400usize), (252, 150)] {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let columns: Vec<Vec<f64>> = (0..j + 4000)
            .map(|_| (0..d).map(|_| rng.random_range(-0.5..0.5)).collect())
            .collect();
        let mut e = UpdatedEigen::new(d, d.min(j));
        for col in &columns[..j] {
            assert!(e.update(col, 1.0, true));
        }
        let rank_is_j = j <= d;
        let mut next = 0usize;
        group.bench_function(BenchmarkId::new("slide", format!("d{d}_j{j}")), |bench| {
            bench.iter(|| {
                let k = next % 4000;
                next += 1;
                assert!(e.update(&columns[k], -1.0, false));
                if rank_is_j {
                    e.remove_smallest();
                }
                assert!(e.update(&columns[j + k], 1.0, true));
            })
        });
    }
    let (r, k) = (91usize, 7usize);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(10);
    let x: Vec<f64> = (0..r * r).map(|_| rng.random_range(-1.0..1.0)).collect();
    let mut sym = vec![0.0; r * r];
    for i in 0..r {
        for l in 0..r {
            sym[i * r + l] = x[i * r + l] + x[l * r + i];
        }
    }
    let mut scratch = EigenScratch::new(r, k);
    let (mut w, mut v, mut work) = (vec![0.0; r], vec![0.0; r * k], vec![0.0; r * r]);
    for (name, all) in [("bisection", false), ("all_by_ql", true)] {
        group.bench_function(BenchmarkId::new("intersection_r91_n7", name), |bench| {
            bench.iter(|| {
                work.copy_from_slice(&sym);
                let entry = if all {
                    symmetric_eigen_top
                } else {
                    symmetric_eigen_largest
                };
                assert!(entry(
                    &mut work,
                    r,
                    k,
                    ORTHOGONAL_CLUSTER,
                    &mut w,
                    &mut v,
                    &mut scratch
                ));
            })
        });
    }
    group.finish();
}

/// The batch path alone (`Identifier::identify`: one window from scratch, then h_1..h_5),
/// σ = 0.01, at the paper's size and at the commissioned DaISy windows' sizes (random
/// systems): evaporator (m, l, n, i, j) = (3, 3, 7, 14, 400), H 168 × 400, and
/// glassfurnace (3, 6, 7, 14, 150), H 252 × 150. The window slides by one sample per
/// iteration. Run: `cargo bench --bench ident -- batch_window`.
fn batch_window(c: &mut Criterion) {
    let mut group = c.benchmark_group("batch_window");
    for (m, l, n, i, j) in [(1, 1, 2, 4, 16), (3, 3, 7, 14, 400), (3, 6, 7, 14, 150)] {
        let model = if (m, l, n) == (1, 1, 2) {
            paper_model()
        } else {
            random_stable_model(n, m, l, 11)
        };
        // Tens of milliseconds per window at the plant sizes: fewer samples.
        group.sample_size(if i > 4 { 20 } else { 100 });
        bench_batch_window(
            &mut group,
            &format!("m{m}_l{l}_n{n}_i{i}_j{j}"),
            &model,
            i,
            j,
            n,
        );
    }
    group.finish();
}

criterion_group!(
    benches,
    per_sample,
    sliding,
    svd_step,
    estimator,
    products,
    eigen_update,
    batch_window
);
criterion_main!(benches);
