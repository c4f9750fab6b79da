//! `markov-fdi train`: SBT sweep, network training per direction, threshold calibration,
//! and the model file.

use std::io::Write;
use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use serde_json::json;

use markov_fdi::training::train::train_model;

use super::progress::Progress;

/// Arguments of `train`.
#[derive(Debug, Args)]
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
}

/// Run `train`.
pub fn run(args: &TrainArgs) -> anyhow::Result<()> {
    let config = super::load_config(&args.config)?;
    for f in config.faults() {
        eprintln!(
            "fault {}: {} SBT windows over delta in [{:.6}, {:.6}]",
            f.direction.name,
            config.training().points,
            f.range.0,
            f.range.1
        );
    }
    let mut bar = Progress::new(config.training().network.max_epochs, args.quiet);
    let mut current = String::new();
    let model = train_model(&config, |name, rec| {
        if name != current {
            bar.finish();
            current = name.to_string();
        }
        bar.update(name, rec);
    })
    .context("training failed")?;
    bar.finish();
    let text = model.to_json().context("cannot encode the model file")?;
    std::fs::write(&args.out, text)
        .with_context(|| format!("cannot write {}", args.out.display()))?;
    let directions: Vec<_> = model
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
        .collect();
    let summary = json!({
        "out": args.out,
        "directions": directions,
        "thresholds": model.thresholds,
    });
    let mut out = std::io::stdout().lock();
    serde_json::to_writer(&mut out, &summary)?;
    writeln!(out)?;
    Ok(())
}
