//! The report of a run, read back as a person would see it: the SVG figures are parsed
//! (series present with their point counts, axis labels with units, plotted values where
//! the numbers say they are), and the page's table is checked against numbers computed
//! here from the estimates. Bad run files give errors with line numbers.

mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use nalgebra::DMatrix;

use common::{paper_toml, schedule};
use markov_fdi::config::Config;
use markov_fdi::estimator::model_file::FaultModel;
use markov_fdi::estimator::pipeline::Estimator;
use markov_fdi::message::{Alarm, AlarmEvent, Estimate, HealthState, Schema, Truth};
use markov_fdi::offline::report::plot::{
    ALARM, ESTIMATE, NETWORK, ONSET as ONSET_COLOR, STATES, THRESHOLD, TRUTH,
};
use markov_fdi::offline::report::{ReportOptions, Run, render};
use markov_fdi::offline::training::train::train_model;

/// The fault of the fixed run: δ = 0.2 along a_row1 from sample ONSET on (output noise
/// of std 1e-3, so that the estimates scatter and every sample counts in the means).
const ONSET: u64 = 150;
const DELTA: f64 = 0.2;
const SAMPLES: usize = 330;
/// T = j + 2i − 1 of the paper's identification (i = 4, j = 16).
const BIG_T: u64 = 16 + 2 * 4 - 1;

struct Fixture {
    config: Config,
    model: FaultModel,
    estimates: Vec<Estimate>,
    alarms: Vec<Alarm>,
    /// The run file's text.
    text: String,
    /// The report written from it.
    dir: PathBuf,
}

/// `markov-fdi report --from RUN --out OUT`, to be given more flags or run.
fn report_command(run: &std::path::Path, out: &std::path::Path) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_markov-fdi"));
    c.args(["report", "--from"]).arg(run).arg("--out").arg(out);
    c
}

fn scratch_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("markov-fdi-report-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// A short run of the paper plant through the Estimator, written as a run file of
/// mixed line kinds (bare estimates as `replay` prints them, `watch --record` lines with
/// a key, truth lines, and one line of a kind the report does not know), and its report.
fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        // The paper's plant, with a lighter training and calibration than the shipped
        // config (the figures need a model file, not the best one).
        let config = paper_toml()
            .set("noise.measurement_std", 1e-3)
            .set("training.points", 60)
            .set("training.heldout_points", 20)
            .set("training.network.max_epochs", 150)
            .set("detection.calibration_samples", 20_000)
            .set("detection.false_alarm", 0.01)
            .set("detection.calibration_windows", 1_000)
            .push("schedule", schedule("a_row1", ONSET, None, DELTA))
            .config();
        let t0 = std::time::Instant::now();
        let model = train_model(&config, |_, _| {}).unwrap();
        eprintln!("model trained in {:.1} s", t0.elapsed().as_secs_f64());
        let model = &model;
        let mut plant = config.plant(3).unwrap();
        let mut est = Estimator::new(&config, model).unwrap();
        let (mut u, mut y) = (vec![0.0], vec![0.0]);
        let mut estimates = Vec::new();
        let mut alarms: Vec<Alarm> = Vec::new();
        for _ in 0..SAMPLES {
            let k = plant.step(&mut u, &mut y);
            estimates.push(est.push(k, &u, &y).unwrap().clone());
            alarms.extend(est.alarm().cloned());
        }
        let truth = |k: u64, d: f64| Truth {
            schema: Schema,
            k,
            deltas: BTreeMap::from([("a_row1".to_string(), d)]),
        };
        let mut text = String::new();
        text.push_str("{\"status\": {\"whatever\": 1}}\n\n");
        for (i, e) in estimates.iter().enumerate() {
            let json = serde_json::to_string(e).unwrap();
            if i % 2 == 0 {
                text.push_str(&json);
            } else {
                text.push_str(&format!(
                    "{{\"key\":\"fdi/paper/estimate\",\"estimate\":{json}}}"
                ));
            }
            text.push('\n');
        }
        for a in &alarms {
            let json = serde_json::to_string(a).unwrap();
            text.push_str(&format!(
                "{{\"key\":\"fdi/paper/alarm\",\"alarm\":{json}}}\n"
            ));
        }
        // The truth last, and repeated: order and repetition do not matter.
        for t in [truth(ONSET, DELTA), truth(0, 0.0), truth(ONSET + 10, DELTA)] {
            text.push_str(&format!(
                "{{\"truth\":{}}}\n",
                serde_json::to_string(&t).unwrap()
            ));
        }
        let run = Run::parse(&text, None).unwrap();
        let report = render(&run, &config, Some(model), ReportOptions::default()).unwrap();
        let dir = scratch_dir("fixture");
        report.write(&dir).unwrap();
        Fixture {
            config,
            model: model.clone(),
            estimates,
            alarms,
            text,
            dir,
        }
    })
}

