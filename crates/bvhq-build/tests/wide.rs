//! Wide collapses (greedy, DP) of every builder's tree: valid wide trees holding the binary
//! tree's references, the 2-wide collapse giving the binary tree back, determinism, parameter
//! checks and the wide validator's reports.

use bvhq_build::wide::{collapse, dp, greedy, CollapseKind, CollapseParams};
use bvhq_build::{make_builder, registry};
use bvhq_core::testing::{clustered, random_soup};
use bvhq_core::{Bvh, NodeKind, Scene, WideBvh, WideKind, WideNode, WideValidationError};

fn build(name: &str, scene: &Scene) -> Bvh {
    make_builder(name, &[]).unwrap().build(scene).unwrap()
}

/// The references as a sorted multiset of (triangle, box bits).
fn ref_multiset(refs: &[bvhq_core::Reference]) -> Vec<(u32, [u32; 6])> {
    let mut v: Vec<_> = refs
        .iter()
        .map(|r| {
            let (a, b) = (r.bounds.min, r.bounds.max);
            (r.tri, [a.x, a.y, a.z, b.x, b.y, b.z].map(f32::to_bits))
        })
        .collect();
    v.sort_unstable();
    v
}

/// True when `wide` has the binary tree's shape: the same boxes and leaves, node by node, in
/// the depth-first order of both.
fn same_shape(wide: &WideBvh, bvh: &Bvh) -> bool {
    let mut b = bvh.clone();
    b.reorder_depth_first();
    if wide.nodes.len() != b.nodes.len() || wide.refs != b.refs {
        return false;
    }
    wide.nodes.iter().zip(&b.nodes).all(|(w, n)| {
        w.bounds == n.bounds
            && match (w.kind, n.kind) {
                (WideKind::Leaf { first, count }, NodeKind::Leaf { first: f, count: c }) => first == f && count == c,
                (WideKind::Inner { .. }, NodeKind::Inner { left, right }) => w.children() == [left, right],
                _ => false,
            }
    })
}

#[test]
fn every_builder_collapses_to_a_valid_wide_tree() {
    let scene = clustered(12, 40, 3);
    for entry in registry() {
        let bvh = build(entry.name, &scene);
        for kind in [CollapseKind::Greedy, CollapseKind::Dp] {
            for width in [2, 4, 8] {
                let w = collapse(&bvh, &CollapseParams::new(kind, width)).unwrap();
                let what = format!("{} {kind:?} width {width}", entry.name);
                assert_eq!(w.validate(&scene), Ok(()), "{what}");
                assert_eq!(ref_multiset(&w.refs), ref_multiset(&bvh.refs), "{what}");
                assert_eq!(w.width, width);
                assert_eq!(w.info, bvh.info);
                assert_eq!(w.collapse["collapse"], kind.name(), "{what}");
                assert_eq!(w.collapse["width"], width, "{what}");
                if width > 2 && bvh.nodes.len() > 3 {
                    assert!(w.nodes.len() < bvh.nodes.len(), "{what}: {} wide nodes", w.nodes.len());
                }
            }
        }
    }
}

#[test]
fn two_wide_greedy_is_the_binary_tree() {
    let scene = random_soup(300, 1.0, 7);
    for name in ["lbvh", "sweep_sah", "sbvh", "streelet"] {
        let bvh = build(name, &scene);
        let w = greedy(&bvh, 2).unwrap();
        assert!(same_shape(&w, &bvh), "{name}");
    }
}
