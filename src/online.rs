//! The online controller: explore, then track, with background re-identification.
//!
//! This is the daemon's brain with every ROS and clock concern taken out, in the manner of a
//! pure controller struct wrapped by a task (`knr::ros::controller`). Time is always an argument
//! (`now`, seconds on the node's steady clock); nothing here reads a clock, prints, or touches
//! the network, so the whole protocol is testable in-process and deterministic for a seed.
//!
//! Life cycle:
//! - **Explore** (no model yet). `free`: random input steps inside the explore box, each held
//!   for a random time, so that the plant's state is driven across its range (white noise per
//!   tick would be filtered away by a slow plant). `trials`: the paper's protocol online — for
//!   each of `trials` trials, ask the plant (through [`OnlineController::take_reset_request`])
//!   to jump to a random state of the trial box, then apply a fresh random input each tick for
//!   `trial_s`.
//! - When exploration is over, a first fit job is handed out; excitation goes on until its
//!   model comes back ([`OnlineController::finish_fit`]), so the tick never waits.
//! - **Track**: Newton-Raphson on the Koopman predictor. Every `refit_period_s` a new fit job is
//!   handed out over the rolling window; its model replaces the current one only if it passes
//!   the health gates ([`run_fit_job`]).
//! - **Safe**: the state is older than `state_timeout_s` (or there is none yet): the safe
//!   command is published and the reason is reported; the previous phase resumes when a fresh
//!   state arrives.
//!
//! Data pairing. The pairs of EDMD need the input that was applied *between* two state samples.
//! Commands change at tick times, which need not coincide with state arrivals (timer trigger),
//! so the input stored with state `x_k` is the time average of the commands over
//! `[t_k, t_{k+1})` as seen by the controller. With the state trigger that average is, up to the
//! transport latency, the one command computed from `x_k`. Samples closer than half a period
//! are not stored; a gap of more than 1.5 periods, a reset, or a safe phase starts a new
//! segment, so no pair spans a hole.

use crate::config::{Config, ExploreMode, SafeCommand};
use crate::expr::Program;
use crate::koopman::{self, Basis, Dataset, FitSettings, KoopmanError, KoopmanModel};
use crate::newton::{KoopmanPredictor, NrController, NrSettings, StepStatus};
use crate::reference::Reference;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::sync::Arc;

/// Controller phase (the numbering is `knr_msgs/ControllerStatus.phase`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// Exciting the plant and collecting data; no model yet.
    Explore = 0,
    /// Tracking with Newton-Raphson on the model.
    Track = 1,
    /// Stale or missing state: the safe command is published.
    Safe = 2,
}

/// Why an input message was refused. The message never reaches the buffer or the law.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum InputError {
    /// Wrong number of values.
    #[error("{topic}: expected {expected} values, got {got}")]
    Length {
        /// Topic.
        topic: &'static str,
        /// Expected count.
        expected: usize,
        /// Received count.
        got: usize,
    },
    /// NaN or infinity.
    #[error("{topic}: value {index} is not finite ({value})")]
    NonFinite {
        /// Topic.
        topic: &'static str,
        /// Index of the first bad value.
        index: usize,
        /// The value.
        value: f64,
    },
}

fn check(topic: &'static str, data: &[f64], expected: usize) -> Result<(), InputError> {
    if data.len() != expected {
        return Err(InputError::Length {
            topic,
            expected,
            got: data.len(),
        });
    }
    if let Some((index, &value)) = data.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(InputError::NonFinite {
            topic,
            index,
            value,
        });
    }
    Ok(())
}

/// Fixed-capacity ring of samples `(t, x, u)`; never grows after construction.
#[derive(Debug)]
pub struct RollingBuffer {
    n: usize,
    m: usize,
    cap: usize,
    t: Vec<f64>,
    x: Vec<f64>,
    u: Vec<f64>,
    seg: Vec<bool>,
    head: usize,
    len: usize,
}

impl Clone for RollingBuffer {
    fn clone(&self) -> Self {
        let mut b = RollingBuffer::new(self.n, self.m, 2);
        b.clone_from(self);
        b
    }
    /// Reuses this buffer's allocations: a snapshot is a few `memcpy`s.
    fn clone_from(&mut self, o: &Self) {
        self.n = o.n;
        self.m = o.m;
        self.cap = o.cap;
        self.t.clone_from(&o.t);
        self.x.clone_from(&o.x);
        self.u.clone_from(&o.u);
        self.seg.clone_from(&o.seg);
        self.head = o.head;
        self.len = o.len;
    }
}

impl RollingBuffer {
    /// Room for `cap` samples of n states and m inputs.
    pub fn new(n: usize, m: usize, cap: usize) -> Self {
        let cap = cap.max(2);
        Self {
            n,
            m,
            cap,
            t: vec![0.0; cap],
            x: vec![0.0; cap * n],
            u: vec![0.0; cap * m],
            seg: vec![false; cap],
            head: 0,
            len: 0,
        }
    }

    /// Capacity in samples.
    pub fn capacity(&self) -> usize {
        self.cap
    }

    /// Stored samples.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether empty.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Append a sample: state `x` at `t`, input `u` held after it; `segment_start` when the
    /// sample does not continue the previous one. Overwrites the oldest when full.
    pub fn push(&mut self, t: f64, x: &[f64], u: &[f64], segment_start: bool) {
        let i = (self.head + self.len) % self.cap;
        self.t[i] = t;
        self.x[i * self.n..(i + 1) * self.n].copy_from_slice(x);
        self.u[i * self.m..(i + 1) * self.m].copy_from_slice(u);
        self.seg[i] = segment_start;
        if self.len < self.cap {
            self.len += 1;
        } else {
            self.head = (self.head + 1) % self.cap;
        }
    }

