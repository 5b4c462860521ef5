//! The plant node: integrates a plant in wall time and publishes its state.
//!
//! Zero-order hold is done in continuous time: when a command arrives at wall time tau, the
//! state is integrated with the old input up to tau and the input switches there; at each tick
//! the state is integrated up to the tick and published. So a controller sees a real plant with
//! real delays, not a lock-stepped simulation. RK4 steps are at most `period / substeps` long.

//!
//! The event loop is a short `select!` over the ticker, commands and reset requests, each
//! handled by one method of [`PlantLoop`], whose parts are the simulation, the sensor noise,
//! the outputs, the node's clock (simulated time with `clock`) and the lockstep wait.
//!
//! A plant that changes: the model's parameters and `plant.input_gain` are runtime
//! parameters of this node (`ros2 param set`) and can be scheduled (`--change`,
//! [`super::changes`]). Either way the config validates the new values, the plant is rebuilt
//! and swapped into the simulation between steps (on wall time after integrating up to the
//! instant of the change with the old one), one line is logged, and the parameter event is
//! published and recorded. Beside the noisy `state` the plant publishes its noise-free
//! `true_state` at the same instant: ground truth for evaluation, never for control.

use super::changes::{PlantChange, Schedule};
use super::clock::{clock_msg, NodeClock, Sent};
use super::io::{CommandSub, StatePub};
use super::live::{LiveView, Tap};
use super::msgs::{self, *};
use super::params::{ParamServices, Params};
use super::qos;
use super::RosError;
use crate::config::Config;
use crate::plant::{Plant, Rk4};
use crate::record::ChannelId;
use crate::rt::Ticker;
use crate::wire::adapt::{CommandCodec, CommandMsg, StateCodec, StateMsg};
use crate::wire::ArrayView;
use futures::StreamExt;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use ros2_client::{Context, MessageInfo, Node, Publisher, Server};
use std::future::Future;
use std::sync::Arc;
use std::time::Duration;
use std::time::Instant;
use tracing::{info, warn};

/// How a plant node is named and run.
#[derive(Clone, Debug)]
pub struct PlantOptions {
    /// Namespace, default `/knr`.
    pub namespace: String,
    /// Node name, default `plant` (its service is `~/reset_state`).
    pub node_name: String,
    /// Stop by itself after this long (of simulated time with `clock`).
    pub duration: Option<Duration>,
    /// Remap rules (`--ros-args -r from:=to`).
    pub remaps: Vec<super::args::Remap>,
    /// Publish `/clock` and run on simulated time: each tick advances the plant by exactly one
    /// period with the newest command (a sampled plant), `speed` times faster than real time.
    pub clock: bool,
    /// Simulated seconds per wall second with `clock`, default 1.
    pub speed: f64,
    /// With `clock`: after each state, wait for a command before the next step (repeating the
    /// state every 100 ms until the first command, then every 2 s), so plant and controller
    /// advance in lockstep and a run is reproducible.
    pub lockstep: bool,
    /// Record `state` (published) and `command` (received) into this MCAP file.
    pub record: Option<std::path::PathBuf>,
    /// Split the recording into several files.
    pub record_split: crate::record::writer::Split,
    /// Serve the live view (Foxglove WebSocket) at this address.
    pub foxglove: Option<std::net::SocketAddr>,
    /// Scheduled parameter changes (`--change`), validated when the node is created.
    pub changes: Vec<super::changes::PlantChange>,
    /// Tick on this thread, shared with the process's other plants (default: a ticker thread
    /// of the plant's own).
    pub tickers: Option<crate::rt::TickerGroup>,
}

impl Default for PlantOptions {
    fn default() -> Self {
        Self {
            namespace: "/knr".into(),
            node_name: "plant".into(),
            duration: None,
            remaps: Vec::new(),
            clock: false,
            speed: 1.0,
            lockstep: false,
            record: None,
            record_split: Default::default(),
            foxglove: None,
            changes: Vec::new(),
            tickers: None,
        }
    }
}

/// Counts of a plant run.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct PlantRun {
    /// States published.
    pub published: u64,
    /// Commands applied.
    pub commands: u64,
    /// Commands refused (wrong length, non-finite).
    pub rejected_commands: u64,
    /// Resets served.
    pub resets: u64,
    /// Parameter changes applied (runtime sets and scheduled ones).
    pub parameter_changes: u64,
    /// Samples not sent: the loop took their tick too late ([`in_time`]).
    pub late_samples: u64,
    /// Times no command came for `plant.command_timeout_s` and the safe input was applied.
    pub command_timeouts: u64,
    /// Final state.
    pub state: Vec<f64>,
}

