//! A session directory's files as a restore reads them (`daemon/src/store/dir.rs`: `load`,
//! `read_snapshot`): `create.json`, `what.bin` and `snapshot.bin`, cut from one input by two
//! little-endian u16 lengths. Written to a temp directory and read back through the store.
#![no_main]

use std::path::PathBuf;
use std::sync::OnceLock;

use ergodic_fuzz::store::SessionDir;
use ergodic_fuzz::take;
use libfuzzer_sys::fuzz_target;

fn dir() -> &'static PathBuf {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let p = std::env::temp_dir().join(format!("ergodic-fuzz-store-{}", std::process::id()));
        std::fs::create_dir_all(&p).expect("temp dir");
        p
    })
}

fuzz_target!(|data: &[u8]| {
    let mut data = data;
    let create = take(&mut data);
    let what = take(&mut data);
    let snapshot = data;
    let p = dir();
    std::fs::write(p.join("create.json"), create).expect("write create.json");
    std::fs::write(p.join("what.bin"), what).expect("write what.bin");
    std::fs::write(p.join("snapshot.bin"), snapshot).expect("write snapshot.bin");
    let session = SessionDir::at(p.clone());
    if let Ok((_, what)) = session.load() {
        let _ = what.what.train();
    }
    if let Ok(Some(snap)) = session.read_snapshot() {
        let _ = snap.tt_state();
    }
});
