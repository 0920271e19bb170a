//! Tests of the three foundation builders (lbvh, sweep_sah, binned_sah): validity over many
//! generated scenes, LBVH topology against a recursive highest-differing-bit split, sweep
//! decisions against brute force on small inputs, binned vs sweep, determinism, parameters.
//! (The Stanford dragon against the paper's Table 3: crates/bvhq/tests/paper_table3.rs.)

use bvhq_build::builders::binned_sah::{BinnedSah, BinnedSahParams};
use bvhq_build::builders::lbvh::{sorted_morton_codes, Lbvh, LbvhParams, MortonGrid};
use bvhq_build::builders::sweep_sah::{SweepSah, SweepSahParams};
use bvhq_build::{make_builder, Builder};
use bvhq_core::{testing, treefile, Aabb, Bvh, NodeKind, Scene, Vec3};
use proptest::prelude::*;

// ---------------------------------------------------------------------------------------
// Independent helpers

/// SAH = (C_inn·Σ_inner A + C_tri·Σ_leaf N·A) / A_root, surface areas in f64.
fn sah(bvh: &Bvh, c_inn: f64, c_tri: f64) -> f64 {
    let area = |b: &Aabb| {
        if b.is_empty() {
            return 0.0;
        }
        let d = (b.max - b.min).as_dvec3();
        2.0 * (d.x * d.y + d.y * d.z + d.z * d.x)
    };
    let root = area(&bvh.nodes[0].bounds);
    let mut total = 0.0;
    for n in &bvh.nodes {
        total += match n.kind {
            NodeKind::Inner { .. } => c_inn * area(&n.bounds),
            NodeKind::Leaf { count, .. } => c_tri * count as f64 * area(&n.bounds),
        };
    }
    if root > 0.0 {
        total / root
    } else {
        c_tri * bvh.refs.len() as f64
    }
}

/// Half area in f64.
fn half_area(b: &Aabb) -> f64 {
    if b.is_empty() {
        return 0.0;
    }
    let d = (b.max - b.min).as_dvec3();
    d.x * d.y + d.y * d.z + d.z * d.x
}

/// The triangle ids under every node, sorted, as a sorted list of sets: the tree's topology
/// independent of node numbering and child order.
fn subtree_sets(bvh: &Bvh) -> Vec<Vec<u32>> {
    fn walk(bvh: &Bvh, i: usize, out: &mut Vec<Vec<u32>>) -> Vec<u32> {
        let n = &bvh.nodes[i];
        let mut set = match n.kind {
            NodeKind::Leaf { .. } => bvh.leaf_refs(n).iter().map(|r| r.tri).collect(),
            NodeKind::Inner { left, right } => {
                let mut s = walk(bvh, left as usize, out);
                s.extend(walk(bvh, right as usize, out));
                s
            }
        };
        set.sort_unstable();
        out.push(set.clone());
        set
    }
    let mut out = Vec::new();
    walk(bvh, 0, &mut out);
    out.sort();
    out
}

fn builders_under_test() -> Vec<Box<dyn Builder>> {
    vec![
        Box::new(Lbvh::new(LbvhParams { morton_bits: 10 })),
        Box::new(Lbvh::new(LbvhParams { morton_bits: 21 })),
        Box::new(SweepSah::new(SweepSahParams::default())),
        Box::new(SweepSah::new(SweepSahParams { max_leaf_size: 1, ..Default::default() })),
        Box::new(SweepSah::new(SweepSahParams { max_leaf_size: 3, max_depth: 4, ..Default::default() })),
        Box::new(BinnedSah::new(BinnedSahParams::default())),
        Box::new(BinnedSah::new(BinnedSahParams { bins: 2, max_leaf_size: 1, ..Default::default() })),
        Box::new(BinnedSah::new(BinnedSahParams { bins: 1024, max_leaf_size: 2, max_depth: 3, ..Default::default() })),
    ]
}

fn coincident_scene(n: usize) -> Scene {
    let p = vec![Vec3::new(0.5, 0.5, 0.5), Vec3::new(0.6, 0.5, 0.5), Vec3::new(0.5, 0.7, 0.5)];
    Scene::new("coincident", "<test>", p, vec![[0, 1, 2]; n]).unwrap()
}

