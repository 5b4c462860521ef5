//! The parameter table: each parameter's key, kind, default, unit, range, description and
//! whether it may change at runtime, written once, in [`PARAMS`].
//!
//! Why a table (as ripgrep keeps each flag's definition in one place, and clarabel each default
//! beside its setting): validation, the ROS parameter list and descriptors, `to_params`, the
//! runtime-settable set and the README's parameter reference are all read from it, so they
//! cannot drift apart. The typed settings (`ControllerConfig`, ...) are serde structs filled
//! from the checked values of the table's keys; a field without an entry, or an entry without
//! a field, fails every load (the config tests catch it at once). Adding a parameter is one
//! entry here plus the field that uses it.
//!
//! Enumerations are serde enums (`rename_all = "snake_case"`); their accepted names are read
//! from serde's own variant list ([`variants`]), so no name is spelled twice. The built-in
//! plants' parameters, names and units live beside their dynamics in [`crate::plant::BUILTINS`].

use super::io::{CommandType, ReferenceType, StateType};
use super::{Durability, Reliability};
use super::{
    ExploreMode, LearnerKind, QosConfig, QosOverride, RlsInstrument, SafeCommand, ServiceMapping,
    StateFilter, Trigger,
};
use crate::koopman::HorizonVariant;
use crate::newton::Derivative;
use crate::plant::{BuiltinPlant, BUILTINS};
use serde::de::{DeserializeOwned, Visitor};
use std::fmt::{self, Write as _};

/// One parameter.
#[derive(Clone, Copy, Debug)]
pub struct ParamDef {
    /// Dotted key; `<topic>` stands for each QoS topic (`qos.<topic>.depth`).
    pub key: &'static str,
    /// What kind of value.
    pub kind: Kind,
    /// The value when the key is not set.
    pub default: Fallback,
    /// Unit (empty: dimensionless or not a number).
    pub unit: &'static str,
    /// Which values are accepted (beyond the kind).
    pub range: Range,
    /// May change while the node runs (`ros2 param set`): the `plant.*` ones on the plant
    /// node ([`is_plant_runtime`]), the others on the controller.
    pub runtime: bool,
    /// What it does, one line.
    pub doc: &'static str,
}

/// Length of a vector parameter.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Dim {
    /// One value per state (n).
    States,
    /// One value per input (m).
    Inputs,
}

/// The kind of a parameter's value.
#[derive(Clone, Copy, Debug)]
pub enum Kind {
    /// A number.
    Float,
    /// An integer.
    Int,
    /// `true` / `false`.
    Bool,
    /// A string.
    Text,
    /// Finite numbers, one per state or input.
    Floats(Dim),
    /// Strings (names or expressions).
    Texts,
    /// Integers (e.g. CPU numbers).
    Ints,
    /// One of a serde enum's names.
    Choice(fn() -> &'static [&'static str]),
    /// The built-in plant's parameters, `name: number` (names and defaults: `plant::BUILTINS`).
    PlantParams,
}

