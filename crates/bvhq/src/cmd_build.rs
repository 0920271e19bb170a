//! `bvhq builders`, `build`, `metrics`, `validate`, `export`, `compare`, `bench`.
//!
//! Every command that reads a tree file checks it in full before using it: the reader checks
//! the structure ([`treefile::from_bytes`]), [`load_tree_and_scene`] checks it against its
//! scene ([`Bvh::validate`]), so a corrupt or hand-edited file is bad input (exit 2, naming the
//! file and the node) and never a panic or a runaway walk. Outputs are never one of the
//! command's inputs ([`refuse_overwrite`]).

use crate::error::CliError;
use bvhq_build::wide::{CollapseKind, CollapseParams};
use bvhq_build::{params::split_kv, registry};
use bvhq_core::WideBvh;
use bvhq_core::{treefile, Bvh, Scene};
use bvhq_metrics::wide::{wide_tree_metrics, WideMetrics};
use bvhq_metrics::{tree_metrics_with_progress, CostModel, TreeMetrics};
use clap::Args;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Args)]
pub struct BuildersArgs {
    /// Print JSON (name, summary, paper, default parameters).
    #[arg(long)]
    pub json: bool,
}

#[derive(Args)]
pub struct BuildArgs {
    /// A scene file or `zoo:KIND[:BUDGET[:SEED]]`.
    pub scene: String,
    #[arg(long)]
    pub builder: String,
    /// Parameter override `key=value` (repeatable); see `bvhq builders`.
    #[arg(long = "param", value_name = "K=V")]
    pub params: Vec<String>,
    /// SAH leaf collapse as a post-pass: `none` (default), `uncapped`, or a maximum leaf size
    /// `N`. Recorded in the tree's parameters.
    #[arg(long, default_value = "none")]
    pub collapse: String,
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub wide: WideArgs,
}

/// `--width` and the collapse's flags: a wide tree made from the binary one once it is built
/// or loaded. Tree files stay binary (`.bvhq`); the collapse is deterministic and its
/// parameters are printed and recorded with every wide result, so the wide tree is made again
/// on demand.
#[derive(Args, Clone, Debug)]
pub struct WideArgs {
    /// Collapse the binary tree to this width: 2 (the binary tree itself, the default), 4 or 8.
    #[arg(long, default_value_t = 2)]
    pub width: u32,
    #[command(flatten)]
    pub collapse: WideCollapseArgs,
}

impl WideArgs {
    /// The collapse asked for, `None` for width 2 (the binary tree); bad values are exit 2.
    pub fn params(&self) -> Result<Option<CollapseParams>, CliError> {
        self.collapse.params(self.width, "--width")
    }
}

/// How a binary tree is collapsed to a wide one (`--width`, or `--tree-width` in `trace`).
#[derive(Args, Clone, Debug)]
pub struct WideCollapseArgs {
    /// The collapse to width 4 or 8: `dp` (SAH-optimal, Ylitie, Karras & Laine 2017; wide
    /// leaves of up to 3 triangles) or `greedy` (Embree's: open the largest child).
    #[arg(long = "wide-collapse", default_value = "dp")]
    pub wide_collapse: String,
    /// DP collapse: the most distinct triangles in a wide leaf merged from binary leaves
    /// (default 3, Ylitie et al.'s; larger leaves suit the CPU's 4-triangle blocks).
    #[arg(long = "wide-max-leaf", default_value_t = bvhq_build::wide::DEFAULT_MAX_LEAF)]
    pub wide_max_leaf: u32,
    /// DP collapse: the cost of one wide-node visit against one triangle test (default the
    /// paper's 1.2; in `metrics`, its --c-inn, the cost the wide SAH is reported with).
    #[arg(long = "wide-c-inn")]
    pub wide_c_inn: Option<f64>,
}

