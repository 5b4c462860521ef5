//! In-process closed loops with a plant that changes mid-run (issue 11): the recursive
//! learner, the batch learner and frozen learning, each with the change monitor.
//!
//! The plant switches at `t_change`, 20 s into tracking (as in the run; the car, whose
//! tracking error still decays for about 25 s, 40 s into it); the run ends 20 s later. The
//! figures (`scenario_table`, ignored: it prints) are per tracked state sample, scored by
//! [`crate::scenario`]:
//! - `pre`: MSE over the 10 s before the change;
//! - `detect`: first detection at or after the change, seconds after it;
//! - `recover`: seconds after the change until the rolling 1 s MSE stays within 2x its level
//!   before the change (its largest value over the pre-change stretch: a 1 s window's MSE
//!   swings with the reference's phase);
//! - `post`: MSE from 5 s after the change to the end;
//! - against a reference (the same run with the changed plant from the start,
//!   [`crate::scenario`]'s "Against a reference"), `recover` and the bound of `post` take the
//!   larger of the levels before the change and the reference's after it.

use super::*;
use crate::config::LearnerKind;
use crate::plant::{DiffDrive, InputGain, OverheadCrane, Plant, Rk4, VanDerPol};
use crate::scenario::Reference;

fn config(name: &str) -> Config {
    let path = format!("{}/config/{name}.yaml", env!("CARGO_MANIFEST_DIR"));
    Config::load(std::path::Path::new(&path)).unwrap()
}

/// The scenarios of the issue: (name, example, the changed plant).
#[derive(Clone, Copy, Debug, PartialEq)]
enum Scenario {
    VdpGain,
    VdpMu,
    CraneMass,
    CarRadius,
}

impl Scenario {
    const ALL: [Scenario; 4] = [Self::VdpGain, Self::VdpMu, Self::CraneMass, Self::CarRadius];

    fn example(self) -> &'static str {
        match self {
            Self::VdpGain | Self::VdpMu => "van_der_pol",
            Self::CraneMass => "overhead_crane",
            Self::CarRadius => "diff_drive",
        }
    }

    /// Seconds of tracking before the change.
    fn before_s(self) -> f64 {
        match self {
            Self::CarRadius => 40.0,
            _ => 20.0,
        }
    }

    fn changed(self, cfg: &Config) -> Arc<dyn Plant> {
        use crate::config::PlantModel as M;
        match self {
            Self::VdpGain => Arc::new(InputGain::new(cfg.plant.build(), vec![0.4])),
            Self::VdpMu => Arc::new(VanDerPol::new(3.0)),
            _ => match cfg.plant.model {
                M::OverheadCrane { big_m, m, l, g } => {
                    Arc::new(OverheadCrane::new(big_m, 2.0 * m, l, g))
                }
                M::DiffDrive { rho, d } => Arc::new(DiffDrive::new(0.85 * rho, d)),
                _ => panic!("{self:?} needs its example's plant"),
            },
        }
    }
}

/// What a run measured (see the module docs).
#[derive(Clone, Debug)]
struct Figures {
    pre: f64,
    detect: Option<f64>,
    recover: Option<f64>,
    /// Recovery against the level before alone (the definition).
    recover_vs_pre: Option<f64>,
    post: f64,
    /// The bound of `post`: 2x the larger of `pre` and the reference's post.
    bound: f64,
    /// The rolling MSE's level after the change (of a reference run: what the plant allows).
    level_after: f64,
    /// Detections before the change (false alarms).
    early: usize,
    detections: u64,
    u_in_box: bool,
}

/// What happens to the plant in a run.
enum Change {
    /// Nothing.
    None,
    /// It becomes this plant at the change; scored against the reference, if any.
    To(Arc<dyn Plant>, Option<Reference>),
    /// It is this plant from the start (a reference run: the change is a no-op).
    FromStart(Arc<dyn Plant>),
}

/// The reference of `sc` for `cfg`: the changed plant from the start, scored over the same
/// stretch.
fn reference(sc: Scenario, cfg: &Config) -> Reference {
    let span = (sc.before_s(), 20.0);
    let (_, r) = run_change(cfg, Change::FromStart(sc.changed(cfg)), span, false);
    Reference {
        mse_after: r.post,
        rolling_level_after: r.level_after,
    }
}

