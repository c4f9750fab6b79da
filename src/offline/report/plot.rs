//! Drawing helpers of the figures: the palette, curves cut at gaps and thinned to a
//! point budget, value ranges that keep the settled values readable, and log floors.

use plotters::style::RGBColor;

/// A colour of the figures, written into the SVG as `#RRGGBB` (what tests look for).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Rgb(pub u8, pub u8, pub u8);

impl Rgb {
    /// `#RRGGBB`, as plotters writes it into `stroke` and `fill`.
    pub fn hex(self) -> String {
        format!("#{:02X}{:02X}{:02X}", self.0, self.1, self.2)
    }

    pub(crate) fn rgb(self) -> RGBColor {
        RGBColor(self.0, self.1, self.2)
    }
}

/// The model-based δ̂ (and its ±2·stderr band, lighter), the identified h_k, the
/// training mse.
pub const ESTIMATE: Rgb = Rgb(31, 119, 180);
/// The network's δ̂, the validation mse.
pub const NETWORK: Rgb = Rgb(255, 127, 14);
/// The truth: true δ, true h_k.
pub const TRUTH: Rgb = Rgb(60, 60, 60);
/// Vertical lines at the changes of the truth (fault onsets and ends), the best epoch.
pub const ONSET: Rgb = Rgb(148, 103, 189);
/// Detection thresholds.
pub const THRESHOLD: Rgb = Rgb(214, 39, 40);
/// The consistency ratio.
pub const CONSISTENCY: Rgb = Rgb(23, 190, 207);
/// Alarm raises (ticks across the state band).
pub const ALARM: Rgb = Rgb(70, 20, 60);
/// Detection state bands: healthy, transient, faulty, and no state (window filling).
pub const STATES: [Rgb; 4] = [
    Rgb(120, 190, 120),
    Rgb(240, 180, 60),
    Rgb(220, 80, 70),
    Rgb(200, 200, 200),
];
/// Further entries of a matrix-valued h_k (MIMO plants), after [`ESTIMATE`].
pub const MORE: [Rgb; 5] = [
    Rgb(44, 160, 44),
    Rgb(140, 86, 75),
    Rgb(227, 119, 194),
    Rgb(188, 189, 34),
    Rgb(127, 127, 127),
];

/// The colour of entry `i` of a matrix-valued series.
pub fn entry_color(i: usize) -> Rgb {
    if i == 0 {
        ESTIMATE
    } else {
        MORE[(i - 1) % MORE.len()]
    }
}

/// A curve: pieces of consecutive samples, cut where a value is missing or a sample is
/// missing from the run.
pub type Curve = Vec<Vec<(f64, f64)>>;

/// Cut `(k, value)` pairs (sorted by k) into pieces at missing or non-finite values and
/// at jumps in k.
pub fn curve(points: impl IntoIterator<Item = (u64, Option<f64>)>) -> Curve {
    let mut out: Curve = Vec::new();
    let mut last: Option<u64> = None;
    for (k, v) in points {
        match v.filter(|v| v.is_finite()) {
            Some(v) => {
                let joined = last.is_some_and(|l| l + 1 == k);
                match out.last_mut() {
                    Some(piece) if joined => piece.push((k as f64, v)),
                    _ => out.push(vec![(k as f64, v)]),
                }
                last = Some(k);
            }
            None => last = None,
        }
    }
    out
}

/// Points of a curve.
pub fn point_count(c: &Curve) -> usize {
    c.iter().map(Vec::len).sum()
}

/// Thin a curve to about `max_points` points: each piece gets its share, and a thinned
/// piece keeps the smallest and the largest value of each bucket (in sample order), so
/// that spikes stay visible. A curve within budget is returned as it is.
pub fn thin(c: Curve, max_points: usize) -> Curve {
    let total = point_count(&c);
    if total <= max_points || max_points < 4 {
        return c;
    }
    c.into_iter()
        .map(|piece| {
            let budget = (piece.len() * max_points / total).max(2);
            if piece.len() <= budget {
                return piece;
            }
            let bucket = piece.len().div_ceil(budget / 2);
            let mut out = Vec::with_capacity(budget + 2);
            for chunk in piece.chunks(bucket) {
                let lo = chunk
                    .iter()
                    .enumerate()
                    .min_by(|a, b| a.1.1.total_cmp(&b.1.1));
                let hi = chunk
                    .iter()
                    .enumerate()
                    .max_by(|a, b| a.1.1.total_cmp(&b.1.1));
                if let (Some((i, &p)), Some((j, &q))) = (lo, hi) {
                    match i.cmp(&j) {
                        std::cmp::Ordering::Less => out.extend([p, q]),
                        std::cmp::Ordering::Greater => out.extend([q, p]),
                        std::cmp::Ordering::Equal => out.push(p),
                    }
                }
            }
            out
        })
        .collect()
}

/// Values of a curve clamped into `[lo, hi]` (drawn at the frame's edge).
pub fn clamp(c: Curve, (lo, hi): (f64, f64)) -> Curve {
    c.into_iter()
        .map(|p| p.into_iter().map(|(x, y)| (x, y.clamp(lo, hi))).collect())
        .collect()
}

/// Magnitudes beyond this are drawn at ±this on linear axes (plotters' tick search
/// needs a frame whose numbers keep their precision; δ̂ or h_k beyond it are no
/// readable picture anyway).
pub const LARGEST: f64 = 1e12;
/// Log axes span at most [SMALLEST, 1/SMALLEST]: values beyond are drawn at the edge
/// (plotters' log ticks need the ratio of the ends to be a finite f64).
pub const SMALLEST: f64 = 1e-150;

/// A linear range around the finite `values` (each clamped to ±[`LARGEST`]), padded by
/// 10 % of its width, at least 5 % of its largest magnitude and at least 1e-3, so that
/// it is never empty nor narrower than the numbers' precision; `(−1, 1)` for none.
pub fn linear_range(values: impl IntoIterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .into_iter()
        .filter(|v| v.is_finite())
        .map(|v| v.clamp(-LARGEST, LARGEST))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if lo > hi {
        return (-1.0, 1.0);
    }
    // 0.1·hi − 0.1·lo rather than 0.1·(hi − lo): the difference may overflow.
    let pad = (0.1 * hi - 0.1 * lo)
        .max(0.05 * lo.abs().max(hi.abs()))
        .max(1e-3);
    (lo - pad, hi + pad)
}

/// A log range around the positive finite `values` (each clamped into [[`SMALLEST`],
/// 1/[`SMALLEST`]]): from half the smallest to twice the largest, a decade at least;
/// `(1e-3, 1)` for none. Values at or below 0 are drawn at the floor.
pub fn log_range(values: impl IntoIterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .into_iter()
        .filter(|v| v.is_finite() && *v > 0.0)
        .map(|v| v.clamp(SMALLEST, 1.0 / SMALLEST))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if lo > hi {
        return (1e-3, 1.0);
    }
    // Keep a decade at least, so that the axis has labels.
    let (lo, hi) = (lo / 2.0, hi * 2.0);
    if hi / lo < 10.0 {
        let mid = lo.sqrt() * hi.sqrt();
        (mid / 10f64.sqrt(), mid * 10f64.sqrt())
    } else {
        (lo, hi)
    }
}

/// h₁, h₂, … with a subscript index.
pub fn subscript(k: usize) -> String {
    const DIGITS: [char; 10] = ['₀', '₁', '₂', '₃', '₄', '₅', '₆', '₇', '₈', '₉'];
    k.to_string()
        .chars()
        .map(|c| c.to_digit(10).map_or(c, |d| DIGITS[d as usize]))
        .collect()
}
