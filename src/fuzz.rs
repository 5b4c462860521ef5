//! Entry points of the fuzz targets (`fuzz/`, `cargo +nightly fuzz run TARGET`): each takes
//! untrusted bytes the way a node, the config loader or `knr identify` takes them, and checks
//! what must hold for any input: no panic, and for a message that reaches the controller, a
//! finite command inside the input box.
//!
//! Why in the library and not in `fuzz/`: the same functions replay the committed corpora in
//! a unit test (`fuzz::tests`, stable toolchain, every CI run), so a crash the fuzzer found
//! stays a regression test, and the entry points are compiled and linted with the rest.

use crate::config::Config;
use crate::online::OnlineController;
use crate::wire::adapt::{CommandCodec, CommandMsg, RefUpdate, ReferenceCodec, ReferenceMsg};
use crate::wire::adapt::{StateCodec, StateMsg};
use crate::wire::{self, robot};
use byteorder::{BigEndian, LittleEndian};
use serde::de::DeserializeOwned;
use std::path::Path;

/// An expression (UTF-8 text) over `x1, x2, u1`: parsed, compiled and evaluated.
pub fn expr(data: &[u8]) {
    let Ok(src) = std::str::from_utf8(data) else {
        return;
    };
    let vars = ["x1", "x2", "u1"];
    let _ = crate::expr::parse_with_vars(src, &vars);
    if let Ok(p) = crate::expr::compile_one(src, &vars) {
        let mut out = vec![0.0; p.n_outputs()];
        p.eval(&[0.5, -1.25, 2.0], &mut out);
    }
}

/// A params file (YAML text), then `--ros-args` words (NUL-separated) over a valid file, and
/// a model file (`--model`, YAML): loaded and validated.
pub fn params(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let _ = Config::from_str(text, Path::new("fuzz.yaml"));
    let _ = crate::koopman::KoopmanModel::from_yaml(text);
    #[cfg(feature = "ros")]
    {
        let words: Vec<&str> = text.split('\0').collect();
        if let Ok(args) = crate::ros::args::RosArgs::parse(&words) {
            let _ = args.node_identity("/knr", "controller");
            let mut cfg = crate::config::Config::from_str(VDP, Path::new("vdp.yaml"))
                .expect("the shipped config is valid")
                .to_params();
            for (name, value) in &args.params {
                let Ok(v) = serde_yaml_ng::from_str(value) else {
                    continue;
                };
                crate::config::set_path(&mut cfg, name, v);
            }
            let _ = Config::from_params(cfg, Path::new("(-p)"));
        }
    }
}

const VDP: &str = include_str!("../config/van_der_pol.yaml");
const UNICYCLE: &str = include_str!("../config/unicycle.yaml");

/// The CDR body of a sample after its 4-byte encapsulation header (CDR_BE `00 00`, CDR_LE
/// `00 01`, as RTPS carries it).
fn cdr<T: DeserializeOwned>(sample: &[u8]) -> Option<T> {
    if sample.len() < 4 {
        return None;
    }
    let body = &sample[4..];
    let r = match sample[1] & 1 {
        0 => cdr_encoding::from_bytes::<T, BigEndian>(body),
        _ => cdr_encoding::from_bytes::<T, LittleEndian>(body),
    };
    r.ok().map(|(t, _)| t)
}

/// The controller and the codecs of one config, fed like the node feeds them.
struct Scene {
    core: OnlineController,
    state: StateCodec,
    reference: ReferenceCodec,
    command: CommandCodec,
    cfg: Config,
    t: f64,
}

impl Scene {
    fn new(text: &str) -> Scene {
        let cfg = Config::from_str(text, Path::new("fuzz.yaml")).expect("a valid scene config");
        let (n, m, k) = (cfg.plant.n(), cfg.plant.m(), cfg.controller.outputs.len());
        Scene {
            core: OnlineController::new(&cfg, None).expect("a valid scene config"),
            state: StateCodec::new(&cfg.io.state, n),
            reference: ReferenceCodec::new(&cfg.io.reference, k),
            command: CommandCodec::new(&cfg.io.command, m),
            cfg,
            t: 0.0,
        }
    }

