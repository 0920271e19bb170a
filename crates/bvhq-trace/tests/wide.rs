//! The wide kernels against the brute-force reference, the binary scalar kernel, each other
//! (every instruction set) and a slow wide traversal written independently of the layout.
//!
//! Trees: every tree of `common::trees` (hand-built and one per registered builder),
//! collapsed to widths 2, 4 and 8 by a small greedy collapse of this file (open the child of
//! largest surface area until the node is full), and by `bvhq_build::wide::collapse`.

mod common;

use bvhq_core::{testing, Aabb, Bvh, NodeKind, Reference, Scene, Vec3, WideBvh, WideKind, WideNode};
use bvhq_trace::brute::{brute_force, scene_tris};
use bvhq_trace::scalar::trace_rays;
use bvhq_trace::simd::Isa;
use bvhq_trace::triangle::{closer, intersect, RayPre, HIT_SLACK};
use bvhq_trace::wide_kernel::{trace_wide_into, trace_wide_with, WideCounters};
use bvhq_trace::{Hit, Query, Ray, TraceLayout, WideLayout};
use common::*;

/// Greedy collapse of a binary tree: each wide node takes its binary node's two children and
/// repeatedly replaces its inner child of largest surface area by that child's children
/// (in place) until it has `width` children or only leaves. Binary leaves stay leaves.
fn collapse(bvh: &Bvh, width: usize) -> WideBvh {
    let mut nodes: Vec<WideNode> = Vec::new();
    let mut refs: Vec<Reference> = Vec::new();
    // (binary node, wide slot)
    let mut work = vec![(0usize, 0usize)];
    nodes.push(WideNode::leaf(Aabb::EMPTY, 0, 0));
    while let Some((b, slot)) = work.pop() {
        let node = &bvh.nodes[b];
        match node.kind {
            NodeKind::Leaf { .. } => {
                let first = refs.len() as u32;
                refs.extend_from_slice(bvh.leaf_refs(node));
                nodes[slot] = WideNode::leaf(node.bounds, first, refs.len() as u32 - first);
            }
            NodeKind::Inner { left, right } => {
                let mut kids = vec![left as usize, right as usize];
                while kids.len() < width {
                    let best = kids
                        .iter()
                        .enumerate()
                        .filter(|(_, &k)| !bvh.nodes[k].is_leaf())
                        .max_by(|a, b| {
                            bvh.nodes[*a.1].bounds.surface_area().total_cmp(&bvh.nodes[*b.1].bounds.surface_area())
                        })
                        .map(|(i, _)| i);
                    let Some(i) = best else { break };
                    let NodeKind::Inner { left, right } = bvh.nodes[kids[i]].kind else { unreachable!() };
                    kids.splice(i..=i, [left as usize, right as usize]);
                }
                let mut slots = Vec::new();
                for &k in &kids {
                    slots.push(nodes.len() as u32);
                    work.push((k, nodes.len()));
                    nodes.push(WideNode::leaf(Aabb::EMPTY, 0, 0));
                }
                nodes[slot] = WideNode::inner(node.bounds, &slots);
            }
        }
    }
    WideBvh {
        width: width as u32,
        nodes,
        refs,
        info: bvh.info.clone(),
        collapse: serde_json::json!({"collapse": "test_greedy"}),
    }
}

/// The wide trees of a binary tree: widths 2, 4, 8 by [`collapse`], 4 and 8 by the library's
/// greedy collapse.
fn wide_trees(bvh: &Bvh) -> Vec<WideBvh> {
    use bvhq_build::wide::{CollapseKind, CollapseParams};
    let mut v: Vec<WideBvh> = [2, 4, 8].iter().map(|&w| collapse(bvh, w)).collect();
    for w in [4, 8] {
        let mut b = bvh.clone();
        b.reorder_depth_first();
        v.push(bvhq_build::wide::collapse(&b, &CollapseParams::new(CollapseKind::Greedy, w)).unwrap());
    }
    v
}

