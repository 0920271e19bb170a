//! PLY (Greg Turk's Stanford polygon file format): a reader for ASCII and binary (both
//! endiannesses) files of any property layout, and the writer of the shared scenes' format.
//!
//! Read by hand, not with `ply-rs`: ply-rs builds a `HashMap` of boxed values for every vertex
//! and face (slow and memory-hungry for million-triangle meshes), allocates whatever count a
//! header claims, and its errors name neither a line nor a byte offset. This reader
//! checks every header count against the bytes left before reserving memory, reads fixed-size
//! vertex records at computed offsets, has a tight loop for the shared scenes' face layout
//! (`list uchar int vertex_indices` alone), fan-triangulates polygons (degenerate ones kept), and
//! reports every error as `FILE: line N` (header, ASCII body) or `FILE: byte N` (binary body).
//!
//! What it needs: an element `vertex` with scalar properties `x`, `y`, `z` (any type, any
//! position among other properties) and an element `face` with a list property
//! `vertex_indices` (or `vertex_index`) of any integer count and index types. Other elements
//! and properties, before or after, are skipped. Faces with fewer than 3 corners are skipped.
//! Coordinates must be finite and within ±[`bvhq_core::scene::MAX_COORDINATE`] (after the
//! conversion to f32); indices must be in range.

use crate::Mesh;
use bvhq_core::{InputError, Scene};
use glam::Vec3;
use std::path::Path;

/// Reads a PLY file.
pub fn load(path: &Path) -> Result<Mesh, InputError> {
    let file = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|e| InputError::new(&file, format!("cannot read: {e}")))?;
    parse(&bytes, &file)
}

/// Reads PLY data from memory; `file` names it in errors.
pub fn parse(bytes: &[u8], file: &str) -> Result<Mesh, InputError> {
    let header = parse_header(bytes, file)?;
    let body = &bytes[header.body_offset..];
    let mesh = match header.format {
        Format::Ascii => read_ascii(&header, body, file)?,
        Format::BinaryLittleEndian => read_binary::<false>(&header, body, file)?,
        Format::BinaryBigEndian => read_binary::<true>(&header, body, file)?,
    };
    if mesh.indices.is_empty() {
        return Err(InputError::new(file, "the mesh has no triangles (no face has 3 or more corners)"));
    }
    Ok(mesh)
}

/// The header line every bvhq-written PLY carries, after `comment `.
fn writer_comment(scene: &Scene) -> String {
    let clean = |s: &str| s.replace(['\n', '\r'], " ");
    format!("bvhq scene {} (from {})", clean(&scene.name), clean(&scene.source))
}

/// The scene as binary little-endian PLY, in the shared scenes' format: one `comment` line,
/// `element vertex` with `property float x, y, z`, `element face` with
/// `property list uchar int vertex_indices`, every face a triangle.
pub fn to_binary(scene: &Scene) -> Vec<u8> {
    let header = format!(
        "ply\nformat binary_little_endian 1.0\ncomment {}\nelement vertex {}\nproperty float x\n\
         property float y\nproperty float z\nelement face {}\nproperty list uchar int vertex_indices\nend_header\n",
        writer_comment(scene),
        scene.positions.len(),
        scene.indices.len()
    );
    let mut out = Vec::with_capacity(header.len() + scene.positions.len() * 12 + scene.indices.len() * 13);
    out.extend_from_slice(header.as_bytes());
    for p in &scene.positions {
        for c in p.to_array() {
            out.extend_from_slice(&c.to_le_bytes());
        }
    }
    for tri in &scene.indices {
        out.push(3);
        for &v in tri {
            // Scene::new guarantees v < vertex count <= u32::MAX / 2, so it fits an `int`.
            out.extend_from_slice(&(v as i32).to_le_bytes());
        }
    }
    out
}

