//! Memory of one plant's diagnosis state: the heap bytes an `Estimator` holds after its
//! window has filled and its buffers have taken their shapes (measured with a counting
//! global allocator: live bytes before and after building 100 of them, divided by 100),
//! for the paper's window (j = 16) and for j = 100 and j = 1000.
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
    Ok(())
}
