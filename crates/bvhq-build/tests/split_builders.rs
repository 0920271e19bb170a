//! The triangle-splitting builders (sbvh, streelet) and the STreelet pre-pass: valid trees,
//! fragments that partition each triangle, equality with sweep_sah without spatial splits,
//! the reference budget, determinism, degenerate input, and SAH against sweep_sah.
//!
//! The partition and SAH checks use small functions written here, independent of the
//! builders' own clipping code.

use bvhq_build::builders::lbvh::lbvh_from_refs;
use bvhq_build::builders::sbvh::SbvhParams;
use bvhq_build::builders::streelet::{Streelet, StreeletParams};
use bvhq_build::builders::sweep_sah::{SweepSah, SweepSahParams};
use bvhq_build::optimize::treelet::optimize_treelets;
use bvhq_build::split::presplit::{presplit_references, PresplitParams};
use bvhq_build::{make_builder, Builder};
use bvhq_core::testing::{awkward_soup, clustered, icosphere, random_soup};
use bvhq_core::{rng::Rng, treefile, Aabb, Bvh, Reference, Scene, Vec3};
use glam::DVec3;
use proptest::prelude::*;

fn kv(pairs: &[(&str, &str)]) -> Vec<(String, String)> {
    pairs.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect()
}

fn sbvh(pairs: &[(&str, &str)]) -> Box<dyn Builder> {
    make_builder("sbvh", &kv(pairs)).unwrap()
}

fn streelet(pairs: &[(&str, &str)]) -> Box<dyn Builder> {
    make_builder("streelet", &kv(pairs)).unwrap()
}

/// `n` parallel long slivers along the main diagonal at random offsets: no object split can
/// separate them, spatial splits can.
fn diagonal_strands(n: usize, seed: u64) -> Scene {
    let mut r = Rng::new(seed);
    let mut p = Vec::new();
    for _ in 0..n {
        let o = Vec3::new(r.f32(), r.f32(), 0.0);
        p.extend([o, o + Vec3::ONE, o + Vec3::new(1.0, 1.0, 0.99)]);
    }
    let idx = (0..n as u32).map(|t| [3 * t, 3 * t + 1, 3 * t + 2]).collect();
    Scene::new(format!("strands{n}"), "test:strands", p, idx).unwrap()
}

fn sweep() -> SweepSah {
    SweepSah::new(SweepSahParams::default())
}

/// `n` long thin triangles along random diagonals: boxes overlap heavily.
fn diagonal_slivers(n: usize, seed: u64) -> Scene {
    let mut r = Rng::new(seed);
    let mut p = Vec::new();
    for _ in 0..n {
        let a = Vec3::new(r.f32(), r.f32(), r.f32());
        let b = Vec3::new(r.f32(), r.f32(), r.f32());
        let off = Vec3::new(r.f32(), r.f32(), r.f32()) * 0.01;
        p.extend([a, b, a + off]);
    }
    let idx = (0..n as u32).map(|t| [3 * t, 3 * t + 1, 3 * t + 2]).collect();
    Scene::new(format!("slivers{n}"), "test:slivers", p, idx).unwrap()
}

// ---- independent checks ------------------------------------------------------------------

/// Area of triangle ∩ box: Sutherland–Hodgman against the six planes, fan area, f64.
fn clipped_area(tri: [Vec3; 3], b: &Aabb) -> f64 {
    if b.is_empty() {
        return 0.0;
    }
    let mut poly: Vec<DVec3> = tri.iter().map(|v| v.as_dvec3()).collect();
    for axis in 0..3 {
        for (pos, keep_below) in [(b.min[axis] as f64, false), (b.max[axis] as f64, true)] {
            let inside = |p: &DVec3| if keep_below { p[axis] <= pos } else { p[axis] >= pos };
            let mut out = Vec::new();
            for i in 0..poly.len() {
                let (prev, cur) = (poly[(i + poly.len() - 1) % poly.len()], poly[i]);
                if inside(&cur) != inside(&prev) {
                    let t = (pos - prev[axis]) / (cur[axis] - prev[axis]);
                    out.push(prev + (cur - prev) * t);
                }
                if inside(&cur) {
                    out.push(cur);
                }
            }
            poly = out;
            if poly.is_empty() {
                return 0.0;
            }
        }
    }
    let mut twice = DVec3::ZERO;
    for i in 1..poly.len().saturating_sub(1) {
        twice += (poly[i] - poly[0]).cross(poly[i + 1] - poly[0]);
    }
    0.5 * twice.length()
}

