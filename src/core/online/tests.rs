//! In-process closed loops of the online protocol (no DDS, no clock: time is simulated).

use super::*;
use crate::config::StateFilter;
use crate::koopman::{Dataset, KoopmanModel};
use crate::plant::Rk4;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn config(name: &str, edits: &str) -> Config {
    let path = format!("{}/config/{name}.yaml", env!("CARGO_MANIFEST_DIR"));
    let mut text = std::fs::read_to_string(&path).unwrap();
    text.push_str(edits);
    Config::from_str(&text, std::path::Path::new(&path)).unwrap()
}

/// Runs the protocol: the plant publishes every `dt`; the tick follows `delay_ticks` state
/// periods later (0: state trigger); fit jobs run synchronously. Resets are applied at once.
fn run(
    cfg: &Config,
    seconds: f64,
    delay_s: f64,
    corrupt: impl FnMut(usize, &mut Vec<f64>),
) -> OnlineController {
    run_observed(cfg, None, seconds, delay_s, corrupt, |_, _, _| {})
}

/// [`run`]; with `true_state` the uncorrupted state also goes to `on_true_state`.
fn run_with(
    cfg: &Config,
    seconds: f64,
    delay_s: f64,
    corrupt: impl FnMut(usize, &mut Vec<f64>),
    true_state: bool,
) -> OnlineController {
    run_observed(cfg, None, seconds, delay_s, corrupt, |oc, t, x| {
        if true_state {
            oc.on_true_state(t, x).unwrap();
        }
    })
}

/// [`run`] from `model` if given (learning frozen: that model throughout), and
/// `observe(controller, t, x)` with the plant's true state `x` at each sample time `t`, after
/// the tick that used the sample.
fn run_observed(
    cfg: &Config,
    model: Option<KoopmanModel>,
    seconds: f64,
    delay_s: f64,
    mut corrupt: impl FnMut(usize, &mut Vec<f64>),
    mut observe: impl FnMut(&mut OnlineController, f64, &[f64]),
) -> OnlineController {
    let plant = cfg.plant.build();
    let dt = cfg.controller.dt();
    let frozen = model.is_some();
    let mut oc = OnlineController::new(cfg, model).unwrap();
    oc.freeze_learning(frozen);
    let mut x = cfg.plant.initial_state.clone();
    let mut u = vec![0.0; cfg.plant.m()];
    let mut rk = Rk4::new(cfg.plant.n());
    let steps = (seconds / dt).round() as usize;
    for k in 0..steps {
        let t = k as f64 * dt;
        let mut msg = x.clone();
        corrupt(k, &mut msg);
        let _ = oc.on_state(t, &msg);
        let tick_t = t + delay_s;
        let rep = oc.tick(tick_t);
        let u_new = rep.u.clone();
        observe(&mut oc, t, &x);
        if let Some(x0) = oc.take_reset_request() {
            // a state sampled before the reset arrives just before the reply: it must not
            // start the trial
            let stale = x.clone();
            x.copy_from_slice(&x0);
            let _ = oc.on_state(tick_t, &stale);
            oc.reset_done(tick_t, true);
            // and a timer tick comes before the next state
            oc.tick(tick_t + 1e-4);
            u = u_new;
            continue;
        }
        if let Some(job) = oc.take_fit_job(tick_t) {
            let out = run_fit_job(job);
            oc.finish_fit(tick_t, out);
        }
        // ZOH: old input until the tick, the new one after
        rk.advance(
            plant.as_ref(),
            &mut x,
            &u,
            delay_s,
            1.max((cfg.plant.substeps as f64 * delay_s / dt).ceil() as usize),
        );
        u = u_new;
        rk.advance(plant.as_ref(), &mut x, &u, dt - delay_s, cfg.plant.substeps);
    }
    oc
}

#[test]
fn van_der_pol_free_mode_learns_and_tracks() {
    let cfg = config("van_der_pol", "");
    let oc = run(&cfg, 45.0, 0.0, |_, _| {});
    assert_eq!(oc.phase(), Phase::Track);
    let settled = oc.tracking.mse_settled().unwrap();
    eprintln!(
        "vdp free: settled {settled:.3e} whole {:.3e} fits {:?}",
        oc.tracking.mse().unwrap(),
        oc.counters
    );
    // measured 2.54e-7 (deterministic: simulated time, seeded exploration); 10x that. The
    // issue's old bound, 5e-5, passed a controller whose delay compensation was off (7.2e-6
    // at a 9 ms tick delay, `delay_compensation_takes_the_state_to_the_tick`).
    assert!(settled < 2.5e-6, "settled MSE {settled:e}");
    assert!(oc.counters.fits_accepted >= 1);
    assert!(oc.buffer_len() <= oc.buffer_capacity());
}

