//! Sample storage the identification reads from: the [`Samples`] view, a per-plant
//! sliding [`Window`] (ring buffer of the last T samples) and contiguous [`Rows`]
//! ([`SampleRows`] borrowed, [`crate::offline::data::IoData`] owned).

use crate::numeric::error::IdentError;

/// A sequence of samples, oldest first; each sample is m inputs followed by l outputs.
pub trait Samples {
    /// m.
    fn n_inputs(&self) -> usize;
    /// l.
    fn n_outputs(&self) -> usize;
    /// Number of samples held.
    fn len(&self) -> usize;
    /// Whether no sample is held.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Sample `t` (0 = oldest): `[u₁..u_m, y₁..y_l]`. Panics if `t >= len()`.
    fn sample(&self, t: usize) -> &[f64];
}

/// Contiguous row-major samples: rows of m inputs then l outputs, held in `V` — a borrowed
/// slice for [`SampleRows`], an owned vector for [`crate::offline::data::IoData`]. The one
/// [`Samples`] implementation over row-major values, so a data file and a stretch of it
/// read alike.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rows<V> {
    /// m.
    pub(crate) n_inputs: usize,
    /// l.
    pub(crate) n_outputs: usize,
    /// Row-major values; invariant: m + l > 0 and the length a multiple of m + l.
    pub(crate) values: V,
}

/// Borrowed contiguous rows of m + l values (e.g. a stretch of a data file).
pub type SampleRows<'a> = Rows<&'a [f64]>;

impl<'a> Rows<&'a [f64]> {
    /// View `values` (row-major, rows of m + l) as samples.
    /// Panics if the length is not a multiple of m + l (a programming error).
    pub fn new(n_inputs: usize, n_outputs: usize, values: &'a [f64]) -> Self {
        assert!(n_inputs + n_outputs > 0 && values.len().is_multiple_of(n_inputs + n_outputs));
        Self {
            n_inputs,
            n_outputs,
            values,
        }
    }
}

impl<V: AsRef<[f64]>> Samples for Rows<V> {
    fn n_inputs(&self) -> usize {
        self.n_inputs
    }
    fn n_outputs(&self) -> usize {
        self.n_outputs
    }
    fn len(&self) -> usize {
        self.values.as_ref().len() / (self.n_inputs + self.n_outputs)
    }
    fn sample(&self, t: usize) -> &[f64] {
        let w = self.n_inputs + self.n_outputs;
        &self.values.as_ref()[t * w..(t + 1) * w]
    }
}

/// The last `capacity` samples of one plant. Pushing is O(m + l) and never allocates:
/// the storage is allocated once, and the oldest sample is overwritten.
#[derive(Debug, Clone)]
pub struct Window {
    n_inputs: usize,
    n_outputs: usize,
    capacity: usize,
    /// capacity × (m + l) values; slot `(head + t) % capacity` is sample t.
    values: Vec<f64>,
    head: usize,
    len: usize,
    pushed: u64,
}

impl Window {
    /// An empty window of `capacity` samples (T = j + 2i − 1 for identification).
    /// Panics if `capacity` or `n_inputs + n_outputs` is zero (a programming error).
    pub fn new(n_inputs: usize, n_outputs: usize, capacity: usize) -> Self {
        assert!(capacity > 0 && n_inputs + n_outputs > 0);
        Self {
            n_inputs,
            n_outputs,
            capacity,
            values: vec![0.0; capacity * (n_inputs + n_outputs)],
            head: 0,
            len: 0,
            pushed: 0,
        }
    }

    /// Append one sample, dropping the oldest when full. The window is unchanged on error.
    ///
    /// # Errors
    /// [`IdentError::Dimension`] for wrong lengths, [`IdentError::NonFinite`] for NaN/∞
    /// (its index is the count of samples pushed so far).
    pub fn push(&mut self, u: &[f64], y: &[f64]) -> Result<(), IdentError> {
        if u.len() != self.n_inputs || y.len() != self.n_outputs {
            return Err(IdentError::Dimension {
                got_inputs: u.len(),
                got_outputs: y.len(),
                want_inputs: self.n_inputs,
                want_outputs: self.n_outputs,
            });
        }
        if u.iter().chain(y).any(|v| !v.is_finite()) {
            return Err(IdentError::NonFinite {
                index: usize::try_from(self.pushed).unwrap_or(usize::MAX),
            });
        }
        let w = self.n_inputs + self.n_outputs;
        let slot = if self.len < self.capacity {
            self.len += 1;
            (self.head + self.len - 1) % self.capacity
        } else {
            let slot = self.head;
            self.head = (self.head + 1) % self.capacity;
            slot
        };
        let dst = &mut self.values[slot * w..(slot + 1) * w];
        dst[..self.n_inputs].copy_from_slice(u);
        dst[self.n_inputs..].copy_from_slice(y);
        self.pushed += 1;
        Ok(())
    }

    /// Whether the window holds `capacity` samples.
    pub fn is_full(&self) -> bool {
        self.len == self.capacity
    }

    /// Capacity T.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Samples pushed since creation (or the last [`Window::clear`]).
    pub fn pushed(&self) -> u64 {
        self.pushed
    }

    /// Forget all samples (e.g. after a gap in the stream).
    pub fn clear(&mut self) {
        self.head = 0;
        self.len = 0;
        self.pushed = 0;
    }
}

impl Samples for Window {
    fn n_inputs(&self) -> usize {
        self.n_inputs
    }
    fn n_outputs(&self) -> usize {
        self.n_outputs
    }
    fn len(&self) -> usize {
        self.len
    }
    fn sample(&self, t: usize) -> &[f64] {
        assert!(t < self.len, "sample {t} of a window holding {}", self.len);
        let w = self.n_inputs + self.n_outputs;
        let slot = (self.head + t) % self.capacity;
        &self.values[slot * w..(slot + 1) * w]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ring_keeps_last_samples_in_order() {
        let mut w = Window::new(1, 1, 3);
        for k in 0..5 {
            w.push(&[k as f64], &[10.0 * k as f64]).unwrap();
        }
        assert!(w.is_full());
        assert_eq!(w.len(), 3);
        assert_eq!(w.sample(0), &[2.0, 20.0]);
        assert_eq!(w.sample(2), &[4.0, 40.0]);
        assert_eq!(w.pushed(), 5);
    }

    #[test]
    fn bad_samples_leave_window_unchanged() {
        let mut w = Window::new(2, 1, 4);
        w.push(&[1.0, 2.0], &[3.0]).unwrap();
        assert!(matches!(
            w.push(&[1.0], &[3.0]),
            Err(IdentError::Dimension { got_inputs: 1, .. })
        ));
        assert!(matches!(
            w.push(&[f64::NAN, 0.0], &[3.0]),
            Err(IdentError::NonFinite { index: 1 })
        ));
        assert_eq!(w.len(), 1);
        assert_eq!(w.sample(0), &[1.0, 2.0, 3.0]);
    }
}