/// Asserts that the reference boxes of each triangle cut it into pieces whose areas sum to its
/// area (1e-6 relative) and that no two pieces overlap.
fn assert_fragments_partition(scene: &Scene, refs: &[Reference]) {
    let mut by_tri: Vec<Vec<Aabb>> = vec![Vec::new(); scene.triangle_count()];
    for r in refs {
        by_tri[r.tri as usize].push(r.bounds);
    }
    for (t, boxes) in by_tri.iter().enumerate() {
        assert!(!boxes.is_empty(), "triangle {t} has no reference");
        let tri = scene.triangle(t);
        let area = scene.triangle_area(t);
        let tol = 1e-6 * area + 1e-12;
        let sum: f64 = boxes.iter().map(|b| clipped_area(tri, b)).sum();
        assert!((sum - area).abs() <= tol, "triangle {t}: fragments sum to {sum}, area {area} ({} refs)", boxes.len());
        if boxes.len() > 1 {
            for i in 0..boxes.len() {
                for j in i + 1..boxes.len() {
                    let o = clipped_area(tri, &boxes[i].intersection(&boxes[j]));
                    assert!(o <= tol, "triangle {t}: fragments {i} and {j} overlap by {o} (area {area})");
                }
            }
        }
    }
}

// SAH (C_inn 1.2, C_tri 1.0, distinct triangles per leaf), shared with the sbvh bench.
#[path = "../benches/common/mod.rs"]
mod common;
use common::sah;

fn duplicate_fraction(bvh: &Bvh, scene: &Scene) -> f64 {
    bvh.refs.len() as f64 / scene.triangle_count() as f64 - 1.0
}

fn check_tree(builder: &dyn Builder, scene: &Scene) -> Bvh {
    let bvh = builder.build(scene).unwrap();
    if let Err(e) = bvh.validate(scene) {
        panic!("{} on {}: {e}", builder.name(), scene.name);
    }
    assert!(bvh.info.splits_references);
    assert_eq!(bvh.info.builder, builder.name());
    assert_eq!(bvh.info.params, builder.params());
    bvh
}

// ---- sbvh ----------------------------------------------------------------------------------

#[test]
fn sbvh_without_spatial_splits_is_sweep_sah() {
    let mut stack = Vec::new();
    let mut idx = Vec::new();
    for k in 0..40u32 {
        // 40 coincident triangles force sweep_sah's median rule below the leaf limit
        stack.extend([Vec3::ZERO, Vec3::X, Vec3::Y]);
        idx.push([3 * k, 3 * k + 1, 3 * k + 2]);
    }
    let coincident = Scene::new("stack", "test", stack, idx).unwrap();
    let scenes = [
        random_soup(300, 0.1, 1),
        awkward_soup(120, 2),
        clustered(4, 50, 3),
        icosphere(2),
        diagonal_slivers(200, 4),
        coincident,
    ];
    for scene in &scenes {
        let reference = sweep().build(scene).unwrap();
        let b = sbvh(&[("alpha", "inf")]).build(scene).unwrap();
        assert_eq!(b.nodes, reference.nodes, "{}", scene.name);
        assert_eq!(b.refs, reference.refs, "{}", scene.name);
        // also when the budget forbids duplicates
        let b = sbvh(&[("max_duplicates_fraction", "0")]).build(scene).unwrap();
        assert_eq!(b.nodes, reference.nodes, "{}", scene.name);
    }
}

