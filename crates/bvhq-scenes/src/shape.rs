//! Shape statistics of a triangle scene, to compare a built-in zoo kind with the real meshes
//! of its family (Aila, Karras & Laine, HPG 2013, group their scenes into such families).
//!
//! Each figure stands for a property that changes which BVH wins:
//! - how uneven the triangle sizes are (the "teapot in a stadium" that splits and EPO react to),
//! - how much of the surface faces a coordinate axis (architecture; the reason for the paper's
//!   rotated study, §4.4, and what makes spatial splits cheap),
//! - how elongated the triangles are and how badly their boxes fit them (long diagonal
//!   triangles give large, overlapping leaf boxes),
//! - how finely the scene is tessellated against its extent.
//!
//! Degenerate (zero-area) triangles are left out of every figure.

use bvhq_core::Scene;
use serde::{Deserialize, Serialize};

/// A normal within this angle of a coordinate axis counts as axis-facing (1 degree).
pub const AXIS_COS: f64 = 0.999_847_695_156_391_2; // cos(1°)

/// The shape statistics of a scene; see the module header for what each stands for.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneShape {
    /// Triangles with non-zero area (the ones counted below).
    pub triangles: usize,
    /// Coefficient of variation of the triangle areas (standard deviation / mean).
    pub area_cv: f64,
    /// log10 of the ratio between the 99th and the 1st percentile of the triangle areas.
    pub area_log_spread: f64,
    /// Fraction of the surface area on triangles whose normal is within 1° of an axis.
    pub axis_facing_area: f64,
    /// Median of longest edge / height onto it (2 for a right isosceles triangle, 2/√3 ≈ 1.15
    /// for an equilateral one); large values are slivers.
    pub median_aspect: f64,
    /// Median of the triangle's box surface area / the triangle's area (4 for an axis-aligned
    /// right triangle; large for long triangles lying diagonally).
    pub median_box_over_area: f64,
    /// Diagonal of the scene's bounds / median edge length: how many triangles span the scene.
    pub extent_over_edge: f64,
}

/// The value at fraction `q` of the sorted slice (nearest rank; 0 for an empty slice).
fn rank(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[i]
}

