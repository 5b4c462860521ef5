//! The Newton-Raphson tracking law and its predictors.
//!
//! A [`Predictor`] gives `g(x, u)` (the outputs `T` seconds ahead with `u` held) and
//! `J = dg/du`. Two families sit behind the one trait:
//! - [`TrueModelPredictor`]: the classical NR baseline; RK4 look-ahead on the true plant, `J` by
//!   forward finite differences (paper Ex. 1-2) or the sensitivity ODE `S' = f_x S + f_u`
//!   integrated beside the state (Ex. 3).
//! - [`KoopmanPredictor`]: KNR; `g = H C (P phi(x,u) + Q u)`, `J = H C (P dphi/du + Q)`.
//!   An output that is a state, or textually equal to a basis function, is read from the
//!   predicted lifted state; any other output expression `h(x)` is applied to the predicted
//!   state `x^ = C z^`, with `J = dh/dx(x^) C dz^/du` (chain rule).
//!
//! [`NrController::step`] applies `u+ = sat(u + dt * alpha * J^+ (r(t + T) - g))` with a damped
//! inverse. It never panics on numbers: non-finite inputs or predictions produce a held, saturated
//! command and the status says so. Time is an argument; nothing here reads a clock. Nothing in
//! `step` allocates.

use crate::expr::Program;
use crate::koopman::{Basis, HorizonMaps, HorizonVariant, KoopmanError, KoopmanModel};
use crate::linalg::{cholesky_solve_in_place, lu_solve_in_place};
use crate::plant::{rk4_step, Plant, Rk4};
use crate::reference::Reference;
use std::sync::Arc;

/// Predicts the outputs `T` ahead and their derivative with respect to the held input.
pub trait Predictor: Send {
    /// Number of outputs k.
    fn n_outputs(&self) -> usize;
    /// Number of inputs m.
    fn n_inputs(&self) -> usize;
    /// Horizon T (s).
    fn horizon_s(&self) -> f64;
    /// `g` (k) and `jac` (k x m, row-major).
    fn predict(&mut self, x: &[f64], u: &[f64], g: &mut [f64], jac: &mut [f64]);
}

/// How the true-model predictor gets `dg/du`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Derivative {
    /// Forward finite differences of look-ahead simulations (paper method 1).
    #[default]
    FiniteDifference,
    /// The sensitivity ODE integrated beside the state (paper method 2).
    Sensitivity,
}

/// Classical NR predictor on a known plant.
pub struct TrueModelPredictor {
    plant: Arc<dyn Plant>,
    outputs: Program,
    steps: usize,
    h: f64,
    derivative: Derivative,
    /// The nominal look-ahead and one per input, side by side (`xs`: `(m + 1) * n`).
    rk: Rk4,
    rk_aug: Rk4,
    xs: Vec<f64>,
    aug: Vec<f64>,
    /// Inputs of the look-aheads: `u`, then `u + delta_j e_j` (`(m + 1) * m`).
    ups: Vec<f64>,
    deltas: Vec<f64>,
    gp: Vec<f64>,
    dh: Vec<f64>,
    fx: Vec<f64>,
    fu: Vec<f64>,
}

impl TrueModelPredictor {
    /// `outputs` are expressions of the plant's states (vars = states, diff vars = states).
    /// The look-ahead integrates `horizon_s` in steps of about `step_s` (RK4).
    pub fn new(
        plant: Arc<dyn Plant>,
        outputs: Program,
        horizon_s: f64,
        step_s: f64,
        derivative: Derivative,
    ) -> Self {
        let n = plant.n_states();
        let m = plant.n_inputs();
        let k = outputs.n_outputs();
        let steps = ((horizon_s / step_s).round() as usize).max(1);
        Self {
            plant,
            outputs,
            steps,
            h: horizon_s / steps as f64,
            derivative,
            rk: Rk4::new(n * (m + 1)),
            rk_aug: Rk4::new(n + n * m),
            xs: vec![0.0; (m + 1) * n],
            aug: vec![0.0; n + n * m],
            ups: vec![0.0; (m + 1) * m],
            deltas: vec![0.0; m],
            gp: vec![0.0; k],
            dh: vec![0.0; k * n],
            fx: vec![0.0; n * n],
            fu: vec![0.0; n * m],
        }
    }

    /// The look-aheads from `x` with each input of `ups` held: states in `xs`, one after the
    /// other.
    fn look_ahead(&mut self, x: &[f64]) {
        for xb in self.xs.chunks_exact_mut(x.len()) {
            xb.copy_from_slice(x);
        }
        let (plant, ups) = (&*self.plant, &self.ups);
        for _ in 0..self.steps {
            self.rk
                .step(&mut self.xs, self.h, |ys, dys| plant.f_batch(ys, ups, dys));
        }
    }

