//! ns/ray of the scalar, SIMD and throughput kernels on real meshes, side by side with the `obvhs` crate's
//! BVH2 traversal on the same triangles and rays (and on the same tree: obvhs's tree converted
//! to our layout, which separates the kernel from the tree).
//!
//! Before criterion's runs, prints an interleaved comparison (median of 13 runs each, wall clock
//! and thread CPU time) with the ratios to the peer and between the kernels. Scenes from
//! /work/shared/scenes (or $BVHQ_SHARED/scenes); skipped with a message when absent. `BVHQ_BENCH_SCENES=tinybvh-bunny,stanford-dragon`
//! picks scenes (default: the bunny); `BVHQ_BENCH_TABLE_ONLY=1` prints only the interleaved table,
//! `BVHQ_BENCH_ROUNDS=N` sets its number of measured rounds (13).

use bvhq_core::{BuildInfo, Bvh, Node, Reference, Scene};
use bvhq_trace::{
    brute::median_split_tree, scalar::trace_rays, simd::trace_simd_with, throughput::trace_throughput_with,
    CounterSummary, Isa, Query, RayKind, RayParams, RaySet, SimdVariant, TraceLayout,
};
use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use obvhs::{bvh2::builder::build_bvh2_from_tris, ray::RayHit, triangle::Triangle, BvhBuildParams};
use std::path::PathBuf;
use std::time::{Duration, Instant};

fn scenes_dir() -> PathBuf {
    match std::env::var("BVHQ_SHARED") {
        Ok(s) => PathBuf::from(s).join("scenes"),
        Err(_) => PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/scenes")),
    }
}

/// Our tree for the scene: a registered SAH builder if there is one, else a median split.
fn our_tree(scene: &Scene) -> Bvh {
    for name in ["sweep_sah", "binned_sah"] {
        if let Ok(b) = bvhq_build::make_builder(name, &[]) {
            if let Ok(t) = b.build(scene) {
                return t;
            }
        }
    }
    median_split_tree(scene)
}

/// obvhs's BVH2 as a core tree (same boxes, same leaves).
fn from_obvhs(bvh: &obvhs::bvh2::Bvh2, scene: &Scene) -> Bvh {
    let mut nodes = Vec::with_capacity(bvh.nodes.len());
    let mut refs = Vec::new();
    for n in &bvh.nodes {
        let b = bvhq_core::Aabb::new(n.aabb.min.into(), n.aabb.max.into());
        if n.prim_count == 0 {
            nodes.push(Node::inner(b, n.first_index, n.first_index + 1));
        } else {
            let first = refs.len() as u32;
            for i in n.first_index..n.first_index + n.prim_count {
                let t = bvh.primitive_indices[i as usize];
                refs.push(Reference { tri: t, bounds: scene.triangle_bounds(t as usize) });
            }
            nodes.push(Node::leaf(b, first, n.prim_count));
        }
    }
    let mut info = BuildInfo::manual(scene);
    info.builder = "obvhs_medium".into();
    Bvh { nodes, refs, info }
}

struct Setup {
    name: String,
    rays: RaySet,
    ours: TraceLayout,
    obvhs_as_ours: TraceLayout,
    obvhs: obvhs::bvh2::Bvh2,
    /// Triangles in obvhs leaf order (no index indirection in its hot loop).
    obvhs_tris: Vec<Triangle>,
}

fn obvhs_trace(s: &Setup) -> usize {
    let mut hits = 0;
    let any = s.rays.query() == Query::Any;
    for r in &s.rays.rays {
        let ray = obvhs::ray::Ray::new(r.org.into(), r.dir.into(), r.t_min, r.t_max);
        if any {
            hits += !s.obvhs.ray_traverse_miss(ray, |ray, id| s.obvhs_tris[id].intersect(ray)) as usize;
        } else {
            let mut hit = RayHit::none();
            hits += s.obvhs.ray_traverse(ray, &mut hit, |ray, id| s.obvhs_tris[id].intersect(ray)) as usize;
        }
    }
    hits
}

