//! `bvhq gpu info` and `bvhq gpu trace`: the CUDA kernels of `bvhq_trace::gpu` (Aila & Laine,
//! HPG 2009) on a tree and ray file, with hits written in the `.hits` format and compared ray
//! by ray with a CPU hit file, so that the GPU can be checked against `bvhq trace --hits`.
//!
//! The GPU library is optional: without it (or without a device) both commands say why and
//! exit with code 1.

use crate::cmd_build::write_output;
use crate::cmd_trace::{TraceInputs, Traced};
use crate::error::CliError;
use bvhq_trace::gpu::{GpuDevice, GpuLibrary, GpuMode, GpuParams, GpuVariant};
use bvhq_trace::hitfile::hit_differences;
use bvhq_trace::{CounterSummary, Timing, TraceLayout};
use clap::{Args, Subcommand};
use std::path::PathBuf;

#[derive(Subcommand)]
pub enum GpuCommand {
    /// Print the GPU the library finds (name, compute capability, clocks, driver).
    Info(GpuLibArgs),
    /// Trace a ray file through a tree on the GPU: ns/ray, Grays/s, counters, active lanes.
    Trace(Box<GpuTraceArgs>),
}

#[derive(Args)]
pub struct GpuLibArgs {
    /// The GPU library (default: $BVHQ_GPU_LIB, else libbvhq_gpu.so beside this program).
    #[arg(long, value_name = "FILE")]
    pub gpu_lib: Option<PathBuf>,
}

#[derive(Args)]
pub struct GpuTraceArgs {
    #[command(flatten)]
    pub input: TraceInputs,
    /// simd (every lane of a warp traces), scalar (31 of 32 lanes exit at launch, as in the
    /// paper) or both.
    #[arg(long, default_value = "both")]
    pub mode: String,
    /// speculative (default) or while_while.
    #[arg(long, default_value = "speculative")]
    pub variant: String,
    /// Timed launches (median reported).
    #[arg(long, default_value_t = 10)]
    pub reps: u32,
    /// Untimed launches first.
    #[arg(long, default_value_t = 2)]
    pub warmup: u32,
    /// Threads per block (a multiple of 32; 0: the library's default).
    #[arg(long, default_value_t = 0)]
    pub block_size: u32,
    /// Write t and triangle id per ray (the first mode's hits).
    #[arg(long)]
    pub hits: Option<PathBuf>,
    /// Compare every ray's hit with this hit file (`bvhq trace --hits` on the CPU): closest
    /// hits must be identical, any hits must agree on occlusion; a difference exits 1.
    #[arg(long, value_name = "FILE.hits")]
    pub check_hits: Option<PathBuf>,
    /// Write every number as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
    #[command(flatten)]
    pub lib: GpuLibArgs,
}

pub fn run(c: GpuCommand) -> Result<(), CliError> {
    match c {
        GpuCommand::Info(a) => info(a),
        GpuCommand::Trace(a) => trace(*a),
    }
}

/// The library and its device, or why there is none (exit 1).
fn open(a: &GpuLibArgs) -> Result<(GpuLibrary, GpuDevice), CliError> {
    let lib = match &a.gpu_lib {
        Some(p) => GpuLibrary::load(p),
        None => GpuLibrary::find(),
    }
    .map_err(|e| CliError::other(format!("no GPU: {e}")))?;
    let device = lib.device().map_err(|e| CliError::other(format!("no GPU: {}: {e}", lib.path().display())))?;
    Ok((lib, device))
}

fn describe(lib: &GpuLibrary, d: &GpuDevice) -> String {
    format!(
        "{}{} (compute {}, {} SMs, {:.0} MHz, memory {:.0} MHz, {:.1} GiB; driver {}, runtime {}), library {}",
        d.name,
        if d.is_emulation { " [host emulation: correctness only, times are a CPU's]" } else { "" },
        d.compute_capability,
        d.multiprocessors,
        d.clock_mhz,
        d.memory_clock_mhz,
        d.global_memory_bytes as f64 / (1u64 << 30) as f64,
        d.driver_version,
        d.runtime_version,
        lib.path().display()
    )
}

fn info(a: GpuLibArgs) -> Result<(), CliError> {
    let (lib, d) = open(&a)?;
    println!("{}", describe(&lib, &d));
    Ok(())
}

