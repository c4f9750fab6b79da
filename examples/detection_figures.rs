//! The detection figures of the README (section Detection), measured on the paper plant
//! with σ = 0.01 output noise and j = 100 (T = 107):
//!
//! - `arl SAMPLES`: the mean run length between false alarms measured directly on
//!   healthy streams (SAMPLES in all, on two threads) for targets 1e4, 1e5 and 1e6; the
//!   sequential rule's κ for each target comes from `train`'s calibration, and the
//!   detectors of the three targets run on the same Estimates (their scores do not
//!   depend on the target, only κ does; checked).
//! - `delay SEEDS`: detection delays of δ steps on `a_row1` at the 1e6 setting, and of
//!   the per-window rule at 1e-3 on the same streams.
//! - `isolation TRIALS [WINDOWS]`: confusion matrices of four directions (a11, a12, b2,
//!   c1) with the abstaining rule, from one window or from the ssr summed over WINDOWS.
//! - `levels TRIALS`: the one-window level chosen by one scan of the bound over all the
//!   calibration windows against the larger of two halves' (`split_margin_level`), each
//!   checked on five fresh sets of the same size (σ = 0.01).
//! - `streams STREAMS`: the same four directions end to end through the Estimator of a
//!   trained model (sequential detection, one-window and accumulated isolation as the
//!   service runs them): per direction and |δ|, STREAMS faulty streams (signs
//!   alternating), what the alarm's `isolated` says at the end, how many streams ever
//!   named a wrong direction, and how many samples after the raise it first decided.
//!
//! Run: `bash scripts/detection_figures.sh` (release build, `nice`).

use std::time::Instant;

use markov_fdi::config::{Config, DetectionRule};
use markov_fdi::estimator::model_file::FaultModel;
use markov_fdi::estimator::pipeline::Estimator;
use markov_fdi::estimator::sequential::{Detector, Step};
use markov_fdi::message::AlarmEvent;
use markov_fdi::offline::training::calibrate::calibrate_sequential;
use markov_fdi::offline::training::progress::Silent;
use markov_fdi::offline::training::train::train_model;

const PAPER: &str = include_str!("../config/paper.toml");

fn table() -> toml::Table {
    PAPER.parse().expect("config/paper.toml parses")
}

fn set(t: &mut toml::Table, section: &str, key: &str, value: toml::Value) {
    t.entry(section)
        .or_insert_with(|| toml::Value::Table(toml::Table::new()))
        .as_table_mut()
        .expect("a table")
        .insert(key.into(), value);
}

/// The paper plant at σ = 0.01, j = 100, with `rule` and ARL₀ `arl`.
fn noisy(rule: DetectionRule, arl: f64) -> Config {
    let mut t = table();
    set(&mut t, "identification", "columns", 100.into());
    set(&mut t, "noise", "measurement_std", 0.01.into());
    set(&mut t, "detection", "rule", rule.as_str().into());
    set(
        &mut t,
        "detection",
        "mean_samples_between_false_alarms",
        arl.into(),
    );
    Config::from_toml(&t.to_string()).expect("valid config")
}

fn model(config: &Config) -> FaultModel {
    let t0 = Instant::now();
    let model = train_model(config, |_, _| {}).expect("trains");
    let seq = model.sequential.as_ref().expect("calibrated");
    eprintln!(
        "trained in {:.1} s; kappa {:.3} ({}; {} episodes, base {:.2}, rate {:?})",
        t0.elapsed().as_secs_f64(),
        seq.threshold,
        seq.method,
        seq.episodes,
        seq.base_level,
        seq.tail_rate
    );
    model
}

