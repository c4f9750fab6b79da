//! Sequential detection: a score per window from two statistics, and a test on the
//! stream of scores calibrated to a mean run length between false alarms (ARL₀).
//!
//! # Statistics
//!
//! - **Consistency** c = s_(r+1)/s₁ of the identification (as in [`super::detect`]): it
//!   rises from the first sample after a change, while the window mixes two systems.
//! - **Directional residue** t = max_d |w_dᵀ (R − μ)|: the residue R (K·l·m numbers,
//!   h_k(nominal) − ĥ_k) less its healthy mean μ (the identification is biased under
//!   noise), projected on each configured fault direction after whitening by the healthy
//!   covariance Σ of R: w_d = Σ⁺ g_d / √(g_dᵀ Σ⁺ g_d), g_d = ∂h/∂δ at δ = 0. For one
//!   direction and Gaussian R this is √ of the generalised likelihood ratio of "δ ≠ 0
//!   along d" against "δ = 0" (a t statistic, N(0, 1) when healthy); it weighs the
//!   residue by what a fault along d changes and how noisy that is, where ‖R‖ weighs
//!   every entry alike. On the paper plant (σ = 0.01, j = 100) it detects a δ = 0.05
//!   step about 10 samples sooner than ‖R‖ at the same false-alarm rate.
//!
//! # Score
//!
//! Each statistic x is mapped to z = −ln P₀(X > x), its healthy exceedance probability
//! on the log scale, by a [`TailMap`] fitted on healthy windows: piecewise linear between
//! empirical quantiles down to the 1 % tail (at least [`TAIL_EXCEEDANCES`] windows
//! beyond), and beyond the last one an exponential tail, z = z_n + (x − x_n)/b with b
//! the mean excess over x_n (the maximum likelihood scale of an exponential tail). The
//! window's score is z = max(z_c, z_t). The empirical part ends early on purpose: the
//! calibration below fits the episode maxima above the 99.5 % score and extrapolates
//! them, and fit and target must lie in one regime of the map. With the empirical part
//! running to 50 exceedances, the kink where it ends sat between the fitted maxima and
//! the targets, and the measured ARL₀ of the 10⁵ target came out 7 times too short.
//!
//! # The test
//!
//! Evidence S_t = min(κ, max(0, S_(t−1) + z_t − κ)): a CUSUM of z − κ, capped at κ. An
//! alarm is **raised** when S leaves 0 (a window whose score passes κ) and **cleared**
//! when S is back at 0 (the windows after it gave, in all, κ more evidence of health
//! than of a fault): the band [0, κ] is the hysteresis, so a score hovering at κ does
//! not raise and clear on every sample, while a noise-free window back at health (z = 0)
//! clears at once.
//!
//! **The clear reference.** While an alarm is active the evidence may drift against a
//! lower reference κ_c instead of κ (`[detection] clear_reference = "base"`: κ_c = the
//! calibration's base level u₀, the healthy score's 99.5 % quantile):
//! S_t = min(κ, max(0, S_(t−1) + z_t − κ_c)). A fault whose windows score near κ, above
//! anything healthy but not always above κ, then keeps one alarm instead of raising and
//! clearing around κ (the dryer's 10 % sensor gain raised 4 times in 250 samples with
//! κ_c = κ), and the alarm clears once the windows score like healthy ones (below u₀
//! on average). The raise rule is unchanged and S with κ_c ≤ κ is never below S with κ
//! (by induction on t), so every raise of this test is a raise of the test with κ_c = κ:
//! the calibrated ARL₀ holds, conservatively. With κ_c < κ a raise also sets S to the
//! cap κ at once (the alarm then needs κ of net evidence of health, Σ(κ_c − z) ≥ κ, to
//! clear): a raise by a window just above κ left S near 0, and the next window a little
//! below κ_c cleared it (the dryer at j = 100: raise, clear, raise within 5 samples).
//! That too only raises S, so the argument above holds. The price: an alarm outlives its
//! fault by about κ/(u₀ − z̄) windows more.
//!
//! Why a reference κ this high (a CUSUM with a small κ accumulates evidence over many
//! windows): consecutive windows share all but one column, so their statistics are
//! correlated over ~T samples (lag-20 autocorrelation 0.5 on the paper plant at j = 100)
//! and each window already sums the evidence of T samples — a window-limited GLR. A
//! CUSUM with a low κ counts the same evidence again over the overlapping windows: its
//! threshold for a given ARL₀ grows faster than its evidence after a change. Measured
//! (README, Detection) the delay at ARL₀ = 10⁶ falls monotonically as κ rises to the
//! level of one window, so κ is that level.
//!
//! # Calibration
//!
//! κ comes from healthy simulated *streams* ([`crate::offline::training::calibrate`]): their
//! alarm episodes at a base level u₀ (the 99.5 % quantile of z), run through this very
//! test, give cluster maxima M_i of z; their tail above the (n+1)-th largest, u, is
//! exponential with a rate θ fitted by maximum likelihood on the n largest (and taken at
//! its lower 95 % confidence limit, θ̂(1 − 1.96/√n), erring towards fewer false alarms),
//! so that the rate of episodes whose maximum passes κ is (n / L) e^(−θ(κ − u)) for L
//! samples, and
//!
//! ```text
//! κ = u + ln(ARL₀ · n / L) / θ
//! ```
//!
//! extrapolates the run length from what a few 10⁵ samples can show to 10⁶ and beyond
//! (the exponential growth of the run length with the threshold). The correlation of the
//! windows is in the episodes, not assumed away. With too few episodes (a noise-free
//! plant: every healthy score is 0) κ = max z + max(0, ln(ARL₀/L)) + 1.
//!
//! Everything per sample ([`Directional::statistic`], [`TailMap::score`],
//! [`Detector::step`]) is a few dozen flops on buffers allocated at construction.

