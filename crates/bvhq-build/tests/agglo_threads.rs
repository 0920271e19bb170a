//! The `agglo` builder (exact greedy agglomerative clustering, Walter et al. 2008) runs its
//! nearest-neighbour queries in parallel rounds; these tests check that its result does not
//! depend on the thread count, and that it is exactly the greedy global-minimum loop under the
//! documented tie order: distance, then the pair of cluster keys, where a cluster's key is the
//! Morton rank of its lowest box (from `lbvh::sorted_morton_codes`, as the builder uses).
//! The reference below is a brute-force O(n³) loop written independently of the builder.

use bvhq_build::builders::agglo::{agglomerate, cluster_distance};
use bvhq_build::builders::lbvh::sorted_morton_codes;
use bvhq_build::make_builder;
use bvhq_core::testing::{awkward_soup, clustered, icosphere, random_soup};
use bvhq_core::{treefile, Aabb, Reference, Scene, Vec3};

fn boxes_of(scene: &Scene) -> Vec<Aabb> {
    (0..scene.triangle_count()).map(|t| scene.triangle_bounds(t)).collect()
}

fn in_pool<T: Send>(threads: usize, f: impl FnOnce() -> T + Send) -> T {
    rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap().install(f)
}

/// The greedy loop: always merge the globally closest pair under the order (distance, lower
/// key, higher key); merged clusters take the lower key of their parts. Merges as in
/// `agglomerate`: cluster `n + k` is made by merge k, each pair is (smaller id, larger id).
fn brute_force_greedy(boxes: &[Aabb]) -> Vec<(u32, u32)> {
    let n = boxes.len();
    let refs: Vec<Reference> = boxes.iter().enumerate().map(|(i, b)| Reference { tri: i as u32, bounds: *b }).collect();
    let (_, order) = sorted_morton_codes(&refs, 21);
    let mut key = vec![0u32; n];
    for (rank, &i) in order.iter().enumerate() {
        key[i as usize] = rank as u32;
    }
    // (id, box, key)
    let mut active: Vec<(u32, Aabb, u32)> = (0..n).map(|i| (i as u32, boxes[i], key[i])).collect();
    let mut merges = Vec::new();
    for step in 0..n.saturating_sub(1) {
        let mut best: Option<(f32, (u32, u32), usize, usize)> = None;
        for i in 0..active.len() {
            for j in i + 1..active.len() {
                let d = cluster_distance(&active[i].1, &active[j].1);
                let (ki, kj) = (active[i].2, active[j].2);
                let pair = (ki.min(kj), ki.max(kj));
                let better = match best {
                    None => true,
                    Some((bd, bp, _, _)) => d < bd || (d == bd && pair < bp),
                };
                if better {
                    best = Some((d, pair, i, j));
                }
            }
        }
        let (_, _, i, j) = best.expect("two active clusters");
        let (a, b) = (active[i], active[j]);
        merges.push((a.0.min(b.0), a.0.max(b.0)));
        active.remove(j);
        active.remove(i);
        active.push(((n + step) as u32, a.1.union(&b.1), a.2.min(b.2)));
    }
    merges
}

/// Unit cubes on an integer grid: every neighbour distance ties.
fn grid_boxes(side: usize) -> Vec<Aabb> {
    let mut v = Vec::new();
    for x in 0..side {
        for y in 0..side {
            let p = Vec3::new(2.0 * x as f32, 2.0 * y as f32, 0.0);
            v.push(Aabb::new(p, p + Vec3::ONE));
        }
    }
    v
}

#[test]
fn agglomerate_equals_brute_force_greedy_including_ties() {
    let mut cases: Vec<(String, Vec<Aabb>)> = Vec::new();
    for (seed, n) in [(1u64, 2usize), (2, 3), (3, 7), (4, 50), (5, 64), (6, 120), (7, 200), (8, 200)] {
        cases.push((format!("soup {n} {seed}"), boxes_of(&random_soup(n, 0.1, seed))));
        cases.push((format!("clustered {n} {seed}"), boxes_of(&clustered(4, n.div_ceil(4), seed))));
    }
    cases.push(("awkward 80".into(), boxes_of(&awkward_soup(80, 3))));
    cases.push(("icosphere 2".into(), boxes_of(&icosphere(2))));
    cases.push(("grid 12x12".into(), grid_boxes(12)));
    cases.push(("coincident 90".into(), vec![Aabb::new(Vec3::ZERO, Vec3::ONE); 90]));
    for (name, boxes) in &cases {
        let reference = brute_force_greedy(boxes);
        for threads in [1, 2] {
            assert_eq!(in_pool(threads, || agglomerate(boxes)), reference, "{name}, {threads} threads");
        }
    }
}

#[test]
fn tree_bytes_do_not_depend_on_the_thread_count() {
    // large enough for parallel rounds, a parallel tree rebuild and the final chain
    let scenes = [random_soup(30_000, 0.02, 11), clustered(16, 2_000, 12), awkward_soup(4_000, 13)];
    let builder = make_builder("agglo", &[]).unwrap();
    for scene in &scenes {
        let boxes = boxes_of(scene);
        let merges: Vec<Vec<(u32, u32)>> = [1, 2, 4].into_iter().map(|t| in_pool(t, || agglomerate(&boxes))).collect();
        assert_eq!(merges[0].len(), boxes.len() - 1);
        assert!(merges[1..].iter().all(|m| *m == merges[0]), "{}: merges differ between thread counts", scene.name);
        let bytes: Vec<Vec<u8>> = [1, 2, 4]
            .into_iter()
            .map(|t| treefile::to_bytes(&in_pool(t, || builder.build(scene)).unwrap(), serde_json::json!({})))
            .collect();
        assert!(bytes[1..].iter().all(|b| *b == bytes[0]), "{}: tree bytes differ between thread counts", scene.name);
    }
}
