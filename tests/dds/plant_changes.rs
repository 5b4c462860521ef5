//! A plant that changes, over DDS: `knr plant --change` and `ros2 param set` on the plant node,
//! and its ground truth (`true_state`) through the controller. Simulated time in lockstep
//! (`--clock --lockstep`), so the run is short and every step is known: the test rebuilds the
//! plant from the parameter events in the plant's recording and checks each recorded step
//! against it, which shows when each change took effect. Runs inside the private network
//! namespace.

use crate::common::*;
use knr::plant::{InputGain, Plant, Rk4, VanDerPol};
use knr::record::Bag;
use knr::wire::{Float64MultiArray, ParameterEvent};
use ros2_client::parameters::raw;
use ros2_client::rcl_interfaces as rcl;
use ros2_client::ServiceTypeName;
use std::process::Command;
use std::sync::Arc;
use std::time::Duration;

fn param(name: &str, v: serde_yaml_ng::Value) -> raw::Parameter {
    raw::Parameter {
        name: name.into(),
        value: knr::ros::params::to_value(&v),
    }
}

/// The `Float64MultiArray` messages of `topic` as (log time s, values).
fn arrays(bag: &Bag, topic: &str) -> Vec<(f64, Vec<f64>)> {
    let ch = bag.channel(topic).unwrap_or_else(|| panic!("no {topic}"));
    bag.on(ch)
        .iter()
        .map(|m| {
            let a: Float64MultiArray = bag.decode(m).unwrap();
            (m.log_time as f64 * 1e-9, a.data)
        })
        .collect()
}

/// The plant's parameter events as (log time s, event).
fn events(bag: &Bag) -> Vec<(f64, ParameterEvent)> {
    let ch = bag
        .channel("/parameter_events")
        .expect("a /parameter_events channel");
    bag.on(ch)
        .iter()
        .map(|m| (m.log_time as f64 * 1e-9, bag.decode(m).unwrap()))
        .collect()
}

/// Van der Pol with `mu` and input gain `g`.
fn vdp(mu: f64, g: f64) -> InputGain {
    InputGain::new(Arc::new(VanDerPol::new(mu)), vec![g])
}

/// One plant period (0.01 s, 4 RK4 steps, as the plant node) from `x` with `u`.
fn step(p: &dyn Plant, x: &[f64], u: f64) -> Vec<f64> {
    let mut y = x.to_vec();
    Rk4::new(2).advance(p, &mut y, &[u], 0.01, 4);
    y
}

/// Set and get over the plant's parameter services while it waits for its first command
/// (lockstep: its time stands at 0), and a changed event on `/parameter_events`.
fn set_while_waiting(domain: u16) {
    let (ctx, mut node) = peer_node(domain, "plant_param_client");
    let t = |n: &str| ServiceTypeName::new("rcl_interfaces", n);
    let set = client::<rcl::SetParametersRequest, rcl::SetParametersResponse>(
        &mut node,
        "/knr/plant/set_parameters",
        t("SetParameters"),
    );
    let get = client::<rcl::GetParametersRequest, rcl::GetParametersResponse>(
        &mut node,
        "/knr/plant/get_parameters",
        t("GetParameters"),
    );
    let events = node
        .create_subscription::<raw::ParameterEvent>(
            &ctx.get_parameter_events_topic(),
            Some(knr::ros::qos::parameter_events()),
        )
        .unwrap();
    let seq = |v: &[f64]| serde_yaml_ng::Value::Sequence(v.iter().map(|&x| x.into()).collect());
    let rt = tokio_rt();
    rt.block_on(async {
        let r = call(
            &set,
            rcl::SetParametersRequest {
                parameter: vec![
                    param("plant.params.mu", 1.5.into()),
                    param("plant.input_gain", seq(&[0.4, 1.0])),
                    param("plant.params.mu", (-1.0).into()),
                    param("plant.params.nope", 1.0.into()),
                    param("plant.rate_hz", 50.0.into()),
                    param("plant.input_gain", seq(&[f64::INFINITY])),
                ],
            },
        )
        .await
        .results;
        let why: Vec<(bool, &str)> = r
            .iter()
            .map(|x| (x.successful, x.reason.as_str()))
            .collect();
        eprintln!("plant set results: {why:?}");
        assert!(r[0].successful);
        for (i, reason) in [
            (1, "needs 1 value"),
            (2, "positive"),
            (3, "not a parameter"),
            (4, "read-only"),
            (5, "finite"),
        ] {
            assert!(
                !r[i].successful && r[i].reason.contains(reason),
                "{}",
                r[i].reason
            );
        }
        let v = call(
            &get,
            rcl::GetParametersRequest {
                names: vec!["plant.params.mu".into(), "plant.input_gain".into()],
            },
        )
        .await
        .values;
        // the refused sets left the values as the accepted one made them
        assert_eq!(v[0].double_value, 1.5);
        assert_eq!(v[1].double_array, [1.0]);
    });
    let changed = poll(Duration::from_secs(10), Duration::from_millis(50), || {
        while let Ok(Some((e, _))) = events.take() {
            if e.node == "/knr/plant"
                && e.changed_parameters
                    .iter()
                    .any(|p| p.name == "plant.params.mu" && p.value.double_value == 1.5)
            {
                return Some(e);
            }
        }
        None
    });
    assert!(changed.is_some(), "no parameter event for plant.params.mu");
}

