//! The zenoh flags shared by every networked subcommand: the zenoh config file first,
//! then these overrides.

use std::path::PathBuf;

use clap::Args;

use markov_fdi::service::session::SessionOptions;

/// zenoh session flags.
#[derive(Debug, Clone, Args)]
pub struct ZenohArgs {
    /// zenoh config file (JSON5; see config/zenoh-peer.json5). Named --zenoh-config
    /// because --config is the markov-fdi TOML file.
    #[arg(long = "zenoh-config", global = false)]
    zenoh_config: Option<PathBuf>,
    /// zenoh mode: peer, client or router.
    #[arg(long)]
    mode: Option<String>,
    /// Endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable).
    #[arg(long)]
    connect: Vec<String>,
    /// Endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable).
    #[arg(long)]
    listen: Vec<String>,
    /// Key prefix of all topics.
    #[arg(long, default_value = "fdi")]
    pub prefix: String,
}

impl ZenohArgs {
    /// The session options these flags describe.
    pub fn session_options(&self) -> SessionOptions {
        SessionOptions {
            config_file: self.zenoh_config.clone(),
            mode: self.mode.clone(),
            connect: self.connect.clone(),
            listen: self.listen.clone(),
        }
    }
}
