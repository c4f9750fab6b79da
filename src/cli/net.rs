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

use markov_fdi::config::Config;
use markov_fdi::message::{DeltaValue, FaultCommand};
use markov_fdi::service::client::{Client, QueryError};
use markov_fdi::service::diagnoser::{DiagnoserOptions, run_diagnoser};
use markov_fdi::service::journal::{JournalOptions, Synchronous};
use markov_fdi::service::keys::{Name, Prefix};
use markov_fdi::service::plant::{PlantOptions, default_history, run_plants, run_recorded_plants};
use markov_fdi::service::session;
use markov_fdi::service::shutdown::cancel_on_signal;

use super::args;
use super::data_args::DataArgs;
use super::zargs::ZenohArgs;

/// The runtime of a networked command.
pub fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    markov_fdi::service::shutdown::runtime().context("cannot start the tokio runtime")
}

/// Arguments of `plant`.
#[derive(Debug, Args)]
#[command(mut_arg("data", |a| a.required(false).help(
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
    #[arg(long, value_parser = args::name)]
    name: Option<Name>,
    /// Number of plants to run (each with its own seed: seed + index).
    #[arg(long, default_value_t = 1, value_parser = args::at_least_one)]
    count: usize,
    /// Samples per second per plant; 0 = as fast as possible.
    #[arg(long, default_value_t = 100.0, value_parser = args::non_negative_f64)]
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

impl PlantArgs {
    /// The plant names: `--name` or the config's, and with `--count` N > 1 the names
    /// NAME-00 … (valid as NAME is: the suffix adds only `-` and digits).
    fn names(&self, config: &Config) -> Vec<String> {
        let base = self.name.as_deref().unwrap_or(config.name());
        if self.count <= 1 {
            vec![base.to_string()]
        } else {
            (0..self.count).map(|i| format!("{base}-{i:02}")).collect()
        }
    }

    /// The plants' options (`--rate-hz 0`: as fast as possible).
    fn options(&self, config: &Config) -> PlantOptions {
        PlantOptions {
            prefix: self.zenoh.prefix.clone(),
            rate_hz: (self.rate_hz > 0.0).then_some(self.rate_hz),
            samples: self.samples,
            wait_for_subscriber: !self.no_wait,
            publish_truth: !self.no_truth,
            history: self.history.unwrap_or(default_history(config)),
        }
    }
}

