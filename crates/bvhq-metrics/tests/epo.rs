//! EPO (end-point overlap, Aila, Karras & Laine 2013, Eq. 3) and the clipping kernel under it:
//! hand-worked clip areas, a brute-force O(nodes × triangles) reference on every registered
//! builder and on hand-built trees (with and without split references), zero EPO on a cleanly
//! split tree, invariance under translation, uniform scale and node order, fragment
//! partitions, and the Monte Carlo estimator within 4 standard errors of the exact value.

use bvhq_core::rng::Rng;
use bvhq_core::testing::{awkward_soup, clustered, icosphere, random_soup};
use bvhq_core::{Aabb, BuildInfo, Bvh, Node, NodeKind, Reference, Scene, Vec3};
use bvhq_metrics::clip::{clip_triangle_to_box, triangle_box_area, ConvexPolygon};
use bvhq_metrics::epo::{
    end_point_overlap, end_point_overlap_monte_carlo, epo_per_node, fragment_area, fragments_partition,
    node_overlap_areas, EpoResult, MonteCarloParams,
};
use bvhq_metrics::sah::distinct_triangles;
use bvhq_metrics::{tree_metrics, CostModel};
use proptest::prelude::*;

const COST: CostModel = CostModel { c_inn: 1.2, c_tri: 1.0 };

fn close(a: f64, b: f64, rel: f64) -> bool {
    (a - b).abs() <= rel * a.abs().max(b.abs()).max(1e-12)
}

fn v(x: f32, y: f32, z: f32) -> Vec3 {
    Vec3::new(x, y, z)
}

fn bx(min: Vec3, max: Vec3) -> Aabb {
    Aabb::new(min, max)
}

// ---------------------------------------------------------------------------------------------
// Hand-built trees
// ---------------------------------------------------------------------------------------------

/// Top-down median split of reference centroids on the largest centroid axis, leaves of at
/// most `max_leaf` references. Nodes in pre-order, root 0.
fn median_tree(scene: &Scene, refs: Vec<Reference>, max_leaf: usize, splits: bool) -> Bvh {
    fn rec(refs: &mut [Reference], first: u32, max_leaf: usize, nodes: &mut Vec<Node>) -> u32 {
        let mut b = Aabb::EMPTY;
        let mut cb = Aabb::EMPTY;
        for r in refs.iter() {
            b.grow_aabb(&r.bounds);
            cb.grow(r.bounds.center());
        }
        let me = nodes.len() as u32;
        if refs.len() <= max_leaf {
            nodes.push(Node::leaf(b, first, refs.len() as u32));
            return me;
        }
        nodes.push(Node::leaf(b, 0, 0)); // placeholder
        let axis = cb.largest_axis();
        refs.sort_by(|a, c| a.bounds.center()[axis].total_cmp(&c.bounds.center()[axis]).then(a.tri.cmp(&c.tri)));
        let mid = refs.len() / 2;
        let (l, r) = refs.split_at_mut(mid);
        let li = rec(l, first, max_leaf, nodes);
        let ri = rec(r, first + mid as u32, max_leaf, nodes);
        nodes[me as usize] = Node::inner(b, li, ri);
        me
    }
    let mut refs = refs;
    let mut nodes = Vec::new();
    rec(&mut refs, 0, max_leaf, &mut nodes);
    let mut info = BuildInfo::manual(scene);
    info.splits_references = splits;
    Bvh { nodes, refs, info }
}

/// A tree of random topology over shuffled references (lots of overlap): random split points.
fn random_tree(scene: &Scene, seed: u64) -> Bvh {
    fn rec(refs: &mut [Reference], first: u32, rng: &mut Rng, nodes: &mut Vec<Node>) -> u32 {
        let mut b = Aabb::EMPTY;
        for r in refs.iter() {
            b.grow_aabb(&r.bounds);
        }
        let me = nodes.len() as u32;
        if refs.len() <= 2 && (refs.len() == 1 || rng.below(2) == 0) {
            nodes.push(Node::leaf(b, first, refs.len() as u32));
            return me;
        }
        nodes.push(Node::leaf(b, 0, 0));
        let mid = 1 + rng.below(refs.len() as u64 - 1) as usize;
        let (l, r) = refs.split_at_mut(mid);
        let li = rec(l, first, rng, nodes);
        let ri = rec(r, first + mid as u32, rng, nodes);
        nodes[me as usize] = Node::inner(b, li, ri);
        me
    }
    let mut rng = Rng::new(seed);
    let mut refs = whole_refs(scene);
    for i in (1..refs.len()).rev() {
        refs.swap(i, rng.below(i as u64 + 1) as usize);
    }
    let mut nodes = Vec::new();
    rec(&mut refs, 0, &mut rng, &mut nodes);
    Bvh { nodes, refs, info: BuildInfo::manual(scene) }
}

