//! `markov-fdi commission`: a configuration from a recorded file of healthy data (the
//! steps are in [`markov_fdi::commission`]). The config goes to `--out`, the report
//! (orders tried, fit, noise, window trade-off, directions) to stderr, and one JSON
//! summary line to stdout.

use std::io::Write;
use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::Args;
use serde_json::json;

use markov_fdi::commission::{CommissionSettings, WindowChoice, commission};
use markov_fdi::data::IoData;
use markov_fdi::training::calibrate::{RECORD_SPANS, record_calibration_samples};
use markov_fdi::window::Samples;

/// Arguments of `commission`.
#[derive(Debug, Args)]
pub struct CommissionArgs {
    /// Healthy data file: inputs, then outputs (or --columns).
    #[arg(long)]
    data: PathBuf,
    /// Number of inputs m.
    #[arg(long)]
    inputs: usize,
    /// Number of outputs l.
    #[arg(long)]
    outputs: usize,
    /// 0-based columns to use, inputs first then outputs, e.g. `1,2`.
    #[arg(long)]
    columns: Option<String>,
    /// Data rows to skip at the start.
    #[arg(long, default_value_t = 0)]
    skip_rows: usize,
    /// Use only the first this many data rows (after --skip-rows).
    #[arg(long)]
    rows: Option<usize>,
    /// Model order n, or `auto` (the held-out fit chooses among 1..=--max-order).
    #[arg(long, default_value = "auto")]
    order: String,
    /// Largest order tried by `--order auto`.
    #[arg(long, default_value_t = 8)]
    max_order: usize,
    /// Block rows i (default: 2n, at least n + 2).
    #[arg(long)]
    block_rows: Option<usize>,
    /// Fraction of the data held out to choose the order and measure fit and noise.
    #[arg(long, default_value_t = 0.3)]
    holdout: f64,
    /// Range of every gain direction's delta: `LO,HI` (gain 1 + delta).
    #[arg(long, default_value = "-0.5,0.5", allow_hyphen_values = true)]
    delta_range: String,
    /// The gain change one window should resolve: picks the window length j.
    #[arg(long, default_value_t = 0.05)]
    target_delta: f64,
    /// Window columns j instead of the choice by --target-delta (one of the j the
    /// trade-off table lists).
    #[arg(long)]
    window_columns: Option<usize>,
    /// Sample rate, for delays in seconds.
    #[arg(long)]
    rate_hz: Option<f64>,
    /// Plant name in the config (topic keys).
    #[arg(long, default_value = "plant")]
    name: String,
    /// Where to write the configuration (TOML).
    #[arg(long)]
    out: PathBuf,
}

fn read(args: &CommissionArgs) -> anyhow::Result<IoData> {
    let data = super::read_data(
        &args.data,
        (args.inputs, args.outputs),
        args.columns.as_deref(),
        args.skip_rows,
    )?;
    Ok(match args.rows {
        Some(r) if r < data.len() => {
            let w = args.inputs + args.outputs;
            IoData::from_values(args.inputs, args.outputs, data.values()[..r * w].to_vec())
                .context("--rows")?
        }
        _ => data,
    })
}

