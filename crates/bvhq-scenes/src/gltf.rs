//! glTF 2.0 (Khronos, `.gltf` JSON with embedded data URIs or external buffer files beside it,
//! and binary `.glb`): the triangles of every mesh primitive of every node of the default scene
//! (of all scenes when the file names no default; of all root nodes when it has no scenes), in
//! world space through the node hierarchy. Modes `TRIANGLES`, `TRIANGLE_STRIP` and
//! `TRIANGLE_FAN` (strips and fans converted as the glTF spec numbers them), indexed and not;
//! points and lines carry no triangles and are skipped. Sparse accessors are applied.
//! `asset.version` must be 2.x. POSITION data is FLOAT, or with `KHR_mesh_quantization` also
//! (normalised) BYTE / UNSIGNED_BYTE / SHORT / UNSIGNED_SHORT; world-space coordinates must be
//! finite and within ±[`bvhq_core::scene::MAX_COORDINATE`]. Other required extensions are
//! refused.
//!
//! The `gltf` crate parses and validates the JSON; the GLB container, buffers and accessors are
//! read here with every offset bounds-checked, so that a bad file is an error that names the
//! place (`byte N` of the GLB container, `line L column C` of the JSON, `buffer N`,
//! `accessor N`, `mesh M primitive P`), never a panic or an allocation of a claimed size.

use crate::Mesh;
use bvhq_core::scene::{coordinate_in_range, coordinate_too_large};
use bvhq_core::InputError;
use glam::{DMat4, DVec3};
use gltf::accessor::{DataType, Dimensions};
use gltf::mesh::Mode;
use std::path::Path;

/// Reads a `.gltf` or `.glb` file (external buffers are looked up beside it).
pub fn load(path: &Path) -> Result<Mesh, InputError> {
    let file = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|e| InputError::new(&file, format!("cannot read: {e}")))?;
    parse(&bytes, &file, path.parent())
}

/// Reads glTF or GLB data from memory; `file` names it in errors, external buffer URIs are
/// resolved against `base_dir` (an error when it is `None`).
pub fn parse(bytes: &[u8], file: &str, base_dir: Option<&Path>) -> Result<Mesh, InputError> {
    let (json, blob) = if bytes.starts_with(b"glTF") { split_glb(bytes, file)? } else { (bytes, None) };
    let mut root = gltf::json::Root::from_slice(json).map_err(|e| json_error(file, gltf::Error::Deserialize(e)))?;
    check_version(&root.asset, file)?;
    check_position_accessors(&root, file)?;
    // KHR_mesh_quantization (integer POSITION data) is decoded here, not by the gltf crate,
    // whose validation refuses it as a required extension; every other required extension
    // stays for that validation to refuse, since the geometry may depend on it.
    let quantization = root.extensions_used.iter().chain(&root.extensions_required).any(|e| e == QUANTIZATION);
    root.extensions_required.retain(|e| e != QUANTIZATION);
    let document = gltf::Document::from_json(root).map_err(|e| json_error(file, e))?;
    let buffers = load_buffers(&document, blob, file, base_dir)?;
    // Accessors without a buffer view hold zeros that no data backs: allow no more elements than
    // the input has bytes, so that a claimed count cannot make us allocate without limit.
    let max_unbacked = bytes.len() + buffers.iter().map(|b| b.len()).sum::<usize>();
    let data = Data { buffers, file, max_unbacked, quantization };
    let mut mesh = Mesh::default();
    for (node, world) in placed_nodes(&document, file)? {
        if let Some(m) = node.mesh() {
            for primitive in m.primitives() {
                add_primitive(&primitive, m.index(), world, &data, &mut mesh)?;
            }
        }
    }
    if mesh.indices.is_empty() {
        return Err(InputError::new(file, "the scene has no triangles"));
    }
    Ok(mesh)
}

const QUANTIZATION: &str = "KHR_mesh_quantization";

