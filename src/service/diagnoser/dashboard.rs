//! `DiagnoserOptions::http`: bind the address, feed the board from this session's own
//! estimates and alarms (every member's, in a fleet), serve until the diagnoser stops.

use std::net::SocketAddr;
use std::sync::Arc;

use tokio::net::TcpListener;
use tokio_util::sync::CancellationToken;
use zenoh::Session;

use super::DiagnoserOptions;
use super::view::View;
use crate::service::ServiceError;
use crate::service::http::{Board, Feed, serve};

/// The running HTTP side.
pub(super) struct Dashboard {
    feed: Feed,
    server: tokio::task::JoinHandle<()>,
    cancel: CancellationToken,
}

/// Bind `addr` (a warning when it is not loopback: the page and the metrics have no
/// authentication).
pub(super) async fn bind(addr: SocketAddr) -> Result<TcpListener, ServiceError> {
    if !addr.ip().is_loopback() {
        tracing::warn!(%addr, "the dashboard listens beyond this machine: anyone who reaches it sees every plant (no authentication, no TLS)");
    }
    TcpListener::bind(addr)
        .await
        .map_err(|e| ServiceError::Config(format!("cannot listen on http://{addr}: {e}")))
}

/// Start the board's feed and the server; `cancel` stops the server.
pub(super) async fn start(
    session: &Session,
    opts: &DiagnoserOptions,
    listener: TcpListener,
    view: View,
    cancel: CancellationToken,
) -> Result<Dashboard, ServiceError> {
    let board = Arc::new(Board::new(&opts.prefix, opts.max_plants));
    // In a fleet the page shows every member's plants, each with the member serving it.
    let feed = board
        .feed(session, opts.idle_timeout, opts.share_plants)
        .await?;
    if let Ok(addr) = listener.local_addr() {
        tracing::info!(%addr, "dashboard on http://{addr}/ (metrics on /metrics)");
    }
    let operators = opts.http_operators.clone();
    let server = tokio::spawn(serve(
        listener,
        board,
        Arc::new(view),
        operators,
        cancel.clone(),
    ));
    Ok(Dashboard {
        feed,
        server,
        cancel,
    })
}

impl Dashboard {
    /// Stop serving (open event streams end), wait for the server, end the feed.
    pub(super) async fn stop(self) {
        self.cancel.cancel();
        if self.server.await.is_err() {
            tracing::error!("the http server task panicked");
        }
        let feed = self.feed;
        // Joins the board's thread, which ends once the subscriptions are undeclared.
        if tokio::task::spawn_blocking(move || feed.stop())
            .await
            .is_err()
        {
            tracing::error!("the dashboard feed did not stop cleanly");
        }
    }
}