#[test]
fn bad_states_are_counted_and_never_buffered() {
    let cfg = config("van_der_pol", "");
    let oc = run(&cfg, 30.0, 0.0, |k, msg| match k % 50 {
        7 => msg[0] = f64::NAN,
        19 => msg.push(1.0),
        31 => msg.clear(),
        43 => msg[1] = f64::INFINITY,
        _ => {}
    });
    let expected = 4 * (3000 / 50) as u64;
    assert_eq!(oc.counters.rejected_messages(), expected);
    // every stored value is finite
    let data = oc
        .pairing
        .buffer()
        .dataset(f64::NEG_INFINITY, f64::INFINITY);
    for (x, u, xn) in data.pairs() {
        assert!(x.iter().chain(u).chain(xn).all(|v| v.is_finite()));
    }
    assert_eq!(oc.phase(), Phase::Track);
}

#[test]
fn stale_state_gives_safe_command_and_resumes() {
    let mut cfg = config("van_der_pol", "");
    cfg.koopman.explore_s = 2.0;
    let mut oc = OnlineController::new(&cfg, None).unwrap();
    // no state yet
    let r = oc.tick(0.0);
    assert_eq!(r.phase, Phase::Safe);
    assert_eq!(r.u, vec![0.0]);
    oc.on_state(0.01, &[0.1, 0.0]).unwrap();
    let r = oc.tick(0.011);
    assert_eq!(r.phase, Phase::Explore);
    // the state stops: stale after state_timeout_s
    let t_stale = 0.01 + cfg.controller.state_timeout_s + 0.001;
    let r = oc.tick(t_stale - 0.002);
    assert_eq!(r.phase, Phase::Explore);
    let r = oc.tick(t_stale);
    assert_eq!(r.phase, Phase::Safe);
    assert_eq!(r.u, vec![0.0]);
    assert_eq!(oc.counters.state_timeouts, 1);
    oc.on_state(t_stale + 0.1, &[0.1, 0.0]).unwrap();
    let r = oc.tick(t_stale + 0.1);
    assert_eq!(r.phase, Phase::Explore);
}

#[test]
fn hold_safe_command_keeps_the_last_command() {
    let mut cfg = config("van_der_pol", "");
    cfg.controller.safe_command = SafeCommand::Hold;
    let mut oc = OnlineController::new(&cfg, None).unwrap();
    oc.on_state(0.0, &[0.1, 0.0]).unwrap();
    let u = oc.tick(0.0).u.clone();
    assert_eq!(oc.tick(5.0).phase, Phase::Safe);
    assert_eq!(oc.tick(5.0).u, u);
}

#[test]
fn rolling_buffer_is_bounded_and_splits_segments() {
    let mut b = RollingBuffer::new(1, 1, 5);
    for i in 0..12 {
        b.push(i as f64, &[i as f64], &[0.5], i == 9);
    }
    assert_eq!(b.len(), 5);
    assert_eq!(b.oldest_t(), Some(7.0));
    let d = b.dataset(f64::NEG_INFINITY, f64::INFINITY);
    // samples 7,8 | 9,10,11 -> pairs 7-8, 9-10, 10-11
    assert_eq!(d.len(), 3);
    assert_eq!(d.segments(), 2);
    b.trim_before(10.0);
    assert_eq!(b.len(), 2);
}

#[test]
fn gate_rejects_a_model_worse_on_held_out_data() {
    let cfg = config("van_der_pol", "");
    let oc = run(&cfg, 25.0, 0.0, |_, _| {});
    let good = oc.model().unwrap().clone();
    // training data from another plant (mu = 3): a well-posed fit of the wrong dynamics
    let other = crate::plant::VanDerPol::new(3.0);
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut train = Dataset::new(2, 1);
    let mut rk = Rk4::new(2);
    for _ in 0..10 {
        let mut x = [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)];
        train.begin_segment(&x);
        for _ in 0..200 {
            let u = [rng.random_range(-5.0..5.0)];
            rk.advance(&other, &mut x, &u, 0.01, 4);
            train.push(&u, &x);
        }
    }
    let valid = oc
        .pairing
        .buffer()
        .dataset(f64::NEG_INFINITY, f64::INFINITY);
    let data = FitData::Prepared {
        train,
        valid,
        scale: vec![1.0, 1.0],
    };
    // the shipped config's gates: condition 1e12, margin 1
    let job = FitJob::new(&cfg, 99, data, Some(good));
    assert_eq!(job.gates.max_condition, 1e12);
    assert_eq!(job.gates.margin, 1.0);
    let out = run_fit_job(job);
    assert!(
        matches!(out.verdict, Verdict::Rejected(_)),
        "{:?}",
        out.verdict
    );
    assert!(out.err_new.unwrap() > out.err_current.unwrap());
}

#[test]
fn trials_mode_resets_the_plant_and_tracks() {
    let cfg = config("diff_drive", "");
    // 72 s: 19 s of trials and the first fit, then enough refits for a drifting learner to
    // show (over 60 s the window-only regression below measured 4.5e-5, inside any bound)
    let oc = run(&cfg, 72.0, 0.0, |_, _| {});
    assert_eq!(oc.phase(), Phase::Track);
    // the trials, then one reset to the initial state
    assert_eq!(oc.counters.resets, cfg.koopman.trials as u64 + 1);
    let settled = oc.tracking.mse_settled().unwrap();
    eprintln!(
        "car trials: settled {settled:.3e} counters {:?}",
        oc.counters
    );
    // measured 2.97e-5 (deterministic); 10x that. Refits on the window alone
    // (`keep_explore_data: false`, the regression README "Differences" describes) measured
    // 4.36e-4 here and must fail.
    assert!(settled < 3e-4, "{settled:e}");
}

