//! Hostile traffic against a tracking loop (knr plant + knr controller, Van der Pol, explore
//! 8 s): a Cyclone DDS participant (`tests/peers/hostile_cyclone.py`) floods `state` and
//! `reference` at 10 kHz, sends 1e6-element arrays, publishes another type on both topics, a
//! NaN reference and one far outside the data; a Cyclone plant whose clock stamps states in
//! the past and the future. Each case: the controller does not panic and exits cleanly; its
//! RSS stays bounded; every command the test sees is finite and inside the input box; the
//! model buffer holds no hostile state (`/diagnostics` `buffer_state_min/max`); the case is
//! counted in `status`, `/diagnostics` and the summary; the log says it at most about once a
//! second. Runs inside the private network namespace.

use crate::common::*;
use knr::ros::msgs::{self, ControllerStatus, DiagnosticArray, Float64MultiArray};
use knr::ros::topic_name;
use ros2_client::{Context, NodeName, NodeOptions, QosProfile};
use serde_json::Value;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

/// The test's own ros2-client participant: it watches command, status and /diagnostics.
struct Watch {
    _ctx: Context,
    command: ros2_client::Subscription<Float64MultiArray>,
    status: ros2_client::Subscription<ControllerStatus>,
    diagnostics: ros2_client::Subscription<DiagnosticArray>,
}

/// What the watcher saw.
#[derive(Debug, Default)]
struct Seen {
    commands: u64,
    bad_commands: u64,
    max_rejected_in_status: u64,
    /// The last /diagnostics key-values of the controller.
    diagnostics: Vec<(String, String)>,
}

impl Watch {
    fn new(domain: u16) -> Watch {
        let ctx =
            Context::with_options(ros2_client::ContextOptions::new().domain_id(domain)).unwrap();
        let mut node = ctx
            .new_node(NodeName::new("/knr", "watch").unwrap(), NodeOptions::new())
            .unwrap();
        let qos = QosProfile::subscription_default();
        let name = |n: &str| topic_name("/knr", n).unwrap();
        let tc = node
            .create_topic(&name("command"), msgs::types::float64_multi_array(), &qos)
            .unwrap();
        let ts = node
            .create_topic(&name("status"), msgs::types::controller_status(), &qos)
            .unwrap();
        let td = node
            .create_topic(&name("/diagnostics"), msgs::types::diagnostic_array(), &qos)
            .unwrap();
        Watch {
            command: node.create_subscription(&tc, Some(qos.clone())).unwrap(),
            status: node.create_subscription(&ts, Some(qos.clone())).unwrap(),
            diagnostics: node.create_subscription(&td, Some(qos)).unwrap(),
            _ctx: ctx,
        }
    }

    fn drain(&self, seen: &mut Seen, u_box: (f64, f64)) {
        while let Ok(Some((c, _))) = self.command.take() {
            seen.commands += 1;
            let ok = c.data.len() == 1
                && c.data
                    .iter()
                    .all(|u| u.is_finite() && (u_box.0..=u_box.1).contains(u));
            seen.bad_commands += u64::from(!ok);
        }
        while let Ok(Some((s, _))) = self.status.take() {
            seen.max_rejected_in_status = seen.max_rejected_in_status.max(s.rejected_messages);
        }
        while let Ok(Some((d, _))) = self.diagnostics.take() {
            if let Some(st) = d.status.iter().find(|s| s.name.starts_with("knr: ")) {
                seen.diagnostics = st
                    .values
                    .iter()
                    .map(|kv| (kv.key.clone(), kv.value.clone()))
                    .collect();
            }
        }
    }
}

fn rss_kib(pid: u32) -> Option<u64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = s.lines().find(|l| l.starts_with("VmRSS:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

/// One case: where its plant comes from, what attacks, and what must be counted.
struct Case {
    name: &'static str,
    /// The hostile peer's arguments (none: the plant itself is the fault).
    attack: &'static [&'static str],
    /// The controller follows the reference topic (no fixed reference).
    reference_topic: bool,
    /// A Cyclone plant with a faulty clock instead of knr plant.
    stamp_faults: bool,
    /// Summary keys (`section.key`) that must be positive.
    counted: &'static [&'static str],
    /// The log line that says it (budgeted).
    says: &'static str,
    /// The tracking must stay as good as without the attack.
    tracks: bool,
}

