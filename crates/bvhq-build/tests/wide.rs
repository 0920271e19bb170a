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

#[test]
fn two_wide_dp_without_leaf_merging_is_the_binary_tree() {
    // With two slots an inner node's children are its binary children; with max_leaf = 1 no
    // two triangles share a leaf, so only a split triangle's fragments could merge: none here.
    let scene = random_soup(300, 1.0, 8);
    for name in ["lbvh", "sweep_sah", "agglo"] {
        let bvh = build(name, &scene);
        let mut p = CollapseParams::new(CollapseKind::Dp, 2);
        p.max_leaf = 1;
        assert!(same_shape(&dp(&bvh, &p).unwrap(), &bvh), "{name}");
    }
}

#[test]
fn collapses_are_deterministic_and_recorded() {
    let scene = clustered(8, 30, 4);
    let bvh = build("sbvh", &scene);
    for kind in [CollapseKind::Greedy, CollapseKind::Dp] {
        let p = CollapseParams::new(kind, 8);
        let (a, b) = (collapse(&bvh, &p).unwrap(), collapse(&bvh, &p).unwrap());
        assert_eq!(a, b);
        assert!(a.leaf_limit().is_some());
    }
    let d = collapse(&bvh, &CollapseParams::new(CollapseKind::Dp, 4)).unwrap();
    assert_eq!(d.collapse["max_leaf"], 3);
    assert_eq!(d.collapse["c_inn"], 1.2);
    assert_eq!(d.collapse["c_tri"], 1.0);
    // lbvh has one triangle per leaf: the DP's leaves may hold up to max_leaf, greedy's one
    let l = build("lbvh", &scene);
    assert_eq!(greedy(&l, 8).unwrap().leaf_limit(), Some(1));
    assert_eq!(dp(&l, &CollapseParams::new(CollapseKind::Dp, 8)).unwrap().leaf_limit(), Some(3));
}

#[test]
fn bad_parameters_are_errors_naming_them() {
    let scene = random_soup(20, 1.0, 1);
    let bvh = build("sweep_sah", &scene);
    let base = CollapseParams::new(CollapseKind::Dp, 4);
    let cases = [
        (CollapseParams { width: 3, ..base }, "width"),
        (CollapseParams { width: 16, ..base }, "width"),
        (CollapseParams { max_leaf: 0, ..base }, "max_leaf"),
        (CollapseParams { max_leaf: 65, ..base }, "max_leaf"),
        (CollapseParams { c_inn: f64::NAN, ..base }, "c_inn"),
        (CollapseParams { c_tri: -1.0, ..base }, "c_tri"),
    ];
    for (p, name) in cases {
        let e = collapse(&bvh, &p).unwrap_err().to_string();
        assert!(e.contains(&format!("'{name}'")), "{e}");
    }
    assert!(greedy(&bvh, 5).is_err());
    assert!("fancy".parse::<CollapseKind>().is_err());
    assert_eq!("dp".parse::<CollapseKind>().unwrap(), CollapseKind::Dp);
    // an invalid binary tree is an error, not a panic
    let mut broken = bvh.clone();
    if let NodeKind::Inner { left, .. } = broken.nodes[0].kind {
        broken.nodes[0].kind = NodeKind::Inner { left, right: left };
    }
    assert!(greedy(&broken, 4).is_err());
    assert!(dp(&broken, &base).is_err());
}

