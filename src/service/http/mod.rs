//! The diagnoser's HTTP side (`diagnose --http ADDR`, off by default): one self-contained
//! page (inline CSS and JS, nothing fetched from elsewhere) that shows every plant live,
//! its server-sent events, and `/metrics` in the Prometheus text format.
//!
//! ```text
//!  workers ──put──► <prefix>/*/estimate, <prefix>/*/alarm ──► zenoh bus
//!                     │ (local delivery to this session's own subscribers)
//!                     ▼
//!  board: a callback that only queues (bounded, never waits: full = dropped and counted)
//!         ─► the `fdi-dashboard` thread parses and keeps, per plant, the latest
//!            Estimate's numbers and a short ring of chart points
//!  GET /         the page                      GET /metrics  counters read from the
//!  GET /events   SSE, ≤ 10 events/s a client                 registry's atomics
//! ```
//!
//! Nothing is added to a worker's per-sample path but zenoh's local delivery of what it
//! publishes anyway, and one `try_send` of the received sample (an `Arc`'d payload, no
//! copy) into the board's queue (flume: a short internal lock shared only with the
//! board's thread). The workers never take the board's lock. Everything from
//! the network is bounded: connections, event streams, header read time, plants kept.
//!
//! **Why hyper by hand, not axum.** Three GET routes, a 405 and a 404 are one `match`
//! (`server::route`); the event stream is a bounded `http_body_util::Channel` body. axum
//! 0.8 (`default-features = false, features = ["http1", "tokio"]`) would give the routes
//! and an `Sse` type, but measured on a throwaway server of the same three routes (same
//! hyper 1.13, tokio 1.54; `cargo build --release -j2` from cold on this 2-core VM,
//! `cargo tree -e normal --prefix none | sort -u | wc -l`): 46 crates against 29,
//! 267 s against 84 s of build, a 1.67 MB binary against 1.42 MB (+246 KB), for no
//! behaviour we lack; the connection limits, header timeout and drain on shutdown here
//! would be tower layers or hand code there too. Kept; revisit if the routes grow
//! past a handful or need extractors.

mod board;
mod metrics;
mod operators;
mod server;
mod sse;

use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::sync::Arc;

pub use board::{Board, CHART_POINTS, Feed};
pub use operators::Operators;
pub use server::serve;

use std::future::Future;
use std::pin::Pin;

use crate::message::{AlarmCommand, AlarmCommandReply, AlarmList, PlantCounters};
use crate::service::ident_time::IdentTimeSnapshot;

/// The address `--http` binds when it is given no value: loopback only.
pub const DEFAULT_ADDR: SocketAddr = SocketAddr::new(IpAddr::V4(Ipv4Addr::LOCALHOST), 9898);

/// Parse the value of `--http`: a bare port (`9898`, bound on 127.0.0.1), `HOST:PORT`
/// with an IP address (`127.0.0.1:9898`, `[::1]:9898`), or `localhost:PORT`. Any
/// address other than loopback has to be written out; the diagnoser warns when it
/// binds one.
///
/// # Errors
/// A sentence saying what is wrong with `text`.
pub fn parse_addr(text: &str) -> Result<SocketAddr, String> {
    let t = text.trim();
    if let Ok(port) = t.parse::<u16>() {
        return Ok(SocketAddr::new(IpAddr::V4(Ipv4Addr::LOCALHOST), port));
    }
    if let Some(port) = t.strip_prefix("localhost:") {
        let port = port
            .parse::<u16>()
            .map_err(|e| format!("--http {text}: bad port: {e}"))?;
        return Ok(SocketAddr::new(IpAddr::V4(Ipv4Addr::LOCALHOST), port));
    }
    t.parse::<SocketAddr>().map_err(|_| {
        format!(
            "--http {text}: give a port (bound on 127.0.0.1), IP:PORT, [IPv6]:PORT or localhost:PORT"
        )
    })
}

