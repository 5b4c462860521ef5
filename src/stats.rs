//! Loop timing statistics and the controller's `summary.json` (DESIGN.md section 7).
//!
//! Timing values are measured by the node (it owns the clock) and recorded here into fixed-size
//! HDR histograms, so recording never allocates and percentiles stay exact to 3 significant
//! digits over hours of ticks.

use crate::online::{Counters, TrackingStats};
use hdrhistogram::Histogram;
use serde::Serialize;

/// Histogram of microsecond values from 0 to 60 s, 3 significant digits.
#[derive(Clone, Debug)]
pub struct MicrosHistogram(Histogram<u64>);

impl Default for MicrosHistogram {
    fn default() -> Self {
        Self(Histogram::new_with_bounds(1, 60_000_000, 3).expect("static bounds are valid"))
    }
}

impl MicrosHistogram {
    /// Record a value in seconds (negative values count as 0, huge ones saturate).
    pub fn record_s(&mut self, seconds: f64) {
        let us = (seconds * 1e6).round();
        let v = if us.is_finite() && us > 0.0 {
            us as u64
        } else {
            0
        };
        self.0.saturating_record(v);
    }
    /// Values recorded.
    pub fn len(&self) -> u64 {
        self.0.len()
    }
    /// Whether empty.
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }
    /// Quantile in microseconds (0 when empty).
    pub fn quantile_us(&self, q: f64) -> f64 {
        if self.0.is_empty() {
            0.0
        } else {
            self.0.value_at_quantile(q) as f64
        }
    }
    /// Maximum in microseconds.
    pub fn max_us(&self) -> f64 {
        if self.0.is_empty() {
            0.0
        } else {
            self.0.max() as f64
        }
    }
    /// p50/p99/max.
    pub fn summary(&self) -> Percentiles {
        Percentiles {
            p50: self.quantile_us(0.50),
            p99: self.quantile_us(0.99),
            max: self.max_us(),
        }
    }
}

/// Loop timing of a node.
#[derive(Clone, Debug, Default)]
pub struct LoopStats {
    /// |actual period - nominal period| of timer ticks.
    pub period_jitter: MicrosHistogram,
    /// Compute time of a tick (state in to command out).
    pub tick_compute: MicrosHistogram,
    /// Whole tick: command, status, diagnostics and their recording (before any fit job).
    pub tick_total: MicrosHistogram,
    /// Age of the state each tick used.
    pub state_age: MicrosHistogram,
    /// Timer deadlines skipped because the loop was late.
    pub missed_ticks: u64,
}

/// Percentiles in microseconds.
#[derive(Clone, Copy, Debug, Serialize, serde::Deserialize, PartialEq)]
pub struct Percentiles {
    /// Median.
    pub p50: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Maximum.
    pub max: f64,
}

/// p50/p99.
#[derive(Clone, Copy, Debug, Serialize, serde::Deserialize, PartialEq)]
pub struct P50P99 {
    /// Median.
    pub p50: f64,
    /// 99th percentile.
    pub p99: f64,
}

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
    /// Period jitter (us).
    pub period_jitter_us: Percentiles,
    /// Tick compute time (us).
    pub tick_compute_us: Percentiles,
    /// MSE over the whole track phase (null if it never tracked).
    pub tracking_mse: Option<f64>,
    /// MSE of the track phase after its first `settle_s`.
    pub tracking_mse_settled: Option<f64>,
    /// Age of the state used by each tick (us).
    pub state_age_us: P50P99,
    /// Seconds of exploration before the first model (null if it never ended).
    pub explore_s: Option<f64>,
    /// Identifications.
    pub identifications: Identifications,
    /// Refused input messages.
    pub rejected_messages: u64,
    /// Times the state went stale.
    pub state_timeouts: u64,
    /// Extra: trigger mode, rate, duration, NR status counts, model version.
    pub details: SummaryDetails,
}

/// Extra fields of the summary, beyond DESIGN.md section 7.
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
            period_jitter_us: loop_stats.period_jitter.summary(),
            tick_compute_us: loop_stats.tick_compute.summary(),
            tracking_mse: tracking.mse(),
            tracking_mse_settled: tracking.mse_settled(),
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
            rejected_messages: counters.rejected_messages,
            state_timeouts: counters.state_timeouts,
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
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_percentiles() {
        let mut h = MicrosHistogram::default();
        for i in 1..=1000 {
            h.record_s(i as f64 * 1e-6);
        }
        let s = h.summary();
        assert!((s.p50 - 500.0).abs() <= 1.0, "{s:?}");
        assert!((s.p99 - 990.0).abs() <= 1.0, "{s:?}");
        assert_eq!(s.max, 1000.0);
        h.record_s(f64::NAN);
        h.record_s(-1.0);
        h.record_s(1e9);
        assert_eq!(h.len(), 1003);
    }
}
