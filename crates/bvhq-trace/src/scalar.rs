//! The scalar kernel: one ray at a time, in the style of Aila & Laine (HPG 2009) on one lane.
//!
//! Stack-based: at an inner node both child boxes are slab-tested (reciprocal direction
//! precomputed, near plane chosen by the direction's sign, far distance scaled by 1 + 2γ(3) as
//! in Ize 2013 so the test is conservative, the scale folded into the reciprocal), the nearer hit child is entered and the farther
//! one pushed with its entry distance; a popped entry farther than the current hit is skipped.
//! Leaves test their triangles with the watertight test of [`crate::triangle`]. Closest hit
//! breaks exact ties by the smallest triangle id; any-hit stops at the first hit in range.
//! Counting is a `const COUNT: bool` parameter: the uncounted instantiation is the timed one.
//!
//! Speed (results unchanged): on x86-64 both boxes are tested in one 4-wide SSE pass
//! ([`test_node`], the same arithmetic as the reference [`test_children`], with the limit of
//! the far distance folded into its min tree and the children's order in the same mask), the
//! child order is chosen without a load that waits on the box test, both
//! children's data are prefetched while their boxes are tested, and the whole loop is compiled
//! a second time for AVX2 + FMA, chosen at run time. In that compilation the timed (uncounted)
//! kernel tests boxes in the FMA form [`test_node_fma`]: one aligned load and one lane
//! permutation per axis, and `fma(plane, inv, −org·inv)` for the slab distances, one dependent
//! operation instead of two. That form has an absolute error of about ε·|org·inv| (not only a
//! relative one, which the 1 + 2γ(3) scaling covers), so its per-ray offsets are widened by a
//! slack of 4 ε·|org·inv| towards a longer interval; `box_tests_are_conservative` checks both
//! forms against an exact f64 slab test, and fails without the slack. The counted kernel keeps
//! the plain form (the arithmetic of the reference test and of the SIMD kernels), so counters
//! do not depend on the CPU. (docs/performance.md has the measurements behind these choices.)

use crate::counters::RayCounters;
use crate::layout::{ChildRef, TraceLayout, TraceNode};
use crate::rays::{Query, Ray, RaySet};
#[cfg(target_arch = "x86_64")]
use crate::triangle::intersect4;
use crate::triangle::{closer, intersect, RayPre, TraceTri, HIT_SLACK};
use rayon::prelude::*;

/// The result for one ray: `tri == Hit::NONE` for a miss (then `t` is the ray's t_max).
/// For any-hit rays, `tri` is the first occluder found (not unique) and `t` its distance.
#[derive(Clone, Copy, Debug, PartialEq)]
#[repr(C)]
pub struct Hit {
    /// Distance of the hit along the ray (the ray's t_max for a miss).
    pub t: f32,
    /// Scene triangle id of the hit, or [`Hit::NONE`].
    pub tri: u32,
}

impl Hit {
    /// The triangle id of a miss.
    pub const NONE: u32 = u32::MAX;
    /// True unless the ray missed.
    #[inline]
    pub fn is_hit(&self) -> bool {
        self.tri != Hit::NONE
    }
}

/// Hits for every ray, and per-ray counters when they were asked for.
#[derive(Clone, Debug, PartialEq)]
pub struct TraceResult {
    /// One hit per ray, in ray order.
    pub hits: Vec<Hit>,
    /// Per-ray counters, in ray order, when the kernel counted.
    pub counters: Option<Vec<RayCounters>>,
}

/// One stack entry: a child and the distance at which the ray enters its box.
#[derive(Clone, Copy, Debug, Default)]
pub struct StackEntry {
    /// The child's [`ChildRef::index`](crate::layout::ChildRef::index).
    pub index: u32,
    /// The child's [`ChildRef::count`](crate::layout::ChildRef::count).
    pub count: u32,
    /// Entry distance of the ray into the child's box.
    pub t: f32,
}

/// `a > b ? a : b`: one instruction (`maxss` / `maxps` have exactly this rule), identical in the
/// scalar and SIMD kernels. A NaN `a` gives `b`: the box tests pass the slab distance as `a`
/// and the running bound as `b`, so the NaN of a ray lying in a slab plane (0·∞, see
/// [`RayPre::inv`]) is ignored.
#[inline(always)]
pub fn fmax(a: f32, b: f32) -> f32 {
    if a > b {
        a
    } else {
        b
    }
}
/// `a < b ? a : b` (`minss` / `minps`); a NaN `a` gives `b`, as for [`fmax`].
#[inline(always)]
pub fn fmin(a: f32, b: f32) -> f32 {
    if a < b {
        a
    } else {
        b
    }
}

/// Slab test of both children of `node`: entry distances and hit flags. The reference form of
/// the test (plain Rust); the kernels use [`test_node`], which computes the same values.
#[inline(always)]
pub fn test_children(pre: &RayPre, node: &TraceNode, t_best: f32) -> ([f32; 2], [bool; 2]) {
    let mut t_enter = [0.0f32; 2];
    let mut hit = [false; 2];
    for c in 0..2 {
        let mut near = pre.t_min;
        let mut far = f32::INFINITY;
        for a in 0..3 {
            let s = pre.neg[a] & 1;
            let tn = (node.planes[a][s][c] - pre.org[a]) * pre.inv[a];
            let tf = (node.planes[a][s ^ 1][c] - pre.org[a]) * pre.inv_far[a];
            near = fmax(tn, near);
            far = fmin(tf, far);
        }
        // See HIT_SLACK: a box entered within rounding of the best hit is still visited.
        let far = fmin(far, t_best * HIT_SLACK);
        t_enter[c] = near;
        hit[c] = near <= far;
    }
    (t_enter, hit)
}

