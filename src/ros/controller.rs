//! The controller node: [`OnlineController`] wired to DDS, a steady-clock timer and a fit
//! worker thread.
//!
//! One event loop (one `tokio::select!`) per node serves the timer, the state and reference
//! subscriptions, fit results and the reset-service reply; nothing else touches the core, so
//! no locks are needed. Fits run on a worker thread of their own; the loop only hands out a
//! job and later swaps in the verdict, so a tick never waits for a fit. A controller is a
//! value: create as many as you like on one [`Context`] (one DDS participant) and run them
//! side by side.

use super::convert;
use super::lifecycle::{self as lc, Lifecycle, Primary};
use super::msgs::{self, *};
use super::qos;
use super::summary::Summary;
use super::ticker::Ticker;
use super::RosError;
use crate::config::{Config, Trigger};
use crate::koopman::KoopmanModel;
use crate::online::{FitJob, FitOutcome, OnlineController, Phase, Verdict};
use crate::record::{ChannelId, Recorder};
use crate::stats::LoopStats;
use futures::StreamExt;
use ros2_client::{
    Client, Context, Node, NodeName, NodeOptions, Publisher, ServiceMapping, Subscription,
};
use std::future::Future;
use std::pin::Pin;
use std::time::Duration;
use std::time::Instant;
use tracing::{debug, info, warn};

/// How a controller node is named and run.
#[derive(Clone, Debug)]
pub struct ControllerOptions {
    /// Namespace, default `/knr`.
    pub namespace: String,
    /// Node name, default `controller`.
    pub node_name: String,
    /// Start in track with this model.
    pub model: Option<KoopmanModel>,
    /// Stop by itself after this long.
    pub duration: Option<Duration>,
    /// Stop by itself after tracking this long (s of the controller's time since the track
    /// phase began; `duration` still caps the whole run).
    pub track_duration: Option<f64>,
    /// Print a progress line every second to stdout.
    pub progress: bool,
    /// Keep a per-tick trace (for `knr demo`'s figure).
    pub trace: bool,
    /// Remap rules (`--ros-args -r from:=to`).
    pub remaps: Vec<super::args::Remap>,
    /// Configure and activate at start (REP-2006 managed node), default true; otherwise the
    /// node waits unconfigured for `ros2 lifecycle set`.
    pub autostart: bool,
    /// Record every topic of the node into this MCAP file (rosbag2 profile).
    pub record: Option<std::path::PathBuf>,
    /// Split the recording into several files.
    pub record_split: crate::record::writer::Split,
}

impl Default for ControllerOptions {
    fn default() -> Self {
        Self {
            namespace: "/knr".into(),
            node_name: "controller".into(),
            model: None,
            duration: None,
            track_duration: None,
            progress: false,
            trace: false,
            remaps: Vec::new(),
            autostart: true,
            record: None,
            record_split: Default::default(),
        }
    }
}

/// One row of the per-tick trace.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct TraceRow {
    /// Seconds since the node started.
    pub t: f64,
    /// Phase.
    pub phase: u8,
    /// Output y = h(x) (NaN before the first state).
    #[serde(deserialize_with = "nan_as_null")]
    pub y: Vec<f64>,
    /// Reference r(t) (NaN outside track; `null` in JSON).
    #[serde(deserialize_with = "nan_as_null")]
    pub r: Vec<f64>,
    /// Command.
    pub u: Vec<f64>,
}

fn nan_as_null<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
    let v: Vec<Option<f64>> = serde::Deserialize::deserialize(d)?;
    Ok(v.into_iter().map(|x| x.unwrap_or(f64::NAN)).collect())
}

/// What a run returns.
#[derive(Clone, Debug)]
pub struct ControllerRun {
    /// The summary of DESIGN.md section 7.
    pub summary: Summary,
    /// The trace, if asked for.
    pub trace: Vec<TraceRow>,
    /// Seconds (since start) when the track phase began.
    pub track_began: Option<f64>,
}

/// A controller node ready to run.
pub struct ControllerNode {
    node: Node,
    core: OnlineController,
    cfg: Config,
    opts: ControllerOptions,
    state_sub: Subscription<Float64MultiArray>,
    reference_sub: Subscription<Float64MultiArray>,
    command_pub: Publisher<Float64MultiArray>,
    status_pub: Publisher<ControllerStatus>,
    model_pub: Publisher<KoopmanModelMsg>,
    diagnostics_pub: Publisher<DiagnosticArray>,
    reset_client: Option<Client<ResetStateRequest, ResetStateResponse>>,
    param_srv: ParamServers,
    clock_sub: Option<Subscription<Clock>>,
    recorder: Option<Recorder>,
}

type Srv<Q, P> = ros2_client::Server<Q, P>;

/// The six `rcl_interfaces` parameter services of a node.
pub(crate) struct ParamServers {
    params: super::params::ParamServices,
    reset_model: Srv<TriggerRequest, TriggerResponse>,
    save_model: Srv<TriggerRequest, TriggerResponse>,
    freeze: Srv<SetBoolRequest, TriggerResponse>,
    lc_change: Srv<lc::ChangeStateRequest, lc::ChangeStateResponse>,
    lc_get: Srv<lc::EmptyRequest, lc::GetStateResponse>,
    lc_states: Srv<lc::EmptyRequest, lc::GetAvailableStatesResponse>,
    lc_transitions: Srv<lc::EmptyRequest, lc::GetAvailableTransitionsResponse>,
    lc_graph: Srv<lc::EmptyRequest, lc::GetAvailableTransitionsResponse>,
    lc_events: Publisher<lc::TransitionEvent>,
}

