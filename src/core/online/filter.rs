//! The state filter: an extended Kalman filter in `x` whose transition is the lifted model in
//! use, so that measurement noise does not reach the command at full strength
//! (`controller.state_filter: kalman`).
//!
//! **Why an EKF in `x` and not a linear Kalman filter on `z = phi(x)`.** The model is linear in
//! `z`, but `z` is not a free state: it is `phi(x, u)`, and the law lifts `x` afresh at every
//! step (`KoopmanPredictor`). A filter on `z` would carry N coordinates of which only the first
//! n are measured, would need a process noise for lifted coordinates nobody can state (what is
//! the noise of `x1^2*x2`?), and its estimate would leave the manifold `z = phi(x)`, so the
//! law would get an `x` that disagrees with the rest of its own `z`. In `x`, the model is the
//! transition `x+ = f(x, u) = C (A phi(x, u) + B u)` (`C = [I_n 0]`: the first n basis
//! functions are the states), its Jacobian `F = C A dphi/dx` comes from the basis' exact
//! symbolic derivatives (`expr::Program`), the state is measured directly (`H = [I 0]`), and the
//! noise levels are per state, in state units. It is also the smaller filter: 2n states with
//! the bias states below (n <= 4 for the shipped plants) against N (up to 9) and the same
//! biases.
//!
//! **One step per fresh state**, on the pairing's rules ([`PairingRules::gap`]): a sample
//! 0.5 to 1.5 model steps after the last one is predicted one step with the input the plant
//! held in between (the data pairing's time average of the commands, which is also what the
//! learner's snapshot pair holds) and corrected by the measurement; a closer sample only
//! corrects (it measures the same state again); a hole (> 1.5 steps), the first state, or
//! a numeric failure starts the filter again from the measurement, with `P = R + Q`.
//!
//! **A model swap keeps the estimate and its covariance**: both are in `x`, which every model
//! shares, and the new model only changes the transition from the next sample on. Resetting
//! `P` at each refit (once a second) would hand the law a few raw measurements every second.
//! A reset of the model (`~/reset_model`) drops the estimate with the model.
//!
//! **Bias states** (`controller.filter_bias_std` above 0, the default): the state is
//! `[x, b]`, `x+ = f(x, u) + b`, `b+ = b + w_b`. A model fitted to noisy data by least
//! squares is biased (the errors in its regressors, and in closed loop a command that depends
//! on the noise: measured on Van der Pol, the one-step input gain of x1 4.7x the noise-free
//! model's), and any model errs by a slowly varying offset along the reference; without them
//! the filter would follow that offset wherever it trusts the model more than the
//! measurement, so a random walk of small std takes it up
//! (`bias_states_find_a_constant_model_offset`; with the recursive learner's instrument,
//! measured on Van der Pol: 2.5e-6 with them, 5.8e-6 without). The law still gets `x` alone.
//!
//! **The learner keeps the measurements.** The estimates carry the model that made them: a
//! refit on them learns its predecessor (measured on Van der Pol: true MSE 6.3e-5 against
//! 3.0e-6; README "Measurement noise").
//!
//! The covariance update is Joseph's form, `P = (I-KH) P- (I-KH)^T + K R K^T`, which stays
//! symmetric positive semi-definite in floating point; `S = H P- H^T + R >= Q > 0`, so the
//! gain exists even with `R = 0` (then the state's gain is `I`: the filter passes the
//! measurement through).
//! Nothing here allocates after [`StateFilter::set_basis`].

use super::pairing::{Gap, PairingRules};
use crate::expr::Program;
use crate::koopman::{KoopmanError, KoopmanModel};
use crate::linalg::cholesky_solve_in_place;

/// The noise levels of one filter step (std, state units; one per state).
#[derive(Clone, Copy, Debug)]
pub struct Noise<'a> {
    /// Measurement noise std (`controller.filter_measurement_std`).
    pub measurement_std: &'a [f64],
    /// Process noise std per model step (`controller.filter_process_std`).
    pub process_std: &'a [f64],
    /// Random-walk std per step of the model's one-step bias (`controller.filter_bias_std`);
    /// all 0: no bias states.
    pub bias_std: &'a [f64],
}

