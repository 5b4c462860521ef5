//! The controller's `summary.json`: what a run did, assembled at its end from the loop's timing
//! ([`crate::stats::LoopStats`]), the online controller's counters and the recorder's statistics.
//! It lives with the node, not in the core, because it joins all three (README "summary.json").

use crate::online::{Counters, TrackingStats};
use crate::stats::{LoopStats, Percentiles, Statistics, P50P99};
use serde::Serialize;

/// Model identification counts.
#[derive(Clone, Copy, Debug, Serialize, serde::Deserialize, PartialEq)]
pub struct Identifications {
    /// Fits run.
    pub attempted: u64,
    /// Fits swapped in.
    pub accepted: u64,
    /// Fits refused by the health gates.
    pub rejected: u64,
}

/// The controller's `summary.json`.
#[derive(Clone, Debug, Serialize, serde::Deserialize, PartialEq)]
pub struct Summary {
    /// Ticks computed.
    pub ticks: u64,
    /// Timer deadlines skipped.
    pub missed_ticks: u64,
    /// Ticks at which the tick grid was locked to the states (`controller.phase_lock`).
    #[serde(default)]
    pub phase_locked_ticks: u64,
    /// Ticks after which deadlines had been skipped (ros2_control's overruns).
    #[serde(default)]
    pub overruns: u64,
    /// Period jitter (us).
    pub period_jitter_us: Percentiles,
    /// The whole tick's time (us), as ros2_control's `execution_time` statistics.
    #[serde(default)]
    pub execution_time_us: Statistics,
    /// The measured tick rate (Hz), as ros2_control's `periodicity` statistics.
    #[serde(default)]
    pub periodicity_hz: Statistics,
    /// Tick compute time (us).
    pub tick_compute_us: Percentiles,
    /// MSE over the whole track phase (null if it never tracked).
    pub tracking_mse: Option<f64>,
    /// MSE of the track phase after its first `settle_s`.
    pub tracking_mse_settled: Option<f64>,
    /// The same of the plant's noise-free `true_state` (null without one).
    #[serde(default)]
    pub true_tracking_mse: Option<f64>,
    /// The same after `settle_s` (null without a `true_state`).
    #[serde(default)]
    pub true_tracking_mse_settled: Option<f64>,
    /// Age of the state used by each tick (us).
    pub state_age_us: P50P99,
    /// Seconds of exploration before the first model (null if it never ended).
    pub explore_s: Option<f64>,
    /// Identifications.
    pub identifications: Identifications,
    /// Refused input messages.
    pub rejected_messages: u64,
    /// The same by cause.
    #[serde(default)]
    pub rejected: crate::online::inputs::Rejections,
    /// Accepted inputs worth counting (stamps, rates, references outside the data).
    #[serde(default)]
    pub inputs: crate::online::inputs::InputNotes,
    /// Times the state went stale.
    pub state_timeouts: u64,
    /// Plant changes the change monitor detected.
    #[serde(default)]
    pub changes_detected: u64,
    /// Their sample times on the controller's clock (s; the first 64).
    #[serde(default)]
    pub change_times_s: Vec<f64>,
    /// Models put back because the one swapped in after them tracked worse.
    #[serde(default)]
    pub rollbacks: u64,
    /// Extra: trigger mode, rate, duration, NR status counts, model version.
    pub details: SummaryDetails,
}

