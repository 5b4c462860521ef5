//! `--ros-args`, parsed as rcl parses them (the subset that applies to a node without an rmw
//! plugin): `-r/--remap [node:]from:=to` (with `__ns` and `__node`), `-p/--param name:=value`
//! (YAML-typed), `--params-file FILE`, `--log-level [name:=]LEVEL`, and the flags
//! `--enable/disable-rosout-logs`, `--enable/disable-stdout-logs`. `--` ends a section; several
//! `--ros-args` sections may appear. Anything else is an error naming the argument.
//!
//! Names follow REP-144 / rcl: a relative name is expanded in the node's namespace, `~/x` in the
//! node's private namespace, and remap rules compare fully-qualified names after expansion.

use std::path::PathBuf;

/// A bad `--ros-args` argument.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("--ros-args: {arg}: {reason}")]
pub struct ArgError {
    /// The offending argument (with its option).
    pub arg: String,
    /// What is wrong.
    pub reason: String,
}

fn bad(arg: impl Into<String>, reason: impl Into<String>) -> ArgError {
    ArgError {
        arg: arg.into(),
        reason: reason.into(),
    }
}

/// One remap rule.
#[derive(Debug, Clone, PartialEq)]
pub struct Remap {
    /// Applies only to this node name (`node:from:=to`), or to every node.
    pub node: Option<String>,
    /// Match (a name, maybe relative).
    pub from: String,
    /// Replacement.
    pub to: String,
}

/// Parsed ROS arguments.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RosArgs {
    /// Remap rules in order (first match wins, as in rcl).
    pub remaps: Vec<Remap>,
    /// `-p name:=value` in order (later wins); values are YAML text.
    pub params: Vec<(String, String)>,
    /// `--params-file` in order.
    pub params_files: Vec<PathBuf>,
    /// `--log-level`: the default level, and per-logger levels.
    pub log_level: Option<String>,
    /// Per-logger levels (`--log-level name:=level`).
    pub logger_levels: Vec<(String, String)>,
    /// `--disable-rosout-logs`.
    pub rosout: Option<bool>,
    /// `--disable-stdout-logs`.
    pub stdout: Option<bool>,
    /// `-e/--enclave`: the keystore enclave when `ROS_SECURITY_ENABLE=true`.
    pub enclave: Option<String>,
}

const LEVELS: [&str; 5] = ["debug", "info", "warn", "error", "fatal"];

fn level(arg: &str, v: &str) -> Result<String, ArgError> {
    let l = v.to_ascii_lowercase();
    if LEVELS.contains(&l.as_str()) {
        Ok(l)
    } else {
        Err(bad(
            arg,
            format!("unknown log level {v:?} (debug, info, warn, error, fatal)"),
        ))
    }
}

fn valid_name(s: &str) -> bool {
    !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '/' || c == '~')
        && !s.contains("//")
}

/// A `-r`/`--remap` value `[node:]from:=to` (option `opt`).
fn remap(opt: &str, v: &str) -> Result<Remap, ArgError> {
    let arg = format!("{opt} {v}");
    let (lhs, to) = v
        .split_once(":=")
        .ok_or_else(|| bad(&arg, "expected from:=to"))?;
    let (node, from) = match lhs.split_once(':') {
        Some((n, f)) => (Some(n.to_string()), f),
        None => (None, lhs),
    };
    if to.is_empty() || from.is_empty() {
        return Err(bad(&arg, "empty name"));
    }
    match from {
        "__ns" => {
            if !to.starts_with('/') || !valid_name(to) || to.contains('~') {
                return Err(bad(&arg, "__ns must be an absolute namespace"));
            }
        }
        "__node" | "__name" => {
            if !to.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
                || to.starts_with(|c: char| c.is_ascii_digit())
            {
                return Err(bad(&arg, "__node must be a plain node name"));
            }
        }
        f => {
            if !valid_name(f) || !valid_name(to) {
                return Err(bad(&arg, "invalid topic or service name"));
            }
        }
    }
    let from = if from == "__name" { "__node" } else { from };
    Ok(Remap {
        node,
        from: from.to_string(),
        to: to.to_string(),
    })
}

