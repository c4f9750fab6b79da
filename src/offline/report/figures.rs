//! The four figures, each drawn by plotters into an SVG string: h₁..h_K against the
//! truth (the paper's Figs. 5–6), δ̂ against the true δ (Fig. 8), the detection
//! statistics with their thresholds and the state (a band), and the training curves
//! (Fig. 7).

use plotters::chart::MeshStyle;
use plotters::coord::Shift;
use plotters::coord::ranged1d::ValueFormatter;
use plotters::prelude::*;

use crate::estimator::model_file::DirectionModel;
use crate::message::{AlarmEvent, Estimate, HealthState, Thresholds};
use crate::numeric::model::Markov;

use super::ReportError;
use super::plot::{
    ALARM, CONSISTENCY, Curve, ESTIMATE, NETWORK, ONSET, Rgb, STATES, THRESHOLD, TRUTH, clamp,
    curve, entry_color, linear_range, log_range, subscript, thin,
};
use super::run::Run;
use super::summary::{SegmentSummary, in_range};

/// Width of every figure, pixels.
pub const WIDTH: u32 = 960;

type Area<'a> = DrawingArea<SVGBackend<'a>, Shift>;

fn draw_err(e: impl std::fmt::Display) -> ReportError {
    ReportError::Draw(e.to_string())
}

/// What the figures are drawn from.
pub(super) struct Inputs<'a> {
    pub run: &'a Run,
    pub summary: &'a [SegmentSummary],
    /// The true h₀..h_K of each segment (None where the truth is unknown).
    pub true_markov: &'a [Option<Markov>],
    /// Entries (l, m) of each h_k.
    pub shape: (usize, usize),
    pub max_points: usize,
}

impl Inputs<'_> {
    /// x range: the run's first sample to one past its last.
    fn x_range(&self) -> (f64, f64) {
        let first = self.run.estimates.first().map_or(0, |e| e.k) as f64;
        let last = self.run.estimates.last().map_or(0, |e| e.k) as f64;
        (first, last + 1.0)
    }

    /// The samples at which the truth changed.
    fn onsets(&self) -> Vec<f64> {
        self.summary
            .iter()
            .filter(|s| s.after_change)
            .map(|s| s.segment.start as f64)
            .collect()
    }

    /// Estimates of the settled parts (post-change windows only).
    fn settled(&self) -> impl Iterator<Item = &Estimate> {
        self.summary
            .iter()
            .flat_map(|s| in_range(&self.run.estimates, s.settled_from, s.segment.end))
    }

    /// A per-segment constant as horizontal pieces.
    fn steps(&self, value: impl Fn(usize) -> Option<f64>) -> Curve {
        let x1 = self.x_range().1;
        self.summary
            .iter()
            .enumerate()
            .filter_map(|(i, s)| {
                let v = value(i).filter(|v| v.is_finite())?;
                Some(vec![
                    (s.segment.start as f64, v),
                    ((s.segment.end as f64).min(x1), v),
                ])
            })
            .collect()
    }
}

/// A legend marker: a small filled rectangle (so that legends add no polylines).
fn marker(c: Rgb) -> impl Fn((i32, i32)) -> Rectangle<(i32, i32)> {
    move |(x, y)| Rectangle::new([(x, y - 3), (x + 14, y + 3)], c.rgb().filled())
}

/// Draw `curve` as one polyline per piece, with a legend entry (if it has a point).
fn draw_curve<'a, X, Y>(
    chart: &mut ChartContext<'a, SVGBackend<'a>, Cartesian2d<X, Y>>,
    curve: &Curve,
    color: Rgb,
    width: u32,
    label: &str,
) -> Result<(), ReportError>
where
    X: Ranged<ValueType = f64>,
    Y: Ranged<ValueType = f64>,
{
    for (i, piece) in curve.iter().enumerate() {
        let series = chart
            .draw_series(LineSeries::new(
                piece.iter().copied(),
                color.rgb().stroke_width(width),
            ))
            .map_err(draw_err)?;
        if i == 0 && !label.is_empty() {
            series.label(label).legend(marker(color));
        }
    }
    Ok(())
}

