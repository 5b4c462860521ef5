//! Scripted plant changes: `knr plant --change AT_S:KEY=VALUE`.
//!
//! Why a schedule on the plant, not a script beside it: a test or a demo of a plant that
//! changes (a payload picked up, a worn actuator) needs the change at a known instant of the
//! plant's own time, reproducibly, also on simulated time where no outside `ros2 param set`
//! could hit a given step. A scheduled change goes through the same path as a runtime
//! `set_parameters` ([`super::params::Params::set`]: the config's validation, the log line,
//! the parameter event, the recording), so both are one mechanism. Every change is validated
//! when the node starts, in time order against the config as the earlier changes leave it, so
//! a bad one stops the process before anything runs.

use super::params::{to_value, Params};
use crate::config::Config;
use ros2_client::parameters::raw;
use serde_yaml_ng::Value;

/// One scheduled change: at `at_s` (s of the plant's time), set `key` to `value`.
#[derive(Clone, Debug, PartialEq)]
pub struct PlantChange {
    /// Seconds since the plant started (simulated seconds with `--clock`).
    pub at_s: f64,
    /// The parameter (`plant.params.mu`, `plant.input_gain`).
    pub key: String,
    /// Its new value (YAML, as `-p name:=value` takes it).
    pub value: Value,
    /// The argument as given (for messages).
    pub text: String,
}

impl PlantChange {
    /// Parse `AT_S:KEY=VALUE` (VALUE is YAML: `3`, `[0.4]`).
    pub fn parse(text: &str) -> Result<PlantChange, String> {
        let bad = |why: &str| Err(format!("--change {text}: {why}"));
        let Some((at, rest)) = text.split_once(':') else {
            return bad("expected AT_S:KEY=VALUE");
        };
        let Some((key, value)) = rest.split_once('=') else {
            return bad("expected AT_S:KEY=VALUE");
        };
        let at_s: f64 = match at.trim().parse() {
            Ok(t) => t,
            Err(_) => return bad(&format!("time {at:?} is not a number of seconds")),
        };
        if !at_s.is_finite() || at_s < 0.0 {
            return bad(&format!(
                "time {at_s} is in the past (seconds since the plant started, >= 0)"
            ));
        }
        let key = key.trim();
        if key.is_empty() {
            return bad("empty parameter name");
        }
        let value: Value = match serde_yaml_ng::from_str(value) {
            Ok(Value::Null) | Err(_) => return bad(&format!("value {value:?} is not YAML")),
            Ok(v) => v,
        };
        Ok(PlantChange {
            at_s,
            key: key.to_string(),
            value,
            text: text.to_string(),
        })
    }

    /// The change as a ROS parameter (what `ros2 param set` would send).
    pub fn parameter(&self) -> raw::Parameter {
        raw::Parameter {
            name: self.key.clone(),
            value: to_value(&self.value),
        }
    }
}

/// The changes of a run in time order, and how many were applied.
#[derive(Clone, Debug, Default)]
pub struct Schedule {
    changes: Vec<PlantChange>,
    next: usize,
}

impl Schedule {
    /// Validate `changes` against `cfg` (the plant node's parameters), in time order (a stable
    /// sort: changes at one instant apply in the order given). The first bad one is the error,
    /// naming it and the reason.
    pub fn new(cfg: &Config, mut changes: Vec<PlantChange>) -> Result<Schedule, String> {
        changes.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
        let mut params = Params::plant(cfg);
        for c in &changes {
            params
                .set(&[c.parameter()])
                .map_err(|e| format!("--change {}: {e}", c.text))?;
        }
        Ok(Schedule { changes, next: 0 })
    }

    /// The next change due at or before `t` (s of the plant's time), if any.
    pub fn due(&mut self, t: f64) -> Option<PlantChange> {
        let c = self.changes.get(self.next).filter(|c| c.at_s <= t + 1e-9)?;
        self.next += 1;
        Some(c.clone())
    }

    /// The time of the next change not yet applied.
    pub fn next_at(&self) -> Option<f64> {
        self.changes.get(self.next).map(|c| c.at_s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> Config {
        let path = format!("{}/config/van_der_pol.yaml", env!("CARGO_MANIFEST_DIR"));
        Config::load(std::path::Path::new(&path)).unwrap()
    }

    #[test]
    fn parse_validate_and_schedule() {
        let c = PlantChange::parse("40:plant.input_gain=[0.4]").unwrap();
        assert_eq!((c.at_s, c.key.as_str()), (40.0, "plant.input_gain"));
        let mu = PlantChange::parse("30:plant.params.mu=3").unwrap();
        let mut s = Schedule::new(&cfg(), vec![c, mu]).unwrap();
        assert_eq!(s.next_at(), Some(30.0), "in time order");
        assert!(s.due(29.99).is_none());
        assert_eq!(s.due(30.0).unwrap().key, "plant.params.mu");
        assert!(s.due(39.0).is_none());
        assert_eq!(s.due(41.0).unwrap().key, "plant.input_gain");
        assert!(s.due(1e9).is_none());
        for (arg, why) in [
            ("-1:plant.params.mu=3", "in the past"),
            ("x:plant.params.mu=3", "not a number"),
            ("5plant.params.mu=3", "AT_S:KEY=VALUE"),
            ("5:plant.params.mu", "AT_S:KEY=VALUE"),
            ("5:plant.params.mu=", "not YAML"),
        ] {
            let e = PlantChange::parse(arg).unwrap_err();
            assert!(e.contains(arg) && e.contains(why), "{e}");
        }
        for (arg, why) in [
            ("5:plant.params.nope=3", "not a parameter"),
            ("5:plant.input_gain=[0.4, 1]", "needs 1 value"),
            ("5:plant.params.mu=-3", "positive"),
            ("5:plant.params.mu=fast", "wrong type"),
            ("5:controller.alpha=3", "read-only"),
        ] {
            let c = PlantChange::parse(arg).unwrap();
            let e = Schedule::new(&cfg(), vec![c]).unwrap_err();
            assert!(e.contains(arg) && e.contains(why), "{e}");
        }
    }
}
