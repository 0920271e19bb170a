//! Trees and rays for the tests: hand-built median-split and random trees (the builder
//! registry is used too, whatever it holds), and random rays aimed at a scene.
#![allow(dead_code)]

use bvhq_core::{rng::Rng, Aabb, BuildInfo, Bvh, Node, Reference, Scene, Vec3};
use bvhq_trace::Ray;

fn reference(scene: &Scene, t: u32) -> Reference {
    Reference { tri: t, bounds: scene.triangle_bounds(t as usize) }
}

fn bounds_of(refs: &[Reference]) -> Aabb {
    let mut b = Aabb::EMPTY;
    for r in refs {
        b.grow_aabb(&r.bounds);
    }
    b
}

/// Top-down split of `refs` by `split`, leaves of at most `leaf` references.
fn build_rec(
    nodes: &mut Vec<Node>,
    refs: &mut [Reference],
    offset: u32,
    leaf: usize,
    split: &mut dyn FnMut(&mut [Reference]) -> usize,
) -> u32 {
    let me = nodes.len() as u32;
    let b = bounds_of(refs);
    if refs.len() <= leaf {
        nodes.push(Node::leaf(b, offset, refs.len() as u32));
        return me;
    }
    nodes.push(Node::leaf(b, 0, 0));
    let m = split(refs).clamp(1, refs.len() - 1);
    let (l, r) = refs.split_at_mut(m);
    let li = build_rec(nodes, l, offset, leaf, split);
    let ri = build_rec(nodes, r, offset + m as u32, leaf, split);
    nodes[me as usize] = Node::inner(b, li, ri);
    me
}

fn make(scene: &Scene, leaf: usize, name: &str, split: &mut dyn FnMut(&mut [Reference]) -> usize) -> Bvh {
    let mut refs: Vec<Reference> = (0..scene.triangle_count() as u32).map(|t| reference(scene, t)).collect();
    let mut nodes = Vec::new();
    build_rec(&mut nodes, &mut refs, 0, leaf, split);
    let mut info = BuildInfo::manual(scene);
    info.builder = name.into();
    let bvh = Bvh { nodes, refs, info };
    bvh.validate(scene).expect("hand-built tree is valid");
    bvh
}

/// Median split of centroids along the largest axis of the centroid bounds.
pub fn median_tree(scene: &Scene, leaf: usize) -> Bvh {
    make(scene, leaf, "test_median", &mut |refs: &mut [Reference]| {
        let mut cb = Aabb::EMPTY;
        refs.iter().for_each(|r| cb.grow(r.bounds.center()));
        let axis = cb.largest_axis();
        refs.sort_by(|a, b| a.bounds.center()[axis].total_cmp(&b.bounds.center()[axis]).then(a.tri.cmp(&b.tri)));
        refs.len() / 2
    })
}

/// Random splits of a random permutation: a valid but poor tree with much box overlap.
pub fn random_tree(scene: &Scene, leaf: usize, seed: u64) -> Bvh {
    let mut rng = Rng::new(seed);
    make(scene, leaf, "test_random", &mut |refs: &mut [Reference]| {
        for i in (1..refs.len()).rev() {
            refs.swap(i, rng.below(i as u64 + 1) as usize);
        }
        1 + rng.below(refs.len() as u64 - 1) as usize
    })
}

/// The whole scene in one leaf.
pub fn single_leaf(scene: &Scene) -> Bvh {
    make(scene, usize::MAX, "test_single_leaf", &mut |_: &mut [Reference]| 1)
}

