//! (not written yet)
use crate::Mesh;
use bvhq_core::InputError;
use std::path::Path;

pub fn load(path: &Path) -> Result<Mesh, InputError> {
    Err(InputError::new(path.display().to_string(), "gltf loading is not written yet"))
}
