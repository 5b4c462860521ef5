//! The numeric core: everything knr computes, with time as an argument and no I/O beyond
//! reading the params file.
//!
//! Why a folder of its own: this is the layer that must build without any of the I/O crates
//! (`cargo check --lib --no-default-features`, which CI runs), and that no clock, socket or
//! file may reach (`tests/cli/core_purity.rs` scans it). Keeping it in one place makes that
//! boundary visible in the tree: whatever is under `src/core/` is pure; the layers above it
//! (`wire`, `record`, `plot`, `rt`, `ros`, the CLI) are not. The crate root re-exports each
//! module (`knr::config`, `knr::online`, ...), so paths stay as short as before.
//!
//! - [`expr`]: expressions, compiled to allocation-free tapes with exact derivatives;
//! - [`plant`]: the plants and RK4; [`koopman`]: EDMD and the lifted model;
//! - [`newton`]: the NR law, its predictors and the input box; [`reference`]: r(t);
//! - [`sim`]: the paper's protocol offline; [`config`]: the parameter table and params files;
//! - [`online`]: the online controller (explorer, pairing, learner, tracker);
//! - [`identify`]: identification from a decoded recording; [`stats`]: timing histograms;
//!   [`linalg`]: small in-place solvers; [`scenario`]: the score of a run whose plant changes.

pub mod config;
pub mod expr;
pub mod identify;
pub mod koopman;
pub mod linalg;
pub mod newton;
pub mod online;
pub mod plant;
pub mod reference;
pub mod scenario;
pub mod sim;
pub mod stats;