    /// Drop samples older than `t_min`.
    pub fn trim_before(&mut self, t_min: f64) {
        while self.len > 0 && self.t[self.head] < t_min {
            self.head = (self.head + 1) % self.cap;
            self.len -= 1;
        }
    }

    fn idx(&self, k: usize) -> usize {
        (self.head + k) % self.cap
    }

    /// Time of the newest sample.
    pub fn newest_t(&self) -> Option<f64> {
        (self.len > 0).then(|| self.t[self.idx(self.len - 1)])
    }

    /// Time of the oldest sample.
    pub fn oldest_t(&self) -> Option<f64> {
        (self.len > 0).then(|| self.t[self.idx(0)])
    }

    /// Copy the samples with `t_lo <= t < t_hi` into a data set of pairs (segments are split
    /// at segment starts and at the range ends).
    pub fn dataset(&self, t_lo: f64, t_hi: f64) -> Dataset {
        let (n, m) = (self.n, self.m);
        let mut data = Dataset::new(n, m);
        let mut open = false;
        for k in 0..self.len {
            let i = self.idx(k);
            let t = self.t[i];
            if t < t_lo || t >= t_hi {
                open = false;
                continue;
            }
            let x = &self.x[i * n..(i + 1) * n];
            if !open || self.seg[i] {
                data.begin_segment(x);
                open = true;
            } else {
                let p = self.idx(k - 1);
                data.push(&self.u[p * m..(p + 1) * m], x);
            }
        }
        data
    }

    /// Per-state standard deviation over all samples (1 where it is 0).
    pub fn state_scale(&self) -> Vec<f64> {
        let n = self.n;
        let mut mean = vec![0.0; n];
        let mut sq = vec![0.0; n];
        for k in 0..self.len {
            let i = self.idx(k);
            for j in 0..n {
                let v = self.x[i * n + j];
                mean[j] += v;
                sq[j] += v * v;
            }
        }
        let c = self.len.max(1) as f64;
        (0..n)
            .map(|j| {
                let mu = mean[j] / c;
                let var = (sq[j] / c - mu * mu).max(0.0);
                if var > 0.0 {
                    var.sqrt()
                } else {
                    1.0
                }
            })
            .collect()
    }
}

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
                        train.append(&window.dataset(f64::NEG_INFINITY, *t));
                        (train, window.dataset(*t, f64::INFINITY), scale)
                    }
                }
            }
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
}

/// Fit, check and prepare a model; pure and blocking, meant for a worker thread.
///
/// Gates, in order: the fit succeeds; A, B are finite; the Gram condition number is at most
/// `max_condition`; the horizon maps and predictor build; and, when there is a current model
/// and held-out data, the new model's multi-step (one horizon) error on the held-out newest
/// data is at most `margin` times the current model's. The spectral radius is reported, not
/// gated: identified models of integrators and unstable plants sit slightly above 1
/// (DESIGN.md section 8).
pub fn run_fit_job(mut job: FitJob) -> FitOutcome {
    let (train, valid, scale) = job.data.prepare();
    let first = matches!(job.data, FitData::Window { split: None, .. });
    let mut out = check_fit(&job, &train, &valid, &scale);
    let window = match std::mem::replace(
        &mut job.data,
        FitData::Prepared {
            train: Dataset::new(0, 0),
            valid: Dataset::new(0, 0),
            scale: Vec::new(),
        },
    ) {
        FitData::Window { window, .. } => Some(window),
        FitData::Prepared { .. } => None,
    };
    if first && out.verdict == Verdict::Accepted {
        out.first_data = Some(Arc::new(train));
    }
    out.window = window;
    out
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
    };
    let basis = match Basis::new(&job.basis, &job.states, &job.inputs) {
        Ok(b) => b,
        Err(e) => return reject(format!("basis: {e}"), None, None),
    };
    let model = match koopman::fit(
        &basis,
        train,
        job.dt,
        &job.states,
        &job.inputs,
        &FitSettings { ridge: job.ridge },
    ) {
        Ok(m) => m,
        Err(e) => return reject(format!("fit: {e}"), None, None),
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
    }
}

/// Counters reported in status and the summary.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct Counters {
    /// Ticks computed.
    pub ticks: u64,
    /// Refused input messages (any topic).
    pub rejected_messages: u64,
    /// Times the state went stale (transitions into Safe after having had a state).
    pub state_timeouts: u64,
    /// Fit jobs handed out.
    pub fits_attempted: u64,
    /// Models accepted.
    pub fits_accepted: u64,
    /// Models rejected by the gates.
    pub fits_rejected: u64,
    /// Ticks per NR status (converged, saturated, singular, non-finite).
    pub step_status: [u64; 4],
    /// Reset requests sent (trials mode).
    pub resets: u64,
}

/// Tracking error statistics (over states used in track, one sample per state).
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct TrackingStats {
    /// Sum of squared errors over the track phase.
    pub sum: f64,
    /// Samples.
    pub count: u64,
    /// Sum after the settling time.
    pub sum_settled: f64,
    /// Samples after the settling time.
    pub count_settled: u64,
}

impl TrackingStats {
    /// Whole-track MSE.
    pub fn mse(&self) -> Option<f64> {
        (self.count > 0).then(|| self.sum / self.count as f64)
    }
    /// Settled MSE.
    pub fn mse_settled(&self) -> Option<f64> {
        (self.count_settled > 0).then(|| self.sum_settled / self.count_settled as f64)
    }
}

