//! Validation: the merged `ros__parameters` mapping against the table, into typed settings.
//!
//! Three steps, so that each rule lives in one place:
//! 1. [`read`]: every key must have a table entry; each value is parsed as its entry's kind
//!    through serde (so type errors carry serde's words and the element's index) and checked
//!    against its entry's range.
//! 2. The plant ([`plant`]): the model decides the state and input names, hence n and m; then
//!    [`fill`] gives every unset key its table default and checks vector lengths.
//! 3. Cross-field rules ([`cross_checks`]: expressions over the state names, box ordering, the
//!    basis), then serde builds the typed sections from the complete values.
//!
//! Every error is `(key, reason)`; [`finish`] adds the file (the layer that set the key).

use super::table::{find, Dim, Fallback, Kind, ParamDef, Range};
use super::{Config, ConfigError, PlantConfig, PlantModel};
use crate::expr::Program;
use crate::koopman::Basis;
use serde::de::DeserializeOwned;
use serde_yaml_ng::{Mapping, Value};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

pub(super) type VResult<T> = Result<T, (String, String)>;

fn bad<T>(key: &str, reason: impl Into<String>) -> VResult<T> {
    Err((key.to_string(), reason.into()))
}

/// Checked values by dotted key.
type Values = BTreeMap<String, Value>;

/// Names of the expression language's functions (not usable as variable names).
const FUNCTIONS: &[&str] = &[
    "sin", "cos", "tan", "exp", "log", "sqrt", "abs", "tanh", "atan2", "min", "max", "if",
];

/// Deserialize and validate merged parameters; an error names the layer that set its key
/// (the last one whose key is a prefix of it), else `main`.
pub(super) fn finish(
    merged: Mapping,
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
    let mut config = validate(merged).map_err(|(key, reason)| ConfigError {
        file: source_of(&key),
        key,
        reason,
    })?;
    config.source = main.to_path_buf();
    Ok(config)
}

fn validate(mut merged: Mapping) -> VResult<Config> {
    let mut unsupported = Vec::new();
    let overrides = match merged.remove(super::QOS_OVERRIDES) {
        Some(v) => qos_overrides(&v, &mut unsupported)?,
        None => Vec::new(),
    };
    let mut values = Values::new();
    read(&merged, "", &mut values)?;
    let plant = plant(&values)?;
    fill(&mut values, &plant)?;
    cross_checks(&values, &plant)?;
    let mut cfg = build(values, plant)?;
    cfg.qos_overrides = overrides;
    cfg.ignored = unsupported;
    Ok(cfg)
}

/// rclcpp's QoS overrides: `qos_overrides: {<fq topic>: {publisher|subscription: {policy:
/// value}}}`, the policies knr's endpoints can take (`reliability`, `durability`, `depth`,
/// `history: keep_last`). rclcpp's other policies (`deadline`, `lifespan`, `liveliness`,
/// `liveliness_lease_duration`, `history: keep_all`) may belong to another node's topic in a
/// shared file: they are left out and named in `unsupported` (the node's one warning); a
/// name that is no rclcpp policy, or a bad value of one knr takes, is an error.
fn qos_overrides(v: &Value, unsupported: &mut Vec<String>) -> VResult<Vec<super::TopicQos>> {
    use super::{Endpoint, QosOverride, TopicQos};
    let key = super::QOS_OVERRIDES;
    let map = |k: &str, v: &Value| -> VResult<Mapping> {
        match v {
            Value::Mapping(m) => Ok(m.clone()),
            _ => bad(k, "expected a mapping"),
        }
    };
    let mut out = Vec::new();
    for (topic, ends) in map(key, v)? {
        let topic = topic.as_str().unwrap_or_default().to_string();
        let tk = format!("{key}.{topic}");
        if !topic.starts_with('/') || !service_name(&topic) {
            return bad(&tk, "needs a fully qualified topic name, e.g. /knr/state");
        }
        for (end, policies) in map(&tk, &ends)? {
            let end_name = end.as_str().unwrap_or_default();
            let ek = format!("{tk}.{end_name}");
            let endpoint: Endpoint = serde_yaml_ng::from_value(end.clone())
                .map_err(|_| (ek.clone(), "expected publisher or subscription".to_string()))?;
            let mut qos = QosOverride::default();
            for (policy, value) in map(&ek, &policies)? {
                let name = policy.as_str().unwrap_or_default();
                let pk = format!("{ek}.{name}");
                let parsed = |e: serde_yaml_ng::Error| (pk.clone(), e.to_string());
                match name {
                    "reliability" => {
                        qos.reliability = Some(serde_yaml_ng::from_value(value).map_err(parsed)?)
                    }
                    "durability" => {
                        qos.durability = Some(serde_yaml_ng::from_value(value).map_err(parsed)?)
                    }
                    "depth" => {
                        let d: usize = serde_yaml_ng::from_value(value).map_err(parsed)?;
                        // the range of qos.<topic>.depth
                        if !(1..=10_000).contains(&d) {
                            return bad(&pk, format!("must be in 1..=10000, is {d}"));
                        }
                        qos.depth = Some(d);
                    }
                    "history" if value.as_str() == Some("keep_last") => {}
                    "history"
                    | "deadline"
                    | "lifespan"
                    | "liveliness"
                    | "liveliness_lease_duration" => {
                        unsupported.push(format!("{pk} (not a policy knr sets)"));
                    }
                    _ => {
                        return bad(
                            &pk,
                            "unknown policy (reliability, durability, history, depth)",
                        )
                    }
                }
            }
            out.push(TopicQos {
                topic: topic.clone(),
                endpoint,
                qos,
            });
        }
    }
    Ok(out)
}