fn whole_refs(scene: &Scene) -> Vec<Reference> {
    (0..scene.triangle_count()).map(|t| Reference { tri: t as u32, bounds: scene.triangle_bounds(t) }).collect()
}

/// Smallest f32 ≥ x and largest f32 ≤ x.
fn up(x: f64) -> f32 {
    let f = x as f32;
    if (f as f64) < x {
        f.next_up()
    } else {
        f
    }
}
fn down(x: f64) -> f32 {
    let f = x as f32;
    if (f as f64) > x {
        f.next_down()
    } else {
        f
    }
}

/// Conservative f32 box of a clipped polygon, trimmed to `clip` and to the triangle's box.
fn polygon_box(poly: &ConvexPolygon, clip: &Aabb, tri_box: &Aabb) -> Aabb {
    let mut b = Aabb::EMPTY;
    for p in poly.vertices() {
        b.grow(v(down(p.x), down(p.y), down(p.z)));
        b.grow(v(up(p.x), up(p.y), up(p.z)));
    }
    b.intersection(clip).intersection(tri_box)
}

/// References of `scene` with every triangle split by the planes x = `px` and y = `py`
/// (as a splitting builder would): each piece is a reference with the conservative box of its
/// clipped polygon, trimmed to its cell, so a triangle's pieces meet only on the planes.
fn split_refs(scene: &Scene, px: f32, py: f32) -> Vec<Reference> {
    const BIG: f32 = 1e30;
    let cells = [
        bx(v(-BIG, -BIG, -BIG), v(px, py, BIG)),
        bx(v(px, -BIG, -BIG), v(BIG, py, BIG)),
        bx(v(-BIG, py, -BIG), v(px, BIG, BIG)),
        bx(v(px, py, -BIG), v(BIG, BIG, BIG)),
    ];
    let mut refs = Vec::new();
    for t in 0..scene.triangle_count() {
        let tri = scene.triangle(t);
        let tb = scene.triangle_bounds(t);
        let mut pieces = Vec::new();
        for c in &cells {
            let poly = clip_triangle_to_box(&tri, c);
            if poly.area() > 0.0 {
                pieces.push(Reference { tri: t as u32, bounds: polygon_box(&poly, c, &tb) });
            }
        }
        if pieces.is_empty() {
            pieces.push(Reference { tri: t as u32, bounds: tb }); // degenerate triangle: keep whole
        }
        refs.extend(pieces);
    }
    refs
}

fn split_tree(scene: &Scene, px: f32, py: f32, max_leaf: usize) -> Bvh {
    median_tree(scene, split_refs(scene, px, py), max_leaf, true)
}

/// Renumbers the nodes by a random permutation (root stays 0), swaps children at random, and
/// moves leaves' reference ranges to a random order with their references shuffled.
/// Returns the tree and the new index of every old node.
fn permute_tree(bvh: &Bvh, seed: u64) -> (Bvh, Vec<u32>) {
    let mut rng = Rng::new(seed);
    let n = bvh.nodes.len();
    let mut order: Vec<u32> = (1..n as u32).collect();
    for i in (1..order.len()).rev() {
        order.swap(i, rng.below(i as u64 + 1) as usize);
    }
    let mut new_of_old = vec![0u32; n];
    for (k, &old) in order.iter().enumerate() {
        new_of_old[old as usize] = k as u32 + 1;
    }
    let mut leaves: Vec<usize> = (0..n).filter(|&i| bvh.nodes[i].is_leaf()).collect();
    for i in (1..leaves.len()).rev() {
        leaves.swap(i, rng.below(i as u64 + 1) as usize);
    }
    let mut refs = Vec::with_capacity(bvh.refs.len());
    let mut new_range = vec![(0u32, 0u32); n];
    for &l in &leaves {
        let mut rs = bvh.leaf_refs(&bvh.nodes[l]).to_vec();
        for i in (1..rs.len()).rev() {
            rs.swap(i, rng.below(i as u64 + 1) as usize);
        }
        new_range[l] = (refs.len() as u32, rs.len() as u32);
        refs.extend(rs);
    }
    let mut nodes = vec![Node::leaf(Aabb::EMPTY, 0, 0); n];
    for (old, node) in bvh.nodes.iter().enumerate() {
        let new = new_of_old[old] as usize;
        nodes[new] = match node.kind {
            NodeKind::Inner { left, right } => {
                let (a, b) = (new_of_old[left as usize], new_of_old[right as usize]);
                if rng.below(2) == 0 {
                    Node::inner(node.bounds, a, b)
                } else {
                    Node::inner(node.bounds, b, a)
                }
            }
            NodeKind::Leaf { .. } => Node::leaf(node.bounds, new_range[old].0, new_range[old].1),
        };
    }
    (Bvh { nodes, refs, info: bvh.info.clone() }, new_of_old)
}

