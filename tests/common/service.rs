//! The service fixture of the zenoh tests (service, dashboard, security, cli): a session,
//! a diagnoser of the paper plant on it, plants, the liveliness wait, the binary as a
//! child process. Every wait is bounded by [`PATIENCE`]; every session is loopback-only
//! with the crate's defaults (multicast and gossip scouting off).

use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::time::Duration;

use markov_fdi::config::Config;
use markov_fdi::message::{DiagnoserStatus, PlantStatus};
use markov_fdi::service::ServiceError;
use markov_fdi::service::diagnoser::{DiagnoserOptions, run_diagnoser};
use markov_fdi::service::plant::{PlantOptions, run_plant};
use markov_fdi::service::session::{self, SessionOptions};
use tokio_util::sync::CancellationToken;

use super::{Proc, paper_model};

/// Upper bound of every wait in these tests: a bound, never a synchronisation (a test
/// waits on a condition and fails when it has not come by then).
pub const PATIENCE: Duration = Duration::from_secs(60);

/// A task of the service: its final status, or its error.
pub type Task<T> = tokio::task::JoinHandle<Result<T, ServiceError>>;

/// The repository's config/paper.toml.
pub const PAPER: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/config/paper.toml");

/// A fresh file path under the test target's temporary folder, in a folder named after
/// the test binary (`service`, `cli`, …) and prefixed by the process id.
pub fn tmp(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(env!("CARGO_CRATE_NAME"));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(format!("{}-{name}", std::process::id()))
}

/// The model of the paper plant ([`paper_model`]) as a file, written once per binary.
pub fn model_file() -> PathBuf {
    static PATH: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    PATH.get_or_init(|| {
        let p = tmp("model.json");
        std::fs::write(&p, paper_model().to_json().unwrap()).unwrap();
        p
    })
    .clone()
}

/// The `markov-fdi` binary, to be given its arguments.
pub fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_markov-fdi"))
}

/// `markov-fdi diagnose` of config/paper.toml and [`model_file`], then `args` (its
/// zenoh flags), as a child process.
pub fn spawn_diagnose(args: &[&str]) -> Proc {
    let model = model_file();
    let model = model.to_str().unwrap();
    spawn(&[&["diagnose", "--config", PAPER, "--model", model][..], args].concat())
}

/// `markov-fdi ARGS` as a child process, its stderr piped (its stdout is not read).
pub fn spawn(args: &[&str]) -> Proc {
    spawn_with(args, Stdio::null())
}

/// `markov-fdi ARGS` as a child process, its stdout and stderr piped.
pub fn spawn_reading(args: &[&str]) -> Proc {
    spawn_with(args, Stdio::piped())
}

fn spawn_with(args: &[&str], stdout: Stdio) -> Proc {
    Proc(
        bin()
            .args(args)
            .stdout(stdout)
            .stderr(Stdio::piped())
            .spawn()
            .expect("binary starts"),
    )
}

/// One in-process peer session (no listener): plants, diagnoser and test share it.
pub async fn local_session() -> zenoh::Session {
    let mut c = session::zenoh_config(&SessionOptions::default()).unwrap();
    c.insert_json5("listen/endpoints", "[]").unwrap();
    zenoh::open(c).await.unwrap()
}

/// A peer session listening on `endpoint` (others connect to it as clients).
pub async fn listening_session(endpoint: &str) -> zenoh::Session {
    let c = session::zenoh_config(&SessionOptions {
        listen: vec![endpoint.to_string()],
        ..SessionOptions::default()
    })
    .unwrap();
    zenoh::open(c).await.unwrap()
}

/// A client session connected to `endpoint`; it gives up after 10 s instead of
/// retrying for ever.
pub async fn client_session(endpoint: &str) -> zenoh::Session {
    let opts = SessionOptions {
        mode: Some("client".into()),
        connect: vec![endpoint.to_string()],
        ..SessionOptions::default()
    };
    zenoh::open(giving_up_config(&opts, 10_000)).await.unwrap()
}

/// A zenoh config from `opts` (as the binary builds it) that gives up connecting after
/// `timeout_ms` instead of retrying for ever.
pub fn giving_up_config(opts: &SessionOptions, timeout_ms: u64) -> zenoh::Config {
    let mut c = session::zenoh_config(opts).unwrap();
    c.insert_json5("connect/timeout_ms", &timeout_ms.to_string())
        .unwrap();
    c.insert_json5("connect/exit_on_failure", "true").unwrap();
    c
}

/// Wait until a liveliness token matching `key` exists on the session's network
/// (bounded by [`PATIENCE`]).
pub async fn wait_alive(s: &zenoh::Session, key: &str) {
    let sub = s
        .liveliness()
        .declare_subscriber(key)
        .history(true)
        .await
        .unwrap();
    tokio::time::timeout(PATIENCE, sub.recv_async())
        .await
        .unwrap_or_else(|_| panic!("no liveliness token on {key}"))
        .unwrap();
}

