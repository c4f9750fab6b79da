//! The commissioned configuration as commented TOML ([`Commissioning::to_toml`]).
//!
//! Written by hand, one function per table, not with `toml_edit`: the file is written
//! once, fresh (nothing to edit in place, so the crate's comment-keeping round trip buys
//! nothing), its comments sit between and after keys where a document built through
//! `toml_edit`'s decor API takes as many lines as the `format!` below, and validity is
//! checked where it matters: [`Commissioning::config`] parses the text back with
//! [`Config::from_toml`] (the CLI refuses to write a file that does not load, and the
//! tests load it). The one value that comes from a user, the plant name, is written by
//! the `toml` crate's own encoder, so its escaping is TOML's. Measured for the choice
//! (clean release builds of a scratch binary that writes and reads a small document,
//! `cargo build --release --timings`, this 2-core machine): adding `toml_edit` 0.25 with
//! `display` costs ≈ 2.4 s more CPU (toml_edit's own unit ≈ 6 s of wall time under
//! load) and 117 KiB of binary (759 160 → 875 824 bytes); it is in the tree today only
//! as a proc-macro dependency of zenoh, built for the host with `parse` alone, so none
//! of that is shared.

use nalgebra::DMatrix;

use super::{Commissioning, MARKOV, WindowOption};
use crate::config::ACCUMULATION_WINDOWS;
use crate::config::{Config, MIN_CALIBRATION_SAMPLES};
use crate::numeric::ident::Method;

fn fmt_row(v: &[f64]) -> String {
    let items: Vec<String> = v.iter().map(|x| format!("{x:?}")).collect();
    format!("[{}]", items.join(", "))
}

fn fmt_matrix(a: &DMatrix<f64>) -> String {
    let rows: Vec<String> = (0..a.nrows())
        .map(|r| fmt_row(&a.row(r).iter().copied().collect::<Vec<_>>()))
        .collect();
    format!("[{}]", rows.join(", "))
}

/// A TOML string literal of `s` (the `toml` crate's encoder: TOML's escaping).
fn fmt_str(s: &str) -> String {
    toml::Value::String(s.to_owned()).to_string()
}

impl Commissioning {
    /// The configuration file (commented TOML); [`Config::from_toml`] accepts it.
    pub fn to_toml(&self) -> String {
        [
            self.header(),
            self.plant_table(),
            self.fault_tables(),
            self.identification_table(),
            self.simulation_tables(),
            self.detection_table(),
        ]
        .concat()
    }

    /// The opening comments: where the data came from and how well the model fits.
    fn header(&self) -> String {
        let mut o = String::new();
        o += "# markov-fdi configuration written by `markov-fdi commission` from recorded healthy data.\n";
        o += &format!(
            "# {} samples; the first {} identified the model, the last {} validated it.\n",
            self.samples,
            self.identification_samples,
            self.samples - self.identification_samples
        );
        o += "# The model is linear time-invariant around the operating point below: the diagnoser\n";
        o += "# must see samples with these means removed (`replay` removes them; see README).\n";
        let vaf: Vec<f64> = self.vaf.iter().map(|v| (v * 10.0).round() / 10.0).collect();
        o += &format!("# Held-out fit (VAF %, per output): {}\n", fmt_row(&vaf));
        o += &format!(
            "# Output noise (std of the held-out residual, per output): {}\n\n",
            fmt_row(&self.noise_std)
        );
        o += "seed = 0\n\n";
        o
    }

    /// `[plant]`: the nominal model and the operating point.
    fn plant_table(&self) -> String {
        let mut o = String::from("[plant]\n");
        o += &format!("name = {}\n", fmt_str(&self.settings.name));
        o += &format!("# order n = {} (held-out choice)\n", self.model.n_states());
        o += &format!("a = {}\n", fmt_matrix(self.model.a()));
        o += &format!("b = {}\n", fmt_matrix(self.model.b()));
        o += &format!("c = {}\n", fmt_matrix(self.model.c()));
        o += &format!("d = {}\n", fmt_matrix(self.model.d()));
        o += "# Operating point: channel means of the record, removed before identification.\n";
        o += &format!("input_offset = {}\n", fmt_row(&self.input_mean));
        o += &format!("output_offset = {}\n\n", fmt_row(&self.output_mean));
        o
    }

    /// One `[[fault]]` per kept direction, after a comment per dropped one.
    fn fault_tables(&self) -> String {
        let (lo, hi) = self.settings.delta_range;
        let mut o = String::new();
        o += "# Fault directions: delta adds delta * e to the target matrix. e = a column of B\n";
        o += "# (or a row of C) of the nominal model, so B's column (C's row) is scaled by 1 + delta.\n";
        for (name, r) in &self.dropped {
            o += &format!(
                "# {name} left out: the chosen window resolves only gain changes of {r:.3} along it\n"
            );
        }
        for f in &self.faults {
            o += &format!(
                "[[fault]]\n# {}\nname = {}\ntarget = {}\n",
                f.meaning,
                fmt_str(&f.name),
                fmt_str(f.target)
            );
            o += &format!("e = {}\n", fmt_matrix(&f.e));
            o += &format!("interval = [{lo:?}, {hi:?}]\n\n");
        }
        o
    }

