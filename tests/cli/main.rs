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
