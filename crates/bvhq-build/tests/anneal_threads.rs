//! The `anneal` and `hill_climb` builders optimise the subtrees of a cut in parallel (see
//! `optimize::subtrees`); these tests check that their trees do not depend on the thread count
//! and that the units stay independent: annealing never moves a node between cut subtrees.

use bvhq_build::builders::lbvh::{Lbvh, LbvhParams};
use bvhq_build::optimize::anneal::{anneal, AnnealParams};
use bvhq_build::optimize::leaf_collapse::sah;
use bvhq_build::optimize::rotations::hill_climb_by_subtrees;
use bvhq_build::optimize::subtrees::Cut;
use bvhq_build::{make_builder, Builder};
use bvhq_core::testing::clustered;
use bvhq_core::{treefile, Bvh, Scene};

fn in_pool<T: Send>(threads: usize, f: impl FnOnce() -> T + Send) -> T {
    rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap().install(f)
}

fn scenes() -> Vec<Scene> {
    vec![bvhq_scenes::zoo::generate("scanned", 12000, 1).unwrap(), clustered(12, 800, 2)]
}

fn lbvh(scene: &Scene) -> Bvh {
    Lbvh::new(LbvhParams::default()).build(scene).unwrap()
}

/// The leaves below every cut root, sorted, per cut root.
fn leaves_per_subtree(bvh: &Bvh, cut: &Cut) -> Vec<Vec<u32>> {
    cut.roots
        .iter()
        .map(|&root| {
            let mut leaves = Vec::new();
            let mut stack = vec![root];
            while let Some(i) = stack.pop() {
                match bvh.nodes[i as usize].children() {
                    Some([l, r]) => stack.extend([l, r]),
                    None => leaves.push(i),
                }
            }
            leaves.sort_unstable();
            leaves
        })
        .collect()
}

#[test]
fn builders_give_the_same_tree_bytes_on_1_2_and_3_threads() {
    for scene in scenes() {
        let cut = Cut::new(&lbvh(&scene).nodes, 64);
        assert!(cut.roots.len() > 100, "{}: only {} cut subtrees", scene.name, cut.roots.len());
        for (builder, extra) in [("anneal", &[("steps_per_node", "40")][..]), ("hill_climb", &[][..])] {
            let mut kv: Vec<(String, String)> = vec![("subtree_inner_nodes".into(), "64".into())];
            kv.extend(extra.iter().map(|(k, v)| (k.to_string(), v.to_string())));
            let build = |threads| {
                in_pool(threads, || {
                    let bvh = make_builder(builder, &kv).unwrap().build(&scene).unwrap();
                    bvh.validate(&scene).unwrap();
                    (bvh.nodes.clone(), treefile::to_bytes(&bvh, serde_json::json!({})))
                })
            };
            let one = build(1);
            for threads in [2, 3] {
                let other = build(threads);
                assert!(other.0 == one.0, "{builder} on {}: nodes differ on {threads} threads", scene.name);
                assert!(other.1 == one.1, "{builder} on {}: tree bytes differ on {threads} threads", scene.name);
            }
        }
    }
}

#[test]
fn annealing_keeps_every_cut_subtree_and_improves_the_start() {
    for scene in scenes() {
        let start = lbvh(&scene);
        let k = 48;
        let schedule = AnnealParams {
            initial_temperature: 0.3,
            cooling: 0.95,
            steps_per_node: 40.0,
            seed: 4,
            grandchild_swaps: true,
            subtree_inner_nodes: k,
            ..AnnealParams::default()
        };
        let cut = Cut::new(&start.nodes, k);
        let before = leaves_per_subtree(&start, &cut);
        let run = |threads| {
            in_pool(threads, || {
                let mut tree = start.clone();
                let accepted = anneal(&mut tree, &schedule);
                (tree, accepted)
            })
        };
        let (tree, accepted) = run(2);
        assert!(accepted > 1000);
        tree.validate(&scene).unwrap();
        assert_eq!(leaves_per_subtree(&tree, &cut), before, "{}: a cut subtree lost or gained a leaf", scene.name);
        let (one, _) = run(1);
        assert_eq!(one.nodes, tree.nodes, "{}: 1 vs 2 threads", scene.name);
        // the final climb reaches a local optimum below the LBVH start
        let mut climbed = tree.clone();
        hill_climb_by_subtrees(&mut climbed, true, 1000, k);
        climbed.validate(&scene).unwrap();
        assert!(sah(&climbed, 1.2, 1.0) < sah(&start, 1.2, 1.0), "{}", scene.name);
    }
}
