//! # ergodic-engine
//!
//! The mathematics of tensor-train ergodic control (Shetty, Silverio & Calinon, "Ergodic
//! exploration using tensor train"), as pure computation: no I/O, no async, no network.
//!
//! - [`tt`]: tensor trains: algebra, TT-SVD, rounding and rank-adaptive cross approximation.
//! - [`rng`]: a portable seeded generator, so seeded results are reproducible everywhere.

pub mod rng;
pub mod tt;
pub mod manifold;
