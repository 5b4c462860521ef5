//! `knr identify` from a bag: decode the `state`, `command`, `status` and `model` channels
//! into a [`Recording`] and hand it to the numeric core ([`crate::identify`]), which rebuilds
//! the data as the controller built its own and fits. This module only reads: topics, the
//! status messages' meaning for the data, and the report's bag fields.

use super::{Bag, BagMessage, RecordError};
use crate::config::Config;
use crate::identify::{self as core, RecordedModel, Recording, StateSample, StatusMark};
use crate::koopman::KoopmanModel;
use crate::wire::convert::model_from_msg;
use crate::wire::{ControllerStatus, Float64MultiArray, KoopmanModelMsg};
use serde::Serialize;

pub use crate::identify::{Comparison, DataChoice};

/// Options of [`identify`].
#[derive(Clone, Debug, Default)]
pub struct IdentifyOptions {
    /// State topic; default: the one `Float64MultiArray` channel named `.../state`.
    pub state_topic: Option<String>,
    /// Command topic; default: `.../command`.
    pub command_topic: Option<String>,
    /// Data selection; default: `Last` when possible, else `All`.
    pub data: Option<DataChoice>,
}

/// What `knr identify` did.
#[derive(Clone, Debug, Serialize)]
pub struct IdentifyReport {
    /// The bag.
    pub bag: String,
    /// Whether the bag was incomplete (recovered chunks only).
    pub recovered: bool,
    /// Topics used.
    pub state_topic: String,
    /// Command topic.
    pub command_topic: String,
    /// Status topic, when present.
    pub status_topic: Option<String>,
    /// State messages read / refused (wrong length, non-finite, undecodable).
    pub states: usize,
    /// Refused state messages.
    pub states_refused: usize,
    /// Command messages read.
    pub commands: usize,
    /// Transport latency applied to the commands (ms).
    pub latency_ms: f64,
    /// `last` or `all`.
    pub data: String,
    /// Snapshot pairs fitted (anchor + window for `last`).
    pub pairs: usize,
    /// Pairs from the exploration data.
    pub anchor_pairs: usize,
    /// Segments.
    pub segments: usize,
    /// Fit statistics.
    pub condition_number: f64,
    /// Rank of the Gram matrix.
    pub rank: usize,
    /// Spectral radius of A.
    pub spectral_radius: f64,
    /// One-step state RMS residual on the fitted data.
    pub one_step_state_rms: f64,
    /// Against the last recorded model, when the bag has one.
    pub comparison: Option<Comparison>,
}

