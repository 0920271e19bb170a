//! The wide kernels: one ray at a time through a [`WideLayout`] (4 or 8 children per node, as
//! Embree's BVH4/BVH8 kernels), closest hit ([`trace_wide`]) and any hit (occlusion, for
//! shadow and AO rays), every child box of a node tested at once.
//!
//! Per ray, the box test's constants (reciprocal direction) are computed at the start and the
//! triangle test's ([`RayPre`]: Woop's shear) once the root's children are tested, so that a
//! ray that misses them all (outside the scene, or culled) pays only for the former. At an
//! inner node the `W` slab tests run in SIMD lanes: per axis, one load of the near plane row
//! and one of the far plane row (chosen by the direction's sign), `(plane − org)·inv` as in
//! the binary kernels' reference test [`crate::scalar::test_children`] (the same operations
//! in the same order, the far distances with the conservative reciprocal `inv_far`, a NaN
//! slab distance losing every max / min), and the hit lanes as a bit mask. The hit children
//! are then visited nearest first: one hit child is entered directly; of two, the nearer is
//! entered and the other pushed; three or more are pushed and sorted by entry distance
//! (insertion sort on the stack, as Embree's BVH8 kernels sort at run time), and the nearest
//! is popped. Order: entry distance, then child slot. A stack entry is a child and its entry
//! distance; a popped entry farther than the current hit (times [`HIT_SLACK`]) is skipped,
//! and box tests cull against the same limit.
//!
//! Any-hit queries (shadow and AO rays) enter the farthest hit child (the lowest slot among
//! equals) and push the others unsorted, the lowest slot on top. Such a ray starts on a
//! surface, so its nearest child is the box around its origin, full of small triangles the ray
//! leaves without touching, while an occluder is anywhere along the segment: near-first order
//! descends that box to the bottom first. Farthest first took the kitchens' shadow rays from 6
//! wide-node visits to 1; sorting the others as well bought nothing (docs/performance.md has
//! the measurements). Every entry is popped unculled: the limit changes only when the query
//! ends, and the box tests already applied it.
//!
//! Leaves test their triangles four at a time from the layout's pre-gathered blocks with the
//! watertight test of Woop, Benthin & Wald: lane `l` performs exactly the operations of
//! [`intersect`] (an exact-zero edge function is redone by [`intersect`] itself) and every
//! line hit takes its distance from [`plane_distance`] (in the AVX paths for the block's four
//! lanes at once, in 4 × f64 with the same operations), so hit distances are bit-identical to
//! the binary kernels' and the closest hit (smallest distance, ties to the smallest triangle
//! id) equals theirs and the brute-force reference's, whatever the tree.
//!
//! Instruction sets: the box test is compiled for AVX2 (W = 8: one 256-bit register per
//! plane row; W = 4: 128-bit), for AVX-512 (the same code compiled with AVX-512F/BW/VL
//! enabled, so the compiler may use the wider register file and mask registers; it is chosen
//! only when the CPU reports those features and is **untested on the development machine**,
//! an AMD EPYC without AVX-512), and portably (plain lane loops). The ISA is detected once
//! per call ([`Isa::best`]); the paths compute the same values, so hits and counters agree
//! (tested). The triangle test uses SSE on x86-64 (baseline) and [`intersect`] elsewhere.
//!
//! Bounds checks: nodes and blocks are read without them. Invariants (made by
//! [`WideLayout::from_wide`], whose arrays are private): every inner child index is below
//! the node count, and every leaf's blocks `index .. index + ⌈count / 4⌉` lie inside the
//! block array; unused lanes have the empty box, which no ray enters, so their (unused)
//! child is never followed. The stack has [`WideLayout::stack_size`] entries, which bounds
//! the pending siblings: at most `W − 1` per level of the current path plus the `W` pushed at
//! the deepest node before one is popped.

use crate::counters::RayCounters;
use crate::layout::ChildRef;
use crate::rays::{Query, Ray, RaySet};
use crate::scalar::{fmax, fmin, Hit, StackEntry, TraceResult};
use crate::simd::Isa;
use crate::triangle::{closer, intersect, plane_distance, RayPre, HIT_SLACK};
use crate::wide_layout::{TriBlock, WideLayout, WideNodes, WideTraceNode, TRI_BLOCK};

/// Per-ray counters of a wide traversal.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct WideCounters {
    /// Wide inner nodes visited (their child boxes tested).
    pub nodes: u32,
    /// Child boxes tested: the children of the visited nodes (unused lanes not counted).
    pub boxes: u32,
    /// Leaves visited (their triangles tested).
    pub leaves: u32,
    /// Triangle tests.
    pub tris: u32,
}

impl WideCounters {
    /// As the binary kernels' counters: `inner` counts wide nodes visited.
    pub fn ray_counters(&self) -> RayCounters {
        RayCounters { inner: self.nodes, leaves: self.leaves, tris: self.tris }
    }
}

/// Hits for every ray and, when asked for, the wide counters.
#[derive(Clone, Debug, PartialEq)]
pub struct WideResult {
    /// One hit per ray, as [`crate::scalar::trace_scalar`] reports them.
    pub hits: Vec<Hit>,
    /// Per-ray counters, when counting.
    pub counters: Option<Vec<WideCounters>>,
}

const PORTABLE: u8 = 0;
const AVX2: u8 = 1;
const AVX512: u8 = 2;

