//! The tracker: Newton-Raphson on the Koopman predictor, with its reference, the delay
//! compensation of the state, and the tracking error.
//!
//! `t` of the reference is seconds since tracking began. Without a configured reference the
//! tracker follows the setpoint of the `reference` topic, holding the output where tracking
//! began until the first message arrives.
//!
//! Delay compensation: in timer mode a state is up to a period old when the tick uses it, so
//! it is moved forward by its age through the model (first order between `x` and the one-step
//! prediction, with the command the plant has held since), at most one period.

use super::TrackingStats;
use crate::config::Config;
use crate::expr::Program;
use crate::koopman::{Basis, KoopmanModel};
use crate::newton::{KoopmanPredictor, NrController, NrSettings, StepStatus};
use crate::reference::{Interpolation, Reference};

/// The tick's view of the controller state the tracker reads.
#[derive(Clone, Copy, Debug)]
pub(super) struct TrackInput<'a> {
    /// The measured state (scored).
    pub x: &'a [f64],
    /// The state the law uses: the filter's estimate, or `x` without a filter.
    pub x_nr: &'a [f64],
    /// Its sample time.
    pub x_t: f64,
    /// Whether no earlier tick used it.
    pub fresh: bool,
    /// The last command (the plant holds it).
    pub u: &'a [f64],
}

/// What a track step gives the tick report.
pub(super) struct TrackOutput<'a> {
    /// NR status.
    pub status: StepStatus,
    /// `g(x, u)`.
    pub prediction: &'a [f64],
    /// `r(t + T) - g`.
    pub error: &'a [f64],
}

/// Newton-Raphson tracking (see the module docs).
pub(super) struct Tracker {
    nr: Option<NrController<KoopmanPredictor>>,
    settings: NrSettings,
    /// `y = h(x)`.
    outputs: Program,
    /// The setpoint of the `reference` topic, and whether one arrived.
    setpoint: Vec<f64>,
    have_setpoint: bool,
    /// A trajectory of the `reference` topic: sample times in the controller's time (s, not
    /// relative to the track start) and row-major values; replaces the setpoint.
    pub(super) trajectory: Option<(Vec<f64>, Vec<f64>)>,
    /// Steady time tracking began.
    start: f64,
    /// The lifting of the model in use (delay compensation), with scratch.
    lift: Option<Basis>,
    xu: Vec<f64>,
    zbuf: Vec<f64>,
    x_comp: Vec<f64>,
    y: Vec<f64>,
    r: Vec<f64>,
}

impl Tracker {
    pub(super) fn new(cfg: &Config, outputs: Program) -> Self {
        let (n, m, k) = (cfg.plant.n(), cfg.plant.m(), cfg.controller.outputs.len());
        Self {
            nr: None,
            settings: NrSettings::from_config(&cfg.controller),
            outputs,
            setpoint: vec![0.0; k],
            have_setpoint: false,
            trajectory: None,
            start: 0.0,
            lift: None,
            xu: vec![0.0; n + m],
            zbuf: vec![0.0; cfg.koopman.basis.len()],
            x_comp: vec![0.0; n],
            y: vec![0.0; k],
            r: vec![0.0; k],
        }
    }

    /// Whether a controller is ready (a model was installed).
    pub(super) fn ready(&self) -> bool {
        self.nr.is_some()
    }

    /// Steady time tracking began.
    pub(super) fn start(&self) -> f64 {
        self.start
    }

    /// Drop the controller (`~/reset_model`).
    pub(super) fn reset(&mut self) {
        self.nr = None;
        self.lift = None;
    }

