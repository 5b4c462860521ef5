//! Plants: continuous-time dynamics `x' = f(x, u)` with exact Jacobians, and a fixed-step RK4
//! integrator.
//!
//! Why a trait with Jacobians: the classical NR baseline needs `dg/du`, either by finite
//! differences of look-ahead simulations or by integrating the sensitivity ODE
//! `S' = f_x S + f_u` beside the state (paper, Sec. II, method 2). The built-in plants are written
//! out by hand (they are on the hot path of the NR baseline, thousands of evaluations per tick);
//! the expression-defined [`OdePlant`] gets its Jacobians by symbolic differentiation.
//!
//! Plants are autonomous (no explicit time) and never allocate in `f` / `jacobians`.

use crate::expr::{ExprError, Program};

/// A continuous-time plant `x' = f(x, u)`.
pub trait Plant: Send + Sync {
    /// State names in order (used as variable names in expressions).
    fn state_names(&self) -> &[String];
    /// Input names in order.
    fn input_names(&self) -> &[String];
    /// Number of states n.
    fn n_states(&self) -> usize {
        self.state_names().len()
    }
    /// Number of inputs m.
    fn n_inputs(&self) -> usize {
        self.input_names().len()
    }
    /// `dx = f(x, u)`.
    fn f(&self, x: &[f64], u: &[f64], dx: &mut [f64]);
    /// `fx = df/dx` (n x n, row-major) and `fu = df/du` (n x m, row-major).
    fn jacobians(&self, x: &[f64], u: &[f64], fx: &mut [f64], fu: &mut [f64]);
    /// `f` and both Jacobians at one point, as the sensitivity look-ahead needs them each stage.
    /// The built-ins with `sin(theta)` override it to take `sin_cos` once instead of twice (half
    /// the time of the car's NR run went to `sin_cos`); the values are the same bits as from
    /// `f` and `jacobians`.
    fn f_and_jacobians(
        &self,
        x: &[f64],
        u: &[f64],
        dx: &mut [f64],
        fx: &mut [f64],
        fu: &mut [f64],
    ) {
        self.f(x, u, dx);
        self.jacobians(x, u, fx, fu);
    }
    /// `f` for states side by side: `ys` (count x n), each with its input in `us` (count x m),
    /// into `dys` (count x n). [`Rk4::step`] on the states one after the other with this as its
    /// right-hand side steps them in lockstep: each stage for all of them, then the next.
    ///
    /// Why side by side: one trajectory's stages depend on each other, and a plant's `f` is a
    /// short chain of dependent flops, so a single trajectory leaves the core waiting on
    /// latencies (perf: VdP's `f` and the RK4 loop were 56% of a KNR run). Independent
    /// trajectories (the paper's trials, the finite-difference look-aheads) interleaved stage by
    /// stage fill the pipelines, and each state's arithmetic is its own `Rk4::step`'s, so the
    /// results are the same bits.
    ///
    /// This and [`rk4_steps`](Self::rk4_steps) are provided, not overridden: a provided method
    /// is compiled for each plant type, so inside it `f` is a static call the compiler inlines,
    /// and a `dyn Plant` costs one indirect call per batch or per RK4 run instead of one per
    /// stage (the crane's closed loop: a quarter of its KNR run was RK4 stages, one `f` call
    /// through the vtable each).
    fn f_batch(&self, ys: &[f64], us: &[f64], dys: &mut [f64]) {
        let (n, m) = (self.n_states(), self.n_inputs());
        let states = ys.chunks_exact(n).zip(dys.chunks_exact_mut(n));
        for ((y, dy), u) in states.zip(us.chunks_exact(m)) {
            self.f(y, u, dy);
        }
    }
    /// `steps` RK4 steps of size `h` of `x' = f(x, u)`, `u` held, in place, with `rk`'s scratch.
    ///
    /// Up to four states the stages live on the stack, where the compiler keeps them in
    /// registers (the closed loop's plant is one chain of dependent stages).
    fn rk4_steps(&self, rk: &mut Rk4, x: &mut [f64], u: &[f64], h: f64, steps: usize) {
        match x.len() {
            1 => rk4_steps_fixed::<1>(x, h, steps, |y, dy| self.f(y, u, dy)),
            2 => rk4_steps_fixed::<2>(x, h, steps, |y, dy| self.f(y, u, dy)),
            3 => rk4_steps_fixed::<3>(x, h, steps, |y, dy| self.f(y, u, dy)),
            4 => rk4_steps_fixed::<4>(x, h, steps, |y, dy| self.f(y, u, dy)),
            _ => {
                for _ in 0..steps {
                    rk.step(x, h, |y, dy| self.f(y, u, dy));
                }
            }
        }
    }
}