fn arl(samples: u64) {
    let targets = [1e4, 1e5, 1e6];
    let config = noisy(DetectionRule::Sequential, 1e6);
    let model = model(&config);
    let base = model.sequential.clone().expect("calibrated");
    let kappas: Vec<f64> = targets
        .iter()
        .map(|&a| {
            let c = noisy(DetectionRule::Sequential, a);
            let cal = calibrate_sequential(&c, &Silent).expect("calibrates");
            assert!(
                cal.consistency == base.consistency
                    && cal.residue == base.residue
                    && cal.directional == base.directional,
                "the score must not depend on the target"
            );
            cal.threshold
        })
        .collect();
    let threads = 2u64;
    let t0 = Instant::now();
    let counts: Vec<(u64, Vec<u64>)> = std::thread::scope(|s| {
        let hs: Vec<_> = (0..threads)
            .map(|w| {
                let (config, model, kappas) = (&config, &model, &kappas);
                s.spawn(move || {
                    let mut plant = config.plant(1000 + w).expect("plant");
                    let mut est = Estimator::new(config, model).expect("estimator");
                    let mut dets: Vec<Detector> =
                        kappas.iter().map(|&k| Detector::new(k)).collect();
                    let mut raises = vec![0u64; dets.len()];
                    let (mut u, mut y) = ([0.0], [0.0]);
                    let mut windows = 0u64;
                    for _ in 0..samples / threads {
                        let k = plant.step(&mut u, &mut y);
                        let e = est.push(k, &u, &y).expect("sample");
                        let Some(z) = e.score else { continue };
                        windows += 1;
                        let mut raised = false;
                        for (d, r) in dets.iter_mut().zip(raises.iter_mut()) {
                            raised = d.step(z) == Step::Raise;
                            *r += u64::from(raised);
                        }
                        // The Estimator's own detector is the last (1e6) one.
                        let own = est.alarm().is_some_and(|a| a.event == AlarmEvent::Raise);
                        assert_eq!(own, raised, "k {k}");
                    }
                    (windows, raises)
                })
            })
            .collect();
        hs.into_iter().map(|h| h.join().expect("thread")).collect()
    });
    let windows: u64 = counts.iter().map(|c| c.0).sum();
    eprintln!(
        "{windows} healthy windows in {:.0} s",
        t0.elapsed().as_secs_f64()
    );
    println!(
        "| target ARL0 | kappa | false alarms | samples | measured ARL0 | measured / target |"
    );
    println!("|---|---|---|---|---|---|");
    for (i, &target) in targets.iter().enumerate() {
        let n: u64 = counts.iter().map(|c| c.1[i]).sum();
        let measured = windows as f64 / n.max(1) as f64;
        println!(
            "| {target:.0e} | {:.2} | {n} | {windows} | {}{measured:.3e} | {:.2} |",
            kappas[i],
            if n == 0 { "> " } else { "" },
            measured / target
        );
    }
}

/// Delay of the first alarm raised after `onset` (None within `horizon`), per seed.
fn delays(
    config: &Config,
    model: &FaultModel,
    delta: f64,
    seeds: std::ops::Range<u64>,
) -> Vec<Option<u64>> {
    let (onset, horizon) = (400u64, 600u64);
    seeds
        .map(|seed| {
            let mut plant = config.plant(seed).expect("plant");
            let mut est = Estimator::new(config, model).expect("estimator");
            let (mut u, mut y) = ([0.0], [0.0]);
            for _ in 0..onset + horizon {
                if plant.k() == onset {
                    plant.set_fault("a_row1", delta).expect("fault");
                }
                let k = plant.step(&mut u, &mut y);
                est.push(k, &u, &y).expect("sample");
                if k > onset && est.active_alarm().is_some_and(|id| id > onset) {
                    return Some(k - onset);
                }
            }
            None
        })
        .collect()
}

fn delay(seeds: u64) {
    let seq = noisy(DetectionRule::Sequential, 1e6);
    let model = model(&seq);
    let win = noisy(DetectionRule::Window, 1e6);
    println!("| δ | rule | detected | median | p90 | max |");
    println!("|---|---|---|---|---|---|");
    for delta in [0.02, 0.05, 0.1, 0.2] {
        for (name, config) in [("sequential, ARL0 1e6", &seq), ("window, 1e-3", &win)] {
            let d = delays(config, &model, delta, 100..100 + seeds);
            let mut found: Vec<u64> = d.iter().flatten().copied().collect();
            found.sort_unstable();
            let q = |p: f64| {
                found
                    .get(((found.len().max(1) - 1) as f64 * p).round() as usize)
                    .map_or("-".to_string(), u64::to_string)
            };
            println!(
                "| {delta} | {name} | {}/{} | {} | {} | {} |",
                found.len(),
                d.len(),
                q(0.5),
                q(0.9),
                q(1.0)
            );
        }
    }
}

const FOUR: [(&str, &str, &str, Option<[f64; 2]>); 4] = [
    ("a11", "a", "[[1.0, 0.0], [0.0, 0.0]]", None),
    ("a12", "a", "[[0.0, 1.0], [0.0, 0.0]]", None),
    ("b2", "b", "[[0.0], [1.0]]", Some([-1.0, 1.0])),
    ("c1", "c", "[[1.0, 0.0]]", Some([-1.0, 1.0])),
];

