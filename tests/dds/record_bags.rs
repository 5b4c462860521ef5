//! Recordings (`--record`, `knr demo`'s `run.mcap`) checked with readers we did not write: the
//! `mcap` Python package validates the file (summary, indexes, CRCs) and `rosbags` lists and
//! deserializes every message (tests/peers/check_bag.py). Kill tests for SIGINT and SIGKILL;
//! `knr identify` against the model the controller ended with, and a warm start from it;
//! `knr plot` for each example. All DDS runs inside the private network namespace.

use crate::common::*;
use serde_json::Value;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

pub(crate) fn check_bag(bag: &Path, truncated: bool) -> Value {
    let mut c = Command::new("python3");
    c.arg(root().join("tests/peers/check_bag.py")).arg(bag);
    if truncated {
        c.arg("--truncated");
    }
    let out = c.output().expect("python3");
    assert!(
        out.status.success(),
        "check_bag.py failed on {}: {}",
        bag.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

/// `knr identify BAG --config CFG -o MODEL`: the JSON report.
fn identify(bag: &Path, cfg: &Path, model: &Path) -> (Value, String) {
    let out = knr(&[
        "identify",
        bag.to_str().unwrap(),
        "--config",
        cfg.to_str().unwrap(),
        "-o",
        model.to_str().unwrap(),
    ]);
    (serde_json::from_str(&out).unwrap(), out)
}

fn knr(args: &[&str]) -> String {
    let out = Command::new(KNR).args(args).output().unwrap();
    assert!(
        out.status.success(),
        "knr {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

const TYPES: [(&str, &str); 7] = [
    ("/knr/state", "std_msgs/msg/Float64MultiArray"),
    ("/knr/reference", "std_msgs/msg/Float64MultiArray"),
    ("/knr/command", "std_msgs/msg/Float64MultiArray"),
    ("/knr/status", "knr_msgs/msg/ControllerStatus"),
    ("/knr/model", "knr_msgs/msg/KoopmanModel"),
    ("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray"),
    ("/knr/true_state", "std_msgs/msg/Float64MultiArray"),
];

/// The recording holds every channel with its type, every message decodes, and the counts are
/// what the controller says it published.
fn check_demo_bag(dir: &Path, example: &str) {
    let bag = dir.join("run.mcap");
    let v = check_bag(&bag, false);
    let s = summary(&dir.join("summary.json"));
    let rb = &v["rosbags"];
    for (topic, ty) in TYPES {
        assert_eq!(rb[topic]["type"], ty, "{example}: {topic}");
    }
    assert_eq!(rb.as_object().unwrap().len(), 7, "{example}: {rb}");
    let pubd = &s["details"]["published"];
    for (topic, key) in [
        ("/knr/command", "command"),
        ("/knr/status", "status"),
        ("/knr/model", "model"),
        ("/diagnostics", "diagnostics"),
    ] {
        assert_eq!(
            rb[topic]["count"], pubd[key],
            "{example}: {topic} in the bag vs published"
        );
        assert!(
            rb[topic]["own_definition_ok"].as_bool().unwrap_or(false) || rb[topic]["count"] == 0
        );
    }
    let rec = &s["details"]["recording"];
    assert_eq!(rec["dropped"], 0, "{example}: {rec}");
    assert_eq!(rec["error"], Value::Null);
    for (topic, _) in TYPES {
        assert_eq!(
            rec["messages"][topic], rb[topic]["count"],
            "{example}: {topic}"
        );
    }
    // states arrive at the plant's rate from the first one on (best-effort reader: a few may
    // be missed)
    let states = rb["/knr/state"]["count"].as_u64().unwrap();
    let b = knr::record::Bag::open(&bag).unwrap();
    let times: Vec<u64> = b
        .on(b.channel("/knr/state").unwrap())
        .iter()
        .map(|m| m.log_time)
        .collect();
    let span = (times[times.len() - 1] - times[0]) as f64 * 1e-9;
    // (the shipped examples' plants publish at the controller's rate)
    let rate = f(&s["details"], "rate_hz");
    assert!(
        states as f64 > 0.9 * rate * span,
        "{example}: {states} states in {span} s at {rate} Hz"
    );
    let m = &v["mcap"]["summary"];
    assert_eq!(m["chunk_count"], m["chunk_indexes"]);
    eprintln!(
        "{example}: {} messages in {} chunks; state {states}, command {}, status {}, model {}, diagnostics {}; settled MSE {}",
        m["message_count"],
        m["chunk_count"],
        rb["/knr/command"]["count"],
        rb["/knr/status"]["count"],
        rb["/knr/model"]["count"],
        rb["/diagnostics"]["count"],
        s["tracking_mse_settled"]
    );
}

fn demo(dir: &Path, example: &str, duration: f64, domain: u16, extra: &[&str]) -> String {
    std::fs::create_dir_all(dir).unwrap();
    let log = dir.join("demo.log");
    let f = std::fs::File::create(&log).unwrap();
    let st = Command::new(KNR)
        .args([
            "demo",
            example,
            "--duration",
            &duration.to_string(),
            "--out",
        ])
        .arg(dir)
        .args(extra)
        .env("ROS_DOMAIN_ID", domain.to_string())
        .stdout(f.try_clone().unwrap())
        .stderr(f)
        .status()
        .unwrap();
    assert!(st.success(), "knr demo {example}: {}", tail(&log));
    std::fs::read_to_string(&log).unwrap()
}

#[test]
fn demo_recordings_of_each_example_read_in_rosbags_and_mcap_and_plot() {
    require_isolation();
    require_cyclonedds();
    let base = tempfile::tempdir().unwrap();
    // the trials examples explore about 25 s; 40 s leaves 15 s of tracking
    for (i, (example, dur)) in [
        ("van_der_pol", 30.0),
        ("overhead_crane", 40.0),
        ("diff_drive", 40.0),
    ]
    .into_iter()
    .enumerate()
    {
        let dir = base.path().join(example);
        // one with the live view on beside the recording: the demo says where to connect
        let live = ["--foxglove=127.0.0.1:0"];
        let extra: &[&str] = if i == 0 { &live } else { &[] };
        let said = demo(&dir, example, dur, 110 + i as u16, extra);
        if i == 0 {
            assert!(said.contains("watch it live in Foxglove"), "{said}");
            assert!(
                said.contains("live view (Foxglove) at ws://127.0.0.1:"),
                "{said}"
            );
        }
        check_demo_bag(&dir, example);
        let png = dir.join("again.png");
        let out = knr(&[
            "plot",
            dir.join("run.mcap").to_str().unwrap(),
            "-o",
            png.to_str().unwrap(),
        ]);
        assert!(out.contains("status samples"), "{out}");
        for p in [&png, &dir.join("tracking.png")] {
            let len = std::fs::metadata(p).unwrap().len();
            assert!(len > 20_000, "{}: {len} bytes", p.display());
        }
        if let Ok(keep) = std::env::var("KNR_KEEP_PLOTS") {
            let _ = std::fs::create_dir_all(&keep);
            let _ = std::fs::copy(&png, Path::new(&keep).join(format!("{example}.png")));
        }
    }
}

/// Plant and controller (real time) with the controller recording; returns the controller.
/// Read a recording while it is written until `topic` has `n` messages on disk (in complete
/// chunks); returns how many it had (60 s at most).
fn on_disk(bag: &Path, topic: &str, n: usize) -> u64 {
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        std::thread::sleep(Duration::from_millis(200));
        let b = std::fs::read(bag)
            .ok()
            .and_then(|bytes| knr::record::Bag::from_bytes("recording", &bytes).ok());
        let k = b
            .as_ref()
            .map_or(0, |b| b.channel(topic).map_or(0, |ch| b.on(ch).len()));
        if k >= n {
            return k as u64;
        }
        assert!(
            Instant::now() < deadline,
            "{k} {topic} messages on disk after 60 s"
        );
    }
}

fn recording_pair(dir: &Path, domain: u16, tag: &str) -> (Node, Node) {
    let cfg = write(dir, "vdp.yaml", &config_text("van_der_pol"));
    let plant = Node::plant(domain, &cfg, 60.0, &dir.join(format!("{tag}.plant.log")));
    let bag = dir.join(format!("{tag}.mcap"));
    let ctl = controller_with(
        domain,
        &cfg,
        60.0,
        &dir.join(format!("{tag}.json")),
        &["--record", bag.to_str().unwrap()],
        &dir.join(format!("{tag}.ctl.log")),
    );
    (plant, ctl)
}

#[test]
fn sigint_finishes_the_file_and_sigkill_leaves_every_flushed_chunk() {
    require_isolation();
    require_cyclonedds();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();

    // SIGINT: a complete, valid file whose counts are the published ones
    let (plant, ctl) = recording_pair(d, 113, "int");
    let seen = on_disk(&d.join("int.mcap"), "/knr/state", 500);
    let _ = Command::new("kill")
        .args(["-INT", &ctl.child.id().to_string()])
        .status();
    assert!(
        ctl.wait(Duration::from_secs(10)),
        "{}",
        tail(&d.join("int.ctl.log"))
    );
    plant.terminate();
    let v = check_bag(&d.join("int.mcap"), false);
    let s = summary(&d.join("int.json"));
    let rb = &v["rosbags"];
    assert_eq!(
        rb["/knr/command"]["count"],
        s["details"]["published"]["command"]
    );
    assert_eq!(
        rb["/knr/status"]["count"],
        s["details"]["published"]["status"]
    );
    assert!(rb["/knr/state"]["count"].as_u64().unwrap() >= seen, "{rb}");
    eprintln!(
        "SIGINT after {seen} states on disk: valid file, {} messages, {} chunks",
        v["mcap"]["summary"]["message_count"], v["mcap"]["summary"]["chunk_count"]
    );

    // SIGKILL: no summary, but every chunk flushed so far is there, with no gap in any
    // channel's sequence numbers. The file is read while the node runs until it holds 5 s of
    // status messages; whatever was on disk then must still be there after the kill.
    let (plant, ctl) = recording_pair(d, 114, "kill");
    let bag = d.join("kill.mcap");
    let seen = on_disk(&bag, "/knr/status", 500);
    let mut child = ctl.child;
    let _ = Command::new("kill")
        .args(["-9", &child.id().to_string()])
        .status();
    let t_kill = std::time::SystemTime::now();
    let exit = child.wait().unwrap();
    assert!(!exit.success(), "killed: {exit:?}");
    plant.terminate();
    let r = check_bag(&bag, true);
    let chunks = r["chunks"].as_u64().unwrap();
    let status = r["messages"]["/knr/status"].as_u64().unwrap();
    assert!(
        status >= seen,
        "{status} status messages after the kill, {seen} before: {r}"
    );
    assert!(chunks >= 5, "{r}");
    for (topic, gap) in r["sequence_gaps"].as_object().unwrap() {
        assert_eq!(gap, &Value::Bool(false), "{topic}: {r}");
    }
    // our reader recovers the same messages
    let png = d.join("kill.png");
    let out = knr(&["plot", bag.to_str().unwrap(), "-o", png.to_str().unwrap()]);
    assert!(
        out.contains(&format!("({status} status samples")),
        "ours: {out}; mcap: {r}"
    );
    // what was lost: the time since the last flush (reported, not a test of the clock)
    let kill_ns = t_kill
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos() as f64;
    let lost_s = (kill_ns - r["last_log_time"].as_f64().unwrap()) * 1e-9;
    eprintln!(
        "SIGKILL: {seen} status messages on disk before, {status} after; {chunks} complete chunks; the last {lost_s:.2} s lost"
    );

    // split every 2 s of log time (as `ros2 bag record --max-bag-duration 2`): complete files
    // whose counts add up to what was published
    let cfg = d.join("vdp.yaml");
    let plant = Node::plant(118, &cfg, 60.0, &d.join("split.plant.log"));
    let bag = d.join("split.mcap");
    let ctl = controller_with(
        118,
        &cfg,
        8.0,
        &d.join("split.json"),
        &["--record", bag.to_str().unwrap(), "--record-split-s", "2"],
        &d.join("split.ctl.log"),
    );
    assert!(
        ctl.wait(Duration::from_secs(30)),
        "{}",
        tail(&d.join("split.ctl.log"))
    );
    plant.terminate();
    let s = summary(&d.join("split.json"));
    let files: Vec<String> = s["details"]["recording"]["files"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f.as_str().unwrap().to_string())
        .collect();
    // the files follow the messages' log times: a file spans less than 2 s of them, the next
    // starts 2 s after the first message of the one before (so 8 s make 4 or 5 files, however
    // the writer thread was scheduled)
    let spans: Vec<(u64, u64)> = files
        .iter()
        .map(|f| {
            let b = knr::record::Bag::open(Path::new(f)).unwrap();
            let t = b.messages.iter().map(|m| m.log_time);
            (t.clone().min().unwrap(), t.max().unwrap())
        })
        .collect();
    let s_ = |ns: u64| ns as f64 * 1e-9;
    for (i, (a, b)) in spans.iter().enumerate() {
        // (0.1 s: a message's log time can be a little older than the one queued before it)
        assert!(
            s_(b - a) < 2.0 + 0.1,
            "file {i} spans {} s: {spans:?}",
            s_(b - a)
        );
        if i > 0 {
            let gap = s_(a.saturating_sub(spans[i - 1].0));
            assert!(
                gap >= 2.0 - 0.1,
                "file {i} starts {gap} s after file {}: {spans:?}",
                i - 1
            );
        }
    }
    let total = s_(spans.last().unwrap().1 - spans[0].0);
    assert!(
        files.len() as f64 >= total / 2.0,
        "{} files for {total} s",
        files.len()
    );
    assert!(files.len() >= 3, "{total} s recorded: {files:?}");
    let mut commands = 0;
    for (i, f) in files.iter().enumerate() {
        assert!(f.ends_with(&format!("split_{i}.mcap")), "{files:?}");
        let v = check_bag(Path::new(f), false);
        commands += v["rosbags"]["/knr/command"]["count"].as_u64().unwrap();
    }
    assert_eq!(
        commands,
        s["details"]["published"]["command"].as_u64().unwrap()
    );
    let png = d.join("split.png");
    let mut args = vec!["plot".to_string()];
    args.extend(files.iter().cloned());
    args.extend(["-o".to_string(), png.to_str().unwrap().to_string()]);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let out = knr(&args);
    let status = s["details"]["published"]["status"].as_u64().unwrap();
    assert!(out.contains(&format!("({status} status samples")), "{out}");
    eprintln!(
        "split every 2 s: {} files, {commands} commands in all",
        files.len()
    );
}

/// A deterministic run: plant and controller in lockstep on simulated time, with the batch
/// learner: `knr identify` redoes the batch refit from the recording, which the recursive
/// learner's models (a forgetting estimate over every pair since the start) are not.
fn lockstep(dir: &Path, domain: u16, tag: &str, duration: f64, extra: &[&str]) -> Value {
    let cfg = write(dir, "vdp.yaml", &config_text("van_der_pol"));
    let plant = Node::spawn(
        "knr plant",
        domain,
        Command::new(KNR)
            .args([
                "plant",
                "--clock",
                "--lockstep",
                "--speed",
                "20",
                "--duration",
                &(duration + 10.0).to_string(),
                "--config",
            ])
            .arg(&cfg),
        &dir.join(format!("{tag}.plant.log")),
    );
    let summary_path = dir.join(format!("{tag}.json"));
    let bag = dir.join(format!("{tag}.mcap"));
    let mut args = vec!["--record", bag.to_str().unwrap()];
    args.extend_from_slice(extra);
    args.extend_from_slice(&[
        "--ros-args",
        "-p",
        "use_sim_time:=true",
        "-p",
        "controller.trigger:=state",
        "-p",
        "koopman.fit_inline:=true",
        "-p",
        "koopman.learner:=batch",
    ]);
    let ctl = controller_with(
        domain,
        &cfg,
        duration,
        &summary_path,
        &args,
        &dir.join(format!("{tag}.ctl.log")),
    );
    assert!(
        ctl.wait(Duration::from_secs(120)),
        "{}",
        tail(&dir.join(format!("{tag}.ctl.log")))
    );
    plant.terminate();
    summary(&summary_path)
}

#[test]
fn identify_reproduces_the_last_model_and_a_warm_start_tracks_at_once() {
    require_isolation();
    require_cyclonedds();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let s1 = lockstep(d, 115, "first", 35.0, &[]);
    // (a starved writer would drop, and then the models could not agree: say so first)
    assert_eq!(
        s1["details"]["recording"]["dropped"], 0,
        "{}",
        s1["details"]
    );
    let bag = d.join("first.mcap");
    let model = d.join("model.yaml");
    let cfg = d.join("vdp.yaml");
    let (rep, out) = identify(&bag, &cfg, &model);
    let c = &rep["comparison"];
    eprintln!("identify: {out}");
    assert_eq!(rep["data"], "last");
    assert_eq!(c["version"], s1["details"]["model_version"]);
    // the same model: matrices, horizon predictions and their input derivatives. Measured
    // (lockstep, deterministic) A 9.6e-5, B 2.9e-4, g 3.3e-5, dg/du 5.5e-6; each bound 10x
    // that (the old 1e-2..5e-2 sat 100-1800x above and passed pairings that differ from the
    // controller's)
    for (key, tol) in [
        ("a_rel_diff", 1e-3),
        ("b_rel_diff", 3e-3),
        ("g_rel_diff", 3.3e-4),
        ("jac_rel_diff", 5.5e-5),
    ] {
        let v = c[key].as_f64().unwrap();
        assert!(v < tol, "{key} = {v}: {c}");
    }
    assert!(c["samples"].as_u64().unwrap() > 500, "{c}");

    // on ROS time every header is stamped with ROS time (the /clock of its tick), which is also
    // the message's log time, as rclcpp's node clock would stamp it
    let b = knr::record::Bag::open(&bag).unwrap();
    let ns = |t: &knr::ros::msgs::Time| t.sec as u64 * 1_000_000_000 + t.nanosec as u64;
    let mut n = 0;
    for topic in ["/knr/status", "/knr/model", "/diagnostics"] {
        let ch = b.channel(topic).unwrap();
        for m in b.on(ch) {
            let stamp = match topic {
                "/knr/status" => ns(&b
                    .decode::<knr::ros::msgs::ControllerStatus>(m)
                    .unwrap()
                    .header
                    .stamp),
                "/knr/model" => ns(&b
                    .decode::<knr::ros::msgs::KoopmanModelMsg>(m)
                    .unwrap()
                    .header
                    .stamp),
                _ => ns(&b
                    .decode::<knr::ros::msgs::DiagnosticArray>(m)
                    .unwrap()
                    .header
                    .stamp),
            };
            assert_eq!(stamp, m.log_time, "{topic} #{}", m.sequence);
            assert!(
                stamp < 60_000_000_000,
                "{topic}: {stamp} ns is not ROS time of a 35 s run"
            );
            n += 1;
        }
    }
    assert!(n > 1000, "{n} stamped messages");

    // warm start: no exploration, tracking from the first tick
    let s2 = lockstep(d, 116, "warm", 20.0, &["--model", model.to_str().unwrap()]);
    let explore = s2["explore_s"].as_f64().unwrap_or(0.0);
    assert!(explore < 1e-9, "explore_s {explore}");
    let v = check_bag(&d.join("warm.mcap"), false);
    assert_eq!(v["samples"]["/knr/status"]["phase"], 1, "{}", v["samples"]);
    let (m1, m2) = (f(&s1, "tracking_mse"), f(&s2, "tracking_mse"));
    let (q1, q2) = (
        f(&s1, "tracking_mse_settled"),
        f(&s2, "tracking_mse_settled"),
    );
    eprintln!(
        "tracking MSE: first run {m1:.3e} (settled {q1:.3e}, {} s tracked), warm start {m2:.3e} (settled {q2:.3e}, {} s tracked)",
        s1["details"]["track_s"], s2["details"]["track_s"]
    );
    assert!(m2 <= 2.0 * m1, "warm {m2} vs first {m1}");
    assert!(q2 <= 2.0 * q1, "warm settled {q2} vs first {q1}");
}

#[test]
fn a_plant_side_recording_identifies_and_plots() {
    require_isolation();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let cfg = write(d, "vdp.yaml", &config_text("van_der_pol"));
    let bag = d.join("plant.mcap");
    let plant = Node::spawn(
        "knr plant",
        117,
        Command::new(KNR)
            .args(["plant", "--duration", "40", "--record"])
            .arg(&bag)
            .arg("--config")
            .arg(&cfg),
        &d.join("plant.log"),
    );
    let ctl = Node::controller(117, &cfg, 25.0, &d.join("s.json"), &d.join("ctl.log"));
    assert!(
        ctl.wait(Duration::from_secs(60)),
        "{}",
        tail(&d.join("ctl.log"))
    );
    plant.terminate();
    let v = check_bag(&bag, false);
    // state, command, true_state and /parameter_events (the plant announces its parameters)
    assert_eq!(v["rosbags"].as_object().unwrap().len(), 4, "{v}");
    // no status channel: every sample, commands at the plant's receive time
    let (rep, _) = identify(&bag, &cfg, &d.join("m.yaml"));
    assert_eq!(rep["data"], "all");
    assert!(rep["pairs"].as_u64().unwrap() > 2000, "{rep}");
    let rms = rep["one_step_state_rms"].as_f64().unwrap();
    assert!(rms < 1e-2, "{rep}");
    let png = d.join("p.png");
    let out = knr(&["plot", bag.to_str().unwrap(), "-o", png.to_str().unwrap()]);
    assert!(out.contains("state samples"), "{out}");
    assert!(std::fs::metadata(&png).unwrap().len() > 20_000);

    // the same messages in a rosbag2 bag written by rosbags (a writer we did not write; its
    // publish time is the log time): identify reads it and finds the same data
    let out = Command::new("python3")
        .arg(root().join("tests/peers/check_bag.py"))
        .arg(&bag)
        .arg("--rewrite")
        .arg(d.join("copy"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let w: Value = serde_json::from_slice(&out.stdout).unwrap();
    let copy = w["path"].as_str().unwrap();
    let (rep2, _) = identify(Path::new(copy), &cfg, &d.join("m2.yaml"));
    let (p1, p2) = (
        rep["pairs"].as_f64().unwrap(),
        rep2["pairs"].as_f64().unwrap(),
    );
    assert!((p1 - p2).abs() <= 0.01 * p1, "{p1} vs {p2} pairs");
    let rms2 = rep2["one_step_state_rms"].as_f64().unwrap();
    eprintln!(
        "plant-side bag: {p1} pairs, one-step RMS {rms:.3e}; rosbags copy: {p2} pairs, {rms2:.3e}"
    );
    assert!(rms2 < 2.0 * rms && rms < 2.0 * rms2, "{rms} vs {rms2}");
}

/// `--record DIR` (no `.mcap`): a rosbag2 directory, `metadata.yaml` beside `DIR_0.mcap`,
/// `DIR_1.mcap`, ... as `ros2 bag record -o DIR -s mcap` writes it (split here every 8 s).
/// rosbags opens it as one bag, `rosbags-convert` turns it into SQLite3 and back with every
/// message unchanged, and `knr identify` / `knr plot` read the directory.
#[test]
fn record_dir_is_a_rosbag2_directory_that_round_trips_through_rosbags_convert() {
    require_isolation();
    require_cyclonedds();
    let dir = tempfile::tempdir().unwrap();
    let domain = 93;
    let cfg = write(dir.path(), "vdp.yaml", &config_text("van_der_pol"));
    let bag = dir.path().join("run");
    let plant = Node::plant(domain, &cfg, 30.0, &dir.path().join("plant.log"));
    let ctl = controller_with(
        domain,
        &cfg,
        26.0,
        &dir.path().join("summary.json"),
        &["--record", bag.to_str().unwrap(), "--record-split-s", "8"],
        &dir.path().join("ctl.log"),
    );
    assert!(
        ctl.wait(Duration::from_secs(60)),
        "{}",
        tail(&dir.path().join("ctl.log"))
    );
    plant.terminate();
    let meta = std::fs::read_to_string(bag.join("metadata.yaml")).expect("metadata.yaml");
    let files: Vec<String> = std::fs::read_dir(&bag)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".mcap"))
        .collect();
    assert!(files.len() >= 3, "{files:?}");
    for i in 0..files.len() {
        let f = format!("run_{i}.mcap");
        assert!(
            files.contains(&f) && meta.contains(&format!("- {f}")),
            "{f}: {meta}"
        );
    }
    let s = summary(&dir.path().join("summary.json"));
    let per_topic = s["details"]["recording"]["messages"].as_object().unwrap();
    let recorded: u64 = per_topic.values().map(|v| v.as_u64().unwrap()).sum();
    // every topic that got messages (no reference was sent)
    let topics = per_topic.values().filter(|v| v.as_u64() > Some(0)).count();
    assert!(
        meta.contains(&format!("  message_count: {recorded}\n")),
        "{meta}"
    );
    let out = Command::new("python3")
        .arg(root().join("tests/peers/bag_roundtrip.py"))
        .arg(&bag)
        .arg(dir.path())
        .arg(root().join("msg"))
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    eprintln!(
        "rosbags-convert round trip: {text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success());
    let v: Value = serde_json::from_str(text.trim()).unwrap();
    assert_eq!(v["messages"].as_u64().unwrap(), recorded);
    assert_eq!(v["topics"].as_object().unwrap().len(), topics, "{v}");
    assert!(topics >= 6, "{v}");
    // knr's readers take the directory
    let model = dir.path().join("model.yaml");
    let (report, _) = identify(&bag, &cfg, &model);
    assert!(report["pairs"].as_u64().unwrap_or(0) > 1000, "{report}");
    let png = dir.path().join("run.png");
    knr(&["plot", bag.to_str().unwrap(), "-o", png.to_str().unwrap()]);
    assert!(std::fs::metadata(&png).unwrap().len() > 10_000);
}
