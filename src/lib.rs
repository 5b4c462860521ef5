//! # knr — data-driven Newton-Raphson tracking on a learned Koopman model
//!
//! The classical Newton-Raphson (NR) tracker (Wardi et al.) integrates a model of the plant
//! `x' = f(x, u)` for `T` seconds ahead with the input held, which predicts the output
//! `g(x, u) = h(x(t + T))`, and moves the input along
//!
//! ```text
//!   u' = alpha * (dg/du)^-1 * (r(t + T) - g(x, u))
//! ```
//!
//! Both `g` and `dg/du` need the model. KNR (Zhou, "Data-Driven Newton Raphson Controller Based on
//! Koopman Operator Theory") learns instead a lifted linear model from data with EDMD:
//!
//! ```text
//!   z = phi(x, u)                 lifting basis, the first n functions are the states
//!   z+ = A z + B u                fitted by least squares on snapshot pairs
//!   x = C z,  C = [I_n 0]
//! ```
//!
//! With `M = round(T / dt)`, `P = A^M` and `Q = (sum_{i<M} A^i) B` (computed once per model),
//! the prediction and its derivative are closed-form matrix products:
//!
//! ```text
//!   g(x, u)  = H C (P phi(x, u) + Q u)
//!   dg/du    = H C (P dphi/du + Q)
//! ```
//!
//! The update is applied as an Euler step at the control rate with saturation and a damped
//! inverse where `dg/du` is singular or not square (see [`newton`]).
//!
//! ## Layout
//! Three layers, each building on the ones before (ARCHITECTURE.md draws them):
//!
//! 1. **The numeric core** ([`core`], in `src/core/`: [`expr`], [`plant`], [`koopman`],
//!    [`newton`], [`reference`], [`sim`], [`config`], [`linalg`], [`online`], [`stats`],
//!    [`identify`], re-exported here so that their paths stay short) does no I/O beyond reading
//!    the config file, reads no clock (time is always an argument) and knows nothing of ROS,
//!    files or async runtimes. It builds with `--no-default-features`, which links none of the
//!    I/O crates: the compiler, not a convention, keeps it pure.
//! 2. **Data at the boundary**: [`wire`] (the ROS message structs, plain serde) and [`report`]
//!    (batches of offline runs, JSON).
//! 3. **I/O**, each behind a cargo feature: [`record`] (`record`: rosbag2 MCAP files), [`plot`]
//!    (`plot`: PNG figures), [`ros`] (`ros`: the DDS nodes, which record). The binary
//!    (`cli`) is thin glue over all of it.

// Index loops mirror the matrix formulas in the docs; iterator chains would hide them.
#![allow(clippy::needless_range_loop)]

// 1. the numeric core
pub mod core;
pub use self::core::{
    config, expr, identify, koopman, linalg, newton, online, plant, reference, scenario, sim, stats,
};

// 2. data at the boundary
pub mod report;
pub mod wire;

// 3. I/O
#[cfg(feature = "plot")]
pub mod plot;
#[cfg(feature = "record")]
pub mod record;
#[cfg(feature = "ros")]
pub mod ros;
#[cfg(any(feature = "ros", feature = "record"))]
pub mod rt;

// the fuzz targets' entry points (fuzz/), replayed over the corpora by a unit test
#[cfg(feature = "record")]
#[doc(hidden)]
pub mod fuzz;
