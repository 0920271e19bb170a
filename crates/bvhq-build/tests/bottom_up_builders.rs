//! Tests of the bottom-up builders: agglo (greedy agglomerative clustering), ploc and the
//! parallel reinsertion optimiser. References here are brute force and independent of the
//! builders' code: an O(n³) greedy clustering, an O(n²)-per-pass PLOC with global nearest
//! neighbours, and an SAH function written out below.

use bvhq_build::builders::agglo::{agglomerate, bvh_in_merge_order, Agglo, AggloParams};
use bvhq_build::builders::ploc::{ploc_merges, Ploc, PlocParams};
use bvhq_build::optimize::leaf_collapse::collapse_leaves;
use bvhq_build::optimize::reinsertion::{
    inner_area_sum, reinsertion_optimize, Reinsertion, ReinsertionParams, StartTree,
};
use bvhq_build::{make_builder, Builder};
use bvhq_core::testing::{awkward_soup, clustered, icosphere, random_soup};
use bvhq_core::{Aabb, Bvh, NodeKind, Scene, Vec3};
use proptest::prelude::*;

/// Half area of the union box, written out independently of the builders.
fn union_half_area(a: &Aabb, b: &Aabb) -> f32 {
    let lo = a.min.min(b.min);
    let hi = a.max.max(b.max);
    let d = hi - lo;
    d.x * d.y + d.y * d.z + d.z * d.x
}

/// SAH (root-normalised) with distinct triangle counts per leaf.
fn sah(bvh: &Bvh, c_inn: f64, c_tri: f64) -> f64 {
    let area = |b: &Aabb| {
        let d = (b.max - b.min).as_dvec3();
        2.0 * (d.x * d.y + d.y * d.z + d.z * d.x)
    };
    let mut sum = 0.0;
    for node in &bvh.nodes {
        match node.kind {
            NodeKind::Inner { .. } => sum += c_inn * area(&node.bounds),
            NodeKind::Leaf { first, count } => {
                let mut ids: Vec<u32> =
                    bvh.refs[first as usize..(first + count) as usize].iter().map(|r| r.tri).collect();
                ids.sort_unstable();
                ids.dedup();
                sum += c_tri * area(&node.bounds) * ids.len() as f64;
            }
        }
    }
    sum / area(&bvh.nodes[0].bounds)
}

fn boxes_of(scene: &Scene) -> Vec<Aabb> {
    (0..scene.triangle_count()).map(|t| scene.triangle_bounds(t)).collect()
}

/// The greedy loop: always merge the globally closest pair. Returns the merges (ids as in
/// `agglomerate`) and the first step whose minimum was tied (if any).
fn brute_force_greedy(boxes: &[Aabb]) -> (Vec<(u32, u32)>, Option<usize>) {
    let n = boxes.len();
    let mut active: Vec<(u32, Aabb)> = boxes.iter().enumerate().map(|(i, b)| (i as u32, *b)).collect();
    let mut merges = Vec::new();
    let mut first_tie = None;
    for step in 0..n.saturating_sub(1) {
        let mut best = (f32::INFINITY, 0, 0);
        let mut ties = 0;
        for i in 0..active.len() {
            for j in i + 1..active.len() {
                let d = union_half_area(&active[i].1, &active[j].1);
                if d < best.0 {
                    best = (d, i, j);
                    ties = 1;
                } else if d == best.0 {
                    ties += 1;
                }
            }
        }
        if ties > 1 && first_tie.is_none() {
            first_tie = Some(step);
        }
        let (_, i, j) = best;
        let (a, b) = (active[i], active[j]);
        merges.push((a.0.min(b.0), a.0.max(b.0)));
        active.remove(j);
        active.remove(i);
        active.push(((n + step) as u32, a.1.union(&b.1)));
    }
    (merges, first_tie)
}

