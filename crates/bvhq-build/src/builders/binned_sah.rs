//! Binned SAH builder: Wald, *On fast Construction of SAH-based Bounding Volume Hierarchies*
//! (IEEE RT 2007).
//!
//! Per node, the reference centroids are put into K bins (default 16) spanning the node's
//! *centroid* bounds on each of the three axes; prefix and suffix sweeps over the bins price
//! every bin boundary with C_inn·A + C_tri·(A_L·N_L + A_R·N_R) against the leaf cost
//! C_tri·A·N. Leaf and split rules, defaults (max_leaf_size 8, C_inn 1.2, C_tri 1.0,
//! max_depth 64) and the median fallback (at max_depth, for zero-area boxes and for nodes
//! whose centroids all coincide) are those of the sweep builder, so large K approaches the
//! sweep result.
//!
//! Speed: the three axes' bin sweeps run in the same loops (independent dependency chains);
//! nodes are appended in depth-first pre-order as they are made (no slot array to fill and
//! compact). With more than one thread in the pool, subtrees above a size threshold are built
//! in parallel (rayon::join, a right subtree built into its own array and appended after the
//! left one) and large nodes bin in parallel chunks merged by exact unions and integer sums,
//! so the tree does not depend on thread timing; with one thread none of that machinery runs.
//! Per item: the box is read with two unaligned SIMD loads, the bin indices come from one
//! truncating conversion, and nodes of 256 or more items bin into two alternating bin sets
//! (consecutive items often share a bin, and one set makes each update wait for the last).
//! Small nodes (fewer than 2·K items) keep a mask of their non-empty bins: the sweep visits
//! only those, by bit scans, and clears only those. The children's boxes and counts are
//! unions of the chosen axis's bins (exact); the partition is out of place into a second
//! array, stable and branch-free (a conditional move of the destination, the left count
//! known from the bins), so the children's items alternate between the two arrays and each
//! leaf writes its references out when it is made; inside a leaf made by SAH splits the
//! references are in input order. (docs/performance.md keeps the measurements behind these
//! choices and the variants that were tried and dropped.)

use super::sweep_sah::{append_subtree, check_sah_params, decide, Decision};
use crate::common::{build_info, triangle_references};
use crate::params::{invalid, BuildError, Params};
use crate::{BuilderParams, ParamBuilder};
use bvhq_core::{Aabb, Bvh, Node, NodeKind, Reference, Scene, Vec3};
use glam::Vec3A;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Parameters of the `binned_sah` builder (Wald 2007): top-down SAH object splits over
/// centroid bins.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BinnedSahParams {
    /// Bins per axis (2..=1024).
    pub bins: u32,
    /// The largest leaf, in references (1..=64).
    pub max_leaf_size: u32,
    /// SAH cost of an inner node (the paper's C_inn).
    pub c_inn: f64,
    /// SAH cost of one triangle test (the paper's C_tri).
    pub c_tri: f64,
    /// Depth from which nodes are no longer split by the SAH (0..=1024).
    pub max_depth: u32,
}

impl Default for BinnedSahParams {
    fn default() -> Self {
        BinnedSahParams { bins: 16, max_leaf_size: 8, c_inn: bvhq_core::C_INN, c_tri: bvhq_core::C_TRI, max_depth: 64 }
    }
}

impl Params for BinnedSahParams {
    fn check(&self, builder: &str) -> Result<(), BuildError> {
        if !(2..=1024).contains(&self.bins) {
            return Err(invalid(builder, "bins", self.bins, "must be in 2..=1024"));
        }
        check_sah_params(builder, self.max_leaf_size, self.c_inn, self.c_tri, self.max_depth)
    }
}

/// The `binned_sah` builder.
pub type BinnedSah = ParamBuilder<BinnedSahParams>;

impl BuilderParams for BinnedSahParams {
    const NAME: &'static str = "binned_sah";

    fn build_checked(&self, scene: &Scene) -> Result<Bvh, BuildError> {
        let refs = triangle_references(scene);
        Ok(binned_sah_from_refs(scene, refs, self, Self::NAME, self.to_json(), false))
    }
}

/// A reference as the builder moves it: its box and its index in the input array.
#[derive(Clone, Copy, Debug)]
#[repr(C)]
struct Item {
    bounds: Aabb,
    id: u32,
}

