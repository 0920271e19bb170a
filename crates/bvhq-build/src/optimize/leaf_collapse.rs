//! The SAH leaf collapse: the optimal cut of a fixed topology into variable-size leaves, as
//! used after LBVH-initialised optimisers and agglomerative clustering (Karras & Aila 2013
//! §4; the same pass as in NVIDIA's and atrbvh's code). Defaults C_inn = 1.2, C_tri = 1.0,
//! no leaf-size cap (or a cap, e.g. 8).
//!
//! Bottom-up: a leaf costs C_tri·A·T; an inner node costs
//! C(n) = min(C_inn·A + C(l) + C(r), C_tri·A·T(n)), and n is marked when the second term wins
//! (strictly, and only when T(n) ≤ cap). Top-down, every topmost marked subtree becomes one
//! leaf. T counts *distinct* triangle ids, as the SAH does; fragments of one triangle (split
//! references) that meet in a leaf stay separate references, so that a triangle's fragments
//! keep partitioning it (EPO relies on that; a union box could overlap the triangle's other
//! fragments), and the leaf size limit counts distinct triangles. Distinct counts
//! per subtree come from the classic "distinct colours in a subtree" trick (one −1 at the
//! lowest common ancestor of each pair of DFS-consecutive fragments of a triangle), so the
//! whole pass is O(N) plus O(depth) per duplicate reference.

use bvhq_core::{Aabb, Bvh, Node, NodeKind, Reference};

/// Per-node subtree data the collapse (and its callers' tests) need.
pub(crate) struct SubtreeCounts {
    /// Distinct triangle ids in each node's subtree.
    pub distinct: Vec<u32>,
    /// References in each node's subtree.
    pub refs: Vec<u32>,
}

/// Distinct triangle ids per subtree, for every node.
#[cfg(test)]
pub(crate) fn subtree_distinct_counts(bvh: &Bvh) -> SubtreeCounts {
    subtree_distinct_counts_in(bvh, &children_first_order(bvh))
}

/// An order of `bvh`'s nodes with every node after its children. The pass below computes each
/// node from its children alone, so any such order gives the same result; when every child
/// sits after its parent in memory (a depth-first layout, as most builders make) it is simply
/// the reverse of memory order, which needs no walk of the tree.
#[cfg(test)]
fn children_first_order(bvh: &Bvh) -> Vec<u32> {
    if parents_first(bvh) {
        (0..bvh.nodes.len() as u32).rev().collect()
    } else {
        bvh.bottom_up_order()
    }
}

/// Whether every child sits after its parent in memory (true of a depth-first layout).
fn parents_first(bvh: &Bvh) -> bool {
    bvh.nodes.iter().zip(0..bvh.nodes.len() as u32).all(|(node, i)| match node.kind {
        NodeKind::Inner { left, right } => left > i && right > i,
        NodeKind::Leaf { .. } => true,
    })
}

/// `subtree_distinct_counts` over a children-first `order` of the nodes.
fn subtree_distinct_counts_in(bvh: &Bvh, order: &[u32]) -> SubtreeCounts {
    let n = bvh.nodes.len();
    let tri_count = bvh.refs.iter().map(|r| r.tri as usize + 1).max().unwrap_or(0);
    let mut seen = vec![0u32; tri_count];
    let mut has_duplicates = false;
    for r in &bvh.refs {
        seen[r.tri as usize] += 1;
        has_duplicates |= seen[r.tri as usize] > 1;
    }
    // minus[n]: the number of DFS-consecutive same-triangle reference pairs whose lowest
    // common ancestor is n.
    let mut minus = vec![0u32; n];
    if has_duplicates {
        let parents = bvh.parents();
        let depths = bvh.depths();
        // references in DFS (pre-order) leaf order, with their leaf
        let mut dfs_refs: Vec<(u32, u32)> = Vec::with_capacity(bvh.refs.len()); // (tri, leaf)
        let mut stack = vec![0u32];
        while let Some(i) = stack.pop() {
            let node = &bvh.nodes[i as usize];
            match node.kind {
                NodeKind::Inner { left, right } => {
                    stack.push(right);
                    stack.push(left);
                }
                NodeKind::Leaf { .. } => {
                    dfs_refs.extend(bvh.leaf_refs(node).iter().map(|r| (r.tri, i)));
                }
            }
        }
        // stable sort by triangle keeps each triangle's references in DFS order
        dfs_refs.sort_by_key(|&(tri, _)| tri);
        for w in dfs_refs.windows(2) {
            if w[0].0 == w[1].0 {
                let (mut a, mut b) = (w[0].1, w[1].1);
                while depths[a as usize] > depths[b as usize] {
                    a = parents[a as usize];
                }
                while depths[b as usize] > depths[a as usize] {
                    b = parents[b as usize];
                }
                while a != b {
                    a = parents[a as usize];
                    b = parents[b as usize];
                }
                minus[a as usize] += 1;
            }
        }
    }
    // distinct(n) = references(n) − Σ_{m in subtree(n)} minus[m]
    let mut refs_in = vec![0u32; n];
    let mut minus_in = vec![0u32; n];
    for &i in order {
        let i = i as usize;
        let (r, m) = match bvh.nodes[i].kind {
            NodeKind::Inner { left, right } => {
                (refs_in[left as usize] + refs_in[right as usize], minus_in[left as usize] + minus_in[right as usize])
            }
            NodeKind::Leaf { count, .. } => (count, 0),
        };
        refs_in[i] = r;
        minus_in[i] = m + minus[i];
    }
    let distinct = refs_in.iter().zip(&minus_in).map(|(&r, &m)| r - m).collect();
    SubtreeCounts { distinct, refs: refs_in }
}

