//! Koopman lifted linear models identified by EDMD with control.
//!
//! **Snapshots.** From sampled trajectories `x_0, u_0, x_1, u_1, ...` at a fixed step `dt`, each
//! pair `k` gives `alpha_k = [x_k, u_k]`, `beta_k = [x_{k+1}, u_k]` (paper, Sec. III-B), lifted as
//! `z_k = phi(x_k, u_k)` and `z'_k = phi(x_{k+1}, u_k)`. Lifting the next state with the *same*
//! input matters for input-dependent bases (with `u_{k+1}` the fitted model diverges).
//!
//! **Fit.** `[A B] = argmin sum_k ||z'_k - A z_k - B u_k||^2 + ridge ||[A B]||^2`. This is the
//! paper's `Gamma_c^+ Gamma_n` with Gram matrices. We accumulate `G = sum w w^T`, `w = [z; u]`,
//! and `H = sum z' w^T`, then normalise each regressor to unit RMS before solving, so that
//! `ridge` is dimensionless (relative to unit feature variance) and features of very different
//! scale (the crane's trolley position in the thousands beside `cos(theta)`) do not wreck the
//! conditioning. The normalised Gram is solved through its symmetric eigen-decomposition:
//! it gives the condition number for free, and a pseudo-inverse (eigenvalues below
//! `1e-13 * max` dropped) when the basis is redundant, so a rank-deficient data set is a *status*
//! in the statistics, not a failure.
//!
//! **Prediction.** The first n basis functions must be the states (then `C = [I_n 0]`). With
//! `M = round(T/dt)` the horizon maps `P = A^M`, `Q = (sum_{i<M} A^i) B` are computed once per
//! model ([`KoopmanModel::horizon`]); see [`crate::newton::KoopmanPredictor`] for their use.
//! The paper's continuous variant (`A_c = log(U)/dt` of the augmented one-step operator, then
//! `e^{A_c T}` and `A_c^-1 (e^{A_c T} - I) B_c`) is available as [`HorizonVariant::Continuous`].

use crate::expr::{ExprError, Program};
use crate::linalg::{logm, matrix_power, Gram};
use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

/// Errors from lifting, fitting and model files.
#[derive(Debug, thiserror::Error)]
pub enum KoopmanError {
    /// A basis function did not compile.
    #[error("{0}")]
    Expr(#[from] ExprError),
    /// The basis does not start with the states.
    #[error("the first {n} basis functions must be the states {states:?} in order; function {index} is \"{found}\"")]
    StatesFirst {
        /// number of states
        n: usize,
        /// state names
        states: Vec<String>,
        /// first offending index
        index: usize,
        /// its text
        found: String,
    },
    /// Fewer basis functions than states.
    #[error("has {have} function(s); the first {n} must be the states")]
    TooShort {
        /// number of states
        n: usize,
        /// basis functions given
        have: usize,
    },
    /// Not enough data for the number of unknowns.
    #[error("need at least {needed} snapshot pairs for {unknowns} regressors, have {have}")]
    TooFewSnapshots {
        /// required
        needed: usize,
        /// regressors
        unknowns: usize,
        /// available
        have: usize,
    },
    /// Data contained NaN/Inf (after lifting).
    #[error("non-finite value in lifted data (snapshot {0})")]
    NonFinite(usize),
    /// Dimensions of data do not match the basis.
    #[error("dimension mismatch: {0}")]
    Dimension(String),
    /// The continuous variant needs a real matrix logarithm.
    #[error("continuous variant: {0}")]
    Continuous(String),
    /// Model file problems.
    #[error("model file: {0}")]
    File(String),
}

/// A lifting basis `phi(x, u)`: N expressions of the states and inputs, the first n being the
/// states themselves.
#[derive(Clone, Debug)]
pub struct Basis {
    program: Program,
    n: usize,
    m: usize,
    /// The functions of the inputs on their own (`None` when none is).
    input_terms: Option<InputTerms>,
}

/// The basis functions that depend on the inputs, compiled alone over the same variables.
///
/// Why: in a trajectory's snapshots `z_{k+1} = phi(x_{k+1}, u_{k+1})` and the previous one's
/// `z'_k = phi(x_{k+1}, u_k)` share the state, so the fit takes `z_{k+1}` as `z'_k` with only
/// these re-evaluated at `u_{k+1}` instead of lifting twice per snapshot (the crane's basis:
/// one function of nine, `F*cos(theta)`). Same bits: each is the same expression, evaluated
/// alone.
#[derive(Clone, Debug)]
struct InputTerms {
    program: Program,
    /// Their places in `z`.
    index: Vec<usize>,
}

impl Basis {
    /// Compile `functions` over `states` then `inputs`.
    pub fn new(
        functions: &[String],
        states: &[String],
        inputs: &[String],
    ) -> Result<Self, KoopmanError> {
        let vars: Vec<&str> = states.iter().chain(inputs).map(String::as_str).collect();
        let du: Vec<&str> = inputs.iter().map(String::as_str).collect();
        let srcs: Vec<&str> = functions.iter().map(String::as_str).collect();
        let program = Program::compile(&srcs, &vars, &du)?;
        let n = states.len();
        if program.n_outputs() < n {
            return Err(KoopmanError::TooShort {
                n,
                have: program.n_outputs(),
            });
        }
        for i in 0..n {
            if program.output_is_variable(i) != Some(i) {
                return Err(KoopmanError::StatesFirst {
                    n,
                    states: states.to_vec(),
                    index: i,
                    found: functions.get(i).cloned().unwrap_or_default(),
                });
            }
        }
        let m = inputs.len();
        let index: Vec<usize> = (0..program.n_outputs())
            .filter(|&i| (0..m).any(|j| !program.jacobian_is_zero(i, j)))
            .collect();
        let input_terms = if index.is_empty() {
            None
        } else {
            let subset: Vec<&str> = index.iter().map(|&i| srcs[i]).collect();
            let program = Program::compile(&subset, &vars, &[])?;
            Some(InputTerms { program, index })
        };
        Ok(Self {
            program,
            n,
            m,
            input_terms,
        })
    }