impl Item {
    /// The box corners in SIMD lanes, from two unaligned 16-byte loads and one shuffle (glam's
    /// `Vec3 → Vec3A` takes four instructions per corner). The fourth lanes hold other
    /// coordinates of the same box (finite floats) and are never read.
    #[inline(always)]
    fn corners(&self) -> (Vec3A, Vec3A) {
        #[cfg(target_arch = "x86_64")]
        {
            use std::arch::x86_64::{_mm_loadu_ps, _mm_shuffle_ps};
            let p = self as *const Item as *const f32;
            // SAFETY: `Item` is `repr(C)` with `Aabb` (`repr(C)`, two `Vec3`s of three f32)
            // first: floats 0..3 are min.xyz and max.x, floats 2..6 are min.z and max.xyz, all
            // inside the item. SSE is part of the x86-64 baseline.
            unsafe {
                let min = _mm_loadu_ps(p);
                let zmax = _mm_loadu_ps(p.add(2));
                // (min.z, max.x, max.y, max.z) → (max.x, max.y, max.z, min.z)
                let max = _mm_shuffle_ps::<0b00_11_10_01>(zmax, zmax);
                (Vec3A::from(min), Vec3A::from(max))
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            (Vec3A::from(self.bounds.min), Vec3A::from(self.bounds.max))
        }
    }

    /// Twice the box centre (the factor cancels in the binning and saves a multiply).
    #[inline]
    fn centroid2(&self) -> Vec3 {
        self.bounds.min + self.bounds.max
    }
}

/// A bin: the box of its references (SIMD lanes) and their count.
#[derive(Clone, Copy)]
struct Bin {
    min: Vec3A,
    max: Vec3A,
    count: u32,
}

const EMPTY_BIN: Bin = Bin { min: Vec3A::INFINITY, max: Vec3A::NEG_INFINITY, count: 0 };

impl Bin {
    #[inline]
    fn grow(&mut self, min: Vec3A, max: Vec3A) {
        self.min = self.min.min(min);
        self.max = self.max.max(max);
    }
}

/// Half area of a box known to be non-empty.
#[inline]
fn half_area(min: Vec3A, max: Vec3A) -> f32 {
    let d = max - min;
    d.x * d.y + d.y * d.z + d.z * d.x
}

/// Maps doubled centroids to bins on each axis over the node's (doubled) centroid bounds.
#[derive(Clone, Copy)]
struct Binning {
    origin: Vec3,
    /// Bins per unit length, 0 on axes where all centroids coincide.
    scale: Vec3,
    bins: usize,
}

impl Binning {
    fn new(centroid2_bounds: &Aabb, bins: usize) -> Binning {
        let e = centroid2_bounds.extent();
        let inv = |d: f32| if d > 0.0 { bins as f32 / d } else { 0.0 };
        Binning { origin: centroid2_bounds.min, scale: Vec3::new(inv(e.x), inv(e.y), inv(e.z)), bins }
    }

    /// Bin index per axis (the float-to-int cast saturates; NaN from 0·inf goes to bin 0): the
    /// reference form that [`Binning::bin_a`] and the partition's float compare are checked
    /// against in debug builds.
    #[inline]
    fn bin(&self, c2: Vec3) -> [usize; 3] {
        let q = (c2 - self.origin) * self.scale;
        let last = self.bins - 1;
        [(q.x as u32 as usize).min(last), (q.y as u32 as usize).min(last), (q.z as u32 as usize).min(last)]
    }

    /// [`Binning::bin`] in SIMD lanes from the doubled centroid as a `Vec3A`: the same
    /// indices (q is clamped to [0, last] with NaN going to 0, then truncated, which for
    /// such q equals the saturating cast followed by the min).
    #[inline(always)]
    fn bin_a(&self, c2: Vec3A, origin: Vec3A, scale: Vec3A, last: Vec3A) -> [usize; 3] {
        let q = (c2 - origin) * scale;
        // `max` first so that a NaN lane becomes 0: glam's max/min take the other operand
        // when one is NaN on x86 (maxps semantics) — made explicit here with a select.
        let q = Vec3A::select(q.cmpge(Vec3A::ZERO), q, Vec3A::ZERO).min(last);
        truncate_lanes(q)
    }

    /// Bin index on one axis, as [`Binning::bin`].
    #[inline]
    fn bin_on(&self, c2: Vec3, axis: usize) -> usize {
        let q = (c2[axis] - self.origin[axis]) * self.scale[axis];
        (q as u32 as usize).min(self.bins - 1)
    }
}

/// The lanes of `q` (each in [0, 2²⁴]) truncated to integers: one `cvttps2dq` on x86-64
/// (glam's `as_uvec3` makes three saturating scalar casts).
#[inline(always)]
fn truncate_lanes(q: Vec3A) -> [usize; 3] {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{__m128, _mm_cvtsi128_si32, _mm_cvtsi128_si64, _mm_cvttps_epi32, _mm_unpackhi_epi64};
        let v: __m128 = q.into();
        // SAFETY: SSE2 is part of the x86-64 baseline. The lanes go to integer registers
        // directly (lanes 0 and 1 as one 64-bit move) rather than through a stack copy.
        let (lo, hi) = unsafe {
            let i = _mm_cvttps_epi32(v);
            (_mm_cvtsi128_si64(i) as u64, _mm_cvtsi128_si32(_mm_unpackhi_epi64(i, i)) as u32)
        };
        [lo as u32 as usize, (lo >> 32) as usize, hi as usize]
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let i = q.as_uvec3();
        [i.x as usize, i.y as usize, i.z as usize]
    }
}

/// Per-thread working memory of the bin sweep and the partition, reused from node to node.
/// `bins` are all empty between nodes: a node clears the bins it filled once its split is
/// chosen (small nodes only the few they touched), so no node pays for clearing all 3·K.
struct Scratch {
    bins: Vec<Bin>,
    odd: Vec<Bin>,
    right_area: Vec<f32>,
    right_count: Vec<u32>,
    nonempty: Vec<usize>,
}