    fn state(&mut self, msg: StateMsg) {
        if let Ok((x, _stamp)) = self.state.decode(&msg) {
            let _ = self.core.on_state(self.t, x);
        }
        self.tick();
    }

    fn reference(&mut self, msg: ReferenceMsg) {
        match self.reference.decode(&msg) {
            Ok(RefUpdate::Setpoint(v)) => {
                let _ = self.core.on_reference(&v);
            }
            Ok(RefUpdate::Trajectory(s)) => {
                // a stamp is read against a fixed "now" of 1e9 s of ROS time
                let t0 = s
                    .start_ns
                    .map_or(self.t, |ns| self.t + ns as f64 * 1e-9 - 1e9);
                let times = s.times_s.iter().map(|t| t0 + t).collect();
                let _ = self.core.on_trajectory(self.t, times, s.values, &s.angles);
            }
            Err(_) => self
                .core
                .count_rejected(crate::online::inputs::Reject::Undecodable),
        }
        self.tick();
    }

    /// One tick; the command must be finite and inside `[u_min, u_max]`.
    fn tick(&mut self) {
        self.t += self.cfg.controller.dt();
        self.core.tick(self.t);
        let c = &self.cfg.controller;
        for (j, u) in self.core.command().iter().enumerate() {
            assert!(
                u.is_finite() && *u >= c.u_min[j] && *u <= c.u_max[j],
                "command {j} = {u} outside [{}, {}]",
                c.u_min[j],
                c.u_max[j]
            );
        }
    }
}

fn unicycle(state: &str, command: &str, reference: &str) -> String {
    let io = format!("    io:\n      state:\n{state}      command:\n{command}{reference}");
    let base = drop_reference(UNICYCLE);
    let start = base.find("    io:\n").expect("unicycle.yaml has io");
    let end = base[start..]
        .find("    sim:\n")
        .map(|e| start + e)
        .expect("io is followed by sim");
    format!("{}{io}{}", &base[..start], &base[end..])
}

/// The config without `controller.reference` (a reference topic is read only then).
fn drop_reference(text: &str) -> String {
    let mut out = String::new();
    let mut skipping = false;
    for line in text.lines() {
        if line.starts_with("      reference:") {
            skipping = true;
            continue;
        }
        if skipping && (line.starts_with("        ") || line.trim().is_empty()) {
            continue;
        }
        skipping = false;
        out.push_str(line);
        out.push('\n');
    }
    out
}

thread_local! {
    static SCENES: std::cell::RefCell<Vec<Scene>> = std::cell::RefCell::new(scenes());
}

/// Van der Pol with every port a Float64MultiArray, and the unicycle with the robot types.
fn scenes() -> Vec<Scene> {
    let odom = "        type: nav_msgs/msg/Odometry\n        topic: /odom\n        fields: [pose.pose.position.x, pose.pose.position.y, yaw(pose.pose.orientation)]\n";
    let pose = "        type: geometry_msgs/msg/PoseStamped\n        topic: /pose\n        fields: [pose.position.x, pose.position.y, yaw(pose.orientation)]\n";
    let joints = "        type: sensor_msgs/msg/JointState\n        topic: /joint_states\n        fields: [\"position[x]\", \"position[y]\", \"position[theta]\"]\n";
    let twist = "        type: geometry_msgs/msg/Twist\n        topic: /cmd_vel\n        fields: [linear.x, angular.z]\n";
    let twist_st = "        type: geometry_msgs/msg/TwistStamped\n        topic: /cmd_vel\n        fields: [twist.linear.x, twist.angular.z]\n";
    let path = "      reference:\n        type: nav_msgs/msg/Path\n        topic: /plan\n        fields: [pose.position.x, pose.position.y]\n";
    let traj = "      reference:\n        type: trajectory_msgs/msg/JointTrajectory\n        topic: /traj\n        fields: [\"positions[x]\", \"positions[y]\"]\n";
    vec![
        Scene::new(&drop_reference(VDP)),
        Scene::new(&unicycle(odom, twist, path)),
        Scene::new(&unicycle(pose, twist_st, traj)),
        Scene::new(&unicycle(joints, twist, "")),
    ]
}