impl ParamServers {
    pub(crate) fn new(
        ctx: &Context,
        node: &mut Node,
        names: &super::args::Names,
        mapping: ServiceMapping,
    ) -> Result<Self, RosError> {
        let q = qos::service;
        Ok(ParamServers {
            params: super::params::ParamServices::new(ctx, node, names, mapping)?,
            reset_model: node.create_server(
                mapping,
                &names.name("~/reset_model")?,
                &msgs::types::trigger(),
                q(),
                q(),
            )?,
            save_model: node.create_server(
                mapping,
                &names.name("~/save_model")?,
                &msgs::types::trigger(),
                q(),
                q(),
            )?,
            freeze: node.create_server(
                mapping,
                &names.name("~/freeze_learning")?,
                &msgs::types::set_bool(),
                q(),
                q(),
            )?,
            lc_change: node.create_server(
                mapping,
                &names.name("~/change_state")?,
                &lc::types::srv("ChangeState"),
                q(),
                q(),
            )?,
            lc_get: node.create_server(
                mapping,
                &names.name("~/get_state")?,
                &lc::types::srv("GetState"),
                q(),
                q(),
            )?,
            lc_states: node.create_server(
                mapping,
                &names.name("~/get_available_states")?,
                &lc::types::srv("GetAvailableStates"),
                q(),
                q(),
            )?,
            lc_transitions: node.create_server(
                mapping,
                &names.name("~/get_available_transitions")?,
                &lc::types::srv("GetAvailableTransitions"),
                q(),
                q(),
            )?,
            lc_graph: node.create_server(
                mapping,
                &names.name("~/get_transition_graph")?,
                &lc::types::srv("GetAvailableTransitions"),
                q(),
                q(),
            )?,
            lc_events: {
                let eq = qos::diagnostics_publisher(&Default::default());
                let t = node.create_topic(
                    &names.name("~/transition_event")?,
                    lc::types::transition_event(),
                    &eq,
                )?;
                node.create_publisher(&t, Some(eq))?
            },
        })
    }
}

pub(crate) fn mapping(m: crate::config::ServiceMapping) -> ServiceMapping {
    match m {
        crate::config::ServiceMapping::Enhanced => ServiceMapping::Enhanced,
        crate::config::ServiceMapping::Cyclone => ServiceMapping::Cyclone,
        crate::config::ServiceMapping::Basic => ServiceMapping::Basic,
    }
}

impl ControllerNode {
    /// Create the node and its endpoints on `ctx`.
    pub fn new(ctx: &Context, cfg: &Config, opts: ControllerOptions) -> Result<Self, RosError> {
        let core = OnlineController::new(cfg, opts.model.clone())?;
        let names = super::args::RosArgs {
            remaps: opts.remaps.clone(),
            ..Default::default()
        }
        .names(&opts.namespace, &opts.node_name);
        let mut node = ctx.new_node(
            NodeName::new(&opts.namespace, &opts.node_name)?,
            NodeOptions::new()
                .enable_rosout(true)
                .start_parameter_services(false),
        )?;
        super::rosout::register(node.logging_handle(), &node.fully_qualified_name());
        let param_srv = ParamServers::new(
            ctx,
            &mut node,
            &names,
            mapping(cfg.controller.service_mapping),
        )?;
        let q = &cfg.qos;
        let arr = msgs::types::float64_multi_array();
        let state_qos = qos::state_subscription(&q.state);
        let t = node.create_topic(&names.name("state")?, arr.clone(), &state_qos)?;
        let state_sub = node.create_subscription(&t, Some(state_qos))?;
        let ref_qos = qos::reference_subscription(&q.reference);
        let t = node.create_topic(&names.name("reference")?, arr.clone(), &ref_qos)?;
        let reference_sub = node.create_subscription(&t, Some(ref_qos))?;
        let cmd_qos = qos::command_publisher(&q.command);
        let t = node.create_topic(&names.name("command")?, arr, &cmd_qos)?;
        let command_pub = node.create_publisher(&t, Some(cmd_qos.clone()))?;
        let sq = qos::status_publisher(&q.status);
        let t = node.create_topic(
            &names.name("status")?,
            msgs::types::controller_status(),
            &sq,
        )?;
        let status_pub = node.create_publisher(&t, Some(sq.clone()))?;
        let mq = qos::model_publisher(&q.model);
        let t = node.create_topic(&names.name("model")?, msgs::types::koopman_model(), &mq)?;
        let model_pub = node.create_publisher(&t, Some(mq.clone()))?;
        let dq = qos::diagnostics_publisher(&q.diagnostics);
        let t = node.create_topic(
            &names.name("/diagnostics")?,
            msgs::types::diagnostic_array(),
            &dq,
        )?;
        let diagnostics_pub = node.create_publisher(&t, Some(dq.clone()))?;
        let recorder = match &opts.record {
            Some(path) => {
                use crate::record::{ChannelSpec, MsgType};
                let spec = |rel: &str, msg, q: &ros2_client::QosProfile| ChannelSpec {
                    topic: names.resolve(rel),
                    msg,
                    qos: qos::describe(q),
                };
                let none = crate::config::QosOverride::default();
                // in the order of the REC_* ids; state and reference as their usual
                // publishers offer them (knr plant, `ros2 topic pub`)
                let channels = vec![
                    spec(
                        "state",
                        MsgType::Float64MultiArray,
                        &qos::state_publisher(&none),
                    ),
                    spec("reference", MsgType::Float64MultiArray, &ref_qos_offered()),
                    spec("command", MsgType::Float64MultiArray, &cmd_qos),
                    spec("status", MsgType::ControllerStatus, &sq),
                    spec("model", MsgType::KoopmanModel, &mq),
                    spec("/diagnostics", MsgType::DiagnosticArray, &dq),
                ];
                Some(super::start_recording(
                    path,
                    cfg,
                    &node.fully_qualified_name(),
                    channels,
                    opts.record_split,
                )?)
            }
            None => None,
        };
        let clock_sub = if cfg.use_sim_time {
            // ROS 2 publishes rosgraph_msgs/msg/Clock; ros2-client's own sim time subscribes
            // builtin_interfaces/Time, which DDS would not match (DESIGN.md section 9)
            let cq = ros2_client::QosProfile::subscription_default();
            let t = node.create_topic(&names.name("/clock")?, msgs::types::clock(), &cq)?;
            Some(node.create_subscription(&t, Some(cq))?)
        } else {
            None
        };
        // also with a starting model: `~/reset_model` and a lifecycle cleanup explore again
        let reset_client = if cfg.koopman.explore_mode == crate::config::ExploreMode::Trials {
            Some(node.create_client(
                mapping(cfg.controller.service_mapping),
                &names.name(&cfg.controller.reset_service)?,
                &msgs::types::reset_state(),
                qos::service(),
                qos::service(),
            )?)
        } else {
            None
        };
        Ok(Self {
            node,
            core,
            cfg: cfg.clone(),
            opts,
            state_sub,
            reference_sub,
            command_pub,
            status_pub,
            model_pub,
            diagnostics_pub,
            reset_client,
            param_srv,
            clock_sub,
            recorder,
        })
    }

