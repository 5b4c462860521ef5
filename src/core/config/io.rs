//! Message adapters (`io.state`, `io.command`, `io.reference`): which ROS message type each of
//! the three data ports speaks, on which topic, and which field of the message holds which
//! value.
//!
//! Why in the config, as data: a robot already publishes `sensor_msgs/JointState` or
//! `nav_msgs/Odometry` and takes `geometry_msgs/Twist` or a ros2_control controller's
//! `Float64MultiArray`; the mapping from its fields to knr's state, input and output vectors
//! is a fact of the robot, written once in its params file, checked at load (an error names
//! the bad field path), and compiled by the nodes into [`Field`]s. The codecs that read and
//! write the messages are in `wire::adapt`; the grammar of a field path is here, with the
//! types, so the core validates a config without knowing any message layout beyond names.
//!
//! A field path names one number of a message, as `ros2 topic echo --field` spells it:
//! `data[2]`; `position[shoulder]` (a JointState joint by name); `pose.pose.position.x`,
//! `pose.pose.orientation.z`, `twist.twist.angular.z` (Odometry); `yaw(pose.pose.orientation)`
//! (the yaw of a quaternion, also `roll(...)`, `pitch(...)`); `linear.x` (Twist);
//! `positions[shoulder]` (a JointTrajectory joint); `pose.position.x` (PoseStamped, and each
//! pose of a Path).

use serde::{Deserialize, Serialize};

/// Message type of the state port (the controller subscribes, the plant node publishes).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum StateType {
    /// `data[i]` (the default).
    #[serde(rename = "std_msgs/msg/Float64MultiArray")]
    Float64MultiArray,
    /// Joints by name: `position[j]`, `velocity[j]`, `effort[j]`.
    #[serde(rename = "sensor_msgs/msg/JointState")]
    JointState,
    /// `pose.pose.*`, `twist.twist.*`.
    #[serde(rename = "nav_msgs/msg/Odometry")]
    Odometry,
    /// `pose.*`.
    #[serde(rename = "geometry_msgs/msg/PoseStamped")]
    PoseStamped,
}

/// Message type of the command port (the controller publishes, the plant node subscribes).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum CommandType {
    /// `data[i]` (the default; ros2_control's forward_command_controller takes it).
    #[serde(rename = "std_msgs/msg/Float64MultiArray")]
    Float64MultiArray,
    /// `linear.*`, `angular.*`.
    #[serde(rename = "geometry_msgs/msg/Twist")]
    Twist,
    /// `twist.linear.*`, `twist.angular.*`.
    #[serde(rename = "geometry_msgs/msg/TwistStamped")]
    TwistStamped,
}

/// Message type of the reference port (the controller subscribes).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum ReferenceType {
    /// A setpoint, held until the next (the default).
    #[serde(rename = "std_msgs/msg/Float64MultiArray")]
    Float64MultiArray,
    /// A timed trajectory (`positions[j]` of each point at `time_from_start`), interpolated.
    #[serde(rename = "trajectory_msgs/msg/JointTrajectory")]
    JointTrajectory,
    /// Timed poses (`pose.*` of each pose at its header stamp), interpolated.
    #[serde(rename = "nav_msgs/msg/Path")]
    Path,
}

/// One port: type, topic and fields (`io.<port>.type`, `.topic`, `.fields`).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Port<T> {
    /// The message type.
    pub r#type: T,
    /// The topic, relative to the node's namespace or absolute.
    pub topic: String,
    /// One field path per value; `None`: `data[0]`, `data[1]`, ... (Float64MultiArray only).
    pub fields: Option<Vec<String>>,
}

/// The three ports.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IoConfig {
    /// The state: n values.
    pub state: Port<StateType>,
    /// The command: m values.
    pub command: Port<CommandType>,
    /// The reference: one value per output.
    pub reference: Port<ReferenceType>,
}

/// Every message type a port can speak, for the field grammar.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MsgKind {
    /// `std_msgs/msg/Float64MultiArray`.
    Float64MultiArray,
    /// `sensor_msgs/msg/JointState`.
    JointState,
    /// `nav_msgs/msg/Odometry`.
    Odometry,
    /// `geometry_msgs/msg/PoseStamped`.
    PoseStamped,
    /// `geometry_msgs/msg/Twist`.
    Twist,
    /// `geometry_msgs/msg/TwistStamped`.
    TwistStamped,
    /// `trajectory_msgs/msg/JointTrajectory`.
    JointTrajectory,
    /// `nav_msgs/msg/Path`.
    Path,
}

