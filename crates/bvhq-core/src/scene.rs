//! The scene: an indexed triangle mesh (f32 positions, u32 indices), named viewpoints and
//! metadata. Constructing a [`Scene`] checks the input once (non-empty, finite coordinates,
//! indices in range), so every later stage may assume a well-formed mesh. Degenerate
//! (zero-area) triangles are counted and kept.
//!
//! Data from outside (scene files, importers, bindings) goes through [`Scene::try_new`], which
//! also bounds every coordinate by [`MAX_COORDINATE`], so that the whole scene's box areas,
//! SAH sums and ray–triangle products stay finite in f32.

use crate::{Aabb, InputError};
use glam::{DVec3, Quat, Vec3};
use serde::{Deserialize, Serialize};

/// The largest coordinate magnitude [`Scene::try_new`] (and so every scene loader) accepts.
///
/// Why 1e12: with every coordinate in [-M, M] a box edge is at most 2M, and after the paper's
/// rotation test (any rotation about the centre of the bounds) at most 2√3·M ≈ 3.5M, so a box
/// surface area is at most 6·(3.5M)² ≈ 72M² = 7.2e25. The SAH sums the builders and metrics
/// form in f32 are at most (C_inn + C_tri)·area·references ≤ 2.2 · 7.2e25 · 2³² ≈ 7e35, and a
/// ray–triangle test's triple product of edge and origin vectors (the eye of a generated view
/// is within about 6M of the scene) is at most about (7M)·(3.5M)² ≈ 9e37: all below f32::MAX
/// (3.4e38). A bound of 1e13 would already overflow the triple product, and 1e18 the SAH sum
/// of any scene with more than a handful of triangles. 1e12 is far beyond real scenes (the
/// Earth is 1.3e10 mm across).
pub const MAX_COORDINATE: f32 = 1e12;

/// A pinhole camera: at `eye`, looking at `target`, `up` roughly orthogonal to the view
/// direction, `fov_y_deg` the full vertical field of view.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Viewpoint {
    /// The view's name (`front`, `oblique_45_above`, `top_down`, or a `.views.json` name).
    pub name: String,
    /// Camera position, in scene units.
    pub eye: Vec3,
    /// The point the camera looks at (the view direction is `target - eye`).
    pub target: Vec3,
    /// Up direction of the image; need not be exactly orthogonal to the view direction.
    pub up: Vec3,
    /// Full vertical field of view, in degrees.
    pub fov_y_deg: f32,
}

impl Viewpoint {
    /// Three views around a box, as in the shared scenes' `.views.json`: `front` (15° above the
    /// horizon), `oblique_45_above` (45° up, 60° around), `top_down` (80° up), each at a distance
    /// that keeps the whole box in a 45° frame. `up` is the scene's world up axis.
    pub fn around_bounds(bounds: &Aabb, up: Vec3) -> Vec<Viewpoint> {
        let up = up.normalize();
        let center = bounds.center();
        let radius = 0.5 * bounds.extent().length().max(1e-6);
        let fov = 45.0f32;
        let dist = radius / (0.5 * fov.to_radians()).sin() * 1.05;
        // "front": from +Z if +Y is up, from -Y if +Z is up; any other up gets an orthogonal axis.
        let front = if up.y.abs() > 0.5 {
            Vec3::Z
        } else if up.z.abs() > 0.5 {
            -Vec3::Y
        } else {
            Vec3::Y
        };
        let side = up.cross(front).normalize();
        let make = |name: &str, elev_deg: f32, azim_deg: f32| {
            let (se, ce) = elev_deg.to_radians().sin_cos();
            let (sa, ca) = azim_deg.to_radians().sin_cos();
            let horiz = front * ca + side * sa;
            let dir = (horiz * ce + up * se).normalize();
            let eye = center + dir * dist;
            let view = (center - eye).normalize();
            let right = view.cross(up).normalize();
            let cam_up = right.cross(view).normalize();
            Viewpoint { name: name.to_string(), eye, target: center, up: cam_up, fov_y_deg: fov }
        };
        vec![make("front", 15.0, 0.0), make("oblique_45_above", 45.0, 60.0), make("top_down", 80.0, 0.0)]
    }

