//! Build speed of the `agglo` builder (exact greedy agglomerative clustering, Walter et al.
//! 2008, then the SAH leaf collapse) at 1 and 2 threads, each in its own rayon pool.
//!
//! For each scene and thread count prints the median build time over `BVHQ_BENCH_REPS`
//! builds (default 3), the SAH (C_inn 1.2, C_tri 1, distinct triangles per leaf, computed
//! here) and a hash of the tree file bytes, which must not depend on the thread count.
//!
//! Scenes: the Stanford dragon from the shared scenes directory (`$BVHQ_SHARED/scenes`, else
//! `../shared/scenes` beside the repository; skipped with a message when absent) and the zoo's `scanned` scene at
//! one million triangles; other `bvhq_scenes::open_scene` specs may be given as arguments.
//!
//! `cargo bench -p bvhq-build --bench agglo [-- SCENE ...]`

use bvhq_build::make_builder;
use bvhq_core::stats::median;
use bvhq_core::{treefile, Bvh};
use std::time::Instant;

#[path = "common/mod.rs"]
mod common;
use common::sah;

/// FNV-1a of the tree file bytes (nodes and references).
/// The tree's content hash (its file bytes), to show that 1 and 2 threads give the same tree.
fn tree_hash(bvh: &Bvh) -> String {
    bvhq_core::hash::content_hash(&[&treefile::to_bytes(bvh, serde_json::json!({}))])
}

fn main() {
    // cargo passes `--bench`; everything else not starting with '-' is a scene
    let mut specs: Vec<String> = std::env::args().skip(1).filter(|a| !a.starts_with('-')).collect();
    if specs.is_empty() {
        specs = vec![
            common::shared_scenes().join("stanford-dragon.ply").to_string_lossy().into_owned(),
            "zoo:scanned:1000000:1".into(),
        ];
    }
    let reps: usize = std::env::var("BVHQ_BENCH_REPS").ok().and_then(|s| s.parse().ok()).unwrap_or(3).max(1);
    let builder = make_builder("agglo", &[]).expect("agglo");
    println!("reps: {reps}");
    println!("{:<28} {:>9} {:>8} {:>10} {:>10} {:>34}", "scene", "tris", "threads", "ms", "SAH", "tree hash");
    for spec in &specs {
        let scene = match bvhq_scenes::open_scene(spec) {
            Ok(s) => s,
            Err(e) => {
                println!("{spec}: skipped ({e})");
                continue;
            }
        };
        for threads in [1, 2] {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("thread pool");
            let mut times = Vec::new();
            let mut last = None;
            for _ in 0..reps {
                let t0 = Instant::now();
                let bvh = pool.install(|| builder.build(&scene)).expect("build");
                times.push(t0.elapsed().as_secs_f64() * 1e3);
                last = Some(bvh);
            }
            let bvh = last.expect("at least one build");
            println!(
                "{:<28} {:>9} {:>8} {:>10.1} {:>10.4} {:>34}",
                scene.name,
                scene.triangle_count(),
                threads,
                median(&times),
                sah(&bvh),
                tree_hash(&bvh)
            );
        }
    }
}