    /// `[identification]`, with the window trade-off as comments.
    fn identification_table(&self) -> String {
        let t = self.columns + 2 * self.block_rows - 1;
        let rate = self.settings.rate_hz.map_or(String::new(), |r| {
            format!(" ({:.3} s at {r} Hz)", t as f64 / r)
        });
        let mut o = String::from("[identification]\n");
        o += &format!(
            "block_rows = {}                   # i, from the order\n",
            self.block_rows
        );
        o += &format!(
            "columns = {}                     # j: window T = {t} samples{rate}\n",
            self.columns
        );
        o += "# j trade-off measured on the record's healthy windows (resolvable delta per direction\n";
        o += "# = 3 x RMS of the linearised least-squares delta <h - h_nominal, g> / |g|^2, g =\n";
        o += "# dh/ddelta: the smallest gain change along it one window shows; first the worst of those\n";
        o += "# inside the delta range, then each direction's):\n";
        for w in &self.windows {
            o += &format!(
                "#   j = {:4}  T = {:4}  windows {:5}  residue RMS {:.3e}  resolvable delta {:.3}  ({})\n",
                w.columns,
                w.window_samples,
                w.windows,
                w.residue_rms,
                w.resolvable_delta,
                self.per_direction(w)
            );
        }
        o += &format!("order = {}\n", self.model.n_states());
        o += &format!("markov = {MARKOV}\n");
        if self.settings.method == Method::PoMoesp {
            o += "method = \"po_moesp\"                # commission --method po-moesp: the nominal model and every window\n";
        }
        o += "path = \"tracked\"\n\n";
        o
    }

    /// `[excitation]`, `[noise]` and `[training]`: the simulated plant from the record.
    fn simulation_tables(&self) -> String {
        let noise = self.noise_std.iter().copied().fold(0.0, f64::max);
        let per_output = format!("{:?}", self.noise_std);
        let ustd = self.input_std.iter().copied().fold(0.0, f64::max);
        let mut o = String::new();
        o += "# Simulated plant for `train` (calibration) and `simulate`: Gaussian inputs of the\n";
        o += "# record's input std (a single std: the largest over inputs), output noise of each\n";
        o += "# output's held-out residual std (output_std; measurement_std is the largest).\n";
        o += "# `train --calibration-data` calibrates the sequential rule on the record's own\n";
        o += "# windows instead where the record is long enough.\n";
        o += &format!("[excitation]\nkind = \"gaussian\"\nmean = 0.0\nstd = {ustd:?}\n\n");
        o += &format!(
            "[noise]\nprocess_std = 0.0\nmeasurement_std = {noise:?}\noutput_std = {per_output}\n\n"
        );
        o += "[training]\npoints = 100\nheldout_points = 50\n";
        o += &format!(
            "measurement_std = {noise:?}       # SBT windows carry the measured noise\n\
             output_std = {per_output}\n\n"
        );
        o
    }

    /// `name figure, …` of one window option, every proposed direction.
    pub fn per_direction(&self, w: &WindowOption) -> String {
        self.proposed
            .iter()
            .zip(&w.resolvable)
            .map(|(n, r)| format!("{n} {r:.3}"))
            .collect::<Vec<_>>()
            .join(", ")
    }

    /// The written text parsed back: the check that the file is valid.
    ///
    /// # Errors
    /// The [`crate::config::ConfigError`] of an invalid file (a bug).
    pub fn config(&self) -> Result<Config, crate::config::ConfigError> {
        Config::from_toml(&self.to_toml())
    }
}

/// Wall time `train`'s simulated sequential calibration is sized to (the other stages
/// identify each window once, on the batch path, and take seconds).
pub const SEQUENTIAL_BUDGET_SECONDS: f64 = 40.0;

/// Most samples of the simulated sequential calibration commission asks for (the paper
/// plant's window identifies in microseconds: its calibration is then this).
pub const MAX_SEQUENTIAL_SAMPLES: usize = 200_000;

/// `calibration_samples` for a window identified in `seconds_per_window` on `threads`
/// threads: what fits in [`SEQUENTIAL_BUDGET_SECONDS`], in thousands, between
/// [`MIN_CALIBRATION_SAMPLES`] and [`MAX_SEQUENTIAL_SAMPLES`].
pub fn sequential_samples(seconds_per_window: f64, threads: usize) -> usize {
    let fit = SEQUENTIAL_BUDGET_SECONDS * threads as f64 / seconds_per_window;
    let fit = if fit.is_finite() {
        fit as usize / 1000 * 1000
    } else {
        MAX_SEQUENTIAL_SAMPLES
    };
    fit.clamp(MIN_CALIBRATION_SAMPLES, MAX_SEQUENTIAL_SAMPLES)
}

/// Wall time `train`'s accumulated isolation streams are sized to.
pub const ACCUMULATION_BUDGET_SECONDS: f64 = 40.0;

/// Fewest calibration streams in all (every direction) for the accumulated levels to
/// have a chance at a 1 % bound: the bound needs 300 decisions, and not every stream
/// decides.
pub const MIN_ACCUMULATION_STREAMS: usize = 600;