/// Vertical lines at `xs` across `(lo, hi)`.
fn draw_verticals<'a, X, Y>(
    chart: &mut ChartContext<'a, SVGBackend<'a>, Cartesian2d<X, Y>>,
    xs: &[f64],
    (lo, hi): (f64, f64),
    label: &str,
) -> Result<(), ReportError>
where
    X: Ranged<ValueType = f64>,
    Y: Ranged<ValueType = f64>,
{
    if xs.is_empty() {
        return Ok(());
    }
    chart
        .draw_series(
            xs.iter()
                .map(|&x| PathElement::new(vec![(x, lo), (x, hi)], ONSET.rgb().stroke_width(1))),
        )
        .map_err(draw_err)?
        .label(label)
        .legend(marker(ONSET));
    Ok(())
}

fn legend<'a, X, Y>(
    chart: &mut ChartContext<'a, SVGBackend<'a>, Cartesian2d<X, Y>>,
) -> Result<(), ReportError>
where
    X: Ranged<ValueType = f64>,
    Y: Ranged<ValueType = f64>,
{
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.4))
        .label_font(("sans-serif", 13))
        .draw()
        .map_err(draw_err)
}

/// The label of a sample index or an epoch on an x axis.
fn whole_number(v: &f64) -> String {
    format!("{v:.0}")
}

/// The mesh of every chart of the report: its fonts, `x_desc` under x labelled in whole
/// numbers, `y_desc` beside y; the caller sets the label counts and draws it.
fn mesh<'a, 'b, X, Y>(
    chart: &'b mut ChartContext<'a, SVGBackend<'a>, Cartesian2d<X, Y>>,
    x_desc: &str,
    y_desc: impl Into<String>,
) -> MeshStyle<'a, 'b, X, Y, SVGBackend<'a>>
where
    X: Ranged<ValueType = f64> + ValueFormatter<f64>,
    Y: Ranged<ValueType = f64> + ValueFormatter<f64>,
{
    let mut style = chart.configure_mesh();
    style
        .label_style(("sans-serif", 12))
        .axis_desc_style(("sans-serif", 13))
        .x_label_formatter(&whole_number)
        .x_desc(x_desc)
        .y_desc(y_desc);
    style
}

fn title(area: &Area<'_>, text: &str) -> Result<(), ReportError> {
    area.draw(&Text::new(
        text.to_string(),
        (12, 12),
        ("sans-serif", 18).into_font(),
    ))
    .map_err(draw_err)
}

/// A new SVG canvas of `height` pixels with a title line; `draw` fills the body.
fn canvas(
    height: u32,
    heading: &str,
    draw: impl FnOnce(&Area<'_>) -> Result<(), ReportError>,
) -> Result<String, ReportError> {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (WIDTH, height)).into_drawing_area();
        root.fill(&WHITE).map_err(draw_err)?;
        let (head, body) = root.split_vertically(40);
        title(&head, heading)?;
        draw(&body)?;
        root.present().map_err(draw_err)?;
    }
    Ok(svg)
}

