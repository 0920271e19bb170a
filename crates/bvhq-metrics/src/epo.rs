//! EPO, end-point overlap (Aila, Karras & Laine 2013, §2.1 Eq. 3, used in §4.1):
//!
//! EPO = Σ_n C_n · A((S \ Q(n)) ∩ box(n)) / A(S)
//!
//! with C_n = C_inn (1.2) for inner nodes and C_tri (1.0) · T_n for leaves (T_n = distinct
//! triangle ids in the leaf), A(S) the total triangle area of the scene and Q(n) the geometry
//! referenced in n's subtree. Also the paper's Eq. 2 (the same sum over A(S ∩ box(n)), without
//! removing Q(n)), and both split into inner-node and leaf parts.
//!
//! Split references (SBVH, STreelet): a reference is its *fragment*, triangle ∩ reference box
//! (closed boxes, see [`crate::clip`]). The fragments of a triangle must partition it (up to
//! area zero, e.g. shared split planes): [`fragments_partition`] measures how far a tree is from
//! that, and [`EpoResult::fragment_area_excess`] reports it with every result. Given the
//! partition, A((S \ Q(n)) ∩ box(n)) = Σ_{fragments f outside n's subtree} A(f ∩ box(n)), and
//! A(S ∩ box(n)) = that + A(Q(n)) because box(n) contains its own fragments.
//!
//! Exact computation ([`node_overlap_areas`]), per fragment: the nodes whose subtree does not
//! hold fragment f are the sibling subtrees along the root path of f's leaf. Each fragment
//! walks up that path once; every sibling subtree whose box meets it is descended, adding
//! A(f ∩ box(m)) to every node m met. The part of f inside a child's box is the part inside
//! its parent's box clipped again (child boxes lie inside their parents'), so each visit clips
//! a polygon that already fits the parent by the one or two planes the child does not share
//! (none when the polygon lies inside the box); Sutherland–Hodgman in f64, fan area in f64.
//! A fragment that lies inside every box of a subtree (coincident geometry) adds its area to
//! the whole subtree at once, so identical triangles cost n·depth visits, not n².
//! Contributions are summed in fixed point (a u64 per node and worker, quantum 2⁻⁶¹ of the
//! total fragment area): integer sums do not depend on the order, so the result is bitwise
//! the same for any thread count; memory is at most two accumulator arrays per worker
//! thread (per node, per subtree), whatever the overlap. Trees whose boxes do not nest fall back to the per-node formulation
//! ([`node_overlap_areas_by_node`]: for every node, a box query over the sibling subtrees
//! along its path, whole subtrees inside the box adding their precomputed area), which the
//! tests also use as a second exact implementation.
//!
//! Monte Carlo check ([`end_point_overlap_monte_carlo`]): points uniform by area over the
//! fragments; per point, Σ C_n over nodes whose closed box contains it but whose subtree does
//! not hold its fragment; the mean and its standard error. Samples and seed are explicit.

use crate::clip::{sample_triangle, triangle_area, triangle_box_area, ConvexPolygon};
use crate::sah::distinct_triangles;
use crate::CostModel;
use bvhq_core::{rng::Rng, Aabb, Bvh, NodeKind, Reference, Scene, Vec3};
use glam::DVec3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};

/// A progress callback: `(done, total)` work units; may be called from any worker thread.
pub type Progress<'a> = &'a (dyn Fn(u64, u64) + Sync);

/// The EPO of a tree, with its parts and the Eq. 2 total, all normalised by A(S).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpoResult {
    /// The cost constants the terms are weighted with (C_n of Eq. 3).
    pub cost: CostModel,
    /// EPO (Eq. 3) = `inner + leaf`.
    pub total: f64,
    /// The inner-node terms of EPO.
    pub inner: f64,
    /// The leaf terms of EPO.
    pub leaf: f64,
    /// Eq. 2: Σ_n C_n · A(S ∩ box(n)) / A(S) (the same sum without removing Q(n)).
    pub eq2_total: f64,
    /// The inner-node terms of Eq. 2.
    pub eq2_inner: f64,
    /// The leaf terms of Eq. 2.
    pub eq2_leaf: f64,
    /// A(S), the total triangle area of the scene.
    pub scene_area: f64,
    /// Σ fragment areas − A(S): 0 (up to rounding) when the references' fragments partition
    /// the triangles, positive when fragments of one triangle overlap, negative when reference
    /// boxes leave parts of triangles uncovered.
    pub fragment_area_excess: f64,
}

/// Raw (unnormalised) areas per node: `foreign[n]` = A((S \ Q(n)) ∩ box(n)),
/// `own[n]` = A(Q(n)) (the fragment area of n's subtree).
#[derive(Clone, Debug, PartialEq)]
pub struct NodeOverlapAreas {
    /// Per node: the area of the scene's geometry inside the node's box that is not in its subtree.
    pub foreign: Vec<f64>,
    /// Per node: the fragment area of the node's own subtree.
    pub own: Vec<f64>,
}

/// The fragment of reference `r`: its triangle clipped to its (closed) reference box.
pub fn fragment_polygon(scene: &Scene, r: &Reference) -> ConvexPolygon {
    ConvexPolygon::triangle(&scene.triangle(r.tri as usize)).clip_to_box(&r.bounds)
}

/// A(triangle ∩ reference box). A reference whose box holds its whole triangle (every
/// non-splitting builder) has the triangle's area, without clipping.
pub fn fragment_area(scene: &Scene, r: &Reference) -> f64 {
    let tri = scene.triangle(r.tri as usize);
    if r.bounds.contains_aabb(&Aabb::from_points(&tri)) {
        triangle_area(&tri)
    } else {
        fragment_polygon(scene, r).area()
    }
}

