//! The message adapters' codecs: a port's configured fields (`config::io`) read from and
//! written into its wire message.
//!
//! Why codecs apart from the nodes: the controller and the plant node use the same rules in
//! opposite directions (the controller decodes states and encodes commands, the plant node
//! the reverse), and the tests check each rule without DDS. A codec is built once per port;
//! decoding a state or encoding a command reuses its buffers (a JointState's names are looked
//! up by the index that matched last time first); what ros2-client's typed `publish` and its
//! deserialization allocate (a message by value) is theirs.
//!
//! Angles read as `yaw(...)` (and roll, pitch) are unwrapped against the previous value of
//! the same field: odometry wraps yaw into (-pi, pi], and a jump of 2 pi in a state would look
//! like a plant change to the learner.

use super::robot::*;
use super::{Float64MultiArray, Header, Time};
use crate::config::io::{
    Angle, Axis, CommandType, Field, JointArray, Port, PortType, PoseField, QuatPart,
    ReferenceType, StateType, TwistField,
};
use std::f64::consts::PI;

/// A state message of any configured type.
#[derive(Clone, Debug, PartialEq)]
pub enum StateMsg {
    /// `std_msgs/msg/Float64MultiArray`.
    Array(Float64MultiArray),
    /// `sensor_msgs/msg/JointState`.
    Joints(JointState),
    /// `nav_msgs/msg/Odometry` (boxed: its two covariances make it 700 bytes).
    Odometry(Box<Odometry>),
    /// `geometry_msgs/msg/PoseStamped`.
    Pose(PoseStamped),
}

/// A command message of any configured type.
#[derive(Clone, Debug, PartialEq)]
pub enum CommandMsg {
    /// `std_msgs/msg/Float64MultiArray`.
    Array(Float64MultiArray),
    /// `geometry_msgs/msg/Twist`.
    Twist(Twist),
    /// `geometry_msgs/msg/TwistStamped`.
    TwistStamped(TwistStamped),
}

/// A reference message of any configured type.
#[derive(Clone, Debug, PartialEq)]
pub enum ReferenceMsg {
    /// A setpoint.
    Array(Float64MultiArray),
    /// `trajectory_msgs/msg/JointTrajectory`.
    Trajectory(JointTrajectory),
    /// `nav_msgs/msg/Path`.
    Path(Path),
}

/// A message that lacks a configured field, or holds a bad value.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{port}: {reason}")]
pub struct AdaptError {
    /// `state`, `command` or `reference`.
    pub port: &'static str,
    /// What is missing or wrong.
    pub reason: String,
}

fn err<T>(port: &'static str, reason: String) -> Result<T, AdaptError> {
    Err(AdaptError { port, reason })
}

/// What a reference message asks for.
#[derive(Clone, Debug, PartialEq)]
pub enum RefUpdate {
    /// Hold these values.
    Setpoint(Vec<f64>),
    /// Follow these samples, interpolated.
    Trajectory(TimedSamples),
}

/// A timed trajectory as received: times relative to its start.
#[derive(Clone, Debug, PartialEq)]
pub struct TimedSamples {
    /// The start in ROS time (ns); `None`: when received (a header stamp of 0).
    pub start_ns: Option<i64>,
    /// Sample times after the start (s), strictly increasing.
    pub times_s: Vec<f64>,
    /// Row-major samples, one value per output per time.
    pub values: Vec<f64>,
    /// Per output: an angle read as `yaw(...)`/`roll`/`pitch` (unwrapped along the trajectory;
    /// the controller moves it by whole turns to the output's own unwrapped value).
    pub angles: Vec<bool>,
}

/// A stamp in ns, `None` when zero (not set).
fn stamp_of(h: &Header) -> Option<i64> {
    Some(time_ns(&h.stamp)).filter(|ns| *ns != 0)
}

fn vec3(v: &Vector3, a: Axis) -> f64 {
    match a {
        Axis::X => v.x,
        Axis::Y => v.y,
        Axis::Z => v.z,
    }
}

fn vec3_mut(v: &mut Vector3, a: Axis) -> &mut f64 {
    match a {
        Axis::X => &mut v.x,
        Axis::Y => &mut v.y,
        Axis::Z => &mut v.z,
    }
}

