//! `bvhq rays`, `bvhq trace`, `bvhq bench-trace`: ray files, measured ns/ray with counters,
//! SIMD utilisation and LCV, and interleaved comparisons of several trees.
//!
//! Trees are checked in full before tracing ([`load_tree`]); no output may be one of the
//! command's inputs (tree, rays, scene) or another output of the same run, and every output
//! error names its path (exit 2).

use crate::cmd_build::{load_tree, refuse_overwrite, scene_files, write_output};
use crate::error::CliError;
use bvhq_trace::simd::WIDTHS;
use bvhq_trace::{
    machine_info, measure_interleaved, trace_scalar, trace_simd_with, CounterSummary, Isa, Kernel, OriginOffset,
    RayKind, RayParams, RaySet, SimdVariant, Timing, TimingParams, TraceLayout, TraceResult,
};
use clap::Args;
use std::path::{Path, PathBuf};

#[derive(Args)]
pub struct RaysArgs {
    /// A scene file or `zoo:KIND[:BUDGET[:SEED]]`.
    pub scene: String,
    /// primary, diffuse, shadow or ao.
    #[arg(long, default_value = "diffuse")]
    pub kind: String,
    /// `all` or a comma list of viewpoint names.
    #[arg(long, default_value = "all")]
    pub viewpoints: String,
    /// Resolution WxH per viewpoint.
    #[arg(long, default_value = "256x192")]
    pub res: String,
    /// Secondary rays per pixel (diffuse, ao).
    #[arg(long, default_value_t = 8)]
    pub spp: u32,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Origin offset: `normal` (Wächter & Binder) or `pullback:FRACTION` of the scene diagonal.
    #[arg(long, default_value = "normal")]
    pub offset: String,
    /// Point light `x,y,z` for shadow rays (default: bounds centre + diagonal × up).
    #[arg(long)]
    pub light: Option<String>,
    /// AO ray length as a fraction of the scene diagonal.
    #[arg(long, default_value_t = 0.1)]
    pub ao_length: f32,
    /// Builder for the tree that finds primary hits (a registered name; the rays do not depend
    /// on it).
    #[arg(long, default_value = "sweep_sah")]
    pub builder: String,
    #[arg(long)]
    pub out: PathBuf,
}

/// The inputs of a command that traces one tree: the tree file, a ray file for its scene, and
/// the scene.
#[derive(Args)]
pub struct TraceInputs {
    pub tree: PathBuf,
    #[arg(long)]
    pub rays: PathBuf,
    /// The scene (default: the source recorded in the tree file).
    #[arg(long)]
    pub scene: Option<String>,
}

/// A tree checked against its scene, and its rays.
pub struct Traced {
    pub bvh: bvhq_core::Bvh,
    pub scene: bvhq_core::Scene,
    pub rays: RaySet,
}

impl TraceInputs {
    /// Loads the tree (checked in full against its scene) and the rays, after checking that no
    /// output is one of the inputs (`others`: further input files of the command).
    pub fn load(&self, outputs: &[&Option<PathBuf>], others: &[PathBuf]) -> Result<Traced, CliError> {
        let loaded = load_tree(&self.tree, &self.scene, true)?;
        let mut inputs = loaded.input_files(&self.tree);
        inputs.push(self.rays.clone());
        inputs.extend(others.iter().cloned());
        check_outputs(outputs, &inputs)?;
        let rays = load_rays(&self.rays, &loaded.scene)?;
        Ok(Traced { bvh: loaded.bvh, scene: loaded.scene, rays })
    }
}

#[derive(Args)]
pub struct TraceArgs {
    #[command(flatten)]
    pub input: TraceInputs,
    /// scalar, simd or both.
    #[arg(long, default_value = "both")]
    pub kernel: String,
    #[command(flatten)]
    pub simd: SimdArgs,
    #[command(flatten)]
    pub timing: TimingArgs,
    /// Also time the multi-threaded throughput mode (rayon over ray blocks; set --threads).
    #[arg(long)]
    pub throughput: bool,
    /// Write t and triangle id per ray (closest-hit scalar results).
    #[arg(long)]
    pub hits: Option<PathBuf>,
    /// Write every number as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Also trace the tree collapsed to this width (4 or 8) with the wide kernel; 2 (the
    /// default) traces the binary tree only. (`--width` is the SIMD packet width here.)
    #[arg(long = "tree-width", default_value_t = 2)]
    pub tree_width: u32,
    #[command(flatten)]
    pub collapse: crate::cmd_build::WideCollapseArgs,
}

