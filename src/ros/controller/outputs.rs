//! What the controller sends: `command`, `status`, `model` and `/diagnostics`, each also
//! recorded with `--record`, and the console progress line.
//!
//! Why together: every message we publish is stamped by the node's clock, counted, and recorded
//! with the same log-time rules; the command and status messages are kept here and refilled in
//! place each tick, so publishing them does not build new buffers.

use super::super::clock::{NodeClock, Sent};
use super::super::msgs::{self, *};
use super::super::{convert, qos, RosError};
use super::{ControllerOptions, REC_COMMAND, REC_DIAGNOSTICS, REC_MODEL, REC_STATUS};
use crate::config::Config;
use crate::koopman::KoopmanModel;
use crate::online::{OnlineController, Phase};
use crate::record::ChannelId;
use crate::ros::io::CommandPub;
use crate::ros::live::{LiveView, Tap};
use crate::ros::summary::Published;
use crate::stats::LoopStats;
use crate::wire::adapt::{CommandCodec, CommandMsg};
use crate::wire::ArrayView;
use ros2_client::{Node, Publisher, QosProfile};
use tracing::{debug, warn};

/// The controller's publishers, its recording, and the messages it refills.
pub(super) struct Outputs {
    /// `io.command`: of the configured type.
    command_pub: CommandPub,
    status_pub: Publisher<Shared<ControllerStatus>>,
    model_pub: Publisher<KoopmanModelMsg>,
    diagnostics_pub: Publisher<DiagnosticArray>,
    /// `--record` and `--foxglove`.
    tap: Tap,
    /// Messages published per topic.
    pub published: Published,
    /// The command vector, refilled each tick.
    pub cmd: Vec<f64>,
    /// Its `io.command` encoder and message.
    cmd_codec: CommandCodec,
    cmd_msg: CommandMsg,
    /// The status, refilled each time it is sent.
    status: Shared<ControllerStatus>,
}

/// The offered QoS of each published topic (for the recording's channel list).
pub(super) struct OfferedQos {
    pub command: QosProfile,
    pub status: QosProfile,
    pub model: QosProfile,
    pub diagnostics: QosProfile,
}