    /// Lifted dimension N.
    pub fn dim(&self) -> usize {
        self.program.n_outputs()
    }
    /// States n.
    pub fn n_states(&self) -> usize {
        self.n
    }
    /// Inputs m.
    pub fn n_inputs(&self) -> usize {
        self.m
    }
    /// Whether any basis function depends on the inputs.
    pub fn depends_on_inputs(&self) -> bool {
        self.input_terms.is_some()
    }
    /// How many basis functions depend on the inputs (the scratch [`Self::relift_inputs`] needs).
    pub fn n_input_terms(&self) -> usize {
        self.input_terms.as_ref().map_or(0, |t| t.index.len())
    }
    /// Source text of the basis functions.
    pub fn sources(&self) -> &[String] {
        self.program.sources()
    }
    /// Underlying compiled program (vars = states then inputs, diff vars = inputs).
    pub fn program(&self) -> &Program {
        &self.program
    }

    /// `z = phi(x, u)`; `xu` is the concatenation `[x, u]`.
    #[inline]
    pub fn lift(&self, xu: &[f64], z: &mut [f64]) {
        self.program.eval(xu, z);
    }

    /// `z = phi(x, u)` from `z = phi(x, u_before)`: only the functions of the inputs are
    /// evaluated, at `xu = [x, u]`; the same bits as [`Self::lift`]. `scratch` holds at least
    /// [`Self::n_input_terms`] values.
    #[inline]
    pub fn relift_inputs(&self, xu: &[f64], z: &mut [f64], scratch: &mut [f64]) {
        if let Some(t) = &self.input_terms {
            let s = &mut scratch[..t.index.len()];
            t.program.eval(xu, s);
            for (&i, &v) in t.index.iter().zip(s.iter()) {
                z[i] = v;
            }
        }
    }

    /// `z = phi(x, u)` and `dz = dphi/du` (N x m row-major).
    #[inline]
    pub fn lift_with_du(&self, xu: &[f64], z: &mut [f64], dz: &mut [f64]) {
        self.program.eval_with_jacobian(xu, z, dz);
    }
}

/// Sampled trajectories at a common step: each segment holds `L+1` states and `L` inputs, input
/// `k` being held from state `k` to state `k+1`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Dataset {
    n: usize,
    m: usize,
    segments: Vec<Segment>,
}

#[derive(Clone, Debug, Default, PartialEq)]
struct Segment {
    x: Vec<f64>,
    u: Vec<f64>,
}

impl Dataset {
    /// Empty data set for n states and m inputs.
    pub fn new(n: usize, m: usize) -> Self {
        Self {
            n,
            m,
            segments: Vec::new(),
        }
    }

    /// Start a new segment at state `x0`.
    pub fn begin_segment(&mut self, x0: &[f64]) {
        assert_eq!(x0.len(), self.n);
        self.segments.push(Segment {
            x: x0.to_vec(),
            u: Vec::new(),
        });
    }

    /// Append to the current segment: input `u` was held and the state became `x_next`.
    pub fn push(&mut self, u: &[f64], x_next: &[f64]) {
        let seg = self.segments.last_mut().expect("begin_segment first");
        seg.u.extend_from_slice(u);
        seg.x.extend_from_slice(x_next);
    }

    /// Append all segments of `other` (same n and m).
    pub fn append(&mut self, other: &Dataset) {
        assert_eq!((self.n, self.m), (other.n, other.m));
        self.segments.extend(other.segments.iter().cloned());
    }

