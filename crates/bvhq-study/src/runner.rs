//! The study runner: for each scene (and its rotated copy), each builder, each kernel —
//! build, validate, compute SAH and EPO, generate one shared ray set, trace it, measure
//! ns/ray with interleaved timing — storing every finished cell at once (see [`crate::store`]).
//!
//! Order of work per scene: rays (one set shared by every tree), then every tree (built or
//! loaded from the store), then the timing of every unfinished (builder, kernel, layout) cell,
//! interleaved across trees so that drift of a shared machine hits all alike, then the
//! Figure 2 images. Kernels: `scalar`, `simd` and `throughput` ([`KERNELS`]); the counters of
//! every row come from the scalar kernel, which the throughput kernel equals ray by ray. With
//! `timing.target_ci` > 0 the repetitions adapt until each median's bootstrap interval is
//! within the requested width or `max_reps` is reached; every row records its interval and whether it
//! converged. A re-run measures only the cells that are missing: their times then come
//! from a later moment than the stored ones, which the report's spread column makes visible.
//! Every key holds the build identity ([`crate::identity`]): after a change of code a re-run
//! into the same folder measures every cell again; the report of a run shows the rows of its
//! own build only.
//!
//! Every parameter, builder, kernel, scene and viewpoint is checked before the output folder
//! is made ([`check_study`]).
//!
//! Trees made elsewhere (`bvhq import`, Python's `Tree.save`, `bvhq build` with other
//! parameters) are measured beside the builders ([`run_study_with_trees`], [`UserTree`]): each
//! on the scene it was built for, found by its hash among the study's scenes, in rows named
//! `file:STEM` whose cells are keyed by the tree file's content hash, so a changed file is
//! measured again. They cannot be rebuilt for the rotated scenes (§4.4), so they enter the
//! unrotated study only.

use crate::gpu_cells::{gpu_cells, is_gpu_kernel, open_gpu, GpuScene, StudyGpu, GPU_KERNELS};
use crate::layout_test::permuted_layout;
use crate::ray_distribution::{ray_distribution_cell, RayDistributionCell};
use crate::record::{GpuRecord, ResultRow, WideRecord};
use crate::store::{key_of, Store};
use bvhq_build::wide::{collapse, CollapseKind, CollapseParams};
use bvhq_core::{treefile, Bvh, Scene};
use bvhq_metrics::wide::{wide_tree_metrics, WideMetrics};
use bvhq_metrics::{tree_metrics, CostModel, TreeMetrics};
use bvhq_trace::gpu::GpuVariant;
use bvhq_trace::{
    measure_interleaved, measure_interleaved_wide, trace_scalar, trace_simd, trace_wide_with, CounterSummary, Isa,
    Kernel, RayParams, RaySet, SimdVariant, Timing, TimingParams, TraceLayout, WideLayout,
};
use indicatif::{ProgressBar, ProgressStyle};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::time::Instant;

/// Everything that defines a study. Written into `config.json` and, through the cell keys
/// and row fields, into every result.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct StudyConfig {
    /// Scene files or zoo specs (`zoo:KIND:BUDGET:SEED`).
    pub scenes: Vec<String>,
    pub builders: Vec<String>,
    /// `scalar`, `simd`, `throughput` (any of them; see [`KERNELS`]).
    pub kernels: Vec<String>,
    /// Viewpoint names to use (empty = all).
    pub viewpoints: Vec<String>,
    pub rays: RayParams,
    pub simd_width: usize,
    pub timing: TimingParams,
    /// Run the rotated study (§4.4).
    pub rotated: bool,
    /// Kernels measured on the rotated scenes (empty: all of `kernels`). The paper's §4.4
    /// reports the SIMD slow-down, so the default and quick presets rotate for SIMD only.
    #[serde(default)]
    pub rotated_kernels: Vec<String>,
    /// On the rotated scenes, trace every k-th ray of the generated set (1: all). Rotation
    /// can slow tracing down by 30× (thin axis-aligned parts become diagonal), so the default
    /// preset subsamples; the ratio rotated ÷ original compares two samples of one distribution.
    #[serde(default = "one")]
    pub rotated_ray_stride: u32,
    /// Run the node-layout test (§6).
    pub layout_test: bool,
    /// Seed of the node permutation of the layout test.
    pub layout_seed: u64,
    /// Resolution of the Figure 2 leaf-count images (0 = none).
    pub image_width: u32,
    pub image_height: u32,
    pub cost: CostModel,
    /// Builder used only to find primary hits when generating rays (the rays do not depend on it).
    pub ray_builder: String,
    /// `K/N`: run only the scenes whose index i has i mod N == K − 1.
    pub shard: Option<(usize, usize)>,
    /// The ray-distribution metrics (RSAH, REPO; [`crate::ray_distribution`]) use a separate
    /// sample of rays: `rays` with the seed plus this offset …
    #[serde(default = "metric_ray_seed_offset")]
    pub metric_ray_seed_offset: u64,
    /// … and width and height divided by this (2: a quarter of the rays).
    #[serde(default = "metric_ray_divisor")]
    pub metric_ray_divisor: u32,
    /// The preset the settings came from (`quick`, `default`, `full`, `real`; empty when
    /// none was named).
    #[serde(default)]
    pub preset: String,
    /// Tree widths: 2 (the builders' binary trees, always measured) and any of 4 and 8, each
    /// builder's tree collapsed by [`StudyConfig::wide_collapse`] and traced by the wide kernel
    /// (rows of kernel `wide4`, `wide8`; unrotated scenes, depth-first layout).
    #[serde(default = "binary_only")]
    pub widths: Vec<u32>,
    /// The collapse of the wide trees, with its default parameters
    /// ([`CollapseParams::new`]).
    #[serde(default = "default_collapse")]
    pub wide_collapse: CollapseKind,
    /// The traversal variant of the GPU kernels (`gpu_scalar`, `gpu_simd`): speculative
    /// while-while by default, the better of Aila & Laine's on their GPUs.
    #[serde(default)]
    pub gpu_variant: GpuVariant,
    /// Width and height per viewpoint of the GPU cells' ray set (the study's ray parameters
    /// otherwise): 1024×768 by default, the paper's, so that a launch fills the GPU.
    #[serde(default = "gpu_resolution")]
    pub gpu_resolution: [u32; 2],
    /// Threads per block of the GPU kernels (0: the library's default).
    #[serde(default)]
    pub gpu_block_size: u32,
    /// The GPU library (default: `$BVHQ_GPU_LIB`, else `libbvhq_gpu.so` beside the program).
    /// Not part of any key: its content hash is.
    #[serde(default)]
    pub gpu_library: Option<PathBuf>,
    pub out: PathBuf,
}

