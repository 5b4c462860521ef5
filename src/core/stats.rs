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
    /// p50/p99/p99.9/max.
    pub fn summary(&self) -> Percentiles {
        Percentiles {
            p50: self.quantile_us(0.50),
            p99: self.quantile_us(0.99),
            p999: self.quantile_us(0.999),
            max: self.max_us(),
        }
    }
}

/// Count, mean, standard deviation, min and max of a stream of values, kept in constant space
/// (Welford's update, numerically stable over hours of ticks): the statistics ros2_control's
/// controller manager publishes of each loop's `execution_time` and `periodicity`.
#[derive(Clone, Copy, Debug, Default)]
pub struct RunningStats {
    count: u64,
    mean: f64,
    /// Sum of squared deviations from the mean.
    m2: f64,
    min: f64,
    max: f64,
}

impl RunningStats {
    /// Add a value (non-finite values are ignored).
    pub fn record(&mut self, x: f64) {
        if !x.is_finite() {
            return;
        }
        self.count += 1;
        if self.count == 1 {
            (self.min, self.max) = (x, x);
        } else {
            self.min = self.min.min(x);
            self.max = self.max.max(x);
        }
        let d = x - self.mean;
        self.mean += d / self.count as f64;
        self.m2 += d * (x - self.mean);
    }

    /// The statistics so far (all 0 when empty).
    pub fn summary(&self) -> Statistics {
        let sd = if self.count > 1 {
            (self.m2 / (self.count - 1) as f64).sqrt()
        } else {
            0.0
        };
        Statistics {
            average: self.mean,
            standard_deviation: sd,
            min: self.min,
            max: self.max,
            count: self.count,
        }
    }
}

/// What [`RunningStats`] reports.
#[derive(Clone, Copy, Debug, Default, Serialize, serde::Deserialize, PartialEq)]
pub struct Statistics {
    /// Mean.
    pub average: f64,
    /// Sample standard deviation.
    pub standard_deviation: f64,
    /// Smallest value.
    pub min: f64,
    /// Largest value.
    pub max: f64,
    /// Values recorded.
    pub count: u64,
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
    /// Ticks after which deadlines had been skipped (each overrun skips one or more; the
    /// count of ros2_control's "Overrun detected" warnings).
    pub overruns: u64,
    /// The whole tick's time (us; ros2_control's `execution_time`).
    pub execution_time: RunningStats,
    /// The tick rate measured from each period (Hz; ros2_control's `periodicity`).
    pub periodicity: RunningStats,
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
    /// 99.9th percentile.
    #[serde(default)]
    pub p999: f64,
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
    fn running_stats_match_the_two_pass_formulas() {
        let mut r = RunningStats::default();
        assert_eq!(r.summary(), Statistics::default());
        // seeded values around a large offset, where a naive sum of squares loses digits
        let mut rng = 0x2545_f491_4f6c_dd1du64;
        let xs: Vec<f64> = (0..10_000)
            .map(|_| {
                rng ^= rng << 13;
                rng ^= rng >> 7;
                rng ^= rng << 17;
                1e6 + (rng % 1000) as f64 * 1e-3
            })
            .collect();
        for &x in &xs {
            r.record(x);
        }
        r.record(f64::NAN);
        let n = xs.len() as f64;
        let mean = xs.iter().sum::<f64>() / n;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0);
        let s = r.summary();
        assert_eq!(s.count, 10_000);
        // relative tolerances: a sum of 1e4 values of 1e6 carries about 1e-15 of them
        assert!(
            (s.average - mean).abs() < 1e-12 * mean,
            "{} {mean}",
            s.average
        );
        let sd = var.sqrt();
        assert!(
            (s.standard_deviation - sd).abs() < 1e-9 * sd,
            "{} {sd}",
            s.standard_deviation
        );
        assert_eq!(s.min, xs.iter().cloned().fold(f64::INFINITY, f64::min));
        assert_eq!(s.max, xs.iter().cloned().fold(f64::NEG_INFINITY, f64::max));
    }

    #[test]
    fn histogram_percentiles() {
        let mut h = MicrosHistogram::default();
        for i in 1..=1000 {
            h.record_s(i as f64 * 1e-6);
        }
        let s = h.summary();
        assert!((s.p50 - 500.0).abs() <= 1.0, "{s:?}");
        assert!((s.p99 - 990.0).abs() <= 1.0, "{s:?}");
        assert!((s.p999 - 999.0).abs() <= 1.0, "{s:?}");
        assert_eq!(s.max, 1000.0);
        h.record_s(f64::NAN);
        h.record_s(-1.0);
        h.record_s(1e9);
        assert_eq!(h.len(), 1003);
    }
}
