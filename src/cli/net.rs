//! The networked subcommands: `plant`, `diagnose`, `inject`, `watch`. Each builds a
//! multi-threaded tokio runtime (zenoh needs one), opens its session, and stops cleanly
//! on SIGINT or SIGTERM.

use std::io::Write;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, bail};
use clap::Args;
use tokio_util::sync::CancellationToken;

use markov_fdi::service::diagnoser::{DiagnoserOptions, run_diagnoser};
use markov_fdi::service::keys::{PlantKeys, check_name, check_prefix};
use markov_fdi::service::plant::{PlantOptions, run_plant};
use markov_fdi::service::session;

use super::zargs::ZenohArgs;

/// A runtime for one networked command.
pub fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("cannot start the tokio runtime")
}

/// Resolves on SIGINT or SIGTERM.
pub async fn shutdown_signal() {
    let ctrl_c = tokio::signal::ctrl_c();
    #[cfg(unix)]
    {
        let mut term =
            match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
                Ok(s) => s,
                Err(e) => {
                    tracing::warn!(error = %e, "no SIGTERM handler");
                    let _ = ctrl_c.await;
                    return;
                }
            };
        tokio::select! {
            _ = ctrl_c => {}
            _ = term.recv() => {}
        }
    }
    #[cfg(not(unix))]
    {
        let _ = ctrl_c.await;
    }
}