// ---- step 1: keys, kinds, ranges

/// The child names of `prefix` among the concrete keys (for "expected one of").
fn children(prefix: &str) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    for k in super::table::concrete_keys() {
        let rest = if prefix.is_empty() {
            Some(k.as_str())
        } else {
            k.strip_prefix(prefix).and_then(|r| r.strip_prefix('.'))
        };
        if let Some(head) = rest.map(|r| r.split('.').next().unwrap_or(r)) {
            if !out.iter().any(|o| o == head) {
                out.push(head.to_string());
            }
        }
    }
    out
}

fn join(prefix: &str, name: &str) -> String {
    if prefix.is_empty() {
        name.to_string()
    } else {
        format!("{prefix}.{name}")
    }
}

/// Walk a (section) mapping: sections recurse, leaves are parsed by their table entry.
fn read(m: &Mapping, prefix: &str, out: &mut Values) -> VResult<()> {
    let known = children(prefix);
    for (k, v) in m {
        let name = k
            .as_str()
            .map(str::to_string)
            .unwrap_or_else(|| format!("{k:?}"));
        let key = join(prefix, &name);
        if !known.contains(&name) {
            let expected: Vec<String> = known.iter().map(|n| format!("`{n}`")).collect();
            return bad(
                &key,
                format!(
                    "unknown field `{name}`, expected one of {}",
                    expected.join(", ")
                ),
            );
        }
        match find(&key) {
            Some(d) if !v.is_null() => {
                out.insert(key.clone(), parse(d, &key, v)?);
            }
            Some(_) => {} // null: unset
            None => match v {
                Value::Mapping(inner) => read(inner, &key, out)?,
                Value::Null => {} // an empty section: all defaults
                other => {
                    let e = serde_yaml_ng::from_value::<Mapping>(other.clone()).unwrap_err();
                    return bad(&key, e.to_string().replace("a YAML mapping", "a mapping"));
                }
            },
        }
    }
    Ok(())
}

/// Parse a value as `T` through serde; errors name the element (`key[1]`, `key.mu`).
fn typed<T: DeserializeOwned + serde::Serialize>(key: &str, v: &Value) -> VResult<Value> {
    let t: T = serde_path_to_error::deserialize(v.clone()).map_err(|e| {
        let path = e.path().to_string();
        let key = match path.as_str() {
            "." => key.to_string(),
            p if p.starts_with('[') => format!("{key}{p}"),
            p => format!("{key}.{p}"),
        };
        (
            key,
            e.into_inner()
                .to_string()
                .replace("expected i64", "expected an integer"),
        )
    })?;
    Ok(serde_yaml_ng::to_value(t).expect("plain values serialize"))
}

/// A value of a table entry's kind, checked against its range.
fn parse(d: &ParamDef, key: &str, v: &Value) -> VResult<Value> {
    let v = match d.kind {
        Kind::Float => typed::<f64>(key, v)?,
        Kind::Int => typed::<i64>(key, v)?,
        Kind::Bool => typed::<bool>(key, v)?,
        Kind::Text => typed::<String>(key, v)?,
        Kind::Floats(_) => typed::<Vec<f64>>(key, v)?,
        Kind::Texts => typed::<Vec<String>>(key, v)?,
        Kind::Ints => typed::<Vec<i64>>(key, v)?,
        Kind::PlantParams => typed::<BTreeMap<String, f64>>(key, v)?,
        Kind::Choice(names) => {
            let s = typed::<String>(key, v)?;
            let s = s.as_str().unwrap_or_default();
            if !names().contains(&s) {
                return bad(key, format!("\"{s}\" is not one of {}", names().join(", ")));
            }
            Value::String(s.to_string())
        }
    };
    check_range(d.range, key, &v)?;
    Ok(v)
}

