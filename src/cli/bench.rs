//! `markov-fdi bench`: a load generator in the manner of redis-benchmark. P simulated
//! plants at R Hz publish over zenoh into a diagnoser — a running `markov-fdi diagnose`
//! reached with the zenoh flags, or (`--in-process`) one the bench starts on its own
//! session listening on tcp/127.0.0.1 — for a fixed duration; the bench prints the
//! offered and sustained rates, the latency from publication to estimate, the samples
//! lost, and the diagnoser's CPU per sample and memory (from its status queryable,
//! queried before and after). `--sweep` and `--find-knee` repeat it over rates.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, bail};
use clap::{Args, ValueEnum};
use markov_fdi::message::DiagnoserStatus;
use markov_fdi::service::client::Client;
use serde::Serialize;
use tokio_util::sync::CancellationToken;

use markov_fdi::config::{Config, PAPER_TOML};
use markov_fdi::estimator::model_file::FaultModel;
use markov_fdi::offline::training::train::train_model;
use markov_fdi::service::diagnoser::run_diagnoser;
use markov_fdi::service::keys::Name;
use markov_fdi::service::loadgen::{LoadOptions, LoadReport, WireForm, run_load, time_push};
use markov_fdi::service::session::{self, SessionOptions};

use super::args;
use super::net::{DiagnoserArgs, runtime};
use super::zargs::ZenohArgs;

/// Payload form of the generated samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Encoding {
    /// JSON: one sample per message with --batch 1 (the default form), else JSON batches.
    Json,
    /// Binary batches (application/octet-stream;markov-fdi/io/1).
    Binary,
}

