//! The controller node: [`OnlineController`] wired to DDS, a steady-clock ticker and a fit
//! worker thread.
//!
//! One event loop (one `tokio::select!`) per node serves the ticker, the state, reference and
//! `/clock` subscriptions, fit results, the lifecycle, parameter and model services and the
//! reset-service reply; each branch is one call of a handler in [`handlers`], so the loop reads
//! as the list of events a controller answers. Fits run on a [`FitPool`] (a thread of the
//! controller's own, or a pool the process's controllers share); the loop only hands out a job
//! and later swaps in the verdict, so a tick never waits for a fit.
//! A controller is a value: create as many as you like on one [`Context`] (one DDS
//! participant) and run them side by side.
//!
//! - [`handlers`]: the running controller and its `on_*` methods.
//! - [`outputs`]: what it publishes and records.
//! - [`services`]: the model services and the reset client.

mod autosave;
mod fits;
mod handlers;
mod inputs;
mod outputs;
mod services;

use super::io::{Received, ReferenceSub, StateSub};
use super::lifecycle::LifecycleServices;
use super::msgs::{self, *};
use super::params::{ParamServices, Params};
use super::summary::Summary;
use super::{qos, RosError};
use crate::config::Config;
use crate::koopman::KoopmanModel;
use crate::online::{FitOutcome, OnlineController};
use crate::record::ChannelId;
use crate::ros::realtime::RtReport;
use crate::rt::Ticker;
use crate::wire::adapt::ReferenceMsg;
pub use fits::FitPool;
use futures::StreamExt;
use handlers::{ControllerLoop, Flow};
use outputs::Outputs;
use ros2_client::{Context, Node, ServiceMapping, Subscription};
use services::{ModelServices, ResetCall, ResetClient};
use std::future::Future;
use std::time::{Duration, Instant};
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
    /// Configure and activate at start (a ROS 2 managed node), default true; otherwise the
    /// node waits unconfigured for `ros2 lifecycle set`.
    pub autostart: bool,
    /// Record every topic of the node into this MCAP file (rosbag2 profile).
    pub record: Option<std::path::PathBuf>,
    /// Split the recording into several files.
    pub record_split: crate::record::writer::Split,
    /// Serve the live view (Foxglove WebSocket) at this address.
    pub foxglove: Option<std::net::SocketAddr>,
    /// Run fits on this pool, shared with the process's other controllers (default: a pool
    /// of one thread of the controller's own).
    pub fits: Option<FitPool>,
    /// Tick on this thread, shared with the process's other controllers (default: a ticker
    /// thread of the controller's own).
    pub tickers: Option<crate::rt::TickerGroup>,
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
            foxglove: None,
            fits: None,
            tickers: None,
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
    /// The summary (`summary.json`, README "The daemon").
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
    inputs: Inputs,
    out: Outputs,
    services: Services,
    /// The start-up line: what the node listens to and publishes.
    startup: String,
}

/// The subscriptions.
struct Inputs {
    /// `io.state`: of the configured type.
    state: StateSub,
    /// The plant's noise-free state (evaluation only; no publisher is fine).
    true_state: Subscription<Float64MultiArray>,
    /// `io.reference`: of the configured type.
    reference: ReferenceSub,
    /// `/clock`, with `use_sim_time`.
    clock: Option<Subscription<Clock>>,
}

/// The services the node serves, and the one it calls.
struct Services {
    params: ParamServices,
    model: ModelServices,
    lifecycle: LifecycleServices,
    /// The plant's `reset_state` (trials-mode exploration).
    reset: Option<ResetClient>,
}

pub(crate) fn mapping(m: crate::config::ServiceMapping) -> ServiceMapping {
    match m {
        crate::config::ServiceMapping::Enhanced => ServiceMapping::Enhanced,
        crate::config::ServiceMapping::Cyclone => ServiceMapping::Cyclone,
        crate::config::ServiceMapping::Basic => ServiceMapping::Basic,
    }
}