#[derive(Args)]
pub struct BenchTraceArgs {
    /// Tree files to compare (all of one scene).
    #[arg(required = true)]
    pub trees: Vec<PathBuf>,
    #[arg(long)]
    pub rays: PathBuf,
    #[arg(long)]
    pub scene: Option<String>,
    /// scalar, simd or both.
    #[arg(long, default_value = "scalar")]
    pub kernel: String,
    #[command(flatten)]
    pub simd: SimdArgs,
    #[command(flatten)]
    pub timing: TimingArgs,
    #[arg(long)]
    pub json: Option<PathBuf>,
}

#[derive(Args)]
pub struct SimdArgs {
    /// SIMD packet width: 8, 16 or 32.
    #[arg(long, default_value_t = 32)]
    pub width: usize,
    /// while_while, speculative or both.
    #[arg(long, default_value = "while_while")]
    pub variant: String,
    /// portable, avx2, avx512 (default: the best this CPU runs).
    #[arg(long)]
    pub isa: Option<String>,
}

#[derive(Args)]
pub struct TimingArgs {
    /// Measured runs per tree (median and spread reported).
    #[arg(long, default_value_t = 10)]
    pub reps: usize,
    #[arg(long, default_value_t = 2)]
    pub warmup: usize,
    /// Do not pin the timing thread to a CPU.
    #[arg(long)]
    pub no_pin: bool,
}

impl TimingArgs {
    fn params(&self) -> Result<TimingParams, CliError> {
        if !(1..=1000).contains(&self.reps) || self.warmup > 100 {
            return Err(CliError::usage("--reps must be in 1..=1000 and --warmup in 0..=100"));
        }
        Ok(TimingParams { warmup: self.warmup, reps: self.reps, pin: !self.no_pin, ..TimingParams::default() })
    }
}

fn parse_res(s: &str) -> Result<(u32, u32), CliError> {
    let bad = || CliError::usage(format!("--res {s}: expected WxH, e.g. 256x192"));
    let (w, h) = s.split_once(['x', 'X']).ok_or_else(bad)?;
    Ok((w.trim().parse().map_err(|_| bad())?, h.trim().parse().map_err(|_| bad())?))
}

fn parse_offset(s: &str) -> Result<OriginOffset, CliError> {
    if s == "normal" {
        return Ok(OriginOffset::Normal);
    }
    if let Some(f) = s.strip_prefix("pullback:") {
        if let Ok(fraction) = f.parse::<f32>() {
            return Ok(OriginOffset::PullBack { fraction });
        }
    }
    Err(CliError::usage(format!("--offset {s}: expected normal or pullback:FRACTION")))
}

pub fn rays(a: RaysArgs) -> Result<(), CliError> {
    let kind = RayKind::parse(&a.kind)
        .ok_or_else(|| CliError::usage(format!("--kind {}: expected primary, diffuse, shadow or ao", a.kind)))?;
    let (width, height) = parse_res(&a.res)?;
    let light = match &a.light {
        None => None,
        Some(s) => {
            let v: Vec<f32> = s
                .split(',')
                .map(|x| x.trim().parse::<f32>())
                .collect::<Result<_, _>>()
                .map_err(|_| CliError::usage(format!("--light {s}: expected x,y,z")))?;
            if v.len() != 3 {
                return Err(CliError::usage(format!("--light {s}: expected x,y,z")));
            }
            Some([v[0], v[1], v[2]])
        }
    };
    let viewpoints = if a.viewpoints == "all" {
        Vec::new()
    } else {
        a.viewpoints.split(',').map(|s| s.trim().to_string()).filter(|s| !s.is_empty()).collect()
    };
    let params = RayParams {
        kind,
        viewpoints,
        width,
        height,
        spp: a.spp,
        seed: a.seed,
        offset: parse_offset(&a.offset)?,
        light,
        ao_fraction: a.ao_length,
    };
    params.check().map_err(CliError::usage)?;
    let builder = bvhq_build::make_builder(&a.builder, &[])?;
    refuse_overwrite(&a.out, &scene_files(&a.scene))?;
    let scene = bvhq_scenes::open_scene(&a.scene)?;
    // Any valid tree gives the same rays (ties go to the smallest triangle id).
    let bvh = builder.build(&scene)?;
    let set = RaySet::generate(&scene, &bvh, &params)?;
    write_output(&a.out, &set.to_bytes())?;
    println!(
        "{}: {} {} rays from {} viewpoints ({} of {} primary rays hit), scene {} ({})",
        a.out.display(),
        set.len(),
        kind.name(),
        set.header.viewpoints.len(),
        set.header.primary_hits,
        set.header.viewpoints.len() as u64 * width as u64 * height as u64,
        scene.name,
        scene.hash()
    );
    Ok(())
}