/// Arguments of `bench`.
#[derive(Debug, Args)]
pub struct BenchArgs {
    /// markov-fdi configuration of the plants (default: the built-in paper benchmark).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Model file (default: train one from the config, about a second for the paper).
    #[arg(long)]
    model: Option<PathBuf>,
    /// Plants.
    #[arg(long, default_value_t = 100, value_parser = args::at_least_one)]
    plants: usize,
    /// Samples per second per plant.
    #[arg(long, default_value_t = 100.0, value_parser = args::positive_f64)]
    rate_hz: f64,
    /// Seconds of publishing per trial.
    #[arg(long, default_value = "10", value_parser = args::positive_seconds)]
    duration_s: Duration,
    /// Seconds to wait after publishing for the last estimates (then the rest is lost).
    #[arg(long, default_value = "3", value_parser = args::seconds)]
    grace_s: Duration,
    /// Samples per message (1 with json = one sample per message, the default form).
    #[arg(long, default_value_t = 1, value_parser = args::at_least_one)]
    batch: usize,
    /// Payload form.
    #[arg(long, value_enum, default_value_t = Encoding::Json)]
    encoding: Encoding,
    /// Start the diagnoser in this process, on its own zenoh session on tcp/127.0.0.1.
    #[arg(long)]
    in_process: bool,
    #[command(flatten)]
    diagnoser: DiagnoserArgs,
    /// Rates per plant to run in turn, e.g. 100,200,400 (instead of --rate-hz).
    #[arg(long, value_delimiter = ',', value_parser = args::positive_f64)]
    sweep: Vec<f64>,
    /// Double the rate from --rate-hz until a trial breaks, then bisect 3 times.
    #[arg(long, conflicts_with = "sweep")]
    find_knee: bool,
    /// A trial breaks when its p99 latency exceeds this (ms), a sample is lost, or the
    /// generator falls more than 5 % behind its schedule.
    #[arg(long, default_value_t = 10.0, value_parser = args::positive_f64)]
    max_p99_ms: f64,
    /// Skip timing Estimator::push alone before the load.
    #[arg(long)]
    no_push_timing: bool,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

/// The diagnoser's view of one trial (from its status before and after).
#[derive(Debug, Clone, Default, Serialize)]
struct DiagnoserView {
    /// CPU seconds the diagnoser process used during the trial.
    cpu_s: Option<f64>,
    /// That per sample it processed (µs).
    cpu_us_per_sample: Option<f64>,
    /// Of that, time inside Estimator::push (the diagnoser's own measure, µs/sample).
    push_us_per_sample: Option<f64>,
    /// CPU per sample outside push: cpu_us_per_sample − push_us_per_sample.
    outside_push_us_per_sample: Option<f64>,
    /// Resident memory before and after the trial (bytes).
    rss_bytes_before: Option<u64>,
    rss_bytes: Option<u64>,
    /// Plants of this trial the diagnoser knows.
    plants: u64,
    /// Samples of this trial it received, processed, rejected.
    received: u64,
    processed: u64,
    rejected: u64,
    /// Of the processed, estimates the diagnoser could not publish (its outbox was full:
    /// this generator read its estimates too slowly).
    unsent: u64,
    /// published = received = processed + rejected.
    accounted: bool,
    /// Alarms the diagnoser published for this trial's plants.
    alarms: u64,
    /// Entries it wrote to its journal during the trial (with `--journal`).
    journal_written: Option<u64>,
    /// Journal writes that failed during the trial.
    journal_failures: Option<u64>,
}

#[derive(Debug, Clone, Serialize)]
struct Trial {
    #[serde(flatten)]
    load: LoadReport,
    diagnoser: DiagnoserView,
    /// Whether the trial kept up (no loss, p99 within bound, generator on schedule).
    ok: bool,
    /// Why not.
    broke: Option<String>,
}

#[derive(Debug, Serialize)]
struct Report {
    mode: &'static str,
    encoding: &'static str,
    workers: Option<usize>,
    /// Estimator::push alone, µs per sample (min, median of 5 rounds).
    push_us_min: Option<f64>,
    push_us_median: Option<f64>,
    trials: Vec<Trial>,
    /// Highest total rate (samples/s) of a trial that kept up, with --find-knee / --sweep.
    knee_per_s: Option<f64>,
}

/// Run `bench`.
pub fn bench(args: &BenchArgs) -> anyhow::Result<()> {
    let config = match &args.config {
        Some(p) => super::load_config(p)?,
        None => Config::from_toml(PAPER_TOML).context("built-in config")?,
    };
    let model = match &args.model {
        Some(p) => super::replay::load_model(p)?,
        None => {
            if !args.json {
                eprintln!("training a model for the config (use --model to skip)…");
            }
            train_model(&config, |_, _| {}).context("training the model")?
        }
    };
    let push = if args.no_push_timing {
        None
    } else {
        Some(time_push(&config, &model, Duration::from_millis(200))?)
    };
    let rt = runtime()?;
    rt.block_on(run(args, config, model, push))
}

impl BenchArgs {
    /// The load of one trial at `rate` Hz per plant, on plants named `names` + index.
    fn load_options(&self, names: Name, rate: f64) -> LoadOptions {
        LoadOptions {
            prefix: self.zenoh.prefix.clone(),
            names,
            plants: self.plants,
            rate_hz: rate,
            batch: self.batch,
            form: match self.encoding {
                Encoding::Json => WireForm::Json,
                Encoding::Binary => WireForm::Binary,
            },
            duration: self.duration_s,
            grace: self.grace_s,
            seed: 1,
        }
    }

    /// The payload form's name in the report.
    fn encoding_name(&self) -> &'static str {
        match (self.encoding, self.batch) {
            (Encoding::Json, 1) => "json",
            (Encoding::Json, _) => "json-batch",
            (Encoding::Binary, _) => "binary-batch",
        }
    }
}

/// A diagnoser the bench started itself (`--in-process`), on a session of its own.
struct InProcess {
    task: tokio::task::JoinHandle<Result<DiagnoserStatus, markov_fdi::service::ServiceError>>,
    session: zenoh::Session,
}