/// Run `plant`.
pub fn plant(args: &PlantArgs) -> anyhow::Result<()> {
    let config = super::load_config(&args.config)?;
    let names = args.names(&config);
    let seed = args.seed.unwrap_or(config.seed());
    let opts = args.options(&config);
    let data = match &args.data {
        Some(file) => {
            let path = &file.data;
            let (m, l) = (config.model().n_inputs(), config.model().n_outputs());
            let data = Arc::new(super::read_data(file, (m, l))?);
            // Built once here, so that a record that does not fit (or a schedule along
            // a direction a record cannot apply) is refused before zenoh starts.
            markov_fdi::offline::recorded::RecordedPlant::new(&config, data.clone(), false)
                .with_context(|| format!("cannot play {} as plant", path.display()))?;
            use markov_fdi::numeric::window::Samples;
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

/// The diagnoser's flags that `diagnose` and `bench` share (`bench` uses the last three
/// only with --in-process, when it starts the diagnoser itself).
#[derive(Debug, Args)]
pub struct DiagnoserArgs {
    /// Diagnoser id (its status and liveliness keys).
    #[arg(long, default_value = "diagnoser", value_parser = args::name)]
    pub id: Name,
    /// Worker threads (default: one per core).
    #[arg(long, value_parser = args::at_least_one)]
    pub workers: Option<usize>,
    /// Queue capacity per worker, in messages.
    #[arg(long, default_value_t = 1024, value_parser = args::at_least_one)]
    queue: usize,
    /// Shed messages that waited longer than this in a worker queue (the plant's window
    /// resets; 0 = no budget).
    #[arg(long, default_value = "100", value_parser = args::millis)]
    latency_budget_ms: Duration,
    /// This diagnoser's share of the prefix's plants relative to the other diagnosers'
    /// on it (plants are shared by rendezvous hashing over the live members).
    #[arg(long, default_value_t = 1.0, value_parser = args::positive_f64)]
    weight: f64,
    /// Serve every plant of the prefix, whatever other diagnosers on it serve (a hot
    /// standby), instead of sharing them.
    #[arg(long)]
    no_share: bool,
    /// Keep an alarm journal in this SQLite file (made if missing): every alarm is
    /// written to it before it is published, a restart continues the alarms it left
    /// active, and `<prefix>/<plant>/alarms` answers history from it.
    #[arg(long, value_name = "FILE")]
    journal: Option<PathBuf>,
    /// An fsync per journaled alarm, so that it survives a power loss too (~270 µs per
    /// alarm here, against ~13 µs; without it a committed alarm survives the process
    /// dying).
    #[arg(long, requires = "journal")]
    journal_full_sync: bool,
    /// Keep only the newest this many journal entries (~750 bytes each).
    #[arg(long, default_value_t = 100_000, value_parser = args::at_least_one_u64, requires = "journal")]
    journal_max_entries: u64,
    /// A hard quota on the journal file (MB): when it is full the oldest tenth goes.
    #[arg(long, value_parser = args::at_least_one_u64, requires = "journal")]
    journal_max_mb: Option<u64>,
    /// The longest shelve an operator may ask for (`markov-fdi shelve --for`).
    #[arg(long, default_value = "7d", value_parser = args::span)]
    max_shelve: Duration,
}

impl DiagnoserArgs {
    /// The diagnoser's options under `prefix`, the library's defaults for the rest.
    pub fn options(&self, prefix: &Prefix) -> DiagnoserOptions {
        let defaults = DiagnoserOptions::default();
        DiagnoserOptions {
            prefix: prefix.clone(),
            id: self.id.clone(),
            queue_capacity: self.queue,
            workers: self.workers.unwrap_or(defaults.workers),
            latency_budget: unless_zero(self.latency_budget_ms),
            weight: self.weight,
            share_plants: !self.no_share,
            journal: self.journal.as_ref().map(|path| JournalOptions {
                synchronous: if self.journal_full_sync {
                    Synchronous::Full
                } else {
                    Synchronous::Normal
                },
                max_entries: self.journal_max_entries,
                max_bytes: self.journal_max_mb.map(|mb| mb << 20),
                ..JournalOptions::at(path)
            }),
            max_shelve: self.max_shelve,
            ..defaults
        }
    }
}

/// `None` for a zero duration (the flags' "none" or "never").
fn unless_zero(d: Duration) -> Option<Duration> {
    (!d.is_zero()).then_some(d)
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
    #[command(flatten)]
    diagnoser: DiagnoserArgs,
    /// Most plants served at once; messages for new plants beyond it are refused
    /// (counted as refused_plants in the status).
    #[arg(long, default_value_t = 10_000, value_parser = args::at_least_one)]
    max_plants: usize,
    /// Evict a plant after this many seconds without a message (0 = never).
    #[arg(long, default_value = "600", value_parser = args::seconds)]
    idle_timeout_s: Duration,
    /// How long to wait for a plant's history when its samples come mid-stream (a
    /// restart, a gap); 0 = no history queries (cold starts: T − 1 samples to a full window).
    #[arg(long, default_value = "500", value_parser = args::millis)]
    history_timeout_ms: Duration,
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
    /// Let the dashboard's page acknowledge and shelve, for the operators of this file
    /// (`user:password` lines, as zenoh's dictionary; HTTP Basic credentials). Without
    /// it the page is read-only.
    #[arg(long, value_name = "FILE", requires = "http")]
    http_operators: Option<PathBuf>,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

impl From<&DiagnoseArgs> for DiagnoserOptions {
    /// The validated flags (each checked by its parser) as the diagnoser's options.
    fn from(args: &DiagnoseArgs) -> Self {
        DiagnoserOptions {
            max_plants: args.max_plants,
            age_from_publication: !args.age_from_arrival,
            history_timeout: unless_zero(args.history_timeout_ms),
            idle_timeout: unless_zero(args.idle_timeout_s),
            http: args.http,
            ..args.diagnoser.options(&args.zenoh.prefix)
        }
    }
}

/// Run `diagnose` until SIGINT/SIGTERM; prints the final counters (JSON) on stderr.
pub fn diagnose(args: &DiagnoseArgs) -> anyhow::Result<()> {
    let config = Arc::new(super::load_config(&args.config)?);
    let model = Arc::new(super::replay::load_model(&args.model)?);
    let mut opts = DiagnoserOptions::from(args);
    if let Some(path) = &args.http_operators {
        let operators = markov_fdi::service::http::Operators::from_file(path)
            .map_err(|e| anyhow::anyhow!("--http-operators {e}"))?;
        opts.http_operators = Some(Arc::new(operators));
    }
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
    #[arg(long, value_parser = args::name)]
    plant: Name,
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

/// Arguments of `router`.
#[derive(Debug, Args)]
pub struct RouterArgs {
    /// The default: a router listening on tcp/127.0.0.1:7447, as config/zenoh-router.json5
    /// (--listen to change the endpoint, --zenoh-config for a file of yours).
    #[command(flatten)]
    zenoh: ZenohArgs,
}

/// Run a zenoh router until SIGINT/SIGTERM: what plants, diagnosers and clients in
/// client mode connect to (any zenoh router, e.g. `zenohd`, does the same).
pub fn router(args: &RouterArgs) -> anyhow::Result<()> {
    let mut opts = args.zenoh.session_options();
    let own_file = opts.config_file.is_some();
    if !own_file {
        opts.mode.get_or_insert_with(|| "router".into());
        if opts.listen.is_empty() {
            opts.listen.push("tcp/127.0.0.1:7447".into());
        }
    }
    let mut config = session::zenoh_config(&opts)?;
    if !own_file {
        // As the shipped config/zenoh-router.json5: a silent link closes after 1 s.
        config
            .insert_json5("transport/link/tx/lease", "1000")
            .map_err(|e| anyhow::anyhow!("zenoh config: {e}"))?;
    }
    runtime()?.block_on(async {
        let session = zenoh::open(config)
            .await
            .map_err(|e| anyhow::anyhow!("cannot open the router: {e}"))?;
        tracing::info!(zid = %session.zid(), listen = ?opts.listen, "router running");
        let cancel = CancellationToken::new();
        cancel_on_signal(&cancel);
        cancel.cancelled().await;
        let _ = session.close().await;
        Ok(())
    })
}