/// What one tick produced (borrowed from the controller; copy what you keep).
#[derive(Clone, Debug)]
pub struct TickReport {
    /// Phase of this tick.
    pub phase: Phase,
    /// Command to publish (m values, finite, inside the box).
    pub u: Vec<f64>,
    /// NR status when tracking.
    pub step: Option<StepStatus>,
    /// Age of the state used (s), if any.
    pub state_age_s: Option<f64>,
    /// Seconds since the track phase began (0 before).
    pub t_track: f64,
    /// Reference r(t + T) when tracking (k values).
    pub reference: Vec<f64>,
    /// Prediction g(x, u) when tracking (k values).
    pub prediction: Vec<f64>,
    /// Output y = h(x) of the state used (k values).
    pub output: Vec<f64>,
    /// Reference at the tick's own time, r(t), when tracking (k values; NaN otherwise).
    pub reference_now: Vec<f64>,
    /// Whether this tick used a state no earlier tick used.
    pub fresh_state: bool,
    /// Why the phase is what it is.
    pub message: &'static str,
}

enum Explorer {
    Free { until: f64, hold_until: f64 },
    Trials { trial: usize, stage: TrialStage },
}

#[derive(Clone, Debug, PartialEq)]
enum TrialStage {
    /// Ask for a reset to this state.
    NeedReset,
    /// Request out since this time.
    AwaitReply(f64),
    /// Reset confirmed; the next state starts the trial.
    AwaitState,
    /// Running until this time.
    Running(f64),
    /// All trials done.
    Done,
}

/// How long to wait for a reset reply before asking again (s).
const RESET_TIMEOUT_S: f64 = 2.0;

/// The online controller (see the module docs).
pub struct OnlineController {
    cfg: Config,
    n: usize,
    m: usize,
    k: usize,
    dt: f64,
    rng: ChaCha8Rng,
    phase: Phase,
    /// phase to return to after Safe
    resume: Phase,
    explorer: Explorer,
    explore_started: Option<f64>,
    explore_ended: Option<f64>,
    track_start: f64,
    // latest state
    x: Vec<f64>,
    x_t: Option<f64>,
    x_seq: u64,
    x_used_seq: u64,
    // reference from the topic
    setpoint: Vec<f64>,
    have_setpoint: bool,
    // commands
    u: Vec<f64>,
    u_new: Vec<f64>,
    safe_u: Vec<f64>,
    // data pairing
    buffer: RollingBuffer,
    pending: Option<Pending>,
    pend_x: Vec<f64>,
    u_acc: Vec<f64>,
    u_avg: Vec<f64>,
    u_in_effect: Vec<f64>,
    u_next: Vec<f64>,
    t_switch: Option<f64>,
    u_time: f64,
    t_u_change: f64,
    recording: bool,
    break_segment: bool,
    // model
    model: Option<Arc<KoopmanModel>>,
    model_version: u32,
    nr: Option<NrController<KoopmanPredictor>>,
    nr_settings: NrSettings,
    outputs: Program,
    y: Vec<f64>,
    r: Vec<f64>,
    fit_in_flight: Option<u64>,
    next_fit_id: u64,
    next_refit: f64,
    last_rejection: Option<String>,
    reset_request: Option<Vec<f64>>,
    /// exploration data, kept for every refit (`koopman.keep_explore_data`)
    anchor: Option<Arc<Dataset>>,
    first_data_until: f64,
    spare_window: Option<RollingBuffer>,
    actuation_latency: f64,
    reply_seq: u64,
    frozen: bool,
    /// lifting of the model in use (delay compensation), with scratch
    lift: Option<Basis>,
    xu: Vec<f64>,
    zbuf: Vec<f64>,
    x_comp: Vec<f64>,
    report: TickReport,
    /// Counters.
    pub counters: Counters,
    /// Tracking error.
    pub tracking: TrackingStats,
}

#[derive(Clone, Copy, Debug)]
struct Pending {
    t: f64,
    segment_start: bool,
}