/// What [`check_steps`] found.
#[derive(Debug)]
struct Steps {
    /// Recorded steps (with a command) checked against the plant of the events.
    checked: usize,
    /// Of those, steps the plant with the other input gain (1 before the change, 0.4 after)
    /// misses by more than 1e-6.
    other_gain_off: usize,
    /// Steps the plant with the file's mu (1) misses by more than 1e-9.
    old_mu_off: usize,
}

/// Rebuild the plant from the recorded events and check every recorded step against it.
fn check_steps(bag: &Bag) -> Steps {
    let (truth, commands, evs) = (
        arrays(bag, "/knr/true_state"),
        arrays(bag, "/knr/command"),
        events(bag),
    );
    let (mut mu, mut gain) = (1.0, 1.0);
    let mut n = Steps {
        checked: 0,
        other_gain_off: 0,
        old_mu_off: 0,
    };
    for w in truth.windows(2) {
        let ((t0, x0), (t1, x1)) = (&w[0], &w[1]);
        // a change logged at t0 acts on the step from t0 on
        for (_, e) in evs.iter().filter(|(t, _)| *t <= *t0 + 1e-9) {
            for p in &e.changed_parameters {
                match p.name.as_str() {
                    "plant.params.mu" => mu = p.value.double_value,
                    "plant.input_gain" => gain = p.value.double_array_value[0],
                    other => panic!("unexpected change of {other}"),
                }
            }
        }
        // the command the step held: the newest received by t0
        let Some((_, u)) = commands.iter().rev().find(|(t, _)| *t <= *t0 + 1e-9) else {
            continue;
        };
        if (t1 - t0 - 0.01).abs() > 1e-6 || u[0].abs() < 0.01 {
            continue;
        }
        let err = |p: &dyn Plant| {
            let y = step(p, x0, u[0]);
            ((y[0] - x1[0]).powi(2) + (y[1] - x1[1]).powi(2)).sqrt()
        };
        let e = err(&vdp(mu, gain));
        assert!(
            e < 1e-9,
            "step at t = {t0}: off by {e:e} (mu {mu}, gain {gain})"
        );
        n.checked += 1;
        let other = if gain == 1.0 { 0.4 } else { 1.0 };
        n.other_gain_off += usize::from(err(&vdp(mu, other)) > 1e-6);
        n.old_mu_off += usize::from(err(&vdp(1.0, gain)) > 1e-9);
    }
    n
}

/// The recordings and summary of one run.
struct Run {
    plant_bag: std::path::PathBuf,
    ctl_bag: std::path::PathBuf,
    summary: std::path::PathBuf,
    plant_log: String,
}