fn trace(a: GpuTraceArgs) -> Result<(), CliError> {
    let modes = match a.mode.as_str() {
        "simd" => vec![GpuMode::Simd],
        "scalar" => vec![GpuMode::Scalar],
        "both" => vec![GpuMode::Simd, GpuMode::Scalar],
        m => return Err(CliError::usage(format!("--mode {m}: expected simd, scalar or both"))),
    };
    let variant: GpuVariant = serde_json::from_value(serde_json::json!(a.variant))
        .map_err(|_| CliError::usage(format!("--variant {}: expected speculative or while_while", a.variant)))?;
    if !(1..=1000).contains(&a.reps) || a.warmup > 100 {
        return Err(CliError::usage("--reps must be in 1..=1000 and --warmup in 0..=100"));
    }
    if !a.block_size.is_multiple_of(32) || a.block_size > 1024 {
        return Err(CliError::usage(format!(
            "--block-size {}: must be 0 (the default) or a multiple of 32 up to 1024",
            a.block_size
        )));
    }
    let check: Vec<PathBuf> = a.check_hits.iter().cloned().collect();
    let Traced { bvh, scene, rays } = a.input.load(&[&a.hits, &a.json], &check)?;
    // The reference hits, read and checked before the GPU is touched.
    let reference = match &a.check_hits {
        None => None,
        Some(p) => {
            let file = p.display().to_string();
            let bytes = std::fs::read(p).map_err(|e| CliError::usage(format!("{file}: cannot read: {e}")))?;
            let (header, hits) = bvhq_trace::hitfile::from_bytes(&bytes, &file)?;
            if header["scene_hash"] != rays.header.scene_hash.as_str() || hits.len() != rays.len() {
                return Err(CliError::usage(format!(
                    "{file}: hits of {} rays of scene {}, but {} holds {} rays of scene {}",
                    hits.len(),
                    header["scene_hash"],
                    a.input.rays.display(),
                    rays.len(),
                    rays.header.scene_hash
                )));
            }
            Some(hits)
        }
    };
    let layout = TraceLayout::from_bvh(&bvh, &scene)?;
    let (lib, device) = open(&a.lib)?;
    println!("gpu    {}", describe(&lib, &device));
    println!(
        "tree   {} ({}, {} nodes), rays {} ({} {} rays)",
        a.input.tree.display(),
        bvh.info.builder,
        bvh.nodes.len(),
        a.input.rays.display(),
        rays.len(),
        rays.header.kind.name()
    );
    let mut runs = Vec::new();
    let mut first_hits = None;
    let mut differing = 0u64;
    for mode in modes {
        let params = GpuParams {
            mode,
            variant,
            query: rays.query(),
            warmup: a.warmup,
            repetitions: a.reps,
            block_size: a.block_size,
            counters: true,
        };
        let run = lib.trace(&layout, &rays.rays, &params).map_err(|e| CliError::other(e.to_string()))?;
        let name = format!("gpu_{}", if mode == GpuMode::Simd { "simd" } else { "scalar" });
        let per_ray = 1e6 / rays.len() as f64;
        let t = Timing::from_samples(
            &bvh.info.builder,
            &name,
            rays.len(),
            run.times_ms.iter().map(|ms| ms * per_ray).collect(),
            true,
            false,
        );
        let counters = run.counters.as_deref().map(CounterSummary::of);
        let lanes = run.stats.as_ref().map(|s| s.active_lane_fraction());
        println!(
            "{name:<12} {:>9.3} ns/ray  {:>8.3} Grays/s  (IQR {:.3}–{:.3}, {} launches){}{}",
            t.median_ns_per_ray,
            t.mrays_per_s() / 1e3,
            t.q1_ns_per_ray,
            t.q3_ns_per_ray,
            t.samples_ns_per_ray.len(),
            counters
                .as_ref()
                .map(|c| format!(
                    "; inner {:.2}, leaves {:.2}, triangles {:.2}",
                    c.inner.mean, c.leaves.mean, c.tris.mean
                ))
                .unwrap_or_default(),
            lanes.map(|l| format!("; active lanes {:.1}%", 100.0 * l)).unwrap_or_default()
        );
        let diff = reference.as_ref().map(|r| hit_differences(rays.query(), &run.hits, r));
        if let Some(d) = diff {
            println!(
                "{name:<12} hits against {}: {d} of {} rays differ",
                a.check_hits.as_ref().unwrap().display(),
                rays.len()
            );
            differing = differing.max(d);
        }
        runs.push(serde_json::json!({"kernel": name, "timing": t, "counters": counters, "stats": run.stats,
            "hit_differences": diff}));
        first_hits.get_or_insert(run.hits);
    }
    if let Some(h) = &a.hits {
        let extra = serde_json::json!({"rays_file": a.input.rays.display().to_string(), "tree": a.input.tree.display().to_string(),
            "kernel": runs[0]["kernel"], "gpu": device.name});
        write_output(h, &bvhq_trace::hitfile::to_bytes(&rays, first_hits.as_deref().unwrap_or(&[]), extra))?;
    }
    if let Some(j) = &a.json {
        let report = serde_json::json!({"tree": a.input.tree.display().to_string(), "builder": bvh.info.builder,
            "rays_file": a.input.rays.display().to_string(), "rays": rays.len(), "ray_kind": rays.header.kind,
            "variant": variant, "gpu": device, "library": lib.path(), "runs": runs});
        write_output(j, serde_json::to_string_pretty(&report).unwrap().as_bytes())?;
    }
    if differing > 0 {
        return Err(CliError::other(format!("{differing} rays' GPU hits differ from the CPU hit file")));
    }
    Ok(())
}
