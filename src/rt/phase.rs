//! Phase lock: keep the fixed-rate ticker's deadlines just after the states arrive.
//!
//! Why: with the timer trigger the controller ticks on its own grid and the plant samples on
//! another; the phase between the two is whatever it was at start, so a tick uses a state up to
//! one period old (0.7 to 10 ms at 100 Hz in three runs). Ticking on each state (the state
//! trigger) gives a fresh state but no fixed rate. This lock keeps the rate and moves the grid:
//! it estimates where, within a period, the plant samples (from the states' sample times, the
//! writer's source timestamps) and how long a state takes to arrive, and nudges each deadline
//! towards `sample phase + latency + guard`, a bounded step per tick so the rate stays what it
//! is. When states stop, or their phase wanders too much to lock onto (a plant at another rate,
//! a jittery link), it lets go and the ticker runs free on its grid.
//!
//! Pure: times are nanoseconds on one monotonic clock, passed in by the ticker thread, which is
//! the only owner of the grid. No allocation.

/// Settings of the lock, with their defaults ([`PhaseLockSettings::default`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PhaseLockSettings {
    /// Fraction of the phase error corrected per observed state (0-1]. Default 0.2: a step
    /// settles in about ten periods and a single late state moves the grid little.
    pub gain: f64,
    /// Largest shift of one deadline, as a fraction of the period. Default 0.05: the period
    /// between two ticks stays within 5% of the nominal one while locking.
    pub max_step: f64,
    /// Time after the expected arrival of a state at which to tick (s), at least; the lock
    /// adds three times the observed spread of the latency. Default 100 us.
    pub guard_s: f64,
    /// Largest spread of the sample phase (mean absolute change between successive states, as
    /// a fraction of the period) that is still locked onto. Default 0.1.
    pub max_jitter: f64,
    /// States needed before locking. Default 8.
    pub min_states: u32,
    /// Periods without a state after which the lock lets go. Default 5.
    pub silence_periods: u32,
}

impl Default for PhaseLockSettings {
    fn default() -> Self {
        Self {
            gain: 0.2,
            max_step: 0.05,
            guard_s: 100e-6,
            max_jitter: 0.1,
            min_states: 8,
            silence_periods: 5,
        }
    }
}

/// Whether the grid follows the states.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LockState {
    /// Running on its own grid: too few states yet, states stopped, or too much jitter.
    Free,
    /// Following the states.
    Locked,
}

/// One observed state: when it was sampled and when it arrived (ns, monotonic).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Arrival {
    /// Sample time (the writer's source timestamp, on this clock); the arrival when unknown.
    pub sampled_ns: i64,
    /// When the node received it.
    pub arrived_ns: i64,
}

/// The lock's estimate of the states' timing.
#[derive(Clone, Copy, Debug)]
struct Estimate {
    /// Phase of the samples within a period (ns, in [0, period)), filtered.
    phase_ns: f64,
    /// Mean absolute change of the raw phase between successive states (ns), filtered.
    jitter_ns: f64,
    /// Time between successive samples (ns), filtered: the plant's period.
    interval_ns: f64,
    /// Arrival minus sample (ns), filtered mean and mean absolute deviation.
    latency_ns: f64,
    latency_dev_ns: f64,
    /// Raw phase and sample time of the last state.
    last_phase_ns: f64,
    last_sampled_ns: i64,
}

/// The phase lock of one ticker ([module docs](self)).
#[derive(Clone, Debug)]
pub struct PhaseLock {
    period_ns: i64,
    settings: PhaseLockSettings,
    estimate: Option<Estimate>,
    states: u32,
    last_arrival_ns: Option<i64>,
    state: LockState,
}

/// Weight of a new observation in the filtered estimates.
const SMOOTHING: f64 = 0.1;

impl PhaseLock {
    /// A lock for a ticker of `period_ns` (> 0).
    pub fn new(period_ns: i64, settings: PhaseLockSettings) -> Self {
        Self {
            period_ns: period_ns.max(1),
            settings,
            estimate: None,
            states: 0,
            last_arrival_ns: None,
            state: LockState::Free,
        }
    }

    /// Whether the grid follows the states.
    pub fn state(&self) -> LockState {
        self.state
    }

