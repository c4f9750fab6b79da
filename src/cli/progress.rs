//! A one-line progress bar on stderr while a network trains (only on a terminal; in
//! pipes and CI the per-direction summary lines are enough), drawn by `indicatif`.

use std::io::IsTerminal;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use markov_fdi::numeric::nn::EpochRecord;

/// `  {name} [#####.....] epoch e/max  mse …  val …  mu …`, 30 cells wide.
const TEMPLATE: &str = "  {prefix} [{bar:30}] epoch {pos:>4}/{len}  {msg}";

/// One bar per fault direction, redrawn in place.
pub struct Progress {
    enabled: bool,
    max_epochs: u64,
    style: ProgressStyle,
    bar: Option<ProgressBar>,
}

impl Progress {
    /// A bar for up to `max_epochs`; silent unless stderr is a terminal and not `quiet`.
    pub fn new(max_epochs: usize, quiet: bool) -> Self {
        Self {
            enabled: !quiet && std::io::stderr().is_terminal(),
            max_epochs: max_epochs.max(1) as u64,
            // Invariant: TEMPLATE is a constant (parsed by the test below).
            style: ProgressStyle::with_template(TEMPLATE)
                .expect("the progress template is valid")
                .progress_chars("#."),
            bar: None,
        }
    }

    /// Redraw for one epoch of direction `name`.
    pub fn update(&mut self, name: &str, rec: &EpochRecord) {
        if !self.enabled {
            return;
        }
        let bar = self.bar.get_or_insert_with(|| {
            let bar =
                ProgressBar::with_draw_target(Some(self.max_epochs), ProgressDrawTarget::stderr())
                    .with_style(self.style.clone())
                    .with_prefix(name.to_string());
            bar.set_position(0);
            bar
        });
        let val = rec
            .val_mse
            .map_or(String::new(), |v| format!("  val {v:.2e}"));
        bar.set_message(format!("mse {:.2e}{val}  mu {:.0e}", rec.train_mse, rec.mu));
        bar.set_position(rec.epoch as u64);
    }

    /// End the bar's line where it stands (the next [`Progress::update`] starts a new bar).
    pub fn finish(&mut self) {
        if let Some(bar) = self.bar.take() {
            bar.abandon();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn template_parses() {
        assert!(ProgressStyle::with_template(TEMPLATE).is_ok());
    }

    #[test]
    fn quiet_bar_draws_nothing() {
        let mut p = Progress::new(10, true);
        let rec = EpochRecord {
            epoch: 1,
            train_mse: 1e-3,
            val_mse: None,
            mu: 1e-3,
        };
        p.update("a_row1", &rec);
        assert!(p.bar.is_none());
        p.finish();
    }
}
