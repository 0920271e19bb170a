//! Agglo: exact greedy agglomerative clustering, Walter, Bala, Kulkarni & Pingali, *Fast
//! Agglomerative Clustering for Rendering* (IRT 2008); one of the nine builders of Aila,
//! Karras & Laine 2013.
//!
//! Every triangle starts as a cluster; the globally closest pair is merged until one cluster is
//! left, with the distance d(A, B) = area of box(A ∪ B) (half area in f32, which orders pairs
//! exactly like the full area). This distance is *reducible* (d(A ∪ B, C) ≥ min(d(A, C),
//! d(B, C)); in f32 too, since the computed half area grows with the box), so merging any pair
//! of *mutual* nearest neighbours yields the same hierarchy as the greedy global-minimum loop:
//! the pair stays mutual until the loop merges it, and every other cluster keeps its nearest
//! neighbour unless that one merges. This is what makes the nearest-neighbour chain of Walter
//! et al. exact, and it also allows every mutual pair to merge at once, which is how the
//! clustering runs here, in parallel rounds (the round structure of PLOC, Meister & Bittner,
//! TVCG 2018, but with exact, global nearest neighbours):
//!
//! 1. the nearest neighbour of every active cluster that does not know it (all of them at
//!    first, later the merged clusters and those whose neighbour merged) is looked up, in
//!    parallel with rayon;
//! 2. every mutual pair merges, in position order;
//! 3. the surviving clusters are compacted in order and the search tree is rebuilt over them.
//!
//! When few clusters are left, or a round merges less than 1/64 of them, the rest runs as the
//! sequential nearest-neighbour chain on a refitted tree (rounds cost a pass over all active
//! clusters, which few merges do not pay for).
//!
//! Ties are broken by a strict total order on pairs: (distance, lower key, higher key), where
//! a cluster's key is the Morton rank of its lowest triangle (a merged cluster takes the lower
//! key of its parts, and keys follow the positions of the compacted array). That order is
//! reducible as well, so the hierarchy is a function of the boxes alone — the same for every
//! thread count and for the chain and the rounds — and the merges are reported in that order,
//! which is the greedy loop's (a merge's parts always come first).
//!
//! Nearest-neighbour queries run on a complete 4-ary tree over buckets of 4 consecutive
//! clusters (Morton order of the box centres), each node storing its children's boxes side by
//! side so that four lower bounds (or four distances) cost one SIMD evaluation. The lower bound
//! of d(q, x) over the clusters x under a node is the half area of the smallest box holding q
//! and one point of the node's box; branch and bound visits the nearest child first, seeded
//! with the clusters next to q in position order and, where q's neighbour merged, the merged
//! cluster. A round's queries run in packets of 8 consecutive ones: one walk of the search
//! tree for the packet, each node evaluated for the queries still open there, each query
//! pruned against its own best, so every result is the one its own search finds. Neighbouring
//! queries visit mostly the same nodes (on the Stanford dragon a packet walk visits 92 nodes,
//! a query alone 53), so the walk's branches and loads are paid once for the packet.
//!
//! One triangle per leaf, then the SAH leaf collapse (`optimize::leaf_collapse`). Defaults:
//! C_inn = 1.2, C_tri = 1.0, no leaf-size cap (`max_leaf_size = 0`; the paper's
//! variable-size leaves).

use crate::common::{build_info, triangle_references};
use crate::optimize::leaf_collapse::collapse_leaves;
use crate::params::{invalid, BuildError, Params};
use crate::{BuilderParams, ParamBuilder};
use bvhq_core::{Aabb, BuildInfo, Bvh, Node, Reference, Scene};
use glam::{Mat4, Vec3, Vec4};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Marks a missing cluster or position.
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
        // The collapse lays its result out depth-first, so the tree it reads need not be.
        let tree = bvh_in_merge_order(refs, &merges, info);
        Ok(collapse_one_per_leaf(tree, self.c_inn, self.c_tri, self.max_leaf_size))
    }
}

