//! Plants that change mid-run, over DDS: `knr demo EXAMPLE --change AT:KEY=VALUE` runs the
//! plant (which applies the change at its time) and the controller as two processes, and
//! writes DIR/scenario.json, the score of `knr::scenario` on the true output (`true_state`).
//!
//! CI runs one scenario, the one of the issue (Van der Pol, input gain 1 -> 0.4 at 40 s), with
//! the shipped config; the table of every scenario against frozen learning and the batch
//! refit is `scenario_table` (ignored: about 8 minutes), the no-false-alarm runs are
//! `unchanged_plants_raise_no_alarm` (ignored: about 7 minutes), and the seed spread is
//! `seed_spread` (ignored: about 10 minutes). Their commands are in the README ("When the
//! plant changes").

use crate::common::*;
use knr::ros::msgs::{self, SetBoolRequest, TriggerResponse};
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

/// A change of the plant and when it happens (the plant's seconds since it started).
#[derive(Clone, Copy, Debug)]
pub struct Scenario {
    pub name: &'static str,
    pub example: &'static str,
    pub at_s: f64,
    pub change: &'static str,
    /// Seconds the controller runs.
    pub duration: f64,
}

/// The four scenarios, the crane's both ways (payload mass x2, rope length +30%). The change comes about 20 s into tracking and the run goes on
/// 30 s after it (Van der Pol explores for 20 s; the trials of the crane and the car take
/// about 25 s with discovery).
pub const SCENARIOS: [Scenario; 5] = [
    Scenario {
        name: "van_der_pol input gain 1 -> 0.4",
        example: "van_der_pol",
        at_s: 40.0,
        change: "plant.input_gain=[0.4]",
        duration: 70.0,
    },
    Scenario {
        name: "van_der_pol mu 1 -> 3",
        example: "van_der_pol",
        at_s: 40.0,
        change: "plant.params.mu=3.0",
        duration: 70.0,
    },
    Scenario {
        name: "overhead_crane payload m x2",
        example: "overhead_crane",
        at_s: 50.0,
        change: "plant.params.m=1.0",
        duration: 80.0,
    },
    Scenario {
        name: "overhead_crane rope length +30%",
        example: "overhead_crane",
        at_s: 50.0,
        change: "plant.params.l=0.975",
        duration: 80.0,
    },
    Scenario {
        name: "diff_drive wheel radius x0.85",
        example: "diff_drive",
        at_s: 50.0,
        change: "plant.params.rho=0.085",
        duration: 80.0,
    },
];

/// How the controller learns in a run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Learning {
    /// The shipped config: the recursive learner with the change monitor.
    Adaptive,
    /// `~/freeze_learning` 5 s before the change: the model from before it stays.
    Frozen,
    /// The batch refit over the window without the monitor (the learner before issue 11).
    Window,
    /// The shipped config on the changed plant from the start (`-p KEY:=VALUE`), its change a
    /// no-op: the reference of the others (`knr::scenario`, "Against a reference").
    Reference,
}

impl Learning {
    fn label(self) -> &'static str {
        match self {
            Learning::Adaptive => "recursive + monitor",
            Learning::Frozen => "frozen",
            Learning::Window => "window refit",
            Learning::Reference => "reference: the new plant from the start",
        }
    }
}

impl Scenario {
    /// The change as a parameter override from the start (`-p KEY:=VALUE`).
    fn override_from_start(&self) -> String {
        let (key, value) = self.change.split_once('=').unwrap();
        format!("{key}:={value}")
    }
}

/// Start `knr demo` for `sc` on `domain` into `out`, scored against the reference run in
/// `reference` if any.
fn start(
    sc: &Scenario,
    learning: Learning,
    domain: u16,
    out: &Path,
    reference: Option<&Path>,
) -> Node {
    let mut cmd = Command::new(KNR);
    cmd.args(["demo", sc.example, "--duration", &sc.duration.to_string()])
        .arg("--out")
        .arg(out)
        .args(["--change", &format!("{}:{}", sc.at_s, sc.change)]);
    if let Some(r) = reference {
        cmd.arg("--reference").arg(r);
    }
    match learning {
        Learning::Window => {
            cmd.args([
                "--ros-args",
                "-p",
                "koopman.learner:=batch",
                "-p",
                "monitor.enabled:=false",
            ]);
        }
        Learning::Reference => {
            cmd.args(["--ros-args", "-p", &sc.override_from_start()]);
        }
        Learning::Adaptive | Learning::Frozen => {}
    }
    std::fs::create_dir_all(out).unwrap();
    Node::spawn("knr demo", domain, &mut cmd, &out.join("demo.log"))
}

