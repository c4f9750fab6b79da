//! `markov-fdi identify`: one model from a whole file, or one per sliding-window position.

use std::io::Write;

use anyhow::{Context, bail};
use clap::Args;
use serde::Serialize;

use markov_fdi::numeric::ident::{
    Fallback, IdentPath, IdentReport, Method, OrderCriterion, Scaling, SlowWindows,
};
use markov_fdi::numeric::model::{Markov, MarkovScratch, matrix_to_rows};
use markov_fdi::numeric::window::Samples;
use markov_fdi::offline::data::IoData;
use markov_fdi::offline::validation::{
    OrderCandidate, OrderRule, choose_order, held_out_orders, simulate_fitted, vaf,
};
use markov_fdi::{IdentSettings, Identification, Identifier, Order, SlidingIdentifier};

use super::args::open_fraction;
use super::data_args::{DataArgs, SizeArgs};

/// Arguments of `identify`.
#[derive(Debug, Args)]
pub struct IdentifyArgs {
    #[command(flatten)]
    data: DataArgs,
    #[command(flatten)]
    size: SizeArgs,
    /// Block rows i of the Hankel matrix (2(m+l)i rows).
    #[arg(long)]
    block_rows: usize,
    /// Model order n, `auto` or `auto:MAX`. With --holdout, `auto` picks the order whose
    /// model fits the held-out part best; without, the largest singular-value gap.
    #[arg(long)]
    order: Order,
    /// Number K of Markov parameters h_1..h_K to print (h_0 = D is printed too).
    #[arg(long, default_value_t = 5)]
    markov: usize,
    /// Identify at every window position (JSON lines) instead of once from all data.
    #[arg(long, requires = "window")]
    sliding: bool,
    /// Window length T in samples for --sliding (j = T − 2i + 1 columns).
    #[arg(long)]
    window: Option<usize>,
    /// Per-channel scaling of the data: none (the paper) or rms.
    #[arg(long, value_enum, default_value = "none")]
    scaling: ScalingArg,
    /// The subspace algorithm: the paper's intersection, or PO-MOESP (consistent under
    /// output noise).
    #[arg(long, value_enum, default_value = "intersection")]
    method: MethodArg,
    /// Relative rank tolerance for singular values.
    #[arg(long, default_value_t = markov_fdi::numeric::ident::DEFAULT_RANK_TOLERANCE, value_parser = open_fraction)]
    rank_tolerance: f64,
    /// Subtract the mean of each channel (over the identification part) first.
    #[arg(long)]
    remove_mean: bool,
    /// Hold out this fraction of samples at the end, and report the simulation fit (VAF)
    /// of the model identified on the rest.
    #[arg(long, value_parser = open_fraction)]
    holdout: Option<f64>,
    /// With --sliding: how the windows are identified: tracked (the subspace followed
    /// from window to window, batch where it cannot be trusted) or batch (every window
    /// from scratch).
    #[arg(long, value_enum, default_value = "tracked")]
    path: PathArg,
    /// With --sliding and the tracked path: the convergence rate per step that guard
    /// vectors buy (s²_(r+g+1)/s²_r ≤ this; 1: no guard vectors).
    #[arg(long, default_value_t = markov_fdi::numeric::ident::DEFAULT_TRACKING_GUARD_RATE)]
    guard_rate: f64,
    /// With --sliding and the tracked path: the remedy where plain subspace iteration is
    /// slow (no clean gap after s_r): the updated eigendecomposition of G, or guard
    /// vectors.
    #[arg(long, value_enum, default_value = "eigen-update")]
    slow_windows: SlowWindowsArg,
    /// With --sliding and the tracked path: never try the augmented Rayleigh–Ritz step
    /// (plain subspace steps only, as before it existed).
    #[arg(long)]
    no_augmented: bool,
    /// With --sliding: print only k and h_0..h_K per window, and at the end one JSON
    /// line on stderr with the time spent identifying (push, identify, Markov
    /// parameters; output excluded) per window and the path counts.
    #[arg(long, requires = "sliding")]
    timing: bool,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum ScalingArg {
    None,
    Rms,
}

/// `--method`: the subspace algorithm.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub(super) enum MethodArg {
    Intersection,
    PoMoesp,
}