/// Roll, pitch, yaw of a quaternion (tf2's `Matrix3x3::getRPY` convention), of any norm: a
/// quaternion that is not quite unit gives the angles of its rotation, as in tf2.
fn euler(q: &Quaternion, a: Angle) -> f64 {
    let (x, y, z, w) = (q.x, q.y, q.z, q.w);
    let n2 = x * x + y * y + z * z + w * w;
    match a {
        Angle::Roll => (2.0 * (w * x + y * z)).atan2(w * w - x * x - y * y + z * z),
        Angle::Pitch => (2.0 * (w * y - z * x) / n2).clamp(-1.0, 1.0).asin(),
        Angle::Yaw => (2.0 * (w * z + x * y)).atan2(w * w + x * x - y * y - z * z),
    }
}

/// The quaternion of roll, pitch, yaw.
fn from_rpy(r: f64, p: f64, y: f64) -> Quaternion {
    let (sr, cr) = (0.5 * r).sin_cos();
    let (sp, cp) = (0.5 * p).sin_cos();
    let (sy, cy) = (0.5 * y).sin_cos();
    Quaternion {
        x: sr * cp * cy - cr * sp * sy,
        y: cr * sp * cy + sr * cp * sy,
        z: cr * cp * sy - sr * sp * cy,
        w: cr * cp * cy + sr * sp * sy,
    }
}

/// `raw` moved by whole turns to be nearest `prev`.
fn unwrap(prev: Option<f64>, raw: f64) -> f64 {
    match prev {
        Some(p) if p.is_finite() && raw.is_finite() => {
            raw + 2.0 * PI * ((p - raw) / (2.0 * PI)).round()
        }
        _ => raw,
    }
}

fn pose_get(p: &Pose, f: PoseField) -> f64 {
    match f {
        PoseField::Position(a) => vec3(&p.position, a),
        PoseField::Orientation(q) => match q {
            QuatPart::X => p.orientation.x,
            QuatPart::Y => p.orientation.y,
            QuatPart::Z => p.orientation.z,
            QuatPart::W => p.orientation.w,
        },
        PoseField::Euler(a) => euler(&p.orientation, a),
    }
}

fn twist_get(t: &Twist, f: TwistField) -> f64 {
    match f {
        TwistField::Linear(a) => vec3(&t.linear, a),
        TwistField::Angular(a) => vec3(&t.angular, a),
    }
}

fn twist_set(t: &mut Twist, f: TwistField, v: f64) {
    match f {
        TwistField::Linear(a) => *vec3_mut(&mut t.linear, a) = v,
        TwistField::Angular(a) => *vec3_mut(&mut t.angular, a) = v,
    }
}

/// Write the pose fields of `values` into `p`: positions and quaternion parts as given, Euler
/// angles composed into the orientation (unset ones 0).
fn pose_set(p: &mut Pose, fields: &[Field], values: &[f64]) {
    let mut rpy = [0.0; 3];
    let mut any_euler = false;
    for (f, &v) in fields.iter().zip(values) {
        if let Field::Pose(pf) = f {
            match *pf {
                PoseField::Position(a) => *vec3_mut(&mut p.position, a) = v,
                PoseField::Euler(a) => {
                    any_euler = true;
                    rpy[a as usize] = v;
                }
                PoseField::Orientation(_) => {}
            }
        }
    }
    if any_euler {
        p.orientation = from_rpy(rpy[0], rpy[1], rpy[2]);
    }
    for (f, &v) in fields.iter().zip(values) {
        if let Field::Pose(PoseField::Orientation(q)) = f {
            match q {
                QuatPart::X => p.orientation.x = v,
                QuatPart::Y => p.orientation.y = v,
                QuatPart::Z => p.orientation.z = v,
                QuatPart::W => p.orientation.w = v,
            }
        }
    }
}

fn array_name(kind: PortName, a: JointArray) -> &'static str {
    match (kind, a) {
        (PortName::Trajectory, JointArray::Position) => "positions",
        (PortName::Trajectory, JointArray::Velocity) => "velocities",
        (_, JointArray::Position) => "position",
        (_, JointArray::Velocity) => "velocity",
        (_, JointArray::Effort) => "effort",
        (_, JointArray::Acceleration) => "accelerations",
    }
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum PortName {
    Joints,
    Trajectory,
}

