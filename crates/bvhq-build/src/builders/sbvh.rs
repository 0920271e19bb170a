//! SBVH: the split BVH of Stich, Friedrich & Dietrich, *Spatial Splits in Bounding Volume
//! Hierarchies* (HPG 2009), as in NVIDIA's ray-traversal framework.
//!
//! Per node: the best object split by a full sweep (exactly as [`super::sweep_sah`]: centroid
//! order, ties by triangle id, f32 half areas, lowest split index and lowest axis win ties).
//! A spatial split is tried only when depth < `max_spatial_depth` (48) and the overlap of the
//! object split's children has area ≥ α·A(root) (α = 1e-5; `alpha = inf` disables spatial
//! splits, giving exactly sweep_sah's tree). Spatial splits bin each axis of the node box into
//! `spatial_bins` (128) slabs by "chopped binning": every reference's fragment is clipped to
//! the slabs it crosses (the actual triangle, [`crate::split::clip`]), each piece's box grows
//! its bin, and entry/exit counters count references on each side. The cheapest of leaf,
//! object split and spatial split wins (C_inn 1.2, C_tri 1.0, leaves of at most 8 references,
//! leaf and median rules as in sweep_sah). References straddling the chosen plane are
//! unsplit — kept whole on the left, whole on the right, or duplicated — by the smallest SAH
//! cost, as in the paper; a spatial split that leaves a side empty falls back to the object
//! split.
//!
//! The plane belongs to one side: a reference with max = plane goes left, min = plane right,
//! and a straddler is duplicated only when its triangle reaches strictly beyond the plane on
//! both sides, so the fragments (triangle ∩ reference box) of each triangle partition it.
//!
//! Reference budget: none by default, as in the paper; `max_references` and
//! `max_duplicates_fraction` cap the total. The allowance of duplicates is shared between
//! children in proportion to their reference counts (deterministic under any thread count);
//! a node with no allowance left uses object splits only. As a guard against memory blow-up
//! on pathological input (e.g. α = 0 and many coincident triangles), no tree ever holds more
//! than [`GUARD_REFERENCES_PER_TRIANGLE`] references per triangle.

use crate::builders::sweep_sah::{check_sah_params, decide, Decision};
use crate::common::{build_info, triangle_references};
use crate::params::{invalid, BuildError, Params};
use crate::split::clip::{chop_into_slabs, split_fragment, Polygon};
use crate::Builder;
use bvhq_core::{Aabb, Bvh, Node, Reference, Scene};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// The most references per triangle any SBVH holds, whatever the budget parameters say.
pub const GUARD_REFERENCES_PER_TRIANGLE: u64 = 64;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SbvhParams {
    /// Spatial splits are tried where the object split's children overlap by an area
    /// ≥ alpha · A(root). ≥ 0; `inf` disables them.
    pub alpha: f64,
    /// Bins per axis for spatial splits (2..=4096).
    pub spatial_bins: u32,
    /// Spatial splits only at depths below this (0..=1024).
    pub max_spatial_depth: u32,
    /// The largest leaf, in references (1..=64).
    pub max_leaf_size: u32,
    /// SAH cost of an inner node.
    pub c_inn: f64,
    /// SAH cost of one triangle test.
    pub c_tri: f64,
    /// Depth from which nodes are no longer split by the SAH (0..=1024), as in sweep_sah.
    pub max_depth: u32,
    /// Cap on the total number of references (null or 0: no cap). Below the triangle count
    /// it allows no duplicates.
    pub max_references: Option<u64>,
    /// Cap on references / triangles − 1 (null: no cap; ≥ 0).
    pub max_duplicates_fraction: Option<f64>,
}

impl Default for SbvhParams {
    fn default() -> Self {
        SbvhParams {
            alpha: 1e-5,
            spatial_bins: 128,
            max_spatial_depth: 48,
            max_leaf_size: 8,
            c_inn: bvhq_core::C_INN,
            c_tri: bvhq_core::C_TRI,
            max_depth: 64,
            max_references: None,
            max_duplicates_fraction: None,
        }
    }
}

