//! Parameter layers, as a ROS 2 node gets them: params files (node entries matched by name,
//! `ros__parameters` maps deep-merged in order, dotted keys expanded) and `-p name:=value`
//! overrides, merged into one mapping that [`super::validate`] checks against the table.
//!
//! Kept apart from the table and the checks because it is about ROS 2's file format and
//! precedence rules only: which value wins, and which layer set a key (so that an error names
//! the file, or the `-p` argument, the user has to fix).

use super::validate::finish;
use super::{Config, ConfigError};
use std::path::{Path, PathBuf};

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
        let (params, ignored) = file_params(text, path, None)?;
        let mut cfg = finish(params, &[(String::new(), path.to_path_buf())], path)?;
        cfg.ignored.splice(0..0, ignored);
        Ok(cfg)
    }

    /// Layered parameters, as a ROS 2 node gets them: params files in order (only the entries
    /// whose node name matches `node_fqn`: `/**`, `/ns/name`, `name`, globs with `*` / `**`;
    /// all entries when `node_fqn` is `None`), then `-p name:=value` overrides in order; later
    /// layers win key by key. Errors name the layer that set the offending key.
    pub fn load_layers(layers: &[Layer], node_fqn: Option<&str>) -> Result<Config, ConfigError> {
        let mut merged = serde_yaml_ng::Mapping::new();
        let mut provenance: Vec<(String, PathBuf)> = Vec::new();
        let mut first_file = None;
        let mut ignored = Vec::new();
        for layer in layers {
            match layer {
                Layer::File(path) => {
                    let text = std::fs::read_to_string(path).map_err(|e| ConfigError {
                        file: path.clone(),
                        key: "(file)".into(),
                        reason: e.to_string(),
                    })?;
                    let (m, other_nodes) = file_params(&text, path, node_fqn)?;
                    ignored.extend(other_nodes);
                    leaves(&m, "", &mut |k, _| provenance.push((k, path.clone())));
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
        let mut cfg = finish(merged, &provenance, &main)?;
        cfg.ignored.splice(0..0, ignored);
        Ok(cfg)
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

/// Each leaf of a nested mapping, as its dotted key (`controller.alpha`) and value.
pub(crate) fn leaves(
    m: &serde_yaml_ng::Mapping,
    prefix: &str,
    out: &mut impl FnMut(String, &serde_yaml_ng::Value),
) {
    for (k, v) in m {
        let k = k.as_str().unwrap_or("?");
        let key = if prefix.is_empty() {
            k.to_string()
        } else {
            format!("{prefix}.{k}")
        };
        match v {
            serde_yaml_ng::Value::Mapping(inner) => leaves(inner, &key, out),
            _ => out(key, v),
        }
    }
}

/// The top-level names knr reads (its sections and `use_sim_time`).
fn known_top() -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    for k in super::table::concrete_keys() {
        let head = k.split('.').next().unwrap_or(&k).to_string();
        if !out.contains(&head) {
            out.push(head);
        }
    }
    out.push(super::QOS_OVERRIDES.to_string());
    out
}

/// A shared bringup file's `/**` block holds other nodes' keys too: as rclcpp ignores
/// overrides it did not declare, top-level keys knr does not know are dropped from wildcard
/// entries and returned (`file: key`), for one warning. A key a typo away from one of knr's
/// (`planet` for `plant`) stays an error, as does anything unknown inside knr's sections or in
/// an entry that names the node itself.
fn drop_other_nodes_keys(
    params: &mut serde_yaml_ng::Mapping,
    path: &Path,
) -> Result<Vec<String>, ConfigError> {
    let known = known_top();
    let mut ignored = Vec::new();
    let keys: Vec<serde_yaml_ng::Value> = params.keys().cloned().collect();
    for k in keys {
        let name = k.as_str().unwrap_or_default().to_string();
        if known.contains(&name) {
            continue;
        }
        // a typo of one of knr's longer names (`planet`, `contoller`); short keys of other
        // nodes (`imu`, `tf`, `fps`) are not near misses of `io`, `qos` or `sim`
        let near_miss = |n: &String| {
            let d = strsim::damerau_levenshtein(n, &name);
            n.len() >= 4 && name.len() >= 4 && d <= if n.len() <= 5 { 1 } else { 2 }
        };
        if let Some(near) = known.iter().find(|n| near_miss(n)) {
            return Err(ConfigError {
                file: path.to_path_buf(),
                key: name.clone(),
                reason: format!("unknown field `{name}` (did you mean `{near}`?)"),
            });
        }
        params.remove(&k);
        ignored.push(format!("{}: {name}", path.display()));
    }
    Ok(ignored)
}

/// The merged `ros__parameters` of a file's matching node entries, and the other nodes' keys
/// dropped from its wildcard entries ([`drop_other_nodes_keys`]).
fn file_params(
    text: &str,
    path: &Path,
    node_fqn: Option<&str>,
) -> Result<(serde_yaml_ng::Mapping, Vec<String>), ConfigError> {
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
        let mut ignored = Vec::new();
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
                serde_yaml_ng::Value::Mapping(p) => {
                    let mut p = expand_dotted(p);
                    if node_name.contains('*') {
                        ignored.extend(drop_other_nodes_keys(&mut p, path)?);
                    }
                    deep_merge(&mut merged, p)
                }
                serde_yaml_ng::Value::Null => {}
                _ => {
                    return Err(err(
                        &format!("{node_name}.ros__parameters"),
                        "expected a mapping".into(),
                    ))
                }
            }
        }
        Ok((merged, ignored))
    }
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
