//! The nodes' real-time settings, read once from the config and applied in one place.
//!
//! Both nodes take ros2_control_node's three: `controller.thread_priority`,
//! `controller.cpu_affinity` and `controller.lock_memory`. The event loop's thread gets them
//! here, the ticker's thread in [`crate::rt::Ticker::start`]; what the OS refused is logged
//! once and reported in the summary ([`RtReport`]), and the node runs on with what it got.
//!
//! `thread_priority` also goes to RustDDS's participant event loop, the thread that receives
//! the datagrams and hands the loop its states. Why: left at the normal policy under
//! `SCHED_FIFO` loops, it ran only when they left a CPU free, so the states a loop waited for
//! queued behind the loops themselves (`knr controller --instances 100` beside `knr plant
//! --instances 100`, both at `SCHED_FIFO 80`, six alternating pairs: state age p99 17.6-29.7
//! ms and median settled MSE 1.9e-8 to 1.9e-6 without it, 1.9-9.5 ms and 6.3e-9 to 6.0e-8 with
//! it; BENCHMARKS.md). RustDDS has no hook for its threads' policy, so the thread is found by
//! its name. Cyclone DDS users set the same for its receive threads (its `Threads` setting).

use crate::config::Config;
use crate::rt::{self, RtOutcome, RtSettings};
use tracing::{info, warn};

/// The real-time settings of a node run with `cfg`.
pub fn settings(cfg: &Config) -> RtSettings {
    let c = &cfg.controller;
    RtSettings {
        priority: c.thread_priority,
        cpus: c.cpu_affinity.clone(),
        lock_memory: c.lock_memory,
    }
}

/// The name RustDDS gives its participant's event-loop thread (`RustDDS Participant {id}
/// event loop`), as far as the kernel keeps it ([`crate::rt::THREAD_NAME_MAX`] bytes).
const DDS_EVENT_LOOP: &str = "RustDDS Partici";

/// Apply `rt` to the calling thread (the event loop's), the DDS event loop's thread and the
/// process; log what was granted and what refused. Call it after the node's DDS context exists.
pub fn enter(name: &str, rt: &RtSettings) -> RtReport {
    let got = rt.apply();
    let dds =
        (rt.priority > 0).then(
            || match rt::set_realtime_named(DDS_EVENT_LOOP, rt.priority) {
                Ok(0) => Err(format!("no thread named {DDS_EVENT_LOOP:?}")),
                Ok(_) => Ok(()),
                Err(e) => Err(e.to_string()),
            },
        );
    let dds_refused = dds.as_ref().and_then(|r| r.as_ref().err());
    let refused = got
        .refused()
        .chain(dds_refused.map(|e| ("dds_thread_priority", e.as_str())));
    for (setting, why) in refused {
        warn!(node = %name, setting, error = %why, "real-time setting refused; running without it");
    }
    let report = RtReport::new(rt, &got, &dds);
    if report.any_granted() {
        info!(node = %name, thread_priority = %report.thread_priority, dds_thread_priority = %report.dds_thread_priority, cpu_affinity = %report.cpu_affinity, lock_memory = %report.lock_memory, "real-time settings");
    }
    report
}

/// What became of each real-time setting: `off`, what was granted, or `refused: <reason>`.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RtReport {
    /// `SCHED_FIFO` priority.
    pub thread_priority: String,
    /// The same priority for RustDDS's participant event loop (`thread_priority` asks both).
    #[serde(default)]
    pub dds_thread_priority: String,
    /// CPUs.
    pub cpu_affinity: String,
    /// Locked memory.
    pub lock_memory: String,
}

impl RtReport {
    fn new(rt: &RtSettings, got: &RtOutcome, dds: &Option<Result<(), String>>) -> Self {
        let say = |r: &Option<Result<(), String>>, granted: String| match r {
            None => "off".to_string(),
            Some(Ok(())) => granted,
            Some(Err(e)) => format!("refused: {e}"),
        };
        Self {
            thread_priority: say(&got.priority, format!("SCHED_FIFO {}", rt.priority)),
            dds_thread_priority: say(dds, format!("SCHED_FIFO {}", rt.priority)),
            cpu_affinity: say(&got.cpus, format!("{:?}", rt.cpus)),
            lock_memory: say(&got.lock_memory, "locked".into()),
        }
    }

    fn any_granted(&self) -> bool {
        [
            &self.thread_priority,
            &self.dds_thread_priority,
            &self.cpu_affinity,
            &self.lock_memory,
        ]
        .iter()
        .any(|s| *s != "off" && !s.starts_with("refused"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_report_says_off_granted_or_refused_with_the_reason() {
        let rt = RtSettings {
            priority: 50,
            cpus: vec![0, 1],
            lock_memory: false,
        };
        let got = RtOutcome {
            priority: Some(Err("Operation not permitted (os error 1)".into())),
            cpus: Some(Ok(())),
            lock_memory: None,
        };
        let dds = Some(Err("no thread named \"RustDDS Partici\"".to_string()));
        let r = RtReport::new(&rt, &got, &dds);
        assert_eq!(
            r.thread_priority,
            "refused: Operation not permitted (os error 1)"
        );
        assert_eq!(
            r.dds_thread_priority,
            "refused: no thread named \"RustDDS Partici\""
        );
        assert_eq!(r.cpu_affinity, "[0, 1]");
        assert_eq!(r.lock_memory, "off");
        assert!(r.any_granted());
        let none = RtReport::new(&RtSettings::default(), &RtOutcome::default(), &None);
        assert!(!none.any_granted());
        assert_eq!(none.dds_thread_priority, "off");
    }
}
