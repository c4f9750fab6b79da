//! Subcommands. Each returns `anyhow::Result`; `main` prints the error chain once.

mod alarm;
mod args;
mod bench;
mod commission;
mod data_args;
mod demo;
mod identify;
mod net;
mod progress;
mod replay;
mod report;
mod sbt;
mod simulate;
mod train;
mod watch;
mod zargs;

use std::io::Write;

use anyhow::Context;
use clap::{Parser, Subcommand};

use markov_fdi::config::{Config, PAPER_TOML};

/// Fault detection and isolation from re-identified Markov parameters.
#[derive(Debug, Parser)]
#[command(name = "markov-fdi", version, about, propagate_version = true)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Identify (A, B, C, D) and the Markov parameters from a recorded data file.
    Identify(identify::IdentifyArgs),
    /// Write a configuration (model, operating point, gain faults, window) from healthy data.
    Commission(commission::CommissionArgs),
    /// Simulate the configured plant and write a data file.
    Simulate(simulate::SimulateArgs),
    /// Print the Simulation-Before-Test table: identified h_1..h_K over a grid of δ.
    Sbt(sbt::SbtArgs),
    /// Train the fault networks, calibrate detection and write a model file.
    Train(train::TrainArgs),
    /// Run the per-sample diagnosis over a recorded file (one Estimate JSON per sample).
    Replay(replay::ReplayArgs),
    /// Draw the figures (SVG) and the summary page of a recorded run.
    Report(report::ReportArgs),
    /// Run simulated plants (or, with --data, a recorded file) that publish samples on zenoh
    /// and take fault commands.
    Plant(net::PlantArgs),
    /// Run the diagnosis service: estimates and alarms for every plant on zenoh.
    Diagnose(net::DiagnoseArgs),
    /// Run a zenoh router on loopback (for plants, diagnosers and clients in client mode,
    /// e.g. a fleet of diagnosers on one machine).
    Router(net::RouterArgs),
    /// Send a fault command to a plant and print its answer.
    Inject(net::InjectArgs),
    /// Acknowledge an alarm (or every unacknowledged alarm of a plant).
    Ack(alarm::AckArgs),
    /// Shelve a plant's alarms for a while, or take it out of service.
    Shelve(alarm::ShelveArgs),
    /// End a plant's shelve or out-of-service.
    Unshelve(alarm::UnshelveArgs),
    /// Print live estimates and alarms (optionally record them as JSON lines).
    Watch(watch::WatchArgs),
    /// The whole thing in one process on a loopback zenoh peer, ending with a table.
    Demo(demo::DemoArgs),
    /// Load a diagnoser with simulated plants and report rates, latency, loss, CPU, memory.
    Bench(bench::BenchArgs),
    /// Print the default configuration (the paper's benchmark) to stdout.
    PrintConfig,
}

/// Run one subcommand.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Identify(args) => identify::run(&args),
        Command::Commission(args) => commission::run(&args),
        Command::Simulate(args) => simulate::run(&args),
        Command::Sbt(args) => sbt::run(&args),
        Command::Train(args) => train::run(&args),
        Command::Replay(args) => replay::run(&args),
        Command::Report(args) => report::run(&args),
        Command::Plant(args) => net::plant(&args),
        Command::Ack(args) => alarm::ack(&args),
        Command::Shelve(args) => alarm::shelve(&args),
        Command::Unshelve(args) => alarm::unshelve(&args),
        Command::Diagnose(args) => net::diagnose(&args),
        Command::Router(args) => net::router(&args),
        Command::Inject(args) => net::inject(&args),
        Command::Watch(args) => watch::watch(&args),
        Command::Demo(args) => demo::demo(&args),
        Command::Bench(args) => bench::bench(&args),
        Command::PrintConfig => {
            std::io::stdout().write_all(PAPER_TOML.as_bytes())?;
            Ok(())
        }
    }
}

/// Read and validate a configuration file.
fn load_config(path: &std::path::Path) -> anyhow::Result<Config> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read config {}", path.display()))?;
    Config::from_toml(&text).with_context(|| format!("invalid config {}", path.display()))
}