    /// Use `model` with its ready predictor. Returns true when this is the first controller.
    pub(super) fn install(
        &mut self,
        cfg: &Config,
        model: &KoopmanModel,
        pred: KoopmanPredictor,
    ) -> bool {
        if self.lift.is_none() {
            self.lift = Basis::new(&model.basis, &model.states, &model.inputs).ok();
        }
        self.zbuf.resize(model.dim(), 0.0);
        if let Some(nr) = self.nr.as_mut() {
            nr.set_predictor(pred);
            return false;
        }
        let reference = match &cfg.controller.reference {
            Some(srcs) => Reference::from_exprs(srcs).expect("validated expressions"),
            None => self
                .topic_trajectory()
                // set by `set_setpoint`, or by `begin` until a reference arrives
                .unwrap_or_else(|| Reference::Setpoint(self.setpoint.clone())),
        };
        let nr = NrController::new(pred, reference, self.settings.clone())
            .expect("settings validated with the config");
        self.nr = Some(nr);
        true
    }

    /// New runtime settings of the law (validated by the caller).
    pub(super) fn set_settings(&mut self, s: NrSettings) {
        if let Some(nr) = self.nr.as_mut() {
            *nr.settings_mut() = s.clone();
        }
        self.settings = s;
    }

    /// A setpoint from the `reference` topic (ignored with a configured reference); it ends a
    /// trajectory.
    pub(super) fn set_setpoint(&mut self, cfg: &Config, data: &[f64]) {
        self.setpoint.copy_from_slice(data);
        self.have_setpoint = true;
        self.trajectory = None;
        if cfg.controller.reference.is_none() {
            match self.nr.as_mut().map(|nr| nr.reference_mut()) {
                Some(Reference::Setpoint(v)) => v.copy_from_slice(data),
                Some(other) => *other = Reference::Setpoint(data.to_vec()),
                None => {}
            }
        }
    }

    /// A trajectory from the `reference` topic (checked by the caller: increasing `times` in
    /// the controller's time, k finite values per time); followed from now on, its ends held.
    pub(super) fn set_trajectory(&mut self, cfg: &Config, times: Vec<f64>, values: Vec<f64>) {
        self.have_setpoint = true;
        self.trajectory = Some((times, values));
        self.sync_trajectory(cfg);
    }

    /// The topic's trajectory on the track-time axis (`t` since tracking began), if any.
    fn topic_trajectory(&self) -> Option<Reference> {
        let (times, values) = self.trajectory.as_ref()?;
        let shifted: Vec<f64> = times.iter().map(|t| t - self.start).collect();
        Reference::trajectory(
            shifted,
            values.clone(),
            self.setpoint.len(),
            Interpolation::Linear,
        )
        .ok()
    }

    /// Give the law the topic's trajectory, shifted to the track start in force.
    fn sync_trajectory(&mut self, cfg: &Config) {
        if cfg.controller.reference.is_some() {
            return;
        }
        if let (Some(r), Some(nr)) = (self.topic_trajectory(), self.nr.as_mut()) {
            *nr.reference_mut() = r;
        }
    }

    /// Whether the output is held where tracking began (no reference configured or received).
    fn holding(&self, cfg: &Config) -> bool {
        cfg.controller.reference.is_none() && !self.have_setpoint
    }

    /// Tracking begins at `now` from state `x`.
    pub(super) fn begin(&mut self, cfg: &Config, now: f64, x: &[f64]) {
        self.start = now;
        self.sync_trajectory(cfg);
        if self.holding(cfg) {
            // no reference yet: hold the output where tracking begins
            self.outputs.eval(x, &mut self.y);
            if let Some(Reference::Setpoint(v)) = self.nr.as_mut().map(|nr| nr.reference_mut()) {
                v.copy_from_slice(&self.y);
            }
        }
    }

    /// `y = h(x)` into `out`.
    pub(super) fn output(&self, x: &[f64], out: &mut [f64]) {
        self.outputs.eval(x, out);
    }

    /// `r(t)` at steady time `now` into `out` when tracking; NaN otherwise.
    pub(super) fn reference_now(&mut self, tracking: bool, now: f64, out: &mut [f64]) {
        match (&mut self.nr, tracking) {
            (Some(nr), true) => match nr.reference_mut() {
                Reference::Setpoint(v) => out.copy_from_slice(v),
                other => other.eval(now - self.start, out),
            },
            _ => out.iter_mut().for_each(|v| *v = f64::NAN),
        }
    }

