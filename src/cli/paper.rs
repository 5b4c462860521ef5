//! `knr paper`: the paper's three examples (four configs: the crane twice, with the paper's
//! basis and ours), NR and KNR each, for the table beside its Tables I-III. The configs are
//! bundled so that it runs from any directory.

use super::args::OutputArgs;
use super::results::{self, Example};
use anyhow::{bail, Result};
use clap::Args;
use knr::config::Config;
use knr::report;
use knr::sim::Method;
use std::path::Path;

#[derive(Args)]
pub struct PaperArgs {
    /// Number of seeded runs per example and method.
    #[arg(long, default_value_t = 10)]
    runs: usize,
    /// Base seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    #[command(flatten)]
    out: OutputArgs,
}

/// The shipped example configs, by example name (`name@variant` is config/name_variant.yaml).
const PAPER_EXAMPLES: &[(&str, &str)] = &[
    ("van_der_pol", include_str!("../../config/van_der_pol.yaml")),
    (
        "overhead_crane@paper_basis",
        include_str!("../../config/overhead_crane_paper_basis.yaml"),
    ),
    (
        "overhead_crane",
        include_str!("../../config/overhead_crane.yaml"),
    ),
    ("diff_drive", include_str!("../../config/diff_drive.yaml")),
];

pub fn run(a: PaperArgs) -> Result<()> {
    if a.runs == 0 {
        bail!("--runs must be at least 1");
    }
    let bar = results::progress((a.runs * 2 * PAPER_EXAMPLES.len()) as u64);
    let mut all = Vec::new();
    for (name, text) in PAPER_EXAMPLES {
        let file = format!("config/{}.yaml", results::file_of(name));
        let cfg = Config::from_str(text, Path::new(&file))?;
        let mut batches = Vec::new();
        for m in [Method::Nr, Method::Knr] {
            bar.set_message(format!("{name} {}", m.name()));
            batches.push(report::run_batch(&cfg, name, m, a.runs, a.seed, || {
                bar.inc(1)
            })?);
        }
        all.push(Example {
            name: name.to_string(),
            cfg,
            batches,
        });
    }
    bar.finish_and_clear();
    results::finish(&all, &a.out)
}
