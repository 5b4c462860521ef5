//! The online controller: explore, then track, with background re-identification.
//!
//! This is the daemon's brain with every ROS and clock concern taken out, in the manner of a
//! pure controller struct wrapped by a task (`knr::ros::controller`). Time is always an argument
//! (`now`, seconds on the node's steady clock); nothing here reads a clock, prints, or touches
//! the network, so the whole protocol is testable in-process and deterministic for a seed.
//!
//! It is assembled from four parts, each a type with its own tests, and this module only
//! sequences them through the phases:
//! - `explorer`: the excitation of the explore phase (free steps or the paper's trials);
//! - [`pairing`]: timed states and commands into snapshot pairs, in a rolling buffer;
//! - [`learner`]: fit jobs, their health gates and the model slot;
//! - `tracker`: Newton-Raphson on the model, with delay compensation and the tracking error;
//! - [`filter`]: the state estimator the law uses with `controller.state_filter: kalman` (an
//!   EKF on the model in use). The learner keeps the measurements: a model fitted to
//!   estimates its predecessor smoothed would learn that model back, not the plant.
//!
//! Life cycle:
//! - **Explore** (no model yet): the explorer drives the plant (through
//!   [`OnlineController::take_reset_request`] in trials mode).
//! - When exploration is over, a first fit job is handed out; excitation goes on until its
//!   model comes back ([`OnlineController::finish_fit`]), so the tick never waits.
//! - **Track**: Newton-Raphson on the Koopman predictor. The learner re-identifies: the
//!   recursive one ([`recursive`], default) takes every closed pair inside the tick and is
//!   rebuilt into a model every `rls_rebuild_s`; the batch one refits over the rolling window
//!   every `refit_period_s`. A new model replaces the current one only if it passes the health
//!   gates ([`run_fit_job`]). The change monitor ([`monitor`]) watches the one-step residual of
//!   the model in use and makes the learner react to a detected change.
//! - **Safe**: the state is older than `state_timeout_s` (or there is none yet): the safe
//!   command is published and the reason is reported; the previous phase resumes when a fresh
//!   state arrives.
//!
//! A reset, a safe phase or a gap of more than 1.5 periods starts a new data segment, so no
//! snapshot pair spans a hole ([`pairing`]).

mod explorer;
pub mod filter;
pub mod inputs;
pub mod learner;
pub mod monitor;
pub mod pairing;
pub mod recursive;
pub mod rollback;
mod tracker;

pub use learner::{run_fit_job, FitData, FitJob, FitOutcome, GateSettings, Verdict};
pub use pairing::{PairingRules, RollingBuffer};

use crate::config::{Config, ExploreMode, SafeCommand, StateFilter};
use crate::expr::Program;
use crate::koopman::{KoopmanError, KoopmanModel};
use crate::newton::{InputBox, KoopmanPredictor, NrSettings, StepStatus};
use explorer::{Explorer, Seen};
use filter::{FilterStats, Noise};
use inputs::{DataBox, InputNotes, Reject, Rejections};
use learner::Learner;
use monitor::{ChangeMonitor, MonitorSettings, Residual};
use pairing::DataPairing;
use std::sync::Arc;
use tracker::{TrackInput, Tracker};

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
    /// A reference trajectory that cannot be followed.
    #[error("reference: {0}")]
    Trajectory(String),
    /// A state sampled before the one already taken (its stamp went backwards).
    #[error("{topic}: sampled {behind_s:.6} s before the state already taken (its stamp went backwards)")]
    OutOfOrder {
        /// Topic.
        topic: &'static str,
        /// How far behind (s).
        behind_s: f64,
    },
}

impl InputError {
    /// The cause under which it is counted.
    pub fn cause(&self) -> Reject {
        match self {
            InputError::Length { .. } => Reject::WrongLength,
            InputError::NonFinite { .. } => Reject::NonFinite,
            InputError::Trajectory(_) => Reject::BadTrajectory,
            InputError::OutOfOrder { .. } => Reject::OutOfOrder,
        }
    }
}

