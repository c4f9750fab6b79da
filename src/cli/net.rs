//! The networked subcommands `plant` (simulated, or `--data FILE` played back),
//! `diagnose` and `inject` (`watch` has a room of its own): their arguments and what
//! they print. The work is the library's
//! ([`markov_fdi::service`]: the plants, the diagnoser, the client, the runtime and its
//! stop on SIGINT or SIGTERM).

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, bail};
use clap::Args;
use tokio_util::sync::CancellationToken;

use markov_fdi::message::{DeltaValue, FaultCommand};
use markov_fdi::service::client::{Client, QueryError};
use markov_fdi::service::diagnoser::{DiagnoserOptions, run_diagnoser};
use markov_fdi::service::keys::{check_name, check_prefix};
use markov_fdi::service::plant::{PlantOptions, run_plants, run_recorded_plants};
use markov_fdi::service::session;
use markov_fdi::service::shutdown::cancel_on_signal;

use super::data_args::DataArgs;
use super::zargs::ZenohArgs;

/// The runtime of a networked command.
pub fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    markov_fdi::service::shutdown::runtime().context("cannot start the tokio runtime")
}

/// Arguments of `plant`.
#[derive(Debug, Args)]
// The usage clap derives would list the optional group's required file as required.
#[command(override_usage = "markov-fdi plant [OPTIONS] --config <CONFIG>")]
#[command(mut_arg("data", |a| a.help(
    "Publish this recorded file's rows (in the plant's units, operating point included) \
     instead of simulating: inputs then outputs as the config's plant, or --columns. Fault \
     commands and the config's schedule apply a sensor gain exactly and a B direction \
     (actuator gain) through the config's model; A directions are refused (README, \
     Monitoring your own plant)"
)))]
pub struct PlantArgs {
    /// markov-fdi configuration (TOML): model, faults, excitation, noise, schedule.
    #[arg(long)]
    config: PathBuf,
    /// Plant name (default: the config's [plant] name); with --count, names are NAME-00, NAME-01, …
    #[arg(long)]
    name: Option<String>,
    /// Number of plants to run (each with its own seed: seed + index).
    #[arg(long, default_value_t = 1)]
    count: usize,
    /// Samples per second per plant; 0 = as fast as possible.
    #[arg(long, default_value_t = 100.0)]
    rate_hz: f64,
    /// Stop after this many samples per plant (default: run until SIGINT/SIGTERM).
    #[arg(long)]
    samples: Option<u64>,
    /// Seed (default: the config's).
    #[arg(long)]
    seed: Option<u64>,
    /// Start publishing without waiting for a subscriber.
    #[arg(long)]
    no_wait: bool,
    /// Do not publish the truth topic.
    #[arg(long)]
    no_truth: bool,
    /// Samples kept for the history queryable, from which a diagnoser that starts
    /// mid-stream fills its window (default: the window length T of the config + 2048;
    /// 0 = none).
    #[arg(long)]
    history: Option<usize>,
    // `--data FILE` (help below), with --columns, --skip-rows and --rows.
    #[command(flatten)]
    data: Option<DataArgs>,
    /// With --data: start again at the end of the record (k skips one index at each
    /// wrap, so a diagnoser resets its window there) instead of stopping.
    #[arg(long = "loop", requires = "data")]
    looping: bool,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

/// Run `plant`.
pub fn plant(args: &PlantArgs) -> anyhow::Result<()> {
    let config = super::load_config(&args.config)?;
    check_prefix(&args.zenoh.prefix)?;
    if !(args.rate_hz >= 0.0 && args.rate_hz.is_finite()) {
        bail!(
            "--rate-hz {}: give a rate >= 0 (0 = as fast as possible)",
            args.rate_hz
        );
    }
    let base = args
        .name
        .clone()
        .unwrap_or_else(|| config.name().to_string());
    let names: Vec<String> = if args.count <= 1 {
        vec![base]
    } else {
        (0..args.count).map(|i| format!("{base}-{i:02}")).collect()
    };
    for n in &names {
        check_name("plant", n)?;
    }
    let seed = args.seed.unwrap_or(config.seed());
    let opts = PlantOptions {
        prefix: args.zenoh.prefix.clone(),
        rate_hz: (args.rate_hz > 0.0).then_some(args.rate_hz),
        samples: args.samples,
        wait_for_subscriber: !args.no_wait,
        publish_truth: !args.no_truth,
        history: args
            .history
            .unwrap_or(markov_fdi::service::plant::default_history(&config)),
    };
    let data = match &args.data {
        Some(file) => {
            let path = &file.data;
            let (m, l) = (config.model().n_inputs(), config.model().n_outputs());
            let data = Arc::new(super::read_data(file, (m, l))?);
            // Built once here, so that a record that does not fit (or a schedule along
            // a direction a record cannot apply) is refused before zenoh starts.
            markov_fdi::recorded::RecordedPlant::new(&config, data.clone(), false)
                .with_context(|| format!("cannot play {} as plant", path.display()))?;
            use markov_fdi::window::Samples;
            eprintln!(
                "{}: {} rows played {}; row r of pass p is sample k = p*{} + r",
                path.display(),
                data.len(),
                if args.looping { "in a loop" } else { "once" },
                data.len() + 1
            );
            Some(data)
        }
        None => None,
    };
    runtime()?.block_on(async {
        let session = session::open(&args.zenoh.session_options()).await?;
        let cancel = CancellationToken::new();
        cancel_on_signal(&cancel);
        let results = match data {
            Some(data) => {
                run_recorded_plants(
                    &session,
                    &names,
                    &config,
                    data,
                    args.looping,
                    &opts,
                    &cancel,
                )
                .await
            }
            None => run_plants(&session, &names, &config, seed, &opts, &cancel).await,
        };
        let _ = session.close().await;
        let mut failed = None;
        for r in results {
            match r {
                Ok(status) => eprintln!("{}", serde_json::to_string(&status)?),
                Err(e) => failed = Some(anyhow::Error::from(e)),
            }
        }
        failed.map_or(Ok(()), Err)
    })
}

/// Arguments of `diagnose`.
#[derive(Debug, Args)]
pub struct DiagnoseArgs {
    /// markov-fdi configuration (TOML) of the plants served.
    #[arg(long)]
    config: PathBuf,
    /// Model file from `markov-fdi train`.
    #[arg(long)]
    model: PathBuf,
    /// Diagnoser id (status and liveliness keys).
    #[arg(long, default_value = "diagnoser")]
    id: String,
    /// Worker threads (default: one per core).
    #[arg(long)]
    workers: Option<usize>,
    /// Queue capacity per worker, in samples.
    #[arg(long, default_value_t = 1024)]
    queue: usize,
    /// Most plants served at once; messages for new plants beyond it are refused
    /// (counted as refused_plants in the status).
    #[arg(long, default_value_t = 10_000)]
    max_plants: usize,
    /// Shed messages that waited longer than this in a worker queue (the plant's window
    /// resets; 0 = no budget).
    #[arg(long, default_value_t = 100.0)]
    latency_budget_ms: f64,
    /// Evict a plant after this many seconds without a message (0 = never).
    #[arg(long, default_value_t = 600.0)]
    idle_timeout_s: f64,
    /// How long to wait for a plant's history when its samples come mid-stream (a
    /// restart, a gap); 0 = no history queries (cold starts: T − 1 samples to a full window).
    #[arg(long, default_value_t = 500.0)]
    history_timeout_ms: f64,
    /// Count the latency budget from a message's arrival, not from its publication time
    /// stamp (for senders whose clocks are not synchronised with this machine's).
    #[arg(long)]
    age_from_arrival: bool,
    /// Serve the live dashboard (/) and Prometheus metrics (/metrics) over HTTP: a port
    /// (bound on 127.0.0.1), IP:PORT or [IPv6]:PORT; alone, 127.0.0.1:9898. Off by
    /// default; an address beyond loopback must be written out (and is warned about).
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = "127.0.0.1:9898",
          value_parser = markov_fdi::service::http::parse_addr)]
    http: Option<std::net::SocketAddr>,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