/// The per-ray constants of the box test.
#[derive(Clone, Copy)]
struct BoxConsts {
    org: [f32; 3],
    inv: [f32; 3],
    inv_far: [f32; 3],
    /// The plane rows of the near and far slab planes per axis: `axis + 3·side`, below 6.
    near_row: [usize; 3],
    far_row: [usize; 3],
    t_min: f32,
}

impl BoxConsts {
    /// [`RayPre::new`]'s values of the box test, computed alone.
    #[inline(always)]
    fn new(ray: &Ray) -> BoxConsts {
        let (inv, inv_far, neg) = RayPre::reciprocal(ray);
        BoxConsts {
            org: ray.org,
            inv,
            inv_far,
            near_row: [0, 1, 2].map(|a| a + 3 * (neg[a] & 1)),
            far_row: [0, 1, 2].map(|a| a + 3 * ((neg[a] & 1) ^ 1)),
            t_min: ray.t_min,
        }
    }
}

/// Entry distances of a node's lanes, aligned for one vector store.
#[derive(Clone, Copy)]
#[repr(C, align(32))]
struct Lanes<const W: usize>([f32; W]);

/// Slab tests of all `W` children of `node`: the hit mask (bit c for child c) and each lane's
/// entry distance in `dist`; per lane exactly [`crate::scalar::test_children`]'s values.
///
/// # Safety
/// With `ISA` = AVX2 or AVX-512 the CPU must have the features that path is compiled with
/// (the caller is compiled for them), and `W` must be 4 or 8.
#[inline(always)]
unsafe fn test_node<const W: usize, const ISA: u8>(
    b: &BoxConsts,
    node: &WideTraceNode<W>,
    far_limit: f32,
    dist: &mut Lanes<W>,
) -> u32 {
    #[cfg(target_arch = "x86_64")]
    if ISA != PORTABLE {
        use std::arch::x86_64::*;
        // SAFETY: the caller guarantees AVX2 (or AVX-512); the loads read plane row r < 6
        // (BoxConsts::new) of the node, W floats at byte offset 4·W·r from the 64-byte
        // aligned node start: 16-byte (W = 4) or 32-byte (W = 8) aligned, inside the node;
        // the store writes W floats into the 32-byte aligned `dist`.
        unsafe {
            let p = node.planes.as_ptr() as *const f32;
            if W == 8 {
                let mut near = _mm256_set1_ps(b.t_min);
                let mut far = _mm256_set1_ps(far_limit);
                for a in 0..3 {
                    let o = _mm256_set1_ps(b.org[a]);
                    let tn = _mm256_mul_ps(
                        _mm256_sub_ps(_mm256_load_ps(p.add(8 * b.near_row[a])), o),
                        _mm256_set1_ps(b.inv[a]),
                    );
                    let tf = _mm256_mul_ps(
                        _mm256_sub_ps(_mm256_load_ps(p.add(8 * b.far_row[a])), o),
                        _mm256_set1_ps(b.inv_far[a]),
                    );
                    // The slab distance is the first operand: its NaN loses (as fmax / fmin).
                    near = _mm256_max_ps(tn, near);
                    far = _mm256_min_ps(tf, far);
                }
                _mm256_store_ps(dist.0.as_mut_ptr(), near);
                return _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_LE_OQ>(near, far)) as u32;
            } else {
                let mut near = _mm_set1_ps(b.t_min);
                let mut far = _mm_set1_ps(far_limit);
                for a in 0..3 {
                    let o = _mm_set1_ps(b.org[a]);
                    let tn = _mm_mul_ps(_mm_sub_ps(_mm_load_ps(p.add(4 * b.near_row[a])), o), _mm_set1_ps(b.inv[a]));
                    let tf = _mm_mul_ps(_mm_sub_ps(_mm_load_ps(p.add(4 * b.far_row[a])), o), _mm_set1_ps(b.inv_far[a]));
                    near = _mm_max_ps(tn, near);
                    far = _mm_min_ps(tf, far);
                }
                _mm_store_ps(dist.0.as_mut_ptr(), near);
                return _mm_movemask_ps(_mm_cmple_ps(near, far)) as u32;
            }
        }
    }
    let _ = ISA;
    let mut mask = 0u32;
    for c in 0..W {
        let mut near = b.t_min;
        let mut far = far_limit;
        for a in 0..3 {
            near = fmax((node.planes[b.near_row[a]][c] - b.org[a]) * b.inv[a], near);
            far = fmin((node.planes[b.far_row[a]][c] - b.org[a]) * b.inv_far[a], far);
        }
        dist.0[c] = near;
        mask |= ((near <= far) as u32) << c;
    }
    mask
}