impl Inputs {
    fn new(node: &mut Node, names: &super::args::Names, cfg: &Config) -> Result<Self, RosError> {
        let arr = msgs::types::float64_multi_array();
        let io = &cfg.io;
        let sub = crate::config::Endpoint::Subscription;
        let qos_of = |base, rel: &str| cfg.qos_for(base, &names.resolve(rel), sub);
        let state_qos = qos::state_subscription(&qos_of(&cfg.qos.state, &io.state.topic));
        let state = StateSub::new(
            node,
            io.state.r#type,
            &names.name(&io.state.topic)?,
            &state_qos,
        )?;
        let t = node.create_topic(&names.name("true_state")?, arr, &state_qos)?;
        let true_state = node.create_subscription(&t, Some(state_qos))?;
        let ref_qos = qos::reference_subscription(&qos_of(&cfg.qos.reference, &io.reference.topic));
        let reference = ReferenceSub::new(
            node,
            io.reference.r#type,
            &names.name(&io.reference.topic)?,
            &ref_qos,
        )?;
        let clock = if cfg.use_sim_time {
            // ROS 2 publishes rosgraph_msgs/msg/Clock; ros2-client's own sim time subscribes
            // builtin_interfaces/Time, which DDS would not match
            let cq = ros2_client::QosProfile::subscription_default();
            let t = node.create_topic(&names.name("/clock")?, msgs::types::clock(), &cq)?;
            Some(node.create_subscription(&t, Some(cq))?)
        } else {
            None
        };
        Ok(Self {
            state,
            true_state,
            reference,
            clock,
        })
    }
}

impl Services {
    fn new(
        ctx: &Context,
        node: &mut Node,
        names: &super::args::Names,
        cfg: &Config,
    ) -> Result<Self, RosError> {
        let m = mapping(cfg.controller.service_mapping);
        // also with a starting model: `~/reset_model` and a lifecycle cleanup explore again
        let reset = if cfg.koopman.explore_mode == crate::config::ExploreMode::Trials {
            Some(services::reset_client(
                node,
                names,
                m,
                &cfg.controller.reset_service,
            )?)
        } else {
            None
        };
        Ok(Self {
            params: ParamServices::new(ctx, node, names, m)?,
            model: ModelServices::new(node, names, m)?,
            lifecycle: LifecycleServices::new(node, names, m)?,
            reset,
        })
    }
}

impl ControllerNode {
    /// Create the node and its endpoints on `ctx`.
    pub fn new(ctx: &Context, cfg: &Config, opts: ControllerOptions) -> Result<Self, RosError> {
        let core = OnlineController::new(cfg, opts.model.clone())?;
        let (mut node, names) =
            super::new_node(ctx, &opts.namespace, &opts.node_name, &opts.remaps)?;
        let services = Services::new(ctx, &mut node, &names, cfg)?;
        let inputs = Inputs::new(&mut node, &names, cfg)?;
        let (out, offered) = Outputs::new(&mut node, &names, cfg)?;
        let out = out.with_taps(&node, &names, cfg, &opts, &offered)?;
        let io = &cfg.io;
        let startup = format!(
            "{}: {} Hz ({:?} trigger); listening to {}, {}; publishing {}, {}, {}, /diagnostics",
            node.fully_qualified_name(),
            cfg.controller.rate_hz,
            cfg.controller.trigger,
            super::port_line(&names, &io.state),
            super::port_line(&names, &io.reference),
            super::port_line(&names, &io.command),
            names.resolve("status"),
            names.resolve("model"),
        );
        let startup = match out.live_url() {
            Some(url) => format!("{startup}; live view (Foxglove) at {url}"),
            None => startup,
        };
        Ok(Self {
            startup,
            node,
            core,
            cfg: cfg.clone(),
            opts,
            inputs,
            out,
            services,
        })
    }

