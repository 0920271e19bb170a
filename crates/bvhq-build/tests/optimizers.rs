//! The tree optimisers (SAH leaf collapse, hill_climb, anneal, treelet, bittner): valid trees,
//! never worse than the collapsed LBVH start, brute-force checks, determinism, parameters.

use bvhq_build::builders::lbvh::{lbvh_from_refs, Lbvh, LbvhParams};
use bvhq_build::builders::streelet::StreeletParams;
use bvhq_build::optimize::leaf_collapse::collapse_leaves;
use bvhq_build::optimize::treelet::{optimize_treelets, TreeletParams};
use bvhq_build::split::presplit::presplit_references;
use bvhq_build::{make_builder, Builder};
use bvhq_core::rng::Rng;
use bvhq_core::testing::{awkward_soup, clustered, icosphere, random_soup};
use bvhq_core::{treefile, Aabb, BuildInfo, Bvh, Node, NodeKind, Reference, Scene};
use proptest::prelude::*;

const OPTIMISERS: [&str; 4] = ["hill_climb", "anneal", "treelet", "bittner"];

/// SAH, written independently of the crate: (1/A_root)·[1.2·ΣA_inner + 1.0·Σ distinct(l)·A_l].
fn test_sah(bvh: &Bvh) -> f64 {
    let area = |b: &Aabb| {
        if b.is_empty() {
            0.0
        } else {
            let d = (b.max - b.min).as_dvec3();
            2.0 * (d.x * d.y + d.y * d.z + d.z * d.x)
        }
    };
    let mut total = 0.0;
    for n in &bvh.nodes {
        match n.kind {
            NodeKind::Inner { .. } => total += 1.2 * area(&n.bounds),
            NodeKind::Leaf { first, count } => {
                let mut ids: Vec<u32> =
                    bvh.refs[first as usize..(first + count) as usize].iter().map(|r| r.tri).collect();
                ids.sort_unstable();
                ids.dedup();
                total += ids.len() as f64 * area(&n.bounds);
            }
        }
    }
    let root = area(&bvh.nodes[0].bounds);
    if root > 0.0 {
        total / root
    } else {
        bvh.refs.len() as f64
    }
}

fn scenes() -> Vec<Scene> {
    vec![random_soup(300, 0.1, 1), awkward_soup(120, 2), clustered(6, 30, 3), icosphere(2), random_soup(2, 0.3, 4)]
}

fn lbvh(scene: &Scene) -> Bvh {
    Lbvh::new(LbvhParams::default()).build(scene).unwrap()
}

fn build(name: &str, kv: &[(&str, &str)], scene: &Scene) -> Bvh {
    let kv: Vec<(String, String)> = kv.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect();
    make_builder(name, &kv).unwrap().build(scene).unwrap()
}

#[test]
fn optimisers_give_valid_trees_never_worse_than_the_collapsed_lbvh() {
    for scene in scenes() {
        let start = lbvh(&scene);
        for cap in [None, Some(8)] {
            let baseline = test_sah(&collapse_leaves(&start, 1.2, 1.0, cap));
            let cap_kv = cap.map_or("0".to_string(), |c| c.to_string());
            for name in OPTIMISERS {
                let bvh = build(name, &[("max_leaf_size", &cap_kv)], &scene);
                bvh.validate(&scene).unwrap_or_else(|e| panic!("{name} on {}: {e}", scene.name));
                assert_eq!(bvh.info.builder, name);
                assert_eq!(bvh.info.max_leaf_size, cap);
                assert!(bvh.info.params.get("lbvh").is_some(), "{name}: lbvh start params recorded");
                let sah = test_sah(&bvh);
                assert!(
                    sah <= baseline * (1.0 + 1e-12),
                    "{name} on {}: SAH {sah} > collapsed lbvh {baseline}",
                    scene.name
                );
            }
        }
    }
}

