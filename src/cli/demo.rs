//! `knr demo`: the closed loop as two processes over DDS, the way a user would start them by
//! hand. This executable starts `knr plant` (for 5 s longer than the controller, so it outlives
//! it) and `knr controller --progress`, waits for the controller, ends the plant with SIGTERM
//! ([`super::children`]), and draws DIR/tracking.png from the recording (or, with
//! `--no-record`, from the controller's per-tick trace).
//!
//! Any scenario is one command: the config (a shipped example or `--config FILE`) and the
//! `--ros-args` go to both nodes, the `--change`s to the plant; all are checked before a node
//! starts. The plant records too (DIR/plant.mcap), so the figure marks the instants its
//! changes took effect, on the same (system) clock as the controller's recording, and with a
//! `--change` DIR/scenario.json scores the run against the first one ([`knr::scenario`] on the
//! true output of the recording).

use super::args::NodeArgs;
use super::children::{Child, Signal};
use super::controller::TraceFile;
use anyhow::{bail, Context, Result};
use clap::Args;
use knr::online::Phase;
use knr::plot::Tick;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

#[derive(Args)]
pub struct DemoArgs {
    /// van_der_pol (default), overhead_crane, diff_drive, or unicycle (Odometry in, Twist out).
    #[arg(conflicts_with = "config")]
    example: Option<String>,
    /// The config (params file) of both nodes, instead of a shipped example; with
    /// `--ros-args` (after every other option) given to both nodes.
    #[command(flatten)]
    pub node: NodeArgs,
    /// A scheduled plant change, as `knr plant --change` (repeatable).
    #[arg(
        long = "change",
        value_name = "AT_S:KEY=VALUE",
        allow_hyphen_values = true
    )]
    changes: Vec<String>,
    /// Seconds the controller runs.
    #[arg(long, default_value_t = 60.0)]
    duration: f64,
    /// Output directory.
    #[arg(long, default_value = "out/demo")]
    out: PathBuf,
    /// Do not record DIR/run.mcap (the figure then comes from a per-tick trace).
    #[arg(long)]
    no_record: bool,
    /// Score the change against the run in REF_DIR: the same command with the changed plant
    /// from the start (e.g. `--ros-args -p plant.input_gain:=[0.4]`) and the same `--change`,
    /// a no-op there; its REF_DIR/scenario.json gives what the new plant allows
    /// (`knr::scenario`, "Against a reference").
    #[arg(long, value_name = "REF_DIR", requires = "changes")]
    reference: Option<PathBuf>,
    /// The controller's live view (every topic of the run): see `knr controller --foxglove`.
    #[command(flatten)]
    live: super::args::LiveArgs,
}

/// The reference levels of the run in `dir` (its scenario.json).
fn read_reference(dir: &Path) -> Result<knr::scenario::Reference> {
    let path = dir.join("scenario.json");
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let v: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    let get = |k: &str| {
        v["score"][k]
            .as_f64()
            .with_context(|| format!("{}: no score.{k}", path.display()))
    };
    Ok(knr::scenario::Reference {
        mse_after: get("mse_after")?,
        rolling_level_after: get("rolling_level_after")?,
    })
}

/// The shipped example configs the demo can run, bundled so it runs from any directory.
const DEMO_EXAMPLES: &[(&str, &str)] = &[
    ("van_der_pol", include_str!("../../config/van_der_pol.yaml")),
    (
        "overhead_crane",
        include_str!("../../config/overhead_crane.yaml"),
    ),
    ("diff_drive", include_str!("../../config/diff_drive.yaml")),
    ("unicycle", include_str!("../../config/unicycle.yaml")),
];

/// How long the plant may take to shut down after SIGTERM before it is killed.
const PLANT_GRACE: Duration = Duration::from_secs(10);

/// The files of one demo run, all in the output directory.
struct DemoFiles {
    config: PathBuf,
    summary: PathBuf,
    trace: PathBuf,
    bag: PathBuf,
    plant_bag: PathBuf,
    png: PathBuf,
    scenario: PathBuf,
}

impl DemoFiles {
    fn in_dir(out: &Path) -> Self {
        DemoFiles {
            config: out.join("config.yaml"),
            summary: out.join("summary.json"),
            trace: out.join("trace.json"),
            bag: out.join("run.mcap"),
            plant_bag: out.join("plant.mcap"),
            png: out.join("tracking.png"),
            scenario: out.join("scenario.json"),
        }
    }
}

/// The config text of the run: the shipped example's or the `--config` file's, and its name.
fn config_text(a: &DemoArgs) -> Result<(String, String)> {
    if let Some(path) = &a.node.config {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        return Ok((path.display().to_string(), text));
    }
    let example = a.example.as_deref().unwrap_or("van_der_pol");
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
    Ok((example.to_string(), text.to_string()))
}

