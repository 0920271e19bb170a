//! The `.bvhq` tree file: versioned, little-endian, loads back bit-exactly.
//!
//! Layout (documented in docs/formats.md):
//! ```text
//! magic   8 bytes  "BVHQTREE"
//! version u32      1
//! hlen    u32      length of the JSON header
//! header  hlen     JSON: {"info": BuildInfo, "nodes": N, "refs": R, "extra": {...}}
//! nodes   N × 32   min xyz f32, max xyz f32, a u32, b u32 with the top bit of b set for a leaf
//!                  (inner: a = left, b = right; leaf: a = first, b = count | 0x8000_0000)
//! refs    R × 28   tri u32, min xyz f32, max xyz f32
//! check   16 bytes blake3 of everything before, truncated
//! ```
//! Hand-written rather than bincode: the format is a documented contract for other tools, so
//! its bytes are spelled out here rather than left to a serialiser's conventions.

use crate::{Aabb, BuildInfo, Bvh, InputError, Node, NodeKind, Reference, Vec3};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The first eight bytes of every `.bvhq` tree file.
pub const MAGIC: &[u8; 8] = b"BVHQTREE";
/// The format version written after the magic; readers reject any other.
pub const VERSION: u32 = 1;
const LEAF_BIT: u32 = 0x8000_0000;

#[derive(Serialize, Deserialize)]
struct Header {
    info: BuildInfo,
    nodes: u64,
    refs: u64,
    /// Free-form extra data (metrics computed when the tree was written, etc.).
    #[serde(default)]
    extra: serde_json::Value,
}

fn put_vec3(out: &mut Vec<u8>, v: Vec3) {
    for c in v.to_array() {
        out.extend_from_slice(&c.to_le_bytes());
    }
}

/// Serialises a tree (with optional extra JSON, e.g. metrics) to bytes.
pub fn to_bytes(bvh: &Bvh, extra: serde_json::Value) -> Vec<u8> {
    let header = Header { info: bvh.info.clone(), nodes: bvh.nodes.len() as u64, refs: bvh.refs.len() as u64, extra };
    let hjson = serde_json::to_vec(&header).expect("header serialises");
    let mut out = Vec::with_capacity(32 + hjson.len() + bvh.nodes.len() * 32 + bvh.refs.len() * 28);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&VERSION.to_le_bytes());
    out.extend_from_slice(&(hjson.len() as u32).to_le_bytes());
    out.extend_from_slice(&hjson);
    for n in &bvh.nodes {
        put_vec3(&mut out, n.bounds.min);
        put_vec3(&mut out, n.bounds.max);
        let (a, b) = match n.kind {
            NodeKind::Inner { left, right } => (left, right),
            NodeKind::Leaf { first, count } => (first, count | LEAF_BIT),
        };
        out.extend_from_slice(&a.to_le_bytes());
        out.extend_from_slice(&b.to_le_bytes());
    }
    for r in &bvh.refs {
        out.extend_from_slice(&r.tri.to_le_bytes());
        put_vec3(&mut out, r.bounds.min);
        put_vec3(&mut out, r.bounds.max);
    }
    let check = blake3::hash(&out);
    out.extend_from_slice(&check.as_bytes()[..16]);
    out
}

struct Reader<'a> {
    bytes: &'a [u8],
    pos: usize,
    file: &'a str,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], InputError> {
        if self.bytes.len() - self.pos < n {
            return Err(InputError::at(
                self.file,
                format!("byte {}", self.pos),
                format!("file is truncated: {what} needs {n} bytes, {} left", self.bytes.len() - self.pos),
            ));
        }
        let s = &self.bytes[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }
    fn u32(&mut self, what: &str) -> Result<u32, InputError> {
        Ok(u32::from_le_bytes(self.take(4, what)?.try_into().unwrap()))
    }
    fn vec3(&mut self, what: &str) -> Result<Vec3, InputError> {
        let s = self.take(12, what)?;
        let f = |i: usize| f32::from_le_bytes(s[i * 4..i * 4 + 4].try_into().unwrap());
        Ok(Vec3::new(f(0), f(1), f(2)))
    }
}

