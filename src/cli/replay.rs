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
    // The estimator takes the configured operating point off each sample.
    let mut out = std::io::BufWriter::new(std::io::stdout().lock());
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
