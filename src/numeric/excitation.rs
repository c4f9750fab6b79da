//! Seeded input signals: uniform, Gaussian, PRBS (maximal-length LFSR) or a fixed
//! sequence (e.g. the 23 inputs of the paper's eq. 18). Deterministic for a given seed.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

/// An input signal description (the `[excitation]` table of the config).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub enum Excitation {
    /// Independent uniform samples in [low, high).
    Uniform {
        /// Lower bound.
        low: f64,
        /// Upper bound (exclusive).
        high: f64,
    },
    /// Independent Gaussian samples.
    Gaussian {
        /// Mean.
        #[serde(default)]
        mean: f64,
        /// Standard deviation.
        std: f64,
    },
    /// Pseudo-random binary sequence from a maximal-length linear feedback shift register
    /// of `bits` bits (period 2^bits − 1), taking the values `low` and `high`, each bit
    /// held for `hold` samples. Each input channel gets its own register state.
    Prbs {
        /// Register length, 2..=32.
        bits: u32,
        /// Value for a 0 bit.
        low: f64,
        /// Value for a 1 bit.
        high: f64,
        /// Samples per bit (≥ 1).
        #[serde(default = "one")]
        hold: u32,
    },
    /// A fixed sequence, one row of m values per sample, repeated when exhausted.
    Sequence {
        /// The rows.
        values: Vec<Vec<f64>>,
    },
}

fn one() -> u32 {
    1
}

/// The 23 inputs of the paper's eq. 18 (MATLAB's classic `rand`, state 0, four decimals).
pub const PAPER_INPUTS: [f64; 23] = [
    0.9501, 0.2311, 0.6068, 0.4860, 0.8913, 0.7621, 0.4565, 0.0185, 0.8214, 0.4447, 0.6154, 0.7919,
    0.9218, 0.7382, 0.1763, 0.4057, 0.9355, 0.9169, 0.4103, 0.8936, 0.0579, 0.3529, 0.8132,
];

/// Feedback taps (1-based bit positions) of maximal-length Fibonacci LFSRs, 2..=32 bits
/// (Xilinx XAPP052; each tap set is a primitive polynomial).
const LFSR_TAPS: [&[u32]; 31] = [
    &[2, 1],
    &[3, 2],
    &[4, 3],
    &[5, 3],
    &[6, 5],
    &[7, 6],
    &[8, 6, 5, 4],
    &[9, 5],
    &[10, 7],
    &[11, 9],
    &[12, 6, 4, 1],
    &[13, 4, 3, 1],
    &[14, 5, 3, 1],
    &[15, 14],
    &[16, 15, 13, 4],
    &[17, 14],
    &[18, 11],
    &[19, 6, 2, 1],
    &[20, 17],
    &[21, 19],
    &[22, 21],
    &[23, 18],
    &[24, 23, 22, 17],
    &[25, 22],
    &[26, 6, 2, 1],
    &[27, 5, 2, 1],
    &[28, 25],
    &[29, 27],
    &[30, 6, 4, 1],
    &[31, 28],
    &[32, 22, 2, 1],
];

/// A maximal-length linear feedback shift register.
#[derive(Debug, Clone)]
pub struct Lfsr {
    state: u32,
    mask: u32,
    taps: u32,
}

impl Lfsr {
    /// A register of `bits` bits (2..=32) started from `seed` (a zero state is replaced by 1).
    pub fn new(bits: u32, seed: u32) -> Option<Self> {
        let taps = LFSR_TAPS.get(bits.checked_sub(2)? as usize)?;
        let mask = if bits == 32 {
            u32::MAX
        } else {
            (1u32 << bits) - 1
        };
        let taps = taps.iter().fold(0u32, |acc, t| acc | (1 << (t - 1)));
        let state = match seed & mask {
            0 => 1,
            s => s,
        };
        Some(Self { state, mask, taps })
    }

    /// The next bit.
    pub fn next_bit(&mut self) -> bool {
        let bit = (self.state & self.taps).count_ones() & 1;
        self.state = ((self.state << 1) | bit) & self.mask;
        bit == 1
    }

    /// The register state.
    pub fn state(&self) -> u32 {
        self.state
    }
}

/// Error for an excitation that cannot be generated.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("excitation: {0}")]
pub struct ExcitationError(pub String);

impl Excitation {
    /// Independent uniform samples in [low, high).
    pub fn uniform(low: f64, high: f64) -> Self {
        Excitation::Uniform { low, high }
    }
    /// Check parameters against the number of inputs.
    ///
    /// # Errors
    /// [`ExcitationError`] saying which parameter is wrong.
    pub fn validate(&self, n_inputs: usize) -> Result<(), ExcitationError> {
        let bad = |s: String| Err(ExcitationError(s));
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        match self {
            Excitation::Uniform { low, high } => {
                if !finite(&[*low, *high]) || low >= high {
                    return bad(format!(
                        "uniform needs finite low < high (got {low}, {high})"
                    ));
                }
            }
            Excitation::Gaussian { mean, std } => {
                if !finite(&[*mean, *std]) || *std <= 0.0 {
                    return bad(format!(
                        "gaussian needs a finite mean and std > 0 (got {mean}, {std})"
                    ));
                }
            }
            Excitation::Prbs {
                bits,
                low,
                high,
                hold,
            } => {
                if !(2..=32).contains(bits) {
                    return bad(format!("prbs bits must be in 2..=32 (got {bits})"));
                }
                if !finite(&[*low, *high]) || low == high {
                    return bad(format!(
                        "prbs needs finite, different low and high (got {low}, {high})"
                    ));
                }
                if *hold == 0 {
                    return bad("prbs hold must be at least 1".into());
                }
            }
            Excitation::Sequence { values } => {
                if values.is_empty() {
                    return bad("sequence is empty".into());
                }
                if let Some((k, row)) = values.iter().enumerate().find(|(_, r)| r.len() != n_inputs)
                {
                    return bad(format!(
                        "sequence row {k} has {} values, the plant has {n_inputs} inputs",
                        row.len()
                    ));
                }
                if !values.iter().all(|r| finite(r)) {
                    return bad("sequence holds a non-finite value".into());
                }
            }
        }
        Ok(())
    }

