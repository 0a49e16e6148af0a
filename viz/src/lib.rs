//! # ergodic-viz
//!
//! Rerun views of ergodic sessions, shared by `ergodicd` (live) and `ergodic replay`
//! (recordings): a [`Sink`] whose sending never blocks a control step (a bounded queue;
//! frames that find it full are dropped and counted), the [`views`] that turn frames into
//! entities, and the [`coverage`] marginals reconstructed from the TT coefficients.

pub mod coverage;
pub mod sink;
pub mod views;

pub use sink::{APP, Show, Sink, SinkHandle, StreamOptions, Target, VizError, valid_recording_id};
#[cfg(feature = "rerun")]
pub use views::Views;
pub use views::{Frame, coverage_pairs};
