//! The zenoh service: plants and diagnoser in one process (many plants, bad commands,
//! nothing lost), as separate OS processes over tcp/127.0.0.1 (peer to peer, and through
//! an in-process router), and a client written in Python. Every session is loopback-only
//! with multicast and gossip scouting off; every wait is bounded.

mod common;

use common::{
    PAPER, PATIENCE, Plant, Service, client_session, free_port, listening_session, local_session,
    model_file, plant_opts, signal, spawn, spawn_diagnose, spawn_reading, terminate, tmp,
    wait_alive, wait_exit,
};

use std::collections::BTreeMap;
use std::process::Command;
use std::time::Duration;

use markov_fdi::config::Config;
use markov_fdi::message::{
    DiagnoserStatus, Estimate, FaultAck, FaultCommand, HealthState, IoSample, PlantCounters,
    PlantStatus, Truth,
};
use markov_fdi::service::client::{Client, QueryError, parse_estimates};
use markov_fdi::service::diagnoser::DiagnoserOptions;
use markov_fdi::service::plant::{DIVERGENCE_LIMIT, PlantOptions};
use markov_fdi::service::session::{self, SessionOptions};
use serde::de::DeserializeOwned;
use serde_json::Value;

/// Query a status message of type `T`.
async fn status<T: DeserializeOwned>(s: &zenoh::Session, key: &str) -> T {
    try_status(s, key).await.expect("status reply")
}

/// Query a status message of type `T`; `None` when the service answers with an error
/// (e.g. a plant it has not seen yet).
async fn try_status<T: DeserializeOwned>(s: &zenoh::Session, key: &str) -> Option<T> {
    let replies = s.get(key).timeout(Duration::from_secs(5)).await.unwrap();
    let reply = tokio::time::timeout(PATIENCE, replies.recv_async())
        .await
        .unwrap()
        .unwrap();
    let sample = reply.result().ok()?;
    Some(serde_json::from_slice(&sample.payload().to_bytes()).unwrap())
}

type SampleSub =
    zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

/// The estimates of the next message on `sub` (bounded by PATIENCE).
async fn next_estimates(sub: &SampleSub, deadline: tokio::time::Instant) -> Vec<Estimate> {
    let s = tokio::time::timeout_at(deadline, sub.recv_async())
        .await
        .expect("estimates stopped arriving")
        .unwrap();
    parse_estimates(&s.payload().to_bytes()).unwrap()
}

/// Collect estimates of one plant until `done` says so (bounded by PATIENCE).
async fn estimates_until(sub: &SampleSub, mut done: impl FnMut(&Estimate) -> bool) -> Estimate {
    let deadline = tokio::time::Instant::now() + PATIENCE;
    loop {
        for e in next_estimates(sub, deadline).await {
            if done(&e) {
                return e;
            }
        }
    }
}

fn inject(port: u16, args: &[&str]) -> (bool, String, String) {
    let mut all = vec!["inject", "--mode", "client"];
    let connect = format!("tcp/127.0.0.1:{port}");
    all.extend(["--connect", &connect]);
    all.extend(args);
    let out = Command::new(env!("CARGO_BIN_EXE_markov-fdi"))
        .args(&all)
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).to_string(),
        String::from_utf8_lossy(&out.stderr).to_string(),
    )
}

