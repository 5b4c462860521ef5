//! The recursive learner: exponentially weighted least squares on the lifted model, updated
//! sample by sample, with a floor under the information (a bound on the covariance's trace);
//! or, under declared measurement noise, with an instrument that keeps it consistent.
//!
//! Why: a batch refit over a window that keeps the exploration data as an anchor cannot tell old
//! data from new, so after a plant change the model never catches up (issue 11). Here every
//! snapshot pair `w = [phi(x, u); u] -> z' = phi(x+, u)` enters the estimate of
//! `Theta = [A B]` as it arrives, and older information decays by `lambda = exp(-dt /
//! memory_s)` per sample: the exploration data ages out like the rest, over about `memory_s`.
//!
//! - **Form.** Recursive least squares in information form (the information filter): the
//!   tick keeps `R = sum lambda^k w w'` and `H = sum lambda^k z' w'` (rank-one updates), and
//!   the rebuild off the tick solves `Theta = H R^-1` exactly as the batch fit solves its
//!   normal equations (unit-RMS scaling, symmetric eigen-decomposition). In exact arithmetic
//!   this is the covariance-form RLS estimate (`P = R^-1`). The information form is used
//!   because its update never subtracts (`R` stays symmetric positive definite by
//!   construction, however collinear the closed-loop regressors), the floor below is a plain
//!   addition in it, and the rebuild reuses the batch fit's solve. The covariance form, tried
//!   first, measured alike in the one scenario compared (Van der Pol, input gain 1 -> 0.4,
//!   before the reaction to a detection existed: 5.5e-6 and 5.7e-6 after the change).
//! - **Coordinates.** The regressors are scaled to unit RMS over the first model's training
//!   data (fixed then), so the crane's trolley position and `cos(theta)` weigh alike and the
//!   bound below is dimensionless.
//! - **Start.** `R` is the first batch model's data's information matrix (`G + ridge * count
//!   * I`, scaled) and `H = Theta_0 R`: the estimate starts at the batch model, as certain.
//! - **Regulation.** Forgetting bounds the information of excited directions by about
//!   `memory_s / dt` samples, so `P` does not collapse; under poor excitation (a settled
//!   closed loop) the information of the other directions would decay to nothing and `P`
//!   would blow up. Each update therefore adds `(1 - lambda) f I` to `R` and `(1 - lambda) f
//!   Theta_ref` to `H`, with `f = p / trace_max`: the information never falls below `f I`
//!   (so `trace(P) <= trace_max` once the start has aged out), and a direction without data
//!   stays at `Theta_ref`, the model in use (stabilised forgetting), instead of drifting.
//! - **Instrument** (`koopman.rls_instrument: lagged`; the default `auto` takes it when
//!   `controller.filter_measurement_std` declares noise, see the README). With measurement noise
//!   `e_k` in `x_k`, least squares is biased: `sum w w'` carries the noise's covariance
//!   (errors in variables; at a fast rate `A` is near the identity and the bias shrinks
//!   `A - I`), and in closed loop `u_k` is computed from the noisy `x_k` as well. The lagged
//!   instrument `zeta_k = w_{k-1}`, the previous pair's regressor, is correlated with `w_k`
//!   (consecutive states) but not with `e_k` or `e_{k+1}` (white noise; `u_{k-1}` was computed
//!   before `x_k` was measured), so `R = sum lambda^k w zeta'`, `H = sum lambda^k z' zeta'`
//!   gives a consistent `Theta = H R^-1` (Söderström & Stoica's instrumental variables, in the
//!   same information form, floor and forgetting). `R` is then not symmetric: the rebuild
//!   solves it by SVD. A pair whose predecessor is not the pair before in the data (a segment
//!   start, a skipped pair: its `x` is not the last pair's `x+`) has no instrument and is
//!   skipped. `none` keeps least squares (`zeta = w`), bit for bit the estimator before.
//!   Why `auto` and not always `lagged`: the instrument trades bias for variance, and over DDS
//!   noise-free it was the less robust of the two (README "Measurement noise", with the
//!   figures).
//! - **Cost.** One update is two lifts and `O(p^2 + N p)` flops on preallocated arrays, no
//!   allocation (`p = N + m`). The model in use is rebuilt from a [`RlsSnapshot`] off the tick
//!   (a fit job, see [`super::learner`]).