fn check_range(range: Range, key: &str, v: &Value) -> VResult<()> {
    match (range, v) {
        (Range::Positive, Value::Number(n)) => {
            let x = n.as_f64().unwrap_or(f64::NAN);
            if !(x > 0.0 && x.is_finite()) {
                return bad(key, format!("must be a positive number, is {x}"));
            }
        }
        (Range::NonNegative, Value::Number(n)) if n.is_f64() => {
            let x = n.as_f64().unwrap_or(f64::NAN);
            if !(x >= 0.0 && x.is_finite()) {
                return bad(key, format!("must be a non-negative number, is {x}"));
            }
        }
        (Range::NonNegative, Value::Number(n)) => {
            if let Some(i) = n.as_i64().filter(|i| *i < 0) {
                return bad(key, format!("must be non-negative, is {i}"));
            }
        }
        (Range::AtLeast(lo), Value::Number(n)) => {
            let i = n.as_i64().unwrap_or(i64::MIN);
            if i < lo {
                return bad(key, format!("must be at least {lo}, is {i}"));
            }
        }
        (Range::IntIn(lo, hi), Value::Number(n)) => {
            let i = n.as_i64().unwrap_or(i64::MIN);
            if !(lo..=hi).contains(&i) {
                return bad(key, format!("must be in {lo}..={hi}, is {i}"));
            }
        }
        (Range::Positive | Range::NonNegative, Value::Sequence(s)) => {
            for (i, x) in s.iter().enumerate() {
                check_range(range, &format!("{key}[{i}]"), x)?;
            }
        }
        (Range::Positive, Value::Mapping(m)) => {
            for (name, x) in m {
                let name = name.as_str().unwrap_or("?");
                check_range(Range::Positive, &format!("{key}.{name}"), x)?;
            }
        }
        (Range::NonEmpty, Value::String(s)) if s.trim().is_empty() => {
            return bad(key, "must not be empty")
        }
        (Range::NonEmpty, Value::Sequence(s)) if s.is_empty() => {
            return bad(key, "must not be empty")
        }
        (Range::ServiceName, Value::String(s)) if !service_name(s) => {
            return bad(key, format!("\"{s}\" is not a valid ROS 2 service name"))
        }
        _ => {}
    }
    Ok(())
}

fn service_name(s: &str) -> bool {
    !(s.is_empty()
        || s.ends_with('/')
        || s.contains("//")
        || !s
            .chars()
            .all(|ch| ch.is_ascii_alphanumeric() || ch == '_' || ch == '/'))
}

// ---- step 2: the plant, then defaults and lengths

fn texts(values: &Values, key: &str) -> Option<Vec<String>> {
    values
        .get(key)
        .map(|v| serde_yaml_ng::from_value(v.clone()).expect("read checked the kind"))
}

fn text_default(key: &str) -> &'static str {
    match find(key).map(|d| d.default) {
        Some(Fallback::Text(s)) => s,
        _ => "",
    }
}

/// What the plant model decides: the model and the state and input names (the rest of
/// `PlantConfig` comes from the table in [`build`]).
struct Shape {
    model: PlantModel,
    states: Vec<String>,
    inputs: Vec<String>,
}

impl Shape {
    fn n(&self) -> usize {
        self.states.len()
    }
    fn m(&self) -> usize {
        self.inputs.len()
    }
}

fn plant(values: &Values) -> VResult<Shape> {
    let name = match values.get("plant.model") {
        Some(Value::String(s)) => s.clone(),
        _ => text_default("plant.model").to_string(),
    };
    let params: BTreeMap<String, f64> = values
        .get("plant.params")
        .map(|v| serde_yaml_ng::from_value(v.clone()).expect("read checked the kind"))
        .unwrap_or_default();
    let (model, states, inputs) = if let Some(b) = crate::plant::builtin(&name) {
        if let Some(k) = params
            .keys()
            .find(|k| !b.params.iter().any(|p| p.name == *k))
        {
            let known: Vec<&str> = b.params.iter().map(|p| p.name).collect();
            return bad(
                &format!("plant.params.{k}"),
                format!(
                    "unknown parameter for model {name} (known: {})",
                    known.join(", ")
                ),
            );
        }
        for k in ["plant.states", "plant.inputs", "plant.dynamics"] {
            if values.contains_key(k) {
                return bad(
                    k,
                    format!("only for model: ode (built-in {name} has fixed names)"),
                );
            }
        }
        let v: Vec<f64> = b
            .params
            .iter()
            .map(|p| params.get(p.name).copied().unwrap_or(p.default))
            .collect();
        (
            PlantModel::from_builtin(b, &v),
            b.state_names(),
            b.input_names(),
        )
    } else if name == super::ODE {
        let (model, states, inputs) = ode(values)?;
        if let Some(k) = params.keys().next() {
            return bad(
                &format!("plant.params.{k}"),
                format!("unknown parameter for model {name} (known: none)"),
            );
        }
        (model, states, inputs)
    } else {
        let mut known: Vec<&str> = crate::plant::BUILTINS.iter().map(|b| b.name).collect();
        known.push(super::ODE);
        return bad(
            "plant.model",
            format!("unknown model \"{name}\" (known: {})", known.join(", ")),
        );
    };
    Ok(Shape {
        model,
        states,
        inputs,
    })
}

