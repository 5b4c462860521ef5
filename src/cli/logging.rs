//! Logging of the `knr` process: `tracing` to stderr and to `/rosout`, with the levels of
//! `--ros-args --log-level` (rcl's syntax) unless `KNR_LOG` (an `EnvFilter`) says otherwise.
//!
//! Quiet by default: the libraries under knr log warnings about things a user cannot act on
//! (a UDP datagram above a size, `ROS_DISTRO` unset), so only their errors reach the terminal,
//! and RustDDS not even those: it logs every datagram it cannot decode as an error (a burst at
//! each DDS Security handshake, one line per hostile packet), while knr reports the outcomes
//! itself. `KNR_LOG=rustdds=warn` (or any filter), or `--log-level rustdds:=warn`, shows them. ANSI colours only
//! when stderr is a terminal (and `NO_COLOR` is unset), so a log piped into a file is plain
//! text. ros2-client echoes what a node sends to `/rosout` back into `tracing`; those echoes
//! are not printed a second time ([`knr::ros::rosout::echoing`]).

use knr::ros::args::RosArgs;
use std::io::IsTerminal;
use tracing_subscriber::layer::SubscriberExt;
use tracing_subscriber::util::SubscriberInitExt;
use tracing_subscriber::Layer;

/// The loggers a `--log-level NAME:=LEVEL` can name in this process besides the node's own
/// (`<namespace>.<node>`, as rcl names a node's logger): the libraries' targets.
const LIBRARY_LOGGERS: &[&str] = &["rustdds", "ros2_client"];

/// The `tracing` filter directives of `--log-level` (rcl's syntax): the default level for
/// knr (fatal maps to error), a node logger's level for knr's events (one node per process),
/// library loggers by their crate names; libraries log errors only otherwise. Loggers that
/// do not exist here are returned, for a warning.
fn directives(args: Option<&RosArgs>, node_logger: Option<&str>) -> (String, Vec<String>) {
    let lvl = |l: &str| if l == "fatal" { "error" } else { l }.to_string();
    let mut knr_level = args
        .and_then(|a| a.log_level.as_deref())
        .map(lvl)
        .unwrap_or_else(|| "info".into());
    let mut libs = String::new();
    let mut unknown = Vec::new();
    for (name, l) in args.map(|a| a.logger_levels.as_slice()).unwrap_or_default() {
        if Some(name.as_str()) == node_logger {
            knr_level = lvl(l);
        } else if LIBRARY_LOGGERS.contains(&name.as_str()) {
            libs.push_str(&format!(",{name}={}", lvl(l)));
        } else {
            unknown.push(name.clone());
        }
    }
    // RustDDS logs each datagram it cannot decode or encode as an error, unthrottled: a burst
    // at every secured handshake, a line per hostile packet. knr counts and reports (rate
    // limited) what matters itself, so RustDDS is silent unless named (or `KNR_LOG`).
    let rustdds = if libs.contains(",rustdds=") {
        ""
    } else {
        ",rustdds=off"
    };
    (format!("error{rustdds},knr={knr_level}{libs}"), unknown)
}

/// Install the subscriber; `args` are the node's ROS arguments (`None` for other
/// subcommands), `node_logger` the ROS logger name of the process's node (`knr.controller`).
pub fn init(args: Option<&RosArgs>, node_logger: Option<&str>) {
    // KNR_LOG (an EnvFilter) wins over --log-level
    let (spec, unknown) = directives(args, node_logger);
    let filter = || {
        tracing_subscriber::EnvFilter::try_from_env("KNR_LOG")
            .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(&spec))
    };
    let stdout = args.and_then(|a| a.stdout).unwrap_or(true);
    let ansi = std::io::stderr().is_terminal() && std::env::var_os("NO_COLOR").is_none();
    let terminal = tracing_subscriber::fmt::layer()
        .with_writer(std::io::stderr)
        .with_ansi(ansi)
        .with_target(false)
        .with_filter(filter())
        .with_filter(tracing_subscriber::filter::filter_fn(move |_| {
            stdout && !knr::ros::rosout::echoing()
        }));
    // --disable-rosout-logs: nothing of ours goes to /rosout
    let to_rosout = args.and_then(|a| a.rosout).unwrap_or(true);
    let rosout = knr::ros::rosout::RosoutLayer
        .with_filter(filter())
        .with_filter(tracing_subscriber::filter::filter_fn(move |_| to_rosout));
    let _ = tracing_subscriber::registry()
        .with(terminal)
        .with(rosout)
        .try_init();
    for name in unknown {
        let mut known: Vec<&str> = node_logger.into_iter().collect();
        known.extend(LIBRARY_LOGGERS);
        tracing::warn!(
            "--log-level {name}:=...: no such logger in this process (loggers: {})",
            known.join(", ")
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_levels_follow_rcl_names() {
        let args = RosArgs::parse(&[
            "--log-level",
            "warn",
            "--log-level",
            "robot1.controller:=debug",
            "--log-level",
            "rustdds:=info",
            "--log-level",
            "rcl:=debug",
        ])
        .unwrap();
        let (spec, unknown) = directives(Some(&args), Some("robot1.controller"));
        assert_eq!(spec, "error,knr=debug,rustdds=info");
        assert_eq!(unknown, ["rcl"]);
        let (spec, unknown) = directives(Some(&args), Some("knr.controller"));
        assert_eq!(spec, "error,knr=warn,rustdds=info");
        assert_eq!(unknown, ["robot1.controller", "rcl"]);
        assert_eq!(directives(None, None).0, "error,rustdds=off,knr=info");
    }
}
