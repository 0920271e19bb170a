//! `bvhq study` (the main job) and `bvhq report`.

use crate::error::CliError;
use bvhq_study::runner::{StudyConfig, StudyError};
use bvhq_study::store::Unreadable;
use bvhq_trace::{RayKind, RayParams, TimingParams};
use clap::Args;
use std::path::{Path, PathBuf};

#[derive(Args)]
pub struct StudyArgs {
    /// A few small scenes, small images: a first look in under 3 minutes (also used by CI).
    #[arg(long, conflicts_with = "full")]
    pub quick: bool,
    /// Scene sizes like the paper's and paper-like ray counts (hours).
    #[arg(long, conflicts_with = "preset")]
    pub full: bool,
    /// A named preset: `quick`, `default`, `full` (`--quick` and `--full` are shorthands), or
    /// `real DIR`: every scene file in DIR at its native size (no zoo scenes), with the default
    /// preset's ray and timing settings.
    #[arg(long, num_args = 1..=2, value_names = ["NAME", "DIR"], conflicts_with = "quick")]
    pub preset: Option<Vec<String>>,
    /// Comma-separated scenes: zoo specs (`zoo:KIND[:BUDGET[:SEED]]` or kind names), scene
    /// files, or folders of scene files. Default: the built-in set of the preset.
    #[arg(long)]
    pub scenes: Option<String>,
    /// Comma-separated builders (default: all registered).
    #[arg(long)]
    pub builders: Option<String>,
    /// Comma-separated kernels: scalar, simd, throughput (one thread, 4 rays in flight), and
    /// the GPU kernels gpu_scalar, gpu_simd (CUDA, when a GPU and the GPU library are present;
    /// otherwise a message and no GPU rows).
    #[arg(long, default_value = "scalar,simd")]
    pub kernels: String,
    /// The GPU kernels' traversal: `speculative` (default) or `while_while` (Aila & Laine 2009).
    #[arg(long, default_value = "speculative")]
    pub gpu_variant: String,
    /// Resolution WxH per viewpoint of the GPU kernels' rays (default the paper's 1024x768, so
    /// that a launch fills the GPU; the other ray parameters are the study's).
    #[arg(long, default_value = "1024x768")]
    pub gpu_res: String,
    /// Threads per block of the GPU kernels (a multiple of 32; 0: the library's default).
    #[arg(long, default_value_t = 0)]
    pub gpu_block_size: u32,
    /// The GPU library (default: $BVHQ_GPU_LIB, else libbvhq_gpu.so beside this program).
    #[arg(long, value_name = "FILE")]
    pub gpu_lib: Option<PathBuf>,
    /// Comma-separated viewpoint names (default: all of each scene).
    #[arg(long)]
    pub viewpoints: Option<String>,
    /// Diffuse rays per pixel (default: the preset's).
    #[arg(long)]
    pub rays_per_pixel: Option<u32>,
    /// Image resolution WxH of the primary rays (default: the preset's).
    #[arg(long)]
    pub res: Option<String>,
    /// Timed repetitions per cell (median reported; default: the preset's).
    #[arg(long)]
    pub reps: Option<u32>,
    /// Adaptive repetitions: after --reps runs, cells whose median's bootstrap 95% interval is
    /// wider than ± this fraction of the median get more runs, up to --max-reps (e.g. 0.02;
    /// default 0: off).
    #[arg(long, default_value_t = 0.0)]
    pub target_ci: f64,
    /// The cap on timed repetitions per cell when --target-ci adapts them (default: 4 × reps).
    #[arg(long)]
    pub max_reps: Option<u32>,
    /// Lanes of the SIMD kernel (8, 16 or 32).
    #[arg(long, default_value_t = 32)]
    pub simd_width: usize,
    /// Ray seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Skip the rotated study (§4.4).
    #[arg(long)]
    pub no_rotated: bool,
    /// Kernels measured on the rotated scenes (default: simd, as in the paper's §4.4; with
    /// --full: all of --kernels).
    #[arg(long)]
    pub rotated_kernels: Option<String>,
    /// On the rotated scenes trace every k-th ray (default 4; 1 with --quick and --full).
    #[arg(long)]
    pub rotated_ray_stride: Option<u32>,
    /// Skip the node-layout test (§6).
    #[arg(long)]
    pub no_layout_test: bool,
    /// Run the K-th of N deterministic shards of the scene list (`K/N`, 1-based).
    #[arg(long)]
    pub shard: Option<String>,
    /// A folder of .bvhq tree files made elsewhere (`bvhq import`, Python's Tree.save) to
    /// measure beside the builders, each on the scene it was built for; rows `file:STEM`
    /// (unrotated scenes only).
    #[arg(long, value_name = "DIR")]
    pub trees: Option<PathBuf>,
    /// Comma-separated tree widths: 2 (the builders' binary trees) and any of 4 and 8, each
    /// builder's tree collapsed and traced by the wide kernel (rows `wide4`, `wide8`; unrotated
    /// scenes only). The report's "Wide trees" section compares them.
    #[arg(long, default_value = "2")]
    pub widths: String,
    /// The collapse of the wide trees: `dp` (SAH-optimal, Ylitie, Karras & Laine 2017) or
    /// `greedy` (Embree's).
    #[arg(long = "wide-collapse", default_value = "dp")]
    pub wide_collapse: String,
    /// Output folder (re-running with the same folder skips finished cells).
    #[arg(long, default_value = "bvhq-study-out")]
    pub out: PathBuf,
}

