//! Full-sweep SAH builder: the BBVH of Aila, Karras & Laine (HPG 2013), after MacDonald &
//! Booth, *Heuristics for Ray Tracing Using Space Subdivision* (1990), as in NVIDIA's
//! ray-traversal framework.
//!
//! Per node and axis, references are ordered by centroid (ties by reference index, which is
//! the triangle id for plain triangle references); suffix boxes are swept right to left and
//! every prefix split k is priced C_inn·A + C_tri·(A_L·N_L + A_R·N_R), against the leaf cost
//! C_tri·A·N. A node becomes a leaf when N ≤ 1, or when the leaf is cheapest and
//! N ≤ max_leaf_size; otherwise it is split at the cheapest split. Defaults: max_leaf_size 8,
//! C_inn 1.2 (per inner node: the paper's constant, not NVIDIA's 2 × per-box cost), C_tri 1.0,
//! max_depth 64. At max_depth, and in nodes whose box has zero area, nodes larger than
//! max_leaf_size are split at the object median of their largest axis, so every leaf
//! respects max_leaf_size and recursion stays bounded.
//!
//! Speed (the tree is the same as a plain per-node sort-and-sweep gives, bit for bit):
//! - the three centroid orders are radix sorted once ([`radix_sort_pairs`], 4 passes) and
//!   partitioned stably at every node, O(N log N) in all, with no per-node sorting;
//! - each order is kept as 32-byte SIMD boxes (two `Vec3A`) beside a u32 id array, so the
//!   sweeps read one aligned stream per axis;
//! - the three axes are swept in one loop (right-to-left suffix half areas into f32 arrays,
//!   then left-to-right pricing): their running boxes are independent dependency chains that
//!   the CPU overlaps, and the counts convert through i32 (one instruction);
//! - the two other orders are partitioned out of place into a spare buffer per axis (the
//!   order and its spare then trade places, so nothing is copied back), one store per
//!   reference at a position picked without a branch; child boxes come from the chosen order
//!   and the leaves write their ids (x order) into the output order;
//! - nodes are appended in depth-first pre-order as they are made, so there is no slot array
//!   to fill and compact; with more than one thread, subtrees above a size threshold and the
//!   two partitions of large nodes run in parallel (rayon::join), a right subtree built into
//!   its own array and appended after the left one, so the tree does not depend on timing.

use crate::common::{build_info, radix_sort_pairs, triangle_references};
use crate::params::{invalid, BuildError, Params};
use crate::{BuilderParams, ParamBuilder};
use bvhq_core::{Aabb, Bvh, Node, NodeKind, Reference, Scene};
use glam::Vec3A;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::sync::atomic::{AtomicBool, Ordering};

/// Parameters of the `sweep_sah` builder (MacDonald & Booth 1990; the paper's BBVH): top-down
/// full-sweep SAH object splits.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepSahParams {
    /// The largest leaf, in references (1..=64).
    pub max_leaf_size: u32,
    /// SAH cost of an inner node (the paper's C_inn).
    pub c_inn: f64,
    /// SAH cost of one triangle test (the paper's C_tri).
    pub c_tri: f64,
    /// Depth from which nodes are no longer split by the SAH (0..=1024).
    pub max_depth: u32,
}

impl Default for SweepSahParams {
    fn default() -> Self {
        SweepSahParams { max_leaf_size: 8, c_inn: bvhq_core::C_INN, c_tri: bvhq_core::C_TRI, max_depth: 64 }
    }
}

/// Range checks shared by the SAH builders.
pub(crate) fn check_sah_params(
    builder: &str,
    max_leaf_size: u32,
    c_inn: f64,
    c_tri: f64,
    max_depth: u32,
) -> Result<(), BuildError> {
    if !(1..=64).contains(&max_leaf_size) {
        return Err(invalid(builder, "max_leaf_size", max_leaf_size, "must be in 1..=64"));
    }
    for (name, v) in [("c_inn", c_inn), ("c_tri", c_tri)] {
        if !(v.is_finite() && v > 0.0 && v <= 1e6) {
            return Err(invalid(builder, name, v, "must be finite and in (0, 1e6]"));
        }
    }
    if max_depth > 1024 {
        return Err(invalid(builder, "max_depth", max_depth, "must be in 0..=1024"));
    }
    Ok(())
}

impl Params for SweepSahParams {
    fn check(&self, builder: &str) -> Result<(), BuildError> {
        check_sah_params(builder, self.max_leaf_size, self.c_inn, self.c_tri, self.max_depth)
    }
}

