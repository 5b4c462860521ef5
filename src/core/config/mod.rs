//! Configuration: one ROS 2 params file drives `knr sim`, `knr controller` and `knr plant`.
//!
//! The file has the ROS 2 layout (`<node name or /**>: ros__parameters: {...}`); the
//! `ros__parameters` maps of all node entries are deep-merged in file order, so a file written
//! for `ros2 run ... --params-file` works here unchanged. Parameters are grouped as
//! `plant.*`, `controller.*`, `koopman.*`, `sim.*` and `qos.*`.
//!
//! Each parameter is defined once, in the table of [`table::PARAMS`] (kind, default, unit,
//! range, description, runtime-settable); validation, [`Config::to_params`], the ROS parameter
//! descriptors and the README's reference are read from it. The pieces:
//! - [`layers`]: params files and `-p` overrides merged as ROS 2 does, with provenance;
//! - [`validate`]: the merged mapping against the table, into the typed settings below;
//! - [`table`]: the table itself and what is generated from it.
//!
//! Every error names the file, the key and the reason. Settings are validated once, here; the
//! numeric core trusts them afterwards.

pub mod io;
mod layers;
#[cfg(test)]
mod readme;
pub mod table;
mod validate;

#[cfg(feature = "ros")]
pub(crate) use layers::leaves;
pub use layers::{node_matches, Layer};
pub use table::{reference_markdown, ParamDef, PARAMS};

use crate::koopman::HorizonVariant;
use crate::newton::Derivative;
use crate::plant::{BuiltinPlant, DiffDrive, InputGain, OdePlant, OverheadCrane, Plant, VanDerPol};
use serde::{Deserialize, Serialize};
use serde_yaml_ng::{Mapping, Value};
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

/// The `plant.model` of an expression-defined plant.
pub(crate) const ODE: &str = "ode";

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

/// Plant settings. Defaults, ranges and units of every field: the table in [`table`].
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct PlantConfig {
    /// Which model (`plant.model`, `plant.params`, `plant.dynamics`; set by validation).
    #[serde(skip, default = "PlantModel::placeholder")]
    pub model: PlantModel,
    /// State names (built-ins have fixed names).
    #[serde(skip)]
    pub states: Vec<String>,
    /// Input names.
    #[serde(skip)]
    pub inputs: Vec<String>,
    /// Initial state.
    pub initial_state: Vec<f64>,
    /// Publish / integration rate of the plant node (Hz).
    pub rate_hz: f64,
    /// RK4 sub-steps per period.
    pub substeps: usize,
    /// Standard deviation of the Gaussian measurement noise added to the published state, per
    /// state (state units). The noise never enters the integrated state.
    pub noise_std: Vec<f64>,
    /// Seed of the measurement noise.
    pub noise_seed: u64,
    /// One factor per input: the plant integrates `x' = f(x, input_gain .* u)`.
    pub input_gain: Vec<f64>,
    /// With no command for this long (s) the plant node applies its safe input; 0: never.
    pub command_timeout_s: f64,
}

impl PlantConfig {
    /// Instantiate the plant; with an `input_gain` other than all ones, inside an
    /// [`InputGain`] (all ones: the bare model, so `knr sim` is bit-identical to a run without
    /// the setting).
    pub fn build(&self) -> Arc<dyn Plant> {
        let plant = self.build_model();
        if self.input_gain.iter().all(|&g| g == 1.0) {
            plant
        } else {
            Arc::new(InputGain::new(plant, self.input_gain.clone()))
        }
    }

