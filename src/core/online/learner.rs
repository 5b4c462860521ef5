//! The learner: fit jobs, their health gates, and the slot of the model in use.
//!
//! Fits run off the control path. The loop asks for a job when one is due
//! ([`Learner::take_job`]: a plain copy of the rolling window into a reused snapshot, and with
//! the recursive learner a copy of its estimate), a worker runs [`run_fit_job`], and the
//! outcome comes back through [`Learner::finish`], which decides whether the new model replaces
//! the current one. The tick never waits for a fit.
//!
//! Two learners (`koopman.learner`): `batch` refits EDMD over the exploration data (the anchor)
//! and the window every `refit_period_s`; `recursive` ([`super::recursive`]) is updated sample
//! by sample in the tick, starts from the first batch model, and is rebuilt into the model in
//! use every `rls_rebuild_s`. A detected change ([`Learner::on_change`]) inflates the
//! recursive estimate's covariance, or makes the batch refits drop the anchor and train on
//! post-change data only; either's gates then validate on post-change data only.
//!
//! Gates, in order: the fit succeeds (or the estimate solves); A, B are finite; the condition
//! number is at most `gate_max_condition`; the horizon maps and predictor build; and, when
//! there is a current model and held-out data, the new model's multi-step (one horizon) error
//! on the newest `validation_s` of the window is at most `gate_margin` (`rls_gate_margin` for a
//! rebuild) times the current model's.

use super::pairing::RollingBuffer;
use super::recursive::{model_from_snapshot, Rls, RlsSettings, RlsSnapshot};
use super::Counters;
use crate::config::{Config, LearnerKind};
use crate::koopman::{self, Basis, Dataset, FitSettings, KoopmanModel};
use crate::newton::KoopmanPredictor;
use nalgebra::DMatrix;
use std::sync::Arc;

/// Health-gate settings of the online refit.
#[derive(Clone, Debug)]
pub struct GateSettings {
    /// Largest accepted condition number of the normalised Gram matrix.
    pub max_condition: f64,
    /// Accept if `err_new <= margin * err_current` on the held-out data.
    pub margin: f64,
}

/// A fit to run off the control path (see [`run_fit_job`]).
#[derive(Clone, Debug)]
pub struct FitJob {
    /// Sequence number.
    pub id: u64,
    /// The data.
    pub data: FitData,
    /// The model in use, to compare against.
    pub current: Option<Arc<KoopmanModel>>,
    /// Basis sources.
    pub basis: Vec<String>,
    /// States / inputs.
    pub states: Vec<String>,
    /// Inputs.
    pub inputs: Vec<String>,
    /// Outputs (for the predictor).
    pub outputs: Vec<String>,
    /// Model step (s).
    pub dt: f64,
    /// Horizon (s).
    pub horizon_s: f64,
    /// Horizon variant.
    pub variant: koopman::HorizonVariant,
    /// Ridge.
    pub ridge: f64,
    /// Gates.
    pub gates: GateSettings,
    /// Which learner (the first accepted model of the recursive one starts its estimate).
    pub learner: LearnerKind,
    /// The recursive estimator's settings.
    pub rls: RlsSettings,
}

impl FitJob {
    /// A job over `data` with the basis, step, horizon, ridge and gates of `cfg`, compared
    /// against `current`.
    pub fn new(cfg: &Config, id: u64, data: FitData, current: Option<Arc<KoopmanModel>>) -> Self {
        let c = cfg;
        // the recursive estimate's rebuilds have a margin of their own (see its ParamDef)
        let margin = match data {
            FitData::Recursive { .. } => c.koopman.rls_gate_margin,
            _ => c.koopman.gate_margin,
        };
        FitJob {
            id,
            data,
            current,
            basis: c.koopman.basis.clone(),
            states: c.plant.states.clone(),
            inputs: c.plant.inputs.clone(),
            outputs: c.controller.outputs.clone(),
            dt: c.controller.dt(),
            horizon_s: c.controller.horizon_s,
            variant: c.koopman.variant,
            ridge: c.koopman.ridge,
            gates: GateSettings {
                max_condition: c.koopman.gate_max_condition,
                margin,
            },
            learner: c.koopman.learner,
            rls: rls_settings(cfg, c.koopman.rls_memory_s),
        }
    }
}

