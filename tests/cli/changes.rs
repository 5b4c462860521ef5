//! `knr plant --change` and `knr demo --change`: a bad change stops the process at start with
//! one line naming it, before any node (or socket) exists.

use std::path::{Path, PathBuf};
use std::process::Command;

fn vdp() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("config/van_der_pol.yaml")
}

/// Run `knr ARGS`; (exit code, stderr).
fn knr(args: &[&str]) -> (Option<i32>, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_knr"))
        .args(args)
        .output()
        .expect("run knr");
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn bad_changes_are_refused_at_start_naming_the_change() {
    let cfg = vdp();
    let cfg = cfg.to_str().unwrap();
    for (change, why) in [
        ("-5:plant.params.mu=3", "in the past"),
        ("soon:plant.params.mu=3", "not a number"),
        ("5:plant.params.mu", "AT_S:KEY=VALUE"),
        ("5:plant.params.nope=3", "not a parameter"),
        ("5:plant.bogus=3", "not a parameter"),
        ("5:plant.input_gain=[0.4, 1.0]", "needs 1 value"),
        ("5:plant.input_gain=0.4", "wrong type"),
        ("5:plant.params.mu=-3", "positive"),
        ("5:plant.params.mu=.inf", "positive"),
        ("5:plant.rate_hz=50", "read-only"),
    ] {
        let (code, err) = knr(&["plant", "--config", cfg, "--change", change]);
        assert_eq!(code, Some(1), "{change}: {err}");
        let lines: Vec<&str> = err.lines().collect();
        assert_eq!(lines.len(), 1, "{change}: one line, got {err}");
        assert!(
            lines[0].contains(change) && lines[0].contains(why),
            "{change}: {err}"
        );
    }
    // a later change is checked against the earlier ones: both fine here, the bad third not
    let (code, err) = knr(&[
        "plant",
        "--config",
        cfg,
        "--change",
        "40:plant.input_gain=[0.4]",
        "--change",
        "30:plant.params.mu=3",
        "--change",
        "50:plant.params.mu=0",
    ]);
    assert_eq!(code, Some(1), "{err}");
    assert!(
        err.contains("50:plant.params.mu=0") && err.contains("positive"),
        "{err}"
    );
}

#[test]
fn the_demo_checks_config_ros_args_and_changes_before_starting_a_node() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().to_str().unwrap();
    let cfg = vdp();
    let cfg = cfg.to_str().unwrap();
    let (code, err) = knr(&["demo", "--out", out, "--change", "3:plant.params.l=2"]);
    assert_eq!(code, Some(1), "{err}");
    assert!(
        err.contains("plant.params.l") && err.contains("not a parameter"),
        "{err}"
    );
    let (code, err) = knr(&[
        "demo",
        "--config",
        cfg,
        "--out",
        out,
        "--ros-args",
        "-p",
        "plant.input_gain:=[0.4, 1.0]",
    ]);
    assert_eq!(code, Some(1), "{err}");
    assert!(
        err.contains("plant.input_gain") && err.contains("needs 1 value"),
        "{err}"
    );
    // an example and a config file are one too many
    let (code, err) = knr(&["demo", "overhead_crane", "--config", cfg, "--out", out]);
    assert_eq!(code, Some(2), "{err}");
}
