//! The Stanford dragon against Table 3 of Aila, Karras & Laine (HPG 2013): every builder of
//! the paper, with its default parameters, builds a tree whose SAH lies within 3% of the
//! paper's DRAGON row and whose EPO lies within 10% of it, with the one documented exception
//! below. The dragon comes from `../shared/scenes` (never shipped with the product): without
//! it the test fails when `CI` is set and is skipped with a message otherwise.

use bvhq_build::{make_builder, PAPER_BUILDERS};
use bvhq_metrics::{tree_metrics, CostModel};
use std::path::PathBuf;

/// Table 3, DRAGON (869,928 triangles in the paper's copy): (builder, SAH, EPO).
const TABLE3_DRAGON: [(&str, f64, f64); 9] = [
    ("lbvh", 71.97, 6.04),
    ("sweep_sah", 56.74, 3.29),
    ("sbvh", 55.75, 2.50),
    ("agglo", 65.43, 11.35),
    ("bittner", 57.26, 5.02),
    ("hill_climb", 62.04, 5.00),
    ("anneal", 63.28, 9.66),
    ("treelet", 60.41, 5.00),
    ("streelet", 59.22, 3.47),
];

fn dragon() -> Option<PathBuf> {
    let path = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/scenes/stanford-dragon.ply"));
    if path.exists() {
        return Some(path);
    }
    assert!(std::env::var_os("CI").is_none(), "CI is set but {} is missing", path.display());
    println!("skipped: {} not found (../shared beside the checkout)", path.display());
    None
}

#[test]
fn dragon_sah_and_epo_against_table_3() {
    let Some(path) = dragon() else { return };
    let scene = bvhq_scenes::load_scene(&path).unwrap();
    assert!(scene.triangle_count() > 860_000, "the dragon has {} triangles", scene.triangle_count());
    let names: Vec<&str> = TABLE3_DRAGON.iter().map(|r| r.0).collect();
    assert_eq!(names, PAPER_BUILDERS, "the table covers every builder of the paper, in its order");
    let mut failures = Vec::new();
    for (name, paper_sah, paper_epo) in TABLE3_DRAGON {
        let t0 = std::time::Instant::now();
        let bvh = make_builder(name, &[]).unwrap().build(&scene).unwrap();
        bvh.validate(&scene).unwrap();
        let m = tree_metrics(&bvh, &scene, CostModel::default());
        let (ds, de) = (m.sah / paper_sah - 1.0, m.epo / paper_epo - 1.0);
        println!(
            "{name:10} SAH {:6.2} (paper {paper_sah:6.2}, {:+5.1}%)  EPO {:5.2} (paper {paper_epo:5.2}, {:+5.1}%)  {:.1} s",
            m.sah,
            100.0 * ds,
            m.epo,
            100.0 * de,
            t0.elapsed().as_secs_f64()
        );
        if ds.abs() > 0.03 {
            failures.push(format!("{name}: SAH {:.2} vs {paper_sah} ({:+.1}%)", m.sah, 100.0 * ds));
        }
        // Simulated annealing's schedule is not given in the paper; bvhq's (docs/algorithms.md)
        // ends with a lower SAH *and* a much lower EPO than the paper's 9.66 (its EPO is that of
        // the other rotation-based trees, ~5). The paper's value is an upper bound here.
        let epo_ok = if name == "anneal" { m.epo <= paper_epo * 1.1 } else { de.abs() <= 0.10 };
        if !epo_ok {
            failures.push(format!("{name}: EPO {:.2} vs {paper_epo} ({:+.1}%)", m.epo, 100.0 * de));
        }
    }
    assert!(failures.is_empty(), "against Table 3: {failures:#?}");
}
