//! Build time and SAH of the bottom-up builders (agglo, ploc, reinsertion) beside obvhs' PLOC
//! and reinsertion optimiser on the same triangles: zoo "scanned" scenes of 100K and 1M
//! triangles (`BVHQ_BENCH_SIZES=100000,1000000` to change). SAH is computed the same way for
//! every tree (C_inn = 1.2, C_tri = 1.0) after the same SAH leaf collapse (bvhq's, uncapped):
//! obvhs' trees are converted to bvhq trees outside the timed part.
//!
//! Run: `cargo bench -p bvhq-build --bench bottom_up` (agglo on 1M triangles takes seconds per
//! build; `-- ploc` to run a subset).

use bvhq_build::optimize::leaf_collapse::{collapse_leaves, sah};
use bvhq_build::{make_builder, Builder};
use bvhq_core::{Aabb, BuildInfo, Bvh, Node, Reference, Scene};
use criterion::{criterion_group, criterion_main, Criterion};
use obvhs::bvh2::{reinsertion::ReinsertionOptimizer, Bvh2};
use obvhs::ploc::{PlocBuilder, PlocSearchDistance, SortPrecision};
use std::time::Duration;

fn scene_of(n: usize) -> Scene {
    match bvhq_scenes::zoo::generate("scanned", n, 1) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("zoo scene unavailable ({e}); using a random soup");
            bvhq_core::testing::random_soup(n, 0.01, 1)
        }
    }
}

fn obvhs_boxes(scene: &Scene) -> Vec<obvhs::aabb::Aabb> {
    (0..scene.triangle_count())
        .map(|t| {
            let b = scene.triangle_bounds(t);
            obvhs::aabb::Aabb::new(b.min.into(), b.max.into())
        })
        .collect()
}

fn obvhs_ploc(boxes: &[obvhs::aabb::Aabb]) -> Bvh2 {
    PlocBuilder::with_capacity(boxes.len()).build(
        PlocSearchDistance::Medium,
        boxes,
        (0..boxes.len() as u32).collect(),
        SortPrecision::U64,
        0,
    )
}

/// obvhs' tree as a bvhq tree (one reference per primitive of each leaf).
fn from_obvhs(scene: &Scene, tree: &Bvh2) -> Bvh {
    let mut nodes = Vec::with_capacity(tree.nodes.len());
    let mut refs = Vec::with_capacity(scene.triangle_count());
    let mut stack: Vec<(u32, Option<(usize, bool)>)> = vec![(0, None)];
    while let Some((i, patch)) = stack.pop() {
        let index = nodes.len() as u32;
        if let Some((p, right)) = patch {
            let node: &mut Node = &mut nodes[p];
            if let bvhq_core::NodeKind::Inner { left, right: r } = &mut node.kind {
                *(if right { r } else { left }) = index;
            }
        }
        let n = &tree.nodes[i as usize];
        let bounds = Aabb::new(n.aabb().min.into(), n.aabb().max.into());
        if n.is_leaf() {
            let first = refs.len() as u32;
            for k in n.first_index..n.first_index + n.prim_count {
                let tri = tree.primitive_indices[k as usize];
                refs.push(Reference { tri, bounds: scene.triangle_bounds(tri as usize) });
            }
            nodes.push(Node::leaf(bounds, first, n.prim_count));
        } else {
            nodes.push(Node::inner(bounds, u32::MAX, u32::MAX));
            stack.push((n.first_index + 1, Some((index as usize, true))));
            stack.push((n.first_index, Some((index as usize, false))));
        }
    }
    Bvh { nodes, refs, info: BuildInfo::manual(scene) }
}

fn collapsed_sah(scene: &Scene, tree: &Bvh2) -> f64 {
    let bvh = from_obvhs(scene, tree);
    bvh.validate(scene).expect("obvhs tree converts to a valid tree");
    sah(&collapse_leaves(&bvh, 1.2, 1.0, None), 1.2, 1.0)
}

/// Median of `runs` wall-clock timings of `f`, in seconds (for builds too slow for criterion's
/// ten samples).
fn median_seconds<T>(runs: usize, mut f: impl FnMut() -> T) -> f64 {
    let mut t: Vec<f64> = (0..runs)
        .map(|_| {
            let start = std::time::Instant::now();
            std::hint::black_box(f());
            start.elapsed().as_secs_f64()
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[runs / 2]
}

/// Above this many triangles, the slow builds (agglo, reinsertion, obvhs' full reinsertion)
/// are timed as the median of three runs instead of with criterion.
const HEAVY_ABOVE: usize = 200_000;

fn bench(c: &mut Criterion) {
    let sizes: Vec<usize> = std::env::var("BVHQ_BENCH_SIZES")
        .ok()
        .map(|s| s.split(',').filter_map(|x| x.trim().parse().ok()).collect())
        .unwrap_or_else(|| vec![100_000, 1_000_000]);
    for n in sizes {
        let scene = scene_of(n);
        let tris = scene.triangle_count();
        let heavy = tris > HEAVY_ABOVE;
        let mut group = c.benchmark_group(format!("bottom_up/{}_{}", scene.name, tris));
        group.sample_size(10).warm_up_time(Duration::from_millis(500)).measurement_time(Duration::from_secs(3));
        let ours: Vec<(&str, Box<dyn Builder>, bool)> = vec![
            ("ploc", make_builder("ploc", &[]).unwrap(), false),
            ("reinsertion", make_builder("reinsertion", &[]).unwrap(), true),
            ("agglo", make_builder("agglo", &[]).unwrap(), true),
        ];
        for (name, builder, slow) in &ours {
            let bvh = builder.build(&scene).unwrap();
            bvh.validate(&scene).unwrap();
            eprintln!("SAH {} {tris} bvhq {name}: {:.4}", scene.name, sah(&bvh, 1.2, 1.0));
            if heavy && *slow {
                let t = median_seconds(3, || builder.build(&scene).unwrap());
                eprintln!("TIME {} {tris} bvhq {name}: median of 3 = {t:.3} s", scene.name);
            } else {
                group.bench_function(format!("bvhq_{name}"), |b| b.iter(|| builder.build(&scene).unwrap()));
            }
        }
        let boxes = obvhs_boxes(&scene);
        eprintln!("SAH {} {tris} obvhs ploc: {:.4}", scene.name, collapsed_sah(&scene, &obvhs_ploc(&boxes)));
        group.bench_function("obvhs_ploc", |b| b.iter(|| obvhs_ploc(&boxes)));
        for ratio in [0.05f32, 1.0] {
            let mut tree = obvhs_ploc(&boxes);
            ReinsertionOptimizer::default().run(&mut tree, ratio, None);
            eprintln!("SAH {} {tris} obvhs ploc+reinsertion {ratio}: {:.4}", scene.name, collapsed_sah(&scene, &tree));
            let run = || {
                let mut tree = obvhs_ploc(&boxes);
                ReinsertionOptimizer::default().run(&mut tree, ratio, None);
                tree
            };
            if heavy && ratio == 1.0 {
                let t = median_seconds(3, run);
                eprintln!("TIME {} {tris} obvhs ploc+reinsertion {ratio}: median of 3 = {t:.3} s", scene.name);
            } else {
                group.bench_function(format!("obvhs_ploc_reinsertion_{ratio}"), |b| b.iter(run));
            }
        }
        group.finish();
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
