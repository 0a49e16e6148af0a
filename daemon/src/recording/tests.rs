//! The recorder as the writer thread drives it: rotation by size and age, compression,
//! retention, and a crash at each point of a rotation followed by a reopen.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::fs::OpenOptions;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use ergodic_protocol::CreateSession;
use ergodic_protocol::recording::{
    PartFiles, RecordLine, RecordReset, parse_part_name, part_name, series_parts,
};

use super::parts::read_gz;
use super::{RecordingSettings, Recordings};
use crate::stats::{Clock, Counters};

/// A clock the test moves.
struct TestClock(AtomicU64);

impl Clock for TestClock {
    fn now_ns(&self) -> u64 {
        self.0.load(Ordering::Relaxed)
    }
}

struct Fixture {
    dir: PathBuf,
    clock: Arc<TestClock>,
    counters: Arc<Counters>,
}

impl Fixture {
    fn new(name: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("ergodicd-rec-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        Self {
            dir,
            clock: Arc::new(TestClock(AtomicU64::new(1_700_000_000_000_000_000))),
            counters: Arc::new(Counters::default()),
        }
    }

    fn recordings(&self, settings: RecordingSettings) -> Recordings {
        Recordings::new(
            self.dir.clone(),
            settings,
            self.clock.clone(),
            self.counters.clone(),
        )
    }

    fn files(&self) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(&self.dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    fn pruned(&self) -> u64 {
        self.counters.recordings_pruned.load(Ordering::Relaxed)
    }

    fn advance(&self, ns: u64) {
        self.clock.0.fetch_add(ns, Ordering::Relaxed);
    }
}

impl Drop for Fixture {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

fn request() -> CreateSession {
    serde_json::from_str(
        r#"{"session": "s", "orientation": null, "spec": {"domain": {"lower": [0, 0], "upper": [1, 1]},
            "basis": {"k": 4}, "reference": {"kind": "uniform"},
            "controller": {"u_max": 0.5, "dt": 0.1, "x0": [0.5, 0.5]}}}"#,
    )
    .unwrap()
}

fn base_of(first: &Path) -> String {
    parse_part_name(first.file_name().unwrap().to_str().unwrap())
        .unwrap()
        .base
}

/// A reset line padded to `pad` bytes of JSON (a stand-in for a step of that size).
fn line(index: u64, pad: usize) -> Vec<u8> {
    let mut v = serde_json::to_vec(&RecordLine::Reset(RecordReset {
        index,
        daemon_ns: index,
    }))
    .unwrap();
    v.resize(pad.max(v.len()), b' ');
    v.push(b'\n');
    v
}

fn part_text(files: &PartFiles) -> Vec<u8> {
    let (path, gz) = files.read_from().unwrap();
    if gz {
        read_gz(path).unwrap()
    } else {
        std::fs::read(path).unwrap()
    }
}

/// Every record index in the series in part order; each part's first line checked.
fn read_series(dir: &Path, base: &str) -> Vec<u64> {
    let mut out: Vec<u64> = Vec::new();
    for (n, files) in series_parts(dir, base).unwrap() {
        let text = part_text(&files);
        let mut lines = text.split(|&b| b == b'\n').filter(|l| !l.is_empty());
        match serde_json::from_slice::<RecordLine>(lines.next().unwrap()).unwrap() {
            RecordLine::Create(_) => assert_eq!(n, 0),
            RecordLine::Part(p) => {
                assert_eq!(p.part, n);
                assert_eq!(p.session, "s");
                assert_eq!(p.first_index, out.len() as u64, "part {n}");
            }
            other => panic!("{other:?}"),
        }
        for l in lines {
            let rec: RecordLine = serde_json::from_slice(l).unwrap();
            out.push(rec.index().unwrap());
        }
    }
    out
}

fn settings(max_file_bytes: u64) -> RecordingSettings {
    RecordingSettings {
        max_file_bytes,
        max_file_age: Duration::from_secs(3600),
        retain_bytes: u64::MAX,
        retain_files: u64::MAX,
        compress: false,
    }
}

