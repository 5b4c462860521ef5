//! The controller's event handlers: one method per kind of event the node's loop receives.
//!
//! Why a struct of named parts: the loop used to be one `select!` whose branches shared thirty
//! loose variables. Here the mutable state of a running controller is one value made of the
//! core, the clock, the outputs, the statistics, the tick timing, the run log and the
//! lifecycle, and each handler says which of them it changes. Nothing else touches the core,
//! so no locks are needed; fits run on the fit pool's threads and only their verdicts come back.

use super::fits::FitWorker;
use super::inputs::{Admit, Arrivals, LogBudget, Say, StateSource};
use super::outputs::{self, Outputs};
use super::services::{self, ModelRequest};
use super::{ControllerOptions, ControllerRun, TraceRow, REC_REFERENCE, REC_STATE, REC_TRUE_STATE};
use crate::config::{Config, Trigger};
use crate::online::inputs::Reject;
use crate::online::{FitOutcome, OnlineController, Phase, Verdict};
use crate::ros::clock::{NodeClock, Sent};
use crate::ros::lifecycle::{self as lc, Lifecycle, Primary};
use crate::ros::msgs::{Clock, Float64MultiArray, TriggerResponse};
use crate::ros::summary::Summary;
use crate::stats::LoopStats;
use crate::wire::adapt::{
    RefUpdate, ReferenceCodec, ReferenceMsg, StateCodec, StateMsg, TimedSamples,
};
use crate::wire::ArrayView;
use ros2_client::MessageInfo;
use std::time::Instant;
use tracing::{debug, info, warn};

/// Whether the loop goes on after an event.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Flow {
    Continue,
    Stop,
}

/// A running controller: everything the event handlers change.
pub(super) struct ControllerLoop {
    /// Fully qualified node name (for logs).
    name: String,
    core: OnlineController,
    /// The settings in force (runtime parameters replace it).
    cfg: Config,
    opts: ControllerOptions,
    clock: NodeClock,
    out: Outputs,
    stats: LoopStats,
    timing: TickTiming,
    log: RunLog,
    /// The log's budget per kind of message.
    say: LogBudget,
    /// The writer followed and the arrival times of states and references.
    guard: InputGuard,
    life: Lifecycle,
    fits: FitWorker,
    /// The message adapters of the state and the reference (`io.*`).
    codecs: Codecs,
    /// `koopman.autosave_s`.
    autosave: super::autosave::Autosave,
    /// What became of the real-time settings (for the summary).
    pub(super) realtime: crate::ros::realtime::RtReport,
}

/// The decoders of the ports the controller reads.
struct Codecs {
    state: StateCodec,
    reference: ReferenceCodec,
}

/// When the loop ticked, in steady and controller time.
struct TickTiming {
    period_s: f64,
    /// Steady time of the last tick.
    last_tick: Option<Instant>,
    /// Controller time of the last tick.
    last_tick_t: Option<f64>,
    /// The next tick deadline in ROS time (simulated time, timer trigger).
    sim_deadline: Option<f64>,
    last_diag: Instant,
    last_progress: Instant,
    /// The ticker's phase lock, told of every state taken (`controller.phase_lock`).
    phase: Option<crate::rt::PhaseHandle>,
}

/// What a run reports besides the summary.
struct RunLog {
    /// The per-tick trace, if asked for.
    trace: Vec<TraceRow>,
    last_phase: Option<Phase>,
    /// Controller time when the track phase began.
    track_began: Option<f64>,
    /// Change detections already logged.
    changes_logged: u64,
    /// Rollbacks already logged.
    rollbacks_logged: u64,
}

/// What the node keeps about its inputs ([`super::inputs`]).
#[derive(Default)]
struct InputGuard {
    source: StateSource,
    states: Arrivals,
    references: Arrivals,
}

impl ControllerLoop {
    /// `n` states queued before the loop started were skipped (summary `inputs`).
    pub(super) fn note_states_queued_at_start(&mut self, n: u64) {
        self.core.notes_mut().state_queued_at_start += n;
    }

