//! A foreign peer (Cyclone DDS, Python) watches a running controller as ROS 2 tools would:
//! `/rosout`, `/diagnostics`, `status`, and the latched `model` as a late joiner. Runs inside
//! the private network namespace.

use crate::common::*;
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

/// README "Track": with `controller.reference` set (all shipped configs set one) the
/// `reference` topic is ignored with a warning. A peer publishes the setpoint 0.5 all along;
/// the status `setpoint` still follows the configured `pi/8*sin(t) + pi/6`, the message is not
/// counted as rejected, and the controller's log says why.
#[test]
fn a_configured_reference_ignores_the_topic_with_a_warning() {
    use knr::ros::msgs::{self, ControllerStatus, Float64MultiArray};
    use ros2_client::Name;
    require_isolation();
    let dir = tempfile::tempdir().unwrap();
    let domain = 132;
    let text = set_key(&config_text("van_der_pol"), "explore_s", "4.0");
    assert!(text.contains("reference: [\"pi/8*sin(t) + pi/6\"]"));
    let cfg = write(dir.path(), "vdp.yaml", &text);
    let plant = Node::plant(domain, &cfg, 30.0, &dir.path().join("plant.log"));
    let summary = dir.path().join("s.json");
    let log = dir.path().join("ctl.log");
    let ctl = Node::controller(domain, &cfg, 14.0, &summary, &log);
    let (_ctx, mut node) = peer_node(domain, "reference_peer");
    let none = knr::config::QosOverride::default();
    let rq = knr::ros::qos::reference_subscription(&none);
    let t = node
        .create_topic(
            &Name::new("/knr", "reference").unwrap(),
            msgs::types::float64_multi_array(),
            &rq,
        )
        .unwrap();
    let reference = node
        .create_publisher::<Float64MultiArray>(&t, Some(rq))
        .unwrap();
    let sq = knr::ros::qos::status_publisher(&none)
        .history(ros2_client::qos::History::KeepLast { depth: 1000 });
    let t = node
        .create_topic(
            &Name::new("/knr", "status").unwrap(),
            msgs::types::controller_status(),
            &sq,
        )
        .unwrap();
    let status = node
        .create_subscription::<ControllerStatus>(&t, Some(sq))
        .unwrap();
    // 0.5 at 10 Hz until the controller has tracked for 3 s (6 s of status at the most)
    let mut setpoints = Vec::new();
    let t0 = std::time::Instant::now();
    while setpoints.len() < 300 && t0.elapsed() < Duration::from_secs(25) {
        let _ = reference.publish(Float64MultiArray {
            layout: Default::default(),
            data: vec![0.5],
        });
        std::thread::sleep(Duration::from_millis(100));
        while let Ok(Some((s, _))) = status.take() {
            if s.phase == 1 {
                setpoints.push(s.setpoint[0]);
            }
        }
    }
    assert!(ctl.wait(Duration::from_secs(40)), "{}", tail(&log));
    plant.terminate();
    let (lo, hi) = setpoints
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
            (a.min(x), b.max(x))
        });
    eprintln!(
        "{} track statuses with the topic at 0.5: setpoint {lo:.3} .. {hi:.3}",
        setpoints.len()
    );
    assert!(setpoints.len() >= 300, "{} track statuses", setpoints.len());
    // 3 s of pi/8*sin(t) + pi/6 spans at least 0.3 (amplitude 0.39, period 6.3 s); the
    // topic's held 0.5 would span nothing
    assert!(
        hi - lo > 0.3,
        "setpoint {lo} .. {hi}: the topic was followed"
    );
    let text = std::fs::read_to_string(&log).unwrap();
    assert!(
        text.contains("reference topic ignored: the config sets controller.reference"),
        "no warning in the log:\n{}",
        tail(&log)
    );
    assert_eq!(crate::common::summary(&summary)["rejected_messages"], 0);
}

/// The `ws://` address a node's start-up line names for its live view (polled in its log).
fn live_url(log: &std::path::Path) -> String {
    poll(Duration::from_secs(30), Duration::from_millis(100), || {
        let text = std::fs::read_to_string(log).ok()?;
        let at = text.find("live view (Foxglove) at ws://")?;
        let url: String = text[at + "live view (Foxglove) at ".len()..]
            .chars()
            .take_while(|c| !c.is_whitespace())
            .collect();
        Some(url)
    })
    .unwrap_or_else(|| panic!("no live view address in {}:\n{}", log.display(), tail(log)))
}

