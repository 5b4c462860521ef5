//! ROS 2 parameters of a knr node: every config key is a declared parameter (dotted name, e.g.
//! `controller.alpha`), served over the six standard `rcl_interfaces` services so that
//! `ros2 param list/get/describe/set/dump` work.
//!
//! ros2-client's own parameter server describes a parameter by its value only; ours adds the
//! description, the unit, the range and `read_only`, all from the config's parameter table
//! (`crate::config::table`), which also says which parameters may change at runtime. A set
//! request is validated by running the whole config validation on the candidate (so the reasons
//! are the config's own); structural parameters (rates, dimensions, basis, plant, exploration)
//! are read-only at runtime.
//!
//! Every accepted change is published on `/parameter_events` (`rcl_interfaces/msg/
//! ParameterEvent`), as rclcpp does, so `ros2 topic echo /parameter_events`, rqt_reconfigure and
//! parameter-event handlers of other nodes see it: one event per parameter for
//! `set_parameters`, one for all of them for `set_parameters_atomically`, none for a refused
//! set. The declared parameters are announced once (`new_parameters`) when the node starts.

use crate::config::table::{descriptor, is_plant_runtime, is_runtime, NumRange};
use crate::config::{set_path, Config, ConfigError};
use ros2_client::parameters::raw;
use serde_yaml_ng::{Mapping, Value};
use std::path::Path;

/// A parameter value as ROS sees it.
pub fn to_value(v: &Value) -> raw::ParameterValue {
    let mut out = raw::ParameterValue {
        ptype: raw::ParameterType::NOT_SET,
        boolean_value: false,
        int_value: 0,
        double_value: 0.0,
        string_value: String::new(),
        byte_array: Vec::new(),
        bool_array: Vec::new(),
        int_array: Vec::new(),
        double_array: Vec::new(),
        string_array: Vec::new(),
    };
    match v {
        Value::Bool(b) => {
            out.ptype = raw::ParameterType::BOOL;
            out.boolean_value = *b;
        }
        Value::Number(n) if n.is_i64() || n.is_u64() => {
            out.ptype = raw::ParameterType::INTEGER;
            out.int_value = n.as_i64().unwrap_or(i64::MAX);
        }
        Value::Number(n) => {
            out.ptype = raw::ParameterType::DOUBLE;
            out.double_value = n.as_f64().unwrap_or(f64::NAN);
        }
        Value::String(s) => {
            out.ptype = raw::ParameterType::STRING;
            out.string_value = s.clone();
        }
        Value::Sequence(items) if items.iter().all(|x| x.is_string()) && !items.is_empty() => {
            out.ptype = raw::ParameterType::STRING_ARRAY;
            out.string_array = items
                .iter()
                .map(|x| x.as_str().unwrap_or("").to_string())
                .collect();
        }
        Value::Sequence(items) => {
            out.ptype = raw::ParameterType::DOUBLE_ARRAY;
            out.double_array = items
                .iter()
                .map(|x| x.as_f64().unwrap_or(f64::NAN))
                .collect();
        }
        _ => {}
    }
    out
}

/// A ROS value as YAML, given the declared type (integers are accepted for doubles, as
/// `ros2 param set ... 15` sends an integer).
fn from_value(v: &raw::ParameterValue, declared: u8) -> Result<Value, String> {
    use raw::ParameterType as T;
    let got = v.ptype;
    Ok(match (declared, got) {
        (T::DOUBLE, T::DOUBLE) => Value::Number(v.double_value.into()),
        (T::DOUBLE, T::INTEGER) => Value::Number((v.int_value as f64).into()),
        (T::INTEGER, T::INTEGER) => Value::Number(v.int_value.into()),
        (T::BOOL, T::BOOL) => Value::Bool(v.boolean_value),
        (T::STRING, T::STRING) => Value::String(v.string_value.clone()),
        (T::DOUBLE_ARRAY, T::DOUBLE_ARRAY) => Value::Sequence(
            v.double_array
                .iter()
                .map(|x| Value::Number((*x).into()))
                .collect(),
        ),
        (T::DOUBLE_ARRAY, T::INTEGER_ARRAY) => Value::Sequence(
            v.int_array
                .iter()
                .map(|x| Value::Number((*x as f64).into()))
                .collect(),
        ),
        (T::STRING_ARRAY, T::STRING_ARRAY) => {
            Value::Sequence(v.string_array.iter().cloned().map(Value::String).collect())
        }
        _ => {
            return Err(format!(
                "wrong type: expected {}, got {}",
                type_name(declared),
                type_name(got)
            ))
        }
    })
}