/// Writes a scene as binary little-endian PLY (float x,y,z; list uchar int vertex_indices),
/// atomically (temporary file, then rename).
pub fn write_binary(path: &Path, scene: &Scene) -> std::io::Result<()> {
    bvhq_core::treefile::write_atomic(path, &to_binary(scene))
}

// ---------------------------------------------------------------------------------------------
// Header

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Format {
    Ascii,
    BinaryLittleEndian,
    BinaryBigEndian,
}

/// A PLY scalar type.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn from_name(name: &str) -> Option<Scalar> {
        Some(match name {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }

    fn is_integer(self) -> bool {
        !matches!(self, Scalar::F32 | Scalar::F64)
    }

    /// The range of an integer type.
    fn int_range(self) -> (i64, i64) {
        match self {
            Scalar::I8 => (i8::MIN as i64, i8::MAX as i64),
            Scalar::U8 => (0, u8::MAX as i64),
            Scalar::I16 => (i16::MIN as i64, i16::MAX as i64),
            Scalar::U16 => (0, u16::MAX as i64),
            Scalar::I32 => (i32::MIN as i64, i32::MAX as i64),
            Scalar::U32 => (0, u32::MAX as i64),
            Scalar::F32 | Scalar::F64 => (i64::MIN, i64::MAX),
        }
    }
}

#[derive(Clone, Copy, Debug)]
enum PropertyType {
    Scalar(Scalar),
    List { count: Scalar, item: Scalar },
}

impl PropertyType {
    /// The fewest bytes a binary value of this property takes.
    fn min_binary_size(self) -> usize {
        match self {
            PropertyType::Scalar(s) => s.size(),
            PropertyType::List { count, .. } => count.size(),
        }
    }
}

#[derive(Clone, Debug)]
struct Property {
    name: String,
    ty: PropertyType,
}

#[derive(Clone, Debug)]
struct Element {
    name: String,
    count: u64,
    properties: Vec<Property>,
    /// The header line that declared the element.
    line: usize,
}

impl Element {
    /// The fewest bytes one binary record takes (its size when it has no list).
    fn min_record_size(&self) -> usize {
        self.properties.iter().map(|p| p.ty.min_binary_size()).sum()
    }
    fn is_fixed_size(&self) -> bool {
        self.properties.iter().all(|p| matches!(p.ty, PropertyType::Scalar(_)))
    }
    fn property(&self, name: &str) -> Option<usize> {
        self.properties.iter().position(|p| p.name == name)
    }
}

struct Header {
    format: Format,
    elements: Vec<Element>,
    /// Where the body starts.
    body_offset: usize,
    /// The number of header lines (the body's first line is `lines + 1`).
    lines: usize,
    /// The vertex element: its index and the indices of x, y, z among its properties.
    vertex: (usize, [usize; 3]),
    /// The face element: its index and the index of its vertex-index list.
    face: (usize, usize),
}