    /// Fully qualified node name.
    pub fn name(&self) -> String {
        self.node.fully_qualified_name()
    }

    /// Run until `stop` resolves or the duration is over; returns the summary.
    pub async fn run(self, stop: impl Future<Output = ()>) -> ControllerRun {
        self.start().serve(stop).await
    }

    /// Start the ticker, announce the parameters and the lifecycle state: the part of
    /// [`Self::run`] before the event loop, so that a process with many controllers can start
    /// them all before any of them serves (their tickers held, [`crate::rt::TickerGroup::hold`]).
    /// Call it inside the async runtime.
    pub fn start(self) -> RunningController {
        let ControllerNode {
            node,
            core,
            cfg,
            opts,
            inputs,
            out,
            services: srv,
            startup,
        } = self;
        let params = Params::new(&cfg);
        // on ROS time the clock is 0 until the first /clock, as rclcpp's
        let stamp = if cfg.use_sim_time {
            0
        } else {
            super::system_time_ns()
        };
        srv.params.announce(&params, stamp);
        let name = node.fully_qualified_name();
        let start = Instant::now();
        let (ticker, realtime) = start_ticker(&name, &cfg, opts.tickers.as_ref(), start);
        info!("{startup}");
        let end = opts.duration.filter(|_| !cfg.use_sim_time);
        let pool = opts.fits.clone().unwrap_or_else(|| FitPool::new(1));
        let (fits, fit_results) = pool.worker();
        drop(pool); // the last handle (the loop's) ends an own pool's thread
        let autostart = opts.autostart;
        let mut ctl = ControllerLoop::new(name.clone(), core, cfg, opts, out, start, fits);
        ctl.lock_phase(ticker.phase());
        ctl.realtime = realtime;
        ctl.send_current_model();
        if autostart {
            for h in ctl.autostart().iter().flatten() {
                srv.lifecycle.announce(h);
            }
        }
        debug!(node = %name, state = ?ctl.lifecycle().state, "lifecycle");
        let wake = Wakeups {
            ticker,
            fit_results,
            end: end.map(|d| start + d),
        };
        RunningController {
            node,
            ctl,
            inputs,
            srv,
            params,
            wake,
        }
    }
}

/// A started controller ([`ControllerNode::start`]), ready to serve its events.
pub struct RunningController {
    node: Node,
    ctl: ControllerLoop,
    inputs: Inputs,
    srv: Services,
    params: Params,
    wake: Wakeups,
}

impl RunningController {
    /// Serve events until `stop` resolves or the duration is over; returns the summary.
    pub async fn serve(self, stop: impl Future<Output = ()>) -> ControllerRun {
        let RunningController {
            node,
            mut ctl,
            inputs,
            srv,
            mut params,
            mut wake,
        } = self;
        serve(&mut ctl, &inputs, &srv, &mut params, &mut wake, stop).await;
        let run = ctl.finish();
        drop(node);
        drop(wake); // the ticker ends last, as before
        run
    }
}

/// What wakes the loop besides messages and requests.
struct Wakeups {
    ticker: Ticker,
    /// Outcomes of the fit worker.
    fit_results: tokio::sync::mpsc::UnboundedReceiver<FitOutcome>,
    /// `--duration` on the steady clock (on simulated time the clock handler stops the loop).
    end: Option<Instant>,
}

/// What the loop reads besides the ticker, the clock and the state: each stream is polled only
/// when it has been woken (`futures::stream::select_all`, a `FuturesUnordered` inside). In the
/// `select!` beside the state, the ten readers behind them (reference, true state, the four
/// lifecycle queries, change_state, the three model services) were each polled after every
/// event, that is three rounds per tick: with `--instances 100` that was most of the 28% of
/// the event loop spent polling readers (perf, BENCHMARKS.md).
enum Other {
    Reference(Received<ReferenceMsg>),
    TrueState(Received<Float64MultiArray>),
    Change(
        ros2_client::RmwRequestId,
        super::lifecycle::ChangeStateRequest,
    ),
    Query(ros2_client::RmwRequestId, super::lifecycle::Query),
    Model(ros2_client::RmwRequestId, services::ModelRequest),
}