/// What both nodes are started with.
struct Scenario<'a> {
    dur: f64,
    record: bool,
    changes: &'a [String],
    ros_args: &'a [String],
    foxglove: Option<std::net::SocketAddr>,
}

pub fn run(a: DemoArgs) -> Result<()> {
    let (name, text) = config_text(&a)?;
    let dur = a.duration;
    if !(dur.is_finite() && dur > 0.0) {
        bail!("--duration must be positive, got {dur}");
    }
    let record = !a.no_record;
    let reference = a.reference.as_deref().map(read_reference).transpose()?;
    if reference.is_some() && !record {
        bail!("--reference needs the recording (drop --no-record)");
    }
    let out = &a.out;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let files = DemoFiles::in_dir(out);
    std::fs::write(&files.config, text)
        .with_context(|| format!("writing {}", files.config.display()))?;
    // the config, the ros args and the changes must be good before a node starts
    let node = NodeArgs {
        config: Some(files.config.clone()),
        ros_args: a.node.ros_args.clone(),
    };
    node.setup("controller")?;
    super::plant::changes(&node.setup("plant")?.cfg, &a.changes)?;
    let _ = std::fs::remove_file(&files.summary);
    let _ = std::fs::remove_file(&files.scenario);
    println!(
        "knr demo {name}: plant + controller over DDS for {dur} s (outputs in {})",
        out.display()
    );
    if let Some(addr) = a.live.foxglove {
        println!(
            "knr demo: watch it live in Foxglove: Open connection -> Foxglove WebSocket -> ws://{addr}{}",
            if addr.port() == 0 { " (the controller's start-up line names the port)" } else { "" }
        );
    }
    let scenario = Scenario {
        dur,
        record,
        changes: &a.changes,
        ros_args: &a.node.ros_args,
        foxglove: a.live.foxglove,
    };
    run_nodes(&files, &scenario)?;
    print_mse(&files.summary)?;
    let title = format!("knr demo {name} over DDS");
    if record {
        let b = knr::record::Bag::open(&files.bag)?;
        let extra = plant_changes(&files.plant_bag, !a.changes.is_empty());
        if let Some(first) = extra.first().and_then(|m| m.log_times_ns.first()) {
            let cfg = node.setup("controller")?.cfg;
            write_score(&b, &cfg, *first as f64 * 1e-9, reference, &files.scenario)?;
        }
        knr::record::figure::figure_with(&b, &files.png, &title, &extra)?;
        println!(
            "wrote {}, {}, {}, {}",
            files.summary.display(),
            files.bag.display(),
            files.plant_bag.display(),
            files.png.display()
        );
    } else {
        trace_figure(&files.trace, &files.png, &title)?;
        println!("wrote {}, {}", files.summary.display(), files.png.display());
    }
    Ok(())
}

/// The measured and the true tracking MSE of the summary, side by side.
fn print_mse(summary: &Path) -> Result<()> {
    let text = std::fs::read_to_string(summary)
        .with_context(|| format!("reading {}", summary.display()))?;
    let s: serde_json::Value = serde_json::from_str(&text)?;
    let f = |k: &str| match s[k].as_f64() {
        Some(v) => format!("{v:.3e}"),
        None => "null".into(),
    };
    println!(
        "tracking MSE: measured {} (settled {}), true {} (settled {})",
        f("tracking_mse"),
        f("tracking_mse_settled"),
        f("true_tracking_mse"),
        f("true_tracking_mse_settled")
    );
    Ok(())
}

/// DIR/scenario.json: the score (`knr::scenario`) of the true output of the controller's
/// recording `bag` against the first plant change, at `change_t` (s, the recording's clock:
/// both nodes log on the system clock of this host), with the detections, model swaps, loop
/// stalls and commands outside the box.
fn write_score(
    bag: &knr::record::Bag,
    cfg: &knr::config::Config,
    change_t: f64,
    reference: Option<knr::scenario::Reference>,
    path: &Path,
) -> Result<()> {
    use knr::scenario::{score, ScoreWindows};
    let series = knr::record::scenario::series(bag, cfg)?;
    let Some(track_start) = series.track_start else {
        eprintln!("knr demo: never tracked; no {}", path.display());
        return Ok(());
    };
    let w = ScoreWindows {
        reference,
        ..ScoreWindows::new(change_t, track_start + cfg.controller.settle_s)
    };
    let sc = score(&series.errors, &series.detections, &w);
    let rel = |v: &[f64]| v.iter().map(|t| t - change_t).collect::<Vec<_>>();
    let json = serde_json::json!({
        "change_t": change_t,
        "track_start": track_start,
        "score": sc,
        "reference": reference,
        "commands_outside": series.commands_outside,
        "detections_after_change_s": rel(&series.detections),
        "swaps_after_change_s": rel(&series.swaps),
        "stalls_after_change_s": rel(&series.stalls),
        "true_samples": series.errors.len(),
    });
    let f = |v: Option<f64>| v.map_or("-".into(), |x| format!("{x:.3e}"));
    println!(
        "change at {:.2} s of tracking: settled MSE before {}, after {} (bound {}); detected after {} s, recovered after {} s{}; {} commands outside the box",
        change_t - track_start,
        f(sc.mse_before),
        f(sc.mse_after),
        f(sc.mse_after_bound),
        f(sc.detected_after_s),
        f(sc.recovered_after_s),
        match reference {
            Some(_) => format!(
                " against the reference ({} s against the level before)",
                f(sc.recovered_vs_before_s)
            ),
            None => String::new(),
        },
        series.commands_outside
    );
    std::fs::write(path, serde_json::to_string_pretty(&json)? + "\n")
        .with_context(|| format!("writing {}", path.display()))
}

