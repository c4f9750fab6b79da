//! The zenoh flags shared by every networked subcommand: the zenoh config file first,
//! then these overrides.

use std::path::PathBuf;

use clap::{Args, ValueEnum};

use markov_fdi::service::keys::Prefix;
use markov_fdi::service::session::SessionOptions;

/// zenoh session flags.
#[derive(Debug, Clone, Args)]
pub struct ZenohArgs {
    /// zenoh config file (JSON5; see config/zenoh-peer.json5). Named --zenoh-config
    /// because --config is the markov-fdi TOML file.
    #[arg(long = "zenoh-config", global = false)]
    zenoh_config: Option<PathBuf>,
    /// zenoh mode.
    #[arg(long, value_enum)]
    mode: Option<Mode>,
    /// Endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable).
    #[arg(long)]
    connect: Vec<String>,
    /// Endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable).
    #[arg(long)]
    listen: Vec<String>,
    /// Key prefix of all topics: chunks separated by `/`, none empty, without
    /// `* $ ? # @` or spaces.
    #[arg(long, default_value = "fdi", value_parser = super::args::prefix)]
    pub prefix: Prefix,
}

/// The zenoh session modes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Mode {
    /// A peer (the default without --zenoh-config): talks to other peers directly.
    Peer,
    /// A client: reaches the others through a router (--connect).
    Client,
    /// A router.
    Router,
}

impl Mode {
    /// The name zenoh's configuration uses.
    fn as_str(self) -> &'static str {
        match self {
            Mode::Peer => "peer",
            Mode::Client => "client",
            Mode::Router => "router",
        }
    }
}

impl ZenohArgs {
    /// The session options these flags describe.
    pub fn session_options(&self) -> SessionOptions {
        SessionOptions {
            config_file: self.zenoh_config.clone(),
            mode: self.mode.map(|m| m.as_str().to_string()),
            connect: self.connect.clone(),
            listen: self.listen.clone(),
        }
    }
}