    /// One NR step at `now` into `u_new`; a fresh state's tracking error goes into `stats`.
    pub(super) fn step(
        &mut self,
        cfg: &Config,
        model: Option<&KoopmanModel>,
        now: f64,
        input: TrackInput,
        u_new: &mut [f64],
        stats: &mut TrackingStats,
    ) -> (TrackOutput<'_>, &'static str) {
        if input.fresh {
            self.score(cfg, input.x, input.x_t, stats);
        }
        let age = now - input.x_t;
        let dt = self.settings.dt;
        let compensate = cfg.controller.delay_compensation && age > 0.0;
        let x_used: &[f64] = match (model, &self.lift) {
            (Some(model), Some(basis)) if compensate => {
                let n = input.x_nr.len();
                self.xu[..n].copy_from_slice(input.x_nr);
                self.xu[n..].copy_from_slice(input.u);
                basis.lift(&self.xu, &mut self.zbuf);
                let frac = (age / dt).min(1.0);
                for i in 0..n {
                    let mut next = 0.0;
                    for c in 0..self.zbuf.len() {
                        next += model.a[(i, c)] * self.zbuf[c];
                    }
                    for c in 0..input.u.len() {
                        next += model.b[(i, c)] * input.u[c];
                    }
                    self.x_comp[i] = input.x_nr[i] + frac * (next - input.x_nr[i]);
                }
                &self.x_comp
            }
            _ => input.x_nr,
        };
        let message = if self.holding(cfg) {
            "tracking: no reference received, holding the output where tracking began"
        } else {
            "tracking"
        };
        let nr = self.nr.as_mut().expect("track phase has a controller");
        let status = nr.step(now - self.start, x_used, input.u, u_new);
        let out = TrackOutput {
            status,
            prediction: nr.last_prediction(),
            error: nr.last_error(),
        };
        (out, message)
    }