/// Only glTF 2.x is glTF 2.0 (the spec: a reader must refuse another major version, and a
/// `minVersion` above what it implements).
fn check_version(asset: &gltf::json::Asset, file: &str) -> Result<(), InputError> {
    let is_2x = |v: &str| {
        v.split_once('.').is_some_and(|(major, minor)| {
            major == "2" && !minor.is_empty() && minor.bytes().all(|b| b.is_ascii_digit())
        })
    };
    if !is_2x(&asset.version) {
        return Err(InputError::at(
            file,
            "asset.version",
            format!("version '{}' is not glTF 2.0 (bvhq reads glTF 2.x files)", shorten(&asset.version)),
        ));
    }
    if let Some(min) = &asset.min_version {
        if min != "2.0" {
            return Err(InputError::at(
                file,
                "asset.minVersion",
                format!("the file needs a glTF {} reader (bvhq implements glTF 2.0)", shorten(min)),
            ));
        }
    }
    Ok(())
}

fn shorten(s: &str) -> String {
    s.chars().take(40).collect()
}

/// Splits a GLB container into its JSON chunk and optional BIN chunk.
fn split_glb<'a>(bytes: &'a [u8], file: &str) -> Result<(&'a [u8], Option<&'a [u8]>), InputError> {
    let at = |offset: usize, msg: String| InputError::at(file, format!("byte {offset}"), msg);
    let u32_at = |offset: usize| -> Option<u32> {
        bytes.get(offset..offset + 4).map(|b| u32::from_le_bytes(b.try_into().expect("4 bytes")))
    };
    let (Some(version), Some(length)) = (u32_at(4), u32_at(8)) else {
        return Err(at(0, "the GLB header is cut short (it needs 12 bytes)".into()));
    };
    if version != 2 {
        return Err(at(4, format!("GLB version {version} (bvhq reads glTF 2.0)")));
    }
    if length as usize != bytes.len() {
        return Err(at(8, format!("the GLB header says {length} bytes, the file has {}", bytes.len())));
    }
    let mut chunks = Vec::new();
    let mut offset = 12usize;
    while offset < bytes.len() {
        let (Some(chunk_length), Some(chunk_type)) = (u32_at(offset), u32_at(offset + 4)) else {
            return Err(at(offset, "a chunk header is cut short".into()));
        };
        let start = offset + 8;
        let end = start as u64 + chunk_length as u64;
        if end > bytes.len() as u64 {
            return Err(at(offset, format!("a chunk of {chunk_length} bytes runs past the end of the file")));
        }
        chunks.push((offset, chunk_type, &bytes[start..end as usize]));
        offset = end as usize;
    }
    const JSON: u32 = 0x4E4F_534A;
    const BIN: u32 = 0x004E_4942;
    let Some(&(_, JSON, json)) = chunks.first() else {
        return Err(at(12, "the first GLB chunk is not JSON".into()));
    };
    let bin = match chunks.get(1) {
        Some(&(_, BIN, bin)) => Some(bin),
        Some(&(offset, _, _)) => return Err(at(offset, "the second GLB chunk is not BIN".into())),
        None => None,
    };
    Ok((json, bin))
}

/// gltf-json 1.4's validation indexes the accessor of every POSITION attribute before checking
/// that it exists (a panic on a bad index): check those indices first.
fn check_position_accessors(root: &gltf::json::Root, file: &str) -> Result<(), InputError> {
    use gltf::json::validation::Checked;
    for (m, mesh) in root.meshes.iter().enumerate() {
        for (p, primitive) in mesh.primitives.iter().enumerate() {
            if let Some(index) = primitive.attributes.get(&Checked::Valid(gltf::json::mesh::Semantic::Positions)) {
                if index.value() >= root.accessors.len() {
                    return Err(InputError::at(
                        file,
                        format!("mesh {m} primitive {p}"),
                        format!(
                            "POSITION accessor {} does not exist ({} accessors)",
                            index.value(),
                            root.accessors.len()
                        ),
                    ));
                }
            }
        }
    }
    Ok(())
}

fn json_error(file: &str, e: gltf::Error) -> InputError {
    match e {
        gltf::Error::Deserialize(e) => {
            let message = e.to_string();
            let message = match message.rfind(" at line ") {
                Some(k) => message[..k].to_string(),
                None => message,
            };
            InputError::at(file, format!("line {} column {}", e.line(), e.column()), message)
        }
        gltf::Error::Validation(errors) => {
            let (path, first) = &errors[0];
            let more =
                if errors.len() > 1 { format!(" (and {} more problems)", errors.len() - 1) } else { String::new() };
            InputError::at(file, path.to_string(), format!("invalid glTF: {first}{more}"))
        }
        e => InputError::new(file, format!("cannot read the glTF: {e}")),
    }
}