/// A plant node ready to run.
pub struct PlantNode {
    node: Node,
    plant: Arc<dyn Plant>,
    cfg: Config,
    opts: PlantOptions,
    /// `io.command`: of the configured type.
    command_sub: CommandSub,
    reset_server: Server<ResetStateRequest, ResetStateResponse>,
    param_srv: super::params::ParamServices,
    schedule: Schedule,
    out: PlantOutputs,
    /// The start-up line: what the node publishes and listens to.
    startup: String,
}

/// What the plant sends: its state, `/clock` (with `clock`), and the recording.
struct PlantOutputs {
    /// `io.state`: of the configured type.
    state_pub: StatePub,
    /// The noise-free state, at the instant of each `state`.
    true_pub: Publisher<Float64MultiArray>,
    clock_pub: Option<Publisher<Clock>>,
    /// `--record` and `--foxglove`: `state` (published), `command` (received), `true_state`,
    /// `/parameter_events`.
    tap: Tap,
    /// The state with sensor noise, refilled each time.
    x: Vec<f64>,
    /// Its `io.state` encoder and message.
    codec: StateCodec,
    msg: StateMsg,
    /// The true state message, refilled each time.
    true_msg: Float64MultiArray,
}

/// Channel ids of a plant's recording (the order of [`start_recording`]'s list).
const REC_STATE: ChannelId = ChannelId(0);
const REC_COMMAND: ChannelId = ChannelId(1);
const REC_TRUE_STATE: ChannelId = ChannelId(2);
const REC_PARAM_EVENTS: ChannelId = ChannelId(3);

impl PlantNode {
    /// Create the node and its endpoints.
    pub fn new(ctx: &Context, cfg: &Config, opts: PlantOptions) -> Result<Self, RosError> {
        let (mut node, names) =
            super::new_node(ctx, &opts.namespace, &opts.node_name, &opts.remaps)?;
        let arr = msgs::types::float64_multi_array();
        let io = &cfg.io;
        let qos_of = |base, rel: &str, end| cfg.qos_for(base, &names.resolve(rel), end);
        use crate::config::Endpoint::{Publisher as Pub, Subscription as Sub};
        let sq = qos::state_publisher(&qos_of(&cfg.qos.state, &io.state.topic, Pub));
        let state_pub = StatePub::new(
            &mut node,
            io.state.r#type,
            &names.name(&io.state.topic)?,
            &sq,
        )?;
        let t = node.create_topic(&names.name("true_state")?, arr.clone(), &sq)?;
        let true_pub = node.create_publisher(&t, Some(sq.clone()))?;
        let schedule = Schedule::new(cfg, opts.changes.clone()).map_err(RosError::Setup)?;
        let cq = qos::command_subscription(&qos_of(&cfg.qos.command, &io.command.topic, Sub));
        let command_sub = CommandSub::new(
            &mut node,
            io.command.r#type,
            &names.name(&io.command.topic)?,
            &cq,
        )?;
        let mapping = super::controller::mapping(cfg.controller.service_mapping);
        let reset_server = node.create_server(
            mapping,
            &names.name("~/reset_state")?,
            &msgs::types::reset_state(),
            qos::service(),
            qos::service(),
        )?;
        let clock_pub = if opts.clock {
            let cq = qos::state_publisher(&Default::default());
            let t = node.create_topic(&names.name("/clock")?, msgs::types::clock(), &cq)?;
            Some(node.create_publisher(&t, Some(cq))?)
        } else {
            None
        };
        let param_srv = super::params::ParamServices::new(ctx, &mut node, &names, mapping)?;
        let tap = start_taps(cfg, &opts, &node, &names, &sq)?;
        let array = || Float64MultiArray {
            layout: Default::default(),
            data: vec![0.0; cfg.plant.n()],
        };
        let startup = format!(
            "{}: {} at {} Hz; publishing {}, {}; listening to {}",
            node.fully_qualified_name(),
            cfg.plant.model.name(),
            cfg.plant.rate_hz,
            super::port_line(&names, &cfg.io.state),
            names.resolve("true_state"),
            super::port_line(&names, &cfg.io.command),
        );
        let startup = match &tap.live {
            Some(l) => format!("{startup}; live view (Foxglove) at {}", l.url()),
            None => startup,
        };
        let codec = StateCodec::new(&io.state, cfg.plant.n());
        let out = PlantOutputs {
            state_pub,
            true_pub,
            clock_pub,
            tap,
            x: vec![0.0; cfg.plant.n()],
            msg: codec.message(),
            codec,
            true_msg: array(),
        };
        Ok(Self {
            startup,
            out,
            param_srv,
            schedule,
            node,
            plant: cfg.plant.build(),
            cfg: cfg.clone(),
            opts,
            command_sub,
            reset_server,
        })
    }