#[test]
fn sbvh_splits_overlapping_triangles_and_lowers_the_sah() {
    let scene = diagonal_strands(100, 7);
    let base = sweep().build(&scene).unwrap();
    let split = check_tree(sbvh(&[]).as_ref(), &scene);
    let dup = duplicate_fraction(&split, &scene);
    let (s_split, s_base) = (sah(&split), sah(&base));
    assert!(dup > 1.0, "duplicate fraction {dup}");
    assert!(s_split < 0.75 * s_base, "sbvh SAH {s_split} vs sweep_sah {s_base}");
    assert_fragments_partition(&scene, &split.refs);
    // on random long slivers the gain is smaller, but there is one
    let scene = diagonal_slivers(300, 8);
    let (base, split) = (sweep().build(&scene).unwrap(), check_tree(sbvh(&[]).as_ref(), &scene));
    assert!(split.refs.len() > scene.triangle_count());
    assert!(sah(&split) < sah(&base), "sbvh SAH {} vs sweep_sah {}", sah(&split), sah(&base));
    // a larger α allows fewer spatial splits
    let fewer = check_tree(sbvh(&[("alpha", "1e-2")]).as_ref(), &scene);
    assert!(fewer.refs.len() <= split.refs.len());
    assert!(sah(&fewer) <= sah(&base));
    assert_fragments_partition(&scene, &fewer.refs);
}

#[test]
fn sbvh_reference_budget_is_respected() {
    let scene = diagonal_slivers(300, 11);
    let n = scene.triangle_count();
    let free = check_tree(sbvh(&[("alpha", "0")]).as_ref(), &scene);
    assert!(free.refs.len() as f64 > 1.2 * n as f64, "unlimited: {} refs", free.refs.len());
    let cap = (1.1 * n as f64) as usize;
    let capped = check_tree(sbvh(&[("alpha", "0"), ("max_references", &cap.to_string())]).as_ref(), &scene);
    assert!(capped.refs.len() <= cap, "{} > {cap}", capped.refs.len());
    assert!(capped.refs.len() > n, "the budget should still be used");
    assert_fragments_partition(&scene, &capped.refs);
    let frac = check_tree(sbvh(&[("alpha", "0"), ("max_duplicates_fraction", "0.05")]).as_ref(), &scene);
    assert!(frac.refs.len() as f64 <= 1.05 * n as f64);
    let none = check_tree(sbvh(&[("alpha", "0"), ("max_references", "1")]).as_ref(), &scene);
    assert_eq!(none.refs.len(), n);
    // 0 means no cap
    let zero = sbvh(&[("alpha", "0"), ("max_references", "0")]).build(&scene).unwrap();
    assert_eq!(zero.refs.len(), free.refs.len());
}

/// `copies` copies of each of `tris`, in turn.
fn copies_of(tris: &[[Vec3; 3]], copies: usize) -> Scene {
    let p: Vec<Vec3> = tris.iter().flatten().copied().collect();
    let idx = (0..copies).flat_map(|_| (0..tris.len() as u32).map(|t| [3 * t, 3 * t + 1, 3 * t + 2])).collect();
    Scene::new("copies", "test", p, idx).unwrap()
}

/// Identical triangles: every spatial split would give both sides a copy of every reference,
/// and again below; SBVH makes none (it made 64 references per triangle, the old hidden guard).
#[test]
fn sbvh_on_identical_triangles_makes_no_duplicates() {
    let tri = [Vec3::ZERO, Vec3::new(1.0, 0.0, 0.0), Vec3::new(0.0, 1.0, 1.0)];
    let scene = copies_of(&[tri], 3000);
    for alpha in ["1e-5", "0"] {
        let b = check_tree(sbvh(&[("alpha", alpha)]).as_ref(), &scene);
        assert_eq!(b.refs.len(), scene.triangle_count(), "alpha {alpha}");
    }
}

