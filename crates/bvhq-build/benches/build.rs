//! Build speed of the foundation builders (lbvh, sweep_sah, binned_sah) beside obvhs 0.4's
//! PLOC presets (obvhs has no binned or sweep SAH builder), on the same triangles, on one
//! thread and on all cores.
//!
//! Scenes: the zoo's `scanned` at 100K and 1.3M triangles (icospheres of 82K / 1.3M if the
//! zoo is unavailable) and `stanford-dragon.ply` from the shared scenes when present.
//!
//! First prints a table of medians over `BVHQ_BENCH_REPS` (default 5) timed builds per
//! builder: ms, Mtris/s, SAH (C_inn 1.2, C_tri 1, computed here the same way for every tree)
//! and the speed ratio to obvhs' `fastest_build` in the same run; set `BVHQ_BENCH_REPS=0` to
//! skip it. Then criterion groups `build/<scene>/<threads>t` (10 samples each), unless
//! `BVHQ_BENCH_TABLE_ONLY` is set.
//!
//! `cargo bench -p bvhq-build --bench build`; `BVHQ_BENCH_BUILDERS=lbvh,sweep_sah` keeps only
//! the builders named.

use bvhq_build::builders::binned_sah::{BinnedSah, BinnedSahParams};
use bvhq_build::builders::lbvh::{Lbvh, LbvhParams};
use bvhq_build::builders::sweep_sah::{SweepSah, SweepSahParams};
use bvhq_build::Builder;
use bvhq_core::{Aabb, Bvh, NodeKind, Scene};
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use obvhs::bvh2::builder::build_bvh2_from_tris;
use obvhs::bvh2::Bvh2;
use obvhs::triangle::Triangle;
use obvhs::BvhBuildParams;
use std::time::{Duration, Instant};

fn area(b: &Aabb) -> f64 {
    if b.is_empty() {
        return 0.0;
    }
    let d = (b.max - b.min).as_dvec3();
    2.0 * (d.x * d.y + d.y * d.z + d.z * d.x)
}

/// SAH of a bvhq tree (C_inn 1.2, C_tri 1).
fn sah_bvhq(bvh: &Bvh) -> f64 {
    let mut total = 0.0;
    for n in &bvh.nodes {
        total += match n.kind {
            NodeKind::Inner { .. } => 1.2 * area(&n.bounds),
            NodeKind::Leaf { count, .. } => count as f64 * area(&n.bounds),
        };
    }
    total / area(&bvh.nodes[0].bounds)
}

/// SAH of an obvhs tree, walking from its root (C_inn 1.2, C_tri 1).
fn sah_obvhs(bvh: &Bvh2) -> f64 {
    let to_aabb = |i: usize| {
        let a = bvh.nodes[i].aabb;
        Aabb::new(a.min.into(), a.max.into())
    };
    let mut total = 0.0;
    let mut stack = vec![0usize];
    while let Some(i) = stack.pop() {
        let n = &bvh.nodes[i];
        if n.prim_count == 0 {
            total += 1.2 * area(&to_aabb(i));
            stack.push(n.first_index as usize);
            stack.push(n.first_index as usize + 1);
        } else {
            total += n.prim_count as f64 * area(&to_aabb(i));
        }
    }
    total / area(&to_aabb(0))
}

fn obvhs_triangles(scene: &Scene) -> Vec<Triangle> {
    (0..scene.triangle_count())
        .map(|t| {
            let [a, b, c] = scene.triangle(t);
            Triangle { v0: a.into(), v1: b.into(), v2: c.into() }
        })
        .collect()
}

/// A tree from either library.
enum Tree {
    Ours(Bvh),
    Peer(Bvh2),
}

impl Tree {
    fn sah(&self) -> f64 {
        match self {
            Tree::Ours(b) => sah_bvhq(b),
            Tree::Peer(b) => sah_obvhs(b),
        }
    }
}

/// A builder under test: a name and its build over one scene.
struct Contender {
    name: &'static str,
    build: Box<dyn Fn() -> Tree + Sync>,
}

