//! The window-length / accuracy trade under output noise (the table in NOTES.md):
//! median over 20 seeds of max_k |ĥ_k − h_k| (k = 1..5) for the paper plant, input
//! uniform in [−0.5, 0.5), white output noise of std σ.
//!
//! Run: `cargo run --release --example noise_table`

use markov_fdi::numeric::excitation::Excitation;
use markov_fdi::numeric::sim::{Noise, Plant, paper_model};
use markov_fdi::numeric::window::SampleRows;
use markov_fdi::{IdentSettings, Identifier, Order};

fn main() {
    let sizes = [(4usize, 16usize), (4, 100), (4, 400), (10, 1000)];
    print!("| sigma |");
    for (i, j) in sizes {
        print!(" i={i}, j={j} |");
    }
    println!("\n|---|---|---|---|---|");
    let truth = paper_model().markov(5);
    for sigma in [0.001, 0.01, 0.05] {
        print!("| {sigma} |");
        for (i, j) in sizes {
            let mut id = Identifier::new(IdentSettings::new(1, 1, i, j, Order::Fixed(2)))
                .expect("valid settings");
            let mut errors: Vec<f64> = (0..20)
                .map(|seed| {
                    let mut plant = Plant::new(
                        paper_model(),
                        vec![],
                        Excitation::uniform(-0.5, 0.5),
                        Noise::measurement(sigma),
                        seed,
                    )
                    .expect("valid plant");
                    let data = plant.run(j + 2 * i - 1);
                    match id.identify(&SampleRows::new(1, 1, &data)) {
                        Ok(r) => truth.max_abs_diff(&r.model.markov(5), 1),
                        Err(_) => f64::INFINITY,
                    }
                })
                .collect();
            errors.sort_by(f64::total_cmp);
            print!(" {:.1e} |", 0.5 * (errors[9] + errors[10]));
        }
        println!();
    }
}
