//! The `markov-fdi` binary: simulate → identify round trip, sliding output, bad input,
//! and (optionally, when ../shared is present) real DaISy data.

mod common;

use common::{
    PAPER, PATIENCE, bin, client_session, paper_toml, schedule, spawn, terminate, tmp, wait_alive,
    wait_exit,
};

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::Output;

use markov_fdi::message::{Estimate, HealthState};
use serde_json::Value;

/// `identify --data DATA --inputs 1 --outputs 1 --block-rows 4` followed by `rest`.
fn identify_siso<'a>(data: &'a str, rest: &[&'a str]) -> Vec<&'a str> {
    let mut args = vec![
        "identify",
        "--data",
        data,
        "--inputs",
        "1",
        "--outputs",
        "1",
        "--block-rows",
        "4",
    ];
    args.extend_from_slice(rest);
    args
}

fn run(args: &[&str]) -> Output {
    bin().args(args).output().expect("binary runs")
}

fn ok_json(args: &[&str]) -> Value {
    let out = run(args);
    assert!(
        out.status.success(),
        "{args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("one JSON object")
}

fn err_text(args: &[&str]) -> String {
    let out = run(args);
    assert!(!out.status.success(), "{args:?} should fail");
    assert!(out.stdout.is_empty(), "nothing on stdout on error");
    let text = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(!text.contains("panicked"), "{text}");
    text
}

fn simulate(samples: usize, config: &str) -> PathBuf {
    let path = tmp(&format!("sim-{samples}.dat"));
    let out = run(&[
        "simulate",
        "--config",
        config,
        "--samples",
        &samples.to_string(),
        "--out",
        path.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    path
}

#[test]
fn simulate_then_identify_round_trip() {
    let data = simulate(200, PAPER);
    let v = ok_json(&identify_siso(
        data.to_str().unwrap(),
        &["--order", "auto", "--markov", "5"],
    ));
    assert_eq!(v["n"], 2);
    assert_eq!(v["samples"], 200);
    let truth = [0.0, 1.0, -1.2, 0.54, -0.468, 0.2556];
    let markov = v["markov"].as_array().unwrap();
    assert_eq!(markov.len(), 6);
    for (k, want) in truth.iter().enumerate() {
        let got = markov[k][0][0].as_f64().unwrap();
        assert!((got - want).abs() < 1e-9, "h{k} = {got}");
    }
    for key in [
        "a",
        "b",
        "c",
        "d",
        "eigenvalues",
        "singular_values",
        "consistency",
    ] {
        assert!(!v[key].is_null(), "missing {key}");
    }
    assert!(v["consistency"].as_f64().unwrap() < 1e-13);
    let ev = v["eigenvalues"].as_array().unwrap();
    assert!((ev[0][0].as_f64().unwrap() - 0.456776).abs() < 1e-6);
}

#[test]
fn sliding_prints_one_line_per_position_and_shows_a_fault() {
    let config = tmp("fault.toml");
    let text = std::fs::read_to_string(PAPER).unwrap()
        + "\n[[schedule]]\nfault = \"a_row1\"\nstart = 50\ndelta = 0.3\n";
    std::fs::write(&config, text).unwrap();
    let data = simulate(120, config.to_str().unwrap());
    // The batch path reads the consistency ratio from H (floor ~1e-16), the tracked path
    // from H Hᵀ (floor ~1e-8).
    for (path, pure) in [("batch", 1e-13), ("tracked", 1e-7)] {
        let out = run(&identify_siso(
            data.to_str().unwrap(),
            &[
                "--order",
                "2",
                "--sliding",
                "--window",
                "23",
                "--path",
                path,
            ],
        ));
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let lines: Vec<Value> = String::from_utf8(out.stdout)
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(lines.len(), 120 - 23 + 1);
        let mut tracked = 0;
        for line in &lines {
            let k = line["k"].as_u64().unwrap();
            let cons = line["consistency"].as_f64().unwrap();
            // The A fault set at k = 50 shows in y(51); the window is pure again from k = 72.
            if (51..72).contains(&k) {
                assert!(cons > 1e-6, "{path} k={k} {cons:e}");
            } else {
                assert!(cons < pure, "{path} k={k} {cons:e}");
            }
            if k >= 72 {
                // h2 = −1.2 + δ once the window holds only the faulty plant.
                let h2 = line["markov"][2][0][0].as_f64().unwrap();
                assert!((h2 - (-0.9)).abs() < 1e-9, "{path} k={k} h2={h2}");
            }
            tracked += usize::from(line["path"] == "tracked");
        }
        if path == "batch" {
            assert_eq!(tracked, 0);
        } else {
            // Only the first window (and none of the others) needs the batch SVD.
            assert_eq!(lines[0]["path"], "batch");
            assert_eq!(lines[0]["fallback"], "start");
            assert_eq!(tracked, lines.len() - 1);
        }
    }
}

#[test]
fn sliding_timing_prints_markov_lines_and_a_summary() {
    let data = simulate(210, PAPER);
    let out = run(&identify_siso(
        data.to_str().unwrap(),
        &["--order", "2", "--sliding", "--window", "23", "--timing"],
    ));
    assert!(out.status.success());
    let lines: Vec<Value> = String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 210 - 23 + 1);
    // k and h_0..h_5 only; h_1 = 1 of the paper plant.
    assert_eq!(lines[0].as_object().unwrap().len(), 2);
    assert_eq!(lines[5]["markov"].as_array().unwrap().len(), 6);
    assert!((lines[5]["markov"][1][0][0].as_f64().unwrap() - 1.0).abs() < 1e-9);
    let summary: Value =
        serde_json::from_str(String::from_utf8(out.stderr).unwrap().trim()).unwrap();
    assert_eq!(summary["windows"], 188);
    assert_eq!(
        summary["tracked"].as_u64().unwrap() + summary["batch"].as_u64().unwrap(),
        188
    );
    assert!(summary["identify_ns_per_window"].as_f64().unwrap() > 0.0);
}

#[test]
fn print_config_is_the_valid_default() {
    let out = run(&["print-config"]);
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    assert_eq!(text, std::fs::read_to_string(PAPER).unwrap());
    markov_fdi::config::Config::from_toml(&text).unwrap();
}

fn write(name: &str, text: &str) -> String {
    let path = tmp(name);
    std::fs::write(&path, text).unwrap();
    path.to_str().unwrap().to_string()
}

fn identify_err(file: &str, order: &str) -> String {
    err_text(&identify_siso(file, &["--order", order]))
}

#[test]
fn bad_data_gives_clear_errors() {
    let ragged = write("ragged.dat", "1 2\n3 4\n5 6 7\n");
    assert!(identify_err(&ragged, "2").contains("line 3 has 3 columns"));
    let nan = write("nan.dat", "1 2\n3 nan\n");
    assert!(identify_err(&nan, "2").contains("non-finite"));
    let short = write("short.dat", "1 2\n3 4\n5 6\n");
    assert!(identify_err(&short, "2").contains("not enough samples"));
    let one_col = write("one.dat", "1\n2\n3\n");
    assert!(identify_err(&one_col, "2").contains("need 2"));
    let text: String = (0..40)
        .map(|k| format!("0.5 {}\n", 0.1 * k as f64))
        .collect();
    let constant = write("const.dat", &text);
    assert!(identify_err(&constant, "2").contains("persistently exciting"));
    let data = simulate(100, PAPER);
    let e = identify_err(data.to_str().unwrap(), "3");
    assert!(e.contains("--order 2"), "{e}");
    let e = identify_err(data.to_str().unwrap(), "zero");
    assert!(e.contains("not an order"), "{e}");
    let e = identify_err("/nonexistent/file.dat", "2");
    assert!(e.contains("cannot read data file"), "{e}");
    let e = err_text(&identify_siso(
        data.to_str().unwrap(),
        &["--order", "2", "--columns", "0, 9"],
    ));
    assert!(e.contains("out of range"), "{e}");
}

#[test]
fn bad_config_gives_clear_errors() {
    let base = paper_toml();
    let cases = [
        (
            base.clone()
                .remove("identification.columns")
                .insert("identification.colums", 16)
                .text(),
            "unknown field",
        ),
        (base.clone().set("plant.b", [[1.0]]).text(), "B is 1x1"),
        (
            base.clone().set("fault.0.e", [[1.0, 1.0]]).text(),
            "E (on A)",
        ),
        (
            base.clone().set("identification.order", 9).text(),
            "block rows",
        ),
        (
            base.clone().set("excitation.high", -1.0).text(),
            "low < high",
        ),
        (
            base.clone().set("plant.d", [[f64::NAN]]).text(),
            "non-finite",
        ),
        (
            base.clone().set("noise.process_std", -1.0).text(),
            "noise std",
        ),
        (
            base.clone().set("training.measurement_std", -1.0).text(),
            "training.measurement_std",
        ),
        (
            base.clone().set("detection.false_alarm", 1e-6).text(),
            "calibration_windows",
        ),
        (
            base.clone().insert("fault.0.interval", [-0.3, 3.5]).text(),
            "allow_unstable = true",
        ),
        (
            base.clone().set("training.network.hidden", 0).text(),
            "training.network",
        ),
        (
            base.clone()
                .push("schedule", schedule("a_row1", 5, None, 0.6))
                .text(),
            "stable interval",
        ),
    ];
    for (i, (text, want)) in cases.iter().enumerate() {
        let path = write(&format!("bad{i}.toml"), text);
        let e = err_text(&["simulate", "--config", &path, "--samples", "10"]);
        assert!(e.contains(want), "case {i}: want '{want}' in: {e}");
    }
}

#[test]
fn daisy_files_identify_when_shared_data_is_present() {
    let Some(shared) = common::daisy_or_skip("the test reads dryer.dat and more in place") else {
        return;
    };
    let daisy = shared.join("data/daisy");
    let dryer = daisy.join("dryer.dat");
    let v = ok_json(&[
        "identify",
        "--data",
        dryer.to_str().unwrap(),
        "--inputs",
        "1",
        "--outputs",
        "1",
        "--block-rows",
        "10",
        "--order",
        "auto",
        "--remove-mean",
        "--holdout",
        "0.3",
    ]);
    let vaf = v["validation"]["vaf_percent"][0].as_f64().unwrap();
    // The dryer is nearly linear: a low-order model explains > 90 % of held-out output.
    assert!(vaf > 90.0, "dryer VAF {vaf}");
    let cd = daisy.join("CD_player_arm.dat");
    let v = ok_json(&[
        "identify",
        "--data",
        cd.to_str().unwrap(),
        "--inputs",
        "2",
        "--outputs",
        "2",
        "--block-rows",
        "10",
        "--order",
        "4",
        "--remove-mean",
        "--holdout",
        "0.3",
    ]);
    assert_eq!(v["n"], 4);
    assert_eq!(v["markov"][1].as_array().unwrap().len(), 2, "h1 is 2x2");
    let vaf = v["validation"]["vaf_percent"].as_array().unwrap();
    assert!(vaf.iter().all(|x| x.as_f64().unwrap() > 80.0), "{vaf:?}");
}

#[test]
fn train_then_replay_a_recorded_fault() {
    let model = tmp("model.json");
    let out = run(&[
        "train",
        "--config",
        PAPER,
        "--out",
        model.to_str().unwrap(),
        "--quiet",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(
        summary["directions"][0]["heldout"]["max_abs_error"]
            .as_f64()
            .unwrap()
            < 0.01
    );
    let config = tmp("replay.toml");
    let text = std::fs::read_to_string(PAPER).unwrap()
        + "\n[[schedule]]\nfault = \"a_row1\"\nstart = 40\nend = 90\ndelta = 0.3\n";
    std::fs::write(&config, text).unwrap();
    let data = simulate(130, config.to_str().unwrap());
    let out = run(&[
        "replay",
        "--config",
        config.to_str().unwrap(),
        "--model",
        model.to_str().unwrap(),
        "--data",
        data.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let raw: Vec<Value> = String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(raw.len(), 130);
    // Undefined fields are written as null, not left out.
    for key in [
        "k",
        "state",
        "consistency",
        "markov",
        "residue",
        "delta_ann",
        "delta_model",
        "delta_model_stderr",
        "direction",
        "margin",
    ] {
        assert!(raw[0].get(key).is_some(), "field {key} missing");
    }
    let lines: Vec<Estimate> = raw
        .into_iter()
        .map(|v| serde_json::from_value(v).unwrap())
        .collect();
    assert!(lines[0].state.is_none(), "window not full yet");
    let at = |k: usize| &lines[k];
    assert_eq!(at(30).state, Some(HealthState::Healthy));
    assert_eq!(at(41).state, Some(HealthState::Transient));
    assert_eq!(at(70).state, Some(HealthState::Faulty));
    assert!((at(70).delta_model.unwrap() - 0.3).abs() < 1e-6);
    assert!((at(70).delta_ann.unwrap() - 0.3).abs() < 1e-3);
    assert_eq!(at(70).markov.as_ref().unwrap().len(), 6, "h0..h5");
    assert_eq!(at(70).residue.as_ref().unwrap().len(), 5, "R1..R5");
    assert_eq!(at(91).state, Some(HealthState::Transient));
    assert_eq!(at(125).state, Some(HealthState::Healthy));
    // The same model with another window length is refused with the reason.
    let other = write(
        "other.toml",
        &paper_toml().set("identification.columns", 20).text(),
    );
    let e = err_text(&[
        "replay",
        "--config",
        &other,
        "--model",
        model.to_str().unwrap(),
        "--data",
        data.to_str().unwrap(),
    ]);
    assert!(
        e.contains("calibrated for other identification settings"),
        "{e}"
    );
    let bad = write(
        "bad_model.json",
        "{\"format\": \"markov-fdi/fault-model\", \"version\": 9}",
    );
    let e = err_text(&[
        "replay",
        "--config",
        PAPER,
        "--model",
        &bad,
        "--data",
        data.to_str().unwrap(),
    ]);
    assert!(e.contains("version 9 is not supported"), "{e}");
}

#[test]
fn sbt_prints_table_ii_and_guards_instability() {
    let out = run(&[
        "sbt", "--config", PAPER, "--from", "-0.3", "--to", "0.4", "--step", "0.1",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let rows: Vec<Vec<f64>> = text
        .lines()
        .skip(1)
        .map(|l| l.split_whitespace().map(|v| v.parse().unwrap()).collect())
        .collect();
    assert_eq!(rows.len(), 8);
    for r in &rows {
        // Columns: row, delta, h1..h5; h2 = −1.2 + δ to the printed 4 decimals.
        assert!((r[3] - (-1.2 + r[1])).abs() < 1e-4, "{r:?}");
    }
    let e = err_text(&[
        "sbt", "--config", PAPER, "--from", "-0.3", "--to", "3.0", "--step", "0.1",
    ]);
    assert!(e.contains("--allow-unstable"), "{e}");
}

/// Alarm raises (a new alarm id) in `replay` output, and the last estimate.
fn replay_alarms(args: &[&str]) -> (Vec<u64>, Value) {
    let lines = replay_lines(args);
    (raises_of(&lines), lines.last().expect("estimates").clone())
}

/// Every Estimate `replay` prints.
fn replay_lines(args: &[&str]) -> Vec<Value> {
    let out = run(args);
    assert!(
        out.status.success(),
        "{args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).expect("one JSON estimate per line"))
        .collect()
}

/// The samples at which a new alarm id appears.
fn raises_of(lines: &[Value]) -> Vec<u64> {
    let mut raises = Vec::new();
    let mut prev = None;
    for e in lines {
        let id = e["alarm_id"].as_u64();
        if id.is_some() && id != prev {
            raises.push(e["k"].as_u64().unwrap());
        }
        prev = id;
    }
    raises
}

/// `commission --data DATA COMMISSION… --out <tag>.toml`, then `train` of that config to
/// `<tag>.json` (`--quiet`, then TRAIN…): the two paths and both JSON summaries.
fn commission_and_train(
    tag: &str,
    data: &str,
    commission: &[&str],
    train: &[&str],
) -> (String, String, Value, Value) {
    let config = tmp(&format!("{tag}.toml")).to_str().unwrap().to_string();
    let model = tmp(&format!("{tag}.json")).to_str().unwrap().to_string();
    let c = ok_json(
        &[
            &["commission", "--data", data][..],
            commission,
            &["--out", &config],
        ]
        .concat(),
    );
    let t = ok_json(
        &[
            &["train", "--config", &config, "--out", &model, "--quiet"][..],
            train,
        ]
        .concat(),
    );
    (config, model, c, t)
}

/// dryer.dat (DaISy's hair dryer, 1000 rows of u, y) commissioned as plant `dryer` on
/// rows 1..500 at 12.5 Hz and trained with `--calibration-data` on the same rows (too
/// short for its own windows: the simulated calibration is used), files `<tag>.toml`,
/// `<tag>.json`: its path and [`commission_and_train`]'s four, or None (said) where
/// ../shared is absent. Rows 501..1000 are the tests'.
fn dryer_commissioned(tag: &str) -> Option<(String, String, String, Value, Value)> {
    let shared = common::daisy_or_skip("the test reads dryer.dat in place")?;
    let dryer = shared.join("data/daisy/dryer.dat");
    let dryer = dryer.to_str().unwrap();
    let (config, model, c, t) = commission_and_train(
        tag,
        dryer,
        &[
            "--inputs",
            "1",
            "--outputs",
            "1",
            "--rows",
            "500",
            "--rate-hz",
            "12.5",
            "--name",
            "dryer",
        ],
        &["--calibration-data", dryer, "--rows", "500"],
    );
    Some((dryer.to_string(), config, model, c, t))
}

#[test]
fn commissioned_dryer_trains_replays_and_finds_a_sensor_gain_fault() {
    let Some((dryer, config, model, c, _)) = dryer_commissioned("dryer") else {
        return;
    };
    let dryer = dryer.as_str();
    let text = std::fs::read_to_string(&config).unwrap();
    let cfg = markov_fdi::config::Config::from_toml(&text).expect("the written config loads");
    assert_eq!(cfg.faults().len(), 1, "SISO: one gain direction");
    let vaf = c["vaf_percent"][0].as_f64().unwrap();
    // The dryer is nearly linear (held-out VAF 99 % in the DaISy table).
    assert!(vaf > 95.0, "VAF {vaf}");
    let replay = |data: &str, skip: &str| {
        replay_alarms(&[
            "replay",
            "--config",
            &config,
            "--model",
            &model,
            "--data",
            data,
            "--skip-rows",
            skip,
        ])
    };
    // Healthy second half: 500 samples, calibrated to 1e4 samples between false alarms
    // (0.05 expected); the bound allows one.
    let (healthy, _) = replay(dryer, "500");
    // The same half with output k ≥ 250 scaled by 1.1 about the operating point (the
    // direction's meaning: the deviation's gain).
    let mean = c["output_mean"][0].as_f64().unwrap();
    let rows: Vec<String> = std::fs::read_to_string(dryer)
        .unwrap()
        .lines()
        .filter(|l| !l.trim().is_empty())
        .skip(500)
        .enumerate()
        .map(|(t, l)| {
            let v: Vec<f64> = l.split_whitespace().map(|x| x.parse().unwrap()).collect();
            let y = if t >= 250 {
                mean + 1.1 * (v[1] - mean)
            } else {
                v[1]
            };
            format!("{} {y:?}", v[0])
        })
        .collect();
    let faulty = tmp("dryer_fault.dat");
    std::fs::write(&faulty, rows.join("\n")).unwrap();
    let (raised, last) = replay(faulty.to_str().unwrap(), "0");
    let delta = last["delta_model"].as_f64().unwrap();
    let t = c["window_samples"].as_u64().unwrap();
    eprintln!(
        "| file | order | VAF % | noise std | T | false alarms (500) | delay | delta_hat vs truth |"
    );
    eprintln!(
        "| dryer.dat 1..500 -> 501..1000 | {} | {vaf:.1} | {:.3} | {t} | {} | {} | {delta:.3} vs 0.1 |",
        c["n"],
        c["noise_std"][0].as_f64().unwrap(),
        healthy.len(),
        raised
            .iter()
            .find(|&&k| k >= 250)
            .map_or("missed".into(), |k| format!("{} samples", k - 250)),
    );
    assert!(healthy.len() <= 1, "false alarms at {healthy:?}");
    assert!(
        raised.iter().any(|&k| k >= 250),
        "the fault is detected: raises {raised:?}"
    );
    assert!(
        raised.iter().all(|&k| k >= 250),
        "no raise before the fault: {raised:?}"
    );
    assert_eq!(last["direction"], "gain");
    // The last window holds post-fault data only (250 > T); 0.05 is 2 standard errors
    // of one window's delta_model at this noise (about 0.025 there).
    assert!((delta - 0.1).abs() < 0.05, "delta_hat {delta}");
}

#[test]
fn commission_refuses_unusable_records_with_a_reason() {
    let flat = tmp("flat.dat");
    let rows: Vec<String> = (0..400)
        .map(|t| format!("1.0 {}", (t as f64).sin()))
        .collect();
    std::fs::write(&flat, rows.join("\n")).unwrap();
    let out = tmp("flat.toml");
    let args = [
        "commission",
        "--data",
        flat.to_str().unwrap(),
        "--inputs",
        "1",
        "--outputs",
        "1",
        "--out",
        out.to_str().unwrap(),
    ];
    let e = err_text(&args);
    assert!(
        e.contains("not exciting: input column 0 is constant"),
        "{e}"
    );
    assert!(!out.exists(), "no config written");
}

// ---------------------------------------------------------------------------------------
// Recorded plants on zenoh (`plant --data`), loopback only.

type Fifo = zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

/// A subscriber whose queue holds a whole record's messages (the test reads them after
/// the plant has finished).
async fn subscribe(s: &zenoh::Session, key: &str) -> Fifo {
    s.declare_subscriber(key.to_string())
        .with(zenoh::handlers::FifoChannel::new(20_000))
        .await
        .unwrap()
}

/// What the diagnoser published for one recorded run.
struct Run {
    estimates: Vec<Estimate>,
    /// (k, event) of every alarm message.
    alarms: Vec<(u64, String)>,
    plant_stderr: String,
}

impl Run {
    fn raises(&self) -> Vec<u64> {
        self.alarms
            .iter()
            .filter(|(_, e)| e == "raise")
            .map(|(k, _)| *k)
            .collect()
    }
}

/// Play `data` (from row `skip`, `rows` rows) as plant `name` of `config` into the
/// diagnoser on `endpoint`, and collect its estimates (up to k = rows − 1) and alarms.
async fn play(
    s: &zenoh::Session,
    endpoint: &str,
    (config, name): (&str, &str),
    (data, columns, skip, rows): (&str, Option<&str>, usize, u64),
) -> Run {
    let est = subscribe(s, &format!("fdi/{name}/estimate")).await;
    let alarm = subscribe(s, &format!("fdi/{name}/alarm")).await;
    let skip = skip.to_string();
    let mut args = vec![
        "plant",
        "--config",
        config,
        "--name",
        name,
        "--data",
        data,
        "--skip-rows",
        &skip,
        "--rate-hz",
        "2000",
        "--mode",
        "client",
        "--connect",
        endpoint,
    ];
    if let Some(c) = columns {
        args.extend(["--columns", c]);
    }
    let mut plant = spawn(&args);
    let deadline = tokio::time::Instant::now() + PATIENCE;
    let mut estimates = Vec::new();
    while estimates.last().is_none_or(|e: &Estimate| e.k + 1 < rows) {
        let sample = tokio::time::timeout_at(deadline, est.recv_async())
            .await
            .expect("estimates stopped arriving")
            .unwrap();
        estimates.extend(
            markov_fdi::service::client::parse_estimates(&sample.payload().to_bytes()).unwrap(),
        );
    }
    let (ok, plant_stderr) = wait_exit(&mut plant);
    assert!(ok, "plant: {plant_stderr}");
    // The alarm of the last estimate was published before it: all are queued by now.
    let mut alarms = Vec::new();
    while let Ok(Some(a)) = alarm.try_recv() {
        let v: Value = serde_json::from_slice(&a.payload().to_bytes()).unwrap();
        alarms.push((
            v["k"].as_u64().unwrap(),
            v["event"].as_str().unwrap().to_string(),
        ));
    }
    Run {
        estimates,
        alarms,
        plant_stderr,
    }
}

/// `diagnose` of `config` and `model` on a fresh loopback port, and `data` (file,
/// columns, skip, rows) played through it twice: as plant `name`, healthy, then as
/// `name-fault` with the `[[schedule]]` entry `schedule` added to the config. Checks that
/// every sample of both got its estimate, in order, and that the diagnoser stops cleanly.
async fn healthy_and_faulty_through_zenoh(
    (config, model, name): (&str, &str, &str),
    schedule: &str,
    data: (&str, Option<&str>, usize, u64),
) -> (Run, Run) {
    let faulty = tmp(&format!("{name}_fault.toml"));
    std::fs::write(
        &faulty,
        std::fs::read_to_string(config).unwrap() + "\n[[schedule]]\n" + schedule + "\n",
    )
    .unwrap();
    let port = common::free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let diag = spawn(&[
        "diagnose",
        "--config",
        config,
        "--model",
        model,
        "--listen",
        &endpoint,
        "--latency-budget-ms",
        "0",
    ]);
    let s = client_session(&endpoint).await;
    wait_alive(&s, "fdi/_diagnoser/diagnoser/alive").await;
    let healthy = play(&s, &endpoint, (config, name), data).await;
    let fault_name = format!("{name}-fault");
    let fault = play(&s, &endpoint, (faulty.to_str().unwrap(), &fault_name), data).await;
    let _ = s.close().await;
    let (ok, err) = terminate(diag);
    assert!(ok, "diagnoser: {err}");
    for run in [&healthy, &fault] {
        let ks: Vec<u64> = run.estimates.iter().map(|e| e.k).collect();
        assert_eq!(
            ks,
            (0..data.3).collect::<Vec<_>>(),
            "every sample, in order"
        );
    }
    (healthy, fault)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn commissioned_dryer_replayed_through_zenoh_with_plant_data() {
    // Commissioned and calibrated on rows 1..500 only; rows 501..1000 are the test.
    let Some((dryer, config, model, c, t)) = dryer_commissioned("zdryer") else {
        return;
    };
    let dryer = dryer.as_str();
    let (config, model) = (config.as_str(), model.as_str());
    // 500 samples cannot calibrate on their own windows at T = 161 (each half would need
    // 2T + 10T): the output says so and the simulated calibration is used.
    assert_eq!(t["calibration"]["source"], "simulated", "{t}");
    assert!(
        t["calibration"]["reason"]
            .as_str()
            .unwrap()
            .contains("too few"),
        "{t}"
    );
    assert_eq!(c["calibration"], "simulated");
    let arl0 = t["sequential"]["mean_samples_between_false_alarms"]
        .as_f64()
        .unwrap();
    // The same record with the 10 % sensor gain from its middle (k = 250 of the second
    // half), scheduled in the plant's config: the recorded plant scales y about the
    // operating point on the way out.
    let (healthy, fault) = healthy_and_faulty_through_zenoh(
        (config, model, "dryer"),
        "fault = \"gain\"\nstart = 250\ndelta = 0.1",
        (dryer, None, 500, 500),
    )
    .await;
    for run in [&healthy, &fault] {
        assert!(
            run.plant_stderr.contains("500 rows played once"),
            "{}",
            run.plant_stderr
        );
    }
    let last = fault.estimates.last().unwrap();
    let delta = last.delta_model.unwrap();
    let raised = fault.raises();
    let delay = raised.first().map(|k| k.saturating_sub(250));
    eprintln!(
        "| file | order | VAF % | noise std | T | calibration | false alarms (500, {:.2} expected) | raises after the fault | delay | delta_hat vs truth |",
        500.0 / arl0
    );
    eprintln!(
        "| dryer.dat 1..500 -> plant --data 501..1000 | {} | {:.1} | {:.3} | {} | {} | {} | {} | {} | {delta:.3} vs 0.1 |",
        c["n"],
        c["vaf_percent"][0].as_f64().unwrap(),
        c["noise_std"][0].as_f64().unwrap(),
        c["window_samples"],
        t["calibration"]["source"].as_str().unwrap(),
        healthy.raises().len(),
        raised.len(),
        delay.map_or("missed".into(), |d| format!("{d} samples")),
    );
    // 0.05 false alarms expected in 500 samples at ARL0 = 1e4: a Poisson count of
    // mean 0.05 exceeds 1 with probability 1e-3, so the bound is 1.
    assert!(
        healthy.raises().len() <= 1,
        "false alarms at {:?}",
        healthy.raises()
    );
    assert!(
        !raised.is_empty(),
        "the fault is detected: {:?}",
        fault.alarms
    );
    assert!(
        raised.iter().all(|&k| k >= 250),
        "no raise before the fault: {raised:?}"
    );
    // The fault stays on to the end: one episode, one alarm (clear_reference = "base";
    // the same data raised 4 times with clear_reference = "threshold").
    assert_eq!(
        raised.len(),
        1,
        "one raise per fault episode: {:?}",
        fault.alarms
    );
    // SISO: the one direction (a sensor and an actuator gain are the same h_k change).
    assert_eq!(last.direction.as_deref(), Some("gain"));
    // The last window (T = 161 < 250) holds post-fault data only; 0.05 is two standard
    // errors of one window's delta_model at this noise (about 0.025 there).
    assert!((delta - 0.1).abs() < 0.05, "delta_hat {delta}");
    // Offline, `replay --schedule` plays the same record through the same recorded plant
    // and estimator: the run it writes is the zenoh run, estimate by estimate and alarm
    // by alarm, with the truth where the schedule changes δ.
    let offline = replay_run(&[
        "replay",
        "--schedule",
        "--config",
        tmp("dryer_fault.toml").to_str().unwrap(),
        "--model",
        model,
        "--data",
        dryer,
        "--skip-rows",
        "500",
    ]);
    assert_eq!(offline.truth.len(), 2, "{:?}", offline.truth);
    assert_eq!((offline.truth[0].k, offline.truth[1].k), (0, 250));
    assert!(offline.truth[0].deltas.values().all(|&d| d == 0.0));
    assert_eq!(offline.truth[1].deltas["gain"], 0.1);
    let events: Vec<(u64, String)> = offline
        .alarms
        .iter()
        .map(|a| (a.k, format!("{:?}", a.event).to_lowercase()))
        .collect();
    // The zenoh run ends with `stale` when the plant leaves; a replay has no liveliness.
    let published: Vec<(u64, String)> = fault
        .alarms
        .iter()
        .filter(|(_, e)| e != "stale")
        .cloned()
        .collect();
    assert_eq!(events, published);
    assert_eq!(offline.estimates.len(), fault.estimates.len());
    for (a, b) in offline.estimates.iter().zip(&fault.estimates) {
        assert_eq!((a.k, a.state, a.alarm_id), (b.k, b.state, b.alarm_id));
        // The zenoh path carries the samples as JSON: equal to rounding.
        if let (Some(x), Some(y)) = (a.delta_model, b.delta_model) {
            assert!(
                (x - y).abs() <= 1e-9 * (1.0 + y.abs()),
                "k {}: {x} vs {y}",
                a.k
            );
        } else {
            assert_eq!(a.delta_model, b.delta_model, "k {}", a.k);
        }
    }
}

/// `replay --schedule`'s output, read as `report` reads a run.
fn replay_run(args: &[&str]) -> markov_fdi::offline::report::Run {
    let out = run(args);
    assert!(
        out.status.success(),
        "{args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    markov_fdi::offline::report::Run::parse(&String::from_utf8_lossy(&out.stdout), None)
        .expect("a run report reads")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_recorded_plant_loops_with_a_gap_in_k_and_refuses_an_a_direction() {
    // A record of the paper plant: 40 rows, played in a loop.
    let data = simulate(40, PAPER);
    let rows: Vec<Vec<f64>> = std::fs::read_to_string(&data)
        .unwrap()
        .lines()
        .filter(|l| !l.trim().is_empty() && !l.starts_with('#'))
        .filter_map(|l| {
            l.split_whitespace()
                .map(|v| v.parse::<f64>().ok())
                .collect::<Option<Vec<f64>>>()
        })
        .collect();
    assert_eq!(rows.len(), 40);
    let port = common::free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let s = zenoh::open(
        markov_fdi::service::session::zenoh_config(&markov_fdi::service::session::SessionOptions {
            mode: Some("peer".into()),
            listen: vec![endpoint.clone()],
            ..Default::default()
        })
        .unwrap(),
    )
    .await
    .unwrap();
    let io = subscribe(&s, "fdi/rec/io").await;
    // A diagnoser of the paper plant on the same session: the wraps reset its window.
    let est = subscribe(&s, "fdi/rec/estimate").await;
    let mut s = common::Service::on(
        s,
        markov_fdi::service::diagnoser::DiagnoserOptions {
            latency_budget: None,
            ..Default::default()
        },
    )
    .await;
    let mut plant = spawn(&[
        "plant",
        "--config",
        PAPER,
        "--name",
        "rec",
        "--data",
        data.to_str().unwrap(),
        "--loop",
        "--samples",
        "100",
        "--rate-hz",
        "200",
        "--connect",
        &endpoint,
    ]);
    wait_alive(&s, "fdi/rec/alive/plant").await;
    let client = markov_fdi::service::client::Client::new(s.clone(), "fdi").unwrap();
    let refused = client
        .inject_raw(
            "rec",
            br#"{"direction": "a_row1", "delta": 0.1}"#.to_vec(),
            std::time::Duration::from_secs(10),
        )
        .await;
    match refused {
        Err(markov_fdi::service::client::QueryError::Refused { reason, .. }) => assert!(
            reason.contains("cannot be applied to a recorded plant") && reason.contains("dynamics"),
            "{reason}"
        ),
        other => panic!("an A direction must be refused: {other:?}"),
    }
    let (ok, err) = wait_exit(&mut plant);
    assert!(ok, "{err}");
    let status: Value = serde_json::from_str(err.lines().last().unwrap()).unwrap();
    assert_eq!(status["published"], 100);
    assert_eq!(status["commands_rejected"], 1);
    assert_eq!(status["deltas"]["a_row1"], 0.0, "unchanged");
    let mut got = Vec::new();
    let deadline = tokio::time::Instant::now() + PATIENCE;
    while got.len() < 100 {
        let sample = tokio::time::timeout_at(deadline, io.recv_async())
            .await
            .expect("samples stopped arriving")
            .unwrap();
        let v: markov_fdi::message::IoSample =
            serde_json::from_slice(&sample.payload().to_bytes()).unwrap();
        got.push(v);
    }
    assert_eq!(got.len(), 100, "every sample published");
    for (i, v) in got.iter().enumerate() {
        // Row r of pass p is k = p·41 + r: one index skipped at each wrap.
        let (p, r) = (i / 40, i % 40);
        assert_eq!(v.k, (p * 41 + r) as u64);
        // Published as recorded, bit for bit (no fault in force).
        assert_eq!((v.u[0], v.y[0]), (rows[r][0], rows[r][1]), "k {}", v.k);
    }
    let last = got.last().unwrap().k;
    let mut estimates = BTreeMap::new();
    while !estimates.contains_key(&last) {
        let sample = tokio::time::timeout_at(deadline, est.recv_async())
            .await
            .expect("estimates stopped arriving")
            .unwrap();
        for e in markov_fdi::service::client::parse_estimates(&sample.payload().to_bytes()).unwrap()
        {
            estimates.insert(e.k, e);
        }
    }
    s.stop_diagnoser().await;
    // T = 23: a full window from k = 22 in the first pass; at each wrap (k = 41, 82) the
    // gap resets it, stated, and it is full again 22 samples later (k = 63).
    assert_eq!(estimates.len(), 100, "one estimate per sample");
    assert!(estimates[&22].state.is_some() && estimates[&39].state.is_some());
    for wrap in [41, 82] {
        let e = &estimates[&wrap];
        assert_eq!(
            e.reset,
            Some(markov_fdi::message::WindowReset::Gap),
            "{e:?}"
        );
        assert!(e.state.is_none(), "the window restarts at the wrap: {e:?}");
    }
    assert!(estimates[&62].state.is_none() && estimates[&63].state.is_some());
    // The third pass (k = 82..=101) holds 20 < T samples: its window never fills.
    assert!(estimates.range(82..).all(|(_, e)| e.state.is_none()));
    let _ = s.s.close().await;
}

#[test]
fn mimo_records_are_commissioned_with_the_directions_they_resolve_or_refused() {
    let Some(shared) = common::daisy_or_skip("the test reads the records in place") else {
        return;
    };
    let daisy = shared.join("data/daisy");
    // thermic_res_wall.dat: 2 inputs (inner, outer temperature), 1 output (heat flux);
    // the first half (840 rows) commissions.
    let wall = daisy.join("thermic_res_wall.dat");
    let out = tmp("wall.toml");
    let c = ok_json(&[
        "commission",
        "--data",
        wall.to_str().unwrap(),
        "--inputs",
        "2",
        "--outputs",
        "1",
        "--rows",
        "840",
        "--out",
        out.to_str().unwrap(),
    ]);
    let names: Vec<&str> = c["faults"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    assert!(names.contains(&"sensor_y1"), "{c}");
    let cfg =
        markov_fdi::config::Config::from_toml(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(
        cfg.faults().len(),
        names.len(),
        "the config has the kept directions"
    );
    // Every left-out direction is one no window resolves inside the delta range.
    for d in c["dropped_faults"].as_array().unwrap() {
        assert!(d["resolvable_delta"].as_f64().unwrap() > 0.5, "{d}");
        assert!(!names.contains(&d["name"].as_str().unwrap()));
    }
    let chosen = c["windows"]
        .as_array()
        .unwrap()
        .iter()
        .find(|w| w["columns"] == c["columns"])
        .unwrap();
    eprintln!(
        "thermic_res_wall.dat 1..840: n {}, VAF {:.1} %, noise {:.3}, T {}, kept {names:?}, dropped {}, resolvable delta {:.3}",
        c["n"],
        c["vaf_percent"][0].as_f64().unwrap(),
        c["noise_std"][0].as_f64().unwrap(),
        c["window_samples"],
        c["dropped_faults"],
        chosen["resolvable_delta"].as_f64().unwrap()
    );
    // CD_player_arm.dat (2x2, first 1024 rows): no direction resolves a gain change
    // inside [-0.5, 0.5], and nothing is written.
    let cd = daisy.join("CD_player_arm.dat");
    let out = tmp("cd.toml");
    let e = err_text(&[
        "commission",
        "--data",
        cd.to_str().unwrap(),
        "--inputs",
        "2",
        "--outputs",
        "2",
        "--rows",
        "1024",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(e.contains("not monitorable"), "{e}");
    assert!(!out.exists());
}

/// cstr.dat, DaISy's simulated nonlinear CSTR (7500 rows of t, q (coolant flow), Ca
/// (concentration), T (temperature): 1 input, 2 outputs of scales 0.1 and 440),
/// commissioned as plant `cstr` on rows 1..3750 at 10 Hz and trained with the record
/// calibration on the same rows (files `<tag>.toml`, `<tag>.json`): its path and
/// [`commission_and_train`]'s four, or None (said) where ../shared is absent.
fn cstr_commissioned(tag: &str) -> Option<(String, String, String, Value, Value)> {
    let shared = common::daisy_or_skip("the test reads cstr.dat in place")?;
    let cstr = shared.join("data/daisy/cstr.dat");
    let cstr = cstr.to_str().unwrap();
    let rows = ["--columns", "1,2,3", "--rows", "3750"];
    let (config, model, c, t) = commission_and_train(
        tag,
        cstr,
        &[
            &["--inputs", "1", "--outputs", "2", "--rate-hz", "10"][..],
            &["--name", "cstr"],
            &rows,
        ]
        .concat(),
        &[&["--calibration-data", cstr][..], &rows].concat(),
    );
    Some((cstr.to_string(), config, model, c, t))
}

/// One run of `replay --schedule` on a record: the record's second half with the config's
/// schedule (none: healthy).
struct Scheduled {
    name: String,
    fault: Option<(String, f64)>,
    run: markov_fdi::offline::report::Run,
}

impl Scheduled {
    fn raises(&self) -> Vec<u64> {
        use markov_fdi::message::AlarmEvent;
        self.run
            .alarms
            .iter()
            .filter(|a| a.event == AlarmEvent::Raise)
            .map(|a| a.k)
            .collect()
    }
}

/// `replay --schedule` of `data` (`--columns`, `--skip-rows` of `tail`) with `config` and
/// each of `faults` (direction, δ from `onset`; and once healthy), two runs at a time.
fn replay_scheduled(
    (config, model): (&str, &str),
    (data, columns, skip): (&str, &str, &str),
    faults: &[(&str, f64)],
    onset: u64,
) -> Vec<Scheduled> {
    let text = std::fs::read_to_string(config).unwrap();
    let cases: Vec<Option<(String, f64)>> = std::iter::once(None)
        .chain(faults.iter().map(|&(f, d)| Some((f.to_string(), d))))
        .collect();
    let one = |fault: &Option<(String, f64)>| {
        let name = fault
            .as_ref()
            .map_or("healthy".to_string(), |(f, d)| format!("{f}_{d}"));
        let path = tmp(&format!("sched-{name}.toml"));
        let schedule = fault.as_ref().map_or(String::new(), |(f, d)| {
            format!("\n[[schedule]]\nfault = \"{f}\"\nstart = {onset}\ndelta = {d:?}\n")
        });
        std::fs::write(&path, format!("{text}{schedule}")).unwrap();
        let run = replay_run(&[
            "replay",
            "--schedule",
            "--config",
            path.to_str().unwrap(),
            "--model",
            model,
            "--data",
            data,
            "--columns",
            columns,
            "--skip-rows",
            skip,
        ]);
        Scheduled {
            name,
            fault: fault.clone(),
            run,
        }
    };
    let mut out = Vec::new();
    for pair in cases.chunks(2) {
        std::thread::scope(|s| {
            let handles: Vec<_> = pair.iter().map(|f| s.spawn(move || one(f))).collect();
            out.extend(handles.into_iter().map(|h| h.join().unwrap()));
        });
    }
    out
}

#[test]
fn evaporator_commissioned_on_its_first_half_replays_its_second_half_with_faults() {
    // DaISy's evaporator (6305 rows, 3 inputs, 3 outputs): commissioned and trained on
    // rows 1..3152, the second half replayed through the recorded plant and the
    // estimator (`replay --schedule`, the code of `plant --data` and `diagnose`), healthy
    // and with gain faults from its middle. The table of docs/commissioning.md (*Real
    // records end to end*, `bash scripts/daisy_run.sh evaporator`); this test holds its
    // claims: the false alarms within the calibrated bound, no isolation ever wrong, the
    // 0.3 gains of sensor_y2 and actuator_u3 detected and sized within 2 stderr, while
    // the 0.1 gains (below the 0.20 and 0.34 one window resolves) are left to the script.
    let Some(shared) = common::daisy_or_skip("the test reads evaporator.dat in place") else {
        return;
    };
    let evaporator = shared.join("data/daisy/evaporator.dat");
    let evaporator = evaporator.to_str().unwrap();
    let rows = ["--columns", "0,1,2,3,4,5", "--rows", "3152"];
    let config = tmp("evaporator.toml").to_str().unwrap().to_string();
    let model = tmp("evaporator.json").to_str().unwrap().to_string();
    let c = ok_json(
        &[
            &["commission", "--data", evaporator][..],
            // The order and window commission chooses on its own (scripts/daisy_run.sh),
            // given here to spare the test the j trade-off of five window sizes.
            &["--inputs", "3", "--outputs", "3", "--name", "evaporator"],
            &["--order", "7", "--window-columns", "400"],
            &rows,
            &["--out", &config],
        ]
        .concat(),
    );
    // `commission` sizes the simulated sequential calibration by what ~40 s of this
    // machine's tracked windows identify, so the threshold — and this test's count of
    // false alarms on the real healthy half — would depend on the machine's speed: the
    // test pins the configuration's minimum, 20 000 samples (κ ≈ 7.7, one false alarm).
    // With the ~70 000 a fast machine affords, κ ≈ 5.6 and the healthy half raises five:
    // the simulated calibration understates the real record's healthy scores
    // (docs/limits.md; issue of the real-record reference).
    let text = std::fs::read_to_string(&config).unwrap();
    let pinned: String = text
        .lines()
        .map(|l| {
            if l.starts_with("calibration_samples =") {
                "calibration_samples = 20000".to_string()
            } else {
                l.to_string()
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    assert_ne!(text, pinned, "commission writes calibration_samples");
    std::fs::write(&config, pinned).unwrap();
    let t = ok_json(
        &[
            &["train", "--config", &config, "--out", &model, "--quiet"][..],
            &["--calibration-data", evaporator],
            &rows,
        ]
        .concat(),
    );
    assert_eq!(
        (c["n"].as_u64(), c["window_samples"].as_u64()),
        (Some(7), Some(427)),
        "{c}"
    );
    let arl0 = t["sequential"]["mean_samples_between_false_alarms"]
        .as_f64()
        .unwrap();
    let onset = 1576;
    // The 0.1 gains are the script's rows (not detected); the test runs what it claims.
    let faults = [("sensor_y2", 0.3), ("actuator_u3", 0.3)];
    let runs = replay_scheduled(
        (&config, &model),
        (evaporator, "0,1,2,3,4,5", "3152"),
        &faults,
        onset,
    );
    let healthy = &runs[0];
    assert!(healthy.fault.is_none());
    assert_eq!(healthy.run.estimates.len(), 3153);
    // 3153 samples at ARL0 = 1e4: 0.32 false alarms expected; a Poisson count of that
    // mean exceeds 2 with probability 0.004.
    assert!(arl0 >= 1e4, "{arl0}");
    assert!(healthy.raises().len() <= 2, "{:?}", healthy.run.alarms);
    for r in &runs {
        let last = r.run.estimates.last().unwrap();
        eprintln!(
            "{}: raises {:?}; last window {:?} {:?} +- {:?}; accumulated {:?} {:?} +- {:?} ({:?} windows); isolated {:?}",
            r.name,
            r.raises(),
            last.direction,
            last.delta_model,
            last.delta_model_stderr,
            last.direction_accumulated,
            last.delta_accumulated,
            last.delta_accumulated_stderr,
            last.evidence_windows,
            last.isolated
        );
        // The schedule changes nothing before its onset (the actuator's share starts
        // from rest at the fault).
        for (a, b) in r.run.estimates.iter().zip(&healthy.run.estimates) {
            if a.k >= onset {
                break;
            }
            assert_eq!(
                (a.k, a.delta_model, a.alarm_id),
                (b.k, b.delta_model, b.alarm_id)
            );
        }
        // Never a wrong isolation: a named direction is the fault's, after its onset.
        for e in &r.run.estimates {
            if let Some(d) = e.isolated.as_deref() {
                let (f, _) = r.fault.as_ref().expect("no isolation on healthy data");
                assert!(d == f && e.k >= onset, "{}: k {} isolated {d}", r.name, e.k);
            }
        }
        let Some((f, delta)) = &r.fault else { continue };
        assert_eq!(
            r.run.truth.last().map(|t| (t.k, t.deltas[f])),
            Some((onset, *delta))
        );
        // The 0.3 gains: raised after the onset, and the last window (all post-fault
        // data) along the true direction within 2 stderr of the truth.
        assert!(
            r.raises().iter().any(|&k| k >= onset),
            "{}: {:?}",
            r.name,
            r.run.alarms
        );
        let last = r.run.estimates.last().unwrap();
        assert_eq!(last.direction.as_deref(), Some(f.as_str()), "{}", r.name);
        let (d, se) = (last.delta_model.unwrap(), last.delta_model_stderr.unwrap());
        assert!((d - delta).abs() < 2.0 * se, "{}: {d} +- {se}", r.name);
    }
}

#[test]
fn multi_output_cstr_is_commissioned_on_its_first_half_and_finds_a_sensor_gain() {
    let Some((cstr, config, model, c, t)) = cstr_commissioned("cstr") else {
        return;
    };
    let cstr = cstr.as_str();
    let names: Vec<&str> = c["faults"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    // No window resolves 0.05: the best one short enough for the record's own windows
    // to calibrate the thresholds (3750 >= 24 T), which leaves out the concentration
    // sensor's gain (its row of h is 0.4 % of the temperature's).
    assert_eq!(c["window_choice"], "record_calibration", "{c}");
    assert!(
        c["window_samples"].as_u64().unwrap() * 24 <= 3750,
        "{}",
        c["window_samples"]
    );
    assert!(names.contains(&"sensor_y2"), "{c}");
    // Commissioning predicts the isolation: sensor_y2 is told from actuator_u1 (its one
    // other direction) only at a gain change above the faults below.
    let iso = c["isolation"]
        .as_array()
        .unwrap()
        .iter()
        .find(|i| i["name"] == "sensor_y2")
        .unwrap();
    assert_eq!(iso["told_from"], "actuator_u1", "{iso}");
    let told_at = iso["at"].as_f64().unwrap();
    assert!(told_at > 0.2, "{iso}");
    assert_eq!(t["calibration"]["source"], "record", "{t}");
    let arl0 = t["sequential"]["mean_samples_between_false_alarms"]
        .as_f64()
        .unwrap();
    let replay = |data: &str, columns: &str, skip: &str| {
        replay_lines(&[
            "replay",
            "--config",
            &config,
            "--model",
            &model,
            "--data",
            data,
            "--columns",
            columns,
            "--skip-rows",
            skip,
        ])
    };
    // Healthy second half: 3750 samples, 0.375 false alarms expected at ARL0 = 1e4; a
    // Poisson count of that mean exceeds 2 with probability 0.007, so the bound is 2.
    let healthy = raises_of(&replay(cstr, "1,2,3", "3750"));
    let expected = 3750.0 / arl0;
    eprintln!(
        "| file | order | VAF % (Ca, T) | noise std (Ca, T) | T | calibration | false alarms (3750, {expected:.3} expected) | fault | raises after | delay | direction (last) | isolated | delta_hat +- stderr (last) |"
    );
    assert!(healthy.len() <= 2, "false alarms at {healthy:?}");
    // The same half with the temperature sensor's gain scaled from the middle (row
    // 1875), about the operating point.
    let mean = c["output_mean"][1].as_f64().unwrap();
    let rows: Vec<Vec<f64>> = std::fs::read_to_string(cstr)
        .unwrap()
        .lines()
        .filter(|l| !l.trim().is_empty())
        .skip(3750)
        .map(|l| l.split_whitespace().map(|x| x.parse().unwrap()).collect())
        .collect();
    assert_eq!(rows.len(), 3750);
    for delta in [0.1, 0.2] {
        let text: Vec<String> = rows
            .iter()
            .enumerate()
            .map(|(k, v)| {
                let y2 = if k >= 1875 {
                    mean + (1.0 + delta) * (v[3] - mean)
                } else {
                    v[3]
                };
                format!("{:?} {:?} {y2:?}", v[1], v[2])
            })
            .collect();
        let faulty = tmp(&format!("cstr_fault_{delta}.dat"));
        std::fs::write(&faulty, text.join("\n")).unwrap();
        let lines = replay(faulty.to_str().unwrap(), "0,1,2", "0");
        let raised = raises_of(&lines);
        let last = lines.last().unwrap();
        let (d, se) = (
            last["delta_model"].as_f64().unwrap(),
            last["delta_model_stderr"].as_f64().unwrap(),
        );
        eprintln!(
            "| cstr.dat 1..3750 -> 3751..7500 | {} | {:.1}, {:.1} | {:.4}, {:.3} | {} | record | {} | sensor_y2 {delta} from 1875 | {} | {} | {} | {} | {d:.3} +- {se:.3} vs {delta} |",
            c["n"],
            c["vaf_percent"][0].as_f64().unwrap(),
            c["vaf_percent"][1].as_f64().unwrap(),
            c["noise_std"][0].as_f64().unwrap(),
            c["noise_std"][1].as_f64().unwrap(),
            c["window_samples"],
            healthy.len(),
            raised.len(),
            raised
                .iter()
                .find(|&&k| k >= 1875)
                .map_or("missed".into(), |k| format!("{} samples", k - 1875)),
            last["direction"],
            last["isolated"],
        );
        assert!(!raised.is_empty(), "the fault is detected");
        assert!(
            raised.iter().all(|&k| k >= 1875),
            "no raise before the fault: {raised:?}"
        );
        // Sized: the last window (T < 1875) holds post-fault data only.
        assert!((d - delta).abs() < 2.0 * se, "delta_hat {d} +- {se}");
        // Isolation abstains, as commissioning predicted (told apart only at
        // `told_at`: an actuator gain and the temperature sensor's differ only in the
        // concentration row), but never names a wrong direction.
        for e in &lines {
            assert!(
                e["isolated"].is_null() || e["isolated"] == "sensor_y2",
                "k {}: isolated {}",
                e["k"],
                e["isolated"]
            );
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn multi_output_cstr_replayed_through_zenoh_with_plant_data() {
    // As the offline test: commissioned and calibrated on rows 1..3750.
    let Some((cstr, config, model, c, t)) = cstr_commissioned("zcstr") else {
        return;
    };
    let cstr = cstr.as_str();
    let (config, model) = (config.as_str(), model.as_str());
    assert_eq!(t["calibration"]["source"], "record", "{t}");
    // The temperature sensor's 10 % gain from the second half's middle, scheduled in the
    // plant's config: the recorded plant scales y2 about the operating point.
    let (healthy, fault) = healthy_and_faulty_through_zenoh(
        (config, model, "cstr"),
        "fault = \"sensor_y2\"\nstart = 1875\ndelta = 0.1",
        (cstr, Some("1,2,3"), 3750, 3750),
    )
    .await;
    let last = fault.estimates.last().unwrap();
    let (d, se) = (last.delta_model.unwrap(), last.delta_model_stderr.unwrap());
    let raised = fault.raises();
    eprintln!(
        "cstr through zenoh: n {}, T {}, false alarms {} in 3750, raises with the fault {:?} (from 1875), \
         direction {:?}, delta_hat {d:.3} +- {se:.3} vs 0.1",
        c["n"],
        c["window_samples"],
        healthy.raises().len(),
        raised,
        last.direction
    );
    // The bounds of the offline test (Poisson mean 0.375: at most 2).
    assert!(healthy.raises().len() <= 2, "{:?}", healthy.alarms);
    assert!(
        !raised.is_empty(),
        "the fault is detected: {:?}",
        fault.alarms
    );
    assert!(raised.iter().all(|&k| k >= 1875), "{raised:?}");
    assert!((d - 0.1).abs() < 2.0 * se, "delta_hat {d} +- {se}");
    for e in healthy.estimates.iter().chain(&fault.estimates) {
        assert!(
            e.isolated.is_none() || e.isolated.as_deref() == Some("sensor_y2"),
            "k {}: isolated {:?}",
            e.k,
            e.isolated
        );
    }
}

#[test]
fn train_warns_when_the_network_would_learn_on_noise_free_windows_of_a_noisy_plant() {
    let paper = std::fs::read_to_string(PAPER).unwrap();
    let plant_noisy = paper.replacen("measurement_std = 0.0\n", "measurement_std = 0.003\n", 1);
    assert_ne!(plant_noisy, paper, "the [noise] line");
    let both_noisy = plant_noisy.replacen(
        "measurement_std = 0.0             #",
        "measurement_std = 0.003             #",
        1,
    );
    assert_ne!(both_noisy, plant_noisy, "the [training] line");
    // The warning comes before any work: a missing calibration record stops train
    // right after it.
    for (name, text, warns) in [
        ("noisy_plant.toml", &plant_noisy, true),
        ("both_noisy.toml", &both_noisy, false),
        ("noise_free.toml", &paper, false),
    ] {
        let config = write(name, text);
        let out = tmp("never.json");
        let e = err_text(&[
            "train",
            "--config",
            &config,
            "--out",
            out.to_str().unwrap(),
            "--calibration-data",
            "/nonexistent/healthy.dat",
        ]);
        assert_eq!(
            e.contains("trained on noise-free windows"),
            warns,
            "{name}: {e}"
        );
        assert!(e.contains("/nonexistent/healthy.dat"), "{e}");
    }
}

#[test]
fn plant_data_refuses_bad_records_before_it_starts() {
    let e = err_text(&["plant", "--config", PAPER, "--data", "/nonexistent/rec.dat"]);
    assert!(e.contains("cannot read data file"), "{e}");
    let ragged = write("rec_ragged.dat", "1 2\n3 4\n5 6 7\n");
    let e = err_text(&["plant", "--config", PAPER, "--data", &ragged]);
    assert!(e.contains("line 3 has 3 columns"), "{e}");
    let one = write("rec_one.dat", "1\n2\n");
    let e = err_text(&["plant", "--config", PAPER, "--data", &one]);
    assert!(e.contains("need 2"), "{e}");
    // A schedule along the A direction cannot be played on a record.
    let config = write(
        "rec_sched.toml",
        &paper_toml()
            .push("schedule", schedule("a_row1", 5, None, 0.2))
            .text(),
    );
    let data = simulate(30, PAPER);
    let e = err_text(&[
        "plant",
        "--config",
        &config,
        "--data",
        data.to_str().unwrap(),
    ]);
    assert!(e.contains("cannot be applied to a recorded plant"), "{e}");
    // `replay --schedule` plays the record the same way, and refuses the same schedule.
    let model = common::model_file();
    let e = err_text(&[
        "replay",
        "--schedule",
        "--config",
        &config,
        "--model",
        model.to_str().unwrap(),
        "--data",
        data.to_str().unwrap(),
    ]);
    assert!(e.contains("cannot be applied to a recorded plant"), "{e}");
    // --loop belongs to --data.
    let e = err_text(&["plant", "--config", PAPER, "--loop"]);
    assert!(e.contains("--data"), "{e}");
}
