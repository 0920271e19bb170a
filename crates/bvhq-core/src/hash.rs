//! Content hashes, used to tie tree and ray files to the scene they were made for.

/// A 128-bit content hash written as 32 lowercase hex digits (blake3, truncated).
pub fn content_hash(parts: &[&[u8]]) -> String {
    let mut h = blake3::Hasher::new();
    for p in parts {
        h.update(&(p.len() as u64).to_le_bytes());
        h.update(p);
    }
    let out = h.finalize();
    out.as_bytes()[..16].iter().map(|b| format!("{b:02x}")).collect()
}
