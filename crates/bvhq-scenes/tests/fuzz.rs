//! Mutation fuzzing of every scene reader: PLY (ASCII, binary little- and big-endian), OBJ,
//! glTF (JSON with an external `.bin`, JSON with a data URI), GLB and views.json. Each test
//! starts from small valid files, applies random mutations (bit flips, byte changes,
//! truncations, insertions, deleted and duplicated ranges, and numbers replaced by extreme
//! values such as 0, -1, 2^31, 2^32-1, 2^62, 2^64-1, NaN, 1e39), and requires the reader to
//! return either a mesh that is a valid scene (`Scene::try_new` accepts it) or an `InputError`
//! naming the input, never to panic (caught with `catch_unwind`) and never to make a single
//! allocation beyond a small multiple of the input (a counting global allocator watches each
//! test thread).
//!
//! Bounded and deterministic: a fixed number of cases per reader (`CASES`, or `PROPTEST_CASES`)
//! from a fixed seed (or `PROPTEST_RNG_SEED`), no failure files written; inputs found failing
//! are kept as plain tests (the hostile-input section of `loaders.rs`).

mod common;

use bvhq_core::{InputError, Scene, Vec3};
use bvhq_scenes::{gltf, obj, ply, views, Mesh};
use common::glb;
use proptest::prelude::*;
use proptest::test_runner::{Config, RngSeed};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::Path;

// ------------------------------------------------------------------------------------------
// The largest single allocation, per thread

struct Tracking;

thread_local! {
    static LARGEST: Cell<usize> = const { Cell::new(0) };
}

fn note(size: usize) {
    let _ = LARGEST.try_with(|m| m.set(m.get().max(size)));
}

// SAFETY: every call is forwarded unchanged to the system allocator; the bookkeeping touches
// only a const-initialised thread-local Cell (no allocation, no reentrancy).
unsafe impl GlobalAlloc for Tracking {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note(new_size);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static ALLOCATOR: Tracking = Tracking;

/// Runs `f`, returning its result (or None when it panicked) and the largest single
/// allocation it made on this thread.
fn watched<T>(f: impl FnOnce() -> T) -> (Option<T>, usize) {
    LARGEST.with(|m| m.set(0));
    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)).ok();
    (result, LARGEST.with(|m| m.get()))
}

/// The most one allocation may take while reading `input_len` bytes: the readers keep at most
/// a few f64 or Vec3 values per input byte.
fn allocation_limit(input_len: usize) -> usize {
    (1 << 20) + 64 * input_len
}

// ------------------------------------------------------------------------------------------
// Mutations

/// Numbers that probe overflow, sign, NaN and range handling.
const EXTREME_TEXT: &[&str] = &[
    "0",
    "-1",
    "1",
    "3",
    "255",
    "65535",
    "2147483647",
    "2147483648",
    "4294967295",
    "4294967296",
    "4611686018427387904",
    "9223372036854775807",
    "-9223372036854775808",
    "18446744073709551615",
    "18446744073709551616",
    "1e12",
    "1.0000001e12",
    "3e38",
    "-3e38",
    "1e39",
    "-1e39",
    "1e-45",
    "NaN",
    "nan",
    "inf",
    "-inf",
    "0.5",
];

/// The same extremes as 4-byte little- or big-endian binary values.
fn extreme_word(k: usize) -> u32 {
    const WORDS: &[u32] = &[0, 1, 3, 0xff, 0xffff, 0x7fff_ffff, 0x8000_0000, 0xffff_ffff, 0x7fc0_0000, 0x7f80_0000];
    let floats = [3e38f32, -3e38, 1e12, 1.0000001e12, f32::MIN_POSITIVE, 1e-45];
    if k < WORDS.len() {
        WORDS[k]
    } else {
        floats[(k - WORDS.len()) % floats.len()].to_bits()
    }
}
const EXTREME_WORDS: usize = 16;

