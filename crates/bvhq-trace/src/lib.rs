//! bvhq-trace: rays, the compact trace layout, the scalar and SIMD lockstep kernels, and the
//! timing that every quality metric of Aila, Karras & Laine (HPG 2013) is judged against.
//!
//! - [`rays`]: primary, diffuse, shadow and AO rays from a scene's viewpoints ([`RaySet`],
//!   `.rays` files),
//! - [`layout`]: [`TraceLayout`], the 64-byte two-box node layout of Aila & Laine (2009)
//!   with pre-gathered triangles, converted from a core [`bvhq_core::Bvh`],
//! - [`triangle`]: the watertight ray–triangle test of Woop, Benthin & Wald (JCGT 2013),
//! - [`scalar`]: single-ray closest-hit and any-hit traversal with per-ray counters,
//! - [`simd`]: W rays in lockstep (while-while and speculative while-while, masked
//!   execution), with SIMD utilisation statistics,
//! - [`throughput`]: several rays in flight per thread, their steps interleaved to hide
//!   memory latency (the scalar kernel's work, ray by ray),
//! - [`timing`]: interleaved median timing of several trees, machine description,
//! - [`wide_layout`], [`wide_kernel`]: wide trees (4 or 8 children per node, as Embree's
//!   BVH4/BVH8) with all child boxes of a node tested at once (AVX2, AVX-512, portable),
//!   closest and any hit,
//! - [`gpu`]: the CUDA kernels of Aila & Laine (2009), loaded at run time from an optional
//!   shared library (or its host build, for tests without a GPU),
//! - [`brute`]: the all-triangles reference used by the tests.
//!
//! Typical use: rays generated once per scene, a tree converted to the trace layout, traced
//! by the scalar and the SIMD kernel (the same hits, ray by ray, as the all-triangles
//! reference), the counters summarised (the leaf visits' standard deviation is the paper's
//! LCV), and the scalar kernel timed:
//! ```
//! use bvhq_trace::{brute, measure_interleaved, trace_scalar, trace_simd, CounterSummary, Kernel};
//! use bvhq_trace::{RayKind, RayParams, RaySet, SimdVariant, TimingParams, TraceLayout};
//!
//! let scene = bvhq_scenes::open_scene("zoo:city:2000:1")?;
//! let bvh = bvhq_build::make_builder("sweep_sah", &[])?.build(&scene)?;
//! let params = RayParams { kind: RayKind::Diffuse, width: 16, height: 12, spp: 2, ..RayParams::default() };
//! let rays = RaySet::generate(&scene, &bvh, &params)?;
//! let layout = TraceLayout::from_bvh(&bvh, &scene)?;
//!
//! let scalar = trace_scalar(&layout, &rays, true);
//! let (simd, stats) = trace_simd(&layout, &rays, 32, SimdVariant::WhileWhile);
//! assert_eq!(simd.hits, scalar.hits);
//! let tris = brute::scene_tris(&scene);
//! for (ray, hit) in rays.rays.iter().zip(&scalar.hits) {
//!     assert_eq!(*hit, brute::brute_force(&tris, ray, rays.query()));
//! }
//! let counters = CounterSummary::of(scalar.counters.as_deref().unwrap());
//! assert_eq!(counters.rays, rays.len());
//! println!("LCV {:.2}, SIMD utilisation {:.2}", counters.leaves.sd, stats.inner_utilisation());
//!
//! let timing = TimingParams { warmup: 0, reps: 3, pin: false, ..TimingParams::default() };
//! let t = measure_interleaved(&[&layout], &rays, Kernel::Scalar, &timing);
//! assert_eq!(t[0].samples_ns_per_ray.len(), 3);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

#![deny(missing_docs)]

pub mod brute;
pub mod counters;
pub mod gpu;
pub mod hitfile;
pub mod layout;
pub mod rays;
pub mod scalar;
pub mod simd;
pub mod throughput;
pub mod timing;
pub mod triangle;
pub mod wide_kernel;
pub mod wide_layout;

pub use counters::{CounterSummary, RayCounters};
pub use gpu::{GpuDevice, GpuError, GpuLibrary, GpuMode, GpuParams, GpuRun, GpuStats, GpuVariant};
pub use layout::TraceLayout;
pub use rays::{OriginOffset, Query, Ray, RayKind, RayParams, RaySet};
pub use scalar::{trace_scalar, trace_scalar_parallel, Hit, TraceResult};
pub use simd::{trace_simd, trace_simd_with, Isa, SimdStats, SimdVariant};
pub use timing::{
    machine_info, measure_interleaved, measure_interleaved_wide, Kernel, MachineInfo, Timing, TimingParams,
};
pub use wide_kernel::{trace_wide, trace_wide_into, trace_wide_rays, trace_wide_with, WideCounters, WideResult};
pub use wide_layout::WideLayout;