/// Replaces the topmost subtrees whose SAH is lower as a single leaf by that leaf: the optimal
/// cut of `bvh`'s topology for the SAH with costs `c_inn`, `c_tri`, with leaves of at most
/// `max_leaf` distinct triangles when capped.
///
/// The result is in depth-first order, fragments of a triangle that meet in a leaf are kept as
/// they are (T counts them once), and `info` is `bvh.info` with
/// `max_leaf_size` set to the cap (`None` when uncapped). A leaf of the input that already
/// exceeds the cap cannot be split here: it is kept, and `max_leaf_size` is raised to its size.
pub fn collapse_leaves(bvh: &Bvh, c_inn: f64, c_tri: f64, max_leaf: Option<u32>) -> Bvh {
    if parents_first(bvh) {
        collapse_parents_first(bvh, c_inn, c_tri, max_leaf)
    } else {
        // the same topology and leaf order, so the same result
        let mut copy = bvh.clone();
        copy.reorder_depth_first();
        collapse_parents_first(&copy, c_inn, c_tri, max_leaf)
    }
}

/// Where a node of the input ends up in the collapse's output.
#[derive(Clone, Copy, PartialEq)]
enum Fate {
    /// Not reached from the root.
    Unreached,
    /// Written to the output: a kept inner node, or a leaf (a leaf of the input, or a collapsed
    /// subtree's root).
    Written,
    /// Below a collapsed node: only its references are written.
    Below,
}

/// [`collapse_leaves`] of a tree whose children sit after their parents. Instead of a walk of
/// the tree (a cache miss per node where the layout is not depth-first), two passes over the
/// nodes: bottom-up (reverse memory order) the costs, the decisions and each subtree's output
/// size; top-down (memory order) each node's pre-order position in the output and the offset
/// of its references, so that the output is written straight to its place.
fn collapse_parents_first(bvh: &Bvh, c_inn: f64, c_tri: f64, max_leaf: Option<u32>) -> Bvh {
    let n = bvh.nodes.len();
    let order: Vec<u32> = (0..n as u32).rev().collect();
    let counts = subtree_distinct_counts_in(bvh, &order);
    drop(order);
    let mut cost = vec![0.0f64; n];
    let mut collapse = vec![false; n];
    // nodes of the output under each node (a leaf or a collapsed node: 1)
    let mut out_size = vec![1u32; n];
    for i in (0..n).rev() {
        let node = &bvh.nodes[i];
        let area = node.bounds.surface_area_f64();
        let leaf_cost = c_tri * area * counts.distinct[i] as f64;
        match node.kind {
            NodeKind::Leaf { .. } => cost[i] = leaf_cost,
            NodeKind::Inner { left, right } => {
                let (l, r) = (left as usize, right as usize);
                let inner_cost = c_inn * area + cost[l] + cost[r];
                let allowed = max_leaf.is_none_or(|cap| counts.distinct[i] <= cap);
                if allowed && leaf_cost < inner_cost {
                    collapse[i] = true;
                    cost[i] = leaf_cost;
                } else {
                    cost[i] = inner_cost;
                    out_size[i] = 1 + out_size[l] + out_size[r];
                }
            }
        }
    }
    drop(cost);

    // Top-down: pre-order positions (left subtree first) and reference offsets (the leaves'
    // references in depth-first order), each from the parent's.
    let mut nodes = vec![Node::leaf(Aabb::EMPTY, 0, 0); out_size[0] as usize];
    let mut refs = vec![Reference { tri: 0, bounds: Aabb::EMPTY }; counts.refs[0] as usize];
    let mut fate = vec![Fate::Unreached; n];
    let mut pos = vec![0u32; n];
    let mut first_ref = vec![0u32; n];
    fate[0] = Fate::Written;
    let mut largest_leaf = 0u32;
    for i in 0..n {
        let node = &bvh.nodes[i];
        match (fate[i], node.kind) {
            (Fate::Unreached, _) => continue,
            (Fate::Written, NodeKind::Inner { left, right }) if !collapse[i] => {
                let (l, r) = (left as usize, right as usize);
                nodes[pos[i] as usize] = Node::inner(node.bounds, pos[i] + 1, pos[i] + 1 + out_size[l]);
                (pos[l], pos[r]) = (pos[i] + 1, pos[i] + 1 + out_size[l]);
                (fate[l], fate[r]) = (Fate::Written, Fate::Written);
            }
            (Fate::Written, _) => {
                nodes[pos[i] as usize] = Node::leaf(node.bounds, first_ref[i], counts.refs[i]);
                largest_leaf = largest_leaf.max(counts.distinct[i]);
            }
            (Fate::Below, _) => {}
        }
        match node.kind {
            NodeKind::Inner { left, right } => {
                let (l, r) = (left as usize, right as usize);
                (first_ref[l], first_ref[r]) = (first_ref[i], first_ref[i] + counts.refs[l]);
                if fate[i] == Fate::Below || collapse[i] {
                    (fate[l], fate[r]) = (Fate::Below, Fate::Below);
                }
            }
            NodeKind::Leaf { .. } => {
                let at = first_ref[i] as usize;
                let own = bvh.leaf_refs(node);
                refs[at..at + own.len()].copy_from_slice(own);
            }
        }
    }
    let mut info = bvh.info.clone();
    info.max_leaf_size = max_leaf.map(|cap| cap.max(largest_leaf));
    Bvh { nodes, refs, info }
}