#[derive(Args)]
pub struct ReportArgs {
    /// Study output folders to merge.
    #[arg(required_unless_present = "compare")]
    pub folders: Vec<PathBuf>,
    /// Compare two study folders instead: print per scene, kernel and model |Δr| between them,
    /// in-sample (Table 1) and out-of-sample (leave one builder out), and the largest; writes
    /// nothing.
    #[arg(long, num_args = 2, value_names = ["DIR_A", "DIR_B"], conflicts_with_all = ["folders", "out"])]
    pub compare: Option<Vec<PathBuf>>,
    /// Where to write the merged report (default: the first folder).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Write the report even when some row files cannot be read (they are listed in it) or
    /// when it would hold fewer rows than the results.csv it replaces.
    #[arg(long)]
    pub allow_fewer_rows: bool,
}

/// The built-in scene sets of the presets: `--quick` three small scenes; the default every
/// zoo kind at a moderate size (hair and plant smaller: hair is the overlap worst case for
/// SBVH and EPO, and the rotated plant — thin axis-aligned parts turned diagonal — traces
/// 30–100× slower than the original and makes the optimisers search far);
/// `--full` the zoo's default budgets ×4, like the paper's scene sizes.
fn preset_scenes(quick: bool, full: bool) -> Vec<String> {
    if quick {
        return ["zoo:scanned:12000:1", "zoo:conference:15000:1", "zoo:hair:6000:1"]
            .iter()
            .map(|s| s.to_string())
            .collect();
    }
    bvhq_scenes::zoo::kinds()
        .iter()
        .map(|k| {
            let budget = if full {
                (k.default_budget * 4).min(2_000_000)
            } else if k.name == "hair" || k.name == "plant" {
                20_000
            } else {
                k.default_budget.min(40_000)
            };
            format!("zoo:{}:{}:1", k.name, budget)
        })
        .collect()
}

fn parse_res(s: &str) -> Result<(u32, u32), CliError> {
    let bad = || CliError::usage(format!("--res {s}: expected WxH with 1 ≤ W, H ≤ 16384"));
    let (w, h) = s.split_once(['x', 'X']).ok_or_else(bad)?;
    let (w, h): (u32, u32) = (w.trim().parse().map_err(|_| bad())?, h.trim().parse().map_err(|_| bad())?);
    if !(1..=16384).contains(&w) || !(1..=16384).contains(&h) {
        return Err(bad());
    }
    Ok((w, h))
}

fn list(s: &str) -> Vec<String> {
    s.split(',').map(|x| x.trim().to_string()).filter(|x| !x.is_empty()).collect()
}

/// Expands folders into the scene files they hold.
fn expand_scenes(items: Vec<String>) -> Result<Vec<String>, CliError> {
    let mut out = Vec::new();
    for it in items {
        let p = Path::new(&it);
        if p.is_dir() {
            let mut files: Vec<String> = std::fs::read_dir(p)
                .map_err(|e| CliError::usage(format!("{it}: cannot list the folder: {e}")))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|f| matches!(f.extension().and_then(|e| e.to_str()), Some("ply" | "obj" | "gltf" | "glb")))
                .map(|f| f.display().to_string())
                .collect();
            files.sort();
            if files.is_empty() {
                return Err(CliError::usage(format!("{it}: folder holds no .ply/.obj/.gltf/.glb scene")));
            }
            out.extend(files);
        } else {
            out.push(it);
        }
    }
    Ok(out)
}