    /// Number of snapshot pairs.
    pub fn len(&self) -> usize {
        self.segments
            .iter()
            .map(|s| s.u.len() / self.m.max(1))
            .sum()
    }
    /// Whether there are no pairs.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Number of segments.
    pub fn segments(&self) -> usize {
        self.segments.len()
    }
    /// Iterate over segments as `(states, inputs)`: `L+1` states and `L` inputs, row-major.
    pub fn segment_slices(&self) -> impl Iterator<Item = (&[f64], &[f64])> + '_ {
        self.segments
            .iter()
            .map(|s| (s.x.as_slice(), s.u.as_slice()))
    }
    /// Iterate over pairs `(x_k, u_k, x_{k+1})`.
    pub fn pairs(&self) -> impl Iterator<Item = (&[f64], &[f64], &[f64])> + '_ {
        let (n, m) = (self.n, self.m);
        self.segments.iter().flat_map(move |s| {
            let l = s.u.len() / m.max(1);
            (0..l).map(move |k| {
                (
                    &s.x[k * n..(k + 1) * n],
                    &s.u[k * m..(k + 1) * m],
                    &s.x[(k + 1) * n..(k + 2) * n],
                )
            })
        })
    }
}

/// How the horizon maps are formed from the one-step model.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum HorizonVariant {
    /// `P = A^M`, `Q = sum A^i B` (robust default).
    #[default]
    Discrete,
    /// The paper's `logm` variant.
    Continuous,
}

/// EDMD settings.
#[derive(Clone, Debug)]
pub struct FitSettings {
    /// Ridge weight on the normalised regressors (dimensionless, >= 0). Default 1e-8.
    pub ridge: f64,
}

impl Default for FitSettings {
    fn default() -> Self {
        Self { ridge: 1e-8 }
    }
}

/// Fit statistics.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct FitStats {
    /// Number of snapshot pairs used.
    pub snapshots: usize,
    /// One-step residual RMS per lifted coordinate.
    pub residual_rms: Vec<f64>,
    /// Condition number of the normalised Gram matrix of `[z; u]`.
    pub condition_number: f64,
    /// Numerical rank of the normalised Gram matrix.
    pub rank: usize,
    /// Spectral radius of A.
    pub spectral_radius: f64,
}

/// A lifted linear model `z+ = A z + B u`, `x = C z` with `C = [I_n 0]`.
#[derive(Clone, Debug)]
pub struct KoopmanModel {
    /// N x N.
    pub a: DMatrix<f64>,
    /// N x m.
    pub b: DMatrix<f64>,
    /// Sampling step (s).
    pub dt: f64,
    /// State names.
    pub states: Vec<String>,
    /// Input names.
    pub inputs: Vec<String>,
    /// Basis function sources (N, the first n are the states).
    pub basis: Vec<String>,
    /// Fit statistics.
    pub stats: FitStats,
}

/// Horizon maps for a given number of steps.
#[derive(Clone, Debug)]
pub struct HorizonMaps {
    /// Steps M.
    pub steps: usize,
    /// N x N.
    pub p: DMatrix<f64>,
    /// N x m.
    pub q: DMatrix<f64>,
}

/// Relative tolerance of the pseudo-inverses: an eigen- or singular value at most this times the
/// largest counts as zero (the normalised Gram's rank rule, shared by the recursive learner).
pub const PINV_TOLERANCE: f64 = 1e-13;

