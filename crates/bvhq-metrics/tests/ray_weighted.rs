//! Ray-distribution metrics (RSAH, RSAH_open, REPO; bvhq_metrics::ray_weighted): a hand-worked
//! tree, a brute-force O(nodes × rays) reference on generated scenes, trees and rays, and the
//! convergence of RSAH_open to the SAH for uniform random lines through the root box.

use bvhq_core::rng::Rng;
use bvhq_core::testing::{clustered, random_soup};
use bvhq_core::{BuildInfo, Bvh, Node, NodeKind, Reference, Scene, Vec3};
use bvhq_metrics::ray_weighted::{
    box_contains, clipped_end, hit_point, node_ray_counts, ray_weighted_metrics, sah_probability_agreement,
    segment_box_interval, SampledRay,
};
use bvhq_metrics::sah::{distinct_triangles, sah_cost};
use bvhq_metrics::CostModel;

const COST: CostModel = CostModel { c_inn: 1.2, c_tri: 1.0 };

fn ray(org: [f32; 3], dir: [f32; 3], t_max: f32, hit: Option<(f32, u32)>) -> SampledRay {
    SampledRay { org, dir, t_min: 0.0, t_max, hit }
}

/// Two triangles: one in the unit cube [0,1]³ (its leaf box), one in [3,4]×[0,1]×[0,1];
/// root box [0,4]×[0,1]×[0,1]. Leaf 1 holds triangle 0, leaf 2 triangle 1.
fn two_leaf_tree() -> (Scene, Bvh) {
    let p = vec![
        Vec3::ZERO,
        Vec3::new(1.0, 0.0, 0.0),
        Vec3::new(0.0, 1.0, 1.0),
        Vec3::new(3.0, 0.0, 0.0),
        Vec3::new(4.0, 0.0, 0.0),
        Vec3::new(3.0, 1.0, 1.0),
    ];
    let s = Scene::new("t", "<test>", p, vec![[0, 1, 2], [3, 4, 5]]).unwrap();
    let r0 = Reference { tri: 0, bounds: s.triangle_bounds(0) };
    let r1 = Reference { tri: 1, bounds: s.triangle_bounds(1) };
    let root = r0.bounds.union(&r1.bounds);
    let bvh = Bvh {
        nodes: vec![Node::inner(root, 1, 2), Node::leaf(r0.bounds, 0, 1), Node::leaf(r1.bounds, 1, 1)],
        refs: vec![r0, r1],
        info: BuildInfo::manual(&s),
    };
    (s, bvh)
}

#[test]
fn hand_worked_two_leaves_four_rays() {
    let (s, bvh) = two_leaf_tree();
    // Ray A: along +x at y = z = 0.5 from x = −1, hits triangle 0 at t = 1.5 (x = 0.5, on the
    // plane y = z... the triangle spans x ∈ [0,1] with y = z; x = 0.5 lies inside it).
    // Open: root, leaf 1, leaf 2. Clipped at t = 1.5 (x = 0.5): root, leaf 1.
    let a = ray([-1.0, 0.5, 0.5], [1.0, 0.0, 0.0], f32::INFINITY, Some((1.5, 0)));
    // Ray B: along +x at y = z = 0.5, no hit: open and clipped meet root, leaf 1, leaf 2.
    let b = ray([-1.0, 0.5, 0.5], [1.0, 0.0, 0.0], f32::INFINITY, None);
    // Ray C: at x = 2 going +y: inside the root box only (between the leaves).
    let c = ray([2.0, -1.0, 0.5], [0.0, 1.0, 0.0], f32::INFINITY, None);
    // Ray D: misses the root box (y = 5).
    let d = ray([-1.0, 5.0, 0.5], [1.0, 0.0, 0.0], f32::INFINITY, None);
    let m = ray_weighted_metrics(&bvh, &s, &[a, b, c, d], COST).unwrap();
    // Open: root met by A, B, C (3 inner visits); leaves: A 2, B 2 (each T = 1).
    // rsah_open = (1.2·3 + 1·4) / 4 = 1.9
    assert!((m.rsah_open - 1.9).abs() < 1e-12, "{m:?}");
    assert!((m.rsah_open_inner - 0.9).abs() < 1e-12);
    // Clipped: root by A, B, C; leaves: A 1, B 2 → (3.6 + 3) / 4 = 1.65
    assert!((m.rsah - 1.65).abs() < 1e-12, "{m:?}");
    assert!((m.rsah_leaf - 0.75).abs() < 1e-12);
    assert_eq!((m.rays, m.hit_points), (4, 1));
    // Misses: D misses the root; C and D meet no leaf.
    assert!((m.root_miss_fraction - 0.25).abs() < 1e-12);
    assert!((m.no_leaf_fraction - 0.5).abs() < 1e-12);
    // The one hit point (0.5, 0.5, 0.5) on triangle 0 lies in the root (which references
    // triangle 0) and in leaf 1 (which holds it): REPO = 0.
    assert_eq!(m.repo, 0.0);

    // Overlapping leaves: leaf 2's box widened to [0,4]×[0,1]×[0,1] contains the hit point
    // but not triangle 0: REPO = C_tri · T(leaf 2) · 1/1 = 1.
    let mut wide = bvh.clone();
    wide.nodes[2].bounds = wide.nodes[0].bounds;
    let m = ray_weighted_metrics(&wide, &s, &[a, b, c, d], COST).unwrap();
    assert!((m.repo - 1.0).abs() < 1e-12 && m.repo_inner == 0.0, "{m:?}");
    // Ray C now crosses leaf 2 too: clipped leaf visits A 2, B 2, C 1 → (3.6 + 5) / 4
    assert!((m.rsah - 8.6 / 4.0).abs() < 1e-12, "{m:?}");
}

