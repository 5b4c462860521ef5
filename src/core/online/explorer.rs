//! Exploration: the excitation that gathers the first model's data.
//!
//! - `free`: random input steps inside the explore box, each held for a random time, so that
//!   the plant's state is driven across its range (white noise per tick would be filtered away
//!   by a slow plant).
//! - `trials`: the paper's protocol online. For each of `trials` trials, ask the plant (through
//!   its `~/reset_state`) to jump to a random state of the trial box, then apply a fresh random
//!   input each tick for `trial_s`; after the last trial, one more reset, to
//!   `plant.initial_state`, where the closed loop then starts (as offline).
//!
//! The explorer decides the command and tells the [`DataPairing`] when samples count; it owns
//! the excitation's random stream, so the same seed gives the same excitation.

use super::pairing::DataPairing;
use crate::config::{Config, ExploreMode};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// How long to wait for a reset reply before asking again (s).
const RESET_TIMEOUT_S: f64 = 2.0;

#[derive(Clone, Copy, Debug, PartialEq)]
enum TrialStage {
    /// Ask for a reset to a new state.
    NeedReset,
    /// Request out since this time.
    AwaitReply(f64),
    /// Reset confirmed; the next state starts the trial.
    AwaitState,
    /// Running until this time.
    Running(f64),
    /// All trials done.
    Done,
}

#[derive(Clone, Copy, Debug)]
enum Mode {
    Free { until: f64, hold_until: f64 },
    Trials { trial: usize, stage: TrialStage },
}

/// What the explorer sees of the latest state.
#[derive(Clone, Copy, Debug)]
pub(super) struct Seen<'a> {
    /// The state.
    pub x: &'a [f64],
    /// Its sample time.
    pub t: f64,
    /// Whether it arrived after the last reset reply.
    pub after_reset: bool,
}

/// The exploration protocol (see the module docs).
pub(super) struct Explorer {
    mode: Mode,
    rng: ChaCha8Rng,
    reset_request: Option<Vec<f64>>,
    /// Reset requests sent.
    pub resets: u64,
}

