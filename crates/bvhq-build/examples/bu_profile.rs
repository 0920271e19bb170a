// temporary profiling probe (not part of the project)
use bvhq_build::builders::agglo::*;
use bvhq_build::builders::ploc::*;
use bvhq_build::common::triangle_references;
use std::time::Instant;
fn main() {
    let n: usize = std::env::args().nth(1).map(|s| s.parse().unwrap()).unwrap_or(1_000_000);
    let scene = bvhq_core::testing::random_soup(n, 0.01, 1);
    for _ in 0..2 {
        let t = Instant::now();
        let refs = triangle_references(&scene);
        let t1 = t.elapsed().as_secs_f64();
        let (_, order) = bvhq_build::builders::lbvh::sorted_morton_codes(&refs, 21);
        let t2 = t.elapsed().as_secs_f64();
        let boxes: Vec<_> = order.iter().map(|&i| refs[i as usize].bounds).collect();
        let t3 = t.elapsed().as_secs_f64();
        let merges = ploc_merges(&boxes, 14);
        let t4 = t.elapsed().as_secs_f64();
        let sorted: Vec<_> = order.iter().map(|&i| refs[i as usize]).collect();
        let tree = bvh_from_merges(sorted, &merges, bvhq_core::BuildInfo::manual(&scene));
        let t5 = t.elapsed().as_secs_f64();
        let c = bvhq_build::optimize::leaf_collapse::collapse_leaves(&tree, 1.2, 1.0, None);
        let t6 = t.elapsed().as_secs_f64();
        println!("refs {t1:.3} morton {:.3} gather {:.3} ploc {:.3} tree {:.3} collapse {:.3} total {t6:.3} ({})", t2-t1, t3-t2, t4-t3, t5-t4, t6-t5, c.nodes.len());
    }
    let ob: Vec<obvhs::aabb::Aabb> = (0..scene.triangle_count()).map(|t| { let b = scene.triangle_bounds(t); obvhs::aabb::Aabb::new(b.min.into(), b.max.into()) }).collect();
    for _ in 0..3 {
        let t = Instant::now();
        let tree = obvhs::ploc::PlocBuilder::with_capacity(ob.len()).build(obvhs::ploc::PlocSearchDistance::Medium, &ob, (0..ob.len() as u32).collect(), obvhs::ploc::SortPrecision::U64, 0);
        let t1 = t.elapsed().as_secs_f64();
        let refs = triangle_references(&scene);
        let (_, order) = bvhq_build::builders::lbvh::sorted_morton_codes(&refs, 21);
        let boxes: Vec<_> = order.iter().map(|&i| refs[i as usize].bounds).collect();
        let t = Instant::now();
        let merges = ploc_merges(&boxes, 14);
        let t2 = t.elapsed().as_secs_f64();
        println!("obvhs ploc {t1:.3} ({}) ours merges only {t2:.3} ({})", tree.nodes.len(), merges.len());
    }
    if std::env::args().nth(2).is_some() {
        let boxes: Vec<_> = (0..scene.triangle_count()).map(|t| scene.triangle_bounds(t)).collect();
        let t = Instant::now();
        let m = agglomerate(&boxes);
        println!("agglo {:.3} ({})", t.elapsed().as_secs_f64(), m.len());
    }
}