/// The value of an unset parameter.
#[derive(Clone, Copy, Debug)]
pub enum Fallback {
    /// This number.
    Float(f64),
    /// This integer.
    Int(i64),
    /// This boolean.
    Bool(bool),
    /// This string.
    Text(&'static str),
    /// This number for every state or input.
    Fill(f64),
    /// The value of another key.
    SameAs(&'static str),
    /// The state names.
    States,
    /// The first state's name.
    FirstState,
    /// Decided by the plant model (its parameters, names).
    Model,
    /// No value (the parameter is optional; the text says what that means).
    Unset(&'static str),
}

/// The accepted values of a parameter, beyond its kind.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Range {
    /// Any value of the kind.
    Any,
    /// A finite number above 0.
    Positive,
    /// A finite number (or an integer) at least 0.
    NonNegative,
    /// An integer at least this.
    AtLeast(i64),
    /// An integer in this inclusive range.
    IntIn(i64, i64),
    /// A string or list that is not empty.
    NonEmpty,
    /// A relative ROS 2 service name.
    ServiceName,
}

/// Every parameter, in the order of `to_params`, `ros2 param list` and the README.
#[rustfmt::skip]
pub static PARAMS: &[ParamDef] = &[
    // ---- plant
    def("plant.model", Kind::Text, Fallback::Text("van_der_pol"), "", Range::Any, false,
        "the plant: a built-in (`van_der_pol`, `overhead_crane`, `diff_drive`) or `ode`"),
    def("plant.params", Kind::PlantParams, Fallback::Model, "", Range::Positive, true,
        "parameters of the built-in plant (see the table of built-in plants)"),
    def("plant.states", Kind::Texts, Fallback::Model, "", Range::NonEmpty, false,
        "state names (`ode` only; the built-ins have fixed names)"),
    def("plant.inputs", Kind::Texts, Fallback::Model, "", Range::NonEmpty, false,
        "input names (`ode` only)"),
    def("plant.dynamics", Kind::Texts, Fallback::Model, "", Range::Any, false,
        "`dx_i/dt` expressions of the states and inputs (`ode` only, required there)"),
    def("plant.initial_state", Kind::Floats(Dim::States), Fallback::Fill(0.0), "state units",
        Range::Any, false, "initial state"),
    def("plant.rate_hz", Kind::Float, Fallback::Float(100.0), "Hz", Range::Positive, false,
        "plant node publish / integration rate"),
    def("plant.substeps", Kind::Int, Fallback::Int(4), "", Range::AtLeast(1), false,
        "RK4 sub-steps per period of the simulated plant"),
    def("plant.noise_std", Kind::Floats(Dim::States), Fallback::Fill(0.0), "state units",
        Range::Any, false, "std of the Gaussian measurement noise on the published state"),
    def("plant.noise_seed", Kind::Int, Fallback::Int(1), "", Range::NonNegative, false,
        "seed of the measurement noise"),
    def("plant.input_gain", Kind::Floats(Dim::Inputs), Fallback::Fill(1.0), "", Range::Any, true,
        "factor per input: the plant integrates `x' = f(x, input_gain .* u)` (a weaker actuator)"),
    def("plant.command_timeout_s", Kind::Float, Fallback::Float(0.5), "s", Range::NonNegative, false,
        "with no command for this long the plant node applies its safe input (zero clipped into \
        controller.u_min/u_max), as a robot driver's command timeout; 0: never (wall time only)"),
    // ---- controller
    def("controller.rate_hz", Kind::Float, Fallback::Float(100.0), "Hz", Range::Positive, false,
        "tick rate; `dt = 1/rate_hz` is the Euler step and the data sampling step"),
    def("controller.horizon_s", Kind::Float, Fallback::Float(0.15), "s", Range::Positive, false,
        "look-ahead T of the NR predictor"),
    def("controller.alpha", Kind::Float, Fallback::Float(20.0), "1/s", Range::Positive, true,
        "NR speed-up gain alpha"),
    def("controller.outputs", Kind::Texts, Fallback::FirstState, "", Range::NonEmpty, false,
        "output expressions y = h(x) of the states"),
    def("controller.reference", Kind::Texts, Fallback::Unset("follow the `reference` topic"),
        "", Range::Any, false,
        "reference expressions of `t` (s since tracking began), one per output; required offline"),
    def("controller.u_min", Kind::Floats(Dim::Inputs), Fallback::Fill(-1e6), "input units",
        Range::Any, true, "lower input bound (saturation) per input"),
    def("controller.u_max", Kind::Floats(Dim::Inputs), Fallback::Fill(1e6), "input units",
        Range::Any, true, "upper input bound (saturation) per input"),
    def("controller.state_timeout_s", Kind::Float, Fallback::Float(0.5), "s", Range::Positive,
        true, "a state older than this is stale: the safe command is published (daemon)"),
    def("controller.damping", Kind::Float, Fallback::Float(1e-3), "", Range::Positive, true,
        "relative damping of the least-squares inverse"),
    def("controller.nr_derivative", Kind::Choice(variants::<Derivative>),
        Fallback::Text("finite_difference"), "", Range::Any, false,
        "dg/du of the model-based NR baseline"),
    def("controller.settle_s", Kind::Float, Fallback::Float(2.0), "s", Range::NonNegative, false,
        "excluded from the settled MSE"),
    def("controller.trigger", Kind::Choice(variants::<Trigger>), Fallback::Text("timer"), "",
        Range::Any, false, "what starts a tick: the steady timer, or each new state"),
    def("controller.thread_priority", Kind::Int, Fallback::Int(0), "", Range::IntIn(0, 99), false,
        "`SCHED_FIFO` priority of the nodes' ticker and loop threads and of RustDDS's event loop, 0 = off (ros2_control_node's `thread_priority`)"),
    def("controller.cpu_affinity", Kind::Ints, Fallback::Unset("any CPU"), "", Range::NonNegative,
        false, "CPUs the nodes' ticker and loop threads run on (ros2_control_node's `cpu_affinity`)"),
    def("controller.lock_memory", Kind::Bool, Fallback::Bool(false), "", Range::Any, false,
        "lock the nodes' memory (`mlockall`), so no tick waits on a page fault (ros2_control_node's `lock_memory`)"),
    def("controller.phase_lock", Kind::Bool, Fallback::Bool(false), "", Range::Any, false,
        "timer trigger: move the ticks, a bounded step each, to just after the states arrive (rate unchanged)"),
    def("controller.delay_compensation", Kind::Bool, Fallback::Bool(true), "", Range::Any, true,
        "move the state forward by its age through the model before the NR step"),
    def("controller.safe_command", Kind::Choice(variants::<SafeCommand>), Fallback::Text("zero"),
        "", Range::Any, true,
        "command while the state is stale: zero (clipped into the box) or hold the last one"),
    def("controller.status_decimation", Kind::Int, Fallback::Int(1), "", Range::AtLeast(1), true,
        "publish `status` every N ticks"),
    def("controller.reset_service", Kind::Text, Fallback::Text("plant/reset_state"), "",
        Range::ServiceName, false, "the plant's reset service, relative to the namespace"),
    def("controller.service_mapping", Kind::Choice(variants::<ServiceMapping>),
        Fallback::Text("enhanced"), "", Range::Any, false,
        "DDS service mapping: enhanced (rmw_fastrtps, ros2-client), cyclone (rmw_cyclonedds)"),
    def("controller.state_filter", Kind::Choice(variants::<StateFilter>), Fallback::Text("none"),
        "", Range::Any, true,
        "state estimator before the NR law: none, or kalman (EKF on the lifted model)"),
    def("controller.filter_measurement_std", Kind::Floats(Dim::States),
        Fallback::SameAs("plant.noise_std"), "state units", Range::NonNegative, true,
        "Kalman filter: std of the measurement noise per state (0: trust the measurement)"),
    def("controller.filter_process_std", Kind::Floats(Dim::States), Fallback::Fill(1e-3),
        "state units", Range::Positive, true,
        "Kalman filter: std of the model's one-step error per state"),
    def("controller.filter_bias_std", Kind::Floats(Dim::States), Fallback::Fill(1e-7),
        "state units", Range::NonNegative, true,
        "Kalman filter: random-walk std per step of the model's one-step bias (0: no bias states)"),
    // ---- koopman
    def("koopman.basis", Kind::Texts, Fallback::States, "", Range::Any, false,
        "lifting functions of states and inputs; the first n must be the states"),
    def("koopman.ridge", Kind::Float, Fallback::Float(1e-8), "", Range::NonNegative, true,
        "ridge weight on unit-RMS regressors"),
    def("koopman.variant", Kind::Choice(variants::<HorizonVariant>), Fallback::Text("discrete"),
        "", Range::Any, false,
        "horizon maps: discrete (P = A^M, Q = sum A^i B) or continuous (the paper's logm)"),
    def("koopman.window_s", Kind::Float, Fallback::Float(20.0), "s", Range::Positive, false,
        "rolling data window of the online refits"),
    def("koopman.refit_period_s", Kind::Float, Fallback::Float(1.0), "s", Range::Positive, true,
        "batch learner: re-identification period"),
    def("koopman.explore_mode", Kind::Choice(variants::<ExploreMode>), Fallback::Text("free"),
        "", Range::Any, false,
        "exploration: free (random steps from anywhere) or trials (the paper's protocol)"),
    def("koopman.explore_s", Kind::Float, Fallback::Float(20.0), "s", Range::NonNegative, false,
        "free exploration time"),
    def("koopman.explore_u_min", Kind::Floats(Dim::Inputs), Fallback::SameAs("controller.u_min"),
        "input units", Range::Any, false, "lower corner of the input excitation / data box"),
    def("koopman.explore_u_max", Kind::Floats(Dim::Inputs), Fallback::SameAs("controller.u_max"),
        "input units", Range::Any, false, "upper corner of the input excitation / data box"),
    def("koopman.trials", Kind::Int, Fallback::Int(10), "", Range::AtLeast(1), false,
        "trials of the paper's protocol (Ns)"),
    def("koopman.trial_s", Kind::Float, Fallback::Float(2.0), "s", Range::Positive, false,
        "length of one trial (Ts)"),
    def("koopman.trial_x_min", Kind::Floats(Dim::States), Fallback::Fill(-1.0), "state units",
        Range::Any, false, "lower corner of the box of random trial initial states"),
    def("koopman.trial_x_max", Kind::Floats(Dim::States), Fallback::Fill(1.0), "state units",
        Range::Any, false, "upper corner of the box of random trial initial states"),
    def("koopman.explore_hold_min_s", Kind::Float, Fallback::Float(0.1), "s", Range::Positive,
        false, "shortest hold of a free-exploration input step"),
    def("koopman.explore_hold_max_s", Kind::Float, Fallback::Float(0.5), "s", Range::Positive,
        false, "longest hold of a free-exploration input step"),
    def("koopman.validation_s", Kind::Float, Fallback::Float(2.0), "s", Range::Positive, true,
        "newest seconds of the window held out to validate a refit"),
    def("koopman.gate_max_condition", Kind::Float, Fallback::Float(1e12), "", Range::Positive,
        true, "health gate: largest accepted normalised Gram condition number"),
    def("koopman.gate_margin", Kind::Float, Fallback::Float(1.0), "", Range::Positive, true,
        "health gate: accept a refit if its held-out error <= margin x the current model's"),
    def("koopman.keep_explore_data", Kind::Bool, Fallback::Bool(true), "", Range::Any, false,
        "refits train on the exploration data plus the window (else the window alone)"),
    def("koopman.save_path", Kind::Text, Fallback::Text("knr_model.yaml"), "", Range::NonEmpty,
        true, "file that `~/save_model` and the autosave write (YAML)"),
    def("koopman.rollback_factor", Kind::Float, Fallback::Float(10.0), "", Range::NonNegative, true,
        "put the previous model back when the mean squared tracking error in rollback_window_s after a swap exceeds this many times the error before it (plus rollback_min_mse) and no plant change was detected; 0: never"),
    def("koopman.rollback_min_mse", Kind::Float, Fallback::Float(1e-6), "", Range::NonNegative, true,
        "floor added to the rollback bound (output units squared), so noise-level errors never roll back"),
    def("koopman.rollback_window_s", Kind::Float, Fallback::Float(1.0), "s", Range::Positive, true,
        "how long the tracking error after each model swap is watched"),
    def("koopman.autosave_s", Kind::Float, Fallback::Float(0.0), "s", Range::NonNegative, true,
        "write the model in use to koopman.save_path this often once it changed (atomically: write, then rename; 0: off); restart warm with --model"),
    def("koopman.fit_inline", Kind::Bool, Fallback::Bool(false), "", Range::Any, false,
        "fit inside the tick (deterministic lockstep runs only)"),
    def("koopman.seed", Kind::Int, Fallback::Int(1), "", Range::NonNegative, false,
        "seed of the online excitation and trial states"),
    def("koopman.learner", Kind::Choice(variants::<LearnerKind>), Fallback::Text("recursive"),
        "", Range::Any, false,
        "online learner: recursive (RLS with forgetting, per sample) or batch (window refits)"),
    def("koopman.rls_memory_s", Kind::Float, Fallback::Float(20.0), "s", Range::Positive, true,
        "recursive learner: memory time constant of the exponential forgetting"),
    def("koopman.rls_trace_max", Kind::Float, Fallback::Float(1000.0), "", Range::Positive, true,
        "recursive learner: bound on the covariance trace (unit-RMS regressors)"),
    def("koopman.rls_rebuild_s", Kind::Float, Fallback::Float(0.25), "s", Range::Positive, true,
        "recursive learner: period of rebuilding (and gating) the model in use"),
    def("koopman.rls_gate_margin", Kind::Float, Fallback::Float(1.2), "", Range::Positive, true,
        "recursive learner: accept a rebuilt model if its held-out error <= margin x the current's"),
    def("koopman.rls_instrument", Kind::Choice(variants::<RlsInstrument>), Fallback::Text("auto"),
        "", Range::Any, false,
        "recursive learner: none (least squares), lagged (the previous pair's regressor as instrument) or auto (lagged if filter_measurement_std > 0)"),
    // ---- sim
    def("sim.tf_s", Kind::Float, Fallback::Float(20.0), "s", Range::Positive, false,
        "offline run length (`knr sim`)"),
    def("sim.runs", Kind::Int, Fallback::Int(10), "", Range::AtLeast(1), false,
        "offline runs (`knr sim`)"),
    def("sim.seed", Kind::Int, Fallback::Int(1), "", Range::NonNegative, false,
        "offline base seed (`knr sim`)"),
    // ---- monitor
    def("monitor.enabled", Kind::Bool, Fallback::Bool(true), "", Range::Any, true,
        "change monitor: CUSUM on the normalised one-step residual of the model in use"),
    def("monitor.threshold", Kind::Float, Fallback::Float(20.0), "", Range::Positive, true,
        "change monitor: alarm level of the CUSUM of ln(deviation from the residual's level / \
        its spread)"),
    def("monitor.drift", Kind::Float, Fallback::Float(2.3), "", Range::NonNegative, true,
        "change monitor: subtracted per sample (2.3: a deviation 3x its baseline spread)"),
    def("monitor.warmup_s", Kind::Float, Fallback::Float(3.0), "s", Range::Positive, true,
        "change monitor: baseline (level, trend, spread) learned over this long once tracking \
        settled; its memory"),
    def("monitor.react_s", Kind::Float, Fallback::Float(1.0), "s", Range::Positive, true,
        "change monitor: after a detection, the batch refit on post-change data waits this long"),
    def("monitor.inflation", Kind::Float, Fallback::Float(1e6), "", Range::Positive, true,
        "change monitor: on a detection the recursive learner's covariance is multiplied by this"),
    def("monitor.switch_uncertainty", Kind::Float, Fallback::Float(0.5), "dt", Range::NonNegative,
        true, "change monitor: how far (a fraction of dt) the plant's input switch may be off the \
        pairing's estimate; the residual this explains is not evidence of a change"),
    // ---- qos (one set per topic: see `qos_topics`)
    def("qos.<topic>.reliability", Kind::Choice(variants::<Reliability>),
        Fallback::Unset("the topic's built-in QoS"), "", Range::Any, false,
        "QoS override of a topic: reliability"),
    def("qos.<topic>.durability", Kind::Choice(variants::<Durability>),
        Fallback::Unset("the topic's built-in QoS"), "", Range::Any, false,
        "QoS override of a topic: durability"),
    def("qos.<topic>.depth", Kind::Int, Fallback::Unset("the topic's built-in QoS"), "",
        Range::IntIn(1, 10_000), false, "QoS override of a topic: keep-last depth"),
    // ---- ROS
    // ---- io (message adapters: `config::io`)
    def("io.state.type", Kind::Choice(variants::<StateType>),
        Fallback::Text("std_msgs/msg/Float64MultiArray"), "", Range::Any, false,
        "message type of the state (controller in, plant out)"),
    def("io.state.topic", Kind::Text, Fallback::Text("state"), "", Range::ServiceName, false,
        "topic of the state, relative to the namespace or absolute"),
    def("io.state.fields", Kind::Texts, Fallback::Unset("`data[i]` for state i"), "", Range::Any,
        false, "one field path per state (`position[joint]`, `yaw(pose.pose.orientation)`, ...)"),
    def("io.command.type", Kind::Choice(variants::<CommandType>),
        Fallback::Text("std_msgs/msg/Float64MultiArray"), "", Range::Any, false,
        "message type of the command (controller out, plant in)"),
    def("io.command.topic", Kind::Text, Fallback::Text("command"), "", Range::ServiceName, false,
        "topic of the command, relative to the namespace or absolute"),
    def("io.command.fields", Kind::Texts, Fallback::Unset("`data[i]` for input i"), "",
        Range::Any, false, "one field path per input (`data[0]`, `linear.x`, `angular.z`, ...)"),
    def("io.reference.type", Kind::Choice(variants::<ReferenceType>),
        Fallback::Text("std_msgs/msg/Float64MultiArray"), "", Range::Any, false,
        "message type of the reference: a held setpoint, or a timed trajectory (interpolated)"),
    def("io.reference.topic", Kind::Text, Fallback::Text("reference"), "", Range::ServiceName,
        false, "topic of the reference, relative to the namespace or absolute"),
    def("io.reference.fields", Kind::Texts, Fallback::Unset("`data[i]` for output i"), "",
        Range::Any, false, "one field path per output (`positions[joint]`, `pose.position.x`, ...)"),
    def("use_sim_time", Kind::Bool, Fallback::Bool(false), "", Range::Any, false,
        "run on the time of `/clock` (rosgraph_msgs/Clock)"),
];

/// A table entry (a `const fn` so the table reads as one line of facts per parameter).
#[allow(clippy::too_many_arguments)]
const fn def(
    key: &'static str,
    kind: Kind,
    default: Fallback,
    unit: &'static str,
    range: Range,
    runtime: bool,
    doc: &'static str,
) -> ParamDef {
    ParamDef {
        key,
        kind,
        default,
        unit,
        range,
        runtime,
        doc,
    }
}

/// The placeholder of per-topic keys.
const TOPIC: &str = "<topic>";

/// The topics that take QoS overrides: the fields of [`QosConfig`], as serde names them.
pub fn qos_topics() -> &'static [&'static str] {
    fields::<QosConfig>()
}

/// The table entry of a concrete key (`qos.state.depth` finds `qos.<topic>.depth`; a plant
/// parameter `plant.params.mu` finds `plant.params`).
pub fn find(key: &str) -> Option<&'static ParamDef> {
    if let Some(d) = PARAMS.iter().find(|d| d.key == key) {
        return Some(d);
    }
    if key.starts_with("plant.params.") {
        return find("plant.params");
    }
    let mut parts = key.split('.');
    let (Some("qos"), Some(topic), Some(field), None) =
        (parts.next(), parts.next(), parts.next(), parts.next())
    else {
        return None;
    };
    if !qos_topics().contains(&topic) || !fields::<QosOverride>().contains(&field) {
        return None;
    }
    PARAMS
        .iter()
        .find(|d| d.key.strip_prefix("qos.<topic>.") == Some(field))
}

