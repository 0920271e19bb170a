//! Full-sweep SAH builder: the seed paper's BBVH (MacDonald & Booth, *Heuristics for Ray
//! Tracing Using Space Subdivision*, 1990; as in NVIDIA's ray-traversal framework).
//!
//! Per node and axis, references are ordered by centroid (ties by reference index, which is
//! the triangle id for plain triangle references); suffix boxes are swept right to left and
//! every prefix split k is priced C_inn·A + C_tri·(A_L·N_L + A_R·N_R), against the leaf cost
//! C_tri·A·N. A node becomes a leaf when N ≤ 1, or when the leaf is cheapest and
//! N ≤ max_leaf_size; otherwise it is split at the cheapest split. Defaults: max_leaf_size 8,
//! C_inn 1.2 (per inner node: the seed's constant, not NVIDIA's 2 × per-box cost), C_tri 1.0,
//! max_depth 64. At max_depth, and in nodes whose box has zero area, nodes larger than
//! max_leaf_size are split at the object median of their largest axis, so every leaf
//! respects max_leaf_size and recursion stays bounded.
//!
//! Speed: the three centroid orders are radix sorted once and partitioned stably at every
//! node (O(N log N) in all), sweeps use f32 areas, subtrees above a size threshold are built
//! in parallel (rayon::join) and so are the three axis sweeps of large nodes. Every node
//! writes into its own slice of the output, so the tree does not depend on thread timing.

use crate::common::{build_info, triangle_references};
use crate::params::{invalid, BuildError, Params};
use crate::Builder;
use bvhq_core::{Aabb, Bvh, Node, NodeKind, Reference, Scene};
use glam::Vec3A;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::sync::atomic::{AtomicBool, Ordering};

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepSahParams {
    /// The largest leaf, in references (1..=64).
    pub max_leaf_size: u32,
    /// SAH cost of an inner node (the seed's C_inn).
    pub c_inn: f64,
    /// SAH cost of one triangle test (the seed's C_tri).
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

pub struct SweepSah {
    pub params: SweepSahParams,
}

impl SweepSah {
    pub fn new(params: SweepSahParams) -> Self {
        SweepSah { params }
    }
}

impl Builder for SweepSah {
    fn name(&self) -> &'static str {
        "sweep_sah"
    }

    fn params(&self) -> serde_json::Value {
        serde_json::to_value(&self.params).expect("params serialise")
    }

    fn build(&self, scene: &Scene) -> Result<Bvh, BuildError> {
        self.params.check(self.name())?;
        let refs = triangle_references(scene);
        Ok(sweep_sah_from_refs(scene, refs, &self.params, self.name(), self.params(), false))
    }
}

/// A reference as the sweep sees it: its box and its index in the input reference array.
#[derive(Clone, Copy, Debug)]
struct Item {
    bounds: Aabb,
    id: u32,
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

/// Node slots: a subtree over R references gets 2R − 1 consecutive slots (the most nodes it
/// can have), its root first, the left subtree next and the right subtree after the left's
/// 2·R_left − 1 slots. Slots a subtree leaves unused hold this marker and are removed by
/// [`compact_slots`].
pub(crate) const UNUSED_SLOT: Node = Node { bounds: Aabb::EMPTY, kind: NodeKind::Leaf { first: u32::MAX, count: 0 } };

/// Removes unused slots, keeping the order (depth-first pre-order) and renumbering children.
pub(crate) fn compact_slots(slots: Vec<Node>) -> Vec<Node> {
    let mut new_index = vec![u32::MAX; slots.len()];
    let mut next = 0u32;
    for (i, s) in slots.iter().enumerate() {
        if s.kind != UNUSED_SLOT.kind {
            new_index[i] = next;
            next += 1;
        }
    }
    slots
        .into_iter()
        .filter(|s| s.kind != UNUSED_SLOT.kind)
        .map(|mut s| {
            if let NodeKind::Inner { left, right } = &mut s.kind {
                *left = new_index[*left as usize];
                *right = new_index[*right as usize];
            }
            s
        })
        .collect()
}

/// Subtrees with at least this many references are built in parallel with their sibling.
const PARALLEL_SUBTREE: usize = 4096;
/// Nodes with at least this many references sweep their three axes in parallel.
const PARALLEL_AXES: usize = 1 << 16;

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

/// The items ordered by centroid on `axis`, ties by reference index.
fn sorted_by_centroid(refs: &[Reference], axis: usize) -> Vec<Item> {
    use rdst::RadixSort;
    let mut keys: Vec<u64> = refs
        .par_iter()
        .enumerate()
        .map(|(i, r)| ((sortable_bits(r.bounds.center()[axis]) as u64) << 32) | i as u64)
        .collect();
    keys.radix_sort_unstable();
    keys.into_par_iter()
        .map(|k| {
            let id = k as u32;
            Item { bounds: refs[id as usize].bounds, id }
        })
        .collect()
}

struct Context<'a> {
    params: &'a SweepSahParams,
    /// Per reference id: true when it goes to the left child of the node being split.
    goes_left: &'a [AtomicBool],
}