/// The same tree over a transformed scene: positions p·s + o, every reference box recomputed
/// (clipped fragments keep their cell: box·s + o, trimmed to the new triangle box), then refit.
fn transformed(scene: &Scene, bvh: &Bvh, s: f32, o: Vec3) -> (Scene, Bvh) {
    let pos = scene.positions.iter().map(|&p| p * s + o).collect();
    let sc = Scene::new("t", "<test>", pos, scene.indices.clone()).unwrap();
    let mut t = bvh.clone();
    for r in &mut t.refs {
        let tb = sc.triangle_bounds(r.tri as usize);
        let moved = bx(r.bounds.min * s + o, r.bounds.max * s + o);
        r.bounds = if bvh.info.splits_references { moved.intersection(&tb) } else { tb };
    }
    t.refit();
    t.info = BuildInfo { scene_hash: sc.hash().to_string(), ..t.info };
    (sc, t)
}

// ---------------------------------------------------------------------------------------------
// Brute force: every node box against every triangle, minus the node's own subtree
// ---------------------------------------------------------------------------------------------

struct Brute {
    result: EpoResult,
    foreign: Vec<f64>,
}

fn brute_force(bvh: &Bvh, scene: &Scene, cost: CostModel) -> Brute {
    let a_s: f64 = (0..scene.triangle_count()).map(|t| scene.triangle_area(t)).sum();
    let mut foreign = vec![0.0; bvh.nodes.len()];
    let (mut inner, mut leaf, mut e2i, mut e2l) = (0.0, 0.0, 0.0, 0.0);
    for (i, n) in bvh.nodes.iter().enumerate() {
        // A(S ∩ box(n)) over whole triangles
        let in_box: f64 = (0..scene.triangle_count()).map(|t| triangle_box_area(&scene.triangle(t), &n.bounds)).sum();
        // A(Q(n)): the fragments of n's subtree
        let mut own = 0.0;
        let mut stack = vec![i as u32];
        while let Some(m) = stack.pop() {
            let node = &bvh.nodes[m as usize];
            match node.kind {
                NodeKind::Inner { left, right } => stack.extend([left, right]),
                NodeKind::Leaf { .. } => {
                    for r in bvh.leaf_refs(node) {
                        own += clip_triangle_to_box(&scene.triangle(r.tri as usize), &r.bounds).area();
                    }
                }
            }
        }
        foreign[i] = in_box - own;
        let c = match n.kind {
            NodeKind::Inner { .. } => cost.c_inn,
            NodeKind::Leaf { first, count } => cost.c_tri * distinct_triangles(bvh, first, count) as f64,
        };
        if n.is_leaf() {
            leaf += c * foreign[i];
            e2l += c * in_box;
        } else {
            inner += c * foreign[i];
            e2i += c * in_box;
        }
    }
    let result = EpoResult {
        cost,
        total: (inner + leaf) / a_s,
        inner: inner / a_s,
        leaf: leaf / a_s,
        eq2_total: (e2i + e2l) / a_s,
        eq2_inner: e2i / a_s,
        eq2_leaf: e2l / a_s,
        scene_area: a_s,
        fragment_area_excess: 0.0,
    };
    Brute { result, foreign }
}

/// Compares the fast EPO with the brute force, per node and in total.
fn check_against_brute_force(what: &str, bvh: &Bvh, scene: &Scene) {
    bvh.validate(scene).unwrap_or_else(|e| panic!("{what}: invalid tree: {e}"));
    let part = fragments_partition(bvh, scene);
    assert!(part.holds(1e-6), "{what}: fragments do not partition their triangles: {part:?}");
    let fast = end_point_overlap(bvh, scene, COST, None);
    let brute = brute_force(bvh, scene, COST);
    let areas = node_overlap_areas(bvh, scene, None);
    let a_s = fast.scene_area;
    for (i, (f, b)) in areas.foreign.iter().zip(&brute.foreign).enumerate() {
        assert!((f - b).abs() <= 1e-9 * a_s, "{what}: node {i}: foreign area {f} vs brute force {b}");
    }
    let b = &brute.result;
    for (name, x, y) in [
        ("total", fast.total, b.total),
        ("inner", fast.inner, b.inner),
        ("leaf", fast.leaf, b.leaf),
        ("eq2", fast.eq2_total, b.eq2_total),
        ("eq2_inner", fast.eq2_inner, b.eq2_inner),
        ("eq2_leaf", fast.eq2_leaf, b.eq2_leaf),
    ] {
        assert!((x - y).abs() <= 1e-9 * y.abs().max(1.0), "{what}: {name}: fast {x} vs brute force {y}");
    }
    assert!(close(fast.total, fast.inner + fast.leaf, 1e-12));
    assert!(fast.eq2_total >= fast.total);
    assert!(fast.fragment_area_excess.abs() <= 1e-6 * a_s, "{what}: {}", fast.fragment_area_excess);
}