/// Freeze learning on `domain` about `at_s` seconds after `t0` (the demo's start).
fn freeze_at(domain: u16, t0: Instant, at_s: f64) {
    let rt = tokio_rt();
    let (_ctx, mut node) = peer_node(domain, "scenario_freeze");
    let freeze = client::<SetBoolRequest, TriggerResponse>(
        &mut node,
        "/knr/controller/freeze_learning",
        msgs::types::set_bool(),
    );
    let wait = Duration::from_secs_f64(at_s).saturating_sub(t0.elapsed());
    std::thread::sleep(wait);
    let r = rt.block_on(call(&freeze, SetBoolRequest { data: true }));
    assert!(r.success, "freeze_learning: {}", r.message);
}

/// A run of a batch: the scenario, how it learns, and the reference run's directory to score
/// it against (None: the definitions).
pub type Run<'a> = (Scenario, Learning, Option<&'a Path>);

/// Run the scenarios in `runs` at once (each on its own domain) into `dir/EXAMPLE_I`; their
/// scenario.json.
pub fn run_batch(runs: &[Run], first_domain: u16, dir: &Path) -> Vec<serde_json::Value> {
    let t0 = Instant::now();
    let nodes: Vec<(Node, std::path::PathBuf)> = runs
        .iter()
        .enumerate()
        .map(|(i, (sc, learning, reference))| {
            let out = dir.join(format!("{}_{i}", sc.example));
            let node = start(sc, *learning, first_domain + i as u16, &out, *reference);
            (node, out)
        })
        .collect();
    let freezers: Vec<_> = runs
        .iter()
        .enumerate()
        .filter(|(_, (_, l, _))| *l == Learning::Frozen)
        .map(|(i, (sc, _, _))| {
            let (domain, at) = (first_domain + i as u16, sc.at_s - 5.0);
            std::thread::spawn(move || freeze_at(domain, t0, at))
        })
        .collect();
    for f in freezers {
        f.join().expect("freeze call");
    }
    nodes
        .into_iter()
        .zip(runs)
        .map(|((node, out), (sc, _, _))| {
            let ok = node.wait(Duration::from_secs_f64(sc.duration + 90.0));
            assert!(
                ok,
                "{}: demo failed:\n{}",
                sc.name,
                tail(&out.join("demo.log"))
            );
            let text = std::fs::read_to_string(out.join("scenario.json")).unwrap();
            serde_json::from_str(&text).unwrap()
        })
        .collect()
}

fn num(v: &serde_json::Value, key: &str) -> Option<f64> {
    v["score"][key].as_f64()
}

/// One table row (markdown) of a scenario's score.
fn row(sc: &Scenario, learning: Learning, v: &serde_json::Value) -> String {
    let e = |k: &str| num(v, k).map_or("-".into(), |x| format!("{x:.2e}"));
    let s = |k: &str| num(v, k).map_or("never".into(), |x| format!("{x:.2}"));
    format!(
        "| {} | {} | {} | {} | {} ({} against the level before) | {} (bound {}) | {} |",
        sc.name,
        learning.label(),
        e("mse_before"),
        s("detected_after_s"),
        s("recovered_after_s"),
        s("recovered_vs_before_s"),
        e("mse_after"),
        e("mse_after_bound"),
        v["commands_outside"],
    )
}

/// The targets a scored run misses (empty: all met): detection within 0.5 s and
/// recovery within 3 s of the change, the settled MSE from 5 s after the change within its
/// bound (2x the level before it, or with a reference 2x the larger of that and the
/// reference's), no command outside the box and no detection before the change.
fn targets_missed(v: &serde_json::Value) -> Vec<String> {
    let get = |k: &str| num(v, k).unwrap_or(f64::INFINITY);
    let checks = [
        (v["commands_outside"] == 0, "commands outside the box"),
        (
            v["score"]["detections_before"] == 0,
            "a detection before the change",
        ),
        (
            get("detected_after_s") <= 0.5,
            "detected after more than 0.5 s",
        ),
        (
            get("recovered_after_s") <= 3.0,
            "recovered after more than 3 s",
        ),
        (
            get("mse_after") <= num(v, "mse_after_bound").unwrap_or(f64::NEG_INFINITY),
            "settled MSE above its bound",
        ),
    ];
    checks
        .iter()
        .filter(|(ok, _)| !ok)
        .map(|(_, what)| what.to_string())
        .collect()
}

