//! Model rollback: a model that passed the learner's gates but tracks worse is replaced by the
//! last model that tracked well.
//!
//! Why a second check after the gates: the gates judge a candidate on held-out *open-loop*
//! predictions of data already recorded; what matters is the closed loop it makes. A model can
//! predict the window well and still steer badly (an input direction the window barely
//! excites, a basis term that extrapolates wildly off the data), and only the tracking error
//! shows it. So after every swap the squared tracking error of each state sample (the one the
//! summary's MSE averages) is watched for `rollback_window_s`; as soon as its mean since the
//! swap (after a tenth of the window) exceeds `rollback_factor` times the baseline (the mean
//! before, over the models that passed) plus `rollback_min_mse`, the model in use before the
//! first swap of the trial comes back.
//!
//! A worse error after a *plant change* is the plant's doing, and going back would fight the
//! adaptation: a trial during which the change monitor detected a change is dropped, and the
//! baseline starts again. Swaps come every refit period (or rebuild), often inside one
//! window: a trial then covers every swap since it began, and "good" stays the model from
//! before them all.

use crate::config::Config;

/// The rule's settings (`koopman.rollback_*`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RollbackSettings {
    /// Mean squared tracking error after a swap above this many times the baseline rolls
    /// back (0: never).
    pub factor: f64,
    /// Plus this floor (output units squared), so that noise-level errors never trigger.
    pub min_mse: f64,
    /// How long each swap is watched (s).
    pub window_s: f64,
}

/// A running trial: since when, the model to go back to, the error so far.
#[derive(Debug)]
struct Trial<M> {
    since: f64,
    good: M,
    sum: f64,
    count: u64,
    changes_at_start: u64,
}

/// What [`Rollback::on_error`] decided.
#[derive(Debug, PartialEq)]
pub enum RollbackVerdict<M> {
    /// Nothing to do.
    Keep,
    /// Put this model back: the trial's mean error, and the baseline it was judged against.
    Restore { model: M, mse: f64, baseline: f64 },
}

/// The rollback watch of one controller; `M` is the model handle (an `Arc` of the model).
#[derive(Debug)]
pub struct Rollback<M> {
    settings: RollbackSettings,
    /// Mean squared error of the models that passed (exponential, memory `window_s` of
    /// samples) and how many samples it holds (it judges once it has a window's worth).
    baseline: f64,
    baseline_n: u64,
    trial: Option<Trial<M>>,
    /// Rollbacks so far.
    pub rollbacks: u64,
}

impl RollbackSettings {
    pub fn from_config(cfg: &Config) -> Self {
        let k = &cfg.koopman;
        Self {
            factor: k.rollback_factor,
            min_mse: k.rollback_min_mse,
            window_s: k.rollback_window_s,
        }
    }
}

impl<M: Clone> Rollback<M> {
    pub fn new(settings: RollbackSettings) -> Self {
        Self {
            settings,
            baseline: 0.0,
            baseline_n: 0,
            trial: None,
            rollbacks: 0,
        }
    }

    pub fn set_settings(&mut self, settings: RollbackSettings) {
        self.settings = settings;
    }

    /// Forget everything (tracking began again, the model was reset, the plant changed).
    pub fn reset(&mut self) {
        self.baseline = 0.0;
        self.baseline_n = 0;
        self.trial = None;
    }

    /// A new model replaced `previous` at `now`. Starts a trial unless one is running (it then
    /// covers this swap too) or there is no baseline yet.
    pub fn on_swap(&mut self, now: f64, previous: &M, changes: u64) {
        if self.settings.factor <= 0.0 || self.trial.is_some() || !self.has_baseline() {
            return;
        }
        self.trial = Some(Trial {
            since: now,
            good: previous.clone(),
            sum: 0.0,
            count: 0,
            changes_at_start: changes,
        });
    }

    fn has_baseline(&self) -> bool {
        self.baseline_n as f64 >= self.samples_per_window()
    }

    fn samples_per_window(&self) -> f64 {
        // at least a handful of samples, whatever the rate
        (self.settings.window_s * 10.0).max(5.0)
    }

