//! `NAME.views.json`, the viewpoints of a scene (format of the shared scenes, see
//! `../shared/scenes/README.md` and `docs/formats.md`):
//! `{"scene": name, "up": [x,y,z], "views": [{"name", "eye", "target", "up", "fov_y_deg"}, ...]}`.
//! Values are in the mesh's frame and units; `fov_y_deg` is the full vertical field of view.

use bvhq_core::{InputError, Viewpoint};
use glam::Vec3;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The contents of a views file.
#[derive(Clone, Debug, PartialEq)]
pub struct Views {
    /// The scene name the file was written for (empty when the file has none).
    pub scene: String,
    /// The scene's world up axis.
    pub up: Vec3,
    pub views: Vec<Viewpoint>,
}

#[derive(Serialize, Deserialize)]
struct ViewsFile {
    #[serde(default)]
    scene: String,
    up: Vec3,
    views: Vec<Viewpoint>,
}

/// Reads a views file.
pub fn load(path: &Path) -> Result<Views, InputError> {
    let file = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|e| InputError::new(&file, format!("cannot read: {e}")))?;
    parse(&bytes, &file)
}

/// Reads views JSON from memory; `file` names it in errors. Checks that every vector is finite,
/// `up` vectors are not zero, eye and target differ, `fov_y_deg` is in (0, 180) and names are
/// distinct.
pub fn parse(bytes: &[u8], file: &str) -> Result<Views, InputError> {
    let parsed: ViewsFile = serde_json::from_slice(bytes).map_err(|e| {
        let message = e.to_string();
        // serde_json appends " at line L column C"; the place says it already.
        let message = match message.rfind(" at line ") {
            Some(k) => message[..k].to_string(),
            None => message,
        };
        InputError::at(file, format!("line {} column {}", e.line(), e.column()), message)
    })?;
    let usable = |v: Vec3| v.is_finite() && v != Vec3::ZERO;
    if !usable(parsed.up) {
        return Err(InputError::at(file, "up", format!("the up axis {:?} is zero or not finite", parsed.up)));
    }
    for (i, v) in parsed.views.iter().enumerate() {
        let place = format!("views[{i}] ('{}')", v.name);
        let problem = if !v.eye.is_finite() || !v.target.is_finite() {
            Some("eye or target is not finite".to_string())
        } else if v.eye == v.target {
            Some("eye and target are the same point".to_string())
        } else if !usable(v.up) {
            Some("up is zero or not finite".to_string())
        } else if !(v.fov_y_deg > 0.0 && v.fov_y_deg < 180.0) {
            Some(format!("fov_y_deg {} is not in (0, 180)", v.fov_y_deg))
        } else if parsed.views[..i].iter().any(|w| w.name == v.name) {
            Some("a second view with this name".to_string())
        } else {
            None
        };
        if let Some(message) = problem {
            return Err(InputError::at(file, place, message));
        }
    }
    Ok(Views { scene: parsed.scene, up: parsed.up, views: parsed.views })
}

/// The views file of a scene: its name, up axis and viewpoints, one view per line.
pub fn to_json(scene: &bvhq_core::Scene) -> String {
    let mut out = String::from("{\n");
    out += &format!("  \"scene\": {},\n", serde_json::Value::from(scene.name.as_str()));
    out += &format!("  \"up\": {},\n", serde_json::to_string(&scene.up).expect("a Vec3 serialises"));
    out += "  \"views\": [\n";
    for (i, v) in scene.viewpoints.iter().enumerate() {
        let sep = if i + 1 < scene.viewpoints.len() { "," } else { "" };
        out += &format!("    {}{sep}\n", serde_json::to_string(v).expect("a Viewpoint serialises"));
    }
    out += "  ]\n}\n";
    out
}

/// Writes a scene's viewpoints as `NAME.views.json` (atomically: temporary file, then rename).
pub fn write(path: &Path, scene: &bvhq_core::Scene) -> std::io::Result<()> {
    bvhq_core::treefile::write_atomic(path, to_json(scene).as_bytes())
}
