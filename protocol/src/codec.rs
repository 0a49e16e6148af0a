//! The two encodings, in one place. Decoding is strict: a size cap first, then the version,
//! then the message, then no trailing bytes; in JSON also no repeated key and one form per
//! message (protocol/README.md, "Decoding is strict").

use thiserror::Error;

use crate::message::{Envelope, ErrorCode, ErrorReply, VERSION};

/// Largest message accepted, in bytes (a spec with 10^5 6D samples fits in about 10 MiB).
pub const MAX_MESSAGE_BYTES: usize = 16 << 20;

/// How a message is encoded; chosen per sample by its Zenoh encoding.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Encoding {
    /// bincode 2, little-endian, fixed-width integers (for Rust peers).
    Bincode,
    /// UTF-8 JSON (for everyone else).
    Json,
}

impl Encoding {
    /// The Zenoh encoding string of bincode samples.
    pub const BINCODE_MIME: &'static str = "application/x-ergodic-bincode";
    /// The Zenoh encoding string of JSON samples.
    pub const JSON_MIME: &'static str = "application/json";

    /// The encoding named by a Zenoh encoding string (parameters after `;` ignored).
    pub fn from_mime(mime: &str) -> Option<Self> {
        match mime.split(';').next().map(str::trim) {
            Some(Self::BINCODE_MIME) => Some(Self::Bincode),
            Some(Self::JSON_MIME) => Some(Self::Json),
            _ => None,
        }
    }

    /// The Zenoh encoding string of this encoding.
    pub fn mime(self) -> &'static str {
        match self {
            Self::Bincode => Self::BINCODE_MIME,
            Self::Json => Self::JSON_MIME,
        }
    }
}

/// Why bytes could not be read or written.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum CodecError {
    /// The message is over [`MAX_MESSAGE_BYTES`].
    #[error("message of {len} bytes is over the limit of {max}")]
    TooLarge {
        /// Its size.
        len: usize,
        /// The limit.
        max: usize,
    },
    /// The version is not the one this side speaks.
    #[error("protocol version {got} is not supported (this side speaks {VERSION})")]
    UnsupportedVersion {
        /// The version found.
        got: u64,
    },
    /// The bytes are not a message.
    #[error("malformed message: {0}")]
    Malformed(String),
    /// A message decoded but bytes were left over.
    #[error("{extra} trailing bytes after the message")]
    TrailingBytes {
        /// Bytes left.
        extra: usize,
    },
}

impl From<&CodecError> for ErrorReply {
    fn from(e: &CodecError) -> Self {
        let code = match e {
            CodecError::TooLarge { .. } => ErrorCode::TooLarge,
            CodecError::UnsupportedVersion { .. } => ErrorCode::UnsupportedVersion,
            CodecError::Malformed(_) | CodecError::TrailingBytes { .. } => ErrorCode::Malformed,
        };
        ErrorReply::new(code, e.to_string())
    }
}

fn config() -> impl bincode::config::Config {
    bincode::config::standard()
        .with_little_endian()
        .with_fixed_int_encoding()
        .with_limit::<MAX_MESSAGE_BYTES>()
}

/// Encodes an envelope.
pub fn encode(env: &Envelope, encoding: Encoding) -> Result<Vec<u8>, CodecError> {
    let bytes = match encoding {
        Encoding::Bincode => bincode::serde::encode_to_vec(env, config())
            .map_err(|e| CodecError::Malformed(e.to_string()))?,
        Encoding::Json => {
            serde_json::to_vec(env).map_err(|e| CodecError::Malformed(e.to_string()))?
        }
    };
    if bytes.len() > MAX_MESSAGE_BYTES {
        return Err(CodecError::TooLarge {
            len: bytes.len(),
            max: MAX_MESSAGE_BYTES,
        });
    }
    Ok(bytes)
}