/// The per-ray constants of the box test in the form [`test_node`] uses.
#[cfg(target_arch = "x86_64")]
#[derive(Clone, Copy)]
pub struct BoxPre {
    org: [std::arch::x86_64::__m128; 3],
    /// Per axis `[inv, inv, inv·FAR_SCALE, inv·FAR_SCALE]`: near lanes, then far lanes.
    inv: [std::arch::x86_64::__m128; 3],
    /// Offsets (in f32s) into the flattened `planes[axis][side][child]` of the near and far
    /// plane pairs of each axis: `4·axis + 2·side`, so always even and at most 10.
    near: [usize; 3],
    far: [usize; 3],
    t_min: std::arch::x86_64::__m128,
    /// Per axis, the FMA form's offsets `−org·inv` of the four lanes, widened by a slack
    /// that covers their rounding: near lanes lowered, far lanes raised (see [`test_node_fma`]).
    offset: [std::arch::x86_64::__m128; 3],
    /// Per axis, the lane permutation that turns the node's `[side₀ c₀, side₀ c₁, side₁ c₀,
    /// side₁ c₁]` into `[near₀, near₁, far₀, far₁]` (`vpermilps`, see [`test_node_fma`]).
    perm: [std::arch::x86_64::__m128i; 3],
}

#[cfg(target_arch = "x86_64")]
impl BoxPre {
    /// The per-ray box-test constants of `pre`.
    #[inline(always)]
    pub fn new(pre: &RayPre) -> BoxPre {
        use std::arch::x86_64::{_mm_set1_ps, _mm_setr_epi32, _mm_setr_ps};
        let side = |a: usize| pre.neg[a] & 1;
        // SAFETY: SSE is part of the x86-64 baseline.
        unsafe {
            BoxPre {
                org: [_mm_set1_ps(pre.org[0]), _mm_set1_ps(pre.org[1]), _mm_set1_ps(pre.org[2])],
                inv: [0, 1, 2].map(|a| {
                    let (n, f) = (pre.inv[a], pre.inv_far[a]);
                    _mm_setr_ps(n, n, f, f)
                }),
                near: [0, 1, 2].map(|a| 4 * a + 2 * side(a)),
                far: [0, 1, 2].map(|a| 4 * a + 2 * (side(a) ^ 1)),
                t_min: _mm_set1_ps(pre.t_min),
                offset: [0, 1, 2].map(|a| {
                    let (n, f) =
                        (fma_offset(pre.org[a], pre.inv[a], -1.0), fma_offset(pre.org[a], pre.inv_far[a], 1.0));
                    _mm_setr_ps(n, n, f, f)
                }),
                perm: [0, 1, 2]
                    .map(|a| if side(a) == 0 { _mm_setr_epi32(0, 1, 2, 3) } else { _mm_setr_epi32(2, 3, 0, 1) }),
            }
        }
    }
}

/// Both children of `node` in one 4-wide SSE pass: per axis, one register holds
/// `[near₀, near₁, far₀, far₁]` (loaded sign-selected, no shuffles), the slab distances are
/// `(plane − org)·inv` as in [`test_children`], and the entry / exit distances are the max /
/// min over the axes. `far_limit` is `t_best · HIT_SLACK`. Returns the hit mask (bit c for
/// child c; bit 2 set when t₁ < t₀) and the entry distances: exactly [`test_children`]'s
/// values.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
pub fn test_node(b: &BoxPre, node: &TraceNode, far_limit: f32) -> (u32, [f32; 2]) {
    use std::arch::x86_64::*;
    // SAFETY: SSE and SSE2 are part of the x86-64 baseline; the loads: see `pair`.
    unsafe {
        let p = node.planes.as_ptr() as *const f32;
        // SAFETY: `near`/`far` are `4·axis + 2·side` ≤ 10 (BoxPre::new), so the two f32s at
        // p + offset lie inside the 12 planes; the address is 8-byte aligned (the node is
        // 64-byte aligned, `planes` is its first field and the offset is even), as the f64 loads
        // require.
        let pair = |n: usize, f: usize| {
            let lo = _mm_load_sd(p.add(n) as *const f64);
            _mm_castpd_ps(_mm_loadh_pd(lo, p.add(f) as *const f64))
        };
        let tx = _mm_mul_ps(_mm_sub_ps(pair(b.near[0], b.far[0]), b.org[0]), b.inv[0]);
        let ty = _mm_mul_ps(_mm_sub_ps(pair(b.near[1], b.far[1]), b.org[1]), b.inv[1]);
        let tz = _mm_mul_ps(_mm_sub_ps(pair(b.near[2], b.far[2]), b.org[2]), b.inv[2]);
        slab_result(b, [tx, ty, tz], far_limit)
    }
}

/// The entry / exit distances, hit mask and order of [`test_node`] from the three axes' slab
/// distances `[near₀, near₁, far₀, far₁]`.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn slab_result(b: &BoxPre, t: [std::arch::x86_64::__m128; 3], far_limit: f32) -> (u32, [f32; 2]) {
    use std::arch::x86_64::*;
    let [tx, ty, tz] = t;
    // SAFETY: SSE is part of the x86-64 baseline.
    unsafe {
        // Lanes 0, 1: entry distances; lanes 2, 3: exit distances (the near lanes of `far` are
        // not used). Each slab distance is the first operand, so its NaN (a ray in a slab
        // plane) loses: the same chain as `test_children`.
        let near = _mm_max_ps(tz, _mm_max_ps(ty, _mm_max_ps(tx, b.t_min)));
        let far = _mm_min_ps(tz, _mm_min_ps(ty, _mm_min_ps(tx, _mm_set1_ps(far_limit))));
        let far = _mm_movehl_ps(far, far);
        // Bits 0, 1: child hit; bit 2: child 1's entry is nearer (from lanes [t1, t0]).
        let hits = _mm_cmple_ps(near, far);
        let order = _mm_cmplt_ps(_mm_shuffle_ps::<0b01>(near, near), near);
        let mask = (_mm_movemask_ps(_mm_movelh_ps(hits, order)) & 7) as u32;
        let t0 = _mm_cvtss_f32(near);
        let t1 = _mm_cvtss_f32(_mm_shuffle_ps::<1>(near, near));
        (mask, [t0, t1])
    }
}

