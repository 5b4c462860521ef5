//! What a user sees on the terminal: one start-up line per node, knr's own warnings once (not
//! again as ros2-client's `/rosout` echo), no library warnings unless `KNR_LOG` asks for them,
//! and no ANSI codes when stderr is a file.

use crate::common::*;
use std::process::Command;
use std::time::Duration;

fn lines_with(text: &str, needle: &str) -> usize {
    text.lines().filter(|l| l.contains(needle)).count()
}

/// A Van der Pol controller paired with a crane plant (4 states for 2), with `KNR_LOG` set or
/// not: the two terminals (controller, plant).
fn mismatched_pair(domain: u16, knr_log: Option<&str>) -> (String, String) {
    let dir = tempfile::tempdir().unwrap();
    let crane = write(dir.path(), "crane.yaml", &config_text("overhead_crane"));
    let vdp = write(dir.path(), "vdp.yaml", &config_text("van_der_pol"));
    let cmd = |args: &[&str], cfg: &std::path::Path| {
        let mut c = Command::new(KNR);
        c.args(args).arg(cfg).env_remove("ROS_DISTRO");
        match knr_log {
            Some(v) => c.env("KNR_LOG", v),
            None => c.env_remove("KNR_LOG"),
        };
        c
    };
    let plant = Node::spawn(
        "knr plant",
        domain,
        &mut cmd(&["plant", "--duration", "8", "--config"], &crane),
        &dir.path().join("plant.log"),
    );
    let ctl = Node::spawn(
        "knr controller",
        domain,
        &mut cmd(&["controller", "--duration", "4", "--config"], &vdp),
        &dir.path().join("ctl.log"),
    );
    assert!(
        ctl.wait(Duration::from_secs(30)),
        "{}",
        tail(&dir.path().join("ctl.log"))
    );
    plant.terminate();
    let read = |f: &str| std::fs::read_to_string(dir.path().join(f)).unwrap();
    (read("ctl.log"), read("plant.log"))
}

/// Each warning carries its kind's running count: printed twice, a count would repeat.
fn assert_each_warning_once(text: &str) {
    // (the budget counts each kind apart: state and true_state each have their own count)
    let counts: Vec<(&str, &str)> = text
        .lines()
        .filter(|l| l.contains("expected 2 values, got 4"))
        .filter_map(|l| {
            let mut words = l.split_whitespace();
            let topic = words.find(|w| w.ends_with(':'))?;
            Some((
                topic,
                l.split_whitespace().find(|w| w.starts_with("count="))?,
            ))
        })
        .collect();
    let distinct: std::collections::BTreeSet<&(&str, &str)> = counts.iter().collect();
    // the 4 s run says it at once, then once a second (the log's time budget)
    assert!(counts.len() >= 3, "{} warnings:\n{text}", counts.len());
    assert_eq!(
        distinct.len(),
        counts.len(),
        "a warning printed twice:\n{text}"
    );
    assert_eq!(
        lines_with(text, "rosout"),
        0,
        "a /rosout echo was printed:\n{text}"
    );
}

#[test]
fn a_mismatched_pair_warns_once_per_event_in_plain_text() {
    require_isolation();
    let (ctl, plant) = mismatched_pair(65, None);
    eprintln!("controller's terminal:\n{ctl}");
    assert_each_warning_once(&ctl);
    for t in [&ctl, &plant] {
        assert!(!t.contains('\u{1b}'), "ANSI escape codes in a log file");
        assert_eq!(
            lines_with(t, "ROS_DISTRO"),
            0,
            "ros2-client's warning shown"
        );
        assert_eq!(lines_with(t, "Message size"), 0, "RustDDS's warning shown");
        assert_eq!(
            lines_with(t, "listening to"),
            1,
            "one start-up line per node"
        );
    }
    assert!(ctl.contains("listening to /knr/state (std_msgs/msg/Float64MultiArray)"));
}

/// `KNR_LOG` shows what the default filter hides; knr's warnings are still printed once.
#[test]
fn knr_log_shows_library_warnings_and_still_no_echo() {
    require_isolation();
    let (ctl, _) = mismatched_pair(66, Some("warn,knr=info"));
    assert!(lines_with(&ctl, "ROS_DISTRO") >= 1, "{ctl}");
    assert_each_warning_once(&ctl);
}

/// `--log-level <namespace>.<node>:=LEVEL` sets the node's own logger, as rcl names it.
#[test]
fn per_logger_log_level_names_the_node() {
    require_isolation();
    let dir = tempfile::tempdir().unwrap();
    let vdp = write(dir.path(), "vdp.yaml", &config_text("van_der_pol"));
    let run = |extra: &[&str]| {
        let out = Command::new(KNR)
            .args(["controller", "--duration", "0.5", "--config"])
            .arg(&vdp)
            .args(["--ros-args", "-r", "__ns:=/robot1", "--log-level", "warn"])
            .args(extra)
            .env("ROS_DOMAIN_ID", "67")
            .env_remove("KNR_LOG")
            .output()
            .unwrap();
        assert!(out.status.success());
        String::from_utf8_lossy(&out.stderr).to_string()
    };
    let quiet = run(&[]);
    assert_eq!(lines_with(&quiet, "listening to"), 0, "{quiet}");
    let loud = run(&["--log-level", "robot1.controller:=debug"]);
    assert_eq!(lines_with(&loud, "listening to"), 1, "{loud}");
    assert!(lines_with(&loud, "DEBUG") >= 1, "{loud}");
    let other = run(&["--log-level", "robot2.controller:=debug"]);
    assert!(other.contains("no such logger"), "{other}");
}