use serde::{Deserialize, Serialize};

/// Fewest windows beyond the last knot of a [`TailMap`] (with the calibration's 2·10⁵
/// windows the empirical part ends at the 1 % tail; module doc).
pub const TAIL_EXCEEDANCES: usize = 2000;

/// Fewest alarm episodes at the base level for the exponential extrapolation of κ.
pub const MIN_EPISODES: usize = 20;

/// Largest number of episode maxima in the exponential fit.
pub const MAX_TAIL_EPISODES: usize = 200;

/// Quantile of the healthy score that defines the base episodes of the calibration.
pub const BASE_QUANTILE: f64 = 0.995;

/// Lower base quantiles the calibration falls to, in order, when the healthy streams
/// hold fewer than [`MIN_EPISODES`] episodes above [`BASE_QUANTILE`] (short streams of a
/// plant with a long window, whose episodes last longer): more episodes from a lower
/// level, extrapolated over more decades.
pub const LOWER_BASE_QUANTILES: [f64; 2] = [0.99, 0.98];

/// z = −ln P₀(X > x) of one statistic, fitted on healthy windows (see the module doc).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TailMap {
    /// Knots x_i: empirical upper quantiles of the statistic, non-decreasing.
    pub x: Vec<f64>,
    /// z_i = −ln p_i at the knots (p_i = 10^(−i/4)).
    pub z: Vec<f64>,
    /// b, the exponential tail's scale beyond the last knot (> 0).
    pub scale: f64,
    /// Values below are raised to it before the map (rounding noise of noise-free data).
    pub floor: f64,
}

impl TailMap {
    /// Fit on healthy values (sorted in place); `floor` > 0 is the statistic's noise-free
    /// rounding level. `values` must not be empty.
    pub fn fit(values: &mut [f64], floor: f64) -> Self {
        for v in values.iter_mut() {
            *v = v.max(floor);
        }
        values.sort_by(f64::total_cmp);
        let n = values.len();
        let (mut x, mut z) = (Vec::new(), Vec::new());
        for i in 0.. {
            let p = 10f64.powf(-(i as f64) / 4.0);
            if p * (n as f64) < TAIL_EXCEEDANCES as f64 && i > 0 {
                break;
            }
            // The (1 − p) quantile by the nearest rank.
            let rank = ((1.0 - p) * n as f64).ceil() as usize;
            x.push(values[rank.clamp(1, n) - 1]);
            z.push(-p.ln());
        }
        let last = *x.last().unwrap_or(&floor);
        let excess: Vec<f64> = values
            .iter()
            .filter(|&&v| v > last)
            .map(|v| v - last)
            .collect();
        let mean_excess = if excess.is_empty() {
            0.0
        } else {
            excess.iter().sum::<f64>() / excess.len() as f64
        };
        Self {
            x,
            z,
            scale: mean_excess.max(floor),
            floor,
        }
    }