fn small_scenes() -> Vec<Scene> {
    vec![random_soup(60, 0.25, 1), random_soup(40, 0.6, 2), awkward_soup(24, 3), icosphere(1), clustered(3, 6, 4)]
}

// ---------------------------------------------------------------------------------------------
// Clipping: hand-worked areas
// ---------------------------------------------------------------------------------------------

#[test]
fn clip_hand_worked_cases() {
    let unit = bx(Vec3::ZERO, Vec3::ONE);
    let t = [v(0.0, 0.0, 0.0), v(2.0, 0.0, 0.0), v(0.0, 2.0, 0.0)]; // area 2, in z = 0
                                                                    // inside
    assert_eq!(triangle_box_area(&t, &bx(v(-1.0, -1.0, -1.0), v(3.0, 3.0, 1.0))), 2.0);
    // outside (beside it, and above its plane)
    assert_eq!(triangle_box_area(&t, &bx(v(3.0, 0.0, -1.0), v(4.0, 1.0, 1.0))), 0.0);
    assert_eq!(triangle_box_area(&t, &bx(v(0.0, 0.0, 0.5), v(1.0, 1.0, 1.0))), 0.0);
    // near the hypotenuse but outside it: the box [1.5,2]×[1.5,2] misses x + y ≤ 2
    assert_eq!(triangle_box_area(&t, &bx(v(1.5, 1.5, -1.0), v(2.0, 2.0, 1.0))), 0.0);
    // straddling one edge: x ≤ 1 removes the corner triangle (1,0),(2,0),(1,1) of area 0.5
    let a = triangle_box_area(&t, &bx(v(-1.0, -1.0, -1.0), v(1.0, 3.0, 1.0)));
    assert!((a - 1.5).abs() < 1e-15, "{a}");
    // a box corner inside the triangle: x ≥ 0.5, y ≥ 0.5, x + y ≤ 2 is a triangle of legs 1
    let a = triangle_box_area(&t, &bx(v(0.5, 0.5, -1.0), v(5.0, 5.0, 1.0)));
    assert!((a - 0.5).abs() < 1e-15, "{a}");
    // the triangle's corner in the box: [−1,1]² keeps the unit square
    let a = triangle_box_area(&t, &bx(v(-1.0, -1.0, -1.0), v(1.0, 1.0, 1.0)));
    assert!((a - 1.0).abs() < 1e-15, "{a}");
    // lying in a box face (closed boxes): in the face z = 0 of [0,1]³, the unit square again
    assert!((triangle_box_area(&t, &unit) - 1.0).abs() < 1e-15);
    // ... and in the face z = 1 of the box below: counted in both boxes sharing the face
    let t1 = [v(0.0, 0.0, 1.0), v(1.0, 0.0, 1.0), v(0.0, 1.0, 1.0)];
    assert_eq!(triangle_box_area(&t1, &unit), 0.5);
    assert_eq!(triangle_box_area(&t1, &bx(v(0.0, 0.0, 1.0), v(1.0, 1.0, 2.0))), 0.5);
    // just above the face: nothing
    let above = [v(0.0, 0.0, 1.0 + 1e-6), v(1.0, 0.0, 1.0 + 1e-6), v(0.0, 1.0, 1.0 + 1e-6)];
    assert_eq!(triangle_box_area(&above, &unit), 0.0);
    // in a flat box (zero thickness), as planar scenes give
    assert!((triangle_box_area(&t, &bx(v(0.0, 0.0, 0.0), v(1.0, 1.0, 0.0))) - 1.0).abs() < 1e-15);
    // degenerate: collinear and point triangles, and an empty box
    let line = [v(0.0, 0.0, 0.0), v(0.5, 0.5, 0.5), v(1.0, 1.0, 1.0)];
    assert_eq!(triangle_box_area(&line, &unit), 0.0);
    assert_eq!(triangle_box_area(&[v(0.5, 0.5, 0.5); 3], &unit), 0.0);
    assert_eq!(triangle_box_area(&t, &Aabb::EMPTY), 0.0);
    // larger than the box: a tilted triangle in the plane z = x covering the box's slice,
    // a unit square sheared by 45°: area √2
    let big = [v(-10.0, -10.0, -10.0), v(30.0, -10.0, 30.0), v(-10.0, 30.0, -10.0)];
    let a = triangle_box_area(&big, &unit);
    assert!((a - 2f64.sqrt()).abs() < 1e-12, "{a}");
    // cutting all six planes: the plane x + y + z = 1.5 slices the unit cube in a regular
    // hexagon of side √2/2, area 3√3/4
    let cut = [v(4.5, -1.5, -1.5), v(-1.5, 4.5, -1.5), v(-1.5, -1.5, 4.5)];
    let poly = clip_triangle_to_box(&cut, &unit);
    assert_eq!(poly.vertices().len(), 6);
    assert!((poly.area() - 3.0 * 3f64.sqrt() / 4.0).abs() < 1e-12, "{}", poly.area());
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 300, ..ProptestConfig::default() })]

    /// Splitting a box by a plane splits the clipped area; a box around the triangle keeps it all.
    #[test]
    fn clip_areas_add_up(c in prop::array::uniform9(-2.0f32..2.0), lo in prop::array::uniform3(-1.5f32..0.0),
                         ext in prop::array::uniform3(0.1f32..2.0), axis in 0usize..3, f in 0.05f32..0.95) {
        let tri = [v(c[0], c[1], c[2]), v(c[3], c[4], c[5]), v(c[6], c[7], c[8])];
        let b = bx(Vec3::from(lo), Vec3::from(lo) + Vec3::from(ext));
        let whole = triangle_box_area(&tri, &b);
        let mut cut = b.min[axis] + f * (b.max[axis] - b.min[axis]);
        if cut <= b.min[axis] || cut >= b.max[axis] { cut = 0.5 * (b.min[axis] + b.max[axis]); }
        let (mut b1, mut b2) = (b, b);
        b1.max[axis] = cut;
        b2.min[axis] = cut;
        let sum = triangle_box_area(&tri, &b1) + triangle_box_area(&tri, &b2);
        let area = bvhq_metrics::clip::triangle_area(&tri);
        prop_assert!((whole - sum).abs() <= 1e-9 * area.max(1e-9), "{whole} vs {sum}");
        prop_assert!(whole <= area * (1.0 + 1e-12));
        let around = Aabb::from_points(&tri);
        prop_assert!((triangle_box_area(&tri, &around) - area).abs() <= 1e-15 * area.max(1.0));
        // the clip path (forced by a box only slightly bigger on one side) agrees with the fast path
        let poly = clip_triangle_to_box(&tri, &bx(around.min - Vec3::splat(1.0), around.max));
        prop_assert!((poly.area() - area).abs() <= 1e-12 * area.max(1.0));
    }
}