/// The index of joint `name` in `names`, trying `hint` first.
fn joint_index(names: &[String], name: &str, hint: usize) -> Option<usize> {
    if names.get(hint).is_some_and(|n| n == name) {
        return Some(hint);
    }
    names.iter().position(|n| n == name)
}

/// The length of a Float64MultiArray the fields address (largest index + 1).
fn array_len(fields: &[Field]) -> usize {
    fields
        .iter()
        .filter_map(|f| match f {
            Field::Data(i) => Some(i + 1),
            _ => None,
        })
        .max()
        .unwrap_or(0)
}

/// Reads and writes the state port.
#[derive(Clone, Debug)]
pub struct StateCodec {
    ty: StateType,
    fields: Vec<Field>,
    /// The port's fields are unset: a Float64MultiArray's data is the state as it is.
    default_fields: bool,
    /// Decoded values.
    values: Vec<f64>,
    /// The last decoded value of each field (angle unwrapping).
    last: Vec<Option<f64>>,
    /// The joint index each field matched last.
    hints: Vec<usize>,
}

impl StateCodec {
    /// The codec of a validated port of `n` states.
    pub fn new(port: &Port<StateType>, n: usize) -> Self {
        let fields = port.compiled(n);
        Self {
            ty: port.r#type,
            default_fields: port.fields.is_none(),
            values: vec![0.0; fields.len()],
            last: vec![None; fields.len()],
            hints: (0..fields.len()).collect(),
            fields,
        }
    }

    /// A message of the port's type to refill with [`Self::encode`] (names and sizes set).
    pub fn message(&self) -> StateMsg {
        match self.ty {
            StateType::Float64MultiArray => StateMsg::Array(Float64MultiArray {
                layout: Default::default(),
                data: vec![0.0; array_len(&self.fields)],
            }),
            StateType::JointState => {
                let mut names: Vec<String> = Vec::new();
                let mut used = [false; 3];
                for f in &self.fields {
                    if let Field::Joint(a, name) = f {
                        if !names.contains(name) {
                            names.push(name.clone());
                        }
                        used[(*a as usize).min(2)] = true;
                    }
                }
                let sized = |u: bool| {
                    if u {
                        vec![0.0; names.len()]
                    } else {
                        Vec::new()
                    }
                };
                StateMsg::Joints(JointState {
                    header: Header::default(),
                    position: sized(used[0]),
                    velocity: sized(used[1]),
                    effort: sized(used[2]),
                    name: names,
                })
            }
            StateType::Odometry => StateMsg::Odometry(Box::new(Odometry {
                header: Header {
                    stamp: Time::default(),
                    frame_id: "odom".into(),
                },
                child_frame_id: "base_link".into(),
                ..Default::default()
            })),
            StateType::PoseStamped => StateMsg::Pose(PoseStamped {
                header: Header {
                    stamp: Time::default(),
                    frame_id: "map".into(),
                },
                ..Default::default()
            }),
        }
    }

