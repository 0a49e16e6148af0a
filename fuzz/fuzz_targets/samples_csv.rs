//! A demonstration-samples CSV, as `ergodic` reads the file a spec names
//! (`tools/src/specfile.rs`).
#![no_main]

use std::path::Path;

use ergodic_fuzz::specfile;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = specfile::parse_samples(text, Path::new("samples.csv"));
    }
});
