//! `knr plant`: the companion plant simulator node, on wall time or (with `--clock`) on the
//! simulated time it publishes itself.

use super::args::{self, InstanceArgs, LiveArgs, NodeArgs, RecordArgs};
use super::node::{runtime, shutdown_signal};
use anyhow::{bail, Context, Result};
use clap::Args;
use knr::ros::changes::{PlantChange, Schedule};
use knr::ros::plant::{PlantNode, PlantOptions};

/// The plant's `--record` records less than the controller's, and says so.
const RECORD_HELP: &str = "Record state (published) and command (received) into this MCAP file";

#[derive(Args)]
#[command(mut_arg("record", |a| a.help(RECORD_HELP)))]
pub struct PlantArgs {
    #[command(flatten)]
    pub node: NodeArgs,
    #[command(flatten)]
    instances: InstanceArgs,
    /// Stop after this many seconds (simulated seconds with --clock).
    #[arg(long)]
    duration: Option<f64>,
    /// Publish /clock and run on simulated time (one exact period per tick).
    #[arg(long)]
    clock: bool,
    /// Simulated seconds per wall second with --clock.
    #[arg(long, default_value_t = 1.0)]
    speed: f64,
    /// With --clock: wait for the command after each state (reproducible runs).
    #[arg(long)]
    lockstep: bool,
    /// Change a plant parameter at AT_S seconds of the plant's time (simulated seconds with
    /// --clock), as `ros2 param set` would: `40:plant.input_gain=[0.4]`,
    /// `30:plant.params.mu=3`. Repeatable; every change is checked at start.
    #[arg(
        long = "change",
        value_name = "AT_S:KEY=VALUE",
        allow_hyphen_values = true
    )]
    pub changes: Vec<String>,
    #[command(flatten)]
    record: RecordArgs,
    #[command(flatten)]
    live: LiveArgs,
}

pub fn run(a: PlantArgs) -> Result<()> {
    let record_split = a.record.split()?;
    if a.lockstep && !a.clock {
        bail!("--lockstep needs --clock");
    }
    if !(a.speed.is_finite() && a.speed > 0.0) {
        bail!("--speed must be positive, got {}", a.speed);
    }
    knr::rt::return_large_allocations();
    let setup = a.node.setup("plant")?;
    let namespaces = a.instances.namespaces(&setup.namespace)?;
    a.instances.refuse_with_many(&[
        // one /clock per ROS graph
        ("--clock", a.clock),
        ("--record", a.record.record.is_some()),
        ("--foxglove", a.live.foxglove.is_some()),
    ])?;
    let setups = match &namespaces {
        None => vec![setup],
        Some(list) => list
            .iter()
            .map(|ns| a.node.setup_in("plant", Some(ns)))
            .collect::<Result<_>>()?,
    };
    let rt = runtime()?;
    let ctx = knr::ros::context(setups[0].enclave.as_deref())?;
    // several plants tick together on one thread (the first one's real-time settings)
    let tickers = namespaces.is_some().then(|| {
        knr::rt::TickerGroup::for_loops(&knr::ros::realtime::settings(&setups[0].cfg), setups.len())
    });
    let mut nodes = Vec::with_capacity(setups.len());
    for setup in setups {
        let changes = changes(&setup.cfg, &a.changes)?;
        let namespace = setup.namespace.clone();
        let opts = PlantOptions {
            namespace: setup.namespace,
            node_name: setup.node_name,
            duration: args::duration(a.duration)?,
            remaps: setup.remaps,
            clock: a.clock,
            speed: a.speed,
            lockstep: a.lockstep,
            record: a.record.record.clone(),
            record_split,
            foxglove: a.live.foxglove,
            changes,
            tickers: tickers.clone(),
        };
        let node = PlantNode::new(&ctx, &setup.cfg, opts)
            .with_context(|| format!("plant in {namespace}"))?;
        nodes.push(node);
    }
    // one plant, or each of the instances' loops on this one runtime thread
    let stop = futures::FutureExt::shared(Box::pin(shutdown_signal()));
    rt.block_on(async {
        let mut all = std::pin::pin!(futures::future::join_all(
            nodes.into_iter().map(|n| n.run(stop.clone())),
        ));
        // as the controllers': every plant's ticker is added in the first poll (each loop
        // sets up before its first await), held until the last one is, so none starts
        // while the runtime thread still sets up the others
        if let Some(g) = &tickers {
            g.hold();
        }
        let first = futures::poll!(all.as_mut());
        if let Some(g) = tickers {
            g.release();
        }
        if first.is_pending() {
            all.await;
        }
    });
    Ok(())
}

/// The `--change` arguments, parsed and checked against the plant's parameters.
pub fn changes(cfg: &knr::config::Config, args: &[String]) -> Result<Vec<PlantChange>> {
    let changes = args
        .iter()
        .map(|a| PlantChange::parse(a))
        .collect::<Result<Vec<_>, String>>()
        .map_err(anyhow::Error::msg)?;
    Schedule::new(cfg, changes.clone()).map_err(anyhow::Error::msg)?;
    Ok(changes)
}