/// The data of every buffer, cut to its declared `byteLength`.
fn load_buffers<'a>(
    document: &gltf::Document,
    blob: Option<&'a [u8]>,
    file: &str,
    base_dir: Option<&Path>,
) -> Result<Vec<std::borrow::Cow<'a, [u8]>>, InputError> {
    use std::borrow::Cow;
    let mut out = Vec::new();
    for buffer in document.buffers() {
        let place = format!("buffer {}", buffer.index());
        let err = |msg: String| InputError::at(file, &place, msg);
        let data: Cow<'a, [u8]> = match buffer.source() {
            gltf::buffer::Source::Bin => Cow::Borrowed(blob.ok_or_else(|| err("no GLB BIN chunk for it".into()))?),
            gltf::buffer::Source::Uri(uri) if uri.starts_with("data:") => {
                let Some((_, payload)) = uri.split_once(";base64,") else {
                    return Err(err("a data URI that is not base64".into()));
                };
                Cow::Owned(base64::decode(payload).map_err(|e| err(format!("bad base64 data: {e}")))?)
            }
            gltf::buffer::Source::Uri(uri) => {
                let Some(base) = base_dir else {
                    return Err(err(format!("external file '{uri}' but no folder to look in")));
                };
                let name = urlencoding::decode(uri).map_err(|_| err(format!("bad URI '{uri}'")))?;
                if name.contains(':') || Path::new(name.as_ref()).is_absolute() {
                    return Err(err(format!("URI '{uri}' is not a relative file name or a data URI")));
                }
                let path = base.join(name.as_ref());
                Cow::Owned(read_prefix(&path, buffer.length()).map_err(&err)?)
            }
        };
        if data.len() < buffer.length() {
            return Err(err(format!("byteLength is {} but the data has {} bytes", buffer.length(), data.len())));
        }
        out.push(match data {
            Cow::Borrowed(b) => Cow::Borrowed(&b[..buffer.length()]),
            Cow::Owned(mut v) => {
                v.truncate(buffer.length());
                Cow::Owned(v)
            }
        });
    }
    Ok(out)
}

/// The first `length` bytes of a regular file (never more: a claimed byteLength cannot make
/// us read or allocate more than the file holds).
fn read_prefix(path: &Path, length: usize) -> Result<Vec<u8>, String> {
    use std::io::Read;
    let shown = path.display();
    let f = std::fs::File::open(path).map_err(|e| format!("cannot read '{shown}': {e}"))?;
    let size = f.metadata().map_err(|e| format!("cannot read '{shown}': {e}"))?.len();
    if !f.metadata().map(|m| m.is_file()).unwrap_or(false) {
        return Err(format!("'{shown}' is not a regular file"));
    }
    if size < length as u64 {
        return Err(format!("byteLength is {length} but '{shown}' has {size} bytes"));
    }
    let mut data = Vec::with_capacity(length);
    f.take(length as u64).read_to_end(&mut data).map_err(|e| format!("cannot read '{shown}': {e}"))?;
    Ok(data)
}

/// Every node to draw with its world matrix.
fn placed_nodes<'d>(document: &'d gltf::Document, file: &str) -> Result<Vec<(gltf::Node<'d>, DMat4)>, InputError> {
    let roots: Vec<Vec<gltf::Node>> = if let Some(scene) = document.default_scene() {
        vec![scene.nodes().collect()]
    } else if document.scenes().len() > 0 {
        document.scenes().map(|s| s.nodes().collect()).collect()
    } else {
        let mut is_child = vec![false; document.nodes().len()];
        for node in document.nodes() {
            for child in node.children() {
                is_child[child.index()] = true;
            }
        }
        vec![document.nodes().filter(|n| !is_child[n.index()]).collect()]
    };
    let mut out = Vec::new();
    for scene_roots in roots {
        // A node may appear once per scene: the hierarchy is a set of disjoint trees.
        let mut seen = vec![false; document.nodes().len()];
        let mut stack: Vec<(gltf::Node, DMat4)> = scene_roots.into_iter().rev().map(|n| (n, DMat4::IDENTITY)).collect();
        while let Some((node, parent)) = stack.pop() {
            if std::mem::replace(&mut seen[node.index()], true) {
                return Err(InputError::at(
                    file,
                    format!("node {}", node.index()),
                    "the node is reached twice (the node hierarchy must be disjoint trees, without cycles)",
                ));
            }
            let local = glam::Mat4::from_cols_array_2d(&node.transform().matrix()).as_dmat4();
            let world = parent * local;
            for child in node.children().collect::<Vec<_>>().into_iter().rev() {
                stack.push((child, world));
            }
            out.push((node, world));
        }
    }
    Ok(out)
}