/// What the filter did with the last measurement.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Update {
    /// Started from the measurement (first state, hole, no model, numeric failure).
    Initialised,
    /// Predicted one model step, then corrected.
    Predicted,
    /// Corrected only (a sample closer than half a step to the last).
    Corrected,
}

/// Counters of the filter (cumulative).
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct FilterStats {
    /// Measurements that were predicted and corrected.
    pub updates: u64,
    /// Starts from the measurement.
    pub initialisations: u64,
    /// Sum of the normalised innovation squared `e^T S^-1 e` over the updates (its mean is n
    /// for a filter whose noise levels fit the data).
    pub nis_sum: f64,
}

impl FilterStats {
    /// Mean normalised innovation squared per update (n when the noise levels are right).
    pub fn mean_nis(&self) -> Option<f64> {
        (self.updates > 0).then(|| self.nis_sum / self.updates as f64)
    }
}

/// The extended Kalman filter (see the module docs).
#[derive(Clone, Debug)]
pub struct StateFilter {
    n: usize,
    rules: PairingRules,
    /// `phi(x, u)` with `dphi/dx`, and its sources.
    lift: Option<Program>,
    lift_src: Vec<String>,
    /// Bias states: n, or 0 (`Noise::bias_std` all 0 when the filter started).
    nb: usize,
    /// The estimate `[x, bias]` (room for 2n), its time and covariance (`(n + nb)` squared,
    /// row-major).
    x: Vec<f64>,
    t: Option<f64>,
    p: Vec<f64>,
    /// Scratch: `[x, u]`, `z`, `dphi/dx` (N x n), F, P-, a product, S (n x n), a column, the
    /// innovation, K (`(n + nb)` x n).
    xu: Vec<f64>,
    z: Vec<f64>,
    dz: Vec<f64>,
    f: Vec<f64>,
    pm: Vec<f64>,
    tmp: Vec<f64>,
    s: Vec<f64>,
    col: Vec<f64>,
    e: Vec<f64>,
    k: Vec<f64>,
    /// Counters.
    pub stats: FilterStats,
}

impl StateFilter {
    /// A filter for n states and m inputs at model step `dt`, no basis yet.
    pub fn new(n: usize, m: usize, dt: f64) -> Self {
        Self {
            n,
            rules: PairingRules::new(dt),
            lift: None,
            lift_src: Vec::new(),
            nb: 0,
            x: vec![0.0; 2 * n],
            t: None,
            p: vec![0.0; 4 * n * n],
            xu: vec![0.0; n + m],
            z: Vec::new(),
            dz: Vec::new(),
            f: vec![0.0; 4 * n * n],
            pm: vec![0.0; 4 * n * n],
            tmp: vec![0.0; 4 * n * n],
            s: vec![0.0; n * n],
            col: vec![0.0; n],
            e: vec![0.0; n],
            k: vec![0.0; 2 * n * n],
            stats: FilterStats::default(),
        }
    }

    /// Compile the basis `functions` (over `states` then `inputs`) with its state Jacobian,
    /// unless it is the one in use. Allocates: call it when a model is installed, not in the
    /// tick.
    pub fn set_basis(
        &mut self,
        functions: &[String],
        states: &[String],
        inputs: &[String],
    ) -> Result<(), KoopmanError> {
        if self.lift.is_some() && self.lift_src == functions {
            return Ok(());
        }
        let vars: Vec<&str> = states.iter().chain(inputs).map(String::as_str).collect();
        let dx: Vec<&str> = states.iter().map(String::as_str).collect();
        let srcs: Vec<&str> = functions.iter().map(String::as_str).collect();
        self.lift = None;
        let program = Program::compile(&srcs, &vars, &dx)?;
        let big_n = program.n_outputs();
        self.z = vec![0.0; big_n];
        self.dz = vec![0.0; big_n * self.n];
        self.lift = Some(program);
        self.lift_src = functions.to_vec();
        Ok(())
    }

