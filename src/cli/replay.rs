//! `markov-fdi replay`: the per-sample pipeline over a recorded file, one Estimate
//! message (JSON) per sample.

use std::io::Write;
use std::path::PathBuf;

use anyhow::Context;
use clap::Args;

use markov_fdi::estimator::model_file::FaultModel;
use markov_fdi::estimator::pipeline::Estimator;
use markov_fdi::numeric::window::Samples;

use super::data_args::DataArgs;

/// Arguments of `replay`.
#[derive(Debug, Args)]
#[command(mut_arg("data", |a| a.help("Data file (inputs, then outputs, as the config's plant; or --columns)")))]
pub struct ReplayArgs {
    /// Configuration file (TOML) the model was trained for.
    #[arg(long)]
    config: PathBuf,
    /// Model file from `markov-fdi train`.
    #[arg(long)]
    model: PathBuf,
    #[command(flatten)]
    data: DataArgs,
    /// Apply the config's `[[schedule]]` to the record as `plant --data` does (a sensor
    /// gain scales its output about the operating point, an actuator gain adds its share
    /// through the nominal model) and write the run `report` reads: a `{"truth": …}`
    /// line wherever δ changes (and at the start), one Estimate per sample, an
    /// `{"alarm": …}` line per alarm event.
    #[arg(long)]
    schedule: bool,
}

/// Read and check a model file against a config.
pub fn load_model(path: &std::path::Path) -> anyhow::Result<FaultModel> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read model file {}", path.display()))?;
    FaultModel::from_json(&text).with_context(|| format!("in {}", path.display()))
}

/// Run `replay`.
pub fn run(args: &ReplayArgs) -> anyhow::Result<()> {
    let config = super::load_config(&args.config)?;
    let model = load_model(&args.model)?;
    let mut estimator = Estimator::new(&config, &model).with_context(|| {
        format!(
            "model {} does not fit config {}",
            args.model.display(),
            args.config.display()
        )
    })?;
    let (m, l) = (config.model().n_inputs(), config.model().n_outputs());
    let data = super::read_data(&args.data, (m, l))?;
    let mut out = std::io::BufWriter::new(std::io::stdout().lock());
    if args.schedule {
        return scheduled(&config, &mut estimator, data, &mut out);
    }
    if !config.schedule().is_empty() {
        eprintln!("note: the config's [[schedule]] is not applied to the record (give --schedule)");
    }
    // The estimator takes the configured operating point off each sample.
    for t in 0..data.len() {
        let sample = data.sample(t);
        let estimate = estimator
            .push(t as u64, &sample[..m], &sample[m..])
            .with_context(|| format!("sample {t}"))?;
        serde_json::to_writer(&mut out, estimate)?;
        writeln!(out)?;
    }
    out.flush()?;
    Ok(())
}

/// `replay --schedule`: the record played by a [`RecordedPlant`] with the config's
/// schedule, written as a run (truth, estimates, alarms).
fn scheduled(
    config: &markov_fdi::config::Config,
    estimator: &mut Estimator,
    data: markov_fdi::offline::data::IoData,
    out: &mut impl Write,
) -> anyhow::Result<()> {
    use markov_fdi::message::Truth;
    use markov_fdi::offline::recorded::RecordedPlant;
    let (m, l) = (config.model().n_inputs(), config.model().n_outputs());
    let mut plant = RecordedPlant::new(config, std::sync::Arc::new(data), false)
        .context("the config's schedule on this record")?;
    let names: Vec<String> = plant.directions().iter().map(|d| d.name.clone()).collect();
    let (mut u, mut y) = (vec![0.0; m], vec![0.0; l]);
    let mut last: Option<Vec<f64>> = None;
    while let Some(k) = plant.step(&mut u, &mut y) {
        // The plant applies a schedule entry at its k: the deltas now hold that sample's.
        if last.as_deref() != Some(plant.deltas()) {
            let truth = Truth {
                schema: Default::default(),
                k,
                deltas: names
                    .iter()
                    .cloned()
                    .zip(plant.deltas().iter().copied())
                    .collect(),
            };
            serde_json::to_writer(&mut *out, &serde_json::json!({ "truth": truth }))?;
            writeln!(out)?;
            last = Some(plant.deltas().to_vec());
        }
        let estimate = estimator
            .push(k, &u, &y)
            .with_context(|| format!("sample {k}"))?;
        serde_json::to_writer(&mut *out, estimate)?;
        writeln!(out)?;
        if let Some(alarm) = estimator.alarm() {
            serde_json::to_writer(&mut *out, &serde_json::json!({ "alarm": alarm }))?;
            writeln!(out)?;
        }
    }
    out.flush()?;
    Ok(())
}