    /// The state in `msg` and its header stamp (ns; `None` without one). A Float64MultiArray
    /// with the default fields passes its data through unchecked (the core checks its length).
    pub fn decode<'a>(
        &'a mut self,
        msg: &'a StateMsg,
    ) -> Result<(&'a [f64], Option<i64>), AdaptError> {
        let stamp = match msg {
            StateMsg::Array(a) if self.default_fields => return Ok((&a.data, None)),
            StateMsg::Array(_) => None,
            StateMsg::Joints(j) => stamp_of(&j.header),
            StateMsg::Odometry(o) => stamp_of(&o.header),
            StateMsg::Pose(p) => stamp_of(&p.header),
        };
        for i in 0..self.fields.len() {
            let v = self.field(msg, i)?;
            let v = match self.fields[i] {
                Field::Pose(PoseField::Euler(_)) => unwrap(self.last[i], v),
                _ => v,
            };
            self.last[i] = Some(v);
            self.values[i] = v;
        }
        Ok((&self.values, stamp))
    }

    fn field(&mut self, msg: &StateMsg, i: usize) -> Result<f64, AdaptError> {
        let ty = StateType::kind(self.ty).ros_name();
        match (&self.fields[i], msg) {
            (Field::Data(k), StateMsg::Array(a)) => match a.data.get(*k) {
                Some(v) => Ok(*v),
                None => err(
                    "state",
                    format!("{ty} has {} values, no data[{k}]", a.data.len()),
                ),
            },
            (Field::Joint(arr, name), StateMsg::Joints(j)) => {
                let Some(idx) = joint_index(&j.name, name, self.hints[i]) else {
                    return err(
                        "state",
                        format!(
                            "{ty} has no joint \"{name}\" (joints: {})",
                            j.name.join(", ")
                        ),
                    );
                };
                self.hints[i] = idx;
                let values = match arr {
                    JointArray::Position => &j.position,
                    JointArray::Velocity => &j.velocity,
                    _ => &j.effort,
                };
                match values.get(idx) {
                    Some(v) => Ok(*v),
                    None => err(
                        "state",
                        format!(
                            "{ty} has no {} for joint \"{name}\"",
                            array_name(PortName::Joints, *arr)
                        ),
                    ),
                }
            }
            (Field::Pose(f), StateMsg::Odometry(o)) => Ok(pose_get(&o.pose.pose, *f)),
            (Field::Twist(f), StateMsg::Odometry(o)) => Ok(twist_get(&o.twist.twist, *f)),
            (Field::Pose(f), StateMsg::Pose(p)) => Ok(pose_get(&p.pose, *f)),
            _ => err("state", format!("a message of another type than {ty}")),
        }
    }

    /// Write state `x` stamped `stamp` into `msg` (made by [`Self::message`]).
    pub fn encode(&self, x: &[f64], stamp: Time, msg: &mut StateMsg) {
        match msg {
            StateMsg::Array(a) => {
                for (f, &v) in self.fields.iter().zip(x) {
                    if let Field::Data(k) = f {
                        a.data[*k] = v;
                    }
                }
            }
            StateMsg::Joints(j) => {
                j.header.stamp = stamp;
                for (f, &v) in self.fields.iter().zip(x) {
                    if let Field::Joint(arr, name) = f {
                        let idx = j
                            .name
                            .iter()
                            .position(|n| n == name)
                            .expect("named by message()");
                        let values = match arr {
                            JointArray::Position => &mut j.position,
                            JointArray::Velocity => &mut j.velocity,
                            _ => &mut j.effort,
                        };
                        values[idx] = v;
                    }
                }
            }
            StateMsg::Odometry(o) => {
                o.header.stamp = stamp;
                pose_set(&mut o.pose.pose, &self.fields, x);
                for (f, &v) in self.fields.iter().zip(x) {
                    if let Field::Twist(tf) = f {
                        twist_set(&mut o.twist.twist, *tf, v);
                    }
                }
            }
            StateMsg::Pose(p) => {
                p.header.stamp = stamp;
                pose_set(&mut p.pose, &self.fields, x);
            }
        }
    }
}

/// Reads and writes the command port.
#[derive(Clone, Debug)]
pub struct CommandCodec {
    ty: CommandType,
    fields: Vec<Field>,
    /// The port's fields are unset (a Float64MultiArray is the command as it is).
    default_fields: bool,
    values: Vec<f64>,
}

impl CommandCodec {
    /// The codec of a validated port of `m` inputs.
    pub fn new(port: &Port<CommandType>, m: usize) -> Self {
        let fields = port.compiled(m);
        Self {
            ty: port.r#type,
            default_fields: port.fields.is_none(),
            values: vec![0.0; fields.len()],
            fields,
        }
    }

    /// Whether a message of the port is the command vector as it is (a Float64MultiArray with
    /// the default fields): then a recording keeps it as received, even when refused.
    pub fn passes_through(&self) -> bool {
        self.default_fields && self.ty == CommandType::Float64MultiArray
    }