/// A median tree where every leaf also holds a copy of one reference of the next leaf (as
/// splitting builders produce), with boxes refitted.
pub fn duplicated_refs(scene: &Scene) -> Bvh {
    let base = median_tree(scene, 3);
    let leaves: Vec<usize> = (0..base.nodes.len()).filter(|&i| base.nodes[i].is_leaf()).collect();
    let mut bvh = base.clone();
    let mut refs = Vec::new();
    for (k, &i) in leaves.iter().enumerate() {
        let first = refs.len() as u32;
        refs.extend_from_slice(base.leaf_refs(&base.nodes[i]));
        let other = &base.nodes[leaves[(k + 1) % leaves.len()]];
        refs.push(base.leaf_refs(other)[0]);
        bvh.nodes[i] = Node::leaf(Aabb::EMPTY, first, refs.len() as u32 - first);
    }
    bvh.refs = refs;
    bvh.refit();
    bvh.info.builder = "test_duplicates".into();
    bvh.info.splits_references = true;
    bvh
}

/// Every tree to test on: hand-built ones and one per registered builder.
pub fn trees(scene: &Scene) -> Vec<Bvh> {
    let mut v = vec![
        median_tree(scene, 1),
        median_tree(scene, 4),
        random_tree(scene, 3, 7),
        single_leaf(scene),
        duplicated_refs(scene),
    ];
    for e in bvhq_build::registry() {
        match (e.make)(&[]).and_then(|b| b.build(scene)) {
            Ok(t) => v.push(t),
            Err(err) => panic!("builder {} failed on {}: {err}", e.name, scene.name),
        }
    }
    v
}

/// Rays for a scene: half aimed at random points of random triangles (many hits, exact ties
/// on duplicates), a quarter at triangle corners and edge midpoints, a quarter random.
pub fn random_rays(scene: &Scene, n: usize, seed: u64) -> Vec<Ray> {
    let mut rng = Rng::new(seed);
    let b = scene.bounds();
    let c = b.center();
    let r = 0.5 * b.extent().length().max(1e-3);
    let mut rays = Vec::with_capacity(n);
    for i in 0..n {
        let org = c + Vec3::new(rng.f32() - 0.5, rng.f32() - 0.5, rng.f32() - 0.5) * (3.0 * r);
        let t = rng.below(scene.triangle_count() as u64) as usize;
        let [p0, p1, p2] = scene.triangle(t);
        let target = match i % 4 {
            0 | 1 => {
                let (u, v) = (rng.f32(), rng.f32());
                let (u, v) = if u + v > 1.0 { (1.0 - u, 1.0 - v) } else { (u, v) };
                p0 + (p1 - p0) * u + (p2 - p0) * v
            }
            2 => [p0, p1, p2, (p0 + p1) * 0.5, (p1 + p2) * 0.5][rng.below(5) as usize],
            _ => c + Vec3::new(rng.f32() - 0.5, rng.f32() - 0.5, rng.f32() - 0.5) * (3.0 * r),
        };
        let d = target - org;
        if d.length_squared() == 0.0 {
            continue;
        }
        let t_max = if i % 7 == 3 { rng.f32() * 2.0 * r } else { f32::INFINITY };
        rays.push(Ray::new(org, d.normalize(), 0.0, t_max));
    }
    rays
}

/// Triangles with an edge in the plane x = k (k = 0..8; left of it for even k, right of it for
/// odd k), so that single-triangle leaves have a box face on x = k: the scene of the tests of
/// rays lying in box face planes.
pub fn edges_in_planes() -> Scene {
    let mut p = Vec::new();
    let mut idx = Vec::new();
    for k in 0..8u32 {
        let x = k as f32;
        let side = if k % 2 == 0 { -0.5 } else { 0.5 };
        let base = p.len() as u32;
        p.extend([Vec3::new(x + side, 0.0, 0.0), Vec3::new(x, 0.0, 1.0), Vec3::new(x, 1.0, 1.0)]);
        idx.push([base, base + 1, base + 2]);
    }
    Scene::new("edges-in-planes", "<test>", p, idx).unwrap()
}

/// The generated scenes of the kernel tests: a random soup, the awkward soup (duplicates,
/// coincident triangles), clusters and an icosphere.
pub fn scenes() -> Vec<Scene> {
    use bvhq_core::testing;
    vec![
        testing::random_soup(150, 0.15, 3),
        testing::awkward_soup(40, 5),
        testing::clustered(4, 25, 2),
        testing::icosphere(2),
    ]
}
