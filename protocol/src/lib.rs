//! # ergodic-protocol
//!
//! Every message between `ergodicd` and its clients, with no Zenoh session code: the key
//! expressions ([`keys`]), the messages ([`message`]), their two encodings ([`codec`]:
//! bincode for Rust peers, JSON for everyone else, strict decoding, a version in every
//! message), and the checks that turn untrusted input into values the engine may take
//! ([`validate`]; [`change`] for the requests that change a session's reference).
//! `README.md` beside this crate specifies all of it for other languages.
//! [`ros`] holds the ROS 2 messages (CDR) and names of the daemon's ROS face and MCAP files.

pub mod change;
pub mod codec;
pub mod keys;
pub mod message;
pub mod recording;
pub mod ros;
mod strict_json;
pub mod validate;

pub use change::{check_absence, check_update, check_update_with};
pub use codec::{CodecError, Encoding, decode, encode};
pub use keys::{AdminOp, KeyError, Keys, RESERVED_SESSION_IDS, check_node, check_session};
pub use message::*;
pub use validate::{
    CheckedCreate, Limits, check_create, check_create_with, check_state, stopped_reply,
};

#[cfg(test)]
mod tests;