/// Move the angle columns of row-major `values` (one column per output) by the whole turns
/// that bring their first sample nearest to the output `y`.
fn align_turns(values: &mut [f64], y: &[f64], angles: &[bool]) {
    let k = y.len();
    let tau = std::f64::consts::TAU;
    for (j, _) in angles.iter().enumerate().filter(|(j, a)| **a && *j < k) {
        let Some(first) = values.get(j) else { return };
        let turns = ((y[j] - first) / tau).round();
        if turns != 0.0 {
            values
                .iter_mut()
                .skip(j)
                .step_by(k)
                .for_each(|v| *v += turns * tau);
        }
    }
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

/// Counters reported in status and the summary.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct Counters {
    /// Ticks computed.
    pub ticks: u64,
    /// Refused input messages (any topic), by cause ([`inputs`]).
    pub rejected: Rejections,
    /// Accepted input messages worth counting ([`inputs`]).
    pub inputs: InputNotes,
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
    /// Plant changes the monitor detected.
    pub changes_detected: u64,
    /// Snapshot pairs the recursive learner took.
    pub recursive_updates: u64,
    /// Models put back because the one after them tracked worse ([`rollback`]).
    pub rollbacks: u64,
}

impl Counters {
    /// Refused input messages, all causes.
    pub fn rejected_messages(&self) -> u64 {
        self.rejected.total()
    }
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

impl TickReport {
    /// Before the first tick: safe, nothing known.
    fn new(m: usize, k: usize) -> Self {
        TickReport {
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
        }
    }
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

/// The latest state and whether a tick used it yet.
struct LatestState {
    x: Vec<f64>,
    /// Sample time (steady seconds), none before the first state.
    t: Option<f64>,
    /// States received.
    seq: u64,
    /// `seq` of the state the last tick used.
    used_seq: u64,
    /// `seq` when the plant answered the last reset request.
    reply_seq: u64,
    /// The outputs of every state taken, and the scratch they are evaluated into.
    data_box: DataBox,
    y: Vec<f64>,
}

/// The command of the last tick, the one being made, and the safe one.
struct Commands {
    u: Vec<f64>,
    u_new: Vec<f64>,
    /// Zero clipped into the input box.
    safe: Vec<f64>,
    input_box: InputBox,
}

impl Commands {
    fn new(cfg: &Config) -> Self {
        let m = cfg.plant.m();
        let c = &cfg.controller;
        let input_box = InputBox::new(c.u_min.clone(), c.u_max.clone());
        let mut safe = vec![0.0; m];
        input_box.safe_zero(&mut safe);
        Self {
            u: safe.clone(),
            u_new: vec![0.0; m],
            safe,
            input_box,
        }
    }

    fn set_box(&mut self, input_box: InputBox) {
        input_box.safe_zero(&mut self.safe);
        self.input_box = input_box;
    }
}

/// The current phase, the one to return to after Safe, and the exploration's span.
struct Phases {
    now: Phase,
    resume: Phase,
    explore_started: Option<f64>,
    explore_ended: Option<f64>,
}

/// The online controller (see the module docs).
pub struct OnlineController {
    cfg: Config,
    phases: Phases,
    state: LatestState,
    cmd: Commands,
    explorer: Explorer,
    pairing: DataPairing,
    learner: Learner,
    tracker: Tracker,
    filter: filter::StateFilter,
    report: TickReport,
    /// Counters.
    pub counters: Counters,
    /// Tracking error.
    pub tracking: TrackingStats,
    /// Tracking error of the plant's noise-free state (`true_state`; evaluation only).
    pub true_tracking: TrackingStats,
    adapt: Adaptation,
}

/// The per-sample side of learning: the change monitor, its residual scratch, the detection
/// times, and the cursor of the pairs the recursive learner and the monitor have seen.
struct Adaptation {
    monitor: ChangeMonitor,
    residual: Residual,
    /// `RollingBuffer::pushes` when last looked at.
    seen: u64,
    /// Detection times (the first [`MAX_CHANGE_TIMES`]; preallocated).
    change_times: Vec<f64>,
    /// The model the monitor judges with: the one in use when it began to learn its baseline,
    /// kept until it re-arms after a detection (see [`monitor`]).
    judge: Option<Arc<KoopmanModel>>,
    /// The watch after each model swap ([`rollback`]).
    rollback: rollback::Rollback<Arc<KoopmanModel>>,
    /// A command was made and the learning of its tick not yet run
    /// ([`OnlineController::learn_tick`]).
    pending: bool,
}

/// Detection times kept (the count goes on).
pub const MAX_CHANGE_TIMES: usize = 64;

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
        let cmd = Commands::new(cfg);
        let mut filter = filter::StateFilter::new(n, m, dt);
        filter.set_basis(&cfg.koopman.basis, &cfg.plant.states, &cfg.plant.inputs)?;
        let mut me = Self {
            cfg: cfg.clone(),
            phases: Phases {
                now: Phase::Safe,
                resume: Phase::Explore,
                explore_started: None,
                explore_ended: None,
            },
            state: LatestState {
                x: vec![0.0; n],
                t: None,
                seq: 0,
                used_seq: 0,
                reply_seq: 0,
                data_box: DataBox::new(k),
                y: vec![0.0; k],
            },
            pairing: DataPairing::new(n, m, dt, cap, &cmd.safe),
            cmd,
            explorer: Explorer::new(cfg),
            learner: Learner::new(),
            tracker: Tracker::new(cfg, outputs),
            filter,
            report: TickReport::new(m, k),
            counters: Counters::default(),
            tracking: TrackingStats::default(),
            true_tracking: TrackingStats::default(),
            adapt: Adaptation {
                monitor: ChangeMonitor::new(n, MonitorSettings::from_config(cfg)),
                residual: Residual::new(cfg),
                seen: 0,
                change_times: Vec::with_capacity(MAX_CHANGE_TIMES),
                judge: None,
                rollback: rollback::Rollback::new(rollback::RollbackSettings::from_config(cfg)),
                pending: false,
            },
        };
        if let Some(model) = model {
            me.warm_start(model)?;
        }
        Ok(me)
    }