/// README "Timing": in timer mode the state is up to a period old, and `delay_compensation`
/// moves it forward by its age through the model. With the tick 9 ms after the state (0.9
/// periods) the compensated loop tracks as at no delay; without compensation it does not.
#[test]
fn delay_compensation_takes_the_state_to_the_tick() {
    let mut cfg = config("van_der_pol", "");
    let on = run(&cfg, 45.0, 0.009, |_, _| {});
    cfg.controller.delay_compensation = false;
    let off = run(&cfg, 45.0, 0.009, |_, _| {});
    let (on, off) = (
        on.tracking.mse_settled().unwrap(),
        off.tracking.mse_settled().unwrap(),
    );
    eprintln!("vdp 9 ms late: settled {on:.3e} compensated, {off:.3e} not");
    // measured 2.58e-7 compensated (2.54e-7 at no delay), 7.19e-6 without: the bound is 10x
    // the compensated figure, and the uncompensated run must exceed it, so that the harness
    // really delays the tick
    assert!(on < 2.6e-6, "compensated: {on:e}");
    assert!(
        off > 2.6e-6,
        "uncompensated: {off:e} (the delay has no effect?)"
    );
}

/// README "Using knr with ROS 2": a runtime parameter change is applied at the next tick.
/// A narrower input box, set between two ticks, bounds the very next command.
#[test]
fn a_runtime_setting_takes_effect_at_the_next_tick() {
    let cfg = config("van_der_pol", "");
    let mut oc = run(&cfg, 25.0, 0.0, |_, _| {});
    assert_eq!(oc.phase(), Phase::Track);
    let t = 25.0;
    let x = oc.state().to_vec();
    oc.on_state(t, &x).unwrap();
    let before = oc.tick(t).u[0];
    let limit = 0.5 * before.abs();
    assert!(limit > 0.0, "the command before the change is {before}");
    let mut narrow = cfg.clone();
    narrow.controller.u_min = vec![-limit];
    narrow.controller.u_max = vec![limit];
    oc.update_settings(&narrow).unwrap();
    let dt = cfg.controller.dt();
    oc.on_state(t + dt, &x).unwrap();
    let after = oc.tick(t + dt).u[0];
    eprintln!("command {before:.4} before the change, {after:.4} after (box +-{limit:.4})");
    assert!(after.abs() <= limit, "{after} outside +-{limit}");
    assert_eq!(oc.config().controller.u_max, vec![limit]);
}

