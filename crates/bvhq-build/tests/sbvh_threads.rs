//! The SBVH is the same tree, byte for byte, under 1 and 2 threads on a scene large enough
//! that the root's spatial binning runs in parallel chunks and subtrees are built in
//! parallel (the parallel reductions must not depend on the split of the work).

use bvhq_build::make_builder;
use bvhq_core::treefile;

#[test]
fn sbvh_tree_is_the_same_on_one_and_two_threads() {
    // 16K triangles: above the parallel binning threshold (8192 references)
    let scene = bvhq_scenes::open_scene("zoo:scanned:16000:3").expect("zoo scene");
    assert!(scene.triangle_count() > 8192, "{}", scene.triangle_count());
    let b = make_builder("sbvh", &[]).expect("sbvh");
    let bytes = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| treefile::to_bytes(&b.build(&scene).unwrap(), serde_json::json!({})))
    };
    let one = bytes(1);
    assert_eq!(one, bytes(2));
    assert_eq!(one, bytes(2), "a second 2-thread build");
}