fn parse_header(bytes: &[u8], file: &str) -> Result<Header, InputError> {
    let at_line = |line: usize, msg: String| InputError::at(file, format!("line {line}"), msg);
    if !bytes.starts_with(b"ply\n") && !bytes.starts_with(b"ply\r\n") {
        return Err(at_line(1, "not a PLY file (the first line is not 'ply')".into()));
    }
    let mut format = None;
    let mut elements: Vec<Element> = Vec::new();
    let mut pos = 0usize;
    let mut line_no = 0usize;
    loop {
        line_no += 1;
        let rest = &bytes[pos..];
        let Some(len) = rest.iter().position(|&b| b == b'\n') else {
            return Err(at_line(line_no, "the header ends without 'end_header'".into()));
        };
        pos += len + 1;
        let raw = &rest[..len];
        let raw = raw.strip_suffix(b"\r").unwrap_or(raw);
        let text =
            std::str::from_utf8(raw).map_err(|_| at_line(line_no, "the header line is not ASCII text".into()))?;
        let words: Vec<&str> = text.split_ascii_whitespace().collect();
        match words.as_slice() {
            ["ply"] if line_no == 1 => {}
            ["end_header"] => break,
            ["comment", ..] | ["obj_info", ..] | [] => {}
            ["format", kind, version] => {
                if format.is_some() {
                    return Err(at_line(line_no, "a second 'format' line".into()));
                }
                if *version != "1.0" {
                    return Err(at_line(line_no, format!("PLY version '{version}' (bvhq reads 1.0)")));
                }
                format = Some(match *kind {
                    "ascii" => Format::Ascii,
                    "binary_little_endian" => Format::BinaryLittleEndian,
                    "binary_big_endian" => Format::BinaryBigEndian,
                    _ => return Err(at_line(line_no, format!("unknown PLY format '{kind}'"))),
                });
            }
            ["element", name, count] => {
                let count: u64 =
                    count.parse().map_err(|_| at_line(line_no, format!("element count '{count}' is not a number")))?;
                if elements.iter().any(|e| e.name == *name) {
                    return Err(at_line(line_no, format!("a second element '{name}'")));
                }
                elements.push(Element { name: name.to_string(), count, properties: Vec::new(), line: line_no });
            }
            ["property", "list", count, item, name] => {
                let ty = |t: &str| {
                    Scalar::from_name(t).ok_or_else(|| at_line(line_no, format!("unknown property type '{t}'")))
                };
                let (count, item) = (ty(count)?, ty(item)?);
                if !count.is_integer() {
                    return Err(at_line(line_no, format!("list '{name}' has a non-integer count type")));
                }
                let Some(element) = elements.last_mut() else {
                    return Err(at_line(line_no, "a property before any element".into()));
                };
                element.properties.push(Property { name: name.to_string(), ty: PropertyType::List { count, item } });
            }
            ["property", ty, name] => {
                let ty =
                    Scalar::from_name(ty).ok_or_else(|| at_line(line_no, format!("unknown property type '{ty}'")))?;
                let Some(element) = elements.last_mut() else {
                    return Err(at_line(line_no, "a property before any element".into()));
                };
                element.properties.push(Property { name: name.to_string(), ty: PropertyType::Scalar(ty) });
            }
            _ => return Err(at_line(line_no, format!("cannot read the header line '{}'", shorten(text)))),
        }
    }
    let Some(format) = format else {
        return Err(InputError::at(file, "line 2", "the header has no 'format' line"));
    };

    let Some(vi) = elements.iter().position(|e| e.name == "vertex") else {
        return Err(InputError::at(file, format!("line {line_no}"), "the header declares no 'vertex' element"));
    };
    let v = &elements[vi];
    let mut xyz = [0usize; 3];
    for (k, axis) in ["x", "y", "z"].into_iter().enumerate() {
        let Some(p) = v.property(axis) else {
            return Err(at_line(v.line, format!("element vertex has no property '{axis}'")));
        };
        if !matches!(v.properties[p].ty, PropertyType::Scalar(_)) {
            return Err(at_line(v.line, format!("vertex property '{axis}' is a list")));
        }
        xyz[k] = p;
    }
    let Some(fi) = elements.iter().position(|e| e.name == "face") else {
        return Err(InputError::at(
            file,
            format!("line {line_no}"),
            "the header declares no 'face' element (bvhq needs triangles)",
        ));
    };
    let f = &elements[fi];
    let Some(li) = f.property("vertex_indices").or_else(|| f.property("vertex_index")) else {
        return Err(at_line(f.line, "element face has no list 'vertex_indices' (or 'vertex_index')".into()));
    };
    match f.properties[li].ty {
        PropertyType::List { item, .. } if item.is_integer() => {}
        _ => {
            return Err(at_line(f.line, format!("face property '{}' is not a list of integers", f.properties[li].name)))
        }
    }
    if v.count > u32::MAX as u64 {
        return Err(at_line(v.line, format!("{} vertices is more than bvhq supports", v.count)));
    }
    Ok(Header { format, elements, body_offset: pos, lines: line_no, vertex: (vi, xyz), face: (fi, li) })
}