    /// Run until `stop` resolves or the duration is over.
    pub async fn run(self, stop: impl Future<Output = ()>) -> PlantRun {
        let PlantNode {
            node,
            plant,
            cfg,
            opts,
            command_sub,
            reset_server,
            param_srv,
            schedule,
            out,
            startup,
        } = self;
        let name = node.fully_qualified_name();
        let start = Instant::now();
        let mut pl = PlantLoop::new(name.clone(), plant, &cfg, &opts, out, start);
        let mut par = PlantParams {
            store: super::params::Params::plant(&cfg),
            srv: param_srv,
            schedule,
        };
        // with --clock the plant's time starts at 0
        let announced = par.srv.announce(&par.store, pl.clock.stamp_ns());
        pl.record_event(&announced);
        let speed = pl.speed;
        let rt = super::realtime::settings(&cfg);
        let period = Duration::from_secs_f64(pl.period_s);
        let tick_period = period.div_f64(speed);
        let mut ticker = match &opts.tickers {
            Some(g) => g.add(start, tick_period, None),
            None => Ticker::start(start, tick_period, &rt, None),
        };
        if pl.out.clock_pub.is_none() {
            // wall time: the ticker's deadlines are the sampling grid
            pl.sim.grid = Some((ticker.origin(), tick_period));
        }
        let _ = super::realtime::enter(&name, &rt);
        let end = start
            + opts
                .duration
                .map(|d| d.div_f64(speed))
                .unwrap_or(Duration::from_secs(u32::MAX as u64));
        let end_sleep = tokio::time::sleep_until(tokio::time::Instant::from_std(end));
        let commands = command_sub.stream();
        let mut command_codec = CommandCodec::new(&cfg.io.command, cfg.plant.m());
        let requests = reset_server.receive_request_stream();
        futures::pin_mut!(commands, requests, stop, end_sleep);
        info!("{startup}");
        if let Some(w) = cfg.ignored_warning() {
            warn!(node = %name, "{w}");
        }
        loop {
            tokio::select! {
                biased;
                _ = &mut stop => break,
                // with --clock the duration is simulated time (checked at each step)
                _ = &mut end_sleep, if !opts.clock => break,
                Some(deadline) = ticker.tick() => {
                    // parameter requests and due changes, applied between steps
                    pl.on_param_requests(&mut par);
                    if pl.on_tick(deadline, &mut par) == Flow::Stop {
                        break;
                    }
                }
                Some(r) = commands.next() => pl.on_command(r, &mut command_codec),
                Some(r) = requests.next() => match r {
                    Ok((id, req)) => {
                        let resp = pl.on_reset(&req);
                        if let Err(e) = reset_server.async_send_response(id, resp).await {
                            warn!(node = %name, error = ?e, "reset_state reply failed");
                        }
                    }
                    Err(e) => warn!(node = %name, error = ?e, "bad reset_state request"),
                },
            }
        }
        pl.finish()
    }
}

/// Start recording the plant's topics into `opts.record` and serving them at `opts.foxglove`,
/// each if set.
fn start_taps(
    cfg: &Config,
    opts: &PlantOptions,
    node: &Node,
    names: &super::args::Names,
    state_qos: &ros2_client::QosProfile,
) -> Result<Tap, RosError> {
    use crate::record::{ChannelSpec, MsgType};
    let channels = vec![
        ChannelSpec {
            topic: names.resolve("state"),
            msg: MsgType::Float64MultiArray,
            qos: qos::describe(state_qos),
        },
        ChannelSpec {
            topic: names.resolve("command"),
            msg: MsgType::Float64MultiArray,
            // as knr controller offers it
            qos: qos::describe(&qos::command_publisher(&Default::default())),
        },
        ChannelSpec {
            topic: names.resolve("true_state"),
            msg: MsgType::Float64MultiArray,
            qos: qos::describe(state_qos),
        },
        ChannelSpec {
            topic: "/parameter_events".into(),
            msg: MsgType::ParameterEvent,
            qos: qos::describe(&qos::parameter_events()),
        },
    ];
    let mut tap = Tap::default();
    if let Some(addr) = opts.foxglove {
        tap.live = Some(LiveView::start(
            addr,
            &node.fully_qualified_name(),
            &channels,
        )?);
    }
    if let Some(path) = &opts.record {
        tap.recorder = Some(super::start_recording(
            path,
            cfg,
            &node.fully_qualified_name(),
            channels,
            opts.record_split,
        )?);
    }
    Ok(tap)
}