#[derive(Clone, Debug)]
enum Mutation {
    FlipBit(prop::sample::Index, u8),
    SetByte(prop::sample::Index, u8),
    Truncate(prop::sample::Index),
    Insert(prop::sample::Index, Vec<u8>),
    Delete(prop::sample::Index, usize),
    Duplicate(prop::sample::Index, usize, prop::sample::Index),
    /// Replace the k-th decimal number in the text by an extreme value.
    Number(prop::sample::Index, usize),
    /// Overwrite an aligned 4-byte word with an extreme value (little- or big-endian).
    Word(prop::sample::Index, usize, bool),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    use prop::sample::Index;
    let index = any::<Index>;
    prop_oneof![
        2 => (index(), 0u8..8).prop_map(|(i, b)| Mutation::FlipBit(i, b)),
        2 => (index(), any::<u8>()).prop_map(|(i, b)| Mutation::SetByte(i, b)),
        1 => index().prop_map(Mutation::Truncate),
        1 => (index(), prop::collection::vec(prop_oneof![any::<u8>(), prop::sample::select(b" \n0123456789-.e/\\".to_vec())], 1..8))
            .prop_map(|(i, b)| Mutation::Insert(i, b)),
        1 => (index(), 1usize..64).prop_map(|(i, n)| Mutation::Delete(i, n)),
        1 => (index(), 1usize..64, index()).prop_map(|(i, n, to)| Mutation::Duplicate(i, n, to)),
        4 => (index(), 0..EXTREME_TEXT.len()).prop_map(|(i, k)| Mutation::Number(i, k)),
        3 => (index(), 0..EXTREME_WORDS, any::<bool>()).prop_map(|(i, k, be)| Mutation::Word(i, k, be)),
    ]
}

fn mutations() -> impl Strategy<Value = Vec<Mutation>> {
    prop::collection::vec(mutation(), 1..4)
}

/// The byte ranges of decimal numbers (and nan / inf words) in `bytes`.
fn numbers(bytes: &[u8]) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut i = 0;
    while i < bytes.len() {
        let starts_number = bytes[i].is_ascii_digit()
            || (matches!(bytes[i], b'-' | b'.') && bytes.get(i + 1).is_some_and(u8::is_ascii_digit));
        if starts_number && (i == 0 || !bytes[i - 1].is_ascii_alphanumeric()) {
            let start = i;
            i += 1;
            while i < bytes.len() && (bytes[i].is_ascii_digit() || matches!(bytes[i], b'.' | b'e' | b'E' | b'-' | b'+'))
            {
                i += 1;
            }
            out.push((start, i));
        } else {
            i += 1;
        }
    }
    out
}

fn apply(good: &[u8], mutations: &[Mutation]) -> Vec<u8> {
    let mut b = good.to_vec();
    for m in mutations {
        if b.is_empty() {
            break;
        }
        match m {
            Mutation::FlipBit(i, bit) => {
                let at = i.index(b.len());
                b[at] ^= 1 << bit;
            }
            Mutation::SetByte(i, v) => {
                let at = i.index(b.len());
                b[at] = *v;
            }
            Mutation::Truncate(i) => b.truncate(i.index(b.len())),
            Mutation::Insert(i, bytes) => {
                let at = i.index(b.len() + 1);
                b.splice(at..at, bytes.iter().copied());
            }
            Mutation::Delete(i, n) => {
                let at = i.index(b.len());
                let end = (at + n).min(b.len());
                b.drain(at..end);
            }
            Mutation::Duplicate(i, n, to) => {
                let at = i.index(b.len());
                let end = (at + n).min(b.len());
                let piece = b[at..end].to_vec();
                let to = to.index(b.len() + 1);
                b.splice(to..to, piece);
            }
            Mutation::Number(i, k) => {
                let found = numbers(&b);
                if !found.is_empty() {
                    let (start, end) = found[i.index(found.len())];
                    b.splice(start..end, EXTREME_TEXT[*k].bytes());
                }
            }
            Mutation::Word(i, k, big_endian) => {
                if b.len() >= 4 {
                    let at = i.index(b.len() - 3) & !3;
                    let w = extreme_word(*k);
                    let bytes = if *big_endian { w.to_be_bytes() } else { w.to_le_bytes() };
                    b[at..at + 4].copy_from_slice(&bytes);
                }
            }
        }
    }
    b
}

// ------------------------------------------------------------------------------------------
// The outcome a reader must have

/// A reader's result on `input` (of `input_len` bytes): no panic, no allocation beyond the
/// limit, and either a mesh `Scene::try_new` accepts or an error naming `file`.
fn check_mesh(
    file: &str,
    input_len: usize,
    parse: impl FnOnce() -> Result<Mesh, InputError>,
) -> Result<(), TestCaseError> {
    let (result, largest) = watched(parse);
    let Some(result) = result else { return Err(TestCaseError::fail(format!("{file}: the reader panicked"))) };
    prop_assert!(
        largest <= allocation_limit(input_len),
        "{file}: one allocation of {largest} bytes for {input_len} bytes of input"
    );
    match result {
        Ok(mesh) => {
            if let Err(e) = Scene::try_new("fuzz", file, mesh.positions, mesh.indices) {
                return Err(TestCaseError::fail(format!("the reader accepted a mesh that is not a valid scene: {e}")));
            }
        }
        Err(e) => {
            prop_assert_eq!(&e.file, file, "{}", e);
            prop_assert!(e.to_string().starts_with(&format!("{file}: ")), "{}", e);
            prop_assert!(!e.message.is_empty(), "{}", e);
        }
    }
    Ok(())
}