fn variants(s: &str) -> Result<Vec<SimdVariant>, CliError> {
    if s == "both" {
        return Ok(vec![SimdVariant::WhileWhile, SimdVariant::Speculative]);
    }
    SimdVariant::parse(s)
        .map(|v| vec![v])
        .ok_or_else(|| CliError::usage(format!("--variant {s}: expected while_while, speculative or both")))
}

fn isa(s: &Option<String>) -> Result<Isa, CliError> {
    let avail = Isa::available();
    match s {
        None => Ok(Isa::best()),
        Some(name) => avail.iter().copied().find(|i| i.name() == name).ok_or_else(|| {
            let names: Vec<&str> = avail.iter().map(|i| i.name()).collect();
            CliError::usage(format!("--isa {name}: this CPU runs {}", names.join(", ")))
        }),
    }
}

/// The kernels asked for: scalar and/or SIMD variants.
fn kernels(kernel: &str, simd: &SimdArgs) -> Result<Vec<Kernel>, CliError> {
    if !WIDTHS.contains(&simd.width) {
        return Err(CliError::usage(format!("--width {}: must be 8, 16 or 32", simd.width)));
    }
    let isa = isa(&simd.isa)?;
    let simds = || -> Result<Vec<Kernel>, CliError> {
        Ok(variants(&simd.variant)?
            .into_iter()
            .map(|variant| Kernel::Simd { width: simd.width, variant, isa })
            .collect())
    };
    match kernel {
        "scalar" => Ok(vec![Kernel::Scalar]),
        "simd" => simds(),
        "both" => Ok([vec![Kernel::Scalar], simds()?].concat()),
        k => Err(CliError::usage(format!("--kernel {k}: expected scalar, simd or both"))),
    }
}

fn load_rays(path: &Path, scene: &bvhq_core::Scene) -> Result<RaySet, CliError> {
    let rays = RaySet::read(path)?;
    rays.check_scene(scene, &path.display().to_string())?;
    if rays.is_empty() {
        return Err(CliError::usage(format!("{}: the ray file holds no rays", path.display())));
    }
    Ok(rays)
}

fn print_timing(label: &str, t: &Timing) {
    println!(
        "{label:<28} {:>9.1} ns/ray  {:>7.3} Mrays/s  (IQR {:.1}–{:.1}, min {:.1}, max {:.1}, {} runs{})",
        t.median_ns_per_ray,
        t.mrays_per_s(),
        t.q1_ns_per_ray,
        t.q3_ns_per_ray,
        t.min_ns_per_ray,
        t.max_ns_per_ray,
        t.samples_ns_per_ray.len(),
        if t.pinned { ", pinned" } else { "" }
    );
}

fn counters_json(r: &TraceResult) -> (CounterSummary, f64) {
    let c = r.counters.as_ref().expect("counted");
    let leaves: Vec<u32> = c.iter().map(|x| x.leaves).collect();
    (CounterSummary::of(c), bvhq_metrics::lcv::leaf_count_variability(&leaves))
}

