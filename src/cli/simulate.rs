//! `markov-fdi simulate`: run the configured plant and write a data file that
//! `identify` reads back.

use std::io::Write;
use std::path::PathBuf;

use anyhow::Context;
use clap::Args;

use markov_fdi::offline::data::IoData;

use super::args::at_least_one;

/// Arguments of `simulate`.
#[derive(Debug, Args)]
pub struct SimulateArgs {
    /// Configuration file (TOML), e.g. config/paper.toml.
    #[arg(long)]
    config: PathBuf,
    /// Number of samples to write.
    #[arg(long, value_parser = at_least_one)]
    samples: usize,
    /// Seed (overrides the config's).
    #[arg(long)]
    seed: Option<u64>,
    /// Output file (default: stdout).
    #[arg(long)]
    out: Option<PathBuf>,
}

/// Run `simulate`.
pub fn run(args: &SimulateArgs) -> anyhow::Result<()> {
    let config = super::load_config(&args.config)?;
    let seed = args.seed.unwrap_or(config.seed());
    let mut plant = config.plant(seed)?;
    let (m, l) = (config.model().n_inputs(), config.model().n_outputs());
    let data = IoData::from_values(m, l, plant.run(args.samples))
        .context("simulated data have the plant's width")?;
    let header = format!(
        "# markov-fdi simulate: plant {}, seed {seed}, {} samples, {m} inputs then {l} outputs\n",
        config.name(),
        args.samples
    );
    let body = data.to_text();
    match &args.out {
        Some(path) => std::fs::write(path, header + &body)
            .with_context(|| format!("cannot write {}", path.display()))?,
        None => {
            let mut out = std::io::stdout().lock();
            out.write_all(header.as_bytes())?;
            out.write_all(body.as_bytes())?;
        }
    }
    Ok(())
}