const CASES: &[Case] = &[
    Case {
        name: "state flood, 10 kHz, second writer",
        attack: &["--case", "state_flood", "--rate", "10000"],
        reference_topic: false,
        stamp_faults: false,
        counted: &["rejected.foreign_writer"],
        says: "refused from a second writer",
        tracks: true,
    },
    Case {
        name: "reference flood, 10 kHz",
        attack: &[
            "--case",
            "reference_flood",
            "--rate",
            "10000",
            "--value",
            "0.5",
        ],
        reference_topic: true,
        stamp_faults: false,
        counted: &["inputs.reference_over_rate"],
        says: "new setpoint",
        tracks: true,
    },
    Case {
        name: "1e6-element arrays on state and reference, 20 Hz",
        attack: &["--case", "big_arrays", "--rate", "20", "--size", "1000000"],
        reference_topic: true,
        stamp_faults: false,
        counted: &["rejected.foreign_writer", "rejected.wrong_length"],
        says: "reference: expected 1 values, got 1000000",
        tracks: false,
    },
    Case {
        name: "another type (std_msgs/String) on state and reference",
        attack: &["--case", "wrong_type", "--rate", "100"],
        reference_topic: true,
        stamp_faults: false,
        // DDS matches endpoints by type name too: RustDDS never matches these writers, so
        // nothing arrives, nothing is counted or said
        counted: &[],
        says: "undecodable",
        tracks: true,
    },
    Case {
        name: "NaN reference, 100 Hz",
        attack: &["--case", "nan_reference", "--rate", "100"],
        reference_topic: true,
        stamp_faults: false,
        counted: &["rejected.non_finite"],
        says: "reference: value 0 is not finite",
        tracks: false,
    },
    Case {
        name: "reference 1e6, far outside the data, 100 Hz",
        attack: &["--case", "far_reference", "--rate", "100", "--value", "1e6"],
        reference_topic: true,
        stamp_faults: false,
        counted: &["inputs.reference_outside_data"],
        says: "lies far outside the data",
        tracks: false,
    },
    Case {
        name: "state stamps 0.3 s in the past and 10 s ahead (1 in 50 each)",
        attack: &[],
        reference_topic: false,
        stamp_faults: true,
        counted: &["rejected.out_of_order", "inputs.stamp_unusable"],
        says: "its stamp is",
        tracks: true,
    },
];