/// The scenario: detected, tracked again, and the plant kept inside its input box.
///
/// Scored as the README's scenario table is: against a reference run, the changed plant from
/// the start, run beside it (two pairs at once, each on its own domain), so the recovery band
/// and the settled bound are 2x the larger of the level before the change and what the
/// changed plant allows ([`rescore`]). Against the level before alone the target is not the
/// controller's to meet: the plant with 0.4 of its input gain tracks the sine with bumps of
/// up to 7x the level before at one phase of it, learned from the start or not (a run here:
/// recovered after 12.6 s against the level before, the rolling MSE back in the band at
/// 2.0 s and out again for 0.5-1 s at 5.5 and 12 s; CI failed twice on this).
///
/// Bounds: the issue's targets ([`targets_missed`]). Measured on this machine (README, "When
/// the plant changes"): see the table there; the learner before issue 11 measured recovery
/// never and 50x the level after (the table), so each bound separates them.
///
/// One rerun, only when a run misses a target *and* its loop stalled while tracking
/// (`stalls_after_change_s`, [`knr::record::scenario::STALL_PERIODS`]: the controller missed
/// ticks or the plant's samples had a hole; the machine's, not the plant's). A stall of
/// 0.1-0.2 s on this 2-core VM kicks the plant off the reference wherever it falls, and a
/// kick after the recovery reads as a late one (measured with a busy loop on one core: back in
/// the band 1.5 s after the change, a stall 14.7 s after it, "recovered after 16 s"). The
/// rerun must meet every target; a miss without a stall fails at once.
#[test]
fn a_van_der_pol_input_gain_drop_is_detected_and_tracked_again() {
    require_isolation();
    let dir = tempfile::tempdir().unwrap();
    let sc = SCENARIOS[0];
    for attempt in 0..2u16 {
        let out = dir.path().join(format!("run{attempt}"));
        let runs = [
            (sc, Learning::Adaptive, None),
            (sc, Learning::Reference, None),
        ];
        let both = run_batch(&runs, 110 + 2 * attempt, &out);
        let v = &rescore(&both[0], &out.join(format!("{}_0", sc.example)), &both[1]);
        eprintln!("{}\n{v}", row(&sc, Learning::Adaptive, v));
        eprintln!("{}", row(&sc, Learning::Reference, &both[1]));
        let missed = targets_missed(v);
        if missed.is_empty() {
            return;
        }
        let tracked_from = num_at(v, "track_start") - num_at(v, "change_t");
        let stalls: Vec<f64> = v["stalls_after_change_s"]
            .as_array()
            .map(|a| a.iter().filter_map(|t| t.as_f64()).collect())
            .unwrap_or_default();
        let stalls: Vec<f64> = stalls.into_iter().filter(|t| *t >= tracked_from).collect();
        assert!(
            attempt == 0 && !stalls.is_empty(),
            "missed {missed:?} (loop stalls while tracking, s after the change: {stalls:?}): {v}"
        );
        eprintln!(
            "missed {missed:?} with the loop stalled at {stalls:?} s after the change; once more"
        );
    }
}

/// The scenario.json `v` of the run in `dir`, scored again from its recording against the
/// reference run's levels (`reference`, its scenario.json), as `knr demo --reference` does.
fn rescore(v: &serde_json::Value, dir: &Path, reference: &serde_json::Value) -> serde_json::Value {
    use knr::scenario::{score, Reference, ScoreWindows};
    let level = |k: &str| {
        reference["score"][k]
            .as_f64()
            .unwrap_or_else(|| panic!("reference run: no score.{k}: {reference}"))
    };
    let r = Reference {
        mse_after: level("mse_after"),
        rolling_level_after: level("rolling_level_after"),
    };
    let cfg = knr::config::Config::load(&dir.join("config.yaml")).unwrap();
    let bag = knr::record::Bag::open(&dir.join("run.mcap")).unwrap();
    let series = knr::record::scenario::series(&bag, &cfg).unwrap();
    let (change_t, track_start) = (num_at(v, "change_t"), num_at(v, "track_start"));
    let w = ScoreWindows {
        reference: Some(r),
        ..ScoreWindows::new(change_t, track_start + cfg.controller.settle_s)
    };
    let mut out = v.clone();
    out["score"] = serde_json::to_value(score(&series.errors, &series.detections, &w)).unwrap();
    out["reference"] = serde_json::to_value(r).unwrap();
    out
}