    fn build_model(&self) -> Arc<dyn Plant> {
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

/// Controller settings (defaults, ranges and units: the table in [`table`]).
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerConfig {
    /// Tick rate (Hz). Also the Euler step and the data sampling step.
    pub rate_hz: f64,
    /// Look-ahead T (s).
    pub horizon_s: f64,
    /// Speed-up alpha (1/s).
    pub alpha: f64,
    /// Output expressions of the states.
    pub outputs: Vec<String>,
    /// Reference expressions of t; `None`: follow the reference topic.
    pub reference: Option<Vec<String>>,
    /// Input bounds.
    pub u_min: Vec<f64>,
    /// Input bounds.
    pub u_max: Vec<f64>,
    /// State older than this is stale (s).
    pub state_timeout_s: f64,
    /// Relative damping of the least-squares inverse.
    pub damping: f64,
    /// dg/du of the model-based NR baseline.
    pub nr_derivative: Derivative,
    /// Settling time excluded from the settled MSE (s).
    pub settle_s: f64,
    /// What starts a tick.
    pub trigger: Trigger,
    /// `SCHED_FIFO` priority (1-99) for the nodes' ticker and event-loop threads, 0 = normal
    /// scheduling. Needs `CAP_SYS_NICE` or an rtprio limit; refused requests are
    /// logged and the node runs on.
    pub thread_priority: i32,
    /// CPUs for the nodes' ticker and event-loop threads; empty: any.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub cpu_affinity: Vec<usize>,
    /// Lock the nodes' memory (`mlockall`); refused (no `CAP_IPC_LOCK`, a low `memlock`
    /// limit): logged and the node runs on.
    pub lock_memory: bool,
    /// Timer trigger on wall time: keep the tick grid just after the states arrive (a phase
    /// lock on their source timestamps; the rate is unchanged), so a tick uses a fresh state.
    /// Lets go when states stop or come at another rate.
    pub phase_lock: bool,
    /// Move the state forward by its age (time since it arrived) through the model before the
    /// NR step. Matters in timer mode, where a state is up to a period old.
    pub delay_compensation: bool,
    /// Command published while the state is stale.
    pub safe_command: SafeCommand,
    /// Publish `status` every this many ticks.
    pub status_decimation: usize,
    /// The plant's reset service, relative to the controller's namespace (the default is the
    /// `~/reset_state` of a plant node named `plant`).
    pub reset_service: String,
    /// Request/reply mapping of services on DDS.
    pub service_mapping: ServiceMapping,
    /// The state estimator in front of the law (`online::filter`).
    pub state_filter: StateFilter,
    /// Its measurement noise std per state (state units; 0: trust the measurement).
    pub filter_measurement_std: Vec<f64>,
    /// Its process noise std per state and step (state units): the model's one-step error.
    pub filter_process_std: Vec<f64>,
    /// Its random-walk std per step of the model's one-step bias (state units; 0: none).
    pub filter_bias_std: Vec<f64>,
}

/// What starts a control tick.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Trigger {
    /// A fixed-rate timer on the steady clock; each tick uses the newest state.
    Timer,
    /// Each new state starts a tick at once (at most 2x `rate_hz`); the timer stays as a
    /// watchdog.
    State,
}

/// The command published while the state is stale or missing.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SafeCommand {
    /// Zero, clipped into `[u_min, u_max]`.
    Zero,
    /// The last command published before the state went stale.
    Hold,
}

/// The state estimator between the `state` topic and the NR law.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StateFilter {
    /// The measured state as it arrives.
    None,
    /// An extended Kalman filter on the lifted model (`online::filter`).
    Kalman,
}

/// How ROS 2 services map onto DDS topics (see ros2-client's `ServiceMapping`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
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
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Reliability {
    /// Reliable.
    Reliable,
    /// Best effort.
    BestEffort,
}

/// Durability of a topic's QoS.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Durability {
    /// Volatile.
    Volatile,
    /// Transient local ("latched").
    TransientLocal,
}

/// Overrides of one topic's QoS from the config's `qos.<topic>` map; unset fields keep the
/// defaults of the README's topic table (built in `knr::ros::qos`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct QosOverride {
    /// `reliable` or `best_effort`.
    pub reliability: Option<Reliability>,
    /// `volatile` or `transient_local`.
    pub durability: Option<Durability>,
    /// Keep-last depth, >= 1.
    pub depth: Option<usize>,
}

/// Which end of a topic an rclcpp QoS override is for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Endpoint {
    /// `publisher`.
    Publisher,
    /// `subscription`.
    Subscription,
}

/// One rclcpp-style override, `qos_overrides.<topic>.<publisher|subscription>.<policy>`: the
/// policies for the endpoint of that fully-qualified topic (after remapping), on top of
/// `qos.<topic>`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TopicQos {
    /// Fully-qualified topic name, e.g. `/knr/state`.
    pub topic: String,
    /// Which endpoint.
    pub endpoint: Endpoint,
    /// The policies set.
    pub qos: QosOverride,
}

