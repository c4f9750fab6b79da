//! Accuracy of identification on 23-sample windows of the paper plant with δ on the first
//! row of A, stable and unstable: median and max over 20 seeds of
//! max_k |ĥ_k − h_k| / max(1, |h_k|), k = 1..5, for each channel scaling and rank
//! tolerance (`inf`: the window was refused with an error).
//!
//! Run: `cargo run --release --example unstable_accuracy`

use markov_fdi::numeric::fault::FaultDirection;
use markov_fdi::numeric::ident::Scaling;
use markov_fdi::numeric::sim::paper_model;
use markov_fdi::numeric::window::SampleRows;
use markov_fdi::{IdentSettings, Identifier, Order};
use nalgebra::DVector;
use rand::{Rng, SeedableRng};

fn main() {
    println!("scaling  rank_tol  delta  rho(A)   median      max");
    let default_tol = markov_fdi::numeric::ident::DEFAULT_RANK_TOLERANCE;
    for (scaling, tol) in [
        (Scaling::None, default_tol),
        (Scaling::None, 1e-16),
        (Scaling::Rms, default_tol),
    ] {
        for delta in [0.0, 0.4, 1.0, 1.5, 2.0, 2.5, 3.0, 3.3, 4.0, 4.5] {
            let model = paper_model();
            let faulty = FaultDirection::a_row1(&model)
                .expect("paper direction")
                .apply(&model, delta)
                .expect("a finite delta gives a finite model");
            let truth = faulty.markov(5);
            let mut settings = IdentSettings::new(1, 1, 4, 16, Order::Fixed(2));
            settings.scaling = scaling;
            settings.rank_tolerance = tol;
            let mut id = Identifier::new(settings).expect("valid settings");
            let mut errors: Vec<f64> = (0..20)
                .map(|seed| {
                    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
                    let u: Vec<Vec<f64>> =
                        (0..23).map(|_| vec![rng.random_range(0.0..1.0)]).collect();
                    let y = faulty.simulate(&DVector::zeros(2), &u);
                    let data: Vec<f64> = u.iter().zip(&y).flat_map(|(a, b)| [a[0], b[0]]).collect();
                    match id.identify(&SampleRows::new(1, 1, &data)) {
                        Ok(r) => {
                            let got = r.model.markov(5);
                            (1..=5)
                                .map(|k| {
                                    let t = truth.h[k][(0, 0)];
                                    (got.h[k][(0, 0)] - t).abs() / t.abs().max(1.0)
                                })
                                .fold(0.0, f64::max)
                        }
                        Err(_) => f64::INFINITY,
                    }
                })
                .collect();
            errors.sort_by(f64::total_cmp);
            println!(
                "{:<7} {tol:>9.0e} {delta:>6.1} {:>7.3} {:>9.1e} {:>9.1e}",
                format!("{scaling:?}"),
                faulty.spectral_radius(),
                errors[10],
                errors[19]
            );
        }
    }
}