/// A ROS parameter type's name, as `ros2 param` says it.
fn type_name(t: u8) -> &'static str {
    use raw::ParameterType as T;
    match t {
        T::BOOL => "a bool",
        T::INTEGER => "an integer",
        T::DOUBLE => "a double",
        T::STRING => "a string",
        T::BYTE_ARRAY => "a byte array",
        T::BOOL_ARRAY => "a bool array",
        T::INTEGER_ARRAY => "an integer array",
        T::DOUBLE_ARRAY => "a double array",
        T::STRING_ARRAY => "a string array",
        _ => "no value",
    }
}

/// A parameter value for a log line (`3`, `[0.4]`).
pub fn show(v: &raw::ParameterValue) -> String {
    use raw::ParameterType as T;
    match v.ptype {
        T::BOOL => v.boolean_value.to_string(),
        T::INTEGER => v.int_value.to_string(),
        T::DOUBLE => v.double_value.to_string(),
        T::STRING => v.string_value.clone(),
        T::DOUBLE_ARRAY => format!("{:?}", v.double_array),
        T::INTEGER_ARRAY => format!("{:?}", v.int_array),
        T::STRING_ARRAY => format!("{:?}", v.string_array),
        _ => "(unset)".into(),
    }
}

/// Each leaf of the parameter mapping, as (dotted name, value).
fn leaves(m: &Mapping, prefix: &str, out: &mut Vec<(String, Value)>) {
    crate::config::leaves(m, prefix, &mut |k, v| out.push((k, v.clone())));
}

/// Which node a parameter store belongs to: it decides which runtime parameters may change.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NodeRole {
    /// The controller: the table's runtime parameters outside `plant.*`.
    Controller,
    /// The plant node: its model's parameters and `plant.input_gain` (a plant that changes).
    Plant,
}

/// The parameter store of one node.
pub struct Params {
    /// Whose runtime parameters may change.
    role: NodeRole,
    /// `plant.model`, for the descriptions of `plant.params.*`.
    model: &'static str,
    source: std::path::PathBuf,
    params: Mapping,
    list: Vec<(String, Value)>,
}

impl Params {
    /// From the node's validated config.
    pub fn new(cfg: &Config) -> Self {
        Self::with_role(cfg, NodeRole::Controller)
    }

    /// The plant node's store: `plant.params.*` and `plant.input_gain` may change, the rest
    /// is read-only.
    pub fn plant(cfg: &Config) -> Self {
        Self::with_role(cfg, NodeRole::Plant)
    }

    fn with_role(cfg: &Config, role: NodeRole) -> Self {
        let params = cfg.to_params();
        let mut list = Vec::new();
        leaves(&params, "", &mut list);
        Params {
            role,
            model: cfg.plant.model.name(),
            source: cfg.source.clone(),
            params,
            list,
        }
    }

    /// All names.
    pub fn names(&self) -> Vec<String> {
        self.list.iter().map(|(n, _)| n.clone()).collect()
    }

