//! The throughput kernel: several independent rays in flight on one thread, their traversal
//! steps interleaved, so that the memory latency of one ray's next node is hidden behind the
//! work of the others — the way a GPU hides latency with many warps in flight (the setting of
//! the "scalar" measurements of Aila, Karras & Laine 2013: one active lane per warp, many warps
//! per core).
//!
//! Each of the `K` slots holds one ray's `RayState` and its own stack. One round advances
//! every busy slot by one step (an inner node's box tests, or a leaf and the pop after it); a
//! slot whose ray is done stores the hit and takes the next ray at once. Every ray makes
//! exactly the steps of the scalar kernel, so hits and counters equal the scalar kernel's ray
//! by ray; only the order in which the steps of different rays execute changes.

use crate::counters::RayCounters;
use crate::layout::TraceLayout;
use crate::rays::{Query, Ray, RaySet};
use crate::scalar::{Hit, RayState, StackEntry, TraceResult};

/// Rays in flight per thread by default.
pub const DEFAULT_RAYS_IN_FLIGHT: usize = 4;
/// The numbers of rays in flight the kernel is compiled for.
pub const RAYS_IN_FLIGHT: [usize; 4] = [1, 2, 4, 8];

/// Traces `rays` with `k` rays in flight (one of [`RAYS_IN_FLIGHT`]); counters when asked.
/// Panics on another `k`.
pub fn trace_throughput_with(
    layout: &TraceLayout,
    rays: &[Ray],
    query: Query,
    k: usize,
    counters: bool,
) -> TraceResult {
    let mut hits = vec![Hit { t: 0.0, tri: Hit::NONE }; rays.len()];
    let mut c = if counters { vec![RayCounters::default(); rays.len()] } else { Vec::new() };
    macro_rules! run {
        ($k:literal) => {
            match (counters, query) {
                (false, Query::Closest) => interleave::<$k, false, false>(layout, rays, &mut hits, &mut c),
                (false, Query::Any) => interleave::<$k, false, true>(layout, rays, &mut hits, &mut c),
                (true, Query::Closest) => interleave::<$k, true, false>(layout, rays, &mut hits, &mut c),
                (true, Query::Any) => interleave::<$k, true, true>(layout, rays, &mut hits, &mut c),
            }
        };
    }
    match k {
        1 => run!(1),
        2 => run!(2),
        4 => run!(4),
        8 => run!(8),
        _ => panic!("{k} rays in flight: the kernel is compiled for {RAYS_IN_FLIGHT:?}"),
    }
    TraceResult { hits, counters: counters.then_some(c) }
}

/// Traces a ray set with [`DEFAULT_RAYS_IN_FLIGHT`] rays in flight, single-threaded.
pub fn trace_throughput(layout: &TraceLayout, rays: &RaySet, counters: bool) -> TraceResult {
    trace_throughput_with(layout, &rays.rays, rays.query(), DEFAULT_RAYS_IN_FLIGHT, counters)
}

/// Runs [`interleave_any_cpu`]; on x86-64 CPUs with AVX2 and FMA compiled for them, the
/// uncounted kernel with the FMA box test, as the scalar kernel does.
fn interleave<const K: usize, const COUNT: bool, const ANY: bool>(
    layout: &TraceLayout,
    rays: &[Ray],
    hits: &mut [Hit],
    counters: &mut [RayCounters],
) {
    crate::scalar::fma_or_plain!(
        interleave_avx2::<K, COUNT, ANY>(layout, rays, hits, counters),
        interleave_any_cpu::<K, COUNT, ANY, false>(layout, rays, hits, counters)
    )
}

/// [`interleave_any_cpu`] compiled for AVX2 + FMA, with the FMA box test.
///
/// # Safety
/// The CPU must have every feature of [`crate::simd::AVX2_FEATURES`] (the list below).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx,avx2,fma,bmi1,bmi2,popcnt")]
unsafe fn interleave_avx2<const K: usize, const COUNT: bool, const ANY: bool>(
    layout: &TraceLayout,
    rays: &[Ray],
    hits: &mut [Hit],
    counters: &mut [RayCounters],
) {
    // SAFETY: the caller guarantees the FMA features.
    unsafe { interleave_any_cpu::<K, COUNT, ANY, true>(layout, rays, hits, counters) }
}

/// # Safety
/// With `FMA` the CPU must have AVX and FMA.
#[inline(always)]
unsafe fn interleave_any_cpu<const K: usize, const COUNT: bool, const ANY: bool, const FMA: bool>(
    layout: &TraceLayout,
    rays: &[Ray],
    hits: &mut [Hit],
    counters: &mut [RayCounters],
) {
    let ss = layout.stack_size();
    let mut stacks = vec![StackEntry::default(); ss * K];
    let mut slots: [Option<(usize, RayState)>; K] = [None; K];
    let mut dummy = [RayCounters::default(); K];
    let mut next = 0usize;
    let mut busy = 0usize;
    for slot in slots.iter_mut() {
        if next < rays.len() {
            *slot = Some((next, RayState::new(layout, &rays[next])));
            next += 1;
            busy += 1;
        }
    }
    while busy > 0 {
        for (k, (slot, stack)) in slots.iter_mut().zip(stacks.chunks_mut(ss)).enumerate() {
            let Some((ray, state)) = slot.as_mut() else { continue };
            let ray = *ray;
            let c = if COUNT { &mut counters[ray] } else { &mut dummy[k] };
            // SAFETY: as this function's.
            if let Some(hit) = unsafe { state.step::<COUNT, ANY, FMA>(layout, stack, c) } {
                hits[ray] = hit;
                if next < rays.len() {
                    *slot = Some((next, RayState::new(layout, &rays[next])));
                    next += 1;
                } else {
                    *slot = None;
                    busy -= 1;
                }
            }
        }
    }
}