    /// Report the states taken to the ticker's phase lock.
    pub(super) fn lock_phase(&mut self, phase: crate::rt::PhaseHandle) {
        self.timing.phase = Some(phase);
    }

    /// A controller about to run: steady time starts at `start`.
    pub(super) fn new(
        name: String,
        core: OnlineController,
        cfg: Config,
        opts: ControllerOptions,
        out: Outputs,
        start: Instant,
        fits: FitWorker,
    ) -> Self {
        let period_s = cfg.controller.dt();
        let mut trace = Vec::new();
        if opts.trace {
            let rows = opts
                .duration
                .map(|d| (d.as_secs_f64() / period_s) as usize + 16)
                .unwrap_or(0)
                .min(10_000_000);
            trace.reserve(rows);
        }
        let codecs = Codecs {
            state: StateCodec::new(&cfg.io.state, cfg.plant.n()),
            reference: ReferenceCodec::new(&cfg.io.reference, cfg.controller.outputs.len()),
        };
        Self {
            name,
            core,
            clock: NodeClock::new(start, cfg.use_sim_time),
            cfg,
            opts,
            out,
            stats: LoopStats::default(),
            timing: TickTiming {
                period_s,
                last_tick: None,
                last_tick_t: None,
                sim_deadline: None,
                last_diag: start,
                last_progress: start,
                phase: None,
            },
            log: RunLog {
                trace,
                last_phase: None,
                track_began: None,
                changes_logged: 0,
                rollbacks_logged: 0,
            },
            say: LogBudget::default(),
            guard: InputGuard::default(),
            life: Lifecycle::new(),
            fits,
            codecs,
            autosave: super::autosave::Autosave::new(),
            realtime: Default::default(),
        }
    }

    /// The node's lifecycle state.
    pub(super) fn lifecycle(&self) -> &Lifecycle {
        &self.life
    }

    /// Configure and activate (autostart); the transitions, to announce.
    pub(super) fn autostart(&mut self) -> [Option<lc::Happened>; 2] {
        ["configure", "activate"].map(|label| {
            self.life.change(&lc::Transition {
                id: 0,
                label: label.into(),
            })
        })
    }

    /// The stamp (ns, ROS time) of what the node publishes now.
    pub(super) fn stamp_ns(&self) -> i64 {
        self.clock.stamp_ns()
    }

    /// Fully qualified node name.
    pub(super) fn name(&self) -> &str {
        &self.name
    }

    /// Ticking: the lifecycle is active.
    fn active(&self) -> bool {
        self.life.state == Primary::Active
    }

    /// Publish the starting model, if any.
    pub(super) fn send_current_model(&mut self) {
        if let Some(m) = self.core.model().cloned() {
            self.out
                .send_model(&self.clock, &m, self.core.model_version());
        }
    }

    /// `--track-duration`.
    pub(super) fn track_duration(&self) -> Option<f64> {
        self.opts.track_duration
    }

    /// Start a reset call if the core asks for one.
    pub(super) fn start_reset_if_asked(&mut self, reset: &mut services::ResetCall<'_>) {
        reset.start_if_asked(&mut self.core);
    }

    /// Whether the last tick was at least `--track-duration` after the track phase began.
    pub(super) fn tracked_enough(&self) -> bool {
        match (
            self.opts.track_duration,
            self.log.track_began,
            self.timing.last_tick_t,
        ) {
            (Some(d), Some(t0), Some(t)) => t - t0 >= d - 1e-9,
            _ => false,
        }
    }