fn read(dir: &Path, file: &str) -> String {
    std::fs::read_to_string(dir.join(file)).unwrap_or_else(|e| panic!("{file}: {e}"))
}

/// A polyline of a figure: its stroke colour and points in pixels.
#[derive(Debug, Clone)]
struct Line {
    stroke: String,
    points: Vec<(f64, f64)>,
}

fn polylines(doc: &roxmltree::Document<'_>) -> Vec<Line> {
    doc.descendants()
        .filter(|n| n.has_tag_name("polyline"))
        .map(|n| Line {
            stroke: n.attribute("stroke").unwrap_or("").to_string(),
            points: n
                .attribute("points")
                .unwrap_or("")
                .split_whitespace()
                .map(|p| {
                    let (x, y) = p.split_once(',').unwrap();
                    (x.parse().unwrap(), y.parse().unwrap())
                })
                .collect(),
        })
        .collect()
}

fn of_color(lines: &[Line], hex: &str) -> Vec<Line> {
    lines.iter().filter(|l| l.stroke == hex).cloned().collect()
}

fn texts(doc: &roxmltree::Document<'_>) -> Vec<String> {
    doc.descendants()
        .filter(|n| n.has_tag_name("text"))
        .map(|n| n.text().unwrap_or("").trim().to_string())
        .collect()
}

fn count(estimates: &[Estimate], f: impl Fn(&Estimate) -> bool) -> usize {
    estimates.iter().filter(|e| f(e)).count()
}

/// Whether the window ending at k holds samples of one system only.
fn settled(k: u64) -> bool {
    (BIG_T - 1..ONSET).contains(&k) || k >= ONSET + BIG_T - 1
}

/// The linear map sample k → pixel x given by the truth lines (which span each segment
/// from its start to its end).
fn x_of(truth: &[Line]) -> impl Fn(f64) -> f64 + use<> {
    let (a, b) = (truth[0].points[0], truth[1].points[1]);
    let scale = (b.0 - a.0) / SAMPLES as f64;
    move |k| a.0 + scale * k
}

#[test]
fn the_delta_figure_shows_the_estimates_on_the_true_delta() {
    let f = fixture();
    let svg = read(&f.dir, "delta.svg");
    let doc = roxmltree::Document::parse(&svg).unwrap();
    let lines = polylines(&doc);
    let texts = texts(&doc);
    assert!(texts.iter().any(|t| t == "sample k (samples)"), "{texts:?}");
    assert!(
        texts.iter().any(|t| t == "δ along a_row1 (dimensionless)"),
        "{texts:?}"
    );
    // Every defined δ̂ is a point, in pieces cut where it is undefined.
    let model = of_color(&lines, &ESTIMATE.hex());
    let points: usize = model.iter().map(|l| l.points.len()).sum();
    assert_eq!(points, count(&f.estimates, |e| e.delta_model.is_some()));
    let ann = of_color(&lines, &NETWORK.hex());
    let ann_points: usize = ann.iter().map(|l| l.points.len()).sum();
    assert_eq!(ann_points, count(&f.estimates, |e| e.delta_ann.is_some()));
    // The true δ: one level per segment, 0 then 0.2 (higher on the page: smaller y).
    let truth = of_color(&lines, &TRUTH.hex());
    assert_eq!(truth.len(), 2, "{truth:?}");
    let (y0, y1) = (truth[0].points[0].1, truth[1].points[0].1);
    assert!(y1 < y0 - 50.0, "0.2 is drawn well above 0: {y0} {y1}");
    let x = x_of(&truth);
    // The fault onset, at k = ONSET.
    let onset = of_color(&lines, &ONSET_COLOR.hex());
    assert_eq!(onset.len(), 1);
    assert!((onset[0].points[0].0 - x(ONSET as f64)).abs() < 1.0);
    // Each δ̂ of a window that holds one system is drawn at its value, on the scale that
    // the two true levels (0 and 0.2) set.
    // The points are the defined δ̂ in sample order: each at its sample, and, where
    // the window holds one system, at its value.
    let y_of = |v: f64| y0 + (y1 - y0) * v / DELTA;
    let defined = f
        .estimates
        .iter()
        .filter_map(|e| Some((e.k, e.delta_model?)));
    let mut checked = 0;
    for (p, (k, v)) in model.iter().flat_map(|l| &l.points).zip(defined) {
        assert!((p.0 - x(k as f64)).abs() < 1.5, "δ̂ of k={k} at x {}", p.0);
        if settled(k) {
            assert!(
                (p.1 - y_of(v)).abs() < 1.5,
                "δ̂ {v} at k={k}: y {} vs {}",
                p.1,
                y_of(v)
            );
            checked += 1;
        }
    }
    assert!(checked > 200, "{checked}");
    // The ±2·stderr band, one polygon per defined piece.
    let band = doc
        .descendants()
        .filter(|n| n.has_tag_name("polygon") && n.attribute("fill") == Some(&ESTIMATE.hex()))
        .count();
    assert_eq!(band, model.len());
}