/// The paper's resolution per viewpoint, the default of [`StudyConfig::gpu_resolution`].
pub const GPU_RESOLUTION: [u32; 2] = [1024, 768];

fn gpu_resolution() -> [u32; 2] {
    GPU_RESOLUTION
}

fn binary_only() -> Vec<u32> {
    vec![2]
}

fn default_collapse() -> CollapseKind {
    CollapseKind::Dp
}

/// The kernel name of the rows of a wide tree of width `w`.
pub fn wide_kernel_name(w: u32) -> String {
    format!("wide{w}")
}

fn one() -> u32 {
    1
}

/// Default [`StudyConfig::metric_ray_seed_offset`].
pub const METRIC_RAY_SEED_OFFSET: u64 = 1000;
/// Default [`StudyConfig::metric_ray_divisor`].
pub const METRIC_RAY_DIVISOR: u32 = 2;

fn metric_ray_seed_offset() -> u64 {
    METRIC_RAY_SEED_OFFSET
}

fn metric_ray_divisor() -> u32 {
    METRIC_RAY_DIVISOR
}

impl StudyConfig {
    /// The generation parameters of the ray-distribution metrics' sample.
    pub fn metric_rays(&self) -> RayParams {
        crate::ray_distribution::metric_ray_params(&self.rays, self.metric_ray_seed_offset, self.metric_ray_divisor)
    }

    /// The generation parameters of the GPU cells' rays: the study's at
    /// [`StudyConfig::gpu_resolution`].
    pub fn gpu_rays(&self) -> RayParams {
        RayParams { width: self.gpu_resolution[0], height: self.gpu_resolution[1], ..self.rays.clone() }
    }
}

/// The kernels a study can measure: `scalar` (one ray at a time), `simd` (lockstep packets of
/// `simd_width` rays) and `throughput` (one thread tracing [`THROUGHPUT_RAYS_IN_FLIGHT`] rays
/// interleaved, hiding memory latency; it equals the scalar kernel ray by ray, so its counters
/// are the scalar kernel's). The GPU kernels are [`GPU_KERNELS`].
pub const KERNELS: [&str; 3] = ["scalar", "simd", "throughput"];

/// True for the kernels whose models take LCV (the paper's SIMD kernels: `simd`, `gpu_simd`).
pub fn is_simd_kernel(kernel: &str) -> bool {
    kernel == "simd" || kernel == "gpu_simd"
}

/// Rays in flight of the study's throughput kernel.
pub const THROUGHPUT_RAYS_IN_FLIGHT: usize = 4;

/// Rays one thread traces interleaved with `kernel` (the row's `rays_in_flight`).
pub fn rays_in_flight(kernel: &str) -> u32 {
    if kernel == "throughput" {
        THROUGHPUT_RAYS_IN_FLIGHT as u32
    } else {
        1
    }
}

/// What was stored for one built tree.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TreeCell {
    pub builder: String,
    pub params: serde_json::Value,
    pub build_seconds: f64,
    /// The builder returned its start tree because its optimised tree was worse.
    #[serde(default)]
    pub kept_start_tree: bool,
    pub metrics: TreeMetrics,
    pub epo: f64,
    pub epo_inner: f64,
    pub epo_leaf: f64,
    pub eq2: f64,
}

/// The scenes this shard runs, in order.
pub fn shard_scenes(cfg: &StudyConfig) -> Vec<String> {
    match cfg.shard {
        None => cfg.scenes.clone(),
        Some((k, n)) => cfg.scenes.iter().enumerate().filter(|(i, _)| i % n == k - 1).map(|(_, s)| s.clone()).collect(),
    }
}

pub(crate) fn bar(len: u64, msg: String) -> ProgressBar {
    let pb = ProgressBar::new(len);
    pb.set_style(
        ProgressStyle::with_template("{msg:32} [{bar:30}] {pos}/{len} {elapsed_precise} eta {eta}")
            .unwrap()
            .progress_chars("=> "),
    );
    pb.set_message(msg);
    pb
}

fn machine() -> String {
    let m = bvhq_trace::machine_info();
    serde_json::to_string(&m).unwrap_or_default()
}

/// Why a study could not run: bad input or parameters (a scene that does not open, an
/// unknown builder, kernel or viewpoint, an empty list, an output folder that cannot be
/// made), found before anything is written; or a failure while running.
#[derive(Debug)]
pub enum StudyError {
    Input(String),
    Run(String),
}

impl std::fmt::Display for StudyError {
    fn fmt(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        match self {
            StudyError::Input(m) | StudyError::Run(m) => f.write_str(m),
        }
    }
}

/// What a study run leaves: the rows of this build in the store (this run's and earlier runs'
/// of the same build identity), how many stored rows come from other builds (left out), and
/// the row files that could not be read.
#[derive(Debug)]
pub struct StudyRun {
    pub rows: Vec<ResultRow>,
    pub other_build_rows: usize,
    pub unreadable: Vec<crate::store::Unreadable>,
}

