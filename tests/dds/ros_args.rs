//! `--ros-args` through the binary: remaps put topics where rcl would (checked by a Cyclone DDS
//! reader on the DDS topic name), `-p` and `--params-file` reach the node, and a bad argument is
//! a one-line error naming it. Runs inside the private network namespace.

use crate::common::*;
use std::process::Command;
use std::time::Duration;

#[test]
fn remapped_state_topic_is_where_rcl_puts_it() {
    require_isolation();
    require_cyclonedds();
    let dir = tempfile::tempdir().unwrap();
    let domain = 90;
    let cfg = write(dir.path(), "vdp.yaml", &config_text("van_der_pol"));
    let plant = Node::spawn(
        "knr plant",
        domain,
        Command::new(KNR)
            .args(["plant", "--config"])
            .arg(&cfg)
            .args([
                "--duration",
                "8",
                "--ros-args",
                "-r",
                "__ns:=/robot1",
                "-r",
                "state:=sensors/joint_state",
            ]),
        &dir.path().join("plant.log"),
    );
    // a Cyclone reader on the DDS name rcl would give: rt/robot1/sensors/joint_state
    let script = format!(
        r#"
import sys, time
sys.path.insert(0, "{dir}")
import knr_dds as k
from cyclonedds.domain import DomainParticipant
from cyclonedds.topic import Topic
from cyclonedds.sub import DataReader
dp = DomainParticipant({domain})
def count(name):
    t = Topic(dp, name, k.Float64MultiArray, qos=k.rclpy_default_qos(writer=False))
    return DataReader(dp, t, qos=k.rclpy_default_qos(writer=False))
remapped = count("rt/robot1/sensors/joint_state")
default = count("rt/robot1/state")
n = m = 0
t0 = time.time()
while time.time() - t0 < 4:
    n += len(remapped.take(N=100))
    m += len(default.take(N=100))
    time.sleep(0.05)
print(n, m)
"#,
        dir = root().join("launch_scripts").display(),
        domain = domain
    );
    std::thread::sleep(Duration::from_secs(1));
    let out = Command::new("python3")
        .args(["-c", &script])
        .env("ROS_DOMAIN_ID", domain.to_string())
        .output()
        .unwrap();
    plant.terminate();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    let v: Vec<u64> = text
        .split_whitespace()
        .map(|x| x.parse().unwrap())
        .collect();
    eprintln!("remapped topic: {} states; unremapped name: {}", v[0], v[1]);
    assert!(
        v[0] > 100,
        "states on rt/robot1/sensors/joint_state: {}",
        v[0]
    );
    assert_eq!(v[1], 0, "nothing on the unremapped name");
}

#[test]
fn params_reach_the_node_in_ros2_precedence() {
    require_isolation();
    let dir = tempfile::tempdir().unwrap();
    let cfg = write(dir.path(), "vdp.yaml", &config_text("van_der_pol"));
    let extra = write(
        dir.path(),
        "extra.yaml",
        "/**:\n  ros__parameters:\n    controller:\n      rate_hz: 40.0\n\
         /knr/controller:\n  ros__parameters:\n    controller:\n      rate_hz: 50.0\n",
    );
    let summary = dir.path().join("s.json");
    // the file's entry for this node (50 Hz) beats its /** (40 Hz) and the config (100 Hz)
    let st = Command::new(KNR)
        .env("ROS_DOMAIN_ID", "91")
        .args(["controller", "--config"])
        .arg(&cfg)
        .args(["--duration", "2", "--summary"])
        .arg(&summary)
        .arg("--ros-args")
        .arg("--params-file")
        .arg(&extra)
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let s = crate::common::summary(&summary);
    assert_eq!(s["details"]["rate_hz"], 50.0);
    // -p beats every file
    let st = Command::new(KNR)
        .env("ROS_DOMAIN_ID", "91")
        .args(["controller", "--config"])
        .arg(&cfg)
        .args(["--duration", "2", "--summary"])
        .arg(&summary)
        .arg("--ros-args")
        .arg("--params-file")
        .arg(&extra)
        .args(["-p", "controller.rate_hz:=25.0"])
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let s = crate::common::summary(&summary);
    assert_eq!(s["details"]["rate_hz"], 25.0);
    let ticks = s["ticks"].as_u64().unwrap();
    assert!((40..=60).contains(&ticks), "{ticks} ticks in 2 s at 25 Hz");
}

