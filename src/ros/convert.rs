//! Conversions between wire types and domain types: they live with the wire types
//! ([`crate::wire::convert`]), which the recorder shares.

pub use crate::wire::convert::*;