/// Not a test: prints the settled MSE of in-process online runs for variants of a config
/// (`cargo test --release --lib online::tests::explore_variants -- --ignored --nocapture`).
#[test]
#[ignore]
fn explore_variants() {
    let name = std::env::var("KNR_EXAMPLE").unwrap_or_else(|_| "diff_drive".into());
    let secs: f64 = std::env::var("KNR_SECONDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(72.0);
    for (label, edit) in [
        ("default", ""),
        ("window only", "keep_explore_data: false"),
        ("no refits", "refit_period_s: 1.0e9"),
        ("margin 0.9", "gate_margin: 0.9"),
        ("validation 5 s", "validation_s: 5.0"),
        ("window 40 s", "window_s: 40.0"),
    ] {
        for delay in [0.0, 0.005] {
            let mut cfg = config(&name, "");
            if !edit.is_empty() {
                let path = format!("{}/config/{name}.yaml", env!("CARGO_MANIFEST_DIR"));
                let text = std::fs::read_to_string(&path)
                    .unwrap()
                    .replace("    koopman:\n", &format!("    koopman:\n      {edit}\n"));
                cfg = Config::from_str(&text, std::path::Path::new(&path)).unwrap();
            }
            let oc = run(&cfg, secs, delay, |_, _| {});
            eprintln!(
                "{name} {label:>16} delay {delay}: settled {:.3e} fits {}/{}",
                oc.tracking.mse_settled().unwrap_or(f64::NAN),
                oc.counters.fits_accepted,
                oc.counters.fits_attempted
            );
        }
    }
}

#[test]
#[ignore]
fn delay_compensation_variants() {
    for name in ["van_der_pol", "overhead_crane", "diff_drive"] {
        for comp in [false, true] {
            for delay in [0.0, 0.005, 0.009] {
                let mut cfg = config(name, "");
                cfg.controller.delay_compensation = comp;
                let oc = run(&cfg, 72.0, delay, |_, _| {});
                eprintln!(
                    "{name} compensation {comp} delay {delay}: settled {:.3e}",
                    oc.tracking.mse_settled().unwrap_or(f64::NAN)
                );
            }
        }
    }
}

#[test]
#[ignore]
fn seed_spread() {
    let name = std::env::var("KNR_EXAMPLE").unwrap_or_else(|_| "overhead_crane".into());
    let mut v = Vec::new();
    for seed in 1..=8u64 {
        let mut cfg = config(&name, "");
        cfg.koopman.seed = seed;
        let delay: f64 = std::env::var("KNR_DELAY")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(0.0);
        let secs: f64 = std::env::var("KNR_SECONDS")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(72.0);
        let oc = run(&cfg, secs, delay, |_, _| {});
        v.push(oc.tracking.mse_settled().unwrap_or(f64::NAN));
    }
    let mean = v.iter().sum::<f64>() / v.len() as f64;
    eprintln!(
        "{name} seeds 1-8: mean {mean:.3e} {:?}",
        v.iter().map(|x| format!("{x:.2e}")).collect::<Vec<_>>()
    );
}

#[test]
fn freeze_and_reset_model() {
    let mut cfg = config("van_der_pol", "");
    // every refit passes its gate, so a discarded one is discarded for the freeze
    cfg.koopman.gate_margin = 1e9;
    let mut oc = run(&cfg, 25.0, 0.0, |_, _| {});
    assert_eq!(oc.phase(), Phase::Track);
    let v = oc.model_version();
    // a fit handed out before the freeze and back after it is discarded
    let job = oc.take_fit_job(1e6).expect("a refit is due");
    oc.freeze_learning(true);
    let out = run_fit_job(job);
    assert!(
        matches!(out.verdict, Verdict::Accepted),
        "the refit passes its gate"
    );
    assert!(matches!(oc.finish_fit(1e6, out), Verdict::Rejected(_)));
    assert_eq!(oc.model_version(), v, "the model in use stays while frozen");
    assert!(oc.take_fit_job(2e6).is_none(), "no fits while frozen");
    oc.freeze_learning(false);
    assert!(oc.take_fit_job(2e6).is_some());
    oc.reset_model(30.0);
    assert_eq!(oc.phase(), Phase::Explore);
    assert!(oc.model().is_none());
    assert_eq!(oc.buffer_len(), 0);
    assert_eq!(oc.model_version(), v);
}

#[test]
fn true_state_scores_the_noise_free_output_and_never_controls() {
    // a noisy plant: the learner's default memory (README "Memory")
    let cfg = noisy_config("van_der_pol", 0.0, StateFilter::None);
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut noise = |_: usize, msg: &mut Vec<f64>| {
        for v in msg.iter_mut() {
            *v += rng.random_range(-0.02..0.02);
        }
    };
    let with = run_with(&cfg, 40.0, 0.0, &mut noise, true);
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let without = run_with(
        &cfg,
        40.0,
        0.0,
        |_, msg: &mut Vec<f64>| {
            for v in msg.iter_mut() {
                *v += rng.random_range(-0.02..0.02);
            }
        },
        false,
    );
    // evaluation only: the run is the same command for command
    assert_eq!(with.command(), without.command());
    assert_eq!(with.tracking.sum_settled, without.tracking.sum_settled);
    assert!(without.true_tracking.mse().is_none());
    let (measured, truth) = (
        with.tracking.mse_settled().unwrap(),
        with.true_tracking.mse_settled().unwrap(),
    );
    eprintln!("noisy vdp: measured settled {measured:.3e}, true {truth:.3e}");
    // uniform noise of half-width 0.02 has variance 1.3e-4 per state; the output is x1
    assert!(measured > 5e-5, "{measured:e}");
    assert!(truth < measured / 3.0, "{truth:e} vs {measured:e}");
    assert_eq!(
        with.true_tracking.count_settled,
        with.tracking.count_settled
    );
    let mut oc = with;
    let before = oc.counters.rejected_messages();
    assert!(oc.on_true_state(50.0, &[1.0]).is_err());
    assert!(oc.on_true_state(50.0, &[f64::NAN, 0.0]).is_err());
    assert_eq!(oc.counters.rejected_messages(), before + 2);
}

/// The settled tracking error of the plant's true state, `h(x)` against `r` at the sample
/// time, over the samples `controller.settle_s` or more into tracking (the measured
/// `TrackingStats` score the noisy measurement).
#[derive(Clone, Copy, Debug, Default)]
struct TrueScore {
    sum: f64,
    count: u64,
}

impl TrueScore {
    fn add(&mut self, oc: &OnlineController, t: f64, x: &[f64]) {
        if oc.phase() != Phase::Track || oc.tracking.count == 0 {
            return;
        }
        let ts = t - oc.tracker.start();
        if ts < oc.cfg.controller.settle_s - 1e-9 {
            return;
        }
        let k = oc.report.output.len();
        let (mut y, mut r) = ([0.0; 8], [0.0; 8]);
        oc.tracker.output(x, &mut y[..k]);
        let srcs = oc
            .cfg
            .controller
            .reference
            .as_ref()
            .expect("a configured reference");
        crate::reference::Reference::from_exprs(srcs)
            .unwrap()
            .eval(ts, &mut r[..k]);
        self.sum += (0..k).map(|i| (y[i] - r[i]) * (y[i] - r[i])).sum::<f64>();
        self.count += 1;
    }

    fn mse(&self) -> f64 {
        self.sum / self.count.max(1) as f64
    }
}

/// A standard normal draw (Box-Muller).
fn normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.random_range(f64::MIN_POSITIVE..1.0);
    let u2: f64 = rng.random_range(0.0..1.0);
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// A closed loop with Gaussian measurement noise of `cfg.plant.noise_std` (seeded): the true
/// settled MSE and the controller.
fn run_noisy(
    cfg: &Config,
    model: Option<KoopmanModel>,
    seconds: f64,
    seed: u64,
) -> (f64, OnlineController) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let std = cfg.plant.noise_std.clone();
    let mut score = TrueScore::default();
    // the tick this long after the state (the noise table's KNR_DELAY; the tests: 0)
    let delay: f64 = std::env::var("KNR_DELAY")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0.0);
    let oc = run_observed(
        cfg,
        model,
        seconds,
        delay,
        |_, msg| {
            for (v, s) in msg.iter_mut().zip(&std) {
                *v += s * normal(&mut rng);
            }
        },
        |oc, t, x| score.add(oc, t, x),
    );
    (score.mse(), oc)
}

