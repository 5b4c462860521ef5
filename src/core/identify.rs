//! The numeric part of `knr identify`: fit the Koopman model of a plant from a recording of it.
//!
//! The recording arrives decoded ([`Recording`]: timed states, commands, the controller's
//! status marks and models); reading it from a bag is `record::identify`'s job. The data is
//! rebuilt as the controller builds its own, with the same pairing rules
//! ([`crate::online::PairingRules`]):
//!
//! - a state sample's time is its publish time (the DDS source timestamp rosbag2 and knr record),
//!   which is what the controller estimates as receive time minus the transport latency;
//! - a command takes effect one transport latency after it was sent: the median of
//!   `log_time - publish_time` of the received channel (state, or command in a plant-side
//!   recording), clamped as the controller clamps it;
//! - each pair `x_k -> x_{k+1}` gets the time average of the input in effect between the two
//!   samples; a sample less than half a model step after the previous one is skipped, and a
//!   gap of more than 1.5 steps starts a new segment.
//!
//! With the controller's status marks, only samples the controller itself learned from are
//! used (track phase, random input steps, running trials; not resets, waits or the safe phase):
//! each state counts with the first status after it, the tick that consumed it. Without them
//! (a recording of some other system), every sample is used and a segment is also broken where
//! the state jumps by more than 20 times the 99th percentile of its steps (a reset).
//!
//! [`DataChoice::Last`] (the default when the recording has models and status marks) selects
//! what the controller's last accepted fit used: the exploration data (the anchor,
//! `koopman.keep_explore_data`) plus the `window_s` before that model, minus its newest
//! `validation_s` (held out by the gate). The result then compares itself with that model.

use crate::config::{Config, ExploreMode};
use crate::expr::Program;
use crate::koopman::{self, Basis, Dataset, FitSettings, KoopmanModel};
use crate::newton::{KoopmanPredictor, Predictor};
use crate::online::pairing::{Gap, PairingRules};
use nalgebra::DMatrix;
use serde::Serialize;

/// Which samples to fit on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DataChoice {
    /// What the controller's last accepted model was fit on (needs its status and model
    /// channels).
    Last,
    /// Every usable sample.
    All,
}

impl DataChoice {
    /// `last` or `all`.
    pub fn name(self) -> &'static str {
        match self {
            DataChoice::Last => "last",
            DataChoice::All => "all",
        }
    }
}

/// A state sample: its time (publish time, s from the recording's start), its log time
/// (receive, ns) and the state.
#[derive(Clone, Debug)]
pub struct StateSample {
    /// Sample time (s).
    pub t: f64,
    /// Log time (ns), to order it against status marks and models.
    pub log: u64,
    /// The state.
    pub x: Vec<f64>,
}

/// What one of the controller's status messages says of the tick that published it.
#[derive(Clone, Copy, Debug)]
pub struct StatusMark {
    /// Log time (ns).
    pub log: u64,
    /// The tick recorded its state (track, random steps, a running trial).
    pub learns: bool,
    /// The tick was tracking.
    pub track: bool,
    /// The tick was exploring.
    pub explore: bool,
}

/// A model the controller published.
#[derive(Clone, Debug)]
pub struct RecordedModel {
    /// Log time (ns).
    pub log: u64,
    /// Its version.
    pub version: u32,
    /// Snapshot pairs it was fit on.
    pub snapshots: u64,
    /// Its basis.
    pub basis: Vec<String>,
    /// The model, or why the message does not make one.
    pub model: Result<KoopmanModel, String>,
}

