//! Configuration: one ROS 2 params file drives `knr sim`, `knr controller` and `knr plant`.
//!
//! The file has the ROS 2 layout (`<node name or /**>: ros__parameters: {...}`); the
//! `ros__parameters` maps of all node entries are deep-merged in file order, so a file written
//! for `ros2 run ... --params-file` works here unchanged. Parameters are grouped as
//! `plant.*`, `controller.*`, `koopman.*` and `sim.*`.
//!
//! Parsing is two-stage: serde into `Raw*` structs that reject unknown keys (with the full key
//! path, via `serde_path_to_error`), then [`validate`] into typed, checked settings with defaults
//! filled in. Every error names the file, the key and the reason. Settings are validated once,
//! here; the numeric core trusts them afterwards.

use crate::expr::Program;
use crate::koopman::{Basis, HorizonVariant};
use crate::newton::Derivative;
use crate::plant::{DiffDrive, OdePlant, OverheadCrane, Plant, VanDerPol};
use serde::Deserialize;
use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// A configuration error: file, key (dotted path) and reason.
#[derive(Debug, Clone, PartialEq)]
pub struct ConfigError {
    /// The file.
    pub file: PathBuf,
    /// Dotted key path, e.g. `koopman.basis[2]`.
    pub key: String,
    /// What is wrong.
    pub reason: String,
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}: {}", self.file.display(), self.key, self.reason)
    }
}

impl std::error::Error for ConfigError {}

#[derive(Deserialize, Default, Debug)]
#[serde(deny_unknown_fields)]
struct RawParams {
    #[serde(default)]
    plant: RawPlant,
    #[serde(default)]
    controller: RawController,
    #[serde(default)]
    koopman: RawKoopman,
    #[serde(default)]
    sim: RawSim,
    #[serde(default)]
    qos: RawQos,
    use_sim_time: Option<bool>,
}

#[derive(Deserialize, Default, Debug)]
#[serde(deny_unknown_fields)]
struct RawQos {
    state: Option<RawQosEntry>,
    reference: Option<RawQosEntry>,
    command: Option<RawQosEntry>,
    status: Option<RawQosEntry>,
    model: Option<RawQosEntry>,
    diagnostics: Option<RawQosEntry>,
}

#[derive(Deserialize, Default, Debug, Clone)]
#[serde(deny_unknown_fields)]
struct RawQosEntry {
    reliability: Option<String>,
    durability: Option<String>,
    depth: Option<i64>,
}

#[derive(Deserialize, Default, Debug)]
#[serde(deny_unknown_fields)]
struct RawPlant {
    model: Option<String>,
    params: Option<BTreeMap<String, f64>>,
    states: Option<Vec<String>>,
    inputs: Option<Vec<String>>,
    dynamics: Option<Vec<String>>,
    initial_state: Option<Vec<f64>>,
    rate_hz: Option<f64>,
    substeps: Option<i64>,
    noise_std: Option<Vec<f64>>,
    noise_seed: Option<i64>,
}

#[derive(Deserialize, Default, Debug)]
#[serde(deny_unknown_fields)]
struct RawController {
    rate_hz: Option<f64>,
    horizon_s: Option<f64>,
    alpha: Option<f64>,
    outputs: Option<Vec<String>>,
    reference: Option<Vec<String>>,
    u_min: Option<Vec<f64>>,
    u_max: Option<Vec<f64>>,
    state_timeout_s: Option<f64>,
    damping: Option<f64>,
    nr_derivative: Option<String>,
    settle_s: Option<f64>,
    trigger: Option<String>,
    rt_priority: Option<i64>,
    delay_compensation: Option<bool>,
    safe_command: Option<String>,
    status_decimation: Option<i64>,
    reset_service: Option<String>,
    service_mapping: Option<String>,
}

#[derive(Deserialize, Default, Debug)]
#[serde(deny_unknown_fields)]
struct RawKoopman {
    basis: Option<Vec<String>>,
    ridge: Option<f64>,
    variant: Option<String>,
    window_s: Option<f64>,
    refit_period_s: Option<f64>,
    explore_mode: Option<String>,
    explore_s: Option<f64>,
    explore_u_min: Option<Vec<f64>>,
    explore_u_max: Option<Vec<f64>>,
    trials: Option<i64>,
    trial_s: Option<f64>,
    trial_x_min: Option<Vec<f64>>,
    trial_x_max: Option<Vec<f64>>,
    explore_hold_min_s: Option<f64>,
    explore_hold_max_s: Option<f64>,
    validation_s: Option<f64>,
    gate_max_condition: Option<f64>,
    gate_margin: Option<f64>,
    keep_explore_data: Option<bool>,
    save_path: Option<String>,
    fit_inline: Option<bool>,
    seed: Option<i64>,
}

#[derive(Deserialize, Default, Debug)]
#[serde(deny_unknown_fields)]
struct RawSim {
    tf_s: Option<f64>,
    runs: Option<i64>,
    seed: Option<i64>,
}

/// Which plant.
#[derive(Clone, Debug, PartialEq)]
pub enum PlantModel {
    /// Built-in Van der Pol, parameter `mu`.
    VanDerPol {
        /// mu
        mu: f64,
    },
    /// Built-in overhead crane.
    OverheadCrane {
        /// trolley mass (kg)
        big_m: f64,
        /// payload mass (kg)
        m: f64,
        /// rod length (m)
        l: f64,
        /// gravity (m/s^2)
        g: f64,
    },
    /// Built-in differential-drive car.
    DiffDrive {
        /// wheel radius (m)
        rho: f64,
        /// track width (m)
        d: f64,
    },
    /// Expression-defined ODE.
    Ode {
        /// `dx_i/dt` expressions
        dynamics: Vec<String>,
    },
}

/// Plant settings.
#[derive(Clone, Debug)]
pub struct PlantConfig {
    /// Which model.
    pub model: PlantModel,
    /// State names (built-ins have fixed names).
    pub states: Vec<String>,
    /// Input names.
    pub inputs: Vec<String>,
    /// Initial state (default zeros).
    pub initial_state: Vec<f64>,
    /// Publish / integration rate of the plant node (Hz), default 100.
    pub rate_hz: f64,
    /// RK4 sub-steps per period, default 4.
    pub substeps: usize,
    /// Standard deviation of the Gaussian measurement noise added to the published state, per
    /// state (state units), default zeros. The noise never enters the integrated state.
    pub noise_std: Vec<f64>,
    /// Seed of the measurement noise, default 1.
    pub noise_seed: u64,
}