impl Params for SbvhParams {
    fn check(&self, builder: &str) -> Result<(), BuildError> {
        if self.alpha.is_nan() || self.alpha < 0.0 {
            return Err(invalid(builder, "alpha", self.alpha, "must be ≥ 0 (inf disables spatial splits)"));
        }
        if !(2..=4096).contains(&self.spatial_bins) {
            return Err(invalid(builder, "spatial_bins", self.spatial_bins, "must be in 2..=4096"));
        }
        if self.max_spatial_depth > 1024 {
            return Err(invalid(builder, "max_spatial_depth", self.max_spatial_depth, "must be in 0..=1024"));
        }
        if let Some(f) = self.max_duplicates_fraction {
            if !(f.is_finite() && f >= 0.0) {
                return Err(invalid(builder, "max_duplicates_fraction", f, "must be finite and ≥ 0 (or null)"));
            }
        }
        check_sah_params(builder, self.max_leaf_size, self.c_inn, self.c_tri, self.max_depth)
    }
}

impl SbvhParams {
    /// The most references a tree over `triangles` triangles may hold.
    pub fn reference_limit(&self, triangles: usize) -> u64 {
        let n = triangles as u64;
        let mut limit = n.saturating_mul(GUARD_REFERENCES_PER_TRIANGLE);
        if let Some(m) = self.max_references.filter(|&m| m > 0) {
            limit = limit.min(m);
        }
        if let Some(f) = self.max_duplicates_fraction {
            limit = limit.min((n as f64 * (1.0 + f)).floor() as u64);
        }
        limit.max(n)
    }

    fn spatial_enabled(&self) -> bool {
        self.alpha.is_finite() && self.alpha < f64::MAX
    }
}

pub struct Sbvh {
    pub params: SbvhParams,
}

impl Sbvh {
    pub fn new(params: SbvhParams) -> Self {
        Sbvh { params }
    }
}

impl Builder for Sbvh {
    fn name(&self) -> &'static str {
        "sbvh"
    }

    fn params(&self) -> serde_json::Value {
        serde_json::to_value(&self.params).expect("params serialise")
    }

    fn build(&self, scene: &Scene) -> Result<Bvh, BuildError> {
        self.params.check(self.name())?;
        Ok(sbvh_from_refs(scene, triangle_references(scene), &self.params, self.name(), self.params()))
    }
}

/// A subtree under construction.
enum Tree {
    Leaf(Aabb, Vec<Reference>),
    Inner(Aabb, Box<(Tree, Tree)>),
}

struct Context<'a> {
    scene: &'a Scene,
    params: &'a SbvhParams,
    /// α·A(root) in half areas; spatial splits are tried where the overlap reaches it.
    overlap_threshold: f32,
}

/// Subtrees with at least this many references are built in parallel with their sibling.
const PARALLEL_SUBTREE: usize = 1024;
/// Nodes with at least this many references sort and bin their three axes in parallel.
const PARALLEL_AXES: usize = 1 << 14;

/// Order-preserving u32 image of an f32 (−0 taken as +0), as sweep_sah orders centroids.
#[inline]
fn sortable_bits(x: f32) -> u32 {
    let b = (x + 0.0).to_bits();
    if b & 0x8000_0000 != 0 {
        !b
    } else {
        b | 0x8000_0000
    }
}

/// Positions of `refs` ordered by centroid on `axis`, then triangle id, then position
/// (sweep_sah's order for triangle references; the position only orders fragments).
fn centroid_order(refs: &[Reference], axis: usize) -> Vec<u32> {
    let mut keys: Vec<(u64, u32)> = refs
        .iter()
        .enumerate()
        .map(|(i, r)| (((sortable_bits(r.bounds.center()[axis]) as u64) << 32) | r.tri as u64, i as u32))
        .collect();
    if keys.len() >= PARALLEL_AXES {
        keys.par_sort_unstable();
    } else {
        keys.sort_unstable();
    }
    keys.into_iter().map(|(_, i)| i).collect()
}