/// The buffers' data and what errors need.
struct Data<'a> {
    buffers: Vec<std::borrow::Cow<'a, [u8]>>,
    file: &'a str,
    max_unbacked: usize,
    /// The file uses KHR_mesh_quantization: POSITION may hold (normalised) integers.
    quantization: bool,
}

/// Where an accessor's elements lie: `count` elements of `components` values of `data_type`,
/// element `i` at `bytes[i * stride..]`.
struct ElementLayout<'b> {
    bytes: &'b [u8],
    stride: usize,
    count: usize,
    data_type: DataType,
    components: usize,
    normalized: bool,
}

impl ElementLayout<'_> {
    /// Value `c` of element `i` as f64 (normalised integers mapped to [0, 1] or [-1, 1]).
    fn value(&self, i: usize, c: usize) -> f64 {
        let size = data_type_size(self.data_type);
        let at = i * self.stride + c * size;
        let b = &self.bytes[at..at + size];
        let raw = match self.data_type {
            DataType::I8 => b[0] as i8 as f64,
            DataType::U8 => b[0] as f64,
            DataType::I16 => i16::from_le_bytes([b[0], b[1]]) as f64,
            DataType::U16 => u16::from_le_bytes([b[0], b[1]]) as f64,
            DataType::U32 => u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            DataType::F32 => f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
        };
        if !self.normalized {
            return raw;
        }
        match self.data_type {
            DataType::I8 => (raw / 127.0).max(-1.0),
            DataType::U8 => raw / 255.0,
            DataType::I16 => (raw / 32767.0).max(-1.0),
            DataType::U16 => raw / 65535.0,
            DataType::U32 => raw / u32::MAX as f64,
            DataType::F32 => raw,
        }
    }

    /// Element `i` as an unsigned integer (for index data).
    fn index(&self, i: usize) -> u32 {
        self.value(i, 0) as u32
    }
}

fn data_type_size(t: DataType) -> usize {
    match t {
        DataType::I8 | DataType::U8 => 1,
        DataType::I16 | DataType::U16 => 2,
        DataType::U32 | DataType::F32 => 4,
    }
}

/// Checks that `count` elements of `element_size` bytes at `stride` starting at `offset`
/// within buffer view `view` fit the view and the view fits its buffer; returns the bytes from
/// the first element on. All sizes come from the file: every sum and product is checked.
fn view_bytes<'b>(
    view: &gltf::buffer::View,
    offset: usize,
    count: usize,
    element_size: usize,
    stride: usize,
    buffers: &'b [std::borrow::Cow<[u8]>],
    err: &dyn Fn(String) -> InputError,
) -> Result<&'b [u8], InputError> {
    let buffer = &buffers[view.buffer().index()];
    let Some(view_end) = view.offset().checked_add(view.length()).filter(|&end| end <= buffer.len()) else {
        return Err(err(format!(
            "buffer view {} (byteOffset {}, byteLength {}) runs past the end of buffer {} ({} bytes)",
            view.index(),
            view.offset(),
            view.length(),
            view.buffer().index(),
            buffer.len()
        )));
    };
    let needed = match count {
        0 => Some(0),
        n => (n - 1).checked_mul(stride).and_then(|b| b.checked_add(element_size)),
    };
    let Some(end) = needed.and_then(|n| offset.checked_add(n)).filter(|&end| end <= view.length()) else {
        return Err(err(format!(
            "{count} elements of {element_size} bytes (stride {stride}) from byte {offset} do not fit buffer view {} \
             ({} bytes)",
            view.index(),
            view.length()
        )));
    };
    // No overflow: offset <= end <= view.length(), and view.offset() + view.length() = view_end.
    debug_assert!(view.offset() + end <= view_end);
    Ok(&buffer[view.offset() + offset..view.offset() + end])
}

