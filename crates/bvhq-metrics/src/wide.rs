//! Metrics of wide trees ([`WideBvh`], 2/4/8 children per inner node).
//!
//! **Wide SAH.** One visit of a wide inner node tests the boxes of all its children at once
//! (one SIMD box test in Embree's BVH4/BVH8, one node fetch in the compressed wide BVH of
//! Ylitie, Karras & Laine 2017), so a wide inner node costs C_inn per visit, whatever its
//! fan-out, and a leaf C_tri per distinct triangle:
//!
//! SAH_W = (1/A_root) · [ C_inn · Σ_{wide inner n} A_n + C_tri · Σ_{wide leaf l} T_l · A_l ]
//!
//! the binary SAH's formula over the wide tree's nodes, with the same defaults (C_inn = 1.2,
//! C_tri = 1.0), so a 2-wide tree's SAH_W is its binary SAH, and the value the DP collapse
//! (`bvhq_build::wide::dp`) minimises. A(root) = 0 (a point scene) gives C_tri · references, as
//! the binary SAH does.
//!
//! **Wide EPO.** Eq. 3 of Aila, Karras & Laine 2013 over the wide tree's nodes:
//! EPO_W = Σ_{wide n} C_n · A((S \ Q(n)) ∩ box(n)) / A(S), with C_n as above. Every wide node
//! is a binary subtree of the tree it was collapsed from (its box and its geometry Q(n)), so the
//! binary machinery computes it: the wide tree is binarised ([`binarize`]: each wide node's
//! children folded into a chain of binary nodes whose boxes are the unions of their children's,
//! nested inside the wide node's), [`epo::node_overlap_areas`] gives every binary node's
//! foreign area, and the sum runs over the binary nodes that are wide nodes.

use crate::epo::{self, EpoResult, Progress};
use crate::sah::{box_area, distinct_triangles, SahParts};
use crate::CostModel;
use bvhq_core::{Aabb, Bvh, Node, NodeKind, Scene, WideBvh, WideKind};
use serde::{Deserialize, Serialize};

/// Size and shape of a wide tree.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WideStats {
    /// The tree's width (largest fan-out allowed).
    pub width: u32,
    /// All nodes.
    pub nodes: usize,
    /// Inner nodes.
    pub inner_nodes: usize,
    /// Leaves.
    pub leaves: usize,
    /// References (more than triangles for splitting builders).
    pub references: usize,
    /// Mean children per inner node (0 for a root leaf).
    pub mean_children: f64,
    /// Mean references per leaf.
    pub mean_leaf_size: f64,
    /// Largest leaf, in distinct triangles.
    pub max_leaf_size: usize,
    /// Depth of the deepest leaf (root = 0).
    pub max_depth: u32,
}

/// The wide SAH, EPO and statistics of a wide tree, with the collapse that made it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WideMetrics {
    /// The cost constants of SAH_W and EPO_W.
    pub cost: CostModel,
    /// SAH_W = `sah_inner + sah_leaf`.
    pub sah: f64,
    /// The inner-node term of SAH_W.
    pub sah_inner: f64,
    /// The leaf term of SAH_W.
    pub sah_leaf: f64,
    /// EPO_W = `epo_inner + epo_leaf`.
    pub epo: f64,
    /// The inner-node terms of EPO_W.
    pub epo_inner: f64,
    /// The leaf terms of EPO_W.
    pub epo_leaf: f64,
    /// Size and shape.
    pub stats: WideStats,
    /// The collapse's record (`WideBvh::collapse`).
    pub collapse: serde_json::Value,
}

/// Distinct triangle ids in a wide leaf.
fn leaf_triangles(w: &WideBvh, first: u32, count: u32) -> usize {
    let mut ids: Vec<u32> = w.refs[first as usize..(first + count) as usize].iter().map(|r| r.tri).collect();
    ids.sort_unstable();
    ids.dedup();
    ids.len()
}