impl InProcess {
    /// Start it listening on a free loopback port; returns it with the generator's
    /// session options (a client connected to that port).
    async fn start(
        args: &BenchArgs,
        config: &Config,
        model: &FaultModel,
        cancel: &CancellationToken,
    ) -> anyhow::Result<(Self, SessionOptions)> {
        let port = std::net::TcpListener::bind("127.0.0.1:0")?
            .local_addr()?
            .port();
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let session = session::open(&SessionOptions {
            listen: vec![endpoint.clone()],
            ..SessionOptions::default()
        })
        .await?;
        let task = tokio::spawn(run_diagnoser(
            session.clone(),
            Arc::new(config.clone()),
            Arc::new(model.clone()),
            args.diagnoser.options(&args.zenoh.prefix),
            cancel.clone(),
        ));
        let generator = SessionOptions {
            mode: Some("client".into()),
            connect: vec![endpoint],
            ..SessionOptions::default()
        };
        Ok((Self { task, session }, generator))
    }

    /// Wait for the diagnoser to end (after `cancel`), then close its session.
    async fn stop(self) -> anyhow::Result<()> {
        self.task.await.context("diagnoser task")??;
        let _ = self.session.close().await;
        Ok(())
    }
}

async fn run(
    args: &BenchArgs,
    config: Config,
    model: FaultModel,
    push: Option<(f64, f64)>,
) -> anyhow::Result<()> {
    let cancel = CancellationToken::new();
    let (diag, gen_opts) = if args.in_process {
        let (diag, opts) = InProcess::start(args, &config, &model, &cancel).await?;
        (Some(diag), opts)
    } else {
        (None, args.zenoh.session_options())
    };
    let s = session::open(&gen_opts).await?;
    let status = Status {
        client: Client::new(s.clone(), &args.zenoh.prefix)?,
        id: args.diagnoser.id.clone(),
    };
    status.wait_for_diagnoser().await?;
    let mut runner = Runner {
        s: &s,
        status: &status,
        config: &config,
        args,
        next: 0,
    };
    let trials = if args.find_knee {
        runner.find_knee().await?
    } else if args.sweep.is_empty() {
        runner.trials(&[args.rate_hz]).await?
    } else {
        runner.trials(&args.sweep).await?
    };
    let knee = trials
        .iter()
        .filter(|t| t.ok)
        .map(|t| t.load.offered_per_s)
        .fold(None, |a: Option<f64>, b| Some(a.map_or(b, |a| a.max(b))));
    let report = Report {
        mode: if args.in_process {
            "in-process"
        } else {
            "external"
        },
        encoding: args.encoding_name(),
        workers: args.diagnoser.workers,
        push_us_min: push.map(|p| p.0),
        push_us_median: push.map(|p| p.1),
        trials,
        knee_per_s: (args.find_knee || !args.sweep.is_empty())
            .then_some(knee)
            .flatten(),
    };
    let _ = s.close().await;
    cancel.cancel();
    if let Some(d) = diag {
        d.stop().await?;
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print_table(&report, args.in_process);
    }
    Ok(())
}

/// Runs the trials, each with plant names of its own.
struct Runner<'a> {
    s: &'a zenoh::Session,
    status: &'a Status,
    config: &'a Config,
    args: &'a BenchArgs,
    next: usize,
}