use crate::config::RlsInstrument;
use crate::koopman::{Basis, Dataset, FitStats, KoopmanModel, PINV_TOLERANCE};
use nalgebra::DMatrix;

/// Settings of the recursive estimator.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RlsSettings {
    /// Memory time constant (s): `lambda = exp(-dt / memory_s)`.
    pub memory_s: f64,
    /// Bound on the trace of `P = R^-1` (unit-RMS regressors), through the information floor.
    pub trace_max: f64,
    /// Model step (s).
    pub dt: f64,
    /// The instrument (`koopman.rls_instrument` resolved, see the module docs; `Auto` counts
    /// as `None`).
    pub instrument: RlsInstrument,
}

impl RlsSettings {
    /// The per-sample forgetting factor.
    pub fn lambda(&self) -> f64 {
        (-self.dt / self.memory_s).exp()
    }
}

/// A copy of the estimate, to rebuild a model from off the tick.
#[derive(Clone, Debug, Default)]
pub struct RlsSnapshot {
    /// `R`, `p x p` row-major (scaled coordinates).
    pub r: Vec<f64>,
    /// `H`, `N x p` row-major (scaled coordinates).
    pub h: Vec<f64>,
    /// The regressor scale (p values).
    pub scale: Vec<f64>,
    /// Lifted dimension N.
    pub nn: usize,
    /// Updates so far.
    pub updates: u64,
    /// `R` is not symmetric (an instrumental-variable estimate): solved by SVD.
    pub asymmetric: bool,
}

impl RlsSnapshot {
    /// `Theta` in scaled coordinates (`N x p`), the condition number of the unit-diagonal
    /// information matrix and its rank (eigenvalues above `1e-13 * max`; the pseudo-inverse
    /// drops the others, as the batch fit does); None when `R` is not finite or has no positive
    /// eigenvalue.
    pub fn solve(&self) -> Option<(DMatrix<f64>, f64, usize)> {
        let (nn, p) = (self.nn, self.scale.len());
        let d: Vec<f64> = (0..p)
            .map(|i| {
                let v = self.r[i * p + i].abs().sqrt();
                if v > 0.0 && v.is_finite() {
                    v
                } else {
                    1.0
                }
            })
            .collect();
        let rn = match self.asymmetric {
            true => DMatrix::from_fn(p, p, |i, j| self.r[i * p + j] / (d[i] * d[j])),
            false => DMatrix::from_fn(p, p, |i, j| {
                0.5 * (self.r[i * p + j] + self.r[j * p + i]) / (d[i] * d[j])
            }),
        };
        if !rn.iter().all(|v| v.is_finite()) {
            return None;
        }
        let (rinv, cond, rank) = match self.asymmetric {
            true => pseudo_inverse(rn)?,
            false => symmetric_pseudo_inverse(rn)?,
        };
        let hn = DMatrix::from_fn(nn, p, |i, j| self.h[i * p + j] / d[j]);
        let tn = hn * rinv;
        let theta = DMatrix::from_fn(nn, p, |i, j| tn[(i, j)] / d[j]);
        theta
            .iter()
            .all(|v| v.is_finite())
            .then_some((theta, cond, rank))
    }

    /// `A` (N x N) and `B` (N x m) in the original coordinates from a scaled `Theta`.
    pub fn matrices(&self, theta: &DMatrix<f64>) -> (DMatrix<f64>, DMatrix<f64>) {
        let nn = self.nn;
        let p = self.scale.len();
        let a = DMatrix::from_fn(nn, nn, |i, j| theta[(i, j)] / self.scale[j]);
        let b = DMatrix::from_fn(nn, p - nn, |i, j| theta[(i, nn + j)] / self.scale[nn + j]);
        (a, b)
    }
}

type PseudoInverse = (DMatrix<f64>, f64, usize);