    /// A state arrived.
    pub fn observe(&mut self, a: Arrival) {
        let p = self.period_ns as f64;
        let phase = a.sampled_ns.rem_euclid(self.period_ns) as f64;
        let latency = (a.arrived_ns - a.sampled_ns).max(0) as f64;
        self.estimate = Some(match self.estimate {
            None => Estimate {
                phase_ns: phase,
                jitter_ns: 0.0,
                interval_ns: p,
                latency_ns: latency,
                latency_dev_ns: 0.0,
                last_phase_ns: phase,
                last_sampled_ns: a.sampled_ns,
            },
            Some(e) => {
                let step = wrap(phase - e.last_phase_ns, p).abs();
                let phase_ns = (e.phase_ns + SMOOTHING * wrap(phase - e.phase_ns, p)).rem_euclid(p);
                let dev = (latency - e.latency_ns).abs();
                let interval = (a.sampled_ns - e.last_sampled_ns) as f64;
                Estimate {
                    phase_ns,
                    jitter_ns: e.jitter_ns + SMOOTHING * (step - e.jitter_ns),
                    interval_ns: e.interval_ns + SMOOTHING * (interval - e.interval_ns),
                    latency_ns: e.latency_ns + SMOOTHING * (latency - e.latency_ns),
                    latency_dev_ns: e.latency_dev_ns + SMOOTHING * (dev - e.latency_dev_ns),
                    last_phase_ns: phase,
                    last_sampled_ns: a.sampled_ns,
                }
            }
        });
        self.states = self.states.saturating_add(1);
        self.last_arrival_ns = Some(a.arrived_ns);
    }

    /// The shift (ns, signed) to add to the deadline `next_ns` about to be slept to, at `now_ns`:
    /// zero when running free. Also decides between locked and free.
    pub fn shift(&mut self, next_ns: i64, now_ns: i64) -> i64 {
        self.state = self.judge(now_ns);
        let (LockState::Locked, Some(e)) = (self.state, self.estimate) else {
            return 0;
        };
        let p = self.period_ns as f64;
        let guard = (self.settings.guard_s * 1e9).max(3.0 * e.latency_dev_ns);
        let target = e.phase_ns + e.latency_ns + guard;
        let error = wrap(target - next_ns.rem_euclid(self.period_ns) as f64, p);
        let limit = self.settings.max_step * p;
        let mut step = (self.settings.gain * error).clamp(-limit, limit);
        // never onto a deadline already past
        if (next_ns as f64 + step) < now_ns as f64 {
            step = step.max(0.0);
        }
        step.round() as i64
    }

    /// Locked when enough states came recently, at this ticker's rate, with a steady phase;
    /// free otherwise (a plant at another rate has no phase to lock onto).
    fn judge(&self, now_ns: i64) -> LockState {
        let silence = self
            .period_ns
            .saturating_mul(self.settings.silence_periods as i64);
        let recent = self.last_arrival_ns.is_some_and(|t| now_ns - t <= silence);
        let steady = self.estimate.is_some_and(|e| {
            let p = self.period_ns as f64;
            let mut limit = self.settings.max_jitter * p;
            // hysteresis: once locked, let go only at twice the spread
            if self.state == LockState::Locked {
                limit *= 2.0;
            }
            e.jitter_ns < limit && (e.interval_ns - p).abs() < limit
        });
        if recent && steady && self.states >= self.settings.min_states {
            LockState::Locked
        } else {
            LockState::Free
        }
    }
}