    /// The paper's eq. 18 input as a sequence.
    pub fn paper() -> Self {
        Excitation::Sequence {
            values: PAPER_INPUTS.iter().map(|&v| vec![v]).collect(),
        }
    }
}

/// Generates an excitation sample by sample.
#[derive(Debug, Clone)]
pub struct InputGenerator {
    kind: Excitation,
    rng: ChaCha8Rng,
    registers: Vec<Lfsr>,
    bits: Vec<bool>,
    k: u64,
}

impl InputGenerator {
    /// A generator for `n_inputs` channels.
    ///
    /// # Errors
    /// [`ExcitationError`] from [`Excitation::validate`].
    pub fn new(kind: Excitation, n_inputs: usize, seed: u64) -> Result<Self, ExcitationError> {
        kind.validate(n_inputs)?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let registers = match &kind {
            Excitation::Prbs { bits, .. } => (0..n_inputs)
                .map(|_| Lfsr::new(*bits, rng.random::<u32>()))
                .collect::<Option<Vec<_>>>()
                .ok_or_else(|| ExcitationError(format!("no LFSR taps for {bits} bits")))?,
            _ => Vec::new(),
        };
        Ok(Self {
            kind,
            rng,
            registers,
            bits: vec![false; n_inputs],
            k: 0,
        })
    }

    /// Write the next input sample into `u` (length m).
    pub fn next_into(&mut self, u: &mut [f64]) {
        match &self.kind {
            Excitation::Uniform { low, high } => {
                for v in u.iter_mut() {
                    *v = self.rng.random_range(*low..*high);
                }
            }
            Excitation::Gaussian { mean, std } => {
                for v in u.iter_mut() {
                    let z: f64 = self.rng.sample(StandardNormal);
                    *v = mean + std * z;
                }
            }
            Excitation::Prbs {
                low, high, hold, ..
            } => {
                if self.k.is_multiple_of(u64::from(*hold)) {
                    for (bit, reg) in self.bits.iter_mut().zip(&mut self.registers) {
                        *bit = reg.next_bit();
                    }
                }
                for (v, bit) in u.iter_mut().zip(&self.bits) {
                    *v = if *bit { *high } else { *low };
                }
            }
            Excitation::Sequence { values } => {
                let row = &values[(self.k % values.len() as u64) as usize];
                u.copy_from_slice(row);
            }
        }
        self.k += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lfsr_is_maximal_length() {
        for bits in 2..=18 {
            let mut reg = Lfsr::new(bits, 1).unwrap();
            let start = reg.state();
            let mut period = 0u64;
            loop {
                reg.next_bit();
                period += 1;
                if reg.state() == start || period > (1 << bits) {
                    break;
                }
            }
            assert_eq!(period, (1u64 << bits) - 1, "bits {bits}");
        }
    }

    #[test]
    fn prbs_is_balanced_and_seeded() {
        let kind = Excitation::Prbs {
            bits: 10,
            low: -1.0,
            high: 1.0,
            hold: 1,
        };
        let mut g = InputGenerator::new(kind.clone(), 1, 7).unwrap();
        let mut u = [0.0];
        let sum: f64 = (0..1023)
            .map(|_| {
                g.next_into(&mut u);
                u[0]
            })
            .sum();
        // A maximal-length sequence has one more 1 than 0s per period.
        assert_eq!(sum, 1.0);
        let mut g1 = InputGenerator::new(kind.clone(), 2, 7).unwrap();
        let mut g2 = InputGenerator::new(kind, 2, 7).unwrap();
        let (mut a, mut b) = ([0.0; 2], [0.0; 2]);
        for _ in 0..100 {
            g1.next_into(&mut a);
            g2.next_into(&mut b);
            assert_eq!(a, b);
        }
    }

    #[test]
    fn bad_parameters_are_rejected() {
        assert!(
            Excitation::Uniform {
                low: 1.0,
                high: 0.0
            }
            .validate(1)
            .is_err()
        );
        assert!(
            Excitation::Gaussian {
                mean: 0.0,
                std: -1.0
            }
            .validate(1)
            .is_err()
        );
        let prbs = Excitation::Prbs {
            bits: 40,
            low: 0.0,
            high: 1.0,
            hold: 1,
        };
        assert!(prbs.validate(1).is_err());
        assert!(Excitation::paper().validate(2).is_err());
    }
}
