//! Simulation Before Test (the paper's Steps 2–10): for a grid of fault magnitudes δ,
//! simulate a fresh window of the faulty plant A + δE (or the B/C analogue), identify it
//! and keep its Markov parameters h_1..h_K as the network's input pattern.

use crate::config::Config;
use crate::estimator::features::features_into;
use crate::numeric::error::IdentError;
use crate::numeric::excitation::Excitation;
use crate::numeric::fault::FaultDirection;
use crate::numeric::ident::Identifier;
use crate::numeric::model::{Markov, MarkovScratch, StateSpace};
use crate::numeric::sim::{Noise, Plant};
use crate::numeric::window::SampleRows;

/// Generates and identifies windows of faulty versions of the nominal plant.
#[derive(Debug)]
pub struct Simulator {
    nominal: StateSpace,
    excitation: Excitation,
    noise: Noise,
    identifier: Identifier,
    markov: Markov,
    scratch: MarkovScratch,
}

/// One training pattern: δ and the features h_1..h_K (k-major, each l×m row-major).
#[derive(Debug, Clone, PartialEq)]
pub struct Pattern {
    /// Fault magnitude.
    pub delta: f64,
    /// Identified h_1..h_K, flattened.
    pub features: Vec<f64>,
}

/// The sweep of one direction.
#[derive(Debug, Clone, Default)]
pub struct Sweep {
    /// The patterns whose window could be identified.
    pub patterns: Vec<Pattern>,
    /// δ values whose window could not be identified, with the reason.
    pub skipped: Vec<(f64, IdentError)>,
}

/// `points` evenly spaced values from `lo` to `hi` inclusive.
pub fn grid(lo: f64, hi: f64, points: usize) -> Vec<f64> {
    match points {
        0 => Vec::new(),
        1 => vec![0.5 * (lo + hi)],
        _ => (0..points)
            .map(|i| lo + (hi - lo) * i as f64 / (points - 1) as f64)
            .collect(),
    }
}

/// `points` values between those of [`grid`]: (i + ½)/points of the way from lo to hi.
pub fn midpoints(lo: f64, hi: f64, points: usize) -> Vec<f64> {
    (0..points)
        .map(|i| lo + (hi - lo) * (i as f64 + 0.5) / points as f64)
        .collect()
}

/// The seed of window `index` of a sweep seeded with `seed` (distinct streams).
pub fn window_seed(seed: u64, index: usize) -> u64 {
    seed.wrapping_mul(0x9E37_79B9_7F4A_7C15)
        .wrapping_add(index as u64)
}

impl Simulator {
    /// A simulator for the configuration's plant, excitation and identification
    /// settings, with the sweep's measurement noise (`[training] measurement_std`, or
    /// `output_std` per output).
    ///
    /// # Errors
    /// [`IdentError::Settings`] if the identification settings are unusable.
    pub fn from_config(config: &Config) -> Result<Self, IdentError> {
        Self::new(
            config.model().clone(),
            config.excitation().clone(),
            config.training().noise(),
            Identifier::new(config.ident().clone())?,
            config.markov(),
        )
    }

    /// A simulator from its parts.
    ///
    /// # Errors
    /// [`IdentError::Settings`] if the identifier does not fit the model.
    pub fn new(
        nominal: StateSpace,
        excitation: Excitation,
        noise: Noise,
        identifier: Identifier,
        k_max: usize,
    ) -> Result<Self, IdentError> {
        let st = identifier.settings();
        if st.n_inputs != nominal.n_inputs() || st.n_outputs != nominal.n_outputs() {
            return Err(IdentError::Settings(format!(
                "identifier is for {}x{} data, the model is {}x{}",
                st.n_inputs,
                st.n_outputs,
                nominal.n_inputs(),
                nominal.n_outputs()
            )));
        }
        Ok(Self {
            markov: Markov::new(nominal.n_outputs(), nominal.n_inputs(), k_max),
            nominal,
            excitation,
            noise,
            identifier,
            scratch: MarkovScratch::default(),
        })
    }

    /// The nominal model.
    pub fn nominal(&self) -> &StateSpace {
        &self.nominal
    }

    /// Identified Markov parameters of a fresh window (x(0) = 0) of the plant with δ
    /// along `direction`, its input drawn with `seed`.
    ///
    /// # Errors
    /// The [`IdentError`] of that window (e.g. [`IdentError::DynamicRange`] for an
    /// unstable plant whose output explodes).
    pub fn markov_at(
        &mut self,
        direction: &FaultDirection,
        delta: f64,
        seed: u64,
    ) -> Result<&Markov, IdentError> {
        let model = direction
            .apply(&self.nominal, delta)
            .map_err(|e| IdentError::Settings(e.to_string()))?;
        let mut plant = Plant::new(
            model,
            Vec::new(),
            self.excitation.clone(),
            self.noise.clone(),
            seed,
        )
        .map_err(|e| IdentError::Settings(e.to_string()))?;
        let data = plant.run(self.identifier.window_len());
        let (m, l) = (self.nominal.n_inputs(), self.nominal.n_outputs());
        let result = self.identifier.identify(&SampleRows::new(m, l, &data))?;
        result
            .model
            .markov_into(&mut self.markov, &mut self.scratch);
        Ok(&self.markov)
    }

    /// The pattern of a fresh window with δ along `direction`, its input drawn with
    /// `seed` ([`Simulator::markov_at`]'s features).
    ///
    /// # Errors
    /// The [`IdentError`] of that window.
    pub fn pattern(
        &mut self,
        direction: &FaultDirection,
        delta: f64,
        seed: u64,
    ) -> Result<Pattern, IdentError> {
        let markov = self.markov_at(direction, delta, seed)?;
        let mut features = Vec::new();
        features_into(markov, markov.k_max(), &mut features);
        Ok(Pattern { delta, features })
    }

    /// Patterns for each δ in `deltas`; window `i` uses [`window_seed`]`(seed, i)`.
    pub fn sweep(&mut self, direction: &FaultDirection, deltas: &[f64], seed: u64) -> Sweep {
        let mut sweep = Sweep {
            patterns: Vec::with_capacity(deltas.len()),
            skipped: Vec::new(),
        };
        for (i, &delta) in deltas.iter().enumerate() {
            match self.pattern(direction, delta, window_seed(seed, i)) {
                Ok(p) => sweep.patterns.push(p),
                Err(e) => sweep.skipped.push((delta, e)),
            }
        }
        sweep
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grids() {
        assert_eq!(grid(0.0, 1.0, 3), vec![0.0, 0.5, 1.0]);
        assert_eq!(midpoints(0.0, 1.0, 2), vec![0.25, 0.75]);
        assert_ne!(window_seed(1, 0), window_seed(1, 1));
        assert_ne!(window_seed(1, 0), window_seed(2, 0));
    }

    #[test]
    fn paper_sweep_matches_exact_markov_parameters() {
        let config = Config::paper();
        let spec = config.fault("a_row1").unwrap();
        let mut sim = Simulator::from_config(&config).unwrap();
        let deltas = grid(-0.3, 0.4, 8);
        let sweep = sim.sweep(&spec.direction, &deltas, 3);
        assert!(sweep.skipped.is_empty());
        for p in &sweep.patterns {
            let exact = spec
                .direction
                .apply(config.model(), p.delta)
                .unwrap()
                .markov(5);
            let mut want = Vec::new();
            features_into(&exact, 5, &mut want);
            for (a, b) in p.features.iter().zip(&want) {
                // Noise-free windows identify to rounding.
                assert!((a - b).abs() < 1e-9, "delta {}: {a} vs {b}", p.delta);
            }
        }
    }
}