/// [`fragment_area`] of every reference, in reference order.
pub fn fragment_areas(bvh: &Bvh, scene: &Scene) -> Vec<f64> {
    bvh.refs.par_iter().with_min_len(1024).map(|r| fragment_area(scene, r)).collect()
}

/// How well the fragments of each triangle partition it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PartitionReport {
    /// max over triangles of |Σ fragment areas − triangle area| / triangle area
    /// (triangles of zero area are skipped).
    pub max_relative_defect: f64,
    /// The triangle where the maximum is reached (`None` if every triangle is degenerate).
    pub worst_triangle: Option<u32>,
    /// Σ fragment areas − A(S).
    pub total_excess: f64,
}

impl PartitionReport {
    /// True when every triangle's fragments sum to its area within `relative_tolerance`.
    pub fn holds(&self, relative_tolerance: f64) -> bool {
        self.max_relative_defect <= relative_tolerance
    }
}

/// Compares, per triangle, the summed areas of its fragments with its area. Fragments that
/// overlap (beyond shared planes) or leave holes show up as a defect.
pub fn fragments_partition(bvh: &Bvh, scene: &Scene) -> PartitionReport {
    let areas = fragment_areas(bvh, scene);
    let mut per_triangle = vec![0.0f64; scene.triangle_count()];
    for (r, a) in bvh.refs.iter().zip(&areas) {
        per_triangle[r.tri as usize] += a;
    }
    let mut report = PartitionReport { max_relative_defect: 0.0, worst_triangle: None, total_excess: 0.0 };
    for (t, &sum) in per_triangle.iter().enumerate() {
        let area = scene.triangle_area(t);
        report.total_excess += sum - area;
        if area > 0.0 {
            let defect = (sum - area).abs() / area;
            if report.worst_triangle.is_none() || defect > report.max_relative_defect {
                report.max_relative_defect = defect;
                report.worst_triangle = Some(t as u32);
            }
        }
    }
    report
}

/// Area of reference `r`'s fragment inside the closed box `b`, given its whole fragment area.
#[inline]
fn fragment_box_area(scene: &Scene, r: &Reference, whole: f64, b: &Aabb) -> f64 {
    if whole == 0.0 || !r.bounds.overlaps(b) {
        return 0.0;
    }
    if b.contains_aabb(&r.bounds) {
        return whole;
    }
    // triangle ∩ reference box ∩ b = triangle ∩ (reference box ∩ b): one clip against one box
    triangle_box_area(&scene.triangle(r.tri as usize), &r.bounds.intersection(b))
}

/// Fragment area of every node's subtree, bottom-up.
fn subtree_areas(bvh: &Bvh, frag: &[f64]) -> Vec<f64> {
    let mut own = vec![0.0f64; bvh.nodes.len()];
    for i in bvh.bottom_up_order() {
        let n = &bvh.nodes[i as usize];
        own[i as usize] = match n.kind {
            NodeKind::Inner { left, right } => own[left as usize] + own[right as usize],
            NodeKind::Leaf { .. } => n.ref_range().map(|rr| frag[rr].iter().sum()).unwrap_or(0.0),
        };
    }
    own
}

/// Fragment area of the subtree `root` inside the closed box `b`.
fn subtree_area_in_box(
    bvh: &Bvh,
    scene: &Scene,
    frag: &[f64],
    own: &[f64],
    root: u32,
    b: &Aabb,
    stack: &mut Vec<u32>,
) -> f64 {
    let mut sum = 0.0;
    stack.clear();
    stack.push(root);
    while let Some(m) = stack.pop() {
        let node = &bvh.nodes[m as usize];
        if !node.bounds.overlaps(b) {
            continue;
        }
        if b.contains_aabb(&node.bounds) {
            sum += own[m as usize];
            continue;
        }
        match node.kind {
            NodeKind::Inner { left, right } => {
                stack.push(right);
                stack.push(left);
            }
            NodeKind::Leaf { first, count } => {
                let range = first as usize..(first + count) as usize;
                for (r, &whole) in bvh.refs[range.clone()].iter().zip(&frag[range]) {
                    sum += fragment_box_area(scene, r, whole, b);
                }
            }
        }
    }
    sum
}

/// For every node, the foreign and own geometry areas inside its box (see
/// [`NodeOverlapAreas`]). Exact up to f64 rounding (and a fixed-point quantum of 2⁻⁶¹ of the
/// total fragment area per contribution); parallel over fragments; `progress` counts nodes
/// (fragments done, scaled to the node count). Unreachable nodes get 0. The result does not
/// depend on the number of threads (bitwise).
///
/// Per fragment (the formulation of the module docs): trees whose child boxes lie inside their
/// parents' and whose reference boxes lie inside their leaves' (every valid tree) take the
/// per-fragment walk; any other tree takes [`node_overlap_areas_by_node`].
pub fn node_overlap_areas(bvh: &Bvh, scene: &Scene, progress: Option<Progress>) -> NodeOverlapAreas {
    let frag = fragment_areas(bvh, scene);
    let own = subtree_areas(bvh, &frag);
    let foreign = match NestedTree::of(bvh) {
        Some(tree) => foreign_areas_by_fragment(bvh, scene, &frag, &tree, progress, true).0,
        None => foreign_areas_by_node(bvh, scene, &frag, &own, progress),
    };
    NodeOverlapAreas { foreign, own }
}

