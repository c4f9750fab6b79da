//! The runtime of a networked command and its stop: a multi-threaded tokio runtime
//! (zenoh needs one) and a cancellation on SIGINT or SIGTERM, which every service loop
//! takes as its shutdown trigger.

use tokio_util::sync::CancellationToken;

/// A multi-threaded runtime with two workers (zenoh's tasks; the numeric work runs on
/// the diagnoser's own threads).
///
/// # Errors
/// The OS error when the threads cannot be started.
pub fn runtime() -> std::io::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
}

/// Resolves on SIGINT or SIGTERM.
pub async fn signal() {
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

/// Cancel `token` on SIGINT or SIGTERM (from a task on the current runtime); abort the
/// returned handle to stop listening.
pub fn cancel_on_signal(token: &CancellationToken) -> tokio::task::JoinHandle<()> {
    let token = token.clone();
    tokio::spawn(async move {
        signal().await;
        tracing::info!("shutting down");
        token.cancel();
    })
}
