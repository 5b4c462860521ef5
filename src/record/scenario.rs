//! The series a scenario is scored on, decoded from a controller's recording.
//!
//! Why from the bag: the score must judge the plant's *true* output (the recorded `true_state`,
//! noise-free) against the reference, and mark what the controller did (detections, model
//! swaps, commands) on the same clock, whatever node or run produced it. The controller's own
//! summary only has totals.
//!
//! Times are seconds on the recording's clock: ROS time (simulated seconds under `/clock`) or
//! the system clock. A `true_state` sample counts at its publish time (the plant's send time,
//! which is its sample time); its error is `h(x_true) - r(t - t0)` with `t0` the start of the
//! track phase, known from any status row as `stamp - t_track`. Without a configured reference
//! the setpoint of the newest status row is used.

use super::{Bag, RecordError};
use crate::config::Config;
use crate::expr::Program;
use crate::online::Phase;
use crate::reference::Reference;
use crate::scenario::ErrorSample;
use crate::wire::{ControllerStatus, Float64MultiArray};

/// A loop away this many periods is a stall: the plant ran open loop on a command for at
/// least two periods more than it should. (One late period is common on this 2-core VM: 16-28
/// ms holes in the plant's samples come a few times a minute with nothing else running.)
pub const STALL_PERIODS: u64 = 3;

/// What a controller's recording says about a run.
#[derive(Clone, Debug, Default)]
pub struct RunSeries {
    /// Squared true tracking errors while tracking (needs `true_state` in the bag).
    pub errors: Vec<ErrorSample>,
    /// Times the controller flagged a plant change (status `changes_detected` went up).
    pub detections: Vec<f64>,
    /// Times a new model came into use (status `model_version` went up after the first).
    pub swaps: Vec<f64>,
    /// Start of the (first) track phase.
    pub track_start: Option<f64>,
    /// Status rows whose command is outside `[u_min, u_max]`.
    pub commands_outside: u64,
    /// Status rows read.
    pub rows: u64,
    /// Times the loop stalled, away for [`STALL_PERIODS`] periods or more: the controller's
    /// status `missed_ticks` went up by that less one from a row to the next, or the plant's
    /// `true_state` came that many of its periods after the one before. A stall is the
    /// machine's, not the plant's: the scenario reports it beside the score.
    pub stalls: Vec<f64>,
}

fn secs(stamp: &crate::wire::Time) -> f64 {
    stamp.sec as f64 + stamp.nanosec as f64 * 1e-9
}

/// Decode the series of the controller recording `bag` run with `cfg`.
pub fn series(bag: &Bag, cfg: &Config) -> Result<RunSeries, RecordError> {
    let ch = bag.find("knr_msgs/msg/ControllerStatus", "status")?;
    let mut out = RunSeries::default();
    let (mut detected, mut version, mut missed) = (0u32, 0u32, 0u64);
    // (time, setpoint) of each tracking row, for runs without a configured reference
    let mut setpoints: Vec<(f64, Vec<f64>)> = Vec::new();
    let c = &cfg.controller;
    for m in bag.on(ch) {
        let s: ControllerStatus = bag.decode(m)?;
        let t = secs(&s.header.stamp);
        out.rows += 1;
        if s.changes_detected > detected {
            out.detections.push(t);
        }
        if s.model_version > version && version > 0 {
            out.swaps.push(t);
        }
        if s.missed_ticks >= missed + STALL_PERIODS - 1 && out.rows > 1 {
            out.stalls.push(t);
        }
        missed = missed.max(s.missed_ticks);
        detected = detected.max(s.changes_detected);
        version = version.max(s.model_version);
        let outside = s.command.iter().enumerate().any(|(i, &u)| {
            !(c.u_min.get(i).is_none_or(|&lo| u >= lo) && c.u_max.get(i).is_none_or(|&hi| u <= hi))
        });
        out.commands_outside += u64::from(outside);
        if s.phase == Phase::Track as u8 {
            out.track_start.get_or_insert(t - s.t_track);
            setpoints.push((t, s.setpoint.clone()));
        }
    }
    if let (Some(t0), Ok(ch)) = (
        out.track_start,
        bag.find("std_msgs/msg/Float64MultiArray", "true_state"),
    ) {
        out.errors = true_errors(bag, ch, cfg, t0, &setpoints)?;
        let late = (STALL_PERIODS as f64 - 0.5) / cfg.plant.rate_hz;
        let gaps = out.errors.windows(2).filter(|w| w[1].t - w[0].t > late);
        out.stalls.extend(gaps.map(|w| w[1].t));
        out.stalls.sort_by(f64::total_cmp);
    }
    Ok(out)
}