/// Checks every parameter and opens every scene of this shard (and its viewpoints) before
/// anything is written, so that bad input ends the study at once with a message naming it.
pub fn check_study(cfg: &StudyConfig) -> Result<(), String> {
    if cfg.scenes.is_empty() {
        return Err("no scene given".into());
    }
    if let Some((k, n)) = cfg.shard {
        if k == 0 || n == 0 || k > n {
            return Err(format!("shard {k}/{n}: expected K/N with 1 ≤ K ≤ N"));
        }
    }
    let scenes = shard_scenes(cfg);
    if scenes.is_empty() {
        return Err(format!(
            "shard {}/{} selects none of the {} scenes",
            cfg.shard.map(|s| s.0).unwrap_or(1),
            cfg.shard.map(|s| s.1).unwrap_or(1),
            cfg.scenes.len()
        ));
    }
    if cfg.builders.is_empty() {
        return Err("no builder given".into());
    }
    for b in cfg.builders.iter().chain([&cfg.ray_builder]) {
        bvhq_build::make_builder(b, &[]).map_err(|e| e.to_string())?;
    }
    let known = || KERNELS.iter().chain(&GPU_KERNELS).copied().collect::<Vec<_>>().join(", ");
    if cfg.kernels.is_empty() {
        return Err(format!("no kernel given ({})", known()));
    }
    for k in cfg.kernels.iter().chain(&cfg.rotated_kernels) {
        if !KERNELS.contains(&k.as_str()) && !is_gpu_kernel(k) {
            return Err(format!("unknown kernel '{k}' ({})", known()));
        }
    }
    let [gw, gh] = cfg.gpu_resolution;
    if !(1..=8192).contains(&gw) || !(1..=8192).contains(&gh) {
        return Err(format!("GPU resolution {gw}x{gh}: width and height must be 1 to 8192"));
    }
    if !cfg.gpu_block_size.is_multiple_of(32) || cfg.gpu_block_size > 1024 {
        return Err(format!(
            "GPU block size {}: must be 0 (the default) or a multiple of 32 up to 1024",
            cfg.gpu_block_size
        ));
    }
    let t = &cfg.timing;
    if !(t.target_ci.is_finite() && (0.0..1.0).contains(&t.target_ci)) {
        return Err(format!("target_ci {}: must be 0 (off) or a fraction in (0, 1)", t.target_ci));
    }
    if t.reps == 0 || t.reps > 1000 || t.max_reps > 10_000 || (t.target_ci > 0.0 && t.max_reps < t.reps) {
        return Err(format!(
            "timing: reps {} and max_reps {}: need 1 ≤ reps ≤ 1000, max_reps ≤ 10000 and, when adapting, max_reps ≥ reps",
            t.reps, t.max_reps
        ));
    }
    if !bvhq_trace::simd::WIDTHS.contains(&cfg.simd_width) {
        return Err(format!("SIMD width {}: must be one of {:?}", cfg.simd_width, bvhq_trace::simd::WIDTHS));
    }
    if !cfg.widths.contains(&2) || cfg.widths.iter().any(|w| !bvhq_core::wide::WIDTHS.contains(w)) {
        return Err(format!(
            "widths {:?}: each must be 2, 4 or 8, and 2 must be among them (the binary trees are measured too)",
            cfg.widths
        ));
    }
    cfg.rays.check()?;
    if cfg.metric_ray_divisor == 0 || cfg.metric_ray_divisor > 64 {
        return Err(format!("metric ray divisor {}: must be 1 to 64", cfg.metric_ray_divisor));
    }
    cfg.metric_rays().check()?;
    cfg.gpu_rays().check()?;
    for spec in &scenes {
        let scene = bvhq_scenes::open_scene(spec).map_err(|e| e.to_string())?;
        let scene = select_viewpoints(scene, &cfg.viewpoints).map_err(|e| format!("{spec}: {e}"))?;
        if scene.viewpoints.is_empty() {
            return Err(format!("{spec}: the scene has no viewpoint to generate rays from"));
        }
    }
    Ok(())
}

/// Runs the study: checks everything ([`check_study`]), then measures every cell of this
/// build that the store lacks. Returns the rows of this build in the store afterwards.
pub fn run_study(cfg: &StudyConfig) -> Result<StudyRun, StudyError> {
    run_study_with_trees(cfg, &[])
}

/// [`run_study`] with the tree files `tree_files` measured beside the builders, each on its
/// own scene ([`user_trees`] reads and checks them all before anything is written).
pub fn run_study_with_trees(cfg: &StudyConfig, tree_files: &[PathBuf]) -> Result<StudyRun, StudyError> {
    check_study(cfg).map_err(StudyError::Input)?;
    let user = user_trees(cfg, tree_files).map_err(StudyError::Input)?;
    let run = |e: String| StudyError::Run(e);
    let store = Store::open(&cfg.out)
        .map_err(|e| StudyError::Input(format!("{}: cannot make the study folder: {e}", cfg.out.display())))?;
    let id = crate::identity::current();
    let mut cfg_json = serde_json::to_value(cfg).map_err(|e| run(e.to_string()))?;
    cfg_json["build"] = serde_json::to_value(id).map_err(|e| run(e.to_string()))?;
    cfg_json["trees"] = user.iter().map(UserTree::record).collect();
    cfg_json["metric_rays"] = serde_json::to_value(cfg.metric_rays()).map_err(|e| run(e.to_string()))?;
    let cfg_bytes = serde_json::to_vec_pretty(&cfg_json).map_err(|e| run(e.to_string()))?;
    bvhq_core::output::write_file(&cfg.out.join("config.json"), &cfg_bytes)
        .map_err(|e| StudyError::Input(e.to_string()))?;
    let machine = machine();
    let gpu = match open_gpu(cfg) {
        Some(Ok(g)) => {
            eprintln!("bvhq study: GPU kernels on {} ({})", g.device.name, g.library_hash);
            Some(g)
        }
        Some(Err(why)) => {
            eprintln!("bvhq study: no GPU rows: {why}");
            None
        }
        None => None,
    };
    for spec in shard_scenes(cfg) {
        let t0 = Instant::now();
        let base = bvhq_scenes::open_scene(&spec).map_err(|e| run(e.to_string()))?;
        let base = select_viewpoints(base, &cfg.viewpoints).map_err(run)?;
        let mut variants = vec![(0.0f64, base.clone())];
        if cfg.rotated {
            variants.push((45.0, base.rotated(glam::Vec3::ONE, 45.0)));
        }
        let mut line = String::new();
        for (rot, scene) in &variants {
            let n = run_scene(cfg, &store, &spec, scene, *rot, &machine, &user, gpu.as_ref()).map_err(run)?;
            line.push_str(&format!("{} rot {rot}: {n} cells measured; ", scene.name));
        }
        eprintln!("{spec}: {line}{:.1} s", t0.elapsed().as_secs_f64());
    }
    let stored = store.rows().map_err(|e| run(e.to_string()))?;
    let (rows, other): (Vec<ResultRow>, Vec<ResultRow>) = stored.rows.into_iter().partition(|r| r.build_id == id.id);
    // Rows of an earlier content of a tree file measured now are superseded by the new ones.
    let rows = rows.into_iter().filter(|r| !user.iter().any(|u| u.supersedes(r))).collect();
    Ok(StudyRun { rows, other_build_rows: other.len(), unreadable: stored.unreadable })
}