/// Every concrete key, in table order; per-topic entries are expanded topic by topic
/// (`qos.state.reliability`, `qos.state.durability`, ..., `qos.reference.reliability`, ...).
pub fn concrete_keys() -> Vec<String> {
    let mut out = Vec::new();
    let mut topics_done = false;
    for d in PARAMS {
        if !d.key.contains(TOPIC) {
            out.push(d.key.to_string());
        } else if !topics_done {
            topics_done = true;
            for topic in qos_topics() {
                for t in PARAMS.iter().filter(|t| t.key.contains(TOPIC)) {
                    out.push(t.key.replace(TOPIC, topic));
                }
            }
        }
    }
    out
}

/// Whether the parameter may change while the controller runs.
pub fn is_runtime(key: &str) -> bool {
    !key.starts_with("plant.") && find(key).is_some_and(|d| d.runtime)
}

/// Whether the parameter may change while the plant node runs (its model's parameters and
/// `plant.input_gain`: a plant that changes, `knr plant --change`).
pub fn is_plant_runtime(key: &str) -> bool {
    key.starts_with("plant.") && find(key).is_some_and(|d| d.runtime)
}

/// A numeric range as ROS parameter descriptors carry it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum NumRange {
    /// `floating_point_range` (inclusive).
    Float(f64, f64),
    /// `integer_range` (inclusive).
    Int(i64, i64),
}