/// One sample of any type a node accepts: the first byte picks the type (and the scene), the
/// rest is the serialized payload as RTPS carries it (encapsulation header, CDR body). Topics
/// go through their codec into the controller, which ticks; services and the clock are decoded
/// and handled as the nodes handle them.
pub fn message(data: &[u8]) {
    let Some((&pick, sample)) = data.split_first() else {
        return;
    };
    SCENES.with(|s| {
        let mut scenes = s.borrow_mut();
        match pick % 16 {
            0 => on_array(&mut scenes[0], pick, sample),
            1 => state_msg(
                &mut scenes[1],
                cdr::<robot::Odometry>(sample).map(|o| StateMsg::Odometry(Box::new(o))),
            ),
            2 => state_msg(&mut scenes[2], cdr(sample).map(StateMsg::Pose)),
            3 => state_msg(&mut scenes[3], cdr(sample).map(StateMsg::Joints)),
            4 => ref_msg(&mut scenes[1], cdr(sample).map(ReferenceMsg::Path)),
            5 => ref_msg(&mut scenes[2], cdr(sample).map(ReferenceMsg::Trajectory)),
            6 => {
                let _ = cdr::<robot::Twist>(sample)
                    .map(|t| scenes[1].command.decode(&CommandMsg::Twist(t)).is_ok());
            }
            7 => {
                let _ = cdr::<robot::TwistStamped>(sample).map(|t| {
                    scenes[2]
                        .command
                        .decode(&CommandMsg::TwistStamped(t))
                        .is_ok()
                });
            }
            8 => {
                let _ = cdr::<wire::Float64MultiArray>(sample)
                    .map(|a| scenes[0].command.decode(&CommandMsg::Array(a)).is_ok());
            }
            9 => {
                // the plant checks length and finiteness before it resets; the values then
                // reach the controller as its next state
                if let Some(r) = cdr::<wire::ResetStateRequest>(sample) {
                    let data = r.state;
                    scenes[0].state(StateMsg::Array(wire::Float64MultiArray {
                        layout: Default::default(),
                        data,
                    }));
                }
            }
            10 => {
                let _ = cdr::<wire::Clock>(sample).map(|c| robot::time_ns(&c.clock));
            }
            11 => {
                let _ = cdr::<wire::SetBoolRequest>(sample);
                let _ = cdr::<wire::TriggerRequest>(sample);
            }
            _ => services(&scenes[0].cfg, pick, sample),
        }
    });
}

fn on_array(scene: &mut Scene, pick: u8, sample: &[u8]) {
    let Some(a) = cdr::<wire::Float64MultiArray>(sample) else {
        return;
    };
    if pick & 0x10 == 0 {
        scene.state(StateMsg::Array(a));
    } else {
        scene.reference(ReferenceMsg::Array(a));
    }
}

fn state_msg(scene: &mut Scene, msg: Option<StateMsg>) {
    if let Some(m) = msg {
        scene.state(m);
    }
}

fn ref_msg(scene: &mut Scene, msg: Option<ReferenceMsg>) {
    if let Some(m) = msg {
        scene.reference(m);
    }
}

/// Parameter services (set, get, describe, list) and lifecycle requests.
#[cfg(feature = "ros")]
fn services(cfg: &Config, pick: u8, sample: &[u8]) {
    use crate::ros::lifecycle;
    use ros2_client::rcl_interfaces as rcl;
    match pick % 16 {
        12 => {
            if let Some(r) = cdr::<rcl::SetParametersRequest>(sample) {
                let mut p = crate::ros::params::Params::new(cfg);
                if p.set(&r.parameter).is_err() {
                    // refused: the running values are unchanged
                    assert_eq!(
                        p.dump("/knr/controller"),
                        crate::ros::params::Params::new(cfg).dump("/knr/controller")
                    );
                }
            }
        }
        13 => {
            if let Some(r) = cdr::<rcl::GetParametersRequest>(sample) {
                let p = crate::ros::params::Params::new(cfg);
                for n in &r.names {
                    let _ = p.get(n);
                    let _ = p.describe(n);
                }
            }
        }
        14 => {
            let _ = cdr::<rcl::ListParametersRequest>(sample);
            let _ = cdr::<rcl::DescribeParametersRequest>(sample);
        }
        _ => {
            if let Some(r) = cdr::<lifecycle::ChangeStateRequest>(sample) {
                let mut l = lifecycle::Lifecycle::new();
                let _ = l.change(&r.transition);
            }
        }
    }
}