impl QosOverride {
    /// `self` with the fields `other` sets replaced.
    pub fn then(self, other: &QosOverride) -> QosOverride {
        QosOverride {
            reliability: other.reliability.or(self.reliability),
            durability: other.durability.or(self.durability),
            depth: other.depth.or(self.depth),
        }
    }
}

/// QoS overrides per topic.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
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
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ExploreMode {
    /// Random excitation from wherever the plant is.
    Free,
    /// The paper's protocol: trials from random initial states (needs a reset service online).
    Trials,
}

/// Koopman / identification settings (defaults, ranges and units: the table in [`table`]).
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KoopmanConfig {
    /// Basis functions (first n are the states).
    pub basis: Vec<String>,
    /// Ridge (dimensionless, on unit-RMS regressors).
    pub ridge: f64,
    /// Horizon map variant.
    pub variant: HorizonVariant,
    /// Rolling window (s).
    pub window_s: f64,
    /// Refit period (s).
    pub refit_period_s: f64,
    /// Exploration mode.
    pub explore_mode: ExploreMode,
    /// Free exploration time (s).
    pub explore_s: f64,
    /// Excitation / data box for inputs.
    pub explore_u_min: Vec<f64>,
    /// Excitation / data box for inputs.
    pub explore_u_max: Vec<f64>,
    /// Ns.
    pub trials: usize,
    /// Ts (s).
    pub trial_s: f64,
    /// Box of random initial states for the trials.
    pub trial_x_min: Vec<f64>,
    /// Box of random initial states for the trials.
    pub trial_x_max: Vec<f64>,
    /// Free exploration: each random input step is held for a uniform time in
    /// `[explore_hold_min_s, explore_hold_max_s]` (s).
    pub explore_hold_min_s: f64,
    /// See `explore_hold_min_s`.
    pub explore_hold_max_s: f64,
    /// Online refits: the newest this many seconds of the window are held out to validate the
    /// new model against the current one (s).
    pub validation_s: f64,
    /// Health gate: reject a model whose normalised Gram condition number exceeds this.
    pub gate_max_condition: f64,
    /// Health gate: accept a refit only if its held-out multi-step error is at most
    /// `gate_margin` times the current model's (1: no worse).
    pub gate_margin: f64,
    /// Online refits train on the exploration data plus the rolling window (true), or on the
    /// window alone (false). Closed-loop data alone excites the inputs poorly: the
    /// input response of refits drifts (measured: the car's settled MSE 4e-4 with the window
    /// alone against 4e-5 with the exploration data kept, in-process, no delay).
    pub keep_explore_data: bool,
    /// Where `~/save_model` writes the model in use (YAML, `knr-koopman-v1`; relative to the
    /// node's working directory).
    pub save_path: String,
    /// Write the model in use to `save_path` this often once it changed (s; 0: off), atomically,
    /// so a controller killed at any moment restarts warm from it with `--model`.
    pub autosave_s: f64,
    /// Roll a swapped-in model back when the mean squared tracking error over
    /// `rollback_window_s` after the swap exceeds this many times the error before it, plus
    /// `rollback_min_mse` (0: never). See `online::rollback`.
    pub rollback_factor: f64,
    /// Floor added to the rollback bound (output units squared).
    pub rollback_min_mse: f64,
    /// How long each swap is watched (s).
    pub rollback_window_s: f64,
    /// Run each fit inside the tick that asks for it instead of on the worker thread. Only for deterministic simulated-time runs (`knr plant --clock --lockstep`), where
    /// the plant waits: on a real plant it would stall the loop.
    pub fit_inline: bool,
    /// Seed of the online exploration (excitation and trial states).
    pub seed: u64,
    /// Which learner re-identifies the model online (issue 11).
    pub learner: LearnerKind,
    /// Recursive learner: memory time constant of the forgetting (s).
    pub rls_memory_s: f64,
    /// Recursive learner: largest trace of the covariance (unit-RMS regressors).
    pub rls_trace_max: f64,
    /// Recursive learner: period of rebuilding the model in use from the estimate (s).
    pub rls_rebuild_s: f64,
    /// Recursive learner: the health gate's margin for a rebuilt model.
    pub rls_gate_margin: f64,
    /// Recursive learner: the instrument of its estimate (`online::recursive`).
    pub rls_instrument: RlsInstrument,
}

