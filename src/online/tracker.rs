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
use crate::reference::Reference;

/// The tick's view of the controller state the tracker reads.
#[derive(Clone, Copy, Debug)]
pub(super) struct TrackInput<'a> {
    /// The state.
    pub x: &'a [f64],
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
            // set by `set_setpoint`, or by `begin` until a reference arrives
            None => Reference::Setpoint(self.setpoint.clone()),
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

    /// A setpoint from the `reference` topic (ignored with a configured reference).
    pub(super) fn set_setpoint(&mut self, cfg: &Config, data: &[f64]) {
        self.setpoint.copy_from_slice(data);
        self.have_setpoint = true;
        if cfg.controller.reference.is_none() {
            if let Some(Reference::Setpoint(v)) = self.nr.as_mut().map(|nr| nr.reference_mut()) {
                v.copy_from_slice(data);
            }
        }
    }

    /// Whether the output is held where tracking began (no reference configured or received).
    fn holding(&self, cfg: &Config) -> bool {
        cfg.controller.reference.is_none() && !self.have_setpoint
    }

    /// Tracking begins at `now` from state `x`.
    pub(super) fn begin(&mut self, cfg: &Config, now: f64, x: &[f64]) {
        self.start = now;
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
                let n = input.x.len();
                self.xu[..n].copy_from_slice(input.x);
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
                    self.x_comp[i] = input.x[i] + frac * (next - input.x[i]);
                }
                &self.x_comp
            }
            _ => input.x,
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
    fn score(&mut self, cfg: &Config, x: &[f64], x_t: f64, stats: &mut TrackingStats) {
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
