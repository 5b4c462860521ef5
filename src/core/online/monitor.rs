//! The change monitor: a CUSUM on the model's normalised one-step prediction residual.
//!
//! Why this statistic: every closed snapshot pair gives the residual `r = x+ - C (A phi + B u)`
//! of the judge (below). A plant change adds a step to it that lasts; the judge's own model
//! error does not vanish on an unchanged plant, it drifts as the operating point moves. So
//! each state's baseline is the residual's level and trend (Holt's linear smoothing, memory
//! `warmup_s`) and the mean square `sigma_i^2` of its deviation from them, learned over
//! `warmup_s` once tracking settled; each pair then gives
//! `s = mean_i ((r_i - level_i - trend_i (t - t_base)) / sigma_i)^2` (about 1 on the plant
//! the baseline was learned on) and the CUSUM `S <- max(0, S + ln s - drift)` alarms when
//! `S > threshold`.
//!
//! Why the level and not the mean square (the first version): over DDS on the noise-free crane
//! the judge's residual is mostly its own error, smooth along the trajectory: measured (payload
//! x2, README) the velocity residuals sat at 2e-3 and 3.6e-3 and moved by 3e-5 per 0.1 s, and
//! the payload stepped them by 1.4e-3 and 1.8e-3 within one sample. Against the mean square
//! that step is `s` 1.3x its level before (`ln s` 0.3 above it, far below `drift`: never
//! detected); against the level and its spread, `ln s` was 3.3 in the half second after it
//! (2.7 in another run; before it, 99% of the samples below 0.9 and 3.1). The trend
//! keeps a residual that drifts (the crane's trolley runs to -1400 m) from lagging a level
//! with memory `warmup_s` by its slope times `warmup_s`, on the crane the size of the step.
//!
//! A spread about a smooth trend is small, so this baseline sees off-grid samples that the
//! mean square hides. Its first version was reverted for false alarms (one in about nine 120 s
//! unchanged Van der Pol runs over DDS, a second detection after the gain drop in a CI run),
//! and they came from the plant node, not the plant: it published a state up to a wake-up
//! late whenever a command was handled after a sampling instant but before its tick (the
//! controller's command lands about 0.3 ms before the plant's sampling instant in the demo),
//! which put the kinematic state's one-step residual 2000x above its level. With the plant
//! sampling on its grid (`knr::ros::plant`), measured again: no false alarm in 13 unchanged
//! 120 s runs (7 Van der Pol, 3 crane, 3 car), the crane's payload x2 detected after 0.12,
//! 0.21 and 0.17 s (README "When the plant changes").
//!
//! The logarithm makes it robust in the way a plant change needs: a change multiplies the
//! residual for as long as it lasts, so `ln s` stays above `drift` sample after sample, while
//! a single outlier (a state sample that arrives late, a kick in the reference) adds only its
//! logarithm once, and at most a fifth of the threshold: a detection takes five suspicious
//! samples in a row at least (0.05 s at 100 Hz). Pairs whose spacing is off by more than a
//! tenth of `dt` (a late state over DDS) are not judged at all. `drift` is the log of the
//! mean-square ratio that counts as "changed" (2.3: a deviation about 3x its baseline RMS),
//! `threshold` how much evidence it takes.
//!
//! Over DDS the plant switches its input when a command arrives, which the pairing can only
//! estimate (tick time plus the measured latency): an input switch off by a fraction `f` of
//! `dt` leaves the pair's input average off by `f (u - u_prev)` and the residual by `B` times
//! that. On a noise-free plant that is far above the sample-to-sample spread of the model's
//! own error (crane: 5e-5 on the trolley speed against a spread of 2e-6), and it comes in
//! bursts whenever the command's arrival drifts across the plant's sampling instant
//! (measured: CUSUM rises of 0.2-0.3 s on the crane and the car, false alarms at a residual
//! 4x-17x the baseline RMS). So each state's spread is
//! widened by that term, with `f = monitor.switch_uncertainty` (0.5: anywhere in the period);
//! a plant change shows in `B u` and in the drift term, not only in `B (u - u_prev)`.
//!
//! The residual is that of one model: the one in use when the baseline began, kept until the
//! monitor re-arms after a detection. The model in use is rebuilt every fraction of a second,
//! and over DDS a rebuild now and then fits the newest data a few times worse in one direction
//! for as long as it is in use (0.25 s); judged with the model in use, that read as a change
//! (measured: 4-6 false alarms in 150 s on the crane and the car). A plant change makes every
//! model fitted before it wrong, the judge too; a rebuild leaves the judge as it was.
//!
//! It does not run before tracking has settled (`controller.settle_s`, the transient of the
//! first model), and after a detection it waits for the learner's reaction (`react_s`), then
//! settles and learns a new baseline, so one change is reported once. A model swap does not
//! re-arm it: an accepted model passed the gates, so its residual is near the baseline.

