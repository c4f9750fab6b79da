//! The pure numeric core: what a window of samples becomes, with no I/O, no zenoh, no
//! configuration file — synchronous functions on buffers they own, allocation-free per
//! sample once the shapes are set. Everything else in the crate builds on these.
//!
//! - [`ident`]: the Moonen SVD intersection identification: the batch [`Identifier`] of
//!   one window and the [`SlidingIdentifier`] of a stream (tracked subspace of H Hᵀ,
//!   cost flat in the window length, batch fallback).
//! - [`model`]: the state-space model, simulation, Markov parameters, eigenvalues, the
//!   paper's plant; [`window`]: the sliding window of the last T samples.
//! - [`residue`]: R_k = h_k(nominal) − h_k(identified).
//! - [`fault`]: named fault directions δ·E on A, B or C and the stable fault interval.
//! - [`nn`]: the paper's K:10:1 network, trained by Levenberg–Marquardt.
//! - [`sim`]: a simulated plant with process and measurement noise and a fault
//!   schedule; [`excitation`]: seeded uniform, Gaussian and PRBS inputs.
//! - [`linalg`]: the small in-place kernels (Householder, one-sided Jacobi SVD; the
//!   tracked path's column-major products, Gram–Schmidt, Cholesky).
//! - [`pool`]: per-thread scratch lent to the call in progress (shared by a worker's
//!   plants).
//! - [`error`]: the typed errors of the core.
//!
//! [`Identifier`]: ident::Identifier
//! [`SlidingIdentifier`]: ident::SlidingIdentifier

pub mod error;
pub mod excitation;
pub mod fault;
pub mod ident;
pub mod linalg;
pub mod model;
pub mod nn;
pub mod pool;
pub mod residue;
pub mod sim;
pub mod window;