    /// The same camera under a rotation about `pivot`.
    pub fn rotated(&self, rot: Quat, pivot: Vec3) -> Viewpoint {
        Viewpoint {
            name: self.name.clone(),
            eye: pivot + rot * (self.eye - pivot),
            target: pivot + rot * (self.target - pivot),
            up: rot * self.up,
            fov_y_deg: self.fov_y_deg,
        }
    }
}

/// The message for a finite point with a coordinate beyond ±[`MAX_COORDINATE`], shared by the
/// loaders so that every reader says the same.
pub fn coordinate_too_large(p: Vec3) -> String {
    format!(
        "coordinate {:?} is beyond ±{MAX_COORDINATE:e} (bvhq's bound that keeps box areas and SAH sums finite in \
         f32)",
        p.to_array()
    )
}

/// True when `p` is finite and within ±[`MAX_COORDINATE`].
#[inline]
pub fn coordinate_in_range(p: Vec3) -> bool {
    p.is_finite() && p.abs().max_element() <= MAX_COORDINATE
}

/// Metadata of a scene, as printed by `bvhq scenes info` and written into results.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneInfo {
    /// The scene's short name ([`Scene::name`]).
    pub name: String,
    /// Where it came from ([`Scene::source`]).
    pub source: String,
    /// Content hash of positions and indices ([`Scene::hash`]).
    pub hash: String,
    /// Number of triangles.
    pub triangles: usize,
    /// Number of vertex positions.
    pub vertices: usize,
    /// Triangles of zero area ([`Scene::is_degenerate`]).
    pub degenerate_triangles: usize,
    /// Bounds of all referenced vertices.
    pub bounds: Aabb,
    /// Total triangle area A(S) in f64, the area the paper's EPO normalises by.
    pub total_area: f64,
    /// Names of the scene's viewpoints.
    pub viewpoints: Vec<String>,
}

/// The content hash of a mesh: the same bytes as `hash::content_hash(&[positions as f32 LE,
/// indices as u32 LE])`, streamed without building those byte arrays.
fn mesh_hash(positions: &[Vec3], indices: &[[u32; 3]]) -> String {
    let mut h = blake3::Hasher::new();
    let mut buf = Vec::with_capacity(12 * 4096);
    h.update(&(positions.len() as u64 * 12).to_le_bytes());
    for chunk in positions.chunks(4096) {
        buf.clear();
        buf.extend(chunk.iter().flat_map(|p| p.to_array()).flat_map(f32::to_le_bytes));
        h.update(&buf);
    }
    h.update(&(indices.len() as u64 * 12).to_le_bytes());
    for chunk in indices.chunks(4096) {
        buf.clear();
        buf.extend(chunk.iter().flatten().flat_map(|i| i.to_le_bytes()));
        h.update(&buf);
    }
    h.finalize().as_bytes()[..16].iter().map(|b| format!("{b:02x}")).collect()
}

/// An indexed triangle mesh with its viewpoints. Construction checks indices and coordinates
/// (every index in range, every coordinate finite and within [`MAX_COORDINATE`]) and computes
/// the content hash that trees and rays are tied to.
#[derive(Clone, Debug)]
pub struct Scene {
    /// A short name (`stanford-dragon`, `city`).
    pub name: String,
    /// Where it came from: a file path, or `zoo:KIND:BUDGET:SEED`.
    pub source: String,
    /// Vertex positions, in scene units.
    pub positions: Vec<Vec3>,
    /// Triangles as three indices into `positions`.
    pub indices: Vec<[u32; 3]>,
    /// Cameras rays are generated from (from `.views.json`, or generated around the bounds).
    pub viewpoints: Vec<Viewpoint>,
    /// The world up axis (used to generate viewpoints).
    pub up: Vec3,
    hash: String,
}

