//! The SAH cost of a tree (MacDonald & Booth 1990, as used by Aila, Karras & Laine 2013):
//!
//! SAH = (1/A_root) · [ C_inn · Σ_{inner n} A_n + C_tri · Σ_{leaf l} T_l · A_l ]
//!
//! with A the box surface area and T_l the distinct triangle ids in leaf l (split references
//! of one triangle in one leaf count once). The root counts as an inner node (a root leaf
//! costs C_tri·T). Defaults C_inn = 1.2, C_tri = 1.0. Accumulated in f64, box areas included
//! ([`box_area`]): a box spanning more than f32's range (corners near ±3e38) has a finite
//! area, so the SAH of any scene Scene::new accepts is a number, never NaN.
//!
//! T_l is also what the trace layout puts in a leaf (it drops repeated references of a
//! triangle within a leaf), so it equals the triangle tests of the counted kernels per leaf
//! visit, and what the builders' SAH, leaf-size limits and the SAH leaf collapse count.
//!
//! Also [`TreeStats`]: node, leaf and reference counts, leaf sizes and depth.

use crate::CostModel;
use bvhq_core::{Aabb, Bvh, NodeKind};
use serde::{Deserialize, Serialize};

/// Surface area of a box in f64. The extent is taken in f32 as [`Aabb::surface_area_f64`]
/// does (so results are that function's, bit for bit) unless it overflows f32, when it is
/// taken in f64; 0 for an empty box.
pub fn box_area(b: &Aabb) -> f64 {
    if b.is_empty() {
        return 0.0;
    }
    let d32 = b.max - b.min;
    let d = if d32.is_finite() { d32.as_dvec3() } else { b.max.as_dvec3() - b.min.as_dvec3() };
    2.0 * (d.x * d.y + d.y * d.z + d.z * d.x)
}

/// Distinct triangle ids among a leaf's references: the triangles the trace layout gives the
/// leaf, and so the triangle tests of one visit.
pub fn distinct_triangles(bvh: &Bvh, first: u32, count: u32) -> usize {
    let refs = &bvh.refs[first as usize..(first + count) as usize];
    if count <= 16 {
        // small leaves: quadratic scan, no allocation
        (0..refs.len()).filter(|&i| !refs[..i].iter().any(|r| r.tri == refs[i].tri)).count()
    } else {
        let mut ids: Vec<u32> = refs.iter().map(|r| r.tri).collect();
        ids.sort_unstable();
        ids.dedup();
        ids.len()
    }
}

/// The SAH cost of `bvh` under `cost`.
pub fn sah_cost(bvh: &Bvh, cost: CostModel) -> f64 {
    let parts = sah_parts(bvh, cost);
    parts.inner + parts.leaf
}

/// SAH split into its inner-node and leaf terms (both already divided by A_root).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SahParts {
    /// C_inn · Σ over inner nodes of A(n), divided by A(root).
    pub inner: f64,
    /// C_tri · Σ over leaves of A(l) · T(l), divided by A(root), T(l) the distinct triangles.
    pub leaf: f64,
}

/// The SAH of Eq. 1 of the paper in its two parts, in f64. For a scene whose root box has
/// zero area the inner part is 0 and the leaf part is C_tri times the reference count.
pub fn sah_parts(bvh: &Bvh, cost: CostModel) -> SahParts {
    let root_area = box_area(&bvh.root().bounds);
    let (mut inner, mut leaf) = (0.0f64, 0.0f64);
    for n in &bvh.nodes {
        let a = box_area(&n.bounds);
        match n.kind {
            NodeKind::Inner { .. } => inner += a,
            NodeKind::Leaf { first, count } => leaf += a * distinct_triangles(bvh, first, count) as f64,
        }
    }
    if root_area <= 0.0 {
        // A degenerate (flat-to-a-point) scene: every box has zero area. Report the cost of
        // visiting everything once, which is what the limit of the formula gives.
        return SahParts { inner: 0.0, leaf: cost.c_tri * bvh.refs.len() as f64 };
    }
    SahParts { inner: cost.c_inn * inner / root_area, leaf: cost.c_tri * leaf / root_area }
}

