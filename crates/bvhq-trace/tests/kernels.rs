//! The kernels against the brute-force reference, each other, and hand-worked counts.

mod common;

use bvhq_core::{testing, BuildInfo, Bvh, Node, Reference, Scene, Vec3};
use bvhq_trace::brute::{brute_force, scene_tris};
use bvhq_trace::simd::{trace_simd_with, Isa, SimdVariant, WIDTHS};
use bvhq_trace::{scalar::trace_rays, Query, Ray, RayCounters, TraceLayout};
use common::*;

#[test]
fn closest_and_any_hits_equal_brute_force_for_every_tree() {
    for scene in scenes() {
        let tris = scene_tris(&scene);
        let rays: Vec<Ray> = (0..3).flat_map(|seed| random_rays(&scene, 250, 11 + seed)).collect();
        let reference: Vec<_> = rays.iter().map(|r| brute_force(&tris, r, Query::Closest)).collect();
        assert!(
            reference.iter().filter(|h| h.is_hit()).count() > rays.len() / 3,
            "{}: too few hits to test",
            scene.name
        );
        for bvh in trees(&scene) {
            let layout = TraceLayout::from_bvh(&bvh, &scene).unwrap();
            // Counted and uncounted (on CPUs with FMA the uncounted kernel tests boxes in
            // the FMA form: the same hits).
            for counted in [true, false] {
                let got = trace_rays(&layout, &rays, Query::Closest, counted);
                for (i, (g, r)) in got.hits.iter().zip(&reference).enumerate() {
                    assert_eq!(
                        g, r,
                        "{} / {} (counted {counted}): ray {i} {:?}",
                        scene.name, bvh.info.builder, rays[i]
                    );
                }
            }
            let any = trace_rays(&layout, &rays, Query::Any, false);
            for (i, (a, r)) in any.hits.iter().zip(&reference).enumerate() {
                assert_eq!(a.is_hit(), r.is_hit(), "{} / {}: any-hit ray {i}", scene.name, bvh.info.builder);
                if a.is_hit() {
                    assert!(a.t >= rays[i].t_min && a.t <= rays[i].t_max && a.t >= r.t);
                }
            }
        }
    }
}

#[test]
fn simd_equals_scalar_for_every_width_variant_and_isa() {
    for scene in [testing::random_soup(120, 0.2, 9), testing::awkward_soup(30, 2)] {
        let rays = random_rays(&scene, 200, 5);
        for bvh in [median_tree(&scene, 4), random_tree(&scene, 2, 3), single_leaf(&scene)] {
            let layout = TraceLayout::from_bvh(&bvh, &scene).unwrap();
            for query in [Query::Closest, Query::Any] {
                let scalar = trace_rays(&layout, &rays, query, true);
                for &w in &WIDTHS {
                    for isa in Isa::available() {
                        for variant in [SimdVariant::WhileWhile, SimdVariant::Speculative] {
                            let (simd, stats) = trace_simd_with(&layout, &rays, query, w, variant, isa, true);
                            let what =
                                format!("{} {} w{w} {isa:?} {variant:?} {query:?}", scene.name, bvh.info.builder);
                            assert_eq!(stats.packets as usize, rays.len().div_ceil(w), "{what}");
                            assert!(stats.inner_utilisation() <= 1.0 && stats.leaf_utilisation() <= 1.0);
                            if variant == SimdVariant::WhileWhile {
                                // Same work in the same order per lane: everything identical.
                                assert_eq!(simd.hits, scalar.hits, "{what}");
                                assert_eq!(simd.counters, scalar.counters, "{what}");
                                let c = scalar.counters.as_ref().unwrap();
                                let inner: u64 = c.iter().map(|c| c.inner as u64).sum();
                                let tris: u64 = c.iter().map(|c| c.tris as u64).sum();
                                assert_eq!(stats.inner_active_lanes, inner, "{what}");
                                assert_eq!(stats.leaf_active_lanes, tris, "{what}");
                            } else if query == Query::Closest {
                                assert_eq!(simd.hits, scalar.hits, "{what}");
                            } else {
                                for (a, b) in simd.hits.iter().zip(&scalar.hits) {
                                    assert_eq!(a.is_hit(), b.is_hit(), "{what}");
                                }
                            }
                        }
                    }
                }
            }
        }
    }
}

