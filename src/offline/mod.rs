//! The tools that run before and after the service, on files: nothing here is on the
//! per-sample path, and nothing knows zenoh.
//!
//! - [`data`]: recorded data files (text columns), their centring and column choice.
//! - [`validation`]: held-out validation of an identified model (simulation fit, VAF)
//!   and the choice of its order.
//! - [`commission`]: a plant config (model, operating point, gain directions, window)
//!   from a recorded healthy file.
//! - [`training`]: the Simulation-Before-Test sweep, the network's training and the
//!   calibrations that write the model file the estimator reads.
//! - [`recorded`]: a data file played back as a plant, with synthetic sensor and
//!   actuator faults.
//! - [`report`]: figures (SVG) and a summary page of a recorded run.
//! - [`parallel`]: independent offline units (windows, networks) on the machine's cores.

pub mod commission;
pub mod data;
pub mod parallel;
pub mod recorded;
pub mod report;
pub mod training;
pub mod validation;
