//! The message adapters (`io.*`) against a robot we did not write: Cyclone DDS peers
//! (`launch_scripts/robot_cyclonedds.py`, `trajectory_cyclonedds.py`) speak
//! `sensor_msgs/JointState`, `nav_msgs/Odometry`, `geometry_msgs/PoseStamped` out and
//! `Float64MultiArray` (forward_command_controller), `Twist`, `TwistStamped` in, and send
//! `trajectory_msgs/JointTrajectory` and `nav_msgs/Path` references, with ROS 2 naming and
//! rclpy's QoS. Each test scores the robot's own log against the reference it was sent.

use crate::common::*;
use std::path::Path;
use std::time::Duration;

/// The robot's log: (system time, state) per published state.
fn robot_log(path: &Path) -> Vec<(f64, Vec<f64>)> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .map(|v| {
            let x = v["x"].as_array().unwrap();
            (
                v["wall"].as_f64().unwrap(),
                x.iter().map(|x| x.as_f64().unwrap()).collect(),
            )
        })
        .collect()
}

/// A sent trajectory: its start (system time) and samples.
struct Sent {
    start: f64,
    times: Vec<f64>,
    values: Vec<Vec<f64>>,
}

fn sent(path: &Path) -> Sent {
    let v = summary(path);
    let nums = |a: &serde_json::Value| -> Vec<f64> {
        a.as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect()
    };
    Sent {
        // a start stamp of 0 means "on receipt": the send time, a millisecond early
        start: v["start_wall"]
            .as_f64()
            .unwrap_or_else(|| f(&v, "sent_wall")),
        times: nums(&v["times"]),
        values: v["values"].as_array().unwrap().iter().map(nums).collect(),
    }
}

impl Sent {
    /// The linearly interpolated reference at system time `wall`, output `j`.
    fn at(&self, wall: f64, j: usize) -> f64 {
        let t = wall - self.start;
        let i = self
            .times
            .partition_point(|s| *s <= t)
            .clamp(1, self.times.len() - 1);
        let (t0, t1) = (self.times[i - 1], self.times[i]);
        let w = ((t - t0) / (t1 - t0)).clamp(0.0, 1.0);
        self.values[i - 1][j] + w * (self.values[i][j] - self.values[i - 1][j])
    }

    /// MSE of outputs `outs` (state indices) against the reference over `[start + from, start
    /// + span]`, and the reference's own variance there (what not following it would cost).
    fn score(&self, log: &[(f64, Vec<f64>)], outs: &[usize], from: f64) -> (f64, f64, usize) {
        let span = *self.times.last().unwrap();
        let win: Vec<&(f64, Vec<f64>)> = log
            .iter()
            .filter(|(w, _)| *w >= self.start + from && *w <= self.start + span)
            .collect();
        assert!(win.len() > 100, "{} robot samples in the window", win.len());
        let (mut e, mut var) = (0.0, 0.0);
        for (j, &o) in outs.iter().enumerate() {
            let r: Vec<f64> = win.iter().map(|(w, _)| self.at(*w, j)).collect();
            let mean = r.iter().sum::<f64>() / r.len() as f64;
            for ((_, x), r) in win.iter().zip(&r) {
                e += (x[o] - r) * (x[o] - r);
                var += (r - mean) * (r - mean);
            }
        }
        (e / win.len() as f64, var / win.len() as f64, win.len())
    }
}

fn io_block(lines: &str) -> String {
    format!("    io:\n{lines}")
}

/// The run's logs, and whether the controller exited 0.
struct Run<'a> {
    dir: &'a Path,
    ok: bool,
}

impl Run<'_> {
    fn check(&self) {
        assert!(
            self.ok,
            "controller failed:\n{}\nrobot:\n{}",
            tail(&self.dir.join("ctl.log")),
            tail(&self.dir.join("robot.log"))
        );
    }
}

