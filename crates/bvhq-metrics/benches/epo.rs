//! EPO speed: exact EPO for sweep_sah and lbvh trees of zoo scenes, single-threaded and with
//! every core, beside the sweep_sah build time of the same scene (the ratio of the two is
//! printed; the hair scene shows that memory stays bounded under heavy overlap).
//!
//! Environment (all optional):
//! - `BVHQ_EPO_BENCH_KINDS` (default `scanned,atrium,hair`): zoo kinds,
//! - `BVHQ_EPO_BENCH_SIZES` (default `100000,1000000`): triangle budgets,
//! - `BVHQ_EPO_BENCH_THREADS` (default: all cores): the "many threads" pool size,
//! - `BVHQ_EPO_BENCH_CRITERION_MAX` (default 200000): criterion runs only for budgets up to
//!   this; every size is also timed by hand for the table printed at the end: median of
//!   `BVHQ_EPO_BENCH_RUNS` (3) runs up to 200K triangles, `BVHQ_EPO_BENCH_RUNS_LARGE` (1) above.

use bvhq_build::make_builder;
use bvhq_core::{Bvh, Scene};
use bvhq_metrics::epo::{end_point_overlap, end_point_overlap_monte_carlo, MonteCarloParams};
use bvhq_metrics::CostModel;
use criterion::Criterion;
use std::time::{Duration, Instant};

fn env_list(name: &str, default: &str) -> Vec<String> {
    std::env::var(name).unwrap_or_else(|_| default.to_string()).split(',').map(|s| s.trim().to_string()).collect()
}

#[path = "common/mod.rs"]
mod common;
use common::{median, peak_rss_mib};

fn time_it<T>(f: impl FnOnce() -> T) -> (T, f64) {
    let t = Instant::now();
    let r = f();
    (r, t.elapsed().as_secs_f64())
}

struct Row {
    scene: String,
    triangles: usize,
    builder: String,
    build_s: f64,
    sweep_build_s: Option<f64>,
    epo: f64,
    epo_1t_s: f64,
    epo_nt_s: f64,
    mc_s: f64,
    mc: (f64, f64),
    rss_mib: Option<f64>,
}

fn main() {
    let mut criterion =
        Criterion::default().sample_size(10).measurement_time(Duration::from_secs(5)).configure_from_args();
    let kinds = env_list("BVHQ_EPO_BENCH_KINDS", "scanned,atrium,hair");
    let sizes: Vec<usize> =
        env_list("BVHQ_EPO_BENCH_SIZES", "100000,1000000").iter().map(|s| s.parse().expect("a size")).collect();
    let criterion_max: usize =
        std::env::var("BVHQ_EPO_BENCH_CRITERION_MAX").ok().and_then(|s| s.parse().ok()).unwrap_or(200_000);
    let threads: usize = std::env::var("BVHQ_EPO_BENCH_THREADS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1));
    let runs_small: usize = std::env::var("BVHQ_EPO_BENCH_RUNS").ok().and_then(|s| s.parse().ok()).unwrap_or(3);
    let runs_large: usize = std::env::var("BVHQ_EPO_BENCH_RUNS_LARGE").ok().and_then(|s| s.parse().ok()).unwrap_or(1);
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    let many = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
    let cost = CostModel::default();
    let mut rows = Vec::new();
    for kind in &kinds {
        for &size in &sizes {
            let scene: Scene = match bvhq_scenes::zoo::generate(kind, size, 1) {
                Ok(s) => s,
                Err(e) => {
                    eprintln!("skipping zoo:{kind}:{size}: {e}");
                    continue;
                }
            };
            let mut sweep_build_s = None;
            for builder_name in ["sweep_sah", "lbvh"] {
                let Ok(builder) = make_builder(builder_name, &[]) else {
                    eprintln!("skipping {builder_name}: not registered");
                    continue;
                };
                let (bvh, build_s): (Bvh, f64) = many.install(|| time_it(|| builder.build(&scene).expect("build")));
                if builder_name == "sweep_sah" {
                    sweep_build_s = Some(build_s);
                }
                let label = format!("{kind}-{}", scene.triangle_count());
                if scene.triangle_count() <= criterion_max {
                    let mut g = criterion.benchmark_group(format!("epo/{label}"));
                    g.bench_function(format!("{builder_name}/1thread"), |b| {
                        b.iter(|| one.install(|| end_point_overlap(&bvh, &scene, cost, None)))
                    });
                    g.bench_function(format!("{builder_name}/{threads}threads"), |b| {
                        b.iter(|| many.install(|| end_point_overlap(&bvh, &scene, cost, None)))
                    });
                    g.finish();
                }
                let runs = if scene.triangle_count() <= criterion_max.max(200_000) { runs_small } else { runs_large };
                let mut t1 = Vec::new();
                let mut tn = Vec::new();
                let mut epo = 0.0;
                for _ in 0..runs {
                    let (e, s) = time_it(|| many.install(|| end_point_overlap(&bvh, &scene, cost, None)));
                    tn.push(s);
                    epo = e.total;
                }
                for _ in 0..runs {
                    t1.push(time_it(|| one.install(|| end_point_overlap(&bvh, &scene, cost, None))).1);
                }
                let params = MonteCarloParams { samples: 1_000_000, seed: 1 };
                let (mc, mc_s) =
                    time_it(|| many.install(|| end_point_overlap_monte_carlo(&bvh, &scene, cost, params, None)));
                let row = Row {
                    scene: kind.clone(),
                    triangles: scene.triangle_count(),
                    builder: builder_name.to_string(),
                    build_s,
                    sweep_build_s,
                    epo,
                    epo_1t_s: median(t1),
                    epo_nt_s: median(tn),
                    mc_s,
                    mc: (mc.estimate, mc.std_error),
                    rss_mib: peak_rss_mib(),
                };
                eprintln!(
                    "{} {} {}: EPO {:.4} in {:.3} s (1 thread) / {:.3} s ({threads} threads), build {:.3} s",
                    row.scene, row.triangles, row.builder, row.epo, row.epo_1t_s, row.epo_nt_s, row.build_s
                );
                rows.push(row);
            }
        }
    }
    criterion.final_summary();
    println!("\nEPO timings (medians of {runs_small} runs up to 200K triangles, {runs_large} above; {threads} threads = all cores unless BVHQ_EPO_BENCH_THREADS)");
    println!(
        "{:<10} {:>9} {:<10} {:>9} {:>8} {:>9} {:>9} {:>10} {:>9} {:>18} {:>9}",
        "scene",
        "tris",
        "builder",
        "build s",
        "EPO",
        "1T s",
        format!("{threads}T s"),
        "NT/sweep",
        "MC1M s",
        "MC ± se",
        "peakMiB"
    );
    for r in &rows {
        println!(
            "{:<10} {:>9} {:<10} {:>9.3} {:>8.4} {:>9.3} {:>9.3} {:>10} {:>9.3} {:>18} {:>9}",
            r.scene,
            r.triangles,
            r.builder,
            r.build_s,
            r.epo,
            r.epo_1t_s,
            r.epo_nt_s,
            r.sweep_build_s.map(|b| format!("{:.2}", r.epo_nt_s / b)).unwrap_or_else(|| "-".into()),
            r.mc_s,
            format!("{:.4}±{:.4}", r.mc.0, r.mc.1),
            r.rss_mib.map(|m| format!("{m:.0}")).unwrap_or_else(|| "-".into()),
        );
    }
}