    /// Forget the estimate: the next measurement starts the filter again.
    pub fn reset(&mut self) {
        self.t = None;
    }

    /// The estimate of the state, if the filter has one.
    pub fn estimate(&self) -> Option<&[f64]> {
        self.t.map(|_| &self.x[..self.n])
    }

    /// The estimate of the model's one-step bias per state (zeros without bias states).
    pub fn bias(&self) -> &[f64] {
        &self.x[self.n..self.n + self.nb]
    }

    /// The error covariance of `[x, bias]` (`(n + nb)` squared, row-major).
    pub fn covariance(&self) -> &[f64] {
        let ns = self.n + self.nb;
        &self.p[..ns * ns]
    }

    /// The measurement `y` sampled at `t`; `u` is the input the plant held since the last
    /// sample. Returns what was done; the estimate is [`StateFilter::estimate`]. Never
    /// allocates.
    pub fn update(
        &mut self,
        model: &KoopmanModel,
        t: f64,
        y: &[f64],
        u: &[f64],
        noise: Noise,
    ) -> Update {
        let shape_ok = self.lift.is_some()
            && model.a.nrows() == self.z.len()
            && model.a.ncols() == self.z.len()
            && model.b.ncols() == u.len();
        let gap = match self.t {
            Some(t0) if shape_ok => self.rules.gap(t - t0),
            _ => Gap::Breaks,
        };
        let done = match gap {
            Gap::Breaks => None,
            Gap::TooClose => {
                self.pm.copy_from_slice(&self.p);
                self.correct(y, noise).then_some(Update::Corrected)
            }
            Gap::Continues => {
                self.predict(model, u, noise);
                self.t = Some(t);
                self.correct(y, noise).then_some(Update::Predicted)
            }
        };
        match done {
            Some(Update::Predicted) => {
                self.stats.updates += 1;
                Update::Predicted
            }
            Some(other) => other,
            None => {
                self.initialise(t, y, noise);
                Update::Initialised
            }
        }
    }

    /// Start from the measurement: `x = y`, `P = R + Q` (the error of a measurement, and no
    /// state is known better than the model can keep it); bias states (when `bias_std` has a
    /// level above 0) start at 0 with the variance of one step's model error.
    fn initialise(&mut self, t: f64, y: &[f64], noise: Noise) {
        let n = self.n;
        self.nb = if noise.bias_std.iter().any(|v| *v > 0.0) {
            n
        } else {
            0
        };
        let ns = n + self.nb;
        self.x.iter_mut().for_each(|v| *v = 0.0);
        self.x[..n].copy_from_slice(y);
        self.p.iter_mut().for_each(|v| *v = 0.0);
        for i in 0..n {
            self.p[i * ns + i] = var(noise.measurement_std[i]) + var(noise.process_std[i]);
        }
        for i in n..ns {
            self.p[i * ns + i] = var(noise.process_std[i - n]) + var(noise.bias_std[i - n]);
        }
        self.t = Some(t);
        self.stats.initialisations += 1;
    }