fn names(v: &[&str]) -> Vec<String> {
    v.iter().map(|s| s.to_string()).collect()
}

/// One parameter of a built-in plant (`plant.params.<name>` in the config).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlantParam {
    /// Name in `plant.params`.
    pub name: &'static str,
    /// Default value.
    pub default: f64,
    /// Unit (empty: dimensionless).
    pub unit: &'static str,
    /// What it is.
    pub doc: &'static str,
}

/// What the config and the tools know about a built-in plant: its `plant.model` name, state and
/// input names with units, and parameters with defaults. Written once, here, beside the
/// dynamics; the config, the ROS parameters, the README reference and the recordings' units read
/// it from [`BUILTINS`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BuiltinPlant {
    /// The `plant.model` name.
    pub name: &'static str,
    /// State names in order.
    pub states: &'static [&'static str],
    /// State units, one per state.
    pub state_units: &'static [&'static str],
    /// Input names in order.
    pub inputs: &'static [&'static str],
    /// Input units, one per input.
    pub input_units: &'static [&'static str],
    /// Parameters, in the order of the plant's constructor.
    pub params: &'static [PlantParam],
}

impl BuiltinPlant {
    /// State names as owned strings.
    pub fn state_names(&self) -> Vec<String> {
        names(self.states)
    }
    /// Input names as owned strings.
    pub fn input_names(&self) -> Vec<String> {
        names(self.inputs)
    }
    /// Default value of parameter `i`.
    fn default_param(&self, i: usize) -> f64 {
        self.params[i].default
    }
}

/// The built-in plants.
pub const BUILTINS: &[&BuiltinPlant] = &[&VanDerPol::SPEC, &OverheadCrane::SPEC, &DiffDrive::SPEC];

/// The built-in plant called `name`.
pub fn builtin(name: &str) -> Option<&'static BuiltinPlant> {
    BUILTINS.iter().copied().find(|b| b.name == name)
}

/// Van der Pol oscillator with input on the velocity: `x1' = x2`,
/// `x2' = -x1 + mu (1 - x1^2) x2 + u1` (paper Example 1 has mu = 1).
#[derive(Clone, Debug)]
pub struct VanDerPol {
    /// Damping parameter mu (dimensionless; default: [`VanDerPol::SPEC`]).
    pub mu: f64,
    states: Vec<String>,
    inputs: Vec<String>,
}

impl VanDerPol {
    /// Names, units and parameters.
    pub const SPEC: BuiltinPlant = BuiltinPlant {
        name: "van_der_pol",
        states: &["x1", "x2"],
        state_units: &["", ""],
        inputs: &["u1"],
        input_units: &[""],
        params: &[PlantParam {
            name: "mu",
            default: 1.0,
            unit: "",
            doc: "Van der Pol damping mu",
        }],
    };

    /// New oscillator with parameter `mu`.
    pub fn new(mu: f64) -> Self {
        Self {
            mu,
            states: Self::SPEC.state_names(),
            inputs: Self::SPEC.input_names(),
        }
    }
}

impl Default for VanDerPol {
    fn default() -> Self {
        Self::new(Self::SPEC.default_param(0))
    }
}

impl Plant for VanDerPol {
    fn state_names(&self) -> &[String] {
        &self.states
    }
    fn input_names(&self) -> &[String] {
        &self.inputs
    }
    fn f(&self, x: &[f64], u: &[f64], dx: &mut [f64]) {
        dx[0] = x[1];
        dx[1] = -x[0] + self.mu * (1.0 - x[0] * x[0]) * x[1] + u[0];
    }
    fn jacobians(&self, x: &[f64], _u: &[f64], fx: &mut [f64], fu: &mut [f64]) {
        fx[0] = 0.0;
        fx[1] = 1.0;
        fx[2] = -1.0 - 2.0 * self.mu * x[0] * x[1];
        fx[3] = self.mu * (1.0 - x[0] * x[0]);
        fu[0] = 0.0;
        fu[1] = 1.0;
    }
}

