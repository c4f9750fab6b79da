//! Fault estimation from identified Markov parameters: the Simulation-Before-Test sweep
//! ([`sbt`]), network training ([`train`]), the model-based fit per direction ([`fit`]),
//! detection thresholds ([`detect`]), the model file ([`model_file`]) and the per-sample
//! pipeline that makes the Estimate message ([`pipeline`]).

pub mod detect;
pub mod fit;
pub mod model_file;
pub mod pipeline;
pub mod sbt;
pub mod train;