/// Runs `cfg` with state trigger; the plant changes as `change` says `before_s` into
/// tracking and the run ends `after_s` later. Fit jobs run synchronously; `frozen`: learning
/// frozen from the first model on.
fn run_change(
    cfg: &Config,
    change: Change,
    (before_s, after_s): (f64, f64),
    frozen: bool,
) -> (OnlineController, Figures) {
    let dt = cfg.controller.dt();
    let (mut plant, mut changed, reference) = match change {
        Change::None => (cfg.plant.build(), None, None),
        Change::To(p, r) => (cfg.plant.build(), Some(p), r),
        Change::FromStart(p) => (p, None, None),
    };
    let mut oc = OnlineController::new(cfg, None).unwrap();
    let mut x = cfg.plant.initial_state.clone();
    let mut u = vec![0.0; cfg.plant.m()];
    let mut rk = Rk4::new(cfg.plant.n());
    let (umin, umax) = (&cfg.controller.u_min, &cfg.controller.u_max);
    let mut trace: Vec<(f64, f64)> = Vec::new(); // (track time, squared error)
    let (mut t_change, mut t_end) = (f64::INFINITY, f64::INFINITY);
    let mut u_in_box = true;
    let mut k = 0usize;
    loop {
        let t = k as f64 * dt;
        if t >= t_end {
            break;
        }
        if t >= t_change {
            if let Some(p) = changed.take() {
                plant = p;
            }
        }
        let _ = oc.on_state(t, &x);
        let (sum, count) = (oc.tracking.sum, oc.tracking.count);
        let rep = oc.tick(t);
        let u_new = rep.u.clone();
        if rep.phase == Phase::Track {
            u_in_box &= u_new
                .iter()
                .enumerate()
                .all(|(i, v)| *v >= umin[i] && *v <= umax[i]);
        }
        if oc.tracking.count == count + 1 {
            trace.push((t, oc.tracking.sum - sum));
        }
        if let Some(x0) = oc.take_reset_request() {
            x.copy_from_slice(&x0);
            oc.reset_done(t, true);
            k += 1;
            continue;
        }
        if let Some(job) = oc.take_fit_job(t) {
            let out = run_fit_job(job);
            let first = oc.model().is_none();
            oc.finish_fit(t, out);
            if first && oc.model().is_some() {
                t_change = t + before_s;
                t_end = t_change + after_s;
                oc.freeze_learning(frozen);
            }
        }
        u = u_new;
        rk.advance(plant.as_ref(), &mut x, &u, dt, cfg.plant.substeps);
        k += 1;
        assert!(t < 400.0, "never tracked");
    }
    let t0 = t_change - 10.0;
    let fig = figures(&oc, &trace, (t0, t_change), reference, u_in_box);
    (oc, fig)
}

/// The figures of a run, scored by [`crate::scenario`] (the definitions of `knr demo` and the
/// DDS tests) over the 10 s before the change.
fn figures(
    oc: &OnlineController,
    trace: &[(f64, f64)],
    (t0, t_change): (f64, f64),
    reference: Option<Reference>,
    u_in_box: bool,
) -> Figures {
    use crate::scenario::{score, ErrorSample, ScoreWindows};
    let samples: Vec<ErrorSample> = trace.iter().map(|&(t, sq)| ErrorSample { t, sq }).collect();
    let times = oc.change_times();
    let w = ScoreWindows {
        reference,
        ..ScoreWindows::new(t_change, t0)
    };
    let sc = score(&samples, times, &w);
    Figures {
        pre: sc.mse_before.unwrap_or(f64::NAN),
        detect: sc.detected_after_s,
        recover: sc.recovered_after_s,
        recover_vs_pre: sc.recovered_vs_before_s,
        post: sc.mse_after.unwrap_or(f64::NAN),
        bound: sc.mse_after_bound.unwrap_or(f64::NAN),
        level_after: sc.rolling_level_after.unwrap_or(f64::NAN),
        early: times.iter().filter(|t| **t < t_change).count(),
        detections: oc.changes_detected(),
        u_in_box,
    }
}