/// Planar overhead crane (paper Example 2): trolley of mass `M` driven by force `F`, payload `m`
/// on a rigid rod of length `l`. States `[x, xdot, theta, thetadot]` (m, m/s, rad, rad/s),
/// input `[F]` (N). From
/// `(M+m) x'' + m l th'' cos th - m l th'^2 sin th = F` and
/// `m l^2 th'' + m l cos th x'' + m g l sin th = 0`:
/// `x'' = (F + m sin th (l th'^2 + g cos th)) / (M + m sin^2 th)`, `th'' = -(cos th x'' + g sin th) / l`.
#[derive(Clone, Debug)]
pub struct OverheadCrane {
    /// Trolley mass (kg; defaults of all four: [`OverheadCrane::SPEC`]).
    pub big_m: f64,
    /// Payload mass (kg).
    pub m: f64,
    /// Rod length (m).
    pub l: f64,
    /// Gravity (m/s^2).
    pub g: f64,
    states: Vec<String>,
    inputs: Vec<String>,
}

impl OverheadCrane {
    /// Names, units and parameters.
    pub const SPEC: BuiltinPlant = BuiltinPlant {
        name: "overhead_crane",
        states: &["x", "xdot", "theta", "thetadot"],
        state_units: &["m", "m/s", "rad", "rad/s"],
        inputs: &["F"],
        input_units: &["N"],
        params: &[
            PlantParam {
                name: "M",
                default: 6.5,
                unit: "kg",
                doc: "crane trolley mass M",
            },
            PlantParam {
                name: "m",
                default: 0.5,
                unit: "kg",
                doc: "crane load mass m",
            },
            PlantParam {
                name: "l",
                default: 0.75,
                unit: "m",
                doc: "crane rope length l",
            },
            PlantParam {
                name: "g",
                default: 9.81,
                unit: "m/s^2",
                doc: "gravity g",
            },
        ],
    };

    /// New crane with the given parameters.
    pub fn new(big_m: f64, m: f64, l: f64, g: f64) -> Self {
        Self {
            big_m,
            m,
            l,
            g,
            states: Self::SPEC.state_names(),
            inputs: Self::SPEC.input_names(),
        }
    }
}

impl Default for OverheadCrane {
    fn default() -> Self {
        let p = |i| Self::SPEC.default_param(i);
        Self::new(p(0), p(1), p(2), p(3))
    }
}

impl Plant for OverheadCrane {
    fn state_names(&self) -> &[String] {
        &self.states
    }
    fn input_names(&self) -> &[String] {
        &self.inputs
    }
    fn f(&self, x: &[f64], u: &[f64], dx: &mut [f64]) {
        self.f_at(libm::sincos(x[2]), x, u, dx);
    }
    fn jacobians(&self, x: &[f64], u: &[f64], fx: &mut [f64], fu: &mut [f64]) {
        self.jacobians_at(libm::sincos(x[2]), x, u, fx, fu);
    }
    fn f_and_jacobians(
        &self,
        x: &[f64],
        u: &[f64],
        dx: &mut [f64],
        fx: &mut [f64],
        fu: &mut [f64],
    ) {
        let sc = libm::sincos(x[2]);
        self.f_at(sc, x, u, dx);
        self.jacobians_at(sc, x, u, fx, fu);
    }
}

impl OverheadCrane {
    /// `f` with `(sin theta, cos theta)` given.
    #[inline]
    fn f_at(&self, (s, c): (f64, f64), x: &[f64], u: &[f64], dx: &mut [f64]) {
        let w = x[3];
        let den = self.big_m + self.m * s * s;
        let xdd = (u[0] + self.m * s * (self.l * w * w + self.g * c)) / den;
        dx[0] = x[1];
        dx[1] = xdd;
        dx[2] = w;
        // times 1/l, which does not wait for xdd, instead of a second division on the chain
        // from theta to dx (about 10% of the crane's NR run)
        dx[3] = -(c * xdd + self.g * s) * (1.0 / self.l);
    }
    /// `jacobians` with `(sin theta, cos theta)` given.
    #[inline]
    fn jacobians_at(
        &self,
        (s, c): (f64, f64),
        x: &[f64],
        u: &[f64],
        fx: &mut [f64],
        fu: &mut [f64],
    ) {
        let w = x[3];
        let (mm, l, g) = (self.m, self.l, self.g);
        let den = self.big_m + mm * s * s;
        let num = u[0] + mm * s * (l * w * w + g * c);
        let xdd = num / den;
        // d xdd / d theta, d thetadot, d F
        let dnum_dth = mm * c * (l * w * w + g * c) - mm * s * g * s;
        let dden_dth = 2.0 * mm * s * c;
        let xdd_th = dnum_dth / den - num * dden_dth / (den * den);
        let xdd_w = mm * s * 2.0 * l * w / den;
        let xdd_f = 1.0 / den;
        fx[..16].fill(0.0);
        fx[1] = 1.0; // x' = xdot
        fx[4 + 2] = xdd_th;
        fx[4 + 3] = xdd_w;
        fx[8 + 3] = 1.0; // theta' = thetadot
        fx[12 + 2] = -(-s * xdd + c * xdd_th + g * c) / l;
        fx[12 + 3] = -(c * xdd_w) / l;
        fu[0] = 0.0;
        fu[1] = xdd_f;
        fu[2] = 0.0;
        fu[3] = -c * xdd_f / l;
    }
}