/// Keeps the named viewpoints (all when `names` is empty); every name must be one of the
/// scene's viewpoints.
fn select_viewpoints(mut scene: Scene, names: &[String]) -> Result<Scene, String> {
    if names.is_empty() {
        return Ok(scene);
    }
    let have: Vec<&str> = scene.viewpoints.iter().map(|v| v.name.as_str()).collect();
    if let Some(missing) = names.iter().find(|n| !have.contains(&n.as_str())) {
        return Err(format!("{}: no viewpoint named '{missing}' (it has {have:?})", scene.name));
    }
    scene.viewpoints.retain(|v| names.contains(&v.name));
    Ok(scene)
}

/// Rays for a scene: loaded from the store or generated and stored.
fn scene_rays(cfg: &StudyConfig, store: &Store, scene: &Scene) -> Result<RaySet, String> {
    scene_rays_of(cfg, &cfg.rays, store, scene)
}

/// Rays of `params` for a scene: loaded from the store or generated and stored.
pub(crate) fn scene_rays_of(
    cfg: &StudyConfig,
    params: &RayParams,
    store: &Store,
    scene: &Scene,
) -> Result<RaySet, String> {
    let key = key_of(&(
        scene.hash(),
        params,
        scene.viewpoints.iter().map(|v| &v.name).collect::<Vec<_>>(),
        &cfg.ray_builder,
        &crate::identity::current().id,
    ));
    let path = store.rays_path(&key);
    if let Ok(r) = RaySet::read(&path) {
        if r.header.scene_hash == scene.hash() {
            return Ok(r);
        }
    }
    let builder = bvhq_build::make_builder(&cfg.ray_builder, &[]).map_err(|e| e.to_string())?;
    let bvh = builder.build(scene).map_err(|e| e.to_string())?;
    let rays = RaySet::generate(scene, &bvh, params).map_err(|e| e.to_string())?;
    rays.write(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    Ok(rays)
}

/// Builds (or loads) one tree and its metrics.
fn tree_cell(cfg: &StudyConfig, store: &Store, scene: &Scene, builder: &str) -> Result<(Bvh, TreeCell), String> {
    let b = bvhq_build::make_builder(builder, &[]).map_err(|e| e.to_string())?;
    let key = key_of(&(scene.hash(), builder, b.params(), &crate::identity::current().id, &cfg.cost));
    if let (Some(cell), Ok((bvh, _))) = (store.get::<TreeCell>("tree", &key), treefile::read(&store.tree_path(&key))) {
        return Ok((bvh, cell));
    }
    let t0 = Instant::now();
    let bvh = b.build(scene).map_err(|e| format!("{builder} on {}: {e}", scene.name))?;
    let build_seconds = t0.elapsed().as_secs_f64();
    bvh.validate(scene).map_err(|e| format!("{builder} produced an invalid tree on {}: {e}", scene.name))?;
    let metrics = tree_metrics(&bvh, scene, cfg.cost);
    let cell = TreeCell {
        builder: builder.to_string(),
        params: b.params(),
        build_seconds,
        kept_start_tree: bvh.info.kept_start_tree,
        epo: metrics.epo,
        epo_inner: metrics.epo_inner,
        epo_leaf: metrics.epo_leaf,
        eq2: metrics.eq2,
        metrics,
    };
    treefile::write(
        &store.tree_path(&key),
        &bvh,
        serde_json::json!({"scene_source": scene.source, "metrics": cell.metrics}),
    )
    .map_err(|e| e.to_string())?;
    store.put("tree", &key, &cell).map_err(|e| e.to_string())?;
    Ok((bvh, cell))
}

/// A tree file made elsewhere, read and checked against its scene by [`user_trees`].
#[derive(Clone, Debug)]
pub struct UserTree {
    /// The rows' builder name: `file:` and the file's stem.
    pub name: String,
    /// The tree file.
    pub path: PathBuf,
    /// blake3 of the whole file (32 hex digits): part of every cell key of this tree.
    pub file_hash: String,
    /// The tree, valid for the scene of hash `bvh.info.scene_hash`.
    pub bvh: Bvh,
    /// The tree file's extra record (`build_seconds`, when recorded, is used for the rows).
    pub extra: serde_json::Value,
}

/// The prefix of the builder name of a tree made elsewhere (`file:my_tree`).
pub const USER_TREE_PREFIX: &str = "file:";

impl UserTree {
    /// The parameters recorded in the rows (`builder_params`) and in every key: the file's
    /// content hash and the builder and parameters the tree file records.
    pub fn params(&self) -> serde_json::Value {
        serde_json::json!({"file_hash": self.file_hash, "builder": self.bvh.info.builder, "params": self.bvh.info.params})
    }

    /// True for a row of a tree of this name on this tree's scene but of another file content.
    fn supersedes(&self, row: &ResultRow) -> bool {
        let hash = || {
            serde_json::from_str::<serde_json::Value>(&row.builder_params).ok()?["file_hash"].as_str().map(String::from)
        };
        row.builder == self.name
            && row.scene_hash == self.bvh.info.scene_hash
            && hash().as_deref() != Some(&self.file_hash)
    }

    /// What `config.json` → `trees` records of it.
    fn record(&self) -> serde_json::Value {
        serde_json::json!({"name": self.name, "file": self.path, "file_hash": self.file_hash,
            "scene_name": self.bvh.info.scene_name, "scene_hash": self.bvh.info.scene_hash})
    }
}

/// Reads every tree file, checks it in full (the tree file reader, then `Bvh::validate`
/// against its scene) and finds its scene by hash among the study's scenes (this shard's
/// first; a tree of another shard's scene is left to that shard). A file that cannot be read,
/// an invalid tree, two files of one stem, or a tree whose scene is not in the study is an
/// error naming the file.
pub fn user_trees(cfg: &StudyConfig, files: &[PathBuf]) -> Result<Vec<UserTree>, String> {
    let mut out: Vec<UserTree> = Vec::new();
    if files.is_empty() {
        return Ok(out);
    }
    let shard = shard_scenes(cfg);
    // (spec, scene) of every scene opened so far; the other shards' only when needed
    let mut opened: Vec<(String, Scene)> = Vec::new();
    for spec in &shard {
        opened.push((spec.clone(), bvhq_scenes::open_scene(spec).map_err(|e| e.to_string())?));
    }
    let mut others_opened = false;
    for path in files {
        let file = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|e| format!("{file}: cannot read: {e}"))?;
        let (bvh, extra) = treefile::from_bytes(&bytes, &file).map_err(|e| e.to_string())?;
        let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or("").to_string();
        if stem.is_empty() {
            return Err(format!("{file}: a tree file needs a name (its stem names the rows)"));
        }
        let name = format!("{USER_TREE_PREFIX}{stem}");
        if let Some(twin) = out.iter().find(|u| u.name == name) {
            return Err(format!(
                "{file}: same name as {} (rows are named {name} by the file stem)",
                twin.path.display()
            ));
        }
        let find = |opened: &[(String, Scene)]| opened.iter().position(|(_, s)| s.hash() == bvh.info.scene_hash);
        let mut at = find(&opened);
        if at.is_none() && !others_opened {
            for spec in cfg.scenes.iter().filter(|s| !shard.contains(s)) {
                opened.push((spec.clone(), bvhq_scenes::open_scene(spec).map_err(|e| e.to_string())?));
            }
            others_opened = true;
            at = find(&opened);
        }
        let Some(at) = at else {
            return Err(format!(
                "{file}: built for scene {} (hash {}), which is not among the study's scenes ({})",
                bvh.info.scene_name,
                bvh.info.scene_hash,
                cfg.scenes.join(", ")
            ));
        };
        let (spec, scene) = &opened[at];
        bvh.validate(scene).map_err(|e| format!("{file}: invalid tree for {spec}: {e}"))?;
        let file_hash = blake3::hash(&bytes).to_hex()[..32].to_string();
        out.push(UserTree { name, path: path.clone(), file_hash, bvh, extra });
    }
    // a tree of another shard's scene is measured by that shard
    out.retain(|u| opened.iter().take(shard.len()).any(|(_, s)| s.hash() == u.bvh.info.scene_hash));
    Ok(out)
}