    /// Start from a given model: track from the first state on.
    fn warm_start(&mut self, model: KoopmanModel) -> Result<(), OnlineError> {
        let cfg = &self.cfg;
        if model.states != cfg.plant.states || model.inputs != cfg.plant.inputs {
            return Err(OnlineError::Model(format!(
                "states {:?} / inputs {:?} differ from the config's {:?} / {:?}",
                model.states, model.inputs, cfg.plant.states, cfg.plant.inputs
            )));
        }
        let c = &cfg.controller;
        let pred = KoopmanPredictor::new(&model, &c.outputs, c.horizon_s, cfg.koopman.variant)?;
        self.install_model(Arc::new(model), pred, 0.0);
        self.phases.resume = Phase::Track;
        self.phases.explore_ended = Some(0.0);
        Ok(())
    }

    /// The config in use.
    pub fn config(&self) -> &Config {
        &self.cfg
    }
    /// Current phase.
    pub fn phase(&self) -> Phase {
        self.phases.now
    }
    /// The model in use.
    pub fn model(&self) -> Option<&Arc<KoopmanModel>> {
        self.learner.model.as_ref()
    }
    /// Version of the model in use (0: none).
    pub fn model_version(&self) -> u32 {
        self.learner.version
    }
    /// Seconds spent exploring (until the first model), if exploration ended.
    pub fn explore_duration(&self) -> Option<f64> {
        match (self.phases.explore_started, self.phases.explore_ended) {
            (Some(a), Some(b)) => Some(b - a),
            (None, Some(_)) => Some(0.0),
            _ => None,
        }
    }
    /// The reason of the last rejected model.
    pub fn last_rejection(&self) -> Option<&str> {
        self.learner.last_rejection.as_deref()
    }
    /// Samples in the rolling buffer.
    pub fn buffer_len(&self) -> usize {
        self.pairing.buffer().len()
    }
    /// Per-state minimum and maximum over the rolling buffer (none when empty).
    pub fn buffer_state_box(&self) -> Option<(Vec<f64>, Vec<f64>)> {
        self.pairing.buffer().state_box()
    }
    /// Capacity of the rolling buffer.
    pub fn buffer_capacity(&self) -> usize {
        self.pairing.buffer().capacity()
    }
    /// Time of the newest state (steady clock), if any.
    pub fn state_time(&self) -> Option<f64> {
        self.state.t
    }

    /// Estimated time from publishing a command to the plant applying it (s), clamped to
    /// `[0, dt/2]` ([`PairingRules::actuation_latency`]); the data pairing switches the
    /// recorded input at `tick + latency`. Default 0. The node sets it from the measured
    /// state transport latency.
    pub fn set_actuation_latency(&mut self, seconds: f64) {
        self.pairing.set_actuation_latency(seconds);
    }

