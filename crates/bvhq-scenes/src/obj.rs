//! Wavefront OBJ: vertex positions (`v x y z [w]`; `w`, a weight for rational curves, is ignored
//! as in most polygon readers) and faces (`f a b c ...`, corners `v`, `v/vt`, `v//vn`,
//! `v/vt/vn`, 1-based or negative = relative to the last vertex), polygons fan-triangulated,
//! degenerate triangles kept. Groups, objects, materials, texture
//! coordinates, normals, lines, points and free-form statements are read past and ignored.
//! A trailing `\` joins a line with the next one. Coordinates must be finite and within
//! ±[`bvhq_core::scene::MAX_COORDINATE`]; indices must fit a u32 mesh; anything else (extra `/`
//! parts, an index that overflows, a continuation at the end of the file) is an error naming
//! the line. [`to_text`] writes the same format back (`v` and triangle `f` lines).
//!
//! Parsed by hand, not with `tobj`: tobj's errors (`LoadError::FaceParseError` and the like)
//! carry no line number, and it silently skips lines it does not understand, so a binary file
//! or a typo loads as a smaller mesh. This parser names the line of every error and rejects
//! statements that are not OBJ.

use crate::Mesh;
use bvhq_core::scene::{coordinate_in_range, coordinate_too_large};
use bvhq_core::InputError;
use glam::Vec3;
use std::path::Path;

/// Reads an OBJ file.
pub fn load(path: &Path) -> Result<Mesh, InputError> {
    let file = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|e| InputError::new(&file, format!("cannot read: {e}")))?;
    parse(&bytes, &file)
}

/// OBJ statements that carry no triangles: read past.
const IGNORED: &[&[u8]] = &[
    b"vt",
    b"vn",
    b"vp",
    b"g",
    b"o",
    b"s",
    b"mg",
    b"usemtl",
    b"mtllib",
    b"usemap",
    b"maplib",
    b"l",
    b"p",
    b"cstype",
    b"deg",
    b"bmat",
    b"step",
    b"curv",
    b"curv2",
    b"surf",
    b"parm",
    b"trim",
    b"hole",
    b"scrv",
    b"sp",
    b"end",
    b"con",
    b"bevel",
    b"c_interp",
    b"d_interp",
    b"lod",
    b"shadow_obj",
    b"trace_obj",
    b"ctech",
    b"stech",
    b"call",
    b"csh",
];

