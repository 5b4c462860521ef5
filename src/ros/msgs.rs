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