/// Errors building the online controller.
#[derive(Debug, thiserror::Error)]
pub enum OnlineError {
    /// Output program.
    #[error("outputs: {0}")]
    Outputs(String),
    /// Loaded model does not fit the config.
    #[error("model: {0}")]
    Model(String),
    /// Koopman.
    #[error(transparent)]
    Koopman(#[from] KoopmanError),
}

impl OnlineController {
    /// Build from a validated config; with `model`, start in track (the first state begins it).
    pub fn new(cfg: &Config, model: Option<KoopmanModel>) -> Result<Self, OnlineError> {
        let (n, m) = (cfg.plant.n(), cfg.plant.m());
        let k = cfg.controller.outputs.len();
        let dt = cfg.controller.dt();
        let states: Vec<&str> = cfg.plant.states.iter().map(String::as_str).collect();
        let srcs: Vec<&str> = cfg.controller.outputs.iter().map(String::as_str).collect();
        let outputs = Program::compile(&srcs, &states, &states)
            .map_err(|e| OnlineError::Outputs(e.to_string()))?;
        let cap = ((cfg.koopman.window_s / dt).ceil() as usize).saturating_mul(2) + 16;
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.koopman.seed);
        rng.set_stream(0x6b6e72);
        let c = &cfg.controller;
        let safe_u: Vec<f64> = (0..m)
            .map(|j| 0.0f64.clamp(c.u_min[j], c.u_max[j]))
            .collect();
        let nr_settings = crate::sim::nr_settings(cfg);
        let explorer = match cfg.koopman.explore_mode {
            ExploreMode::Free => Explorer::Free {
                until: f64::NAN,
                hold_until: f64::NEG_INFINITY,
            },
            ExploreMode::Trials => Explorer::Trials {
                trial: 0,
                stage: TrialStage::NeedReset,
            },
        };
        let mut me = Self {
            cfg: cfg.clone(),
            n,
            m,
            k,
            dt,
            rng,
            phase: Phase::Safe,
            resume: Phase::Explore,
            explorer,
            explore_started: None,
            explore_ended: None,
            track_start: 0.0,
            x: vec![0.0; n],
            x_t: None,
            x_seq: 0,
            x_used_seq: 0,
            setpoint: vec![0.0; k],
            have_setpoint: false,
            u: safe_u.clone(),
            u_new: vec![0.0; m],
            safe_u: safe_u.clone(),
            buffer: RollingBuffer::new(n, m, cap),
            pending: None,
            pend_x: vec![0.0; n],
            u_acc: vec![0.0; m],
            u_avg: vec![0.0; m],
            u_in_effect: safe_u,
            u_next: vec![0.0; m],
            t_switch: None,
            u_time: 0.0,
            t_u_change: 0.0,
            recording: false,
            break_segment: true,
            model: None,
            model_version: 0,
            nr: None,
            nr_settings,
            outputs,
            y: vec![0.0; k],
            r: vec![0.0; k],
            fit_in_flight: None,
            next_fit_id: 1,
            next_refit: f64::INFINITY,
            last_rejection: None,
            reset_request: None,
            anchor: None,
            first_data_until: f64::NEG_INFINITY,
            spare_window: None,
            actuation_latency: 0.0,
            reply_seq: 0,
            frozen: false,
            lift: None,
            xu: vec![0.0; n + m],
            zbuf: vec![0.0; cfg.koopman.basis.len()],
            x_comp: vec![0.0; n],
            report: TickReport {
                phase: Phase::Safe,
                u: vec![0.0; m],
                step: None,
                state_age_s: None,
                t_track: 0.0,
                reference: vec![0.0; k],
                prediction: vec![0.0; k],
                output: vec![f64::NAN; k],
                reference_now: vec![f64::NAN; k],
                fresh_state: false,
                message: "no state received yet",
            },
            counters: Counters::default(),
            tracking: TrackingStats::default(),
        };
        if let Some(model) = model {
            if model.states != cfg.plant.states || model.inputs != cfg.plant.inputs {
                return Err(OnlineError::Model(format!(
                    "states {:?} / inputs {:?} differ from the config's {:?} / {:?}",
                    model.states, model.inputs, cfg.plant.states, cfg.plant.inputs
                )));
            }
            let pred = KoopmanPredictor::new(
                &model,
                &cfg.controller.outputs,
                cfg.controller.horizon_s,
                cfg.koopman.variant,
            )?;
            me.install_model(Arc::new(model), pred, 0.0);
            me.resume = Phase::Track;
            me.explore_ended = Some(0.0);
        }
        Ok(me)
    }

    /// The config in use.
    pub fn config(&self) -> &Config {
        &self.cfg
    }
    /// Current phase.
    pub fn phase(&self) -> Phase {
        self.phase
    }
    /// The model in use.
    pub fn model(&self) -> Option<&Arc<KoopmanModel>> {
        self.model.as_ref()
    }
    /// Version of the model in use (0: none).
    pub fn model_version(&self) -> u32 {
        self.model_version
    }
    /// Seconds spent exploring (until the first model), if exploration ended.
    pub fn explore_duration(&self) -> Option<f64> {
        match (self.explore_started, self.explore_ended) {
            (Some(a), Some(b)) => Some(b - a),
            (None, Some(_)) => Some(0.0),
            _ => None,
        }
    }
    /// The reason of the last rejected model.
    pub fn last_rejection(&self) -> Option<&str> {
        self.last_rejection.as_deref()
    }
    /// Samples in the rolling buffer.
    pub fn buffer_len(&self) -> usize {
        self.buffer.len()
    }
    /// Capacity of the rolling buffer.
    pub fn buffer_capacity(&self) -> usize {
        self.buffer.capacity()
    }
    /// Time of the newest state (steady clock), if any.
    pub fn state_time(&self) -> Option<f64> {
        self.x_t
    }

    /// Estimated time from publishing a command to the plant applying it (s), clamped to
    /// `[0, dt/2]`; the data pairing switches the recorded input at `tick + latency`.
    /// Default 0. The node sets it from the measured state transport latency.
    pub fn set_actuation_latency(&mut self, seconds: f64) {
        self.actuation_latency = if seconds.is_finite() {
            seconds.clamp(0.0, 0.5 * self.dt)
        } else {
            0.0
        };
    }

    /// A state message sampled at `now` (the caller subtracts the transport latency when it
    /// knows it) arrived. Bad messages are counted and dropped.
    pub fn on_state(&mut self, now: f64, data: &[f64]) -> Result<(), InputError> {
        if let Err(e) = check("state", data, self.n) {
            self.counters.rejected_messages += 1;
            return Err(e);
        }
        self.x.copy_from_slice(data);
        self.x_t = Some(now);
        self.x_seq += 1;
        self.record_state(now);
        Ok(())
    }

    /// A reference message (k values, a setpoint held until the next).
    pub fn on_reference(&mut self, data: &[f64]) -> Result<(), InputError> {
        if let Err(e) = check("reference", data, self.k) {
            self.counters.rejected_messages += 1;
            return Err(e);
        }
        self.setpoint.copy_from_slice(data);
        self.have_setpoint = true;
        if self.cfg.controller.reference.is_none() {
            if let Some(nr) = self.nr.as_mut() {
                if let Reference::Setpoint(v) = nr.reference_mut() {
                    v.copy_from_slice(data);
                }
            }
        }
        Ok(())
    }

    /// Count a message that could not even be decoded.
    pub fn count_rejected(&mut self) {
        self.counters.rejected_messages += 1;
    }