fn point_scene(n: usize) -> Scene {
    // Every triangle is the same point: every box has zero area.
    Scene::new("points", "<test>", vec![Vec3::ONE], vec![[0, 0, 0]; n]).unwrap()
}

fn line_scene(n: usize) -> Scene {
    // Zero-area triangles along the x axis: flat boxes, distinct centroids on one axis.
    let mut p = Vec::new();
    let mut idx = Vec::new();
    for i in 0..n as u32 {
        let x = i as f32;
        p.extend([Vec3::new(x, 0.0, 0.0), Vec3::new(x + 0.5, 0.0, 0.0), Vec3::new(x + 0.25, 0.0, 0.0)]);
        idx.push([3 * i, 3 * i + 1, 3 * i + 2]);
    }
    Scene::new("line", "<test>", p, idx).unwrap()
}

fn check_builder(b: &dyn Builder, scene: &Scene) -> Bvh {
    let bvh = b.build(scene).unwrap_or_else(|e| panic!("{} on {}: {e}", b.name(), scene.name));
    bvh.validate(scene).unwrap_or_else(|e| panic!("{} {} on {}: {e}", b.name(), b.params(), scene.name));
    assert_eq!(bvh.info.builder, b.name());
    assert_eq!(bvh.info.params, b.params());
    assert_eq!(bvh.refs.len(), scene.triangle_count());
    bvh
}

// ---------------------------------------------------------------------------------------
// Validity