/// What `ros2 param describe` shows of a key, from its table entry.
#[derive(Clone, Debug, PartialEq)]
pub struct Descriptor {
    /// Description with its unit.
    pub description: String,
    /// The accepted numbers, if the parameter is a number with a range.
    pub range: Option<NumRange>,
    /// May change while the node runs (the `plant.*` ones on the plant node).
    pub runtime: bool,
}

/// The descriptor of a concrete key; `model` names the plant (for `plant.params.*`).
pub fn descriptor(key: &str, model: &str) -> Option<Descriptor> {
    let d = find(key)?;
    let (doc, unit) = match key.strip_prefix("plant.params.") {
        Some(name) => {
            let p = crate::plant::builtin(model)?
                .params
                .iter()
                .find(|p| p.name == name)?;
            (p.doc, p.unit)
        }
        None => (d.doc, d.unit),
    };
    let description = if unit.is_empty() {
        doc.to_string()
    } else {
        format!("{doc} ({unit})")
    };
    let scalar = matches!(d.kind, Kind::Float | Kind::PlantParams);
    let range = match (d.range, scalar, d.kind) {
        (Range::Positive, true, _) => Some(NumRange::Float(f64::MIN_POSITIVE, f64::MAX)),
        (Range::NonNegative, true, _) => Some(NumRange::Float(0.0, f64::MAX)),
        (Range::NonNegative, _, Kind::Int) => Some(NumRange::Int(0, i64::MAX)),
        (Range::AtLeast(lo), _, Kind::Int) => Some(NumRange::Int(lo, i64::MAX)),
        (Range::IntIn(lo, hi), _, Kind::Int) => Some(NumRange::Int(lo, hi)),
        _ => None,
    };
    Some(Descriptor {
        description,
        range,
        runtime: d.runtime,
    })
}