impl Explorer {
    pub(super) fn new(cfg: &Config) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.koopman.seed);
        rng.set_stream(0x6b6e72);
        Self {
            mode: Self::initial_mode(cfg, f64::NAN),
            rng,
            reset_request: None,
            resets: 0,
        }
    }

    /// Free mode explores until `until` (NaN: from the first state on).
    fn initial_mode(cfg: &Config, until: f64) -> Mode {
        match cfg.koopman.explore_mode {
            ExploreMode::Free => Mode::Free {
                until,
                hold_until: f64::NEG_INFINITY,
            },
            ExploreMode::Trials => Mode::Trials {
                trial: 0,
                stage: TrialStage::NeedReset,
            },
        }
    }

    /// Explore again from the start at `now` (`~/reset_model`).
    pub(super) fn restart(&mut self, cfg: &Config, now: f64) {
        self.mode = Self::initial_mode(cfg, now + cfg.koopman.explore_s);
    }

    /// A fresh state after a safe phase, at `now`: free mode (re)starts storing samples (and
    /// its clock, the first time); an interrupted trial restarts with a new reset.
    pub(super) fn resume(&mut self, cfg: &Config, now: f64, pairing: &mut DataPairing) {
        match &mut self.mode {
            Mode::Free { until, .. } => {
                if until.is_nan() {
                    *until = now + cfg.koopman.explore_s;
                }
                pairing.start();
            }
            Mode::Trials { stage, .. } => {
                if matches!(stage, TrialStage::Running(_) | TrialStage::AwaitState) {
                    *stage = TrialStage::NeedReset;
                }
            }
        }
    }

    /// One explore tick at `now`: writes the command into `u` (which holds the last one) and
    /// returns the status message and whether exploration is over.
    pub(super) fn tick(
        &mut self,
        cfg: &Config,
        now: f64,
        seen: Seen,
        pairing: &mut DataPairing,
        safe_u: &[f64],
        u: &mut [f64],
    ) -> (&'static str, bool) {
        match self.mode {
            Mode::Free { until, hold_until } => {
                if now >= hold_until {
                    self.random_input(cfg, u);
                    let k = &cfg.koopman;
                    let hold = uniform(&mut self.rng, k.explore_hold_min_s, k.explore_hold_max_s);
                    self.mode = Mode::Free {
                        until,
                        hold_until: now + hold,
                    };
                }
                ("exploring: random input steps", now >= until)
            }
            Mode::Trials { trial, stage } => {
                let (trial, stage, message) =
                    self.trial_tick(cfg, now, seen, (trial, stage), pairing, safe_u, u);
                self.mode = Mode::Trials { trial, stage };
                (message, stage == TrialStage::Done)
            }
        }
    }

    /// The trials protocol's step from `(trial, stage)`: the next trial and stage, and the
    /// status message. Resets, waits and the end hold the safe command.
    #[allow(clippy::too_many_arguments)]
    fn trial_tick(
        &mut self,
        cfg: &Config,
        now: f64,
        seen: Seen,
        (trial, stage): (usize, TrialStage),
        pairing: &mut DataPairing,
        safe_u: &[f64],
        u: &mut [f64],
    ) -> (usize, TrialStage, &'static str) {
        let k = &cfg.koopman;
        u.copy_from_slice(safe_u);
        match stage {
            TrialStage::NeedReset => {
                let x0: Vec<f64> = if trial >= k.trials {
                    cfg.plant.initial_state.clone()
                } else {
                    (0..k.trial_x_min.len())
                        .map(|i| uniform(&mut self.rng, k.trial_x_min[i], k.trial_x_max[i]))
                        .collect()
                };
                self.reset_request = Some(x0);
                self.resets += 1;
                pairing.pause();
                let msg = "exploring: resetting the plant for a trial";
                (trial, TrialStage::AwaitReply(now), msg)
            }
            TrialStage::AwaitReply(since) => {
                let next = if now - since > RESET_TIMEOUT_S {
                    TrialStage::NeedReset
                } else {
                    stage
                };
                (
                    trial,
                    next,
                    "exploring: waiting for the plant's reset_state",
                )
            }
            TrialStage::AwaitState => {
                // the first state after the reply is the trial's initial state
                let next = if seen.after_reset && trial >= k.trials {
                    TrialStage::Done
                } else if seen.after_reset {
                    pairing.start();
                    // this state starts the segment
                    pairing.on_state(seen.t, seen.x, k.window_s, true);
                    self.random_input(cfg, u);
                    TrialStage::Running(now + k.trial_s)
                } else {
                    stage
                };
                (trial, next, "exploring: trial starting")
            }
            TrialStage::Running(until) if now >= until => {
                // close the segment with the last state
                pairing.stop();
                (trial + 1, TrialStage::NeedReset, "exploring: trial running")
            }
            TrialStage::Running(_) => {
                self.random_input(cfg, u);
                (trial, stage, "exploring: trial running")
            }
            TrialStage::Done => (
                trial,
                stage,
                "exploring: trials done, waiting for the first model",
            ),
        }
    }

    fn random_input(&mut self, cfg: &Config, u: &mut [f64]) {
        let k = &cfg.koopman;
        for (j, v) in u.iter_mut().enumerate() {
            *v = uniform(&mut self.rng, k.explore_u_min[j], k.explore_u_max[j]);
        }
    }

    /// The reset request for the plant, once.
    pub(super) fn take_reset_request(&mut self) -> Option<Vec<f64>> {
        self.reset_request.take()
    }

    /// The plant answered the reset request: with `ok` the next state starts the trial,
    /// otherwise ask again.
    pub(super) fn reset_done(&mut self, ok: bool) {
        if let Mode::Trials { stage, .. } = &mut self.mode {
            if matches!(stage, TrialStage::AwaitReply(_)) {
                *stage = if ok {
                    TrialStage::AwaitState
                } else {
                    TrialStage::NeedReset
                };
            }
        }
    }

    /// The trial in progress (trials mode): its index.
    pub(super) fn trial(&self) -> Option<usize> {
        match self.mode {
            Mode::Trials { trial, .. } => Some(trial),
            Mode::Free { .. } => None,
        }
    }
}