/// h_k = C (A + δE)^(k−1) B of the paper plant, computed here.
fn true_h(k: usize, delta: f64) -> f64 {
    let a = DMatrix::from_row_slice(2, 2, &[-0.2 + delta, 0.3 + delta, 1.0, 0.0]);
    let b = DMatrix::from_row_slice(2, 1, &[1.0, 0.0]);
    let c = DMatrix::from_row_slice(1, 2, &[1.0, -1.0]);
    (c * a.pow(k as u32 - 1) * b)[(0, 0)]
}

#[test]
fn the_markov_figure_has_one_panel_per_h_k_on_its_truth() {
    let f = fixture();
    let svg = read(&f.dir, "markov.svg");
    let doc = roxmltree::Document::parse(&svg).unwrap();
    let texts = texts(&doc);
    let k_max = f.config.markov();
    for k in 1..=k_max {
        let label = format!(
            "h{} (output per input)",
            char::from_u32(0x2080 + k as u32).unwrap()
        );
        assert!(texts.contains(&label), "{label} in {texts:?}");
    }
    // Panels are drawn one after the other, each its identified pieces then its two
    // truth levels.
    let mut panels: Vec<(Vec<Line>, Vec<Line>)> = vec![(Vec::new(), Vec::new())];
    for l in polylines(&doc) {
        let last = panels.last_mut().unwrap();
        if l.stroke == ESTIMATE.hex() {
            last.0.push(l);
        } else if l.stroke == TRUTH.hex() {
            last.1.push(l);
            if last.1.len() == 2 {
                panels.push((Vec::new(), Vec::new()));
            }
        }
    }
    panels.pop();
    assert_eq!(panels.len(), k_max);
    let identified = count(&f.estimates, |e| e.markov.is_some());
    for (i, (ident, truth)) in panels.iter().enumerate() {
        let k = i + 1;
        let points: usize = ident.iter().map(|l| l.points.len()).sum();
        assert_eq!(points, identified, "h{k}");
        // The faulty level lies above or below the healthy one as the true h_k does.
        let (y0, y1) = (truth[0].points[0].1, truth[1].points[0].1);
        let change = true_h(k, DELTA) - true_h(k, 0.0);
        if change.abs() < 1e-12 {
            assert!((y0 - y1).abs() < 0.5, "h{k} does not change: {y0} {y1}");
        } else {
            assert_eq!(
                y1 < y0,
                change > 0.0,
                "h{k}: {y0} {y1} for a change {change}"
            );
        }
        // Each settled ĥ_k is drawn at its value: on the scale of the two true levels
        // where they differ, else near the one level (|ĥ₁ − 1| is noise).
        let x = x_of(truth);
        let defined = f
            .estimates
            .iter()
            .filter_map(|e| Some((e.k, e.markov.as_ref()?.get(k, 0, 0))));
        let mut offsets = Vec::new();
        for (p, (kk, v)) in ident.iter().flat_map(|l| &l.points).zip(defined) {
            assert!(
                (p.0 - x(kk as f64)).abs() < 1.5,
                "h{k} of k={kk} at x {}",
                p.0
            );
            if !settled(kk) {
                continue;
            }
            if change.abs() > 1e-12 {
                let y = y0 + (y1 - y0) * (v - true_h(k, 0.0)) / change;
                assert!(
                    (p.1 - y).abs() < 1.5,
                    "h{k} {v} at k={kk}: y {} vs {y}",
                    p.1
                );
            } else {
                offsets.push(p.1 - y0);
            }
        }
        if !offsets.is_empty() {
            let mean = offsets.iter().sum::<f64>() / offsets.len() as f64;
            assert!(mean.abs() < 3.0, "h{k} is drawn {mean} px off its truth");
        }
    }
}

