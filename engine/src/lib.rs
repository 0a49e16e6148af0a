//! # ergodic-engine
//!
//! The mathematics of tensor-train ergodic control (Shetty, Silverio & Calinon, "Ergodic
//! exploration using tensor train"), as pure computation: no I/O, no async, no network.
//!
//! - [`tt`]: tensor trains: algebra, TT-SVD, rounding and rank-adaptive cross approximation.
//! - [`spectral`]: Gauss-Legendre quadrature, the cosine basis, Lambda and W-hat.
//! - [`density`]: reference densities: mixtures (given or fitted by EM), uniform, closures.
//! - [`control`]: the TT controller (Algorithm 2) and its dense reference (Algorithm 1).
//! - [`manifold`]: unit-quaternion log/exp maps, Riemannian mean, 6D pose <-> R^6.
//! - [`spec`], [`preprocess`]: the exploration spec, its validation, and what it builds.
//! - [`events`]: scripted reference changes beside a spec (a new reference, a look that saw
//!   nothing), checked and applied to either controller.
//! - [`cancel`]: a token that stops a long preprocessing (another thread, or a deadline).
//! - [`rng`]: a portable seeded generator, so seeded results are reproducible everywhere.
//!
//! Determinism: every computation is sequential and seeded, so the same inputs give the same
//! bits on the same platform (replays and crash recovery rely on this).

pub mod cancel;
pub mod control;
pub mod density;
pub mod events;
pub mod manifold;
pub mod preprocess;
pub mod rng;
pub mod spec;
pub mod spectral;
pub mod tt;
