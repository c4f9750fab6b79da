//! `markov-fdi train`: SBT sweep, network training per direction, threshold calibration,
//! and the model file.

use std::io::Write;
use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use serde_json::json;

use markov_fdi::estimator::model_file::FaultModel;
use markov_fdi::offline::training::calibrate::RecordCalibration;
use markov_fdi::offline::training::train::train_model_with_record;

use super::data_args::DataArgs;
use super::progress::StageBars;

/// Arguments of `train`.
#[derive(Debug, Args)]
#[command(mut_arg("data", |a| a.required(false).long("calibration-data").value_name("CALIBRATION_DATA").help(
    "Healthy record (the plant's units, as the config's plant: inputs then outputs, or \
     --columns) whose own sliding windows calibrate the sequential rule where it is long \
     enough (the simulated plant otherwise; the output says which and why). Give the \
     commissioning part only (--skip-rows/--rows), not the data false alarms are counted on"
)))]
pub struct TrainArgs {
    /// Configuration file (TOML): plant, fault directions, [training], [detection].
    #[arg(long)]
    config: PathBuf,
    /// Where to write the model file (JSON).
    #[arg(long)]
    out: PathBuf,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
    // `--calibration-data FILE` (the `--data` of DataArgs, renamed above), with
    // --columns, --skip-rows and --rows.
    #[command(flatten)]
    calibration: Option<DataArgs>,
}

/// Run `train`.
pub fn run(args: &TrainArgs) -> anyhow::Result<()> {
    let config = super::load_config(&args.config)?;
    announce(&config);
    let (m, l) = (config.model().n_inputs(), config.model().n_outputs());
    let record = args
        .calibration
        .as_ref()
        .map(|data| super::read_data(data, (m, l)))
        .transpose()?;
    let bars = StageBars::new(args.quiet);
    let started = std::time::Instant::now();
    let trained = train_model_with_record(&config, record.as_ref(), &bars);
    bars.finish();
    let (model, from_record) = trained.context("training failed")?;
    if !args.quiet {
        eprintln!(
            "trained in {:.1} s on {} threads",
            started.elapsed().as_secs_f64(),
            markov_fdi::offline::parallel::workers()
        );
    }
    let text = model.to_json().context("cannot encode the model file")?;
    std::fs::write(&args.out, text)
        .with_context(|| format!("cannot write {}", args.out.display()))?;
    let directions = directions(&model);
    let (source, reason) = calibration_source(from_record.as_ref());
    let sequential = model.sequential.as_ref().map(|s| {
        json!({
            "threshold": s.threshold,
            "base_level": s.base_level,
            "mean_samples_between_false_alarms": s.mean_samples_between_false_alarms,
            "samples": s.samples,
            "episodes": s.episodes,
            "method": s.method,
        })
    });
    eprintln!("sequential calibration: {source} ({reason})");
    if let Some(s) = &model.sequential {
        eprintln!(
            "  threshold {:.3}, base level {:.3}, {} samples, {} episodes, {}",
            s.threshold, s.base_level, s.samples, s.episodes, s.method
        );
    }
    let fit = match &model.fit_weights {
        Some(w) => format!("generalised least squares: {}", w.source),
        None => "plain least squares (noise-free healthy windows)".to_string(),
    };
    eprintln!("model-based fit: {fit}");
    if let Some(iso) = &model.isolation {
        eprintln!(
            "isolation: one-window level {:.3} ({} of {} calibration windows decided, {} wrong)",
            iso.level, iso.decided, iso.windows, iso.wrong
        );
        for a in &iso.accumulated {
            let level = if a.level.is_finite() {
                format!("level {:.3}", a.level)
            } else {
                "no level (too few streams for the bound: the one-window rule decides)".into()
            };
            eprintln!(
                "  accumulated over {} windows: {level}; {} of {} streams decided, {} wrong",
                a.windows, a.decided, a.streams, a.wrong
            );
        }
    }
    let summary = json!({
        "out": args.out,
        "directions": directions,
        "thresholds": model.thresholds,
        "sequential": sequential,
        "calibration": {"source": source, "reason": reason},
        "fit": fit,
    });
    let mut out = std::io::stdout().lock();
    serde_json::to_writer(&mut out, &summary)?;
    writeln!(out)?;
    Ok(())
}

/// What is about to be trained, and a warning when the network would learn on noise-free
/// windows of a noisy plant.
fn announce(config: &markov_fdi::config::Config) {
    let (plant_noise, sbt_noise) = (
        config.noise().measurement_std,
        config.training().measurement_std,
    );
    if plant_noise > 0.0 && sbt_noise == 0.0 {
        // Measured on the paper plant at 0.003 (README, Pictures): settled network δ̂
        // off by 0.2–0.5 with sd 1.1 noise-free, sd 0.004 trained on the noise.
        eprintln!(
            "warning: the plant's output noise is {plant_noise} but the network is trained on \
             noise-free windows ([training] measurement_std = 0): on noisy windows its delta \
             is unreliable; set [training] measurement_std = {plant_noise}"
        );
    }
    for f in config.faults() {
        eprintln!(
            "fault {}: {} SBT windows over delta in [{:.6}, {:.6}]",
            f.direction.name,
            config.training().points,
            f.range.0,
            f.range.1
        );
    }
}

/// Per direction: one line on stderr, one JSON object for the summary.
fn directions(model: &FaultModel) -> Vec<serde_json::Value> {
    model
        .directions
        .iter()
        .map(|d| {
            eprintln!(
                "fault {}: {} patterns ({} skipped), {} epochs, stopped by {:?}; held-out max |error| {:.2e} over {} deltas",
                d.name,
                d.patterns,
                d.skipped,
                d.training.epochs,
                d.training.stop,
                d.heldout.max_abs_error,
                d.heldout.points
            );
            json!({
                "name": d.name,
                "range": d.range,
                "patterns": d.patterns,
                "skipped": d.skipped,
                "epochs": d.training.epochs,
                "stop": d.training.stop,
                "heldout": d.heldout,
            })
        })
        .collect()
}

/// Where the sequential calibration came from, and why.
fn calibration_source(from_record: Option<&RecordCalibration>) -> (&'static str, String) {
    match from_record {
        Some(r) if r.calibration.is_some() => ("record", r.reason.clone()),
        Some(r) => ("simulated", r.reason.clone()),
        None => (
            "simulated",
            "no --calibration-data: healthy streams of the configured plant (its model, \
             excitation and noise)"
                .to_string(),
        ),
    }
}