fn shorten(s: &str) -> String {
    if s.chars().count() > 60 {
        format!("{}...", s.chars().take(60).collect::<String>())
    } else {
        s.to_string()
    }
}

/// What is wrong with a vertex position, if anything: a non-finite coordinate, or one beyond
/// ±[`MAX_COORDINATE`](bvhq_core::scene::MAX_COORDINATE).
fn coordinate_problem(p: Vec3) -> Option<String> {
    if !p.is_finite() {
        Some(format!("a coordinate is not finite: {p:?}"))
    } else if !bvhq_core::scene::coordinate_in_range(p) {
        Some(bvhq_core::scene::coordinate_too_large(p))
    } else {
        None
    }
}

/// Fan-triangulates one polygon (corners already checked) into `out`.
#[inline]
fn fan(corners: &[u32], out: &mut Vec<[u32; 3]>) {
    for k in 1..corners.len().saturating_sub(1) {
        out.push([corners[0], corners[k], corners[k + 1]]);
    }
}

// ---------------------------------------------------------------------------------------------
// Binary body

/// A bounds-checked reader over the binary body; `base` is the body's offset in the file so
/// that errors give file offsets.
struct BinaryReader<'a, const BIG_ENDIAN: bool> {
    data: &'a [u8],
    pos: usize,
    base: usize,
    file: &'a str,
}

impl<'a, const BE: bool> BinaryReader<'a, BE> {
    fn error(&self, at: usize, msg: impl Into<String>) -> InputError {
        InputError::at(self.file, format!("byte {}", self.base + at), msg)
    }

    fn remaining(&self) -> usize {
        self.data.len() - self.pos
    }

    fn take(&mut self, n: usize, what: &dyn Fn() -> String) -> Result<&'a [u8], InputError> {
        if n > self.remaining() {
            return Err(self.error(self.pos, format!("the file ends inside {}", what())));
        }
        let s = &self.data[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }
}

/// Decodes a scalar at the start of `b` (which holds at least `ty.size()` bytes) as f64.
#[inline(always)]
fn decode_f64<const BE: bool>(b: &[u8], ty: Scalar) -> f64 {
    macro_rules! num {
        ($t:ty, $n:expr) => {{
            let mut a = [0u8; $n];
            a.copy_from_slice(&b[..$n]);
            (if BE { <$t>::from_be_bytes(a) } else { <$t>::from_le_bytes(a) }) as f64
        }};
    }
    match ty {
        Scalar::I8 => b[0] as i8 as f64,
        Scalar::U8 => b[0] as f64,
        Scalar::I16 => num!(i16, 2),
        Scalar::U16 => num!(u16, 2),
        Scalar::I32 => num!(i32, 4),
        Scalar::U32 => num!(u32, 4),
        Scalar::F32 => num!(f32, 4),
        Scalar::F64 => num!(f64, 8),
    }
}

/// Decodes an integer scalar at the start of `b` as i64.
#[inline(always)]
fn decode_int<const BE: bool>(b: &[u8], ty: Scalar) -> i64 {
    macro_rules! num {
        ($t:ty, $n:expr) => {{
            let mut a = [0u8; $n];
            a.copy_from_slice(&b[..$n]);
            (if BE { <$t>::from_be_bytes(a) } else { <$t>::from_le_bytes(a) }) as i64
        }};
    }
    match ty {
        Scalar::I8 => b[0] as i8 as i64,
        Scalar::U8 => b[0] as i64,
        Scalar::I16 => num!(i16, 2),
        Scalar::U16 => num!(u16, 2),
        Scalar::I32 => num!(i32, 4),
        Scalar::U32 => num!(u32, 4),
        // Integer types only (checked in the header); never reached.
        Scalar::F32 | Scalar::F64 => 0,
    }
}

