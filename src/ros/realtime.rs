//! The nodes' real-time settings, read once from the config and applied in one place.
//!
//! Both nodes take ros2_control_node's three: `controller.thread_priority`,
//! `controller.cpu_affinity` and `controller.lock_memory`. The event loop's thread gets them
//! here, the ticker's thread in [`crate::rt::Ticker::start`]; what the OS refused is logged
//! once and reported in the summary ([`RtReport`]), and the node runs on with what it got.

use crate::config::Config;
use crate::rt::{RtOutcome, RtSettings};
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

/// Apply `rt` to the calling thread (the event loop's) and the process; log what was granted
/// and what refused.
pub fn enter(name: &str, rt: &RtSettings) -> RtReport {
    let got = rt.apply();
    for (setting, why) in got.refused() {
        warn!(node = %name, setting, error = %why, "real-time setting refused; running without it");
    }
    let report = RtReport::new(rt, &got);
    if report.any_granted() {
        info!(node = %name, thread_priority = %report.thread_priority, cpu_affinity = %report.cpu_affinity, lock_memory = %report.lock_memory, "real-time settings");
    }
    report
}

/// What became of each real-time setting: `off`, what was granted, or `refused: <reason>`.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RtReport {
    /// `SCHED_FIFO` priority.
    pub thread_priority: String,
    /// CPUs.
    pub cpu_affinity: String,
    /// Locked memory.
    pub lock_memory: String,
}

impl RtReport {
    fn new(rt: &RtSettings, got: &RtOutcome) -> Self {
        let say = |r: &Option<Result<(), String>>, granted: String| match r {
            None => "off".to_string(),
            Some(Ok(())) => granted,
            Some(Err(e)) => format!("refused: {e}"),
        };
        Self {
            thread_priority: say(&got.priority, format!("SCHED_FIFO {}", rt.priority)),
            cpu_affinity: say(&got.cpus, format!("{:?}", rt.cpus)),
            lock_memory: say(&got.lock_memory, "locked".into()),
        }
    }

    fn any_granted(&self) -> bool {
        [&self.thread_priority, &self.cpu_affinity, &self.lock_memory]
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
        let r = RtReport::new(&rt, &got);
        assert_eq!(
            r.thread_priority,
            "refused: Operation not permitted (os error 1)"
        );
        assert_eq!(r.cpu_affinity, "[0, 1]");
        assert_eq!(r.lock_memory, "off");
        assert!(r.any_granted());
        assert!(!RtReport::new(&RtSettings::default(), &RtOutcome::default()).any_granted());
    }
}