fn with(name: &str, learner: LearnerKind, seed: u64) -> Config {
    let mut cfg = config(name);
    cfg.koopman.learner = learner;
    cfg.koopman.seed = seed;
    // these runs are about the change monitor: on (the shipped default too), whatever a
    // config says
    cfg.monitor.enabled = true;
    // exploration of settings (the ignored tables): KNR_SET="key=value,..."
    if let Ok(edits) = std::env::var("KNR_SET") {
        for kv in edits.split(',').filter(|s| !s.is_empty()) {
            let (k, v) = kv.split_once('=').unwrap();
            let v: f64 = v.parse().unwrap();
            match k {
                "memory" => cfg.koopman.rls_memory_s = v,
                "trace" => cfg.koopman.rls_trace_max = v,
                "rebuild" => cfg.koopman.rls_rebuild_s = v,
                "inflation" => cfg.monitor.inflation = v,
                "react" => cfg.monitor.react_s = v,
                "threshold" => cfg.monitor.threshold = v,
                "drift" => cfg.monitor.drift = v,
                "warmup" => cfg.monitor.warmup_s = v,
                "margin" => cfg.koopman.rls_gate_margin = v,
                "trials" if v > 0.0 => {
                    cfg.koopman.explore_mode = crate::config::ExploreMode::Trials
                }
                "explore_s" => cfg.koopman.explore_s = v,
                "explore_u" => {
                    cfg.koopman.explore_u_min.iter_mut().for_each(|u| *u = -v);
                    cfg.koopman.explore_u_max.iter_mut().for_each(|u| *u = v);
                }
                "hold_max" => cfg.koopman.explore_hold_max_s = v,
                "mu" => cfg.plant.model = crate::config::PlantModel::VanDerPol { mu: v },
                "hold_min" => cfg.koopman.explore_hold_min_s = v,
                // 0: least squares, 1: the lagged instrument (`koopman.rls_instrument`)
                "instrument" => {
                    cfg.koopman.rls_instrument = match v > 0.0 {
                        true => crate::config::RlsInstrument::Lagged,
                        false => crate::config::RlsInstrument::None,
                    }
                }
                _ => panic!("unknown {k}"),
            }
        }
    }
    cfg
}

/// The rows of the table: label, learner, change monitor on, learning frozen.
const ROWS: [(&str, LearnerKind, bool, bool); 4] = [
    ("recursive", LearnerKind::Recursive, true, false),
    ("batch+monitor", LearnerKind::Batch, true, false),
    ("batch", LearnerKind::Batch, false, false),
    ("frozen", LearnerKind::Recursive, true, true),
];

fn fmt(v: Option<f64>) -> String {
    v.map_or("never".into(), |v| format!("{v:.2}"))
}

/// Not a test: prints the scenario table (`cargo test --release --offline --lib
/// online::scenarios::scenario_table -- --ignored --nocapture`; `KNR_SEEDS=1-8`).
#[test]
#[ignore]
fn scenario_table() {
    let seeds: Vec<u64> = match std::env::var("KNR_SEEDS").ok() {
        Some(s) => {
            let (a, b) = s.split_once('-').unwrap_or((&s, &s));
            (a.parse().unwrap()..=b.parse().unwrap()).collect()
        }
        None => vec![1],
    };
    let only = std::env::var("KNR_SCENARIO").ok();
    for sc in Scenario::ALL {
        if only
            .as_deref()
            .is_some_and(|o| !format!("{sc:?}").contains(o))
        {
            continue;
        }
        let mut refs = Vec::new();
        for &seed in &seeds {
            // the same window of an unchanged run: what "post" would be without the change;
            // and the reference, the changed plant from the start
            let cfg = with(sc.example(), LearnerKind::Recursive, seed);
            let (_, f) = run_change(&cfg, Change::None, (sc.before_s(), 20.0), false);
            let r = reference(sc, &cfg);
            eprintln!(
                "{sc:?} unchanged seed {seed}: pre {:.2e} post {:.2e}; reference: post {:.2e} \
                 level {:.2e}",
                f.pre, f.post, r.mse_after, r.rolling_level_after
            );
            refs.push(r);
        }
        for (label, learner, monitor, frozen) in ROWS {
            if std::env::var("KNR_LEARNERS").is_ok_and(|l| !l.split(',').any(|x| x == label)) {
                continue;
            }
            for (&seed, r) in seeds.iter().zip(&refs) {
                let mut cfg = with(sc.example(), learner, seed);
                cfg.monitor.enabled = monitor;
                let span = (sc.before_s(), 20.0);
                let change = Change::To(sc.changed(&cfg), Some(*r));
                let (oc, f) = run_change(&cfg, change, span, frozen);
                eprintln!(
                    "{sc:?} {label:>13} seed {seed}: pre {:.2e} detect {} recover {} ({} against \
                     pre) post {:.2e} ({:.1}x pre, {:.2}x bound) early {} detections {} peak {:.1} \
                     u in box {} fits {}/{}",
                    f.pre,
                    fmt(f.detect),
                    fmt(f.recover),
                    fmt(f.recover_vs_pre),
                    f.post,
                    f.post / f.pre,
                    f.post / f.bound,
                    f.early,
                    f.detections,
                    oc.change_statistic_peak(),
                    f.u_in_box,
                    oc.counters.fits_accepted,
                    oc.counters.fits_attempted
                );
            }
        }
    }
}