/// SAH_W split into its inner-node and leaf terms (both divided by A_root).
pub fn wide_sah_parts(w: &WideBvh, cost: CostModel) -> SahParts {
    let root_area = box_area(&w.root().bounds);
    let (mut inner, mut leaf) = (0.0f64, 0.0f64);
    for n in &w.nodes {
        let a = box_area(&n.bounds);
        match n.kind {
            WideKind::Inner { .. } => inner += a,
            WideKind::Leaf { first, count } => leaf += a * leaf_triangles(w, first, count) as f64,
        }
    }
    if root_area <= 0.0 {
        return SahParts { inner: 0.0, leaf: cost.c_tri * w.refs.len() as f64 };
    }
    SahParts { inner: cost.c_inn * inner / root_area, leaf: cost.c_tri * leaf / root_area }
}

/// SAH_W of `w` under `cost`.
pub fn wide_sah_cost(w: &WideBvh, cost: CostModel) -> f64 {
    let p = wide_sah_parts(w, cost);
    p.inner + p.leaf
}

/// Statistics of a wide tree (it must pass `validate_structure`).
pub fn wide_stats(w: &WideBvh) -> WideStats {
    let (mut leaves, mut children, mut max_leaf, mut max_depth) = (0usize, 0usize, 0usize, 0u32);
    let mut stack = vec![(0u32, 0u32)];
    while let Some((i, d)) = stack.pop() {
        let n = &w.nodes[i as usize];
        match n.kind {
            WideKind::Inner { .. } => {
                children += n.children().len();
                stack.extend(n.children().iter().map(|&c| (c, d + 1)));
            }
            WideKind::Leaf { first, count } => {
                leaves += 1;
                max_leaf = max_leaf.max(leaf_triangles(w, first, count));
                max_depth = max_depth.max(d);
            }
        }
    }
    let inner = w.nodes.len() - leaves;
    WideStats {
        width: w.width,
        nodes: w.nodes.len(),
        inner_nodes: inner,
        leaves,
        references: w.refs.len(),
        mean_children: if inner > 0 { children as f64 / inner as f64 } else { 0.0 },
        mean_leaf_size: w.refs.len() as f64 / leaves.max(1) as f64,
        max_leaf_size: max_leaf,
        max_depth,
    }
}

/// The binary tree of a wide one: every wide node becomes a binary node with the same box and
/// subtree, its children folded left to right into a chain (child 1, then a node over the
/// rest, whose box is the union of theirs). Returns the tree (same reference array) and, per
/// binary node, whether it is the image of a wide node. `w` must pass `validate_structure`.
pub fn binarize(w: &WideBvh) -> (Bvh, Vec<bool>) {
    let mut nodes: Vec<Node> = Vec::with_capacity(2 * w.nodes.len());
    let mut is_wide = Vec::with_capacity(2 * w.nodes.len());
    // (a wide node, or a chain of wide children with its box) and the slot to patch
    enum Item<'a> {
        Wide(u32),
        Chain(&'a [u32], Aabb),
    }
    let mut stack: Vec<(Item, Option<(usize, bool)>)> = vec![(Item::Wide(0), None)];
    while let Some((item, patch)) = stack.pop() {
        let here = nodes.len() as u32;
        if let Some((p, right)) = patch {
            if let NodeKind::Inner { left, right: r } = &mut nodes[p].kind {
                if right {
                    *r = here;
                } else {
                    *left = here;
                }
            }
        }
        let (kids, bounds, wide) = match item {
            Item::Wide(i) => {
                let n = &w.nodes[i as usize];
                if let WideKind::Leaf { first, count } = n.kind {
                    nodes.push(Node::leaf(n.bounds, first, count));
                    is_wide.push(true);
                    continue;
                }
                (n.children(), n.bounds, true)
            }
            Item::Chain(kids, b) => (kids, b, false),
        };
        nodes.push(Node::inner(bounds, u32::MAX, u32::MAX));
        is_wide.push(wide);
        let me = here as usize;
        let rest = &kids[1..];
        if rest.len() == 1 {
            stack.push((Item::Wide(rest[0]), Some((me, true))));
        } else {
            let mut b = Aabb::EMPTY;
            for &c in rest {
                b.grow_aabb(&w.nodes[c as usize].bounds);
            }
            stack.push((Item::Chain(rest, b), Some((me, true))));
        }
        stack.push((Item::Wide(kids[0]), Some((me, false))));
    }
    (Bvh { nodes, refs: w.refs.clone(), info: w.info.clone() }, is_wide)
}