/// The cheapest prefix split of `refs` in `order`: (Σ A·N in f32 half areas, k), the left child
/// taking order[..k]; the lowest k wins ties (sweep_sah's sweep).
fn sweep_axis(refs: &[Reference], order: &[u32]) -> (f32, usize) {
    let n = order.len();
    let mut suffix_area = vec![0.0f32; n];
    let mut b = Aabb::EMPTY;
    for k in (1..n).rev() {
        b.grow_aabb(&refs[order[k] as usize].bounds);
        suffix_area[k] = b.half_area();
    }
    let mut b = Aabb::EMPTY;
    let mut best = (f32::INFINITY, 0usize);
    for k in 1..n {
        b.grow_aabb(&refs[order[k - 1] as usize].bounds);
        let cost = b.half_area() * k as f32 + suffix_area[k] * (n - k) as f32;
        if cost < best.0 {
            best = (cost, k);
        }
    }
    best
}

fn union_of(refs: &[Reference], order: &[u32]) -> Aabb {
    let mut b = Aabb::EMPTY;
    for &i in order {
        b.grow_aabb(&refs[i as usize].bounds);
    }
    b
}

/// The cheapest spatial split on one axis: (Σ A·N in f32 half areas, plane position).
fn bin_axis(ctx: &Context, refs: &[Reference], bounds: &Aabb, axis: usize) -> Option<(f32, f32)> {
    let k_bins = ctx.params.spatial_bins as usize;
    let (lo, hi) = (bounds.min[axis], bounds.max[axis]);
    if hi <= lo {
        return None;
    }
    let planes: Vec<f32> = (0..=k_bins)
        .map(|j| match j {
            0 => lo,
            j if j == k_bins => hi,
            j => (lo as f64 + (hi as f64 - lo as f64) * j as f64 / k_bins as f64) as f32,
        })
        .collect();
    let scale = k_bins as f64 / (hi as f64 - lo as f64);
    let mut bins = vec![Aabb::EMPTY; k_bins];
    let mut entries = vec![0u32; k_bins];
    let mut exits = vec![0u32; k_bins];
    let mut scratch = Vec::new();
    for r in refs {
        let (first, last) = bin_range(&planes, scale, lo, r.bounds.min[axis], r.bounds.max[axis]);
        entries[first] += 1;
        exits[last] += 1;
        if first == last {
            bins[first].grow_aabb(&r.bounds);
            continue;
        }
        // Chopped binning: clip the fragment into the slabs it crosses.
        let tri = ctx.scene.triangle(r.tri as usize);
        match Polygon::triangle(&tri).clip_to_box(&r.bounds) {
            Some(poly) => chop_into_slabs(&poly, axis, &planes, (first, last), &r.bounds, &mut bins, &mut scratch),
            None => {
                // polygon capacity overflow (not expected): box-only bounds, still conservative
                for (j, bin) in bins.iter_mut().enumerate().take(last + 1).skip(first) {
                    let mut s = r.bounds;
                    s.min[axis] = s.min[axis].max(planes[j]);
                    s.max[axis] = s.max[axis].min(planes[j + 1]);
                    bin.grow_aabb(&s);
                }
            }
        }
    }
    // Sweep the K − 1 inner planes.
    let mut suffix = vec![(0.0f32, 0u32); k_bins];
    let (mut b, mut count) = (Aabb::EMPTY, 0u32);
    for j in (1..k_bins).rev() {
        b.grow_aabb(&bins[j]);
        count += exits[j];
        suffix[j] = (b.half_area(), count);
    }
    let (mut b, mut count) = (Aabb::EMPTY, 0u32);
    let mut best: Option<(f32, f32)> = None;
    for j in 1..k_bins {
        b.grow_aabb(&bins[j - 1]);
        count += entries[j - 1];
        let (right_area, right_count) = suffix[j];
        if count == 0 || right_count == 0 {
            continue;
        }
        let cost = b.half_area() * count as f32 + right_area * right_count as f32;
        if best.filter(|&(c, _)| c <= cost).is_none() {
            best = Some((cost, planes[j]));
        }
    }
    best
}