const CASES: u32 = 1000;

fn config() -> Config {
    Config {
        cases: std::env::var("PROPTEST_CASES").ok().and_then(|s| s.parse().ok()).unwrap_or(CASES),
        // A fixed seed; PROPTEST_RNG_SEED explores others.
        rng_seed: RngSeed::Fixed(
            std::env::var("PROPTEST_RNG_SEED").ok().and_then(|s| s.parse().ok()).unwrap_or(0x00b7_4a11),
        ),
        failure_persistence: None,
        max_shrink_iters: 2048,
        ..Config::default()
    }
}

// ------------------------------------------------------------------------------------------
// Valid seed files

fn data(name: &str) -> Vec<u8> {
    std::fs::read(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data").join(name)).unwrap()
}

fn small_scene() -> Scene {
    let p = vec![Vec3::ZERO, Vec3::X, Vec3::new(1.0, 1.0, 0.0), Vec3::Y, Vec3::new(0.5, 0.5, 2.0)];
    Scene::new("small", "<fuzz>", p, vec![[0, 1, 2], [0, 2, 3], [0, 1, 4], [2, 3, 4]]).unwrap()
}

fn ascii_ply() -> Vec<u8> {
    b"ply\nformat ascii 1.0\ncomment small\nelement vertex 4\nproperty float x\nproperty float y\n\
      property float z\nproperty uchar red\nelement face 2\nproperty list uchar int vertex_indices\n\
      element edge 1\nproperty int a\nproperty int b\nend_header\n0 0 0 255\n1 0 0 0\n1 1 0 0\n0 1 0 9\n\
      3 0 1 2\n4 0 1 2 3\n0 1\n"
        .to_vec()
}

/// A big-endian binary PLY: vertices with a double x among other properties, faces as
/// `list ushort uint`, and a trailing element with a list.
fn big_endian_ply() -> Vec<u8> {
    let mut out = b"ply\nformat binary_big_endian 1.0\nelement vertex 4\nproperty uchar red\nproperty double x\n\
        property float y\nproperty float z\nelement face 2\nproperty list ushort uint vertex_indices\n\
        element tag 1\nproperty list uchar short values\nend_header\n"
        .to_vec();
    for (i, p) in [[0f32, 0., 0.], [1., 0., 0.], [1., 1., 0.], [0., 1., 1.]].iter().enumerate() {
        out.push(i as u8);
        out.extend_from_slice(&(p[0] as f64).to_be_bytes());
        out.extend_from_slice(&p[1].to_be_bytes());
        out.extend_from_slice(&p[2].to_be_bytes());
    }
    for face in [&[0u32, 1, 2][..], &[0, 1, 2, 3][..]] {
        out.extend_from_slice(&(face.len() as u16).to_be_bytes());
        for v in face {
            out.extend_from_slice(&v.to_be_bytes());
        }
    }
    out.push(2);
    out.extend_from_slice(&7i16.to_be_bytes());
    out.extend_from_slice(&(-7i16).to_be_bytes());
    out
}

/// The binary buffer of the glTF seeds: 4 float positions (48 bytes), 6 u16 indices (12
/// bytes), a sparse block (one u8 index padded to 4, one float VEC3), 3 USHORT positions at
/// stride 8 (24 bytes).
fn gltf_buffer() -> Vec<u8> {
    let mut b: Vec<u8> =
        [0f32, 0., 0., 1., 0., 0., 1., 1., 0., 0., 1., 0.].iter().flat_map(|x| x.to_le_bytes()).collect();
    for i in [0u16, 1, 2, 0, 2, 3] {
        b.extend_from_slice(&i.to_le_bytes());
    }
    b.extend_from_slice(&[1, 0, 0, 0]);
    b.extend([2f32, 0., 0.].iter().flat_map(|x| x.to_le_bytes()));
    for p in [[0u16, 0, 0], [65535, 0, 0], [0, 65535, 65535]] {
        for c in p {
            b.extend_from_slice(&c.to_le_bytes());
        }
        b.extend_from_slice(&[0, 0]);
    }
    b
}

/// A glTF document over `gltf_buffer()`: an indexed quad under a translated parent, a sparse
/// triangle as a strip, and a normalised USHORT triangle (KHR_mesh_quantization).
fn gltf_json(buffer: &str) -> String {
    format!(
        r#"{{"asset": {{"version": "2.0"}}, "extensionsUsed": ["KHR_mesh_quantization"], "scene": 0,
"scenes": [{{"nodes": [0, 2]}}],
"nodes": [{{"translation": [1, 2, 3], "children": [1], "mesh": 0}}, {{"scale": [2, 2, 2], "mesh": 1}}, {{"matrix": [1,0,0,0, 0,1,0,0, 0,0,1,0, 0,0,5,1], "mesh": 2}}],
"meshes": [{{"primitives": [{{"attributes": {{"POSITION": 0}}, "indices": 1}}]}},
  {{"primitives": [{{"attributes": {{"POSITION": 2}}, "mode": 5}}]}},
  {{"primitives": [{{"attributes": {{"POSITION": 3}}, "mode": 4}}]}}],
"buffers": [{buffer}],
"bufferViews": [{{"buffer": 0, "byteOffset": 0, "byteLength": 48}}, {{"buffer": 0, "byteOffset": 48, "byteLength": 12}},
  {{"buffer": 0, "byteOffset": 60, "byteLength": 1}}, {{"buffer": 0, "byteOffset": 64, "byteLength": 12}},
  {{"buffer": 0, "byteOffset": 76, "byteLength": 24, "byteStride": 8}}],
"accessors": [{{"bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3", "min": [0,0,0], "max": [1,1,0]}},
  {{"bufferView": 1, "componentType": 5123, "count": 6, "type": "SCALAR"}},
  {{"bufferView": 0, "byteOffset": 12, "componentType": 5126, "count": 3, "type": "VEC3", "min": [0,0,0], "max": [2,1,0],
    "sparse": {{"count": 1, "indices": {{"bufferView": 2, "componentType": 5121}}, "values": {{"bufferView": 3}}}}}},
  {{"bufferView": 4, "componentType": 5123, "normalized": true, "count": 3, "type": "VEC3", "min": [0,0,0], "max": [1,1,1]}}]
}}"#
    )
}

