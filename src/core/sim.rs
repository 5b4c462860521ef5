//! Offline closed-loop simulation with the paper's protocol.
//!
//! One run of KNR: collect `trials` trajectories of `trial_s` seconds from random initial states
//! in the trial box, with a fresh uniform random input in the data box at every step (`dt` =
//! the control period), fit the Koopman model, then close the loop from the configured initial
//! state for `tf` seconds. One run of NR skips identification and predicts with the true plant.
//! The plant is integrated with RK4 (`plant.substeps` per period), the command computed at `t_k`
//! is held over `[t_k, t_k + dt)`.
//!
//! Randomness comes only from the seed: run `i` of a batch uses `ChaCha8(seed, stream i)`, so the
//! same seed gives the same numbers bit for bit. Nothing here reads a clock; callers time runs.

use crate::config::Config;
use crate::expr::Program;
use crate::koopman::{self, Basis, Dataset, FitSettings, KoopmanError, KoopmanModel};
use crate::newton::{
    KoopmanPredictor, NrController, NrSettings, Predictor, StepStatus, TrueModelPredictor,
};
use crate::plant::{Plant, Rk4};
use crate::reference::Reference;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::sync::Arc;

/// Which controller.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// Classical model-based NR.
    Nr,
    /// Koopman NR.
    Knr,
}

impl Method {
    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Method::Nr => "nr",
            Method::Knr => "knr",
        }
    }
}

/// Errors of a simulation.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The config has no reference expressions.
    #[error("{0}: controller.reference is required for offline simulation")]
    NoReference(String),
    /// Identification failed.
    #[error("identification: {0}")]
    Koopman(#[from] KoopmanError),
    /// Controller construction failed.
    #[error("controller: {0}")]
    Controller(String),
}

/// Recorded closed-loop signals, row-major per sample.
#[derive(Clone, Debug, Default)]
pub struct Trace {
    /// Sample times (s).
    pub t: Vec<f64>,
    /// States, n per sample.
    pub x: Vec<f64>,
    /// Outputs, k per sample.
    pub y: Vec<f64>,
    /// Reference, k per sample.
    pub r: Vec<f64>,
    /// Command applied from this sample on, m per sample.
    pub u: Vec<f64>,
    /// n, k, m.
    pub dims: (usize, usize, usize),
}

/// Result of one run.
#[derive(Clone, Debug)]
pub struct RunOutput {
    /// Method.
    pub method: Method,
    /// MSE over the whole run (infinite if the state diverged).
    pub mse: f64,
    /// MSE over t >= settle_s.
    pub mse_settled: f64,
    /// Whether the state became non-finite.
    pub diverged: bool,
    /// Count of each step status (converged, saturated, singular, non-finite).
    pub status_counts: [usize; 4],
    /// The signals.
    pub trace: Trace,
    /// The identified model (KNR).
    pub model: Option<KoopmanModel>,
}

/// RNG for run `run` of a batch with base `seed`.
pub fn run_rng(seed: u64, run: usize) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(run as u64);
    rng
}

/// The paper's data collection: `trials` x `trial_s` from random initial states, random input
/// at every step. The draws are made in the order of one trial after the other (initial state,
/// then each step's input); the trials are then integrated side by side ([`Plant::f_batch`]), which
/// gives the same data as integrating them one after the other, faster.
pub fn collect_trials(cfg: &Config, plant: &dyn Plant, rng: &mut ChaCha8Rng) -> Dataset {
    let (n, m) = (cfg.plant.n(), cfg.plant.m());
    let k = &cfg.koopman;
    let dt = cfg.controller.dt();
    let steps = (k.trial_s / dt).round().max(1.0) as usize;
    let trials = k.trials;
    let mut x0 = vec![0.0; trials * n];
    let mut us = vec![0.0; trials * steps * m];
    for (x, u) in x0.chunks_exact_mut(n).zip(us.chunks_exact_mut(steps * m)) {
        for (i, xi) in x.iter_mut().enumerate() {
            *xi = uniform(rng, k.trial_x_min[i], k.trial_x_max[i]);
        }
        for uj in u.chunks_exact_mut(m) {
            for (j, v) in uj.iter_mut().enumerate() {
                *v = uniform(rng, k.explore_u_min[j], k.explore_u_max[j]);
            }
        }
    }
    // states after each step: trial b, step s at (b * steps + s) * n
    let mut after = vec![0.0; trials * steps * n];
    let mut ys = x0.clone();
    let mut rk = Rk4::new(n * trials);
    let substeps = cfg.plant.substeps.max(1);
    let h = dt / substeps as f64;
    // this step's input of each trial, side by side
    let mut u_now = vec![0.0; trials * m];
    for s in 0..steps {
        for (b, u) in u_now.chunks_exact_mut(m).enumerate() {
            u.copy_from_slice(&us[(b * steps + s) * m..][..m]);
        }
        for _ in 0..substeps {
            rk.step(&mut ys, h, |y, dy| plant.f_batch(y, &u_now, dy));
        }
        for (b, y) in ys.chunks_exact(n).enumerate() {
            after[(b * steps + s) * n..][..n].copy_from_slice(y);
        }
    }
    let mut data = Dataset::new(n, m);
    for b in 0..trials {
        data.begin_segment(&x0[b * n..][..n]);
        for s in 0..steps {
            data.push(
                &us[(b * steps + s) * m..][..m],
                &after[(b * steps + s) * n..][..n],
            );
        }
    }
    data
}

