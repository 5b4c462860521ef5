//! A foreign peer (Cyclone DDS, Python) watches a running controller as ROS 2 tools would:
//! `/rosout`, `/diagnostics`, `status`, and the latched `model` as a late joiner. Runs inside
//! the private network namespace.

mod common;
use common::*;
use std::time::Duration;

/// What `tests/peers/listen_knr.py ARGS` saw on `domain` (its JSON line).
fn listen(domain: u16, args: &[&str]) -> serde_json::Value {
    let out = std::process::Command::new("python3")
        .arg(root().join("tests/peers/listen_knr.py"))
        .args(args)
        .args(["--domain", &domain.to_string()])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn cyclone_reads_rosout_diagnostics_status_and_the_latched_model() {
    require_isolation();
    require_cyclonedds();
    let dir = tempfile::tempdir().unwrap();
    let domain = 97;
    let text = set_key(&config_text("van_der_pol"), "explore_s", "4.0");
    let cfg = write(dir.path(), "vdp.yaml", &text);
    let plant = Node::plant(domain, &cfg, 30.0, &dir.path().join("plant.log"));
    let ctl = Node::controller(
        domain,
        &cfg,
        20.0,
        &dir.path().join("s.json"),
        &dir.path().join("ctl.log"),
    );
    // join late: after the first model has been published
    std::thread::sleep(Duration::from_secs(8));
    let v = listen(
        domain,
        &[
            "--seconds",
            "10",
            "--min-rosout",
            "1",
            "--min-diagnostics",
            "3",
            "--min-status",
            "100",
        ],
    );
    eprintln!("cyclone saw: {v}");
    assert!(v["rosout"].as_u64().unwrap() >= 1, "rosout: {v}");
    assert!(
        v["rosout_names"]
            .as_array()
            .unwrap()
            .iter()
            .any(|n| n == "knr.controller"),
        "{v}"
    );
    assert!(
        v["diagnostics"].as_u64().unwrap() >= 3,
        "diagnostics at ~1 Hz: {v}"
    );
    assert!(v["diagnostic_keys"]
        .as_array()
        .unwrap()
        .iter()
        .any(|k| k == "missed_ticks"));
    assert!(
        v["status"].as_u64().unwrap() >= 100,
        "status every tick: {v}"
    );
    assert_eq!(v["status_phase"], 1);
    assert!(
        v["model_version"].as_u64().unwrap() >= 1,
        "latched model: {v}"
    );
    assert_eq!(v["model_dims"][0], 4);
    assert_eq!(v["model_dims"][1], 16);
    let _ = ctl.wait(Duration::from_secs(30));
    plant.terminate();
}

/// `--ros-args --disable-rosout-logs`: the node's logs stay off `/rosout` (the plant's, without
/// the switch, are there, so the listener works).
#[test]
fn disable_rosout_logs_keeps_the_controller_off_rosout() {
    require_isolation();
    require_cyclonedds();
    let dir = tempfile::tempdir().unwrap();
    let domain = 92;
    let text = set_key(&config_text("van_der_pol"), "explore_s", "3.0");
    let cfg = write(dir.path(), "vdp.yaml", &text);
    let plant = Node::plant(domain, &cfg, 30.0, &dir.path().join("plant.log"));
    let ctl = controller_with(
        domain,
        &cfg,
        12.0,
        &dir.path().join("s.json"),
        &["--ros-args", "--disable-rosout-logs"],
        &dir.path().join("ctl.log"),
    );
    // listen from before the controller's phase change (at 3 s of exploration) to after it
    std::thread::sleep(Duration::from_secs(1));
    let v = listen(domain, &["--seconds", "6", "--min-rosout", "1000000"]);
    eprintln!("cyclone saw: {}", v["rosout_names"]);
    let names = v["rosout_names"].as_array().unwrap();
    assert!(names.iter().any(|n| n == "knr.plant"), "{v}");
    assert!(!names.iter().any(|n| n == "knr.controller"), "{v}");
    // the controller did log: its phase change is in its terminal log
    assert!(ctl.wait(Duration::from_secs(30)));
    plant.terminate();
    let log = std::fs::read_to_string(dir.path().join("ctl.log")).unwrap();
    assert!(log.contains("phase"), "{log}");
}