/// Extra fields of the summary, beyond the fields the design document names.
#[derive(Clone, Debug, Serialize, serde::Deserialize, PartialEq)]
pub struct SummaryDetails {
    /// `timer` or `state`.
    pub trigger: String,
    /// Tick rate (Hz).
    pub rate_hz: f64,
    /// Wall time the node ran (s).
    pub run_s: f64,
    /// Seconds tracked.
    pub track_s: f64,
    /// Ticks per NR status: converged, saturated, singular_jacobian, non_finite.
    pub step_status: [u64; 4],
    /// Version of the model in use at exit.
    pub model_version: u32,
    /// Reset requests sent (trials mode).
    pub resets: u64,
    /// Samples used for the settled MSE.
    pub settled_samples: u64,
    /// Whole tick time (us): command, status, diagnostics and their recording.
    #[serde(default)]
    pub tick_total_us: Option<Percentiles>,
    /// Messages published per topic (successful `publish` calls).
    #[serde(default)]
    pub published: Published,
    /// The recording (`--record`), when there was one.
    #[serde(default)]
    pub recording: Option<crate::record::RecordStats>,
    /// What became of the real-time settings (`controller.thread_priority`, ...).
    #[serde(default)]
    pub realtime: Option<crate::ros::realtime::RtReport>,
}

/// Messages a controller published, per topic.
#[derive(Clone, Debug, Default, Serialize, serde::Deserialize, PartialEq)]
pub struct Published {
    /// `command`.
    pub command: u64,
    /// `status`.
    pub status: u64,
    /// `model`.
    pub model: u64,
    /// `/diagnostics`.
    pub diagnostics: u64,
}

impl Summary {
    /// Assemble from the node's timing and the controller's counters.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        loop_stats: &LoopStats,
        counters: &Counters,
        tracking: &TrackingStats,
        explore_s: Option<f64>,
        trigger: &str,
        rate_hz: f64,
        run_s: f64,
        track_s: f64,
        model_version: u32,
    ) -> Self {
        Summary {
            ticks: counters.ticks,
            missed_ticks: loop_stats.missed_ticks,
            phase_locked_ticks: loop_stats.phase_locked_ticks,
            overruns: loop_stats.overruns,
            period_jitter_us: loop_stats.period_jitter.summary(),
            execution_time_us: loop_stats.execution_time.summary(),
            periodicity_hz: loop_stats.periodicity.summary(),
            tick_compute_us: loop_stats.tick_compute.summary(),
            tracking_mse: tracking.mse(),
            tracking_mse_settled: tracking.mse_settled(),
            true_tracking_mse: None,
            true_tracking_mse_settled: None,
            state_age_us: P50P99 {
                p50: loop_stats.state_age.quantile_us(0.5),
                p99: loop_stats.state_age.quantile_us(0.99),
            },
            explore_s,
            identifications: Identifications {
                attempted: counters.fits_attempted,
                accepted: counters.fits_accepted,
                rejected: counters.fits_rejected,
            },
            rejected_messages: counters.rejected_messages(),
            rejected: counters.rejected.clone(),
            inputs: counters.inputs.clone(),
            state_timeouts: counters.state_timeouts,
            changes_detected: counters.changes_detected,
            change_times_s: Vec::new(),
            rollbacks: counters.rollbacks,
            details: SummaryDetails {
                trigger: trigger.to_string(),
                rate_hz,
                run_s,
                track_s,
                step_status: counters.step_status,
                model_version,
                resets: counters.resets,
                settled_samples: tracking.count_settled,
                tick_total_us: Some(loop_stats.tick_total.summary()),
                published: Published::default(),
                recording: None,
                realtime: None,
            },
        }
    }
}

/// The `summary.json` of several controllers in one process (`knr controller --instances`):
/// each one's summary and what a fleet's operator asks first, in [`FleetTotals`].
#[derive(Clone, Debug, Serialize, serde::Deserialize, PartialEq)]
pub struct FleetSummary {
    /// The totals over the instances.
    pub fleet: FleetTotals,
    /// Each instance, in the order given.
    pub instances: Vec<InstanceSummary>,
}

/// One instance of a [`FleetSummary`].
#[derive(Clone, Debug, Serialize, serde::Deserialize, PartialEq)]
pub struct InstanceSummary {
    /// Its namespace.
    pub namespace: String,
    /// Its summary.
    pub summary: Summary,
}