/// An expression-defined plant: names, and one checked expression per state.
fn ode(values: &Values) -> VResult<(PlantModel, Vec<String>, Vec<String>)> {
    let states = names(
        "plant.states",
        texts(values, "plant.states").unwrap_or_default(),
    )?;
    let inputs = names(
        "plant.inputs",
        texts(values, "plant.inputs").unwrap_or_default(),
    )?;
    if let Some(dup) = inputs.iter().find(|i| states.contains(i)) {
        return bad("plant.inputs", format!("\"{dup}\" is also a state name"));
    }
    let Some(dynamics) = texts(values, "plant.dynamics") else {
        return bad("plant.dynamics", "required for model: ode");
    };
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
    Ok((PlantModel::Ode { dynamics }, states, inputs))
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

/// Every unset key gets its table default; vectors get their length and finiteness checked.
fn fill(values: &mut Values, plant: &Shape) -> VResult<()> {
    let strings = |v: &[String]| Value::Sequence(v.iter().cloned().map(Value::String).collect());
    for key in super::table::concrete_keys() {
        let d = find(&key).expect("concrete keys have entries");
        if !values.contains_key(&key) {
            let v = match d.default {
                Fallback::Float(x) => Value::from(x),
                Fallback::Int(i) => Value::from(i),
                Fallback::Bool(b) => Value::Bool(b),
                Fallback::Text(s) => Value::from(s),
                Fallback::Fill(x) => {
                    let len = match d.kind {
                        Kind::Floats(Dim::States) => plant.n(),
                        _ => plant.m(),
                    };
                    Value::Sequence(vec![Value::from(x); len])
                }
                Fallback::SameAs(other) => values[other].clone(),
                Fallback::States => strings(&plant.states),
                Fallback::FirstState => strings(&plant.states[..1]),
                Fallback::Model | Fallback::Unset(_) => continue,
            };
            values.insert(key.clone(), v);
        }
        if let Kind::Floats(dim) = d.kind {
            let len = if dim == Dim::States {
                plant.n()
            } else {
                plant.m()
            };
            vector(&key, &values[&key], len)?;
        }
    }
    Ok(())
}

fn vector(key: &str, v: &Value, len: usize) -> VResult<()> {
    let v: Vec<f64> = serde_yaml_ng::from_value(v.clone()).expect("read checked the kind");
    if v.len() != len {
        let s = if len == 1 { "" } else { "s" };
        return bad(key, format!("needs {len} value{s}, has {}", v.len()));
    }
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        return bad(&format!("{key}[{i}]"), "must be finite");
    }
    Ok(())
}

// ---- step 3: rules across keys, then the typed settings

fn floats(values: &Values, key: &str) -> Vec<f64> {
    serde_yaml_ng::from_value(values[key].clone()).expect("fill checked the kind")
}

fn number(values: &Values, key: &str) -> f64 {
    values[key].as_f64().expect("fill checked the kind")
}

