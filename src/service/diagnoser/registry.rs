//! The plants a diagnoser knows, their counters, and the status replies built from them.

use std::collections::{BTreeMap, HashMap};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, RwLock};
use std::time::Instant;

use crate::message::{
    Alarm, AlarmEvent, DiagnoserStatus, FleetMember, FleetStatus, ModelInfo, PlantCounters, Schema,
    Totals,
};
use crate::service::alarm_book::AlarmBook;
use crate::service::ident_time::IdentTimes;
use crate::service::journal::SharedJournal;
use crate::service::keys::{self, PlantKeys};
use crate::service::stats::{PlantEntry, PlantStats, process_usage};
use crate::service::{reply_error, reply_json};

use super::fleet::Roster;

/// Which plants a status covers (query parameters `plants=none` and `plants_prefix=P`).
#[derive(Debug, Clone, Default)]
pub(super) struct StatusQuery {
    pub(super) omit_plants: bool,
    pub(super) name_prefix: Option<String>,
}

impl StatusQuery {
    pub(super) fn from_parameters(p: &zenoh::query::Parameters<'_>) -> Self {
        Self {
            omit_plants: p.get("plants") == Some("none"),
            name_prefix: p.get("plants_prefix").map(str::to_string),
        }
    }
}

/// The plants being served, by name; per worker the number of its plants and its slot
/// indices (those of evicted plants are reused, so a worker's slots stay bounded by the
/// cap on plants).
#[derive(Default)]
pub(super) struct Registry {
    pub(super) by_name: HashMap<Arc<str>, Arc<PlantEntry>>,
    /// Plants per worker.
    pub(super) live: Vec<usize>,
    /// Slot indices given out per worker so far.
    pub(super) next_slot: Vec<usize>,
    /// Slot indices of evicted plants, free again once their worker dropped the slot.
    pub(super) free_slots: Vec<Vec<usize>>,
}

pub(super) struct Shared {
    pub(super) registry: Mutex<Registry>,
    pub(super) started: Instant,
    /// Nanoseconds inside `Estimator::push`, per worker.
    pub(super) push_ns: Vec<AtomicU64>,
    /// The histogram of those push times, per worker (`/metrics`).
    pub(super) ident_time: Vec<IdentTimes>,
    pub(super) unroutable: AtomicU64,
    /// Most plants served at once; messages for a new plant beyond it are refused.
    pub(super) max_plants: usize,
    /// Messages refused because a new plant would exceed `max_plants`.
    pub(super) refused_plants: AtomicU64,
    /// Plants evicted for idleness.
    pub(super) evicted_plants: AtomicU64,
    /// Samples of messages that reached their worker just after their plant was evicted.
    pub(super) evicted_samples: AtomicU64,
    pub(super) id: String,
    pub(super) workers: usize,
    pub(super) model: ModelInfo,
    pub(super) fleet: FleetState,
    /// The alarm journal, when the diagnoser keeps one.
    pub(super) journal: Option<Arc<SharedJournal>>,
    /// The alarms' lifecycle (acknowledged, shelved), restored from the journal.
    pub(super) book: Arc<AlarmBook>,
}

/// What the router and the status read of the fleet ([`super::fleet`]).
pub(super) struct FleetState {
    /// Share the plants (false: serve every plant).
    pub(super) share: bool,
    /// This diagnoser's weight.
    pub(super) weight: f64,
    /// The members as the diagnoser's loop last learnt them (it alone writes them).
    pub(super) roster: RwLock<Roster>,
    /// The alarms active on the prefix's alarm topics, by plant (all members', this
    /// one's too): a plant taken over continues its alarm. At most `max_plants`.
    pub(super) alarms: Mutex<HashMap<Arc<str>, Alarm>>,
    /// io messages of plants another member owns.
    pub(super) not_owned: AtomicU64,
    /// Plants handed to another member.
    pub(super) released_plants: AtomicU64,
}

impl FleetState {
    pub(super) fn new(id: &str, share: bool, weight: f64) -> Self {
        FleetState {
            share,
            weight,
            roster: RwLock::new(Roster::new(id, weight)),
            alarms: Mutex::new(HashMap::new()),
            not_owned: AtomicU64::new(0),
            released_plants: AtomicU64::new(0),
        }
    }