    /// z of `x` (+∞ for a value that is not a number).
    pub fn score(&self, x: f64) -> f64 {
        if x.is_nan() {
            return f64::INFINITY;
        }
        let x = x.max(self.floor);
        let (Some(&x0), Some(&xn), Some(&zn)) = (self.x.first(), self.x.last(), self.z.last())
        else {
            return 0.0;
        };
        if x <= x0 {
            return 0.0;
        }
        if x > xn {
            return zn + (x - xn) / self.scale;
        }
        // x0 < x ≤ xn: the first knot at or above x has a lower neighbour below x.
        for i in 1..self.x.len() {
            if x <= self.x[i] {
                let (xa, xb, za, zb) = (self.x[i - 1], self.x[i], self.z[i - 1], self.z[i]);
                return za + (zb - za) * (x - xa) / (xb - xa);
            }
        }
        zn
    }

    fn check(&self, what: &str) -> Result<(), String> {
        let ok = !self.x.is_empty()
            && self.x.len() == self.z.len()
            && self.x.iter().chain(&self.z).all(|v| v.is_finite())
            && self.x.windows(2).all(|w| w[0] <= w[1])
            && self.scale > 0.0
            && self.scale.is_finite()
            && self.floor > 0.0;
        if ok {
            Ok(())
        } else {
            Err(format!("the {what} tail map is not valid"))
        }
    }
}

/// t = max_d |w_dᵀ (R − μ)| (see the module doc).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Directional {
    /// μ, the healthy mean of R (flat, k-major then row-major; K·l·m numbers).
    pub mean: Vec<f64>,
    /// w_d per configured direction, in the config's order (each K·l·m numbers).
    pub weights: Vec<Vec<f64>>,
}

impl Directional {
    /// t of the flat residue `r` (K·l·m numbers).
    pub fn statistic(&self, r: impl Iterator<Item = f64> + Clone) -> f64 {
        self.weights
            .iter()
            .map(|w| {
                w.iter()
                    .zip(&self.mean)
                    .zip(r.clone())
                    .map(|((w, m), r)| w * (r - m))
                    .sum::<f64>()
                    .abs()
            })
            .fold(0.0, f64::max)
    }
}

/// The calibrated sequential rule (stored in the model file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SequentialCalibration {
    /// Target ARL₀, samples.
    pub mean_samples_between_false_alarms: f64,
    /// κ, the score at which an alarm is raised (and the evidence cap).
    pub threshold: f64,
    /// The consistency ratio's tail map.
    pub consistency: TailMap,
    /// The directional residue's tail map.
    pub residue: TailMap,
    /// The directional residue statistic.
    pub directional: Directional,
    /// Healthy stream samples simulated (both halves).
    pub samples: usize,
    /// Alarm episodes of the base level in the second half.
    pub episodes: usize,
    /// u₀, the base level.
    pub base_level: f64,
    /// θ, the fitted exponential rate of the episode maxima (null: too few episodes).
    pub tail_rate: Option<f64>,
    /// How κ was found: "exponential tail of the episode maxima" or "too few episodes".
    pub method: String,
}

impl SequentialCalibration {
    /// z of a window with consistency `c` and flat residue `r`.
    pub fn score(&self, c: f64, r: impl Iterator<Item = f64> + Clone) -> f64 {
        let t = self.directional.statistic(r);
        self.consistency.score(c).max(self.residue.score(t))
    }