/// Four small triangles stacked along z (triangle i in the plane z = −i, covering the lower
/// left half of the unit square), tree root → A(t0, t1), B(t2, t3).
fn stacked() -> (Scene, Bvh) {
    let mut p = Vec::new();
    for i in 0..4 {
        let z = -(i as f32);
        p.extend([Vec3::new(0.0, 0.0, z), Vec3::new(1.0, 0.0, z), Vec3::new(0.0, 1.0, z)]);
    }
    let idx = (0..4u32).map(|t| [3 * t, 3 * t + 1, 3 * t + 2]).collect();
    let scene = Scene::new("stacked", "<test>", p, idx).unwrap();
    let r = |t: u32| Reference { tri: t, bounds: scene.triangle_bounds(t as usize) };
    let b = |ts: &[u32]| {
        let mut a = bvhq_core::Aabb::EMPTY;
        ts.iter().for_each(|&t| a.grow_aabb(&scene.triangle_bounds(t as usize)));
        a
    };
    let nodes = vec![
        Node::inner(b(&[0, 1, 2, 3]), 1, 2),
        Node::inner(b(&[0, 1]), 3, 4),
        Node::inner(b(&[2, 3]), 5, 6),
        Node::leaf(b(&[0]), 0, 1),
        Node::leaf(b(&[1]), 1, 1),
        Node::leaf(b(&[2]), 2, 1),
        Node::leaf(b(&[3]), 3, 1),
    ];
    let bvh = Bvh { nodes, refs: (0..4).map(r).collect(), info: BuildInfo::manual(&scene) };
    bvh.validate(&scene).unwrap();
    (scene, bvh)
}

fn down(x: f32, y: f32) -> Ray {
    Ray::new(Vec3::new(x, y, 1.0), Vec3::new(0.0, 0.0, -1.0), 0.0, f32::INFINITY)
}

#[test]
fn counters_hand_worked() {
    let (scene, bvh) = stacked();
    let layout = TraceLayout::from_bvh(&bvh, &scene).unwrap();
    let c = |inner, leaves, tris| RayCounters { inner, leaves, tris };
    let rays = [
        down(0.25, 0.25), // root, A; leaf t0 hits at t = 1; t1 (t = 2) and B (t = 3) culled
        down(0.9, 0.9),   // inside every box, outside every triangle: all 3 inner, 4 leaves
        Ray::new(Vec3::new(0.25, 0.25, -10.0), Vec3::Z, 0.0, f32::INFINITY), // from below: B, t3
        Ray::new(Vec3::new(-1.0, 0.5, 0.5), Vec3::X, 0.0, f32::INFINITY), // above every box
        Ray::new(Vec3::new(0.25, 0.25, 1.0), -Vec3::Z, 0.0, 1.5), // t_max 1.5: t0 only, rest culled
    ];
    let r = trace_rays(&layout, &rays, Query::Closest, true);
    let hits: Vec<(f32, u32)> = r.hits.iter().map(|h| (h.t, h.tri)).collect();
    assert_eq!(hits, vec![(1.0, 0), (f32::INFINITY, u32::MAX), (7.0, 3), (f32::INFINITY, u32::MAX), (1.0, 0)]);
    assert_eq!(r.counters.unwrap(), vec![c(2, 1, 1), c(3, 4, 4), c(2, 1, 1), c(1, 0, 0), c(2, 1, 1)]);
    // Any hit stops at the first hit.
    let a = trace_rays(&layout, &rays, Query::Any, true);
    assert_eq!(a.counters.unwrap()[1], c(3, 4, 4));
    // A single-leaf tree: one leaf visit, every triangle tested.
    let one = TraceLayout::from_bvh(&single_leaf(&scene), &scene).unwrap();
    let r = trace_rays(&one, &rays[..1], Query::Closest, true);
    assert_eq!(r.counters.unwrap()[0], c(0, 1, 4));
    assert_eq!(r.hits[0].tri, 0);
}

