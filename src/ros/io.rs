//! The data ports on DDS: the state, command and reference endpoints as the config's message
//! adapters (`io.*`) ask for them, each of one of several ROS types.
//!
//! Why enums of typed endpoints: ros2-client's publishers and subscriptions are typed by
//! their message, and the type is a setting; each port is one enum whose variants hold the
//! typed endpoint, and each yields or takes the port's message enum of [`crate::wire::adapt`],
//! so the nodes' handlers see one type per port. The codecs there turn those into vectors.

use super::msgs::{Float64MultiArray, Shared};
use super::RosError;
use crate::config::io::{CommandType, ReferenceType, StateType};
use crate::wire::adapt::{CommandMsg, ReferenceMsg, StateMsg};
use crate::wire::robot::{
    JointState, JointTrajectory, Odometry, Path, PoseStamped, Twist, TwistStamped,
};
use futures::stream::{LocalBoxStream, StreamExt};
use ros2_client::{
    Message, MessageInfo, MessageTypeName, Name, Node, Publisher, QosProfile, Subscription,
};

impl Message for JointState {}
impl Message for Odometry {}
impl Message for PoseStamped {}
impl Message for Twist {}
impl Message for TwistStamped {}
impl Message for JointTrajectory {}
impl Message for Path {}

/// What a port's subscription yields: the message or why it could not be read.
pub(crate) type Received<M> = Result<(M, MessageInfo), String>;

fn type_name(ros: &str) -> MessageTypeName {
    let mut parts = ros.split('/');
    let pkg = parts.next().unwrap_or_default();
    let name = parts.next_back().unwrap_or_default();
    MessageTypeName::new(pkg, name)
}

fn subscribe<M: Message + 'static>(
    node: &mut Node,
    topic: &Name,
    ros_type: &str,
    q: &QosProfile,
) -> Result<Subscription<M>, RosError> {
    let t = node.create_topic(topic, type_name(ros_type), q)?;
    Ok(node.create_subscription(&t, Some(q.clone()))?)
}

fn publisher<M: Message>(
    node: &mut Node,
    topic: &Name,
    ros_type: &str,
    q: &QosProfile,
) -> Result<Publisher<M>, RosError> {
    let t = node.create_topic(topic, type_name(ros_type), q)?;
    Ok(node.create_publisher(&t, Some(q.clone()))?)
}

fn stream<'a, M: Message + 'static, W: 'a>(
    s: &'a Subscription<M>,
    wrap: fn(M) -> W,
) -> LocalBoxStream<'a, Received<W>> {
    s.async_stream()
        .map(move |r| r.map(|(m, i)| (wrap(m), i)).map_err(|e| format!("{e:?}")))
        .boxed_local()
}

/// The state subscription (controller).
pub(crate) enum StateSub {
    Array(Subscription<Float64MultiArray>),
    Joints(Subscription<JointState>),
    Odometry(Subscription<Odometry>),
    Pose(Subscription<PoseStamped>),
}

impl StateSub {
    pub fn new(
        node: &mut Node,
        ty: StateType,
        topic: &Name,
        q: &QosProfile,
    ) -> Result<Self, RosError> {
        use crate::config::io::PortType;
        let r = ty.kind().ros_name();
        Ok(match ty {
            StateType::Float64MultiArray => Self::Array(subscribe(node, topic, r, q)?),
            StateType::JointState => Self::Joints(subscribe(node, topic, r, q)?),
            StateType::Odometry => Self::Odometry(subscribe(node, topic, r, q)?),
            StateType::PoseStamped => Self::Pose(subscribe(node, topic, r, q)?),
        })
    }

    pub fn stream(&self) -> LocalBoxStream<'_, Received<StateMsg>> {
        match self {
            Self::Array(s) => stream(s, StateMsg::Array),
            Self::Joints(s) => stream(s, StateMsg::Joints),
            Self::Odometry(s) => stream(s, |m| StateMsg::Odometry(Box::new(m))),
            Self::Pose(s) => stream(s, StateMsg::Pose),
        }
    }
}

/// The state publisher (plant node).
pub(crate) enum StatePub {
    Array(Publisher<Float64MultiArray>),
    Joints(Publisher<JointState>),
    Odometry(Publisher<Odometry>),
    Pose(Publisher<PoseStamped>),
}

impl StatePub {
    pub fn new(
        node: &mut Node,
        ty: StateType,
        topic: &Name,
        q: &QosProfile,
    ) -> Result<Self, RosError> {
        use crate::config::io::PortType;
        let r = ty.kind().ros_name();
        Ok(match ty {
            StateType::Float64MultiArray => Self::Array(publisher(node, topic, r, q)?),
            StateType::JointState => Self::Joints(publisher(node, topic, r, q)?),
            StateType::Odometry => Self::Odometry(publisher(node, topic, r, q)?),
            StateType::PoseStamped => Self::Pose(publisher(node, topic, r, q)?),
        })
    }

    /// Publish `msg` (of the publisher's type).
    pub fn publish(&self, msg: &StateMsg) -> Result<(), String> {
        let r = match (self, msg) {
            (Self::Array(p), StateMsg::Array(m)) => {
                p.publish(m.clone()).map_err(|e| format!("{e:?}"))
            }
            (Self::Joints(p), StateMsg::Joints(m)) => {
                p.publish(m.clone()).map_err(|e| format!("{e:?}"))
            }
            (Self::Odometry(p), StateMsg::Odometry(m)) => {
                p.publish((**m).clone()).map_err(|e| format!("{e:?}"))
            }
            (Self::Pose(p), StateMsg::Pose(m)) => {
                p.publish(m.clone()).map_err(|e| format!("{e:?}"))
            }
            _ => return Err("state message of another type than the publisher's".into()),
        };
        r
    }
}