/// Differentially driven car (paper Example 3): states `[x, y, theta]` (m, m, rad), inputs
/// `[wL, wR]` wheel speeds (rad/s); wheel radius `rho` (m) and track width `D` (m), defaults in
/// [`DiffDrive::SPEC`].
#[derive(Clone, Debug)]
pub struct DiffDrive {
    /// Wheel radius (m).
    pub rho: f64,
    /// Distance between the wheels (m).
    pub d: f64,
    states: Vec<String>,
    inputs: Vec<String>,
}

impl DiffDrive {
    /// Names, units and parameters.
    pub const SPEC: BuiltinPlant = BuiltinPlant {
        name: "diff_drive",
        states: &["x", "y", "theta"],
        state_units: &["m", "m", "rad"],
        inputs: &["wL", "wR"],
        input_units: &["rad/s", "rad/s"],
        params: &[
            PlantParam {
                name: "rho",
                default: 0.1,
                unit: "m",
                doc: "car wheel radius rho",
            },
            PlantParam {
                name: "D",
                default: 0.4,
                unit: "m",
                doc: "car track width D",
            },
        ],
    };

    /// New car.
    pub fn new(rho: f64, d: f64) -> Self {
        Self {
            rho,
            d,
            states: Self::SPEC.state_names(),
            inputs: Self::SPEC.input_names(),
        }
    }
}

impl Default for DiffDrive {
    fn default() -> Self {
        Self::new(Self::SPEC.default_param(0), Self::SPEC.default_param(1))
    }
}

impl Plant for DiffDrive {
    fn state_names(&self) -> &[String] {
        &self.states
    }
    fn input_names(&self) -> &[String] {
        &self.inputs
    }
    fn f(&self, x: &[f64], u: &[f64], dx: &mut [f64]) {
        self.f_at(libm::sincos(x[2]), u, dx);
    }
    fn jacobians(&self, x: &[f64], u: &[f64], fx: &mut [f64], fu: &mut [f64]) {
        self.jacobians_at(libm::sincos(x[2]), u, fx, fu);
    }
    fn f_and_jacobians(
        &self,
        x: &[f64],
        u: &[f64],
        dx: &mut [f64],
        fx: &mut [f64],
        fu: &mut [f64],
    ) {
        let sc = libm::sincos(x[2]);
        self.f_at(sc, u, dx);
        self.jacobians_at(sc, u, fx, fu);
    }
}

impl DiffDrive {
    /// `f` with `(sin theta, cos theta)` given.
    #[inline]
    fn f_at(&self, (s, c): (f64, f64), u: &[f64], dx: &mut [f64]) {
        let v = 0.5 * self.rho * (u[0] + u[1]);
        dx[0] = v * c;
        dx[1] = v * s;
        dx[2] = self.rho / self.d * (u[1] - u[0]);
    }
    /// `jacobians` with `(sin theta, cos theta)` given.
    #[inline]
    fn jacobians_at(&self, (s, c): (f64, f64), u: &[f64], fx: &mut [f64], fu: &mut [f64]) {
        let v = 0.5 * self.rho * (u[0] + u[1]);
        fx[..9].fill(0.0);
        fx[2] = -v * s;
        fx[3 + 2] = v * c;
        let k = 0.5 * self.rho;
        fu[0] = k * c;
        fu[1] = k * c;
        fu[2] = k * s;
        fu[3] = k * s;
        fu[4] = -self.rho / self.d;
        fu[5] = self.rho / self.d;
    }
}

/// A plant defined entirely by expressions: `dynamics[i]` is `dx_i/dt` as a function of the
/// named states and inputs. Jacobians are exact (symbolic).
#[derive(Clone, Debug)]
pub struct OdePlant {
    states: Vec<String>,
    inputs: Vec<String>,
    program: Program,
}

impl OdePlant {
    /// Compile the right-hand side. `dynamics.len()` must equal `states.len()`.
    pub fn new(
        states: &[String],
        inputs: &[String],
        dynamics: &[String],
    ) -> Result<Self, ExprError> {
        let vars: Vec<&str> = states.iter().chain(inputs).map(String::as_str).collect();
        let srcs: Vec<&str> = dynamics.iter().map(String::as_str).collect();
        let program = Program::compile(&srcs, &vars, &vars)?;
        Ok(Self {
            states: states.to_vec(),
            inputs: inputs.to_vec(),
            program,
        })
    }
}