/// First and last bin of an interval [min, max] over half-open bins [plane_j, plane_j+1):
/// the first is the last bin starting at or before `min`, the last the first bin at or after
/// it that ends at or after `max`.
fn bin_range(planes: &[f32], scale: f64, lo: f32, min: f32, max: f32) -> (usize, usize) {
    let k_bins = planes.len() - 1;
    let guess = |x: f32| (((x as f64 - lo as f64) * scale).floor().max(0.0) as usize).min(k_bins - 1);
    let mut first = guess(min);
    while first + 1 < k_bins && planes[first + 1] <= min {
        first += 1;
    }
    while first > 0 && planes[first] > min {
        first -= 1;
    }
    let mut last = guess(max).max(first);
    while last > first && planes[last] >= max {
        last -= 1;
    }
    while last + 1 < k_bins && planes[last + 1] < max {
        last += 1;
    }
    (first, last)
}

/// The two sides of a spatial split at `axis = pos`, with straddlers unsplit or duplicated
/// (at most `allowance` duplicates), or `None` when a side would be empty.
/// Returns (left refs, left box, right refs, right box, duplicates made).
#[allow(clippy::type_complexity)]
fn spatial_partition(
    ctx: &Context,
    refs: &[Reference],
    axis: usize,
    pos: f32,
    allowance: u64,
) -> Option<(Vec<Reference>, Aabb, Vec<Reference>, Aabb, u64)> {
    let (mut left, mut right, mut straddlers) = (Vec::new(), Vec::new(), Vec::new());
    let (mut lb, mut rb) = (Aabb::EMPTY, Aabb::EMPTY);
    for r in refs {
        if r.bounds.min[axis] >= pos {
            right.push(*r);
            rb.grow_aabb(&r.bounds);
        } else if r.bounds.max[axis] <= pos {
            left.push(*r);
            lb.grow_aabb(&r.bounds);
        } else {
            straddlers.push(*r);
        }
    }
    let area = |b: Aabb| b.half_area() as f64;
    let mut duplicates = 0u64;
    for r in straddlers {
        let (nl, nr) = (left.len() as f64, right.len() as f64);
        let keep_left = area(lb.union(&r.bounds)) * (nl + 1.0) + area(rb) * nr;
        let keep_right = area(lb) * nl + area(rb.union(&r.bounds)) * (nr + 1.0);
        let halves = split_fragment(&ctx.scene.triangle(r.tri as usize), &r.bounds, axis, pos);
        match (halves.below, halves.above) {
            (Some(lf), Some(rf)) => {
                let both = area(lb.union(&lf)) * (nl + 1.0) + area(rb.union(&rf)) * (nr + 1.0);
                if duplicates < allowance && both < keep_left.min(keep_right) {
                    duplicates += 1;
                    left.push(Reference { tri: r.tri, bounds: lf });
                    lb.grow_aabb(&lf);
                    right.push(Reference { tri: r.tri, bounds: rf });
                    rb.grow_aabb(&rf);
                    continue;
                }
            }
            // the triangle reaches one side only: the reference moves there, tightened
            (Some(lf), None) => {
                left.push(Reference { tri: r.tri, bounds: lf });
                lb.grow_aabb(&lf);
                continue;
            }
            (None, Some(rf)) => {
                right.push(Reference { tri: r.tri, bounds: rf });
                rb.grow_aabb(&rf);
                continue;
            }
            (None, None) => {}
        }
        if keep_left <= keep_right {
            left.push(r);
            lb.grow_aabb(&r.bounds);
        } else {
            right.push(r);
            rb.grow_aabb(&r.bounds);
        }
    }
    if left.is_empty() || right.is_empty() {
        return None;
    }
    Some((left, lb, right, rb, duplicates))
}