    /// Check the sizes against `count` = K·l·m features and `directions`.
    ///
    /// # Errors
    /// A message naming what does not fit.
    pub fn check(&self, count: usize, directions: usize) -> Result<(), String> {
        self.consistency.check("consistency")?;
        self.residue.check("residue")?;
        let d = &self.directional;
        if d.mean.len() != count || d.weights.len() != directions {
            return Err(format!(
                "the directional statistic has {} means and {} directions, the model needs \
                 {count} and {directions}",
                d.mean.len(),
                d.weights.len()
            ));
        }
        if d.weights.iter().any(|w| w.len() != count)
            || d.weights
                .iter()
                .chain([&d.mean])
                .flatten()
                .any(|v| !v.is_finite())
        {
            return Err("the directional weights do not fit the features".into());
        }
        if !(self.threshold.is_finite() && self.threshold > 0.0) {
            return Err(format!(
                "threshold {} must be finite and > 0",
                self.threshold
            ));
        }
        Ok(())
    }
}

/// What one step of the [`Detector`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Step {
    /// Nothing changed.
    Hold,
    /// An alarm was raised.
    Raise,
    /// The alarm was cleared.
    Clear,
}

/// The raise/clear state machine of the sequential rule (module doc).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Detector {
    threshold: f64,
    clear: f64,
    evidence: f64,
}

impl Detector {
    /// A detector raising at score `threshold` (κ > 0), clearing against κ too.
    pub fn new(threshold: f64) -> Self {
        Self::with_clear_reference(threshold, threshold)
    }

    /// A detector raising at `threshold` (κ > 0) whose active alarm's evidence drifts
    /// against `clear` (κ_c, module doc); a κ_c outside (0, κ] is taken as κ.
    pub fn with_clear_reference(threshold: f64, clear: f64) -> Self {
        let clear = if clear > 0.0 && clear <= threshold {
            clear
        } else {
            threshold
        };
        Self {
            threshold,
            clear,
            evidence: 0.0,
        }
    }

    /// κ.
    pub fn threshold(&self) -> f64 {
        self.threshold
    }

    /// κ_c.
    pub fn clear_reference(&self) -> f64 {
        self.clear
    }

    /// S, in [0, κ]; > 0 exactly while an alarm is active.
    pub fn evidence(&self) -> f64 {
        self.evidence
    }

    /// Whether an alarm is active.
    pub fn active(&self) -> bool {
        self.evidence > 0.0
    }

    /// Continue an alarm another detector raised (a plant handed over with its alarm
    /// active): the evidence at its cap κ, as just after a raise, so that the alarm
    /// clears only after windows below the clear reference bring it down.
    pub fn resume(&mut self) {
        self.evidence = self.threshold;
    }

    /// Take the score of one window (+∞ and NaN count as +∞).
    pub fn step(&mut self, z: f64) -> Step {
        let z = if z.is_nan() { f64::INFINITY } else { z };
        let was = self.active();
        let reference = if was { self.clear } else { self.threshold };
        self.evidence = (self.evidence + z - reference).clamp(0.0, self.threshold);
        if !was && self.active() && self.clear < self.threshold {
            // With a lower clear reference a raise starts at the cap (module doc): a
            // window just above κ does not clear at the next one just below κ_c.
            self.evidence = self.threshold;
        }
        match (was, self.active()) {
            (false, true) => Step::Raise,
            (true, false) => Step::Clear,
            _ => Step::Hold,
        }
    }
}

/// Alarm episodes of [`Detector`] at level `level` over one stream of scores: the
/// maximum score of each (an episode still open at the end counts).
pub fn episode_maxima(scores: &[f64], level: f64, out: &mut Vec<f64>) {
    let mut det = Detector::new(level);
    let mut max = f64::NEG_INFINITY;
    for &z in scores {
        match det.step(z) {
            Step::Raise => max = z,
            Step::Hold if det.active() => max = max.max(z),
            Step::Clear => out.push(std::mem::replace(&mut max, f64::NEG_INFINITY)),
            Step::Hold => {}
        }
    }
    if det.active() {
        out.push(max);
    }
}

