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
//! The rooms, from the contract down:
//! - [`message`]: every payload on the bus, typed (`Serialize + Deserialize`, schema 1).
//! - [`service`]: the zenoh shell — diagnoser, simulated plants, the client library,
//!   sessions, keys, io decoding, counters, the load generator.
//! - [`training`]: the SBT sweep, network training and threshold calibration that write
//!   the model file.
//! - [`estimator`]: the per-sample path — features, model-based fit, isolation,
//!   detection, the per-plant Estimator — and the model file schema it reads.
//! - [`config`]: the validated TOML configuration; [`data`]: recorded data files;
//!   [`fit`]: held-out validation (simulation fit, VAF); [`commission`]: a config
//!   (model, operating point, gain directions, window) from a recorded healthy file.
//! - [`sim`]: a simulated plant with noise and a fault schedule; [`recorded`]: a data
//!   file played back as a plant, with synthetic sensor and actuator faults.
//! - [`ident`]: the Moonen SVD intersection identification, allocation-free per sample:
//!   the batch [`Identifier`] of one window, and the [`SlidingIdentifier`] of a stream
//!   (tracked subspace of H Hᵀ, cost flat in the window length, batch fallback).
//! - [`residue`]: R_k = h_k(nominal) − h_k(identified).
//! - [`fault`]: named fault directions δ·E on A, B or C and the stable fault interval.
//! - [`model`]: the state-space model, simulation, Markov parameters, eigenvalues, the
//!   paper's plant; [`window`]: the sliding window of the last T samples.
//! - [`nn`]: the paper's K:10:1 network, trained by Levenberg–Marquardt.
//! - [`report`]: figures (SVG) and a summary page of a recorded run.
//! - [`excitation`]: seeded uniform, Gaussian and PRBS inputs.
//! - [`linalg`]: the small in-place kernels (Householder, one-sided Jacobi SVD; the
//!   tracked path's column-major products, Gram–Schmidt, Cholesky).
//! - [`error`]: the typed errors of the numeric core.
//!
//! Everything but [`service`] is synchronous and does no I/O; the binary (`src/cli`)
//! adds the command line: arguments and printing.

#![warn(missing_docs)]

pub mod commission;
pub mod config;
pub mod data;
pub mod error;
pub mod estimator;
pub mod excitation;
pub mod fault;
pub mod fit;
pub mod ident;
pub mod linalg;
pub mod message;
pub mod model;
pub mod nn;
pub mod recorded;
pub mod report;
pub mod residue;
pub mod service;
pub mod sim;
pub mod training;
pub mod window;

pub use error::{DataError, IdentError, ModelError};
pub use ident::{IdentReport, IdentSettings, Identification, Identifier, Order, SlidingIdentifier};
pub use model::{Markov, StateSpace};
pub use window::{Samples, Window};
