//! The study's GPU cells: every tree of a scene traced by the CUDA kernels of
//! [`bvhq_trace::gpu`] (Aila & Laine, HPG 2009), the platform of Aila, Karras & Laine, *On
//! Quality Metrics of Bounding Volume Hierarchies* (HPG 2013), whose Tables 1–2 were measured
//! on a GPU. Kernel `gpu_simd` is the persistent-threads kernel with every lane of a warp
//! tracing; `gpu_scalar` the same kernel with 31 of the 32 lanes of each warp exited at launch,
//! as in the paper.
//!
//! A GPU fills only with many rays in flight, so the GPU cells trace their own ray set: the
//! study's ray parameters at [`StudyConfig::gpu_resolution`] (default 1024×768 per viewpoint,
//! the paper's). Each tree is timed with CUDA events (warm-up launches, then the study's
//! repetitions; median and bootstrap interval as for the CPU kernels), counted in one further
//! launch (visits, LCV, active lanes), and its hits are compared ray by ray with the CPU scalar
//! kernel's (`gpu_hit_differences`, 0 expected). Rows carry the device, its clocks and the
//! library's content hash, which is part of every cell key: another GPU or another build of the
//! kernels measures again.
//!
//! Without a usable GPU library or device the study prints why and writes no GPU rows
//! ([`open_gpu`]); every other cell is measured as usual.

use crate::ray_distribution::RayDistributionCell;
use crate::record::GpuRecord;
use crate::runner::{
    abort_hook, bar, ensure_distribution, result_row, row_key, scene_rays_of, Cell, StudyConfig, Tree,
};
use crate::store::Store;
use bvhq_core::Scene;
use bvhq_trace::gpu::{GpuDevice, GpuLibrary, GpuMode, GpuParams};
use bvhq_trace::hitfile::hit_differences;
use bvhq_trace::{trace_scalar_parallel, CounterSummary, RaySet, Timing};

/// The GPU kernels a study can measure.
pub const GPU_KERNELS: [&str; 2] = ["gpu_scalar", "gpu_simd"];

/// True for a GPU kernel's name.
pub fn is_gpu_kernel(kernel: &str) -> bool {
    GPU_KERNELS.contains(&kernel)
}

/// The GPU a study measures on: the loaded library, its device and the library file's hash.
pub struct StudyGpu {
    lib: GpuLibrary,
    /// The device the library found.
    pub device: GpuDevice,
    /// blake3 of the library file (32 hex digits).
    pub library_hash: String,
}

/// Opens the GPU library ([`StudyConfig::gpu_library`], else [`GpuLibrary::find`]) and its
/// device when `cfg` asks for a GPU kernel. `Err` says why there is none (no library, no
/// device, another interface version): the caller reports it and writes no GPU rows.
pub fn open_gpu(cfg: &StudyConfig) -> Option<Result<StudyGpu, String>> {
    if !cfg.kernels.iter().any(|k| is_gpu_kernel(k)) {
        return None;
    }
    let open = || -> Result<StudyGpu, String> {
        let lib = match &cfg.gpu_library {
            Some(p) => GpuLibrary::load(p),
            None => GpuLibrary::find(),
        }
        .map_err(|e| e.to_string())?;
        let device = lib.device().map_err(|e| e.to_string())?;
        let bytes = std::fs::read(lib.path()).map_err(|e| format!("{}: cannot read: {e}", lib.path().display()))?;
        let library_hash = blake3::hash(&bytes).to_hex()[..32].to_string();
        Ok(StudyGpu { lib, device, library_hash })
    };
    Some(open())
}

/// What the GPU cells of one scene share.
pub(crate) struct GpuScene<'a> {
    pub cfg: &'a StudyConfig,
    pub store: &'a Store,
    pub spec: &'a str,
    pub scene: &'a Scene,
    pub rot: f64,
    pub machine: &'a str,
    /// Every `ray_stride`-th ray of the GPU ray set is traced (the rotated scenes' rule).
    pub ray_stride: u32,
    pub gpu: &'a StudyGpu,
}

/// The rays of the GPU cells of a scene: the study's parameters at the GPU resolution.
fn gpu_rays(x: &GpuScene) -> Result<RaySet, String> {
    let mut rays = scene_rays_of(x.cfg, &x.cfg.gpu_rays(), x.store, x.scene)?;
    if x.ray_stride > 1 {
        rays.rays = rays.rays.iter().step_by(x.ray_stride as usize).copied().collect();
        rays.header.rays = rays.rays.len() as u64;
    }
    Ok(rays)
}

