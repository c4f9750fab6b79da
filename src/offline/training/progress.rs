//! What `train` reports while it runs: each [`Stage`] is announced with the number of
//! units it will do (windows, networks or samples), then every unit done is counted, so a
//! front end can draw one bar per stage with an ETA measured from its own rate. Calls come
//! from the worker threads of [`crate::offline::parallel`]: implementations are `Sync`.

use crate::numeric::nn::EpochRecord;

/// The stages of [`crate::offline::training::train::train_model`], in order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// The SBT windows of every direction (training and held-out δ): one unit a window.
    Sweep,
    /// One network per direction: one unit a network.
    Networks,
    /// The per-window thresholds' independent healthy windows: one unit a window.
    Thresholds,
    /// The sequential rule's healthy streams (or the record's): one unit a sample.
    Sequential,
    /// A healthy record too short for the sequential rule, streamed for the fit's
    /// weights (the mean and spread of ĥ over its windows): one unit a sample.
    Reference,
    /// The isolation level's faulty windows: one unit a window.
    Isolation,
    /// The accumulated isolation levels' faulty streams: one unit a window.
    Accumulation,
}

impl Stage {
    /// A short name for output.
    pub fn name(self) -> &'static str {
        match self {
            Self::Sweep => "SBT sweep",
            Self::Networks => "networks",
            Self::Thresholds => "window thresholds",
            Self::Sequential => "sequential rule",
            Self::Reference => "record reference",
            Self::Isolation => "isolation level",
            Self::Accumulation => "accumulated isolation",
        }
    }

    /// What one unit of the stage is.
    pub fn unit(self) -> &'static str {
        match self {
            Self::Sweep | Self::Thresholds | Self::Isolation | Self::Accumulation => "windows",
            Self::Networks => "networks",
            Self::Sequential | Self::Reference => "samples",
        }
    }
}

/// Receives `train`'s progress. Every method has an empty default.
pub trait Progress: Sync {
    /// `stage` begins and will do `total` units.
    fn stage(&self, _stage: Stage, _total: u64) {}
    /// `n` more units of the current stage are done.
    fn advance(&self, _n: u64) {}
    /// An epoch of `direction`'s network (directions train side by side).
    fn epoch(&self, _direction: &str, _record: &EpochRecord) {}
    /// How the current stage goes about its work, when that depends on the plant (e.g.
    /// which path identified the threshold windows).
    fn note(&self, _text: String) {}
}

/// Reports nothing.
#[derive(Debug, Clone, Copy, Default)]
pub struct Silent;

impl Progress for Silent {}

/// Passes only the epochs on, to a closure (what [`crate::offline::training::train::train_model`]
/// takes).
pub(crate) struct Epochs<F>(pub(crate) F);

impl<F: Fn(&str, &EpochRecord) + Sync> Progress for Epochs<F> {
    fn epoch(&self, direction: &str, record: &EpochRecord) {
        (self.0)(direction, record);
    }
}
