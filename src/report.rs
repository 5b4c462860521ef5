//! Batches of offline runs, their timing, the `--json` rows (README, "Offline") and the comparison
//! table against the paper's published figures.
//!
//! This sits outside the pure core on purpose: it reads the wall clock (the paper reports time
//! per run) and drives a progress callback. The numbers themselves come from [`crate::sim`].

use crate::config::Config;
use crate::sim::{self, Method, RunOutput, SimError};
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// One row of `--json` output (README, "Offline").
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct ResultRow {
    /// Example name (config file stem).
    pub example: String,
    /// `nr` or `knr`.
    pub method: String,
    /// Mean MSE over runs.
    pub mse: f64,
    /// Smallest run MSE.
    pub mse_min: f64,
    /// Largest run MSE.
    pub mse_max: f64,
    /// Mean MSE over t >= settle_s.
    pub mse_settled: f64,
    /// Smallest run's settled MSE.
    #[serde(default)]
    pub mse_settled_min: f64,
    /// Largest run's settled MSE.
    #[serde(default)]
    pub mse_settled_max: f64,
    /// Mean wall time of one run (s), identification included.
    pub time_s: f64,
    /// Number of runs.
    pub runs: usize,
}

/// The JSON document.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Results {
    /// Rows.
    pub results: Vec<ResultRow>,
}

/// A batch: the aggregated row and the first run's output (for plots).
pub struct Batch {
    /// Aggregate.
    pub row: ResultRow,
    /// Output of run 0.
    pub first: RunOutput,
}

/// Run `runs` seeded runs of one method; `tick` is called after each run.
pub fn run_batch(
    cfg: &Config,
    example: &str,
    method: Method,
    runs: usize,
    seed: u64,
    mut tick: impl FnMut(),
) -> Result<Batch, SimError> {
    let mut mses = Vec::with_capacity(runs);
    let mut settled = Vec::with_capacity(runs);
    let mut total = 0.0;
    let mut first = None;
    let setup = sim::Setup::new(cfg, method)?;
    for i in 0..runs {
        let mut rng = sim::run_rng(seed, i);
        let start = Instant::now();
        let out = sim::run_with(cfg, &setup, method, &mut rng, i == 0)?;
        total += start.elapsed().as_secs_f64();
        mses.push(out.mse);
        settled.push(out.mse_settled);
        if first.is_none() {
            first = Some(out);
        }
        tick();
    }
    let (mse, mse_min, mse_max) = sim::mse_stats(&mses);
    let (mse_settled, mse_settled_min, mse_settled_max) = sim::mse_stats(&settled);
    Ok(Batch {
        row: ResultRow {
            example: example.to_string(),
            method: method.name().to_string(),
            mse,
            mse_min,
            mse_max,
            mse_settled,
            mse_settled_min,
            mse_settled_max,
            time_s: total / runs.max(1) as f64,
            runs,
        },
        first: first.expect("runs >= 1"),
    })
}

/// A published row of the paper (Tables I-III).
#[derive(Clone, Debug, Deserialize)]
pub struct PaperRow {
    /// Example.
    pub example: String,
    /// Method.
    pub method: String,
    /// Published MSE.
    pub mse: f64,
    /// Published time (s, MATLAB R2020b).
    pub time_s: f64,
}

#[derive(Deserialize)]
struct PaperTables {
    rows: Vec<PaperRow>,
}

/// The paper's published figures (a copy of `shared/paper/tables.json` in `config/`).
pub fn paper_rows() -> Vec<PaperRow> {
    let t: PaperTables = serde_json::from_str(include_str!("../config/paper_tables.json"))
        .expect("bundled paper tables parse");
    t.rows
}

/// Format a comparison table.
pub fn table(rows: &[ResultRow]) -> String {
    let paper = paper_rows();
    let mut s = String::new();
    s.push_str(&format!(
        "{:<24} {:<6} {:>11} {:>11} {:>11} {:>11} {:>10} | {:>11} {:>8} {:>7}\n",
        "example",
        "method",
        "mse",
        "mse_min",
        "mse_max",
        "settled",
        "time/run",
        "paper mse",
        "paper t",
        "ratio"
    ));
    for r in rows {
        let base = r.example.split('@').next().unwrap_or(&r.example);
        let p = paper
            .iter()
            .find(|p| base.starts_with(&p.example) && p.method == r.method);
        let (pm, pt, ratio) = match p {
            Some(p) => (
                format!("{:.3e}", p.mse),
                format!("{:.3}s", p.time_s),
                format!("{:.2}", r.mse / p.mse),
            ),
            None => ("-".into(), "-".into(), "-".into()),
        };
        s.push_str(&format!(
            "{:<24} {:<6} {:>11.3e} {:>11.3e} {:>11.3e} {:>11.3e} {:>9.2}ms | {:>11} {:>8} {:>7}\n",
            r.example,
            r.method,
            r.mse,
            r.mse_min,
            r.mse_max,
            r.mse_settled,
            r.time_s * 1e3,
            pm,
            pt,
            ratio
        ));
    }
    s
}