/// A node's share of the working arrays: the references in each axis order, two partition
/// buffers and the suffix-area scratch (all over the same reference range), and its slots.
struct NodeWork<'a> {
    axes: [&'a mut [Item]; 3],
    temp: [&'a mut [Item]; 2],
    scratch: [&'a mut [f32]; 3],
    slots: &'a mut [Node],
    /// Index of `slots[0]` in the whole slot array.
    slot_base: u32,
    /// Index of `axes[_][0]` in the whole reference range.
    ref_base: u32,
}

impl<'a> NodeWork<'a> {
    fn len(&self) -> usize {
        self.axes[0].len()
    }

    /// The work of the two children when the first `k` references go left.
    fn split_at(self, k: usize) -> (NodeWork<'a>, NodeWork<'a>) {
        let n = self.len();
        let [a0, a1, a2] = self.axes.map(|a| a.split_at_mut(k));
        let [t0, t1] = self.temp.map(|t| t.split_at_mut(k));
        let [s0, s1, s2] = self.scratch.map(|s| s.split_at_mut(k));
        // slots[0] is this node; the left subtree takes the next 2k − 1, the right the rest.
        let (_, rest) = self.slots.split_at_mut(1);
        let (left_slots, right_slots) = rest.split_at_mut(2 * k - 1);
        debug_assert_eq!(right_slots.len(), 2 * (n - k) - 1);
        let left = NodeWork {
            axes: [a0.0, a1.0, a2.0],
            temp: [t0.0, t1.0],
            scratch: [s0.0, s1.0, s2.0],
            slots: left_slots,
            slot_base: self.slot_base + 1,
            ref_base: self.ref_base,
        };
        let right = NodeWork {
            axes: [a0.1, a1.1, a2.1],
            temp: [t0.1, t1.1],
            scratch: [s0.1, s1.1, s2.1],
            slots: right_slots,
            slot_base: self.slot_base + 2 * k as u32,
            ref_base: self.ref_base + k as u32,
        };
        (left, right)
    }
}

/// The cheapest prefix split of `items` (in their order): (Σ A·N in half areas, k), where the
/// left child takes items[..k]. The lowest k wins ties.
fn sweep_axis(items: &[Item], suffix_area: &mut [f32]) -> (f32, usize) {
    // Running boxes in SIMD lanes; never empty when their area is taken.
    let half_area = |min: Vec3A, max: Vec3A| {
        let d = max - min;
        d.x * d.y + d.y * d.z + d.z * d.x
    };
    let n = items.len();
    let (mut min, mut max) = (Vec3A::INFINITY, Vec3A::NEG_INFINITY);
    for k in (1..n).rev() {
        min = min.min(items[k].bounds.min.into());
        max = max.max(items[k].bounds.max.into());
        suffix_area[k] = half_area(min, max);
    }
    let (mut min, mut max) = (Vec3A::INFINITY, Vec3A::NEG_INFINITY);
    let mut best = (f32::INFINITY, 0usize);
    for k in 1..n {
        min = min.min(items[k - 1].bounds.min.into());
        max = max.max(items[k - 1].bounds.max.into());
        let cost = half_area(min, max) * k as f32 + suffix_area[k] * (n - k) as f32;
        if cost < best.0 {
            best = (cost, k);
        }
    }
    best
}

/// Stable partition of `items` by `goes_left` into (left | right), using `temp` for the
/// right side; returns the boxes of both sides.
fn partition_stable(items: &mut [Item], temp: &mut [Item], goes_left: &[AtomicBool]) -> (Aabb, Aabb) {
    let (mut lb, mut rb) = (Aabb::EMPTY, Aabb::EMPTY);
    let mut nl = 0;
    let mut nr = 0;
    for i in 0..items.len() {
        let it = items[i];
        if goes_left[it.id as usize].load(Ordering::Relaxed) {
            items[nl] = it;
            nl += 1;
            lb.grow_aabb(&it.bounds);
        } else {
            temp[nr] = it;
            nr += 1;
            rb.grow_aabb(&it.bounds);
        }
    }
    items[nl..].copy_from_slice(&temp[..nr]);
    (lb, rb)
}

fn build_node(ctx: &Context, mut w: NodeWork, bounds: Aabb, depth: u32) {
    let n = w.len();
    let p = ctx.params;
    if n <= 1 {
        w.slots[0] = Node::leaf(bounds, w.ref_base, n as u32);
        return;
    }
    let mut best = [(f32::INFINITY, 0usize); 3];
    if depth < p.max_depth && bounds.half_area() > 0.0 {
        let [a0, a1, a2] = &w.axes;
        let [s0, s1, s2] = &mut w.scratch;
        best = if n >= PARALLEL_AXES {
            let (r0, (r1, r2)) =
                rayon::join(|| sweep_axis(a0, s0), || rayon::join(|| sweep_axis(a1, s1), || sweep_axis(a2, s2)));
            [r0, r1, r2]
        } else {
            [sweep_axis(a0, s0), sweep_axis(a1, s1), sweep_axis(a2, s2)]
        };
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
            w.slots[0] = Node::leaf(bounds, w.ref_base, n as u32);
            return;
        }
        Decision::Sah => best[axis].1,
        Decision::Median => {
            axis = bounds.largest_axis();
            n / 2
        }
    };

    // Mark the sides by reference id, then partition the two other axis orders stably.
    for (i, it) in w.axes[axis].iter().enumerate() {
        ctx.goes_left[it.id as usize].store(i < split, Ordering::Relaxed);
    }
    let (left_box, right_box) = {
        let [x, y, z] = &mut w.axes;
        let (o0, o1) = match axis {
            0 => (y, z),
            1 => (x, z),
            _ => (x, y),
        };
        let [t0, t1] = &mut w.temp;
        if n >= PARALLEL_SUBTREE {
            rayon::join(|| partition_stable(o0, t0, ctx.goes_left), || partition_stable(o1, t1, ctx.goes_left)).0
        } else {
            partition_stable(o1, t1, ctx.goes_left);
            partition_stable(o0, t0, ctx.goes_left)
        }
    };

    w.slots[0] = Node::inner(bounds, w.slot_base + 1, w.slot_base + 2 * split as u32);
    let (left, right) = w.split_at(split);
    if n >= PARALLEL_SUBTREE {
        rayon::join(|| build_node(ctx, left, left_box, depth + 1), || build_node(ctx, right, right_box, depth + 1));
    } else {
        build_node(ctx, left, left_box, depth + 1);
        build_node(ctx, right, right_box, depth + 1);
    }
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
    let info = build_info(scene, builder_name, builder_params, Some(params.max_leaf_size), splits_references);
    let n = refs.len();
    let (mut ax, (mut ay, mut az)) = rayon::join(
        || sorted_by_centroid(&refs, 0),
        || rayon::join(|| sorted_by_centroid(&refs, 1), || sorted_by_centroid(&refs, 2)),
    );
    let bounds =
        ax.par_iter().fold(|| Aabb::EMPTY, |b, it| b.union(&it.bounds)).reduce(|| Aabb::EMPTY, |a, b| a.union(&b));
    let placeholder = Item { bounds: Aabb::EMPTY, id: 0 };
    let mut temp0 = vec![placeholder; n];
    let mut temp1 = vec![placeholder; n];
    let mut scratch = vec![0.0f32; 3 * n];
    let mut slots = vec![UNUSED_SLOT; 2 * n - 1];
    let goes_left: Vec<AtomicBool> = (0..n).map(|_| AtomicBool::new(false)).collect();
    let ctx = Context { params, goes_left: &goes_left };
    {
        let (s0, rest) = scratch.split_at_mut(n);
        let (s1, s2) = rest.split_at_mut(n);
        let work = NodeWork {
            axes: [&mut ax, &mut ay, &mut az],
            temp: [&mut temp0, &mut temp1],
            scratch: [s0, s1, s2],
            slots: &mut slots,
            slot_base: 0,
            ref_base: 0,
        };
        build_node(&ctx, work, bounds, 0);
    }
    let nodes = compact_slots(slots);
    let out_refs = ax.par_iter().map(|it| refs[it.id as usize]).collect();
    Bvh { nodes, refs: out_refs, info }
}