#[test]
fn optimisers_clearly_improve_lbvh() {
    for scene in [random_soup(2000, 0.05, 9), random_soup(2000, 0.3, 9), clustered(20, 100, 9), icosphere(4)] {
        let baseline = test_sah(&collapse_leaves(&lbvh(&scene), 1.2, 1.0, None));
        for name in OPTIMISERS {
            let sah = test_sah(&build(name, &[], &scene));
            eprintln!("{}: {name} {sah:.3} vs collapsed lbvh {baseline:.3}", scene.name);
            assert!(sah < 0.99 * baseline, "{name} on {}: SAH {sah} vs collapsed lbvh {baseline}", scene.name);
        }
    }
}

/// The collapsed start tree of `name` with its default parameters (C_inn 1.2, C_tri 1.0, no
/// leaf-size cap), built independently of the optimiser.
fn collapsed_start(name: &str, scene: &Scene) -> Bvh {
    match name {
        "streelet" => {
            let p = StreeletParams::default();
            let refs = presplit_references(scene, &p.presplit());
            let start = lbvh_from_refs(scene, refs, &p.lbvh(), "lbvh", serde_json::json!({}), true);
            collapse_leaves(&start, 1.2, 1.0, None)
        }
        "reinsertion" => build("ploc", &[], scene),
        _ => collapse_leaves(&lbvh(scene), 1.2, 1.0, None),
    }
}

/// `key=value` overrides of a builder's defaults.
type Params = &'static [(&'static str, &'static str)];

/// Each optimiser's own result, not the start tree it falls back to: on generated scenes where
/// every optimiser helps, the result is not the start tree (`kept_start_tree` false) and its SAH
/// is below the collapsed start tree's by a margin. Fails when an optimiser stops improving.
#[test]
fn each_optimiser_improves_its_own_start_tree() {
    let scenes = [
        bvhq_scenes::zoo::generate("scanned", 2000, 1).unwrap(),
        bvhq_scenes::zoo::generate("sizes", 2000, 2).unwrap(),
        bvhq_scenes::zoo::generate("hair", 1000, 3).unwrap(),
        bvhq_scenes::zoo::generate("city", 3000, 1).unwrap(),
    ];
    // (builder, extra parameters, least relative SAH decrease); PLOC starts leave reinsertion
    // little to do, and nothing on the sizes scene (its few large triangles decide the SAH).
    let cases: [(&str, Params, f64); 7] = [
        ("bittner", &[], 0.05),
        ("hill_climb", &[], 0.05),
        ("anneal", &[], 0.05),
        ("treelet", &[], 0.05),
        ("streelet", &[], 0.05),
        ("reinsertion", &[], 0.02),
        ("reinsertion", &[("start", "lbvh")], 0.05),
    ];
    for scene in &scenes {
        for (name, kv, margin) in cases {
            if name == "reinsertion" && kv.is_empty() && scene.name.starts_with("sizes") {
                continue;
            }
            let start = if kv.is_empty() { collapsed_start(name, scene) } else { collapsed_start("lbvh", scene) };
            let bvh = build(name, kv, scene);
            bvh.validate(scene).unwrap();
            let (sah, baseline) = (test_sah(&bvh), test_sah(&start));
            eprintln!("{}: {name} {kv:?} {sah:.4} vs start {baseline:.4} ({:.4})", scene.name, sah / baseline);
            assert!(!bvh.info.kept_start_tree, "{name} {kv:?} on {}: kept its start tree", scene.name);
            assert!(
                sah < (1.0 - margin) * baseline,
                "{name} {kv:?} on {}: SAH {sah} not {margin} below the collapsed start's {baseline}",
                scene.name
            );
        }
    }
}

#[test]
fn optimisers_are_deterministic() {
    let scene = awkward_soup(200, 5);
    for name in OPTIMISERS {
        let a = treefile::to_bytes(&build(name, &[], &scene), serde_json::json!({}));
        let b = treefile::to_bytes(&build(name, &[], &scene), serde_json::json!({}));
        assert_eq!(a, b, "{name} is not deterministic");
    }
    let a = build("anneal", &[("seed", "2")], &scene);
    let b = build("anneal", &[("seed", "3")], &scene);
    assert_ne!(a.nodes, b.nodes, "the anneal seed changes the result");
}