fn read_binary<const BE: bool>(header: &Header, body: &[u8], file: &str) -> Result<Mesh, InputError> {
    let mut r = BinaryReader::<BE> { data: body, pos: 0, base: header.body_offset, file };
    let mut mesh = Mesh::default();
    let vertex_count = header.elements[header.vertex.0].count;
    for (ei, element) in header.elements.iter().enumerate() {
        // Every record takes at least `min_record_size` bytes: a count the file cannot hold is
        // an error before anything is allocated.
        let min_size = element.min_record_size() as u64;
        if element.count.saturating_mul(min_size) > r.remaining() as u64 {
            return Err(r.error(
                r.pos,
                format!(
                    "element '{}' declares {} records of at least {} bytes, but only {} bytes are left",
                    element.name,
                    element.count,
                    min_size,
                    r.remaining()
                ),
            ));
        }
        let count = element.count as usize; // fits: count * min_size <= remaining, or min_size == 0
        if ei == header.vertex.0 {
            read_binary_vertices(&mut r, element, header.vertex.1, &mut mesh.positions)?;
        } else if ei == header.face.0 {
            mesh.indices.reserve(count.min(r.remaining() / min_size.max(1) as usize));
            read_binary_faces(&mut r, element, header.face.1, vertex_count, &mut mesh.indices)?;
        } else if element.is_fixed_size() {
            let n = count * min_size as usize;
            r.take(n, &|| format!("element '{}'", element.name))?;
        } else {
            for i in 0..count {
                skip_binary_record(&mut r, element, i)?;
            }
        }
    }
    if r.remaining() > 0 {
        return Err(r.error(
            r.pos,
            format!("{} bytes after the last element (do the element counts match the data?)", r.remaining()),
        ));
    }
    Ok(mesh)
}

fn read_binary_vertices<const BE: bool>(
    r: &mut BinaryReader<BE>,
    element: &Element,
    xyz: [usize; 3],
    positions: &mut Vec<Vec3>,
) -> Result<(), InputError> {
    let count = element.count as usize;
    if element.is_fixed_size() {
        // Fixed-size records: read x, y, z at their offsets.
        let stride = element.min_record_size();
        let mut offsets = [(0usize, Scalar::F32); 3];
        for (k, &p) in xyz.iter().enumerate() {
            let off: usize = element.properties[..p].iter().map(|q| q.ty.min_binary_size()).sum();
            let PropertyType::Scalar(ty) = element.properties[p].ty else { unreachable!("checked in the header") };
            offsets[k] = (off, ty);
        }
        let start = r.pos;
        let data = r.take(count * stride, &|| "the vertices".to_string())?;
        positions.reserve_exact(count);
        for (i, rec) in data.chunks_exact(stride.max(1)).take(count).enumerate() {
            let p = offsets.map(|(off, ty)| decode_f64::<BE>(&rec[off..], ty) as f32);
            let p = Vec3::from_array(p);
            if let Some(problem) = coordinate_problem(p) {
                return Err(r.error(start + i * stride, format!("vertex {i}: {problem}")));
            }
            positions.push(p);
        }
    } else {
        // Records with lists (unusual for vertices): walk property by property.
        positions.reserve(count.min(r.remaining() / element.min_record_size().max(1)));
        for i in 0..count {
            let start = r.pos;
            let mut p = [0f32; 3];
            for (pi, prop) in element.properties.iter().enumerate() {
                match prop.ty {
                    PropertyType::Scalar(ty) => {
                        let b = r.take(ty.size(), &|| format!("vertex {i}"))?;
                        if let Some(k) = xyz.iter().position(|&x| x == pi) {
                            p[k] = decode_f64::<BE>(b, ty) as f32;
                        }
                    }
                    PropertyType::List { count, item } => skip_binary_list(r, count, item, &|| format!("vertex {i}"))?,
                }
            }
            let p = Vec3::from_array(p);
            if let Some(problem) = coordinate_problem(p) {
                return Err(r.error(start, format!("vertex {i}: {problem}")));
            }
            positions.push(p);
        }
    }
    Ok(())
}