    fn record_state(&mut self, now: f64) {
        // close the input average over [t_pending, now)
        if !self.recording {
            self.pending = None;
            return;
        }
        let gap_break = match self.pending {
            Some(p) => {
                let h = now - p.t;
                if h < 0.5 * self.dt {
                    // faster than the model step: not a sample
                    return;
                }
                h > 1.5 * self.dt
            }
            None => true,
        };
        if let Some(p) = self.pending {
            self.accumulate(now);
            // the average over the time actually integrated (a tick between the sample and
            // its arrival may have integrated a little past the sample time)
            let span = if self.u_time > 0.0 {
                self.u_time
            } else {
                now - p.t
            };
            for j in 0..self.m {
                self.u_avg[j] = if span > 0.0 {
                    self.u_acc[j] / span
                } else {
                    self.u_in_effect[j]
                };
            }
            self.buffer
                .push(p.t, &self.pend_x, &self.u_avg, p.segment_start);
        }
        self.pend_x.copy_from_slice(&self.x);
        self.pending = Some(Pending {
            t: now,
            segment_start: gap_break || self.break_segment,
        });
        self.break_segment = false;
        self.u_acc.iter_mut().for_each(|v| *v = 0.0);
        self.u_time = 0.0;
        self.t_u_change = now;
        // the trials of the paper's protocol are kept whole for the first fit
        let keep_trials =
            self.phase != Phase::Track && self.cfg.koopman.explore_mode == ExploreMode::Trials;
        if !keep_trials {
            self.buffer
                .trim_before(now - self.cfg.koopman.window_s - self.dt);
        }
    }

    /// Integrate the input in effect up to `now`, applying a pending switch on the way.
    fn accumulate(&mut self, now: f64) {
        if let Some(ts) = self.t_switch {
            if ts <= now {
                let h = (ts - self.t_u_change).max(0.0);
                for j in 0..self.m {
                    self.u_acc[j] += self.u_in_effect[j] * h;
                }
                self.u_time += h;
                self.t_u_change = self.t_u_change.max(ts);
                self.u_in_effect.copy_from_slice(&self.u_next);
                self.t_switch = None;
            }
        }
        let h = (now - self.t_u_change).max(0.0);
        for j in 0..self.m {
            self.u_acc[j] += self.u_in_effect[j] * h;
        }
        self.u_time += h;
        self.t_u_change = self.t_u_change.max(now);
    }

    fn stop_recording(&mut self) {
        if let Some(p) = self.pending {
            // close the segment: the last state is the successor of the previous sample; its
            // own input is never used (the next sample starts a segment)
            self.buffer
                .push(p.t, &self.pend_x, &self.u_in_effect, p.segment_start);
        }
        self.recording = false;
        self.pending = None;
        self.break_segment = true;
    }

    fn start_recording(&mut self) {
        self.recording = true;
        self.pending = None;
        self.break_segment = true;
    }

    fn uniform(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
        if hi > lo {
            rng.random_range(lo..hi)
        } else {
            lo
        }
    }

    /// A reset request for the plant (trials mode), to send through its `~/reset_state`.
    pub fn take_reset_request(&mut self) -> Option<Vec<f64>> {
        self.reset_request.take()
    }

    /// The plant answered the reset request (`ok`) at `now`.
    pub fn reset_done(&mut self, now: f64, ok: bool) {
        let _ = now;
        // states that arrived before the reply may predate the reset: the trial starts with
        // the first state that arrives after it
        self.reply_seq = self.x_seq;
        if let Explorer::Trials { stage, .. } = &mut self.explorer {
            if matches!(stage, TrialStage::AwaitReply(_)) {
                *stage = if ok {
                    TrialStage::AwaitState
                } else {
                    TrialStage::NeedReset
                };
            }
        }
    }

    /// One control tick at `now`: decide the phase and the command. Never allocates.
    pub fn tick(&mut self, now: f64) -> &TickReport {
        self.counters.ticks += 1;
        let age = self.x_t.map(|t| now - t);
        let fresh = self.x_seq != self.x_used_seq;
        self.report.fresh_state = fresh;
        self.report.state_age_s = age;
        self.report.step = None;
        let stale = match age {
            None => true,
            Some(a) => a > self.cfg.controller.state_timeout_s,
        };
        if stale {
            if self.phase != Phase::Safe {
                self.resume = self.phase;
                self.counters.state_timeouts += 1;
                self.stop_recording();
            }
            self.phase = Phase::Safe;
            match self.cfg.controller.safe_command {
                SafeCommand::Zero => self.u_new.copy_from_slice(&self.safe_u),
                SafeCommand::Hold => self.u_new.copy_from_slice(&self.u),
            }
            self.report.message = if age.is_none() {
                "no state received yet: safe command"
            } else {
                "state is stale: safe command"
            };
        } else {
            if self.phase == Phase::Safe {
                self.phase = self.resume;
                if self.phase == Phase::Track {
                    self.start_recording();
                    if self.nr.is_some() && self.explore_ended.is_some() && self.tracking.count == 0
                    {
                        // first state after loading a model: the track clock starts now
                        self.begin_track(now);
                    }
                }
                if self.phase == Phase::Explore && self.explore_started.is_none() {
                    self.explore_started = Some(now);
                }
                if self.phase == Phase::Explore {
                    if let Explorer::Free { until, .. } = &mut self.explorer {
                        if until.is_nan() {
                            *until = now + self.cfg.koopman.explore_s;
                        }
                        self.recording = true;
                        self.break_segment = true;
                        self.pending = None;
                    } else if let Explorer::Trials { stage, .. } = &mut self.explorer {
                        // a trial interrupted by a timeout restarts with a new reset
                        if matches!(stage, TrialStage::Running(_) | TrialStage::AwaitState) {
                            *stage = TrialStage::NeedReset;
                        }
                    }
                }
            }
            match self.phase {
                Phase::Explore => self.explore_tick(now),
                Phase::Track => self.track_tick(now),
                Phase::Safe => unreachable!(),
            }
        }
        self.x_used_seq = self.x_seq;
        if self.x_t.is_some() {
            self.outputs.eval(&self.x, &mut self.report.output);
        }
        match (&mut self.nr, self.phase) {
            (Some(nr), Phase::Track) => match nr.reference_mut() {
                Reference::Setpoint(v) => self.report.reference_now.copy_from_slice(v),
                other => other.eval(now - self.track_start, &mut self.report.reference_now),
            },
            _ => self
                .report
                .reference_now
                .iter_mut()
                .for_each(|v| *v = f64::NAN),
        }
        // never publish a non-finite or out-of-box command
        let c = &self.cfg.controller;
        for j in 0..self.m {
            let v = self.u_new[j];
            self.u_new[j] = if v.is_finite() {
                v.clamp(c.u_min[j], c.u_max[j])
            } else {
                self.safe_u[j]
            };
        }
        if self.recording {
            self.accumulate(now);
        }
        // the plant switches to the new command one transport latency from now (which may be
        // after the next state sample); a switch still pending from the last tick is due first
        if let Some(_ts) = self.t_switch.take() {
            self.u_in_effect.copy_from_slice(&self.u_next);
        }
        if self.recording && self.actuation_latency > 0.0 {
            self.u_next.copy_from_slice(&self.u_new);
            self.t_switch = Some(now + self.actuation_latency);
        } else {
            self.u_in_effect.copy_from_slice(&self.u_new);
        }
        self.u.copy_from_slice(&self.u_new);
        self.report.u.copy_from_slice(&self.u_new);
        self.report.phase = self.phase;
        self.report.t_track = if self.phase == Phase::Track || self.resume == Phase::Track {
            now - self.track_start
        } else {
            0.0
        };
        &self.report
    }

