//! The scene file loaders and writers: hand-written OBJ / PLY / glTF / GLB files with exact
//! expected triangles, every corrupted-input case naming the file and the place, no panic on
//! thousands of truncations and byte flips, the PLY writer round trip, views.json, and the
//! shared scenes against the table in their README.

mod common;

use bvhq_core::rng::Rng;
use bvhq_core::{InputError, Scene, Vec3};
use bvhq_scenes::{gltf, load_scene, obj, ply, views, Mesh};
use common::glb;
use std::path::{Path, PathBuf};

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data").join(name)
}

fn v(x: f32, y: f32, z: f32) -> Vec3 {
    Vec3::new(x, y, z)
}

/// Asserts that `result` is an error naming `file` whose place starts with `place` and whose
/// message contains `words`.
#[track_caller]
fn assert_error<T: std::fmt::Debug>(result: Result<T, InputError>, file: &str, place: &str, words: &str) {
    let e = result.expect_err("expected an error");
    assert_eq!(e.file, file, "{e}");
    let p = e.place.clone().unwrap_or_default();
    assert!(p.starts_with(place), "place '{p}' should start with '{place}': {e}");
    assert!(e.message.contains(words), "message should contain '{words}': {e}");
}

/// As [`assert_error`], except that a value beyond f32 (`1e39`) may instead be rejected by the
/// JSON parser at its line and column: serde_json does that when its `float_roundtrip` feature is
/// on, which the CLI enables, so the workspace's tests see that error and this crate's alone see
/// ours. Either names the file and the place.
fn assert_overflow_or_error<T: std::fmt::Debug>(
    result: Result<T, InputError>,
    json: &str,
    file: &str,
    place: &str,
    words: &str,
) {
    match &result {
        Err(e) if json.contains("1e39") && e.message.contains("number out of range") => {
            assert_eq!(e.file, file, "{e}");
            assert!(e.place.as_deref().is_some_and(|p| p.starts_with("line ")), "{e}");
        }
        _ => assert_error(result, file, place, words),
    }
}

// ------------------------------------------------------------------------------------------
// OBJ

#[test]
fn obj_fixture_gives_exact_triangles() {
    let mesh = obj::load(&data("shapes.obj")).unwrap();
    let expected_positions = vec![
        v(0., 0., 0.),
        v(1., 0., 0.),
        v(1., 1., 0.),
        v(0., 1., 0.),
        v(0., 0., 2.),
        v(2., 0., 2.),
        v(3., 1., 2.),
        v(1., 2., 2.),
        v(-1., 1., 2.),
    ];
    assert_eq!(mesh.positions, expected_positions);
    // Square fan, pentagon by relative indices, degenerate quad kept.
    let expected: Vec<[u32; 3]> = vec![[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7], [4, 7, 8], [0, 0, 1], [0, 1, 2]];
    assert_eq!(mesh.indices, expected);
    let scene = load_scene(&data("shapes.obj")).unwrap();
    assert_eq!(scene.triangle_count(), 7);
    assert_eq!(scene.degenerate_count(), 1);
}

#[test]
fn obj_continuation_lines_and_forward_references() {
    let text = "f 1 2 \\\n 3\nv 0 0 0\nv 1 0 0\nv 0 1 0\n";
    let mesh = obj::parse(text.as_bytes(), "c.obj").unwrap();
    assert_eq!(mesh.indices, vec![[0, 1, 2]]);
}

/// Three OBJ vertices; the error cases append to them.
const OBJ_VERTICES: &str = "v 0 0 0\nv 1 0 0\nv 0 1 0\n";

/// Each `(tail, place, words)`: [`OBJ_VERTICES`] followed by `tail` (`tail` alone where it
/// starts with a vertex) must be refused as `{name}{i}.obj`, naming the place and the words.
#[track_caller]
fn assert_obj_tails_rejected(name: &str, cases: &[(&str, &str, &str)]) {
    for (i, (tail, place, words)) in cases.iter().enumerate() {
        let text = if tail.starts_with("v ") { tail.to_string() } else { format!("{OBJ_VERTICES}{tail}") };
        let file = format!("{name}{i}.obj");
        assert_rejects(|| obj::parse(text.as_bytes(), &file), &file, place, words);
    }
}

#[test]
fn obj_errors_name_the_line() {
    let cases: &[(&str, &str, &str)] = &[
        ("v 0 0 0\nv 1 zero 0\n", "line 2", "not a number"),
        ("v 0 0\n", "line 1", "3 coordinates"),
        ("v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n", "line 2", "not finite"),
        ("v 0 0 0\nv 1e39 0 0\nv 0 1 0\nf 1 2 3\n", "line 2", "not finite"),
        ("f 1 2 0\n", "line 4", "index 0"),
        ("f 1 2 4\n", "line 4", "out of range"),
        ("f -1 -2 -4\n", "line 4", "before the first vertex"),
        ("f 1 2\n", "line 4", "at least 3 corners"),
        ("f 1 2 x\n", "line 4", "vertex index"),
        ("f 1 2 99999999999\n", "line 4", "out of range"),
        ("\u{0}\u{1}binary garbage\n", "line 4", "not an OBJ statement"),
        ("vx 1 2 3\n", "line 4", "not an OBJ statement"),
    ];
    assert_obj_tails_rejected("case", cases);
    let e = obj::parse(b"# nothing\nv 1 2 3\n", "empty.obj").unwrap_err();
    assert!(e.to_string().starts_with("empty.obj: ") && e.message.contains("no faces"), "{e}");
}

// ------------------------------------------------------------------------------------------
// PLY

#[test]
fn ply_ascii_odd_layout_gives_exact_triangles() {
    let mesh = ply::load(&data("odd_layout_ascii.ply")).unwrap();
    assert_eq!(mesh.positions, vec![v(1., 2., 0.5), v(3., 2., 0.5), v(3., 4., 0.5), v(1., 4., 0.5)]);
    assert_eq!(mesh.indices, vec![[0, 1, 2], [0, 2, 3], [3, 3, 0]]);
}

/// A binary PLY value of a given type, for building test files.
#[derive(Clone, Copy, Debug)]
enum Val {
    I8(i8),
    U8(u8),
    I16(i16),
    U16(u16),
    I32(i32),
    U32(u32),
    F32(f32),
    F64(f64),
}

fn encode(out: &mut Vec<u8>, value: Val, big_endian: bool) {
    macro_rules! put {
        ($x:expr) => {
            if big_endian {
                out.extend_from_slice(&$x.to_be_bytes())
            } else {
                out.extend_from_slice(&$x.to_le_bytes())
            }
        };
    }
    match value {
        Val::I8(x) => put!(x),
        Val::U8(x) => put!(x),
        Val::I16(x) => put!(x),
        Val::U16(x) => put!(x),
        Val::I32(x) => put!(x),
        Val::U32(x) => put!(x),
        Val::F32(x) => put!(x),
        Val::F64(x) => put!(x),
    }
}

/// A binary PLY with an odd layout: a `camera` element before the vertices, vertices whose
/// x, y, z are float/double among other properties (one a list), faces with a `short` before a
/// `list ushort uint vertex_indices` and a float list after, an `edge` element at the end.
/// Positions are (i, 2i, -i) for vertex i; faces: a quad 0 1 2 3 and a pentagon 4 3 2 1 0.
fn odd_binary_ply(big_endian: bool) -> Vec<u8> {
    let format = if big_endian { "binary_big_endian" } else { "binary_little_endian" };
    let header = format!(
        "ply\nformat {format} 1.0\ncomment odd layout\nelement camera 2\nproperty double focal\nproperty list uchar \
         char knots\nelement vertex 5\nproperty uchar red\nproperty float y\nproperty list uchar uchar tags\n\
         property double x\nproperty int id\nproperty float z\nelement face 2\nproperty short group\n\
         property list ushort uint vertex_indices\nproperty list uchar float uv\nelement edge 1\nproperty int a\n\
         property int b\nend_header\n"
    );
    let mut out = header.into_bytes();
    let be = big_endian;
    for k in 0..2 {
        encode(&mut out, Val::F64(35.0), be);
        encode(&mut out, Val::U8(k), be);
        for j in 0..k {
            encode(&mut out, Val::I8(-(j as i8)), be);
        }
    }
    for i in 0..5 {
        let f = i as f32;
        encode(&mut out, Val::U8(200), be);
        encode(&mut out, Val::F32(2.0 * f), be);
        encode(&mut out, Val::U8(i as u8 % 3), be);
        for t in 0..i % 3 {
            encode(&mut out, Val::U8(t as u8), be);
        }
        encode(&mut out, Val::F64(f as f64), be);
        encode(&mut out, Val::I32(-7), be);
        encode(&mut out, Val::F32(-f), be);
    }
    for (group, corners) in [(1i16, vec![0u32, 1, 2, 3]), (-2, vec![4, 3, 2, 1, 0])] {
        encode(&mut out, Val::I16(group), be);
        encode(&mut out, Val::U16(corners.len() as u16), be);
        for c in corners {
            encode(&mut out, Val::U32(c), be);
        }
        encode(&mut out, Val::U8(2), be);
        encode(&mut out, Val::F32(0.5), be);
        encode(&mut out, Val::F32(0.25), be);
    }
    encode(&mut out, Val::I32(0), be);
    encode(&mut out, Val::I32(1), be);
    out
}

