//! One part of a recording on disk: its header written into place, its tail read back after a
//! crash (a torn last line cut off), and the temporary files an interrupted rotation or
//! compression leaves.

use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use ergodic_protocol::recording::{RecordLine, RecordPart, parse_part_name, part_name};

use super::error::{RecordingError, corrupt, io_err};

/// Removes the temporary files of the series `base` in `dir`: a part header never renamed
/// into place (it holds no record) and an interrupted compression (its plain part is kept).
pub(super) fn remove_leftovers(dir: &Path, base: &str) -> Result<(), RecordingError> {
    for entry in std::fs::read_dir(dir).map_err(io_err(dir))? {
        let entry = entry.map_err(io_err(dir))?;
        let name = entry.file_name();
        let ours = name
            .to_str()
            .and_then(|n| n.strip_suffix(".tmp"))
            .and_then(parse_part_name)
            .is_some_and(|p| p.base == base);
        if ours {
            let path = entry.path();
            std::fs::remove_file(&path).map_err(io_err(&path))?;
            tracing::info!(file = %path.display(), "removed an unfinished recording file");
        }
    }
    Ok(())
}

/// Writes part `part`'s header to a temporary file and renames it into place; the open file
/// and its length.
pub(super) fn write_header(
    dir: &Path,
    base: &str,
    session: &str,
    part: u64,
    first_index: u64,
    now_ns: u64,
) -> Result<(File, u64), RecordingError> {
    let path = dir.join(part_name(base, part, false));
    let tmp = PathBuf::from(format!("{}.tmp", path.display()));
    let line = ergodic_session::record::to_bytes(&RecordLine::Part(RecordPart {
        session: session.to_string(),
        part,
        first_index,
        daemon_ns: now_ns,
    }))
    .map_err(|e| corrupt(&path, e.to_string()))?;
    let mut file = File::create(&tmp).map_err(io_err(&tmp))?;
    file.write_all(&line).map_err(io_err(&tmp))?;
    std::fs::rename(&tmp, &path).map_err(io_err(&path))?;
    Ok((file, line.len() as u64))
}

/// What the last part says about where the series stands.
pub(super) struct Tail {
    pub(super) session: String,
    /// When the part was opened.
    pub(super) opened_ns: u64,
    /// The last record in the series.
    pub(super) last: Option<u64>,
    /// The last record in this part.
    pub(super) last_record: Option<u64>,
    /// The part's length without a torn last line.
    pub(super) bytes: u64,
}

/// Reads a part's text: its first line says where it starts, its last complete record where
/// the series stands.
pub(super) fn read_tail(path: &Path, text: &[u8]) -> Result<Tail, RecordingError> {
    let end = text.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
    let mut lines = text[..end].split(|&b| b == b'\n').filter(|l| !l.is_empty());
    let head = lines
        .next()
        .ok_or_else(|| corrupt(path, "the part has no complete line"))?;
    let (session, opened_ns, before) = match serde_json::from_slice::<RecordLine>(head) {
        Ok(RecordLine::Create(c)) => (c.request.session, c.daemon_ns, None),
        Ok(RecordLine::Part(p)) => (p.session, p.daemon_ns, p.first_index.checked_sub(1)),
        Ok(_) => {
            return Err(corrupt(
                path,
                "the first line is neither a create nor a part header",
            ));
        }
        Err(e) => return Err(corrupt(path, format!("line 1: {e}"))),
    };
    let last_record = text[..end]
        .split(|&b| b == b'\n')
        .rev()
        .filter(|l| !l.is_empty())
        .find_map(|l| serde_json::from_slice::<RecordLine>(l).ok())
        .and_then(|l| l.index());
    Ok(Tail {
        session,
        opened_ns,
        last: last_record.or(before),
        last_record,
        bytes: end as u64,
    })
}

/// Opens the last part for appending, a torn last line cut off.
pub(super) fn open_for_append(path: &Path) -> Result<(File, Tail), RecordingError> {
    let mut f = OpenOptions::new()
        .read(true)
        .write(true)
        .open(path)
        .map_err(io_err(path))?;
    let mut text = Vec::new();
    f.read_to_end(&mut text).map_err(io_err(path))?;
    let tail = read_tail(path, &text)?;
    if tail.bytes < text.len() as u64 {
        f.set_len(tail.bytes).map_err(io_err(path))?;
        tracing::warn!(file = %path.display(), "cutting off a torn last recording line");
    }
    f.seek(SeekFrom::End(0)).map_err(io_err(path))?;
    Ok((f, tail))
}

pub(super) fn read_gz(path: &Path) -> Result<Vec<u8>, RecordingError> {
    let f = File::open(path).map_err(io_err(path))?;
    let mut text = Vec::new();
    flate2::read::MultiGzDecoder::new(f)
        .read_to_end(&mut text)
        .map_err(io_err(path))?;
    Ok(text)
}

#[cfg(test)]
mod tests {
    use super::*;
    use ergodic_protocol::recording::RecordReset;

    fn json(line: &RecordLine) -> Vec<u8> {
        let mut v = serde_json::to_vec(line).unwrap();
        v.push(b'\n');
        v
    }

    #[test]
    fn a_tail_ends_at_the_last_complete_line_and_knows_the_last_record() {
        let path = Path::new("s-1.part-3.jsonl");
        let mut text = json(&RecordLine::Part(RecordPart {
            session: "s".into(),
            part: 3,
            first_index: 10,
            daemon_ns: 77,
        }));
        // No record yet: the series stands at the record before the part's first.
        let tail = read_tail(path, &text).unwrap();
        assert_eq!((tail.last, tail.last_record), (Some(9), None));
        for index in [10, 11] {
            text.extend(json(&RecordLine::Reset(RecordReset {
                index,
                daemon_ns: 78,
            })));
        }
        let whole = text.len() as u64;
        text.extend_from_slice(br#"{"reset":{"ind"#);
        let tail = read_tail(path, &text).unwrap();
        assert_eq!(tail.session, "s");
        assert_eq!(tail.opened_ns, 77);
        assert_eq!((tail.last, tail.last_record), (Some(11), Some(11)));
        assert_eq!(tail.bytes, whole);
    }

    #[test]
    fn a_part_without_a_header_is_corrupt_and_named() {
        let path = Path::new("s-1.part-3.jsonl");
        for (text, why) in [
            (&b""[..], "no complete line"),
            (b"{\"torn", "no complete line"),
            (b"nonsense\n", "line 1"),
            (
                b"{\"reset\":{\"index\":0,\"daemon_ns\":0}}\n",
                "neither a create",
            ),
        ] {
            match read_tail(path, text) {
                Err(RecordingError::Corrupt { path: p, why: w }) => {
                    assert_eq!(p, path);
                    assert!(w.contains(why), "{w}");
                }
                Err(e) => panic!("{e}"),
                Ok(_) => panic!("{text:?} read as a part"),
            }
        }
    }
}