/// The four triangles of a block: the mask of lanes (below `valid`) whose line hits their
/// triangle, and each hit lane's [`plane_distance`]. Lane `l` computes what [`intersect`]
/// computes for `blk.tri(l)`, in the same order (the operations of
/// [`crate::triangle::intersect4`], with the corners loaded as rows instead of transposed);
/// the AVX2 / AVX-512 paths take the hit lanes' plane distances from one 4 × f64 pass
/// ([`plane_distance_block`]), the portable one lane by lane.
///
/// # Safety
/// With `ISA` = AVX2 or AVX-512 the CPU has AVX (the caller is compiled for it).
#[inline(always)]
unsafe fn intersect_block<const ISA: u8>(pre: &RayPre, blk: &TriBlock, valid: usize) -> (u32, [f32; TRI_BLOCK]) {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::*;
        // SAFETY: SSE is part of the x86-64 baseline, AVX is there for ISA ≠ PORTABLE (the
        // caller's guarantee); every load reads one 16-byte aligned row `blk.v[corner][axis]`
        // (the block is 16-byte aligned, rows are 16 bytes), the stores write 4 floats into
        // `t`.
        unsafe {
            let valid_mask = (1u32 << valid.min(4)) - 1;
            let kx = pre.k[0].min(2);
            let ky = pre.k[1].min(2);
            let kz = pre.k[2].min(2);
            let (okx, oky, okz) = (_mm_set1_ps(pre.org_k[0]), _mm_set1_ps(pre.org_k[1]), _mm_set1_ps(pre.org_k[2]));
            let (sx, sy, sz) = (_mm_set1_ps(pre.shear[0]), _mm_set1_ps(pre.shear[1]), _mm_set1_ps(pre.shear[2]));
            let v = &blk.v;
            let ld = |c: usize, a: usize| _mm_load_ps(v[c][a].as_ptr());
            let (akx, aky, akz) = (_mm_sub_ps(ld(0, kx), okx), _mm_sub_ps(ld(0, ky), oky), _mm_sub_ps(ld(0, kz), okz));
            let (bkx, bky, bkz) = (_mm_sub_ps(ld(1, kx), okx), _mm_sub_ps(ld(1, ky), oky), _mm_sub_ps(ld(1, kz), okz));
            let (ckx, cky, ckz) = (_mm_sub_ps(ld(2, kx), okx), _mm_sub_ps(ld(2, ky), oky), _mm_sub_ps(ld(2, kz), okz));
            let ax = _mm_sub_ps(akx, _mm_mul_ps(sx, akz));
            let ay = _mm_sub_ps(aky, _mm_mul_ps(sy, akz));
            let bx = _mm_sub_ps(bkx, _mm_mul_ps(sx, bkz));
            let by = _mm_sub_ps(bky, _mm_mul_ps(sy, bkz));
            let cx = _mm_sub_ps(ckx, _mm_mul_ps(sx, ckz));
            let cy = _mm_sub_ps(cky, _mm_mul_ps(sy, ckz));
            let u = _mm_sub_ps(_mm_mul_ps(cx, by), _mm_mul_ps(cy, bx));
            let vv = _mm_sub_ps(_mm_mul_ps(ax, cy), _mm_mul_ps(ay, cx));
            let w = _mm_sub_ps(_mm_mul_ps(bx, ay), _mm_mul_ps(by, ax));
            let zero = _mm_setzero_ps();
            let any_zero = _mm_or_ps(_mm_or_ps(_mm_cmpeq_ps(u, zero), _mm_cmpeq_ps(vv, zero)), _mm_cmpeq_ps(w, zero));
            let any_neg = _mm_or_ps(_mm_or_ps(_mm_cmplt_ps(u, zero), _mm_cmplt_ps(vv, zero)), _mm_cmplt_ps(w, zero));
            let any_pos = _mm_or_ps(_mm_or_ps(_mm_cmpgt_ps(u, zero), _mm_cmpgt_ps(vv, zero)), _mm_cmpgt_ps(w, zero));
            let exact_zero = _mm_movemask_ps(any_zero) as u32 & valid_mask;
            let det = _mm_add_ps(_mm_add_ps(u, vv), w);
            let miss = _mm_or_ps(_mm_and_ps(any_neg, any_pos), _mm_cmpeq_ps(det, zero));
            let mut hit = !(_mm_movemask_ps(miss) as u32) & valid_mask;
            if hit | exact_zero == 0 {
                return (0, [0.0; TRI_BLOCK]);
            }
            let t_scaled = _mm_add_ps(
                _mm_add_ps(_mm_mul_ps(u, _mm_mul_ps(sz, akz)), _mm_mul_ps(vv, _mm_mul_ps(sz, bkz))),
                _mm_mul_ps(w, _mm_mul_ps(sz, ckz)),
            );
            let mut t = [0.0f32; TRI_BLOCK];
            let t_det = _mm_div_ps(t_scaled, det);
            let mut rest = hit & !exact_zero;
            if ISA != PORTABLE && rest != 0 {
                _mm_storeu_ps(t.as_mut_ptr(), plane_distance_block(pre, blk, t_det));
            } else {
                _mm_storeu_ps(t.as_mut_ptr(), t_det);
                while rest != 0 {
                    let l = rest.trailing_zeros() as usize;
                    rest &= rest - 1;
                    t[l] = plane_distance(pre, &blk.tri(l), t[l]);
                }
            }
            if exact_zero != 0 {
                finish_exact_zeros(pre, blk, exact_zero, &mut hit, &mut t);
            }
            (hit, t)
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let mut hit = 0u32;
        let mut t = [0.0f32; TRI_BLOCK];
        for l in 0..valid.min(TRI_BLOCK) {
            if let Some(h) = intersect(pre, &blk.tri(l)) {
                hit |= 1 << l;
                t[l] = h.t;
            }
        }
        (hit, t)
    }
}