    /// `x- = C (A phi(x, u) + B u) + b`, `b- = b`; `P- = F P F^T + Q` with the Jacobian
    /// `F = [[C A dphi/dx, I], [0, I]]` (without bias states, its first block alone).
    fn predict(&mut self, model: &KoopmanModel, u: &[f64], noise: Noise) {
        let (n, nb) = (self.n, self.nb);
        let ns = n + nb;
        let big_n = self.z.len();
        let lift = self.lift.as_ref().expect("checked by update");
        self.xu[..n].copy_from_slice(&self.x[..n]);
        self.xu[n..].copy_from_slice(u);
        lift.eval_with_jacobian(&self.xu, &mut self.z, &mut self.dz);
        self.f.iter_mut().for_each(|v| *v = 0.0);
        for i in 0..n {
            let mut next = 0.0;
            for c in 0..big_n {
                next += model.a[(i, c)] * self.z[c];
            }
            for (j, uj) in u.iter().enumerate() {
                next += model.b[(i, j)] * uj;
            }
            self.x[i] = next + if nb > 0 { self.x[n + i] } else { 0.0 };
            for j in 0..n {
                let mut d = 0.0;
                for c in 0..big_n {
                    d += model.a[(i, c)] * self.dz[c * n + j];
                }
                self.f[i * ns + j] = d;
            }
        }
        for i in 0..nb {
            self.f[i * ns + n + i] = 1.0;
            self.f[(n + i) * ns + n + i] = 1.0;
        }
        // P- = F P F^T + Q, through tmp = F P
        let (f, p) = (&self.f, &self.p);
        for i in 0..ns {
            for j in 0..ns {
                self.tmp[i * ns + j] = (0..ns).map(|c| f[i * ns + c] * p[c * ns + j]).sum();
            }
        }
        for i in 0..ns {
            for j in 0..ns {
                self.pm[i * ns + j] = (0..ns).map(|c| self.tmp[i * ns + c] * f[j * ns + c]).sum();
            }
            self.pm[i * ns + i] += if i < n {
                var(noise.process_std[i])
            } else {
                var(noise.bias_std[i - n])
            };
        }
    }

    /// The correction by `y` (which measures the first n states) from `P-` (`pm`):
    /// `K = P- H^T S^-1`, `S = H P- H^T + R`, Joseph's form for `P`. False if the numbers
    /// failed.
    fn correct(&mut self, y: &[f64], noise: Noise) -> bool {
        let (n, nb) = (self.n, self.nb);
        let ns = n + nb;
        // K's row i solves S k = (P- H^T)[i, :] = P-[i, 0..n] (S symmetric)
        for i in 0..ns {
            self.fill_s(noise);
            self.col.copy_from_slice(&self.pm[i * ns..i * ns + n]);
            if !cholesky_solve_in_place(&mut self.s, &mut self.col, n) {
                return false;
            }
            self.k[i * n..(i + 1) * n].copy_from_slice(&self.col);
        }
        // the innovation e = y - x-, its NIS e^T S^-1 e, and x = x- + K e
        for c in 0..n {
            self.e[c] = y[c] - self.x[c];
            self.col[c] = self.e[c];
        }
        self.fill_s(noise);
        if !cholesky_solve_in_place(&mut self.s, &mut self.col, n) {
            return false;
        }
        let nis: f64 = (0..n).map(|c| self.e[c] * self.col[c]).sum();
        for i in 0..ns {
            self.x[i] += (0..n).map(|c| self.k[i * n + c] * self.e[c]).sum::<f64>();
        }
        self.stats.nis_sum += nis;
        self.joseph(noise);
        self.x.iter().chain(&self.p).all(|v| v.is_finite())
    }

    /// `S = H P- H^T + R` (n x n) into `s`.
    fn fill_s(&mut self, noise: Noise) {
        let (n, ns) = (self.n, self.n + self.nb);
        for i in 0..n {
            for j in 0..n {
                self.s[i * n + j] = self.pm[i * ns + j];
            }
            self.s[i * n + i] += var(noise.measurement_std[i]);
        }
    }

    /// `P = (I-KH) P- (I-KH)^T + K R K^T`, through `f = I - KH` and `tmp = (I-KH) P-`.
    fn joseph(&mut self, noise: Noise) {
        let (n, ns) = (self.n, self.n + self.nb);
        for i in 0..ns {
            for j in 0..ns {
                let id = if i == j { 1.0 } else { 0.0 };
                let kh = if j < n { self.k[i * n + j] } else { 0.0 };
                self.f[i * ns + j] = id - kh;
            }
        }
        for i in 0..ns {
            for j in 0..ns {
                self.tmp[i * ns + j] = (0..ns)
                    .map(|c| self.f[i * ns + c] * self.pm[c * ns + j])
                    .sum();
            }
        }
        for i in 0..ns {
            for j in 0..ns {
                let mut v: f64 = (0..ns)
                    .map(|c| self.tmp[i * ns + c] * self.f[j * ns + c])
                    .sum();
                v += (0..n)
                    .map(|c| self.k[i * n + c] * var(noise.measurement_std[c]) * self.k[j * n + c])
                    .sum::<f64>();
                self.p[i * ns + j] = v;
            }
        }
        // symmetric to rounding
        for i in 0..ns {
            for j in 0..i {
                let v = 0.5 * (self.p[i * ns + j] + self.p[j * ns + i]);
                self.p[i * ns + j] = v;
                self.p[j * ns + i] = v;
            }
        }
    }
}