#[test]
fn bad_hits_are_errors_not_panics() {
    let (s, bvh) = two_leaf_tree();
    let e = ray_weighted_metrics(&bvh, &s, &[ray([0.0; 3], [1.0, 0.0, 0.0], 1.0, Some((0.5, 7)))], COST).unwrap_err();
    assert!(e.contains("ray 0") && e.contains("triangle 7"), "{e}");
    let e =
        ray_weighted_metrics(&bvh, &s, &[ray([0.0; 3], [1.0, 0.0, 0.0], 1.0, Some((f32::NAN, 0)))], COST).unwrap_err();
    assert!(e.contains("not finite"), "{e}");
    // An empty sample: zeros, no NaN.
    let m = ray_weighted_metrics(&bvh, &s, &[], COST).unwrap();
    assert_eq!((m.rsah, m.rsah_open, m.repo, m.rays), (0.0, 0.0, 0.0, 0));
}

/// Top-down median split of reference centroids, leaves of at most `max_leaf` references;
/// optionally boxes enlarged (so leaves overlap foreign geometry).
fn median_tree(scene: &Scene, max_leaf: usize, rng: &mut Rng, jitter: bool) -> Bvh {
    fn rec(refs: &mut [Reference], first: u32, max_leaf: usize, nodes: &mut Vec<Node>, rng: &mut Rng, j: bool) -> u32 {
        let mut b = refs.iter().fold(bvhq_core::Aabb::EMPTY, |a, r| a.union(&r.bounds));
        if j {
            let e = b.extent() * rng.range_f32(0.0, 0.3);
            b = bvhq_core::Aabb::new(b.min - e, b.max + e);
        }
        let me = nodes.len() as u32;
        if refs.len() <= max_leaf {
            nodes.push(Node::leaf(b, first, refs.len() as u32));
            return me;
        }
        let axis = b.largest_axis();
        refs.sort_by(|x, y| x.bounds.center()[axis].total_cmp(&y.bounds.center()[axis]));
        nodes.push(Node::leaf(b, 0, 0));
        let mid = refs.len() / 2;
        let (l, r) = refs.split_at_mut(mid);
        let li = rec(l, first, max_leaf, nodes, rng, j);
        let ri = rec(r, first + mid as u32, max_leaf, nodes, rng, j);
        nodes[me as usize] = Node::inner(b, li, ri);
        me
    }
    let mut refs: Vec<Reference> =
        (0..scene.triangle_count()).map(|t| Reference { tri: t as u32, bounds: scene.triangle_bounds(t) }).collect();
    // A few duplicated references (as splitting builders make): same triangle in two leaves.
    for t in 0..scene.triangle_count().min(5) {
        refs.push(Reference { tri: t as u32, bounds: scene.triangle_bounds(t) });
    }
    let mut nodes = Vec::new();
    let n = refs.len();
    let _ = n;
    rec(&mut refs, 0, max_leaf, &mut nodes, rng, jitter);
    Bvh { nodes, refs, info: BuildInfo::manual(scene) }
}

