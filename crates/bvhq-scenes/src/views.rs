//! `NAME.views.json` (format in ../shared/scenes/README.md and docs/formats.md):
//! `{"scene": name, "up": [x,y,z], "views": [{"name", "eye", "target", "up", "fov_y_deg"}, ...]}`
//! (not written yet)

use bvhq_core::{InputError, Viewpoint};
use glam::Vec3;
use std::path::Path;

pub struct Views {
    pub up: Vec3,
    pub views: Vec<Viewpoint>,
}

pub fn load(path: &Path) -> Result<Views, InputError> {
    Err(InputError::new(path.display().to_string(), "views.json reading is not written yet"))
}

/// Writes a scene's viewpoints as `NAME.views.json`.
pub fn write(path: &Path, scene: &bvhq_core::Scene) -> std::io::Result<()> {
    let _ = (path, scene);
    Err(std::io::Error::other("not written yet"))
}