fn uniform(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    if hi > lo {
        rng.random_range(lo..hi)
    } else {
        lo
    }
}

/// What every run of a batch shares: the plant and the compiled expressions (the outputs,
/// the reference, the basis). Compiled once per batch, as a numpy baseline sets up once.
pub struct Setup {
    /// The plant.
    pub plant: Arc<dyn Plant>,
    outputs: Program,
    reference: Reference,
    /// KNR's.
    basis: Option<Basis>,
}

impl Setup {
    /// Builds the plant and compiles the expressions of `cfg` that `method` uses.
    pub fn new(cfg: &Config, method: Method) -> Result<Self, SimError> {
        let basis = match method {
            Method::Nr => None,
            Method::Knr => Some(Basis::new(
                &cfg.koopman.basis,
                &cfg.plant.states,
                &cfg.plant.inputs,
            )?),
        };
        Ok(Self {
            plant: cfg.plant.build(),
            outputs: output_program(cfg)?,
            reference: reference(cfg)?,
            basis,
        })
    }
}

/// Collect trial data and fit the model.
pub fn identify(
    cfg: &Config,
    plant: &dyn Plant,
    rng: &mut ChaCha8Rng,
) -> Result<KoopmanModel, SimError> {
    let basis = Basis::new(&cfg.koopman.basis, &cfg.plant.states, &cfg.plant.inputs)?;
    identify_with(cfg, plant, &basis, rng)
}

/// [`identify`] with the basis compiled.
fn identify_with(
    cfg: &Config,
    plant: &dyn Plant,
    basis: &Basis,
    rng: &mut ChaCha8Rng,
) -> Result<KoopmanModel, SimError> {
    let data = collect_trials(cfg, plant, rng);
    Ok(koopman::fit(
        basis,
        &data,
        cfg.controller.dt(),
        &cfg.plant.states,
        &cfg.plant.inputs,
        &FitSettings {
            ridge: cfg.koopman.ridge,
        },
    )?)
}

fn reference(cfg: &Config) -> Result<Reference, SimError> {
    let srcs = cfg
        .controller
        .reference
        .as_ref()
        .ok_or_else(|| SimError::NoReference(cfg.source.display().to_string()))?;
    Reference::from_exprs(srcs).map_err(|e| SimError::Controller(e.to_string()))
}

fn output_program(cfg: &Config) -> Result<Program, SimError> {
    let states: Vec<&str> = cfg.plant.states.iter().map(String::as_str).collect();
    let srcs: Vec<&str> = cfg.controller.outputs.iter().map(String::as_str).collect();
    Program::compile(&srcs, &states, &states).map_err(|e| SimError::Controller(e.to_string()))
}

/// The model-based NR controller for a config.
pub fn nr_controller(
    cfg: &Config,
    plant: Arc<dyn Plant>,
) -> Result<NrController<TrueModelPredictor>, SimError> {
    nr_controller_with(cfg, plant, output_program(cfg)?, reference(cfg)?)
}

fn nr_controller_with(
    cfg: &Config,
    plant: Arc<dyn Plant>,
    outputs: Program,
    reference: Reference,
) -> Result<NrController<TrueModelPredictor>, SimError> {
    let pred = TrueModelPredictor::new(
        plant,
        outputs,
        cfg.controller.horizon_s,
        cfg.controller.dt(),
        cfg.controller.nr_derivative,
    );
    NrController::new(pred, reference, NrSettings::from_config(&cfg.controller))
        .map_err(SimError::Controller)
}

/// The KNR controller for a config and a model.
pub fn knr_controller(
    cfg: &Config,
    model: &KoopmanModel,
) -> Result<NrController<KoopmanPredictor>, SimError> {
    let basis = Basis::new(&model.basis, &model.states, &model.inputs)?;
    knr_controller_with(cfg, model, basis, reference(cfg)?)
}

