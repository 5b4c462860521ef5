//! `knr controller`: the controller daemon. Builds its options from the command line, runs the
//! node until `--duration`, `--track-duration` or a signal, then writes the summary and trace.

use super::args::{self, InstanceArgs, LiveArgs, NodeArgs, RecordArgs};
use super::node::{runtime, shutdown_signal, NodeSetup};
use super::write_file;
use anyhow::{bail, Context, Result};
use clap::Args;
use knr::koopman::KoopmanModel;
use knr::record::writer::Split;
use knr::ros::controller::{ControllerNode, ControllerOptions, ControllerRun, FitPool, TraceRow};
use knr::ros::summary::FleetSummary;
use std::path::{Path, PathBuf};

#[derive(Args)]
pub struct ControllerArgs {
    #[command(flatten)]
    pub node: NodeArgs,
    #[command(flatten)]
    instances: InstanceArgs,
    /// Threads the instances' re-identifications share (default: one per CPU, at most one
    /// per instance); a fit waits for a free thread, a tick never waits for a fit.
    #[arg(long, value_name = "K")]
    fit_workers: Option<usize>,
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
    let setup = a.node.setup("controller")?;
    if let Some(namespaces) = a.instances.namespaces(&setup.namespace)? {
        return run_many(&a, &namespaces);
    }
    if a.fit_workers.is_some() {
        bail!("--fit-workers is for --instances/--namespaces (one controller has one fit thread)");
    }
    let record_split = a.record.split()?;
    let opts = options(&a, &setup, record_split)?;
    knr::rt::return_large_allocations();
    let rt = runtime()?;
    let ctx = knr::ros::context(setup.enclave.as_deref())?;
    let node = ControllerNode::new(&ctx, &setup.cfg, opts)?;
    let run = rt.block_on(node.run(shutdown_signal()));
    write_outputs(&a, &setup, run)
}

/// `--instances`/`--namespaces`: one controller per namespace on one runtime thread, one DDS
/// participant, one fit pool and one ticker thread; each keeps its own ticker on that thread,
/// so each has its own rate, phase lock and statistics.
fn run_many(a: &ControllerArgs, namespaces: &[String]) -> Result<()> {
    a.instances.refuse_with_many(&[
        ("--trace", a.trace.is_some()),
        ("--record", a.record.record.is_some()),
        ("--foxglove", a.live.foxglove.is_some()),
    ])?;
    let workers = match a.fit_workers {
        Some(0) => bail!("--fit-workers must be at least 1"),
        Some(k) => k,
        None => FitPool::default_workers(namespaces.len()),
    };
    let setups = namespaces
        .iter()
        .map(|ns| a.node.setup_in("controller", Some(ns)))
        .collect::<Result<Vec<_>>>()?;
    knr::rt::return_large_allocations();
    let rt = runtime()?;
    let ctx = knr::ros::context(setups[0].enclave.as_deref())?;
    let pool = FitPool::new(workers);
    // one ticker thread for all (the first instance's real-time settings): they tick together
    let rt_settings = knr::ros::realtime::settings(&setups[0].cfg);
    let tickers = knr::rt::TickerGroup::for_loops(&rt_settings, setups.len());
    let mut nodes = Vec::with_capacity(setups.len());
    // on wall time --duration ends every loop at one instant (from when all are set up): a
    // loop that stopped on its own while the others ran would tear its node down under
    // their ticks; on simulated time each loop ends on its own /clock
    let sim_time = setups.iter().any(|s| s.cfg.use_sim_time);
    let common_end = args::duration(a.duration)?.filter(|_| !sim_time);
    for s in &setups {
        let mut opts = options(a, s, Split::default())?;
        if common_end.is_some() {
            opts.duration = None;
        }
        opts.fits = Some(pool.clone());
        opts.tickers = Some(tickers.clone());
        let node = ControllerNode::new(&ctx, &s.cfg, opts)
            .with_context(|| format!("controller in {}", s.namespace))?;
        nodes.push(node);
    }
    drop(pool);
    tracing::info!(
        instances = nodes.len(),
        fit_workers = workers,
        "controllers in one process on one DDS participant"
    );
    let stop = futures::FutureExt::shared(Box::pin(fleet_stop(
        common_end.map(|d| std::time::Instant::now() + d),
    )));
    let runs = rt.block_on(async {
        // every loop set up before any ticks: the tickers wait for the last one
        tickers.hold();
        let running: Vec<_> = nodes.into_iter().map(|n| n.start()).collect();
        tickers.release();
        drop(tickers);
        futures::future::join_all(running.into_iter().map(|r| r.serve(stop.clone()))).await
    });
    let fleet = FleetSummary::new(
        namespaces
            .iter()
            .cloned()
            .zip(runs.into_iter().map(|r| r.summary))
            .collect(),
    );
    let text = serde_json::to_string_pretty(&fleet)? + "\n";
    if let Some(p) = &a.summary {
        write_file(p, &text)?;
    }
    let t = &fleet.fleet;
    tracing::info!(
        instances = t.instances,
        tracking = t.tracking,
        missed_ticks = t.missed_ticks,
        jitter_p99_max_us = t.period_jitter_p99_max_us,
        mse_settled_median = ?t.tracking_mse_settled_median,
        "fleet done"
    );
    if a.progress && a.summary.is_none() {
        print!("{text}");
    }
    Ok(())
}

/// A signal, or `end` if given.
async fn fleet_stop(end: Option<std::time::Instant>) {
    match end {
        Some(end) => {
            tokio::select! {
                _ = shutdown_signal() => {}
                _ = tokio::time::sleep_until(end.into()) => {}
            }
        }
        None => shutdown_signal().await,
    }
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
        fits: None,
        tickers: None,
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
