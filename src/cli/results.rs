//! What the offline runs (`knr sim`, `knr paper`) show and write: a progress bar while they
//! run, then the comparison table, divergence notes, `--json` and the `--plot` figures (drawn
//! by [`knr::plot`]; the file names and titles are chosen here).

use super::args::OutputArgs;
use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use knr::config::Config;
use knr::plot::{self, Labeled};
use knr::report::{self, Batch, ResultRow, Results};
use std::io::IsTerminal;
use std::path::Path;

/// One example's batches (one per method) and the config they ran.
pub struct Example {
    /// Example name (`name` or `name@variant`).
    pub name: String,
    /// The config.
    pub cfg: Config,
    /// One batch per method.
    pub batches: Vec<Batch>,
}

/// A progress bar over `total` runs, hidden when stdout is not a terminal.
pub fn progress(total: u64) -> ProgressBar {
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

/// The config file stem of an example: `name@variant` is `name_variant`.
pub fn file_of(example: &str) -> String {
    match example.split_once('@') {
        Some((base, variant)) => format!("{base}_{variant}"),
        None => example.to_string(),
    }
}

/// Print the table and notes, then write what `out` asks for.
pub fn finish(all: &[Example], out: &OutputArgs) -> Result<()> {
    let rows: Vec<ResultRow> = all
        .iter()
        .flat_map(|e| e.batches.iter().map(|b| b.row.clone()))
        .collect();
    print!("{}", report::table(&rows));
    for e in all {
        for b in &e.batches {
            if b.first.diverged {
                println!(
                    "note: {} {} diverged (state became non-finite)",
                    e.name, b.row.method
                );
            }
        }
    }
    if let Some(path) = &out.json {
        write_json(path, rows)?;
    }
    if let Some(dir) = &out.plot {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        for e in all {
            write_figures(dir, e)?;
        }
    }
    Ok(())
}

fn write_json(path: &Path, rows: Vec<ResultRow>) -> Result<()> {
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("creating {}", parent.display()))?;
    }
    let text = serde_json::to_string_pretty(&Results { results: rows })?;
    std::fs::write(path, text + "\n").with_context(|| format!("writing {}", path.display()))
}

/// DIR/STEM_tracking.png of run 0 of each method, and DIR/STEM_xy.png for two outputs.
fn write_figures(dir: &Path, e: &Example) -> Result<()> {
    let labels: Vec<String> = e
        .batches
        .iter()
        .map(|b| b.row.method.to_uppercase())
        .collect();
    let traces: Vec<Labeled> = e
        .batches
        .iter()
        .zip(&labels)
        .map(|(b, l)| Labeled {
            label: l,
            trace: &b.first.trace,
        })
        .collect();
    let (name, cfg) = (&e.name, &e.cfg);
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
    Ok(())
}