#[test]
fn bad_ros_arguments_are_one_line_errors() {
    require_isolation();
    let dir = tempfile::tempdir().unwrap();
    let cfg = write(dir.path(), "vdp.yaml", &config_text("van_der_pol"));
    for (args, needle) in [
        (vec!["-r", "state"], "-r state"),
        (vec!["-p", "controller.alpha:=-3"], "controller.alpha"),
        (vec!["--log-level", "loud"], "loud"),
        (vec!["--frobnicate"], "--frobnicate"),
    ] {
        let out = Command::new(KNR)
            .args(["controller", "--config"])
            .arg(&cfg)
            .args(["--duration", "1", "--ros-args"])
            .args(&args)
            .output()
            .unwrap();
        assert!(!out.status.success(), "{args:?} accepted");
        let err = String::from_utf8_lossy(&out.stderr);
        let last = err.lines().last().unwrap_or("");
        assert!(last.contains(needle), "{args:?}: {err}");
    }
}

/// `ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST` (and Humble's `ROS_LOCALHOST_ONLY=1`): the nodes
/// still find each other on this host; `OFF` (which RustDDS cannot do) is refused in one line.
#[test]
fn discovery_range_localhost_works_and_off_is_refused() {
    require_isolation();
    let dir = tempfile::tempdir().unwrap();
    let domain = 91;
    let cfg = write(dir.path(), "vdp.yaml", &config_text("van_der_pol"));
    let plant = Node::spawn(
        "knr plant",
        domain,
        Command::new(KNR)
            .args(["plant", "--duration", "10", "--config"])
            .arg(&cfg)
            .env("ROS_LOCALHOST_ONLY", "1"),
        &dir.path().join("plant.log"),
    );
    let summary = dir.path().join("summary.json");
    let ctl = Node::spawn(
        "knr controller",
        domain,
        Command::new(KNR)
            .args(["controller", "--duration", "5", "--config"])
            .arg(&cfg)
            .arg("--summary")
            .arg(&summary)
            .env("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST"),
        &dir.path().join("ctl.log"),
    );
    assert!(
        ctl.wait(Duration::from_secs(30)),
        "{}",
        tail(&dir.path().join("ctl.log"))
    );
    plant.terminate();
    let s = crate::common::summary(&summary);
    // states arrived over loopback: the controller explored (it starts safe, without one)
    let log = std::fs::read_to_string(dir.path().join("ctl.log")).unwrap();
    assert!(
        log.contains("phase=Explore"),
        "no states over loopback:\n{log}"
    );
    assert_eq!(s["state_timeouts"], 0, "{s}");
    let out = Command::new(KNR)
        .args(["controller", "--duration", "1", "--config"])
        .arg(&cfg)
        .env("ROS_AUTOMATIC_DISCOVERY_RANGE", "OFF")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("ROS_AUTOMATIC_DISCOVERY_RANGE=OFF"), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "one line: {err}");
}

/// rclcpp's QoS override keys (`qos_overrides.<topic>.publisher.<policy>`, in a params file and
/// as `-p`) set the offered QoS of that endpoint, as a Cyclone DDS reader sees it in discovery.
#[test]
fn rclcpp_qos_overrides_reach_the_wire() {
    require_isolation();
    require_cyclonedds();
    let dir = tempfile::tempdir().unwrap();
    let domain = 92;
    let text = config_text("van_der_pol")
        + "    qos_overrides:\n      /knr/command:\n        publisher:\n          durability: transient_local\n          history: keep_last\n          depth: 7\n";
    let cfg = write(dir.path(), "vdp.yaml", &text);
    let ctl = Node::spawn(
        "knr controller",
        domain,
        Command::new(KNR)
            .args(["controller", "--duration", "6", "--config"])
            .arg(&cfg)
            .args([
                "--ros-args",
                "-p",
                "qos_overrides./knr/command.publisher.reliability:=best_effort",
            ]),
        &dir.path().join("ctl.log"),
    );
    let script = format!(
        r#"
import sys, time
sys.path.insert(0, "{dir}")
import knr_dds as k
from cyclonedds.core import Qos, Policy
from cyclonedds.domain import DomainParticipant
from cyclonedds.topic import Topic
from cyclonedds.sub import DataReader
dp = DomainParticipant({domain})
seen = {{}}
for name in ["command"]:
    t = Topic(dp, "rt/knr/" + name, k.Float64MultiArray)
    q = Qos(Policy.Reliability.BestEffort, Policy.Durability.Volatile, k.xcdr1_policy())
    r = DataReader(dp, t, qos=q)
    deadline = time.time() + 5
    while time.time() < deadline and not r.get_matched_publications():
        time.sleep(0.05)
    pubs = r.get_matched_publications()
    if not pubs:
        print(name, "no publisher"); sys.exit(1)
    q = r.get_matched_publication_data(pubs[0]).qos
    print(name, q[Policy.Durability], q[Policy.History], q[Policy.Reliability])
"#,
        dir = root().join("launch_scripts").display()
    );
    let out = Command::new("python3")
        .args(["-c", &script])
        .env("ROS_DOMAIN_ID", domain.to_string())
        .output()
        .unwrap();
    ctl.kill();
    let text = String::from_utf8_lossy(&out.stdout);
    eprintln!("{text}{}", String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success());
    let line = |n: &str| {
        text.lines()
            .find(|l| l.starts_with(n))
            .unwrap_or("")
            .to_string()
    };
    // the file's durability and the `-p` reliability, merged (history is not in discovery
    // data: depth is checked by config::tests)
    assert!(line("command").contains("TransientLocal"), "{text}");
    assert!(line("command").contains("BestEffort"), "{text}");
}