fn odd_binary_expected() -> (Vec<Vec3>, Vec<[u32; 3]>) {
    let positions = (0..5).map(|i| v(i as f32, 2.0 * i as f32, -(i as f32))).collect();
    let indices = vec![[0, 1, 2], [0, 2, 3], [4, 3, 2], [4, 2, 1], [4, 1, 0]];
    (positions, indices)
}

#[test]
fn ply_binary_both_endiannesses_odd_layout() {
    let (positions, indices) = odd_binary_expected();
    for big_endian in [false, true] {
        let mesh = ply::parse(&odd_binary_ply(big_endian), "odd.ply").unwrap();
        assert_eq!(mesh.positions, positions, "big endian: {big_endian}");
        assert_eq!(mesh.indices, indices, "big endian: {big_endian}");
    }
}

/// A minimal binary PLY (the shared scenes' layout) with the given header counts and body.
fn simple_binary_ply(vertex_count: &str, face_count: &str, body: &[u8]) -> Vec<u8> {
    let mut out = format!(
        "ply\nformat binary_little_endian 1.0\nelement vertex {vertex_count}\nproperty float x\nproperty float y\n\
         property float z\nelement face {face_count}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    .into_bytes();
    out.extend_from_slice(body);
    out
}

fn triangle_body(corner: [i32; 3], x0: f32) -> Vec<u8> {
    let mut body = Vec::new();
    for p in [[x0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]] {
        for c in p {
            body.extend_from_slice(&c.to_le_bytes());
        }
    }
    body.push(3);
    for c in corner {
        body.extend_from_slice(&c.to_le_bytes());
    }
    body
}

#[test]
fn ply_binary_errors_name_the_byte_offset() {
    let good = simple_binary_ply("3", "1", &triangle_body([0, 1, 2], 0.0));
    let body_start = good.len() - 49;
    let body_start_of = |file: &[u8]| file.len() - 49;
    assert_eq!(ply::parse(&good, "good.ply").unwrap().indices, vec![[0, 1, 2]]);

    // Absurd counts in a ~200-byte file: an error before anything is allocated.
    let absurd = simple_binary_ply("999999999999", "1", &triangle_body([0, 1, 2], 0.0));
    assert_error(ply::parse(&absurd, "absurd.ply"), "absurd.ply", "line 3", "more than bvhq supports");
    let absurd = simple_binary_ply("5000000000", "1", &triangle_body([0, 1, 2], 0.0));
    assert_error(ply::parse(&absurd, "absurd.ply"), "absurd.ply", "line 3", "more than bvhq supports");
    let absurd = simple_binary_ply("300000000", "1", &triangle_body([0, 1, 2], 0.0));
    let at = body_start_of(&absurd);
    assert_error(ply::parse(&absurd, "absurd.ply"), "absurd.ply", &format!("byte {at}"), "only 49 bytes");
    let absurd = simple_binary_ply("3", "18446744073709551615", &triangle_body([0, 1, 2], 0.0));
    let at = body_start_of(&absurd) + 36;
    assert_error(ply::parse(&absurd, "absurd.ply"), "absurd.ply", &format!("byte {at}"), "declares");

    // Truncated inside the face.
    let cut = &good[..good.len() - 2];
    assert_error(ply::parse(cut, "cut.ply"), "cut.ply", &format!("byte {}", body_start + 36), "run past the end");
    let cut = &good[..good.len() - 20];
    assert_error(ply::parse(cut, "cut.ply"), "cut.ply", &format!("byte {body_start}"), "but only 29 bytes are left");
    // Too many bytes for the counts.
    let mut long = good.clone();
    long.extend_from_slice(&[0, 0, 0, 0]);
    assert_error(ply::parse(&long, "long.ply"), "long.ply", &format!("byte {}", good.len()), "after the last element");
    // Indices out of range and negative: the byte of the index.
    let bad = simple_binary_ply("3", "1", &triangle_body([0, 3, 2], 0.0));
    assert_error(ply::parse(&bad, "bad.ply"), "bad.ply", &format!("byte {}", body_start + 41), "out of range");
    let bad = simple_binary_ply("3", "1", &triangle_body([0, 1, -1], 0.0));
    assert_error(ply::parse(&bad, "bad.ply"), "bad.ply", &format!("byte {}", body_start + 45), "-1 is out of range");
    // Non-finite coordinates.
    for x in [f32::NAN, f32::INFINITY] {
        let bad = simple_binary_ply("3", "1", &triangle_body([0, 1, 2], x));
        assert_error(ply::parse(&bad, "nan.ply"), "nan.ply", &format!("byte {body_start}"), "not finite");
    }
    // No faces with three corners: empty mesh.
    let mut body = triangle_body([0, 1, 2], 0.0);
    body.truncate(36);
    body.extend_from_slice(&[2, 0, 0, 0, 0, 1, 0, 0, 0]);
    let empty = simple_binary_ply("3", "1", &body);
    let e = ply::parse(&empty, "empty.ply").unwrap_err();
    assert!(e.message.contains("no triangles"), "{e}");
}

#[test]
fn ply_header_and_ascii_errors_name_the_line() {
    let ascii = |vertex: &str, faces: &str, body: &str| {
        format!(
            "ply\nformat ascii 1.0\nelement vertex {vertex}\nproperty float x\nproperty float y\nproperty float z\n\
             element face {faces}\nproperty list uchar int vertex_indices\nend_header\n{body}"
        )
    };
    let good_body = "0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n";
    assert_eq!(ply::parse(ascii("3", "1", good_body).as_bytes(), "a.ply").unwrap().indices, vec![[0, 1, 2]]);
    let cases: Vec<(String, &str, &str)> = vec![
        (ascii("3", "1", "0 0 0\n1 zero 0\n0 1 0\n3 0 1 2\n"), "line 11", "not a number"),
        (ascii("3", "1", "0 0 0\n1 0 0\n0 1 0\n3 0 1 3\n"), "line 13", "out of range"),
        (ascii("3", "1", "0 0 0\n1 0 0\n0 1 0\n3 0 -1 2\n"), "line 13", "out of range"),
        (ascii("3", "1", "0 0 0\n1 0 0\n0 1 0\n3 0 1.5 2\n"), "line 13", "not an integer"),
        (ascii("3", "1", "0 0 0\n1 0 0\n0 nan 0\n3 0 1 2\n"), "line 12", "not finite"),
        (ascii("3", "1", "0 0 0\n1 0 0\n0 1 0\n300 0 1 2\n"), "line 13", "does not fit"),
        (ascii("3", "2", good_body), "line 14", "ends inside face 1"),
        (ascii("3", "1", "0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n3 0 1 2\n"), "line 14", "after the last element"),
        (ascii("99999999999", "1", good_body), "line 3", "more than bvhq supports"),
        (ascii("2000000000", "1", good_body), "line 14", "ends inside vertex 4"),
        (
            ascii("3", "1", "0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n").replace("float y", "quad y"),
            "line 5",
            "unknown property type",
        ),
        (ascii("3", "1", good_body).replace("property float z\n", ""), "line 3", "no property 'z'"),
        (ascii("3", "1", good_body).replace("element vertex 3", "element vertex three"), "line 3", "not a number"),
        (ascii("3", "1", good_body).replace("format ascii 1.0", "format ascii 2.0"), "line 2", "version"),
        (ascii("3", "1", good_body).replace("format ascii", "format utf8"), "line 2", "unknown PLY format"),
        (ascii("3", "1", good_body).replace("end_header", "end_head"), "line 9", "cannot read the header line"),
        (ascii("3", "1", "").replace("end_header\n", ""), "line 9", "without 'end_header'"),
        (ascii("3", "1", good_body).replace("end_header\n", ""), "line 9", "cannot read the header line '0 0 0'"),
        (ascii("3", "1", good_body).replace("ply\n", "plx\n"), "line 1", "not a PLY file"),
        (ascii("3", "1", good_body).replace("vertex_indices", "corners"), "line 7", "no list 'vertex_indices'"),
        (
            ascii("3", "1", good_body).replace("uchar int vertex", "uchar float vertex"),
            "line 7",
            "not a list of integers",
        ),
        (ascii("3", "1", good_body).replace("element face 1", "element edge 1"), "line 9", "no 'face' element"),
    ];
    for (i, (text, place, words)) in cases.into_iter().enumerate() {
        let file = format!("case{i}.ply");
        assert_error(ply::parse(text.as_bytes(), &file), &file, place, words);
    }
}

#[test]
fn ply_writer_round_trips_and_writes_the_shared_format() {
    let scene = bvhq_core::testing::random_soup(200, 10.0, 7);
    let bytes = ply::to_binary(&scene);
    let header_end = bytes.windows(11).position(|w| w == b"end_header\n").unwrap() + 11;
    let header = std::str::from_utf8(&bytes[..header_end]).unwrap();
    let lines: Vec<&str> = header.lines().collect();
    assert_eq!(lines.len(), 10);
    assert_eq!(lines[..2], ["ply", "format binary_little_endian 1.0"]);
    assert!(lines[2].starts_with("comment "));
    assert_eq!(
        lines[3..],
        [
            format!("element vertex {}", scene.positions.len()).as_str(),
            "property float x",
            "property float y",
            "property float z",
            format!("element face {}", scene.indices.len()).as_str(),
            "property list uchar int vertex_indices",
            "end_header"
        ]
    );
    assert_eq!(bytes.len(), header_end + 12 * scene.positions.len() + 13 * scene.indices.len());
    let mesh = ply::parse(&bytes, "mem.ply").unwrap();
    assert_eq!(mesh.positions, scene.positions);
    assert_eq!(mesh.indices, scene.indices);

    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("soup.ply");
    ply::write_binary(&path, &scene).unwrap();
    let loaded = load_scene(&path).unwrap();
    assert_eq!(loaded.hash(), scene.hash());
}

/// The writer's output for `scene` re-encoded big-endian (header format line changed, every
/// 4-byte value swapped; the uchar corner counts stay).
fn to_big_endian(scene: &Scene) -> Vec<u8> {
    let le = ply::to_binary(scene);
    let body_len = 12 * scene.positions.len() + 13 * scene.indices.len();
    let header = std::str::from_utf8(&le[..le.len() - body_len]).unwrap().replace("little", "big");
    let mut out = header.into_bytes();
    let body = &le[le.len() - body_len..];
    let (vertices, faces) = body.split_at(12 * scene.positions.len());
    for value in vertices.chunks_exact(4) {
        out.extend(value.iter().rev());
    }
    for face in faces.chunks_exact(13) {
        out.push(face[0]);
        for value in face[1..].chunks_exact(4) {
            out.extend(value.iter().rev());
        }
    }
    out
}

#[test]
fn ply_shared_layout_big_endian_and_corrupted() {
    let scene = bvhq_core::testing::random_soup(6, 1.0, 11);
    let be = to_big_endian(&scene);
    let mesh = ply::parse(&be, "be.ply").unwrap();
    assert_eq!((mesh.positions, mesh.indices), (scene.positions.clone(), scene.indices.clone()));
    let mut bad = be.clone();
    let last_index = bad.len() - 4;
    bad[last_index..].copy_from_slice(&(-2i32).to_be_bytes());
    assert_error(
        ply::parse(&bad, "be.ply"),
        "be.ply",
        &format!("byte {last_index}"),
        "vertex index -2 is out of range",
    );
    for bytes in [ply::to_binary(&scene), be] {
        let n = assert_no_panic("shared layout", &bytes, 3000, &|b| ply::parse(b, "s.ply"));
        assert!(n >= bytes.len(), "every truncation is an error");
    }
}

// ------------------------------------------------------------------------------------------
// glTF / GLB

/// Little-endian bytes of f32 / u16 / u32 slices.
fn f32_bytes(values: &[f32]) -> Vec<u8> {
    values.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// The binary buffer of the glTF test scene:
/// - bytes 0..36: positions of a triangle (0,0,0) (1,0,0) (0,1,0), tightly packed,
/// - bytes 36..48: u16 indices 0 1 2 3 4 5 (6 of them, for the strip / fan / indexed case),
/// - bytes 48..120: 4 positions (0,0,5) (1,0,5) (0,1,5) (1,1,5) interleaved with a float pad
///   (stride 16 plus a leading 4-byte pad: offset 52 in the view),
/// - bytes 120..: 6 more positions for the strip and fan: (0,0,0) (1,0,0) (0,1,0) (1,1,0) (0,2,0) (1,2,0).
fn gltf_buffer() -> Vec<u8> {
    let mut b = f32_bytes(&[0., 0., 0., 1., 0., 0., 0., 1., 0.]);
    for i in 0u16..6 {
        b.extend_from_slice(&i.to_le_bytes());
    }
    b.extend_from_slice(&[0u8; 4]); // pad: the interleaved view starts at 52
    for p in [[0., 0., 5.], [1., 0., 5.], [0., 1., 5.], [1., 1., 5.]] {
        b.extend(f32_bytes(&p));
        b.extend(f32_bytes(&[9.0])); // another attribute in the same stride
    }
    b.extend(f32_bytes(&[0., 0., 0., 1., 0., 0., 0., 1., 0., 1., 1., 0., 0., 2., 0., 1., 2., 0.]));
    b
}

/// A glTF JSON document over `gltf_buffer()` given as `buffer_json`:
/// scene 0 (the default): a parent rotated 90° about Z carrying mesh 0 (the triangle), with a
/// child translated by (1,0,0) and scaled by 2 carrying mesh 0 again, and a root node with a
/// matrix translating by (0,0,10) carrying mesh 1 (three primitives: the interleaved quad as
/// non-indexed triangles 0 1 2, a triangle strip and a triangle fan over 6 indices, and a
/// LINES primitive that is skipped); scene 1 (not drawn): mesh 0 untransformed.
fn gltf_json(buffer_json: &str, default_scene: usize) -> String {
    let s = std::f32::consts::FRAC_1_SQRT_2;
    format!(
        r#"{{
  "asset": {{"version": "2.0"}},
  "scene": {default_scene},
  "scenes": [{{"nodes": [0, 2]}}, {{"nodes": [3]}}],
  "nodes": [
    {{"rotation": [0, 0, {s}, {s}], "mesh": 0, "children": [1]}},
    {{"translation": [1, 0, 0], "scale": [2, 2, 2], "mesh": 0}},
    {{"matrix": [1,0,0,0, 0,1,0,0, 0,0,1,0, 0,0,10,1], "mesh": 1}},
    {{"mesh": 0}}
  ],
  "meshes": [
    {{"primitives": [{{"attributes": {{"POSITION": 0}}}}]}},
    {{"primitives": [
      {{"attributes": {{"POSITION": 1}}, "mode": 4}},
      {{"attributes": {{"POSITION": 3}}, "indices": 2, "mode": 5}},
      {{"attributes": {{"POSITION": 3}}, "indices": 2, "mode": 6}},
      {{"attributes": {{"POSITION": 3}}, "indices": 2, "mode": 1}}
    ]}}
  ],
  "buffers": [{buffer_json}],
  "bufferViews": [
    {{"buffer": 0, "byteOffset": 0, "byteLength": 36}},
    {{"buffer": 0, "byteOffset": 36, "byteLength": 12}},
    {{"buffer": 0, "byteOffset": 48, "byteLength": 68, "byteStride": 16}},
    {{"buffer": 0, "byteOffset": 116, "byteLength": 72}}
  ],
  "accessors": [
    {{"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3", "min": [0,0,0], "max": [1,1,0]}},
    {{"bufferView": 2, "byteOffset": 4, "componentType": 5126, "count": 3, "type": "VEC3", "min": [0,0,5], "max": [1,1,5]}},
    {{"bufferView": 1, "componentType": 5123, "count": 6, "type": "SCALAR"}},
    {{"bufferView": 3, "componentType": 5126, "count": 6, "type": "VEC3", "min": [0,0,0], "max": [1,2,0]}}
  ]
}}"#
    )
}

