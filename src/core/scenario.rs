//! Scoring a run in which the plant changes: how well it tracked before, how soon the change
//! was detected, how soon tracking came back, and how well it tracked after.
//!
//! Why one function: the same four figures are asked of `knr demo --change`, of the DDS
//! scenario tests and of the in-process tests, and they must mean the same thing everywhere.
//! The definitions (issue 11):
//! - **before**: the MSE over the settled samples of the `before_s` seconds before the change,
//!   `[max(settled_from, change - before_s), change)`: the level the loop had reached, not
//!   its first seconds (the car's error still decays 25 s into its path);
//! - **detection**: the first detection at or after the change, in seconds after it;
//! - **recovery**: the rolling MSE (over the last `rolling_s` seconds, each window ending at a
//!   sample) stays within `recover_factor` x its level before the change from this many
//!   seconds after the change to the end of the run. Every window that ends after the change
//!   counts, so a controller that never leaves the band has recovered at 0 s, one that is
//!   still outside at the end has not recovered (`None`). The rolling MSE's *level* before the
//!   change is its largest value over the windows that lie wholly in the settled stretch
//!   before it, not *before*: the error of a tracked reference swings with its phase, and a
//!   1 s window's MSE with it (over DDS, Van der Pol's peaked at 2.2x-2.5x the settled MSE
//!   before the change in four runs, so a band of 2x the mean is left by an unchanged loop);
//! - **after**: the MSE from `after_s` seconds after the change to the end.
//!
//! **Against a reference.** "Back within 2x of the level before" assumes the changed plant can
//! be tracked as well as the old one, and that the reference is as hard to follow after the
//! change as before it. Neither holds in general: Van der Pol with mu = 3 is harder to track
//! than with mu = 1 (in process, a learner that had mu = 3 from the start settles at about 10x
//! the mu = 1 level), and the crane's reference `sin(0.1 t)` is steeper after the change than
//! in the 10 s before it (an unchanged run's MSE over the two windows differs 4.8x). A
//! [`Reference`], the same command run with the changed plant from the start (its own change a
//! no-op, so its windows are the same), gives what the new plant allows over the same stretch:
//! recovery is then judged against the larger of the two levels (before, and the reference's
//! after the change), and the settled MSE after against the larger of the two MSEs. Without a
//! reference, and whenever the reference is the easier one, these are the definitions.
//!
//! Samples are squared tracking errors (summed over the outputs) on one clock in seconds,
//! in time order.

/// One squared tracking error at time `t` (s).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ErrorSample {
    /// Time (s).
    pub t: f64,
    /// Squared error, summed over the outputs.
    pub sq: f64,
}

/// The windows of the score.
#[derive(Clone, Debug, PartialEq)]
pub struct ScoreWindows {
    /// When the plant changed (s).
    pub change_t: f64,
    /// Start of the settled samples before the change (s): tracking start plus its settling
    /// time.
    pub settled_from: f64,
    /// Length of the rolling window (s); 1 in the issue.
    pub rolling_s: f64,
    /// The band of recovery, a multiple of the level before; 2 in the issue.
    pub recover_factor: f64,
    /// The settled MSE after the change starts this long after it (s); 5 in the issue.
    pub after_s: f64,
    /// The levels before the change are measured over at most this long before it (s): 10.
    pub before_s: f64,
    /// What the changed plant allows (see the module docs); None: the definitions.
    pub reference: Option<Reference>,
}

/// The changed plant's levels over the stretch after the change, from a run that had it from
/// the start ([`Score::mse_after`] and [`Score::rolling_level_after`] of that run).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Reference {
    /// Its settled MSE from `after_s` after the change to the end.
    pub mse_after: f64,
    /// Its rolling MSE's level after the change.
    pub rolling_level_after: f64,
}

impl ScoreWindows {
    /// The windows: rolling 1 s, band 2x, settled from 5 s after the change.
    pub fn new(change_t: f64, settled_from: f64) -> Self {
        Self {
            change_t,
            settled_from,
            rolling_s: 1.0,
            recover_factor: 2.0,
            after_s: 5.0,
            before_s: 10.0,
            reference: None,
        }
    }

    /// Where the stretch before the change that gives its levels starts.
    fn before_from(&self) -> f64 {
        self.settled_from.max(self.change_t - self.before_s)
    }
}