impl Scene {
    /// The checked constructor for data from outside (files, importers, bindings): as
    /// [`Scene::new`] (non-empty, finite coordinates, indices in range), and every coordinate
    /// within ±[`MAX_COORDINATE`]. Errors name `source` and the first bad vertex or triangle.
    pub fn try_new(
        name: impl Into<String>,
        source: impl Into<String>,
        positions: Vec<Vec3>,
        indices: Vec<[u32; 3]>,
    ) -> Result<Scene, InputError> {
        let source = source.into();
        if let Some(i) = positions.iter().position(|p| p.is_finite() && p.abs().max_element() > MAX_COORDINATE) {
            return Err(InputError::at(&source, format!("vertex {i}"), coordinate_too_large(positions[i])));
        }
        Scene::new(name, source, positions, indices)
    }

    /// Checks the mesh (non-empty, finite coordinates, indices in range) and makes a scene with
    /// viewpoints generated around its bounds. Errors name `source` and the first bad vertex or
    /// triangle. It does not bound the coordinates: generated and transformed scenes (and
    /// tests of numerical robustness) use it; data from outside goes through [`Scene::try_new`].
    pub fn new(
        name: impl Into<String>,
        source: impl Into<String>,
        positions: Vec<Vec3>,
        indices: Vec<[u32; 3]>,
    ) -> Result<Scene, InputError> {
        let source = source.into();
        if indices.is_empty() {
            return Err(InputError::new(&source, "the mesh has no triangles"));
        }
        if indices.len() > u32::MAX as usize / 2 {
            return Err(InputError::new(&source, format!("{} triangles is more than bvhq supports", indices.len())));
        }
        if let Some(i) = positions.iter().position(|p| !p.is_finite()) {
            return Err(InputError::at(
                &source,
                format!("vertex {i}"),
                format!("coordinate is not finite: {:?}", positions[i]),
            ));
        }
        let nv = positions.len() as u64;
        for (t, tri) in indices.iter().enumerate() {
            for &v in tri {
                if v as u64 >= nv {
                    return Err(InputError::at(
                        &source,
                        format!("triangle {t}"),
                        format!("vertex index {v} is out of range (the mesh has {nv} vertices)"),
                    ));
                }
            }
        }
        let hash = mesh_hash(&positions, &indices);
        let mut scene =
            Scene { name: name.into(), source, positions, indices, viewpoints: Vec::new(), up: Vec3::Y, hash };
        scene.viewpoints = Viewpoint::around_bounds(&scene.bounds(), scene.up);
        Ok(scene)
    }

    /// Replaces the viewpoints (and the up axis used for generated ones).
    pub fn with_viewpoints(mut self, up: Vec3, viewpoints: Vec<Viewpoint>) -> Scene {
        self.up = up;
        self.viewpoints = if viewpoints.is_empty() { Viewpoint::around_bounds(&self.bounds(), up) } else { viewpoints };
        self
    }

    /// Sets the up axis and regenerates viewpoints around the bounds.
    pub fn with_generated_viewpoints(self, up: Vec3) -> Scene {
        self.with_viewpoints(up, Vec::new())
    }

    /// Number of triangles.
    #[inline]
    pub fn triangle_count(&self) -> usize {
        self.indices.len()
    }

    /// The three corners of triangle `t` (panics when `t` is out of range).
    #[inline]
    pub fn triangle(&self, t: usize) -> [Vec3; 3] {
        let [a, b, c] = self.indices[t];
        [self.positions[a as usize], self.positions[b as usize], self.positions[c as usize]]
    }

    /// The exact f32 box of triangle `t`.
    #[inline]
    pub fn triangle_bounds(&self, t: usize) -> Aabb {
        Aabb::from_points(&self.triangle(t))
    }

    /// Triangle area computed in f64.
    #[inline]
    pub fn triangle_area(&self, t: usize) -> f64 {
        let [a, b, c] = self.triangle(t).map(|v| v.as_dvec3());
        0.5 * (b - a).cross(c - a).length()
    }

    /// True when the triangle has zero area (two equal corners or three collinear corners,
    /// cross product exactly zero in f64).
    pub fn is_degenerate(&self, t: usize) -> bool {
        let [a, b, c] = self.triangle(t).map(|v| v.as_dvec3());
        (b - a).cross(c - a) == DVec3::ZERO
    }

