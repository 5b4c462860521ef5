//! End to end over DDS: `knr plant` + `knr controller` as two processes per example, in both
//! trigger modes, in two batches of three pairs (each pair on its own ROS domain). Runs inside the private
//! network namespace of `launch_scripts/isolated.sh`.
//!
//! Figures: the controller's `tracking_mse_settled` (summary.json). Bounds:
//! - Van der Pol (free exploration): <= 5e-6. Measured 2.5-5.6e-7 in either trigger mode
//!   (5.6e-7 with other builds running); 20x the usual 2.5e-7, not 10x, because the loop
//!   runs in real time on a loaded 2-core VM (BENCHMARKS.md saw 1.3e-6 once). The old 5e-5 passed a tick 9 ms late without delay
//!   compensation (7.2e-6 in process); with the usual few ms of state age, compensation off
//!   costs too little to see here (a fleet run without it: 6.4e-7), so
//!   `online::tests::delay_compensation_takes_the_state_to_the_tick` is that guard.
//! - `trigger: state` takes effect: the state a tick uses is fresh. Measured state age p50
//!   0.20-0.30 ms with `state`; with `timer` it is wherever the controller's clock happens to
//!   sit in the plant's period, 0-10 ms (0.97-9.6 ms in the runs here). Bound: 1 ms for each
//!   example's `state` run, 3x the worst measured figure and not 10x, because a
//!   controller that ignored the key (a timer tick in a random phase) must fail: it passes
//!   one example with a chance of about 1 in 10 and all three with about 1 in 1000 (a build
//!   that parsed `state` as `timer` measured 1.33 ms for Van der Pol).
//! - Crane and car (trials exploration over `~/reset_state`): within 2x of the worst of the
//!   10 offline KNR runs (`mse_settled_max`) of `knr sim` with the same config over the same
//!   tracking time, 50 s (the crane's `sim.tf_s` is 20 s; the car's path 130.7 s).
//!   One online run is one draw of the same data protocol (its timing changes which data the
//!   trials collect), so it is compared with the spread of the offline draws, not their mean;
//!   a new draw exceeds the largest of 10 with probability 1/11, hence the factor 2 beyond it.
//!   The crane's offline runs span 9.1e-7 to 2.1e-5; its online runs on 2026-12-15 measured
//!   6.0e-7 to 2.1e-6, 5.0e-6 once under load, and 2.3e-5 once (timer mode, CI run). The
//!   regression this guards, refits on the window alone, measured 0.34 (crane) and 4.4e-4 (car)
//!   in process: 8000x and 11x above these bounds.

use crate::common::*;
use std::time::Duration;

struct Case {
    example: &'static str,
    trigger: &'static str,
    duration: f64,
    domain: u16,
}