pub fn trace(a: TraceArgs) -> Result<(), CliError> {
    let ks = kernels(&a.kernel, &a.simd)?;
    let tp = a.timing.params()?;
    let wide = a.collapse.params(a.tree_width, "--tree-width")?;
    let Traced { bvh, scene, rays } = a.input.load(&[&a.hits, &a.json], &[])?;
    let layout = TraceLayout::from_bvh(&bvh, &scene)?;
    let machine = machine_info();
    println!(
        "tree   {} ({}, {} nodes, {} refs), rays {} ({} {} rays)",
        a.input.tree.display(),
        bvh.info.builder,
        bvh.nodes.len(),
        bvh.refs.len(),
        a.input.rays.display(),
        rays.len(),
        rays.header.kind.name()
    );
    let mut report = serde_json::json!({
        "tree": a.input.tree.display().to_string(), "builder": bvh.info.builder, "rays_file": a.input.rays.display().to_string(),
        "rays": rays.len(), "ray_kind": rays.header.kind, "machine": machine, "timing_params": tp,
    });
    // Counters (from the counting instantiation; not timed).
    let counted = trace_scalar(&layout, &rays, true);
    let hit_count = counted.hits.iter().filter(|h| h.is_hit()).count();
    let (summary, lcv) = counters_json(&counted);
    println!(
        "counters  inner {:.2} ± {:.2}, leaves {:.2} ± {:.2} (LCV {:.3}), triangles {:.2} ± {:.2}; {} of {} rays hit",
        summary.inner.mean,
        summary.inner.sd,
        summary.leaves.mean,
        summary.leaves.sd,
        lcv,
        summary.tris.mean,
        summary.tris.sd,
        hit_count,
        rays.len()
    );
    report["counters"] = serde_json::json!(summary);
    report["lcv"] = serde_json::json!(lcv);
    report["hits"] = serde_json::json!(hit_count);
    let mut timings = Vec::new();
    let mut simd_stats = Vec::new();
    for k in &ks {
        if let Kernel::Simd { width, variant, isa } = *k {
            let (r, s) = trace_simd_with(&layout, &rays.rays, rays.query(), width, variant, isa, false);
            if rays.query() == bvhq_trace::Query::Closest && r.hits != counted.hits {
                return Err(CliError::other("internal error: SIMD and scalar hits differ"));
            }
            println!(
                "{:<28} utilisation inner {:.1}%, leaf {:.1}%; steps/packet inner {:.1}, leaf {:.1}",
                k.name(),
                100.0 * s.inner_utilisation(),
                100.0 * s.leaf_utilisation(),
                s.inner_steps as f64 / s.packets.max(1) as f64,
                s.leaf_steps as f64 / s.packets.max(1) as f64
            );
            simd_stats.push(serde_json::json!({"kernel": k.name(), "stats": s,
                "inner_utilisation": s.inner_utilisation(), "leaf_utilisation": s.leaf_utilisation()}));
        }
        let t = measure_interleaved(&[&layout], &rays, *k, &tp).remove(0);
        print_timing(&k.name(), &t);
        timings.push(t);
    }
    if a.throughput {
        let t = measure_interleaved(&[&layout], &rays, Kernel::ScalarParallel, &tp).remove(0);
        print_timing(&Kernel::ScalarParallel.name(), &t);
        timings.push(t);
    }
    if let Some(p) = &wide {
        let (w, secs) = crate::cmd_build::collapse_wide(&bvh, &scene, p)?;
        let wl = bvhq_trace::WideLayout::from_wide(&w, &scene)?;
        let wc = bvhq_trace::trace_wide(&wl, &rays, true);
        let (ws, wlcv) = counters_json(&wc);
        let differ = wc.hits.iter().zip(&counted.hits).filter(|(x, y)| x.is_hit() != y.is_hit()).count();
        println!(
            "wide      {}-wide {} collapse ({} nodes, {secs:.3} s): wide nodes {:.2} ± {:.2}, leaves {:.2} ± {:.2} \
             (LCV {:.3}), triangles {:.2} ± {:.2}; {differ} rays differ from the binary tree in hit/miss",
            p.width,
            p.kind.name(),
            w.nodes.len(),
            ws.inner.mean,
            ws.inner.sd,
            ws.leaves.mean,
            ws.leaves.sd,
            wlcv,
            ws.tris.mean,
            ws.tris.sd
        );
        let t = bvhq_trace::measure_interleaved_wide(&[&wl], &rays, Isa::best(), &tp).remove(0);
        print_timing(&t.kernel.clone(), &t);
        report["wide"] = serde_json::json!({"width": p.width, "collapse": w.collapse, "counters": ws, "lcv": wlcv,
            "hit_miss_differences": differ, "collapse_seconds": secs});
        timings.push(t);
    }
    println!(
        "machine   {} ({} CPUs, {}, features {})",
        machine.cpu,
        machine.logical_cpus,
        machine.simd_isa.name(),
        machine.features.join(" ")
    );
    report["timings"] = serde_json::json!(timings);
    report["simd"] = serde_json::json!(simd_stats);
    if let Some(h) = &a.hits {
        let extra = serde_json::json!({"rays_file": a.input.rays.display().to_string(), "tree": a.input.tree.display().to_string()});
        write_output(h, &bvhq_trace::hitfile::to_bytes(&rays, &counted.hits, extra))?;
    }
    if let Some(j) = &a.json {
        write_output(j, serde_json::to_string_pretty(&report).unwrap().as_bytes())?;
    }
    Ok(())
}