/// The recursive estimator's settings from `cfg`, with memory `memory_s`.
fn rls_settings(cfg: &Config, memory_s: f64) -> RlsSettings {
    RlsSettings {
        memory_s,
        trace_max: cfg.koopman.rls_trace_max,
        dt: cfg.controller.dt(),
        instrument: cfg
            .koopman
            .rls_instrument
            .resolve(&cfg.controller.filter_measurement_std),
    }
}

/// The data of a fit job.
#[derive(Clone, Debug)]
pub enum FitData {
    /// Ready data sets and the per-state scale of the validation error.
    Prepared {
        /// Training pairs.
        train: Dataset,
        /// Held-out pairs (may be empty).
        valid: Dataset,
        /// Per-state scale.
        scale: Vec<f64>,
    },
    /// A snapshot of the rolling window (a plain copy of its arrays, cheap for the control
    /// loop); the worker splits it. `split: None`: everything trains (the first model);
    /// `Some(t)`: samples before `t` train (with `anchor` in front), the rest validate.
    Window {
        /// The snapshot.
        window: RollingBuffer,
        /// Train/validation split time.
        split: Option<f64>,
        /// Exploration data kept for every refit.
        anchor: Option<Arc<Dataset>>,
        /// Only samples from this time on train (after a detected change; else -infinity).
        since: f64,
    },
    /// A snapshot of the recursive estimate: the model is rebuilt from it, and validated on
    /// the window's samples from `valid_from` on.
    Recursive {
        /// The estimate.
        estimate: RlsSnapshot,
        /// The window (for the validation gate).
        window: RollingBuffer,
        /// Start of the validation data.
        valid_from: f64,
    },
}

impl FitData {
    fn prepare(&self) -> (Dataset, Dataset, Vec<f64>) {
        match self {
            FitData::Prepared {
                train,
                valid,
                scale,
            } => (train.clone(), valid.clone(), scale.clone()),
            FitData::Window {
                window,
                split,
                anchor,
                since,
            } => {
                let scale = window.state_scale();
                match split {
                    None => (
                        window.dataset(f64::NEG_INFINITY, f64::INFINITY),
                        Dataset::new(window.n, window.m),
                        scale,
                    ),
                    Some(t) => {
                        let mut train = match anchor {
                            Some(a) => (**a).clone(),
                            None => Dataset::new(window.n, window.m),
                        };
                        train.append(&window.dataset(*since, *t));
                        (train, window.dataset(*t, f64::INFINITY), scale)
                    }
                }
            }
            FitData::Recursive {
                window, valid_from, ..
            } => (
                Dataset::new(window.n, window.m),
                window.dataset(*valid_from, f64::INFINITY),
                window.state_scale(),
            ),
        }
    }
}

/// Verdict of the health gates.
#[derive(Clone, Debug, PartialEq)]
pub enum Verdict {
    /// Passed; swap it in.
    Accepted,
    /// Refused, with the reason.
    Rejected(String),
}

/// Result of a fit job.
pub struct FitOutcome {
    /// Job id.
    pub id: u64,
    /// The verdict.
    pub verdict: Verdict,
    /// The model and its ready predictor when accepted.
    pub model: Option<(Arc<KoopmanModel>, KoopmanPredictor)>,
    /// Held-out multi-step error of the new model (normalised), when computed.
    pub err_new: Option<f64>,
    /// The same for the current model.
    pub err_current: Option<f64>,
    /// The first model's training data (kept as the anchor when accepted).
    pub first_data: Option<Arc<Dataset>>,
    /// The window snapshot, handed back for reuse.
    pub window: Option<RollingBuffer>,
    /// The recursive estimate started from the first model (recursive learner).
    pub rls: Option<Box<Rls>>,
    /// The estimate snapshot, handed back for reuse.
    pub estimate: Option<RlsSnapshot>,
    /// The solved recursive estimate (scaled), when a recursive job's model is accepted.
    pub theta: Option<DMatrix<f64>>,
}