/// Not a test: 120 s of tracking per shipped example, unchanged plant: detections and settled
/// MSE of both learners (`KNR_SEEDS` as above).
#[test]
#[ignore]
fn unchanged_table() {
    let seeds: Vec<u64> = match std::env::var("KNR_SEEDS").ok() {
        Some(s) => {
            let (a, b) = s.split_once('-').unwrap_or((&s, &s));
            (a.parse().unwrap()..=b.parse().unwrap()).collect()
        }
        None => vec![1],
    };
    for name in ["van_der_pol", "overhead_crane", "diff_drive"] {
        for learner in [LearnerKind::Recursive, LearnerKind::Batch] {
            for &seed in &seeds {
                let cfg = with(name, learner, seed);
                let (oc, f) = run_change(&cfg, Change::None, (20.0, 100.0), false);
                eprintln!(
                    "{name} {learner:?} seed {seed}: settled {:.3e} detections {} peak {:.2} armed {} fits {}/{}",
                    oc.tracking.mse_settled().unwrap_or(f64::NAN),
                    f.detections,
                    oc.change_statistic_peak(),
                    oc.monitor_armed(),
                    oc.counters.fits_accepted,
                    oc.counters.fits_attempted
                );
            }
        }
    }
}

/// Issue 11's targets, on the recursive learner (the default), over seeds 1-4 of each
/// scenario, against the reference of each (the changed plant from the start: what it allows,
/// [`crate::scenario`] "Against a reference"). Measured: see `scenario_table` and the README
/// ("When the plant changes"). The bounds are the targets (0.5 s, 3 s, 2x), not the
/// measured figures. Frozen learning over the same change must miss them, so that each
/// scenario is a change the model must follow.
#[test]
fn the_recursive_learner_detects_and_recovers_from_each_change() {
    for sc in Scenario::ALL {
        for seed in 1..=4 {
            let cfg = with(sc.example(), LearnerKind::Recursive, seed);
            let span = (sc.before_s(), 20.0);
            let r = reference(sc, &cfg);
            let (_, f) = run_change(&cfg, Change::To(sc.changed(&cfg), Some(r)), span, false);
            let (_, frozen) = run_change(&cfg, Change::To(sc.changed(&cfg), Some(r)), span, true);
            let what = format!("{sc:?} seed {seed}: {f:?} against {r:?}");
            assert_eq!((f.early, f.detections), (0, 1), "{what}");
            assert!(f.detect.is_some_and(|d| d <= 0.5), "{what}");
            assert!(f.u_in_box, "{what}");
            assert!(f.recover.is_some_and(|r| r <= 3.0), "{what}");
            assert!(f.post <= f.bound, "{what}");
            assert!(
                frozen.post > frozen.bound,
                "{sc:?} seed {seed}: frozen learning recovered: {frozen:?}"
            );
        }
    }
}

