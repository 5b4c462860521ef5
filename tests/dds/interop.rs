//! Interop with a DDS stack we did not write: Eclipse Cyclone DDS (the `cyclonedds` Python
//! package, the DDS of rmw_cyclonedds) plays the plant with rclpy-default QoS (reliable,
//! volatile, depth 10) on both its endpoints, and publishes references the way `ros2 topic pub`
//! does. Runs inside the private network namespace.

use crate::common::*;
use std::time::Duration;

fn plant_log(path: &std::path::Path) -> Vec<(f64, Vec<f64>)> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .map(|v| {
            (
                v["t"].as_f64().unwrap(),
                v["x"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|x| x.as_f64().unwrap())
                    .collect(),
            )
        })
        .collect()
}

fn mean_x1(log: &[(f64, Vec<f64>)], t0: f64, t1: f64) -> (f64, f64) {
    let v: Vec<f64> = log
        .iter()
        .filter(|(t, _)| *t >= t0 && *t < t1)
        .map(|(_, x)| x[0])
        .collect();
    assert!(!v.is_empty(), "no plant samples in [{t0}, {t1})");
    let mean = v.iter().sum::<f64>() / v.len() as f64;
    let spread = v.iter().map(|x| (x - mean).abs()).fold(0.0, f64::max);
    (mean, spread)
}

#[test]
fn cyclone_plant_with_rclpy_qos_is_tracked() {
    require_isolation();
    require_cyclonedds();
    let dir = tempfile::tempdir().unwrap();
    let domain = 60;
    let cfg = write(dir.path(), "vdp.yaml", &config_text("van_der_pol"));
    let plant_jsonl = dir.path().join("plant.jsonl");
    let plant = Node::python(
        domain,
        "plant_cyclonedds.py",
        &[
            "--rate",
            "100",
            "--duration",
            "50",
            "--log",
            plant_jsonl.to_str().unwrap(),
        ],
        &dir.path().join("plant.log"),
    );
    let summary = dir.path().join("summary.json");
    let ctl = Node::controller(domain, &cfg, 45.0, &summary, &dir.path().join("ctl.log"));
    let ok = ctl.wait(Duration::from_secs(100));
    plant.terminate();
    assert!(
        ok,
        "controller failed:\n{}",
        tail(&dir.path().join("ctl.log"))
    );
    let s = crate::common::summary(&summary);
    let settled = f(&s, "tracking_mse_settled");
    eprintln!(
        "cyclone plant: tracking_mse_settled {settled:.3e}, tracking_mse {:.3e}, state_age_us {}, identifications {}",
        f(&s, "tracking_mse"),
        s["state_age_us"],
        s["identifications"]
    );
    // measured 2.5e-7 (README); 20x, not 10x: the loop runs in real time on a loaded 2-core
    // VM (BENCHMARKS.md saw 1.3e-6 once); a tick 9 ms late without delay compensation
    // (7.2e-6 in process, online::tests) fails
    assert!(settled <= 5e-6, "settled MSE {settled:e}");
    assert_eq!(s["rejected_messages"], 0);
    // the plant really was driven by our commands
    let log = plant_log(&plant_jsonl);
    assert!(log.len() > 4000, "{} plant samples", log.len());
}

#[test]
fn reference_from_cyclone_like_ros2_topic_pub_is_followed() {
    require_isolation();
    require_cyclonedds();
    let dir = tempfile::tempdir().unwrap();
    let domain = 61;
    // no reference in the config: follow the topic
    let text = set_key(
        &drop_reference(&config_text("van_der_pol")),
        "explore_s",
        "10.0",
    );
    assert!(!text.contains("reference:"));
    let cfg = write(dir.path(), "vdp_topic.yaml", &text);
    let plant_jsonl = dir.path().join("plant.jsonl");
    let t_start = std::time::Instant::now();
    let plant = Node::python(
        domain,
        "plant_cyclonedds.py",
        &["--duration", "40", "--log", plant_jsonl.to_str().unwrap()],
        &dir.path().join("plant.log"),
    );
    let summary = dir.path().join("summary.json");
    let ctl = Node::controller(domain, &cfg, 36.0, &summary, &dir.path().join("ctl.log"));
    // a periodic publisher first (reliable, volatile), from t = 14 s to 22 s: setpoint 0.8
    let periodic = Node::python(
        domain,
        "reference_cyclonedds.py",
        &[
            "--values",
            "0.8",
            "--rate",
            "2",
            "--delay",
            "14",
            "--duration",
            "8",
        ],
        &dir.path().join("ref1.log"),
    );
    // then a single message, as `ros2 topic pub --once`, at t = 24 s: setpoint -0.5
    let once = Node::python(
        domain,
        "reference_cyclonedds.py",
        &[
            "--values",
            "-0.5",
            "--once",
            "--delay",
            "24",
            "--duration",
            "10",
        ],
        &dir.path().join("ref2.log"),
    );
    let ok = ctl.wait(Duration::from_secs(90));
    assert!(
        periodic.wait(Duration::from_secs(30)),
        "periodic publisher failed:\n{}",
        tail(&dir.path().join("ref1.log"))
    );
    assert!(
        once.wait(Duration::from_secs(30)),
        "--once publisher failed:\n{}",
        tail(&dir.path().join("ref2.log"))
    );
    plant.terminate();
    let _ = t_start;
    assert!(
        ok,
        "controller failed:\n{}",
        tail(&dir.path().join("ctl.log"))
    );
    let log = plant_log(&plant_jsonl);
    // plant time ~ controller time (started together); allow 3 s to settle after each change
    let (m1, s1) = mean_x1(&log, 18.0, 22.0);
    let (m2, s2) = mean_x1(&log, 30.0, 35.0);
    eprintln!("setpoint 0.8: x1 mean {m1:.4} (max dev {s1:.4}); setpoint -0.5 (--once): x1 mean {m2:.4} (max dev {s2:.4})");
    assert!(
        (m1 - 0.8).abs() < 0.01 && s1 < 0.02,
        "x1 {m1} +- {s1}, wanted 0.8"
    );
    assert!(
        (m2 + 0.5).abs() < 0.01 && s2 < 0.02,
        "x1 {m2} +- {s2}, wanted -0.5"
    );
    let s = crate::common::summary(&summary);
    assert_eq!(s["rejected_messages"], 0);
}