fn four_directions(sigma: f64, trials: usize) -> Config {
    let mut t = table();
    let faults: Vec<toml::Value> = FOUR
        .iter()
        .map(|(name, target, e, interval)| {
            let mut text = format!("name = \"{name}\"\ntarget = \"{target}\"\ne = {e}\n");
            if let Some([lo, hi]) = interval {
                text += &format!("interval = [{lo:?}, {hi:?}]\n");
            }
            toml::Value::Table(text.parse().expect("fault table"))
        })
        .collect();
    t.insert("fault".into(), toml::Value::Array(faults));
    set(&mut t, "identification", "columns", 100.into());
    set(&mut t, "excitation", "low", (-0.5).into());
    set(&mut t, "excitation", "high", 0.5.into());
    set(&mut t, "noise", "measurement_std", sigma.into());
    set(
        &mut t,
        "detection",
        "isolation_trials",
        (trials as i64).into(),
    );
    Config::from_toml(&t.to_string()).expect("valid config")
}

/// (true direction, isolated direction, margin) of `trials` faulty streams per
/// direction with δ = ±`size` (alternating): of the first fully faulty window
/// (`windows` = 1), or of the ssr of each direction summed over `windows` consecutive
/// windows (the evidence accumulated over an alarm's samples).
fn isolation_trials(
    config: &Config,
    size: f64,
    trials: usize,
    seed: u64,
    windows: usize,
) -> Vec<(usize, usize, f64)> {
    use markov_fdi::Identifier;
    use markov_fdi::estimator::fit::MarkovFitter;
    use markov_fdi::estimator::fit::{fit_markov_count, isolate_sums};
    use markov_fdi::numeric::window::SampleRows;
    use markov_fdi::offline::training::sbt::window_seed;
    let dirs = config.faults();
    let k_fit = fit_markov_count(config);
    let mut fitter = MarkovFitter::for_config(config).expect("fitter");
    let mut id = Identifier::new(config.ident().clone()).expect("identifier");
    let big_t = id.window_len();
    let mut out = Vec::new();
    let mut sums = vec![0.0; dirs.len()];
    for t in 0..trials * dirs.len() {
        let d = t % dirs.len();
        let delta = if (t / dirs.len()).is_multiple_of(2) {
            size
        } else {
            -size
        };
        let mut plant = config
            .unscheduled_plant(window_seed(seed, t))
            .expect("plant");
        plant
            .set_fault(&dirs[d].direction.name, delta)
            .expect("fault");
        let data = plant.run(2 * big_t + windows - 1);
        sums.iter_mut().for_each(|s| *s = 0.0);
        fitter.reset();
        let mut used = 0;
        for w in 0..windows {
            let rows = SampleRows::new(1, 1, &data[..2 * (2 * big_t + w)]);
            let Ok(r) = id.identify(&rows) else {
                continue;
            };
            let markov = r.model.markov(k_fit);
            for (s, f) in sums.iter_mut().zip(fitter.fit(&markov)) {
                *s += f.ssr;
            }
            used += 1;
        }
        if used == 0 {
            continue;
        }
        let iso = isolate_sums(&sums);
        out.push((d, iso.winner, iso.margin.unwrap_or(f64::INFINITY)));
    }
    out
}

/// Confusion matrices with the abstaining rule: with `windows` = 1 the rule of the
/// Estimate (the level calibrated as `train` does, with `trials` windows per direction
/// and size), tested on other seeds; with more windows, the ssr summed over that many
/// consecutive windows, its level calibrated the same way on accumulated trials.
fn isolation(trials: usize, windows: usize) {
    use markov_fdi::offline::training::calibrate::{calibrate_isolation, margin_level};
    println!(
        "| σ | windows | abstain below margin | \\|δ\\| | a11 | a12 | b2 | c1 | correct among decided | undecided |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|");
    for sigma in [0.01, 0.05] {
        let config = four_directions(sigma, trials);
        let sizes = [0.02, 0.05, 0.1];
        let error = config.detection().isolation_error;
        let level = if windows == 1 {
            let cal = calibrate_isolation(&config, None, &Silent)
                .expect("calibrates")
                .expect("four directions");
            eprintln!(
                "sigma {sigma}: level {:.3}, calibration {} of {} windows decided, {} wrong",
                cal.level, cal.decided, cal.windows, cal.wrong
            );
            cal.level
        } else {
            let calibration: Vec<_> = sizes
                .iter()
                .enumerate()
                .flat_map(|(i, &s)| isolation_trials(&config, s, trials, 9000 + i as u64, windows))
                .collect();
            margin_level(&calibration, error).0
        };
        for (i, &size) in sizes.iter().enumerate() {
            let test = isolation_trials(&config, size, trials, 100 + i as u64, windows);
            let mut confusion = [[0usize; 5]; 4];
            for &(d, w, m) in &test {
                confusion[d][if m >= level { w } else { 4 }] += 1;
            }
            let decided: usize = confusion.iter().map(|r| r[..4].iter().sum::<usize>()).sum();
            let correct: usize = (0..4).map(|d| confusion[d][d]).sum();
            let rows: Vec<String> = confusion
                .iter()
                .map(|r| {
                    format!(
                        "{}, {}, {}, {} (+{} undecided)",
                        r[0], r[1], r[2], r[3], r[4]
                    )
                })
                .collect();
            println!(
                "| {sigma} | {windows} | {level:.2} | {size} | {} | {:.1} % ({correct}/{decided}) | {:.1} % |",
                rows.join(" | "),
                100.0 * correct as f64 / decided.max(1) as f64,
                100.0 * (test.len() - decided) as f64 / test.len().max(1) as f64
            );
        }
    }
}