/// The command publisher (controller).
pub(crate) enum CommandPub {
    /// With the message it refills and publishes ([`Shared`]).
    Array(
        Publisher<Shared<Float64MultiArray>>,
        Shared<Float64MultiArray>,
    ),
    Twist(Publisher<Twist>),
    TwistStamped(Publisher<Shared<TwistStamped>>, Shared<TwistStamped>),
}

impl CommandPub {
    pub fn new(
        node: &mut Node,
        ty: CommandType,
        topic: &Name,
        q: &QosProfile,
    ) -> Result<Self, RosError> {
        use crate::config::io::PortType;
        let r = ty.kind().ros_name();
        Ok(match ty {
            CommandType::Float64MultiArray => {
                Self::Array(publisher(node, topic, r, q)?, Default::default())
            }
            CommandType::Twist => Self::Twist(publisher(node, topic, r, q)?),
            CommandType::TwistStamped => {
                Self::TwistStamped(publisher(node, topic, r, q)?, Default::default())
            }
        })
    }

    /// Publish `msg` (of the publisher's type).
    /// Publish `msg` (of the publisher's type), copied into the publisher's own message
    /// (in place: no allocation once its vectors have their length).
    pub fn publish(&mut self, msg: &CommandMsg) -> Result<(), String> {
        let r = match (self, msg) {
            (Self::Array(p, out), CommandMsg::Array(m)) => {
                out.make_mut().clone_from(m);
                p.publish(out.clone()).map_err(|e| format!("{e:?}"))
            }
            (Self::Twist(p), CommandMsg::Twist(m)) => p.publish(*m).map_err(|e| format!("{e:?}")),
            (Self::TwistStamped(p, out), CommandMsg::TwistStamped(m)) => {
                out.make_mut().clone_from(m);
                p.publish(out.clone()).map_err(|e| format!("{e:?}"))
            }
            _ => return Err("command message of another type than the publisher's".into()),
        };
        r
    }
}

/// The command subscription (plant node).
pub(crate) enum CommandSub {
    Array(Subscription<Float64MultiArray>),
    Twist(Subscription<Twist>),
    TwistStamped(Subscription<TwistStamped>),
}

impl CommandSub {
    pub fn new(
        node: &mut Node,
        ty: CommandType,
        topic: &Name,
        q: &QosProfile,
    ) -> Result<Self, RosError> {
        use crate::config::io::PortType;
        let r = ty.kind().ros_name();
        Ok(match ty {
            CommandType::Float64MultiArray => Self::Array(subscribe(node, topic, r, q)?),
            CommandType::Twist => Self::Twist(subscribe(node, topic, r, q)?),
            CommandType::TwistStamped => Self::TwistStamped(subscribe(node, topic, r, q)?),
        })
    }

    pub fn stream(&self) -> LocalBoxStream<'_, Received<CommandMsg>> {
        match self {
            Self::Array(s) => stream(s, CommandMsg::Array),
            Self::Twist(s) => stream(s, CommandMsg::Twist),
            Self::TwistStamped(s) => stream(s, CommandMsg::TwistStamped),
        }
    }
}

/// The reference subscription (controller).
pub(crate) enum ReferenceSub {
    Array(Subscription<Float64MultiArray>),
    Trajectory(Subscription<JointTrajectory>),
    Path(Subscription<Path>),
}

impl ReferenceSub {
    pub fn new(
        node: &mut Node,
        ty: ReferenceType,
        topic: &Name,
        q: &QosProfile,
    ) -> Result<Self, RosError> {
        use crate::config::io::PortType;
        let r = ty.kind().ros_name();
        Ok(match ty {
            ReferenceType::Float64MultiArray => Self::Array(subscribe(node, topic, r, q)?),
            ReferenceType::JointTrajectory => Self::Trajectory(subscribe(node, topic, r, q)?),
            ReferenceType::Path => Self::Path(subscribe(node, topic, r, q)?),
        })
    }

    pub fn stream(&self) -> LocalBoxStream<'_, Received<ReferenceMsg>> {
        match self {
            Self::Array(s) => stream(s, ReferenceMsg::Array),
            Self::Trajectory(s) => stream(s, ReferenceMsg::Trajectory),
            Self::Path(s) => stream(s, ReferenceMsg::Path),
        }
    }
}

#[cfg(test)]
mod tests {
    use crate::wire::robot::{Covariance, Odometry};

    #[test]
    fn odometry_covariances_are_fixed_arrays_in_cdr() {
        let mut o = Odometry::default();
        o.header.frame_id = "odom".into();
        o.child_frame_id = "base_link".into();
        o.pose.covariance = Covariance([0.5; 36]);
        o.twist.twist.angular.z = -1.25;
        let mut bytes = Vec::new();
        cdr_encoding::to_writer::<_, byteorder::LittleEndian, _>(&mut bytes, &o).unwrap();
        // stamp 8, "odom" 4+5, pad 3, "base_link" 4+10, pad 6, pose 7x8, covariance 36x8
        // (no length prefix), twist 6x8, covariance 36x8
        assert_eq!(bytes.len(), 720);
        let (back, _) =
            cdr_encoding::from_bytes::<Odometry, byteorder::LittleEndian>(&bytes).unwrap();
        assert_eq!(back, o);
    }
}