impl PlantConfig {
    /// Instantiate the plant.
    pub fn build(&self) -> Arc<dyn Plant> {
        match &self.model {
            PlantModel::VanDerPol { mu } => Arc::new(VanDerPol::new(*mu)),
            PlantModel::OverheadCrane { big_m, m, l, g } => {
                Arc::new(OverheadCrane::new(*big_m, *m, *l, *g))
            }
            PlantModel::DiffDrive { rho, d } => Arc::new(DiffDrive::new(*rho, *d)),
            PlantModel::Ode { dynamics } => Arc::new(
                OdePlant::new(&self.states, &self.inputs, dynamics).expect("validated at load"),
            ),
        }
    }
    /// n
    pub fn n(&self) -> usize {
        self.states.len()
    }
    /// m
    pub fn m(&self) -> usize {
        self.inputs.len()
    }
}

/// Controller settings.
#[derive(Clone, Debug)]
pub struct ControllerConfig {
    /// Tick rate (Hz), default 100. Also the Euler step and the data sampling step.
    pub rate_hz: f64,
    /// Look-ahead T (s), default 0.15.
    pub horizon_s: f64,
    /// Speed-up alpha (1/s), default 20.
    pub alpha: f64,
    /// Output expressions of the states (default: the first state).
    pub outputs: Vec<String>,
    /// Reference expressions of t; `None`: follow the reference topic.
    pub reference: Option<Vec<String>>,
    /// Input bounds.
    pub u_min: Vec<f64>,
    /// Input bounds.
    pub u_max: Vec<f64>,
    /// State older than this is stale (s), default 0.5.
    pub state_timeout_s: f64,
    /// Relative damping of the least-squares inverse, default 1e-3.
    pub damping: f64,
    /// dg/du of the model-based NR baseline, default finite differences.
    pub nr_derivative: Derivative,
    /// Settling time excluded from the settled MSE (s), default 2.
    pub settle_s: f64,
    /// What starts a tick, default [`Trigger::Timer`].
    pub trigger: Trigger,
    /// `SCHED_FIFO` priority (1-99) for the nodes' ticker and event-loop threads, 0 = normal
    /// scheduling (default). Needs `CAP_SYS_NICE` or an rtprio limit; refused requests are
    /// logged and the node runs on.
    pub rt_priority: i32,
    /// Move the state forward by its age (time since it arrived) through the model before the
    /// NR step, default true. Matters in timer mode, where a state is up to a period old.
    pub delay_compensation: bool,
    /// Command published while the state is stale, default [`SafeCommand::Zero`].
    pub safe_command: SafeCommand,
    /// Publish `status` every this many ticks, default 1.
    pub status_decimation: usize,
    /// The plant's reset service, relative to the controller's namespace, default
    /// `plant/reset_state` (the `~/reset_state` of a plant node named `plant`).
    pub reset_service: String,
    /// Request/reply mapping of services on DDS, default [`ServiceMapping::Enhanced`].
    pub service_mapping: ServiceMapping,
}

/// What starts a control tick.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Trigger {
    /// A fixed-rate timer on the steady clock; each tick uses the newest state.
    Timer,
    /// Each new state starts a tick at once (at most 2x `rate_hz`); the timer stays as a
    /// watchdog.
    State,
}

/// The command published while the state is stale or missing.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SafeCommand {
    /// Zero, clipped into `[u_min, u_max]`.
    Zero,
    /// The last command published before the state went stale.
    Hold,
}

/// How ROS 2 services map onto DDS topics (see ros2-client's `ServiceMapping`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ServiceMapping {
    /// RPC over DDS "enhanced": rmw_fastrtps and ros2-client peers.
    Enhanced,
    /// rmw_cyclonedds' mapping.
    Cyclone,
    /// RPC over DDS "basic".
    Basic,
}

/// Reliability of a topic's QoS.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reliability {
    /// Reliable.
    Reliable,
    /// Best effort.
    BestEffort,
}

/// Durability of a topic's QoS.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Durability {
    /// Volatile.
    Volatile,
    /// Transient local ("latched").
    TransientLocal,
}

/// Overrides of one topic's QoS from the config's `qos.<topic>` map; unset fields keep the
/// defaults of DESIGN.md section 5 (built in `knr::ros::qos`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct QosOverride {
    /// `reliable` or `best_effort`.
    pub reliability: Option<Reliability>,
    /// `volatile` or `transient_local`.
    pub durability: Option<Durability>,
    /// Keep-last depth, >= 1.
    pub depth: Option<usize>,
}

/// QoS overrides per topic.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct QosConfig {
    /// `state` subscription (controller) and publisher (plant).
    pub state: QosOverride,
    /// `reference` subscription.
    pub reference: QosOverride,
    /// `command` publisher (controller) and subscription (plant).
    pub command: QosOverride,
    /// `status` publisher.
    pub status: QosOverride,
    /// `model` publisher.
    pub model: QosOverride,
    /// `/diagnostics` publisher.
    pub diagnostics: QosOverride,
}

impl ControllerConfig {
    /// Control period (s).
    pub fn dt(&self) -> f64 {
        1.0 / self.rate_hz
    }
}

/// How the controller explores before the first model.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ExploreMode {
    /// Random excitation from wherever the plant is.
    Free,
    /// The paper's protocol: trials from random initial states (needs a reset service online).
    Trials,
}