/// `x` wrapped into [-p/2, p/2).
fn wrap(x: f64, p: f64) -> f64 {
    (x + 0.5 * p).rem_euclid(p) - 0.5 * p
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    const MS: i64 = 1_000_000;

    /// A ticker of `period` driven by the lock against a plant sampling every `plant_period`
    /// from `plant_phase`, with transport latency `latency` plus uniform jitter up to
    /// `jitter`; returns the ages (ns) of the newest arrived state at each of the last
    /// `ticks / 2` deadlines, the lock state at the end, and the shortest and longest period.
    fn run(
        settings: PhaseLockSettings,
        period: i64,
        plant_period: i64,
        plant_phase: i64,
        latency: i64,
        jitter: i64,
        ticks: usize,
    ) -> (Vec<i64>, LockState, i64, i64) {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut lock = PhaseLock::new(period, settings);
        // the plant's states as (sampled, arrived)
        let end = period * (ticks as i64 + 2);
        let mut states = Vec::new();
        let mut s = plant_phase;
        while s < end {
            let j = if jitter > 0 {
                rng.random_range(0..jitter)
            } else {
                0
            };
            states.push(Arrival {
                sampled_ns: s,
                arrived_ns: s + latency + j,
            });
            s += plant_period;
        }
        let (mut deadline, mut seen, mut ages) = (period, 0, Vec::new());
        let (mut shortest, mut longest, mut last) = (i64::MAX, 0, 0);
        for k in 0..ticks {
            // the ticker wakes at its deadline: the states arrived by then are observed
            while seen < states.len() && states[seen].arrived_ns <= deadline {
                lock.observe(states[seen]);
                seen += 1;
            }
            if k >= ticks / 2 && seen > 0 {
                ages.push(deadline - states[seen - 1].sampled_ns);
            }
            if k > 0 {
                shortest = shortest.min(deadline - last);
                longest = longest.max(deadline - last);
            }
            last = deadline;
            let next = deadline + period;
            deadline = next + lock.shift(next, deadline);
        }
        (ages, lock.state(), shortest, longest)
    }

    fn median(mut v: Vec<i64>) -> i64 {
        v.sort_unstable();
        v[v.len() / 2]
    }

    #[test]
    fn a_plant_at_the_same_rate_is_locked_onto_just_after_its_states_arrive() {
        for (period, phase) in [(10 * MS, 3 * MS), (10 * MS, 9 * MS), (MS, 700_000)] {
            let (ages, state, shortest, longest) = run(
                Default::default(),
                period,
                period,
                phase,
                150_000,
                50_000,
                400,
            );
            assert_eq!(state, LockState::Locked);
            let age = median(ages.clone());
            // latency 150 us + jitter up to 50 us + guard 100 us or 3 spreads: well under 0.5 ms
            assert!(age < 450_000, "period {period}: median age {age} ns");
            assert!(ages.iter().all(|a| *a < period), "a tick used an old state");
            // the rate held: no period more than 5% off
            let tol = period / 20 + 1;
            assert!(
                shortest >= period - tol && longest <= period + tol,
                "{shortest} {longest}"
            );
        }
    }

    #[test]
    fn without_the_lock_the_age_is_whatever_the_phase_was() {
        // the same plant as above, a ticker that never locks: a tick at k*P uses the state
        // sampled at (k-1)*P + 3 ms, 7 ms old
        let never = PhaseLockSettings {
            min_states: u32::MAX,
            ..Default::default()
        };
        let period = 10 * MS;
        let (ages, state, shortest, longest) =
            run(never, period, period, 3 * MS, 150_000, 50_000, 400);
        assert_eq!(state, LockState::Free);
        assert_eq!((shortest, longest), (period, period));
        assert!(median(ages) > 6 * MS);
    }

    #[test]
    fn a_plant_at_another_rate_or_states_that_stop_leave_the_ticker_free() {
        // 100 Hz ticks; plants at 37 Hz, 1 kHz and 2 kHz: the phase of their samples within
        // the ticker's period wanders, so there is nothing to lock onto
        for plant in [27 * MS, MS, MS / 2] {
            let (_, state, shortest, longest) =
                run(Default::default(), 10 * MS, plant, MS, 150_000, 0, 300);
            assert_eq!(state, LockState::Free, "plant period {plant}");
            assert_eq!(
                (shortest, longest),
                (10 * MS, 10 * MS),
                "plant period {plant}"
            );
        }
        // states stop: free after silence_periods
        let period = 10 * MS;
        let mut lock = PhaseLock::new(period, PhaseLockSettings::default());
        for k in 0..20 {
            lock.observe(Arrival {
                sampled_ns: k * period,
                arrived_ns: k * period + 100_000,
            });
        }
        let last = 19 * period + 100_000;
        let _ = lock.shift(last + period, last);
        assert_eq!(lock.state(), LockState::Locked);
        assert_eq!(lock.shift(last + 7 * period, last + 6 * period), 0);
        assert_eq!(lock.state(), LockState::Free);
    }

    #[test]
    fn wrap_is_centred() {
        assert_eq!(wrap(0.0, 10.0), 0.0);
        assert_eq!(wrap(6.0, 10.0), -4.0);
        assert_eq!(wrap(-6.0, 10.0), 4.0);
        assert_eq!(wrap(5.0, 10.0), -5.0);
    }
}