/// Separate processes; `router` = connect both to an in-process router instead of
/// letting the plant connect to the diagnoser's listener.
async fn two_processes(router: bool) {
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let _router = if router {
        let mut c = session::zenoh_config(&SessionOptions {
            mode: Some("router".into()),
            listen: vec![endpoint.clone()],
            ..SessionOptions::default()
        })
        .unwrap();
        c.insert_json5("scouting/delay", "0").unwrap();
        Some(zenoh::open(c).await.unwrap())
    } else {
        None
    };
    let diag_net: Vec<&str> = if router {
        vec!["--mode", "client", "--connect", &endpoint]
    } else {
        vec!["--listen", &endpoint]
    };
    let diag = spawn_diagnose(&diag_net);
    let s = client_session(&endpoint).await;
    wait_alive(&s, "fdi/_diagnoser/diagnoser/alive").await;
    let est = s.declare_subscriber("fdi/p1/estimate").await.unwrap();
    let mut plant = spawn(&[
        "plant",
        "--config",
        PAPER,
        "--name",
        "p1",
        "--rate-hz",
        "250",
        "--samples",
        "500",
        "--mode",
        "client",
        "--connect",
        &endpoint,
    ]);
    let record = tmp(&format!("watch-{router}.jsonl"));
    let mut watch = spawn(&[
        "watch",
        "--mode",
        "client",
        "--connect",
        &endpoint,
        "--plant",
        "p1",
        "--count",
        "100",
        "--record",
        record.to_str().unwrap(),
    ]);
    estimates_until(&est, |v| v.k >= 60).await;
    let (ok, out, err) = inject(
        port,
        &["--plant", "p1", "--direction", "a_row1", "--delta", "0.3"],
    );
    assert!(ok, "inject failed: {err}");
    let ack: FaultAck = serde_json::from_str(out.trim()).unwrap();
    let from_k = ack.from_k;
    let (ok, _, err) = inject(
        port,
        &["--plant", "p1", "--direction", "nope", "--delta", "0.1"],
    );
    assert!(!ok && err.contains("unknown direction"), "{err}");
    let (ok, _, err) = inject(
        port,
        &[
            "--plant",
            "nobody",
            "--direction",
            "a_row1",
            "--delta",
            "0.1",
            "--timeout-ms",
            "300",
        ],
    );
    assert!(!ok && err.contains("no plant answered"), "{err}");
    assert_eq!(ack.applied["a_row1"], 0.3);
    // Once the window (T = 23) holds post-fault data only, δ is estimated exactly.
    let v = estimates_until(&est, |v| v.k >= from_k + 30).await;
    assert_eq!(v.state, Some(HealthState::Faulty), "{v:?}");
    assert!((v.delta_model.unwrap() - 0.3).abs() < 1e-6, "{v:?}");
    assert!((v.delta_ann.unwrap() - 0.3).abs() < 1e-3, "{v:?}");
    // Stop reading: an undrained subscriber would block the Block-mode publisher.
    drop(est);
    let (watch_ok, watch_err) = wait_exit(&mut watch);
    assert!(watch_ok, "watch: {watch_err}");
    let recorded = std::fs::read_to_string(&record).unwrap();
    // Each line: {"key": …, "estimate": Estimate} or {"key": …, "alarm": Alarm}.
    let estimates: Vec<Estimate> = recorded
        .lines()
        .map(|l| serde_json::from_str::<Value>(l).unwrap())
        .filter_map(|v| v.get("estimate").cloned())
        .map(|e| serde_json::from_value(e).unwrap())
        .collect();
    assert!(
        estimates.windows(2).all(|w| w[1].k == w[0].k + 1),
        "in order, none lost"
    );
    assert_eq!(estimates.len(), 100, "watch --count 100 --record");
    // And {"key": …, "truth": Truth}: each change of the δ the plant says is in force
    // (the first one received, then changes only), agreeing with the injected fault at
    // every recorded estimate; the change itself when it fell inside the 100 (the watch
    // starts at k = 0 and the fault at k ≈ 62 here).
    let truths: Vec<(String, Truth)> = recorded
        .lines()
        .map(|l| serde_json::from_str::<Value>(l).unwrap())
        .filter_map(|v| Some((v["key"].as_str()?.to_string(), v.get("truth")?.clone())))
        .map(|(key, t)| (key, serde_json::from_value(t).unwrap()))
        .collect();
    eprintln!(
        "truth lines (k, a_row1): {:?}; estimates k {}..={}; fault from k {from_k}",
        truths
            .iter()
            .map(|(_, t)| (t.k, t.deltas["a_row1"]))
            .collect::<Vec<_>>(),
        estimates[0].k,
        estimates[99].k
    );
    assert!(!truths.is_empty(), "truth recorded");
    assert!(truths.iter().all(|(key, _)| key == "fdi/p1/truth"));
    assert!(
        truths.windows(2).all(|w| w[0].1.deltas != w[1].1.deltas),
        "changes only: {truths:?}"
    );
    if (estimates[0].k..=estimates[99].k).contains(&from_k) {
        assert!(
            truths
                .iter()
                .any(|(_, t)| t.k == from_k && t.deltas["a_row1"] == 0.3),
            "the change at k {from_k}: {truths:?}"
        );
    }
    for e in &estimates {
        if let Some((_, t)) = truths.iter().rev().find(|(_, t)| t.k <= e.k) {
            let want = if e.k >= from_k { 0.3 } else { 0.0 };
            assert_eq!(t.deltas["a_row1"], want, "k {}: {t:?}", e.k);
        }
    }
    let (plant_ok, plant_err) = wait_exit(&mut plant);
    assert!(plant_ok, "{plant_err}");
    let plant_final: PlantStatus = serde_json::from_str(plant_err.lines().last().unwrap()).unwrap();
    assert_eq!(plant_final.published, 500);
    // Nothing lost: every published sample received and processed.
    let st = accounted(&s, "p1", 500).await;
    assert_eq!(st.counts.processed, 500, "{st:?}");
    assert!(st.counts.rejected.is_empty(), "{st:?}");
    let _ = s.close().await;
    let (ok, err) = terminate(diag);
    assert!(ok, "diagnoser exit: {err}");
    let last: DiagnoserStatus = serde_json::from_str(err.lines().last().unwrap()).unwrap();
    assert_eq!(
        last.plants.as_ref().unwrap()["p1"].counts.processed,
        500,
        "final counters: {last:?}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn separate_processes_peer_to_peer() {
    two_processes(false).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn separate_processes_through_a_router() {
    two_processes(true).await;
}

/// Send `payload` as a fault command: the ack, or the plant's reason.
async fn command(s: &zenoh::Session, plant: &str, payload: &str) -> Result<FaultAck, String> {
    let client = Client::new(s.clone(), "fdi").unwrap();
    match client
        .inject_raw(plant, payload.as_bytes().to_vec(), Duration::from_secs(5))
        .await
    {
        Ok(ack) => Ok(ack),
        Err(QueryError::Refused { reason, .. }) => Err(reason),
        Err(e) => panic!("{plant}: {e}"),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_commands_are_refused_and_leave_the_plant_unchanged() {
    let s = local_session().await;
    let plant = Plant::spawn(
        &s,
        "bad",
        Config::paper(),
        1,
        PlantOptions {
            wait_for_subscriber: false,
            ..plant_opts(100_000, 200.0)
        },
    )
    .alive()
    .await;
    let cases = [
        (
            r#"{"direction": "nope", "delta": 0.1}"#,
            "unknown direction",
        ),
        (r#"{"direction": "a_row1", "delta": "NaN"}"#, "not finite"),
        (r#"{"direction": "a_row1", "delta": "inf"}"#, "not finite"),
        (r#"{"direction": "a_row1", "delta": 0.6}"#, "allow_unstable"),
        (
            r#"{"direction": "a_row1", "delta": -1.5}"#,
            "stable interval",
        ),
        (
            r#"{"direction": "a_row1", "delta": 0.1"#,
            "malformed command",
        ),
        (
            r#"{"direction": "a_row1", "delta": 0.1, "typo": 1}"#,
            "malformed command",
        ),
        (r#"{"delta": 0.1}"#, "missing \"direction\""),
        (r#"{"clear": true, "delta": 0.1}"#, "takes no delta"),
    ];
    for (payload, want) in cases {
        let err = command(&s, "bad", payload).await.expect_err(payload);
        assert!(err.contains(want), "{payload}: '{err}' lacks '{want}'");
    }
    let st: PlantStatus = status(&s, "fdi/bad/status/plant").await;
    assert_eq!(st.deltas["a_row1"], 0.0, "plant unchanged: {st:?}");
    assert_eq!(st.commands_rejected, cases.len() as u64);
    // A good command, then a clear.
    let ack = command(
        &s,
        "bad",
        r#"{"direction": "a_row1", "delta": 0.25, "duration_samples": 10}"#,
    )
    .await
    .unwrap();
    assert_eq!(ack.applied["a_row1"], 0.25);
    assert_eq!(ack.until_k, Some(ack.from_k + 10));
    let ack = command(&s, "bad", r#"{"clear": true}"#).await.unwrap();
    assert_eq!(ack.applied["a_row1"], 0.0);
    plant.stop().await;
    let _ = s.close().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn one_diagnoser_serves_twenty_plants_without_cross_talk() {
    let s = Service::start(DiagnoserOptions::default()).await;
    let config = Config::paper();
    let n = 20;
    let samples = 400u64;
    let est = s.declare_subscriber("fdi/*/estimate").await.unwrap();
    let mut plants = Vec::new();
    for i in 0..n {
        plants.push(Plant::spawn(
            &s,
            &format!("p{i:02}"),
            config.clone(),
            100 + i as u64,
            plant_opts(samples, 100.0),
        ));
    }
    // A different fault on each plant, inside the stable interval (−1.3, 0.45).
    let delta = |i: usize| -1.0 + 1.3 * i as f64 / (n - 1) as f64;
    let mut from = BTreeMap::new();
    for i in 0..n {
        let name = format!("p{i:02}");
        wait_alive(&s, &format!("fdi/{name}/alive/plant")).await;
        let ack = command(
            &s,
            &name,
            &format!(r#"{{"direction": "a_row1", "delta": {}}}"#, delta(i)),
        )
        .await
        .unwrap();
        from.insert(name, ack.from_k);
    }
    // Wait until every plant has an estimate from a window of post-fault data only.
    let mut last: BTreeMap<String, Estimate> = BTreeMap::new();
    let deadline = tokio::time::Instant::now() + PATIENCE;
    while last.len() < n {
        let sample = tokio::time::timeout_at(deadline, est.recv_async())
            .await
            .unwrap()
            .unwrap();
        let key = sample.key_expr().to_string();
        let plant = key.split('/').nth(1).unwrap().to_string();
        let v: Estimate = serde_json::from_slice(&sample.payload().to_bytes()).unwrap();
        if v.k >= from[&plant] + 30 && v.k < samples - 1 {
            last.insert(plant, v);
        }
    }
    drop(est);
    for (i, (plant, v)) in last.iter().enumerate() {
        let got = v.delta_model.unwrap();
        assert!(
            (got - delta(i)).abs() < 1e-6,
            "{plant}: {got} vs {}",
            delta(i)
        );
        assert_eq!(
            v.state,
            Some(if delta(i).abs() > 1e-9 {
                HealthState::Faulty
            } else {
                HealthState::Healthy
            })
        );
    }
    let mut statuses = Vec::new();
    for plant in plants {
        statuses.push(plant.finished().await);
    }
    assert!(statuses.iter().all(|st| st.published == samples));
    // Nothing lost: every sample of every plant received and processed.
    let deadline = tokio::time::Instant::now() + PATIENCE;
    loop {
        let st: DiagnoserStatus = status(&s, "fdi/_diagnoser/diagnoser/status").await;
        let plants = st.plants.as_ref().unwrap();
        let done = plants.len() == n && plants.values().all(|c| c.counts.processed == samples);
        if done {
            for (name, c) in plants {
                assert_eq!(c.counts.received, samples, "{name}: {c:?}");
                assert!(c.counts.rejected.is_empty(), "{name}: {c:?}");
            }
            break;
        }
        assert!(
            tokio::time::Instant::now() < deadline,
            "diagnoser behind: {st:?}"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let final_status: DiagnoserStatus = s.close().await;
    assert_eq!(final_status.plants.unwrap().len(), n);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn malformed_and_out_of_order_samples_are_counted_not_fatal() {
    let s = Service::start(DiagnoserOptions::default()).await;
    let publisher = s.declare_publisher("fdi/x/io").await.unwrap();
    // Samples published before the diagnoser's subscriber matches would be lost.
    let listener = publisher.matching_listener().await.unwrap();
    if !publisher.matching_status().await.unwrap().matching() {
        let m = tokio::time::timeout(PATIENCE, listener.recv_async())
            .await
            .unwrap()
            .unwrap();
        assert!(m.matching());
    }
    let good = |k: u64| format!(r#"{{"k": {k}, "t": {k}, "u": [0.5], "y": [0.1]}}"#);
    for payload in [
        good(0),
        "not json".to_string(),
        r#"{"k": 1, "t": 1, "u": [0.5, 1.0], "y": [0.1]}"#.to_string(),
        good(1),
        good(1),
        good(5),
    ] {
        publisher.put(payload).await.unwrap();
    }
    let st = accounted(&s, "x", 6).await;
    assert_eq!(st.counts.processed, 3, "{st:?}");
    assert_eq!(st.counts.rejected["malformed"], 1, "{st:?}");
    assert_eq!(st.counts.rejected["dimension"], 1, "{st:?}");
    assert_eq!(st.counts.rejected["out_of_order"], 1, "{st:?}");
    assert_eq!(st.counts.gaps, 1, "{st:?}");
    s.close().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_python_client_reads_estimates_injects_faults_and_manages_alarms() {
    let have_python = Command::new("python3")
        .args(["-c", "import zenoh"])
        .status()
        .is_ok_and(|s| s.success());
    if !have_python {
        assert!(
            std::env::var_os("MARKOV_FDI_REQUIRE_PYTHON").is_none() && !common::in_ci(),
            "MARKOV_FDI_REQUIRE_PYTHON or CI is set but python3 cannot import zenoh (pip install eclipse-zenoh==1.10.2)"
        );
        eprintln!("skipped: python3 cannot import zenoh (pip install eclipse-zenoh==1.10.2)");
        return;
    }
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let diag = spawn_diagnose(&["--listen", &endpoint]);
    let s = client_session(&endpoint).await;
    wait_alive(&s, "fdi/_diagnoser/diagnoser/alive").await;
    let _plant = spawn(&[
        "plant",
        "--config",
        PAPER,
        "--name",
        "py",
        "--rate-hz",
        "200",
        "--samples",
        "2000",
        "--mode",
        "client",
        "--connect",
        &endpoint,
    ]);
    wait_alive(&s, "fdi/py/alive/plant").await;
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/scripts/python_client.py");
    let out = Command::new("python3")
        .args([
            script,
            "--connect",
            &endpoint,
            "--plant",
            "py",
            "--delta",
            "0.25",
        ])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "python client failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("1 passed, 0 failed"), "{stdout}");
    // The operator's side too: the alarm acknowledged, the plant shelved and unshelved.
    for line in [
        "ack: acknowledged=[",
        "shelve: {",
        "second unshelve refused: plant py",
    ] {
        assert!(stdout.contains(line), "{line}: {stdout}");
    }
    let _ = s.close().await;
    let (ok, err) = terminate(diag);
    assert!(ok, "{err}");
}

#[test]
fn the_demo_runs_and_its_table_is_right() {
    let out = Command::new(env!("CARGO_BIN_EXE_markov-fdi"))
        .args(["demo", "--rate-hz", "2000"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rows: Vec<Vec<String>> = stdout
        .lines()
        .filter(|l| l.starts_with("| ["))
        .map(|l| l.split('|').map(|c| c.trim().to_string()).collect())
        .collect();
    assert_eq!(rows.len(), 4, "{stdout}");
    for (i, r) in rows.iter().enumerate() {
        // Columns: "", segment, true δ, δ_model mean ± sd, δ_ann mean ± sd, detected, settled, false alarms.
        let truth: f64 = r[2].parse().unwrap();
        let dm: f64 = r[3].split_whitespace().next().unwrap().parse().unwrap();
        let da: f64 = r[4].split_whitespace().next().unwrap().parse().unwrap();
        assert!(
            (dm - truth).abs() <= 0.01 && (da - truth).abs() <= 0.01,
            "{r:?}"
        );
        if i > 0 {
            assert!(
                r[5].ends_with("(+1)"),
                "detected at the first sample after the change: {r:?}"
            );
        }
        if truth == 0.0 {
            assert_eq!(r[7], "0", "false alarms: {r:?}");
        }
    }
    assert!(
        stdout.contains("published 800, received 800, processed 800"),
        "{stdout}"
    );
}

/// Run `markov-fdi bench --json` with `extra` arguments and return its report.
fn bench_report(extra: &[&str]) -> Value {
    let model = model_file();
    let mut args = vec![
        "bench",
        "--in-process",
        "--model",
        model.to_str().unwrap(),
        "--json",
        "--no-push-timing",
        "--grace-s",
        "10",
    ];
    args.extend(extra);
    let out = Command::new(env!("CARGO_BIN_EXE_markov-fdi"))
        .args(&args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "bench {extra:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

/// The bench's numbers agree with each other and with the diagnoser's counters (no
/// timing figure is asserted: on a loaded machine anything may be slow).
fn check_bench_trial(t: &Value, plants: u64) {
    let n = |f: &str| t[f].as_u64().unwrap_or_else(|| panic!("{f} in {t}"));
    let x = |f: &str| t[f].as_f64().unwrap_or_else(|| panic!("{f} in {t}"));
    assert_eq!(n("plants"), plants, "{t}");
    assert!(
        n("published") > 0 && n("published") <= n("scheduled"),
        "{t}"
    );
    assert_eq!(n("lost"), n("published") - n("estimated"), "{t}");
    assert!(x("sustained_per_s") <= x("offered_per_s") * 1.001, "{t}");
    assert_eq!(n("unexpected"), 0, "{t}");
    let lat = &t["latency"];
    assert_eq!(
        lat["count"].as_u64().unwrap() + n("unmatched"),
        n("estimated"),
        "{t}"
    );
    let d = &t["diagnoser"];
    assert_eq!(d["plants"], plants, "{t}");
    assert_eq!(
        d["received"], t["published"],
        "every published sample received: {t}"
    );
    assert_eq!(
        d["processed"].as_u64().unwrap() + d["rejected"].as_u64().unwrap(),
        d["received"].as_u64().unwrap(),
        "{t}"
    );
    assert_eq!(d["accounted"], true, "{t}");
    assert!(d["rss_bytes"].as_u64().is_some_and(|r| r > 0), "{t}");
}

#[test]
fn the_bench_runs_end_to_end_and_its_numbers_add_up() {
    // One sample per JSON message, then binary batches, over tcp/127.0.0.1.
    for extra in [
        &["--plants", "3", "--rate-hz", "200", "--duration-s", "1"][..],
        &[
            "--plants",
            "2",
            "--rate-hz",
            "400",
            "--duration-s",
            "1",
            "--batch",
            "8",
            "--encoding",
            "binary",
        ][..],
    ] {
        let r = bench_report(extra);
        let trials = r["trials"].as_array().unwrap();
        assert_eq!(trials.len(), 1, "{r}");
        let plants: u64 = extra[1].parse().unwrap();
        check_bench_trial(&trials[0], plants);
        // The diagnoser in the same process: with nothing else loaded, nothing is lost.
        assert_eq!(trials[0]["lost"], 0, "{r}");
    }
}

/// Publish raw payloads (with `encoding`) for `plant` once the diagnoser subscribes.
async fn publish_raw(
    s: &zenoh::Session,
    plant: &str,
    payloads: &[(Vec<u8>, zenoh::bytes::Encoding)],
) {
    let publisher = s
        .declare_publisher(format!("fdi/{plant}/io"))
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .await
        .unwrap();
    let listener = publisher.matching_listener().await.unwrap();
    if !publisher.matching_status().await.unwrap().matching() {
        let m = tokio::time::timeout(PATIENCE, listener.recv_async())
            .await
            .unwrap()
            .unwrap();
        assert!(m.matching());
    }
    for (p, e) in payloads {
        publisher.put(p.clone()).encoding(e.clone()).await.unwrap();
    }
}

/// Wait until the diagnoser has accounted for `total` samples of `plant`: received them
/// all, and processed or refused each.
async fn accounted(s: &zenoh::Session, plant: &str, total: u64) -> PlantCounters {
    let deadline = tokio::time::Instant::now() + PATIENCE;
    loop {
        // Not seen yet: the diagnoser answers with an error, counted as nothing.
        let st: PlantCounters = try_status(s, &format!("fdi/{plant}/status/diagnoser"))
            .await
            .unwrap_or_default();
        if st.counts.received == total && st.counts.accounted() {
            return st;
        }
        assert!(tokio::time::Instant::now() < deadline, "{plant}: {st:?}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn batched_payloads_give_the_same_estimates_and_bad_ones_are_counted() {
    use markov_fdi::service::wire::write_json_sample;
    use markov_fdi::service::wire::{binary_encoding, write_binary_batch, write_json_batch};
    use zenoh::bytes::Encoding;
    let s = Service::start(DiagnoserOptions::default()).await;
    let config = Config::paper();
    // 90 samples of the simulated paper plant: one per message to plant "one", the
    // same as a JSON batch of 40 and a binary batch of 50 to plant "many".
    let mut plant = config.plant(3).unwrap();
    let (mut u, mut y) = ([0.0], [0.0]);
    let values: Vec<f64> = (0..90)
        .flat_map(|_| {
            plant.step(&mut u, &mut y);
            [u[0], y[0]]
        })
        .collect();
    let one_est = s.declare_subscriber("fdi/one/estimate").await.unwrap();
    let many_est = s.declare_subscriber("fdi/many/estimate").await.unwrap();
    let singles: Vec<_> = values
        .chunks(2)
        .enumerate()
        .map(|(k, r)| {
            let mut b = Vec::new();
            write_json_sample(&mut b, k as u64, k as f64, &r[..1], &r[1..]);
            (b, Encoding::APPLICATION_JSON)
        })
        .collect();
    publish_raw(&s, "one", &singles).await;
    let (mut jb, mut bb) = (Vec::new(), Vec::new());
    write_json_batch(&mut jb, 0, 1, 1, &values[..80]);
    write_binary_batch(&mut bb, 40, 1, 1, &values[80..]);
    publish_raw(
        &s,
        "many",
        &[(jb, Encoding::APPLICATION_JSON), (bb, binary_encoding())],
    )
    .await;
    let deadline = tokio::time::Instant::now() + PATIENCE;
    let mut one = Vec::new();
    while one.len() < 90 {
        let m = tokio::time::timeout_at(deadline, one_est.recv_async())
            .await
            .unwrap()
            .unwrap();
        one.push(serde_json::from_slice::<Estimate>(&m.payload().to_bytes()).unwrap());
    }
    let mut many = Vec::new();
    let mut sizes = Vec::new();
    while many.len() < 90 {
        let m = tokio::time::timeout_at(deadline, many_est.recv_async())
            .await
            .unwrap()
            .unwrap();
        let batch: Vec<Estimate> = serde_json::from_slice(&m.payload().to_bytes())
            .expect("a batch is answered with an array");
        sizes.push(batch.len());
        many.extend(batch);
    }
    assert_eq!(sizes, [40, 50]);
    // Same samples, same estimates, field for field.
    assert_eq!(one, many);
    assert!(many.iter().enumerate().all(|(k, e)| e.k == k as u64));
    assert_eq!(many[89].state, Some(HealthState::Healthy));
    drop((one_est, many_est));
    // Malformed and refused variants on "bad": each counted, nothing fatal.
    let bin = |k0: u64, m: usize, vals: &[f64]| {
        let mut b = Vec::new();
        write_binary_batch(&mut b, k0, m, 1, vals);
        (b, binary_encoding())
    };
    let json = |t: &str| (t.as_bytes().to_vec(), Encoding::APPLICATION_JSON);
    let mut truncated = bin(0, 1, &values[..6]);
    truncated.0.pop();
    let mut version = bin(0, 1, &values[..6]);
    version.0[4] = 9;
    let payloads = vec![
        bin(0, 1, &values[..20]),                               // k 0..9 processed
        truncated,                                              // malformed (1)
        version,                                                // malformed (1)
        json(r#"{"k0": 10, "u": [[1], [2]], "y": [[1]]}"#),     // malformed (1)
        json(r#"{"k0": 10, "k": 10, "u": [[1]], "y": [[1]]}"#), // malformed (1)
        (Vec::new(), Encoding::APPLICATION_JSON),               // malformed (1)
        bin(10, 2, &values[..9]),                               // m = 2: dimension (3)
        bin(5, 1, &values[..8]),                                // k 5..8: out of order (4)
        json(r#"{"k0": 10, "u": [[0.1], [0.2, 0.3], [0.4]], "y": [[1], [2], [3]]}"#), // 10, 12 processed (gap), 11 dimension
        bin(13, 1, &[0.5, f64::NAN, 0.5, 0.25]), // 13 non-finite, 14 processed (gap)
    ];
    publish_raw(&s, "bad", &payloads).await;
    let st = accounted(&s, "bad", 10 + 5 + 3 + 4 + 3 + 2).await;
    assert_eq!(st.counts.messages, payloads.len() as u64, "{st:?}");
    assert_eq!(st.counts.processed, 10 + 2 + 1, "{st:?}");
    assert_eq!(st.counts.rejected["malformed"], 5, "{st:?}");
    assert_eq!(st.counts.rejected["dimension"], 3 + 1, "{st:?}");
    assert_eq!(st.counts.rejected["out_of_order"], 4, "{st:?}");
    assert_eq!(st.counts.rejected["non_finite"], 1, "{st:?}");
    assert_eq!(st.counts.gaps, 2, "{st:?}");
    assert_eq!(st.last_k, Some(14), "{st:?}");
    let selector = "fdi/_diagnoser/diagnoser/status?plants=none;plants_prefix=ba";
    let raw: Value = status(&s, selector).await;
    assert!(
        raw.get("plants").is_none(),
        "plants=none leaves the key out: {raw}"
    );
    let all: DiagnoserStatus = status(&s, selector).await;
    assert_eq!(all.totals.plants, 1, "{all:?}");
    assert_eq!(all.totals.counts.received, 27, "{all:?}");
    assert!(all.cpu_s.is_some() && all.rss_bytes.is_some(), "{all:?}");
    let final_status = s.close().await;
    assert_eq!(final_status.totals.counts.received, 90 + 90 + 27);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_overloaded_diagnoser_sheds_messages_and_counts_every_one() {
    use markov_fdi::service::wire::write_json_sample;
    use zenoh::bytes::Encoding;
    // One worker with a queue of one message and no enqueue timeout: whether
    // messages are dropped depends on the machine's speed, the accounting must not.
    let s = Service::start(DiagnoserOptions {
        workers: 1,
        queue_capacity: 1,
        enqueue_timeout: Duration::ZERO,
        ..DiagnoserOptions::default()
    })
    .await;
    let n = 2000u64;
    let payloads: Vec<_> = (0..n)
        .map(|k| {
            let mut b = Vec::new();
            let x = (k as f64 * 0.37).sin();
            write_json_sample(&mut b, k, k as f64, &[x], &[0.5 * x]);
            (b, Encoding::APPLICATION_JSON)
        })
        .collect();
    publish_raw(&s, "q", &payloads).await;
    let st = accounted(&s, "q", n).await;
    assert!(
        st.counts.rejected.keys().all(|r| r == "queue_full"),
        "only queue_full can refuse these samples: {st:?}"
    );
    let dropped = st.counts.rejected.get("queue_full").copied().unwrap_or(0);
    assert_eq!(st.counts.processed + dropped, n, "{st:?}");
    eprintln!("queue_full: {dropped} of {n}");
    s.close().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_diverging_plant_warns_stops_and_never_publishes_non_finite_samples() {
    let s = local_session().await;
    let config = common::paper_toml()
        .set("fault.0.allow_unstable", true)
        .config();
    let io = s.declare_subscriber("fdi/div/io").await.unwrap();
    let plant = Plant::spawn(
        &s,
        "div",
        config,
        1,
        // 1 kHz: the test does not read io while it sends the two commands, and a
        // plant running flat out would fill the subscriber's queue meanwhile.
        PlantOptions {
            publish_truth: false,
            history: 256,
            ..plant_opts(1_000_000, 1000.0)
        },
    )
    .alive()
    .await;
    let client = Client::new(s.clone(), "fdi").unwrap();
    // Inside the stable interval: no warning.
    let ack = client
        .inject("div", &FaultCommand::set("a_row1", 0.3), PATIENCE)
        .await
        .unwrap();
    assert!(ack.warning.is_none(), "{ack:?}");
    // δ = 2 is far outside (−1.3, 0.45): allowed by the config, with a warning.
    let ack = client
        .inject("div", &FaultCommand::set("a_row1", 2.0), PATIENCE)
        .await
        .unwrap();
    let warning = ack.warning.clone().expect("an unstable plant is announced");
    assert!(warning.contains("unstable"), "{warning}");
    // Read every sample until the plant stops (reading meanwhile: a full subscriber
    // queue would hold the plant's Block puts); each one finite and within the limit.
    let check = |m: zenoh::sample::Sample| {
        let sample: IoSample = serde_json::from_slice(&m.payload().to_bytes()).unwrap();
        assert!(
            sample
                .y
                .iter()
                .chain(&sample.u)
                .all(|v| v.abs() <= DIVERGENCE_LIMIT),
            "{sample:?}"
        );
        sample.k
    };
    let deadline = tokio::time::Instant::now() + PATIENCE;
    let (cancel, mut plant) = (plant.cancel, plant.task);
    let mut ks = Vec::new();
    let status = loop {
        tokio::select! {
            r = &mut plant => break r.unwrap().unwrap(),
            m = tokio::time::timeout_at(deadline, io.recv_async()) => {
                ks.push(check(m.expect("the plant stops within PATIENCE").unwrap()));
            }
        }
    };
    // Local delivery is done when the put returns: what is left is queued already.
    while let Ok(Some(m)) = io.try_recv() {
        ks.push(check(m));
    }
    let diverged = status.diverged_at_k.expect("the plant diverged");
    assert!(status.published < 1_000_000, "{status:?}");
    assert_eq!(status.published, diverged, "{status:?}");
    assert_eq!(
        ks.len() as u64,
        status.published,
        "every published sample read"
    );
    assert_eq!(ks.last(), Some(&(diverged - 1)));
    cancel.cancel();
    let _ = s.close().await;
}

/// Publish one valid sample on `fdi/<plant>/io` from `s` (no declaration per key).
async fn put_sample(s: &zenoh::Session, plant: &str, k: u64) {
    let mut b = Vec::new();
    markov_fdi::service::wire::write_json_sample(&mut b, k, k as f64, &[0.5], &[0.1]);
    s.put(format!("fdi/{plant}/io"), b)
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .await
        .unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_flood_of_plant_ids_is_capped_and_the_real_plant_keeps_its_estimates() {
    let cap = 50usize;
    let s = Service::start(DiagnoserOptions {
        max_plants: cap,
        ..DiagnoserOptions::default()
    })
    .await;
    let est = s.declare_subscriber("fdi/real/estimate").await.unwrap();
    let plant = Plant::spawn(&s, "real", Config::paper(), 11, plant_opts(100_000, 200.0))
        .alive()
        .await;
    estimates_until(&est, |e| e.k >= 30).await;
    let rss = |st: &DiagnoserStatus| st.rss_bytes.unwrap_or(0) as f64 / (1 << 20) as f64;
    let before: DiagnoserStatus = status(&s, "fdi/_diagnoser/diagnoser/status?plants=none").await;
    // 10⁴ forged plant ids, one valid sample each.
    let ids = 10_000u64;
    for i in 0..ids {
        put_sample(&s, &format!("flood{i}"), 0).await;
    }
    let ack = command(&s, "real", r#"{"direction": "a_row1", "delta": 0.3}"#)
        .await
        .unwrap();
    let e = estimates_until(&est, |e| e.k >= ack.from_k + 30).await;
    assert!((e.delta_model.unwrap() - 0.3).abs() < 1e-6, "{e:?}");
    assert_eq!(e.state, Some(HealthState::Faulty));
    // Every forged message is either refused at the cap or accounted to its plant.
    let deadline = tokio::time::Instant::now() + PATIENCE;
    let after = loop {
        let st: DiagnoserStatus =
            status(&s, "fdi/_diagnoser/diagnoser/status?plants_prefix=flood").await;
        if st.refused_plants + st.totals.counts.messages == ids {
            break st;
        }
        assert!(tokio::time::Instant::now() < deadline, "{st:?}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    let grown = rss(&after) - rss(&before);
    eprintln!(
        "RSS {:.1} MiB -> {:.1} MiB after {ids} forged ids",
        rss(&before),
        rss(&after)
    );
    let plants = after.plants.as_ref().unwrap();
    assert_eq!(
        plants.len(),
        cap - 1,
        "the real plant holds one of the {cap} places"
    );
    assert_eq!(after.refused_plants, ids - (cap as u64 - 1), "{after:?}");
    // Unbounded, 10⁴ estimators of this plant would take ~330 MiB (34.5 KB each,
    // examples/plant_memory; measured 293 MiB); the cap keeps that to 49 of them. The
    // process RSS also carries the other tests of this binary running alongside
    // (sessions, plants, queues), hence a bound well above the capped growth (~1.5 MiB
    // alone) and well below the uncapped one.
    assert!(grown < 128.0, "RSS grew by {grown:.1} MiB");
    plant.stop().await;
    s.close().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn idle_plants_are_evicted_and_start_afresh() {
    let s = Service::start(DiagnoserOptions {
        idle_timeout: Some(Duration::from_millis(300)),
        ..DiagnoserOptions::default()
    })
    .await;
    for k in 0..5 {
        put_sample(&s, "sleepy", k).await;
    }
    let st = accounted(&s, "sleepy", 5).await;
    assert_eq!(st.counts.processed, 5);
    // Nothing more for "sleepy": it leaves the status once the idle timeout has passed.
    let deadline = tokio::time::Instant::now() + PATIENCE;
    loop {
        let st: DiagnoserStatus = status(&s, "fdi/_diagnoser/diagnoser/status").await;
        if st.evicted_plants == 1 {
            assert!(st.plants.unwrap().is_empty());
            assert_eq!(st.evicted_samples, 0);
            break;
        }
        assert!(tokio::time::Instant::now() < deadline, "{st:?}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert!(
        try_status::<PlantCounters>(&s, "fdi/sleepy/status/diagnoser")
            .await
            .is_none()
    );
    // It comes back as a new plant: a fresh window, k may start anywhere.
    put_sample(&s, "sleepy", 1000).await;
    let st = accounted(&s, "sleepy", 1).await;
    assert_eq!(
        (st.counts.processed, st.window_fill, st.counts.gaps),
        (1, 1, 0)
    );
    s.close().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_plant_that_dies_goes_stale_with_a_final_alarm() {
    use markov_fdi::message::Alarm;
    let s = Service::start(DiagnoserOptions::default()).await;
    let alarms = s.declare_subscriber("fdi/mortal/alarm").await.unwrap();
    let est = s.declare_subscriber("fdi/mortal/estimate").await.unwrap();
    let plant = Plant::spawn(&s, "mortal", Config::paper(), 5, plant_opts(100_000, 200.0))
        .alive()
        .await;
    let last = estimates_until(&est, |e| e.state.is_some()).await;
    drop(est);
    // The plant stops: its liveliness token goes with it.
    let status = plant.stop().await;
    let deadline = tokio::time::Instant::now() + PATIENCE;
    let stale = loop {
        let m = tokio::time::timeout_at(deadline, alarms.recv_async())
            .await
            .expect("a stale alarm")
            .unwrap();
        let a: Alarm = serde_json::from_slice(&m.payload().to_bytes()).unwrap();
        if a.to == Some(HealthState::Stale) {
            break a;
        }
    };
    assert_eq!(stale.from, Some(HealthState::Healthy), "{stale:?}");
    assert!(
        stale.k >= last.k && stale.k < status.published,
        "{stale:?} {status:?}"
    );
    let st = accounted(&s, "mortal", status.published).await;
    assert_eq!(st.state, Some(HealthState::Stale), "{st:?}");
    s.close().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn late_messages_are_shed_within_the_latency_budget_and_the_reset_is_stated() {
    use markov_fdi::message::WindowReset;
    use markov_fdi::service::wire::{MAX_BATCH, binary_encoding, write_binary_batch};
    // One worker, a queue that never fills, a 5 ms budget.
    let s = Service::start(DiagnoserOptions {
        workers: 1,
        queue_capacity: 100_000,
        latency_budget: Some(Duration::from_millis(5)),
        ..DiagnoserOptions::default()
    })
    .await;
    let est = s.declare_subscriber("fdi/b/estimate").await.unwrap();
    publish_raw(&s, "b", &(0..30).map(made_up).collect::<Vec<_>>()).await;
    accounted(&s, "b", 30).await;
    // Plant a's batch of 16 384 samples keeps the worker busy for well over 5 ms (even
    // at 1 µs a sample, below the method's floor: 16 ms); b's messages queued behind it
    // wait that long and are shed.
    let n_a = MAX_BATCH / 4;
    let values: Vec<f64> = (0..n_a * 2).map(|i| (i as f64 * 0.01).sin()).collect();
    let mut batch = Vec::new();
    write_binary_batch(&mut batch, 0, 1, 1, &values);
    publish_raw(&s, "a", &[(batch, binary_encoding())]).await;
    publish_raw(&s, "b", &(30..60).map(made_up).collect::<Vec<_>>()).await;
    let st = accounted(&s, "b", 60).await;
    assert_eq!(st.counts.processed, 30, "{st:?}");
    assert_eq!(st.counts.rejected.get("late"), Some(&30), "{st:?}");
    // The stream goes on: the first estimate after the shed samples says why the window
    // is empty again. (On a loaded machine one of these may wait past 5 ms as well: it is
    // then shed too, and the next estimate states that reset.)
    publish_raw(&s, "b", &(60..70).map(made_up).collect::<Vec<_>>()).await;
    let st = accounted(&s, "b", 70).await;
    let n_after = st.counts.processed - 30;
    assert!(n_after >= 1, "all ten shed: {st:?}");
    assert_eq!(st.counts.rejected["late"], 30 + 10 - n_after, "{st:?}");
    let deadline = tokio::time::Instant::now() + PATIENCE;
    let mut after = Vec::new();
    while (after.len() as u64) < n_after {
        for e in next_estimates(&est, deadline).await {
            if e.k >= 60 {
                after.push(e);
            }
        }
    }
    assert_eq!(
        after[0].reset,
        Some(WindowReset::Overload),
        "{:?}",
        after[0]
    );
    assert!(
        after
            .iter()
            .all(|e| matches!(e.reset, None | Some(WindowReset::Overload))),
        "{after:?}"
    );
    let resets = after.iter().filter(|e| e.reset.is_some()).count() as u64;
    assert_eq!(st.counts.gaps, resets, "one gap per reset: {st:?}");
    let fin = s.close().await;
    assert_eq!(fin.plants.unwrap()["a"].counts.processed, n_a as u64);
}

/// Sample k of a made-up one-input one-output stream, as a one-sample JSON payload.
fn made_up(k: u64) -> (Vec<u8>, zenoh::bytes::Encoding) {
    let [u, y] = made_up_row(k);
    let mut b = Vec::new();
    markov_fdi::service::wire::write_json_sample(&mut b, k, k as f64, &[u], &[y]);
    (b, zenoh::bytes::Encoding::APPLICATION_JSON)
}

fn made_up_row(k: u64) -> [f64; 2] {
    let x = (k as f64 * 0.37).sin();
    [x, 0.5 * x + 0.1 * (k as f64 * 1.3).cos()]
}

/// Answer a history query with the made-up samples `from..until` (one binary batch).
async fn reply_history(q: &zenoh::query::Query, from: u64, until: u64) {
    use markov_fdi::service::wire::{binary_encoding, write_binary_batch};
    let values: Vec<f64> = (from..until).flat_map(made_up_row).collect();
    let mut b = Vec::new();
    write_binary_batch(&mut b, from, 1, 1, &values);
    q.reply(q.key_expr().clone(), b)
        .encoding(binary_encoding())
        .await
        .unwrap();
}

/// A kill -9 of a diagnoser, in process: its tasks stop and its windows are gone (a
/// separate process is killed for real in scripts/restart_figures.sh). A new diagnoser
/// fills the window from the plant's history: its first Estimate is a full window with
/// the exact δ, not T − 1 samples of nulls.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_restarted_diagnoser_fills_the_window_from_the_plants_history() {
    let mut s = Service::start(DiagnoserOptions::default()).await;
    let est = s.declare_subscriber("fdi/warm/estimate").await.unwrap();
    let plant = Plant::spawn(&s, "warm", Config::paper(), 3, plant_opts(100_000, 500.0))
        .alive()
        .await;
    estimates_until(&est, |e| e.k >= 30).await;
    let ack = command(&s, "warm", r#"{"direction": "a_row1", "delta": 0.2}"#)
        .await
        .unwrap();
    let e = estimates_until(&est, |e| e.k >= ack.from_k + 30).await;
    assert!((e.delta_model.unwrap() - 0.2).abs() < 1e-6, "{e:?}");
    s.stop_diagnoser().await;
    // The plant goes on without a diagnoser for at least a window's worth of samples.
    let stopped_at = e.k;
    let deadline = tokio::time::Instant::now() + PATIENCE;
    loop {
        let st: PlantStatus = status(&s, "fdi/warm/status/plant").await;
        if st.k > stopped_at + 50 {
            break;
        }
        assert!(tokio::time::Instant::now() < deadline, "{st:?}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    // Estimates of the first diagnoser still in the subscriber's queue are skipped.
    while est.try_recv().ok().flatten().is_some() {}
    let restart = std::time::Instant::now();
    let k_restart = status::<PlantStatus>(&s, "fdi/warm/status/plant").await.k;
    let alarms = s.declare_subscriber("fdi/warm/alarm").await.unwrap();
    s.start_diagnoser(DiagnoserOptions::default()).await;
    let first = next_estimates(&est, tokio::time::Instant::now() + PATIENCE).await[0].clone();
    let waited = restart.elapsed();
    eprintln!(
        "restart: first estimate at k = {} ({} samples after k = {k_restart}), {:.1} ms",
        first.k,
        first.k.saturating_sub(k_restart),
        waited.as_secs_f64() * 1e3
    );
    assert!(first.k >= k_restart, "{first:?}");
    assert_eq!(first.state, Some(HealthState::Faulty), "{first:?}");
    assert!((first.delta_model.unwrap() - 0.2).abs() < 1e-6, "{first:?}");
    assert_eq!(first.reset, None, "{first:?}");
    let st: PlantCounters = status(&s, "fdi/warm/status/diagnoser").await;
    assert_eq!(st.counts.history_fills, 1, "{st:?}");
    assert_eq!(st.counts.replayed, 22, "T − 1 = 22 samples: {st:?}");
    assert_eq!(st.counts.gaps, 0, "{st:?}");
    // The fault's alarm is raised again by the new diagnoser (at its first full window,
    // the first live sample), and shown in its status.
    let m = tokio::time::timeout(PATIENCE, alarms.recv_async())
        .await
        .expect("the active alarm, announced")
        .unwrap();
    let alarm: markov_fdi::message::Alarm =
        serde_json::from_slice(&m.payload().to_bytes()).unwrap();
    assert_eq!(
        alarm.event,
        markov_fdi::message::AlarmEvent::Raise,
        "{alarm:?}"
    );
    assert_eq!((alarm.id, alarm.k), (Some(first.k), first.k), "{alarm:?}");
    assert_eq!(
        st.active_alarm.as_ref().and_then(|a| a.id),
        alarm.id,
        "{st:?}"
    );
    drop(est);
    let published = plant.stop().await.published;
    let st = accounted(&s, "warm", published - first.k).await;
    assert_eq!(st.counts.processed, published - first.k, "{st:?}");
    s.close().await;
}

/// Samples lost on the way (a link or router outage): the gap is filled from the plant's
/// history, so the window does not reset; without a usable history it resets as before.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_gap_is_filled_from_the_history_or_resets_the_window() {
    use markov_fdi::message::WindowReset;
    let s = Service::start(DiagnoserOptions::default()).await;
    // The history of plant "lossy" (the test answers for it): samples 30..35 only, the
    // ones the diagnoser will miss. Plant "cold" has no history queryable.
    let history = s.declare_queryable("fdi/lossy/history").await.unwrap();
    let answered = tokio::spawn(async move {
        let q = tokio::time::timeout(PATIENCE, history.recv_async())
            .await
            .expect("a history query")
            .unwrap();
        reply_history(&q, 30, 35).await;
        q.parameters().to_string()
    });
    let est = s.declare_subscriber("fdi/*/estimate").await.unwrap();
    for plant in ["lossy", "cold"] {
        let sent: Vec<_> = (0..30).chain(35..60).map(made_up).collect();
        publish_raw(&s, plant, &sent).await;
    }
    assert_eq!(
        answered.await.unwrap(),
        "from=30",
        "only the missing samples asked for"
    );
    let lossy = accounted(&s, "lossy", 55).await;
    assert_eq!(lossy.counts.processed, 55, "{lossy:?}");
    assert_eq!(
        (
            lossy.counts.gaps,
            lossy.counts.replayed,
            lossy.counts.history_fills
        ),
        (0, 5, 1),
        "{lossy:?}"
    );
    let cold = accounted(&s, "cold", 55).await;
    assert_eq!(
        (
            cold.counts.gaps,
            cold.counts.replayed,
            cold.counts.history_fills
        ),
        (1, 0, 0),
        "{cold:?}"
    );
    // The Estimate at k = 35 of each: the filled window goes on, the other restarts.
    let deadline = tokio::time::Instant::now() + PATIENCE;
    let mut at35 = BTreeMap::new();
    while at35.len() < 2 {
        let m = tokio::time::timeout_at(deadline, est.recv_async())
            .await
            .expect("estimates")
            .unwrap();
        let e: Estimate = serde_json::from_slice(&m.payload().to_bytes()).unwrap();
        if e.k == 35 {
            at35.insert(m.key_expr().to_string(), e);
        }
    }
    let (lossy35, cold35) = (&at35["fdi/lossy/estimate"], &at35["fdi/cold/estimate"]);
    assert_eq!(lossy35.reset, None, "{lossy35:?}");
    assert_eq!(cold35.reset, Some(WindowReset::Gap), "{cold35:?}");
    assert!(
        lossy35.state.is_some() || lossy35.error.is_some(),
        "a full window: {lossy35:?}"
    );
    assert!(
        cold35.state.is_none() && cold35.error.is_none(),
        "an empty window: {cold35:?}"
    );
    s.close().await;
}

/// A router-mode session listening on `endpoint` (a real zenoh router).
async fn open_router(endpoint: &str) -> zenoh::Session {
    let c = session::zenoh_config(&SessionOptions {
        mode: Some("router".into()),
        listen: vec![endpoint.to_string()],
        ..SessionOptions::default()
    })
    .unwrap();
    zenoh::open(c).await.unwrap()
}

/// The router topology: plant, diagnoser and observer are clients of one router. The
/// router is closed and a new one opened on the same port; nobody is restarted: the
/// clients reconnect by themselves (their sessions retry after 0.1 s, then every second
/// at most), the samples lost meanwhile are filled from the plant's history, and the
/// observer's estimates and commands work again.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn plants_diagnoser_and_clients_survive_a_router_restart() {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let router = open_router(&endpoint).await;
    let member = || {
        session::zenoh_config(&SessionOptions {
            mode: Some("client".into()),
            connect: vec![endpoint.clone()],
            ..SessionOptions::default()
        })
        .unwrap()
    };
    let (sp, sd, so) = (
        zenoh::open(member()).await.unwrap(),
        zenoh::open(member()).await.unwrap(),
        zenoh::open(member()).await.unwrap(),
    );
    let sd = Service::on(sd, DiagnoserOptions::default()).await;
    let est = so.declare_subscriber("fdi/r/estimate").await.unwrap();
    let plant = Plant::spawn(
        &sp,
        "r",
        Config::paper(),
        8,
        PlantOptions {
            history: 8192,
            ..plant_opts(1_000_000, 500.0)
        },
    );
    wait_alive(&so, "fdi/r/alive/plant").await;
    let before = estimates_until(&est, |e| e.k >= 50).await;
    router.close().await.unwrap();
    let down = std::time::Instant::now();
    // The outage itself (the scenario, not a synchronisation): 0.3 s without a router,
    // about 150 samples that reach nobody.
    tokio::time::sleep(Duration::from_millis(300)).await;
    let router = open_router(&endpoint).await;
    let up = std::time::Instant::now();
    // Skip what was queued before the outage; the next estimate comes after it.
    let first = estimates_until(&est, |e| e.k > before.k + 50).await;
    let resumed = up.elapsed();
    assert!(first.state.is_some(), "a full window at once: {first:?}");
    assert_eq!(first.reset, None, "{first:?}");
    // Commands reach the plant again.
    let ack = command(&so, "r", r#"{"direction": "a_row1", "delta": 0.2}"#)
        .await
        .unwrap();
    let e = estimates_until(&est, |e| e.k >= ack.from_k + 30).await;
    assert!((e.delta_model.unwrap() - 0.2).abs() < 1e-6, "{e:?}");
    eprintln!(
        "router down {:.0} ms; stream back {:.0} ms after the new router opened",
        (up - down).as_secs_f64() * 1e3,
        resumed.as_secs_f64() * 1e3
    );
    // More than a window was lost: the window restarted (one gap) and was filled at once
    // with the T − 1 samples before the first one after the outage.
    let st: PlantCounters = status(&so, "fdi/r/status/diagnoser").await;
    assert_eq!(
        (st.counts.gaps, st.counts.history_fills, st.counts.replayed),
        (1, 1, 22),
        "{st:?}"
    );
    drop(est);
    let published = plant.stop().await.published;
    // Every sample that reached the diagnoser is accounted for; the lost ones are not
    // counted as received (they never arrived).
    let deadline = tokio::time::Instant::now() + PATIENCE;
    let st = loop {
        let st: PlantCounters = status(&so, "fdi/r/status/diagnoser").await;
        if st.last_k == Some(published - 1) && st.counts.accounted() {
            break st;
        }
        assert!(tokio::time::Instant::now() < deadline, "{st:?}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    assert!(st.counts.rejected.is_empty(), "{st:?}");
    assert!(
        st.counts.processed + st.counts.replayed < published,
        "{st:?}"
    );
    sd.close().await;
    for s in [sp, so, router] {
        let _ = s.close().await;
    }
}

/// The latency budget counts from a sample's publication time stamp (plants and `bench`
/// stamp theirs): a sample that spent longer than the budget upstream — in a sender's or
/// a router's queue — is shed at once, even if the diagnoser itself is idle. A stamp
/// over a minute old is taken for a clock problem: that sample is aged from its arrival.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn samples_older_than_the_budget_since_publication_are_shed() {
    use markov_fdi::message::WindowReset;
    use zenoh::time::{NTP64, Timestamp};
    let s = Service::start(DiagnoserOptions::default()).await;
    let est = s.declare_subscriber("fdi/aged/estimate").await.unwrap();
    let publisher = s
        .declare_publisher("fdi/aged/io")
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .await
        .unwrap();
    let id = *s.new_timestamp().get_id();
    let stamp = |ago: Duration| {
        let at = std::time::SystemTime::now() - ago;
        Timestamp::new(
            NTP64::from(at.duration_since(std::time::UNIX_EPOCH).unwrap()),
            id,
        )
    };
    let put = |k: u64, ago: Duration| {
        let x = (k as f64 * 0.37).sin();
        let mut b = Vec::new();
        markov_fdi::service::wire::write_json_sample(&mut b, k, k as f64, &[x], &[0.5 * x]);
        publisher.put(b).timestamp(stamp(ago))
    };
    for k in 0..10 {
        put(k, Duration::ZERO).await.unwrap();
    }
    accounted(&s, "aged", 10).await;
    // Published 1 s ago (10× the default budget of 100 ms): shed as late.
    for k in 10..15 {
        put(k, Duration::from_secs(1)).await.unwrap();
    }
    // Two minutes old: a clock problem, not a wait; aged from the arrival.
    put(15, Duration::from_secs(120)).await.unwrap();
    let st = accounted(&s, "aged", 16).await;
    assert_eq!(st.counts.rejected.get("late"), Some(&5), "{st:?}");
    assert_eq!(st.counts.processed, 11, "{st:?}");
    let deadline = tokio::time::Instant::now() + PATIENCE;
    let e15 = loop {
        if let Some(e) = next_estimates(&est, deadline)
            .await
            .into_iter()
            .find(|e| e.k == 15)
        {
            break e;
        }
    };
    assert_eq!(e15.reset, Some(WindowReset::Overload), "{e15:?}");
    s.close().await;
}

/// Two gaps, the second among the messages held while the first one's history is
/// fetched: the second hold takes the rest of the held messages in order, and both gaps
/// are filled (a regression test: the second hold used to replace the first's messages).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_gap_among_held_messages_is_filled_too() {
    let s = Service::start(DiagnoserOptions::default()).await;
    let history = s.declare_queryable("fdi/twice/history").await.unwrap();
    publish_raw(&s, "twice", &(0..10).map(made_up).collect::<Vec<_>>()).await;
    accounted(&s, "twice", 10).await;
    // k = 15 (a gap: held, history asked), then 20 (a second gap, among the held ones)
    // and 21..26, all published before the first query is answered.
    let later: Vec<_> = [15].into_iter().chain(20..26).map(made_up).collect();
    publish_raw(&s, "twice", &later).await;
    let mut asked = Vec::new();
    for _ in 0..2 {
        let q = tokio::time::timeout(PATIENCE, history.recv_async())
            .await
            .expect("a history query")
            .unwrap();
        let from: u64 = q.parameters().get("from").unwrap().parse().unwrap();
        let until = if from == 10 { 15 } else { 20 };
        reply_history(&q, from, until).await;
        asked.push(from);
    }
    assert_eq!(asked, [10, 16]);
    let st = accounted(&s, "twice", 17).await;
    assert_eq!(st.counts.processed, 17, "{st:?}");
    assert_eq!(
        (st.counts.gaps, st.counts.replayed, st.counts.history_fills),
        (0, 9, 2),
        "{st:?}"
    );
    assert_eq!(st.last_k, Some(25), "{st:?}");
    s.close().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_alarm_is_raised_listed_in_the_status_and_cleared_with_its_id() {
    use markov_fdi::message::{Alarm, AlarmEvent};
    let s = Service::start(DiagnoserOptions::default()).await;
    let alarms = s.declare_subscriber("fdi/alarmed/alarm").await.unwrap();
    let est = s.declare_subscriber("fdi/alarmed/estimate").await.unwrap();
    let plant = Plant::spawn(
        &s,
        "alarmed",
        Config::paper(),
        3,
        plant_opts(1_000_000, 500.0),
    )
    .alive()
    .await;
    estimates_until(&est, |e| e.state == Some(HealthState::Healthy)).await;
    let next_alarm = |event: AlarmEvent| {
        let alarms = &alarms;
        async move {
            let deadline = tokio::time::Instant::now() + PATIENCE;
            loop {
                let m = tokio::time::timeout_at(deadline, alarms.recv_async())
                    .await
                    .unwrap_or_else(|_| panic!("no {event:?} alarm"))
                    .unwrap();
                let a: Alarm = serde_json::from_slice(&m.payload().to_bytes()).unwrap();
                if a.event == event {
                    return a;
                }
            }
        }
    };
    // The status of the plant until `done` holds (bounded by PATIENCE).
    let status_until = |done: fn(&PlantCounters) -> bool| {
        let s = &s;
        async move {
            let deadline = tokio::time::Instant::now() + PATIENCE;
            loop {
                let st: PlantCounters = status(s, "fdi/alarmed/status/diagnoser").await;
                if done(&st) {
                    return st;
                }
                assert!(tokio::time::Instant::now() < deadline, "{st:?}");
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
        }
    };
    command(&s, "alarmed", r#"{"direction": "a_row1", "delta": 0.2}"#)
        .await
        .unwrap();
    let raise = next_alarm(AlarmEvent::Raise).await;
    let id = raise.id.expect("a raise carries its id");
    assert_eq!(id, raise.k, "the id is the sample of the raise: {raise:?}");
    assert_eq!(raise.from, Some(HealthState::Healthy), "{raise:?}");
    assert!(
        matches!(raise.to, Some(HealthState::Transient | HealthState::Faulty)),
        "{raise:?}"
    );
    let st = status_until(|st| st.active_alarm.is_some()).await;
    let active = st.active_alarm.expect("an active alarm");
    assert_eq!(active.id, Some(id), "{active:?}");
    assert_ne!(active.event, AlarmEvent::Clear, "{active:?}");

    command(&s, "alarmed", r#"{"clear": true}"#).await.unwrap();
    let clear = next_alarm(AlarmEvent::Clear).await;
    assert_eq!(
        clear.id,
        Some(id),
        "the clear refers to the raise: {clear:?}"
    );
    assert!(clear.k > id, "{clear:?}");
    assert_eq!(clear.to, Some(HealthState::Healthy), "{clear:?}");
    let st = status_until(|st| st.active_alarm.is_none()).await;
    assert!(st.active_alarm.is_none(), "{st:?}");
    assert_eq!(st.state, Some(HealthState::Healthy), "{st:?}");

    plant.stop().await;
    s.close().await;
}

/// A subscriber that stops reading (a `watch` process stopped with SIGSTOP: its link's
/// buffers fill and zenoh's `Block` waits for it) holds up the publication of estimates,
/// not the diagnosis: the worker hands estimates to its outbox, drops those that find it
/// full and counts them as `unsent`. Every sample is still processed, and every estimate
/// not counted as unsent reaches a subscriber that does read.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_reader_that_stops_costs_unsent_estimates_not_the_diagnosis() {
    use markov_fdi::service::wire::{binary_encoding, write_binary_batch};
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let s = listening_session(&endpoint).await;
    // No latency budget: what is measured here is the output side, not the shedding.
    let opts = DiagnoserOptions {
        latency_budget: None,
        ..DiagnoserOptions::default()
    };
    let mut s = Service::on(s, opts).await;
    // The reader that reads: count every estimate of the plant it gets.
    let est = s.declare_subscriber("fdi/slow/estimate").await.unwrap();
    let (count_tx, count_rx) = tokio::sync::watch::channel(0u64);
    let counter = tokio::spawn(async move {
        let mut n = 0u64;
        while let Ok(sample) = est.recv_async().await {
            n += parse_estimates(&sample.payload().to_bytes()).unwrap().len() as u64;
            let _ = count_tx.send(n);
        }
    });
    // The reader that will stop, in its own process.
    let mut reader = spawn_reading(&[
        "watch",
        "--mode",
        "client",
        "--connect",
        &endpoint,
        "--plant",
        "slow",
        "--every-s",
        "0.001",
    ]);
    let lines = {
        let out = reader.0.stdout.take().unwrap();
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            use std::io::BufRead;
            for line in std::io::BufReader::new(out).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        rx
    };
    // Batches of 500 samples of a simulated paper plant (about 0.3 MB of estimates each).
    let (batch, batches) = (500usize, 200usize);
    let mut plant = Config::paper().plant(5).unwrap();
    let (mut u, mut y) = ([0.0], [0.0]);
    let payloads: Vec<_> = (0..batches)
        .map(|b| {
            let values: Vec<f64> = (0..batch)
                .flat_map(|_| {
                    plant.step(&mut u, &mut y);
                    [u[0], y[0]]
                })
                .collect();
            let mut p = Vec::new();
            write_binary_batch(&mut p, (b * batch) as u64, 1, 1, &values);
            (p, binary_encoding())
        })
        .collect();
    // One batch at a time until the reader shows an estimate (its subscription may
    // come after the first ones): then it is subscribed, and it is stopped.
    let (mut sent, mut subscribed) = (0, false);
    while !subscribed && sent < 10 {
        publish_raw(&s, "slow", &payloads[sent..sent + 1]).await;
        sent += 1;
        while let Ok(line) = lines.recv_timeout(Duration::from_secs(2)) {
            if line.starts_with("slow") {
                subscribed = true;
                break;
            }
        }
    }
    assert!(subscribed, "the reader printed no estimate");
    common::signal(&reader, "STOP");
    publish_raw(&s, "slow", &payloads[sent..]).await;
    let total = (batch * batches) as u64;
    let st = accounted(&s, "slow", total).await;
    // Nothing refused, everything processed; what could not leave is counted.
    assert_eq!(st.counts.processed, total, "{st:?}");
    assert!(st.counts.unsent > 0, "the outbox never filled: {st:?}");
    assert!(st.counts.unsent < total, "{st:?}");
    common::signal(&reader, "CONT");
    // Every estimate not counted as unsent reaches the reader that reads.
    let published = total - st.counts.unsent;
    let mut seen = count_rx.clone();
    let got = tokio::time::timeout(PATIENCE, seen.wait_for(|n| *n >= published))
        .await
        .map(|r| *r.unwrap())
        .unwrap_or_else(|_| *count_rx.borrow());
    assert_eq!(got, published, "{st:?}");
    drop(reader);
    let end = s.stop_diagnoser().await;
    // No more estimates came out after the status: the counts were final.
    assert_eq!(*count_rx.borrow(), published, "{end:?}");
    counter.abort();
    let _ = s.s.close().await;
}

/// The warnings of this test binary, kept to be read by the tests (one subscriber for
/// the whole binary: the first test that asks installs it).
fn warnings() -> std::sync::Arc<std::sync::Mutex<Vec<u8>>> {
    use std::sync::{Arc, Mutex, OnceLock};
    static LOG: OnceLock<Arc<Mutex<Vec<u8>>>> = OnceLock::new();
    LOG.get_or_init(|| {
        struct Sink(Arc<Mutex<Vec<u8>>>);
        impl std::io::Write for Sink {
            fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
                self.0.lock().unwrap().extend_from_slice(b);
                Ok(b.len())
            }
            fn flush(&mut self) -> std::io::Result<()> {
                Ok(())
            }
        }
        let log = Arc::new(Mutex::new(Vec::new()));
        let sink = log.clone();
        let _ = tracing_subscriber::fmt()
            .with_max_level(tracing::Level::WARN)
            .with_ansi(false)
            .with_writer(move || Sink(sink.clone()))
            .try_init();
        log
    })
    .clone()
}

/// The warning lines that name `plant`.
fn warnings_of(plant: &str) -> Vec<String> {
    let log = warnings();
    let text = String::from_utf8_lossy(&log.lock().unwrap()).into_owned();
    let tag = format!("plant={plant}");
    text.lines()
        .filter(|l| l.contains(&tag))
        .map(str::to_string)
        .collect()
}

/// A history queryable of `plant` on `s` that answers its first query with `payload`
/// (binary encoding) and stops; the task ends once it has answered.
async fn answer_history_once(
    s: &zenoh::Session,
    plant: &str,
    payload: Vec<u8>,
) -> tokio::task::JoinHandle<()> {
    let history = s
        .declare_queryable(format!("fdi/{plant}/history"))
        .await
        .unwrap();
    tokio::spawn(async move {
        let q = tokio::time::timeout(PATIENCE, history.recv_async())
            .await
            .expect("a history query")
            .unwrap();
        q.reply(q.key_expr().clone(), payload)
            .encoding(markov_fdi::service::wire::binary_encoding())
            .await
            .unwrap();
    })
}

/// A plant whose history queryable answers garbage: the reply is counted as
/// `history_malformed` and logged with the plant, the plant starts cold and is served.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_malformed_history_reply_is_counted_logged_and_the_plant_starts_cold() {
    warnings();
    let s = Service::start(DiagnoserOptions::default()).await;
    let answered = answer_history_once(&s, "garbled", b"MFIO not a batch".to_vec()).await;
    // Mid-stream (k from 30): the diagnoser asks for the history first.
    publish_raw(&s, "garbled", &(30..60).map(made_up).collect::<Vec<_>>()).await;
    answered.await.unwrap();
    let st = accounted(&s, "garbled", 30).await;
    assert_eq!(st.counts.processed, 30, "still served: {st:?}");
    assert_eq!(
        (
            st.counts.history_malformed,
            st.counts.history_fills,
            st.counts.replayed
        ),
        (1, 0, 0),
        "{st:?}"
    );
    let logged = warnings_of("garbled");
    assert!(
        logged.iter().any(|l| l.contains("history_malformed")),
        "{logged:?}"
    );
    let end = s.close().await;
    assert_eq!(end.totals.counts.history_malformed, 1);
}

/// A history whose samples the estimator refuses (a non-finite output): each refused one
/// is counted as `replay_rejected` and logged with the reason, the others fill the window.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn refused_history_samples_are_counted_and_logged_with_their_reason() {
    use markov_fdi::service::wire::write_binary_batch;
    warnings();
    let s = Service::start(DiagnoserOptions::default()).await;
    // Samples 30..35 with y = NaN at k = 32.
    let mut values: Vec<f64> = (30..35).flat_map(made_up_row).collect();
    values[2 * 2 + 1] = f64::NAN;
    let mut batch = Vec::new();
    write_binary_batch(&mut batch, 30, 1, 1, &values);
    let answered = answer_history_once(&s, "nanhist", batch).await;
    let sent: Vec<_> = (0..30).chain(35..60).map(made_up).collect();
    publish_raw(&s, "nanhist", &sent).await;
    answered.await.unwrap();
    let st = accounted(&s, "nanhist", 55).await;
    assert_eq!(st.counts.processed, 55, "{st:?}");
    assert_eq!(
        (
            st.counts.replay_rejected,
            st.counts.replayed,
            st.counts.history_fills
        ),
        (1, 4, 1),
        "{st:?}"
    );
    let logged = warnings_of("nanhist");
    assert!(
        logged
            .iter()
            .any(|l| l.contains("replay_rejected") && l.contains("k = 32")),
        "{logged:?}"
    );
    s.close().await;
}

/// The keys of every reply to a `get` of `key` with the default consolidation (errors
/// left out), sorted.
async fn reply_keys(s: &zenoh::Session, key: &str) -> Vec<String> {
    let replies = s.get(key).timeout(Duration::from_secs(5)).await.unwrap();
    let mut keys = Vec::new();
    // The channel closes when the query ends (every replier done, or the timeout).
    while let Ok(Ok(reply)) = tokio::time::timeout(PATIENCE, replies.recv_async()).await {
        if let Ok(sample) = reply.result() {
            keys.push(sample.key_expr().to_string());
        }
    }
    keys.sort();
    keys
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_status_reply_carries_its_repliers_key_so_a_default_get_sees_them_all() {
    // Two diagnosers and two plants on one session. A `get` with the default
    // consolidation keeps one reply per key expression: replies on the query's own key
    // (as they were) left one diagnoser of two, and one plant of two.
    let s = local_session().await;
    let mut diagnosers = Vec::new();
    for id in ["d1", "d2"] {
        let cancel = tokio_util::sync::CancellationToken::new();
        // Both serve every plant (no sharing): the test asks each for both.
        let opts = DiagnoserOptions {
            id: markov_fdi::service::keys::Name::new("diagnoser id", id).unwrap(),
            share_plants: false,
            ..Default::default()
        };
        let task = common::spawn_diagnoser(s.clone(), opts, cancel.clone());
        wait_alive(&s, &format!("fdi/_diagnoser/{id}/alive")).await;
        diagnosers.push((cancel, task));
    }
    let est = s.declare_subscriber("fdi/*/estimate").await.unwrap();
    let plants = [
        Plant::spawn(&s, "p1", Config::paper(), 1, plant_opts(None, 100.0))
            .alive()
            .await,
        Plant::spawn(&s, "p2", Config::paper(), 2, plant_opts(None, 100.0))
            .alive()
            .await,
    ];
    // Both plants publish and both diagnosers have seen both once an estimate of each
    // plant came twice for one k (once from each diagnoser).
    let mut seen = BTreeMap::<(String, u64), usize>::new();
    tokio::time::timeout(PATIENCE, async {
        while ["p1", "p2"]
            .iter()
            .any(|p| !seen.iter().any(|((q, _), &n)| q == p && n >= 2))
        {
            let sample = est.recv_async().await.unwrap();
            let plant = sample
                .key_expr()
                .as_str()
                .split('/')
                .nth(1)
                .unwrap()
                .to_string();
            let e: Estimate = serde_json::from_slice(&sample.payload().to_bytes()).unwrap();
            *seen.entry((plant, e.k)).or_default() += 1;
        }
    })
    .await
    .expect("both diagnosers estimate both plants");
    // The last two: per plant, the plant's status and the diagnosers' status of it, two
    // keys under one wildcard (both diagnosers answer on p1's diagnoser key: one reply
    // after consolidation), and every plant's diagnoser status under another.
    for (selector, keys) in [
        (
            "fdi/_diagnoser/*/status",
            ["fdi/_diagnoser/d1/status", "fdi/_diagnoser/d2/status"],
        ),
        (
            "fdi/*/status/plant",
            ["fdi/p1/status/plant", "fdi/p2/status/plant"],
        ),
        ("fdi/*/history?from=0", ["fdi/p1/history", "fdi/p2/history"]),
        (
            "fdi/p1/status/*",
            ["fdi/p1/status/diagnoser", "fdi/p1/status/plant"],
        ),
        (
            "fdi/*/status/diagnoser",
            ["fdi/p1/status/diagnoser", "fdi/p2/status/diagnoser"],
        ),
    ] {
        assert_eq!(reply_keys(&s, selector).await, keys, "{selector}");
    }
    for p in plants {
        p.stop().await;
    }
    for (cancel, task) in diagnosers {
        cancel.cancel();
        task.await.unwrap().unwrap();
    }
    let _ = s.close().await;
}

/// A diagnoser of id `id` (one worker, the default options otherwise) on `s`: the token
/// that stops it and its task.
fn member(
    s: &zenoh::Session,
    id: &str,
) -> (
    tokio_util::sync::CancellationToken,
    common::Task<DiagnoserStatus>,
) {
    let cancel = tokio_util::sync::CancellationToken::new();
    let opts = DiagnoserOptions {
        id: markov_fdi::service::keys::Name::new("diagnoser id", id).unwrap(),
        workers: 1,
        ..Default::default()
    };
    (
        cancel.clone(),
        common::spawn_diagnoser(s.clone(), opts, cancel),
    )
}

/// The fleet of members `ids`, each of weight 1.
fn fleet_of(ids: &[&str]) -> markov_fdi::service::diagnoser::fleet::Members {
    use markov_fdi::service::diagnoser::fleet::{Member, Members};
    Members::of(ids.iter().map(|id| Member {
        id: id.to_string(),
        weight: 1.0,
    }))
}

/// Which member of `members` (weights 1) serves each plant of `names`, in the form of
/// [`served_by`].
fn owners(names: &[String], members: &[&str]) -> BTreeMap<String, Vec<String>> {
    let f = fleet_of(members);
    names
        .iter()
        .map(|p| (p.clone(), vec![f.owner(p).unwrap().to_string()]))
        .collect()
}

/// The status of diagnoser `id` (without its per-plant map unless `plants`).
async fn diagnoser_status(s: &zenoh::Session, id: &str, plants: bool) -> DiagnoserStatus {
    try_diagnoser_status(s, id, plants)
        .await
        .unwrap_or_else(|| panic!("{id} answers its status"))
}

/// The status of diagnoser `id`, or `None` when it does not answer (not up yet).
async fn try_diagnoser_status(
    s: &zenoh::Session,
    id: &str,
    plants: bool,
) -> Option<DiagnoserStatus> {
    let key = if plants {
        format!("fdi/_diagnoser/{id}/status")
    } else {
        format!("fdi/_diagnoser/{id}/status?plants=none")
    };
    let replies = s.get(key).timeout(Duration::from_secs(5)).await.unwrap();
    // The channel closes when the query ends: without a reply if nobody answered.
    let reply = tokio::time::timeout(PATIENCE, replies.recv_async())
        .await
        .ok()?
        .ok()?;
    Some(serde_json::from_slice(&reply.result().unwrap().payload().to_bytes()).unwrap())
}

/// Wait (bounded) until every diagnoser of `ids` sees exactly the members `ids`.
async fn wait_members(s: &zenoh::Session, ids: &[&str]) {
    tokio::time::timeout(PATIENCE, async {
        'poll: loop {
            for id in ids {
                let st = try_diagnoser_status(s, id, false).await;
                let seen: Option<Vec<&str>> = st
                    .as_ref()
                    .map(|st| st.fleet.members.iter().map(|m| m.id.as_str()).collect());
                if seen.as_deref() != Some(ids) {
                    tokio::time::sleep(Duration::from_millis(20)).await;
                    continue 'poll;
                }
            }
            return;
        }
    })
    .await
    .unwrap_or_else(|_| panic!("the diagnosers never all saw the members {ids:?}"));
}

/// Which diagnoser of `ids` serves each plant, from their statuses (a plant served by
/// two is listed twice).
async fn served_by(s: &zenoh::Session, ids: &[&str]) -> BTreeMap<String, Vec<String>> {
    let mut out = BTreeMap::<String, Vec<String>>::new();
    for id in ids {
        let st = diagnoser_status(s, id, true).await;
        for plant in st.plants.unwrap().keys() {
            out.entry(plant.clone()).or_default().push(id.to_string());
        }
    }
    out
}

/// Pairs recorded by a zenoh callback, in the order they came (which never holds the
/// publishers up, however long the test looks elsewhere): by [`EstimateLog::record`],
/// the (plant, k) of every Estimate of a full window (`markov` given).
#[derive(Clone, Default)]
struct EstimateLog(std::sync::Arc<std::sync::Mutex<Vec<(String, u64)>>>);

impl EstimateLog {
    /// Record what `pick` takes of every Estimate of the prefix (by plant).
    async fn record_with(
        &self,
        s: &zenoh::Session,
        pick: impl Fn(String, Estimate) -> Option<(String, u64)> + Send + Sync + 'static,
    ) -> zenoh::pubsub::Subscriber<()> {
        let log = self.clone();
        s.declare_subscriber("fdi/*/estimate")
            .callback(move |sample| {
                let plant = sample.key_expr().as_str().split('/').nth(1).unwrap();
                let e: Estimate = serde_json::from_slice(&sample.payload().to_bytes()).unwrap();
                if let Some(entry) = pick(plant.to_string(), e) {
                    log.0.lock().unwrap().push(entry);
                }
            })
            .await
            .unwrap()
    }

    /// Record (plant, k) of every full-window Estimate.
    async fn record(&self, s: &zenoh::Session) -> zenoh::pubsub::Subscriber<()> {
        self.record_with(s, |plant, e| e.markov.is_some().then_some((plant, e.k)))
            .await
    }

    /// Record ("<plant> <diagnoser>", k) of every Estimate: who made it.
    async fn record_makers(&self, s: &zenoh::Session) -> zenoh::pubsub::Subscriber<()> {
        self.record_with(s, |plant, e| {
            let maker = e.diagnoser.as_deref().unwrap_or("none");
            Some((format!("{plant} {maker}"), e.k))
        })
        .await
    }

    fn len(&self) -> usize {
        self.0.lock().unwrap().len()
    }

    fn since(&self, mark: usize) -> Vec<(String, u64)> {
        self.0.lock().unwrap()[mark..].to_vec()
    }

    /// Wait (bounded) until every plant of `names` has `n` estimates after `mark`.
    async fn wait_each(&self, mark: usize, names: &[String], n: usize, what: &str) {
        tokio::time::timeout(PATIENCE, async {
            while !names
                .iter()
                .all(|p| self.since(mark).iter().filter(|(q, _)| q == p).count() >= n)
            {
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
        })
        .await
        .unwrap_or_else(|_| panic!("{what}: not every plant estimated {n} times"));
    }
}

/// Per plant, the k estimated more than once in `log`, and the largest step between
/// consecutive estimated k.
fn twice_and_gaps(log: &[(String, u64)]) -> BTreeMap<String, (usize, u64)> {
    let mut ks = BTreeMap::<String, Vec<u64>>::new();
    for (p, k) in log {
        ks.entry(p.clone()).or_default().push(*k);
    }
    ks.into_iter()
        .map(|(p, mut k)| {
            k.sort_unstable();
            let n = k.len();
            k.dedup();
            let gap = k.windows(2).map(|w| w[1] - w[0]).max().unwrap_or(0);
            (p, (n - k.len(), gap))
        })
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_fleet_of_three_shares_the_plants_and_hands_them_over_when_a_member_leaves_and_returns() {
    // Three diagnosers and nine plants on one session. Each plant is served by the
    // member rendezvous hashing gives it, and by no other: every (plant, k) is estimated
    // once. One member stops: its plants go to the two others, warm (no step between
    // the k of full-window estimates longer than 22 samples: a cold window makes one of
    // T = 23 at least), and the others' plants stay. It comes back: its plants, and
    // only those, come back.
    let s = local_session().await;
    let ids = ["d1", "d2", "d3"];
    let start = |id: &str| member(&s, id);
    let mut diagnosers: BTreeMap<&str, _> = ids.iter().map(|id| (*id, start(id))).collect();
    wait_members(&s, &ids).await;
    let log = EstimateLog::default();
    let _est = log.record(&s).await;
    let makers = EstimateLog::default();
    let _makers = makers.record_makers(&s).await;
    let names: Vec<String> = (1..=9).map(|i| format!("p{i}")).collect();
    let mut plants = Vec::new();
    for (i, name) in names.iter().enumerate() {
        plants.push(
            Plant::spawn(&s, name, Config::paper(), i as u64, plant_opts(None, 200.0))
                .alive()
                .await,
        );
    }
    let owners = |members: &[&str]| owners(&names, members);
    let by = owners(&ids);
    for id in ids {
        assert!(
            by.values().any(|o| o[0] == id),
            "{id} would serve nothing: {by:?}"
        );
    }
    let moved: Vec<String> = names
        .iter()
        .filter(|p| by[*p][0] == "d2")
        .cloned()
        .collect();

    // Steady state: every (plant, k) estimated once, each plant by its owner.
    log.wait_each(0, &names, 40, "three members").await;
    assert_eq!(served_by(&s, &ids).await, by);
    let steady = twice_and_gaps(&log.since(0));
    assert!(steady.values().all(|(twice, _)| *twice == 0), "{steady:?}");
    // Every Estimate names its maker: the plant's owner.
    let made: std::collections::BTreeSet<String> =
        makers.since(0).into_iter().map(|(pm, _)| pm).collect();
    let expected: std::collections::BTreeSet<String> =
        by.iter().map(|(p, o)| format!("{p} {}", o[0])).collect();
    assert_eq!(made, expected, "who made the estimates");

    // d2 leaves.
    let leave = log.len();
    let (cancel, task) = diagnosers.remove("d2").unwrap();
    cancel.cancel();
    let d2 = task.await.unwrap().unwrap();
    assert!(d2.fleet.shared && d2.fleet.not_owned > 0, "{:?}", d2.fleet);
    wait_members(&s, &["d1", "d3"]).await;
    let left = log.len();
    log.wait_each(left, &names, 40, "after the leave").await;
    assert_eq!(served_by(&s, &["d1", "d3"]).await, owners(&["d1", "d3"]));
    let during = twice_and_gaps(&log.since(leave));
    for (p, (twice, gap)) in &during {
        assert!(
            *gap <= 22,
            "{p}: a step of {gap} samples between estimates at the hand-over"
        );
        if !moved.contains(p) {
            assert_eq!(*twice, 0, "{p} did not move but was estimated twice");
        }
    }

    // d2 returns: its plants, and only those, come back to it.
    let back = log.len();
    diagnosers.insert("d2", start("d2"));
    wait_members(&s, &ids).await;
    log.wait_each(log.len(), &names, 40, "after the return")
        .await;
    assert_eq!(served_by(&s, &ids).await, by);
    let returned = twice_and_gaps(&log.since(back));
    for (p, (twice, gap)) in &returned {
        assert!(
            *gap <= 22,
            "{p}: a step of {gap} samples between estimates at the return"
        );
        if moved.contains(p) {
            // Both serve it from d2's start until the others see its token.
            assert!(*twice <= 100, "{p}: {twice} estimates twice at the return");
        } else {
            assert_eq!(*twice, 0, "{p} did not move but was estimated twice");
        }
    }
    let mut released = 0;
    for id in ["d1", "d3"] {
        released += diagnoser_status(&s, id, false).await.fleet.released_plants;
    }
    assert_eq!(
        released,
        moved.len() as u64,
        "the others handed back exactly d2's plants"
    );

    for p in plants {
        p.stop().await;
    }
    for (_, (cancel, task)) in diagnosers {
        cancel.cancel();
        task.await.unwrap().unwrap();
    }
    s.close().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_active_alarm_follows_its_plant_to_a_new_member_and_back_with_its_id() {
    use markov_fdi::message::Alarm;
    // d1 alone serves the plant; a fault raises alarm X. d2 joins and the hashing gives
    // it the plant: d2 learns X from the fleet's status (it was raised before d2
    // existed) and continues it. d2 stops: d1 takes the plant back and continues X, as
    // it followed the alarm topic. The fault ends: X clears. One raise in all, and
    // every estimate of the faulty plant after each hand-over carries X.
    let s = local_session().await;
    let start = |id: &str| member(&s, id);
    let both = fleet_of(&["d1", "d2"]);
    let name = (0..100)
        .map(|i| format!("moving{i}"))
        .find(|p| both.owner(p) == Some("d2"))
        .expect("a plant name that d2 would own");
    let alarm_log = EstimateLog::default();
    let alarms = {
        let log = alarm_log.clone();
        s.declare_subscriber(format!("fdi/{name}/alarm"))
            .callback(move |sample| {
                let a: Alarm = serde_json::from_slice(&sample.payload().to_bytes()).unwrap();
                let event = format!("{:?}", a.event);
                log.0
                    .lock()
                    .unwrap()
                    .push((event, a.id.unwrap_or(u64::MAX)));
            })
            .await
            .unwrap()
    };
    let est = s
        .declare_subscriber(format!("fdi/{name}/estimate"))
        .await
        .unwrap();
    let d1 = start("d1");
    wait_members(&s, &["d1"]).await;
    let plant = Plant::spawn(&s, &name, Config::paper(), 5, plant_opts(None, 500.0))
        .alive()
        .await;
    estimates_until(&est, |e| e.state == Some(HealthState::Healthy)).await;
    command(&s, &name, r#"{"direction": "a_row1", "delta": 0.2}"#)
        .await
        .unwrap();
    let raised = estimates_until(&est, |e| e.alarm_id.is_some()).await;
    let id = raised.alarm_id.unwrap();

    // d2 joins and takes the plant with its alarm.
    let d2 = start("d2");
    wait_members(&s, &["d1", "d2"]).await;
    let at_join = estimates_until(&est, |e| e.markov.is_some()).await.k;
    let later = estimates_until(&est, |e| e.k > at_join + 50 && e.markov.is_some()).await;
    assert_eq!(
        later.alarm_id,
        Some(id),
        "d2 continues alarm {id}: {later:?}"
    );
    let st = diagnoser_status(&s, "d2", true).await;
    assert!(st.plants.unwrap().contains_key(&name), "d2 serves {name}");
    let st = diagnoser_status(&s, "d1", true).await;
    assert!(!st.plants.unwrap().contains_key(&name), "d1 let {name} go");
    assert_eq!(st.fleet.released_plants, 1, "{:?}", st.fleet);
    let counters: PlantCounters = status(&s, &format!("fdi/{name}/status/diagnoser")).await;
    assert_eq!(counters.active_alarm.and_then(|a| a.id), Some(id));

    // d2 leaves: d1 takes the plant back, still with the alarm.
    d2.0.cancel();
    d2.1.await.unwrap().unwrap();
    wait_members(&s, &["d1"]).await;
    let at_leave = estimates_until(&est, |e| e.markov.is_some()).await.k;
    let later = estimates_until(&est, |e| e.k > at_leave + 50 && e.markov.is_some()).await;
    assert_eq!(
        later.alarm_id,
        Some(id),
        "d1 continues alarm {id}: {later:?}"
    );

    // The fault ends: the alarm clears under its id.
    command(&s, &name, r#"{"clear": true}"#).await.unwrap();
    tokio::time::timeout(PATIENCE, async {
        while !alarm_log.since(0).iter().any(|(e, _)| e == "Clear") {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    })
    .await
    .expect("the alarm clears");
    let events = alarm_log.since(0);
    let raises: Vec<_> = events.iter().filter(|(e, _)| e == "Raise").collect();
    assert_eq!(raises.len(), 1, "one raise in all: {events:?}");
    assert!(
        events.iter().all(|(e, i)| *i == id || e == "Stale"),
        "every event of alarm {id}: {events:?}"
    );
    assert_eq!(
        events.iter().filter(|(e, _)| e == "Clear").count(),
        1,
        "{events:?}"
    );
    drop(alarms);
    plant.stop().await;
    d1.0.cancel();
    d1.1.await.unwrap().unwrap();
    s.close().await.unwrap();
}

/// Per plant, the k of its full-window estimates in `log` after `mark`, sorted.
fn ks_after(log: &EstimateLog, mark: usize) -> BTreeMap<String, Vec<u64>> {
    let mut out = BTreeMap::<String, Vec<u64>>::new();
    for (p, k) in log.since(mark) {
        out.entry(p).or_default().push(k);
    }
    for ks in out.values_mut() {
        ks.sort_unstable();
    }
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_fleet_of_three_processes_through_a_router_survives_a_kill_9_and_a_restart() {
    use markov_fdi::message::Alarm;
    // Three `diagnose` processes and one `plant --count 30` process (100 samples/s
    // each), all clients of a `markov-fdi router` process; the test observes through the router too. Steady
    // state: every (plant, k) estimated once, by the member the hashing names. One
    // member is killed with SIGKILL: its plants resume on the two others, warm (no step
    // between full-window estimates longer than a few samples), and the alarm active on
    // one of them continues under its id. It restarts: its plants move back.
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    // The router is `markov-fdi router` (a process too).
    let _router = spawn(&["router", "--listen", &endpoint]);
    let s = client_session(&endpoint).await;
    // The shipped client config: its 1 s link lease lets the router close a frozen
    // member's link.
    let client_config = concat!(env!("CARGO_MANIFEST_DIR"), "/config/zenoh-client.json5");
    let diagnose = |id: &str| {
        spawn_diagnose(&[
            "--zenoh-config",
            client_config,
            "--id",
            id,
            "--workers",
            "1",
            "--mode",
            "client",
            "--connect",
            &endpoint,
        ])
    };
    let ids = ["d1", "d2", "d3"];
    let mut procs: BTreeMap<&str, _> = ids.iter().map(|id| (*id, diagnose(id))).collect();
    wait_members(&s, &ids).await;
    let log = EstimateLog::default();
    let _est = log.record(&s).await;
    let raises = EstimateLog::default();
    let _alarms = {
        let log = raises.clone();
        s.declare_subscriber("fdi/*/alarm")
            .callback(move |sample| {
                let a: Alarm = serde_json::from_slice(&sample.payload().to_bytes()).unwrap();
                let plant = sample
                    .key_expr()
                    .as_str()
                    .split('/')
                    .nth(1)
                    .unwrap()
                    .to_string();
                log.0
                    .lock()
                    .unwrap()
                    .push((format!("{plant} {:?}", a.event), a.id.unwrap_or(u64::MAX)));
            })
            .await
            .unwrap()
    };
    let names: Vec<String> = (0..30).map(|i| format!("f-{i:02}")).collect();
    let _plants = spawn(&[
        "plant",
        "--config",
        PAPER,
        "--name",
        "f",
        "--count",
        "30",
        "--rate-hz",
        "100",
        "--mode",
        "client",
        "--connect",
        &endpoint,
    ]);
    let owners = |members: &[&str]| owners(&names, members);
    let by = owners(&ids);
    let moved: Vec<String> = names
        .iter()
        .filter(|p| by[*p][0] == "d2")
        .cloned()
        .collect();
    assert!(!moved.is_empty(), "{by:?}");
    log.wait_each(0, &names, 30, "three processes").await;
    assert_eq!(served_by(&s, &ids).await, by);
    let steady = twice_and_gaps(&log.since(0));
    assert!(steady.values().all(|(twice, _)| *twice == 0), "{steady:?}");

    // An alarm on one of d2's plants.
    let faulty = moved[0].clone();
    command(&s, &faulty, r#"{"direction": "a_row1", "delta": 0.3}"#)
        .await
        .unwrap();
    let raised = tokio::time::timeout(PATIENCE, async {
        loop {
            let hit = raises
                .since(0)
                .into_iter()
                .find(|(e, _)| *e == format!("{faulty} Raise"));
            if let Some((_, id)) = hit {
                return id;
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    })
    .await
    .expect("the fault raises an alarm");

    // kill -9 d2.
    let killed_at = log.len();
    let t_kill = std::time::Instant::now();
    signal(&procs["d2"], "KILL");
    drop(procs.remove("d2"));
    wait_members(&s, &["d1", "d3"]).await;
    let t_members = t_kill.elapsed();
    log.wait_each(log.len(), &names, 30, "after the kill").await;
    assert_eq!(served_by(&s, &["d1", "d3"]).await, owners(&["d1", "d3"]));
    let after = ks_after(&log, killed_at);
    let mut worst = 0;
    for p in &moved {
        // The step across the hand-over, in samples of 10 ms.
        let step = after[p].windows(2).map(|w| w[1] - w[0]).max().unwrap_or(0);
        worst = worst.max(step);
    }
    eprintln!(
        "kill -9: members updated after {t_members:?}; largest step between full-window \
         estimates of the {} moved plants: {worst} samples (10 ms each)",
        moved.len()
    );
    assert!(
        worst <= 22,
        "a moved plant restarted cold: a step of {worst} samples"
    );
    let continued = tokio::time::timeout(PATIENCE, async {
        loop {
            let st: Option<PlantCounters> =
                try_status(&s, &format!("fdi/{faulty}/status/diagnoser")).await;
            if let Some(a) = st.and_then(|st| st.active_alarm) {
                return a;
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    })
    .await
    .expect("the new owner reports the plant's alarm");
    assert_eq!(continued.id, Some(raised), "{continued:?}");

    // d2 restarts: its plants move back.
    let back = log.len();
    procs.insert("d2", diagnose("d2"));
    wait_members(&s, &ids).await;
    log.wait_each(log.len(), &names, 30, "after the restart")
        .await;
    assert_eq!(served_by(&s, &ids).await, by);
    let returned = twice_and_gaps(&log.since(back));
    let twice: usize = returned.values().map(|(t, _)| *t).sum();
    eprintln!("restart: estimates made twice at the hand-back: {twice}");
    for (p, (t, gap)) in &returned {
        assert!(*gap <= 22, "{p}: a step of {gap} samples at the return");
        if !moved.contains(p) {
            assert_eq!(*t, 0, "{p} did not move but was estimated twice");
        }
    }

    // A partition: d3 frozen (SIGSTOP) sends nothing, not even keep-alives; the router
    // closes its link after the 1 s lease and the others take its plants. Thawed, it
    // reconnects, sees the fleet again and gets its plants back; the two owners of a
    // plant publish side by side only until the rosters agree.
    let d3_plants: Vec<String> = names
        .iter()
        .filter(|p| by[*p][0] == "d3")
        .cloned()
        .collect();
    let t_stop = std::time::Instant::now();
    signal(&procs["d3"], "STOP");
    wait_members(&s, &["d1", "d2"]).await;
    let t_gone = t_stop.elapsed();
    let frozen = log.len();
    log.wait_each(frozen, &d3_plants, 20, "d3 frozen").await;
    let t_served = t_stop.elapsed();
    signal(&procs["d3"], "CONT");
    let t_cont = std::time::Instant::now();
    let thawed = log.len();
    wait_members(&s, &ids).await;
    let t_back = t_cont.elapsed();
    log.wait_each(log.len(), &names, 30, "after the thaw").await;
    assert_eq!(served_by(&s, &ids).await, by);
    let thaw = twice_and_gaps(&log.since(thawed));
    let twice: usize = thaw.values().map(|(t, _)| *t).sum();
    let twice_plants = thaw.values().filter(|(t, _)| *t > 0).count();
    eprintln!(
        "partition: d3 left the others' roster {t_gone:?} after SIGSTOP, its {} plants \
         served again {t_served:?} after it; after SIGCONT the rosters agreed within \
         {t_back:?}; {twice} estimates made twice, on {twice_plants} plants",
        d3_plants.len()
    );
    assert!(
        t_gone < Duration::from_secs(5),
        "the lease (1 s) should end a silent link: {t_gone:?}"
    );
    // Each plant is estimated twice at most for the few samples until the rosters
    // agree and for what the frozen member still had queued.
    assert!(
        twice <= 30 * 50,
        "{twice} estimates twice after the thaw: {thaw:?}"
    );

    let events = raises.since(0);
    let raised_twice: Vec<_> = events
        .iter()
        .filter(|(e, _)| *e == format!("{faulty} Raise"))
        .collect();
    assert_eq!(raised_twice.len(), 1, "one raise of {faulty}: {events:?}");
    drop(procs);
    let _ = s.close().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_second_diagnoser_of_the_same_id_says_so() {
    // Two diagnosers of one id count as one member (both serve its plants): the second
    // to start finds the first's token and warns.
    warnings();
    let s = local_session().await;
    let start = || member(&s, "twin");
    let first = start();
    wait_members(&s, &["twin"]).await;
    let said = || {
        let text = String::from_utf8_lossy(&warnings().lock().unwrap()).into_owned();
        text.lines().any(|l| {
            l.contains("id=twin") && l.contains("another diagnoser on this prefix has this id")
        })
    };
    assert!(!said(), "the first diagnoser of an id does not warn");
    let second = start();
    tokio::time::timeout(PATIENCE, async {
        while !said() {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    })
    .await
    .expect("the second diagnoser of id twin warns");
    for (cancel, task) in [first, second] {
        cancel.cancel();
        task.await.unwrap().unwrap();
    }
    s.close().await.unwrap();
}

/// A diagnoser alone (no fleet) with its alarm journal at `path`.
fn journaling(
    s: &zenoh::Session,
    path: &std::path::Path,
) -> (
    tokio_util::sync::CancellationToken,
    common::Task<DiagnoserStatus>,
) {
    use markov_fdi::service::journal::JournalOptions;
    let cancel = tokio_util::sync::CancellationToken::new();
    let opts = DiagnoserOptions {
        workers: 1,
        share_plants: false,
        journal: Some(JournalOptions::at(path)),
        ..Default::default()
    };
    (
        cancel.clone(),
        common::spawn_diagnoser(s.clone(), opts, cancel),
    )
}

/// Every alarm published on a key expression (`fdi/p/alarm`, `fdi/*/alarm`), with its
/// plant, in the order it arrived.
#[derive(Clone, Default)]
struct AlarmLog(std::sync::Arc<std::sync::Mutex<Vec<(String, markov_fdi::message::Alarm)>>>);

impl AlarmLog {
    /// Record what `s` receives on `key` for as long as the subscriber is kept.
    async fn record(&self, s: &zenoh::Session, key: &str) -> zenoh::pubsub::Subscriber<()> {
        let log = self.0.clone();
        s.declare_subscriber(key.to_string())
            .callback(move |sample| {
                let a = serde_json::from_slice(&sample.payload().to_bytes()).unwrap();
                let plant = sample.key_expr().as_str().split('/').nth(1).unwrap();
                log.lock().unwrap().push((plant.to_string(), a));
            })
            .await
            .unwrap()
    }

    fn all(&self) -> Vec<(String, markov_fdi::message::Alarm)> {
        self.0.lock().unwrap().clone()
    }

    fn alarms(&self) -> Vec<markov_fdi::message::Alarm> {
        self.all().into_iter().map(|(_, a)| a).collect()
    }

    fn count(&self, event: markov_fdi::message::AlarmEvent) -> usize {
        self.0
            .lock()
            .unwrap()
            .iter()
            .filter(|(_, a)| a.event == event)
            .count()
    }

    /// Wait (at most [`PATIENCE`]) until `n` alarms of `event` have come.
    async fn wait_for(&self, event: markov_fdi::message::AlarmEvent, n: usize) {
        tokio::time::timeout(PATIENCE, async {
            while self.count(event) < n {
                tokio::time::sleep(Duration::from_millis(5)).await;
            }
        })
        .await
        .unwrap_or_else(|_| panic!("{n} {event:?} alarms"));
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_journal_holds_every_published_alarm_and_a_restart_continues_the_active_one() {
    use markov_fdi::message::{Alarm, AlarmEvent};
    use markov_fdi::service::journal::{HistoryQuery, Journal};
    // A fault raises alarm X; the diagnoser stops while X is active and starts again on
    // the same journal: the plant's first estimates after the restart carry X, no second
    // raise comes, and the clear is X's. What the bus saw is what the journal holds, in
    // order.
    let dir = tmp("journal-restart");
    let _ = std::fs::remove_dir_all(&dir);
    let path = dir.join("journal.sqlite");
    let s = local_session().await;
    let seen = AlarmLog::default();
    let alarms = seen.record(&s, "fdi/journaled/alarm").await;
    let est = s
        .declare_subscriber("fdi/journaled/estimate")
        .await
        .unwrap();
    let d = journaling(&s, &path);
    let plant = Plant::spawn(&s, "journaled", Config::paper(), 5, plant_opts(None, 500.0))
        .alive()
        .await;
    estimates_until(&est, |e| e.state == Some(HealthState::Healthy)).await;
    command(&s, "journaled", r#"{"direction": "a_row1", "delta": 0.2}"#)
        .await
        .unwrap();
    let id = estimates_until(&est, |e| e.alarm_id.is_some())
        .await
        .alarm_id
        .unwrap();
    d.0.cancel();
    let st = d.1.await.unwrap().unwrap();
    let journal = st.journal.expect("the status shows the journal");
    assert!(journal.ok, "{journal:?}");
    assert!(journal.written >= 1, "{journal:?}");

    let d = journaling(&s, &path);
    let k_restart = estimates_until(&est, |e| e.markov.is_some()).await.k;
    let later = estimates_until(&est, |e| e.k > k_restart + 50 && e.markov.is_some()).await;
    assert_eq!(
        later.alarm_id,
        Some(id),
        "the restart continues alarm {id}: {later:?}"
    );
    command(&s, "journaled", r#"{"clear": true}"#)
        .await
        .unwrap();
    seen.wait_for(AlarmEvent::Clear, 1).await;
    // The history on the bus: every alarm so far, in order; a bad parameter refused.
    let client = Client::new(s.clone(), "fdi").unwrap();
    let on_bus = seen.alarms();
    let history = client
        .alarm_history("journaled", 0, Duration::from_secs(2))
        .await
        .unwrap();
    let history: Vec<Alarm> = history.into_iter().map(|e| e.alarm).collect();
    assert_eq!(
        history, on_bus,
        "the history queryable gives what was published"
    );
    let replies = s
        .get("fdi/journaled/alarms?event=bogus")
        .timeout(Duration::from_secs(2))
        .await
        .unwrap();
    let reply = replies.recv_async().await.unwrap();
    let err = reply.result().expect_err("refused");
    let reason = String::from_utf8_lossy(&err.payload().to_bytes()).to_string();
    assert!(reason.contains("event=bogus"), "{reason}");
    plant.stop().await;
    d.0.cancel();
    let st = d.1.await.unwrap().unwrap();
    drop(alarms);
    let seen = seen.alarms();
    let raises = seen.iter().filter(|a| a.event == AlarmEvent::Raise).count();
    assert_eq!(raises, 1, "one raise across the restart: {seen:?}");
    assert!(
        seen.iter()
            .filter(|a| a.event != AlarmEvent::Stale)
            .all(|a| a.id == Some(id)),
        "every event is alarm {id}'s: {seen:?}"
    );
    // The journal, read on its own: the same alarms, in the order published.
    let j = Journal::open_read_only(&path).unwrap();
    let page = j
        .history(&HistoryQuery {
            plant: Some("journaled".into()),
            limit: 1000,
            ..Default::default()
        })
        .unwrap();
    let journaled: Vec<Alarm> = page.entries.into_iter().map(|e| e.alarm).collect();
    assert_eq!(journaled, seen, "the journal holds what was published");
    assert!(j.active().unwrap().is_empty(), "nothing left active");
    assert_eq!(st.journal.unwrap().failures, 0);
    s.close().await.unwrap();
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_operator_acknowledges_and_shelves_and_the_lifecycle_survives_a_restart() {
    use markov_fdi::message::{AlarmAction, AlarmCommand, AlarmEvent, AlarmState, SuppressionKind};
    use markov_fdi::service::client::QueryError;
    use markov_fdi::service::journal::{HistoryQuery, Journal};
    // Alarm X is acknowledged by ann; the plant is shelved; X clears (published: its
    // raise was); a second fault raises Y, journaled but not published; the diagnoser
    // restarts and still holds the shelve and Y; unshelving announces Y; Y clears. Every
    // action is in the journal with who and when.
    let dir = tmp("journal-lifecycle");
    let _ = std::fs::remove_dir_all(&dir);
    let path = dir.join("journal.sqlite");
    let s = local_session().await;
    let seen = AlarmLog::default();
    let alarms = seen.record(&s, "fdi/life/alarm").await;
    let est = s.declare_subscriber("fdi/life/estimate").await.unwrap();
    let client = Client::new(s.clone(), "fdi").unwrap();
    let cmd = |action: AlarmAction, id: Option<u64>, for_s: Option<u64>| AlarmCommand {
        id,
        for_s,
        ..AlarmCommand::new(action)
    };
    let t = Duration::from_secs(5);
    let d = journaling(&s, &path);
    let plant = Plant::spawn(&s, "life", Config::paper(), 5, plant_opts(None, 500.0))
        .alive()
        .await;
    estimates_until(&est, |e| e.state == Some(HealthState::Healthy)).await;
    command(&s, "life", r#"{"direction": "a_row1", "delta": 0.2}"#)
        .await
        .unwrap();
    seen.wait_for(AlarmEvent::Raise, 1).await;
    let x = seen.alarms()[0].id.unwrap();
    let acked = client
        .alarm_command("life", "ann", &cmd(AlarmAction::Ack, Some(x), None), t)
        .await
        .unwrap();
    assert_eq!(acked.acknowledged, vec![x]);
    assert_eq!(acked.alarms[0].state, AlarmState::Acknowledged);
    assert_eq!(acked.alarms[0].acknowledged_by.as_deref(), Some("ann"));
    // Refused with the reason: an unknown alarm, a shelve without its length.
    let bad = client
        .alarm_command("life", "ann", &cmd(AlarmAction::Ack, Some(x + 1), None), t)
        .await;
    assert!(
        matches!(&bad, Err(QueryError::Refused { reason, .. }) if reason.contains("no alarm")),
        "{bad:?}"
    );
    let bad = client
        .alarm_command("life", "ann", &cmd(AlarmAction::Shelve, None, None), t)
        .await;
    assert!(
        matches!(&bad, Err(QueryError::Refused { reason, .. }) if reason.contains("for_s")),
        "{bad:?}"
    );
    let shelved = client
        .alarm_command("life", "bob", &cmd(AlarmAction::Shelve, None, Some(600)), t)
        .await
        .unwrap();
    let sup = shelved.suppression.expect("shelved");
    assert_eq!(
        (sup.kind, sup.by.as_str()),
        (SuppressionKind::Shelved, "bob")
    );
    // X clears: published (its raise was).
    command(&s, "life", r#"{"clear": true}"#).await.unwrap();
    seen.wait_for(AlarmEvent::Clear, 1).await;
    // Y: raised while shelved, on no bus.
    command(&s, "life", r#"{"direction": "a_row1", "delta": 0.2}"#)
        .await
        .unwrap();
    let y = estimates_until(&est, |e| e.alarm_id.is_some_and(|id| id != x))
        .await
        .alarm_id
        .unwrap();
    let k_y = estimates_until(&est, |e| e.alarm_id == Some(y)).await.k;
    estimates_until(&est, |e| e.k > k_y + 50).await;
    assert!(
        seen.alarms().iter().all(|a| a.id != Some(y)),
        "a shelved plant publishes no raise: {:?}",
        seen.alarms()
    );
    let counters = client
        .diagnoser_status("diagnoser", "", t)
        .await
        .unwrap()
        .plants
        .unwrap()
        .remove("life")
        .unwrap();
    assert_eq!(
        counters.suppression.map(|s| s.kind),
        Some(SuppressionKind::Shelved),
        "the status says the plant is shelved"
    );
    d.0.cancel();
    let st = d.1.await.unwrap().unwrap();
    assert_eq!(st.alarms.shelved, 1);
    assert!(st.alarms.unpublished >= 1, "{:?}", st.alarms);

    // The restart reads the shelve and Y back.
    let d = journaling(&s, &path);
    let k_restart = estimates_until(&est, |e| e.markov.is_some()).await.k;
    estimates_until(&est, |e| e.k > k_restart + 50).await;
    let st = client
        .diagnoser_status("diagnoser", "plants=none", t)
        .await
        .unwrap();
    assert_eq!(
        (st.alarms.shelved, st.alarms.unacknowledged),
        (1, 1),
        "{:?}",
        st.alarms
    );
    assert!(seen.alarms().iter().all(|a| a.id != Some(y)));
    let unshelved = client
        .alarm_command("life", "bob", &cmd(AlarmAction::Unshelve, None, None), t)
        .await
        .unwrap();
    assert!(unshelved.suppression.is_none());
    // Y is announced, then clears on the bus.
    tokio::time::timeout(PATIENCE, async {
        while seen.alarms().iter().all(|a| a.id != Some(y)) {
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
    })
    .await
    .expect("unshelving announces the active alarm");
    command(&s, "life", r#"{"clear": true}"#).await.unwrap();
    seen.wait_for(AlarmEvent::Clear, 2).await;
    plant.stop().await;
    d.0.cancel();
    d.1.await.unwrap().unwrap();
    drop(alarms);
    let on_bus = seen.alarms();
    assert_eq!(
        on_bus
            .iter()
            .filter(|a| a.event == AlarmEvent::Raise)
            .count(),
        1,
        "X's raise only: Y was announced by its last event, {on_bus:?}"
    );
    let j = Journal::open_read_only(&path).unwrap();
    let actions = j.actions(Some("life"), 0).unwrap();
    let done: Vec<(AlarmAction, &str)> =
        actions.iter().map(|a| (a.action, a.by.as_str())).collect();
    assert_eq!(
        done,
        [
            (AlarmAction::Ack, "ann"),
            (AlarmAction::Shelve, "bob"),
            (AlarmAction::Unshelve, "bob")
        ]
    );
    assert_eq!(actions[0].ids, vec![x]);
    assert!(actions.windows(2).all(|w| w[0].time_ms <= w[1].time_ms));
    let page = j
        .history(&HistoryQuery {
            plant: Some("life".into()),
            limit: 1000,
            ..Default::default()
        })
        .unwrap();
    let hidden: Vec<_> = page.entries.iter().filter(|e| !e.published).collect();
    assert!(
        !hidden.is_empty(),
        "Y's first events are journaled, unpublished"
    );
    assert!(hidden.iter().all(|e| e.alarm.id == Some(y)));
    s.close().await.unwrap();
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_fault_that_ends_while_the_diagnoser_is_down_is_cleared_with_a_note() {
    use markov_fdi::message::AlarmEvent;
    // Alarm X is active when the diagnoser stops; the fault ends while it is down; the
    // restart continues X from the journal and clears it at once, saying why.
    let dir = tmp("journal-note");
    let _ = std::fs::remove_dir_all(&dir);
    let path = dir.join("journal.sqlite");
    let s = local_session().await;
    let seen = AlarmLog::default();
    let alarms = seen.record(&s, "fdi/noted/alarm").await;
    let est = s.declare_subscriber("fdi/noted/estimate").await.unwrap();
    let d = journaling(&s, &path);
    let plant = Plant::spawn(&s, "noted", Config::paper(), 5, plant_opts(None, 500.0))
        .alive()
        .await;
    estimates_until(&est, |e| e.state == Some(HealthState::Healthy)).await;
    command(&s, "noted", r#"{"direction": "a_row1", "delta": 0.2}"#)
        .await
        .unwrap();
    seen.wait_for(AlarmEvent::Raise, 1).await;
    let x = seen.alarms()[0].id.unwrap();
    d.0.cancel();
    d.1.await.unwrap().unwrap();
    let cleared = command(&s, "noted", r#"{"clear": true}"#).await.unwrap();
    // Well past a window of healthy samples before the diagnoser is back.
    let client = Client::new(s.clone(), "fdi").unwrap();
    let deadline = tokio::time::Instant::now() + PATIENCE;
    while client
        .plant_status("noted", Duration::from_secs(2))
        .await
        .unwrap()
        .k
        < cleared.from_k + 100
    {
        assert!(tokio::time::Instant::now() < deadline, "the plant runs");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let d = journaling(&s, &path);
    seen.wait_for(AlarmEvent::Clear, 1).await;
    let k_back = estimates_until(&est, |e| e.markov.is_some()).await.k;
    estimates_until(&est, |e| e.k > k_back + 50).await;
    plant.stop().await;
    d.0.cancel();
    d.1.await.unwrap().unwrap();
    drop(alarms);
    let on_bus = seen.alarms();
    let clears: Vec<_> = on_bus
        .iter()
        .filter(|a| a.event == AlarmEvent::Clear)
        .collect();
    assert_eq!(clears.len(), 1, "{on_bus:?}");
    assert_eq!(clears[0].id, Some(x), "X's clear");
    let note = clears[0].note.as_deref().unwrap_or_default();
    assert!(
        note.contains("ended while this alarm's diagnoser was away"),
        "{clears:?}"
    );
    assert_eq!(
        on_bus
            .iter()
            .filter(|a| a.event == AlarmEvent::Raise)
            .count(),
        1,
        "no second raise: {on_bus:?}"
    );
    s.close().await.unwrap();
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn watch_since_replays_the_journal_then_follows_live_without_a_gap_or_a_repeat() {
    use markov_fdi::message::{Alarm, AlarmEvent};
    use std::io::BufRead;
    // While no watcher runs, the plant raises and clears an alarm and raises a second.
    // `watch --since` then prints those (and the updates between) from the journal; the
    // second clear comes live once they are printed. It prints exactly what the bus carried since, once.
    let dir = tmp("journal-seam");
    let _ = std::fs::remove_dir_all(&dir);
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let s = listening_session(&endpoint).await;
    let since = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_millis() as u64;
    let seen = AlarmLog::default();
    let alarms = seen.record(&s, "fdi/seam/alarm").await;
    let d = journaling(&s, &dir.join("journal.sqlite"));
    let plant = Plant::spawn(&s, "seam", Config::paper(), 6, plant_opts(None, 500.0))
        .alive()
        .await;
    let fault = r#"{"direction": "a_row1", "delta": 0.2}"#;
    command(&s, "seam", fault).await.unwrap();
    seen.wait_for(AlarmEvent::Raise, 1).await;
    command(&s, "seam", r#"{"clear": true}"#).await.unwrap();
    seen.wait_for(AlarmEvent::Clear, 1).await;
    command(&s, "seam", fault).await.unwrap();
    seen.wait_for(AlarmEvent::Raise, 2).await;

    // What the journal holds by now (updates may come between the raises and clears).
    let before = seen.all().len();
    let since_arg = since.to_string();
    let mut watch = spawn_reading(&[
        "watch",
        "--plant",
        "seam",
        "--since",
        &since_arg,
        "--duration-ms",
        "6000",
        "--every-s",
        "1000",
        "--mode",
        "client",
        "--connect",
        &endpoint,
    ]);
    let out = watch.0.stdout.take().unwrap();
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel::<String>();
    let reader = std::thread::spawn(move || {
        for line in std::io::BufReader::new(out).lines().map_while(Result::ok) {
            if line.starts_with("ALARM ") {
                let _ = tx.send(line);
            }
        }
    });
    let mut printed = Vec::new();
    while printed.len() < before {
        let line = tokio::time::timeout(PATIENCE, rx.recv())
            .await
            .expect("the history's alarms are printed")
            .expect("watch prints them before it ends");
        printed.push(line);
    }
    // Now live: the second clear.
    command(&s, "seam", r#"{"clear": true}"#).await.unwrap();
    seen.wait_for(AlarmEvent::Clear, 2).await;
    let (ok, err) = tokio::task::spawn_blocking(move || wait_exit(&mut watch))
        .await
        .unwrap();
    assert!(ok, "watch ends by itself: {err}");
    reader.join().unwrap();
    while let Ok(line) = rx.try_recv() {
        printed.push(line);
    }
    plant.stop().await;
    d.0.cancel();
    d.1.await.unwrap().unwrap();
    drop(alarms);
    let on_bus: Vec<Alarm> = seen
        .alarms()
        .into_iter()
        .filter(|a| a.event != AlarmEvent::Stale)
        .collect();
    let watched: Vec<Alarm> = printed
        .iter()
        .map(|l| {
            let json = l.splitn(3, ' ').nth(2).unwrap();
            serde_json::from_str(json).unwrap()
        })
        .collect();
    let count = |e: AlarmEvent| on_bus.iter().filter(|a| a.event == e).count();
    assert_eq!(
        (count(AlarmEvent::Raise), count(AlarmEvent::Clear)),
        (2, 2),
        "{on_bus:?}"
    );
    assert!(before < on_bus.len(), "the last clear came live");
    assert_eq!(
        watched, on_bus,
        "watch --since printed each alarm once, in order"
    );
    s.close().await.unwrap();
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_kill_9_during_a_burst_of_alarms_loses_none_from_the_journal_and_the_restart_raises_none_again()
 {
    use markov_fdi::message::{Alarm, AlarmEvent};
    use markov_fdi::service::journal::{HistoryQuery, Journal};
    // 20 plants turn faulty at once; the diagnoser process is killed (SIGKILL) once the
    // bus has carried some of the alarms. Every alarm the bus carried is in the journal,
    // none twice. Restarted on the same journal, the diagnoser continues every plant's
    // alarm: the journal ends with one raise per plant.
    let dir = tmp("journal-kill");
    let _ = std::fs::remove_dir_all(&dir);
    let journal = dir.join("journal.sqlite");
    let journal_arg = journal.to_str().unwrap().to_string();
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let diagnose = || {
        spawn_diagnose(&[
            "--journal",
            &journal_arg,
            "--workers",
            "2",
            "--listen",
            &endpoint,
        ])
    };
    let mut d = diagnose();
    let s = client_session(&endpoint).await;
    wait_alive(&s, "fdi/_diagnoser/diagnoser/alive").await;
    let seen = AlarmLog::default();
    let _alarms = seen.record(&s, "fdi/*/alarm").await;
    let names: Vec<String> = (0..20).map(|i| format!("b-{i:02}")).collect();
    let plants = spawn(&[
        "plant",
        "--config",
        PAPER,
        "--name",
        "b",
        "--count",
        "20",
        "--rate-hz",
        "200",
        "--mode",
        "client",
        "--connect",
        &endpoint,
    ]);
    for name in &names {
        wait_alive(&s, &format!("fdi/{name}/alive/plant")).await;
    }
    // Every plant diagnosed (healthy) before the burst.
    tokio::time::timeout(PATIENCE, async {
        for name in &names {
            loop {
                let replies = s
                    .get(format!("fdi/{name}/status/diagnoser"))
                    .timeout(Duration::from_secs(2))
                    .await
                    .unwrap();
                let healthy = match replies.recv_async().await.map(|r| r.into_result()) {
                    Ok(Ok(sample)) => {
                        serde_json::from_slice::<PlantCounters>(&sample.payload().to_bytes())
                            .is_ok_and(|c| c.state == Some(HealthState::Healthy))
                    }
                    _ => false,
                };
                if healthy {
                    break;
                }
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
        }
    })
    .await
    .expect("every plant healthy");
    let mut burst = tokio::task::JoinSet::new();
    for name in names.clone() {
        let s = s.clone();
        burst.spawn(async move {
            command(&s, &name, r#"{"direction": "a_row1", "delta": 0.25}"#)
                .await
                .unwrap()
        });
    }
    while let Some(done) = burst.join_next().await {
        done.unwrap();
    }
    tokio::time::timeout(PATIENCE, async {
        while seen.all().len() < 8 {
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
    })
    .await
    .expect("alarms on the bus");
    signal(&d, "KILL");
    let _ = tokio::task::spawn_blocking(move || wait_exit(&mut d)).await;
    let on_bus = seen.all();

    let identity = |p: &str, a: &Alarm| (p.to_string(), a.k, format!("{:?}", a.event), a.id);
    let read = || {
        let j = Journal::open_read_only(&journal).unwrap();
        let mut all = Vec::new();
        let mut after = None;
        loop {
            let page = j
                .history(&HistoryQuery {
                    after,
                    limit: 1000,
                    ..Default::default()
                })
                .unwrap();
            all.extend(page.entries.into_iter().map(|e| (e.plant, e.alarm)));
            match page.next {
                Some(n) => after = Some(n),
                None => break all,
            }
        }
    };
    let journaled = read();
    let ids: std::collections::BTreeSet<_> =
        journaled.iter().map(|(p, a)| identity(p, a)).collect();
    assert_eq!(ids.len(), journaled.len(), "no alarm twice in the journal");
    for (p, a) in &on_bus {
        assert!(
            ids.contains(&identity(p, a)),
            "{p} {a:?} was published and is in the journal"
        );
    }

    // Restart: every plant's fault persists, so every plant ends with its one alarm.
    let d = diagnose();
    wait_alive(&s, "fdi/_diagnoser/diagnoser/alive").await;
    tokio::time::timeout(PATIENCE, async {
        loop {
            let active = Journal::open_read_only(&journal)
                .and_then(|j| j.active())
                .map_or(0, |a| a.len());
            let raised = read()
                .iter()
                .filter(|(_, a)| a.event == AlarmEvent::Raise)
                .count();
            if active == names.len() && raised == names.len() {
                break;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    })
    .await
    .expect("every plant's alarm active after the restart");
    tokio::task::spawn_blocking(move || (terminate(d), terminate(plants)))
        .await
        .unwrap();
    let journaled = read();
    for name in &names {
        let raises = journaled
            .iter()
            .filter(|(p, a)| p == name && a.event == AlarmEvent::Raise)
            .count();
        assert_eq!(
            raises, 1,
            "{name}: one raise across the kill and the restart"
        );
    }
    let ids: std::collections::BTreeSet<_> =
        journaled.iter().map(|(p, a)| identity(p, a)).collect();
    assert_eq!(ids.len(), journaled.len(), "no alarm twice in the journal");
    s.close().await.unwrap();
    let _ = std::fs::remove_dir_all(&dir);
}