/// Koopman / identification settings.
#[derive(Clone, Debug)]
pub struct KoopmanConfig {
    /// Basis functions (first n are the states). Default: the states.
    pub basis: Vec<String>,
    /// Ridge (dimensionless, on unit-RMS regressors), default 1e-8.
    pub ridge: f64,
    /// Horizon map variant, default discrete.
    pub variant: HorizonVariant,
    /// Rolling window (s), default 20.
    pub window_s: f64,
    /// Refit period (s), default 1.
    pub refit_period_s: f64,
    /// Exploration mode, default free.
    pub explore_mode: ExploreMode,
    /// Free exploration time (s), default 20.
    pub explore_s: f64,
    /// Excitation / data box for inputs (default: u_min/u_max).
    pub explore_u_min: Vec<f64>,
    /// Excitation / data box for inputs.
    pub explore_u_max: Vec<f64>,
    /// Ns, default 10.
    pub trials: usize,
    /// Ts (s), default 2.
    pub trial_s: f64,
    /// Box of random initial states for the trials (default [-1, 1]^n).
    pub trial_x_min: Vec<f64>,
    /// Box of random initial states for the trials.
    pub trial_x_max: Vec<f64>,
    /// Free exploration: each random input step is held for a uniform time in
    /// `[explore_hold_min_s, explore_hold_max_s]` (s), defaults 0.1 and 0.5.
    pub explore_hold_min_s: f64,
    /// See `explore_hold_min_s`.
    pub explore_hold_max_s: f64,
    /// Online refits: the newest this many seconds of the window are held out to validate the
    /// new model against the current one (s), default 2.
    pub validation_s: f64,
    /// Health gate: reject a model whose normalised Gram condition number exceeds this,
    /// default 1e12.
    pub gate_max_condition: f64,
    /// Health gate: accept a refit only if its held-out multi-step error is at most
    /// `gate_margin` times the current model's, default 1.0 (no worse).
    pub gate_margin: f64,
    /// Online refits train on the exploration data plus the rolling window (true, default),
    /// or on the window alone (false). Closed-loop data alone excites the inputs poorly: the
    /// input response of refits drifts (measured: the car's settled MSE 4e-4 with the window
    /// alone against 4e-5 with the exploration data kept, in-process, no delay).
    pub keep_explore_data: bool,
    /// Where `~/save_model` writes the model in use (YAML, `knr-koopman-v1`), default
    /// `knr_model.yaml` (relative to the node's working directory).
    pub save_path: String,
    /// Run each fit inside the tick that asks for it instead of on the worker thread, default
    /// false. Only for deterministic simulated-time runs (`knr plant --clock --lockstep`), where
    /// the plant waits: on a real plant it would stall the loop.
    pub fit_inline: bool,
    /// Seed of the online exploration (excitation and trial states), default 1.
    pub seed: u64,
}

/// Offline simulation settings.
#[derive(Clone, Debug)]
pub struct SimConfig {
    /// Final time tf (s), default 20.
    pub tf_s: f64,
    /// Runs, default 10.
    pub runs: usize,
    /// Base seed, default 1.
    pub seed: u64,
}

/// A validated configuration.
#[derive(Clone, Debug)]
pub struct Config {
    /// Where it came from.
    pub source: PathBuf,
    /// Plant.
    pub plant: PlantConfig,
    /// Controller.
    pub controller: ControllerConfig,
    /// Koopman.
    pub koopman: KoopmanConfig,
    /// Simulation.
    pub sim: SimConfig,
    /// QoS overrides.
    pub qos: QosConfig,
    /// ROS's `use_sim_time`: the controller runs on the time of `/clock` (default false).
    pub use_sim_time: bool,
}

impl Config {
    /// Load and validate a file.
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError {
            file: path.to_path_buf(),
            key: "(file)".into(),
            reason: e.to_string(),
        })?;
        Self::from_str(&text, path)
    }

    /// Parse and validate text; `path` names it in errors. Every node entry of the file
    /// applies (as `knr sim` reads it).
    pub fn from_str(text: &str, path: &Path) -> Result<Config, ConfigError> {
        let params = file_params(text, path, None)?;
        finish(params, &[(String::new(), path.to_path_buf())], path)
    }

    /// Layered parameters, as a ROS 2 node gets them: params files in order (only the entries
    /// whose node name matches `node_fqn`: `/**`, `/ns/name`, `name`, globs with `*` / `**`;
    /// all entries when `node_fqn` is `None`), then `-p name:=value` overrides in order; later
    /// layers win key by key. Errors name the layer that set the offending key.
    pub fn load_layers(layers: &[Layer], node_fqn: Option<&str>) -> Result<Config, ConfigError> {
        let mut merged = serde_yaml_ng::Mapping::new();
        let mut provenance: Vec<(String, PathBuf)> = Vec::new();
        let mut first_file = None;
        for layer in layers {
            match layer {
                Layer::File(path) => {
                    let text = std::fs::read_to_string(path).map_err(|e| ConfigError {
                        file: path.clone(),
                        key: "(file)".into(),
                        reason: e.to_string(),
                    })?;
                    let m = file_params(&text, path, node_fqn)?;
                    leaf_keys(&m, "", &mut |k| provenance.push((k, path.clone())));
                    deep_merge(&mut merged, m);
                    first_file.get_or_insert_with(|| path.clone());
                }
                Layer::Param { name, value } => {
                    let src = PathBuf::from(format!("--ros-args -p {name}:={value}"));
                    let v: serde_yaml_ng::Value =
                        serde_yaml_ng::from_str(value).map_err(|e| ConfigError {
                            file: src.clone(),
                            key: name.clone(),
                            reason: format!("not a YAML value: {e}"),
                        })?;
                    // nested mappings from the innermost key out: a.b.c = v
                    let parts: Vec<&str> = name.split('.').collect();
                    let mut cur = serde_yaml_ng::Mapping::new();
                    cur.insert(parts[parts.len() - 1].into(), v);
                    for p in parts[..parts.len() - 1].iter().rev() {
                        let mut outer = serde_yaml_ng::Mapping::new();
                        outer.insert((*p).into(), serde_yaml_ng::Value::Mapping(cur));
                        cur = outer;
                    }
                    provenance.push((name.clone(), src));
                    deep_merge(&mut merged, cur);
                }
            }
        }
        let main = first_file.unwrap_or_else(|| PathBuf::from("(no params file)"));
        finish(merged, &provenance, &main)
    }
}