/// Runs of one state in the estimates (None: no window yet), computed here.
fn state_runs(estimates: &[Estimate]) -> BTreeMap<Option<&'static str>, usize> {
    let mut runs = BTreeMap::<Option<&'static str>, usize>::new();
    let mut last = None;
    for e in estimates {
        let state = e.state.map(HealthState::as_str);
        if last != Some(state) {
            *runs.entry(state).or_default() += 1;
            last = Some(state);
        }
    }
    runs
}

#[test]
fn the_detection_figure_has_both_statistics_their_thresholds_and_the_states() {
    let f = fixture();
    let svg = read(&f.dir, "detection.svg");
    let doc = roxmltree::Document::parse(&svg).unwrap();
    let lines = polylines(&doc);
    let texts = texts(&doc);
    for label in [
        "consistency sₙ₊₁/s₁ (ratio)",
        "residue norm ‖R‖ (output per input)",
    ] {
        assert!(texts.iter().any(|t| t == label), "{label} in {texts:?}");
    }
    let thresholds = of_color(&lines, &THRESHOLD.hex());
    assert_eq!(thresholds.len(), 2);
    // The residue norm jumps over its threshold after the onset: some points of the
    // residue curve lie above (smaller y) its threshold line and some below.
    let residue = of_color(&lines, &ESTIMATE.hex());
    let points: Vec<(f64, f64)> = residue.iter().flat_map(|l| l.points.clone()).collect();
    assert_eq!(
        points.len(),
        count(&f.estimates, |e| e.residue_norm.is_some())
    );
    let t = thresholds[1].points[0].1;
    let above = points.iter().filter(|p| p.1 < t).count();
    let over = count(&f.estimates, |e| {
        e.residue_norm
            .is_some_and(|r| r > f.model.thresholds.residue)
    });
    assert_eq!(above, over);
    assert!(over > 0 && over < points.len());
    // One band per run of a state, in its colour.
    let rects: Vec<String> = doc
        .descendants()
        .filter(|n| n.has_tag_name("rect"))
        .filter_map(|n| n.attribute("fill").map(str::to_string))
        .collect();
    let runs = state_runs(&f.estimates);
    for (state, color) in [
        (Some("healthy"), STATES[0]),
        (Some("transient"), STATES[1]),
        (Some("faulty"), STATES[2]),
        (None, STATES[3]),
    ] {
        let n = rects.iter().filter(|c| **c == color.hex()).count();
        assert_eq!(n, runs.get(&state).copied().unwrap_or(0), "{state:?}");
    }
    assert!(runs.contains_key(&Some("faulty")), "{runs:?}");
    // A tick per alarm raised, at its sample.
    let raises: Vec<u64> = f
        .alarms
        .iter()
        .filter(|a| a.event == AlarmEvent::Raise)
        .map(|a| a.k)
        .collect();
    let ticks = of_color(&lines, &ALARM.hex());
    assert_eq!(ticks.len(), raises.len());
    assert!(!raises.is_empty());
    // (The state band spans the same x range with the same margins as the δ̂ figure,
    // whose truth lines give the sample scale.)
    let truth_delta = polylines(&roxmltree::Document::parse(&read(&f.dir, "delta.svg")).unwrap());
    let x = x_of(&of_color(&truth_delta, &TRUTH.hex()));
    for (t, k) in ticks.iter().zip(&raises) {
        assert!(
            (t.points[0].0 - x(*k as f64)).abs() < 1.5,
            "raise at k={k}: x {}",
            t.points[0].0
        );
    }
}

#[test]
fn the_training_figure_has_both_mse_curves_of_the_model_file() {
    let f = fixture();
    let svg = read(&f.dir, "training.svg");
    let doc = roxmltree::Document::parse(&svg).unwrap();
    let lines = polylines(&doc);
    let report = &f.model.directions[0].training;
    let n = |hex: String| -> usize { of_color(&lines, &hex).iter().map(|l| l.points.len()).sum() };
    assert_eq!(n(ESTIMATE.hex()), report.train_mse.len());
    assert_eq!(n(NETWORK.hex()), report.val_mse.len());
    assert!(report.val_mse.len() > 2);
    let texts = texts(&doc);
    assert!(texts.iter().any(|t| t == "epoch"), "{texts:?}");
    assert!(
        texts
            .iter()
            .any(|t| t == "mse of the scaled δ (dimensionless)"),
        "{texts:?}"
    );
}

