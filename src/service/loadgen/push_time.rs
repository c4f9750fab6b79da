//! How long `Estimator::push` alone takes on this machine: the figure `bench` sets
//! beside the service's throughput, so that the service's own cost shows.

use std::time::{Duration, Instant};

use crate::config::Config;
use crate::estimator::model_file::FaultModel;
use crate::estimator::pipeline::Estimator;
use crate::service::ServiceError;

/// Time of `Estimator::push` alone on this machine for `config` (µs per sample, min and
/// median of 5 rounds of at least `round` each, on simulated data with a full window).
///
/// # Errors
/// [`ServiceError`] when the estimator or plant cannot be built.
pub fn time_push(
    config: &Config,
    model: &FaultModel,
    round: Duration,
) -> Result<(f64, f64), ServiceError> {
    let mut est = Estimator::new(config, model)?;
    let mut plant = config.plant(config.seed())?;
    let (m, l) = (config.model().n_inputs(), config.model().n_outputs());
    let (mut u, mut y) = (vec![0.0; m], vec![0.0; l]);
    let mut k = 0u64;
    let mut refused = 0u64;
    let mut step = |est: &mut Estimator| {
        plant.step(&mut u, &mut y);
        refused += u64::from(est.push(k, &u, &y).is_err());
        k += 1;
    };
    for _ in 0..est.window_len() * 2 {
        step(&mut est);
    }
    let mut per = Vec::new();
    for _ in 0..5 {
        let t = Instant::now();
        let mut n = 0u64;
        while t.elapsed() < round {
            for _ in 0..64 {
                step(&mut est);
            }
            n += 64;
        }
        per.push(t.elapsed().as_secs_f64() * 1e6 / n as f64);
    }
    if refused > 0 {
        return Err(ServiceError::Config(format!(
            "the push timing is void: the estimator refused {refused} simulated samples"
        )));
    }
    per.sort_by(f64::total_cmp);
    Ok((per[0], per[2]))
}
