//! What the two ROS node subcommands (`controller`, `plant`) share: their parameters and names
//! from `--config` and `--ros-args`, the async runtime they run on, and the shutdown signal.

use super::args::NodeArgs;
use anyhow::{bail, Result};
use knr::config::{Config, Layer};
use knr::ros::args::{Remap, RosArgs};

/// A node's settings and ROS names.
pub struct NodeSetup {
    /// The validated parameters (all layers applied).
    pub cfg: Config,
    /// Namespace (`__ns`, default `/knr`).
    pub namespace: String,
    /// Node name (`__node`, default the subcommand's).
    pub node_name: String,
    /// Topic remappings.
    pub remaps: Vec<Remap>,
    /// `--enclave` (security, when `ROS_SECURITY_ENABLE=true`).
    pub enclave: Option<String>,
}

impl NodeArgs {
    /// The layers in rcl's order (`--config`, `--params-file`s, `-p`s) for the node
    /// `default_node` (unless `__node` renames it) in `/knr` (unless `__ns`).
    pub fn setup(&self, default_node: &str) -> Result<NodeSetup> {
        self.setup_in(default_node, None)
    }

    /// [`Self::setup`] in `namespace` instead of `/knr` or `__ns` (one of several instances:
    /// its params-file keys are those of `namespace`/node).
    pub fn setup_in(&self, default_node: &str, namespace: Option<&str>) -> Result<NodeSetup> {
        let args = RosArgs::parse(&self.ros_args)?;
        let (namespace, node_name) = match (args.node_identity("/knr", default_node), namespace) {
            ((_, node), Some(ns)) => (ns.to_string(), node),
            (identity, None) => identity,
        };
        let mut layers: Vec<Layer> = self.config.iter().map(|p| Layer::File(p.clone())).collect();
        layers.extend(args.params_files.iter().cloned().map(Layer::File));
        if layers.is_empty() {
            bail!("no parameters: give --config FILE or --ros-args --params-file FILE");
        }
        layers.extend(args.params.iter().map(|(name, value)| Layer::Param {
            name: name.clone(),
            value: value.clone(),
        }));
        let fqn = format!("{}/{node_name}", namespace.trim_end_matches('/'));
        let cfg = Config::load_layers(&layers, Some(&fqn))?;
        Ok(NodeSetup {
            cfg,
            namespace,
            node_name,
            remaps: args.remaps,
            enclave: args.enclave,
        })
    }
}

/// The single-threaded runtime a node runs on.
pub fn runtime() -> Result<tokio::runtime::Runtime> {
    Ok(tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?)
}

/// Resolves on SIGINT or SIGTERM.
pub async fn shutdown_signal() {
    use tokio::signal::unix::{signal, SignalKind};
    let mut term = match signal(SignalKind::terminate()) {
        Ok(s) => s,
        Err(_) => return std::future::pending().await,
    };
    tokio::select! {
        _ = tokio::signal::ctrl_c() => {}
        _ = term.recv() => {}
    }
}
