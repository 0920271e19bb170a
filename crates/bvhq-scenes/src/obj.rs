//! Wavefront OBJ: vertex positions (`v x y z [w]`; `w`, a weight for rational curves, is ignored
//! as in most polygon readers) and faces (`f a b c ...`, corners `v`, `v/vt`, `v//vn`,
//! `v/vt/vn`, 1-based or negative = relative to the last vertex), polygons fan-triangulated,
//! degenerate triangles kept. Groups, objects, materials, texture
//! coordinates, normals, lines, points and free-form statements are read past and ignored.
//!
//! Parsed by hand, not with `tobj`: tobj's errors (`LoadError::FaceParseError` and the like)
//! carry no line number, and it silently skips lines it does not understand, so a binary file
//! or a typo loads as a smaller mesh. This parser names the line of every error and rejects
//! statements that are not OBJ.

use crate::Mesh;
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
    let mut lines = bytes.split(|&b| b == b'\n').enumerate();
    while let Some((index, raw)) = lines.next() {
        let line_no = index + 1;
        let mut line = raw.strip_suffix(b"\r").unwrap_or(raw);
        // A trailing backslash continues the statement on the next line.
        if line.ends_with(b"\\") {
            joined.clear();
            joined.extend_from_slice(&line[..line.len() - 1]);
            for (_, next) in lines.by_ref() {
                let next = next.strip_suffix(b"\r").unwrap_or(next);
                joined.push(b' ');
                match next.strip_suffix(b"\\") {
                    Some(part) => joined.extend_from_slice(part),
                    None => {
                        joined.extend_from_slice(next);
                        break;
                    }
                }
            }
            line = &joined;
        }
        let error = |msg: String| InputError::at(file, format!("line {line_no}"), msg);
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
                if mesh.positions.len() >= u32::MAX as usize {
                    return Err(error("more vertices than bvhq supports".into()));
                }
                mesh.positions.push(p);
            }
            b"f" | b"fo" => {
                corners.clear();
                let defined = mesh.positions.len() as i64;
                for word in words {
                    let first = word.split(|&b| b == b'/').next().unwrap_or_default();
                    let text = std::str::from_utf8(first).unwrap_or("");
                    let Ok(k) = text.parse::<i64>() else {
                        return Err(error(format!(
                            "face corner '{}' does not start with a vertex index",
                            String::from_utf8_lossy(word)
                        )));
                    };
                    let v = match k {
                        0 => return Err(error("vertex index 0 (OBJ indices start at 1)".into())),
                        k if k < 0 => {
                            if -k > defined {
                                return Err(error(format!(
                                    "relative vertex index {k} reaches before the first vertex ({defined} defined so far)"
                                )));
                            }
                            defined + k
                        }
                        k => {
                            if k > u32::MAX as i64 {
                                return Err(error(format!("vertex index {k} is out of range")));
                            }
                            let largest_so_far = match forward_reference {
                                Some((_, v)) => v < k as u64,
                                None => true,
                            };
                            if k > defined && largest_so_far {
                                forward_reference = Some((line_no, k as u64));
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

fn parse_f32(word: &[u8]) -> Option<f32> {
    std::str::from_utf8(word).ok()?.parse().ok()
}