/// A port's type as a [`MsgKind`].
pub trait PortType: Copy {
    /// The kind.
    fn kind(self) -> MsgKind;
}

impl PortType for StateType {
    fn kind(self) -> MsgKind {
        match self {
            StateType::Float64MultiArray => MsgKind::Float64MultiArray,
            StateType::JointState => MsgKind::JointState,
            StateType::Odometry => MsgKind::Odometry,
            StateType::PoseStamped => MsgKind::PoseStamped,
        }
    }
}

impl PortType for CommandType {
    fn kind(self) -> MsgKind {
        match self {
            CommandType::Float64MultiArray => MsgKind::Float64MultiArray,
            CommandType::Twist => MsgKind::Twist,
            CommandType::TwistStamped => MsgKind::TwistStamped,
        }
    }
}

impl PortType for ReferenceType {
    fn kind(self) -> MsgKind {
        match self {
            ReferenceType::Float64MultiArray => MsgKind::Float64MultiArray,
            ReferenceType::JointTrajectory => MsgKind::JointTrajectory,
            ReferenceType::Path => MsgKind::Path,
        }
    }
}

/// x, y or z of a vector or point.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Axis {
    /// x
    X,
    /// y
    Y,
    /// z
    Z,
}

/// A component of a quaternion.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum QuatPart {
    /// x
    X,
    /// y
    Y,
    /// z
    Z,
    /// w
    W,
}

/// An Euler angle of a quaternion (roll-pitch-yaw, intrinsic z-y'-x'', as tf2's `getRPY`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Angle {
    /// About x.
    Roll,
    /// About y.
    Pitch,
    /// About z.
    Yaw,
}

/// A number of a `geometry_msgs/Pose`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PoseField {
    /// `position.<axis>`.
    Position(Axis),
    /// `orientation.<part>`.
    Orientation(QuatPart),
    /// `roll|pitch|yaw(orientation)`, unwrapped to a continuous angle.
    Euler(Angle),
}

/// A number of a `geometry_msgs/Twist`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TwistField {
    /// `linear.<axis>`.
    Linear(Axis),
    /// `angular.<axis>`.
    Angular(Axis),
}

/// Which per-joint array of a JointState (`position`, ...) or a trajectory point
/// (`positions`, ...).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum JointArray {
    /// `position` / `positions`.
    Position,
    /// `velocity` / `velocities`.
    Velocity,
    /// `effort` (both).
    Effort,
    /// `accelerations` (trajectory points only).
    Acceleration,
}

/// A compiled field path.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Field {
    /// `data[i]`.
    Data(usize),
    /// A joint's value by name.
    Joint(JointArray, String),
    /// A number of the message's pose.
    Pose(PoseField),
    /// A number of the message's twist.
    Twist(TwistField),
}