    /// A state message sampled at `now` (the caller subtracts the transport latency when it
    /// knows it) arrived. Bad messages are counted and dropped; so is a state sampled before
    /// the newest one taken ([`InputError::OutOfOrder`]).
    pub fn on_state(&mut self, now: f64, data: &[f64]) -> Result<(), InputError> {
        let mut checked = check("state", data, self.state.x.len());
        if let (Ok(()), Some(last)) = (&checked, self.state.t) {
            if now < last {
                checked = Err(InputError::OutOfOrder {
                    topic: "state",
                    behind_s: last - now,
                });
            }
        }
        if let Err(e) = checked {
            self.counters.rejected.count(e.cause());
            return Err(e);
        }
        self.state.x.copy_from_slice(data);
        self.tracker.output(&self.state.x, &mut self.state.y);
        self.state.data_box.update(&self.state.y);
        self.state.t = Some(now);
        self.state.seq += 1;
        // the trials of the paper's protocol are kept whole for the first fit
        let keep_all =
            self.phases.now != Phase::Track && self.cfg.koopman.explore_mode == ExploreMode::Trials;
        self.pairing
            .on_state(now, data, self.cfg.koopman.window_s, keep_all);
        self.filter_state(now);
        Ok(())
    }

    /// The plant's noise-free state sampled at `now` (`true_state`), for evaluation only: it
    /// never reaches the data, the model or the law. While tracking, `h(x_true)` against the
    /// reference at `now` goes into [`Self::true_tracking`] (the settle rule of `tracking`).
    /// Checked as [`Self::on_state`].
    pub fn on_true_state(&mut self, now: f64, data: &[f64]) -> Result<(), InputError> {
        if let Err(e) = check("true_state", data, self.state.x.len()) {
            self.counters.rejected.count(e.cause());
            return Err(e);
        }
        if self.phases.now == Phase::Track && self.tracker.ready() {
            self.tracker
                .score(&self.cfg, data, now, &mut self.true_tracking);
        }
        Ok(())
    }

    /// The state filter's step for the state just stored (`controller.state_filter`).
    fn filter_state(&mut self, now: f64) {
        let c = &self.cfg.controller;
        if c.state_filter != StateFilter::Kalman {
            return;
        }
        let Some(model) = self.learner.model.as_deref() else {
            self.filter.reset();
            return;
        };
        let u = self.pairing.closed_input().unwrap_or(&self.cmd.u);
        let noise = Noise {
            measurement_std: &c.filter_measurement_std,
            process_std: &c.filter_process_std,
            bias_std: &c.filter_bias_std,
        };
        self.filter.update(model, now, &self.state.x, u, noise);
    }

    /// The state filter's estimate of the newest state, when the filter is on and has one.
    pub fn state_estimate(&self) -> Option<&[f64]> {
        match self.cfg.controller.state_filter {
            StateFilter::Kalman => self.filter.estimate(),
            StateFilter::None => None,
        }
    }

    /// The state filter's counters, when the filter is on.
    pub fn filter_stats(&self) -> Option<&FilterStats> {
        (self.cfg.controller.state_filter == StateFilter::Kalman).then_some(&self.filter.stats)
    }

    /// A reference message (k values, a setpoint held until the next).
    pub fn on_reference(&mut self, data: &[f64]) -> Result<(), InputError> {
        if let Err(e) = check("reference", data, self.report.reference.len()) {
            self.counters.rejected.count(e.cause());
            return Err(e);
        }
        self.note_outside_data(data);
        self.tracker.set_setpoint(&self.cfg, data);
        Ok(())
    }

    /// A reference trajectory received at `now`: sample `times` (s, in the controller's time,
    /// strictly increasing) with one value per output each (row-major `values`), followed with
    /// linear interpolation and its end values held; a setpoint message ends it. As
    /// ros2_control's joint_trajectory_controller does: a trajectory that ends before `now` is
    /// refused, and one whose first sample lies ahead starts from where the output is now (a
    /// sample `(now, y)` put first), so its first point is reached by its time, not stepped
    /// to. Outputs flagged in `angles` are moved by whole turns to the output's own unwrapped
    /// value (odometry's yaw counts turns; a path's yaw is in (-pi, pi]).
    pub fn on_trajectory(
        &mut self,
        now: f64,
        mut times: Vec<f64>,
        mut values: Vec<f64>,
        angles: &[bool],
    ) -> Result<(), InputError> {
        let k = self.report.reference.len();
        let checked = crate::reference::Reference::trajectory(
            times.clone(),
            values.clone(),
            k,
            crate::reference::Interpolation::Linear,
        )
        .map_err(|e| e.to_string())
        .and_then(|_| match times.last() {
            Some(end) if *end < now => Err(format!("the trajectory ended {:.3} s ago", now - end)),
            _ => Ok(()),
        });
        if let Err(e) = checked {
            self.counters.rejected.count(Reject::BadTrajectory);
            return Err(InputError::Trajectory(e));
        }
        self.note_outside_data(&values);
        if self.state.t.is_some() {
            let mut y = vec![0.0; k];
            self.tracker.output(&self.state.x, &mut y);
            if y.iter().all(|v| v.is_finite()) {
                align_turns(&mut values, &y, angles);
                if times[0] > now {
                    times.insert(0, now);
                    values.splice(0..0, y);
                }
            }
        }
        self.tracker.set_trajectory(&self.cfg, times, values);
        Ok(())
    }