/// Errors of `identify`.
#[derive(Debug, thiserror::Error)]
pub enum IdentifyError {
    /// The bag.
    #[error(transparent)]
    Bag(#[from] RecordError),
    /// The data does not make a model.
    #[error("{0}")]
    Data(String),
    /// The fit failed.
    #[error("fit: {0}")]
    Fit(String),
}

/// Status messages that mark a tick whose state the controller recorded.
fn learns(s: &ControllerStatus) -> bool {
    s.phase == 1
        || (s.phase == 0
            && matches!(
                s.message.as_str(),
                "exploring: random input steps" | "exploring: trial running"
            ))
}

/// The values of an array message with `len` finite values, and the message's transport
/// latency (s), if its log time is after its publish time.
fn array(bag: &Bag, msg: &BagMessage, len: usize) -> Option<(Vec<f64>, Option<f64>)> {
    let a = bag.decode::<Float64MultiArray>(msg).ok()?;
    let ok = a.data.len() == len && a.data.iter().all(|v| v.is_finite());
    let lat =
        (msg.publish_time < msg.log_time).then(|| (msg.log_time - msg.publish_time) as f64 * 1e-9);
    ok.then_some((a.data, lat))
}

/// Decoded messages of one channel with their log times.
fn decoded<T: serde::de::DeserializeOwned>(bag: &Bag, ch: Option<usize>) -> Vec<(u64, T)> {
    let Some(ch) = ch else { return Vec::new() };
    bag.on(ch)
        .into_iter()
        .filter_map(|msg| bag.decode::<T>(msg).ok().map(|s| (msg.log_time, s)))
        .collect()
}

/// The recording of `bag` on state channel `sc` and command channel `cc`; also the state
/// messages read and refused.
fn recording(bag: &Bag, cfg: &Config, sc: usize, cc: usize) -> (Recording, usize, usize) {
    let (n, m) = (cfg.plant.n(), cfg.plant.m());
    let t0 = bag.messages.iter().map(|m| m.log_time).min().unwrap_or(0);
    let secs = |ns: u64| (ns as i128 - t0 as i128) as f64 * 1e-9;
    let mut rec = Recording::default();
    let state_msgs = bag.on(sc);
    for msg in &state_msgs {
        if let Some((x, lat)) = array(bag, msg, n) {
            rec.state_latencies.extend(lat);
            let (t, log) = (secs(msg.publish_time), msg.log_time);
            rec.states.push(StateSample { t, log, x });
        }
    }
    let refused = state_msgs.len() - rec.states.len();
    rec.states.sort_by(|a, b| a.t.total_cmp(&b.t));
    let mut cmds = Vec::new();
    for msg in bag.on(cc) {
        if let Some((u, lat)) = array(bag, msg, m) {
            rec.command_latencies.extend(lat);
            cmds.push((msg.publish_time, u));
        }
    }
    cmds.sort_by_key(|c| c.0);
    rec.commands = cmds.into_iter().map(|(p, u)| (secs(p), u)).collect();
    let status_ch = bag.find("knr_msgs/msg/ControllerStatus", "status").ok();
    rec.statuses = decoded::<ControllerStatus>(bag, status_ch)
        .into_iter()
        .map(|(log, s)| StatusMark {
            log,
            learns: learns(&s),
            track: s.phase == 1,
            explore: s.phase == 0,
        })
        .collect();
    let model_ch = bag.find("knr_msgs/msg/KoopmanModel", "model").ok();
    rec.models = decoded::<KoopmanModelMsg>(bag, model_ch)
        .into_iter()
        .map(|(log, msg)| RecordedModel {
            log,
            version: msg.version,
            snapshots: msg.snapshots,
            model: model_from_msg(&msg),
            basis: msg.basis,
        })
        .collect();
    (rec, state_msgs.len(), refused)
}

/// Fit a model from `bag` with the basis, step and ridge of `cfg`.
pub fn identify(
    bag: &Bag,
    cfg: &Config,
    opts: &IdentifyOptions,
) -> Result<(KoopmanModel, IdentifyReport), IdentifyError> {
    const ARR: &str = "std_msgs/msg/Float64MultiArray";
    let pick = |given: &Option<String>, suffix: &str| -> Result<usize, RecordError> {
        match given {
            Some(t) => bag
                .channel(t)
                .ok_or_else(|| RecordError::Content(bag.path.clone(), format!("no channel {t}"))),
            None => bag.find(ARR, suffix),
        }
    };
    let sc = pick(&opts.state_topic, "state")?;
    let cc = pick(&opts.command_topic, "command")?;
    let status_ch = bag.find("knr_msgs/msg/ControllerStatus", "status").ok();
    let (rec, states, states_refused) = recording(bag, cfg, sc, cc);
    let commands = bag.on(cc).len();
    let id = core::identify(&rec, cfg, opts.data).map_err(|e| match e {
        core::IdentifyError::Data(why) => IdentifyError::Data(format!("{}: {why}", bag.path)),
        core::IdentifyError::Model(why) => IdentifyError::Data(why),
        core::IdentifyError::Fit(why) => IdentifyError::Fit(why),
    })?;
    let stats = &id.model.stats;
    let report = IdentifyReport {
        bag: bag.path.clone(),
        recovered: bag.recovered.is_some(),
        state_topic: bag.channels[sc].topic.clone(),
        command_topic: bag.channels[cc].topic.clone(),
        status_topic: status_ch.map(|c| bag.channels[c].topic.clone()),
        states,
        states_refused,
        commands,
        latency_ms: id.latency_s * 1e3,
        data: id.data.name().into(),
        pairs: id.pairs,
        anchor_pairs: id.anchor_pairs,
        segments: id.segments,
        condition_number: stats.condition_number,
        rank: stats.rank,
        spectral_radius: stats.spectral_radius,
        one_step_state_rms: id.one_step_state_rms,
        comparison: id.comparison,
    };
    Ok((id.model, report))
}