fn mean(xs: &[f64]) -> f64 {
    xs.iter().sum::<f64>() / xs.len() as f64
}

#[test]
fn the_page_table_agrees_with_numbers_computed_here() {
    let f = fixture();
    let html = read(&f.dir, "index.html");
    let options = roxmltree::ParsingOptions {
        allow_dtd: true,
        ..roxmltree::ParsingOptions::default()
    };
    let doc = roxmltree::Document::parse_with_options(&html, options).unwrap();
    let table = doc
        .descendants()
        .find(|n| n.attribute("id") == Some("summary"))
        .unwrap();
    let rows: Vec<Vec<String>> = table
        .children()
        .filter(|n| n.has_tag_name("tr"))
        .skip(1)
        .map(|tr| {
            tr.children()
                .filter(|n| n.has_tag_name("td"))
                .map(|td| td.text().unwrap_or("").to_string())
                .collect()
        })
        .collect();
    assert_eq!(rows.len(), 2, "{rows:?}");
    let cell_mean = |s: &str| -> f64 { s.split_whitespace().next().unwrap().parse().unwrap() };
    let e = &f.estimates;
    for (row, (start, end, delta)) in rows
        .iter()
        .zip([(0u64, ONSET, 0.0), (ONSET, SAMPLES as u64, DELTA)])
    {
        assert_eq!(row[0], format!("[{start}, {end})"));
        assert_eq!(row[2].parse::<f64>().unwrap(), delta);
        let settled: Vec<&Estimate> = e
            .iter()
            .filter(|x| x.k >= start + BIG_T - 1 && x.k < end)
            .collect();
        let dm: Vec<f64> = settled.iter().filter_map(|x| x.delta_model).collect();
        let da: Vec<f64> = settled.iter().filter_map(|x| x.delta_ann).collect();
        assert!((cell_mean(&row[3]) - mean(&dm)).abs() <= 5e-7, "{row:?}");
        assert!((cell_mean(&row[4]) - mean(&da)).abs() <= 5e-7, "{row:?}");
        assert!((mean(&dm) - delta).abs() < 0.01, "{row:?}");
        // Settled: from the last sample back, as long as |δ̂ − δ| ≤ 0.01.
        let mut settled_at = None;
        for x in e.iter().filter(|x| x.k >= start && x.k < end).rev() {
            match x.delta_model {
                Some(d) if (d - delta).abs() <= 0.01 => settled_at = Some(x.k),
                _ => break,
            }
        }
        let settled_at = settled_at.map_or("never".into(), |k| format!("k={k} (+{})", k - start));
        assert_eq!(row[6], settled_at);
    }
    // Detected at the first window after the onset that is not healthy.
    let detected = e
        .iter()
        .find(|x| x.k > ONSET && x.state.is_some_and(|s| s != HealthState::Healthy))
        .unwrap()
        .k;
    assert_eq!(rows[1][5], format!("k={detected} (+{})", detected - ONSET));
    assert_eq!(rows[0][5], "-");
    let false_alarms = count(e, |x| {
        x.k < ONSET && x.state.is_some_and(|s| s != HealthState::Healthy)
    });
    assert_eq!(rows[0][7], false_alarms.to_string());
    assert_eq!(rows[1][7], "-");
    // The skipped line is said on the page; the figures are shown.
    let notes = doc
        .descendants()
        .find(|n| n.attribute("id") == Some("notes"))
        .unwrap();
    let notes: String = notes.descendants().filter_map(|n| n.text()).collect();
    assert!(
        notes.contains("skipped lines of unknown kinds: 1 'status'"),
        "{notes}"
    );
    let imgs: Vec<&str> = doc
        .descendants()
        .filter(|n| n.has_tag_name("img"))
        .filter_map(|n| n.attribute("src"))
        .collect();
    assert_eq!(
        imgs,
        ["markov.svg", "delta.svg", "detection.svg", "training.svg"]
    );
}