/// The tree cell of a tree made elsewhere: its metrics, stored under a key holding the file's
/// content hash (with a copy of the file in `trees/`), computed once per file content.
fn user_tree_cell(cfg: &StudyConfig, store: &Store, scene: &Scene, u: &UserTree) -> Result<TreeCell, String> {
    let params = u.params();
    let key = key_of(&(scene.hash(), &u.name, &params, &crate::identity::current().id, &cfg.cost));
    if let Some(cell) = store.get::<TreeCell>("tree", &key) {
        return Ok(cell);
    }
    let metrics = tree_metrics(&u.bvh, scene, cfg.cost);
    let cell = TreeCell {
        builder: u.name.clone(),
        params,
        build_seconds: u.extra["build_seconds"].as_f64().filter(|s| s.is_finite()).unwrap_or(0.0),
        kept_start_tree: u.bvh.info.kept_start_tree,
        epo: metrics.epo,
        epo_inner: metrics.epo_inner,
        epo_leaf: metrics.epo_leaf,
        eq2: metrics.eq2,
        metrics,
    };
    let copy = store.tree_path(&key);
    let bytes = std::fs::read(&u.path).map_err(|e| format!("{}: cannot read: {e}", u.path.display()))?;
    bvhq_core::output::write_file(&copy, &bytes).map_err(|e| format!("{}: {e}", copy.display()))?;
    store.put("tree", &key, &cell).map_err(|e| e.to_string())?;
    Ok(cell)
}

struct Job {
    kernel: String,
    layout: String,
    key: String,
    tree: usize,
}

