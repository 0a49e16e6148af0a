//! A session's write-ahead log as a restore reads it (`daemon/src/store/wal.rs`: `read_wal`,
//! `parse_record`). The input's first byte picks which of the first 8 frames keep the CRC
//! they carry (the others get a correct one, so the fuzzer reaches the payload's decoder),
//! the second how many log files (1-3) the rest is cut into. Written to a temp directory;
//! a log that reads must read again the same (cutting off a torn tail is durable).
#![no_main]

use std::path::PathBuf;
use std::sync::OnceLock;

use ergodic_fuzz::store::{SessionDir, WalRecord, frame};
use libfuzzer_sys::fuzz_target;

fn dir() -> &'static PathBuf {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let p = std::env::temp_dir().join(format!("ergodic-fuzz-wal-{}", std::process::id()));
        std::fs::create_dir_all(&p).expect("temp dir");
        p
    })
}

/// Gives every frame that fits a correct CRC, except those `keep` names.
fn fix_crcs(bytes: &mut [u8], keep: u8) {
    let mut at = 0;
    let mut k = 0;
    while at + 8 <= bytes.len() {
        let len = u32::from_le_bytes([bytes[at], bytes[at + 1], bytes[at + 2], bytes[at + 3]]);
        let end = at + 8 + len as usize;
        if end > bytes.len() {
            break;
        }
        if k >= 8 || keep & (1 << k) == 0 {
            let crc = crc32fast::hash(&bytes[at + 8..end]);
            bytes[at + 4..at + 8].copy_from_slice(&crc.to_le_bytes());
        }
        at = end;
        k += 1;
    }
}

fn framed(records: &[WalRecord]) -> Vec<u8> {
    let mut out = Vec::new();
    let mut buf = Vec::new();
    for r in records {
        frame(r, &mut buf);
        out.extend_from_slice(&buf);
    }
    out
}

fuzz_target!(|data: &[u8]| {
    let (Some(&keep), Some(&files)) = (data.first(), data.get(1)) else {
        return;
    };
    let body = &data[2..];
    let files = 1 + usize::from(files % 3);
    let p = dir();
    for entry in std::fs::read_dir(p).expect("read temp dir").flatten() {
        let _ = std::fs::remove_file(entry.path());
    }
    let chunk = body.len().div_ceil(files).max(1);
    for (i, part) in body.chunks(chunk).enumerate() {
        let mut part = part.to_vec();
        fix_crcs(&mut part, keep);
        let name = format!("wal-{:020}.log", 10 * i);
        std::fs::write(p.join(name), part).expect("write log");
    }
    let session = SessionDir::at(p.clone());
    if let Ok(first) = session.read_wal() {
        let again = session
            .read_wal()
            .expect("a log that read once reads again");
        assert_eq!(framed(&first), framed(&again), "the second read differs");
    }
});
