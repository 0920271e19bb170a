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
//! Reference budget: the paper bounds duplicates only through α; here the total is also
//! capped, explicitly and recorded with the tree: at most `max_references_per_triangle`
//! (default 64, at most [`MAX_REFERENCES_PER_TRIANGLE`]) references per triangle, and
//! optionally `max_references` and `max_duplicates_fraction`. The default does not bind on
//! ordinary scenes (heavy-overlap scenes such as the zoo's small hair scenes reach 30–45
//! references per triangle, others stay below 2), so their trees are those of the uncapped
//! algorithm; it bounds memory and time on pathological input. The allowance of duplicates
//! is shared between children in proportion to their reference counts (deterministic under
//! any thread count); a node with no allowance left uses object splits only.
//!
//! No reference is split unless both its boxes shrink: a straddler's plane lies strictly
//! inside its box, so each side's box is strictly smaller than the reference's. And a node
//! whose references are all copies of one fragment (coincident triangles: the same corners
//! and the same box) tries no spatial split: every plane would give both sides a copy of
//! every reference, and the same again below, multiplying references without separating any
//! (and binning them would cost a chopping pass per level for nothing).
//!
//! Before chopping, a node bounds each plane's spatial split cost from below with what needs
//! no chopping (whole boxes of references inside one bin, the fragments' vertices, and the
//! planes the fragments cross); an axis on which no bound is below the object split's cost
//! cannot give the winning split and is not chopped. The tree is the one chopping every axis
//! gives (tested), with less work. Where bounding skips nothing (spatial splits winning at
//! most nodes, as in hair), the levels below chop without it for a while (`BoundPace`).

use crate::builders::sweep_sah::{check_sah_params, decide, Decision};
use crate::common::{build_info, triangle_references};
use crate::params::{invalid, BuildError, Params};
use crate::split::clip::{
    chop_into_slab_arrays, round_down, round_up, split_fragment, Polygon, SlabPlanes, MAX_POLYGON,
};
use crate::{BuilderParams, ParamBuilder};
use bvhq_core::{Aabb, Bvh, Node, Reference, Scene, Vec3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// The largest `max_references_per_triangle` accepted (a bound on memory).
pub const MAX_REFERENCES_PER_TRIANGLE: f64 = 64.0;

fn default_max_references_per_triangle() -> f64 {
    MAX_REFERENCES_PER_TRIANGLE
}

/// Parameters of the `sbvh` builder (Stich, Friedrich & Dietrich 2009): full-sweep SAH with
/// spatial splits and reference unsplitting.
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
    /// Cap on references per triangle (1..=64; default 64).
    #[serde(default = "default_max_references_per_triangle")]
    pub max_references_per_triangle: f64,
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
            max_references_per_triangle: default_max_references_per_triangle(),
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
        let m = self.max_references_per_triangle;
        if !(1.0..=MAX_REFERENCES_PER_TRIANGLE).contains(&m) {
            return Err(invalid(builder, "max_references_per_triangle", m, "must be in 1..=64"));
        }
        check_sah_params(builder, self.max_leaf_size, self.c_inn, self.c_tri, self.max_depth)
    }
}