#[test]
fn a_part_is_closed_before_a_record_would_take_it_past_the_size() {
    let f = Fixture::new("size");
    let mut r = f.recordings(settings(1000)).create(&request()).unwrap();
    let base = base_of(&r.first_part());
    for i in 0..30 {
        r.append(i, &line(i, 99)).unwrap();
    }
    let open = part_name(&base, r.part(), false);
    r.finish();
    let files = f.files();
    assert!(files.len() >= 3, "{files:?}");
    for name in &files {
        let len = std::fs::metadata(f.dir.join(name)).unwrap().len();
        assert!(len <= 1000, "{name}: {len} bytes");
        // Closed parts are full: one more record would not have fitted.
        if *name != open {
            assert!(len + 100 > 1000, "{name}: {len} bytes");
        }
    }
    assert_eq!(read_series(&f.dir, &base), (0..30).collect::<Vec<_>>());
    assert_eq!(f.pruned(), 0);
}

#[test]
fn a_part_is_closed_at_the_first_record_after_it_is_max_age_old() {
    let f = Fixture::new("age");
    let mut s = settings(u64::MAX);
    s.max_file_age = Duration::from_secs(60);
    let mut r = f.recordings(s).create(&request()).unwrap();
    let base = base_of(&r.first_part());
    r.append(0, &line(0, 0)).unwrap();
    f.advance(59_999_999_999);
    r.append(1, &line(1, 0)).unwrap();
    assert_eq!(r.part(), 0);
    f.advance(1);
    r.append(2, &line(2, 0)).unwrap();
    assert_eq!(r.part(), 1);
    // An idle part stays open: the record that finds it old closes it.
    f.advance(3_600_000_000_000);
    assert_eq!(r.part(), 1);
    r.append(3, &line(3, 0)).unwrap();
    assert_eq!(r.part(), 2);
    r.finish();
    assert_eq!(read_series(&f.dir, &base), vec![0, 1, 2, 3]);
}

#[test]
fn closed_parts_are_gzipped_and_read_back_byte_for_byte() {
    let f = Fixture::new("gzip");
    let mut s = settings(2000);
    s.compress = true;
    let mut r = f.recordings(s).create(&request()).unwrap();
    let base = base_of(&r.first_part());
    let mut written: Vec<Vec<u8>> = Vec::new();
    for i in 0..40 {
        let l = line(i, 150);
        r.append(i, &l).unwrap();
        written.push(l);
    }
    r.finish();
    let files = f.files();
    let plain = files.iter().filter(|n| n.ends_with(".jsonl")).count();
    let gz = files.iter().filter(|n| n.ends_with(".jsonl.gz")).count();
    assert_eq!(plain, 1, "only the open part is plain: {files:?}");
    assert!(gz >= 2, "{files:?}");
    assert!(files.iter().all(|n| !n.ends_with(".tmp")), "{files:?}");
    // Decompressed, the parts hold exactly the lines written, in order.
    let mut body = Vec::new();
    for (_, files) in series_parts(&f.dir, &base).unwrap() {
        let text = part_text(&files);
        let at = text.iter().position(|&b| b == b'\n').unwrap() + 1;
        body.extend_from_slice(&text[at..]);
    }
    assert_eq!(body, written.concat());
}

#[test]
fn the_oldest_closed_parts_beyond_the_retention_are_deleted_and_counted() {
    let f = Fixture::new("retain");
    let mut s = settings(1000);
    s.retain_files = 2;
    let mut r = f.recordings(s).create(&request()).unwrap();
    let base = base_of(&r.first_part());
    for i in 0..60 {
        r.append(i, &line(i, 99)).unwrap();
    }
    let open = r.part();
    r.finish();
    let parts: Vec<u64> = series_parts(&f.dir, &base).unwrap().into_keys().collect();
    // The open part and the two closed parts before it are left; every other part was
    // deleted, each counted once.
    assert_eq!(parts, vec![open - 2, open - 1, open]);
    assert_eq!(f.pruned(), open - 2);

    // By bytes: closed parts of 900-1000 bytes each, 2500 bytes kept: two of them.
    let g = Fixture::new("retain-bytes");
    let mut s = settings(1000);
    s.retain_bytes = 2500;
    let mut r = g.recordings(s).create(&request()).unwrap();
    for i in 0..60 {
        r.append(i, &line(i, 99)).unwrap();
    }
    let open = r.part();
    r.finish();
    assert_eq!(g.files().len(), 3, "{:?}", g.files());
    assert_eq!(g.pruned(), open - 2);
}

