//! What an owner sends its standby on `<prefix>/node/<standby>/replica`, and the answer:
//! a batch of copies, log records, snapshots and deletions, each for one session, and for
//! each session the record the standby's copy needs next (or that it needs the whole copy
//! again). Daemon to daemon: bincode, bounded on decoding like the daemon's own files.

use serde::{Deserialize, Serialize};

use crate::store::{SessionCopy, bincode_config, decode_bounded};

/// The largest batch a standby reads (a copy carries W-hat and a snapshot).
pub(crate) const MAX_BATCH_BYTES: usize = 256 << 20;

/// One batch from an owner.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(crate) struct Batch {
    /// The owner's node name.
    pub(crate) owner: String,
    /// The owner's arithmetic ([`arch`]): a standby with other kernels computes other bits.
    pub(crate) arch: String,
    /// Every session the owner has, when it sends the list (after its standby appeared,
    /// changed or failed to answer): the standby drops the copies of any other.
    pub(crate) sessions: Option<Vec<String>>,
    /// In order.
    pub(crate) items: Vec<Item>,
}

/// One session's part of a batch.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(crate) enum Item {
    /// The session's files, replacing the standby's copy.
    Copy {
        /// The session.
        session: String,
        /// Its files.
        copy: SessionCopy,
    },
    /// Log records `first..`, framed as in the log.
    Records {
        /// The session.
        session: String,
        /// The first record's index.
        first: u64,
        /// The frames.
        frames: Vec<u8>,
    },
    /// A snapshot the owner wrote (`snapshot.bin`'s bytes).
    Snapshot {
        /// The session.
        session: String,
        /// The bytes.
        bytes: Vec<u8>,
    },
    /// The session was deleted.
    Delete {
        /// The session.
        session: String,
    },
}

impl Item {
    /// The session the item is about.
    pub(crate) fn session(&self) -> &str {
        match self {
            Self::Copy { session, .. }
            | Self::Records { session, .. }
            | Self::Snapshot { session, .. }
            | Self::Delete { session } => session,
        }
    }
}

/// The standby's answer: for each session of the batch, the index its copy needs next, or
/// `None` when it needs the whole copy (a gap, or no copy yet); or why it took nothing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(crate) enum Ack {
    /// Taken.
    Taken(Vec<(String, Option<u64>)>),
    /// Refused whole (not this standby's owner, a takeover done, a bad batch).
    Refused(String),
}

/// Encodes a batch or an answer.
pub(crate) fn encode<T: Serialize>(value: &T) -> Vec<u8> {
    // Writing into a Vec cannot fail, and neither type has a map or an unsized field.
    bincode::serde::encode_to_vec(value, bincode_config()).unwrap_or_default()
}

/// Decodes a batch or an answer, refusing trailing bytes and batches over
/// [`MAX_BATCH_BYTES`].
pub(crate) fn decode<T: serde::de::DeserializeOwned>(bytes: &[u8]) -> Result<T, String> {
    if bytes.len() > MAX_BATCH_BYTES {
        return Err(format!(
            "{} bytes, more than the {MAX_BATCH_BYTES} a batch may hold",
            bytes.len()
        ));
    }
    let (v, used) = decode_bounded::<T>(bytes).map_err(|e| e.to_string())?;
    if used != bytes.len() {
        return Err(format!("{} trailing bytes", bytes.len() - used));
    }
    Ok(v)
}

/// The arithmetic this daemon computes with: the CPU architecture and the vector features
/// faer's kernels are chosen by at run time. Two daemons that say the same compute the same
/// bits; a standby that says otherwise continues a session close to, not bit for bit as,
/// its owner would have.
pub(crate) fn arch() -> String {
    #[allow(unused_mut)]
    let mut s = std::env::consts::ARCH.to_string();
    #[cfg(target_arch = "x86_64")]
    for (f, on) in [
        ("avx2", std::arch::is_x86_feature_detected!("avx2")),
        ("fma", std::arch::is_x86_feature_detected!("fma")),
        ("avx512f", std::arch::is_x86_feature_detected!("avx512f")),
    ] {
        if on {
            s.push('+');
            s.push_str(f);
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_batch_round_trips_and_bad_bytes_are_refused() {
        let b = Batch {
            owner: "a".into(),
            arch: arch(),
            sessions: Some(vec!["s".into()]),
            items: vec![
                Item::Records {
                    session: "s".into(),
                    first: 3,
                    frames: vec![1, 2, 3],
                },
                Item::Delete {
                    session: "t".into(),
                },
            ],
        };
        let bytes = encode(&b);
        assert_eq!(decode::<Batch>(&bytes).unwrap(), b);
        assert_eq!(b.items[1].session(), "t");
        let mut long = bytes.clone();
        long.push(0);
        assert!(decode::<Batch>(&long).unwrap_err().contains("trailing"));
        assert!(decode::<Batch>(&bytes[..bytes.len() - 2]).is_err());
        // A length the bytes cannot hold is refused without allocating it.
        let mut huge = bytes.clone();
        huge[..8].copy_from_slice(&u64::MAX.to_le_bytes());
        assert!(decode::<Batch>(&huge).is_err());
        assert!(arch().starts_with(std::env::consts::ARCH));
    }
}