#[test]
fn bad_parameters_are_rejected_by_name() {
    let cases = [
        ("treelet", "treelet_leaves", "2"),
        ("treelet", "treelet_leaves", "13"),
        ("treelet", "rounds", "0"),
        ("treelet", "gamma", "0"),
        ("anneal", "initial_temperature", "-1"),
        ("anneal", "cooling", "0"),
        ("anneal", "steps_per_node", "-5"),
        ("hill_climb", "max_passes", "0"),
        ("bittner", "batch_fraction", "0"),
        ("bittner", "batch_fraction", "1.5"),
        ("bittner", "patience", "0"),
        ("bittner", "c_inn", "-1"),
    ];
    for (builder, key, value) in cases {
        let e = make_builder(builder, &[(key.to_string(), value.to_string())]).err().expect("rejected");
        assert!(e.to_string().contains(key), "{builder} {key}={value}: {e}");
    }
    for name in OPTIMISERS {
        let e = make_builder(name, &[("no_such".to_string(), "1".to_string())]).err().expect("rejected");
        assert!(e.to_string().contains("no_such"));
    }
}

// ---------------------------------------------------------------------------------------------
// Hand-built trees: random top-down splits over references (optionally split references and
// multi-reference leaves), for the leaf collapse brute force and the treelet pass.

/// A scene of `n` triangles and references over it: each triangle gets 1 reference, or (with
/// `split`) sometimes 2–3 fragments with sub-boxes of its box.
fn references(n: usize, split: bool, seed: u64) -> (Scene, Vec<Reference>) {
    let scene = random_soup(n, 0.4, seed);
    let mut rng = Rng::new(seed ^ 77);
    let mut refs = Vec::new();
    for t in 0..n {
        let b = scene.triangle_bounds(t);
        let pieces = if split && rng.below(3) == 0 { 2 + rng.below(2) as usize } else { 1 };
        let axis = b.largest_axis();
        for k in 0..pieces {
            let mut f = b;
            let at = |j: usize| {
                let x = b.min[axis] + (b.max[axis] - b.min[axis]) * j as f32 / pieces as f32;
                if j == pieces {
                    b.max[axis]
                } else {
                    x.clamp(b.min[axis], b.max[axis])
                }
            };
            f.min[axis] = at(k);
            f.max[axis] = at(k + 1).max(f.min[axis]);
            refs.push(Reference { tri: t as u32, bounds: f });
        }
    }
    (scene, refs)
}

/// A tree over `refs` by random splits of the (shuffled) list, leaves of up to `max_leaf`.
fn random_tree(scene: &Scene, mut refs: Vec<Reference>, max_leaf: u32, seed: u64) -> Bvh {
    let mut rng = Rng::new(seed);
    for i in (1..refs.len()).rev() {
        refs.swap(i, rng.below(i as u64 + 1) as usize);
    }
    let n = refs.len() as u32;
    let mut nodes = vec![Node::leaf(Aabb::EMPTY, 0, n)];
    let mut stack = vec![0usize];
    while let Some(i) = stack.pop() {
        let NodeKind::Leaf { first, count } = nodes[i].kind else { unreachable!() };
        let stop = count <= max_leaf && (count == 1 || rng.below(3) == 0);
        if !stop {
            let k = 1 + rng.below(count as u64 - 1) as u32;
            let l = nodes.len();
            nodes.push(Node::leaf(Aabb::EMPTY, first, k));
            nodes.push(Node::leaf(Aabb::EMPTY, first + k, count - k));
            nodes[i] = Node::inner(Aabb::EMPTY, l as u32, l as u32 + 1);
            stack.extend([l, l + 1]);
        }
    }
    let mut info = BuildInfo::manual(scene);
    info.splits_references = true;
    let mut bvh = Bvh { nodes, refs, info };
    bvh.refit();
    bvh
}