#[test]
fn every_builder_validates_on_generated_and_degenerate_scenes() {
    let scenes = vec![
        testing::random_soup(1, 0.1, 1),
        testing::random_soup(2, 0.1, 2),
        testing::random_soup(300, 0.05, 3),
        testing::random_soup(500, 0.8, 4),
        testing::awkward_soup(200, 5),
        testing::clustered(5, 40, 6),
        testing::icosphere(3),
        coincident_scene(100),
        point_scene(70),
        line_scene(90),
    ];
    for b in builders_under_test() {
        for s in &scenes {
            let bvh = check_builder(b.as_ref(), s);
            if b.name() == "lbvh" {
                assert_eq!(bvh.leaf_count(), s.triangle_count());
            }
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]
    #[test]
    fn every_builder_validates_on_random_soups(n in 1usize..400, size in 0.0f32..1.5, seed in any::<u64>()) {
        let scenes = [testing::random_soup(n, size, seed), testing::awkward_soup(n / 2, seed)];
        for b in builders_under_test() {
            for s in &scenes {
                check_builder(b.as_ref(), s);
            }
        }
    }
}

// ---------------------------------------------------------------------------------------
// LBVH topology

/// A naive Morton code: bit k of each axis cell at bit 3k (+2 for x, +1 for y).
fn naive_morton(cell: [u32; 3], bits: u32) -> u64 {
    let mut code = 0u64;
    for k in 0..bits {
        for (a, shift) in [(0, 2), (1, 1), (2, 0)] {
            code |= (((cell[a] >> k) & 1) as u64) << (3 * k + shift);
        }
    }
    code
}

/// The radix tree by its definition: split a sorted range where the highest bit that differs
/// between its first and last key turns to 1; key = (code, sorted position).
fn highest_bit_tree(codes: &[u64], tris: &[u32]) -> Vec<Vec<u32>> {
    fn rec(keys: &[u128], tris: &[u32], lo: usize, hi: usize, out: &mut Vec<Vec<u32>>) {
        let mut set: Vec<u32> = tris[lo..=hi].to_vec();
        set.sort_unstable();
        out.push(set);
        if lo == hi {
            return;
        }
        let bit = 127 - (keys[lo] ^ keys[hi]).leading_zeros();
        let m = (lo + 1..=hi).find(|&m| (keys[m] >> bit) & 1 == 1).unwrap();
        rec(keys, tris, lo, m - 1, out);
        rec(keys, tris, m, hi, out);
    }
    let keys: Vec<u128> = codes.iter().enumerate().map(|(i, &c)| ((c as u128) << 32) | i as u128).collect();
    let mut out = Vec::new();
    rec(&keys, tris, 0, codes.len() - 1, &mut out);
    out.sort();
    out
}

fn check_lbvh_topology(scene: &Scene, bits: u32) {
    let refs = bvhq_build::common::triangle_references(scene);
    let (codes, order) = sorted_morton_codes(&refs, bits);
    // The codes are the naive interleaving of the grid cells, sorted, ties by index.
    let mut cb = Aabb::EMPTY;
    for r in &refs {
        cb.grow(r.bounds.center());
    }
    let grid = MortonGrid::new(&cb, bits);
    let mut expected: Vec<(u64, u32)> =
        refs.iter().enumerate().map(|(i, r)| (naive_morton(grid.cell(r.bounds.center()), bits), i as u32)).collect();
    expected.sort();
    let got: Vec<(u64, u32)> = codes.iter().copied().zip(order.iter().copied()).collect();
    assert_eq!(got, expected);

    let bvh = check_builder(&Lbvh::new(LbvhParams { morton_bits: bits }), scene);
    let tris: Vec<u32> = order.iter().map(|&i| refs[i as usize].tri).collect();
    assert_eq!(subtree_sets(&bvh), highest_bit_tree(&codes, &tris), "{} bits {bits}", scene.name);
}

#[test]
fn lbvh_topology_is_the_highest_differing_bit_split() {
    for bits in [10, 21] {
        for s in [
            testing::random_soup(2, 0.1, 1),
            testing::random_soup(700, 0.1, 2),
            testing::awkward_soup(300, 3),
            testing::clustered(3, 50, 4),
            coincident_scene(33),
            line_scene(40),
        ] {
            check_lbvh_topology(&s, bits);
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(32))]
    #[test]
    fn lbvh_topology_on_random_soups(n in 1usize..600, seed in any::<u64>(), wide in any::<bool>()) {
        check_lbvh_topology(&testing::random_soup(n, 0.05, seed), if wide { 21 } else { 10 });
    }
}

// ---------------------------------------------------------------------------------------
// Sweep SAH against brute force

/// Triangle ids of `set` in centroid order on `axis`, ties by id.
fn sorted_on(scene: &Scene, set: &[u32], axis: usize) -> Vec<u32> {
    let mut v = set.to_vec();
    v.sort_by(|&a, &b| {
        let ca = scene.triangle_bounds(a as usize).center()[axis];
        let cb = scene.triangle_bounds(b as usize).center()[axis];
        ca.partial_cmp(&cb).unwrap().then(a.cmp(&b))
    });
    v
}

fn set_box(scene: &Scene, set: &[u32]) -> Aabb {
    set.iter().fold(Aabb::EMPTY, |b, &t| b.union(&scene.triangle_bounds(t as usize)))
}

/// The smallest A_L·N_L + A_R·N_R (half areas) over all prefix splits of all three axis
/// orders of `set`, with the partition that reaches it.
fn brute_best_split(scene: &Scene, set: &[u32]) -> (f64, Vec<u32>, Vec<u32>) {
    let mut best = (f64::INFINITY, vec![], vec![]);
    for axis in 0..3 {
        let order = sorted_on(scene, set, axis);
        for k in 1..order.len() {
            let (l, r) = order.split_at(k);
            let cost = half_area(&set_box(scene, l)) * l.len() as f64 + half_area(&set_box(scene, r)) * r.len() as f64;
            if cost < best.0 {
                best = (cost, l.to_vec(), r.to_vec());
            }
        }
    }
    best
}

fn subtree_tris(bvh: &Bvh, i: usize) -> Vec<u32> {
    match bvh.nodes[i].kind {
        NodeKind::Leaf { .. } => bvh.leaf_refs(&bvh.nodes[i]).iter().map(|r| r.tri).collect(),
        NodeKind::Inner { left, right } => {
            let mut v = subtree_tris(bvh, left as usize);
            v.extend(subtree_tris(bvh, right as usize));
            v
        }
    }
}

/// Every node of a sweep tree made the greedy choice, checked by brute force: an inner node
/// splits at a partition as cheap as the best prefix split (to f32 rounding), a leaf is
/// cheaper than every split (or the node is a single reference), a large node splits.
fn check_sweep_decisions(scene: &Scene, bvh: &Bvh, p: &SweepSahParams) {
    let depths = bvh.depths();
    for (i, node) in bvh.nodes.iter().enumerate() {
        let set = subtree_tris(bvh, i);
        let n = set.len();
        let a = half_area(&node.bounds);
        let (best, _, _) = if n > 1 { brute_best_split(scene, &set) } else { (f64::INFINITY, vec![], vec![]) };
        let tol = 1e-5 * (best.abs() + a * n as f64) + 1e-30;
        match node.kind {
            NodeKind::Leaf { .. } => {
                assert!(n <= p.max_leaf_size as usize);
                if n > 1 && a > 0.0 && depths[i] < p.max_depth {
                    let leaf_cost = p.c_tri * n as f64 * a;
                    let split_cost = p.c_inn * a + p.c_tri * best;
                    assert!(leaf_cost <= split_cost + tol, "node {i}: leaf {leaf_cost} but a split costs {split_cost}");
                }
            }
            NodeKind::Inner { left, right } => {
                let (l, r) = (&bvh.nodes[left as usize], &bvh.nodes[right as usize]);
                let nl = subtree_tris(bvh, left as usize).len() as f64;
                let nr = subtree_tris(bvh, right as usize).len() as f64;
                let cost = half_area(&l.bounds) * nl + half_area(&r.bounds) * nr;
                if a > 0.0 && depths[i] < p.max_depth {
                    assert!(cost <= best + tol, "node {i}: split costs {cost}, brute force {best}");
                    if n <= p.max_leaf_size as usize {
                        assert!(p.c_inn * a + p.c_tri * best < p.c_tri * n as f64 * a + tol);
                    }
                }
            }
        }
    }
}

/// The greedy tree's SAH by brute force (recursing on the best prefix split of each node).
fn brute_greedy_sah(scene: &Scene, p: &SweepSahParams) -> f64 {
    fn rec(scene: &Scene, set: &[u32], p: &SweepSahParams) -> f64 {
        let a = half_area(&set_box(scene, set));
        let n = set.len();
        let leaf = p.c_tri * n as f64 * a;
        if n <= 1 {
            return leaf;
        }
        let (best, l, r) = brute_best_split(scene, set);
        if n <= p.max_leaf_size as usize && leaf <= p.c_inn * a + p.c_tri * best {
            return leaf;
        }
        p.c_inn * a + rec(scene, &l, p) + rec(scene, &r, p)
    }
    let all: Vec<u32> = (0..scene.triangle_count() as u32).collect();
    rec(scene, &all, p) / half_area(&scene.bounds())
}

/// The optimum SAH over every tree made of recursive prefix splits of axis orders, by
/// dynamic programming over subsets (n ≤ 12).
fn brute_optimal_sah(scene: &Scene, p: &SweepSahParams) -> f64 {
    let n = scene.triangle_count();
    let mut memo = vec![f64::NAN; 1 << n];
    fn rec(scene: &Scene, mask: usize, p: &SweepSahParams, memo: &mut [f64]) -> f64 {
        if !memo[mask].is_nan() {
            return memo[mask];
        }
        let set: Vec<u32> = (0..32).filter(|&t| mask >> t & 1 == 1).collect();
        let a = half_area(&set_box(scene, &set));
        let mut best =
            if set.len() <= p.max_leaf_size as usize { p.c_tri * set.len() as f64 * a } else { f64::INFINITY };
        if set.len() > 1 {
            for axis in 0..3 {
                let order = sorted_on(scene, &set, axis);
                let mut left = 0usize;
                for &t in &order[..order.len() - 1] {
                    left |= 1 << t;
                    let c = p.c_inn * a + rec(scene, left, p, memo) + rec(scene, mask & !left, p, memo);
                    best = best.min(c);
                }
            }
        }
        memo[mask] = best;
        best
    }
    rec(scene, (1 << n) - 1, p, &mut memo) / half_area(&scene.bounds())
}

#[test]
fn sweep_root_split_is_the_brute_force_best() {
    for seed in 0..200u64 {
        let n = 2 + (seed % 11) as usize;
        let scene = testing::random_soup(n, 0.1 + 0.05 * (seed % 7) as f32, seed);
        let p = SweepSahParams { max_leaf_size: 1, ..Default::default() };
        let bvh = check_builder(&SweepSah::new(p.clone()), &scene);
        let all: Vec<u32> = (0..n as u32).collect();
        let (best, bl, br) = brute_best_split(&scene, &all);
        let root = &bvh.nodes[0];
        let [l, r] = root.children().expect("n ≥ 2 with max_leaf_size 1 splits the root");
        let mut got = [subtree_tris(&bvh, l as usize), subtree_tris(&bvh, r as usize)];
        got.iter_mut().for_each(|s| s.sort_unstable());
        let mut want = [bl, br];
        want.iter_mut().for_each(|s| s.sort_unstable());
        let cost = half_area(&bvh.nodes[l as usize].bounds) * got[0].len() as f64
            + half_area(&bvh.nodes[r as usize].bounds) * got[1].len() as f64;
        assert!((cost - best).abs() <= 1e-5 * best, "seed {seed}: root split costs {cost}, brute force {best}");
        // With random coordinates the best partition is unique: the same sets.
        assert!(got == want || got == [want[1].clone(), want[0].clone()], "seed {seed}");
    }
}

#[test]
fn sweep_tree_matches_brute_force_greedy_and_is_not_below_the_optimum() {
    let mut worst_gap = 0.0f64;
    for seed in 0..60u64 {
        let n = 2 + (seed % 11) as usize;
        let scene = testing::random_soup(n, 0.3, 1000 + seed);
        for max_leaf_size in [1, 2, 8] {
            let p = SweepSahParams { max_leaf_size, ..Default::default() };
            let bvh = check_builder(&SweepSah::new(p.clone()), &scene);
            check_sweep_decisions(&scene, &bvh, &p);
            let got = sah(&bvh, p.c_inn, p.c_tri);
            let greedy = brute_greedy_sah(&scene, &p);
            assert!((got - greedy).abs() <= 1e-5 * greedy, "seed {seed}: sah {got}, brute greedy {greedy}");
            let optimum = brute_optimal_sah(&scene, &p);
            assert!(optimum <= got * (1.0 + 1e-9), "seed {seed}: optimum {optimum} above the greedy {got}");
            worst_gap = worst_gap.max(got / optimum - 1.0);
        }
    }
    println!("greedy sweep vs optimal prefix-split tree: worst excess {:.2}%", 100.0 * worst_gap);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(16))]
    #[test]
    fn sweep_decisions_on_random_soups(n in 2usize..120, size in 0.01f32..0.6, seed in any::<u64>(), leaf in 1u32..9) {
        let scene = testing::random_soup(n, size, seed);
        let p = SweepSahParams { max_leaf_size: leaf, ..Default::default() };
        let bvh = check_builder(&SweepSah::new(p.clone()), &scene);
        check_sweep_decisions(&scene, &bvh, &p);
    }
}

