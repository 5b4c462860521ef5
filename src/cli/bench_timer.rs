//! `knr bench-timer`: the benchmark baseline of the steady ticker alone, no DDS and no
//! controller, so a loop benchmark can tell the timer's own jitter from the node's.

use super::node::runtime;
use anyhow::{bail, Result};
use clap::Args;
use knr::rt::{RtSettings, Ticker};
use knr::stats::{MicrosHistogram, Percentiles};
use std::time::{Duration, Instant};

#[derive(Args)]
pub struct BenchTimerArgs {
    /// Rate (Hz).
    #[arg(long, default_value_t = 1000.0)]
    rate: f64,
    /// Seconds.
    #[arg(long, default_value_t = 30.0)]
    duration: f64,
    /// SCHED_FIFO priority (0: normal scheduling), as the nodes' `controller.thread_priority`.
    #[arg(long, default_value_t = 0)]
    thread_priority: i32,
    /// CPUs to pin the ticker and the loop to (comma-separated), as `controller.cpu_affinity`.
    #[arg(long, value_delimiter = ',')]
    cpu_affinity: Vec<usize>,
    /// Lock the process's memory, as `controller.lock_memory`.
    #[arg(long)]
    lock_memory: bool,
}

/// What one run measured.
struct TimerRun {
    /// |period - nominal| percentiles (us).
    jitter: Percentiles,
    /// Deadlines the ticker skipped.
    missed: u64,
    /// Ticks seen.
    ticks: u64,
}

pub fn run(a: BenchTimerArgs) -> Result<()> {
    if !(a.rate > 0.0 && a.duration > 0.0) {
        bail!("--rate and --duration must be positive");
    }
    let period = Duration::from_secs_f64(1.0 / a.rate);
    let rt = RtSettings {
        priority: a.thread_priority,
        cpus: a.cpu_affinity,
        lock_memory: a.lock_memory,
    };
    let outcome = rt.apply();
    for (setting, why) in outcome.refused() {
        eprintln!("bench-timer: {setting} refused: {why}");
    }
    let r = runtime()?.block_on(measure(period, a.duration, &rt));
    println!(
        "{}",
        serde_json::json!({"rate_hz": a.rate, "ticks": r.ticks, "missed_ticks": r.missed, "period_jitter_us": r.jitter})
    );
    Ok(())
}

async fn measure(period: Duration, dur: f64, rt: &RtSettings) -> TimerRun {
    let start = Instant::now();
    let mut ticker = Ticker::start(start, period, rt, None);
    let mut h = MicrosHistogram::default();
    let mut last: Option<Instant> = None;
    let mut ticks = 0u64;
    while start.elapsed().as_secs_f64() < dur {
        if ticker.tick().await.is_none() {
            break;
        }
        let now = Instant::now();
        if let Some(p) = last {
            h.record_s(((now - p).as_secs_f64() - period.as_secs_f64()).abs());
        }
        last = Some(now);
        ticks += 1;
    }
    TimerRun {
        jitter: h.summary(),
        missed: ticker.missed(),
        ticks,
    }
}