/// Squared errors of the true output against the reference, from `t0` on.
fn true_errors(
    bag: &Bag,
    ch: usize,
    cfg: &Config,
    t0: f64,
    setpoints: &[(f64, Vec<f64>)],
) -> Result<Vec<ErrorSample>, RecordError> {
    let content = |why: String| RecordError::Content(bag.path.clone(), why);
    let states: Vec<&str> = cfg.plant.states.iter().map(String::as_str).collect();
    let srcs: Vec<&str> = cfg.controller.outputs.iter().map(String::as_str).collect();
    let h = Program::compile(&srcs, &states, &[]).map_err(|e| content(format!("outputs: {e}")))?;
    let reference = match &cfg.controller.reference {
        Some(r) => Some(Reference::from_exprs(r).map_err(|e| content(format!("reference: {e}")))?),
        None => None,
    };
    let k = srcs.len();
    let (mut y, mut r) = (vec![0.0; k], vec![0.0; k]);
    let mut out = Vec::new();
    let mut next_row = 0;
    for m in bag.on(ch) {
        let x: Float64MultiArray = bag.decode(m)?;
        let t = m.publish_time as f64 * 1e-9;
        if t < t0 || x.data.len() != states.len() {
            continue;
        }
        h.eval(&x.data, &mut y);
        match &reference {
            Some(rf) => rf.eval(t - t0, &mut r),
            None => {
                while next_row + 1 < setpoints.len() && setpoints[next_row + 1].0 <= t {
                    next_row += 1;
                }
                match setpoints.get(next_row) {
                    Some((_, sp)) if sp.len() == k => r.copy_from_slice(sp),
                    _ => continue,
                }
            }
        }
        let sq = y.iter().zip(&r).map(|(a, b)| (a - b) * (a - b)).sum();
        out.push(ErrorSample { t, sq });
    }
    // in sample-time order, as the score needs: the bag has them in arrival order, and a
    // sample the reader got late (a repaired loss) would read as the run's last window
    out.sort_by(|a, b| a.t.total_cmp(&b.t));
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::record::writer::{ChannelSpec, QosDesc, Recorder, RecorderOptions};
    use crate::record::{ChannelId, MsgType};
    use crate::wire::{Header, Time};

    fn spec(topic: &str, msg: MsgType) -> ChannelSpec {
        let qos = QosDesc {
            reliable: true,
            transient_local: false,
            depth: 10,
        };
        ChannelSpec {
            topic: topic.into(),
            msg,
            qos,
        }
    }

    fn stamp(t: f64) -> Time {
        Time {
            sec: t.floor() as i32,
            nanosec: ((t - t.floor()) * 1e9).round() as u32,
        }
    }

    /// A Van der Pol run: tracking from t = 10 (x1 = r + err(t)), a detection at 30.2, model
    /// versions 1 -> 2 at 31, one command outside the box, stalls at 33 (3 ticks missed) and
    /// 34.04 (no true state from 34.00 to 34.03), below the stall level at 35 (one tick
    /// missed) and 36.01 (the true state at 36.00 missing from its place: it comes last, after
    /// the run, as a sample delivered late does).
    fn write_bag(path: &std::path::Path, cfg: &Config, err: impl Fn(f64) -> f64) {
        let channels = vec![
            spec("/knr/status", MsgType::ControllerStatus),
            spec("/knr/true_state", MsgType::Float64MultiArray),
        ];
        let mut rec = Recorder::create(RecorderOptions::new(path, channels)).unwrap();
        let r = Reference::from_exprs(cfg.controller.reference.as_ref().unwrap()).unwrap();
        let mut rv = [0.0];
        for k in 0..4000u64 {
            let t = k as f64 * 0.01;
            let ns = (t * 1e9).round() as u64;
            let tracking = t >= 10.0;
            let status = ControllerStatus {
                header: Header {
                    stamp: stamp(t),
                    frame_id: String::new(),
                },
                phase: if tracking { 1 } else { 0 },
                t_track: if tracking { t - 10.0 } else { 0.0 },
                changes_detected: u32::from(t >= 30.2),
                model_version: 1 + u32::from(t >= 31.0),
                missed_ticks: u64::from(t >= 33.0) * 3 + u64::from(t >= 35.0),
                command: vec![if k == 500 { 1e3 } else { 0.5 }],
                ..Default::default()
            };
            assert!(rec.record(ChannelId(0), ns, ns, &status));
            if (3400..3404).contains(&k) || k == 3600 {
                continue; // the plant stalled at 34.00-34.03; one late sample at 36
            }
            r.eval((t - 10.0).max(0.0), &mut rv);
            let x = Float64MultiArray {
                layout: Default::default(),
                data: vec![rv[0] + err(t), 0.0],
            };
            assert!(rec.record(ChannelId(1), ns, ns, &x));
        }
        r.eval(26.0, &mut rv);
        let late = Float64MultiArray {
            layout: Default::default(),
            data: vec![rv[0] + err(36.0), 0.0],
        };
        assert!(rec.record(ChannelId(1), 40_000_000_000, 36_000_000_000, &late));
        assert_eq!(rec.finish().error, None);
    }

    #[test]
    fn the_series_of_a_recorded_run_marks_true_errors_detections_swaps_and_stalls() {
        let dir = std::env::temp_dir().join(format!("knr_scenario_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("run.mcap");
        let cfg = Config::load(std::path::Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/config/van_der_pol.yaml"
        )))
        .unwrap();
        write_bag(&path, &cfg, |t| if t < 30.0 { 1e-3 } else { 1e-2 });
        let s = series(&Bag::open(&path).unwrap(), &cfg).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
        assert_eq!(s.rows, 4000);
        assert!((s.track_start.unwrap() - 10.0).abs() < 1e-6);
        assert_eq!(s.errors.len(), 2996, "one sample per true state from t0 on");
        assert!(
            s.errors.windows(2).all(|w| w[0].t <= w[1].t),
            "errors in time order, the late sample in its place"
        );
        let at = |t: f64| s.errors.iter().find(|e| (e.t - t).abs() < 1e-6).unwrap().sq;
        assert!((at(20.0) - 1e-6).abs() < 1e-12, "{}", at(20.0));
        assert!((at(35.0) - 1e-4).abs() < 1e-10, "{}", at(35.0));
        assert_eq!(s.detections.len(), 1);
        assert!((s.detections[0] - 30.2).abs() < 1e-6);
        assert_eq!(s.swaps.len(), 1);
        assert!((s.swaps[0] - 31.0).abs() < 1e-6);
        assert_eq!(s.commands_outside, 1);
        assert_eq!(s.stalls.len(), 2, "{:?}", s.stalls);
        assert!((s.stalls[0] - 33.0).abs() < 1e-6 && (s.stalls[1] - 34.04).abs() < 1e-6);
    }
}