/// PLOC with the true nearest neighbour (over all clusters) each pass. Returns the merges and
/// whether a nearest-neighbour choice was tied.
fn brute_force_global_ploc(boxes: &[Aabb]) -> (Vec<(u32, u32)>, bool) {
    let n = boxes.len();
    let mut seq: Vec<(u32, Aabb)> = boxes.iter().enumerate().map(|(i, b)| (i as u32, *b)).collect();
    let mut merges = Vec::new();
    let mut tied = false;
    while seq.len() > 1 {
        let nn: Vec<usize> = (0..seq.len())
            .map(|i| {
                let mut best = (f32::INFINITY, usize::MAX);
                for j in 0..seq.len() {
                    if j == i {
                        continue;
                    }
                    let d = union_half_area(&seq[i].1, &seq[j].1);
                    if d == best.0 {
                        tied = true;
                    }
                    if d < best.0 {
                        best = (d, j);
                    }
                }
                best.1
            })
            .collect();
        let mut next = Vec::new();
        for i in 0..seq.len() {
            let j = nn[i];
            if nn[j] != i {
                next.push(seq[i]);
            } else if i < j {
                let id = (n + merges.len()) as u32;
                merges.push((seq[i].0, seq[j].0));
                next.push((id, seq[i].1.union(&seq[j].1)));
            }
        }
        seq = next;
    }
    (merges, tied)
}

fn unit_boxes_on_a_line(starts: &[f32]) -> Vec<Aabb> {
    starts.iter().map(|&x| Aabb::new(Vec3::new(x, 0.0, 0.0), Vec3::new(x + 1.0, 1.0, 1.0))).collect()
}

#[test]
fn agglo_hand_worked_line_of_boxes() {
    // unit cubes at x = 0, 1.5, 4, 9: the union of a run of length L has half area 2L + 1;
    // closest pair (0,1) with L = 2.5, then {0,1}+2 (L = 5) before 2+3 (L = 6), then the rest.
    let boxes = unit_boxes_on_a_line(&[0.0, 1.5, 4.0, 9.0]);
    assert_eq!(agglomerate(&boxes), vec![(0, 1), (2, 4), (3, 5)]);
    assert_eq!(agglomerate(&boxes[..1]), vec![]);
    assert_eq!(agglomerate(&boxes[..2]), vec![(0, 1)]);
}

#[test]
fn ploc_hand_worked_line_of_boxes() {
    // pass 1 (radius 1): neighbours 0→1, 1→0, 2→1, 3→2: only (0,1) is mutual; pass 2 on
    // [4, 2, 3]: 4↔2; pass 3: 5↔3.
    let boxes = unit_boxes_on_a_line(&[0.0, 1.5, 4.0, 9.0]);
    assert_eq!(ploc_merges(&boxes, 1), vec![(0, 1), (4, 2), (5, 3)]);
    // every pass merges 2k with 2k+1 when all boxes coincide
    let same = vec![Aabb::new(Vec3::ZERO, Vec3::ONE); 8];
    assert_eq!(ploc_merges(&same, 3), vec![(0, 1), (2, 3), (4, 5), (6, 7), (8, 9), (10, 11), (12, 13)]);
}

#[test]
fn agglo_merge_sequence_equals_brute_force_greedy() {
    let mut compared = 0usize;
    let mut total = 0usize;
    for (seed, n) in [(1u64, 2usize), (2, 3), (3, 7), (4, 30), (5, 64), (6, 120), (7, 200), (8, 200)] {
        for scene in [random_soup(n, 0.1, seed), clustered(4, n.div_ceil(4), seed)] {
            let boxes = boxes_of(&scene);
            let ours = agglomerate(&boxes);
            let (reference, first_tie) = brute_force_greedy(&boxes);
            assert_eq!(ours.len(), boxes.len() - 1);
            let upto = first_tie.unwrap_or(reference.len());
            assert_eq!(ours[..upto], reference[..upto], "n = {n}, seed {seed}: first tie at {first_tie:?}");
            compared += upto;
            total += reference.len();
        }
    }
    // ties are rare in random f32 data: the comparison must cover most merges
    assert!(compared * 10 >= total * 8, "compared only {compared} of {total} merges");
}

#[test]
fn ploc_with_radius_n_is_global_mutual_nearest_neighbour_merging() {
    let mut checked = 0;
    for seed in 0..12u64 {
        let n = 5 + 9 * seed as usize;
        let scene = random_soup(n, 0.05, 100 + seed);
        let boxes = boxes_of(&scene);
        let (reference, tied) = brute_force_global_ploc(&boxes);
        if tied {
            continue;
        }
        assert_eq!(ploc_merges(&boxes, n), reference, "seed {seed}");
        checked += 1;
    }
    assert!(checked >= 8, "only {checked} tie-free cases");
}