    /// A `/clock` message (simulated time): take a waiting state, tick at the deadlines of ROS
    /// time (timer trigger); stops at `--duration` of ROS time.
    pub(super) fn on_clock(&mut self, c: &Clock) -> Flow {
        let (t, first) = self.clock.on_clock(c);
        if first {
            info!(node = %self.name, t, "first /clock");
        }
        if self.opts.duration.is_some_and(|d| t >= d.as_secs_f64()) {
            return Flow::Stop;
        }
        if self.active() {
            self.take_sim_state();
            self.take_sim_true();
        }
        if self.cfg.controller.trigger == Trigger::Timer && self.active() {
            let period_s = self.timing.period_s;
            let d = self.timing.sim_deadline.get_or_insert(t);
            if t + 1e-9 >= *d {
                while *d <= t + 1e-9 {
                    *d += period_s;
                }
                self.tick(Instant::now());
            }
        }
        Flow::Continue
    }

    /// A steady-clock deadline (`missed` skipped so far): ticks with the timer trigger; with
    /// the state trigger only as a watchdog when states stopped driving the loop.
    pub(super) fn on_tick(&mut self, missed: u64) {
        if missed > self.stats.missed_ticks {
            self.stats.overruns += 1;
        }
        self.stats.missed_ticks = missed;
        if self.timing.phase.as_ref().is_some_and(|p| p.locked()) {
            self.stats.phase_locked_ticks += 1;
        }
        let now = Instant::now();
        let due = match self.cfg.controller.trigger {
            Trigger::Timer => true,
            Trigger::State => self
                .timing
                .last_tick
                .is_none_or(|t| (now - t).as_secs_f64() > 1.5 * self.timing.period_s),
        };
        if due && self.active() && !self.cfg.use_sim_time {
            self.tick(now);
        }
    }

    /// New settings from a parameter change; runtime ones apply from the next tick.
    pub(super) fn on_param(&mut self, new_cfg: Config) {
        match self.core.update_settings(&new_cfg) {
            Ok(()) => {
                info!(node = %self.name, "parameters set");
                self.cfg = new_cfg;
            }
            Err(e) => warn!(node = %self.name, error = %e, "parameter change not applied"),
        }
    }

    /// A state message (or an undecodable one): decoded by the `io.state` adapter; a message
    /// without a configured field is counted and refused like any bad state, and so is a
    /// state of a second writer ([`StateSource`]).
    pub(super) fn on_state<E: std::fmt::Display>(&mut self, r: Result<(StateMsg, MessageInfo), E>) {
        let now = Instant::now();
        let (msg, info) = match r {
            Ok(_) if !self.active() => return,
            Ok(m) => m,
            Err(e) => {
                self.core.count_rejected(Reject::Undecodable);
                let name = &self.name;
                self.say.warn(name, Say::BadState, now, || {
                    format!("state: undecodable message: {e}")
                });
                return;
            }
        };
        let writer = info.publisher_gid();
        if !self.admit_writer(writer, now) {
            return;
        }
        let (x, stamp) = match self.codecs.state.decode(&msg) {
            Ok(d) => d,
            Err(e) => {
                self.core.count_rejected(Reject::Undecodable);
                self.say
                    .warn(&self.name, Say::BadState, now, || e.to_string());
                return;
            }
        };
        if self.cfg.use_sim_time {
            let x = x.to_vec();
            return self.on_sim_state(x, writer, now);
        }
        let source_ns = info.source_timestamp().map(|ts| ts.to_nanos());
        let st = self.clock.wall_state_time(now, source_ns, stamp);
        let result = self.core.on_state(st.t, x);
        if result.is_ok() {
            self.guard.source.took(writer, now);
            let view = ArrayView::new(x);
            self.out
                .record(&self.clock, REC_STATE, Sent::Source(source_ns), &view);
            if let Some(l) = st.latency_s {
                self.core.set_actuation_latency(l);
            }
            self.note_state_timing(now, st.stamp_off_s);
        }
        self.after_wall_state(now, st.sample_ns, result);
    }