impl Config {
    /// Every parameter with its effective value (defaults included), as the nested
    /// `ros__parameters` mapping of a params file: `Config::from_params` of it gives this config
    /// back, so it is also what `ros2 param dump` should print.
    pub fn to_params(&self) -> serde_yaml_ng::Mapping {
        use serde_yaml_ng::{Mapping, Value};
        fn f(v: f64) -> Value {
            Value::Number(v.into())
        }
        fn fv(v: &[f64]) -> Value {
            Value::Sequence(v.iter().map(|x| f(*x)).collect())
        }
        fn sv(v: &[String]) -> Value {
            Value::Sequence(v.iter().map(|x| Value::String(x.clone())).collect())
        }
        fn s(v: &str) -> Value {
            Value::String(v.to_string())
        }
        fn i(v: u64) -> Value {
            Value::Number(v.into())
        }
        fn b(v: bool) -> Value {
            Value::Bool(v)
        }
        fn map(entries: Vec<(&str, Value)>) -> Value {
            let mut m = Mapping::new();
            for (k, v) in entries {
                m.insert(s(k), v);
            }
            Value::Mapping(m)
        }
        let p = &self.plant;
        let (model, params) = match &p.model {
            PlantModel::VanDerPol { mu } => ("van_der_pol", vec![("mu", f(*mu))]),
            PlantModel::OverheadCrane { big_m, m, l, g } => (
                "overhead_crane",
                vec![("M", f(*big_m)), ("m", f(*m)), ("l", f(*l)), ("g", f(*g))],
            ),
            PlantModel::DiffDrive { rho, d } => {
                ("diff_drive", vec![("rho", f(*rho)), ("D", f(*d))])
            }
            PlantModel::Ode { .. } => ("ode", vec![]),
        };
        let mut plant = vec![("model", s(model))];
        if !params.is_empty() {
            plant.push(("params", map(params)));
        }
        if let PlantModel::Ode { dynamics } = &p.model {
            plant.push(("states", sv(&p.states)));
            plant.push(("inputs", sv(&p.inputs)));
            plant.push(("dynamics", sv(dynamics)));
        }
        plant.extend([
            ("initial_state", fv(&p.initial_state)),
            ("rate_hz", f(p.rate_hz)),
            ("substeps", i(p.substeps as u64)),
            ("noise_std", fv(&p.noise_std)),
            ("noise_seed", i(p.noise_seed)),
        ]);
        let c = &self.controller;
        let mut controller = vec![
            ("rate_hz", f(c.rate_hz)),
            ("horizon_s", f(c.horizon_s)),
            ("alpha", f(c.alpha)),
            ("outputs", sv(&c.outputs)),
        ];
        if let Some(r) = &c.reference {
            controller.push(("reference", sv(r)));
        }
        controller.extend([
            ("u_min", fv(&c.u_min)),
            ("u_max", fv(&c.u_max)),
            ("state_timeout_s", f(c.state_timeout_s)),
            ("damping", f(c.damping)),
            (
                "nr_derivative",
                s(match c.nr_derivative {
                    Derivative::FiniteDifference => "finite_difference",
                    Derivative::Sensitivity => "sensitivity",
                }),
            ),
            ("settle_s", f(c.settle_s)),
            (
                "trigger",
                s(match c.trigger {
                    Trigger::Timer => "timer",
                    Trigger::State => "state",
                }),
            ),
            ("rt_priority", i(c.rt_priority as u64)),
            ("delay_compensation", b(c.delay_compensation)),
            (
                "safe_command",
                s(match c.safe_command {
                    SafeCommand::Zero => "zero",
                    SafeCommand::Hold => "hold",
                }),
            ),
            ("status_decimation", i(c.status_decimation as u64)),
            ("reset_service", s(&c.reset_service)),
            (
                "service_mapping",
                s(match c.service_mapping {
                    ServiceMapping::Enhanced => "enhanced",
                    ServiceMapping::Cyclone => "cyclone",
                    ServiceMapping::Basic => "basic",
                }),
            ),
        ]);
        let k = &self.koopman;
        let koopman = vec![
            ("basis", sv(&k.basis)),
            ("ridge", f(k.ridge)),
            (
                "variant",
                s(match k.variant {
                    HorizonVariant::Discrete => "discrete",
                    HorizonVariant::Continuous => "continuous",
                }),
            ),
            ("window_s", f(k.window_s)),
            ("refit_period_s", f(k.refit_period_s)),
            (
                "explore_mode",
                s(match k.explore_mode {
                    ExploreMode::Free => "free",
                    ExploreMode::Trials => "trials",
                }),
            ),
            ("explore_s", f(k.explore_s)),
            ("explore_u_min", fv(&k.explore_u_min)),
            ("explore_u_max", fv(&k.explore_u_max)),
            ("trials", i(k.trials as u64)),
            ("trial_s", f(k.trial_s)),
            ("trial_x_min", fv(&k.trial_x_min)),
            ("trial_x_max", fv(&k.trial_x_max)),
            ("explore_hold_min_s", f(k.explore_hold_min_s)),
            ("explore_hold_max_s", f(k.explore_hold_max_s)),
            ("validation_s", f(k.validation_s)),
            ("gate_max_condition", f(k.gate_max_condition)),
            ("gate_margin", f(k.gate_margin)),
            ("keep_explore_data", b(k.keep_explore_data)),
            ("save_path", s(&k.save_path)),
            ("fit_inline", b(k.fit_inline)),
            ("seed", i(k.seed)),
        ];
        let sim = vec![
            ("tf_s", f(self.sim.tf_s)),
            ("runs", i(self.sim.runs as u64)),
            ("seed", i(self.sim.seed)),
        ];
        let mut qos = Vec::new();
        for (name, o) in [
            ("state", &self.qos.state),
            ("reference", &self.qos.reference),
            ("command", &self.qos.command),
            ("status", &self.qos.status),
            ("model", &self.qos.model),
            ("diagnostics", &self.qos.diagnostics),
        ] {
            let mut e = Vec::new();
            if let Some(r) = o.reliability {
                e.push((
                    "reliability",
                    s(match r {
                        Reliability::Reliable => "reliable",
                        Reliability::BestEffort => "best_effort",
                    }),
                ));
            }
            if let Some(d) = o.durability {
                e.push((
                    "durability",
                    s(match d {
                        Durability::Volatile => "volatile",
                        Durability::TransientLocal => "transient_local",
                    }),
                ));
            }
            if let Some(d) = o.depth {
                e.push(("depth", i(d as u64)));
            }
            if !e.is_empty() {
                qos.push((name, map(e)));
            }
        }
        let mut top = vec![
            ("plant", map(plant)),
            ("controller", map(controller)),
            ("koopman", map(koopman)),
            ("sim", map(sim)),
        ];
        if !qos.is_empty() {
            top.push(("qos", map(qos)));
        }
        top.push(("use_sim_time", b(self.use_sim_time)));
        match map(top) {
            Value::Mapping(m) => m,
            _ => unreachable!(),
        }
    }

    /// Validate a `ros__parameters` mapping (as [`Config::to_params`] makes); `source` names
    /// it in errors.
    pub fn from_params(
        params: serde_yaml_ng::Mapping,
        source: &Path,
    ) -> Result<Config, ConfigError> {
        finish(params, &[], source)
    }
}

/// One layer of parameters.
#[derive(Clone, Debug, PartialEq)]
pub enum Layer {
    /// A ROS 2 params file.
    File(PathBuf),
    /// `-p name:=value` (dotted name, YAML value).
    Param {
        /// Dotted name, e.g. `controller.alpha`.
        name: String,
        /// YAML text of the value.
        value: String,
    },
}

