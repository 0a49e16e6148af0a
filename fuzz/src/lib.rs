//! What the fuzz targets share: the daemon's store and the command line's spec-file reader,
//! compiled from their own sources (neither crate can be a dependency here: the daemon pulls
//! Zenoh, the tools Rerun), and the checks run on every input that decodes.

use ergodic_engine::spectral::Domain;
use ergodic_protocol::{
    Encoding, Envelope, Limits, Message, check_create, check_state, decode, encode,
};
use nalgebra::UnitQuaternion;

/// `daemon/src/store/`, the daemon's log, snapshot and session-file readers.
#[path = "../../daemon/src/store/mod.rs"]
#[allow(dead_code, missing_docs, unused_imports)]
pub mod store;

/// `tools/src/specfile.rs`, the command line's spec and samples reader.
#[path = "../../tools/src/specfile.rs"]
#[allow(dead_code, missing_docs)]
pub mod specfile;

/// The next part of `data`: a little-endian u16 length, then that many bytes (fewer if the
/// input ends first); `data` moves past it.
pub fn take<'a>(data: &mut &'a [u8]) -> &'a [u8] {
    let n = data
        .get(..2)
        .map_or(0, |b| usize::from(u16::from_le_bytes([b[0], b[1]])));
    let rest = data.get(2..).unwrap_or(&[]);
    let (head, tail) = rest.split_at(n.min(rest.len()));
    *data = tail;
    head
}

/// Decodes `data` as the daemon does a request, then runs every check the daemon runs next.
/// Panics (a finding) if a decoded message does not re-encode to a fixed point.
pub fn decode_and_check(data: &[u8], encoding: Encoding) {
    let Ok(env) = decode(data, encoding) else {
        return;
    };
    round_trip(&env, encoding);
    match &env.message {
        Message::CreateSession(req) => {
            let _ = check_create(req, &Limits::default());
        }
        Message::State(state) => {
            let d = match &state.observation {
                ergodic_protocol::Observation::Point(p) => p.len(),
                ergodic_protocol::Observation::Pose(_) => 6,
            };
            if (1..=32).contains(&d) {
                let domain = Domain::unit(d);
                let _ = check_state(state, &domain, None);
                if d == 6 {
                    let orientation = (3, UnitQuaternion::identity());
                    let _ = check_state(state, &domain, Some(&orientation));
                }
            }
        }
        _ => {}
    }
}

/// A decoded message encodes, and the encoding decodes and encodes to the same bytes (bytes,
/// not values, are compared: a bincode message may carry NaN, which is not equal to itself).
pub fn round_trip(env: &Envelope, encoding: Encoding) {
    let bytes = match encode(env, encoding) {
        Ok(b) => b,
        Err(e) => panic!("a decoded message does not encode: {e}"),
    };
    let again = match decode(&bytes, encoding) {
        Ok(m) => m,
        Err(e) => panic!("an encoded message does not decode: {e}"),
    };
    match encode(&again, encoding) {
        Ok(b) => assert_eq!(b, bytes, "encoding is not a fixed point"),
        Err(e) => panic!("a re-decoded message does not encode: {e}"),
    }
}