#[test]
fn simd_steps_hand_worked() {
    let (scene, bvh) = stacked();
    let layout = TraceLayout::from_bvh(&bvh, &scene).unwrap();
    let rays = [down(0.25, 0.25), down(0.9, 0.9)];
    for isa in Isa::available() {
        let (r, s) = trace_simd_with(&layout, &rays, Query::Closest, 8, SimdVariant::WhileWhile, isa, true);
        // inner: {root, root}, {A, A}, {B}; leaves: {t0, t0}, {t1}, {t2}, {t3}
        assert_eq!((s.inner_steps, s.inner_active_lanes, s.leaf_steps, s.leaf_active_lanes), (3, 5, 4, 5));
        assert_eq!(r.hits[0].tri, 0);
        // Speculative: both lanes park t0 and pop t1 before the hit is known, so lane 0
        // also tests t1; inner {root, root}, {A, A}, {B}; leaves {t0,t0}, {t1,t1}, {t2}, {t3}.
        let (r, s) = trace_simd_with(&layout, &rays, Query::Closest, 8, SimdVariant::Speculative, isa, true);
        assert_eq!((s.inner_steps, s.inner_active_lanes, s.leaf_steps, s.leaf_active_lanes), (3, 5, 4, 6));
        assert_eq!(r.counters.unwrap()[0], RayCounters { inner: 2, leaves: 2, tris: 2 });
        assert_eq!(r.hits[0].t, 1.0);
        assert!((s.leaf_utilisation() - 6.0 / 32.0).abs() < 1e-12);
    }
}

fn all_kernels(layout: &TraceLayout, rays: &[Ray]) -> Vec<(String, Vec<bvhq_trace::Hit>)> {
    let mut v = vec![("scalar".to_string(), trace_rays(layout, rays, Query::Closest, false).hits)];
    for isa in Isa::available() {
        let (r, _) = trace_simd_with(layout, rays, Query::Closest, 16, SimdVariant::WhileWhile, isa, false);
        v.push((format!("simd16 {isa:?}"), r.hits));
    }
    v
}

#[test]
fn no_ray_leaks_out_of_a_closed_icosphere() {
    let scene = testing::icosphere(3);
    let mut rng = bvhq_core::rng::Rng::new(4);
    let mut rays = Vec::new();
    // Through every vertex and every edge midpoint from the centre and from random inner points.
    for (k, &v) in scene.positions.iter().enumerate() {
        rays.push(Ray::new(Vec3::ZERO, v, 0.0, f32::INFINITY));
        let o = Vec3::new(rng.f32() - 0.5, rng.f32() - 0.5, rng.f32() - 0.5);
        rays.push(Ray::new(o, (v - o).normalize(), 0.0, f32::INFINITY));
        let w = scene.positions[(k * 7 + 3) % scene.positions.len()];
        rays.push(Ray::new(o * 0.1, ((v + w) * 0.5 - o * 0.1).normalize(), 0.0, f32::INFINITY));
    }
    for [a, b, _] in &scene.indices {
        let m = (scene.positions[*a as usize] + scene.positions[*b as usize]) * 0.5;
        rays.push(Ray::new(Vec3::ZERO, m, 0.0, f32::INFINITY));
    }
    for _ in 0..2000 {
        let o = Vec3::new(rng.f32() - 0.5, rng.f32() - 0.5, rng.f32() - 0.5);
        let d = Vec3::new(rng.f32() - 0.5, rng.f32() - 0.5, rng.f32() - 0.5);
        rays.push(Ray::new(o, d, 0.0, f32::INFINITY));
    }
    // Axis-aligned directions (zero direction components).
    for d in [Vec3::X, Vec3::Y, Vec3::Z, -Vec3::X, -Vec3::Y, -Vec3::Z] {
        rays.push(Ray::new(Vec3::ZERO, d, 0.0, f32::INFINITY));
        rays.push(Ray::new(Vec3::new(0.1, -0.2, 0.3), d, 0.0, f32::INFINITY));
    }
    let tris = scene_tris(&scene);
    for (i, r) in rays.iter().enumerate() {
        assert!(brute_force(&tris, r, Query::Closest).is_hit(), "brute force: ray {i} leaks: {r:?}");
    }
    for bvh in [median_tree(&scene, 4), random_tree(&scene, 4, 1)] {
        let layout = TraceLayout::from_bvh(&bvh, &scene).unwrap();
        for (name, hits) in all_kernels(&layout, &rays) {
            for (i, h) in hits.iter().enumerate() {
                assert!(h.is_hit(), "{name} {}: ray {i} leaks: {:?}", bvh.info.builder, rays[i]);
            }
        }
    }
}