    /// Count a message refused before it reached the core (undecodable, another writer).
    pub fn count_rejected(&mut self, why: Reject) {
        self.counters.rejected.count(why);
    }

    /// Count an accepted state or reference worth a word (see [`InputNotes`]).
    pub fn notes_mut(&mut self) -> &mut InputNotes {
        &mut self.counters.inputs
    }

    /// Reference values (one point or row-major points) far outside the outputs seen in the
    /// data ([`DataBox::far_outside`]) are counted; they are followed all the same, the
    /// commands saturating in the input box.
    fn note_outside_data(&mut self, values: &[f64]) {
        if self.state.data_box.far_outside(values).is_some() {
            self.counters.inputs.reference_outside_data += 1;
        }
    }

    /// Where `values` is far outside the data: `(output, value, lo, hi)` (see
    /// [`DataBox::far_outside`]).
    pub fn outside_data(&self, values: &[f64]) -> Option<(usize, f64, f64, f64)> {
        self.state.data_box.far_outside(values)
    }

    /// A reset request for the plant (trials mode), to send through its `~/reset_state`.
    pub fn take_reset_request(&mut self) -> Option<Vec<f64>> {
        self.explorer.take_reset_request()
    }

    /// The plant answered the reset request (`ok`) at `now`.
    pub fn reset_done(&mut self, now: f64, ok: bool) {
        let _ = now;
        // states that arrived before the reply may predate the reset: the trial starts with
        // the first state that arrives after it
        self.state.reply_seq = self.state.seq;
        self.explorer.reset_done(ok);
    }

    /// One control tick at `now`: decide the phase and the command, then learn from the pairs
    /// that arrived since the last tick. Never allocates.
    pub fn tick(&mut self, now: f64) -> &TickReport {
        self.command_tick(now);
        self.learn_tick();
        &self.report
    }

    /// The command half of [`Self::tick`]: a node publishes the command it returns, then calls
    /// [`Self::learn_tick`], so that the recursive learner's update and the change monitor are
    /// not between the state and the command. The two halves touch different parts (the
    /// learning reads the pairs, the learner and the monitor; the command the phases, the
    /// tracker and the input box), so the results are those of [`Self::tick`]. A learning
    /// half not run by the next tick is run first.
    pub fn command_tick(&mut self, now: f64) -> &TickReport {
        self.learn_tick();
        self.counters.ticks += 1;
        let age = self.state.t.map(|t| now - t);
        self.report.fresh_state = self.state.seq != self.state.used_seq;
        self.report.state_age_s = age;
        self.report.step = None;
        match age {
            Some(a) if a <= self.cfg.controller.state_timeout_s => {
                if self.phases.now == Phase::Safe {
                    self.leave_safe(now);
                }
                match self.phases.now {
                    Phase::Explore => self.explore_tick(now),
                    Phase::Track => self.track_tick(now),
                    Phase::Safe => unreachable!("left above"),
                }
            }
            _ => self.safe_tick(age.is_none()),
        }
        self.state.used_seq = self.state.seq;
        self.adapt.pending = true;
        self.finish_tick(now)
    }

    /// The learning half of the last [`Self::command_tick`] (once; a no-op if it ran).
    pub fn learn_tick(&mut self) {
        if std::mem::take(&mut self.adapt.pending) {
            self.learn();
        }
    }

    /// The state is stale or missing: the safe command.
    fn safe_tick(&mut self, never_had_state: bool) {
        if self.phases.now != Phase::Safe {
            self.phases.resume = self.phases.now;
            self.counters.state_timeouts += 1;
            self.pairing.stop();
        }
        self.phases.now = Phase::Safe;
        match self.cfg.controller.safe_command {
            SafeCommand::Zero => self.cmd.u_new.copy_from_slice(&self.cmd.safe),
            SafeCommand::Hold => self.cmd.u_new.copy_from_slice(&self.cmd.u),
        }
        self.report.message = if never_had_state {
            "no state received yet: safe command"
        } else {
            "state is stale: safe command"
        };
    }