/// Whether the loop goes on after an event.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Flow {
    Continue,
    Stop,
}

/// The plant node's parameters: the store, its services and the scheduled changes.
struct PlantParams {
    store: Params,
    srv: ParamServices,
    schedule: Schedule,
}

/// A running plant: everything its event handlers change.
struct PlantLoop {
    name: String,
    /// Steady time zero of the plant's time on wall time (`--change` times count from here).
    start: Instant,
    /// The simulation (state, held input, integrator).
    sim: Sim,
    /// Sensor noise on the published state.
    noise: SensorNoise,
    out: PlantOutputs,
    /// ROS time is the simulated time with `clock` (from 0), else the system clock.
    clock: NodeClock,
    /// Lockstep: since when the last state waits for its command.
    awaiting: Option<Instant>,
    counts: PlantRun,
    /// Refused commands warned about.
    warned: u64,
    /// The sampling period (s), exactly `1 / rate_hz`.
    period_s: f64,
    /// Simulated seconds per wall second.
    speed: f64,
    lockstep: bool,
    /// Stop after this much simulated time (with `clock`).
    sim_duration: Option<f64>,
    /// `plant.command_timeout_s`.
    watch: CommandWatch,
}

/// A robot driver's command timeout (ros2_control's `cmd_vel_timeout`): with no command for
/// `timeout`, the held input becomes the safe one until commands come again. Wall time only:
/// with `--clock` the plant steps only on commands (lockstep) or at its own speed.
struct CommandWatch {
    /// None: off (`plant.command_timeout_s: 0`, or simulated time).
    timeout: Option<Duration>,
    /// When the last command was applied (none before the first).
    last: Option<Instant>,
    /// The safe input: zero clipped into `controller.u_min/u_max` (the controller's rule).
    safe: Vec<f64>,
    /// The safe input is applied.
    timed_out: bool,
}

/// Independent Gaussian noise per state, from a seeded generator (reproducible runs).
struct SensorNoise {
    dists: Vec<Option<Normal<f64>>>,
    rng: ChaCha8Rng,
}

impl PlantLoop {
    fn new(
        name: String,
        plant: Arc<dyn Plant>,
        cfg: &Config,
        opts: &PlantOptions,
        out: PlantOutputs,
        start: Instant,
    ) -> Self {
        let (n, m) = (cfg.plant.n(), cfg.plant.m());
        let period_s = 1.0 / cfg.plant.rate_hz;
        let simulated = out.clock_pub.is_some();
        let mut clock = NodeClock::new(start, simulated);
        if simulated {
            clock.set_ros_time(0.0);
        }
        let dists = cfg
            .plant
            .noise_std
            .iter()
            .map(|&s| (s > 0.0).then(|| Normal::new(0.0, s).expect("validated std")))
            .collect();
        Self {
            name,
            start,
            sim: Sim {
                plant,
                rk: Rk4::new(n),
                x: cfg.plant.initial_state.clone(),
                u: vec![0.0; m],
                t_last: start,
                h_max: period_s / cfg.plant.substeps as f64,
                grid: None,
                sample_x: cfg.plant.initial_state.clone(),
                sampled_at: None,
            },
            noise: SensorNoise {
                dists,
                rng: ChaCha8Rng::seed_from_u64(cfg.plant.noise_seed),
            },
            out,
            clock,
            awaiting: None,
            counts: PlantRun::default(),
            warned: 0,
            period_s,
            speed: if opts.clock && opts.speed > 0.0 {
                opts.speed
            } else {
                1.0
            },
            lockstep: opts.lockstep,
            sim_duration: opts.duration.map(|d| d.as_secs_f64()),
            watch: CommandWatch {
                timeout: (cfg.plant.command_timeout_s > 0.0 && !simulated)
                    .then(|| Duration::from_secs_f64(cfg.plant.command_timeout_s)),
                last: None,
                safe: {
                    let mut u = vec![0.0; m];
                    let c = &cfg.controller;
                    crate::newton::InputBox::new(c.u_min.clone(), c.u_max.clone())
                        .safe_zero(&mut u);
                    u
                },
                timed_out: false,
            },
        }
    }

