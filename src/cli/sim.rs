//! `knr sim`: the paper's offline protocol for one config file, NR, KNR or both.

use super::args::OutputArgs;
use super::results::{self, Example};
use anyhow::{bail, Result};
use clap::{Args, ValueEnum};
use knr::config::Config;
use knr::report;
use knr::sim::Method;
use std::path::PathBuf;

#[derive(Args)]
pub struct SimArgs {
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
    #[command(flatten)]
    out: OutputArgs,
}

/// `--method`.
#[derive(Clone, Copy, ValueEnum, PartialEq, Eq)]
enum MethodArg {
    Nr,
    Knr,
    Both,
}

impl MethodArg {
    fn methods(self) -> Vec<Method> {
        match self {
            MethodArg::Nr => vec![Method::Nr],
            MethodArg::Knr => vec![Method::Knr],
            MethodArg::Both => vec![Method::Nr, Method::Knr],
        }
    }
}

pub fn run(a: SimArgs) -> Result<()> {
    let cfg = Config::load(&a.config)?;
    let name = a
        .config
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("sim")
        .to_string();
    let methods = a.method.methods();
    let runs = a.runs.unwrap_or(cfg.sim.runs);
    if runs == 0 {
        bail!("--runs must be at least 1");
    }
    let seed = a.seed.unwrap_or(cfg.sim.seed);
    let bar = results::progress((runs * methods.len()) as u64);
    let mut batches = Vec::new();
    for m in methods {
        bar.set_message(format!("{name} {}", m.name()));
        batches.push(report::run_batch(&cfg, &name, m, runs, seed, || {
            bar.inc(1)
        })?);
    }
    bar.finish_and_clear();
    let example = Example { name, cfg, batches };
    results::finish(&[example], &a.out)
}