/// Run `case` on `domain`; returns the summary and prints the table row.
fn run_case(case: &Case, domain: u16, dir: &Path) -> Value {
    const RUN_S: f64 = 26.0;
    const ATTACK_AT_S: f64 = 13.0;
    const ATTACK_S: f64 = 5.0;
    let mut text = set_key(&config_text("van_der_pol"), "explore_s", "8.0");
    if case.reference_topic {
        text = drop_reference(&text);
    }
    let cfg = write(dir, &format!("vdp_{domain}.yaml"), &text);
    let tag = |s: &str| dir.join(format!("{domain}_{s}"));
    let watch = Watch::new(domain);
    let plant = if case.stamp_faults {
        let dur = (RUN_S + 5.0).to_string();
        let args = ["--rate", "100", "--duration", &dur, "--stamp-faults", "50"];
        Node::python(domain, "plant_cyclonedds.py", &args, &tag("plant.log"))
    } else {
        Node::plant(domain, &cfg, RUN_S + 5.0, &tag("plant.log"))
    };
    let summary_path = tag("summary.json");
    let mut ctl = Node::controller(domain, &cfg, RUN_S, &summary_path, &tag("ctl.log"));
    let pid = ctl.child.id();
    let u_box = (-100.0, 100.0);
    let mut seen = Seen::default();
    let t0 = Instant::now();
    let secs = |s: f64| Duration::from_secs_f64(s);
    let (mut rss_before, mut rss_peak, mut rss_after) = (0, 0, 0);
    let mut setpoint_pub = None;
    let mut attack = None;
    while t0.elapsed() < secs(RUN_S + 1.0) {
        let t = t0.elapsed().as_secs_f64();
        if case.reference_topic && setpoint_pub.is_none() && t > 1.0 {
            // the user's setpoint, 0.5, as `ros2 topic pub --once` would send it
            setpoint_pub = Some(Node::python(
                domain,
                "reference_cyclonedds.py",
                &["--values", "0.5", "--once"],
                &tag("setpoint.log"),
            ));
        }
        if attack.is_none() && t >= ATTACK_AT_S {
            rss_before = rss_kib(pid).unwrap_or(0);
            if !case.attack.is_empty() {
                let mut c = Command::new("python3");
                c.arg(root().join("tests/peers/hostile_cyclone.py"))
                    .args(case.attack)
                    .args(["--seconds", &ATTACK_S.to_string()]);
                attack = Some(Node::spawn("hostile", domain, &mut c, &tag("hostile.log")));
            } else {
                attack = None;
            }
            if case.attack.is_empty() {
                break;
            }
        }
        if attack.is_some() {
            rss_peak = rss_peak.max(rss_kib(pid).unwrap_or(0));
        }
        watch.drain(&mut seen, u_box);
        std::thread::sleep(Duration::from_millis(20));
        if attack.is_some() && t > ATTACK_AT_S + ATTACK_S + 3.0 {
            break;
        }
    }
    while ctl.child.try_wait().unwrap().is_none() {
        if let Some(r) = rss_kib(pid) {
            rss_peak = rss_peak.max(r);
            rss_after = r;
        }
        watch.drain(&mut seen, u_box);
        std::thread::sleep(Duration::from_millis(20));
    }
    watch.drain(&mut seen, u_box);
    let ok = ctl.wait(secs(10.0));
    let log = std::fs::read_to_string(tag("ctl.log")).unwrap_or_default();
    assert!(
        ok,
        "{}: the controller failed:\n{}",
        case.name,
        tail(&tag("ctl.log"))
    );
    assert!(
        !log.contains("panicked"),
        "{}: a panic:\n{}",
        case.name,
        tail(&tag("ctl.log"))
    );
    plant.terminate();
    if let Some(a) = attack {
        assert!(
            a.wait(secs(10.0)),
            "hostile peer failed:\n{}",
            tail(&tag("hostile.log"))
        );
    }
    if let Some(p) = setpoint_pub {
        p.terminate();
    }
    let hostile = std::fs::read_to_string(tag("hostile.log")).unwrap_or_default();
    let s = summary(&summary_path);
    judge(
        case,
        &s,
        &seen,
        &log,
        (rss_before, rss_peak, rss_after),
        hostile.trim(),
    );
    s
}

