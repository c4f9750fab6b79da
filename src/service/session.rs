//! Opening zenoh sessions: the config file first, then command-line overrides, and
//! loopback-only defaults (no multicast or gossip scouting, listen on 127.0.0.1 only);
//! and a log filter that keeps zenoh from writing a session's credentials.

use std::path::Path;

use super::ServiceError;

/// Where a session's settings come from (the shared zenoh flags of every subcommand).
#[derive(Debug, Clone, Default)]
pub struct SessionOptions {
    /// A zenoh JSON5 config file.
    pub config_file: Option<std::path::PathBuf>,
    /// "peer", "client" or "router".
    pub mode: Option<String>,
    /// Endpoints to connect to, e.g. `tcp/127.0.0.1:7447`.
    pub connect: Vec<String>,
    /// Endpoints to listen on.
    pub listen: Vec<String>,
}

fn json_list(items: &[String]) -> String {
    // A list of strings always serialises; the fallback is unreachable.
    serde_json::to_string(items).unwrap_or_else(|_| "[]".into())
}

/// Build a zenoh config: defaults (peer, no multicast or gossip scouting, scouting
/// delay 0, listening on `tcp/127.0.0.1:0`), then the file, then the overrides. The
/// defaults never bind or probe anything but loopback; a file or flag may point
/// elsewhere on purpose.
///
/// # Errors
/// [`ServiceError::Config`]: an unreadable or invalid file, an unknown mode, or an
/// endpoint zenoh refuses.
pub fn zenoh_config(opts: &SessionOptions) -> Result<zenoh::Config, ServiceError> {
    let mut config = match &opts.config_file {
        Some(path) => load_file(path)?,
        None => {
            let mut c = zenoh::Config::default();
            set(&mut c, "mode", "\"peer\"")?;
            set(&mut c, "listen/endpoints", "[\"tcp/127.0.0.1:0\"]")?;
            c
        }
    };
    // Never multicast or gossip unless a file asks for it explicitly.
    if opts.config_file.is_none() {
        set(&mut config, "scouting/multicast/enabled", "false")?;
        set(&mut config, "scouting/gossip/enabled", "false")?;
        set(&mut config, "scouting/delay", "0")?;
        // A lost router or peer is tried again after 0.1 s, then at most every second
        // (zenoh's defaults: 1 s, then up to 4 s), so that a router restart costs about
        // a second of samples rather than up to four.
        set(
            &mut config,
            "connect/retry",
            "{period_init_ms: 100, period_max_ms: 1000, period_increase_factor: 2}",
        )?;
    }
    if let Some(mode) = &opts.mode {
        if !matches!(mode.as_str(), "peer" | "client" | "router") {
            return Err(ServiceError::Config(format!(
                "--mode {mode}: expected peer, client or router"
            )));
        }
        set(&mut config, "mode", &format!("\"{mode}\""))?;
    }
    if !opts.connect.is_empty() {
        set(&mut config, "connect/endpoints", &json_list(&opts.connect))?;
    }
    if !opts.listen.is_empty() {
        set(&mut config, "listen/endpoints", &json_list(&opts.listen))?;
    } else if opts.mode.as_deref() == Some("client") && opts.config_file.is_none() {
        // A client does not listen.
        set(&mut config, "listen/endpoints", "[]")?;
    }
    Ok(config)
}

fn load_file(path: &Path) -> Result<zenoh::Config, ServiceError> {
    zenoh::Config::from_file(path)
        .map_err(|e| ServiceError::Config(format!("invalid zenoh config {}: {e}", path.display())))
}

fn set(config: &mut zenoh::Config, key: &str, value: &str) -> Result<(), ServiceError> {
    config
        .insert_json5(key, value)
        .map_err(|e| ServiceError::Config(format!("zenoh config {key} = {value}: {e}")))
}

/// Open a session.
///
/// # Errors
/// As [`zenoh_config`], or [`ServiceError::Zenoh`] when zenoh fails to open (e.g.
/// nothing listens at `connect`).
pub async fn open(opts: &SessionOptions) -> Result<zenoh::Session, ServiceError> {
    let config = zenoh_config(opts)?;
    zenoh::open(config)
        .await
        .map_err(super::zenoh_err("cannot open the zenoh session"))
}

/// zenoh's module that logs, at `debug`, the whole config of every session it opens —
/// a usrpwd password in plain text with it (zenoh 1.10: `Config: {:?}` in
/// `Session::new`).
pub const CONFIG_LOGGING_TARGET: &str = "zenoh::api::session";

/// `filter` with [`CONFIG_LOGGING_TARGET`] held at `info`, whatever `RUST_LOG` asks, so
/// that a debug log never holds a password from the zenoh config. (Nothing in this crate
/// logs a config.) The binary installs its subscriber through it.
pub fn hide_secrets(filter: tracing_subscriber::EnvFilter) -> tracing_subscriber::EnvFilter {
    match format!("{CONFIG_LOGGING_TARGET}=info").parse() {
        Ok(directive) => filter.add_directive(directive),
        // A constant, valid directive: unreachable.
        Err(_) => filter,
    }
}
