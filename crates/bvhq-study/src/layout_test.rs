//! The node-layout test of §6: the same tree with its inner nodes randomly permuted in memory.
//! The paper found < 1% change on a GPU; on a CPU the cache makes layout matter more, and the
//! study reports by how much.

use bvhq_core::rng::Rng;
use bvhq_trace::TraceLayout;

/// `layout` with its inner nodes in a random order (Fisher–Yates with `seed`), child indices
/// and the root remapped; triangles unchanged. Traversal results are identical.
pub fn permuted_layout(layout: &TraceLayout, seed: u64) -> TraceLayout {
    let n = layout.nodes.len();
    let mut perm: Vec<u32> = (0..n as u32).collect(); // perm[old] = new
    let mut rng = Rng::new(seed);
    for i in (1..n).rev() {
        let j = rng.below(i as u64 + 1) as usize;
        perm.swap(i, j);
    }
    let mut out = layout.clone();
    for (old, node) in layout.nodes.iter().enumerate() {
        let mut m = *node;
        for c in 0..2 {
            if !node.child_ref(c).is_leaf() {
                m.child[c] = perm[node.child[c] as usize];
            }
        }
        out.nodes[perm[old] as usize] = m;
    }
    if !layout.root.is_leaf() && n > 0 {
        out.root.index = perm[layout.root.index as usize];
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn permutation_keeps_every_hit() {
        let scene = bvhq_core::testing::random_soup(300, 0.1, 2);
        let bvh = bvhq_build::make_builder("lbvh", &[]).unwrap().build(&scene).unwrap();
        let layout = TraceLayout::from_bvh(&bvh, &scene).unwrap();
        let p = permuted_layout(&layout, 7);
        assert_ne!(p.nodes, layout.nodes, "a 300-leaf tree must move under a permutation");
        let rays = bvhq_trace::RaySet::generate(
            &scene,
            &bvh,
            &bvhq_trace::RayParams { width: 16, height: 12, spp: 2, ..Default::default() },
        )
        .unwrap();
        let a = bvhq_trace::trace_scalar(&layout, &rays, true);
        let b = bvhq_trace::trace_scalar(&p, &rays, true);
        assert_eq!(a.hits, b.hits);
        assert_eq!(a.counters, b.counters);
    }
}