fn run<'a>(
    dir: &'a Path,
    domain: u16,
    cfg_text: &str,
    robot_args: &[&str],
    duration: f64,
    trajectory: Option<&[&str]>,
) -> Run<'a> {
    let cfg = write(dir, "robot.yaml", cfg_text);
    let log = dir.join("robot.jsonl");
    let mut args = vec!["--duration", "70", "--log", log.to_str().unwrap()];
    args.extend_from_slice(robot_args);
    let robot = Node::python(domain, "robot_cyclonedds.py", &args, &dir.join("robot.log"));
    let ctl = Node::controller(
        domain,
        &cfg,
        duration,
        &dir.join("summary.json"),
        &dir.join("ctl.log"),
    );
    let traj = trajectory.map(|a| {
        let mut args = a.to_vec();
        let tl = dir.join("trajectory.json");
        let tl = tl.to_str().unwrap().to_string();
        args.extend_from_slice(&["--log", &tl]);
        Node::python(
            domain,
            "trajectory_cyclonedds.py",
            &args,
            &dir.join("trajectory.log"),
        )
    });
    let ok = ctl.wait(Duration::from_secs(duration as u64 + 40));
    if let Some(t) = traj {
        assert!(
            t.wait(Duration::from_secs(20)),
            "trajectory publisher failed:\n{}",
            tail(&dir.join("trajectory.log"))
        );
    }
    robot.terminate();
    Run { dir, ok }
}

/// Van der Pol as a ros2_control joint: JointState in (by name, among other joints), the
/// effort out as forward_command_controller's Float64MultiArray, and a JointTrajectory
/// reference (header stamp 0: start on receipt), interpolated.
#[test]
fn joint_state_in_forward_command_out_follows_a_joint_trajectory() {
    require_isolation();
    require_cyclonedds();
    let dir = tempfile::tempdir().unwrap();
    let text = set_key(
        &drop_reference(&config_text("van_der_pol")),
        "explore_s",
        "10.0",
    );
    let text = text
        + &io_block(
            "      state:\n        type: sensor_msgs/msg/JointState\n        topic: /joint_states\n        fields: [\"position[joint1]\", \"velocity[joint1]\"]\n      command:\n        topic: /effort_controller/commands\n      reference:\n        type: trajectory_msgs/msg/JointTrajectory\n        topic: /knr/joint_trajectory\n        fields: [\"positions[joint1]\"]\n",
        );
    let r = run(
        dir.path(),
        62,
        &text,
        &["--plant", "vdp", "--joints", "base,joint1"],
        40.0,
        Some(&[
            "--type",
            "joint_trajectory",
            "--topic",
            "/knr/joint_trajectory",
            "--joints",
            "base,joint1",
            "--expr",
            "0.1*t; 0.2 + 0.6*sin(0.4*t)",
            "--span",
            "20",
            "--step",
            "0.25",
            "--delay",
            "14",
        ]),
    );
    r.check();
    let s = sent(&dir.path().join("trajectory.json"));
    let log = robot_log(&dir.path().join("robot.jsonl"));
    // the trajectory's second joint is the plant's (values[..][1])
    let s1 = Sent {
        start: s.start,
        times: s.times.clone(),
        values: s.values.iter().map(|v| vec![v[1]]).collect(),
    };
    let (mse, var, n) = s1.score(&log, &[0], 3.0);
    let summ = summary(&dir.path().join("summary.json"));
    eprintln!(
        "JointState + forward command + JointTrajectory: MSE {mse:.3e} over {n} samples (reference variance {var:.3e}); controller's settled MSE {:.3e}",
        f(&summ, "tracking_mse_settled")
    );
    assert_eq!(summ["rejected_messages"], 0);
    assert!(
        std::fs::read_to_string(dir.path().join("ctl.log"))
            .unwrap()
            .contains("new trajectory"),
        "the controller never took the trajectory"
    );
    assert!(var > 0.1, "the trajectory swings: variance {var:e}");
    // measured 2.3e-7; the trajectory's slope is up to 0.24/s, so a time base 20 ms off
    // (previewing the wrong point) alone costs about (0.24 * 0.02)^2 / 2 = 1.2e-5
    assert!(mse < 1e-5, "MSE {mse:e} against variance {var:e}");
}