/// `−org·inv` moved by a slack of 4ε times its magnitude towards `side` (−1: down, +1: up),
/// so that `fma(plane, inv, offset)` errs only towards a longer slab interval: the one
/// rounding of `org·inv` (at most ½ ulp) and the rounding of the slack's own addition are
/// both covered, whatever the sign.
#[inline(always)]
fn fma_offset(org: f32, inv: f32, side: f32) -> f32 {
    let c = -(org * inv);
    c + side * (c.abs() * (4.0 * f32::EPSILON))
}

/// [`test_node`] with the slab distances as one fused multiply-add each,
/// `fma(plane, inv, −org·inv ∓ slack)`: one dependent operation instead of a subtraction and a
/// multiplication. The values differ from [`test_children`]'s by rounding only; the slack and
/// the far scale keep the test conservative, so the same boxes are entered that contain the
/// ray's hit (and, rarely, a box within the slack of being missed is entered too).
///
/// # Safety
/// The CPU must have AVX and FMA; call it only from code compiled for them (an inlined
/// caller inside a `#[target_feature(enable = "avx,fma")]` function).
#[cfg(target_arch = "x86_64")]
#[inline(always)]
pub unsafe fn test_node_fma(b: &BoxPre, node: &TraceNode, far_limit: f32) -> (u32, [f32; 2]) {
    use std::arch::x86_64::*;
    // SAFETY: AVX and FMA as the caller guarantees; the loads lie inside the node's 12 planes
    // at 16-byte aligned addresses.
    unsafe {
        // One aligned load per axis (the node is 64-byte aligned; axis a's four planes are
        // the 16 bytes at 16·a) and a lane permutation chosen by the ray's direction.
        let p = node.planes.as_ptr() as *const f32;
        let axis = |a: usize| _mm_permutevar_ps(_mm_load_ps(p.add(4 * a)), b.perm[a]);
        let tx = _mm_fmadd_ps(axis(0), b.inv[0], b.offset[0]);
        let ty = _mm_fmadd_ps(axis(1), b.inv[1], b.offset[1]);
        let tz = _mm_fmadd_ps(axis(2), b.inv[2], b.offset[2]);
        slab_result(b, [tx, ty, tz], far_limit)
    }
}

/// Elsewhere the per-ray constants are the [`RayPre`] itself.
#[cfg(not(target_arch = "x86_64"))]
#[derive(Clone, Copy)]
pub struct BoxPre(RayPre);

#[cfg(not(target_arch = "x86_64"))]
impl BoxPre {
    /// The per-ray box-test constants of `pre`.
    #[inline(always)]
    pub fn new(pre: &RayPre) -> BoxPre {
        BoxPre(*pre)
    }
}

/// The portable form of the two-child test: [`test_children`] with its flags as a mask.
#[cfg(not(target_arch = "x86_64"))]
#[inline(always)]
pub fn test_node(b: &BoxPre, node: &TraceNode, far_limit: f32) -> (u32, [f32; 2]) {
    let pre = &b.0;
    let mut t_enter = [0.0f32; 2];
    let mut mask = 0u32;
    for c in 0..2 {
        let mut near = pre.t_min;
        let mut far = f32::INFINITY;
        for a in 0..3 {
            let s = pre.neg[a] & 1;
            near = fmax((node.planes[a][s][c] - pre.org[a]) * pre.inv[a], near);
            far = fmin((node.planes[a][s ^ 1][c] - pre.org[a]) * pre.inv_far[a], far);
        }
        t_enter[c] = near;
        mask |= ((near <= fmin(far, far_limit)) as u32) << c;
    }
    mask |= ((t_enter[1] < t_enter[0]) as u32) << 2;
    (mask, t_enter)
}

/// Whether the kernel asks for both children's data (node or first triangles) while it
/// tests their boxes, so that the next visit finds them in cache.
const PREFETCH_CHILDREN: bool = true;

/// Leaves with at least this many triangles are tested four at a time ([`intersect4`]).
#[cfg(target_arch = "x86_64")]
const QUAD_LEAF_MIN: usize = 2;

/// A cache hint for the node or the first triangles of `r`; no effect on results.
#[inline(always)]
fn prefetch_child(layout: &TraceLayout, r: ChildRef) {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{_mm_prefetch, _MM_HINT_T0};
        let addr = if r.is_leaf() {
            layout.tris.as_ptr().wrapping_add(r.index as usize) as *const i8
        } else {
            layout.nodes.as_ptr().wrapping_add(r.index as usize) as *const i8
        };
        // SAFETY: a prefetch never faults and reads nothing the program sees.
        unsafe { _mm_prefetch::<_MM_HINT_T0>(addr) };
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (layout, r);
}