/// Whether a params-file node key matches a node's fully-qualified name.
pub fn node_matches(pattern: &str, fqn: &str) -> bool {
    if pattern == "/**" {
        return true;
    }
    if !pattern.starts_with('/') {
        // a bare node name
        return fqn.rsplit('/').next() == Some(pattern);
    }
    let p: Vec<&str> = pattern.trim_start_matches('/').split('/').collect();
    let f: Vec<&str> = fqn.trim_start_matches('/').split('/').collect();
    fn glob(p: &[&str], f: &[&str]) -> bool {
        match (p.first(), f.first()) {
            (None, None) => true,
            (Some(&"**"), _) => glob(&p[1..], f) || (!f.is_empty() && glob(p, &f[1..])),
            (Some(&"*"), Some(_)) => glob(&p[1..], &f[1..]),
            (Some(a), Some(b)) => a == b && glob(&p[1..], &f[1..]),
            _ => false,
        }
    }
    glob(&p, &f)
}

fn leaf_keys(m: &serde_yaml_ng::Mapping, prefix: &str, out: &mut impl FnMut(String)) {
    for (k, v) in m {
        let k = k.as_str().unwrap_or("?");
        let key = if prefix.is_empty() {
            k.to_string()
        } else {
            format!("{prefix}.{k}")
        };
        match v {
            serde_yaml_ng::Value::Mapping(inner) => leaf_keys(inner, &key, out),
            _ => out(key),
        }
    }
}

/// The merged `ros__parameters` of a file's matching node entries.
fn file_params(
    text: &str,
    path: &Path,
    node_fqn: Option<&str>,
) -> Result<serde_yaml_ng::Mapping, ConfigError> {
    {
        let err = |key: &str, reason: String| ConfigError {
            file: path.to_path_buf(),
            key: key.to_string(),
            reason,
        };
        let doc: serde_yaml_ng::Value =
            serde_yaml_ng::from_str(text).map_err(|e| err("(yaml)", e.to_string()))?;
        let top = match doc {
            serde_yaml_ng::Value::Mapping(m) => m,
            serde_yaml_ng::Value::Null => return Err(err("(top)", "the file is empty".into())),
            _ => {
                return Err(err(
                    "(top)",
                    "expected a mapping of node names to ros__parameters".into(),
                ))
            }
        };
        let mut merged = serde_yaml_ng::Mapping::new();
        for (node, body) in top {
            let node_name = node
                .as_str()
                .map(str::to_string)
                .unwrap_or_else(|| format!("{node:?}"));
            if let Some(fqn) = node_fqn {
                if !node_matches(&node_name, fqn) {
                    continue;
                }
            }
            let params = match body {
                serde_yaml_ng::Value::Mapping(mut b) => {
                    let p = b.remove("ros__parameters");
                    if let Some((k, _)) = b.into_iter().next() {
                        return Err(err(
                            &format!("{node_name}.{}", k.as_str().unwrap_or("?")),
                            "unknown key: a node entry holds only ros__parameters (is `ros__parameters:` missing?)".into(),
                        ));
                    }
                    p.ok_or_else(|| err(&node_name, "missing ros__parameters".into()))?
                }
                _ => {
                    return Err(err(
                        &node_name,
                        "expected a mapping with ros__parameters".into(),
                    ))
                }
            };
            match params {
                serde_yaml_ng::Value::Mapping(p) => deep_merge(&mut merged, expand_dotted(p)),
                serde_yaml_ng::Value::Null => {}
                _ => {
                    return Err(err(
                        &format!("{node_name}.ros__parameters"),
                        "expected a mapping".into(),
                    ))
                }
            }
        }
        Ok(merged)
    }
}

/// Deserialize and validate merged parameters; an error names the layer that set its key
/// (the last one whose key is a prefix of it), else `main`.
fn finish(
    merged: serde_yaml_ng::Mapping,
    provenance: &[(String, PathBuf)],
    main: &Path,
) -> Result<Config, ConfigError> {
    let source_of = |key: &str| -> PathBuf {
        let bare: String = key.split('[').next().unwrap_or(key).to_string();
        provenance
            .iter()
            .rev()
            .find(|(k, _)| {
                !k.is_empty()
                    && (bare == *k
                        || bare.starts_with(&format!("{k}."))
                        || k.starts_with(&format!("{bare}.")))
            })
            .map(|(_, p)| p.clone())
            .unwrap_or_else(|| main.to_path_buf())
    };
    let raw: RawParams = serde_path_to_error::deserialize(serde_yaml_ng::Value::Mapping(merged))
        .map_err(|e| {
            let key = e.path().to_string();
            let key = if key == "." { "(top)".to_string() } else { key };
            ConfigError {
                file: source_of(&key),
                reason: readable(&e.into_inner().to_string()),
                key,
            }
        })?;
    let mut config = validate(raw).map_err(|(key, reason)| ConfigError {
        file: source_of(&key),
        key,
        reason,
    })?;
    config.source = main.to_path_buf();
    Ok(config)
}

/// serde's messages name our private structs and integer types; say what the user must write.
fn readable(msg: &str) -> String {
    let mut s = msg.to_string();
    for raw in [
        "RawParams",
        "RawPlant",
        "RawController",
        "RawKoopman",
        "RawSim",
        "RawQos",
        "RawQosEntry",
    ] {
        s = s.replace(&format!("struct {raw}"), "a mapping");
    }
    s.replace("expected i64", "expected an integer")
}

/// `a.b: v` keys (as some tools write parameters) become nested `a: {b: v}`.
fn expand_dotted(m: serde_yaml_ng::Mapping) -> serde_yaml_ng::Mapping {
    let mut out = serde_yaml_ng::Mapping::new();
    for (k, v) in m {
        let v = match v {
            serde_yaml_ng::Value::Mapping(inner) => {
                serde_yaml_ng::Value::Mapping(expand_dotted(inner))
            }
            v => v,
        };
        match k.as_str().and_then(|s| s.split_once('.')) {
            Some((head, rest)) if !head.is_empty() && !rest.is_empty() => {
                let mut inner = serde_yaml_ng::Mapping::new();
                inner.insert(rest.into(), v);
                let inner = expand_dotted(inner);
                let mut one = serde_yaml_ng::Mapping::new();
                one.insert(head.into(), serde_yaml_ng::Value::Mapping(inner));
                deep_merge(&mut out, one);
            }
            _ => {
                let mut one = serde_yaml_ng::Mapping::new();
                one.insert(k, v);
                deep_merge(&mut out, one);
            }
        }
    }
    out
}

