//! The per-sample pipeline of one plant: window → identify → Markov → residue → detect
//! → estimate. [`Estimator::push`] produces the Estimate message that `replay` prints and
//! the daemon publishes; after the first full window it allocates nothing (the message
//! reuses its buffers; only an identification error formats a string).

use std::sync::Arc;

use crate::config::{ClearReference, Config};
use crate::estimator::detect::{Thresholds, residue_norm};
use crate::estimator::evidence::Evidence;
use crate::estimator::features::features_into;
use crate::estimator::fit::{FitError, MarkovFitter, fit_markov_count, isolate};
use crate::estimator::model_file::{FaultModel, IsolationCalibration, ModelFileError};
use crate::estimator::sequential::{Detector, SequentialCalibration, Step};
use crate::message::{
    Alarm, AlarmEvent, DetectionRule, Estimate, HealthState, MatrixList, WindowReset,
};
use crate::numeric::error::IdentError;
use crate::numeric::ident::SlidingIdentifier;
use crate::numeric::model::{Markov, MarkovScratch};
use crate::numeric::nn::Mlp;
use crate::numeric::residue::Residue;

/// Why an [`Estimator`] cannot be built.
#[derive(Debug, thiserror::Error)]
pub enum EstimatorError {
    /// The model file does not belong to the config.
    #[error(transparent)]
    ModelFile(#[from] ModelFileError),
    /// Bad identification settings.
    #[error(transparent)]
    Ident(#[from] IdentError),
    /// Bad fit settings.
    #[error(transparent)]
    Fit(#[from] FitError),
    /// Nothing to isolate or size.
    #[error("the config has no [[fault]] direction: the estimator needs at least one")]
    NoDirections,
}

/// The diagnosis state of one plant.
#[derive(Debug)]
pub struct Estimator {
    identifier: SlidingIdentifier,
    nominal: Markov,
    markov: Markov,
    scratch: MarkovScratch,
    residue: Residue,
    fitter: MarkovFitter,
    networks: Vec<Mlp>,
    names: Vec<Arc<str>>,
    thresholds: Thresholds,
    /// K, the Markov parameters in the residue, the features and the message.
    k_max: usize,
    features: Vec<f64>,
    estimate: Estimate,
    /// Buffers of `estimate.markov` / `.residue` while those are null.
    spare: [MatrixList; 2],
    /// Why the window was last emptied, for the next Estimate.
    pending_reset: Option<WindowReset>,
    rule: DetectionRule,
    /// The isolation calibration: the one-window margin level (None: `isolated` stays
    /// null) and the accumulated levels where `train` made them.
    isolation: Option<IsolationCalibration>,
    /// The active alarm's accumulated evidence.
    evidence: Evidence,
    /// The sequential rule's calibration (with `rule` = sequential).
    sequential: Option<SequentialCalibration>,
    detector: Detector,
    /// The id (sample of the raise) of the active alarm.
    active: Option<u64>,
    /// State of the last identified window.
    last_state: Option<HealthState>,
    /// The alarm of the last sample, when `alarm_ready`.
    alarm: Alarm,
    alarm_ready: bool,
    /// The operating point (u then y) taken off every sample, and the sample centred on
    /// it (reused); empty when the operating point is zero.
    offset: Vec<f64>,
    centred: Vec<f64>,
}

impl Estimator {
    /// An estimator for `config`'s plant with the networks and thresholds of `model`.
    ///
    /// # Errors
    /// [`EstimatorError`] when the model file does not fit the config.
    pub fn new(config: &Config, model: &FaultModel) -> Result<Self, EstimatorError> {
        if config.faults().is_empty() {
            return Err(EstimatorError::NoDirections);
        }
        model.check_against(config)?;
        let identifier = SlidingIdentifier::new(config.ident().clone())?;
        let (m, l, k) = (
            config.model().n_inputs(),
            config.model().n_outputs(),
            config.markov(),
        );
        let k_fit = fit_markov_count(config);
        let fitter = MarkovFitter::for_model(config, model)?;
        let rule = config.detection().rule;
        // check_against refused a sequential rule without its calibration.
        let sequential = match rule {
            DetectionRule::Sequential => model.sequential.clone(),
            DetectionRule::Window => None,
        };
        let threshold = sequential.as_ref().map_or(1.0, |s| s.threshold);
        let detector = match (config.detection().clear_reference, &sequential) {
            (ClearReference::Base, Some(s)) => {
                Detector::with_clear_reference(threshold, s.base_level)
            }
            _ => Detector::new(threshold),
        };
        let op = config.operating_point();
        let offset: Vec<f64> = op.input.iter().chain(&op.output).copied().collect();
        let offset = if offset.iter().all(|&o| o == 0.0) {
            Vec::new()
        } else {
            offset
        };
        Ok(Self {
            centred: vec![0.0; offset.len()],
            offset,
            rule,
            isolation: model.isolation.clone(),
            evidence: Evidence::new(config.faults().len(), config.ident().window_len()),
            sequential,
            detector,
            active: None,
            last_state: None,
            alarm: Alarm {
                rule: Some(rule),
                ..Alarm::stale(0, None, None)
            },
            alarm_ready: false,
            identifier,
            nominal: config.model().markov(k_fit),
            markov: Markov::new(l, m, k_fit),
            scratch: MarkovScratch::default(),
            residue: Residue::new(l, m, k),
            fitter,
            networks: model.directions.iter().map(|d| d.network.clone()).collect(),
            names: config
                .faults()
                .iter()
                .map(|f| Arc::from(f.direction.name.as_str()))
                .collect(),
            thresholds: model.thresholds,
            k_max: k,
            features: Vec::with_capacity(k * l * m),
            estimate: Estimate::default(),
            spare: Default::default(),
            pending_reset: None,
        })
    }

    /// The thresholds in use.
    pub fn thresholds(&self) -> &Thresholds {
        &self.thresholds
    }

    /// The calibrated isolation margin level, if the model file has one.
    pub fn isolation_level(&self) -> Option<f64> {
        self.isolation.as_ref().map(|c| c.level)
    }

    /// The rule that raises and clears alarms.
    pub fn rule(&self) -> DetectionRule {
        self.rule
    }

    /// The score at which the rule raises an alarm (κ; 1 for the window rule, whose
    /// score is a ratio to the per-window thresholds).
    pub fn score_threshold(&self) -> f64 {
        match self.rule {
            DetectionRule::Sequential => self.detector.threshold(),
            DetectionRule::Window => 1.0,
        }
    }

    /// Name the diagnoser that runs this estimator in every Estimate and Alarm it makes
    /// (`diagnoser`; null by default, offline).
    pub fn set_diagnoser(&mut self, id: Arc<str>) {
        self.estimate.diagnoser = Some(id.clone());
        self.alarm.diagnoser = Some(id);
    }

    /// The diagnoser named in its messages ([`Estimator::set_diagnoser`]).
    pub fn diagnoser(&self) -> Option<Arc<str>> {
        self.estimate.diagnoser.clone()
    }

    /// Continue the alarm `id`, raised elsewhere, as this estimator's active alarm in
    /// `state` (its last state): the next windows update or clear it under its id
    /// instead of raising another (a plant handed over from another diagnoser with its
    /// alarm active). Under the sequential rule its evidence starts at the cap κ.
    pub fn resume_alarm(&mut self, id: u64, state: Option<HealthState>) {
        self.active = Some(id);
        self.last_state = state;
        if self.sequential.is_some() {
            self.detector.resume();
        }
    }

    /// The id (sample of the raise) of the active alarm, if any.
    pub fn active_alarm(&self) -> Option<u64> {
        self.active
    }

    /// The alarm raised, updated or cleared by the last [`Estimator::push`], if it made
    /// one: the service publishes it as it is.
    pub fn alarm(&self) -> Option<&Alarm> {
        self.alarm_ready.then_some(&self.alarm)
    }

    /// Samples held (up to the window length T).
    pub fn window_fill(&self) -> usize {
        self.identifier.window_fill()
    }

    /// Window length T.
    pub fn window_len(&self) -> usize {
        self.identifier.window_len()
    }

    /// Forget the window (e.g. after a gap in the sample stream).
    pub fn reset(&mut self) {
        self.identifier.reset();
        self.fitter.reset();
    }

    /// Forget the window for `why`, which the next Estimate states in `reset`.
    pub fn reset_for(&mut self, why: WindowReset) {
        self.reset();
        self.pending_reset = Some(why);
    }

    /// Take sample `k` (in the plant's units: the configured operating point, `[plant]
    /// input_offset` and `output_offset`, is taken off) and return the Estimate of the
    /// window ending at it.
    ///
    /// # Errors
    /// [`IdentError::Dimension`] or [`IdentError::NonFinite`] for a sample that cannot
    /// enter the window; the window is then unchanged. An identification failure is not
    /// an error: the Estimate carries it in `error`.
    pub fn push(&mut self, k: u64, u: &[f64], y: &[f64]) -> Result<&Estimate, IdentError> {
        self.push_sample(u, y)?;
        self.alarm_ready = false;
        let est = &mut self.estimate;
        est.k = k;
        est.alarm_id = self.active;
        est.error = None;
        est.reset = self.pending_reset.take();
        if !self.identifier.is_full() {
            clear_numbers(est, &mut self.spare);
            return Ok(&self.estimate);
        }
        let result = match self.identifier.identify() {
            Ok(r) => r,
            Err(e) => {
                clear_numbers(est, &mut self.spare);
                est.error = Some(e.to_string());
                self.fitter.reset();
                return Ok(&self.estimate);
            }
        };
        let consistency = result.report.consistency;
        est.n = Some(result.report.n_states);
        est.path = Some(result.report.path);
        result
            .model
            .markov_into(&mut self.markov, &mut self.scratch);
        self.residue.compute_into(&self.nominal, &self.markov);
        let norm = residue_norm(&self.residue);
        est.consistency = Some(consistency);
        est.residue_norm = Some(norm);
        let (state, score, active) = self.detect(consistency, norm);
        let est = &mut self.estimate;
        est.state = Some(state);
        est.score = Some(score);
        let [spare_markov, spare_residue] = &mut self.spare;
        est.markov
            .get_or_insert_with(|| std::mem::take(spare_markov))
            .set_from(&self.markov.h[..=self.k_max]);
        est.residue
            .get_or_insert_with(|| std::mem::take(spare_residue))
            .set_from(&self.residue.r);
        self.estimate_delta(state, active);
        self.alarm_step(k, state, active);
        Ok(&self.estimate)
    }

    /// Push one sample into the window, centred on the operating point when the config
    /// has one ([plant] offsets). A sample of the wrong size goes on unchanged, to be
    /// refused by the identifier with the reason.
    fn push_sample(&mut self, u: &[f64], y: &[f64]) -> Result<(), IdentError> {
        let m = u.len();
        if !self.offset.is_empty() && m + y.len() == self.offset.len() {
            for ((c, v), o) in self
                .centred
                .iter_mut()
                .zip(u.iter().chain(y))
                .zip(&self.offset)
            {
                *c = v - o;
            }
            self.identifier.push(&self.centred[..m], &self.centred[m..])
        } else {
            self.identifier.push(u, y)
        }
    }

    /// The health state, the score and whether an alarm is active after this window:
    /// the sequential rule's CUSUM of window scores, or the window rule's thresholds.
    fn detect(&mut self, consistency: f64, norm: f64) -> (HealthState, f64, bool) {
        match &self.sequential {
            Some(seq) => {
                let r = self.residue.r.iter().flat_map(|m| {
                    (0..m.nrows()).flat_map(move |row| (0..m.ncols()).map(move |c| m[(row, c)]))
                });
                let z = seq.score(consistency, r);
                let step = self.detector.step(z);
                let state = if !self.detector.active() {
                    HealthState::Healthy
                } else if consistency > self.thresholds.consistency {
                    HealthState::Transient
                } else {
                    HealthState::Faulty
                };
                debug_assert!(step != Step::Raise || self.active.is_none());
                (state, z, self.detector.active())
            }
            None => {
                let t = &self.thresholds;
                let state = t.classify(consistency, norm);
                let ratio = (consistency / t.consistency).max(norm / t.residue);
                (state, ratio, state != HealthState::Healthy)
            }
        }
    }

    /// δ̂ of every direction's fit, the isolation (from the alarm's accumulated evidence
    /// where `train` calibrated its levels), and the winner's network δ̂.
    fn estimate_delta(&mut self, state: HealthState, active: bool) {
        let est = &mut self.estimate;
        let fits = self.fitter.fit(&self.markov);
        let iso = isolate(fits);
        if !active {
            self.evidence.clear();
        } else if state == HealthState::Faulty {
            self.evidence.add(fits);
        }
        let winner = &fits[iso.winner];
        est.delta_model = Some(winner.delta);
        est.delta_model_stderr = Some(winner.stderr);
        est.direction = Some(self.names[iso.winner].clone());
        est.margin = iso.margin;
        est.runner_up = iso.runner_up.map(|d| self.names[d].clone());
        est.isolated = match (self.isolation.as_ref().map(|c| c.level), iso.margin) {
            // Faulty windows only, as calibrated (a transient window mixes the systems
            // before and after the change).
            (Some(level), Some(margin)) if state == HealthState::Faulty && margin >= level => {
                Some(self.names[iso.winner].clone())
            }
            _ => None,
        };
        let acc = self.evidence.summary();
        est.evidence_windows = active.then(|| self.evidence.windows());
        est.direction_accumulated = acc.map(|a| self.names[a.winner].clone());
        est.margin_accumulated = acc.and_then(|a| a.margin);
        est.delta_accumulated = acc.map(|a| a.delta);
        est.delta_accumulated_stderr = acc.map(|a| a.stderr);
        let calibrated = self
            .isolation
            .as_ref()
            .filter(|c| !c.accumulated.is_empty());
        // The accumulated rule where its level at this count is calibrated (finite: the
        // streams showed the wrong-decision bound), else the one-window rule stands.
        if let (Some(cal), Some(a)) = (calibrated, acc) {
            let level = cal.level_for(usize::try_from(a.windows).unwrap_or(usize::MAX));
            if level.is_finite() {
                est.isolated = a
                    .margin
                    .filter(|&m| m >= level)
                    .map(|_| self.names[a.winner].clone());
            }
        }
        features_into(&self.markov, self.k_max, &mut self.features);
        let mut out = [0.0];
        self.networks[iso.winner].predict_into(&self.features, &mut out);
        est.delta_ann = Some(out[0]);
    }

    /// Whether `isolated` comes from accumulated evidence (then a change of it is an
    /// alarm update).
    fn accumulating(&self) -> bool {
        let c = usize::try_from(self.evidence.windows()).unwrap_or(usize::MAX);
        c > 0
            && self
                .isolation
                .as_ref()
                .is_some_and(|cal| !cal.accumulated.is_empty() && cal.level_for(c).is_finite())
    }

    /// Raise, update or clear the alarm (filled in `alarm`, flagged `alarm_ready`) and
    /// stamp the Estimate with the active alarm's id.
    fn alarm_step(&mut self, k: u64, state: HealthState, active: bool) {
        let event = match (self.active, active) {
            (None, true) => {
                self.active = Some(k);
                Some(AlarmEvent::Raise)
            }
            (Some(_), false) => Some(AlarmEvent::Clear),
            (Some(_), true) if self.last_state != Some(state) => Some(AlarmEvent::Update),
            (Some(_), true)
                if self.accumulating() && self.alarm.isolated != self.estimate.isolated =>
            {
                Some(AlarmEvent::Update)
            }
            _ => None,
        };
        if let Some(event) = event {
            let threshold = Some(self.score_threshold());
            self.alarm.fill(
                event,
                self.active,
                self.last_state,
                &self.estimate,
                threshold,
            );
            self.alarm_ready = true;
        }
        if !active {
            self.active = None;
        }
        self.last_state = Some(state);
        self.estimate.alarm_id = self.active;
    }
}

/// Null every number, keeping the matrix buffers in `spare` for reuse.
fn clear_numbers(est: &mut Estimate, spare: &mut [MatrixList; 2]) {
    est.state = None;
    est.consistency = None;
    est.n = None;
    est.path = None;
    if let Some(b) = est.markov.take() {
        spare[0] = b;
    }
    if let Some(b) = est.residue.take() {
        spare[1] = b;
    }
    est.residue_norm = None;
    est.delta_ann = None;
    est.delta_model = None;
    est.delta_model_stderr = None;
    est.direction = None;
    est.margin = None;
    est.runner_up = None;
    est.isolated = None;
    est.evidence_windows = None;
    est.direction_accumulated = None;
    est.margin_accumulated = None;
    est.delta_accumulated = None;
    est.delta_accumulated_stderr = None;
    est.score = None;
}