/// Uniform on `[lo, hi)`, `lo` when the range is empty.
fn uniform(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    if hi > lo {
        rng.random_range(lo..hi)
    } else {
        lo
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(name: &str) -> Config {
        let path = format!("{}/config/{name}.yaml", env!("CARGO_MANIFEST_DIR"));
        Config::load(std::path::Path::new(&path)).unwrap()
    }

    fn pairing(cfg: &Config) -> DataPairing {
        let (n, m) = (cfg.plant.n(), cfg.plant.m());
        DataPairing::new(n, m, cfg.controller.dt(), 4096, &vec![0.0; m])
    }

    #[test]
    fn free_steps_stay_in_the_box_hold_and_end_after_explore_s() {
        let cfg = config("van_der_pol"); // explore 20 s, u in [-5, 5], holds 0.1-0.5 s
        let k = &cfg.koopman;
        let mut ex = Explorer::new(&cfg);
        let mut p = pairing(&cfg);
        ex.resume(&cfg, 1.0, &mut p);
        assert!(p.is_recording());
        let (x, safe) = ([0.0, 0.0], [0.0]);
        let seen = Seen {
            x: &x,
            t: 1.0,
            after_reset: false,
        };
        let mut u = [0.0];
        let (mut changes, mut last, mut since) = (0, f64::NAN, 1.0);
        let mut done_at = None;
        for i in 0..2500 {
            let now = 1.0 + i as f64 * 0.01;
            let (msg, done) = ex.tick(&cfg, now, seen, &mut p, &safe, &mut u);
            assert_eq!(msg, "exploring: random input steps");
            assert!(
                u[0] >= k.explore_u_min[0] && u[0] < k.explore_u_max[0],
                "{u:?}"
            );
            if u[0] != last {
                if changes > 1 {
                    // each step is held for the hold time, to the tick
                    let held = now - since;
                    assert!(held >= k.explore_hold_min_s - 1e-9, "held {held}");
                    assert!(held <= k.explore_hold_max_s + 0.01 + 1e-9, "held {held}");
                }
                changes += 1;
                since = now;
                last = u[0];
            }
            if done && done_at.is_none() {
                done_at = Some(now);
            }
        }
        // explore_s from the first fresh state, to the tick
        let end = done_at.expect("exploration ends");
        assert!((end - (1.0 + k.explore_s)).abs() < 0.011, "{end}");
        assert!(changes > 40, "{changes} steps in 25 s");
    }

    #[test]
    fn trials_reset_run_and_end_with_the_initial_state() {
        let cfg = config("overhead_crane"); // 10 trials of 2 s from the trial box
        let k = &cfg.koopman;
        let mut ex = Explorer::new(&cfg);
        let mut p = pairing(&cfg);
        let (x, safe) = ([0.0; 4], [0.0]);
        let mut u = [0.0];
        let mut now = 0.0;
        let mut requests = Vec::new();
        let tick = |ex: &mut Explorer, p: &mut DataPairing, u: &mut [f64], now, after_reset| {
            let seen = Seen {
                x: &x,
                t: now,
                after_reset,
            };
            ex.tick(&cfg, now, seen, p, &safe, u)
        };
        loop {
            let (msg, done) = tick(&mut ex, &mut p, &mut u, now, false);
            assert_eq!(msg, "exploring: resetting the plant for a trial");
            assert!(!p.is_recording(), "resets are not data");
            let x0 = ex.take_reset_request().expect("a reset request");
            requests.push(x0);
            assert!(!done);
            // an unanswered request is asked again after the timeout
            now += RESET_TIMEOUT_S + 0.01;
            let (msg, _) = tick(&mut ex, &mut p, &mut u, now, false);
            assert_eq!(msg, "exploring: waiting for the plant's reset_state");
            let (_, _) = tick(&mut ex, &mut p, &mut u, now, false);
            assert!(ex.take_reset_request().is_some(), "asked again");
            ex.reset_done(true);
            // a state from before the reply does not start the trial
            let (msg, _) = tick(&mut ex, &mut p, &mut u, now, false);
            assert_eq!(msg, "exploring: trial starting");
            assert_eq!(u, safe);
            let (msg, done) = tick(&mut ex, &mut p, &mut u, now, true);
            if done {
                assert_eq!(msg, "exploring: trial starting");
                break;
            }
            assert!(p.is_recording());
            let start = now;
            while now < start + k.trial_s {
                now += 0.01;
                let (msg, _) = tick(&mut ex, &mut p, &mut u, now, true);
                assert_eq!(msg, "exploring: trial running");
            }
            assert!(ex.trial().unwrap() <= k.trials);
        }
        // trials + 1 resets, each asked twice here; the last one to the initial state
        assert_eq!(ex.resets, 2 * (k.trials as u64 + 1));
        assert_eq!(requests.len(), k.trials + 1);
        for r in &requests[..k.trials] {
            for i in 0..4 {
                assert!(
                    r[i] >= k.trial_x_min[i] && r[i] <= k.trial_x_max[i],
                    "{r:?}"
                );
            }
        }
        assert_eq!(requests[k.trials], cfg.plant.initial_state);
        assert_eq!(ex.trial(), Some(k.trials));
    }
}
