//! What the page shows of each plant: the numbers of its latest Estimate, its active
//! alarm and a short ring of chart points, fed by this session's own estimates and
//! alarms (local delivery).
//!
//! The subscriber callbacks run on the publishing worker's thread, so they only
//! `try_send` the sample into a bounded queue (full: dropped and counted in
//! `dropped`); the `fdi-dashboard` thread parses the queue's messages (only the fields
//! shown: the Markov parameters and residues are skipped unparsed) and updates the
//! board under its lock. Readers (event streams, `/metrics`) take the same lock for a
//! pass over the plants.

use std::borrow::Cow;
use std::collections::{HashMap, VecDeque};
use std::fmt;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering::Relaxed};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use serde::de::{DeserializeSeed, MapAccess, SeqAccess, Visitor};
use serde::{Deserialize, Deserializer};
use zenoh::Session;
use zenoh::sample::{Locality, Sample};

use crate::message::{Alarm, AlarmEvent, HealthState};
use crate::service::keys;
use crate::service::{ServiceError, zenoh_err};

/// Chart points kept per plant (at most one per [`POINT_SPACING`], the newest replacing
/// the last otherwise): the last ~12 s of a fast plant, the last 240 Estimates of a
/// slow one; 24 bytes each, ≈ 6 KB per plant (the Estimator itself holds ≈ 37 KB).
pub const CHART_POINTS: usize = 240;

/// Least time between two kept chart points of a plant.
pub const POINT_SPACING: Duration = Duration::from_millis(50);

/// Messages queued between the callbacks and the board's thread.
const QUEUE: usize = 4096;

/// One chart point: δ̂ (model), its standard error and the consistency ratio at k
/// (NaN where the Estimate had none).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Point {
    /// Sample index.
    pub k: u64,
    /// δ̂ of the model fit.
    pub delta: f32,
    /// Its standard error.
    pub stderr: f32,
    /// Consistency ratio s_(r+1)/s₁.
    pub ratio: f32,
}

/// The numbers of a plant's latest Estimate.
#[derive(Debug, Clone, Default)]
pub struct Latest {
    /// Sample index.
    pub k: u64,
    /// Detection state (none while the window fills).
    pub state: Option<HealthState>,
    /// δ̂ of the model fit for `direction`.
    pub delta: Option<f64>,
    /// Its standard error.
    pub stderr: Option<f64>,
    /// The network's δ.
    pub delta_ann: Option<f64>,
    /// The best-fitting direction.
    pub direction: Option<Arc<str>>,
    /// The decided direction, if any.
    pub isolated: Option<Arc<str>>,
    /// Consistency ratio.
    pub consistency: Option<f64>,
    /// Detection score.
    pub score: Option<f64>,
    /// The diagnoser that made it (in a fleet, the plant's owner).
    pub diagnoser: Option<Arc<str>>,
}

/// A plant on the board.
#[derive(Debug)]
pub struct PlantView {
    /// The board's sequence number at this plant's last change.
    pub seq: u64,
    /// Its latest Estimate's numbers.
    pub latest: Latest,
    /// Chart points, oldest first.
    pub ring: VecDeque<Point>,
    /// Its active alarm (raise or latest update), if any.
    pub alarm: Option<Alarm>,
    /// Estimates seen.
    pub estimates: u64,
    last_point: Option<Instant>,
    updated: Instant,
}

/// The plants, under the board's lock.
#[derive(Debug, Default)]
pub struct Plants {
    /// By name.
    pub by_name: HashMap<Arc<str>, PlantView>,
    /// Bumped on every change of a plant.
    pub seq: u64,
    /// Bumped on every change of the set of active alarms.
    pub alarm_seq: u64,
}

/// The dashboard's view of the plants (see the module doc).
#[derive(Debug)]
pub struct Board {
    plants: Mutex<Plants>,
    prefix: String,
    max_plants: usize,
    /// Messages dropped because the board's queue was full.
    pub dropped: AtomicU64,
    /// Messages that could not be parsed (never expected: they are this diagnoser's own).
    pub unparsed: AtomicU64,
    /// Plants not kept because `max_plants` were on the board.
    pub refused: AtomicU64,
    /// Event streams open.
    pub clients: AtomicU64,
    /// Set by [`Feed::stop`]: the board's thread ends within a second even if zenoh
    /// still holds a callback (and so the queue's sender).
    stopping: AtomicBool,
}