use crate::config::Config;
use crate::koopman::{Basis, KoopmanModel};

/// Settings (`monitor.*`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MonitorSettings {
    /// Whether the monitor runs.
    pub enabled: bool,
    /// Alarm level of the CUSUM (nats).
    pub threshold: f64,
    /// Subtracted from each `ln s`.
    pub drift: f64,
    /// Seconds of settled tracking that make the baseline.
    pub warmup_s: f64,
    /// Seconds after tracking starts (or after a reaction ends) before the warmup.
    pub settle_s: f64,
    /// How long the learner's reaction lasts after a detection (s).
    pub react_s: f64,
    /// How far the plant's input switch may be off the pairing's estimate (fraction of dt).
    pub switch_uncertainty: f64,
}

impl MonitorSettings {
    /// From the config's `monitor.*` (and `controller.settle_s`).
    pub fn from_config(cfg: &Config) -> Self {
        let m = &cfg.monitor;
        Self {
            enabled: m.enabled,
            threshold: m.threshold,
            drift: m.drift,
            warmup_s: m.warmup_s,
            settle_s: cfg.controller.settle_s,
            react_s: m.react_s,
            switch_uncertainty: m.switch_uncertainty,
        }
    }
}

/// The one-step state residual `x+ - C (A phi(x, u) + B u)` of a model, on preallocated
/// scratch.
#[derive(Clone, Debug)]
pub(super) struct Residual {
    basis: Option<Basis>,
    xu: Vec<f64>,
    z: Vec<f64>,
    r: Vec<f64>,
    /// Per state, the square of the residual an input switch off by `switch_uncertainty` dt
    /// would cause.
    timing2: Vec<f64>,
}

impl Residual {
    /// For the config's basis (none if it does not compile: the config validation refuses
    /// such a basis, so the monitor then never sees a residual).
    pub(super) fn new(cfg: &Config) -> Self {
        let k = &cfg.koopman;
        let basis = Basis::new(&k.basis, &cfg.plant.states, &cfg.plant.inputs).ok();
        let (n, m) = (cfg.plant.n(), cfg.plant.m());
        Self {
            xu: vec![0.0; n + m],
            z: vec![0.0; basis.as_ref().map_or(n, Basis::dim)],
            r: vec![0.0; n],
            timing2: vec![0.0; n],
            basis,
        }
    }