/// Measures every unfinished GPU cell of `kernels` on one scene. Returns the cells measured.
pub(crate) fn gpu_cells(
    x: &GpuScene,
    kernels: &[&str],
    trees: &[Tree],
    sample: &mut Option<RaySet>,
    distribution: &mut [Option<RayDistributionCell>],
) -> Result<usize, String> {
    let (cfg, scene, gpu) = (x.cfg, x.scene, x.gpu);
    let variant = (cfg.gpu_rays(), cfg.gpu_variant, cfg.gpu_block_size, &gpu.device.name, &gpu.library_hash);
    // The unfinished cells, keyed by everything that determines them.
    let mut rays: Option<RaySet> = None;
    let mut todo = Vec::new();
    for &kernel in kernels {
        for (ti, (_, cell, _)) in trees.iter().enumerate() {
            if rays.is_none() {
                rays = Some(gpu_rays(x)?);
            }
            let n = rays.as_ref().expect("made above").len();
            let key = row_key(cfg, scene, cell, n, kernel, "depth_first", &variant);
            if x.store.check::<crate::record::ResultRow>("row", &key).ok().flatten().is_none() {
                todo.push((kernel, ti, key));
            }
        }
    }
    let Some(rays) = rays.filter(|_| !todo.is_empty()) else {
        return Ok(0);
    };
    // The reference: the CPU scalar kernel's hits (closest hits and occlusion do not depend on
    // the tree, so one tree's serve for all).
    let reference = trace_scalar_parallel(&trees[todo[0].1].2, &rays, false).hits;
    let pb = bar(todo.len() as u64, format!("{} gpu", scene.name));
    for (kernel, ti, key) in &todo {
        let (_, cell, layout) = &trees[*ti];
        let params = GpuParams {
            mode: if *kernel == "gpu_scalar" { GpuMode::Scalar } else { GpuMode::Simd },
            variant: cfg.gpu_variant,
            query: rays.query(),
            warmup: cfg.timing.warmup as u32,
            repetitions: cfg.timing.reps as u32,
            block_size: cfg.gpu_block_size,
            counters: true,
        };
        let run = gpu
            .lib
            .trace(layout, &rays.rays, &params)
            .map_err(|e| format!("{kernel} on {} ({}): {e}", scene.name, cell.builder))?;
        let per_ray = 1e6 / rays.len().max(1) as f64;
        let samples: Vec<f64> = run.times_ms.iter().map(|ms| ms * per_ray).collect();
        let t = Timing::from_samples(&cell.builder, kernel, rays.len(), samples, true, false);
        let counters =
            run.counters.as_ref().ok_or_else(|| format!("{kernel}: the GPU library returned no counters"))?;
        let c = CounterSummary::of(counters);
        let lcv = bvhq_metrics::lcv::leaf_count_variability(&counters.iter().map(|c| c.leaves).collect::<Vec<_>>());
        ensure_distribution(cfg, x.store, scene, trees, *ti, sample, distribution)?;
        let dist = distribution[*ti].as_ref().expect("computed above");
        let at = Cell {
            cfg,
            spec: x.spec,
            scene,
            rot: x.rot,
            machine: x.machine,
            rays: &rays,
            ray_stride: x.ray_stride,
            tree: cell,
            dist,
        };
        let mut row = result_row(&at, "depth_first", kernel, &t, &c, lcv);
        row.ray_params = serde_json::to_string(&cfg.gpu_rays()).unwrap_or_default();
        row.simd_width = if *kernel == "gpu_simd" { 32 } else { 1 };
        let d = &gpu.device;
        row.gpu = GpuRecord {
            gpu_name: Some(d.name.clone()),
            gpu_emulation: Some(d.is_emulation),
            gpu_compute_capability: Some(d.compute_capability.clone()),
            gpu_clock_mhz: Some(d.clock_mhz),
            gpu_memory_clock_mhz: Some(d.memory_clock_mhz),
            gpu_driver: Some(d.driver_version),
            gpu_runtime: Some(d.runtime_version),
            gpu_library_hash: Some(gpu.library_hash.clone()),
            gpu_variant: serde_json::to_value(cfg.gpu_variant).ok().and_then(|v| v.as_str().map(String::from)),
            gpu_block_size: run.stats.as_ref().map(|s| s.block_size),
            gpu_grid_size: run.stats.as_ref().map(|s| s.grid_size),
            gpu_active_lanes: run.stats.as_ref().map(|s| s.active_lane_fraction()),
            gpu_hit_differences: Some(hit_differences(rays.query(), &run.hits, &reference)),
        };
        x.store.put("row", key, &row).map_err(|e| e.to_string())?;
        abort_hook();
        pb.inc(1);
    }
    pb.finish_and_clear();
    Ok(todo.len())
}