/// Fit a model. `dt` is the data's sampling step.
pub fn fit(
    basis: &Basis,
    data: &Dataset,
    dt: f64,
    states: &[String],
    inputs: &[String],
    settings: &FitSettings,
) -> Result<KoopmanModel, KoopmanError> {
    let (n, m, nn) = (basis.n_states(), basis.n_inputs(), basis.dim());
    if data.n != n || data.m != m {
        return Err(KoopmanError::Dimension(format!(
            "data has {} states / {} inputs, basis expects {n} / {m}",
            data.n, data.m
        )));
    }
    let p = nn + m;
    let count = data.len();
    if count < p {
        return Err(KoopmanError::TooFewSnapshots {
            needed: p,
            unknowns: p,
            have: count,
        });
    }
    // One row r = [w, z'] per snapshot, w = [z; u]; S = sum r r^T holds G = sum w w^T (its
    // first p x p), H = sum z' w^T (the rows below) and sum z'^2 (their diagonal).
    let q = p + nn;
    let mut gram = Gram::new(q);
    let mut w = vec![0.0; p];
    let mut xu = vec![0.0; n + m];
    let mut index = 0usize;
    let mut scratch = vec![0.0; basis.n_input_terms()];
    for seg in &data.segments {
        let l = seg.u.len() / m.max(1);
        if l == 0 {
            continue;
        }
        // lift the first state
        xu[..n].copy_from_slice(&seg.x[..n]);
        xu[n..].copy_from_slice(&seg.u[..m]);
        basis.lift(&xu, &mut w[..nn]);
        for k in 0..l {
            let u = &seg.u[k * m..(k + 1) * m];
            w[nn..].copy_from_slice(u);
            xu[..n].copy_from_slice(&seg.x[(k + 1) * n..(k + 2) * n]);
            xu[n..].copy_from_slice(u);
            let row = gram.next_row();
            row[..p].copy_from_slice(&w);
            let zn = &mut row[p..];
            basis.lift(&xu, zn);
            if !w.iter().chain(zn.iter()).all(|v| v.is_finite()) {
                return Err(KoopmanError::NonFinite(index));
            }
            // z_{k+1} = phi(x_{k+1}, u_{k+1}) is z'_k = phi(x_{k+1}, u_k) but for the
            // functions of the inputs (InputTerms)
            w[..nn].copy_from_slice(zn);
            if k + 1 < l {
                xu[n..].copy_from_slice(&seg.u[(k + 1) * m..(k + 2) * m]);
                basis.relift_inputs(&xu, &mut w[..nn], &mut scratch);
            }
            index += 1;
        }
    }
    let s = gram.finish();
    let g: Vec<f64> = (0..p * p).map(|k| s[(k / p, k % p)]).collect();
    let h: Vec<f64> = (0..nn * p).map(|k| s[(p + k / p, k % p)]).collect();
    let zz: Vec<f64> = (0..nn).map(|i| s[(p + i, p + i)]).collect();
    solve_normal_equations(&g, &h, &zz, count, nn, m, settings).map(|(a, b, stats)| KoopmanModel {
        a,
        b,
        dt,
        states: states.to_vec(),
        inputs: inputs.to_vec(),
        basis: basis.sources().to_vec(),
        stats,
    })
}

type Solved = (DMatrix<f64>, DMatrix<f64>, FitStats);

fn solve_normal_equations(
    g: &[f64],
    h: &[f64],
    zz: &[f64],
    count: usize,
    nn: usize,
    m: usize,
    settings: &FitSettings,
) -> Result<Solved, KoopmanError> {
    let p = nn + m;
    let kf = count as f64;
    // RMS scale of each regressor; a constant-zero regressor keeps scale 1.
    let scale: Vec<f64> = (0..p)
        .map(|i| {
            let s = (g[i * p + i] / kf).sqrt();
            if s > 0.0 && s.is_finite() {
                s
            } else {
                1.0
            }
        })
        .collect();
    let gs = DMatrix::from_fn(p, p, |i, j| {
        let (a, b) = if i <= j { (i, j) } else { (j, i) };
        g[a * p + b] / (kf * scale[a] * scale[b])
    });
    let hs = DMatrix::from_fn(nn, p, |i, j| h[i * p + j] / (kf * scale[j]));
    let eig = gs.symmetric_eigen();
    let lmax = eig.eigenvalues.iter().cloned().fold(0.0, f64::max);
    let lmin = eig
        .eigenvalues
        .iter()
        .cloned()
        .fold(f64::INFINITY, f64::min);
    let tol = PINV_TOLERANCE * lmax;
    let mut rank = 0;
    let inv: Vec<f64> = eig
        .eigenvalues
        .iter()
        .map(|&l| {
            if l > tol {
                rank += 1;
                1.0 / (l + settings.ridge)
            } else if settings.ridge > 0.0 {
                1.0 / (l.max(0.0) + settings.ridge)
            } else {
                0.0
            }
        })
        .collect();
    let v = &eig.eigenvectors;
    // Theta_s = Hs V diag(inv) V^T
    let mut vd = v.clone();
    for j in 0..p {
        for i in 0..p {
            vd[(i, j)] *= inv[j];
        }
    }
    let theta_s = &hs * (&vd * v.transpose());
    // undo the scaling: Theta = Theta_s D^-1
    let theta = DMatrix::from_fn(nn, p, |i, j| theta_s[(i, j)] / scale[j]);
    if !theta.iter().all(|x| x.is_finite()) {
        return Err(KoopmanError::NonFinite(count));
    }
    // residual: sum ||z' - Theta w||^2 per coordinate = zz - 2 Theta_i . H_i + Theta_i G Theta_i^T
    let gfull = DMatrix::from_fn(p, p, |i, j| {
        let (a, b) = if i <= j { (i, j) } else { (j, i) };
        g[a * p + b]
    });
    let hm = DMatrix::from_row_slice(nn, p, h);
    let tg = &theta * &gfull;
    let residual_rms = (0..nn)
        .map(|i| {
            let quad: f64 = (0..p).map(|j| tg[(i, j)] * theta[(i, j)]).sum();
            let cross: f64 = (0..p).map(|j| theta[(i, j)] * hm[(i, j)]).sum();
            ((zz[i] - 2.0 * cross + quad).max(0.0) / kf).sqrt()
        })
        .collect();
    let a = theta.columns(0, nn).into_owned();
    let b = theta.columns(nn, m).into_owned();
    let spectral_radius = spectral_radius(&a);
    let condition_number = if lmin > 0.0 {
        lmax / lmin
    } else {
        f64::INFINITY
    };
    Ok((
        a,
        b,
        FitStats {
            snapshots: count,
            residual_rms,
            condition_number,
            rank,
            spectral_radius,
        },
    ))
}