impl MethodArg {
    /// The method it names.
    pub(super) fn method(self) -> Method {
        match self {
            MethodArg::Intersection => Method::Intersection,
            MethodArg::PoMoesp => Method::PoMoesp,
        }
    }
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum SlowWindowsArg {
    EigenUpdate,
    GuardVectors,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum PathArg {
    Tracked,
    Batch,
}

#[derive(Debug, Serialize)]
struct ModelJson<'a> {
    n: usize,
    a: Vec<Vec<f64>>,
    b: Vec<Vec<f64>>,
    c: Vec<Vec<f64>>,
    d: Vec<Vec<f64>>,
    markov: Vec<Vec<Vec<f64>>>,
    eigenvalues: Vec<[f64; 2]>,
    singular_values: &'a [f64],
    intersection_singular_values: &'a [f64],
    consistency: f64,
    order_gap: f64,
    ls_condition: f64,
    rank: usize,
    order_criterion: OrderCriterion,
    order_gaps: &'a [f64],
    path: IdentPath,
    #[serde(skip_serializing_if = "Option::is_none")]
    fallback: Option<Fallback>,
}

impl<'a> ModelJson<'a> {
    fn new(id: &'a Identification, k_max: usize) -> Self {
        let model = &id.model;
        let rep: &IdentReport = &id.report;
        Self {
            n: model.n_states(),
            a: matrix_to_rows(model.a()),
            b: matrix_to_rows(model.b()),
            c: matrix_to_rows(model.c()),
            d: matrix_to_rows(model.d()),
            markov: model.markov(k_max).to_rows(),
            eigenvalues: model.eigenvalues().iter().map(|z| [z.re, z.im]).collect(),
            singular_values: &rep.singular_values,
            intersection_singular_values: &rep.intersection_singular_values,
            consistency: rep.consistency,
            order_gap: rep.order_gap,
            ls_condition: rep.ls_condition,
            rank: rep.rank,
            order_criterion: rep.order_criterion,
            order_gaps: &rep.order_gaps,
            path: rep.path,
            fallback: rep.fallback,
        }
    }
}

#[derive(Debug, Serialize)]
struct IdentifyJson<'a> {
    samples: usize,
    inputs: usize,
    outputs: usize,
    block_rows: usize,
    columns: usize,
    #[serde(flatten)]
    model: ModelJson<'a>,
    #[serde(skip_serializing_if = "Option::is_none")]
    validation: Option<Validation>,
    #[serde(skip_serializing_if = "Option::is_none")]
    order_selection: Option<OrderSelection>,
}

/// Largest order tried by the held-out order selection.
const MAX_HOLDOUT_ORDER: usize = 20;

#[derive(Debug, Serialize)]
struct OrderSelection {
    criterion: &'static str,
    candidates: Vec<OrderCandidate>,
}

#[derive(Debug, Serialize)]
struct Validation {
    identification_samples: usize,
    validation_samples: usize,
    vaf_percent: Vec<f64>,
    initial_state: &'static str,
}

#[derive(Debug, Serialize)]
struct SlidingLine<'a> {
    k: usize,
    #[serde(flatten)]
    model: ModelJson<'a>,
}

#[derive(Debug, Serialize)]
struct SlidingError {
    k: usize,
    error: String,
}

fn settings(args: &IdentifyArgs, samples: usize) -> IdentSettings {
    let mut s = IdentSettings::for_samples(
        args.size.inputs,
        args.size.outputs,
        args.block_rows,
        samples,
        args.order,
    );
    s.rank_tolerance = args.rank_tolerance;
    s.scaling = match args.scaling {
        ScalingArg::None => Scaling::None,
        ScalingArg::Rms => Scaling::Rms,
    };
    s.method = args.method.method();
    s
}

/// Run `identify`.
pub fn run(args: &IdentifyArgs) -> anyhow::Result<()> {
    let raw = super::read_data(&args.data, (args.size.inputs, args.size.outputs))?;
    let total = raw.len();
    let ident_len = match args.holdout {
        None => total,
        Some(f) => total - (total as f64 * f).round() as usize,
    };
    let data = if args.remove_mean {
        raw.centred(&raw.channel_means(ident_len))
    } else {
        raw
    };
    if args.sliding {
        return run_sliding(args, &data);
    }
    let need = 2 * args.size.inputs * args.block_rows + 2 * args.block_rows + 1;
    if ident_len < need {
        bail!(
            "not enough samples: {ident_len} for identification, need at least {need} for {} block rows",
            args.block_rows
        );
    }
    let held_out = |model: &markov_fdi::StateSpace| {
        let sim = simulate_fitted(model, &data, ident_len, total - ident_len);
        vaf(&data, ident_len, &sim)
    };
    let (settings, selection) = choose(args, &data, ident_len)?;
    let mut identifier = Identifier::new(settings.clone())?;
    let result = identifier
        .identify(&data.rows(0, ident_len))
        .context("identification failed")?;
    let validation = (ident_len < total).then(|| Validation {
        identification_samples: ident_len,
        validation_samples: total - ident_len,
        vaf_percent: held_out(&result.model),
        initial_state: "least_squares",
    });
    let out = IdentifyJson {
        samples: ident_len,
        inputs: args.size.inputs,
        outputs: args.size.outputs,
        block_rows: args.block_rows,
        columns: settings.columns,
        model: ModelJson::new(result, args.markov),
        validation,
        order_selection: selection,
    };
    let mut stdout = std::io::stdout().lock();
    serde_json::to_writer(&mut stdout, &out)?;
    writeln!(stdout)?;
    Ok(())
}