// ---------------------------------------------------------------------------------------------
// EPO: hand-worked trees
// ---------------------------------------------------------------------------------------------

/// Two triangles of area 2 in z = 0, one leaf each: leaf A's box [0,2]² holds the unit square
/// [1,2]² of B; leaf B's box [1,3]² meets A in a point. EPO = 1·1/4; Eq. 2 =
/// 1.2·4/4 + 1·(2 + 1)/4 + 1·(2 + 0)/4 = 2.45.
#[test]
fn hand_worked_two_leaves() {
    let p = vec![
        v(0.0, 0.0, 0.0),
        v(2.0, 0.0, 0.0),
        v(0.0, 2.0, 0.0),
        v(1.0, 1.0, 0.0),
        v(3.0, 1.0, 0.0),
        v(1.0, 3.0, 0.0),
    ];
    let s = Scene::new("two", "<test>", p, vec![[0, 1, 2], [3, 4, 5]]).unwrap();
    let refs = whole_refs(&s);
    let root = refs[0].bounds.union(&refs[1].bounds);
    let bvh = Bvh {
        nodes: vec![Node::inner(root, 1, 2), Node::leaf(refs[0].bounds, 0, 1), Node::leaf(refs[1].bounds, 1, 1)],
        refs,
        info: BuildInfo::manual(&s),
    };
    let e = end_point_overlap(&bvh, &s, COST, None);
    assert!((e.total - 0.25).abs() < 1e-15, "{e:?}");
    assert!((e.leaf - 0.25).abs() < 1e-15 && e.inner == 0.0);
    assert!((e.eq2_total - 2.45).abs() < 1e-14, "{e:?}");
    assert!((e.eq2_inner - 1.2).abs() < 1e-14 && (e.eq2_leaf - 1.25).abs() < 1e-14);
    let per_node = epo_per_node(&bvh, &s, COST, None);
    assert_eq!(per_node.len(), 3);
    assert!(per_node[0] == 0.0 && (per_node[1] - 0.25).abs() < 1e-15 && per_node[2] == 0.0);
    // the costs scale the terms: C_tri = 3 triples the leaf term
    let e3 = end_point_overlap(&bvh, &s, CostModel { c_inn: 1.2, c_tri: 3.0 }, None);
    assert!((e3.total - 0.75).abs() < 1e-15);
    // and TreeMetrics carries the same numbers beside SAH
    let m = tree_metrics(&bvh, &s, COST);
    assert_eq!((m.epo, m.epo_inner, m.epo_leaf, m.eq2), (e.total, e.inner, e.leaf, e.eq2_total));
}