/// [`node_overlap_areas`] by the per-node formulation: for every node, a box query over the
/// sibling subtrees along its root path (a subtree inside the box adds its precomputed area,
/// straddling leaves clip their fragments). Needs no nesting of boxes; parallel over nodes,
/// each node's sum formed in a fixed order. Slower than the per-fragment walk on most trees;
/// kept as an independent implementation (tests compare the two).
pub fn node_overlap_areas_by_node(bvh: &Bvh, scene: &Scene, progress: Option<Progress>) -> NodeOverlapAreas {
    let frag = fragment_areas(bvh, scene);
    let own = subtree_areas(bvh, &frag);
    let foreign = foreign_areas_by_node(bvh, scene, &frag, &own, progress);
    NodeOverlapAreas { foreign, own }
}

fn foreign_areas_by_node(bvh: &Bvh, scene: &Scene, frag: &[f64], own: &[f64], progress: Option<Progress>) -> Vec<f64> {
    let parent = bvh.parents();
    let total = bvh.nodes.len() as u64;
    let done = AtomicU64::new(0);
    const CHUNK: usize = 512;
    let mut foreign = vec![0.0f64; bvh.nodes.len()];
    foreign.par_chunks_mut(CHUNK).enumerate().for_each_init(
        || Vec::with_capacity(128),
        |stack, (chunk, out)| {
            for (k, slot) in out.iter_mut().enumerate() {
                let n = (chunk * CHUNK + k) as u32;
                let b = bvh.nodes[n as usize].bounds;
                // The foreign geometry of n lies in the sibling subtrees along n's path to the root.
                let (mut cur, mut sum) = (n, 0.0f64);
                while parent[cur as usize] != u32::MAX {
                    let p = parent[cur as usize];
                    if let Some([l, r]) = bvh.nodes[p as usize].children() {
                        let sibling = if l == cur { r } else { l };
                        sum += subtree_area_in_box(bvh, scene, frag, own, sibling, &b, stack);
                    }
                    cur = p;
                }
                // a node not reachable from the root has no place in the tree: nothing counts
                *slot = if cur == 0 { sum } else { 0.0 };
            }
            let d = done.fetch_add(out.len() as u64, Ordering::Relaxed) + out.len() as u64;
            if let Some(cb) = progress {
                cb(d, total);
            }
        },
    );
    foreign
}

/// The reachable part of a tree whose boxes nest (child box ⊆ parent box, reference box ⊆
/// leaf box), as the per-fragment walk needs it: parents, the reachable leaves and each
/// node's core box.
struct NestedTree {
    /// Parent of every reachable node (`u32::MAX` for the root and unreachable nodes).
    parent: Vec<u32>,
    /// The reachable leaves, in depth-first order.
    leaves: Vec<u32>,
    /// The reachable nodes, parents before children.
    top_down: Vec<u32>,
    /// Per node, the intersection of the boxes of every node of its subtree: a fragment inside
    /// it is inside every box of the subtree, which then takes its whole area at once.
    core: Vec<Aabb>,
}

impl NestedTree {
    /// `None` when some box is not inside its parent's, or a node is reached twice.
    fn of(bvh: &Bvh) -> Option<NestedTree> {
        if bvh.nodes.is_empty() {
            return Some(NestedTree { parent: Vec::new(), leaves: Vec::new(), top_down: Vec::new(), core: Vec::new() });
        }
        let mut parent = vec![u32::MAX; bvh.nodes.len()];
        let mut seen = vec![false; bvh.nodes.len()];
        let mut leaves = Vec::new();
        let mut top_down = Vec::new();
        let mut stack = vec![0u32];
        seen[0] = true;
        while let Some(i) = stack.pop() {
            top_down.push(i);
            let node = &bvh.nodes[i as usize];
            match node.kind {
                NodeKind::Inner { left, right } => {
                    for c in [right, left] {
                        let child = bvh.nodes.get(c as usize)?;
                        if seen[c as usize] || !node.bounds.contains_aabb(&child.bounds) {
                            return None;
                        }
                        seen[c as usize] = true;
                        parent[c as usize] = i;
                        stack.push(c);
                    }
                }
                NodeKind::Leaf { first, count } => {
                    let refs = bvh.refs.get(first as usize..first as usize + count as usize)?;
                    if !refs.iter().all(|r| node.bounds.contains_aabb(&r.bounds)) {
                        return None;
                    }
                    leaves.push(i);
                }
            }
        }
        let mut core: Vec<Aabb> = bvh.nodes.iter().map(|n| n.bounds).collect();
        for &i in top_down.iter().rev() {
            if let Some([l, r]) = bvh.nodes[i as usize].children() {
                core[i as usize] = core[i as usize].intersection(&core[l as usize]).intersection(&core[r as usize]);
            }
        }
        Some(NestedTree { parent, leaves, top_down, core })
    }
}

/// A fragment clipped to a node's box, with its vertex bounds and area.
#[derive(Clone, Copy)]
struct ClippedFragment {
    polygon: ConvexPolygon,
    lo: DVec3,
    hi: DVec3,
    area: f64,
}

impl ClippedFragment {
    const EMPTY: ClippedFragment =
        ClippedFragment { polygon: ConvexPolygon::EMPTY, lo: DVec3::ZERO, hi: DVec3::ZERO, area: 0.0 };
}

/// Leaves per unit of parallel work.
const LEAVES_PER_BLOCK: usize = 64;