fn num_at(v: &serde_json::Value, key: &str) -> f64 {
    v[key].as_f64().unwrap_or_else(|| panic!("no {key} in {v}"))
}

/// The scenario table of the README: every scenario's reference run (the changed plant from
/// the start; three at a time), then the scenario with the recursive learner, frozen learning
/// and the window refit, scored against it (three runs at once, one scenario per batch).
/// `KNR_SCENARIOS=TEXT` runs only the scenarios whose name contains TEXT (e.g. `crane`).
#[test]
#[ignore = "about 11 minutes; run for the README's scenario table"]
fn scenario_table() {
    require_isolation();
    let dir = tempfile::tempdir().unwrap();
    let only = std::env::var("KNR_SCENARIOS").unwrap_or_default();
    let chosen: Vec<Scenario> = SCENARIOS
        .into_iter()
        .filter(|sc| sc.name.contains(only.as_str()))
        .collect();
    let mut rows = Vec::new();
    let mut refs = Vec::new();
    for (k, batch) in chosen.chunks(3).enumerate() {
        let runs: Vec<Run> = batch
            .iter()
            .map(|sc| (*sc, Learning::Reference, None))
            .collect();
        let at = dir.path().join(format!("r{k}"));
        let out = run_batch(&runs, 120 + 3 * k as u16, &at);
        for (i, ((sc, l, _), v)) in runs.iter().zip(&out).enumerate() {
            rows.push(row(sc, *l, v));
            refs.push(at.join(format!("{}_{i}", sc.example)));
        }
    }
    for (i, (sc, r)) in chosen.iter().zip(&refs).enumerate() {
        let runs: Vec<Run> = [Learning::Adaptive, Learning::Frozen, Learning::Window]
            .into_iter()
            .map(|l| (*sc, l, Some(r.as_path())))
            .collect();
        let out = run_batch(&runs, 140 + 3 * i as u16, &dir.path().join(format!("s{i}")));
        for ((sc, l, _), v) in runs.iter().zip(&out) {
            rows.push(row(sc, *l, v));
        }
    }
    println!("| scenario | learning | settled MSE before | detected after (s) | recovered after (s) | settled MSE from 5 s after | commands outside the box |");
    println!("|---|---|---|---|---|---|---|");
    for r in rows {
        println!("{r}");
    }
}

/// Seconds the controller runs for `track_s` of tracking after exploring (`knr controller
/// --track-duration` ends it; this is the cap).
fn cap(track_s: f64) -> f64 {
    track_s + 90.0
}

/// Start a plant + controller pair of `example` on `domain` that tracks for `track_s`, with
/// `--ros-args` overrides `params` (to both nodes); returns them and the summary path.
fn pair(
    example: &str,
    domain: u16,
    track_s: f64,
    params: &[String],
    dir: &Path,
) -> (Node, Node, std::path::PathBuf) {
    let cfg = write(
        dir,
        &format!("{example}_{domain}.yaml"),
        &config_text(example),
    );
    let stem = format!("{example}_{domain}");
    let ros: Vec<&str> = std::iter::once("--ros-args")
        .chain(params.iter().flat_map(|p| ["-p", p.as_str()]))
        .collect();
    let ros = if params.is_empty() { vec![] } else { ros };
    let plant = Node::spawn(
        "knr plant",
        domain,
        Command::new(KNR)
            .args(["plant", "--config"])
            .arg(&cfg)
            .args(["--duration", &(cap(track_s) + 5.0).to_string()])
            .args(&ros),
        &dir.join(format!("{stem}.plant.log")),
    );
    let summary = dir.join(format!("{stem}.summary.json"));
    let mut extra = vec!["--track-duration".to_string(), track_s.to_string()];
    extra.extend(ros.iter().map(|s| s.to_string()));
    let extra: Vec<&str> = extra.iter().map(String::as_str).collect();
    let ctl = controller_with(
        domain,
        &cfg,
        cap(track_s),
        &summary,
        &extra,
        &dir.join(format!("{stem}.controller.log")),
    );
    (plant, ctl, summary)
}

