//! The scalar kernel: one ray at a time, in the style of Aila & Laine (HPG 2009) on one lane.
//!
//! Stack-based: at an inner node both child boxes are slab-tested (reciprocal direction
//! precomputed, near plane chosen by the direction's sign, far distance scaled by 1 + 2γ(3) as
//! in Ize 2013 so the test is conservative), the nearer hit child is entered and the farther
//! one pushed with its entry distance; a popped entry farther than the current hit is skipped.
//! Leaves test their triangles with the watertight test of [`crate::triangle`]. Closest hit
//! breaks exact ties by the smallest triangle id; any-hit stops at the first hit in range.
//! Counting is a `const COUNT: bool` parameter: the uncounted instantiation is the timed one.

use crate::counters::RayCounters;
use crate::layout::{ChildRef, TraceLayout, TraceNode};
use crate::rays::{Query, Ray, RaySet};
use crate::triangle::{closer, intersect, RayPre, FAR_SCALE, HIT_SLACK};
use rayon::prelude::*;

/// The result for one ray: `tri == Hit::NONE` for a miss (then `t` is the ray's t_max).
/// For any-hit rays, `tri` is the first occluder found (not unique) and `t` its distance.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    pub t: f32,
    pub tri: u32,
}

impl Hit {
    pub const NONE: u32 = u32::MAX;
    #[inline]
    pub fn is_hit(&self) -> bool {
        self.tri != Hit::NONE
    }
}

/// Hits for every ray, and per-ray counters when they were asked for.
#[derive(Clone, Debug, PartialEq)]
pub struct TraceResult {
    pub hits: Vec<Hit>,
    pub counters: Option<Vec<RayCounters>>,
}

/// One stack entry: a child and the distance at which the ray enters its box.
#[derive(Clone, Copy, Debug, Default)]
pub struct StackEntry {
    pub index: u32,
    pub count: u32,
    pub t: f32,
}

/// max without NaN handling (no NaN reaches the slab test: see `MIN_DIR_COMPONENT`); one
/// instruction, identical in the scalar and SIMD kernels.
#[inline(always)]
pub fn fmax(a: f32, b: f32) -> f32 {
    if a > b {
        a
    } else {
        b
    }
}
#[inline(always)]
pub fn fmin(a: f32, b: f32) -> f32 {
    if a < b {
        a
    } else {
        b
    }
}

/// Slab test of both children of `node`: entry distances and hit flags.
#[inline(always)]
pub fn test_children(pre: &RayPre, node: &TraceNode, t_best: f32) -> ([f32; 2], [bool; 2]) {
    let mut t_enter = [0.0f32; 2];
    let mut hit = [false; 2];
    for c in 0..2 {
        let mut near = pre.t_min;
        let mut far = f32::INFINITY;
        for a in 0..3 {
            let s = pre.neg[a];
            let tn = (node.planes[a][s][c] - pre.org[a]) * pre.inv[a];
            let tf = (node.planes[a][1 - s][c] - pre.org[a]) * pre.inv[a];
            near = fmax(near, tn);
            far = fmin(far, tf);
        }
        // See HIT_SLACK: a box entered within rounding of the best hit is still visited.
        let far = fmin(far * FAR_SCALE, t_best * HIT_SLACK);
        t_enter[c] = near;
        hit[c] = near <= far;
    }
    (t_enter, hit)
}

/// Traces one ray. `stack` must hold at least `layout.stack_size()` entries.
#[inline(always)]
pub fn trace_ray<const COUNT: bool, const ANY: bool>(
    layout: &TraceLayout,
    ray: &Ray,
    stack: &mut [StackEntry],
    counters: &mut RayCounters,
) -> Hit {
    let pre = RayPre::new(ray);
    let mut best_t = ray.t_max;
    let mut best_id = Hit::NONE;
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
            let (t, hit) = test_children(&pre, node, best_t);
            match (hit[0], hit[1]) {
                (true, true) => {
                    let (near, far) = if t[0] <= t[1] { (0, 1) } else { (1, 0) };
                    stack[sp] = StackEntry { index: node.child[far], count: node.count[far], t: t[far] };
                    sp += 1;
                    cur = node.child_ref(near);
                    continue;
                }
                (true, false) => {
                    cur = node.child_ref(0);
                    continue;
                }
                (false, true) => {
                    cur = node.child_ref(1);
                    continue;
                }
                (false, false) => {}
            }
        } else {
            if COUNT {
                counters.leaves += 1;
            }
            let first = cur.index as usize;
            for tri in &tris[first..first + cur.leaf_len() as usize] {
                if COUNT {
                    counters.tris += 1;
                }
                if let Some(h) = intersect(&pre, tri) {
                    if closer(h.t, tri.id, pre.t_min, best_t, best_id) {
                        best_t = h.t;
                        best_id = tri.id;
                        if ANY {
                            return Hit { t: best_t, tri: best_id };
                        }
                    }
                }
            }
        }
        // Pop the next entry that is not farther than the current hit.
        loop {
            if sp == 0 {
                return Hit { t: best_t, tri: best_id };
            }
            sp -= 1;
            let e = stack[sp];
            if e.t <= best_t * HIT_SLACK {
                cur = ChildRef { index: e.index, count: e.count };
                break;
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

/// Traces a slice of rays into `hits` (and `counters` when `COUNT`).
pub fn trace_slice<const COUNT: bool, const ANY: bool>(
    layout: &TraceLayout,
    rays: &[Ray],
    hits: &mut [Hit],
    counters: &mut [RayCounters],
) {
    let mut stack = vec![StackEntry::default(); layout.stack_size()];
    let mut dummy = RayCounters::default();
    for (i, ray) in rays.iter().enumerate() {
        let c = if COUNT { &mut counters[i] } else { &mut dummy };
        hits[i] = trace_ray::<COUNT, ANY>(layout, ray, &mut stack, c);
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