    fn explore_tick(&mut self, now: f64) {
        // taken out for the tick so that its stage and `self` can be changed together
        let mut explorer = std::mem::replace(
            &mut self.explorer,
            Explorer::Free {
                until: 0.0,
                hold_until: 0.0,
            },
        );
        let kc = self.cfg.koopman.clone();
        let done = match &mut explorer {
            Explorer::Free { until, hold_until } => {
                if now >= *hold_until {
                    for j in 0..self.m {
                        self.u_new[j] =
                            Self::uniform(&mut self.rng, kc.explore_u_min[j], kc.explore_u_max[j]);
                    }
                    *hold_until = now
                        + Self::uniform(
                            &mut self.rng,
                            kc.explore_hold_min_s,
                            kc.explore_hold_max_s,
                        );
                } else {
                    self.u_new.copy_from_slice(&self.u);
                }
                self.report.message = "exploring: random input steps";
                now >= *until
            }
            Explorer::Trials { trial, stage } => {
                match stage.clone() {
                    TrialStage::NeedReset => {
                        // after the last trial, one more reset: to the configured initial
                        // state, where the closed loop starts (as offline)
                        let x0: Vec<f64> = if *trial >= kc.trials {
                            self.cfg.plant.initial_state.clone()
                        } else {
                            (0..self.n)
                                .map(|i| {
                                    Self::uniform(
                                        &mut self.rng,
                                        kc.trial_x_min[i],
                                        kc.trial_x_max[i],
                                    )
                                })
                                .collect()
                        };
                        self.reset_request = Some(x0);
                        self.counters.resets += 1;
                        *stage = TrialStage::AwaitReply(now);
                        self.recording = false;
                        self.pending = None;
                        self.u_new.copy_from_slice(&self.safe_u);
                        self.report.message = "exploring: resetting the plant for a trial";
                    }
                    TrialStage::AwaitReply(since) => {
                        if now - since > RESET_TIMEOUT_S {
                            *stage = TrialStage::NeedReset;
                        }
                        self.u_new.copy_from_slice(&self.safe_u);
                        self.report.message = "exploring: waiting for the plant's reset_state";
                    }
                    TrialStage::AwaitState => {
                        // the first state after the reply is the trial's initial state
                        self.u_new.copy_from_slice(&self.safe_u);
                        let post_reset = self.x_seq > self.reply_seq;
                        if post_reset && *trial >= kc.trials {
                            *stage = TrialStage::Done;
                        } else if post_reset {
                            self.recording = true;
                            self.break_segment = true;
                            self.pending = None;
                            // this state starts the segment
                            let t0 = self.x_t.unwrap_or(now);
                            self.record_state(t0);
                            *stage = TrialStage::Running(now + kc.trial_s);
                            self.random_input();
                        }
                        self.report.message = "exploring: trial starting";
                    }
                    TrialStage::Running(until) => {
                        if now >= until {
                            // close the segment with the last state
                            self.stop_recording();
                            *trial += 1;
                            *stage = TrialStage::NeedReset;
                            self.u_new.copy_from_slice(&self.safe_u);
                        } else {
                            self.random_input();
                        }
                        self.report.message = "exploring: trial running";
                    }
                    TrialStage::Done => {
                        self.u_new.copy_from_slice(&self.safe_u);
                        self.report.message = "exploring: trials done, waiting for the first model";
                    }
                }
                matches!(stage, TrialStage::Done)
            }
        };
        self.explorer = explorer;
        if done && self.explore_ended.is_none() && self.fit_in_flight.is_none() {
            // ask for the first model over everything collected
            self.next_refit = now; // take_fit_job hands it out
        }
    }

    fn random_input(&mut self) {
        for j in 0..self.m {
            let (lo, hi) = (
                self.cfg.koopman.explore_u_min[j],
                self.cfg.koopman.explore_u_max[j],
            );
            self.u_new[j] = Self::uniform(&mut self.rng, lo, hi);
        }
    }

