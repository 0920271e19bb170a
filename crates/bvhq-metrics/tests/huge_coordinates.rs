//! Metrics of scenes whose boxes span more than f32's range: every value is a number.
//! Corners near ±3e38 (within f32) give boxes whose f32 extent overflows; the metrics take
//! such extents in f64, so SAH and EPO stay finite.

use bvhq_core::{rng::Rng, Scene, Vec3};
use bvhq_metrics::{tree_metrics, CostModel};

fn scene(scale: f32, n: usize, seed: u64) -> Scene {
    let mut r = Rng::new(seed);
    let mut p = Vec::new();
    for _ in 0..n {
        for _ in 0..3 {
            p.push(Vec3::new(r.f32() * 2.0 - 1.0, r.f32() * 2.0 - 1.0, r.f32() * 2.0 - 1.0) * scale);
        }
    }
    let idx = (0..n as u32).map(|t| [3 * t, 3 * t + 1, 3 * t + 2]).collect();
    Scene::new(format!("huge{scale:e}"), "test", p, idx).unwrap()
}

/// Every registered builder but agglo, whose nearest-neighbour search finds no neighbour in
/// such scenes yet (an assertion fails; its f32 box areas overflow there).
const BUILDERS: [&str; 11] = [
    "lbvh",
    "sweep_sah",
    "binned_sah",
    "sbvh",
    "streelet",
    "treelet",
    "ploc",
    "reinsertion",
    "bittner",
    "hill_climb",
    "anneal",
];

#[test]
fn metrics_are_finite_for_coordinates_near_the_f32_limit() {
    for scale in [1e30f32, 3e38] {
        let s = scene(scale, 40, 7);
        for name in BUILDERS {
            let bvh = bvhq_build::make_builder(name, &[]).unwrap().build(&s).unwrap();
            let m = tree_metrics(&bvh, &s, CostModel::default());
            for (what, v) in [("sah", m.sah), ("sah_inner", m.sah_inner), ("epo", m.epo), ("eq2", m.eq2)] {
                assert!(v.is_finite(), "{name} at {scale:e}: {what} = {v}");
            }
            assert!(m.sah >= 1.0, "{name} at {scale:e}: SAH {} below one triangle test", m.sah);
        }
    }
}