/// The real-time settings (ros2_control_node's three) reach the node and are applied or
/// refused by name in the summary; the loop statistics in ros2_control's form are there; a
/// negative CPU is a one-line error naming the key.
#[test]
fn realtime_settings_are_applied_or_refused_by_name() {
    require_isolation();
    let dir = tempfile::tempdir().unwrap();
    let cfg = write(dir.path(), "vdp.yaml", &config_text("van_der_pol"));
    let summary = dir.path().join("s.json");
    let run = |params: &[&str]| {
        let st = Command::new(KNR)
            .env("ROS_DOMAIN_ID", "93")
            .args(["controller", "--config"])
            .arg(&cfg)
            .args(["--duration", "2", "--summary"])
            .arg(&summary)
            .arg("--ros-args")
            .args(params)
            .output()
            .unwrap();
        (
            st.status.success(),
            String::from_utf8_lossy(&st.stderr).to_string(),
        )
    };
    let (ok, err) = run(&[]);
    assert!(ok, "{err}");
    let s = crate::common::summary(&summary);
    let rt = &s["details"]["realtime"];
    for k in [
        "thread_priority",
        "dds_thread_priority",
        "cpu_affinity",
        "lock_memory",
    ] {
        assert_eq!(rt[k], "off", "{k}: {rt}");
    }
    let cpu = *knr::rt::affinity().unwrap().last().unwrap();
    let pin = format!("controller.cpu_affinity:=[{cpu}]");
    let (ok, err) = run(&[
        "-p",
        "controller.thread_priority:=10",
        "-p",
        &pin,
        "-p",
        "controller.lock_memory:=true",
    ]);
    assert!(ok, "{err}");
    let s = crate::common::summary(&summary);
    let rt = &s["details"]["realtime"];
    eprintln!("realtime: {rt}");
    for (k, granted) in [
        ("thread_priority", "SCHED_FIFO 10".to_string()),
        // the DDS event loop's thread, which delivers the states, at the loop's priority
        ("dds_thread_priority", "SCHED_FIFO 10".to_string()),
        ("cpu_affinity", format!("[{cpu}]")),
        ("lock_memory", "locked".to_string()),
    ] {
        let v = rt[k].as_str().unwrap();
        assert!(v == granted || v.starts_with("refused: "), "{k}: {v}");
    }
    // ros2_control's statistics: one execution time per tick, one period between ticks
    let ticks = s["ticks"].as_u64().unwrap();
    assert_eq!(s["execution_time_us"]["count"].as_u64(), Some(ticks), "{s}");
    assert_eq!(
        s["periodicity_hz"]["count"].as_u64(),
        Some(ticks - 1),
        "{s}"
    );
    assert!(s["overruns"].as_u64().unwrap() <= s["missed_ticks"].as_u64().unwrap());
    assert!(
        s["period_jitter_us"]["p999"].as_f64().unwrap()
            <= s["period_jitter_us"]["max"].as_f64().unwrap()
    );
    let (ok, err) = run(&["-p", "controller.cpu_affinity:=[0, -1]"]);
    assert!(!ok);
    let lines: Vec<&str> = err.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(lines.len(), 1, "{err}");
    assert!(lines[0].contains("controller.cpu_affinity[1]"), "{err}");
}
