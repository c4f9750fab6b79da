//! The effect of the generalised least-squares fit on a trained config: every direction's
//! fit, plain (`MarkovFitter::for_config`) and weighted (`for_model`, the model file's
//! `fit_weights`), side by side on the same windows.
//!
//! 1. Simulated faulty windows (the isolation calibration's: a fresh 2T run of the
//!    configured plant and noise, δ = ±SIZE along each direction, batch path; the
//!    weighted fit with the simulated windows' reference, as a model trained without a
//!    record has it): coverage
//!    of δ̂ ± 2·stderr along the true direction, the share of windows whose smallest
//!    residual is the true direction, and what an abstaining margin level holding the
//!    wrong decisions to 1 % decides (`margin_level`, in-sample for both fits).
//! 2. With a record (the held-out healthy part of a commissioned record, in the plant's
//!    units): every window identified as the service does (the config's operating point
//!    taken off), and per direction the median δ̂, the median δ̂/stderr, and what one
//!    window resolves: 3 × the RMS of δ̂ over those healthy windows (bias included, as
//!    `commission`'s figure, which is the plain fit's linearised δ̂ on the first half).
//!
//! ```text
//! cargo run --release --example gls_effect -- CONFIG MODEL [DATA COLUMNS SKIP_ROWS ROWS]
//! ```
//! (`SIZE=0.1 TRIALS=100` per direction and size by default; COLUMNS as `--columns`, `-`
//! for all.)

use markov_fdi::Identifier;
use markov_fdi::config::Config;
use markov_fdi::estimator::fit::{MarkovFitter, fit_markov_count, isolate_sums};
use markov_fdi::estimator::model_file::FaultModel;
use markov_fdi::numeric::ident::SlidingIdentifier;
use markov_fdi::numeric::model::{Markov, MarkovScratch};
use markov_fdi::numeric::window::{SampleRows, Samples};
use markov_fdi::offline::data::{DataOptions, IoData, parse_columns};
use markov_fdi::offline::parallel::map_indexed;
use markov_fdi::offline::training::calibrate::{
    calibrate, faulty_plant, fit_weights, margin_level, trial_fault,
};
use markov_fdi::offline::training::progress::Silent;

fn env(name: &str, default: f64) -> f64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// Per fit: (covered, winner right, (decided, wrong) at the 1 % level) and trials.
#[derive(Default)]
struct Tally {
    covered: usize,
    right: usize,
    trials: Vec<(usize, usize, f64)>,
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() != 2 && args.len() != 6 {
        eprintln!("usage: gls_effect CONFIG MODEL [DATA COLUMNS SKIP_ROWS ROWS]");
        std::process::exit(2);
    }
    let config = Config::from_toml(&std::fs::read_to_string(&args[0]).expect("config file"))
        .expect("config");
    let text = std::fs::read_to_string(&args[1]).expect("model file");
    let model = FaultModel::from_json(&text).expect("model file");
    model.check_against(&config).expect("model of this config");
    let plain = MarkovFitter::for_config(&config).expect("fitter");
    let weighted = MarkovFitter::for_model(&config, &model).expect("fitter");
    match &model.fit_weights {
        Some(w) => println!("weights: {} (r = {})", w.source, w.rank()),
        None => println!("the model file has no fit weights: both columns are the plain fit"),
    }
    // The simulated windows are the model's plant, not the record's: their healthy mean
    // is the simulated one, so they are fitted with the weights of the simulated
    // windows alone (the threshold calibration's, recomputed here as `train` does).
    let simulated = calibrate(&config, &Silent).expect("threshold windows");
    let weighted_sim = match fit_weights(&config, &simulated, None) {
        Some(w) => plain.clone().with_weights(&w).expect("weights"),
        None => plain.clone(),
    };
    let names: Vec<String> = config
        .faults()
        .iter()
        .map(|f| f.direction.name.clone())
        .collect();
    let size = env("SIZE", 0.1);
    let trials = env("TRIALS", 100.0) as usize;
    let (m, l) = (config.model().n_inputs(), config.model().n_outputs());
    let k_fit = fit_markov_count(&config);
    let dirs = config.faults();
    // Each window: (true d, δ, plain fits, weighted fits) as (δ̂, stderr, ssr) per direction.
    type Fits = Vec<(f64, f64, f64)>;
    let out = map_indexed(
        trials * dirs.len(),
        || {
            Ok::<_, String>((
                plain.clone(),
                weighted_sim.clone(),
                Identifier::new(config.ident().clone()).map_err(|e| e.to_string())?,
            ))
        },
        |(p, w, id), t| {
            let (d, delta) = trial_fault(&config, size, t);
            let data = faulty_plant(&config, size, 0x6e55, t)
                .expect("plant")
                .run(2 * config.ident().window_len());
            let r = id.identify(&SampleRows::new(m, l, &data)).ok()?;
            let markov = r.model.markov(k_fit);
            let pick = |f: &[markov_fdi::estimator::fit::DirectionFit]| -> Fits {
                f.iter().map(|f| (f.delta, f.stderr, f.ssr)).collect()
            };
            let pf = pick(p.fit(&markov));
            let wf = pick(w.fit(&markov));
            Some((d, delta, pf, wf))
        },
    )
    .expect("identifier");
    let mut tally = [Tally::default(), Tally::default()];
    let mut windows = 0;
    for (d, delta, pf, wf) in out.into_iter().flatten() {
        windows += 1;
        for (tally, fits) in tally.iter_mut().zip([&pf, &wf]) {
            let (dh, se, _) = fits[d];
            tally.covered += usize::from((dh - delta).abs() <= 2.0 * se);
            let ssr: Vec<f64> = fits.iter().map(|f| f.2).collect();
            let iso = isolate_sums(&ssr);
            tally.right += usize::from(iso.winner == d);
            tally
                .trials
                .push((d, iso.winner, iso.margin.unwrap_or(f64::INFINITY)));
        }
    }
    println!(
        "simulated faulty windows: {windows} ({} directions x {trials}, |delta| = {size})",
        dirs.len()
    );
    println!(
        "| fit | coverage of 2 stderr | smallest residual right | decided at 1 % wrong (wrong) |"
    );
    println!("|---|---|---|---|");
    for (label, t) in ["plain", "weighted"].iter().zip(&tally) {
        let (_, decided, wrong) = margin_level(&t.trials, 0.01);
        println!(
            "| {label} | {:.3} | {:.3} | {:.3} ({wrong}) |",
            t.covered as f64 / windows as f64,
            t.right as f64 / windows as f64,
            decided as f64 / windows as f64
        );
    }
    if args.len() == 6 {
        healthy_record(&config, &plain, &weighted, &names, &args[2..]);
    }
}

