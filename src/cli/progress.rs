//! `train`'s progress on stderr: one bar per stage with its count and an ETA from the
//! stage's own rate (drawn by `indicatif`, only on a terminal), and one line per finished
//! stage with its count and time (always, unless `--quiet`: in pipes and CI those lines
//! say where the time went).

use std::io::IsTerminal;
use std::sync::Mutex;
use std::time::Instant;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use markov_fdi::numeric::nn::EpochRecord;
use markov_fdi::offline::training::progress::{Progress, Stage};

/// `  {stage (unit)} [#####.....] done/total  elapsed, ETA  {msg}`, 30 cells wide.
const TEMPLATE: &str =
    "  {prefix:27} [{bar:30}] {pos:>7}/{len:7} {elapsed:>4}, ETA {eta:>4}  {wide_msg}";

/// The running stage.
struct Running {
    stage: Stage,
    total: u64,
    note: Option<String>,
    bar: ProgressBar,
    started: Instant,
}

/// The stage bars of one `train` run.
pub struct StageBars {
    quiet: bool,
    draw: bool,
    style: ProgressStyle,
    running: Mutex<Option<Running>>,
}

impl StageBars {
    /// Bars drawn when stderr is a terminal; nothing at all when `quiet`.
    pub fn new(quiet: bool) -> Self {
        Self {
            quiet,
            draw: !quiet && std::io::stderr().is_terminal(),
            // Invariant: TEMPLATE is a constant (parsed by the test below).
            style: ProgressStyle::with_template(TEMPLATE)
                .expect("the progress template is valid")
                .progress_chars("#."),
            running: Mutex::new(None),
        }
    }

    /// `f` on the running stage, if one is (a poisoned lock is a panicked worker: its
    /// stage is still the one to report on).
    fn with_running(&self, f: impl FnOnce(&mut Running)) {
        if let Some(r) = self
            .running
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .as_mut()
        {
            f(r);
        }
    }

    /// End the running stage: its bar is cleared and its line printed.
    pub fn finish(&self) {
        let mut running = self.running.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(r) = running.take() {
            // What ran (finishing sets the position to the total): a stage may stop
            // before its total, and say why in its note.
            let done = r.bar.position();
            r.bar.finish_and_clear();
            if !self.quiet {
                let count = if done < r.total {
                    format!("{done} of {}", r.total)
                } else {
                    r.total.to_string()
                };
                eprintln!(
                    "{}: {count} {} in {:.1} s{}",
                    r.stage.name(),
                    r.stage.unit(),
                    r.started.elapsed().as_secs_f64(),
                    r.note.map_or(String::new(), |n| format!(" ({n})"))
                );
            }
        }
    }
}

impl Progress for StageBars {
    fn stage(&self, stage: Stage, total: u64) {
        self.finish();
        let target = if self.draw {
            ProgressDrawTarget::stderr()
        } else {
            ProgressDrawTarget::hidden()
        };
        let bar = ProgressBar::with_draw_target(Some(total), target)
            .with_style(self.style.clone())
            .with_prefix(format!("{} ({})", stage.name(), stage.unit()));
        *self.running.lock().unwrap_or_else(|p| p.into_inner()) = Some(Running {
            stage,
            total,
            note: None,
            bar,
            started: Instant::now(),
        });
    }

    fn advance(&self, n: u64) {
        self.with_running(|r| r.bar.inc(n));
    }

    fn note(&self, text: String) {
        self.with_running(|r| r.note = Some(text));
    }

    fn epoch(&self, direction: &str, rec: &EpochRecord) {
        if !self.draw {
            return;
        }
        let val = rec
            .val_mse
            .map_or(String::new(), |v| format!("  val {v:.2e}"));
        self.with_running(|r| {
            r.bar.set_message(format!(
                "{direction} epoch {}: mse {:.2e}{val}",
                rec.epoch, rec.train_mse
            ));
        });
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
    fn stages_count_and_end() {
        let bars = StageBars::new(true);
        bars.stage(Stage::Sweep, 10);
        bars.advance(4);
        let pos = |b: &StageBars| {
            b.running
                .lock()
                .unwrap()
                .as_ref()
                .map(|r| (r.stage, r.bar.position()))
        };
        assert_eq!(pos(&bars), Some((Stage::Sweep, 4)));
        bars.stage(Stage::Networks, 2);
        assert_eq!(pos(&bars), Some((Stage::Networks, 0)));
        bars.finish();
        assert_eq!(pos(&bars), None);
        // Advancing with no stage running is a no-op.
        bars.advance(1);
    }
}
