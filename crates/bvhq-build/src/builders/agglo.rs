//! Agglo: exact greedy agglomerative clustering, Walter, Bala, Kulkarni & Pingali, *Fast
//! Agglomerative Clustering for Rendering* (IRT 2008); one of the nine builders of Aila,
//! Karras & Laine 2013.
//!
//! Every triangle starts as a cluster; the globally closest pair is merged until one cluster is
//! left, with the distance d(A, B) = area of box(A ∪ B) (half area in f32, which orders pairs
//! exactly like the full area). This distance is *reducible* (d(A ∪ B, C) ≥ min(d(A, C),
//! d(B, C))), so the nearest-neighbour-chain algorithm (follow nearest neighbours until two
//! clusters are each other's nearest, merge them) yields the same hierarchy as the greedy
//! global-minimum loop (up to exact ties), in O(n) nearest-neighbour queries. The queries run
//! on a complete binary tree over the Morton-ordered primitive slots whose boxes are refitted
//! after every merge (a merged cluster lives in the lower slot of its two parts), with branch
//! and bound on a lower bound of the union area. Ties are broken deterministically: the
//! previous chain element first (this keeps the chain finite), then the first cluster found in
//! the (fixed) traversal order.
//!
//! One triangle per leaf, then the SAH leaf collapse (`optimize::leaf_collapse`). Defaults:
//! C_inn = 1.2, C_tri = 1.0, no leaf-size cap (`max_leaf_size = 0`; the paper's
//! variable-size leaves).

use crate::common::{build_info, triangle_references};
use crate::optimize::leaf_collapse::collapse_leaves;
use crate::params::{invalid, BuildError, Params};
use crate::{BuilderParams, ParamBuilder};
use bvhq_core::{Aabb, BuildInfo, Bvh, Node, Reference, Scene};
use serde::{Deserialize, Serialize};

/// Marks a missing cluster or slot.
const NONE: u32 = u32::MAX;

/// Parameters of the `agglo` builder (Walter et al. 2008): exact greedy agglomerative
/// clustering, then the SAH leaf collapse.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AggloParams {
    /// Cost of an inner node in the leaf collapse.
    pub c_inn: f64,
    /// Cost of a triangle test in the leaf collapse.
    pub c_tri: f64,
    /// Largest leaf the collapse may make; 0 = no cap, 1 = no collapse.
    pub max_leaf_size: u32,
}

impl Default for AggloParams {
    fn default() -> Self {
        AggloParams { c_inn: bvhq_core::C_INN, c_tri: bvhq_core::C_TRI, max_leaf_size: 0 }
    }
}

/// Range checks of the leaf-collapse parameters shared by the bottom-up builders.
pub(crate) fn check_collapse_params(
    builder: &str,
    c_inn: f64,
    c_tri: f64,
    max_leaf_size: u32,
) -> Result<(), BuildError> {
    if !(c_inn.is_finite() && c_inn > 0.0 && c_inn <= 1e6) {
        return Err(invalid(builder, "c_inn", c_inn, "must be in (0, 1e6]"));
    }
    if !(c_tri.is_finite() && c_tri > 0.0 && c_tri <= 1e6) {
        return Err(invalid(builder, "c_tri", c_tri, "must be in (0, 1e6]"));
    }
    if max_leaf_size > 1 << 20 {
        return Err(invalid(builder, "max_leaf_size", max_leaf_size, "must be in 0..=1048576 (0 = no cap)"));
    }
    Ok(())
}

impl Params for AggloParams {
    fn check(&self, builder: &str) -> Result<(), BuildError> {
        check_collapse_params(builder, self.c_inn, self.c_tri, self.max_leaf_size)
    }
}

/// The `agglo` builder.
pub type Agglo = ParamBuilder<AggloParams>;

impl BuilderParams for AggloParams {
    const NAME: &'static str = "agglo";

