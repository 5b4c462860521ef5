//! Argument groups that several subcommands share, flattened into each with
//! `#[command(flatten)]`, so that a flag is spelled, documented and checked in one place.
//!
//! * [`NodeArgs`]: `--config` and the trailing `--ros-args` of the two ROS nodes.
//! * [`RecordArgs`]: `--record` and its split limits (controller, plant).
//! * [`LiveArgs`]: `--foxglove` (controller, plant, demo).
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