/// The board's subscriptions; dropping it undeclares them, and the board's thread ends.
pub struct Feed {
    board: Arc<Board>,
    _estimates: zenoh::pubsub::Subscriber<()>,
    _alarms: zenoh::pubsub::Subscriber<()>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Feed {
    /// Undeclare the subscriptions and wait for the board's thread.
    pub fn stop(mut self) {
        let thread = self.thread.take();
        self.board.stopping.store(true, Relaxed);
        drop(self);
        if let Some(t) = thread
            && t.join().is_err()
        {
            tracing::error!("the dashboard thread panicked");
        }
    }
}

#[derive(Clone, Copy)]
enum Kind {
    Estimate,
    Alarm,
}

impl Board {
    /// An empty board for the plants under `prefix`, keeping at most `max_plants`.
    pub fn new(prefix: &str, max_plants: usize) -> Self {
        Self {
            plants: Mutex::new(Plants::default()),
            prefix: prefix.to_string(),
            max_plants,
            dropped: AtomicU64::new(0),
            unparsed: AtomicU64::new(0),
            refused: AtomicU64::new(0),
            clients: AtomicU64::new(0),
            stopping: AtomicBool::new(false),
        }
    }

    /// The plants, locked (a poisoned lock is taken over: the board stays usable).
    pub fn lock(&self) -> MutexGuard<'_, Plants> {
        self.plants.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Subscribe to this session's own estimates and alarms (`fleet`: every member's on
    /// the prefix) and start the board's thread; plants with no Estimate for `idle` are
    /// taken off the board.
    ///
    /// # Errors
    /// [`ServiceError`] when a subscriber cannot be declared or the thread started.
    pub async fn feed(
        self: &Arc<Self>,
        session: &Session,
        idle: Option<Duration>,
        fleet: bool,
    ) -> Result<Feed, ServiceError> {
        let origin = if fleet {
            Locality::Any
        } else {
            Locality::SessionLocal
        };
        let (tx, rx) = flume::bounded::<(Kind, Sample)>(QUEUE);
        let subscribe = |kind: Kind, key: String| {
            let (tx, board) = (tx.clone(), self.clone());
            session
                .declare_subscriber(key)
                .allowed_origin(origin)
                .callback(move |s| {
                    if tx.try_send((kind, s)).is_err() {
                        board.dropped.fetch_add(1, Relaxed);
                    }
                })
        };
        let estimates = subscribe(Kind::Estimate, format!("{}/*/estimate", self.prefix))
            .await
            .map_err(zenoh_err("declare dashboard estimate subscriber"))?;
        let alarms = subscribe(Kind::Alarm, format!("{}/*/alarm", self.prefix))
            .await
            .map_err(zenoh_err("declare dashboard alarm subscriber"))?;
        drop(tx);
        let board = self.clone();
        let thread = std::thread::Builder::new()
            .name("fdi-dashboard".into())
            .spawn(move || board.run(rx, idle))
            .map_err(|e| ServiceError::Config(format!("cannot start the dashboard thread: {e}")))?;
        Ok(Feed {
            board: self.clone(),
            _estimates: estimates,
            _alarms: alarms,
            thread: Some(thread),
        })
    }

    /// The board's thread: until the subscriptions are gone.
    fn run(&self, rx: flume::Receiver<(Kind, Sample)>, idle: Option<Duration>) {
        let mut swept = Instant::now();
        while !self.stopping.load(Relaxed) {
            let first = match rx.recv_timeout(Duration::from_secs(1)) {
                Ok(m) => Some(m),
                Err(flume::RecvTimeoutError::Timeout) => None,
                Err(flume::RecvTimeoutError::Disconnected) => break,
            };
            let now = Instant::now();
            {
                // One lock for what is queued (at most a queue's worth).
                let mut plants = self.lock();
                for (kind, sample) in first.into_iter().chain(rx.try_iter().take(QUEUE)) {
                    self.take(&mut plants, kind, &sample, now);
                }
            }
            if let Some(idle) = idle
                && swept.elapsed() >= Duration::from_secs(1)
            {
                swept = Instant::now();
                self.sweep(idle);
            }
        }
    }

    /// Take one estimate message of `plant` as if it had arrived at `at` (tests).
    #[cfg(test)]
    pub(crate) fn feed_one(&self, plant: &str, payload: &str, at: Instant) -> bool {
        let mut plants = self.lock();
        self.estimates(&mut plants, plant, payload.as_bytes(), at)
    }

