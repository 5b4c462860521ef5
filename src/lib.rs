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
//! The numeric core ([`expr`], [`plant`], [`koopman`], [`newton`], [`reference`], [`sim`],
//! [`config`]) does no I/O, reads no clock (time is always an argument) and knows nothing of
//! ROS or async runtimes; `tests/core_purity.rs` checks that. [`plot`] renders figures and the
//! binary in `src/main.rs` is thin glue over these modules.

// Index loops mirror the matrix formulas in the docs; iterator chains would hide them.
#![allow(clippy::needless_range_loop)]

pub mod config;
pub mod expr;
pub mod koopman;
pub mod linalg;
pub mod newton;
pub mod online;
pub mod plant;
pub mod plot;
pub mod record;
pub mod reference;
pub mod report;
pub mod ros;
pub mod rt;
pub mod sim;
pub mod stats;