#[test]
fn rays_through_shared_edges_and_vertices_of_a_grid_never_leak() {
    // A bumpy 12×12 grid of quads, two triangles each; rays aimed exactly at its vertices and
    // edge midpoints from above at several angles.
    let n = 12;
    let mut p = Vec::new();
    for j in 0..=n {
        for i in 0..=n {
            let z = 0.05 * ((i * 7 + j * 3) % 5) as f32;
            p.push(Vec3::new(i as f32 / n as f32, j as f32 / n as f32, z));
        }
    }
    let mut idx = Vec::new();
    let v = |i: u32, j: u32| j * (n + 1) + i;
    for j in 0..n {
        for i in 0..n {
            idx.push([v(i, j), v(i + 1, j), v(i + 1, j + 1)]);
            idx.push([v(i, j), v(i + 1, j + 1), v(i, j + 1)]);
        }
    }
    let scene = Scene::new("grid", "<test>", p.clone(), idx.clone()).unwrap();
    let mut rays = Vec::new();
    for (k, [a, b, c]) in idx.iter().enumerate() {
        let (pa, pb, pc) = (p[*a as usize], p[*b as usize], p[*c as usize]);
        for target in [pa, (pa + pb) * 0.5, (pb + pc) * 0.5, (pa + pc) * 0.5] {
            let inner = |x: f32| x > 0.0 && x < 1.0;
            if !(inner(target.x) && inner(target.y)) {
                continue; // the outer boundary may legitimately be missed
            }
            let off = Vec3::new(0.3 * ((k % 5) as f32 - 2.0), 0.2 * ((k % 3) as f32 - 1.0), 2.0);
            let o = target + off;
            rays.push(Ray::new(o, (target - o).normalize(), 0.0, f32::INFINITY));
        }
    }
    let tris = scene_tris(&scene);
    for (i, r) in rays.iter().enumerate() {
        assert!(brute_force(&tris, r, Query::Closest).is_hit(), "brute force: ray {i} leaks");
    }
    let layout = TraceLayout::from_bvh(&median_tree(&scene, 2), &scene).unwrap();
    for (name, hits) in all_kernels(&layout, &rays) {
        assert!(hits.iter().all(|h| h.is_hit()), "{name}: a ray leaks through the grid");
    }
}