impl Outputs {
    /// Create the publishers; the recording is added with [`Self::with_recorder`].
    pub(super) fn new(
        node: &mut Node,
        names: &super::super::args::Names,
        cfg: &Config,
    ) -> Result<(Self, OfferedQos), RosError> {
        let q = &cfg.qos;
        let io = &cfg.io.command;
        let qos_of = |base, rel: &str| {
            cfg.qos_for(
                base,
                &names.resolve(rel),
                crate::config::Endpoint::Publisher,
            )
        };
        let cmd_qos = qos::command_publisher(&qos_of(&q.command, &io.topic));
        let command_pub = CommandPub::new(node, io.r#type, &names.name(&io.topic)?, &cmd_qos)?;
        let cmd_codec = CommandCodec::new(io, cfg.plant.m());
        let sq = qos::status_publisher(&qos_of(&q.status, "status"));
        let t = node.create_topic(
            &names.name("status")?,
            msgs::types::controller_status(),
            &sq,
        )?;
        let status_pub = node.create_publisher(&t, Some(sq.clone()))?;
        let mq = qos::model_publisher(&qos_of(&q.model, "model"));
        let t = node.create_topic(&names.name("model")?, msgs::types::koopman_model(), &mq)?;
        let model_pub = node.create_publisher(&t, Some(mq.clone()))?;
        let dq = qos::diagnostics_publisher(&qos_of(&q.diagnostics, "/diagnostics"));
        let t = node.create_topic(
            &names.name("/diagnostics")?,
            msgs::types::diagnostic_array(),
            &dq,
        )?;
        let diagnostics_pub = node.create_publisher(&t, Some(dq.clone()))?;
        let out = Self {
            command_pub,
            status_pub,
            model_pub,
            diagnostics_pub,
            tap: Tap::default(),
            published: Published::default(),
            cmd: vec![0.0; cfg.plant.m()],
            cmd_msg: cmd_codec.message(),
            cmd_codec,
            status: Shared::default(),
        };
        let offered = OfferedQos {
            command: cmd_qos,
            status: sq,
            model: mq,
            diagnostics: dq,
        };
        Ok((out, offered))
    }

    /// Start recording into `opts.record` and serving the live view at `opts.foxglove`, each if
    /// set: every topic of the node.
    pub(super) fn with_taps(
        mut self,
        node: &Node,
        names: &super::super::args::Names,
        cfg: &Config,
        opts: &ControllerOptions,
        offered: &OfferedQos,
    ) -> Result<Self, RosError> {
        if opts.record.is_none() && opts.foxglove.is_none() {
            return Ok(self);
        }
        use crate::record::{ChannelSpec, MsgType};
        let spec = |rel: &str, msg, q: &QosProfile| ChannelSpec {
            topic: names.resolve(rel),
            msg,
            qos: qos::describe(q),
        };
        let none = crate::config::QosOverride::default();
        // in the order of the REC_* ids; state and reference as their usual publishers offer
        // them (knr plant, `ros2 topic pub`: Jazzy's reliable, volatile, depth 10)
        let channels = vec![
            spec(
                "state",
                MsgType::Float64MultiArray,
                &qos::state_publisher(&none),
            ),
            spec(
                "reference",
                MsgType::Float64MultiArray,
                &qos::reference_subscription(&none),
            ),
            spec("command", MsgType::Float64MultiArray, &offered.command),
            spec("status", MsgType::ControllerStatus, &offered.status),
            spec("model", MsgType::KoopmanModel, &offered.model),
            spec(
                "/diagnostics",
                MsgType::DiagnosticArray,
                &offered.diagnostics,
            ),
            spec(
                "true_state",
                MsgType::Float64MultiArray,
                &qos::state_publisher(&none),
            ),
        ];
        if let Some(addr) = opts.foxglove {
            let live = LiveView::start(addr, &node.fully_qualified_name(), &channels)?;
            self.tap.live = Some(live);
        }
        if let Some(path) = &opts.record {
            self.tap.recorder = Some(super::super::start_recording(
                path,
                cfg,
                &node.fully_qualified_name(),
                channels,
                opts.record_split,
            )?);
        }
        Ok(self)
    }

    /// The live view's `ws://` address, when serving one.
    pub(super) fn live_url(&self) -> Option<String> {
        self.tap.live.as_ref().map(LiveView::url)
    }

    /// Record `msg` if recording (reads no clock otherwise).
    pub(super) fn record<T: serde::Serialize>(
        &mut self,
        clock: &NodeClock,
        ch: ChannelId,
        sent: Sent,
        msg: &T,
    ) {
        if self.tap.active() {
            let (now, publish) = clock.record_times(sent);
            self.tap.record(ch, now, publish, msg);
        }
    }

    /// Publish the command held in [`Self::cmd`] as the `io.command` message (and record the
    /// vector).
    pub(super) fn send_command(&mut self, clock: &NodeClock) -> Result<(), String> {
        let stamp = convert::stamp(clock.stamp_ns());
        self.cmd_codec.encode(&self.cmd, stamp, &mut self.cmd_msg);
        let r = self.command_pub.publish(&self.cmd_msg);
        if r.is_ok() {
            self.published.command += 1;
        }
        if self.tap.active() {
            let (now, publish) = clock.record_times(Sent::Now);
            self.tap
                .record(REC_COMMAND, now, publish, &ArrayView::new(&self.cmd));
        }
        r
    }

    /// Publish the safe command (the controller's: zero clipped into the input box in force).
    pub(super) fn send_safe(&mut self, clock: &NodeClock, safe: &[f64]) -> Result<(), String> {
        self.cmd.copy_from_slice(safe);
        self.send_command(clock)
    }

    /// Publish a model (latched) and record it.
    pub(super) fn send_model(&mut self, clock: &NodeClock, model: &KoopmanModel, version: u32) {
        let msg = convert::model_msg(model, version, convert::stamp(clock.stamp_ns()));
        self.record(
            clock,
            REC_MODEL,
            Sent::Stamp(stamp_ns(&msg.header.stamp)),
            &msg,
        );
        match self.model_pub.publish(msg) {
            Ok(()) => self.published.model += 1,
            Err(e) => warn!(error = ?e, "model publish failed"),
        }
    }

    /// Refill and publish the status (and record it).
    pub(super) fn send_status(
        &mut self,
        clock: &NodeClock,
        core: &OnlineController,
        stats: &LoopStats,
        compute_s: f64,
    ) {
        let status = self.status.make_mut();
        fill_status(status, core, stats, compute_s);
        status.header.stamp = convert::stamp(clock.stamp_ns());
        if self.tap.active() {
            let (now, publish) = clock.record_times(Sent::Stamp(stamp_ns(&status.header.stamp)));
            self.tap.record(REC_STATUS, now, publish, &*self.status.0);
        }
        match self.status_pub.publish(self.status.clone()) {
            Ok(()) => self.published.status += 1,
            Err(e) => debug!(error = ?e, "status publish failed"),
        }
    }

    /// Publish the diagnostics of node `name` (and record them).
    pub(super) fn send_diagnostics(
        &mut self,
        clock: &NodeClock,
        core: &OnlineController,
        stats: &LoopStats,
        name: &str,
    ) {
        let msg = diagnostics(core, stats, name, convert::stamp(clock.stamp_ns()));
        self.record(
            clock,
            REC_DIAGNOSTICS,
            Sent::Stamp(stamp_ns(&msg.header.stamp)),
            &msg,
        );
        match self.diagnostics_pub.publish(msg) {
            Ok(()) => self.published.diagnostics += 1,
            Err(e) => debug!(error = ?e, "diagnostics publish failed"),
        }
    }

    /// Finish the recording, if any (its counts), and stop the live view.
    pub(super) fn finish_recording(&mut self) -> Option<crate::record::RecordStats> {
        self.tap.live = None;
        self.tap.recorder.take().map(|r| r.finish())
    }
}

/// A header stamp in ns.
fn stamp_ns(t: &Time) -> u64 {
    (t.sec.max(0) as u64) * 1_000_000_000 + t.nanosec as u64
}

/// Refill `s` from the core's state and last report, in place (no new buffers once sized).
fn fill_status(
    s: &mut ControllerStatus,
    core: &OnlineController,
    stats: &LoopStats,
    compute_s: f64,
) {
    let last = core.last_report();
    s.phase = core.phase() as u8;
    s.state.clear();
    s.state.extend_from_slice(core.state());
    s.output.clear();
    s.output.extend_from_slice(&last.output);
    s.setpoint.clear();
    s.setpoint.extend_from_slice(&last.reference_now);
    s.command.clear();
    s.command.extend_from_slice(core.command());
    s.ticks = core.counters.ticks;
    s.missed_ticks = stats.missed_ticks;
    s.rejected_messages = core.counters.rejected_messages();
    s.state_timeouts = core.counters.state_timeouts;
    s.model_version = core.model_version();
    if let Some(m) = core.model() {
        s.model_condition_number = m.stats.condition_number;
        s.model_spectral_radius = m.stats.spectral_radius;
    }
    s.tick_compute_us = compute_s * 1e6;
    s.changes_detected = core.changes_detected().min(u32::MAX as u64) as u32;
    s.change_statistic = core.change_statistic();
    s.step_status = last.step.map(|st| st as u8).unwrap_or(0);
    s.t_track = last.t_track;
    s.state_age_s = last.state_age_s.unwrap_or(f64::INFINITY);
    s.reference.clear();
    s.reference.extend_from_slice(&last.reference);
    s.prediction.clear();
    s.prediction.extend_from_slice(&last.prediction);
    s.message.clear();
    s.message.push_str(last.message);
}

/// The `/diagnostics` message of node `name`.
fn diagnostics(
    core: &OnlineController,
    st: &LoopStats,
    name: &str,
    stamp: Time,
) -> DiagnosticArray {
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
    DiagnosticArray {
        header: Header {
            stamp,
            frame_id: String::new(),
        },
        status: vec![DiagnosticStatus {
            level,
            name: format!("knr: {name}"),
            message,
            hardware_id: name.to_string(),
            values: diagnostic_values(core, st),
        }],
    }
}

/// The key-value pairs of the diagnostics.
fn diagnostic_values(core: &OnlineController, st: &LoopStats) -> Vec<KeyValue> {
    let kv = |k: &str, v: String| KeyValue {
        key: k.into(),
        value: v,
    };
    let us = |v: f64| format!("{v:.1}");
    let (exec, per) = (st.execution_time.summary(), st.periodicity.summary());
    let mut values = vec![
        kv("phase", format!("{:?}", core.phase())),
        kv("ticks", core.counters.ticks.to_string()),
        kv("missed_ticks", st.missed_ticks.to_string()),
        kv("phase_locked_ticks", st.phase_locked_ticks.to_string()),
        kv(
            "period_jitter_p99_us",
            us(st.period_jitter.quantile_us(0.99)),
        ),
        kv(
            "period_jitter_p999_us",
            us(st.period_jitter.quantile_us(0.999)),
        ),
        kv("period_jitter_max_us", us(st.period_jitter.max_us())),
        kv("overruns", st.overruns.to_string()),
        kv("tick_compute_p99_us", us(st.tick_compute.quantile_us(0.99))),
        kv("execution_time_average_us", us(exec.average)),
        kv(
            "execution_time_standard_deviation_us",
            us(exec.standard_deviation),
        ),
        kv("execution_time_max_us", us(exec.max)),
        kv("periodicity_average_hz", format!("{:.2}", per.average)),
        kv(
            "periodicity_standard_deviation_hz",
            format!("{:.2}", per.standard_deviation),
        ),
        kv("periodicity_min_hz", format!("{:.2}", per.min)),
        kv("periodicity_max_hz", format!("{:.2}", per.max)),
        kv("state_age_p50_us", us(st.state_age.quantile_us(0.5))),
        kv(
            "state_age_s",
            core.last_report()
                .state_age_s
                .map(|a| format!("{a:.4}"))
                .unwrap_or_else(|| "none".into()),
        ),
        kv(
            "rejected_messages",
            core.counters.rejected_messages().to_string(),
        ),
        kv("state_timeouts", core.counters.state_timeouts.to_string()),
        kv("model_version", core.model_version().to_string()),
        kv("fits_accepted", core.counters.fits_accepted.to_string()),
        kv("fits_rejected", core.counters.fits_rejected.to_string()),
        kv("saturated_ticks", core.counters.step_status[1].to_string()),
        kv("buffer_samples", core.buffer_len().to_string()),
        kv("learner", format!("{:?}", core.config().koopman.learner)),
        kv("changes_detected", core.changes_detected().to_string()),
        kv("rollbacks", core.rollbacks().to_string()),
        kv(
            "change_statistic",
            format!("{:.3}", core.change_statistic()),
        ),
    ];
    if let Some(t) = core.change_times().last() {
        values.push(kv("last_change_t", format!("{t:.3}")));
    }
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
    let inputs = core
        .counters
        .rejected
        .pairs()
        .into_iter()
        .map(|(k, n)| (k, n, "rejected_"));
    let notes = core
        .counters
        .inputs
        .pairs()
        .into_iter()
        .map(|(k, n)| (k, n, ""));
    for (key, n, prefix) in inputs.chain(notes) {
        values.push(kv(&format!("{prefix}{key}"), n.to_string()));
    }
    if let Some((lo, hi)) = core.buffer_state_box() {
        values.push(kv("buffer_state_min", format!("{lo:?}")));
        values.push(kv("buffer_state_max", format!("{hi:?}")));
    }
    if let Some(mse) = core.tracking.mse_settled() {
        values.push(kv("tracking_mse_settled", format!("{mse:.3e}")));
    }
    if let Some(f) = core.filter_stats() {
        // the filter is on: its mean normalised innovation squared is n when its noise
        // levels fit the data (far above: the model errs more than filter_process_std says)
        values.push(kv("state_filter", "kalman".into()));
        let nis = f
            .mean_nis()
            .map_or_else(|| "none".into(), |v| format!("{v:.3}"));
        values.push(kv("filter_mean_nis", nis));
    }
    values
}

/// The console progress line at controller time `t`.
pub(super) fn print_progress(core: &OnlineController, t: f64) {
    let fmt = |v: Option<f64>| v.map(|v| format!("{v:.3e}")).unwrap_or_else(|| "-".into());
    let (mse, settled) = (fmt(core.tracking.mse()), fmt(core.tracking.mse_settled()));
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