    /// The look-ahead of `y = [x; S]`, `S = dx/du` (n x m row-major), `S(0) = 0`, into `aug`.
    fn sensitivity_any(&mut self, x: &[f64], u: &[f64]) {
        let (n, m) = (self.plant.n_states(), self.plant.n_inputs());
        self.aug[..n].copy_from_slice(x);
        self.aug[n..].fill(0.0);
        let plant = &*self.plant;
        let (fx, fu) = (&mut self.fx, &mut self.fu);
        for _ in 0..self.steps {
            self.rk_aug.step(&mut self.aug, self.h, |y, dy| {
                sensitivity_rhs(plant, n, m, u, y, dy, fx, fu)
            });
        }
    }

    /// [`sensitivity_any`](Self::sensitivity_any) for `n = N`, `m = M`, `D = N + N M`, with
    /// stack scratch: the same arithmetic in the same order, so the same bits.
    fn sensitivity_fixed<const N: usize, const M: usize, const D: usize>(
        &mut self,
        x: &[f64],
        u: &[f64],
    ) {
        const { assert!(D == N + N * M) };
        let mut y = [0.0; D];
        y[..N].copy_from_slice(x);
        let (mut k, mut tmp) = ([[0.0; D]; 4], [0.0; D]);
        let (mut fx, mut fu) = ([[0.0; N]; N], [[0.0; M]; N]);
        let plant = &*self.plant;
        for _ in 0..self.steps {
            let [k1, k2, k3, k4] = &mut k;
            rk4_step(&mut y, [k1, k2, k3, k4], &mut tmp, self.h, |y, dy| {
                let (fx, fu) = (fx.as_flattened_mut(), fu.as_flattened_mut());
                sensitivity_rhs(plant, N, M, u, y, dy, fx, fu)
            });
        }
        self.aug.copy_from_slice(&y);
    }
}

/// The right-hand side of the sensitivity look-ahead: `x' = f(x, u)` and `S' = f_x S + f_u` for
/// `y = [x; S]`; each entry's sum from `f_u` then over `l` in order.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn sensitivity_rhs(
    plant: &dyn Plant,
    n: usize,
    m: usize,
    u: &[f64],
    y: &[f64],
    dy: &mut [f64],
    fx: &mut [f64],
    fu: &mut [f64],
) {
    let (xs, s) = y.split_at(n);
    let (dxs, ds) = dy.split_at_mut(n);
    let (s, ds, fx, fu) = (
        &s[..n * m],
        &mut ds[..n * m],
        &mut fx[..n * n],
        &mut fu[..n * m],
    );
    plant.f_and_jacobians(xs, u, dxs, fx, fu);
    for i in 0..n {
        for c in 0..m {
            let mut acc = fu[i * m + c];
            for l in 0..n {
                acc += fx[i * n + l] * s[l * m + c];
            }
            ds[i * m + c] = acc;
        }
    }
}

impl Predictor for TrueModelPredictor {
    fn n_outputs(&self) -> usize {
        self.outputs.n_outputs()
    }
    fn n_inputs(&self) -> usize {
        self.plant.n_inputs()
    }
    fn horizon_s(&self) -> f64 {
        self.h * self.steps as f64
    }
    fn predict(&mut self, x: &[f64], u: &[f64], g: &mut [f64], jac: &mut [f64]) {
        let n = self.plant.n_states();
        let m = self.plant.n_inputs();
        let k = self.outputs.n_outputs();
        match self.derivative {
            Derivative::FiniteDifference => {
                // the nominal look-ahead and one per input with u_j + delta_j, side by side
                for (b, us) in self.ups.chunks_exact_mut(m).enumerate() {
                    us.copy_from_slice(u);
                    if b > 0 {
                        let j = b - 1;
                        self.deltas[j] = 1e-7 * u[j].abs().max(1.0);
                        us[j] = u[j] + self.deltas[j];
                    }
                }
                self.look_ahead(x);
                self.outputs.eval(&self.xs[..n], g);
                for j in 0..m {
                    let xj = &self.xs[(j + 1) * n..][..n];
                    self.outputs.eval(xj, &mut self.gp);
                    for i in 0..k {
                        jac[i * m + j] = (self.gp[i] - g[i]) / self.deltas[j];
                    }
                }
            }
            Derivative::Sensitivity => {
                // the small shapes of the examples with their scratch on the stack, the loops
                // unrolled (about half of the car's NR run was the generic loops' overhead)
                match (n, m) {
                    (2, 1) => self.sensitivity_fixed::<2, 1, 4>(x, u),
                    (3, 2) => self.sensitivity_fixed::<3, 2, 9>(x, u),
                    (4, 1) => self.sensitivity_fixed::<4, 1, 8>(x, u),
                    _ => self.sensitivity_any(x, u),
                }
                self.outputs
                    .eval_with_jacobian(&self.aug[..n], g, &mut self.dh);
                let s = &self.aug[n..];
                for i in 0..k {
                    for c in 0..m {
                        jac[i * m + c] = (0..n).map(|l| self.dh[i * n + l] * s[l * m + c]).sum();
                    }
                }
            }
        }
    }
}