/// Groups of coincident triangles (long slivers, segments, points and a flat one, crossing
/// each other): spatial splits separate the groups but never multiply the copies of one
/// group alone, and every budget holds.
#[test]
fn sbvh_on_coincident_groups_stays_within_its_budget() {
    let tris = [
        [Vec3::ZERO, Vec3::ONE, Vec3::new(1.0, 1.0, 0.99)],
        [Vec3::new(1.0, 0.0, 0.0), Vec3::new(0.0, 1.0, 1.0), Vec3::new(0.0, 1.0, 0.98)],
        [Vec3::new(0.0, 0.5, 0.0), Vec3::new(0.5, 0.5, 0.5), Vec3::new(1.0, 0.5, 1.0)],
        [Vec3::splat(0.3); 3],
        [Vec3::new(0.0, 0.0, 0.5), Vec3::new(1.0, 0.0, 0.5), Vec3::new(0.0, 1.0, 0.5)],
    ];
    let scene = copies_of(&tris, 600);
    let n = scene.triangle_count();
    let free = check_tree(sbvh(&[("alpha", "0")]).as_ref(), &scene);
    assert!(free.refs.len() > n, "the groups should still be split apart");
    assert!(free.refs.len() <= 64 * n);
    assert_fragments_partition(&scene, &free.refs);
    for cap in ["1", "1.5", "4"] {
        let b = check_tree(sbvh(&[("alpha", "0"), ("max_references_per_triangle", cap)]).as_ref(), &scene);
        let limit = (n as f64 * cap.parse::<f64>().unwrap()).floor() as usize;
        assert!(b.refs.len() <= limit, "cap {cap}: {} > {limit}", b.refs.len());
        assert_fragments_partition(&scene, &b.refs);
    }
    assert_eq!(sbvh(&[]).params()["max_references_per_triangle"], 64.0);
}

/// A hash of a tree's nodes and references (not its recorded parameters).
fn topology_hash(bvh: &Bvh) -> String {
    let mut bytes = Vec::new();
    let push_box = |bytes: &mut Vec<u8>, b: &Aabb| {
        for v in b.min.to_array().iter().chain(b.max.to_array().iter()) {
            bytes.extend(v.to_bits().to_le_bytes());
        }
    };
    for n in &bvh.nodes {
        push_box(&mut bytes, &n.bounds);
        let (a, b, leaf) = match n.kind {
            bvhq_core::NodeKind::Inner { left, right } => (left, right, 0u8),
            bvhq_core::NodeKind::Leaf { first, count } => (first, count, 1u8),
        };
        bytes.push(leaf);
        bytes.extend(a.to_le_bytes());
        bytes.extend(b.to_le_bytes());
    }
    for r in &bvh.refs {
        bytes.extend(r.tri.to_le_bytes());
        push_box(&mut bytes, &r.bounds);
    }
    bvhq_core::hash::content_hash(&[&bytes])
}

/// Zoo scenes: the reference budget, the coincident-fragment rule and the shared clipper
/// leave the trees of ordinary scenes exactly as they were (hashes of the trees `bvhq build`
/// wrote before those changes), heavy-overlap hair with 44 references per triangle included.
#[test]
fn zoo_trees_are_unchanged_by_the_budget_and_the_clipper() {
    let expected = [
        ("hair", 12000, 1, "sbvh", "257cb85baddf7970d13f42138d5f8afc"),
        ("hair", 12000, 1, "streelet", "e021a45cff81eeca57ea94b7b8f1f2fb"),
        ("vegetation", 12000, 2, "sbvh", "8c9b5960e9e458e2636fa03c39a7b2e0"),
        ("city", 12000, 3, "sbvh", "0757316d2d96943fc6eb5d362db18a0f"),
        ("car", 12000, 6, "sbvh", "21035dc55fc5ad38e0c27772efb20c5c"),
        ("conference", 12000, 4, "sbvh", "e98b1b1d91842f7dc1a544137bc1f9d8"),
        ("conference", 12000, 4, "streelet", "d6720a854de15a6812c87769f33921c2"),
        ("scanned", 12000, 5, "streelet", "415b5db9c32c67f31f4ff6a029993bff"),
    ];
    let mut wrong = Vec::new();
    for (kind, budget, seed, builder, want) in expected {
        let scene = bvhq_scenes::zoo::generate(kind, budget, seed).unwrap();
        let bvh = make_builder(builder, &[]).unwrap().build(&scene).unwrap();
        let got = topology_hash(&bvh);
        if got != want {
            wrong.push(format!("{kind}:{budget}:{seed} {builder}: {got}"));
        }
    }
    assert!(wrong.is_empty(), "changed trees:\n{}", wrong.join("\n"));
}