fn knr_controller_with(
    cfg: &Config,
    model: &KoopmanModel,
    basis: Basis,
    reference: Reference,
) -> Result<NrController<KoopmanPredictor>, SimError> {
    let pred = KoopmanPredictor::with_basis(
        model,
        basis,
        &cfg.controller.outputs,
        cfg.controller.horizon_s,
        cfg.koopman.variant,
    )?;
    NrController::new(pred, reference, NrSettings::from_config(&cfg.controller))
        .map_err(SimError::Controller)
}

/// Close the loop from the configured initial state for `sim.tf_s`, its signals recorded in
/// the output's trace if `record` (a batch keeps the first run's only).
fn closed_loop<P: Predictor>(
    cfg: &Config,
    setup: &Setup,
    controller: &mut NrController<P>,
    method: Method,
    record: bool,
) -> Result<RunOutput, SimError> {
    let (n, m) = (cfg.plant.n(), cfg.plant.m());
    let (outputs, reference, plant) = (&setup.outputs, &setup.reference, &*setup.plant);
    let k = outputs.n_outputs();
    let dt = cfg.controller.dt();
    let steps = (cfg.sim.tf_s / dt).round() as usize;
    let cap = if record { steps } else { 0 };
    let mut trace = Trace {
        t: Vec::with_capacity(cap),
        x: Vec::with_capacity(cap * n),
        y: Vec::with_capacity(cap * k),
        r: Vec::with_capacity(cap * k),
        u: Vec::with_capacity(cap * m),
        dims: (n, k, m),
    };
    let mut samples = 0usize;
    let mut x = cfg.plant.initial_state.clone();
    let mut u = vec![0.0; m];
    controller.settings().input_box.safe_zero(&mut u);
    let mut u_new = vec![0.0; m];
    let mut y = vec![0.0; k];
    let mut r = vec![0.0; k];
    let mut rk = Rk4::new(n);
    let mut counts = [0usize; 4];
    let (mut sum, mut sum_settled, mut n_settled) = (0.0, 0.0, 0usize);
    let mut diverged = false;
    for step in 0..steps {
        let t = step as f64 * dt;
        outputs.eval(&x, &mut y);
        reference.eval(t, &mut r);
        let err: f64 = y.iter().zip(&r).map(|(a, b)| (a - b) * (a - b)).sum();
        if !err.is_finite() {
            diverged = true;
            break;
        }
        sum += err;
        if t >= cfg.controller.settle_s - 1e-9 {
            sum_settled += err;
            n_settled += 1;
        }
        let status = controller.step(t, &x, &u, &mut u_new);
        counts[match status {
            StepStatus::Converged => 0,
            StepStatus::Saturated => 1,
            StepStatus::SingularJacobian => 2,
            StepStatus::NonFinite => 3,
        }] += 1;
        u.copy_from_slice(&u_new);
        samples += 1;
        if record {
            trace.t.push(t);
            trace.x.extend_from_slice(&x);
            trace.y.extend_from_slice(&y);
            trace.r.extend_from_slice(&r);
            trace.u.extend_from_slice(&u);
        }
        rk.advance(plant, &mut x, &u, dt, cfg.plant.substeps);
    }
    let (mse, mse_settled) = if diverged {
        (f64::INFINITY, f64::INFINITY)
    } else {
        (
            sum / samples.max(1) as f64,
            if n_settled > 0 {
                sum_settled / n_settled as f64
            } else {
                f64::NAN
            },
        )
    };
    Ok(RunOutput {
        method,
        mse,
        mse_settled,
        diverged,
        status_counts: counts,
        trace,
        model: None,
    })
}

/// One complete run (identification included for KNR), seeded, its signals recorded.
pub fn run(cfg: &Config, method: Method, rng: &mut ChaCha8Rng) -> Result<RunOutput, SimError> {
    run_with(cfg, &Setup::new(cfg, method)?, method, rng, true)
}

/// [`run`] with the setup made (for `method`), the signals recorded only if `record`.
pub fn run_with(
    cfg: &Config,
    setup: &Setup,
    method: Method,
    rng: &mut ChaCha8Rng,
    record: bool,
) -> Result<RunOutput, SimError> {
    let reference = setup.reference.clone();
    match method {
        Method::Nr => {
            let (plant, outputs) = (setup.plant.clone(), setup.outputs.clone());
            let mut c = nr_controller_with(cfg, plant, outputs, reference)?;
            closed_loop(cfg, setup, &mut c, method, record)
        }
        Method::Knr => {
            let basis = setup.basis.as_ref().ok_or_else(|| {
                SimError::Controller("the setup was made for NR, without a basis".into())
            })?;
            let model = identify_with(cfg, &*setup.plant, basis, rng)?;
            let basis = basis.clone();
            let mut c = knr_controller_with(cfg, &model, basis, reference)?;
            let mut out = closed_loop(cfg, setup, &mut c, method, record)?;
            out.model = Some(model);
            Ok(out)
        }
    }
}