    fn sweep(&self, idle: Duration) {
        let mut plants = self.lock();
        let before = plants.by_name.len();
        plants.by_name.retain(|_, v| v.updated.elapsed() <= idle);
        if plants.by_name.len() != before {
            plants.seq += 1;
            plants.alarm_seq += 1;
        }
    }

    fn take(&self, plants: &mut Plants, kind: Kind, sample: &Sample, now: Instant) {
        let Some(name) = keys::plant_of(&self.prefix, sample.key_expr().as_str()) else {
            return;
        };
        let payload = sample.payload().to_bytes();
        let ok = match kind {
            Kind::Estimate => self.estimates(plants, name, &payload, now),
            Kind::Alarm => match serde_json::from_slice::<Alarm>(&payload) {
                Ok(alarm) => self.alarm(plants, name, alarm, now),
                Err(_) => false,
            },
        };
        if !ok {
            self.unparsed.fetch_add(1, Relaxed);
        }
    }

    /// The plant's view, made on first sight unless the board is full.
    fn view<'a>(
        &self,
        plants: &'a mut Plants,
        name: &str,
        now: Instant,
    ) -> Option<&'a mut PlantView> {
        if !plants.by_name.contains_key(name) {
            if plants.by_name.len() >= self.max_plants {
                self.refused.fetch_add(1, Relaxed);
                return None;
            }
            plants.by_name.insert(
                Arc::from(name),
                PlantView {
                    seq: 0,
                    latest: Latest::default(),
                    ring: VecDeque::new(),
                    alarm: None,
                    estimates: 0,
                    last_point: None,
                    updated: now,
                },
            );
        }
        plants.by_name.get_mut(name)
    }

    /// One estimate message (an object, or an array for a batch): true when parsed.
    fn estimates(&self, plants: &mut Plants, name: &str, payload: &[u8], now: Instant) -> bool {
        let mut seen = Vec::new();
        // Few per message (a batch): keep the parsed numbers, then update under one look-up.
        let mut de = serde_json::Deserializer::from_slice(payload);
        let parsed = Each(&mut |e: Lite<'_>| seen.push(e.owned())).deserialize(&mut de);
        if parsed.is_err() || de.end().is_err() {
            return false;
        }
        let seq = plants.seq + 1;
        let Some(v) = self.view(plants, name, now) else {
            return true;
        };
        for latest in seen {
            v.estimates += 1;
            let point = Point {
                k: latest.k,
                delta: latest.delta.map_or(f32::NAN, |d| d as f32),
                stderr: latest.stderr.map_or(f32::NAN, |d| d as f32),
                ratio: latest.consistency.map_or(f32::NAN, |d| d as f32),
            };
            let close = v
                .last_point
                .is_some_and(|t| now.duration_since(t) < POINT_SPACING);
            match v.ring.back_mut() {
                Some(last) if close => *last = point,
                _ => {
                    if v.ring.len() == CHART_POINTS {
                        v.ring.pop_front();
                    }
                    v.ring.push_back(point);
                    v.last_point = Some(now);
                }
            }
            v.latest = latest;
        }
        v.seq = seq;
        v.updated = now;
        plants.seq = seq;
        true
    }

    fn alarm(&self, plants: &mut Plants, name: &str, alarm: Alarm, now: Instant) -> bool {
        let seq = plants.seq + 1;
        let Some(v) = self.view(plants, name, now) else {
            return true;
        };
        match alarm.event {
            AlarmEvent::Raise | AlarmEvent::Update => v.alarm = Some(alarm),
            AlarmEvent::Clear => v.alarm = None,
            AlarmEvent::Stale => {
                v.latest.state = Some(HealthState::Stale);
                v.alarm = None;
            }
        }
        v.seq = seq;
        v.updated = now;
        plants.seq = seq;
        plants.alarm_seq += 1;
        true
    }
}

/// The fields of an Estimate that the board shows; the others (Markov parameters,
/// residues) are skipped without being built.
#[derive(Deserialize)]
struct Lite<'a> {
    k: u64,
    #[serde(default)]
    state: Option<HealthState>,
    #[serde(default)]
    consistency: Option<f64>,
    #[serde(default)]
    delta_model: Option<f64>,
    #[serde(default)]
    delta_model_stderr: Option<f64>,
    #[serde(default)]
    delta_ann: Option<f64>,
    #[serde(default, borrow)]
    direction: Option<Cow<'a, str>>,
    #[serde(default, borrow)]
    isolated: Option<Cow<'a, str>>,
    #[serde(default)]
    score: Option<f64>,
    #[serde(default, borrow)]
    diagnoser: Option<Cow<'a, str>>,
}