fn data_uri(buffer: &[u8]) -> String {
    format!(
        r#"{{"byteLength": {}, "uri": "data:application/octet-stream;base64,{}"}}"#,
        buffer.len(),
        base64::encode(buffer)
    )
}

fn views_json() -> Vec<u8> {
    br#"{"scene": "s", "up": [0, 0, 1], "views": [
  {"name": "front", "eye": [0, -5, 1], "target": [0, 0, 0], "up": [0, 0, 1], "fov_y_deg": 45},
  {"name": "oblique", "eye": [3, 3, 3], "target": [0.5, 0.5, 0], "up": [0, 0, 1], "fov_y_deg": 60.5}]}"#
        .to_vec()
}

/// The seeds must load, or the fuzzing would only test error paths.
#[test]
fn seeds_are_valid() {
    assert_eq!(ply::parse(&ascii_ply(), "a.ply").unwrap().indices.len(), 3);
    assert_eq!(ply::parse(&data("odd_layout_ascii.ply"), "o.ply").unwrap().indices.len(), 3);
    assert_eq!(ply::parse(&ply::to_binary(&small_scene()), "l.ply").unwrap().indices.len(), 4);
    assert_eq!(ply::parse(&big_endian_ply(), "b.ply").unwrap().indices.len(), 3);
    assert_eq!(obj::parse(&data("shapes.obj"), "s.obj").unwrap().indices.len(), 7);
    assert_eq!(obj::parse(obj::to_text(&small_scene()).as_bytes(), "w.obj").unwrap().indices.len(), 4);
    let json = gltf_json(&data_uri(&gltf_buffer()));
    let mesh = gltf::parse(json.as_bytes(), "d.gltf", None).unwrap();
    // Quad (2) + strip of 3 vertices (1) + the quantised triangle (1).
    assert_eq!(mesh.indices.len(), 4);
    assert!(mesh.positions.contains(&Vec3::new(0.0, 1.0, 6.0)), "{:?}", mesh.positions);
    let json = gltf_json(&format!(r#"{{"byteLength": {}}}"#, gltf_buffer().len()));
    assert_eq!(gltf::parse(&glb(json.as_bytes(), &gltf_buffer()), "g.glb", None).unwrap().indices.len(), 4);
    assert_eq!(views::parse(&views_json(), "v.views.json").unwrap().views.len(), 2);
}

// ------------------------------------------------------------------------------------------
// The fuzz tests

proptest! {
    #![proptest_config(config())]

    #[test]
    fn ply_ascii(which in any::<bool>(), m in mutations()) {
        let good = if which { ascii_ply() } else { data("odd_layout_ascii.ply") };
        let bytes = apply(&good, &m);
        check_mesh("fuzz.ply", bytes.len(), || ply::parse(&bytes, "fuzz.ply"))?;
    }

    #[test]
    fn ply_binary(which in any::<bool>(), m in mutations()) {
        let good = if which { ply::to_binary(&small_scene()) } else { big_endian_ply() };
        let bytes = apply(&good, &m);
        check_mesh("fuzz.ply", bytes.len(), || ply::parse(&bytes, "fuzz.ply"))?;
    }

    #[test]
    fn obj(which in any::<bool>(), m in mutations()) {
        let good = if which { data("shapes.obj") } else { obj::to_text(&small_scene()).into_bytes() };
        let bytes = apply(&good, &m);
        check_mesh("fuzz.obj", bytes.len(), || obj::parse(&bytes, "fuzz.obj"))?;
    }

    /// JSON beside an external `.bin`: either file mutated, both read through `gltf::load`.
    #[test]
    fn gltf_external_buffer(mutate_bin in any::<bool>(), m in mutations()) {
        let dir = tempfile::tempdir().unwrap();
        let buffer = gltf_buffer();
        let json = gltf_json(&format!(r#"{{"byteLength": {}, "uri": "b.bin"}}"#, buffer.len())).into_bytes();
        let (json, bin) = if mutate_bin { (json, apply(&buffer, &m)) } else { (apply(&json, &m), buffer) };
        let path = dir.path().join("fuzz.gltf");
        std::fs::write(&path, &json).unwrap();
        std::fs::write(dir.path().join("b.bin"), &bin).unwrap();
        let file = path.display().to_string();
        check_mesh(&file, json.len() + bin.len(), || gltf::load(&path))?;
    }

    /// JSON with the buffer in a data URI: the JSON text mutated, or the buffer's bytes before
    /// they are encoded.
    #[test]
    fn gltf_data_uri(mutate_buffer in any::<bool>(), m in mutations()) {
        let buffer = gltf_buffer();
        let bytes = if mutate_buffer {
            gltf_json(&data_uri(&apply(&buffer, &m))).into_bytes()
        } else {
            apply(gltf_json(&data_uri(&buffer)).as_bytes(), &m)
        };
        check_mesh("fuzz.gltf", bytes.len(), || gltf::parse(&bytes, "fuzz.gltf", None))?;
    }

    /// GLB: the container's bytes mutated, or its JSON or BIN chunk before packing (so that
    /// the chunk lengths stay right and the mutation reaches the accessors).
    #[test]
    fn glb_container(part in 0u8..3, m in mutations()) {
        let buffer = gltf_buffer();
        let json = gltf_json(&format!(r#"{{"byteLength": {}}}"#, buffer.len())).into_bytes();
        let bytes = match part {
            0 => apply(&glb(&json, &buffer), &m),
            1 => glb(apply(&json, &m), &buffer),
            _ => glb(&json, &apply(&buffer, &m)),
        };
        check_mesh("fuzz.glb", bytes.len(), || gltf::parse(&bytes, "fuzz.glb", None))?;
    }

    /// views.json: an accepted file satisfies what docs/formats.md promises.
    #[test]
    fn views_file(m in mutations()) {
        let bytes = apply(&views_json(), &m);
        let (result, largest) = watched(|| views::parse(&bytes, "fuzz.views.json"));
        let Some(result) = result else { return Err(TestCaseError::fail("the reader panicked")) };
        prop_assert!(largest <= allocation_limit(bytes.len()), "one allocation of {} bytes", largest);
        match result {
            Ok(v) => {
                prop_assert!(!v.views.is_empty());
                prop_assert!(v.up.try_normalize().is_some());
                for view in &v.views {
                    let d = (view.target - view.eye).try_normalize();
                    prop_assert!(view.eye.is_finite() && view.target.is_finite() && d.is_some(), "{:?}", view);
                    let up = view.up.try_normalize();
                    prop_assert!(up.is_some(), "{:?}", view);
                    prop_assert!(d.unwrap().cross(up.unwrap()).length() >= views::MIN_UP_SINE, "{:?}", view);
                    prop_assert!(view.fov_y_deg > 0.0 && view.fov_y_deg < 180.0, "{:?}", view);
                }
            }
            Err(e) => {
                prop_assert_eq!(e.file.as_str(), "fuzz.views.json");
                prop_assert!(!e.message.is_empty());
            }
        }
    }
}