    /// Fully qualified node name.
    pub fn name(&self) -> String {
        self.node.fully_qualified_name()
    }

    /// Run until `stop` resolves or the duration is over; returns the summary.
    pub async fn run(self, stop: impl Future<Output = ()>) -> ControllerRun {
        let ControllerNode {
            node,
            core,
            cfg,
            opts,
            state_sub,
            reference_sub,
            command_pub,
            status_pub,
            model_pub,
            diagnostics_pub,
            reset_client,
            param_srv,
            clock_sub,
            recorder,
        } = self;
        let mut params = super::params::Params::new(&cfg);
        // on ROS time the clock is 0 until the first /clock, as rclcpp's
        param_srv.params.announce(
            &params,
            if cfg.use_sim_time {
                0
            } else {
                super::system_time_ns()
            },
        );
        let name = node.fully_qualified_name();
        let period_s = cfg.controller.dt();
        let period = Duration::from_secs_f64(period_s);
        let start = Instant::now();
        let rt = cfg.controller.rt_priority;
        let mut ticker = Ticker::start(start, period, rt);
        if rt > 0 {
            // the event loop runs the ticks: same policy as the ticker
            match super::ticker::set_realtime(rt) {
                Ok(()) => info!(node = %name, priority = rt, "SCHED_FIFO"),
                Err(e) => {
                    warn!(node = %name, error = %e, "SCHED_FIFO refused; running with the normal policy")
                }
            }
        }
        let end = opts.duration.map(|d| start + d);

        // fit worker: jobs in, outcomes out; it ends when the job sender is dropped
        let (job_tx, job_rx) = std::sync::mpsc::channel::<FitJob>();
        let (out_tx, mut out_rx) = tokio::sync::mpsc::unbounded_channel::<FitOutcome>();
        let worker = std::thread::Builder::new()
            .name("knr-fit".into())
            .spawn(move || {
                super::ticker::set_background();
                while let Ok(job) = job_rx.recv() {
                    if out_tx.send(crate::online::run_fit_job(job)).is_err() {
                        break;
                    }
                }
            })
            .expect("spawn the fit thread");

        let mut lp = Loop {
            core,
            cfg: cfg.clone(),
            opts: opts.clone(),
            start,
            period_s,
            stats: LoopStats::default(),
            command_pub,
            status_pub,
            diagnostics_pub,
            model_pub,
            name: name.clone(),
            last_tick: None,
            last_deadline: None,
            last_diag: start,
            last_progress: start,
            state_source_ns: None,
            latency_s: 0.0,
            cmd: Float64MultiArray::default(),
            status: ControllerStatus::default(),
            trace: Vec::new(),
            last_phase: None,
            track_began: None,
            warn_budget: WarnBudget::default(),
            active: false,
            sim_now: None,
            last_tick_t: None,
            pending_state: None,
            last_state_clock: None,
            last_state_x: None,
            rec: recorder,
            published: super::summary::Published::default(),
        };
        if opts.trace {
            let rows = opts
                .duration
                .map(|d| (d.as_secs_f64() / period_s) as usize + 16)
                .unwrap_or(0)
                .min(10_000_000);
            lp.trace.reserve(rows);
        }
        lp.cmd.data = vec![0.0; cfg.plant.m()];
        if let Some(m) = lp.core.model().cloned() {
            lp.send_model(&m);
        }
        info!(node = %name, trigger = ?cfg.controller.trigger, rate_hz = cfg.controller.rate_hz, "controller running");

        let clock = futures::stream::iter(clock_sub.iter()).flat_map(|s| s.async_stream());
        futures::pin_mut!(clock);
        let sim_end = if cfg.use_sim_time {
            info!(node = %name, "use_sim_time: waiting for /clock");
            opts.duration.map(|d| d.as_secs_f64())
        } else {
            None
        };
        let mut sim_deadline: Option<f64> = None;
        let states = state_sub.async_stream();
        let refs = reference_sub.async_stream();
        let s_reset = param_srv.reset_model.receive_request_stream();
        let s_save = param_srv.save_model.receive_request_stream();
        let s_freeze = param_srv.freeze.receive_request_stream();
        let l_change = param_srv.lc_change.receive_request_stream();
        let l_get = param_srv.lc_get.receive_request_stream();
        let l_states = param_srv.lc_states.receive_request_stream();
        let l_transitions = param_srv.lc_transitions.receive_request_stream();
        let l_graph = param_srv.lc_graph.receive_request_stream();
        let mut life = Lifecycle::new();
        if opts.autostart {
            for t in ["configure", "activate"] {
                if let Some(h) = life.change(&lc::Transition {
                    id: 0,
                    label: t.into(),
                }) {
                    let _ = param_srv
                        .lc_events
                        .publish(h.event(super::system_time_ns() as u64));
                }
            }
        }
        lp.active = life.state == Primary::Active;
        info!(node = %name, state = ?life.state, "lifecycle");
        futures::pin_mut!(
            l_change,
            l_get,
            l_states,
            l_transitions,
            l_graph,
            s_reset,
            s_save,
            s_freeze,
            states,
            refs,
            stop,
        );
        type ResetFut<'a> = Pin<
            Box<
                dyn Future<
                        Output = Result<
                            ResetStateResponse,
                            ros2_client::service::CallServiceError<()>,
                        >,
                    > + 'a,
            >,
        >;
        let mut reset_call: Option<(ResetFut<'_>, Instant)> = None;
        let end_sleep = tokio::time::sleep_until(tokio::time::Instant::from_std(
            end.unwrap_or(start + Duration::from_secs(u32::MAX as u64)),
        ));
        futures::pin_mut!(end_sleep);

        loop {
            if lp.tracked_enough() {
                info!(node = %name, track_s = lp.opts.track_duration, "tracked for --track-duration: stopping");
                break;
            }
            tokio::select! {
                biased;
                _ = &mut stop => { info!(node = %name, "stop requested"); break; }
                _ = &mut end_sleep, if end.is_some() && !cfg.use_sim_time => { break; }
                Some(r) = clock.next() => {
                    if let Ok((c, _)) = r {
                        let t = c.clock.sec as f64 + c.clock.nanosec as f64 * 1e-9;
                        if lp.sim_now.is_none() {
                            info!(node = %name, t, "first /clock");
                        }
                        lp.sim_now = Some(t);
                        if sim_end.is_some_and(|e| t >= e) {
                            break;
                        }
                        if lp.active {
                            lp.process_sim_state(&job_tx);
                        }
                        if cfg.controller.trigger == Trigger::Timer && lp.active {
                            // ticks at the deadlines of ROS time
                            let d = sim_deadline.get_or_insert(t);
                            if t + 1e-9 >= *d {
                                while *d <= t + 1e-9 {
                                    *d += period_s;
                                }
                                lp.tick(Instant::now(), &job_tx);
                            }
                        }
                    }
                }
                Some(deadline) = ticker.tick() => {
                    // parameter requests, answered between ticks; runtime ones apply now
                    if let Some(new_cfg) = param_srv.params.poll(&mut params, lp.stamp_ns()) {
                        match lp.core.update_settings(&new_cfg) {
                            Ok(()) => {
                                info!(node = %name, "parameters set");
                                lp.cfg = new_cfg;
                            }
                            Err(e) => warn!(node = %name, error = %e, "parameter change not applied"),
                        }
                    }
                    lp.stats.missed_ticks = ticker.missed();
                    lp.last_deadline = Some(deadline);
                    let now = Instant::now();
                    let due = match cfg.controller.trigger {
                        Trigger::Timer => true,
                        // watchdog: tick only if states stopped driving the loop
                        Trigger::State => lp
                            .last_tick
                            .is_none_or(|t| (now - t).as_secs_f64() > 1.5 * period_s),
                    };
                    if due && lp.active && !cfg.use_sim_time {
                        lp.tick(now, &job_tx);
                    }
                }
                Some(r) = states.next() => {
                    let now = Instant::now();
                    match r {
                        Ok(_) if !lp.active => {}
                        Ok((msg, _)) if cfg.use_sim_time => {
                            // on ROS time a state is stamped with the /clock of its step: keep
                            // it until that clock is here (the two topics may arrive in either
                            // order); a repeat of the state already taken is dropped
                            let repeat = lp.sim_now.is_some() && lp.sim_now == lp.last_state_clock
                                && lp.last_state_x.as_deref() == Some(msg.data.as_slice());
                            if !repeat {
                                lp.pending_state = Some(msg.data);
                                lp.process_sim_state(&job_tx);
                            } else if lp.last_tick_t.is_some() {
                                // the plant says its state again: our command was lost (e.g.
                                // sent before its reader matched); send the same one again
                                let _ = lp.send_command();
                            }
                        }
                        Ok((msg, info)) => {
                            // transport latency from the writer's source timestamp (same host
                            // clock): the sample time is the receive time minus it, and the
                            // command is assumed to take as long back
                            let source_ns = info.source_timestamp().map(|ts| ts.to_nanos());
                            lp.record_received(REC_STATE, source_ns, &msg);
                            let latency = source_ns
                                .map(|ns| (super::system_time_ns() - ns) as f64 * 1e-9)
                                .filter(|l| (0.0..0.05).contains(l));
                            if let Some(l) = latency {
                                lp.latency_s = 0.95 * lp.latency_s + 0.05 * l;
                                lp.core.set_actuation_latency(lp.latency_s);
                            }
                            let t = match lp.sim_now {
                                Some(ts) => ts,
                                None => lp.secs(now) - latency.map(|_| lp.latency_s).unwrap_or(0.0),
                            };
                            match lp.core.on_state(t, &msg.data) {
                                Ok(()) => {
                                    lp.state_source_ns = source_ns;
                                    if cfg.controller.trigger == Trigger::State
                                        && (lp.sim_now.is_some() || !cfg.use_sim_time)
                                        && match lp.sim_now {
                                            // rate bound in the controller's own time
                                            Some(ts) => lp.last_tick_t.is_none_or(|t0| ts - t0 >= 0.5 * period_s),
                                            None => lp.last_tick.is_none_or(|t| (now - t).as_secs_f64() >= 0.5 * period_s),
                                        }
                                    {
                                        lp.tick(now, &job_tx);
                                    }
                                }
                                Err(e) => lp.warn_budget.warn(&name, &e.to_string()),
                            }
                        }
                        Err(e) => {
                            lp.core.count_rejected();
                            lp.warn_budget.warn(&name, &format!("state: undecodable message: {e}"));
                        }
                    }
                }
                Some(r) = refs.next() => {
                    match r {
                        Ok((msg, info)) => {
                            lp.record_received(REC_REFERENCE, info.source_timestamp().map(|ts| ts.to_nanos()), &msg);
                            if cfg.controller.reference.is_some() {
                                lp.warn_budget.warn(&name, "reference topic ignored: the config sets controller.reference");
                            } else if let Err(e) = lp.core.on_reference(&msg.data) {
                                lp.warn_budget.warn(&name, &e.to_string());
                            } else {
                                info!(node = %name, reference = ?msg.data, "new setpoint");
                            }
                        }
                        Err(e) => {
                            lp.core.count_rejected();
                            lp.warn_budget.warn(&name, &format!("reference: undecodable message: {e}"));
                        }
                    }
                }
                Some(out) = out_rx.recv() => {
                    let now = Instant::now();
                    let (en, ec) = (out.err_new, out.err_current);
                    match lp.core.finish_fit(lp.core_time(now), out) {
                        Verdict::Accepted => {
                            let model = lp.core.model().expect("accepted").clone();
                            debug!(node = %name, version = lp.core.model_version(), err_new = ?en, err_current = ?ec,
                                cond = model.stats.condition_number, "model accepted");
                            lp.send_model(&model);
                        }
                        Verdict::Rejected(why) => debug!(node = %name, %why, "model rejected"),
                    }
                }
                Some(Ok((id, req))) = l_change.next() => {
                    let happened = life.change(&req.transition);
                    let ok = happened.is_some();
                    let mut finalize = false;
                    if let Some(h) = &happened {
                        info!(node = %name, transition = h.label, from = ?h.from, to = ?h.to, "lifecycle");
                        match (h.from, h.to) {
                            (Primary::Active, Primary::Inactive) | (Primary::Active, Primary::Finalized) => {
                                // the plant is left with the safe command, once
                                lp.publish_safe();
                            }
                            (Primary::Inactive, Primary::Unconfigured) => lp.core.reset_model(lp.core_time(Instant::now())),
                            _ => {}
                        }
                        lp.active = h.to == Primary::Active;
                        finalize = h.to == Primary::Finalized;
                        let _ = param_srv.lc_events.publish(h.event(super::system_time_ns() as u64));
                    } else {
                        warn!(node = %name, transition = ?req.transition, state = ?life.state, "lifecycle transition refused");
                    }
                    let _ = param_srv.lc_change.async_send_response(id, lc::ChangeStateResponse { success: ok }).await;
                    if finalize {
                        info!(node = %name, "finalized: stopping");
                        break;
                    }
                }
                Some(Ok((id, _))) = l_get.next() => {
                    let resp = lc::GetStateResponse { current_state: life.state.state() };
                    let _ = param_srv.lc_get.async_send_response(id, resp).await;
                }
                Some(Ok((id, _))) = l_states.next() => {
                    let resp = lc::GetAvailableStatesResponse { available_states: Lifecycle::all_states() };
                    let _ = param_srv.lc_states.async_send_response(id, resp).await;
                }
                Some(Ok((id, _))) = l_transitions.next() => {
                    let resp = lc::GetAvailableTransitionsResponse { available_transitions: life.available() };
                    let _ = param_srv.lc_transitions.async_send_response(id, resp).await;
                }
                Some(Ok((id, _))) = l_graph.next() => {
                    let all = [Primary::Unconfigured, Primary::Inactive, Primary::Active]
                        .iter()
                        .flat_map(|p| Lifecycle { state: *p }.available())
                        .collect();
                    let resp = lc::GetAvailableTransitionsResponse { available_transitions: all };
                    let _ = param_srv.lc_graph.async_send_response(id, resp).await;
                }
                Some(Ok((id, _))) = s_reset.next() => {
                    lp.core.reset_model(lp.core_time(Instant::now()));
                    info!(node = %name, "model reset: exploring again");
                    let resp = TriggerResponse { success: true, message: "model and data dropped; exploring".into() };
                    let _ = param_srv.reset_model.async_send_response(id, resp).await;
                }
                Some(Ok((id, req))) = s_freeze.next() => {
                    lp.core.freeze_learning(req.data);
                    info!(node = %name, frozen = req.data, "learning");
                    let resp = TriggerResponse {
                        success: true,
                        message: if req.data { "learning frozen: the model in use stays".into() } else { "learning resumed".into() },
                    };
                    let _ = param_srv.freeze.async_send_response(id, resp).await;
                }
                Some(Ok((id, _))) = s_save.next() => {
                    let path = lp.cfg.koopman.save_path.clone();
                    let resp = match lp.core.model().map(|m| m.to_yaml()) {
                        None => TriggerResponse { success: false, message: "no model yet".into() },
                        Some(Err(e)) => TriggerResponse { success: false, message: e.to_string() },
                        Some(Ok(text)) => match std::fs::write(&path, text) {
                            Ok(()) => TriggerResponse { success: true, message: format!("model v{} saved to {path}", lp.core.model_version()) },
                            Err(e) => TriggerResponse { success: false, message: format!("{path}: {e}") },
                        },
                    };
                    info!(node = %name, message = %resp.message, "save_model");
                    let _ = param_srv.save_model.async_send_response(id, resp).await;
                }
                res = async { reset_call.as_mut().expect("guarded").0.as_mut().await }, if reset_call.is_some() => {
                    reset_call = None;
                    let now = Instant::now();
                    let ok = match res {
                        Ok(r) if r.success => true,
                        Ok(r) => { warn!(node = %name, message = %r.message, "reset_state refused"); false }
                        Err(e) => { warn!(node = %name, error = ?e, "reset_state call failed"); false }
                    };
                    lp.core.reset_done(lp.core_time(now), ok);
                }
            }
            // start a reset call if the core asks for one
            if let Some(client) = reset_client.as_ref() {
                if let Some((_, since)) = &reset_call {
                    if since.elapsed() > Duration::from_secs(2) {
                        // the core re-asks after its own timeout
                        reset_call = None;
                    }
                }
                if reset_call.is_none() {
                    if let Some(x0) = lp.core.take_reset_request() {
                        let fut: ResetFut<'_> =
                            Box::pin(client.async_call_service(ResetStateRequest { state: x0 }));
                        reset_call = Some((fut, Instant::now()));
                    }
                }
            }
        }

        // leave the plant with the safe command
        let m = cfg.plant.m();
        let safe: Vec<f64> = (0..m)
            .map(|j| 0.0f64.clamp(cfg.controller.u_min[j], cfg.controller.u_max[j]))
            .collect();
        lp.cmd.data.copy_from_slice(&safe);
        let _ = lp.send_command();
        drop(job_tx);
        let _ = worker.join();
        let run_s = start.elapsed().as_secs_f64();
        // in the controller's own time (ROS time with use_sim_time)
        let t_end = lp.core_time(Instant::now());
        let track_s = lp.track_began.map(|t| (t_end - t).max(0.0)).unwrap_or(0.0);
        let mut summary = Summary::new(
            &lp.stats,
            &lp.core.counters,
            &lp.core.tracking,
            lp.core.explore_duration(),
            match cfg.controller.trigger {
                Trigger::Timer => "timer",
                Trigger::State => "state",
            },
            cfg.controller.rate_hz,
            run_s,
            track_s,
            lp.core.model_version(),
        );
        summary.details.published = lp.published.clone();
        if let Some(r) = lp.rec.take() {
            let stats = r.finish();
            match &stats.error {
                Some(e) => warn!(node = %name, path = %stats.path, error = %e, "recording failed"),
                None => {
                    info!(node = %name, path = %stats.path, messages = stats.messages.values().sum::<u64>(),
                    dropped = stats.dropped, bytes = stats.bytes, "recording finished")
                }
            }
            summary.details.recording = Some(stats);
        }
        info!(node = %name, ticks = summary.ticks, mse_settled = ?summary.tracking_mse_settled, "controller stopped");
        drop(node);
        ControllerRun {
            summary,
            trace: lp.trace,
            track_began: lp.track_began,
        }
    }
}

/// Channel ids of a controller's recording (the order of the channel list in `new`).
const REC_STATE: ChannelId = ChannelId(0);
const REC_REFERENCE: ChannelId = ChannelId(1);
const REC_COMMAND: ChannelId = ChannelId(2);
const REC_STATUS: ChannelId = ChannelId(3);
const REC_MODEL: ChannelId = ChannelId(4);
const REC_DIAGNOSTICS: ChannelId = ChannelId(5);

/// The QoS `ros2 topic pub` offers on `reference` (Jazzy: reliable, volatile, depth 10).
fn ref_qos_offered() -> ros2_client::QosProfile {
    qos::reference_subscription(&Default::default())
}

fn stamp_ns(t: &super::msgs::Time) -> u64 {
    (t.sec.max(0) as u64) * 1_000_000_000 + t.nanosec as u64
}

/// The publish time of a recorded message.
enum Sent {
    /// Sent by us now.
    Now,
    /// Received; the writer's DDS source timestamp (ns) where known.
    Source(Option<i64>),
    /// Sent by us with this header stamp.
    Stamp(super::msgs::Time),
}

/// Record `msg` if recording. Log time: ROS time (`/clock` with `use_sim_time`, as rosbag2's
/// `--use-sim-time`), else the system clock; on ROS time the publish time is the log time.
/// Reads no clock when not recording.
fn record<T: serde::Serialize>(
    rec: &mut Option<Recorder>,
    sim_now: Option<f64>,
    use_sim_time: bool,
    ch: ChannelId,
    sent: Sent,
    msg: &T,
) {
    let Some(rec) = rec.as_mut() else { return };
    let now = match sim_now {
        Some(t) if use_sim_time => (t * 1e9).round().max(0.0) as u64,
        _ => super::system_time_ns().max(0) as u64,
    };
    let publish = match sent {
        _ if use_sim_time => now,
        Sent::Source(Some(ns)) => ns.max(0) as u64,
        Sent::Stamp(t) => stamp_ns(&t),
        Sent::Now | Sent::Source(None) => now,
    };
    rec.record(ch, now, publish, msg);
}

/// Rate-limits repeated warnings: the first 10, then one per 100.
#[derive(Default)]
struct WarnBudget {
    count: u64,
}

impl WarnBudget {
    fn warn(&mut self, node: &str, what: &str) {
        self.count += 1;
        if self.count <= 10 || self.count % 100 == 0 {
            warn!(node = %node, count = self.count, "{what}");
        }
    }
}

struct Loop {
    core: OnlineController,
    cfg: Config,
    opts: ControllerOptions,
    start: Instant,
    period_s: f64,
    stats: LoopStats,
    command_pub: Publisher<Float64MultiArray>,
    status_pub: Publisher<ControllerStatus>,
    diagnostics_pub: Publisher<DiagnosticArray>,
    model_pub: Publisher<KoopmanModelMsg>,
    name: String,
    last_tick: Option<Instant>,
    last_deadline: Option<Instant>,
    last_diag: Instant,
    last_progress: Instant,
    state_source_ns: Option<i64>,
    latency_s: f64,
    cmd: Float64MultiArray,
    status: ControllerStatus,
    trace: Vec<TraceRow>,
    last_phase: Option<Phase>,
    track_began: Option<f64>,
    warn_budget: WarnBudget,
    active: bool,
    /// `/clock` time (s) with `use_sim_time`.
    sim_now: Option<f64>,
    /// Controller time of the last tick.
    last_tick_t: Option<f64>,
    /// Simulated time: the newest state, waiting for its clock.
    pending_state: Option<Vec<f64>>,
    /// Simulated time: the clock time of the last state taken.
    last_state_clock: Option<f64>,
    /// Simulated time: the last state taken.
    last_state_x: Option<Vec<f64>>,
    /// `--record`.
    rec: Option<Recorder>,
    /// Messages published per topic.
    published: super::summary::Published,
}

impl Loop {
    /// Simulated time: take the pending state once the clock has moved past the last one.
    fn process_sim_state(&mut self, jobs: &std::sync::mpsc::Sender<FitJob>) {
        let Some(ts) = self.sim_now else { return };
        if self.last_state_clock.is_some_and(|t0| ts <= t0) {
            return;
        }
        let Some(x) = self.pending_state.take() else {
            return;
        };
        self.last_state_clock = Some(ts);
        // recorded when taken, at the clock of its step
        let msg = Float64MultiArray {
            layout: Default::default(),
            data: x,
        };
        self.record_received(REC_STATE, None, &msg);
        let x = msg.data;
        let result = self.core.on_state(ts, &x);
        self.last_state_x = Some(x);
        match result {
            Ok(()) => {
                if self.cfg.controller.trigger == Trigger::State {
                    self.tick(Instant::now(), jobs);
                }
            }
            Err(e) => self.warn_budget.warn(&self.name, &e.to_string()),
        }
    }