    /// A fresh state after a safe phase: back to the phase it interrupted.
    fn leave_safe(&mut self, now: f64) {
        self.phases.now = self.phases.resume;
        match self.phases.now {
            Phase::Track => {
                self.pairing.start();
                if self.tracker.ready()
                    && self.phases.explore_ended.is_some()
                    && self.tracking.count == 0
                {
                    // first state after loading a model: the track clock starts now
                    self.begin_track(now);
                }
            }
            Phase::Explore => {
                self.phases.explore_started.get_or_insert(now);
                self.explorer.resume(&self.cfg, now, &mut self.pairing);
            }
            Phase::Safe => {}
        }
    }

    /// The command into the box, the data pairing told, the report completed.
    fn finish_tick(&mut self, now: f64) -> &TickReport {
        if self.state.t.is_some() {
            self.tracker.output(&self.state.x, &mut self.report.output);
        }
        let tracking = self.phases.now == Phase::Track;
        self.tracker
            .reference_now(tracking, now, &mut self.report.reference_now);
        // never publish a non-finite or out-of-box command
        self.cmd.input_box.sanitize(&mut self.cmd.u_new);
        self.pairing.on_command(now, &self.cmd.u_new);
        self.cmd.u.copy_from_slice(&self.cmd.u_new);
        self.report.u.copy_from_slice(&self.cmd.u_new);
        self.report.phase = self.phases.now;
        self.report.t_track = if tracking || self.phases.resume == Phase::Track {
            now - self.tracker.start()
        } else {
            0.0
        };
        &self.report
    }

    fn explore_tick(&mut self, now: f64) {
        let seen = Seen {
            x: &self.state.x,
            t: self.state.t.unwrap_or(now),
            after_reset: self.state.seq > self.state.reply_seq,
        };
        self.cmd.u_new.copy_from_slice(&self.cmd.u);
        let (message, done) = self.explorer.tick(
            &self.cfg,
            now,
            seen,
            &mut self.pairing,
            &self.cmd.safe,
            &mut self.cmd.u_new,
        );
        self.counters.resets = self.explorer.resets;
        self.report.message = message;
        if done && self.phases.explore_ended.is_none() && !self.learner.in_flight() {
            // ask for the first model over everything collected
            self.learner.schedule(now); // take_fit_job hands it out
        }
    }

    /// The pairs closed since the last tick: the change monitor sees the residual of the model
    /// in use, then the recursive learner (if any, and not frozen) takes the pair. Never
    /// allocates.
    fn learn(&mut self) {
        let buffer = self.pairing.buffer();
        let new = buffer.pushes() - self.adapt.seen;
        self.adapt.seen = buffer.pushes();
        let Some(model) = self.learner.model.clone() else {
            return;
        };
        let a = &mut self.adapt;
        if !a.monitor.judging() || a.judge.is_none() {
            a.judge = Some(model.clone());
        }
        let judge = a.judge.clone().unwrap_or_else(|| model.clone());
        for back in (0..(new as usize).min(buffer.len())).rev() {
            let Some(pairing::Pair {
                x,
                u,
                x_next: xn,
                t_next: t,
                t: t_prev,
            }) = buffer.recent_pair(back)
            else {
                continue;
            };
            // the model predicts one step of dt: a pair whose spacing is off by more than a
            // tenth of it (a late state over DDS) is learned from, but not judged
            let regular = ((t - t_prev) / self.cfg.controller.dt() - 1.0).abs() <= 0.1;
            // the input the plant held before (none at a segment start: no switch to judge)
            let u_prev = buffer.recent_pair(back + 1).map_or(u, |p| p.u);
            let switch = self.cfg.monitor.switch_uncertainty;
            let residual = match regular {
                true => a.residual.compute(&judge, (x, u, xn), u_prev, switch),
                false => None,
            };
            if let Some((r, timing2)) = residual {
                if a.monitor.on_residual(t, r, timing2) {
                    self.counters.changes_detected += 1;
                    if a.change_times.len() < MAX_CHANGE_TIMES {
                        a.change_times.push(t);
                    }
                    if !self.learner.frozen {
                        self.learner.on_change(&self.cfg, t);
                    }
                }
            }
            if let (Some(rls), false) = (self.learner.rls.as_mut(), self.learner.frozen) {
                if rls.update(x, u, xn) {
                    self.counters.recursive_updates += 1;
                }
            }
        }
        self.learner.tick(&self.cfg);
    }