/// The slow wide traversal, on the core [`WideBvh`] (not the layout): recursion-free, the
/// children of a node in the wide tree's order, hit children visited by (entry distance,
/// slot) for closest hits; for any hits the farthest first (then the lowest slot), the others
/// by slot; culled against the closest hit times [`HIT_SLACK`], each leaf's distinct triangles in
/// reference order. Box tests per child with the plain f32 slab test of the binary kernels.
fn slow_wide(wide: &WideBvh, scene: &Scene, ray: &Ray, query: Query) -> (Hit, WideCounters) {
    let pre = RayPre::new(ray);
    let mut c = WideCounters::default();
    let mut best = Hit { t: ray.t_max, tri: Hit::NONE };
    let slab = |b: &Aabb, limit: f32| -> Option<f32> {
        let (mut near, mut far) = (ray.t_min, f32::INFINITY);
        for a in 0..3 {
            let (lo, hi) = if pre.neg[a] == 1 { (b.max[a], b.min[a]) } else { (b.min[a], b.max[a]) };
            let tn = (lo - pre.org[a]) * pre.inv[a];
            let tf = (hi - pre.org[a]) * pre.inv_far[a];
            // NaN loses, as in the kernels
            if tn > near {
                near = tn;
            }
            if tf < far {
                far = tf;
            }
        }
        let far = if far < limit { far } else { limit };
        (near <= far).then_some(near)
    };
    let mut stack: Vec<(usize, f32)> = vec![(0, ray.t_min)];
    let mut first = true;
    while let Some((n, t)) = stack.pop() {
        if !first && t > best.t * HIT_SLACK {
            continue;
        }
        first = false;
        match wide.nodes[n].kind {
            WideKind::Leaf { .. } => {
                c.leaves += 1;
                let mut seen = std::collections::HashSet::new();
                for r in wide.leaf_refs(&wide.nodes[n]) {
                    if !seen.insert(r.tri) {
                        continue;
                    }
                    c.tris += 1;
                    let [a, b, cc] = scene.triangle(r.tri as usize);
                    let tri =
                        bvhq_trace::triangle::TraceTri { v: [a.to_array(), b.to_array(), cc.to_array()], id: r.tri };
                    if let Some(h) = intersect(&pre, &tri) {
                        if closer(h.t, r.tri, ray.t_min, best.t, best.tri) {
                            best = Hit { t: h.t, tri: r.tri };
                            if query == Query::Any {
                                return (best, c);
                            }
                        }
                    }
                }
            }
            WideKind::Inner { .. } => {
                c.nodes += 1;
                let kids = wide.nodes[n].children();
                c.boxes += kids.len() as u32;
                let mut hit: Vec<(f32, usize, usize)> = kids
                    .iter()
                    .enumerate()
                    .filter_map(|(slot, &k)| {
                        slab(&wide.nodes[k as usize].bounds, best.t * HIT_SLACK).map(|t| (t, slot, k as usize))
                    })
                    .collect();
                match query {
                    // the nearest (then the lowest slot) pops first
                    Query::Closest => hit.sort_by(|a, b| b.0.total_cmp(&a.0).then(b.1.cmp(&a.1))),
                    // the farthest (then the lowest slot) pops first, the others by slot
                    Query::Any => {
                        hit.sort_by_key(|h| std::cmp::Reverse(h.1));
                        if let Some(far) = (0..hit.len()).rev().reduce(|f, i| if hit[i].0 > hit[f].0 { i } else { f }) {
                            let e = hit.remove(far);
                            hit.push(e);
                        }
                    }
                }
                stack.extend(hit.iter().map(|&(t, _, k)| (k, t)));
            }
        }
    }
    (best, c)
}

fn scenes() -> Vec<Scene> {
    let mut v = vec![
        testing::random_soup(150, 0.15, 3),
        testing::awkward_soup(40, 5),
        testing::clustered(4, 25, 2),
        testing::icosphere(2),
    ];
    for k in bvhq_scenes::zoo::kinds() {
        v.push(bvhq_scenes::zoo::generate(k.name, 1000, 1).unwrap());
    }
    v
}