/// Σ_{fragments f outside n's subtree} A(f ∩ box(n)) for every node n, per fragment: each
/// fragment walks up its root path; every sibling subtree whose box meets it is descended with
/// the fragment clipped to each visited box (children's boxes lie inside their parent's, so
/// the part inside a child is the parent's clipped polygon clipped again, usually by one or two
/// planes). Contributions are summed as integers (fixed point, 2⁻⁶¹ of the total fragment
/// area): exact and order-free, so any thread count gives the same bits. Memory: two
/// accumulators per worker thread, independent of the overlap.
///
/// With `subtree_adds`, a fragment inside the core box of a visited node (the intersection of
/// every box below it, [`NestedTree::core`]) adds its area to the whole subtree at once, in a
/// second accumulator pushed down to every node at the end: the same integers are added, so
/// the result is the same to the bit, but a fragment no longer visits every node of a subtree
/// whose boxes all hold it. Without this, trees of coincident geometry (identical triangles:
/// every box holds every fragment) cost a visit per fragment and node, quadratic in the size.
/// Also returns the number of node visits, for tests.
fn foreign_areas_by_fragment(
    bvh: &Bvh,
    scene: &Scene,
    frag: &[f64],
    tree: &NestedTree,
    progress: Option<Progress>,
    subtree_adds: bool,
) -> (Vec<f64>, u64) {
    let node_count = bvh.nodes.len();
    let fragment_total: f64 = frag.iter().sum();
    if node_count == 0 || fragment_total <= 0.0 || !fragment_total.is_finite() {
        if let Some(cb) = progress {
            cb(node_count as u64, node_count as u64);
        }
        return (vec![0.0; node_count], 0);
    }
    // Each node's sum is at most the total fragment area (each fragment adds at most its own
    // area), so 2^61 quanta (plus half a quantum per contribution) fit a u64.
    let quantum = fragment_total / (1u64 << 61) as f64;
    let scale = 1.0 / quantum;
    let work_total: u64 =
        tree.leaves.iter().map(|&l| bvh.nodes[l as usize].ref_range().map_or(0, |r| r.len()) as u64).sum();
    let blocks = tree.leaves.len().div_ceil(LEAVES_PER_BLOCK);
    let next_block = AtomicUsize::new(0);
    let done = AtomicU64::new(0);
    let report = |d: u64| {
        if let Some(cb) = progress {
            let scaled = if work_total == 0 {
                node_count as u64
            } else {
                (d as u128 * node_count as u128 / work_total as u128) as u64
            };
            cb(scaled, node_count as u64);
        }
    };
    let workers = rayon::current_num_threads().max(1);
    let partials: Vec<(Vec<u64>, Vec<u64>, u64)> = (0..workers)
        .into_par_iter()
        .map(|_| {
            let mut acc = Accumulators::default();
            let mut walk = FragmentWalk { core: subtree_adds.then_some(&tree.core[..]), ..FragmentWalk::default() };
            loop {
                let b = next_block.fetch_add(1, Ordering::Relaxed);
                if b >= blocks {
                    break;
                }
                if acc.node.is_empty() {
                    acc.node = vec![0u64; node_count];
                }
                let leaves = &tree.leaves[b * LEAVES_PER_BLOCK..((b + 1) * LEAVES_PER_BLOCK).min(tree.leaves.len())];
                let mut refs_done = 0u64;
                for &leaf in leaves {
                    refs_done += walk.leaf(bvh, scene, frag, &tree.parent, leaf, scale, &mut acc);
                }
                report(done.fetch_add(refs_done, Ordering::Relaxed) + refs_done);
            }
            (acc.node, acc.subtree, walk.visits)
        })
        .collect();
    if work_total == 0 {
        report(0);
    }
    let mut sums = vec![0u64; node_count];
    let mut subtree = vec![0u64; node_count];
    let mut visits = 0u64;
    for (node, sub, v) in &partials {
        visits += v;
        for (s, &x) in sums.iter_mut().zip(node) {
            *s = s.wrapping_add(x);
        }
        for (s, &x) in subtree.iter_mut().zip(sub) {
            *s = s.wrapping_add(x);
        }
    }
    // push the subtree adds down: every node takes those of its ancestors and its own
    for &i in &tree.top_down {
        let p = tree.parent[i as usize];
        if p != u32::MAX {
            subtree[i as usize] = subtree[i as usize].wrapping_add(subtree[p as usize]);
        }
        sums[i as usize] = sums[i as usize].wrapping_add(subtree[i as usize]);
    }
    (sums.iter().map(|&q| q as f64 * quantum).collect(), visits)
}

/// One worker's fixed-point sums: per node, and per subtree (added to every node below).
#[derive(Default)]
struct Accumulators {
    node: Vec<u64>,
    subtree: Vec<u64>,
}

/// The plane of a triangle, n·x = d (n = (b − a) × (c − a), not normalised), in f64.
struct Plane {
    n: DVec3,
    abs_n: DVec3,
    d: f64,
}

impl Plane {
    fn of(tri: &[Vec3; 3]) -> Plane {
        let [a, b, c] = tri.map(|v| v.as_dvec3());
        let n = (b - a).cross(c - a);
        Plane { n, abs_n: n.abs(), d: n.dot(a) }
    }

    /// True when the closed box `lo..hi` lies strictly on one side of the plane, by a margin
    /// far above the rounding of the test (so a box the plane touches is never missed).
    #[inline]
    fn misses(&self, lo: DVec3, hi: DVec3) -> bool {
        let (centre, half) = ((lo + hi) * 0.5, (hi - lo) * 0.5);
        let distance = self.n.dot(centre) - self.d;
        let reach = self.abs_n.dot(half);
        let margin = 1e-9 * (self.abs_n.dot(centre.abs() + half) + self.d.abs());
        distance.abs() > reach + margin
    }
}