    /// Wall time: no command for the timeout, so the input becomes the safe one, from the
    /// instant the timeout ran out.
    fn check_command_timeout(&mut self, now: Instant) {
        let w = &mut self.watch;
        let (Some(timeout), Some(last)) = (w.timeout, w.last) else {
            return;
        };
        if w.timed_out || now - last < timeout {
            return;
        }
        w.timed_out = true;
        self.sim.advance_to(last + timeout);
        self.sim.u.copy_from_slice(&w.safe);
        self.counts.command_timeouts += 1;
        warn!(node = %self.name, timeout_s = timeout.as_secs_f64(), safe = ?w.safe,
            "no command for plant.command_timeout_s: the safe input is applied");
    }

    /// Simulated time (s) with `clock`.
    fn t_sim(&self) -> f64 {
        self.clock.ros_now().unwrap_or(0.0)
    }

    /// A tick: with `clock`, one exact period of simulated time (`/clock` first, then the
    /// state), or in lockstep nothing until the last state's command is in; on wall time, the
    /// state at the tick's own deadline.
    fn on_tick(&mut self, deadline: Instant, par: &mut PlantParams) -> Flow {
        if self.out.clock_pub.is_none() {
            // the state at the tick's own time: samples on an exact grid, as from a sensor
            // with its own clock, whatever the wake-up latency
            let now = Instant::now();
            let at = deadline.min(now);
            self.check_command_timeout(at);
            self.apply_due(par, (at - self.start).as_secs_f64());
            self.sim.sample(at);
            if self
                .sim
                .grid
                .is_some_and(|(_, p)| !in_time(deadline, now, p))
            {
                self.counts.late_samples += 1;
                return Flow::Continue;
            }
            self.publish_state();
            return Flow::Continue;
        }
        if self.lockstep && self.awaiting.is_some() {
            self.repeat_if_unanswered();
            return Flow::Continue;
        }
        let t_sim = self.t_sim();
        if self.sim_duration.is_some_and(|d| t_sim >= d - 1e-9) {
            return Flow::Stop;
        }
        // a change due now acts on the step from now on
        self.apply_due(par, t_sim);
        if self.counts.published > 0 {
            let period_s = self.period_s;
            self.sim.step_period(period_s);
            self.clock.set_ros_time(t_sim + period_s);
        }
        self.publish_clock();
        self.publish_state();
        self.awaiting = Some(Instant::now());
        Flow::Continue
    }

    /// Parameter requests, answered between steps; an accepted set changes the plant now.
    fn on_param_requests(&mut self, par: &mut PlantParams) {
        let stamp = self.clock.stamp_ns();
        let mut events = Vec::new();
        let new = par
            .srv
            .poll_with(&mut par.store, stamp, |e| events.push(e.clone()));
        for e in &events {
            self.record_event(e);
        }
        if let Some(cfg) = new {
            let at = (self.out.clock_pub.is_none()).then(Instant::now);
            self.swap_plant(&cfg, at, &events, "ros2 param set");
        }
    }

    /// The scheduled changes due at `t` (s of the plant's time): each through the parameter
    /// store, as a runtime set, published and recorded.
    fn apply_due(&mut self, par: &mut PlantParams, t: f64) {
        while let Some(c) = par.schedule.due(t) {
            self.apply_change(par, &c);
        }
    }

    fn apply_change(&mut self, par: &mut PlantParams, c: &PlantChange) {
        match par.store.set(&[c.parameter()]) {
            Ok(cfg) => {
                let stamp = self.clock.stamp_ns();
                let event =
                    par.srv
                        .publish_event(&par.store, &[], std::slice::from_ref(&c.key), stamp);
                self.record_event(&event);
                // on wall time the old plant runs up to the change's own instant
                let at = (self.out.clock_pub.is_none())
                    .then(|| self.start + Duration::from_secs_f64(c.at_s));
                self.swap_plant(&cfg, at, std::slice::from_ref(&event), "--change");
            }
            Err(e) => {
                warn!(node = %self.name, change = %c.text, error = %e, "scheduled change refused")
            }
        }
    }

    /// Rebuild the plant from `cfg` and use it from now on (on wall time after integrating
    /// up to `at` with the old one); one log line naming the changed parameters.
    fn swap_plant(
        &mut self,
        cfg: &Config,
        at: Option<Instant>,
        events: &[ros2_client::parameters::raw::ParameterEvent],
        source: &str,
    ) {
        if let Some(at) = at {
            self.sim.advance_to(at);
        }
        self.sim.plant = cfg.plant.build();
        self.counts.parameter_changes += 1;
        let changed: Vec<String> = events
            .iter()
            .flat_map(|e| &e.changed_parameters)
            .map(|p| format!("{}={}", p.name, super::params::show(&p.value)))
            .collect();
        let t = match self.out.clock_pub {
            Some(_) => self.t_sim(),
            None => (at.unwrap_or_else(Instant::now) - self.start).as_secs_f64(),
        };
        info!(node = %self.name, t, source, changed = %changed.join(", "), "plant changed");
    }