impl Scratch {
    fn new(k: usize) -> Scratch {
        Scratch {
            bins: vec![EMPTY_BIN; 3 * k],
            odd: vec![EMPTY_BIN; 3 * k],
            right_area: vec![0.0; 3 * k],
            right_count: vec![0; 3 * k],
            nonempty: Vec::with_capacity(k),
        }
    }
}

/// Bin sets of at most this many bins per axis track their non-empty bins in a `u64` mask.
const MASKED_BINS: usize = 64;

/// Bins of one chunk of items: `bins` per axis, axis-major.
fn bin_items(items: &[Item], binning: &Binning) -> Vec<Bin> {
    let mut bins = vec![EMPTY_BIN; 3 * binning.bins];
    bin_items_into(items, binning, &mut bins);
    bins
}

/// Adds one item to a bin set (`k` bins per axis, axis-major) and marks its bins in `masks`;
/// holds the binning's constants as SIMD lanes.
struct BinAdder<'a> {
    binning: &'a Binning,
    origin: Vec3A,
    scale: Vec3A,
    last: Vec3A,
}

impl<'a> BinAdder<'a> {
    fn new(binning: &'a Binning) -> BinAdder<'a> {
        BinAdder {
            binning,
            origin: Vec3A::from(binning.origin),
            scale: Vec3A::from(binning.scale),
            last: Vec3A::splat((binning.bins - 1) as f32),
        }
    }

    #[inline(always)]
    fn add(&self, set: &mut [Bin], it: &Item, masks: &mut [u64; 3]) {
        let k = self.binning.bins;
        let (min, max) = it.corners();
        let b = self.binning.bin_a(min + max, self.origin, self.scale, self.last);
        debug_assert_eq!(b, self.binning.bin(it.centroid2()));
        for (axis, &i) in b.iter().enumerate() {
            debug_assert!(i < k && set.len() >= 3 * k);
            // SAFETY: `bin_a` clamps every index to k − 1 and the set holds 3·k bins.
            let bin = unsafe { set.get_unchecked_mut(axis * k + i) };
            bin.grow(min, max);
            bin.count += 1;
            masks[axis] |= 1u64 << (i & 63);
        }
    }
}

/// Adds items to `bins` (`binning.bins` per axis, axis-major). Returns per axis the mask of
/// the bins it touched (bit i for bin i; meaningful when K ≤ [`MASKED_BINS`]).
fn bin_items_into(items: &[Item], binning: &Binning, bins: &mut [Bin]) -> [u64; 3] {
    let adder = BinAdder::new(binning);
    let mut masks = [0u64; 3];
    for it in items {
        adder.add(bins, it, &mut masks);
    }
    masks
}

/// [`bin_items_into`] with even items in `bins` and odd ones in `odd`, merged into `bins`
/// at the end (`odd` left empty): the read-modify-write of consecutive items that fall in
/// the same bin no longer waits on the previous store.
fn bin_items_two_sets(items: &[Item], binning: &Binning, bins: &mut [Bin], odd: &mut [Bin]) -> [u64; 3] {
    let adder = BinAdder::new(binning);
    let mut masks = [0u64; 3];
    let mut add = |set: &mut [Bin], it: &Item| adder.add(set, it, &mut masks);
    let mut pairs = items.chunks_exact(2);
    for pair in &mut pairs {
        add(bins, &pair[0]);
        add(odd, &pair[1]);
    }
    for it in pairs.remainder() {
        add(bins, it);
    }
    for (x, y) in bins.iter_mut().zip(odd.iter_mut()) {
        x.grow(y.min, y.max);
        x.count += y.count;
        *y = EMPTY_BIN;
    }
    masks
}

/// Nodes of at least this many items bin into two alternating bin sets.
const TWO_BIN_SETS: usize = 256;
/// Items at or above this count bin in parallel chunks.
const PARALLEL_BINNING: usize = 1 << 16;
const BINNING_CHUNK: usize = 1 << 14;
/// Subtrees with at least this many references are built in parallel with their sibling.
const PARALLEL_SUBTREE: usize = 4096;

struct Context<'a> {
    params: &'a BinnedSahParams,
    /// More than one thread in the pool: fork subtrees and bin large nodes in chunks.
    parallel: bool,
}

