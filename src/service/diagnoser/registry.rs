//! The plants a diagnoser knows, their counters, and the status replies built from them.

use std::collections::{BTreeMap, HashMap};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use crate::message::{DiagnoserStatus, ModelInfo, PlantCounters, Schema, Totals};
use crate::service::keys::{self, PlantKeys};
use crate::service::stats::{PlantEntry, PlantStats, process_usage};
use crate::service::{reply_error, reply_json};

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

/// Plants by name, in the order first seen.
#[derive(Default)]
pub(super) struct Registry {
    pub(super) by_name: HashMap<Arc<str>, Arc<PlantEntry>>,
    pub(super) per_worker: Vec<usize>,
}

pub(super) struct Shared {
    pub(super) registry: Mutex<Registry>,
    pub(super) started: Instant,
    /// Nanoseconds inside `Estimator::push`, per worker.
    pub(super) push_ns: Vec<AtomicU64>,
    pub(super) unroutable: AtomicU64,
    pub(super) id: String,
    pub(super) workers: usize,
    pub(super) model: ModelInfo,
}

impl Shared {
    pub(super) fn registry(&self) -> std::sync::MutexGuard<'_, Registry> {
        // A poisoned lock only means a thread panicked while inserting a plant; the
        // map is still usable.
        self.registry.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The plant's entry, made (and given the next worker in turn) on first sight.
    pub(super) fn entry(&self, name: &str) -> Arc<PlantEntry> {
        let mut reg = self.registry();
        if let Some(e) = reg.by_name.get(name) {
            return e.clone();
        }
        let worker = reg.by_name.len() % self.workers;
        if reg.per_worker.len() < self.workers {
            reg.per_worker.resize(self.workers, 0);
        }
        let slot = reg.per_worker[worker];
        reg.per_worker[worker] += 1;
        let name: Arc<str> = Arc::from(name);
        let e = Arc::new(PlantEntry {
            name: name.clone(),
            worker,
            slot,
            stats: PlantStats::default(),
        });
        reg.by_name.insert(name, e.clone());
        e
    }

    pub(super) fn entries(&self) -> Vec<Arc<PlantEntry>> {
        self.registry().by_name.values().cloned().collect()
    }

    pub(super) fn find(&self, name: &str) -> Option<Arc<PlantEntry>> {
        self.registry().by_name.get(name).cloned()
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
            .map(|e| (e.name.to_string(), e.stats.snapshot(self.started)))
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
            totals: Totals::of(plants.values()),
            plants: (!q.omit_plants).then_some(plants),
            model: self.model.clone(),
        }
    }
}

/// Answer `<prefix>/<plant>/status/diagnoser`: one reply per plant the key covers.
pub(super) async fn reply_plant_status(q: &zenoh::query::Query, shared: &Shared, prefix: &str) {
    let key = q.key_expr().to_string();
    let concrete = keys::plant_of(prefix, &key).filter(|p| !p.contains(['*', '$']));
    let mut any = false;
    match concrete {
        // One plant named: a direct look-up, not a scan of every plant.
        Some(name) => {
            if let Some(e) = shared.find(name) {
                any = true;
                reply_json(q, &key, &e.stats.snapshot(shared.started)).await;
            }
        }
        None => {
            for e in shared.entries() {
                let k = PlantKeys::new(prefix, &e.name).diagnoser_status();
                let matches = zenoh::key_expr::KeyExpr::try_from(k.as_str())
                    .is_ok_and(|ke| q.key_expr().intersects(&ke));
                if matches {
                    any = true;
                    reply_json(q, &k, &e.stats.snapshot(shared.started)).await;
                }
            }
        }
    }
    if !any {
        reply_error(q, format!("no plant seen for {key}")).await;
    }
}
