//! `knr controller`: the controller daemon. Builds its options from the command line, runs the
//! node until `--duration`, `--track-duration` or a signal, then writes the summary and trace.

use super::args::{self, LiveArgs, NodeArgs, RecordArgs};
use super::node::{runtime, shutdown_signal, NodeSetup};
use super::write_file;
use anyhow::{bail, Context, Result};
use clap::Args;
use knr::koopman::KoopmanModel;
use knr::record::writer::Split;
use knr::ros::controller::{ControllerNode, ControllerOptions, ControllerRun, TraceRow};
use std::path::{Path, PathBuf};

#[derive(Args)]
pub struct ControllerArgs {
    #[command(flatten)]
    pub node: NodeArgs,
    /// Start in track with this saved model (YAML, knr-koopman-v1).
    #[arg(long)]
    model: Option<PathBuf>,
    /// Stop after this many seconds.
    #[arg(long)]
    duration: Option<f64>,
    /// Stop after tracking for this many seconds (from the start of the track phase, in
    /// the controller's time; --duration still caps the run).
    #[arg(long)]
    track_duration: Option<f64>,
    /// Write summary.json here at exit.
    #[arg(long)]
    summary: Option<PathBuf>,
    /// Write the per-tick trace (JSON) here at exit.
    #[arg(long)]
    trace: Option<PathBuf>,
    #[command(flatten)]
    record: RecordArgs,
    #[command(flatten)]
    live: LiveArgs,
    /// Print a progress line every second.
    #[arg(long)]
    progress: bool,
    /// Configure and activate at start (ROS 2 managed-node lifecycle); `--autostart false` waits unconfigured
    /// for `ros2 lifecycle set`.
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    autostart: bool,
}

/// The file `--trace` writes (and `knr demo` draws without a recording): the names of the
/// outputs and inputs, when tracking began, and one row per tick.
#[derive(serde::Serialize, serde::Deserialize)]
pub struct TraceFile {
    /// Output names, in the order of each row's `y` and `r`.
    pub outputs: Vec<String>,
    /// Input names, in the order of each row's `u`.
    pub inputs: Vec<String>,
    /// Seconds since start when the track phase began.
    pub track_began: Option<f64>,
    /// The ticks.
    pub rows: Vec<TraceRow>,
}

pub fn run(a: ControllerArgs) -> Result<()> {
    let record_split = a.record.split()?;
    let setup = a.node.setup("controller")?;
    let opts = options(&a, &setup, record_split)?;
    knr::rt::return_large_allocations();
    let rt = runtime()?;
    let ctx = knr::ros::context(setup.enclave.as_deref())?;
    let node = ControllerNode::new(&ctx, &setup.cfg, opts)?;
    let run = rt.block_on(node.run(shutdown_signal()));
    write_outputs(&a, &setup, run)
}

fn options(
    a: &ControllerArgs,
    setup: &NodeSetup,
    record_split: Split,
) -> Result<ControllerOptions> {
    let model = a.model.as_deref().map(load_model).transpose()?;
    let duration = args::duration(a.duration)?;
    let track_duration = match a.track_duration {
        Some(s) if !(s.is_finite() && s > 0.0) => {
            bail!("--track-duration must be positive, got {s}")
        }
        d => d,
    };
    Ok(ControllerOptions {
        namespace: setup.namespace.clone(),
        node_name: setup.node_name.clone(),
        model,
        duration,
        track_duration,
        progress: a.progress,
        trace: a.trace.is_some(),
        remaps: setup.remaps.clone(),
        autostart: a.autostart,
        record: a.record.record.clone(),
        record_split,
        foxglove: a.live.foxglove,
    })
}

fn load_model(path: &Path) -> Result<KoopmanModel> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    KoopmanModel::from_yaml(&text).with_context(|| format!("{}", path.display()))
}

/// `--summary`, `--trace`, and the summary on stdout with `--progress` and no `--summary`.
fn write_outputs(a: &ControllerArgs, setup: &NodeSetup, run: ControllerRun) -> Result<()> {
    let text = serde_json::to_string_pretty(&run.summary)? + "\n";
    if let Some(p) = &a.summary {
        write_file(p, &text)?;
    }
    if let Some(p) = &a.trace {
        let tf = TraceFile {
            outputs: setup.cfg.controller.outputs.clone(),
            inputs: setup.cfg.plant.inputs.clone(),
            track_began: run.track_began,
            rows: run.trace,
        };
        write_file(p, &serde_json::to_string(&tf)?)?;
    }
    if a.progress && a.summary.is_none() {
        print!("{text}");
    }
    Ok(())
}