    fn begin_track(&mut self, now: f64) {
        self.track_start = now;
        self.next_refit = now + self.cfg.koopman.refit_period_s;
        self.tracking = TrackingStats::default();
        if self.cfg.controller.reference.is_none() && !self.have_setpoint {
            // no reference yet: hold the output where tracking begins
            self.outputs.eval(&self.x, &mut self.y);
            if let Some(nr) = self.nr.as_mut() {
                if let Reference::Setpoint(v) = nr.reference_mut() {
                    v.copy_from_slice(&self.y);
                }
            }
        }
    }

    fn track_tick(&mut self, now: f64) {
        let t = now - self.track_start;
        let nr = self.nr.as_mut().expect("track phase has a controller");
        if self.report.fresh_state {
            // tracking error of this state sample, against r at the sample's time
            self.outputs.eval(&self.x, &mut self.y);
            let ts = self.x_t.unwrap_or(now) - self.track_start;
            match nr.reference_mut() {
                Reference::Setpoint(v) => self.r.copy_from_slice(v),
                other => other.eval(ts.max(0.0), &mut self.r),
            }
            let e: f64 = self
                .y
                .iter()
                .zip(&self.r)
                .map(|(a, b)| (a - b) * (a - b))
                .sum();
            if e.is_finite() && ts >= 0.0 {
                self.tracking.sum += e;
                self.tracking.count += 1;
                if ts >= self.cfg.controller.settle_s - 1e-9 {
                    self.tracking.sum_settled += e;
                    self.tracking.count_settled += 1;
                }
            }
        }
        // delay compensation: move the state forward by its age through the model, with the
        // command the plant has held since (first order between x and the one-step prediction)
        let age = now - self.x_t.unwrap_or(now);
        let x_used: &[f64] = match (
            &self.model,
            &self.lift,
            self.cfg.controller.delay_compensation,
        ) {
            (Some(model), Some(basis), true) if age > 0.0 => {
                let (n, m) = (self.n, self.m);
                self.xu[..n].copy_from_slice(&self.x);
                self.xu[n..].copy_from_slice(&self.u);
                basis.lift(&self.xu, &mut self.zbuf);
                let frac = (age / self.dt).min(1.0);
                for i in 0..n {
                    let mut next = 0.0;
                    for c in 0..self.zbuf.len() {
                        next += model.a[(i, c)] * self.zbuf[c];
                    }
                    for c in 0..m {
                        next += model.b[(i, c)] * self.u[c];
                    }
                    self.x_comp[i] = self.x[i] + frac * (next - self.x[i]);
                }
                &self.x_comp
            }
            _ => &self.x,
        };
        let status = nr.step(t, x_used, &self.u, &mut self.u_new);
        self.counters.step_status[match status {
            StepStatus::Converged => 0,
            StepStatus::Saturated => 1,
            StepStatus::SingularJacobian => 2,
            StepStatus::NonFinite => 3,
        }] += 1;
        self.report.step = Some(status);
        let g = nr.last_prediction();
        let e = nr.last_error();
        for i in 0..self.k {
            self.report.prediction[i] = g[i];
            self.report.reference[i] = g[i] + e[i];
        }
        self.report.message = if self.cfg.controller.reference.is_none() && !self.have_setpoint {
            "tracking: no reference received, holding the output where tracking began"
        } else {
            "tracking"
        };
    }

    /// A fit job, when one is due at `now` and none is running. Allocates (a copy of the
    /// window); call it after the tick, not inside it.
    pub fn take_fit_job(&mut self, now: f64) -> Option<FitJob> {
        if self.fit_in_flight.is_some() || now < self.next_refit || self.frozen {
            return None;
        }
        let first = self.model.is_none();
        if first && self.explore_ended.is_some() {
            return None;
        }
        let newest = self.buffer.newest_t()?;
        let oldest = self.buffer.oldest_t()?;
        let split = if first {
            None
        } else {
            Some((newest - self.cfg.koopman.validation_s).max(oldest))
        };
        // a plain copy of the ring into a reused snapshot: no per-sample work in the loop
        let mut window = self
            .spare_window
            .take()
            .unwrap_or_else(|| RollingBuffer::new(self.n, self.m, 2));
        window.clone_from(&self.buffer);
        let data = FitData::Window {
            window,
            split,
            anchor: self.anchor.clone(),
        };
        if first {
            self.first_data_until = newest;
        }
        let id = self.next_fit_id;
        self.next_fit_id += 1;
        self.fit_in_flight = Some(id);
        self.counters.fits_attempted += 1;
        self.next_refit = now + self.cfg.koopman.refit_period_s;
        let c = &self.cfg;
        Some(FitJob {
            id,
            data,
            current: self.model.clone(),
            basis: c.koopman.basis.clone(),
            states: c.plant.states.clone(),
            inputs: c.plant.inputs.clone(),
            outputs: c.controller.outputs.clone(),
            dt: self.dt,
            horizon_s: c.controller.horizon_s,
            variant: c.koopman.variant,
            ridge: c.koopman.ridge,
            gates: GateSettings {
                max_condition: c.koopman.gate_max_condition,
                margin: c.koopman.gate_margin,
            },
        })
    }

