//! The EPO timing table of the README: exact EPO (Aila, Karras & Laine 2013, Eq. 3) of
//! sweep_sah and lbvh trees of zoo scenes, with one thread and with `BVHQ_EPO_THREADS`
//! (default 2), beside the sweep_sah build time of the same scene (with the many-thread pool).
//! Prints a markdown table (and progress lines on stderr).
//!
//! `cargo run --release -p bvhq-metrics --example epo_table`, environment (all optional):
//! - `BVHQ_EPO_KINDS`: comma-separated zoo kinds (default: every kind, `bvhq scenes list`),
//! - `BVHQ_EPO_SIZES`: triangle budgets (default `100000,1000000`),
//! - `BVHQ_EPO_LARGE_KINDS`: kinds also measured at budgets above 200K (default: all),
//! - `BVHQ_EPO_THREADS`: the many-thread pool size (default 2),
//! - `BVHQ_EPO_RUNS`: timed runs per cell, median reported (default 3 up to 200K, 1 above),
//! - `BVHQ_EPO_ONE_THREAD_MAX`: time one thread only for budgets up to this (default: all),
//! - `BVHQ_EPO_BY_NODE`: also time the per-node formulation (`node_overlap_areas_by_node`)
//!   with many threads, for budgets up to this (default 0: not timed).
//!
//! Each cell checks that the one- and many-thread results are bitwise equal.

use bvhq_build::make_builder;
use bvhq_metrics::epo::{end_point_overlap, node_overlap_areas_by_node};
use bvhq_metrics::CostModel;
use std::time::Instant;

fn env_or(name: &str, default: &str) -> String {
    std::env::var(name).unwrap_or_else(|_| default.to_string())
}

fn list(s: &str) -> Vec<String> {
    s.split(',').map(|x| x.trim().to_string()).filter(|x| !x.is_empty()).collect()
}

#[path = "../benches/common/mod.rs"]
mod common;
use common::{median, peak_rss_mib};

fn timed<T>(f: impl FnOnce() -> T) -> (T, f64) {
    let t = Instant::now();
    let r = f();
    (r, t.elapsed().as_secs_f64())
}

fn main() {
    let all_kinds: Vec<String> = bvhq_scenes::zoo::kinds().iter().map(|k| k.name.to_string()).collect();
    let kinds = std::env::var("BVHQ_EPO_KINDS").map(|s| list(&s)).unwrap_or_else(|_| all_kinds.clone());
    let large_kinds = std::env::var("BVHQ_EPO_LARGE_KINDS").map(|s| list(&s)).unwrap_or(all_kinds);
    let sizes: Vec<usize> = list(&env_or("BVHQ_EPO_SIZES", "100000,1000000"))
        .iter()
        .map(|s| s.parse().expect("BVHQ_EPO_SIZES: a list of triangle counts"))
        .collect();
    let threads: usize = env_or("BVHQ_EPO_THREADS", "2").parse().expect("BVHQ_EPO_THREADS: a thread count");
    let runs: Option<usize> = std::env::var("BVHQ_EPO_RUNS").ok().map(|s| s.parse().expect("BVHQ_EPO_RUNS"));
    let by_node_max: usize = env_or("BVHQ_EPO_BY_NODE", "0").parse().expect("BVHQ_EPO_BY_NODE");
    let one_thread_max: usize =
        env_or("BVHQ_EPO_ONE_THREAD_MAX", &usize::MAX.to_string()).parse().expect("BVHQ_EPO_ONE_THREAD_MAX");
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    let many = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
    let cost = CostModel::default();
    let by_node_col = if by_node_max > 0 { format!(" per-node {threads}T s |") } else { String::new() };
    let mut table = vec![
        format!(
            "| scene | triangles | tree | EPO | EPO 1T s | EPO {threads}T s | sweep_sah build {threads}T s | EPO {threads}T / build | peak RSS MiB |{by_node_col}"
        ),
        format!("|---|---:|---|---:|---:|---:|---:|---:|---:|{}", if by_node_max > 0 { "---:|" } else { "" }),
    ];
    for &size in &sizes {
        for kind in &kinds {
            if size > 200_000 && !large_kinds.contains(kind) {
                continue;
            }
            let scene = match bvhq_scenes::zoo::generate(kind, size, 1) {
                Ok(s) => s,
                Err(e) => {
                    eprintln!("skipping zoo:{kind}:{size}:1: {e}");
                    continue;
                }
            };
            let tris = scene.triangle_count();
            let runs = runs.unwrap_or(if size <= 200_000 { 3 } else { 1 });
            let mut sweep_build = f64::NAN;
            for builder_name in ["sweep_sah", "lbvh"] {
                let builder = make_builder(builder_name, &[]).expect("a registered builder");
                let (bvh, build_s) = many.install(|| timed(|| builder.build(&scene).expect("build")));
                if builder_name == "sweep_sah" {
                    sweep_build = build_s;
                }
                let (mut t1, mut tn) = (Vec::new(), Vec::new());
                let (mut e1, mut en) = (None, None);
                for _ in 0..runs {
                    let (e, s) = timed(|| many.install(|| end_point_overlap(&bvh, &scene, cost, None)));
                    tn.push(s);
                    en = Some(e);
                    if size <= one_thread_max {
                        let (e, s) = timed(|| one.install(|| end_point_overlap(&bvh, &scene, cost, None)));
                        t1.push(s);
                        e1 = Some(e);
                    }
                }
                let en = en.unwrap();
                if let Some(e1) = e1 {
                    assert_eq!(e1, en, "{kind} {size} {builder_name}: 1 and {threads} threads differ");
                } else {
                    t1.push(f64::NAN);
                }
                let by_node = if tris <= by_node_max {
                    let (_, s) = timed(|| many.install(|| node_overlap_areas_by_node(&bvh, &scene, None)));
                    format!(" {s:.2} |")
                } else if by_node_max > 0 {
                    " - |".to_string()
                } else {
                    String::new()
                };
                let (t1, tn) = (median(t1), median(tn));
                let rss = peak_rss_mib().map_or("-".to_string(), |m| format!("{m:.0}"));
                let line = format!(
                    "| {kind} | {tris} | {builder_name} | {:.4} | {t1:.2} | {tn:.2} | {sweep_build:.2} | {:.2} | {rss} |{by_node}",
                    en.total,
                    tn / sweep_build
                );
                eprintln!("{line}");
                table.push(line);
            }
        }
    }
    println!("{}", table.join("\n"));
}