/// Minimum SAH sum over every cut of the tree below `i` (each node either kept as it is or
/// made one leaf of its subtree's distinct triangles, within the cap).
fn best_cut(bvh: &Bvh, i: u32, cap: Option<u32>) -> f64 {
    fn all_cuts(bvh: &Bvh, i: u32, cap: Option<u32>, out: &mut Vec<f64>) {
        let node = bvh.nodes[i as usize];
        let area = node.bounds.surface_area_f64();
        let mut ids = Vec::new();
        let mut stack = vec![i];
        while let Some(j) = stack.pop() {
            match bvh.nodes[j as usize].kind {
                NodeKind::Inner { left, right } => stack.extend([left, right]),
                NodeKind::Leaf { .. } => ids.extend(bvh.leaf_refs(&bvh.nodes[j as usize]).iter().map(|r| r.tri)),
            }
        }
        ids.sort_unstable();
        ids.dedup();
        let as_leaf = area * ids.len() as f64;
        match node.kind {
            NodeKind::Leaf { .. } => out.push(as_leaf),
            NodeKind::Inner { left, right } => {
                if cap.is_none_or(|c| ids.len() as u32 <= c) {
                    out.push(as_leaf);
                }
                let (mut l, mut r) = (Vec::new(), Vec::new());
                all_cuts(bvh, left, cap, &mut l);
                all_cuts(bvh, right, cap, &mut r);
                for a in &l {
                    for b in &r {
                        out.push(1.2 * area + a + b);
                    }
                }
            }
        }
    }
    let mut cuts = Vec::new();
    all_cuts(bvh, i, cap, &mut cuts);
    cuts.into_iter().fold(f64::INFINITY, f64::min)
}

#[test]
fn leaf_collapse_equals_the_brute_force_best_cut() {
    let mut trials = 0;
    for seed in 0..120u64 {
        let split = seed % 2 == 1;
        let n = 3 + (seed % 9) as usize;
        let (scene, refs) = references(n, split, seed);
        if refs.len() > 16 {
            continue;
        }
        let tree = random_tree(&scene, refs, 1 + (seed % 3) as u32, seed);
        tree.validate(&scene).unwrap();
        for cap in [None, Some(2), Some(4)] {
            // a cap below an input leaf cannot be met: skip those combinations
            if cap.is_some_and(|c| tree.nodes.iter().any(|n| n.ref_range().is_some_and(|r| r.len() as u32 > c))) {
                continue;
            }
            let collapsed = collapse_leaves(&tree, 1.2, 1.0, cap);
            collapsed.validate(&scene).unwrap();
            let root = tree.nodes[0].bounds.surface_area_f64();
            let got = test_sah(&collapsed) * root;
            let want = best_cut(&tree, 0, cap);
            assert!((got - want).abs() <= 1e-9 * want, "seed {seed} cap {cap:?}: collapse {got}, best cut {want}");
            trials += 1;
        }
    }
    assert!(trials > 100);
}

#[test]
fn treelets_handle_split_references_and_multi_reference_leaves() {
    for seed in 0..10u64 {
        let (scene, refs) = references(150, seed % 2 == 0, seed);
        let mut tree = random_tree(&scene, refs, 1 + (seed % 3) as u32, seed);
        let before = test_sah(&collapse_leaves(&tree, 1.2, 1.0, None));
        let params = TreeletParams { treelet_leaves: 3 + (seed % 10) as u32, ..TreeletParams::default() };
        optimize_treelets(&mut tree, &scene, &params);
        tree.validate(&scene).unwrap();
        let after = test_sah(&collapse_leaves(&tree, 1.2, 1.0, None));
        assert!(after < before, "seed {seed}: treelets did not improve a random tree ({after} vs {before})");
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 12, ..ProptestConfig::default() })]

    #[test]
    fn optimisers_valid_and_never_worse_on_random_soups(n in 1usize..120, size in 0.0f32..0.5, seed in 0u64..1000) {
        let scene = if seed % 3 == 0 { awkward_soup(n, seed) } else { random_soup(n, size, seed) };
        let baseline = test_sah(&collapse_leaves(&lbvh(&scene), 1.2, 1.0, None));
        for name in OPTIMISERS {
            let bvh = build(name, &[], &scene);
            prop_assert!(bvh.validate(&scene).is_ok(), "{} on {}: {:?}", name, scene.name, bvh.validate(&scene));
            prop_assert!(test_sah(&bvh) <= baseline * (1.0 + 1e-12));
        }
    }
}