    pub(super) fn roster(&self) -> std::sync::RwLockReadGuard<'_, Roster> {
        self.roster.read().unwrap_or_else(|p| p.into_inner())
    }

    pub(super) fn roster_mut(&self) -> std::sync::RwLockWriteGuard<'_, Roster> {
        self.roster.write().unwrap_or_else(|p| p.into_inner())
    }

    /// The alarm active on `plant`'s alarm topic, if any.
    fn active_alarm(&self, plant: &str) -> Option<Alarm> {
        let alarms = self.alarms.lock().unwrap_or_else(|p| p.into_inner());
        alarms.get(plant).cloned()
    }

    /// An alarm event seen on `plant`'s alarm topic: a raise or an update makes (or
    /// keeps) it active, a clear or a stale plant ends it. False when a new plant's
    /// alarm was not kept because `cap` plants already have one.
    pub(super) fn follow_alarm(&self, plant: &str, alarm: &Alarm, cap: usize) -> bool {
        let mut alarms = self.alarms.lock().unwrap_or_else(|p| p.into_inner());
        match (alarm.event, alarm.id) {
            (AlarmEvent::Raise | AlarmEvent::Update, Some(_)) => {
                if let Some(a) = alarms.get_mut(plant) {
                    a.clone_from(alarm);
                } else if alarms.len() < cap {
                    alarms.insert(Arc::from(plant), alarm.clone());
                } else {
                    return false;
                }
            }
            (AlarmEvent::Clear | AlarmEvent::Stale, _) => {
                alarms.remove(plant);
            }
            _ => {}
        }
        true
    }

    /// Whether diagnoser `me` serves `plant`.
    pub(super) fn owns(&self, me: &str, plant: &str) -> bool {
        !self.share || self.roster().members().owner(plant).is_none_or(|o| o == me)
    }

    fn status(&self) -> FleetStatus {
        FleetStatus {
            shared: self.share,
            weight: self.weight,
            members: if self.share {
                self.roster()
                    .members()
                    .list()
                    .iter()
                    .map(|m| FleetMember {
                        id: m.id.clone(),
                        weight: m.weight,
                    })
                    .collect()
            } else {
                Vec::new()
            },
            not_owned: self.not_owned.load(Ordering::Relaxed),
            released_plants: self.released_plants.load(Ordering::Relaxed),
        }
    }
}

impl Shared {
    pub(super) fn registry(&self) -> std::sync::MutexGuard<'_, Registry> {
        // A poisoned lock only means a thread panicked while inserting a plant; the
        // map is still usable.
        self.registry.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The plant's entry, made on first sight and given the worker with the fewest
    /// plants; `None` when another member of the fleet serves the plant (counted in
    /// `not_owned`), or (the message refused, counted in `refused_plants`) when a new
    /// plant would exceed `max_plants`. A plant that has an entry is this diagnoser's:
    /// when the members change, [`Shared::release_unowned`] takes out the others after
    /// the roster is written (so an entry made under the old roster goes too).
    pub(super) fn entry(&self, name: &str) -> Option<Arc<PlantEntry>> {
        let mut reg = self.registry();
        if let Some(e) = reg.by_name.get(name) {
            return Some(e.clone());
        }
        if !self.fleet.owns(&self.id, name) {
            self.fleet.not_owned.fetch_add(1, Ordering::Relaxed);
            return None;
        }
        if reg.by_name.len() >= self.max_plants {
            let first = self.refused_plants.fetch_add(1, Ordering::Relaxed) == 0;
            if first {
                tracing::warn!(
                    max_plants = self.max_plants,
                    plant = name,
                    "plant cap reached: messages for new plants are refused (counted as refused_plants)"
                );
            }
            return None;
        }
        if reg.live.len() < self.workers {
            reg.live.resize(self.workers, 0);
            reg.next_slot.resize(self.workers, 0);
            reg.free_slots.resize_with(self.workers, Vec::new);
        }
        let worker = (0..self.workers).min_by_key(|&w| reg.live[w]).unwrap_or(0);
        reg.live[worker] += 1;
        let slot = match reg.free_slots[worker].pop() {
            Some(s) => s,
            None => {
                reg.next_slot[worker] += 1;
                reg.next_slot[worker] - 1
            }
        };
        let name: Arc<str> = Arc::from(name);
        let e = Arc::new(PlantEntry {
            name: name.clone(),
            worker,
            slot,
            stats: PlantStats::default(),
            evicted: AtomicBool::new(false),
            resumed: self.fleet.active_alarm(&name),
        });
        reg.by_name.insert(name, e.clone());
        Some(e)
    }

    /// Take the plants whose last message is older than `idle` out of the registry and
    /// mark them evicted; their workers drop their pipelines and then free their slots
    /// ([`Shared::free_slot`]).
    pub(super) fn evict_idle(&self, idle: std::time::Duration) -> Vec<Arc<PlantEntry>> {
        let now_ns = self.started.elapsed().as_nanos() as u64;
        let idle_ns = idle.as_nanos() as u64;
        let out = self.take_out(|e| now_ns.saturating_sub(e.stats.last_seen_ns()) > idle_ns);
        self.evicted_plants
            .fetch_add(out.len() as u64, Ordering::Relaxed);
        out
    }

    /// Take the plants that `gone` selects out of the registry and mark them evicted:
    /// a message still on its way to their worker is then not processed, and the
    /// worker, told by a [`super::router::Task::Evict`], drops the pipeline and frees
    /// the slot ([`Shared::free_slot`]).
    fn take_out(&self, gone: impl Fn(&PlantEntry) -> bool) -> Vec<Arc<PlantEntry>> {
        let mut reg = self.registry();
        let names: Vec<Arc<str>> = reg
            .by_name
            .values()
            .filter(|e| gone(e))
            .map(|e| e.name.clone())
            .collect();
        let mut out = Vec::with_capacity(names.len());
        for name in names {
            if let Some(e) = reg.by_name.remove(&name) {
                e.evicted.store(true, Ordering::Release);
                reg.live[e.worker] -= 1;
                out.push(e);
            }
        }
        out
    }