/// Clusters 10 apart split cleanly (one leaf per cluster, pairs under inner nodes): no box holds
/// foreign geometry, so EPO = 0, and Eq. 2 = 1.2·1 + 1.2·(½ + ½) + 4 · 8 · ¼ = 10.4.
#[test]
fn clean_split_of_clusters_has_zero_epo() {
    let s = clustered(4, 8, 11);
    let refs = whole_refs(&s); // cluster c holds triangles 8c..8c+8
    let leaf_box = |c: usize| refs[8 * c..8 * c + 8].iter().fold(Aabb::EMPTY, |b, r| b.union(&r.bounds));
    let (l0, l1, l2, l3) = (leaf_box(0), leaf_box(1), leaf_box(2), leaf_box(3));
    let nodes = vec![
        Node::inner(l0.union(&l1).union(&l2).union(&l3), 1, 2),
        Node::inner(l0.union(&l1), 3, 4),
        Node::inner(l2.union(&l3), 5, 6),
        Node::leaf(l0, 0, 8),
        Node::leaf(l1, 8, 8),
        Node::leaf(l2, 16, 8),
        Node::leaf(l3, 24, 8),
    ];
    let bvh = Bvh { nodes, refs, info: BuildInfo::manual(&s) };
    bvh.validate(&s).unwrap();
    let e = end_point_overlap(&bvh, &s, COST, None);
    assert_eq!(e.total, 0.0, "{e:?}");
    assert!((e.eq2_total - 10.4).abs() < 1e-12, "{e:?}");
    check_against_brute_force("clusters", &bvh, &s);
    // the same clusters under a tree of random topology do overlap
    assert!(end_point_overlap(&random_tree(&s, 3), &s, COST, None).total > 0.0);
}

/// A single leaf holding everything: EPO = 0 and Eq. 2 = C_tri · T (distinct triangles, with
/// split references counted once).
#[test]
fn single_leaf_tree() {
    let s = random_soup(30, 0.4, 9);
    let refs = split_refs(&s, 0.5, 0.5);
    assert!(refs.len() > s.triangle_count(), "the split must duplicate some triangles");
    let mut b = Aabb::EMPTY;
    refs.iter().for_each(|r| b.grow_aabb(&r.bounds));
    let mut info = BuildInfo::manual(&s);
    info.splits_references = true;
    let bvh = Bvh { nodes: vec![Node::leaf(b, 0, refs.len() as u32)], refs, info };
    let e = end_point_overlap(&bvh, &s, COST, None);
    assert_eq!(e.total, 0.0);
    assert!((e.eq2_total - 30.0).abs() < 1e-9, "{e:?}");
}

// ---------------------------------------------------------------------------------------------
// EPO: against the brute force
// ---------------------------------------------------------------------------------------------

#[test]
fn matches_brute_force_on_hand_built_trees() {
    for (k, s) in small_scenes().iter().enumerate() {
        check_against_brute_force(&format!("median/4 scene {k}"), &median_tree(s, whole_refs(s), 4, false), s);
        check_against_brute_force(&format!("median/1 scene {k}"), &median_tree(s, whole_refs(s), 1, false), s);
        check_against_brute_force(&format!("random scene {k}"), &random_tree(s, k as u64), s);
    }
}

/// Split references: every triangle cut by x = 0.5 and y = 0.5 into up to 4 fragments, with
/// fragments of one triangle both in the same leaves and in different subtrees.
#[test]
fn matches_brute_force_with_split_references() {
    let mut same_leaf = 0;
    for (k, s) in small_scenes().iter().enumerate() {
        for max_leaf in [1, 3, 8] {
            let bvh = split_tree(s, 0.5, 0.5, max_leaf);
            assert!(bvh.refs.len() > s.triangle_count() || k == 4, "scene {k}: nothing was split");
            for n in &bvh.nodes {
                if let NodeKind::Leaf { first, count } = n.kind {
                    same_leaf += (count as usize - distinct_triangles(&bvh, first, count)) as u32;
                }
            }
            check_against_brute_force(&format!("split/{max_leaf} scene {k}"), &bvh, s);
        }
    }
    assert!(same_leaf > 0, "no leaf held two fragments of one triangle: the case is untested");
}

/// Every builder in the registry at test time, on small scenes.
#[test]
fn matches_brute_force_for_every_registered_builder() {
    let entries = bvhq_build::registry();
    if entries.is_empty() {
        eprintln!("no builders registered yet: only hand-built trees are checked");
    }
    for entry in entries {
        let builder = (entry.make)(&[]).unwrap_or_else(|e| panic!("{}: {e}", entry.name));
        for (k, s) in small_scenes().iter().enumerate() {
            let bvh = builder.build(s).unwrap_or_else(|e| panic!("{} on scene {k}: {e}", entry.name));
            check_against_brute_force(&format!("{} scene {k}", entry.name), &bvh, s);
        }
        eprintln!("checked builder {}", entry.name);
    }
}