/// The instants the plant's changes took effect, from its recording (when there were any).
fn plant_changes(plant_bag: &Path, any: bool) -> Vec<knr::record::figure::ExtraMarks> {
    if !any {
        return Vec::new();
    }
    match knr::record::Bag::open(plant_bag) {
        Ok(b) => vec![knr::record::figure::ExtraMarks {
            label: "plant change".into(),
            log_times_ns: knr::record::figure::change_times(&b),
        }],
        Err(e) => {
            eprintln!("knr demo: no plant changes marked: {e}");
            Vec::new()
        }
    }
}

/// The plant in the background, the controller to the end, then the plant stopped.
fn run_nodes(files: &DemoFiles, sc: &Scenario) -> Result<()> {
    let exe = std::env::current_exe()?;
    let dur = sc.dur;
    let mut plant = Command::new(&exe);
    plant
        .args(["plant", "--config"])
        .arg(&files.config)
        .args(["--duration", &format!("{}", dur + 5.0)]);
    for c in sc.changes {
        plant.arg(format!("--change={c}"));
    }
    if sc.record {
        plant.arg("--record").arg(&files.plant_bag);
    }
    if !sc.ros_args.is_empty() {
        plant.arg("--ros-args").args(sc.ros_args);
    }
    let plant = Child::spawn("knr plant", &mut plant)?;
    let mut controller = Command::new(&exe);
    controller
        .args(["controller", "--progress", "--config"])
        .arg(&files.config)
        .args(["--duration", &format!("{dur}")])
        .arg("--summary")
        .arg(&files.summary);
    if sc.record {
        controller.arg("--record").arg(&files.bag);
    } else {
        controller.arg("--trace").arg(&files.trace);
    }
    if let Some(addr) = sc.foxglove {
        controller.arg(format!("--foxglove={addr}"));
    }
    if !sc.ros_args.is_empty() {
        controller.arg("--ros-args").args(sc.ros_args);
    }
    let status = Child::spawn("knr controller", &mut controller).and_then(Child::wait);
    // the plant's own failure is reported, not fatal: the controller's run is what counts
    match plant.stop(Signal::Terminate, PLANT_GRACE) {
        Ok(s) if s.killed => eprintln!(
            "knr demo: knr plant did not stop within {} s of SIGTERM; killed",
            PLANT_GRACE.as_secs()
        ),
        Ok(s) if !s.status.success() => eprintln!("knr demo: knr plant exited with {}", s.status),
        Ok(_) => {}
        Err(e) => eprintln!("knr demo: {e:#}"),
    }
    let status = status?;
    if !status.success() {
        bail!("knr controller exited with {status}");
    }
    Ok(())
}

/// tracking.png from the controller's `--trace` file.
fn trace_figure(trace: &Path, png: &Path, title: &str) -> Result<()> {
    let text =
        std::fs::read_to_string(trace).with_context(|| format!("reading {}", trace.display()))?;
    let tf: TraceFile = serde_json::from_str(&text)?;
    let ticks: Vec<Tick> = tf
        .rows
        .iter()
        .map(|r| Tick {
            t: r.t,
            shade: phase_shade(r.phase),
            y: &r.y,
            r: &r.r,
            u: &r.u,
        })
        .collect();
    let marks: Vec<f64> = tf.track_began.into_iter().collect();
    knr::plot::tick_figure(png, title, &tf.outputs, &tf.inputs, &ticks, &marks)?;
    Ok(())
}

/// Explore and safe are shaded; track is not.
fn phase_shade(phase: u8) -> Option<&'static str> {
    match phase {
        p if p == Phase::Explore as u8 => Some("explore"),
        p if p == Phase::Safe as u8 => Some("safe"),
        _ => None,
    }
}