#[test]
fn a_long_run_is_thinned_to_the_point_budget() {
    let f = fixture();
    let run = Run::parse(&f.text, None).unwrap();
    let options = ReportOptions {
        max_points: 60,
        ..ReportOptions::default()
    };
    let report = render(&run, &f.config, None, options).unwrap();
    assert_eq!(report.figures.len(), 3, "no model file: no training figure");
    let svg = &report.figures[1].svg;
    let doc = roxmltree::Document::parse(svg).unwrap();
    let model = of_color(&polylines(&doc), &ESTIMATE.hex());
    let points: usize = model.iter().map(|l| l.points.len()).sum();
    assert!(points <= 60 + 2 * model.len() && points >= 30, "{points}");
    // Without a model file there are no thresholds.
    let doc = roxmltree::Document::parse(&report.figures[2].svg).unwrap();
    assert!(of_color(&polylines(&doc), &THRESHOLD.hex()).is_empty());
}

#[test]
fn bad_run_files_are_refused_with_the_line_number() {
    let f = fixture();
    let good: Vec<&str> = f.text.lines().collect();
    let with = |i: usize, line: &str| {
        let mut v = good.clone();
        v.insert(i, line);
        v.join("\n")
    };
    for (i, line, want) in [
        (3, "{\"k\": 1, \"state\": \"splendid\"}", "line 4: estimate"),
        (5, "not json at all", "line 6: not JSON"),
        (0, "[1, 2]", "line 1: not a JSON object"),
        (7, "{\"truth\": {\"k\": 3}}", "line 8: truth"),
        (
            2,
            "{\"key\": 3, \"estimate\": {}}",
            "line 3: \"key\" is not a string",
        ),
    ] {
        let err = Run::parse(&with(i, line), None).unwrap_err().to_string();
        assert!(err.contains(want), "{err} should contain {want}");
    }
    assert!(
        Run::parse("{\"status\": 1}\n", None)
            .unwrap_err()
            .to_string()
            .contains("no estimate")
    );
    // Samples at the end of the u64 range, one estimate only: a report, no overflow.
    let last = format!("{{\"k\": {}, \"state\": \"healthy\"}}", u64::MAX);
    let run = Run::parse(&last, None).unwrap();
    let report = render(&run, &f.config, None, ReportOptions::default()).unwrap();
    assert_eq!(report.summary.len(), 1);
    // A truth along a direction the config does not have.
    let foreign = format!(
        "{}\n{{\"truth\":{{\"k\":5,\"deltas\":{{\"b_gain\":0.1}}}}}}",
        f.text
    );
    let run = Run::parse(&foreign, None).unwrap();
    let err = render(&run, &f.config, None, ReportOptions::default())
        .unwrap_err()
        .to_string();
    assert!(err.contains("'b_gain'") && err.contains("k=5"), "{err}");
    // Two plants in one record: one must be chosen.
    let two = format!(
        "{}\n{}",
        f.text,
        good[3].replace("fdi/paper/", "fdi/other/")
    );
    let err = Run::parse(&two, None).unwrap_err().to_string();
    assert!(err.contains("other, paper"), "{err}");
    let run = Run::parse(&two, Some("paper")).unwrap();
    assert_eq!(run.other_plants, 1);
    // Truth as `watch --record` writes it, keyed by plant: only the chosen plant's.
    let keyed = format!(
        "{two}\n{{\"key\":\"fdi/paper/truth\",\"truth\":{{\"k\":7,\"deltas\":{{\"a_row1\":0.2}}}}}}\n\
         {{\"key\":\"fdi/other/truth\",\"truth\":{{\"k\":9,\"deltas\":{{\"a_row1\":0.4}}}}}}"
    );
    let run = Run::parse(&keyed, Some("paper")).unwrap();
    let ks: Vec<(u64, f64)> = run
        .truth
        .iter()
        .map(|t| (t.k, t.deltas["a_row1"]))
        .filter(|&(k, _)| k == 7 || k == 9)
        .collect();
    assert_eq!(ks, [(7, 0.2)], "the other plant's truth is left out");
    // The command line says it once, with the file and the line.
    let dir = scratch_dir("bad");
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("run.jsonl");
    std::fs::write(&path, with(5, "{oops")).unwrap();
    let out = report_command(&path, &dir.join("out")).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(stderr.contains("line 6: not JSON"), "{stderr}");
    assert!(!dir.join("out").exists(), "nothing written for a bad run");
}