    /// A message of the port's type, to refill with [`Self::encode`].
    pub fn message(&self) -> CommandMsg {
        match self.ty {
            CommandType::Float64MultiArray => CommandMsg::Array(Float64MultiArray {
                layout: Default::default(),
                data: vec![0.0; array_len(&self.fields)],
            }),
            CommandType::Twist => CommandMsg::Twist(Twist::default()),
            CommandType::TwistStamped => CommandMsg::TwistStamped(TwistStamped {
                header: Header {
                    stamp: Time::default(),
                    frame_id: "base_link".into(),
                },
                ..Default::default()
            }),
        }
    }

    /// Write command `u` stamped `stamp` into `msg` (made by [`Self::message`]).
    pub fn encode(&self, u: &[f64], stamp: Time, msg: &mut CommandMsg) {
        for (f, &v) in self.fields.iter().zip(u) {
            match (f, &mut *msg) {
                (Field::Data(k), CommandMsg::Array(a)) => a.data[*k] = v,
                (Field::Twist(tf), CommandMsg::Twist(t)) => twist_set(t, *tf, v),
                (Field::Twist(tf), CommandMsg::TwistStamped(t)) => twist_set(&mut t.twist, *tf, v),
                _ => {}
            }
        }
        if let CommandMsg::TwistStamped(t) = msg {
            t.header.stamp = stamp;
        }
    }

    /// The command in `msg`: every value finite, a Float64MultiArray of exactly the length the
    /// fields address.
    pub fn decode(&mut self, msg: &CommandMsg) -> Result<&[f64], AdaptError> {
        let ty = self.ty.kind().ros_name();
        if let CommandMsg::Array(a) = msg {
            let len = array_len(&self.fields);
            if a.data.len() != len {
                return err(
                    "command",
                    format!("needs {len} finite values, got {:?}", a.data),
                );
            }
        }
        for (i, f) in self.fields.iter().enumerate() {
            self.values[i] = match (f, msg) {
                (Field::Data(k), CommandMsg::Array(a)) => a.data[*k],
                (Field::Twist(tf), CommandMsg::Twist(t)) => twist_get(t, *tf),
                (Field::Twist(tf), CommandMsg::TwistStamped(t)) => twist_get(&t.twist, *tf),
                _ => return err("command", format!("a message of another type than {ty}")),
            };
        }
        if let Some(i) = self.values.iter().position(|v| !v.is_finite()) {
            return err(
                "command",
                format!("value {i} is not finite ({})", self.values[i]),
            );
        }
        Ok(&self.values)
    }
}

/// Reads the reference port.
#[derive(Clone, Debug)]
pub struct ReferenceCodec {
    ty: ReferenceType,
    fields: Vec<Field>,
    /// The port's fields are unset: a Float64MultiArray's data is the setpoint as it is.
    default_fields: bool,
}

impl ReferenceCodec {
    /// The codec of a validated port of `k` outputs.
    pub fn new(port: &Port<ReferenceType>, k: usize) -> Self {
        Self {
            ty: port.r#type,
            fields: port.compiled(k),
            default_fields: port.fields.is_none(),
        }
    }

    /// Whether a message of the port is the setpoint as it is (a Float64MultiArray with the
    /// default fields).
    pub fn passes_through(&self) -> bool {
        self.default_fields && self.ty == ReferenceType::Float64MultiArray
    }

    /// What `msg` asks for. A Float64MultiArray with the default fields passes its data through
    /// (the core checks its length); a trajectory must have points, increasing times and every
    /// configured joint or pose value.
    pub fn decode(&self, msg: &ReferenceMsg) -> Result<RefUpdate, AdaptError> {
        let ty = self.ty.kind().ros_name();
        match msg {
            ReferenceMsg::Array(a) if self.default_fields => {
                Ok(RefUpdate::Setpoint(a.data.clone()))
            }
            ReferenceMsg::Array(a) => {
                let mut out = Vec::with_capacity(self.fields.len());
                for f in &self.fields {
                    match f {
                        Field::Data(k) if *k < a.data.len() => out.push(a.data[*k]),
                        Field::Data(k) => {
                            return err(
                                "reference",
                                format!("{ty} has {} values, no data[{k}]", a.data.len()),
                            )
                        }
                        _ => unreachable!("validated for Float64MultiArray"),
                    }
                }
                Ok(RefUpdate::Setpoint(out))
            }
            ReferenceMsg::Trajectory(t) => self.joint_trajectory(t),
            ReferenceMsg::Path(p) => self.path(p),
        }
    }

