//! The latency matcher: the generator's subscription to the estimates. Each Estimate is
//! matched to its (plant, k) and its latency taken from the `put` of the message that
//! carried the sample (a ring of publication times per plant) to its arrival.

use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering::Relaxed};
use std::time::Instant;

use hdrhistogram::Histogram;
use serde::de::{self, DeserializeSeed, IgnoredAny, MapAccess, SeqAccess, Visitor};

use super::{Latency, LoadOptions};
use crate::service::ServiceError;
use crate::service::keys;

/// Ring of publication times per plant: slot k mod C holds (k, t_ns).
pub(super) struct Ring {
    ks: Vec<AtomicU64>,
    ts: Vec<AtomicU64>,
    mask: usize,
}

impl Ring {
    pub(super) fn new(capacity: usize) -> Self {
        let c = capacity.next_power_of_two().max(16);
        Self {
            ks: (0..c).map(|_| AtomicU64::new(u64::MAX)).collect(),
            ts: (0..c).map(|_| AtomicU64::new(0)).collect(),
            mask: c - 1,
        }
    }
    pub(super) fn set(&self, k: u64, t: u64) {
        let i = k as usize & self.mask;
        self.ts[i].store(t, Relaxed);
        self.ks[i].store(k, std::sync::atomic::Ordering::Release);
    }
    fn get(&self, k: u64) -> Option<u64> {
        let i = k as usize & self.mask;
        (self.ks[i].load(std::sync::atomic::Ordering::Acquire) == k)
            .then(|| self.ts[i].load(Relaxed))
    }
}

/// Per plant: publication times, estimates received, next k expected.
pub(super) struct Track {
    pub(super) ring: Ring,
    pub(super) published: AtomicU64,
    pub(super) estimated: AtomicU64,
    /// Next k whose estimate is expected (estimates of a plant arrive in k order).
    pub(super) next_k: AtomicU64,
}

/// Largest latency the histogram resolves: an hour.
const LATENCY_MAX_NS: u64 = 3_600_000_000_000;

/// The estimate subscription's state: the tracks, the latency histogram and the
/// estimates that matched nothing.
pub(super) struct Receiver {
    prefix: String,
    names: String,
    pub(super) tracks: Vec<Track>,
    /// The run's clock: publication and arrival times are nanoseconds after it.
    pub(super) t0: Instant,
    /// Latencies in ns: 3 significant digits, up to an hour; larger values are
    /// recorded as the largest (saturating).
    hist: Mutex<Histogram<u64>>,
    pub(super) unexpected: AtomicU64,
    pub(super) unmatched: AtomicU64,
    pub(super) last_arrival_ns: AtomicU64,
}

impl Receiver {
    /// The matcher of the load `opts` (messages of `batch` samples): one track per
    /// plant, keeping publication times for ~4 s of samples and the grace period.
    ///
    /// # Errors
    /// [`ServiceError::Config`] when the histogram cannot be made.
    pub(super) fn new(opts: &LoadOptions, batch: usize, t0: Instant) -> Result<Self, ServiceError> {
        let ring = ((opts.rate_hz * (4.0 + opts.grace.as_secs_f64())) as usize).max(4 * batch);
        let hist = Histogram::new_with_bounds(1, LATENCY_MAX_NS, 3)
            .map_err(|e| ServiceError::Config(format!("latency histogram: {e}")))?;
        Ok(Self {
            prefix: opts.prefix.to_string(),
            names: opts.names.to_string(),
            tracks: (0..opts.plants)
                .map(|_| Track {
                    ring: Ring::new(ring),
                    published: AtomicU64::new(0),
                    estimated: AtomicU64::new(0),
                    next_k: AtomicU64::new(0),
                })
                .collect(),
            t0,
            hist: Mutex::new(hist),
            unexpected: AtomicU64::new(0),
            unmatched: AtomicU64::new(0),
            last_arrival_ns: AtomicU64::new(0),
        })
    }

    /// Samples whose estimate arrived.
    pub(super) fn estimated(&self) -> u64 {
        self.tracks.iter().map(|t| t.estimated.load(Relaxed)).sum()
    }

    /// Published samples without an estimate (yet).
    pub(super) fn lost(&self) -> u64 {
        let missing = |t: &Track| {
            let published = t.published.load(Relaxed);
            published.saturating_sub(t.estimated.load(Relaxed))
        };
        self.tracks.iter().map(missing).sum()
    }

    /// The percentiles of the latencies so far.
    pub(super) fn latency(&self) -> Latency {
        Latency::of(&self.hist.lock().unwrap_or_else(|p| p.into_inner()))
    }