/// The pseudo-inverse of a symmetric matrix by its eigen-decomposition (eigenvalues at most
/// `1e-13 * max` dropped), its condition number and rank; None without a positive eigenvalue.
fn symmetric_pseudo_inverse(rn: DMatrix<f64>) -> Option<PseudoInverse> {
    let eig = rn.symmetric_eigen();
    let hi = eig.eigenvalues.iter().cloned().fold(0.0, f64::max);
    let lo = eig
        .eigenvalues
        .iter()
        .cloned()
        .fold(f64::INFINITY, f64::min);
    if hi <= 0.0 {
        return None;
    }
    let (vd, rank) = divide_columns(eig.eigenvectors.clone(), eig.eigenvalues.as_slice(), hi);
    let cond = if lo > 0.0 { hi / lo } else { f64::INFINITY };
    Some((vd * eig.eigenvectors.transpose(), cond, rank))
}

/// The same for a general square matrix, by its singular values.
fn pseudo_inverse(rn: DMatrix<f64>) -> Option<PseudoInverse> {
    let svd = rn.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    let s = &svd.singular_values;
    let hi = s.iter().cloned().fold(0.0, f64::max);
    let lo = s.iter().cloned().fold(f64::INFINITY, f64::min);
    if hi <= 0.0 {
        return None;
    }
    let (v, rank) = divide_columns(v_t.transpose(), s.as_slice(), hi);
    let cond = if lo > 0.0 { hi / lo } else { f64::INFINITY };
    Some((v * u.transpose(), cond, rank))
}

/// Column `j` of `m` divided by `values[j]`, or zeroed where that is at most
/// [`PINV_TOLERANCE`] `* hi` (the batch fit's rank rule); and the count of columns kept.
fn divide_columns(mut m: DMatrix<f64>, values: &[f64], hi: f64) -> (DMatrix<f64>, usize) {
    let mut rank = 0;
    for (j, &l) in values.iter().enumerate() {
        let keep = l > PINV_TOLERANCE * hi;
        rank += usize::from(keep);
        let inv = if keep { 1.0 / l } else { 0.0 };
        m.column_mut(j).iter_mut().for_each(|x| *x *= inv);
    }
    (m, rank)
}

/// The recursive estimator (see the module docs).
#[derive(Clone, Debug)]
pub struct Rls {
    basis: Basis,
    n: usize,
    nn: usize,
    p: usize,
    est: RlsSnapshot,
    /// `Theta_ref` (scaled, `N x p`): where directions without data stay.
    reference: Vec<f64>,
    settings: RlsSettings,
    lambda: f64,
    xu: Vec<f64>,
    w: Vec<f64>,
    zn: Vec<f64>,
    /// The instrument: the previous pair's scaled regressor (lagged), and that pair's `x+`
    /// (NaN: none yet), which must be this pair's `x` for the two to be consecutive.
    zeta: Vec<f64>,
    prev_xn: Vec<f64>,
}

impl Rls {
    /// Start from `model`, fitted by the batch fit on `data` with `ridge`.
    pub fn new(
        basis: Basis,
        model: &KoopmanModel,
        data: &Dataset,
        ridge: f64,
        settings: RlsSettings,
    ) -> Result<Self, String> {
        let (n, m, nn) = (basis.n_states(), basis.n_inputs(), basis.dim());
        let p = nn + m;
        if model.dim() != nn || model.b.ncols() != m {
            return Err("the model does not match the basis".into());
        }
        let (g, count) = information(&basis, data);
        if count == 0 {
            return Err("no data to start from".into());
        }
        let scale: Vec<f64> = (0..p)
            .map(|i| {
                let s = (g[(i, i)] / count as f64).sqrt();
                if s > 0.0 && s.is_finite() {
                    s
                } else {
                    1.0
                }
            })
            .collect();
        let r = DMatrix::from_fn(p, p, |i, j| {
            g[(i, j)] / (scale[i] * scale[j]) + if i == j { ridge * count as f64 } else { 0.0 }
        });
        let theta = DMatrix::from_fn(nn, p, |i, j| {
            let v = if j < nn {
                model.a[(i, j)]
            } else {
                model.b[(i, j - nn)]
            };
            v * scale[j]
        });
        let h = &theta * &r;
        let row_major = |mat: &DMatrix<f64>| {
            let (rows, cols) = mat.shape();
            (0..rows * cols)
                .map(|k| mat[(k / cols, k % cols)])
                .collect::<Vec<f64>>()
        };
        Ok(Self {
            basis,
            n,
            nn,
            p,
            reference: row_major(&theta),
            est: RlsSnapshot {
                r: row_major(&r),
                h: row_major(&h),
                scale,
                nn,
                updates: 0,
                asymmetric: settings.instrument == RlsInstrument::Lagged,
            },
            settings,
            lambda: settings.lambda(),
            xu: vec![0.0; n + m],
            w: vec![0.0; p],
            zn: vec![0.0; nn],
            zeta: vec![0.0; p],
            prev_xn: vec![f64::NAN; n],
        })
    }

