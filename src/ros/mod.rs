//! The only part of knr that knows ROS 2: wire messages, QoS, names, and the controller and
//! plant nodes over `ros2-client` (pure Rust, RustDDS). The numeric core knows nothing of it.
//!
//! Naming follows ROS 2: topics are relative to the node's namespace (default `/knr`), their
//! DDS names get the `rt/` prefix from ros2-client, and type names are
//! `pkg::msg::dds_::Type_`, so rclpy nodes and `ros2 topic` tools see ours.

pub mod args;
pub mod changes;
pub(crate) mod clock;
pub mod controller;
pub mod convert;
pub(crate) mod io;
pub mod lifecycle;
pub mod live;
pub mod msgs;
pub mod params;
pub mod plant;
pub mod qos;
pub mod realtime;
pub mod rosout;
pub mod security;
pub mod summary;

use ros2_client::Name;

/// Errors of the ROS layer.
#[derive(Debug, thiserror::Error)]
pub enum RosError {
    /// Creating a DDS entity failed.
    #[error("DDS: {0}")]
    Create(String),
    /// A bad node, topic or service name.
    #[error("name: {0}")]
    Name(String),
    /// The core refused the setup.
    #[error(transparent)]
    Online(#[from] crate::online::OnlineError),
    /// The node's options are refused (e.g. a bad `--change`), with the reason.
    #[error("{0}")]
    Setup(String),
    /// The recording could not start.
    #[error("--record")]
    Record(#[from] crate::record::RecordError),
}

impl From<ros2_client::CreateError> for RosError {
    fn from(e: ros2_client::CreateError) -> Self {
        match e {
            // the enclave's permissions.p7s does not grant this topic: say so plainly
            ros2_client::CreateError::Middleware { reason } if reason.contains("security") => {
                RosError::Setup(format!(
                    "security: {reason} (the enclave's permissions do not grant it)"
                ))
            }
            e => RosError::Create(format!("{e:?}")),
        }
    }
}

impl From<ros2_client::names::NameError> for RosError {
    fn from(e: ros2_client::names::NameError) -> Self {
        RosError::Name(format!("{e:?}"))
    }
}

impl From<ros2_client::NodeCreateError> for RosError {
    fn from(e: ros2_client::NodeCreateError) -> Self {
        RosError::Create(format!("{e:?}"))
    }
}

/// A topic or service name relative to `namespace` (`"state"` in `/knr` is `/knr/state`);
/// `rel` may have several segments (`"plant/reset_state"`) or be absolute.
pub fn topic_name(namespace: &str, rel: &str) -> Result<Name, RosError> {
    let full = if rel.starts_with('/') {
        rel.to_string()
    } else if namespace == "/" || namespace.is_empty() {
        format!("/{rel}")
    } else {
        format!("{}/{rel}", namespace.trim_end_matches('/'))
    };
    let (ns, base) = full.rsplit_once('/').expect("has a slash");
    let ns = if ns.is_empty() { "/" } else { ns };
    Ok(Name::new(ns, base)?)
}

/// What a node's start-up line says of its data ports: `"/odom (nav_msgs/msg/Odometry)"`.
pub(crate) fn port_line<T: crate::config::io::PortType>(
    names: &args::Names,
    port: &crate::config::io::Port<T>,
) -> String {
    format!(
        "{} ({})",
        names.resolve(&port.topic),
        port.r#type.kind().ros_name()
    )
}

/// The network interfaces of this process's network namespace other than loopback, from
/// `/proc/net/dev` (per namespace; `/sys/class/net` is not remounted by `unshare`): none inside
/// `launch_scripts/isolated.sh`. The DDS tests and benchmarks refuse to run where there are
/// any, since RustDDS announces itself on every interface.
pub fn non_loopback_interfaces() -> std::io::Result<Vec<String>> {
    Ok(std::fs::read_to_string("/proc/net/dev")?
        .lines()
        .skip(2)
        .filter_map(|l| l.split(':').next().map(|n| n.trim().to_string()))
        .filter(|n| n != "lo")
        .collect())
}

/// System time in nanoseconds since the Unix epoch (the clock of DDS source timestamps).
pub fn system_time_ns() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as i64)
        .unwrap_or(0)
}