    fn publish_safe(&mut self) {
        let c = &self.cfg.controller;
        for j in 0..self.cmd.data.len() {
            self.cmd.data[j] = 0.0f64.clamp(c.u_min[j], c.u_max[j]);
        }
        let _ = self.send_command();
    }

    /// Publish `self.cmd` (and record it).
    fn send_command(&mut self) -> Result<(), String> {
        let r = self.command_pub.publish(self.cmd.clone());
        let ok = r.is_ok();
        if ok {
            self.published.command += 1;
        }
        record(
            &mut self.rec,
            self.sim_now,
            self.cfg.use_sim_time,
            REC_COMMAND,
            Sent::Now,
            &self.cmd,
        );
        r.map_err(|e| format!("{e:?}"))
    }

    /// Publish a model (latched) and record it.
    fn send_model(&mut self, model: &KoopmanModel) {
        let msg = convert::model_msg(model, self.core.model_version(), self.stamp());
        let sent = Sent::Stamp(msg.header.stamp);
        record(
            &mut self.rec,
            self.sim_now,
            self.cfg.use_sim_time,
            REC_MODEL,
            sent,
            &msg,
        );
        match self.model_pub.publish(msg) {
            Ok(()) => self.published.model += 1,
            Err(e) => warn!(error = ?e, "model publish failed"),
        }
    }