/// The values of an accessor, sparse substitutions applied: `count * components` f64s.
fn read_accessor(accessor: &gltf::Accessor, data: &Data) -> Result<Vec<f64>, InputError> {
    let (buffers, file) = (&data.buffers[..], data.file);
    let place = format!("accessor {}", accessor.index());
    let err = |msg: String| InputError::at(file, &place, msg);
    let components = accessor.dimensions().multiplicity();
    let element_size = data_type_size(accessor.data_type()) * components;
    let count = accessor.count();
    let mut values = match accessor.view() {
        Some(view) => {
            let stride = view.stride().unwrap_or(element_size);
            if stride < element_size {
                return Err(err(format!("byteStride {stride} is smaller than an element ({element_size} bytes)")));
            }
            let bytes = view_bytes(&view, accessor.offset(), count, element_size, stride, buffers, &err)?;
            let layout = ElementLayout {
                bytes,
                stride,
                count,
                data_type: accessor.data_type(),
                components,
                normalized: accessor.normalized(),
            };
            // count * components <= the bytes checked above: no claimed size is allocated.
            let mut values = Vec::with_capacity(layout.count * layout.components);
            for i in 0..layout.count {
                for c in 0..layout.components {
                    values.push(layout.value(i, c));
                }
            }
            values
        }
        None => {
            // Without a buffer view the values are zeros (sparse accessors replace some).
            if count > data.max_unbacked {
                return Err(err(format!("count {count} without a buffer view is more than the input's size allows")));
            }
            vec![0.0; count * components] // count <= max_unbacked: no overflow
        }
    };
    if let Some(sparse) = accessor.sparse() {
        let n = sparse.count();
        let indices = sparse.indices();
        let index_type = match indices.index_type() {
            gltf::accessor::sparse::IndexType::U8 => DataType::U8,
            gltf::accessor::sparse::IndexType::U16 => DataType::U16,
            gltf::accessor::sparse::IndexType::U32 => DataType::U32,
        };
        let index_size = data_type_size(index_type);
        let index_bytes = view_bytes(&indices.view(), indices.offset(), n, index_size, index_size, buffers, &err)?;
        let value_bytes = view_bytes(
            &sparse.values().view(),
            sparse.values().offset(),
            n,
            element_size,
            element_size,
            buffers,
            &err,
        )?;
        let index_layout = ElementLayout {
            bytes: index_bytes,
            stride: index_size,
            count: n,
            data_type: index_type,
            components: 1,
            normalized: false,
        };
        let value_layout = ElementLayout {
            bytes: value_bytes,
            stride: element_size,
            count: n,
            data_type: accessor.data_type(),
            components,
            normalized: accessor.normalized(),
        };
        for k in 0..n {
            let target = index_layout.index(k) as usize;
            if target >= count {
                return Err(err(format!("sparse index {target} is out of range (count {count})")));
            }
            for c in 0..components {
                values[target * components + c] = value_layout.value(k, c);
            }
        }
    }
    Ok(values)
}

/// POSITION is FLOAT; with KHR_mesh_quantization also BYTE, UNSIGNED_BYTE, SHORT or
/// UNSIGNED_SHORT (normalised or not, decoded as the glTF spec says), each element aligned to
/// 4 bytes as the spec requires of vertex attributes.
fn check_position_type(positions: &gltf::Accessor, data: &Data, primitive: &str) -> Result<(), InputError> {
    let err = |msg: String| InputError::at(data.file, format!("accessor {}", positions.index()), msg);
    let name = match positions.data_type() {
        DataType::F32 => return Ok(()),
        DataType::I8 => "BYTE",
        DataType::U8 => "UNSIGNED_BYTE",
        DataType::I16 => "SHORT",
        DataType::U16 => "UNSIGNED_SHORT",
        DataType::U32 => {
            return Err(err(format!("POSITION of {primitive} is UNSIGNED_INT, which no glTF 2.0 file may use")));
        }
    };
    if !data.quantization {
        return Err(err(format!(
            "POSITION of {primitive} is {name}: integer positions need KHR_mesh_quantization in extensionsUsed"
        )));
    }
    let element_size = data_type_size(positions.data_type()) * 3;
    if let Some(view) = positions.view() {
        let stride = view.stride().unwrap_or(element_size);
        if !stride.is_multiple_of(4) || !positions.offset().is_multiple_of(4) {
            return Err(err(format!(
                "{name} POSITION with byteStride {stride} and byteOffset {}: vertex attribute elements must be \
                 aligned to 4 bytes",
                positions.offset()
            )));
        }
    }
    Ok(())
}