    /// Bounds of all referenced vertices.
    pub fn bounds(&self) -> Aabb {
        let mut b = Aabb::EMPTY;
        for tri in &self.indices {
            for &v in tri {
                b.grow(self.positions[v as usize]);
            }
        }
        b
    }

    /// Total triangle area A(S), f64.
    pub fn total_area(&self) -> f64 {
        (0..self.triangle_count()).map(|t| self.triangle_area(t)).sum()
    }

    /// Number of zero-area triangles ([`Scene::is_degenerate`]).
    pub fn degenerate_count(&self) -> usize {
        (0..self.triangle_count()).filter(|&t| self.is_degenerate(t)).count()
    }

    /// The content hash of positions and indices (32 hex digits); names and viewpoints are
    /// not part of it.
    pub fn hash(&self) -> &str {
        &self.hash
    }

    /// The scene's metadata ([`SceneInfo`]).
    pub fn info(&self) -> SceneInfo {
        SceneInfo {
            name: self.name.clone(),
            source: self.source.clone(),
            hash: self.hash.clone(),
            triangles: self.triangle_count(),
            vertices: self.positions.len(),
            degenerate_triangles: self.degenerate_count(),
            bounds: self.bounds(),
            total_area: self.total_area(),
            viewpoints: self.viewpoints.iter().map(|v| v.name.clone()).collect(),
        }
    }