/// The score of a run (see the module docs); `None` where there is nothing to measure.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct Score {
    /// Settled MSE over the stretch before the change (`before_s`).
    pub mse_before: Option<f64>,
    /// Seconds from the change to the first detection at or after it.
    pub detected_after_s: Option<f64>,
    /// Detections before the change (false alarms).
    pub detections_before: usize,
    /// The rolling MSE's level before the change: its largest value over the windows wholly
    /// of the stretch before the change.
    pub rolling_level_before: Option<f64>,
    /// Seconds from the change until the rolling MSE stays within the band: `recover_factor` x
    /// the larger of [`Score::rolling_level_before`] and the reference's level after.
    pub recovered_after_s: Option<f64>,
    /// The same against the level before alone (the issue's; equal without a reference).
    pub recovered_vs_before_s: Option<f64>,
    /// The rolling MSE's level after the change: its largest value over the windows wholly
    /// after it. Of a run whose change is a no-op, the level of the plant over that stretch.
    pub rolling_level_after: Option<f64>,
    /// The bound of [`Score::mse_after`]: `recover_factor` x the larger of
    /// [`Score::mse_before`] and the reference's MSE after.
    pub mse_after_bound: Option<f64>,
    /// The largest rolling MSE after the change.
    pub peak_rolling_mse: Option<f64>,
    /// MSE from `after_s` after the change to the end.
    pub mse_after: Option<f64>,
}

fn mean_sq(samples: &[ErrorSample], from: f64, to: f64) -> Option<f64> {
    let (sum, n) = samples
        .iter()
        .filter(|s| s.t >= from && s.t < to)
        .fold((0.0, 0usize), |(a, n), s| (a + s.sq, n + 1));
    (n > 0).then(|| sum / n as f64)
}

/// Score `samples` (time-ordered) against the change in `w`, with the detection times
/// `detections` (s, any order).
pub fn score(samples: &[ErrorSample], detections: &[f64], w: &ScoreWindows) -> Score {
    let mse_before = mean_sq(samples, w.before_from(), w.change_t);
    let detected_after_s = detections
        .iter()
        .filter(|&&d| d >= w.change_t)
        .map(|&d| d - w.change_t)
        .reduce(f64::min);
    let detections_before = detections
        .iter()
        .filter(|&&d| d >= w.settled_from && d < w.change_t)
        .count();
    let mse_after = mean_sq(samples, w.change_t + w.after_s, f64::INFINITY);
    let rolling = rolling_mse(samples, w.rolling_s);
    let rolling_level_before = rolling
        .clone()
        .filter(|(t, _)| *t >= w.before_from() + w.rolling_s && *t < w.change_t)
        .map(|(_, v)| v)
        .reduce(f64::max);
    let rolling_level_after = rolling
        .clone()
        .filter(|(t, _)| *t >= w.change_t + w.rolling_s)
        .map(|(_, v)| v)
        .reduce(f64::max);
    let f = w.recover_factor;
    let (recovered_vs_before_s, peak_rolling_mse) = match rolling_level_before {
        Some(level) => recovery(rolling.clone(), w.change_t, level * f),
        None => (None, None),
    };
    let (recovered_after_s, mse_after_bound) = match w.reference {
        Some(r) => (
            rolling_level_before
                .and_then(|l| recovery(rolling, w.change_t, l.max(r.rolling_level_after) * f).0),
            mse_before.map(|b| b.max(r.mse_after) * f),
        ),
        None => (recovered_vs_before_s, mse_before.map(|b| b * f)),
    };
    Score {
        mse_before,
        detected_after_s,
        detections_before,
        rolling_level_before,
        recovered_after_s,
        recovered_vs_before_s,
        rolling_level_after,
        mse_after_bound,
        peak_rolling_mse,
        mse_after,
    }
}

/// `(t, MSE of the samples in (t - rolling_s, t])` at every sample `t`.
fn rolling_mse(
    samples: &[ErrorSample],
    rolling_s: f64,
) -> impl Iterator<Item = (f64, f64)> + Clone + '_ {
    samples
        .iter()
        .enumerate()
        .scan((0usize, 0.0), move |(lo, sum), (hi, s)| {
            *sum += s.sq;
            while samples[*lo].t <= s.t - rolling_s {
                *sum -= samples[*lo].sq;
                *lo += 1;
            }
            Some((s.t, *sum / (hi + 1 - *lo) as f64))
        })
}