/// The diagnoser's options from the command line (`diagnose`, `bench --in-process`);
/// `latency_budget_ms` 0 = no budget.
pub fn diagnoser_options(
    prefix: &str,
    id: &str,
    queue: usize,
    workers: Option<usize>,
    latency_budget_ms: f64,
) -> anyhow::Result<DiagnoserOptions> {
    if !(latency_budget_ms >= 0.0 && latency_budget_ms.is_finite()) {
        bail!("--latency-budget-ms {latency_budget_ms}: give a time >= 0 (0 = no budget)");
    }
    let defaults = DiagnoserOptions::default();
    Ok(DiagnoserOptions {
        prefix: prefix.to_string(),
        id: id.to_string(),
        queue_capacity: queue,
        workers: workers.unwrap_or(defaults.workers),
        latency_budget: (latency_budget_ms > 0.0)
            .then(|| Duration::from_secs_f64(latency_budget_ms * 1e-3)),
        ..defaults
    })
}

/// Run `diagnose` until SIGINT/SIGTERM; prints the final counters (JSON) on stderr.
pub fn diagnose(args: &DiagnoseArgs) -> anyhow::Result<()> {
    let config = Arc::new(super::load_config(&args.config)?);
    let model = Arc::new(super::replay::load_model(&args.model)?);
    if !(args.idle_timeout_s >= 0.0 && args.idle_timeout_s.is_finite()) || args.max_plants == 0 {
        bail!(
            "--idle-timeout-s {} must be finite and >= 0 (0 = never), --max-plants {} at least 1",
            args.idle_timeout_s,
            args.max_plants
        );
    }
    if !(args.history_timeout_ms >= 0.0 && args.history_timeout_ms.is_finite()) {
        bail!(
            "--history-timeout-ms {}: give a time >= 0 (0 = no history queries)",
            args.history_timeout_ms
        );
    }
    let opts = DiagnoserOptions {
        max_plants: args.max_plants,
        age_from_publication: !args.age_from_arrival,
        history_timeout: (args.history_timeout_ms > 0.0)
            .then(|| Duration::from_secs_f64(args.history_timeout_ms * 1e-3)),
        idle_timeout: (args.idle_timeout_s > 0.0)
            .then(|| Duration::from_secs_f64(args.idle_timeout_s)),
        http: args.http,
        ..diagnoser_options(
            &args.zenoh.prefix,
            &args.id,
            args.queue,
            args.workers,
            args.latency_budget_ms,
        )?
    };
    runtime()?.block_on(async {
        let session = session::open(&args.zenoh.session_options()).await?;
        let cancel = CancellationToken::new();
        cancel_on_signal(&cancel);
        let status = run_diagnoser(session.clone(), config, model, opts, cancel).await;
        let _ = session.close().await;
        let status = status?;
        eprintln!("{}", serde_json::to_string(&status)?);
        Ok(())
    })
}