fn deep_merge(into: &mut serde_yaml_ng::Mapping, from: serde_yaml_ng::Mapping) {
    for (k, v) in from {
        match (into.get_mut(&k), v) {
            (Some(serde_yaml_ng::Value::Mapping(a)), serde_yaml_ng::Value::Mapping(b)) => {
                deep_merge(a, b)
            }
            (_, v) => {
                into.insert(k, v);
            }
        }
    }
}

/// Names of the expression language's functions (not usable as variable names).
const FUNCTIONS: &[&str] = &[
    "sin", "cos", "tan", "exp", "log", "sqrt", "abs", "tanh", "atan2", "min", "max", "if",
];

type VResult<T> = Result<T, (String, String)>;

fn bad<T>(key: &str, reason: impl Into<String>) -> VResult<T> {
    Err((key.to_string(), reason.into()))
}

fn positive(key: &str, v: Option<f64>, default: f64) -> VResult<f64> {
    let v = v.unwrap_or(default);
    if v > 0.0 && v.is_finite() {
        Ok(v)
    } else {
        bad(key, format!("must be a positive number, is {v}"))
    }
}

fn non_negative(key: &str, v: Option<f64>, default: f64) -> VResult<f64> {
    let v = v.unwrap_or(default);
    if v >= 0.0 && v.is_finite() {
        Ok(v)
    } else {
        bad(key, format!("must be a non-negative number, is {v}"))
    }
}

fn vector(
    key: &str,
    v: Option<Vec<f64>>,
    len: usize,
    default: impl FnOnce() -> Vec<f64>,
) -> VResult<Vec<f64>> {
    let v = v.unwrap_or_else(default);
    if v.len() != len {
        let s = if len == 1 { "" } else { "s" };
        return bad(key, format!("needs {len} value{s}, has {}", v.len()));
    }
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        return bad(&format!("{key}[{i}]"), "must be finite");
    }
    Ok(v)
}

fn ordered_box(lo_key: &str, lo: &[f64], hi_key: &str, hi: &[f64], strict: bool) -> VResult<()> {
    for i in 0..lo.len() {
        if (strict && lo[i] >= hi[i]) || (!strict && lo[i] > hi[i]) {
            return bad(
                &format!("{lo_key}[{i}]"),
                format!(
                    "must be {} {hi_key}[{i}] ({} vs {})",
                    if strict { "below" } else { "at most" },
                    lo[i],
                    hi[i]
                ),
            );
        }
    }
    Ok(())
}

fn count(key: &str, v: Option<i64>, default: i64) -> VResult<usize> {
    let v = v.unwrap_or(default);
    if v >= 1 {
        Ok(v as usize)
    } else {
        bad(key, format!("must be at least 1, is {v}"))
    }
}

/// Compile expressions (each over `vars`) to check them, naming the bad one.
fn check_exprs(key: &str, srcs: &[String], vars: &[&str]) -> VResult<()> {
    for (i, s) in srcs.iter().enumerate() {
        Program::compile(&[s.as_str()], vars, &[])
            .map_err(|e| (format!("{key}[{i}]"), format!("\"{s}\": {}", e.root())))?;
    }
    Ok(())
}

fn names(key: &str, v: Vec<String>) -> VResult<Vec<String>> {
    if v.is_empty() {
        return bad(key, "must not be empty");
    }
    for (i, n) in v.iter().enumerate() {
        let ok = n
            .chars()
            .next()
            .is_some_and(|c| c.is_ascii_alphabetic() || c == '_')
            && n.chars().all(|c| c.is_ascii_alphanumeric() || c == '_');
        if !ok {
            return bad(
                &format!("{key}[{i}]"),
                format!("\"{n}\" is not a valid variable name"),
            );
        }
        if n == "t" || n == "pi" || FUNCTIONS.contains(&n.as_str()) {
            return bad(&format!("{key}[{i}]"), format!("\"{n}\" is reserved"));
        }
        if v[..i].contains(n) {
            return bad(&format!("{key}[{i}]"), format!("\"{n}\" appears twice"));
        }
    }
    Ok(v)
}