impl SbvhParams {
    /// The most references a tree over `triangles` triangles may hold.
    pub fn reference_limit(&self, triangles: usize) -> u64 {
        let n = triangles as u64;
        let per_triangle = self.max_references_per_triangle.clamp(1.0, MAX_REFERENCES_PER_TRIANGLE);
        let mut limit = (n as f64 * per_triangle).floor() as u64;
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

/// The `sbvh` builder.
pub type Sbvh = ParamBuilder<SbvhParams>;

impl BuilderParams for SbvhParams {
    const NAME: &'static str = "sbvh";

    fn build_checked(&self, scene: &Scene) -> Result<Bvh, BuildError> {
        Ok(sbvh_from_refs(scene, triangle_references(scene), self, Self::NAME, self.to_json()))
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
    /// Bound the spatial splits' costs before chopping ([`spatial_splits`]); off only in the
    /// test that checks it changes nothing.
    bound_first: bool,
}

/// Subtrees with at least this many references are built in parallel with their sibling.
const PARALLEL_SUBTREE: usize = 1024;
/// Nodes with at least this many references bin (and sort the root) in parallel chunks.
const PARALLEL_BINNING: usize = 1 << 13;
/// References per chunk of parallel binning.
const BINNING_CHUNK: usize = 2048;
/// Nodes with fewer references chop without bounding first (the bound rarely prunes there and
/// costs about what their chopping does; docs/performance.md).
const BOUND_FIRST_MIN_REFS: usize = 4;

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

/// The sort key of a reference on `axis`: centroid, then triangle id.
#[inline]
fn centroid_key(r: &Reference, axis: usize) -> u64 {
    ((sortable_bits(r.bounds.center()[axis]) as u64) << 32) | r.tri as u64
}

/// A node's references and, per axis, their positions in centroid order: by centroid, then
/// triangle id, then position (sweep_sah's order for triangle references; the position only
/// orders fragments of one triangle with equal centroids). The orders are sorted once at the
/// root and kept through the partitions; only references whose box a spatial split changed
/// are sorted again and merged in.
struct NodeRefs {
    refs: Vec<Reference>,
    orders: [Vec<u32>; 3],
}

/// `positions` of `refs` sorted by (centroid key on `axis`, position).
fn sorted_positions(refs: &[Reference], positions: std::ops::Range<usize>, axis: usize) -> Vec<u32> {
    let mut keys: Vec<(u64, u32)> = positions.map(|i| (centroid_key(&refs[i], axis), i as u32)).collect();
    if keys.len() >= PARALLEL_BINNING {
        keys.par_sort_unstable();
    } else {
        keys.sort_unstable();
    }
    keys.into_iter().map(|(_, i)| i).collect()
}

impl NodeRefs {
    fn new(refs: Vec<Reference>) -> NodeRefs {
        let n = refs.len();
        let (x, (y, z)) = rayon::join(
            || sorted_positions(&refs, 0..n, 0),
            || rayon::join(|| sorted_positions(&refs, 0..n, 1), || sorted_positions(&refs, 0..n, 2)),
        );
        NodeRefs { refs, orders: [x, y, z] }
    }

    fn len(&self) -> usize {
        self.refs.len()
    }

    /// The two children when the references at `orders[axis][..k]` go left, each child's
    /// references in that axis order (as a per-node sort would have them). The other orders
    /// are filtered stably, then runs of equal keys (fragments of one triangle with equal
    /// centroids, rare) are put back in position order, so every order stays sorted by
    /// (key, position).
    fn object_partition(self, axis: usize, k: usize) -> (NodeRefs, Aabb, NodeRefs, Aabb) {
        let n = self.len();
        // per parent position: its position in its child, the top bit set for the left child
        const LEFT: u32 = 1 << 31;
        let mut dest = vec![0u32; n];
        let (mut left, mut right) = (Vec::with_capacity(k), Vec::with_capacity(n - k));
        let (mut lb, mut rb) = (Aabb::EMPTY, Aabb::EMPTY);
        for (i, &p) in self.orders[axis].iter().enumerate() {
            let r = self.refs[p as usize];
            if i < k {
                dest[p as usize] = LEFT | left.len() as u32;
                left.push(r);
                lb.grow_aabb(&r.bounds);
            } else {
                dest[p as usize] = right.len() as u32;
                right.push(r);
                rb.grow_aabb(&r.bounds);
            }
        }
        let split_order = |a: usize| {
            if a == axis {
                return ((0..k as u32).collect(), (0..(n - k) as u32).collect());
            }
            let (mut l, mut r) = (Vec::with_capacity(k), Vec::with_capacity(n - k));
            for &p in &self.orders[a] {
                let d = dest[p as usize];
                if d & LEFT != 0 {
                    l.push(d & !LEFT);
                } else {
                    r.push(d);
                }
            }
            sort_key_ties(&left, &mut l, a);
            sort_key_ties(&right, &mut r, a);
            (l, r)
        };
        let [(l0, r0), (l1, r1), (l2, r2)] = [0, 1, 2].map(split_order);
        (NodeRefs { refs: left, orders: [l0, l1, l2] }, lb, NodeRefs { refs: right, orders: [r0, r1, r2] }, rb)
    }
}

/// Sorts each run of equal keys in `order` (sorted by key on `axis`) by position.
fn sort_key_ties(refs: &[Reference], order: &mut [u32], axis: usize) {
    let mut start = 0;
    let mut start_key = order.first().map_or(0, |&p| centroid_key(&refs[p as usize], axis));
    for i in 1..=order.len() {
        let key = order.get(i).map(|&p| centroid_key(&refs[p as usize], axis));
        if key != Some(start_key) {
            if i - start > 1 {
                order[start..i].sort_unstable();
            }
            start = i;
            start_key = key.unwrap_or(0);
        }
    }
}

/// The cheapest prefix split of `refs` in `order`: (Σ A·N in f32 half areas, k), the left child
/// taking order[..k]; the lowest k wins ties (sweep_sah's sweep). `suffix_area` is scratch.
fn sweep_axis(refs: &[Reference], order: &[u32], suffix_area: &mut [f32]) -> (f32, usize) {
    let n = order.len();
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

/// The slab planes of one axis of a node box for spatial binning.
struct AxisPlanes {
    /// `spatial_bins + 1` planes, the first and last the box's faces.
    planes: Vec<f32>,
    /// The same planes in f64 (exactly), for the chopping.
    planes64: Vec<f64>,
    lo: f32,
    /// Bins per unit length (f64), for the first guess of a coordinate's bin.
    scale: f64,
}

impl AxisPlanes {
    /// `None` when the box is flat on the axis.
    fn new(bounds: &Aabb, axis: usize, k_bins: usize) -> Option<AxisPlanes> {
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
        let planes64 = planes.iter().map(|&q| q as f64).collect();
        Some(AxisPlanes { planes, planes64, lo, scale: k_bins as f64 / (hi as f64 - lo as f64) })
    }

    /// First and last bin of an interval [min, max] over half-open bins [plane_j, plane_j+1):
    /// the first is the last bin starting at or before `min`, the last the first bin at or
    /// after it that ends at or after `max`.
    #[inline]
    fn bin_range(&self, min: f32, max: f32) -> (usize, usize) {
        let planes = &self.planes;
        let k_bins = planes.len() - 1;
        // truncation of a value ≥ 0 is its floor (and needs no call into libm)
        let guess = |x: f32| (((x as f64 - self.lo as f64) * self.scale).max(0.0) as usize).min(k_bins - 1);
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
}

/// Per axis, the first and last bin of `r`'s box (`(0, 0)` on an axis without planes), and
/// whether the box crosses bins on some axis.
fn bin_ranges(axes: &[Option<AxisPlanes>; 3], r: &Reference) -> ([(usize, usize); 3], bool) {
    let mut ranges = [(0, 0); 3];
    let mut crosses = false;
    for (a, planes) in axes.iter().enumerate() {
        if let Some(planes) = planes {
            ranges[a] = planes.bin_range(r.bounds.min[a], r.bounds.max[a]);
            crosses |= ranges[a].0 != ranges[a].1;
        }
    }
    (ranges, crosses)
}

/// Chopped bins of the three axes: per axis and bin, the box of the reference pieces in the
/// bin (in f64, rounded outward when read) and the counts of references entering (first bin)
/// and leaving (last bin) there. The boxes are arrays per axis and coordinate
/// ([`chop_into_slab_arrays`]'s layout, one block of `6 · K` per axis).
struct SpatialBins {
    k_bins: usize,
    boxes: Vec<f64>,
    entries: Vec<u32>,
    exits: Vec<u32>,
}

impl SpatialBins {
    fn new(k_bins: usize) -> SpatialBins {
        let mut boxes = vec![f64::INFINITY; 18 * k_bins];
        for a in 0..3 {
            boxes[(6 * a + 3) * k_bins..(6 * a + 6) * k_bins].fill(f64::NEG_INFINITY);
        }
        SpatialBins { k_bins, boxes, entries: vec![0; 3 * k_bins], exits: vec![0; 3 * k_bins] }
    }

    /// Adds the other bins (box unions and integer counts: exact, in any order).
    fn merge(mut self, other: SpatialBins) -> SpatialBins {
        let k = self.k_bins;
        for a in 0..3 {
            let block = 6 * a * k;
            for (x, y) in self.boxes[block..block + 3 * k].iter_mut().zip(&other.boxes[block..block + 3 * k]) {
                *x = x.min(*y);
            }
            for (x, y) in
                self.boxes[block + 3 * k..block + 6 * k].iter_mut().zip(&other.boxes[block + 3 * k..block + 6 * k])
            {
                *x = x.max(*y);
            }
        }
        for (a, b) in self.entries.iter_mut().zip(&other.entries) {
            *a += b;
        }
        for (a, b) in self.exits.iter_mut().zip(&other.exits) {
            *a += b;
        }
        self
    }

    /// Grows bin `j` of `axis` by the f32 box `b`.
    #[inline]
    fn grow_bin(&mut self, axis: usize, j: usize, b: &Aabb) {
        let k = self.k_bins;
        let block = &mut self.boxes[6 * axis * k..6 * (axis + 1) * k];
        for c in 0..3 {
            let (l, h) = (&mut block[c * k + j], b.min[c] as f64);
            *l = l.min(h);
            let (u, h) = (&mut block[(c + 3) * k + j], b.max[c] as f64);
            *u = u.max(h);
        }
    }

    /// The f32 box of bin `j` of `axis` (rounded outward; `Aabb::EMPTY` when empty).
    #[cfg(test)]
    fn bin_box(&self, axis: usize, j: usize) -> Aabb {
        let k = self.k_bins;
        let block = &self.boxes[6 * axis * k..6 * (axis + 1) * k];
        crate::split::clip::WideAabb {
            min: glam::DVec3::new(block[j], block[k + j], block[2 * k + j]),
            max: glam::DVec3::new(block[3 * k + j], block[4 * k + j], block[5 * k + j]),
        }
        .to_aabb()
    }

    /// Bins `refs` on every axis with planes. A reference inside one bin grows it by its box;
    /// one crossing bins has its fragment (the triangle clipped to its box, once for all axes)
    /// chopped into the slabs it crosses.
    fn add(&mut self, scene: &Scene, refs: &[Reference], axes: &[Option<AxisPlanes>; 3]) {
        let k = self.k_bins;
        for r in refs {
            let (ranges, crosses) = bin_ranges(axes, r);
            for a in (0..3).filter(|&a| axes[a].is_some()) {
                let (first, last) = ranges[a];
                self.entries[a * k + first] += 1;
                self.exits[a * k + last] += 1;
                if first == last {
                    self.grow_bin(a, first, &r.bounds);
                }
            }
            if !crosses {
                continue;
            }
            let tri = scene.triangle(r.tri as usize);
            let poly = Polygon::triangle(&tri).try_clip_to_box(&r.bounds);
            for (a, planes) in axes.iter().enumerate() {
                let Some(planes) = planes else { continue };
                let (first, last) = ranges[a];
                if first == last {
                    continue;
                }
                match &poly {
                    Some(poly) => {
                        let bins = &mut self.boxes[6 * a * k..6 * (a + 1) * k];
                        let slabs = SlabPlanes { planes: &planes.planes64, lo: planes.lo as f64, scale: planes.scale };
                        chop_into_slab_arrays(poly, a, &slabs, (first, last), &r.bounds, bins)
                    }
                    None => {
                        // polygon capacity overflow (not expected): box-only bounds, still conservative
                        for j in first..=last {
                            let mut s = r.bounds;
                            s.min[a] = s.min[a].max(planes.planes[j]);
                            s.max[a] = s.max[a].min(planes.planes[j + 1]);
                            self.grow_bin(a, j, &s);
                        }
                    }
                }
            }
        }
    }

    /// The cost (Σ A·N in f32 half areas) of each inner plane `j` (1..K) of `axis`, at index
    /// `j − 1`; +∞ where the plane leaves a side empty.
    fn plane_costs(&self, axis: usize) -> Vec<f32> {
        let k = self.k_bins;
        // every bin rounded outward to f32 (as `WideAabb::to_aabb`; an empty bin's ±∞ give
        // `Aabb::EMPTY` exactly, every grown bin has all six coordinates finite)
        let block = &self.boxes[6 * axis * k..6 * (axis + 1) * k];
        let mut rounded = vec![0.0f32; 6 * k];
        for (c, (out, row)) in rounded.chunks_exact_mut(k).zip(block.chunks_exact(k)).enumerate() {
            if c < 3 {
                out.iter_mut().zip(row).for_each(|(o, &x)| *o = round_down_fast(x));
            } else {
                out.iter_mut().zip(row).for_each(|(o, &x)| *o = -round_down_fast(-x));
            }
        }
        let bins: Vec<Aabb> = (0..k)
            .map(|j| {
                let r = |c: usize| rounded[c * k + j];
                Aabb { min: Vec3::new(r(0), r(1), r(2)), max: Vec3::new(r(3), r(4), r(5)) }
            })
            .collect();
        let (entries, exits) = (&self.entries[axis * k..][..k], &self.exits[axis * k..][..k]);
        let mut suffix = vec![(0.0f32, 0u32); k];
        let (mut b, mut count) = (Aabb::EMPTY, 0u32);
        for j in (1..k).rev() {
            b.grow_aabb(&bins[j]);
            count += exits[j];
            suffix[j] = (b.half_area(), count);
        }
        let (mut b, mut count) = (Aabb::EMPTY, 0u32);
        let mut costs = vec![f32::INFINITY; k - 1];
        for j in 1..k {
            b.grow_aabb(&bins[j - 1]);
            count += entries[j - 1];
            let (right_area, right_count) = suffix[j];
            if count > 0 && right_count > 0 {
                costs[j - 1] = b.half_area() * count as f32 + right_area * right_count as f32;
            }
        }
        costs
    }
}

/// [`SpatialBins::plane_costs`]'s sweep over boxes inside the chopped bins, which bounds its
/// costs from below (unions, differences, products and sums of non-negative f32 are monotone
/// under rounding): per inner plane `j` (1..K), at index `j − 1`, the half area of the union
/// of the bins `..j` of `left` times the references entering bins below `j`, plus that of the
/// bins `j..` of `right` times those leaving at or above `j` (the operations of
/// `Aabb::half_area`); +∞ where a side is empty. `left` and `right` hold K boxes as rows (min
/// x, y, z, max x, y, z; K values each; an empty box ±∞). `reach` (axis, planes, per plane a
/// count): where the count is not 0, each side's union is taken to reach the plane on that
/// axis.
fn bound_sweep(
    left: &[f32],
    right: &[f32],
    entries: &[u32],
    exits: &[u32],
    reach: (usize, &[f32], &[i32]),
) -> Vec<f32> {
    let k = entries.len();
    // the unions of the bins at or above each plane (right), then one pass up the planes
    // growing the left union; the six coordinates side by side (independent chains), with
    // NaN-free min / max (no NaN reaches the bins)
    let (min, max) = (|a: f32, b: f32| if b < a { b } else { a }, |a: f32, b: f32| if b > a { b } else { a });
    let mut above = vec![[0.0f32; 6]; k];
    let mut run =
        [f32::INFINITY, f32::INFINITY, f32::INFINITY, f32::NEG_INFINITY, f32::NEG_INFINITY, f32::NEG_INFINITY];
    let mut right_counts = vec![0u32; k];
    let mut count = 0u32;
    for j in (1..k).rev() {
        for c in 0..3 {
            run[c] = min(run[c], right[c * k + j]);
            run[c + 3] = max(run[c + 3], right[(c + 3) * k + j]);
        }
        above[j] = run;
        count += exits[j];
        right_counts[j] = count;
    }
    let mut costs = vec![f32::INFINITY; k - 1];
    let mut run =
        [f32::INFINITY, f32::INFINITY, f32::INFINITY, f32::NEG_INFINITY, f32::NEG_INFINITY, f32::NEG_INFINITY];
    let mut count = 0u32;
    for j in 1..k {
        for c in 0..3 {
            run[c] = min(run[c], left[c * k + j - 1]);
            run[c + 3] = max(run[c + 3], left[(c + 3) * k + j - 1]);
        }
        count += entries[j - 1];
        let right_count = right_counts[j];
        if count == 0 || right_count == 0 {
            continue;
        }
        let (mut l, mut r) = (run, above[j]);
        let (a, planes, crossing) = reach;
        if crossing[j] != 0 {
            l[3 + a] = max(l[3 + a], planes[j]);
            r[a] = min(r[a], planes[j]);
        }
        costs[j - 1] = half_area_of(&l) * count as f32 + half_area_of(&r) * right_count as f32;
    }
    costs
}

/// `Aabb::half_area` of a box given as (min x, y, z, max x, y, z): the same operations.
#[inline(always)]
fn half_area_of(b: &[f32; 6]) -> f32 {
    if b[0] > b[3] || b[1] > b[4] || b[2] > b[5] {
        return 0.0;
    }
    let (dx, dy, dz) = (b[3] - b[0], b[4] - b[1], b[5] - b[2]);
    dx * dy + dy * dz + dz * dx
}

/// The cheapest of the inner planes: (cost, plane), the lowest plane winning ties; `None`
/// when every plane leaves a side empty.
fn cheapest_plane(costs: &[f32], planes: &AxisPlanes) -> Option<(f32, f32)> {
    let mut best: Option<(f32, f32)> = None;
    for (j, &cost) in costs.iter().enumerate() {
        if cost.is_finite() && best.filter(|&(c, _)| c <= cost).is_none() {
            best = Some((cost, planes.planes[j + 1]));
        }
    }
    best
}

/// Lower bounds of [`SpatialBins::plane_costs`] for the same references and planes, from
/// what is known without chopping: a reference inside one bin puts its box there (exactly as
/// the binning does); one crossing bins puts each vertex of its fragment (the polygon the
/// binning chops, its vertices clamped to the reference box as there) into the bin the
/// chopping puts it in, as the smallest f32 box around the point, which every f32 box
/// holding the point holds. Where a fragment has vertices strictly on both sides of a plane
/// inside its box, the chopping puts the crossing (exactly on the plane) into both
/// neighbouring bins, so each side's union reaches the plane on that axis. Each side's bound
/// is then inside the chopped bins' union and the counts are the binning's, so every plane's
/// bound is at most its cost. A fragment's vertices are a few points where the chopping
/// computes every plane crossing, so this costs a part of the binning; where no plane's bound
/// is below the object split's cost, no spatial split on that axis can win and the axis is not
/// chopped (the same tree, less work).
fn spatial_lower_bounds(scene: &Scene, refs: &[Reference], axes: &[Option<AxisPlanes>; 3]) -> [Option<Vec<f32>>; 3] {
    let Some(k) = axes.iter().flatten().map(|p| p.planes.len() - 1).next() else { return [None, None, None] };
    let empty_rows = || {
        let mut rows = vec![f32::INFINITY; 6 * k];
        rows[3 * k..].fill(f32::NEG_INFINITY);
        rows
    };
    let mut left = [0, 1, 2].map(|_| empty_rows());
    let mut right = [0, 1, 2].map(|_| empty_rows());
    let grow = |rows: &mut [f32], j: usize, b: &Aabb| {
        for c in 0..3 {
            let (lo, hi) = (&mut rows[c * k + j], b.min[c]);
            *lo = if hi < *lo { hi } else { *lo };
            let (up, hi) = (&mut rows[(c + 3) * k + j], b.max[c]);
            *up = if hi > *up { hi } else { *up };
        }
    };
    let mut entries = [0, 1, 2].map(|_| vec![0u32; k]);
    let mut exits = [0, 1, 2].map(|_| vec![0u32; k]);
    // per axis and plane, the fragments crossing it (as differences: +1 at the first plane,
    // −1 after the last)
    let mut straddle = [0, 1, 2].map(|_| vec![0i32; k + 1]);
    for r in refs {
        let (ranges, crosses) = bin_ranges(axes, r);
        for a in (0..3).filter(|&a| axes[a].is_some()) {
            let (first, last) = ranges[a];
            entries[a][first] += 1;
            exits[a][last] += 1;
            if first == last {
                grow(&mut left[a], first, &r.bounds);
                grow(&mut right[a], first, &r.bounds);
            }
        }
        if !crosses {
            continue;
        }
        // no polygon (capacity overflow, not expected): nothing is added, still a bound
        let Some(poly) = Polygon::triangle(&scene.triangle(r.tri as usize)).try_clip_to_box(&r.bounds) else {
            continue;
        };
        // each vertex clamped to the reference box as the chopping does, as the smallest f32
        // box around it (the same on every axis)
        let (lo, hi) = (r.bounds.min.as_dvec3(), r.bounds.max.as_dvec3());
        let mut points = [Aabb::EMPTY; MAX_POLYGON];
        for (p, v) in points.iter_mut().zip(poly.vertices()) {
            let c = v.clamp(lo, hi);
            *p = Aabb {
                min: Vec3::new(round_down(c.x), round_down(c.y), round_down(c.z)),
                max: Vec3::new(round_up(c.x), round_up(c.y), round_up(c.z)),
            };
        }
        for (a, planes) in axes.iter().enumerate() {
            let Some(planes) = planes else { continue };
            let (first, last) = ranges[a];
            if first == last {
                continue;
            }
            let slabs = SlabPlanes { planes: &planes.planes64, lo: planes.lo as f64, scale: planes.scale };
            // the planes strictly between the vertices' extremes, inside the box's range
            let (v_lo, v_hi) =
                poly.vertices().iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), v| (l.min(v[a]), h.max(v[a])));
            let j_lo = (first + 1).max(slabs.count_inner(v_lo, false) + 1);
            let j_hi = last.min(slabs.count_inner(v_hi, true));
            if j_lo <= j_hi {
                straddle[a][j_lo] += 1;
                straddle[a][j_hi + 1] -= 1;
            }
            for (v, point) in poly.vertices().iter().zip(&points) {
                // the chopping's slab of the vertex, and the one below when it lies on its plane
                let s = slabs.count_inner(v[a], false).clamp(first, last);
                let below = if s > first && v[a] == planes.planes64[s] { s - 1 } else { s };
                grow(&mut left[a], below, point);
                grow(&mut right[a], s, point);
            }
        }
    }
    [0, 1, 2].map(|a| {
        let planes = axes[a].as_ref()?;
        let mut crossing = 0;
        for d in straddle[a].iter_mut() {
            crossing += *d;
            *d = crossing;
        }
        Some(bound_sweep(&left[a], &right[a], &entries[a], &exits[a], (a, &planes.planes, &straddle[a])))
    })
}

/// `crate::split::clip::round_down` (the largest f32 at or below `x`) without branches, so
/// that rounding a node's bins costs no mispredictions and vectorises.
#[inline(always)]
fn round_down_fast(x: f64) -> f32 {
    let f = x as f32;
    let bits = f.to_bits();
    // the next f32 toward −∞: bits − 1 above zero, bits + 1 below, −tiny for ±0
    let toward = bits.wrapping_add((bits >> 31 << 1).wrapping_sub(1));
    let zero = ((bits & 0x7fff_ffff == 0) as u32).wrapping_neg();
    let stepped = (toward & !zero) | (0x8000_0001 & zero);
    let up = ((f as f64 > x) as u32).wrapping_neg();
    f32::from_bits((bits & !up) | (stepped & up))
}

/// Whether a node bounds its spatial splits before chopping, from what bounding did above it
/// on its path: after a bound that skipped no axis, the next 1, 3, 7, then 15 levels chop
/// without one, so that where spatial splits win everywhere (the zoo's hair) bounding costs
/// little, and where they rarely do it goes on. Only the work depends on it, not the tree.
#[derive(Clone, Copy, Debug, Default)]
struct BoundPace {
    /// Levels left to chop without bounding.
    skip: u8,
    /// Bounds in a row that skipped nothing (0–4).
    misses: u8,
}

impl BoundPace {
    /// The pace for the children: after bounding (`Some(skipped an axis)`) or not (`None`).
    fn next(self, bounded: Option<bool>) -> BoundPace {
        match bounded {
            Some(true) => BoundPace::default(),
            Some(false) => {
                let misses = (self.misses + 1).min(4);
                BoundPace { skip: (1 << misses) - 1, misses }
            }
            None => BoundPace { skip: self.skip.saturating_sub(1), misses: self.misses },
        }
    }
}

/// The cheapest spatial split of each axis that could beat `object_cost`: (Σ A·N in f32 half
/// areas, plane position); `None` for an axis whose every plane costs at least that much.
/// Nodes of [`BOUND_FIRST_MIN_REFS`] to [`PARALLEL_BINNING`] references whose `pace` allows
/// first bound every plane's cost ([`spatial_lower_bounds`]) and chop only the axes where some
/// bound is below `object_cost`; the result is the same as chopping every axis. Also returns
/// whether the node bounded and, if so, whether that skipped an axis.
fn spatial_splits(
    ctx: &Context,
    refs: &[Reference],
    bounds: &Aabb,
    object_cost: f32,
    pace: BoundPace,
) -> ([Option<(f32, f32)>; 3], Option<bool>) {
    let k_bins = ctx.params.spatial_bins as usize;
    let mut axes = [0, 1, 2].map(|a| AxisPlanes::new(bounds, a, k_bins));
    let mut bounded = None;
    if ctx.bound_first && pace.skip == 0 && (BOUND_FIRST_MIN_REFS..PARALLEL_BINNING).contains(&refs.len()) {
        let lower = spatial_lower_bounds(ctx.scene, refs, &axes);
        let mut skipped = 0;
        for (axis, lower) in axes.iter_mut().zip(lower) {
            if lower.is_some_and(|costs| costs.iter().all(|&c| c >= object_cost)) {
                *axis = None;
                skipped += 1;
            }
        }
        bounded = Some(skipped > 0);
        if axes.iter().all(Option::is_none) {
            return ([None, None, None], bounded);
        }
    }
    let bins = if refs.len() >= PARALLEL_BINNING {
        refs.par_chunks(BINNING_CHUNK)
            .map(|chunk| {
                let mut bins = SpatialBins::new(k_bins);
                bins.add(ctx.scene, chunk, &axes);
                bins
            })
            .reduce_with(SpatialBins::merge)
            .expect("refs not empty")
    } else {
        let mut bins = SpatialBins::new(k_bins);
        bins.add(ctx.scene, refs, &axes);
        bins
    };
    ([0, 1, 2].map(|a| axes[a].as_ref().and_then(|planes| cheapest_plane(&bins.plane_costs(a), planes))), bounded)
}

/// The two sides of a spatial split at `axis = pos`, with straddlers unsplit or duplicated
/// (at most `allowance` duplicates), or `None` when a side would be empty.
/// Returns (left, left box, right, right box, duplicates made).
fn spatial_partition(
    ctx: &Context,
    node: &NodeRefs,
    axis: usize,
    pos: f32,
    allowance: u64,
) -> Option<(NodeRefs, Aabb, NodeRefs, Aabb, u64)> {
    let refs = &node.refs;
    // per parent position: its position in its child (top bit: left), or STRADDLES
    const LEFT: u32 = 1 << 31;
    const STRADDLES: u32 = u32::MAX;
    let mut dest = vec![STRADDLES; refs.len()];
    let (mut left, mut right, mut straddlers) = (Vec::new(), Vec::new(), Vec::new());
    let (mut lb, mut rb) = (Aabb::EMPTY, Aabb::EMPTY);
    for (r, d) in refs.iter().zip(dest.iter_mut()) {
        if r.bounds.min[axis] >= pos {
            *d = right.len() as u32;
            right.push(*r);
            rb.grow_aabb(&r.bounds);
        } else if r.bounds.max[axis] <= pos {
            *d = LEFT | left.len() as u32;
            left.push(*r);
            lb.grow_aabb(&r.bounds);
        } else {
            straddlers.push(*r);
        }
    }
    let (left_kept, right_kept) = (left.len(), right.len());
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
                // both boxes shrink (the plane lies strictly inside the reference's box); the
                // test keeps that local: a split that left a side the full box is no split
                let shrinks = lf != r.bounds && rf != r.bounds;
                if shrinks && duplicates < allowance && both < keep_left.min(keep_right) {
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
    // Child orders: the kept references in the parent's order, merged with the sorted
    // straddlers (which come after them in position, so they lose key ties).
    let child_orders = |child: &[Reference], kept: usize, is_left: bool| -> [Vec<u32>; 3] {
        [0, 1, 2].map(|a| {
            let kept_order = node.orders[a].iter().filter_map(|&p| {
                let d = dest[p as usize];
                (d != STRADDLES && (d & LEFT != 0) == is_left).then_some(d & !LEFT)
            });
            merge_orders(child, kept_order, &sorted_positions(child, kept..child.len(), a), a)
        })
    };
    let (lo, ro) = (child_orders(&left, left_kept, true), child_orders(&right, right_kept, false));
    Some((NodeRefs { refs: left, orders: lo }, lb, NodeRefs { refs: right, orders: ro }, rb, duplicates))
}

/// True when every reference is a copy of the first one's fragment: the same box and a
/// triangle with the same corners (in any order).
fn coincident(scene: &Scene, refs: &[Reference]) -> bool {
    let corners = |r: &Reference| {
        let mut c = scene.triangle(r.tri as usize).map(|v| v.to_array().map(f32::to_bits));
        c.sort_unstable();
        c
    };
    let Some(first) = refs.first() else { return false };
    let want = corners(first);
    refs.iter().all(|r| r.bounds == first.bounds && (r.tri == first.tri || corners(r) == want))
}

/// Merges two runs of positions of `refs`, each sorted by (key on `axis`, position), where
/// every position of `kept` is below every position of `added`.
fn merge_orders(refs: &[Reference], kept: impl Iterator<Item = u32>, added: &[u32], axis: usize) -> Vec<u32> {
    let mut out = Vec::with_capacity(refs.len());
    let mut added = added.iter().copied().peekable();
    for p in kept {
        let key = centroid_key(&refs[p as usize], axis);
        while let Some(q) = added.next_if(|&q| centroid_key(&refs[q as usize], axis) < key) {
            out.push(q);
        }
        out.push(p);
    }
    out.extend(added);
    out
}

/// Shares a duplicate allowance between two children in proportion to their sizes.
fn share(allowance: u64, nl: usize, nr: usize) -> (u64, u64) {
    let l = (allowance as u128 * nl as u128 / (nl + nr) as u128) as u64;
    (l, allowance - l)
}

fn make_leaf(bounds: Aabb, mut refs: Vec<Reference>) -> Tree {
    // sweep_sah's leaf order: x centroid, then triangle id
    refs.sort_by_key(|r| centroid_key(r, 0));
    Tree::Leaf(bounds, refs)
}

fn build_node(ctx: &Context, node: NodeRefs, bounds: Aabb, depth: u32, allowance: u64, pace: BoundPace) -> Tree {
    let n = node.len();
    let p = ctx.params;
    if n <= 1 {
        return make_leaf(bounds, node.refs);
    }
    let half_area = bounds.half_area();
    let sweeps = depth < p.max_depth && half_area > 0.0;
    let mut best = [(f32::INFINITY, 0usize); 3];
    if sweeps {
        let mut suffix_area = vec![0.0f32; n];
        for (b, order) in best.iter_mut().zip(&node.orders) {
            *b = sweep_axis(&node.refs, order, &mut suffix_area);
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
    let mut bounded = None;
    if sweeps && allowance > 0 && depth < p.max_spatial_depth && object_cost.is_finite() {
        let (order, k) = (&node.orders[axis], best[axis].1);
        let overlap = union_of(&node.refs, &order[..k]).intersection(&union_of(&node.refs, &order[k..]));
        // a node of copies of one fragment is left to object splits (see the module notes)
        if !overlap.is_empty() && overlap.half_area() >= ctx.overlap_threshold && !coincident(ctx.scene, &node.refs) {
            let (splits, b) = spatial_splits(ctx, &node.refs, &bounds, object_cost, pace);
            bounded = b;
            for (a, s) in splits.into_iter().enumerate() {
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

    let spatial_sides = match (decision, spatial) {
        (Decision::Leaf, _) => return make_leaf(bounds, node.refs),
        (Decision::Sah, Some((_, a, pos))) => spatial_partition(ctx, &node, a, pos, allowance),
        _ => None,
    };
    let (left, lb, right, rb, rest) = match spatial_sides {
        Some((left, lb, right, rb, dups)) => {
            drop(node); // not held through the recursion
            (left, lb, right, rb, allowance - dups)
        }
        None => {
            let (a, k) =
                if decision == Decision::Median { (bounds.largest_axis(), n / 2) } else { (axis, best[axis].1) };
            let (left, lb, right, rb) = node.object_partition(a, k);
            (left, lb, right, rb, allowance)
        }
    };
    let (al, ar) = share(rest, left.len(), right.len());
    let pace = pace.next(bounded);
    let (l, r) = if n >= PARALLEL_SUBTREE {
        rayon::join(
            || build_node(ctx, left, lb, depth + 1, al, pace),
            || build_node(ctx, right, rb, depth + 1, ar, pace),
        )
    } else {
        (build_node(ctx, left, lb, depth + 1, al, pace), build_node(ctx, right, rb, depth + 1, ar, pace))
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
    let allowance = if params.spatial_enabled() {
        params.reference_limit(scene.triangle_count()).saturating_sub(refs.len() as u64)
    } else {
        0
    };
    let (nodes, refs) = build_tree(scene, refs, params, bounds, allowance, true);
    Bvh { nodes, refs, info }
}

/// The tree of [`sbvh_from_refs`], flattened; `bound_first` as in [`Context`].
fn build_tree(
    scene: &Scene,
    refs: Vec<Reference>,
    params: &SbvhParams,
    bounds: Aabb,
    allowance: u64,
    bound_first: bool,
) -> (Vec<Node>, Vec<Reference>) {
    let overlap_threshold =
        if params.spatial_enabled() { (params.alpha * bounds.half_area() as f64) as f32 } else { f32::INFINITY };
    let ctx = Context { scene, params, overlap_threshold, bound_first };
    flatten(build_node(&ctx, NodeRefs::new(refs), bounds, 0, allowance, BoundPace::default()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::split::clip::{chop_into_slabs, clip_triangle_to_box, WideAabb};
    use bvhq_core::rng::Rng;
    use bvhq_core::Vec3;

    /// Long thin triangles at random: most cross many bins, some lie inside one.
    fn slivers(n: usize, seed: u64) -> Scene {
        let mut r = Rng::new(seed);
        let mut p = Vec::new();
        for k in 0..n {
            let a = Vec3::new(r.f32(), r.f32(), r.f32());
            let len = if k % 3 == 0 { 0.01 } else { 0.6 };
            let b = a + (Vec3::new(r.f32(), r.f32(), r.f32()) - 0.5) * len;
            p.extend([a, b, a + Vec3::new(r.f32(), r.f32(), r.f32()) * 0.01]);
        }
        let idx = (0..n as u32).map(|t| [3 * t, 3 * t + 1, 3 * t + 2]).collect();
        Scene::new("slivers", "test", p, idx).unwrap()
    }

    fn context<'a>(scene: &'a Scene, params: &'a SbvhParams) -> Context<'a> {
        Context { scene, params, overlap_threshold: 0.0, bound_first: true }
    }

    /// Every order of `node` is its references sorted afresh by (key, position).
    fn assert_orders_sorted(node: &NodeRefs) {
        let n = node.len();
        for a in 0..3 {
            assert_eq!(node.orders[a], sorted_positions(&node.refs, 0..n, a), "axis {a}");
        }
    }

    #[test]
    fn kept_orders_equal_fresh_sorts_through_partitions() {
        let scene = slivers(400, 3);
        let params = SbvhParams::default();
        let ctx = context(&scene, &params);
        let node = NodeRefs::new(triangle_references(&scene));
        assert_orders_sorted(&node);
        let bounds = node.refs.iter().fold(Aabb::EMPTY, |b, r| b.union(&r.bounds));
        // spatial partitions at planes through the middle of each axis, then object ones
        let mut spatial_children = Vec::new();
        for axis in 0..3 {
            let pos = bounds.center()[axis];
            let (l, lb, r, rb, dups) = spatial_partition(&ctx, &node, axis, pos, u64::MAX).unwrap();
            assert!(dups > 0);
            assert_eq!(l.len() + r.len(), node.len() + dups as usize);
            assert_eq!(lb, l.refs.iter().fold(Aabb::EMPTY, |b, r| b.union(&r.bounds)));
            assert_eq!(rb, r.refs.iter().fold(Aabb::EMPTY, |b, r| b.union(&r.bounds)));
            assert_orders_sorted(&l);
            assert_orders_sorted(&r);
            spatial_children.push(l);
        }
        for child in spatial_children {
            for (axis, k) in [(0, 1), (1, child.len() / 2), (2, child.len() - 1)] {
                let expected_left: Vec<Reference> =
                    child.orders[axis][..k].iter().map(|&p| child.refs[p as usize]).collect();
                let (l, lb, r, rb) =
                    NodeRefs { refs: child.refs.clone(), orders: child.orders.clone() }.object_partition(axis, k);
                assert_eq!(l.refs, expected_left);
                assert_eq!((l.len(), r.len()), (k, child.len() - k));
                assert_eq!(lb, l.refs.iter().fold(Aabb::EMPTY, |b, r| b.union(&r.bounds)));
                assert_eq!(rb, r.refs.iter().fold(Aabb::EMPTY, |b, r| b.union(&r.bounds)));
                assert_orders_sorted(&l);
                assert_orders_sorted(&r);
            }
        }
    }

    #[test]
    fn fast_rounding_equals_the_clipper_rounding() {
        use crate::split::clip::round_down;
        let mut r = Rng::new(11);
        let mut xs = vec![0.0, -0.0, 1e-50, -1e-50, f64::INFINITY, f64::NEG_INFINITY, 1e39, -1e39, f32::MAX as f64];
        for _ in 0..20000 {
            let m = (r.f32() as f64 - 0.5) * 10f64.powi((r.f32() * 40.0) as i32 - 20);
            xs.extend([m, m as f32 as f64, -(m as f32 as f64)]);
        }
        for x in xs {
            assert_eq!(round_down_fast(x).to_bits(), round_down(x).to_bits(), "{x:e}");
        }
    }

    #[test]
    fn chunked_binning_equals_one_pass() {
        let scene = slivers(3000, 5);
        let refs = triangle_references(&scene);
        let bounds = refs.iter().fold(Aabb::EMPTY, |b, r| b.union(&r.bounds));
        let axes = [0, 1, 2].map(|a| AxisPlanes::new(&bounds, a, 32));
        let mut one = SpatialBins::new(32);
        one.add(&scene, &refs, &axes);
        let chunked = refs
            .chunks(333)
            .map(|c| {
                let mut b = SpatialBins::new(32);
                b.add(&scene, c, &axes);
                b
            })
            .reduce(SpatialBins::merge)
            .unwrap();
        assert_eq!(one.boxes, chunked.boxes);
        // and the box arrays hold what the reference chopping into boxes gives
        let mut wide = vec![WideAabb::EMPTY; 3 * 32];
        for r in &refs {
            let poly = Polygon::triangle(&scene.triangle(r.tri as usize)).try_clip_to_box(&r.bounds).unwrap();
            for (a, planes) in axes.iter().enumerate() {
                let planes = planes.as_ref().unwrap();
                let (first, last) = planes.bin_range(r.bounds.min[a], r.bounds.max[a]);
                if first == last {
                    wide[a * 32 + first].grow_aabb(&r.bounds);
                } else {
                    chop_into_slabs(&poly, a, &planes.planes, (first, last), &r.bounds, &mut wide[a * 32..][..32]);
                }
            }
        }
        for a in 0..3 {
            for j in 0..32 {
                let w = wide[a * 32 + j];
                let block = &one.boxes[6 * a * 32..][..6 * 32];
                let got = [0, 1, 2, 3, 4, 5].map(|c| block[c * 32 + j]);
                assert_eq!(got, [w.min.x, w.min.y, w.min.z, w.max.x, w.max.y, w.max.z], "axis {a} bin {j}");
            }
        }
        assert_eq!(one.entries, chunked.entries);
        assert_eq!(one.exits, chunked.exits);
        assert_eq!(one.entries.iter().sum::<u32>(), 3 * refs.len() as u32);
    }

    /// The bins (on all three axes at once, references inside one bin taking their box, the
    /// others chopped) equal, up to rounding, the union over references of the triangle
    /// clipped to each slab the reference's box reaches.
    #[test]
    fn bins_equal_clipping_every_reference_to_every_slab() {
        let scene = slivers(300, 9);
        let mut refs = triangle_references(&scene);
        // some fragments: references cut in half on x
        for r in refs.iter_mut().step_by(4) {
            let mid = r.bounds.center().x;
            if let Some(b) = split_fragment(&scene.triangle(r.tri as usize), &r.bounds, 0, mid).below {
                r.bounds = b;
            }
        }
        let bounds = refs.iter().fold(Aabb::EMPTY, |b, r| b.union(&r.bounds));
        let k = 16;
        let axes = [0, 1, 2].map(|a| AxisPlanes::new(&bounds, a, k));
        let mut bins = SpatialBins::new(k);
        bins.add(&scene, &refs, &axes);
        for (a, planes) in axes.iter().enumerate() {
            let planes = planes.as_ref().unwrap();
            let mut expected = vec![Aabb::EMPTY; k];
            let (mut entries, mut exits) = (vec![0u32; k], vec![0u32; k]);
            for r in &refs {
                let (first, last) = planes.bin_range(r.bounds.min[a], r.bounds.max[a]);
                assert!(planes.planes[first] <= r.bounds.min[a] && r.bounds.max[a] <= planes.planes[last + 1]);
                entries[first] += 1;
                exits[last] += 1;
                for (j, e) in expected.iter_mut().enumerate().take(last + 1).skip(first) {
                    let mut slab = r.bounds;
                    slab.min[a] = slab.min[a].max(planes.planes[j]);
                    slab.max[a] = slab.max[a].min(planes.planes[j + 1]);
                    e.grow_aabb(&clip_triangle_to_box(&scene.triangle(r.tri as usize), &slab));
                }
            }
            assert_eq!(&bins.entries[a * k..][..k], &entries[..]);
            assert_eq!(&bins.exits[a * k..][..k], &exits[..]);
            for (j, &want) in expected.iter().enumerate() {
                let got = bins.bin_box(a, j);
                if want.is_empty() {
                    assert!(got.is_empty(), "axis {a} bin {j}: {got:?}");
                    continue;
                }
                let d = (got.min - want.min).abs().max_element().max((got.max - want.max).abs().max_element());
                assert!(d <= 1e-6, "axis {a} bin {j}: {got:?} vs {want:?}");
            }
        }
    }

    /// Every plane's lower bound is at most its cost from the chopped bins, on every axis, for
    /// nodes of whole triangles and of fragments, at two bin counts; and the bounds are not
    /// vacuous (most planes' bounds are positive).
    #[test]
    fn lower_bounds_never_exceed_the_chopped_costs() {
        let (mut planes_seen, mut positive) = (0usize, 0usize);
        for seed in 0..6 {
            let scene = slivers(400, 20 + seed);
            let mut refs = triangle_references(&scene);
            for (i, r) in refs.iter_mut().enumerate().filter(|(i, _)| i % 3 != 0) {
                let axis = i % 3;
                let mid = r.bounds.center()[axis];
                let side = split_fragment(&scene.triangle(r.tri as usize), &r.bounds, axis, mid);
                if let Some(b) = if i % 2 == 0 { side.below } else { side.above } {
                    r.bounds = b;
                }
            }
            // the whole set, and a sub-box's worth as a deeper node sees it
            let cell = Aabb::new(Vec3::splat(0.2), Vec3::splat(0.6));
            let inner: Vec<Reference> = refs.iter().filter(|r| cell.contains_aabb(&r.bounds)).copied().collect();
            for node in [&refs, &inner] {
                let bounds = node.iter().fold(Aabb::EMPTY, |b, r| b.union(&r.bounds));
                for k in [16, 128] {
                    let axes = [0, 1, 2].map(|a| AxisPlanes::new(&bounds, a, k));
                    let mut bins = SpatialBins::new(k);
                    bins.add(&scene, node, &axes);
                    let lower = spatial_lower_bounds(&scene, node, &axes);
                    for a in 0..3 {
                        let lower = lower[a].as_ref().unwrap();
                        let costs = bins.plane_costs(a);
                        assert_eq!(lower.len(), costs.len());
                        for (j, (&l, &c)) in lower.iter().zip(&costs).enumerate() {
                            assert!(l <= c, "seed {seed} k {k} axis {a} plane {j}: bound {l} > cost {c}");
                            assert_eq!(l.is_finite(), c.is_finite(), "the same empty sides");
                            planes_seen += 1;
                            positive += (l > 0.0) as usize;
                        }
                    }
                }
            }
        }
        assert!(positive * 10 > planes_seen * 9, "{positive} of {planes_seen} bounds positive");
    }

    /// Bounding before chopping skips work, never changes the tree: the same nodes and
    /// references with and without it, on scenes where spatial splits are made.
    #[test]
    fn bounding_first_gives_the_same_tree() {
        for seed in 0..4 {
            let scene = slivers(1500, 40 + seed);
            let params = SbvhParams::default();
            let refs = triangle_references(&scene);
            let bounds = refs.iter().fold(Aabb::EMPTY, |b, r| b.union(&r.bounds));
            let allowance = params.reference_limit(scene.triangle_count()) - refs.len() as u64;
            let with = build_tree(&scene, refs.clone(), &params, bounds, allowance, true);
            let without = build_tree(&scene, refs.clone(), &params, bounds, allowance, false);
            assert!(with.1.len() > refs.len(), "seed {seed}: no spatial split made");
            assert_eq!(with.0, without.0, "seed {seed}: nodes");
            assert_eq!(with.1, without.1, "seed {seed}: references");
        }
    }

    /// Bounds that skip nothing make the next bound 2, 4, 8, then 16 levels further down; one
    /// that skips an axis brings it back to the next level.
    #[test]
    fn bound_pace_backs_off_and_recovers() {
        let mut pace = BoundPace::default();
        let mut gaps = Vec::new();
        for _ in 0..5 {
            pace = pace.next(Some(false));
            let mut levels = 1;
            while pace.skip > 0 {
                pace = pace.next(None);
                levels += 1;
            }
            gaps.push(levels);
        }
        assert_eq!(gaps, [2, 4, 8, 16, 16]);
        let pace = pace.next(Some(true));
        assert_eq!((pace.skip, pace.misses), (0, 0));
    }
}
