//! `knr demo`: the closed loop as two processes over DDS, the way a user would start them by
//! hand. This executable starts `knr plant` (for 5 s longer than the controller, so it outlives
//! it) and `knr controller --progress`, waits for the controller, ends the plant with SIGTERM
//! ([`super::children`]), and draws DIR/tracking.png from the recording (or, with
//! `--no-record`, from the controller's per-tick trace).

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
}

/// The shipped example configs the demo can run, bundled so it runs from any directory.
const DEMO_EXAMPLES: &[(&str, &str)] = &[
    ("van_der_pol", include_str!("../../config/van_der_pol.yaml")),
    (
        "overhead_crane",
        include_str!("../../config/overhead_crane.yaml"),
    ),
    ("diff_drive", include_str!("../../config/diff_drive.yaml")),
];

/// How long the plant may take to shut down after SIGTERM before it is killed.
const PLANT_GRACE: Duration = Duration::from_secs(10);

/// The files of one demo run, all in the output directory.
struct DemoFiles {
    config: PathBuf,
    summary: PathBuf,
    trace: PathBuf,
    bag: PathBuf,
    png: PathBuf,
}

impl DemoFiles {
    fn in_dir(out: &Path) -> Self {
        DemoFiles {
            config: out.join("config.yaml"),
            summary: out.join("summary.json"),
            trace: out.join("trace.json"),
            bag: out.join("run.mcap"),
            png: out.join("tracking.png"),
        }
    }
}

pub fn run(a: DemoArgs) -> Result<()> {
    let Some((_, text)) = DEMO_EXAMPLES.iter().find(|(n, _)| *n == a.example) else {
        bail!(
            "unknown example {} (known: {})",
            a.example,
            DEMO_EXAMPLES
                .iter()
                .map(|(n, _)| *n)
                .collect::<Vec<_>>()
                .join(", ")
        );
    };
    let dur = a.duration;
    if !(dur.is_finite() && dur > 0.0) {
        bail!("--duration must be positive, got {dur}");
    }
    let record = !a.no_record;
    let out = &a.out;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let files = DemoFiles::in_dir(out);
    std::fs::write(&files.config, text)
        .with_context(|| format!("writing {}", files.config.display()))?;
    // the config must load before the nodes are started with it
    knr::config::Config::load(&files.config)?;
    let _ = std::fs::remove_file(&files.summary);
    println!(
        "knr demo {}: plant + controller over DDS for {dur} s (outputs in {})",
        a.example,
        out.display()
    );
    run_nodes(&files, dur, record)?;
    let title = format!("knr demo {} over DDS", a.example);
    if record {
        let b = knr::record::Bag::open(&files.bag)?;
        knr::record::figure::figure(&b, &files.png, &title)?;
        println!(
            "wrote {}, {}, {}",
            files.summary.display(),
            files.bag.display(),
            files.png.display()
        );
    } else {
        trace_figure(&files.trace, &files.png, &title)?;
        println!("wrote {}, {}", files.summary.display(), files.png.display());
    }
    Ok(())
}

/// The plant in the background, the controller to the end, then the plant stopped.
fn run_nodes(files: &DemoFiles, dur: f64, record: bool) -> Result<()> {
    let exe = std::env::current_exe()?;
    let mut plant = Command::new(&exe);
    plant
        .args(["plant", "--config"])
        .arg(&files.config)
        .args(["--duration", &format!("{}", dur + 5.0)]);
    let plant = Child::spawn("knr plant", &mut plant)?;
    let mut controller = Command::new(&exe);
    controller
        .args(["controller", "--progress", "--config"])
        .arg(&files.config)
        .args(["--duration", &format!("{dur}")])
        .arg("--summary")
        .arg(&files.summary);
    if record {
        controller.arg("--record").arg(&files.bag);
    } else {
        controller.arg("--trace").arg(&files.trace);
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