fn validate(raw: RawParams) -> VResult<Config> {
    // ---- plant
    let p = raw.plant;
    let model_name = p.model.clone().unwrap_or_else(|| "van_der_pol".into());
    let mut params = p.params.clone().unwrap_or_default();
    let mut param = |name: &str, default: f64| -> VResult<f64> {
        let key = format!("plant.params.{name}");
        positive(&key, params.remove(name), default)
    };
    let (model, states, inputs) = match model_name.as_str() {
        "van_der_pol" => (
            PlantModel::VanDerPol {
                mu: param("mu", 1.0)?,
            },
            vec!["x1".to_string(), "x2".into()],
            vec!["u1".to_string()],
        ),
        "overhead_crane" => (
            PlantModel::OverheadCrane {
                big_m: param("M", 6.5)?,
                m: param("m", 0.5)?,
                l: param("l", 0.75)?,
                g: param("g", 9.81)?,
            },
            vec![
                "x".to_string(),
                "xdot".into(),
                "theta".into(),
                "thetadot".into(),
            ],
            vec!["F".to_string()],
        ),
        "diff_drive" => (
            PlantModel::DiffDrive {
                rho: param("rho", 0.1)?,
                d: param("D", 0.4)?,
            },
            vec!["x".to_string(), "y".into(), "theta".into()],
            vec!["wL".to_string(), "wR".into()],
        ),
        "ode" => {
            let states = names("plant.states", p.states.clone().unwrap_or_default())?;
            let inputs = names("plant.inputs", p.inputs.clone().unwrap_or_default())?;
            if let Some(dup) = inputs.iter().find(|i| states.contains(i)) {
                return bad("plant.inputs", format!("\"{dup}\" is also a state name"));
            }
            let dynamics = p.dynamics.clone().ok_or((
                "plant.dynamics".to_string(),
                "required for model: ode".to_string(),
            ))?;
            if dynamics.len() != states.len() {
                return bad(
                    "plant.dynamics",
                    format!(
                        "needs one expression per state ({}), has {}",
                        states.len(),
                        dynamics.len()
                    ),
                );
            }
            let vars: Vec<&str> = states.iter().chain(&inputs).map(String::as_str).collect();
            check_exprs("plant.dynamics", &dynamics, &vars)?;
            (PlantModel::Ode { dynamics }, states, inputs)
        }
        other => {
            return bad(
                "plant.model",
                format!(
                "unknown model \"{other}\" (known: van_der_pol, overhead_crane, diff_drive, ode)"
            ),
            )
        }
    };
    if let Some(k) = params.keys().next() {
        return bad(
            &format!("plant.params.{k}"),
            format!(
                "unknown parameter for model {model_name} (known: {})",
                match model_name.as_str() {
                    "van_der_pol" => "mu",
                    "overhead_crane" => "M, m, l, g",
                    "diff_drive" => "rho, D",
                    _ => "none",
                }
            ),
        );
    }
    if model_name != "ode" {
        for (k, v) in [
            ("states", p.states.is_some()),
            ("inputs", p.inputs.is_some()),
            ("dynamics", p.dynamics.is_some()),
        ] {
            if v {
                return bad(
                    &format!("plant.{k}"),
                    format!("only for model: ode (built-in {model_name} has fixed names)"),
                );
            }
        }
    }
    let (n, m) = (states.len(), inputs.len());
    let plant = PlantConfig {
        initial_state: vector("plant.initial_state", p.initial_state, n, || vec![0.0; n])?,
        rate_hz: positive("plant.rate_hz", p.rate_hz, 100.0)?,
        substeps: count("plant.substeps", p.substeps, 4)?,
        noise_std: vector("plant.noise_std", p.noise_std, n, || vec![0.0; n])?,
        noise_seed: seed_value("plant.noise_seed", p.noise_seed)?,
        model,
        states,
        inputs,
    };
    let svars: Vec<&str> = plant.states.iter().map(String::as_str).collect();
    let xuvars: Vec<&str> = plant
        .states
        .iter()
        .chain(&plant.inputs)
        .map(String::as_str)
        .collect();

    // ---- controller
    let c = raw.controller;
    let outputs = c.outputs.unwrap_or_else(|| vec![plant.states[0].clone()]);
    if outputs.is_empty() {
        return bad("controller.outputs", "must not be empty");
    }
    check_exprs("controller.outputs", &outputs, &svars)?;
    if let Some(r) = &c.reference {
        if r.len() != outputs.len() {
            return bad(
                "controller.reference",
                format!(
                    "needs one expression per output ({}), has {}",
                    outputs.len(),
                    r.len()
                ),
            );
        }
        check_exprs("controller.reference", r, &["t"])?;
    }
    let u_min = vector("controller.u_min", c.u_min, m, || vec![-1e6; m])?;
    let u_max = vector("controller.u_max", c.u_max, m, || vec![1e6; m])?;
    ordered_box("controller.u_min", &u_min, "controller.u_max", &u_max, true)?;
    let nr_derivative = match c.nr_derivative.as_deref().unwrap_or("finite_difference") {
        "finite_difference" => Derivative::FiniteDifference,
        "sensitivity" => Derivative::Sensitivity,
        o => {
            return bad(
                "controller.nr_derivative",
                format!("\"{o}\" is not one of finite_difference, sensitivity"),
            )
        }
    };
    let trigger = match c.trigger.as_deref().unwrap_or("timer") {
        "timer" => Trigger::Timer,
        "state" => Trigger::State,
        o => {
            return bad(
                "controller.trigger",
                format!("\"{o}\" is not one of timer, state"),
            )
        }
    };
    let safe_command = match c.safe_command.as_deref().unwrap_or("zero") {
        "zero" => SafeCommand::Zero,
        "hold" => SafeCommand::Hold,
        o => {
            return bad(
                "controller.safe_command",
                format!("\"{o}\" is not one of zero, hold"),
            )
        }
    };
    let service_mapping = match c.service_mapping.as_deref().unwrap_or("enhanced") {
        "enhanced" => ServiceMapping::Enhanced,
        "cyclone" => ServiceMapping::Cyclone,
        "basic" => ServiceMapping::Basic,
        o => {
            return bad(
                "controller.service_mapping",
                format!("\"{o}\" is not one of enhanced, cyclone, basic"),
            )
        }
    };
    let reset_service = c
        .reset_service
        .unwrap_or_else(|| "plant/reset_state".to_string());
    if reset_service.is_empty()
        || reset_service.ends_with('/')
        || reset_service.contains("//")
        || !reset_service
            .chars()
            .all(|ch| ch.is_ascii_alphanumeric() || ch == '_' || ch == '/')
    {
        return bad(
            "controller.reset_service",
            format!("\"{reset_service}\" is not a valid ROS 2 service name"),
        );
    }
    let rt_priority = match c.rt_priority.unwrap_or(0) {
        p @ 0..=99 => p as i32,
        p => {
            return bad(
                "controller.rt_priority",
                format!("must be in 0..=99, is {p}"),
            )
        }
    };
    let controller = ControllerConfig {
        trigger,
        rt_priority,
        delay_compensation: c.delay_compensation.unwrap_or(true),
        safe_command,
        status_decimation: count("controller.status_decimation", c.status_decimation, 1)?,
        reset_service,
        service_mapping,
        rate_hz: positive("controller.rate_hz", c.rate_hz, 100.0)?,
        horizon_s: positive("controller.horizon_s", c.horizon_s, 0.15)?,
        alpha: positive("controller.alpha", c.alpha, 20.0)?,
        state_timeout_s: positive("controller.state_timeout_s", c.state_timeout_s, 0.5)?,
        damping: positive("controller.damping", c.damping, 1e-3)?,
        settle_s: non_negative("controller.settle_s", c.settle_s, 2.0)?,
        outputs,
        reference: c.reference,
        u_min,
        u_max,
        nr_derivative,
    };

    // ---- koopman
    let k = raw.koopman;
    let basis = k.basis.unwrap_or_else(|| plant.states.clone());
    check_exprs("koopman.basis", &basis, &xuvars)?;
    Basis::new(&basis, &plant.states, &plant.inputs).map_err(|e| match &e {
        crate::koopman::KoopmanError::StatesFirst { index, .. } => {
            (format!("koopman.basis[{index}]"), e.to_string())
        }
        _ => ("koopman.basis".to_string(), e.to_string()),
    })?;
    let variant = match k.variant.as_deref().unwrap_or("discrete") {
        "discrete" => HorizonVariant::Discrete,
        "continuous" => HorizonVariant::Continuous,
        o => {
            return bad(
                "koopman.variant",
                format!("\"{o}\" is not one of discrete, continuous"),
            )
        }
    };
    let explore_mode = match k.explore_mode.as_deref().unwrap_or("free") {
        "free" => ExploreMode::Free,
        "trials" => ExploreMode::Trials,
        o => {
            return bad(
                "koopman.explore_mode",
                format!("\"{o}\" is not one of free, trials"),
            )
        }
    };
    let explore_u_min = vector("koopman.explore_u_min", k.explore_u_min, m, || {
        controller.u_min.clone()
    })?;
    let explore_u_max = vector("koopman.explore_u_max", k.explore_u_max, m, || {
        controller.u_max.clone()
    })?;
    ordered_box(
        "koopman.explore_u_min",
        &explore_u_min,
        "koopman.explore_u_max",
        &explore_u_max,
        true,
    )?;
    let trial_x_min = vector("koopman.trial_x_min", k.trial_x_min, n, || vec![-1.0; n])?;
    let trial_x_max = vector("koopman.trial_x_max", k.trial_x_max, n, || vec![1.0; n])?;
    ordered_box(
        "koopman.trial_x_min",
        &trial_x_min,
        "koopman.trial_x_max",
        &trial_x_max,
        false,
    )?;
    let explore_hold_min_s = positive("koopman.explore_hold_min_s", k.explore_hold_min_s, 0.1)?;
    let explore_hold_max_s = positive("koopman.explore_hold_max_s", k.explore_hold_max_s, 0.5)?;
    if explore_hold_max_s < explore_hold_min_s {
        return bad(
            "koopman.explore_hold_max_s",
            format!("must be at least explore_hold_min_s ({explore_hold_min_s}), is {explore_hold_max_s}"),
        );
    }
    let gate_margin = positive("koopman.gate_margin", k.gate_margin, 1.0)?;
    let koopman = KoopmanConfig {
        explore_hold_min_s,
        explore_hold_max_s,
        validation_s: positive("koopman.validation_s", k.validation_s, 2.0)?,
        gate_max_condition: positive("koopman.gate_max_condition", k.gate_max_condition, 1e12)?,
        gate_margin,
        keep_explore_data: k.keep_explore_data.unwrap_or(true),
        fit_inline: k.fit_inline.unwrap_or(false),
        save_path: match k.save_path {
            Some(p) if p.trim().is_empty() => return bad("koopman.save_path", "must not be empty"),
            Some(p) => p,
            None => "knr_model.yaml".into(),
        },
        seed: seed_value("koopman.seed", k.seed)?,
        ridge: non_negative("koopman.ridge", k.ridge, 1e-8)?,
        window_s: positive("koopman.window_s", k.window_s, 20.0)?,
        refit_period_s: positive("koopman.refit_period_s", k.refit_period_s, 1.0)?,
        explore_s: non_negative("koopman.explore_s", k.explore_s, 20.0)?,
        trials: count("koopman.trials", k.trials, 10)?,
        trial_s: positive("koopman.trial_s", k.trial_s, 2.0)?,
        basis,
        variant,
        explore_mode,
        explore_u_min,
        explore_u_max,
        trial_x_min,
        trial_x_max,
    };

    // ---- sim
    let s = raw.sim;
    let seed = s.seed.unwrap_or(1);
    if seed < 0 {
        return bad("sim.seed", format!("must be non-negative, is {seed}"));
    }
    let sim = SimConfig {
        tf_s: positive("sim.tf_s", s.tf_s, 20.0)?,
        runs: count("sim.runs", s.runs, 10)?,
        seed: seed as u64,
    };
    let q = raw.qos;
    let qos = QosConfig {
        state: qos_entry("qos.state", q.state)?,
        reference: qos_entry("qos.reference", q.reference)?,
        command: qos_entry("qos.command", q.command)?,
        status: qos_entry("qos.status", q.status)?,
        model: qos_entry("qos.model", q.model)?,
        diagnostics: qos_entry("qos.diagnostics", q.diagnostics)?,
    };
    Ok(Config {
        source: PathBuf::new(),
        plant,
        controller,
        koopman,
        sim,
        qos,
        use_sim_time: raw.use_sim_time.unwrap_or(false),
    })
}