/// Parses a tree file's bytes; `file` names it in errors. Returns the tree and the extra JSON.
pub fn from_bytes(bytes: &[u8], file: &str) -> Result<(Bvh, serde_json::Value), InputError> {
    let mut r = Reader { bytes, pos: 0, file };
    let magic = r.take(8, "magic")?;
    if magic != MAGIC {
        return Err(InputError::at(file, "byte 0", "not a bvhq tree file (bad magic)"));
    }
    let version = r.u32("version")?;
    if version != VERSION {
        return Err(InputError::at(
            file,
            "byte 8",
            format!("tree file format version {version}, this bvhq reads version {VERSION}"),
        ));
    }
    let hlen = r.u32("header length")? as usize;
    let hstart = r.pos;
    let hbytes = r.take(hlen, "JSON header")?;
    let header: Header = serde_json::from_slice(hbytes)
        .map_err(|e| InputError::at(file, format!("byte {hstart}"), format!("bad JSON header: {e}")))?;
    let body = header.nodes.saturating_mul(32).saturating_add(header.refs.saturating_mul(28)).saturating_add(16);
    if (bytes.len() - r.pos) as u64 != body {
        return Err(InputError::at(
            file,
            format!("byte {}", r.pos),
            format!(
                "header promises {} nodes and {} references ({} bytes) but {} bytes follow: truncated or corrupt",
                header.nodes,
                header.refs,
                body,
                bytes.len() - r.pos
            ),
        ));
    }
    let check_at = bytes.len() - 16;
    if blake3::hash(&bytes[..check_at]).as_bytes()[..16] != bytes[check_at..] {
        return Err(InputError::at(file, format!("byte {check_at}"), "checksum mismatch: the file is corrupt"));
    }
    let mut nodes = Vec::with_capacity(header.nodes as usize);
    for i in 0..header.nodes {
        let what = format!("node {i}");
        let min = r.vec3(&what)?;
        let max = r.vec3(&what)?;
        let a = r.u32(&what)?;
        let b = r.u32(&what)?;
        let bounds = Aabb::new(min, max);
        nodes.push(if b & LEAF_BIT != 0 { Node::leaf(bounds, a, b & !LEAF_BIT) } else { Node::inner(bounds, a, b) });
    }
    let mut refs = Vec::with_capacity(header.refs as usize);
    for i in 0..header.refs {
        let what = format!("reference {i}");
        let tri = r.u32(&what)?;
        let min = r.vec3(&what)?;
        let max = r.vec3(&what)?;
        refs.push(Reference { tri, bounds: Aabb::new(min, max) });
    }
    let bvh = Bvh { nodes, refs, info: header.info };
    // The structure (no cycles, no shared or unreachable nodes, indices and triangle ids in
    // range, finite boxes) is checked on every read, so that no command walks a corrupt tree.
    bvh.validate_structure().map_err(|e| InputError::new(file, format!("not a valid tree: {e}")))?;
    Ok((bvh, header.extra))
}

/// Writes a tree file atomically (temporary file in the same folder, then rename).
pub fn write(path: &Path, bvh: &Bvh, extra: serde_json::Value) -> std::io::Result<()> {
    write_atomic(path, &to_bytes(bvh, extra))
}

/// Reads a tree file.
pub fn read(path: &Path) -> Result<(Bvh, serde_json::Value), InputError> {
    let name = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|e| InputError::new(&name, format!("cannot read: {e}")))?;
    from_bytes(&bytes, &name)
}

