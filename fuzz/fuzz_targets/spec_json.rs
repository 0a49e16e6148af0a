//! A spec in JSON: alone (`engine/src/spec.rs`), and inside a create request as the daemon
//! keeps it in `create.json` and checks it against its limits.
#![no_main]

use ergodic_engine::spec::Spec;
use ergodic_protocol::{CreateSession, Limits, check_create};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(spec) = serde_json::from_slice::<Spec>(data) {
        let _ = spec.validate();
        // What a JSON spec decodes to, encodes and decodes again the same.
        let text = serde_json::to_vec(&spec).expect("a decoded spec encodes");
        let again: Spec = serde_json::from_slice(&text).expect("an encoded spec decodes");
        assert_eq!(serde_json::to_vec(&again).ok(), Some(text));
    }
    if let Ok(req) = serde_json::from_slice::<CreateSession>(data) {
        let _ = check_create(&req, &Limits::default());
    }
});
