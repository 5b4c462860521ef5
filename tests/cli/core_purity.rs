//! The numeric core must stay pure: no ROS / async runtime, no clocks, no printing, no file or
//! network I/O. Every file under `src/core/` is scanned. Only `config/layers.rs` (`Config::load`)
//! may read its file, and only via `std::fs::read_to_string`.
//!
//! The first line of defence is the compiler: `cargo check --lib --no-default-features` (CI runs
//! it) builds the core without ros2-client, tokio, mcap or plotters. This scan is the second: it
//! also catches what the compiler allows, such as clocks, printing and `std::fs`.

use std::path::{Path, PathBuf};

/// Files of core modules compiled only for tests (`#[cfg(test)] mod ...;`), not scanned: the
/// README check reads and regenerates README.md.
const TEST_ONLY: &[&str] = &["config/readme.rs"];

/// Where the core lives: every `.rs` file below it is scanned.
const CORE_DIR: &str = "src/core";

/// Substrings no (non-comment) line of the core may contain.
const FORBIDDEN: &[&str] = &[
    "tokio",
    "ros2_client",
    "rustdds",
    "std::time::Instant",
    "SystemTime",
    "println!",
    "eprintln!",
    "std::fs",
    "std::net",
];

/// The single allowed use, in `config/layers.rs` only (`Config::load`).
const CONFIG_ALLOWED: &str = "std::fs::read_to_string";

/// The offences on one line (comments after `//` ignored).
fn offences(line: &str, is_config: bool) -> Vec<&'static str> {
    let code = match line.find("//") {
        Some(i) => &line[..i],
        None => line,
    };
    let code = if is_config {
        code.replace(CONFIG_ALLOWED, "")
    } else {
        code.to_string()
    };
    let mut found: Vec<&'static str> = FORBIDDEN
        .iter()
        .copied()
        .filter(|f| code.contains(f))
        .collect();
    // Grouped imports that would slip past the plain substrings.
    let words = || code.split(|c: char| !(c.is_alphanumeric() || c == '_'));
    if code.contains("std::time::{") && words().any(|w| w == "Instant") {
        found.push("std::time::Instant");
    }
    if code.contains("std::{") {
        if words().any(|w| w == "fs") {
            found.push("std::fs");
        }
        if words().any(|w| w == "net") {
            found.push("std::net");
        }
    }
    found
}

fn rs_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display())) {
        let p = entry.unwrap().path();
        if p.is_dir() {
            rs_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs")
            && p.file_name().is_some_and(|n| n != "tests.rs")
        {
            // `<module>/tests.rs` is a `#[cfg(test)] mod tests;` file: test code, which may
            // read configs and print its figures
            out.push(p);
        }
    }
}

#[test]
fn core_modules_are_pure() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let core = root.join(CORE_DIR);
    let mut files = Vec::new();
    rs_files(&core, &mut files);
    files.sort();
    // the layer is all there: every module src/lib.rs re-exports from it
    let lib = std::fs::read_to_string(root.join("src/lib.rs")).expect("src/lib.rs");
    for m in [
        "config", "expr", "koopman", "newton", "online", "plant", "sim", "identify",
    ] {
        let found = files
            .iter()
            .any(|f| f.starts_with(core.join(m)) || *f == core.join(format!("{m}.rs")));
        assert!(found, "core module {m} is not under {CORE_DIR}");
        assert!(lib.contains(m), "src/lib.rs does not re-export {m}");
    }
    let mut violations = Vec::new();
    let mut scanned = 0;
    for path in &files {
        if TEST_ONLY.iter().any(|t| *path == core.join(t)) {
            continue;
        }
        let is_config = *path == core.join("config/layers.rs");
        let text =
            std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        scanned += 1;
        for (i, line) in text.lines().enumerate() {
            let bad = offences(line, is_config);
            if !bad.is_empty() {
                let rel = path.strip_prefix(root).unwrap_or(path);
                violations.push(format!(
                    "{}:{}: {} in `{}`",
                    rel.display(),
                    i + 1,
                    bad.join(", "),
                    line.trim()
                ));
            }
        }
    }
    assert!(scanned >= 20, "only {scanned} files under {CORE_DIR}");
    assert!(
        violations.is_empty(),
        "the pure core uses I/O, clocks, printing or ROS:\n{}",
        violations.join("\n")
    );
}

#[test]
fn the_scanner_itself() {
    assert!(
        offences("    let t = std::time::Instant::now();", false).contains(&"std::time::Instant")
    );
    assert!(offences("use std::time::{Duration, Instant};", false).contains(&"std::time::Instant"));
    assert!(offences("use std::{fs, io};", false).contains(&"std::fs"));
    assert!(
        offences("use std::{collections::HashMap, net::TcpStream};", false).contains(&"std::net")
    );
    assert!(offences("println!(\"x\");", false).contains(&"println!"));
    assert!(offences("eprintln!(\"x\");", false).contains(&"eprintln!"));
    assert!(offences("let now = SystemTime::now();", false).contains(&"SystemTime"));
    assert!(offences("use tokio::sync::mpsc;", false).contains(&"tokio"));
    assert!(offences("use ros2_client::Node; use rustdds::*;", false).len() == 2);
    // comments are ignored
    assert!(offences(
        "    /// Instantiate the plant; println! in docs is fine",
        false
    )
    .is_empty());
    assert!(offences("let x = 1; // std::fs would be bad", false).is_empty());
    assert!(offences("use std::time::Duration;", false).is_empty());
    // read_to_string: allowed in config/layers.rs only, and nothing else from std::fs
    assert!(offences("let s = std::fs::read_to_string(path)?;", true).is_empty());
    assert!(offences("let s = std::fs::read_to_string(path)?;", false).contains(&"std::fs"));
    assert!(offences("std::fs::write(path, s)?;", true).contains(&"std::fs"));
    assert!(offences(
        "let s = std::fs::read_to_string(p)?; std::fs::remove_file(p)?;",
        true
    )
    .contains(&"std::fs"));
}
