//! `markov-fdi report`: the figures and summary page of a recorded run
//! ([`markov_fdi::offline::report`] does the work; the run file's format is in its doc).

use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::Args;

use markov_fdi::config::{Config, PAPER_TOML};
use markov_fdi::estimator::model_file::FaultModel;
use markov_fdi::offline::report::{Report, ReportOptions, Run, render, timeline};
use markov_fdi::service::journal::{HistoryQuery, Journal, MAX_PAGE};

use super::args::{at_least_one, non_negative_f64};

/// Arguments of `report`.
#[derive(Debug, Args)]
pub struct ReportArgs {
    /// The run: JSON lines of estimates, alarms and truth (`replay` output, `watch
    /// --record`, the demo's run.jsonl).
    #[arg(long, required_unless_present = "journal")]
    from: Option<PathBuf>,
    /// A diagnoser's alarm journal (`diagnose --journal FILE`, read only, even while the
    /// diagnoser writes it): adds alarms.html and alarms.svg, the alarm timeline with the
    /// operators' acknowledgements and shelves (of `--plant` only, when given).
    #[arg(long, value_name = "FILE")]
    journal: Option<PathBuf>,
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
    if let Some(journal) = &args.journal {
        let page = write_timeline(journal, args.plant.as_deref(), &args.out)?;
        println!("alarm timeline: {}", page.display());
    }
    let Some(from) = &args.from else {
        return Ok(());
    };
    let text = std::fs::read_to_string(from)
        .with_context(|| format!("cannot read run {}", from.display()))?;
    let run = Run::parse(&text, args.plant.as_deref())
        .with_context(|| format!("in run {}", from.display()))?;
    let options = ReportOptions {
        max_points: args.max_points.max(4),
        settle_tolerance: args.settle_tolerance,
    };
    let page = write_report(&run, &config, model.as_ref(), options, &args.out)?;
    println!("report: {}", page.display());
    Ok(())
}

/// Read the journal (read only) and write `alarms.html` and `alarms.svg` into `out`.
fn write_timeline(journal: &Path, plant: Option<&str>, out: &Path) -> anyhow::Result<PathBuf> {
    let j = Journal::open_read_only(journal).context("cannot read the alarm journal")?;
    let mut entries = Vec::new();
    let mut after = None;
    loop {
        let page = j.history(&HistoryQuery {
            plant: plant.map(str::to_string),
            after,
            limit: MAX_PAGE,
            ..Default::default()
        })?;
        entries.extend(page.entries);
        match page.next {
            Some(n) => after = Some(n),
            None => break,
        }
    }
    let actions = j.actions(plant, 0)?;
    let spans = timeline::spans(&entries, &actions);
    let end_ms = entries
        .iter()
        .map(|e| e.time_ms)
        .chain(actions.iter().map(|a| a.time_ms))
        .max()
        .unwrap_or(0);
    let figure = timeline::figure(&spans, &actions, end_ms).context("cannot draw the timeline")?;
    let title = plant.map_or_else(|| journal.display().to_string(), str::to_string);
    let html = timeline::page(&title, &figure, &spans, &actions);
    std::fs::create_dir_all(out).with_context(|| format!("cannot make {}", out.display()))?;
    let svg = out.join(timeline::FILE);
    std::fs::write(&svg, &figure.svg).with_context(|| format!("cannot write {}", svg.display()))?;
    let page = out.join("alarms.html");
    std::fs::write(&page, html).with_context(|| format!("cannot write {}", page.display()))?;
    eprintln!(
        "report: {} alarm(s), {} operator action(s) from {}",
        spans.len(),
        actions.len(),
        journal.display()
    );
    Ok(page)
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