#[test]
fn validator_reports_each_broken_invariant() {
    use WideValidationError as E;
    let scene = clustered(4, 20, 6);
    let bvh = build("sweep_sah", &scene);
    let good = collapse(&bvh, &CollapseParams::new(CollapseKind::Dp, 4)).unwrap();
    assert_eq!(good.validate(&scene), Ok(()));
    let root_kids = good.root().children().to_vec();
    assert!(root_kids.len() > 2, "a 4-wide root of 80 triangles has more than two children");
    let first_leaf = good.nodes.iter().position(|n| n.is_leaf()).unwrap();
    let check = |edit: &dyn Fn(&mut WideBvh), want: &dyn Fn(&E) -> bool| {
        let mut t = good.clone();
        edit(&mut t);
        let got = t.validate(&scene);
        assert!(matches!(&got, Err(e) if want(e)), "{got:?}");
    };
    check(&|t| t.width = 3, &|e| matches!(e, E::BadWidth { width: 3 }));
    check(&|t| t.nodes.clear(), &|e| matches!(e, E::Empty));
    check(&|t| t.width = 2, &|e| matches!(e, E::FanOut { node: 0, .. }));
    check(&|t| t.nodes[0] = WideNode::inner(t.nodes[0].bounds, &root_kids[..1]), &|e| matches!(e, E::FanOut { .. }));
    check(&|t| t.nodes[0] = WideNode::inner(t.nodes[0].bounds, &[root_kids[0], root_kids[0]]), &|e| {
        matches!(e, E::ReachedTwice { .. })
    });
    check(&|t| t.nodes[0] = WideNode::inner(t.nodes[0].bounds, &[root_kids[0], 99_999]), &|e| {
        matches!(e, E::ChildOutOfRange { child: 99_999, .. })
    });
    check(&|t| t.nodes[0] = WideNode::inner(t.nodes[0].bounds, &[root_kids[0], 0]), &|e| {
        matches!(e, E::ReachedTwice { node: 0 })
    });
    check(&|t| t.nodes.push(t.nodes[first_leaf]), &|e| matches!(e, E::Unreachable { .. }));
    check(
        &|t| {
            let last = *root_kids.last().unwrap() as usize;
            t.nodes[last] = t.nodes[first_leaf];
        },
        &|e| matches!(e, E::RefCoverage { times: 2, .. }),
    );
    check(
        &|t| {
            let n = t.nodes[first_leaf];
            t.nodes[first_leaf] = WideNode::leaf(n.bounds, 0, 0);
        },
        &|e| matches!(e, E::EmptyLeaf { .. }),
    );
    check(
        &|t| {
            let c = t.root().children()[0] as usize;
            t.nodes[c].bounds = t.nodes[0].bounds;
            t.nodes[c].bounds.max.x += 1.0;
        },
        &|e| matches!(e, E::ChildOutsideParent { node: 0, .. }),
    );
    check(
        &|t| {
            if let WideKind::Leaf { first, count } = t.nodes[first_leaf].kind {
                t.nodes[first_leaf].kind = WideKind::Leaf { first, count: count + 1 };
            }
        },
        &|e| matches!(e, E::RefCoverage { .. } | E::LeafRangeOutOfBounds { .. } | E::RefOutsideLeaf { .. }),
    );
    check(&|t| t.collapse["leaf_limit"] = 0.into(), &|e| matches!(e, E::LeafTooLarge { max: 0, .. }));
    check(&|t| t.refs[0].tri = 1_000_000, &|e| matches!(e, E::BadTriangleId { reference: 0, .. }));
    check(&|t| t.refs[1].tri = t.refs[0].tri, &|e| {
        matches!(e, E::RefOutsideTriangle { .. } | E::TriangleDuplicated { .. } | E::TriangleMissing { .. })
    });
    check(&|t| t.info.scene_triangles += 1, &|e| matches!(e, E::SceneTriangles { .. }));
    check(&|t| t.info.scene_hash = "x".into(), &|e| matches!(e, E::SceneMismatch { .. }));
    check(&|t| t.nodes[0].bounds.max.x = f32::NAN, &|e| matches!(e, E::NonFiniteBounds { node: 0 }));
    // every message names the node or reference
    let mut t = good.clone();
    t.width = 2;
    assert_eq!(
        t.validate(&scene).unwrap_err().to_string(),
        format!("node 0 has {} children (must be 2..=2)", root_kids.len())
    );
}