/// `isolation_streams` per direction for `directions` directions and a window identified
/// in `seconds_per_window` on `threads` threads: what fits in
/// [`ACCUMULATION_BUDGET_SECONDS`], at most 200 (the default; more with fewer than three
/// directions, up to what [`MIN_ACCUMULATION_STREAMS`] needs); 0 (no accumulated levels:
/// the one-window rule isolates) when that is fewer than [`MIN_ACCUMULATION_STREAMS`]
/// in all, which could not show a 1 % wrong rate at 95 % confidence anyway.
pub fn accumulation_streams(seconds_per_window: f64, threads: usize, directions: usize) -> usize {
    let per_stream = seconds_per_window * ACCUMULATION_WINDOWS as f64 * directions.max(1) as f64;
    let fit = ACCUMULATION_BUDGET_SECONDS * threads as f64 / per_stream;
    // At most 200 a direction, or what the minimum needs with few directions.
    let cap = 200.max(MIN_ACCUMULATION_STREAMS.div_ceil(directions.max(1)));
    let fit = if fit.is_finite() {
        (fit as usize).min(cap)
    } else {
        cap
    };
    if fit * directions.max(1) < MIN_ACCUMULATION_STREAMS {
        0
    } else {
        fit
    }
}

impl Commissioning {
    /// `[detection]`: the sequential rule and its calibration, sized to what the chosen
    /// window costs here.
    fn detection_table(&self) -> String {
        let seconds = self
            .windows
            .iter()
            .find(|w| w.columns == self.columns)
            .map_or(0.0, |w| w.seconds_per_window);
        let threads = crate::offline::parallel::workers();
        let samples = sequential_samples(seconds, threads);
        let mut o = String::new();
        o += "[detection]\nrule = \"sequential\"\n";
        o += "# an active alarm clears against the healthy base level, not the raise threshold:\n";
        o += "# one alarm per fault episode for a fault scoring near the threshold (README)\n";
        o += "clear_reference = \"base\"\n";
        o += "mean_samples_between_false_alarms = 1e4\n";
        o += &format!(
            "# simulated healthy samples of the sequential rule: about {SEQUENTIAL_BUDGET_SECONDS:.0} s \
             of tracked windows\n# ({:.3} ms each here) on {threads} threads, between \
             {MIN_CALIBRATION_SAMPLES} and {MAX_SEQUENTIAL_SAMPLES}\n",
            seconds * 1e3
        );
        o += &format!("calibration_samples = {samples}\n");
        o += "# per-window level (also tells transient from faulty inside an alarm): 1000\n";
        o += "# independent windows, each identified once on the batch path\n";
        o += "false_alarm = 1e-2\ncalibration_windows = 1000\nseed = 7\n";
        let streams = accumulation_streams(seconds, threads, self.faults.len());
        o += &format!(
            "# faulty streams per direction of {ACCUMULATION_WINDOWS} windows for the levels of \
             an alarm's\n# accumulated isolation: about {ACCUMULATION_BUDGET_SECONDS:.0} s here, \
             at most 200 (300 with two\n# directions); 0 where that is fewer than {MIN_ACCUMULATION_STREAMS} in all, too few for a\n# 1 % bound (the one-window rule \
             isolates)\nisolation_streams = {streams}\n"
        );
        o
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accumulation_streams_fit_the_budget_within_bounds() {
        assert_eq!(accumulation_streams(1e-5, 2, 4), 200);
        // 2 ms a window, 4 directions: 40 × 2 / (0.2 × 4) = 100 a direction, 400 in all.
        assert_eq!(accumulation_streams(2e-3, 2, 4), 0);
        assert_eq!(accumulation_streams(1e-3, 2, 4), 200);
        // Evaporator: 6 directions, 4.5 ms a window: 29 a direction, 174 in all: none.
        assert_eq!(accumulation_streams(4.5e-3, 2, 6), 0);
        assert_eq!(accumulation_streams(0.1, 1, 9), 0);
        assert_eq!(accumulation_streams(0.0, 2, 3), 200);
        // Two directions (cstr, ~0.15 ms a window): 300 each.
        assert_eq!(accumulation_streams(1.5e-4, 2, 2), 300);
    }

    #[test]
    fn sequential_samples_fit_the_budget_within_bounds() {
        // The paper plant (~10 µs a window): the most.
        assert_eq!(sequential_samples(1e-5, 2), MAX_SEQUENTIAL_SAMPLES);
        // Evaporator-sized windows (~4 ms): 40 s × 2 threads / 4 ms = 20 000.
        assert_eq!(sequential_samples(4e-3, 2), 20_000);
        assert_eq!(sequential_samples(2e-3, 2), 40_000);
        // Slower still: never fewer than the rule needs.
        assert_eq!(sequential_samples(0.1, 1), MIN_CALIBRATION_SAMPLES);
        // No measured cost (no window chosen): the most.
        assert_eq!(sequential_samples(0.0, 2), MAX_SEQUENTIAL_SAMPLES);
    }
}
