//! `knr identify`: fit the Koopman model of a plant from a recording of it.
//!
//! The data is rebuilt from the bag as the controller builds its own:
//!
//! - a state sample's time is its publish time (the DDS source timestamp rosbag2 and knr record),
//!   which is what the controller estimates as receive time minus the transport latency;
//! - a command takes effect one transport latency after it was sent: the median of
//!   `log_time - publish_time` of the received channel (state, or command in a plant-side
//!   recording);
//! - each pair `x_k -> x_{k+1}` gets the time average of the input in effect between the two
//!   samples; a sample less than half a model step after the previous one is skipped, and a
//!   gap of more than 1.5 steps starts a new segment.
//!
//! When the bag holds knr's `status` channel, only samples the controller itself learned from
//! are used (track phase, random input steps, running trials; not resets, waits or the safe
//! phase): each state counts with the first status after it, the tick that consumed it. Without
//! it (a bag of some other system), every sample is used and a segment is also broken where the
//! state jumps by more than 20 times the 99th percentile of its steps (a reset).
//!
//! [`DataChoice::Last`] (the default when the bag has knr's `model` and `status` channels)
//! selects what the controller's last accepted fit used: the exploration data (the anchor,
//! `koopman.keep_explore_data`) plus the `window_s` before that model, minus its newest
//! `validation_s` (held out by the gate). The report then compares the result with that model.

use super::{Bag, RecordError};
use crate::config::{Config, ExploreMode};
use crate::expr::Program;
use crate::koopman::{self, Basis, Dataset, FitSettings, FitStats, KoopmanModel};
use crate::newton::{KoopmanPredictor, Predictor};
use crate::wire::{ControllerStatus, Float64MultiArray, KoopmanModelMsg};
use nalgebra::DMatrix;
use serde::Serialize;

/// Which samples to fit on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DataChoice {
    /// What the controller's last accepted model was fit on (needs knr's status and model
    /// channels).
    Last,
    /// Every usable sample.
    All,
}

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