fn skip_binary_list<const BE: bool>(
    r: &mut BinaryReader<BE>,
    count_ty: Scalar,
    item: Scalar,
    what: &dyn Fn() -> String,
) -> Result<(), InputError> {
    let at = r.pos;
    let n = decode_int::<BE>(r.take(count_ty.size(), what)?, count_ty);
    if n < 0 {
        return Err(r.error(at, format!("{}: negative list length {n}", what())));
    }
    let bytes = (n as u64).saturating_mul(item.size() as u64);
    if bytes > r.remaining() as u64 {
        return Err(r.error(at, format!("{}: a list of {n} values runs past the end of the file", what())));
    }
    r.pos += bytes as usize;
    Ok(())
}

fn skip_binary_record<const BE: bool>(r: &mut BinaryReader<BE>, element: &Element, i: usize) -> Result<(), InputError> {
    let what = || format!("{} {i}", element.name);
    for prop in &element.properties {
        match prop.ty {
            PropertyType::Scalar(ty) => {
                r.take(ty.size(), &what)?;
            }
            PropertyType::List { count, item } => skip_binary_list(r, count, item, &what)?,
        }
    }
    Ok(())
}

fn read_binary_faces<const BE: bool>(
    r: &mut BinaryReader<BE>,
    element: &Element,
    list: usize,
    vertex_count: u64,
    indices: &mut Vec<[u32; 3]>,
) -> Result<(), InputError> {
    if let [Property { ty: PropertyType::List { count: Scalar::U8, item: item @ (Scalar::I32 | Scalar::U32) }, .. }] =
        element.properties[..]
    {
        return read_binary_faces_u8_i32(r, element.count as usize, item == Scalar::I32, vertex_count, indices);
    }
    let mut corners: Vec<u32> = Vec::with_capacity(16);
    for i in 0..element.count as usize {
        let what = || format!("face {i}");
        for (pi, prop) in element.properties.iter().enumerate() {
            match prop.ty {
                PropertyType::Scalar(ty) => {
                    r.take(ty.size(), &what)?;
                }
                PropertyType::List { count, item } if pi == list => {
                    let at = r.pos;
                    let n = decode_int::<BE>(r.take(count.size(), &what)?, count);
                    if n < 0 {
                        return Err(r.error(at, format!("face {i}: negative corner count {n}")));
                    }
                    let size = item.size();
                    if (n as u64).saturating_mul(size as u64) > r.remaining() as u64 {
                        return Err(r.error(at, format!("face {i}: {n} corners run past the end of the file")));
                    }
                    let data = r.take(n as usize * size, &what)?;
                    corners.clear();
                    for (k, b) in data.chunks_exact(size).enumerate() {
                        let v = decode_int::<BE>(b, item);
                        if v < 0 || v as u64 >= vertex_count {
                            return Err(r.error(
                                at + count.size() + k * size,
                                format!(
                                    "face {i}: vertex index {v} is out of range (the file has {vertex_count} vertices)"
                                ),
                            ));
                        }
                        corners.push(v as u32);
                    }
                    fan(&corners, indices);
                }
                PropertyType::List { count, item } => skip_binary_list(r, count, item, &what)?,
            }
        }
    }
    Ok(())
}