    /// New memory / bound settings (from the next update on; the instrument stays).
    pub fn set_settings(&mut self, settings: RlsSettings) {
        self.settings = RlsSettings {
            instrument: self.settings.instrument,
            ..settings
        };
        self.lambda = settings.lambda();
    }

    /// The settings in use.
    pub fn settings(&self) -> RlsSettings {
        self.settings
    }

    /// Updates so far.
    pub fn updates(&self) -> u64 {
        self.est.updates
    }

    /// The estimate (for a snapshot: `clone_from` into a reused one).
    pub fn estimate(&self) -> &RlsSnapshot {
        &self.est
    }

    /// Trace of the information matrix `R` (scaled coordinates).
    pub fn information_trace(&self) -> f64 {
        (0..self.p).map(|i| self.est.r[i * self.p + i]).sum()
    }

    /// Directions without data stay at `theta` (scaled `N x p` row-major, as
    /// [`RlsSnapshot::solve`] gives): the model in use. Copies; never allocates.
    pub fn set_reference(&mut self, theta: &DMatrix<f64>) {
        if theta.shape() == (self.nn, self.p) {
            for (k, v) in self.reference.iter_mut().enumerate() {
                *v = theta[(k / self.p, k % self.p)];
            }
        }
    }

    /// Divide the information by `factor` (`P` times `factor`): the estimate trusts its past
    /// less, and new samples weigh `factor` times more against it.
    pub fn inflate(&mut self, factor: f64) {
        if factor.is_finite() && factor > 0.0 {
            let f = 1.0 / factor;
            self.est.r.iter_mut().for_each(|v| *v *= f);
            self.est.h.iter_mut().for_each(|v| *v *= f);
        }
    }

    /// One snapshot pair `x, u -> xn`. Returns whether it entered the estimate: not when a
    /// value is not finite, nor (lagged instrument) when the pair before was not its
    /// predecessor (`x` is not that pair's `x+`: a segment start, a skipped pair), which
    /// leaves it without an instrument. Never allocates.
    pub fn update(&mut self, x: &[f64], u: &[f64], xn: &[f64]) -> bool {
        let (n, nn) = (self.n, self.nn);
        self.xu[..n].copy_from_slice(x);
        self.xu[n..].copy_from_slice(u);
        self.basis.lift(&self.xu, &mut self.w[..nn]);
        self.w[nn..].copy_from_slice(u);
        self.xu[..n].copy_from_slice(xn);
        self.basis.lift(&self.xu, &mut self.zn);
        if !self.w.iter().chain(&self.zn).all(|v| v.is_finite()) {
            self.prev_xn.fill(f64::NAN);
            return false;
        }
        for (w, s) in self.w.iter_mut().zip(&self.est.scale) {
            *w /= s;
        }
        let lagged = self.settings.instrument == RlsInstrument::Lagged;
        // bitwise: the very sample the pair before ended with (NaN never matches)
        let consecutive = x.iter().zip(&self.prev_xn).all(|(a, b)| a == b);
        if lagged && !consecutive {
            self.zeta.copy_from_slice(&self.w);
            self.prev_xn.copy_from_slice(xn);
            return false;
        }
        let zeta = if lagged { &self.zeta } else { &self.w };
        accumulate(
            &mut self.est,
            &self.w,
            zeta,
            &self.zn,
            &self.reference,
            self.lambda,
            self.settings.trace_max,
        );
        if lagged {
            self.zeta.copy_from_slice(&self.w);
            self.prev_xn.copy_from_slice(xn);
        }
        self.est.updates += 1;
        true
    }
}