/// The event loop: each event goes to its handler; returns when a handler or `stop` says so.
async fn serve(
    ctl: &mut ControllerLoop,
    inputs: &Inputs,
    srv: &Services,
    params: &mut Params,
    wake: &mut Wakeups,
    stop: impl Future<Output = ()>,
) {
    let name = ctl.name().to_string();
    let Wakeups {
        ticker,
        fit_results,
        end,
    } = wake;
    let end = *end;
    let clock = futures::stream::iter(inputs.clock.iter()).flat_map(|s| s.async_stream());
    let mut states = inputs.state.stream();
    // states queued while the process set up (RustDDS keeps more than the subscription's depth
    // of one; with --instances 100 about twenty each, taken out of order and refused): only
    // the newest is a state to act on
    let (newest, skipped) = newest_queued(&mut states);
    if skipped > 0 {
        debug!(node = %name, skipped, "states queued before the loop started: skipped");
        ctl.note_states_queued_at_start(skipped as u64);
    }
    if let Some(r) = newest {
        ctl.on_state(r);
    }
    let true_states = inputs.true_state.async_stream();
    let mut others = futures::stream::select_all([
        inputs
            .reference
            .stream()
            .map(Other::Reference)
            .boxed_local(),
        true_states
            .map(|r| Other::TrueState(r.map_err(|e| format!("{e:?}"))))
            .boxed_local(),
        srv.lifecycle
            .changes()
            .map(|(id, r)| Other::Change(id, r))
            .boxed_local(),
        srv.lifecycle
            .queries()
            .map(|(id, q)| Other::Query(id, q))
            .boxed_local(),
        srv.model
            .requests()
            .map(|(id, r)| Other::Model(id, r))
            .boxed_local(),
    ]);
    let mut reset = ResetCall::new(srv.reset.as_ref());
    let far = Instant::now() + Duration::from_secs(u32::MAX as u64);
    let end_sleep = tokio::time::sleep_until(end.unwrap_or(far).into());
    futures::pin_mut!(clock, states, end_sleep, stop);
    loop {
        if ctl.tracked_enough() {
            info!(node = %name, track_s = ctl.track_duration(), "tracked for --track-duration: stopping");
            break;
        }
        let flow = tokio::select! {
            biased;
            _ = &mut stop => {
                info!(node = %name, "stop requested");
                Flow::Stop
            }
            _ = &mut end_sleep, if end.is_some() => Flow::Stop,
            Some(r) = clock.next() => match r {
                Ok((c, _)) => ctl.on_clock(&c),
                Err(_) => Flow::Continue,
            },
            Some(_deadline) = ticker.tick() => {
                // parameter requests, answered between ticks; runtime ones apply now
                if let Some(new_cfg) = srv.params.poll(params, ctl.stamp_ns()) {
                    ctl.on_param(new_cfg);
                }
                ctl.on_tick(ticker.missed());
                Flow::Continue
            }
            Some(r) = states.next() => {
                ctl.on_state(r);
                Flow::Continue
            }
            Some(other) = others.next() => on_other(ctl, srv, other).await,
            Some(out) = fit_results.recv() => {
                ctl.on_fit_done(out);
                Flow::Continue
            }
            ok = reset.reply(&name), if reset.in_flight() => {
                ctl.on_reset_done(ok);
                Flow::Continue
            }
        };
        if flow == Flow::Stop {
            break;
        }
        // start a reset call if the core asks for one
        ctl.start_reset_if_asked(&mut reset);
    }
}