fn seed_value(key: &str, v: Option<i64>) -> VResult<u64> {
    match v {
        None => Ok(1),
        Some(s) if s >= 0 => Ok(s as u64),
        Some(s) => bad(key, format!("must be non-negative, is {s}")),
    }
}

fn qos_entry(key: &str, e: Option<RawQosEntry>) -> VResult<QosOverride> {
    let Some(e) = e else {
        return Ok(QosOverride::default());
    };
    let reliability = match e.reliability.as_deref() {
        None => None,
        Some("reliable") => Some(Reliability::Reliable),
        Some("best_effort") => Some(Reliability::BestEffort),
        Some(o) => {
            return bad(
                &format!("{key}.reliability"),
                format!("\"{o}\" is not one of reliable, best_effort"),
            )
        }
    };
    let durability = match e.durability.as_deref() {
        None => None,
        Some("volatile") => Some(Durability::Volatile),
        Some("transient_local") => Some(Durability::TransientLocal),
        Some(o) => {
            return bad(
                &format!("{key}.durability"),
                format!("\"{o}\" is not one of volatile, transient_local"),
            )
        }
    };
    let depth = match e.depth {
        None => None,
        Some(d) if (1..=10_000).contains(&d) => Some(d as usize),
        Some(d) => {
            return bad(
                &format!("{key}.depth"),
                format!("must be in 1..=10000, is {d}"),
            )
        }
    };
    Ok(QosOverride {
        reliability,
        durability,
        depth,
    })
}

impl PlantModel {
    /// The `plant.model` name (`van_der_pol`, `overhead_crane`, `diff_drive`, `ode`).
    pub fn name(&self) -> &'static str {
        match self {
            PlantModel::VanDerPol { .. } => "van_der_pol",
            PlantModel::OverheadCrane { .. } => "overhead_crane",
            PlantModel::DiffDrive { .. } => "diff_drive",
            PlantModel::Ode { .. } => "ode",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn load(text: &str) -> Result<Config, ConfigError> {
        Config::from_str(text, Path::new("test.yaml"))
    }

    #[test]
    fn minimal_file_gets_defaults() {
        let c = load("/**:\n  ros__parameters:\n    plant:\n      model: van_der_pol\n").unwrap();
        assert_eq!(c.plant.states, vec!["x1", "x2"]);
        assert_eq!(c.controller.alpha, 20.0);
        assert_eq!(c.koopman.basis, vec!["x1", "x2"]);
        assert_eq!(c.sim.runs, 10);
    }

    #[test]
    fn node_entries_merge_in_order() {
        let c = load(
            "/**:\n  ros__parameters:\n    controller: {alpha: 10.0, horizon_s: 0.2}\nknr_controller:\n  ros__parameters:\n    controller: {alpha: 15}\n",
        )
        .unwrap();
        assert_eq!(c.controller.alpha, 15.0);
        assert_eq!(c.controller.horizon_s, 0.2);
    }
}