/// [`plane_distance`] of the block's four triangles at once, lane `l` for triangle `l`: the
/// same f64 operations in the same order as the scalar function (no fused multiply-adds), so
/// each lane's distance is bit-identical to it; `fallback`'s lane where the distance is not
/// finite. One 4 × f64 pass costs about what the scalar function costs for one lane, and
/// reads the block's rows instead of gathering a triangle from them.
///
/// # Safety
/// The CPU has AVX (the AVX2 / AVX-512 compilations).
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn plane_distance_block(
    pre: &RayPre,
    blk: &TriBlock,
    fallback: std::arch::x86_64::__m128,
) -> std::arch::x86_64::__m128 {
    use std::arch::x86_64::*;
    // SAFETY: AVX (the caller's guarantee); every load reads one 16-byte aligned row of the
    // block.
    unsafe {
        // Written out without closures or `array::map`: a helper the compiler leaves out of
        // line does not have AVX enabled, and the intrinsics in it become calls.
        let v = &blk.v;
        let (v0x, v0y, v0z) = (
            _mm256_cvtps_pd(_mm_load_ps(v[0][0].as_ptr())),
            _mm256_cvtps_pd(_mm_load_ps(v[0][1].as_ptr())),
            _mm256_cvtps_pd(_mm_load_ps(v[0][2].as_ptr())),
        );
        let (e1x, e1y, e1z) = (
            _mm256_sub_pd(_mm256_cvtps_pd(_mm_load_ps(v[1][0].as_ptr())), v0x),
            _mm256_sub_pd(_mm256_cvtps_pd(_mm_load_ps(v[1][1].as_ptr())), v0y),
            _mm256_sub_pd(_mm256_cvtps_pd(_mm_load_ps(v[1][2].as_ptr())), v0z),
        );
        let (e2x, e2y, e2z) = (
            _mm256_sub_pd(_mm256_cvtps_pd(_mm_load_ps(v[2][0].as_ptr())), v0x),
            _mm256_sub_pd(_mm256_cvtps_pd(_mm_load_ps(v[2][1].as_ptr())), v0y),
            _mm256_sub_pd(_mm256_cvtps_pd(_mm_load_ps(v[2][2].as_ptr())), v0z),
        );
        let nx = _mm256_sub_pd(_mm256_mul_pd(e1y, e2z), _mm256_mul_pd(e1z, e2y));
        let ny = _mm256_sub_pd(_mm256_mul_pd(e1z, e2x), _mm256_mul_pd(e1x, e2z));
        let nz = _mm256_sub_pd(_mm256_mul_pd(e1x, e2y), _mm256_mul_pd(e1y, e2x));
        let wx = _mm256_sub_pd(v0x, _mm256_set1_pd(pre.org[0] as f64));
        let wy = _mm256_sub_pd(v0y, _mm256_set1_pd(pre.org[1] as f64));
        let wz = _mm256_sub_pd(v0z, _mm256_set1_pd(pre.org[2] as f64));
        let num = _mm256_add_pd(_mm256_add_pd(_mm256_mul_pd(nx, wx), _mm256_mul_pd(ny, wy)), _mm256_mul_pd(nz, wz));
        let (dx, dy, dz) =
            (_mm256_set1_pd(pre.dir[0] as f64), _mm256_set1_pd(pre.dir[1] as f64), _mm256_set1_pd(pre.dir[2] as f64));
        let den = _mm256_add_pd(_mm256_add_pd(_mm256_mul_pd(nx, dx), _mm256_mul_pd(ny, dy)), _mm256_mul_pd(nz, dz));
        let t = _mm256_cvtpd_ps(_mm256_div_pd(num, den));
        let abs = _mm_and_ps(t, _mm_castsi128_ps(_mm_set1_epi32(0x7fff_ffff)));
        let finite = _mm_cmplt_ps(abs, _mm_set1_ps(f32::INFINITY));
        _mm_blendv_ps(fallback, t, finite)
    }
}

/// Lanes with an exact-zero edge function, redone by [`intersect`] (its f64 fallback).
#[cold]
#[inline(never)]
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
#[allow(clippy::needless_range_loop)] // the lane indexes the mask and `t`
fn finish_exact_zeros(pre: &RayPre, blk: &TriBlock, lanes: u32, hit: &mut u32, t: &mut [f32; TRI_BLOCK]) {
    for l in 0..TRI_BLOCK {
        if lanes & (1 << l) != 0 {
            match intersect(pre, &blk.tri(l)) {
                Some(h) => {
                    *hit |= 1 << l;
                    t[l] = h.t;
                }
                None => *hit &= !(1 << l),
            }
        }
    }
}