/// The plant options of the tests: prefix `fdi`, `samples` (`None`: until cancelled) at
/// `rate_hz` (`None`: as fast as possible), waiting for a subscriber, publishing truth,
/// keeping 256 samples of history.
pub fn plant_opts(
    samples: impl Into<Option<u64>>,
    rate_hz: impl Into<Option<f64>>,
) -> PlantOptions {
    PlantOptions {
        prefix: "fdi".into(),
        rate_hz: rate_hz.into(),
        samples: samples.into(),
        wait_for_subscriber: true,
        publish_truth: true,
        history: 256,
    }
}

/// A diagnoser of the paper plant (its model trained once per binary) on `s`, stopped by
/// `cancel`; it is not waited for.
pub fn spawn_diagnoser(
    s: zenoh::Session,
    opts: DiagnoserOptions,
    cancel: CancellationToken,
) -> Task<DiagnoserStatus> {
    tokio::spawn(run_diagnoser(
        s,
        Arc::new(Config::paper()),
        Arc::new(paper_model().clone()),
        opts,
        cancel,
    ))
}

/// A diagnoser of the paper plant on `s` with `opts`, once its liveliness token is up;
/// cancel the token to stop it.
pub async fn start_diagnoser(
    s: &zenoh::Session,
    opts: DiagnoserOptions,
) -> (CancellationToken, Task<DiagnoserStatus>) {
    let cancel = CancellationToken::new();
    let diag = spawn_diagnoser(s.clone(), opts, cancel.clone());
    wait_alive(s, "fdi/_diagnoser/diagnoser/alive").await;
    (cancel, diag)
}

/// A simulated plant running on a session: wait for its liveliness token with
/// [`Plant::alive`], stop it with [`Plant::stop`], or wait for its last sample with
/// [`Plant::finished`].
pub struct Plant {
    pub cancel: CancellationToken,
    pub task: Task<PlantStatus>,
    session: zenoh::Session,
    name: String,
}

impl Plant {
    /// Plant `name` of `config` (noise seed `seed`) on `s`, not waited for.
    pub fn spawn(
        s: &zenoh::Session,
        name: &str,
        config: Config,
        seed: u64,
        opts: PlantOptions,
    ) -> Self {
        let cancel = CancellationToken::new();
        let task = tokio::spawn(run_plant(
            s.clone(),
            name.into(),
            config,
            seed,
            opts,
            cancel.clone(),
        ));
        Plant {
            cancel,
            task,
            session: s.clone(),
            name: name.into(),
        }
    }

    /// The plant, once its liveliness token is up on its session.
    pub async fn alive(self) -> Self {
        wait_alive(&self.session, &format!("fdi/{}/alive/plant", self.name)).await;
        self
    }

    /// Cancel the plant: its final status (fails the test on an error).
    pub async fn stop(self) -> PlantStatus {
        self.cancel.cancel();
        self.finished().await
    }

    /// The plant's final status once it has stopped by itself (fails the test on an
    /// error).
    pub async fn finished(self) -> PlantStatus {
        self.task.await.unwrap().unwrap()
    }
}

/// The service fixture: a session with a diagnoser of the paper plant on it (started
/// once its liveliness token is up), plants ([`Plant`]) on the same session, and the end:
/// the diagnoser stopped (failing the test on an error) and the session closed. It
/// derefs to its session, so a test uses it where it would use the session.
pub struct Service {
    /// The session the diagnoser, the plants and the test share.
    pub s: zenoh::Session,
    diagnoser: Option<(CancellationToken, Task<DiagnoserStatus>)>,
}

impl Service {
    /// A diagnoser with `opts` on a fresh [`local_session`].
    pub async fn start(opts: DiagnoserOptions) -> Self {
        Self::on(local_session().await, opts).await
    }

    /// A diagnoser with `opts` on `s`.
    pub async fn on(s: zenoh::Session, opts: DiagnoserOptions) -> Self {
        let mut service = Service { s, diagnoser: None };
        service.start_diagnoser(opts).await;
        service
    }

    /// Start a diagnoser again (after [`Service::stop_diagnoser`]).
    pub async fn start_diagnoser(&mut self, opts: DiagnoserOptions) {
        assert!(self.diagnoser.is_none(), "a diagnoser runs already");
        self.diagnoser = Some(start_diagnoser(&self.s, opts).await);
    }

    /// Stop the diagnoser: its final status.
    pub async fn stop_diagnoser(&mut self) -> DiagnoserStatus {
        let (cancel, task) = self.diagnoser.take().expect("a diagnoser runs");
        cancel.cancel();
        task.await.unwrap().unwrap()
    }

    /// Stop the diagnoser and close the session: the diagnoser's final status.
    pub async fn close(mut self) -> DiagnoserStatus {
        let status = self.stop_diagnoser().await;
        let _ = self.s.close().await;
        status
    }
}

impl std::ops::Deref for Service {
    type Target = zenoh::Session;
    fn deref(&self) -> &zenoh::Session {
        &self.s
    }
}