/// Fig. 5–6: one panel per h_k (k = 1..K), each entry identified (coloured) and true
/// (dark, per segment), with the changes of the truth.
pub(super) fn markov(inputs: &Inputs<'_>, k_max: usize) -> Result<String, ReportError> {
    let (l, m) = inputs.shape;
    let (x0, x1) = inputs.x_range();
    let onsets = inputs.onsets();
    let estimates = &inputs.run.estimates;
    let value = |e: &Estimate, k: usize, r: usize, c: usize| {
        e.markov
            .as_ref()
            .filter(|h| h.len() > k)
            .map(|h| h.get(k, r, c))
    };
    let heading = "Identified Markov parameters h\u{2096} against the truth (Figs. 5\u{2013}6)";
    canvas(40 + 190 * k_max as u32, heading, |body| {
        for (idx, panel) in body.split_evenly((k_max, 1)).iter().enumerate() {
            let k = idx + 1;
            let truth = |r: usize, c: usize| {
                inputs.steps(|i| inputs.true_markov[i].as_ref().map(|h| h.h[k][(r, c)]))
            };
            let mut core: Vec<f64> = Vec::new();
            for r in 0..l {
                for c in 0..m {
                    core.extend(truth(r, c).iter().flatten().map(|p| p.1));
                    core.extend(inputs.settled().filter_map(|e| value(e, k, r, c)));
                }
            }
            let range = linear_range(core);
            let mut chart = ChartBuilder::on(panel)
                .margin(6)
                .x_label_area_size(34)
                .y_label_area_size(64)
                .build_cartesian_2d(x0..x1, range.0..range.1)
                .map_err(draw_err)?;
            mesh(
                &mut chart,
                "sample k (samples)",
                format!("h{} (output per input)", subscript(k)),
            )
            .x_labels(12)
            .y_labels(5)
            .draw()
            .map_err(draw_err)?;
            for r in 0..l {
                for c in 0..m {
                    let entry = r * m + c;
                    let name = if l * m == 1 {
                        String::new()
                    } else {
                        format!("[{},{}]", r + 1, c + 1)
                    };
                    let ident = curve(estimates.iter().map(|e| (e.k, value(e, k, r, c))));
                    let ident = clamp(thin(ident, inputs.max_points), range);
                    draw_curve(
                        &mut chart,
                        &ident,
                        entry_color(entry),
                        1,
                        &format!("identified h{}{name}", subscript(k)),
                    )?;
                    let label = if entry == 0 {
                        format!("true h{}", subscript(k))
                    } else {
                        String::new()
                    };
                    draw_curve(&mut chart, &clamp(truth(r, c), range), TRUTH, 2, &label)?;
                }
            }
            draw_verticals(&mut chart, &onsets, range, "change of the truth")?;
            legend(&mut chart)?;
        }
        Ok(())
    })
}

/// Fig. 8: δ̂ model-based with its ±2·stderr band, δ̂ of the network and the true δ.
pub(super) fn delta(inputs: &Inputs<'_>, direction: &str) -> Result<String, ReportError> {
    let (x0, x1) = inputs.x_range();
    let estimates = &inputs.run.estimates;
    let truth = inputs.steps(|i| inputs.summary[i].segment.true_delta());
    // The frame fits the truth and the settled model-based δ̂ (the network's δ̂ on
    // noisy data can sit at the ends of its range: it is drawn at the frame's edge).
    let mut core: Vec<f64> = truth.iter().flatten().map(|p| p.1).collect();
    core.extend(inputs.settled().filter_map(|e| e.delta_model));
    let range = linear_range(core);
    let model = curve(estimates.iter().map(|e| (e.k, e.delta_model)));
    let ann = curve(estimates.iter().map(|e| (e.k, e.delta_ann)));
    let band_of = |sign: f64| {
        curve(estimates.iter().map(|e| {
            let v = e
                .delta_model
                .zip(e.delta_model_stderr)
                .map(|(d, s)| d + sign * 2.0 * s);
            (e.k, v)
        }))
    };
    let (upper, lower) = (band_of(1.0), band_of(-1.0));
    let heading = "Fault size \u{3b4}\u{302}: model-based \u{b1} 2\u{b7}stderr, network, and the true \u{3b4} (Fig. 8)";
    canvas(460, heading, |body| {
        let mut chart = ChartBuilder::on(body)
            .margin(8)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d(x0..x1, range.0..range.1)
            .map_err(draw_err)?;
        mesh(
            &mut chart,
            "sample k (samples)",
            format!("\u{3b4} along {direction} (dimensionless)"),
        )
        .x_labels(12)
        .y_labels(8)
        .draw()
        .map_err(draw_err)?;
        // The band: one polygon per piece, upper edge forwards then lower edge back.
        let upper = clamp(thin(upper, inputs.max_points), range);
        let lower = clamp(thin(lower, inputs.max_points), range);
        let band_color = ESTIMATE.rgb().mix(0.25);
        let polygons = upper.iter().zip(&lower).map(|(u, l)| {
            let mut points = u.clone();
            points.extend(l.iter().rev());
            Polygon::new(points, band_color.filled())
        });
        chart
            .draw_series(polygons)
            .map_err(draw_err)?
            .label("\u{b1} 2\u{b7}stderr")
            .legend(move |(x, y)| {
                Rectangle::new([(x, y - 3), (x + 14, y + 3)], band_color.filled())
            });
        // The network first, so that the model-based δ̂ is drawn over it.
        let ann = clamp(thin(ann, inputs.max_points), range);
        draw_curve(&mut chart, &ann, NETWORK, 1, "\u{3b4}\u{302} network")?;
        let model = clamp(thin(model, inputs.max_points), range);
        draw_curve(
            &mut chart,
            &model,
            ESTIMATE,
            1,
            "\u{3b4}\u{302} model-based",
        )?;
        draw_curve(&mut chart, &clamp(truth, range), TRUTH, 2, "true \u{3b4}")?;
        draw_verticals(&mut chart, &inputs.onsets(), range, "change of the truth")?;
        legend(&mut chart)
    })
}