/// Wait for the pairs; their summaries.
fn finish(pairs: Vec<(Node, Node, std::path::PathBuf)>, track_s: &[f64]) -> Vec<serde_json::Value> {
    pairs
        .into_iter()
        .zip(track_s)
        .map(|((plant, ctl, summary_path), &t)| {
            let ok = ctl.wait(Duration::from_secs_f64(cap(t) + 60.0));
            plant.terminate();
            assert!(ok, "controller failed ({})", summary_path.display());
            summary(&summary_path)
        })
        .collect()
}

const EXAMPLES: [&str; 3] = ["van_der_pol", "overhead_crane", "diff_drive"];

/// No false alarm: 120 s of tracking each shipped example with an unchanged plant gives no
/// detection; prints the settled MSE beside the dds e2e table's figures.
#[test]
#[ignore = "about 4 minutes; run for the README's no-false-alarm figures"]
fn unchanged_plants_raise_no_alarm() {
    require_isolation();
    let dir = tempfile::tempdir().unwrap();
    let pairs: Vec<_> = EXAMPLES
        .iter()
        .enumerate()
        .map(|(i, e)| pair(e, 140 + i as u16, 120.0, &[], dir.path()))
        .collect();
    let out = finish(pairs, &[120.0; 3]);
    let mut failures = Vec::new();
    for (e, s) in EXAMPLES.iter().zip(&out) {
        println!(
            "| {e} | {} | {:.3e} | {} |",
            s["details"]["track_s"],
            f(s, "tracking_mse_settled"),
            s["changes_detected"]
        );
        if s["changes_detected"] != 0 {
            failures.push(format!("{e}: {} detections", s["changes_detected"]));
        }
    }
    assert!(failures.is_empty(), "{failures:?}");
}

/// Online beats offline: 8 seeds of each example (exploration `koopman.seed`; four pairs of
/// one example at a time), each online settled MSE against the offline KNR mean of `knr sim`
/// over the same tracking window. Prints the spread. Van der Pol, the one shipped example that
/// explores freely (random input steps from wherever the plant is), runs a second time with
/// the paper's identification protocol (`koopman.explore_mode:=trials`, as offline and as the
/// other two examples): that row is not asserted, it tells the exploration from the learner.
#[test]
#[ignore = "about 12 minutes; run for the README's seed spread"]
fn seed_spread() {
    require_isolation();
    let dir = tempfile::tempdir().unwrap();
    let windows: [(&str, f64, &[&str]); 4] = [
        ("van_der_pol", 20.0, &[]),
        ("overhead_crane", 50.0, &[]),
        ("diff_drive", 130.6637, &[]),
        ("van_der_pol", 20.0, &["koopman.explore_mode:=trials"]),
    ];
    let mut offline = Vec::new();
    for (example, tf, _) in windows {
        offline.push(f(&offline_knr(dir.path(), example, tf), "mse_settled"));
    }
    // four pairs of one example at once: 8 seeds in two batches per example
    let mut online: Vec<Vec<f64>> = vec![Vec::new(); windows.len()];
    for (i, (e, t, extra)) in windows.iter().enumerate() {
        for batch in [1..=4u16, 5..=8u16] {
            let pairs: Vec<_> = batch
                .clone()
                .map(|seed| {
                    let mut params = vec![
                        format!("koopman.seed:={seed}"),
                        format!("plant.noise_seed:={seed}"),
                    ];
                    params.extend(extra.iter().map(|p| p.to_string()));
                    pair(e, 150 + 10 * i as u16 + seed, *t, &params, dir.path())
                })
                .collect();
            for s in finish(pairs, &[*t; 4]) {
                online[i].push(f(&s, "tracking_mse_settled"));
            }
        }
    }
    let mut failures = Vec::new();
    for (i, (e, _, extra)) in windows.iter().enumerate() {
        let v = &online[i];
        let (lo, hi) = v
            .iter()
            .fold((f64::INFINITY, 0.0f64), |(a, b), &x| (a.min(x), b.max(x)));
        let above = v.iter().filter(|&&x| x.is_nan() || x > offline[i]).count();
        println!(
            "| {e} {extra:?} | {:.2e} | {lo:.2e} | {hi:.2e} | {above} of 8 | {v:?} |",
            offline[i]
        );
        if above > 0 && extra.is_empty() {
            failures.push(format!(
                "{e}: {above} of 8 seeds above the offline {:.2e}",
                offline[i]
            ));
        }
    }
    assert!(failures.is_empty(), "{failures:?}");
}
