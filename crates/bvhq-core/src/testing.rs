//! Support for tests across crates: small generated scenes (random soups, clusters, grids),
//! deterministic from the seed, and [`mutate`], the mutations that the tests of the binary
//! file readers (trees, rays, hits) apply to good files.

use crate::{rng::Rng, Scene, Vec3};

/// `n` random triangles in the unit cube, each with edges up to `size`.
pub fn random_soup(n: usize, size: f32, seed: u64) -> Scene {
    let mut r = Rng::new(seed);
    let mut p = Vec::with_capacity(3 * n);
    for _ in 0..n {
        let c = Vec3::new(r.f32(), r.f32(), r.f32());
        for _ in 0..3 {
            p.push(c + size * Vec3::new(r.f32() - 0.5, r.f32() - 0.5, r.f32() - 0.5));
        }
    }
    let idx = (0..n as u32).map(|t| [3 * t, 3 * t + 1, 3 * t + 2]).collect();
    Scene::new(format!("soup{n}"), format!("test:soup:{n}:{seed}"), p, idx).unwrap()
}

/// A soup with awkward cases mixed in: exact duplicates, coincident triangles, collinear
/// (zero-area) and point triangles, and very long thin slivers.
pub fn awkward_soup(n: usize, seed: u64) -> Scene {
    let base = random_soup(n.max(4), 0.1, seed);
    let mut p = base.positions.clone();
    let mut idx = base.indices.clone();
    let mut r = Rng::new(seed ^ 0xABCD);
    for k in 0..n / 4 + 1 {
        let t = idx[r.below(idx.len() as u64) as usize];
        idx.push(t); // exact duplicate
        let a = Vec3::new(r.f32(), r.f32(), r.f32());
        let v = p.len() as u32;
        p.push(a);
        p.push(a + Vec3::X * 0.1);
        p.push(a + Vec3::X * 0.2); // collinear
        idx.push([v, v + 1, v + 2]);
        idx.push([v, v, v]); // a point
        let b = Vec3::new(r.f32(), r.f32(), r.f32());
        let w = p.len() as u32;
        p.push(b);
        p.push(b + Vec3::new(0.9, 0.0, 0.0));
        p.push(b + Vec3::new(0.0, 1e-4, 0.0)); // sliver
        idx.push([w, w + 1, w + 2]);
        if k % 2 == 0 {
            idx.push([w, w + 2, w + 1]); // coincident, reversed winding
        }
    }
    Scene::new(format!("awkward{n}"), format!("test:awkward:{n}:{seed}"), p, idx).unwrap()
}

/// `clusters` well separated groups of `per` small triangles (a tree can split them cleanly).
pub fn clustered(clusters: usize, per: usize, seed: u64) -> Scene {
    let mut r = Rng::new(seed);
    let mut p = Vec::new();
    let mut idx = Vec::new();
    for c in 0..clusters {
        let centre = Vec3::new(c as f32 * 10.0, 0.0, 0.0);
        for _ in 0..per {
            let v = p.len() as u32;
            let q = centre + Vec3::new(r.f32(), r.f32(), r.f32());
            p.push(q);
            p.push(q + Vec3::new(0.1, 0.0, 0.0));
            p.push(q + Vec3::new(0.0, 0.1, 0.05));
            idx.push([v, v + 1, v + 2]);
        }
    }
    Scene::new(format!("clustered{clusters}x{per}"), "test:clustered", p, idx).unwrap()
}