/// Size and shape of a tree, reported beside every metric.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TreeStats {
    /// All nodes (`2 · leaves − 1`).
    pub nodes: usize,
    /// Inner nodes.
    pub inner_nodes: usize,
    /// Leaves.
    pub leaves: usize,
    /// Entries of the reference array (more than `triangles` for splitting builders).
    pub references: usize,
    /// Triangles of the scene the tree was built for.
    pub triangles: usize,
    /// references / triangles − 1 (0 for non-splitting builders).
    pub duplicate_fraction: f64,
    /// references / leaves.
    pub mean_leaf_size: f64,
    /// The most references in one leaf.
    pub max_leaf_size: usize,
    /// The deepest node's depth (the root has depth 0).
    pub max_depth: u32,
    /// Mean depth over leaves, unweighted.
    pub mean_leaf_depth: f64,
}

/// Counts and depths of `bvh` ([`TreeStats`]).
pub fn tree_stats(bvh: &Bvh) -> TreeStats {
    let depths = bvh.depths();
    let mut leaves = 0usize;
    let mut max_leaf = 0usize;
    let mut depth_sum = 0u64;
    for (i, n) in bvh.nodes.iter().enumerate() {
        if let NodeKind::Leaf { count, .. } = n.kind {
            leaves += 1;
            max_leaf = max_leaf.max(count as usize);
            depth_sum += depths[i] as u64;
        }
    }
    let tris = bvh.info.scene_triangles as usize;
    TreeStats {
        nodes: bvh.nodes.len(),
        inner_nodes: bvh.nodes.len() - leaves,
        leaves,
        references: bvh.refs.len(),
        triangles: tris,
        duplicate_fraction: if tris > 0 { bvh.refs.len() as f64 / tris as f64 - 1.0 } else { 0.0 },
        mean_leaf_size: bvh.refs.len() as f64 / leaves.max(1) as f64,
        max_leaf_size: max_leaf,
        max_depth: depths.iter().copied().max().unwrap_or(0),
        mean_leaf_depth: depth_sum as f64 / leaves.max(1) as f64,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bvhq_core::{BuildInfo, Node, Reference, Scene, Vec3};

    /// Hand-worked: two unit triangles in unit-ish boxes under a root of area 6·(2·1·1)…
    #[test]
    fn hand_worked_two_leaf_tree() {
        let p = vec![
            Vec3::ZERO,
            Vec3::new(1.0, 0.0, 0.0),
            Vec3::new(0.0, 1.0, 1.0),
            Vec3::new(3.0, 0.0, 0.0),
            Vec3::new(4.0, 0.0, 0.0),
            Vec3::new(3.0, 1.0, 1.0),
        ];
        let s = Scene::new("t", "<test>", p, vec![[0, 1, 2], [3, 4, 5]]).unwrap();
        let r0 = Reference { tri: 0, bounds: s.triangle_bounds(0) }; // unit cube: area 6
        let r1 = Reference { tri: 1, bounds: s.triangle_bounds(1) }; // unit cube: area 6
        let root = r0.bounds.union(&r1.bounds); // 4×1×1: area 2·(4+1+4) = 18
        let bvh = Bvh {
            nodes: vec![Node::inner(root, 1, 2), Node::leaf(r0.bounds, 0, 1), Node::leaf(r1.bounds, 1, 1)],
            refs: vec![r0, r1],
            info: BuildInfo::manual(&s),
        };
        // (1.2·18 + 1·6 + 1·6) / 18 = 1.2 + 12/18
        let want = 1.2 + 12.0 / 18.0;
        assert!((sah_cost(&bvh, CostModel::default()) - want).abs() < 1e-12);
        // a single leaf: C_tri · 2
        let leaf = Bvh { nodes: vec![Node::leaf(root, 0, 2)], refs: bvh.refs.clone(), info: bvh.info.clone() };
        assert!((sah_cost(&leaf, CostModel::default()) - 2.0).abs() < 1e-12);
        // duplicate ids in a leaf count once
        let dup = Bvh { nodes: vec![Node::leaf(root, 0, 3)], refs: vec![r0, r0, r1], info: bvh.info.clone() };
        assert!((sah_cost(&dup, CostModel::default()) - 2.0).abs() < 1e-12);
        let st = tree_stats(&bvh);
        assert_eq!((st.nodes, st.leaves, st.max_depth, st.max_leaf_size), (3, 2, 1, 1));
        let _ = Aabb::EMPTY;
    }
}