/// The unnormalised SAH sum C_inn·ΣA_inner + C_tri·Σ T_l·A_l (T = distinct ids), in f64: the
/// quantity the collapse minimises, for tests and for optimisers that compare trees.
pub fn sah_sum(bvh: &Bvh, c_inn: f64, c_tri: f64) -> f64 {
    let mut sum = 0.0;
    let mut ids: Vec<u32> = Vec::new();
    for node in &bvh.nodes {
        let area = node.bounds.surface_area_f64();
        match node.kind {
            NodeKind::Inner { .. } => sum += c_inn * area,
            NodeKind::Leaf { .. } => {
                ids.clear();
                ids.extend(bvh.leaf_refs(node).iter().map(|r| r.tri));
                ids.sort_unstable();
                ids.dedup();
                sum += c_tri * area * ids.len() as f64;
            }
        }
    }
    sum
}

/// The root-area-normalised SAH (0 … ∞; a zero-area root gives C_tri·references).
pub fn sah(bvh: &Bvh, c_inn: f64, c_tri: f64) -> f64 {
    let root_area = bvh.root().bounds.surface_area_f64();
    if root_area <= 0.0 {
        return c_tri * bvh.refs.len() as f64;
    }
    sah_sum(bvh, c_inn, c_tri) / root_area
}

/// Union of the boxes of a slice of references.
#[allow(dead_code)]
pub(crate) fn refs_bounds(refs: &[Reference]) -> Aabb {
    let mut b = Aabb::EMPTY;
    for r in refs {
        b.grow_aabb(&r.bounds);
    }
    b
}

#[cfg(test)]
mod tests {
    use super::*;
    use bvhq_core::{BuildInfo, Scene, Vec3};