/// The faces of the shared scenes' layout, `list uchar int vertex_indices` alone, in a tight
/// loop (same checks and errors as [`read_binary_faces`]; a negative `int` read as `u32` is out
/// of range since `vertex_count <= u32::MAX`).
fn read_binary_faces_u8_i32<const BE: bool>(
    r: &mut BinaryReader<BE>,
    count: usize,
    signed: bool,
    vertex_count: u64,
    indices: &mut Vec<[u32; 3]>,
) -> Result<(), InputError> {
    let data = r.data;
    let mut pos = r.pos;
    let index_at = |at: usize| {
        let b = [data[at], data[at + 1], data[at + 2], data[at + 3]];
        if BE {
            u32::from_be_bytes(b)
        } else {
            u32::from_le_bytes(b)
        }
    };
    let mut corners: Vec<u32> = Vec::with_capacity(16);
    for i in 0..count {
        let Some(&n) = data.get(pos) else {
            return Err(r.error(pos, format!("the file ends inside face {i}")));
        };
        let first = pos + 1;
        let end = first + 4 * n as usize;
        if end > data.len() {
            return Err(r.error(pos, format!("face {i}: {n} corners run past the end of the file")));
        }
        if n == 3 {
            let tri = [index_at(first), index_at(first + 4), index_at(first + 8)];
            if tri.iter().all(|&v| (v as u64) < vertex_count) {
                indices.push(tri);
                pos = end;
                continue;
            }
        }
        corners.clear();
        corners.extend((0..n as usize).map(|k| index_at(first + 4 * k)));
        if let Some(k) = corners.iter().position(|&v| v as u64 >= vertex_count) {
            let v = if signed { corners[k] as i32 as i64 } else { corners[k] as i64 };
            return Err(r.error(
                first + 4 * k,
                format!("face {i}: vertex index {v} is out of range (the file has {vertex_count} vertices)"),
            ));
        }
        fan(&corners, indices);
        pos = end;
    }
    r.pos = pos;
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// ASCII body

/// Whitespace-separated tokens with their line numbers.
struct Tokens<'a> {
    data: &'a [u8],
    pos: usize,
    line: usize,
    file: &'a str,
}

impl<'a> Tokens<'a> {
    fn error(&self, line: usize, msg: impl Into<String>) -> InputError {
        InputError::at(self.file, format!("line {line}"), msg)
    }

    /// The next token and its line.
    fn next(&mut self, what: &dyn Fn() -> String) -> Result<(&'a str, usize), InputError> {
        while self.pos < self.data.len() && self.data[self.pos].is_ascii_whitespace() {
            if self.data[self.pos] == b'\n' {
                self.line += 1;
            }
            self.pos += 1;
        }
        if self.pos == self.data.len() {
            return Err(self.error(self.line, format!("the file ends inside {}", what())));
        }
        let start = self.pos;
        while self.pos < self.data.len() && !self.data[self.pos].is_ascii_whitespace() {
            self.pos += 1;
        }
        let token = std::str::from_utf8(&self.data[start..self.pos])
            .map_err(|_| self.error(self.line, format!("{}: a value is not ASCII text", what())))?;
        Ok((token, self.line))
    }

    fn next_int(&mut self, ty: Scalar, what: &dyn Fn() -> String) -> Result<(i64, usize), InputError> {
        let (token, line) = self.next(what)?;
        let v: i64 = token
            .parse()
            .map_err(|_| self.error(line, format!("{}: '{}' is not an integer", what(), shorten(token))))?;
        let (lo, hi) = ty.int_range();
        if v < lo || v > hi {
            return Err(self.error(line, format!("{}: {v} does not fit the property's type", what())));
        }
        Ok((v, line))
    }

    fn next_scalar(&mut self, ty: Scalar, what: &dyn Fn() -> String) -> Result<(f64, usize), InputError> {
        if ty.is_integer() {
            return self.next_int(ty, what).map(|(v, l)| (v as f64, l));
        }
        let (token, line) = self.next(what)?;
        let v: f64 =
            token.parse().map_err(|_| self.error(line, format!("{}: '{}' is not a number", what(), shorten(token))))?;
        Ok((v, line))
    }