/// Largest eigenvalue modulus.
pub fn spectral_radius(a: &DMatrix<f64>) -> f64 {
    a.complex_eigenvalues()
        .iter()
        .map(|c| c.norm())
        .fold(0.0, f64::max)
}

impl KoopmanModel {
    /// Lifted dimension N.
    pub fn dim(&self) -> usize {
        self.a.nrows()
    }

    /// Horizon maps for `horizon_s` seconds (`M = round(horizon_s / dt)`, at least 1).
    pub fn horizon(
        &self,
        horizon_s: f64,
        variant: HorizonVariant,
    ) -> Result<HorizonMaps, KoopmanError> {
        let steps = ((horizon_s / self.dt).round() as usize).max(1);
        let nn = self.dim();
        let m = self.b.ncols();
        match variant {
            HorizonVariant::Discrete => {
                let p = matrix_power(&self.a, steps);
                // S = sum_{i<M} A^i by the recurrence S <- I + A S
                let mut s = DMatrix::<f64>::identity(nn, nn);
                for _ in 1..steps {
                    s = DMatrix::identity(nn, nn) + &self.a * &s;
                }
                let q = s * &self.b;
                Ok(HorizonMaps { steps, p, q })
            }
            HorizonVariant::Continuous => {
                let mut u = DMatrix::<f64>::identity(nn + m, nn + m);
                u.view_mut((0, 0), (nn, nn)).copy_from(&self.a);
                u.view_mut((0, nn), (nn, m)).copy_from(&self.b);
                let l = logm(&u).ok_or_else(|| {
                    KoopmanError::Continuous(
                        "the one-step operator has no real principal logarithm".into(),
                    )
                })? / self.dt;
                let ac = l.view((0, 0), (nn, nn)).into_owned();
                let bc = l.view((0, nn), (nn, m)).into_owned();
                let t = steps as f64 * self.dt;
                let p = (&ac * t).exp();
                let rhs = (&p - DMatrix::<f64>::identity(nn, nn)) * bc;
                let q = ac
                    .clone()
                    .lu()
                    .solve(&rhs)
                    .ok_or_else(|| KoopmanError::Continuous("A_c is singular".into()))?;
                if !q.iter().chain(p.iter()).all(|v| v.is_finite()) {
                    return Err(KoopmanError::Continuous("non-finite horizon maps".into()));
                }
                Ok(HorizonMaps { steps, p, q })
            }
        }
    }

    /// One-step prediction error RMS of the states over `data` (for validation gates and tests).
    pub fn one_step_state_rms(&self, basis: &Basis, data: &Dataset) -> f64 {
        let (n, m, nn) = (basis.n_states(), basis.n_inputs(), basis.dim());
        let mut xu = vec![0.0; n + m];
        let mut z = vec![0.0; nn];
        let (mut sum, mut count) = (0.0, 0usize);
        for (x, u, xn) in data.pairs() {
            xu[..n].copy_from_slice(x);
            xu[n..].copy_from_slice(u);
            basis.lift(&xu, &mut z);
            for i in 0..n {
                let mut pred: f64 = (0..nn).map(|j| self.a[(i, j)] * z[j]).sum();
                pred += (0..m).map(|j| self.b[(i, j)] * u[j]).sum::<f64>();
                sum += (pred - xn[i]).powi(2);
            }
            count += 1;
        }
        (sum / (count.max(1) * n) as f64).sqrt()
    }

