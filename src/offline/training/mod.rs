//! Offline training of a model file: the Simulation-Before-Test sweep ([`sbt`]), network
//! training and held-out evaluation per fault direction ([`train`]), and the calibration
//! of the detection thresholds ([`calibrate`]); [`progress`] is what they report while
//! they run (on the worker threads of [`crate::offline::parallel`]).
//!
//! Training builds what the per-sample path reads: it writes the
//! [`crate::estimator::model_file`] schema and calibrates through the functions of
//! [`crate::estimator::detect`]. The dependency runs one way: `training` imports
//! `estimator`, never the reverse.

pub mod calibrate;
pub mod progress;
pub mod sbt;
pub mod train;