    fn skip_list(&mut self, count: Scalar, item: Scalar, what: &dyn Fn() -> String) -> Result<(), InputError> {
        let (n, line) = self.next_int(count, what)?;
        if n < 0 {
            return Err(self.error(line, format!("{}: negative list length {n}", what())));
        }
        for _ in 0..n {
            self.next_scalar(item, what)?;
        }
        Ok(())
    }
}

fn read_ascii(header: &Header, body: &[u8], file: &str) -> Result<Mesh, InputError> {
    let mut t = Tokens { data: body, pos: 0, line: header.lines + 1, file };
    let mut mesh = Mesh::default();
    let vertex_count = header.elements[header.vertex.0].count;
    let (xyz, list) = (header.vertex.1, header.face.1);
    let mut corners: Vec<u32> = Vec::with_capacity(16);
    for (ei, element) in header.elements.iter().enumerate() {
        // A value takes at least 2 bytes (a digit and a separator): never reserve more.
        let cap = (element.count as usize).min(body.len() / (2 * element.properties.len().max(1)) + 1);
        let count = element.count;
        if ei == header.vertex.0 {
            mesh.positions.reserve(cap);
            for i in 0..count {
                let what = || format!("vertex {i}");
                let mut p = [0f32; 3];
                let mut first_line = None;
                for (pi, prop) in element.properties.iter().enumerate() {
                    match prop.ty {
                        PropertyType::Scalar(ty) => {
                            let (v, line) = t.next_scalar(ty, &what)?;
                            first_line.get_or_insert(line);
                            if let Some(k) = xyz.iter().position(|&x| x == pi) {
                                p[k] = v as f32;
                            }
                        }
                        PropertyType::List { count, item } => t.skip_list(count, item, &what)?,
                    }
                }
                let p = Vec3::from_array(p);
                if let Some(problem) = coordinate_problem(p) {
                    let line = first_line.unwrap_or(t.line);
                    return Err(t.error(line, format!("vertex {i}: {problem}")));
                }
                mesh.positions.push(p);
            }
        } else if ei == header.face.0 {
            mesh.indices.reserve(cap);
            for i in 0..count {
                let what = || format!("face {i}");
                for (pi, prop) in element.properties.iter().enumerate() {
                    match prop.ty {
                        PropertyType::Scalar(ty) => {
                            t.next_scalar(ty, &what)?;
                        }
                        PropertyType::List { count, item } if pi == list => {
                            let (n, line) = t.next_int(count, &what)?;
                            if n < 0 {
                                return Err(t.error(line, format!("face {i}: negative corner count {n}")));
                            }
                            corners.clear();
                            for _ in 0..n {
                                let (v, line) = t.next_int(item, &what)?;
                                if v < 0 || v as u64 >= vertex_count {
                                    return Err(t.error(
                                        line,
                                        format!(
                                            "face {i}: vertex index {v} is out of range (the file has {vertex_count} vertices)"
                                        ),
                                    ));
                                }
                                corners.push(v as u32);
                            }
                            fan(&corners, &mut mesh.indices);
                        }
                        PropertyType::List { count, item } => t.skip_list(count, item, &what)?,
                    }
                }
            }
        } else if !element.properties.is_empty() {
            // (An element without properties has no values to read, whatever its count.)
            for i in 0..count {
                let what = || format!("{} {i}", element.name);
                for prop in &element.properties {
                    match prop.ty {
                        PropertyType::Scalar(ty) => {
                            t.next_scalar(ty, &what)?;
                        }
                        PropertyType::List { count, item } => t.skip_list(count, item, &what)?,
                    }
                }
            }
        }
    }
    // Anything but whitespace after the last element means the counts are wrong.
    if let Some(k) = body[t.pos..].iter().position(|b| !b.is_ascii_whitespace()) {
        let line = t.line + body[t.pos..t.pos + k].iter().filter(|&&b| b == b'\n').count();
        return Err(t.error(line, "data after the last element (do the element counts match the data?)"));
    }
    Ok(mesh)
}
