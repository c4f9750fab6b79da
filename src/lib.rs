//! markov-fdi: fault detection, isolation and sizing for linear dynamical systems from
//! re-identified Markov parameters (Manikandan & Devarajan; Moonen et al.).
//!
//! A sample's way through the program, bus to bus:
//!
//! ```text
//!  zenoh bus                                                               zenoh bus
//!  <prefix>/<plant>/io                                      <prefix>/<plant>/estimate
//!  message::IoSample (or a batch)                           message::Estimate
//!       │                                                   <prefix>/<plant>/alarm
//!       ▼                                                   message::Alarm
//!  service::diagnoser ─ router: the zenoh callback finds        ▲
//!       │               the plant, hands the payload to         │
//!       │               its worker thread (bounded queue)       │
//!       ▼                                                       │
//!  service::wire ────── decode into reused buffers              │
//!       │                                                       │
//!       ▼                                                       │
//!  estimator::pipeline::Estimator::push ────────────────────────┘
//!       │  ident::SlidingIdentifier  window of T + 1 samples, G = H Hᵀ slid, tracked
//!       │                            subspace (or the batch ident::Identifier: block
//!       │                            Hankel, SVD intersection) → A, B, C, D
//!       │  model::Markov             h_k = C A^(k−1) B
//!       │  residue                   R_k = h_k(nominal) − ĥ_k
//!       │  estimator::detect         healthy / transient / faulty
//!       │  estimator::sequential     window score, CUSUM raise / update / clear
//!       │  estimator::fit            δ̂ per direction by Levenberg–Marquardt; isolation
//!       │  nn::Mlp                   δ̂ of the paper's network (estimator::features)
//!       ▼
//!  the Estimate, encoded on the worker and published
//!
//!  offline:  training::{sbt, train, calibrate} ──► estimator::model_file::FaultModel
//!            (config::Config, sim::Plant)          (JSON) ──► Estimator::new
//!  users:    service::client (inject, watch, status) ◄── bus ──► service::plant
//!  restarts: a plant that comes mid-stream is held; the diagnoser asks
//!            <prefix>/<plant>/history for the samples its window lacks
//! ```
//!
//! (`ident`, `model`, `residue`, `nn` and `sim` live in [`numeric`]; `training` in
//! [`offline`].)
//!
//! The folders of `src/`, each importing only from those before it (the crate's file
//! graph has no circle):
//! - [`numeric`]: the pure numeric core, synchronous, no I/O, allocation-free per
//!   sample — identification ([`Identifier`], [`SlidingIdentifier`]), state-space models
//!   and Markov parameters, residues, fault directions, the paper's network, simulated
//!   plants, excitation, the small linear-algebra kernels and their typed errors.
//! - [`message`]: every payload on the bus, typed (`Serialize + Deserialize`, schema 1).
//! - [`config`]: the validated TOML configuration of a plant and its diagnosis.
//! - [`estimator`]: the per-sample diagnosis of one plant — features, model-based fit,
//!   isolation, detection, the sequential rule, the Estimator — and the model file it
//!   reads.
//! - [`offline`]: the tools that run before and after the service — data files,
//!   held-out validation, commissioning a recorded plant, training (SBT sweep, network,
//!   calibration), recorded plants played back, and the report of a recorded run.
//! - [`service`]: the zenoh shell — diagnoser, simulated and recorded plants, the client
//!   library, sessions, keys, io decoding, counters, the dashboard and the load
//!   generator.
//!
//! Everything but [`service`] is synchronous and does no network I/O; the binary
//! (`src/cli`) adds the command line: arguments and printing.

#![warn(missing_docs)]

pub mod config;
pub mod estimator;
pub mod message;
pub mod numeric;
pub mod offline;
pub mod service;

pub use numeric::error::{DataError, IdentError, ModelError};
pub use numeric::ident::{
    IdentReport, IdentSettings, Identification, Identifier, Order, SlidingIdentifier,
};
pub use numeric::model::{Markov, StateSpace};
pub use numeric::window::{Samples, Window};
