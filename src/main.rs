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
    }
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
