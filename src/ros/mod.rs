//! The only part of knr that knows ROS 2: wire messages, QoS, names, and the controller and
//! plant nodes over `ros2-client` (pure Rust, RustDDS). The numeric core knows nothing of it.
//!
//! Naming follows ROS 2: topics are relative to the node's namespace (default `/knr`), their
//! DDS names get the `rt/` prefix from ros2-client, and type names are
//! `pkg::msg::dds_::Type_`, so rclpy nodes and `ros2 topic` tools see ours.

pub mod args;
pub mod controller;
pub mod convert;
pub mod lifecycle;
pub mod msgs;
pub mod params;
pub mod plant;
pub mod qos;
pub mod rosout;
pub mod ticker;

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
}

impl From<ros2_client::CreateError> for RosError {
    fn from(e: ros2_client::CreateError) -> Self {
        RosError::Create(format!("{e:?}"))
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

/// System time in nanoseconds since the Unix epoch (the clock of DDS source timestamps).
pub fn system_time_ns() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as i64)
        .unwrap_or(0)
}

/// A DDS context (one participant) on the default domain, or `ROS_DOMAIN_ID`.
pub fn context() -> Result<ros2_client::Context, RosError> {
    let domain = std::env::var("ROS_DOMAIN_ID")
        .ok()
        .and_then(|v| v.trim().parse::<u16>().ok())
        .unwrap_or(0);
    ros2_client::Context::with_options(ros2_client::ContextOptions::new().domain_id(domain))
        .map_err(RosError::from)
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
}