/// Run `f` on a zeroed scratch buffer of `len` values: on the stack (`N` values) when it fits,
/// else on the heap. An [`OdePlant`] uses 64 values for `f` (n + m <= 64) and 1024 for the
/// Jacobians (`(n + m) + n + n (n + m)` values, i.e. n + m up to about 30) without allocating.
fn with_scratch<const N: usize, R>(len: usize, f: impl FnOnce(&mut [f64]) -> R) -> R {
    if len <= N {
        let mut stack = [0.0; N];
        f(&mut stack[..len])
    } else {
        f(&mut vec![0.0; len])
    }
}

impl Plant for OdePlant {
    fn state_names(&self) -> &[String] {
        &self.states
    }
    fn input_names(&self) -> &[String] {
        &self.inputs
    }
    fn f(&self, x: &[f64], u: &[f64], dx: &mut [f64]) {
        let n = x.len();
        with_scratch::<64, _>(n + u.len(), |vars| {
            vars[..n].copy_from_slice(x);
            vars[n..].copy_from_slice(u);
            self.program.eval(vars, dx);
        });
    }
    fn jacobians(&self, x: &[f64], u: &[f64], fx: &mut [f64], fu: &mut [f64]) {
        let (n, m) = (x.len(), u.len());
        let k = n + m;
        // [x, u] | values (n) | full Jacobian n x (n + m), split into fx and fu below
        with_scratch::<1024, _>(k + n + n * k, |buf| {
            let (vars, rest) = buf.split_at_mut(k);
            let (values, jac) = rest.split_at_mut(n);
            vars[..n].copy_from_slice(x);
            vars[n..].copy_from_slice(u);
            self.program.eval_with_jacobian(vars, values, jac);
            for i in 0..n {
                fx[i * n..(i + 1) * n].copy_from_slice(&jac[i * k..i * k + n]);
                fu[i * m..(i + 1) * m].copy_from_slice(&jac[i * k + n..(i + 1) * k]);
            }
        });
    }
}

/// A plant whose inputs pass through gains first: `x' = f(x, g .* u)` (`plant.input_gain`). A
/// worn actuator or a slipping wheel is a plant whose input acts less than it did; the wrapper
/// makes that one setting for every model, built-in or `ode`, instead of one parameter per
/// plant. `fu` is the inner one scaled column by column (chain rule); nothing allocates.
pub struct InputGain {
    inner: std::sync::Arc<dyn Plant>,
    gain: Vec<f64>,
}

impl InputGain {
    /// `inner` with one gain per input (`gain.len()` must equal its input count).
    pub fn new(inner: std::sync::Arc<dyn Plant>, gain: Vec<f64>) -> Self {
        assert_eq!(gain.len(), inner.n_inputs(), "one gain per input");
        Self { inner, gain }
    }
}

impl Plant for InputGain {
    fn state_names(&self) -> &[String] {
        self.inner.state_names()
    }
    fn input_names(&self) -> &[String] {
        self.inner.input_names()
    }
    fn f(&self, x: &[f64], u: &[f64], dx: &mut [f64]) {
        with_scratch::<16, _>(u.len(), |ug| {
            for ((g, u), v) in self.gain.iter().zip(u).zip(ug.iter_mut()) {
                *v = g * u;
            }
            self.inner.f(x, ug, dx);
        });
    }
    fn jacobians(&self, x: &[f64], u: &[f64], fx: &mut [f64], fu: &mut [f64]) {
        let m = u.len();
        with_scratch::<16, _>(m, |ug| {
            for ((g, u), v) in self.gain.iter().zip(u).zip(ug.iter_mut()) {
                *v = g * u;
            }
            self.inner.jacobians(x, ug, fx, fu);
        });
        for (i, d) in fu.iter_mut().enumerate() {
            *d *= self.gain[i % m];
        }
    }
}

/// Preallocated scratch for classical fixed-step RK4 on a state of fixed dimension.
#[derive(Clone, Debug)]
pub struct Rk4 {
    k1: Vec<f64>,
    k2: Vec<f64>,
    k3: Vec<f64>,
    k4: Vec<f64>,
    tmp: Vec<f64>,
}

impl Rk4 {
    /// Scratch for dimension `dim`.
    pub fn new(dim: usize) -> Self {
        Self {
            k1: vec![0.0; dim],
            k2: vec![0.0; dim],
            k3: vec![0.0; dim],
            k4: vec![0.0; dim],
            tmp: vec![0.0; dim],
        }
    }