    /// The residual of `model` on the pair `x, u -> xn`, and the squared residual per state
    /// that the input switch alone could explain: the plant switched from `u_prev` to `u`
    /// within `switch` dt of when the pairing assumed, so the input average may be off by up to
    /// `switch (u - u_prev)` and the residual by `B` times that (None if the model does not
    /// fit the basis).
    pub(super) fn compute(
        &mut self,
        model: &KoopmanModel,
        pair: (&[f64], &[f64], &[f64]),
        u_prev: &[f64],
        switch: f64,
    ) -> Option<(&[f64], &[f64])> {
        let (x, u, xn) = pair;
        let basis = self.basis.as_ref()?;
        let (n, nn) = (x.len(), self.z.len());
        if model.dim() != nn || model.b.ncols() != u.len() || u_prev.len() != u.len() {
            return None;
        }
        self.xu[..n].copy_from_slice(x);
        self.xu[n..].copy_from_slice(u);
        basis.lift(&self.xu, &mut self.z);
        for i in 0..n {
            let mut p = 0.0;
            for (j, z) in self.z.iter().enumerate() {
                p += model.a[(i, j)] * z;
            }
            let mut t = 0.0;
            for (j, (v, w)) in u.iter().zip(u_prev).enumerate() {
                p += model.b[(i, j)] * v;
                t += model.b[(i, j)] * (v - w);
            }
            self.r[i] = xn[i] - p;
            self.timing2[i] = (switch * t) * (switch * t);
        }
        Some((&self.r, &self.timing2))
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Stage {
    /// Waiting until this time (settling, or reacting to a detection).
    Wait(f64),
    /// Learning the baseline until this time.
    Warmup(f64),
    /// Watching.
    Armed,
}

/// The baseline of one state's residual: its level and trend (Holt's linear smoothing with
/// memory `warmup_s`) and the mean square of its deviation from them (see the module docs).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct Baseline {
    level: f64,
    trend: f64,
    spread2: f64,
}

impl Baseline {
    /// What the baseline expects `dt` seconds after its last update.
    fn predict(&self, dt: f64) -> f64 {
        self.level + self.trend * dt
    }

    /// Take the residual `r`, `dt` seconds after the last update, with weight `a` (in (0, 1]).
    fn update(&mut self, r: f64, dt: f64, a: f64) {
        let pred = self.predict(dt);
        let e = r - pred;
        let level = pred + a * e;
        if dt > 0.0 {
            self.trend += a * ((level - self.level) / dt - self.trend);
        }
        self.level = level;
        self.spread2 += a * (e * e - self.spread2);
    }
}

/// The change monitor (see the module docs). Never allocates after construction.
#[derive(Clone, Debug)]
pub struct ChangeMonitor {
    settings: MonitorSettings,
    stage: Option<Stage>,
    /// Per state, the residual's mean square over the warmup (for the spread's floor).
    sum: Vec<f64>,
    count: u64,
    base: Vec<Baseline>,
    /// Smallest spread a state's baseline may have (from the warmup's mean squares).
    floor: f64,
    /// Time of the baseline's last update.
    t_base: f64,
    cusum: f64,
    /// Largest CUSUM value since the baseline was first learned.
    pub peak: f64,
    /// Changes detected.
    pub detections: u32,
    /// Time of the last detection.
    pub last_detection: Option<f64>,
}

impl ChangeMonitor {
    /// A monitor for n states.
    pub fn new(n: usize, settings: MonitorSettings) -> Self {
        Self {
            settings,
            stage: None,
            sum: vec![0.0; n],
            count: 0,
            base: vec![Baseline::default(); n],
            floor: f64::MIN_POSITIVE,
            t_base: 0.0,
            cusum: 0.0,
            peak: 0.0,
            detections: 0,
            last_detection: None,
        }
    }

    /// New settings (threshold, drift, ... take effect at the next residual).
    pub fn set_settings(&mut self, settings: MonitorSettings) {
        self.settings = settings;
    }

    /// Tracking began at `now`: settle, then learn the baseline.
    pub fn start(&mut self, now: f64) {
        self.stage = Some(Stage::Wait(now + self.settings.settle_s));
        self.cusum = 0.0;
    }

    /// Stop watching (model reset).
    pub fn stop(&mut self) {
        self.stage = None;
        self.cusum = 0.0;
    }

    /// The CUSUM statistic (0 before armed).
    pub fn statistic(&self) -> f64 {
        self.cusum
    }