/// The `sweep_sah` builder.
pub type SweepSah = ParamBuilder<SweepSahParams>;

impl BuilderParams for SweepSahParams {
    const NAME: &'static str = "sweep_sah";

    fn build_checked(&self, scene: &Scene) -> Result<Bvh, BuildError> {
        let refs = triangle_references(scene);
        Ok(sweep_sah_from_refs(scene, refs, self, Self::NAME, self.to_json(), false))
    }
}

/// The decision at one node, shared with the binned builder.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Decision {
    Leaf,
    /// Split by the SAH at the best split found.
    Sah,
    /// Split at the object median (depth limit or zero-area node).
    Median,
}

/// Leaf, SAH split or median split for a node of `n` references whose box has half area
/// `half_area`, given the best split's Σ A_child·N_child (half areas) `best_split`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn decide(
    n: usize,
    depth: u32,
    half_area: f32,
    best_split: f32,
    max_leaf_size: u32,
    max_depth: u32,
    c_inn: f64,
    c_tri: f64,
) -> Decision {
    let fits = n <= max_leaf_size as usize;
    if n <= 1 {
        return Decision::Leaf;
    }
    if depth >= max_depth || half_area.is_nan() || half_area <= 0.0 || !best_split.is_finite() {
        return if fits { Decision::Leaf } else { Decision::Median };
    }
    let leaf_cost = c_tri * n as f64 * half_area as f64;
    let split_cost = c_inn * half_area as f64 + c_tri * best_split as f64;
    if fits && leaf_cost <= split_cost {
        Decision::Leaf
    } else {
        Decision::Sah
    }
}

/// Subtrees with at least this many references are built in parallel with their sibling
/// (when the pool has more than one thread).
const PARALLEL_SUBTREE: usize = 4096;

/// Order-preserving u32 image of an f32 (−0 taken as +0).
#[inline]
fn sortable_bits(x: f32) -> u32 {
    let b = (x + 0.0).to_bits();
    if b & 0x8000_0000 != 0 {
        !b
    } else {
        b | 0x8000_0000
    }
}

/// A reference box in two SIMD registers (32 bytes, aligned): what the sweeps read.
#[derive(Clone, Copy, Debug)]
struct ItemBox {
    min: Vec3A,
    max: Vec3A,
}

impl ItemBox {
    const EMPTY: ItemBox = ItemBox { min: Vec3A::INFINITY, max: Vec3A::NEG_INFINITY };

    #[inline]
    fn union(self, b: ItemBox) -> ItemBox {
        ItemBox { min: self.min.min(b.min), max: self.max.max(b.max) }
    }

    fn to_aabb(self) -> Aabb {
        Aabb::new(self.min.into(), self.max.into())
    }
}

/// Half area of a box known to be non-empty, in the same f32 operations as [`Aabb::half_area`].
#[inline]
fn half_area(min: Vec3A, max: Vec3A) -> f32 {
    let d = max - min;
    d.x * d.y + d.y * d.z + d.z * d.x
}

/// Union of a run of boxes, two accumulators to halve the dependency chain.
fn union_of(boxes: &[ItemBox]) -> ItemBox {
    let (mut a, mut b) = (ItemBox::EMPTY, ItemBox::EMPTY);
    let mut pairs = boxes.chunks_exact(2);
    for p in &mut pairs {
        a = a.union(p[0]);
        b = b.union(p[1]);
    }
    for &x in pairs.remainder() {
        a = a.union(x);
    }
    a.union(b)
}

/// The references ordered by centroid on `axis`, ties by reference index: (boxes, ids).
fn sorted_by_centroid(refs: &[Reference], axis: usize) -> (Vec<ItemBox>, Vec<u32>) {
    let pairs: Vec<u64> = refs
        .par_iter()
        .enumerate()
        .map(|(i, r)| ((i as u64) << 32) | sortable_bits(r.bounds.center()[axis]) as u64)
        .collect();
    radix_sort_pairs(pairs, 32)
        .into_par_iter()
        .map(|pair| {
            let id = (pair >> 32) as u32;
            let b = refs[id as usize].bounds;
            (ItemBox { min: b.min.into(), max: b.max.into() }, id)
        })
        .unzip()
}

