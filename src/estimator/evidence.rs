//! The evidence of an active alarm, accumulated over its faulty windows: the ssr of
//! every direction summed (the accumulated isolation), and the mean δ̂ with a standard
//! error that falls as the windows cover more samples.
//!
//! # The overlap factor
//!
//! Consecutive windows share all but one sample, so c windows of T samples hold the
//! information of T + c − 1 samples, not of c windows. Modelling a window's δ̂ as the
//! mean of its T samples' contributions (independent, equal variance), the mean of c
//! consecutive windows weighs sample s by n_s / (cT), n_s the windows holding it: with
//! a = min(c, T) and b = max(c, T), n_s ramps 1..a−1 at both ends and is a on the b − a + 1
//! samples between, so
//!
//! ```text
//! Var(mean of c windows) / Var(one window) = R(c) = Σ n_s² / (c² T),
//! Σ n_s² = (b − a + 1) a² + (a − 1) a (2a − 1) / 3
//! ```
//!
//! R(1) = 1, R(T) ≈ 2/3, and R(c) ≈ T/c for c ≫ T (c/T independent windows). The
//! accumulated standard error is √(R(c) · mean stderr²).
//!
//! The accumulated isolation compares Σ ssr across directions: a ratio, so the
//! overlap scales both sums alike; what the overlap changes is how far the margin can be
//! trusted at a given c, which is why its level is calibrated per count of windows on
//! simulated faulty streams ([`crate::offline::training::calibrate::accumulated_levels`]).

use super::fit::{DirectionFit, isolate_sums};

/// R(c): the variance of the mean of c consecutive windows of T samples relative to one
/// window's (module doc); 1 for c ≤ 1 or T = 0.
pub fn overlap_factor(c: u64, t: usize) -> f64 {
    if c <= 1 || t == 0 {
        return 1.0;
    }
    let (c, t) = (c as f64, t as f64);
    let (a, b) = (c.min(t), c.max(t));
    let sum = (b - a + 1.0) * a * a + (a - 1.0) * a * (2.0 * a - 1.0) / 3.0;
    sum / (c * c * t)
}

/// What the accumulated evidence says.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Accumulated {
    /// The direction of smallest summed ssr.
    pub winner: usize,
    /// √(Σ ssr runner-up / Σ ssr winner) (None with one direction).
    pub margin: Option<f64>,
    /// The winner's mean δ̂ over the windows.
    pub delta: f64,
    /// Its standard error (module doc).
    pub stderr: f64,
    /// Windows accumulated.
    pub windows: u64,
}

/// The sums of an alarm's faulty windows, in buffers allocated once.
#[derive(Debug, Clone)]
pub struct Evidence {
    ssr: Vec<f64>,
    delta: Vec<f64>,
    variance: Vec<f64>,
    windows: u64,
    window_len: usize,
}

impl Evidence {
    /// Empty evidence for `directions` directions and windows of `window_len` samples.
    pub fn new(directions: usize, window_len: usize) -> Self {
        Self {
            ssr: vec![0.0; directions],
            delta: vec![0.0; directions],
            variance: vec![0.0; directions],
            windows: 0,
            window_len,
        }
    }

    /// Forget everything (the alarm is over).
    pub fn clear(&mut self) {
        self.ssr.fill(0.0);
        self.delta.fill(0.0);
        self.variance.fill(0.0);
        self.windows = 0;
    }

    /// Windows accumulated.
    pub fn windows(&self) -> u64 {
        self.windows
    }

    /// Add one window's fits (one per direction); a window whose ssr is not a number
    /// for some direction is left out (the sums compare directions). A direction's
    /// infinite stderr (one that does not move h) makes its accumulated stderr infinite,
    /// as it should, without holding the others back.
    pub fn add(&mut self, fits: &[DirectionFit]) {
        let finite = fits.len() == self.ssr.len() && fits.iter().all(|f| f.ssr.is_finite());
        if !finite {
            return;
        }
        for (d, f) in fits.iter().enumerate() {
            self.ssr[d] += f.ssr;
            self.delta[d] += f.delta;
            self.variance[d] += f.stderr * f.stderr;
        }
        self.windows += 1;
    }

    /// The accumulated isolation and estimate (None before the first window).
    pub fn summary(&self) -> Option<Accumulated> {
        if self.windows == 0 {
            return None;
        }
        let iso = isolate_sums(&self.ssr);
        let c = self.windows as f64;
        let w = iso.winner;
        Some(Accumulated {
            winner: w,
            margin: iso.margin,
            delta: self.delta[w] / c,
            stderr: (overlap_factor(self.windows, self.window_len) * self.variance[w] / c).sqrt(),
            windows: self.windows,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_overlap_factor_counts_the_samples_the_windows_cover() {
        // Direct count of n_s for small cases.
        for t in [1usize, 3, 7, 20] {
            for c in 1u64..60 {
                let len = t + c as usize - 1;
                let sum: f64 = (0..len)
                    .map(|s| {
                        let n = (0..c as usize).filter(|&w| s >= w && s < w + t).count();
                        (n * n) as f64
                    })
                    .sum();
                let want = sum / ((c * c) as f64 * t as f64);
                let got = overlap_factor(c, t);
                assert!((got - want).abs() < 1e-12, "c {c} T {t}: {got} vs {want}");
            }
        }
        assert_eq!(overlap_factor(1, 100), 1.0);
        // Many windows: c/T independent ones.
        let r = overlap_factor(100_000, 100);
        assert!((r * 1000.0 - 1.0).abs() < 0.01, "{r}");
    }

    #[test]
    fn evidence_sums_the_windows_and_skips_non_numbers() {
        let fit = |delta: f64, stderr: f64, ssr: f64| DirectionFit {
            delta,
            stderr,
            ssr,
            iterations: 0,
            converged: true,
            grid: false,
        };
        let mut e = Evidence::new(2, 1);
        assert!(e.summary().is_none());
        e.add(&[fit(0.1, 0.2, 1.0), fit(0.5, 0.2, 4.0)]);
        e.add(&[fit(0.3, 0.2, 1.0), fit(0.5, 0.2, 12.0)]);
        e.add(&[fit(0.2, 0.2, f64::NAN), fit(0.5, 0.2, 12.0)]);
        let s = e.summary().unwrap();
        assert_eq!((s.winner, s.windows), (0, 2));
        assert!((s.margin.unwrap() - 8f64.sqrt()).abs() < 1e-12);
        assert!((s.delta - 0.2).abs() < 1e-12);
        // T = 1: windows are independent, R = 1/c.
        assert!((s.stderr - 0.2 / 2f64.sqrt()).abs() < 1e-12, "{s:?}");
        e.clear();
        assert!(e.summary().is_none());
    }
}