/// Mean, min and max of a batch of MSEs.
pub fn mse_stats(values: &[f64]) -> (f64, f64, f64) {
    let mean = values.iter().sum::<f64>() / values.len().max(1) as f64;
    let min = values.iter().cloned().fold(f64::INFINITY, f64::min);
    let max = values.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    (mean, min, max)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    const LINEAR: &str = r#"
/**:
  ros__parameters:
    plant:
      model: ode
      states: [x1, x2]
      inputs: [u1]
      dynamics: ["x2", "-2*x1 - 0.5*x2 + u1"]
      initial_state: [0.0, 0.0]
      substeps: 4
    controller:
      horizon_s: 0.15
      outputs: ["x1"]
      reference: ["0.5*sin(t)"]
      u_min: [-50.0]
      u_max: [50.0]
    koopman:
      basis: ["x1", "x2"]
      ridge: 0.0
      explore_u_min: [-2.0]
      explore_u_max: [2.0]
    sim:
      tf_s: 10.0
"#;

    /// On a linear plant the Koopman model with basis = states is exact (up to the RK4
    /// discretisation, which the data and the NR look-ahead share), so KNR must equal NR.
    #[test]
    fn knr_equals_nr_on_a_linear_plant() {
        let cfg = Config::from_str(LINEAR, Path::new("linear.yaml")).unwrap();
        let nr = run(&cfg, Method::Nr, &mut run_rng(1, 0)).unwrap();
        let knr = run(&cfg, Method::Knr, &mut run_rng(1, 0)).unwrap();
        let mut max_du: f64 = 0.0;
        for (a, b) in nr.trace.u.iter().zip(&knr.trace.u) {
            max_du = max_du.max((a - b).abs());
        }
        assert!(max_du < 1e-5, "inputs differ by {max_du}");
        assert!(
            (nr.mse - knr.mse).abs() <= 1e-6 * nr.mse,
            "{} vs {}",
            nr.mse,
            knr.mse
        );
        assert!(nr.mse < 1e-2);
    }

    #[test]
    fn same_seed_same_numbers() {
        let cfg = Config::from_str(LINEAR, Path::new("linear.yaml")).unwrap();
        let a = run(&cfg, Method::Knr, &mut run_rng(5, 2)).unwrap();
        let b = run(&cfg, Method::Knr, &mut run_rng(5, 2)).unwrap();
        let c = run(&cfg, Method::Knr, &mut run_rng(5, 3)).unwrap();
        assert_eq!(a.mse.to_bits(), b.mse.to_bits());
        assert_eq!(a.model.as_ref().unwrap().a, b.model.as_ref().unwrap().a);
        assert_ne!(a.model.unwrap().a, c.model.unwrap().a);
    }

    /// The trials integrated side by side give the data of integrating them one after the
    /// other, bit for bit, from the same draws (initial state, then each step's input).
    #[test]
    fn side_by_side_trials_are_the_sequential_ones() {
        for name in ["van_der_pol", "overhead_crane", "diff_drive"] {
            let path = format!("{}/config/{name}.yaml", env!("CARGO_MANIFEST_DIR"));
            let cfg = Config::load(Path::new(&path)).unwrap();
            let plant = cfg.plant.build();
            let got = collect_trials(&cfg, &*plant, &mut run_rng(3, 1));
            let (n, m, k) = (cfg.plant.n(), cfg.plant.m(), &cfg.koopman);
            let dt = cfg.controller.dt();
            let steps = (k.trial_s / dt).round() as usize;
            let (mut rng, mut want) = (run_rng(3, 1), Dataset::new(n, m));
            let mut rk = Rk4::new(n);
            for _ in 0..k.trials {
                let mut x: Vec<f64> = (0..n)
                    .map(|i| uniform(&mut rng, k.trial_x_min[i], k.trial_x_max[i]))
                    .collect();
                want.begin_segment(&x);
                for _ in 0..steps {
                    let u: Vec<f64> = (0..m)
                        .map(|j| uniform(&mut rng, k.explore_u_min[j], k.explore_u_max[j]))
                        .collect();
                    rk.advance(&*plant, &mut x, &u, dt, cfg.plant.substeps);
                    want.push(&u, &x);
                }
            }
            assert!(got == want, "{name}: the trials differ");
        }
    }
}
