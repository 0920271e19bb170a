//! Speed of the wide collapses beside the binary build they start from: for each scene and
//! thread count, the sweep_sah build time, the 8-wide greedy and DP collapse times (default
//! parameters) of that tree, and each collapse's time as a fraction of the build's.
//!
//! Scenes are PLY files of the shared scenes directory (`$BVHQ_SHARED/scenes`, else
//! `../shared/scenes` beside the repository), named by `BVHQ_COLLAPSE_SCENES` (comma-separated file stems,
//! default `stanford-dragon,bitterli-country-kitchen`); a missing one is skipped with a
//! message. Threads: 1 and 2, each in its own rayon pool. `BVHQ_BENCH_REPS` rounds (default
//! 7); a round times one build, one greedy and one DP collapse, interleaved so that a slow
//! spell of a shared machine hits all three alike, and the table shows medians over rounds.
//!
//! `cargo bench -p bvhq-build --bench collapse`

use bvhq_build::make_builder;
use bvhq_build::wide::{collapse, CollapseKind, CollapseParams};
use bvhq_core::stats::median;
use bvhq_core::Scene;

#[path = "common/mod.rs"]
mod common;
use std::time::Instant;

/// Milliseconds taken by `f`, and its result.
fn timed<T>(f: impl FnOnce() -> T) -> (f64, T) {
    let t0 = Instant::now();
    let r = f();
    (t0.elapsed().as_secs_f64() * 1e3, r)
}

fn bench(name: &str, scene: &Scene, threads: usize, reps: usize) {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("thread pool");
    let builder = make_builder("sweep_sah", &[]).expect("sweep_sah");
    let greedy8 = CollapseParams::new(CollapseKind::Greedy, 8);
    let dp8 = CollapseParams::new(CollapseKind::Dp, 8);
    let (mut t_build, mut t_greedy, mut t_dp) = (Vec::new(), Vec::new(), Vec::new());
    let mut wide_nodes = (0, 0);
    pool.install(|| {
        for _ in 0..reps {
            let (t, bvh) = timed(|| builder.build(scene).expect("build"));
            t_build.push(t);
            let (t, g) = timed(|| collapse(&bvh, &greedy8).expect("greedy collapse"));
            t_greedy.push(t);
            let (t, d) = timed(|| collapse(&bvh, &dp8).expect("dp collapse"));
            t_dp.push(t);
            wide_nodes = (g.nodes.len(), d.nodes.len());
        }
    });
    let (b, g, d) = (median(&t_build), median(&t_greedy), median(&t_dp));
    println!(
        "{:<26} {:>9} {:>3} {:>11.1} {:>10.1} {:>7.3} {:>10.1} {:>7.3} {:>9} {:>9}",
        name,
        scene.triangle_count(),
        threads,
        b,
        g,
        g / b,
        d,
        d / b,
        wide_nodes.0,
        wide_nodes.1
    );
}

fn main() {
    let names =
        std::env::var("BVHQ_COLLAPSE_SCENES").unwrap_or_else(|_| "stanford-dragon,bitterli-country-kitchen".into());
    let reps: usize = std::env::var("BVHQ_BENCH_REPS").ok().and_then(|s| s.parse().ok()).unwrap_or(7).max(1);
    let dir = common::shared_scenes();
    println!("scenes from {}, {reps} rounds, medians in ms", dir.display());
    println!(
        "{:<26} {:>9} {:>3} {:>11} {:>10} {:>7} {:>10} {:>7} {:>9} {:>9}",
        "scene", "tris", "thr", "sweep_sah", "greedy8", "ratio", "dp8", "ratio", "nodes g8", "nodes dp8"
    );
    for name in names.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        let path = dir.join(format!("{name}.ply"));
        let scene = match bvhq_scenes::load_scene(&path) {
            Ok(s) => s,
            Err(e) => {
                println!("{name}: skipped ({e})");
                continue;
            }
        };
        for threads in [1, 2] {
            bench(name, &scene, threads, reps);
        }
    }
}