/// Traces one ray. `stack` must hold at least `layout.stack_size()` entries.
///
/// At an inner node the nearer hit child is entered (child 0 on a tie) and, when both are hit,
/// the other is pushed; the choice is made with selects rather than a four-way branch, and the
/// push is a store that always happens with the stack pointer advanced only when both are hit
/// (the slot is in range: the stack depth never exceeds the current node's depth).
#[inline(always)]
pub fn trace_ray<const COUNT: bool, const ANY: bool>(
    layout: &TraceLayout,
    ray: &Ray,
    stack: &mut [StackEntry],
    counters: &mut RayCounters,
) -> Hit {
    // SAFETY: without FMA the kernel uses baseline instructions only.
    unsafe { trace_ray_impl::<COUNT, ANY, false>(layout, ray, stack, counters) }
}

/// [`trace_ray`], with the FMA box test in the uncounted instantiation when `FMA`.
///
/// # Safety
/// With `FMA` the CPU must have AVX and FMA (the caller is compiled for them).
#[inline(always)]
unsafe fn trace_ray_impl<const COUNT: bool, const ANY: bool, const FMA: bool>(
    layout: &TraceLayout,
    ray: &Ray,
    stack: &mut [StackEntry],
    counters: &mut RayCounters,
) -> Hit {
    let pre = RayPre::new(ray);
    let boxes = BoxPre::new(&pre);
    let mut best_t = ray.t_max;
    let mut best_id = Hit::NONE;
    // A box is entered when its entry distance is at most this (see HIT_SLACK).
    let mut far_limit = best_t * HIT_SLACK;
    let mut sp = 0usize;
    let mut cur = layout.root;
    let nodes = &layout.nodes[..];
    let tris = &layout.tris[..];
    loop {
        if !cur.is_leaf() {
            let node = &nodes[cur.index as usize];
            if COUNT {
                counters.inner += 1;
            }
            if PREFETCH_CHILDREN {
                prefetch_child(layout, node.child_ref(0));
                prefetch_child(layout, node.child_ref(1));
            }
            // The FMA form in the timed instantiation only: the counted one keeps the
            // arithmetic of the reference test and of the SIMD kernels, so that counters do not
            // depend on the CPU (the two forms enter different boxes only within rounding of a
            // box face: see `box_tests_are_conservative` and the module notes).
            #[cfg(target_arch = "x86_64")]
            let (mask, t) = if FMA && !COUNT {
                // SAFETY: with FMA the caller guarantees AVX and FMA.
                unsafe { test_node_fma(&boxes, node, far_limit) }
            } else {
                test_node(&boxes, node, far_limit)
            };
            #[cfg(not(target_arch = "x86_64"))]
            let (mask, t) = test_node(&boxes, node, far_limit);
            if mask & 3 != 0 {
                let both = mask & 3 == 3;
                // Child 1 first when only it is hit, or both are and it is nearer. Both
                // children are read before the choice, so the choice does not wait for a load;
                // the compiler makes it a branch, whose prediction lets the next node's load
                // start before this box test ends (explicit bit-mask selects measured 6%
                // slower on the bunny's diffuse rays, as did prefetching only the pushed child).
                let swap = (mask & 3 == 2) | (mask == 7);
                let (c0, c1) = (node.child_ref(0), node.child_ref(1));
                let (near, far, t_far) = if swap { (c1, c0, t[0]) } else { (c0, c1, t[1]) };
                stack[sp] = StackEntry { index: far.index, count: far.count, t: t_far };
                sp += both as usize;
                cur = near;
                continue;
            }
        } else {
            if COUNT {
                counters.leaves += 1;
            }
            let first = cur.index as usize;
            let leaf = &tris[first..first + cur.leaf_len() as usize];
            if test_leaf::<COUNT, ANY>(&pre, leaf, &mut best_t, &mut best_id, &mut far_limit, counters) {
                return Hit { t: best_t, tri: best_id };
            }
        }
        // Pop the next entry that is not farther than the current hit.
        loop {
            if sp == 0 {
                return Hit { t: best_t, tri: best_id };
            }
            sp -= 1;
            let e = stack[sp];
            if e.t <= far_limit {
                cur = ChildRef { index: e.index, count: e.count };
                break;
            }
        }
    }
}

/// Tests a leaf's triangles, keeping the closest hit (`best_t`, `best_id`, and the box limit
/// `far_limit` that follows it); true when an any-hit query found its occluder. Shared by the
/// scalar loop and [`RayState::step`].
#[inline(always)]
fn test_leaf<const COUNT: bool, const ANY: bool>(
    pre: &RayPre,
    leaf: &[TraceTri],
    best_t: &mut f32,
    best_id: &mut u32,
    far_limit: &mut f32,
    counters: &mut RayCounters,
) -> bool {
    // The triangles left to test one at a time.
    #[allow(unused_mut)]
    let mut singles = leaf;
    #[cfg(target_arch = "x86_64")]
    if leaf.len() >= QUAD_LEAF_MIN {
        // Four triangles per test, lanes taken in leaf order: the same hits, the same
        // first occluder and the same counts as one at a time.
        for quad in leaf.chunks(4) {
            let n = quad.len();
            let quad = [0, 1, 2, 3].map(|l| &quad[l.min(n - 1)]);
            let (mut mask, t) = intersect4(pre, quad, n);
            while mask != 0 {
                let l = mask.trailing_zeros() as usize;
                mask &= mask - 1;
                if closer(t[l], quad[l].id, pre.t_min, *best_t, *best_id) {
                    *best_t = t[l];
                    *best_id = quad[l].id;
                    *far_limit = *best_t * HIT_SLACK;
                    if ANY {
                        if COUNT {
                            counters.tris += l as u32 + 1;
                        }
                        return true;
                    }
                }
            }
            if COUNT {
                counters.tris += n as u32;
            }
        }
        singles = &[];
    }
    for tri in singles {
        if COUNT {
            counters.tris += 1;
        }
        if let Some(h) = intersect(pre, tri) {
            if closer(h.t, tri.id, pre.t_min, *best_t, *best_id) {
                *best_t = h.t;
                *best_id = tri.id;
                *far_limit = *best_t * HIT_SLACK;
                if ANY {
                    return true;
                }
            }
        }
    }
    false
}