/// One forgetting step of `est` with regressor `w`, instrument `zeta` and target `zn`:
/// `R = l R + w zeta' + floor I`, `H = l H + zn zeta' + floor Theta_ref`.
fn accumulate(
    est: &mut RlsSnapshot,
    w: &[f64],
    zeta: &[f64],
    zn: &[f64],
    reference: &[f64],
    l: f64,
    trace_max: f64,
) {
    let p = w.len();
    let floor = (1.0 - l) * p as f64 / trace_max;
    for (i, &wi) in w.iter().enumerate() {
        let row = &mut est.r[i * p..(i + 1) * p];
        for (r, zj) in row.iter_mut().zip(zeta) {
            *r = l * *r + wi * zj;
        }
        row[i] += floor;
    }
    for (i, &zi) in zn.iter().enumerate() {
        let row = &mut est.h[i * p..(i + 1) * p];
        let rf = &reference[i * p..(i + 1) * p];
        for ((h, zj), t) in row.iter_mut().zip(zeta).zip(rf) {
            *h = l * *h + zi * zj + floor * t;
        }
    }
}

/// `G = sum w w'` over the pairs of `data` (`w = [phi(x, u); u]`) and the pair count.
fn information(basis: &Basis, data: &Dataset) -> (DMatrix<f64>, usize) {
    let (n, m, nn) = (basis.n_states(), basis.n_inputs(), basis.dim());
    let p = nn + m;
    let mut g = DMatrix::<f64>::zeros(p, p);
    let mut xu = vec![0.0; n + m];
    let mut w = vec![0.0; p];
    let mut count = 0;
    for (x, u, _) in data.pairs() {
        xu[..n].copy_from_slice(x);
        xu[n..].copy_from_slice(u);
        basis.lift(&xu, &mut w[..nn]);
        w[nn..].copy_from_slice(u);
        if !w.iter().all(|v| v.is_finite()) {
            continue;
        }
        for i in 0..p {
            for j in 0..p {
                g[(i, j)] += w[i] * w[j];
            }
        }
        count += 1;
    }
    (g, count)
}

/// A model from a snapshot: `A`, `B` and statistics (the condition number of the unit-diagonal
/// information matrix, the per-coordinate one-step residual RMS over `data`), with the scaled
/// `Theta` (for [`Rls::set_reference`]); None when the estimate cannot be solved.
pub fn model_from_snapshot(
    snap: &RlsSnapshot,
    basis: &Basis,
    data: &Dataset,
    dt: f64,
    states: &[String],
    inputs: &[String],
) -> Option<(KoopmanModel, DMatrix<f64>)> {
    let (theta, condition_number, rank) = snap.solve()?;
    let (a, b) = snap.matrices(&theta);
    let residual_rms = lifted_residual_rms(basis, &a, &b, data);
    let model = KoopmanModel {
        stats: FitStats {
            snapshots: snap.updates as usize,
            residual_rms,
            condition_number,
            rank,
            spectral_radius: crate::koopman::spectral_radius(&a),
        },
        a,
        b,
        dt,
        states: states.to_vec(),
        inputs: inputs.to_vec(),
        basis: basis.sources().to_vec(),
    };
    Some((model, theta))
}

