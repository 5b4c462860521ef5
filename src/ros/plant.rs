//! The plant node: integrates a plant in wall time and publishes its state.
//!
//! Zero-order hold is done in continuous time: when a command arrives at wall time tau, the
//! state is integrated with the old input up to tau and the input switches there; at each tick
//! the state is integrated up to the tick and published. So a controller sees a real plant with
//! real delays, not a lock-stepped simulation. RK4 steps are at most `period / substeps` long.

use super::msgs::{self, *};
use super::qos;
use super::ticker::Ticker;
use super::RosError;
use crate::config::Config;
use crate::plant::{Plant, Rk4};
use futures::StreamExt;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use ros2_client::{Context, Node, NodeName, NodeOptions, Publisher, Server, Subscription};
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
    /// Final state.
    pub state: Vec<f64>,
}

/// A plant node ready to run.
pub struct PlantNode {
    node: Node,
    plant: Arc<dyn Plant>,
    cfg: Config,
    opts: PlantOptions,
    state_pub: Publisher<Float64MultiArray>,
    command_sub: Subscription<Float64MultiArray>,
    reset_server: Server<ResetStateRequest, ResetStateResponse>,
    clock_pub: Option<Publisher<Clock>>,
    param_srv: super::params::ParamServices,
    recorder: Option<crate::record::Recorder>,
}