    /// Whether a state of `writer` may be taken now; a second writer's is counted and said.
    fn admit_writer(&mut self, writer: ros2_client::Gid, now: Instant) -> bool {
        let timeout = std::time::Duration::from_secs_f64(self.cfg.controller.state_timeout_s);
        match self.guard.source.admit(writer, now, timeout) {
            Admit::Yes => true,
            Admit::Switched => {
                info!(node = %self.name, "state: following a new writer (the one before was silent for state_timeout_s)");
                true
            }
            Admit::Foreign => {
                self.core.count_rejected(Reject::ForeignWriter);
                self.say.warn(&self.name, Say::ForeignState, now, || {
                    "state: refused from a second writer while the one in use is alive \
                     (two publishers on the state topic?)"
                        .into()
                });
                false
            }
        }
    }

    /// Count (and say, budgeted) a state faster than the loop or with a stamp of another clock.
    fn note_state_timing(&mut self, now: Instant, stamp_off_s: Option<f64>) {
        if self.guard.states.too_soon(now, 0.5 * self.timing.period_s) {
            self.core.notes_mut().state_over_rate += 1;
        }
        if let Some(off) = stamp_off_s {
            self.core.notes_mut().stamp_unusable += 1;
            self.say.warn(&self.name, Say::Stamp, now, || {
                let dir = if off > 0.0 { "ahead of" } else { "behind" };
                format!(
                    "state: its stamp is {:.3} s {dir} this host's clock: the receive time is its \
                     sample time (clocks not synchronised?)",
                    off.abs()
                )
            });
        }
    }

    /// Simulated time: a state is stamped with the `/clock` of its step, so it waits for that
    /// clock; a repeat of the state already taken is dropped.
    fn on_sim_state(&mut self, x: Vec<f64>, writer: ros2_client::Gid, now: Instant) {
        if self.clock.offer_sim_state(x) {
            self.guard.source.took(writer, now);
            self.take_sim_state();
        } else if self.timing.last_tick_t.is_some() {
            // the plant says its state again: our command was lost (e.g. sent before its
            // reader matched); send the same one again
            let _ = self.out.send_command(&self.clock);
        }
    }

    /// Simulated time: hand the waiting state to the core once its clock is here.
    fn take_sim_state(&mut self) {
        let Some((ts, x)) = self.clock.take_sim_state() else {
            return;
        };
        // recorded when taken, at the clock of its step
        let msg = Float64MultiArray {
            layout: Default::default(),
            data: x,
        };
        self.out
            .record(&self.clock, REC_STATE, Sent::Source(None), &msg);
        let result = self.core.on_state(ts, &msg.data);
        self.clock.sim_state_used(msg.data);
        match result {
            Ok(()) if self.cfg.controller.trigger == Trigger::State => self.tick(Instant::now()),
            Ok(()) => {}
            Err(e) => self
                .say
                .warn(&self.name, Say::BadState, Instant::now(), || e.to_string()),
        }
    }

    /// Wall time, after the core took (or refused) a state: its sample time was its header
    /// stamp, else its receive time less the transport latency (from the writer's source
    /// timestamp); with the state trigger it ticks, at most at twice the rate.
    fn after_wall_state(
        &mut self,
        now: Instant,
        sample_ns: Option<i64>,
        result: Result<(), crate::online::InputError>,
    ) {
        match result {
            Ok(()) => {
                self.clock.state_taken(sample_ns);
                if let Some(phase) = &self.timing.phase {
                    phase.observe(sampled_at(now, sample_ns), now);
                }
                let rate_ok = self
                    .timing
                    .last_tick
                    .is_none_or(|t| (now - t).as_secs_f64() >= 0.5 * self.timing.period_s);
                if self.cfg.controller.trigger == Trigger::State && rate_ok {
                    self.tick(now);
                }
            }
            Err(e) => self
                .say
                .warn(&self.name, Say::BadState, now, || e.to_string()),
        }
    }

