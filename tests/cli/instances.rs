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
    let config = concat!(env!("CARGO_MANIFEST_DIR"), "/config/van_der_pol.yaml");
    let dir = tempfile::tempdir().unwrap();
    let mut failures = Vec::new();
    for &(node, extra, needles) in CASES {
        let args: Vec<&std::ffi::OsStr> = [node, "--duration", "1", "--config", config]
            .into_iter()
            .chain(extra.iter().copied())
            .map(std::ffi::OsStr::new)
            .collect();
        match crate::one_error_line(dir.path(), &args) {
            Ok(line) if needles.iter().all(|n| line.contains(n)) => {}
            Ok(line) => failures.push(format!("{node} {extra:?}: {line}")),
            Err(err) => failures.push(format!("{node} {extra:?}: {err}")),
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