/// Reads OBJ data from memory; `file` names it in errors.
pub fn parse(bytes: &[u8], file: &str) -> Result<Mesh, InputError> {
    let mut mesh = Mesh::default();
    let mut corners: Vec<u32> = Vec::with_capacity(16);
    // Faces may name vertices defined later: the first such corner is checked at the end.
    let mut forward_reference: Option<(usize, u64)> = None;
    let mut joined: Vec<u8> = Vec::new();
    // The lines of the file; the empty piece after a final newline is not a line.
    let body = bytes.strip_suffix(b"\n").unwrap_or(bytes);
    let mut lines = body.split(|&b| b == b'\n').enumerate();
    while let Some((index, raw)) = lines.next() {
        let line_no = index + 1;
        let error = |msg: String| InputError::at(file, format!("line {line_no}"), msg);
        let mut line = raw.strip_suffix(b"\r").unwrap_or(raw);
        // A trailing backslash continues the statement on the next line (which must exist).
        if let Some(first) = line.strip_suffix(b"\\") {
            joined.clear();
            joined.extend_from_slice(first);
            let mut continued = true;
            for (_, next) in lines.by_ref() {
                let next = next.strip_suffix(b"\r").unwrap_or(next);
                joined.push(b' ');
                match next.strip_suffix(b"\\") {
                    Some(part) => joined.extend_from_slice(part),
                    None => {
                        joined.extend_from_slice(next);
                        continued = false;
                        break;
                    }
                }
            }
            if continued {
                return Err(error("the statement ends with a line continuation '\\' at the end of the file".into()));
            }
            line = &joined;
        }
        let mut words = line.split(|b| b.is_ascii_whitespace()).filter(|w| !w.is_empty());
        let Some(keyword) = words.next() else { continue };
        match keyword {
            b"v" => {
                let mut xyz = [0f32; 3];
                let mut n = 0;
                for word in words {
                    let value = parse_f32(word).ok_or_else(|| {
                        error(format!("vertex coordinate '{}' is not a number", String::from_utf8_lossy(word)))
                    })?;
                    if n < 3 {
                        xyz[n] = value;
                    }
                    n += 1;
                }
                // x y z, then an optional w (or r g b colours, a common extension): ignored.
                if !(3..=7).contains(&n) {
                    return Err(error(format!("a vertex needs 3 coordinates (x y z [w]), this one has {n}")));
                }
                let p = Vec3::from_array(xyz);
                if !p.is_finite() {
                    return Err(error(format!("vertex coordinate is not finite: {p:?}")));
                }
                if !coordinate_in_range(p) {
                    return Err(error(coordinate_too_large(p)));
                }
                if mesh.positions.len() >= u32::MAX as usize {
                    return Err(error("more vertices than bvhq supports".into()));
                }
                mesh.positions.push(p);
            }
            b"f" | b"fo" => {
                corners.clear();
                let defined = mesh.positions.len() as u64;
                for word in words {
                    let bad_corner = || {
                        error(format!(
                            "face corner '{}' is not v, v/vt, v//vn or v/vt/vn (non-zero integers)",
                            String::from_utf8_lossy(&word[..word.len().min(40)])
                        ))
                    };
                    let parts: Vec<&[u8]> = word.split(|&b| b == b'/').collect();
                    // v | v/vt | v//vn | v/vt/vn: the texture and normal indices are checked for
                    // syntax only (they are not read).
                    let well_formed = match parts[..] {
                        [_] => true,
                        [_, vt] => is_index(vt),
                        [_, vt, vn] => (vt.is_empty() || is_index(vt)) && is_index(vn),
                        _ => false,
                    };
                    if !well_formed {
                        return Err(bad_corner());
                    }
                    let text = std::str::from_utf8(parts[0]).unwrap_or("");
                    // i64 covers every index a u32 mesh can name, relative or absolute; larger
                    // magnitudes do not parse and are reported, never wrapped.
                    let Ok(k) = text.parse::<i64>() else {
                        return Err(error(format!(
                            "face corner '{}' does not start with a vertex index (an integer of at most 10 digits)",
                            String::from_utf8_lossy(&word[..word.len().min(40)])
                        )));
                    };
                    let v = match k {
                        0 => return Err(error("vertex index 0 (OBJ indices start at 1)".into())),
                        k if k < 0 => {
                            if k.unsigned_abs() > defined {
                                return Err(error(format!(
                                    "relative vertex index {k} reaches before the first vertex ({defined} defined so far)"
                                )));
                            }
                            defined - k.unsigned_abs()
                        }
                        k => {
                            let k = k as u64;
                            if k > u32::MAX as u64 {
                                return Err(error(format!("vertex index {k} is out of range (at most {})", u32::MAX)));
                            }
                            if k > defined && forward_reference.is_none_or(|(_, largest)| largest < k) {
                                forward_reference = Some((line_no, k));
                            }
                            k - 1
                        }
                    };
                    corners.push(v as u32);
                }
                if corners.len() < 3 {
                    return Err(error(format!("a face needs at least 3 corners, this one has {}", corners.len())));
                }
                for k in 1..corners.len() - 1 {
                    mesh.indices.push([corners[0], corners[k], corners[k + 1]]);
                }
            }
            _ if keyword.starts_with(b"#") => {}
            _ if IGNORED.contains(&keyword) => {}
            _ => {
                return Err(error(format!(
                    "'{}' is not an OBJ statement",
                    String::from_utf8_lossy(&keyword[..keyword.len().min(40)])
                )))
            }
        }
    }
    if let Some((line, k)) = forward_reference {
        if k > mesh.positions.len() as u64 {
            return Err(InputError::at(
                file,
                format!("line {line}"),
                format!("vertex index {k} is out of range (the file has {} vertices)", mesh.positions.len()),
            ));
        }
    }
    if mesh.indices.is_empty() {
        return Err(InputError::new(file, "the file has no faces"));
    }
    Ok(mesh)
}

/// A texture or normal index: a non-zero integer (relative when negative).
fn is_index(word: &[u8]) -> bool {
    std::str::from_utf8(word).ok().and_then(|t| t.parse::<i64>().ok()).is_some_and(|k| k != 0)
}

/// The scene as OBJ text: one `v x y z` per vertex (shortest round-trip decimals, so reading
/// it back gives the same f32 values) and one `f a b c` per triangle (1-based), after a
/// comment line naming the scene.
pub fn to_text(scene: &bvhq_core::Scene) -> String {
    use std::fmt::Write;
    let clean = |s: &str| s.replace(['\n', '\r'], " ");
    let mut out = format!("# bvhq scene {} (from {})\n", clean(&scene.name), clean(&scene.source));
    for p in &scene.positions {
        let _ = writeln!(out, "v {:?} {:?} {:?}", p.x, p.y, p.z);
    }
    for [a, b, c] in &scene.indices {
        let _ = writeln!(out, "f {} {} {}", a + 1, b + 1, c + 1);
    }
    out
}

/// Writes a scene as OBJ (see [`to_text`]), atomically (temporary file, then rename).
pub fn write(path: &Path, scene: &bvhq_core::Scene) -> std::io::Result<()> {
    bvhq_core::treefile::write_atomic(path, to_text(scene).as_bytes())
}

fn parse_f32(word: &[u8]) -> Option<f32> {
    std::str::from_utf8(word).ok()?.parse().ok()
}