/// No false alarm: 120 s of tracking of each shipped example with an unchanged plant, the
/// transient when tracking starts and hundreds of model swaps included, gives no detection,
/// with either learner (measured over seeds 1-8: none, and the CUSUM never left 0). The
/// recursive learner's settled MSE is no worse than the batch learner's: measured 0.19x-0.98x
/// on Van der Pol, 0.07x-0.17x on the crane, 0.92x-1.03x on the car (whose settled MSE is its
/// first seconds' transient); the bound allows 1.1x.
#[test]
fn no_false_alarm_on_unchanged_plants_and_no_worse_than_batch() {
    for name in ["van_der_pol", "overhead_crane", "diff_drive"] {
        for seed in 1..=2 {
            let mut settled = [0.0; 2];
            for (i, learner) in [LearnerKind::Recursive, LearnerKind::Batch]
                .into_iter()
                .enumerate()
            {
                let cfg = with(name, learner, seed);
                let (oc, f) = run_change(&cfg, Change::None, (20.0, 100.0), false);
                assert!(oc.monitor_armed(), "{name} {learner:?}: never armed");
                assert_eq!(f.detections, 0, "{name} {learner:?} seed {seed}: {f:?}");
                settled[i] = oc.tracking.mse_settled().unwrap();
            }
            assert!(
                settled[0] <= 1.1 * settled[1],
                "{name} seed {seed}: recursive {:.3e} batch {:.3e}",
                settled[0],
                settled[1]
            );
        }
    }
}

/// A model loaded from a file (warm start) has no exploration data: the recursive learner
/// starts from the first window refit instead, and then learns sample by sample.
#[test]
fn a_warm_started_recursive_learner_starts_from_the_first_refit() {
    let cfg = with("van_der_pol", LearnerKind::Recursive, 1);
    let plant = cfg.plant.build();
    let model = crate::sim::identify(&cfg, &*plant, &mut crate::sim::run_rng(1, 0)).unwrap();
    let mut oc = OnlineController::new(&cfg, Some(model)).unwrap();
    let (dt, mut x, mut rk) = (
        cfg.controller.dt(),
        cfg.plant.initial_state.clone(),
        Rk4::new(2),
    );
    for k in 0..1500 {
        let t = k as f64 * dt;
        oc.on_state(t, &x).unwrap();
        let u = oc.tick(t).u.clone();
        if let Some(job) = oc.take_fit_job(t) {
            let out = run_fit_job(job);
            oc.finish_fit(t, out);
        }
        rk.advance(plant.as_ref(), &mut x, &u, dt, cfg.plant.substeps);
    }
    assert_eq!(oc.phase(), Phase::Track);
    assert!(oc.counters.recursive_updates > 1000, "{:?}", oc.counters);
    // the first refit at 1 s, then rebuilds every 0.25 s
    assert!(oc.counters.fits_attempted > 40, "{:?}", oc.counters);
}

/// Not a test: the online settled MSE of `KNR_EXAMPLE` (default Van der Pol) over `KNR_SECONDS`
/// (20) of tracking in process (simulated time, no delay), exploration seeds `KNR_SEEDS` (1-8),
/// with the recursive learner, the batch learner and the first model kept, to set beside
/// `knr sim --method knr`'s offline figure over the same window; `KNR_SET=trials=1` explores
/// with the paper's protocol instead of the config's (README "When the plant changes", online
/// against offline).
#[test]
#[ignore]
fn online_vs_offline_table() {
    let name = std::env::var("KNR_EXAMPLE").unwrap_or_else(|_| "van_der_pol".into());
    let secs: f64 = std::env::var("KNR_SECONDS").map_or(20.0, |v| v.parse().unwrap());
    let (a, b) = std::env::var("KNR_SEEDS").map_or((1, 8), |s| {
        let (a, b) = s.split_once('-').unwrap();
        (a.parse().unwrap(), b.parse().unwrap())
    });
    for seed in a..=b {
        for (label, learner, frozen) in [
            ("recursive", LearnerKind::Recursive, false),
            ("batch", LearnerKind::Batch, false),
            ("first model frozen", LearnerKind::Recursive, true),
        ] {
            let cfg = with(&name, learner, seed);
            let (oc, f) = run_change(&cfg, Change::None, (secs, 0.0), frozen);
            eprintln!(
                "{name} seed {seed} {label:>18}: online settled {:.3e}, {:.3e} in the 10 s \
                 before {secs} s, {:.3e} in the 15 s from {} s; models {}",
                oc.tracking.mse_settled().unwrap_or(f64::NAN),
                f.pre,
                f.post,
                secs + 5.0,
                oc.counters.fits_accepted,
            );
        }
    }
}
