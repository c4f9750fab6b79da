//! The per-sample path of fault estimation, from identified Markov parameters to the
//! Estimate message: the network's input pattern ([`features`]), the model-based fit per
//! direction ([`fit`]) and its accumulation over an alarm ([`evidence`]), detection with calibrated thresholds ([`detect`]), the model file
//! schema it reads ([`model_file`]) and the per-plant [`pipeline`] that makes the
//! Estimate message. Training the model file is [`crate::offline::training`]'s job; nothing here
//! imports it.

pub mod detect;
pub mod evidence;
pub mod features;
pub mod fit;
pub mod model_file;
pub mod pipeline;
pub mod sequential;