// ---- serde's own lists of names

/// The names serde accepts for a unit-variant enum (`rename_all` applied), read from its
/// derived `Deserialize`, so the table never repeats them.
pub fn variants<T: DeserializeOwned>() -> &'static [&'static str] {
    let mut probe = Probe(None);
    let _ = T::deserialize(&mut probe);
    probe.0.unwrap_or(&[])
}

/// The field names of a struct, as its derived `Deserialize` knows them.
pub fn fields<T: DeserializeOwned>() -> &'static [&'static str] {
    variants::<T>()
}

/// A deserializer that only records the names a derived `Deserialize` hands to
/// `deserialize_enum` / `deserialize_struct`, then stops.
struct Probe(Option<&'static [&'static str]>);

#[derive(Debug)]
struct Stop;

impl fmt::Display for Stop {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("probe")
    }
}

impl std::error::Error for Stop {}

impl serde::de::Error for Stop {
    fn custom<M: fmt::Display>(_: M) -> Self {
        Stop
    }
}

impl<'de> serde::Deserializer<'de> for &mut Probe {
    type Error = Stop;
    fn deserialize_any<V: Visitor<'de>>(self, _: V) -> Result<V::Value, Stop> {
        Err(Stop)
    }
    fn deserialize_enum<V: Visitor<'de>>(
        self,
        _: &'static str,
        variants: &'static [&'static str],
        _: V,
    ) -> Result<V::Value, Stop> {
        self.0 = Some(variants);
        Err(Stop)
    }
    fn deserialize_struct<V: Visitor<'de>>(
        self,
        _: &'static str,
        fields: &'static [&'static str],
        _: V,
    ) -> Result<V::Value, Stop> {
        self.0 = Some(fields);
        Err(Stop)
    }
    serde::forward_to_deserialize_any! {
        bool i8 i16 i32 i64 i128 u8 u16 u32 u64 u128 f32 f64 char str string bytes byte_buf
        option unit unit_struct newtype_struct seq tuple tuple_struct map identifier ignored_any
    }
}

