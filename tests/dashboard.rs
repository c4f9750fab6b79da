//! The diagnoser's dashboard and `/metrics` as a person and a scraper see them: a
//! diagnoser with `http` on 127.0.0.1 in this process, a plant with a scheduled fault,
//! the page in headless Chromium driven over its DevTools protocol (one page session,
//! the DOM polled with deadlines), and `/metrics` read by a Prometheus text parser and
//! checked against the diagnoser's own status. Every session is loopback-only; every
//! wait has a deadline.
//!
//! The browser test needs Chromium (`apt-get install chromium`, or `CHROMIUM=/path`):
//! without it, it says so and passes, unless `CI` is set, where it fails.

mod common;

use common::{
    PATIENCE, Plant, Proc, Service, free_port, paper_toml, plant_opts, schedule, spawn_diagnose,
};

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use markov_fdi::config::Config;
use markov_fdi::message::{DiagnoserStatus, Estimate, HealthState, PlantStatus};
use markov_fdi::service::client::{Client, parse_estimates};
use markov_fdi::service::diagnoser::DiagnoserOptions;
use markov_fdi::service::plant::PlantOptions;
use serde_json::{Value, json};

/// The service fixture with its diagnoser serving HTTP on 127.0.0.1:`port`, once its
/// liveliness token is up and its HTTP port answers.
async fn start_diagnoser(port: u16) -> Service {
    let s = Service::start(DiagnoserOptions {
        workers: 2,
        http: Some(SocketAddr::from(([127, 0, 0, 1], port))),
        ..DiagnoserOptions::default()
    })
    .await;
    // Bound before the liveliness token: the port answers now.
    TcpStream::connect(("127.0.0.1", port)).expect("the dashboard listens");
    s
}

/// The tests' plant options without truth and history (the board shows neither).
fn board_plant(samples: Option<u64>, rate_hz: f64) -> PlantOptions {
    PlantOptions {
        publish_truth: false,
        history: 0,
        ..plant_opts(samples, rate_hz)
    }
}

/// The paper plant with δ = `delta` along a_row1 from sample `start` on.
fn faulty_config(start: u64, delta: f64) -> Config {
    paper_toml()
        .push("schedule", schedule("a_row1", start, None, delta))
        .config()
}

/// An HTTP response: status, header block (lower-cased), body.
struct Reply {
    status: u16,
    head: String,
    body: String,
}

/// Send `request` (raw bytes) to 127.0.0.1:`port` and read the reply until the server
/// closes the connection (`Connection: close`) or `limit` bytes, within PATIENCE.
fn raw(port: u16, request: &[u8], limit: usize) -> Reply {
    let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
    s.set_read_timeout(Some(Duration::from_millis(500)))
        .unwrap();
    s.write_all(request).unwrap();
    let deadline = Instant::now() + PATIENCE;
    let mut buf = Vec::new();
    let mut chunk = [0u8; 16384];
    while buf.len() < limit {
        match s.read(&mut chunk) {
            Ok(0) => break,
            Ok(n) => buf.extend_from_slice(&chunk[..n]),
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                assert!(Instant::now() < deadline, "no complete reply in time");
            }
            Err(_) => break, // reset by the server
        }
    }
    let text = String::from_utf8_lossy(&buf).into_owned();
    let (head, body) = text.split_once("\r\n\r\n").unwrap_or((&text, ""));
    let status = head
        .split_whitespace()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(0);
    Reply {
        status,
        head: head.to_lowercase(),
        body: body.to_string(),
    }
}

fn get(port: u16, path: &str) -> Reply {
    let req = format!("GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n");
    raw(port, req.as_bytes(), usize::MAX)
}

/// The diagnoser's status, as its zenoh queryable answers it.
async fn status(s: &zenoh::Session) -> DiagnoserStatus {
    Client::new(s.clone(), "fdi")
        .unwrap()
        .diagnoser_status("diagnoser", "", Duration::from_secs(5))
        .await
        .unwrap()
}