/// A variance from a std.
fn var(std: f64) -> f64 {
    std * std
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::koopman::FitStats;
    use nalgebra::DMatrix;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn names(v: &[&str]) -> Vec<String> {
        v.iter().map(|s| s.to_string()).collect()
    }

    fn model(basis: &[&str], a: DMatrix<f64>, b: DMatrix<f64>) -> KoopmanModel {
        let big_n = a.nrows();
        KoopmanModel {
            a,
            b,
            dt: 0.01,
            states: names(&["x1", "x2"]),
            inputs: names(&["u1"]),
            basis: names(basis),
            stats: FitStats {
                snapshots: 0,
                residual_rms: vec![0.0; big_n],
                condition_number: 1.0,
                rank: big_n,
                spectral_radius: 1.0,
            },
        }
    }

    fn filter_for(m: &KoopmanModel) -> StateFilter {
        let mut f = StateFilter::new(2, 1, 0.01);
        f.set_basis(&m.basis, &m.states, &m.inputs).unwrap();
        f
    }

    /// A standard normal draw (Box-Muller).
    fn normal(rng: &mut ChaCha8Rng) -> f64 {
        let u1: f64 = rng.random_range(f64::MIN_POSITIVE..1.0);
        let u2: f64 = rng.random_range(0.0..1.0);
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    /// The filtered error covariance of the steady-state Kalman filter of `x+ = A x + B u + w`,
    /// `y = x + v`, by iterating the Riccati recursion to its fixed point (nalgebra inverses,
    /// independent of the filter's in-place kernels).
    fn riccati(a: &DMatrix<f64>, q: &DMatrix<f64>, r: &DMatrix<f64>) -> DMatrix<f64> {
        let mut p = r.clone();
        for _ in 0..20_000 {
            let pm = a * &p * a.transpose() + q;
            let s = &pm + r;
            let k = &pm * s.try_inverse().unwrap();
            let next = (DMatrix::identity(2, 2) - k) * &pm;
            if (&next - &p).norm() < 1e-18 {
                return next;
            }
            p = next;
        }
        p
    }

    /// The steady state of the filter on a known linear system matches the Riccati solution:
    /// the filter's own covariance to 1e-9, and the error covariance measured over 200 000
    /// seeded steps to 5% per variance. Why 5%: the errors are correlated over about 1/K
    /// steps (K ~ 0.1 here), so 200 000 steps are ~20 000 independent ones, and a variance
    /// estimated from them has a relative std of sqrt(2/20 000) = 1%; 5% is five of those.
    /// A pass-through filter (error covariance R) is 30x off and fails.
    #[test]
    fn steady_state_covariance_matches_the_riccati_solution() {
        let a = DMatrix::from_row_slice(2, 2, &[0.999, 0.01, -0.02, 0.995]);
        let b = DMatrix::from_row_slice(2, 1, &[0.0, 0.01]);
        let m = model(&["x1", "x2"], a.clone(), b.clone());
        let (q_std, r_std) = ([1e-3, 2e-3], [1e-2, 2e-2]);
        let noise = Noise {
            measurement_std: &r_std,
            process_std: &q_std,
            bias_std: &[0.0, 0.0],
        };
        let q = DMatrix::from_diagonal(&nalgebra::DVector::from_iterator(
            2,
            q_std.iter().map(|s| s * s),
        ));
        let r = DMatrix::from_diagonal(&nalgebra::DVector::from_iterator(
            2,
            r_std.iter().map(|s| s * s),
        ));
        let p_inf = riccati(&a, &q, &r);
        let mut f = filter_for(&m);
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut x = [0.3, -0.1];
        let mut sum = [0.0; 4];
        let (burn_in, steps) = (2_000, 200_000);
        for k in 0..burn_in + steps {
            let u = [(k as f64 * 0.003).sin()];
            // x+ = A x + B u + w
            let w = [q_std[0] * normal(&mut rng), q_std[1] * normal(&mut rng)];
            let x0 = x;
            for i in 0..2 {
                x[i] = a[(i, 0)] * x0[0] + a[(i, 1)] * x0[1] + b[(i, 0)] * u[0] + w[i];
            }
            let y = [
                x[0] + r_std[0] * normal(&mut rng),
                x[1] + r_std[1] * normal(&mut rng),
            ];
            let what = f.update(&m, k as f64 * 0.01, &y, &u, noise);
            assert_eq!(what == Update::Initialised, k == 0, "step {k}: {what:?}");
            if k >= burn_in {
                let est = f.estimate().unwrap();
                let e = [est[0] - x[0], est[1] - x[1]];
                for i in 0..2 {
                    for j in 0..2 {
                        sum[i * 2 + j] += e[i] * e[j];
                    }
                }
            }
        }
        for i in 0..4 {
            let (got, want) = (f.covariance()[i], p_inf[(i / 2, i % 2)]);
            assert!(
                (got - want).abs() <= 1e-9 * want.abs().max(p_inf[(0, 0)]),
                "P[{i}] = {got:e}, Riccati {want:e}"
            );
        }
        let emp: Vec<f64> = sum.iter().map(|s| s / steps as f64).collect();
        for i in [0, 3] {
            let want = p_inf[(i / 2, i % 2)];
            assert!(
                (emp[i] / want - 1.0).abs() < 0.05,
                "variance {i}: measured {:e}, Riccati {want:e}",
                emp[i]
            );
        }
        // and the correlation of the two errors
        let rho = |p: &[f64]| p[1] / (p[0] * p[3]).sqrt();
        let want = [p_inf[(0, 0)], p_inf[(0, 1)], p_inf[(1, 0)], p_inf[(1, 1)]];
        assert!((rho(&emp) - rho(&want)).abs() < 0.05, "{emp:?} vs {want:?}");
        // the filter is consistent: the innovations' mean NIS is n = 2 (within 2%: 200 000
        // chi-square draws of 2 degrees have a relative std of 0.2%)
        let nis = f.stats.mean_nis().unwrap();
        assert!((nis / 2.0 - 1.0).abs() < 0.02, "mean NIS {nis}");
    }

    /// Bias states: a model that misses a constant one-step offset of the plant. Without bias
    /// states the estimate lags the plant by the offset over the gain (measured 9.6e-3 in x1,
    /// 12x the error std); with them the bias is found and the estimate's mean error is
    /// below a tenth of its std. The filter's covariance is then the Riccati solution of the
    /// augmented system `[x, b]` (to 1e-9).
    #[test]
    fn bias_states_find_a_constant_model_offset() {
        let a = DMatrix::from_row_slice(2, 2, &[0.999, 0.01, -0.02, 0.995]);
        let b = DMatrix::from_row_slice(2, 1, &[0.0, 0.01]);
        let m = model(&["x1", "x2"], a.clone(), b.clone());
        let offset = [2e-4, -5e-4];
        let (q_std, r_std) = ([1e-4, 1e-4], [1e-2, 1e-2]);
        let run = |bias_std: [f64; 2]| {
            let noise = Noise {
                measurement_std: &r_std,
                process_std: &q_std,
                bias_std: &bias_std,
            };
            let mut f = filter_for(&m);
            let mut rng = ChaCha8Rng::seed_from_u64(5);
            let mut x = [0.3, -0.1];
            let (mut mean, mut sq) = ([0.0; 2], [0.0; 2]);
            let (burn_in, steps) = (20_000, 100_000);
            for k in 0..burn_in + steps {
                let u = [(k as f64 * 0.003).sin()];
                let x0 = x;
                for i in 0..2 {
                    x[i] = a[(i, 0)] * x0[0]
                        + a[(i, 1)] * x0[1]
                        + b[(i, 0)] * u[0]
                        + offset[i]
                        + q_std[i] * normal(&mut rng);
                }
                let y = [
                    x[0] + r_std[0] * normal(&mut rng),
                    x[1] + r_std[1] * normal(&mut rng),
                ];
                f.update(&m, k as f64 * 0.01, &y, &u, noise);
                if k >= burn_in {
                    let est = f.estimate().unwrap();
                    for i in 0..2 {
                        mean[i] += (est[i] - x[i]) / steps as f64;
                        sq[i] += (est[i] - x[i]).powi(2) / steps as f64;
                    }
                }
            }
            let std: Vec<f64> = (0..2).map(|i| (sq[i] - mean[i] * mean[i]).sqrt()).collect();
            (f, mean, std)
        };
        let (_, mean, std) = run([0.0, 0.0]);
        assert!(
            mean[0].abs() > 3.0 * std[0],
            "the offset shows: {mean:?} {std:?}"
        );
        let (f, mean, std) = run([1e-7, 1e-7]);
        for i in 0..2 {
            assert!(mean[i].abs() < 0.1 * std[i], "state {i}: {mean:?} {std:?}");
            assert!(
                (f.bias()[i] / offset[i] - 1.0).abs() < 0.2,
                "{:?}",
                f.bias()
            );
        }
        // the augmented system's Riccati solution
        let mut aa = DMatrix::identity(4, 4);
        aa.view_mut((0, 0), (2, 2)).copy_from(&a);
        aa[(0, 2)] = 1.0;
        aa[(1, 3)] = 1.0;
        let qa =
            DMatrix::from_diagonal(&nalgebra::DVector::from_vec(vec![1e-8, 1e-8, 1e-14, 1e-14]));
        let ra = DMatrix::from_diagonal(&nalgebra::DVector::from_vec(vec![1e-4, 1e-4]));
        let mut h = DMatrix::zeros(2, 4);
        h[(0, 0)] = 1.0;
        h[(1, 1)] = 1.0;
        let p_inf = riccati_h(&aa, &h, &qa, &ra);
        for i in 0..16 {
            let (got, want) = (f.covariance()[i], p_inf[(i / 4, i % 4)]);
            assert!(
                (got - want).abs() <= 1e-9 * p_inf[(0, 0)],
                "P[{i}] = {got:e}, Riccati {want:e}"
            );
        }
    }

    /// [`riccati`] for a measurement matrix `h`.
    fn riccati_h(
        a: &DMatrix<f64>,
        h: &DMatrix<f64>,
        q: &DMatrix<f64>,
        r: &DMatrix<f64>,
    ) -> DMatrix<f64> {
        let ns = a.nrows();
        let mut p = DMatrix::identity(ns, ns) * 1e-4;
        for _ in 0..200_000 {
            let pm = a * &p * a.transpose() + q;
            let s = h * &pm * h.transpose() + r;
            let k = &pm * h.transpose() * s.try_inverse().unwrap();
            let next = (DMatrix::identity(ns, ns) - k * h) * &pm;
            if (&next - &p).norm() < 1e-22 {
                return next;
            }
            p = next;
        }
        p
    }

    /// The transition's Jacobian is the derivative of `x+ = C (A phi(x, u) + B u)`: against
    /// central differences on a nonlinear, input-dependent basis.
    #[test]
    fn the_jacobian_is_the_derivative_of_the_lifted_transition() {
        let basis = ["x1", "x2", "x1^2", "x1^2*x2", "u1*cos(x1)"];
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let a = DMatrix::from_fn(5, 5, |_, _| rng.random_range(-1.0..1.0));
        let b = DMatrix::from_fn(5, 1, |_, _| rng.random_range(-1.0..1.0));
        let m = model(&basis, a, b);
        let mut f = filter_for(&m);
        let noise = Noise {
            measurement_std: &[0.01, 0.01],
            process_std: &[1e-3, 1e-3],
            bias_std: &[0.0, 0.0],
        };
        let (x0, u) = ([0.4, -0.7], [1.3]);
        let step = |f: &mut StateFilter, x: [f64; 2]| {
            f.x[..2].copy_from_slice(&x);
            f.predict(&m, &u, noise);
            [f.x[0], f.x[1]]
        };
        step(&mut f, x0);
        let jac = f.f.clone();
        let h = 1e-6;
        for j in 0..2 {
            let (mut xp, mut xm) = (x0, x0);
            xp[j] += h;
            xm[j] -= h;
            let (fp, fm) = (step(&mut f, xp), step(&mut f, xm));
            for i in 0..2 {
                let fd = (fp[i] - fm[i]) / (2.0 * h);
                assert!(
                    (jac[i * 2 + j] - fd).abs() < 1e-7,
                    "dF[{i}][{j}] = {} vs {fd}",
                    jac[i * 2 + j]
                );
            }
        }
    }

    /// The first state and a hole initialise, a close sample only corrects, and with a
    /// measurement std of 0 the filter passes the measurement through.
    #[test]
    fn starts_holes_close_samples_and_a_trusted_measurement() {
        let a = DMatrix::from_row_slice(2, 2, &[1.0, 0.01, 0.0, 1.0]);
        let b = DMatrix::from_row_slice(2, 1, &[0.0, 0.01]);
        let m = model(&["x1", "x2"], a, b);
        let mut f = filter_for(&m);
        assert!(f.estimate().is_none());
        let noise = Noise {
            measurement_std: &[0.01, 0.01],
            process_std: &[1e-3, 1e-3],
            bias_std: &[0.0, 0.0],
        };
        assert_eq!(
            f.update(&m, 0.0, &[1.0, 0.0], &[0.0], noise),
            Update::Initialised
        );
        assert_eq!(f.estimate().unwrap(), [1.0, 0.0]);
        assert_eq!(f.covariance()[0], 1e-4 + 1e-6);
        assert_eq!(
            f.update(&m, 0.01, &[1.02, 0.0], &[0.0], noise),
            Update::Predicted
        );
        let x = f.estimate().unwrap()[0];
        assert!(
            x > 1.0 && x < 1.02,
            "between prediction and measurement: {x}"
        );
        assert_eq!(
            f.update(&m, 0.012, &[1.02, 0.0], &[0.0], noise),
            Update::Corrected
        );
        assert_eq!(
            f.update(&m, 0.05, &[2.0, 0.0], &[0.0], noise),
            Update::Initialised
        );
        assert_eq!(f.estimate().unwrap(), [2.0, 0.0]);
        let trusted = Noise {
            measurement_std: &[0.0, 0.0],
            process_std: &[1e-3, 1e-3],
            bias_std: &[0.0, 0.0],
        };
        for k in 1..50 {
            let y = [2.0 + 0.1 * (k as f64).sin(), 0.3];
            f.update(&m, 0.05 + k as f64 * 0.01, &y, &[0.0], trusted);
            let est = f.estimate().unwrap();
            assert!((est[0] - y[0]).abs() < 1e-12 && (est[1] - y[1]).abs() < 1e-12);
        }
        f.reset();
        assert!(f.estimate().is_none());
        // a model of another shape passes the measurement through
        let other = model(
            &["x1", "x2", "x1^2"],
            DMatrix::identity(3, 3),
            DMatrix::zeros(3, 1),
        );
        assert_eq!(
            f.update(&other, 1.0, &[0.5, 0.5], &[0.0], noise),
            Update::Initialised
        );
        assert_eq!(
            f.update(&other, 1.01, &[0.6, 0.5], &[0.0], noise),
            Update::Initialised
        );
        assert_eq!(f.estimate().unwrap(), [0.6, 0.5]);
    }
}