/// One of the [`Other`] events to its handler.
async fn on_other(ctl: &mut ControllerLoop, srv: &Services, other: Other) -> Flow {
    match other {
        Other::Reference(r) => ctl.on_reference(r),
        Other::TrueState(r) => ctl.on_true_state(r),
        Other::Change(id, req) => return change_state(ctl, srv, id, &req).await,
        Other::Query(id, query) => srv.lifecycle.answer(ctl.lifecycle(), id, query).await,
        Other::Model(id, req) => {
            let resp = ctl.on_service_request(req);
            srv.model.reply(req, id, resp).await;
        }
    }
    Flow::Continue
}

/// The newest item `s` has ready now, and how many older ones it had before it.
fn newest_queued<S: futures::Stream + Unpin>(s: &mut S) -> (Option<S::Item>, usize) {
    use futures::FutureExt;
    let (mut newest, mut older) = (None, 0);
    while let Some(Some(item)) = s.next().now_or_never() {
        older += usize::from(newest.is_some());
        newest = Some(item);
    }
    (newest, older)
}

/// A `~/change_state` request: the transition (if allowed) is announced and the request
/// answered; a finalized node stops.
async fn change_state(
    ctl: &mut ControllerLoop,
    srv: &Services,
    id: ros2_client::RmwRequestId,
    req: &super::lifecycle::ChangeStateRequest,
) -> Flow {
    let (happened, flow) = ctl.on_lifecycle(&req.transition);
    if let Some(h) = &happened {
        srv.lifecycle.announce(h);
    }
    srv.lifecycle.reply_change(id, happened.is_some()).await;
    if flow == Flow::Stop {
        info!(node = %ctl.name(), "finalized: stopping");
    }
    flow
}

/// Start the ticker at the controller's rate; the event loop (which runs the ticks) takes the
/// same real-time settings as the ticker thread ([`crate::ros::realtime`]).
fn start_ticker(
    name: &str,
    cfg: &Config,
    group: Option<&crate::rt::TickerGroup>,
    start: Instant,
) -> (Ticker, RtReport) {
    let period = Duration::from_secs_f64(cfg.controller.dt());
    let rt = crate::ros::realtime::settings(cfg);
    let c = &cfg.controller;
    let lock = (c.phase_lock && c.trigger == crate::config::Trigger::Timer && !cfg.use_sim_time)
        .then(crate::rt::phase::PhaseLockSettings::default);
    let ticker = match group {
        Some(g) => g.add(start, period, lock),
        None => Ticker::start(start, period, &rt, lock),
    };
    let report = crate::ros::realtime::enter(name, &rt);
    for advice in cfg.ignored_warning().into_iter().chain(cfg.advisories()) {
        warn!(node = %name, "{advice}");
    }
    if cfg.use_sim_time {
        info!(node = %name, "use_sim_time: waiting for /clock");
    }
    (ticker, report)
}

/// Channel ids of a controller's recording (the order of the channel list in
/// [`Outputs::with_taps`]).
const REC_STATE: ChannelId = ChannelId(0);
const REC_REFERENCE: ChannelId = ChannelId(1);
const REC_COMMAND: ChannelId = ChannelId(2);
const REC_STATUS: ChannelId = ChannelId(3);
const REC_MODEL: ChannelId = ChannelId(4);
const REC_DIAGNOSTICS: ChannelId = ChannelId(5);
const REC_TRUE_STATE: ChannelId = ChannelId(6);

#[cfg(test)]
mod tests {
    use super::newest_queued;

    #[test]
    fn of_the_queued_states_only_the_newest_is_taken() {
        let mut s = futures::stream::iter([1, 2, 3]);
        assert_eq!(newest_queued(&mut s), (Some(3), 2));
        let mut none = futures::stream::iter(Vec::<i32>::new());
        assert_eq!(newest_queued(&mut none), (None, 0));
        // a stream with nothing ready yet is left waiting, not ended
        let mut pending = futures::stream::pending::<i32>();
        assert_eq!(newest_queued(&mut pending), (None, 0));
    }
}