    /// A fit job came back at `now`. Returns the verdict; on acceptance the model is in use
    /// from the next tick (and the track phase begins if this was the first model).
    pub fn finish_fit(&mut self, now: f64, outcome: FitOutcome) -> Verdict {
        if self.fit_in_flight == Some(outcome.id) {
            self.fit_in_flight = None;
        } else {
            // a job from before a model reset
            if let Some(w) = outcome.window {
                self.spare_window = Some(w);
            }
            return Verdict::Rejected("stale fit (the model was reset)".into());
        }
        if let Some(w) = outcome.window {
            self.spare_window = Some(w);
        }
        if let Some(data) = outcome.first_data {
            if self.cfg.koopman.keep_explore_data && self.anchor.is_none() {
                // the exploration data is kept aside for every refit; the window then holds
                // closed-loop data only
                self.anchor = Some(data);
                self.buffer.trim_before(self.first_data_until + 1e-9);
            }
        }
        if self.frozen {
            // a fit that was running when learning was frozen: the model in use stays
            self.counters.fits_rejected += 1;
            let why = "learning frozen while the fit ran".to_string();
            self.last_rejection = Some(why.clone());
            if self.model.is_none() {
                self.next_refit = now + self.cfg.koopman.refit_period_s;
            }
            return Verdict::Rejected(why);
        }
        match (outcome.verdict, outcome.model) {
            (Verdict::Accepted, Some((model, pred))) => {
                self.counters.fits_accepted += 1;
                self.install_model(model, pred, now);
                Verdict::Accepted
            }
            (Verdict::Accepted, None) => {
                self.counters.fits_rejected += 1;
                Verdict::Rejected("accepted without a model".into())
            }
            (Verdict::Rejected(why), _) => {
                self.counters.fits_rejected += 1;
                self.last_rejection = Some(why.clone());
                if self.model.is_none() {
                    // try again with more data
                    self.next_refit = now + self.cfg.koopman.refit_period_s;
                }
                Verdict::Rejected(why)
            }
        }
    }

    fn install_model(&mut self, model: Arc<KoopmanModel>, pred: KoopmanPredictor, now: f64) {
        self.model_version += 1;
        if self.lift.is_none() {
            self.lift = Basis::new(&model.basis, &model.states, &model.inputs).ok();
        }
        self.zbuf.resize(model.dim(), 0.0);
        self.model = Some(model);
        match self.nr.as_mut() {
            Some(nr) => nr.set_predictor(pred),
            None => {
                let reference = match &self.cfg.controller.reference {
                    Some(srcs) => Reference::from_exprs(srcs).expect("validated expressions"),
                    // set by `on_reference`, or by `begin_track` until a reference arrives
                    None => Reference::Setpoint(self.setpoint.clone()),
                };
                let nr = NrController::new(pred, reference, self.nr_settings.clone())
                    .expect("settings validated with the config");
                self.nr = Some(nr);
                if self.explore_ended.is_none() {
                    self.explore_ended = Some(now);
                    if self.phase == Phase::Explore {
                        self.phase = Phase::Track;
                        self.begin_track(now);
                        self.start_recording();
                    } else {
                        self.resume = Phase::Track;
                        self.begin_track(now);
                    }
                }
            }
        }
    }

    /// Whether a fit job is running.
    pub fn fit_in_flight(&self) -> bool {
        self.fit_in_flight.is_some()
    }

    /// The last command.
    pub fn command(&self) -> &[f64] {
        &self.u
    }

    /// Marker for the explore trial in progress (trials mode): (trial index, total).
    pub fn trial_progress(&self) -> Option<(usize, usize)> {
        match &self.explorer {
            Explorer::Trials { trial, .. } => Some((*trial, self.cfg.koopman.trials)),
            _ => None,
        }
    }

    /// Apply changed runtime settings (the `ros2 param set` ones: alpha, damping, input box,
    /// timeout, safe command, status decimation, delay compensation, refit period, ridge,
    /// gates); they take effect at the next tick. Structural settings must not differ from the
    /// running ones (the parameter layer refuses them).
    pub fn update_settings(&mut self, cfg: &Config) -> Result<(), String> {
        let s = crate::sim::nr_settings(cfg);
        s.validate(self.m)?;
        let c = &cfg.controller;
        for j in 0..self.m {
            self.safe_u[j] = 0.0f64.clamp(c.u_min[j], c.u_max[j]);
        }
        if let Some(nr) = self.nr.as_mut() {
            *nr.settings_mut() = s.clone();
        }
        self.nr_settings = s;
        self.cfg = cfg.clone();
        Ok(())
    }

    /// Freeze (true) or resume (false) learning: while frozen no fit job is handed out, a fit
    /// that was already running is discarded when it comes back, and the model in use stays
    /// (`~/freeze_learning`).
    pub fn freeze_learning(&mut self, frozen: bool) {
        self.frozen = frozen;
    }

    /// Whether learning is frozen.
    pub fn learning_frozen(&self) -> bool {
        self.frozen
    }

    /// Forget the model and the data, and explore again from `now` (`~/reset_model`). A fit
    /// in flight is ignored when it returns.
    pub fn reset_model(&mut self, now: f64) {
        self.model = None;
        self.nr = None;
        self.lift = None;
        self.anchor = None;
        self.buffer.trim_before(f64::INFINITY);
        self.fit_in_flight = None;
        self.next_refit = f64::INFINITY;
        self.explore_started = Some(now);
        self.explore_ended = None;
        self.explorer = match self.cfg.koopman.explore_mode {
            ExploreMode::Free => Explorer::Free {
                until: now + self.cfg.koopman.explore_s,
                hold_until: f64::NEG_INFINITY,
            },
            ExploreMode::Trials => Explorer::Trials {
                trial: 0,
                stage: TrialStage::NeedReset,
            },
        };
        if self.phase == Phase::Safe {
            self.resume = Phase::Explore;
        } else {
            self.phase = Phase::Explore;
        }
        self.start_recording();
    }

    /// What the last tick produced.
    pub fn last_report(&self) -> &TickReport {
        &self.report
    }

    /// The state used by the last tick.
    pub fn state(&self) -> &[f64] {
        &self.x
    }
}

#[cfg(test)]
mod tests;