/// Rays with a zero direction component that lie exactly in a face plane of the boxes they
/// must enter: triangles whose edge lies in the plane x = k (left of it for even k, right of
/// it for odd k), so single-triangle leaves have a face on x = k, and rays in that plane
/// (x-direction +0 and −0) falling onto the edge. Every kernel must find the brute-force hit.
#[test]
fn rays_lying_in_box_face_planes_find_their_hits() {
    let scene = edges_in_planes();
    let mut rays = Vec::new();
    for k in 0..8 {
        for zero in [0.0f32, -0.0] {
            for (y, dy) in [(0.5f32, 0.0f32), (0.25, 0.1), (0.75, -0.1)] {
                let org = [k as f32, y, 5.0];
                rays.push(Ray { org, dir: [zero, dy, -1.0], t_min: 0.0, t_max: f32::INFINITY });
            }
        }
    }
    let tris = scene_tris(&scene);
    let reference: Vec<_> = rays.iter().map(|r| brute_force(&tris, r, Query::Closest)).collect();
    assert!(reference.iter().all(|h| h.is_hit()), "every ray must hit its edge: {reference:?}");
    for bvh in [median_tree(&scene, 1), median_tree(&scene, 2), random_tree(&scene, 1, 4)] {
        let layout = TraceLayout::from_bvh(&bvh, &scene).unwrap();
        let mut runs = all_kernels(&layout, &rays);
        runs.push(("scalar counted".into(), trace_rays(&layout, &rays, Query::Closest, true).hits));
        for (name, hits) in runs {
            for (i, (h, r)) in hits.iter().zip(&reference).enumerate() {
                assert_eq!(h, r, "{name} {}: ray {i} {:?}", bvh.info.builder, rays[i]);
            }
        }
        let any = trace_rays(&layout, &rays, Query::Any, false);
        assert!(any.hits.iter().all(|h| h.is_hit()), "{}: any-hit misses", bvh.info.builder);
    }
}

/// Ray–plane distance by Möller & Trumbore's formula in f64 (an independent oracle: not the
/// kernels' plane formula): t = (e2 · (s × e1)) / (e1 · (d × e2)).
fn oracle_t(tri: &bvhq_trace::triangle::TraceTri, ray: &Ray) -> f64 {
    let v = |c: usize| glam::DVec3::new(tri.v[c][0] as f64, tri.v[c][1] as f64, tri.v[c][2] as f64);
    let (o, d) = (glam::DVec3::from(ray.org.map(|x| x as f64)), glam::DVec3::from(ray.dir.map(|x| x as f64)));
    let (e1, e2) = (v(1) - v(0), v(2) - v(0));
    let s = o - v(0);
    e2.dot(s.cross(e1)) / e1.dot(d.cross(e2))
}