#[test]
fn degenerate_and_coincident_triangles_never_crash() {
    // points, collinear triangles, axis-flat triangles and many coincident long triangles,
    // with α = 0 (spatial splits everywhere they pay)
    let mut p = Vec::new();
    let mut idx = Vec::new();
    let mut add = |tri: [Vec3; 3], idx: &mut Vec<[u32; 3]>| {
        let v = p.len() as u32;
        p.extend(tri);
        idx.push([v, v + 1, v + 2]);
    };
    for k in 0..30 {
        let f = k as f32 * 0.03;
        add([Vec3::splat(f); 3], &mut idx);
        add([Vec3::new(f, 0.0, 0.0), Vec3::new(f + 0.5, 0.5, 0.5), Vec3::new(f + 1.0, 1.0, 1.0)], &mut idx);
        add([Vec3::new(0.5, f, 0.0), Vec3::new(0.5, f + 0.2, 0.0), Vec3::new(0.5, f, 0.3)], &mut idx);
    }
    for _ in 0..60 {
        add([Vec3::ZERO, Vec3::ONE, Vec3::new(1.0, 1.0, 0.99)], &mut idx);
    }
    let scene = Scene::new("degenerate", "test", p, idx).unwrap();
    for alpha in ["0", "1e-5"] {
        let b = check_tree(sbvh(&[("alpha", alpha)]).as_ref(), &scene);
        assert!(b.refs.len() as u64 <= 64 * scene.triangle_count() as u64);
        assert_fragments_partition(&scene, &b.refs);
    }
    for quota in ["0.3", "1"] {
        let b = check_tree(streelet(&[("split_quota", quota)]).as_ref(), &scene);
        assert!(b.refs.len() <= 2 * scene.triangle_count());
    }
    // a single triangle and a scene of one point
    let one = Scene::new("one", "test", vec![Vec3::ZERO, Vec3::ONE, Vec3::X], vec![[0, 1, 2]]).unwrap();
    let point = Scene::new("pt", "test", vec![Vec3::ONE; 3], vec![[0, 1, 2], [0, 1, 2]]).unwrap();
    for s in [&one, &point] {
        check_tree(sbvh(&[("alpha", "0")]).as_ref(), s);
        check_tree(streelet(&[("split_quota", "1")]).as_ref(), s);
    }
}

#[test]
fn builds_are_deterministic_across_thread_counts() {
    let scene = diagonal_slivers(1500, 5);
    let builders = [sbvh(&[]), streelet(&[])];
    for b in &builders {
        let bytes = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| treefile::to_bytes(&b.build(&scene).unwrap(), serde_json::json!({})))
        };
        let one = bytes(1);
        assert_eq!(one, bytes(4), "{}", b.name());
        assert_eq!(one, bytes(1), "{}", b.name());
    }
}

#[test]
fn bad_parameters_are_rejected_by_name() {
    for (builder, key, value) in [
        ("sbvh", "alpha", "-1"),
        ("sbvh", "spatial_bins", "0"),
        ("sbvh", "spatial_bins", "1"),
        ("sbvh", "max_leaf_size", "0"),
        ("sbvh", "max_duplicates_fraction", "-0.5"),
        ("sbvh", "max_references", "-3"),
        ("sbvh", "max_references_per_triangle", "0.5"),
        ("sbvh", "max_references_per_triangle", "65"),
        ("sbvh", "max_references_per_triangle", "NaN"),
        ("sbvh", "c_inn", "0"),
        ("streelet", "split_quota", "1.5"),
        ("streelet", "split_quota", "-0.1"),
        ("streelet", "bisection_rounds", "0"),
        ("streelet", "max_leaf_size", "0"),
        ("streelet", "gamma", "0"),
        ("streelet", "morton_bits", "7"),
    ] {
        let e = make_builder(builder, &kv(&[(key, value)])).err().unwrap_or_else(|| panic!("{builder} {key}={value}"));
        assert!(e.to_string().contains(key), "{builder} {key}={value}: {e}");
    }
    assert!(make_builder("sbvh", &kv(&[("alpha", "inf"), ("max_references", "100")])).is_ok());
    // the recorded parameters are the full set
    let p = sbvh(&[]).params();
    assert_eq!(p, serde_json::to_value(SbvhParams::default()).unwrap());
    assert_eq!(p["alpha"], 1e-5);
    assert_eq!(p["spatial_bins"], 128);
    assert_eq!(streelet(&[]).params()["split_quota"], 0.3);
}