    /// A `true_state` message (the plant's noise-free state): recorded, and scored against
    /// the reference at its sample time (evaluation only; never used for control).
    pub(super) fn on_true_state<E: std::fmt::Display>(
        &mut self,
        r: Result<(Float64MultiArray, MessageInfo), E>,
    ) {
        match r {
            Ok(_) if !self.active() => {}
            Ok((msg, _)) if self.cfg.use_sim_time => {
                if self.clock.offer_sim_true(msg.data) {
                    self.take_sim_true();
                }
            }
            Ok((msg, info)) => {
                let source_ns = info.source_timestamp().map(|ts| ts.to_nanos());
                self.out
                    .record(&self.clock, REC_TRUE_STATE, Sent::Source(source_ns), &msg);
                let now = Instant::now();
                let t = self.clock.wall_true_time(now);
                if let Err(e) = self.core.on_true_state(t, &msg.data) {
                    self.say
                        .warn(&self.name, Say::BadTrueState, now, || e.to_string());
                }
            }
            Err(e) => {
                self.core.count_rejected(Reject::Undecodable);
                self.say
                    .warn(&self.name, Say::BadTrueState, Instant::now(), || {
                        format!("true_state: undecodable message: {e}")
                    });
            }
        }
    }

    /// Simulated time: score the waiting true state once its clock is here.
    fn take_sim_true(&mut self) {
        let Some((ts, x)) = self.clock.take_sim_true() else {
            return;
        };
        let msg = Float64MultiArray {
            layout: Default::default(),
            data: x,
        };
        self.out
            .record(&self.clock, REC_TRUE_STATE, Sent::Source(None), &msg);
        if let Err(e) = self.core.on_true_state(ts, &msg.data) {
            self.say
                .warn(&self.name, Say::BadTrueState, Instant::now(), || {
                    e.to_string()
                });
        }
    }

    /// A reference message: a new setpoint or trajectory (the `io.reference` adapter), unless
    /// the config fixes the reference.
    pub(super) fn on_reference<E: std::fmt::Display>(
        &mut self,
        r: Result<(ReferenceMsg, MessageInfo), E>,
    ) {
        let now = Instant::now();
        let (msg, info) = match r {
            Ok(m) => m,
            Err(e) => {
                self.core.count_rejected(Reject::Undecodable);
                self.say.warn(&self.name, Say::BadReference, now, || {
                    format!("reference: undecodable message: {e}")
                });
                return;
            }
        };
        let source_ns = info.source_timestamp().map(|ts| ts.to_nanos());
        let decoded = self.codecs.reference.decode(&msg);
        // the setpoint as received, or, through a mapping, the one it decodes to
        // (a trajectory is not recorded)
        let sent = Sent::Source(source_ns);
        match (&msg, &decoded) {
            (ReferenceMsg::Array(a), _) if self.codecs.reference.passes_through() => {
                self.out.record(&self.clock, REC_REFERENCE, sent, a)
            }
            (_, Ok(RefUpdate::Setpoint(v))) => {
                self.out
                    .record(&self.clock, REC_REFERENCE, sent, &ArrayView::new(v))
            }
            _ => {}
        }
        if self.cfg.controller.reference.is_some() {
            self.say.warn(&self.name, Say::BadReference, now, || {
                "reference topic ignored: the config sets controller.reference".into()
            });
            return;
        }
        match decoded {
            Ok(update) => self.take_reference(now, update),
            Err(e) => {
                self.core.count_rejected(Reject::Undecodable);
                self.say
                    .warn(&self.name, Say::BadReference, now, || e.to_string());
            }
        }
    }