    /// Whether it is learning its baseline or watching: the model it judges with must then
    /// stay the same.
    pub fn judging(&self) -> bool {
        matches!(self.stage, Some(Stage::Warmup(_)) | Some(Stage::Armed))
    }

    /// Whether it is watching (a baseline is learned).
    pub fn armed(&self) -> bool {
        self.stage == Some(Stage::Armed)
    }

    /// The residual `r` (n values) of a pair closed at `now`, and the squared residual per
    /// state its input switch's timing could explain (`timing2`, added to the baseline's
    /// spread when the residual is judged). Returns true on a detection.
    pub fn on_residual(&mut self, now: f64, r: &[f64], timing2: &[f64]) -> bool {
        if !self.settings.enabled || !r.iter().all(|v| v.is_finite()) {
            return false;
        }
        match self.stage {
            None => false,
            Some(Stage::Wait(until)) => {
                if now >= until {
                    self.sum.iter_mut().for_each(|v| *v = 0.0);
                    self.count = 0;
                    self.floor = f64::MIN_POSITIVE;
                    self.stage = Some(Stage::Warmup(now + self.settings.warmup_s));
                }
                false
            }
            Some(Stage::Warmup(until)) => {
                match self.count {
                    0 => self.begin_baseline(now, r),
                    _ => self.learn(now, r),
                }
                for (s, v) in self.sum.iter_mut().zip(r) {
                    *s += v * v;
                }
                self.count += 1;
                if now >= until {
                    let c = self.count as f64;
                    let top = self.sum.iter().fold(0.0, |a: f64, s| a.max(*s));
                    self.floor = (top / c * 1e-6).max(f64::MIN_POSITIVE);
                    for b in &mut self.base {
                        b.spread2 = b.spread2.max(self.floor);
                    }
                    self.cusum = 0.0;
                    self.stage = Some(Stage::Armed);
                }
                false
            }
            Some(Stage::Armed) => self.watch(now, r, timing2),
        }
    }

    /// The baseline starts at `now` from the residual `r`: its level, no trend, no spread.
    fn begin_baseline(&mut self, now: f64, r: &[f64]) {
        for (b, v) in self.base.iter_mut().zip(r) {
            *b = Baseline {
                level: *v,
                trend: 0.0,
                spread2: f64::MIN_POSITIVE,
            };
        }
        self.t_base = now;
    }

    /// The baseline takes the residual `r` at `now` (memory `warmup_s`).
    fn learn(&mut self, now: f64, r: &[f64]) {
        let dt = (now - self.t_base).max(0.0);
        let a = 1.0 - (-dt / self.settings.warmup_s).exp();
        for (b, v) in self.base.iter_mut().zip(r) {
            b.update(*v, dt, a);
            b.spread2 = b.spread2.max(self.floor);
        }
        self.t_base = now;
    }