/// The best bin boundary: (Σ A·N in half areas, axis, first bin of the right side). The three
/// axes are swept in the same loops (independent dependency chains the CPU overlaps); the
/// winner is the lowest cost, ties to the lower axis, then to the lower boundary.
fn best_bin_split(
    bins: &[Bin],
    binning: &Binning,
    right_area: &mut [f32],
    right_count: &mut [u32],
) -> (f32, usize, usize) {
    let k = binning.bins;
    let axes = [&bins[..k], &bins[k..2 * k], &bins[2 * k..3 * k]];
    // Right to left: suffix half areas and counts, axis-major in the scratch arrays.
    // Areas of empty boxes are garbage but never used: sides with no reference are skipped.
    let mut acc = [EMPTY_BIN; 3];
    for i in (1..k).rev() {
        for a in 0..3 {
            let bin = &axes[a][i];
            acc[a].grow(bin.min, bin.max);
            acc[a].count += bin.count;
            right_area[a * k + i] = half_area(acc[a].min, acc[a].max);
            right_count[a * k + i] = acc[a].count;
        }
    }
    let mut best = [(f32::INFINITY, 0usize); 3];
    let mut acc = [EMPTY_BIN; 3];
    for i in 1..k {
        for a in 0..3 {
            let bin = &axes[a][i - 1];
            acc[a].grow(bin.min, bin.max);
            acc[a].count += bin.count;
            let (c, rc) = (acc[a].count, right_count[a * k + i]);
            if c == 0 || rc == 0 {
                continue;
            }
            let cost = half_area(acc[a].min, acc[a].max) * c as f32 + right_area[a * k + i] * rc as f32;
            if cost < best[a].0 {
                best[a] = (cost, i);
            }
        }
    }
    let mut out = (f32::INFINITY, 0usize, 0usize);
    for (a, &(cost, i)) in best.iter().enumerate() {
        if binning.scale[a] != 0.0 && cost < out.0 {
            out = (cost, a, i);
        }
    }
    out
}

/// [`best_bin_split`] over the non-empty bins only, for small nodes where most bins are empty.
/// Gives the identical result: growing a box or a count by an empty bin changes nothing, so
/// every boundary inside a run of empty bins prices the same partition at bit-identical cost,
/// and the full sweep's tie rule picks the first of them — the boundary right after the last
/// non-empty bin on the left, which is the one reported here.
fn best_bin_split_sparse(
    bins: &[Bin],
    binning: &Binning,
    right_area: &mut [f32],
    nonempty: &mut Vec<usize>,
) -> (f32, usize, usize) {
    let k = binning.bins;
    let mut out = (f32::INFINITY, 0usize, 0usize);
    for a in 0..3 {
        if binning.scale[a] == 0.0 {
            continue;
        }
        let axis = &bins[a * k..(a + 1) * k];
        // The non-empty bins' indices, written without a branch per bin.
        nonempty.resize(k, 0);
        let mut m = 0;
        for (i, bin) in axis.iter().enumerate() {
            nonempty[m] = i;
            m += (bin.count > 0) as usize;
        }
        if m < 2 {
            continue;
        }
        // Right to left over the non-empty bins: right_area[j] is the half area of bins
        // nonempty[j..]; the total count gives the right counts by subtraction (integers).
        let mut acc = EMPTY_BIN;
        for j in (1..m).rev() {
            let bin = &axis[nonempty[j]];
            acc.grow(bin.min, bin.max);
            acc.count += bin.count;
            right_area[j] = half_area(acc.min, acc.max);
        }
        let total = acc.count + axis[nonempty[0]].count;
        let mut best = (f32::INFINITY, 0usize);
        let mut left = EMPTY_BIN;
        for j in 1..m {
            let bin = &axis[nonempty[j - 1]];
            left.grow(bin.min, bin.max);
            left.count += bin.count;
            let cost = half_area(left.min, left.max) * left.count as f32 + right_area[j] * (total - left.count) as f32;
            if cost < best.0 {
                best = (cost, nonempty[j - 1] + 1);
            }
        }
        if best.0 < out.0 {
            out = (best.0, a, best.1);
        }
    }
    out
}

/// [`best_bin_split_sparse`] with the non-empty bins given as one mask per axis (K ≤
/// [`MASKED_BINS`]), visited by bit scans: the same bins in the same order, so the same
/// floating-point operations and the identical result, without a pass over every bin. `n` is
/// the node's item count (each item is in one bin per axis).
fn best_bin_split_masked(
    bins: &[Bin],
    binning: &Binning,
    masks: [u64; 3],
    n: u32,
    right_area: &mut [f32],
) -> (f32, usize, usize) {
    let k = binning.bins;
    debug_assert!(k <= MASKED_BINS && right_area.len() >= k);
    let mut out = (f32::INFINITY, 0usize, 0usize);
    for (a, &mask) in masks.iter().enumerate() {
        let axis = &bins[a * k..(a + 1) * k];
        let m = mask.count_ones() as usize;
        if binning.scale[a] != 0.0 && m >= 2 {
            // Right to left over all but the lowest non-empty bin: right_area[j] is the half
            // area of the non-empty bins from the j-th (in increasing order) on.
            let mut rest = mask;
            let mut acc = EMPTY_BIN;
            for j in (1..m).rev() {
                let i = 63 - rest.leading_zeros() as usize;
                rest ^= 1 << i;
                let bin = &axis[i];
                acc.grow(bin.min, bin.max);
                right_area[j] = half_area(acc.min, acc.max);
            }
            // Left to right over all but the highest: the boundary after each.
            let mut rest = mask ^ (1 << (63 - mask.leading_zeros()));
            let mut best = (f32::INFINITY, 0usize);
            let mut left = EMPTY_BIN;
            for &area_right in &right_area[1..m] {
                let i = rest.trailing_zeros() as usize;
                rest &= rest - 1;
                let bin = &axis[i];
                left.grow(bin.min, bin.max);
                left.count += bin.count;
                let cost = half_area(left.min, left.max) * left.count as f32 + area_right * (n - left.count) as f32;
                if cost < best.0 {
                    best = (cost, i + 1);
                }
            }
            if best.0 < out.0 {
                out = (best.0, a, best.1);
            }
        }
    }
    out
}