#[test]
fn the_command_line_writes_the_report_of_a_run_file() {
    let f = fixture();
    let dir = scratch_dir("cli");
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("run.jsonl");
    std::fs::write(&path, &f.text).unwrap();
    let out = report_command(&path, &dir.join("out")).output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(stdout.contains("index.html"), "{stdout}");
    assert!(stderr.contains("no model file"), "{stderr}");
    assert!(stderr.contains("1 'status'"), "{stderr}");
    for file in ["index.html", "markov.svg", "delta.svg", "detection.svg"] {
        assert!(dir.join("out").join(file).is_file(), "{file}");
    }
    // The same figures as the library's (with the built-in paper config).
    assert_eq!(
        read(&dir.join("out"), "delta.svg"),
        read(&f.dir, "delta.svg")
    );
    // A model file of another plant is refused.
    let model = dir.join("model.json");
    std::fs::write(&model, f.model.to_json().unwrap()).unwrap();
    let other = dir.join("other.toml");
    let text = paper_toml()
        .set("plant.a", [[-0.1, 0.3], [1.0, 0.0]])
        .text();
    std::fs::write(&other, text).unwrap();
    let out = report_command(&path, &dir.join("refused"))
        .arg("--model")
        .arg(&model)
        .arg("--config")
        .arg(&other)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(stderr.contains("does not fit the config"), "{stderr}");
}

#[test]
fn curves_are_cut_at_gaps_and_thinned_keeping_their_extremes() {
    use markov_fdi::offline::report::plot::{curve, point_count, thin};
    // A missing value and a missing sample both cut the curve.
    let c = curve([
        (0, Some(1.0)),
        (1, Some(2.0)),
        (2, None),
        (3, Some(3.0)),
        (5, Some(4.0)),
        (6, Some(f64::NAN)),
    ]);
    assert_eq!(
        c,
        vec![
            vec![(0.0, 1.0), (1.0, 2.0)],
            vec![(3.0, 3.0)],
            vec![(5.0, 4.0)]
        ]
    );
    // 1000 samples of a slow wave with one spike, thinned to 100 points: the spike and
    // the wave's extremes survive, in sample order.
    let values: Vec<f64> = (0..1000)
        .map(|k| {
            if k == 617 {
                50.0
            } else {
                (k as f64 / 80.0).sin()
            }
        })
        .collect();
    let c = curve(values.iter().enumerate().map(|(k, &v)| (k as u64, Some(v))));
    let t = thin(c.clone(), 100);
    assert!(
        point_count(&t) <= 100 && point_count(&t) >= 50,
        "{}",
        point_count(&t)
    );
    let pts: Vec<(f64, f64)> = t.into_iter().flatten().collect();
    assert!(pts.windows(2).all(|w| w[0].0 < w[1].0), "in sample order");
    assert!(pts.contains(&(617.0, 50.0)), "the spike is kept");
    let min = pts.iter().map(|p| p.1).fold(f64::INFINITY, f64::min);
    let true_min = values.iter().copied().fold(f64::INFINITY, f64::min);
    assert_eq!(min, true_min);
    // Within budget, nothing changes.
    assert_eq!(thin(c.clone(), 1000), c);
}

use proptest::strategy::Strategy as _;

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(24))]

    /// Whatever numbers a run holds (huge, tiny, zero, negative; missing), the report is
    /// drawn without a panic and every SVG reads back as XML.
    #[test]
    fn extreme_numbers_draw_without_panic(
        values in proptest::collection::vec(
            proptest::prop_oneof![
                proptest::strategy::Just(None),
                proptest::strategy::Just(Some(0.0)),
                proptest::strategy::Just(Some(1e308)),
                proptest::strategy::Just(Some(-1e308)),
                proptest::strategy::Just(Some(5e-324)),
                (-1e3f64..1e3).prop_map(Some),
            ],
            1..40,
        ),
        truth in proptest::prop_oneof![
            proptest::strategy::Just(1e308),
            proptest::strategy::Just(-1e308),
            -2.0f64..2.0,
        ],
        gap in 0u64..3,
    ) {
        let estimates: Vec<String> = values
            .iter()
            .enumerate()
            .map(|(i, v)| {
                let h = v.map_or("0".to_string(), |v| format!("{v:e}"));
                let v = v.map_or("null".to_string(), |v| format!("{v:e}"));
                let k = i as u64 * (gap + 1);
                format!(
                    "{{\"k\":{k},\"state\":\"faulty\",\"consistency\":{v},\"residue_norm\":{v},\
                     \"delta_model\":{v},\"delta_model_stderr\":{v},\"delta_ann\":{v},\
                     \"markov\":[[[{h}]],[[{h}]],[[{h}]],[[{h}]],[[{h}]],[[{h}]]]}}"
                )
            })
            .collect();
        let text = format!(
            "{}\n{{\"truth\":{{\"k\":3,\"deltas\":{{\"a_row1\":{truth:e}}}}}}}\n",
            estimates.join("\n")
        );
        let run = Run::parse(&text, None).unwrap();
        let config = Config::paper();
        // A δ too large for the model is a clear error, not a panic.
        if let Ok(report) = render(&run, &config, None, ReportOptions::default()) {
            for f in &report.figures {
                roxmltree::Document::parse(&f.svg).unwrap();
            }
        }
    }
}

