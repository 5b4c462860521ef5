//! The ROS 2 managed-node (lifecycle) state machine, as ROS 2's "Managed nodes" design and
//! `lifecycle_msgs` define it, and its wire types, so that `ros2 lifecycle get/set/list
//! /knr/controller` work. ros2-client has no lifecycle support.
//!
//! What the states mean for the controller: *unconfigured* and *inactive* publish no commands
//! (deactivating publishes the safe command once); *active* ticks; *cleanup* forgets the model
//! and data; *shutdown* ends the node (finalized).

use ros2_client::{Message, MessageTypeName, ServiceTypeName};
use serde::{Deserialize, Serialize};

/// `lifecycle_msgs/msg/State`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct State {
    /// Id (PRIMARY_STATE_*).
    pub id: u8,
    /// Label.
    pub label: String,
}

/// `lifecycle_msgs/msg/Transition`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Transition {
    /// Id (TRANSITION_*).
    pub id: u8,
    /// Label.
    pub label: String,
}

/// `lifecycle_msgs/msg/TransitionDescription`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TransitionDescription {
    /// The transition.
    pub transition: Transition,
    /// From.
    pub start_state: State,
    /// To.
    pub goal_state: State,
}

/// `lifecycle_msgs/msg/TransitionEvent`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TransitionEvent {
    /// Nanoseconds since the epoch.
    pub timestamp: u64,
    /// The transition.
    pub transition: Transition,
    /// From.
    pub start_state: State,
    /// To.
    pub goal_state: State,
}
impl Message for TransitionEvent {}

/// `lifecycle_msgs/srv/ChangeState` request.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ChangeStateRequest {
    /// Requested transition (by id, or by label when the id is 0).
    pub transition: Transition,
}
impl Message for ChangeStateRequest {}

/// `lifecycle_msgs/srv/ChangeState` response.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ChangeStateResponse {
    /// Whether the transition happened.
    pub success: bool,
}
impl Message for ChangeStateResponse {}

/// Empty request (`GetState`, `GetAvailableStates`, `GetAvailableTransitions`).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct EmptyRequest {
    /// rosidl's placeholder member of empty structures.
    pub structure_needs_at_least_one_member: u8,
}
impl Message for EmptyRequest {}

/// `lifecycle_msgs/srv/GetState` response.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct GetStateResponse {
    /// Current state.
    pub current_state: State,
}
impl Message for GetStateResponse {}

/// `lifecycle_msgs/srv/GetAvailableStates` response.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct GetAvailableStatesResponse {
    /// States.
    pub available_states: Vec<State>,
}
impl Message for GetAvailableStatesResponse {}

/// `lifecycle_msgs/srv/GetAvailableTransitions` response.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct GetAvailableTransitionsResponse {
    /// Transitions.
    pub available_transitions: Vec<TransitionDescription>,
}
impl Message for GetAvailableTransitionsResponse {}

/// Type names.
pub mod types {
    use super::*;
    /// `lifecycle_msgs/msg/TransitionEvent`.
    pub fn transition_event() -> MessageTypeName {
        MessageTypeName::new("lifecycle_msgs", "TransitionEvent")
    }
    /// A `lifecycle_msgs` service type.
    pub fn srv(name: &str) -> ServiceTypeName {
        ServiceTypeName::new("lifecycle_msgs", name)
    }
}

/// Primary states.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Primary {
    /// 1
    Unconfigured,
    /// 2
    Inactive,
    /// 3
    Active,
    /// 4
    Finalized,
}

impl Primary {
    /// Wire state.
    pub fn state(self) -> State {
        let (id, label) = match self {
            Primary::Unconfigured => (1, "unconfigured"),
            Primary::Inactive => (2, "inactive"),
            Primary::Active => (3, "active"),
            Primary::Finalized => (4, "finalized"),
        };
        State {
            id,
            label: label.into(),
        }
    }
}

/// The transitions of the managed-node design that a client may request: (id, label, from, to, intermediate
/// state id and label).
const TRANSITIONS: &[(u8, &str, Primary, Primary, u8, &str)] = &[
    (
        1,
        "configure",
        Primary::Unconfigured,
        Primary::Inactive,
        10,
        "configuring",
    ),
    (
        2,
        "cleanup",
        Primary::Inactive,
        Primary::Unconfigured,
        11,
        "cleaningup",
    ),
    (
        3,
        "activate",
        Primary::Inactive,
        Primary::Active,
        13,
        "activating",
    ),
    (
        4,
        "deactivate",
        Primary::Active,
        Primary::Inactive,
        14,
        "deactivating",
    ),
    (
        5,
        "shutdown",
        Primary::Unconfigured,
        Primary::Finalized,
        12,
        "shuttingdown",
    ),
    (
        6,
        "shutdown",
        Primary::Inactive,
        Primary::Finalized,
        12,
        "shuttingdown",
    ),
    (
        7,
        "shutdown",
        Primary::Active,
        Primary::Finalized,
        12,
        "shuttingdown",
    ),
];