/// Fit, check and prepare a model; pure and blocking, meant for a worker thread.
///
/// Gates, in order: the fit succeeds; A, B are finite; the Gram condition number is at most
/// `max_condition`; the horizon maps and predictor build; and, when there is a current model
/// and held-out data, the new model's multi-step (one horizon) error on the held-out newest
/// data is at most `margin` times the current model's. The spectral radius is reported, not
/// gated: identified models of integrators and unstable plants sit slightly above 1.
pub fn run_fit_job(mut job: FitJob) -> FitOutcome {
    let (train, valid, scale) = job.data.prepare();
    let first = matches!(job.data, FitData::Window { split: None, .. });
    let mut out = check_fit(&job, &train, &valid, &scale);
    let (window, estimate) = match std::mem::replace(
        &mut job.data,
        FitData::Prepared {
            train: Dataset::new(0, 0),
            valid: Dataset::new(0, 0),
            scale: Vec::new(),
        },
    ) {
        FitData::Window { window, .. } => (Some(window), None),
        FitData::Recursive {
            window, estimate, ..
        } => (Some(window), Some(estimate)),
        FitData::Prepared { .. } => (None, None),
    };
    let accepted = out.verdict == Verdict::Accepted;
    // the recursive learner hands out window jobs only until its estimate exists: the first
    // model, or the first refit after a model loaded from a file
    if accepted && window.is_some() && estimate.is_none() && job.learner == LearnerKind::Recursive {
        out.rls = start_rls(&job, &out, &train);
    }
    if first && accepted {
        out.first_data = Some(Arc::new(train));
    }
    out.window = window;
    out.estimate = estimate;
    out
}

/// The recursive estimate from the first model and its training data (None if it cannot
/// start: the learner then keeps the first model and refits nothing).
fn start_rls(job: &FitJob, out: &FitOutcome, train: &Dataset) -> Option<Box<Rls>> {
    let (model, _) = out.model.as_ref()?;
    let basis = Basis::new(&job.basis, &job.states, &job.inputs).ok()?;
    Rls::new(basis, model, train, job.ridge, job.rls)
        .ok()
        .map(Box::new)
}

type Candidate = (KoopmanModel, Option<DMatrix<f64>>);

/// The candidate model: a batch fit of `train`, or the recursive estimate's snapshot solved
/// (with its scaled `Theta`).
fn candidate(
    job: &FitJob,
    basis: &Basis,
    train: &Dataset,
    valid: &Dataset,
) -> Result<Candidate, String> {
    if let FitData::Recursive { estimate, .. } = &job.data {
        let (states, inputs) = (&job.states, &job.inputs);
        return model_from_snapshot(estimate, basis, valid, job.dt, states, inputs)
            .map(|(m, theta)| (m, Some(theta)))
            .ok_or_else(|| "the recursive estimate has no solution".to_string());
    }
    koopman::fit(
        basis,
        train,
        job.dt,
        &job.states,
        &job.inputs,
        &FitSettings { ridge: job.ridge },
    )
    .map(|m| (m, None))
    .map_err(|e| format!("fit: {e}"))
}

fn check_fit(job: &FitJob, train: &Dataset, valid: &Dataset, scale: &[f64]) -> FitOutcome {
    let reject = |why: String, err_new, err_current| FitOutcome {
        id: job.id,
        verdict: Verdict::Rejected(why),
        model: None,
        err_new,
        err_current,
        first_data: None,
        window: None,
        rls: None,
        estimate: None,
        theta: None,
    };
    let basis = match Basis::new(&job.basis, &job.states, &job.inputs) {
        Ok(b) => b,
        Err(e) => return reject(format!("basis: {e}"), None, None),
    };
    let (model, theta) = match candidate(job, &basis, train, valid) {
        Ok(m) => m,
        Err(e) => return reject(e, None, None),
    };
    if !model.a.iter().chain(model.b.iter()).all(|v| v.is_finite()) {
        return reject("non-finite A or B".into(), None, None);
    }
    let cond = model.stats.condition_number;
    if cond.is_nan() || cond > job.gates.max_condition {
        return reject(
            format!(
                "condition number {cond:.3e} above {:.3e}",
                job.gates.max_condition
            ),
            None,
            None,
        );
    }
    let pred = match KoopmanPredictor::new(&model, &job.outputs, job.horizon_s, job.variant) {
        Ok(p) => p,
        Err(e) => return reject(format!("predictor: {e}"), None, None),
    };
    let steps = ((job.horizon_s / job.dt).round() as usize).max(1);
    let err_new = model.multi_step_error(&basis, valid, steps, scale);
    let err_current = job
        .current
        .as_ref()
        .and_then(|c| c.multi_step_error(&basis, valid, steps, scale));
    if let Some(e) = err_new {
        if !e.is_finite() {
            return reject("non-finite held-out error".into(), err_new, err_current);
        }
    }
    if let (Some(en), Some(ec)) = (err_new, err_current) {
        if en > job.gates.margin * ec {
            return reject(
                format!(
                    "held-out error {en:.3e} worse than the current model's {ec:.3e} x {}",
                    job.gates.margin
                ),
                err_new,
                err_current,
            );
        }
    }
    FitOutcome {
        id: job.id,
        verdict: Verdict::Accepted,
        model: Some((Arc::new(model), pred)),
        err_new,
        err_current,
        first_data: None,
        window: None,
        rls: None,
        estimate: None,
        theta,
    }
}