/// Totals and worst cases over a fleet's instances.
#[derive(Clone, Debug, Default, Serialize, serde::Deserialize, PartialEq)]
pub struct FleetTotals {
    /// Instances run.
    pub instances: usize,
    /// Instances that reached the track phase and have a settled MSE.
    pub tracking: usize,
    /// Missed ticks, summed.
    pub missed_ticks: u64,
    /// The largest instance's missed ticks.
    pub missed_ticks_max: u64,
    /// The largest p99 period jitter of an instance (us).
    pub period_jitter_p99_max_us: f64,
    /// The largest p99 tick compute time of an instance (us).
    pub tick_compute_p99_max_us: f64,
    /// Median over the tracking instances of their settled MSE (null if none tracked).
    pub tracking_mse_settled_median: Option<f64>,
    /// The largest settled MSE of a tracking instance.
    pub tracking_mse_settled_max: Option<f64>,
    /// Refused input messages, summed.
    pub rejected_messages: u64,
    /// Times a state went stale, summed.
    pub state_timeouts: u64,
}

impl FleetSummary {
    /// The summary of `runs` (namespace, summary).
    pub fn new(runs: Vec<(String, Summary)>) -> Self {
        let mut t = FleetTotals {
            instances: runs.len(),
            ..Default::default()
        };
        let mut settled: Vec<f64> = Vec::new();
        for (_, s) in &runs {
            t.missed_ticks += s.missed_ticks;
            t.missed_ticks_max = t.missed_ticks_max.max(s.missed_ticks);
            t.period_jitter_p99_max_us = t.period_jitter_p99_max_us.max(s.period_jitter_us.p99);
            t.tick_compute_p99_max_us = t.tick_compute_p99_max_us.max(s.tick_compute_us.p99);
            t.rejected_messages += s.rejected_messages;
            t.state_timeouts += s.state_timeouts;
            settled.extend(s.tracking_mse_settled.filter(|m| m.is_finite()));
        }
        settled.sort_by(f64::total_cmp);
        t.tracking = settled.len();
        t.tracking_mse_settled_median = median(&settled);
        t.tracking_mse_settled_max = settled.last().copied();
        let instances = runs
            .into_iter()
            .map(|(namespace, summary)| InstanceSummary { namespace, summary })
            .collect();
        Self {
            fleet: t,
            instances,
        }
    }
}

/// The median of sorted `v`.
fn median(v: &[f64]) -> Option<f64> {
    let n = v.len();
    match n {
        0 => None,
        _ if n % 2 == 1 => Some(v[n / 2]),
        _ => Some(0.5 * (v[n / 2 - 1] + v[n / 2])),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn summary(missed: u64, jitter_p99: f64, settled: Option<f64>) -> Summary {
        let loop_stats = LoopStats {
            missed_ticks: missed,
            ..Default::default()
        };
        let mut s = Summary::new(
            &loop_stats,
            &Counters::default(),
            &TrackingStats::default(),
            None,
            "timer",
            100.0,
            1.0,
            0.0,
            0,
        );
        s.period_jitter_us.p99 = jitter_p99;
        s.tracking_mse_settled = settled;
        s
    }

    #[test]
    fn fleet_totals_sum_counts_and_take_worst_cases() {
        let f = FleetSummary::new(vec![
            ("/a".into(), summary(2, 300.0, Some(3e-7))),
            ("/b".into(), summary(5, 900.0, None)),
            ("/c".into(), summary(0, 100.0, Some(1e-7))),
            ("/d".into(), summary(1, 200.0, Some(2e-6))),
        ]);
        let t = &f.fleet;
        assert_eq!((t.instances, t.tracking), (4, 3));
        assert_eq!((t.missed_ticks, t.missed_ticks_max), (8, 5));
        assert_eq!(t.period_jitter_p99_max_us, 900.0);
        assert_eq!(t.tracking_mse_settled_median, Some(3e-7));
        assert_eq!(t.tracking_mse_settled_max, Some(2e-6));
        assert_eq!(f.instances[1].namespace, "/b");
        assert_eq!(median(&[1.0, 3.0]), Some(2.0));
        assert_eq!(median(&[]), None);
    }
}