/// What a bincode decoder's error means for a person writing a client (its own `Display`
/// is a Rust value: `UnexpectedEnd { additional: 2 }`).
fn bincode_why(e: &bincode::error::DecodeError) -> String {
    use bincode::error::DecodeError as E;
    match e {
        E::UnexpectedEnd { additional } => {
            format!("the bytes end {additional} byte(s) before the message does (truncated?)")
        }
        E::LimitExceeded => {
            format!("a length prefix asks for more than the {MAX_MESSAGE_BYTES}-byte limit")
        }
        E::Utf8 { inner } => format!("a string is not UTF-8 ({inner})"),
        E::InvalidBooleanValue(v) => format!("a bool is the byte {v}, not 0 or 1"),
        E::UnexpectedVariant {
            type_name, found, ..
        } => format!("variant index {found} of {type_name} does not exist"),
        E::InvalidCharEncoding(b) => format!("a char is not UTF-8 ({b:02x?})"),
        E::OutsideUsizeRange(v) => format!("a length of {v} does not fit this machine"),
        E::OtherString(s) => s.clone(),
        other => other.to_string(),
    }
}

/// Decodes an envelope strictly.
pub fn decode(bytes: &[u8], encoding: Encoding) -> Result<Envelope, CodecError> {
    if bytes.len() > MAX_MESSAGE_BYTES {
        return Err(CodecError::TooLarge {
            len: bytes.len(),
            max: MAX_MESSAGE_BYTES,
        });
    }
    match encoding {
        Encoding::Bincode => {
            let head: [u8; 2] = bytes
                .get(..2)
                .and_then(|b| b.try_into().ok())
                .ok_or_else(|| CodecError::Malformed("shorter than the 2-byte version".into()))?;
            let version = u16::from_le_bytes(head);
            if version != VERSION {
                return Err(CodecError::UnsupportedVersion {
                    got: version.into(),
                });
            }
            let (env, used): (Envelope, usize) = bincode::serde::decode_from_slice(bytes, config())
                .map_err(|e| CodecError::Malformed(bincode_why(&e)))?;
            if used != bytes.len() {
                return Err(CodecError::TrailingBytes {
                    extra: bytes.len() - used,
                });
            }
            Ok(env)
        }
        Encoding::Json => {
            let value = strict_json(bytes)?;
            match value.get("version").and_then(serde_json::Value::as_u64) {
                Some(v) if v == u64::from(VERSION) => {}
                Some(v) => return Err(CodecError::UnsupportedVersion { got: v }),
                None => {
                    return Err(CodecError::Malformed(
                        "no unsigned integer field \"version\"".into(),
                    ));
                }
            }
            check_unit_forms(&value)?;
            serde_json::from_value(value).map_err(|e| CodecError::Malformed(e.to_string()))
        }
    }
}

/// Parses JSON text strictly: like `serde_json::from_slice` (UTF-8, one value, only
/// whitespace after it), but an object with a repeated key is refused, where
/// `serde_json::Value` would keep the last one silently.
pub fn strict_json(bytes: &[u8]) -> Result<serde_json::Value, CodecError> {
    crate::strict_json::parse(bytes).map_err(|e| CodecError::Malformed(e.to_string()))
}

/// A message or an error code without fields is written as its name alone (`"list"`), never
/// as `{"list": null}` (which serde would also accept), so each message has one JSON form.
fn check_unit_forms(value: &serde_json::Value) -> Result<(), CodecError> {
    let null_tagged = |v: Option<&serde_json::Value>| {
        v.and_then(serde_json::Value::as_object)
            .filter(|o| o.len() == 1)
            .and_then(|o| o.iter().next())
            .filter(|(_, inner)| inner.is_null())
            .map(|(name, _)| name.clone())
    };
    for (at, v) in [
        ("message", value.get("message")),
        ("error.code", value.pointer("/message/error/code")),
    ] {
        if let Some(name) = null_tagged(v) {
            return Err(CodecError::Malformed(format!(
                "{at} is {{\"{name}\": null}}: a variant without fields is written as its name \
                 alone, \"{name}\" (and one with fields has them, not null)"
            )));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_encoding_names_are_fixed_and_round_trip() {
        // The wire names other languages send; changing one is a protocol change.
        assert_eq!(Encoding::Bincode.mime(), "application/x-ergodic-bincode");
        assert_eq!(Encoding::Json.mime(), "application/json");
        for enc in [Encoding::Bincode, Encoding::Json] {
            assert_eq!(Encoding::from_mime(enc.mime()), Some(enc));
            let with_schema = format!("{};charset=utf-8", enc.mime());
            assert_eq!(Encoding::from_mime(&with_schema), Some(enc));
        }
        assert_eq!(Encoding::from_mime("text/plain"), None);
        assert_eq!(Encoding::from_mime(""), None);
    }
}