/// The model slot and the schedule of fit jobs.
#[derive(Default)]
pub(super) struct Learner {
    /// The model in use.
    pub model: Option<Arc<KoopmanModel>>,
    /// Its version (0: none yet).
    pub version: u32,
    /// The job out, if any.
    in_flight: Option<u64>,
    next_id: u64,
    /// When the next job is due (steady seconds; infinity: not scheduled).
    next_refit: f64,
    /// Why the last model was refused.
    pub last_rejection: Option<String>,
    /// The exploration data, kept for every refit (`koopman.keep_explore_data`).
    anchor: Option<Arc<Dataset>>,
    /// Newest sample time of the first model's data.
    first_data_until: f64,
    /// A window snapshot handed back by a worker, reused by the next job.
    spare_window: Option<RollingBuffer>,
    /// `~/freeze_learning`.
    pub frozen: bool,
    /// The recursive estimate (recursive learner, from the first model on).
    pub rls: Option<Box<Rls>>,
    /// An estimate snapshot handed back by a worker, reused by the next job.
    spare_estimate: Option<RlsSnapshot>,
    /// After a detected change: refits train (batch) and gates validate on samples from this
    /// time on.
    since: Option<f64>,
}

impl Learner {
    pub(super) fn new() -> Self {
        Self {
            next_id: 1,
            next_refit: f64::INFINITY,
            first_data_until: f64::NEG_INFINITY,
            ..Self::default()
        }
    }

    /// A job is due at `at`.
    pub(super) fn schedule(&mut self, at: f64) {
        self.next_refit = at;
    }

    /// Whether a job is out.
    pub(super) fn in_flight(&self) -> bool {
        self.in_flight.is_some()
    }

    /// Forget the model, the anchor, the estimate and any job out (its outcome is then stale).
    pub(super) fn reset(&mut self) {
        self.model = None;
        self.anchor = None;
        self.in_flight = None;
        self.next_refit = f64::INFINITY;
        self.rls = None;
        self.since = None;
    }

    /// A change was detected at `now`. The recursive learner divides its information by
    /// `monitor.inflation` (its covariance times that: the samples from now on decide, the
    /// model in use is the prior of directions they do not excite); the batch learner drops the
    /// exploration anchor and refits on post-change data only, the first time `react_s` after
    /// the detection. Either's gates then validate on post-change data only.
    pub(super) fn on_change(&mut self, cfg: &Config, now: f64) {
        match (cfg.koopman.learner, self.rls.as_mut()) {
            (LearnerKind::Recursive, Some(rls)) => rls.inflate(cfg.monitor.inflation),
            _ => {
                self.anchor = None;
                self.next_refit = now + cfg.monitor.react_s;
            }
        }
        // the old model wins on older data
        self.since = Some(now);
    }

    /// Runtime changes of the estimator's settings apply.
    pub(super) fn tick(&mut self, cfg: &Config) {
        if let Some(rls) = self.rls.as_mut() {
            let s = rls_settings(cfg, cfg.koopman.rls_memory_s);
            if rls.settings() != s {
                rls.set_settings(s);
            }
        }
    }