/// Random rays (common::random_rays), plus rays that start on triangles (t_min 0: they may
/// hit their own triangle at distance 0), rays lying in box face planes (a zero direction
/// component, origin on a leaf box's face) and rays grazing a triangle's corner.
fn rays_for(scene: &Scene, bvh: &Bvh, seed: u64) -> Vec<Ray> {
    let mut rays = random_rays(scene, 200, seed);
    let mut rng = bvhq_core::rng::Rng::new(seed ^ 0x77);
    let n = scene.triangle_count() as u64;
    let dir = |rng: &mut bvhq_core::rng::Rng| Vec3::new(rng.f32() - 0.5, rng.f32() - 0.5, rng.f32() - 0.5);
    for _ in 0..40 {
        let [a, b, c] = scene.triangle(rng.below(n) as usize);
        let (u, v) = (rng.f32() * 0.5, rng.f32() * 0.5);
        let d = dir(&mut rng);
        if d.length_squared() > 0.0 {
            rays.push(Ray::new(a + (b - a) * u + (c - a) * v, d.normalize(), 0.0, f32::INFINITY));
        }
    }
    let leaves: Vec<&bvhq_core::Node> = bvh.nodes.iter().filter(|n| n.is_leaf()).collect();
    for i in 0..40 {
        let b = leaves[rng.below(leaves.len() as u64) as usize].bounds;
        let axis = i % 3;
        let mut org = b.center();
        org[axis] = if i % 2 == 0 { b.min[axis] } else { b.max[axis] };
        let mut d = dir(&mut rng);
        d[axis] = 0.0;
        org -= d * (2.0 * b.extent().length());
        if d.length_squared() > 0.0 {
            rays.push(Ray::new(org, d, 0.0, f32::INFINITY));
        }
    }
    for _ in 0..40 {
        let [a, _, _] = scene.triangle(rng.below(n) as usize);
        let org = a + dir(&mut rng) * scene.bounds().extent().length();
        let d = a - org;
        if d.length_squared() > 0.0 {
            rays.push(Ray::new(org, d.normalize(), 0.0, f32::INFINITY));
        }
    }
    rays
}

/// True when the point at the hit's distance lies outside the hit triangle's box (by more
/// than 1e-6 of the scene's size): an edge hit of the watertight test whose plane distance is
/// ill-conditioned (the triangle plane nearly contains the ray), so the reported distance is
/// before the box the kernels must enter to find the triangle.
fn off_its_box(scene: &Scene, ray: &Ray, hit: &Hit) -> bool {
    let b = scene.triangle_bounds(hit.tri as usize);
    let p = Vec3::from(ray.org) + Vec3::from(ray.dir) * hit.t;
    let tol = 1e-6 * scene.bounds().extent().length();
    (0..3).any(|a| p[a] < b.min[a] - tol || p[a] > b.max[a] + tol)
}