/// The shape statistics of `scene` (all in f64).
pub fn shape(scene: &Scene) -> SceneShape {
    let mut areas = Vec::with_capacity(scene.triangle_count());
    let mut aspects = Vec::with_capacity(scene.triangle_count());
    let mut box_ratios = Vec::with_capacity(scene.triangle_count());
    let mut edges = Vec::with_capacity(3 * scene.triangle_count());
    let mut axis_area = 0.0;
    for t in 0..scene.triangle_count() {
        let [a, b, c] = scene.triangle(t).map(|v| v.as_dvec3());
        let n = (b - a).cross(c - a);
        let area = 0.5 * n.length();
        if area == 0.0 {
            continue;
        }
        let unit = n / n.length();
        if unit.abs().max_element() >= AXIS_COS {
            axis_area += area;
        }
        let e = [(b - a).length(), (c - b).length(), (a - c).length()];
        let longest = e[0].max(e[1]).max(e[2]);
        aspects.push(longest * longest / (2.0 * area));
        let ext = a.max(b).max(c) - a.min(b).min(c);
        box_ratios.push(2.0 * (ext.x * ext.y + ext.y * ext.z + ext.z * ext.x) / area);
        edges.extend_from_slice(&e);
        areas.push(area);
    }
    let n = areas.len();
    if n == 0 {
        return SceneShape {
            triangles: 0,
            area_cv: 0.0,
            area_log_spread: 0.0,
            axis_facing_area: 0.0,
            median_aspect: 0.0,
            median_box_over_area: 0.0,
            extent_over_edge: 0.0,
        };
    }
    let total: f64 = areas.iter().sum();
    let mean = total / n as f64;
    let var = areas.iter().map(|a| (a - mean) * (a - mean)).sum::<f64>() / n as f64;
    for v in [&mut areas, &mut aspects, &mut box_ratios, &mut edges] {
        v.sort_by(f64::total_cmp);
    }
    let diag = scene.bounds().extent().as_dvec3().length();
    SceneShape {
        triangles: n,
        area_cv: var.sqrt() / mean,
        area_log_spread: (rank(&areas, 0.99) / rank(&areas, 0.01)).log10(),
        axis_facing_area: axis_area / total,
        median_aspect: rank(&aspects, 0.5),
        median_box_over_area: rank(&box_ratios, 0.5),
        extent_over_edge: diag / rank(&edges, 0.5),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bvhq_core::Vec3;

    fn unit_cube() -> Scene {
        let p: Vec<Vec3> = (0..8).map(|i| Vec3::new((i & 1) as f32, ((i >> 1) & 1) as f32, (i >> 2) as f32)).collect();
        let quads = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]];
        let mut idx = Vec::new();
        for q in quads {
            idx.push([q[0], q[1], q[2]]);
            idx.push([q[0], q[2], q[3]]);
        }
        Scene::try_new("cube", "test", p, idx).unwrap()
    }

    #[test]
    fn unit_cube_by_hand() {
        let s = shape(&unit_cube());
        assert_eq!(s.triangles, 12);
        assert!(s.area_cv.abs() < 1e-12, "equal areas: {}", s.area_cv);
        assert!(s.area_log_spread.abs() < 1e-12);
        assert!((s.axis_facing_area - 1.0).abs() < 1e-12);
        // right isosceles triangle with legs 1: longest edge √2, height √2/2 → 2
        assert!((s.median_aspect - 2.0).abs() < 1e-12, "{}", s.median_aspect);
        // its box is a flat unit square: surface area 2, triangle area 1/2 → 4
        assert!((s.median_box_over_area - 4.0).abs() < 1e-12, "{}", s.median_box_over_area);
        // edges 1, 1, √2 per triangle: median 1; diagonal √3
        assert!((s.extent_over_edge - 3f64.sqrt()).abs() < 1e-6, "{}", s.extent_over_edge);
    }

    #[test]
    fn rotated_cube_faces_no_axis_and_has_looser_boxes() {
        let s = shape(&unit_cube().rotated(Vec3::ONE, 45.0));
        assert_eq!(s.axis_facing_area, 0.0);
        assert!(s.median_box_over_area > 4.5, "{}", s.median_box_over_area);
        // rotation keeps areas and edge lengths
        assert!((s.median_aspect - 2.0).abs() < 1e-5);
    }

    #[test]
    fn a_tenth_of_big_triangles_spreads_the_areas() {
        let mut p = Vec::new();
        let mut idx = Vec::new();
        for i in 0..100u32 {
            let (x, size) = (i as f32 * 2000.0, if i < 90 { 1.0 } else { 1000.0 });
            p.extend([Vec3::new(x, 0.0, 0.0), Vec3::new(x + size, 0.0, 0.0), Vec3::new(x, size, 0.0)]);
            idx.push([3 * i, 3 * i + 1, 3 * i + 2]);
        }
        // a degenerate triangle is ignored
        idx.push([0, 0, 1]);
        let s = shape(&Scene::try_new("spread", "test", p, idx).unwrap());
        assert_eq!(s.triangles, 100);
        // 90 areas of 1/2 and 10 of 5e5: the 1st percentile is small, the 99th big
        assert!((s.area_log_spread - 6.0).abs() < 1e-9, "{}", s.area_log_spread);
        let mean = (90.0 * 0.5 + 10.0 * 5e5) / 100.0;
        let var = (90.0 * (0.5f64 - mean).powi(2) + 10.0 * (5e5f64 - mean).powi(2)) / 100.0;
        assert!((s.area_cv - var.sqrt() / mean).abs() < 1e-9);
    }
}
