//! Build speed of the SBVH (Stich et al. 2009, default parameters: α 1e-5, 128 spatial bins,
//! spatial depth limit 48, leaves ≤ 8) beside sweep_sah on the same scene, in the same run.
//!
//! For each scene prints the median build time over `BVHQ_BENCH_REPS` (default 3) builds of
//! each builder, the ratio sbvh / sweep_sah, the SAH (C_inn 1.2, C_tri 1, distinct triangles
//! per leaf, computed here) and the duplicate fraction (references / triangles − 1), and a
//! hash of the sbvh tree so that two versions of the builder can be checked for equal trees.
//!
//! `cargo bench -p bvhq-build --bench sbvh -- [SCENE ...]`; scenes are `bvhq_scenes::open_scene`
//! specs (default `zoo:hair:20000:1 zoo:city:100000:1`).

use bvhq_build::make_builder;
use bvhq_core::stats::median;
use bvhq_core::{treefile, Bvh};
use std::time::Instant;

#[path = "common/mod.rs"]
mod common;
use common::sah;

/// FNV-1a of the tree file bytes (nodes and references).
fn tree_hash(bvh: &Bvh) -> u64 {
    let bytes = treefile::to_bytes(bvh, serde_json::json!({}));
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| (h ^ b as u64).wrapping_mul(0x100_0000_01b3))
}

fn main() {
    // cargo passes `--bench`; everything else not starting with '-' is a scene
    let mut scenes: Vec<String> = std::env::args().skip(1).filter(|a| !a.starts_with('-')).collect();
    if scenes.is_empty() {
        scenes = vec!["zoo:hair:20000:1".into(), "zoo:city:100000:1".into()];
    }
    let reps: usize = std::env::var("BVHQ_BENCH_REPS").ok().and_then(|s| s.parse().ok()).unwrap_or(3).max(1);
    println!("threads: {}, reps: {reps}", rayon::current_num_threads());
    println!(
        "{:<28} {:>9} {:>12} {:>10} {:>8} {:>9} {:>9} {:>8} {:>18}",
        "scene", "tris", "sweep ms", "sbvh ms", "ratio", "SAH sw", "SAH sbvh", "dup", "sbvh tree hash"
    );
    for spec in &scenes {
        let scene = match bvhq_scenes::open_scene(spec) {
            Ok(s) => s,
            Err(e) => {
                println!("{spec}: skipped ({e})");
                continue;
            }
        };
        let run = |name: &str| {
            let b = make_builder(name, &[]).expect("builder");
            let mut times = Vec::new();
            let mut last = None;
            for _ in 0..reps {
                let t0 = Instant::now();
                let bvh = b.build(&scene).expect("build");
                times.push(t0.elapsed().as_secs_f64() * 1e3);
                last = Some(bvh);
            }
            (median(&times), last.unwrap())
        };
        let (t_sweep, sweep) = run("sweep_sah");
        let (t_sbvh, sbvh) = run("sbvh");
        println!(
            "{:<28} {:>9} {:>12.1} {:>10.1} {:>8.2} {:>9.3} {:>9.3} {:>8.4} {:>18x}",
            spec,
            scene.triangle_count(),
            t_sweep,
            t_sbvh,
            t_sbvh / t_sweep,
            sah(&sweep),
            sah(&sbvh),
            sbvh.refs.len() as f64 / scene.triangle_count() as f64 - 1.0,
            tree_hash(&sbvh)
        );
    }
}