/// Foxglove's own client (`@foxglove/ws-protocol`, schemas parsed by `@foxglove/rosmsg`, CDR
/// decoded by `@foxglove/rosmsg2-serialization`, as the Foxglove app does) subscribes to both
/// nodes' live views at once and decodes every message of every topic a recording holds.
#[test]
fn foxglove_client_decodes_every_topic_of_both_live_views() {
    require_isolation();
    require_cyclonedds();
    let client = root().join("tests/peers/foxglove");
    assert!(
        client.join("node_modules/@foxglove/ws-protocol").exists(),
        "the Foxglove client's packages are missing: run launch_scripts/install_test_deps.sh (test_all.sh does)"
    );
    let dir = tempfile::tempdir().unwrap();
    let domain = 96;
    // the reference from the topic (the shipped config has its own)
    let text = set_key(
        &drop_reference(&config_text("van_der_pol")),
        "explore_s",
        "4.0",
    );
    let cfg = write(dir.path(), "vdp.yaml", &text);
    // a port in use: one line naming the flag, the address and the reason
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = taken.local_addr().unwrap();
    let refused = std::process::Command::new(KNR)
        .args(["controller", "--duration", "2", "--config"])
        .arg(&cfg)
        .arg(format!("--foxglove={addr}"))
        .env("ROS_DOMAIN_ID", domain.to_string())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success(), "{err}");
    assert!(
        err.contains(&format!("--foxglove {addr}: ")) && err.contains("in use"),
        "{err}"
    );
    drop(taken);
    let (plant_log, ctl_log) = (dir.path().join("plant.log"), dir.path().join("ctl.log"));
    let any_port = ["--foxglove=127.0.0.1:0"];
    let plant = Node::spawn(
        "knr plant",
        domain,
        std::process::Command::new(KNR)
            .args(["plant", "--duration", "30", "--config"])
            .arg(&cfg)
            .args(any_port),
        &plant_log,
    );
    let ctl = controller_with(
        domain,
        &cfg,
        22.0,
        &dir.path().join("s.json"),
        &any_port,
        &ctl_log,
    );
    // a setpoint at 2 Hz while the client watches
    let reference = Node::python(
        domain,
        "reference_cyclonedds.py",
        &[
            "--values",
            "0.5",
            "--rate",
            "2",
            "--delay",
            "8",
            "--duration",
            "8",
        ],
        &dir.path().join("ref.log"),
    );
    let (ctl_url, plant_url) = (live_url(&ctl_log), live_url(&plant_log));
    // watch during tracking
    std::thread::sleep(Duration::from_secs(8));
    let out = dir.path().join("foxglove.json");
    let run = std::process::Command::new("node")
        .arg(client.join("client.mjs"))
        .arg(&out)
        .arg("5")
        .args([&ctl_url, &plant_url])
        .output()
        .unwrap();
    eprintln!("{}", String::from_utf8_lossy(&run.stdout));
    assert!(
        run.status.success(),
        "client: {}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(
        ctl.wait(Duration::from_secs(40)),
        "controller:\n{}",
        tail(&ctl_log)
    );
    assert!(reference.wait(Duration::from_secs(20)));
    plant.terminate();
    let v = summary(&out);
    let servers = v["servers"].as_array().unwrap();
    let (c, p) = (&servers[0], &servers[1]);
    assert_eq!(c["name"], "/knr/controller", "{c}");
    assert_eq!(p["name"], "/knr/plant", "{p}");
    // every channel of the recording, with its ROS 2 type, CDR and the ros2msg schema
    let channels = |s: &serde_json::Value, want: &[(&str, &str)]| {
        let topics = s["topics"].as_object().unwrap();
        assert_eq!(topics.len(), want.len(), "{}", s["topics"]);
        for (topic, ty) in want {
            let t = &topics[*topic];
            assert_eq!(t["schemaName"], *ty, "{topic}: {t}");
            assert_eq!(t["encoding"], "cdr", "{topic}");
            assert_eq!(t["schemaEncoding"], "ros2msg", "{topic}");
            assert!(t["schemaError"].is_null(), "{topic}: {t}");
            assert_eq!(t["decodeErrors"], 0, "{topic}: {t}");
            assert_eq!(t["backwards"], 0, "{topic}: log times go forward");
            assert!(t["nonFinite"].is_null(), "{topic}: {t}");
        }
    };
    let array = "std_msgs/msg/Float64MultiArray";
    channels(
        c,
        &[
            ("/knr/state", array),
            ("/knr/reference", array),
            ("/knr/command", array),
            ("/knr/status", "knr_msgs/msg/ControllerStatus"),
            ("/knr/model", "knr_msgs/msg/KoopmanModel"),
            ("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray"),
            ("/knr/true_state", array),
        ],
    );
    channels(
        p,
        &[
            ("/knr/state", array),
            ("/knr/command", array),
            ("/knr/true_state", array),
            ("/parameter_events", "rcl_interfaces/msg/ParameterEvent"),
        ],
    );
    let count = |s: &serde_json::Value, t: &str| s["topics"][t]["count"].as_u64().unwrap();
    // 100 Hz for 5 s is 500 of each; at least 200 on the loaded VM
    for t in ["/knr/state", "/knr/command", "/knr/status"] {
        assert!(count(c, t) >= 200, "controller {t}: {}", count(c, t));
    }
    for t in ["/knr/state", "/knr/command", "/knr/true_state"] {
        assert!(count(p, t) >= 200, "plant {t}: {}", count(p, t));
    }
    assert!(count(c, "/knr/model") >= 1, "a refit per second");
    assert!(count(c, "/diagnostics") >= 2, "diagnostics at 1 Hz");
    assert!(count(c, "/knr/reference") >= 2, "the 2 Hz setpoint");
    // the decoded values are the run's: tracking the setpoint the reference sent
    let status = &c["topics"]["/knr/status"]["last"];
    assert_eq!(status["phase"], 1, "tracking: {status}");
    assert_eq!(status["setpoint"][0], 0.5, "{status}");
    assert_eq!(c["topics"]["/knr/reference"]["last"]["data"][0], 0.5);
    assert!(status["model_version"].as_u64().unwrap() >= 1);
    let model = &c["topics"]["/knr/model"]["last"];
    assert_eq!(model["states"], serde_json::json!(["x1", "x2"]), "{model}");
    let cmd = &c["topics"]["/knr/command"];
    let (lo, hi) = (f(cmd, "min"), f(cmd, "max"));
    assert!(
        lo >= -100.0 && hi <= 100.0 && hi > lo,
        "commands in the box: {cmd}"
    );
    assert_eq!(
        p["topics"]["/knr/state"]["last"]["data"]
            .as_array()
            .unwrap()
            .len(),
        2
    );
}
