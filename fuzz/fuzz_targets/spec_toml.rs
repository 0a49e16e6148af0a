//! A spec file in TOML, read and validated as `ergodic explore` reads it
//! (`tools/src/specfile.rs`, `engine/src/spec.rs`).
#![no_main]

use ergodic_fuzz::specfile;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data)
        && let Ok(spec) = specfile::parse_spec(text)
    {
        let _ = spec.validate();
    }
});
