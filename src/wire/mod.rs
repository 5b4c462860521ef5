//! Wire types: each struct mirrors its `.msg` file field by field, in order, so that the CDR
//! bytes are those of the ROS 2 type. They carry no behaviour; conversions to and from the
//! domain types are in `ros::convert`. `knr_msgs` types mirror `msg/` of this repo.
//!
//! Why a module of its own, outside `ros/`: these are plain serde structs, and both the DDS side
//! (`ros`, which marks them as `ros2_client::Message`s) and the recorder (`record`, which writes
//! and reads their CDR bytes in MCAP files) need them. Keeping them here lets either build
//! without the other: this module is the one narrow interface between the two.

use serde::{Deserialize, Serialize};

/// `builtin_interfaces/msg/Time`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Time {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds, < 1e9.
    pub nanosec: u32,
}

/// `std_msgs/msg/Header`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Header {
    /// Time stamp.
    pub stamp: Time,
    /// Frame id.
    pub frame_id: String,
}

/// `std_msgs/msg/MultiArrayDimension`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct MultiArrayDimension {
    /// Label.
    pub label: String,
    /// Size of this dimension.
    pub size: u32,
    /// Stride.
    pub stride: u32,
}

/// `std_msgs/msg/MultiArrayLayout`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct MultiArrayLayout {
    /// Dimensions.
    pub dim: Vec<MultiArrayDimension>,
    /// Padding elements at the front of data.
    pub data_offset: u32,
}

/// `std_msgs/msg/Float64MultiArray`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Float64MultiArray {
    /// Layout.
    pub layout: MultiArrayLayout,
    /// Values.
    pub data: Vec<f64>,
}

/// A `std_msgs/msg/Float64MultiArray` over borrowed values (empty layout): the same CDR bytes,
/// for recording a decoded vector without copying it.
#[derive(Clone, Debug, Serialize)]
pub struct ArrayView<'a> {
    /// Layout (empty).
    pub layout: MultiArrayLayout,
    /// Values.
    pub data: &'a [f64],
}

impl<'a> ArrayView<'a> {
    /// A view of `data`.
    pub fn new(data: &'a [f64]) -> Self {
        Self {
            layout: MultiArrayLayout::default(),
            data,
        }
    }
}

/// `diagnostic_msgs/msg/KeyValue`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct KeyValue {
    /// Key.
    pub key: String,
    /// Value.
    pub value: String,
}

/// `diagnostic_msgs/msg/DiagnosticStatus`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DiagnosticStatus {
    /// OK=0, WARN=1, ERROR=2, STALE=3.
    pub level: u8,
    /// Name.
    pub name: String,
    /// Message.
    pub message: String,
    /// Hardware id.
    pub hardware_id: String,
    /// Values.
    pub values: Vec<KeyValue>,
}

impl DiagnosticStatus {
    /// OK.
    pub const OK: u8 = 0;
    /// WARN.
    pub const WARN: u8 = 1;
    /// ERROR.
    pub const ERROR: u8 = 2;
    /// STALE.
    pub const STALE: u8 = 3;
}

/// `diagnostic_msgs/msg/DiagnosticArray`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DiagnosticArray {
    /// Header.
    pub header: Header,
    /// Statuses.
    pub status: Vec<DiagnosticStatus>,
}

/// `knr_msgs/msg/ControllerStatus` (see `msg/msg/ControllerStatus.msg`).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ControllerStatus {
    /// Header.
    pub header: Header,
    /// PHASE_EXPLORE=0, PHASE_TRACK=1, PHASE_SAFE=2.
    pub phase: u8,
    /// STEP_CONVERGED=0 .. STEP_NON_FINITE=3.
    pub step_status: u8,
    /// Seconds since the track phase began.
    pub t_track: f64,
    /// State used.
    pub state: Vec<f64>,
    /// y = h(x) of that state.
    pub output: Vec<f64>,
    /// r(t).
    pub setpoint: Vec<f64>,
    /// r(t + T).
    pub reference: Vec<f64>,
    /// g(x, u).
    pub prediction: Vec<f64>,
    /// Command published.
    pub command: Vec<f64>,
    /// Age of the state (s).
    pub state_age_s: f64,
    /// Ticks.
    pub ticks: u64,
    /// Missed ticks.
    pub missed_ticks: u64,
    /// Refused inputs.
    pub rejected_messages: u64,
    /// Stale-state events.
    pub state_timeouts: u64,
    /// Model version (0: none).
    pub model_version: u32,
    /// Condition number of the model's fit.
    pub model_condition_number: f64,
    /// Spectral radius of A.
    pub model_spectral_radius: f64,
    /// Compute time of the tick (us).
    pub tick_compute_us: f64,
    /// Plant changes the online learner's monitor detected since start.
    pub changes_detected: u32,
    /// The monitor's CUSUM statistic (a change is flagged when it reaches the threshold).
    pub change_statistic: f64,
    /// Reason for the phase / status.
    pub message: String,
}