/// κ for a target ARL₀ from the episode maxima at the base level (`maxima`, sorted in
/// place) over `samples` healthy samples; `max_score` is the largest healthy score.
/// Returns (κ, θ) with θ = None when there were too few episodes.
pub fn extrapolate_threshold(
    maxima: &mut [f64],
    samples: usize,
    target: f64,
    base_level: f64,
    max_score: f64,
) -> (f64, Option<f64>) {
    maxima.sort_by(|a, b| b.total_cmp(a));
    let fallback =
        (max_score.max(0.0) + (target / samples as f64).ln().max(0.0) + 1.0).max(base_level);
    if maxima.len() < MIN_EPISODES {
        return (fallback, None);
    }
    let n = (maxima.len() / 2).clamp(MIN_EPISODES / 2, MAX_TAIL_EPISODES);
    let u = maxima[n];
    let mean_excess = maxima[..n].iter().map(|m| m - u).sum::<f64>() / n as f64;
    if mean_excess <= 0.0 || !mean_excess.is_finite() {
        return (fallback, None);
    }
    // The lower 95 % confidence limit of the rate estimated from n maxima (its relative
    // standard error is 1/√n): a tail heavier than fitted would otherwise make the
    // extrapolated run length too long (measured: with θ̂ itself the 10⁶ target came out
    // at 0.31 of its target on the paper plant at j = 100).
    let theta = (1.0 - 1.96 / (n as f64).sqrt()) / mean_excess;
    let kappa = u + (target * n as f64 / samples as f64).ln() / theta;
    (kappa.max(base_level), Some(theta))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn tail_map_is_the_exceedance_probability_of_uniform_values() {
        // For values 1..=N the exceedance probability of x is 1 − x/N.
        let n = 100_000;
        let mut v: Vec<f64> = (1..=n).map(f64::from).collect();
        let map = TailMap::fit(&mut v, 1e-9);
        for x in [5_000.0, 50_000.0, 90_000.0, 96_000.0] {
            let want = -(1.0 - x / f64::from(n)).ln();
            // Linear interpolation between knots a quarter decade apart.
            assert!(
                (map.score(x) - want).abs() < 0.05,
                "x {x}: {} vs {want}",
                map.score(x)
            );
        }
        assert_eq!(map.score(0.5), 0.0);
        assert!(map.score(f64::NAN).is_infinite());
        // Beyond the last knot: linear with the mean excess as scale.
        let (xn, zn) = (*map.x.last().unwrap(), *map.z.last().unwrap());
        assert!((map.score(xn + 3.0 * map.scale) - (zn + 3.0)).abs() < 1e-12);
        let mut last = 0.0;
        for i in 0..1000 {
            let z = map.score(f64::from(i) * 150.0);
            assert!(z >= last, "not monotone at {i}");
            last = z;
        }
    }

    #[test]
    fn noise_free_values_sit_on_the_floor_and_a_change_scores_high() {
        let mut v = vec![3e-9; 1000];
        let map = TailMap::fit(&mut v, 1e-6);
        assert_eq!(map.score(4e-8), 0.0);
        assert!(map.score(1e-3) > 900.0, "{}", map.score(1e-3));
    }

    #[test]
    fn detector_raises_above_the_threshold_and_clears_with_hysteresis() {
        let mut d = Detector::new(10.0);
        assert_eq!(d.step(9.9), Step::Hold);
        assert_eq!(d.step(12.0), Step::Raise);
        assert!((d.evidence() - 2.0).abs() < 1e-15);
        // Below κ, but not enough health yet to pay the evidence back: no chatter.
        assert_eq!(d.step(9.0), Step::Hold);
        assert_eq!(d.step(11.0), Step::Hold);
        assert_eq!(d.step(1e9), Step::Hold);
        assert_eq!(d.evidence(), 10.0);
        assert_eq!(d.step(f64::NAN), Step::Hold);
        // A noise-free healthy window (z = 0) clears at once from the cap.
        assert_eq!(d.step(0.0), Step::Clear);
        assert!(!d.active());
    }

    #[test]
    fn a_lower_clear_reference_keeps_one_alarm_and_never_raises_more() {
        // Scores hovering at κ = 10 (a fault at the edge of detection), then healthy.
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let scores: Vec<f64> = (0..400)
            .map(|t| {
                let base = if t < 300 { 10.0 } else { 1.0 };
                base + rng.random_range(-3.0..3.0)
            })
            .collect();
        let raises = |mut d: Detector| {
            let mut ks = Vec::new();
            let mut cleared = None;
            for (t, &z) in scores.iter().enumerate() {
                match d.step(z) {
                    Step::Raise => ks.push(t),
                    Step::Clear => cleared = Some(t),
                    Step::Hold => {}
                }
            }
            (ks, cleared)
        };
        let (old, _) = raises(Detector::new(10.0));
        let (new, cleared) = raises(Detector::with_clear_reference(10.0, 5.0));
        assert!(old.len() > 10, "κ_c = κ chatters: {old:?}");
        assert_eq!(new.len(), 1, "one alarm: {new:?}");
        assert!(new.iter().all(|t| old.contains(t)), "raises a subset");
        // Healthy from 300: drift 1 − 5 = −4 per window pays back the cap κ = 10 in 3.
        let cleared = cleared.expect("cleared once healthy");
        assert!((300..306).contains(&cleared), "cleared at {cleared}");
        // A raise by a window just above κ is not cleared by the next one just below
        // κ_c: the raise starts at the cap, which takes κ of health evidence to pay back.
        let mut d = Detector::with_clear_reference(10.0, 5.0);
        assert_eq!(d.step(10.1), Step::Raise);
        assert_eq!(d.evidence(), 10.0);
        assert_eq!(d.step(4.9), Step::Hold);
        assert_eq!(d.step(0.0), Step::Hold, "0.1 + 5 of the 10 paid back");
        assert_eq!(d.step(0.0), Step::Clear);
        // With κ_c = κ (and in the calibration) S starts at z − κ: cleared at once.
        let mut d = Detector::new(10.0);
        assert_eq!(d.step(10.1), Step::Raise);
        assert_eq!(d.step(9.9), Step::Clear);
        // Out of range: κ itself.
        assert_eq!(
            Detector::with_clear_reference(10.0, 0.0).clear_reference(),
            10.0
        );
        assert_eq!(
            Detector::with_clear_reference(10.0, 11.0).clear_reference(),
            10.0
        );
    }

    #[test]
    fn threshold_extrapolation_recovers_iid_exponential_scores() {
        // i.i.d. Exp(1) scores: an episode at level κ starts with P(z > κ) = e^(−κ) per
        // sample, so ARL₀(κ) ≈ e^κ and κ(ARL₀) ≈ ln ARL₀. The calibration sees 2e5
        // samples and extrapolates to 1e6.
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let scores: Vec<f64> = (0..200_000)
            .map(|_| -(1.0 - rng.random::<f64>()).ln())
            .collect();
        let mut sorted = scores.clone();
        sorted.sort_by(f64::total_cmp);
        let base = sorted[(BASE_QUANTILE * sorted.len() as f64) as usize];
        let mut maxima = Vec::new();
        episode_maxima(&scores, base, &mut maxima);
        let max = *sorted.last().unwrap();
        let (kappa, theta) = extrapolate_threshold(&mut maxima, scores.len(), 1e6, base, max);
        let theta = theta.unwrap();
        // θ̂ from 200 maxima: ±7 % (1/√200), reported at its lower limit, 0.86 θ̂; κ
        // then sits up to ~2 above ln 1e6 = 13.8 (conservative), never below it by more
        // than the noise.
        assert!((theta - 0.861).abs() < 0.2, "theta {theta}");
        let want = 1e6f64.ln();
        assert!(kappa > want - 0.7 && kappa < want + 2.5, "kappa {kappa}");
    }

    #[test]
    fn too_few_episodes_fall_back_above_every_healthy_score() {
        let mut maxima = vec![];
        let (kappa, theta) = extrapolate_threshold(&mut maxima, 100_000, 1e6, 0.0, 0.0);
        assert!(theta.is_none());
        assert!((kappa - (10f64.ln() + 1.0)).abs() < 1e-12);
    }

    #[test]
    fn directional_statistic_is_the_largest_whitened_projection() {
        let d = Directional {
            mean: vec![1.0, 0.0],
            weights: vec![vec![1.0, 0.0], vec![0.0, -2.0]],
        };
        assert_eq!(d.statistic([1.0, 0.0].into_iter()), 0.0);
        assert_eq!(d.statistic([4.0, 1.0].into_iter()), 3.0);
        assert_eq!(d.statistic([1.5, 1.0].into_iter()), 2.0);
    }
}