/// How far discovery reaches, from ROS 2's environment: `ROS_AUTOMATIC_DISCOVERY_RANGE`
/// (Jazzy: `SUBNET` default, `LOCALHOST`, `OFF`, `SYSTEM_DEFAULT`) or the older
/// `ROS_LOCALHOST_ONLY=1` (Humble), which Jazzy's rcl honours over the range when both are set.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DiscoveryRange {
    /// The default: every interface.
    Subnet,
    /// Only this host: multicast and advertised locators on loopback only.
    Localhost,
}

/// The discovery range the environment asks for; `OFF` (no discovery at all) is refused:
/// RustDDS always runs SPDP, so knr cannot honour it.
pub fn discovery_range(
    range: Option<&str>,
    localhost_only: Option<&str>,
) -> Result<DiscoveryRange, RosError> {
    if localhost_only.map(str::trim) == Some("1") {
        return Ok(DiscoveryRange::Localhost);
    }
    match range.map(|r| r.trim().to_ascii_uppercase()).as_deref() {
        Some("LOCALHOST") => Ok(DiscoveryRange::Localhost),
        Some("SUBNET") | Some("SYSTEM_DEFAULT") => Ok(DiscoveryRange::Subnet),
        Some("OFF") => Err(RosError::Setup(
            "ROS_AUTOMATIC_DISCOVERY_RANGE=OFF: RustDDS always runs discovery, so knr cannot \
             switch it off; use LOCALHOST to keep a node on this host"
                .into(),
        )),
        Some("") | None => match localhost_only.map(str::trim) {
            Some("1") => Ok(DiscoveryRange::Localhost),
            Some("0") | Some("") | None => Ok(DiscoveryRange::Subnet),
            Some(other) => Err(RosError::Setup(format!(
                "ROS_LOCALHOST_ONLY={other}: expected 0 or 1"
            ))),
        },
        Some(other) => Err(RosError::Setup(format!(
            "ROS_AUTOMATIC_DISCOVERY_RANGE={other}: expected SUBNET, LOCALHOST, OFF or SYSTEM_DEFAULT"
        ))),
    }
}

/// A DDS context (one participant) on the default domain, or `ROS_DOMAIN_ID`, with the
/// discovery range of [`discovery_range`] (localhost: only loopback is used for multicast and
/// advertised to peers), secured as [`security::resolve`] decides for `enclave`
/// (`--ros-args --enclave`).
pub fn context(enclave: Option<&str>) -> Result<ros2_client::Context, RosError> {
    use ros2_client::dds::rustdds::DomainParticipantBuilder;
    let domain = std::env::var("ROS_DOMAIN_ID")
        .ok()
        .and_then(|v| v.trim().parse::<u16>().ok())
        .unwrap_or(0);
    let env = |k: &str| std::env::var(k).ok();
    let range = discovery_range(
        env("ROS_AUTOMATIC_DISCOVERY_RANGE").as_deref(),
        env("ROS_LOCALHOST_ONLY").as_deref(),
    )?;
    let mut b = DomainParticipantBuilder::new(domain);
    if range == DiscoveryRange::Localhost {
        b = b.with_only_networks([std::net::IpAddr::from([127, 0, 0, 1])]);
    }
    let secured = match security::resolve(env, enclave)? {
        security::Security::Off => None,
        security::Security::Fallback { reason } => {
            tracing::warn!("security: {reason}");
            None
        }
        security::Security::On { enclave, dir } => {
            use ros2_client::dds::rustdds::DomainParticipantSecurityConfigFiles as Files;
            // keys unencrypted, as sros2 makes them (RustDDS takes no password for them either)
            b = b.builtin_security(Files::with_ros_default_names(&dir, String::new()));
            Some((enclave, dir))
        }
    };
    let dp = b.build().map_err(|e| match &secured {
        Some((enclave, dir)) => RosError::Setup(format!(
            "security: enclave {enclave} ({}): DDS Security refused its files: {e}",
            dir.display()
        )),
        None => RosError::Create(format!("{e:?}")),
    })?;
    if let Some((enclave, _)) = &secured {
        tracing::debug!("security: enclave {enclave}");
    }
    ros2_client::Context::from_domain_participant(dp).map_err(RosError::from)
}