/// A `-p`/`--param` value `name:=value` (option `opt`); the value must be YAML.
fn param(opt: &str, v: &str) -> Result<(String, String), ArgError> {
    let arg = format!("{opt} {v}");
    let (name, value) = v
        .split_once(":=")
        .ok_or_else(|| bad(&arg, "expected name:=value"))?;
    // rclcpp's `qos_overrides./topic/name.publisher.reliability` holds a topic name in one
    // of its segments, slashes included
    let segment_ok = |p: &str| {
        !p.is_empty()
            && p.chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '/')
    };
    if name.is_empty() || !name.split('.').all(segment_ok) {
        return Err(bad(&arg, "invalid parameter name"));
    }
    if serde_yaml_ng::from_str::<serde_yaml_ng::Value>(value).is_err() {
        return Err(bad(&arg, "the value is not valid YAML"));
    }
    Ok((name.to_string(), value.to_string()))
}

impl RosArgs {
    /// Parse the words after `--ros-args` (the caller strips the first `--ros-args`; later
    /// `--ros-args` and `--` are handled here).
    pub fn parse<S: AsRef<str>>(words: &[S]) -> Result<Self, ArgError> {
        let mut out = RosArgs::default();
        let mut i = 0;
        let mut in_ros = true;
        let next = |i: &mut usize, opt: &str| -> Result<String, ArgError> {
            *i += 1;
            words
                .get(*i)
                .map(|w| w.as_ref().to_string())
                .ok_or_else(|| bad(opt, "needs a value"))
        };
        while i < words.len() {
            let w = words[i].as_ref();
            if !in_ros {
                if w == "--ros-args" {
                    in_ros = true;
                    i += 1;
                    continue;
                }
                return Err(bad(w, "not a ROS argument (outside --ros-args)"));
            }
            match w {
                "--ros-args" => {}
                "--" => in_ros = false,
                "-r" | "--remap" => {
                    let v = next(&mut i, w)?;
                    out.remaps.push(remap(w, &v)?);
                }
                "-p" | "--param" => {
                    let v = next(&mut i, w)?;
                    out.params.push(param(w, &v)?);
                }
                "--params-file" => {
                    let v = next(&mut i, w)?;
                    out.params_files.push(PathBuf::from(v));
                }
                "--log-level" => {
                    let v = next(&mut i, w)?;
                    let arg = format!("{w} {v}");
                    match v.split_once(":=") {
                        Some((name, l)) => {
                            out.logger_levels.push((name.to_string(), level(&arg, l)?))
                        }
                        None => out.log_level = Some(level(&arg, &v)?),
                    }
                }
                "--enable-rosout-logs" => out.rosout = Some(true),
                "--disable-rosout-logs" => out.rosout = Some(false),
                "--enable-stdout-logs" => out.stdout = Some(true),
                "--disable-stdout-logs" => out.stdout = Some(false),
                "--enable-external-lib-logs" | "--disable-external-lib-logs" => {}
                "-e" | "--enclave" => out.enclave = Some(next(&mut i, w)?),
                o => return Err(bad(o, "unknown ROS argument")),
            }
            i += 1;
        }
        Ok(out)
    }

    /// Namespace and node name after `__ns` / `__node` remaps (node-specific rules match the
    /// default node name).
    pub fn node_identity(&self, default_ns: &str, default_node: &str) -> (String, String) {
        let mut ns = default_ns.to_string();
        let mut node = default_node.to_string();
        for r in &self.remaps {
            if r.node.as_deref().is_some_and(|n| n != default_node) {
                continue;
            }
            match r.from.as_str() {
                "__ns" => ns = r.to.clone(),
                "__node" => node = r.to.clone(),
                _ => {}
            }
        }
        (ns, node)
    }

    /// Topic / service name resolution for a node (`ns`, `node` after remapping).
    pub fn names(&self, ns: &str, node: &str) -> Names {
        Names {
            ns: ns.to_string(),
            node: node.to_string(),
            rules: self
                .remaps
                .iter()
                .filter(|r| !r.from.starts_with("__"))
                .filter(|r| r.node.as_deref().is_none_or(|n| n == node))
                .cloned()
                .collect(),
        }
    }
}

/// Expands names in a node's namespace and applies its remap rules.
#[derive(Debug, Clone, PartialEq)]
pub struct Names {
    ns: String,
    node: String,
    rules: Vec<Remap>,
}