/// One faulty stream through the Estimator: the fault from `onset` for `horizon` samples.
struct StreamOutcome {
    /// Samples from the onset to the first raise after it (None: not detected).
    delay: Option<u64>,
    /// Raises before the onset (false alarms of the healthy part).
    early: usize,
    /// The first direction `isolated` named after the raise, and samples from the raise.
    first: Option<(usize, u64)>,
    /// What `isolated` says on the last sample (None: undecided, or no alarm).
    last: Option<usize>,
    /// Samples whose `isolated` named another direction than the fault's.
    wrong: usize,
}

fn stream(
    config: &Config,
    model: &FaultModel,
    direction: usize,
    delta: f64,
    seed: u64,
) -> StreamOutcome {
    let (onset, horizon) = (400u64, 1000u64);
    let names: Vec<&str> = FOUR.iter().map(|f| f.0).collect();
    let mut plant = config.plant(seed).expect("plant");
    let mut est = Estimator::new(config, model).expect("estimator");
    let (mut u, mut y) = ([0.0], [0.0]);
    let mut out = StreamOutcome {
        delay: None,
        early: 0,
        first: None,
        last: None,
        wrong: 0,
    };
    let mut raised = None;
    for _ in 0..onset + horizon {
        if plant.k() == onset {
            plant.set_fault(names[direction], delta).expect("fault");
        }
        let k = plant.step(&mut u, &mut y);
        let e = est.push(k, &u, &y).expect("sample");
        let isolated = e
            .isolated
            .as_deref()
            .map(|n| names.iter().position(|&m| m == n).expect("a direction"));
        if let Some(a) = est.alarm()
            && a.event == AlarmEvent::Raise
        {
            if k < onset {
                out.early += 1;
            } else if raised.is_none() {
                raised = Some(k);
                out.delay = Some(k - onset);
            }
        }
        if let (Some(r), Some(d), None) = (raised, isolated, out.first) {
            out.first = Some((d, k - r));
        }
        if isolated.is_some_and(|w| w != direction) {
            out.wrong += 1;
        }
        out.last = isolated;
    }
    if raised.is_none() {
        out.last = None;
    }
    out
}

