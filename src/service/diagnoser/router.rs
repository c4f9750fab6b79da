//! The io subscriber's callback: find the plant, count, copy the payload into a reused
//! buffer and hand it to the plant's worker through a bounded queue.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use zenoh::sample::Sample;

use crate::service::keys;
use crate::service::stats::{PlantEntry, Reject};
use crate::service::wire::count_samples;

use super::registry::Shared;

/// What a worker is asked to do for one plant.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Task {
    /// Run the io message in `payload` through the plant's pipeline.
    Io,
    /// Drop the plant's pipeline and free its slot (no payload).
    Evict,
    /// The plant's liveliness token is gone: publish the final `stale` alarm.
    Stale,
    /// The reply to the plant's history query (a binary io batch; empty when the plant
    /// had none to give): fill the window from it, then run the held messages.
    History,
}

/// A message on its way to its plant's worker, or another task for that plant.
pub(super) struct Job {
    pub(super) plant: Arc<PlantEntry>,
    /// The payload, copied out of zenoh's receive buffer (see [`Router::route`]).
    pub(super) payload: Vec<u8>,
    pub(super) task: Task,
    /// When the router handed it over (for the latency budget).
    pub(super) arrived: Instant,
}

impl Job {
    /// A task without payload for `plant` (eviction, stale).
    pub(super) fn of(plant: Arc<PlantEntry>, task: Task) -> Self {
        Job {
            plant,
            payload: Vec::new(),
            task,
            arrived: Instant::now(),
        }
    }
}

/// Payload buffers handed back by the workers for the router to reuse, so that the
/// copy of each payload allocates nothing in steady state.
pub(super) struct BufferPool {
    pub(super) tx: flume::Sender<Vec<u8>>,
    pub(super) rx: flume::Receiver<Vec<u8>>,
}

impl BufferPool {
    pub(super) fn new(capacity: usize) -> Self {
        let (tx, rx) = flume::bounded(capacity);
        Self { tx, rx }
    }

    /// A copy of `bytes` in a reused buffer.
    pub(super) fn copy(&self, bytes: &[u8]) -> Vec<u8> {
        // An empty pool (all buffers in flight, or dropped for their size) makes a new
        // one: the pool bounds reuse, not the buffers.
        let mut b = match self.rx.try_recv() {
            Ok(b) => b,
            Err(_) => Vec::with_capacity(bytes.len()),
        };
        b.clear();
        b.extend_from_slice(bytes);
        b
    }

    /// Hand a buffer back (dropped if the pool is full, or if it grew past 64 KiB for
    /// an unusually large message, so that the pool's memory stays bounded).
    pub(super) fn give_back(&self, b: Vec<u8>) {
        if b.capacity() <= 1 << 16 {
            let _ = self.tx.try_send(b);
        }
    }
}

/// The subscriber callback's state: find the plant, count, enqueue.
pub(super) struct Router {
    pub(super) shared: Arc<Shared>,
    pub(super) senders: Vec<flume::Sender<Job>>,
    /// Per worker: its queue stayed full for a whole enqueue timeout, and has not had
    /// room since. While set, messages for that worker are dropped at once instead of
    /// each waiting the timeout: waiting per message would hold zenoh's RX thread for
    /// seconds, the sender's Block puts would stall, and zenoh would close the link.
    pub(super) overflowing: Vec<AtomicBool>,
    pub(super) pool: Arc<BufferPool>,
    pub(super) prefix: String,
    pub(super) enqueue_timeout: Duration,
    pub(super) m: usize,
    pub(super) l: usize,
    /// Age a time-stamped sample from its publication rather than its arrival.
    pub(super) age_from_publication: bool,
}

/// Older than this, a sample's time stamp is taken for a clock problem (the sender's
/// clock far behind) and the sample is aged from its arrival instead.
pub(super) const MAX_PLAUSIBLE_AGE: Duration = Duration::from_secs(60);

/// How long ago a time-stamped sample was published, by this machine's clock; `None`
/// when the stamp is in the future or implausibly old.
fn age_of(ts: &zenoh::time::Timestamp) -> Option<Duration> {
    std::time::SystemTime::now()
        .duration_since(ts.get_time().to_system_time())
        .ok()
        .filter(|age| *age < MAX_PLAUSIBLE_AGE)
}

impl Router {
    pub(super) fn route(&self, sample: Sample) {
        let Some(name) = keys::plant_of(&self.prefix, sample.key_expr().as_str()) else {
            self.shared.unroutable.fetch_add(1, Ordering::Relaxed);
            return;
        };
        let Some(plant) = self.shared.entry(name) else {
            return; // beyond the plant cap: counted in refused_plants
        };
        // One clock read per message: its arrival, for the counters and the budget.
        let now = Instant::now();
        // The budget counts from the publication when the sender stamped the sample
        // (plants and `bench` do): time spent in zenoh's queues upstream counts too.
        let arrived = sample
            .timestamp()
            .filter(|_| self.age_from_publication)
            .and_then(age_of)
            .and_then(|age| now.checked_sub(age))
            .unwrap_or(now);
        plant
            .stats
            .message(now.duration_since(self.shared.started).as_nanos() as u64);
        let w = plant.worker;
        // Copy the payload and drop the sample here: a sample keeps zenoh's whole
        // 64 KiB receive buffer alive, and the link has one such buffer in its pool, so
        // a queued sample made zenoh allocate (and zero) a new 64 KiB buffer for the
        // next read — most of the receive cost of a small message, and up to 64 MiB
        // per full queue.
        let payload = self.pool.copy(&sample.payload().to_bytes());
        drop(sample);
        let job = Job {
            plant,
            payload,
            task: Task::Io,
            arrived,
        };
        let was_overflowing = self.overflowing[w].load(Ordering::Relaxed);
        let sent = if was_overflowing {
            self.senders[w].try_send(job).map_err(|e| e.into_inner())
        } else {
            self.senders[w]
                .send_timeout(job, self.enqueue_timeout)
                .map_err(|e| e.into_inner())
        };
        self.overflowing[w].store(sent.is_err(), Ordering::Relaxed);
        if let Err(job) = sent {
            let n = count_samples(&job.payload, self.m, self.l) as u64;
            if was_overflowing {
                tracing::debug!(plant = %job.plant.name, samples = n, "worker queue full: message dropped");
            } else {
                tracing::warn!(worker = w, plant = %job.plant.name, samples = n,
                    "worker queue full: dropping its messages until it has room (counted as queue_full)");
            }
            job.plant.stats.refuse(Reject::QueueFull, n);
        }
    }
}
