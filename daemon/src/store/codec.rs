//! The bincode layout of the session's binary files (`what.bin`, `snapshot.bin`, log
//! records), and a decoder whose allocations are bounded by its input.

pub(crate) fn bincode_config() -> impl bincode::config::Config {
    bincode::config::standard()
        .with_little_endian()
        .with_fixed_int_encoding()
}

/// Decodes a `T` from the start of `bytes` as [`bincode_config`] wrote it, with what bincode
/// may allocate bounded by the input: it allocates a string's bytes before reading them, so a
/// corrupt length would otherwise abort the daemon (a 2^62-byte allocation) or take gigabytes.
/// A valid input claims exactly its own size; the limit is the first of 1, 16, 256 MiB, 4 and
/// 64 GiB that holds it (so at most max(1 MiB, 16 x the input)), and an input over 64 GiB is
/// refused.
pub(crate) fn decode_bounded<T: serde::de::DeserializeOwned>(
    bytes: &[u8],
) -> Result<(T, usize), bincode::error::DecodeError> {
    fn limited<T: serde::de::DeserializeOwned, const LIMIT: usize>(
        bytes: &[u8],
    ) -> Result<(T, usize), bincode::error::DecodeError> {
        let config = bincode::config::standard()
            .with_little_endian()
            .with_fixed_int_encoding()
            .with_limit::<LIMIT>();
        bincode::serde::decode_from_slice(bytes, config)
    }
    const MIB: usize = 1 << 20;
    match bytes.len() {
        n if n <= MIB => limited::<T, MIB>(bytes),
        n if n <= 16 * MIB => limited::<T, { 16 * MIB }>(bytes),
        n if n <= 256 * MIB => limited::<T, { 256 * MIB }>(bytes),
        n if n <= 4096 * MIB => limited::<T, { 4096 * MIB }>(bytes),
        n if n <= 65536 * MIB => limited::<T, { 65536 * MIB }>(bytes),
        _ => Err(bincode::error::DecodeError::LimitExceeded),
    }
}