/// How the identified model compares with the last model the controller published.
#[derive(Clone, Debug, Serialize)]
pub struct Comparison {
    /// Version of the recorded model.
    pub version: u32,
    /// Snapshot pairs the recorded model was fit on.
    pub recorded_snapshots: u64,
    /// ||A - A_rec||_F / ||A_rec||_F.
    pub a_rel_diff: f64,
    /// ||B - B_rec||_F / ||B_rec||_F.
    pub b_rel_diff: f64,
    /// RMS difference of the horizon predictions g(x, u) of the two models over the track
    /// samples, relative to the RMS of the recorded model's predicted change g - h(x).
    pub g_rel_diff: f64,
    /// RMS of ||J - J_rec||_F / ||J_rec||_F over the track samples (J = dg/du).
    pub jac_rel_diff: f64,
    /// Track samples compared.
    pub samples: usize,
    /// Multi-step (one horizon) error of the identified model on the track data (normalised).
    pub err_identified: Option<f64>,
    /// The same for the recorded model.
    pub err_recorded: Option<f64>,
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

struct Sample {
    t: f64,
    log: u64,
    x: Vec<f64>,
    keep: bool,
    track: bool,
    /// The pair from this sample to the next is broken (a reset).
    cut: bool,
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

fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    Some(v[v.len() / 2])
}

/// The input signal: `(t_effective, u)` steps, sorted.
struct Steps {
    t: Vec<f64>,
    u: Vec<Vec<f64>>,
    m: usize,
}

impl Steps {
    /// Time average of the input over `[a, b)` (zero before the first command).
    fn average(&self, a: f64, b: f64, out: &mut [f64]) {
        out.iter_mut().for_each(|v| *v = 0.0);
        let span = b - a;
        if span <= 0.0 {
            return;
        }
        // index of the step in effect at a
        let mut i = self.t.partition_point(|&t| t <= a);
        let mut t = a;
        let mut cur: Option<&Vec<f64>> = if i > 0 { Some(&self.u[i - 1]) } else { None };
        while t < b {
            let next = if i < self.t.len() {
                self.t[i].min(b)
            } else {
                b
            };
            if let Some(u) = cur {
                for j in 0..self.m {
                    out[j] += u[j] * (next - t);
                }
            }
            t = next;
            if i < self.t.len() && self.t[i] <= b {
                cur = Some(&self.u[i]);
                i += 1;
            } else {
                break;
            }
        }
        out.iter_mut().for_each(|v| *v /= span);
    }
}

fn model_from_msg(m: &KoopmanModelMsg) -> Result<KoopmanModel, String> {
    let nn = m.basis.len();
    let mi = m.inputs.len();
    if m.a.len() != nn * nn || m.b.len() != nn * mi {
        return Err(format!(
            "recorded model v{} has A {} / B {} values for {nn} basis functions and {mi} inputs",
            m.version,
            m.a.len(),
            m.b.len()
        ));
    }
    Ok(KoopmanModel {
        a: DMatrix::from_row_slice(nn, nn, &m.a),
        b: DMatrix::from_row_slice(nn, mi, &m.b),
        dt: m.dt,
        states: m.states.clone(),
        inputs: m.inputs.clone(),
        basis: m.basis.clone(),
        stats: FitStats {
            snapshots: m.snapshots as usize,
            residual_rms: m.residual_rms.clone(),
            condition_number: m.condition_number,
            rank: m.rank as usize,
            spectral_radius: m.spectral_radius,
        },
    })
}

/// Fit a model from `bag` with the basis, step and ridge of `cfg`.
pub fn identify(
    bag: &Bag,
    cfg: &Config,
    opts: &IdentifyOptions,
) -> Result<(KoopmanModel, IdentifyReport), IdentifyError> {
    const ARR: &str = "std_msgs/msg/Float64MultiArray";
    let (n, m) = (cfg.plant.n(), cfg.plant.m());
    let dt = cfg.controller.dt();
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
    let model_ch = bag.find("knr_msgs/msg/KoopmanModel", "model").ok();
    let t0 = bag.messages.iter().map(|m| m.log_time).min().unwrap_or(0);
    let secs = |ns: u64| (ns as i128 - t0 as i128) as f64 * 1e-9;

    // states
    let mut refused = 0usize;
    let mut samples: Vec<Sample> = Vec::new();
    let mut state_lat = Vec::new();
    let state_msgs = bag.on(sc);
    for msg in &state_msgs {
        match bag.decode::<Float64MultiArray>(msg) {
            Ok(a) if a.data.len() == n && a.data.iter().all(|v| v.is_finite()) => {
                if msg.publish_time < msg.log_time {
                    state_lat.push((msg.log_time - msg.publish_time) as f64 * 1e-9);
                }
                samples.push(Sample {
                    t: secs(msg.publish_time),
                    log: msg.log_time,
                    x: a.data,
                    keep: true,
                    track: true,
                    cut: false,
                });
            }
            _ => refused += 1,
        }
    }
    samples.sort_by(|a, b| a.t.total_cmp(&b.t));
    // commands
    let mut cmd_lat = Vec::new();
    let mut steps = Steps {
        t: Vec::new(),
        u: Vec::new(),
        m,
    };
    let cmd_msgs = bag.on(cc);
    let mut cmds = Vec::new();
    for msg in &cmd_msgs {
        if let Ok(a) = bag.decode::<Float64MultiArray>(msg) {
            if a.data.len() == m && a.data.iter().all(|v| v.is_finite()) {
                if msg.publish_time < msg.log_time {
                    cmd_lat.push((msg.log_time - msg.publish_time) as f64 * 1e-9);
                }
                cmds.push((msg.publish_time, a.data));
            }
        }
    }
    // a received command channel carries its own latency; a sent one (the controller's own
    // recording) takes the state's
    let latency = median(cmd_lat)
        .or_else(|| median(state_lat))
        .unwrap_or(0.0)
        .clamp(0.0, 0.5 * dt);
    cmds.sort_by_key(|c| c.0);
    for (p, u) in cmds {
        steps.t.push(secs(p) + latency);
        steps.u.push(u);
    }
    if samples.len() < 3 || steps.t.is_empty() {
        return Err(IdentifyError::Data(format!(
            "{}: {} usable states and {} commands: too few to fit",
            bag.path,
            samples.len(),
            steps.t.len()
        )));
    }

    // which samples the controller learned from
    let statuses: Vec<(u64, ControllerStatus)> = match status_ch {
        Some(ch) => bag
            .on(ch)
            .into_iter()
            .filter_map(|msg| {
                bag.decode::<ControllerStatus>(msg)
                    .ok()
                    .map(|s| (msg.log_time, s))
            })
            .collect(),
        None => Vec::new(),
    };
    if !statuses.is_empty() {
        for s in samples.iter_mut() {
            let i = statuses.partition_point(|(l, _)| *l < s.log);
            match statuses.get(i) {
                Some((_, st)) => {
                    s.keep = learns(st);
                    s.track = st.phase == 1;
                }
                None => s.keep = false,
            }
        }
    } else {
        // a reset shows as a jump far above the usual step
        let mut big = vec![0.0f64; n];
        for i in 0..n {
            let mut d: Vec<f64> = samples
                .windows(2)
                .map(|w| (w[1].x[i] - w[0].x[i]).abs())
                .collect();
            d.sort_by(|a, b| a.total_cmp(b));
            let q = d[((d.len() as f64 * 0.99) as usize).min(d.len() - 1)];
            big[i] = 20.0 * q.max(1e-12);
        }
        for k in 1..samples.len() {
            let jump = (0..n).any(|i| (samples[k].x[i] - samples[k - 1].x[i]).abs() > big[i]);
            // the pair across the jump is broken: the earlier sample ends its segment
            samples[k - 1].cut = jump;
        }
    }

    // models in the bag
    let models: Vec<(u64, KoopmanModelMsg)> = match model_ch {
        Some(ch) => bag
            .on(ch)
            .into_iter()
            .filter_map(|msg| {
                bag.decode::<KoopmanModelMsg>(msg)
                    .ok()
                    .map(|s| (msg.log_time, s))
            })
            .collect(),
        None => Vec::new(),
    };
    let choice = opts
        .data
        .unwrap_or(if !models.is_empty() && !statuses.is_empty() {
            DataChoice::Last
        } else {
            DataChoice::All
        });
    if choice == DataChoice::Last && (models.is_empty() || statuses.is_empty()) {
        return Err(IdentifyError::Data(format!(
            "{}: --data last needs knr's model and status channels; use --data all",
            bag.path
        )));
    }

    // the segments of a time range [lo, hi) (by sample time) of kept samples
    let build = |lo: f64, hi: f64| -> Dataset {
        let mut d = Dataset::new(n, m);
        let mut u = vec![0.0; m];
        let mut prev: Option<usize> = None;
        for k in 0..samples.len() {
            let s = &samples[k];
            if !s.keep || s.t < lo || s.t >= hi {
                prev = None;
                continue;
            }
            match prev {
                Some(p) => {
                    let h = s.t - samples[p].t;
                    if h < 0.5 * dt {
                        continue; // faster than the model step: not a sample
                    }
                    let broken =
                        h > 1.5 * dt || (p + 1..k).any(|j| !samples[j].keep) || samples[p].cut;
                    if broken {
                        d.begin_segment(&s.x);
                    } else {
                        steps.average(samples[p].t, s.t, &mut u);
                        d.push(&u, &s.x);
                    }
                }
                None => d.begin_segment(&s.x),
            }
            prev = Some(k);
        }
        d
    };
    let sample_t_at = |log: u64| -> f64 {
        // time of the newest sample received by `log`
        samples
            .iter()
            .filter(|s| s.log <= log)
            .map(|s| s.t)
            .fold(f64::NEG_INFINITY, f64::max)
    };
    let (data, anchor_pairs) = match choice {
        DataChoice::All => (build(f64::NEG_INFINITY, f64::INFINITY), 0),
        DataChoice::Last => {
            let (first_log, _) = &models[0];
            let (last_log, _) = models.last().expect("non-empty");
            let explored = statuses
                .iter()
                .any(|(l, s)| *l <= *first_log && s.phase == 0);
            if models.len() == 1 && !explored {
                return Err(IdentifyError::Data(format!(
                    "{}: the only model in the bag was given at start (--model), not fit from \
                     this run; use --data all",
                    bag.path
                )));
            }
            let t_first = sample_t_at(*first_log);
            let mut data = Dataset::new(n, m);
            if explored && cfg.koopman.keep_explore_data {
                let lo = match cfg.koopman.explore_mode {
                    // the free-mode buffer holds the last window only
                    ExploreMode::Free => t_first - cfg.koopman.window_s - dt,
                    ExploreMode::Trials => f64::NEG_INFINITY,
                };
                data.append(&build(lo, t_first + 1e-9));
            }
            let anchor = data.len();
            if models.len() > 1 || !explored {
                let t_last = sample_t_at(*last_log);
                let lo = (t_last - cfg.koopman.window_s - dt).max(if explored {
                    t_first + 1e-9
                } else {
                    f64::NEG_INFINITY
                });
                let split = t_last - cfg.koopman.validation_s;
                data.append(&build(lo, split));
            }
            (data, anchor)
        }
    };
    if data.len() < 2 {
        return Err(IdentifyError::Data(format!(
            "{}: only {} snapshot pairs in the selected data",
            bag.path,
            data.len()
        )));
    }
    let basis = Basis::new(&cfg.koopman.basis, &cfg.plant.states, &cfg.plant.inputs)
        .map_err(|e| IdentifyError::Fit(e.to_string()))?;
    let model = koopman::fit(
        &basis,
        &data,
        dt,
        &cfg.plant.states,
        &cfg.plant.inputs,
        &FitSettings {
            ridge: cfg.koopman.ridge,
        },
    )
    .map_err(|e| IdentifyError::Fit(e.to_string()))?;

    let comparison = match models.last() {
        Some((_, rec)) if rec.basis == model.basis => {
            let recorded = model_from_msg(rec).map_err(IdentifyError::Data)?;
            Some(compare(
                &model, &recorded, rec, cfg, &basis, &samples, &steps, dt, &build,
            )?)
        }
        _ => None,
    };
    let report = IdentifyReport {
        bag: bag.path.clone(),
        recovered: bag.recovered.is_some(),
        state_topic: bag.channels[sc].topic.clone(),
        command_topic: bag.channels[cc].topic.clone(),
        status_topic: status_ch.map(|c| bag.channels[c].topic.clone()),
        states: state_msgs.len(),
        states_refused: refused,
        commands: cmd_msgs.len(),
        latency_ms: latency * 1e3,
        data: match choice {
            DataChoice::Last => "last".into(),
            DataChoice::All => "all".into(),
        },
        pairs: data.len(),
        anchor_pairs,
        segments: data.segments(),
        condition_number: model.stats.condition_number,
        rank: model.stats.rank,
        spectral_radius: model.stats.spectral_radius,
        one_step_state_rms: model.one_step_state_rms(&basis, &data),
        comparison,
    };
    Ok((model, report))
}

#[allow(clippy::too_many_arguments)]
fn compare(
    model: &KoopmanModel,
    recorded: &KoopmanModel,
    rec: &KoopmanModelMsg,
    cfg: &Config,
    basis: &Basis,
    samples: &[Sample],
    steps: &Steps,
    dt: f64,
    build: &dyn Fn(f64, f64) -> Dataset,
) -> Result<Comparison, IdentifyError> {
    let fro = |a: &DMatrix<f64>, b: &DMatrix<f64>| (a - b).norm() / b.norm().max(1e-300);
    let outs = &cfg.controller.outputs;
    let pred = |mdl: &KoopmanModel| {
        KoopmanPredictor::new(mdl, outs, cfg.controller.horizon_s, cfg.koopman.variant)
            .map_err(|e| IdentifyError::Fit(format!("predictor: {e}")))
    };
    let (mut p_new, mut p_rec) = (pred(model)?, pred(recorded)?);
    let states: Vec<&str> = cfg.plant.states.iter().map(String::as_str).collect();
    let srcs: Vec<&str> = outs.iter().map(String::as_str).collect();
    let h = Program::compile(&srcs, &states, &[]).map_err(|e| IdentifyError::Fit(e.to_string()))?;
    let (k, m) = (outs.len(), cfg.plant.m());
    let (mut g1, mut g0, mut y) = (vec![0.0; k], vec![0.0; k], vec![0.0; k]);
    let (mut j1, mut j0) = (vec![0.0; k * m], vec![0.0; k * m]);
    let mut u = vec![0.0; m];
    let (mut dg, mut change, mut jrel, mut count) = (0.0, 0.0, 0.0, 0usize);
    for w in samples.windows(2) {
        if !(w[0].keep && w[0].track) {
            continue;
        }
        steps.average(w[0].t, w[0].t + dt, &mut u);
        p_new.predict(&w[0].x, &u, &mut g1, &mut j1);
        p_rec.predict(&w[0].x, &u, &mut g0, &mut j0);
        h.eval(&w[0].x, &mut y);
        for i in 0..k {
            dg += (g1[i] - g0[i]).powi(2);
            change += (g0[i] - y[i]).powi(2);
        }
        let num: f64 = j1.iter().zip(&j0).map(|(a, b)| (a - b).powi(2)).sum();
        let den: f64 = j0.iter().map(|b| b * b).sum();
        jrel += num / den.max(1e-300);
        count += 1;
    }
    let track_lo = samples
        .iter()
        .find(|s| s.keep && s.track)
        .map(|s| s.t)
        .unwrap_or(f64::INFINITY);
    let track = build(track_lo, f64::INFINITY);
    let steps_h = ((cfg.controller.horizon_s / dt).round() as usize).max(1);
    let scale = state_scale(samples, cfg.plant.n());
    Ok(Comparison {
        version: rec.version,
        recorded_snapshots: rec.snapshots,
        a_rel_diff: fro(&model.a, &recorded.a),
        b_rel_diff: fro(&model.b, &recorded.b),
        g_rel_diff: if count > 0 {
            (dg / change.max(1e-300)).sqrt()
        } else {
            f64::NAN
        },
        jac_rel_diff: if count > 0 {
            (jrel / count as f64).sqrt()
        } else {
            f64::NAN
        },
        samples: count,
        err_identified: model.multi_step_error(basis, &track, steps_h, &scale),
        err_recorded: recorded.multi_step_error(basis, &track, steps_h, &scale),
    })
}

fn state_scale(samples: &[Sample], n: usize) -> Vec<f64> {
    (0..n)
        .map(|i| {
            let c = samples.len().max(1) as f64;
            let mu = samples.iter().map(|s| s.x[i]).sum::<f64>() / c;
            let var = samples.iter().map(|s| (s.x[i] - mu).powi(2)).sum::<f64>() / c;
            if var > 0.0 {
                var.sqrt()
            } else {
                1.0
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn input_average_weighs_each_step_by_its_time() {
        let s = Steps {
            t: vec![1.0, 2.0, 2.5],
            u: vec![vec![1.0], vec![3.0], vec![-1.0]],
            m: 1,
        };
        let mut out = [0.0];
        s.average(0.0, 1.0, &mut out);
        assert_eq!(out[0], 0.0); // before the first command
        s.average(1.5, 2.5, &mut out);
        assert!((out[0] - 2.0).abs() < 1e-12, "{out:?}");
        s.average(2.0, 3.0, &mut out);
        assert!((out[0] - 1.0).abs() < 1e-12, "{out:?}");
        s.average(0.5, 1.5, &mut out);
        assert!((out[0] - 0.5).abs() < 1e-12, "{out:?}");
        s.average(3.0, 4.0, &mut out);
        assert!((out[0] + 1.0).abs() < 1e-12, "{out:?}");
    }
}
