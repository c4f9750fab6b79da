//! The generator: P simulated plants publishing on their io keys on a fixed schedule,
//! from one thread (plant i's messages spread evenly over the period; never ahead of
//! schedule; the worst lag behind it is reported).

use std::sync::atomic::Ordering::Relaxed;
use std::time::{Duration, Instant};

use zenoh::Session;
use zenoh::Wait;
use zenoh::bytes::Encoding;
use zenoh::key_expr::KeyExpr;
use zenoh::qos::CongestionControl;

use super::matcher::Receiver;
use super::{LoadOptions, WireForm};
use crate::config::Config;
use crate::numeric::sim::Plant;
use crate::service::keys::PlantKeys;
use crate::service::wire::{self, write_json_sample};
use crate::service::{ServiceError, zenoh_err};

/// What the publishing thread did.
pub(super) struct Published {
    pub(super) scheduled: u64,
    pub(super) samples: u64,
    pub(super) messages: u64,
    pub(super) max_lag_ns: u64,
}

/// The plants of a load run, their keys and the form of their messages.
pub(super) struct Generator {
    batch: usize,
    m: usize,
    l: usize,
    rate_hz: f64,
    duration: Duration,
    form: WireForm,
    encoding: Encoding,
    plants: Vec<Plant>,
    keys: Vec<KeyExpr<'static>>,
    /// Sample by sample, u then y, of the message in hand.
    values: Vec<f64>,
    /// One sample's inputs and outputs (reused).
    u: Vec<f64>,
    y: Vec<f64>,
}

impl Generator {
    /// The plants of `opts` (plant i with seed + i) in messages of `batch` samples.
    ///
    /// # Errors
    /// [`ServiceError`] when a plant cannot be built or a key is not valid.
    pub(super) fn new(
        config: &Config,
        opts: &LoadOptions,
        batch: usize,
    ) -> Result<Self, ServiceError> {
        let (m, l) = (config.model().n_inputs(), config.model().n_outputs());
        let mut plants = Vec::with_capacity(opts.plants);
        let mut keys = Vec::with_capacity(opts.plants);
        for i in 0..opts.plants {
            plants.push(config.plant(opts.seed.wrapping_add(i as u64))?);
            let k = PlantKeys::new(opts.prefix.as_str(), &format!("{}{i}", opts.names)).io();
            keys.push(KeyExpr::try_from(k).map_err(|e| ServiceError::Name(e.to_string()))?);
        }
        Ok(Self {
            batch,
            m,
            l,
            rate_hz: opts.rate_hz,
            duration: opts.duration,
            form: opts.form,
            encoding: match opts.form {
                WireForm::Json => Encoding::APPLICATION_JSON,
                WireForm::Binary => wire::binary_encoding(),
            },
            plants,
            keys,
            values: vec![0.0; batch * (m + l)],
            u: vec![0.0; m],
            y: vec![0.0; l],
        })
    }

    /// Wait (at most 20 s) until a diagnoser's subscription matches the plants' keys.
    /// No publisher per plant (see the diagnoser's Slot: per-plant zenoh declarations
    /// grow quadratically): one publisher on plant 0's key waits until the diagnoser's
    /// wildcard subscription matches, which then covers every plant.
    ///
    /// # Errors
    /// [`ServiceError`] when none matches in time, or zenoh fails.
    pub(super) async fn wait_for_diagnoser(&self, session: &Session) -> Result<(), ServiceError> {
        let probe = session
            .declare_publisher(self.keys[0].clone())
            .await
            .map_err(zenoh_err("declare io publisher"))?;
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            let status = probe.matching_status().await;
            if status.map_err(zenoh_err("matching status"))?.matching() {
                return Ok(());
            }
            if Instant::now() > deadline {
                return Err(ServiceError::Config(format!(
                    "no diagnoser subscribes to {} (is one running on this prefix?)",
                    probe.key_expr()
                )));
            }
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
    }

    /// The publishing thread: message j (all plants in turn) is due at start + j·period/P,
    /// where period = batch / rate is one plant's message period.
    ///
    /// # Errors
    /// [`ServiceError::Zenoh`] when a put fails.
    pub(super) fn run(
        mut self,
        session: &Session,
        receiver: &Receiver,
        start: Instant,
    ) -> Result<Published, ServiceError> {
        let p = self.plants.len() as u64;
        let batch = self.batch as u64;
        let step_ns = (self.batch as f64 / self.rate_hz * 1e9 / p as f64).max(1.0);
        // Messages due within the duration (each carries `batch` samples).
        let total = (self.duration.as_nanos() as f64 / step_ns).floor() as u64;
        let mut buf: Vec<u8> = Vec::with_capacity(64 + self.values.len() * 24);
        let mut ks = vec![0u64; self.plants.len()];
        let (mut max_lag, mut j) = (0u64, 0u64);
        while j < total {
            let due = (j as f64 * step_ns) as u64;
            let now = start.elapsed().as_nanos() as u64;
            // Sleep only for gaps of 0.2 ms or more (a message may go up to 0.2 ms early):
            // a wake-up per message would cost the generator more than the message.
            if due > now + 200_000 {
                std::thread::sleep(Duration::from_nanos(due - now));
                continue;
            }
            max_lag = max_lag.max(now.saturating_sub(due));
            let i = (j % p) as usize;
            self.encode(i, ks[i], &mut buf);
            let track = &receiver.tracks[i];
            let t_pub = receiver.t0.elapsed().as_nanos() as u64;
            for s in 0..batch {
                track.ring.set(ks[i] + s, t_pub);
            }
            track.published.fetch_add(batch, Relaxed);
            session
                .put(&self.keys[i], buf.clone())
                .encoding(self.encoding.clone())
                .timestamp(session.new_timestamp())
                .congestion_control(CongestionControl::Block)
                .wait()
                .map_err(zenoh_err("publish sample"))?;
            ks[i] += batch;
            j += 1;
        }
        Ok(Published {
            scheduled: total * batch,
            samples: j * batch,
            messages: j,
            max_lag_ns: max_lag,
        })
    }

    /// Step plant i through one message's samples from k0 and encode them into `buf`.
    fn encode(&mut self, i: usize, k0: u64, buf: &mut Vec<u8>) {
        let (m, l) = (self.m, self.l);
        for row in self.values.chunks_exact_mut(m + l) {
            self.plants[i].step(&mut self.u, &mut self.y);
            row[..m].copy_from_slice(&self.u);
            row[m..].copy_from_slice(&self.y);
        }
        buf.clear();
        match (self.form, self.batch) {
            (WireForm::Json, 1) => {
                let t = k0 as f64 * self.batch as f64 / self.rate_hz;
                write_json_sample(buf, k0, t, &self.values[..m], &self.values[m..]);
            }
            (WireForm::Json, _) => wire::write_json_batch(buf, k0, m, l, &self.values),
            (WireForm::Binary, _) => wire::write_binary_batch(buf, k0, m, l, &self.values),
        }
    }
}
