//! Argument groups that several subcommands share, flattened into each with
//! `#[command(flatten)]`, so that a flag is spelled, documented and checked in one place.
//!
//! * [`NodeArgs`]: `--config` and the trailing `--ros-args` of the two ROS nodes.
//! * [`RecordArgs`]: `--record` and its split limits (controller, plant).
//! * [`LiveArgs`]: `--foxglove` (controller, plant, demo).
//! * [`InstanceArgs`]: `--instances` and `--namespaces` (controller, plant).
//! * [`OutputArgs`]: `--json` and `--plot` of the offline runs (sim, paper).
//!
//! Checks that clap cannot express (positive numbers) are methods here, so each subcommand
//! gives the same message for the same mistake.

use anyhow::{bail, Result};
use clap::Args;
use knr::record::writer::Split;
use std::path::PathBuf;
use std::time::Duration;

/// `--help` position of `--ros-args`: after every other option of the subcommand (and before
/// clap's own `--help`). It takes all the words after it, so it goes last on the command line
/// too.
const ROS_ARGS_LAST: usize = 900;

/// Where a ROS node's parameters and names come from.
#[derive(Args)]
pub struct NodeArgs {
    /// ROS 2 params file (the first layer; `--ros-args --params-file` and `-p` follow).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// ROS 2 arguments, as rcl parses them: `-r [node:]from:=to` (`__ns`, `__node`, topics),
    /// `-p name:=value`, `--params-file FILE`, `--log-level [name:=]LEVEL`.
    #[arg(
        long = "ros-args",
        num_args = 0..,
        allow_hyphen_values = true,
        display_order = ROS_ARGS_LAST
    )]
    pub ros_args: Vec<String>,
}

/// Many independent nodes of one kind in one process, on one DDS participant.
#[derive(Args)]
pub struct InstanceArgs {
    /// Run N independent loops in this process on one DDS participant, in the namespaces
    /// NS_0 ... NS_{N-1} (NS: the node's namespace, `/knr` unless `__ns:=` renames it).
    #[arg(long, value_name = "N", conflicts_with = "namespaces")]
    pub instances: Option<usize>,
    /// Run one loop per namespace of this comma-separated list (`/arm,/base`), in this
    /// process on one DDS participant.
    #[arg(long, value_name = "NS,...", value_delimiter = ',')]
    pub namespaces: Vec<String>,
}

impl InstanceArgs {
    /// The namespaces of the instances, or `None` for a single node in `base` (the node's
    /// namespace: `/knr` or `__ns`).
    pub fn namespaces(&self, base: &str) -> Result<Option<Vec<String>>> {
        let list: Vec<String> = match self.instances {
            None if self.namespaces.is_empty() => return Ok(None),
            Some(0) => bail!("--instances must be at least 1"),
            Some(n) => {
                let base = base.trim_end_matches('/');
                (0..n).map(|i| format!("{base}_{i}")).collect()
            }
            None if base != "/knr" => {
                bail!("--namespaces names every namespace: drop __ns:={base}, which it would override")
            }
            None => self
                .namespaces
                .iter()
                .map(|s| s.trim().to_string())
                .collect(),
        };
        let mut seen = std::collections::BTreeSet::new();
        for ns in &list {
            if !ns.starts_with('/') || ns.len() < 2 {
                bail!("--namespaces: {ns:?} is not an absolute namespace (/name)");
            }
            if !seen.insert(ns) {
                bail!("--namespaces: {ns} is listed twice");
            }
        }
        Ok(Some(list))
    }

    /// Refuse the options that belong to one node (`(flag, given)`) when several run.
    pub fn refuse_with_many(&self, single_only: &[(&str, bool)]) -> Result<()> {
        if self.instances.is_none() && self.namespaces.is_empty() {
            return Ok(());
        }
        if let Some((flag, _)) = single_only.iter().find(|(_, given)| *given) {
            bail!(
                "{flag} takes one node: run it without --instances/--namespaces, or one \
                 process per namespace"
            );
        }
        Ok(())
    }
}

/// An MCAP recording of a node's run. The `--record` help below is the controller's; the plant
/// replaces it with `mut_arg`.
#[derive(Args)]
pub struct RecordArgs {
    /// Record state, reference, command, status, model and /diagnostics into this MCAP
    /// file (rosbag2 profile; `ros2 bag info/play`, Foxglove, `knr plot`, `knr identify`).
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// Split the recording into FILE_0.mcap, FILE_1.mcap, ... at this size (MB), like
    /// `ros2 bag record --max-bag-size`; each file is complete.
    #[arg(long, requires = "record")]
    pub record_split_mb: Option<f64>,
    /// Split the recording every this many seconds of log time (`--max-bag-duration`).
    #[arg(long, requires = "record")]
    pub record_split_s: Option<f64>,
}

impl RecordArgs {
    /// The split limits, each checked to be positive.
    pub fn split(&self) -> Result<Split> {
        let (mb, s) = (self.record_split_mb, self.record_split_s);
        for (name, v) in [("--record-split-mb", mb), ("--record-split-s", s)] {
            if let Some(v) = v {
                if !(v.is_finite() && v > 0.0) {
                    bail!("{name} must be positive, got {v}");
                }
            }
        }
        Ok(Split {
            max_bytes: mb.map(|m| (m * 1e6) as u64),
            max_duration_s: s,
        })
    }
}

/// The live view of a node's run.
#[derive(Args)]
pub struct LiveArgs {
    /// Serve the node's topics live to Foxglove (its WebSocket protocol; "Open connection" ->
    /// ws://IP:PORT): `--foxglove` at 127.0.0.1:8765, `--foxglove=IP:PORT` elsewhere (port 0
    /// picks a free one); the start-up line names the address.
    #[arg(
        long,
        value_name = "IP:PORT",
        num_args = 0..=1,
        require_equals = true,
        default_missing_value = knr::ros::live::DEFAULT_ADDR
    )]
    pub foxglove: Option<std::net::SocketAddr>,
}

/// Files an offline run writes besides the table it prints.
#[derive(Args)]
pub struct OutputArgs {
    /// Write results as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Write PNG figures into this directory.
    #[arg(long)]
    pub plot: Option<PathBuf>,
}

/// A node's `--duration`, checked to be positive.
pub fn duration(d: Option<f64>) -> Result<Option<Duration>> {
    match d {
        None => Ok(None),
        Some(s) if s.is_finite() && s > 0.0 => Ok(Some(Duration::from_secs_f64(s))),
        Some(s) => bail!("--duration must be positive, got {s}"),
    }
}
