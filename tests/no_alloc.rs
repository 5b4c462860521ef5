//! The per-tick hot path must not touch the heap: `Program::eval` / `eval_with_jacobian`,
//! and whole NR controller steps (KNR and model-based NR) on the shipped examples.
//!
//! A counting global allocator is process-wide, hence this separate integration test binary.
//! Allocations are counted per thread so the test harness's own threads cannot interfere.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use knr::expr::Program;

struct Counting;

thread_local! {
    static ALLOCS: Cell<usize> = const { Cell::new(0) };
}

// SAFETY: forwards to the system allocator; only adds a thread-local counter increment.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
        // SAFETY: same contract as our caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as our caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
        // SAFETY: same contract as our caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocs() -> usize {
    ALLOCS.with(|c| c.get())
}

#[test]
fn eval_and_jacobian_do_not_allocate() {
    let p = Program::compile(
        &[
            "x1",
            "x2",
            "x1^2*x2",
            "-x1 + (1 - x1^2)*x2 + u1",
            "u1*cos(x3)/(6.5 + 0.5*sin(x3)^2)",
            "atan2(x2, x1) + if(x1 < 0, min(x1, u1), max(x2, abs(u1)))",
            "sqrt(1 + x1^2)^1.5 + tanh(x3) + exp(-x2) + log(2 + x1^2)",
        ],
        &["x1", "x2", "x3", "u1"],
        &["u1", "x3"],
    )
    .expect("compiles");
    let vars = [0.3, -0.7, 1.1, 0.25];
    let mut out = [0.0; 7];
    let mut jac = [0.0; 14];
    let before = allocs();
    for k in 0..1000 {
        let v = [vars[0] + k as f64 * 1e-3, vars[1], vars[2], vars[3]];
        p.eval(&v, &mut out);
        p.eval_with_jacobian(&v, &mut out, &mut jac);
    }
    let after = allocs();
    assert_eq!(after - before, 0, "evaluation allocated");
    assert!(out.iter().chain(&jac).all(|v| v.is_finite()));
    // sanity: the counter does work
    let v: Vec<u8> = Vec::with_capacity(std::hint::black_box(16));
    assert!(allocs() > after);
    drop(v);
}

#[test]
fn a_plant_with_an_input_gain_does_not_allocate() {
    use knr::plant::{InputGain, OverheadCrane, Plant, Rk4};
    let p = InputGain::new(std::sync::Arc::new(OverheadCrane::default()), vec![0.4]);
    let (mut x, mut rk) = (vec![0.1, 0.0, 0.2, 0.0], Rk4::new(4));
    let (mut fx, mut fu) = ([0.0; 16], [0.0; 4]);
    let before = allocs();
    for k in 0..1000 {
        let u = [(k % 7) as f64 - 3.0];
        rk.advance(&p, &mut x, &u, 0.01, 4);
        p.jacobians(&x, &u, &mut fx, &mut fu);
    }
    assert_eq!(allocs() - before, 0, "the input gain allocated");
    assert!(x.iter().chain(&fu).all(|v| v.is_finite()));
}

#[test]
fn controller_ticks_do_not_allocate() {
    use knr::config::Config;
    use knr::plant::Rk4;
    use knr::sim;
    for name in ["van_der_pol", "overhead_crane", "diff_drive"] {
        let path = format!("{}/config/{name}.yaml", env!("CARGO_MANIFEST_DIR"));
        let cfg = Config::load(std::path::Path::new(&path)).expect("config");
        let plant = cfg.plant.build();
        let model = sim::identify(&cfg, &*plant, &mut sim::run_rng(1, 0)).expect("fit");
        let mut knr = sim::knr_controller(&cfg, &model).expect("knr");
        let mut nr = sim::nr_controller(&cfg, plant.clone()).expect("nr");
        let mut x = cfg.plant.initial_state.clone();
        let m = cfg.plant.m();
        let mut u = vec![0.5; m];
        let mut out = vec![0.0; m];
        let mut rk = Rk4::new(x.len());
        let before = allocs();
        for k in 0..200 {
            let t = k as f64 * 0.01;
            knr.step(t, &x, &u, &mut out);
            nr.step(t, &x, &u, &mut out);
            u.copy_from_slice(&out);
            rk.advance(&*plant, &mut x, &u, 0.01, cfg.plant.substeps);
        }
        assert_eq!(allocs() - before, 0, "{name}: ticks allocated");
        assert!(x.iter().all(|v| v.is_finite()));
    }
}