    /// Record a received message (log time now; publish time the writer's source timestamp).
    fn record_received<T: serde::Serialize>(
        &mut self,
        ch: ChannelId,
        source_ns: Option<i64>,
        msg: &T,
    ) {
        let sent = Sent::Source(source_ns);
        record(
            &mut self.rec,
            self.sim_now,
            self.cfg.use_sim_time,
            ch,
            sent,
            msg,
        );
    }

    fn secs(&self, t: Instant) -> f64 {
        (t - self.start).as_secs_f64()
    }

    /// The stamp of a message we publish, in ns: ROS time, i.e. the last `/clock` with
    /// `use_sim_time` (0 before the first, as rclcpp's clock), else the system clock.
    fn stamp_ns(&self) -> i64 {
        match self.sim_now {
            Some(t) if self.cfg.use_sim_time => (t * 1e9).round() as i64,
            _ if self.cfg.use_sim_time => 0,
            _ => super::system_time_ns(),
        }
    }

    /// [`Self::stamp_ns`] as a header stamp.
    fn stamp(&self) -> super::msgs::Time {
        convert::stamp(self.stamp_ns())
    }

    /// Whether the last tick was at least `--track-duration` after the track phase began.
    fn tracked_enough(&self) -> bool {
        match (self.opts.track_duration, self.track_began, self.last_tick_t) {
            (Some(d), Some(t0), Some(t)) => t - t0 >= d - 1e-9,
            _ => false,
        }
    }

