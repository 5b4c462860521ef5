//! The `knr` command line: one module per subcommand, the argument groups several of them share
//! ([`args`]), logging setup ([`logging`]) and the demo's child processes ([`children`]).
//!
//! Why bin-only modules (declared from `src/main.rs`, not part of the `knr` library): the CLI is
//! the one user of `clap`, `anyhow`, `indicatif` and `tracing-subscriber`, and it needs every
//! optional part of the library at once (the ROS nodes, the recorder, the figures). Inside the
//! library it would have to be gated on all of those features and would put a command-line
//! parser into the API of every crate that links `knr`; as binary modules it is compiled only
//! into the `knr` executable, and the library stays a library. The integration tests drive the
//! executable, so nothing outside needs these types.
//!
//! Errors: a subcommand returns `anyhow::Result`; [`run`] turns it into a [`Failure`], which
//! `main` reports and maps to the exit code (1 for a failed run, 2 for a usage error that clap
//! could not catch, like clap's own).

mod args;
mod bench_echo;
mod bench_timer;
mod children;
mod controller;
mod demo;
mod identify;
mod logging;
mod node;
mod paper;
mod plant;
mod plot;
mod results;
mod sim;

use anyhow::Context;
use clap::{Parser, Subcommand};
use std::path::Path;
use std::process::ExitCode;

/// The parsed command line.
#[derive(Parser)]
#[command(
    name = "knr",
    version,
    about = "Data-driven Newton-Raphson tracking on a learned Koopman model"
)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// The subcommands; each variant's arguments and `run` live in the module of the same name.
#[derive(Subcommand)]
enum Command {
    /// Offline closed loop with the paper's protocol for one config.
    Sim(sim::SimArgs),
    /// The paper's three examples, NR and KNR, beside its Tables I-III.
    Paper(paper::PaperArgs),
    /// The controller daemon: learns the plant online and tracks over ROS 2 / DDS.
    Controller(controller::ControllerArgs),
    /// The companion plant simulator node.
    Plant(plant::PlantArgs),
    /// Benchmark baseline: the steady ticker alone (no DDS, no controller) at RATE Hz for
    /// DURATION s; prints missed ticks and period jitter as JSON.
    #[command(name = "bench-timer")]
    BenchTimer(bench_timer::BenchTimerArgs),
    /// Benchmark baseline: ros2-client alone answering each state with a command, on the
    /// controller's topics and QoS, with no controller; prints the count as JSON.
    #[command(name = "bench-echo")]
    BenchEcho(bench_echo::BenchEchoArgs),
    /// The main job: plant and controller as two processes over DDS; prints progress, writes
    /// DIR/summary.json and DIR/tracking.png.
    Demo(demo::DemoArgs),
    /// Fit the Koopman model from the state and command channels of a recording (a knr
    /// `--record` file or any rosbag2 MCAP with those topics); write a model that `knr
    /// controller --model` starts tracking with.
    Identify(identify::IdentifyArgs),
    /// Figure of a recording: outputs vs reference and commands, phases shaded, accepted models
    /// marked (states and commands for a plant-side recording).
    Plot(plot::PlotArgs),
}

impl Command {
    /// The `--ros-args` words of a node subcommand.
    fn ros_args(&self) -> Option<&[String]> {
        match self {
            Command::Controller(a) => Some(&a.node.ros_args),
            Command::Plant(a) => Some(&a.node.ros_args),
            Command::Demo(a) => Some(&a.node.ros_args),
            _ => None,
        }
    }

    /// The node a subcommand runs (its default name), if it runs one.
    fn default_node(&self) -> Option<&'static str> {
        match self {
            Command::Controller(_) => Some("controller"),
            Command::Plant(_) => Some("plant"),
            _ => None,
        }
    }

    fn run(self) -> anyhow::Result<()> {
        match self {
            Command::Sim(a) => sim::run(a),
            Command::Paper(a) => paper::run(a),
            Command::Controller(a) => controller::run(a),
            Command::Plant(a) => plant::run(a),
            Command::BenchTimer(a) => bench_timer::run(a),
            Command::BenchEcho(a) => bench_echo::run(a),
            Command::Demo(a) => demo::run(a),
            Command::Identify(a) => identify::run(a),
            Command::Plot(a) => plot::run(a),
        }
    }
}

/// Why `knr` did not succeed.
pub enum Failure {
    /// `--ros-args` could not be parsed (before anything ran).
    Usage(knr::ros::args::ArgError),
    /// The subcommand failed.
    Run(anyhow::Error),
}

impl Failure {
    /// Print the error to stderr and give the exit code: 2 for usage, 1 for a failed run.
    pub fn report(self) -> ExitCode {
        match self {
            Failure::Usage(e) => {
                eprintln!("knr: error: {e}");
                ExitCode::from(2)
            }
            Failure::Run(e) => {
                eprintln!("knr: error: {e:#}");
                ExitCode::from(1)
            }
        }
    }
}

/// Parse the process's arguments (clap prints usage errors and exits with 2 itself).
pub fn parse() -> Cli {
    Cli::parse()
}

/// Set up logging (its levels come from `--ros-args --log-level`), then run the subcommand.
pub fn run(cli: Cli) -> Result<(), Failure> {
    let ros_args = cli
        .command
        .ros_args()
        .map(knr::ros::args::RosArgs::parse)
        .transpose()
        .map_err(Failure::Usage)?;
    let node_logger = cli.command.default_node().map(|default| {
        let (ns, node) = ros_args
            .as_ref()
            .map(|a| a.node_identity("/knr", default))
            .unwrap_or_else(|| ("/knr".into(), default.into()));
        let ns = ns.trim_matches('/').replace('/', ".");
        if ns.is_empty() {
            node
        } else {
            format!("{ns}.{node}")
        }
    });
    logging::init(ros_args.as_ref(), node_logger.as_deref());
    cli.command.run().map_err(Failure::Run)
}

/// Write `text` to `path`, creating its parent directories.
fn write_file(path: &Path, text: &str) -> anyhow::Result<()> {
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("creating {}", parent.display()))?;
    }
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}