#[derive(Clone, Debug)]
enum OutputMap {
    /// Output i is lifted coordinate j.
    Lifted(usize),
    /// Output i is row i of the nonlinear output program evaluated at the predicted state.
    Nonlinear(usize),
}

/// KNR predictor: closed form on a Koopman model.
#[derive(Clone, Debug)]
pub struct KoopmanPredictor {
    basis: Basis,
    maps: HorizonMaps,
    horizon_s: f64,
    outputs: Vec<OutputMap>,
    nonlinear: Option<Program>,
    /// lifted rows of z^ that must be computed
    rows: Vec<usize>,
    xu: Vec<f64>,
    z: Vec<f64>,
    dz: Vec<f64>,
    zhat: Vec<f64>,
    dzhat: Vec<f64>,
    hval: Vec<f64>,
    hjac: Vec<f64>,
}

impl KoopmanPredictor {
    /// Build from a model. `outputs` are expression sources over the model's states.
    pub fn new(
        model: &KoopmanModel,
        outputs: &[String],
        horizon_s: f64,
        variant: HorizonVariant,
    ) -> Result<Self, KoopmanError> {
        let basis = Basis::new(&model.basis, &model.states, &model.inputs)?;
        Self::with_basis(model, basis, outputs, horizon_s, variant)
    }

    /// [`Self::new`] with the model's basis already compiled (`knr sim` compiles it once per
    /// batch of runs, not once per run); `basis` must be `model.basis` over its states and
    /// inputs.
    pub fn with_basis(
        model: &KoopmanModel,
        basis: Basis,
        outputs: &[String],
        horizon_s: f64,
        variant: HorizonVariant,
    ) -> Result<Self, KoopmanError> {
        debug_assert_eq!(basis.sources(), &model.basis[..], "the model's basis");
        let maps = model.horizon(horizon_s, variant)?;
        let states: Vec<&str> = model.states.iter().map(String::as_str).collect();
        let srcs: Vec<&str> = outputs.iter().map(String::as_str).collect();
        let out_prog = Program::compile(&srcs, &states, &states)?;
        // normalised text of basis functions, to match outputs against
        let basis_norm: Vec<Option<String>> = model
            .basis
            .iter()
            .map(|b| crate::expr::parse(b).ok().map(|a| a.simplify().to_string()))
            .collect();
        let n = model.states.len();
        let mut maps_out = Vec::new();
        let mut nl_srcs = Vec::new();
        for (i, src) in outputs.iter().enumerate() {
            if let Some(k) = out_prog.output_is_variable(i) {
                maps_out.push(OutputMap::Lifted(k));
                continue;
            }
            let norm = crate::expr::parse(src)
                .ok()
                .map(|a| a.simplify().to_string());
            if let Some(j) = basis_norm.iter().position(|b| b.is_some() && *b == norm) {
                maps_out.push(OutputMap::Lifted(j));
            } else {
                maps_out.push(OutputMap::Nonlinear(nl_srcs.len()));
                nl_srcs.push(src.as_str());
            }
        }
        let nonlinear = if nl_srcs.is_empty() {
            None
        } else {
            Some(Program::compile(&nl_srcs, &states, &states)?)
        };
        let mut rows: Vec<usize> = maps_out
            .iter()
            .filter_map(|o| match o {
                OutputMap::Lifted(j) => Some(*j),
                _ => None,
            })
            .collect();
        if nonlinear.is_some() {
            rows.extend(0..n);
        }
        rows.sort_unstable();
        rows.dedup();
        let nn = basis.dim();
        let m = basis.n_inputs();
        let knl = nl_srcs.len();
        Ok(Self {
            xu: vec![0.0; n + m],
            z: vec![0.0; nn],
            dz: vec![0.0; nn * m],
            zhat: vec![0.0; nn],
            dzhat: vec![0.0; nn * m],
            hval: vec![0.0; knl],
            hjac: vec![0.0; knl * n],
            basis,
            maps,
            horizon_s,
            outputs: maps_out,
            nonlinear,
            rows,
        })
    }

