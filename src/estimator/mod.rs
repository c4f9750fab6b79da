//! Fault estimation from identified Markov parameters: the model-based fit per direction
//! ([`fit`]).

pub mod fit;
