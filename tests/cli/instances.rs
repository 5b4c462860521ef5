//! `--instances`, `--namespaces` and `--fit-workers` mistakes stop both nodes before any DDS
//! participant exists, with one line that names the flag and the reason.

/// (node, extra arguments, substrings of the one error line)
const CASES: &[(&str, &[&str], &[&str])] = &[
    (
        "controller",
        &["--instances", "0"],
        &["--instances", "at least 1"],
    ),
    (
        "plant",
        &["--instances", "0"],
        &["--instances", "at least 1"],
    ),
    (
        "controller",
        &["--namespaces", "a,/b"],
        &["\"a\"", "absolute"],
    ),
    ("plant", &["--namespaces", "/a,/a"], &["/a", "twice"]),
    (
        "controller",
        &["--namespaces", "/a,/b", "--ros-args", "-r", "__ns:=/x"],
        &["__ns:=/x", "override"],
    ),
    (
        "controller",
        &["--instances", "2", "--trace", "t.json"],
        &["--trace", "one node"],
    ),
    (
        "controller",
        &["--instances", "2", "--record", "r.mcap"],
        &["--record", "one node"],
    ),
    (
        "plant",
        &["--instances", "2", "--clock"],
        &["--clock", "one node"],
    ),
    (
        "controller",
        &["--instances", "2", "--fit-workers", "0"],
        &["--fit-workers", "at least 1"],
    ),
    (
        "controller",
        &["--fit-workers", "2"],
        &["--fit-workers", "--instances"],
    ),
];

#[test]
fn instance_mistakes_stop_with_one_line() {
    let knr = env!("CARGO_BIN_EXE_knr");
    let config = concat!(env!("CARGO_MANIFEST_DIR"), "/config/van_der_pol.yaml");
    let dir = tempfile::tempdir().unwrap();
    let mut failures = Vec::new();
    for &(node, extra, needles) in CASES {
        let out = std::process::Command::new(knr)
            .current_dir(dir.path())
            .args([node, "--duration", "1", "--config", config])
            .args(extra)
            // never reach a network, should a case start after all
            .env("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        let lines: Vec<&str> = err.lines().collect();
        let ok = !out.status.success()
            && lines.len() == 1
            && needles.iter().all(|n| lines[0].contains(n));
        if !ok {
            failures.push(format!("{node} {extra:?}: {err}"));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