/// Random rays through and around the scene, with hits computed by brute force (closest
/// triangle, Möller–Trumbore in f64) so that hit points lie on their triangles.
fn random_rays(scene: &Scene, n: usize, rng: &mut Rng) -> Vec<SampledRay> {
    let b = scene.bounds();
    let (c, e) = (b.center(), b.extent());
    (0..n)
        .map(|_| {
            let o = c + (Vec3::new(rng.f32(), rng.f32(), rng.f32()) - 0.5) * e * 3.0;
            // most rays aim at a point of a random triangle, the rest anywhere in the bounds
            let target = if rng.below(3) > 0 {
                let [a, b, cc] = scene.triangle(rng.below(scene.triangle_count() as u64) as usize);
                let (u, v) = (rng.f32(), rng.f32());
                let (u, v) = if u + v > 1.0 { (1.0 - u, 1.0 - v) } else { (u, v) };
                a + (b - a) * u + (cc - a) * v
            } else {
                c + (Vec3::new(rng.f32(), rng.f32(), rng.f32()) - 0.5) * e
            };
            let d = (target - o).normalize();
            let t_max = if rng.below(4) == 0 { rng.range_f32(0.1, 3.0) * e.length() } else { f32::INFINITY };
            let mut best: Option<(f32, u32)> = None;
            for t in 0..scene.triangle_count() {
                if let Some(h) = intersect(o, d, scene.triangle(t)) {
                    if h <= t_max && best.is_none_or(|(bt, _)| h < bt) {
                        best = Some((h, t as u32));
                    }
                }
            }
            SampledRay { org: o.to_array(), dir: d.to_array(), t_min: 0.0, t_max, hit: best }
        })
        .collect()
}

fn intersect(o: Vec3, d: Vec3, [a, b, c]: [Vec3; 3]) -> Option<f32> {
    let (o, d, a, b, c) = (o.as_dvec3(), d.as_dvec3(), a.as_dvec3(), b.as_dvec3(), c.as_dvec3());
    let (e1, e2) = (b - a, c - a);
    let p = d.cross(e2);
    let det = e1.dot(p);
    if det.abs() < 1e-12 {
        return None;
    }
    let s = o - a;
    let u = s.dot(p) / det;
    let q = s.cross(e1);
    let v = d.dot(q) / det;
    let t = e2.dot(q) / det;
    (u >= 0.0 && v >= 0.0 && u + v <= 1.0 && t > 0.0).then_some(t as f32)
}

/// The definitions of the module header evaluated node by node, ray by ray.
fn brute(bvh: &Bvh, scene: &Scene, rays: &[SampledRay]) -> (f64, f64, f64, Vec<u64>, Vec<u64>) {
    let parents = bvh.parents();
    let chain = |n: usize| {
        let mut v = vec![n];
        let mut i = n;
        while parents[i] != u32::MAX {
            i = parents[i] as usize;
            v.push(i);
        }
        v
    };
    let subtree_tris = |n: usize| {
        let mut t = Vec::new();
        let mut st = vec![n];
        while let Some(i) = st.pop() {
            match bvh.nodes[i].kind {
                NodeKind::Inner { left, right } => st.extend([left as usize, right as usize]),
                NodeKind::Leaf { .. } => t.extend(bvh.leaf_refs(&bvh.nodes[i]).iter().map(|r| r.tri)),
            }
        }
        t
    };
    let (mut open, mut clip) = (vec![0u64; bvh.nodes.len()], vec![0u64; bvh.nodes.len()]);
    let (mut rs, mut ro, mut re) = (0.0, 0.0, 0.0);
    let hits = rays.iter().filter(|r| r.hit.is_some()).count().max(1) as f64;
    for (n, node) in bvh.nodes.iter().enumerate() {
        let c = match node.kind {
            NodeKind::Inner { .. } => COST.c_inn,
            NodeKind::Leaf { first, count } => COST.c_tri * distinct_triangles(bvh, first, count) as f64,
        };
        let path = chain(n);
        let own = subtree_tris(n);
        for r in rays {
            let o = [r.org[0] as f64, r.org[1] as f64, r.org[2] as f64];
            let d = [r.dir[0] as f64, r.dir[1] as f64, r.dir[2] as f64];
            let meets = |end: f64| {
                path.iter().all(|&m| segment_box_interval(o, d, r.t_min as f64, end, &bvh.nodes[m].bounds).is_some())
            };
            if meets(r.t_max as f64) {
                open[n] += 1;
                ro += c;
            }
            if meets(clipped_end(r)) {
                clip[n] += 1;
                rs += c;
            }
            if let Some(p) = hit_point(r, scene) {
                let tri = r.hit.unwrap().1;
                if path.iter().all(|&m| box_contains(&bvh.nodes[m].bounds, p)) && !own.contains(&tri) {
                    re += c;
                }
            }
        }
    }
    let k = rays.len().max(1) as f64;
    (rs / k, ro / k, re / hits, open, clip)
}