impl Names {
    /// No remaps.
    pub fn plain(ns: &str, node: &str) -> Self {
        Names {
            ns: ns.to_string(),
            node: node.to_string(),
            rules: Vec::new(),
        }
    }

    /// The node's namespace.
    pub fn namespace(&self) -> &str {
        &self.ns
    }

    /// The node's name.
    pub fn node(&self) -> &str {
        &self.node
    }

    /// Expand a name: absolute stays, `~/x` is `<ns>/<node>/x`, relative is `<ns>/x`.
    pub fn expand(&self, name: &str) -> String {
        let ns = self.ns.trim_end_matches('/');
        if name.starts_with('/') {
            name.to_string()
        } else if let Some(rest) = name.strip_prefix("~/") {
            format!("{ns}/{}/{rest}", self.node)
        } else if name == "~" {
            format!("{ns}/{}", self.node)
        } else {
            format!("{ns}/{name}")
        }
    }

    /// The resolved name as a ros2-client [`ros2_client::Name`].
    pub fn name(&self, name: &str) -> Result<ros2_client::Name, super::RosError> {
        let fq = self.resolve(name);
        let (ns, base) = fq.rsplit_once('/').unwrap_or(("", &fq));
        let ns = if ns.is_empty() { "/" } else { ns };
        Ok(ros2_client::Name::new(ns, base)?)
    }

    /// The fully-qualified name of `name` after remapping (first matching rule).
    pub fn resolve(&self, name: &str) -> String {
        let fq = self.expand(name);
        for r in &self.rules {
            if self.expand(&r.from) == fq {
                return self.expand(&r.to);
            }
        }
        fq
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(s: &str) -> Result<RosArgs, ArgError> {
        let w: Vec<&str> = s.split_whitespace().collect();
        RosArgs::parse(&w)
    }

    #[test]
    fn namespaces_nodes_and_topic_remaps_resolve_like_rcl() {
        let a = parse("-r __ns:=/robot1 -r __node:=ctl -r state:=/sensors/x -r ctl:command:=cmd_out -r other:reference:=nope").unwrap();
        let (ns, node) = a.node_identity("/knr", "controller");
        assert_eq!((ns.as_str(), node.as_str()), ("/robot1", "ctl"));
        let n = a.names(&ns, &node);
        assert_eq!(n.resolve("state"), "/sensors/x");
        assert_eq!(n.resolve("command"), "/robot1/cmd_out");
        assert_eq!(n.resolve("reference"), "/robot1/reference");
        assert_eq!(n.resolve("~/reset_model"), "/robot1/ctl/reset_model");
        assert_eq!(n.resolve("/diagnostics"), "/diagnostics");
        // a rule written with the full name matches too
        let a = parse("-r /robot1/state:=joint_state").unwrap();
        assert_eq!(
            a.names("/robot1", "c").resolve("state"),
            "/robot1/joint_state"
        );
    }

    #[test]
    fn params_log_levels_and_sections() {
        let a = parse("-p controller.alpha:=15.0 -p koopman.basis:=[x1,x2] --params-file a.yaml --log-level debug --log-level knr:=warn -- --ros-args --params-file b.yaml --disable-rosout-logs").unwrap();
        assert_eq!(a.params.len(), 2);
        assert_eq!(
            a.params_files,
            vec![PathBuf::from("a.yaml"), PathBuf::from("b.yaml")]
        );
        assert_eq!(a.log_level.as_deref(), Some("debug"));
        assert_eq!(
            a.logger_levels,
            vec![("knr".to_string(), "warn".to_string())]
        );
        assert_eq!(a.rosout, Some(false));
    }

    #[test]
    fn errors_name_the_argument() {
        for (args, needle) in [
            ("-r state", "-r state"),
            ("-r __ns:=relative", "__ns:=relative"),
            ("-p alpha", "-p alpha"),
            ("-p a..b:=1", "a..b:=1"),
            ("-p a:=[1,", "a:=[1,"),
            ("--log-level loud", "loud"),
            ("--bogus", "--bogus"),
            ("-r", "-r"),
            ("-- stray", "stray"),
        ] {
            let e = parse(args).unwrap_err();
            assert!(e.to_string().contains(needle), "{args}: {e}");
        }
    }
}