// ---- streelet and the pre-pass ---------------------------------------------------------------

#[test]
fn presplit_fragments_partition_and_respect_the_quota() {
    for scene in [diagonal_slivers(500, 21), awkward_soup(100, 22), icosphere(2)] {
        let n = scene.triangle_count();
        for quota in [0.0, 0.1, 0.3, 1.0] {
            let refs = presplit_references(&scene, &PresplitParams { split_quota: quota, bisection_rounds: 6 });
            assert!(refs.len() as f64 <= n as f64 * (1.0 + quota) + 1e-9, "{} refs for quota {quota}", refs.len());
            for r in &refs {
                assert!(!r.bounds.is_empty() && scene.triangle_bounds(r.tri as usize).contains_aabb(&r.bounds));
            }
            assert_fragments_partition(&scene, &refs);
        }
    }
    // the slivers are what the budget is for: it is mostly spent
    let scene = diagonal_slivers(500, 21);
    let refs = presplit_references(&scene, &PresplitParams::default());
    assert!(refs.len() as f64 >= 1.15 * 500.0, "{} refs", refs.len());
}

#[test]
fn streelet_splits_and_beats_its_unsplit_self() {
    let scene = diagonal_slivers(600, 31);
    let split = check_tree(streelet(&[]).as_ref(), &scene);
    let plain = check_tree(streelet(&[("split_quota", "0")]).as_ref(), &scene);
    assert_eq!(plain.refs.len(), scene.triangle_count());
    let dup = duplicate_fraction(&split, &scene);
    assert!(dup > 0.0 && dup <= 0.3, "duplicate fraction {dup}");
    assert!(sah(&split) < sah(&plain), "streelet {} vs unsplit {}", sah(&split), sah(&plain));
    let capped = check_tree(streelet(&[("max_leaf_size", "4")]).as_ref(), &scene);
    assert!(capped.nodes.iter().all(|n| n.ref_range().filter(|r| r.len() > 4).is_none()));
    let direct = Streelet::new(StreeletParams::default()).build(&scene).unwrap();
    assert_eq!(direct, split);
}

// ---- properties over generated scenes ---------------------------------------------------------

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, .. ProptestConfig::default() })]

    #[test]
    fn split_builders_give_valid_partitioning_trees(
        n in 1usize..160,
        size in 0.01f32..0.9,
        seed in 0u64..1000,
        awkward in any::<bool>(),
        alpha_exp in -7i32..-1,
        quota in 0.0f64..1.0,
    ) {
        let scene = if awkward { awkward_soup(n, seed) } else { random_soup(n, size, seed) };
        let alpha = format!("{}", 10f64.powi(alpha_exp));
        let b = check_tree(sbvh(&[("alpha", &alpha), ("spatial_bins", "16")]).as_ref(), &scene);
        assert_fragments_partition(&scene, &b.refs);
        let quota = format!("{quota}");
        let s = check_tree(streelet(&[("split_quota", &quota)]).as_ref(), &scene);
        prop_assert!(s.refs.len() <= 2 * scene.triangle_count());
        // The pipeline up to the leaf collapse keeps the pre-pass fragments, which partition
        // each triangle. (The collapse merges fragments of a triangle that meet in one leaf
        // into their union box, which may overlap the triangle's other fragments.)
        let p = StreeletParams { split_quota: quota.parse().unwrap(), ..StreeletParams::default() };
        let refs = presplit_references(&scene, &p.presplit());
        let mut t = lbvh_from_refs(&scene, refs, &p.lbvh(), "streelet", serde_json::json!({}), true);
        optimize_treelets(&mut t, &scene, &p.treelet());
        prop_assert!(t.validate(&scene).is_ok());
        assert_fragments_partition(&scene, &t.refs);
    }

}

#[test]
fn sbvh_sah_is_no_worse_than_sweep_sah_on_overlapping_scenes() {
    for seed in 0..6 {
        for n in [20, 60, 150] {
            let scene = diagonal_strands(n, seed);
            let base = sah(&sweep().build(&scene).unwrap());
            let split = sah(&sbvh(&[]).build(&scene).unwrap());
            assert!(split <= base, "{}: sbvh {split} vs sweep_sah {base}", scene.name);
        }
    }
}