/// Cancel `token` on SIGINT/SIGTERM.
fn cancel_on_signal(token: &CancellationToken) {
    let token = token.clone();
    tokio::spawn(async move {
        shutdown_signal().await;
        tracing::info!("shutting down");
        token.cancel();
    });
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
    let base = args.name.clone().unwrap_or_else(|| config.name.clone());
    let names: Vec<String> = if args.count <= 1 {
        vec![base]
    } else {
        (0..args.count).map(|i| format!("{base}-{i:02}")).collect()
    };
    for n in &names {
        check_name("plant", n)?;
    }
    let seed = args.seed.unwrap_or(config.seed);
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
        let mut tasks = Vec::new();
        for (i, name) in names.into_iter().enumerate() {
            let fut = run_plant(
                session.clone(),
                name,
                config.clone(),
                seed.wrapping_add(i as u64),
                opts.clone(),
                cancel.clone(),
            );
            tasks.push(tokio::spawn(fut));
        }
        let mut failed = None;
        for t in tasks {
            match t.await {
                Ok(Ok(status)) => eprintln!("{}", serde_json::to_string(&status)?),
                Ok(Err(e)) => failed = Some(anyhow::Error::from(e)),
                Err(e) => failed = Some(anyhow::anyhow!("plant task failed: {e}")),
            }
        }
        let _ = session.close().await;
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
    let payload = match &args.raw {
        Some(raw) => raw.clone(),
        None => {
            let mut cmd = serde_json::Map::new();
            if let Some(d) = &args.direction {
                cmd.insert("direction".into(), d.clone().into());
            }
            if let Some(delta) = &args.delta {
                // Numbers go as numbers; anything else (NaN, inf) as text, which the
                // plant refuses with its reason.
                let v = match delta.parse::<f64>() {
                    Ok(x) if x.is_finite() => serde_json::json!(x),
                    _ => serde_json::json!(delta),
                };
                cmd.insert("delta".into(), v);
            }
            if let Some(n) = args.duration_samples {
                cmd.insert("duration_samples".into(), n.into());
            }
            if args.clear {
                cmd.insert("clear".into(), true.into());
            }
            serde_json::Value::Object(cmd).to_string()
        }
    };
    let key = PlantKeys::new(&args.zenoh.prefix, &args.plant).control_fault();
    runtime()?.block_on(async {
        let session = session::open(&args.zenoh.session_options()).await?;
        let replies = session
            .get(&key)
            .payload(payload)
            .timeout(Duration::from_millis(args.timeout_ms))
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))
            .with_context(|| format!("query {key}"))?;
        let mut outcome = Err(anyhow::anyhow!(
            "no plant answered on {key} within {} ms",
            args.timeout_ms
        ));
        while let Ok(reply) = replies.recv_async().await {
            match reply.result() {
                Ok(sample) => {
                    let text = sample
                        .payload()
                        .try_to_string()
                        .unwrap_or_default()
                        .to_string();
                    println!("{text}");
                    outcome = Ok(());
                }
                Err(err) => {
                    let text = err
                        .payload()
                        .try_to_string()
                        .unwrap_or_default()
                        .to_string();
                    let reason = serde_json::from_str::<serde_json::Value>(&text)
                        .ok()
                        .and_then(|v| v["error"].as_str().map(str::to_string))
                        .unwrap_or(text);
                    outcome = Err(anyhow::anyhow!("plant {} refused: {reason}", args.plant));
                }
            }
        }
        let _ = session.close().await;
        outcome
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
    let prefix = args.zenoh.prefix.clone();
    let mut record = match &args.record {
        Some(p) => Some(std::io::BufWriter::new(
            std::fs::File::create(p).with_context(|| format!("cannot create {}", p.display()))?,
        )),
        None => None,
    };
    runtime()?.block_on(async {
        let session = session::open(&args.zenoh.session_options()).await?;
        let estimates = session
            .declare_subscriber(format!("{prefix}/{}/estimate", args.plant))
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        let alarms = session
            .declare_subscriber(format!("{prefix}/{}/alarm", args.plant))
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        let cancel = CancellationToken::new();
        cancel_on_signal(&cancel);
        let deadline = args.duration_ms.map(|ms| tokio::time::Instant::now() + Duration::from_millis(ms));
        let mut last_line: std::collections::HashMap<String, std::time::Instant> = Default::default();
        let mut seen = 0u64;
        let every = Duration::from_secs_f64(args.every_s.max(0.0));
        let mut stdout = std::io::stdout();
        loop {
            let sleep = async {
                match deadline {
                    Some(d) => tokio::time::sleep_until(d).await,
                    None => std::future::pending().await,
                }
            };
            tokio::select! {
                _ = cancel.cancelled() => break,
                _ = sleep => break,
                s = alarms.recv_async() => {
                    let Ok(s) = s else { break };
                    let key = s.key_expr().to_string();
                    let text = s.payload().try_to_string().unwrap_or_default().to_string();
                    writeln!(stdout, "ALARM {key} {text}")?;
                    if let Some(r) = record.as_mut() {
                        writeln!(r, "{{\"key\":{},\"alarm\":{text}}}", serde_json::to_string(&key)?)?;
                    }
                }
                s = estimates.recv_async() => {
                    let Ok(s) = s else { break };
                    let key = s.key_expr().to_string();
                    let text = s.payload().try_to_string().unwrap_or_default().to_string();
                    // A batch of samples is answered with an array of estimates: one
                    // recorded line and one count per estimate either way.
                    let parsed: serde_json::Value = serde_json::from_str(&text).unwrap_or_default();
                    let items: Vec<serde_json::Value> = match parsed {
                        serde_json::Value::Array(a) => a,
                        v => vec![v],
                    };
                    let plant = markov_fdi::service::keys::plant_of(&prefix, &key).unwrap_or("?").to_string();
                    let mut stop = false;
                    for v in &items {
                        seen += 1;
                        if let Some(r) = record.as_mut() {
                            writeln!(r, "{{\"key\":{},\"estimate\":{v}}}", serde_json::to_string(&key)?)?;
                        }
                        let due = last_line.get(&plant).is_none_or(|t| t.elapsed() >= every);
                        if due {
                            last_line.insert(plant.clone(), std::time::Instant::now());
                            let num = |f: &str| v[f].as_f64().map_or("-".to_string(), |x| format!("{x:+.4}"));
                            writeln!(
                                stdout,
                                "{plant:<12} k={:<8} {:<9} dir={:<8} delta_model={} ±{} delta_ann={} cons={}",
                                v["k"].as_u64().unwrap_or(0),
                                v["state"].as_str().unwrap_or("-"),
                                v["direction"].as_str().unwrap_or("-"),
                                num("delta_model"),
                                v["delta_model_stderr"].as_f64().map_or("-".to_string(), |x| format!("{x:.1e}")),
                                num("delta_ann"),
                                v["consistency"].as_f64().map_or("-".to_string(), |x| format!("{x:.1e}")),
                            )?;
                        }
                        if args.count.is_some_and(|n| seen >= n) {
                            stop = true;
                            break;
                        }
                    }
                    if stop {
                        break;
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