    /// Record a parameter event on `/parameter_events`.
    fn record_event(&mut self, e: &ros2_client::parameters::raw::ParameterEvent) {
        if self.out.tap.active() {
            let (now, publish) = self.clock.record_times(Sent::Now);
            self.out.tap.record(REC_PARAM_EVENTS, now, publish, e);
        }
    }

    /// Lockstep: no step until the command for the last state is here; say the last state
    /// again now and then: every 100 ms until a controller has answered once (discovery),
    /// then only after 2 s (the state is reliable; a repeat whose original command is merely
    /// late would be answered twice, and the second answer taken for the next state).
    fn repeat_if_unanswered(&mut self) {
        let Some(since) = self.awaiting else { return };
        let repeat = if self.counts.commands == 0 { 100 } else { 2000 };
        if since.elapsed() > Duration::from_millis(repeat) {
            self.publish_clock();
            self.publish_state_only();
            self.awaiting = Some(Instant::now());
        }
    }

    /// Publish `/clock` at the simulated time.
    fn publish_clock(&mut self) {
        if let Some(cp) = self.out.clock_pub.as_ref() {
            let _ = cp.publish(clock_msg(self.t_sim()));
        }
    }

    /// Publish (and record) the state with sensor noise, then the true state of the same
    /// instant (not on lockstep repeats: those only recover a lost command).
    fn publish_state(&mut self) {
        self.publish_state_only();
        let out = &mut self.out;
        out.true_msg.data.copy_from_slice(&self.sim.sample_x);
        if out.tap.active() {
            let (now, publish) = self.clock.record_times(Sent::Now);
            out.tap.record(REC_TRUE_STATE, now, publish, &out.true_msg);
        }
        if let Err(e) = out.true_pub.publish(out.true_msg.clone()) {
            warn!(node = %self.name, error = ?e, "true_state publish failed");
        }
    }

    /// Publish (and record) the state with sensor noise, as the `io.state` message stamped
    /// with the node's time.
    fn publish_state_only(&mut self) {
        let out = &mut self.out;
        for (i, v) in out.x.iter_mut().enumerate() {
            let noise = self.noise.dists[i].map(|d| d.sample(&mut self.noise.rng));
            *v = self.sim.sample_x[i] + noise.unwrap_or(0.0);
        }
        let stamp = crate::wire::convert::stamp(self.clock.stamp_ns());
        out.codec.encode(&out.x, stamp, &mut out.msg);
        if out.tap.active() {
            let (now, publish) = self.clock.record_times(Sent::Now);
            out.tap
                .record(REC_STATE, now, publish, &ArrayView::new(&out.x));
        }
        if let Err(e) = out.state_pub.publish(&out.msg) {
            warn!(node = %self.name, error = %e, "state publish failed");
        } else {
            self.counts.published += 1;
        }
    }

    /// A command (or an undecodable one), read by the `io.command` adapter: on wall time the
    /// state is integrated with the old input up to now and the input switches here; refused
    /// commands leave the old input.
    fn on_command<E: std::fmt::Debug>(
        &mut self,
        r: Result<(CommandMsg, MessageInfo), E>,
        codec: &mut CommandCodec,
    ) {
        let now = Instant::now();
        let (msg, info) = match r {
            Ok(ok) => ok,
            Err(e) => {
                self.counts.rejected_commands += 1;
                warn!(node = %self.name, error = ?e, "undecodable command");
                return;
            }
        };
        let passes_through = codec.passes_through();
        let decoded = codec.decode(&msg);
        let tap = &mut self.out.tap;
        if tap.active() {
            let source_ns = info.source_timestamp().map(|ts| ts.to_nanos());
            let (t, sent) = self.clock.record_times(Sent::Source(source_ns));
            // the command as received, or, through a mapping, the input it decodes to
            match (&msg, &decoded) {
                (CommandMsg::Array(a), _) if passes_through => tap.record(REC_COMMAND, t, sent, a),
                (_, Ok(u)) => tap.record(REC_COMMAND, t, sent, &ArrayView::new(u)),
                _ => {}
            };
        }
        match decoded {
            Ok(u) => {
                if self.out.clock_pub.is_none() {
                    self.sim.advance_to(now);
                }
                self.awaiting = None;
                self.sim.u.copy_from_slice(u);
                self.counts.commands += 1;
                self.watch.last = Some(now);
                if std::mem::take(&mut self.watch.timed_out) {
                    info!(node = %self.name, "commands again: the safe input is released");
                }
            }
            Err(e) => {
                self.counts.rejected_commands += 1;
                self.warned += 1;
                if self.warned <= 10 || self.warned.is_multiple_of(100) {
                    warn!(node = %self.name, "{e}; the old input is held");
                }
            }
        }
    }