    fn build_checked(&self, scene: &Scene) -> Result<Bvh, BuildError> {
        let refs = triangle_references(scene);
        let boxes: Vec<Aabb> = refs.iter().map(|r| r.bounds).collect();
        let merges = agglomerate(&boxes);
        let info = build_info(scene, Self::NAME, self.to_json(), Some(1), false);
        let tree = bvh_from_merges(refs, &merges, info);
        Ok(collapse_one_per_leaf(tree, self.c_inn, self.c_tri, self.max_leaf_size))
    }
}

/// The SAH leaf collapse of a one-triangle-per-leaf tree with `max_leaf_size` as the
/// bottom-up builders read it (0 = no cap, 1 = keep one triangle per leaf), `info.max_leaf_size`
/// set to match.
pub(crate) fn collapse_one_per_leaf(tree: Bvh, c_inn: f64, c_tri: f64, max_leaf_size: u32) -> Bvh {
    match max_leaf_size {
        1 => tree,
        0 => collapse_leaves(&tree, c_inn, c_tri, None),
        cap => collapse_leaves(&tree, c_inn, c_tri, Some(cap)),
    }
}

/// The clustering distance: half the area of the union box (orders pairs like the full area).
/// An area beyond f32 is +∞, and so is the NaN of an infinite extent times a zero one (boxes
/// near ±3e38), so that distances are totally ordered in [0, ∞].
#[inline]
pub fn cluster_distance(a: &Aabb, b: &Aabb) -> f32 {
    // `min` returns the non-NaN operand: NaN → +∞, every other value unchanged.
    a.union(b).half_area().min(f32::INFINITY)
}

/// A lower bound of `cluster_distance(q, x)` over every non-empty box `x` inside `node`: the
/// smallest box holding `q` and one point of `node` (NaN taken as +∞, as in the distance).
#[inline]
fn distance_lower_bound(q: &Aabb, node: &Aabb) -> f32 {
    Aabb::new(q.min.min(node.max), q.max.max(node.min)).half_area().min(f32::INFINITY)
}

/// The greedy agglomerative clustering of `boxes`: the merge sequence in the order the greedy
/// global-minimum loop performs it. Cluster `i < n` is box `i`; the k-th merge makes cluster
/// `n + k`. Each pair is `(smaller id, larger id)`. `n − 1` merges (none for n ≤ 1).
pub fn agglomerate(boxes: &[Aabb]) -> Vec<(u32, u32)> {
    let n = boxes.len();
    if n <= 1 {
        return Vec::new();
    }
    let chain_merges = nearest_neighbour_chain(boxes);
    greedy_order(n, chain_merges)
}

/// One merge of the chain algorithm: the two clusters and the merged cluster's distance.
struct ChainMerge {
    a: u32,
    b: u32,
    distance: f32,
}

/// Reorders merges made in chain order into the greedy order (by distance; equal distances keep
/// their creation order, so a merge's parts still come before it) and renumbers the clusters.
fn greedy_order(n: usize, merges: Vec<ChainMerge>) -> Vec<(u32, u32)> {
    let mut order: Vec<u32> = (0..merges.len() as u32).collect();
    order.sort_by(|&x, &y| merges[x as usize].distance.total_cmp(&merges[y as usize].distance).then(x.cmp(&y)));
    // new id of the cluster made by chain merge k
    let mut renamed = vec![0u32; merges.len()];
    for (pos, &k) in order.iter().enumerate() {
        renamed[k as usize] = (n + pos) as u32;
    }
    let rename = |c: u32| if (c as usize) < n { c } else { renamed[c as usize - n] };
    order
        .iter()
        .map(|&k| {
            let m = &merges[k as usize];
            let (a, b) = (rename(m.a), rename(m.b));
            (a.min(b), a.max(b))
        })
        .collect()
}

/// The nearest-neighbour search structure: a complete binary tree (heap layout, root 1) over
/// `slot_count` leaf slots, each slot holding at most one active cluster.
struct ClusterTree {
    /// Leaf slots start here (a power of two).
    first_leaf: usize,
    boxes: Vec<Aabb>,
    slot_cluster: Vec<u32>,
}