/// Tests a leaf's triangles in block order, keeping the closest hit; true when an any-hit
/// query found its occluder.
///
/// # Safety
/// `leaf` is a leaf of the layout whose blocks are `blocks` (see the module notes); with
/// `ISA` = AVX2 or AVX-512 the CPU has AVX.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn test_leaf<const ISA: u8, const COUNT: bool, const ANY: bool>(
    pre: &RayPre,
    blocks: &[TriBlock],
    leaf: ChildRef,
    best_t: &mut f32,
    best_id: &mut u32,
    far_limit: &mut f32,
    counters: &mut WideCounters,
) -> bool {
    let n = leaf.leaf_len() as usize;
    let first = leaf.index as usize;
    let mut done = 0usize;
    let mut bi = 0usize;
    while done < n {
        // SAFETY: the leaf's blocks lie inside `blocks` (the caller's guarantee).
        let blk = unsafe { blocks.get_unchecked(first + bi) };
        let valid = (n - done).min(TRI_BLOCK);
        // SAFETY: the ISA's features, as the caller guarantees.
        let (mut mask, t) = unsafe { intersect_block::<ISA>(pre, blk, valid) };
        while mask != 0 {
            let l = mask.trailing_zeros() as usize;
            mask &= mask - 1;
            if closer(t[l], blk.id[l], pre.t_min, *best_t, *best_id) {
                *best_t = t[l];
                *best_id = blk.id[l];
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
            counters.tris += valid as u32;
        }
        done += valid;
        bi += 1;
    }
    false
}

/// A ray's place in the traversal between two leaf tests: the node to go on from, the stack
/// height and the distance limit of the box tests and pops.
struct Walk {
    cur: ChildRef,
    sp: usize,
    far_limit: f32,
}

/// From `w.cur` down to the next leaf to test (see the module notes for the order and the
/// culling): inner nodes have their children tested, a hit child is entered and the others
/// pushed, and a node with no hit child pops the stack. False when the stack runs out first
/// (the query is over). With `ONE`, stops after the first inner node (true: `w.cur` is where
/// to go on).
///
/// # Safety
/// As [`trace_ray`]'s; `st` is its stack, `w.sp` entries high.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn walk_to_leaf<const W: usize, const ISA: u8, const COUNT: bool, const ANY: bool, const ONE: bool>(
    nodes: &[WideTraceNode<W>],
    blocks: &[TriBlock],
    boxes: &BoxConsts,
    w: &mut Walk,
    st: *mut StackEntry,
    counters: &mut WideCounters,
    prefetch: bool,
) -> bool {
    let (mut cur, mut sp, far_limit) = (w.cur, w.sp, w.far_limit);
    let mut dist = Lanes([0.0f32; W]);
    // SAFETY (all `st` accesses): `sp` stays below the stack size (module notes).
    let entry = |r: ChildRef, t: f32| StackEntry { index: r.index, count: r.count, t };
    let mut first = true;
    loop {
        if cur.is_leaf() || ONE && !first {
            (w.cur, w.sp) = (cur, sp);
            return true;
        }
        first = false;
        // SAFETY: an inner child index is below the node count (module notes).
        let node = unsafe { nodes.get_unchecked(cur.index as usize) };
        // SAFETY: the ISA's features, as the caller guarantees.
        let mut mask = unsafe { test_node::<W, ISA>(boxes, node, far_limit, &mut dist) };
        if COUNT {
            counters.nodes += 1;
            counters.boxes += node.child_count() as u32;
        }
        if ANY && mask & mask.wrapping_sub(1) != 0 {
            let far = farthest::<W>(mask, &dist);
            let mut rest = mask & !(1 << far);
            if prefetch {
                // Only the child entered and the one popped after its subtree (the lowest
                // slot of the rest): the query usually ends before the others, and
                // prefetching every hit child (up to 28 lines at a kitchen's root) kept
                // the miss buffers full.
                prefetch_children(nodes, blocks, node, 1 << far | rest & rest.wrapping_neg());
            }
            // The others in slot order, the lowest on top. SAFETY: see `st`.
            while rest != 0 {
                let c = 31 - rest.leading_zeros() as usize;
                rest &= !(1 << c);
                unsafe { st.add(sp).write(entry(node.child_ref(c & (W - 1)), 0.0)) };
                sp += 1;
            }
            cur = node.child_ref(far);
            continue;
        }
        if mask != 0 {
            let c0 = mask.trailing_zeros() as usize;
            mask &= mask - 1;
            if mask == 0 {
                cur = node.child_ref(c0 & (W - 1));
                continue;
            }
            if prefetch {
                prefetch_children(nodes, blocks, node, mask | 1 << c0);
            }
            let c1 = mask.trailing_zeros() as usize;
            mask &= mask - 1;
            let (c0, c1) = (c0 & (W - 1), c1 & (W - 1));
            if mask == 0 {
                let (t0, t1) = (dist.0[c0], dist.0[c1]);
                let (near, far, t_far) = if t1 < t0 { (c1, c0, t0) } else { (c0, c1, t1) };
                // SAFETY: see `st`.
                unsafe { st.add(sp).write(entry(node.child_ref(far), t_far)) };
                sp += 1;
                cur = node.child_ref(near);
                continue;
            }
            // Three or more: push all, sort the pushed run so that the nearest (then the
            // lowest slot) is on top, and pop it.
            let base = sp;
            // SAFETY: see `st`.
            unsafe {
                st.add(sp).write(entry(node.child_ref(c0), dist.0[c0]));
                st.add(sp + 1).write(entry(node.child_ref(c1), dist.0[c1]));
                sp += 2;
                while mask != 0 {
                    let c = mask.trailing_zeros() as usize & (W - 1);
                    mask &= mask - 1;
                    st.add(sp).write(entry(node.child_ref(c), dist.0[c]));
                    sp += 1;
                }
                sort_run(st, base, sp);
                sp -= 1;
                let e = *st.add(sp);
                cur = ChildRef { index: e.index, count: e.count };
            }
            continue;
        }
        // SAFETY: see `st`.
        if !unsafe { pop::<ANY>(st, &mut sp, &mut cur, far_limit) } {
            w.sp = sp;
            return false;
        }
    }
}

/// Pops the next entry that is not farther than `far_limit` (any-hit queries: the next entry)
/// into `cur`; false when the stack runs out.
///
/// # Safety
/// `st[..sp]` are initialised entries.
#[inline(always)]
unsafe fn pop<const ANY: bool>(st: *mut StackEntry, sp: &mut usize, cur: &mut ChildRef, far_limit: f32) -> bool {
    while *sp > 0 {
        *sp -= 1;
        // SAFETY: the caller's guarantee.
        let e = unsafe { *st.add(*sp) };
        if ANY || e.t <= far_limit {
            *cur = ChildRef { index: e.index, count: e.count };
            return true;
        }
    }
    false
}