    /// The scene with its geometry and viewpoints rotated by `angle_deg` about `axis` through
    /// the centre of its bounds (the paper's rotation test uses 45° about (1,1,1)).
    pub fn rotated(&self, axis: Vec3, angle_deg: f32) -> Scene {
        let rot = Quat::from_axis_angle(axis.normalize(), angle_deg.to_radians());
        let pivot = self.bounds().center();
        let positions = self.positions.iter().map(|&p| pivot + rot * (p - pivot)).collect();
        let mut s =
            Scene::new(format!("{}@rot{}", self.name, angle_deg), self.source.clone(), positions, self.indices.clone())
                .expect("rotating a valid scene keeps it valid");
        s.up = rot * self.up;
        s.viewpoints = self.viewpoints.iter().map(|v| v.rotated(rot, pivot)).collect();
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quad() -> Scene {
        let p = vec![Vec3::ZERO, Vec3::X, Vec3::new(1.0, 1.0, 0.0), Vec3::Y];
        Scene::new("quad", "<test>", p, vec![[0, 1, 2], [0, 2, 3]]).unwrap()
    }

    #[test]
    fn area_bounds_and_hash() {
        let s = quad();
        assert!((s.total_area() - 1.0).abs() < 1e-12);
        assert_eq!(s.bounds(), Aabb::new(Vec3::ZERO, Vec3::new(1.0, 1.0, 0.0)));
        assert_eq!(s.hash().len(), 32);
        assert_eq!(s.hash(), quad().hash());
        assert_eq!(s.viewpoints.len(), 3);
        assert_eq!(s.degenerate_count(), 0);
    }

    #[test]
    fn streamed_hash_equals_content_hash() {
        let s = quad();
        let pos: Vec<u8> = s.positions.iter().flat_map(|p| p.to_array()).flat_map(f32::to_le_bytes).collect();
        let idx: Vec<u8> = s.indices.iter().flatten().flat_map(|i| i.to_le_bytes()).collect();
        assert_eq!(s.hash(), crate::hash::content_hash(&[&pos, &idx]));
    }

    #[test]
    fn rejects_bad_input() {
        let e = Scene::new("x", "f.ply", vec![Vec3::ZERO], vec![]).unwrap_err();
        assert!(e.to_string().contains("no triangles"));
        let e = Scene::new("x", "f.ply", vec![Vec3::ZERO, Vec3::NAN, Vec3::X], vec![[0, 1, 2]]).unwrap_err();
        assert_eq!(e.place.as_deref(), Some("vertex 1"));
        let e = Scene::new("x", "f.ply", vec![Vec3::ZERO, Vec3::Y, Vec3::X], vec![[0, 1, 2], [0, 1, 3]]).unwrap_err();
        assert_eq!(e.place.as_deref(), Some("triangle 1"));
    }

    #[test]
    fn try_new_bounds_coordinates() {
        let tri = |x: f32| vec![Vec3::ZERO, Vec3::new(x, 0.0, 0.0), Vec3::new(0.0, -x, x)];
        for x in [3e38f32, -3e38, 1e30, MAX_COORDINATE * 1.0001] {
            let e = Scene::try_new("x", "f.obj", tri(x), vec![[0, 1, 2]]).unwrap_err();
            assert_eq!((e.file.as_str(), e.place.as_deref()), ("f.obj", Some("vertex 1")), "{e}");
            assert!(e.message.contains("beyond"), "{e}");
            // Scene::new keeps accepting finite values (for generated and transformed scenes).
            assert!(Scene::new("x", "f.obj", tri(x), vec![[0, 1, 2]]).is_ok());
        }
        let s = Scene::try_new("x", "f.obj", tri(MAX_COORDINATE), vec![[0, 1, 2]]).unwrap();
        assert!(s.total_area().is_finite() && s.bounds().surface_area().is_finite());
        let s = Scene::try_new("x", "f.obj", tri(-MAX_COORDINATE), vec![[0, 1, 2]]).unwrap();
        assert!(s.bounds().surface_area().is_finite());
        // The checks of Scene::new apply too.
        let e = Scene::try_new("x", "f.ply", vec![Vec3::ZERO, Vec3::NAN, Vec3::X], vec![[0, 1, 2]]).unwrap_err();
        assert_eq!(e.place.as_deref(), Some("vertex 1"));
        let e = Scene::try_new("x", "f.ply", tri(1.0), vec![[0, 1, 3]]).unwrap_err();
        assert_eq!(e.place.as_deref(), Some("triangle 0"));
        assert!(Scene::try_new("x", "f.ply", tri(1.0), vec![]).unwrap_err().message.contains("no triangles"));
    }

    /// The reasoning behind MAX_COORDINATE, checked in f32: the largest rotated box's surface
    /// area times 2^32 references times the cost constants, and the triple product of a
    /// ray–triangle test, stay finite.
    #[test]
    fn max_coordinate_keeps_f32_sums_finite() {
        let edge = 2.0 * 3f32.sqrt() * MAX_COORDINATE;
        let area = Aabb::new(Vec3::ZERO, Vec3::splat(edge)).surface_area();
        let sah_sum = (crate::C_INN + crate::C_TRI) as f32 * area * 4_294_967_296.0;
        assert!(sah_sum.is_finite() && sah_sum < f32::MAX / 100.0, "{sah_sum}");
        let triple = Vec3::splat(7.0 * MAX_COORDINATE).x * edge * edge;
        assert!(triple.is_finite(), "{triple}");
    }

    #[test]
    fn degenerate_counted_and_kept() {
        let p = vec![Vec3::ZERO, Vec3::X, Vec3::new(2.0, 0.0, 0.0), Vec3::Y];
        let s = Scene::new("d", "<test>", p, vec![[0, 1, 2], [0, 0, 3], [0, 1, 3]]).unwrap();
        assert_eq!(s.triangle_count(), 3);
        assert_eq!(s.degenerate_count(), 2);
    }

    #[test]
    fn rotation_keeps_area_and_changes_hash() {
        let s = quad();
        let r = s.rotated(Vec3::ONE, 45.0);
        assert!((r.total_area() - s.total_area()).abs() < 1e-5);
        assert_ne!(r.hash(), s.hash());
        assert_eq!(r.viewpoints.len(), s.viewpoints.len());
    }

    #[test]
    fn generated_views_see_the_box() {
        let b = Aabb::new(Vec3::splat(-1.0), Vec3::splat(1.0));
        for v in Viewpoint::around_bounds(&b, Vec3::Z) {
            let d = (v.target - v.eye).normalize();
            assert!(d.dot(v.up).abs() < 1e-5, "{}", v.name);
            assert!((v.eye - b.center()).length() > 1.7);
        }
    }
}