impl ClusterTree {
    fn new(slot_boxes: &[Aabb], slot_cluster: Vec<u32>) -> Self {
        let first_leaf = slot_boxes.len().next_power_of_two();
        let mut boxes = vec![Aabb::EMPTY; 2 * first_leaf];
        boxes[first_leaf..first_leaf + slot_boxes.len()].copy_from_slice(slot_boxes);
        for i in (1..first_leaf).rev() {
            boxes[i] = boxes[2 * i].union(&boxes[2 * i + 1]);
        }
        let mut slots = slot_cluster;
        slots.resize(first_leaf, NONE);
        ClusterTree { first_leaf, boxes, slot_cluster: slots }
    }

    /// Puts `cluster` (or nothing) with `bounds` in `slot` and refits the ancestors.
    fn set_slot(&mut self, slot: u32, cluster: u32, bounds: Aabb) {
        let mut i = self.first_leaf + slot as usize;
        self.boxes[i] = bounds;
        self.slot_cluster[slot as usize] = cluster;
        while i > 1 {
            i /= 2;
            self.boxes[i] = self.boxes[2 * i].union(&self.boxes[2 * i + 1]);
        }
    }

    /// The nearest active cluster to the cluster in `own_slot` with box `q`, other than itself:
    /// `start` (with its distance) unless a strictly closer one exists; ties go to the first
    /// found, nearer subtrees first. Without a `start` (`NONE`) the first cluster found is taken
    /// whatever its distance, so that one is found even when every distance is +∞. `stack` is
    /// scratch space.
    fn nearest(&self, q: &Aabb, own_slot: u32, start: (u32, f32), stack: &mut Vec<(u32, f32)>) -> (u32, f32) {
        let (mut best, mut best_d) = start;
        // a subtree or cluster at `d` cannot beat the best so far
        let beaten = |d: f32, best: u32, best_d: f32| best != NONE && d >= best_d;
        stack.clear();
        stack.push((1, distance_lower_bound(q, &self.boxes[1])));
        while let Some((node, bound)) = stack.pop() {
            if beaten(bound, best, best_d) {
                continue;
            }
            let node = node as usize;
            if node >= self.first_leaf {
                let slot = (node - self.first_leaf) as u32;
                let cluster = self.slot_cluster[slot as usize];
                if slot == own_slot || cluster == NONE {
                    continue;
                }
                let d = cluster_distance(q, &self.boxes[node]);
                if !beaten(d, best, best_d) {
                    best_d = d;
                    best = cluster;
                }
                continue;
            }
            let (l, r) = (2 * node, 2 * node + 1);
            let lb = &self.boxes[l];
            let rb = &self.boxes[r];
            // empty subtrees hold no cluster and are never searched
            let dl = if lb.is_empty() { None } else { Some(distance_lower_bound(q, lb)) };
            let dr = if rb.is_empty() { None } else { Some(distance_lower_bound(q, rb)) };
            // push the farther child first so that the nearer one is searched first
            let (near, dn, far, df) = match (dl, dr) {
                (Some(a), Some(b)) if a <= b => (l, dl, r, dr),
                (Some(_), Some(_)) | (None, _) => (r, dr, l, dl),
                (Some(_), None) => (l, dl, r, dr),
            };
            for (child, d) in [(far, df), (near, dn)] {
                if let Some(d) = d.filter(|&d| !beaten(d, best, best_d)) {
                    stack.push((child as u32, d));
                }
            }
        }
        (best, best_d)
    }
}

