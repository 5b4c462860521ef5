//! `knr`: the command-line entry point, shaped like ripgrep's: parse the arguments, run the
//! subcommand, map the outcome to an exit code. Everything else lives in [`cli`].

mod cli;

use std::process::ExitCode;

fn main() -> ExitCode {
    match cli::run(cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(failure) => failure.report(),
    }
}