// ---- the README reference

/// A number as the reference prints it (`100`, `0.15`, `1e-8`, `1e12`).
fn number(v: f64) -> String {
    if v != 0.0 && !(1e-3..1e5).contains(&v.abs()) {
        format!("{v:e}")
    } else {
        format!("{v}")
    }
}

fn kind_text(k: Kind) -> String {
    match k {
        Kind::Float => "number".into(),
        Kind::Int => "integer".into(),
        Kind::Bool => "bool".into(),
        Kind::Text => "string".into(),
        Kind::Floats(Dim::States) => "n numbers".into(),
        Kind::Floats(Dim::Inputs) => "m numbers".into(),
        Kind::Texts => "strings".into(),
        Kind::Ints => "integers".into(),
        Kind::Choice(names) => {
            let names: Vec<String> = names().iter().map(|n| format!("`{n}`")).collect();
            names.join(", ")
        }
        Kind::PlantParams => "name: number".into(),
    }
}

fn default_text(f: Fallback) -> String {
    match f {
        Fallback::Float(v) => number(v),
        Fallback::Int(v) => v.to_string(),
        Fallback::Bool(v) => v.to_string(),
        Fallback::Text(s) => format!("`{s}`"),
        Fallback::Fill(v) => format!("{} each", number(v)),
        Fallback::SameAs(key) => format!("`{key}`"),
        Fallback::States => "the states".into(),
        Fallback::FirstState => "the first state".into(),
        Fallback::Model => "by model".into(),
        Fallback::Unset(what) => format!("unset: {what}"),
    }
}

