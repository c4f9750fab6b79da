//! The tracked path against the batch computation over a long stream: at every slide the
//! window is identified both ways and their Markov parameters compared.
//!
//! Scenario: the paper plant with input uniform in [0, 1) and a fault on `a_row1` whose
//! δ jumps to a new value drawn in the stable interval (−1.25, 0.40) every `hold` samples
//! (so every window is either one LTI system, or a transient holding two). With `m l n i`
//! after the first four arguments: a random stable system of that size
//! (`random_stable_model`, seed 11, the benches' and the NumPy comparison's) with i block
//! rows and a gain fault on its first input (column 1 of B scaled by 1 + δ, δ in
//! (−0.5, 0.5)).
//!
//! Printed per case: slides, the tracked / batch path counts (and batch reasons), the
//! largest and median relative difference max_k |ĥ_k(tracked) − ĥ_k(batch)| / max(1,
//! max_k |ĥ_k(batch)|), k = 0..K, over windows holding one system and over transient
//! windows; under noise also the error against the true h_k of both paths; and the
//! tracked path's and the batch path's time per slide.
//!
//! Run: `cargo run --release --example sliding_equivalence -- [slides] [j] [sigma] [hold]
//! [m l n i]` (defaults 100000, 16, 0, 200, the paper plant's 1 1 2 4). The README's
//! 10⁶-slide figures: `cargo run --release --example sliding_equivalence -- 1000000 16 0`,
//! `… 1000000 100 0.01`; at a MIMO size `… 1000000 400 0.01 200 3 3 6 8`. `COMPARE=0`
//! skips the batch computation, `COMPARE_EVERY=N` compares every N-th slide only (the
//! batch window costs ~10 tracked slides at plant sizes), `GUARD_RATE=1e-9` makes every
//! noisy window use the updated eigendecomposition of G (the records' path), `GUARD_RATE=1`
//! none (plain iteration, with the augmented step where it takes two steps or more),
//! `AUGMENTED=0` plain subspace steps only.

use std::time::Instant;

use markov_fdi::numeric::excitation::Excitation;
use markov_fdi::numeric::fault::{FaultDirection, FaultTarget};
use markov_fdi::numeric::model::MarkovScratch;
use markov_fdi::numeric::sim::{Noise, Plant, paper_model, random_stable_model};
use markov_fdi::{IdentSettings, Identifier, Markov, Order, SlidingIdentifier};
use rand::{Rng, SeedableRng};