    fn joint_trajectory(&self, t: &JointTrajectory) -> Result<RefUpdate, AdaptError> {
        let ty = "trajectory_msgs/msg/JointTrajectory";
        if t.points.is_empty() {
            return err("reference", format!("an empty {ty} (no points)"));
        }
        let mut idx = Vec::with_capacity(self.fields.len());
        for f in &self.fields {
            let Field::Joint(arr, name) = f else {
                unreachable!("validated for JointTrajectory")
            };
            match t.joint_names.iter().position(|n| n == name) {
                Some(i) => idx.push((*arr, i)),
                None => {
                    return err(
                        "reference",
                        format!(
                            "{ty} has no joint \"{name}\" (joints: {})",
                            t.joint_names.join(", ")
                        ),
                    )
                }
            }
        }
        let mut times = Vec::with_capacity(t.points.len());
        let mut values = Vec::with_capacity(t.points.len() * idx.len());
        for (p_i, p) in t.points.iter().enumerate() {
            times.push(duration_s(&p.time_from_start));
            for (arr, i) in &idx {
                let a = match arr {
                    JointArray::Position => &p.positions,
                    JointArray::Velocity => &p.velocities,
                    JointArray::Acceleration => &p.accelerations,
                    JointArray::Effort => &p.effort,
                };
                match a.get(*i) {
                    Some(v) => values.push(*v),
                    None => {
                        return err(
                            "reference",
                            format!(
                                "{ty} point {p_i} has no {} for joint \"{}\"",
                                array_name(PortName::Trajectory, *arr),
                                t.joint_names[*i]
                            ),
                        )
                    }
                }
            }
        }
        let angles = vec![false; self.fields.len()];
        samples(stamp_of(&t.header), times, values, angles)
    }

    fn path(&self, p: &Path) -> Result<RefUpdate, AdaptError> {
        let ty = "nav_msgs/msg/Path";
        let Some(first) = p.poses.first() else {
            return err("reference", format!("an empty {ty} (no poses)"));
        };
        let t0 = time_ns(&first.header.stamp);
        if p.poses.len() > 1 && p.poses.iter().all(|q| time_ns(&q.header.stamp) == t0) {
            return err(
                "reference",
                format!("{ty}: the poses' header stamps are their times, and all are equal"),
            );
        }
        let mut times = Vec::with_capacity(p.poses.len());
        let mut values = Vec::with_capacity(p.poses.len() * self.fields.len());
        let mut last: Vec<Option<f64>> = vec![None; self.fields.len()];
        for q in &p.poses {
            times.push((time_ns(&q.header.stamp) - t0) as f64 * 1e-9);
            for (j, f) in self.fields.iter().enumerate() {
                let Field::Pose(pf) = f else {
                    unreachable!("validated for Path")
                };
                let v = pose_get(&q.pose, *pf);
                let v = match pf {
                    PoseField::Euler(_) => unwrap(last[j], v),
                    _ => v,
                };
                last[j] = Some(v);
                values.push(v);
            }
        }
        let angles = self
            .fields
            .iter()
            .map(|f| matches!(f, Field::Pose(PoseField::Euler(_))))
            .collect();
        samples(Some(t0).filter(|t| *t != 0), times, values, angles)
    }
}

