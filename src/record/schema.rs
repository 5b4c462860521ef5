//! Message definitions as rosbag2 stores them in an MCAP schema (`ros2msg` encoding): the
//! type's own `.msg` text, then each type it depends on, depth first, after a line of 80 `=`
//! and `MSG: pkg/Type`. Readers (rosbags, Foxglove, `ros2 bag play`) parse this text to decode
//! the CDR bytes, so every field here matches the ROS 2 Jazzy definitions (and `msg/` of this
//! repository for `knr_msgs`) in name, type and order.

/// `builtin_interfaces/msg/Time`.
const TIME: &str = "# Time indicates a specific point in time, relative to a clock's 0 point.\n\
int32 sec\n\
uint32 nanosec\n";

/// `std_msgs/msg/Header`.
const HEADER: &str = "# Standard metadata for higher-level stamped data types.\n\
builtin_interfaces/Time stamp\n\
string frame_id\n";

/// `std_msgs/msg/MultiArrayDimension`.
const MULTI_ARRAY_DIMENSION: &str = "string label   # label of given dimension\n\
uint32 size    # size of given dimension (in type units)\n\
uint32 stride  # stride of given dimension\n";

/// `std_msgs/msg/MultiArrayLayout`.
const MULTI_ARRAY_LAYOUT: &str =
    "# The multiarray declares a generic multi-dimensional array of a\n\
# particular data type.\n\
MultiArrayDimension[] dim # Array of dimension properties\n\
uint32 data_offset        # padding elements at front of data\n";

/// `std_msgs/msg/Float64MultiArray`.
const FLOAT64_MULTI_ARRAY: &str = "# Please look at the MultiArrayLayout message definition for\n\
# documentation on all multiarrays.\n\
\n\
MultiArrayLayout  layout        # specification of data layout\n\
float64[]         data          # array of data\n";

/// `diagnostic_msgs/msg/KeyValue`.
const KEY_VALUE: &str = "# What to label this value when viewing.\n\
string key\n\
# A value to track over time.\n\
string value\n";

/// `diagnostic_msgs/msg/DiagnosticStatus`.
const DIAGNOSTIC_STATUS: &str =
    "# This message holds the status of an individual component of the robot.\n\
\n\
# Possible levels of operations.\n\
byte OK=0\n\
byte WARN=1\n\
byte ERROR=2\n\
byte STALE=3\n\
\n\
# Level of operation enumerated above.\n\
byte level\n\
# A description of the test/component reporting.\n\
string name\n\
# A description of the status.\n\
string message\n\
# A hardware unique string.\n\
string hardware_id\n\
# An array of values associated with the status.\n\
KeyValue[] values\n";

/// `diagnostic_msgs/msg/DiagnosticArray`.
const DIAGNOSTIC_ARRAY: &str =
    "# This message is used to send diagnostic information about the state of the robot.\n\
std_msgs/Header header # for timestamp\n\
DiagnosticStatus[] status # an array of components being reported on\n";

/// `rcl_interfaces/msg/ParameterValue`.
const PARAMETER_VALUE: &str = "# Used to determine which of the next *_value fields are set.\n\
uint8 type\n\
bool bool_value\n\
int64 integer_value\n\
float64 double_value\n\
string string_value\n\
byte[] byte_array_value\n\
bool[] bool_array_value\n\
int64[] integer_array_value\n\
float64[] double_array_value\n\
string[] string_array_value\n";

/// `rcl_interfaces/msg/Parameter`.
const PARAMETER: &str = "# This is the message to communicate a parameter's name and value.\n\
string name\n\
ParameterValue value\n";

/// `rcl_interfaces/msg/ParameterEvent`.
const PARAMETER_EVENT: &str = "# This message contains a parameter event.\n\
builtin_interfaces/Time stamp\n\
string node\n\
Parameter[] new_parameters\n\
Parameter[] changed_parameters\n\
Parameter[] deleted_parameters\n";

/// `knr_msgs/msg/ControllerStatus`: the file in `msg/`.
const CONTROLLER_STATUS: &str = include_str!("../../msg/msg/ControllerStatus.msg");
/// `knr_msgs/msg/KoopmanModel`: the file in `msg/`.
const KOOPMAN_MODEL: &str = include_str!("../../msg/msg/KoopmanModel.msg");