/// `knr_msgs/msg/KoopmanModel` (see `msg/msg/KoopmanModel.msg`).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct KoopmanModelMsg {
    /// Header.
    pub header: Header,
    /// Version.
    pub version: u32,
    /// Step (s).
    pub dt: f64,
    /// State names.
    pub states: Vec<String>,
    /// Input names.
    pub inputs: Vec<String>,
    /// Basis sources.
    pub basis: Vec<String>,
    /// A, row-major N x N.
    pub a: Vec<f64>,
    /// B, row-major N x m.
    pub b: Vec<f64>,
    /// C, row-major n x N.
    pub c: Vec<f64>,
    /// Snapshot pairs used.
    pub snapshots: u64,
    /// Condition number.
    pub condition_number: f64,
    /// Rank.
    pub rank: u32,
    /// Spectral radius.
    pub spectral_radius: f64,
    /// Residual RMS per lifted coordinate.
    pub residual_rms: Vec<f64>,
}

/// `knr_msgs/srv/ResetState` request.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ResetStateRequest {
    /// New state.
    pub state: Vec<f64>,
}

/// `knr_msgs/srv/ResetState` response.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ResetStateResponse {
    /// Whether the state was set.
    pub success: bool,
    /// Why not, or "ok".
    pub message: String,
}

/// `std_srvs/srv/Trigger` request: an empty message, which ROS IDL fills with one dummy byte.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TriggerRequest {
    /// rosidl's placeholder member of empty structures.
    pub structure_needs_at_least_one_member: u8,
}

/// `std_srvs/srv/Trigger` response (also `SetBool`'s).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TriggerResponse {
    /// Whether it worked.
    pub success: bool,
    /// What happened.
    pub message: String,
}

/// `std_srvs/srv/SetBool` request.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SetBoolRequest {
    /// The value.
    pub data: bool,
}

/// `rosgraph_msgs/msg/Clock`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Clock {
    /// The time.
    pub clock: Time,
}

pub mod adapt;
pub mod convert;
pub mod robot;

/// `rcl_interfaces/msg/ParameterValue` (for reading recorded parameter events; the nodes
/// publish ros2-client's own type, which has the same fields in the same order).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ParameterValue {
    /// `rcl_interfaces/msg/ParameterType` of the value.
    pub r#type: u8,
    /// Bool.
    pub bool_value: bool,
    /// Integer.
    pub integer_value: i64,
    /// Double.
    pub double_value: f64,
    /// String.
    pub string_value: String,
    /// Bytes.
    pub byte_array_value: Vec<u8>,
    /// Bools.
    pub bool_array_value: Vec<bool>,
    /// Integers.
    pub integer_array_value: Vec<i64>,
    /// Doubles.
    pub double_array_value: Vec<f64>,
    /// Strings.
    pub string_array_value: Vec<String>,
}

/// `rcl_interfaces/msg/Parameter`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Parameter {
    /// Full name.
    pub name: String,
    /// Value.
    pub value: ParameterValue,
}

/// `rcl_interfaces/msg/ParameterEvent`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ParameterEvent {
    /// When it happened.
    pub stamp: Time,
    /// Fully qualified node name.
    pub node: String,
    /// Declared.
    pub new_parameters: Vec<Parameter>,
    /// Changed.
    pub changed_parameters: Vec<Parameter>,
    /// Deleted.
    pub deleted_parameters: Vec<Parameter>,
}