    /// Horizon maps in use.
    pub fn maps(&self) -> &HorizonMaps {
        &self.maps
    }
}

impl Predictor for KoopmanPredictor {
    fn n_outputs(&self) -> usize {
        self.outputs.len()
    }
    fn n_inputs(&self) -> usize {
        self.basis.n_inputs()
    }
    fn horizon_s(&self) -> f64 {
        self.horizon_s
    }
    fn predict(&mut self, x: &[f64], u: &[f64], g: &mut [f64], jac: &mut [f64]) {
        let n = self.basis.n_states();
        let m = self.basis.n_inputs();
        let nn = self.basis.dim();
        self.xu[..n].copy_from_slice(x);
        self.xu[n..].copy_from_slice(u);
        self.basis.lift_with_du(&self.xu, &mut self.z, &mut self.dz);
        let (p, q) = (&self.maps.p, &self.maps.q);
        for &r in &self.rows {
            let mut acc = 0.0;
            for c in 0..nn {
                acc += p[(r, c)] * self.z[c];
            }
            for j in 0..m {
                acc += q[(r, j)] * u[j];
            }
            self.zhat[r] = acc;
            for j in 0..m {
                let mut d = q[(r, j)];
                for c in 0..nn {
                    d += p[(r, c)] * self.dz[c * m + j];
                }
                self.dzhat[r * m + j] = d;
            }
        }
        if let Some(h) = &self.nonlinear {
            h.eval_with_jacobian(&self.zhat[..n], &mut self.hval, &mut self.hjac);
        }
        for (i, o) in self.outputs.iter().enumerate() {
            match *o {
                OutputMap::Lifted(r) => {
                    g[i] = self.zhat[r];
                    jac[i * m..(i + 1) * m].copy_from_slice(&self.dzhat[r * m..(r + 1) * m]);
                }
                OutputMap::Nonlinear(l) => {
                    g[i] = self.hval[l];
                    for j in 0..m {
                        jac[i * m + j] = (0..n)
                            .map(|s| self.hjac[l * n + s] * self.dzhat[s * m + j])
                            .sum();
                    }
                }
            }
        }
    }
}

/// Outcome of one NR step. Ordered by severity: when several apply, the most severe is reported.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StepStatus {
    /// Regular Newton step, inside the input box.
    Converged,
    /// The command was clipped to `u_min`/`u_max`.
    Saturated,
    /// `dg/du` was singular, ill-conditioned or not square: damped least squares was used.
    SingularJacobian,
    /// State, reference, prediction or Jacobian was not finite: the previous command is held.
    NonFinite,
}

/// The input box `[min, max]` (one pair of bounds per input). Clipping a command into it is this
/// type's job alone: the NR law, the online controller, the offline loop and the nodes' safe
/// command all go through it, so "never outside the box, never NaN" has one implementation.
#[derive(Clone, Debug, PartialEq)]
pub struct InputBox {
    /// Lower bound per input.
    pub min: Vec<f64>,
    /// Upper bound per input.
    pub max: Vec<f64>,
}

impl InputBox {
    /// The box `[min, max]` (validated with the config: same lengths, `min < max`).
    pub fn new(min: Vec<f64>, max: Vec<f64>) -> Self {
        Self { min, max }
    }

    /// Input `j`'s value `v` clipped into the box.
    pub fn clip(&self, j: usize, v: f64) -> f64 {
        v.clamp(self.min[j], self.max[j])
    }

    /// The safe command: zero clipped into the box (zero itself when the box holds it).
    pub fn safe_zero(&self, out: &mut [f64]) {
        for (j, o) in out.iter_mut().enumerate() {
            *o = self.clip(j, 0.0);
        }
    }

    /// Make `u` fit to publish: each finite value clipped into the box, a non-finite one
    /// replaced by the safe zero.
    pub fn sanitize(&self, u: &mut [f64]) {
        for (j, v) in u.iter_mut().enumerate() {
            *v = self.clip(j, if v.is_finite() { *v } else { 0.0 });
        }
    }
}