#[allow(clippy::too_many_arguments)]
fn run_scene(
    cfg: &StudyConfig,
    store: &Store,
    spec: &str,
    scene: &Scene,
    rot: f64,
    machine: &str,
    user: &[UserTree],
    gpu: Option<&StudyGpu>,
) -> Result<usize, String> {
    let mut rays = scene_rays(cfg, store, scene)?;
    let ray_stride = if rot != 0.0 { cfg.rotated_ray_stride.max(1) } else { 1 };
    if ray_stride > 1 {
        rays.rays = rays.rays.iter().step_by(ray_stride as usize).copied().collect();
        rays.header.rays = rays.rays.len() as u64;
    }
    let pb = bar(cfg.builders.len() as u64, format!("{} build+metrics", scene.name));
    let mut trees = Vec::new();
    for b in &cfg.builders {
        pb.set_message(format!("{} {b}", scene.name));
        let (bvh, cell) = tree_cell(cfg, store, scene, b)?;
        let layout = TraceLayout::from_bvh(&bvh, scene).map_err(|e| e.to_string())?;
        trees.push((bvh, cell, layout));
        pb.inc(1);
    }
    pb.finish_and_clear();
    // Trees made elsewhere, on the scene they were built for; never on a rotated scene.
    for u in user.iter().filter(|u| rot == 0.0 && u.bvh.info.scene_hash == scene.hash()) {
        let cell = user_tree_cell(cfg, store, scene, u)?;
        let layout = TraceLayout::from_bvh(&u.bvh, scene).map_err(|e| format!("{}: {e}", u.path.display()))?;
        trees.push((u.bvh.clone(), cell, layout));
    }
    let mut layouts: Vec<(String, Vec<TraceLayout>)> =
        vec![("depth_first".into(), trees.iter().map(|t| t.2.clone()).collect())];
    if cfg.layout_test && rot == 0.0 {
        layouts.push(("permuted".into(), trees.iter().map(|t| permuted_layout(&t.2, cfg.layout_seed)).collect()));
    }
    // Every unfinished cell of this scene.
    let mut jobs = Vec::new();
    let kernels: Vec<&String> = if rot != 0.0 && !cfg.rotated_kernels.is_empty() {
        let k: Vec<&String> = cfg.kernels.iter().filter(|k| cfg.rotated_kernels.contains(k)).collect();
        if k.is_empty() {
            cfg.kernels.iter().collect()
        } else {
            k
        }
    } else {
        cfg.kernels.iter().collect()
    };
    let (gpu_kernels, kernels): (Vec<&String>, Vec<&String>) = kernels.into_iter().partition(|k| is_gpu_kernel(k));
    for (li, (lname, _)) in layouts.iter().enumerate() {
        for &kernel in &kernels {
            for (ti, (_, cell, _)) in trees.iter().enumerate() {
                let variant = (cfg.simd_width, rays_in_flight(kernel), cfg.layout_seed);
                let key = row_key(cfg, scene, cell, rays.len(), kernel, lname, &variant);
                let stored = match store.check::<ResultRow>("row", &key) {
                    Ok(r) => r,
                    Err(e) => {
                        eprintln!("{}: unreadable ({e}): measuring it again", store.cell_path("row", &key).display());
                        None
                    }
                };
                if stored.is_none() {
                    jobs.push((li, Job { kernel: kernel.clone(), layout: lname.clone(), key, tree: ti }));
                }
            }
        }
    }
    let measured = jobs.len();
    // Counters (deterministic) per tree, from the scalar kernel: mean visits and LCV.
    let mut counters: Vec<Option<CounterSummary>> = vec![None; trees.len()];
    // Ray-distribution metrics per tree, from the separate metric sample (made when needed).
    let mut metric_sample: Option<RaySet> = None;
    let mut distribution: Vec<Option<RayDistributionCell>> = vec![None; trees.len()];
    let mut lcvs = vec![0.0; trees.len()];
    let groups: Vec<(usize, String)> = {
        let mut g: Vec<(usize, String)> = jobs.iter().map(|(li, j)| (*li, j.kernel.clone())).collect();
        g.sort();
        g.dedup();
        g
    };
    for (li, kernel) in groups {
        let group: Vec<&Job> = jobs.iter().filter(|(l, j)| *l == li && j.kernel == kernel).map(|(_, j)| j).collect();
        let pb = bar(group.len() as u64, format!("{} {kernel} {}", scene.name, layouts[li].0));
        let lay: Vec<&TraceLayout> = group.iter().map(|j| &layouts[li].1[j.tree]).collect();
        let k = match kernel.as_str() {
            "scalar" => Kernel::Scalar,
            "throughput" => Kernel::Throughput { rays_in_flight: THROUGHPUT_RAYS_IN_FLIGHT },
            _ => Kernel::Simd { width: cfg.simd_width, variant: SimdVariant::WhileWhile, isa: bvhq_trace::Isa::best() },
        };
        let timings = measure_interleaved(&lay, &rays, k, &cfg.timing);
        for (j, t) in group.iter().zip(timings) {
            let (_, cell, layout) = &trees[j.tree];
            if counters[j.tree].is_none() {
                let res = trace_scalar(layout, &rays, true);
                let c = res.counters.as_ref().expect("counters requested");
                lcvs[j.tree] =
                    bvhq_metrics::lcv::leaf_count_variability(&c.iter().map(|c| c.leaves).collect::<Vec<_>>());
                counters[j.tree] = Some(CounterSummary::of(c));
            }
            let c = counters[j.tree].as_ref().unwrap();
            ensure_distribution(cfg, store, scene, &trees, j.tree, &mut metric_sample, &mut distribution)?;
            let dist = distribution[j.tree].as_ref().expect("computed above");
            let mut row = result_row(
                &Cell { cfg, spec, scene, rot, machine, rays: &rays, ray_stride, tree: cell, dist },
                &j.layout,
                &kernel,
                &t,
                c,
                lcvs[j.tree],
            );
            if kernel == "simd" {
                let (_, stats) = trace_simd(&layouts[li].1[j.tree], &rays, cfg.simd_width, SimdVariant::WhileWhile);
                row.simd_width = cfg.simd_width as u32;
                row.simd_util_inner = Some(stats.inner_utilisation());
                row.simd_util_leaf = Some(stats.leaf_utilisation());
                row.simd_inner_steps = Some(stats.inner_steps as f64 / stats.packets.max(1) as f64);
                row.simd_leaf_steps = Some(stats.leaf_steps as f64 / stats.packets.max(1) as f64);
            }
            store.put("row", &j.key, &row).map_err(|e| e.to_string())?;
            abort_hook();
            pb.inc(1);
        }
        pb.finish_and_clear();
    }
    let mut measured = measured;
    if let (Some(gpu), false) = (gpu, gpu_kernels.is_empty()) {
        let ctx = GpuScene { cfg, store, spec, scene, rot, machine, ray_stride, gpu };
        let names: Vec<&str> = gpu_kernels.iter().map(|k| k.as_str()).collect();
        measured += gpu_cells(&ctx, &names, &trees, &mut metric_sample, &mut distribution)?;
    }
    if rot == 0.0 {
        for &w in cfg.widths.iter().filter(|&&w| w > 2) {
            let ctx = WideScene { cfg, store, spec, scene, machine, rays: &rays };
            measured += wide_cells(&ctx, w, &trees, &mut metric_sample, &mut distribution)?;
        }
    }
    if rot == 0.0 && cfg.image_width > 0 {
        crate::images::leaf_images(cfg, store, scene, &trees.iter().map(|t| (&t.1.builder, &t.2)).collect::<Vec<_>>())?;
    }
    Ok(measured)
}

/// The store key of a result row: everything that determines it (scene, tree, rays, kernel
/// and its `variant` parameters, layout, timing, build identity).
pub(crate) fn row_key(
    cfg: &StudyConfig,
    scene: &Scene,
    cell: &TreeCell,
    rays: usize,
    kernel: &str,
    layout: &str,
    variant: &impl Serialize,
) -> String {
    let id = &crate::identity::current().id;
    key_of(&(scene.hash(), &cell.builder, &cell.params, &cfg.rays, rays, kernel, variant, layout, &cfg.timing, id))
}

/// A built tree of a scene: the binary tree, its stored cell and its trace layout.
pub(crate) type Tree = (Bvh, TreeCell, TraceLayout);

/// Computes the ray-distribution metrics of tree `ti` unless known (the metric ray sample is
/// made or loaded when first needed).
pub(crate) fn ensure_distribution(
    cfg: &StudyConfig,
    store: &Store,
    scene: &Scene,
    trees: &[Tree],
    ti: usize,
    sample: &mut Option<RaySet>,
    cells: &mut [Option<RayDistributionCell>],
) -> Result<(), String> {
    if cells[ti].is_some() {
        return Ok(());
    }
    if sample.is_none() {
        *sample = Some(scene_rays_of(cfg, &cfg.metric_rays(), store, scene)?);
    }
    let (bvh, _, layout) = &trees[ti];
    cells[ti] = Some(ray_distribution_cell(bvh, scene, layout, sample.as_ref().expect("made above"), cfg.cost)?);
    Ok(())
}

/// What every row of one scene and tree shares.
pub(crate) struct Cell<'a> {
    pub cfg: &'a StudyConfig,
    pub spec: &'a str,
    pub scene: &'a Scene,
    pub rot: f64,
    pub machine: &'a str,
    pub rays: &'a RaySet,
    pub ray_stride: u32,
    pub tree: &'a TreeCell,
    pub dist: &'a RayDistributionCell,
}