#[test]
fn walks_equal_the_brute_force_definitions() {
    let mut rng = Rng::new(7);
    for case in 0..24u64 {
        let scene = if case % 2 == 0 { random_soup(30 + case as usize * 3, 0.3, case) } else { clustered(3, 12, case) };
        let bvh = median_tree(&scene, 1 + (case % 4) as usize, &mut rng, case % 3 == 0);
        let rays = random_rays(&scene, 150, &mut rng);
        assert!(rays.iter().filter(|r| r.hit.is_some()).count() > 10, "case {case}: too few hits to test");
        let m = ray_weighted_metrics(&bvh, &scene, &rays, COST).unwrap();
        let (rs, ro, re, open, clip) = brute(&bvh, &scene, &rays);
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-9 * a.abs().max(b.abs()).max(1.0);
        assert!(close(m.rsah, rs), "case {case}: rsah {} vs {rs}", m.rsah);
        assert!(close(m.rsah_open, ro), "case {case}: rsah_open {} vs {ro}", m.rsah_open);
        assert!(close(m.repo, re), "case {case}: repo {} vs {re}", m.repo);
        assert!(close(m.rsah, m.rsah_inner + m.rsah_leaf) && close(m.repo, m.repo_inner + m.repo_leaf));
        if case % 3 == 0 {
            assert!(m.repo > 0.0, "case {case}: enlarged boxes must overlap foreign hit points");
        }
        assert!(m.rsah <= m.rsah_open + 1e-12);
        let counts = node_ray_counts(&bvh, &rays);
        assert_eq!((counts.open, counts.clipped), (open, clip), "case {case}");
    }
}

/// Uniform random lines meeting the box `b` (the isotropic line measure restricted to lines
/// that hit it): a point uniform by area on its surface, a cosine-weighted inward direction.
fn uniform_lines(b: &bvhq_core::Aabb, n: usize, seed: u64) -> Vec<SampledRay> {
    let mut rng = Rng::new(seed);
    let e = b.extent().as_dvec3();
    let faces = [e.y * e.z, e.y * e.z, e.x * e.z, e.x * e.z, e.x * e.y, e.x * e.y];
    let total: f64 = faces.iter().sum();
    (0..n)
        .map(|_| {
            let mut u = rng.f64() * total;
            let mut f = 0;
            while f < 5 && u >= faces[f] {
                u -= faces[f];
                f += 1;
            }
            let axis = f / 2;
            let (a1, a2) = ((axis + 1) % 3, (axis + 2) % 3);
            let mut p = b.min.as_dvec3();
            p[axis] = if f % 2 == 0 { b.min[axis] as f64 } else { b.max[axis] as f64 };
            p[a1] += rng.f64() * e[a1];
            p[a2] += rng.f64() * e[a2];
            // cosine-weighted about the inward normal
            let (r1, r2) = (rng.f64(), rng.f64());
            let (s, phi) = (r1.sqrt(), 2.0 * std::f64::consts::PI * r2);
            let mut d = glam::DVec3::ZERO;
            d[a1] = s * phi.cos();
            d[a2] = s * phi.sin();
            d[axis] = (1.0 - r1).sqrt() * if f % 2 == 0 { 1.0 } else { -1.0 };
            SampledRay {
                org: p.as_vec3().to_array(),
                dir: d.as_vec3().to_array(),
                t_min: 0.0,
                t_max: f32::INFINITY,
                hit: None,
            }
        })
        .collect()
}