#[test]
fn wide_hits_equal_brute_force_and_the_scalar_kernel() {
    let isa = Isa::best();
    let (mut skipped, mut total) = (0usize, 0usize);
    for scene in scenes() {
        let tris = scene_tris(&scene);
        for (ti, bvh) in trees(&scene).into_iter().enumerate() {
            bvh.validate(&scene).unwrap_or_else(|e| panic!("{} / {}: {e}", scene.name, bvh.info.builder));
            let rays = rays_for(&scene, &bvh, 31 + ti as u64);
            let reference: Vec<Hit> = rays.iter().map(|r| brute_force(&tris, r, Query::Closest)).collect();
            assert!(reference.iter().filter(|h| h.is_hit()).count() > rays.len() / 4, "{}: too few hits", scene.name);
            let binary = TraceLayout::from_bvh(&bvh, &scene).unwrap();
            let scalar = trace_rays(&binary, &rays, Query::Closest, false);
            // The binary kernel equals the reference except on rays whose reference hit is an
            // edge hit with an ill-conditioned plane distance (see `off_its_box`), where
            // the kernels, culling by box entry, may find another triangle.
            let mut skip = vec![false; rays.len()];
            for (i, (g, r)) in scalar.hits.iter().zip(&reference).enumerate() {
                if g != r {
                    assert!(
                        off_its_box(&scene, &rays[i], r),
                        "{} / {}: the scalar kernel, ray {i}",
                        scene.name,
                        bvh.info.builder
                    );
                    skip[i] = true;
                    skipped += 1;
                }
            }
            total += rays.len();
            for wide in wide_trees(&bvh) {
                let what = format!("{} / {} / {} width {}", scene.name, bvh.info.builder, wide.collapse, wide.width);
                let layout = WideLayout::from_wide(&wide, &scene).unwrap();
                let got = trace_wide_with(&layout, &rays, Query::Closest, isa, false);
                for (i, (g, r)) in got.hits.iter().zip(&reference).enumerate() {
                    if skip[i] {
                        assert!(g.tri != Hit::NONE || !r.is_hit(), "{what}: ray {i} misses");
                    } else {
                        assert_eq!(g, r, "{what}: ray {i} {:?}", rays[i]);
                    }
                }
                let any = trace_wide_with(&layout, &rays, Query::Any, isa, false);
                for (i, (a, r)) in any.hits.iter().zip(&reference).enumerate() {
                    assert_eq!(a.is_hit(), r.is_hit(), "{what}: any-hit ray {i}");
                    if a.is_hit() {
                        assert!(a.t >= rays[i].t_min && a.t <= rays[i].t_max && a.t >= r.t, "{what}: any-hit ray {i}");
                    }
                }
            }
        }
    }
    println!("{skipped} of {total} rays have an ill-conditioned reference hit (compared as hit / miss only)");
    assert!(skipped * 1000 <= total, "too many ill-conditioned reference hits: {skipped} of {total}");
}

/// Hits and counters of every instruction set this CPU runs equal the slow traversal's,
/// ray by ray, for closest and any hit. Fails when the CPU runs only the portable path
/// (x86-64 CPUs without AVX2 are not what bvhq is measured on).
#[test]
fn every_isa_and_the_slow_traversal_agree_on_hits_and_counters() {
    let isas = Isa::available();
    #[cfg(target_arch = "x86_64")]
    assert!(isas.contains(&Isa::Avx2), "this CPU lacks AVX2: only the portable path could be compared");
    if !isas.contains(&Isa::Avx512) {
        println!("no AVX-512 on this CPU: its path is not compared");
    }
    let mut compared = 0;
    for scene in [
        testing::awkward_soup(60, 2),
        testing::random_soup(200, 0.1, 4),
        bvhq_scenes::zoo::generate("bar", 1000, 2).unwrap(),
    ] {
        for bvh in [median_tree(&scene, 4), random_tree(&scene, 3, 2), single_leaf(&scene), duplicated_refs(&scene)] {
            let rays = rays_for(&scene, &bvh, 5);
            for wide in wide_trees(&bvh) {
                let layout = WideLayout::from_wide(&wide, &scene).unwrap();
                for query in [Query::Closest, Query::Any] {
                    let slow: Vec<(Hit, WideCounters)> =
                        rays.iter().map(|r| slow_wide(&wide, &scene, r, query)).collect();
                    for &isa in &isas {
                        let got = trace_wide_with(&layout, &rays, query, isa, true);
                        let counters = got.counters.unwrap();
                        let uncounted = trace_wide_with(&layout, &rays, query, isa, false);
                        assert_eq!(got.hits, uncounted.hits);
                        let mut into = vec![Hit { t: -1.0, tri: 7 }; rays.len()];
                        trace_wide_into(&layout, &rays, query, isa, false, &mut into);
                        assert_eq!(into, got.hits, "trace_wide_into (no prefetch) / {isa:?} / {query:?}");
                        for (i, (s, (h, c))) in slow.iter().zip(got.hits.iter().zip(&counters)).enumerate() {
                            let what = format!(
                                "{} / {} width {} / {isa:?} / {query:?}: ray {i}",
                                scene.name, bvh.info.builder, wide.width
                            );
                            assert_eq!(*h, s.0, "{what}");
                            assert_eq!(*c, s.1, "{what}");
                            compared += (c.nodes > 0) as u32;
                        }
                    }
                }
            }
        }
    }
    assert!(compared > 1000, "too few traversals with inner nodes: {compared}");
}