    /// A decoded reference: a setpoint or a trajectory for the core. One far outside the data
    /// is followed and said; those faster than the loop are counted.
    fn take_reference(&mut self, now: Instant, update: RefUpdate) {
        if self
            .guard
            .references
            .too_soon(now, 0.5 * self.timing.period_s)
        {
            self.core.notes_mut().reference_over_rate += 1;
        }
        let values = match &update {
            RefUpdate::Setpoint(v) => v.as_slice(),
            RefUpdate::Trajectory(s) => s.values.as_slice(),
        };
        if let Some((j, v, lo, hi)) = self.core.outside_data(values) {
            self.say.warn(&self.name, Say::OutsideData, now, || {
                format!(
                    "reference: output {j} = {v} lies far outside the data ([{lo:.4}, {hi:.4}]): \
                     the model extrapolates there and the commands will saturate"
                )
            });
        }
        let result = match update {
            RefUpdate::Setpoint(v) => self.core.on_reference(&v).map(|_| {
                let name = &self.name;
                self.say
                    .info(name, Say::Setpoint, now, || format!("new setpoint {v:?}"));
            }),
            RefUpdate::Trajectory(s) => self.take_trajectory(s),
        };
        if let Err(e) = result {
            self.say
                .warn(&self.name, Say::BadReference, now, || e.to_string());
        }
    }

    /// A trajectory: its times moved onto the controller's clock (a start stamp of 0 is now).
    fn take_trajectory(&mut self, s: TimedSamples) -> Result<(), crate::online::InputError> {
        let now = Instant::now();
        let t0 = match s.start_ns {
            Some(ns) => self.clock.ros_to_core(now, ns),
            None => self.clock.core_time(now),
        };
        let (n, span) = (s.times_s.len(), s.times_s.last().copied().unwrap_or(0.0));
        let times = s.times_s.iter().map(|t| t0 + t).collect();
        let at = self.clock.core_time(now);
        self.core.on_trajectory(at, times, s.values, &s.angles)?;
        let starts_in = t0 - self.clock.core_time(now);
        info!(node = %self.name, points = n, span_s = span, starts_in_s = starts_in, "new trajectory");
        Ok(())
    }

    /// A fit came back from the worker: swap the model in if the gates accept it.
    pub(super) fn on_fit_done(&mut self, out: FitOutcome) {
        let (en, ec) = (out.err_new, out.err_current);
        let t = self.clock.core_time(Instant::now());
        match self.core.finish_fit(t, out) {
            Verdict::Accepted => {
                let model = self.core.model().expect("accepted").clone();
                debug!(node = %self.name, version = self.core.model_version(), err_new = ?en,
                    err_current = ?ec, cond = model.stats.condition_number, "model accepted");
                self.out
                    .send_model(&self.clock, &model, self.core.model_version());
            }
            Verdict::Rejected(why) => debug!(node = %self.name, %why, "model rejected"),
        }
    }

    /// A model service request; the answer to send back.
    pub(super) fn on_service_request(&mut self, req: ModelRequest) -> TriggerResponse {
        let t = self.clock.core_time(Instant::now());
        let save_path = self.cfg.koopman.save_path.clone();
        let resp = services::answer(&mut self.core, &save_path, t, req);
        match req {
            ModelRequest::Reset => info!(node = %self.name, "model reset: exploring again"),
            ModelRequest::Freeze(frozen) => info!(node = %self.name, frozen, "learning"),
            ModelRequest::Save => info!(node = %self.name, message = %resp.message, "save_model"),
        }
        resp
    }

    /// The reply of the plant's `reset_state` (trials-mode exploration).
    pub(super) fn on_reset_done(&mut self, ok: bool) {
        let t = self.clock.core_time(Instant::now());
        self.core.reset_done(t, ok);
    }

    /// A lifecycle transition request; whether it happened, and whether the node now stops
    /// (finalized). Deactivating leaves the plant with the safe command, once; cleaning up
    /// forgets the model and data.
    pub(super) fn on_lifecycle(&mut self, t: &lc::Transition) -> (Option<lc::Happened>, Flow) {
        let Some(h) = self.life.change(t) else {
            warn!(node = %self.name, transition = ?t, state = ?self.life.state, "lifecycle transition refused");
            return (None, Flow::Continue);
        };
        info!(node = %self.name, transition = h.label, from = ?h.from, to = ?h.to, "lifecycle");
        match (h.from, h.to) {
            (Primary::Active, Primary::Inactive) | (Primary::Active, Primary::Finalized) => {
                let _ = self.out.send_safe(&self.clock, self.core.safe_command());
                // states that arrive while inactive are not read: any writer may be the plant
                self.guard.source.reset();
            }
            (Primary::Inactive, Primary::Unconfigured) => {
                let t = self.clock.core_time(Instant::now());
                self.core.reset_model(t);
            }
            _ => {}
        }
        let flow = if h.to == Primary::Finalized {
            Flow::Stop
        } else {
            Flow::Continue
        };
        (Some(h), flow)
    }

