//! `ack`, `shelve`, `unshelve`: an operator's alarm commands, sent to the diagnosers
//! through `<prefix>/<plant>/control/alarm/<operator>` (the privileged control plane:
//! under the router of `config/security/`, only the operator role may send them, each
//! operator user under its own name).

use std::time::Duration;

use anyhow::bail;
use clap::Args;

use markov_fdi::message::{AlarmAction, AlarmCommand};
use markov_fdi::service::client::{Client, QueryError};
use markov_fdi::service::keys::Name;
use markov_fdi::service::session;

use super::args;
use super::net::runtime;
use super::zargs::ZenohArgs;

/// What every alarm command takes.
#[derive(Debug, Args)]
pub struct Common {
    /// Plant name.
    #[arg(long, value_parser = args::name)]
    plant: Name,
    /// The operator's name, recorded with the action (under the secured router, it must
    /// be the zenoh user's own name: the router refuses any other).
    #[arg(long = "as", value_parser = args::name, default_value = "operator")]
    operator: Name,
    /// Why (kept in the journal).
    #[arg(long)]
    note: Option<String>,
    /// How long to wait for the diagnoser's answer.
    #[arg(long, default_value_t = 5000)]
    timeout_ms: u64,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

/// Arguments of `ack`.
#[derive(Debug, Args)]
pub struct AckArgs {
    /// The alarm's id (the sample of its raise); without it, every unacknowledged alarm
    /// of the plant.
    #[arg(long)]
    id: Option<u64>,
    #[command(flatten)]
    common: Common,
}

/// Arguments of `shelve`.
#[derive(Debug, Args)]
pub struct ShelveArgs {
    /// For how long (`30m`, `2h`, `1d`): the shelve then runs out by itself.
    #[arg(long = "for", value_parser = args::span, required_unless_present = "out_of_service")]
    for_: Option<Duration>,
    /// Take the plant out of service instead (no expiry: until `unshelve`).
    #[arg(long, conflicts_with = "for_")]
    out_of_service: bool,
    #[command(flatten)]
    common: Common,
}

/// Arguments of `unshelve`.
#[derive(Debug, Args)]
pub struct UnshelveArgs {
    #[command(flatten)]
    common: Common,
}

/// Run `ack`.
pub fn ack(a: &AckArgs) -> anyhow::Result<()> {
    let mut c = AlarmCommand::new(AlarmAction::Ack);
    c.id = a.id;
    send(&a.common, c)
}

/// Run `shelve`.
pub fn shelve(a: &ShelveArgs) -> anyhow::Result<()> {
    let mut c = match a.out_of_service {
        true => AlarmCommand::new(AlarmAction::OutOfService),
        false => AlarmCommand::new(AlarmAction::Shelve),
    };
    c.for_s = a.for_.map(|d| d.as_secs());
    send(&a.common, c)
}

/// Run `unshelve`.
pub fn unshelve(a: &UnshelveArgs) -> anyhow::Result<()> {
    send(&a.common, AlarmCommand::new(AlarmAction::Unshelve))
}

/// Send `command` and print the answer (exit 0) or the reason (exit 1).
fn send(common: &Common, mut command: AlarmCommand) -> anyhow::Result<()> {
    command.note.clone_from(&common.note);
    let timeout = Duration::from_millis(common.timeout_ms);
    runtime()?.block_on(async {
        let session = session::open(&common.zenoh.session_options()).await?;
        let client = Client::new(session.clone(), &common.zenoh.prefix)?;
        let answer = client
            .alarm_command(&common.plant, &common.operator, &command, timeout)
            .await;
        let _ = session.close().await;
        match answer {
            Ok(reply) => {
                println!("{}", serde_json::to_string(&reply)?);
                Ok(())
            }
            Err(QueryError::Refused { reason, .. }) => bail!("refused: {reason}"),
            Err(QueryError::NoAnswer { key, timeout_ms }) => bail!(
                "no diagnoser answered on {key} within {timeout_ms} ms (none serves the plant, or the router's access control refused the command)"
            ),
            Err(e) => Err(e.into()),
        }
    })
}