impl Runner<'_> {
    async fn trial(&mut self, rate: f64) -> anyhow::Result<Trial> {
        let names = Name::new(
            "plant name stem",
            &format!("b{}t{}p", std::process::id(), self.next),
        )?;
        self.next += 1;
        let opts = self.args.load_options(names, rate);
        let t = run_trial(self.s, self.status, self.config, &opts, self.args).await?;
        print_progress(self.args, &t);
        Ok(t)
    }

    /// One trial per rate, in turn.
    async fn trials(&mut self, rates: &[f64]) -> anyhow::Result<Vec<Trial>> {
        let mut trials = Vec::new();
        for &r in rates {
            trials.push(self.trial(r).await?);
        }
        Ok(trials)
    }

    /// `--find-knee`: double the rate from --rate-hz until a trial breaks (12 at most),
    /// then bisect between the last good and the first bad rate 3 times.
    async fn find_knee(&mut self) -> anyhow::Result<Vec<Trial>> {
        let mut trials = Vec::new();
        let mut rate = self.args.rate_hz;
        let mut good: Option<f64> = None;
        let mut bad: Option<f64> = None;
        for _ in 0..12 {
            let t = self.trial(rate).await?;
            let ok = t.ok;
            trials.push(t);
            if ok {
                good = Some(rate);
                rate *= 2.0;
            } else {
                bad = Some(rate);
                break;
            }
        }
        if let (Some(mut lo), Some(mut hi)) = (good, bad) {
            for _ in 0..3 {
                let mid = 0.5 * (lo + hi);
                let t = self.trial(mid).await?;
                if t.ok {
                    lo = mid;
                } else {
                    hi = mid;
                }
                trials.push(t);
            }
        }
        Ok(trials)
    }
}

/// The diagnoser's status queries.
struct Status {
    client: Client,
    id: Name,
}