/// The nearest-neighbour-chain clustering: merges in the order they are made.
fn nearest_neighbour_chain(boxes: &[Aabb]) -> Vec<ChainMerge> {
    let n = boxes.len();
    // Slots in Morton order of the box centres.
    let refs: Vec<Reference> = boxes.iter().enumerate().map(|(i, b)| Reference { tri: i as u32, bounds: *b }).collect();
    let (_, order) = crate::builders::lbvh::sorted_morton_codes(&refs, 21);
    drop(refs);
    let total = 2 * n - 1;
    let mut cluster_box = vec![Aabb::EMPTY; total];
    cluster_box[..n].copy_from_slice(boxes);
    let mut cluster_slot = vec![NONE; total];
    for (slot, &c) in order.iter().enumerate() {
        cluster_slot[c as usize] = slot as u32;
    }
    let slot_boxes: Vec<Aabb> = order.iter().map(|&c| boxes[c as usize]).collect();
    let mut tree = ClusterTree::new(&slot_boxes, order);
    drop(slot_boxes);

    let mut merges: Vec<ChainMerge> = Vec::with_capacity(n - 1);
    let mut chain: Vec<u32> = Vec::new();
    let mut stack: Vec<(u32, f32)> = Vec::new();
    let mut cursor = 0usize; // the lowest slot that may still hold a cluster
    while merges.len() < n - 1 {
        if chain.is_empty() {
            while tree.slot_cluster[cursor] == NONE {
                cursor += 1;
            }
            chain.push(tree.slot_cluster[cursor]);
        }
        let a = *chain.last().expect("chain is not empty");
        let previous = if chain.len() >= 2 { chain[chain.len() - 2] } else { NONE };
        let start = if previous == NONE {
            (NONE, f32::INFINITY)
        } else {
            (previous, cluster_distance(&cluster_box[a as usize], &cluster_box[previous as usize]))
        };
        let (b, distance) = tree.nearest(&cluster_box[a as usize], cluster_slot[a as usize], start, &mut stack);
        assert_ne!(b, NONE, "an active cluster always has a neighbour (another cluster is active)");
        if b != previous {
            chain.push(b);
            continue;
        }
        // a and b are mutual nearest neighbours: merge them
        chain.pop();
        chain.pop();
        let c = (n + merges.len()) as u32;
        let merged = cluster_box[a as usize].union(&cluster_box[b as usize]);
        cluster_box[c as usize] = merged;
        let (sa, sb) = (cluster_slot[a as usize], cluster_slot[b as usize]);
        let (keep, free) = (sa.min(sb), sa.max(sb));
        tree.set_slot(free, NONE, Aabb::EMPTY);
        tree.set_slot(keep, c, merged);
        cluster_slot[c as usize] = keep;
        merges.push(ChainMerge { a, b, distance });
    }
    merges
}

/// The one-reference-per-leaf tree of a merge sequence over `refs` (cluster `i < n` is
/// `refs[i]`, merge k makes cluster `n + k`, the last merge is the root), in depth-first order.
/// `merges` must form one binary tree over all references.
pub fn bvh_from_merges(refs: Vec<Reference>, merges: &[(u32, u32)], info: BuildInfo) -> Bvh {
    let n = refs.len();
    assert!(n >= 1 && merges.len() == n - 1, "a merge tree over n references has n − 1 merges");
    if n == 1 {
        return Bvh { nodes: vec![Node::leaf(refs[0].bounds, 0, 1)], refs, info };
    }
    let mut bounds: Vec<Aabb> = refs.iter().map(|r| r.bounds).collect();
    bounds.reserve(n - 1);
    for &(a, b) in merges {
        let u = bounds[a as usize].union(&bounds[b as usize]);
        bounds.push(u);
    }
    let mut nodes: Vec<Node> = Vec::with_capacity(2 * n - 1);
    let mut out_refs: Vec<Reference> = Vec::with_capacity(n);
    // (cluster, (new parent, is right child))
    let mut stack: Vec<(u32, Option<(usize, bool)>)> = vec![((2 * n - 2) as u32, None)];
    while let Some((cluster, patch)) = stack.pop() {
        let index = nodes.len() as u32;
        if let Some((p, is_right)) = patch {
            if let bvhq_core::NodeKind::Inner { left, right } = &mut nodes[p].kind {
                *(if is_right { right } else { left }) = index;
            }
        }
        let c = cluster as usize;
        if c < n {
            nodes.push(Node::leaf(bounds[c], out_refs.len() as u32, 1));
            out_refs.push(refs[c]);
        } else {
            nodes.push(Node::inner(bounds[c], u32::MAX, u32::MAX));
            let (a, b) = merges[c - n];
            stack.push((b, Some((index as usize, true))));
            stack.push((a, Some((index as usize, false))));
        }
    }
    Bvh { nodes, refs: out_refs, info }
}