fn range_text(r: Range) -> String {
    match r {
        Range::Any => String::new(),
        Range::Positive => "> 0".into(),
        Range::NonNegative => ">= 0".into(),
        Range::AtLeast(lo) => format!(">= {lo}"),
        Range::IntIn(lo, hi) => format!("{lo}..={hi}"),
        Range::NonEmpty => "not empty".into(),
        Range::ServiceName => "ROS 2 name".into(),
    }
}

fn builtin_row(b: &BuiltinPlant) -> String {
    let with_units = |names: &[&str], units: &[&str]| {
        let v: Vec<String> = names
            .iter()
            .zip(units)
            .map(|(n, u)| match *u {
                "" => format!("`{n}`"),
                u => format!("`{n}` ({u})"),
            })
            .collect();
        v.join(", ")
    };
    let params: Vec<String> = b
        .params
        .iter()
        .map(|p| {
            let unit = if p.unit.is_empty() {
                String::new()
            } else {
                format!(" {}", p.unit)
            };
            format!("`{}` = {}{unit}: {}", p.name, number(p.default), p.doc)
        })
        .collect();
    format!(
        "| `{}` | {} | {} | {} |\n",
        b.name,
        with_units(b.states, b.state_units),
        with_units(b.inputs, b.input_units),
        params.join("; ")
    )
}