/// Writes `bytes` to `path` through a temporary file and a rename, so that readers never see
/// a half-written file; follows symbolic links and writes devices and FIFOs directly
/// ([`crate::output::write_file`]). The error names the path.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    crate::output::write_file(path, bytes)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::mutate::{
        extreme_json, header_len, mutations, with_header, Mutation, Target, WordAt, EXTREME_JSON,
    };
    use crate::Scene;

    fn tree() -> (Scene, Bvh) {
        let p = vec![
            Vec3::ZERO,
            Vec3::X,
            Vec3::Y,
            Vec3::new(5.0, 0.0, 0.0),
            Vec3::new(6.0, 0.0, 0.0),
            Vec3::new(5.0, 1.0, 0.0),
        ];
        let s = Scene::new("t", "<test>", p, vec![[0, 1, 2], [3, 4, 5]]).unwrap();
        let r0 = Reference { tri: 0, bounds: s.triangle_bounds(0) };
        let r1 = Reference { tri: 1, bounds: s.triangle_bounds(1) };
        let b = Bvh {
            nodes: vec![
                Node::inner(r0.bounds.union(&r1.bounds), 1, 2),
                Node::leaf(r0.bounds, 0, 1),
                Node::leaf(r1.bounds, 1, 1),
            ],
            refs: vec![r0, r1],
            info: BuildInfo::manual(&s),
        };
        (s, b)
    }

    #[test]
    fn round_trip_is_bit_exact() {
        let (_, b) = tree();
        let bytes = to_bytes(&b, serde_json::json!({"sah": 1.5}));
        let (back, extra) = from_bytes(&bytes, "t.bvhq").unwrap();
        assert_eq!(back, b);
        assert_eq!(extra["sah"], 1.5);
        assert_eq!(to_bytes(&back, extra), bytes);
    }

    #[test]
    fn truncation_and_corruption_are_errors() {
        let (_, b) = tree();
        let bytes = to_bytes(&b, serde_json::Value::Null);
        for cut in [0, 5, 10, 14, 30, bytes.len() - 1] {
            let e = from_bytes(&bytes[..cut], "t.bvhq").unwrap_err();
            assert!(e.to_string().starts_with("t.bvhq: byte"), "{e}");
        }
        let mut bad = bytes.clone();
        let n = bad.len();
        bad[n - 20] ^= 1;
        assert!(from_bytes(&bad, "t.bvhq").unwrap_err().message.contains("checksum"));
        let mut v2 = bytes.clone();
        v2[8] = 2;
        assert!(from_bytes(&v2, "t.bvhq").unwrap_err().message.contains("version 2"));
    }

    /// Serialises `bvh` with a correct checksum (the crafted files reach the structural check).
    fn err_of(bvh: &Bvh) -> String {
        from_bytes(&to_bytes(bvh, serde_json::Value::Null), "c.bvhq").unwrap_err().to_string()
    }

    #[test]
    fn crafted_structures_are_refused_on_read() {
        let (_, good) = tree();
        // the error of reading `good` with one edit
        let err_with = |edit: &dyn Fn(&mut Bvh)| {
            let mut t = good.clone();
            edit(&mut t);
            err_of(&t)
        };
        // a 5-node tree whose node 1 is inner so that it can point at itself
        let e = err_with(&|t| t.nodes[1] = Node::inner(t.nodes[1].bounds, 1, 2));
        assert!(e.starts_with("c.bvhq: ") && e.contains("node 1") && e.contains("more than once"), "{e}");
        // a DAG: both children of the root are node 1
        let e = err_with(&|t| t.nodes[0] = Node::inner(t.nodes[0].bounds, 1, 1));
        assert!(e.contains("node 1") && e.contains("more than once"), "{e}");
        // the root is its own child
        assert!(err_with(&|t| t.nodes[0] = Node::inner(t.nodes[0].bounds, 0, 1)).contains("node 0"));
        // a triangle id past the scene's triangles
        let e = err_with(&|t| t.refs[1].tri = 7);
        assert!(e.contains("reference 1") && e.contains("triangle id 7"), "{e}");
        // an unreachable node, an empty leaf, a NaN box, a child index out of range
        assert!(err_with(&|t| t.nodes.push(t.nodes[2])).contains("node 3"));
        assert!(err_with(&|t| t.nodes[2] = Node::leaf(t.nodes[2].bounds, 1, 0)).contains("leaf 2"));
        assert!(err_with(&|t| t.nodes[2].bounds.min.y = f32::NAN).contains("node 2"));
        assert!(err_with(&|t| t.nodes[0] = Node::inner(t.nodes[0].bounds, 1, 99)).contains("child index 99"));
        // a leaf range past the references, a reference in two leaves
        assert!(err_with(&|t| t.nodes[2] = Node::leaf(t.nodes[2].bounds, 1, u32::MAX >> 1)).contains("leaf 2"));
        assert!(err_with(&|t| t.nodes[2] = Node::leaf(t.nodes[2].bounds, 0, 1)).contains("reference 0"));
        // a reference box that is NaN
        assert!(err_with(&|t| t.refs[0].bounds.max.z = f32::NAN).contains("reference 0"));
        // no nodes at all
        let e = err_with(&|t| {
            t.nodes.clear();
            t.refs.clear();
        });
        assert!(e.contains("no nodes"));
    }

    #[test]
    fn header_counts_are_checked_against_the_file_length_before_allocating() {
        let (_, b) = tree();
        let bytes = to_bytes(&b, serde_json::Value::Null);
        for (nodes, refs) in [(u64::MAX, 2), (3, u64::MAX), (1 << 40, 1 << 40), (u64::MAX / 32, 0), (4, 2), (2, 2)] {
            let crafted = with_header(&bytes, |h| {
                h["nodes"] = nodes.into();
                h["refs"] = refs.into();
            });
            let e = from_bytes(&crafted, "c.bvhq").unwrap_err().to_string();
            assert!(e.contains("c.bvhq: byte") && e.contains("header promises"), "{e}");
        }
        // a tree recorded for fewer triangles than its references name
        let crafted = with_header(&bytes, |h| h["info"]["scene_triangles"] = 1.into());
        assert!(from_bytes(&crafted, "c.bvhq").unwrap_err().to_string().contains("triangle id 1"));
    }

    /// A tree of `n` triangles in a row (a few levels, so that mutations hit inner nodes).
    fn row_tree(n: u32) -> Bvh {
        let mut p = Vec::new();
        let mut tris = Vec::new();
        for i in 0..n {
            let x = i as f32 * 2.0;
            let k = p.len() as u32;
            p.extend([Vec3::new(x, 0.0, 0.0), Vec3::new(x + 1.0, 0.0, 0.0), Vec3::new(x, 1.0, 0.0)]);
            tris.push([k, k + 1, k + 2]);
        }
        let s = Scene::new("row", "<test>", p, tris).unwrap();
        let refs: Vec<Reference> =
            (0..n).map(|t| Reference { tri: t, bounds: s.triangle_bounds(t as usize) }).collect();
        let mut nodes = Vec::new();
        fn split(nodes: &mut Vec<Node>, refs: &[Reference], first: u32, count: u32) -> u32 {
            let me = nodes.len() as u32;
            let mut b = Aabb::EMPTY;
            for r in &refs[first as usize..(first + count) as usize] {
                b.grow_aabb(&r.bounds);
            }
            nodes.push(Node::leaf(b, first, count));
            if count > 1 {
                let half = count / 2;
                let l = split(nodes, refs, first, half);
                let r = split(nodes, refs, first + half, count - half);
                nodes[me as usize] = Node::inner(b, l, r);
            }
            me
        }
        split(&mut nodes, &refs, 0, n);
        let b = Bvh { nodes, refs, info: BuildInfo::manual(&s) };
        assert_eq!(b.validate(&s), Ok(()));
        b
    }

    const EXTREME_U32: [u32; 7] = [0, 1, 2, u32::MAX, LEAF_BIT, LEAF_BIT | 1, 0x7fc0_0000];
    const FIELDS: [&str; 4] = ["nodes", "refs", "info", "extra"];
    /// The shared extreme header values, and a triangle count of 1 (below the references' ids).
    fn extreme_value(v: usize) -> serde_json::Value {
        if v < EXTREME_JSON {
            extreme_json(v)
        } else {
            serde_json::json!({"scene_triangles": 1})
        }
    }

    /// Sealed and word edits land in the node and reference records, words on their 4-byte
    /// fields; header edits replace a count, the triangle count or the free-form `extra`.
    fn apply(bytes: &[u8], m: &Mutation) -> Vec<u8> {
        let header = |h: &mut serde_json::Value, field: usize, value: usize| {
            let v = extreme_value(value);
            match FIELDS[field] {
                "info" => h["info"]["scene_triangles"] = v,
                f => h[f] = v,
            }
        };
        m.apply(bytes, &Target { body: 16 + header_len(bytes), words: WordAt::Aligned, fill: 0x5a, header: &header })
    }

    proptest::proptest! {
        #![proptest_config(proptest::test_runner::Config {
            cases: 1000, failure_persistence: None, ..proptest::test_runner::Config::default()
        })]

        /// Every mutated file is read as a tree that passes the structural check, or refused
        /// naming the file; never a panic, never an allocation beyond the file's size.
        #[test]
        fn mutated_tree_files_are_read_or_refused_naming_the_file(m in mutations(&EXTREME_U32, FIELDS.len(), EXTREME_JSON + 1)) {
            let bytes = to_bytes(&row_tree(13), serde_json::json!({"scene_source": "zoo:x"}));
            let b = apply(&bytes, &m);
            match from_bytes(&b, "m.bvhq") {
                Ok((t, _)) => {
                    proptest::prop_assert_eq!(t.validate_structure(), Ok(()));
                    proptest::prop_assert!(t.nodes.len() * 32 + t.refs.len() * 28 <= b.len());
                    // walks from the root terminate and stay in range
                    proptest::prop_assert_eq!(t.bottom_up_order().len(), t.nodes.len());
                }
                Err(e) => proptest::prop_assert!(e.to_string().starts_with("m.bvhq: "), "{}", e),
            }
        }
    }

    #[test]
    fn atomic_write_then_read() {
        let (_, b) = tree();
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("x.bvhq");
        write(&p, &b, serde_json::Value::Null).unwrap();
        assert_eq!(read(&p).unwrap().0, b);
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[cfg(unix)]
    #[test]
    fn atomic_write_goes_through_a_symlink() {
        let (_, b) = tree();
        let dir = tempfile::tempdir().unwrap();
        let real = dir.path().join("real.bvhq");
        std::fs::write(&real, b"old").unwrap();
        let link = dir.path().join("link.bvhq");
        std::os::unix::fs::symlink(&real, &link).unwrap();
        write(&link, &b, serde_json::Value::Null).unwrap();
        assert!(std::fs::symlink_metadata(&link).unwrap().file_type().is_symlink(), "the link was replaced");
        assert_eq!(read(&real).unwrap().0, b);
    }
}