/// Settings of the NR law. Validated once by [`NrSettings::validate`].
#[derive(Clone, Debug)]
pub struct NrSettings {
    /// Speed-up gain alpha (1/s), > 0. Paper: 20.
    pub alpha: f64,
    /// Control period dt (s), > 0: the Euler step of `u' = ...`.
    pub dt: f64,
    /// The input box `[u_min, u_max]` every command is clipped into.
    pub input_box: InputBox,
    /// Relative damping lambda of the least-squares inverse, as a fraction of the largest
    /// singular value scale (`lambda^2 = damping^2 * trace(J J^T) / k`). Default 1e-3.
    pub damping: f64,
    /// Square `J` whose LU pivot ratio falls below this is treated as singular. Default 1e-8.
    pub min_pivot_ratio: f64,
}

impl NrSettings {
    /// The law's settings from the controller's config (one place for the online controller
    /// and the offline runs).
    pub fn from_config(c: &crate::config::ControllerConfig) -> Self {
        NrSettings {
            alpha: c.alpha,
            dt: c.dt(),
            input_box: InputBox::new(c.u_min.clone(), c.u_max.clone()),
            damping: c.damping,
            min_pivot_ratio: 1e-8,
        }
    }

    /// Check ranges and lengths against m inputs.
    pub fn validate(&self, m: usize) -> Result<(), String> {
        if !(self.alpha > 0.0 && self.alpha.is_finite()) {
            return Err(format!(
                "alpha must be positive and finite, is {}",
                self.alpha
            ));
        }
        if !(self.dt > 0.0 && self.dt.is_finite()) {
            return Err(format!("dt must be positive, is {}", self.dt));
        }
        if self.input_box.min.len() != m || self.input_box.max.len() != m {
            return Err(format!("u_min/u_max need {m} values"));
        }
        if self
            .input_box
            .min
            .iter()
            .zip(&self.input_box.max)
            .any(|(a, b)| a.partial_cmp(b) != Some(std::cmp::Ordering::Less))
        {
            return Err("u_min must be below u_max".into());
        }
        if !(self.damping > 0.0 && self.damping.is_finite()) {
            return Err("damping must be positive".into());
        }
        Ok(())
    }
}

/// The NR tracking controller: a pure struct, `step(t, x, u_prev) -> (u, status)`.
pub struct NrController<P: Predictor> {
    predictor: P,
    reference: Reference,
    settings: NrSettings,
    g: Vec<f64>,
    jac: Vec<f64>,
    e: Vec<f64>,
    work: Vec<f64>,
    rhs: Vec<f64>,
    du: Vec<f64>,
}

impl<P: Predictor> NrController<P> {
    /// New controller. `reference.dim()` must equal the predictor's outputs.
    pub fn new(predictor: P, reference: Reference, settings: NrSettings) -> Result<Self, String> {
        let k = predictor.n_outputs();
        let m = predictor.n_inputs();
        settings.validate(m)?;
        if reference.dim() != k {
            return Err(format!(
                "reference has {} values, there are {k} outputs",
                reference.dim()
            ));
        }
        let d = k.max(m);
        Ok(Self {
            predictor,
            reference,
            settings,
            g: vec![0.0; k],
            jac: vec![0.0; k * m],
            e: vec![0.0; k],
            work: vec![0.0; d * d],
            rhs: vec![0.0; d],
            du: vec![0.0; m],
        })
    }

    /// The predictor.
    pub fn predictor(&self) -> &P {
        &self.predictor
    }
    /// Replace the predictor (e.g. with a newly identified model).
    pub fn set_predictor(&mut self, p: P) {
        assert_eq!(p.n_outputs(), self.predictor.n_outputs());
        assert_eq!(p.n_inputs(), self.predictor.n_inputs());
        self.predictor = p;
    }
    /// The reference (mutable: a setpoint can be replaced between steps).
    pub fn reference_mut(&mut self) -> &mut Reference {
        &mut self.reference
    }
    /// Settings.
    pub fn settings(&self) -> &NrSettings {
        &self.settings
    }
    /// Settings (mutable: alpha may be retuned between steps).
    pub fn settings_mut(&mut self) -> &mut NrSettings {
        &mut self.settings
    }
    /// Last prediction g.
    pub fn last_prediction(&self) -> &[f64] {
        &self.g
    }
    /// Last tracking error `r(t+T) - g`.
    pub fn last_error(&self) -> &[f64] {
        &self.e
    }