/// Traces one ray (see the module notes for the order and the culling).
///
/// # Safety
/// `nodes`, `blocks` and `root` are those of one [`WideLayout`]; `stack` has at least its
/// [`WideLayout::stack_size`] entries; with `ISA` = AVX2 / AVX-512 the CPU has that path's
/// features (the caller is compiled for them).
#[inline(always)]
unsafe fn trace_ray<const W: usize, const ISA: u8, const COUNT: bool, const ANY: bool>(
    nodes: &[WideTraceNode<W>],
    blocks: &[TriBlock],
    root: ChildRef,
    ray: &Ray,
    stack: &mut [StackEntry],
    counters: &mut WideCounters,
    prefetch: bool,
) -> Hit {
    let boxes = BoxConsts::new(ray);
    let mut best_t = ray.t_max;
    let mut best_id = Hit::NONE;
    let mut w = Walk { cur: root, sp: 0, far_limit: best_t * HIT_SLACK };
    let st = stack.as_mut_ptr();
    // The triangle test's constants are computed after the root's children are tested: a ray
    // that hits none of them (culled, or outside the scene) does not pay for them. (Computed
    // at the start, the compiler also hoists the leaf test's own constants there and spills
    // the box test's; computed at the first leaf, they lengthen the path to its test.)
    // SAFETY (here and below): as this function's.
    if !unsafe { walk_to_leaf::<W, ISA, COUNT, ANY, true>(nodes, blocks, &boxes, &mut w, st, counters, prefetch) } {
        return Hit { t: best_t, tri: best_id };
    }
    let pre = RayPre::new(ray);
    loop {
        if !unsafe { walk_to_leaf::<W, ISA, COUNT, ANY, false>(nodes, blocks, &boxes, &mut w, st, counters, prefetch) }
        {
            return Hit { t: best_t, tri: best_id };
        }
        if COUNT {
            counters.leaves += 1;
        }
        // `w.cur` is a leaf of this layout.
        if unsafe {
            test_leaf::<ISA, COUNT, ANY>(&pre, blocks, w.cur, &mut best_t, &mut best_id, &mut w.far_limit, counters)
        } || !unsafe { pop::<ANY>(st, &mut w.sp, &mut w.cur, w.far_limit) }
        {
            return Hit { t: best_t, tri: best_id };
        }
    }
}

/// The hit child (bit of `mask`, at least one set) with the largest entry distance, the
/// lowest slot among equals.
#[inline(always)]
fn farthest<const W: usize>(mask: u32, dist: &Lanes<W>) -> usize {
    let mut m = mask;
    let mut far = m.trailing_zeros() as usize & (W - 1);
    m &= m - 1;
    while m != 0 {
        let c = m.trailing_zeros() as usize & (W - 1);
        m &= m - 1;
        if dist.0[c] > dist.0[far] {
            far = c;
        }
    }
    far
}