    /// Take the plants another member now owns out of the registry and mark them
    /// evicted, as [`Shared::evict_idle`] does (their workers drop their pipelines).
    pub(super) fn release_unowned(&self) -> Vec<Arc<PlantEntry>> {
        let out = self.take_out(|e| !self.fleet.owns(&self.id, &e.name));
        self.fleet
            .released_plants
            .fetch_add(out.len() as u64, Ordering::Relaxed);
        out
    }

    /// An evicted plant's slot is free again (called by its worker once dropped).
    pub(super) fn free_slot(&self, worker: usize, slot: usize) {
        self.registry().free_slots[worker].push(slot);
    }

    pub(super) fn entries(&self) -> Vec<Arc<PlantEntry>> {
        self.registry().by_name.values().cloned().collect()
    }

    pub(super) fn find(&self, name: &str) -> Option<Arc<PlantEntry>> {
        self.registry().by_name.get(name).cloned()
    }

    /// A plant's counters, with its suppression.
    pub(super) fn counters(&self, e: &PlantEntry) -> PlantCounters {
        let mut c = e.stats.snapshot(self.started);
        c.suppression = self.book.suppression(&e.name);
        c
    }

    pub(super) fn snapshot(&self, q: &StatusQuery) -> DiagnoserStatus {
        let plants: BTreeMap<String, PlantCounters> = self
            .entries()
            .iter()
            .filter(|e| {
                q.name_prefix
                    .as_deref()
                    .is_none_or(|p| e.name.starts_with(p))
            })
            .map(|e| (e.name.to_string(), self.counters(e)))
            .collect();
        let (cpu_s, rss_bytes) = process_usage();
        DiagnoserStatus {
            schema: Schema,
            role: "diagnoser".into(),
            id: self.id.clone(),
            workers: self.workers,
            uptime_s: self.started.elapsed().as_secs_f64(),
            cpu_s,
            rss_bytes,
            push_s: self
                .push_ns
                .iter()
                .map(|n| n.load(Ordering::Relaxed) as f64 * 1e-9)
                .sum(),
            unroutable: self.unroutable.load(Ordering::Relaxed),
            max_plants: self.max_plants,
            refused_plants: self.refused_plants.load(Ordering::Relaxed),
            evicted_plants: self.evicted_plants.load(Ordering::Relaxed),
            evicted_samples: self.evicted_samples.load(Ordering::Relaxed),
            fleet: self.fleet.status(),
            journal: self.journal.as_ref().map(|j| j.status()),
            alarms: self.book.counts(),
            totals: Totals::of(plants.values()),
            plants: (!q.omit_plants).then_some(plants),
            model: self.model.clone(),
        }
    }
}

/// Answer `<prefix>/<plant>/status/diagnoser`: one reply per plant the key covers, each on
/// that plant's own key (never the query's, which may hold wildcards: a default,
/// consolidated `get` keeps one reply per key).
pub(super) async fn reply_plant_status(q: &zenoh::query::Query, shared: &Shared, prefix: &str) {
    let key = q.key_expr().to_string();
    let concrete = keys::plant_of(prefix, &key).filter(|p| !p.contains(['*', '$']));
    let mut any = false;
    match concrete {
        // One plant named: a direct look-up, not a scan of every plant.
        Some(name) => {
            if let Some(e) = shared.find(name) {
                any = true;
                let k = PlantKeys::new(prefix, &e.name).diagnoser_status();
                reply_json(q, &k, &shared.counters(&e)).await;
            }
        }
        None => {
            // `alarmed`: only the plants with an active alarm (a joining fleet member
            // learns them so).
            let alarmed = q.parameters().get("alarmed").is_some();
            for e in shared.entries() {
                let k = PlantKeys::new(prefix, &e.name).diagnoser_status();
                let matches = zenoh::key_expr::KeyExpr::try_from(k.as_str())
                    .is_ok_and(|ke| q.key_expr().intersects(&ke));
                if matches && (!alarmed || e.stats.alarmed()) {
                    any = true;
                    reply_json(q, &k, &shared.counters(&e)).await;
                }
            }
        }
    }
    // In a fleet, the plant's owner says it has not seen it; the other members say
    // nothing (a consolidated `get` keeps one reply per key: an error of a member that
    // does not serve the plant could hide the owner's counters).
    let answerable = match concrete {
        Some(name) => shared.fleet.owns(&shared.id, name),
        None => !shared.fleet.share || shared.fleet.roster().members().list().len() <= 1,
    };
    if !any && answerable {
        reply_error(q, format!("no plant seen for {key}")).await;
    }
}