/// Refuses outputs that are inputs, or that name the same file twice.
fn check_outputs(outputs: &[&Option<PathBuf>], inputs: &[PathBuf]) -> Result<(), CliError> {
    let outs: Vec<&PathBuf> = outputs.iter().filter_map(|o| o.as_ref()).collect();
    for (i, o) in outs.iter().enumerate() {
        refuse_overwrite(o, inputs)?;
        for other in &outs[..i] {
            if bvhq_core::output::same_file(o, other) && std::fs::metadata(o).map(|m| m.is_file()).unwrap_or(true) {
                return Err(CliError::usage(format!(
                    "{}: named for two outputs (also as {})",
                    o.display(),
                    other.display()
                )));
            }
        }
    }
    Ok(())
}

pub fn bench_trace(a: BenchTraceArgs) -> Result<(), CliError> {
    let ks = kernels(&a.kernel, &a.simd)?;
    let tp = a.timing.params()?;
    let mut loaded = Vec::new();
    let mut inputs = vec![a.rays.clone()];
    for t in &a.trees {
        let l = load_tree(t, &a.scene, true)?;
        inputs.extend(l.input_files(t));
        loaded.push((l.bvh, l.scene));
    }
    check_outputs(&[&a.json], &inputs)?;
    let scene = &loaded[0].1;
    for (t, (_, s)) in a.trees.iter().zip(&loaded) {
        if s.hash() != scene.hash() {
            return Err(CliError::usage(format!(
                "{}: built for another scene than {}",
                t.display(),
                a.trees[0].display()
            )));
        }
    }
    let rays = load_rays(&a.rays, scene)?;
    let layouts: Vec<TraceLayout> =
        loaded.iter().map(|(b, s)| TraceLayout::from_bvh(b, s)).collect::<Result<_, _>>()?;
    let refs: Vec<&TraceLayout> = layouts.iter().collect();
    let mut rows = Vec::new();
    for k in &ks {
        println!(
            "{} on {} {} rays (interleaved, {} runs each):",
            k.name(),
            rays.len(),
            rays.header.kind.name(),
            tp.reps
        );
        let ts = measure_interleaved(&refs, &rays, *k, &tp);
        for ((t, path), layout) in ts.iter().zip(&a.trees).zip(&layouts) {
            let c = trace_scalar(layout, &rays, true);
            let (summary, lcv) = counters_json(&c);
            print_timing(&format!("  {}", path.display()), t);
            println!(
                "{:<28} inner {:.2}, leaves {:.2}, triangles {:.2}, LCV {:.3}",
                "", summary.inner.mean, summary.leaves.mean, summary.tris.mean, lcv
            );
            rows.push(
                serde_json::json!({"tree": path.display().to_string(), "timing": t, "counters": summary, "lcv": lcv}),
            );
        }
    }
    if let Some(j) = &a.json {
        let report =
            serde_json::json!({"rays_file": a.rays.display().to_string(), "machine": machine_info(), "results": rows});
        write_output(j, serde_json::to_string_pretty(&report).unwrap().as_bytes())?;
    }
    Ok(())
}