#[test]
fn ploc_merges_form_one_binary_tree() {
    for radius in [1usize, 2, 14, 100] {
        let boxes = boxes_of(&awkward_soup(300, radius as u64));
        let n = boxes.len();
        let merges = ploc_merges(&boxes, radius);
        assert_eq!(merges.len(), n - 1);
        let mut used = vec![false; 2 * n - 1];
        for (k, &(a, b)) in merges.iter().enumerate() {
            for c in [a, b] {
                assert!((c as usize) < n + k, "merge {k} uses a later cluster");
                assert!(!used[c as usize], "cluster {c} merged twice");
                used[c as usize] = true;
            }
        }
        assert_eq!(used.iter().filter(|&&u| !u).count(), 1, "exactly the root is unused");
    }
}

fn all_builders() -> Vec<Box<dyn Builder>> {
    vec![
        Box::new(Agglo::new(AggloParams::default())),
        Box::new(Agglo::new(AggloParams { max_leaf_size: 4, ..Default::default() })),
        Box::new(Agglo::new(AggloParams { max_leaf_size: 1, ..Default::default() })),
        Box::new(Ploc::new(PlocParams::default())),
        Box::new(Ploc::new(PlocParams { search_radius: 1, max_leaf_size: 8, ..Default::default() })),
        Box::new(Reinsertion::new(ReinsertionParams::default())),
        Box::new(Reinsertion::new(ReinsertionParams {
            start: StartTree::Lbvh,
            batch_ratio: 1.0,
            max_leaf_size: 1,
            ..Default::default()
        })),
    ]
}

fn check_builder_on(builder: &dyn Builder, scene: &Scene) {
    let bvh = builder.build(scene).unwrap();
    bvh.validate(scene).unwrap_or_else(|e| panic!("{} on {}: {e}", builder.name(), scene.name));
    assert_eq!(bvh.info.builder, builder.name());
    assert_eq!(bvh.info.params, builder.params());
    assert!(!bvh.info.splits_references);
}

#[test]
fn every_builder_validates_on_awkward_and_tiny_scenes() {
    let one = Scene::new("one", "test:one", vec![Vec3::ZERO, Vec3::X, Vec3::Y], vec![[0, 1, 2]]).unwrap();
    let two = random_soup(2, 0.1, 1);
    // 500 copies of one triangle, and 300 points at one place: all distances tie
    let copies = Scene::new("copies", "test:copies", vec![Vec3::ZERO, Vec3::X, Vec3::Y], vec![[0, 1, 2]; 500]).unwrap();
    let points = Scene::new("points", "test:points", vec![Vec3::ONE], vec![[0, 0, 0]; 300]).unwrap();
    let line: Vec<Vec3> = (0..200).map(|i| Vec3::new(i as f32, 0.0, 0.0)).collect();
    let line_idx: Vec<[u32; 3]> = (0..198u32).map(|i| [i, i + 1, i + 2]).collect();
    let collinear = Scene::new("line", "test:line", line, line_idx).unwrap();
    for scene in [one, two, copies, points, collinear, awkward_soup(200, 3), icosphere(2), clustered(5, 40, 2)] {
        for b in all_builders() {
            check_builder_on(b.as_ref(), &scene);
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 12, ..ProptestConfig::default() })]

    #[test]
    fn every_builder_validates_on_generated_scenes(n in 1usize..400, size in 0.001f32..0.5, seed in 0u64..1000, kind in 0u8..3) {
        let scene = match kind {
            0 => random_soup(n, size, seed),
            1 => awkward_soup(n, seed),
            _ => clustered(1 + n % 7, 1 + n / 7, seed),
        };
        for b in all_builders() {
            check_builder_on(b.as_ref(), &scene);
        }
    }

    #[test]
    fn reinsertion_never_raises_the_sah(n in 2usize..600, seed in 0u64..1000, lbvh in any::<bool>(), cap in 0u32..10) {
        let scene = if seed % 2 == 0 { random_soup(n, 0.1, seed) } else { awkward_soup(n, seed) };
        let params = ReinsertionParams {
            start: if lbvh { StartTree::Lbvh } else { StartTree::Ploc },
            max_leaf_size: cap,
            ..Default::default()
        };
        // the start tree, collapsed the same way
        let start = if lbvh {
            let t = make_builder("lbvh", &[]).unwrap().build(&scene).unwrap();
            let cap = match cap { 0 => None, 1 => Some(1), c => Some(c) };
            if cap == Some(1) { t } else { bvhq_build::optimize::leaf_collapse::collapse_leaves(&t, 1.2, 1.0, cap) }
        } else {
            Ploc::new(PlocParams { max_leaf_size: cap, ..Default::default() }).build(&scene).unwrap()
        };
        let optimised = Reinsertion::new(params).build(&scene).unwrap();
        optimised.validate(&scene).unwrap();
        prop_assert!(sah(&optimised, 1.2, 1.0) <= sah(&start, 1.2, 1.0) * (1.0 + 1e-12));
    }
}

