//! The offline integration tests, one binary (one link) for all: the `knr` executable's offline
//! subcommands end to end (`sim`), config files and their errors, parameter layers, and the
//! purity scan of the numeric core. None of them opens a socket.
//!
//! Run one part with `cargo test --release --offline --test cli config_errors::`.

mod changes;
mod config_errors;
mod config_layers;
mod core_purity;
mod instances;
mod sim;

/// Run `knr ARGS` in `dir` (never reaching a network, should it start after all); `Ok(line)`
/// if it failed with exactly one line on stderr, else `Err(stderr)`.
pub fn one_error_line(dir: &std::path::Path, args: &[&std::ffi::OsStr]) -> Result<String, String> {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_knr"))
        .current_dir(dir)
        .args(args)
        .env("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    let lines: Vec<&str> = err.lines().collect();
    match (out.status.success(), lines.as_slice()) {
        (false, [line]) => Ok(line.to_string()),
        _ => Err(err),
    }
}
