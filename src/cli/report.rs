//! `markov-fdi report`: the figures and summary page of a recorded run
//! ([`markov_fdi::offline::report`] does the work; the run file's format is in its doc).

use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::Args;

use markov_fdi::config::{Config, PAPER_TOML};
use markov_fdi::estimator::model_file::FaultModel;
use markov_fdi::offline::report::{Report, ReportOptions, Run, render};

use super::args::{at_least_one, non_negative_f64};

/// Arguments of `report`.
#[derive(Debug, Args)]
pub struct ReportArgs {
    /// The run: JSON lines of estimates, alarms and truth (`replay` output, `watch
    /// --record`, the demo's run.jsonl).
    #[arg(long)]
    from: PathBuf,
    /// Model file: adds the detection thresholds and the training figure.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Configuration of the plant (nominal model, fault directions, window); default:
    /// the built-in paper benchmark.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Directory for index.html and the SVG figures (made if absent).
    #[arg(long)]
    out: PathBuf,
    /// The plant to report on when the run holds several.
    #[arg(long)]
    plant: Option<String>,
    /// Points per curve at most (longer curves are thinned, keeping extremes).
    #[arg(long, default_value_t = ReportOptions::default().max_points, value_parser = at_least_one)]
    max_points: usize,
    /// |δ̂ − δ| that counts as settled.
    #[arg(long, default_value_t = ReportOptions::default().settle_tolerance, value_parser = non_negative_f64)]
    settle_tolerance: f64,
}

/// Run `report`.
pub fn run(args: &ReportArgs) -> anyhow::Result<()> {
    let config = match &args.config {
        Some(p) => super::load_config(p)?,
        None => Config::from_toml(PAPER_TOML).context("built-in config")?,
    };
    let model = args
        .model
        .as_deref()
        .map(super::replay::load_model)
        .transpose()?;
    if let (Some(m), Some(path)) = (&model, &args.model) {
        // Thresholds and curves of a model made for another plant would mislead.
        m.check_against(&config).with_context(|| {
            format!(
                "model {} does not fit the config (give the run's --config)",
                path.display()
            )
        })?;
    }
    let text = std::fs::read_to_string(&args.from)
        .with_context(|| format!("cannot read run {}", args.from.display()))?;
    let run = Run::parse(&text, args.plant.as_deref())
        .with_context(|| format!("in run {}", args.from.display()))?;
    let options = ReportOptions {
        max_points: args.max_points.max(4),
        settle_tolerance: args.settle_tolerance,
    };
    let page = write_report(&run, &config, model.as_ref(), options, &args.out)?;
    println!("report: {}", page.display());
    Ok(())
}

/// Render and write a report; prints its notes on stderr and returns the page's path.
pub fn write_report(
    run: &Run,
    config: &Config,
    model: Option<&FaultModel>,
    options: ReportOptions,
    out: &Path,
) -> anyhow::Result<PathBuf> {
    anyhow::ensure!(
        options.settle_tolerance.is_finite() && options.settle_tolerance >= 0.0,
        "the settle tolerance must be a finite number >= 0, not {}",
        options.settle_tolerance
    );
    let report: Report = render(run, config, model, options).context("cannot make the report")?;
    for note in &report.notes {
        eprintln!("report: {note}");
    }
    report
        .write(out)
        .with_context(|| format!("cannot write the report into {}", out.display()))
}