/// The preset named by `--preset`, `--quick` or `--full` (`default` when none): its name and,
/// for `real`, its scene folder.
fn resolve_preset(a: &StudyArgs) -> Result<(String, Option<String>), CliError> {
    let Some(p) = &a.preset else {
        let name = if a.quick {
            "quick"
        } else if a.full {
            "full"
        } else {
            "default"
        };
        return Ok((name.to_string(), None));
    };
    let name = p[0].as_str();
    match (name, p.get(1)) {
        ("quick" | "default" | "full", None) => Ok((name.to_string(), None)),
        ("quick" | "default" | "full", Some(d)) => {
            Err(CliError::usage(format!("--preset {name} {d}: only the `real` preset takes a folder")))
        }
        ("real", None) => Err(CliError::usage("--preset real DIR: give the folder of scene files")),
        ("real", Some(d)) => {
            if a.scenes.is_some() {
                return Err(CliError::usage("--preset real DIR takes its scenes from DIR: leave out --scenes"));
            }
            if !Path::new(d).is_dir() {
                return Err(CliError::usage(format!("--preset real {d}: not a folder")));
            }
            Ok(("real".to_string(), Some(d.clone())))
        }
        _ => Err(CliError::usage(format!("--preset {name}: expected quick, default, full or real DIR"))),
    }
}