/// The online learner.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LearnerKind {
    /// Refit EDMD over the window every `refit_period_s`, with the exploration data as anchor.
    Batch,
    /// Recursive least squares with forgetting, sample by sample (`online::recursive`).
    Recursive,
}

/// The instrument of the recursive learner's estimate (`online::recursive`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RlsInstrument {
    /// `lagged` when `controller.filter_measurement_std` (default `plant.noise_std`) declares
    /// measurement noise on some state, else `none`; decided when the estimate starts.
    Auto,
    /// Least squares: each pair's own regressor (biased by measurement noise).
    None,
    /// Instrumental variables: the previous pair's regressor (consistent under white
    /// measurement noise, also in closed loop).
    Lagged,
}

impl RlsInstrument {
    /// `Auto` decided for measurement noise of std `measurement_std` (per state).
    pub fn resolve(self, measurement_std: &[f64]) -> Self {
        match self {
            RlsInstrument::Auto if measurement_std.iter().any(|s| *s > 0.0) => {
                RlsInstrument::Lagged
            }
            RlsInstrument::Auto => RlsInstrument::None,
            other => other,
        }
    }
}

/// The change monitor's settings (`online::monitor`).
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MonitorConfig {
    /// Whether the monitor runs.
    pub enabled: bool,
    /// CUSUM alarm level (nats).
    pub threshold: f64,
    /// Log mean-square ratio subtracted per sample.
    pub drift: f64,
    /// Baseline learning time after tracking settles (s).
    pub warmup_s: f64,
    /// The monitor waits this long after a detection; the batch learner's post-change refit
    /// comes this long after it (s).
    pub react_s: f64,
    /// On a detection the recursive learner's covariance is multiplied by this.
    pub inflation: f64,
    /// How far the plant's input switch may be off the pairing's estimate (fraction of dt).
    pub switch_uncertainty: f64,
}

/// Offline simulation settings (defaults, ranges and units: the table in [`table`]).
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimConfig {
    /// Final time tf (s).
    pub tf_s: f64,
    /// Runs.
    pub runs: usize,
    /// Base seed.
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
    /// Change monitor.
    pub monitor: MonitorConfig,
    /// QoS overrides.
    pub qos: QosConfig,
    /// Message adapters of the state, command and reference.
    pub io: io::IoConfig,
    /// ROS's `use_sim_time`: the controller runs on the time of `/clock`.
    pub use_sim_time: bool,
    /// Other nodes' keys dropped from `/**` entries of the params files (`file: key`), for
    /// the node's one warning.
    pub ignored: Vec<String>,
    /// rclcpp-style QoS overrides (`qos_overrides.<topic>.<endpoint>.<policy>`).
    pub qos_overrides: Vec<TopicQos>,
}

/// The top-level key of rclcpp's QoS overrides (`qos_overrides.<topic>.<endpoint>.<policy>`).
pub const QOS_OVERRIDES: &str = "qos_overrides";

impl PlantModel {
    /// A built-in model with its parameter values, in the order of `plant::BUILTINS`.
    pub fn from_builtin(b: &BuiltinPlant, v: &[f64]) -> PlantModel {
        if *b == OverheadCrane::SPEC {
            PlantModel::OverheadCrane {
                big_m: v[0],
                m: v[1],
                l: v[2],
                g: v[3],
            }
        } else if *b == DiffDrive::SPEC {
            PlantModel::DiffDrive { rho: v[0], d: v[1] }
        } else {
            PlantModel::VanDerPol { mu: v[0] }
        }
    }

    /// The parameter values of a built-in model, in the order of its `plant::BUILTINS` entry.
    fn values(&self) -> Vec<f64> {
        match self {
            PlantModel::VanDerPol { mu } => vec![*mu],
            PlantModel::OverheadCrane { big_m, m, l, g } => vec![*big_m, *m, *l, *g],
            PlantModel::DiffDrive { rho, d } => vec![*rho, *d],
            PlantModel::Ode { .. } => vec![],
        }
    }