#[cfg(not(feature = "ros"))]
fn services(_cfg: &Config, _pick: u8, _sample: &[u8]) {}

/// An MCAP file (bytes) as `knr identify` and `knr plot` read it.
#[cfg(feature = "record")]
pub fn mcap(data: &[u8]) {
    let Ok(bag) = crate::record::Bag::from_bytes("fuzz.mcap", data) else {
        return;
    };
    let cfg = Config::from_str(VDP, Path::new("vdp.yaml")).expect("valid");
    let _ = crate::record::identify::identify(&bag, &cfg, &Default::default());
    let _ = crate::record::scenario::series(&bag, &cfg);
}

/// Seed inputs of each target (what a well-behaved peer sends): `(target, name, bytes)`.
/// `launch_scripts/fuzz.sh` writes them into `fuzz/corpus/TARGET/` before fuzzing.
#[cfg(feature = "ros")]
pub fn seeds() -> Vec<(&'static str, String, Vec<u8>)> {
    use crate::wire::{Header, Time};
    use serde::Serialize;
    fn sample<T: Serialize>(pick: u8, m: &T) -> Vec<u8> {
        let mut v = vec![pick, 0, 1, 0, 0];
        v.extend(cdr_encoding::to_vec::<T, LittleEndian>(m).expect("serializable"));
        v
    }
    let mut out = Vec::new();
    for (i, e) in [
        "x1*cos(x2) + u1",
        "sin(x1)^2 - 3e-2*x2",
        "tanh(u1)/(1 + x1^2)",
        "max(x1, -2)*sqrt(abs(x2))",
    ]
    .iter()
    .enumerate()
    {
        out.push(("expr", format!("seed_{i}"), e.as_bytes().to_vec()));
    }
    out.push(("params", "vdp".into(), VDP.as_bytes().to_vec()));
    out.push(("params", "unicycle".into(), UNICYCLE.as_bytes().to_vec()));
    let args = "--ros-args\0-p\0controller.alpha:=12.5\0-r\0__ns:=/robot1\0--log-level\0debug";
    out.push(("params", "ros_args".into(), args.as_bytes().to_vec()));
    let header = Header {
        stamp: Time {
            sec: 1_000_000_000,
            nanosec: 5,
        },
        frame_id: "odom".into(),
    };
    let arr = |d: Vec<f64>| wire::Float64MultiArray {
        layout: Default::default(),
        data: d,
    };
    let pose = robot::Pose::default();
    let m = &mut out;
    let mut push = |name: &str, bytes: Vec<u8>| m.push(("message", name.to_string(), bytes));
    push("state_array", sample(0, &arr(vec![0.1, -0.2])));
    push("reference_array", sample(0x10, &arr(vec![0.3])));
    push(
        "odometry",
        sample(
            1,
            &robot::Odometry {
                header: header.clone(),
                ..Default::default()
            },
        ),
    );
    push(
        "pose",
        sample(
            2,
            &robot::PoseStamped {
                header: header.clone(),
                pose,
            },
        ),
    );
    push(
        "joints",
        sample(
            3,
            &robot::JointState {
                header: header.clone(),
                name: vec!["x".into(), "y".into(), "theta".into()],
                position: vec![0.0, 0.5, 1.0],
                velocity: vec![],
                effort: vec![],
            },
        ),
    );
    push(
        "path",
        sample(
            4,
            &robot::Path {
                header: header.clone(),
                poses: vec![
                    robot::PoseStamped {
                        header: header.clone(),
                        pose
                    };
                    3
                ],
            },
        ),
    );
    push(
        "trajectory",
        sample(
            5,
            &robot::JointTrajectory {
                header: header.clone(),
                joint_names: vec!["x".into(), "y".into()],
                points: vec![robot::JointTrajectoryPoint {
                    positions: vec![0.5, 0.5],
                    time_from_start: robot::Duration { sec: 1, nanosec: 0 },
                    ..Default::default()
                }],
            },
        ),
    );
    push("twist", sample(6, &robot::Twist::default()));
    push(
        "twist_stamped",
        sample(
            7,
            &robot::TwistStamped {
                header: header.clone(),
                twist: robot::Twist::default(),
            },
        ),
    );
    push("command_array", sample(8, &arr(vec![0.5])));
    push(
        "reset_state",
        sample(
            9,
            &wire::ResetStateRequest {
                state: vec![0.1, 0.2],
            },
        ),
    );
    push(
        "clock",
        sample(
            10,
            &wire::Clock {
                clock: Time { sec: 3, nanosec: 0 },
            },
        ),
    );
    push("set_bool", sample(11, &wire::SetBoolRequest { data: true }));
    use ros2_client::parameters::raw;
    let value = raw::ParameterValue {
        ptype: 3,
        boolean_value: false,
        int_value: 0,
        double_value: 12.5,
        string_value: String::new(),
        byte_array: vec![],
        bool_array: vec![],
        int_array: vec![],
        double_array: vec![],
        string_array: vec![],
    };
    let set = ros2_client::rcl_interfaces::SetParametersRequest {
        parameter: vec![raw::Parameter {
            name: "controller.alpha".into(),
            value,
        }],
    };
    push("set_parameters", sample(12, &set));
    let get = ros2_client::rcl_interfaces::GetParametersRequest {
        names: vec!["controller.alpha".into(), "koopman.ridge".into()],
    };
    push("get_parameters", sample(13, &get));
    let change = crate::ros::lifecycle::ChangeStateRequest {
        transition: crate::ros::lifecycle::Transition {
            id: 1,
            label: "configure".into(),
        },
    };
    push("change_state", sample(15, &change));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One input through one target: `KNR_FUZZ=TARGET:FILE cargo test --release --lib
    /// fuzz::tests::replay_one -- --ignored` (to sort crash files on the stable toolchain).
    #[test]
    #[ignore]
    fn replay_one() {
        let spec = std::env::var("KNR_FUZZ").expect("KNR_FUZZ=TARGET:FILE");
        let (target, file) = spec.split_once(':').expect("TARGET:FILE");
        let data = std::fs::read(file).unwrap();
        match target {
            "expr" => expr(&data),
            "params" => params(&data),
            "message" => message(&data),
            _ => mcap(&data),
        }
    }

    /// Writes the seeds into fuzz/corpus/ (run by launch_scripts/fuzz.sh).
    #[test]
    #[ignore]
    fn write_fuzz_seeds() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz/corpus");
        for (target, name, bytes) in seeds() {
            let dir = root.join(target);
            std::fs::create_dir_all(&dir).unwrap();
            std::fs::write(dir.join(name), bytes).unwrap();
        }
    }

    #[test]
    fn the_seeds_pass_every_target() {
        for (target, _, bytes) in seeds() {
            match target {
                "expr" => expr(&bytes),
                "params" => params(&bytes),
                _ => message(&bytes),
            }
        }
    }

    /// Every committed corpus and crash file through its target (the fuzzer's regression
    /// suite, on the stable toolchain).
    #[test]
    fn the_fuzz_corpora_replay_without_a_panic() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz");
        type Target = (&'static str, fn(&[u8]));
        let targets: [Target; 4] = [
            ("expr", expr),
            ("params", params),
            ("message", message),
            ("mcap", mcap),
        ];
        let mut replayed = 0;
        for (name, f) in targets {
            for dir in ["corpus", "regressions"] {
                let Ok(entries) = std::fs::read_dir(root.join(dir).join(name)) else {
                    continue;
                };
                for e in entries.flatten() {
                    f(&std::fs::read(e.path()).unwrap());
                    replayed += 1;
                }
            }
        }
        assert!(replayed >= 4, "no corpora under {}", root.display());
    }
}