#[test]
fn every_example_tracks_over_dds_in_both_trigger_modes() {
    require_isolation();
    let dir = tempfile::tempdir().unwrap();
    let cases = [
        ("van_der_pol", "timer", 45.0),
        ("van_der_pol", "state", 45.0),
        ("overhead_crane", "timer", 72.0),
        ("overhead_crane", "state", 72.0),
        ("diff_drive", "timer", 72.0),
        ("diff_drive", "state", 72.0),
    ];
    let cases: Vec<Case> = cases
        .iter()
        .enumerate()
        .map(|(i, &(example, trigger, duration))| Case {
            example,
            trigger,
            duration,
            domain: 40 + i as u16,
        })
        .collect();
    // the offline references first (CPU-heavy), then the loops
    let mut offline = std::collections::BTreeMap::new();
    for (example, tf) in [("overhead_crane", 50.0), ("diff_drive", 50.0)] {
        let r = &offline_knr(dir.path(), example, tf);
        offline.insert(
            example,
            (
                f(r, "mse_settled"),
                f(r, "mse_settled_min"),
                f(r, "mse_settled_max"),
            ),
        );
    }
    // two batches of three pairs (timer, then state): six pairs at once on two cores would
    // measure the machine, not the controller
    let mut done = Vec::new();
    for batch in ["timer", "state"] {
        let mut running = Vec::new();
        for c in cases.iter().filter(|c| c.trigger == batch) {
            let text = insert_after(
                &config_text(c.example),
                "controller",
                &format!("trigger: {}", c.trigger),
            );
            let stem = format!("{}_{}", c.example, c.trigger);
            let cfg = write(dir.path(), &format!("{stem}.yaml"), &text);
            // the trials examples stop after tracking for the offline window, however long
            // discovery, resets and the first fit took (`duration` + 60 s caps the run)
            let track = (c.example != "van_der_pol").then(|| need(c.example));
            let cap = c.duration + if track.is_some() { 60.0 } else { 0.0 };
            let plant = Node::plant(
                c.domain,
                &cfg,
                cap + 5.0,
                &dir.path().join(format!("{stem}.plant.log")),
            );
            let summary = dir.path().join(format!("{stem}.summary.json"));
            let track_arg = track.map(|t| t.to_string()).unwrap_or_default();
            let extra: Vec<&str> = match track {
                Some(_) => vec!["--track-duration", &track_arg],
                None => vec![],
            };
            let ctl = controller_with(
                c.domain,
                &cfg,
                cap,
                &summary,
                &extra,
                &dir.path().join(format!("{stem}.controller.log")),
            );
            running.push((stem, plant, ctl, summary, c, cap));
        }
        for (stem, plant, ctl, summary, c, cap) in running {
            let ok = ctl.wait(Duration::from_secs_f64(cap + 60.0));
            plant.terminate();
            let log = dir.path().join(format!("{stem}.controller.log"));
            assert!(ok, "{stem}: controller failed:\n{}", tail(&log));
            done.push((stem, summary, c));
        }
    }
    let mut failures = Vec::new();
    let mut ages = std::collections::BTreeMap::new();
    for (stem, summary, c) in done {
        let s = summary_of(&summary);
        let settled = f(&s, "tracking_mse_settled");
        let bound = match c.example {
            "van_der_pol" => 5e-6,
            e => 2.0 * offline[e].2,
        };
        eprintln!(
            "{stem}: tracking_mse_settled {settled:.3e} (bound {bound:.3e}); tracking_mse {:.3e}; \
             state_age_us p50 {} p99 {}; period_jitter_us p99 {}; identifications {}; missed {}; \
             changes detected {} at {}; rollbacks {}",
            f(&s, "tracking_mse"),
            s["state_age_us"]["p50"],
            s["state_age_us"]["p99"],
            s["period_jitter_us"]["p99"],
            s["identifications"],
            s["missed_ticks"],
            s["changes_detected"],
            s["change_times_s"],
            s["rollbacks"],
        );
        let need = need(c.example);
        let track_s = f(&s["details"], "track_s");
        assert!(track_s >= need, "{stem}: tracked {track_s} s < {need} s");
        assert_eq!(s["rejected_messages"], 0, "{stem}");
        assert_eq!(s["state_timeouts"], 0, "{stem}");
        assert!(s["identifications"]["accepted"].as_u64().unwrap() >= 1);
        if settled.is_nan() || settled > bound {
            failures.push(format!("{stem}: {settled:.3e} > {bound:.3e}"));
        }
        // the plant does not change: the change monitor must stay quiet (issue 11)
        if s["changes_detected"] != 0 {
            failures.push(format!("{stem}: false alarm(s) at {}", s["change_times_s"]));
        }
        // nor the rollback rule (issue 13): no swap here makes tracking ten times worse
        if s["rollbacks"] != 0 {
            failures.push(format!("{stem}: {} rollback(s)", s["rollbacks"]));
        }
        ages.insert((c.example, c.trigger), f(&s["state_age_us"], "p50"));
    }
    for example in ["van_der_pol", "overhead_crane", "diff_drive"] {
        let (timer, state) = (ages[&(example, "timer")], ages[&(example, "state")]);
        if state > 1000.0 {
            failures.push(format!(
                "{example}: state age p50 {state} us with trigger: state ({timer} us with timer)"
            ));
        }
    }
    assert!(failures.is_empty(), "{failures:?}");
}

/// Seconds of tracking a run must have: the offline window of the trials examples, and for
/// Van der Pol what is left of 45 s after about 20 s of exploration. The car tracks the first
/// 50 s of its 130.7 s path (its whole path took 2.5 of this test's 5 minutes in CI).
fn need(example: &str) -> f64 {
    match example {
        "overhead_crane" | "diff_drive" => 50.0,
        _ => 20.0,
    }
}

fn summary_of(p: &std::path::Path) -> serde_json::Value {
    summary(p)
}
