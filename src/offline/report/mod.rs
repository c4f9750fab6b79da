//! Figures and a summary of a recorded run (`markov-fdi report`, the demo's report).
//!
//! A run is read ([`run`]), cut into segments of constant truth and summarised
//! ([`summary`]), drawn into SVG strings by plotters ([`figures`], helpers in [`plot`])
//! and put on one page ([`html`]). Everything here is pure but [`Report::write`].
//!
//! # The run file (`RUN.jsonl`)
//!
//! One JSON object per line; blank lines are ignored. The kinds:
//!
//! | line | written by | meaning |
//! |---|---|---|
//! | an [`Estimate`](crate::message::Estimate) (`{"schema":1,"k":..}`) | `replay` | the diagnosis of sample k |
//! | `{"key":"fdi/p/estimate","estimate":{..}}` | `watch --record`, the demo | the same, of the plant in the key |
//! | `{"key":..,"alarm":{..}}` (or a bare [`Alarm`](crate::message::Alarm)) | `watch --record`, the demo | an alarm event |
//! | `{"truth":{"k":200,"deltas":{"a_row1":0.2}}}` | the demo; by hand | the truth: δ per direction in force from sample k on |
//!
//! The truth line holds a [`Truth`](crate::message::Truth) message, as a simulated
//! plant publishes it on `<prefix>/<plant>/truth`: the δ of every direction in force
//! from sample `k` on, until the next truth line (lines may come in any order; a
//! repeated δ does not start a new segment, so a truth recorded every sample is
//! fine). A run without truth lines still gets its figures and table, without the true
//! values; the truth of a recorded run can be added by appending truth lines to it
//! (`cat truth.jsonl >> run.jsonl`). The key is optional; when the lines name several
//! plants, one is chosen (`--plant`). Lines of any other kind (`{"status":..}`) are
//! skipped and counted by kind; a line that is not a JSON object, or a known kind that
//! does not parse, is an error that names its line number.
//!
//! The true h_k of a segment are those of the config's nominal model with each δ of
//! the segment applied along its direction ([`FaultDirection::apply`](crate::numeric::fault::FaultDirection::apply)).

pub mod figures;
pub mod html;
pub mod plot;
pub mod run;
pub mod summary;
pub mod timeline;

use std::path::{Path, PathBuf};

use crate::config::Config;
use crate::estimator::model_file::FaultModel;
pub use run::{Run, RunError};
pub use summary::{Segment, SegmentSummary, Stats, SummaryOptions, TruthError};

/// Why a report cannot be made.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// The run file.
    #[error(transparent)]
    Run(#[from] RunError),
    /// The truth does not fit the config.
    #[error(transparent)]
    Truth(#[from] TruthError),
    /// The estimates do not fit the config.
    #[error("estimate k={k}: h_k is {got} but the config's plant is {want} (another --config?)")]
    Shape {
        /// The sample.
        k: u64,
        /// Shape in the run, `l×m`.
        got: String,
        /// Shape of the config's plant.
        want: String,
    },
    /// plotters failed (not expected with the SVG backend writing to a string).
    #[error("drawing failed: {0}")]
    Draw(String),
}

/// How the report is made.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReportOptions {
    /// Points per curve at most (longer curves are thinned, keeping each bucket's
    /// extremes).
    pub max_points: usize,
    /// |δ̂ − δ| that counts as settled.
    pub settle_tolerance: f64,
}

impl Default for ReportOptions {
    /// 4000 points per curve, settled within 0.01 (the demo's table).
    fn default() -> Self {
        Self {
            max_points: 4000,
            settle_tolerance: 0.01,
        }
    }
}

/// One figure of a report.
#[derive(Debug, Clone, PartialEq)]
pub struct Figure {
    /// File name in the report directory (`delta.svg`).
    pub file: &'static str,
    /// What it shows, one sentence (the caption on the page).
    pub caption: String,
    /// The SVG document.
    pub svg: String,
}

/// A report: figures, the summary per segment, notes, and the page that shows them.
#[derive(Debug, Clone, PartialEq)]
pub struct Report {
    /// The figures.
    pub figures: Vec<Figure>,
    /// One row per segment.
    pub summary: Vec<SegmentSummary>,
    /// What was read, and what is missing (no model file: no thresholds, no training).
    pub notes: Vec<String>,
    /// `index.html`.
    pub html: String,
}

/// The file names of the figures.
pub const FIGURES: [&str; 4] = ["markov.svg", "delta.svg", "detection.svg", "training.svg"];