/// A lockstep plant with noise and a scheduled change, set over DDS while it waits, then a
/// controller on its simulated time for 30 s; both recording.
fn run(d: &std::path::Path, domain: u16) -> Run {
    // a noisy plant: the learner's default memory (README "Memory"), not the example's short one
    let text = insert_after(
        &config_text("van_der_pol"),
        "plant",
        "noise_std: [0.01, 0.01]",
    )
    .replace("rls_memory_s: 0.5", "rls_memory_s: 20.0")
    .replace("rls_trace_max: 1.0e5", "rls_trace_max: 1000.0");
    assert!(text.contains("rls_memory_s: 20.0") && text.contains("rls_trace_max: 1000.0"));
    let cfg = write(d, "vdp.yaml", &text);
    let plant_bag = d.join("plant.mcap");
    let plant = Node::spawn(
        "knr plant",
        domain,
        Command::new(KNR)
            .args(["plant", "--clock", "--lockstep", "--speed", "50"])
            .args(["--duration", "40", "--change", "12:plant.input_gain=[0.4]"])
            .arg("--record")
            .arg(&plant_bag)
            .arg("--config")
            .arg(&cfg),
        &d.join("plant.log"),
    );
    set_while_waiting(domain);
    let summary = d.join("s.json");
    let ctl_bag = d.join("ctl.mcap");
    let ctl = controller_with(
        domain,
        &cfg,
        30.0,
        &summary,
        &[
            "--record",
            ctl_bag.to_str().unwrap(),
            "--ros-args",
            "-p",
            "use_sim_time:=true",
            "-p",
            "controller.trigger:=state",
            "-p",
            "koopman.fit_inline:=true",
        ],
        &d.join("ctl.log"),
    );
    assert!(
        ctl.wait(Duration::from_secs(60)),
        "{}",
        tail(&d.join("ctl.log"))
    );
    plant.terminate();
    Run {
        plant_bag,
        ctl_bag,
        summary,
        plant_log: std::fs::read_to_string(d.join("plant.log")).unwrap(),
    }
}

#[test]
fn scheduled_and_runtime_changes_reach_the_plant_and_the_truth_reaches_the_controller() {
    require_isolation();
    require_cyclonedds();
    let dir = tempfile::tempdir().unwrap();
    let r = run(dir.path(), 121);
    let log = &r.plant_log;
    assert_eq!(log.matches("plant changed").count(), 2, "{log}");

    let bag = Bag::open(&r.plant_bag).unwrap();
    let evs = events(&bag);
    assert!(
        !evs[0].1.new_parameters.is_empty(),
        "the announcement first"
    );
    let scheduled: Vec<f64> = evs
        .iter()
        .filter(|(_, e)| {
            e.changed_parameters
                .iter()
                .any(|p| p.name == "plant.input_gain")
        })
        .map(|(t, _)| *t)
        .collect();
    assert_eq!(scheduled.len(), 1, "{evs:?}");
    assert!(
        (scheduled[0] - 12.0).abs() < 1e-6,
        "applied at {}",
        scheduled[0]
    );
    let n = check_steps(&bag);
    eprintln!("recorded steps against the plant of the events: {n:?}");
    // 0.01 s steps over at least 25 s, each within 1e-9 of the plant the events describe
    assert!(n.checked > 2000, "{n:?}");
    // the gain switched at 12.00 s, not a step earlier or later: with the other gain a step
    // with |u| >= 0.01 moves x2 by 0.6 |u| dt >= 6e-5 differently
    assert_eq!(n.other_gain_off, n.checked, "{n:?}");
    // mu 1.5 from t = 0 (the runtime set while the plant waited): mu 1 differs by
    // 0.5 (1 - x1^2) x2 dt, zero only where x2 or 1 - x1^2 vanishes
    assert!(n.old_mu_off > n.checked / 2, "{n:?}");
    // rosbags and mcap read the plant's bag, /parameter_events included
    let v = crate::record_bags::check_bag(&r.plant_bag, false);
    for topic in [
        "/knr/state",
        "/knr/true_state",
        "/knr/command",
        "/parameter_events",
    ] {
        assert!(
            v["rosbags"][topic]["count"].as_u64().unwrap() > 0,
            "{topic}: {v}"
        );
    }
    check_truth(&r);
}

/// The controller scored the true state beside the measured one, and recorded it.
fn check_truth(r: &Run) {
    let s = crate::common::summary(&r.summary);
    let (measured, truth) = (
        f(&s, "tracking_mse_settled"),
        f(&s, "true_tracking_mse_settled"),
    );
    eprintln!(
        "noise_std 0.01: settled MSE measured {measured:.3e}, true {truth:.3e}; whole true {}",
        s["true_tracking_mse"]
    );
    assert!(f(&s, "true_tracking_mse").is_finite());
    // the measured error is the true one plus the noise on x1 (independent of it at the
    // sample time): their difference estimates its variance, 1e-4, from about 800 samples
    let noise = measured - truth;
    assert!(
        (0.5e-4..1.5e-4).contains(&noise),
        "measured - true = {noise:e}"
    );
    let cb = Bag::open(&r.ctl_bag).unwrap();
    assert!(
        cb.channel("/knr/true_state")
            .is_some_and(|ch| !cb.on(ch).is_empty()),
        "the controller records true_state"
    );
}
