//! markov-fdi: fault detection, isolation and sizing for linear dynamical systems from
//! re-identified Markov parameters (Manikandan & Devarajan; Moonen et al.).
//!
//! A sample travels one way through the numeric core:
//!
//! ```text
//! samples ──► ident::SlidingIdentifier ──► model::Markov ──► residue ──► estimator
//!            (ring of T + 1, G = H Hᵀ slid;   (h_k = C A^(k-1) B)  (vs nominal)  (detect,
//!             tracked subspace, or the batch                                    isolate, δ)
//!             Identifier: block Hankel, SVD
//!             intersection → A, B, C, D)
//! ```
//!
//! - [`model`]: the state-space model, simulation, Markov parameters, eigenvalues.
//! - [`fault`]: named fault directions δ·E on A, B or C and the stable fault interval.
//! - [`excitation`]: seeded uniform, Gaussian and PRBS inputs.
//! - [`sim`]: a simulated plant with noise and a fault schedule.
//! - [`window`]: the per-plant sliding window of the last T samples.
//! - [`ident`]: the Moonen SVD intersection identification, allocation-free per sample:
//!   the batch [`Identifier`] of one window, and the [`SlidingIdentifier`] of a stream
//!   (tracked subspace of H Hᵀ, cost flat in the window length, batch fallback).
//! - [`residue`]: R_k = h_k(nominal) − h_k(identified).
//! - [`nn`]: the paper's K:10:1 network, trained by Levenberg–Marquardt.
//! - [`data`]: parsing recorded data files; [`config`]: the TOML configuration.
//! - [`fit`]: held-out validation (simulation fit, VAF).
//! - [`linalg`]: the small in-place kernels (Householder, one-sided Jacobi SVD; the
//!   tracked path's column-major products, Gram–Schmidt, Cholesky).
//!
//! - [`estimator`]: the per-sample path: features, model-based fit, isolation,
//!   detection, the per-plant Estimator, and the model file schema it reads.
//! - [`training`]: the SBT sweep, network training and threshold calibration that write
//!   the model file.
//! - [`service`]: the zenoh shell — simulated plants and the diagnosis service.
//!
//! Everything but [`service`] is synchronous and does no I/O; the binary adds the CLI.

#![warn(missing_docs)]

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
pub mod residue;
pub mod service;
pub mod sim;
pub mod training;
pub mod window;

pub use error::{DataError, IdentError, ModelError};
pub use ident::{IdentReport, IdentSettings, Identification, Identifier, Order, SlidingIdentifier};
pub use model::{Markov, StateSpace};
pub use window::{Samples, Window};