/// The SAH leaf collapse of a one-triangle-per-leaf tree with `max_leaf_size` as the
/// bottom-up builders read it (0 = no cap, 1 = keep one triangle per leaf), `info.max_leaf_size`
/// set to match; the result is laid out depth-first.
pub(crate) fn collapse_one_per_leaf(mut tree: Bvh, c_inn: f64, c_tri: f64, max_leaf_size: u32) -> Bvh {
    match max_leaf_size {
        1 => {
            tree.reorder_depth_first();
            tree
        }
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

/// The greedy agglomerative clustering of `boxes`: the merge sequence in the order the greedy
/// global-minimum loop performs it. Cluster `i < n` is box `i`; the k-th merge makes cluster
/// `n + k`. Each pair is `(smaller id, larger id)`. `n − 1` merges (none for n ≤ 1).
///
/// Equal distances are ordered by the Morton ranks of the clusters (see the module comment),
/// so the result is a function of `boxes` alone, whatever the thread count.
pub fn agglomerate(boxes: &[Aabb]) -> Vec<(u32, u32)> {
    let n = boxes.len();
    if n <= 1 {
        return Vec::new();
    }
    let merges = reciprocal_rounds(boxes);
    greedy_order(n, merges)
}

/// One merge as made: the two clusters (creation ids), the distance, and the keys (Morton
/// ranks of the lowest leaves) of the two clusters, lower first.
struct Merge {
    a: u32,
    b: u32,
    distance: f32,
    keys: (u32, u32),
}

/// Reorders merges into the greedy order and renumbers the clusters. The greedy loop under the
/// total order (distance, lower key, higher key) takes the merges in that order; a merge's parts
/// come before it (its distance is at least theirs, and at an equal distance its lower key is
/// not larger and its pair of keys differs). Should a rounding corner ever break that, the
/// creation order (which always has parts first) breaks the ties instead.
fn greedy_order(n: usize, merges: Vec<Merge>) -> Vec<(u32, u32)> {
    // Sorted as 128-bit keys (distance in `total_cmp` order, the two keys, the merge), which
    // needs no lookups while sorting; no two merges share their pair of keys.
    let total_order_bits = |d: f32| {
        let b = d.to_bits();
        if b >> 31 == 1 {
            !b
        } else {
            b | 1 << 31
        }
    };
    let mut sorted: Vec<u128> = merges
        .par_iter()
        .enumerate()
        .map(|(k, m)| {
            (total_order_bits(m.distance) as u128) << 96
                | (m.keys.0 as u128) << 64
                | (m.keys.1 as u128) << 32
                | k as u128
        })
        .collect();
    sorted.par_sort_unstable();
    let mut order: Vec<u32> = sorted.par_iter().map(|&x| x as u32).collect();
    drop(sorted);
    let mut renamed = vec![0u32; merges.len()];
    let rename_all = |order: &[u32], renamed: &mut [u32]| {
        for (pos, &k) in order.iter().enumerate() {
            renamed[k as usize] = (n + pos) as u32;
        }
    };
    rename_all(&order, &mut renamed);
    let parts_first = |renamed: &[u32]| {
        merges.iter().zip(renamed).all(|(m, &r)| {
            let before = |c: u32| (c as usize) < n || renamed[c as usize - n] < r;
            before(m.a) && before(m.b)
        })
    };
    if !parts_first(&renamed) {
        order.sort_by(|&x, &y| merges[x as usize].distance.total_cmp(&merges[y as usize].distance).then(x.cmp(&y)));
        rename_all(&order, &mut renamed);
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

/// Clusters per leaf bucket of the search tree, and children per inner node: the lanes of one
/// SSE register (`SearchTree::first_position` relies on 4).
const WIDTH: usize = 4;
const _: () = assert!(WIDTH == 4);

/// Below this many active clusters, or when a round merges fewer than 1 / `SPARSE_ROUND` of
/// the active clusters, the rest is clustered by the sequential nearest-neighbour chain (a
/// round costs a pass over every active cluster, which few merges do not pay for).
const CHAIN_BELOW: usize = 64;
const SPARSE_ROUND: usize = 64;

/// Queries per rayon task.
const QUERY_GRAIN: usize = 64;

/// Four boxes in structure-of-arrays form, one per SIMD lane. An empty lane holds the empty
/// box (+∞ minima, −∞ maxima).
#[derive(Clone, Copy)]
struct Box4 {
    min: [Vec4; 3],
    max: [Vec4; 3],
}

impl Box4 {
    const EMPTY: Box4 = Box4 { min: [Vec4::INFINITY; 3], max: [Vec4::NEG_INFINITY; 3] };

    fn of(boxes: &[Aabb]) -> Box4 {
        let mut lanes = [Aabb::EMPTY; WIDTH];
        lanes[..boxes.len()].copy_from_slice(boxes);
        let get = |f: fn(&Aabb) -> f32| Vec4::from_array(lanes.each_ref().map(f));
        Box4 {
            min: [get(|b| b.min.x), get(|b| b.min.y), get(|b| b.min.z)],
            max: [get(|b| b.max.x), get(|b| b.max.y), get(|b| b.max.z)],
        }
    }

    /// The union of the four lanes.
    fn bounds(&self) -> Aabb {
        Aabb::new(
            Vec3::new(self.min[0].min_element(), self.min[1].min_element(), self.min[2].min_element()),
            Vec3::new(self.max[0].max_element(), self.max[1].max_element(), self.max[2].max_element()),
        )
    }

    fn set(&mut self, lane: usize, b: &Aabb) {
        for k in 0..3 {
            self.min[k][lane] = b.min[k];
            self.max[k][lane] = b.max[k];
        }
    }

    /// Half area of the box spanned by per-axis `lo` and `hi`, NaN as +∞: the operations of
    /// `Aabb::half_area` on each lane.
    #[inline]
    fn half_area(lo: [Vec4; 3], hi: [Vec4; 3]) -> Vec4 {
        let (dx, dy, dz) = (hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]);
        // `minps` returns its second operand when the first is NaN
        (dx * dy + dy * dz + dz * dx).min(Vec4::INFINITY)
    }

    /// `cluster_distance(q, lane)` for each lane (meaningless for empty lanes).
    #[inline]
    fn distances(&self, q: &Box4) -> Vec4 {
        let lo = [0, 1, 2].map(|k| q.min[k].min(self.min[k]));
        let hi = [0, 1, 2].map(|k| q.max[k].max(self.max[k]));
        Box4::half_area(lo, hi)
    }

    /// For each lane, a lower bound of `cluster_distance(q, x)` over every box x inside the
    /// lane's box: the half area of the smallest box holding q and one point of the lane's box
    /// (NaN as +∞). That box lies inside every such union and the f32 half area grows with the
    /// box, so the bound holds exactly. +∞ for empty lanes.
    #[inline]
    fn lower_bounds(&self, q: &Box4) -> Vec4 {
        let lo = [0, 1, 2].map(|k| q.min[k].min(self.max[k]));
        let hi = [0, 1, 2].map(|k| q.max[k].max(self.min[k]));
        Box4::half_area(lo, hi)
    }

    /// Bit k set where lane k holds a box.
    #[inline]
    fn occupied(&self) -> u32 {
        self.min[0].cmple(self.max[0]).bitmask()
    }

    /// `b` in every lane.
    fn splat(b: &Aabb) -> Box4 {
        Box4 { min: [0, 1, 2].map(|k| Vec4::splat(b.min[k])), max: [0, 1, 2].map(|k| Vec4::splat(b.max[k])) }
    }
}

/// The nearest-neighbour search structure over the active clusters (positions in Morton
/// order): buckets of `WIDTH` consecutive positions under a complete `WIDTH`-ary tree (heap
/// layout, root 0, children of node v at `WIDTH v + 1 ..= WIDTH v + WIDTH`) whose nodes hold
/// their children's boxes side by side, so that one query step bounds four subtrees (or
/// measures four clusters) at once. An empty box marks a position without a cluster.
struct SearchTree {
    /// Inner nodes; node `inner + k` is bucket k.
    inner: usize,
    /// Tree levels below the root (the buckets' level).
    depth: u32,
    /// Children's boxes of each inner node.
    nodes: Vec<Box4>,
    /// Cluster boxes of each bucket.
    buckets: Vec<Box4>,
    /// Cluster boxes by position, padded with empty boxes.
    elems: Vec<Aabb>,
}

/// `(distance, position)` of a candidate; smaller is nearer (positions break ties).
type Candidate = (f32, u32);

/// Queries searched together by [`SearchTree::nearest_packet`]: `GROUPS` groups of four SIMD
/// lanes, one lane per query. On the Stanford dragon packets of 8 and 12 measured alike, 4
/// and 16 slower (docs/performance.md).
const GROUPS: usize = 2;
const PACKET: usize = 4 * GROUPS;

/// One value per query of a packet.
type PacketLanes = [Vec4; GROUPS];

/// Bit k set where `cmp` holds for query k's lanes of `a` and `b`.
#[inline]
fn packet_mask(a: &PacketLanes, b: &PacketLanes, cmp: fn(Vec4, Vec4) -> glam::BVec4A) -> u32 {
    let mut mask = 0;
    for g in 0..GROUPS {
        mask |= cmp(a[g], b[g]).bitmask() << (4 * g);
    }
    mask
}

/// A node waiting in a packet search: its lower bound for each query, and the queries still
/// open when it was pushed (a node pruned for a query stays pruned for it below: the bounds
/// grow towards the leaves and the bests only shrink).
#[derive(Clone, Copy)]
struct PacketEntry {
    bounds: PacketLanes,
    node: u32,
    open: u32,
}

/// Inserts `x` into the first `count` entries of `kept`, sorted by increasing bound (an equal
/// bound after the earlier ones), and counts it.
#[inline]
fn insert_by_bound(kept: &mut [(f32, usize); WIDTH], count: &mut usize, x: (f32, usize)) {
    let mut k = *count;
    while k > 0 && kept[k - 1].0 > x.0 {
        kept[k] = kept[k - 1];
        k -= 1;
    }
    kept[k] = x;
    *count += 1;
}

#[inline]
fn nearer(d: f32, j: u32, best: Candidate) -> bool {
    d < best.0 || (d == best.0 && j < best.1)
}

impl SearchTree {
    fn new() -> Self {
        SearchTree { inner: 0, depth: 0, nodes: Vec::new(), buckets: Vec::new(), elems: Vec::new() }
    }

    /// Rebuilds the tree over `boxes`, reusing the allocations.
    fn rebuild(&mut self, boxes: &[Aabb]) {
        let mut depth = 1u32;
        while WIDTH.pow(depth) * WIDTH < boxes.len() {
            depth += 1;
        }
        let bucket_count = WIDTH.pow(depth);
        self.depth = depth;
        self.inner = (bucket_count - 1) / (WIDTH - 1);
        self.elems.clear();
        self.elems.extend_from_slice(boxes);
        self.elems.resize(bucket_count * WIDTH, Aabb::EMPTY);
        let parallel = boxes.len() >= 1 << 14;
        self.buckets.clear();
        if parallel {
            self.elems.par_chunks(WIDTH).map(Box4::of).collect_into_vec(&mut self.buckets);
        } else {
            self.buckets.extend(self.elems.chunks(WIDTH).map(Box4::of));
        }
        self.nodes.clear();
        self.nodes.resize(self.inner, Box4::EMPTY);
        // levels bottom-up; level l starts at (WIDTH^l − 1) / (WIDTH − 1)
        for level in (0..depth).rev() {
            let start = (WIDTH.pow(level) - 1) / (WIDTH - 1);
            let end = start + WIDTH.pow(level);
            let (upper, lower) = self.nodes.split_at_mut(end);
            let children: &[Box4] = if level + 1 == depth { &self.buckets } else { &lower[..] };
            let fill = |(k, node): (usize, &mut Box4)| {
                let lanes: [Aabb; WIDTH] = std::array::from_fn(|c| children[WIDTH * k + c].bounds());
                *node = Box4::of(&lanes);
            };
            if parallel && end - start >= 1024 {
                upper[start..end].par_iter_mut().enumerate().for_each(fill);
            } else {
                upper[start..end].iter_mut().enumerate().for_each(fill);
            }
        }
    }

    /// Sets the box at `pos` (empty: no cluster) and refits the bucket and its ancestors.
    fn set(&mut self, pos: usize, bounds: Aabb) {
        self.elems[pos] = bounds;
        let bucket = pos / WIDTH;
        self.buckets[bucket].set(pos % WIDTH, &bounds);
        let mut child = self.inner + bucket;
        let mut b = self.buckets[bucket].bounds();
        while child > 0 {
            let parent = (child - 1) / WIDTH;
            self.nodes[parent].set((child - 1) % WIDTH, &b);
            b = self.nodes[parent].bounds();
            child = parent;
        }
    }

    /// The first position under node `node`.
    #[inline]
    fn first_position(&self, node: usize) -> u32 {
        // level l holds nodes (4^l − 1) / 3 .. (4^(l+1) − 1) / 3, so 3 node + 1 ∈ [4^l, 4^(l+1))
        let x = (WIDTH - 1) * node + 1;
        let level = (usize::BITS - 1 - x.leading_zeros()) / 2;
        let offset = node - (WIDTH.pow(level) - 1) / (WIDTH - 1);
        ((offset << (2 * (self.depth - level))) * WIDTH) as u32
    }

    /// Whether nothing under `node`, whose lower bound is `bound`, can beat `best`.
    #[inline]
    fn pruned(&self, node: usize, bound: f32, best: Candidate) -> bool {
        bound > best.0 || (bound == best.0 && self.first_position(node) > best.1)
    }

    /// The nearest cluster to the one at position `own` under the order (distance, position),
    /// other than itself; `best` is a candidate known beforehand (or `(∞, NONE)`), returned if
    /// nothing nearer exists. `stack` is scratch space.
    fn nearest(&self, own: usize, mut best: Candidate, stack: &mut Vec<(u32, f32)>) -> Candidate {
        let q = Box4::splat(&self.elems[own]);
        stack.clear();
        stack.push((0, 0.0));
        while let Some((node, bound)) = stack.pop() {
            let node = node as usize;
            if self.pruned(node, bound, best) {
                continue;
            }
            if node >= self.inner {
                let bucket = node - self.inner;
                let b = &self.buckets[bucket];
                let d = b.distances(&q);
                let mut lanes = d.cmple(Vec4::splat(best.0)).bitmask() & b.occupied();
                if own / WIDTH == bucket {
                    lanes &= !(1 << (own % WIDTH));
                }
                let d = d.to_array();
                while lanes != 0 {
                    let lane = lanes.trailing_zeros() as usize;
                    lanes &= lanes - 1;
                    let j = (bucket * WIDTH + lane) as u32;
                    if nearer(d[lane], j, best) {
                        best = (d[lane], j);
                    }
                }
                continue;
            }
            let bounds = self.nodes[node].lower_bounds(&q);
            let mut lanes = bounds.cmple(Vec4::splat(best.0)).bitmask();
            let bounds = bounds.to_array();
            // surviving children by increasing bound (lower lane first on ties)
            let mut kept = [(0f32, 0usize); WIDTH];
            let mut count = 0;
            while lanes != 0 {
                let lane = lanes.trailing_zeros() as usize;
                lanes &= lanes - 1;
                let child = WIDTH * node + 1 + lane;
                let d = bounds[lane];
                // an empty child's bound is +∞; a search whose best is +∞ must still skip it
                if self.pruned(child, d, best) || (d == f32::INFINITY && self.child_empty(node, lane)) {
                    continue;
                }
                insert_by_bound(&mut kept, &mut count, (d, child));
            }
            // the nearest is searched first
            for &(d, child) in kept[..count].iter().rev() {
                stack.push((child as u32, d));
            }
        }
        best
    }

    /// [`SearchTree::nearest`] for the clusters at positions `owns` (at most [`PACKET`]),
    /// `starts` their candidates known beforehand: one walk of the tree for all of them. A
    /// node is visited while any query may find a nearer cluster under it, and the queries
    /// still open there are evaluated together (each against its own best, so each result is
    /// exactly what its own search returns). Consecutive positions lie close together, so
    /// their searches visit mostly the same nodes, and the walk's branches and loads are paid
    /// once for all of them.
    fn nearest_packet(
        &self,
        owns: &[usize],
        starts: &[Candidate],
        stack: &mut Vec<PacketEntry>,
    ) -> [Candidate; PACKET] {
        let p = owns.len();
        debug_assert!((1..=PACKET).contains(&p) && starts.len() == p);
        let mut qs = [Box4::EMPTY; PACKET];
        let mut best = [(f32::INFINITY, NONE); PACKET];
        for k in 0..p {
            qs[k] = Box4::splat(&self.elems[owns[k]]);
            best[k] = starts[k];
        }
        stack.clear();
        stack.push(PacketEntry { bounds: [Vec4::ZERO; GROUPS], node: 0, open: (1 << p) - 1 });
        while let Some(e) = stack.pop() {
            let node = e.node as usize;
            // the queries for which the node is not pruned (see `pruned`)
            let best_d: PacketLanes =
                std::array::from_fn(|g| Vec4::from_array(std::array::from_fn(|l| best[4 * g + l].0)));
            let mut open = packet_mask(&e.bounds, &best_d, Vec4::cmplt) & e.open;
            let mut ties = packet_mask(&e.bounds, &best_d, Vec4::cmpeq) & e.open;
            if ties != 0 {
                let first = self.first_position(node);
                while ties != 0 {
                    let k = ties.trailing_zeros() as usize;
                    ties &= ties - 1;
                    if first <= best[k].1 {
                        open |= 1 << k;
                    }
                }
            }
            if open == 0 {
                continue;
            }
            if node >= self.inner {
                let bucket = node - self.inner;
                let b = &self.buckets[bucket];
                let occupied = b.occupied();
                // every query's distances (as for the bounds below), then the few lanes that
                // are at least as near as an open query's best
                let d: [Vec4; PACKET] = std::array::from_fn(|k| b.distances(&qs[k]));
                let lanes: [u32; PACKET] = std::array::from_fn(|k| {
                    let own =
                        if owns.get(k).is_some_and(|&o| o / WIDTH == bucket) { 1 << (owns[k] % WIDTH) } else { 0 };
                    let open = 0u32.wrapping_sub((open >> k) & 1);
                    d[k].cmple(Vec4::splat(best[k].0)).bitmask() & occupied & !own & open
                });
                if lanes.iter().all(|&l| l == 0) {
                    continue;
                }
                for k in 0..p {
                    let mut lanes = lanes[k];
                    let d = d[k].to_array();
                    while lanes != 0 {
                        let lane = lanes.trailing_zeros() as usize;
                        lanes &= lanes - 1;
                        let j = (bucket * WIDTH + lane) as u32;
                        if nearer(d[lane], j, best[k]) {
                            best[k] = (d[lane], j);
                        }
                    }
                }
                continue;
            }
            let children = &self.nodes[node];
            let occupied = children.occupied();
            // Every query's four bounds (closed and missing queries too: evaluating them costs
            // less than branching around them), transposed to each child's bounds for the
            // queries, and per child the open queries that keep it.
            let per_query: [Mat4; GROUPS] = std::array::from_fn(|g| {
                Mat4::from_cols(
                    children.lower_bounds(&qs[4 * g]),
                    children.lower_bounds(&qs[4 * g + 1]),
                    children.lower_bounds(&qs[4 * g + 2]),
                    children.lower_bounds(&qs[4 * g + 3]),
                )
                .transpose()
            });
            let per_child: [PacketLanes; WIDTH] = std::array::from_fn(|c| std::array::from_fn(|g| per_query[g].col(c)));
            let keep: [u32; WIDTH] = std::array::from_fn(|c| {
                let occupied = 0u32.wrapping_sub((occupied >> c) & 1);
                packet_mask(&per_child[c], &best_d, Vec4::cmple) & open & occupied
            });
            // the kept children by increasing smallest bound (only the order of the walk)
            let mut kept = [(0f32, 0usize); WIDTH];
            let mut count = 0;
            for (c, &queries) in keep.iter().enumerate() {
                if queries == 0 {
                    continue;
                }
                let d = per_child[c].iter().fold(Vec4::INFINITY, |m, &v| m.min(v)).min_element();
                insert_by_bound(&mut kept, &mut count, (d, c));
            }
            for &(_, c) in kept[..count].iter().rev() {
                stack.push(PacketEntry { bounds: per_child[c], node: (WIDTH * node + 1 + c) as u32, open: keep[c] });
            }
        }
        best
    }

    /// Whether child `c` of inner node `node` holds no cluster.
    #[inline]
    fn child_empty(&self, node: usize, c: usize) -> bool {
        self.nodes[node].min[0][c] > self.nodes[node].max[0][c]
    }

    /// The best of `best` and the clusters at `candidates` (positions; out of range, `own`
    /// and empty ones are skipped).
    #[inline]
    fn seed(&self, own: usize, candidates: impl IntoIterator<Item = usize>, mut best: Candidate) -> Candidate {
        let q = &self.elems[own];
        for j in candidates {
            if j != own && j < self.elems.len() && !self.elems[j].is_empty() {
                let d = cluster_distance(q, &self.elems[j]);
                if nearer(d, j as u32, best) {
                    best = (d, j as u32);
                }
            }
        }
        best
    }
}

/// The active clusters of a round, by position (Morton order of their lowest leaf).
#[derive(Default)]
struct Active {
    boxes: Vec<Aabb>,
    /// Creation id (leaves `0..n`, merge k makes `n + k`).
    ids: Vec<u32>,
    /// Morton rank of the lowest leaf: ties between equal distances go to lower keys.
    keys: Vec<u32>,
    /// Nearest neighbour `(distance, position)`, valid where `hint` is `FRESH`.
    nn: Vec<Candidate>,
    /// `FRESH` where `nn` holds, otherwise the position of a cluster to try first (or `NONE`).
    hint: Vec<u32>,
}

/// `hint` value of a cluster whose nearest neighbour is known.
const FRESH: u32 = u32::MAX - 1;

/// The clustering in rounds: the nearest neighbour of every active cluster whose neighbour is
/// not known (in parallel), then every mutual pair merges (in position order), then the
/// positions are compacted. A cluster's neighbour stays valid while that neighbour is active:
/// by reducibility a merged cluster is never nearer than the nearer of its parts.
fn reciprocal_rounds(boxes: &[Aabb]) -> Vec<Merge> {
    let n = boxes.len();
    let refs: Vec<Reference> = boxes.iter().enumerate().map(|(i, b)| Reference { tri: i as u32, bounds: *b }).collect();
    let (_, order) = crate::builders::lbvh::sorted_morton_codes(&refs, 21);
    drop(refs);
    let mut cur = Active {
        boxes: order.iter().map(|&c| boxes[c as usize]).collect(),
        ids: order,
        keys: (0..n as u32).collect(),
        nn: vec![(f32::INFINITY, NONE); n],
        hint: vec![NONE; n],
    };
    let mut next = Active::default();
    let mut merges: Vec<Merge> = Vec::with_capacity(n - 1);
    let mut tree = SearchTree::new();
    let mut scratch = Scratch::default();
    let mut todo: Vec<u32> = (0..n as u32).collect();
    while cur.boxes.len() > 1 {
        let m = cur.boxes.len();
        if m < CHAIN_BELOW {
            break;
        }
        tree.rebuild(&cur.boxes);
        let found: Vec<[Candidate; PACKET]> = todo
            .par_chunks(PACKET)
            .with_min_len(QUERY_GRAIN / PACKET)
            .map_init(Vec::new, |stack, packet| {
                let mut owns = [0usize; PACKET];
                let mut starts = [(f32::INFINITY, NONE); PACKET];
                for (k, &i) in packet.iter().enumerate() {
                    let i = i as usize;
                    let h = cur.hint[i] as usize;
                    owns[k] = i;
                    starts[k] = tree.seed(i, [h, i.wrapping_sub(1), i + 1], (f32::INFINITY, NONE));
                }
                let p = packet.len();
                tree.nearest_packet(&owns[..p], &starts[..p], stack)
            })
            .collect();
        for (packet, f) in todo.chunks(PACKET).zip(&found) {
            for (&i, &c) in packet.iter().zip(f) {
                cur.nn[i as usize] = c;
            }
        }
        let pairs = merge_mutual_pairs(&cur, n, &mut merges, &mut next, &mut todo, &mut scratch);
        std::mem::swap(&mut cur, &mut next);
        if pairs * SPARSE_ROUND < m {
            break;
        }
    }
    if cur.boxes.len() > 1 {
        nearest_neighbour_chain(&cur, &mut tree, n, &mut merges);
    }
    merges
}

/// What a position does in a round: it merges with a higher position, with a lower one, or
/// stays single.
const SINGLE: u8 = 0;
const LOWER: u8 = 1;
const UPPER: u8 = 2;

/// Positions per chunk of the parallel prefix counts of [`merge_mutual_pairs`].
const COMPACT_CHUNK: usize = 1 << 14;

/// Per-position arrays of [`merge_mutual_pairs`], kept between rounds.
#[derive(Default)]
struct Scratch {
    role: Vec<u8>,
    /// Position in the next round (positions that survive: every single one and the lower end
    /// of each pair, whose cluster is the merged one).
    new_pos: Vec<u32>,
    /// Rank among the round's pairs, for lower ends.
    pair_rank: Vec<u32>,
    /// The position of each next-round position in this round.
    kept: Vec<u32>,
}

/// Merges every mutual pair of `cur` (in position order: merge ids follow the lower ends'
/// positions), writes the next round's clusters to `next` in position order and the positions
/// whose neighbour must be searched to `todo` (the merged clusters and those whose neighbour
/// merged); returns the number of pairs. Every step is a parallel map or a prefix count in
/// fixed chunks, so the result does not depend on the thread count.
fn merge_mutual_pairs(
    cur: &Active,
    n: usize,
    merges: &mut Vec<Merge>,
    next: &mut Active,
    todo: &mut Vec<u32>,
    scratch: &mut Scratch,
) -> usize {
    let m = cur.boxes.len();
    let nn = &cur.nn;
    let Scratch { role, new_pos, pair_rank, kept } = scratch;
    (0..m)
        .into_par_iter()
        .with_min_len(COMPACT_CHUNK)
        .map(|i| {
            let j = nn[i].1 as usize;
            match (nn[j].1 as usize == i, j > i) {
                (false, _) => SINGLE,
                (true, true) => LOWER,
                (true, false) => UPPER,
            }
        })
        .collect_into_vec(role);
    // exclusive prefix counts of the surviving positions and of the pairs, chunk by chunk
    let counts: Vec<(u32, u32)> = role
        .par_chunks(COMPACT_CHUNK)
        .map(|c| (c.iter().filter(|&&r| r != UPPER).count() as u32, c.iter().filter(|&&r| r == LOWER).count() as u32))
        .collect();
    let mut starts = Vec::with_capacity(counts.len());
    let (mut survivors, mut pairs) = (0u32, 0u32);
    for &(s, p) in &counts {
        starts.push((survivors, pairs));
        survivors += s;
        pairs += p;
    }
    new_pos.resize(m, NONE);
    pair_rank.resize(m, NONE);
    new_pos
        .par_chunks_mut(COMPACT_CHUNK)
        .zip(pair_rank.par_chunks_mut(COMPACT_CHUNK))
        .zip(role.par_chunks(COMPACT_CHUNK))
        .zip(&starts)
        .for_each(|(((new_pos, pair_rank), role), &(mut s, mut p))| {
            for ((new_pos, pair_rank), &r) in new_pos.iter_mut().zip(pair_rank.iter_mut()).zip(role) {
                if r != UPPER {
                    *new_pos = s;
                    s += 1;
                }
                if r == LOWER {
                    *pair_rank = p;
                    p += 1;
                }
            }
        });
    let (role, new_pos, pair_rank) = (&*role, &*new_pos, &*pair_rank);
    // an upper end's cluster lives on at its lower end's new position
    let pos_of = |t: usize| if role[t] == UPPER { new_pos[nn[t].1 as usize] } else { new_pos[t] };
    kept.clear();
    kept.par_extend((0..m as u32).into_par_iter().filter(|&i| role[i as usize] != UPPER));
    let kept = &*kept;
    let base = (n + merges.len()) as u32;
    kept.par_iter()
        .map(|&i| {
            let i = i as usize;
            if role[i] == LOWER {
                cur.boxes[i].union(&cur.boxes[nn[i].1 as usize])
            } else {
                cur.boxes[i]
            }
        })
        .collect_into_vec(&mut next.boxes);
    kept.par_iter()
        .map(|&i| if role[i as usize] == LOWER { base + pair_rank[i as usize] } else { cur.ids[i as usize] })
        .collect_into_vec(&mut next.ids);
    kept.par_iter().map(|&i| cur.keys[i as usize]).collect_into_vec(&mut next.keys);
    // a single cluster keeps its neighbour if that one stays single; the merged cluster of a
    // neighbour that merged is a good first guess
    let neighbour = |i: usize| -> (Candidate, u32) {
        let (d, t) = nn[i];
        match (role[i], role[t as usize]) {
            (SINGLE, SINGLE) => ((d, new_pos[t as usize]), FRESH),
            (SINGLE, _) => ((f32::INFINITY, NONE), pos_of(t as usize)),
            _ => ((f32::INFINITY, NONE), NONE),
        }
    };
    kept.par_iter().map(|&i| neighbour(i as usize)).unzip_into_vecs(&mut next.nn, &mut next.hint);
    todo.clear();
    todo.par_extend((0..kept.len() as u32).into_par_iter().filter(|&k| next.hint[k as usize] != FRESH));
    let new_merges: Vec<Merge> = kept
        .par_iter()
        .filter(|&&i| role[i as usize] == LOWER)
        .map(|&i| {
            let (i, j) = (i as usize, nn[i as usize].1 as usize);
            Merge { a: cur.ids[i], b: cur.ids[j], distance: nn[i].0, keys: (cur.keys[i], cur.keys[j]) }
        })
        .collect();
    merges.extend(new_merges);
    pairs as usize
}

/// The nearest-neighbour chain over the active clusters `act` (Walter et al. 2008): follow
/// nearest neighbours until two clusters are each other's nearest, merge them (the merged
/// cluster takes the lower position, the tree is refitted), repeat. Under the strict order
/// (distance, position) every chain step is strictly nearer, so the chain ends in a mutual pair.
fn nearest_neighbour_chain(act: &Active, tree: &mut SearchTree, n: usize, merges: &mut Vec<Merge>) {
    let m = act.boxes.len();
    tree.rebuild(&act.boxes);
    let mut ids = act.ids.clone();
    let mut chain: Vec<u32> = Vec::new();
    let mut stack: Vec<(u32, f32)> = Vec::new();
    let mut cursor = 0usize; // the lowest position that may still hold a cluster
    for _ in 1..m {
        loop {
            if chain.is_empty() {
                while tree.elems[cursor].is_empty() {
                    cursor += 1;
                }
                chain.push(cursor as u32);
            }
            let a = *chain.last().expect("chain is not empty") as usize;
            let previous = if chain.len() >= 2 { chain[chain.len() - 2] as usize } else { NONE as usize };
            let start = tree.seed(a, [previous], (f32::INFINITY, NONE));
            let (distance, b) = tree.nearest(a, start, &mut stack);
            assert_ne!(b, NONE, "an active cluster always has a neighbour (another cluster is active)");
            let b = b as usize;
            if b != previous {
                chain.push(b as u32);
                continue;
            }
            chain.truncate(chain.len() - 2);
            let (lo, hi) = (a.min(b), a.max(b));
            let c = (n + merges.len()) as u32;
            merges.push(Merge { a: ids[lo], b: ids[hi], distance, keys: (act.keys[lo], act.keys[hi]) });
            let merged = tree.elems[lo].union(&tree.elems[hi]);
            tree.set(hi, Aabb::EMPTY);
            tree.set(lo, merged);
            ids[lo] = c;
            break;
        }
    }
}

/// The boxes of the clusters of a merge sequence over `refs`: the references' boxes, then one
/// union per merge.
fn merged_bounds(refs: &[Reference], merges: &[(u32, u32)]) -> Vec<Aabb> {
    let mut bounds: Vec<Aabb> = Vec::with_capacity(refs.len() + merges.len());
    bounds.extend(refs.iter().map(|r| r.bounds));
    for &(a, b) in merges {
        bounds.push(bounds[a as usize].union(&bounds[b as usize]));
    }
    bounds
}

/// The one-reference-per-leaf tree of a merge sequence over `refs` (cluster `i < n` is
/// `refs[i]`, merge k makes cluster `n + k`, the last merge is the root), in depth-first order
/// (pre-order, a merge's first cluster on the left): [`bvh_in_merge_order`], reordered.
/// `merges` must form one binary tree over all references.
pub fn bvh_from_merges(refs: Vec<Reference>, merges: &[(u32, u32)], info: BuildInfo) -> Bvh {
    let mut bvh = bvh_in_merge_order(refs, merges, info);
    bvh.reorder_depth_first();
    bvh
}

/// The tree of a merge sequence (see [`bvh_from_merges`]) laid out by cluster: node k is cluster 2n − 2 − k (the
/// root, the merges from the last to the first, then the leaves from reference n − 1 down to
/// reference 0, leaf `2n − 2 − i` holding `refs[i]`), so every child comes after its parent.
/// Linear passes only, for trees that are laid out anew anyway (the leaf collapse emits its
/// result depth-first).
pub fn bvh_in_merge_order(refs: Vec<Reference>, merges: &[(u32, u32)], info: BuildInfo) -> Bvh {
    let n = refs.len();
    assert!(n >= 1 && merges.len() == n - 1, "a merge tree over n references has n − 1 merges");
    let last = 2 * n - 2;
    let bounds = merged_bounds(&refs, merges);
    let nodes: Vec<Node> = (0..last + 1)
        .into_par_iter()
        .with_min_len(1 << 12)
        .map(|k| {
            let c = last - k;
            if c < n {
                Node::leaf(bounds[c], c as u32, 1)
            } else {
                let (a, b) = merges[c - n];
                Node::inner(bounds[c], (last - a as usize) as u32, (last - b as usize) as u32)
            }
        })
        .collect();
    Bvh { nodes, refs, info }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bvhq_core::rng::Rng;
    use bvhq_core::testing::{awkward_soup, random_soup};

    /// The nearest cluster to position `own` by brute force, under the order (distance,
    /// position), over the non-empty positions of `elems`.
    fn brute_nearest(elems: &[Aabb], own: usize) -> Candidate {
        let mut best = (f32::INFINITY, NONE);
        for (j, b) in elems.iter().enumerate() {
            if j != own && !b.is_empty() {
                let d = cluster_distance(&elems[own], b);
                if nearer(d, j as u32, best) {
                    best = (d, j as u32);
                }
            }
        }
        best
    }

    /// Box sets with many exactly tied distances (corners on a coarse grid, duplicates),
    /// degenerate boxes, and coordinates whose areas overflow f32 (+∞ distances).
    fn box_sets() -> Vec<Vec<Aabb>> {
        let of = |scene: bvhq_core::Scene| (0..scene.triangle_count()).map(|t| scene.triangle_bounds(t)).collect();
        let mut sets: Vec<Vec<Aabb>> = vec![of(random_soup(300, 0.05, 7)), of(awkward_soup(200, 3))];
        let mut r = Rng::new(11);
        let grid = |r: &mut Rng| Vec3::new(r.below(6) as f32, r.below(6) as f32, r.below(6) as f32);
        sets.push(
            (0..250)
                .map(|_| {
                    let (a, b) = (grid(&mut r), grid(&mut r));
                    Aabb::new(a.min(b), a.max(b))
                })
                .collect(),
        );
        sets.push(
            (0..120)
                .map(|k| {
                    let c = Vec3::splat(if k % 3 == 0 { 1e38 } else { -1e38 }) * (k % 5) as f32 / 4.0;
                    Aabb::new(c, c + Vec3::splat((k % 2) as f32))
                })
                .collect(),
        );
        sets
    }

    #[test]
    fn packet_queries_equal_single_queries_and_brute_force() {
        let mut r = Rng::new(5);
        let (mut single_stack, mut packet_stack) = (Vec::new(), Vec::new());
        for boxes in box_sets() {
            let mut tree = SearchTree::new();
            tree.rebuild(&boxes);
            // some positions without a cluster, as after merges
            for pos in (3..boxes.len()).step_by(7) {
                tree.set(pos, Aabb::EMPTY);
            }
            let active: Vec<usize> = (0..boxes.len()).filter(|&i| !tree.elems[i].is_empty()).collect();
            for seeded in [false, true] {
                let start = |i: usize| {
                    if seeded {
                        tree.seed(i, [i.wrapping_sub(1), i + 1], (f32::INFINITY, NONE))
                    } else {
                        (f32::INFINITY, NONE)
                    }
                };
                // consecutive packets of every size, then packets of scattered positions
                let mut packets: Vec<Vec<usize>> = Vec::new();
                for size in 1..=PACKET {
                    packets.extend(active.chunks(size).map(<[usize]>::to_vec));
                }
                for _ in 0..active.len() {
                    let size = 1 + r.below(PACKET as u64) as usize;
                    packets.push((0..size).map(|_| active[r.below(active.len() as u64) as usize]).collect());
                }
                for owns in packets {
                    let starts: Vec<Candidate> = owns.iter().map(|&i| start(i)).collect();
                    let together = tree.nearest_packet(&owns, &starts, &mut packet_stack);
                    for (k, &own) in owns.iter().enumerate() {
                        let alone = tree.nearest(own, starts[k], &mut single_stack);
                        let expected = brute_nearest(&tree.elems, own);
                        assert_eq!(alone, expected, "single query at {own}");
                        assert_eq!(together[k], expected, "query {k} of packet {owns:?}");
                    }
                }
            }
        }
    }
}