/// One ray's traversal, advanced one node visit (or one leaf) at a time by [`RayState::step`],
/// for the throughput kernel ([`crate::throughput`]), which interleaves the steps of several
/// rays. The steps are exactly those of [`trace_ray`] (tested ray by ray, counters included),
/// and both test leaves with [`test_leaf`]; `trace_ray` keeps its own loop because its state
/// then stays in registers (through a `RayState` the scalar kernel ran about 30% slower on the
/// bunny's diffuse rays). The stack lives outside, so that a kernel can give each ray in
/// flight its own.
#[derive(Clone, Copy)]
pub(crate) struct RayState {
    pre: RayPre,
    boxes: BoxPre,
    best_t: f32,
    best_id: u32,
    /// A box is entered when its entry distance is at most this (see HIT_SLACK).
    far_limit: f32,
    sp: usize,
    cur: ChildRef,
}

impl RayState {
    #[inline(always)]
    pub(crate) fn new(layout: &TraceLayout, ray: &Ray) -> RayState {
        let pre = RayPre::new(ray);
        RayState {
            boxes: BoxPre::new(&pre),
            pre,
            best_t: ray.t_max,
            best_id: Hit::NONE,
            far_limit: ray.t_max * HIT_SLACK,
            sp: 0,
            cur: layout.root,
        }
    }

    /// One step: an inner node's two box tests (entering the nearer hit child and pushing the
    /// other), or one leaf's triangles followed by the pop of the next entry that is not
    /// farther than the current hit. Returns the hit when the ray is done.
    ///
    /// At an inner node the nearer hit child is entered (child 0 on a tie) and, when both are
    /// hit, the other is pushed; the choice is made with selects rather than a four-way
    /// branch, and the push is a store that always happens with the stack pointer advanced
    /// only when both are hit (the slot is in range: the stack depth never exceeds the current
    /// node's depth).
    ///
    /// # Safety
    /// With `FMA` the CPU must have AVX and FMA (the caller is compiled for them).
    #[inline(always)]
    pub(crate) unsafe fn step<const COUNT: bool, const ANY: bool, const FMA: bool>(
        &mut self,
        layout: &TraceLayout,
        stack: &mut [StackEntry],
        counters: &mut RayCounters,
    ) -> Option<Hit> {
        let cur = self.cur;
        if !cur.is_leaf() {
            let node = &layout.nodes[cur.index as usize];
            if COUNT {
                counters.inner += 1;
            }
            if PREFETCH_CHILDREN {
                prefetch_child(layout, node.child_ref(0));
                prefetch_child(layout, node.child_ref(1));
            }
            // The FMA form in the timed instantiation only: the counted one keeps the
            // arithmetic of the reference test and of the SIMD kernels, so that counters do not
            // depend on the CPU (the two forms enter different boxes only within rounding of a
            // box face: see `box_tests_are_conservative` and the module notes).
            #[cfg(target_arch = "x86_64")]
            let (mask, t) = if FMA && !COUNT {
                // SAFETY: with FMA the caller guarantees AVX and FMA.
                unsafe { test_node_fma(&self.boxes, node, self.far_limit) }
            } else {
                test_node(&self.boxes, node, self.far_limit)
            };
            #[cfg(not(target_arch = "x86_64"))]
            let (mask, t) = test_node(&self.boxes, node, self.far_limit);
            if mask & 3 != 0 {
                let both = mask & 3 == 3;
                // Child 1 first when only it is hit, or both are and it is nearer. Both
                // children are read before the choice, so the choice does not wait for a load;
                // the compiler makes it a branch, whose prediction lets the next node's load
                // start before this box test ends.
                let swap = (mask & 3 == 2) | (mask == 7);
                let (c0, c1) = (node.child_ref(0), node.child_ref(1));
                let (near, far, t_far) = if swap { (c1, c0, t[0]) } else { (c0, c1, t[1]) };
                stack[self.sp] = StackEntry { index: far.index, count: far.count, t: t_far };
                self.sp += both as usize;
                self.cur = near;
                return None;
            }
        } else {
            if COUNT {
                counters.leaves += 1;
            }
            let first = cur.index as usize;
            let leaf = &layout.tris[first..first + cur.leaf_len() as usize];
            if test_leaf::<COUNT, ANY>(
                &self.pre,
                leaf,
                &mut self.best_t,
                &mut self.best_id,
                &mut self.far_limit,
                counters,
            ) {
                return Some(Hit { t: self.best_t, tri: self.best_id });
            }
        }
        // Pop the next entry that is not farther than the current hit.
        loop {
            if self.sp == 0 {
                return Some(Hit { t: self.best_t, tri: self.best_id });
            }
            self.sp -= 1;
            let e = stack[self.sp];
            if e.t <= self.far_limit {
                self.cur = ChildRef { index: e.index, count: e.count };
                return None;
            }
        }
    }
}

/// Traces one ray of the given query, with counters.
pub fn trace_one(layout: &TraceLayout, ray: &Ray, query: Query) -> (Hit, RayCounters) {
    let mut stack = vec![StackEntry::default(); layout.stack_size()];
    let mut c = RayCounters::default();
    let h = match query {
        Query::Closest => trace_ray::<true, false>(layout, ray, &mut stack, &mut c),
        Query::Any => trace_ray::<true, true>(layout, ray, &mut stack, &mut c),
    };
    (h, c)
}