#[test]
fn online_controller_ticks_do_not_allocate() {
    use knr::config::StateFilter;
    online_ticks(StateFilter::None);
    // with the state filter: its EKF step runs in `on_state`
    online_ticks(StateFilter::Kalman);
}

fn online_ticks(filter: knr::config::StateFilter) {
    use knr::config::Config;
    use knr::online::{run_fit_job, OnlineController, Phase};
    use knr::plant::Rk4;
    let path = format!("{}/config/van_der_pol.yaml", env!("CARGO_MANIFEST_DIR"));
    let mut cfg = Config::load(std::path::Path::new(&path)).expect("config");
    cfg.controller.state_filter = filter;
    cfg.controller.filter_measurement_std = vec![0.01, 0.01];
    cfg.koopman.explore_s = 5.0;
    cfg.koopman.refit_period_s = 1e9; // no fit jobs inside the measured stretch
    let plant = cfg.plant.build();
    let mut oc = OnlineController::new(&cfg, None).unwrap();
    oc.set_actuation_latency(0.0003);
    let mut x = cfg.plant.initial_state.clone();
    let mut rk = Rk4::new(2);
    let dt = cfg.controller.dt();
    let mut u = [0.0];
    let mut step = |k: usize, oc: &mut OnlineController, x: &mut Vec<f64>, count: bool| {
        let t = k as f64 * dt;
        let before = allocs();
        oc.on_state(t, x).unwrap();
        oc.on_true_state(t, x).unwrap();
        let r = oc.tick(t + 0.002);
        u[0] = r.u[0];
        let n = allocs() - before;
        if let Some(job) = oc.take_fit_job(t + 0.002) {
            let out = run_fit_job(job);
            oc.finish_fit(t + 0.002, out);
        }
        rk.advance(plant.as_ref(), x, &u, dt, 4);
        if count {
            n
        } else {
            0
        }
    };
    // explore, first fit, into track
    let mut k = 0;
    while oc.phase() != Phase::Track {
        step(k, &mut oc, &mut x, false);
        k += 1;
        assert!(k < 2000, "never reached track");
    }
    // 300 track ticks (delay compensation, data pairing, buffer, stats) without the heap
    let mut total = 0;
    let updates = |oc: &OnlineController| oc.filter_stats().map_or(0, |s| s.updates);
    let updates_before = updates(&oc);
    for _ in 0..300 {
        total += step(k, &mut oc, &mut x, true);
        k += 1;
    }
    assert_eq!(total, 0, "{filter:?}: allocations in 300 online ticks");
    if filter == knr::config::StateFilter::Kalman {
        // the first state after the first model starts the filter; it predicts from the next
        assert_eq!(
            updates(&oc) - updates_before,
            299,
            "the filter ran on every state"
        );
    }
}

/// The recursive learner (sample-by-sample update inside the tick) and the change monitor,
/// across a detection and its reaction (the covariance inflation happens in the tick): the
/// input gain of the plant drops to 0.4 ten seconds into tracking. Rebuild jobs run between
/// ticks, as the node's worker does; they are not counted. With either estimator
/// (`koopman.rls_instrument`: least squares, and the lagged instrument).
#[test]
fn recursive_learner_and_monitor_ticks_do_not_allocate() {
    use knr::config::RlsInstrument;
    for instrument in [RlsInstrument::None, RlsInstrument::Lagged] {
        recursive_ticks_do_not_allocate(instrument);
    }
}