#[test]
fn sweep_separates_two_clusters_and_keeps_small_groups_in_leaves() {
    // Two groups of 4 almost coincident unit triangles, 10 apart: the root splits them and
    // each group is a leaf (leaf cost ≈ 4·A, a split ≈ 1.2·A + 4·A).
    let mut p = Vec::new();
    let mut idx = Vec::new();
    for x in [0.0f32, 10.0] {
        for k in 0..4 {
            let o = Vec3::new(x + 0.001 * k as f32, 0.0, 0.0);
            let v = p.len() as u32;
            p.extend([o, o + Vec3::X, o + Vec3::Y]);
            idx.push([v, v + 1, v + 2]);
        }
    }
    let scene = Scene::new("two-groups", "<test>", p, idx).unwrap();
    let bvh = check_builder(&SweepSah::new(SweepSahParams::default()), &scene);
    assert_eq!(bvh.nodes.len(), 3);
    let [l, r] = bvh.nodes[0].children().unwrap();
    let mut sets = [subtree_tris(&bvh, l as usize), subtree_tris(&bvh, r as usize)];
    sets.iter_mut().for_each(|s| s.sort_unstable());
    sets.sort();
    assert_eq!(sets, [vec![0, 1, 2, 3], vec![4, 5, 6, 7]]);
    // With max_leaf_size 2 each group must be split further: 4 leaves of 2.
    let small = SweepSahParams { max_leaf_size: 2, ..Default::default() };
    let bvh = check_builder(&SweepSah::new(small), &scene);
    assert_eq!(bvh.leaf_count(), 4);
    // The binned builder finds the same two leaves.
    let bvh = check_builder(&BinnedSah::new(BinnedSahParams::default()), &scene);
    assert_eq!(bvh.nodes.len(), 3);
}

