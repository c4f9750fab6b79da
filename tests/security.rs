//! The secured service (config/security): an in-process router loaded from
//! `router.json5` (user/password authentication, access control with default deny) on a
//! free 127.0.0.1 port; a plant, a diagnoser, an operator and an observer each connected
//! with its own user from `client-<role>.json5`. What the router lets through, and what
//! it stops: fault commands from anyone but the operator, io from anyone but a plant,
//! sessions without valid credentials; and no password in a status reply or a log. With
//! `--features tls`, a TLS client talks to a TLS router (mTLS) with the test certificates
//! of scripts/make_test_certs.sh. Every session is loopback-only with multicast and
//! gossip scouting off; every wait is bounded.

mod common;

use common::{PATIENCE, Task, free_port, plant_opts, spawn_diagnoser, wait_alive};

use std::io::Write;
use std::path::PathBuf;
use std::sync::{Arc, Mutex, OnceLock};
use std::time::Duration;

use markov_fdi::config::Config;
use markov_fdi::message::{DiagnoserStatus, FaultCommand, IoSample, PlantCounters, Schema};
use markov_fdi::service::client::{Client, QueryError};
use markov_fdi::service::diagnoser::DiagnoserOptions;
use markov_fdi::service::plant::{PlantOptions, run_plant};
use markov_fdi::service::session::{self, SessionOptions};
use tokio_util::sync::CancellationToken;
use zenoh::Wait;

/// How long a command or query that should get no answer is given (zenoh ends the
/// query then; a command that had reached the plant would be answered within ms).
const NO_ANSWER: Duration = Duration::from_secs(1);
/// The users of config/security/test-credentials.txt.
const ROLES: [&str; 4] = ["plant", "diagnoser", "operator", "observer"];

fn security_file(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("config/security")
        .join(name)
}

/// The test passwords, read from the router's dictionary (`user:password` lines).
fn passwords() -> Vec<String> {
    std::fs::read_to_string(security_file("test-credentials.txt"))
        .unwrap()
        .lines()
        .filter_map(|l| l.split_once(':'))
        .map(|(_, p)| p.trim().to_string())
        .collect()
}

/// Everything logged by this test binary (debug and above; the access-control decisions
/// at trace), through the crate's `hide_secrets` filter as the binary installs it.
fn global_log() -> &'static Capture {
    static LOG: OnceLock<Capture> = OnceLock::new();
    LOG.get_or_init(|| {
        let capture = Capture::default();
        let filter = session::hide_secrets(tracing_subscriber::EnvFilter::new(
            "debug,zenoh::net::routing::interceptor::access_control=trace",
        ));
        tracing_subscriber::fmt()
            .with_env_filter(filter)
            .with_writer(capture.clone())
            .with_ansi(false)
            .init();
        capture
    })
}

/// Log output kept in memory.
#[derive(Clone, Default)]
struct Capture(Arc<Mutex<Vec<u8>>>);

impl Capture {
    fn text(&self) -> String {
        String::from_utf8_lossy(&self.0.lock().unwrap()).into_owned()
    }
}