/// The message types knr records.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum MsgType {
    /// `std_msgs/msg/Float64MultiArray` (state, reference, command).
    Float64MultiArray,
    /// `knr_msgs/msg/ControllerStatus`.
    ControllerStatus,
    /// `knr_msgs/msg/KoopmanModel`.
    KoopmanModel,
    /// `diagnostic_msgs/msg/DiagnosticArray`.
    DiagnosticArray,
    /// `rcl_interfaces/msg/ParameterEvent` (the plant's `/parameter_events`).
    ParameterEvent,
}

impl MsgType {
    /// Every type, in a fixed order.
    pub const ALL: [MsgType; 5] = [
        MsgType::Float64MultiArray,
        MsgType::ControllerStatus,
        MsgType::KoopmanModel,
        MsgType::DiagnosticArray,
        MsgType::ParameterEvent,
    ];

    /// The ROS 2 type name, `pkg/msg/Type` (the MCAP schema name).
    pub fn name(self) -> &'static str {
        match self {
            MsgType::Float64MultiArray => "std_msgs/msg/Float64MultiArray",
            MsgType::ControllerStatus => "knr_msgs/msg/ControllerStatus",
            MsgType::KoopmanModel => "knr_msgs/msg/KoopmanModel",
            MsgType::DiagnosticArray => "diagnostic_msgs/msg/DiagnosticArray",
            MsgType::ParameterEvent => "rcl_interfaces/msg/ParameterEvent",
        }
    }

    /// The type from its name (`pkg/msg/Type`).
    pub fn from_name(name: &str) -> Option<MsgType> {
        MsgType::ALL.into_iter().find(|t| t.name() == name)
    }

    /// The full definition text: the type's own, then its dependencies.
    pub fn definition(self) -> String {
        let (own, deps): (&str, &[(&str, &str)]) = match self {
            MsgType::Float64MultiArray => (
                FLOAT64_MULTI_ARRAY,
                &[
                    ("std_msgs/MultiArrayLayout", MULTI_ARRAY_LAYOUT),
                    ("std_msgs/MultiArrayDimension", MULTI_ARRAY_DIMENSION),
                ],
            ),
            MsgType::ControllerStatus => (
                CONTROLLER_STATUS,
                &[
                    ("std_msgs/Header", HEADER),
                    ("builtin_interfaces/Time", TIME),
                ],
            ),
            MsgType::KoopmanModel => (
                KOOPMAN_MODEL,
                &[
                    ("std_msgs/Header", HEADER),
                    ("builtin_interfaces/Time", TIME),
                ],
            ),
            MsgType::DiagnosticArray => (
                DIAGNOSTIC_ARRAY,
                &[
                    ("std_msgs/Header", HEADER),
                    ("builtin_interfaces/Time", TIME),
                    ("diagnostic_msgs/DiagnosticStatus", DIAGNOSTIC_STATUS),
                    ("diagnostic_msgs/KeyValue", KEY_VALUE),
                ],
            ),
            MsgType::ParameterEvent => (
                PARAMETER_EVENT,
                &[
                    ("builtin_interfaces/Time", TIME),
                    ("rcl_interfaces/Parameter", PARAMETER),
                    ("rcl_interfaces/ParameterValue", PARAMETER_VALUE),
                ],
            ),
        };
        let mut text = own.trim_end().to_string();
        text.push('\n');
        for (name, def) in deps {
            text.push_str(&"=".repeat(80));
            text.push_str("\nMSG: ");
            text.push_str(name);
            text.push('\n');
            text.push_str(def.trim_end());
            text.push('\n');
        }
        text
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn definitions_list_every_dependency_once_in_rosbag2_form() {
        let d = MsgType::DiagnosticArray.definition();
        assert!(d.starts_with("# This message is used"));
        let sep = format!("{}\nMSG: ", "=".repeat(80));
        let names: Vec<&str> = d
            .split(&sep)
            .skip(1)
            .map(|s| s.lines().next().unwrap())
            .collect();
        assert_eq!(
            names,
            [
                "std_msgs/Header",
                "builtin_interfaces/Time",
                "diagnostic_msgs/DiagnosticStatus",
                "diagnostic_msgs/KeyValue"
            ]
        );
        for t in MsgType::ALL {
            assert_eq!(MsgType::from_name(t.name()), Some(t));
            assert!(t.definition().ends_with('\n'));
        }
        // the knr types are the files of msg/, whole
        assert!(MsgType::ControllerStatus
            .definition()
            .contains("float64[] setpoint"));
    }
}