impl WideCollapseArgs {
    /// The collapse to `width` (given by the flag `width_flag`), `None` for width 2; bad
    /// values are exit 2.
    pub fn params(&self, width: u32, width_flag: &str) -> Result<Option<CollapseParams>, CliError> {
        let kind: CollapseKind = self.wide_collapse.parse().map_err(|e: bvhq_build::BuildError| {
            CliError::usage(format!("--wide-collapse {}: {e}", self.wide_collapse))
        })?;
        let c_inn = self.wide_c_inn.unwrap_or(bvhq_core::C_INN);
        let p = CollapseParams { max_leaf: self.wide_max_leaf, c_inn, ..CollapseParams::new(kind, width) };
        p.check().map_err(|e| {
            CliError::usage(format!(
                "{width_flag} {width} --wide-max-leaf {} --wide-c-inn {c_inn}: {e}",
                self.wide_max_leaf
            ))
        })?;
        Ok(if width == 2 { None } else { Some(p) })
    }
}

/// Collapses `bvh` as `params` say and checks the result against `scene`; returns the wide
/// tree and the collapse's wall-clock time in seconds.
pub fn collapse_wide(bvh: &Bvh, scene: &Scene, params: &CollapseParams) -> Result<(WideBvh, f64), CliError> {
    let t0 = Instant::now();
    let w = bvhq_build::wide::collapse(bvh, params)?;
    let secs = t0.elapsed().as_secs_f64();
    w.validate(scene).map_err(|e| {
        CliError::other(format!("{} collapse produced an invalid {}-wide tree: {e}", params.kind.name(), params.width))
    })?;
    Ok((w, secs))
}

fn print_wide_metrics(m: &WideMetrics) {
    println!("wide tree     {}-wide, collapse {}", m.stats.width, m.collapse);
    println!("SAH_W         {:.4}  (inner {:.4}, leaves {:.4}; C_inn per wide node)", m.sah, m.sah_inner, m.sah_leaf);
    println!("EPO_W         {:.4}  (inner {:.4}, leaves {:.4})", m.epo, m.epo_inner, m.epo_leaf);
    println!(
        "wide nodes    {} ({} inner, {} leaves), {:.2} children per inner node",
        m.stats.nodes, m.stats.inner_nodes, m.stats.leaves, m.stats.mean_children
    );
    println!("wide leaves   mean {:.2} references, max {} triangles", m.stats.mean_leaf_size, m.stats.max_leaf_size);
    println!("wide depth    max {}", m.stats.max_depth);
}

#[derive(Args)]
pub struct MetricsArgs {
    pub tree: PathBuf,
    /// The scene (default: the source recorded in the tree file).
    #[arg(long)]
    pub scene: Option<String>,
    #[arg(long, default_value_t = bvhq_core::C_INN)]
    pub c_inn: f64,
    #[arg(long, default_value_t = bvhq_core::C_TRI)]
    pub c_tri: f64,
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub wide: WideArgs,
}

#[derive(Args)]
pub struct ValidateArgs {
    pub tree: PathBuf,
    #[arg(long)]
    pub scene: Option<String>,
}

#[derive(Args)]
pub struct ExportArgs {
    pub tree: PathBuf,
    #[arg(long)]
    pub json: PathBuf,
    #[arg(long)]
    pub scene: Option<String>,
}

#[derive(Args)]
pub struct CompareArgs {
    /// A scene file or `zoo:KIND[:BUDGET[:SEED]]`.
    #[arg(default_value = "zoo:scanned:100000:1")]
    pub scene: String,
    /// Comma-separated builder names (default: all registered).
    #[arg(long)]
    pub builders: Option<String>,
    /// Print a Markdown table.
    #[arg(long)]
    pub markdown: bool,
    /// With --width 4 or 8: SAH_W, EPO_W, wide nodes and collapse time of every tree.
    #[command(flatten)]
    pub wide: WideArgs,
}

#[derive(Args)]
pub struct BenchArgs {
    /// Scenes: files or zoo specs (repeatable).
    #[arg(default_value = "zoo:scanned:100000:1")]
    pub scenes: Vec<String>,
    #[arg(long)]
    pub builders: Option<String>,
    /// Timed repetitions per builder (median reported).
    #[arg(long, default_value_t = 5)]
    pub reps: usize,
}

