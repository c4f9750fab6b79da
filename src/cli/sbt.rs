//! `markov-fdi sbt`: the Simulation-Before-Test table — identified h_1..h_K for a grid of
//! fault magnitudes (for the paper's system, its Table II with the correct h2 column).

use std::io::Write;
use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::Args;

use markov_fdi::numeric::ident::IdentSettings;
use markov_fdi::offline::training::sbt::{Simulator, grid};

use super::args::{finite_f64, open_fraction, positive_f64};

/// Arguments of `sbt`.
#[derive(Debug, Args)]
pub struct SbtArgs {
    /// Configuration file (TOML).
    #[arg(long)]
    config: PathBuf,
    /// Fault direction (default: the first configured).
    #[arg(long)]
    fault: Option<String>,
    /// First δ (default: the direction's range).
    #[arg(long, allow_hyphen_values = true, value_parser = finite_f64)]
    from: Option<f64>,
    /// Last δ.
    #[arg(long, allow_hyphen_values = true, value_parser = finite_f64)]
    to: Option<f64>,
    /// Step of δ (default: [training] points over the range).
    #[arg(long, value_parser = positive_f64)]
    step: Option<f64>,
    /// Allow δ outside the stable interval (the paper's Table II goes to 4.5).
    #[arg(long)]
    allow_unstable: bool,
    /// Relative rank tolerance of the identification (default: the config's). Sweeps deep
    /// into instability need it lowered, e.g. 1e-16 for the paper's Table II up to 4.5.
    #[arg(long, value_parser = open_fraction)]
    rank_tolerance: Option<f64>,
    /// Print JSON lines instead of a table.
    #[arg(long)]
    json: bool,
}

/// Run `sbt`.
pub fn run(args: &SbtArgs) -> anyhow::Result<()> {
    let mut config = super::load_config(&args.config)?;
    if let Some(tol) = args.rank_tolerance {
        let ident = IdentSettings {
            rank_tolerance: tol,
            ..config.ident().clone()
        };
        config = config.with_ident(ident)?;
    }
    let spec = match &args.fault {
        Some(name) => config
            .fault(name)
            .with_context(|| format!("no fault direction '{name}' in the config"))?,
        None => config
            .faults()
            .first()
            .context("the config has no [[fault]]")?,
    };
    let deltas = deltas(args, spec, config.training().points)?;
    let mut sim = Simulator::from_config(&config)?;
    let sweep = sim.sweep(&spec.direction, &deltas, config.training().seed);
    let mut out = std::io::stdout().lock();
    let k = config.markov();
    let per = config.model().n_inputs() * config.model().n_outputs();
    if !args.json {
        write!(out, "{:>4} {:>8}", "row", "delta")?;
        for kk in 1..=k {
            for e in 0..per {
                let name = if per == 1 {
                    format!("h{kk}")
                } else {
                    format!("h{kk}[{e}]")
                };
                write!(out, " {name:>10}")?;
            }
        }
        writeln!(out)?;
    }
    for (row, p) in sweep.patterns.iter().enumerate() {
        if args.json {
            serde_json::to_writer(
                &mut out,
                &serde_json::json!({"delta": p.delta, "features": p.features}),
            )?;
            writeln!(out)?;
        } else {
            write!(out, "{:>4} {:>8.4}", row + 1, p.delta)?;
            for v in &p.features {
                write!(out, " {v:>10.4}")?;
            }
            writeln!(out)?;
        }
    }
    for (delta, err) in &sweep.skipped {
        eprintln!("delta {delta}: window not identified: {err}");
    }
    Ok(())
}

/// The δ of the sweep: --from..--to by --step (the direction's range and `[training]
/// points` by default), each inside the stable interval unless --allow-unstable.
fn deltas(
    args: &SbtArgs,
    spec: &markov_fdi::config::FaultSpec,
    points: usize,
) -> anyhow::Result<Vec<f64>> {
    let lo = args.from.unwrap_or(spec.range.0);
    let hi = args.to.unwrap_or(spec.range.1);
    if lo > hi {
        bail!("--from {lo} --to {hi}: need from <= to");
    }
    let deltas = match args.step {
        Some(step) => {
            let count = ((hi - lo) / step + 1e-9).floor() as usize + 1;
            // Round to the step's decimals so that 0.1 steps print as the paper's rows.
            (0..count)
                .map(|i| ((lo + step * i as f64) * 1e9).round() / 1e9)
                .collect()
        }
        None => grid(lo, hi, points),
    };
    let allow = args.allow_unstable || spec.allow_unstable;
    if let Some(bad) = deltas.iter().find(|&&d| !spec.stable.contains(d))
        && !allow
    {
        bail!(
            "delta {bad} leaves the stable interval ({:.6}, {:.6}) of {}; pass --allow-unstable",
            spec.stable.low,
            spec.stable.high,
            spec.direction.name
        );
    }
    Ok(deltas)
}