/// The state of an estimate as an index of [`STATES`].
fn state_index(e: &Estimate) -> usize {
    match e.state {
        Some(HealthState::Healthy) => 0,
        Some(HealthState::Transient) => 1,
        Some(HealthState::Faulty) => 2,
        Some(HealthState::Stale) | None => 3,
    }
}

/// Runs of one detection state: (state index, first k, one past the last k). A run is
/// cut where the state changes or where samples are missing.
pub fn state_runs(estimates: &[Estimate]) -> Vec<(usize, u64, u64)> {
    let mut runs: Vec<(usize, u64, u64)> = Vec::new();
    for e in estimates {
        let s = state_index(e);
        match runs.last_mut() {
            Some(run) if run.0 == s && run.2 == e.k => run.2 = e.k.saturating_add(1),
            _ => runs.push((s, e.k, e.k.saturating_add(1))),
        }
    }
    runs
}

/// One number of an Estimate.
type Stat = fn(&Estimate) -> Option<f64>;

/// The detection statistics on log axes with their thresholds, and the state band.
pub(super) fn detection(
    inputs: &Inputs<'_>,
    thresholds: Option<&Thresholds>,
) -> Result<String, ReportError> {
    let (x0, x1) = inputs.x_range();
    let estimates = &inputs.run.estimates;
    let heading = "Detection: consistency ratio and residue norm (log axes), thresholds, state";
    canvas(40 + 250 + 250 + 110, heading, |body| {
        let (top, rest) = body.split_vertically(250);
        let (middle, bottom) = rest.split_vertically(250);
        // (area, axis label, threshold, colour, the statistic)
        type Panel<'p, 'q> = (&'p Area<'q>, &'static str, Option<f64>, Rgb, Stat);
        let panels: [Panel<'_, '_>; 2] = [
            (
                &top,
                "consistency s\u{2099}\u{208a}\u{2081}/s\u{2081} (ratio)",
                thresholds.map(|t| t.consistency),
                CONSISTENCY,
                |e| e.consistency,
            ),
            (
                &middle,
                "residue norm \u{2016}R\u{2016} (output per input)",
                thresholds.map(|t| t.residue),
                ESTIMATE,
                |e| e.residue_norm,
            ),
        ];
        for (area, desc, threshold, color, get) in panels {
            let values = estimates.iter().filter_map(get).chain(threshold);
            let (lo, hi) = log_range(values);
            let mut chart = ChartBuilder::on(area)
                .margin(8)
                .x_label_area_size(34)
                .y_label_area_size(70)
                .build_cartesian_2d(x0..x1, (lo..hi).log_scale())
                .map_err(draw_err)?;
            mesh(&mut chart, "sample k (samples)", desc)
                .x_labels(12)
                .y_labels(6)
                .y_label_formatter(&|v| format!("{v:.0e}"))
                .draw()
                .map_err(draw_err)?;
            let c = curve(estimates.iter().map(|e| (e.k, get(e))));
            // Zero (an exact fit) and tiny values are drawn at the floor of the axis.
            let c = clamp(thin(c, inputs.max_points), (lo, hi));
            let label = desc.split(" (").next().unwrap_or(desc);
            draw_curve(&mut chart, &c, color, 1, label)?;
            if let Some(t) = threshold {
                let line = vec![vec![(x0, t.clamp(lo, hi)), (x1, t.clamp(lo, hi))]];
                draw_curve(&mut chart, &line, THRESHOLD, 2, "threshold (window rule)")?;
            }
            draw_verticals(
                &mut chart,
                &inputs.onsets(),
                (lo, hi),
                "change of the truth",
            )?;
            legend(&mut chart)?;
        }
        state_band(&bottom, inputs, (x0, x1))
    })
}

/// The state band (healthy, transient, faulty, no window) with a tick at each raise.
fn state_band(
    area: &Area<'_>,
    inputs: &Inputs<'_>,
    (x0, x1): (f64, f64),
) -> Result<(), ReportError> {
    let estimates = &inputs.run.estimates;
    let mut chart = ChartBuilder::on(area)
        .margin(8)
        .caption(
            "state: green healthy, amber transient, red faulty, grey no window yet; \
             dark ticks: alarms raised",
            ("sans-serif", 14),
        )
        .x_label_area_size(34)
        .y_label_area_size(70)
        .build_cartesian_2d(x0..x1, 0f64..1f64)
        .map_err(draw_err)?;
    mesh(&mut chart, "sample k (samples)", "state")
        .x_labels(12)
        .disable_y_mesh()
        .y_labels(0)
        .draw()
        .map_err(draw_err)?;
    chart
        .draw_series(state_runs(estimates).into_iter().map(|(s, a, b)| {
            Rectangle::new(
                [(a as f64, 0.0), ((b as f64).min(x1), 1.0)],
                STATES[s].rgb().filled(),
            )
        }))
        .map_err(draw_err)?;
    // The recorded alarms: a tick across the band at each raise.
    let raises: Vec<f64> = inputs
        .run
        .alarms
        .iter()
        .filter(|a| a.event == AlarmEvent::Raise)
        .map(|a| a.k as f64)
        .collect();
    chart
        .draw_series(
            raises
                .into_iter()
                .map(|x| PathElement::new(vec![(x, 0.0), (x, 1.0)], ALARM.rgb().stroke_width(2))),
        )
        .map_err(draw_err)?;
    Ok(())
}

/// Fig. 7: training and validation mse per epoch of each direction's network.
pub(super) fn training(directions: &[DirectionModel]) -> Result<String, ReportError> {
    let n = directions.len().max(1);
    let heading = "Network training: mse per Levenberg\u{2013}Marquardt epoch (Fig. 7)";
    canvas(40 + 300 * n as u32, heading, |body| {
        for (panel, d) in body.split_evenly((n, 1)).iter().zip(directions) {
            let report = &d.training;
            let epochs = report.train_mse.len().max(report.val_mse.len()).max(2) - 1;
            let (lo, hi) = log_range(report.train_mse.iter().chain(&report.val_mse).copied());
            let caption = format!(
                "{}: {} epochs, best {}, stopped by {:?}; {} training and {} validation patterns",
                d.name,
                report.epochs,
                report.best_epoch,
                report.stop,
                report.n_train,
                report.n_validation
            );
            let mut chart = ChartBuilder::on(panel)
                .margin(8)
                .caption(caption, ("sans-serif", 14))
                .x_label_area_size(34)
                .y_label_area_size(70)
                .build_cartesian_2d(0f64..epochs as f64, (lo..hi).log_scale())
                .map_err(draw_err)?;
            mesh(
                &mut chart,
                "epoch",
                "mse of the scaled \u{3b4} (dimensionless)",
            )
            .y_labels(6)
            .y_label_formatter(&|v| format!("{v:.0e}"))
            .draw()
            .map_err(draw_err)?;
            let per_epoch = |v: &[f64]| -> Curve {
                let c = curve(v.iter().enumerate().map(|(i, &x)| (i as u64, Some(x))));
                clamp(c, (lo, hi))
            };
            draw_curve(
                &mut chart,
                &per_epoch(&report.train_mse),
                ESTIMATE,
                2,
                "training mse",
            )?;
            draw_curve(
                &mut chart,
                &per_epoch(&report.val_mse),
                NETWORK,
                2,
                "validation mse",
            )?;
            draw_verticals(
                &mut chart,
                &[report.best_epoch as f64],
                (lo, hi),
                "best epoch",
            )?;
            legend(&mut chart)?;
        }
        Ok(())
    })
}