fn lifted_residual_rms(
    basis: &Basis,
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    data: &Dataset,
) -> Vec<f64> {
    let (n, m, nn) = (basis.n_states(), basis.n_inputs(), basis.dim());
    let mut xu = vec![0.0; n + m];
    let (mut z, mut zn) = (vec![0.0; nn], vec![0.0; nn]);
    let mut sum = vec![0.0; nn];
    let mut count = 0usize;
    for (x, u, xn) in data.pairs() {
        xu[..n].copy_from_slice(x);
        xu[n..].copy_from_slice(u);
        basis.lift(&xu, &mut z);
        xu[..n].copy_from_slice(xn);
        basis.lift(&xu, &mut zn);
        for i in 0..nn {
            let pred: f64 = (0..nn).map(|j| a[(i, j)] * z[j]).sum::<f64>()
                + (0..m).map(|j| b[(i, j)] * u[j]).sum::<f64>();
            sum[i] += (zn[i] - pred).powi(2);
        }
        count += 1;
    }
    sum.iter()
        .map(|s| (s / count.max(1) as f64).sqrt())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::koopman::{fit, FitSettings};
    use crate::plant::{Plant, Rk4, VanDerPol};

    fn data(mu: f64, gain: f64, steps: usize) -> Dataset {
        excited(mu, gain, steps, 1.5)
    }

    /// Van der Pol from (0.5, 0) under a square wave of amplitude `amp` plus a sine of 0.3.
    fn excited(mu: f64, gain: f64, steps: usize, amp: f64) -> Dataset {
        let plant = VanDerPol::new(mu);
        let mut d = Dataset::new(2, 1);
        let (mut x, mut rk) = (vec![0.5, 0.0], Rk4::new(2));
        d.begin_segment(&x);
        for k in 0..steps {
            let u = [if (k / 37) % 2 == 0 { amp } else { -amp } + 0.3 * ((k as f64) * 0.7).sin()];
            rk.advance(&plant as &dyn Plant, &mut x, &[gain * u[0]], 0.01, 4);
            d.push(&u, &x);
        }
        d
    }

    fn setup() -> (Basis, KoopmanModel, Dataset) {
        let names = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        let (states, inputs) = (names(&["x1", "x2"]), names(&["u"]));
        let basis = Basis::new(&names(&["x1", "x2", "x1^2*x2", "x1^3"]), &states, &inputs).unwrap();
        let d = data(1.0, 1.0, 2000);
        let model = fit(
            &basis,
            &d,
            0.01,
            &states,
            &inputs,
            &FitSettings { ridge: 1e-8 },
        )
        .unwrap();
        (basis, model, d)
    }

    #[test]
    fn starts_at_the_batch_model_and_follows_a_changed_plant() {
        let (basis, model, d) = setup();
        let s = RlsSettings {
            memory_s: 2.0,
            trace_max: 100.0, // a weak floor: the data decide
            dt: 0.01,
            instrument: RlsInstrument::None,
        };
        let mut rls = Rls::new(basis.clone(), &model, &d, 1e-8, s).unwrap();
        let (theta, _, rank) = rls.estimate().solve().unwrap();
        let (a, b) = rls.estimate().matrices(&theta);
        assert_eq!(rank, 5);
        assert!((a - &model.a).abs().max() < 1e-6 && (b - &model.b).abs().max() < 1e-6);
        let b0 = model.b[(1, 0)];
        // the input gain drops to 0.4: after 20 s (10 memories, the old data's weight e^-10)
        // the input column is that of the new plant
        let changed = data(1.0, 0.4, 2000);
        for (x, u, xn) in changed.pairs() {
            assert!(rls.update(x, u, xn));
        }
        let (theta, _, _) = rls.estimate().solve().unwrap();
        let (_, b) = rls.estimate().matrices(&theta);
        // against a batch fit of the changed plant's data alone
        let names = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        let fresh = fit(
            &basis,
            &changed,
            0.01,
            &names(&["x1", "x2"]),
            &names(&["u"]),
            &FitSettings { ridge: 1e-8 },
        )
        .unwrap();
        let (ratio, want) = (b[(1, 0)] / b0, fresh.b[(1, 0)] / b0);
        assert!(
            (ratio - want).abs() < 0.01,
            "B ratio {ratio}, batch fit of the new data {want}"
        );
        assert!((ratio - 0.4).abs() < 0.05, "B ratio {ratio}");
    }

    /// `data` with Gaussian noise of std `std` on every measured state (seeded).
    fn noisy(clean: &Dataset, std: f64, seed: u64) -> Dataset {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut normal = || {
            let u1: f64 = rng.random_range(f64::MIN_POSITIVE..1.0);
            let u2: f64 = rng.random_range(0.0..1.0);
            (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
        };
        let mut d = Dataset::new(2, 1);
        let mut first = true;
        for (x, u, xn) in clean.pairs() {
            if first {
                d.begin_segment(&[x[0] + std * normal(), x[1] + std * normal()]);
                first = false;
            }
            d.push(u, &[xn[0] + std * normal(), xn[1] + std * normal()]);
        }
        d
    }

    /// Errors in variables: with measurement noise (std 0.01) the least-squares estimate is
    /// biased (the noise covariance in its information matrix shrinks `A - I`), the
    /// instrumental-variable one (the previous pair's regressor) is not. Both start from a
    /// batch fit of noisy data and take 10 memories of noisy samples; their error is measured
    /// against a batch fit of the same samples without the noise.
    #[test]
    fn the_lagged_instrument_is_consistent_under_measurement_noise() {
        let (basis, _, _) = setup();
        let names = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        let (states, inputs) = (names(&["x1", "x2"]), names(&["u"]));
        let fit_of = |d: &Dataset| {
            fit(
                &basis,
                d,
                0.01,
                &states,
                &inputs,
                &FitSettings { ridge: 1e-8 },
            )
            .unwrap()
        };
        // 1000 s under a third of `data`'s square wave: closer to a closed loop's excitation
        let clean = excited(1.0, 1.0, 100_000, 0.5);
        let truth = fit_of(&clean);
        let start = noisy(&excited(1.0, 1.0, 2000, 0.5), 0.01, 7);
        let first = fit_of(&start);
        let mut errs = Vec::new();
        for instrument in [RlsInstrument::None, RlsInstrument::Lagged] {
            let s = RlsSettings {
                memory_s: 100.0,
                trace_max: 1000.0,
                dt: 0.01,
                instrument,
            };
            let mut rls = Rls::new(basis.clone(), &first, &start, 1e-8, s).unwrap();
            let mut taken = 0;
            for (x, u, xn) in noisy(&clean, 0.01, 8).pairs() {
                taken += usize::from(rls.update(x, u, xn));
            }
            // one pair (the first) has no instrument
            assert_eq!(
                taken,
                clean.len() - 1 + usize::from(instrument == RlsInstrument::None)
            );
            let (theta, _, _) = rls.estimate().solve().unwrap();
            let (a, b) = rls.estimate().matrices(&theta);
            // A near the identity: its deviation from it is the dynamics
            let eye = DMatrix::<f64>::identity(4, 4);
            let dev = (&a - &truth.a).norm() / (&truth.a - &eye).norm();
            let err = |m: &DMatrix<f64>, t: &DMatrix<f64>| (m - t).norm() / t.norm();
            errs.push((dev, err(&b, &truth.b)));
        }
        // measured: least squares 5.7e-2 (A-I) and 5.0e-2 (B), the instrument 7.5e-3 and 3.6e-2;
        // with a memory of 20 s instead of 100 s 3.3e-2 for the instrument (its error is
        // variance, which a longer memory shrinks), 6.8e-2 for least squares (bias, which
        // it does not)
        let ((ls, ls_b), (iv, iv_b)) = (errs[0], errs[1]);
        assert!(ls > 0.04, "least squares A-I error {ls:.3e}");
        assert!(
            iv < 0.015 && iv < ls / 4.0,
            "instrument {iv:.3e}, least squares {ls:.3e}"
        );
        assert!(
            iv_b < 1.5 * ls_b,
            "B: instrument {iv_b:.3e}, least squares {ls_b:.3e}"
        );
    }

    #[test]
    fn the_information_floor_holds_under_no_excitation() {
        let (basis, model, d) = setup();
        let s = RlsSettings {
            memory_s: 0.5,
            trace_max: 0.1,
            dt: 0.01,
            instrument: RlsInstrument::None,
        };
        let mut rls = Rls::new(basis, &model, &d, 1e-8, s).unwrap();
        let (theta0, _, _) = rls.estimate().solve().unwrap();
        rls.set_reference(&theta0);
        // the same pair over and over (100 memories): one direction excited; P = R^-1 stays
        // bounded by the floor (trace <= 0.1) and the unexcited directions stay at the
        // reference
        for _ in 0..5000 {
            assert!(rls.update(&[0.1, 0.0], &[0.0], &[0.1, 0.0]));
        }
        let p = 5;
        let r = &rls.estimate().r;
        let rm = DMatrix::from_fn(p, p, |i, j| r[i * p + j]);
        let pm = rm.try_inverse().unwrap();
        let tr = pm.trace();
        assert!(tr <= 0.1 + 1e-9, "trace {tr}");
        let (theta, cond, _) = rls.estimate().solve().unwrap();
        assert!(cond.is_finite());
        // the state columns of the x2 row (not excited: x2 = 0 throughout) stay put
        assert!((theta[(1, 1)] - theta0[(1, 1)]).abs() < 1e-6 * theta0[(1, 1)].abs().max(1.0));
        assert!(!rls.update(&[f64::NAN, 0.0], &[0.0], &[0.1, 0.0]));
    }
}
