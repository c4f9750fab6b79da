//! A one-line progress bar on stderr while a network trains (only on a terminal; in
//! pipes and CI the per-direction summary lines are enough).

use std::io::{IsTerminal, Write};

use markov_fdi::nn::EpochRecord;

/// Draws `[#####.....] epoch e/max  mse …` in place.
pub struct Progress {
    enabled: bool,
    max_epochs: usize,
    last_drawn: usize,
}

impl Progress {
    /// A bar for up to `max_epochs`; silent unless stderr is a terminal and not `quiet`.
    pub fn new(max_epochs: usize, quiet: bool) -> Self {
        Self {
            enabled: !quiet && std::io::stderr().is_terminal(),
            max_epochs: max_epochs.max(1),
            last_drawn: usize::MAX,
        }
    }

    /// Redraw for one epoch.
    pub fn update(&mut self, name: &str, rec: &EpochRecord) {
        if !self.enabled || rec.epoch == self.last_drawn {
            return;
        }
        self.last_drawn = rec.epoch;
        const WIDTH: usize = 30;
        let filled = (rec.epoch * WIDTH / self.max_epochs).min(WIDTH);
        let val = rec
            .val_mse
            .map_or(String::new(), |v| format!("  val {v:.2e}"));
        let mut err = std::io::stderr().lock();
        let _ = write!(
            err,
            "\r  {name} [{}{}] epoch {:>4}/{}  mse {:.2e}{val}  mu {:.0e}   ",
            "#".repeat(filled),
            ".".repeat(WIDTH - filled),
            rec.epoch,
            self.max_epochs,
            rec.train_mse,
            rec.mu
        );
        let _ = err.flush();
    }

    /// End the bar's line.
    pub fn finish(&mut self) {
        if self.enabled && self.last_drawn != usize::MAX {
            eprintln!();
        }
        self.last_drawn = usize::MAX;
    }
}