/// The node's lifecycle.
#[derive(Clone, Debug)]
pub struct Lifecycle {
    /// Current primary state.
    pub state: Primary,
}

/// A transition that happened.
#[derive(Clone, Debug, PartialEq)]
pub struct Happened {
    /// Transition id.
    pub id: u8,
    /// Label.
    pub label: &'static str,
    /// From.
    pub from: Primary,
    /// To.
    pub to: Primary,
}

impl Happened {
    /// As a `TransitionEvent`.
    pub fn event(&self, timestamp_ns: u64) -> TransitionEvent {
        TransitionEvent {
            timestamp: timestamp_ns,
            transition: Transition {
                id: self.id,
                label: self.label.into(),
            },
            start_state: self.from.state(),
            goal_state: self.to.state(),
        }
    }
}

impl Lifecycle {
    /// Starts unconfigured.
    pub fn new() -> Self {
        Lifecycle {
            state: Primary::Unconfigured,
        }
    }

    /// Apply a requested transition (by id; when the id is 0, by label, as rclcpp does).
    pub fn change(&mut self, t: &Transition) -> Option<Happened> {
        let found = TRANSITIONS.iter().find(|(id, label, from, ..)| {
            *from == self.state
                && if t.id != 0 {
                    *id == t.id
                } else {
                    *label == t.label
                }
        })?;
        let h = Happened {
            id: found.0,
            label: found.1,
            from: found.2,
            to: found.3,
        };
        self.state = h.to;
        Some(h)
    }

    /// The transitions possible now.
    pub fn available(&self) -> Vec<TransitionDescription> {
        TRANSITIONS
            .iter()
            .filter(|t| t.2 == self.state)
            .map(|t| TransitionDescription {
                transition: Transition {
                    id: t.0,
                    label: t.1.into(),
                },
                start_state: t.2.state(),
                goal_state: t.3.state(),
            })
            .collect()
    }

    /// All states (primary and transition states).
    pub fn all_states() -> Vec<State> {
        let mut v: Vec<State> = [
            Primary::Unconfigured,
            Primary::Inactive,
            Primary::Active,
            Primary::Finalized,
        ]
        .iter()
        .map(|p| p.state())
        .collect();
        for (id, label) in [
            (10, "configuring"),
            (11, "cleaningup"),
            (12, "shuttingdown"),
            (13, "activating"),
            (14, "deactivating"),
            (15, "errorprocessing"),
        ] {
            v.push(State {
                id,
                label: label.into(),
            });
        }
        v
    }
}

impl Default for Lifecycle {
    fn default() -> Self {
        Self::new()
    }
}

/// The lifecycle services of a node (`~/change_state`, `~/get_state`,
/// `~/get_available_states`, `~/get_available_transitions`, `~/get_transition_graph`) and its
/// `~/transition_event` publisher.
pub(crate) struct LifecycleServices {
    change: Srv<ChangeStateRequest, ChangeStateResponse>,
    get: Srv<EmptyRequest, GetStateResponse>,
    states: Srv<EmptyRequest, GetAvailableStatesResponse>,
    transitions: Srv<EmptyRequest, GetAvailableTransitionsResponse>,
    graph: Srv<EmptyRequest, GetAvailableTransitionsResponse>,
    events: ros2_client::Publisher<TransitionEvent>,
}

type Srv<Q, P> = ros2_client::Server<Q, P>;

/// A lifecycle request that only reads the state.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Query {
    /// `~/get_state`.
    State,
    /// `~/get_available_states`.
    AllStates,
    /// `~/get_available_transitions`.
    Transitions,
    /// `~/get_transition_graph`.
    Graph,
}