#[test]
fn reinsertion_optimiser_lowers_the_inner_area_of_lbvh() {
    let scene = random_soup(3000, 0.02, 7);
    let start = make_builder("lbvh", &[]).unwrap().build(&scene).unwrap();
    let optimised = reinsertion_optimize(&start, 1.0, 10, 0.0);
    optimised.validate(&scene).unwrap();
    let area = |b: &Bvh| -> f64 {
        b.nodes
            .iter()
            .filter(|n| !n.is_leaf())
            .map(|n| {
                let d = (n.bounds.max - n.bounds.min).as_dvec3();
                2.0 * (d.x * d.y + d.y * d.z + d.z * d.x)
            })
            .sum()
    };
    assert!((inner_area_sum(&start) - area(&start)).abs() <= 1e-9 * area(&start));
    // an LBVH of a random soup has much to gain
    assert!(area(&optimised) < 0.95 * area(&start), "{} vs {}", area(&optimised), area(&start));
    // zero iterations change nothing
    let same = reinsertion_optimize(&start, 0.2, 0, 0.0);
    assert!((area(&same) - area(&start)).abs() <= 1e-12 * area(&start));
    assert!(sah(&optimised, 1.2, 1.0) < sah(&start, 1.2, 1.0));
}

#[test]
fn reinsertion_improves_on_its_start_trees() {
    let scene = random_soup(4000, 0.05, 11);
    for (start, start_name) in [(StartTree::Ploc, "ploc"), (StartTree::Lbvh, "lbvh")] {
        let start_tree = make_builder(start_name, &[]).unwrap().build(&scene).unwrap();
        let reins = Reinsertion::new(ReinsertionParams { start, max_leaf_size: 0, ..Default::default() })
            .build(&scene)
            .unwrap();
        let (s0, s1) = (sah(&start_tree, 1.2, 1.0), sah(&reins, 1.2, 1.0));
        // lbvh has one triangle per leaf: reinsertion + collapse must beat it clearly
        assert!(s1 < 0.97 * s0, "reinsertion from {start_name}: {s1} vs {s0}");
    }
}

#[test]
fn wider_ploc_radius_approaches_agglo() {
    // with radius ≥ n, PLOC is mutual-nearest-neighbour merging over all clusters, which for
    // this reducible distance builds agglo's greedy tree
    let scene = random_soup(150, 0.05, 4);
    let boxes = boxes_of(&scene);
    let (_, tied) = brute_force_global_ploc(&boxes);
    assert!(!tied);
    let p = Ploc::new(PlocParams { search_radius: 150, ..Default::default() }).build(&scene).unwrap();
    let a = Agglo::new(AggloParams::default()).build(&scene).unwrap();
    assert!((sah(&p, 1.2, 1.0) - sah(&a, 1.2, 1.0)).abs() < 1e-9 * sah(&a, 1.2, 1.0), "same tree, same SAH");
}

#[test]
fn results_are_deterministic_across_runs_and_thread_counts() {
    // more clusters than one parallel PLOC chunk (8192)
    let scene = random_soup(9000, 0.01, 5);
    let builders: Vec<Box<dyn Builder>> = vec![
        Box::new(Agglo::new(AggloParams::default())),
        Box::new(Ploc::new(PlocParams::default())),
        Box::new(Reinsertion::new(ReinsertionParams::default())),
        Box::new(Reinsertion::new(ReinsertionParams {
            start: StartTree::Lbvh,
            max_iterations: 4,
            ..Default::default()
        })),
    ];
    for b in builders {
        let reference = bvhq_core::treefile::to_bytes(&b.build(&scene).unwrap(), serde_json::json!({}));
        for threads in [1, 2, 3] {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            let bytes =
                pool.install(|| bvhq_core::treefile::to_bytes(&b.build(&scene).unwrap(), serde_json::json!({})));
            assert!(bytes == reference, "{} differs with {threads} threads", b.name());
        }
    }
}