impl MsgKind {
    /// The ROS type name.
    pub fn ros_name(self) -> &'static str {
        match self {
            MsgKind::Float64MultiArray => "std_msgs/msg/Float64MultiArray",
            MsgKind::JointState => "sensor_msgs/msg/JointState",
            MsgKind::Odometry => "nav_msgs/msg/Odometry",
            MsgKind::PoseStamped => "geometry_msgs/msg/PoseStamped",
            MsgKind::Twist => "geometry_msgs/msg/Twist",
            MsgKind::TwistStamped => "geometry_msgs/msg/TwistStamped",
            MsgKind::JointTrajectory => "trajectory_msgs/msg/JointTrajectory",
            MsgKind::Path => "nav_msgs/msg/Path",
        }
    }

    /// Prefixes of the pose and twist inside the message, if it has them.
    fn prefixes(self) -> (Option<&'static str>, Option<&'static str>) {
        match self {
            MsgKind::Odometry => (Some("pose.pose."), Some("twist.twist.")),
            MsgKind::PoseStamped | MsgKind::Path => (Some("pose."), None),
            MsgKind::Twist => (None, Some("")),
            MsgKind::TwistStamped => (None, Some("twist.")),
            _ => (None, None),
        }
    }

    /// Field paths that would be valid, for error messages.
    fn examples(self) -> &'static str {
        match self {
            MsgKind::Float64MultiArray => "data[0]",
            MsgKind::JointState => "position[<joint>], velocity[<joint>], effort[<joint>]",
            MsgKind::Odometry => {
                "pose.pose.position.x, yaw(pose.pose.orientation), twist.twist.linear.x"
            }
            MsgKind::PoseStamped | MsgKind::Path => "pose.position.x, yaw(pose.orientation)",
            MsgKind::Twist => "linear.x, angular.z",
            MsgKind::TwistStamped => "twist.linear.x, twist.angular.z",
            MsgKind::JointTrajectory => "positions[<joint>], velocities[<joint>]",
        }
    }

    /// Parse a field path of this message type.
    pub fn parse(self, path: &str) -> Result<Field, String> {
        let s = path.trim();
        let parsed = match self {
            MsgKind::Float64MultiArray => indexed(s)
                .filter(|(a, _)| *a == "data")
                .and_then(|(_, i)| i.parse::<usize>().ok())
                .map(Field::Data),
            MsgKind::JointState | MsgKind::JointTrajectory => {
                indexed(s).and_then(|(array, joint)| {
                    let a = joint_array(self, array)?;
                    (!joint.is_empty()).then(|| Field::Joint(a, joint.to_string()))
                })
            }
            _ => self.parse_geometry(s),
        };
        parsed.ok_or_else(|| {
            format!(
                "\"{path}\" is not a field of {} (fields look like {})",
                self.ros_name(),
                self.examples()
            )
        })
    }

    fn parse_geometry(self, s: &str) -> Option<Field> {
        let (pose, twist) = self.prefixes();
        if let Some((func, inner)) = s.strip_suffix(')').and_then(|r| r.split_once('(')) {
            let angle = match func.trim() {
                "roll" => Angle::Roll,
                "pitch" => Angle::Pitch,
                "yaw" => Angle::Yaw,
                _ => return None,
            };
            let rest = inner.trim().strip_prefix(pose?)?;
            return (rest == "orientation").then_some(Field::Pose(PoseField::Euler(angle)));
        }
        if let Some(rest) = pose.and_then(|p| s.strip_prefix(p)) {
            let (group, comp) = rest.split_once('.')?;
            return match group {
                "position" => axis(comp).map(|a| Field::Pose(PoseField::Position(a))),
                "orientation" => quat(comp).map(|q| Field::Pose(PoseField::Orientation(q))),
                _ => None,
            };
        }
        let rest = s.strip_prefix(twist?)?;
        let (group, comp) = rest.split_once('.')?;
        let a = axis(comp)?;
        match group {
            "linear" => Some(Field::Twist(TwistField::Linear(a))),
            "angular" => Some(Field::Twist(TwistField::Angular(a))),
            _ => None,
        }
    }
}

/// `name[inside]` split.
fn indexed(s: &str) -> Option<(&str, &str)> {
    let (name, rest) = s.split_once('[')?;
    let inside = rest.strip_suffix(']')?;
    Some((name.trim(), inside.trim()))
}

fn joint_array(kind: MsgKind, name: &str) -> Option<JointArray> {
    match (kind, name) {
        (MsgKind::JointState, "position") | (MsgKind::JointTrajectory, "positions") => {
            Some(JointArray::Position)
        }
        (MsgKind::JointState, "velocity") | (MsgKind::JointTrajectory, "velocities") => {
            Some(JointArray::Velocity)
        }
        (_, "effort") => Some(JointArray::Effort),
        (MsgKind::JointTrajectory, "accelerations") => Some(JointArray::Acceleration),
        _ => None,
    }
}

fn axis(s: &str) -> Option<Axis> {
    match s {
        "x" => Some(Axis::X),
        "y" => Some(Axis::Y),
        "z" => Some(Axis::Z),
        _ => None,
    }
}

fn quat(s: &str) -> Option<QuatPart> {
    match s {
        "x" => Some(QuatPart::X),
        "y" => Some(QuatPart::Y),
        "z" => Some(QuatPart::Z),
        "w" => Some(QuatPart::W),
        _ => None,
    }
}