fn check_cost(c_inn: f64, c_tri: f64) -> Result<CostModel, CliError> {
    if !(c_inn.is_finite() && c_inn > 0.0 && c_tri.is_finite() && c_tri > 0.0) {
        return Err(CliError::usage(format!("--c-inn {c_inn} --c-tri {c_tri}: costs must be finite and > 0")));
    }
    Ok(CostModel { c_inn, c_tri })
}

/// Builder names from a comma list, or every registered builder.
pub fn builder_names(list: &Option<String>) -> Result<Vec<String>, CliError> {
    let all: Vec<String> = registry().iter().map(|e| e.name.to_string()).collect();
    match list {
        None => Ok(all),
        Some(s) => {
            let names: Vec<String> = s.split(',').map(|x| x.trim().to_string()).filter(|x| !x.is_empty()).collect();
            if names.is_empty() {
                return Err(CliError::usage(format!("--builders '{s}': no builder named (known: {})", all.join(", "))));
            }
            for n in &names {
                if !all.contains(n) {
                    return Err(CliError::usage(format!("unknown builder '{n}' (known: {})", all.join(", "))));
                }
            }
            Ok(names)
        }
    }
}

pub fn builders(a: BuildersArgs) -> Result<(), CliError> {
    let mut rows = Vec::new();
    for e in registry() {
        let b = (e.make)(&[])?;
        rows.push(serde_json::json!({"name": e.name, "summary": e.summary, "paper": e.paper, "params": b.params()}));
        if !a.json {
            println!(
                "{:<12} {}\n             paper: {}\n             params: {}",
                e.name,
                e.summary,
                e.paper,
                b.params()
            );
        }
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&rows).unwrap());
    }
    Ok(())
}