/// Empties the bins named by `masks` (one per axis, K ≤ [`MASKED_BINS`]).
fn clear_masked(bins: &mut [Bin], k: usize, masks: [u64; 3]) {
    for (a, &mask) in masks.iter().enumerate() {
        let mut rest = mask;
        while rest != 0 {
            bins[a * k + rest.trailing_zeros() as usize] = EMPTY_BIN;
            rest &= rest - 1;
        }
    }
}

/// The boxes and the item count of both sides of the bin boundary before `first_right` on
/// `axis`: unions of the bins' boxes, which are unions of the items' boxes, so exactly the
/// boxes of the items on each side (min and max are exact).
fn sides_from_bins(bins: &[Bin], k: usize, axis: usize, first_right: usize) -> ([Aabb; 2], usize) {
    let (left, right) = bins[axis * k..(axis + 1) * k].split_at(first_right);
    let union = |bins: &[Bin]| {
        let mut acc = EMPTY_BIN;
        for bin in bins {
            acc.grow(bin.min, bin.max);
            acc.count += bin.count;
        }
        acc
    };
    let (l, r) = (union(left), union(right));
    ([Aabb::new(l.min.into(), l.max.into()), Aabb::new(r.min.into(), r.max.into())], l.count as usize)
}

/// Writes the items of `src` to `dst`, the `s` that go left first and then the others, each
/// side in the order of `src` (a stable partition, out of place: no swaps and no branch on
/// the side, which is a conditional move of the destination). An item goes left when its
/// bin on `axis` is below `first_right`. Returns the doubled-centroid boxes of both sides;
/// their boxes come from the bins.
fn partition_into(
    src: &[Item],
    dst: &mut [Item],
    s: usize,
    binning: &Binning,
    axis: usize,
    first_right: usize,
) -> [Aabb; 2] {
    match axis {
        0 => partition_on::<0>(src, dst, s, binning, first_right),
        1 => partition_on::<1>(src, dst, s, binning, first_right),
        _ => partition_on::<2>(src, dst, s, binning, first_right),
    }
}

/// [`partition_into`] on one axis, a constant so that the loop reads the coordinates directly.
fn partition_on<const AXIS: usize>(
    src: &[Item],
    dst: &mut [Item],
    s: usize,
    binning: &Binning,
    first_right: usize,
) -> [Aabb; 2] {
    debug_assert_eq!(src.len(), dst.len());
    // bin_on(c) < first_right, compared as floats: for q ≥ 0 the truncated, clamped bin is
    // below an integer f ≥ 1 exactly when q < f, and a NaN q (bin 0) goes left; `!(q >= f)`
    // is that in one compare. The same q as in the binning, so the same sides.
    let (origin, scale, f) = (binning.origin[AXIS], binning.scale[AXIS], first_right as f32);
    let (mut l, mut r) = (0usize, s);
    for it in src {
        let q = (it.bounds.min[AXIS] + it.bounds.max[AXIS] - origin) * scale;
        #[allow(clippy::neg_cmp_op_on_partial_ord)] // deliberate: a NaN q must go left
        let left = !(q >= f);
        debug_assert_eq!(left, binning.bin_on(it.centroid2(), AXIS) < first_right);
        dst[if left { l } else { r }] = *it;
        l += left as usize;
        r += !left as usize;
    }
    debug_assert!(l == s && r == src.len(), "the bins' count of the left side is exact");
    [centroid2_bounds(&dst[..s]), centroid2_bounds(&dst[s..])]
}

/// The box of the items' doubled centroids.
fn centroid2_bounds(items: &[Item]) -> Aabb {
    let (mut lo, mut hi) = (Vec3A::INFINITY, Vec3A::NEG_INFINITY);
    for it in items {
        let (min, max) = it.corners();
        let c2 = min + max;
        lo = lo.min(c2);
        hi = hi.max(c2);
    }
    Aabb::new(lo.into(), hi.into())
}

/// Bounds of items (box, doubled-centroid box).
fn item_bounds(items: &[Item]) -> (Aabb, Aabb) {
    let mut acc = [Vec3A::INFINITY, Vec3A::NEG_INFINITY, Vec3A::INFINITY, Vec3A::NEG_INFINITY];
    for it in items {
        let (min, max) = it.corners();
        let c2 = min + max;
        acc[0] = acc[0].min(min);
        acc[1] = acc[1].max(max);
        acc[2] = acc[2].min(c2);
        acc[3] = acc[3].max(c2);
    }
    (Aabb::new(acc[0].into(), acc[1].into()), Aabb::new(acc[2].into(), acc[3].into()))
}