    /// The squared tracking error `e` of a state sampled at `now`, while tracking; `changes`
    /// is the change monitor's count of detections.
    pub fn on_error(&mut self, now: f64, e: f64, changes: u64, rate_hz: f64) -> RollbackVerdict<M> {
        if !e.is_finite() {
            return RollbackVerdict::Keep;
        }
        let Some(trial) = self.trial.as_mut() else {
            self.learn(e, rate_hz);
            return RollbackVerdict::Keep;
        };
        if changes != trial.changes_at_start {
            // the plant changed: the error is its, not the model's
            self.reset();
            return RollbackVerdict::Keep;
        }
        trial.sum += e;
        trial.count += 1;
        // judged at every sample once a tenth of the window is in (a model that throws the
        // plant off goes at once), passed only at the window's end
        let mse = trial.sum / trial.count as f64;
        let bound = self.settings.factor * self.baseline + self.settings.min_mse;
        let min_count = (self.settings.window_s * rate_hz / 10.0).max(3.0);
        let bad = mse > bound && trial.count as f64 >= min_count;
        if !bad && now - trial.since < self.settings.window_s {
            return RollbackVerdict::Keep;
        }
        let trial = self.trial.take().expect("a trial");
        if bad {
            self.rollbacks += 1;
            return RollbackVerdict::Restore {
                model: trial.good,
                mse,
                baseline: self.baseline,
            };
        }
        // it passed: its samples join the baseline
        self.learn_many(mse, trial.count, rate_hz);
        RollbackVerdict::Keep
    }

    /// One sample into the baseline.
    fn learn(&mut self, e: f64, rate_hz: f64) {
        self.learn_many(e, 1, rate_hz);
    }

    /// `count` samples of mean `e` into the baseline (an exponential mean with a memory of a
    /// window of samples; a plain mean until it has that many).
    fn learn_many(&mut self, e: f64, count: u64, rate_hz: f64) {
        let n = (self.settings.window_s * rate_hz).max(1.0);
        self.baseline_n += count;
        let w = (count as f64 / (self.baseline_n as f64).min(n)).min(1.0);
        self.baseline += w * (e - self.baseline);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: RollbackSettings = RollbackSettings {
        factor: 10.0,
        min_mse: 1e-6,
        window_s: 1.0,
    };

    /// `secs` of state samples at 100 Hz with squared error `e`: whether a rollback came.
    fn feed(r: &mut Rollback<&'static str>, t: &mut f64, e: f64, secs: f64, changes: u64) -> bool {
        for _ in 0..(secs * 100.0) as usize {
            *t += 0.01;
            if let RollbackVerdict::Restore { model, .. } = r.on_error(*t, e, changes, 100.0) {
                assert_eq!(model, "good");
                return true;
            }
        }
        false
    }

    #[test]
    fn a_swap_that_tracks_worse_is_rolled_back_and_a_plant_change_is_not() {
        let mut r = Rollback::new(S);
        let t = &mut 0.0;
        // no baseline yet: a swap is not watched
        r.on_swap(*t, &"good", 0);
        assert!(r.trial.is_none());
        assert!(!feed(&mut r, t, 1e-5, 2.0, 0));
        // a swap that keeps the error: kept
        r.on_swap(*t, &"good", 0);
        assert!(!feed(&mut r, t, 2e-5, 1.5, 0));
        // a swap that makes it 100x worse: rolled back within the window
        r.on_swap(*t, &"good", 0);
        assert!(feed(&mut r, t, 1e-3, 1.5, 0));
        assert_eq!(r.rollbacks, 1);
        // the same, but the monitor saw a plant change meanwhile: kept
        assert!(!feed(&mut r, t, 1e-5, 2.0, 0));
        r.on_swap(*t, &"good", 0);
        assert!(!feed(&mut r, t, 1e-3, 1.5, 1));
        assert_eq!(r.rollbacks, 1);
        // off
        let mut off = Rollback::new(RollbackSettings { factor: 0.0, ..S });
        assert!(!feed(&mut off, t, 1e-5, 2.0, 0));
        off.on_swap(*t, &"good", 0);
        assert!(!feed(&mut off, t, 1.0, 2.0, 0));
    }
}