// ---------------------------------------------------------------------------------------
// Binned vs sweep, determinism, parameters

#[test]
fn binned_with_many_bins_approaches_the_sweep() {
    for s in [testing::random_soup(3000, 0.05, 11), testing::icosphere(4), testing::clustered(8, 300, 12)] {
        let sweep = sah(&check_builder(&SweepSah::new(SweepSahParams::default()), &s), 1.2, 1.0);
        let mut last = f64::INFINITY;
        for bins in [4, 16, 1024] {
            let binned =
                sah(&check_builder(&BinnedSah::new(BinnedSahParams { bins, ..Default::default() }), &s), 1.2, 1.0);
            println!("{}: sweep {sweep:.3}, binned {bins} bins {binned:.3}", s.name);
            last = binned;
        }
        assert!((last - sweep).abs() <= 0.01 * sweep, "{}: binned 1024 {last} vs sweep {sweep}", s.name);
        let lbvh = sah(&check_builder(&Lbvh::new(LbvhParams::default()), &s), 1.2, 1.0);
        assert!(lbvh > sweep, "{}: lbvh {lbvh} should cost more than sweep {sweep}", s.name);
    }
}

#[test]
fn builds_are_deterministic_across_runs_and_thread_counts() {
    // Large enough for the parallel paths (subtrees, axis sweeps, chunked binning).
    let scene = testing::random_soup(70_000, 0.02, 5);
    for b in [
        Box::new(Lbvh::new(LbvhParams::default())) as Box<dyn Builder>,
        Box::new(Lbvh::new(LbvhParams { morton_bits: 21 })),
        Box::new(SweepSah::new(SweepSahParams::default())),
        Box::new(BinnedSah::new(BinnedSahParams::default())),
    ] {
        let bytes = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            let bvh = pool.install(|| b.build(&scene).unwrap());
            treefile::to_bytes(&bvh, serde_json::json!({}))
        };
        let one = bytes(1);
        assert!(one == bytes(1), "{}: two runs differ", b.name());
        assert!(one == bytes(2), "{}: 1 and 2 threads differ", b.name());
        assert!(one == bytes(4), "{}: 1 and 4 threads differ", b.name());
    }
    let small = testing::awkward_soup(500, 8);
    let a = SweepSah::new(SweepSahParams::default()).build(&small).unwrap();
    let b = SweepSah::new(SweepSahParams::default()).build(&small).unwrap();
    assert_eq!(a, b);
}

