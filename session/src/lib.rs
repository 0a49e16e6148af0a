//! # ergodic-session
//!
//! The model of one ergodic-control session, written once for everyone who runs it: the
//! daemon (`ergodicd`) steps live sessions and restores them from their logs with it, and
//! `ergodic replay --verify` rebuilds a recorded session with it and compares what it
//! computes with what was recorded. Applying a state is deterministic, so the same records
//! give the same commands bit for bit, on either side (docs/ARCHITECTURE.md). A change of the
//! reference (an update, or looks that saw nothing) is prepared off the step thread and
//! swapped in between two steps ([`prepare`], [`Session::apply_change`]).
//!
//! No I/O, no threads, no Zenoh: the daemon adds those around it.

mod agent;
mod change;
mod pinned;
pub mod record;
mod session;
mod what;

pub use agent::{AgentLast, same_bits, same_floats};
pub use change::{Current, Prepared, prepare};
pub use pinned::{pin_new, pin_nodes, pin_stored};
pub use session::{Seen, Session, same_decisions};
pub use what::compute_what;