    /// The tracking error of the state `x` sampled at `x_t`, against `r` at the sample's time.
    pub(super) fn score(&mut self, cfg: &Config, x: &[f64], x_t: f64, stats: &mut TrackingStats) {
        let nr = self.nr.as_mut().expect("track phase has a controller");
        self.outputs.eval(x, &mut self.y);
        let ts = x_t - self.start;
        match nr.reference_mut() {
            Reference::Setpoint(v) => self.r.copy_from_slice(v),
            other => other.eval(ts.max(0.0), &mut self.r),
        }
        let e: f64 = self
            .y
            .iter()
            .zip(&self.r)
            .map(|(a, b)| (a - b) * (a - b))
            .sum();
        if e.is_finite() && ts >= 0.0 {
            stats.sum += e;
            stats.count += 1;
            if ts >= cfg.controller.settle_s - 1e-9 {
                stats.sum_settled += e;
                stats.count_settled += 1;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::koopman::{fit, Dataset, FitSettings};
    use crate::plant::Rk4;

    fn config() -> Config {
        let path = format!("{}/config/van_der_pol.yaml", env!("CARGO_MANIFEST_DIR"));
        Config::load(std::path::Path::new(&path)).unwrap()
    }

    /// A tracker with a model of the true plant (random steps, 20 s).
    fn tracker(cfg: &Config) -> (Tracker, KoopmanModel) {
        let plant = cfg.plant.build();
        let (mut x, mut rk) = (vec![0.3, -0.2], Rk4::new(2));
        let mut data = Dataset::new(2, 1);
        data.begin_segment(&x);
        for k in 0..2000 {
            let u = [((k * 7919) % 11) as f64 - 5.0];
            rk.advance(plant.as_ref(), &mut x, &u, 0.01, 4);
            data.push(&u, &x);
        }
        let c = &cfg.controller;
        let basis = Basis::new(&cfg.koopman.basis, &cfg.plant.states, &cfg.plant.inputs).unwrap();
        let ridge = FitSettings { ridge: 1e-8 };
        let model = fit(
            &basis,
            &data,
            0.01,
            &cfg.plant.states,
            &cfg.plant.inputs,
            &ridge,
        )
        .unwrap();
        let pred = KoopmanPredictor::new(&model, &c.outputs, c.horizon_s, cfg.koopman.variant);
        let states: Vec<&str> = cfg.plant.states.iter().map(String::as_str).collect();
        let srcs: Vec<&str> = c.outputs.iter().map(String::as_str).collect();
        let outputs = Program::compile(&srcs, &states, &states).unwrap();
        let mut t = Tracker::new(cfg, outputs);
        assert!(
            t.install(cfg, &model, pred.unwrap()),
            "the first controller"
        );
        (t, model)
    }

    #[test]
    fn without_a_reference_it_holds_the_output_then_follows_the_topic() {
        // no controller.reference: the setpoint comes from the topic
        let cfg = config();
        let mut cfg = cfg;
        cfg.controller.reference = None;
        let (mut t, model) = tracker(&cfg);
        let x = [0.7, 0.1];
        t.begin(&cfg, 3.0, &x);
        let mut r = [0.0];
        t.reference_now(true, 4.0, &mut r);
        assert_eq!(r, [0.7], "held where tracking began");
        let (mut u_new, mut stats) = ([0.0], TrackingStats::default());
        let input = TrackInput {
            x: &x,
            x_nr: &x,
            x_t: 4.0,
            fresh: true,
            u: &[0.0],
        };
        let (_, msg) = t.step(&cfg, Some(&model), 4.0, input, &mut u_new, &mut stats);
        assert!(msg.starts_with("tracking: no reference received"), "{msg}");
        assert_eq!((stats.count, stats.sum), (1, 0.0), "on the held output");
        t.set_setpoint(&cfg, &[-0.25]);
        t.reference_now(true, 4.0, &mut r);
        assert_eq!(r, [-0.25]);
        let (_, msg) = t.step(&cfg, Some(&model), 4.01, input, &mut u_new, &mut stats);
        assert_eq!(msg, "tracking");
        assert!((stats.sum - 0.95f64.powi(2)).abs() < 1e-12, "{}", stats.sum);
    }

    #[test]
    fn a_configured_reference_is_evaluated_at_the_track_time_and_settles() {
        let cfg = config(); // VdP: r(t) = 0.5 sin(t) or the config's expression
        let (mut t, model) = tracker(&cfg);
        let x = [0.0, 0.0];
        t.begin(&cfg, 10.0, &x);
        let mut r = [0.0];
        t.reference_now(true, 11.0, &mut r);
        let mut want = [0.0];
        Reference::from_exprs(cfg.controller.reference.as_ref().unwrap())
            .unwrap()
            .eval(1.0, &mut want);
        assert_eq!(r, want, "r at 1 s of tracking");
        t.reference_now(false, 11.0, &mut r);
        assert!(r[0].is_nan(), "no reference outside the track phase");
        // the tracking error counts after settle_s only in the settled sums
        let (mut u_new, mut stats) = ([0.0], TrackingStats::default());
        for (k, at) in [10.5, 10.0 + cfg.controller.settle_s + 0.5]
            .into_iter()
            .enumerate()
        {
            let input = TrackInput {
                x: &x,
                x_nr: &x,
                x_t: at,
                fresh: true,
                u: &[0.0],
            };
            let (out, _) = t.step(&cfg, Some(&model), at, input, &mut u_new, &mut stats);
            assert!(out.prediction.iter().all(|v| v.is_finite()));
            assert_eq!(stats.count, k as u64 + 1);
        }
        assert_eq!(stats.count_settled, 1);
    }
}