struct Context<'a> {
    params: &'a SweepSahParams,
    /// Per reference id: true when it goes to the left child of the node being split.
    goes_left: &'a [AtomicBool],
    /// More than one thread in the pool: fork subtrees and partitions.
    parallel: bool,
}

/// One axis order of a node's references: boxes and reference ids, in the same order.
struct AxisOrder<'a> {
    boxes: &'a mut [ItemBox],
    ids: &'a mut [u32],
}

impl<'a> AxisOrder<'a> {
    fn split_at(self, k: usize) -> (AxisOrder<'a>, AxisOrder<'a>) {
        let (bl, br) = self.boxes.split_at_mut(k);
        let (il, ir) = self.ids.split_at_mut(k);
        (AxisOrder { boxes: bl, ids: il }, AxisOrder { boxes: br, ids: ir })
    }
}

/// A node's share of the working arrays (all over the same reference range): the references
/// in each axis order, a spare buffer per axis that the order is partitioned into (the two
/// then trade places), the suffix-area scratch of each axis, and the leaves' output ids.
struct NodeWork<'a> {
    axes: [AxisOrder<'a>; 3],
    spare: [AxisOrder<'a>; 3],
    suffix_area: [&'a mut [f32]; 3],
    /// The node's range of the output reference order (filled at the leaves).
    leaf_ids: &'a mut [u32],
    /// Index of the node's first reference in the whole reference range.
    ref_base: u32,
}

impl<'a> NodeWork<'a> {
    fn len(&self) -> usize {
        self.axes[0].ids.len()
    }

    /// The work of the two children when the first `k` references go left.
    fn split_at(self, k: usize) -> (NodeWork<'a>, NodeWork<'a>) {
        let [a0, a1, a2] = self.axes.map(|a| a.split_at(k));
        let [p0, p1, p2] = self.spare.map(|t| t.split_at(k));
        let [s0, s1, s2] = self.suffix_area.map(|s| s.split_at_mut(k));
        let (l, r) = self.leaf_ids.split_at_mut(k);
        let left = NodeWork {
            axes: [a0.0, a1.0, a2.0],
            spare: [p0.0, p1.0, p2.0],
            suffix_area: [s0.0, s1.0, s2.0],
            leaf_ids: l,
            ref_base: self.ref_base,
        };
        let right = NodeWork {
            axes: [a0.1, a1.1, a2.1],
            spare: [p0.1, p1.1, p2.1],
            suffix_area: [s0.1, s1.1, s2.1],
            leaf_ids: r,
            ref_base: self.ref_base + k as u32,
        };
        (left, right)
    }

    /// A leaf over the node's references, which go to the output in x-centroid order.
    fn leaf(self, bounds: Aabb) -> Node {
        self.leaf_ids.copy_from_slice(self.axes[0].ids);
        Node::leaf(bounds, self.ref_base, self.len() as u32)
    }
}

/// The cheapest prefix split of each axis order: (Σ A·N in half areas, k), where the left
/// child takes the first k references; the lowest k wins ties. The three axes are swept in
/// the same loop: their running boxes are independent dependency chains, so they overlap.
fn sweep_axes(boxes: [&[ItemBox]; 3], suffix_area: [&mut [f32]; 3]) -> [(f32, usize); 3] {
    let n = boxes[0].len();
    let [b0, b1, b2] = boxes;
    let [s0, s1, s2] = suffix_area;
    assert!(b1.len() == n && b2.len() == n && s0.len() == n && s1.len() == n && s2.len() == n);
    // Right to left: the half area of every suffix box, per axis.
    let (mut r0, mut r1, mut r2) = (ItemBox::EMPTY, ItemBox::EMPTY, ItemBox::EMPTY);
    for k in (1..n).rev() {
        r0 = r0.union(b0[k]);
        r1 = r1.union(b1[k]);
        r2 = r2.union(b2[k]);
        s0[k] = half_area(r0.min, r0.max);
        s1[k] = half_area(r1.min, r1.max);
        s2[k] = half_area(r2.min, r2.max);
    }
    // Left to right: price every split. Counts go through i32 (n < 2^31), which converts
    // exactly as usize would, in one instruction.
    let (mut l0, mut l1, mut l2) = (ItemBox::EMPTY, ItemBox::EMPTY, ItemBox::EMPTY);
    let mut best = [(f32::INFINITY, 0usize); 3];
    for k in 1..n {
        l0 = l0.union(b0[k - 1]);
        l1 = l1.union(b1[k - 1]);
        l2 = l2.union(b2[k - 1]);
        let (nl, nr) = (k as i32 as f32, (n - k) as i32 as f32);
        let c0 = half_area(l0.min, l0.max) * nl + s0[k] * nr;
        let c1 = half_area(l1.min, l1.max) * nl + s1[k] * nr;
        let c2 = half_area(l2.min, l2.max) * nl + s2[k] * nr;
        if c0 < best[0].0 {
            best[0] = (c0, k);
        }
        if c1 < best[1].0 {
            best[1] = (c1, k);
        }
        if c2 < best[2].0 {
            best[2] = (c2, k);
        }
    }
    best
}

/// Stable partition of one axis order by `goes_left` into `to`: the `left_count` references
/// that go left first, then the others, both in their order. Out of place, one store per
/// reference to a position picked without a branch (the side is data-dependent and badly
/// predicted).
fn partition_stable(from: &AxisOrder, to: &mut AxisOrder, left_count: usize, goes_left: &[AtomicBool]) {
    let n = from.ids.len();
    let (boxes, ids) = (&mut to.boxes[..n], &mut to.ids[..n]);
    let (mut next_left, mut next_right) = (0usize, left_count);
    for (b, &id) in from.boxes.iter().zip(from.ids.iter()) {
        let left = goes_left[id as usize].load(Ordering::Relaxed);
        let at = if left { next_left } else { next_right };
        boxes[at] = *b;
        ids[at] = id;
        next_left += left as usize;
        next_right += !left as usize;
    }
    debug_assert!(next_left == left_count && next_right == n);
}

/// Builds the subtree over `w` with box `bounds`, appending its nodes to `out` in depth-first
/// pre-order (node, left subtree, right subtree); child indices are positions in `out`.
fn build_node(ctx: &Context, w: NodeWork, bounds: Aabb, depth: u32, out: &mut Vec<Node>) {
    let n = w.len();
    let p = ctx.params;
    let me = out.len();
    if n <= 1 {
        out.push(w.leaf(bounds));
        return;
    }
    let mut best = [(f32::INFINITY, 0usize); 3];
    let mut w = w;
    if depth < p.max_depth && bounds.half_area() > 0.0 {
        let [a0, a1, a2] = &w.axes;
        let [s0, s1, s2] = &mut w.suffix_area;
        best = sweep_axes([&*a0.boxes, &*a1.boxes, &*a2.boxes], [&mut **s0, &mut **s1, &mut **s2]);
    }
    let mut axis = 0;
    for a in 1..3 {
        if best[a].0 < best[axis].0 {
            axis = a;
        }
    }
    let decision = decide(n, depth, bounds.half_area(), best[axis].0, p.max_leaf_size, p.max_depth, p.c_inn, p.c_tri);
    let split = match decision {
        Decision::Leaf => {
            out.push(w.leaf(bounds));
            return;
        }
        Decision::Sah => best[axis].1,
        Decision::Median => {
            axis = bounds.largest_axis();
            n / 2
        }
    };

    // Child boxes from the chosen order; mark the sides by reference id, then partition the
    // two other axis orders stably.
    let chosen = &w.axes[axis];
    let left_box = union_of(&chosen.boxes[..split]).to_aabb();
    let right_box = union_of(&chosen.boxes[split..]).to_aabb();
    let (left_ids, right_ids) = chosen.ids.split_at(split);
    for &id in left_ids {
        ctx.goes_left[id as usize].store(true, Ordering::Relaxed);
    }
    for &id in right_ids {
        ctx.goes_left[id as usize].store(false, Ordering::Relaxed);
    }
    let others = [(axis + 1) % 3, (axis + 2) % 3];
    {
        // The spares of the two other axes, as two distinct mutable borrows.
        let [sx, sy, sz] = &mut w.spare;
        let (to0, to1) = match axis {
            0 => (sy, sz),
            1 => (sz, sx),
            _ => (sx, sy),
        };
        let [o0, o1] = others.map(|a| &w.axes[a]);
        if ctx.parallel && n >= PARALLEL_SUBTREE {
            rayon::join(
                || partition_stable(o0, to0, split, ctx.goes_left),
                || partition_stable(o1, to1, split, ctx.goes_left),
            );
        } else {
            partition_stable(o0, to0, split, ctx.goes_left);
            partition_stable(o1, to1, split, ctx.goes_left);
        }
    }
    // The partitioned copies become the orders; the old ones become spares.
    for a in others {
        std::mem::swap(&mut w.axes[a], &mut w.spare[a]);
    }

    out.push(Node::inner(bounds, me as u32 + 1, 0));
    let (left, right) = w.split_at(split);
    let right_index = if ctx.parallel && n >= PARALLEL_SUBTREE {
        // The right subtree goes into its own array, numbered from 0, and is appended after
        // the left one: the same pre-order as a sequential build.
        let mut right_nodes = Vec::new();
        rayon::join(
            || build_node(ctx, left, left_box, depth + 1, out),
            || build_node(ctx, right, right_box, depth + 1, &mut right_nodes),
        );
        append_subtree(out, right_nodes)
    } else {
        build_node(ctx, left, left_box, depth + 1, out);
        let right_index = out.len() as u32;
        build_node(ctx, right, right_box, depth + 1, out);
        right_index
    };
    out[me].kind = NodeKind::Inner { left: me as u32 + 1, right: right_index };
}

/// Appends a subtree whose nodes are numbered from 0 to `out`, renumbering its children;
/// returns the index of its root in `out`.
pub(crate) fn append_subtree(out: &mut Vec<Node>, subtree: Vec<Node>) -> u32 {
    let base = out.len() as u32;
    out.extend(subtree.into_iter().map(|mut node| {
        if let NodeKind::Inner { left, right } = &mut node.kind {
            *left += base;
            *right += base;
        }
        node
    }));
    base
}

/// A full-sweep SAH tree over `refs` (which must not be empty). `builder_name`,
/// `builder_params` and `splits_references` go into the tree's [`bvhq_core::BuildInfo`].
pub fn sweep_sah_from_refs(
    scene: &Scene,
    refs: Vec<Reference>,
    params: &SweepSahParams,
    builder_name: &str,
    builder_params: serde_json::Value,
    splits_references: bool,
) -> Bvh {
    assert!(!refs.is_empty(), "sweep_sah_from_refs needs at least one reference");
    assert!(refs.len() < i32::MAX as usize, "sweep_sah_from_refs takes fewer than 2^31 references");
    let info = build_info(scene, builder_name, builder_params, Some(params.max_leaf_size), splits_references);
    let n = refs.len();
    let ((mut bx, mut ix), ((mut by, mut iy), (mut bz, mut iz))) = rayon::join(
        || sorted_by_centroid(&refs, 0),
        || rayon::join(|| sorted_by_centroid(&refs, 1), || sorted_by_centroid(&refs, 2)),
    );
    let bounds = bx.par_chunks(1 << 14).map(union_of).reduce(|| ItemBox::EMPTY, ItemBox::union).to_aabb();
    let parallel = rayon::current_num_threads() > 1;
    let mut spare_boxes = vec![ItemBox::EMPTY; 3 * n];
    let mut spare_ids = vec![0u32; 3 * n];
    let mut scratch = vec![0.0f32; 3 * n];
    let mut leaf_ids = vec![0u32; n];
    let goes_left: Vec<AtomicBool> = (0..n).map(|_| AtomicBool::new(false)).collect();
    let ctx = Context { params, goes_left: &goes_left, parallel };
    // A tree over n references has at most 2n − 1 nodes.
    let mut nodes = Vec::with_capacity(2 * n - 1);
    {
        let (s0, rest) = scratch.split_at_mut(n);
        let (s1, s2) = rest.split_at_mut(n);
        let (pb0, rest) = spare_boxes.split_at_mut(n);
        let (pb1, pb2) = rest.split_at_mut(n);
        let (pi0, rest) = spare_ids.split_at_mut(n);
        let (pi1, pi2) = rest.split_at_mut(n);
        let work = NodeWork {
            axes: [
                AxisOrder { boxes: &mut bx, ids: &mut ix },
                AxisOrder { boxes: &mut by, ids: &mut iy },
                AxisOrder { boxes: &mut bz, ids: &mut iz },
            ],
            spare: [
                AxisOrder { boxes: pb0, ids: pi0 },
                AxisOrder { boxes: pb1, ids: pi1 },
                AxisOrder { boxes: pb2, ids: pi2 },
            ],
            suffix_area: [s0, s1, s2],
            leaf_ids: &mut leaf_ids,
            ref_base: 0,
        };
        build_node(&ctx, work, bounds, 0, &mut nodes);
    }
    let out_refs = leaf_ids.par_iter().map(|&id| refs[id as usize]).collect();
    Bvh { nodes, refs: out_refs, info }
}