    /// Dimension this scratch was made for.
    pub fn dim(&self) -> usize {
        self.k1.len()
    }

    /// One RK4 step of size `h` of the autonomous ODE `y' = rhs(y)`, in place.
    pub fn step(&mut self, y: &mut [f64], h: f64, rhs: impl FnMut(&[f64], &mut [f64])) {
        debug_assert_eq!(y.len(), self.k1.len());
        let Self {
            k1,
            k2,
            k3,
            k4,
            tmp,
        } = self;
        rk4_step(y, [k1, k2, k3, k4], tmp, h, rhs);
    }

    /// Advance the plant by `duration` seconds with input `u` held, in `substeps` equal RK4 steps.
    pub fn advance(
        &mut self,
        plant: &dyn Plant,
        x: &mut [f64],
        u: &[f64],
        duration: f64,
        substeps: usize,
    ) {
        let steps = substeps.max(1);
        plant.rk4_steps(self, x, u, duration / steps as f64, steps);
    }
}

/// One classical RK4 step of `y' = rhs(y)` in place, with the stages in `k` and `tmp` (each
/// `y.len()` long): the one implementation of the step, for [`Rk4`]'s heap scratch and for
/// callers that keep small fixed-size scratch on the stack (then, inlined, the loops have
/// constant bounds and unroll).
#[inline(always)]
pub fn rk4_step(
    y: &mut [f64],
    k: [&mut [f64]; 4],
    tmp: &mut [f64],
    h: f64,
    mut rhs: impl FnMut(&[f64], &mut [f64]),
) {
    let d = y.len();
    let [k1, k2, k3, k4] = k;
    let (k1, k2, k3, k4, tmp) = (
        &mut k1[..d],
        &mut k2[..d],
        &mut k3[..d],
        &mut k4[..d],
        &mut tmp[..d],
    );
    rhs(y, k1);
    for i in 0..d {
        tmp[i] = y[i] + 0.5 * h * k1[i];
    }
    rhs(tmp, k2);
    for i in 0..d {
        tmp[i] = y[i] + 0.5 * h * k2[i];
    }
    rhs(tmp, k3);
    for i in 0..d {
        tmp[i] = y[i] + h * k3[i];
    }
    rhs(tmp, k4);
    let h6 = h / 6.0;
    for i in 0..d {
        y[i] += h6 * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i]);
    }
}

/// `steps` RK4 steps of `x' = rhs(x)` in place (`x.len() == N`) with the stages on the stack.
#[inline(always)]
fn rk4_steps_fixed<const N: usize>(
    x: &mut [f64],
    h: f64,
    steps: usize,
    mut rhs: impl FnMut(&[f64], &mut [f64]),
) {
    let mut y = [0.0; N];
    y.copy_from_slice(x);
    let (mut k, mut tmp) = ([[0.0; N]; 4], [0.0; N]);
    for _ in 0..steps {
        let [k1, k2, k3, k4] = &mut k;
        rk4_step(&mut y, [k1, k2, k3, k4], &mut tmp, h, &mut rhs);
    }
    x.copy_from_slice(&y);
}

/// Central finite-difference Jacobians of a plant, for tests and diagnostics.
pub fn finite_difference_jacobians(
    plant: &dyn Plant,
    x: &[f64],
    u: &[f64],
    eps: f64,
) -> (Vec<f64>, Vec<f64>) {
    let n = plant.n_states();
    let m = plant.n_inputs();
    let mut fx = vec![0.0; n * n];
    let mut fu = vec![0.0; n * m];
    let mut fp = vec![0.0; n];
    let mut fm = vec![0.0; n];
    let mut xp = x.to_vec();
    for j in 0..n {
        let h = eps * x[j].abs().max(1.0);
        xp[j] = x[j] + h;
        plant.f(&xp, u, &mut fp);
        xp[j] = x[j] - h;
        plant.f(&xp, u, &mut fm);
        xp[j] = x[j];
        for i in 0..n {
            fx[i * n + j] = (fp[i] - fm[i]) / (2.0 * h);
        }
    }
    let mut up = u.to_vec();
    for j in 0..m {
        let h = eps * u[j].abs().max(1.0);
        up[j] = u[j] + h;
        plant.f(x, &up, &mut fp);
        up[j] = u[j] - h;
        plant.f(x, &up, &mut fm);
        up[j] = u[j];
        for i in 0..n {
            fu[i * m + j] = (fp[i] - fm[i]) / (2.0 * h);
        }
    }
    (fx, fu)
}