/// Shares a duplicate allowance between two children in proportion to their sizes.
fn share(allowance: u64, nl: usize, nr: usize) -> (u64, u64) {
    let l = (allowance as u128 * nl as u128 / (nl + nr) as u128) as u64;
    (l, allowance - l)
}

fn make_leaf(bounds: Aabb, mut refs: Vec<Reference>) -> Tree {
    // sweep_sah's leaf order: x centroid, then triangle id
    refs.sort_by_key(|r| ((sortable_bits(r.bounds.center().x) as u64) << 32) | r.tri as u64);
    Tree::Leaf(bounds, refs)
}

fn build_node(ctx: &Context, refs: Vec<Reference>, bounds: Aabb, depth: u32, allowance: u64) -> Tree {
    let n = refs.len();
    let p = ctx.params;
    if n <= 1 {
        return make_leaf(bounds, refs);
    }
    let half_area = bounds.half_area();
    let sweeps = depth < p.max_depth && half_area > 0.0;
    let orders: [Vec<u32>; 3] = if !sweeps {
        Default::default()
    } else if n >= PARALLEL_AXES {
        let (x, (y, z)) = rayon::join(
            || centroid_order(&refs, 0),
            || rayon::join(|| centroid_order(&refs, 1), || centroid_order(&refs, 2)),
        );
        [x, y, z]
    } else {
        [centroid_order(&refs, 0), centroid_order(&refs, 1), centroid_order(&refs, 2)]
    };
    let mut best = [(f32::INFINITY, 0usize); 3];
    if sweeps {
        for a in 0..3 {
            best[a] = sweep_axis(&refs, &orders[a]);
        }
    }
    let mut axis = 0;
    for a in 1..3 {
        if best[a].0 < best[axis].0 {
            axis = a;
        }
    }
    let object_cost = best[axis].0;

    // A spatial split where the object split's children overlap enough.
    let mut spatial: Option<(f32, usize, f32)> = None;
    if sweeps && allowance > 0 && depth < p.max_spatial_depth && object_cost.is_finite() {
        let k = best[axis].1;
        let overlap = union_of(&refs, &orders[axis][..k]).intersection(&union_of(&refs, &orders[axis][k..]));
        if !overlap.is_empty() && overlap.half_area() >= ctx.overlap_threshold {
            let per_axis: Vec<Option<(f32, f32)>> = if n >= PARALLEL_AXES {
                (0..3).into_par_iter().map(|a| bin_axis(ctx, &refs, &bounds, a)).collect()
            } else {
                (0..3).map(|a| bin_axis(ctx, &refs, &bounds, a)).collect()
            };
            for (a, s) in per_axis.into_iter().enumerate() {
                if let Some((cost, pos)) = s {
                    if cost < object_cost && spatial.filter(|&(c, _, _)| c <= cost).is_none() {
                        spatial = Some((cost, a, pos));
                    }
                }
            }
        }
    }
    let best_cost = spatial.map_or(object_cost, |s| s.0);
    let decision = decide(n, depth, half_area, best_cost, p.max_leaf_size, p.max_depth, p.c_inn, p.c_tri);

    let (left, lb, right, rb, rest) = match decision {
        Decision::Leaf => return make_leaf(bounds, refs),
        Decision::Sah | Decision::Median => {
            let spatial_sides = match (decision, spatial) {
                (Decision::Sah, Some((_, a, pos))) => spatial_partition(ctx, &refs, a, pos, allowance),
                _ => None,
            };
            match spatial_sides {
                Some((left, lb, right, rb, dups)) => (left, lb, right, rb, allowance - dups),
                None => {
                    let median_order;
                    let (order, k): (&[u32], usize) = if decision == Decision::Median {
                        let a = bounds.largest_axis();
                        median_order = if sweeps { Vec::new() } else { centroid_order(&refs, a) };
                        (if sweeps { &orders[a] } else { &median_order }, n / 2)
                    } else {
                        (&orders[axis], best[axis].1)
                    };
                    let left: Vec<Reference> = order[..k].iter().map(|&i| refs[i as usize]).collect();
                    let right: Vec<Reference> = order[k..].iter().map(|&i| refs[i as usize]).collect();
                    let lb = left.iter().fold(Aabb::EMPTY, |b, r| b.union(&r.bounds));
                    let rb = right.iter().fold(Aabb::EMPTY, |b, r| b.union(&r.bounds));
                    (left, lb, right, rb, allowance)
                }
            }
        }
    };
    drop(refs);
    drop(orders);
    let (al, ar) = share(rest, left.len(), right.len());
    let (l, r) = if n >= PARALLEL_SUBTREE {
        rayon::join(|| build_node(ctx, left, lb, depth + 1, al), || build_node(ctx, right, rb, depth + 1, ar))
    } else {
        (build_node(ctx, left, lb, depth + 1, al), build_node(ctx, right, rb, depth + 1, ar))
    };
    Tree::Inner(bounds, Box::new((l, r)))
}