    /// Value of a name (NOT_SET when unknown).
    pub fn get(&self, name: &str) -> raw::ParameterValue {
        self.list
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, v)| to_value(v))
            .unwrap_or_else(|| to_value(&Value::Null))
    }

    /// Whether a name may change now.
    fn settable(&self, name: &str) -> bool {
        match self.role {
            NodeRole::Controller => is_runtime(name),
            NodeRole::Plant => is_plant_runtime(name),
        }
    }

    /// Descriptor of a name: description, unit, range and read-only from the parameter table.
    pub fn describe(&self, name: &str) -> raw::ParameterDescriptor {
        let ty = self.get(name).ptype;
        let known = self.list.iter().any(|(n, _)| n == name);
        let d = descriptor(name, self.model).filter(|_| known);
        let range = d.as_ref().and_then(|d| d.range);
        raw::ParameterDescriptor {
            name: name.to_string(),
            r#type: ty,
            description: match &d {
                Some(d) => d.description.clone(),
                None => "not a parameter of this node".into(),
            },
            additional_constraints: "validated as the params file is (file: key: reason)".into(),
            read_only: !self.settable(name),
            dynamic_typing: false,
            floating_point_range: match range {
                Some(NumRange::Float(from_value, to_value)) if ty == raw::ParameterType::DOUBLE => {
                    vec![raw::FloatingPointRange {
                        from_value,
                        to_value,
                        step: 0.0,
                    }]
                }
                _ => Vec::new(),
            },
            integer_range: match range {
                Some(NumRange::Int(from_value, to_value)) if ty == raw::ParameterType::INTEGER => {
                    vec![raw::IntegerRange {
                        from_value,
                        to_value,
                        step: 1,
                    }]
                }
                _ => Vec::new(),
            },
        }
    }

    /// Try to set parameters together: all or none. Returns the new config to apply.
    pub fn set(&mut self, changes: &[raw::Parameter]) -> Result<Config, String> {
        let mut candidate = self.params.clone();
        for p in changes {
            let Some((_, current)) = self.list.iter().find(|(n, _)| *n == p.name) else {
                return Err(format!("{}: not a parameter of this node", p.name));
            };
            if !self.settable(&p.name) {
                return Err(format!(
                    "{}: read-only while running (a structural setting: restart the node with the new value)",
                    p.name
                ));
            }
            let declared = to_value(current).ptype;
            let v = from_value(&p.value, declared).map_err(|e| format!("{}: {e}", p.name))?;
            set_path(&mut candidate, &p.name, v);
        }
        let cfg = Config::from_params(candidate.clone(), Path::new("(ros2 param set)"))
            .map_err(|e: ConfigError| format!("{}: {}", e.key, e.reason))?;
        self.params = candidate;
        self.list.clear();
        leaves(&self.params, "", &mut self.list);
        let mut cfg = cfg;
        cfg.source = self.source.clone();
        Ok(cfg)
    }

    /// A params file of the current values (what `ros2 param dump` reconstructs).
    pub fn dump(&self, node_fqn: &str) -> String {
        let mut inner = Mapping::new();
        inner.insert(
            "ros__parameters".into(),
            Value::Mapping(self.params.clone()),
        );
        let mut top = Mapping::new();
        top.insert(node_fqn.into(), Value::Mapping(inner));
        serde_yaml_ng::to_string(&top).unwrap_or_default()
    }
}

/// The six `rcl_interfaces` parameter services of a node, and its `/parameter_events`
/// publisher.
pub struct ParamServices {
    events: ros2_client::Publisher<raw::ParameterEvent>,
    node_fqn: String,
    list: ros2_client::Server<rcl::ListParametersRequest, rcl::ListParametersResponse>,
    get: ros2_client::Server<rcl::GetParametersRequest, rcl::GetParametersResponse>,
    types: ros2_client::Server<rcl::GetParameterTypesRequest, rcl::GetParameterTypesResponse>,
    set: ros2_client::Server<rcl::SetParametersRequest, rcl::SetParametersResponse>,
    set_atomic:
        ros2_client::Server<rcl::SetParametersRequest, rcl::SetParametersAtomicallyResponse>,
    describe: ros2_client::Server<rcl::DescribeParametersRequest, rcl::DescribeParametersResponse>,
    /// When the services are next looked at ([`Self::poll_with`]).
    next_poll: std::cell::Cell<std::time::Instant>,
}

use ros2_client::rcl_interfaces as rcl;

/// How often a polling node looks at its parameter services. Each look is six reader takes
/// (a lock of each topic's cache and a drain of its notifications): at every tick that was 5%
/// of the event loop of `knr controller --instances 100`, for requests that come once in a
/// while from a person or a launch file, for whom 20 ms more is nothing.
pub const PARAM_POLL_PERIOD: std::time::Duration = std::time::Duration::from_millis(20);

