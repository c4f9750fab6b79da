//! Memory of one plant's diagnosis state: the heap bytes an `Estimator` holds after its
//! window has filled and its buffers have taken their shapes (measured with a counting
//! global allocator: live bytes before and after building 100 of them, divided by 100),
//! for the paper's window (j = 16) and for j = 100 and j = 1000; then the sliding
//! identifier alone at the DaISy plant sizes, with the room for the updated
//! eigendecomposition (default), for guard vectors, and for neither.
//!
//! Run: `cargo run --release --example plant_memory`

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicIsize, Ordering};

use markov_fdi::config::{Config, Detection, Training};
use markov_fdi::estimator::pipeline::Estimator;
use markov_fdi::numeric::ident::IdentSettings;
use markov_fdi::offline::training::train::train_model;

struct Counting;

static LIVE: AtomicIsize = AtomicIsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        LIVE.fetch_add(layout.size() as isize, Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        LIVE.fetch_sub(layout.size() as isize, Ordering::Relaxed);
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        LIVE.fetch_add(
            new_size as isize - layout.size() as isize,
            Ordering::Relaxed,
        );
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

const PLANTS: usize = 100;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    println!("| window | T | heap bytes per plant |");
    println!("|---|---|---|");
    for columns in [16usize, 100, 1000] {
        // Small training and calibration runs: the memory of a plant does not depend
        // on them.
        let paper = Config::paper();
        let ident = IdentSettings {
            columns,
            ..paper.ident().clone()
        };
        let training = Training {
            points: 40,
            heldout_points: 10,
            ..paper.training().clone()
        };
        let detection = Detection {
            false_alarm: 5e-3,
            calibration_windows: 2000,
            ..paper.detection().clone()
        };
        let config = paper
            .with_ident(ident)?
            .with_training(training)?
            .with_detection(detection)?;
        let model = train_model(&config, |_, _| {})?;
        let mut plant = config.plant(1)?;
        let big_t = config.ident().window_len();
        let samples = plant.run(big_t + 50);
        let before = LIVE.load(Ordering::Relaxed);
        let mut estimators = Vec::with_capacity(PLANTS);
        for _ in 0..PLANTS {
            let mut est = Estimator::new(&config, &model)?;
            for (k, row) in samples.chunks_exact(2).enumerate() {
                est.push(k as u64, &row[..1], &row[1..])?;
            }
            estimators.push(est);
        }
        let after = LIVE.load(Ordering::Relaxed);
        // The Vec of estimators counts too: its share is the struct itself, per plant.
        let measured = (after - before) as usize / PLANTS;
        println!("| i = 4, j = {columns} | {big_t} | {measured} |");
        drop(estimators);
    }
    sliding_at_plant_sizes()?;
    Ok(())
}

/// The identifier alone (`SlidingIdentifier`: window, G and its shadow, the tracker, the
/// batch path's workspace and faer's scratch) at the commissioned DaISy sizes, with room
/// for the updated eigendecomposition of G (the default), for guard vectors instead, and
/// for neither (`guard_rate` = 1), after one full window of pseudo-random data identified
/// once.
fn sliding_at_plant_sizes() -> Result<(), Box<dyn std::error::Error>> {
    use markov_fdi::SlidingIdentifier;
    use markov_fdi::numeric::ident::{Order, SlowWindows};
    println!();
    println!("| (m, l, n, i, j) | slow windows | heap bytes per identifier |");
    println!("|---|---|---|");
    const COUNT: usize = 10;
    for (m, l, j) in [(3usize, 3usize, 400usize), (3, 6, 150)] {
        for (name, slow, guard_rate) in [
            ("eigen_update", SlowWindows::EigenUpdate, 0.01),
            ("guard_vectors", SlowWindows::GuardVectors, 0.01),
            ("neither (guard_rate 1)", SlowWindows::EigenUpdate, 1.0),
        ] {
            let mut settings = IdentSettings::new(m, l, 14, j, Order::Fixed(7));
            settings.tracking.guard_rate = guard_rate;
            settings.tracking.slow_windows = slow;
            let mut seed = 7u64;
            let samples: Vec<f64> = (0..(settings.window_len() + 1) * (m + l))
                .map(|_| {
                    seed = seed
                        .wrapping_mul(6_364_136_223_846_793_005)
                        .wrapping_add(1_442_695_040_888_963_407);
                    ((seed >> 11) as f64 / (1u64 << 53) as f64) - 0.5
                })
                .collect();
            let before = LIVE.load(Ordering::Relaxed);
            let mut all = Vec::with_capacity(COUNT);
            for _ in 0..COUNT {
                let mut id = SlidingIdentifier::new(settings.clone())?;
                for row in samples.chunks_exact(m + l) {
                    id.push(&row[..m], &row[m..])?;
                }
                id.identify()?;
                all.push(id);
            }
            let after = LIVE.load(Ordering::Relaxed);
            let measured = (after - before) as usize / COUNT;
            println!("| {m}, {l}, 7, 14, {j} | {name} | {measured} |");
            drop(all);
        }
    }
    Ok(())
}