fn data_uri_buffer() -> String {
    let b = gltf_buffer();
    format!(r#"{{"byteLength": {}, "uri": "data:application/octet-stream;base64,{}"}}"#, b.len(), base64::encode(&b))
}

/// The world-space triangles of a mesh, corner by corner.
fn soup(mesh: &Mesh) -> Vec<[Vec3; 3]> {
    mesh.indices.iter().map(|t| t.map(|i| mesh.positions[i as usize])).collect()
}

fn expected_gltf_soup() -> Vec<[Vec3; 3]> {
    // Parent: 90° about Z maps (x, y, z) to (-y, x, z).
    let parent = [v(0., 0., 0.), v(0., 1., 0.), v(-1., 0., 0.)];
    // Child: scale 2, then translate (1,0,0): (1,0,0) (3,0,0) (1,2,0); then the parent's rotation.
    let child = [v(0., 1., 0.), v(0., 3., 0.), v(-2., 1., 0.)];
    let z = 10.0;
    let quad = [v(0., 0., 5. + z), v(1., 0., 5. + z), v(0., 1., 5. + z)];
    let s = [v(0., 0., z), v(1., 0., z), v(0., 1., z), v(1., 1., z), v(0., 2., z), v(1., 2., z)];
    let strip = [[s[0], s[1], s[2]], [s[1], s[3], s[2]], [s[2], s[3], s[4]], [s[3], s[5], s[4]]];
    let fan = [[s[1], s[2], s[0]], [s[2], s[3], s[0]], [s[3], s[4], s[0]], [s[4], s[5], s[0]]];
    let mut out = vec![parent, child, quad];
    out.extend(strip);
    out.extend(fan);
    out
}

#[track_caller]
fn assert_soup_eq(got: &[[Vec3; 3]], expected: &[[Vec3; 3]]) {
    assert_eq!(got.len(), expected.len(), "{got:?}");
    for (t, (g, e)) in got.iter().zip(expected).enumerate() {
        for k in 0..3 {
            assert!((g[k] - e[k]).abs().max_element() < 1e-6, "triangle {t} corner {k}: {:?} vs {:?}", g, e);
        }
    }
}

#[test]
fn gltf_embedded_buffer_with_node_hierarchy() {
    let json = gltf_json(&data_uri_buffer(), 0);
    let mesh = gltf::parse(json.as_bytes(), "scene.gltf", None).unwrap();
    assert_soup_eq(&soup(&mesh), &expected_gltf_soup());
    // The other scene as the default: its one untransformed triangle.
    let json = gltf_json(&data_uri_buffer(), 1);
    let mesh = gltf::parse(json.as_bytes(), "scene.gltf", None).unwrap();
    assert_soup_eq(&soup(&mesh), &[[v(0., 0., 0.), v(1., 0., 0.), v(0., 1., 0.)]]);
}

#[test]
fn gltf_without_default_scene_draws_all_scenes() {
    let json = gltf_json(&data_uri_buffer(), 0).replace("\"scene\": 0,", "");
    let mesh = gltf::parse(json.as_bytes(), "scene.gltf", None).unwrap();
    let mut expected = expected_gltf_soup();
    expected.push([v(0., 0., 0.), v(1., 0., 0.), v(0., 1., 0.)]);
    assert_soup_eq(&soup(&mesh), &expected);
}

#[test]
fn glb_and_external_buffer_files() {
    let json = gltf_json(&format!(r#"{{"byteLength": {}}}"#, gltf_buffer().len()), 0);
    let bytes = glb(&json, &gltf_buffer());
    let mesh = gltf::parse(&bytes, "scene.glb", None).unwrap();
    assert_soup_eq(&soup(&mesh), &expected_gltf_soup());

    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("scene data.bin"), gltf_buffer()).unwrap();
    let json = gltf_json(&format!(r#"{{"byteLength": {}, "uri": "scene%20data.bin"}}"#, gltf_buffer().len()), 0);
    std::fs::write(dir.path().join("scene.gltf"), &json).unwrap();
    std::fs::write(dir.path().join("scene.glb"), &bytes).unwrap();
    for name in ["scene.gltf", "scene.glb"] {
        let path = dir.path().join(name);
        assert_soup_eq(&soup(&gltf::load(&path).unwrap()), &expected_gltf_soup());
        assert_eq!(load_scene(&path).unwrap().triangle_count(), 11);
    }
    // The external file missing.
    std::fs::remove_file(dir.path().join("scene data.bin")).unwrap();
    let path = dir.path().join("scene.gltf");
    assert_error(gltf::load(&path), &path.display().to_string(), "buffer 0", "cannot read");
}

#[test]
fn gltf_sparse_accessor_replaces_values() {
    // Accessor 0 (the triangle) with vertex 1 replaced by (4, 0, 0) through a sparse block
    // stored after the buffer: index u8 1 (padded to 4), value (4,0,0).
    let mut buffer = gltf_buffer();
    let sparse_at = buffer.len();
    buffer.extend_from_slice(&[1, 0, 0, 0]);
    buffer.extend(f32_bytes(&[4., 0., 0.]));
    let json = gltf_json(&format!(r#"{{"byteLength": {}}}"#, buffer.len()), 1)
        .replace(
            r#"{"buffer": 0, "byteOffset": 116, "byteLength": 72}"#,
            &format!(
                r#"{{"buffer": 0, "byteOffset": 116, "byteLength": 72}}, {{"buffer": 0, "byteOffset": {sparse_at}, "byteLength": 1}}, {{"buffer": 0, "byteOffset": {}, "byteLength": 12}}"#,
                sparse_at + 4
            ),
        )
        .replacen(
            r#""max": [1,1,0]}"#,
            r#""max": [4,1,0], "sparse": {"count": 1, "indices": {"bufferView": 4, "componentType": 5121}, "values": {"bufferView": 5}}}"#,
            1,
        );
    let mesh = gltf::parse(&glb(&json, &buffer), "sparse.glb", None).unwrap();
    assert_soup_eq(&soup(&mesh), &[[v(0., 0., 0.), v(4., 0., 0.), v(0., 1., 0.)]]);
}

#[test]
fn gltf_errors_name_the_place() {
    let base = gltf_json(&data_uri_buffer(), 0);
    let with_buffer = |buffer: &str| gltf_json(buffer, 0);
    let blen = gltf_buffer().len();
    let cases: Vec<(String, &str, &str)> = vec![
        (base.replacen("\"asset\"", "\"asset\" 1", 1), "line 2 column", "expected"),
        (
            base.replace(r#""byteOffset": 116, "byteLength": 72"#, r#""byteOffset": 116, "byteLength": 720"#),
            "accessor 3",
            "past the end of buffer 0",
        ),
        (
            base.replace(r#""componentType": 5126, "count": 6,"#, r#""componentType": 5126, "count": 60000000000,"#),
            "accessor 3",
            "do not fit",
        ),
        (
            base.replace(
                r#""bufferView": 1, "componentType": 5123, "count": 6,"#,
                r#""bufferView": 1, "componentType": 5123, "count": 7,"#,
            ),
            "accessor 2",
            "do not fit",
        ),
        (
            base.replace(
                r#""bufferView": 3, "componentType": 5126, "count": 6,"#,
                r#""bufferView": 3, "componentType": 5126, "count": 5,"#,
            ),
            "mesh 1 primitive 1",
            "out of range",
        ),
        (base.replace(r#""byteLength": 68, "byteStride": 16"#, r#""byteLength": 68, "byteStride": 8"#), "", ""),
        (
            with_buffer(&format!(r#"{{"byteLength": {}, "uri": "data:application/octet-stream;base64,AAAA"}}"#, blen)),
            "buffer 0",
            "byteLength",
        ),
        (
            with_buffer(&format!(r#"{{"byteLength": {blen}, "uri": "data:application/octet-stream;base64,!!!"}}"#)),
            "buffer 0",
            "base64",
        ),
        (with_buffer(&format!(r#"{{"byteLength": {blen}, "uri": "other.bin"}}"#)), "buffer 0", "no folder"),
        (with_buffer(&format!(r#"{{"byteLength": {blen}}}"#)), "buffer 0", "no GLB BIN chunk"),
        (base.replace(r#""mesh": 0, "children": [1]"#, r#""mesh": 0, "children": [1, 0]"#), "node 0", "reached twice"),
        (
            base.replace(r#""scenes": [{"nodes": [0, 2]}"#, r#""scenes": [{"nodes": [0, 9]}"#),
            "scenes[0].nodes[1]",
            "invalid glTF",
        ),
        (base.replace(r#""POSITION": 0"#, r#""NORMAL": 0"#), "meshes[0].primitives[0]", "invalid glTF"),
        (base.replace(r#""POSITION": 0"#, r#""POSITION": 31"#), "mesh 0 primitive 0", "does not exist"),
        (base.replace(r#""rotation": [0, 0"#, r#""rotation": [0, 1e39"#), "mesh 0 primitive 0", "not finite"),
    ];
    for (i, (json, place, words)) in cases.into_iter().enumerate() {
        let file = format!("case{i}.gltf");
        let result = gltf::parse(json.as_bytes(), &file, None);
        if place.is_empty() {
            // A stride smaller than the element: the crate's validation or ours, either way an error.
            let e = result.expect_err("stride 8 for 12-byte elements");
            assert_eq!(e.file, file);
            assert!(e.place.is_some(), "{e}");
            continue;
        }
        assert_overflow_or_error(result, &json, &file, place, words);
    }
    // GLB container errors: byte offsets.
    let json = gltf_json(&format!(r#"{{"byteLength": {}}}"#, gltf_buffer().len()), 0);
    let good = glb(&json, &gltf_buffer());
    assert_error(gltf::parse(&good[..10], "cut.glb", None), "cut.glb", "byte 0", "cut short");
    assert_error(gltf::parse(&good[..good.len() - 4], "cut.glb", None), "cut.glb", "byte 8", "the file has");
    let mut bad = good.clone();
    bad[4] = 1;
    assert_error(gltf::parse(&bad, "v1.glb", None), "v1.glb", "byte 4", "version 1");
    let mut bad = good.clone();
    bad[12..16].copy_from_slice(&u32::MAX.to_le_bytes());
    assert_error(gltf::parse(&bad, "chunk.glb", None), "chunk.glb", "byte 12", "runs past the end");
    let mut bad = good.clone();
    bad[16..20].copy_from_slice(b"BIN\0");
    assert_error(gltf::parse(&bad, "order.glb", None), "order.glb", "byte 12", "not JSON");
    // Only lines: no triangles.
    let lines = base.replace(r#""mode": 4"#, r#""mode": 3"#).replace(r#""mode": 5"#, r#""mode": 2"#);
    let lines = lines.replace(r#""mode": 6"#, r#""mode": 0"#).replace(r#""nodes": [0, 2]"#, r#""nodes": [2]"#);
    assert!(gltf::parse(lines.as_bytes(), "lines.gltf", None).unwrap_err().message.contains("no triangles"));
}

// ------------------------------------------------------------------------------------------
// views.json

#[test]
fn views_round_trip_and_errors() {
    let text = r#"{"scene": "s", "up": [0.0, 0.0, 1.0], "views": [
        {"name": "front", "eye": [0, -5, 1], "target": [0, 0, 0], "up": [0, 0, 1], "fov_y_deg": 45.0},
        {"name": "top", "eye": [0, 0, 9], "target": [0, 0, 0], "up": [0, 1, 0], "fov_y_deg": 60}]}"#;
    let views = views::parse(text.as_bytes(), "s.views.json").unwrap();
    assert_eq!(views.scene, "s");
    assert_eq!(views.up, Vec3::Z);
    assert_eq!(views.views.len(), 2);
    assert_eq!(views.views[1].name, "top");
    assert_eq!(views.views[1].eye, v(0., 0., 9.));
    assert_eq!(views.views[1].fov_y_deg, 60.0);

    // Write a scene's views and read them back; load_scene attaches them.
    let dir = tempfile::tempdir().unwrap();
    let scene = bvhq_core::testing::random_soup(20, 1.0, 3).with_viewpoints(Vec3::Z, views.views.clone());
    let ply_path = dir.path().join("soup.ply");
    ply::write_binary(&ply_path, &scene).unwrap();
    views::write(&dir.path().join("soup.views.json"), &scene).unwrap();
    let back = views::load(&dir.path().join("soup.views.json")).unwrap();
    assert_eq!((back.up, &back.views), (Vec3::Z, &views.views));
    let loaded = load_scene(&ply_path).unwrap();
    assert_eq!(loaded.viewpoints, views.views);
    assert_eq!(loaded.up, Vec3::Z);

    let cases: Vec<(String, &str, &str)> = vec![
        (text.replacen("\"up\": [0.0, 0.0, 1.0]", "\"up\": [0.0, 0.0]", 1), "line 1 column", ""),
        (text.replace("\"fov_y_deg\": 60", "\"fov_y_deg\": 190"), "views[1] ('top')", "not in (0, 180)"),
        (text.replace("\"eye\": [0, 0, 9]", "\"eye\": [0, 0, 0]"), "views[1]", "same point"),
        (text.replace("\"name\": \"top\"", "\"name\": \"front\""), "views[1]", "second view"),
        (text.replacen("[0.0, 0.0, 1.0]", "[0.0, 0.0, 0.0]", 1), "up", "zero"),
        (text.replace("\"target\": [0, 0, 0], \"up\": [0, 1, 0]", "\"target\": [0, 0, 0]"), "line 3 column", "up"),
        (text.replace("[0, -5, 1]", "[0, -5, \"one\"]"), "line 2 column", "invalid type"),
    ];
    for (i, (json, place, words)) in cases.into_iter().enumerate() {
        let file = format!("case{i}.views.json");
        assert_error(views::parse(json.as_bytes(), &file), &file, place, words);
    }
}

#[test]
fn unknown_format_and_missing_file() {
    let e = load_scene(Path::new("scene.stl")).unwrap_err();
    assert!(e.file == "scene.stl" && e.message.contains("unknown scene format"), "{e}");
    for name in ["missing.obj", "missing.ply", "missing.glb"] {
        let e = load_scene(Path::new(name)).unwrap_err();
        assert!(e.file == name && e.message.contains("cannot read"), "{e}");
    }
}

// ------------------------------------------------------------------------------------------
// No panics on corrupted input

/// Feeds every truncation and `flips` random byte changes of `good` to `parse`: each must
/// return (Ok or Err), never panic. Returns how many gave errors.
fn assert_no_panic(name: &str, good: &[u8], flips: usize, parse: &dyn Fn(&[u8]) -> Result<Mesh, InputError>) -> usize {
    assert!(parse(good).is_ok(), "{name}: the valid file must load");
    let mut errors = 0;
    let mut check = |bytes: &[u8], what: &str| {
        let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| parse(bytes)));
        match outcome {
            Ok(Ok(_)) => {}
            Ok(Err(e)) => {
                assert!(!e.file.is_empty(), "{name}: {what}: {e}");
                errors += 1;
            }
            Err(_) => panic!("{name}: {what}: the loader panicked"),
        }
    };
    for len in 0..good.len() {
        check(&good[..len], &format!("truncated to {len} bytes"));
    }
    let mut rng = Rng::new(0x5eed ^ good.len() as u64);
    for k in 0..flips {
        let mut bytes = good.to_vec();
        let changes = 1 + rng.below(3) as usize;
        for _ in 0..changes {
            let at = rng.below(bytes.len() as u64) as usize;
            bytes[at] = match rng.below(4) {
                0 => bytes[at] ^ (1 << rng.below(8)),
                1 => 0xff,
                2 => b"0123456789 -.\n"[rng.below(14) as usize],
                _ => rng.below(256) as u8,
            };
        }
        check(&bytes, &format!("change {k}"));
    }
    errors
}

#[test]
fn corrupted_files_never_panic() {
    let obj_text = std::fs::read(data("shapes.obj")).unwrap();
    assert_no_panic("obj", &obj_text, 3000, &|b| obj::parse(b, "f.obj"));

    let ascii = std::fs::read(data("odd_layout_ascii.ply")).unwrap();
    assert_no_panic("ascii ply", &ascii, 3000, &|b| ply::parse(b, "f.ply"));
    for big_endian in [false, true] {
        let binary = odd_binary_ply(big_endian);
        let n = assert_no_panic("binary ply", &binary, 3000, &|b| ply::parse(b, "f.ply"));
        assert!(n >= binary.len(), "every truncation is an error");
    }

    let json = gltf_json(&data_uri_buffer(), 0);
    assert_no_panic("gltf", json.as_bytes(), 2000, &|b| gltf::parse(b, "f.gltf", None));
    let json = gltf_json(&format!(r#"{{"byteLength": {}}}"#, gltf_buffer().len()), 0);
    let bytes = glb(&json, &gltf_buffer());
    let n = assert_no_panic("glb", &bytes, 3000, &|b| gltf::parse(b, "f.glb", None));
    assert!(n >= bytes.len());

    let views_text = br#"{"scene": "s", "up": [0, 1, 0], "views": [{"name": "a", "eye": [0, 0, 5], "target": [0, 0, 0], "up": [0, 1, 0], "fov_y_deg": 45}]}"#;
    let as_mesh = |b: &[u8]| views::parse(b, "v.json").map(|_| Mesh::default());
    assert_no_panic("views", views_text, 2000, &as_mesh);
}

// ------------------------------------------------------------------------------------------
// The shared scenes

/// The shared scenes' folder (`$BVHQ_SHARED/scenes`, or `../shared/scenes` beside the
/// repository). Missing: a failure when the env var `CI` is set, else a printed skip.
fn shared_scenes() -> Option<PathBuf> {
    let dir = std::env::var_os("BVHQ_SHARED")
        .map(|s| PathBuf::from(s).join("scenes"))
        .unwrap_or_else(|| PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/scenes")));
    if dir.join("README.md").exists() {
        Some(dir)
    } else if std::env::var_os("CI").is_some() {
        panic!("CI is set but the shared scenes are missing: no README.md in {}", dir.display());
    } else {
        println!("skipped: no shared scenes at {} (set CI to make this a failure)", dir.display());
        None
    }
}

/// (file, triangles, vertices) from the table in the shared scenes' README.
fn readme_table(dir: &Path) -> Vec<(String, usize, usize)> {
    let readme = std::fs::read_to_string(dir.join("README.md")).unwrap();
    let number = |s: &str| s.trim().replace(',', "").parse::<usize>().ok();
    readme
        .lines()
        .filter_map(|line| {
            let cells: Vec<&str> = line.split('|').map(str::trim).collect();
            if cells.len() > 4 && cells[1].ends_with(".ply") {
                Some((cells[1].to_string(), number(cells[2])?, number(cells[3])?))
            } else {
                None
            }
        })
        .collect()
}

#[test]
fn shared_scenes_load_with_their_views() {
    let Some(dir) = shared_scenes() else { return };
    let table = readme_table(&dir);
    assert_eq!(table.len(), 11, "the README lists 11 scenes");
    for (file, triangles, vertices) in table {
        let path = dir.join(&file);
        let scene: Scene = load_scene(&path).unwrap();
        assert_eq!(scene.triangle_count(), triangles, "{file}");
        assert_eq!(scene.positions.len(), vertices, "{file}");
        let views = views::load(&path.with_extension("views.json")).unwrap();
        assert_eq!(views.scene, file.trim_end_matches(".ply"));
        assert!(views.views.len() >= 3, "{file}");
        assert_eq!(scene.viewpoints, views.views, "{file}: load_scene attaches the views");
        assert_eq!(scene.up, views.up);
    }
}

// ------------------------------------------------------------------------------------------
// Properties over generated meshes

mod generated {
    use super::*;
    use proptest::prelude::*;

    /// Any f32 the loaders accept (finite, within ±MAX_COORDINATE), extremes included.
    fn coordinate() -> impl Strategy<Value = f32> {
        let max = bvhq_core::scene::MAX_COORDINATE;
        prop_oneof![
            -1e6f32..1e6,
            Just(0.0f32),
            Just(-0.0f32),
            Just(max),
            Just(-max),
            Just(f32::MIN_POSITIVE),
            any::<f32>().prop_filter("within the bound", move |x| x.is_finite() && x.abs() <= max)
        ]
    }

    fn mesh() -> impl Strategy<Value = (Vec<Vec3>, Vec<Vec<u32>>)> {
        prop::collection::vec((coordinate(), coordinate(), coordinate()), 1..40).prop_flat_map(|p| {
            let n = p.len() as u32;
            let polygon = prop::collection::vec(0..n, 3..7);
            let positions: Vec<Vec3> = p.into_iter().map(|(x, y, z)| Vec3::new(x, y, z)).collect();
            (Just(positions), prop::collection::vec(polygon, 1..30))
        })
    }

    fn fan(polygons: &[Vec<u32>]) -> Vec<[u32; 3]> {
        polygons.iter().flat_map(|c| (1..c.len() - 1).map(move |k| [c[0], c[k], c[k + 1]])).collect()
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        /// Writing a scene as PLY and reading it back gives the same positions and indices.
        #[test]
        fn ply_round_trip((positions, polygons) in mesh()) {
            let scene = Scene::new("p", "<test>", positions, fan(&polygons)).unwrap();
            let mesh = ply::parse(&ply::to_binary(&scene), "p.ply").unwrap();
            prop_assert_eq!(&mesh.positions, &scene.positions);
            prop_assert_eq!(&mesh.indices, &scene.indices);
        }

        /// An OBJ written with shortest round-trip floats, polygons of 3..6 corners, each corner
        /// absolute or relative at random, reads back as the fan triangulation.
        #[test]
        fn obj_polygons_fan_triangulated((positions, polygons) in mesh(), relative in any::<u64>()) {
            let mut text = String::from("o generated\n");
            for p in &positions {
                text += &format!("v {:?} {:?} {:?}\n", p.x, p.y, p.z);
            }
            let n = positions.len() as i64;
            for (f, polygon) in polygons.iter().enumerate() {
                text += "f";
                for (k, &c) in polygon.iter().enumerate() {
                    let use_relative = (relative >> ((f * 7 + k) % 64)) & 1 == 1;
                    let index = if use_relative { c as i64 - n } else { c as i64 + 1 };
                    text += &format!(" {index}/1/{}", k + 1);
                }
                text += "\n";
            }
            let mesh = obj::parse(text.as_bytes(), "g.obj").unwrap();
            prop_assert_eq!(&mesh.positions, &positions);
            prop_assert_eq!(mesh.indices, fan(&polygons));
        }
    }
}

// ------------------------------------------------------------------------------------------
// Hostile input: sizes, offsets and coordinates at the extremes, lenient syntax

/// Runs `f` on its own thread and fails when it takes longer than `seconds` (a hang).
fn within<T: Send + 'static>(seconds: u64, what: &str, f: impl FnOnce() -> T + Send + 'static) -> T {
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let _ = tx.send(std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)));
    });
    match rx.recv_timeout(std::time::Duration::from_secs(seconds)) {
        Ok(Ok(v)) => v,
        Ok(Err(_)) => panic!("{what}: panicked"),
        Err(_) => panic!("{what}: still running after {seconds} s"),
    }
}

/// `parse` on `bytes` must return an error (never panic) naming `file`, `place` and `words`.
#[track_caller]
fn assert_rejects(parse: impl FnOnce() -> Result<Mesh, InputError>, file: &str, place: &str, words: &str) {
    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(parse))
        .unwrap_or_else(|_| panic!("{file}: the loader panicked"));
    assert_error(result, file, place, words);
}

/// Edits of the data-URI glTF scene for `gltf_huge_counts_and_offsets_are_errors`: a text of the
/// file, its replacement (`{n}` stands for the huge number), the place and words of the error.
const HUGE_EDITS: [(&str, &str, &str, &str); 5] = [
    // Accessor counts.
    (r#""componentType": 5126, "count": 6,"#, r#""componentType": 5126, "count": {n},"#, "accessor 3", "buffer view 3"),
    (
        r#""bufferView": 1, "componentType": 5123, "count": 6,"#,
        r#""bufferView": 1, "componentType": 5123, "count": {n},"#,
        "accessor 2",
        "buffer view 1",
    ),
    // An accessor's byte offset.
    (r#""bufferView": 2, "byteOffset": 4,"#, r#""bufferView": 2, "byteOffset": {n},"#, "accessor 1", "buffer view 2"),
    // A buffer view's offset and length.
    (r#""byteOffset": 116, "byteLength": 72"#, r#""byteOffset": {n}, "byteLength": 72"#, "accessor 3", "buffer view 3"),
    (
        r#""byteOffset": 116, "byteLength": 72"#,
        r#""byteOffset": 116, "byteLength": {n}"#,
        "accessor 3",
        "buffer view 3",
    ),
];

#[test]
fn gltf_huge_counts_and_offsets_are_errors() {
    let base = gltf_json(&data_uri_buffer(), 0);
    let huge = [(1u64 << 62).to_string(), (u64::MAX - 5).to_string(), u64::MAX.to_string(), (1u64 << 32).to_string()];
    for (k, n) in huge.iter().enumerate() {
        let mut cases: Vec<(String, &str, &str)> = HUGE_EDITS
            .iter()
            .map(|&(from, to, place, words)| (base.replace(from, &to.replace("{n}", n)), place, words))
            .collect();
        // A buffer's byteLength.
        cases.push((
            gltf_json(&data_uri_buffer().replacen(&format!("{}", gltf_buffer().len()), n, 1), 0),
            "buffer 0",
            "byteLength",
        ));
        for (i, (json, place, words)) in cases.into_iter().enumerate() {
            let file = format!("huge{k}_{i}.gltf");
            assert_rejects(|| gltf::parse(json.as_bytes(), &file, None), &file, place, words);
        }
    }
    // Sparse counts and offsets: the sparse test scene with its sparse block's numbers replaced.
    let sparse = |count: &str, offset: &str| {
        gltf_json(&data_uri_buffer(), 1).replacen(
            r#""max": [1,1,0]}"#,
            &format!(
                r#""max": [4,1,0], "sparse": {{"count": {count}, "indices": {{"bufferView": 1, "byteOffset": {offset}, "componentType": 5123}}, "values": {{"bufferView": 0}}}}}}"#
            ),
            1,
        )
    };
    for n in &huge {
        for (i, json) in [sparse(n, "0"), sparse("1", n)].into_iter().enumerate() {
            let file = format!("sparse{i}.gltf");
            assert_rejects(|| gltf::parse(json.as_bytes(), &file, None), &file, "accessor 0", "buffer view");
        }
    }
    assert!(gltf::parse(sparse("1", "0").as_bytes(), "sparse.gltf", None).is_ok());
}

#[test]
fn gltf_version_must_be_2() {
    let base = gltf_json(&data_uri_buffer(), 0);
    for version in ["1.0", "3.0", "2", "20.0", "x"] {
        let json = base.replace(r#""version": "2.0""#, &format!(r#""version": "{version}""#));
        assert_rejects(|| gltf::parse(json.as_bytes(), "v.gltf", None), "v.gltf", "asset.version", "glTF 2.0");
    }
    let json = base.replace(r#""version": "2.0""#, r#""version": "2.1""#);
    assert!(gltf::parse(json.as_bytes(), "v.gltf", None).is_ok());
    let json = base.replace(r#""version": "2.0""#, r#""version": "2.0", "minVersion": "2.1""#);
    assert_rejects(|| gltf::parse(json.as_bytes(), "v.gltf", None), "v.gltf", "asset.minVersion", "2.1");
}

/// A one-triangle glTF whose POSITION accessor has `component_type` (5120 BYTE ... 5126 FLOAT),
/// `normalized`, stride 8 (or 12 for floats) over `data`, and the given top-level extras.
fn quantized_gltf(component_type: u32, normalized: bool, data: &[u8], stride: usize, top: &str) -> String {
    format!(
        r#"{{"asset": {{"version": "2.0"}}{top}, "scenes": [{{"nodes": [0]}}], "nodes": [{{"mesh": 0}}],
  "meshes": [{{"primitives": [{{"attributes": {{"POSITION": 0}}}}]}}],
  "buffers": [{{"byteLength": {len}, "uri": "data:application/octet-stream;base64,{b64}"}}],
  "bufferViews": [{{"buffer": 0, "byteLength": {len}, "byteStride": {stride}}}],
  "accessors": [{{"bufferView": 0, "componentType": {component_type}, "normalized": {normalized}, "count": 3, "type": "VEC3", "min": [0,0,0], "max": [1,1,1]}}]}}"#,
        len = data.len(),
        b64 = base64::encode(data)
    )
}

#[test]
fn gltf_integer_positions_need_mesh_quantization() {
    // USHORT positions (stride 8): (0,0,0) (65535,0,0) (0,65535,2).
    let mut ushort = Vec::new();
    for p in [[0u16, 0, 0], [65535, 0, 0], [0, 65535, 2]] {
        for c in p {
            ushort.extend_from_slice(&c.to_le_bytes());
        }
        ushort.extend_from_slice(&[0, 0]);
    }
    // Without the extension: rejected, naming the accessor.
    let json = quantized_gltf(5123, false, &ushort, 8, "");
    assert_rejects(|| gltf::parse(json.as_bytes(), "q.gltf", None), "q.gltf", "accessor 0", "KHR_mesh_quantization");
    let json = quantized_gltf(5123, true, &ushort, 8, "");
    assert_rejects(|| gltf::parse(json.as_bytes(), "q.gltf", None), "q.gltf", "accessor 0", "KHR_mesh_quantization");
    // With it (used, or used and required): decoded, `normalized` applied.
    for top in [
        r#", "extensionsUsed": ["KHR_mesh_quantization"]"#,
        r#", "extensionsUsed": ["KHR_mesh_quantization"], "extensionsRequired": ["KHR_mesh_quantization"]"#,
    ] {
        let json = quantized_gltf(5123, false, &ushort, 8, top);
        let mesh = gltf::parse(json.as_bytes(), "q.gltf", None).unwrap();
        assert_eq!(mesh.positions, vec![v(0., 0., 0.), v(65535., 0., 0.), v(0., 65535., 2.)]);
        let json = quantized_gltf(5123, true, &ushort, 8, top);
        let mesh = gltf::parse(json.as_bytes(), "q.gltf", None).unwrap();
        assert_eq!(mesh.positions, vec![v(0., 0., 0.), v(1., 0., 0.), v(0., 1., 2. / 65535.)]);
        // Signed bytes, normalized: -128 and -127 both map to -1 (stride 4).
        let bytes: Vec<u8> =
            [[-128i8, 127, 0, 0], [-127, 0, 64, 0], [0, 0, 1, 0]].iter().flatten().map(|&b| b as u8).collect();
        let json = quantized_gltf(5120, true, &bytes, 4, top);
        let mesh = gltf::parse(json.as_bytes(), "q.gltf", None).unwrap();
        assert_eq!(mesh.positions, vec![v(-1., 1., 0.), v(-1., 0., 64. / 127.), v(0., 0., 1. / 127.)]);
        // Elements not aligned to 4 bytes (stride 6) and UNSIGNED_INT positions stay errors.
        let json = quantized_gltf(5123, false, &ushort[..18], 6, top);
        assert_rejects(|| gltf::parse(json.as_bytes(), "q.gltf", None), "q.gltf", "", "");
        let json = quantized_gltf(5125, false, &[0u8; 36], 12, top);
        assert_rejects(|| gltf::parse(json.as_bytes(), "q.gltf", None), "q.gltf", "accessor 0", "UNSIGNED_INT");
    }
    // Other required extensions are refused (the geometry may depend on them).
    let json = quantized_gltf(5126, false, &[0u8; 36], 12, r#", "extensionsRequired": ["KHR_draco_mesh_compression"]"#);
    assert_rejects(|| gltf::parse(json.as_bytes(), "d.gltf", None), "d.gltf", "extensionsRequired", "");
}

#[test]
fn coordinates_beyond_the_bound_are_rejected_at_load() {
    let big = bvhq_core::scene::MAX_COORDINATE * 4.0;
    // OBJ: the line of the vertex.
    for x in ["3e38", "-3e38", "1e30", &format!("{big:e}")] {
        let text = format!("v 0 0 0\nv {x} 0 0\nv 0 1 0\nf 1 2 3\n");
        assert_rejects(|| obj::parse(text.as_bytes(), "big.obj"), "big.obj", "line 2", "beyond");
    }
    // PLY, binary and ASCII.
    let body = triangle_body([0, 1, 2], 3e38);
    assert_rejects(|| ply::parse(&simple_binary_ply("3", "1", &body), "big.ply"), "big.ply", "byte", "beyond");
    let ascii = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n\
                 element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1e30 0 0\n0 1 0\n3 0 1 2\n";
    assert_rejects(|| ply::parse(ascii.as_bytes(), "big.ply"), "big.ply", "line 11", "beyond");
    // glTF: through the node transform too.
    let base = gltf_json(&data_uri_buffer(), 0);
    let json = base.replace(r#""translation": [1, 0, 0]"#, r#""translation": [1e30, 0, 0]"#);
    assert_rejects(|| gltf::parse(json.as_bytes(), "big.gltf", None), "big.gltf", "mesh 0 primitive 0", "beyond");
    // At the bound: accepted, and a scene.
    let m = bvhq_core::scene::MAX_COORDINATE;
    let text = format!("v {m:e} {m:e} {m:e}\nv -{m:e} -{m:e} -{m:e}\nv -{m:e} {m:e} 0\nf 1 2 3\n");
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("edge.obj");
    std::fs::write(&path, text).unwrap();
    let scene = load_scene(&path).unwrap();
    assert!(scene.bounds().surface_area().is_finite() && scene.total_area().is_finite());
}

#[test]
fn obj_lenient_syntax_is_an_error() {
    let good = OBJ_VERTICES;
    let cases: &[(&str, &str, &str)] = &[
        ("f 1 2 -9223372036854775808\n", "line 4", "vertex index"),
        ("f 1 2 -9223372036854775809\n", "line 4", "vertex index"),
        ("f 1 2 9223372036854775807\n", "line 4", "out of range"),
        ("f 1 2 -4294967299\n", "line 4", "before the first vertex"),
        ("f 1 2 4294967295\n", "line 4", "out of range"),
        ("f 1 2 4294967296\n", "line 4", "out of range"),
        ("f 1/2/3/4 2 3\n", "line 4", "corner"),
        ("f 1/ 2 3\n", "line 4", "corner"),
        ("f 1/x 2 3\n", "line 4", "corner"),
        ("f 1//x 2 3\n", "line 4", "corner"),
        ("f 1/0 2 3\n", "line 4", "corner"),
        ("f 1 2 3 \\", "line 4", "continu"),
        ("f 1 2 3 \\\n", "line 4", "continu"),
        ("f 1 2 \\\n3 \\\n", "line 4", "continu"),
        ("f 1 2 3\nf 1 2 \\\r\n", "line 5", "continu"),
    ];
    assert_obj_tails_rejected("lenient", cases);
    // An index past the vertices, through load_scene: the error names the line.
    let dir = tempfile::tempdir().unwrap();
    for (i, tail) in ["f 1 2 4\n", "f 1 2 3\nf 2 3 4\nv 1 1 1\nv 2 2 2\nf 1 2 6\n"].iter().enumerate() {
        let path = dir.path().join(format!("range{i}.obj"));
        std::fs::write(&path, format!("{good}{tail}")).unwrap();
        let e = load_scene(&path).unwrap_err();
        assert!(e.place.as_deref().unwrap_or("").starts_with("line "), "{e}");
        assert!(e.message.contains("out of range"), "{e}");
    }
    // Still accepted: every corner form, continuations followed by a line, forward references.
    let text = format!("{good}f 1/1 2//1 3/1/1\nf 1 2 \\\n 3\nf -3 -2 -1\n");
    assert_eq!(obj::parse(text.as_bytes(), "ok.obj").unwrap().indices.len(), 3);
}

#[test]
fn ply_elements_without_properties_do_not_hang() {
    for count in ["4611686018427387904", "18446744073709551615"] {
        let ascii = format!(
            "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n\
             element nothing {count}\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n\
             0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n"
        );
        let mesh = within(10, "ascii", move || ply::parse(ascii.as_bytes(), "empty_element.ply")).unwrap();
        assert_eq!(mesh.indices, vec![[0, 1, 2]]);
    }
}

#[test]
fn views_are_validated() {
    let view = |eye: &str, target: &str, up: &str, fov: &str| {
        format!(
            r#"{{"up": [0, 0, 1], "views": [{{"name": "ok", "eye": [0, -5, 0], "target": [0, 0, 0], "up": [0, 0, 1], "fov_y_deg": 45}},
            {{"name": "bad", "eye": {eye}, "target": {target}, "up": {up}, "fov_y_deg": {fov}}}]}}"#
        )
    };
    let good = view("[0, -5, 1]", "[0, 0, 0]", "[0, 0, 1]", "45");
    assert_eq!(views::parse(good.as_bytes(), "v.views.json").unwrap().views.len(), 2);
    let cases: Vec<(String, &str, &str)> = vec![
        // up parallel to the view direction (looking straight down with up = z), or nearly.
        (view("[0, 0, 9]", "[0, 0, 0]", "[0, 0, 1]", "45"), "views[1] ('bad')", "parallel"),
        (view("[0, 0, 9]", "[0, 0, 0]", "[0, 0, -3]", "45"), "views[1] ('bad')", "parallel"),
        (view("[0, 0, 9]", "[0, 0, 0]", "[0, 1e-7, 1]", "45"), "views[1] ('bad')", "parallel"),
        (view("[0, 0, 0]", "[0, 0, 0]", "[0, 0, 1]", "45"), "views[1] ('bad')", "same point"),
        (view("[1e-30, 0, 0]", "[0, 0, 0]", "[0, 0, 1]", "45"), "views[1] ('bad')", "direction"),
        (view("[0, -5, 1]", "[0, 0, 0]", "[0, 0, 1e-30]", "45"), "views[1] ('bad')", "up"),
        (view("[0, -5, 1e39]", "[0, 0, 0]", "[0, 0, 1]", "45"), "views[1] ('bad')", "not finite"),
        (view("[0, -5, 1]", "[0, 0, 0]", "[0, 0, 1]", "1e39"), "views[1] ('bad')", "fov_y_deg"),
        (view("[0, -5, 1]", "[0, 0, 0]", "[0, 0, 1]", "0"), "views[1] ('bad')", "fov_y_deg"),
        (view("[0, -5, 1]", "[0, 0, 0]", "[0, 0, 1]", "180"), "views[1] ('bad')", "fov_y_deg"),
        (r#"{"up": [0, 0, 1], "views": []}"#.to_string(), "views", "no views"),
        (r#"{"up": [0, 0, 1e39], "views": []}"#.to_string(), "up", ""),
    ];
    for (i, (json, place, words)) in cases.into_iter().enumerate() {
        let file = format!("case{i}.views.json");
        let result = std::panic::catch_unwind(|| views::parse(json.as_bytes(), &file)).expect("no panic");
        assert_overflow_or_error(result, &json, &file, place, words);
    }
}

/// Every built-in scene's viewpoints, written as `bvhq scenes gen` writes them, pass the
/// views.json checks (so a generated scene always reads back).
#[test]
fn zoo_views_pass_the_views_checks() {
    let kinds = bvhq_scenes::zoo::kinds();
    assert!(kinds.len() >= 10, "{} kinds", kinds.len());
    for kind in kinds {
        let scene = bvhq_scenes::zoo::generate(kind.name, 5_000, 1).unwrap();
        assert!(scene.viewpoints.len() >= 3, "{}", kind.name);
        let file = format!("{}.views.json", kind.name);
        let back = views::parse(views::to_json(&scene).as_bytes(), &file).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(back.views, scene.viewpoints, "{file}");
        assert!(Scene::try_new("z", kind.name, scene.positions.clone(), scene.indices.clone()).is_ok());
    }
}