    /// A job over `buffer`, when one is due at `now` and none is out. The first (no model yet,
    /// exploration not ended) trains on everything; later ones hold out the newest
    /// `validation_s` and train on the anchor plus the rest (batch), or rebuild the model from
    /// the recursive estimate (recursive).
    pub(super) fn take_job(
        &mut self,
        cfg: &Config,
        now: f64,
        buffer: &RollingBuffer,
        explore_ended: bool,
        counters: &mut Counters,
    ) -> Option<FitJob> {
        if self.in_flight.is_some() || now < self.next_refit || self.frozen {
            return None;
        }
        let first = self.model.is_none();
        if first && explore_ended {
            return None;
        }
        let newest = buffer.newest_t()?;
        let oldest = buffer.oldest_t()?;
        // a plain copy of the ring into a reused snapshot: no per-sample work in the loop
        let mut window = self
            .spare_window
            .take()
            .unwrap_or_else(|| RollingBuffer::new(buffer.n, buffer.m, 2));
        window.clone_from(buffer);
        if first {
            self.first_data_until = newest;
        }
        let id = self.next_id;
        self.next_id += 1;
        self.in_flight = Some(id);
        counters.fits_attempted += 1;
        let valid_from = (newest - cfg.koopman.validation_s).max(oldest);
        let post_change = valid_from.max(self.since.unwrap_or(f64::NEG_INFINITY));
        let data = match self.rls.as_ref() {
            Some(rls) if !first => {
                self.next_refit = now + cfg.koopman.rls_rebuild_s;
                let mut estimate = self.spare_estimate.take().unwrap_or_default();
                estimate.clone_from(rls.estimate());
                FitData::Recursive {
                    estimate,
                    window,
                    valid_from: post_change,
                }
            }
            _ => {
                self.next_refit = now + cfg.koopman.refit_period_s;
                // after a change: hold out at most the newer half of the post-change data
                let split = match self.since {
                    Some(t) => valid_from.max(t + 0.5 * (newest - t)),
                    None => valid_from,
                };
                let since = self.since.unwrap_or(f64::NEG_INFINITY);
                FitData::Window {
                    window,
                    split: (!first).then_some(split),
                    anchor: self.anchor.clone(),
                    since,
                }
            }
        };
        Some(FitJob::new(cfg, id, data, self.model.clone()))
    }

    /// A job came back at `now`: the model and predictor to install, or why not. The first
    /// model's data becomes the anchor (and leaves `buffer`, which then holds closed-loop data
    /// only); its recursive estimate, if any, starts learning.
    pub(super) fn finish(
        &mut self,
        cfg: &Config,
        now: f64,
        mut outcome: FitOutcome,
        buffer: &mut RollingBuffer,
        counters: &mut Counters,
    ) -> Result<(Arc<KoopmanModel>, KoopmanPredictor), String> {
        if let Some(w) = outcome.window.take() {
            self.spare_window = Some(w);
        }
        if let Some(e) = outcome.estimate.take() {
            self.spare_estimate = Some(e);
        }
        if self.in_flight != Some(outcome.id) {
            // a job from before a model reset
            return Err("stale fit (the model was reset)".into());
        }
        self.in_flight = None;
        if let Some(data) = outcome.first_data.take() {
            let batch = cfg.koopman.learner == LearnerKind::Batch;
            if batch && cfg.koopman.keep_explore_data && self.anchor.is_none() {
                self.anchor = Some(data);
                buffer.trim_before(self.first_data_until + 1e-9);
            }
        }
        if let (Some(rls), false) = (outcome.rls.take(), self.frozen) {
            self.rls.get_or_insert(rls);
        }
        let refused = match (self.frozen, outcome.verdict, outcome.model) {
            // a fit that was running when learning was frozen: the model in use stays
            (true, _, _) => "learning frozen while the fit ran".to_string(),
            (false, Verdict::Accepted, Some(ready)) => {
                counters.fits_accepted += 1;
                if let (Some(rls), Some(theta)) = (self.rls.as_mut(), outcome.theta.as_ref()) {
                    // the model in use is where the directions without data stay
                    rls.set_reference(theta);
                }
                return Ok(ready);
            }
            (false, Verdict::Accepted, None) => {
                counters.fits_rejected += 1;
                return Err("accepted without a model".into());
            }
            (false, Verdict::Rejected(why), _) => why,
        };
        counters.fits_rejected += 1;
        self.last_rejection = Some(refused.clone());
        if self.model.is_none() {
            // try again with more data
            self.next_refit = now + cfg.koopman.refit_period_s;
        }
        Err(refused)
    }