/// A closed icosphere of radius 1 at the origin with `subdivisions` levels (20·4^s triangles).
pub fn icosphere(subdivisions: u32) -> Scene {
    let t = (1.0 + 5f32.sqrt()) / 2.0;
    let mut p: Vec<Vec3> = [
        (-1.0, t, 0.0),
        (1.0, t, 0.0),
        (-1.0, -t, 0.0),
        (1.0, -t, 0.0),
        (0.0, -1.0, t),
        (0.0, 1.0, t),
        (0.0, -1.0, -t),
        (0.0, 1.0, -t),
        (t, 0.0, -1.0),
        (t, 0.0, 1.0),
        (-t, 0.0, -1.0),
        (-t, 0.0, 1.0),
    ]
    .iter()
    .map(|&(x, y, z)| Vec3::new(x, y, z).normalize())
    .collect();
    let mut f: Vec<[u32; 3]> = vec![
        [0, 11, 5],
        [0, 5, 1],
        [0, 1, 7],
        [0, 7, 10],
        [0, 10, 11],
        [1, 5, 9],
        [5, 11, 4],
        [11, 10, 2],
        [10, 7, 6],
        [7, 1, 8],
        [3, 9, 4],
        [3, 4, 2],
        [3, 2, 6],
        [3, 6, 8],
        [3, 8, 9],
        [4, 9, 5],
        [2, 4, 11],
        [6, 2, 10],
        [8, 6, 7],
        [9, 8, 1],
    ];
    for _ in 0..subdivisions {
        let mut mid = std::collections::HashMap::new();
        let mut midpoint = |a: u32, b: u32, p: &mut Vec<Vec3>| -> u32 {
            let key = (a.min(b), a.max(b));
            *mid.entry(key).or_insert_with(|| {
                p.push(((p[a as usize] + p[b as usize]) * 0.5).normalize());
                p.len() as u32 - 1
            })
        };
        let mut nf = Vec::with_capacity(f.len() * 4);
        for [a, b, c] in f {
            let ab = midpoint(a, b, &mut p);
            let bc = midpoint(b, c, &mut p);
            let ca = midpoint(c, a, &mut p);
            nf.extend_from_slice(&[[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]);
        }
        f = nf;
    }
    Scene::new(format!("icosphere{subdivisions}"), "test:icosphere", p, f).unwrap()
}

/// Mutations of the binary files that share one layout (`.bvhq` trees, `.rays`, `.hits`):
/// a 12-byte magic and version, the JSON header's length as a little-endian `u32`, the JSON
/// header, the body, and a 16-byte BLAKE3 checksum of everything before it (see
/// docs/formats.md). The tests of their readers apply them to good files and check that every
/// result is read back as something valid or refused naming the file.
///
/// The helpers expect a well-formed file to start from and panic otherwise (they are for tests).
pub mod mutate {
    /// The length of the trailing checksum.
    pub const CHECKSUM: usize = 16;

    /// The length of the JSON header (bytes 12..16).
    pub fn header_len(bytes: &[u8]) -> usize {
        u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize
    }

    /// Recomputes the checksum over everything before it, so that a reader's checks past the
    /// checksum see an edit.
    pub fn reseal(mut bytes: Vec<u8>) -> Vec<u8> {
        let n = bytes.len() - CHECKSUM;
        let h = blake3::hash(&bytes[..n]);
        bytes[n..].copy_from_slice(&h.as_bytes()[..CHECKSUM]);
        bytes
    }

    /// Rewrites the JSON header with `edit` (its length and the checksum recomputed).
    pub fn with_header(bytes: &[u8], edit: impl FnOnce(&mut serde_json::Value)) -> Vec<u8> {
        let hlen = header_len(bytes);
        let mut h: serde_json::Value = serde_json::from_slice(&bytes[16..16 + hlen]).unwrap();
        edit(&mut h);
        let hj = serde_json::to_vec(&h).unwrap();
        let mut out = bytes[..12].to_vec();
        out.extend_from_slice(&(hj.len() as u32).to_le_bytes());
        out.extend_from_slice(&hj);
        out.extend_from_slice(&bytes[16 + hlen..]);
        reseal(out)
    }

    /// How many values [`extreme_json`] has.
    pub const EXTREME_JSON: usize = 6;

    /// Header values that probe a reader's checks, numbered `0..EXTREME_JSON`: the largest
    /// count, zero, a negative number, null, a count whose records would take terabytes, and a
    /// string where a number belongs.
    pub fn extreme_json(v: usize) -> serde_json::Value {
        match v {
            0 => serde_json::json!(u64::MAX),
            1 => serde_json::json!(0),
            2 => serde_json::json!(-1),
            3 => serde_json::Value::Null,
            4 => serde_json::json!(1u64 << 40),
            _ => serde_json::json!("x"),
        }
    }

    /// One mutation. Positions and lengths are taken modulo what the file allows, so that any
    /// value drawn applies to any file.
    #[derive(Clone, Debug)]
    pub enum Mutation {
        /// one bit flipped anywhere (the checksum then fails, or the magic or header)
        Flip {
            /// byte offset (modulo the file length)
            at: usize,
            /// bit number in that byte (modulo 8)
            bit: u8,
        },
        /// the file cut short
        Truncate {
            /// the new length (modulo the file length, so always shorter)
            len: usize,
        },
        /// `n` bytes of [`Target::fill`] appended
        Append {
            /// number of bytes appended
            n: usize,
        },
        /// a byte from [`Target::body`] on changed and the checksum recomputed, so that the
        /// parser past the checksum sees it
        Sealed {
            /// byte offset from [`Target::body`] (modulo the body's length)
            at: usize,
            /// the new byte
            value: u8,
        },
        /// a 4-byte word replaced by an extreme value, checksum recomputed
        Word {
            /// word position, placed as [`Target::words`] says
            at: usize,
            /// the extreme value written (little-endian)
            value: u32,
        },
        /// a header field replaced by an extreme value (both by index, as
        /// [`Target::header`] reads them), checksum recomputed
        Header {
            /// which header field, numbered as [`Target::header`] numbers them
            field: usize,
            /// which extreme value, numbered as [`Target::header`] numbers them
            value: usize,
        },
    }

    /// Where in a file a [`Mutation::Word`] lands.
    #[derive(Clone, Copy, Debug)]
    pub enum WordAt {
        /// on a 4-byte boundary of the body, from [`Target::body`] to the checksum
        Aligned,
        /// at any byte from [`Target::body`] up to 20 bytes before the end of the file
        Anywhere,
    }

    /// How the mutations apply to one kind of file.
    pub struct Target<'a> {
        /// where [`Mutation::Sealed`] and [`Mutation::Word`] edits start
        pub body: usize,
        /// where [`Mutation::Word`] edits may land
        pub words: WordAt,
        /// the byte [`Mutation::Append`] appends
        pub fill: u8,
        /// `(header, field, value)`: sets the header field numbered `field` to the extreme
        /// value numbered `value`
        pub header: &'a dyn Fn(&mut serde_json::Value, usize, usize),
    }

    impl Mutation {
        /// The mutated copy of `bytes`.
        pub fn apply(&self, bytes: &[u8], to: &Target) -> Vec<u8> {
            let body = to.body;
            let mut b = bytes.to_vec();
            let n = b.len();
            match *self {
                Mutation::Flip { at, bit } => b[at % n] ^= 1 << bit,
                Mutation::Truncate { len } => b.truncate(len % n),
                Mutation::Append { n } => b.extend(std::iter::repeat_n(to.fill, n)),
                Mutation::Sealed { at, value } => {
                    b[body + at % (n - CHECKSUM - body)] = value;
                    b = reseal(b);
                }
                Mutation::Word { at, value } => {
                    let at = match to.words {
                        WordAt::Aligned => body + (at % ((n - CHECKSUM - body) / 4)) * 4,
                        WordAt::Anywhere => body + at % (n - CHECKSUM - 4 - body),
                    };
                    b[at..at + 4].copy_from_slice(&value.to_le_bytes());
                    b = reseal(b);
                }
                Mutation::Header { field, value } => b = with_header(&b, |h| (to.header)(h, field, value)),
            }
            b
        }
    }

    /// Mutations drawn evenly among the six kinds: [`Mutation::Word`] writes one of `words`,
    /// [`Mutation::Header`] names one of `fields` header fields and `values` extreme values.
    #[cfg(any(test, feature = "proptest"))]
    pub fn mutations(
        words: &'static [u32],
        fields: usize,
        values: usize,
    ) -> impl proptest::strategy::Strategy<Value = Mutation> {
        use proptest::prelude::*;
        prop_oneof![
            (any::<usize>(), 0u8..8).prop_map(|(at, bit)| Mutation::Flip { at, bit }),
            any::<usize>().prop_map(|len| Mutation::Truncate { len }),
            (1usize..64).prop_map(|n| Mutation::Append { n }),
            (any::<usize>(), any::<u8>()).prop_map(|(at, value)| Mutation::Sealed { at, value }),
            (any::<usize>(), 0usize..words.len()).prop_map(move |(at, v)| Mutation::Word { at, value: words[v] }),
            (0usize..fields, 0usize..values).prop_map(|(field, value)| Mutation::Header { field, value }),
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn generators_are_deterministic_and_valid() {
        assert_eq!(random_soup(50, 0.1, 3).hash(), random_soup(50, 0.1, 3).hash());
        assert_ne!(random_soup(50, 0.1, 3).hash(), random_soup(50, 0.1, 4).hash());
        let a = awkward_soup(20, 1);
        assert!(a.degenerate_count() > 0);
        assert_eq!(icosphere(2).triangle_count(), 320);
        assert!((icosphere(4).total_area() - 4.0 * std::f64::consts::PI).abs() < 0.1);
        assert_eq!(clustered(3, 5, 0).triangle_count(), 15);
    }
}