/// The default of the number parameter `key` (`config::table`).
fn default_of(key: &str) -> f64 {
    match crate::config::table::find(key).map(|d| &d.default) {
        Some(crate::config::table::Fallback::Float(v)) => *v,
        _ => panic!("{key} has no number default"),
    }
}

/// `name`'s config with measurement noise `noise` on every state and the filter `filter`
/// (its measurement std the noise's, as `controller.filter_measurement_std` defaults to).
fn noisy_config(name: &str, noise: f64, filter: StateFilter) -> Config {
    let mut cfg = config(name, "");
    // the learner's default memory: the shipped examples' short one is for a noise-free plant
    // (README "Memory"); on the noise-free rows too, so that the rows differ in the noise alone
    cfg.koopman.rls_memory_s = default_of("koopman.rls_memory_s");
    cfg.koopman.rls_trace_max = default_of("koopman.rls_trace_max");
    if let Ok(v) = std::env::var("KNR_REFIT_PERIOD") {
        cfg.koopman.refit_period_s = v.parse().unwrap();
    }
    if let Ok(v) = std::env::var("KNR_MEMORY") {
        cfg.koopman.rls_memory_s = v.parse().unwrap();
    }
    if let Ok(v) = std::env::var("KNR_TRACE") {
        cfg.koopman.rls_trace_max = v.parse().unwrap();
    }
    let n = cfg.plant.n();
    cfg.plant.noise_std = vec![noise; n];
    cfg.controller.state_filter = filter;
    // the filter's level, and what decides the learner's instrument (`auto`): the noise's
    // (`plant.noise_std`, as over DDS), and with the filter at least 0.01
    cfg.controller.filter_measurement_std = match filter {
        StateFilter::Kalman => vec![noise.max(0.01); n],
        StateFilter::None => vec![noise; n],
    };
    match std::env::var("KNR_LEARNER").as_deref() {
        Ok("batch") => cfg.koopman.learner = crate::config::LearnerKind::Batch,
        Ok("recursive") => cfg.koopman.learner = crate::config::LearnerKind::Recursive,
        _ => {}
    }
    match std::env::var("KNR_INSTRUMENT").as_deref() {
        Ok("none") => cfg.koopman.rls_instrument = crate::config::RlsInstrument::None,
        Ok("lagged") => cfg.koopman.rls_instrument = crate::config::RlsInstrument::Lagged,
        _ => {}
    }
    cfg
}

