//! The per-sample path (push → identify → Markov → residue) allocates nothing once its
//! buffers exist: a counting global allocator checks it. (Its own test binary, because a
//! global allocator applies to the whole binary.)

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use markov_fdi::numeric::ident::{Method, SlowWindows};
use markov_fdi::numeric::model::MarkovScratch;
use markov_fdi::numeric::residue::Residue;
use markov_fdi::{IdentSettings, Identifier, Markov, Order, Window};
use nalgebra::{DMatrix, DVector};

/// The default remedy for windows without a gap.
const EIGEN: SlowWindows = SlowWindows::EigenUpdate;
const INTERSECTION: Method = Method::Intersection;

struct Counting;

thread_local! {
    // Per thread: the test harness runs tests in parallel threads.
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
    // Bytes allocated minus bytes freed while counting (a test frees on its own thread).
    static NET_BYTES: Cell<isize> = const { Cell::new(0) };
}

fn count_one(allocation: bool, bytes: isize) {
    if COUNTING.try_with(Cell::get).unwrap_or(false) {
        let _ = ALLOCATIONS.try_with(|a| a.set(a.get() + usize::from(allocation)));
        let _ = NET_BYTES.try_with(|b| b.set(b.get() + bytes));
    }
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count_one(true, layout.size() as isize);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        count_one(false, -(layout.size() as isize));
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count_one(true, new_size as isize - layout.size() as isize);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Allocations made by `f` on this thread.
fn allocations_in(f: impl FnOnce()) -> usize {
    let before = ALLOCATIONS.with(Cell::get);
    COUNTING.with(|c| c.set(true));
    f();
    COUNTING.with(|c| c.set(false));
    ALLOCATIONS.with(Cell::get) - before
}

/// Heap bytes `f` leaves allocated on this thread (in what it returns or elsewhere).
fn bytes_kept_by<T>(f: impl FnOnce() -> T) -> (T, isize) {
    let before = NET_BYTES.with(Cell::get);
    COUNTING.with(|c| c.set(true));
    let kept = f();
    COUNTING.with(|c| c.set(false));
    (kept, NET_BYTES.with(Cell::get) - before)
}

/// A stream of `len` samples of `channels` channels, uniform in [−0.5, 0.5).
fn uniform_stream(len: usize, channels: usize, seed: u64) -> Vec<f64> {
    use rand::Rng;
    let mut rng = common::rng(seed);
    (0..len * channels)
        .map(|_| rng.random_range(-0.5..0.5))
        .collect()
}

/// The batch path's buffers belong to the thread, not to the identifier: a second
/// batch identifier of the same shape on the thread keeps less than the first by more
/// than H (d × j), which the first identification allocated for both. (On a thread of its own:
/// its pool starts empty.)
#[test]
fn identifiers_on_one_thread_share_the_batch_workspace() {
    std::thread::spawn(share_the_batch_workspace)
        .join()
        .unwrap();
}

fn share_the_batch_workspace() {
    let (m, l, i, j) = (2, 2, 6, 200);
    let settings = IdentSettings::new(m, l, i, j, Order::Fixed(3));
    let data = uniform_stream(settings.window_len(), m + l, 11);
    let mut window = Window::new(m, l, settings.window_len());
    for row in data.chunks_exact(m + l) {
        window.push(&row[..m], &row[m..]).unwrap();
    }
    // The batch identifier alone: nothing else of it is the thread's.
    let fill = |settings: &IdentSettings| {
        let mut id = Identifier::new(settings.clone()).unwrap();
        id.identify(&window).unwrap();
        id
    };
    // The first also keeps what a thread sets up once (the pool, faer's caches).
    let (first, first_bytes) = bytes_kept_by(|| fill(&settings));
    let (second, second_bytes) = bytes_kept_by(|| fill(&settings));
    let (third, third_bytes) = bytes_kept_by(|| fill(&settings));
    let h_bytes = (2 * (m + l) * i * j * std::mem::size_of::<f64>()) as isize;
    assert!(
        second_bytes < h_bytes && third_bytes < h_bytes && first_bytes > h_bytes,
        "the identifiers kept {first_bytes}, {second_bytes} and {third_bytes} bytes (H is \
         {h_bytes})"
    );
    assert_eq!(first.last().model.a(), third.last().model.a());
    assert_eq!(first.last().model.a(), second.last().model.a());
}

/// Plants of two window shapes served by one thread, every window by the batch path:
/// each shape has its workspace in the thread's pool, so alternating between them
/// allocates nothing once both exist.
#[test]
fn plants_of_two_shapes_on_one_thread_allocate_nothing() {
    std::thread::spawn(two_shapes_allocate_nothing)
        .join()
        .unwrap();
}

fn two_shapes_allocate_nothing() {
    use markov_fdi::SlidingIdentifier;
    use markov_fdi::numeric::ident::IdentPath;
    let shapes = [(1usize, 1usize, 4usize, 16usize, 2usize), (2, 2, 6, 200, 3)];
    let mut plants: Vec<(SlidingIdentifier, Vec<f64>, usize)> = shapes
        .iter()
        .enumerate()
        .map(|(k, &(m, l, i, j, n))| {
            let mut settings = IdentSettings::new(m, l, i, j, Order::Fixed(n));
            settings.path = IdentPath::Batch;
            let data = uniform_stream(plants_window_len(&shapes) + 60, m + l, 3 + k as u64);
            (SlidingIdentifier::new(settings).unwrap(), data, m + l)
        })
        .collect();
    let mut step = |t: usize| {
        for (id, data, w) in plants.iter_mut() {
            let row = &data[t * *w..(t + 1) * *w];
            let m = id.settings().n_inputs;
            id.push(&row[..m], &row[m..]).unwrap();
            if id.is_full() {
                id.identify().unwrap();
            }
        }
    };
    let warm = plants_window_len(&shapes) + 2;
    for t in 0..warm {
        step(t);
    }
    let count = allocations_in(|| {
        for t in warm..warm + 40 {
            step(t);
        }
    });
    assert_eq!(count, 0, "{count} allocations in 40 samples of two plants");
}

fn plants_window_len(shapes: &[(usize, usize, usize, usize, usize)]) -> usize {
    shapes
        .iter()
        .map(|&(_, _, i, j, _)| j + 2 * i - 1)
        .max()
        .unwrap()
}

fn per_sample_path_allocates_nothing(
    n: usize,
    m: usize,
    l: usize,
    i: usize,
    j: usize,
    order: Order,
) {
    let mut rng = common::rng(42);
    let model = common::random_stable(n, m, l, &mut rng);
    let settings = IdentSettings::new(m, l, i, j, order);
    let mut id = Identifier::new(settings).unwrap();
    let big_t = id.window_len();
    let samples = big_t + 200;
    let data = common::simulate_gaussian(&model, &DVector::zeros(n), samples, &mut rng);
    let nominal = model.markov(5);
    let mut window = Window::new(m, l, big_t);
    let mut markov = Markov::new(l, m, 5);
    let mut scratch = MarkovScratch::default();
    let mut residue = Residue::new(l, m, 5);
    let mut step = |t: usize| {
        let row = &data[t * (m + l)..(t + 1) * (m + l)];
        window.push(&row[..m], &row[m..]).unwrap();
        if window.is_full() {
            let result = id.identify(&window).unwrap();
            result.model.markov_into(&mut markov, &mut scratch);
            residue.compute_into(&nominal, &markov);
        }
    };
    // Warm up: fill the window and let every buffer take its shape.
    for t in 0..big_t + 1 {
        step(t);
    }
    let count = allocations_in(|| {
        for t in big_t + 1..samples {
            step(t);
        }
    });
    assert_eq!(
        count, 0,
        "n={n} m={m} l={l} i={i} j={j}: {count} allocations in 199 samples"
    );
    assert!(
        residue.max_abs() < 1e-8,
        "the path really ran: residue {}",
        residue.max_abs()
    );
}

#[test]
fn paper_size_path_allocates_nothing() {
    per_sample_path_allocates_nothing(2, 1, 1, 4, 16, Order::Fixed(2));
}

#[test]
fn mimo_path_allocates_nothing() {
    per_sample_path_allocates_nothing(3, 2, 2, 3, 100, Order::Fixed(3));
}

#[test]
fn auto_order_path_allocates_nothing_while_the_order_holds() {
    per_sample_path_allocates_nothing(3, 1, 2, 4, 40, Order::Auto { max: 6 });
}

/// At the commissioned evaporator window (H 168 × 400) the batch path takes faer's SVDs,
/// whose scratch is sized by the first window and kept.
#[test]
fn plant_size_batch_path_allocates_nothing() {
    per_sample_path_allocates_nothing(7, 3, 3, 14, 400, Order::Fixed(7));
}

#[test]
fn the_counter_counts() {
    let count = allocations_in(|| {
        let v: Vec<u64> = Vec::with_capacity(10);
        std::hint::black_box(v);
    });
    assert_eq!(count, 1);
}

#[test]
fn estimator_pipeline_allocates_nothing_per_sample() {
    use markov_fdi::estimator::pipeline::Estimator;
    use markov_fdi::offline::training::train::train_model;
    // Two directions so that isolation and its margin run too.
    let config = common::paper_toml()
        .push(
            "fault",
            common::table(
                "name = \"c1\"\ntarget = \"c\"\ne = [[1.0, 0.0]]\ninterval = [-1.0, 1.0]",
            ),
        )
        .set("detection.calibration_windows", 10_000)
        .set("training.points", 60)
        .config();
    let model = train_model(&config, |_, _| {}).unwrap();
    let mut est = Estimator::new(&config, &model).unwrap();
    let mut plant = config.plant(3).unwrap();
    let samples = plant.run(300);
    for t in 0..100 {
        est.push(
            t as u64,
            &samples[2 * t..2 * t + 1],
            &samples[2 * t + 1..2 * t + 2],
        )
        .unwrap();
    }
    let count = allocations_in(|| {
        for t in 100..300 {
            let e = est
                .push(
                    t as u64,
                    &samples[2 * t..2 * t + 1],
                    &samples[2 * t + 1..2 * t + 2],
                )
                .unwrap();
            std::hint::black_box(e);
        }
    });
    assert_eq!(count, 0, "{count} allocations in 200 samples");
}

/// The sliding identifier (the service's path): tracked steps, step 0, the intersection,
/// the least squares, shadow refreshes of G, and the batch path where it falls back — on
/// noise-free and noisy streams with a fault change inside the counted part.
/// Returns the windows that were tracked with the remedy for slow windows (guard vectors
/// or the updated eigendecomposition, whichever `slow` names).
fn sliding_path_allocates_nothing(
    (n, m, l, i, j): (usize, usize, usize, usize, usize),
    sigma: f64,
    slow: SlowWindows,
    method: Method,
) -> usize {
    use markov_fdi::SlidingIdentifier;
    use markov_fdi::numeric::fault::FaultDirection;
    use rand::Rng;
    let mut rng = common::rng(7);
    let model = common::random_stable(n, m, l, &mut rng);
    let e = DMatrix::from_fn(n, n, |r, c| if r == 0 && c == 0 { 1.0 } else { 0.0 });
    let faulty = FaultDirection::new("a11", markov_fdi::numeric::fault::FaultTarget::A, e, &model)
        .unwrap()
        .apply(&model, 0.05)
        .unwrap();
    let settings = IdentSettings::new(m, l, i, j, Order::Fixed(n));
    let mut settings_refresh = settings.clone();
    settings_refresh.tracking.refresh_interval = 50;
    settings_refresh.tracking.slow_windows = slow;
    settings_refresh.method = method;
    let mut id = SlidingIdentifier::new(settings_refresh).unwrap();
    let big_t = id.window_len();
    let total = 2 * big_t + 600;
    let half = big_t + 300;
    let mut data = common::simulate_gaussian(&model, &DVector::zeros(n), half, &mut rng);
    data.extend(common::simulate_gaussian(
        &faulty,
        &DVector::zeros(n),
        total - half,
        &mut rng,
    ));
    for (t, v) in data.iter_mut().enumerate() {
        if t % (m + l) >= m {
            *v += sigma * rng.random_range(-1.7..1.7);
        }
    }
    let mut markov = Markov::new(l, m, 5);
    let mut scratch = MarkovScratch::default();
    let mut remedied = 0usize;
    let mut step = |t: usize| {
        let row = &data[t * (m + l)..(t + 1) * (m + l)];
        id.push(&row[..m], &row[m..]).unwrap();
        if id.is_full() {
            let result = id.identify().unwrap();
            result.model.markov_into(&mut markov, &mut scratch);
            if result
                .report
                .tracking
                .is_some_and(|t| t.guard_vectors > 0 || t.eigen_update)
            {
                remedied += 1;
            }
        }
    };
    for t in 0..2 * big_t {
        step(t);
    }
    let count = allocations_in(|| {
        for t in 2 * big_t..total {
            step(t);
        }
    });
    assert_eq!(
        count, 0,
        "n={n} m={m} l={l} i={i} j={j} sigma={sigma}: {count} allocations"
    );
    let st = *id.stats();
    assert!(
        st.tracked > 500 && st.refresh > 5,
        "the tracked path really ran: {st:?}"
    );
    remedied
}

#[test]
fn sliding_paper_size_allocates_nothing() {
    sliding_path_allocates_nothing((2, 1, 1, 4, 16), 0.0, EIGEN, INTERSECTION);
    sliding_path_allocates_nothing((2, 1, 1, 4, 16), 0.01, EIGEN, INTERSECTION);
}

/// PO-MOESP's tracked path (the method on the slid G) and its batch fallbacks, noise-free
/// (a rank-deficient past) and noisy, at the paper's size and a plant's.
#[test]
fn sliding_po_moesp_allocates_nothing() {
    sliding_path_allocates_nothing((2, 1, 1, 4, 16), 0.0, EIGEN, Method::PoMoesp);
    sliding_path_allocates_nothing((2, 1, 1, 4, 100), 0.01, EIGEN, Method::PoMoesp);
    sliding_path_allocates_nothing((6, 3, 3, 8, 400), 0.01, EIGEN, Method::PoMoesp);
}

#[test]
fn sliding_mimo_allocates_nothing() {
    sliding_path_allocates_nothing((3, 2, 2, 3, 100), 0.01, EIGEN, INTERSECTION);
}

/// At a plant's size (d = 96, r = 54) the products and the Gram–Schmidt take the tiled
/// kernels (`linalg::blocked`), which allocate nothing either.
#[test]
fn sliding_plant_size_allocates_nothing() {
    sliding_path_allocates_nothing((6, 3, 3, 8, 400), 0.01, EIGEN, INTERSECTION);
    // Noise at the signal's level: no gap after s_r, so the tracker updates the
    // eigendecomposition of G (j ≥ 2p: all 2p pairs; j < 2p: j pairs, one dropped and one
    // added per slide), or iterates with guard vectors and extracts by Rayleigh–Ritz,
    // allocation-free each.
    assert!(sliding_path_allocates_nothing((6, 3, 3, 8, 120), 3.0, EIGEN, INTERSECTION) > 0);
    assert!(sliding_path_allocates_nothing((6, 3, 3, 8, 80), 3.0, EIGEN, INTERSECTION) > 0);
    assert!(
        sliding_path_allocates_nothing(
            (6, 3, 3, 8, 120),
            3.0,
            SlowWindows::GuardVectors,
            INTERSECTION
        ) > 0
    );
}

/// The augmented Rayleigh–Ritz step (`TrackingSettings::augmented`) at a plant's size
/// (d = 168, r = 91), where plain iteration takes about two steps per window and the step
/// decides nearly every window instead: nothing allocated either, including the windows
/// where it misses and the subspace steps follow.
#[test]
fn sliding_augmented_step_allocates_nothing() {
    use markov_fdi::SlidingIdentifier;
    let (n, m, l, i, j, sigma) = (7, 3, 3, 14, 400, 0.003);
    let mut rng = common::rng(11);
    let model = common::random_stable(n, m, l, &mut rng);
    let mut settings = IdentSettings::new(m, l, i, j, Order::Fixed(n));
    // Plain iteration throughout (the default would take the eigen-update at this gap).
    settings.tracking.guard_rate = 1.0;
    let mut id = SlidingIdentifier::new(settings).unwrap();
    let big_t = id.window_len();
    let data = common::simulate_uniform(&model, big_t + 200, sigma, &mut rng);
    let mut markov = Markov::new(l, m, 5);
    let mut markov_scratch = MarkovScratch::default();
    let decided = Cell::new(0usize);
    let mut step = |t: usize| {
        let row = &data[t * (m + l)..(t + 1) * (m + l)];
        id.push(&row[..m], &row[m..]).unwrap();
        if id.is_full() {
            let result = id.identify().unwrap();
            result.model.markov_into(&mut markov, &mut markov_scratch);
            if result.report.tracking.is_some_and(|t| t.augmented > 0) {
                decided.set(decided.get() + 1);
            }
        }
    };
    // The window fills and the tracker learns what plain iteration takes.
    for t in 0..big_t + 40 {
        step(t);
    }
    let before = decided.get();
    let count = allocations_in(|| {
        for t in big_t + 40..big_t + 200 {
            step(t);
        }
    });
    assert_eq!(count, 0, "{count} allocations");
    let decided = decided.get() - before;
    assert!(decided >= 140, "the step decided {decided} of 160 windows");
}