/// A decoded recording, sorted by time (states by sample time, marks and models by log time).
#[derive(Clone, Debug, Default)]
pub struct Recording {
    /// Usable states.
    pub states: Vec<StateSample>,
    /// Commands: (publish time in s from the recording's start, values).
    pub commands: Vec<(f64, Vec<f64>)>,
    /// Transport latencies of the states (s).
    pub state_latencies: Vec<f64>,
    /// Transport latencies of received commands (s; none in the controller's own recording).
    pub command_latencies: Vec<f64>,
    /// The controller's status marks (empty: not a knr controller's recording).
    pub statuses: Vec<StatusMark>,
    /// The controller's models.
    pub models: Vec<RecordedModel>,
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

/// The identified model and how it was made.
#[derive(Clone, Debug)]
pub struct Identified {
    /// The model.
    pub model: KoopmanModel,
    /// The data used.
    pub data: DataChoice,
    /// Actuation latency applied to the commands (s).
    pub latency_s: f64,
    /// Snapshot pairs fitted (anchor + window for `last`).
    pub pairs: usize,
    /// Pairs from the exploration data.
    pub anchor_pairs: usize,
    /// Segments.
    pub segments: usize,
    /// One-step state RMS residual on the fitted data.
    pub one_step_state_rms: f64,
    /// Against the last recorded model, when there is one with the same basis.
    pub comparison: Option<Comparison>,
}

/// Errors of [`identify`].
#[derive(Debug, thiserror::Error)]
pub enum IdentifyError {
    /// The recording does not make a model (the caller names the file).
    #[error("{0}")]
    Data(String),
    /// A recorded model message does not make a model.
    #[error("{0}")]
    Model(String),
    /// The fit failed.
    #[error("fit: {0}")]
    Fit(String),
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

/// A state sample with what the status marks say of it.
struct Sample<'a> {
    t: f64,
    log: u64,
    x: &'a [f64],
    keep: bool,
    track: bool,
    /// The pair from this sample to the next is broken (a reset).
    cut: bool,
}

/// The samples, the input signal and the rules: snapshot pairs of any time range.
struct Pairs<'a> {
    samples: Vec<Sample<'a>>,
    steps: Steps,
    rules: PairingRules,
    n: usize,
}

impl Pairs<'_> {
    /// The segments of the kept samples with sample time in `[lo, hi)`.
    fn dataset(&self, lo: f64, hi: f64) -> Dataset {
        let (samples, m) = (&self.samples, self.steps.m);
        let mut d = Dataset::new(self.n, m);
        let mut u = vec![0.0; m];
        let mut prev: Option<usize> = None;
        for (k, s) in samples.iter().enumerate() {
            if !s.keep || s.t < lo || s.t >= hi {
                prev = None;
                continue;
            }
            match prev {
                Some(p) => {
                    let gap = self.rules.gap(s.t - samples[p].t);
                    if gap == Gap::TooClose {
                        continue; // faster than the model step: not a sample
                    }
                    let broken = gap == Gap::Breaks
                        || (p + 1..k).any(|j| !samples[j].keep)
                        || samples[p].cut;
                    if broken {
                        d.begin_segment(s.x);
                    } else {
                        self.steps.average(samples[p].t, s.t, &mut u);
                        d.push(&u, s.x);
                    }
                }
                None => d.begin_segment(s.x),
            }
            prev = Some(k);
        }
        d
    }

    /// Time of the newest sample received by log time `log`.
    fn sample_t_at(&self, log: u64) -> f64 {
        self.samples
            .iter()
            .filter(|s| s.log <= log)
            .map(|s| s.t)
            .fold(f64::NEG_INFINITY, f64::max)
    }
}

/// Mark the samples the controller learned from (with status marks), or break the pairs
/// across resets (without).
fn mark(samples: &mut [Sample], statuses: &[StatusMark], n: usize) {
    if !statuses.is_empty() {
        for s in samples.iter_mut() {
            let i = statuses.partition_point(|st| st.log < s.log);
            match statuses.get(i) {
                Some(st) => {
                    s.keep = st.learns;
                    s.track = st.track;
                }
                None => s.keep = false,
            }
        }
        return;
    }
    // a reset shows as a jump far above the usual step
    let mut big = vec![0.0f64; n];
    for (i, b) in big.iter_mut().enumerate() {
        let mut d: Vec<f64> = samples
            .windows(2)
            .map(|w| (w[1].x[i] - w[0].x[i]).abs())
            .collect();
        d.sort_by(|a, b| a.total_cmp(b));
        let q = d[((d.len() as f64 * 0.99) as usize).min(d.len() - 1)];
        *b = 20.0 * q.max(1e-12);
    }
    for k in 1..samples.len() {
        let jump = (0..n).any(|i| (samples[k].x[i] - samples[k - 1].x[i]).abs() > big[i]);
        // the pair across the jump is broken: the earlier sample ends its segment
        samples[k - 1].cut = jump;
    }
}

