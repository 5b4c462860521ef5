//! What the benches share: the per-tick messages as the Van der Pol controller fills them
//! (two states, one input, one output).

use knr::ros::msgs::{ControllerStatus, Float64MultiArray};

/// The command.
pub fn command() -> Float64MultiArray {
    array(vec![0.5])
}

/// A `Float64MultiArray` of `data`, no layout (as the nodes publish it).
pub fn array(data: Vec<f64>) -> Float64MultiArray {
    Float64MultiArray {
        layout: Default::default(),
        data,
    }
}

/// The status.
pub fn status() -> ControllerStatus {
    ControllerStatus {
        state: vec![0.1, 0.2],
        output: vec![0.1],
        setpoint: vec![0.2],
        reference: vec![0.2],
        prediction: vec![0.15],
        command: vec![0.5],
        message: "tracking".into(),
        ..Default::default()
    }
}