/// Checked trajectory samples.
fn samples(
    start_ns: Option<i64>,
    times_s: Vec<f64>,
    values: Vec<f64>,
    angles: Vec<bool>,
) -> Result<RefUpdate, AdaptError> {
    if let Some(i) = times_s.windows(2).position(|w| w[1] <= w[0]) {
        return err(
            "reference",
            format!(
                "trajectory times must increase (point {} at {} s, after {} s)",
                i + 1,
                times_s[i + 1],
                times_s[i]
            ),
        );
    }
    if let Some(i) = values.iter().position(|v| !v.is_finite()) {
        return err(
            "reference",
            format!("trajectory value {i} is not finite ({})", values[i]),
        );
    }
    Ok(RefUpdate::Trajectory(TimedSamples {
        start_ns,
        times_s,
        values,
        angles,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn port<T>(ty: T, fields: &[&str]) -> Port<T> {
        Port {
            r#type: ty,
            topic: "x".into(),
            fields: Some(fields.iter().map(|s| s.to_string()).collect()),
        }
    }

    #[test]
    fn odometry_round_trips_and_unwraps_yaw() {
        let p = port(
            StateType::Odometry,
            &[
                "pose.pose.position.x",
                "pose.pose.position.y",
                "yaw(pose.pose.orientation)",
                "twist.twist.linear.x",
            ],
        );
        let mut c = StateCodec::new(&p, 4);
        let mut msg = c.message();
        let stamp = Time { sec: 3, nanosec: 5 };
        c.encode(&[1.0, -2.0, 3.0, 0.5], stamp, &mut msg);
        let (x, s) = c.decode(&msg).unwrap();
        assert_eq!(s, Some(3_000_000_005));
        for (a, b) in x.iter().zip([1.0, -2.0, 3.0, 0.5]) {
            assert!((a - b).abs() < 1e-12, "{x:?}");
        }
        // past pi the quaternion's yaw wraps to -pi..pi; the state stays continuous
        let msg2 = msg.clone();
        c.encode(&[1.0, -2.0, 3.3, 0.5], stamp, &mut msg);
        let (x, _) = c.decode(&msg).unwrap();
        assert!((x[2] - 3.3).abs() < 1e-12, "{x:?}");
        let (x, _) = c.decode(&msg2).unwrap();
        assert!((x[2] - 3.0).abs() < 1e-12, "{x:?}");
    }

    #[test]
    fn explicit_fields_pick_from_longer_arrays_and_quaternions_need_not_be_unit() {
        let mut c = StateCodec::new(
            &port(StateType::Float64MultiArray, &["data[0]", "data[1]"]),
            2,
        );
        let msg = StateMsg::Array(crate::wire::convert::array(&[1.0, 2.0, 3.0, 4.0]));
        assert_eq!(c.decode(&msg).unwrap().0, [1.0, 2.0]);
        // unset fields: the data as it is (the core checks the length)
        let unset = Port {
            r#type: StateType::Float64MultiArray,
            topic: "x".into(),
            fields: None,
        };
        let mut c = StateCodec::new(&unset, 2);
        assert_eq!(c.decode(&msg).unwrap().0.len(), 4);
        let q = from_rpy(0.1, -0.2, 2.5);
        let scaled = Quaternion {
            x: 2.0 * q.x,
            y: 2.0 * q.y,
            z: 2.0 * q.z,
            w: 2.0 * q.w,
        };
        for (a, v) in [(Angle::Roll, 0.1), (Angle::Pitch, -0.2), (Angle::Yaw, 2.5)] {
            assert!((euler(&q, a) - v).abs() < 1e-12 && (euler(&scaled, a) - v).abs() < 1e-12);
        }
    }

    #[test]
    fn joint_states_by_name_in_any_order_and_missing_joints_refused() {
        let p = port(
            StateType::JointState,
            &["position[elbow]", "velocity[elbow]", "position[shoulder]"],
        );
        let mut c = StateCodec::new(&p, 3);
        let msg = StateMsg::Joints(JointState {
            name: vec!["shoulder".into(), "wrist".into(), "elbow".into()],
            position: vec![0.1, 0.2, 0.3],
            velocity: vec![1.1, 1.2, 1.3],
            ..Default::default()
        });
        let (x, s) = c.decode(&msg).unwrap();
        assert_eq!((x.to_vec(), s), (vec![0.3, 1.3, 0.1], None));
        let StateMsg::Joints(mut j) = msg.clone() else {
            unreachable!()
        };
        j.name[2] = "hand".into();
        let e = c.decode(&StateMsg::Joints(j.clone())).unwrap_err();
        assert!(e.reason.contains("no joint \"elbow\""), "{e}");
        j.name[2] = "elbow".into();
        j.velocity.clear();
        let e = c.decode(&StateMsg::Joints(j)).unwrap_err();
        assert!(e.reason.contains("no velocity"), "{e}");
        // encoding names each joint once, sizes only the arrays used
        let StateMsg::Joints(m) = c.message() else {
            unreachable!()
        };
        assert_eq!(m.name, ["elbow", "shoulder"]);
        assert_eq!(
            (m.position.len(), m.velocity.len(), m.effort.len()),
            (2, 2, 0)
        );
    }

    #[test]
    fn commands_fill_twists_and_forward_arrays() {
        let p = port(CommandType::Twist, &["linear.x", "angular.z"]);
        let mut c = CommandCodec::new(&p, 2);
        let mut msg = c.message();
        c.encode(&[0.4, -0.2], Time::default(), &mut msg);
        let CommandMsg::Twist(t) = &msg else {
            unreachable!()
        };
        assert_eq!((t.linear.x, t.angular.z, t.linear.y), (0.4, -0.2, 0.0));
        assert_eq!(c.decode(&msg).unwrap(), [0.4, -0.2]);
        let p = port(CommandType::Float64MultiArray, &["data[1]", "data[0]"]);
        let mut c = CommandCodec::new(&p, 2);
        let mut msg = c.message();
        c.encode(&[1.0, 2.0], Time::default(), &mut msg);
        assert_eq!(
            msg,
            CommandMsg::Array(crate::wire::convert::array(&[2.0, 1.0]))
        );
        assert!(c
            .decode(&CommandMsg::Array(crate::wire::convert::array(&[1.0])))
            .is_err());
        assert!(c
            .decode(&CommandMsg::Array(crate::wire::convert::array(&[
                1.0,
                f64::NAN
            ])))
            .is_err());
    }

    #[test]
    fn trajectories_and_paths_decode_with_times_or_are_refused() {
        let c = ReferenceCodec::new(&port(ReferenceType::JointTrajectory, &["positions[b]"]), 1);
        let point = |t: i32, v: f64| JointTrajectoryPoint {
            positions: vec![0.0, v],
            time_from_start: Duration { sec: t, nanosec: 0 },
            ..Default::default()
        };
        let mut t = JointTrajectory {
            joint_names: vec!["a".into(), "b".into()],
            points: vec![point(0, 1.0), point(2, 3.0)],
            ..Default::default()
        };
        let got = c.decode(&ReferenceMsg::Trajectory(t.clone())).unwrap();
        assert_eq!(
            got,
            RefUpdate::Trajectory(TimedSamples {
                start_ns: None,
                times_s: vec![0.0, 2.0],
                values: vec![1.0, 3.0],
                angles: vec![false],
            })
        );
        t.points.swap(0, 1);
        assert!(c
            .decode(&ReferenceMsg::Trajectory(t.clone()))
            .unwrap_err()
            .reason
            .contains("increase"));
        t.points.clear();
        assert!(c
            .decode(&ReferenceMsg::Trajectory(t))
            .unwrap_err()
            .reason
            .contains("empty"));
        let c = ReferenceCodec::new(
            &port(
                ReferenceType::Path,
                &["pose.position.x", "yaw(pose.orientation)"],
            ),
            2,
        );
        let pose = |s: i32, x: f64, yaw: f64| PoseStamped {
            header: Header {
                stamp: Time { sec: s, nanosec: 0 },
                frame_id: String::new(),
            },
            pose: Pose {
                position: Vector3 { x, y: 0.0, z: 0.0 },
                orientation: from_rpy(0.0, 0.0, yaw),
            },
        };
        let p = Path {
            header: Header::default(),
            poses: vec![pose(10, 0.0, 3.0), pose(11, 1.0, 3.4)],
        };
        let RefUpdate::Trajectory(s) = c.decode(&ReferenceMsg::Path(p)).unwrap() else {
            panic!()
        };
        assert_eq!(
            (s.start_ns, s.times_s.clone()),
            (Some(10_000_000_000), vec![0.0, 1.0])
        );
        assert!(
            (s.values[3] - 3.4).abs() < 1e-12,
            "yaw unwrapped along the path: {:?}",
            s.values
        );
        assert!(
            s.angles.iter().any(|a| *a),
            "the yaw column is flagged: {:?}",
            s.angles
        );
        let flat = Path {
            header: Header::default(),
            poses: vec![pose(0, 0.0, 0.0), pose(0, 1.0, 0.0)],
        };
        assert!(c.decode(&ReferenceMsg::Path(flat)).is_err());
    }
}