/// EPO_W of `w` (see the module docs), with its inner/leaf parts and Eq. 2 over the wide nodes.
pub fn wide_end_point_overlap(w: &WideBvh, scene: &Scene, cost: CostModel, progress: Option<Progress>) -> EpoResult {
    let (b, is_wide) = binarize(w);
    let areas = epo::node_overlap_areas(&b, scene, progress);
    let scene_area = scene.total_area();
    let inv = if scene_area > 0.0 { 1.0 / scene_area } else { 0.0 };
    let (mut inner, mut leaf, mut eq2_inner, mut eq2_leaf) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for (i, n) in b.nodes.iter().enumerate() {
        if !is_wide[i] {
            continue;
        }
        let foreign = areas.foreign[i];
        let all = foreign + areas.own[i];
        match n.kind {
            NodeKind::Inner { .. } => {
                inner += cost.c_inn * foreign;
                eq2_inner += cost.c_inn * all;
            }
            NodeKind::Leaf { first, count } => {
                let c = cost.c_tri * distinct_triangles(&b, first, count) as f64;
                leaf += c * foreign;
                eq2_leaf += c * all;
            }
        }
    }
    EpoResult {
        cost,
        total: (inner + leaf) * inv,
        inner: inner * inv,
        leaf: leaf * inv,
        eq2_total: (eq2_inner + eq2_leaf) * inv,
        eq2_inner: eq2_inner * inv,
        eq2_leaf: eq2_leaf * inv,
        scene_area,
        fragment_area_excess: areas.own.first().copied().unwrap_or(0.0) - scene_area,
    }
}