fn setups() -> Vec<Setup> {
    let dir = scenes_dir();
    if !dir.exists() {
        eprintln!("bench trace: {} is absent, skipping", dir.display());
        return Vec::new();
    }
    let names = std::env::var("BVHQ_BENCH_SCENES").unwrap_or_else(|_| "tinybvh-bunny".into());
    let mut out = Vec::new();
    for name in names.split(',') {
        let scene = match bvhq_scenes::load_scene(&dir.join(format!("{name}.ply"))) {
            Ok(s) => s,
            Err(e) => {
                eprintln!("bench trace: cannot load {name}: {e}; skipping");
                continue;
            }
        };
        let tris: Vec<Triangle> = (0..scene.triangle_count())
            .map(|t| {
                let [a, b, c] = scene.triangle(t);
                Triangle { v0: a.into(), v1: b.into(), v2: c.into() }
            })
            .collect();
        let obvhs = build_bvh2_from_tris(&tris, BvhBuildParams::medium_build(), &mut Duration::default());
        let obvhs_tris: Vec<Triangle> = obvhs.primitive_indices.iter().map(|&i| tris[i as usize]).collect();
        let ob_core = from_obvhs(&obvhs, &scene);
        ob_core.validate(&scene).expect("converted obvhs tree is valid");
        let tree = our_tree(&scene);
        let ours = TraceLayout::from_bvh(&tree, &scene).unwrap();
        let obvhs_as_ours = TraceLayout::from_bvh(&ob_core, &scene).unwrap();
        for kind in [RayKind::Diffuse, RayKind::Primary] {
            let p = RayParams { kind, width: 160, height: 120, spp: 4, ..RayParams::default() };
            let rays = RaySet::generate(&scene, &tree, &p).unwrap();
            out.push(Setup {
                name: format!("{name}/{}", kind.name()),
                rays,
                ours: ours.clone(),
                obvhs_as_ours: obvhs_as_ours.clone(),
                obvhs: obvhs.clone(),
                obvhs_tris: obvhs_tris_clone(&obvhs_tris),
            });
        }
    }
    out
}

fn obvhs_tris_clone(t: &[Triangle]) -> Vec<Triangle> {
    t.to_vec()
}

type Run<'a> = (&'a str, Box<dyn Fn() -> usize + 'a>);

fn runs(s: &Setup) -> Vec<Run<'_>> {
    let q = s.rays.query();
    let isa = Isa::best();
    vec![
        ("bvhq_scalar(our tree)", Box::new(move || hits(&trace_rays(&s.ours, &s.rays.rays, q, false).hits))),
        ("bvhq_scalar(obvhs tree)", Box::new(move || hits(&trace_rays(&s.obvhs_as_ours, &s.rays.rays, q, false).hits))),
        ("obvhs_bvh2(obvhs tree)", Box::new(move || obvhs_trace(s))),
        (
            "bvhq_simd32_ww(our tree)",
            Box::new(move || {
                hits(&trace_simd_with(&s.ours, &s.rays.rays, q, 32, SimdVariant::WhileWhile, isa, false).0.hits)
            }),
        ),
        (
            "bvhq_throughput4(our tree)",
            Box::new(move || hits(&trace_throughput_with(&s.ours, &s.rays.rays, q, 4, false).hits)),
        ),
        (
            "bvhq_throughput8(our tree)",
            Box::new(move || hits(&trace_throughput_with(&s.ours, &s.rays.rays, q, 8, false).hits)),
        ),
    ]
}

fn hits(h: &[bvhq_trace::Hit]) -> usize {
    h.iter().filter(|h| h.is_hit()).count()
}