/// `POST /alarms` with `body`, Basic credentials `user_password`, a content type and an
/// Origin.
fn post_command(
    port: u16,
    user_password: Option<&str>,
    content_type: &str,
    origin: Option<&str>,
    body: &str,
) -> Reply {
    use base64::Engine;
    let mut req = format!(
        "POST /alarms HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nConnection: close\r\nContent-Type: {content_type}\r\nContent-Length: {}\r\n",
        body.len()
    );
    if let Some(up) = user_password {
        let token = base64::engine::general_purpose::STANDARD.encode(up);
        req.push_str(&format!("Authorization: Basic {token}\r\n"));
    }
    if let Some(o) = origin {
        req.push_str(&format!("Origin: {o}\r\n"));
    }
    req.push_str("\r\n");
    req.push_str(body);
    raw(port, req.as_bytes(), usize::MAX)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_operator_acknowledges_over_http_and_nobody_else_can() {
    use markov_fdi::message::{AlarmCommandReply, AlarmList, AlarmState};
    use markov_fdi::service::http::Operators;
    let port = free_port();
    let s = Service::start(DiagnoserOptions {
        workers: 1,
        http: Some(SocketAddr::from(([127, 0, 0, 1], port))),
        http_operators: Some(std::sync::Arc::new(
            Operators::parse("ann:TEST-ONLY-pw\n", "test").unwrap(),
        )),
        ..DiagnoserOptions::default()
    })
    .await;
    let _plant = Plant::spawn(
        &s,
        "h1",
        faulty_config(100, 0.3),
        7,
        board_plant(None, 500.0),
    );
    // The fault's alarm in the list, unacknowledged.
    let deadline = Instant::now() + PATIENCE;
    let alarm = loop {
        let list: AlarmList = serde_json::from_str(&get(port, "/alarms").body).unwrap();
        assert!(list.commands, "commands on");
        if let Some(a) = list.alarms.into_iter().find(|a| a.plant == "h1") {
            break a;
        }
        assert!(Instant::now() < deadline, "no alarm listed");
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    assert_eq!(alarm.state, AlarmState::Unacknowledged);
    let body = format!(r#"{{"plant":"h1","action":"ack","id":{}}}"#, alarm.id);
    let reply = tokio::task::spawn_blocking(move || {
        // Refused, nothing sent: no credentials, a wrong password, an unknown user, not
        // JSON (a form from another page), another origin, not a command.
        for (creds, ct, origin, want) in [
            (None, "application/json", None, 401),
            (Some("ann:wrong"), "application/json", None, 401),
            (Some("bob:TEST-ONLY-pw"), "application/json", None, 401),
            (Some("ann:TEST-ONLY-pw"), "text/plain", None, 403),
            (
                Some("ann:TEST-ONLY-pw"),
                "application/json",
                Some("http://evil.example"),
                403,
            ),
        ] {
            let r = post_command(port, creds, ct, origin, &body);
            assert_eq!(r.status, want, "{creds:?} {ct} {origin:?}: {}", r.body);
            assert!(
                !r.head.contains("www-authenticate"),
                "no browser prompt: {}",
                r.head
            );
        }
        let r = post_command(
            port,
            Some("ann:TEST-ONLY-pw"),
            "application/json",
            None,
            r#"{"action":"ack"}"#,
        );
        assert_eq!(r.status, 400, "{}", r.body);
        let r = post_command(
            port,
            Some("ann:TEST-ONLY-pw"),
            "application/json",
            None,
            r#"{"plant":"h1","action":"ack","id":1}"#,
        );
        assert_eq!(r.status, 409, "the diagnoser's refusal: {}", r.body);
        assert!(r.body.contains("no alarm 1"), "{}", r.body);
        let same_origin = format!("http://127.0.0.1:{port}");
        post_command(
            port,
            Some("ann:TEST-ONLY-pw"),
            "application/json",
            Some(&same_origin),
            &body,
        )
    })
    .await
    .unwrap();
    assert_eq!(reply.status, 200, "{}", reply.body);
    let reply: AlarmCommandReply = serde_json::from_str(&reply.body).unwrap();
    assert_eq!(
        (reply.by.as_str(), reply.acknowledged.clone()),
        ("ann", vec![alarm.id])
    );
    let list: AlarmList = serde_json::from_str(&get(port, "/alarms").body).unwrap();
    let a = list.alarms.iter().find(|a| a.id == alarm.id).unwrap();
    assert_eq!(
        (a.state, a.acknowledged_by.as_deref()),
        (AlarmState::Acknowledged, Some("ann"))
    );
    // /metrics: alarms by state; the status agrees.
    let (_, m) = scrape(port);
    assert_eq!(
        value(&m, "fdi_alarms", &[("state", "acknowledged")]),
        Some(1.0)
    );
    assert_eq!(
        value(&m, "fdi_alarms", &[("state", "unacknowledged")]),
        Some(0.0)
    );
    assert_eq!(value(&m, "fdi_alarm_book_dropped_total", &[]), Some(0.0));
    assert_eq!(
        value(&m, "fdi_silenced_plants", &[("kind", "shelved")]),
        Some(0.0)
    );
    let refused = value(&m, "fdi_alarm_commands_refused_total", &[]);
    assert_eq!(
        refused,
        Some(1.0),
        "the one the diagnoser refused (the others never reached it)"
    );
    let st = status(&s).await;
    assert_eq!((st.alarms.acknowledged, st.alarms.refused_commands), (1, 1));
}

// ---------------------------------------------------------------------------------------
// /metrics against the status

/// The value of the one sample of `name` whose labels include `labels`.
fn value(scrape: &prometheus_parse::Scrape, name: &str, labels: &[(&str, &str)]) -> Option<f64> {
    let hits: Vec<_> = scrape
        .samples
        .iter()
        .filter(|s| s.metric == name && labels.iter().all(|(k, v)| s.labels.get(k) == Some(*v)))
        .collect();
    assert!(hits.len() <= 1, "{name} {labels:?}: {} samples", hits.len());
    hits.first().map(|s| match &s.value {
        prometheus_parse::Value::Counter(v)
        | prometheus_parse::Value::Gauge(v)
        | prometheus_parse::Value::Untyped(v) => *v,
        other => panic!("{name}: not a number: {other:?}"),
    })
}

fn scrape(port: u16) -> (Reply, prometheus_parse::Scrape) {
    let r = get(port, "/metrics");
    assert_eq!(r.status, 200, "{}", r.head);
    let lines = r.body.lines().map(|l| Ok(l.to_string()));
    let parsed = prometheus_parse::Scrape::parse(lines).expect("/metrics parses");
    (r, parsed)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn metrics_agree_with_the_status() {
    let port = free_port();
    let s = start_diagnoser(port).await;
    // A plant that turns faulty, and a sender of three malformed messages.
    let est = s.declare_subscriber("fdi/m1/estimate").await.unwrap();
    let samples = 400u64;
    let plant = Plant::spawn(
        &s,
        "m1",
        faulty_config(150, 0.3),
        7,
        board_plant(Some(samples), 2000.0),
    );
    for _ in 0..3 {
        s.put("fdi/junk/io", "not json").await.unwrap();
    }
    let mut last: Option<Estimate> = None;
    let deadline = tokio::time::Instant::now() + PATIENCE;
    while last.as_ref().is_none_or(|e| e.k + 1 < samples) {
        let sample = tokio::time::timeout_at(deadline, est.recv_async())
            .await
            .expect("estimates of m1")
            .unwrap();
        last = parse_estimates(&sample.payload().to_bytes()).unwrap().pop();
    }
    drop(est);
    let last = last.unwrap();
    let published: PlantStatus = plant.finished().await;
    assert_eq!(published.published, samples);
    assert_eq!(last.state, Some(HealthState::Faulty), "{last:?}");
    // Quiet now: wait until every sample is accounted for.
    let st = loop {
        let st = status(&s).await;
        let plants = st.plants.clone().unwrap_or_default();
        // The plant has stopped (its liveliness token went): stale, the final state.
        let done = plants.get("m1").is_some_and(|c| {
            c.counts.received == samples
                && c.counts.accounted()
                && c.state == Some(HealthState::Stale)
        }) && plants.get("junk").is_some_and(|c| c.counts.received == 3);
        if done {
            break st;
        }
        assert!(
            tokio::time::Instant::now() < deadline,
            "not accounted: {st:?}"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    // The board follows the estimates on its own thread: wait until it shows the last
    // one's δ̂ and standard error (a steady fault gives many estimates of one δ̂ and
    // stderrs that differ in the last bits: waiting on δ̂ alone could stop one early).
    let (reply, m) = loop {
        let (reply, m) = scrape(port);
        let shown = (
            value(&m, "fdi_plant_delta", &[("plant", "m1")]),
            value(&m, "fdi_plant_delta_stderr", &[("plant", "m1")]),
        );
        if shown == (last.delta_model, last.delta_model_stderr) {
            break (reply, m);
        }
        assert!(
            tokio::time::Instant::now() < deadline,
            "δ̂ ± stderr on /metrics: {shown:?} vs {:?} ± {:?}",
            last.delta_model,
            last.delta_model_stderr
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    assert!(
        reply
            .head
            .contains("content-type: text/plain; version=0.0.4"),
        "{}",
        reply.head
    );
    let plants = st.plants.as_ref().unwrap();
    assert_eq!(value(&m, "fdi_plants", &[]), Some(plants.len() as f64));
    assert_eq!(value(&m, "fdi_workers", &[]), Some(st.workers as f64));
    let mut processed_total = 0.0;
    for (name, c) in plants {
        let p = [("plant", name.as_str())];
        let get =
            |metric: &str| value(&m, metric, &p).unwrap_or_else(|| panic!("{metric} of {name}"));
        let received = get("fdi_plant_received_samples_total");
        let processed = get("fdi_plant_processed_samples_total");
        assert_eq!(received, c.counts.received as f64, "{name}");
        assert_eq!(processed, c.counts.processed as f64, "{name}");
        // Every per-plant counter family against the status's field of the same count.
        for (metric, count) in [
            ("fdi_plant_messages_total", c.counts.messages),
            ("fdi_plant_alarms_total", c.counts.alarms),
            ("fdi_plant_identified_samples_total", c.counts.identified),
            ("fdi_plant_unsent_estimates_total", c.counts.unsent),
            ("fdi_plant_gaps_total", c.counts.gaps),
            ("fdi_plant_replayed_samples_total", c.counts.replayed),
            (
                "fdi_plant_history_malformed_total",
                c.counts.history_malformed,
            ),
            (
                "fdi_plant_replay_rejected_samples_total",
                c.counts.replay_rejected,
            ),
        ] {
            assert_eq!(get(metric), count as f64, "{name} {metric}");
        }
        let mut rejected = 0.0;
        for (reason, n) in &c.counts.rejected {
            let v = value(
                &m,
                "fdi_plant_rejected_samples_total",
                &[("plant", name), ("reason", reason)],
            );
            assert_eq!(v, Some(*n as f64), "{name} {reason}");
            rejected += v.unwrap();
        }
        let all_reasons: f64 = m
            .samples
            .iter()
            .filter(|s| {
                s.metric == "fdi_plant_rejected_samples_total"
                    && s.labels.get("plant") == Some(name)
            })
            .map(|s| match s.value {
                prometheus_parse::Value::Counter(v) => v,
                _ => panic!("a counter"),
            })
            .sum();
        assert_eq!(
            all_reasons, rejected,
            "{name}: no reason beyond the status's"
        );
        assert_eq!(
            received,
            processed + rejected,
            "{name}: received = processed + rejected"
        );
        let state = c.state.map_or("none", HealthState::as_str);
        assert_eq!(
            value(&m, "fdi_plant_state", &[("plant", name), ("state", state)]),
            Some(1.0),
            "{name}"
        );
        processed_total += processed;
    }
    assert_eq!(
        value(
            &m,
            "fdi_plant_state",
            &[("plant", "m1"), ("state", "stale")]
        ),
        Some(1.0)
    );
    assert_eq!(
        value(
            &m,
            "fdi_plant_rejected_samples_total",
            &[("plant", "junk"), ("reason", "malformed")]
        ),
        Some(3.0)
    );
    assert_eq!(
        value(&m, "fdi_rejected_samples_total", &[("reason", "malformed")]),
        Some(3.0)
    );
    assert_eq!(
        value(&m, "fdi_plants_by_state", &[("state", "stale")]),
        Some(1.0)
    );
    // The fleet: this diagnoser alone, as its status says.
    assert_eq!(
        value(&m, "fdi_fleet_members", &[]),
        Some(st.fleet.members.len() as f64)
    );
    assert_eq!(st.fleet.members.len(), 1, "{:?}", st.fleet);
    for (metric, count) in [
        ("fdi_not_owned_messages_total", st.fleet.not_owned),
        ("fdi_released_plants_total", st.fleet.released_plants),
    ] {
        assert_eq!(value(&m, metric, &[]), Some(count as f64), "{metric}");
    }
    // δ̂ and its direction, as the last Estimate said.
    let dir = last.direction.as_deref().unwrap();
    assert_eq!(
        value(
            &m,
            "fdi_plant_delta",
            &[("plant", "m1"), ("direction", dir)]
        ),
        last.delta_model
    );
    assert_eq!(
        value(&m, "fdi_plant_delta_stderr", &[("plant", "m1")]),
        last.delta_model_stderr
    );
    assert!((last.delta_model.unwrap() - 0.3).abs() < 1e-6, "{last:?}");
    // The histogram: every push of every processed sample, the same time as push_s.
    let hist = m
        .samples
        .iter()
        .find(|s| s.metric == "fdi_identification_seconds")
        .expect("the histogram");
    let prometheus_parse::Value::Histogram(buckets) = &hist.value else {
        panic!(
            "fdi_identification_seconds is a histogram: {:?}",
            hist.value
        );
    };
    assert!(
        buckets
            .windows(2)
            .all(|w| w[0].less_than < w[1].less_than && w[0].count <= w[1].count)
    );
    let inf = buckets.last().unwrap();
    assert!(inf.less_than.is_infinite());
    assert_eq!(inf.count, processed_total, "one push per processed sample");
    assert_eq!(
        value(&m, "fdi_identification_seconds_count", &[]),
        Some(processed_total)
    );
    let sum = value(&m, "fdi_identification_seconds_sum", &[]).unwrap();
    assert!(
        (sum - st.push_s).abs() <= 1e-9 * st.push_s.max(1.0),
        "{sum} vs push_s {}",
        st.push_s
    );
    for w in 0..st.workers {
        let depth = value(&m, "fdi_worker_queue_depth", &[("worker", &w.to_string())]);
        assert_eq!(depth, Some(0.0), "worker {w}: idle, its queue empty");
    }
    assert_eq!(value(&m, "fdi_worker_queue_capacity", &[]), Some(1024.0));
    assert_eq!(
        value(&m, "fdi_unroutable_messages_total", &[]),
        Some(st.unroutable as f64)
    );
    s.close().await;
}

// ---------------------------------------------------------------------------------------
// Bad requests, and the stop

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_requests_are_answered_and_the_server_stops_with_the_diagnoser() {
    let port = free_port();
    let mut s = start_diagnoser(port).await;
    let page = tokio::task::spawn_blocking(move || {
        let page = get(port, "/");
        assert_eq!(page.status, 200);
        assert!(
            page.head.contains("content-type: text/html"),
            "{}",
            page.head
        );
        assert!(page.body.contains("<title>markov-fdi"), "the page");
        // Self-contained: nothing to fetch from elsewhere.
        for outside in [
            "src=\"http",
            "href=\"http",
            "url(http",
            "@import",
            "//cdn",
            "<script src",
            "<link ",
        ] {
            assert!(
                !page.body.contains(outside),
                "the page refers outside: {outside}"
            );
        }
        for path in ["/nope", "/metrics/x", "/events/..", "/%00", "/index.htm"] {
            assert_eq!(get(port, path).status, 404, "{path}");
        }
        let post = raw(
            port,
            b"POST /metrics HTTP/1.1\r\nHost: x\r\nContent-Length: 0\r\nConnection: close\r\n\r\n",
            usize::MAX,
        );
        assert_eq!(post.status, 405);
        assert!(post.head.contains("allow: get, head"), "{}", post.head);
        // Read-only (no --http-operators): the list says so and a command is refused.
        let list: Value = serde_json::from_str(&get(port, "/alarms").body).unwrap();
        assert_eq!(list["commands"], false, "{list}");
        let cmd = post_command(
            port,
            Some("ann:pw"),
            "application/json",
            None,
            r#"{"plant":"x","action":"ack"}"#,
        );
        assert_eq!(cmd.status, 403, "{}", cmd.body);
        assert!(cmd.body.contains("read-only"), "{}", cmd.body);
        // Garbage and an oversized header: an error status or a closed connection.
        let junk = raw(port, b"\x00\x01\x02 garbage\r\n\r\n", usize::MAX);
        assert!(junk.status == 400 || junk.status == 0, "{}", junk.status);
        let mut big = b"GET / HTTP/1.1\r\nX-Big: ".to_vec();
        big.extend(std::iter::repeat_n(b'a', 200_000));
        big.extend(b"\r\n\r\n");
        let big = raw(port, &big, usize::MAX);
        assert!(
            big.status == 431 || big.status == 400 || big.status == 0,
            "{}",
            big.status
        );
        // A bad query is ignored, not fatal: the stream starts with its hello.
        let ev = raw(
            port,
            b"GET /events?select=%ZZ,%,,&filter=%&limit=x HTTP/1.1\r\nHost: x\r\n\r\n",
            200,
        );
        assert_eq!(ev.status, 200, "{}", ev.head);
        assert!(
            ev.head.contains("content-type: text/event-stream"),
            "{}",
            ev.head
        );
        assert!(ev.body.contains("event: hello"), "{}", ev.body);
        // Still serving.
        assert_eq!(get(port, "/metrics").status, 200);
        page
    })
    .await
    .unwrap();
    assert!(page.body.len() > 1000);
    // An open event stream when the diagnoser stops: closed, and the port with it.
    let mut stream = TcpStream::connect(("127.0.0.1", port)).unwrap();
    stream
        .write_all(b"GET /events HTTP/1.1\r\nHost: x\r\n\r\n")
        .unwrap();
    stream
        .set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    let mut first = [0u8; 64];
    let n = stream.read(&mut first).unwrap();
    assert!(String::from_utf8_lossy(&first[..n]).starts_with("HTTP/1.1 200"));
    tokio::time::timeout(PATIENCE, s.stop_diagnoser())
        .await
        .expect("the diagnoser stops");
    let closed = tokio::task::spawn_blocking(move || {
        let deadline = Instant::now() + PATIENCE;
        let mut buf = [0u8; 4096];
        loop {
            match stream.read(&mut buf) {
                Ok(0) => return true,
                Ok(_) => {}
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) => {}
                Err(_) => return true, // reset
            }
            if Instant::now() > deadline {
                return false;
            }
        }
    })
    .await
    .unwrap();
    assert!(closed, "the event stream ends with the diagnoser");
    assert!(
        TcpStream::connect(("127.0.0.1", port)).is_err(),
        "the port is closed"
    );
    let _ = s.s.close().await;
}

// ---------------------------------------------------------------------------------------
// The page in a browser

/// Chromium's path: `CHROMIUM`, or the first of the usual names on PATH.
fn chromium() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("CHROMIUM") {
        return Some(PathBuf::from(p));
    }
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path)
        .flat_map(|d| ["chromium", "chromium-browser", "google-chrome"].map(|n| d.join(n)))
        .find(|p| p.is_file())
}

/// Start headless Chromium with its DevTools on a free loopback port; the browser
/// endpoint's websocket URL. Every network request it would make on its own is
/// disabled, and any host name but localhost resolves to nothing.
fn launch(exe: &PathBuf, profile: &PathBuf) -> (Proc, String) {
    let _ = std::fs::remove_dir_all(profile);
    std::fs::create_dir_all(profile).unwrap();
    let log = std::fs::File::create(profile.with_extension("log")).unwrap();
    let child = Command::new(exe)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-dev-shm-usage",
            "--no-first-run",
            "--no-default-browser-check",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--disable-extensions",
            "--disable-default-apps",
            "--disable-domain-reliability",
            "--disable-client-side-phishing-detection",
            "--disable-breakpad",
            "--no-pings",
            "--host-resolver-rules=MAP * ~NOTFOUND , EXCLUDE localhost , EXCLUDE 127.0.0.1",
            "--proxy-server=127.0.0.1:9",
            "--proxy-bypass-list=127.0.0.1;localhost",
            "--remote-debugging-address=127.0.0.1",
            "--remote-debugging-port=0",
            "--window-size=1280,1000",
        ])
        .arg(format!("--user-data-dir={}", profile.display()))
        .arg("about:blank")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .expect("chromium starts");
    let browser = Proc(child);
    // Chromium writes the port it took and the browser endpoint's path here.
    let file = profile.join("DevToolsActivePort");
    let deadline = Instant::now() + PATIENCE;
    loop {
        if let Ok(text) = std::fs::read_to_string(&file) {
            let mut lines = text.lines();
            if let (Some(port), Some(path)) = (lines.next(), lines.next()) {
                return (browser, format!("ws://127.0.0.1:{port}{path}"));
            }
        }
        assert!(
            Instant::now() < deadline,
            "no DevToolsActivePort from chromium"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// A minimal DevTools protocol client over one websocket: calls wait for their answer
/// (with a deadline); events are kept for the test to read.
struct Cdp {
    ws: tungstenite::WebSocket<TcpStream>,
    next: u64,
    session: Option<String>,
    events: Vec<Value>,
}

impl Cdp {
    fn connect(url: &str) -> Self {
        let addr = url
            .trim_start_matches("ws://")
            .split('/')
            .next()
            .unwrap()
            .to_string();
        let deadline = Instant::now() + PATIENCE;
        let tcp = loop {
            match TcpStream::connect(&addr) {
                Ok(t) => break t,
                Err(e) => assert!(Instant::now() < deadline, "devtools at {addr}: {e}"),
            }
            std::thread::sleep(Duration::from_millis(50));
        };
        // The handshake waits as long as the test does (a busy machine's Chromium took
        // more than 250 ms to answer it: `HandshakeError::Interrupted`); then reads poll
        // for events every 250 ms.
        tcp.set_read_timeout(Some(PATIENCE)).unwrap();
        let (ws, _) = tungstenite::client(url, tcp).expect("devtools websocket");
        ws.get_ref()
            .set_read_timeout(Some(Duration::from_millis(250)))
            .unwrap();
        Self {
            ws,
            next: 1,
            session: None,
            events: Vec::new(),
        }
    }

    fn call(&mut self, method: &str, params: Value) -> Value {
        let id = self.next;
        self.next += 1;
        let mut msg = json!({"id": id, "method": method, "params": params});
        if let Some(s) = &self.session {
            msg["sessionId"] = json!(s);
        }
        self.ws
            .send(tungstenite::Message::text(msg.to_string()))
            .unwrap();
        let deadline = Instant::now() + PATIENCE;
        loop {
            assert!(Instant::now() < deadline, "no answer to {method}");
            let m = match self.ws.read() {
                Ok(m) => m,
                Err(tungstenite::Error::Io(e))
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) =>
                {
                    continue;
                }
                Err(e) => panic!("devtools: {e}"),
            };
            let Ok(text) = m.to_text() else { continue };
            let Ok(v) = serde_json::from_str::<Value>(text) else {
                continue;
            };
            if v["id"] == json!(id) {
                assert!(v.get("error").is_none(), "{method}: {v}");
                return v["result"].clone();
            }
            if v.get("method").is_some() {
                self.events.push(v);
            }
        }
    }

    /// Evaluate `expr` in the page; its value (JSON).
    fn eval(&mut self, expr: &str) -> Value {
        let r = self.call(
            "Runtime.evaluate",
            json!({"expression": expr, "returnByValue": true}),
        );
        assert!(r.get("exceptionDetails").is_none(), "{expr}: {r}");
        r["result"]["value"].clone()
    }
}

/// What the page shows of `plant`, read from the DOM.
const PROBE: &str = r#"JSON.stringify((() => {
  const tr = document.querySelector('#plants tbody tr[data-plant="dash1"]');
  const chart = document.querySelector('#charts .chart[data-plant="dash1"]');
  return {
    live: document.body ? document.body.dataset.live : null,
    marker: window.__fdiMarker || null,
    state: tr ? tr.dataset.state : null,
    state_text: tr ? tr.querySelector('td.state').textContent : null,
    delta: tr ? tr.querySelector('td.delta').textContent : null,
    direction: tr ? tr.querySelector('td.direction').textContent : null,
    points: chart ? Number(chart.dataset.points) : 0,
    alarm: document.querySelector('#alarms li[data-plant="dash1"]')?.textContent || null,
    lifecycle: document.querySelector('#lifecycle tbody tr[data-plant="dash1"]')?.dataset.state || null,
    acked_by: document.querySelector('#lifecycle tbody tr[data-plant="dash1"] td:nth-child(6)')?.textContent || null,
    ack_button: !!document.querySelector('#lifecycle tr[data-plant="dash1"] button[data-action="ack"]'),
    command: document.getElementById('command-result')?.dataset.ok || null,
  };
})())"#;

fn probe(cdp: &mut Cdp) -> Value {
    let text = cdp.eval(PROBE);
    serde_json::from_str(text.as_str().unwrap()).unwrap()
}

/// Poll the DOM until `done` holds (deadline PATIENCE); every state seen is pushed on
/// `states` (consecutive repeats once).
fn poll_until(
    cdp: &mut Cdp,
    states: &mut Vec<String>,
    what: &str,
    done: impl Fn(&Value) -> bool,
) -> Value {
    let deadline = Instant::now() + PATIENCE;
    loop {
        let v = probe(cdp);
        if let Some(s) = v["state"].as_str()
            && states.last().map(String::as_str) != Some(s)
        {
            states.push(s.to_string());
        }
        if done(&v) {
            return v;
        }
        assert!(
            Instant::now() < deadline,
            "{what}: the page shows {v} (states so far {states:?})"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_page_shows_a_plant_turn_faulty_and_an_operator_acknowledges_it() {
    let Some(exe) = chromium() else {
        assert!(
            !common::in_ci(),
            "CI is set but chromium is missing: apt-get install -y chromium (or set CHROMIUM)"
        );
        // Straight to stderr: the test harness captures eprintln! of passing tests.
        let _ = writeln!(
            std::io::stderr(),
            "SKIPPED the_page_shows_a_plant_turn_faulty_and_an_operator_acknowledges_it: no chromium on PATH (apt-get install chromium, or CHROMIUM=/path)"
        );
        return;
    };
    let port = free_port();
    let s = Service::start(DiagnoserOptions {
        workers: 2,
        http: Some(SocketAddr::from(([127, 0, 0, 1], port))),
        http_operators: Some(std::sync::Arc::new(
            markov_fdi::service::http::Operators::parse("ann:TEST-ONLY-pw\n", "test").unwrap(),
        )),
        ..DiagnoserOptions::default()
    })
    .await;
    let tmp = PathBuf::from(env!("CARGO_TARGET_TMPDIR"));
    let artifacts = tmp.parent().unwrap().join("dashboard-artifacts");
    std::fs::create_dir_all(&artifacts).unwrap();
    let profile = tmp.join(format!("dashboard-chromium-{}", std::process::id()));
    let (ready_tx, ready_rx) = tokio::sync::oneshot::channel::<()>();
    let base = format!("http://127.0.0.1:{port}/");
    let shot = artifacts.join("dashboard.png");
    let shot_path = shot.clone();
    let browser = tokio::task::spawn_blocking(move || {
        let (browser, url) = launch(&exe, &profile);
        let mut cdp = Cdp::connect(&url);
        let target = cdp.call("Target.createTarget", json!({"url": "about:blank"}));
        let attached = cdp.call(
            "Target.attachToTarget",
            json!({"targetId": target["targetId"], "flatten": true}),
        );
        cdp.session = attached["sessionId"].as_str().map(str::to_string);
        cdp.call("Network.enable", json!({}));
        cdp.call(
            "Emulation.setDeviceMetricsOverride",
            json!({"width": 1280, "height": 1000, "deviceScaleFactor": 1, "mobile": false}),
        );
        cdp.call("Page.navigate", json!({"url": base}));
        let mut states = Vec::new();
        poll_until(&mut cdp, &mut states, "the page connects", |v| {
            v["live"] == "1"
        });
        // A mark in this page's window: a reload would lose it.
        cdp.eval("window.__fdiMarker = 'one page session'");
        ready_tx.send(()).unwrap();
        let healthy = poll_until(&mut cdp, &mut states, "the plant appears healthy", |v| {
            v["state"] == "healthy"
        });
        assert_eq!(healthy["state_text"], "healthy");
        let faulty = poll_until(
            &mut cdp,
            &mut states,
            "the plant turns faulty, δ̂ ≈ 0.3",
            |v| {
                v["state"] == "faulty"
                    && v["delta"]
                        .as_str()
                        .and_then(|d| d.parse::<f64>().ok())
                        .is_some_and(|d| (d - 0.3).abs() < 1e-3)
                    && v["alarm"].is_string()
                    && v["points"].as_u64().is_some_and(|n| n >= 20)
            },
        );
        assert_eq!(
            faulty["marker"], "one page session",
            "the same page, never reloaded"
        );
        assert_eq!(faulty["direction"], "a_row1");
        // The alarm in the lifecycle table; the operator acknowledges it from the page.
        let listed = poll_until(
            &mut cdp,
            &mut states,
            "the alarm is listed, unacknowledged",
            |v| v["lifecycle"] == "unacknowledged" && v["ack_button"] == true,
        );
        assert_eq!(listed["acked_by"], "—");
        cdp.eval(
            "document.getElementById('op-user').value = 'ann'; \
             document.getElementById('op-password').value = 'wrong'; \
             document.querySelector('#lifecycle tr[data-plant=\"dash1\"] button[data-action=\"ack\"]').click(); true",
        );
        poll_until(&mut cdp, &mut states, "a wrong password is refused", |v| {
            v["command"] == "0"
        });
        cdp.eval(
            "document.getElementById('op-password').value = 'TEST-ONLY-pw'; \
             document.querySelector('#lifecycle tr[data-plant=\"dash1\"] button[data-action=\"ack\"]').click(); true",
        );
        let acked = poll_until(&mut cdp, &mut states, "the operator's ack shows", |v| {
            v["command"] == "1" && v["lifecycle"] == "acknowledged"
        });
        assert!(
            acked["acked_by"]
                .as_str()
                .is_some_and(|t| t.starts_with("ann ")),
            "{acked}"
        );
        let first_faulty = states.iter().position(|s| s == "faulty").unwrap();
        let first_healthy = states.iter().position(|s| s == "healthy").unwrap();
        assert!(
            first_healthy < first_faulty,
            "healthy, then faulty: {states:?}"
        );
        let png = cdp.call("Page.captureScreenshot", json!({"format": "png"}));
        use base64::Engine;
        let bytes = base64::engine::general_purpose::STANDARD
            .decode(png["data"].as_str().unwrap())
            .unwrap();
        assert!(bytes.starts_with(b"\x89PNG"), "a PNG");
        std::fs::write(&shot_path, &bytes).unwrap();
        // Every request the page made went to the dashboard itself.
        let urls: Vec<String> = cdp
            .events
            .iter()
            .filter(|e| e["method"] == "Network.requestWillBeSent")
            .filter_map(|e| e["params"]["request"]["url"].as_str().map(str::to_string))
            .collect();
        assert!(urls.iter().any(|u| u.contains("/events")), "{urls:?}");
        assert!(urls.iter().any(|u| u.ends_with("/alarms")), "{urls:?}");
        assert!(
            urls.iter().all(|u| u.starts_with(&base)),
            "requests beyond the dashboard: {urls:?}"
        );
        let _ = cdp.call("Browser.close", json!({}));
        drop(browser);
        (states, faulty)
    });
    if !matches!(tokio::time::timeout(PATIENCE, ready_rx).await, Ok(Ok(()))) {
        // The browser side failed before the page was ready: its panic is the story.
        match tokio::time::timeout(PATIENCE, browser).await {
            Ok(Err(e)) if e.is_panic() => std::panic::resume_unwind(e.into_panic()),
            other => panic!("the page did not get ready: {other:?}"),
        }
    }
    // The plant starts once the page is up: healthy for 6 s (600 samples at 100 Hz),
    // then δ = 0.3 along a_row1.
    let plant = Plant::spawn(
        &s,
        "dash1",
        faulty_config(600, 0.3),
        11,
        board_plant(None, 100.0),
    );
    let (states, faulty) = browser.await.unwrap();
    eprintln!(
        "states seen: {states:?}; last: {faulty}; screenshot {}",
        shot.display()
    );
    plant.stop().await;
    s.close().await;
}

// ---------------------------------------------------------------------------------------
// The command line

#[test]
fn diagnose_http_flag_serves_and_stops_on_sigterm() {
    let (zport, hport) = (free_port(), free_port());
    let child = spawn_diagnose(&[
        "--listen",
        &format!("tcp/127.0.0.1:{zport}"),
        "--http",
        &hport.to_string(),
    ]);
    // A bare port binds 127.0.0.1: wait for it to answer.
    let deadline = Instant::now() + PATIENCE;
    while TcpStream::connect(("127.0.0.1", hport)).is_err() {
        assert!(
            Instant::now() < deadline,
            "diagnose --http {hport} does not listen"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let m = get(hport, "/metrics");
    assert_eq!(m.status, 200);
    assert!(m.body.contains("fdi_plants 0"), "{}", m.body);
    assert_eq!(get(hport, "/").status, 200);
    let (ok, err) = common::terminate(child);
    assert!(ok, "diagnose did not stop cleanly on SIGTERM: {err}");
    let last: DiagnoserStatus = serde_json::from_str(err.lines().last().unwrap()).unwrap();
    assert_eq!(last.totals.plants, 0, "{err}");
    assert!(
        TcpStream::connect(("127.0.0.1", hport)).is_err(),
        "the port is closed"
    );
}
