//! (not written yet)
use crate::Mesh;
use bvhq_core::InputError;
use std::path::Path;

pub fn load(path: &Path) -> Result<Mesh, InputError> {
    Err(InputError::new(path.display().to_string(), "ply loading is not written yet"))
}

/// Writes a scene as binary little-endian PLY (float x,y,z; list uchar int vertex_indices).
pub fn write_binary(path: &Path, scene: &bvhq_core::Scene) -> std::io::Result<()> {
    let _ = (path, scene);
    Err(std::io::Error::other("not written yet"))
}