impl<T: PortType> Port<T> {
    /// The compiled fields of a validated port with `len` values (the default: `data[i]`).
    pub fn compiled(&self, len: usize) -> Vec<Field> {
        match &self.fields {
            Some(f) => f
                .iter()
                .map(|s| self.r#type.kind().parse(s).expect("validated at load"))
                .collect(),
            None => (0..len).map(Field::Data).collect(),
        }
    }

    /// Check the port for `len` values named `what`; errors are `(key suffix, reason)`.
    pub fn check(&self, len: usize, what: &str) -> Result<(), (String, String)> {
        let kind = self.r#type.kind();
        let Some(fields) = &self.fields else {
            if kind == MsgKind::Float64MultiArray {
                return Ok(());
            }
            return Err((
                "fields".into(),
                format!(
                    "required for {} ({len} field paths, one per {what}, e.g. {})",
                    kind.ros_name(),
                    kind.examples()
                ),
            ));
        };
        if fields.len() != len {
            return Err((
                "fields".into(),
                format!(
                    "needs {len} field path{} (one per {what}), has {}",
                    if len == 1 { "" } else { "s" },
                    fields.len()
                ),
            ));
        }
        let mut seen: Vec<Field> = Vec::with_capacity(len);
        for (i, s) in fields.iter().enumerate() {
            let f = kind.parse(s).map_err(|e| (format!("fields[{i}]"), e))?;
            if seen.contains(&f) {
                return Err((format!("fields[{i}]"), format!("\"{s}\" appears twice")));
            }
            seen.push(f);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn field_paths_parse_per_type() {
        let k = MsgKind::Odometry;
        assert_eq!(
            k.parse("pose.pose.position.x"),
            Ok(Field::Pose(PoseField::Position(Axis::X)))
        );
        assert_eq!(
            k.parse("yaw(pose.pose.orientation)"),
            Ok(Field::Pose(PoseField::Euler(Angle::Yaw)))
        );
        assert_eq!(
            k.parse("twist.twist.angular.z"),
            Ok(Field::Twist(TwistField::Angular(Axis::Z)))
        );
        assert!(k.parse("pose.position.x").is_err());
        assert!(k.parse("yaw(pose.orientation)").is_err());
        assert_eq!(
            MsgKind::JointState.parse("velocity[elbow]"),
            Ok(Field::Joint(JointArray::Velocity, "elbow".into()))
        );
        assert!(MsgKind::JointState.parse("positions[elbow]").is_err());
        assert!(MsgKind::JointState.parse("position[]").is_err());
        assert_eq!(
            MsgKind::JointTrajectory.parse("positions[elbow]"),
            Ok(Field::Joint(JointArray::Position, "elbow".into()))
        );
        assert_eq!(
            MsgKind::Twist.parse("linear.x"),
            Ok(Field::Twist(TwistField::Linear(Axis::X)))
        );
        assert!(MsgKind::Twist.parse("twist.linear.x").is_err());
        assert!(MsgKind::TwistStamped.parse("twist.linear.x").is_ok());
        assert_eq!(
            MsgKind::Float64MultiArray.parse("data[3]"),
            Ok(Field::Data(3))
        );
        assert!(MsgKind::Float64MultiArray.parse("data[-1]").is_err());
        assert!(MsgKind::Path.parse("yaw(pose.orientation)").is_ok());
        let e = k.parse("pose.pose.position.q").unwrap_err();
        assert!(e.contains("nav_msgs/msg/Odometry"), "{e}");
    }

    #[test]
    fn ports_check_count_duplicates_and_required_fields() {
        let port = |t, f: Option<&[&str]>| Port {
            r#type: t,
            topic: "state".into(),
            fields: f.map(|f| f.iter().map(|s| s.to_string()).collect()),
        };
        assert!(port(StateType::Float64MultiArray, None)
            .check(2, "state")
            .is_ok());
        let e = port(StateType::JointState, None)
            .check(2, "state")
            .unwrap_err();
        assert_eq!(e.0, "fields");
        let e = port(StateType::JointState, Some(&["position[a]"]))
            .check(2, "state")
            .unwrap_err();
        assert!(e.1.contains("needs 2"), "{e:?}");
        let e = port(StateType::JointState, Some(&["position[a]", "position[a]"]))
            .check(2, "state")
            .unwrap_err();
        assert_eq!(e.0, "fields[1]");
        let p = port(StateType::JointState, Some(&["position[a]", "velocity[a]"]));
        assert!(p.check(2, "state").is_ok());
        assert_eq!(
            p.compiled(2)[1],
            Field::Joint(JointArray::Velocity, "a".into())
        );
    }
}