/// The settings of the identification on the first `ident_len` samples: with `--order
/// auto` and a hold-out part, the order is the one whose model fits the held-out data
/// best (mean VAF over outputs, [`OrderRule::BEST_FIT`]), and the candidates are
/// reported.
fn choose(
    args: &IdentifyArgs,
    data: &IoData,
    ident_len: usize,
) -> anyhow::Result<(IdentSettings, Option<OrderSelection>)> {
    let mut settings = settings(args, ident_len);
    if !matches!(args.order, Order::Auto { .. }) || ident_len == data.len() {
        return Ok((settings, None));
    }
    let max = settings.max_order().min(MAX_HOLDOUT_ORDER);
    let candidates = held_out_orders(data, ident_len, 1..=max, |_| settings.clone());
    let best = choose_order(&candidates, OrderRule::BEST_FIT)
        .context("no order could be identified from the identification part")?;
    settings.order = Order::Fixed(best.n);
    let selection = OrderSelection {
        criterion: "held_out_fit",
        candidates,
    };
    Ok((settings, Some(selection)))
}

#[derive(Debug, Serialize)]
struct MarkovLine<'a> {
    k: usize,
    markov: &'a [Vec<Vec<f64>>],
}

#[derive(Debug, Serialize)]
struct TimingLine {
    windows: u64,
    identify_ns_per_window: f64,
    tracked: u64,
    batch: u64,
    steps_per_tracked_window: f64,
    errors: u64,
}

/// The sliding identifier of `--sliding --window T`, checked against the data.
fn sliding_identifier(args: &IdentifyArgs, data: &IoData) -> anyhow::Result<SlidingIdentifier> {
    let window = args.window.context("--sliding needs --window T")?;
    let columns = (window + 1)
        .checked_sub(2 * args.block_rows)
        .filter(|&j| j > 0)
        .with_context(|| {
            format!(
                "--window {window} is shorter than 2i = {}",
                2 * args.block_rows
            )
        })?;
    let mut settings = settings(args, window);
    settings.columns = columns;
    settings.path = match args.path {
        PathArg::Tracked => IdentPath::Tracked,
        PathArg::Batch => IdentPath::Batch,
    };
    settings.tracking.guard_rate = args.guard_rate;
    settings.tracking.slow_windows = match args.slow_windows {
        SlowWindowsArg::EigenUpdate => SlowWindows::EigenUpdate,
        SlowWindowsArg::GuardVectors => SlowWindows::GuardVectors,
    };
    settings.tracking.augmented = !args.no_augmented;
    let identifier = SlidingIdentifier::new(settings)?;
    if data.len() < window {
        bail!(
            "the data hold {} samples, fewer than --window {window}",
            data.len()
        );
    }
    Ok(identifier)
}

/// `--sliding`: one JSON line per window position (with `--timing`, the Markov
/// parameters only, and the time spent on stderr at the end).
fn run_sliding(args: &IdentifyArgs, data: &IoData) -> anyhow::Result<()> {
    let mut identifier = sliding_identifier(args, data)?;
    let (m, l) = (data.n_inputs(), data.n_outputs());
    let mut markov = Markov::new(l, m, args.markov);
    let mut scratch = MarkovScratch::default();
    let mut rows: Vec<Vec<Vec<f64>>> = Vec::new();
    let (mut spent, mut windows, mut errors) = (std::time::Duration::ZERO, 0u64, 0u64);
    let mut stdout = std::io::BufWriter::new(std::io::stdout().lock());
    for t in 0..data.len() {
        let sample = data.sample(t);
        let started = std::time::Instant::now();
        identifier.push(&sample[..m], &sample[m..])?;
        if !identifier.is_full() {
            continue;
        }
        let result = identifier.identify();
        if args.timing {
            if let Ok(id) = &result {
                id.model.markov_into(&mut markov, &mut scratch);
            }
            spent += started.elapsed();
            windows += 1;
        }
        match result {
            Ok(_) if args.timing => {
                rows.clear();
                rows.extend(markov.h.iter().map(matrix_to_rows));
                serde_json::to_writer(
                    &mut stdout,
                    &MarkovLine {
                        k: t,
                        markov: &rows,
                    },
                )?
            }
            Ok(result) => serde_json::to_writer(
                &mut stdout,
                &SlidingLine {
                    k: t,
                    model: ModelJson::new(result, args.markov),
                },
            )?,
            Err(err) => {
                errors += 1;
                serde_json::to_writer(
                    &mut stdout,
                    &SlidingError {
                        k: t,
                        error: err.to_string(),
                    },
                )?
            }
        }
        writeln!(stdout)?;
    }
    stdout.flush()?;
    if args.timing {
        let st = identifier.stats();
        let line = TimingLine {
            windows,
            identify_ns_per_window: spent.as_nanos() as f64 / windows.max(1) as f64,
            tracked: st.tracked,
            batch: st.batch,
            steps_per_tracked_window: st.steps as f64 / st.tracked.max(1) as f64,
            errors,
        };
        eprintln!("{}", serde_json::to_string(&line)?);
    }
    Ok(())
}
