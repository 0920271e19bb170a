//! `bvhq scenes list|gen|info`.

use crate::error::CliError;
use bvhq_scenes::zoo;
use clap::{Args, Subcommand};
use std::path::PathBuf;

#[derive(Subcommand)]
pub enum ScenesCommand {
    /// List the built-in procedural scene kinds.
    List,
    /// Generate a built-in scene and write it as binary PLY or OBJ, by the extension of --out
    /// (with its .views.json beside it).
    Gen(GenArgs),
    /// Describe a scene file or zoo scene: triangles, bounds, area, degenerate triangles, views,
    /// and shape statistics (area spread, axis-facing surface, slivers, tessellation).
    Info(InfoArgs),
}

#[derive(Args)]
pub struct GenArgs {
    /// Zoo kind (see `bvhq scenes list`).
    pub kind: String,
    /// Triangle budget (the scene lands close to it).
    #[arg(long, default_value_t = 100_000)]
    pub budget: usize,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Output path: `.ply` (binary little-endian PLY) or `.obj` (Wavefront OBJ).
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Args)]
pub struct InfoArgs {
    /// A scene file (.obj, .ply, .gltf, .glb) or `zoo:KIND[:BUDGET[:SEED]]`.
    pub scene: String,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

pub fn run(cmd: ScenesCommand) -> Result<(), CliError> {
    match cmd {
        ScenesCommand::List => {
            println!("{:<14} {:<28} {:>10}  summary", "kind", "paper family", "budget");
            for k in zoo::kinds() {
                println!("{:<14} {:<28} {:>10}  {}", k.name, k.family, k.default_budget, k.summary);
            }
            Ok(())
        }
        ScenesCommand::Gen(a) => {
            // The format follows the extension, so that the file reads back as what it says.
            let ext = a.out.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).unwrap_or_default();
            let write: fn(&std::path::Path, &bvhq_core::Scene) -> std::io::Result<()> = match ext.as_str() {
                "ply" => bvhq_scenes::ply::write_binary,
                "obj" => bvhq_scenes::obj::write,
                _ => {
                    return Err(CliError::usage(format!(
                        "{}: bvhq scenes gen writes .ply or .obj files, not '.{ext}'",
                        a.out.display()
                    )))
                }
            };
            let scene = zoo::generate(&a.kind, a.budget, a.seed)?;
            let views_path = a.out.with_extension("views.json");
            write(&a.out, &scene).map_err(|e| CliError::other(format!("{}: cannot write: {e}", a.out.display())))?;
            if let Err(e) = bvhq_scenes::views::write(&views_path, &scene) {
                // never leave a scene without the views it was generated with
                let _ = std::fs::remove_file(&a.out);
                return Err(CliError::other(format!("{}: cannot write: {e}", views_path.display())));
            }
            println!(
                "wrote {} ({} triangles, {} viewpoints, hash {})",
                a.out.display(),
                scene.triangle_count(),
                scene.viewpoints.len(),
                scene.hash()
            );
            Ok(())
        }
        ScenesCommand::Info(a) => {
            let scene = bvhq_scenes::open_scene(&a.scene)?;
            let info = scene.info();
            let shape = bvhq_scenes::shape::shape(&scene);
            if a.json {
                let mut v = serde_json::to_value(&info).map_err(|e| CliError::other(e.to_string()))?;
                v["shape"] = serde_json::to_value(&shape).map_err(|e| CliError::other(e.to_string()))?;
                println!("{}", serde_json::to_string_pretty(&v).map_err(|e| CliError::other(e.to_string()))?);
            } else {
                println!("name        {}", info.name);
                println!("source      {}", info.source);
                println!("hash        {}", info.hash);
                println!("triangles   {}", info.triangles);
                println!("vertices    {}", info.vertices);
                println!("degenerate  {}", info.degenerate_triangles);
                println!("bounds      {:?} .. {:?}", info.bounds.min.to_array(), info.bounds.max.to_array());
                println!("area        {:.6e}", info.total_area);
                println!("viewpoints  {}", info.viewpoints.join(", "));
                println!("shape       (non-degenerate triangles; see docs/results.md, zoo kinds and real meshes)");
                println!("  area CV                 {:.3}", shape.area_cv);
                println!("  area spread p99/p1      10^{:.2}", shape.area_log_spread);
                println!("  axis-facing area        {:.3}", shape.axis_facing_area);
                println!("  median aspect           {:.2}", shape.median_aspect);
                println!("  median box SA / area    {:.2}", shape.median_box_over_area);
                println!("  extent / median edge    {:.0}", shape.extent_over_edge);
            }
            Ok(())
        }
    }
}