    /// A `reset_state` request; the reply.
    fn on_reset(&mut self, req: &ResetStateRequest) -> ResetStateResponse {
        let n = self.sim.x.len();
        let reply = |success: bool, message: String| ResetStateResponse { success, message };
        if req.state.len() != n {
            reply(false, format!("needs {n} values, got {}", req.state.len()))
        } else if !req.state.iter().all(|v| v.is_finite()) {
            reply(false, "non-finite state".into())
        } else {
            // the next state goes out on the regular tick grid (integrated from here), so
            // every sampling interval stays one period
            self.sim.reset(&req.state, Instant::now());
            self.counts.resets += 1;
            reply(true, "ok".into())
        }
    }

    /// The run is over: finish the recording; the counts.
    fn finish(mut self) -> PlantRun {
        let name = &self.name;
        self.counts.state = self.sim.x.clone();
        self.out.tap.live = None;
        if let Some(r) = self.out.tap.recorder.take() {
            let st = r.finish();
            match &st.error {
                Some(e) => warn!(node = %name, path = %st.path, error = %e, "recording failed"),
                None => {
                    info!(node = %name, path = %st.path, messages = st.messages.values().sum::<u64>(), dropped = st.dropped, "recording finished")
                }
            }
        }
        let out = &self.counts;
        info!(node = %name, published = out.published, commands = out.commands, resets = out.resets, late_samples = out.late_samples, command_timeouts = out.command_timeouts, "plant stopped");
        self.counts
    }
}

/// Whether a sample due at `deadline` and handled at `now` still goes out: at most a quarter
/// of the period late. A state carries no stamp of its own (`Float64MultiArray`): its sample
/// time is its DDS source timestamp, its send time. After a stall of the plant's loop the
/// ticker hands over the newest deadline, handled late, and the next one on time, so two
/// states went out a millisecond or two apart, one period apart in truth; the controller's
/// pairing took them as one sample (closer than half a period) and paired the late one with
/// the next as one period, two in truth (seen after a 48 ms stall: the two 1.8 ms apart, and
/// tracking 100x worse for the 7 s after it). Not sending a late sample makes it a hole, which the pairing
/// handles, as a sensor driver drops a reading it missed the deadline of.
fn in_time(deadline: Instant, now: Instant, period: Duration) -> bool {
    now.saturating_duration_since(deadline) <= period / 4
}

/// The simulation on wall time or simulated time.
///
/// On wall time the state is sampled on the ticker's grid (`start + k period`), but a command
/// or a parameter change handled after a grid instant and before that instant's tick (the
/// loop or its ticker thread woke late; the controller's command lands just before the
/// sampling instant whenever the two nodes' periods are in that phase) integrates past it.
/// So an integration that crosses a grid instant keeps the state at that instant, and the
/// tick publishes it: the sample is taken where a sensor with its own clock would take it,
/// not up to a wake-up latency late (measured under load before this: samples a few tenths
/// of a millisecond late, one-step residuals of the kinematic state 2000x their level).
struct Sim {
    plant: Arc<dyn Plant>,
    rk: Rk4,
    x: Vec<f64>,
    u: Vec<f64>,
    t_last: Instant,
    h_max: f64,
    /// Wall time: the sampling grid (its origin and period).
    grid: Option<(Instant, Duration)>,
    /// The state to publish: at the newest grid instant integrated past ([`Self::sample`]).
    sample_x: Vec<f64>,
    /// The instant `sample_x` is at, if an integration went past it.
    sampled_at: Option<Instant>,
}

impl Sim {
    fn step_period(&mut self, period_s: f64) {
        let steps = ((period_s / self.h_max).round() as usize).max(1);
        self.rk
            .advance(self.plant.as_ref(), &mut self.x, &self.u, period_s, steps);
        self.sample_x.copy_from_slice(&self.x);
    }

    /// Integrate with the input held up to `now`, keeping the state at the last grid instant
    /// on the way.
    fn advance_to(&mut self, now: Instant) {
        if let Some(at) = self.grid_point_before(now) {
            self.integrate_to(at);
            self.sample_x.copy_from_slice(&self.x);
            self.sampled_at = Some(at);
        }
        self.integrate_to(now);
    }

