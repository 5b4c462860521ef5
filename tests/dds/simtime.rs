//! Simulated time: `knr plant --clock --speed 10` drives a `use_sim_time` controller through
//! `/clock` (rosgraph_msgs/msg/Clock); and a Cyclone DDS participant's `/clock` drives the
//! controller's ticks. Runs inside the private network namespace. Wall time is not asserted;
//! `--speed 10` is checked as a ratio (simulated seconds per wall second, at least 2).

use crate::common::*;
use std::process::Command;
use std::time::{Duration, Instant};

/// `knr plant ARGS --config CFG`.
fn sim_plant(domain: u16, cfg: &std::path::Path, args: &[&str], log: &std::path::Path) -> Node {
    Node::spawn(
        "knr plant",
        domain,
        Command::new(KNR).args(args).arg("--config").arg(cfg),
        log,
    )
}

#[test]
fn plant_clock_at_speed_10_gives_the_real_time_tracking() {
    require_isolation();
    let dir = tempfile::tempdir().unwrap();
    let domain = 99;
    let cfg = write(dir.path(), "vdp.yaml", &config_text("van_der_pol"));
    let t0 = Instant::now();
    let plant = sim_plant(
        domain,
        &cfg,
        // simulated seconds: outlives the controller's 45 s from its first /clock, however
        // late discovery lets it start
        &["plant", "--clock", "--speed", "10", "--duration", "120"],
        &dir.path().join("plant.log"),
    );
    let summary = dir.path().join("s.json");
    let ctl = controller_with(
        domain,
        &cfg,
        45.0,
        &summary,
        &[
            "--ros-args",
            "-p",
            "use_sim_time:=true",
            "-p",
            "controller.trigger:=state",
        ],
        &dir.path().join("ctl.log"),
    );
    assert!(
        ctl.wait(Duration::from_secs(60)),
        "{}",
        tail(&dir.path().join("ctl.log"))
    );
    let wall = t0.elapsed().as_secs_f64();
    plant.terminate();
    let s = crate::common::summary(&summary);
    let settled = f(&s, "tracking_mse_settled");
    let ticks = s["ticks"].as_u64().unwrap();
    let speed = 45.0 / wall;
    eprintln!("45 simulated s in {wall:.1} s wall ({speed:.1}x real time); ticks {ticks}; settled MSE {settled:.3e} (real time, same config: 2.5e-7)");
    // measured 2.0e-7 (9.1e-7 and 1.0e-6 in other runs); a real-time DDS figure on a loaded
    // 2-core VM, so 20x the usual 2.5e-7 (5x the worst seen); a tick 9 ms late without
    // compensation (7.2e-6 in process, online::tests) fails
    assert!(settled <= 5e-6, "{settled:e}");
    // --speed 10: 45 simulated s took 4.6 s (9.8x); the wall time also holds process start
    // and discovery, and the machine is shared, so at least 2x (a plant at real time: < 1x)
    assert!(speed >= 2.0, "{speed:.2}x real time with --speed 10");
    // one tick per simulated state: 100 Hz over 45 s, less discovery and the first fit
    assert!(ticks >= 4000, "{ticks} ticks");
    assert!(
        f(&s, "explore_s") >= 19.9 && f(&s, "explore_s") <= 21.5,
        "explore on simulated time: {s}"
    );
}