/// SAH_W, EPO_W and the statistics of `w` (which must pass `validate_structure`).
pub fn wide_tree_metrics(w: &WideBvh, scene: &Scene, cost: CostModel, progress: Option<Progress>) -> WideMetrics {
    let s = wide_sah_parts(w, cost);
    let e = wide_end_point_overlap(w, scene, cost, progress);
    WideMetrics {
        cost,
        sah: s.inner + s.leaf,
        sah_inner: s.inner,
        sah_leaf: s.leaf,
        epo: e.total,
        epo_inner: e.inner,
        epo_leaf: e.leaf,
        stats: wide_stats(w),
        collapse: w.collapse.clone(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::epo::{end_point_overlap, fragment_polygon};
    use crate::sah::sah_cost;
    use bvhq_build::wide::{collapse, dp, greedy, CollapseKind, CollapseParams};
    use bvhq_build::{make_builder, registry};
    use bvhq_core::testing::{clustered, random_soup};
    use bvhq_core::{BuildInfo, Reference, Vec3};

    /// A slab triangle whose box is [x0, x1] × [0, 1] × [0, 1] (area 4·(x1 − x0) + 2).
    fn slab(x0: f32, x1: f32) -> [Vec3; 3] {
        [Vec3::new(x0, 0.0, 0.0), Vec3::new(x1, 0.0, 0.0), Vec3::new(x0, 1.0, 1.0)]
    }

    /// Six slabs a = [0,1], b = [2,3], c = [1,2], d = [3,4], b1 = [10,11], b2 = [12.5,13.5]
    /// (each area 6) under root([0,13.5], 56) → A([0,4], 18), B([10,13.5], 16);
    /// A → A1(a, b; [0,3], 14), A2(c, d; [1,4], 14); B → b1, b2.
    fn hand_tree() -> (Scene, Bvh) {
        let slabs =
            [slab(0.0, 1.0), slab(2.0, 3.0), slab(1.0, 2.0), slab(3.0, 4.0), slab(10.0, 11.0), slab(12.5, 13.5)];
        let points: Vec<Vec3> = slabs.iter().flatten().copied().collect();
        let tris: Vec<[u32; 3]> = (0..6).map(|t| [3 * t, 3 * t + 1, 3 * t + 2]).collect();
        let scene = Scene::new("hand", "<test>", points, tris).unwrap();
        let refs: Vec<Reference> =
            (0..6).map(|t| Reference { tri: t, bounds: scene.triangle_bounds(t as usize) }).collect();
        let bx = |x0: f32, x1: f32| Aabb::new(Vec3::new(x0, 0.0, 0.0), Vec3::new(x1, 1.0, 1.0));
        let leaf = |t: u32| Node::leaf(refs[t as usize].bounds, t, 1);
        let nodes = vec![
            Node::inner(bx(0.0, 13.5), 1, 2),  // 0 root
            Node::inner(bx(0.0, 4.0), 3, 4),   // 1 A
            Node::inner(bx(10.0, 13.5), 5, 6), // 2 B
            Node::inner(bx(0.0, 3.0), 7, 8),   // 3 A1
            Node::inner(bx(1.0, 4.0), 9, 10),  // 4 A2
            leaf(4),                           // 5 b1
            leaf(5),                           // 6 b2
            leaf(0),                           // 7 a
            leaf(1),                           // 8 b
            leaf(2),                           // 9 c
            leaf(3),                           // 10 d
        ];
        let bvh = Bvh { nodes, refs, info: BuildInfo::manual(&scene) };
        bvh.validate(&scene).unwrap();
        (scene, bvh)
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= 1e-12 * a.abs().max(b.abs()).max(1.0)
    }

    #[test]
    fn hand_tree_sah_of_both_collapses() {
        let (scene, bvh) = hand_tree();
        let cost = CostModel::default();
        // binary: (1.2·(56 + 18 + 14 + 14 + 16) + 6·6) / 56
        assert!(close(sah_cost(&bvh, cost), 177.6 / 56.0));
        // greedy, 4 wide: root [A, B] → open A (18 > 16) → [A1, A2, B] → open B (16 > 14)
        // → [A1, A2, b1, b2], then A1 → [a, b], A2 → [c, d]: (1.2·(56 + 14 + 14) + 36) / 56
        let g = greedy(&bvh, 4).unwrap();
        g.validate(&scene).unwrap();
        assert_eq!(g.root().children().len(), 4);
        assert_eq!(g.inner_count(), 3);
        assert!(close(wide_sah_cost(&g, cost), 136.8 / 56.0));
        // optimum without leaf merging: two inner nodes at least (6 leaves, 4 slots), the only
        // second node covering ≥ 3 leaves is A: root [A, b1, b2], A → [a, b, c, d]:
        // (1.2·(56 + 18) + 36) / 56
        let mut p = CollapseParams::new(CollapseKind::Dp, 4);
        p.max_leaf = 1;
        let d = dp(&bvh, &p).unwrap();
        d.validate(&scene).unwrap();
        assert_eq!(d.inner_count(), 2);
        assert_eq!(d.root().children().len(), 3);
        assert_eq!(d.nodes[d.root().children()[0] as usize].children().len(), 4);
        assert!(close(wide_sah_cost(&d, cost), 124.8 / 56.0));
        // 8 wide: both give the one node over six leaves, (1.2·56 + 36) / 56
        for w in [greedy(&bvh, 8).unwrap(), dp(&bvh, &CollapseParams { width: 8, ..p }).unwrap()] {
            assert_eq!(w.nodes.len(), 7);
            assert!(close(wide_sah_cost(&w, cost), 103.2 / 56.0));
        }
    }

    #[test]
    fn dp_merges_leaves_when_cheaper() {
        // two triangles with the same box (unit cube, area 6) under a root of the same box:
        // as two leaves (1.2·6 + 6 + 6) / 6 = 3.2, as one leaf of two triangles 2·6 / 6 = 2.
        let p = vec![
            Vec3::ZERO,
            Vec3::X,
            Vec3::new(0.0, 1.0, 1.0),
            Vec3::new(1.0, 1.0, 0.0),
            Vec3::Y,
            Vec3::new(1.0, 0.0, 1.0),
        ];
        let scene = Scene::new("pair", "<test>", p, vec![[0, 1, 2], [3, 4, 5]]).unwrap();
        let r: Vec<Reference> =
            (0..2).map(|t| Reference { tri: t, bounds: scene.triangle_bounds(t as usize) }).collect();
        let bvh = Bvh {
            nodes: vec![
                Node::inner(scene.bounds(), 1, 2),
                Node::leaf(r[0].bounds, 0, 1),
                Node::leaf(r[1].bounds, 1, 1),
            ],
            refs: r,
            info: BuildInfo::manual(&scene),
        };
        let cost = CostModel::default();
        assert!(close(wide_sah_cost(&greedy(&bvh, 4).unwrap(), cost), 3.2));
        let d = dp(&bvh, &CollapseParams::new(CollapseKind::Dp, 4)).unwrap();
        assert_eq!(d.nodes.len(), 1);
        d.validate(&scene).unwrap();
        assert!(close(wide_sah_cost(&d, cost), 2.0));
        let mut one = CollapseParams::new(CollapseKind::Dp, 4);
        one.max_leaf = 1;
        assert!(close(wide_sah_cost(&dp(&bvh, &one).unwrap(), cost), 3.2));
    }

    /// SAH_W written out independently: every wide node's area times its cost weight.
    fn brute_sah(w: &WideBvh, cost: CostModel) -> f64 {
        let a = |b: &Aabb| {
            let d = (b.max - b.min).as_dvec3();
            2.0 * (d.x * d.y + d.y * d.z + d.z * d.x)
        };
        let mut total = 0.0;
        for n in &w.nodes {
            total += match n.ref_range() {
                None => cost.c_inn * a(&n.bounds),
                Some(r) => {
                    let ids: std::collections::BTreeSet<u32> = w.refs[r].iter().map(|x| x.tri).collect();
                    cost.c_tri * ids.len() as f64 * a(&n.bounds)
                }
            };
        }
        total / a(&w.root().bounds)
    }

    /// EPO_W by brute force: for every wide node, the area of every fragment outside its
    /// subtree clipped to its box.
    fn brute_epo(w: &WideBvh, scene: &Scene, cost: CostModel) -> f64 {
        let mut total = 0.0;
        for n in &w.nodes {
            let mut inside = vec![false; w.refs.len()];
            let mut stack = vec![*n];
            let mut tris = std::collections::BTreeSet::new();
            while let Some(m) = stack.pop() {
                match m.ref_range() {
                    Some(r) => r.for_each(|i| inside[i] = true),
                    None => stack.extend(m.children().iter().map(|&c| w.nodes[c as usize])),
                }
            }
            if let Some(r) = n.ref_range() {
                tris.extend(w.refs[r].iter().map(|x| x.tri));
            }
            let weight = if n.is_leaf() { cost.c_tri * tris.len() as f64 } else { cost.c_inn };
            for (i, r) in w.refs.iter().enumerate() {
                if !inside[i] {
                    total += weight * fragment_polygon(scene, r).clip_to_box(&n.bounds).area();
                }
            }
        }
        total / scene.total_area()
    }

    #[test]
    fn sah_and_epo_match_brute_force() {
        let cost = CostModel::default();
        for (scene, builders) in [
            (random_soup(150, 0.3, 5), ["lbvh", "sweep_sah", "sbvh"]),
            (clustered(6, 25, 9), ["agglo", "streelet", "binned_sah"]),
        ] {
            for name in builders {
                let bvh = make_builder(name, &[]).unwrap().build(&scene).unwrap();
                for kind in [CollapseKind::Greedy, CollapseKind::Dp] {
                    for width in [4, 8] {
                        let w = collapse(&bvh, &CollapseParams::new(kind, width)).unwrap();
                        let what = format!("{name} {kind:?} {width}");
                        let m = wide_tree_metrics(&w, &scene, cost, None);
                        assert!(close(m.sah, brute_sah(&w, cost)), "{what}: {} vs {}", m.sah, brute_sah(&w, cost));
                        let e = brute_epo(&w, &scene, cost);
                        assert!((m.epo - e).abs() <= 1e-9 * e.max(1.0), "{what}: {} vs {e}", m.epo);
                        assert!(m.epo > 0.0, "{what}: overlapping soups have EPO");
                        assert!(close(m.sah, m.sah_inner + m.sah_leaf) && close(m.epo, m.epo_inner + m.epo_leaf));
                        assert_eq!(m.stats.nodes, w.nodes.len());
                        assert!(m.stats.mean_children > 2.0 && m.stats.mean_children <= width as f64, "{what}");
                    }
                }
            }
        }
    }

    #[test]
    fn two_wide_greedy_has_the_binary_metrics() {
        let cost = CostModel::default();
        let scene = clustered(5, 30, 2);
        for name in ["sweep_sah", "sbvh", "lbvh"] {
            let bvh = make_builder(name, &[]).unwrap().build(&scene).unwrap();
            let w = greedy(&bvh, 2).unwrap();
            let m = wide_tree_metrics(&w, &scene, cost, None);
            let e = end_point_overlap(&bvh, &scene, cost, None);
            assert!(close(m.sah, sah_cost(&bvh, cost)), "{name}");
            assert!((m.epo - e.total).abs() <= 1e-9 * e.total.max(1.0), "{name}: {} vs {}", m.epo, e.total);
            // with binarize, a 2-wide tree maps to itself: every node is a wide node
            let (b, is_wide) = binarize(&w);
            assert!(is_wide.iter().all(|&x| x) && b.nodes.len() == bvh.nodes.len());
        }
    }

    #[test]
    fn dp_is_never_worse_than_greedy_for_any_builder() {
        let cost = CostModel::default();
        let scenes = [
            bvhq_scenes::zoo::generate("scanned", 1500, 1).unwrap(),
            bvhq_scenes::zoo::generate("sizes", 1500, 2).unwrap(),
            bvhq_scenes::zoo::generate("hair", 1000, 3).unwrap(),
        ];
        for scene in &scenes {
            for entry in registry() {
                let bvh = make_builder(entry.name, &[]).unwrap().build(scene).unwrap();
                let binary = sah_cost(&bvh, cost);
                for width in [2, 4, 8] {
                    let g = wide_sah_cost(&greedy(&bvh, width).unwrap(), cost);
                    let d = wide_sah_cost(&dp(&bvh, &CollapseParams::new(CollapseKind::Dp, width)).unwrap(), cost);
                    let what = format!("{} {} width {width}: dp {d}, greedy {g}", scene.name, entry.name);
                    assert!(d <= g * (1.0 + 1e-12), "{what}");
                    assert!(g <= binary * (1.0 + 1e-12), "{what}: binary {binary}");
                    if width == 2 {
                        assert!(close(g, binary), "{what}: binary {binary}");
                    } else {
                        assert!(g < binary, "{what}: binary {binary}");
                    }
                }
            }
        }
    }
}