/// Flattens in depth-first pre-order (left first), references in leaf order.
fn flatten(root: Tree) -> (Vec<Node>, Vec<Reference>) {
    let mut nodes: Vec<Node> = Vec::new();
    let mut refs: Vec<Reference> = Vec::new();
    // (subtree, slot of the parent's child index to patch: (parent, is_right))
    let mut stack: Vec<(Tree, Option<(usize, bool)>)> = vec![(root, None)];
    while let Some((t, patch)) = stack.pop() {
        let me = nodes.len() as u32;
        if let Some((parent, is_right)) = patch {
            if let bvhq_core::NodeKind::Inner { left, right } = &mut nodes[parent].kind {
                if is_right {
                    *right = me;
                } else {
                    *left = me;
                }
            }
        }
        match t {
            Tree::Leaf(b, leaf_refs) => {
                nodes.push(Node::leaf(b, refs.len() as u32, leaf_refs.len() as u32));
                refs.extend(leaf_refs);
            }
            Tree::Inner(b, children) => {
                nodes.push(Node::inner(b, u32::MAX, u32::MAX));
                let (l, r) = *children;
                stack.push((r, Some((me as usize, true))));
                stack.push((l, Some((me as usize, false))));
            }
        }
    }
    (nodes, refs)
}

/// An SBVH over `refs` (which must not be empty).
pub fn sbvh_from_refs(
    scene: &Scene,
    refs: Vec<Reference>,
    params: &SbvhParams,
    builder_name: &str,
    builder_params: serde_json::Value,
) -> Bvh {
    assert!(!refs.is_empty(), "sbvh_from_refs needs at least one reference");
    let info = build_info(scene, builder_name, builder_params, Some(params.max_leaf_size), true);
    let bounds =
        refs.par_iter().fold(|| Aabb::EMPTY, |b, r| b.union(&r.bounds)).reduce(|| Aabb::EMPTY, |a, b| a.union(&b));
    let overlap_threshold =
        if params.spatial_enabled() { (params.alpha * bounds.half_area() as f64) as f32 } else { f32::INFINITY };
    let allowance = if params.spatial_enabled() {
        params.reference_limit(scene.triangle_count()).saturating_sub(refs.len() as u64)
    } else {
        0
    };
    let ctx = Context { scene, params, overlap_threshold };
    let tree = build_node(&ctx, refs, bounds, 0, allowance);
    let (nodes, refs) = flatten(tree);
    Bvh { nodes, refs, info }
}