    /// Put `model` in the slot.
    pub(super) fn install(&mut self, model: Arc<KoopmanModel>) {
        self.version += 1;
        self.model = Some(model);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::{Plant, Rk4};

    /// The shipped example with the batch learner (these tests are about its jobs).
    fn config() -> Config {
        let path = format!("{}/config/van_der_pol.yaml", env!("CARGO_MANIFEST_DIR"));
        let mut cfg = Config::load(std::path::Path::new(&path)).unwrap();
        cfg.koopman.learner = LearnerKind::Batch;
        cfg
    }

    /// 30 s of the true plant under a slow square wave, every 10 ms.
    fn window(cfg: &Config) -> RollingBuffer {
        let plant = cfg.plant.build();
        let mut b = RollingBuffer::new(2, 1, 4000);
        let (mut x, mut rk) = (vec![0.5, 0.0], Rk4::new(2));
        for k in 0..3000 {
            let u = [if (k / 37) % 2 == 0 { 2.0 } else { -2.0 }];
            b.push(k as f64 * 0.01, &x, &u, k == 0);
            rk.advance(plant.as_ref() as &dyn Plant, &mut x, &u, 0.01, 4);
        }
        b
    }

    #[test]
    fn jobs_follow_the_schedule_and_hold_out_the_newest_data() {
        let cfg = config(); // refit every 1 s, validation 2 s
        let buf = window(&cfg);
        let mut c = Counters::default();
        let mut l = Learner::new();
        assert!(
            l.take_job(&cfg, 0.0, &buf, false, &mut c).is_none(),
            "not scheduled"
        );
        l.schedule(5.0);
        assert!(
            l.take_job(&cfg, 4.9, &buf, false, &mut c).is_none(),
            "not due"
        );
        let first = l.take_job(&cfg, 5.0, &buf, false, &mut c).expect("due");
        assert!(matches!(first.data, FitData::Window { split: None, .. }));
        assert!(
            l.take_job(&cfg, 9.0, &buf, false, &mut c).is_none(),
            "one job out"
        );
        let out = run_fit_job(first);
        assert_eq!(out.verdict, Verdict::Accepted);
        let mut buf2 = buf.clone();
        let (model, _) = l
            .finish(&cfg, 5.5, out, &mut buf2, &mut c)
            .expect("accepted");
        l.install(model);
        // the first model's data became the anchor and left the window
        assert!(buf2.is_empty());
        assert_eq!(c.fits_attempted, 1);
        assert_eq!(c.fits_accepted, 1);
        // the next job is due one refit period after the first was handed out
        assert!(l.take_job(&cfg, 5.9, &buf, true, &mut c).is_none());
        let next = l
            .take_job(&cfg, 6.0, &buf, true, &mut c)
            .expect("refit due");
        match &next.data {
            FitData::Window { split, anchor, .. } => {
                let newest = 2999.0 * 0.01;
                assert_eq!(*split, Some(newest - cfg.koopman.validation_s));
                assert!(anchor.is_some());
            }
            _ => panic!("a window job"),
        }
        assert!(next.current.is_some());
    }

    #[test]
    fn stale_and_frozen_outcomes_never_replace_the_model() {
        let cfg = config();
        let buf = window(&cfg);
        let mut c = Counters::default();
        let mut l = Learner::new();
        l.schedule(0.0);
        let job = l.take_job(&cfg, 0.0, &buf, false, &mut c).unwrap();
        let out = run_fit_job(job);
        // a model reset while the job ran: its outcome is stale, and not counted
        l.reset();
        let mut b = buf.clone();
        let err = l.finish(&cfg, 1.0, out, &mut b, &mut c).unwrap_err();
        assert!(err.contains("stale"), "{err}");
        assert_eq!((c.fits_accepted, c.fits_rejected), (0, 0));
        assert!(l.model.is_none());
        // frozen while the job ran: discarded, counted, and retried later (no model yet)
        l.schedule(2.0);
        let job = l.take_job(&cfg, 2.0, &buf, false, &mut c).unwrap();
        l.frozen = true;
        let out = run_fit_job(job);
        assert_eq!(out.verdict, Verdict::Accepted);
        let err = l.finish(&cfg, 2.5, out, &mut b, &mut c).unwrap_err();
        assert!(err.contains("frozen"), "{err}");
        assert_eq!(c.fits_rejected, 1);
        assert!(l.model.is_none());
        assert!(
            l.take_job(&cfg, 10.0, &buf, false, &mut c).is_none(),
            "frozen: no jobs"
        );
        l.frozen = false;
        assert!(
            l.take_job(&cfg, 3.5, &buf, false, &mut c).is_some(),
            "retried"
        );
    }
}