impl Write for Capture {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0.lock().unwrap().extend_from_slice(buf);
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl<'a> tracing_subscriber::fmt::MakeWriter<'a> for Capture {
    type Writer = Capture;
    fn make_writer(&'a self) -> Self::Writer {
        self.clone()
    }
}

/// The config of config/security/router.json5 listening on `port` (the dictionary path
/// made absolute, so that the test does not depend on its working directory).
fn router_config(port: u16) -> zenoh::Config {
    let mut c = session::zenoh_config(&SessionOptions {
        config_file: Some(security_file("router.json5")),
        listen: vec![format!("tcp/127.0.0.1:{port}")],
        ..SessionOptions::default()
    })
    .unwrap();
    let dict = security_file("test-credentials.txt");
    c.insert_json5(
        "transport/auth/usrpwd/dictionary_file",
        &serde_json::to_string(dict.to_str().unwrap()).unwrap(),
    )
    .unwrap();
    c
}

/// config/security/client-`role`.json5 connected to `port`; it gives up after a few
/// seconds instead of waiting for ever, as the shipped file does.
fn role_config(role: &str, port: u16) -> zenoh::Config {
    let opts = SessionOptions {
        config_file: Some(security_file(&format!("client-{role}.json5"))),
        connect: vec![format!("tcp/127.0.0.1:{port}")],
        ..SessionOptions::default()
    };
    common::giving_up_config(&opts, 3000)
}

async fn open_role(role: &str, port: u16) -> zenoh::Session {
    zenoh::open(role_config(role, port))
        .await
        .unwrap_or_else(|e| panic!("{role} cannot open: {e}"))
}

/// The secured deployment: router, plant `p1` (user plant), diagnoser (user diagnoser)
/// and an operator client; stopped by `cancel`.
struct Secured {
    port: u16,
    _router: zenoh::Session,
    cancel: CancellationToken,
    plant: Task<markov_fdi::message::PlantStatus>,
    diagnoser: Task<DiagnoserStatus>,
    operator: Client,
}

/// Start it; `samples`: how many samples p1 publishes (`None`: until cancelled), at
/// `rate_hz` (`None`: as fast as possible).
async fn secured(samples: Option<u64>, rate_hz: Option<f64>) -> Secured {
    global_log();
    let port = free_port();
    let router = zenoh::open(router_config(port)).await.unwrap();
    let cancel = CancellationToken::new();
    let diagnoser = spawn_diagnoser(
        open_role("diagnoser", port).await,
        DiagnoserOptions::default(),
        cancel.clone(),
    );
    let operator = open_role("operator", port).await;
    // The operator may see who is alive (and the diagnoser may declare its token).
    wait_alive(&operator, "fdi/_diagnoser/diagnoser/alive").await;
    let plant = tokio::spawn(run_plant(
        open_role("plant", port).await,
        "p1".into(),
        Config::paper(),
        1,
        // Waiting for a subscriber: only through the ACL (egress declare_subscriber to
        // the plant) does the plant learn of the diagnoser's subscriber.
        PlantOptions {
            history: 64,
            ..plant_opts(samples, rate_hz)
        },
        cancel.clone(),
    ));
    if samples.is_none() {
        // A plant with a sample count may be done, its token gone, before anyone looks.
        wait_alive(&operator, "fdi/p1/alive/plant").await;
    }
    Secured {
        port,
        _router: router,
        cancel,
        plant,
        diagnoser,
        operator: Client::new(operator, "fdi").unwrap(),
    }
}

/// Wait until the diagnoser has accounted for `total` samples of `plant` (asked by
/// `client`).
async fn accounted(client: &Client, plant: &str, total: u64) -> PlantCounters {
    let deadline = tokio::time::Instant::now() + PATIENCE;
    let key = format!("fdi/{plant}/status/diagnoser");
    loop {
        let st = plant_counters(client, &key).await.unwrap_or_default();
        if st.counts.received == total && st.counts.accounted() {
            return st;
        }
        assert!(tokio::time::Instant::now() < deadline, "{plant}: {st:?}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// The diagnoser's counters of one plant; `None` when it answers with an error (a plant
/// it has not seen) or not at all.
async fn plant_counters(client: &Client, key: &str) -> Option<PlantCounters> {
    let raw = raw_reply(client.session(), key).await?;
    Some(serde_json::from_str(&raw).unwrap())
}

/// The text of the first reply to `key`; `None` for an error reply or no reply.
async fn raw_reply(s: &zenoh::Session, key: &str) -> Option<String> {
    let replies = s.get(key).timeout(NO_ANSWER * 5).await.unwrap();
    let reply = tokio::time::timeout(PATIENCE, replies.recv_async())
        .await
        .unwrap()
        .ok()?;
    let sample = reply.result().ok()?;
    Some(String::from_utf8(sample.payload().to_bytes().to_vec()).unwrap())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn only_the_operator_commands_a_plant() {
    let s = secured(None, Some(200.0)).await;
    let ack = s
        .operator
        .inject("p1", &FaultCommand::set("a_row1", 0.3), PATIENCE)
        .await
        .expect("the operator's command is applied");
    assert_eq!(ack.applied["a_row1"], 0.3);
    let st = s.operator.plant_status("p1", PATIENCE).await.unwrap();
    assert_eq!(st.deltas["a_row1"], 0.3, "{st:?}");
    assert_eq!(st.commands_applied, 1, "{st:?}");

    // Authenticated users without the operator role: their command is stopped at the
    // router (ingress query denied) and no plant answers.
    for role in ["observer", "plant", "diagnoser"] {
        let other = Client::new(open_role(role, s.port).await, "fdi").unwrap();
        let r = other
            .inject("p1", &FaultCommand::set("a_row1", 0.1), NO_ANSWER)
            .await;
        assert!(
            matches!(r, Err(QueryError::NoAnswer { .. })),
            "{role}: {r:?}"
        );
        let r = other
            .inject("p1", &FaultCommand::clear_all(), NO_ANSWER)
            .await;
        assert!(
            matches!(r, Err(QueryError::NoAnswer { .. })),
            "{role}: {r:?}"
        );
        other.session().close().await.unwrap();
    }

    // Without valid credentials there is no session at all.
    let mut anonymous = role_config("observer", s.port);
    anonymous
        .insert_json5("transport/auth/usrpwd", "{}")
        .unwrap();
    let mut wrong_password = role_config("operator", s.port);
    wrong_password
        .insert_json5("transport/auth/usrpwd/password", "\"not-the-password\"")
        .unwrap();
    let mut unknown_user = role_config("operator", s.port);
    unknown_user
        .insert_json5("transport/auth/usrpwd/user", "\"intruder\"")
        .unwrap();
    for (what, c) in [
        ("no credentials", anonymous),
        ("a wrong password", wrong_password),
        ("an unknown user", unknown_user),
    ] {
        assert!(zenoh::open(c).await.is_err(), "{what}: a session opened");
    }

    // The plant never saw the refused commands: δ as the operator set it, one command.
    let st = s.operator.plant_status("p1", PATIENCE).await.unwrap();
    assert_eq!(st.deltas["a_row1"], 0.3, "{st:?}");
    assert_eq!(
        (st.commands_applied, st.commands_rejected),
        (1, 0),
        "{st:?}"
    );
    s.cancel.cancel();
    let last = s.plant.await.unwrap().unwrap();
    assert_eq!((last.commands_applied, last.commands_rejected), (1, 0));
    assert_eq!(last.deltas["a_row1"], 0.3);
    s.diagnoser.await.unwrap().unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn only_the_operator_acknowledges_and_shelves_and_only_under_its_own_name() {
    use markov_fdi::message::{AlarmAction, AlarmCommand, SuppressionKind};
    let s = secured(None, Some(200.0)).await;
    let shelve = |note: &str| AlarmCommand {
        for_s: Some(600),
        note: Some(note.into()),
        ..AlarmCommand::new(AlarmAction::Shelve)
    };
    // The diagnoser must know the plant before it is the plant's owner in a fleet; a
    // lone diagnoser answers for any plant.
    accounted_some(&s.operator, "p1").await;
    let reply = s
        .operator
        .alarm_command("p1", "operator", &shelve("maintenance"), PATIENCE)
        .await
        .expect("the operator shelves under its own name");
    let sup = reply.suppression.expect("shelved");
    assert_eq!(
        (sup.kind, sup.by.as_str()),
        (SuppressionKind::Shelved, "operator")
    );
    // Under another name: stopped at the router, no diagnoser answers.
    let r = s
        .operator
        .alarm_command("p1", "mallory", &shelve("forged name"), NO_ANSWER)
        .await;
    assert!(matches!(r, Err(QueryError::NoAnswer { .. })), "{r:?}");
    // Authenticated users without the operator role: stopped at the router too.
    for role in ["observer", "plant", "diagnoser"] {
        let other = Client::new(open_role(role, s.port).await, "fdi").unwrap();
        for cmd in [AlarmCommand::new(AlarmAction::Unshelve), shelve(role)] {
            let r = other.alarm_command("p1", "operator", &cmd, NO_ANSWER).await;
            assert!(
                matches!(r, Err(QueryError::NoAnswer { .. })),
                "{role}: {r:?}"
            );
        }
        other.session().close().await.unwrap();
    }
    // The shelve is the operator's, untouched; the diagnoser refused nothing (nothing
    // reached it).
    let st = s
        .operator
        .diagnoser_status("diagnoser", "plants=none", PATIENCE)
        .await
        .unwrap();
    assert_eq!(
        (st.alarms.shelved, st.alarms.refused_commands),
        (1, 0),
        "{:?}",
        st.alarms
    );
    let counters = plant_counters(&s.operator, "fdi/p1/status/diagnoser")
        .await
        .unwrap();
    let sup = counters.suppression.expect("still shelved");
    assert_eq!(
        (sup.by.as_str(), sup.note.as_deref()),
        ("operator", Some("maintenance"))
    );
    let reply = s
        .operator
        .alarm_command(
            "p1",
            "operator",
            &AlarmCommand::new(AlarmAction::Unshelve),
            PATIENCE,
        )
        .await
        .unwrap();
    assert!(reply.suppression.is_none());
    s.cancel.cancel();
    s.plant.await.unwrap().unwrap();
    let last = s.diagnoser.await.unwrap().unwrap();
    assert_eq!(last.alarms.shelved, 0);
}

/// Wait until the diagnoser has received samples of `plant`.
async fn accounted_some(client: &Client, plant: &str) {
    let deadline = tokio::time::Instant::now() + PATIENCE;
    let key = format!("fdi/{plant}/status/diagnoser");
    while plant_counters(client, &key)
        .await
        .is_none_or(|st| st.counts.received == 0)
    {
        assert!(tokio::time::Instant::now() < deadline, "{plant}: no sample");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

fn forged(k: u64) -> Vec<u8> {
    serde_json::to_vec(&IoSample {
        schema: Schema,
        k,
        t: k as f64,
        u: vec![0.5],
        y: vec![0.25],
    })
    .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn io_from_a_session_without_the_plant_role_is_not_accepted() {
    const SAMPLES: u64 = 300;
    const FORGED: u64 = 40;
    let s = secured(Some(SAMPLES), None).await;
    let observer = Client::new(open_role("observer", s.port).await, "fdi").unwrap();
    // The observer forges io for the real plant and for a new one, then asks the
    // diagnoser's status on the same link: had the router passed the samples, the
    // diagnoser would have counted them before it answered.
    for k in 0..FORGED {
        for key in ["fdi/p1/io", "fdi/forged/io"] {
            observer
                .session()
                .put(key, forged(10_000 + k))
                .congestion_control(zenoh::qos::CongestionControl::Block)
                .await
                .unwrap();
        }
    }
    let st = observer
        .diagnoser_status("diagnoser", "", PATIENCE)
        .await
        .expect("the observer may read the diagnoser's status");
    let plants = st.plants.unwrap_or_default();
    assert!(!plants.contains_key("forged"), "{plants:?}");
    // The plant's own samples, and not one more.
    let p1 = accounted(&s.operator, "p1", SAMPLES).await;
    assert_eq!(p1.counts.processed, SAMPLES, "{p1:?}");
    assert!(
        plant_counters(&s.operator, "fdi/forged/status/diagnoser")
            .await
            .is_none(),
        "the diagnoser has seen plant 'forged'"
    );
    // The router refused the puts on arrival (ingress), whatever the client does.
    let log = global_log().text();
    assert!(
        log.lines()
            .any(|l| l.contains("unauthorized to Put (ingress) on fdi/forged/io")),
        "no ACL refusal of the forged io in the router's log"
    );

    // Control: the same io from a plant credential is accepted — also for a plant
    // name it does not run (the ACL is per role, not per plant; README, Security).
    let plant_user = open_role("plant", s.port).await;
    for k in 0..FORGED {
        plant_user
            .put("fdi/canary/io", forged(k))
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .await
            .unwrap();
    }
    let canary = accounted(&s.operator, "canary", FORGED).await;
    assert_eq!(canary.counts.received, FORGED);
    let p1 = accounted(&s.operator, "p1", SAMPLES).await;
    assert_eq!(p1.counts.received, SAMPLES, "{p1:?}");
    s.cancel.cancel();
    s.plant.await.unwrap().unwrap();
    let last = s.diagnoser.await.unwrap().unwrap();
    let plants = last.plants.unwrap_or_default();
    assert_eq!(plants["p1"].counts.received, SAMPLES);
    assert!(!plants.contains_key("forged"), "{plants:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn secrets_stay_out_of_status_replies_and_logs() {
    let secrets = passwords();
    assert_eq!(secrets.len(), ROLES.len());
    // A plant that runs until cancelled, so that its status queryable stays.
    let s = secured(None, Some(200.0)).await;
    let deadline = tokio::time::Instant::now() + PATIENCE;
    while plant_counters(&s.operator, "fdi/p1/status/diagnoser")
        .await
        .is_none_or(|c| c.counts.processed == 0)
    {
        assert!(
            tokio::time::Instant::now() < deadline,
            "no sample processed"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let session = s.operator.session();
    let replies = [
        raw_reply(session, "fdi/p1/status/plant").await,
        raw_reply(session, "fdi/p1/status/diagnoser").await,
        raw_reply(session, "fdi/_diagnoser/diagnoser/status").await,
    ];
    for r in &replies {
        let r = r.as_deref().expect("a status reply");
        for p in &secrets {
            assert!(!r.contains(p.as_str()), "a password in a status reply: {r}");
        }
    }

    // zenoh logs a session's whole config at debug as it opens it, the password with
    // it: the control shows that this capture would see a leak ...
    let port = s.port;
    let open_logged = |filter: tracing_subscriber::EnvFilter| {
        let capture = Capture::default();
        let subscriber = tracing_subscriber::fmt()
            .with_env_filter(filter)
            .with_writer(capture.clone())
            .with_ansi(false)
            .finish();
        // A thread of its own: the subscriber is this thread's, and `wait` opens the
        // session on it.
        std::thread::scope(|t| {
            t.spawn(|| {
                tracing::subscriber::with_default(subscriber, || {
                    let session = zenoh::open(role_config("operator", port)).wait().unwrap();
                    session.close().wait().unwrap();
                });
            });
        });
        capture.text()
    };
    let unfiltered =
        tokio::task::block_in_place(|| open_logged(tracing_subscriber::EnvFilter::new("debug")));
    let operator_password = &secrets[2];
    assert!(
        unfiltered.contains(operator_password.as_str()),
        "control: zenoh 1.10 logs its config at debug (if it no longer does, \
         session::hide_secrets can go)"
    );
    // ... and the filter the binary installs keeps it out, at debug for all else.
    let filtered = tokio::task::block_in_place(|| {
        open_logged(session::hide_secrets(tracing_subscriber::EnvFilter::new(
            "debug",
        )))
    });
    assert!(filtered.contains("DEBUG"), "nothing logged at debug");
    assert!(!filtered.contains(operator_password.as_str()), "{filtered}");
    // And in everything this binary has logged so far (every session of these tests,
    // the plant, the diagnoser, the router's access-control decisions).
    s.cancel.cancel();
    s.plant.await.unwrap().unwrap();
    s.diagnoser.await.unwrap().unwrap();
    let log = global_log().text();
    assert!(log.contains("DEBUG"), "the global capture is empty");
    for p in &secrets {
        assert!(!log.contains(p.as_str()), "a password in the log");
    }
}

/// Every shipped security config is loopback-only with multicast and gossip off.
#[test]
fn shipped_security_configs_are_loopback_only() {
    let mut seen = 0;
    for entry in std::fs::read_dir(security_file("")).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_none_or(|e| e != "json5") {
            continue;
        }
        seen += 1;
        let c = zenoh::Config::from_file(&path).unwrap();
        let get = |key: &str| c.get_json(key).unwrap();
        assert_eq!(get("scouting/multicast/enabled"), "false", "{path:?}");
        assert_eq!(get("scouting/gossip/enabled"), "false", "{path:?}");
        for key in ["listen/endpoints", "connect/endpoints"] {
            let v: serde_json::Value = serde_json::from_str(&get(key)).unwrap();
            let endpoints: Vec<String> = match v {
                serde_json::Value::Object(m) => m
                    .values()
                    .flat_map(|e| serde_json::from_value::<Vec<String>>(e.clone()).unwrap())
                    .collect(),
                other => serde_json::from_value(other).unwrap(),
            };
            for e in endpoints {
                assert!(e.contains("/127.0.0.1:"), "{path:?}: {key} {e}");
            }
        }
    }
    assert_eq!(seen, 7, "router, four clients, TLS router and TLS client");
    // The routers enforce: access control on and default deny.
    let c = zenoh::Config::from_file(security_file("router.json5")).unwrap();
    assert_eq!(c.get_json("access_control/enabled").unwrap(), "true");
    assert_eq!(
        c.get_json("access_control/default_permission").unwrap(),
        "\"deny\""
    );
}

/// Make the test certificates with scripts/make_test_certs.sh into target/test-certs
/// (where the TLS example configs look for them); `Err` with the reason when that
/// cannot be done here.
#[cfg(feature = "tls")]
fn make_test_certs() -> Result<(), String> {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let out = std::process::Command::new("bash")
        .arg(root.join("scripts/make_test_certs.sh"))
        .arg(root.join("target/test-certs"))
        .output()
        .map_err(|e| format!("cannot run bash: {e}"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(String::from_utf8_lossy(&out.stderr).into_owned())
    }
}

/// Without the `tls` feature there is no TLS link to test: the test is listed as
/// ignored (never as passed), and fails if run anyway.
#[cfg(not(feature = "tls"))]
#[test]
#[ignore = "needs the tls feature: bash scripts/tls_test.sh (cargo test --features tls --test security tls)"]
fn tls_client_talks_to_tls_router() {
    panic!("built without the `tls` feature: run bash scripts/tls_test.sh");
}

#[cfg(feature = "tls")]
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tls_client_talks_to_tls_router() {
    if let Err(reason) = make_test_certs() {
        panic!("cannot make the test certificates (scripts/make_test_certs.sh): {reason}");
    }
    // The example configs name the certificates relative to the repository root, the
    // working directory of `cargo test`.
    let port = free_port();
    let endpoint = format!("tls/127.0.0.1:{port}");
    let router = zenoh::open(
        session::zenoh_config(&SessionOptions {
            config_file: Some(security_file("router-tls.json5")),
            listen: vec![endpoint.clone()],
            ..SessionOptions::default()
        })
        .unwrap(),
    )
    .await
    .unwrap();
    let pong = router.declare_queryable("fdi/tls/ping").await.unwrap();
    let client_config = |cert: bool| {
        let opts = SessionOptions {
            config_file: Some(security_file("client-operator-tls.json5")),
            connect: vec![endpoint.clone()],
            ..SessionOptions::default()
        };
        let mut c = common::giving_up_config(&opts, 3000);
        if !cert {
            // A client that trusts the router but has no certificate to show.
            for key in ["connect_certificate", "connect_private_key"] {
                c.insert_json5(&format!("transport/link/tls/{key}"), "null")
                    .unwrap();
            }
            c.insert_json5("transport/link/tls/enable_mtls", "false")
                .unwrap();
        }
        c
    };
    let client = zenoh::open(client_config(true)).await.unwrap();
    let answer = tokio::spawn(async move {
        let q = tokio::time::timeout(PATIENCE, pong.recv_async())
            .await
            .unwrap()
            .unwrap();
        q.reply("fdi/tls/ping", "pong").await.unwrap();
    });
    let replies = client.get("fdi/tls/ping").timeout(PATIENCE).await.unwrap();
    let reply = tokio::time::timeout(PATIENCE, replies.recv_async())
        .await
        .unwrap()
        .unwrap();
    let body = reply.result().unwrap().payload().to_bytes().to_vec();
    assert_eq!(body, b"pong");
    answer.await.unwrap();
    // mTLS: without a client certificate there is no session.
    assert!(zenoh::open(client_config(false)).await.is_err());
    // Plain tcp to the TLS router's port gets no session either.
    let plain = SessionOptions {
        mode: Some("client".into()),
        connect: vec![format!("tcp/127.0.0.1:{port}")],
        ..SessionOptions::default()
    };
    assert!(
        zenoh::open(common::giving_up_config(&plain, 3000))
            .await
            .is_err()
    );
    client.close().await.unwrap();
    router.close().await.unwrap();
}
