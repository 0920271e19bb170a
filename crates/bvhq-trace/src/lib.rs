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
//! - [`brute`]: the all-triangles reference used by the tests.
//!
//! Typical use:
//! ```ignore
//! let rays = RaySet::generate(&scene, &bvh, &RayParams::default())?;
//! let layout = TraceLayout::from_bvh(&bvh, &scene)?;
//! let result = trace_scalar(&layout, &rays, true);
//! let (simd, stats) = trace_simd(&layout, &rays, 32, SimdVariant::WhileWhile);
//! let timings = measure_interleaved(&[&layout], &rays, Kernel::Scalar, &TimingParams::default());
//! ```

pub mod brute;
pub mod counters;
pub mod hitfile;
pub mod layout;
pub mod rays;
pub mod scalar;
pub mod simd;
pub mod throughput;
pub mod timing;
pub mod triangle;

pub use counters::{CounterSummary, RayCounters};
pub use layout::TraceLayout;
pub use rays::{OriginOffset, Query, Ray, RayKind, RayParams, RaySet};
pub use scalar::{trace_scalar, trace_scalar_parallel, Hit, TraceResult};
pub use simd::{trace_simd, trace_simd_with, Isa, SimdStats, SimdVariant};
pub use timing::{machine_info, measure_interleaved, Kernel, MachineInfo, Timing, TimingParams};