    pub(super) fn on_estimate(&self, sample: zenoh::sample::Sample) {
        let now = self.t0.elapsed().as_nanos() as u64;
        let key = sample.key_expr().as_str();
        let Some(track) = keys::plant_of(&self.prefix, key)
            .and_then(|p| p.strip_prefix(self.names.as_str()))
            .and_then(|i| i.parse::<usize>().ok())
            .and_then(|i| self.tracks.get(i))
        else {
            return; // another run's or another client's plant
        };
        let payload = sample.payload().to_bytes();
        let mut hist = self.hist.lock().unwrap_or_else(|p| p.into_inner());
        let mut each_k = |k: u64| {
            let expected = track.next_k.load(Relaxed);
            if k < expected {
                self.unexpected.fetch_add(1, Relaxed);
                return;
            }
            track.next_k.store(k + 1, Relaxed);
            track.estimated.fetch_add(1, Relaxed);
            match track.ring.get(k) {
                Some(t) => hist.saturating_record(now.saturating_sub(t)),
                None => {
                    self.unmatched.fetch_add(1, Relaxed);
                }
            }
        };
        if !scan_ks(&payload, &mut each_k) {
            // Not the layout the scan expects (k first in each object): parse it.
            let mut de = serde_json::Deserializer::from_slice(&payload);
            if de::Deserializer::deserialize_any(&mut de, KVisitor(&mut each_k)).is_err() {
                self.unexpected.fetch_add(1, Relaxed);
            }
        }
        self.last_arrival_ns.fetch_max(now, Relaxed);
    }
}

/// The fast path of reading estimates: an Estimate object, or an array of them, each
/// serialised with `k` as its first field (as serde writes the struct). Calls `f` with
/// each k and returns true, or returns false without calling `f` when the payload does
/// not have that shape (the caller then parses it properly).
///
/// One byte loop of ~120 lines with its state (depth, string, escape) in locals: split
/// into functions it would pass that state to each of them per byte, on the load
/// generator's hot path.
fn scan_ks(p: &[u8], f: &mut impl FnMut(u64)) -> bool {
    let mut ks = [0u64; 256];
    let mut n = 0usize;
    let (mut depth, mut in_str, mut esc) = (0usize, false, false);
    let base = match p.first() {
        Some(b'{') => 0,
        Some(b'[') => 1,
        _ => return false,
    };
    let mut i = 0;
    while i < p.len() {
        let c = p[i];
        if in_str {
            if esc {
                esc = false;
            } else if c == b'\\' {
                esc = true;
            } else if c == b'"' {
                in_str = false;
            }
        } else {
            match c {
                b'"' => in_str = true,
                b'{' | b'[' => {
                    if c == b'{' && depth == base {
                        let Some(rest) = p[i + 1..].strip_prefix(b"\"k\":") else {
                            return false;
                        };
                        let digits = rest.iter().take_while(|d| d.is_ascii_digit()).count();
                        let Some(k) = std::str::from_utf8(&rest[..digits])
                            .ok()
                            .and_then(|d| d.parse::<u64>().ok())
                        else {
                            return false;
                        };
                        if n == ks.len() {
                            return false;
                        }
                        ks[n] = k;
                        n += 1;
                    }
                    depth += 1;
                }
                b'}' | b']' => depth = depth.saturating_sub(1),
                _ => {}
            }
        }
        i += 1;
    }
    if n == 0 || depth != 0 {
        return false;
    }
    ks[..n].iter().for_each(|&k| f(k));
    true
}

/// Calls the closure with the `k` of an Estimate object, or of each object of an array.
struct KVisitor<'a, F: FnMut(u64)>(&'a mut F);

impl<'de, F: FnMut(u64)> Visitor<'de> for KVisitor<'_, F> {
    type Value = ();
    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str("an Estimate object or an array of them")
    }
    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<(), A::Error> {
        let mut k = None;
        while let Some(key) = map.next_key::<std::borrow::Cow<'de, str>>()? {
            if key == "k" {
                k = Some(map.next_value::<u64>()?);
            } else {
                map.next_value::<IgnoredAny>()?;
            }
        }
        let k = k.ok_or_else(|| de::Error::missing_field("k"))?;
        (self.0)(k);
        Ok(())
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<(), A::Error> {
        while seq.next_element_seed(KSeed(&mut *self.0))?.is_some() {}
        Ok(())
    }
}

struct KSeed<'a, F: FnMut(u64)>(&'a mut F);

impl<'de, F: FnMut(u64)> DeserializeSeed<'de> for KSeed<'_, F> {
    type Value = ();
    fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> Result<(), D::Error> {
        d.deserialize_map(KVisitor(self.0))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_k_scan_reads_objects_and_arrays_or_declines() {
        let mut got = Vec::new();
        assert!(scan_ks(
            br#"{"k":12,"state":null,"error":"a { \" ] b"}"#,
            &mut |k| got.push(k)
        ));
        assert_eq!(got, [12]);
        got.clear();
        let arr = br#"[{"k":3,"markov":[[[1.0]]],"e":"}"},{"k":4,"x":{"k":99}}]"#;
        assert!(scan_ks(arr, &mut |k| got.push(k)));
        assert_eq!(got, [3, 4]);
        got.clear();
        assert!(!scan_ks(br#"{"state":null,"k":1}"#, &mut |k| got.push(k)));
        assert!(!scan_ks(b"[]", &mut |k| got.push(k)));
        assert!(!scan_ks(b"{\"k\":1", &mut |k| got.push(k)));
        assert!(got.is_empty());
        // The slow path agrees.
        let mut de = serde_json::Deserializer::from_slice(arr);
        de::Deserializer::deserialize_any(&mut de, KVisitor(&mut |k| got.push(k))).unwrap();
        assert_eq!(got, [3, 4]);
    }
}
