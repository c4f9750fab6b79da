//! `markov-fdi commission`: a configuration from a recorded file of healthy data (the
//! steps are in [`markov_fdi::offline::commission`]). The config goes to `--out`, the report
//! (orders tried, fit, noise, window trade-off, directions) to stderr, and one JSON
//! summary line to stdout.

use std::io::Write;
use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use serde_json::json;

use markov_fdi::Order;
use markov_fdi::config::{ACCUMULATION_WINDOWS, Config};
use markov_fdi::offline::commission::{
    CommissionSettings, Commissioning, WindowChoice, commission,
};
use markov_fdi::offline::training::calibrate::{
    RECORD_SPANS, accumulated_streams_at_least, checked_windows, record_calibration_samples,
    simulated_samples,
};

use super::args::{at_least_one, interval, open_fraction, positive_f64};
use super::data_args::{DataArgs, SizeArgs};
use super::identify::MethodArg;

/// Arguments of `commission`.
#[derive(Debug, Args)]
#[command(mut_arg("data", |a| a.help("Healthy data file: inputs, then outputs (or --columns)")))]
pub struct CommissionArgs {
    #[command(flatten)]
    data: DataArgs,
    #[command(flatten)]
    size: SizeArgs,
    /// Model order n, or `auto` (the held-out fit chooses among 1..=--max-order;
    /// `auto:MAX` among 1..=MAX).
    #[arg(long, default_value = "auto")]
    order: Order,
    /// Largest order tried by `--order auto`.
    #[arg(long, default_value_t = 8, value_parser = at_least_one)]
    max_order: usize,
    /// Block rows i (default: 2n, at least n + 2).
    #[arg(long, value_parser = at_least_one)]
    block_rows: Option<usize>,
    /// Fraction of the data held out to choose the order and measure fit and noise.
    #[arg(long, default_value_t = 0.3, value_parser = open_fraction)]
    holdout: f64,
    /// Range of every gain direction's delta: `LO,HI` (gain 1 + delta).
    #[arg(long, default_value = "-0.5,0.5", allow_hyphen_values = true, value_parser = interval)]
    delta_range: (f64, f64),
    /// The gain change one window should resolve: picks the window length j.
    #[arg(long, default_value_t = 0.05, value_parser = positive_f64)]
    target_delta: f64,
    /// Window columns j instead of the choice by --target-delta (one of the j the
    /// trade-off table lists).
    #[arg(long, value_parser = at_least_one)]
    window_columns: Option<usize>,
    /// Sample rate, for delays in seconds.
    #[arg(long, value_parser = positive_f64)]
    rate_hz: Option<f64>,
    /// Plant name in the config (topic keys).
    #[arg(long, default_value = "plant")]
    name: String,
    /// The subspace algorithm of the nominal model, the candidate windows and the config:
    /// the paper's intersection, or PO-MOESP (consistent under output noise; needs
    /// j ≥ 2(m + l)i).
    #[arg(long, value_enum, default_value = "intersection")]
    method: MethodArg,
    /// Where to write the configuration (TOML).
    #[arg(long)]
    out: PathBuf,
}

impl CommissionArgs {
    /// The library's settings: every value was checked when clap parsed it.
    fn settings(&self) -> CommissionSettings {
        let mut s = CommissionSettings::new(self.size.inputs, self.size.outputs);
        (s.order, s.max_order) = match self.order {
            Order::Fixed(n) => (Some(n), self.max_order),
            // `auto` (no maximum given: usize::MAX, Order's own convention) uses
            // --max-order; `auto:MAX` its MAX.
            Order::Auto { max: usize::MAX } => (None, self.max_order),
            Order::Auto { max } => (None, max),
        };
        s.block_rows = self.block_rows;
        s.holdout = self.holdout;
        s.delta_range = self.delta_range;
        s.target_delta = self.target_delta;
        s.columns = self.window_columns;
        s.rate_hz = self.rate_hz;
        s.name = self.name.clone();
        s.method = self.method.method();
        s
    }
}