/// Not a test: the true settled MSE without noise, with noise of 0.01 on every state without
/// the filter and with it (also on the noise-free plant, assuming noise of 0.01), for noise
/// seeds 1 to `KNR_SEEDS` (`KNR_EXAMPLE`, `KNR_SECONDS`, `KNR_LEARNER` (batch|recursive),
/// `KNR_INSTRUMENT` (none|lagged: `koopman.rls_instrument`), `KNR_DELAY` (s from the state to
/// its tick); `KNR_PROCESS_STD` (comma-separated
/// sets) and `KNR_BIAS_STD` override the config's filter levels, `KNR_FROZEN` starts every
/// run from a noise-free run's model and keeps it, `KNR_REFIT_PERIOD` sets the refit period,
/// `KNR_MEMORY` / `KNR_TRACE` the recursive learner's memory and bound (default: the
/// parameters' defaults, README "Memory"), `KNR_NOISE` the noise std (0.01);
/// `cargo test --release --offline --lib online::tests::noise_table -- --ignored --nocapture`).
#[test]
#[ignore]
fn noise_table() {
    let name = std::env::var("KNR_EXAMPLE").unwrap_or_else(|_| "van_der_pol".into());
    let secs: f64 = std::env::var("KNR_SECONDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(45.0);
    // per state, `:`-separated (`1e-5:1e-3`), or one value for every state; unset: the
    // config's
    let qs: Vec<Vec<f64>> = std::env::var("KNR_PROCESS_STD")
        .unwrap_or_default()
        .split(',')
        .map(|v| v.split(':').filter_map(|q| q.parse().ok()).collect())
        .collect();
    let seeds: u64 = std::env::var("KNR_SEEDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1);
    let level: f64 = std::env::var("KNR_NOISE").map_or(0.01, |v| v.parse().unwrap());
    // KNR_FROZEN: every run starts from the model of a noise-free run and keeps it
    let start = std::env::var("KNR_FROZEN").is_ok().then(|| {
        let (_, oc) = run_noisy(&noisy_config(&name, 0.0, StateFilter::None), None, secs, 1);
        (**oc.model().unwrap()).clone()
    });
    for seed in 1..=seeds {
        for (label, noise, filter) in [
            ("noise-free, none", 0.0, StateFilter::None),
            ("noise, none", level, StateFilter::None),
        ] {
            let (mse, oc) = run_noisy(
                &noisy_config(&name, noise, filter),
                start.clone(),
                secs,
                seed,
            );
            eprintln!(
                "{name} seed {seed} {label:>26}: true settled {mse:.3e} measured {:.3e}",
                oc.tracking.mse_settled().unwrap_or(f64::NAN)
            );
        }
        for q in &qs {
            for noise in [0.0, level] {
                let mut cfg = noisy_config(&name, noise, StateFilter::Kalman);
                let n = cfg.plant.n();
                cfg.controller.filter_process_std = match q.len() {
                    0 => cfg.controller.filter_process_std.clone(),
                    1 => vec![q[0]; n],
                    _ => q.clone(),
                };
                if let Ok(v) = std::env::var("KNR_BIAS_STD") {
                    let b: Vec<f64> = v.split(':').map(|q| q.parse().unwrap()).collect();
                    cfg.controller.filter_bias_std = if b.len() == 1 { vec![b[0]; n] } else { b };
                }
                let (mse, oc) = run_noisy(&cfg, start.clone(), secs, seed);
                eprintln!(
                    "{name} seed {seed} noise {noise}, kalman q {:?} b {:?}: true settled \
                     {mse:.3e} measured {:.3e} NIS {:.2} {:?}",
                    cfg.controller.filter_process_std,
                    cfg.controller.filter_bias_std,
                    oc.tracking.mse_settled().unwrap_or(f64::NAN),
                    oc.filter_stats()
                        .and_then(|s| s.mean_nis())
                        .unwrap_or(f64::NAN),
                    oc.phase()
                );
            }
        }
    }
}

/// README "Measurement noise": Van der Pol with noise of std 0.01 on both states, the
/// default learner (recursive; `rls_instrument: auto`, so the lagged instrument with the
/// declared noise, least squares on the noise-free plant). The target: the true
/// settled MSE (the plant's noise-free state against r) with the filter (the config's noise
/// levels) within 10x of noise-free, here on average over noise seeds 1-4 (measured 2.53e-6,
/// 1.69e-6, 2.92e-6, 2.45e-6 against 3.16e-7: 7.6x, seed by seed 5.3x-9.2x; with least
/// squares, `KNR_INSTRUMENT=none`, 5.48e-6, 4.65e-6, 8.34e-6, 7.00e-6: 20x), and below 0.6x
/// the figure without the filter seed by seed (measured 0.35x-0.48x). On a noise-free plant the filter
/// changes nothing with the default measurement std (`plant.noise_std`, 0 there: the
/// measurement passes through), and costs at most 1.5x when it wrongly assumes noise of 0.01.
#[test]
fn the_state_filter_keeps_measurement_noise_from_the_command() {
    let run = |noise, filter, seed| {
        let (mse, oc) = run_noisy(
            &noisy_config("van_der_pol", noise, filter),
            None,
            45.0,
            seed,
        );
        let nis = oc.filter_stats().and_then(|s| s.mean_nis());
        (mse, nis)
    };
    let (free, _) = run(0.0, StateFilter::None, 1);
    let mut sum = 0.0;
    for seed in 1..=4 {
        let (none, _) = run(0.01, StateFilter::None, seed);
        let (kalman, nis) = run(0.01, StateFilter::Kalman, seed);
        eprintln!(
            "vdp noise 0.01 seed {seed}: true settled {none:.3e} without the filter, \
             {kalman:.3e} with ({:.1}x noise-free {free:.3e}); mean NIS {nis:.2?}",
            kalman / free
        );
        assert!(
            kalman < 0.6 * none,
            "seed {seed}: {kalman:e} with, {none:e} without"
        );
        sum += kalman;
    }
    let mean = sum / 4.0;
    assert!(mean <= 10.0 * free, "{mean:e} against noise-free {free:e}");
    // noise-free: the default measurement std is the plant's (0): a pass-through
    let mut cfg = noisy_config("van_der_pol", 0.0, StateFilter::Kalman);
    cfg.controller.filter_measurement_std = vec![0.0, 0.0];
    let (passed, oc) = run_noisy(&cfg, None, 45.0, 1);
    let stats = oc.filter_stats().unwrap();
    assert!(stats.updates > 1000);
    // model swaps keep the estimate: one start, at the first state after the first model
    assert!(oc.counters.fits_accepted > 5, "{:?}", oc.counters);
    assert_eq!(stats.initialisations, 1);
    assert!((passed / free - 1.0).abs() < 1e-6, "{passed:e} vs {free:e}");
    // a filter that assumes noise of 0.01 where there is none: measured 1.58e-7 (0.50x; the instrument then is lagged)
    let (wrong, _) = run(0.0, StateFilter::Kalman, 1);
    eprintln!("vdp noise-free: {free:.3e}, filter assuming 0.01 {wrong:.3e}");
    assert!(wrong < 1.5 * free, "{wrong:e} vs {free:e}");
}

/// `controller.state_filter` is a runtime setting: switched on, the filter starts from the
/// next state and the law uses its estimate; switched off, the measurement again.
#[test]
fn the_state_filter_switches_at_runtime() {
    let cfg = config("van_der_pol", "");
    let mut oc = run(&cfg, 25.0, 0.0, |_, _| {});
    assert_eq!(oc.phase(), Phase::Track);
    assert!(oc.state_estimate().is_none() && oc.filter_stats().is_none());
    let mut on = cfg.clone();
    on.controller.state_filter = StateFilter::Kalman;
    on.controller.filter_measurement_std = vec![0.01, 0.01];
    oc.update_settings(&on).unwrap();
    let dt = cfg.controller.dt();
    let x = oc.state().to_vec();
    for k in 0..3 {
        let t = 25.0 + k as f64 * dt;
        let y = [x[0] + 0.01 * (k as f64 - 1.0), x[1]];
        oc.on_state(t, &y).unwrap();
        oc.tick(t);
        let est = oc.state_estimate().expect("an estimate").to_vec();
        if k == 0 {
            assert_eq!(est, y, "the first state starts the filter");
        } else {
            assert_ne!(est, y, "the estimate blends model and measurement");
        }
    }
    assert_eq!(oc.filter_stats().unwrap().updates, 2);
    oc.update_settings(&cfg).unwrap();
    assert!(oc.state_estimate().is_none());
}

/// As joint_trajectory_controller: a trajectory that already ended is refused and counted;
/// one that starts ahead starts from the output where it is now; a path's yaw in (-pi, pi] is
/// moved by whole turns to the output's unwrapped yaw.
#[test]
fn trajectories_blend_from_the_output_refuse_the_past_and_align_turns() {
    let mut cfg = config("unicycle", "");
    cfg.controller.outputs = vec!["x".into(), "y".into(), "theta".into()];
    cfg.controller.reference = None;
    let mut oc = OnlineController::new(&cfg, None).unwrap();
    // two and a bit turns counterclockwise so far
    let theta = 2.0 * std::f64::consts::TAU + 0.3;
    oc.on_state(10.0, &[1.0, 2.0, theta]).unwrap();
    let before = oc.counters.rejected_messages();
    let err = oc
        .on_trajectory(10.0, vec![8.0, 9.5], vec![0.0; 6], &[false; 3])
        .unwrap_err();
    assert!(err.to_string().contains("ended 0.500 s ago"), "{err}");
    assert_eq!(oc.counters.rejected_messages(), before + 1);
    assert!(oc.tracker.trajectory.is_none());
    // starts 2 s ahead at (3, 4) heading 0.35 rad: from (1, 2, theta) now
    let values = vec![3.0, 4.0, 0.35, 5.0, 4.0, 0.4];
    oc.on_trajectory(10.0, vec![12.0, 13.0], values, &[false, false, true])
        .unwrap();
    let (times, values) = oc.tracker.trajectory.clone().unwrap();
    assert_eq!(times, [10.0, 12.0, 13.0]);
    let turns = 2.0 * std::f64::consts::TAU;
    let want = [
        1.0,
        2.0,
        theta,
        3.0,
        4.0,
        0.35 + turns,
        5.0,
        4.0,
        0.4 + turns,
    ];
    for (v, w) in values.iter().zip(want) {
        assert!((v - w).abs() < 1e-12, "{values:?} against {want:?}");
    }
    assert_eq!(oc.counters.rejected_messages(), before + 1);
    // under way already: taken as it is (no blend)
    oc.on_trajectory(10.0, vec![9.0, 11.0], vec![0.0; 6], &[false; 3])
        .unwrap();
    assert_eq!(oc.tracker.trajectory.clone().unwrap().0, [9.0, 11.0]);
}

/// A model that passed its gates but steers the wrong way (the input matrix of the model in
/// use, negated), injected at 30 s with learning frozen so no refit can replace it: the
/// rollback puts the previous model back within `rollback_window_s`; with the rollback off the
/// error stays (the control: the test fails without the rule).
#[test]
fn a_model_that_tracks_worse_after_a_swap_is_rolled_back() {
    let run_bad = |factor: f64| {
        let mut cfg = config("van_der_pol", "");
        cfg.koopman.rollback_factor = factor;
        let mut after = TrackingStats::default();
        let mut injected = false;
        let oc = run_observed(
            &cfg,
            None,
            40.0,
            0.0,
            |_, _| {},
            |oc, t, _x| {
                if t >= 30.0 && !injected {
                    injected = true;
                    let good = oc.model().expect("tracking").clone();
                    let mut bad = (*good).clone();
                    bad.b = -bad.b.clone();
                    let c = &oc.cfg.controller;
                    let pred = KoopmanPredictor::new(
                        &bad,
                        &c.outputs,
                        c.horizon_s,
                        oc.cfg.koopman.variant,
                    )
                    .unwrap();
                    oc.freeze_learning(true);
                    oc.install_model(Arc::new(bad), pred, t);
                }
                if t >= 33.0 && after.count == 0 {
                    // the controller's own error (against r at the tracker's time) from 3 s after
                    // the injection on: what it had then, subtracted at the end
                    after = oc.tracking.clone();
                }
            },
        );
        let mut tail = oc.tracking.clone();
        tail.sum -= after.sum;
        tail.count -= after.count;
        (
            oc.rollbacks(),
            tail.mse().unwrap(),
            oc.model().unwrap().b.clone(),
        )
    };
    let (rolled, mse_on, b_on) = run_bad(10.0);
    let (none, mse_off, b_off) = run_bad(0.0);
    eprintln!("rollback on: {rolled} rollbacks, MSE from 3 s after the injection {mse_on:.3e}; off: {none}, {mse_off:.3e}");
    assert_eq!(rolled, 1);
    assert_eq!(none, 0);
    // the good model is back (its B is not the negated one still in use without the rule)
    assert!((&b_on + &b_off).norm() > 1e-9);
    assert!(mse_on < 1e-5, "{mse_on:e}");
    assert!(mse_off > 100.0 * mse_on, "{mse_off:e} vs {mse_on:e}");
}

#[test]
fn states_from_the_past_are_refused_and_far_references_are_counted_and_saturate() {
    let mut cfg = config("van_der_pol", "");
    cfg.controller.reference = None;
    let mut offered = 0;
    let mut oc = run_observed(
        &cfg,
        None,
        30.0,
        0.0,
        |_, _| {},
        |oc, t, _| {
            if t == 0.0 {
                oc.on_reference(&[0.5]).unwrap();
            }
            // every half second a state sampled 0.3 s before the one just taken, far from the
            // plant's: it must reach neither the buffer nor the law
            if (t * 100.0).round() as u64 % 50 == 25 {
                offered += 1;
                let e = oc.on_state(t - 0.3, &[50.0, -50.0]).unwrap_err();
                assert!(matches!(e, InputError::OutOfOrder { .. }), "{e}");
            }
        },
    );
    assert_eq!(oc.counters.rejected.out_of_order, offered);
    assert_eq!(oc.counters.rejected_messages(), offered);
    let (lo, hi) = oc.buffer_state_box().unwrap();
    assert!(
        lo.iter().chain(&hi).all(|v| v.abs() < 10.0),
        "{lo:?} {hi:?}"
    );
    let settled = oc.tracking.mse_settled().unwrap();
    assert!(settled < 2.5e-6, "{settled:e}");
    // a setpoint inside the data is not counted; one of 1e6 is, and is followed with
    // finite commands inside the input box
    oc.on_reference(&[0.5]).unwrap();
    assert_eq!(oc.counters.inputs.reference_outside_data, 0);
    oc.on_reference(&[1e6]).unwrap();
    assert_eq!(oc.counters.inputs.reference_outside_data, 1);
    let (u_min, u_max) = (cfg.controller.u_min[0], cfg.controller.u_max[0]);
    let t0 = 30.0;
    for k in 0..100 {
        let t = t0 + k as f64 * cfg.controller.dt();
        oc.on_state(t, &[0.5, 0.0]).unwrap();
        let u = oc.tick(t).u[0];
        assert!(u.is_finite() && (u_min..=u_max).contains(&u), "{u}");
    }
    assert!(oc.counters.step_status[1] > 0, "saturated ticks");
}

/// The Van der Pol loop of [`run`] (free mode: no resets) with `tick` making each tick's
/// command: the commands of every tick and the final counters.
fn commands_of(
    cfg: &Config,
    seconds: f64,
    tick: fn(&mut OnlineController, f64) -> Vec<f64>,
) -> (Vec<f64>, Counters) {
    let plant = cfg.plant.build();
    let dt = cfg.controller.dt();
    let mut oc = OnlineController::new(cfg, None).unwrap();
    let mut x = cfg.plant.initial_state.clone();
    let mut rk = Rk4::new(cfg.plant.n());
    let mut commands = Vec::new();
    for k in 0..(seconds / dt).round() as usize {
        let t = k as f64 * dt;
        let _ = oc.on_state(t, &x);
        let u = tick(&mut oc, t);
        if let Some(job) = oc.take_fit_job(t) {
            let out = run_fit_job(job);
            oc.finish_fit(t, out);
        }
        rk.advance(plant.as_ref(), &mut x, &u, dt, cfg.plant.substeps);
        commands.extend_from_slice(&u);
    }
    (commands, oc.counters.clone())
}

#[test]
fn the_command_half_then_the_learning_half_is_the_whole_tick() {
    // the node publishes between the two halves; any other order of the parts would show here
    let cfg = config("van_der_pol", "");
    let (whole, c1) = commands_of(&cfg, 40.0, |oc, t| oc.tick(t).u.clone());
    let (halves, c2) = commands_of(&cfg, 40.0, |oc, t| {
        let u = oc.command_tick(t).u.clone();
        oc.learn_tick();
        u
    });
    assert!(
        c1.recursive_updates > 1000 && c1.fits_accepted >= 1,
        "{c1:?}"
    );
    assert_eq!(format!("{c1:?}"), format!("{c2:?}"));
    assert!(whole
        .iter()
        .zip(&halves)
        .all(|(a, b)| a.to_bits() == b.to_bits()));
}