    /// The controller's time: `/clock` seconds with `use_sim_time`, else steady seconds.
    fn core_time(&self, t: Instant) -> f64 {
        self.sim_now.unwrap_or_else(|| self.secs(t))
    }

    fn tick(&mut self, now: Instant, jobs: &std::sync::mpsc::Sender<FitJob>) {
        let t = self.core_time(now);
        self.last_tick_t = Some(t);
        if let Some(prev) = self.last_tick {
            let p = (now - prev).as_secs_f64();
            self.stats.period_jitter.record_s((p - self.period_s).abs());
            if p > 2.0 * self.period_s {
                debug!(node = %self.name, t = self.secs(now), period_s = p, "long period");
            }
        }
        self.last_tick = Some(now);
        let u = &self.core.tick(t).u;
        self.cmd.data.copy_from_slice(u);
        // publish first: the command is the latency-critical part
        let published = self.send_command();
        let report = self.core.last_report();
        let compute = now.elapsed().as_secs_f64();
        self.stats.tick_compute.record_s(compute);
        if let Some(age) = report.state_age_s {
            // prefer the writer's source timestamp (same host clock) over our receive time
            let age = match self.state_source_ns {
                Some(ns) => {
                    let now_ns = super::system_time_ns();
                    ((now_ns - ns) as f64 * 1e-9).max(0.0)
                }
                None => age,
            };
            self.stats.state_age.record_s(age);
        }
        if let Err(e) = published {
            self.warn_budget
                .warn(&self.name, &format!("command publish failed: {e}"));
        }
        let phase = report.phase;
        if self.last_phase != Some(phase) {
            info!(node = %self.name, ?phase, t, reason = report.message, "phase");
            if phase == Phase::Track && self.track_began.is_none() {
                self.track_began = Some(t);
            }
            self.last_phase = Some(phase);
        }
        if self.opts.trace {
            self.trace.push(TraceRow {
                t,
                phase: phase as u8,
                y: report.output.clone(),
                r: report.reference_now.clone(),
                u: report.u.clone(),
            });
        }
        let ticks = self.core.counters.ticks;
        if ticks % self.cfg.controller.status_decimation as u64 == 0 {
            self.publish_status(compute);
        }
        if (now - self.last_diag).as_secs_f64() >= 1.0 {
            self.last_diag = now;
            self.publish_diagnostics();
        }
        if self.opts.progress && (now - self.last_progress).as_secs_f64() >= 1.0 {
            self.last_progress = now;
            self.print_progress(t);
        }
        self.stats.tick_total.record_s(now.elapsed().as_secs_f64());
        if let Some(job) = self.core.take_fit_job(t) {
            if self.cfg.koopman.fit_inline {
                // deterministic runs: the fit is part of this tick (the plant waits in lockstep)
                let out = crate::online::run_fit_job(job);
                if self.core.finish_fit(t, out) == Verdict::Accepted {
                    if let Some(m) = self.core.model().cloned() {
                        self.send_model(&m);
                    }
                }
            } else if jobs.send(job).is_err() {
                warn!(node = %self.name, "fit worker is gone");
            }
        }
    }