/// Units of the states and inputs of a built-in plant model (for figure labels): `(states,
/// inputs)`, empty strings for dimensionless ones. `None` for `ode` and unknown names.
pub fn builtin_units(model: &str) -> Option<(&'static [&'static str], &'static [&'static str])> {
    builtin(model).map(|b| (b.state_units, b.input_units))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn check_jacobians(plant: &dyn Plant, seed: u64) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let n = plant.n_states();
        let m = plant.n_inputs();
        for _ in 0..200 {
            let x: Vec<f64> = (0..n).map(|_| rng.random_range(-2.0..2.0)).collect();
            let u: Vec<f64> = (0..m).map(|_| rng.random_range(-5.0..5.0)).collect();
            let mut fx = vec![0.0; n * n];
            let mut fu = vec![0.0; n * m];
            plant.jacobians(&x, &u, &mut fx, &mut fu);
            let (nfx, nfu) = finite_difference_jacobians(plant, &x, &u, 1e-6);
            for (a, b) in fx.iter().zip(&nfx).chain(fu.iter().zip(&nfu)) {
                assert!(
                    (a - b).abs() <= 1e-6 * (1.0 + b.abs()),
                    "{a} vs {b} at x={x:?} u={u:?}"
                );
            }
        }
    }

    #[test]
    fn builtin_jacobians_match_finite_differences() {
        check_jacobians(&VanDerPol::default(), 1);
        check_jacobians(&OverheadCrane::default(), 2);
        check_jacobians(&DiffDrive::default(), 3);
    }

    #[test]
    fn ode_plant_matches_builtin() {
        let s = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        let ode = OdePlant::new(
            &s(&["x1", "x2"]),
            &s(&["u1"]),
            &s(&["x2", "-x1 + (1 - x1^2)*x2 + u1"]),
        )
        .unwrap();
        let vdp = VanDerPol::default();
        let (x, u) = ([0.3, -1.2], [0.7]);
        let (mut a, mut b) = ([0.0; 2], [0.0; 2]);
        ode.f(&x, &u, &mut a);
        vdp.f(&x, &u, &mut b);
        assert_eq!(a, b);
        check_jacobians(&ode, 4);
    }

    /// RK4 on y' = A y (a rotation with decay): halving h shrinks the global error by ~16.
    #[test]
    fn input_gain_scales_the_input_and_its_jacobian() {
        let inner: std::sync::Arc<dyn Plant> = std::sync::Arc::new(OverheadCrane::default());
        let g = InputGain::new(inner.clone(), vec![0.4]);
        let (x, u) = ([0.1, -0.2, 0.3, 0.05], [2.5]);
        let (mut a, mut b) = ([0.0; 4], [0.0; 4]);
        g.f(&x, &u, &mut a);
        inner.f(&x, &[0.4 * 2.5], &mut b);
        assert_eq!(a, b, "f(x, g u)");
        // gain 0.4 is not the plant: the input term differs
        inner.f(&x, &u, &mut b);
        assert!((a[1] - b[1]).abs() > 1e-3);
        check_jacobians(&g, 7);
        let (mut fx, mut fu, mut fx0, mut fu0) = ([0.0; 16], [0.0; 4], [0.0; 16], [0.0; 4]);
        g.jacobians(&x, &u, &mut fx, &mut fu);
        inner.jacobians(&x, &[1.0], &mut fx0, &mut fu0);
        assert!((fu[1] - 0.4 * fu0[1]).abs() < 1e-12, "{fu:?} vs {fu0:?}");
    }

    #[test]
    fn rk4_is_fourth_order() {
        let a = [[-0.3, 2.0], [-2.0, -0.3]];
        let exact = |t: f64| {
            let e = (-0.3 * t).exp();
            [e * (2.0 * t).cos(), -e * (2.0 * t).sin()]
        };
        let err = |steps: usize| {
            let mut y = [1.0, 0.0];
            let mut rk = Rk4::new(2);
            let h = 2.0 / steps as f64;
            for _ in 0..steps {
                rk.step(&mut y, h, |y, dy| {
                    dy[0] = a[0][0] * y[0] + a[0][1] * y[1];
                    dy[1] = a[1][0] * y[0] + a[1][1] * y[1];
                });
            }
            let e = exact(2.0);
            ((y[0] - e[0]).powi(2) + (y[1] - e[1]).powi(2)).sqrt()
        };
        let mut prev = err(10);
        for k in 1..5 {
            let e = err(10 << k);
            let order = (prev / e).log2();
            assert!((order - 4.0).abs() < 0.15, "observed order {order}");
            prev = e;
        }
    }

    #[test]
    fn crane_hangs_still_and_car_drives_straight() {
        let crane = OverheadCrane::default();
        let mut x = [0.0; 4];
        Rk4::new(4).advance(&crane, &mut x, &[0.0], 1.0, 100);
        assert!(x.iter().all(|v| v.abs() < 1e-15));
        let car = DiffDrive::default();
        let mut x = [0.0, 3.0, 0.0];
        Rk4::new(3).advance(&car, &mut x, &[2.0, 2.0], 1.0, 10);
        assert!((x[0] - 0.2).abs() < 1e-12 && (x[1] - 3.0).abs() < 1e-15 && x[2] == 0.0);
    }

    /// Stepping states side by side is stepping each alone, bit for bit, whatever each one's
    /// right-hand side (here: a different input per state).
    #[test]
    fn batch_rk4_is_the_scalar_one_per_state() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let crane = OverheadCrane::default();
        let count = 5;
        let mut ys: Vec<f64> = (0..4 * count)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let us: Vec<f64> = (0..count).map(|_| rng.random_range(-50.0..50.0)).collect();
        let mut singles = ys.clone();
        let mut batch = Rk4::new(4 * count);
        for _ in 0..25 {
            batch.step(&mut ys, 0.0025, |y, dy| crane.f_batch(y, &us, dy));
        }
        let mut rk = Rk4::new(4);
        for (b, y) in singles.chunks_exact_mut(4).enumerate() {
            for _ in 0..25 {
                rk.step(y, 0.0025, |y, dy| crane.f(y, &us[b..b + 1], dy));
            }
        }
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&ys), bits(&singles));
        assert!(ys.iter().zip(&us).all(|(y, _)| y.is_finite()));
    }

    /// `Rk4::advance` (stack stages up to four states, the heap scratch above) is `Rk4::step`
    /// repeated with `f` through the trait object, bit for bit, for one to five states.
    #[test]
    fn advance_is_rk4_step_repeated() {
        let s = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        let ode = |n: usize| {
            let states: Vec<String> = (0..n).map(|i| format!("x{i}")).collect();
            let dynamics: Vec<String> = (0..n)
                .map(|i| format!("sin(x{}) - 0.3*x{i} + u", (i + 1) % n))
                .collect();
            OdePlant::new(&states, &s(&["u"]), &dynamics).unwrap()
        };
        let plants: Vec<Box<dyn Plant>> = vec![
            Box::new(ode(1)),
            Box::new(VanDerPol::default()),
            Box::new(DiffDrive::default()),
            Box::new(OverheadCrane::default()),
            Box::new(ode(5)),
        ];
        let mut rng = ChaCha8Rng::seed_from_u64(13);
        for plant in &plants {
            let (n, m) = (plant.n_states(), plant.n_inputs());
            let x0: Vec<f64> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
            let u: Vec<f64> = (0..m).map(|_| rng.random_range(-2.0..2.0)).collect();
            let (mut a, mut b) = (x0.clone(), x0);
            Rk4::new(n).advance(plant.as_ref(), &mut a, &u, 0.07, 7);
            let mut rk = Rk4::new(n);
            for _ in 0..7 {
                rk.step(&mut b, 0.01, |y, dy| plant.f(y, &u, dy));
            }
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&a), bits(&b), "{n} states");
        }
    }

    /// The fused `f_and_jacobians` of the built-ins gives the bits of `f` and `jacobians`.
    #[test]
    fn fused_f_and_jacobians_are_the_separate_ones() {
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        let plants: [&dyn Plant; 3] = [
            &VanDerPol::default(),
            &OverheadCrane::default(),
            &DiffDrive::default(),
        ];
        for plant in plants {
            let (n, m) = (plant.n_states(), plant.n_inputs());
            for _ in 0..100 {
                let x: Vec<f64> = (0..n).map(|_| rng.random_range(-3.0..3.0)).collect();
                let u: Vec<f64> = (0..m).map(|_| rng.random_range(-9.0..9.0)).collect();
                let (mut dx, mut fx, mut fu) = (vec![0.0; n], vec![0.0; n * n], vec![0.0; n * m]);
                plant.f_and_jacobians(&x, &u, &mut dx, &mut fx, &mut fu);
                let (mut dx2, mut fx2, mut fu2) =
                    (vec![0.0; n], vec![0.0; n * n], vec![0.0; n * m]);
                plant.f(&x, &u, &mut dx2);
                plant.jacobians(&x, &u, &mut fx2, &mut fu2);
                assert_eq!((dx, fx, fu), (dx2, fx2, fu2));
            }
        }
    }
}