/// The result row of one timed cell: the tree's record, the timing and the counters (SIMD and
/// wide fields empty, width 2; the caller fills them in for those kernels).
pub(crate) fn result_row(x: &Cell, layout: &str, kernel: &str, t: &Timing, c: &CounterSummary, lcv: f64) -> ResultRow {
    let (cfg, cell, dist) = (x.cfg, x.tree, x.dist);
    ResultRow {
        program_version: env!("CARGO_PKG_VERSION").into(),
        build_id: crate::identity::current().id.clone(),
        scene: scene_label(x.scene, x.rot),
        scene_source: x.spec.to_string(),
        scene_hash: x.scene.hash().to_string(),
        triangles: x.scene.triangle_count() as u64,
        rotation_deg: x.rot,
        builder: cell.builder.clone(),
        builder_params: cell.params.to_string(),
        build_seconds: cell.build_seconds,
        kept_start_tree: cell.kept_start_tree,
        sah: cell.metrics.sah,
        sah_inner: Some(cell.metrics.sah_inner),
        sah_leaf: Some(cell.metrics.sah_leaf),
        epo: cell.epo,
        epo_inner: cell.epo_inner,
        epo_leaf: cell.epo_leaf,
        eq2: cell.eq2,
        rsah: Some(dist.metrics.rsah),
        rsah_open: Some(dist.metrics.rsah_open),
        repo: Some(dist.metrics.repo),
        metric_ray_params: Some(serde_json::to_string(&cfg.metric_rays()).unwrap_or_default()),
        metric_rays: Some(dist.metrics.rays),
        sah_ratio_r: Some(dist.sah_ratio_r).filter(|r| r.is_finite()),
        metric_root_miss: Some(dist.metrics.root_miss_fraction),
        metric_no_leaf: Some(dist.metrics.no_leaf_fraction),
        nodes: cell.metrics.stats.nodes as u64,
        leaves: cell.metrics.stats.leaves as u64,
        references: cell.metrics.stats.references as u64,
        duplicate_fraction: cell.metrics.stats.duplicate_fraction,
        layout: layout.to_string(),
        kernel: kernel.to_string(),
        simd_width: 1,
        rays_in_flight: rays_in_flight(kernel),
        ray_kind: format!("{:?}", cfg.rays.kind).to_lowercase(),
        ray_params: serde_json::to_string(&cfg.rays).unwrap_or_default(),
        ray_stride: x.ray_stride,
        rays: x.rays.len() as u64,
        ns_per_ray: t.median_ns_per_ray,
        ns_per_ray_q1: t.q1_ns_per_ray,
        ns_per_ray_q3: t.q3_ns_per_ray,
        repetitions: t.samples_ns_per_ray.len() as u32,
        ci_low_ns_per_ray: Some(t.ci_low_ns_per_ray),
        ci_high_ns_per_ray: Some(t.ci_high_ns_per_ray),
        timing_converged: t.converged,
        mean_inner_visited: c.inner.mean,
        mean_leaves_visited: c.leaves.mean,
        mean_triangles_tested: c.tris.mean,
        lcv,
        simd_util_inner: None,
        simd_util_leaf: None,
        simd_inner_steps: None,
        simd_leaf_steps: None,
        wide: WideRecord::default(),
        gpu: GpuRecord::default(),
        machine: x.machine.to_string(),
    }
}

/// The stored record of one wide tree: the collapse and the wide metrics (the wide EPO is
/// the costly part; the collapse itself is redone when the tree is traced).
#[derive(Clone, Debug, Serialize, Deserialize)]
struct WideCell {
    collapse_seconds: f64,
    metrics: WideMetrics,
}

/// What the wide cells of one scene share.
struct WideScene<'a> {
    cfg: &'a StudyConfig,
    store: &'a Store,
    spec: &'a str,
    scene: &'a Scene,
    machine: &'a str,
    rays: &'a RaySet,
}

/// Measures every unfinished wide cell of width `w` on one unrotated scene: each tree
/// collapsed ([`StudyConfig::wide_collapse`]), its wide metrics computed (or loaded), every
/// wide layout timed interleaved with the wide kernel, counters from one counting run.
/// Returns the cells measured.
fn wide_cells(
    x: &WideScene,
    w: u32,
    trees: &[Tree],
    sample: &mut Option<RaySet>,
    distribution: &mut [Option<RayDistributionCell>],
) -> Result<usize, String> {
    let (cfg, store, scene) = (x.cfg, x.store, x.scene);
    let id = &crate::identity::current().id;
    let params = CollapseParams::new(cfg.wide_collapse, w);
    let kernel = wide_kernel_name(w);
    let mut todo = Vec::new();
    for (ti, (_, cell, _)) in trees.iter().enumerate() {
        let key = row_key(cfg, scene, cell, x.rays.len(), &kernel, "depth_first", &params);
        if store.check::<ResultRow>("row", &key).ok().flatten().is_none() {
            todo.push((ti, key));
        }
    }
    if todo.is_empty() {
        return Ok(0);
    }
    let pb = bar(todo.len() as u64, format!("{} collapse {kernel}", scene.name));
    let mut wide = Vec::new();
    for (ti, _) in &todo {
        let (bvh, cell, _) = &trees[*ti];
        let t0 = Instant::now();
        let wbvh = collapse(bvh, &params).map_err(|e| format!("{} on {}: {e}", cell.builder, scene.name))?;
        let collapse_seconds = t0.elapsed().as_secs_f64();
        wbvh.validate(scene).map_err(|e| format!("{kernel} collapse of {} on {}: {e}", cell.builder, scene.name))?;
        let key = key_of(&(scene.hash(), &cell.builder, &cell.params, &params, id, &cfg.cost));
        let wc = match store.get::<WideCell>("wide", &key) {
            Some(c) => c,
            None => {
                let c = WideCell { collapse_seconds, metrics: wide_tree_metrics(&wbvh, scene, cfg.cost, None) };
                store.put("wide", &key, &c).map_err(|e| e.to_string())?;
                c
            }
        };
        let layout = WideLayout::from_wide(&wbvh, scene).map_err(|e| e.to_string())?;
        wide.push((layout, wc));
        pb.inc(1);
    }
    pb.finish_and_clear();
    let lays: Vec<&WideLayout> = wide.iter().map(|(l, _)| l).collect();
    let timings = measure_interleaved_wide(&lays, x.rays, Isa::best(), &cfg.timing);
    for (((ti, key), (layout, wc)), t) in todo.iter().zip(&wide).zip(timings) {
        let cell = &trees[*ti].1;
        ensure_distribution(cfg, store, scene, trees, *ti, sample, distribution)?;
        let res = trace_wide_with(layout, &x.rays.rays, x.rays.query(), Isa::best(), true);
        let wc_rays = res.counters.as_ref().expect("counters requested");
        let c = CounterSummary::of(&wc_rays.iter().map(|c| c.ray_counters()).collect::<Vec<_>>());
        let leaves: Vec<_> = wc_rays.iter().map(|c| c.ray_counters().leaves).collect();
        let lcv = bvhq_metrics::lcv::leaf_count_variability(&leaves);
        let dist = distribution[*ti].as_ref().expect("computed above");
        let at = Cell {
            cfg,
            spec: x.spec,
            scene,
            rot: 0.0,
            machine: x.machine,
            rays: x.rays,
            ray_stride: 1,
            tree: cell,
            dist,
        };
        let mut row = result_row(&at, "depth_first", &kernel, &t, &c, lcv);
        row.wide = WideRecord {
            tree_width: w,
            wide_collapse: Some(wc.metrics.collapse.to_string()),
            collapse_seconds: Some(wc.collapse_seconds),
            wide_sah: Some(wc.metrics.sah),
            wide_epo: Some(wc.metrics.epo),
            wide_mean_children: Some(wc.metrics.stats.mean_children),
            mean_boxes_tested: Some(wc_rays.iter().map(|c| c.boxes as f64).sum::<f64>() / wc_rays.len().max(1) as f64),
        };
        store.put("row", key, &row).map_err(|e| e.to_string())?;
        abort_hook();
    }
    Ok(todo.len())
}