/// Seconds after `change_t` from which the rolling MSE stays at most `band`, and its peak
/// after the change.
fn recovery(
    rolling: impl Iterator<Item = (f64, f64)>,
    change_t: f64,
    band: f64,
) -> (Option<f64>, Option<f64>) {
    let mut peak: Option<f64> = None;
    // the end time of the last window outside the band, and whether any window ended after it
    let mut last_out: Option<f64> = None;
    let mut any_after_last_out = false;
    for (t, v) in rolling.filter(|(t, _)| *t >= change_t) {
        peak = Some(peak.map_or(v, |p: f64| p.max(v)));
        if v > band {
            last_out = Some(t);
            any_after_last_out = false;
        } else {
            any_after_last_out = true;
        }
    }
    let recovered = match last_out {
        None if peak.is_some() => Some(0.0),
        None => None,
        Some(t) if any_after_last_out => Some(t - change_t),
        Some(_) => None,
    };
    (recovered, peak)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn series(dt: f64, until: f64, sq: impl Fn(f64) -> f64) -> Vec<ErrorSample> {
        let n = (until / dt).round() as usize;
        (0..n)
            .map(|k| {
                let t = k as f64 * dt;
                ErrorSample { t, sq: sq(t) }
            })
            .collect()
    }

    #[test]
    fn a_step_of_error_that_decays_is_scored_by_the_definitions() {
        // 1e-6 before t = 10; 1e-3 in [10, 12); 1e-6 after
        let s = series(0.01, 30.0, |t| {
            if (10.0..12.0).contains(&t) {
                1e-3
            } else {
                1e-6
            }
        });
        let w = ScoreWindows::new(10.0, 2.0);
        let sc = score(&s, &[1.0, 10.3], &w);
        assert!((sc.mse_before.unwrap() - 1e-6).abs() < 1e-12);
        assert!((sc.detected_after_s.unwrap() - 0.3).abs() < 1e-9);
        assert_eq!(sc.detections_before, 0, "1.0 is before the settled window");
        // the 1 s window (t - 1, t] leaves the band at once; even one 1e-3 sample in it is
        // above 2e-6, so it re-enters once the last one (t = 11.99) has left: the last
        // window outside ends at 12.98 (12.99 on rounding)
        let r = sc.recovered_after_s.unwrap();
        assert!((r - 2.98).abs() < 0.011, "{r}");
        assert!((sc.peak_rolling_mse.unwrap() - 1e-3).abs() < 1e-9);
        assert!((sc.mse_after.unwrap() - 1e-6).abs() < 1e-12);
    }

    #[test]
    fn never_leaving_the_band_is_recovery_at_zero_and_never_coming_back_is_none() {
        let flat = series(0.01, 20.0, |_| 1e-6);
        let w = ScoreWindows::new(10.0, 2.0);
        assert_eq!(score(&flat, &[], &w).recovered_after_s, Some(0.0));
        assert_eq!(score(&flat, &[], &w).detected_after_s, None);
        let worse = series(0.01, 20.0, |t| if t >= 10.0 { 1e-4 } else { 1e-6 });
        let sc = score(&worse, &[3.0, 5.0], &w);
        assert_eq!(sc.recovered_after_s, None);
        assert_eq!(sc.detections_before, 2);
        assert!((sc.mse_after.unwrap() - 1e-4).abs() < 1e-12);
    }

    /// The error of a tracked sinusoid swings with its phase: here the squared error is
    /// `1e-6 (1 + sin(2 pi t / 6))^2`, unchanged throughout, whose 1 s windows peak far above
    /// 2x its mean. Against the rolling MSE's own level before the change that loop never
    /// leaves the band; against 2x the mean it would recover only in its last period.
    #[test]
    fn an_unchanged_loop_whose_error_swings_with_the_reference_never_leaves_the_band() {
        let swing = |t: f64| 1e-6 * (1.0 + (std::f64::consts::TAU * t / 6.0).sin()).powi(2);
        let s = series(0.01, 40.0, swing);
        let w = ScoreWindows::new(20.0, 2.0);
        let sc = score(&s, &[], &w);
        let (mean, level) = (sc.mse_before.unwrap(), sc.rolling_level_before.unwrap());
        assert!(
            level > 2.0 * mean,
            "the test's premise: level {level} mean {mean}"
        );
        assert_eq!(sc.recovered_after_s, Some(0.0), "{sc:?}");
        // against 2x the mean it leaves the band once a period (6 s), to the last one
        let (mean_band, _) = recovery(rolling_mse(&s, 1.0), 20.0, 2.0 * mean);
        assert!(mean_band.is_none_or(|r| r > 20.0 - 6.0), "{mean_band:?}");
    }

    /// A loop whose error was large in its first seconds (the car's path) and then settled:
    /// the levels before a change come from the `before_s` before it, so a change that makes
    /// the settled loop 10x worse is not hidden behind the start's transient.
    #[test]
    fn the_first_seconds_of_tracking_do_not_set_the_level_before() {
        let s = series(0.01, 50.0, |t| match t {
            t if t < 10.0 => 1e-4,
            t if t < 30.0 => 1e-6,
            _ => 1e-5,
        });
        let w = ScoreWindows::new(30.0, 2.0);
        let sc = score(&s, &[], &w);
        assert!((sc.mse_before.unwrap() - 1e-6).abs() < 1e-12, "{sc:?}");
        assert!(
            (sc.rolling_level_before.unwrap() - 1e-6).abs() < 1e-12,
            "{sc:?}"
        );
        assert_eq!(sc.recovered_after_s, None, "{sc:?}");
        // measured from the settled start, the transient would hide the change
        let from_start = ScoreWindows {
            before_s: f64::INFINITY,
            ..w
        };
        assert_eq!(score(&s, &[], &from_start).recovered_after_s, Some(0.0));
    }

    /// A change to a plant that is harder to track (10x the error, for good): against the
    /// level before it never recovers; against a reference run of the new plant that settles
    /// at that level, it recovered once its transient was over, and its MSE after is within
    /// the bound. A reference that is easier than the level before changes nothing.
    #[test]
    fn a_reference_run_of_the_changed_plant_sets_what_recovery_means() {
        let harder = series(0.01, 30.0, |t| match t {
            t if t < 10.0 => 1e-6,
            t if t < 11.0 => 1e-3,
            _ => 1e-5,
        });
        let plain = ScoreWindows::new(10.0, 2.0);
        let sc = score(&harder, &[], &plain);
        assert_eq!(sc.recovered_after_s, None);
        assert!(sc.mse_after.unwrap() > sc.mse_after_bound.unwrap());
        // the reference: the new plant from the start, its (no-op) change at the same time
        let reference = score(&series(0.01, 30.0, |_| 1e-5), &[], &plain);
        let level = reference.rolling_level_after.unwrap();
        assert!((level - 1e-5).abs() < 1e-12, "{reference:?}");
        let r = Reference {
            mse_after: reference.mse_after.unwrap(),
            rolling_level_after: level,
        };
        let against = ScoreWindows {
            reference: Some(r),
            ..plain.clone()
        };
        let sc = score(&harder, &[], &against);
        assert_eq!(sc.recovered_vs_before_s, None, "{sc:?}");
        let back = sc.recovered_after_s.unwrap();
        assert!((back - 1.98).abs() < 0.011, "{sc:?}");
        assert!(
            sc.mse_after.unwrap() <= sc.mse_after_bound.unwrap(),
            "{sc:?}"
        );
        // an easier reference: the definitions
        let easy = ScoreWindows {
            reference: Some(Reference {
                mse_after: 1e-9,
                rolling_level_after: 1e-9,
            }),
            ..plain.clone()
        };
        let flat = series(0.01, 30.0, |t| {
            if (10.0..11.0).contains(&t) {
                1e-3
            } else {
                1e-6
            }
        });
        assert_eq!(score(&flat, &[], &easy), score(&flat, &[], &plain));
    }

    #[test]
    fn nothing_before_the_change_gives_no_level_and_no_recovery() {
        let s = series(0.01, 20.0, |_| 1e-6);
        let sc = score(&s, &[], &ScoreWindows::new(1.0, 2.0));
        assert_eq!(sc.mse_before, None);
        assert_eq!(sc.recovered_after_s, None);
        assert!(sc.mse_after.is_some());
    }
}
