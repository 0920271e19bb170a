//! bvhq-scenes: getting triangles in and out.
//!
//! - [`load_scene`]: OBJ, PLY (ASCII / binary, both endiannesses) and glTF / GLB files, with
//!   viewpoints from a `NAME.views.json` beside the mesh when there is one,
//! - [`ply::write_binary`]: the PLY writer, so generated scenes can be saved,
//! - [`shape`]: shape statistics (area spread, axis-facing surface, slivers) to compare scenes,
//! - [`zoo`]: the built-in procedural scenes, deterministic from (kind, budget, seed).
//!
//! Every error names the file and the line or byte offset (see [`bvhq_core::InputError`]).
//! Scenes from files go through [`Scene::try_new`]: finite coordinates within
//! ±[`bvhq_core::scene::MAX_COORDINATE`], indices in range, at least one triangle.

#![forbid(unsafe_code)]

pub mod gltf;
pub mod obj;
pub mod ply;
pub mod shape;
pub mod views;
pub mod zoo;

use bvhq_core::{InputError, Scene};
use std::path::Path;

/// Raw mesh data as a loader returns it, before the checks of [`Scene::try_new`].
#[derive(Clone, Debug, Default)]
pub struct Mesh {
    pub positions: Vec<glam::Vec3>,
    pub indices: Vec<[u32; 3]>,
}

/// Loads a scene file by its extension (`.obj`, `.ply`, `.gltf`, `.glb`), checks it, and
/// attaches viewpoints from `NAME.views.json` beside it, or generated ones.
pub fn load_scene(path: &Path) -> Result<Scene, InputError> {
    let file = path.display().to_string();
    let ext = path.extension().and_then(|e| e.to_str()).map(|e| e.to_ascii_lowercase()).unwrap_or_default();
    let mesh = match ext.as_str() {
        "obj" => obj::load(path)?,
        "ply" => ply::load(path)?,
        "gltf" | "glb" => gltf::load(path)?,
        _ => {
            return Err(InputError::new(
                &file,
                format!("unknown scene format '.{ext}' (bvhq reads .obj, .ply, .gltf, .glb)"),
            ))
        }
    };
    let name = path.file_stem().and_then(|s| s.to_str()).unwrap_or("scene").to_string();
    let scene = Scene::try_new(name, file, mesh.positions, mesh.indices)?;
    let views_path = path.with_extension("views.json");
    if views_path.exists() {
        let v = views::load(&views_path)?;
        Ok(scene.with_viewpoints(v.up, v.views))
    } else {
        Ok(scene)
    }
}

/// A scene from a file path, or from the zoo when the argument is `zoo:KIND[:BUDGET[:SEED]]`
/// or a bare zoo kind name.
pub fn open_scene(spec: &str) -> Result<Scene, InputError> {
    if let Some(z) = zoo::parse_spec(spec)? {
        return zoo::generate(&z.kind, z.budget, z.seed);
    }
    load_scene(Path::new(spec))
}
