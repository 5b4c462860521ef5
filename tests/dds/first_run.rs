//! The README's main command as a normal user: `launch_scripts/isolated.sh knr demo` works
//! without root where unprivileged user namespaces are allowed, and says in one line what to do
//! where they are restricted (Ubuntu 24.04's AppArmor default).
//!
//! As root (CI), the tests run the commands as a system user `knr-ci` they create; as a normal
//! user, as that user. `KNR_ISOLATED` is removed so `isolated.sh` really isolates again.

use crate::common::*;
use std::process::Command;

const USER: &str = "knr-ci";

fn is_root() -> bool {
    Command::new("id")
        .arg("-u")
        .output()
        .map(|o| String::from_utf8_lossy(&o.stdout).trim() == "0")
        .unwrap_or(false)
}

/// `cmd` as a normal user (`knr-ci`, created if needed, when we are root).
fn as_normal_user(program: &str, args: &[&str]) -> Command {
    if !is_root() {
        let mut c = Command::new(program);
        c.args(args);
        return c;
    }
    let exists = Command::new("id")
        .arg(USER)
        .output()
        .unwrap()
        .status
        .success();
    if !exists {
        let st = Command::new("useradd")
            .args([
                "--system",
                "--no-create-home",
                "--shell",
                "/usr/sbin/nologin",
                USER,
            ])
            .status()
            .unwrap();
        assert!(st.success(), "useradd {USER}");
    }
    let mut c = Command::new("runuser");
    c.args(["-u", USER, "--", program]).args(args);
    c
}

/// A directory the normal user may write.
fn shared_dir() -> tempfile::TempDir {
    let d = tempfile::tempdir().unwrap();
    let st = Command::new("chmod")
        .arg("777")
        .arg(d.path())
        .status()
        .unwrap();
    assert!(st.success());
    d
}

#[test]
fn the_demo_runs_as_a_normal_user() {
    require_isolation();
    let dir = shared_dir();
    let out_dir = dir.path().join("demo");
    let script = root().join("launch_scripts/isolated.sh");
    let out = as_normal_user(
        script.to_str().unwrap(),
        &[
            KNR,
            "demo",
            "--duration",
            "24",
            "--out",
            out_dir.to_str().unwrap(),
        ],
    )
    .env_remove("KNR_ISOLATED")
    .env("HOME", dir.path())
    .output()
    .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "demo as {USER} failed:\n{err}");
    let s = summary(&out_dir.join("summary.json"));
    let track_s = f(&s["details"], "track_s");
    eprintln!(
        "demo as a normal user: ticks {}, tracked {track_s:.1} s, settled MSE {}",
        s["ticks"], s["tracking_mse_settled"]
    );
    assert!(s["ticks"].as_u64().unwrap() > 2000, "{s}");
    assert!(track_s > 0.0, "never tracked: {s}");
    assert!(f(&s, "tracking_mse_settled").is_finite(), "{s}");
}

#[test]
fn restricted_user_namespaces_are_one_clear_line() {
    require_isolation();
    let dir = shared_dir();
    // an `unshare` that fails as it does under kernel.apparmor_restrict_unprivileged_userns=1
    let fake = dir.path().join("unshare");
    std::fs::write(
        &fake,
        "#!/bin/sh\necho 'unshare: write failed /proc/self/uid_map: Operation not permitted' >&2\nexit 1\n",
    )
    .unwrap();
    Command::new("chmod")
        .arg("755")
        .arg(&fake)
        .status()
        .unwrap();
    let path = format!(
        "{}:{}",
        dir.path().display(),
        std::env::var("PATH").unwrap()
    );
    let script = root().join("launch_scripts/isolated.sh");
    let out = as_normal_user(
        "env",
        &[
            &format!("PATH={path}"),
            script.to_str().unwrap(),
            KNR,
            "demo",
        ],
    )
    .env_remove("KNR_ISOLATED")
    .output()
    .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    eprintln!("{err}");
    assert!(!out.status.success());
    assert_eq!(err.trim().lines().count(), 1, "one line: {err}");
    assert!(
        err.contains("apparmor_restrict_unprivileged_userns=0"),
        "{err}"
    );
    assert!(err.contains("knr demo"), "{err}");
}
