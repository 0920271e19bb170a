use bvhq_build::make_builder;
use bvhq_build::optimize::leaf_collapse::{collapse_leaves, sah};
use bvhq_core::testing::*;
fn main() {
    let names: Vec<String> = std::env::args().skip(1).collect();
    for scene in [icosphere(6), random_soup(100_000, 0.02, 1), clustered(50, 2000, 2)] {
        println!("scene {} ({} tris)", scene.name, scene.triangle_count());
        for name in &names {
            let b = match make_builder(name, &[]) { Ok(b) => b, Err(e) => { println!("  {name}: {e}"); continue } };
            let mut times = Vec::new();
            let mut last = None;
            for _ in 0..3 {
                let t = std::time::Instant::now();
                let bvh = b.build(&scene).unwrap();
                times.push(t.elapsed().as_secs_f64());
                last = Some(bvh);
                if times[0] > 5.0 { break; }
            }
            times.sort_by(|a, b| a.partial_cmp(b).unwrap());
            let bvh = last.unwrap();
            bvh.validate(&scene).unwrap();
            let s = sah(&bvh, 1.2, 1.0);
            let sc = if name == "lbvh" { format!(" (collapsed {:.3})", sah(&collapse_leaves(&bvh, 1.2, 1.0, None), 1.2, 1.0)) } else { String::new() };
            println!("  {name:<11} SAH {s:8.3}{sc}  build {:.3}s (median of {})", times[times.len() / 2], times.len());
        }
    }
}