/// Test hook: with `BVHQ_STUDY_ABORT_AFTER_CELLS=N` the process aborts (no clean-up, as if
/// killed) right after writing its N-th result cell, so tests can check that an interrupted
/// study resumes without losing or redoing finished cells.
pub(crate) fn abort_hook() {
    use std::sync::atomic::{AtomicUsize, Ordering};
    static WRITTEN: AtomicUsize = AtomicUsize::new(0);
    if let Some(n) = std::env::var("BVHQ_STUDY_ABORT_AFTER_CELLS").ok().and_then(|v| v.parse::<usize>().ok()) {
        if WRITTEN.fetch_add(1, Ordering::SeqCst) + 1 >= n {
            eprintln!("bvhq: BVHQ_STUDY_ABORT_AFTER_CELLS={n} reached: aborting");
            std::process::abort();
        }
    }
}

/// The scene's label in results: its name, with the rotation when rotated.
pub fn scene_label(scene: &Scene, rot: f64) -> String {
    if rot == 0.0 {
        scene.name.clone()
    } else {
        scene.name.split('@').next().unwrap_or(&scene.name).to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> StudyConfig {
        StudyConfig {
            scenes: vec!["zoo:scanned:1000:2".into()],
            builders: vec!["lbvh".into()],
            kernels: vec!["scalar".into(), "throughput".into()],
            viewpoints: Vec::new(),
            rays: RayParams::default(),
            simd_width: 8,
            timing: TimingParams { reps: 3, warmup: 0, ..TimingParams::default() },
            rotated: false,
            rotated_kernels: Vec::new(),
            rotated_ray_stride: 1,
            layout_test: false,
            layout_seed: 1,
            image_width: 0,
            image_height: 0,
            cost: CostModel::default(),
            ray_builder: "binned_sah".into(),
            shard: None,
            out: PathBuf::from("/nonexistent/never-made"),
            metric_ray_seed_offset: METRIC_RAY_SEED_OFFSET,
            metric_ray_divisor: METRIC_RAY_DIVISOR,
            preset: String::new(),
            widths: vec![2],
            wide_collapse: CollapseKind::Dp,
            gpu_variant: GpuVariant::Speculative,
            gpu_resolution: GPU_RESOLUTION,
            gpu_block_size: 0,
            gpu_library: None,
        }
    }

    #[test]
    fn check_study_takes_the_throughput_kernel_and_refuses_bad_timing() {
        assert_eq!(check_study(&config()), Ok(()));
        assert_eq!(rays_in_flight("throughput"), 4);
        assert_eq!(rays_in_flight("simd"), 1);
        let bad = |t: TimingParams| {
            let mut c = config();
            c.timing = t;
            check_study(&c).unwrap_err()
        };
        let t = config().timing;
        assert!(bad(TimingParams { target_ci: f64::NAN, ..t }).contains("target_ci"));
        assert!(bad(TimingParams { target_ci: 1.5, ..t }).contains("target_ci"));
        assert!(bad(TimingParams { target_ci: -0.1, ..t }).contains("target_ci"));
        assert!(bad(TimingParams { target_ci: 0.02, max_reps: 2, ..t }).contains("max_reps"));
        assert!(bad(TimingParams { reps: 0, ..t }).contains("reps"));
        let mut c = config();
        c.kernels.push("gpu".into());
        assert!(check_study(&c)
            .unwrap_err()
            .contains("unknown kernel 'gpu' (scalar, simd, throughput, gpu_scalar, gpu_simd)"));
    }

    #[test]
    fn check_study_takes_the_gpu_kernels_and_refuses_bad_gpu_parameters() {
        let mut c = config();
        c.kernels = vec!["scalar".into(), "gpu_scalar".into(), "gpu_simd".into()];
        assert_eq!(check_study(&c), Ok(()));
        assert_eq!(c.gpu_rays().width, 1024);
        assert_eq!((c.gpu_rays().height, c.gpu_rays().spp, c.gpu_rays().seed), (768, c.rays.spp, c.rays.seed));
        for (res, block, what) in
            [([0, 768], 0, "GPU resolution"), ([1024, 9000], 0, "GPU resolution"), ([64, 48], 48, "block size")]
        {
            let mut b = c.clone();
            b.gpu_resolution = res;
            b.gpu_block_size = block;
            assert!(check_study(&b).unwrap_err().contains(what), "{res:?} {block}");
        }
        assert!(is_simd_kernel("gpu_simd") && is_simd_kernel("simd") && !is_simd_kernel("gpu_scalar"));
    }
}