impl Lite<'_> {
    fn owned(self) -> Latest {
        Latest {
            k: self.k,
            state: self.state,
            delta: self.delta_model,
            stderr: self.delta_model_stderr,
            delta_ann: self.delta_ann,
            direction: self.direction.map(|d| Arc::from(d.as_ref())),
            isolated: self.isolated.map(|d| Arc::from(d.as_ref())),
            consistency: self.consistency,
            score: self.score,
            diagnoser: self.diagnoser.map(|d| Arc::from(d.as_ref())),
        }
    }
}

/// Calls the closure for the one Estimate of an object, or each of an array.
struct Each<'f, F>(&'f mut F);

impl<'de, F: FnMut(Lite<'de>)> DeserializeSeed<'de> for Each<'_, F> {
    type Value = ();
    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<(), D::Error> {
        d.deserialize_any(self)
    }
}

impl<'de, F: FnMut(Lite<'de>)> Visitor<'de> for Each<'_, F> {
    type Value = ();
    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("an Estimate or an array of Estimates")
    }
    fn visit_map<A: MapAccess<'de>>(self, map: A) -> Result<(), A::Error> {
        let e = Lite::deserialize(serde::de::value::MapAccessDeserializer::new(map))?;
        (self.0)(e);
        Ok(())
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<(), A::Error> {
        while let Some(e) = seq.next_element::<Lite<'de>>()? {
            (self.0)(e);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn estimate(k: u64, state: &str, delta: f64) -> String {
        format!(
            r#"{{"schema":1,"k":{k},"state":"{state}","consistency":0.01,"n":2,"path":"tracked",
               "markov":[[[1.0]]],"residue":[[[0.5]]],"residue_norm":0.1,"delta_ann":null,
               "delta_model":{delta},"delta_model_stderr":0.001,"direction":"a_row1",
               "margin":null,"runner_up":null,"isolated":null,"score":1.5,"alarm_id":null,
               "error":null}}"#
        )
    }

    #[test]
    fn estimates_objects_and_batches() {
        let board = Board::new("fdi", 2);
        let now = Instant::now();
        let mut p = board.lock();
        assert!(board.estimates(&mut p, "p1", estimate(5, "healthy", 0.0).as_bytes(), now));
        let batch = format!(
            "[{},{}]",
            estimate(6, "healthy", 0.1),
            estimate(7, "faulty", 0.3)
        );
        assert!(board.estimates(&mut p, "p1", batch.as_bytes(), now));
        assert!(
            !board.estimates(&mut p, "p1", b"[{\"k\":1}", now),
            "truncated"
        );
        assert!(!board.estimates(&mut p, "p1", b"{\"k\":\"x\"}", now));
        let v = &p.by_name["p1"];
        assert_eq!((v.latest.k, v.latest.state), (7, Some(HealthState::Faulty)));
        assert_eq!(v.latest.delta, Some(0.3));
        assert_eq!(v.latest.direction.as_deref(), Some("a_row1"));
        assert_eq!(v.estimates, 3);
        // All three came at once: one point, the newest.
        assert_eq!(v.ring.len(), 1);
        assert_eq!(v.ring[0].k, 7);
        let seq = v.seq;
        assert!(board.estimates(&mut p, "p2", estimate(1, "healthy", 0.0).as_bytes(), now));
        assert!(board.estimates(&mut p, "p3", estimate(1, "healthy", 0.0).as_bytes(), now));
        assert_eq!(p.by_name.len(), 2, "at most max_plants");
        assert_eq!(board.refused.load(Relaxed), 1);
        assert!(p.by_name["p2"].seq > seq);
    }

    #[test]
    fn ring_keeps_spaced_points() {
        let board = Board::new("fdi", 10);
        let t0 = Instant::now();
        let mut p = board.lock();
        for i in 0..(CHART_POINTS as u64 + 10) {
            let at = t0 + POINT_SPACING * i as u32;
            board.estimates(&mut p, "p", estimate(i, "healthy", 0.0).as_bytes(), at);
        }
        let v = &p.by_name["p"];
        assert_eq!(v.ring.len(), CHART_POINTS);
        assert_eq!(v.ring.front().map(|p| p.k), Some(10));
        assert_eq!(v.ring.back().map(|p| p.k), Some(CHART_POINTS as u64 + 9));
    }
}