/// The end-to-end confusion: per σ, |δ| and true direction, what the Estimator's
/// `isolated` says at the end of each faulty stream, and when it first decided.
fn streams(count: u64) {
    println!(
        "| σ | \\|δ\\| | true | detected | median delay | isolated at the end: a11, a12, b2, c1 (+ undecided) | streams wrong: first decision / any sample | first decision after the raise: median (p90) samples |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    for sigma in [0.01, 0.05] {
        // Trained as `train` does, with the default accumulated levels (200 streams).
        let config = four_directions(sigma, 200);
        let model = model(&config);
        if let Some(iso) = &model.isolation {
            let levels: Vec<String> = iso
                .accumulated
                .iter()
                .map(|a| format!("{}: {:.2}", a.windows, a.level))
                .collect();
            eprintln!(
                "sigma {sigma}: one-window level {:.2}; accumulated levels {}",
                iso.level,
                levels.join(", ")
            );
        }
        for size in [0.02, 0.05, 0.1] {
            for (d, four) in FOUR.iter().enumerate() {
                let runs: Vec<StreamOutcome> = (0..count)
                    .map(|s| {
                        let sign = if s % 2 == 0 { 1.0 } else { -1.0 };
                        stream(
                            &config,
                            &model,
                            d,
                            sign * size,
                            50_000 + 1000 * d as u64 + s,
                        )
                    })
                    .collect();
                let mut delays: Vec<u64> = runs.iter().filter_map(|r| r.delay).collect();
                delays.sort_unstable();
                let mut at_end = [0usize; 5];
                for r in &runs {
                    at_end[r.last.unwrap_or(4)] += 1;
                }
                let first_wrong = runs
                    .iter()
                    .filter(|r| r.first.is_some_and(|(w, _)| w != d))
                    .count();
                let wrong = runs.iter().filter(|r| r.wrong > 0).count();
                let mut after: Vec<u64> =
                    runs.iter().filter_map(|r| r.first.map(|f| f.1)).collect();
                after.sort_unstable();
                let q = |v: &[u64], p: f64| {
                    v.get(((v.len().max(1) - 1) as f64 * p).round() as usize)
                        .map_or("–".to_string(), u64::to_string)
                };
                let early: usize = runs.iter().map(|r| r.early).sum();
                println!(
                    "| {sigma} | {size} | {} | {}/{count}{} | {} | {}, {}, {}, {} (+{}) | {first_wrong} / {wrong} | {} ({}) |",
                    four.0,
                    delays.len(),
                    if early > 0 {
                        format!(" ({early} before the fault)")
                    } else {
                        String::new()
                    },
                    q(&delays, 0.5),
                    at_end[0],
                    at_end[1],
                    at_end[2],
                    at_end[3],
                    at_end[4],
                    q(&after, 0.5),
                    q(&after, 0.9),
                );
            }
        }
    }
}

/// The one-window level: one scan of the 95 % bound over all the calibration windows, or
/// the larger of its two halves' levels (what `train` uses), for two calibration sets,
/// each checked on the same five fresh sets (four directions, σ = 0.01, the sizes of
/// `isolation_deltas`).
fn levels(trials: usize) {
    use markov_fdi::offline::training::calibrate::{
        confident_margin_level, isolation_trials as trial_windows, split_margin_level,
    };
    let config = four_directions(0.01, trials);
    let det = config.detection();
    let set = |base: u64| -> Vec<(usize, usize, f64)> {
        det.isolation_deltas
            .iter()
            .enumerate()
            .flat_map(|(i, &s)| {
                trial_windows(&config, s, trials, base + i as u64, None, &Silent).expect("trials")
            })
            .collect()
    };
    let fresh: Vec<_> = (0..5).flat_map(|r| set(100 + 10 * r)).collect();
    println!(
        "| calibration set | rule | level | calibration decided (wrong) | fresh decided | fresh wrong |"
    );
    println!("|---|---|---|---|---|---|");
    for base in [None, Some(9100), Some(9200)] {
        // `train`'s own windows first, then two other sets.
        let calibration = match base {
            None => {
                markov_fdi::offline::training::calibrate::calibration_trials(&config, None, &Silent)
                    .expect("trials")
            }
            Some(b) => set(b),
        };
        let name = base.map_or("train's".to_string(), |b| format!("seed {b}"));
        let block = 2 * config.faults().len();
        for (rule, (level, decided, wrong)) in [
            (
                "one scan",
                confident_margin_level(&calibration, det.isolation_error),
            ),
            (
                "two halves",
                split_margin_level(&calibration, block, det.isolation_error),
            ),
        ] {
            let at: Vec<_> = fresh.iter().filter(|t| t.2 >= level).collect();
            let bad = at.iter().filter(|t| t.0 != t.1).count();
            println!(
                "| {name} ({} windows) | {rule} | {level:.3} | {decided} ({wrong}) | {} of {} | {bad} ({:.2} %) |",
                calibration.len(),
                at.len(),
                fresh.len(),
                100.0 * bad as f64 / at.len().max(1) as f64
            );
        }
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let n = |i: usize, default: u64| args.get(i).and_then(|s| s.parse().ok()).unwrap_or(default);
    match args.get(1).map(String::as_str) {
        Some("arl") => arl(n(2, 10_000_000)),
        Some("delay") => delay(n(2, 100)),
        Some("isolation") => isolation(n(2, 200) as usize, n(3, 1) as usize),
        Some("streams") => streams(n(2, 50)),
        Some("levels") => levels(n(2, 200) as usize),
        _ => eprintln!(
            "usage: detection_figures arl SAMPLES | delay SEEDS | isolation TRIALS [WINDOWS] | levels TRIALS | streams STREAMS"
        ),
    }
}
