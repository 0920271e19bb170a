//! The `.hits` file written by `bvhq trace --hits` (docs/formats.md, "Hit files"): t and
//! triangle id per ray, in ray order, so that two kernels or tools can be compared ray by ray.
//!
//! The reader checks the header (format, a ray count that matches the file length, checked
//! before anything is allocated), the checksum, and every distance (not NaN, not negative).

use crate::rays::{Query, RaySet};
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

/// How many rays' hits differ between two kernels' results for the same rays: closest hits by
/// triangle or distance (bits), any hits by occlusion (which occluder is found depends on the
/// tree and the kernel); a ray present in one list only counts too.
pub fn hit_differences(query: Query, a: &[Hit], b: &[Hit]) -> u64 {
    let differ = |(x, y): (&Hit, &Hit)| match query {
        Query::Closest => x.tri != y.tri || x.t.to_bits() != y.t.to_bits(),
        Query::Any => x.is_hit() != y.is_hit(),
    };
    a.iter().zip(b).filter(|&p| differ(p)).count() as u64 + a.len().abs_diff(b.len()) as u64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hit_differences_count_what_each_query_promises() {
        let h = |t: f32, tri: u32| Hit { t, tri };
        let a = [h(1.0, 3), h(2.0, Hit::NONE), h(0.5, 7), h(4.0, 1)];
        // closest: another triangle and another distance (one ulp) both count
        let b = [h(1.0, 3), h(2.0, Hit::NONE), h(0.5, 8), h(f32::from_bits(4.0f32.to_bits() + 1), 1)];
        assert_eq!(hit_differences(Query::Closest, &a, &b), 2);
        // any hit: only occlusion counts (another occluder at another distance is the same answer)
        let c = [h(3.0, 9), h(2.0, Hit::NONE), h(0.1, 2), h(2.0, Hit::NONE)];
        assert_eq!(hit_differences(Query::Any, &a, &c), 1);
        // a missing entry is a difference
        assert_eq!(hit_differences(Query::Any, &a, &c[..3]), 1);
    }
}