/// The README's parameter reference (between `<!-- params:begin -->` and
/// `<!-- params:end -->`), generated from [`PARAMS`] and [`BUILTINS`].
pub fn reference_markdown() -> String {
    let mut s = String::new();
    s.push_str("| key | type | default | unit | range | runtime | meaning |\n");
    s.push_str("|---|---|---|---|---|---|---|\n");
    for d in PARAMS {
        let _ = writeln!(
            s,
            "| `{}` | {} | {} | {} | {} | {} | {} |",
            d.key,
            kind_text(d.kind),
            default_text(d.default),
            d.unit,
            range_text(d.range),
            match (d.runtime, d.key.starts_with("plant.")) {
                (true, true) => "plant node",
                (true, false) => "yes",
                _ => "",
            },
            d.doc
        );
    }
    let topics: Vec<String> = qos_topics().iter().map(|t| format!("`{t}`")).collect();
    let _ = writeln!(s, "\n`<topic>`: {}.", topics.join(", "));
    s.push_str(
        "\nBuilt-in plants (`plant.params` defaults; names and units of states and inputs):\n\n",
    );
    s.push_str("| `plant.model` | states | inputs | `plant.params` |\n");
    s.push_str("|---|---|---|---|\n");
    for b in BUILTINS {
        s.push_str(&builtin_row(b));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn serde_lists_the_names() {
        assert_eq!(variants::<Trigger>(), ["timer", "state"]);
        assert_eq!(
            variants::<Derivative>(),
            ["finite_difference", "sensitivity"]
        );
        assert_eq!(
            fields::<QosOverride>(),
            ["reliability", "durability", "depth"]
        );
        assert_eq!(qos_topics().len(), 6);
    }

    #[test]
    fn keys_are_unique_and_found() {
        let keys = concrete_keys();
        let set: std::collections::BTreeSet<&String> = keys.iter().collect();
        assert_eq!(set.len(), keys.len(), "a key is listed twice");
        for k in &keys {
            assert!(find(k).is_some(), "{k}");
        }
        assert!(find("qos.state.depth").is_some());
        assert!(find("qos.nope.depth").is_none());
        assert!(find("controller.nope").is_none());
        assert!(is_runtime("controller.alpha") && !is_runtime("controller.rate_hz"));
    }

    #[test]
    fn descriptors_carry_unit_range_and_runtime() {
        let d = descriptor("controller.alpha", "van_der_pol").unwrap();
        assert_eq!(d.description, "NR speed-up gain alpha (1/s)");
        assert_eq!(d.range, Some(NumRange::Float(f64::MIN_POSITIVE, f64::MAX)));
        assert!(d.runtime);
        let d = descriptor("qos.state.depth", "van_der_pol").unwrap();
        assert_eq!(d.range, Some(NumRange::Int(1, 10_000)));
        assert!(!d.runtime);
        let d = descriptor("plant.params.l", "overhead_crane").unwrap();
        assert_eq!(d.description, "crane rope length l (m)");
        assert!(descriptor("plant.params.l", "van_der_pol").is_none());
        assert!(descriptor("controller.nope", "van_der_pol").is_none());
    }
}