    /// The squared tracking error `e` of the state just used: roll the model back if the
    /// watch says so (the model returns from the next tick).
    fn watch_rollback(&mut self, now: f64, e: f64) {
        let changes = self.counters.changes_detected;
        let rate = self.cfg.controller.rate_hz;
        let rollback::RollbackVerdict::Restore { model, .. } =
            self.adapt.rollback.on_error(now, e, changes, rate)
        else {
            return;
        };
        let c = &self.cfg.controller;
        match KoopmanPredictor::new(&model, &c.outputs, c.horizon_s, self.cfg.koopman.variant) {
            Ok(pred) => {
                self.counters.rollbacks += 1;
                self.tracker.install(&self.cfg, &model, pred);
                let _ = self
                    .filter
                    .set_basis(&model.basis, &model.states, &model.inputs);
                self.learner.install(model);
            }
            // it was in use before: it builds
            Err(_) => self.adapt.rollback.reset(),
        }
    }

    /// Models put back so far ([`rollback`]).
    pub fn rollbacks(&self) -> u64 {
        self.counters.rollbacks
    }

    fn begin_track(&mut self, now: f64) {
        self.adapt.rollback.reset();
        self.adapt.monitor.start(now);
        self.learner.schedule(now + self.cfg.koopman.refit_period_s);
        self.tracking = TrackingStats::default();
        self.true_tracking = TrackingStats::default();
        self.tracker.begin(&self.cfg, now, &self.state.x);
    }

    fn track_tick(&mut self, now: f64) {
        let x_nr = match self.cfg.controller.state_filter {
            StateFilter::Kalman => self.filter.estimate(),
            StateFilter::None => None,
        };
        let x_nr = x_nr.unwrap_or(&self.state.x);
        let input = TrackInput {
            x: &self.state.x,
            x_nr,
            x_t: self.state.t.unwrap_or(now),
            fresh: self.report.fresh_state,
            u: &self.cmd.u,
        };
        let model = self.learner.model.as_deref();
        let scored = (self.tracking.count, self.tracking.sum);
        let (out, message) = self.tracker.step(
            &self.cfg,
            model,
            now,
            input,
            &mut self.cmd.u_new,
            &mut self.tracking,
        );

        self.counters.step_status[out.status as usize] += 1;
        self.report.step = Some(out.status);
        for i in 0..out.prediction.len() {
            self.report.prediction[i] = out.prediction[i];
            self.report.reference[i] = out.prediction[i] + out.error[i];
        }
        self.report.message = message;
        if self.tracking.count > scored.0 {
            let e = self.tracking.sum - scored.1;
            self.watch_rollback(now, e);
        }
    }

    /// A fit job, when one is due at `now` and none is running. Allocates (a copy of the
    /// window); call it after the tick, not inside it.
    pub fn take_fit_job(&mut self, now: f64) -> Option<FitJob> {
        self.learner.take_job(
            &self.cfg,
            now,
            self.pairing.buffer(),
            self.phases.explore_ended.is_some(),
            &mut self.counters,
        )
    }

    /// A fit job came back at `now`. Returns the verdict; on acceptance the model is in use
    /// from the next tick (and the track phase begins if this was the first model).
    pub fn finish_fit(&mut self, now: f64, outcome: FitOutcome) -> Verdict {
        let buffer = self.pairing.buffer_mut();
        match self
            .learner
            .finish(&self.cfg, now, outcome, buffer, &mut self.counters)
        {
            Ok((model, pred)) => {
                self.install_model(model, pred, now);
                Verdict::Accepted
            }
            Err(why) => Verdict::Rejected(why),
        }
    }

    fn install_model(&mut self, model: Arc<KoopmanModel>, pred: KoopmanPredictor, now: f64) {
        if let Some(previous) = &self.learner.model {
            let changes = self.counters.changes_detected;
            self.adapt.rollback.on_swap(now, previous, changes);
        }
        let first = self.tracker.install(&self.cfg, &model, pred);
        // a basis that does not compile leaves the filter passing the measurement through
        let _ = self
            .filter
            .set_basis(&model.basis, &model.states, &model.inputs);
        self.learner.install(model);
        if !first || self.phases.explore_ended.is_some() {
            return;
        }
        self.phases.explore_ended = Some(now);
        if self.phases.now == Phase::Explore {
            self.phases.now = Phase::Track;
            self.begin_track(now);
            self.pairing.start();
        } else {
            self.phases.resume = Phase::Track;
            self.begin_track(now);
        }
    }