pub fn study(a: StudyArgs) -> Result<(), CliError> {
    let (preset, real_dir) = resolve_preset(&a)?;
    let mut a = a;
    a.quick = preset == "quick";
    a.full = preset == "full";
    if let Some(d) = &real_dir {
        a.scenes = Some(d.clone());
    }
    let builders = crate::cmd_build::builder_names(&a.builders)?;
    let kernels = list(&a.kernels);
    let known: Vec<&str> =
        bvhq_study::runner::KERNELS.iter().chain(&bvhq_study::gpu_cells::GPU_KERNELS).copied().collect();
    for k in &kernels {
        if !known.contains(&k.as_str()) {
            return Err(CliError::usage(format!("--kernels: unknown kernel '{k}' ({})", known.join(", "))));
        }
    }
    if kernels.is_empty() {
        return Err(CliError::usage(format!("--kernels: give at least one of {}", known.join(", "))));
    }
    if let Some(r) = &a.rotated_kernels {
        let rk = list(r);
        if rk.is_empty() || rk.iter().any(|k| !kernels.contains(k)) {
            return Err(CliError::usage(format!(
                "--rotated-kernels {r}: give one or more of the measured kernels ({})",
                kernels.join(", ")
            )));
        }
    }
    if let Some(k) = a.rotated_ray_stride {
        if k == 0 || k > 1_000_000 {
            return Err(CliError::usage(format!("--rotated-ray-stride {k}: must be in 1..=1000000")));
        }
    }
    if ![8, 16, 32].contains(&a.simd_width) {
        return Err(CliError::usage(format!("--simd-width {}: must be 8, 16 or 32", a.simd_width)));
    }
    let widths = list(&a.widths)
        .iter()
        .map(|w| w.parse::<u32>().ok().filter(|w| [2, 4, 8].contains(w)))
        .collect::<Option<Vec<u32>>>()
        .filter(|w| w.contains(&2))
        .ok_or_else(|| CliError::usage(format!("--widths {}: give 2 and any of 4 and 8 (e.g. 2,4,8)", a.widths)))?;
    let wide_collapse: bvhq_build::wide::CollapseKind = a
        .wide_collapse
        .parse()
        .map_err(|e: bvhq_build::BuildError| CliError::usage(format!("--wide-collapse {}: {e}", a.wide_collapse)))?;
    let shard = match &a.shard {
        None => None,
        Some(s) => {
            let bad = || CliError::usage(format!("--shard {s}: expected K/N with 1 ≤ K ≤ N"));
            let (k, n) = s.split_once('/').ok_or_else(bad)?;
            let (k, n): (usize, usize) = (k.trim().parse().map_err(|_| bad())?, n.trim().parse().map_err(|_| bad())?);
            if k == 0 || n == 0 || k > n {
                return Err(bad());
            }
            Some((k, n))
        }
    };
    let scenes = match &a.scenes {
        Some(s) => expand_scenes(list(s))?,
        None => preset_scenes(a.quick, a.full),
    };
    if scenes.is_empty() {
        return Err(CliError::usage(format!(
            "--scenes '{}': no scene named (zoo specs, scene files or folders)",
            a.scenes.as_deref().unwrap_or("")
        )));
    }
    // Fail on a bad scene name before any work starts (the runner then opens every scene).
    for s in &scenes {
        if bvhq_scenes::zoo::parse_spec(s)?.is_none() && !Path::new(s).exists() {
            return Err(CliError::usage(format!(
                "{s}: no such scene file and not a zoo scene (see `bvhq scenes list`)"
            )));
        }
    }
    // (resolution, diffuse rays per pixel, timed repetitions, warm-up rounds): the default
    // set is sized to finish in well under 30 minutes on 2 cores.
    let (res, spp, reps, warmup) = if a.quick {
        ((64, 48), 4, 3, 1)
    } else if a.full {
        ((512, 384), 16, 7, 2)
    } else {
        ((96, 72), 4, 5, 1)
    };
    let res = match &a.res {
        Some(r) => parse_res(r)?,
        None => res,
    };
    let spp = a.rays_per_pixel.unwrap_or(spp);
    if spp == 0 || spp > 4096 {
        return Err(CliError::usage(format!("--rays-per-pixel {spp}: must be in 1..=4096")));
    }
    let reps = a.reps.unwrap_or(reps);
    if reps == 0 || reps > 1000 {
        return Err(CliError::usage(format!("--reps {reps}: must be in 1..=1000")));
    }
    let viewpoints = a.viewpoints.as_deref().map(list).unwrap_or_default();
    let rays =
        RayParams { kind: RayKind::Diffuse, width: res.0, height: res.1, spp, seed: a.seed, ..RayParams::default() };
    rays.check().map_err(CliError::usage)?;
    if !(a.target_ci.is_finite() && (0.0..1.0).contains(&a.target_ci)) {
        return Err(CliError::usage(format!("--target-ci {}: must be 0 (off) or a fraction in (0, 1)", a.target_ci)));
    }
    let max_reps = a.max_reps.unwrap_or(if a.target_ci > 0.0 { 4 * reps } else { reps });
    if max_reps < reps || max_reps > 10_000 {
        return Err(CliError::usage(format!("--max-reps {max_reps}: must be in {reps}..=10000 (at least --reps)")));
    }
    if a.max_reps.is_some() && a.target_ci == 0.0 {
        return Err(CliError::usage("--max-reps needs --target-ci (the repetitions adapt only to a target)"));
    }
    let timing = TimingParams {
        reps: reps as usize,
        warmup,
        target_ci: a.target_ci,
        max_reps: max_reps as usize,
        ..TimingParams::default()
    };
    let cfg = StudyConfig {
        scenes,
        builders,
        kernels,
        viewpoints,
        rays,
        simd_width: a.simd_width,
        timing,
        rotated: !a.no_rotated,
        rotated_kernels: match &a.rotated_kernels {
            Some(k) => list(k),
            None if a.full => Vec::new(),
            None => vec!["simd".to_string()],
        },
        rotated_ray_stride: match a.rotated_ray_stride {
            Some(k) => k,
            None if a.quick || a.full => 1,
            None => 4,
        },
        layout_test: !a.no_layout_test,
        layout_seed: 1,
        image_width: if a.quick { 64 } else { 128 },
        image_height: if a.quick { 48 } else { 96 },
        cost: bvhq_metrics::CostModel::default(),
        ray_builder: "binned_sah".into(),
        shard,
        out: a.out.clone(),
        metric_ray_seed_offset: bvhq_study::runner::METRIC_RAY_SEED_OFFSET,
        metric_ray_divisor: bvhq_study::runner::METRIC_RAY_DIVISOR,
        preset,
        widths,
        wide_collapse,
        gpu_variant: serde_json::from_value(serde_json::json!(a.gpu_variant)).map_err(|_| {
            CliError::usage(format!("--gpu-variant {}: expected speculative or while_while", a.gpu_variant))
        })?,
        gpu_resolution: {
            let (w, h) = parse_res(&a.gpu_res)
                .map_err(|_| CliError::usage(format!("--gpu-res {}: expected WxH, e.g. 1024x768", a.gpu_res)))?;
            [w, h]
        },
        gpu_block_size: a.gpu_block_size,
        gpu_library: a.gpu_lib.clone(),
    };
    let tree_files = match &a.trees {
        Some(dir) => crate::cmd_import::tree_files(dir)?,
        None => Vec::new(),
    };
    let run = bvhq_study::runner::run_study_with_trees(&cfg, &tree_files).map_err(|e| match e {
        StudyError::Input(m) => CliError::usage(m),
        StudyError::Run(m) => CliError::other(m),
    })?;
    let mut notices = unreadable_notices(&run.unreadable);
    if run.other_build_rows > 0 {
        notices.push(format!(
            "{} rows in {} come from other builds of bvhq and are not in this report (`bvhq report {}` shows every row).",
            run.other_build_rows,
            a.out.join("cells").display(),
            a.out.display()
        ));
    }
    if let Some(n) = bvhq_study::report::existing_csv_rows(&a.out) {
        if n > run.rows.len() {
            notices
                .push(format!("The results.csv this report replaces had {n} rows; this one has {}.", run.rows.len()));
        }
    }
    for n in &notices {
        eprintln!("bvhq: warning: {n}");
    }
    let images = bvhq_study::images::stored_images(&[a.out.as_path()]);
    let note = notes(&cfg) + &crate::cmd_import::trees_note(&tree_files, cfg.rotated);
    let summary = bvhq_study::report::write_report(&a.out, &run.rows, &note, &notices, &images)
        .map_err(|e| CliError::usage(format!("{}: cannot write the report: {e}", a.out.display())))?;
    print_main_table(&summary);
    println!("report: {}", a.out.join("report.html").display());
    Ok(())
}