fn cross_checks(values: &Values, plant: &Shape) -> VResult<()> {
    let svars: Vec<&str> = plant.states.iter().map(String::as_str).collect();
    let xuvars: Vec<&str> = svars
        .iter()
        .copied()
        .chain(plant.inputs.iter().map(String::as_str))
        .collect();
    let outputs = texts(values, "controller.outputs").expect("filled");
    check_exprs("controller.outputs", &outputs, &svars)?;
    if let Some(r) = texts(values, "controller.reference") {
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
        check_exprs("controller.reference", &r, &["t"])?;
    }
    ordered_box(values, "controller.u_min", "controller.u_max", true)?;
    let basis = texts(values, "koopman.basis").expect("filled");
    check_exprs("koopman.basis", &basis, &xuvars)?;
    Basis::new(&basis, &plant.states, &plant.inputs).map_err(|e| match &e {
        crate::koopman::KoopmanError::StatesFirst { index, .. } => {
            (format!("koopman.basis[{index}]"), e.to_string())
        }
        _ => ("koopman.basis".to_string(), e.to_string()),
    })?;
    ordered_box(
        values,
        "koopman.explore_u_min",
        "koopman.explore_u_max",
        true,
    )?;
    ordered_box(values, "koopman.trial_x_min", "koopman.trial_x_max", false)?;
    io_ports(values, plant, outputs.len())?;
    let hold_min = number(values, "koopman.explore_hold_min_s");
    let hold_max = number(values, "koopman.explore_hold_max_s");
    if hold_max < hold_min {
        return bad(
            "koopman.explore_hold_max_s",
            format!("must be at least explore_hold_min_s ({hold_min}), is {hold_max}"),
        );
    }
    Ok(())
}

/// The message adapters: each port's fields against its type and count.
fn io_ports(values: &Values, plant: &Shape, outputs: usize) -> VResult<()> {
    use super::io::{Port, PortType};
    fn one<T: PortType + DeserializeOwned>(
        values: &Values,
        port: &str,
        len: usize,
        what: &str,
    ) -> VResult<()> {
        let p: Port<T> = serde_yaml_ng::from_value(section(values, &format!("io.{port}")))
            .map_err(|e| (format!("io.{port}"), e.to_string()))?;
        p.check(len, what)
            .map_err(|(k, reason)| (format!("io.{port}.{k}"), reason))
    }
    one::<super::io::StateType>(values, "state", plant.n(), "state")?;
    one::<super::io::CommandType>(values, "command", plant.m(), "input")?;
    one::<super::io::ReferenceType>(values, "reference", outputs, "output")
}

fn ordered_box(values: &Values, lo_key: &str, hi_key: &str, strict: bool) -> VResult<()> {
    let (lo, hi) = (floats(values, lo_key), floats(values, hi_key));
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

/// Compile expressions (each over `vars`) to check them, naming the bad one.
fn check_exprs(key: &str, srcs: &[String], vars: &[&str]) -> VResult<()> {
    for (i, s) in srcs.iter().enumerate() {
        Program::compile(&[s.as_str()], vars, &[])
            .map_err(|e| (format!("{key}[{i}]"), format!("\"{s}\": {}", e.root())))?;
    }
    Ok(())
}

/// The values under `section.` as a nested mapping (`qos.state.depth` -> `{state: {depth}}`).
fn section(values: &Values, section: &str) -> Value {
    let mut out = Mapping::new();
    for (key, v) in values {
        if let Some(rest) = key.strip_prefix(section).and_then(|r| r.strip_prefix('.')) {
            super::set_path(&mut out, rest, v.clone());
        }
    }
    Value::Mapping(out)
}

/// The typed settings from the complete values (serde: enums by their snake_case names).
fn build(values: Values, plant: Shape) -> VResult<Config> {
    fn typed<T: DeserializeOwned>(values: &Values, name: &str) -> VResult<T> {
        serde_path_to_error::deserialize(section(values, name)).map_err(|e| {
            let key = join(name, &e.path().to_string());
            (
                key,
                format!("{} (a table entry without a field?)", e.into_inner()),
            )
        })
    }
    let rest: PlantConfig = typed(&values, "plant")?;
    Ok(Config {
        source: PathBuf::new(),
        plant: PlantConfig {
            model: plant.model,
            states: plant.states,
            inputs: plant.inputs,
            ..rest
        },
        controller: typed(&values, "controller")?,
        koopman: typed(&values, "koopman")?,
        sim: typed(&values, "sim")?,
        monitor: typed(&values, "monitor")?,
        qos: typed(&values, "qos")?,
        io: typed(&values, "io")?,
        use_sim_time: values["use_sim_time"].as_bool().expect("filled"),
        ignored: Vec::new(),
        qos_overrides: Vec::new(),
    })
}

#[cfg(test)]
mod tests {
    use super::super::table::PARAMS;
    use super::*;

    /// Every table default passes its own entry's rules.
    #[test]
    fn defaults_are_in_range() {
        for d in PARAMS {
            let v = match d.default {
                Fallback::Float(x) => Value::from(x),
                Fallback::Int(i) => Value::from(i),
                Fallback::Bool(b) => Value::Bool(b),
                Fallback::Text(s) => Value::from(s),
                _ => continue,
            };
            parse(d, d.key, &v).unwrap_or_else(|e| panic!("{}: {e:?}", d.key));
        }
    }
}
