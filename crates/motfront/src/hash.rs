//! FNV-1a, the 64-bit hash the project uses for stable fingerprints and
//! seeds (scene names, cache keys, run records): the same bytes give the
//! same value on every machine and in every version.

/// The FNV-1a 64-bit offset basis: the hash of no bytes.
pub const FNV1A_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;

/// `h` (a hash so far, [`FNV1A_OFFSET`] to start) extended by `bytes`.
///
/// ```
/// use motfront::hash::{fnv1a, FNV1A_OFFSET};
/// assert_eq!(fnv1a(FNV1A_OFFSET, b"a"), 0xaf63_dc4c_8601_ec8c);
/// assert_eq!(fnv1a(fnv1a(FNV1A_OFFSET, b"a"), b"b"), fnv1a(FNV1A_OFFSET, b"ab"));
/// ```
pub fn fnv1a(h: u64, bytes: &[u8]) -> u64 {
    bytes
        .iter()
        .fold(h, |h, &b| (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3))
}