/// The data of the controller's last fit: the anchor, then the window before the last model
/// without its held-out end. Returns the data and the anchor's pairs.
fn last_fit_data(
    pairs: &Pairs,
    rec: &Recording,
    cfg: &Config,
) -> Result<(Dataset, usize), IdentifyError> {
    let dt = pairs.rules.dt();
    let first_log = rec.models[0].log;
    let last_log = rec.models.last().expect("non-empty").log;
    let explored = rec.statuses.iter().any(|s| s.log <= first_log && s.explore);
    if rec.models.len() == 1 && !explored {
        return Err(IdentifyError::Data(
            "the only model in the bag was given at start (--model), not fit from this run; \
             use --data all"
                .into(),
        ));
    }
    let t_first = pairs.sample_t_at(first_log);
    let mut data = Dataset::new(pairs.n, pairs.steps.m);
    if explored && cfg.koopman.keep_explore_data {
        let lo = match cfg.koopman.explore_mode {
            // the free-mode buffer holds the last window only
            ExploreMode::Free => t_first - cfg.koopman.window_s - dt,
            ExploreMode::Trials => f64::NEG_INFINITY,
        };
        data.append(&pairs.dataset(lo, t_first + 1e-9));
    }
    let anchor = data.len();
    if rec.models.len() > 1 || !explored {
        let t_last = pairs.sample_t_at(last_log);
        let floor = if explored {
            t_first + 1e-9
        } else {
            f64::NEG_INFINITY
        };
        let lo = (t_last - cfg.koopman.window_s - dt).max(floor);
        data.append(&pairs.dataset(lo, t_last - cfg.koopman.validation_s));
    }
    Ok((data, anchor))
}

/// The input signal of the recording: each command from one actuation latency after it was
/// sent. Returns it with the latency.
fn input_signal(rec: &Recording, rules: &PairingRules, m: usize) -> (Steps, f64) {
    // a received command channel carries its own latency; a sent one (the controller's own
    // recording) takes the state's
    let measured = median(rec.command_latencies.clone())
        .or_else(|| median(rec.state_latencies.clone()))
        .unwrap_or(0.0);
    let latency = rules.actuation_latency(measured);
    let mut steps = Steps {
        t: Vec::with_capacity(rec.commands.len()),
        u: Vec::with_capacity(rec.commands.len()),
        m,
    };
    for (t, u) in &rec.commands {
        steps.t.push(t + latency);
        steps.u.push(u.clone());
    }
    (steps, latency)
}