fn notes(cfg: &StudyConfig) -> String {
    let rotated = if cfg.rotated {
        let kernels =
            if cfg.rotated_kernels.is_empty() { cfg.kernels.join(", ") } else { cfg.rotated_kernels.join(", ") };
        format!(" Rotated scenes (45° about (1,1,1)): kernels {kernels}, every {}-th ray.", cfg.rotated_ray_stride)
    } else {
        String::new()
    };
    let m = cfg.metric_rays();
    let preset = if cfg.preset.is_empty() { String::new() } else { format!("Preset: {}. ", cfg.preset) };
    format!(
        "{preset}Rays: {} {}×{} × {} spp, seed {}; SIMD width {}; throughput kernel {} rays in flight; {} timed repetitions per cell after {} warm-up round(s) (median, interleaved across builders){}; C_inn {}, C_tri {}.{rotated} Ray-distribution metrics (beyond the paper): a separate sample, {}×{} × {} spp, seed {}, never the timed rays.",
        cfg.rays.kind.name(),
        cfg.rays.width,
        cfg.rays.height,
        cfg.rays.spp,
        cfg.rays.seed,
        cfg.simd_width,
        bvhq_study::runner::THROUGHPUT_RAYS_IN_FLIGHT,
        cfg.timing.reps,
        cfg.timing.warmup,
        if cfg.timing.target_ci > 0.0 {
            format!(
                ", adapted until the median's bootstrap 95% interval is within ±{}% or {} repetitions",
                100.0 * cfg.timing.target_ci,
                cfg.timing.max_reps
            )
        } else {
            String::new()
        },
        cfg.cost.c_inn,
        cfg.cost.c_tri,
        m.width,
        m.height,
        m.spp,
        m.seed
    )
}

fn print_main_table(s: &bvhq_study::summary::Summary) {
    let f = |v: Option<f64>| v.map(|x| format!("{x:.3}")).unwrap_or("–".into());
    println!(
        "{:<10} {:>6} {:>8} {:>9} {:>13}   (correlation with ns/ray: average / minimum)",
        "kernel", "scenes", "SAH", "SAH+EPO", "SAH+EPO+LCV"
    );
    for a in &s.aggregates {
        println!(
            "{:<10} {:>6} {:>8} {:>9} {:>13}   average",
            a.kernel,
            a.scenes,
            f(a.mean_sah),
            f(a.mean_sah_epo),
            f(a.mean_sah_epo_lcv)
        );
        println!(
            "{:<10} {:>6} {:>8} {:>9} {:>13}   minimum",
            "",
            "",
            f(a.min_sah),
            f(a.min_sah_epo),
            f(a.min_sah_epo_lcv)
        );
    }
    println!("(in-sample, nested fits: the order of the columns holds by construction)");
    let mut kernels: Vec<&str> = s.validation_means.iter().map(|m| m.kernel.as_str()).collect();
    kernels.dedup();
    for k in kernels {
        let get = |model: &str| s.validation_means.iter().find(|m| m.kernel == k && m.model == model);
        let r = |model: &str| f(get(model).and_then(|m| m.loo_centred_r));
        println!(
            "{:<10} {:>6} {:>8} {:>9} {:>13}   average out of sample (leave one builder out, centred)",
            k,
            get("SAH").map(|m| m.scenes).unwrap_or(0),
            r("SAH"),
            r("SAH+EPO"),
            r("SAH+EPO+LCV")
        );
    }
}