/// Calls the first (unsafe) function, compiled for AVX2 + FMA, when the CPU has every feature
/// of [`crate::simd::AVX2_FEATURES`], and the second (unsafe only for its `FMA` parameter,
/// which is false there) otherwise.
macro_rules! fma_or_plain {
    ($fma:expr, $plain:expr) => {{
        #[cfg(target_arch = "x86_64")]
        {
            if crate::simd::Isa::Avx2.supported() {
                // SAFETY: the CPU has every feature the AVX2 + FMA compilation enables.
                return unsafe { $fma };
            }
        }
        // SAFETY: without FMA the kernel uses baseline instructions only.
        unsafe { $plain }
    }};
}
pub(crate) use fma_or_plain;

/// Traces a slice of rays into `hits` (and `counters` when `COUNT`). On x86-64 CPUs with
/// AVX2 and FMA the same code runs compiled for them (chosen once per call), the uncounted
/// kernel with the FMA box test (the same hits; see the module notes).
pub fn trace_slice<const COUNT: bool, const ANY: bool>(
    layout: &TraceLayout,
    rays: &[Ray],
    hits: &mut [Hit],
    counters: &mut [RayCounters],
) {
    fma_or_plain!(
        trace_slice_avx2::<COUNT, ANY>(layout, rays, hits, counters),
        trace_slice_any_cpu::<COUNT, ANY, false>(layout, rays, hits, counters)
    )
}

/// [`trace_slice_any_cpu`] compiled for AVX2 + FMA, with the FMA box test.
///
/// # Safety
/// The CPU must have every feature of [`crate::simd::AVX2_FEATURES`] (the list below).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx,avx2,fma,bmi1,bmi2,popcnt")]
unsafe fn trace_slice_avx2<const COUNT: bool, const ANY: bool>(
    layout: &TraceLayout,
    rays: &[Ray],
    hits: &mut [Hit],
    counters: &mut [RayCounters],
) {
    // SAFETY: the caller guarantees the FMA features.
    unsafe { trace_slice_any_cpu::<COUNT, ANY, true>(layout, rays, hits, counters) }
}

/// # Safety
/// With `FMA` the CPU must have AVX and FMA (see [`trace_ray_impl`]).
#[inline(always)]
unsafe fn trace_slice_any_cpu<const COUNT: bool, const ANY: bool, const FMA: bool>(
    layout: &TraceLayout,
    rays: &[Ray],
    hits: &mut [Hit],
    counters: &mut [RayCounters],
) {
    let mut stack = vec![StackEntry::default(); layout.stack_size()];
    let mut dummy = RayCounters::default();
    for (i, ray) in rays.iter().enumerate() {
        let c = if COUNT { &mut counters[i] } else { &mut dummy };
        // SAFETY: as this function's.
        hits[i] = unsafe { trace_ray_impl::<COUNT, ANY, FMA>(layout, ray, &mut stack, c) };
    }
}

/// Traces rays of one query kind on the calling thread.
pub fn trace_rays(layout: &TraceLayout, rays: &[Ray], query: Query, counters: bool) -> TraceResult {
    let mut hits = vec![Hit { t: 0.0, tri: Hit::NONE }; rays.len()];
    let mut c = if counters { vec![RayCounters::default(); rays.len()] } else { Vec::new() };
    match (counters, query) {
        (false, Query::Closest) => trace_slice::<false, false>(layout, rays, &mut hits, &mut c),
        (false, Query::Any) => trace_slice::<false, true>(layout, rays, &mut hits, &mut c),
        (true, Query::Closest) => trace_slice::<true, false>(layout, rays, &mut hits, &mut c),
        (true, Query::Any) => trace_slice::<true, true>(layout, rays, &mut hits, &mut c),
    }
    TraceResult { hits, counters: counters.then_some(c) }
}

/// Traces a ray set single-threaded (closest or any hit, as the set says).
pub fn trace_scalar(layout: &TraceLayout, rays: &RaySet, counters: bool) -> TraceResult {
    trace_rays(layout, &rays.rays, rays.query(), counters)
}

/// Rays per block in the multi-threaded mode.
pub const PARALLEL_BLOCK: usize = 4096;