impl ParamServices {
    /// Create them under the node's private namespace.
    pub fn new(
        ctx: &ros2_client::Context,
        node: &mut ros2_client::Node,
        names: &super::args::Names,
        mapping: ros2_client::ServiceMapping,
    ) -> Result<Self, super::RosError> {
        let q = super::qos::service;
        let t = |n: &str| ros2_client::ServiceTypeName::new("rcl_interfaces", n);
        Ok(ParamServices {
            next_poll: std::cell::Cell::new(std::time::Instant::now()),
            events: node.create_publisher(
                &ctx.get_parameter_events_topic(),
                Some(super::qos::parameter_events()),
            )?,
            node_fqn: node.fully_qualified_name(),
            list: node.create_server(
                mapping,
                &names.name("~/list_parameters")?,
                &t("ListParameters"),
                q(),
                q(),
            )?,
            get: node.create_server(
                mapping,
                &names.name("~/get_parameters")?,
                &t("GetParameters"),
                q(),
                q(),
            )?,
            types: node.create_server(
                mapping,
                &names.name("~/get_parameter_types")?,
                &t("GetParameterTypes"),
                q(),
                q(),
            )?,
            set: node.create_server(
                mapping,
                &names.name("~/set_parameters")?,
                &t("SetParameters"),
                q(),
                q(),
            )?,
            set_atomic: node.create_server(
                mapping,
                &names.name("~/set_parameters_atomically")?,
                &t("SetParametersAtomically"),
                q(),
                q(),
            )?,
            describe: node.create_server(
                mapping,
                &names.name("~/describe_parameters")?,
                &t("DescribeParameters"),
                q(),
                q(),
            )?,
        })
    }

    /// Publish a `ParameterEvent` (stamped `stamp_ns`, ns of the node's clock) with these
    /// new and changed parameters at their current values; the event (to record).
    pub fn publish_event(
        &self,
        params: &Params,
        new: &[String],
        changed: &[String],
        stamp_ns: i64,
    ) -> raw::ParameterEvent {
        let list = |names: &[String]| {
            names
                .iter()
                .map(|n| raw::Parameter {
                    name: n.clone(),
                    value: params.get(n),
                })
                .collect()
        };
        let event = raw::ParameterEvent {
            stamp: ros2_client::builtin_interfaces::Time::from_nanos(stamp_ns),
            node: self.node_fqn.clone(),
            new_parameters: list(new),
            changed_parameters: list(changed),
            deleted_parameters: Vec::new(),
        };
        if let Err(e) = self.events.publish(event.clone()) {
            tracing::warn!(node = %self.node_fqn, error = ?e, "parameter event not published");
        }
        event
    }

    /// Announce every declared parameter (`new_parameters`), once when the node starts; the
    /// event.
    pub fn announce(&self, params: &Params, stamp_ns: i64) -> raw::ParameterEvent {
        self.publish_event(params, &params.names(), &[], stamp_ns)
    }

    /// Answer every pending request without blocking (for a node that polls, like the plant),
    /// at most once per [`PARAM_POLL_PERIOD`] (a call sooner does nothing). Sets go through
    /// `params`; a successful one returns the new config and is published on
    /// `/parameter_events`, stamped `stamp_ns` (ns of the node's clock).
    pub fn poll(&self, params: &mut Params, stamp_ns: i64) -> Option<Config> {
        self.poll_with(params, stamp_ns, |_| {})
    }