/// True when a leaf is no dearer than any split could be: every child box holds its
/// references' boxes, so Σ A_child·N_child ≥ Σ A_ref and a split costs at least
/// C_inn·A + C_tri·Σ A_ref. Saves binning most small nodes without changing the result.
fn surely_leaf(items: &[Item], bounds: &Aabb, p: &BinnedSahParams) -> bool {
    let a = bounds.half_area() as f64;
    let sum: f64 = items.iter().map(|it| it.bounds.half_area() as f64).sum();
    a > 0.0 && p.c_tri * items.len() as f64 * a <= p.c_inn * a + p.c_tri * sum
}

/// The node's items and where they go: `items` holds them, `spare` (as long) is where a
/// split writes them for the children, `ids` receives the leaves' triangle references.
struct Span<'a> {
    items: &'a mut [Item],
    spare: &'a mut [Item],
    ids: &'a mut [u32],
}

impl<'a> Span<'a> {
    fn leaf(self, out: &mut Vec<Node>, bounds: Aabb, ref_base: u32) {
        for (id, it) in self.ids.iter_mut().zip(self.items.iter()) {
            *id = it.id;
        }
        out.push(Node::leaf(bounds, ref_base, self.items.len() as u32));
    }

    /// The two children's spans at `at`; `moved`: the children's items are in `spare`.
    fn split(self, at: usize, moved: bool) -> (Span<'a>, Span<'a>) {
        let (items, spare) = if moved { (self.spare, self.items) } else { (self.items, self.spare) };
        let (li, ri) = items.split_at_mut(at);
        let (ls, rs) = spare.split_at_mut(at);
        let (lid, rid) = self.ids.split_at_mut(at);
        (Span { items: li, spare: ls, ids: lid }, Span { items: ri, spare: rs, ids: rid })
    }
}

#[allow(clippy::too_many_arguments)]
fn build_node(
    ctx: &Context,
    scratch: &mut Scratch,
    span: Span,
    ref_base: u32,
    bounds: Aabb,
    centroid2_bounds: Aabb,
    depth: u32,
    out: &mut Vec<Node>,
) {
    let n = span.items.len();
    let p = ctx.params;
    let me = out.len();
    if n <= 1 {
        return span.leaf(out, bounds, ref_base);
    }
    let k = p.bins as usize;
    let binning = Binning::new(&centroid2_bounds, k);
    if n <= p.max_leaf_size as usize && depth < p.max_depth && surely_leaf(span.items, &bounds, p) {
        return span.leaf(out, bounds, ref_base);
    }
    let mut best = (f32::INFINITY, 0usize, 0usize);
    // The bins stay filled until the split is chosen: the children's boxes come from them.
    let binned = depth < p.max_depth && bounds.half_area() > 0.0 && binning.scale != Vec3::ZERO;
    let mut masks = None;
    if binned {
        let Scratch { bins, odd, right_area, right_count, nonempty } = scratch;
        let items = &*span.items;
        if ctx.parallel && n >= PARALLEL_BINNING {
            *bins = items.par_chunks(BINNING_CHUNK).map(|c| bin_items(c, &binning)).reduce_with(merge_bins).unwrap();
            best = best_bin_split(bins, &binning, right_area, right_count);
        } else {
            let touched = if n >= TWO_BIN_SETS {
                bin_items_two_sets(items, &binning, bins, odd)
            } else {
                bin_items_into(items, &binning, bins)
            };
            if n < 2 * k && k <= MASKED_BINS {
                best = best_bin_split_masked(bins, &binning, touched, n as u32, right_area);
                masks = Some(touched);
            } else if n < 2 * k {
                best = best_bin_split_sparse(bins, &binning, right_area, nonempty);
            } else {
                best = best_bin_split(bins, &binning, right_area, right_count);
            }
        }
    }
    let decision = decide(n, depth, bounds.half_area(), best.0, p.max_leaf_size, p.max_depth, p.c_inn, p.c_tri);
    let sah_sides = match decision {
        Decision::Sah => Some(sides_from_bins(&scratch.bins, k, best.1, best.2)),
        _ => None,
    };
    if binned {
        match masks {
            Some(masks) => clear_masked(&mut scratch.bins, k, masks),
            None => scratch.bins.fill(EMPTY_BIN),
        }
    }
    let (split, moved, boxes, centroids) = match decision {
        Decision::Leaf => return span.leaf(out, bounds, ref_base),
        Decision::Sah => {
            let (_, axis, first_right) = best;
            let (boxes, s) = sah_sides.expect("sides of an SAH split");
            let centroids = partition_into(span.items, span.spare, s, &binning, axis, first_right);
            (s, true, boxes, centroids)
        }
        Decision::Median => {
            // Object median on the largest axis of the centroid bounds, ties by id.
            let axis = if centroid2_bounds.extent() == Vec3::ZERO {
                bounds.largest_axis()
            } else {
                centroid2_bounds.largest_axis()
            };
            let key = |it: &Item| (it.centroid2()[axis], it.id);
            let items = &mut *span.items;
            items.select_nth_unstable_by(n / 2, |a, b| key(a).partial_cmp(&key(b)).expect("finite centroids"));
            let (l, r) = items.split_at(n / 2);
            let (lb, lc) = item_bounds(l);
            let (rb, rc) = item_bounds(r);
            (n / 2, false, [lb, rb], [lc, rc])
        }
    };
    debug_assert!(split > 0 && split < n);
    out.push(Node::inner(bounds, me as u32 + 1, 0));
    let (left, right) = span.split(split, moved);
    let right_ref_base = ref_base + split as u32;
    let [left_box, right_box] = boxes;
    let [left_centroids, right_centroids] = centroids;
    let right_index = if ctx.parallel && n >= PARALLEL_SUBTREE {
        // The right subtree goes into its own array, numbered from 0, and is appended after
        // the left one: the same pre-order as a sequential build.
        let mut right_nodes = Vec::new();
        rayon::join(
            || build_node(ctx, scratch, left, ref_base, left_box, left_centroids, depth + 1, out),
            || {
                let (scratch, out) = (&mut Scratch::new(k), &mut right_nodes);
                build_node(ctx, scratch, right, right_ref_base, right_box, right_centroids, depth + 1, out)
            },
        );
        append_subtree(out, right_nodes)
    } else {
        build_node(ctx, scratch, left, ref_base, left_box, left_centroids, depth + 1, out);
        let right_index = out.len() as u32;
        build_node(ctx, scratch, right, right_ref_base, right_box, right_centroids, depth + 1, out);
        right_index
    };
    out[me].kind = NodeKind::Inner { left: me as u32 + 1, right: right_index };
}

