//! What a session looks like in Rerun, on two timelines: `step` (the record index) and
//! `time` (simulated seconds, steps x dt).
//!
//! Entities, under `sessions/<id>/`:
//! - `path` (line strip), `state` and `desired` (points): the first three coordinates;
//! - `metric`, `compute_us`, `w_rank`: time series;
//! - `coverage/<i>_<j>/reference` and `coverage/<i>_<j>/trajectory`: the 2D marginals of the
//!   reference (W-hat) and of the time-averaged statistics (W(t)), same colour scale.

use ergodic_engine::tt::TensorTrain;

#[cfg(feature = "rerun")]
mod stream;
#[cfg(feature = "rerun")]
pub use stream::Views;

/// Pixels per side of a coverage image.
pub const COVERAGE_PX: usize = 64;

/// Longest path kept per session (older points scroll off).
pub const PATH_POINTS: usize = 2000;

/// The path is logged every this many steps (the whole strip each time, so a recording
/// grows by at most PATH_POINTS points per PATH_EVERY steps).
pub const PATH_EVERY: u64 = 25;

/// One thing to show.
pub enum Frame {
    /// A session appeared (or restarted): its reference and timing.
    Session {
        /// Session id.
        session: String,
        /// Control time step, seconds.
        dt: f64,
        /// W-hat (orthonormal cosine coefficients on the unit box).
        what: TensorTrain,
    },
    /// A step's state and command.
    Step {
        /// Session id.
        session: String,
        /// Record index.
        index: u64,
        /// Steps since the last reset.
        steps: u64,
        /// The state, domain coordinates.
        point: Vec<f64>,
        /// The commanded next point.
        next: Vec<f64>,
        /// Ergodic metric.
        metric: f64,
        /// Step compute time.
        compute_us: u32,
        /// Largest bond rank of W(t).
        w_rank: usize,
    },
    /// The time-averaged statistics, as Y(t) = Lambda^(1/2) (.) W(t) in modes' order.
    Coverage {
        /// Session id.
        session: String,
        /// Record index.
        index: u64,
        /// Steps since the last reset.
        steps: u64,
        /// Y(t).
        y: TensorTrain,
    },
    /// W(t) was reset.
    Reset {
        /// Session id.
        session: String,
        /// Record index.
        index: u64,
    },
}

/// The axis pairs shown as coverage images for dimension `d`.
pub fn coverage_pairs(d: usize) -> Vec<(usize, usize)> {
    let mut v = Vec::new();
    if d >= 2 {
        v.push((0, 1));
    }
    if d >= 3 {
        v.push((0, 2));
    }
    if d >= 5 {
        v.push((3, 4));
    }
    v
}