/// Hand-worked counts: a root with three leaf children of one triangle each, all on the
/// ray's path, the nearest first.
#[test]
fn hand_worked_counts() {
    // three unit triangles at z = 1, 2, 3, facing a ray down +z
    let mut p = Vec::new();
    let mut idx = Vec::new();
    for z in [3.0f32, 1.0, 2.0] {
        let v = p.len() as u32;
        p.extend([Vec3::new(-1.0, -1.0, z), Vec3::new(1.0, -1.0, z), Vec3::new(0.0, 1.0, z)]);
        idx.push([v, v + 1, v + 2]);
    }
    let scene = Scene::new("three", "test:three", p, idx).unwrap();
    let r = |t: u32| Reference { tri: t, bounds: scene.triangle_bounds(t as usize) };
    let wide = WideBvh {
        width: 4,
        nodes: vec![
            WideNode::inner(scene.bounds(), &[1, 2, 3]),
            WideNode::leaf(scene.triangle_bounds(0), 0, 1),
            WideNode::leaf(scene.triangle_bounds(1), 1, 1),
            WideNode::leaf(scene.triangle_bounds(2), 2, 1),
        ],
        refs: vec![r(0), r(1), r(2)],
        info: bvhq_core::BuildInfo::manual(&scene),
        collapse: serde_json::json!({"collapse": "manual"}),
    };
    let layout = WideLayout::from_wide(&wide, &scene).unwrap();
    let ray = Ray::new(Vec3::new(0.0, 0.0, 0.0), Vec3::Z, 0.0, f32::INFINITY);
    for isa in Isa::available() {
        let got = trace_wide_with(&layout, &[ray], Query::Closest, isa, true);
        assert_eq!(got.hits[0], Hit { t: 1.0, tri: 1 }, "{isa:?}");
        // the nearest leaf (z = 1) first; the others' boxes start beyond the hit: culled
        assert_eq!(got.counters.unwrap()[0], WideCounters { nodes: 1, boxes: 3, leaves: 1, tris: 1 }, "{isa:?}");
        let any = trace_wide_with(&layout, &[ray], Query::Any, isa, true);
        assert!(any.hits[0].is_hit());
        assert_eq!(any.counters.unwrap()[0], WideCounters { nodes: 1, boxes: 3, leaves: 1, tris: 1 }, "{isa:?}");
        // A ray that starts beyond every triangle sees nothing, and visits only the root.
        let away = Ray::new(Vec3::new(0.0, 0.0, 4.0), Vec3::Z, 0.0, f32::INFINITY);
        let got = trace_wide_with(&layout, &[away], Query::Closest, isa, true);
        assert!(!got.hits[0].is_hit());
        assert_eq!(got.counters.unwrap()[0], WideCounters { nodes: 1, boxes: 3, leaves: 0, tris: 0 });
    }
    // The same triangles in one leaf at the root: no box test, the leaf's three triangles.
    let single = WideBvh { nodes: vec![WideNode::leaf(scene.bounds(), 0, 3)], ..wide };
    let layout = WideLayout::from_wide(&single, &scene).unwrap();
    for isa in Isa::available() {
        for query in [Query::Closest, Query::Any] {
            let got = trace_wide_with(&layout, &[ray], query, isa, true);
            assert!(got.hits[0].is_hit(), "{isa:?} {query:?}");
            let c = got.counters.unwrap()[0];
            assert_eq!((c.nodes, c.boxes, c.leaves), (0, 0, 1), "{isa:?} {query:?}");
        }
        let got = trace_wide_with(&layout, &[ray], Query::Closest, isa, true);
        assert_eq!(got.hits[0], Hit { t: 1.0, tri: 1 }, "{isa:?}");
        assert_eq!(got.counters.unwrap()[0].tris, 3);
    }
}
