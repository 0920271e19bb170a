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

/// The smallest sine of the angle between a view's `up` and its view direction: below it the
/// camera's right axis (`direction × up`, normalised) would be lost to rounding in f32.
pub const MIN_UP_SINE: f32 = 1e-3;

/// Reads views JSON from memory; `file` names it in errors. Checks that there is at least one
/// view, every number is finite (JSON numbers beyond f32 become infinite and are refused),
/// the top-level `up` is a usable direction, and in every view: eye and target differ (by a
/// direction f32 can normalise), `up` is non-zero and not parallel to the view direction
/// (the angle between them at least asin([`MIN_UP_SINE`]) ≈ 0.06°; it need not be orthogonal:
/// the ray generator orthogonalises it), `fov_y_deg` is in (0, 180), and names are distinct.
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
    if parsed.up.try_normalize().is_none() {
        return Err(InputError::at(
            file,
            "up",
            format!("the up axis {:?} is zero, too small or not finite", parsed.up),
        ));
    }
    if parsed.views.is_empty() {
        return Err(InputError::at(file, "views", "the file has no views (the list is empty)"));
    }
    for (i, v) in parsed.views.iter().enumerate() {
        let place = format!("views[{i}] ('{}')", v.name);
        let direction = (v.target - v.eye).try_normalize();
        let up = v.up.try_normalize();
        let problem = if !v.eye.is_finite() || !v.target.is_finite() {
            Some(format!("eye {:?} or target {:?} is not finite", v.eye, v.target))
        } else if v.eye == v.target {
            Some("eye and target are the same point".to_string())
        } else if direction.is_none() {
            Some("eye and target are too close for a view direction in f32".to_string())
        } else if !v.up.is_finite() {
            Some(format!("up {:?} is not finite", v.up))
        } else if up.is_none() {
            Some(format!("up {:?} is zero or too small to normalise", v.up))
        } else if !(v.fov_y_deg > 0.0 && v.fov_y_deg < 180.0) {
            Some(format!("fov_y_deg {} is not in (0, 180)", v.fov_y_deg))
        } else if parsed.views[..i].iter().any(|w| w.name == v.name) {
            Some("a second view with this name".to_string())
        } else {
            let sine = direction.unwrap_or_default().cross(up.unwrap_or_default()).length();
            (sine < MIN_UP_SINE).then(|| {
                format!(
                    "up {:?} is parallel (or nearly: sine {sine:.1e} < {MIN_UP_SINE:e}) to the view direction {:?}",
                    v.up,
                    v.target - v.eye
                )
            })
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