/// Hit distances on large triangles seen from close by (rays starting on a 2000-wide floor
/// towards a ceiling 0.01–1 above it, and towards the floor itself from just above): every
/// kernel's t is within 10⁻⁶ (relative) of the f64 oracle, and the closest hit is the
/// triangle with the smallest oracle distance among those the watertight test accepts.
#[test]
fn hit_distances_on_large_nearby_triangles_are_accurate() {
    let mut rng = bvhq_core::rng::Rng::new(12);
    let mut p = Vec::new();
    let mut idx = Vec::new();
    let mut quad = |p: &mut Vec<Vec3>, z: f32, half: f32, cx: f32, cy: f32| {
        let b = p.len() as u32;
        p.extend([
            Vec3::new(cx - half, cy - half, z),
            Vec3::new(cx + half, cy - half, z),
            Vec3::new(cx + half, cy + half, z),
            Vec3::new(cx - half, cy + half, z),
        ]);
        idx.push([b, b + 1, b + 2]);
        idx.push([b, b + 2, b + 3]);
    };
    quad(&mut p, 0.0, 1000.0, 3.7, -2.1);
    for (i, h) in [0.01f32, 0.03, 0.1, 0.3, 1.0].iter().enumerate() {
        quad(&mut p, *h, 600.0 - 50.0 * i as f32, 13.0 * i as f32, -7.0 * i as f32);
    }
    let scene = Scene::new("floors", "<test>", p, idx).unwrap();
    let tris = scene_tris(&scene);
    let mut rays = Vec::new();
    for i in 0..3000 {
        let x = (rng.f32() - 0.5) * 40.0;
        let y = (rng.f32() - 0.5) * 40.0;
        let dir = [rng.f32() - 0.5, rng.f32() - 0.5, 0.05 + rng.f32()];
        if i % 3 == 0 {
            // Down onto the floor from just above it.
            let h = 0.002 + 0.02 * rng.f32();
            rays.push(Ray { org: [x, y, h], dir: [dir[0], dir[1], -dir[2]], t_min: 0.0, t_max: f32::INFINITY });
        } else {
            rays.push(Ray { org: [x, y, 0.0], dir, t_min: 1e-4, t_max: f32::INFINITY });
        }
    }
    let reference: Vec<_> = rays.iter().map(|r| brute_force(&tris, r, Query::Closest)).collect();
    let (mut checked, mut worst) = (0, 0.0f64);
    for (i, (ray, h)) in rays.iter().zip(&reference).enumerate() {
        assert!(h.is_hit(), "ray {i} must hit");
        let exact = oracle_t(&tris[h.tri as usize], ray);
        let err = ((h.t as f64 - exact) / exact).abs();
        worst = worst.max(err);
        assert!(err < 1e-6, "ray {i}: t {} vs oracle {exact} (relative error {err:.2e})", h.t);
        // The closest by the oracle among the triangles the watertight test accepts.
        let pre = bvhq_trace::triangle::RayPre::new(ray);
        let mut cands: Vec<(f64, u32)> = tris
            .iter()
            .filter(|t| bvhq_trace::triangle::intersect(&pre, t).is_some())
            .map(|t| (oracle_t(t, ray), t.id))
            .filter(|&(t, _)| t >= ray.t_min as f64)
            .collect();
        cands.sort_by(|a, b| a.partial_cmp(b).unwrap());
        if cands.len() > 1 && cands[1].0 - cands[0].0 <= 1e-6 * cands[0].0 {
            continue; // a tie within the tolerance: either is right
        }
        assert_eq!(h.tri, cands[0].1, "ray {i}: closest hit by the oracle");
        checked += 1;
    }
    assert!(checked > 2500, "too few decided cases: {checked} (worst error {worst:.2e})");
    for bvh in trees(&scene) {
        let layout = TraceLayout::from_bvh(&bvh, &scene).unwrap();
        for (name, hits) in all_kernels(&layout, &rays) {
            assert_eq!(hits, reference, "{name} {}", bvh.info.builder);
        }
    }
}

/// The throughput kernel makes exactly the scalar kernel's steps for every ray: the same hits
/// and the same counters, for every number of rays in flight, both queries, every tree.
#[test]
fn throughput_kernel_equals_scalar_ray_by_ray() {
    use bvhq_trace::throughput::{trace_throughput_with, RAYS_IN_FLIGHT};
    for scene in scenes() {
        let rays: Vec<Ray> = random_rays(&scene, 301, 21);
        for bvh in trees(&scene) {
            let layout = TraceLayout::from_bvh(&bvh, &scene).unwrap();
            for query in [Query::Closest, Query::Any] {
                for counted in [true, false] {
                    // Against the scalar kernel in the same form (the uncounted kernels may test
                    // boxes in the FMA form, which can change which occluder an any-hit ray
                    // finds first, never whether it finds one).
                    let scalar = trace_rays(&layout, &rays, query, counted);
                    assert!(scalar.hits.iter().filter(|h| h.is_hit()).count() > 50, "{}: too few hits", scene.name);
                    for k in RAYS_IN_FLIGHT {
                        let got = trace_throughput_with(&layout, &rays, query, k, counted);
                        let what = format!("{} {} k={k} {query:?} counted {counted}", scene.name, bvh.info.builder);
                        assert_eq!(got.hits, scalar.hits, "{what}");
                        assert_eq!(got.counters, scalar.counters, "{what}");
                    }
                }
            }
        }
    }
    // Fewer rays than slots, and none.
    let scene = testing::icosphere(1);
    let layout = TraceLayout::from_bvh(&median_tree(&scene, 2), &scene).unwrap();
    let rays = random_rays(&scene, 3, 1);
    let scalar = trace_rays(&layout, &rays, Query::Closest, false);
    assert_eq!(trace_throughput_with(&layout, &rays, Query::Closest, 8, false).hits, scalar.hits);
    assert!(trace_throughput_with(&layout, &[], Query::Closest, 4, false).hits.is_empty());
}