fn contenders(scene: &'static Scene) -> Vec<Contender> {
    let ours = |name: &'static str, b: Box<dyn Builder>| Contender {
        name,
        build: Box::new(move || Tree::Ours(b.build(scene).expect("build"))),
    };
    let tris: &'static [Triangle] = Box::leak(obvhs_triangles(scene).into_boxed_slice());
    let peer = |name: &'static str, params: BvhBuildParams| Contender {
        name,
        build: Box::new(move || {
            let mut core_time = Duration::ZERO;
            Tree::Peer(build_bvh2_from_tris(tris, params, &mut core_time))
        }),
    };
    let all = vec![
        ours("lbvh", Box::new(Lbvh::new(LbvhParams::default()))),
        ours("binned_sah", Box::new(BinnedSah::new(BinnedSahParams::default()))),
        ours("sweep_sah", Box::new(SweepSah::new(SweepSahParams::default()))),
        peer("obvhs_ploc_fastest", BvhBuildParams::fastest_build()),
        peer("obvhs_ploc_very_fast", BvhBuildParams::very_fast_build()),
    ];
    // BVHQ_BENCH_BUILDERS=lbvh,obvhs_ploc_fastest keeps only those (the table's ratio needs
    // obvhs_ploc_fastest).
    match std::env::var("BVHQ_BENCH_BUILDERS") {
        Ok(list) => all.into_iter().filter(|c| list.split(',').any(|n| n.trim() == c.name)).collect(),
        Err(_) => all,
    }
}

fn scenes() -> Vec<&'static Scene> {
    let zoo_or = |budget: usize, fallback_subdiv: u32| {
        bvhq_scenes::zoo::generate("scanned", budget, 1).unwrap_or_else(|e| {
            eprintln!("zoo unavailable ({e}); using an icosphere");
            bvhq_core::testing::icosphere(fallback_subdiv)
        })
    };
    let mut out = vec![zoo_or(100_000, 6), zoo_or(1_300_000, 8)];
    let dir = std::env::var("BVHQ_SHARED")
        .map(|s| std::path::PathBuf::from(s).join("scenes"))
        .unwrap_or_else(|_| concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/scenes").into());
    let dragon = dir.join("stanford-dragon.ply");
    match bvhq_scenes::load_scene(&dragon) {
        Ok(s) => out.push(s),
        Err(e) => eprintln!("skipping the dragon: {e}"),
    }
    out.into_iter().map(|s| &*Box::leak(Box::new(s))).collect()
}

fn thread_counts() -> Vec<usize> {
    let all = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    if all > 1 {
        vec![1, all]
    } else {
        vec![1]
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}

fn print_table(scenes: &[&'static Scene]) {
    let reps: usize = std::env::var("BVHQ_BENCH_REPS").ok().and_then(|s| s.parse().ok()).unwrap_or(5);
    if reps == 0 {
        return;
    }
    println!("\nmedian of {reps} builds; ratio = speed / obvhs_ploc_fastest speed in the same pool");
    println!("{:<28} {:>3} {:<22} {:>9} {:>9} {:>8} {:>7}", "scene", "thr", "builder", "ms", "Mtris/s", "SAH", "ratio");
    for scene in scenes {
        let cs = contenders(scene);
        for threads in thread_counts() {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            let mut rows = Vec::new();
            for c in &cs {
                let mut times = Vec::new();
                let mut sah = 0.0;
                for _ in 0..reps {
                    let t = Instant::now();
                    let tree = pool.install(|| (c.build)());
                    times.push(t.elapsed().as_secs_f64());
                    sah = tree.sah();
                }
                rows.push((c.name, median(times), sah));
            }
            let peer = rows.iter().find(|r| r.0 == "obvhs_ploc_fastest").map_or(f64::NAN, |r| r.1);
            for (name, t, sah) in rows {
                let n = scene.triangle_count() as f64;
                println!(
                    "{:<28} {:>3} {:<22} {:>9.1} {:>9.2} {:>8.2} {:>7.2}",
                    format!("{} ({}K)", scene.name, scene.triangle_count() / 1000),
                    threads,
                    name,
                    1e3 * t,
                    n / t / 1e6,
                    sah,
                    peer / t
                );
            }
        }
    }
    println!();
}

fn bench_builds(c: &mut Criterion) {
    let scenes = scenes();
    print_table(&scenes);
    if std::env::var_os("BVHQ_BENCH_TABLE_ONLY").is_some() {
        return;
    }
    for scene in &scenes {
        let cs = contenders(scene);
        for threads in thread_counts() {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            let mut group = c.benchmark_group(format!("build/{}/{}t", scene.name, threads));
            group.sample_size(10).warm_up_time(Duration::from_millis(500)).measurement_time(Duration::from_secs(2));
            group.throughput(Throughput::Elements(scene.triangle_count() as u64));
            for contender in &cs {
                group.bench_function(BenchmarkId::from_parameter(contender.name), |b| {
                    b.iter_with_large_drop(|| pool.install(|| (contender.build)()))
                });
            }
            group.finish();
        }
    }
}

criterion_group!(benches, bench_builds);
criterion_main!(benches);