/// CPU time of the calling thread (Linux), which excludes the time the thread waits for a
/// core: on a shared machine a steadier measure than the wall clock. `None` elsewhere.
fn thread_cpu_ns() -> Option<f64> {
    #[cfg(target_os = "linux")]
    {
        let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
        // SAFETY: clock_gettime writes the timespec it is given.
        if unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) } == 0 {
            return Some(ts.tv_sec as f64 * 1e9 + ts.tv_nsec as f64);
        }
    }
    None
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

const WARMUP_ROUNDS: usize = 2;

fn interleaved_report(s: &Setup) {
    // Measured rounds: 13, or $BVHQ_BENCH_ROUNDS.
    let rounds = WARMUP_ROUNDS + std::env::var("BVHQ_BENCH_ROUNDS").ok().and_then(|v| v.parse().ok()).unwrap_or(13);
    let rs = runs(s);
    let n = s.rays.len() as f64;
    let mut wall = vec![Vec::new(); rs.len()];
    let mut cpu = vec![Vec::new(); rs.len()];
    for round in 0..rounds {
        for (i, (_, f)) in rs.iter().enumerate() {
            let c0 = thread_cpu_ns();
            let t0 = Instant::now();
            std::hint::black_box(f());
            let dt = t0.elapsed().as_nanos() as f64;
            if round >= WARMUP_ROUNDS {
                wall[i].push(dt / n);
                if let (Some(a), Some(b)) = (c0, thread_cpu_ns()) {
                    cpu[i].push((b - a) / n);
                }
            }
        }
    }
    let wall: Vec<f64> = wall.iter_mut().map(|v| median(v)).collect();
    let cpu: Vec<f64> = cpu.iter_mut().map(|v| if v.is_empty() { f64::NAN } else { median(v) }).collect();
    eprintln!(
        "== {} ({} rays), interleaved median of {} runs, single thread (wall clock | thread CPU time):",
        s.name,
        s.rays.len(),
        rounds - WARMUP_ROUNDS
    );
    for (((name, _), w), c) in rs.iter().zip(&wall).zip(&cpu) {
        eprintln!("   {name:<26} {w:>8.1} | {c:>8.1} ns/ray");
    }
    for (what, m) in [("wall", &wall), ("cpu", &cpu)] {
        eprintln!(
            "   {what:>4} ratios: bvhq_scalar/obvhs_bvh2 same tree {:.2}, our tree {:.2}; \
             bvhq_simd32_ww/obvhs_bvh2 {:.2}, bvhq_simd32_ww/bvhq_scalar {:.2}",
            m[1] / m[2],
            m[0] / m[2],
            m[3] / m[2],
            m[3] / m[0]
        );
        eprintln!(
            "   {what:>4} ratios: bvhq_throughput4/bvhq_scalar {:.2}, bvhq_throughput8/bvhq_scalar {:.2}",
            m[4] / m[0],
            m[5] / m[0]
        );
    }
    for (what, layout) in [("our tree", &s.ours), ("obvhs tree", &s.obvhs_as_ours)] {
        let c = CounterSummary::of(&trace_rays(layout, &s.rays.rays, s.rays.query(), true).counters.unwrap());
        eprintln!(
            "   per ray ({what}): {:.1} inner nodes, {:.1} leaves, {:.1} triangles",
            c.inner.mean, c.leaves.mean, c.tris.mean
        );
    }
}

fn bench(c: &mut Criterion) {
    let all = setups();
    for s in &all {
        interleaved_report(s);
    }
    if std::env::var_os("BVHQ_BENCH_TABLE_ONLY").is_some() {
        return;
    }
    for s in &all {
        let mut g = c.benchmark_group(&s.name);
        g.throughput(Throughput::Elements(s.rays.len() as u64));
        g.sample_size(10).warm_up_time(Duration::from_millis(500)).measurement_time(Duration::from_secs(3));
        for (name, f) in runs(s) {
            g.bench_function(name, |b| b.iter(&f));
        }
        g.finish();
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
