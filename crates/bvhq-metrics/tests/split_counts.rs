//! Split references are counted as the trace kernel tests them. The trace layout gives a leaf
//! each of its distinct triangles once, so per leaf the metrics' triangle count (the T_l of
//! SAH and EPO, `sah::distinct_triangles`) equals the triangle tests the counted kernel makes
//! when it visits that leaf; checked on SBVH and STreelet trees, whose leaves hold several
//! fragments of one triangle.

use bvhq_core::{Bvh, Node, NodeKind, Scene, Vec3};
use bvhq_metrics::sah::distinct_triangles;
use bvhq_trace::{scalar::trace_one, Query, Ray, TraceLayout};

fn build(name: &str, kv: &[(&str, &str)], scene: &Scene) -> Bvh {
    let kv: Vec<(String, String)> = kv.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect();
    let bvh = bvhq_build::make_builder(name, &kv).unwrap().build(scene).unwrap();
    bvh.validate(scene).unwrap();
    bvh
}

#[test]
fn leaf_triangle_counts_equal_the_counted_kernels_tests() {
    let scene = bvhq_scenes::zoo::generate("hair", 3000, 1).unwrap();
    // SBVH's spatial splits send a triangle's fragments to different children; the SAH leaf
    // collapse (as `bvhq build --collapse`) brings some of them back into one leaf.
    let sbvh = build("sbvh", &[("alpha", "0")], &scene);
    let collapsed = bvhq_build::optimize::leaf_collapse::collapse_leaves(&sbvh, 1.2, 1.0, None);
    collapsed.validate(&scene).unwrap();
    for (name, bvh) in [("sbvh + collapse", collapsed), ("streelet", build("streelet", &[], &scene))] {
        let (mut leaves, mut with_repeats, mut distinct_total) = (0, 0, 0);
        for leaf in bvh.nodes.iter().filter(|n| n.is_leaf()) {
            let NodeKind::Leaf { first, count } = leaf.kind else { unreachable!() };
            let counted = distinct_triangles(&bvh, first, count);
            distinct_total += counted;
            leaves += 1;
            with_repeats += (counted < count as usize) as usize;
            // The leaf alone as a tree: the kernel visits it once and, for a closest hit,
            // tests every triangle it holds.
            let alone = Bvh {
                nodes: vec![Node::leaf(leaf.bounds, 0, count)],
                refs: bvh.leaf_refs(leaf).to_vec(),
                info: bvh.info.clone(),
            };
            let layout = TraceLayout::from_bvh(&alone, &scene).unwrap();
            let c = leaf.bounds.center();
            let ray = Ray::new(c - Vec3::Z * (leaf.bounds.extent().z + 1.0), Vec3::Z, 0.0, f32::INFINITY);
            let (_, counters) = trace_one(&layout, &ray, Query::Closest);
            assert_eq!(counters.leaves, 1, "{name}");
            assert_eq!(counters.tris as usize, counted, "{name}: leaf of {count} references");
        }
        if name.starts_with("sbvh") {
            assert!(with_repeats > 0, "{name}: no leaf holds two references of one triangle ({leaves} leaves)");
        }
        // the whole tree: the layout holds exactly the triangles the metrics count
        let layout = TraceLayout::from_bvh(&bvh, &scene).unwrap();
        assert_eq!(layout.tris.len(), distinct_total, "{name}");
        assert_eq!(layout.tris.len() < bvh.refs.len(), with_repeats > 0, "{name}");
    }
}