/// Scratch space of one worker for [`foreign_areas_by_fragment`].
#[derive(Default)]
struct FragmentWalk<'a> {
    /// The core boxes ([`NestedTree::core`]) when subtree adds are on.
    core: Option<&'a [Aabb]>,
    /// Nodes visited so far.
    visits: u64,
    /// Sibling subtrees along the current leaf's root path whose boxes meet the leaf's box.
    siblings: Vec<u32>,
    /// (node, index of its parent's clipped fragment in `clipped`) still to visit.
    stack: Vec<(u32, u32)>,
    /// The fragment clipped to the boxes along the current descent (slot k: depth k).
    clipped: Vec<ClippedFragment>,
}

impl FragmentWalk<'_> {
    /// Adds the contributions of every fragment of `leaf` to `acc`; returns the fragment count.
    #[allow(clippy::too_many_arguments)]
    fn leaf(
        &mut self,
        bvh: &Bvh,
        scene: &Scene,
        frag: &[f64],
        parent: &[u32],
        leaf: u32,
        scale: f64,
        acc: &mut Accumulators,
    ) -> u64 {
        let node = &bvh.nodes[leaf as usize];
        let Some(range) = node.ref_range() else { return 0 };
        self.siblings.clear();
        let mut cur = leaf;
        while parent[cur as usize] != u32::MAX {
            let p = parent[cur as usize];
            if let Some([l, r]) = bvh.nodes[p as usize].children() {
                let sibling = if l == cur { r } else { l };
                if bvh.nodes[sibling as usize].bounds.overlaps(&node.bounds) {
                    self.siblings.push(sibling);
                }
            }
            cur = p;
        }
        if self.siblings.is_empty() {
            return range.len() as u64;
        }
        for (r, &whole) in bvh.refs[range.clone()].iter().zip(&frag[range.clone()]) {
            if whole > 0.0 {
                self.fragment(bvh, scene, r, whole, scale, acc);
            }
        }
        range.len() as u64
    }

    /// Adds A(f ∩ box(m)) for the fragment f of `r` to every node m of the sibling subtrees.
    fn fragment(&mut self, bvh: &Bvh, scene: &Scene, r: &Reference, whole: f64, scale: f64, acc: &mut Accumulators) {
        let tri = scene.triangle(r.tri as usize);
        let tri_box = Aabb::from_points(&tri);
        let frag_box = tri_box.intersection(&r.bounds);
        let triangle = ConvexPolygon::triangle(&tri);
        if self.clipped.is_empty() {
            self.clipped.push(ClippedFragment::EMPTY);
        }
        let first = &mut self.clipped[0];
        if r.bounds.contains_aabb(&tri_box) {
            first.polygon = triangle;
        } else {
            let (lo, hi) = triangle.bounds();
            triangle.clip_to_box_into(lo, hi, &r.bounds, &mut first.polygon);
        }
        (first.lo, first.hi) = first.polygon.bounds();
        first.area = whole;
        let plane = Plane::of(&tri);
        self.stack.clear();
        for &s in &self.siblings {
            if bvh.nodes[s as usize].bounds.overlaps(&frag_box) {
                self.stack.push((s, 0));
            }
        }
        // Slot k + 1 of `clipped` holds the polygon clipped by a node whose parent's polygon is
        // in slot k; when a node of slot k is popped, every descent through slot k + 1 is over.
        while let Some((m, k)) = self.stack.pop() {
            self.visits += 1;
            let k = k as usize;
            let node = &bvh.nodes[m as usize];
            let (blo, bhi) = (node.bounds.min.as_dvec3(), node.bounds.max.as_dvec3());
            let c = &self.clipped[k];
            if c.hi.cmplt(blo).any() || c.lo.cmpgt(bhi).any() {
                continue;
            }
            let (area, here) = if blo.cmple(c.lo).all() && c.hi.cmple(bhi).all() {
                if let Some(core) = self.core {
                    let b = &core[m as usize];
                    if b.min.as_dvec3().cmple(c.lo).all() && c.hi.cmple(b.max.as_dvec3()).all() {
                        // inside every box of the subtree: the same area for each of its nodes
                        if c.area > 0.0 {
                            if acc.subtree.is_empty() {
                                acc.subtree = vec![0u64; acc.node.len()];
                            }
                            acc.subtree[m as usize] =
                                acc.subtree[m as usize].wrapping_add((c.area * scale + 0.5) as u64);
                        }
                        continue;
                    }
                }
                (c.area, k) // inside the box: the same polygon
            } else {
                if plane.misses(blo, bhi) {
                    continue; // the box lies off the fragment's plane
                }
                if self.clipped.len() == k + 1 {
                    self.clipped.push(ClippedFragment::EMPTY);
                }
                let (parent, rest) = self.clipped.split_at_mut(k + 1);
                let (c, out) = (&parent[k], &mut rest[0]);
                c.polygon.clip_to_box_into(c.lo, c.hi, &node.bounds, &mut out.polygon);
                if out.polygon.is_empty() {
                    continue;
                }
                out.area = out.polygon.area();
                (out.lo, out.hi) = out.polygon.bounds();
                (out.area, k + 1)
            };
            if area <= 0.0 {
                continue; // the boxes below lie inside this one: nothing there either
            }
            // area · scale ≥ 0: adding ½ and truncating rounds to nearest
            acc.node[m as usize] = acc.node[m as usize].wrapping_add((area * scale + 0.5) as u64);
            if let NodeKind::Inner { left, right } = node.kind {
                self.stack.push((right, here as u32));
                self.stack.push((left, here as u32));
            }
        }
    }
}

/// The cost weight C_n of every node: C_inn for inner nodes, C_tri · (distinct triangles) for leaves.
pub fn node_cost_weights(bvh: &Bvh, cost: CostModel) -> Vec<f64> {
    bvh.nodes
        .iter()
        .map(|n| match n.kind {
            NodeKind::Inner { .. } => cost.c_inn,
            NodeKind::Leaf { first, count } => cost.c_tri * distinct_triangles(bvh, first, count) as f64,
        })
        .collect()
}