    /// Unit triangles in a row on the x axis, `gap` apart; a balanced tree over one reference
    /// per entry of `ref_tris` (repeated ids are split references: each gets half of its
    /// triangle's box, alternating halves).
    fn row_tree(ref_tris: &[u32], gap: f32) -> (Scene, Bvh) {
        let k = *ref_tris.iter().max().unwrap() as usize + 1;
        let mut p = Vec::new();
        let mut idx = Vec::new();
        for t in 0..k {
            let x = t as f32 * gap;
            let v = p.len() as u32;
            p.extend([Vec3::new(x, 0.0, 0.0), Vec3::new(x + 1.0, 0.0, 0.0), Vec3::new(x, 1.0, 1.0)]);
            idx.push([v, v + 1, v + 2]);
        }
        let scene = Scene::new("row", "test:row", p, idx).unwrap();
        let mut uses = vec![0usize; k];
        let refs: Vec<Reference> = ref_tris
            .iter()
            .map(|&tri| {
                let mut bounds = scene.triangle_bounds(tri as usize);
                if ref_tris.iter().filter(|&&t| t == tri).count() > 1 {
                    let mid = bounds.center().x;
                    if uses[tri as usize].is_multiple_of(2) {
                        bounds.max.x = mid;
                    } else {
                        bounds.min.x = mid;
                    }
                }
                uses[tri as usize] += 1;
                Reference { tri, bounds }
            })
            .collect();
        let mut nodes = Vec::new();
        fn build(nodes: &mut Vec<Node>, lo: usize, hi: usize) -> u32 {
            let me = nodes.len();
            nodes.push(Node::leaf(Aabb::EMPTY, lo as u32, (hi - lo) as u32));
            if hi - lo > 1 {
                let mid = (lo + hi) / 2;
                let l = build(nodes, lo, mid);
                let r = build(nodes, mid, hi);
                nodes[me] = Node::inner(Aabb::EMPTY, l, r);
            }
            me as u32
        }
        build(&mut nodes, 0, ref_tris.len());
        let mut info = BuildInfo::manual(&scene);
        info.splits_references = true;
        let mut bvh = Bvh { nodes, refs, info };
        bvh.refit();
        (scene, bvh)
    }

    #[test]
    fn touching_triangles_collapse_and_far_ones_do_not() {
        // gap 0: identical boxes, one leaf of 4 costs 4A, the tree 3·1.2A + 4A
        let (scene, bvh) = row_tree(&[0, 1, 2, 3], 0.0);
        let c = collapse_leaves(&bvh, 1.2, 1.0, None);
        c.validate(&scene).unwrap();
        assert_eq!(c.nodes.len(), 1);
        assert_eq!(c.info.max_leaf_size, None);
        let (scene, bvh) = row_tree(&[0, 1, 2, 3], 100.0);
        let c = collapse_leaves(&bvh, 1.2, 1.0, None);
        c.validate(&scene).unwrap();
        assert_eq!(c.nodes.len(), 7);
        // a cap of 2 forbids the 4-leaf
        let (scene, bvh) = row_tree(&[0, 1, 2, 3], 0.0);
        let c = collapse_leaves(&bvh, 1.2, 1.0, Some(2));
        c.validate(&scene).unwrap();
        assert_eq!(c.nodes.len(), 3);
        assert_eq!(c.info.max_leaf_size, Some(2));
    }

    #[test]
    fn fragments_of_one_triangle_stay_separate_and_count_once() {
        // refs 0 and 1 are the two halves of triangle 0; triangles 1 and 2 are far away
        let (scene, bvh) = row_tree(&[0, 0, 1, 2], 100.0);
        let counts = subtree_distinct_counts(&bvh);
        assert_eq!(counts.distinct[0], 3);
        assert_eq!(counts.distinct[1], 1);
        let c = collapse_leaves(&bvh, 1.2, 1.0, None);
        c.validate(&scene).unwrap();
        // the two halves meet in one leaf and stay two references, counted once by the SAH
        assert_eq!(c.refs.len(), 4);
        assert!(sah_sum(&c, 1.2, 1.0) < sah_sum(&bvh, 1.2, 1.0));
        // halves in different leaves stay two references (cheap inner nodes: no collapse)
        let (scene, bvh) = row_tree(&[0, 1, 2, 0], 100.0);
        let c = collapse_leaves(&bvh, 0.01, 1.0, None);
        c.validate(&scene).unwrap();
        assert_eq!(subtree_distinct_counts(&bvh).distinct[0], 3);
        assert_eq!(c.refs.len(), 4);
    }

