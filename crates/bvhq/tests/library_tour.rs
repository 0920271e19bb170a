//! The library tour example (`crates/bvhq/examples/library_tour/`) run on a small scene, and
//! its builder of one's own (`median.rs`, shown in docs/extending.md) checked as the built-in
//! builders are: valid trees, recorded parameters, range-checked parameters, and an SAH equal
//! to one worked by hand.

#[path = "../examples/library_tour/main.rs"]
mod library_tour;

use bvhq_build::BuildError;
use bvhq_core::{Scene, Vec3};
use library_tour::{make, median, table, tour};

#[test]
fn the_tour_measures_every_builder_on_the_same_rays() {
    let rows = tour("zoo:city:3000:1", &["lbvh", "sweep_sah", "median"], (16, 12), 2, 2).unwrap();
    let names: Vec<&str> = rows.iter().map(|r| r.builder.as_str()).collect();
    assert_eq!(names, ["lbvh", "sweep_sah", "median"]);
    for r in &rows {
        assert!(r.sah > 0.0 && r.epo > 0.0 && r.ns_per_ray > 0.0, "{r:?}");
        // Many diffuse rays leave the scene without entering a leaf; a leaf visit tests at
        // least one triangle.
        assert!(r.leaves_per_ray.0 > 0.0 && r.tris_per_ray >= r.leaves_per_ray.0, "{r:?}");
    }
    // Closest hits do not depend on the tree: every builder finds the same ones.
    assert!(rows[0].hits > 0);
    assert!(rows.iter().all(|r| r.hits == rows[0].hits), "{rows:?}");
    // lbvh has one triangle per leaf; the SAH builder beats it on the SAH.
    assert_eq!(rows[0].leaves, bvhq_scenes::open_scene("zoo:city:3000:1").unwrap().triangle_count());
    assert!(rows[1].sah < rows[0].sah, "{rows:?}");
    let t = table(&rows);
    assert_eq!(t.lines().count(), 2 + rows.len(), "{t}");
    assert!(rows.iter().all(|r| t.contains(&format!("| {} |", r.builder))), "{t}");
    assert!(tour("zoo:city:3000:1", &["nope"], (4, 4), 1, 1).is_err());
}

/// Four unit right triangles in the plane z = 0, at x = 0, 2, 4, 6.
fn four_in_a_row() -> Scene {
    let mut p = Vec::new();
    for i in 0..4 {
        let x = 2.0 * i as f32;
        p.extend([Vec3::new(x, 0.0, 0.0), Vec3::new(x + 1.0, 0.0, 0.0), Vec3::new(x, 1.0, 0.0)]);
    }
    Scene::new("row", "<test>", p, (0..4).map(|i| [3 * i, 3 * i + 1, 3 * i + 2]).collect()).unwrap()
}

#[test]
fn the_median_builder_splits_at_the_median_and_its_sah_is_the_hand_worked_one() {
    let scene = four_in_a_row();
    let entry = median::entry();
    let one = [("max_leaf_size".to_string(), "1".to_string())];
    let bvh = (entry.make)(&one).unwrap().build(&scene).unwrap();
    bvh.validate(&scene).unwrap();
    assert_eq!(bvh.info.builder, "median");
    assert_eq!(bvh.info.params, serde_json::json!({ "max_leaf_size": 1 }));
    assert_eq!((bvh.nodes.len(), bvh.leaf_count()), (7, 4));
    // Flat boxes: area 2·dx·dy. Root [0,7]×[0,1]: 14; the halves [0,3] and [4,7]: 6 each;
    // the four leaves [x,x+1]×[0,1]: 2 each, one triangle each.
    // SAH = (1.2·(14 + 6 + 6) + 1.0·4·2) / 14 = 39.2 / 14 = 2.8.
    let sah = bvhq_metrics::sah::sah_cost(&bvh, bvhq_metrics::CostModel::default());
    assert!((sah - 2.8).abs() < 1e-9, "{sah}");
    // The left half holds triangles 0 and 1.
    let [l, _] = bvh.root().children().unwrap();
    let [a, b] = bvh.nodes[l as usize].children().unwrap();
    let tris: Vec<u32> = [a, b].iter().flat_map(|&n| bvh.leaf_refs(&bvh.nodes[n as usize])).map(|r| r.tri).collect();
    assert_eq!(tris, [0, 1]);

    // The default (leaves of up to 4) keeps the whole row in one leaf: SAH = 1.0 · 4.
    let bvh = make("median").unwrap().build(&scene).unwrap();
    bvh.validate(&scene).unwrap();
    assert_eq!(bvh.nodes.len(), 1);
    assert!((bvhq_metrics::sah::sah_cost(&bvh, Default::default()) - 4.0).abs() < 1e-9);
}

#[test]
fn the_median_builder_validates_on_zoo_scenes_and_checks_its_parameters() {
    for kind in ["city", "hair", "scanned"] {
        let scene = bvhq_scenes::open_scene(&format!("zoo:{kind}:2000:3")).unwrap();
        let bvh = make("median").unwrap().build(&scene).unwrap();
        bvh.validate(&scene).unwrap();
        assert_eq!(bvh.info.max_leaf_size, Some(4));
    }
    let zero = [("max_leaf_size".to_string(), "0".to_string())];
    assert!(matches!((median::entry().make)(&zero), Err(BuildError::InvalidParam { .. })));
    let typo = [("max_leaf".to_string(), "2".to_string())];
    assert!(matches!((median::entry().make)(&typo), Err(BuildError::UnknownParam { .. })));
}

#[test]
fn the_guide_shows_the_median_builder_as_it_is_in_the_repository() {
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/../..");
    let src = std::fs::read_to_string(format!("{root}/crates/bvhq/examples/library_tour/median.rs")).unwrap();
    let guide = std::fs::read_to_string(format!("{root}/docs/extending.md")).unwrap();
    let start = src.find("use bvhq_build::common").unwrap();
    let split = src.find("/// Parameters of the `median` builder").unwrap();
    assert!(
        guide.contains(src[start..split].trim()),
        "docs/extending.md: the median builder's imports differ from median.rs"
    );
    assert!(guide.contains(src[split..].trim_end()), "docs/extending.md: the median builder differs from median.rs");
}