impl Status {
    async fn wait_for_diagnoser(&self) -> anyhow::Result<()> {
        let deadline = tokio::time::Instant::now() + Duration::from_secs(20);
        loop {
            if self.get("plants=none").await.is_ok() {
                return Ok(());
            }
            if tokio::time::Instant::now() > deadline {
                bail!(
                    "no diagnoser '{}' answers (start one with `markov-fdi diagnose`, or use --in-process)",
                    self.id
                );
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    /// The status of the plants named `names` + index once it accounts for every one of
    /// the `published` samples, or as it stands after 2 s: the last counters may be
    /// updated just after the last estimate went out.
    async fn settled(&self, names: &str, published: u64) -> anyhow::Result<DiagnoserStatus> {
        let selector = format!("plants=none;plants_prefix={names}");
        let deadline = tokio::time::Instant::now() + Duration::from_secs(2);
        loop {
            let v = self.get(&selector).await?;
            let c = &v.totals.counts;
            let done = c.received == published && c.processed + c.rejected_total() == published;
            if done || tokio::time::Instant::now() > deadline {
                return Ok(v);
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }

    async fn get(&self, parameters: &str) -> anyhow::Result<DiagnoserStatus> {
        Ok(self
            .client
            .diagnoser_status(&self.id, parameters, Duration::from_secs(10))
            .await?)
    }
}

/// One trial: the status before, the load, the status once it accounts for the load.
async fn run_trial(
    s: &zenoh::Session,
    status: &Status,
    config: &Config,
    opts: &LoadOptions,
    args: &BenchArgs,
) -> anyhow::Result<Trial> {
    let before = status.get("plants=none").await?;
    let load = run_load(s, config, opts).await?;
    let after = status.settled(&opts.names, load.published).await?;
    let t = &after.totals;
    let rejected: u64 = t.counts.rejected_total();
    // CPU per sample: the process's CPU over the trial / all samples it processed in
    // that time (with an external diagnoser serving nobody else, this trial's).
    let cpu_s = before.cpu_s.zip(after.cpu_s).map(|(a, b)| b - a);
    let after_all = status.get("plants=none").await?;
    let done = after_all
        .totals
        .counts
        .processed
        .saturating_sub(before.totals.counts.processed);
    let push_s = Some(after_all.push_s - before.push_s);
    let per = |v: Option<f64>| v.filter(|_| done > 0).map(|c| c * 1e6 / done as f64);
    let journal = after_all.journal.as_ref().zip(before.journal.as_ref());
    let diagnoser = DiagnoserView {
        cpu_s,
        cpu_us_per_sample: per(cpu_s),
        push_us_per_sample: per(push_s),
        outside_push_us_per_sample: per(cpu_s.zip(push_s).map(|(c, p)| c - p)),
        rss_bytes_before: before.rss_bytes,
        rss_bytes: after.rss_bytes,
        plants: t.plants as u64,
        received: t.counts.received,
        processed: t.counts.processed,
        rejected,
        unsent: t.counts.unsent,
        accounted: t.counts.received == load.published
            && t.counts.processed + rejected == t.counts.received,
        alarms: t.counts.alarms,
        journal_written: journal.map(|(a, b)| a.written - b.written),
        journal_failures: journal.map(|(a, b)| a.failures - b.failures),
    };
    let broke = broke(&load, args.max_p99_ms);
    Ok(Trial {
        ok: broke.is_none(),
        broke,
        load,
        diagnoser,
    })
}

/// Why a trial did not keep up: a sample lost, p99 over `max_p99_ms`, or the generator
/// more than 5 % behind its schedule.
fn broke(load: &LoadReport, max_p99_ms: f64) -> Option<String> {
    if load.lost > 0 {
        Some(format!("{} samples lost", load.lost))
    } else if load.latency.p99_us > max_p99_ms * 1e3 {
        Some(format!(
            "p99 {:.2} ms > {} ms",
            load.latency.p99_us / 1e3,
            max_p99_ms
        ))
    } else if (load.published as f64) < 0.95 * load.scheduled as f64 {
        Some(format!(
            "generator behind: {} of {} samples published",
            load.published, load.scheduled
        ))
    } else {
        None
    }
}

fn print_progress(args: &BenchArgs, t: &Trial) {
    if !args.json {
        eprintln!(
            "rate {:>8.1} Hz x {} plants: sustained {:>9.0}/s, lost {}, p99 {:.2} ms{}",
            t.load.rate_hz,
            t.load.plants,
            t.load.sustained_per_s,
            t.load.lost,
            t.load.latency.p99_us / 1e3,
            t.broke
                .as_deref()
                .map_or(String::new(), |b| format!("  [broke: {b}]"))
        );
    }
}

fn print_table(r: &Report, in_process: bool) {
    println!("mode {}, encoding {}", r.mode, r.encoding);
    if let (Some(min), Some(med)) = (r.push_us_min, r.push_us_median) {
        println!(
            "Estimator::push alone, timed in the bench before the load: {min:.2} µs/sample (min), {med:.2} (median of 5)"
        );
    }
    println!(
        "| plants | rate Hz | batch | offered/s | published | estimated | sustained/s | lost | p50 ms | p99 ms | p99.9 ms | max ms | lag ms | {} µs/sample | of which push µs | outside push µs | gen. µs/sample | RSS MB | accounted |",
        if in_process {
            "process CPU"
        } else {
            "diagnoser CPU"
        }
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for t in &r.trials {
        let l = &t.load;
        let d = &t.diagnoser;
        let opt = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.2}"));
        let outside = d.outside_push_us_per_sample;
        let gen_us = l
            .generator_cpu_s
            .filter(|_| l.published > 0 && !in_process)
            .map(|c| c * 1e6 / l.published as f64);
        println!(
            "| {} | {} | {} | {:.0} | {} | {} | {:.0} | {} | {:.3} | {:.3} | {:.3} | {:.3} | {:.2} | {} | {} | {} | {} | {} | {} |",
            l.plants,
            l.rate_hz,
            l.batch,
            l.offered_per_s,
            l.published,
            l.estimated,
            l.sustained_per_s,
            l.lost,
            l.latency.p50_us / 1e3,
            l.latency.p99_us / 1e3,
            l.latency.p999_us / 1e3,
            l.latency.max_us / 1e3,
            l.max_lag_ms,
            opt(d.cpu_us_per_sample),
            opt(d.push_us_per_sample),
            opt(outside),
            opt(gen_us),
            d.rss_bytes
                .map_or("-".to_string(), |b| format!("{:.1}", b as f64 / 1048576.0)),
            if d.accounted { "yes" } else { "NO" },
        );
        if let Some(b) = &t.broke {
            println!("  broke: {b}");
        }
    }
    if let Some(k) = r.knee_per_s {
        println!("knee: {k:.0} samples/s (highest total rate that kept up)");
    }
}