/// Per direction, the median δ̂ and δ̂/stderr over the windows of a healthy record.
fn healthy_record(
    config: &Config,
    plain: &MarkovFitter,
    weighted: &MarkovFitter,
    names: &[String],
    args: &[String],
) {
    let (m, l) = (config.model().n_inputs(), config.model().n_outputs());
    let text = std::fs::read_to_string(&args[0]).expect("data file");
    let opts = DataOptions {
        n_inputs: m,
        n_outputs: l,
        columns: (args[1] != "-").then(|| parse_columns(&args[1]).expect("columns")),
        skip_rows: args[2].parse().expect("skip rows"),
    };
    let rows: usize = args[3].parse().expect("rows");
    let data = IoData::parse(&text, &opts).expect("data").first_rows(rows);
    let op = config.operating_point();
    let k_fit = fit_markov_count(config);
    let mut id = SlidingIdentifier::new(config.ident().clone()).expect("identifier");
    let (mut markov, mut scratch) = (Markov::new(l, m, k_fit), MarkovScratch::default());
    let mut fitters = [plain.clone(), weighted.clone()];
    let p = names.len();
    let mut delta = vec![vec![Vec::new(); p]; 2];
    let mut z = vec![vec![Vec::new(); p]; 2];
    let (mut u, mut y) = (vec![0.0; m], vec![0.0; l]);
    for t in 0..data.len() {
        let s = data.sample(t);
        for (v, (x, o)) in u.iter_mut().zip(s[..m].iter().zip(&op.input)) {
            *v = x - o;
        }
        for (v, (x, o)) in y.iter_mut().zip(s[m..].iter().zip(&op.output)) {
            *v = x - o;
        }
        id.push(&u, &y).expect("sample");
        if !id.is_full() {
            continue;
        }
        let Ok(r) = id.identify() else { continue };
        r.model.markov_into(&mut markov, &mut scratch);
        for (f, fitter) in fitters.iter_mut().enumerate() {
            for (d, fit) in fitter.fit(&markov).iter().enumerate() {
                delta[f][d].push(fit.delta);
                z[f][d].push(fit.delta / fit.stderr);
            }
        }
    }
    let resolves = |v: &[f64]| 3.0 * (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt();
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
    };
    println!(
        "healthy record windows: {} (rows {} of {})",
        delta[0][0].len(),
        data.len(),
        args[0]
    );
    println!(
        "| direction | plain median delta | plain median delta/stderr | weighted median delta | weighted median delta/stderr | one window resolves: plain | weighted |"
    );
    println!("|---|---|---|---|---|---|---|");
    for d in 0..p {
        let (rp, rw) = (resolves(&delta[0][d]), resolves(&delta[1][d]));
        println!(
            "| {} | {:+.4} | {:+.2} | {:+.4} | {:+.2} | {rp:.3} | {rw:.3} |",
            names[d],
            median(&mut delta[0][d]),
            median(&mut z[0][d]),
            median(&mut delta[1][d]),
            median(&mut z[1][d])
        );
    }
}
