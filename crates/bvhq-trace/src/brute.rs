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

/// A plain median-split tree (centroids, largest axis, leaves of at most 4): a stand-in
/// when no builder is at hand, e.g. to find primary hits (rays do not depend on the tree).
pub fn median_split_tree(scene: &Scene) -> bvhq_core::Bvh {
    use bvhq_core::{Aabb, BuildInfo, Bvh, Node, Reference};
    let mut refs: Vec<Reference> = (0..scene.triangle_count() as u32)
        .map(|t| Reference { tri: t, bounds: scene.triangle_bounds(t as usize) })
        .collect();
    let mut nodes: Vec<Node> = Vec::new();
    // (node slot, first, count)
    nodes.push(Node::leaf(Aabb::EMPTY, 0, 0));
    let mut work = vec![(0usize, 0usize, refs.len())];
    while let Some((slot, first, count)) = work.pop() {
        let part = &mut refs[first..first + count];
        let mut b = Aabb::EMPTY;
        let mut cb = Aabb::EMPTY;
        for r in part.iter() {
            b.grow_aabb(&r.bounds);
            cb.grow(r.bounds.center());
        }
        if count <= 4 {
            nodes[slot] = Node::leaf(b, first as u32, count as u32);
            continue;
        }
        let axis = cb.largest_axis();
        let mid = count / 2;
        part.select_nth_unstable_by(mid, |x, y| {
            x.bounds.center()[axis].total_cmp(&y.bounds.center()[axis]).then(x.tri.cmp(&y.tri))
        });
        let l = nodes.len();
        nodes.push(Node::leaf(Aabb::EMPTY, 0, 0));
        nodes.push(Node::leaf(Aabb::EMPTY, 0, 0));
        nodes[slot] = Node::inner(b, l as u32, l as u32 + 1);
        work.push((l + 1, first + mid, count - mid));
        work.push((l, first, mid));
    }
    let mut info = BuildInfo::manual(scene);
    info.builder = "median_split".into();
    Bvh { nodes, refs, info }
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn median_split_tree_is_valid() {
        for s in [bvhq_core::testing::awkward_soup(30, 1), bvhq_core::testing::icosphere(1)] {
            median_split_tree(&s).validate(&s).unwrap();
        }
    }
}