#[test]
fn params_are_range_checked_and_registered() {
    let kv = |k: &str, v: &str| vec![(k.to_string(), v.to_string())];
    for (name, key, bad) in [
        ("agglo", "c_inn", "0"),
        ("agglo", "c_tri", "-1"),
        ("agglo", "max_leaf_size", "99999999"),
        ("ploc", "search_radius", "0"),
        ("ploc", "search_radius", "5000"),
        ("reinsertion", "batch_ratio", "0"),
        ("reinsertion", "batch_ratio", "1.5"),
        ("reinsertion", "min_improvement", "1"),
        ("reinsertion", "start", "sah"),
        ("reinsertion", "max_iterations", "-2"),
    ] {
        let e = make_builder(name, &kv(key, bad)).err().unwrap_or_else(|| panic!("{name} {key}={bad} accepted"));
        assert!(e.to_string().contains(key), "{e}");
    }
    let b = make_builder("reinsertion", &kv("start", "lbvh")).unwrap();
    assert_eq!(b.params()["start"], "lbvh");
    let b = make_builder("ploc", &kv("search_radius", "32")).unwrap();
    assert_eq!(b.params()["search_radius"], 32);
    let b = make_builder("agglo", &[]).unwrap();
    assert_eq!(b.params()["max_leaf_size"], 0);
    assert_eq!(b.params()["c_inn"], 1.2);
}

#[test]
fn leaf_cap_is_respected_and_recorded() {
    let scene = random_soup(2000, 0.3, 9);
    for cap in [1u32, 2, 8] {
        for name in ["agglo", "ploc", "reinsertion"] {
            let bvh =
                make_builder(name, &[("max_leaf_size".to_string(), cap.to_string())]).unwrap().build(&scene).unwrap();
            assert_eq!(bvh.info.max_leaf_size, Some(cap));
            bvh.validate(&scene).unwrap();
            let largest = bvh.nodes.iter().filter_map(|n| n.ref_range()).map(|r| r.len()).max().unwrap();
            assert!(largest as u32 <= cap);
        }
    }
    let uncapped = make_builder("agglo", &[]).unwrap().build(&scene).unwrap();
    assert_eq!(uncapped.info.max_leaf_size, None);
}

/// A random soup scaled by `scale` (planar triangles on every third one, so that box extents
/// of zero meet infinite ones), built with `Scene::new`, which does not bound coordinates.
fn huge_soup(n: usize, scale: f32, seed: u64) -> Scene {
    let s = random_soup(n, 0.3, seed);
    let positions: Vec<Vec3> = s
        .positions
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let q = (*p * 2.0 - Vec3::ONE).clamp(-Vec3::ONE, Vec3::ONE) * scale;
            if (i / 3) % 3 == 0 {
                Vec3::new(q.x, q.y, scale * 0.5)
            } else {
                q
            }
        })
        .collect();
    Scene::new(format!("huge{scale:e}"), "test:huge", positions, s.indices.clone()).unwrap()
}

/// `n` triangles in the plane z = 0, each from x = −3e38 to 3e38: every union box has an
/// infinite x extent and a zero z extent, so every clustering distance is NaN.
fn nan_plane(n: usize) -> Scene {
    let mut positions = Vec::new();
    let mut indices = Vec::new();
    for k in 0..n as u32 {
        let y = k as f32;
        positions.extend([Vec3::new(-3e38, y, 0.0), Vec3::new(3e38, y, 0.0), Vec3::new(0.0, y + 0.5, 0.0)]);
        indices.push([3 * k, 3 * k + 1, 3 * k + 2]);
    }
    Scene::new(format!("nan-plane-{n}"), "test:nan-plane", positions, indices).unwrap()
}