    /// Multi-step prediction error over `data`: from every state `x_k` with `steps` recorded
    /// inputs after it in its segment, lift `phi(x_k, u_k)`, run `z <- A z + B u_{k+j}` for
    /// `steps` steps and compare `C z` with `x_{k+steps}`. Returns the mean over windows of the
    /// squared error with state `i` divided by `scale[i]` (so units do not weigh), or `None`
    /// when `data` has no window of that length. Used by the online refit's validation gate.
    pub fn multi_step_error(
        &self,
        basis: &Basis,
        data: &Dataset,
        steps: usize,
        scale: &[f64],
    ) -> Option<f64> {
        let (n, m, nn) = (basis.n_states(), basis.n_inputs(), basis.dim());
        let steps = steps.max(1);
        let mut xu = vec![0.0; n + m];
        let mut z = vec![0.0; nn];
        let mut zn = vec![0.0; nn];
        let (mut sum, mut windows) = (0.0, 0usize);
        for (xs, us) in data.segment_slices() {
            let len = us.len() / m.max(1);
            if len < steps {
                continue;
            }
            for k in 0..=(len - steps) {
                xu[..n].copy_from_slice(&xs[k * n..(k + 1) * n]);
                xu[n..].copy_from_slice(&us[k * m..(k + 1) * m]);
                basis.lift(&xu, &mut z);
                for j in 0..steps {
                    let u = &us[(k + j) * m..(k + j + 1) * m];
                    for r in 0..nn {
                        let mut acc = 0.0;
                        for c in 0..nn {
                            acc += self.a[(r, c)] * z[c];
                        }
                        for c in 0..m {
                            acc += self.b[(r, c)] * u[c];
                        }
                        zn[r] = acc;
                    }
                    std::mem::swap(&mut z, &mut zn);
                }
                let target = &xs[(k + steps) * n..(k + steps + 1) * n];
                let mut e = 0.0;
                for i in 0..n {
                    let s = if scale[i] > 0.0 { scale[i] } else { 1.0 };
                    e += ((z[i] - target[i]) / s).powi(2);
                }
                sum += e;
                windows += 1;
            }
        }
        if windows == 0 {
            None
        } else {
            Some(sum / windows as f64)
        }
    }

    /// Serialise as YAML.
    pub fn to_yaml(&self) -> Result<String, KoopmanError> {
        serde_yaml_ng::to_string(&ModelFile::from(self))
            .map_err(|e| KoopmanError::File(e.to_string()))
    }

    /// Parse from YAML (as written by [`Self::to_yaml`]); checks shapes.
    pub fn from_yaml(text: &str) -> Result<Self, KoopmanError> {
        let f: ModelFile =
            serde_yaml_ng::from_str(text).map_err(|e| KoopmanError::File(e.to_string()))?;
        f.into_model()
    }
}

/// On-disk form of a model: rows as nested lists so the file is readable.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct ModelFile {
    format: String,
    dt: f64,
    states: Vec<String>,
    inputs: Vec<String>,
    basis: Vec<String>,
    a: Vec<Vec<f64>>,
    b: Vec<Vec<f64>>,
    stats: FitStats,
}

const MODEL_FORMAT: &str = "knr-koopman-v1";

fn rows(m: &DMatrix<f64>) -> Vec<Vec<f64>> {
    (0..m.nrows())
        .map(|i| m.row(i).iter().copied().collect())
        .collect()
}

impl From<&KoopmanModel> for ModelFile {
    fn from(k: &KoopmanModel) -> Self {
        ModelFile {
            format: MODEL_FORMAT.into(),
            dt: k.dt,
            states: k.states.clone(),
            inputs: k.inputs.clone(),
            basis: k.basis.clone(),
            a: rows(&k.a),
            b: rows(&k.b),
            stats: k.stats.clone(),
        }
    }
}