/// Puts the files as a crash at each point of a rotation would leave them, then reopens
/// the series as a restore does and appends from the record after the last one found.
#[test]
fn a_crash_between_parts_loses_and_duplicates_no_record() {
    // 1: the new part's header written but not yet renamed into place.
    // 2: the new part in place, the record that opened it not yet written.
    // 3: the closed part compressed, its plain form not yet removed.
    // 4: a compression interrupted (its .gz.tmp half written).
    for crash in 1..=4 {
        let f = Fixture::new(&format!("crash{crash}"));
        let mut s = settings(1000);
        s.compress = true;
        let recs = f.recordings(s);
        let mut r = recs.create(&request()).unwrap();
        let first = r.first_part();
        let base = base_of(&first);
        let mut next = 0;
        while r.part() < 2 {
            r.append(next, &line(next, 99)).unwrap();
            next += 1;
        }
        r.settle();
        drop(r);
        // Records 0..next are in the series, the last of them alone in part 2.
        let open = f.dir.join(part_name(&base, 2, false));
        let closed = f.dir.join(part_name(&base, 1, false));
        let closed_gz = f.dir.join(part_name(&base, 1, true));
        let text = std::fs::read(&open).unwrap();
        let head = text.iter().position(|&b| b == b'\n').unwrap() + 1;
        let mut expect_last = next - 1;
        match crash {
            1 => {
                std::fs::write(format!("{}.tmp", open.display()), &text[..head]).unwrap();
                std::fs::remove_file(&open).unwrap();
                std::fs::write(&closed, read_gz(&closed_gz).unwrap()).unwrap();
                std::fs::remove_file(&closed_gz).unwrap();
                expect_last -= 1;
            }
            2 => {
                std::fs::write(&open, &text[..head]).unwrap();
                expect_last -= 1;
            }
            3 => std::fs::write(&closed, read_gz(&closed_gz).unwrap()).unwrap(),
            _ => {
                std::fs::write(&closed, read_gz(&closed_gz).unwrap()).unwrap();
                let gz = std::fs::read(&closed_gz).unwrap();
                std::fs::remove_file(&closed_gz).unwrap();
                let tmp = format!("{}.tmp", closed_gz.display());
                std::fs::write(&tmp, &gz[..gz.len() / 2]).unwrap();
            }
        }
        let (mut r, last) = recs.reopen(&first).unwrap();
        assert_eq!(last, Some(expect_last), "crash {crash}");
        // A restore appends the logged records from the first one not recorded.
        for j in expect_last + 1..next + 25 {
            r.append(j, &line(j, 99)).unwrap();
        }
        r.finish();
        assert_eq!(
            read_series(&f.dir, &base),
            (0..next + 25).collect::<Vec<_>>(),
            "crash {crash}"
        );
        let files = f.files();
        assert!(
            files.iter().all(|n| !n.ends_with(".tmp")),
            "crash {crash}: {files:?}"
        );
        assert_eq!(
            files.iter().filter(|n| n.ends_with(".jsonl")).count(),
            1,
            "crash {crash}: {files:?}"
        );
    }
}

#[test]
fn a_reopened_series_ends_where_its_last_complete_record_is() {
    let f = Fixture::new("reopen");
    let recs = f.recordings(settings(1000));
    let r = recs.create(&request()).unwrap();
    let first = r.first_part();
    let base = base_of(&first);
    drop(r);
    // Nothing recorded yet.
    let (mut r, last) = recs.reopen(&first).unwrap();
    assert_eq!(last, None);
    for i in 0..12 {
        r.append(i, &line(i, 99)).unwrap();
    }
    let open = f.dir.join(part_name(&base, r.part(), false));
    assert!(r.part() >= 1);
    r.finish();
    // A torn last line is cut off.
    let mut file = OpenOptions::new().append(true).open(&open).unwrap();
    file.write_all(br#"{"reset":{"index":12,"daem"#).unwrap();
    let (_, last) = recs.reopen(&first).unwrap();
    assert_eq!(last, Some(11));
    assert!(
        !std::fs::read_to_string(&open)
            .unwrap()
            .contains("\"index\":12")
    );
    // A name that is not a first part is refused, naming the file.
    let e = recs.reopen(&open).err().unwrap().to_string();
    assert!(e.contains("first part") && e.contains(&base), "{e}");
}