/// The diagnoser-wide numbers of `/metrics` and the page's header.
#[derive(Debug, Clone, Default)]
pub struct ServiceNumbers {
    /// Diagnoser id.
    pub id: String,
    /// Worker threads.
    pub workers: usize,
    /// Seconds since start.
    pub uptime_s: f64,
    /// Messages on keys that name no plant.
    pub unroutable: u64,
    /// Most plants served at once.
    pub max_plants: usize,
    /// Messages refused because a new plant would exceed `max_plants`.
    pub refused_plants: u64,
    /// Plants evicted for idleness.
    pub evicted_plants: u64,
    /// Samples that reached their worker just after their plant's eviction.
    pub evicted_samples: u64,
    /// Live members of the diagnoser's fleet as it sees them, itself included (0 when it
    /// does not share the plants).
    pub fleet_members: usize,
    /// io messages of plants another member serves.
    pub not_owned: u64,
    /// Plants handed over to another member.
    pub released_plants: u64,
    /// The alarm journal, when the diagnoser keeps one.
    pub journal: Option<crate::message::JournalStatus>,
    /// Alarms by lifecycle state, plants silenced.
    pub alarms: crate::message::AlarmCounts,
    /// Messages waiting in each worker's queue.
    pub queue_depth: Vec<usize>,
    /// Capacity of each worker's queue (messages).
    pub queue_capacity: usize,
    /// The identification-time histogram (every `Estimator::push`).
    pub ident: IdentTimeSnapshot,
    /// Process CPU seconds (user + system), where readable.
    pub cpu_s: Option<f64>,
    /// Resident set size, where readable.
    pub rss_bytes: Option<u64>,
    /// The model's threshold on the consistency ratio (drawn on the page's charts).
    pub consistency_threshold: Option<f64>,
}

/// What the HTTP side reads from the diagnoser: its counters, at the moment of asking.
/// Implemented by the diagnoser over its registry; a test can give its own.
pub trait Source: Send + Sync + 'static {
    /// The counters of one plant, if it is served.
    fn plant(&self, name: &str) -> Option<PlantCounters>;
    /// The counters of every plant served (any order).
    fn plants(&self) -> Vec<(Arc<str>, PlantCounters)>;
    /// The diagnoser-wide numbers.
    fn service(&self) -> ServiceNumbers;
    /// Seconds since start (what an event needs, without reading the process's usage).
    fn uptime_s(&self) -> f64 {
        self.service().uptime_s
    }
    /// The alarm list (`GET /alarms`).
    fn alarms(&self) -> AlarmList {
        AlarmList::default()
    }
    /// Send an operator's alarm command (`POST /alarms`, once the operator is
    /// authenticated); the diagnoser's answer, or the reason it was refused.
    fn alarm_command(
        &self,
        plant: String,
        operator: String,
        command: AlarmCommand,
    ) -> CommandFuture {
        let _ = (plant, operator, command);
        Box::pin(async { Err("this source takes no alarm commands".to_string()) })
    }
}

/// The answer to an alarm command, to come.
pub type CommandFuture = Pin<Box<dyn Future<Output = Result<AlarmCommandReply, String>> + Send>>;

/// Plants per row event, and the like: limits on what one client can make the server do.
pub(crate) mod limits {
    use std::time::Duration;
    /// Connections served at once; more are closed at once.
    pub const MAX_CONNECTIONS: usize = 64;
    /// Event streams open at once; more get 503.
    pub const MAX_EVENT_STREAMS: usize = 16;
    /// Plants a client may chart at once.
    pub const MAX_SELECTED: usize = 8;
    /// Most table rows a client may ask for.
    pub const MAX_ROWS: usize = 2000;
    /// Rows sent in one event at most (the rest follow in the next ones).
    pub const ROWS_PER_EVENT: usize = 500;
    /// Time allowed to send a request's header.
    pub const HEADER_TIMEOUT: Duration = Duration::from_secs(5);
    /// The period of an event stream's events (≤ 10 a second a client).
    pub const TICK: Duration = Duration::from_millis(100);
    /// Table rows go out every this many ticks (twice a second).
    pub const ROW_TICKS: u64 = 5;
    /// A comment line this often keeps an idle stream open (and finds closed ones).
    pub const KEEPALIVE_TICKS: u64 = 50;
    /// An event stream whose client has not taken an event for this long is closed.
    pub const SEND_TIMEOUT: Duration = Duration::from_secs(10);
    /// How long the server waits for its connections at shutdown.
    pub const DRAIN: Duration = Duration::from_secs(2);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn addresses() {
        assert_eq!(parse_addr("9898").unwrap(), DEFAULT_ADDR);
        assert_eq!(
            parse_addr("localhost:80").unwrap().to_string(),
            "127.0.0.1:80"
        );
        assert_eq!(parse_addr("[::1]:80").unwrap().to_string(), "[::1]:80");
        let any = parse_addr("0.0.0.0:8080").unwrap();
        assert!(
            !any.ip().is_loopback(),
            "written out: allowed, warned at bind"
        );
        for bad in [
            "",
            "abc",
            "70000",
            "localhost:x",
            "example.org:80",
            "1.2.3.4",
        ] {
            assert!(parse_addr(bad).is_err(), "{bad}");
        }
    }
}