/// Run `commission`: write the config, the report on stderr, the summary on stdout.
pub fn run(args: &CommissionArgs) -> anyhow::Result<()> {
    let data = super::read_data(&args.data, (args.size.inputs, args.size.outputs))?;
    let c = commission(&data, &args.settings())
        .with_context(|| format!("cannot commission from {}", args.data.data.display()))?;
    let text = c.to_toml();
    let config =
        Config::from_toml(&text).context("the written config does not validate (a bug)")?;
    std::fs::write(&args.out, &text)
        .with_context(|| format!("cannot write {}", args.out.display()))?;
    let mut err = std::io::stderr().lock();
    report_fit(&mut err, &c)?;
    report_windows(&mut err, &c, args.rate_hz)?;
    report_faults(&mut err, &c)?;
    report_cost(&mut err, &c, &config)?;
    let calibration = Calibration::of(&c, &config);
    writeln!(
        err,
        "thresholds: `markov-fdi train --config {} --calibration-data {}{}` calibrates the \
         sequential rule on the record's own windows where it is long enough, else on the model \
         simulated with this noise: here {} ({})",
        args.out.display(),
        args.data.data.display(),
        args.data.rows.map_or(String::new(), |r| format!(
            " --skip-rows {} --rows {r}",
            args.data.skip_rows()
        )),
        calibration.source,
        calibration.why
    )?;
    let summary = summary(&c, &config, &calibration, &args.out);
    let mut out = std::io::stdout().lock();
    serde_json::to_writer(&mut out, &summary)?;
    writeln!(out)?;
    Ok(())
}

/// The record, the orders tried (each failed one with its reason) and the nominal fit.
fn report_fit(err: &mut impl Write, c: &Commissioning) -> std::io::Result<()> {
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
        let fit = match (&o.vaf_mean, &o.failed) {
            (Some(v), _) => format!("{v:6.2} %"),
            (None, Some(e)) => format!("failed ({e})"),
            (None, None) => "failed".into(),
        };
        writeln!(
            err,
            "  order {}: held-out VAF {fit} spectral radius {}",
            o.n,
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
    )
}

/// The window trade-off, and a warning when no window resolves the target.
fn report_windows(
    err: &mut impl Write,
    c: &Commissioning,
    rate_hz: Option<f64>,
) -> std::io::Result<()> {
    writeln!(
        err,
        "window trade-off (delay T samples against the smallest gain change one window resolves):"
    )?;
    for w in &c.windows {
        let secs = rate_hz.map_or(String::new(), |r| {
            format!(" = {:.2} s", w.window_samples as f64 / r)
        });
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
            c.settings.target_delta
        )?;
    }
    Ok(())
}

/// The directions left out and those kept (what one window resolves along each and how
/// well it tells it from its nearest other).
fn report_faults(err: &mut impl Write, c: &Commissioning) -> std::io::Result<()> {
    let (lo, hi) = c.settings.delta_range;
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
        let resolves = chosen.zip(d).map_or(String::new(), |(w, d)| {
            format!("; one window resolves {:.3}", w.resolvable[d])
        });
        let told = iso.as_ref().map_or(String::new(), |i| {
            if i.at.is_finite() {
                format!(" and tells it from {} at {:.3}", i.told_from, i.at)
            } else {
                format!(
                    " but never tells it from {} (they change h alike)",
                    i.told_from
                )
            }
        });
        // What the evidence of 10 and 100 consecutive windows resolves (and tells apart).
        let e = iso
            .as_ref()
            .and_then(|i| c.proposed.iter().position(|n| *n == i.told_from));
        let accumulated: Vec<String> = chosen
            .zip(d)
            .map(|(w, d)| {
                w.accumulated
                    .iter()
                    .filter(|a| a.windows > 1)
                    .map(|a| {
                        let told =
                            e.map_or(String::new(), |e| format!(" / {:.3}", a.told_apart[d][e]));
                        // Independent spans of that many samples the record had.
                        let spans = (a.positions + a.samples) as f64 / a.samples as f64;
                        format!(
                            "{} windows ({} samples, {spans:.1} independent spans) {:.3}{told}",
                            a.windows, a.samples, a.resolvable[d]
                        )
                    })
                    .collect()
            })
            .unwrap_or_default();
        let accumulated = if accumulated.is_empty() {
            String::new()
        } else {
            format!("; accumulated: {}", accumulated.join(", "))
        };
        writeln!(
            err,
            "fault {}: {}, delta in [{lo}, {hi}]{resolves}{told}{accumulated}",
            f.name, f.meaning
        )?;
    }
    Ok(())
}

