//! The identification-time histogram of `/metrics` (`fdi_identification_seconds`): how
//! long each `Estimator::push` took, in fixed buckets of atomics, one set per worker.
//!
//! A worker adds the samples of one message into a [`PushTime`] on its stack (plain
//! integers) and flushes it once per message into its own [`IdentTimes`] with a few
//! relaxed `fetch_add`s: no lock, no allocation, and no cache line shared between
//! workers on the hot path. A scrape sums the workers' buckets.

use std::sync::atomic::{AtomicU64, Ordering::Relaxed};
use std::time::Duration;

/// Upper bounds of the buckets, in nanoseconds (the `le` labels, in seconds); one more
/// bucket above the last holds the rest (`+Inf`). From 1 µs (a tracked slide of a small
/// window) to 100 ms (a batch SVD of a very long window on a loaded machine).
pub const BOUNDS_NS: [u64; 16] = [
    1_000,
    2_500,
    5_000,
    10_000,
    25_000,
    50_000,
    100_000,
    250_000,
    500_000,
    1_000_000,
    2_500_000,
    5_000_000,
    10_000_000,
    25_000_000,
    50_000_000,
    100_000_000,
];

/// Number of buckets (the bounds and `+Inf`).
pub const BUCKETS: usize = BOUNDS_NS.len() + 1;

fn bucket_of(ns: u64) -> usize {
    BOUNDS_NS.partition_point(|&b| b < ns)
}

/// The push times of one message, counted by the worker before one flush.
#[derive(Debug, Default, Clone)]
pub struct PushTime {
    /// Total nanoseconds.
    pub ns: u64,
    counts: [u32; BUCKETS],
    any: bool,
}

impl PushTime {
    /// One `Estimator::push` took `dt`.
    pub fn add(&mut self, dt: Duration) {
        let ns = u64::try_from(dt.as_nanos()).unwrap_or(u64::MAX);
        self.ns = self.ns.saturating_add(ns);
        let b = bucket_of(ns);
        self.counts[b] = self.counts[b].saturating_add(1);
        self.any = true;
    }

    /// Add the message's times to the worker's total (`push_ns`, the status's `push_s`)
    /// and to its histogram.
    pub fn flush(&self, push_ns: &AtomicU64, hist: &IdentTimes) {
        push_ns.fetch_add(self.ns, Relaxed);
        if !self.any {
            return;
        }
        let mut n = 0u64;
        for (b, &c) in self.counts.iter().enumerate() {
            if c > 0 {
                hist.buckets[b].fetch_add(u64::from(c), Relaxed);
                n += u64::from(c);
            }
        }
        hist.count.fetch_add(n, Relaxed);
        hist.sum_ns.fetch_add(self.ns, Relaxed);
    }
}

/// One worker's histogram of push times (non-cumulative buckets, as counted).
#[derive(Debug, Default)]
pub struct IdentTimes {
    buckets: [AtomicU64; BUCKETS],
    count: AtomicU64,
    sum_ns: AtomicU64,
}

/// A histogram read for a scrape: cumulative counts per bound, as Prometheus wants.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct IdentTimeSnapshot {
    /// Cumulative count of pushes at most `BOUNDS_NS[i]`; the last entry is `+Inf`.
    pub cumulative: [u64; BUCKETS],
    /// Number of pushes.
    pub count: u64,
    /// Total time, seconds.
    pub sum_s: f64,
}

impl IdentTimeSnapshot {
    /// The sum of the workers' histograms. The `+Inf` bucket is the count of the buckets
    /// read (each bucket is read once; a flush in progress may show in some and not in
    /// others, never twice), so the cumulative counts never decrease along the bounds.
    pub fn of<'a>(workers: impl IntoIterator<Item = &'a IdentTimes>) -> Self {
        let mut s = Self::default();
        let mut per = [0u64; BUCKETS];
        let mut sum_ns = 0u64;
        for w in workers {
            for (p, b) in per.iter_mut().zip(&w.buckets) {
                *p += b.load(Relaxed);
            }
            sum_ns = sum_ns.saturating_add(w.sum_ns.load(Relaxed));
        }
        let mut acc = 0u64;
        for (c, p) in s.cumulative.iter_mut().zip(per) {
            acc += p;
            *c = acc;
        }
        s.count = acc;
        s.sum_s = sum_ns as f64 * 1e-9;
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn buckets_and_flush() {
        assert_eq!(bucket_of(0), 0);
        assert_eq!(bucket_of(1_000), 0, "le is inclusive");
        assert_eq!(bucket_of(1_001), 1);
        assert_eq!(bucket_of(100_000_000), BOUNDS_NS.len() - 1);
        assert_eq!(bucket_of(u64::MAX), BOUNDS_NS.len(), "+Inf");
        let (push_ns, hist) = (AtomicU64::new(0), IdentTimes::default());
        let mut t = PushTime::default();
        t.add(Duration::from_micros(3));
        t.add(Duration::from_micros(4));
        t.add(Duration::from_millis(200));
        t.flush(&push_ns, &hist);
        PushTime::default().flush(&push_ns, &hist);
        let s = IdentTimeSnapshot::of([&hist, &IdentTimes::default()]);
        assert_eq!(push_ns.load(Relaxed), 200_007_000);
        assert_eq!(s.count, 3);
        assert_eq!(s.cumulative[1], 0);
        assert_eq!(s.cumulative[2], 2, "3 µs and 4 µs are ≤ 5 µs");
        assert_eq!(s.cumulative[BUCKETS - 2], 2);
        assert_eq!(s.cumulative[BUCKETS - 1], 3);
        assert!((s.sum_s - 0.200_007).abs() < 1e-12);
    }
}