#[test]
fn bottom_up_builders_take_coordinates_whose_areas_overflow_f32() {
    // Near 1e30 every box area overflows f32 (∞); near ±3e38 box extents overflow too, and a
    // zero extent times an infinite one gives NaN areas. The clustering still ends in one tree.
    let scenes = [1e30f32, 3e38]
        .into_iter()
        .flat_map(|scale| [2, 3, 50, 300].map(|n| huge_soup(n, scale, 5)))
        .chain([2, 3, 40].map(nan_plane));
    for scene in scenes {
        let n = scene.triangle_count();
        let boxes: Vec<Aabb> = (0..scene.triangle_count()).map(|t| scene.triangle_bounds(t)).collect();
        assert_eq!(agglomerate(&boxes).len(), n - 1, "agglo merges on {}", scene.name);
        assert_eq!(ploc_merges(&boxes, 4).len(), n - 1, "ploc merges on {}", scene.name);
        for name in ["agglo", "ploc", "reinsertion"] {
            for kv in [vec![], vec![("max_leaf_size".to_string(), "1".to_string())]] {
                let bvh = make_builder(name, &kv).unwrap().build(&scene).unwrap();
                bvh.validate(&scene).unwrap_or_else(|e| panic!("{name} {kv:?} on {} n {n}: {e}", scene.name));
                assert_eq!(bvh.refs.len(), n);
            }
        }
    }
}

/// The pre-order tree of a merge sequence, built by recursion from the root: the reference
/// `bvh_from_merges` must match node for node.
fn merge_tree_by_recursion(refs: &[bvhq_core::Reference], merges: &[(u32, u32)]) -> (Vec<bvhq_core::Node>, Vec<u32>) {
    fn emit(
        c: usize,
        refs: &[bvhq_core::Reference],
        merges: &[(u32, u32)],
        nodes: &mut Vec<bvhq_core::Node>,
        leaf_tris: &mut Vec<u32>,
    ) -> (u32, Aabb) {
        let n = refs.len();
        let index = nodes.len() as u32;
        if c < n {
            nodes.push(bvhq_core::Node::leaf(refs[c].bounds, leaf_tris.len() as u32, 1));
            leaf_tris.push(refs[c].tri);
            return (index, refs[c].bounds);
        }
        nodes.push(bvhq_core::Node::leaf(Aabb::EMPTY, 0, 0)); // placeholder
        let (a, b) = merges[c - n];
        let (l, lb) = emit(a as usize, refs, merges, nodes, leaf_tris);
        let (r, rb) = emit(b as usize, refs, merges, nodes, leaf_tris);
        let bounds = lb.union(&rb);
        nodes[index as usize] = bvhq_core::Node::inner(bounds, l, r);
        (index, bounds)
    }
    let (mut nodes, mut leaf_tris) = (Vec::new(), Vec::new());
    emit(2 * refs.len() - 2, refs, merges, &mut nodes, &mut leaf_tris);
    (nodes, leaf_tris)
}

#[test]
fn trees_of_random_merge_sequences_equal_the_recursive_construction() {
    let info = make_builder("agglo", &[]).expect("agglo").build(&random_soup(4, 0.1, 1)).expect("a tree").info;
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    let mut next = |m: u64| {
        state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (state >> 33) % m
    };
    for n in [1usize, 2, 3, 5, 17, 64, 300, 5000] {
        let refs: Vec<bvhq_core::Reference> = (0..n)
            .map(|i| {
                let p = Vec3::new(next(1000) as f32, next(1000) as f32, next(1000) as f32);
                bvhq_core::Reference { tri: (n - 1 - i) as u32, bounds: Aabb::new(p, p + Vec3::ONE) }
            })
            .collect();
        // random merges of active clusters, either order within a pair
        let mut active: Vec<u32> = (0..n as u32).collect();
        let mut merges = Vec::new();
        while active.len() > 1 {
            let a = active.swap_remove(next(active.len() as u64) as usize);
            let b = active.swap_remove(next(active.len() as u64) as usize);
            active.push((n + merges.len()) as u32);
            merges.push((a, b));
        }
        let bvh = bvhq_build::builders::agglo::bvh_from_merges(refs.clone(), &merges, info.clone());
        let (nodes, leaf_tris) = merge_tree_by_recursion(&refs, &merges);
        assert_eq!(bvh.nodes, nodes, "n = {n}");
        assert_eq!(bvh.refs.iter().map(|r| r.tri).collect::<Vec<_>>(), leaf_tris, "n = {n}");
        // the same tree laid out by cluster: the leaf collapse makes the same tree of either layout
        let by_cluster = bvh_in_merge_order(refs.clone(), &merges, info.clone());
        let collapsed = collapse_leaves(&by_cluster, 1.2, 1.0, None);
        assert_eq!(collapsed.nodes, collapse_leaves(&bvh, 1.2, 1.0, None).nodes, "n = {n}");
    }
}
