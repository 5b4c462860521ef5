//! `knr`: command-line entry point. Thin glue over the library: parse arguments, load configs,
//! call [`knr::report`] / [`knr::sim`], print, write files. `anyhow` lives only here.

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};
use knr::config::Config;
use knr::plot::{self, Labeled};
use knr::report::{self, Batch, ResultRow, Results};
use knr::sim::Method;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};

#[derive(Parser)]
#[command(
    name = "knr",
    version,
    about = "Data-driven Newton-Raphson tracking on a learned Koopman model"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Clone, Copy, ValueEnum, PartialEq, Eq)]
enum MethodArg {
    Nr,
    Knr,
    Both,
}

#[derive(Subcommand)]
enum Command {
    /// Offline closed loop with the paper's protocol for one config.
    Sim {
        /// ROS 2 params file (see config/).
        config: PathBuf,
        /// Which controller(s).
        #[arg(long, value_enum, default_value = "both")]
        method: MethodArg,
        /// Number of seeded runs (default: sim.runs of the config).
        #[arg(long)]
        runs: Option<usize>,
        /// Base seed (default: sim.seed of the config).
        #[arg(long)]
        seed: Option<u64>,
        /// Write results as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Write PNG figures into this directory.
        #[arg(long)]
        plot: Option<PathBuf>,
    },
    /// The paper's three examples, NR and KNR, beside its Tables I-III.
    Paper {
        /// Number of seeded runs per example and method.
        #[arg(long, default_value_t = 10)]
        runs: usize,
        /// Base seed.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Write results as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Write PNG figures into this directory.
        #[arg(long)]
        plot: Option<PathBuf>,
    },
    /// The controller daemon: learns the plant online and tracks over ROS 2 / DDS.
    Controller {
        /// ROS 2 params file (the first layer; `--ros-args --params-file` and `-p` follow).
        #[arg(long)]
        config: Option<PathBuf>,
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
        /// Write summary.json (DESIGN.md section 7) here at exit.
        #[arg(long)]
        summary: Option<PathBuf>,
        /// Write the per-tick trace (JSON) here at exit.
        #[arg(long)]
        trace: Option<PathBuf>,
        /// Record state, reference, command, status, model and /diagnostics into this MCAP
        /// file (rosbag2 profile; `ros2 bag info/play`, Foxglove, `knr plot`, `knr identify`).
        #[arg(long)]
        record: Option<PathBuf>,
        /// Split the recording into FILE_0.mcap, FILE_1.mcap, ... at this size (MB), like
        /// `ros2 bag record --max-bag-size`; each file is complete.
        #[arg(long, requires = "record")]
        record_split_mb: Option<f64>,
        /// Split the recording every this many seconds of log time (`--max-bag-duration`).
        #[arg(long, requires = "record")]
        record_split_s: Option<f64>,
        /// Print a progress line every second.
        #[arg(long)]
        progress: bool,
        /// Configure and activate at start (REP-2006); `--autostart false` waits unconfigured
        /// for `ros2 lifecycle set`.
        #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
        autostart: bool,
        /// ROS 2 arguments, as rcl parses them: `-r [node:]from:=to` (`__ns`, `__node`, topics),
        /// `-p name:=value`, `--params-file FILE`, `--log-level [name:=]LEVEL`.
        #[arg(long = "ros-args", num_args = 0.., allow_hyphen_values = true)]
        ros_args: Vec<String>,
    },
    /// The companion plant simulator node.
    Plant {
        /// ROS 2 params file (the first layer; `--ros-args --params-file` and `-p` follow).
        #[arg(long)]
        config: Option<PathBuf>,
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
        /// Record state (published) and command (received) into this MCAP file.
        #[arg(long)]
        record: Option<PathBuf>,
        /// Split the recording into FILE_0.mcap, FILE_1.mcap, ... at this size (MB), like
        /// `ros2 bag record --max-bag-size`; each file is complete.
        #[arg(long, requires = "record")]
        record_split_mb: Option<f64>,
        /// Split the recording every this many seconds of log time (`--max-bag-duration`).
        #[arg(long, requires = "record")]
        record_split_s: Option<f64>,
        /// ROS 2 arguments, as rcl parses them: `-r [node:]from:=to` (`__ns`, `__node`, topics),
        /// `-p name:=value`, `--params-file FILE`, `--log-level [name:=]LEVEL`.
        #[arg(long = "ros-args", num_args = 0.., allow_hyphen_values = true)]
        ros_args: Vec<String>,
    },
    /// Benchmark baseline: the steady ticker alone (no DDS, no controller) at RATE Hz for
    /// DURATION s; prints missed ticks and period jitter as JSON.
    #[command(name = "bench-timer")]
    BenchTimer {
        /// Rate (Hz).
        #[arg(long, default_value_t = 1000.0)]
        rate: f64,
        /// Seconds.
        #[arg(long, default_value_t = 30.0)]
        duration: f64,
        /// SCHED_FIFO priority (0: normal scheduling).
        #[arg(long, default_value_t = 0)]
        rt_priority: i32,
    },
    /// The main job: plant and controller as two processes over DDS; prints progress, writes
    /// DIR/summary.json and DIR/tracking.png.
    Demo {
        /// van_der_pol, overhead_crane or diff_drive.
        #[arg(default_value = "van_der_pol")]
        example: String,
        /// Seconds the controller runs.
        #[arg(long, default_value_t = 60.0)]
        duration: f64,
        /// Output directory.
        #[arg(long, default_value = "out/demo")]
        out: PathBuf,
        /// Do not record DIR/run.mcap (the figure then comes from a per-tick trace).
        #[arg(long)]
        no_record: bool,
    },
    /// Fit the Koopman model from the state and command channels of a recording (a knr
    /// `--record` file or any rosbag2 MCAP with those topics); write a model that `knr
    /// controller --model` starts tracking with.
    Identify {
        /// The recording (.mcap; the files of a split recording, in any order).
        #[arg(required = true, num_args = 1..)]
        bag: Vec<PathBuf>,
        /// ROS 2 params file: basis, step, ridge, window (the run's config).
        #[arg(long)]
        config: PathBuf,
        /// Write the model (YAML) here.
        #[arg(short = 'o', long = "output")]
        output: PathBuf,
        /// Data: `last` = what the controller's last accepted model was fit on (default when
        /// the bag has knr's status and model channels), `all` = every usable sample.
        #[arg(long, value_enum)]
        data: Option<DataArg>,
        /// State topic (default: the one Float64MultiArray channel named .../state).
        #[arg(long)]
        state_topic: Option<String>,
        /// Command topic (default: .../command).
        #[arg(long)]
        command_topic: Option<String>,
        /// Write the report (JSON) here too.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Figure of a recording: outputs vs reference and commands, phases shaded, accepted models
    /// marked (states and commands for a plant-side recording).
    Plot {
        /// The recording (.mcap; the files of a split recording, in any order).
        #[arg(required = true, num_args = 1..)]
        bag: Vec<PathBuf>,
        /// The PNG to write.
        #[arg(short = 'o', long = "output")]
        output: PathBuf,
        /// Figure title (default: the file name).
        #[arg(long)]
        title: Option<String>,
    },
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum DataArg {
    Last,
    All,
}

/// The shipped example configs, bundled so `knr paper` runs from any directory.
const PAPER_EXAMPLES: &[(&str, &str)] = &[
    ("van_der_pol", include_str!("../config/van_der_pol.yaml")),
    (
        "overhead_crane@paper_basis",
        include_str!("../config/overhead_crane_paper_basis.yaml"),
    ),
    (
        "overhead_crane",
        include_str!("../config/overhead_crane.yaml"),
    ),
    ("diff_drive", include_str!("../config/diff_drive.yaml")),
];

fn main() {
    let cli = Cli::parse();
    let level = match &cli.command {
        Command::Controller { ros_args, .. } | Command::Plant { ros_args, .. } => {
            match knr::ros::args::RosArgs::parse(ros_args) {
                Ok(a) => Some(a),
                Err(e) => {
                    eprintln!("knr: error: {e}");
                    std::process::exit(2);
                }
            }
        }
        _ => None,
    };
    init_logging(level.as_ref());
    if let Err(e) = run(cli) {
        eprintln!("knr: error: {e:#}");
        std::process::exit(1);
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Sim {
            config,
            method,
            runs,
            seed,
            json,
            plot,
        } => {
            let cfg = Config::load(&config)?;
            let name = config
                .file_stem()
                .and_then(|s| s.to_str())
                .unwrap_or("sim")
                .to_string();
            let methods = methods(method);
            let runs = runs.unwrap_or(cfg.sim.runs);
            if runs == 0 {
                bail!("--runs must be at least 1");
            }
            let seed = seed.unwrap_or(cfg.sim.seed);
            let bar = progress((runs * methods.len()) as u64);
            let mut batches = Vec::new();
            for m in methods {
                bar.set_message(format!("{name} {}", m.name()));
                batches.push(report::run_batch(&cfg, &name, m, runs, seed, || {
                    bar.inc(1)
                })?);
            }
            bar.finish_and_clear();
            finish(&[(name, cfg, batches)], json.as_deref(), plot.as_deref())
        }
        Command::Paper {
            runs,
            seed,
            json,
            plot,
        } => {
            if runs == 0 {
                bail!("--runs must be at least 1");
            }
            let bar = progress((runs * 2 * PAPER_EXAMPLES.len()) as u64);
            let mut all = Vec::new();
            for (name, text) in PAPER_EXAMPLES {
                let file = format!("config/{}.yaml", file_of(name));
                let cfg = Config::from_str(text, Path::new(&file))?;
                let mut batches = Vec::new();
                for m in [Method::Nr, Method::Knr] {
                    bar.set_message(format!("{name} {}", m.name()));
                    batches.push(report::run_batch(&cfg, name, m, runs, seed, || bar.inc(1))?);
                }
                all.push((name.to_string(), cfg, batches));
            }
            bar.finish_and_clear();
            finish(&all, json.as_deref(), plot.as_deref())
        }
        Command::Controller {
            config,
            model,
            duration,
            track_duration,
            summary,
            trace,
            record,
            record_split_mb,
            record_split_s,
            progress,
            autostart,
            ros_args,
        } => run_controller(
            config.as_deref(),
            model.as_deref(),
            (duration, track_duration),
            summary.as_deref(),
            trace.as_deref(),
            record.as_deref(),
            split(record_split_mb, record_split_s)?,
            progress,
            autostart,
            &ros_args,
        ),
        Command::Plant {
            config,
            duration,
            clock,
            speed,
            lockstep,
            record,
            record_split_mb,
            record_split_s,
            ros_args,
        } => run_plant(
            config.as_deref(),
            duration,
            clock,
            speed,
            lockstep,
            record.as_deref(),
            split(record_split_mb, record_split_s)?,
            &ros_args,
        ),
        Command::Demo {
            example,
            duration,
            out,
            no_record,
        } => run_demo(&example, duration, &out, !no_record),
        Command::Identify {
            bag,
            config,
            output,
            data,
            state_topic,
            command_topic,
            json,
        } => run_identify(
            &bag,
            &config,
            &output,
            data,
            state_topic,
            command_topic,
            json.as_deref(),
        ),
        Command::Plot { bag, output, title } => run_plot(&bag, &output, title.as_deref()),
        Command::BenchTimer {
            rate,
            duration,
            rt_priority,
        } => bench_timer(rate, duration, rt_priority),
    }
}

fn init_logging(args: Option<&knr::ros::args::RosArgs>) {
    // --log-level LEVEL sets knr's level (fatal maps to error); name:=LEVEL sets a target's;
    // KNR_LOG (an EnvFilter) wins over both
    let mut spec = String::from("warn");
    let lvl = |l: &str| {
        if l == "fatal" {
            "error".to_string()
        } else {
            l.to_string()
        }
    };
    let knr_level = args
        .and_then(|a| a.log_level.as_deref())
        .map(lvl)
        .unwrap_or_else(|| "info".into());
    spec.push_str(&format!(",knr={knr_level}"));
    if let Some(a) = args {
        for (name, l) in &a.logger_levels {
            spec.push_str(&format!(",{}={}", name.replace('.', "::"), lvl(l)));
        }
    }
    use tracing_subscriber::layer::SubscriberExt;
    use tracing_subscriber::util::SubscriberInitExt;
    use tracing_subscriber::Layer;
    let filter = || {
        tracing_subscriber::EnvFilter::try_from_env("KNR_LOG")
            .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(&spec))
    };
    let stdout = args.and_then(|a| a.stdout).unwrap_or(true);
    let terminal = tracing_subscriber::fmt::layer()
        .with_writer(std::io::stderr)
        .with_target(false)
        .with_filter(filter())
        .with_filter(tracing_subscriber::filter::filter_fn(move |_| stdout));
    // --disable-rosout-logs: nothing of ours goes to /rosout
    let to_rosout = args.and_then(|a| a.rosout).unwrap_or(true);
    let rosout = knr::ros::rosout::RosoutLayer
        .with_filter(filter())
        .with_filter(tracing_subscriber::filter::filter_fn(move |_| to_rosout));
    let _ = tracing_subscriber::registry()
        .with(terminal)
        .with(rosout)
        .try_init();
}

/// Parameters and names from `--config` and `--ros-args`: (config, namespace, node, remaps).
fn node_setup(
    config: Option<&Path>,
    ros_args: &[String],
    default_node: &str,
) -> Result<(Config, String, String, Vec<knr::ros::args::Remap>)> {
    use knr::config::Layer;
    let args = knr::ros::args::RosArgs::parse(ros_args)?;
    let (ns, node) = args.node_identity("/knr", default_node);
    let mut layers: Vec<Layer> = config
        .map(|p| Layer::File(p.to_path_buf()))
        .into_iter()
        .collect();
    layers.extend(args.params_files.iter().cloned().map(Layer::File));
    if layers.is_empty() {
        bail!("no parameters: give --config FILE or --ros-args --params-file FILE");
    }
    layers.extend(args.params.iter().map(|(name, value)| Layer::Param {
        name: name.clone(),
        value: value.clone(),
    }));
    let fqn = format!("{}/{node}", ns.trim_end_matches('/'));
    let cfg = Config::load_layers(&layers, Some(&fqn))?;
    Ok((cfg, ns, node, args.remaps))
}

fn runtime() -> Result<tokio::runtime::Runtime> {
    Ok(tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?)
}

/// Resolves on SIGINT or SIGTERM.
async fn shutdown_signal() {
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

fn duration(d: Option<f64>) -> Result<Option<std::time::Duration>> {
    match d {
        None => Ok(None),
        Some(s) if s.is_finite() && s > 0.0 => Ok(Some(std::time::Duration::from_secs_f64(s))),
        Some(s) => bail!("--duration must be positive, got {s}"),
    }
}

fn write_file(path: &Path, text: &str) -> Result<()> {
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("creating {}", parent.display()))?;
    }
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

#[derive(serde::Serialize, serde::Deserialize)]
struct TraceFile {
    outputs: Vec<String>,
    inputs: Vec<String>,
    track_began: Option<f64>,
    rows: Vec<knr::ros::controller::TraceRow>,
}

#[allow(clippy::too_many_arguments)]
fn run_controller(
    config: Option<&Path>,
    model: Option<&Path>,
    (dur, track_dur): (Option<f64>, Option<f64>),
    summary: Option<&Path>,
    trace: Option<&Path>,
    record: Option<&Path>,
    record_split: knr::record::writer::Split,
    progress: bool,
    autostart: bool,
    ros_args: &[String],
) -> Result<()> {
    use knr::ros::controller::{ControllerNode, ControllerOptions};
    let (cfg, namespace, node_name, remaps) = node_setup(config, ros_args, "controller")?;
    let model = match model {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            Some(
                knr::koopman::KoopmanModel::from_yaml(&text)
                    .with_context(|| format!("{}", p.display()))?,
            )
        }
        None => None,
    };
    let opts = ControllerOptions {
        namespace,
        node_name,
        model,
        duration: duration(dur)?,
        track_duration: match track_dur {
            Some(s) if !(s.is_finite() && s > 0.0) => {
                bail!("--track-duration must be positive, got {s}")
            }
            d => d,
        },
        progress,
        trace: trace.is_some(),
        remaps,
        autostart,
        record: record.map(Path::to_path_buf),
        record_split,
    };
    let rt = runtime()?;
    let ctx = knr::ros::context()?;
    let node = ControllerNode::new(&ctx, &cfg, opts)?;
    let run = rt.block_on(node.run(shutdown_signal()));
    let text = serde_json::to_string_pretty(&run.summary)? + "\n";
    if let Some(p) = summary {
        write_file(p, &text)?;
    }
    if let Some(p) = trace {
        let tf = TraceFile {
            outputs: cfg.controller.outputs.clone(),
            inputs: cfg.plant.inputs.clone(),
            track_began: run.track_began,
            rows: run.trace,
        };
        write_file(p, &serde_json::to_string(&tf)?)?;
    }
    if progress {
        print!("{text}");
    }
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn run_plant(
    config: Option<&Path>,
    dur: Option<f64>,
    clock: bool,
    speed: f64,
    lockstep: bool,
    record: Option<&Path>,
    record_split: knr::record::writer::Split,
    ros_args: &[String],
) -> Result<()> {
    if lockstep && !clock {
        bail!("--lockstep needs --clock");
    }
    if !(speed.is_finite() && speed > 0.0) {
        bail!("--speed must be positive, got {speed}");
    }
    use knr::ros::plant::{PlantNode, PlantOptions};
    let (cfg, namespace, node_name, remaps) = node_setup(config, ros_args, "plant")?;
    let opts = PlantOptions {
        namespace,
        node_name,
        duration: duration(dur)?,
        remaps,
        clock,
        speed,
        lockstep,
        record: record.map(Path::to_path_buf),
        record_split,
    };
    let rt = runtime()?;
    let ctx = knr::ros::context()?;
    let node = PlantNode::new(&ctx, &cfg, opts)?;
    rt.block_on(node.run(shutdown_signal()));
    Ok(())
}

const DEMO_EXAMPLES: &[(&str, &str)] = &[
    ("van_der_pol", include_str!("../config/van_der_pol.yaml")),
    (
        "overhead_crane",
        include_str!("../config/overhead_crane.yaml"),
    ),
    ("diff_drive", include_str!("../config/diff_drive.yaml")),
];

fn run_demo(example: &str, dur: f64, out: &Path, record: bool) -> Result<()> {
    let Some((_, text)) = DEMO_EXAMPLES.iter().find(|(n, _)| *n == example) else {
        bail!(
            "unknown example {example} (known: {})",
            DEMO_EXAMPLES
                .iter()
                .map(|(n, _)| *n)
                .collect::<Vec<_>>()
                .join(", ")
        );
    };
    if !(dur.is_finite() && dur > 0.0) {
        bail!("--duration must be positive, got {dur}");
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let config = out.join("config.yaml");
    std::fs::write(&config, text).with_context(|| format!("writing {}", config.display()))?;
    let cfg = Config::load(&config)?;
    let exe = std::env::current_exe()?;
    let summary = out.join("summary.json");
    let trace = out.join("trace.json");
    let bag = out.join("run.mcap");
    let _ = std::fs::remove_file(&summary);
    println!(
        "knr demo {example}: plant + controller over DDS for {dur} s (outputs in {})",
        out.display()
    );
    let mut plant = std::process::Command::new(&exe)
        .args(["plant", "--config"])
        .arg(&config)
        .args(["--duration", &format!("{}", dur + 5.0)])
        .spawn()
        .context("starting knr plant")?;
    let mut controller = std::process::Command::new(&exe);
    controller
        .args(["controller", "--progress", "--config"])
        .arg(&config)
        .args(["--duration", &format!("{dur}")])
        .arg("--summary")
        .arg(&summary);
    if record {
        controller.arg("--record").arg(&bag);
    } else {
        controller.arg("--trace").arg(&trace);
    }
    let status = controller.status().context("starting knr controller");
    // stop the plant (SIGTERM, then wait)
    let _ = std::process::Command::new("kill")
        .args(["-TERM", &plant.id().to_string()])
        .status();
    let _ = plant.wait();
    let status = status?;
    if !status.success() {
        bail!("knr controller exited with {status}");
    }
    let png = out.join("tracking.png");
    let title = format!("knr demo {example} over DDS");
    if record {
        let b = knr::record::Bag::open(&bag)?;
        knr::record::figure::figure(&b, &png, &title)?;
        println!(
            "wrote {}, {}, {}",
            summary.display(),
            bag.display(),
            png.display()
        );
    } else {
        let tf: TraceFile = serde_json::from_str(
            &std::fs::read_to_string(&trace)
                .with_context(|| format!("reading {}", trace.display()))?,
        )?;
        trace_figure(&png, &title, &tf)?;
        println!("wrote {}, {}", summary.display(), png.display());
    }
    let _ = cfg;
    Ok(())
}

fn split(mb: Option<f64>, s: Option<f64>) -> Result<knr::record::writer::Split> {
    for (name, v) in [("--record-split-mb", mb), ("--record-split-s", s)] {
        if let Some(v) = v {
            if !(v.is_finite() && v > 0.0) {
                bail!("{name} must be positive, got {v}");
            }
        }
    }
    Ok(knr::record::writer::Split {
        max_bytes: mb.map(|m| (m * 1e6) as u64),
        max_duration_s: s,
    })
}

fn run_identify(
    bag: &[PathBuf],
    config: &Path,
    output: &Path,
    data: Option<DataArg>,
    state_topic: Option<String>,
    command_topic: Option<String>,
    json: Option<&Path>,
) -> Result<()> {
    use knr::record::identify::{identify, DataChoice, IdentifyOptions};
    let cfg = Config::load(config)?;
    let b = knr::record::Bag::open_many(bag)?;
    if let Some(why) = &b.recovered {
        eprintln!(
            "{}: incomplete file ({why}); using the {} messages of its complete chunks",
            b.path,
            b.messages.len()
        );
    }
    let opts = IdentifyOptions {
        state_topic,
        command_topic,
        data: data.map(|d| match d {
            DataArg::Last => DataChoice::Last,
            DataArg::All => DataChoice::All,
        }),
    };
    let (model, report) = identify(&b, &cfg, &opts)?;
    write_file(output, &model.to_yaml()?)?;
    let text = serde_json::to_string_pretty(&report)? + "\n";
    print!("{text}");
    if let Some(p) = json {
        write_file(p, &text)?;
    }
    eprintln!(
        "wrote {} ({} basis functions, {} pairs, condition number {:.3e})",
        output.display(),
        model.dim(),
        report.pairs,
        report.condition_number
    );
    Ok(())
}

fn run_plot(bag: &[PathBuf], output: &Path, title: Option<&str>) -> Result<()> {
    let b = knr::record::Bag::open_many(bag)?;
    if let Some(why) = &b.recovered {
        eprintln!(
            "{}: incomplete file ({why}); plotting its complete chunks",
            b.path
        );
    }
    let name = bag[0]
        .file_name()
        .map(|f| f.to_string_lossy().into_owned())
        .unwrap_or_default();
    let title = title
        .map(str::to_string)
        .unwrap_or_else(|| format!("knr: {name}"));
    let r = knr::record::figure::figure(&b, output, &title)?;
    println!(
        "wrote {} ({} status samples, {} state samples, {} models, {:.1} s)",
        output.display(),
        r.status_samples,
        r.state_samples,
        r.models,
        r.duration_s
    );
    Ok(())
}

fn trace_figure(path: &Path, title: &str, tf: &TraceFile) -> Result<()> {
    use knr::plot::{Panel, Series, Shade};
    let t: Vec<f64> = tf.rows.iter().map(|r| r.t).collect();
    let mut out_series = Vec::new();
    for (i, name) in tf.outputs.iter().enumerate() {
        out_series.push(Series {
            label: name.clone(),
            t: &t,
            v: tf
                .rows
                .iter()
                .map(|r| r.y.get(i).copied().unwrap_or(f64::NAN))
                .collect(),
            dashed: false,
        });
        out_series.push(Series {
            label: format!("r: {name}"),
            t: &t,
            v: tf
                .rows
                .iter()
                .map(|r| r.r.get(i).copied().unwrap_or(f64::NAN))
                .collect(),
            dashed: true,
        });
    }
    let in_series: Vec<Series> = tf
        .inputs
        .iter()
        .enumerate()
        .map(|(j, name)| Series {
            label: name.clone(),
            t: &t,
            v: tf
                .rows
                .iter()
                .map(|r| r.u.get(j).copied().unwrap_or(f64::NAN))
                .collect(),
            dashed: false,
        })
        .collect();
    // phases as shaded intervals
    let mut shades = Vec::new();
    let mut i = 0;
    while i < tf.rows.len() {
        let p = tf.rows[i].phase;
        let mut j = i;
        while j + 1 < tf.rows.len() && tf.rows[j + 1].phase == p {
            j += 1;
        }
        let label = match p {
            0 => Some("explore"),
            2 => Some("safe"),
            _ => None,
        };
        if let Some(l) = label {
            shades.push(Shade {
                t0: tf.rows[i].t,
                t1: tf.rows[j].t,
                label: l.into(),
            });
        }
        i = j + 1;
    }
    let marks: Vec<f64> = tf.track_began.into_iter().collect();
    knr::plot::panels_figure(
        path,
        title,
        &[
            Panel {
                y_label: "output / reference",
                series: out_series,
            },
            Panel {
                y_label: "input",
                series: in_series,
            },
        ],
        &shades,
        &marks,
    )?;
    Ok(())
}

fn bench_timer(rate: f64, dur: f64, rt: i32) -> Result<()> {
    use knr::ros::ticker::Ticker;
    use knr::stats::MicrosHistogram;
    if !(rate > 0.0 && dur > 0.0) {
        bail!("--rate and --duration must be positive");
    }
    let period = std::time::Duration::from_secs_f64(1.0 / rate);
    let rt_rt = runtime()?;
    let (jitter, missed, ticks) = rt_rt.block_on(async move {
        if rt > 0 {
            let _ = knr::ros::ticker::set_realtime(rt);
        }
        let start = std::time::Instant::now();
        let mut ticker = Ticker::start(start, period, rt);
        let mut h = MicrosHistogram::default();
        let mut last: Option<std::time::Instant> = None;
        let mut ticks = 0u64;
        while start.elapsed().as_secs_f64() < dur {
            if ticker.tick().await.is_none() {
                break;
            }
            let now = std::time::Instant::now();
            if let Some(p) = last {
                h.record_s(((now - p).as_secs_f64() - period.as_secs_f64()).abs());
            }
            last = Some(now);
            ticks += 1;
        }
        (h.summary(), ticker.missed(), ticks)
    });
    println!(
        "{}",
        serde_json::json!({"rate_hz": rate, "ticks": ticks, "missed_ticks": missed, "period_jitter_us": jitter})
    );
    Ok(())
}

fn file_of(example: &str) -> String {
    match example.split_once('@') {
        Some((base, variant)) => format!("{base}_{variant}"),
        None => example.to_string(),
    }
}

fn methods(m: MethodArg) -> Vec<Method> {
    match m {
        MethodArg::Nr => vec![Method::Nr],
        MethodArg::Knr => vec![Method::Knr],
        MethodArg::Both => vec![Method::Nr, Method::Knr],
    }
}

fn progress(total: u64) -> ProgressBar {
    if !std::io::stdout().is_terminal() {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(total);
    if let Ok(style) =
        ProgressStyle::with_template("{bar:40} {pos}/{len} runs  {msg}  [{elapsed_precise}]")
    {
        bar.set_style(style);
    }
    bar
}

fn finish(
    all: &[(String, Config, Vec<Batch>)],
    json: Option<&Path>,
    plot_dir: Option<&Path>,
) -> Result<()> {
    let rows: Vec<ResultRow> = all
        .iter()
        .flat_map(|(_, _, b)| b.iter().map(|b| b.row.clone()))
        .collect();
    print!("{}", report::table(&rows));
    for (name, _, batches) in all {
        for b in batches {
            if b.first.diverged {
                println!(
                    "note: {name} {} diverged (state became non-finite)",
                    b.row.method
                );
            }
        }
    }
    if let Some(path) = json {
        if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent)
                .with_context(|| format!("creating {}", parent.display()))?;
        }
        let text = serde_json::to_string_pretty(&Results { results: rows })?;
        std::fs::write(path, text + "\n").with_context(|| format!("writing {}", path.display()))?;
    }
    if let Some(dir) = plot_dir {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        for (name, cfg, batches) in all {
            let labels: Vec<String> = batches
                .iter()
                .map(|b| b.row.method.to_uppercase())
                .collect();
            let traces: Vec<Labeled> = batches
                .iter()
                .zip(&labels)
                .map(|(b, l)| Labeled {
                    label: l,
                    trace: &b.first.trace,
                })
                .collect();
            let stem = file_of(name);
            let title = format!("{name}: output vs reference and input (run 0)");
            let path = dir.join(format!("{stem}_tracking.png"));
            plot::tracking_figure(
                &path,
                &title,
                &traces,
                &cfg.controller.outputs,
                &cfg.plant.inputs,
            )?;
            println!("wrote {}", path.display());
            if cfg.controller.outputs.len() == 2 {
                let path = dir.join(format!("{stem}_xy.png"));
                plot::xy_path_figure(&path, &format!("{name}: path (run 0)"), &traces)?;
                println!("wrote {}", path.display());
            }
        }
    }
    Ok(())
}
