//! The service layer: the only part of the crate that knows zenoh and tokio. It is thin:
//! decode a message, hand it to the numeric core, encode the result.
//!
//! - [`client`]: the library API of a user: fault commands, estimate and alarm
//!   subscriptions, status queries, parsed into [`crate::message`] types.
//! - [`shutdown`]: the runtime of a networked command and its stop on SIGINT/SIGTERM.
//! - [`session`]: zenoh sessions from a config file plus overrides, loopback by default.
//! - [`keys`]: the key space under a prefix (default `fdi`).
//! - [`wire`]: decoding io payloads (one sample in JSON, batches in JSON or binary)
//!   into reused buffers, and encoding the batches.
//! - [`stats`]: per-plant counters in atomics, process CPU and memory;
//!   [`ident_time`]: the histogram of identification times, in atomics per worker.
//! - [`http`]: the live dashboard and `/metrics` of `diagnose --http` (hyper, HTTP/1).
//! - [`loadgen`]: the load generator behind `markov-fdi bench` (latency percentiles by
//!   hdrhistogram).
//! - [`plant`]: simulated (or recorded) plants publishing samples, taking fault commands.
//! - [`diagnoser`]: the diagnosis service: one [`crate::estimator::pipeline::Estimator`]
//!   per plant on worker threads fed by bounded channels, publishing estimates and alarms.

pub mod alarm_book;
pub mod client;
pub mod diagnoser;
pub mod http;
pub mod ident_time;
pub mod journal;
pub mod keys;
pub mod loadgen;
pub mod plant;
pub mod session;
pub mod shutdown;
pub mod stats;
pub mod wire;

/// Why a service cannot start or go on.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// A zenoh configuration problem.
    #[error("{0}")]
    Config(String),
    /// A zenoh operation failed.
    #[error("{context}: {message}")]
    Zenoh {
        /// What was being done.
        context: String,
        /// zenoh's error.
        message: String,
    },
    /// The estimator cannot be built for this config and model.
    #[error(transparent)]
    Estimator(#[from] crate::estimator::pipeline::EstimatorError),
    /// The simulated plant cannot be built.
    #[error(transparent)]
    Plant(#[from] crate::numeric::sim::PlantError),
    /// The recorded plant cannot be built.
    #[error(transparent)]
    Recorded(#[from] crate::offline::recorded::RecordedError),
    /// A key or name that cannot be used.
    #[error("{0}")]
    Name(String),
    /// A message could not be encoded (a map key that is not a string, or a value
    /// serde_json refuses; none of the message types has either).
    #[error("cannot encode the {what}: {source}")]
    Encode {
        /// Which message.
        what: &'static str,
        /// serde_json's error.
        source: serde_json::Error,
    },
}

/// `value` as JSON.
///
/// # Errors
/// [`ServiceError::Encode`] naming `what`.
pub(crate) fn encode<T: serde::Serialize>(
    what: &'static str,
    value: &T,
) -> Result<Vec<u8>, ServiceError> {
    serde_json::to_vec(value).map_err(|source| ServiceError::Encode { what, source })
}

/// `value` as JSON into `buf` (cleared first; its capacity is kept for the next one).
///
/// # Errors
/// [`ServiceError::Encode`] naming `what`.
pub(crate) fn encode_into<T: serde::Serialize>(
    buf: &mut Vec<u8>,
    what: &'static str,
    value: &T,
) -> Result<(), ServiceError> {
    buf.clear();
    serde_json::to_writer(&mut *buf, value).map_err(|source| ServiceError::Encode { what, source })
}

/// Map a zenoh error into [`ServiceError::Zenoh`] with context.
pub fn zenoh_err(context: &str) -> impl FnOnce(zenoh::Error) -> ServiceError + '_ {
    move |e| ServiceError::Zenoh {
        context: context.to_string(),
        message: e.to_string(),
    }
}

/// A JSON publisher with congestion control `Block` (lossless) on `key`; `.await` it
/// on a runtime or `.wait()` it on a plain thread.
pub(crate) fn json_publisher<'a>(
    session: &'a zenoh::Session,
    key: String,
) -> zenoh::pubsub::PublisherBuilder<'a, 'static> {
    session
        .declare_publisher(key)
        .encoding(zenoh::bytes::Encoding::APPLICATION_JSON)
        .congestion_control(zenoh::qos::CongestionControl::Block)
}

/// Reply to a query with JSON on `key`.
pub(crate) async fn reply_json<T: serde::Serialize>(
    query: &zenoh::query::Query,
    key: &str,
    value: &T,
) {
    let body = match encode("reply", value) {
        Ok(body) => body,
        Err(e) => {
            tracing::error!(error = %e, "cannot encode a reply: answering with the error");
            return reply_error(query, e.to_string()).await;
        }
    };
    if let Err(e) = query
        .reply(key.to_string(), body)
        .encoding(zenoh::bytes::Encoding::APPLICATION_JSON)
        .await
    {
        tracing::warn!(error = %e, "reply failed");
    }
}

/// Refuse a query with `reply_err` and an [`crate::message::ErrorReply`].
pub(crate) async fn reply_error(query: &zenoh::query::Query, message: String) {
    // An ErrorReply is a bool and a string: serde_json cannot fail on it.
    let body = match encode("error reply", &crate::message::ErrorReply::new(message)) {
        Ok(body) => body,
        Err(e) => {
            tracing::error!(error = %e, "cannot encode an error reply");
            return;
        }
    };
    if let Err(e) = query
        .reply_err(body)
        .encoding(zenoh::bytes::Encoding::APPLICATION_JSON)
        .await
    {
        tracing::warn!(error = %e, "reply_err failed");
    }
}