/// 1 / A(S), or 0 for a scene of zero total area (then every EPO and Eq. 2 term is 0).
fn inverse_area(scene_area: f64) -> f64 {
    if scene_area > 0.0 {
        1.0 / scene_area
    } else {
        0.0
    }
}

/// Each node's EPO term C_n · A((S \ Q(n)) ∩ box(n)) / A(S); they sum to the EPO.
pub fn epo_per_node(bvh: &Bvh, scene: &Scene, cost: CostModel, progress: Option<Progress>) -> Vec<f64> {
    let areas = node_overlap_areas(bvh, scene, progress);
    let inv = inverse_area(scene.total_area());
    node_cost_weights(bvh, cost).iter().zip(&areas.foreign).map(|(c, a)| c * a * inv).collect()
}

/// EPO, its parts and Eq. 2 from per-node areas computed by [`node_overlap_areas`].
pub fn epo_from_areas(bvh: &Bvh, scene: &Scene, cost: CostModel, areas: &NodeOverlapAreas) -> EpoResult {
    let scene_area = scene.total_area();
    let inv = inverse_area(scene_area);
    let weights = node_cost_weights(bvh, cost);
    let (mut inner, mut leaf, mut eq2_inner, mut eq2_leaf) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for (i, n) in bvh.nodes.iter().enumerate() {
        let epo_term = weights[i] * areas.foreign[i];
        let eq2_term = weights[i] * (areas.foreign[i] + areas.own[i]);
        if n.is_leaf() {
            leaf += epo_term;
            eq2_leaf += eq2_term;
        } else {
            inner += epo_term;
            eq2_inner += eq2_term;
        }
    }
    let fragment_total = if bvh.nodes.is_empty() { 0.0 } else { areas.own[0] };
    EpoResult {
        cost,
        total: (inner + leaf) * inv,
        inner: inner * inv,
        leaf: leaf * inv,
        eq2_total: (eq2_inner + eq2_leaf) * inv,
        eq2_inner: eq2_inner * inv,
        eq2_leaf: eq2_leaf * inv,
        scene_area,
        fragment_area_excess: fragment_total - scene_area,
    }
}

/// The exact EPO of `bvh` (Eq. 3), with its inner/leaf parts and Eq. 2.
pub fn end_point_overlap(bvh: &Bvh, scene: &Scene, cost: CostModel, progress: Option<Progress>) -> EpoResult {
    let areas = node_overlap_areas(bvh, scene, progress);
    epo_from_areas(bvh, scene, cost, &areas)
}

/// Parameters of the Monte Carlo estimate (recorded with its result).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct MonteCarloParams {
    /// Number of sample points drawn over the scene's surface.
    pub samples: u64,
    /// Seed of the sample streams (the result is a function of it and `samples` alone).
    pub seed: u64,
}

impl Default for MonteCarloParams {
    fn default() -> Self {
        MonteCarloParams { samples: 1_000_000, seed: 1 }
    }
}

/// A Monte Carlo estimate of EPO with its standard error.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MonteCarloEpo {
    /// The sample count and seed used.
    pub params: MonteCarloParams,
    /// The cost constants the terms are weighted with.
    pub cost: CostModel,
    /// The estimated EPO (Eq. 3), normalised by A(S).
    pub estimate: f64,
    /// The standard error of `estimate` (one standard deviation of the sample mean).
    pub std_error: f64,
    /// The inner-node part of the estimate.
    pub inner: f64,
    /// The leaf part of the estimate.
    pub leaf: f64,
}

/// Σ C_n over the nodes of subtree `root` whose closed box contains `p`, split (inner, leaf).
fn containing_cost(bvh: &Bvh, weights: &[f64], root: u32, p: DVec3, stack: &mut Vec<u32>) -> (f64, f64) {
    let (mut inner, mut leaf) = (0.0, 0.0);
    stack.clear();
    stack.push(root);
    while let Some(m) = stack.pop() {
        let node = &bvh.nodes[m as usize];
        let (lo, hi) = (node.bounds.min.as_dvec3(), node.bounds.max.as_dvec3());
        if !(lo.cmple(p).all() && p.cmple(hi).all()) {
            continue;
        }
        match node.kind {
            NodeKind::Inner { left, right } => {
                inner += weights[m as usize];
                stack.push(left);
                stack.push(right);
            }
            NodeKind::Leaf { .. } => leaf += weights[m as usize],
        }
    }
    (inner, leaf)
}

/// Samples per deterministic block (one RNG stream each, summed in block order).
const MC_BLOCK: u64 = 4096;