    /// Whether a fit job is running.
    pub fn fit_in_flight(&self) -> bool {
        self.learner.in_flight()
    }

    /// The last command.
    pub fn command(&self) -> &[f64] {
        &self.cmd.u
    }

    /// The safe command of the input box in force (zero clipped into it).
    pub fn safe_command(&self) -> &[f64] {
        &self.cmd.safe
    }

    /// Marker for the explore trial in progress (trials mode): (trial index, total).
    pub fn trial_progress(&self) -> Option<(usize, usize)> {
        self.explorer
            .trial()
            .map(|trial| (trial, self.cfg.koopman.trials))
    }

    /// Apply changed runtime settings (the `ros2 param set` ones: alpha, damping, input box,
    /// timeout, safe command, status decimation, delay compensation, state filter and its
    /// noise levels, refit period, ridge, gates, the recursive learner's and the change
    /// monitor's); they take effect at the next tick. Structural settings must not differ from the
    /// running ones (the parameter layer refuses them).
    pub fn update_settings(&mut self, cfg: &Config) -> Result<(), String> {
        let s = NrSettings::from_config(&cfg.controller);
        s.validate(self.cmd.u.len())?;
        let (new, old) = (&cfg.controller, &self.cfg.controller);
        if (new.state_filter, &new.filter_bias_std) != (old.state_filter, &old.filter_bias_std) {
            // switched on, or bias states added or dropped: it starts from the next state
            self.filter.reset();
        }
        self.cmd.set_box(s.input_box.clone());
        self.tracker.set_settings(s);
        self.adapt
            .monitor
            .set_settings(MonitorSettings::from_config(cfg));
        self.adapt
            .rollback
            .set_settings(rollback::RollbackSettings::from_config(cfg));
        self.cfg = cfg.clone();
        Ok(())
    }

    /// Freeze (true) or resume (false) learning: while frozen no fit job is handed out, a fit
    /// that was already running is discarded when it comes back, and the model in use stays
    /// (`~/freeze_learning`).
    pub fn freeze_learning(&mut self, frozen: bool) {
        self.learner.frozen = frozen;
    }

    /// Whether learning is frozen.
    pub fn learning_frozen(&self) -> bool {
        self.learner.frozen
    }

    /// Forget the model and the data, and explore again from `now` (`~/reset_model`). A fit
    /// in flight is ignored when it returns.
    pub fn reset_model(&mut self, now: f64) {
        self.learner.reset();
        self.adapt.rollback.reset();
        self.adapt.monitor.stop();
        self.tracker.reset();
        self.filter.reset();
        self.pairing.buffer_mut().trim_before(f64::INFINITY);
        self.phases.explore_started = Some(now);
        self.phases.explore_ended = None;
        self.explorer.restart(&self.cfg, now);
        if self.phases.now == Phase::Safe {
            self.phases.resume = Phase::Explore;
        } else {
            self.phases.now = Phase::Explore;
        }
        self.pairing.start();
    }

    /// Plant changes the monitor detected so far.
    pub fn changes_detected(&self) -> u64 {
        self.counters.changes_detected
    }

    /// The change monitor's CUSUM statistic (0 until it has a baseline; the alarm level is
    /// `monitor.threshold`).
    pub fn change_statistic(&self) -> f64 {
        self.adapt.monitor.statistic()
    }

    /// The largest CUSUM statistic since the monitor was first armed.
    pub fn change_statistic_peak(&self) -> f64 {
        self.adapt.monitor.peak
    }

    /// Whether the change monitor watches (its baseline is learned).
    pub fn monitor_armed(&self) -> bool {
        self.adapt.monitor.armed()
    }

    /// Sample times of the detected changes (the first [`MAX_CHANGE_TIMES`]).
    pub fn change_times(&self) -> &[f64] {
        &self.adapt.change_times
    }

    /// What the last tick produced.
    pub fn last_report(&self) -> &TickReport {
        &self.report
    }

    /// The state used by the last tick.
    pub fn state(&self) -> &[f64] {
        &self.state.x
    }
}

/// Closed loops with a plant that changes mid-run (a `tests.rs`, as the purity scan expects
/// of test-only code that prints).
#[cfg(test)]
#[path = "scenarios/tests.rs"]
mod scenarios;
#[cfg(test)]
mod tests;