#[test]
fn parameters_are_range_checked_and_recorded() {
    let kv = |pairs: &[(&str, &str)]| pairs.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect::<Vec<_>>();
    for (name, bad) in [
        ("lbvh", vec![("morton_bits", "11")]),
        ("lbvh", vec![("morton_bits", "0")]),
        ("sweep_sah", vec![("max_leaf_size", "0")]),
        ("sweep_sah", vec![("max_leaf_size", "65")]),
        ("sweep_sah", vec![("c_inn", "0")]),
        ("sweep_sah", vec![("c_tri", "-1")]),
        ("sweep_sah", vec![("c_tri", "inf")]),
        ("sweep_sah", vec![("max_depth", "5000")]),
        ("binned_sah", vec![("bins", "1")]),
        ("binned_sah", vec![("bins", "1025")]),
        ("binned_sah", vec![("max_leaf_size", "100")]),
        ("binned_sah", vec![("c_inn", "-0.5")]),
    ] {
        let e = make_builder(name, &kv(&bad)).err().unwrap_or_else(|| panic!("{name} {bad:?} accepted"));
        assert!(e.to_string().contains(bad[0].0), "{name}: {e}");
    }
    let b = make_builder("binned_sah", &kv(&[("bins", "32"), ("max_leaf_size", "4")])).unwrap();
    assert_eq!(
        b.params(),
        serde_json::json!({"bins": 32, "max_leaf_size": 4, "c_inn": 1.2, "c_tri": 1.0, "max_depth": 64})
    );
    let scene = testing::random_soup(50, 0.1, 1);
    let bvh = b.build(&scene).unwrap();
    assert_eq!(bvh.info.params, b.params());
    assert_eq!(bvh.info.max_leaf_size, Some(4));
    let s = make_builder("sweep_sah", &[]).unwrap();
    assert_eq!(s.params(), serde_json::json!({"max_leaf_size": 8, "c_inn": 1.2, "c_tri": 1.0, "max_depth": 64}));
    let l = make_builder("lbvh", &[]).unwrap();
    assert_eq!(l.params(), serde_json::json!({"morton_bits": 10}));
    assert_eq!(l.build(&scene).unwrap().info.max_leaf_size, Some(1));
}