    /// One control step at steady time `now`: command first, then the core's learning,
    /// statistics, status, diagnostics, the trace and the fit job.
    fn tick(&mut self, now: Instant) {
        let t = self.clock.core_time(now);
        self.timing.last_tick_t = Some(t);
        let period = self.timing.last_tick.map(|prev| (now - prev).as_secs_f64());
        self.timing.last_tick = Some(now);
        let u = &self.core.command_tick(t).u;
        self.out.cmd.copy_from_slice(u);
        // publish first: the command is the latency-critical part; the learning and the
        // statistics (their histograms are cold memory at 100 Hz) after it
        let published = self.out.send_command(&self.clock);
        let compute = now.elapsed().as_secs_f64();
        self.core.learn_tick();
        if let Some(p) = period {
            self.stats
                .period_jitter
                .record_s((p - self.timing.period_s).abs());
            self.stats.periodicity.record(1.0 / p);
            if p > 1.5 * self.timing.period_s {
                debug!(node = %self.name, t = self.clock.steady_s(now), period_s = p, "long period");
            }
        }
        self.stats.tick_compute.record_s(compute);
        if let Some(age) = self.core.last_report().state_age_s {
            self.stats.state_age.record_s(self.clock.state_age_s(age));
        }
        if let Err(e) = published {
            self.say.warn(&self.name, Say::Other, now, || {
                format!("command publish failed: {e}")
            });
        }
        self.log_phase_and_trace(t);
        self.periodic_outputs(now, t, compute);
        let total = now.elapsed().as_secs_f64();
        self.stats.tick_total.record_s(total);
        self.stats.execution_time.record(total * 1e6);
        self.hand_out_fit(t);
        let model = self.core.model().map(|m| (m, self.core.model_version()));
        let k = &self.cfg.koopman;
        self.autosave
            .poll(&self.name, now, k.autosave_s, &k.save_path, model);
    }

    /// Log a phase change (and when tracking began); add the trace row.
    fn log_phase_and_trace(&mut self, t: f64) {
        let report = self.core.last_report();
        let phase = report.phase;
        if self.log.last_phase != Some(phase) {
            info!(node = %self.name, ?phase, t, reason = report.message, "phase");
            if phase == Phase::Track && self.log.track_began.is_none() {
                self.log.track_began = Some(t);
            }
            self.log.last_phase = Some(phase);
        }
        let changes = self.core.changes_detected();
        if changes > self.log.changes_logged {
            // each detection once (the core keeps the first MAX_CHANGE_TIMES sample times)
            let at = self.core.change_times().last().copied();
            warn!(node = %self.name, t, at = ?at, changes, learner = ?self.cfg.koopman.learner, "plant change detected");
            self.log.changes_logged = changes;
        }
        let rollbacks = self.core.rollbacks();
        if rollbacks > self.log.rollbacks_logged {
            // rare by design (each one a model that tracked worse): every one is logged
            warn!(node = %self.name, t, rollbacks, version = self.core.model_version(), "model rolled back: the model swapped in tracked worse than the one before it (koopman.rollback_factor)");
            self.log.rollbacks_logged = rollbacks;
        }
        if self.opts.trace {
            self.log.trace.push(TraceRow {
                t,
                phase: phase as u8,
                y: report.output.clone(),
                r: report.reference_now.clone(),
                u: report.u.clone(),
            });
        }
    }