    /// What a typed `PlantConfig` holds before validation sets the model.
    fn placeholder() -> PlantModel {
        PlantModel::Ode {
            dynamics: Vec::new(),
        }
    }

    /// The `plant.model` name (`van_der_pol`, `overhead_crane`, `diff_drive`, `ode`).
    pub fn name(&self) -> &'static str {
        match self {
            PlantModel::VanDerPol { .. } => VanDerPol::SPEC.name,
            PlantModel::OverheadCrane { .. } => OverheadCrane::SPEC.name,
            PlantModel::DiffDrive { .. } => DiffDrive::SPEC.name,
            PlantModel::Ode { .. } => ODE,
        }
    }
}

/// The shortest recursive-learner memory that is not flagged under declared measurement noise
/// (s): with noise of std 0.01 on Van der Pol (README "Memory") 2 s lost the reference in one
/// noise seed of two, 5 s tracked as 20 s did.
pub const NOISY_MEMORY_MIN_S: f64 = 5.0;

impl Config {
    /// Settings that are valid but likely wrong together, one line each naming the keys (the
    /// controller logs them at start).
    pub fn advisories(&self) -> Vec<String> {
        let mut out = Vec::new();
        let noisy = self
            .controller
            .filter_measurement_std
            .iter()
            .any(|s| *s > 0.0);
        let m = self.koopman.rls_memory_s;
        if noisy && self.koopman.learner == LearnerKind::Recursive && m < NOISY_MEMORY_MIN_S {
            out.push(format!(
                "koopman.rls_memory_s is {m} s with measurement noise declared \
                 (controller.filter_measurement_std, by default plant.noise_std): a memory under \
                 {NOISY_MEMORY_MIN_S} s fits the noise; keep about 20 s (README \"Memory\")"
            ));
        }
        out
    }

    /// The QoS override of the `endpoint` of topic `topic_fqn`: `qos.<topic>` (`base`), then
    /// the matching `qos_overrides` entry on top.
    pub fn qos_for(&self, base: &QosOverride, topic_fqn: &str, endpoint: Endpoint) -> QosOverride {
        self.qos_overrides
            .iter()
            .filter(|o| o.topic == topic_fqn && o.endpoint == endpoint)
            .fold(*base, |acc, o| acc.then(&o.qos))
    }

    /// The one warning about other nodes' keys dropped from `/**` entries, if any.
    pub fn ignored_warning(&self) -> Option<String> {
        (!self.ignored.is_empty()).then(|| {
            format!(
                "ignored {} parameter(s) of other nodes in `/**` entries (as rclcpp ignores \
                 what it did not declare): {}",
                self.ignored.len(),
                self.ignored.join(", ")
            )
        })
    }

    /// Every parameter with its effective value (defaults included), as the nested
    /// `ros__parameters` mapping of a params file, in table order: `Config::from_params` of it
    /// gives this config back, so it is also what `ros2 param dump` should print.
    pub fn to_params(&self) -> Mapping {
        let all = self.serialized();
        let mut out = Mapping::new();
        for key in table::concrete_keys() {
            if let Some(v) = get_path(&all, &key).filter(|v| !v.is_null()) {
                set_path(&mut out, &key, v.clone());
            }
        }
        out
    }