    /// One tick at time `t` (s; the reference's clock) with measured state `x` and the command
    /// applied so far `u_prev`; writes the new command to `u_out`.
    pub fn step(&mut self, t: f64, x: &[f64], u_prev: &[f64], u_out: &mut [f64]) -> StepStatus {
        let k = self.g.len();
        let m = self.du.len();
        if !x.iter().chain(u_prev).all(|v| v.is_finite()) || !t.is_finite() {
            self.hold(u_prev, u_out);
            return StepStatus::NonFinite;
        }
        self.predictor
            .predict(x, u_prev, &mut self.g, &mut self.jac);
        self.reference
            .eval(t + self.predictor.horizon_s(), &mut self.e);
        for i in 0..k {
            self.e[i] -= self.g[i];
        }
        if !self.e.iter().chain(&self.jac).all(|v| v.is_finite()) {
            self.hold(u_prev, u_out);
            return StepStatus::NonFinite;
        }
        let mut status = StepStatus::Converged;
        if !self.solve() {
            status = StepStatus::SingularJacobian;
            if !self.damped_solve() {
                self.hold(u_prev, u_out);
                return StepStatus::SingularJacobian;
            }
        }
        let s = &self.settings;
        let gain = s.dt * s.alpha;
        let mut saturated = false;
        for j in 0..m {
            let v = u_prev[j] + gain * self.du[j];
            let c = s.input_box.clip(j, v);
            saturated |= c != v;
            u_out[j] = c;
        }
        if saturated && status == StepStatus::Converged {
            status = StepStatus::Saturated;
        }
        status
    }

    /// The previous command (the safe zero where it is not finite), inside the box.
    fn hold(&self, u_prev: &[f64], u_out: &mut [f64]) {
        u_out.copy_from_slice(u_prev);
        self.settings.input_box.sanitize(u_out);
    }

    /// Square, well-conditioned J: du = J^-1 e.
    fn solve(&mut self) -> bool {
        let k = self.g.len();
        let m = self.du.len();
        if k != m {
            return false;
        }
        self.work[..k * k].copy_from_slice(&self.jac);
        self.rhs[..k].copy_from_slice(&self.e);
        match lu_solve_in_place(&mut self.work[..k * k], &mut self.rhs[..k], k) {
            Some(ratio) if ratio >= self.settings.min_pivot_ratio => {
                self.du.copy_from_slice(&self.rhs[..m]);
                true
            }
            _ => false,
        }
    }

