//! Logging of the `knr` process: `tracing` to stderr and to `/rosout`, with the levels of
//! `--ros-args --log-level` (rcl's syntax) unless `KNR_LOG` (an `EnvFilter`) says otherwise.
//!
//! Quiet by default: the libraries under knr (RustDDS, ros2-client) log warnings about things
//! a user cannot act on (a UDP datagram above a size, `ROS_DISTRO` unset), so only their
//! errors reach the terminal; `KNR_LOG=warn` (or any filter) shows them. ANSI colours only
//! when stderr is a terminal (and `NO_COLOR` is unset), so a log piped into a file is plain
//! text. ros2-client echoes what a node sends to `/rosout` back into `tracing`; those echoes
//! are not printed a second time ([`knr::ros::rosout::echoing`]).

use knr::ros::args::RosArgs;
use std::io::IsTerminal;
use tracing_subscriber::layer::SubscriberExt;
use tracing_subscriber::util::SubscriberInitExt;
use tracing_subscriber::Layer;

/// Install the subscriber; `args` are the node's ROS arguments (`None` for other subcommands).
pub fn init(args: Option<&RosArgs>) {
    // --log-level LEVEL sets knr's level (fatal maps to error); name:=LEVEL sets a target's;
    // KNR_LOG (an EnvFilter) wins over both
    let mut spec = String::from("error");
    let lvl = |l: &str| {
        if l == "fatal" {
            "error".to_string()
        } else {
            l.to_string()
        }
    };
    let knr_level = args
        .and_then(|a| a.log_level.as_deref())
        .map(lvl)
        .unwrap_or_else(|| "info".into());
    spec.push_str(&format!(",knr={knr_level}"));
    if let Some(a) = args {
        for (name, l) in &a.logger_levels {
            spec.push_str(&format!(",{}={}", name.replace('.', "::"), lvl(l)));
        }
    }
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
}
