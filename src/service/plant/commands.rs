//! The plant's state between samples and its `.../control/fault` queryable: a fault
//! command is applied from the next sample on (its ack says what is in force and, for
//! a simulated model made unstable, warns), or refused with the reason and the plant
//! unchanged; a command with a duration ends at its sample.

use std::collections::BTreeMap;
use std::time::Instant;

use zenoh::query::Query;

use super::DIVERGENCE_LIMIT;
use super::history::History;
use super::source::Source;
use crate::config::Config;
use crate::message::{FaultAck, FaultCommand, PlantStatus, Schema};
use crate::numeric::sim::Plant;
use crate::service::{reply_error, reply_json};

/// One plant task's state: what it runs, the faults in force and its counters.
pub(super) struct Runner {
    pub(super) name: String,
    pub(super) config: Config,
    pub(super) plant: Source,
    /// Commanded faults that end at a sample: direction index → first sample without.
    pub(super) until: BTreeMap<usize, u64>,
    pub(super) status: PlantStatus,
    pub(super) started: Option<Instant>,
    pub(super) history: History,
}

impl Runner {
    /// A runner of `plant` named `name`, keeping `history` samples for its queryable.
    pub(super) fn new(name: String, config: Config, plant: Source, history: usize) -> Self {
        let (m, l) = (config.model().n_inputs(), config.model().n_outputs());
        Self {
            status: PlantStatus {
                role: "plant".into(),
                plant: name.clone(),
                ..PlantStatus::default()
            },
            name,
            config,
            plant,
            until: BTreeMap::new(),
            started: None,
            history: History::new(history, m, l),
        }
    }

    /// δ in force per direction name.
    pub(super) fn deltas(&self) -> BTreeMap<String, f64> {
        self.plant
            .names()
            .zip(self.plant.deltas())
            .map(|(d, &v)| (d.to_string(), v))
            .collect()
    }

    /// Apply a command from the next sample on, or say why not (plant unchanged).
    pub(super) fn apply(&mut self, payload: Option<&[u8]>) -> Result<FaultAck, String> {
        let bytes = payload.ok_or(
            "empty command: send JSON such as {\"direction\": \"a_row1\", \"delta\": 0.3}",
        )?;
        let cmd: FaultCommand = serde_json::from_slice(bytes).map_err(|e| {
            format!("malformed command ({e}); expected {{\"direction\": NAME, \"delta\": NUMBER, \"duration_samples\": N}} or {{\"clear\": true}}")
        })?;
        if cmd.clear {
            return self.clear(&cmd);
        }
        let from_k = self.plant.k();
        let name = cmd.direction.ok_or("missing \"direction\"")?;
        let delta = cmd.delta.ok_or("missing \"delta\"")?.value()?;
        self.config
            .check_delta(&name, delta)
            .map_err(|e| e.to_string())?;
        if cmd.duration_samples == Some(0) {
            return Err("duration_samples must be at least 1".into());
        }
        let until_k = match cmd.duration_samples {
            Some(d) => Some(from_k.checked_add(d).ok_or_else(|| {
                format!("duration_samples {d} from sample {from_k} runs past the last sample index")
            })?),
            None => None,
        };
        let idx = self.plant.direction_index(&name)?;
        self.plant.set_fault(&name, delta)?;
        match until_k {
            Some(u) => self.until.insert(idx, u),
            None => self.until.remove(&idx),
        };
        Ok(self.ack(from_k, until_k))
    }

    /// A clear command: δ = 0 along its direction, or along all.
    fn clear(&mut self, cmd: &FaultCommand) -> Result<FaultAck, String> {
        if cmd.delta.is_some() {
            return Err("a clear command takes no delta".into());
        }
        let from_k = self.plant.k();
        let names: Vec<String> = self.plant.names().map(str::to_string).collect();
        let targets: Vec<usize> = match &cmd.direction {
            Some(name) => vec![self.plant.direction_index(name)?],
            None => (0..names.len()).collect(),
        };
        for idx in targets {
            self.plant.set_fault(&names[idx], 0.0)?;
            self.until.remove(&idx);
        }
        Ok(self.ack(from_k, None))
    }

    fn ack(&self, from_k: u64, until_k: Option<u64>) -> FaultAck {
        let warning = self.plant.dynamics().unstable().map(|rho| {
            format!(
                "the plant is now unstable (spectral radius {rho:.4}): its outputs will grow \
                 until |y| > {DIVERGENCE_LIMIT:e}, where it stops publishing (status: diverged_at_k)"
            )
        });
        if let Some(w) = &warning {
            tracing::warn!(plant = %self.name, "{w}");
        }
        FaultAck {
            schema: Schema,
            ok: true,
            plant: self.name.clone(),
            applied: self.deltas(),
            from_k,
            until_k,
            warning,
        }
    }

    /// End the commanded faults whose last sample was the one before `k`.
    pub(super) fn expire_faults(&mut self, k: u64) {
        let expired: Vec<usize> = self
            .until
            .iter()
            .filter(|&(_, &u)| u == k)
            .map(|(&d, _)| d)
            .collect();
        for d in expired {
            self.until.remove(&d);
            // `until` holds indices that `direction_index` gave: the name is there.
            let Some(name) = self.plant.names().nth(d).map(str::to_string) else {
                tracing::error!(plant = %self.name, direction = d, "an expired fault names no direction");
                continue;
            };
            // A known direction set to 0: cannot be refused.
            if let Err(e) = self.plant.set_fault(&name, 0.0) {
                tracing::error!(plant = %self.name, error = %e, "cannot clear an expired fault");
            }
        }
    }

    /// The status now (k, δ in force, the measured rate).
    pub(super) fn snapshot(&mut self) -> PlantStatus {
        self.status.k = self.plant.k();
        self.status.deltas = self.deltas();
        self.status.rate_hz = match self.started {
            Some(t0) if self.status.published > 1 => {
                (self.status.published - 1) as f64 / t0.elapsed().as_secs_f64().max(1e-9)
            }
            _ => 0.0,
        };
        self.status.clone()
    }

    /// Take a command from the control queryable: apply it and answer the ack on the
    /// queryable's own `key` (a command sent to a wildcard reaches several plants, and
    /// each ack must say whose it is), or the reason it was refused.
    pub(super) async fn command(&mut self, query: &Query, key: &zenoh::key_expr::KeyExpr<'_>) {
        let result = self.apply(query.payload().map(|p| p.to_bytes()).as_deref());
        match result {
            Ok(ack) => {
                self.status.commands_applied += 1;
                tracing::info!(plant = %self.name, applied = ?ack.applied, from_k = ack.from_k, "fault command applied");
                reply_json(query, key.as_str(), &ack).await;
            }
            Err(message) => {
                self.status.commands_rejected += 1;
                tracing::warn!(plant = %self.name, %message, "fault command refused");
                reply_error(query, message).await;
            }
        }
    }
}

/// What the control queryable of `plant` (built from `config`) answers to the command
/// `payload` at sample `plant.k()`: the ack, with the command applied to `plant`, or the
/// reason it was refused, with `plant` unchanged. The plant task's own path, without
/// zenoh (for tests and fuzzing).
///
/// # Errors
/// The refusal's reason, as sent in the `reply_err`.
pub fn apply_command(
    config: &Config,
    plant: &mut Plant,
    payload: &[u8],
) -> Result<FaultAck, String> {
    let mut runner = Runner::new(
        config.name().to_string(),
        config.clone(),
        Source::Sim(Box::new(plant.clone())),
        0,
    );
    let result = runner.apply(Some(payload));
    if let Source::Sim(p) = runner.plant {
        *plant = *p;
    }
    result
}