    /// Damped least squares: du = J^T (J J^T + l^2 I)^-1 e (k <= m) or
    /// (J^T J + l^2 I)^-1 J^T e (k > m).
    fn damped_solve(&mut self) -> bool {
        let k = self.g.len();
        let m = self.du.len();
        let j = &self.jac;
        let tr: f64 = j.iter().map(|v| v * v).sum();
        let lambda2 = (self.settings.damping.powi(2) * tr / k as f64).max(1e-300);
        if k <= m {
            for a in 0..k {
                for b in 0..k {
                    let mut acc: f64 = (0..m).map(|c| j[a * m + c] * j[b * m + c]).sum();
                    if a == b {
                        acc += lambda2;
                    }
                    self.work[a * k + b] = acc;
                }
            }
            self.rhs[..k].copy_from_slice(&self.e);
            if !cholesky_solve_in_place(&mut self.work[..k * k], &mut self.rhs[..k], k) {
                return false;
            }
            for c in 0..m {
                self.du[c] = (0..k).map(|a| j[a * m + c] * self.rhs[a]).sum();
            }
        } else {
            for a in 0..m {
                for b in 0..m {
                    let mut acc: f64 = (0..k).map(|r| j[r * m + a] * j[r * m + b]).sum();
                    if a == b {
                        acc += lambda2;
                    }
                    self.work[a * m + b] = acc;
                }
                self.rhs[a] = (0..k).map(|r| j[r * m + a] * self.e[r]).sum();
            }
            if !cholesky_solve_in_place(&mut self.work[..m * m], &mut self.rhs[..m], m) {
                return false;
            }
            self.du.copy_from_slice(&self.rhs[..m]);
        }
        self.du.iter().all(|v| v.is_finite())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::{DiffDrive, VanDerPol};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn settings(m: usize, lim: f64) -> NrSettings {
        NrSettings {
            alpha: 20.0,
            dt: 0.01,
            input_box: InputBox::new(vec![-lim; m], vec![lim; m]),
            damping: 1e-3,
            min_pivot_ratio: 1e-8,
        }
    }

    /// A random but fixed model over a basis, for derivative checks.
    fn random_model(basis: &[&str], states: &[&str], inputs: &[&str], seed: u64) -> KoopmanModel {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let nn = basis.len();
        let m = inputs.len();
        let a = nalgebra::DMatrix::from_fn(nn, nn, |i, j| {
            (if i == j { 0.98 } else { 0.0 }) + rng.random_range(-0.05..0.05)
        });
        let b = nalgebra::DMatrix::from_fn(nn, m, |_, _| rng.random_range(-0.1..0.1));
        let own = |v: &[&str]| v.iter().map(|x| x.to_string()).collect::<Vec<_>>();
        KoopmanModel {
            a,
            b,
            dt: 0.01,
            states: own(states),
            inputs: own(inputs),
            basis: own(basis),
            stats: crate::koopman::FitStats {
                snapshots: 0,
                residual_rms: vec![0.0; nn],
                condition_number: 1.0,
                rank: nn + m,
                spectral_radius: 1.0,
            },
        }
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig {
            cases: 256,
            rng_seed: proptest::test_runner::RngSeed::Fixed(0x6B6E72),
            failure_persistence: None,
            ..proptest::prelude::ProptestConfig::default()
        })]
        /// Closed-form dg/du of the Koopman predictor equals central finite differences of g,
        /// for an input-dependent basis and for lifted, basis-matched and nonlinear outputs.
        #[test]
        fn koopman_jacobian_matches_finite_differences(
            x in proptest::collection::vec(-2.0f64..2.0, 3),
            u in proptest::collection::vec(-3.0f64..3.0, 2),
            seed in 0u64..1000,
        ) {
            let basis = ["x", "y", "theta", "wL*sin(theta)", "wL*cos(theta)", "wR*sin(theta)", "wR*cos(theta)", "wL*wR"];
            let model = random_model(&basis, &["x", "y", "theta"], &["wL", "wR"], seed);
            let outputs: Vec<String> = ["x", "y", "x^2 + sin(theta)*y"].iter().map(|s| s.to_string()).collect();
            let mut p = KoopmanPredictor::new(&model, &outputs, 0.2, HorizonVariant::Discrete).unwrap();
            let (mut g, mut jac) = ([0.0; 3], [0.0; 6]);
            p.predict(&x, &u, &mut g, &mut jac);
            let h = 1e-6;
            for j in 0..2 {
                let (mut up, mut um) = (u.clone(), u.clone());
                up[j] += h;
                um[j] -= h;
                let (mut gp, mut gm, mut scratch) = ([0.0; 3], [0.0; 3], [0.0; 6]);
                p.predict(&x, &up, &mut gp, &mut scratch);
                p.predict(&x, &um, &mut gm, &mut scratch);
                for i in 0..3 {
                    let fd = (gp[i] - gm[i]) / (2.0 * h);
                    proptest::prop_assert!((fd - jac[i * 2 + j]).abs() <= 1e-6 * (1.0 + fd.abs()),
                        "output {} input {}: closed form {} vs fd {}", i, j, jac[i * 2 + j], fd);
                }
            }
        }
    }

    /// The side-by-side look-aheads of the finite differences are the sequential ones: each
    /// `(g(u + delta e_j) - g(u)) / delta` from one RK4 look-ahead after the other, bit for bit.
    #[test]
    fn finite_differences_side_by_side_are_the_sequential_ones() {
        let plant: Arc<dyn Plant> = Arc::new(DiffDrive::default());
        let states = ["x", "y", "theta"];
        let out = Program::compile(&["x", "y*theta"], &states, &states).unwrap();
        let mut pred = TrueModelPredictor::new(
            plant.clone(),
            out.clone(),
            0.5,
            0.01,
            Derivative::FiniteDifference,
        );
        let (x, u) = ([0.3, 2.0, 0.7], [1.5, -2.5]);
        let (mut g, mut jac) = ([0.0; 2], [0.0; 4]);
        pred.predict(&x, &u, &mut g, &mut jac);
        let ahead = |u: &[f64]| {
            let (mut xs, mut rk, mut y) = (x.to_vec(), Rk4::new(3), [0.0; 2]);
            for _ in 0..50 {
                rk.step(&mut xs, 0.01, |s, ds| plant.f(s, u, ds));
            }
            out.eval(&xs, &mut y);
            y
        };
        let g0 = ahead(&u);
        assert_eq!(g, g0);
        for j in 0..2 {
            let delta = 1e-7 * u[j].abs().max(1.0);
            let mut up = u;
            up[j] += delta;
            let gj = ahead(&up);
            for i in 0..2 {
                assert_eq!(
                    jac[i * 2 + j].to_bits(),
                    ((gj[i] - g0[i]) / delta).to_bits()
                );
            }
        }
    }

    /// The sensitivity look-ahead with stack scratch for the small shapes is the general one,
    /// bit for bit, for each built-in plant (shapes (2, 1), (4, 1), (3, 2)).
    #[test]
    fn fixed_size_sensitivity_is_the_general_one() {
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        let plants: [Arc<dyn Plant>; 3] = [
            Arc::new(VanDerPol::default()),
            Arc::new(crate::plant::OverheadCrane::default()),
            Arc::new(DiffDrive::default()),
        ];
        for plant in plants {
            let (n, m) = (plant.n_states(), plant.n_inputs());
            let names: Vec<&str> = plant.state_names().iter().map(String::as_str).collect();
            let out = Program::compile(&names[..1], &names, &names).unwrap();
            let mut p = TrueModelPredictor::new(plant, out, 0.3, 0.01, Derivative::Sensitivity);
            for _ in 0..20 {
                let x: Vec<f64> = (0..n).map(|_| rng.random_range(-1.5..1.5)).collect();
                let u: Vec<f64> = (0..m).map(|_| rng.random_range(-5.0..5.0)).collect();
                let (mut g, mut jac) = (vec![0.0; 1], vec![0.0; m]);
                p.predict(&x, &u, &mut g, &mut jac);
                let fixed = p.aug.clone();
                p.sensitivity_any(&x, &u);
                let bits = |v: &[f64]| v.iter().map(|a| a.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&fixed), bits(&p.aug), "n = {n}, m = {m}");
                assert!(fixed[n..].iter().any(|s| *s != 0.0));
            }
        }
    }

    #[test]
    fn finite_difference_and_sensitivity_agree() {
        let plant: Arc<dyn Plant> = Arc::new(VanDerPol::default());
        let out = Program::compile(&["x1", "x1*x2"], &["x1", "x2"], &["x1", "x2"]).unwrap();
        let mut fd = TrueModelPredictor::new(
            plant.clone(),
            out.clone(),
            0.15,
            0.01,
            Derivative::FiniteDifference,
        );
        let mut se = TrueModelPredictor::new(plant, out, 0.15, 0.01, Derivative::Sensitivity);
        let (mut g1, mut g2, mut j1, mut j2) = ([0.0; 2], [0.0; 2], [0.0; 2], [0.0; 2]);
        fd.predict(&[0.4, -0.3], &[1.5], &mut g1, &mut j1);
        se.predict(&[0.4, -0.3], &[1.5], &mut g2, &mut j2);
        assert_eq!(g1, g2);
        for i in 0..2 {
            assert!((j1[i] - j2[i]).abs() < 1e-6, "{j1:?} {j2:?}");
        }
    }

    #[test]
    fn car_jacobian_is_singular_at_rest_and_step_degrades_gracefully() {
        let plant: Arc<dyn Plant> = Arc::new(DiffDrive::default());
        let out =
            Program::compile(&["x", "y"], &["x", "y", "theta"], &["x", "y", "theta"]).unwrap();
        let pred = TrueModelPredictor::new(plant, out, 0.5, 0.01, Derivative::Sensitivity);
        let r = Reference::Setpoint(vec![1.0, 3.5]);
        let mut c = NrController::new(pred, r, settings(2, 10.0)).unwrap();
        let mut u = [0.0; 2];
        let st = c.step(0.0, &[0.0, 3.0, 0.0], &[0.0, 0.0], &mut u);
        assert_eq!(st, StepStatus::SingularJacobian);
        assert!(u.iter().all(|v| v.is_finite()));
        assert!(u[0] > 0.0 && u[1] > 0.0, "drives forward: {u:?}");
    }

    #[test]
    fn non_finite_state_holds_previous_command() {
        let plant: Arc<dyn Plant> = Arc::new(VanDerPol::default());
        let out = Program::compile(&["x1"], &["x1", "x2"], &["x1", "x2"]).unwrap();
        let pred = TrueModelPredictor::new(plant, out, 0.15, 0.01, Derivative::FiniteDifference);
        let mut c =
            NrController::new(pred, Reference::Setpoint(vec![0.5]), settings(1, 2.0)).unwrap();
        let mut u = [0.0];
        assert_eq!(
            c.step(0.0, &[f64::NAN, 0.0], &[1.0], &mut u),
            StepStatus::NonFinite
        );
        assert_eq!(u, [1.0]);
        assert_eq!(
            c.step(0.0, &[0.0, 0.0], &[f64::INFINITY], &mut u),
            StepStatus::NonFinite
        );
        assert_eq!(u, [0.0]);
        assert_eq!(
            c.step(0.0, &[0.0, 0.0], &[5.0], &mut u),
            StepStatus::Saturated
        );
        assert!(u[0] <= 2.0);
    }
}
