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
//! Exact computation ([`node_overlap_areas`]): for every node n, the foreign geometry lies in
//! the subtrees of the siblings of n and of its ancestors. Each such subtree is queried
//! top-down: a subtree whose box misses box(n) adds nothing, one whose box lies inside box(n)
//! adds its precomputed fragment area without descent, a leaf straddling box(n) clips each of
//! its fragments (whole area when the fragment's box is inside). Parallel over nodes with
//! rayon; memory is one stack per task (independent of the number of overlapping pairs);
//! results are bitwise deterministic (each node's sum is formed in a fixed order).
//!
//! Monte Carlo check ([`end_point_overlap_monte_carlo`]): points uniform by area over the
//! fragments; per point, Σ C_n over nodes whose closed box contains it but whose subtree does
//! not hold its fragment; the mean and its standard error. Samples and seed are explicit.

use crate::clip::{sample_triangle, triangle_area, triangle_box_area, ConvexPolygon};
use crate::sah::distinct_triangles;
use crate::CostModel;
use bvhq_core::{rng::Rng, Aabb, Bvh, NodeKind, Reference, Scene};
use glam::DVec3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::sync::atomic::{AtomicU64, Ordering};

/// A progress callback: `(done, total)` work units; may be called from any worker thread.
pub type Progress<'a> = &'a (dyn Fn(u64, u64) + Sync);

/// The EPO of a tree, with its parts and the Eq. 2 total, all normalised by A(S).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpoResult {
    pub cost: CostModel,
    /// EPO (Eq. 3) = `inner + leaf`.
    pub total: f64,
    /// The inner-node terms of EPO.
    pub inner: f64,
    /// The leaf terms of EPO.
    pub leaf: f64,
    /// Eq. 2: Σ_n C_n · A(S ∩ box(n)) / A(S) (the same sum without removing Q(n)).
    pub eq2_total: f64,
    pub eq2_inner: f64,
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
    pub foreign: Vec<f64>,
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
/// [`NodeOverlapAreas`]). Exact up to f64 rounding; parallel over nodes; `progress` counts
/// nodes. Unreachable nodes get 0.
pub fn node_overlap_areas(bvh: &Bvh, scene: &Scene, progress: Option<Progress>) -> NodeOverlapAreas {
    let frag = fragment_areas(bvh, scene);
    let own = subtree_areas(bvh, &frag);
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
                        sum += subtree_area_in_box(bvh, scene, &frag, &own, sibling, &b, stack);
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
    NodeOverlapAreas { foreign, own }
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
    pub samples: u64,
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
    pub params: MonteCarloParams,
    pub cost: CostModel,
    pub estimate: f64,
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