/// Make the report of `run` for `config`'s plant, with the thresholds and the
/// training curves of `model` when it is given.
///
/// # Errors
/// [`ReportError::Truth`] when a truth line names a direction the config lacks,
/// [`ReportError::Shape`] when the estimates' h_k are not the plant's l×m,
/// [`ReportError::Draw`].
pub fn render(
    run: &Run,
    config: &Config,
    model: Option<&FaultModel>,
    options: ReportOptions,
) -> Result<Report, ReportError> {
    let summary = summary::summarise(
        run,
        SummaryOptions {
            window_len: config.ident().window_len(),
            settle_tolerance: options.settle_tolerance,
        },
    );
    let shape = (config.model().n_outputs(), config.model().n_inputs());
    check_shapes(run, shape)?;
    let k_max = run
        .estimates
        .iter()
        .find_map(|e| e.markov.as_ref().filter(|h| !h.is_empty()))
        .map_or(config.markov(), |h| h.len() - 1)
        .max(1);
    let true_markov = summary
        .iter()
        .map(|s| s.segment.true_markov(config, k_max))
        .collect::<Result<Vec<_>, _>>()?;
    let inputs = figures::Inputs {
        run,
        summary: &summary,
        true_markov: &true_markov,
        shape,
        max_points: options.max_points,
    };
    let direction = fault_direction(run, &summary, config);
    let mut notes = vec![format!("read {}", run.describe())];
    if run.truth.is_empty() {
        notes.push("the run has no truth lines: no true values are drawn".into());
    }
    let figures = draw_figures(&inputs, k_max, &direction, model, &mut notes)?;
    let plant = run.plant.as_deref().unwrap_or(config.name());
    let html = html::page(plant, &summary, &figures, &notes, options.settle_tolerance);
    Ok(Report {
        figures,
        summary,
        notes,
        html,
    })
}

/// Every estimate's h_k and residue are the plant's l × m (or empty).
fn check_shapes(run: &Run, shape: (usize, usize)) -> Result<(), ReportError> {
    for e in &run.estimates {
        for h in [&e.markov, &e.residue].into_iter().flatten() {
            if !h.is_empty() && h.shape() != shape {
                return Err(ReportError::Shape {
                    k: e.k,
                    got: format!("{}×{}", h.shape().0, h.shape().1),
                    want: format!("{}×{}", shape.0, shape.1),
                });
            }
        }
    }
    Ok(())
}

/// The figures with their captions; what is not drawn, and why, goes to `notes`.
fn draw_figures(
    inputs: &figures::Inputs<'_>,
    k_max: usize,
    direction: &str,
    model: Option<&FaultModel>,
    notes: &mut Vec<String>,
) -> Result<Vec<Figure>, ReportError> {
    let mut figures = vec![
        Figure {
            file: FIGURES[0],
            caption: format!(
                "h\u{2081}..h{} identified in each window (coloured) and of the true plant \
                 (dark), with the changes of the truth (purple).",
                plot::subscript(k_max)
            ),
            svg: figures::markov(inputs, k_max)?,
        },
        Figure {
            file: FIGURES[1],
            caption: format!(
                "\u{3b4}\u{302} along the isolated direction ({direction}): model-based with its \
                 \u{b1}2\u{b7}stderr band, the network's, and the true \u{3b4}. Values outside \
                 the frame are drawn at its edge."
            ),
            svg: figures::delta(inputs, direction)?,
        },
        Figure {
            file: FIGURES[2],
            caption: "The detection statistics of each window (log axes) with the \
                      per-window thresholds of the model file (red), and the detection state \
                      as decided by the configured rule (the sequential one by default)."
                .into(),
            svg: figures::detection(inputs, model.map(|m| &m.thresholds))?,
        },
    ];
    match model {
        Some(m) if !m.directions.is_empty() => figures.push(Figure {
            file: FIGURES[3],
            caption: "Training (blue) and validation (orange) mse of each network per \
                      Levenberg\u{2013}Marquardt epoch; the purple line is the epoch kept."
                .into(),
            svg: figures::training(&m.directions)?,
        }),
        _ => notes.push(
            "no model file (--model): no thresholds in the detection figure, no training figure"
                .into(),
        ),
    }
    Ok(figures)
}

/// The direction named by the δ̂ figure: of the faulty segments' truth, else the one the
/// estimates name most, else the config's first.
fn fault_direction(run: &Run, summary: &[SegmentSummary], config: &Config) -> String {
    if let Some(name) = summary.iter().find_map(|s| s.segment.fault()?.0) {
        return name.to_string();
    }
    let mut counts = std::collections::BTreeMap::<&str, usize>::new();
    for e in &run.estimates {
        if let Some(d) = e.direction.as_deref() {
            *counts.entry(d).or_default() += 1;
        }
    }
    counts
        .into_iter()
        .max_by_key(|(_, n)| *n)
        .map(|(d, _)| d.to_string())
        .or_else(|| config.faults().first().map(|f| f.direction.name.clone()))
        .unwrap_or_else(|| "-".into())
}

impl Report {
    /// Write `index.html` and the figures into `dir` (made if absent); returns the page.
    ///
    /// # Errors
    /// The I/O error, with the path.
    pub fn write(&self, dir: &Path) -> std::io::Result<PathBuf> {
        let with_path = |p: &Path, e: std::io::Error| {
            std::io::Error::new(e.kind(), format!("{}: {e}", p.display()))
        };
        std::fs::create_dir_all(dir).map_err(|e| with_path(dir, e))?;
        // A figure of an earlier report that this one lacks would be shown as this one's.
        for name in FIGURES {
            let p = dir.join(name);
            if p.exists() && !self.figures.iter().any(|f| f.file == name) {
                std::fs::remove_file(&p).map_err(|e| with_path(&p, e))?;
            }
        }
        for f in &self.figures {
            let p = dir.join(f.file);
            std::fs::write(&p, &f.svg).map_err(|e| with_path(&p, e))?;
        }
        let page = dir.join("index.html");
        std::fs::write(&page, &self.html).map_err(|e| with_path(&page, e))?;
        Ok(page)
    }
}