/// One notice per unreadable row file, naming it.
fn unreadable_notices(unreadable: &[Unreadable]) -> Vec<String> {
    unreadable.iter().map(|u| format!("unreadable result cell left out: {u}")).collect()
}

/// The rows of a study folder and its unreadable row files; exit 2 for a path that is not one.
fn folder_rows(f: &Path) -> Result<bvhq_study::store::StoredRows, CliError> {
    if !f.is_dir() {
        return Err(CliError::usage(format!("{}: no such study folder", f.display())));
    }
    if !f.join("cells").is_dir() {
        return Err(CliError::usage(format!("{}: not a study folder (no cells/)", f.display())));
    }
    let store = bvhq_study::store::Store { root: f.to_path_buf() };
    store.rows().map_err(|e| CliError::usage(e.to_string()))
}

/// `bvhq report --compare A B`: |Δr| per scene, kernel and model between two runs.
fn compare(dirs: &[PathBuf], allow_fewer_rows: bool) -> Result<(), CliError> {
    let mut summaries = Vec::new();
    for d in dirs {
        let stored = folder_rows(d)?;
        if !stored.unreadable.is_empty() {
            for u in &stored.unreadable {
                eprintln!("bvhq: unreadable result cell: {u}");
            }
            if !allow_fewer_rows {
                return Err(CliError::usage(format!(
                    "{}: {} unreadable result cells; re-run the study, or pass --allow-fewer-rows to compare without them",
                    d.display(),
                    stored.unreadable.len()
                )));
            }
        }
        if stored.rows.is_empty() {
            return Err(CliError::usage(format!("{}: no result rows to compare", d.display())));
        }
        for w in bvhq_study::report::mixture_warnings(&stored.rows) {
            eprintln!("bvhq: warning: {}: {w}", d.display());
        }
        summaries.push(bvhq_study::summary::summarise(&stored.rows));
    }
    let rows = bvhq_study::out_of_sample::compare(&summaries[0], &summaries[1]);
    print!(
        "{}",
        bvhq_study::report::compare_text(&rows, &dirs[0].display().to_string(), &dirs[1].display().to_string())
    );
    Ok(())
}

pub fn report(a: ReportArgs) -> Result<(), CliError> {
    if let Some(dirs) = &a.compare {
        return compare(dirs, a.allow_fewer_rows);
    }
    let mut rows = Vec::new();
    let mut unreadable = Vec::new();
    for f in &a.folders {
        let stored = folder_rows(f)?;
        rows.extend(stored.rows);
        unreadable.extend(stored.unreadable);
    }
    bvhq_study::store::sort_rows(&mut rows);
    let out = a.out.clone().unwrap_or_else(|| a.folders[0].clone());
    let mut notices = unreadable_notices(&unreadable);
    let existing = bvhq_study::report::existing_csv_rows(&out);
    if let Some(n) = existing.filter(|&n| n > rows.len()) {
        notices.push(format!(
            "The results.csv this report replaces ({}) had {n} rows; this one has {}.",
            out.join("results.csv").display(),
            rows.len()
        ));
    }
    if !notices.is_empty() && !a.allow_fewer_rows {
        for n in &notices {
            eprintln!("bvhq: {n}");
        }
        return Err(CliError::usage(format!(
            "{}: report not written ({} unreadable result cells, {} rows readable{}); re-run the study to measure the missing cells again, or pass --allow-fewer-rows",
            out.display(),
            unreadable.len(),
            rows.len(),
            existing.map(|n| format!(", {n} in the existing results.csv")).unwrap_or_default()
        )));
    }
    let warnings = bvhq_study::report::mixture_warnings(&rows);
    for n in notices.iter().chain(&warnings) {
        eprintln!("bvhq: warning: {n}");
    }
    std::fs::create_dir_all(&out)
        .map_err(|e| CliError::usage(format!("{}: cannot make the report folder: {e}", out.display())))?;
    let folders: Vec<&Path> = a.folders.iter().map(|p| p.as_path()).collect();
    let images = bvhq_study::images::stored_images(&folders);
    let s = bvhq_study::report::write_report(
        &out,
        &rows,
        &format!("Merged from {} folder(s), {} rows.", a.folders.len(), rows.len()),
        &notices,
        &images,
    )
    .map_err(|e| CliError::usage(format!("{}: cannot write the report: {e}", out.display())))?;
    print_main_table(&s);
    println!("report: {}", out.join("report.html").display());
    Ok(())
}