const K: usize = 8;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let slides: usize = args.next().map_or(Ok(100_000), |a| a.parse())?;
    let j: usize = args.next().map_or(Ok(16), |a| a.parse())?;
    let sigma: f64 = args.next().map_or(Ok(0.0), |a| a.parse())?;
    let hold: usize = args.next().map_or(Ok(200), |a| a.parse())?;
    let size: Vec<usize> = args.map(|a| a.parse()).collect::<Result<_, _>>()?;
    let (m, l, n, i, range) = match size[..] {
        [] => (1, 1, 2, 4, (-1.25, 0.40)),
        [m, l, n, i] => (m, l, n, i, (-0.5, 0.5)),
        _ => return Err("give all four of m l n i, or none".into()),
    };
    let paper = size.is_empty();
    let nominal = if paper {
        paper_model()
    } else {
        random_stable_model(n, m, l, 11)
    };
    let dir = if paper {
        FaultDirection::a_row1(&nominal)?
    } else {
        let mut e = nalgebra::DMatrix::zeros(n, m);
        e.set_column(0, &nominal.b().column(0));
        FaultDirection::new("gain_u1", FaultTarget::B, e, &nominal)?
    };
    let mut plant = Plant::new(
        nominal.clone(),
        vec![dir.clone()],
        Excitation::Uniform {
            low: std::env::var("INPUT_LOW").map_or(Ok(0.0), |v| v.parse())?,
            high: 1.0,
        },
        Noise::measurement(sigma),
        1,
    )?;
    let mut settings = IdentSettings::new(m, l, i, j, Order::Fixed(n));
    // GUARD_RATE sets `tracking.guard_rate`: a tiny one (1e-9) sends every noisy window
    // to the remedy for slow windows, the updated eigendecomposition of G.
    if let Ok(v) = std::env::var("GUARD_RATE") {
        settings.tracking.guard_rate = v.parse()?;
    }
    // AUGMENTED=0 turns the augmented Rayleigh–Ritz step off (plain subspace steps only).
    if let Ok(v) = std::env::var("AUGMENTED") {
        settings.tracking.augmented = v != "0";
    }
    let big_t = settings.window_len();
    let mut sliding = SlidingIdentifier::new(settings.clone())?;
    let mut batch = Identifier::new(settings)?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let (mut mt, mut mb, mut truth) = (
        Markov::new(l, m, K),
        Markov::new(l, m, K),
        Markov::new(l, m, K),
    );
    let mut scratch = MarkovScratch::default();
    let (mut lti, mut transient) = (Vec::new(), Vec::new());
    let (mut cons_lti, mut cons_first) = (Vec::new(), Vec::new());
    let (mut err_tracked, mut err_batch) = (Vec::new(), Vec::new());
    let (mut t_tracked, mut t_batch) = (0.0f64, 0.0f64);
    let mut last_change = 0usize;
    let mut delta = 0.0;
    let (mut u, mut y) = (vec![0.0; m], vec![0.0; l]);
    let total = slides + big_t;
    // COMPARE=0 skips the batch computation (to profile the sliding path alone).
    let compare = std::env::var("COMPARE").map_or(true, |v| v != "0");
    let every: usize = std::env::var("COMPARE_EVERY").map_or(Ok(1), |v| v.parse())?;
    let mut compared = 0usize;
    let mut updated = 0usize;
    for k in 0..total {
        if k > 0 && k % hold == 0 {
            delta = rng.random_range(range.0..range.1);
            plant.set_fault(&dir.name, delta)?;
            last_change = k;
        }
        plant.step(&mut u, &mut y);
        let t0 = Instant::now();
        sliding.push(&u, &y)?;
        if !sliding.is_full() {
            continue;
        }
        let id = sliding.identify()?;
        updated += usize::from(id.report.tracking.is_some_and(|t| t.eigen_update));
        id.model.markov_into(&mut mt, &mut scratch);
        let consistency = id.report.consistency;
        if last_change + big_t <= k + 1 {
            cons_lti.push(consistency);
        } else if k == last_change + 1 {
            cons_first.push(consistency);
        }
        t_tracked += t0.elapsed().as_secs_f64();
        if !compare || k % every.max(1) != 0 {
            continue;
        }
        compared += 1;
        let t1 = Instant::now();
        let b = batch.identify(&sliding.window())?;
        b.model.markov_into(&mut mb, &mut scratch);
        t_batch += t1.elapsed().as_secs_f64();
        let scale = mb.h.iter().map(|h| h.amax()).fold(1.0, f64::max);
        let diff =
            mt.h.iter()
                .zip(&mb.h)
                .map(|(a, b)| (a - b).amax())
                .fold(0.0, f64::max)
                / scale;
        // The window holds samples k − T + 1 ..= k; one system if the last change is
        // at or before its first sample.
        let one_system = last_change + big_t <= k + 1;
        if one_system {
            lti.push(diff);
            if sigma > 0.0 {
                dir.apply(&nominal, delta)?
                    .markov_into(&mut truth, &mut scratch);
                let err = |m: &Markov| {
                    (1..=5)
                        .map(|i| (m.h[i].clone() - &truth.h[i]).amax())
                        .fold(0.0, f64::max)
                };
                err_tracked.push(err(&mt));
                err_batch.push(err(&mb));
            }
        } else {
            transient.push(diff);
        }
    }
    let st = sliding.stats();
    println!(
        "case: {} (m, l, n) = ({m}, {l}, {n}), i = {i}, j = {j} (T = {big_t}), sigma = {sigma}, hold = {hold}, compared every {every}",
        if paper {
            "paper plant"
        } else {
            "random system"
        }
    );
    println!(
        "slides: {}  tracked: {}  batch: {} (start {}, not_converged {}, breakdown {}, singular {}, refresh {})",
        st.tracked + st.batch,
        st.tracked,
        st.batch,
        st.start,
        st.not_converged,
        st.breakdown,
        st.singular,
        st.refresh
    );
    println!(
        "refresh difference: max {:.2e}, G shadow refreshes {}, steps per tracked window {:.3}, unconverged {}, by the updated eigendecomposition {}",
        st.refresh_max_difference,
        st.gram_refreshes,
        st.steps as f64 / st.tracked.max(1) as f64,
        st.unconverged,
        updated
    );
    report("consistency, one-system windows", &mut cons_lti);
    report("consistency, first sample after a change", &mut cons_first);
    report("one-system windows", &mut lti);
    report("transient windows ", &mut transient);
    if sigma > 0.0 {
        report("error vs truth, tracked", &mut err_tracked);
        report("error vs truth, batch  ", &mut err_batch);
    }
    let n = (st.tracked + st.batch) as f64;
    println!(
        "time per slide: sliding (push + identify + Markov) {:.2} us, batch {:.2} us (per compared window)",
        1e6 * t_tracked / n,
        1e6 * t_batch / compared.max(1) as f64
    );
    Ok(())
}

fn report(name: &str, v: &mut [f64]) {
    if v.is_empty() {
        println!("{name}: none");
        return;
    }
    v.sort_by(f64::total_cmp);
    let mean = v.iter().sum::<f64>() / v.len() as f64;
    println!(
        "{name}: n = {}, median {:.2e}, mean {:.2e}, p99 {:.2e}, max {:.2e}",
        v.len(),
        v[v.len() / 2],
        mean,
        v[(v.len() * 99) / 100],
        v[v.len() - 1]
    );
}
