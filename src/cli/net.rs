//! The networked subcommands: `plant`, `diagnose`, `inject`, `watch`: their arguments
//! and what they print. The work is the library's ([`markov_fdi::service`]: the plants,
//! the diagnoser, the client, the runtime and its stop on SIGINT or SIGTERM).

use std::collections::HashMap;
use std::io::Write;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use clap::Args;
use tokio_util::sync::CancellationToken;

use markov_fdi::message::{DeltaValue, Estimate, FaultCommand};
use markov_fdi::service::client::{Client, Event, QueryError};
use markov_fdi::service::diagnoser::{DiagnoserOptions, run_diagnoser};
use markov_fdi::service::keys::{check_name, check_prefix};
use markov_fdi::service::plant::{PlantOptions, run_plants};
use markov_fdi::service::session;
use markov_fdi::service::shutdown::cancel_on_signal;

use super::zargs::ZenohArgs;

/// The runtime of a networked command.
pub fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    markov_fdi::service::shutdown::runtime().context("cannot start the tokio runtime")
}

/// Arguments of `plant`.
#[derive(Debug, Args)]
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
    };
    runtime()?.block_on(async {
        let session = session::open(&args.zenoh.session_options()).await?;
        let cancel = CancellationToken::new();
        cancel_on_signal(&cancel);
        let results = run_plants(&session, &names, &config, seed, &opts, &cancel).await;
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
    #[command(flatten)]
    zenoh: ZenohArgs,
}

/// The diagnoser's options from the command line (`diagnose`, `bench --in-process`).
pub fn diagnoser_options(
    prefix: &str,
    id: &str,
    queue: usize,
    workers: Option<usize>,
) -> DiagnoserOptions {
    let defaults = DiagnoserOptions::default();
    DiagnoserOptions {
        prefix: prefix.to_string(),
        id: id.to_string(),
        queue_capacity: queue,
        workers: workers.unwrap_or(defaults.workers),
        ..defaults
    }
}

/// Run `diagnose` until SIGINT/SIGTERM; prints the final counters (JSON) on stderr.
pub fn diagnose(args: &DiagnoseArgs) -> anyhow::Result<()> {
    let config = Arc::new(super::load_config(&args.config)?);
    let model = Arc::new(super::replay::load_model(&args.model)?);
    let opts = diagnoser_options(&args.zenoh.prefix, &args.id, args.queue, args.workers);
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

/// Arguments of `watch`.
#[derive(Debug, Args)]
pub struct WatchArgs {
    /// Plant to watch (default: all).
    #[arg(long, default_value = "*")]
    plant: String,
    /// Also write every estimate and alarm as JSON lines to this file.
    #[arg(long)]
    record: Option<PathBuf>,
    /// Stop after this many estimates.
    #[arg(long)]
    count: Option<u64>,
    /// Stop after this long.
    #[arg(long)]
    duration_ms: Option<u64>,
    /// Seconds between live lines per plant.
    #[arg(long, default_value_t = 0.5)]
    every_s: f64,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

/// Run `watch`.
pub fn watch(args: &WatchArgs) -> anyhow::Result<()> {
    check_prefix(&args.zenoh.prefix)?;
    if args.plant != "*" {
        check_name("plant", &args.plant)?;
    }
    let mut record = match &args.record {
        Some(p) => Some(std::io::BufWriter::new(
            std::fs::File::create(p).with_context(|| format!("cannot create {}", p.display()))?,
        )),
        None => None,
    };
    let every = Duration::from_secs_f64(args.every_s.max(0.0));
    runtime()?.block_on(async {
        let session = session::open(&args.zenoh.session_options()).await?;
        let client = Client::new(session.clone(), &args.zenoh.prefix)?;
        let mut watch = client.watch(&args.plant).await?;
        let cancel = CancellationToken::new();
        cancel_on_signal(&cancel);
        let deadline = args
            .duration_ms
            .map(|ms| tokio::time::Instant::now() + Duration::from_millis(ms));
        let mut last_line: HashMap<String, Instant> = HashMap::new();
        let mut seen = 0u64;
        let mut stdout = std::io::stdout();
        'events: loop {
            let sleep = async {
                match deadline {
                    Some(d) => tokio::time::sleep_until(d).await,
                    None => std::future::pending().await,
                }
            };
            let event = tokio::select! {
                _ = cancel.cancelled() => break,
                _ = sleep => break,
                e = watch.next() => match e {
                    Some(e) => e,
                    None => break,
                },
            };
            match event {
                Event::Alarm { key, alarm, .. } => {
                    let text = serde_json::to_string(&alarm)?;
                    writeln!(stdout, "ALARM {key} {text}")?;
                    if let Some(r) = record.as_mut() {
                        writeln!(
                            r,
                            "{{\"key\":{},\"alarm\":{text}}}",
                            serde_json::to_string(&key)?
                        )?;
                    }
                }
                Event::Unreadable { key, reason } => {
                    tracing::warn!(%key, %reason, "unreadable message");
                    eprintln!("watch: unreadable message on {key}: {reason}");
                }
                // A batch of samples is answered with an array of estimates: one
                // recorded line and one count per estimate either way.
                Event::Estimates {
                    plant,
                    key,
                    estimates,
                } => {
                    for e in &estimates {
                        seen += 1;
                        if let Some(r) = record.as_mut() {
                            writeln!(
                                r,
                                "{{\"key\":{},\"estimate\":{}}}",
                                serde_json::to_string(&key)?,
                                serde_json::to_string(e)?
                            )?;
                        }
                        if last_line.get(&plant).is_none_or(|t| t.elapsed() >= every) {
                            last_line.insert(plant.clone(), Instant::now());
                            writeln!(stdout, "{}", live_line(&plant, e))?;
                        }
                        if args.count.is_some_and(|n| seen >= n) {
                            break 'events;
                        }
                    }
                }
            }
        }
        if let Some(r) = record.as_mut() {
            r.flush()?;
        }
        let _ = session.close().await;
        Ok(())
    })
}

/// One live line of `watch`.
fn live_line(plant: &str, e: &Estimate) -> String {
    let signed = |x: Option<f64>| x.map_or("-".to_string(), |x| format!("{x:+.4}"));
    let small = |x: Option<f64>| x.map_or("-".to_string(), |x| format!("{x:.1e}"));
    format!(
        "{plant:<12} k={:<8} {:<9} dir={:<8} delta_model={} ±{} delta_ann={} cons={}",
        e.k,
        e.state.map_or("-", |s| s.as_str()),
        e.direction.as_deref().unwrap_or("-"),
        signed(e.delta_model),
        small(e.delta_model_stderr),
        signed(e.delta_ann),
        small(e.consistency),
    )
}