    /// The collapse written out by recursion: distinct ids per subtree by sorting, the cost and
    /// the decision of each node from its children's, and the output in pre-order.
    fn collapse_by_recursion(bvh: &Bvh, c_inn: f64, c_tri: f64, cap: Option<u32>) -> (Vec<Node>, Vec<Reference>) {
        fn refs_under(bvh: &Bvh, i: u32, out: &mut Vec<Reference>) {
            match bvh.nodes[i as usize].kind {
                NodeKind::Inner { left, right } => {
                    refs_under(bvh, left, out);
                    refs_under(bvh, right, out);
                }
                NodeKind::Leaf { .. } => out.extend_from_slice(bvh.leaf_refs(&bvh.nodes[i as usize])),
            }
        }
        fn distinct(bvh: &Bvh, i: u32) -> u32 {
            let mut refs = Vec::new();
            refs_under(bvh, i, &mut refs);
            let mut ids: Vec<u32> = refs.iter().map(|r| r.tri).collect();
            ids.sort_unstable();
            ids.dedup();
            ids.len() as u32
        }
        // (cost, collapsed) of every node, by recursion
        fn cost(bvh: &Bvh, i: u32, k: (f64, f64, Option<u32>), collapsed: &mut Vec<bool>) -> f64 {
            let node = &bvh.nodes[i as usize];
            let area = node.bounds.surface_area_f64();
            let t = distinct(bvh, i);
            let leaf = k.1 * area * t as f64;
            match node.kind {
                NodeKind::Leaf { .. } => leaf,
                NodeKind::Inner { left, right } => {
                    let inner = k.0 * area + cost(bvh, left, k, collapsed) + cost(bvh, right, k, collapsed);
                    if k.2.is_none_or(|c| t <= c) && leaf < inner {
                        collapsed[i as usize] = true;
                        leaf
                    } else {
                        inner
                    }
                }
            }
        }
        fn emit(bvh: &Bvh, i: u32, collapsed: &[bool], nodes: &mut Vec<Node>, refs: &mut Vec<Reference>) -> u32 {
            let node = bvh.nodes[i as usize];
            let me = nodes.len() as u32;
            match node.kind {
                NodeKind::Inner { left, right } if !collapsed[i as usize] => {
                    nodes.push(node);
                    let l = emit(bvh, left, collapsed, nodes, refs);
                    let r = emit(bvh, right, collapsed, nodes, refs);
                    nodes[me as usize] = Node::inner(node.bounds, l, r);
                }
                _ => {
                    let first = refs.len() as u32;
                    refs_under(bvh, i, refs);
                    nodes.push(Node::leaf(node.bounds, first, refs.len() as u32 - first));
                }
            }
            me
        }
        let mut collapsed = vec![false; bvh.nodes.len()];
        cost(bvh, 0, (c_inn, c_tri, cap), &mut collapsed);
        let (mut nodes, mut refs) = (Vec::new(), Vec::new());
        emit(bvh, 0, &collapsed, &mut nodes, &mut refs);
        (nodes, refs)
    }

    /// `bvh` with its nodes in a random memory order (the root stays first).
    fn shuffled(bvh: &Bvh, seed: u64) -> Bvh {
        let n = bvh.nodes.len();
        let mut rng = bvhq_core::rng::Rng::new(seed);
        let mut new_index: Vec<u32> = (0..n as u32).collect();
        for i in (2..n).rev() {
            let j = 1 + (rng.next_u64() % i as u64) as usize;
            new_index.swap(i, j);
        }
        let mut nodes = vec![Node::leaf(Aabb::EMPTY, 0, 0); n];
        for (old, node) in bvh.nodes.iter().enumerate() {
            nodes[new_index[old] as usize] = match node.kind {
                NodeKind::Inner { left, right } => {
                    Node::inner(node.bounds, new_index[left as usize], new_index[right as usize])
                }
                NodeKind::Leaf { .. } => *node,
            };
        }
        Bvh { nodes, refs: bvh.refs.clone(), info: bvh.info.clone() }
    }

    #[test]
    fn the_collapse_equals_the_recursive_definition_on_every_layout() {
        use bvhq_core::testing::{clustered, random_soup};
        let scenes = [random_soup(700, 0.05, 5), clustered(30, 20, 7)];
        let mut trees = Vec::new();
        for scene in &scenes {
            for builder in ["lbvh", "sbvh", "binned_sah"] {
                let one_per_leaf: Vec<(String, String)> =
                    if builder == "lbvh" { vec![] } else { vec![("max_leaf_size".into(), "1".into())] };
                let b = crate::make_builder(builder, &one_per_leaf).expect("a builder");
                trees.push((builder, b.build(scene).expect("a tree")));
            }
        }
        let mut checked_both_layouts = [false; 2];
        for (k, (builder, tree)) in trees.iter().enumerate() {
            for t in [tree.clone(), shuffled(tree, k as u64)] {
                checked_both_layouts[parents_first(&t) as usize] = true;
                for (c_inn, cap) in [(1.2, None), (1.2, Some(4)), (0.3, Some(2)), (8.0, None)] {
                    let (nodes, refs) = collapse_by_recursion(&t, c_inn, 1.0, cap);
                    let c = collapse_leaves(&t, c_inn, 1.0, cap);
                    assert_eq!(c.nodes, nodes, "{builder} c_inn {c_inn} cap {cap:?}");
                    assert_eq!(c.refs, refs, "{builder} c_inn {c_inn} cap {cap:?}");
                }
            }
        }
        assert_eq!(checked_both_layouts, [true, true], "both the walk-free pass and the reordering ran");
    }
}
