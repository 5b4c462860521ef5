//! DDS Security as SROS2 sets it up (`ROS_SECURITY_*`, `--enclave`), with keystores made by
//! `launch_scripts/make_keystore.sh`:
//! (a) secured plant and controller track as plain ones do (and what security costs the loop);
//! (b) an unauthenticated Cyclone DDS participant receives nothing, and its states, references,
//!     commands and parameter calls reach no one (against plain nodes, the control, it sees all);
//! (c) a valid identity without permission to publish `command` cannot: RustDDS refuses the
//!     writer locally, and with permissions signed by another CA the plant rejects it;
//! (d) a missing keystore, a missing enclave or a bad signature: the node refuses to start with
//!     one line.

use crate::common::*;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

fn make_keystore(ks: &Path, args: &[&str]) {
    let out = Command::new(root().join("launch_scripts/make_keystore.sh"))
        .arg(ks)
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "make_keystore.sh: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// `knr SUB --config CFG --duration D [extra]`, secured with `ks`/`enclave` when given.
fn knr_node(
    domain: u16,
    sub: &str,
    cfg: &Path,
    duration: f64,
    secure: Option<(&Path, &str)>,
    extra: &[&str],
    log: &Path,
) -> Node {
    let mut cmd = Command::new(KNR);
    cmd.args([sub, "--duration", &duration.to_string(), "--config"])
        .arg(cfg)
        .args(extra);
    if let Some((ks, enclave)) = secure {
        cmd.env("ROS_SECURITY_KEYSTORE", ks)
            .env("ROS_SECURITY_ENABLE", "true")
            .env("ROS_SECURITY_STRATEGY", "Enforce")
            .args(["--ros-args", "--enclave", enclave]);
    }
    Node::spawn(&format!("knr {sub}"), domain, &mut cmd, log)
}

/// The `commands=N` of the plant's "plant stopped" line.
fn plant_commands(log: &Path) -> u64 {
    let text = std::fs::read_to_string(log).unwrap();
    let line = text
        .lines()
        .find(|l| l.contains("plant stopped"))
        .unwrap_or_else(|| {
            panic!(
                "no 'plant stopped' line in {}:\n{}",
                log.display(),
                tail(log)
            )
        });
    let v = line.split("commands=").nth(1).unwrap();
    v.split_whitespace().next().unwrap().parse().unwrap()
}

struct Run {
    summary: serde_json::Value,
    intruder: serde_json::Value,
    plant_commands: u64,
    ctl_log: String,
}

/// Plant and controller (secured with `ks` if given) for `secs`, the intruder beside them.
fn run_with_intruder(dir: &Path, domain: u16, ks: Option<&Path>, intruder: &[&str]) -> Run {
    // rmw_cyclonedds's request/reply mapping, so the intruder's parameter calls are understood
    let text = insert_after(
        &config_text("van_der_pol"),
        "controller",
        "service_mapping: cyclone",
    );
    let cfg = write(dir, "vdp.yaml", &text);
    let tag = if ks.is_some() { "secured" } else { "plain" };
    let log = |n: &str| dir.join(format!("{tag}_{n}.log"));
    let secure = |e: &'static str| ks.map(|k| (k, e));
    let plant = knr_node(
        domain,
        "plant",
        &cfg,
        45.0,
        secure("/knr/plant"),
        &[],
        &log("plant"),
    );
    let summary = dir.join(format!("{tag}_summary.json"));
    let sum = summary.to_str().unwrap().to_string();
    let ctl = knr_node(
        domain,
        "controller",
        &cfg,
        35.0,
        secure("/knr/controller"),
        &["--summary", &sum],
        &log("ctl"),
    );
    let out = Command::new("python3")
        .arg(root().join("tests/peers/intruder_cyclone.py"))
        .args(["--domain", &domain.to_string(), "--seconds", "25"])
        .args(intruder)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let ok = ctl.wait(Duration::from_secs(60));
    plant.terminate();
    assert!(ok, "controller failed:\n{}", tail(&log("ctl")));
    let intruder: serde_json::Value =
        serde_json::from_slice(out.stdout.split(|b| *b == b'\n').next().unwrap()).unwrap();
    Run {
        summary: crate::common::summary(&summary),
        intruder,
        plant_commands: plant_commands(&log("plant")),
        ctl_log: std::fs::read_to_string(log("ctl")).unwrap(),
    }
}

fn n(v: &serde_json::Value, path: &[&str]) -> f64 {
    path.iter()
        .fold(v, |v, k| &v[*k])
        .as_f64()
        .unwrap_or_else(|| panic!("no number at {path:?} in {v}"))
}

#[test]
fn secured_nodes_track_and_an_unauthenticated_peer_gets_nothing_in_or_out() {
    require_isolation();
    require_cyclonedds();
    let dir = tempfile::tempdir().unwrap();
    let ks = dir.path().join("keystore");
    make_keystore(&ks, &["/knr/plant", "/knr/controller"]);
    let alpha =
        knr::config::Config::load(&write(dir.path(), "c.yaml", &config_text("van_der_pol")))
            .unwrap()
            .controller
            .alpha;

    // control: against plain nodes the intruder only listens and sets alpha to the value it
    // has; it must see the traffic and get replies, or the secured run below proves nothing
    let same_alpha = alpha.to_string();
    let plain = run_with_intruder(
        dir.path(),
        150,
        None,
        &["--listen-only", "--param-value", &same_alpha],
    );
    // secured: it injects a state, a reference and a command of 50, and alpha 0.5
    let secured = run_with_intruder(dir.path(), 151, Some(&ks), &["--param-value", "0.5"]);

    for (name, r) in [("plain", &plain), ("secured", &secured)] {
        let s = &r.summary;
        eprintln!(
            "{name}: settled MSE {:.3e}, tick compute p50 {} us p99 {} us, state age p50 {} us p99 {} us, \
             accepted models {}, plant received {} commands (controller published {}); intruder {}",
            n(s, &["tracking_mse_settled"]),
            n(s, &["tick_compute_us", "p50"]),
            n(s, &["tick_compute_us", "p99"]),
            n(s, &["state_age_us", "p50"]),
            n(s, &["state_age_us", "p99"]),
            n(s, &["identifications", "accepted"]),
            r.plant_commands,
            n(s, &["details", "published", "command"]),
            r.intruder
        );
    }
    // the control saw everything
    let pi = &plain.intruder;
    assert!(n(pi, &["received", "state"]) > 100.0, "{pi}");
    assert!(n(pi, &["received", "command"]) > 100.0, "{pi}");
    assert!(n(pi, &["param_replies"]) > 0.0, "{pi}");
    assert!(plain.ctl_log.contains("parameters set"));

    // (a) secured nodes track as plain ones
    let s = &secured.summary;
    assert!(n(s, &["identifications", "accepted"]) > 0.0, "{s}");
    assert!(n(s, &["tracking_mse_settled"]) < 1e-5, "{s}");
    // nothing undecodable, foreign, non-finite or of a wrong size got through; states out of
    // order are refused as in any run (5 of ~3500 in one CI run, during the handshake, on a
    // loaded machine; 0 in the others), so they are bounded, not forbidden: 1% of them
    let rejected = &s["rejected"];
    for why in [
        "undecodable",
        "foreign_writer",
        "non_finite",
        "wrong_length",
        "bad_trajectory",
    ] {
        assert_eq!(n(rejected, &[why]), 0.0, "{why}: {s}");
    }
    assert!(n(rejected, &["out_of_order"]) <= 35.0, "{s}");
    // (b) the intruder saw nothing, matched nothing, was answered by no one
    let si = &secured.intruder;
    assert!(n(si, &["published"]) > 1000.0, "{si}");
    for t in ["state", "command"] {
        assert_eq!(n(si, &["received", t]), 0.0, "{si}");
    }
    for t in ["state", "reference", "command"] {
        assert_eq!(n(si, &["matched", t]), 0.0, "{si}");
    }
    assert_eq!(n(si, &["param_replies"]), 0.0, "{si}");
    assert!(!secured.ctl_log.contains("parameters set"));
    // its ~1250 commands did not reach the plant: it got no more than the controller sent
    let sent = n(s, &["details", "published", "command"]) as u64;
    assert!(
        secured.plant_commands <= sent,
        "{} > {sent}",
        secured.plant_commands
    );
    // and the secured path carries them: what is lost is what the controller sent before the
    // DDS Security handshake matched the two (127-218 of ~3500 seen, 1.2-2.2 s at 100 Hz; the
    // longer on a loaded machine), so the bound is a share, not a count: 85%, a handshake of
    // up to about 5 s
    assert!(
        secured.plant_commands as f64 >= 0.85 * sent as f64,
        "the plant got {} of {sent} commands",
        secured.plant_commands
    );
}

/// Replace the enclave's permissions with ones granting everything but signed by another CA
/// (with that CA as its permissions CA and governance, so its own checks pass): a valid
/// identity from the real identity CA, forged permissions.
fn forge_permissions(ks: &Path, other: &Path, enclave: &str) {
    let rel = enclave.trim_start_matches('/');
    let to = ks.join("enclaves").join(rel);
    let from = other.join("enclaves").join(rel);
    for f in [
        "permissions.p7s",
        "permissions_ca.cert.pem",
        "governance.p7s",
    ] {
        let _ = std::fs::remove_file(to.join(f));
        std::fs::copy(from.join(f), to.join(f)).unwrap();
    }
}

#[test]
fn a_valid_identity_without_permission_cannot_command_the_plant() {
    require_isolation();
    let dir = tempfile::tempdir().unwrap();
    let ks = dir.path().join("keystore");
    make_keystore(
        &ks,
        &[
            "/knr/plant",
            "--no-publish",
            "rt/knr/command",
            "/knr/monitor",
        ],
    );
    let cfg = write(dir.path(), "vdp.yaml", &config_text("van_der_pol"));
    let domain = 152;

    // RustDDS refuses the writer its own permissions do not grant: one line, exit 1
    let log = dir.path().join("monitor.log");
    let sum = dir.path().join("m.json");
    let s = sum.to_str().unwrap();
    let mon = knr_node(
        domain,
        "controller",
        &cfg,
        5.0,
        Some((&ks, "/knr/monitor")),
        &["--summary", s],
        &log,
    );
    assert!(!mon.wait(Duration::from_secs(30)));
    let text = std::fs::read_to_string(&log).unwrap();
    let last = text.lines().last().unwrap_or_default();
    assert!(
        last.contains("security") && last.contains("rt/knr/command"),
        "{text}"
    );

    // with permissions signed by another CA it starts, publishes, and the plant hears none of it
    let other = dir.path().join("other");
    make_keystore(&other, &["/knr/monitor"]);
    forge_permissions(&ks, &other, "/knr/monitor");
    let plog = dir.path().join("plant.log");
    let plant = knr_node(
        domain,
        "plant",
        &cfg,
        20.0,
        Some((&ks, "/knr/plant")),
        &[],
        &plog,
    );
    let log = dir.path().join("forged.log");
    let forged = knr_node(
        domain,
        "controller",
        &cfg,
        12.0,
        Some((&ks, "/knr/monitor")),
        &["--summary", s],
        &log,
    );
    assert!(
        forged.wait(Duration::from_secs(40)),
        "forged controller:\n{}",
        tail(&log)
    );
    plant.terminate();
    let published = n(&summary(&sum), &["details", "published", "command"]);
    let got = plant_commands(&plog);
    eprintln!(
        "forged permissions: controller published {published} commands, the plant received {got}"
    );
    assert!(published > 500.0);
    assert_eq!(got, 0, "{}", tail(&plog));
}

#[test]
fn a_missing_keystore_or_a_bad_signature_refuses_to_start_in_one_line() {
    require_isolation();
    let dir = tempfile::tempdir().unwrap();
    let ks = dir.path().join("keystore");
    make_keystore(&ks, &["/knr/controller"]);
    let cfg = write(dir.path(), "vdp.yaml", &config_text("van_der_pol"));
    let tampered = dir.path().join("tampered");
    // the permissions' text changed after signing (a wider domain range)
    let copy = Command::new("cp")
        .arg("-a")
        .arg(&ks)
        .arg(&tampered)
        .status()
        .unwrap();
    assert!(copy.success());
    let p7s = tampered.join("enclaves/knr/controller/permissions.p7s");
    let text = std::fs::read_to_string(&p7s).unwrap();
    std::fs::write(&p7s, text.replace("<max>232</max>", "<max>231</max>")).unwrap();
    let missing: PathBuf = dir.path().join("no_such_keystore");

    let cases: [(&str, &Path, &str, &str); 4] = [
        ("no keystore", &missing, "/knr/controller", "does not exist"),
        ("no enclave", &ks, "/knr/other", "no enclave /knr/other"),
        ("bad signature", &tampered, "/knr/controller", "permissions"),
        ("good", &ks, "/knr/controller", ""),
    ];
    for (i, (what, k, enclave, expect)) in cases.into_iter().enumerate() {
        let log = dir.path().join(format!("case{i}.log"));
        let sum = dir.path().join(format!("case{i}.json"));
        let node = knr_node(
            153,
            "controller",
            &cfg,
            2.0,
            Some((k, enclave)),
            &["--summary", sum.to_str().unwrap()],
            &log,
        );
        let ok = node.wait(Duration::from_secs(30));
        let text = std::fs::read_to_string(&log).unwrap();
        eprintln!("{what}: exit ok={ok}: {text}");
        if expect.is_empty() {
            assert!(ok, "{text}");
            continue;
        }
        assert!(!ok, "{what}: started anyway:\n{text}");
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 1, "{what}: not one line:\n{text}");
        assert!(lines[0].starts_with("knr: error: security"), "{text}");
        assert!(lines[0].contains(expect), "{what}: {text}");
    }
}