/// Read the data file of `args` as m inputs and l outputs: its `--columns` (inputs
/// first), after `--skip-rows` data rows, the first `--rows` of them.
fn read_data(
    args: &data_args::DataArgs,
    (n_inputs, n_outputs): (usize, usize),
) -> anyhow::Result<markov_fdi::offline::data::IoData> {
    use markov_fdi::offline::data::{DataOptions, IoData};
    let path = &args.data;
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read data file {}", path.display()))?;
    let opts = DataOptions {
        n_inputs,
        n_outputs,
        columns: args.columns.clone().map(|c| c.0),
        skip_rows: args.skip_rows(),
    };
    let data = IoData::parse(&text, &opts).with_context(|| format!("in {}", path.display()))?;
    Ok(match args.rows {
        Some(rows) => data.first_rows(rows),
        None => data,
    })
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::Cli;
    use markov_fdi::config::{Config, PAPER_TOML};
    use markov_fdi::message::names::check_name;

    /// What clap says when it refuses `argv` (after the program name).
    fn refusal(argv: &[&str]) -> String {
        let argv = std::iter::once("markov-fdi").chain(argv.iter().copied());
        Cli::try_parse_from(argv).unwrap_err().to_string()
    }

    #[test]
    fn a_bad_name_is_refused_alike_wherever_it_is_given() {
        for name in ["two words", "x@y", "a/b", ""] {
            let rule = check_name(name).unwrap_err().to_string();
            let given: [&[&str]; 5] = [
                &["inject", "--plant", name],
                &["watch", "--plant", name],
                &["plant", "--config", "c.toml", "--name", name],
                &[
                    "diagnose", "--config", "c.toml", "--model", "m.json", "--id", name,
                ],
                &["bench", "--id", name],
            ];
            for argv in given {
                let e = refusal(argv);
                assert!(e.contains(&rule), "{argv:?}: want '{rule}' in: {e}");
            }
            let text = PAPER_TOML.replacen("name = \"paper\"", &format!("name = {name:?}"), 1);
            let e = Config::from_toml(&text).unwrap_err().to_string();
            assert!(e.contains(&rule), "config: want '{rule}' in: {e}");
        }
        let e = refusal(&["watch", "--prefix", "fdi//x"]);
        assert!(e.contains("prefix chunk '' must be non-empty"), "{e}");
    }

    #[test]
    fn a_bad_number_is_refused_alike_wherever_it_is_given() {
        let budget = |cmd: &[&str]| {
            let mut argv = cmd.to_vec();
            argv.push("--latency-budget-ms=-1");
            let e = refusal(&argv);
            e[e.find("-1: ").unwrap_or(0)..].to_string()
        };
        let diagnose = budget(&["diagnose", "--config", "c.toml", "--model", "m.json"]);
        assert!(diagnose.starts_with("-1: give a number >= 0"), "{diagnose}");
        assert_eq!(budget(&["bench"]), diagnose);
        for argv in [
            &["bench", "--plants", "0"][..],
            &["bench", "--batch", "0"],
            &["bench", "--duration-s", "0"],
            &["bench", "--grace-s", "nan"],
            &["bench", "--sweep", "100,0"],
            &["plant", "--config", "c.toml", "--rate-hz=-1"],
            &["plant", "--config", "c.toml", "--count", "0"],
            &[
                "diagnose",
                "--config",
                "c",
                "--model",
                "m",
                "--max-plants",
                "0",
            ],
            &[
                "diagnose",
                "--config",
                "c",
                "--model",
                "m",
                "--idle-timeout-s",
                "inf",
            ],
            &[
                "diagnose",
                "--config",
                "c",
                "--model",
                "m",
                "--history-timeout-ms=-5",
            ],
            &["watch", "--every-s", "1e300"],
            &["demo", "--rate-hz=-1"],
            &["inject", "--plant", "p", "--mode", "bridge"],
        ] {
            let e = refusal(argv);
            assert!(e.contains("invalid value"), "{argv:?}: {e}");
        }
    }
}
