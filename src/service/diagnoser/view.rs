//! The diagnoser's counters as the HTTP side reads them ([`crate::service::http::Source`]):
//! the registry's per-plant atomics, the workers' queue depths and their
//! identification-time histograms, read when a page or a scrape asks.

use std::sync::Arc;
use std::sync::atomic::Ordering::Relaxed;

use std::time::Duration;

use crate::message::{AlarmCommand, AlarmList, PlantCounters};
use crate::service::client::Client;
use crate::service::http::{CommandFuture, ServiceNumbers, Source};
use crate::service::ident_time::IdentTimeSnapshot;
use crate::service::stats::process_usage;

use super::registry::Shared;
use super::router::Job;

/// The registry and the workers' queues.
pub(super) struct View {
    pub(super) shared: Arc<Shared>,
    pub(super) queues: Vec<flume::Sender<Job>>,
    pub(super) queue_capacity: usize,
    /// Where the page's alarm commands go (to every diagnoser, as `markov-fdi ack` does).
    pub(super) session: zenoh::Session,
    pub(super) prefix: String,
}

/// How long the page's alarm command waits for the diagnosers.
const COMMAND_TIMEOUT: Duration = Duration::from_secs(5);

impl Source for View {
    fn plant(&self, name: &str) -> Option<PlantCounters> {
        self.shared.find(name).map(|e| self.shared.counters(&e))
    }

    fn plants(&self) -> Vec<(Arc<str>, PlantCounters)> {
        self.shared
            .entries()
            .into_iter()
            .map(|e| (e.name.clone(), self.shared.counters(&e)))
            .collect()
    }

    fn uptime_s(&self) -> f64 {
        self.shared.started.elapsed().as_secs_f64()
    }

    fn alarms(&self) -> AlarmList {
        self.shared.book.list()
    }

    fn alarm_command(
        &self,
        plant: String,
        operator: String,
        command: AlarmCommand,
    ) -> CommandFuture {
        let (session, prefix) = (self.session.clone(), self.prefix.clone());
        Box::pin(async move {
            let client = Client::new(session, &prefix).map_err(|e| e.to_string())?;
            client
                .alarm_command(&plant, &operator, &command, COMMAND_TIMEOUT)
                .await
                .map_err(|e| match e {
                    crate::service::client::QueryError::Refused { reason, .. } => reason,
                    other => other.to_string(),
                })
        })
    }

    fn service(&self) -> ServiceNumbers {
        let s = &self.shared;
        let (cpu_s, rss_bytes) = process_usage();
        ServiceNumbers {
            id: s.id.clone(),
            workers: s.workers,
            uptime_s: s.started.elapsed().as_secs_f64(),
            unroutable: s.unroutable.load(Relaxed),
            max_plants: s.max_plants,
            refused_plants: s.refused_plants.load(Relaxed),
            evicted_plants: s.evicted_plants.load(Relaxed),
            evicted_samples: s.evicted_samples.load(Relaxed),
            fleet_members: if s.fleet.share {
                s.fleet.roster().members().list().len()
            } else {
                0
            },
            not_owned: s.fleet.not_owned.load(Relaxed),
            released_plants: s.fleet.released_plants.load(Relaxed),
            journal: s.journal.as_ref().map(|j| j.status()),
            alarms: s.book.counts(),
            queue_depth: self.queues.iter().map(flume::Sender::len).collect(),
            queue_capacity: self.queue_capacity,
            ident: IdentTimeSnapshot::of(&s.ident_time),
            cpu_s,
            rss_bytes,
            consistency_threshold: Some(s.model.thresholds.consistency),
        }
    }
}