    fn publish_status(&mut self, compute_s: f64) {
        let r = self.last_report_fields();
        let stamp = self.stamp();
        let core = &self.core;
        let s = &mut self.status;
        s.header.stamp = stamp;
        s.phase = core.phase() as u8;
        s.step_status = 0;
        s.t_track = 0.0;
        s.state.clear();
        s.state.extend_from_slice(core.state());
        let last = core.last_report();
        s.output.clear();
        s.output.extend_from_slice(&last.output);
        s.setpoint.clear();
        s.setpoint.extend_from_slice(&last.reference_now);
        s.command.clear();
        s.command.extend_from_slice(core.command());
        s.ticks = core.counters.ticks;
        s.missed_ticks = self.stats.missed_ticks;
        s.rejected_messages = core.counters.rejected_messages;
        s.state_timeouts = core.counters.state_timeouts;
        s.model_version = core.model_version();
        if let Some(m) = core.model() {
            s.model_condition_number = m.stats.condition_number;
            s.model_spectral_radius = m.stats.spectral_radius;
        }
        s.tick_compute_us = compute_s * 1e6;
        s.step_status = r.0;
        s.t_track = r.1;
        s.state_age_s = r.2;
        s.reference.clear();
        s.reference.extend_from_slice(&r.3);
        s.prediction.clear();
        s.prediction.extend_from_slice(&r.4);
        s.message.clear();
        s.message.push_str(r.5);
        let sent = Sent::Stamp(self.status.header.stamp);
        let sim = self.cfg.use_sim_time;
        record(
            &mut self.rec,
            self.sim_now,
            sim,
            REC_STATUS,
            sent,
            &self.status,
        );
        let s = &mut self.status;
        match self.status_pub.publish(s.clone()) {
            Ok(()) => self.published.status += 1,
            Err(e) => debug!(error = ?e, "status publish failed"),
        }
    }

