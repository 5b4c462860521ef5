//! Conversions between wire types and domain types.

use super::{Float64MultiArray, Header, KoopmanModelMsg, Time};
use crate::koopman::{FitStats, KoopmanModel};
use nalgebra::DMatrix;

/// A header stamp of ns since the epoch (of ROS time).
pub fn stamp(ns: i64) -> Time {
    Time {
        sec: (ns.div_euclid(1_000_000_000)) as i32,
        nanosec: ns.rem_euclid(1_000_000_000) as u32,
    }
}

/// A flat array message with an empty layout (what `ros2 topic pub "{data: [...]}"` sends).
pub fn array(values: &[f64]) -> Float64MultiArray {
    Float64MultiArray {
        layout: Default::default(),
        data: values.to_vec(),
    }
}

fn row_major(m: &nalgebra::DMatrix<f64>) -> Vec<f64> {
    let mut v = Vec::with_capacity(m.len());
    for i in 0..m.nrows() {
        for j in 0..m.ncols() {
            v.push(m[(i, j)]);
        }
    }
    v
}

/// The `model` message of a model, stamped `stamp`.
pub fn model_msg(model: &KoopmanModel, version: u32, stamp: Time) -> KoopmanModelMsg {
    let (n, nn) = (model.states.len(), model.dim());
    let mut c = vec![0.0; n * nn];
    for i in 0..n {
        c[i * nn + i] = 1.0;
    }
    KoopmanModelMsg {
        header: Header {
            stamp,
            frame_id: String::new(),
        },
        version,
        dt: model.dt,
        states: model.states.clone(),
        inputs: model.inputs.clone(),
        basis: model.basis.clone(),
        a: row_major(&model.a),
        b: row_major(&model.b),
        c,
        snapshots: model.stats.snapshots as u64,
        condition_number: model.stats.condition_number,
        rank: model.stats.rank as u32,
        spectral_radius: model.stats.spectral_radius,
        residual_rms: model.stats.residual_rms.clone(),
    }
}

/// The model of a `model` message (e.g. read back from a recording): the inverse of
/// [`model_msg`]. Refuses a message whose matrices do not match its basis and inputs.
pub fn model_from_msg(m: &KoopmanModelMsg) -> Result<KoopmanModel, String> {
    let nn = m.basis.len();
    let mi = m.inputs.len();
    if m.a.len() != nn * nn || m.b.len() != nn * mi {
        return Err(format!(
            "recorded model v{} has A {} / B {} values for {nn} basis functions and {mi} inputs",
            m.version,
            m.a.len(),
            m.b.len()
        ));
    }
    Ok(KoopmanModel {
        a: DMatrix::from_row_slice(nn, nn, &m.a),
        b: DMatrix::from_row_slice(nn, mi, &m.b),
        dt: m.dt,
        states: m.states.clone(),
        inputs: m.inputs.clone(),
        basis: m.basis.clone(),
        stats: FitStats {
            snapshots: m.snapshots as usize,
            residual_rms: m.residual_rms.clone(),
            condition_number: m.condition_number,
            rank: m.rank as usize,
            spectral_radius: m.spectral_radius,
        },
    })
}