impl LifecycleServices {
    /// Create them under the node's private namespace.
    pub(crate) fn new(
        node: &mut ros2_client::Node,
        names: &super::args::Names,
        mapping: ros2_client::ServiceMapping,
    ) -> Result<Self, super::RosError> {
        let q = super::qos::service;
        let eq = super::qos::diagnostics_publisher(&Default::default());
        let t = node.create_topic(
            &names.name("~/transition_event")?,
            types::transition_event(),
            &eq,
        )?;
        let srv = |name: &str, ty: &str| -> Result<_, super::RosError> {
            Ok((names.name(name)?, types::srv(ty)))
        };
        let (change, get, states, transitions, graph) = (
            srv("~/change_state", "ChangeState")?,
            srv("~/get_state", "GetState")?,
            srv("~/get_available_states", "GetAvailableStates")?,
            srv("~/get_available_transitions", "GetAvailableTransitions")?,
            srv("~/get_transition_graph", "GetAvailableTransitions")?,
        );
        Ok(Self {
            change: node.create_server(mapping, &change.0, &change.1, q(), q())?,
            get: node.create_server(mapping, &get.0, &get.1, q(), q())?,
            states: node.create_server(mapping, &states.0, &states.1, q(), q())?,
            transitions: node.create_server(mapping, &transitions.0, &transitions.1, q(), q())?,
            graph: node.create_server(mapping, &graph.0, &graph.1, q(), q())?,
            events: node.create_publisher(&t, Some(eq))?,
        })
    }

    /// `~/change_state` requests (undecodable ones are dropped).
    pub(crate) fn changes(
        &self,
    ) -> impl futures::Stream<Item = (ros2_client::RmwRequestId, ChangeStateRequest)> + '_ {
        use futures::StreamExt;
        self.change
            .receive_request_stream()
            .filter_map(|r| std::future::ready(r.ok()))
    }

    /// The read-only requests of all four query services, as one stream.
    pub(crate) fn queries(
        &self,
    ) -> impl futures::Stream<Item = (ros2_client::RmwRequestId, Query)> + '_ {
        use futures::stream::select;
        select(
            select(
                tagged(&self.get, Query::State),
                tagged(&self.states, Query::AllStates),
            ),
            select(
                tagged(&self.transitions, Query::Transitions),
                tagged(&self.graph, Query::Graph),
            ),
        )
    }

    /// Answer a read-only request about `life`.
    pub(crate) async fn answer(&self, life: &Lifecycle, id: ros2_client::RmwRequestId, q: Query) {
        let _ = match q {
            Query::State => {
                let resp = GetStateResponse {
                    current_state: life.state.state(),
                };
                self.get.async_send_response(id, resp).await
            }
            Query::AllStates => {
                let resp = GetAvailableStatesResponse {
                    available_states: Lifecycle::all_states(),
                };
                self.states.async_send_response(id, resp).await
            }
            Query::Transitions => {
                let resp = GetAvailableTransitionsResponse {
                    available_transitions: life.available(),
                };
                self.transitions.async_send_response(id, resp).await
            }
            Query::Graph => {
                let all = [Primary::Unconfigured, Primary::Inactive, Primary::Active]
                    .iter()
                    .flat_map(|p| Lifecycle { state: *p }.available())
                    .collect();
                let resp = GetAvailableTransitionsResponse {
                    available_transitions: all,
                };
                self.graph.async_send_response(id, resp).await
            }
        };
    }

    /// Reply to a `~/change_state` request.
    pub(crate) async fn reply_change(&self, id: ros2_client::RmwRequestId, success: bool) {
        let _ = self
            .change
            .async_send_response(id, ChangeStateResponse { success })
            .await;
    }

    /// Publish a transition on `~/transition_event`, stamped with the system clock.
    pub(crate) fn announce(&self, h: &Happened) {
        let _ = self.events.publish(h.event(super::system_time_ns() as u64));
    }
}

/// The requests of a query service, tagged with which one it is.
fn tagged<P: Message + 'static>(
    s: &Srv<EmptyRequest, P>,
    q: Query,
) -> impl futures::Stream<Item = (ros2_client::RmwRequestId, Query)> + '_ {
    use futures::StreamExt;
    s.receive_request_stream()
        .filter_map(move |r| std::future::ready(r.ok().map(|(id, _)| (id, q))))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn managed_node_transitions() {
        let mut l = Lifecycle::new();
        let by_label = |s: &str| Transition {
            id: 0,
            label: s.into(),
        };
        assert!(
            l.change(&by_label("activate")).is_none(),
            "not from unconfigured"
        );
        assert_eq!(
            l.change(&by_label("configure")).unwrap().to,
            Primary::Inactive
        );
        assert_eq!(l.available().len(), 3); // cleanup, activate, shutdown
        assert_eq!(
            l.change(&Transition {
                id: 3,
                label: String::new()
            })
            .unwrap()
            .to,
            Primary::Active
        );
        assert_eq!(
            l.change(&by_label("deactivate")).unwrap().to,
            Primary::Inactive
        );
        assert_eq!(
            l.change(&by_label("cleanup")).unwrap().to,
            Primary::Unconfigured
        );
        let h = l.change(&by_label("shutdown")).unwrap();
        assert_eq!((h.id, h.to), (5, Primary::Finalized));
        assert!(l.available().is_empty());
        assert_eq!(Lifecycle::all_states().len(), 10);
    }
}