/// What the chosen window costs here: the service identifies one window per sample, and
/// `train` identifies about this many windows (the SBT, threshold and isolation ones once
/// each on the batch path, at the cost of the batch windows measured here; the checked
/// threshold windows, the simulated sequential calibration with its burn-in — only where
/// the record is too short for its own — and the accumulated isolation streams, all of
/// them or as few as the stage runs before it can stop, on the tracked path), on the
/// worker threads. The identifications only: simulation, fits and training add to it
/// (evaporator: estimated 87–104 s, `train` took 102 s, its accumulated stage stopped
/// after 396 of 678 streams).
fn report_cost(err: &mut impl Write, c: &Commissioning, config: &Config) -> std::io::Result<()> {
    let Some(w) = c.windows.iter().find(|w| w.columns == c.columns) else {
        return Ok(());
    };
    let big_t = config.ident().window_len();
    let simulated_sequential = c.samples < record_calibration_samples(big_t);
    let (t, d) = (config.training(), config.detection());
    let directions = config.faults().len();
    // The threshold windows: the checked ones followed through the tracker (T + 1
    // identifications and a batch one each), the rest once each on the batch path where
    // they agree (the records' case).
    let checked = checked_windows(config);
    let batch = directions * (t.points + t.heldout_points)
        + (d.calibration_windows - checked)
        + if directions > 1 {
            d.isolation_trials * d.isolation_deltas.len() * directions
        } else {
            0
        };
    let tracked = checked * (big_t + 2)
        + if simulated_sequential {
            simulated_samples(config)
        } else {
            c.samples
        };
    let streams = if directions > 1 {
        d.isolation_streams * directions
    } else {
        0
    };
    let fewest = accumulated_streams_at_least(streams, d.isolation_error);
    let (least, most) = (
        batch + tracked + fewest * ACCUMULATION_WINDOWS,
        batch + tracked + streams * ACCUMULATION_WINDOWS,
    );
    let threads = markov_fdi::offline::parallel::workers();
    let batch_seconds = if w.seconds_per_batch_window.is_finite() {
        w.seconds_per_batch_window
    } else {
        w.seconds_per_window
    };
    let time = |windows: usize| {
        let seconds =
            batch as f64 * batch_seconds + (windows - batch) as f64 * w.seconds_per_window;
        match seconds / threads as f64 {
            s if s < 120.0 => format!("{s:.0} s"),
            s => format!("{:.0} min", s / 60.0),
        }
    };
    let windows = if least == most {
        format!(
            "about {most} windows ({batch} on the batch path, {:.3} ms each here) on {threads} \
             threads, about {} for the identifications",
            batch_seconds * 1e3,
            time(most)
        )
    } else {
        format!(
            "{least}–{most} windows ({batch} on the batch path, {:.3} ms each here) on \
             {threads} threads, about {}–{} for the identifications (the fewer where the \
             accumulated isolation stage stops early, after at least {fewest} of its \
             {streams} streams, because no count can reach a level)",
            batch_seconds * 1e3,
            time(least),
            time(most)
        )
    };
    writeln!(
        err,
        "cost here: one window identifies in {:.3} ms (tracked), so the diagnoser spends that \
         per sample per plant (at most {:.0} samples/s per core); `train` identifies {windows}",
        w.seconds_per_window * 1e3,
        1.0 / w.seconds_per_window,
    )
}

/// What `train --calibration-data` will do with this record (the same test as
/// calibrate_sequential_on_record's), and why.
struct Calibration {
    source: &'static str,
    why: String,
}

impl Calibration {
    fn of(c: &Commissioning, config: &Config) -> Self {
        let big_t = config.ident().window_len();
        let need = record_calibration_samples(big_t);
        if c.samples >= need {
            Self {
                source: "record",
                why: format!(
                    "the record's {} samples give each half 2T + {RECORD_SPANS}T",
                    c.samples
                ),
            }
        } else {
            Self {
                source: "simulated",
                why: format!(
                    "the record's {} samples are fewer than the {need} its own windows need at T = {big_t} \
                     (each half 2T + {RECORD_SPANS}T)",
                    c.samples
                ),
            }
        }
    }
}

/// The one JSON line on stdout.
fn summary(
    c: &Commissioning,
    config: &Config,
    calibration: &Calibration,
    out: &std::path::Path,
) -> serde_json::Value {
    let (calibration, why) = (calibration.source, &calibration.why);
    json!({
        "out": out,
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
    })
}