    /// The newest grid instant strictly between the last integrated time and `now`.
    fn grid_point_before(&self, now: Instant) -> Option<Instant> {
        let (origin, period) = self.grid?;
        if now <= self.t_last || now <= origin || period.is_zero() {
            return None;
        }
        let k = ((now - origin).as_nanos() - 1) / period.as_nanos();
        let at = origin + period * u32::try_from(k).ok()?;
        (at > self.t_last).then_some(at)
    }

    fn integrate_to(&mut self, now: Instant) {
        if now <= self.t_last {
            return;
        }
        let d = (now - self.t_last).as_secs_f64();
        let steps = ((d / self.h_max).ceil() as usize).max(1);
        self.rk
            .advance(self.plant.as_ref(), &mut self.x, &self.u, d, steps);
        self.t_last = now;
    }

    /// Make `sample_x` the state at `at` (a grid instant): the state kept when an
    /// integration went past it, else the state integrated up to it. Returns whether it
    /// was kept from before (the simulation is then already past `at`).
    fn sample(&mut self, at: Instant) -> bool {
        if self.sampled_at == Some(at) && self.t_last > at {
            return true;
        }
        self.integrate_to(at);
        self.sample_x.copy_from_slice(&self.x);
        self.sampled_at = None;
        false
    }

    /// Set the state now (a reset): the next sample is integrated from it.
    fn reset(&mut self, x: &[f64], now: Instant) {
        self.x.copy_from_slice(x);
        self.sample_x.copy_from_slice(x);
        self.t_last = now;
        self.sampled_at = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::VanDerPol;

    fn sim(start: Instant, period: Duration) -> Sim {
        Sim {
            plant: Arc::new(VanDerPol::default()),
            rk: Rk4::new(2),
            x: vec![0.5, 0.4],
            u: vec![0.8],
            t_last: start,
            h_max: 0.0025,
            grid: Some((start, period)),
            sample_x: vec![0.5, 0.4],
            sampled_at: None,
        }
    }

    /// A command handled 0.3 ms after a sampling instant, before that instant's tick: the
    /// tick publishes the state at the instant, the same as with the command before it.
    #[test]
    fn a_late_command_does_not_move_the_sample_off_the_grid() {
        let (t0, p) = (Instant::now(), Duration::from_millis(10));
        let late = Duration::from_micros(300);
        let mut on_time = sim(t0, p);
        assert!(!on_time.sample(t0 + p));
        let expected = on_time.sample_x.clone();

        let mut s = sim(t0, p);
        s.advance_to(t0 + p + late); // the command
        s.u[0] = -3.0;
        assert!(s.sample(t0 + p), "the state at the instant was kept");
        assert_eq!(s.sample_x, expected);
        // and the next sample integrates on from where the command left it
        assert!(!s.sample(t0 + 2 * p));
        let mut direct = sim(t0, p);
        direct.integrate_to(t0 + p + late);
        direct.u[0] = -3.0;
        direct.integrate_to(t0 + 2 * p);
        // (RK4 over other sub-steps: equal to rounding)
        for (a, b) in s.sample_x.iter().zip(&direct.x) {
            assert!((a - b).abs() < 1e-12, "{:?} vs {:?}", s.sample_x, direct.x);
        }
    }

    #[test]
    fn a_sample_more_than_a_quarter_period_late_is_not_sent() {
        let (t0, p) = (Instant::now(), Duration::from_millis(10));
        assert!(in_time(t0, t0, p));
        assert!(in_time(t0, t0 + Duration::from_micros(2500), p));
        assert!(!in_time(t0, t0 + Duration::from_micros(2600), p));
        // a tick taken early (never, from the ticker) is in time
        assert!(in_time(t0 + p, t0, p));
    }

    /// Without the kept state the sample is the late one (what the test above would see):
    /// the instant's state differs from the state 0.3 ms later by about x2 * 0.3 ms.
    #[test]
    fn commands_before_the_instant_and_grid_free_runs_keep_nothing() {
        let (t0, p) = (Instant::now(), Duration::from_millis(10));
        let mut s = sim(t0, p);
        s.advance_to(t0 + p - Duration::from_micros(300));
        assert_eq!(s.sampled_at, None);
        assert!(!s.sample(t0 + p));
        let mut free = sim(t0, p);
        free.grid = None;
        free.advance_to(t0 + p + Duration::from_micros(300));
        assert_eq!(free.sampled_at, None);
        assert!(!free.sample(t0 + p));
        let moved = (free.sample_x[0] - s.sample_x[0]).abs();
        assert!(moved > 0.5 * 0.4 * 3e-4, "{moved}");
    }
}