/// Monte Carlo EPO: `params.samples` points uniform by area over the fragments, drawn with
/// `bvhq_core::rng::Rng` streams forked from `params.seed` per block of samples, so the result
/// does not depend on the thread count. `progress` counts samples.
pub fn end_point_overlap_monte_carlo(
    bvh: &Bvh,
    scene: &Scene,
    cost: CostModel,
    params: MonteCarloParams,
    progress: Option<Progress>,
) -> MonteCarloEpo {
    let frag = fragment_areas(bvh, scene);
    let scene_area = scene.total_area();
    let weights = node_cost_weights(bvh, cost);
    let parent = bvh.parents();
    let mut leaf_of_ref = vec![u32::MAX; bvh.refs.len()];
    for (i, n) in bvh.nodes.iter().enumerate() {
        if let Some(rr) = n.ref_range() {
            leaf_of_ref[rr].iter_mut().for_each(|l| *l = i as u32);
        }
    }
    // prefix sums of fragment areas: pick a fragment with probability ∝ its area
    let mut cdf = Vec::with_capacity(frag.len());
    let mut acc = 0.0f64;
    for a in &frag {
        acc += a;
        cdf.push(acc);
    }
    let fragment_total = acc;
    let empty = MonteCarloEpo { params, cost, estimate: 0.0, std_error: 0.0, inner: 0.0, leaf: 0.0 };
    if params.samples == 0 || fragment_total <= 0.0 || scene_area <= 0.0 {
        return empty;
    }
    let blocks = params.samples.div_ceil(MC_BLOCK);
    let done = AtomicU64::new(0);
    // per block: (Σ cost, Σ cost², Σ inner, Σ leaf)
    let sums: Vec<[f64; 4]> = (0..blocks)
        .into_par_iter()
        .map_init(
            || Vec::with_capacity(128),
            |stack, block| {
                let mut rng = Rng::fork(params.seed, block);
                let n = MC_BLOCK.min(params.samples - block * MC_BLOCK);
                let mut s = [0.0f64; 4];
                for _ in 0..n {
                    let target = rng.f64() * fragment_total;
                    let r = cdf.partition_point(|&c| c <= target).min(cdf.len() - 1);
                    let reference = &bvh.refs[r];
                    let tri = scene.triangle(reference.tri as usize);
                    let (u0, u1, u2) = (rng.f64(), rng.f64(), rng.f64());
                    let tri_box = Aabb::from_points(&tri);
                    let p = if reference.bounds.contains_aabb(&tri_box) {
                        let [a, b, c] = tri.map(|v| v.as_dvec3());
                        sample_triangle(a, b, c, u1, u2) // a whole triangle: no clipping
                    } else {
                        fragment_polygon(scene, reference).sample(u0, u1, u2)
                    };
                    // Keep the point inside the fragment's box: a fragment flat in an axis (lying
                    // in a box face, as axis-aligned walls do) must give points exactly in that
                    // plane, or rounding would move them off the closed faces that count them.
                    let frag_box = tri_box.intersection(&reference.bounds);
                    let p = p.clamp(frag_box.min.as_dvec3(), frag_box.max.as_dvec3());
                    let (mut inner, mut leaf) = (0.0, 0.0);
                    let mut cur = leaf_of_ref[r];
                    while cur != u32::MAX && parent[cur as usize] != u32::MAX {
                        let par = parent[cur as usize];
                        if let Some([l, rr]) = bvh.nodes[par as usize].children() {
                            let sibling = if l == cur { rr } else { l };
                            let (i, f) = containing_cost(bvh, &weights, sibling, p, stack);
                            inner += i;
                            leaf += f;
                        }
                        cur = par;
                    }
                    let c = inner + leaf;
                    s[0] += c;
                    s[1] += c * c;
                    s[2] += inner;
                    s[3] += leaf;
                }
                let d = done.fetch_add(n, Ordering::Relaxed) + n;
                if let Some(cb) = progress {
                    cb(d, params.samples);
                }
                s
            },
        )
        .collect();
    let mut t = [0.0f64; 4];
    for s in &sums {
        for k in 0..4 {
            t[k] += s[k];
        }
    }
    let n = params.samples as f64;
    let mean = t[0] / n;
    let var = (t[1] / n - mean * mean).max(0.0) * n / (n - 1.0).max(1.0);
    // The estimator integrates over the fragments: scale by (Σ fragment areas) / A(S) (1 for a
    // partition).
    let scale = fragment_total / scene_area;
    MonteCarloEpo {
        params,
        cost,
        estimate: mean * scale,
        std_error: (var / n).sqrt() * scale,
        inner: t[2] / n * scale,
        leaf: t[3] / n * scale,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bvhq_core::testing::random_soup;
    use bvhq_core::Node;

    fn build(name: &str, scene: &Scene) -> Bvh {
        let builder = bvhq_build::make_builder(name, &[]).unwrap_or_else(|e| panic!("{name}: {e}"));
        let bvh = builder.build(scene).unwrap_or_else(|e| panic!("{name}: {e}"));
        bvh.validate(scene).unwrap_or_else(|e| panic!("{name}: {e}"));
        bvh
    }

    /// Brute force: every fragment against every node box outside the fragment's own subtree.
    fn brute_foreign(bvh: &Bvh, scene: &Scene) -> Vec<f64> {
        let mut leaf_of_ref = vec![u32::MAX; bvh.refs.len()];
        for (i, n) in bvh.nodes.iter().enumerate() {
            if let Some(rr) = n.ref_range() {
                leaf_of_ref[rr].iter_mut().for_each(|l| *l = i as u32);
            }
        }
        let parent = bvh.parents();
        let mut foreign = vec![0.0; bvh.nodes.len()];
        for (ri, r) in bvh.refs.iter().enumerate() {
            let mut on_path = vec![false; bvh.nodes.len()];
            let mut cur = leaf_of_ref[ri];
            while cur != u32::MAX {
                on_path[cur as usize] = true;
                cur = parent[cur as usize];
            }
            let tri = scene.triangle(r.tri as usize);
            for (n, node) in bvh.nodes.iter().enumerate() {
                if !on_path[n] {
                    foreign[n] += triangle_box_area(&tri, &r.bounds.intersection(&node.bounds));
                }
            }
        }
        foreign
    }

    fn assert_close(what: &str, a: &[f64], b: &[f64], scene_area: f64) {
        assert_eq!(a.len(), b.len());
        for (i, (x, y)) in a.iter().zip(b).enumerate() {
            assert!((x - y).abs() <= 1e-9 * scene_area, "{what}: node {i}: {x} vs {y}");
        }
    }

    /// The per-fragment walk equals the brute force and the per-node formulation, node by
    /// node, for trees of `builders` on an overlapping zoo scene and a random soup.
    fn check_builders(builders: &[&str], splits: bool) {
        let scene = bvhq_scenes::zoo::generate("hair", 1000, 3).unwrap();
        let soup = random_soup(200, 0.3, 8);
        for (what, s) in [("hair", &scene), ("soup", &soup)] {
            for &name in builders {
                if what == "hair" && name == "sbvh" {
                    continue; // SBVH splits the hair scene 48-fold: too big for the brute force
                }
                let bvh = build(name, s);
                if splits {
                    assert!(bvh.refs.len() > s.triangle_count(), "{what} {name}: nothing split, the case is untested");
                }
                assert!(NestedTree::of(&bvh).is_some());
                let fast = node_overlap_areas(&bvh, s, None);
                let by_node = node_overlap_areas_by_node(&bvh, s, None);
                assert!(fast.foreign.iter().any(|&a| a > 0.0), "{what} {name}: no overlap, nothing tested");
                assert_close(&format!("{what} {name} by node"), &fast.foreign, &by_node.foreign, s.total_area());
                assert_close(&format!("{what} {name} brute"), &fast.foreign, &brute_foreign(&bvh, s), s.total_area());
                assert_eq!(fast.own, by_node.own);
            }
        }
    }

    /// Split references (SBVH, STreelet): fragments of one triangle in several leaves.
    #[test]
    fn per_fragment_matches_brute_force_on_split_reference_trees() {
        check_builders(&["sbvh", "streelet"], true);
    }

    #[test]
    fn per_fragment_matches_brute_force_on_lbvh_and_sweep_trees() {
        check_builders(&["lbvh", "sweep_sah"], false);
    }

    /// The same bits for 1, 2 and 3 threads (fixed-point sums do not depend on the order).
    #[test]
    fn bitwise_equal_for_any_thread_count() {
        let scene = bvhq_scenes::zoo::generate("hair", 1000, 1).unwrap();
        for name in ["lbvh", "sweep_sah"] {
            let bvh = build(name, &scene);
            let run = |t: usize| {
                let pool = rayon::ThreadPoolBuilder::new().num_threads(t).build().unwrap();
                pool.install(|| end_point_overlap(&bvh, &scene, CostModel::default(), None))
            };
            let one = run(1);
            assert!(one.total > 0.0);
            for t in [2, 3] {
                let e = run(t);
                assert_eq!(one.total.to_bits(), e.total.to_bits(), "{name}: {t} threads");
                assert_eq!(one, e, "{name}: {t} threads");
            }
        }
    }

    /// Identical triangles: every box holds every fragment. Subtree adds make the walk's node
    /// visits at most one per fragment and sibling on its root path (without them, a visit
    /// per fragment and node: quadratic), with the same sums to the bit.
    #[test]
    fn coincident_geometry_visits_stay_linear_in_the_path_length() {
        let n = 1500;
        let p = vec![Vec3::ZERO, Vec3::new(1.0, 0.0, 0.0), Vec3::new(0.0, 1.0, 1.0)];
        let scene = Scene::new("identical", "test", p, vec![[0, 1, 2]; n]).unwrap();
        for name in ["lbvh", "sweep_sah"] {
            let bvh = build(name, &scene);
            let tree = NestedTree::of(&bvh).unwrap();
            let frag = fragment_areas(&bvh, &scene);
            let (fast, visits) = foreign_areas_by_fragment(&bvh, &scene, &frag, &tree, None, true);
            let (slow, slow_visits) = foreign_areas_by_fragment(&bvh, &scene, &frag, &tree, None, false);
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&fast), bits(&slow), "{name}");
            assert!(fast.iter().any(|&a| a > 0.0), "{name}: no overlap, nothing tested");
            let bound = bvh.refs.len() as u64 * bvh.max_depth() as u64;
            assert!(visits <= bound, "{name}: {visits} visits > {bound}");
            assert!(slow_visits > bound, "{name}: the walk without subtree adds visits {slow_visits}");
        }
        // equal Morton codes are split by position: the LBVH stays balanced
        let lbvh = build("lbvh", &scene);
        assert!(lbvh.max_depth() <= 2 + (n as f64).log2().ceil() as u32, "lbvh depth {}", lbvh.max_depth());
    }

    /// A child box reaching outside its parent's: not nested, so the per-node formulation runs
    /// (the per-fragment walk would miss the part of the child outside its parent).
    #[test]
    fn boxes_that_do_not_nest_take_the_per_node_formulation() {
        let s = random_soup(40, 0.4, 2);
        let mut bvh = build("sweep_sah", &s);
        assert!(NestedTree::of(&bvh).is_some());
        let leaf = bvh.nodes.iter().position(|n| n.is_leaf()).unwrap();
        let root_box = bvh.nodes[0].bounds;
        bvh.nodes[leaf] = Node { bounds: Aabb::new(root_box.min - 1.0, root_box.max + 1.0), ..bvh.nodes[leaf] };
        assert!(NestedTree::of(&bvh).is_none());
        let fast = node_overlap_areas(&bvh, &s, None);
        assert_close("not nested", &fast.foreign, &brute_foreign(&bvh, &s), s.total_area());
        // the enlarged leaf holds every foreign triangle
        let own: f64 = bvh.leaf_refs(&bvh.nodes[leaf]).iter().map(|r| fragment_area(&s, r)).sum();
        assert!((fast.foreign[leaf] - (s.total_area() - own)).abs() <= 1e-9 * s.total_area());
    }
}