    /// The typed settings through serde, plus what validation derives from the plant model.
    fn serialized(&self) -> Mapping {
        let value = |v: Result<Value, serde_yaml_ng::Error>| v.expect("settings serialize");
        let mut plant = match value(serde_yaml_ng::to_value(&self.plant)) {
            Value::Mapping(m) => m,
            _ => Mapping::new(),
        };
        let p = &self.plant;
        plant.insert("model".into(), p.model.name().into());
        if let Some(b) = crate::plant::builtin(p.model.name()) {
            let mut params = Mapping::new();
            for (def, v) in b.params.iter().zip(p.model.values()) {
                params.insert(def.name.into(), v.into());
            }
            plant.insert("params".into(), Value::Mapping(params));
        }
        if let PlantModel::Ode { dynamics } = &p.model {
            let strings = |v: &[String]| value(serde_yaml_ng::to_value(v));
            plant.insert("states".into(), strings(&p.states));
            plant.insert("inputs".into(), strings(&p.inputs));
            plant.insert("dynamics".into(), strings(dynamics));
        }
        let mut all = Mapping::new();
        all.insert("plant".into(), Value::Mapping(plant));
        all.insert(
            "controller".into(),
            value(serde_yaml_ng::to_value(&self.controller)),
        );
        all.insert(
            "koopman".into(),
            value(serde_yaml_ng::to_value(&self.koopman)),
        );
        all.insert("sim".into(), value(serde_yaml_ng::to_value(&self.sim)));
        all.insert(
            "monitor".into(),
            value(serde_yaml_ng::to_value(&self.monitor)),
        );
        all.insert("qos".into(), value(serde_yaml_ng::to_value(self.qos)));
        all.insert("io".into(), value(serde_yaml_ng::to_value(&self.io)));
        all.insert("use_sim_time".into(), Value::Bool(self.use_sim_time));
        all
    }

    /// Validate a `ros__parameters` mapping (as [`Config::to_params`] makes); `source` names
    /// it in errors.
    pub fn from_params(params: Mapping, source: &Path) -> Result<Config, ConfigError> {
        validate::finish(params, &[], source)
    }
}

/// The value at a dotted key of a nested mapping.
pub(crate) fn get_path<'a>(m: &'a Mapping, key: &str) -> Option<&'a Value> {
    match key.split_once('.') {
        None => m.get(key),
        Some((head, rest)) => match m.get(head)? {
            Value::Mapping(inner) => get_path(inner, rest),
            _ => None,
        },
    }
}