impl ModelFile {
    fn into_model(self) -> Result<KoopmanModel, KoopmanError> {
        let bad = |s: String| Err(KoopmanError::File(s));
        if self.format != MODEL_FORMAT {
            return bad(format!(
                "format is \"{}\", expected \"{MODEL_FORMAT}\"",
                self.format
            ));
        }
        let nn = self.basis.len();
        let m = self.inputs.len();
        if self.a.len() != nn || self.a.iter().any(|r| r.len() != nn) {
            return bad(format!(
                "a must be {nn} x {nn} (one row per basis function)"
            ));
        }
        if self.b.len() != nn || self.b.iter().any(|r| r.len() != m) {
            return bad(format!("b must be {nn} x {m}"));
        }
        if !(self.dt > 0.0 && self.dt.is_finite()) {
            return bad(format!("dt must be positive, is {}", self.dt));
        }
        let flat = |v: &[Vec<f64>], c: usize| {
            DMatrix::from_row_iterator(v.len(), c, v.iter().flatten().copied())
        };
        let a = flat(&self.a, nn);
        let b = flat(&self.b, m);
        if !a.iter().chain(b.iter()).all(|v| v.is_finite()) {
            return bad("non-finite entries in a or b".into());
        }
        Ok(KoopmanModel {
            a,
            b,
            dt: self.dt,
            states: self.states,
            inputs: self.inputs,
            basis: self.basis,
            stats: self.stats,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn s(v: &[&str]) -> Vec<String> {
        v.iter().map(|x| x.to_string()).collect()
    }

    /// Data from a known linear system, basis = states: EDMD recovers A and B.
    #[test]
    fn edmd_recovers_linear_system() {
        let a = DMatrix::from_row_slice(3, 3, &[0.95, 0.1, 0.0, -0.1, 0.9, 0.05, 0.02, 0.0, 1.01]);
        let b = DMatrix::from_row_slice(3, 2, &[0.1, 0.0, 0.0, 0.2, 0.05, -0.1]);
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut data = Dataset::new(3, 2);
        for _ in 0..10 {
            let mut x = DMatrix::from_fn(3, 1, |_, _| rng.random_range(-1.0..1.0));
            data.begin_segment(x.as_slice());
            for _ in 0..200 {
                let u = DMatrix::from_fn(2, 1, |_, _| rng.random_range(-1.0..1.0));
                x = &a * &x + &b * &u;
                data.push(u.as_slice(), x.as_slice());
            }
        }
        let st = s(&["x1", "x2", "x3"]);
        let inp = s(&["u1", "u2"]);
        let basis = Basis::new(&st, &st, &inp).unwrap();
        let model = fit(&basis, &data, 0.01, &st, &inp, &FitSettings { ridge: 0.0 }).unwrap();
        assert!(
            (&model.a - &a).amax() < 1e-9,
            "A error {}",
            (&model.a - &a).amax()
        );
        assert!(
            (&model.b - &b).amax() < 1e-9,
            "B error {}",
            (&model.b - &b).amax()
        );
        assert_eq!(model.stats.snapshots, 2000);
        assert_eq!(model.stats.rank, 5);
        assert!(model.stats.residual_rms.iter().all(|r| *r < 1e-6));
        assert!((model.stats.spectral_radius - spectral_radius(&a)).abs() < 1e-9);
        // continuous variant agrees with discrete for an integer horizon
        let d = model.horizon(0.15, HorizonVariant::Discrete).unwrap();
        let c = model.horizon(0.15, HorizonVariant::Continuous).unwrap();
        assert_eq!(d.steps, 15);
        assert!((&d.p - &c.p).amax() < 1e-8 && (&d.q - &c.q).amax() < 1e-8);
    }

    /// The shipped crane's basis (its `sin` and `cos` shared with the input term
    /// `F*cos(theta)`), states and inputs.
    fn crane_basis() -> (Basis, Vec<String>, Vec<String>) {
        let path = format!("{}/config/overhead_crane.yaml", env!("CARGO_MANIFEST_DIR"));
        let cfg = crate::config::Config::load(std::path::Path::new(&path)).unwrap();
        let (st, inp) = (cfg.plant.states, cfg.plant.inputs);
        (Basis::new(&cfg.koopman.basis, &st, &inp).unwrap(), st, inp)
    }

    /// `relift_inputs` after a lift at another input is the lift at this one, bit for bit.
    #[test]
    fn relift_inputs_is_the_lift_at_the_new_input() {
        let (basis, _, _) = crane_basis();
        assert_eq!(basis.n_input_terms(), 1);
        let mut rng = ChaCha8Rng::seed_from_u64(31);
        let (mut z, mut want, mut scratch) = ([0.0; 9], [0.0; 9], [0.0; 1]);
        for _ in 0..200 {
            let mut xu: Vec<f64> = (0..5).map(|_| rng.random_range(-3.0..3.0)).collect();
            basis.lift(&xu, &mut z);
            xu[4] = rng.random_range(-50.0..50.0);
            basis.relift_inputs(&xu, &mut z, &mut scratch);
            basis.lift(&xu, &mut want);
            assert_eq!(z.map(f64::to_bits), want.map(f64::to_bits));
        }
    }

    /// The fit of trajectories (each next snapshot's lift taken from the last one's `z'`) is the
    /// fit of the same snapshots each lifted on its own (one segment per snapshot), bit for bit.
    #[test]
    fn fit_of_trajectories_is_the_fit_of_single_snapshots() {
        let (basis, st, inp) = crane_basis();
        let mut rng = ChaCha8Rng::seed_from_u64(32);
        let (mut whole, mut single) = (Dataset::new(4, 1), Dataset::new(4, 1));
        for _ in 0..3 {
            let mut x: Vec<f64> = (0..4).map(|_| rng.random_range(-1.0..1.0)).collect();
            whole.begin_segment(&x);
            for _ in 0..50 {
                let u = [rng.random_range(-50.0..50.0)];
                let xn: Vec<f64> = x.iter().map(|v| v + rng.random_range(-0.1..0.1)).collect();
                whole.push(&u, &xn);
                single.begin_segment(&x);
                single.push(&u, &xn);
                x = xn;
            }
        }
        let settings = FitSettings { ridge: 1e-8 };
        let a = fit(&basis, &whole, 0.01, &st, &inp, &settings).unwrap();
        let b = fit(&basis, &single, 0.01, &st, &inp, &settings).unwrap();
        let bits = |m: &DMatrix<f64>| m.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert_eq!((bits(&a.a), bits(&a.b)), (bits(&b.a), bits(&b.b)));
    }

    #[test]
    fn input_dependent_basis_pairs_next_state_with_same_input() {
        // x+ = x + u*cos(x)*dt exactly representable with basis [x, u*cos(x)]: z' = phi(x+, u)
        // contains u*cos(x+), which is not, so check the state row only.
        let st = s(&["x"]);
        let inp = s(&["u"]);
        let basis = Basis::new(&s(&["x", "u*cos(x)"]), &st, &inp).unwrap();
        assert!(basis.depends_on_inputs());
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut data = Dataset::new(1, 1);
        for _ in 0..5 {
            let mut x: f64 = rng.random_range(-1.0..1.0);
            data.begin_segment(&[x]);
            for _ in 0..100 {
                let u: f64 = rng.random_range(-1.0..1.0);
                x += u * x.cos() * 0.01;
                data.push(&[u], &[x]);
            }
        }
        let model = fit(&basis, &data, 0.01, &st, &inp, &FitSettings { ridge: 0.0 }).unwrap();
        assert!((model.a[(0, 0)] - 1.0).abs() < 1e-9 && (model.a[(0, 1)] - 0.01).abs() < 1e-9);
        assert!(model.b[(0, 0)].abs() < 1e-9);
        assert!(model.one_step_state_rms(&basis, &data) < 1e-12);
    }

    #[test]
    fn basis_must_start_with_states() {
        let err = Basis::new(&s(&["x2", "x1"]), &s(&["x1", "x2"]), &s(&["u"])).unwrap_err();
        assert!(err.to_string().contains("function 0 is \"x2\""), "{err}");
    }

    #[test]
    fn redundant_basis_is_rank_deficient_not_an_error() {
        let st = s(&["x"]);
        let inp = s(&["u"]);
        let basis = Basis::new(&s(&["x", "2*x"]), &st, &inp).unwrap();
        let mut data = Dataset::new(1, 1);
        data.begin_segment(&[0.5]);
        let mut x: f64 = 0.5;
        for k in 0..50 {
            let u = ((k * 7919) % 13) as f64 / 13.0 - 0.5;
            x = 0.9 * x + 0.1 * u;
            data.push(&[u], &[x]);
        }
        let model = fit(&basis, &data, 0.01, &st, &inp, &FitSettings { ridge: 0.0 }).unwrap();
        assert_eq!(model.stats.rank, 2);
        assert!(model.stats.condition_number > 1e12);
        assert!(model.one_step_state_rms(&basis, &data) < 1e-9);
    }

    #[test]
    fn too_few_snapshots_and_nan_are_errors() {
        let st = s(&["x"]);
        let inp = s(&["u"]);
        let basis = Basis::new(&st, &st, &inp).unwrap();
        let mut data = Dataset::new(1, 1);
        data.begin_segment(&[0.0]);
        data.push(&[1.0], &[0.1]);
        assert!(matches!(
            fit(&basis, &data, 0.01, &st, &inp, &FitSettings::default()),
            Err(KoopmanError::TooFewSnapshots { .. })
        ));
        data.push(&[f64::NAN], &[0.1]);
        data.push(&[1.0], &[0.2]);
        assert!(matches!(
            fit(&basis, &data, 0.01, &st, &inp, &FitSettings::default()),
            Err(KoopmanError::NonFinite(1))
        ));
    }

    #[test]
    fn model_yaml_round_trip_is_exact() {
        let model = KoopmanModel {
            a: DMatrix::from_row_slice(2, 2, &[0.1 + 0.2, -1.0 / 3.0, 1e-300, 12345.678901234567]),
            b: DMatrix::from_row_slice(2, 1, &[std::f64::consts::PI, -0.0]),
            dt: 0.01,
            states: s(&["x"]),
            inputs: s(&["u"]),
            basis: s(&["x", "x^2"]),
            stats: FitStats {
                snapshots: 10,
                residual_rms: vec![1e-3, 2e-3],
                condition_number: 12.5,
                rank: 3,
                spectral_radius: 0.99,
            },
        };
        let text = model.to_yaml().unwrap();
        let back = KoopmanModel::from_yaml(&text).unwrap();
        assert_eq!(back.a, model.a);
        assert_eq!(back.b, model.b);
        assert_eq!(back.stats, model.stats);
        assert!(KoopmanModel::from_yaml(&text.replace("knr-koopman-v1", "v0")).is_err());
    }
}