// ---------------------------------------------------------------------------------------------
// Fragments
// ---------------------------------------------------------------------------------------------

#[test]
fn split_fragments_partition_their_triangles() {
    for (k, s) in small_scenes().iter().enumerate() {
        let bvh = split_tree(s, 0.5, 0.5, 4);
        let report = fragments_partition(&bvh, s);
        assert!(report.holds(1e-9), "scene {k}: {report:?}");
        // per triangle, by hand
        let mut per_tri = vec![0.0; s.triangle_count()];
        for r in &bvh.refs {
            per_tri[r.tri as usize] += fragment_area(s, r);
        }
        for (t, a) in per_tri.iter().enumerate() {
            assert!((a - s.triangle_area(t)).abs() <= 1e-9 * s.triangle_area(t).max(1e-12), "scene {k} tri {t}");
        }
    }
    // a tree referencing one triangle twice with its whole box does not partition it
    let s = random_soup(10, 0.3, 5);
    let mut refs = whole_refs(&s);
    refs.push(refs[3]);
    let mut bvh = median_tree(&s, refs, 2, true);
    bvh.info.splits_references = true;
    let report = fragments_partition(&bvh, &s);
    assert!(!report.holds(1e-6), "{report:?}");
    assert_eq!(report.worst_triangle, Some(3));
    assert!((report.max_relative_defect - 1.0).abs() < 1e-12);
    let e = end_point_overlap(&bvh, &s, COST, None);
    assert!((e.fragment_area_excess - s.triangle_area(3)).abs() < 1e-12);
}

// ---------------------------------------------------------------------------------------------
// Invariances
// ---------------------------------------------------------------------------------------------

/// The scene with every coordinate snapped to multiples of 1/64, so that scaling by powers of
/// two and translating by small integers are exact in f32.
fn snapped(scene: &Scene) -> Scene {
    let pos = scene.positions.iter().map(|p| (*p * 64.0).round() / 64.0).collect();
    Scene::new("snapped", "<test>", pos, scene.indices.clone()).unwrap()
}

#[test]
fn invariant_under_translation_and_uniform_scale() {
    for (k, s0) in small_scenes().iter().enumerate() {
        let s = &snapped(s0);
        for (what, bvh) in [("median", median_tree(s, whole_refs(s), 3, false)), ("split", split_tree(s, 0.5, 0.5, 3))]
        {
            let e = end_point_overlap(&bvh, s, COST, None);
            assert!(e.total > 0.0, "scene {k} {what}: EPO 0 tests nothing");
            // exact in f32 (the same geometry moved and scaled): agreement up to f64 rounding;
            // inexact (vertices rounded after the move): agreement up to that rounding
            let exact = [(2.0, v(8.0, -4.0, 16.0)), (0.25, v(-1.0, 3.0, 5.0)), (1.0, v(-7.0, 2.0, 1.0))];
            let inexact = [(0.37, v(3.25, -1.5, 7.0)), (13.0, v(-10.0, 2.0, 0.1))];
            for (tol, transforms) in [(1e-9, &exact[..]), (1e-4, &inexact[..])] {
                if what == "split" && tol > 1e-9 {
                    continue; // the split cells only move with the scene when the move is exact
                }
                // fragment boxes have corners off the grid (cut points), rounded when moved
                let tol = if what == "split" { 1e-6 } else { tol };
                for &(sc, o) in transforms {
                    let (ts, tb) = transformed(s, &bvh, sc, o);
                    tb.validate(&ts).unwrap();
                    let et = end_point_overlap(&tb, &ts, COST, None);
                    assert!(close(e.total, et.total, tol), "scene {k} {what} ×{sc}+{o}: {} vs {}", e.total, et.total);
                    assert!(close(e.eq2_total, et.eq2_total, tol), "scene {k} {what} ×{sc}+{o}: eq2");
                }
            }
        }
    }
}