/// The car as a unicycle mobile base: Odometry in, Twist out (config/unicycle.yaml as
/// shipped), tracking the paper's path.
#[test]
fn odometry_in_twist_out_tracks_the_unicycle_path() {
    require_isolation();
    require_cyclonedds();
    let dir = tempfile::tempdir().unwrap();
    let r = run(
        dir.path(),
        63,
        &config_text("unicycle"),
        &[
            "--plant",
            "unicycle",
            "--state",
            "odometry",
            "--command",
            "twist",
            // odometry sent 20 ms after its sample instant: only its header stamp says so
            "--publish-lag",
            "0.02",
        ],
        45.0,
        None,
    );
    r.check();
    let summ = summary(&dir.path().join("summary.json"));
    let settled = f(&summ, "tracking_mse_settled");
    eprintln!(
        "unicycle over Odometry + Twist: settled MSE {settled:.3e} (tracking_mse {:.3e})",
        f(&summ, "tracking_mse")
    );
    assert_eq!(summ["rejected_messages"], 0);
    // the header stamps are the sample times: each state is 20 ms old when it arrives (with
    // the DDS source timestamps instead, about 0.5 ms)
    let age = f(&summ["state_age_us"], "p50");
    eprintln!("state age p50 {age} us");
    assert!(age > 15_000.0, "state age p50 {age} us");
    // measured 1.5e-5 to 2.5e-5 in three runs with the 20 ms lag (2.1e-6 without it, as
    // `knr demo unicycle`; 9.8e-5 before the v*w basis terms); 10x for the loaded CI VM
    assert!(settled < 2.5e-4, "settled MSE {settled:e}");
    let log = robot_log(&dir.path().join("robot.jsonl"));
    let moved = log.last().unwrap().1[0] - log[0].1[0];
    assert!(moved.abs() > 1.0, "the robot did not move: {moved}");
}

/// PoseStamped in, TwistStamped out, and a timed nav_msgs/Path reference (each pose at its
/// header stamp), interpolated.
#[test]
fn pose_stamped_in_twist_stamped_out_follows_a_timed_path() {
    require_isolation();
    require_cyclonedds();
    let dir = tempfile::tempdir().unwrap();
    let text = drop_reference(&config_text("unicycle"));
    let text = text.replace(
        "        type: nav_msgs/msg/Odometry\n        topic: /odom\n        fields: [pose.pose.position.x, pose.pose.position.y, yaw(pose.pose.orientation)]",
        "        type: geometry_msgs/msg/PoseStamped\n        topic: /pose\n        fields: [pose.position.x, pose.position.y, yaw(pose.orientation)]",
    );
    let text = text.replace(
        "        type: geometry_msgs/msg/Twist\n        topic: /cmd_vel\n        fields: [linear.x, angular.z]",
        "        type: geometry_msgs/msg/TwistStamped\n        topic: /cmd_vel\n        fields: [twist.linear.x, twist.angular.z]\n      reference:\n        type: nav_msgs/msg/Path\n        topic: /plan\n        fields: [pose.position.x, pose.position.y]",
    );
    assert!(text.contains("nav_msgs/msg/Path") && text.contains("PoseStamped"));
    let r = run(
        dir.path(),
        64,
        &text,
        &[
            "--plant",
            "unicycle",
            "--state",
            "pose_stamped",
            "--command",
            "twist_stamped",
        ],
        48.0,
        Some(&[
            "--type",
            "path",
            "--topic",
            "/plan",
            "--expr",
            "2 + 2*sin(0.15*t); 5 - 2*cos(0.15*t)",
            "--span",
            "25",
            "--step",
            "0.5",
            "--delay",
            "20",
            // the poses' stamps begin 2 s after sending: started on receipt instead, the
            // robot would run 0.6 m ahead
            "--start-in",
            "2",
        ]),
    );
    r.check();
    let s = sent(&dir.path().join("trajectory.json"));
    let log = robot_log(&dir.path().join("robot.jsonl"));
    let (mse, var, n) = s.score(&log, &[0, 1], 8.0);
    let summ = summary(&dir.path().join("summary.json"));
    eprintln!(
        "PoseStamped + TwistStamped + Path: MSE {mse:.3e} over {n} samples (reference variance {var:.3e}); controller's settled MSE {:.3e}",
        f(&summ, "tracking_mse_settled")
    );
    assert_eq!(summ["rejected_messages"], 0);
    assert!(var > 1.0, "the path sweeps: variance {var:e}");
    // measured 1.5e-5 to 1.8e-5 (the robot reversing on a model learnt driving forward:
    // 2.5e-3 to 4.7e-2); at 0.3 m/s a time base 0.1 s off alone costs about 9e-4
    assert!(mse < 5e-4, "MSE {mse:e} against variance {var:e}");
}