/// Arguments of `inject`.
#[derive(Debug, Args)]
pub struct InjectArgs {
    /// Plant name.
    #[arg(long)]
    plant: String,
    /// Fault direction.
    #[arg(long)]
    direction: Option<String>,
    /// Fault magnitude.
    #[arg(long, allow_hyphen_values = true)]
    delta: Option<String>,
    /// Clear the fault after this many samples.
    #[arg(long)]
    duration_samples: Option<u64>,
    /// Clear faults (all, or --direction only).
    #[arg(long)]
    clear: bool,
    /// Send this JSON as the command instead (for testing the plant's checks).
    #[arg(long, conflicts_with_all = ["direction", "delta", "duration_samples", "clear"])]
    raw: Option<String>,
    /// How long to wait for the plant's answer.
    #[arg(long, default_value_t = 5000)]
    timeout_ms: u64,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

/// Run `inject`: print the ack (exit 0) or the plant's reason (exit 1).
pub fn inject(args: &InjectArgs) -> anyhow::Result<()> {
    check_prefix(&args.zenoh.prefix)?;
    check_name("plant", &args.plant)?;
    let command = FaultCommand {
        direction: args.direction.clone(),
        delta: args.delta.as_deref().map(DeltaValue::from_text),
        duration_samples: args.duration_samples,
        clear: args.clear,
        ..FaultCommand::default()
    };
    let timeout = Duration::from_millis(args.timeout_ms);
    runtime()?.block_on(async {
        let session = session::open(&args.zenoh.session_options()).await?;
        let client = Client::new(session.clone(), &args.zenoh.prefix)?;
        let answer = match &args.raw {
            Some(raw) => {
                client
                    .inject_raw(&args.plant, raw.clone().into_bytes(), timeout)
                    .await
            }
            None => client.inject(&args.plant, &command, timeout).await,
        };
        let _ = session.close().await;
        match answer {
            Ok(ack) => {
                println!("{}", serde_json::to_string(&ack)?);
                Ok(())
            }
            Err(QueryError::Refused { reason, .. }) => {
                bail!("plant {} refused: {reason}", args.plant)
            }
            Err(QueryError::NoAnswer { key, timeout_ms }) => {
                bail!("no plant answered on {key} within {timeout_ms} ms")
            }
            Err(e) => Err(e.into()),
        }
    })
}