/// Fit a model from `rec` with the basis, step and ridge of `cfg`; `choice` defaults to
/// [`DataChoice::Last`] when the recording has models and status marks.
pub fn identify(
    rec: &Recording,
    cfg: &Config,
    choice: Option<DataChoice>,
) -> Result<Identified, IdentifyError> {
    let (n, m) = (cfg.plant.n(), cfg.plant.m());
    let rules = PairingRules::new(cfg.controller.dt());
    let (steps, latency) = input_signal(rec, &rules, m);
    if rec.states.len() < 3 || steps.t.is_empty() {
        return Err(IdentifyError::Data(format!(
            "{} usable states and {} commands: too few to fit",
            rec.states.len(),
            steps.t.len()
        )));
    }
    let mut samples: Vec<Sample> = rec
        .states
        .iter()
        .map(|s| Sample {
            t: s.t,
            log: s.log,
            x: &s.x,
            keep: true,
            track: true,
            cut: false,
        })
        .collect();
    mark(&mut samples, &rec.statuses, n);
    let pairs = Pairs {
        samples,
        steps,
        rules,
        n,
    };
    let knr_bag = !rec.models.is_empty() && !rec.statuses.is_empty();
    let choice = choice.unwrap_or(if knr_bag {
        DataChoice::Last
    } else {
        DataChoice::All
    });
    if choice == DataChoice::Last && !knr_bag {
        return Err(IdentifyError::Data(
            "--data last needs knr's model and status channels; use --data all".into(),
        ));
    }
    let (data, anchor_pairs) = match choice {
        DataChoice::All => (pairs.dataset(f64::NEG_INFINITY, f64::INFINITY), 0),
        DataChoice::Last => last_fit_data(&pairs, rec, cfg)?,
    };
    if data.len() < 2 {
        return Err(IdentifyError::Data(format!(
            "only {} snapshot pairs in the selected data",
            data.len()
        )));
    }
    let fit_err = |e: &dyn std::fmt::Display| IdentifyError::Fit(e.to_string());
    let basis = Basis::new(&cfg.koopman.basis, &cfg.plant.states, &cfg.plant.inputs)
        .map_err(|e| fit_err(&e))?;
    let settings = FitSettings {
        ridge: cfg.koopman.ridge,
    };
    let (states, inputs) = (&cfg.plant.states, &cfg.plant.inputs);
    let model = koopman::fit(&basis, &data, rules.dt(), states, inputs, &settings)
        .map_err(|e| fit_err(&e))?;
    let comparison = match rec.models.last() {
        Some(recorded) if recorded.basis == model.basis => {
            let rec_model = recorded.model.clone().map_err(IdentifyError::Model)?;
            Some(compare(&model, &rec_model, recorded, cfg, &basis, &pairs)?)
        }
        _ => None,
    };
    Ok(Identified {
        data: choice,
        latency_s: latency,
        pairs: data.len(),
        anchor_pairs,
        segments: data.segments(),
        one_step_state_rms: model.one_step_state_rms(&basis, &data),
        comparison,
        model,
    })
}

/// The identified `model` against the controller's `recorded` one, over the track samples.
fn compare(
    model: &KoopmanModel,
    recorded: &KoopmanModel,
    meta: &RecordedModel,
    cfg: &Config,
    basis: &Basis,
    pairs: &Pairs,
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
    let (k, m, dt) = (outs.len(), cfg.plant.m(), pairs.rules.dt());
    let (mut g1, mut g0, mut y) = (vec![0.0; k], vec![0.0; k], vec![0.0; k]);
    let (mut j1, mut j0) = (vec![0.0; k * m], vec![0.0; k * m]);
    let mut u = vec![0.0; m];
    let (mut dg, mut change, mut jrel, mut count) = (0.0, 0.0, 0.0, 0usize);
    for w in pairs.samples.windows(2) {
        if !(w[0].keep && w[0].track) {
            continue;
        }
        pairs.steps.average(w[0].t, w[0].t + dt, &mut u);
        p_new.predict(w[0].x, &u, &mut g1, &mut j1);
        p_rec.predict(w[0].x, &u, &mut g0, &mut j0);
        h.eval(w[0].x, &mut y);
        for i in 0..k {
            dg += (g1[i] - g0[i]).powi(2);
            change += (g0[i] - y[i]).powi(2);
        }
        let num: f64 = j1.iter().zip(&j0).map(|(a, b)| (a - b).powi(2)).sum();
        let den: f64 = j0.iter().map(|b| b * b).sum();
        jrel += num / den.max(1e-300);
        count += 1;
    }
    let track_lo = pairs
        .samples
        .iter()
        .find(|s| s.keep && s.track)
        .map(|s| s.t)
        .unwrap_or(f64::INFINITY);
    let track = pairs.dataset(track_lo, f64::INFINITY);
    let steps_h = ((cfg.controller.horizon_s / dt).round() as usize).max(1);
    let scale = state_scale(&pairs.samples, cfg.plant.n());
    let rel = |num: f64, den: f64| {
        if count > 0 {
            (num / den).sqrt()
        } else {
            f64::NAN
        }
    };
    Ok(Comparison {
        version: meta.version,
        recorded_snapshots: meta.snapshots,
        a_rel_diff: fro(&model.a, &recorded.a),
        b_rel_diff: fro(&model.b, &recorded.b),
        g_rel_diff: rel(dg, change.max(1e-300)),
        jac_rel_diff: rel(jrel, count as f64),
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