    /// Status every `status_decimation` ticks; diagnostics and progress once a second.
    fn periodic_outputs(&mut self, now: Instant, t: f64, compute_s: f64) {
        let ticks = self.core.counters.ticks;
        if ticks.is_multiple_of(self.cfg.controller.status_decimation as u64) {
            self.out
                .send_status(&self.clock, &self.core, &self.stats, compute_s);
        }
        if (now - self.timing.last_diag).as_secs_f64() >= 1.0 {
            self.timing.last_diag = now;
            self.out
                .send_diagnostics(&self.clock, &self.core, &self.stats, &self.name);
        }
        if self.opts.progress && (now - self.timing.last_progress).as_secs_f64() >= 1.0 {
            self.timing.last_progress = now;
            outputs::print_progress(&self.core, t);
        }
    }

    /// Hand a due fit job to the worker, or run it now with `fit_inline` (deterministic runs:
    /// the fit is part of this tick, the plant waits in lockstep).
    fn hand_out_fit(&mut self, t: f64) {
        let Some(job) = self.core.take_fit_job(t) else {
            return;
        };
        if self.cfg.koopman.fit_inline {
            let out = crate::online::run_fit_job(job);
            if self.core.finish_fit(t, out) == Verdict::Accepted {
                if let Some(m) = self.core.model().cloned() {
                    self.out
                        .send_model(&self.clock, &m, self.core.model_version());
                }
            }
        } else if !self.fits.send(job) {
            warn!(node = %self.name, "fit pool is gone");
        }
    }

    /// The loop has ended: leave the plant with the safe command, stop the fit worker, finish
    /// the recording; the run's summary.
    pub(super) fn finish(mut self) -> ControllerRun {
        let _ = self.out.send_safe(&self.clock, self.core.safe_command());
        let run_s = self.clock.start().elapsed().as_secs_f64();
        // in the controller's own time (ROS time with use_sim_time)
        let t_end = self.clock.core_time(Instant::now());
        let track_s = self
            .log
            .track_began
            .map(|t| (t_end - t).max(0.0))
            .unwrap_or(0.0);
        let core = &self.core;
        let mut summary = Summary::new(
            &self.stats,
            &core.counters,
            &core.tracking,
            core.explore_duration(),
            match self.cfg.controller.trigger {
                Trigger::Timer => "timer",
                Trigger::State => "state",
            },
            self.cfg.controller.rate_hz,
            run_s,
            track_s,
            core.model_version(),
        );
        summary.details.published = self.out.published.clone();
        summary.details.realtime = Some(self.realtime.clone());
        summary.true_tracking_mse = core.true_tracking.mse();
        summary.true_tracking_mse_settled = core.true_tracking.mse_settled();
        summary.changes_detected = core.changes_detected();
        summary.change_times_s = core.change_times().to_vec();
        if let Some(stats) = self.out.finish_recording() {
            match &stats.error {
                Some(e) => {
                    warn!(node = %self.name, path = %stats.path, error = %e, "recording failed")
                }
                None => {
                    info!(node = %self.name, path = %stats.path, messages = stats.messages.values().sum::<u64>(),
                    dropped = stats.dropped, bytes = stats.bytes, "recording finished")
                }
            }
            summary.details.recording = Some(stats);
        }
        info!(node = %self.name, ticks = summary.ticks, mse_settled = ?summary.tracking_mse_settled,
            true_mse_settled = ?summary.true_tracking_mse_settled, "controller stopped");
        ControllerRun {
            summary,
            trace: self.log.trace,
            track_began: self.log.track_began,
        }
    }
}

/// The steady instant a state received at `now` was sampled (`sample_ns`, system time);
/// `now` when unknown or not within the second before.
fn sampled_at(now: Instant, sample_ns: Option<i64>) -> Instant {
    sample_ns
        .map(|ns| super::super::system_time_ns() - ns)
        .filter(|age| (0..1_000_000_000).contains(age))
        .map_or(now, |age| now - std::time::Duration::from_nanos(age as u64))
}