#[test]
fn invariant_under_node_order() {
    for (k, s) in small_scenes().iter().enumerate() {
        for bvh in [median_tree(s, whole_refs(s), 2, false), split_tree(s, 0.5, 0.5, 2), random_tree(s, 7)] {
            let e = end_point_overlap(&bvh, s, COST, None);
            let per = epo_per_node(&bvh, s, COST, None);
            for seed in 0..3 {
                let (p, new_of_old) = permute_tree(&bvh, seed);
                p.validate(s).unwrap();
                assert_ne!(p.nodes, bvh.nodes);
                let ep = end_point_overlap(&p, s, COST, None);
                assert!(close(e.total, ep.total, 1e-12), "scene {k}: {} vs {}", e.total, ep.total);
                assert!(close(e.eq2_total, ep.eq2_total, 1e-12));
                let pp = epo_per_node(&p, s, COST, None);
                for (old, &new) in new_of_old.iter().enumerate() {
                    assert!((per[old] - pp[new as usize]).abs() <= 1e-12 * e.total.max(1.0), "scene {k} node {old}");
                }
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Monte Carlo
// ---------------------------------------------------------------------------------------------

#[test]
fn monte_carlo_agrees_within_four_standard_errors() {
    let s = random_soup(200, 0.3, 21);
    let trees = [
        ("median", median_tree(&s, whole_refs(&s), 4, false)),
        ("random", random_tree(&s, 5)),
        ("split", split_tree(&s, 0.5, 0.5, 3)),
    ];
    for (what, bvh) in &trees {
        let exact = end_point_overlap(bvh, &s, COST, None);
        let params = MonteCarloParams { samples: 60_000, seed: 17 };
        let mc = end_point_overlap_monte_carlo(bvh, &s, COST, params, None);
        assert_eq!(mc.params, params);
        assert!(mc.std_error > 0.0 && mc.std_error < 0.05 * exact.total, "{what}: {mc:?}");
        let z = (mc.estimate - exact.total) / mc.std_error;
        assert!(z.abs() < 4.0, "{what}: MC {} ± {} vs exact {} (z = {z:.2})", mc.estimate, mc.std_error, exact.total);
        assert!(close(mc.estimate, mc.inner + mc.leaf, 1e-9));
        // deterministic for a seed
        let again = end_point_overlap_monte_carlo(bvh, &s, COST, params, None);
        assert_eq!(mc, again);
    }
    // axis-aligned planar geometry (walls, floors): every box is flat, and points must land
    // exactly in the plane of the closed faces that hold them
    let mut rng = Rng::new(3);
    let mut pos = Vec::new();
    for _ in 0..150 {
        let (x, y) = (rng.f32(), rng.f32());
        let z = [0.25f32, 0.3, 0.7][rng.below(3) as usize];
        pos.extend([v(x, y, z), v(x + 0.2 * rng.f32(), y, z), v(x, y + 0.2 * rng.f32(), z)]);
        let (x, z) = (rng.f32(), rng.f32()); // and some walls in y = 0.3
        pos.extend([v(x, 0.3, z), v(x + 0.2 * rng.f32(), 0.3, z), v(x, 0.3, z + 0.2 * rng.f32())]);
    }
    let idx = (0..pos.len() as u32 / 3).map(|t| [3 * t, 3 * t + 1, 3 * t + 2]).collect();
    let flat = Scene::new("flat", "<test>", pos, idx).unwrap();
    for (what, bvh) in
        [("flat median", median_tree(&flat, whole_refs(&flat), 2, false)), ("flat random", random_tree(&flat, 1))]
    {
        let exact = end_point_overlap(&bvh, &flat, COST, None);
        let mc = end_point_overlap_monte_carlo(&bvh, &flat, COST, MonteCarloParams { samples: 40_000, seed: 5 }, None);
        let z = (mc.estimate - exact.total) / mc.std_error;
        assert!(z.abs() < 4.0, "{what}: MC {} ± {} vs exact {} (z = {z:.2})", mc.estimate, mc.std_error, exact.total);
    }
    // zero overlap: the estimate is exactly 0 with error 0
    let c = clustered(2, 5, 1);
    let refs = whole_refs(&c);
    let (b0, b1) = (
        refs[..5].iter().fold(Aabb::EMPTY, |b, r| b.union(&r.bounds)),
        refs[5..].iter().fold(Aabb::EMPTY, |b, r| b.union(&r.bounds)),
    );
    let bvh = Bvh {
        nodes: vec![Node::inner(b0.union(&b1), 1, 2), Node::leaf(b0, 0, 5), Node::leaf(b1, 5, 5)],
        refs,
        info: BuildInfo::manual(&c),
    };
    let mc = end_point_overlap_monte_carlo(&bvh, &c, COST, MonteCarloParams { samples: 1000, seed: 2 }, None);
    assert_eq!((mc.estimate, mc.std_error), (0.0, 0.0));
}

#[test]
fn progress_reaches_the_total() {
    let s = random_soup(3000, 0.05, 4);
    let bvh = median_tree(&s, whole_refs(&s), 2, false);
    let seen = std::sync::atomic::AtomicU64::new(0);
    let total = std::sync::atomic::AtomicU64::new(0);
    let cb = |d: u64, t: u64| {
        seen.fetch_max(d, std::sync::atomic::Ordering::Relaxed);
        total.store(t, std::sync::atomic::Ordering::Relaxed);
    };
    end_point_overlap(&bvh, &s, COST, Some(&cb));
    assert_eq!(total.load(std::sync::atomic::Ordering::Relaxed), bvh.nodes.len() as u64);
    assert_eq!(seen.load(std::sync::atomic::Ordering::Relaxed), bvh.nodes.len() as u64);
}