    fn last_report_fields(&self) -> (u8, f64, f64, Vec<f64>, Vec<f64>, &'static str) {
        let r = self.core.last_report();
        (
            r.step.map(|s| s as u8).unwrap_or(0),
            r.t_track,
            r.state_age_s.unwrap_or(f64::INFINITY),
            r.reference.clone(),
            r.prediction.clone(),
            r.message,
        )
    }

    fn publish_diagnostics(&mut self) {
        let core = &self.core;
        let st = &self.stats;
        let phase = core.phase();
        let (level, message) = match phase {
            Phase::Safe => (
                DiagnosticStatus::WARN,
                core.last_report().message.to_string(),
            ),
            _ if st.missed_ticks > 0 => (
                DiagnosticStatus::WARN,
                format!("{} missed ticks", st.missed_ticks),
            ),
            _ => (DiagnosticStatus::OK, core.last_report().message.to_string()),
        };
        let kv = |k: &str, v: String| KeyValue {
            key: k.into(),
            value: v,
        };
        let mut values = vec![
            kv("phase", format!("{phase:?}")),
            kv("ticks", core.counters.ticks.to_string()),
            kv("missed_ticks", st.missed_ticks.to_string()),
            kv(
                "period_jitter_p99_us",
                format!("{:.1}", st.period_jitter.quantile_us(0.99)),
            ),
            kv(
                "tick_compute_p99_us",
                format!("{:.1}", st.tick_compute.quantile_us(0.99)),
            ),
            kv(
                "state_age_p50_us",
                format!("{:.1}", st.state_age.quantile_us(0.5)),
            ),
            kv(
                "state_age_s",
                core.last_report()
                    .state_age_s
                    .map(|a| format!("{a:.4}"))
                    .unwrap_or_else(|| "none".into()),
            ),
            kv(
                "rejected_messages",
                core.counters.rejected_messages.to_string(),
            ),
            kv("state_timeouts", core.counters.state_timeouts.to_string()),
            kv("model_version", core.model_version().to_string()),
            kv("fits_accepted", core.counters.fits_accepted.to_string()),
            kv("fits_rejected", core.counters.fits_rejected.to_string()),
            kv("saturated_ticks", core.counters.step_status[1].to_string()),
            kv("buffer_samples", core.buffer_len().to_string()),
        ];
        if let Some(m) = core.model() {
            values.push(kv(
                "model_condition_number",
                format!("{:.3e}", m.stats.condition_number),
            ));
            values.push(kv(
                "model_spectral_radius",
                format!("{:.6}", m.stats.spectral_radius),
            ));
        }
        if let Some(r) = core.last_rejection() {
            values.push(kv("last_rejection", r.to_string()));
        }
        if let Some(mse) = core.tracking.mse_settled() {
            values.push(kv("tracking_mse_settled", format!("{mse:.3e}")));
        }
        let msg = DiagnosticArray {
            header: Header {
                stamp: self.stamp(),
                frame_id: String::new(),
            },
            status: vec![DiagnosticStatus {
                level,
                name: format!("knr: {}", self.name),
                message,
                hardware_id: self.name.clone(),
                values,
            }],
        };
        let sent = Sent::Stamp(msg.header.stamp);
        let sim = self.cfg.use_sim_time;
        record(
            &mut self.rec,
            self.sim_now,
            sim,
            REC_DIAGNOSTICS,
            sent,
            &msg,
        );
        match self.diagnostics_pub.publish(msg) {
            Ok(()) => self.published.diagnostics += 1,
            Err(e) => debug!(error = ?e, "diagnostics publish failed"),
        }
    }

    fn print_progress(&self, t: f64) {
        let core = &self.core;
        let mse = core
            .tracking
            .mse()
            .map(|v| format!("{v:.3e}"))
            .unwrap_or_else(|| "-".into());
        let settled = core
            .tracking
            .mse_settled()
            .map(|v| format!("{v:.3e}"))
            .unwrap_or_else(|| "-".into());
        let extra = match core.trial_progress() {
            Some((i, n)) if core.phase() == Phase::Explore => {
                format!(" trial {}/{n}", (i + 1).min(n))
            }
            _ => String::new(),
        };
        println!(
            "[{t:7.1} s] {:<7}{extra} model v{} ({} accepted, {} rejected)  mse {mse}  settled {settled}",
            format!("{:?}", core.phase()).to_lowercase(),
            core.model_version(),
            core.counters.fits_accepted,
            core.counters.fits_rejected,
        );
    }
}