#[test]
fn cyclone_clock_drives_the_ticks() {
    require_isolation();
    require_cyclonedds();
    let dir = tempfile::tempdir().unwrap();
    let domain = 100;
    let cfg = write(dir.path(), "vdp.yaml", &config_text("van_der_pol"));
    let summary = dir.path().join("s.json");
    let ctl = controller_with(
        domain,
        &cfg,
        5.0,
        &summary,
        &["--ros-args", "-p", "use_sim_time:=true"],
        &dir.path().join("ctl.log"),
    );
    // rosgraph_msgs/msg/Clock from Cyclone: 0 .. 6 s of ROS time in 1 ms steps, 5x real time
    let script = r#"
import sys, time
from dataclasses import dataclass, field
from cyclonedds.domain import DomainParticipant
from cyclonedds.topic import Topic
from cyclonedds.pub import DataWriter
from cyclonedds.core import Qos, Policy
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import int32, uint32
from cyclonedds.util import duration
@dataclass
class Time(IdlStruct, typename="builtin_interfaces.msg.dds_.Time_"):
    sec: int32 = 0
    nanosec: uint32 = 0
@dataclass
class Clock(IdlStruct, typename="rosgraph_msgs.msg.dds_.Clock_"):
    clock: Time = field(default_factory=Time)
dp = DomainParticipant(int(sys.argv[1]))
qos = Qos(Policy.Reliability.BestEffort, Policy.Durability.Volatile, Policy.History.KeepLast(1),
          Policy.DataRepresentation(use_cdrv0_representation=True))
w = DataWriter(dp, Topic(dp, "rt/clock", Clock), qos=qos)
# discovery: until the controller's /clock reader is matched (30 s at most), then a little
# for its side of the match
end = time.monotonic() + 30.0
while not w.get_matched_subscriptions() and time.monotonic() < end:
    time.sleep(0.01)
time.sleep(0.3)
for k in range(6001):
    ns = k * 1_000_000
    w.write(Clock(Time(ns // 1_000_000_000, ns % 1_000_000_000)))
    time.sleep(0.0002)
time.sleep(1.0)
"#;
    let out = Command::new("python3")
        .args(["-c", script, &domain.to_string()])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        ctl.wait(Duration::from_secs(30)),
        "{}",
        tail(&dir.path().join("ctl.log"))
    );
    let s = crate::common::summary(&summary);
    let ticks = s["ticks"].as_u64().unwrap();
    eprintln!("ticks on Cyclone's /clock over 5 s of ROS time: {ticks}");
    // 100 Hz on ROS time for 5 s; the clock is best effort (a few samples may be lost)
    assert!((450..=501).contains(&ticks), "{ticks}");
    // without a state, every tick is safe
    assert_eq!(s["details"]["track_s"], 0.0);
}

fn lockstep_run(
    dir: &std::path::Path,
    tag: &str,
    domain: u16,
) -> (serde_json::Value, Vec<serde_json::Value>) {
    let cfg = write(dir, "vdp.yaml", &config_text("van_der_pol"));
    let plant = sim_plant(
        domain,
        &cfg,
        &[
            "plant",
            "--clock",
            "--lockstep",
            "--speed",
            "50",
            "--duration",
            "40",
        ],
        &dir.join(format!("{tag}.plant.log")),
    );
    let summary = dir.join(format!("{tag}.json"));
    let trace = dir.join(format!("{tag}.trace.json"));
    let ctl = controller_with(
        domain,
        &cfg,
        30.0,
        &summary,
        &[
            "--trace",
            trace.to_str().unwrap(),
            "--ros-args",
            "-p",
            "use_sim_time:=true",
            "-p",
            "controller.trigger:=state",
            "-p",
            "koopman.fit_inline:=true",
            "-p",
            "controller.status_decimation:=7",
        ],
        &dir.join(format!("{tag}.ctl.log")),
    );
    assert!(
        ctl.wait(Duration::from_secs(120)),
        "{}",
        tail(&dir.join(format!("{tag}.ctl.log")))
    );
    plant.terminate();
    let t: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&trace).unwrap()).unwrap();
    let rows = t["rows"].as_array().unwrap().clone();
    (crate::common::summary(&summary), rows)
}

#[test]
fn lockstep_runs_are_bit_identical() {
    require_isolation();
    let dir = tempfile::tempdir().unwrap();
    let (s1, r1) = lockstep_run(dir.path(), "a", 101);
    let (s2, r2) = lockstep_run(dir.path(), "b", 102);
    eprintln!(
        "lockstep: settled MSE {} and {}; {} and {} ticks",
        s1["tracking_mse_settled"],
        s2["tracking_mse_settled"],
        r1.len(),
        r2.len()
    );
    // lockstep is deterministic (bit-identical, below): measured 1.96e-7, 10x that
    let settled = f(&s1, "tracking_mse_settled");
    assert!(settled <= 2e-6, "{settled:e}");
    // README: status every `status_decimation` ticks (7 here)
    let ticks = s1["ticks"].as_u64().unwrap();
    let status = s1["details"]["published"]["status"].as_u64().unwrap();
    eprintln!("status_decimation 7: {status} status messages over {ticks} ticks");
    assert_eq!(status, ticks / 7, "{status} status over {ticks} ticks");
    // the same commands at the same simulated times, bit for bit, over the common stretch
    let n = r1.len().min(r2.len());
    assert!(n > 2500, "{n} ticks");
    for i in 0..n {
        assert_eq!(r1[i]["t"], r2[i]["t"], "tick {i} time");
        assert_eq!(r1[i]["u"], r2[i]["u"], "tick {i} command");
    }
}