/// Appends one primitive's triangles, placed by `world`.
fn add_primitive(
    primitive: &gltf::Primitive,
    mesh_index: usize,
    world: DMat4,
    data: &Data,
    mesh: &mut Mesh,
) -> Result<(), InputError> {
    let file = data.file;
    let place = format!("mesh {mesh_index} primitive {}", primitive.index());
    let err = |msg: String| InputError::at(file, &place, msg);
    let mode = primitive.mode();
    if !matches!(mode, Mode::Triangles | Mode::TriangleStrip | Mode::TriangleFan) {
        return Ok(()); // points and lines
    }
    let Some(positions) = primitive.get(&gltf::Semantic::Positions) else {
        return Err(err("no POSITION attribute".into()));
    };
    if positions.dimensions() != Dimensions::Vec3 {
        return Err(err(format!("POSITION (accessor {}) is not VEC3", positions.index())));
    }
    check_position_type(&positions, data, &place)?;
    let xyz = read_accessor(&positions, data)?;
    let vertex_count = positions.count();
    let corners: Vec<u32> = match primitive.indices() {
        Some(indices) => {
            if indices.dimensions() != Dimensions::Scalar
                || !matches!(indices.data_type(), DataType::U8 | DataType::U16 | DataType::U32)
            {
                return Err(err(format!("indices (accessor {}) are not unsigned integer scalars", indices.index())));
            }
            let values = read_accessor(&indices, data)?;
            let mut corners = Vec::with_capacity(values.len());
            for (k, v) in values.into_iter().enumerate() {
                if v >= vertex_count as f64 {
                    return Err(err(format!(
                        "index {k} (value {v}) is out of range (POSITION has {vertex_count} vertices)"
                    )));
                }
                corners.push(v as u32);
            }
            corners
        }
        None => (0..vertex_count as u32).collect(),
    };
    let base = mesh.positions.len();
    if base + vertex_count > u32::MAX as usize / 2 {
        return Err(err("the scene has more vertices than bvhq supports".into()));
    }
    mesh.positions.reserve(vertex_count);
    for (i, p) in xyz.chunks_exact(3).enumerate() {
        let p = world.transform_point3(DVec3::new(p[0], p[1], p[2])).as_vec3();
        if !p.is_finite() {
            return Err(err(format!("vertex {i} is not finite in world space: {p:?}")));
        }
        if !coordinate_in_range(p) {
            return Err(err(format!("vertex {i} in world space: {}", coordinate_too_large(p))));
        }
        mesh.positions.push(p);
    }
    let b = base as u32;
    let n = corners.len();
    match mode {
        Mode::Triangles => {
            for t in corners.chunks_exact(3) {
                mesh.indices.push([b + t[0], b + t[1], b + t[2]]);
            }
        }
        // Triangle i of a strip is (v[i], v[i + 1 + i % 2], v[i + 2 - i % 2]), keeping the winding.
        Mode::TriangleStrip => {
            for i in 0..n.saturating_sub(2) {
                let (j, k) = if i % 2 == 0 { (i + 1, i + 2) } else { (i + 2, i + 1) };
                mesh.indices.push([b + corners[i], b + corners[j], b + corners[k]]);
            }
        }
        // Triangle i of a fan is (v[i + 1], v[i + 2], v[0]).
        Mode::TriangleFan => {
            for i in 0..n.saturating_sub(2) {
                mesh.indices.push([b + corners[i + 1], b + corners[i + 2], b + corners[0]]);
            }
        }
        _ => unreachable!("only triangle modes get here"),
    }
    Ok(())
}