#[test]
fn open_rsah_of_uniform_lines_converges_to_the_sah() {
    let scene = clustered(4, 25, 3);
    let bvh = median_tree(&scene, 2, &mut Rng::new(1), false);
    let sah = sah_cost(&bvh, COST);
    let rays = uniform_lines(&bvh.nodes[0].bounds, 200_000, 11);
    let m = ray_weighted_metrics(&bvh, &scene, &rays, COST).unwrap();
    // Every line meets the root box (up to rounding at its surface).
    assert!(m.root_miss_fraction < 1e-3, "{m:?}");
    // Per-line cost has a standard deviation of the order of the SAH itself: 200 000 lines
    // give a standard error below 0.5 % of it; 2 % is more than four standard errors.
    assert!((m.rsah_open - sah).abs() < 0.02 * sah, "rsah_open {} vs SAH {sah}", m.rsah_open);
    // and the measured conditional probabilities follow SA(child)/SA(parent)
    let counts = node_ray_counts(&bvh, &rays);
    let agree = sah_probability_agreement(&bvh, &counts.open);
    assert!(agree.correlation > 0.95 && agree.mean_difference.abs() < 0.02, "{agree:?}");
    // while rays from one point break the SAH's assumption
    let c = bvh.nodes[0].bounds.center();
    let point: Vec<SampledRay> = uniform_lines(&bvh.nodes[0].bounds, 20_000, 12)
        .into_iter()
        .map(|r| SampledRay { org: (c + Vec3::new(0.01, 0.02, 0.03)).to_array(), ..r })
        .collect();
    let m2 = ray_weighted_metrics(&bvh, &scene, &point, COST).unwrap();
    assert!((m2.rsah_open - sah).abs() > 0.05 * sah, "{} vs {sah}", m2.rsah_open);
}

/// A ray hitting an axis-aligned wall enters the wall's flat leaf box exactly at its hit
/// distance; with the distance rounded down to f32 the clipped segment must still meet that
/// leaf, or interiors would show a third of their rays meeting no leaf.
#[test]
fn a_hit_on_a_flat_leaf_box_meets_its_leaf_whatever_the_rounding() {
    let p = vec![Vec3::new(0.0, 0.0, 1.0), Vec3::new(4.0, 0.0, 1.0), Vec3::new(0.0, 4.0, 1.0)];
    let s = Scene::new("wall", "<test>", p, vec![[0, 1, 2]]).unwrap();
    let r0 = Reference { tri: 0, bounds: s.triangle_bounds(0) };
    let bvh = Bvh { nodes: vec![Node::leaf(r0.bounds, 0, 1)], refs: vec![r0], info: BuildInfo::manual(&s) };
    let mut rng = Rng::new(11);
    let mut rays = Vec::new();
    for _ in 0..500 {
        let org = [rng.f32() * 0.5, rng.f32() * 0.5, rng.f32() * 0.5 - 0.7];
        let dir = [rng.f32() * 0.3 + 0.05, rng.f32() * 0.3 + 0.05, 0.5 + rng.f32()];
        // the exact distance to z = 1, then the f32 just below it (the worst rounding)
        let t = (1.0 - org[2] as f64) / dir[2] as f64;
        let t32 = t as f32;
        let t_down = if t32 as f64 >= t { f32::from_bits(t32.to_bits() - 1) } else { t32 };
        rays.push(ray(org, dir, f32::INFINITY, Some((t_down, 0))));
    }
    let m = ray_weighted_metrics(&bvh, &s, &rays, COST).unwrap();
    assert_eq!(m.no_leaf_fraction, 0.0, "{m:?}");
    // every ray meets the one leaf (one triangle) before its hit: RSAH = C_tri · 1
    assert!((m.rsah - 1.0).abs() < 1e-12, "{m:?}");
}