    fn watch(&mut self, now: f64, r: &[f64], timing2: &[f64]) -> bool {
        let n = r.len().max(1) as f64;
        let dt = (now - self.t_base).max(0.0);
        let s: f64 = r
            .iter()
            .zip(&self.base)
            .zip(timing2)
            .map(|((v, b), t)| (v - b.predict(dt)).powi(2) / (b.spread2 + t))
            .sum::<f64>()
            / n;
        let ln = s.max(1e-300).ln();
        // one sample adds at most a fifth of the threshold: a detection takes at least five
        // suspicious samples in a row, never one outlier or two
        let step = (ln - self.settings.drift).min(0.2 * self.settings.threshold);
        self.cusum = (self.cusum + step).max(0.0);
        self.peak = self.peak.max(self.cusum);
        if ln < self.settings.drift {
            // an unsuspicious sample keeps the baseline current, so a move of the operating
            // point along the reference (the judge's own error drifting) is not a change
            self.learn(now, r);
        }
        if self.cusum > self.settings.threshold {
            self.detections += 1;
            self.last_detection = Some(now);
            self.cusum = 0.0;
            self.stage = Some(Stage::Wait(
                now + self.settings.react_s + self.settings.settle_s,
            ));
            return true;
        }
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn monitor() -> ChangeMonitor {
        ChangeMonitor::new(
            2,
            MonitorSettings {
                enabled: true,
                threshold: 20.0,
                drift: 2.3,
                warmup_s: 1.0,
                settle_s: 1.0,
                react_s: 1.0,
                switch_uncertainty: 0.5,
            },
        )
    }

    #[test]
    fn fires_on_a_lasting_rise_not_on_a_spike_nor_before_armed() {
        let mut m = monitor();
        m.start(0.0);
        let mut t = 0.0;
        let mut step = |m: &mut ChangeMonitor, r: f64| {
            t += 0.01;
            m.on_residual(
                t,
                &[r * (t * 37.0).sin(), r * (t * 53.0).cos()],
                &[0.0, 0.0],
            )
        };
        // a large residual while settling is not watched
        for _ in 0..100 {
            assert!(!step(&mut m, 1.0));
        }
        for _ in 0..110 {
            assert!(!step(&mut m, 1e-3));
        }
        assert!(m.armed());
        // spikes of 1000x: one adds at most 4 (a fifth of 20), four in a row 16 < 20
        for _ in 0..4 {
            assert!(!step(&mut m, 1.0));
        }
        for _ in 0..500 {
            assert!(!step(&mut m, 1e-3));
        }
        // a lasting 30x rise is found within a few samples
        let mut k = 0;
        while !step(&mut m, 3e-2) {
            k += 1;
            assert!(k < 20, "not detected");
        }
        assert_eq!(m.detections, 1);
        assert!(!m.armed(), "waits for the reaction");
    }

    /// A deterministic jitter in [-1, 1) (a seeded linear congruential generator).
    fn jitter(state: &mut u64) -> f64 {
        *state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (*state >> 11) as f64 / (1u64 << 52) as f64 - 1.0
    }

    /// Over DDS on a noise-free plant the judge's residual is mostly its own model error, far
    /// above the step a plant change adds and drifting as the operating point moves; the input
    /// switch's timing adds a jitter (measured on the crane's payload x2, README: velocity
    /// residuals of 2e-3 moving 3e-5 per 0.1 s, a step of 1.4e-3; against the residual's mean
    /// square `ln s` rose by 0.3 and it was never detected). Here: model errors that drift by
    /// 2e-3 per second and swing by 1e-3, a jitter of 1e-4 within what the timing term (1e-4)
    /// explains, and after 100 s a step of 1e-3 (0.5% of the first state's error then). The
    /// mean-square baseline misses it; the level baseline finds it in a few samples.
    #[test]
    fn finds_a_step_on_a_drifting_model_error_with_timing_jitter_and_no_alarm_without_it() {
        let run = |step: f64| {
            let mut m = monitor();
            m.start(0.0);
            let mut seed = 7u64;
            let mut detected = None;
            for k in 1..=12_000 {
                let t = k as f64 * 0.01;
                // the judge's own error, drifting, plus a jitter of a tenth of the step
                let error = [2e-2 + 2e-3 * t, -1e-2 + 1e-3 * (0.05 * t).sin()];
                let change = if t >= 100.0 { step } else { 0.0 };
                let r = [
                    error[0] + change + 1e-4 * jitter(&mut seed),
                    error[1] - change + 1e-4 * jitter(&mut seed),
                ];
                if m.on_residual(t, &r, &[1e-8, 1e-8]) && detected.is_none() {
                    detected = Some(t - 100.0);
                }
            }
            (detected, m.detections)
        };
        // unchanged: 120 s of drift and jitter, no alarm
        assert_eq!(run(0.0), (None, 0));
        // the step is found within 0.1 s (ten samples), once
        let (detected, count) = run(1e-3);
        assert!(
            detected.is_some_and(|d| (0.0..=0.1).contains(&d)),
            "{detected:?}"
        );
        assert_eq!(count, 1);
    }
}