/// Start recording `channels` into `path`, with a `knr` metadata record that names the node and
/// the plant's states, inputs, outputs and units (for `knr plot` and `knr identify`) and holds
/// every parameter (JSON).
pub(crate) fn start_recording(
    path: &std::path::Path,
    cfg: &crate::config::Config,
    node: &str,
    channels: Vec<crate::record::ChannelSpec>,
    split: crate::record::writer::Split,
) -> Result<crate::record::Recorder, RosError> {
    let json = |v: &[String]| serde_json::to_string(v).unwrap_or_default();
    let (su, iu) = crate::plant::builtin_units(cfg.plant.model.name())
        .map(|(s, i)| {
            (
                s.iter().map(|u| u.to_string()).collect::<Vec<_>>(),
                i.iter().map(|u| u.to_string()).collect::<Vec<_>>(),
            )
        })
        .unwrap_or_default();
    let mut kv = std::collections::BTreeMap::new();
    kv.insert("node".to_string(), node.to_string());
    kv.insert(
        "plant_model".to_string(),
        cfg.plant.model.name().to_string(),
    );
    kv.insert("states".to_string(), json(&cfg.plant.states));
    kv.insert("inputs".to_string(), json(&cfg.plant.inputs));
    kv.insert("outputs".to_string(), json(&cfg.controller.outputs));
    kv.insert("state_units".to_string(), json(&su));
    kv.insert("input_units".to_string(), json(&iu));
    kv.insert(
        "parameters".to_string(),
        serde_json::to_string(&cfg.to_params()).unwrap_or_default(),
    );
    let mut opts = crate::record::RecorderOptions::new(path, channels);
    opts.split = split;
    opts.metadata.insert("knr".to_string(), kv);
    Ok(crate::record::Recorder::create(opts)?)
}

/// A node named `namespace`/`node_name` on `ctx` with `/rosout` logging, and the names of its
/// topics after `remaps`: how the controller and the plant node both begin.
pub(crate) fn new_node(
    ctx: &ros2_client::Context,
    namespace: &str,
    node_name: &str,
    remaps: &[args::Remap],
) -> Result<(ros2_client::Node, args::Names), RosError> {
    let names = args::RosArgs {
        remaps: remaps.to_vec(),
        ..Default::default()
    }
    .names(namespace, node_name);
    let node = ctx.new_node(
        ros2_client::NodeName::new(namespace, node_name)?,
        ros2_client::NodeOptions::new()
            .enable_rosout(true)
            .start_parameter_services(false),
    )?;
    rosout::register(node.logging_handle(), &node.fully_qualified_name());
    Ok((node, names))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_resolve_in_the_namespace() {
        let n = topic_name("/knr", "state").unwrap();
        assert_eq!(format!("{n}"), "/knr/state");
        let n = topic_name("/knr", "plant/reset_state").unwrap();
        assert_eq!(format!("{n}"), "/knr/plant/reset_state");
        let n = topic_name("/", "state").unwrap();
        assert_eq!(format!("{n}"), "/state");
    }

    #[test]
    fn discovery_range_follows_ros_environment() {
        use DiscoveryRange::*;
        assert_eq!(discovery_range(None, None).unwrap(), Subnet);
        assert_eq!(discovery_range(Some("LOCALHOST"), None).unwrap(), Localhost);
        assert_eq!(
            discovery_range(Some("localhost"), Some("0")).unwrap(),
            Localhost
        );
        // as Jazzy's rcl: ROS_LOCALHOST_ONLY=1 wins over the range
        assert_eq!(
            discovery_range(Some("SUBNET"), Some("1")).unwrap(),
            Localhost
        );
        assert_eq!(discovery_range(Some("OFF"), Some("1")).unwrap(), Localhost);
        assert_eq!(discovery_range(None, Some("1")).unwrap(), Localhost);
        assert_eq!(discovery_range(Some(""), Some("1")).unwrap(), Localhost);
        let e = discovery_range(Some("OFF"), None).unwrap_err().to_string();
        assert!(e.contains("cannot"), "{e}");
        assert!(discovery_range(Some("LAN"), None).is_err());
        assert!(discovery_range(None, Some("yes")).is_err());
    }
}
