//! `markov-fdi demo`: the whole mission in one process on an embedded zenoh peer bound to
//! loopback — a simulated plant, the diagnoser, a fault schedule in the spirit of eq. 27
//! with stable magnitudes — ending with a table of what was detected and estimated, and
//! a report (the run as JSON lines with its truth, SVG figures, a page) in `--report`.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use clap::Args;
use tokio_util::sync::CancellationToken;

use markov_fdi::config::{Config, PAPER_TOML};
use markov_fdi::estimator::model_file::FaultModel;
use markov_fdi::message::{
    Alarm, DiagnoserStatus, Estimate, HealthState, PlantCounters, PlantStatus, Schema, Truth,
};
use markov_fdi::numeric::sim::ScheduledFault;
use markov_fdi::offline::report::{ReportOptions, Run};
use markov_fdi::offline::training::train::train_model;
use markov_fdi::service::client::{Client, Event, Watch};
use markov_fdi::service::diagnoser::{DiagnoserOptions, run_diagnoser};
use markov_fdi::service::plant::{PlantOptions, run_plant};
use markov_fdi::service::session;
use markov_fdi::service::shutdown::cancel_on_signal;

use super::net::runtime;
use super::zargs::ZenohArgs;

/// Arguments of `demo`.
#[derive(Debug, Args)]
pub struct DemoArgs {
    /// markov-fdi configuration (default: the built-in paper benchmark).
    #[arg(long)]
    config: Option<PathBuf>,
    /// A model file to load instead of training one.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Plant rate in samples per second; 0 = as fast as possible.
    #[arg(long, default_value_t = 400.0, value_parser = super::args::non_negative_f64)]
    rate_hz: f64,
    /// Samples per fault segment.
    #[arg(long, default_value_t = 200)]
    segment: u64,
    /// Directory for the report: run.jsonl (estimates, alarms, the fault schedule as
    /// truth lines), the SVG figures and index.html.
    #[arg(long, default_value = "target/demo-report")]
    report: PathBuf,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

/// One row of the final table.
struct Segment {
    start: u64,
    end: u64,
    delta: f64,
}

/// What the demo saw of one estimate.
struct Row {
    state: Option<HealthState>,
    delta_model: Option<f64>,
    delta_ann: Option<f64>,
}

#[derive(Default)]
struct Seen {
    rows: BTreeMap<u64, Row>,
    /// Every estimate and alarm as received, for the report.
    estimates: Vec<Estimate>,
    alarms: Vec<Alarm>,
}

/// The demo's fault plan along `direction`: δ = 0, 0.2, 0.35, 0 (stable magnitudes,
/// eq. 27's shape), segments of `segment` samples but at least two windows long.
fn plan(config: &Config, direction: &str, segment: u64) -> anyhow::Result<Vec<Segment>> {
    let seg = segment.max(2 * config.ident().window_len() as u64);
    let segments: Vec<Segment> = [0.0, 0.2, 0.35, 0.0]
        .iter()
        .enumerate()
        .map(|(i, &delta)| Segment {
            start: i as u64 * seg,
            end: (i as u64 + 1) * seg,
            delta,
        })
        .collect();
    for s in &segments {
        config.check_delta(direction, s.delta)?;
    }
    Ok(segments)
}

/// The segments with δ ≠ 0 as the plant's fault schedule.
fn schedule(segments: &[Segment], direction: &str) -> Vec<ScheduledFault> {
    segments
        .iter()
        .filter(|s| s.delta != 0.0)
        .map(|s| ScheduledFault {
            fault: direction.to_string(),
            start: s.start,
            end: Some(s.end),
            delta: s.delta,
        })
        .collect()
}

/// `--model`, or a model trained on the config (a second or so for the paper's).
fn model(args: &DemoArgs, config: &Config, direction: &str) -> anyhow::Result<FaultModel> {
    match &args.model {
        Some(p) => super::replay::load_model(p),
        None => {
            eprintln!("training the {direction} network and calibrating detection …");
            train_model(config, |_, _| {}).context("training failed")
        }
    }
}

/// Run `demo`.
pub fn demo(args: &DemoArgs) -> anyhow::Result<()> {
    let config = match &args.config {
        Some(p) => super::load_config(p)?,
        None => Config::from_toml(PAPER_TOML).context("built-in config")?,
    };
    let direction = config
        .faults()
        .first()
        .context("the config has no [[fault]] direction")?
        .direction
        .name
        .clone();
    let segments = plan(&config, &direction, args.segment)?;
    let config = config.with_schedule(schedule(&segments, &direction))?;
    let total = segments.last().map_or(0, |s| s.end);
    let t0 = Instant::now();
    let model = model(args, &config, &direction)?;
    eprintln!(
        "model ready in {:.1} s; plant '{}' runs {total} samples at {} Hz: {}",
        t0.elapsed().as_secs_f64(),
        config.name(),
        args.rate_hz,
        segments
            .iter()
            .map(|s| format!("delta={} on [{}, {})", s.delta, s.start, s.end))
            .collect::<Vec<_>>()
            .join(", ")
    );
    let config = Arc::new(config);
    let model = Arc::new(model);
    let (seen, plant_status, diag_status) =
        runtime()?.block_on(run(args, config.clone(), model.clone(), total))?;
    print_table(&segments, &seen, config.ident().window_len() as u64);
    // The final status lists every plant the diagnoser saw; an absent plant saw nothing.
    let counters: PlantCounters = diag_status
        .plants
        .as_ref()
        .and_then(|p| p.get(config.name()))
        .cloned()
        .unwrap_or_default();
    println!(
        "\nsamples: published {}, received {}, processed {}, identified {}, rejected {:?}",
        plant_status.published,
        counters.counts.received,
        counters.counts.processed,
        counters.counts.identified,
        counters.counts.rejected
    );
    println!("total time {:.1} s", t0.elapsed().as_secs_f64());
    // A demo that saw nothing has no run to report (the check below says why).
    if seen.estimates.is_empty() {
        eprintln!("demo: no estimates, no report");
    } else {
        let page = write_report(
            args,
            &config,
            &model,
            &segments,
            &direction,
            seen.estimates,
            seen.alarms,
        )?;
        println!("report: {}", page.display());
    }
    if seen.rows.len() as u64 != total || counters.counts.processed != plant_status.published {
        bail!(
            "the demo lost samples: {} published, {} estimates seen",
            plant_status.published,
            seen.rows.len()
        );
    }
    Ok(())
}

/// The demo on zenoh: the diagnoser and the plant on one session, watched until every
/// one of the `total` samples has its estimate (or SIGINT, or 50 s); returns what was
/// seen and both final statuses.
async fn run(
    args: &DemoArgs,
    config: Arc<Config>,
    model: Arc<FaultModel>,
    total: u64,
) -> anyhow::Result<(Seen, PlantStatus, DiagnoserStatus)> {
    let prefix = args.zenoh.prefix.clone();
    let name = config.name().to_string();
    let session = session::open(&args.zenoh.session_options()).await?;
    let mut watch = Client::new(session.clone(), &prefix)?.watch(&name).await?;
    let cancel = CancellationToken::new();
    let diag_cancel = CancellationToken::new();
    let diag = tokio::spawn(run_diagnoser(
        session.clone(),
        config.clone(),
        model,
        DiagnoserOptions {
            prefix: prefix.clone(),
            id: "demo".into(),
            // The demo shows every sample's estimate: no shedding on a busy machine.
            latency_budget: None,
            ..DiagnoserOptions::default()
        },
        diag_cancel.clone(),
    ));
    let plant = tokio::spawn(run_plant(
        session.clone(),
        name,
        (*config).clone(),
        config.seed(),
        PlantOptions {
            prefix,
            rate_hz: (args.rate_hz > 0.0).then_some(args.rate_hz),
            samples: Some(total),
            wait_for_subscriber: true,
            publish_truth: true,
            history: markov_fdi::service::plant::default_history(&config),
        },
        cancel.clone(),
    ));
    let signal = cancel_on_signal(&cancel);
    let mut seen = Seen::default();
    seen.collect(&mut watch, &cancel, total).await?;
    let plant_status = plant.await.context("plant task")??;
    diag_cancel.cancel();
    let diag_status = diag.await.context("diagnoser task")??;
    signal.abort();
    let _ = session.close().await;
    Ok((seen, plant_status, diag_status))
}

impl Seen {
    /// Take events until `total` samples have their estimate, `cancel` fires, the watch
    /// ends or 50 s pass.
    ///
    /// # Errors
    /// An unreadable message.
    async fn collect(
        &mut self,
        watch: &mut Watch,
        cancel: &CancellationToken,
        total: u64,
    ) -> anyhow::Result<()> {
        let deadline = tokio::time::Instant::now() + Duration::from_secs(50);
        while (self.rows.len() as u64) < total {
            let event = tokio::select! {
                _ = cancel.cancelled() => break,
                _ = tokio::time::sleep_until(deadline) => {
                    eprintln!("demo: stopped waiting after 50 s");
                    break;
                }
                e = watch.next() => match e {
                    Some(e) => e,
                    None => break,
                },
            };
            self.take(event)?;
        }
        Ok(())
    }

