//! The brute-force reference: every ray against every triangle of the scene, with the same
//! watertight test and tie rule as the kernels. For tests on small scenes only.

use crate::rays::{Query, Ray};
use crate::scalar::Hit;
use crate::triangle::{closer, intersect, RayPre, TraceTri};
use bvhq_core::Scene;

/// The scene's triangles in id order.
pub fn scene_tris(scene: &Scene) -> Vec<TraceTri> {
    (0..scene.triangle_count())
        .map(|t| {
            let [a, b, c] = scene.triangle(t);
            TraceTri { v: [a.to_array(), b.to_array(), c.to_array()], id: t as u32 }
        })
        .collect()
}

/// Closest hit (smallest t, ties to the smallest id) or, for [`Query::Any`], the first hit in
/// id order.
pub fn brute_force(tris: &[TraceTri], ray: &Ray, query: Query) -> Hit {
    let pre = RayPre::new(ray);
    let mut best = Hit { t: ray.t_max, tri: Hit::NONE };
    for tri in tris {
        if let Some(h) = intersect(&pre, tri) {
            if closer(h.t, tri.id, ray.t_min, best.t, best.tri) {
                best = Hit { t: h.t, tri: tri.id };
                if query == Query::Any {
                    return best;
                }
            }
        }
    }
    best
}
