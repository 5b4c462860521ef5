//! Loop timing statistics: fixed-size histograms of microsecond values.
//!
//! Timing values are measured by the node (it owns the clock) and recorded here into fixed-size
//! HDR histograms, so recording never allocates and percentiles stay exact to 3 significant
//! digits over hours of ticks.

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
    /// Ticks at which the ticker's grid followed the states (`controller.phase_lock`).
    pub phase_locked_ticks: u64,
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
