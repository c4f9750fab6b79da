//! The HTTP/1 server: accept, route, answer. Four paths: `/` (the page), `/events`
//! (server-sent events), `/metrics` and `/alarms` (GET: the alarm list; POST: an
//! operator's alarm command, see [`alarm_command`]); any other path is 404, any method
//! but GET and HEAD (and POST on `/alarms`) 405. Each connection runs in its own task (a panic there would end that
//! connection only); connections, event streams and the time to send a header are
//! bounded, and everything stops when the cancellation token fires.

use std::convert::Infallible;
use std::sync::Arc;

use bytes::Bytes;
use http_body_util::combinators::BoxBody;
use http_body_util::{BodyExt, Channel, Full};
use hyper::body::Incoming;
use hyper::header::{ALLOW, CACHE_CONTROL, CONTENT_TYPE, HeaderValue};
use hyper::server::conn::http1;
use hyper::service::service_fn;
use hyper::{Method, Request, Response, StatusCode};
use hyper_util::rt::{TokioIo, TokioTimer};
use tokio::net::TcpListener;
use tokio::sync::Semaphore;
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

use super::limits::{DRAIN, HEADER_TIMEOUT, MAX_CONNECTIONS, MAX_EVENT_STREAMS};
use super::sse::{self, Ask};
use super::{Board, Operators, Source, metrics};
use crate::message::AlarmCommand;

/// The page: HTML with its CSS and JS inline (no request leaves for elsewhere).
const PAGE: &str = include_str!("page.html");

type Body = BoxBody<Bytes, Infallible>;

struct Ctx {
    board: Arc<Board>,
    source: Arc<dyn Source>,
    operators: Option<Arc<Operators>>,
    streams: Arc<Semaphore>,
    cancel: CancellationToken,
    tracker: TaskTracker,
}

/// Serve the dashboard on `listener` until `cancel` fires, then close the connections
/// (waiting for them at most a couple of seconds) and return.
pub async fn serve(
    listener: TcpListener,
    board: Arc<Board>,
    source: Arc<dyn Source>,
    operators: Option<Arc<Operators>>,
    cancel: CancellationToken,
) {
    let tracker = TaskTracker::new();
    let ctx = Arc::new(Ctx {
        board,
        source,
        operators,
        streams: Arc::new(Semaphore::new(MAX_EVENT_STREAMS)),
        cancel: cancel.clone(),
        tracker: tracker.clone(),
    });
    let connections = Arc::new(Semaphore::new(MAX_CONNECTIONS));
    loop {
        let accepted = tokio::select! {
            _ = cancel.cancelled() => break,
            a = listener.accept() => a,
        };
        let (stream, peer) = match accepted {
            Ok(a) => a,
            Err(e) => {
                // Out of file descriptors and the like: wait a little, go on.
                tracing::warn!(error = %e, "http accept failed");
                tokio::select! {
                    _ = cancel.cancelled() => break,
                    _ = tokio::time::sleep(std::time::Duration::from_millis(50)) => continue,
                }
            }
        };
        let Ok(permit) = connections.clone().try_acquire_owned() else {
            tracing::debug!(%peer, "too many http connections: closed");
            continue;
        };
        let ctx = ctx.clone();
        let cancel = cancel.clone();
        tracker.spawn(async move {
            let _permit = permit;
            let service = service_fn(move |req| {
                let ctx = ctx.clone();
                async move { Ok::<_, Infallible>(route(&ctx, req).await) }
            });
            let mut builder = http1::Builder::new();
            builder
                .timer(TokioTimer::new())
                .header_read_timeout(HEADER_TIMEOUT)
                .max_buf_size(64 * 1024);
            let conn = builder.serve_connection(TokioIo::new(stream), service);
            tokio::pin!(conn);
            let result = tokio::select! {
                r = conn.as_mut() => r,
                _ = cancel.cancelled() => {
                    conn.as_mut().graceful_shutdown();
                    conn.as_mut().await
                }
            };
            if let Err(e) = result {
                tracing::debug!(%peer, error = %e, "http connection ended");
            }
        });
    }
    drop(listener);
    tracker.close();
    if tokio::time::timeout(DRAIN, tracker.wait()).await.is_err() {
        tracing::warn!("http connections still open at shutdown: left to close");
    }
}

fn full(status: StatusCode, content_type: &'static str, body: impl Into<Bytes>) -> Response<Body> {
    let mut r = Response::new(Full::new(body.into()).boxed());
    *r.status_mut() = status;
    r.headers_mut()
        .insert(CONTENT_TYPE, HeaderValue::from_static(content_type));
    r.headers_mut()
        .insert(CACHE_CONTROL, HeaderValue::from_static("no-store"));
    r
}

fn text(status: StatusCode, body: &'static str) -> Response<Body> {
    full(status, "text/plain; charset=utf-8", body)
}

fn json(status: StatusCode, value: &impl serde::Serialize) -> Response<Body> {
    match serde_json::to_vec(value) {
        Ok(body) => full(status, "application/json", body),
        Err(_) => text(StatusCode::INTERNAL_SERVER_ERROR, "cannot encode\n"),
    }
}

fn refused(status: StatusCode, reason: impl Into<String>) -> Response<Body> {
    json(status, &crate::message::ErrorReply::new(reason))
}

