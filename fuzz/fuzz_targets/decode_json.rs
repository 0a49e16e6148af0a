//! A request in JSON, as the daemon decodes and checks it (`protocol/src/codec.rs`).
#![no_main]

use ergodic_fuzz::decode_and_check;
use ergodic_protocol::Encoding;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| decode_and_check(data, Encoding::Json));