/// Builds and validates one tree; returns it with its wall-clock build time in seconds.
/// [`bvhq_metrics::tree_metrics`] with a progress bar on stderr for the EPO computation
/// (seconds to minutes on millions of triangles; hidden when stderr is not a terminal).
pub fn tree_metrics(bvh: &Bvh, scene: &Scene, cost: CostModel) -> TreeMetrics {
    let pb = indicatif::ProgressBar::new(0);
    pb.set_style(
        indicatif::ProgressStyle::with_template("EPO {bar:30} {percent:>3}% {elapsed_precise} eta {eta}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    let progress = |done: u64, total: u64| {
        pb.set_length(total);
        pb.set_position(done);
    };
    let m = tree_metrics_with_progress(bvh, scene, cost, Some(&progress));
    pb.finish_and_clear();
    m
}

pub fn build_one(scene: &Scene, name: &str, kv: &[(String, String)]) -> Result<(Bvh, f64), CliError> {
    let b = bvhq_build::make_builder(name, kv)?;
    let t0 = Instant::now();
    let bvh = b.build(scene)?;
    let secs = t0.elapsed().as_secs_f64();
    bvh.validate(scene)
        .map_err(|e| CliError::other(format!("builder {name} produced an invalid tree on {}: {e}", scene.name)))?;
    Ok((bvh, secs))
}

/// Parses `--collapse`: `None` = no post-pass, `Some(None)` = uncapped, `Some(Some(n))` = cap n.
fn parse_collapse(s: &str) -> Result<Option<Option<u32>>, CliError> {
    match s {
        "none" => Ok(None),
        "uncapped" => Ok(Some(None)),
        n => match n.parse::<u32>() {
            Ok(v) if (1..=1024).contains(&v) => Ok(Some(Some(v))),
            _ => Err(CliError::usage(format!("--collapse {n}: expected none, uncapped or a leaf size in 1..=1024"))),
        },
    }
}

/// Writes an output file atomically (through links, directly into devices and FIFOs); a
/// failure is exit 2 naming the file.
pub fn write_output(path: &Path, bytes: &[u8]) -> Result<(), CliError> {
    bvhq_core::output::write_file(path, bytes).map_err(|e| CliError::write(path, e))
}

/// The files a scene argument reads: the mesh and the `NAME.views.json` beside it when there
/// is one; none for a zoo spec.
pub fn scene_files(spec: &str) -> Vec<PathBuf> {
    if matches!(bvhq_scenes::zoo::parse_spec(spec), Ok(Some(_))) {
        return Vec::new();
    }
    let p = PathBuf::from(spec);
    let views = p.with_extension("views.json");
    if views.exists() {
        vec![p, views]
    } else {
        vec![p]
    }
}

/// Refuses to write `output` when it is one of `inputs` (by path, link or inode): exit 2,
/// naming both.
pub fn refuse_overwrite(output: &Path, inputs: &[PathBuf]) -> Result<(), CliError> {
    let refs: Vec<&Path> = inputs.iter().map(|p| p.as_path()).collect();
    bvhq_core::output::refuse_input_as_output(output, &refs)?;
    Ok(())
}

/// The scene source recorded in a tree file: a zoo spec as given, a file as an absolute path
/// so that the tree can be used from any folder.
pub fn recorded_source(spec: &str) -> String {
    if scene_files(spec).is_empty() {
        return spec.to_string();
    }
    match std::fs::canonicalize(spec) {
        Ok(p) => p.display().to_string(),
        Err(_) => spec.to_string(),
    }
}

/// The scene a tree file names: a zoo spec, an absolute path, or (in files written before
/// paths were made absolute) a path relative to the tree's folder or to the current one. A
/// missing file is bad input naming the scene file and the tree.
fn recorded_scene(tree: &Path, extra: &serde_json::Value) -> Result<String, CliError> {
    let spec = extra["scene_source"]
        .as_str()
        .ok_or_else(|| CliError::usage(format!("{}: no scene recorded; pass --scene", tree.display())))?;
    if scene_files(spec).is_empty() {
        return Ok(spec.to_string());
    }
    let p = Path::new(spec);
    if p.is_absolute() {
        if p.exists() {
            return Ok(spec.to_string());
        }
    } else {
        let beside = tree.parent().unwrap_or(Path::new("")).join(p);
        if beside.exists() {
            return Ok(beside.display().to_string());
        }
        if p.exists() {
            return Ok(spec.to_string());
        }
    }
    Err(CliError::usage(format!(
        "{spec}: scene file named by the tree file {} does not exist; pass --scene",
        tree.display()
    )))
}

pub fn build(a: BuildArgs) -> Result<(), CliError> {
    // a malformed `--param` is bad input (exit 2), whatever error kind `split_kv` reports
    let kv = split_kv(&a.params).map_err(|e| CliError::usage(e.to_string()))?;
    let collapse = parse_collapse(&a.collapse)?;
    let wide = a.wide.params()?;
    // make the builder first so that bad parameters fail before a scene is loaded
    bvhq_build::make_builder(&a.builder, &kv)?;
    refuse_overwrite(&a.out, &scene_files(&a.scene))?;
    let scene = bvhq_scenes::open_scene(&a.scene)?;
    let (mut bvh, mut secs) = build_one(&scene, &a.builder, &kv)?;
    if let Some(cap) = collapse {
        let t0 = Instant::now();
        let (c_inn, c_tri) = (bvhq_core::C_INN, bvhq_core::C_TRI);
        let mut collapsed = bvhq_build::optimize::leaf_collapse::collapse_leaves(&bvh, c_inn, c_tri, cap);
        secs += t0.elapsed().as_secs_f64();
        collapsed.info.params["post_collapse"] =
            serde_json::json!({"c_inn": c_inn, "c_tri": c_tri, "max_leaf_size": cap});
        collapsed
            .validate(&scene)
            .map_err(|e| CliError::other(format!("leaf collapse produced an invalid tree: {e}")))?;
        bvh = collapsed;
    }
    let m = tree_metrics(&bvh, &scene, CostModel::default());
    let extra = serde_json::json!({"scene_source": recorded_source(&a.scene), "metrics": m, "build_seconds": secs});
    write_output(&a.out, &treefile::to_bytes(&bvh, extra))?;
    println!(
        "{}: {} nodes, {} leaves, SAH {:.3}, built in {:.3} s ({:.2} Mtris/s) -> {}",
        a.builder,
        m.stats.nodes,
        m.stats.leaves,
        m.sah,
        secs,
        scene.triangle_count() as f64 / secs / 1e6,
        a.out.display()
    );
    if bvh.info.kept_start_tree {
        println!(
            "{}: kept start tree (the optimised tree's SAH was higher than the collapsed start tree's)",
            a.builder
        );
    }
    if let Some(p) = wide {
        let (w, secs) = collapse_wide(&bvh, &scene, &p)?;
        let wm = wide_tree_metrics(&w, &scene, CostModel::default(), None);
        println!("collapsed in {secs:.3} s (the tree file holds the binary tree)");
        print_wide_metrics(&wm);
    }
    Ok(())
}

/// A tree file, checked in full against its scene, with the scene and the scene argument used.
pub struct LoadedTree {
    pub bvh: Bvh,
    pub scene: Scene,
    pub extra: serde_json::Value,
    /// The scene spec or path the scene was opened from (`--scene` or the tree's record).
    pub scene_spec: String,
}

impl LoadedTree {
    /// The files this tree's command reads: the tree and its scene's files.
    pub fn input_files(&self, tree: &Path) -> Vec<PathBuf> {
        let mut v = vec![tree.to_path_buf()];
        v.extend(scene_files(&self.scene_spec));
        v
    }
}

/// Loads a tree and its scene (from `--scene` or the source recorded in the file), checking
/// that the scene is the one the tree was built for and that the tree is valid for it.
pub fn load_tree_and_scene(tree: &Path, scene: &Option<String>) -> Result<(Bvh, Scene, serde_json::Value), CliError> {
    let t = load_tree(tree, scene, true)?;
    Ok((t.bvh, t.scene, t.extra))
}

/// [`load_tree_and_scene`] returning the scene argument too; `validate` = false leaves the
/// check against the scene to the caller (`bvhq validate` reports it itself).
pub fn load_tree(tree: &Path, scene: &Option<String>, validate: bool) -> Result<LoadedTree, CliError> {
    let (bvh, extra) = treefile::read(tree)?;
    let spec = match scene {
        Some(s) => s.clone(),
        None => recorded_scene(tree, &extra)?,
    };
    let scene = bvhq_scenes::open_scene(&spec)?;
    if scene.hash() != bvh.info.scene_hash {
        return Err(CliError::usage(format!(
            "{}: built for scene {} (hash {}), but {} has hash {}",
            tree.display(),
            bvh.info.scene_name,
            bvh.info.scene_hash,
            spec,
            scene.hash()
        )));
    }
    if validate {
        bvh.validate(&scene).map_err(|e| CliError::usage(format!("{}: invalid tree: {e}", tree.display())))?;
    }
    Ok(LoadedTree { bvh, scene, extra, scene_spec: spec })
}

fn print_metrics(m: &TreeMetrics) {
    println!("SAH           {:.4}  (inner {:.4}, leaves {:.4})", m.sah, m.sah_inner, m.sah_leaf);
    println!("EPO           {:.4}  (inner {:.4}, leaves {:.4})", m.epo, m.epo_inner, m.epo_leaf);
    println!("Eq. 2         {:.4}  (EPO without removing each node's own geometry)", m.eq2);
    println!("nodes         {} ({} inner, {} leaves)", m.stats.nodes, m.stats.inner_nodes, m.stats.leaves);
    println!(
        "references    {} for {} triangles (duplicates {:.2}%)",
        m.stats.references,
        m.stats.triangles,
        100.0 * m.stats.duplicate_fraction
    );
    println!("leaf size     mean {:.2}, max {}", m.stats.mean_leaf_size, m.stats.max_leaf_size);
    println!("depth         max {}, mean leaf depth {:.2}", m.stats.max_depth, m.stats.mean_leaf_depth);
}

pub fn metrics(a: MetricsArgs) -> Result<(), CliError> {
    let cost = check_cost(a.c_inn, a.c_tri)?;
    let wide = a.wide.params()?;
    let (bvh, scene, _) = load_tree_and_scene(&a.tree, &a.scene)?;
    let m = tree_metrics(&bvh, &scene, cost);
    let wm = match wide {
        Some(p) => {
            let p = CollapseParams { c_inn: a.wide.collapse.wide_c_inn.unwrap_or(cost.c_inn), c_tri: cost.c_tri, ..p };
            let (w, _) = collapse_wide(&bvh, &scene, &p)?;
            Some(wide_tree_metrics(&w, &scene, cost, None))
        }
        None => None,
    };
    if a.json {
        let mut j = serde_json::json!({"info": bvh.info, "metrics": m});
        if let Some(wm) = &wm {
            j["wide"] = serde_json::json!(wm);
        }
        println!("{}", serde_json::to_string_pretty(&j).unwrap());
    } else {
        println!("tree          {} ({} on {})", a.tree.display(), bvh.info.builder, bvh.info.scene_name);
        println!("params        {}", bvh.info.params);
        print_metrics(&m);
        if let Some(wm) = &wm {
            print_wide_metrics(wm);
        }
    }
    Ok(())
}

pub fn validate(a: ValidateArgs) -> Result<(), CliError> {
    let LoadedTree { bvh, scene, .. } = load_tree(&a.tree, &a.scene, false)?;
    match bvh.validate(&scene) {
        Ok(()) => {
            println!("{}: valid ({} nodes, {} references)", a.tree.display(), bvh.nodes.len(), bvh.refs.len());
            Ok(())
        }
        Err(e) => Err(CliError::usage(format!("{}: invalid: {e}", a.tree.display()))),
    }
}

pub fn export(a: ExportArgs) -> Result<(), CliError> {
    let t = load_tree(&a.tree, &a.scene, true)?;
    refuse_overwrite(&a.json, &t.input_files(&a.tree))?;
    let (bvh, scene) = (t.bvh, t.scene);
    let m = tree_metrics(&bvh, &scene, CostModel::default());
    let json = export_json(&bvh, &m, &t.extra);
    let bytes = serde_json::to_vec_pretty(&json).map_err(|e| CliError::other(e.to_string()))?;
    write_output(&a.json, &bytes)?;
    println!("wrote {}", a.json.display());
    Ok(())
}

/// The documented JSON form of a tree (docs/formats.md): `m` are the metrics as computed now,
/// `extra` the tree file's extra record, carried verbatim (with the full `info`) so that
/// `bvhq import` writes the same `.bvhq` file back, byte for byte.
pub fn export_json(bvh: &Bvh, m: &TreeMetrics, extra: &serde_json::Value) -> serde_json::Value {
    let nodes: Vec<serde_json::Value> = bvh
        .nodes
        .iter()
        .map(|n| {
            let b = serde_json::json!({"min": n.bounds.min.to_array(), "max": n.bounds.max.to_array()});
            match n.kind {
                bvhq_core::NodeKind::Inner { left, right } => {
                    serde_json::json!({"bounds": b, "children": [left, right]})
                }
                bvhq_core::NodeKind::Leaf { first, count } => {
                    serde_json::json!({"bounds": b, "refs": (first..first + count).collect::<Vec<u32>>()})
                }
            }
        })
        .collect();
    let refs: Vec<serde_json::Value> = bvh
        .refs
        .iter()
        .map(|r| serde_json::json!({"tri": r.tri, "min": r.bounds.min.to_array(), "max": r.bounds.max.to_array()}))
        .collect();
    serde_json::json!({
        "format": "bvhq-tree-json",
        "version": 1,
        "builder": bvh.info.builder,
        "params": bvh.info.params,
        "scene": {"name": bvh.info.scene_name, "hash": bvh.info.scene_hash, "triangles": bvh.info.scene_triangles},
        "metrics": m,
        "info": bvh.info,
        "extra": extra,
        "root": 0,
        "nodes": nodes,
        "references": refs,
    })
}

pub fn compare(a: CompareArgs) -> Result<(), CliError> {
    let names = builder_names(&a.builders)?;
    let wide = a.wide.params()?;
    let scene = bvhq_scenes::open_scene(&a.scene)?;
    println!(
        "scene {} ({} triangles, hash {}), {} threads",
        scene.name,
        scene.triangle_count(),
        scene.hash(),
        rayon::current_num_threads()
    );
    let mut header =
        vec!["builder", "build s", "Mtris/s", "SAH", "EPO", "dup %", "nodes", "leaves", "leaf μ", "depth", "EPO s"];
    // column widths of the plain table, the builder's left-aligned
    let mut widths = vec![12, 9, 8, 9, 9, 6, 9, 9, 6, 5, 8];
    if let Some(p) = &wide {
        println!("wide trees: {}-wide, {} collapse (SAH_W: C_inn per wide-node visit)", p.width, p.kind.name());
        header.extend(["SAH_W", "EPO_W", "wide nodes", "collapse s"]);
        widths.extend([9, 9, 10, 10]);
    }
    let plain_row = |cells: &[String]| {
        let mut line = format!("{:<w$}", cells[0], w = widths[0]);
        for (c, w) in cells[1..].iter().zip(&widths[1..]) {
            line.push_str(&format!(" {c:>w$}"));
        }
        line
    };
    if a.markdown {
        println!("| {} |", header.join(" | "));
        println!("|---|{}", "---:|".repeat(header.len() - 1));
    } else {
        println!("{}", plain_row(&header.iter().map(|h| h.to_string()).collect::<Vec<_>>()));
    }
    let mut kept_start_tree = Vec::new();
    for name in names {
        let (bvh, secs) = build_one(&scene, &name, &[])?;
        if bvh.info.kept_start_tree {
            kept_start_tree.push(name.clone());
        }
        let t0 = Instant::now();
        let m = tree_metrics(&bvh, &scene, CostModel::default());
        let metric_secs = t0.elapsed().as_secs_f64();
        let mut cells = vec![
            format!("{secs:.3}"),
            format!("{:.2}", scene.triangle_count() as f64 / secs / 1e6),
            format!("{:.3}", m.sah),
            format!("{:.3}", m.epo),
            format!("{:.1}", 100.0 * m.stats.duplicate_fraction),
            m.stats.nodes.to_string(),
            m.stats.leaves.to_string(),
            format!("{:.2}", m.stats.mean_leaf_size),
            m.stats.max_depth.to_string(),
            format!("{metric_secs:.2}"),
        ];
        if let Some(p) = &wide {
            let (w, collapse_secs) = collapse_wide(&bvh, &scene, p)?;
            let wm = wide_tree_metrics(&w, &scene, CostModel::default(), None);
            cells.extend([
                format!("{:.3}", wm.sah),
                format!("{:.3}", wm.epo),
                wm.stats.nodes.to_string(),
                format!("{collapse_secs:.3}"),
            ]);
        }
        if a.markdown {
            println!("| {name} | {} |", cells.join(" | "));
        } else {
            let mut row = vec![name.clone()];
            row.extend(cells);
            println!("{}", plain_row(&row));
        }
    }
    if !kept_start_tree.is_empty() {
        println!("kept start tree (optimised tree worse than the collapsed start): {}", kept_start_tree.join(", "));
    }
    Ok(())
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

pub fn bench(a: BenchArgs) -> Result<(), CliError> {
    if a.reps == 0 || a.reps > 1000 {
        return Err(CliError::usage(format!("--reps {}: must be in 1..=1000", a.reps)));
    }
    let names = builder_names(&a.builders)?;
    println!("threads: {}", rayon::current_num_threads());
    println!("{:<24} {:<12} {:>10} {:>10} {:>10} {:>9}", "scene", "builder", "tris", "median s", "Mtris/s", "SAH");
    for spec in &a.scenes {
        let scene = bvhq_scenes::open_scene(spec)?;
        for name in &names {
            let b = bvhq_build::make_builder(name, &[])?;
            let mut times = Vec::new();
            let mut sah = 0.0;
            for _ in 0..a.reps {
                let t0 = Instant::now();
                let bvh = b.build(&scene)?;
                times.push(t0.elapsed().as_secs_f64());
                sah = bvhq_metrics::sah::sah_cost(&bvh, CostModel::default());
            }
            let med = median(&mut times);
            println!(
                "{:<24} {:<12} {:>10} {:>10.4} {:>10.3} {:>9.3}",
                scene.name,
                name,
                scene.triangle_count(),
                med,
                scene.triangle_count() as f64 / med / 1e6,
                sah
            );
        }
    }
    Ok(())
}