async fn route(ctx: &Ctx, req: Request<Incoming>) -> Response<Body> {
    if req.uri().path() == "/alarms" && req.method() == Method::POST {
        return alarm_command(ctx, req).await;
    }
    if req.method() != Method::GET && req.method() != Method::HEAD {
        let mut r = text(StatusCode::METHOD_NOT_ALLOWED, "only GET and HEAD\n");
        r.headers_mut()
            .insert(ALLOW, HeaderValue::from_static("GET, HEAD"));
        return r;
    }
    match req.uri().path() {
        "/" | "/index.html" => full(StatusCode::OK, "text/html; charset=utf-8", PAGE),
        "/metrics" => full(
            StatusCode::OK,
            metrics::CONTENT_TYPE,
            metrics::render(ctx.source.as_ref(), &ctx.board),
        ),
        "/events" => events(ctx, Ask::from_query(req.uri().query())),
        "/alarms" => {
            let mut list = ctx.source.alarms();
            list.commands = ctx.operators.is_some();
            json(StatusCode::OK, &list)
        }
        _ => text(
            StatusCode::NOT_FOUND,
            "not found: try / , /events, /metrics or /alarms\n",
        ),
    }
}

fn events(ctx: &Ctx, ask: Ask) -> Response<Body> {
    let Ok(permit) = ctx.streams.clone().try_acquire_owned() else {
        return text(StatusCode::SERVICE_UNAVAILABLE, "too many event streams\n");
    };
    let (tx, body) = Channel::<Bytes, Infallible>::new(4);
    let (board, source, cancel) = (ctx.board.clone(), ctx.source.clone(), ctx.cancel.clone());
    ctx.tracker.spawn(async move {
        let _permit = permit;
        sse::run(tx, board, source, ask, cancel).await;
    });
    let mut r = Response::new(body.boxed());
    let h = r.headers_mut();
    h.insert(CONTENT_TYPE, HeaderValue::from_static("text/event-stream"));
    h.insert(CACHE_CONTROL, HeaderValue::from_static("no-store"));
    r
}

/// `POST /alarms`: an operator's alarm command, `{"plant": …, "action": …, "id": …,
/// "for_s": …, "note": …}` (the fields of [`AlarmCommand`] and the plant), sent to the
/// diagnosers as that operator. Refused (nothing sent) when the HTTP side has no
/// operators (403, read-only), without valid Basic credentials (401), from another
/// origin or not as `application/json` (403: a page elsewhere cannot make a browser send
/// it), or with a body that is not a command (400); the diagnoser's refusal is 409.
async fn alarm_command(ctx: &Ctx, req: Request<Incoming>) -> Response<Body> {
    let Some(operators) = &ctx.operators else {
        return refused(
            StatusCode::FORBIDDEN,
            "read-only: this diagnoser was started without --http-operators",
        );
    };
    let headers = req.headers();
    let json_body = headers
        .get(CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.trim().starts_with("application/json"));
    if !json_body {
        return refused(
            StatusCode::FORBIDDEN,
            "an alarm command is application/json",
        );
    }
    if let Some(origin) = headers.get(hyper::header::ORIGIN) {
        let host = headers
            .get(hyper::header::HOST)
            .and_then(|h| h.to_str().ok());
        let same = origin
            .to_str()
            .ok()
            .and_then(|o| o.split_once("://").map(|(_, rest)| rest))
            .is_some_and(|o| Some(o) == host);
        if !same {
            return refused(
                StatusCode::FORBIDDEN,
                "an alarm command from another origin",
            );
        }
    }
    let Some(operator) = operators
        .check(
            headers
                .get(hyper::header::AUTHORIZATION)
                .map(HeaderValue::as_bytes),
        )
        .map(str::to_string)
    else {
        // No challenge header: the page sends the credentials itself, and a browser
        // that kept them from a prompt would send them for any page.
        return refused(
            StatusCode::UNAUTHORIZED,
            "give an operator's user and password",
        );
    };
    let body = match http_body_util::Limited::new(req.into_body(), AlarmCommand::MAX_BYTES)
        .collect()
        .await
    {
        Ok(b) => b.to_bytes(),
        Err(_) => {
            return refused(
                StatusCode::PAYLOAD_TOO_LARGE,
                format!(
                    "an alarm command has at most {} bytes",
                    AlarmCommand::MAX_BYTES
                ),
            );
        }
    };
    let (plant, command) = match parse_command(&body) {
        Ok(p) => p,
        Err(reason) => return refused(StatusCode::BAD_REQUEST, reason),
    };
    match ctx.source.alarm_command(plant, operator, command).await {
        Ok(reply) => json(StatusCode::OK, &reply),
        Err(reason) => refused(StatusCode::CONFLICT, reason),
    }
}

/// The plant and the command of a `POST /alarms` body.
fn parse_command(body: &[u8]) -> Result<(String, AlarmCommand), String> {
    let mut v: serde_json::Value =
        serde_json::from_slice(body).map_err(|e| format!("alarm command: {e}"))?;
    let plant = match v.as_object_mut().and_then(|o| o.remove("plant")) {
        Some(serde_json::Value::String(p)) => p,
        _ => return Err("alarm command: give \"plant\" (a string)".into()),
    };
    let command = serde_json::from_value(v).map_err(|e| format!("alarm command: {e}"))?;
    Ok((plant, command))
}