    /// Keep one event (an alarm is also printed).
    fn take(&mut self, event: Event) -> anyhow::Result<()> {
        match event {
            Event::Alarm { alarm, .. } => {
                if let Some(from) = alarm.from {
                    eprintln!(
                        "  k={:<5} {} -> {}  (direction {}, delta_model {})",
                        alarm.k,
                        from.as_str(),
                        alarm.to.map_or("-", |s| s.as_str()),
                        alarm.direction.as_deref().unwrap_or("-"),
                        alarm.delta_model.map_or("-".into(), |x| format!("{x:.4}")),
                    );
                }
                self.alarms.push(*alarm);
            }
            Event::Estimates { estimates, .. } => {
                for e in &estimates {
                    self.rows.insert(
                        e.k,
                        Row {
                            state: e.state,
                            delta_model: e.delta_model,
                            delta_ann: e.delta_ann,
                        },
                    );
                }
                self.estimates.extend(estimates);
            }
            // (Not subscribed: the demo writes its schedule's truth itself.)
            Event::Truth { .. } => {}
            Event::Unreadable { key, reason } => {
                bail!("unreadable message on {key}: {reason}");
            }
        }
        Ok(())
    }
}

/// Write run.jsonl (the schedule as truth lines, the estimates, the alarms) and the
/// report of it into `args.report`; returns the page.
fn write_report(
    args: &DemoArgs,
    config: &Config,
    model: &FaultModel,
    segments: &[Segment],
    direction: &str,
    estimates: Vec<Estimate>,
    alarms: Vec<Alarm>,
) -> anyhow::Result<PathBuf> {
    let truth = segments
        .iter()
        .map(|s| Truth {
            schema: Schema,
            k: s.start,
            deltas: BTreeMap::from([(direction.to_string(), s.delta)]),
        })
        .collect();
    let text = Run {
        plant: Some(config.name().to_string()),
        estimates,
        alarms,
        truth,
        ..Run::default()
    }
    .to_jsonl();
    // Read back as `markov-fdi report --from` would: the figures are those of the file.
    let run = Run::parse(&text, None).context("the demo's own run")?;
    std::fs::create_dir_all(&args.report)
        .with_context(|| format!("cannot make {}", args.report.display()))?;
    let path = args.report.join("run.jsonl");
    std::fs::write(&path, text).with_context(|| format!("cannot write {}", path.display()))?;
    super::report::write_report(
        &run,
        config,
        Some(model),
        ReportOptions::default(),
        &args.report,
    )
}

fn print_table(segments: &[Segment], seen: &Seen, t_window: u64) {
    println!(
        "\n| segment | true delta | delta_model (mean ± sd) | delta_ann (mean ± sd) | detected at | settled at | false alarms |"
    );
    println!("|---|---|---|---|---|---|---|");
    for (i, s) in segments.iter().enumerate() {
        // The settled part: from T − 1 samples after the change to the end.
        let settle_from = if i == 0 {
            t_window - 1
        } else {
            s.start + t_window - 1
        };
        let settled: Vec<_> = seen
            .rows
            .range(settle_from..s.end)
            .map(|(_, v)| v)
            .collect();
        let stats = |f: &dyn Fn(&Row) -> Option<f64>| {
            let xs: Vec<f64> = settled.iter().filter_map(|v| f(v)).collect();
            if xs.is_empty() {
                return "-".to_string();
            }
            let mean = xs.iter().sum::<f64>() / xs.len() as f64;
            let sd = (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / xs.len() as f64).sqrt();
            format!("{mean:.6} ± {sd:.1e}")
        };
        let dm = stats(&|v| v.delta_model);
        let da = stats(&|v| v.delta_ann);
        let detected = if i == 0 {
            "-".to_string()
        } else {
            seen.rows
                .range(s.start + 1..s.end)
                .find(|(_, v)| v.state != Some(HealthState::Healthy))
                .map_or("not detected".into(), |(k, _)| {
                    format!("k={k} (+{})", k - s.start)
                })
        };
        // Settled: the first k after which |delta_model − delta| ≤ 0.01 for the rest of the segment.
        let mut settled_at = None;
        for (k, v) in seen.rows.range(s.start..s.end).rev() {
            match v.delta_model {
                Some(d) if (d - s.delta).abs() <= 0.01 => settled_at = Some(*k),
                _ => break,
            }
        }
        let settled_at = settled_at.map_or("never".into(), |k| format!("k={k} (+{})", k - s.start));
        // False alarms: non-healthy windows where the plant is healthy and the window holds no change.
        let false_alarms = if s.delta == 0.0 {
            let from = if i == 0 { 0 } else { s.start + t_window - 1 };
            seen.rows
                .range(from..s.end)
                .filter(|(_, v)| v.state.is_some_and(|st| st != HealthState::Healthy))
                .count()
                .to_string()
        } else {
            "-".into()
        };
        println!(
            "| [{}, {}) | {} | {dm} | {da} | {detected} | {settled_at} | {false_alarms} |",
            s.start, s.end, s.delta
        );
    }
}