#[test]
fn report_draws_the_alarm_timeline_from_a_journal() {
    use markov_fdi::message::{Alarm, AlarmAction, AlarmEvent, OperatorAction};
    use markov_fdi::service::journal::{Journal, JournalOptions};
    use std::time::{Duration, UNIX_EPOCH};
    // A journal written as a diagnoser writes it: two alarms of p1 (the first
    // acknowledged by ann, then cleared), one of p2 raised while it was shelved.
    let dir = scratch_dir("timeline");
    let path = dir.join("journal.sqlite");
    {
        let mut j = Journal::open(&JournalOptions {
            max_age: None,
            ..JournalOptions::at(&path)
        })
        .unwrap();
        let mut write =
            |plant: &str, event: AlarmEvent, id: u64, k: u64, t: u64, published: bool| {
                let mut a = Alarm::stale(k, None, Some(id));
                a.event = event;
                a.delta_model = Some(0.3);
                let body = serde_json::to_vec(&a).unwrap();
                j.record_as(
                    plant,
                    &a,
                    &body,
                    published,
                    UNIX_EPOCH + Duration::from_millis(t),
                )
                .unwrap();
            };
        write("p1", AlarmEvent::Raise, 100, 100, 10_000, true);
        write("p1", AlarmEvent::Clear, 100, 180, 12_000, true);
        write("p1", AlarmEvent::Raise, 300, 300, 14_000, true);
        write("p2", AlarmEvent::Raise, 50, 50, 13_000, false);
        let act = |plant: &str, action, t, ids| OperatorAction {
            plant: plant.into(),
            action,
            by: "ann".into(),
            time_ms: t,
            ids,
            until_ms: None,
            note: None,
        };
        j.record_action(&act("p1", AlarmAction::Ack, 11_000, vec![100]))
            .unwrap();
        j.record_action(&act("p2", AlarmAction::Shelve, 12_500, vec![]))
            .unwrap();
    }
    let out = dir.join("out");
    let o = Command::new(env!("CARGO_BIN_EXE_markov-fdi"))
        .args(["report", "--journal"])
        .arg(&path)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    assert!(
        stderr.contains("3 alarm(s), 2 operator action(s)"),
        "{stderr}"
    );
    let html = read(&out, "alarms.html");
    let options = roxmltree::ParsingOptions {
        allow_dtd: true,
        ..roxmltree::ParsingOptions::default()
    };
    let doc = roxmltree::Document::parse_with_options(&html, options).unwrap();
    let rows: Vec<Vec<String>> = doc
        .descendants()
        .filter(|n| n.has_tag_name("table") && n.attribute("id") == Some("alarms"))
        .flat_map(|t| t.children().filter(|r| r.has_tag_name("tr")).skip(1))
        .map(|r| {
            r.children()
                .filter(|c| c.has_tag_name("td"))
                .map(|c| c.text().unwrap_or("").to_string())
                .collect()
        })
        .collect();
    let brief: Vec<(&str, &str, &str, &str)> = rows
        .iter()
        .map(|r| (r[0].as_str(), r[1].as_str(), r[6].as_str(), r[7].as_str()))
        .collect();
    assert_eq!(
        brief,
        [
            ("p1", "100", "yes", "ann at 11000"),
            ("p2", "50", "no", "-"),
            ("p1", "300", "yes", "-"),
        ]
    );
    assert_eq!(rows[0][4], "100–180");
    assert_eq!(rows[2][4], "300–active");
    let svg = read(&out, "alarms.svg");
    roxmltree::Document::parse(&svg).expect("the figure is SVG");
    assert!(svg.contains("p2 #50"), "one row per alarm");
    // No journal there: a clear error, nothing written.
    let o = Command::new(env!("CARGO_BIN_EXE_markov-fdi"))
        .args(["report", "--journal"])
        .arg(dir.join("none.sqlite"))
        .arg("--out")
        .arg(dir.join("out2"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(stderr.contains("cannot read the alarm journal"), "{stderr}");
    assert!(!dir.join("out2").exists());
}