/// Cache hints for the hit children (bits of `mask`) of `node`: every line of an inner
/// child's node, the first three lines of a leaf's first block. No effect on results.
#[inline(always)]
fn prefetch_children<const W: usize>(
    nodes: &[WideTraceNode<W>],
    blocks: &[TriBlock],
    node: &WideTraceNode<W>,
    mut mask: u32,
) {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{_mm_prefetch, _MM_HINT_T0};
        while mask != 0 {
            let c = mask.trailing_zeros() as usize & (W - 1);
            mask &= mask - 1;
            let r = node.child_ref(c);
            let (addr, bytes) = if r.is_leaf() {
                (blocks.as_ptr().wrapping_add(r.index as usize) as *const i8, 3 * 64)
            } else {
                (nodes.as_ptr().wrapping_add(r.index as usize) as *const i8, std::mem::size_of::<WideTraceNode<W>>())
            };
            for off in (0..bytes).step_by(64) {
                // SAFETY: a prefetch never faults and reads nothing the program sees.
                unsafe { _mm_prefetch::<_MM_HINT_T0>(addr.wrapping_add(off)) };
            }
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (nodes, blocks, node, mask);
}

/// Sorts `st[base..end]` so that entry distances decrease towards the top (`end − 1`), equal
/// distances with the earlier-pushed (lower slot) entry above: the pop order is (distance,
/// slot).
///
/// # Safety
/// `st[base..end]` are initialised entries of one allocation.
#[inline(always)]
unsafe fn sort_run(st: *mut StackEntry, base: usize, end: usize) {
    // SAFETY: indices stay in base..end (the caller's guarantee).
    unsafe {
        for i in base + 1..end {
            let e = *st.add(i);
            let mut j = i;
            while j > base && (*st.add(j - 1)).t <= e.t {
                *st.add(j) = *st.add(j - 1);
                j -= 1;
            }
            *st.add(j) = e;
        }
    }
}

/// Traces `rays` into `hits` (and `counters` when `COUNT`).
///
/// # Safety
/// As [`trace_ray`]: the layout's arrays; the ISA's features.
#[inline(always)]
unsafe fn trace_slice<const W: usize, const ISA: u8, const COUNT: bool, const ANY: bool>(
    nodes: &[WideTraceNode<W>],
    blocks: &[TriBlock],
    layout: &WideLayout,
    rays: &[Ray],
    hits: &mut [Hit],
    counters: &mut [WideCounters],
    prefetch: bool,
) {
    let mut stack = vec![StackEntry::default(); layout.stack_size()];
    let mut dummy = WideCounters::default();
    for (i, ray) in rays.iter().enumerate() {
        let c = if COUNT { &mut counters[i] } else { &mut dummy };
        // SAFETY: as this function's; the stack has the layout's stack size.
        hits[i] = unsafe { trace_ray::<W, ISA, COUNT, ANY>(nodes, blocks, layout.root, ray, &mut stack, c, prefetch) };
    }
}

/// [`trace_slice`] compiled for AVX2 + FMA.
///
/// # Safety
/// The CPU has every feature of [`crate::simd::AVX2_FEATURES`] (the list below); the arrays
/// are the layout's.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx,avx2,fma,bmi1,bmi2,popcnt")]
unsafe fn trace_slice_avx2<const W: usize, const COUNT: bool, const ANY: bool>(
    nodes: &[WideTraceNode<W>],
    blocks: &[TriBlock],
    layout: &WideLayout,
    rays: &[Ray],
    hits: &mut [Hit],
    counters: &mut [WideCounters],
    prefetch: bool,
) {
    // SAFETY: as this function's.
    unsafe { trace_slice::<W, AVX2, COUNT, ANY>(nodes, blocks, layout, rays, hits, counters, prefetch) }
}

/// [`trace_slice`] compiled for AVX-512 (untested on the development machine).
///
/// # Safety
/// The CPU has every feature of [`crate::simd::AVX512_FEATURES`] (the list below); the
/// arrays are the layout's.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx,avx2,fma,bmi1,bmi2,popcnt,avx512f,avx512bw,avx512vl")]
unsafe fn trace_slice_avx512<const W: usize, const COUNT: bool, const ANY: bool>(
    nodes: &[WideTraceNode<W>],
    blocks: &[TriBlock],
    layout: &WideLayout,
    rays: &[Ray],
    hits: &mut [Hit],
    counters: &mut [WideCounters],
    prefetch: bool,
) {
    // SAFETY: as this function's.
    unsafe { trace_slice::<W, AVX512, COUNT, ANY>(nodes, blocks, layout, rays, hits, counters, prefetch) }
}

/// Runs the instantiation for `isa` (supported: checked by the caller).
fn dispatch<const W: usize, const COUNT: bool, const ANY: bool>(
    nodes: &[WideTraceNode<W>],
    layout: &WideLayout,
    rays: &[Ray],
    isa: Isa,
    hits: &mut [Hit],
    counters: &mut [WideCounters],
    prefetch: bool,
) {
    let blocks = layout.blocks();
    match isa {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the CPU has the AVX-512 features (`isa` is supported); the arrays are the
        // layout's.
        Isa::Avx512 => unsafe {
            trace_slice_avx512::<W, COUNT, ANY>(nodes, blocks, layout, rays, hits, counters, prefetch)
        },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the CPU has the AVX2 features; the arrays are the layout's.
        Isa::Avx2 => unsafe {
            trace_slice_avx2::<W, COUNT, ANY>(nodes, blocks, layout, rays, hits, counters, prefetch)
        },
        // SAFETY: the portable path needs no feature; the arrays are the layout's.
        _ => unsafe { trace_slice::<W, PORTABLE, COUNT, ANY>(nodes, blocks, layout, rays, hits, counters, prefetch) },
    }
}

/// Whether the kernels prefetch the hit children's nodes and first triangle blocks when a
/// node has two or more hit children (any-hit queries: only the child entered and the next
/// one to pop; see docs/performance.md for the measurements).
pub const PREFETCH_DEFAULT: bool = true;

/// Traces `rays` with the given instruction set (the best supported one at most: an ISA this
/// CPU lacks is replaced by [`Isa::best`]), with wide counters when `counters`.
pub fn trace_wide_with(layout: &WideLayout, rays: &[Ray], query: Query, isa: Isa, counters: bool) -> WideResult {
    trace_wide_prefetch(layout, rays, query, isa, counters, PREFETCH_DEFAULT)
}

/// [`trace_wide_with`] with the prefetching of hit children on or off (results unchanged).
pub fn trace_wide_prefetch(
    layout: &WideLayout,
    rays: &[Ray],
    query: Query,
    isa: Isa,
    counters: bool,
    prefetch: bool,
) -> WideResult {
    let mut hits = vec![Hit { t: 0.0, tri: Hit::NONE }; rays.len()];
    let mut c = if counters { vec![WideCounters::default(); rays.len()] } else { Vec::new() };
    run(layout, rays, query, isa, prefetch, &mut hits, counters.then_some(&mut c[..]));
    WideResult { hits, counters: counters.then_some(c) }
}

/// Traces `rays` into `hits` (one per ray) without counters and without allocating, as
/// Embree's `rtcIntersect1` / `rtcOccluded1` write into the caller's rays: for benchmarks
/// that time the kernel alone.
///
/// # Panics
/// When `hits` and `rays` differ in length.
pub fn trace_wide_into(layout: &WideLayout, rays: &[Ray], query: Query, isa: Isa, prefetch: bool, hits: &mut [Hit]) {
    assert_eq!(hits.len(), rays.len(), "trace_wide_into: one hit per ray");
    run(layout, rays, query, isa, prefetch, hits, None);
}

/// Dispatches on width, query and counting (`counters`: one entry per ray).
fn run(
    layout: &WideLayout,
    rays: &[Ray],
    query: Query,
    isa: Isa,
    prefetch: bool,
    hits: &mut [Hit],
    counters: Option<&mut [WideCounters]>,
) {
    let isa = if isa.supported() { isa } else { Isa::best() };
    let counting = counters.is_some();
    let c = counters.unwrap_or_default();
    macro_rules! go {
        ($w:literal, $nodes:expr) => {
            match (counting, query) {
                (false, Query::Closest) => dispatch::<$w, false, false>($nodes, layout, rays, isa, hits, c, prefetch),
                (false, Query::Any) => dispatch::<$w, false, true>($nodes, layout, rays, isa, hits, c, prefetch),
                (true, Query::Closest) => dispatch::<$w, true, false>($nodes, layout, rays, isa, hits, c, prefetch),
                (true, Query::Any) => dispatch::<$w, true, true>($nodes, layout, rays, isa, hits, c, prefetch),
            }
        };
    }
    match layout.nodes() {
        WideNodes::W4(n) => go!(4, n),
        WideNodes::W8(n) => go!(8, n),
    }
}

/// Traces rays of one query kind on the calling thread with the best instruction set.
pub fn trace_wide_rays(layout: &WideLayout, rays: &[Ray], query: Query, counters: bool) -> TraceResult {
    let r = trace_wide_with(layout, rays, query, Isa::best(), counters);
    TraceResult { hits: r.hits, counters: r.counters.map(|c| c.iter().map(WideCounters::ray_counters).collect()) }
}

/// Traces a ray set single-threaded (closest or any hit, as the set says): the same result
/// type as [`crate::scalar::trace_scalar`], counters with `inner` = wide nodes visited.
pub fn trace_wide(layout: &WideLayout, rays: &RaySet, counters: bool) -> TraceResult {
    trace_wide_rays(layout, &rays.rays, rays.query(), counters)
}

#[cfg(all(test, target_arch = "x86_64"))]
mod tests {
    use super::*;
    use bvhq_core::rng::Rng;

    /// [`plane_distance_block`] through an AVX compilation (the wide kernels' context).
    #[target_feature(enable = "avx")]
    unsafe fn block_distances(pre: &RayPre, blk: &TriBlock, fallback: [f32; 4]) -> [f32; 4] {
        use std::arch::x86_64::*;
        let mut out = [0.0f32; 4];
        // SAFETY: AVX is enabled for this function; `fallback` and `out` hold 4 floats.
        unsafe { _mm_storeu_ps(out.as_mut_ptr(), plane_distance_block(pre, blk, _mm_loadu_ps(fallback.as_ptr()))) };
        out
    }

    /// The 4 × f64 plane distances equal [`plane_distance`]'s bit for bit on random triangles
    /// at many scales, on degenerate ones (a zero normal: the fallback) and for rays lying in
    /// a triangle's plane (a zero denominator).
    #[test]
    fn block_plane_distances_equal_the_scalar_ones() {
        if !Isa::Avx2.supported() {
            // the kernels never call it without AVX
            assert_eq!(Isa::best(), Isa::Portable);
            return;
        }
        let mut rng = Rng::new(7);
        let (mut fallbacks, mut finite) = (0, 0);
        for i in 0..20_000 {
            let scale = [1e-3f32, 1.0, 1e3, 1e6][i % 4];
            let mut p = || [0; 3].map(|_| rng.range_f32(-1.0, 1.0) * scale);
            let org = p();
            let mut blk = TriBlock { v: [[[0.0; TRI_BLOCK]; 3]; 3], id: [0, 1, 2, 3] };
            for l in 0..TRI_BLOCK {
                let mut c = [p(), p(), p()];
                match (i / 4 + l) % 5 {
                    0 => c[2] = c[1],                                                   // zero normal
                    1 => c[2] = [0, 1, 2].map(|a| c[0][a] + 2.0 * (c[1][a] - c[0][a])), // collinear
                    _ => {}
                }
                for (k, corner) in c.iter().enumerate() {
                    for (a, &x) in corner.iter().enumerate() {
                        blk.v[k][a][l] = x;
                    }
                }
            }
            let mut dir = [0; 3].map(|_| rng.range_f32(-1.0, 1.0));
            if i % 7 == 0 {
                // along an edge of triangle 0: the ray is parallel to its plane
                let t = blk.tri(0);
                dir = [0, 1, 2].map(|a| t.v[1][a] - t.v[0][a]);
            }
            let pre = RayPre::new(&Ray { org, dir, t_min: 0.0, t_max: f32::INFINITY });
            let fallback = [0.5, -1.5, 2.5, 7.0];
            // SAFETY: AVX2 (and so AVX) is supported here.
            let got = unsafe { block_distances(&pre, &blk, fallback) };
            for l in 0..TRI_BLOCK {
                let want = plane_distance(&pre, &blk.tri(l), fallback[l]);
                assert_eq!(got[l].to_bits(), want.to_bits(), "case {i} lane {l}: {} vs {want}", got[l]);
                if want == fallback[l] {
                    fallbacks += 1;
                } else {
                    finite += 1;
                }
            }
        }
        // both outcomes are exercised
        assert!(fallbacks > 1000 && finite > 40_000, "{fallbacks} fallbacks, {finite} finite distances");
    }
}