/// The checks of one case (see the module docs).
fn judge(case: &Case, s: &Value, seen: &Seen, log: &str, rss: (u64, u64, u64), hostile: &str) {
    let said = log.lines().filter(|l| l.contains(case.says)).count();
    let diag = |k: &str| {
        seen.diagnostics
            .iter()
            .find(|(key, _)| key == k)
            .map(|(_, v)| v.clone())
            .unwrap_or_default()
    };
    let counts: Vec<String> = case
        .counted
        .iter()
        .map(|k| {
            let (sec, key) = k.split_once('.').unwrap();
            format!("{key} {}", s[sec][key])
        })
        .collect();
    let settled = s["tracking_mse_settled"].as_f64().unwrap_or(f64::NAN);
    let growth_mib = rss.1.saturating_sub(rss.0) as f64 / 1024.0;
    let after = rss.2.saturating_sub(rss.0) as f64 / 1024.0;
    eprintln!(
        "| {} | {} | {} of {} commands bad | {} | status {} | log lines {said} | RSS {:.1} MiB, peak +{growth_mib:.1}, after +{after:.1} MiB | buffer {} .. {} | settled {settled:.2e} |",
        case.name,
        hostile,
        seen.bad_commands,
        seen.commands,
        counts.join(", "),
        seen.max_rejected_in_status,
        rss.0 as f64 / 1024.0,
        diag("buffer_state_min"),
        diag("buffer_state_max"),
    );
    assert!(
        seen.commands > 1000,
        "{}: {} commands seen",
        case.name,
        seen.commands
    );
    if case.counted.is_empty() {
        let h: Value = serde_json::from_str(hostile).unwrap();
        assert!(h["published"].as_u64().unwrap() > 0, "{hostile}");
        let matched = h["matched"].as_array().unwrap();
        assert!(
            matched.iter().all(|m| m == 0),
            "{}: matched {hostile}",
            case.name
        );
        assert_eq!(s["rejected_messages"], 0, "{}", case.name);
        assert_eq!(said, 0, "{}", case.name);
    }
    assert_eq!(
        seen.bad_commands, 0,
        "{}: commands outside the box or not finite",
        case.name
    );
    for k in case.counted {
        let (sec, key) = k.split_once('.').unwrap();
        let n = s[sec][key].as_u64().unwrap_or(0);
        assert!(n > 0, "{}: summary {k} is {n}", case.name);
        let d = diag(&format!(
            "{}{key}",
            if sec == "rejected" { "rejected_" } else { "" }
        ));
        assert!(
            d.parse::<u64>().unwrap_or(0) > 0,
            "{}: diagnostics {key} = {d:?}",
            case.name
        );
    }
    if case.counted.iter().any(|k| k.starts_with("rejected.")) {
        assert!(
            seen.max_rejected_in_status > 0,
            "{}: status counts nothing",
            case.name
        );
    }
    // the budget: the first line, then at most one a second (over a 5 s attack, or a whole
    // run of faulty stamps, whose kind is said once a minute)
    let least = usize::from(!case.counted.is_empty());
    assert!(
        (least..=9).contains(&said),
        "{}: said {said} times",
        case.name
    );
    // no hostile state reached the buffer: the plant's states stay within a few units
    for key in ["buffer_state_min", "buffer_state_max"] {
        let v = diag(key);
        let vals: Vec<f64> = v
            .trim_matches(|c| c == '[' || c == ']')
            .split(',')
            .filter_map(|x| x.trim().parse().ok())
            .collect();
        if case.name.starts_with("reference 1e6") {
            continue; // the plant really goes as far as the saturated input takes it
        }
        assert!(
            vals.len() == 2 && vals.iter().all(|x| x.abs() < 10.0),
            "{}: {key} {v}",
            case.name
        );
    }
    // bounded: a 1e6-element array is 8 MB, and what may be held of them at once is RustDDS's
    // reassembly budget per writer (32 MiB, vendor/rustdds/PATCHES.md) for state and
    // reference, the reader histories (state depth 1, reference depth 10), completed samples
    // a reliable reader holds for an earlier one (the writer's depth, 10), and a serialized
    // and a decoded copy per topic: 8 MB x 33 + 64 MiB, about 330 MiB (without the budget:
    // 1.2 GB measured) ...
    // (`after`, the last sample before the controller exits, is reported: RustDDS drops an
    // incomplete sample only after 10 s, and a gone writer's after its lease)
    assert!(
        growth_mib < 384.0,
        "{}: RSS grew {growth_mib:.1} MiB",
        case.name
    );
    if case.tracks {
        // as the bad-state test: 1e-6 on a loaded 2-core VM (measured ~1e-8 undisturbed)
        assert!(
            settled <= 1e-6,
            "{}: tracking suffered: {settled:e}",
            case.name
        );
    }
    assert_eq!(s["state_timeouts"], 0, "{}", case.name);
}

#[test]
fn hostile_traffic_is_refused_counted_and_the_loop_keeps_its_box() {
    require_isolation();
    require_cyclonedds();
    let dir = tempfile::tempdir().unwrap();
    eprintln!("| case | hostile peer | commands | counted (summary) | status rejected | log | memory | buffer | settled MSE |");
    // KNR_HOSTILE_CASE=TEXT runs only the cases whose name contains it
    let only = std::env::var("KNR_HOSTILE_CASE").unwrap_or_default();
    let chosen: Vec<(u16, &Case)> = (90..)
        .zip(CASES)
        .filter(|(_, c)| c.name.contains(&only))
        .collect();
    // the floods and the huge arrays load the two cores (a 10 kHz Python peer, 8 MB
    // samples): one at a time; the 100 Hz cases two at a time, each on its own domain
    let (alone, paired): (Vec<_>, Vec<_>) = chosen.into_iter().partition(|(_, c)| heavy(c));
    for (domain, case) in alone {
        run_case(case, domain, dir.path());
    }
    let d = dir.path();
    for two in paired.chunks(2) {
        std::thread::scope(|s| {
            for &(domain, case) in two {
                s.spawn(move || run_case(case, domain, d));
            }
        });
    }
}

/// Whether a case's attack loads the machine: more than 100 messages a second, or big ones.
fn heavy(c: &Case) -> bool {
    let arg = |k: &str| {
        c.attack
            .iter()
            .position(|a| *a == k)
            .map(|i| c.attack[i + 1])
    };
    let rate: f64 = arg("--rate").map_or(0.0, |r| r.parse().unwrap());
    rate > 100.0 || arg("--size").is_some()
}