fn merge_bins(mut a: Vec<Bin>, b: Vec<Bin>) -> Vec<Bin> {
    for (x, y) in a.iter_mut().zip(&b) {
        x.grow(y.min, y.max);
        x.count += y.count;
    }
    a
}

/// A binned SAH tree over `refs` (which must not be empty). `builder_name`, `builder_params`
/// and `splits_references` go into the tree's [`bvhq_core::BuildInfo`].
pub fn binned_sah_from_refs(
    scene: &Scene,
    refs: Vec<Reference>,
    params: &BinnedSahParams,
    builder_name: &str,
    builder_params: serde_json::Value,
    splits_references: bool,
) -> Bvh {
    assert!(!refs.is_empty(), "binned_sah_from_refs needs at least one reference");
    let info = build_info(scene, builder_name, builder_params, Some(params.max_leaf_size), splits_references);
    let n = refs.len();
    let mut items: Vec<Item> =
        refs.par_iter().enumerate().map(|(i, r)| Item { bounds: r.bounds, id: i as u32 }).collect();
    let mut spare = items.clone();
    let mut ids = vec![0u32; n];
    let (bounds, centroid2_bounds) = items
        .par_chunks(BINNING_CHUNK)
        .map(item_bounds)
        .reduce(|| (Aabb::EMPTY, Aabb::EMPTY), |a, b| (a.0.union(&b.0), a.1.union(&b.1)));
    let ctx = Context { params, parallel: rayon::current_num_threads() > 1 };
    let mut nodes = Vec::with_capacity(2 * n - 1);
    let mut scratch = Scratch::new(params.bins as usize);
    let span = Span { items: &mut items, spare: &mut spare, ids: &mut ids };
    build_node(&ctx, &mut scratch, span, 0, bounds, centroid2_bounds, 0, &mut nodes);
    let out_refs = ids.par_iter().map(|&id| refs[id as usize]).collect();
    Bvh { nodes, refs: out_refs, info }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bvhq_core::rng::Rng;

    /// The sparse and the masked sweeps pick the same (cost, axis, boundary) as the full
    /// sweep, bit for bit, on random bin contents with many empty bins and many ties; the
    /// masked clear empties every bin.
    #[test]
    fn sparse_and_masked_sweeps_equal_full_sweep() {
        let mut rng = Rng::new(7);
        for case in 0..2000 {
            let k = [2usize, 3, 8, 16, 32][case % 5];
            let c2 = Aabb::new(Vec3::ZERO, Vec3::new(1.0, if case % 7 == 0 { 0.0 } else { 2.0 }, 3.0));
            let binning = Binning::new(&c2, k);
            let mut bins = vec![EMPTY_BIN; 3 * k];
            let items = 1 + (rng.next_u64() % 12) as usize;
            for _ in 0..items {
                for a in 0..3 {
                    let i = (rng.next_u64() % k as u64) as usize;
                    // Coarse coordinates so that equal boxes and equal costs occur.
                    let p = Vec3A::new(
                        (rng.next_u64() % 4) as f32,
                        (rng.next_u64() % 4) as f32,
                        (rng.next_u64() % 4) as f32,
                    );
                    let bin = &mut bins[a * k + i];
                    bin.grow(p, p + Vec3A::ONE);
                    bin.count += 1;
                }
            }
            let (mut ra, mut rc) = (vec![0.0; 3 * k], vec![0; 3 * k]);
            let full = best_bin_split(&bins, &binning, &mut ra, &mut rc);
            let sparse = best_bin_split_sparse(&bins, &binning, &mut ra, &mut Vec::new());
            let mut masks = [0u64; 3];
            for (a, mask) in masks.iter_mut().enumerate() {
                for i in 0..k {
                    *mask |= ((bins[a * k + i].count > 0) as u64) << i;
                }
            }
            let masked = best_bin_split_masked(&bins, &binning, masks, items as u32, &mut ra);
            for other in [sparse, masked] {
                assert_eq!(full.0.to_bits(), other.0.to_bits(), "case {case}: {full:?} vs {other:?}");
                if full.0.is_finite() {
                    assert_eq!((full.1, full.2), (other.1, other.2), "case {case}");
                }
            }
            clear_masked(&mut bins, k, masks);
            assert!(bins.iter().all(|b| b.count == 0 && b.min == Vec3A::INFINITY), "case {case}: cleared");
        }
    }

    /// Random items with coarse coordinates (equal centroids and boxes occur), and a few
    /// degenerate ones (zero extent).
    fn random_items(rng: &mut Rng, n: usize) -> Vec<Item> {
        (0..n)
            .map(|id| {
                let mut c = || (rng.next_u64() % 9) as f32 - 4.0;
                let min = Vec3::new(c(), c(), c());
                let e = if id % 5 == 0 { Vec3::ZERO } else { Vec3::new(c().abs(), c().abs(), c().abs()) };
                Item { bounds: Aabb::new(min, min + e), id: id as u32 }
            })
            .collect()
    }

    fn bits(bins: &[Bin]) -> Vec<(Vec3, Vec3, u32)> {
        bins.iter().map(|b| (Vec3::from(b.min), Vec3::from(b.max), b.count)).collect()
    }

    #[test]
    fn corners_are_the_box() {
        let mut rng = Rng::new(3);
        for it in random_items(&mut rng, 500) {
            let (min, max) = it.corners();
            assert_eq!((Vec3::from(min), Vec3::from(max)), (it.bounds.min, it.bounds.max));
        }
    }

    /// Binning into two alternating sets gives bit for bit the bins and masks of one set, and
    /// leaves the second set empty.
    #[test]
    fn two_bin_sets_equal_one() {
        let mut rng = Rng::new(11);
        for case in 0..200 {
            let k = [2usize, 3, 16, 64, 100][case % 5];
            let items = random_items(&mut rng, 1 + case * 3);
            let (_, c2) = item_bounds(&items);
            let binning = Binning::new(&c2, k);
            let mut one = vec![EMPTY_BIN; 3 * k];
            let masks_one = bin_items_into(&items, &binning, &mut one);
            let (mut two, mut odd) = (vec![EMPTY_BIN; 3 * k], vec![EMPTY_BIN; 3 * k]);
            let masks_two = bin_items_two_sets(&items, &binning, &mut two, &mut odd);
            assert_eq!(bits(&one), bits(&two), "case {case}");
            assert_eq!(masks_one, masks_two, "case {case}");
            assert_eq!(bits(&odd), bits(&vec![EMPTY_BIN; 3 * k]), "case {case}: odd set emptied");
            if k <= MASKED_BINS {
                for a in 0..3 {
                    for i in 0..k {
                        assert_eq!(masks_one[a] >> i & 1 == 1, one[a * k + i].count > 0, "case {case}");
                    }
                }
            }
        }
    }

    /// The out-of-place partition equals filtering the items by their bin, in input order on
    /// each side, with the left count and both sides' boxes taken from the bins and the
    /// doubled-centroid boxes equal to the items'.
    #[test]
    fn partition_into_is_the_stable_partition_by_bin() {
        let mut rng = Rng::new(5);
        for case in 0..300 {
            let k = [2usize, 4, 16, 33][case % 4];
            let items = random_items(&mut rng, 2 + case);
            let (_, c2) = item_bounds(&items);
            let binning = Binning::new(&c2, k);
            let mut bins = vec![EMPTY_BIN; 3 * k];
            bin_items_into(&items, &binning, &mut bins);
            let axis = case % 3;
            let first_right = 1 + case % (k - 1);
            let goes_left = |it: &Item| binning.bin(it.centroid2())[axis] < first_right;
            let left: Vec<u32> = items.iter().filter(|it| goes_left(it)).map(|it| it.id).collect();
            let right: Vec<u32> = items.iter().filter(|it| !goes_left(it)).map(|it| it.id).collect();
            let (boxes, s) = sides_from_bins(&bins, k, axis, first_right);
            assert_eq!(s, left.len(), "case {case}");
            let mut dst = items.clone();
            let centroids = partition_into(&items, &mut dst, s, &binning, axis, first_right);
            let ids: Vec<u32> = dst.iter().map(|it| it.id).collect();
            assert_eq!(ids, [left, right].concat(), "case {case}");
            for (side, part) in [&dst[..s], &dst[s..]].into_iter().enumerate() {
                let (b, c) = item_bounds(part);
                assert_eq!(centroids[side], c, "case {case} side {side}");
                assert_eq!(boxes[side], b, "case {case} side {side}");
            }
        }
    }
}
