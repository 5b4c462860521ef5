//! The wire types as ROS 2 messages: [`crate::wire`] holds the structs (pure serde, shared with
//! the recorder); this module marks them as `ros2_client` messages and names their ROS types in
//! one place.

pub use crate::wire::*;
use ros2_client::{Message, MessageTypeName, ServiceTypeName};

impl Message for Float64MultiArray {}
impl Message for DiagnosticArray {}
impl Message for ControllerStatus {}
impl Message for KoopmanModelMsg {}
impl Message for ResetStateRequest {}
impl Message for ResetStateResponse {}
impl Message for TriggerRequest {}
impl Message for TriggerResponse {}
impl Message for SetBoolRequest {}
impl Message for Clock {}

/// A message published by reference count. `Publisher::publish` takes its message by value,
/// so a node that refills one message each tick cloned it for every publication (each vector
/// an allocation: eight a tick for command and status); publishing a `Shared` clones the
/// `Arc`, and the next tick's `Arc::make_mut` refills it in place, since the writer has
/// serialized and dropped its clone by then. The wire form is `T`'s.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Shared<T>(pub std::sync::Arc<T>);

impl<T: Clone> Shared<T> {
    /// The message, to refill (a copy only if a publication still holds it).
    pub fn make_mut(&mut self) -> &mut T {
        std::sync::Arc::make_mut(&mut self.0)
    }
}

impl<T: serde::Serialize> serde::Serialize for Shared<T> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        self.0.serialize(s)
    }
}

impl<'de, T: serde::Deserialize<'de>> serde::Deserialize<'de> for Shared<T> {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        T::deserialize(d).map(|t| Shared(std::sync::Arc::new(t)))
    }
}

impl<T: Message> Message for Shared<T> {}

/// ROS type names, in one place.
pub mod types {
    use super::*;
    /// `std_msgs/msg/Float64MultiArray`.
    pub fn float64_multi_array() -> MessageTypeName {
        MessageTypeName::new("std_msgs", "Float64MultiArray")
    }
    /// `diagnostic_msgs/msg/DiagnosticArray`.
    pub fn diagnostic_array() -> MessageTypeName {
        MessageTypeName::new("diagnostic_msgs", "DiagnosticArray")
    }
    /// `knr_msgs/msg/ControllerStatus`.
    pub fn controller_status() -> MessageTypeName {
        MessageTypeName::new("knr_msgs", "ControllerStatus")
    }
    /// `knr_msgs/msg/KoopmanModel`.
    pub fn koopman_model() -> MessageTypeName {
        MessageTypeName::new("knr_msgs", "KoopmanModel")
    }
    /// `rosgraph_msgs/msg/Clock`.
    pub fn clock() -> MessageTypeName {
        MessageTypeName::new("rosgraph_msgs", "Clock")
    }
    /// `std_srvs/srv/Trigger`.
    pub fn trigger() -> ServiceTypeName {
        ServiceTypeName::new("std_srvs", "Trigger")
    }
    /// `std_srvs/srv/SetBool`.
    pub fn set_bool() -> ServiceTypeName {
        ServiceTypeName::new("std_srvs", "SetBool")
    }
    /// `knr_msgs/srv/ResetState`.
    pub fn reset_state() -> ServiceTypeName {
        ServiceTypeName::new("knr_msgs", "ResetState")
    }
}