/// Run `commission`.
pub fn run(args: &CommissionArgs) -> anyhow::Result<()> {
    let data = read(args)?;
    let mut s = CommissionSettings::new(args.inputs, args.outputs);
    s.order = match args.order.as_str() {
        "auto" => None,
        n => Some(
            n.parse()
                .ok()
                .filter(|&n: &usize| n > 0)
                .with_context(|| format!("--order '{n}': give a positive integer or auto"))?,
        ),
    };
    s.max_order = args.max_order;
    s.block_rows = args.block_rows;
    s.holdout = args.holdout;
    let range: Vec<f64> = args
        .delta_range
        .split(',')
        .map(|v| v.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .with_context(|| format!("--delta-range '{}': give LO,HI", args.delta_range))?;
    let [lo, hi] = range[..] else {
        bail!("--delta-range '{}': give LO,HI", args.delta_range);
    };
    s.delta_range = (lo, hi);
    if !(args.target_delta > 0.0 && args.target_delta.is_finite()) {
        bail!("--target-delta {} must be positive", args.target_delta);
    }
    s.target_delta = args.target_delta;
    s.columns = args.window_columns;
    if let Some(r) = args.rate_hz
        && !(r > 0.0 && r.is_finite())
    {
        bail!("--rate-hz {r} must be positive");
    }
    s.rate_hz = args.rate_hz;
    s.name = args.name.clone();
    let c = commission(&data, &s)
        .with_context(|| format!("cannot commission from {}", args.data.display()))?;
    let text = c.to_toml();
    let config = markov_fdi::config::Config::from_toml(&text)
        .context("the written config does not validate (a bug)")?;
    std::fs::write(&args.out, &text)
        .with_context(|| format!("cannot write {}", args.out.display()))?;
    let mut err = std::io::stderr().lock();
    writeln!(
        err,
        "{} samples: {} identify, {} validate; means removed: inputs {:?}, outputs {:?}",
        c.samples,
        c.identification_samples,
        c.samples - c.identification_samples,
        c.input_mean,
        c.output_mean
    )?;
    for o in &c.orders {
        writeln!(
            err,
            "  order {}: held-out VAF {} spectral radius {}",
            o.n,
            o.vaf_mean.map_or("failed".into(), |v| format!("{v:6.2} %")),
            o.spectral_radius.map_or("-".into(), |r| format!("{r:.4}"))
        )?;
    }
    writeln!(
        err,
        "order {} (i = {}): held-out VAF {:?} %, output noise std {:?}",
        c.model.n_states(),
        c.block_rows,
        c.vaf,
        c.noise_std
    )?;
    writeln!(
        err,
        "window trade-off (delay T samples against the smallest gain change one window resolves):"
    )?;
    for w in &c.windows {
        let secs = args
            .rate_hz
            .map(|r| format!(" = {:.2} s", w.window_samples as f64 / r))
            .unwrap_or_default();
        writeln!(
            err,
            "  j = {:4}  T = {:4}{secs}  residue RMS {:.3e}  resolvable delta {:.3} ({}){}",
            w.columns,
            w.window_samples,
            w.residue_rms,
            w.resolvable_delta,
            c.per_direction(w),
            if w.columns == c.columns {
                "  <- chosen"
            } else {
                ""
            }
        )?;
    }
    if !c.resolves_target {
        let why = match c.choice {
            WindowChoice::RecordCalibration => {
                "the chosen one resolves the least among those short enough for the record's own \
                 windows to calibrate the thresholds (a longer one would leave them to the \
                 simulated calibration)"
            }
            WindowChoice::Fixed => "the window is the one given (--window-columns)",
            _ => "the chosen one resolves the least",
        };
        writeln!(
            err,
            "warning: no window the record allows resolves a gain change of {}; {why}",
            s.target_delta
        )?;
    }
    for (name, r) in &c.dropped {
        writeln!(
            err,
            "fault {name} left out: the chosen window resolves only gain changes of {r:.3} along it, \
             beyond the delta range"
        )?;
    }
    let chosen = c.windows.iter().find(|w| w.columns == c.columns);
    for (f, iso) in c.faults.iter().zip(&c.isolation) {
        let d = c.proposed.iter().position(|n| *n == f.name);
        let resolves = chosen
            .zip(d)
            .map(|(w, d)| format!("; one window resolves {:.3}", w.resolvable[d]))
            .unwrap_or_default();
        let told = iso
            .as_ref()
            .map(|i| {
                if i.at.is_finite() {
                    format!(" and tells it from {} at {:.3}", i.told_from, i.at)
                } else {
                    format!(
                        " but never tells it from {} (they change h alike)",
                        i.told_from
                    )
                }
            })
            .unwrap_or_default();
        writeln!(
            err,
            "fault {}: {}, delta in [{lo}, {hi}]{resolves}{told}",
            f.name, f.meaning
        )?;
    }
    // What the chosen window costs here: the service identifies one window per sample,
    // and `train` identifies about this many windows (the SBT and isolation ones on the
    // batch path, dearer; the simulated sequential calibration only where the record is
    // too short for its own).
    // What `train --calibration-data` will do with this record (the same test as
    // calibrate_sequential_on_record's).
    let big_t = config.ident().window_len();
    let need = record_calibration_samples(big_t);
    let simulated_sequential = c.samples < need;
    if let Some(w) = chosen {
        let (t, d) = (config.training(), config.detection());
        let directions = config.faults().len();
        let windows = directions * (t.points + t.heldout_points)
            + d.calibration_windows * (big_t + 1)
            + if simulated_sequential {
                d.calibration_samples
            } else {
                0
            }
            + if directions > 1 {
                d.isolation_trials * d.isolation_deltas.len() * directions
            } else {
                0
            };
        writeln!(
            err,
            "cost here: one window identifies in {:.3} ms (tracked), so the diagnoser spends that \
             per sample per plant (at most {:.0} samples/s per core); `train` identifies about \
             {windows} windows, {}",
            w.seconds_per_window * 1e3,
            1.0 / w.seconds_per_window,
            match windows as f64 * w.seconds_per_window {
                s if s < 120.0 => format!("about {s:.0} s"),
                s => format!("about {:.0} min", s / 60.0),
            }
        )?;
    }
    let (calibration, why) = if !simulated_sequential {
        (
            "record",
            format!(
                "the record's {} samples give each half 2T + {RECORD_SPANS}T",
                c.samples
            ),
        )
    } else {
        (
            "simulated",
            format!(
                "the record's {} samples are fewer than the {need} its own windows need at T = {big_t} \
                 (each half 2T + {RECORD_SPANS}T)",
                c.samples
            ),
        )
    };
    writeln!(
        err,
        "thresholds: `markov-fdi train --config {} --calibration-data {}{}` calibrates the \
         sequential rule on the record's own windows where it is long enough, else on the model \
         simulated with this noise: here {calibration} ({why})",
        args.out.display(),
        args.data.display(),
        args.rows
            .map(|r| format!(" --skip-rows {} --rows {r}", args.skip_rows))
            .unwrap_or_default()
    )?;
    let summary = json!({
        "out": args.out,
        "samples": c.samples,
        "identification_samples": c.identification_samples,
        "n": c.model.n_states(),
        "block_rows": c.block_rows,
        "columns": c.columns,
        "window_choice": c.choice,
        "window_samples": config.ident().window_len(),
        "vaf_percent": c.vaf,
        "noise_std": c.noise_std,
        "input_mean": c.input_mean,
        "output_mean": c.output_mean,
        "orders": c.orders,
        "directions": c.proposed,
        "windows": c.windows,
        "faults": c.faults.iter().map(|f| &f.name).collect::<Vec<_>>(),
        "isolation": c.faults.iter().zip(&c.isolation).map(|(f, i)| json!({
            "name": f.name,
            "told_from": i.as_ref().map(|i| &i.told_from),
            "at": i.as_ref().map(|i| i.at),
        })).collect::<Vec<_>>(),
        "dropped_faults": c.dropped.iter().map(|(n, r)| json!({"name": n, "resolvable_delta": r})).collect::<Vec<_>>(),
        "calibration": calibration,
        "calibration_reason": why,
    });
    let mut out = std::io::stdout().lock();
    serde_json::to_writer(&mut out, &summary)?;
    writeln!(out)?;
    Ok(())
}