    /// [`Self::poll`], handing each published parameter event to `on_event` (to record it).
    pub fn poll_with(
        &self,
        params: &mut Params,
        stamp_ns: i64,
        mut on_event: impl FnMut(&raw::ParameterEvent),
    ) -> Option<Config> {
        let now = std::time::Instant::now();
        if now < self.next_poll.get() {
            return None;
        }
        self.next_poll.set(now + PARAM_POLL_PERIOD);
        let mut changed = None;
        while let Ok(Some((id, req))) = self.list.receive_request() {
            let names = params
                .names()
                .into_iter()
                .filter(|n| {
                    req.prefixes.is_empty()
                        || req
                            .prefixes
                            .iter()
                            .any(|p| n == p || n.starts_with(&format!("{p}.")))
                })
                .collect();
            let _ = self.list.send_response(
                id,
                rcl::ListParametersResponse {
                    result: rcl::ListParametersResult {
                        names,
                        prefixes: Vec::new(),
                    },
                },
            );
        }
        while let Ok(Some((id, req))) = self.get.receive_request() {
            let values = req.names.iter().map(|n| params.get(n)).collect();
            let _ = self
                .get
                .send_response(id, rcl::GetParametersResponse { values });
        }
        while let Ok(Some((id, req))) = self.types.receive_request() {
            let values = req.names.iter().map(|n| params.get(n).ptype).collect();
            let _ = self
                .types
                .send_response(id, rcl::GetParameterTypesResponse { values });
        }
        while let Ok(Some((id, req))) = self.describe.receive_request() {
            let values = req.names.iter().map(|n| params.describe(n)).collect();
            let _ = self
                .describe
                .send_response(id, rcl::DescribeParametersResponse { values });
        }
        let result = |r: Result<Config, String>, changed: &mut Option<Config>| match r {
            Ok(c) => {
                *changed = Some(c);
                raw::SetParametersResult {
                    successful: true,
                    reason: String::new(),
                }
            }
            Err(reason) => raw::SetParametersResult {
                successful: false,
                reason,
            },
        };
        let names = |ps: &[raw::Parameter]| ps.iter().map(|p| p.name.clone()).collect::<Vec<_>>();
        while let Ok(Some((id, req))) = self.set.receive_request() {
            let results = req
                .parameter
                .iter()
                .map(|p| {
                    let one = std::slice::from_ref(p);
                    let r = result(params.set(one), &mut changed);
                    if r.successful {
                        on_event(&self.publish_event(params, &[], &names(one), stamp_ns));
                    }
                    r
                })
                .collect();
            let _ = self
                .set
                .send_response(id, rcl::SetParametersResponse { results });
        }
        while let Ok(Some((id, req))) = self.set_atomic.receive_request() {
            let r = result(params.set(&req.parameter), &mut changed);
            if r.successful {
                on_event(&self.publish_event(params, &[], &names(&req.parameter), stamp_ns));
            }
            let _ = self
                .set_atomic
                .send_response(id, rcl::SetParametersAtomicallyResponse { result: r });
        }
        changed
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> Config {
        let path = format!("{}/config/van_der_pol.yaml", env!("CARGO_MANIFEST_DIR"));
        Config::load(Path::new(&path)).unwrap()
    }

    fn double(name: &str, v: f64) -> raw::Parameter {
        raw::Parameter {
            name: name.into(),
            value: to_value(&Value::Number(v.into())),
        }
    }

    #[test]
    fn get_set_refuse_and_dump() {
        let mut p = Params::new(&cfg());
        assert!(p.names().contains(&"controller.alpha".to_string()));
        assert!(p.names().contains(&"plant.params.mu".to_string()));
        assert_eq!(p.get("controller.alpha").double_value, 20.0);
        let c = p.set(&[double("controller.alpha", 15.0)]).unwrap();
        assert_eq!(c.controller.alpha, 15.0);
        assert_eq!(p.get("controller.alpha").double_value, 15.0);
        // an integer for a double is accepted
        let int = raw::Parameter {
            name: "controller.alpha".into(),
            value: to_value(&Value::Number(12.into())),
        };
        assert_eq!(p.set(&[int]).unwrap().controller.alpha, 12.0);
        let e = p.set(&[double("controller.alpha", -1.0)]).unwrap_err();
        assert!(
            e.contains("controller.alpha") && e.contains("positive"),
            "{e}"
        );
        let e = p.set(&[double("controller.rate_hz", 50.0)]).unwrap_err();
        assert!(e.contains("read-only"), "{e}");
        let e = p.set(&[double("nope", 1.0)]).unwrap_err();
        assert!(e.contains("not a parameter"), "{e}");
        // all or none
        let e = p.set(&[
            double("controller.alpha", 30.0),
            double("controller.damping", -1.0),
        ]);
        assert!(e.is_err());
        assert_eq!(p.get("controller.alpha").double_value, 12.0);
        let d = p.describe("controller.alpha");
        assert!(!d.read_only && !d.description.is_empty());
        assert_eq!(d.floating_point_range.len(), 1);
        assert!(p.describe("koopman.basis").read_only);
        for example in ["van_der_pol", "overhead_crane", "diff_drive"] {
            let path = format!("{}/config/{example}.yaml", env!("CARGO_MANIFEST_DIR"));
            let all = Params::new(&Config::load(Path::new(&path)).unwrap());
            for n in all.names() {
                let d = all.describe(&n).description;
                assert!(
                    !d.is_empty() && !d.contains("not a parameter"),
                    "{n} has no description"
                );
            }
        }
        // the controller does not change the plant; the plant node changes nothing else
        let e = p.set(&[double("plant.params.mu", 3.0)]).unwrap_err();
        assert!(e.contains("read-only"), "{e}");
        let mut pl = Params::plant(&cfg());
        let c = pl.set(&[double("plant.params.mu", 3.0)]).unwrap();
        assert_eq!(
            c.plant.model,
            crate::config::PlantModel::VanDerPol { mu: 3.0 }
        );
        assert!(!pl.describe("plant.input_gain").read_only);
        assert!(pl.describe("controller.alpha").read_only);
        let gain = |v: Vec<f64>| raw::Parameter {
            name: "plant.input_gain".into(),
            value: to_value(&Value::Sequence(v.into_iter().map(Value::from).collect())),
        };
        assert_eq!(pl.set(&[gain(vec![0.4])]).unwrap().plant.input_gain, [0.4]);
        for (bad, why) in [
            (gain(vec![0.4, 1.0]), "needs 1 value"),
            (gain(vec![f64::NAN]), "finite"),
            (double("plant.params.mu", -1.0), "positive"),
            (double("plant.params.nope", 1.0), "not a parameter"),
            (double("controller.alpha", 1.0), "read-only"),
        ] {
            let e = pl.set(&[bad]).unwrap_err();
            assert!(e.contains(why), "{e}");
        }
        assert_eq!(pl.get("plant.params.mu").double_value, 3.0);
        assert_eq!(pl.get("plant.input_gain").double_array, [0.4]);
        // the dump is a params file we load
        let text = p.dump("/knr/controller");
        let back = Config::from_str(&text, Path::new("dump.yaml")).unwrap();
        assert_eq!(back.controller.alpha, 12.0);
    }

    /// Every runtime parameter of every shipped example, on the node that may change it: NaN,
    /// infinity, a value outside its range and a value of the wrong type are refused with a
    /// reason naming the key, and the running values stay as they were.
    #[test]
    fn every_runtime_key_refuses_nan_out_of_range_and_wrong_types() {
        use crate::config::table::{Range, PARAMS};
        let mut checked = 0;
        for example in ["van_der_pol", "overhead_crane", "diff_drive", "unicycle"] {
            let path = format!("{}/config/{example}.yaml", env!("CARGO_MANIFEST_DIR"));
            let cfg = Config::load(Path::new(&path)).unwrap();
            for mut p in [Params::new(&cfg), Params::plant(&cfg)] {
                let before = p.dump("/n");
                let names: Vec<String> = p.names().into_iter().filter(|n| p.settable(n)).collect();
                for name in names {
                    let current = p.get(&name);
                    let with = |f: &dyn Fn(&mut raw::ParameterValue)| {
                        let mut v = current.clone();
                        f(&mut v);
                        v
                    };
                    // the wrong type: a number for a string, a string for anything else
                    let wrong = if current.ptype == raw::ParameterType::STRING {
                        with(&|v| {
                            v.ptype = raw::ParameterType::DOUBLE;
                            v.double_value = 1.0;
                        })
                    } else {
                        with(&|v| {
                            v.ptype = raw::ParameterType::STRING;
                            v.string_value = "1.0".into();
                        })
                    };
                    let mut bad = vec![(wrong, "wrong type")];
                    match current.ptype {
                        raw::ParameterType::DOUBLE => {
                            bad.push((with(&|v| v.double_value = f64::NAN), ""));
                            bad.push((with(&|v| v.double_value = f64::INFINITY), ""));
                        }
                        raw::ParameterType::DOUBLE_ARRAY if !current.double_array.is_empty() => {
                            bad.push((with(&|v| v.double_array[0] = f64::NAN), ""));
                        }
                        _ => {}
                    }
                    let def = PARAMS.iter().find(|d| d.key == name);
                    let out_of_range = match (def.map(|d| d.range), current.ptype) {
                        (Some(Range::Positive), raw::ParameterType::DOUBLE) => Some(0.0),
                        (Some(Range::NonNegative), raw::ParameterType::DOUBLE) => Some(-1.0),
                        _ => None,
                    };
                    if let Some(x) = out_of_range {
                        bad.push((with(&|v| v.double_value = x), ""));
                    }
                    for (value, why) in bad {
                        let e = p
                            .set(&[raw::Parameter {
                                name: name.clone(),
                                value: value.clone(),
                            }])
                            .expect_err(&format!("{example}: {name} accepted {value:?}"));
                        assert!(e.starts_with(&name) && e.contains(why), "{name}: {e}");
                        assert_eq!(p.dump("/n"), before, "{name} changed after a refusal");
                        checked += 1;
                    }
                }
            }
        }
        eprintln!("{checked} refusals checked");
        assert!(checked > 150, "{checked} refusals checked");
    }
}