fn recursive_ticks_do_not_allocate(instrument: knr::config::RlsInstrument) {
    use knr::config::{Config, LearnerKind};
    use knr::online::{run_fit_job, OnlineController, Phase};
    use knr::plant::Rk4;
    let path = format!("{}/config/van_der_pol.yaml", env!("CARGO_MANIFEST_DIR"));
    let mut cfg = Config::load(std::path::Path::new(&path)).expect("config");
    cfg.koopman.explore_s = 10.0;
    cfg.koopman.learner = LearnerKind::Recursive;
    cfg.koopman.rls_instrument = instrument;
    cfg.monitor.enabled = true;
    let plant = cfg.plant.build();
    let mut oc = OnlineController::new(&cfg, None).unwrap();
    let mut x = cfg.plant.initial_state.clone();
    let mut rk = Rk4::new(2);
    let dt = cfg.controller.dt();
    let (mut u, mut gain) = ([0.0], 1.0);
    let (mut k, mut track_ticks, mut total) = (0usize, 0usize, 0usize);
    while track_ticks < 2000 {
        let t = k as f64 * dt;
        let before = allocs();
        oc.on_state(t, &x).unwrap();
        let r = oc.tick(t);
        u[0] = r.u[0];
        let n = allocs() - before;
        if oc.phase() == Phase::Track {
            total += n;
            track_ticks += 1;
            if track_ticks == 1000 {
                gain = 0.4;
            }
        }
        if let Some(job) = oc.take_fit_job(t) {
            let out = run_fit_job(job);
            oc.finish_fit(t, out);
        }
        rk.advance(plant.as_ref(), &mut x, &[gain * u[0]], dt, 4);
        k += 1;
        assert!(k < 5000, "never reached track");
    }
    assert_eq!(
        oc.changes_detected(),
        1,
        "{instrument:?}: the change was not detected"
    );
    assert!(oc.counters.recursive_updates > 1900, "{:?}", oc.counters);
    assert_eq!(
        total, 0,
        "allocations in 2000 ticks with the recursive learner ({instrument:?})"
    );
}

#[test]
fn recording_a_message_does_not_allocate_once_warm() {
    use knr::record::{ChannelId, ChannelSpec, MsgType, QosDesc, Recorder, RecorderOptions};
    use knr::ros::msgs::{
        ControllerStatus, DiagnosticArray, DiagnosticStatus, Float64MultiArray, KeyValue,
    };
    let dir = tempfile::tempdir().unwrap();
    let q = QosDesc {
        reliable: true,
        transient_local: false,
        depth: 1,
    };
    let mut opts = RecorderOptions::new(
        dir.path().join("a.mcap"),
        vec![
            ChannelSpec {
                topic: "/knr/command".into(),
                msg: MsgType::Float64MultiArray,
                qos: q,
            },
            ChannelSpec {
                topic: "/knr/status".into(),
                msg: MsgType::ControllerStatus,
                qos: q,
            },
            ChannelSpec {
                topic: "/diagnostics".into(),
                msg: MsgType::DiagnosticArray,
                qos: q,
            },
        ],
    );
    opts.queue = 64;
    let mut r = Recorder::create(opts).unwrap();
    let cmd = Float64MultiArray {
        layout: Default::default(),
        data: vec![0.5, -0.25],
    };
    let status = ControllerStatus {
        state: vec![0.1, 0.2, 0.3],
        output: vec![0.1],
        setpoint: vec![0.2],
        reference: vec![0.2],
        prediction: vec![0.15],
        command: vec![0.5, -0.25],
        message: "tracking".into(),
        ..Default::default()
    };
    // as large as the controller's (up to 26 key/values with the state filter and the
    // change monitor), more than a small buffer holds
    let diagnostics = DiagnosticArray {
        header: Default::default(),
        status: vec![DiagnosticStatus {
            level: DiagnosticStatus::OK,
            name: "knr: /knr/controller".into(),
            message: "tracking".into(),
            hardware_id: "/knr/controller".into(),
            values: (0..26)
                .map(|i| KeyValue {
                    key: format!("diagnostic_key_number_{i}"),
                    value: format!("{:.6e}", i as f64 * 1.2345),
                })
                .collect(),
        }],
    };
    let tick = |r: &mut Recorder, k: u64| {
        r.record(ChannelId(0), k, k, &cmd);
        r.record(ChannelId(1), k, k, &status);
        if k.is_multiple_of(10) {
            r.record(ChannelId(2), k, k, &diagnostics);
        }
    };
    // the first messages: nothing is lazily set up on the caller's side either
    for k in 0..10 {
        tick(&mut r, k);
    }
    let before = allocs();
    // paced, so buffers go round the pool many times (queue 64, 2000 messages)
    for k in 10..1010 {
        tick(&mut r, k);
        std::thread::sleep(std::time::Duration::from_micros(200));
    }
    // a burst far faster than the writer polls: when every buffer is queued, a message is
    // dropped, never given a fresh buffer
    for k in 1010..3010 {
        tick(&mut r, k);
    }
    let n = allocs() - before;
    assert_eq!(n, 0, "allocations in 6300 recorded messages");
    let dropped = r.dropped();
    let st = r.finish();
    assert_eq!(st.dropped, dropped);
    assert!(st.messages["/diagnostics"] > 0);
    assert_eq!(
        st.messages["/knr/command"]
            + st.messages["/knr/status"]
            + st.messages["/diagnostics"]
            + st.dropped,
        6020 + 301
    );
}