impl PlantNode {
    /// Create the node and its endpoints.
    pub fn new(ctx: &Context, cfg: &Config, opts: PlantOptions) -> Result<Self, RosError> {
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
        let arr = msgs::types::float64_multi_array();
        let sq = qos::state_publisher(&cfg.qos.state);
        let t = node.create_topic(&names.name("state")?, arr.clone(), &sq)?;
        let state_pub = node.create_publisher(&t, Some(sq.clone()))?;
        let cq = qos::command_subscription(&cfg.qos.command);
        let t = node.create_topic(&names.name("command")?, arr, &cq)?;
        let command_sub = node.create_subscription(&t, Some(cq))?;
        let reset_server = node.create_server(
            super::controller::mapping(cfg.controller.service_mapping),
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
        let param_srv = super::params::ParamServices::new(
            ctx,
            &mut node,
            &names,
            super::controller::mapping(cfg.controller.service_mapping),
        )?;
        let recorder = match &opts.record {
            Some(path) => {
                use crate::record::{ChannelSpec, MsgType};
                let channels = vec![
                    ChannelSpec {
                        topic: names.resolve("state"),
                        msg: MsgType::Float64MultiArray,
                        qos: qos::describe(&sq),
                    },
                    ChannelSpec {
                        topic: names.resolve("command"),
                        msg: MsgType::Float64MultiArray,
                        // as knr controller offers it
                        qos: qos::describe(&qos::command_publisher(&Default::default())),
                    },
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
        Ok(Self {
            recorder,
            param_srv,
            clock_pub,
            node,
            plant: cfg.plant.build(),
            cfg: cfg.clone(),
            opts,
            state_pub,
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
            state_pub,
            command_sub,
            reset_server,
            clock_pub,
            param_srv,
            recorder,
        } = self;
        let mut params = super::params::Params::read_only(&cfg);
        // with --clock the plant's time starts at 0
        param_srv.announce(
            &params,
            if clock_pub.is_some() {
                0
            } else {
                super::system_time_ns()
            },
        );
        let name = node.fully_qualified_name();
        let (n, m) = (cfg.plant.n(), cfg.plant.m());
        let period_s = 1.0 / cfg.plant.rate_hz;
        let period = Duration::from_secs_f64(period_s);
        let h_max = period_s / cfg.plant.substeps as f64;
        let start = Instant::now();
        let speed = if opts.clock && opts.speed > 0.0 {
            opts.speed
        } else {
            1.0
        };
        let mut ticker = Ticker::start(start, period.div_f64(speed), cfg.controller.rt_priority);
        let mut t_sim = 0.0f64;
        let mut awaiting: Option<Instant> = None;
        if cfg.controller.rt_priority > 0 {
            if let Err(e) = super::ticker::set_realtime(cfg.controller.rt_priority) {
                warn!(node = %name, error = %e, "SCHED_FIFO refused; running with the normal policy");
            }
        }
        let end = start
            + opts
                .duration
                .map(|d| d.div_f64(speed))
                .unwrap_or(Duration::from_secs(u32::MAX as u64));
        let end_sleep = tokio::time::sleep_until(tokio::time::Instant::from_std(end));
        let mut sim = Sim {
            plant,
            rk: Rk4::new(n),
            x: cfg.plant.initial_state.clone(),
            u: vec![0.0; m],
            t_last: start,
            h_max,
        };
        let noise: Vec<Option<Normal<f64>>> = cfg
            .plant
            .noise_std
            .iter()
            .map(|&s| (s > 0.0).then(|| Normal::new(0.0, s).expect("validated std")))
            .collect();
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.plant.noise_seed);
        let mut out = PlantRun::default();
        let mut msg = Float64MultiArray {
            layout: Default::default(),
            data: vec![0.0; n],
        };
        let mut rec = recorder;
        // log times of a recording: simulated time with --clock, else the system clock
        let sim_clock = clock_pub.is_some();
        let rec_ns = move |t_sim: f64| -> u64 {
            if sim_clock {
                (t_sim * 1e9).round().max(0.0) as u64
            } else {
                super::system_time_ns().max(0) as u64
            }
        };
        let mut publish = |x: &[f64],
                           out: &mut PlantRun,
                           rng: &mut ChaCha8Rng,
                           rec: &mut Option<crate::record::Recorder>,
                           t_sim: f64| {
            for i in 0..n {
                msg.data[i] = x[i] + noise[i].map(|d| d.sample(rng)).unwrap_or(0.0);
            }
            if let Some(r) = rec.as_mut() {
                let now = rec_ns(t_sim);
                r.record(crate::record::ChannelId(0), now, now, &msg);
            }
            if let Err(e) = state_pub.publish(msg.clone()) {
                warn!(node = %name, error = ?e, "state publish failed");
            } else {
                out.published += 1;
            }
        };
        let commands = command_sub.async_stream();
        let requests = reset_server.receive_request_stream();
        futures::pin_mut!(commands, requests, stop, end_sleep);
        info!(node = %name, model = ?cfg.plant.model, rate_hz = cfg.plant.rate_hz, "plant running");
        let mut warned = 0u64;
        loop {
            tokio::select! {
                biased;
                _ = &mut stop => break,
                // with --clock the duration is simulated time (checked at each step below)
                _ = &mut end_sleep, if !opts.clock => break,
                Some(deadline) = ticker.tick() => {
                    // parameter requests (all read-only on the plant), answered between ticks
                    let stamp = if clock_pub.is_some() { (t_sim * 1e9).round() as i64 } else { super::system_time_ns() };
                    let _ = param_srv.poll(&mut params, stamp);
                    if let Some(cp) = clock_pub.as_ref() {
                        if opts.lockstep {
                            if let Some(since) = awaiting {
                                // lockstep: no step until the command for the last state is
                                // here; say the last state again now and then: every 100 ms
                                // until a controller has answered once (discovery), then only
                                // after 2 s (the state is reliable; a repeat whose original
                                // command is merely late would be answered twice, and the
                                // second answer taken for the next state)
                                let repeat = if out.commands == 0 { 100 } else { 2000 };
                                if since.elapsed() > Duration::from_millis(repeat) {
                                    let ns = (t_sim * 1e9).round() as i64;
                                    let _ = cp.publish(Clock { clock: Time { sec: (ns / 1_000_000_000) as i32, nanosec: (ns % 1_000_000_000) as u32 } });
                                    publish(&sim.x, &mut out, &mut rng, &mut rec, t_sim);
                                    awaiting = Some(Instant::now());
                                }
                                continue;
                            }
                        }
                        if opts.duration.is_some_and(|d| t_sim >= d.as_secs_f64() - 1e-9) {
                            break;
                        }
                        // simulated time: one exact period per tick, /clock first, then the state
                        if out.published > 0 {
                            sim.step_period(period_s);
                            t_sim += period_s;
                        }
                        let ns = (t_sim * 1e9).round() as i64;
                        let _ = cp.publish(Clock { clock: Time { sec: (ns / 1_000_000_000) as i32, nanosec: (ns % 1_000_000_000) as u32 } });
                    } else {
                        // the state at the tick's own time: samples on an exact grid, as from
                        // a sensor with its own clock, whatever the wake-up latency
                        sim.advance_to(deadline.min(Instant::now()));
                    }
                    publish(&sim.x, &mut out, &mut rng, &mut rec, t_sim);
                    if clock_pub.is_some() {
                        awaiting = Some(Instant::now());
                    }
                }
                Some(r) = commands.next() => {
                    let now = Instant::now();
                    if let (Some(rc), Ok((c, info))) = (rec.as_mut(), &r) {
                        let t = rec_ns(t_sim);
                        let sent = match info.source_timestamp() {
                            Some(ts) if !sim_clock => ts.to_nanos().max(0) as u64,
                            _ => t,
                        };
                        rc.record(crate::record::ChannelId(1), t, sent, c);
                    }
                    match r {
                        Ok((c, _)) if c.data.len() == m && c.data.iter().all(|v| v.is_finite()) => {
                            if clock_pub.is_none() {
                                sim.advance_to(now);
                            }
                            awaiting = None;
                            sim.u.copy_from_slice(&c.data);
                            out.commands += 1;
                        }
                        Ok((c, _)) => {
                            out.rejected_commands += 1;
                            warned += 1;
                            if warned <= 10 || warned % 100 == 0 {
                                warn!(node = %name, data = ?c.data, "command refused: needs {m} finite values; the old input is held");
                            }
                        }
                        Err(e) => {
                            out.rejected_commands += 1;
                            warn!(node = %name, error = ?e, "undecodable command");
                        }
                    }
                }
                Some(r) = requests.next() => {
                    match r {
                        Ok((id, req)) => {
                            let resp = if req.state.len() != n {
                                ResetStateResponse { success: false, message: format!("needs {n} values, got {}", req.state.len()) }
                            } else if !req.state.iter().all(|v| v.is_finite()) {
                                ResetStateResponse { success: false, message: "non-finite state".into() }
                            } else {
                                // the next state goes out on the regular tick grid (integrated
                                // from here), so every sampling interval stays one period
                                sim.x.copy_from_slice(&req.state);
                                sim.t_last = Instant::now();
                                out.resets += 1;
                                ResetStateResponse { success: true, message: "ok".into() }
                            };
                            if let Err(e) = reset_server.async_send_response(id, resp).await {
                                warn!(node = %name, error = ?e, "reset_state reply failed");
                            }
                        }
                        Err(e) => warn!(node = %name, error = ?e, "bad reset_state request"),
                    }
                }
            }
        }
        out.state = sim.x.clone();
        if let Some(r) = rec.take() {
            let st = r.finish();
            match &st.error {
                Some(e) => warn!(node = %name, path = %st.path, error = %e, "recording failed"),
                None => {
                    info!(node = %name, path = %st.path, messages = st.messages.values().sum::<u64>(), dropped = st.dropped, "recording finished")
                }
            }
        }
        info!(node = %name, published = out.published, commands = out.commands, resets = out.resets, "plant stopped");
        out
    }
}

struct Sim {
    plant: Arc<dyn Plant>,
    rk: Rk4,
    x: Vec<f64>,
    u: Vec<f64>,
    t_last: Instant,
    h_max: f64,
}

impl Sim {
    fn step_period(&mut self, period_s: f64) {
        let steps = ((period_s / self.h_max).round() as usize).max(1);
        self.rk
            .advance(self.plant.as_ref(), &mut self.x, &self.u, period_s, steps);
    }

    fn advance_to(&mut self, now: Instant) {
        if now <= self.t_last {
            return;
        }
        let d = (now - self.t_last).as_secs_f64();
        let steps = ((d / self.h_max).ceil() as usize).max(1);
        self.rk
            .advance(self.plant.as_ref(), &mut self.x, &self.u, d, steps);
        self.t_last = now;
    }
}