/// Set a dotted key of a nested mapping, creating the mappings on the way.
pub(crate) fn set_path(m: &mut Mapping, key: &str, v: Value) {
    match key.split_once('.') {
        None => {
            m.insert(Value::String(key.into()), v);
        }
        Some((head, rest)) => {
            let entry = m
                .entry(Value::String(head.into()))
                .or_insert_with(|| Value::Mapping(Mapping::new()));
            if let Value::Mapping(inner) = entry {
                set_path(inner, rest, v);
            }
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
        assert_eq!(c.controller.state_filter, StateFilter::None);
    }

    /// `auto`: the lagged instrument exactly when some state's measurement noise is declared.
    #[test]
    fn the_rls_instrument_follows_the_declared_noise() {
        let text = "/**:\n  ros__parameters:\n    plant:\n      model: van_der_pol\n";
        let c = load(text).unwrap();
        assert_eq!(c.koopman.rls_instrument, RlsInstrument::Auto);
        let resolve = |std: &[f64]| c.koopman.rls_instrument.resolve(std);
        assert_eq!(
            resolve(&c.controller.filter_measurement_std),
            RlsInstrument::None
        );
        assert_eq!(resolve(&[0.0, 0.01]), RlsInstrument::Lagged);
        let noisy = format!("{text}      noise_std: [0.01, 0.0]\n");
        let c = load(&noisy).unwrap();
        assert_eq!(
            resolve(&c.controller.filter_measurement_std),
            RlsInstrument::Lagged
        );
        for fixed in [RlsInstrument::None, RlsInstrument::Lagged] {
            assert_eq!(fixed.resolve(&[0.01, 0.01]), fixed);
            assert_eq!(fixed.resolve(&[0.0, 0.0]), fixed);
        }
    }

    #[test]
    fn a_short_memory_under_declared_noise_is_flagged() {
        let text = "/**:\n  ros__parameters:\n    koopman: {rls_memory_s: 0.5}\n";
        assert!(load(text).unwrap().advisories().is_empty(), "noise-free");
        let noisy = format!("{text}    plant: {{noise_std: [0.01, 0.0]}}\n");
        let a = load(&noisy).unwrap().advisories();
        assert_eq!(a.len(), 1, "{a:?}");
        assert!(
            a[0].contains("koopman.rls_memory_s") && a[0].contains("noise"),
            "{a:?}"
        );
        let long = noisy.replace("0.5", "20.0");
        assert!(load(&long).unwrap().advisories().is_empty(), "{long}");
    }

    #[test]
    fn the_filter_measurement_std_defaults_to_the_plant_noise() {
        let c = load(
            "/**:\n  ros__parameters:\n    plant: {noise_std: [0.01, 0.02]}\n    controller: {state_filter: kalman}\n",
        )
        .unwrap();
        assert_eq!(c.controller.state_filter, StateFilter::Kalman);
        assert_eq!(c.controller.filter_measurement_std, vec![0.01, 0.02]);
        assert_eq!(c.controller.filter_process_std, vec![1e-3, 1e-3]);
    }

    #[test]
    fn other_nodes_keys_in_wildcard_entries_are_ignored_and_typos_are_not() {
        let cfg = load(
            "/**:\n  ros__parameters:\n    robot_description: \"<robot/>\"\n    publish_frequency: 50.0\n    controller: {alpha: 5.0}\n",
        )
        .unwrap();
        assert_eq!(cfg.controller.alpha, 5.0);
        assert_eq!(cfg.ignored.len(), 2, "{:?}", cfg.ignored);
        assert!(cfg.ignored_warning().unwrap().contains("robot_description"));
        // short keys of other nodes are not taken for typos of io, qos or sim
        let cfg = load("/**:\n  ros__parameters:\n    imu: {rate: 5}\n    fps: 30\n    pose: 1\n")
            .unwrap();
        assert_eq!(cfg.ignored.len(), 3, "{:?}", cfg.ignored);
        let e = load("/**:\n  ros__parameters:\n    contoller: {alpha: 5.0}\n").unwrap_err();
        assert!(e.reason.contains("did you mean `controller`"), "{e}");
        // inside a section, and in an entry naming the node, unknown keys stay errors
        assert!(load("/**:\n  ros__parameters:\n    controller: {gain: 5.0}\n").is_err());
        assert!(load("controller:\n  ros__parameters:\n    robot_description: x\n").is_err());
        assert!(
            load("/**:\n  ros__parameters:\n    controller: {alpha: 5.0}\n")
                .unwrap()
                .ignored_warning()
                .is_none()
        );
    }

    #[test]
    fn rclcpp_qos_overrides_apply_to_their_endpoint_on_top_of_knr_keys() {
        let cfg = load(
            "/**:\n  ros__parameters:\n    qos:\n      state: {depth: 3, reliability: reliable}\n    qos_overrides:\n      /knr/state:\n        subscription: {reliability: best_effort, history: keep_last, depth: 7}\n",
        )
        .unwrap();
        let base = cfg.qos.state;
        let sub = cfg.qos_for(&base, "/knr/state", Endpoint::Subscription);
        assert_eq!(sub.reliability, Some(Reliability::BestEffort));
        assert_eq!(sub.depth, Some(7));
        assert_eq!(cfg.qos_for(&base, "/knr/state", Endpoint::Publisher), base);
        assert_eq!(
            cfg.qos_for(&base, "/other/state", Endpoint::Subscription),
            base
        );
        for (bad, key) in [
            (
                "state:\n        subscription: {depth: 1}",
                "qos_overrides.state",
            ),
            (
                "/knr/state:\n        reader: {depth: 1}",
                "qos_overrides./knr/state.reader",
            ),
            (
                "/knr/state:\n        subscription: {depth: 0}",
                "qos_overrides./knr/state.subscription.depth",
            ),
            (
                "/knr/state:\n        subscription: {durabilty: volatile}",
                "qos_overrides./knr/state.subscription.durabilty",
            ),
            (
                "/knr/state:\n        subscription: {reliability: sometimes}",
                "qos_overrides./knr/state.subscription.reliability",
            ),
        ] {
            let text = format!("/**:\n  ros__parameters:\n    qos_overrides:\n      {bad}\n");
            let e = load(&text).unwrap_err();
            assert_eq!(e.key, key, "{e}");
        }
        // another node's policies knr does not set: left out, with the one warning
        let cfg = load("/**:\n  ros__parameters:\n    qos_overrides:\n      /scan:\n        subscription: {deadline: 1, history: keep_all}\n").unwrap();
        assert_eq!(cfg.ignored.len(), 2, "{:?}", cfg.ignored);
        assert!(cfg
            .ignored_warning()
            .unwrap()
            .contains("qos_overrides./scan.subscription.deadline"));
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
