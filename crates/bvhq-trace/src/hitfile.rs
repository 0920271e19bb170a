//! The `.hits` file written by `bvhq trace --hits` (docs/formats.md, "Hit files"): t and
//! triangle id per ray, in ray order, so that two kernels or tools can be compared ray by ray.
//!
//! The reader checks the header (format, a ray count that matches the file length, checked
//! before anything is allocated), the checksum, and every distance (not NaN, not negative).

use crate::rays::RaySet;
use crate::scalar::Hit;
use bvhq_core::InputError;
use std::path::Path;

/// The first eight bytes of every `.hits` file.
pub const MAGIC: &[u8; 8] = b"BVHQHITS";
/// The format version written after the magic; readers reject any other.
pub const VERSION: u32 = 1;

/// The file's bytes for `hits` of `rays` (one per ray, in ray order), with `extra` (the tree
/// and kernel, say) recorded in the JSON header.
pub fn to_bytes(rays: &RaySet, hits: &[Hit], extra: serde_json::Value) -> Vec<u8> {
    let header = serde_json::json!({
        "format": "bvhq-hits", "scene_hash": rays.header.scene_hash, "kind": rays.header.kind,
        "query": rays.header.query, "rays": hits.len(), "extra": extra,
    });
    let hj = serde_json::to_vec(&header).expect("header serialises");
    let mut out = Vec::with_capacity(16 + hj.len() + 8 * hits.len() + 16);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&VERSION.to_le_bytes());
    out.extend_from_slice(&(hj.len() as u32).to_le_bytes());
    out.extend_from_slice(&hj);
    for h in hits {
        out.extend_from_slice(&h.t.to_le_bytes());
        out.extend_from_slice(&h.tri.to_le_bytes());
    }
    let check = blake3::hash(&out);
    out.extend_from_slice(&check.as_bytes()[..16]);
    out
}

/// Writes atomically (through links; devices and FIFOs directly); the error names the path.
pub fn write(path: &Path, rays: &RaySet, hits: &[Hit], extra: serde_json::Value) -> std::io::Result<()> {
    bvhq_core::treefile::write_atomic(path, &to_bytes(rays, hits, extra))
}

/// Reads the hits back (header JSON and hits); every problem is an [`InputError`] naming
/// `file` and the place.
pub fn from_bytes(bytes: &[u8], file: &str) -> Result<(serde_json::Value, Vec<Hit>), InputError> {
    if bytes.len() < 32 || &bytes[..8] != MAGIC {
        return Err(InputError::at(file, "byte 0", "not a bvhq hits file (bad magic or too short)"));
    }
    let version = u32::from_le_bytes(bytes[8..12].try_into().unwrap());
    if version != VERSION {
        return Err(InputError::at(file, "byte 8", format!("hits file version {version}, this bvhq reads {VERSION}")));
    }
    let hlen = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
    if bytes.len() < 16 + hlen + 16 {
        return Err(InputError::at(file, "byte 16", "truncated header"));
    }
    let header: serde_json::Value = serde_json::from_slice(&bytes[16..16 + hlen])
        .map_err(|e| InputError::at(file, "byte 16", format!("bad JSON header: {e}")))?;
    if header["format"] != "bvhq-hits" {
        return Err(InputError::at(
            file,
            "byte 16",
            format!("header format {} is not \"bvhq-hits\"", header["format"]),
        ));
    }
    let n = header["rays"]
        .as_u64()
        .ok_or_else(|| InputError::at(file, "byte 16", "header has no ray count (\"rays\": a number)"))?;
    let body = &bytes[16 + hlen..bytes.len() - 16];
    if body.len() as u64 != n.saturating_mul(8) {
        return Err(InputError::at(
            file,
            format!("byte {}", 16 + hlen),
            format!("header promises {n} rays but {} bytes of hits follow: truncated or corrupt", body.len()),
        ));
    }
    let check_at = bytes.len() - 16;
    if blake3::hash(&bytes[..check_at]).as_bytes()[..16] != bytes[check_at..] {
        return Err(InputError::at(file, format!("byte {check_at}"), "checksum mismatch: the file is corrupt"));
    }
    let mut hits = Vec::with_capacity(body.len() / 8);
    for (i, c) in body.chunks_exact(8).enumerate() {
        let h = Hit {
            t: f32::from_le_bytes(c[..4].try_into().unwrap()),
            tri: u32::from_le_bytes(c[4..].try_into().unwrap()),
        };
        if h.t.is_nan() || h.t < 0.0 {
            return Err(InputError::at(
                file,
                format!("hit {i} (byte {})", 16 + hlen + 8 * i),
                format!("distance {} is NaN or negative", h.t),
            ));
        }
        hits.push(h);
    }
    Ok((header, hits))
}