/// Traces a ray set with rayon over blocks of [`PARALLEL_BLOCK`] rays (throughput mode);
/// the results are identical to [`trace_scalar`].
pub fn trace_scalar_parallel(layout: &TraceLayout, rays: &RaySet, counters: bool) -> TraceResult {
    let query = rays.query();
    let parts: Vec<TraceResult> =
        rays.rays.par_chunks(PARALLEL_BLOCK).map(|chunk| trace_rays(layout, chunk, query, counters)).collect();
    let mut hits = Vec::with_capacity(rays.len());
    let mut c = Vec::new();
    for p in parts {
        hits.extend(p.hits);
        if let Some(pc) = p.counters {
            c.extend(pc);
        }
    }
    TraceResult { hits, counters: counters.then_some(c) }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bvhq_core::rng::Rng;

    /// Two random child boxes in [−2, 2]³·scale, child boxes flat on axis i mod 5 (when < 3).
    #[allow(clippy::needless_range_loop)] // axis and child index the planes
    fn random_planes(rng: &mut Rng, i: usize, scale: f32) -> [[[f32; 2]; 2]; 3] {
        let mut planes = [[[0.0f32; 2]; 2]; 3];
        for a in 0..3 {
            for c in 0..2 {
                let (x, y) = ((rng.f32() - 0.5) * 4.0 * scale, (rng.f32() - 0.5) * 4.0 * scale);
                let (lo, hi) = if i % 5 == a { (x, x) } else { (x.min(y), x.max(y)) };
                planes[a][0][c] = lo;
                planes[a][1][c] = hi;
            }
        }
        planes
    }

    /// The kernels' box test against the reference form, on random boxes (some flat, some
    /// shared faces) and random rays (some with zero direction components).
    #[test]
    #[allow(clippy::needless_range_loop)] // axis and child index several arrays
    fn test_node_equals_the_reference_slab_test() {
        let mut rng = Rng::new(3);
        let coord = |rng: &mut Rng| (rng.f32() - 0.5) * 4.0;
        let mut hits = 0;
        for i in 0..20_000 {
            let mut planes = random_planes(&mut rng, i, 1.0);
            if i % 3 == 0 {
                planes[0][0][1] = planes[0][1][0]; // the children touch
            }
            let node = TraceNode { planes, child: [0, 0], count: [0, 0] };
            let mut dir = [rng.f32() - 0.5, rng.f32() - 0.5, rng.f32() - 0.5];
            let org = [coord(&mut rng), coord(&mut rng), coord(&mut rng)];
            if i % 3 != 2 {
                // Aim at a point near one child's box so that about half the tests hit.
                let c = i % 2;
                for a in 0..3 {
                    let mid = 0.5 * (planes[a][0][c] + planes[a][1][c]) + (rng.f32() - 0.5) * 0.5;
                    dir[a] = mid - org[a];
                }
            }
            if i % 7 == 0 {
                dir[i % 3] = 0.0;
            }
            let t_max = if i % 2 == 0 { f32::INFINITY } else { rng.f32() * 3.0 };
            let pre = RayPre::new(&Ray { org, dir, t_min: if i % 11 == 0 { 0.5 } else { 0.0 }, t_max });
            let (t, hit) = test_children(&pre, &node, t_max);
            let (mask, t2) = test_node(&BoxPre::new(&pre), &node, t_max * HIT_SLACK);
            assert_eq!(mask & 3, hit[0] as u32 | (hit[1] as u32) << 1, "case {i}");
            assert_eq!(mask >> 2, (t[1] < t[0]) as u32, "case {i}");
            assert_eq!(t, t2, "case {i}");
            hits += mask.count_ones();
        }
        assert!(hits > 5_000, "too few box hits to test: {hits}");
    }

    /// The exact slab test in f64, written without the kernels' reciprocals: per axis, a zero
    /// direction component keeps the ray in the closed slab when the origin lies in it (faces
    /// included) and misses otherwise; other components give the two plane distances exactly
    /// (up to one f64 rounding). Returns per child whether [t_min, t_max] meets the box, and
    /// the entry distance.
    #[allow(clippy::needless_range_loop)] // axis and child index several arrays
    fn exact_slab_test(ray: &Ray, planes: &[[[f32; 2]; 2]; 3]) -> ([bool; 2], [f64; 2]) {
        let mut exact = [false; 2];
        let mut entry = [0.0f64; 2];
        for ch in 0..2 {
            let (mut near, mut far) = (ray.t_min as f64, ray.t_max as f64);
            for a in 0..3 {
                let (lo, hi, o) = (planes[a][0][ch] as f64, planes[a][1][ch] as f64, ray.org[a] as f64);
                let d = ray.dir[a] as f64;
                if d == 0.0 {
                    if o < lo || o > hi {
                        near = f64::INFINITY;
                    }
                    continue;
                }
                let (t0, t1) = ((lo - o) / d, (hi - o) / d);
                near = near.max(t0.min(t1));
                far = far.min(t0.max(t1));
            }
            exact[ch] = near <= far;
            entry[ch] = near;
        }
        (exact, entry)
    }

    /// A ray with a zero direction component whose origin lies exactly in a face plane of a
    /// box (the closed slab's boundary) touches the box: every form of the box test reports
    /// the hit, on the min face and the max face, for +0 and −0, as the exact test does; an
    /// origin one ulp outside the slab misses.
    #[test]
    fn rays_in_a_face_plane_touch_the_box() {
        /// # Safety
        /// The CPU must have AVX and FMA.
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx,fma")]
        unsafe fn fma_test(b: &BoxPre, node: &TraceNode, far_limit: f32) -> (u32, [f32; 2]) {
            // SAFETY: as this function's.
            unsafe { test_node_fma(b, node, far_limit) }
        }
        #[cfg(target_arch = "x86_64")]
        let fma = crate::simd::cpu_has_all(&["avx", "fma"]);
        // Child 0: [1, 2] × [−1, 1] × [3, 4]; child 1 far away.
        let planes = [[[1.0, 10.0], [2.0, 11.0]], [[-1.0, 10.0], [1.0, 11.0]], [[3.0, 10.0], [4.0, 11.0]]];
        let node = TraceNode { planes, child: [0, 0], count: [0, 0] };
        let mut checked = 0;
        for face_x in [1.0f32, 2.0, 1.0 - 1e-7, 2.0 + 2.4e-7, 1.5] {
            for zero in [0.0f32, -0.0] {
                // x on a face (or just outside / inside) of [1, 2]; y likewise on [−1, 1].
                let face_y = 2.0 * face_x - 3.0;
                for (org, dir) in [
                    ([face_x, 0.0, 0.0], [zero, 0.0, 1.0]),
                    ([face_x, 0.5, 0.0], [zero, 0.1, 1.0]),
                    ([1.5, face_y, 0.0], [0.1, zero, 1.0]),
                ] {
                    let ray = Ray { org, dir, t_min: 0.0, t_max: f32::INFINITY };
                    let (exact, _) = exact_slab_test(&ray, &planes);
                    let pre = RayPre::new(&ray);
                    let (_, hit) = test_children(&pre, &node, f32::INFINITY);
                    assert_eq!(hit[0], exact[0], "reference test, org {org:?} dir {dir:?}");
                    let (mask, _) = test_node(&BoxPre::new(&pre), &node, f32::INFINITY);
                    assert_eq!(mask & 1 == 1, exact[0], "test_node, org {org:?} dir {dir:?}");
                    #[cfg(target_arch = "x86_64")]
                    if fma {
                        // SAFETY: the CPU has AVX and FMA (checked above).
                        let (mask, _) = unsafe { fma_test(&BoxPre::new(&pre), &node, f32::INFINITY) };
                        // The FMA form is conservative for zero components (it may enter more).
                        assert!(mask & 1 == 1 || !exact[0], "FMA test misses, org {org:?} dir {dir:?}");
                    }
                    checked += exact[0] as u32;
                }
            }
        }
        assert!(checked >= 12, "too few touching cases: {checked}");
    }

    /// Both box tests are conservative: whenever the exact slab test ([`exact_slab_test`])
    /// finds the ray's interval [t_min, t_max] meeting a child's
    /// box, the kernels report a hit, and their entry distances stay within a few ulps of the
    /// exact ones. Rays start on, near and far from the boxes; some boxes are flat, some rays
    /// graze faces. The FMA form runs where the CPU has AVX and FMA (else it is skipped
    /// with a message).
    #[test]
    #[allow(clippy::needless_range_loop)] // axis and child index several arrays
    fn box_tests_are_conservative() {
        #[cfg(target_arch = "x86_64")]
        let fma = is_x86_feature_detected!("avx") && is_x86_feature_detected!("fma");
        #[cfg(not(target_arch = "x86_64"))]
        let fma = false;
        if !fma {
            println!("no AVX + FMA on this CPU: only the SSE / portable box test is checked");
        }
        /// # Safety
        /// The CPU must have AVX and FMA.
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx,fma")]
        unsafe fn fma_test(b: &BoxPre, node: &TraceNode, far_limit: f32) -> (u32, [f32; 2]) {
            // SAFETY: as this function's.
            unsafe { test_node_fma(b, node, far_limit) }
        }
        let mut rng = Rng::new(17);
        let (mut exact_hits, mut grazing) = (0, 0);
        for i in 0..50_000 {
            let scale = [1.0f32, 1e-3, 1e3, 40.0][i % 4];
            let coord = |rng: &mut Rng| (rng.f32() - 0.5) * 4.0 * scale;
            let planes = random_planes(&mut rng, i, scale);
            let node = TraceNode { planes, child: [0, 0], count: [0, 0] };
            let c = i % 2;
            // Origins: anywhere, or on a face of child c (as diffuse rays start on surfaces).
            let mut org = [coord(&mut rng), coord(&mut rng), coord(&mut rng)];
            if i % 3 == 0 {
                for a in 0..3 {
                    let (lo, hi) = (planes[a][0][c], planes[a][1][c]);
                    org[a] = lo + (hi - lo) * rng.f32();
                }
                let a = i % 3;
                org[a] = planes[a][(i / 3) % 2][c];
            }
            // Directions: random, or at a corner or face point of child c (grazing).
            let mut dir = [rng.f32() - 0.5, rng.f32() - 0.5, rng.f32() - 0.5];
            if i % 3 == 1 {
                for a in 0..3 {
                    let target = if rng.f32() < 0.5 { planes[a][(i / 7) % 2][c] } else { planes[a][0][c] };
                    dir[a] = target - org[a];
                }
            }
            if i % 13 == 0 {
                dir[i % 3] = 0.0;
            }
            if dir.iter().all(|&d| d == 0.0) {
                continue;
            }
            let t_max = if i % 2 == 0 { f32::INFINITY } else { rng.f32() * 3.0 };
            let t_min = if i % 11 == 0 { 0.25 } else { 0.0 };
            let ray = Ray { org, dir, t_min, t_max };
            let pre = RayPre::new(&ray);
            let (exact, entry) = exact_slab_test(&ray, &planes);
            let boxes = BoxPre::new(&pre);
            let far_limit = t_max * HIT_SLACK;
            let mut results = vec![("sse", test_node(&boxes, &node, far_limit))];
            #[cfg(target_arch = "x86_64")]
            if fma {
                // SAFETY: the CPU has AVX and FMA (checked above).
                results.push(("fma", unsafe { fma_test(&boxes, &node, far_limit) }));
            }
            for ch in 0..2 {
                if !exact[ch] {
                    continue;
                }
                exact_hits += 1;
                let slab_scale: f64 = (0..3)
                    .filter(|&a| pre.inv[a].is_finite())
                    .map(|a| (org[a] as f64 * pre.inv[a] as f64).abs())
                    .fold(entry[ch].abs(), f64::max);
                grazing += (slab_scale > 0.0 && entry[ch].abs() < 1e-3 * slab_scale) as u32;
                for (name, (mask, t)) in &results {
                    assert!(mask >> ch & 1 == 1, "case {i} child {ch}: {name} test misses a box the ray meets");
                    let err = (t[ch] as f64 - entry[ch]).abs();
                    assert!(
                        err <= 16.0 * f32::EPSILON as f64 * slab_scale.max(f32::MIN_POSITIVE as f64),
                        "case {i} child {ch}: {name} entry {} vs exact {}",
                        t[ch],
                        entry[ch]
                    );
                }
            }
        }
        assert!(exact_hits > 10_000 && grazing > 100, "too few hits to test: {exact_hits} ({grazing} near the origin)");
    }
}
