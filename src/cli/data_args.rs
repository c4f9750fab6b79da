//! The data-file flags every subcommand that reads a recorded file shares (`identify`,
//! `commission`, `replay`, `plant --data`, `train --calibration-data`): one struct,
//! flattened, so the flags, their parsing and their messages are the same everywhere.
//! A subcommand tailors a flag's help (or, for `train`, its name) with
//! `#[command(mut_arg("data", …))]`; the values stay in this one type.

use std::path::PathBuf;

use clap::Args;

use super::args::at_least_one;

/// Where a data file's samples are: the file, and which of its columns and rows.
///
/// Flattened as `Option<DataArgs>` where the file is optional (`plant`, `train`): every
/// field is a plain argument (no nested flatten), so clap's group for the struct holds
/// them all, and the group requires the file, so `--columns` without it is refused as a
/// missing `--data`. Those subcommands also mark the file `required(false)`: clap's
/// derive keeps a required field of an optional flatten required
/// (clap-rs/clap#5092), which would ask for the file on every call.
#[derive(Debug, Clone, Args)]
#[group(requires = "data")]
pub struct DataArgs {
    /// Data file: whitespace- or comma-separated numbers, `#` comments, optional header;
    /// inputs, then outputs (or --columns).
    #[arg(long)]
    pub data: PathBuf,
    /// 0-based columns to use, inputs first then outputs, e.g. `1,2` or `1-4`.
    #[arg(long, value_parser = columns)]
    pub columns: Option<Columns>,
    /// Data rows to skip at the start (default 0).
    // No `default_value`: clap counts a default as the group being given, and
    // `Option<DataArgs>` would then always be `Some` (and ask for the file).
    #[arg(long)]
    pub skip_rows: Option<usize>,
    /// Use only the first this many data rows (after --skip-rows).
    #[arg(long, value_parser = at_least_one)]
    pub rows: Option<usize>,
}

impl DataArgs {
    /// Data rows to skip at the start (none unless `--skip-rows`).
    pub fn skip_rows(&self) -> usize {
        self.skip_rows.unwrap_or(0)
    }
}

/// The plant's size, for the subcommands that read a file without a config.
#[derive(Debug, Clone, Copy, Args)]
pub struct SizeArgs {
    /// Number of inputs m.
    #[arg(long)]
    pub inputs: usize,
    /// Number of outputs l.
    #[arg(long)]
    pub outputs: usize,
}

/// A column selection (0-based, inputs first then outputs), parsed by
/// [`markov_fdi::offline::data::parse_columns`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Columns(pub Vec<usize>);

/// `--columns`: `1,2`, `1-3` or `0,2-3,5`.
fn columns(s: &str) -> Result<Columns, String> {
    markov_fdi::offline::data::parse_columns(s)
        .map(Columns)
        .map_err(|e| e.to_string())
}
