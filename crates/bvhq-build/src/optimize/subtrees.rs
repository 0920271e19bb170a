//! Cutting a tree into independent units that fit in cache, optimising them in parallel.
//!
//! Local optimisers (tree rotations, treelet restructuring) touch a few nodes at a random or
//! sweeping place of a tree far larger than the caches, so they wait on memory, and a
//! sequential pass leaves every core but one idle. The [`Cut`] splits the tree into cut
//! subtrees (each at most `max_inner` inner nodes, its parent's subtree more) and the top (the
//! nodes above them). An optimiser that relinks only nodes strictly inside one unit and keeps
//! each cut root's box (a rotation at a node never changes that node's box) leaves the cut
//! valid, so the units are independent problems: [`Cut::for_each_unit`] copies each one into a
//! compact [`Local`] array (indices remapped, inner nodes first, contiguous, so it sits in L2),
//! runs the optimiser on every copy in parallel (rayon) and writes the results back into the
//! same node slots. In the top's copy the cut roots are stand-in leaves, so an optimiser that
//! never relinks a leaf never relinks a cut root either. Each unit's result depends only on
//! its input and its unit index (seed random streams from it), never on the thread count.

use bvhq_core::Node;
use rayon::prelude::*;

/// The number of inner nodes in every node's subtree (the node itself included when inner;
/// 0 for leaves and for nodes not reachable from the root at index 0).
pub fn subtree_inner_counts(nodes: &[Node]) -> Vec<u32> {
    let mut counts = vec![0u32; nodes.len()];
    if nodes.is_empty() {
        return counts;
    }
    // pre-order, then accumulate in reverse (every child after its parent in pre-order)
    let mut order = Vec::with_capacity(nodes.len());
    let mut stack = vec![0u32];
    while let Some(i) = stack.pop() {
        order.push(i);
        if let Some([l, r]) = nodes[i as usize].children() {
            stack.push(r);
            stack.push(l);
        }
    }
    for &i in order.iter().rev() {
        if let Some([l, r]) = nodes[i as usize].children() {
            counts[i as usize] = 1 + counts[l as usize] + counts[r as usize];
        }
    }
    counts
}

/// A cut of a tree: the cut roots are the nodes whose subtree holds at most `max_inner` inner
/// nodes while their parent's holds more (the root itself when the whole tree is that small);
/// the top is every node above them. With `max_inner = 0` the cut roots are the leaves and the
/// top is every inner node (one unit: no decomposition).
#[derive(Clone, Debug)]
pub struct Cut {
    /// The largest inner-node count of a cut subtree.
    pub max_inner: u32,
    /// The cut roots in depth-first pre-order (left subtree first): a tree-determined order,
    /// unit `1 + k` is the subtree of `roots[k]`.
    pub roots: Vec<u32>,
    /// Inner nodes of each cut root's subtree (parallel to `roots`).
    pub root_inner: Vec<u32>,
    /// The top nodes in depth-first pre-order (empty when the root is a cut root); unit 0.
    pub top: Vec<u32>,
    /// Whether each node (by index) is a cut root.
    is_root: Vec<bool>,
}

impl Cut {
    /// Cuts the tree `nodes` (root at index 0) below `max_inner` inner nodes per subtree.
    pub fn new(nodes: &[Node], max_inner: u32) -> Cut {
        let counts = subtree_inner_counts(nodes);
        let mut cut = Cut {
            max_inner,
            roots: Vec::new(),
            root_inner: Vec::new(),
            top: Vec::new(),
            is_root: vec![false; nodes.len()],
        };
        if nodes.is_empty() {
            return cut;
        }
        let mut stack = vec![0u32];
        while let Some(i) = stack.pop() {
            let count = counts[i as usize];
            if count <= max_inner {
                cut.roots.push(i);
                cut.root_inner.push(count);
                cut.is_root[i as usize] = true;
            } else {
                cut.top.push(i);
                let [l, r] = nodes[i as usize].children().expect("a node over max_inner inner nodes is inner");
                stack.push(r);
                stack.push(l);
            }
        }
        cut
    }

    /// Whether node `i` is a cut root.
    pub fn is_root(&self, i: u32) -> bool {
        self.is_root[i as usize]
    }

    /// Units: 0 is the top, `1 + k` the subtree of `roots[k]`.
    pub fn unit_count(&self) -> usize {
        1 + self.roots.len()
    }

    /// Inner nodes of unit `u`.
    pub fn unit_inner(&self, u: usize) -> u32 {
        if u == 0 {
            self.top.len() as u32
        } else {
            self.root_inner[u - 1]
        }
    }

    /// A local copy of unit `u` (0: the top, with the cut roots as stand-in leaves; `1 + k`:
    /// the subtree of `roots[k]`). Panics for a unit without inner nodes.
    pub fn extract(&self, nodes: &[Node], u: usize) -> Local {
        assert!(self.unit_inner(u) > 0, "unit {u} has no inner nodes");
        let local = if u == 0 {
            Local::extract(nodes, 0, |i| self.is_root(i))
        } else {
            Local::extract(nodes, self.roots[u - 1], |_| false)
        };
        debug_assert_eq!(local.inner, self.unit_inner(u));
        local
    }

    /// Runs `f(u, copy)` on a local copy of every unit with inner nodes (the top only if
    /// `with_top`), in parallel, then writes every copy back into `nodes`. `f` must keep each
    /// copy a tree over the same nodes with the same root box, relink no leaf (stand-ins
    /// included) and keep the inner nodes at the first `inner` slots (any rotation does). The
    /// results come back in unit order; the tree and the results do not depend on the thread
    /// count as long as `f`'s result depends only on its arguments.
    pub fn for_each_unit<R, F>(&self, nodes: &mut [Node], with_top: bool, f: F) -> Vec<R>
    where
        R: Send,
        F: Fn(usize, &mut Local) -> R + Sync,
    {
        let units: Vec<usize> =
            (usize::from(!with_top)..self.unit_count()).filter(|&u| self.unit_inner(u) > 0).collect();
        let shared: &[Node] = nodes;
        let done: Vec<(Local, R)> = units
            .par_iter()
            .with_max_len(1)
            .map(|&u| {
                let mut local = self.extract(shared, u);
                let r = f(u, &mut local);
                (local, r)
            })
            .collect();
        done.into_iter()
            .map(|(local, r)| {
                local.write_back(nodes);
                r
            })
            .collect()
    }
}

/// A compact copy of one unit of a tree: its inner nodes at `0..inner` in depth-first
/// pre-order (the unit's root at 0), then its leaves (real leaves as they are, and stand-ins:
/// leaves with no references, [`Local::STAND_IN`], carrying the box of a node the unit must not
/// relink), children renumbered to local indices.
#[derive(Clone, Debug)]
pub struct Local {
    /// The local nodes.
    pub nodes: Vec<Node>,
    /// The index in the whole tree of every local node.
    pub global: Vec<u32>,
    /// The number of inner nodes (local indices `0..inner`).
    pub inner: u32,
}

impl Local {
    /// The `first` of a stand-in leaf (its `count` is 0).
    pub const STAND_IN: u32 = u32::MAX;

    /// Copies the subtree of `root`; every node below `root` for which `stop` holds becomes a
    /// stand-in leaf with that node's box (its subtree is left out).
    pub fn extract(nodes: &[Node], root: u32, stop: impl Fn(u32) -> bool) -> Local {
        // (global index, parent's position in `pre` × 2 + side, copied as an inner node)
        let mut pre: Vec<(u32, u32, bool)> = Vec::new();
        let mut stack = vec![(root, u32::MAX)];
        let mut inner = 0u32;
        while let Some((g, link)) = stack.pop() {
            let pos = pre.len() as u32;
            let children = nodes[g as usize].children().filter(|_| g == root || !stop(g));
            pre.push((g, link, children.is_some()));
            if let Some([l, r]) = children {
                inner += 1;
                stack.push((r, 2 * pos + 1));
                stack.push((l, 2 * pos));
            }
        }
        let mut local_of = Vec::with_capacity(pre.len());
        let mut out = vec![Node::leaf(bvhq_core::Aabb::EMPTY, Self::STAND_IN, 0); pre.len()];
        let mut global = vec![0u32; pre.len()];
        let (mut next_inner, mut next_leaf) = (0u32, inner);
        for &(g, link, is_inner) in &pre {
            let node = &nodes[g as usize];
            let id = if is_inner {
                next_inner += 1;
                out[next_inner as usize - 1] = Node::inner(node.bounds, u32::MAX, u32::MAX);
                next_inner - 1
            } else {
                next_leaf += 1;
                let copy = if node.is_leaf() { *node } else { Node::leaf(node.bounds, Self::STAND_IN, 0) };
                out[next_leaf as usize - 1] = copy;
                next_leaf - 1
            };
            local_of.push(id);
            global[id as usize] = g;
            if link != u32::MAX {
                let parent = local_of[(link / 2) as usize] as usize;
                if let bvhq_core::NodeKind::Inner { left, right } = &mut out[parent].kind {
                    *(if link % 2 == 0 { left } else { right }) = id;
                }
            }
        }
        Local { nodes: out, global, inner }
    }

    /// Whether local node `i` is a stand-in leaf.
    pub fn is_stand_in(&self, i: u32) -> bool {
        matches!(self.nodes[i as usize].kind, bvhq_core::NodeKind::Leaf { first: Self::STAND_IN, count: 0 })
    }

    /// Writes the copy's inner nodes back into their slots of the whole tree (leaves and
    /// stand-ins are never written: a unit does not change them).
    pub fn write_back(&self, nodes: &mut [Node]) {
        for (node, &g) in self.nodes[..self.inner as usize].iter().zip(&self.global) {
            let [l, r] = node.children().expect("a unit keeps its inner nodes at 0..inner");
            nodes[g as usize] = Node::inner(node.bounds, self.global[l as usize], self.global[r as usize]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::builders::lbvh::{Lbvh, LbvhParams};
    use crate::Builder;
    use bvhq_core::testing::{clustered, random_soup};
    use bvhq_core::Bvh;

    fn trees() -> Vec<Bvh> {
        let lbvh = |s| Lbvh::new(LbvhParams::default()).build(&s).unwrap();
        vec![lbvh(random_soup(3000, 0.05, 1)), lbvh(clustered(8, 200, 2)), lbvh(random_soup(1, 0.1, 3))]
    }

    /// Every node of the subtree of `root`, stopping below cut roots when `stop_at_roots`.
    fn walk(nodes: &[Node], root: u32, cut: Option<&Cut>) -> Vec<u32> {
        let mut out = Vec::new();
        let mut stack = vec![root];
        while let Some(i) = stack.pop() {
            if i != root && cut.is_some_and(|c| c.is_root(i)) {
                continue;
            }
            out.push(i);
            if let Some([l, r]) = nodes[i as usize].children() {
                stack.extend([l, r]);
            }
        }
        out
    }

    #[test]
    fn the_cut_partitions_the_tree_by_its_definition() {
        for bvh in trees() {
            let counts = subtree_inner_counts(&bvh.nodes);
            assert_eq!(counts[0] as usize, bvh.inner_count());
            let parents = bvh.parents();
            for k in [0u32, 1, 2, 7, 64, 300, u32::MAX] {
                let cut = Cut::new(&bvh.nodes, k);
                let mut owner = vec![usize::MAX; bvh.nodes.len()];
                let mut claim = |i: u32, u: usize| {
                    assert_eq!(owner[i as usize], usize::MAX, "K {k}: node {i} in two units");
                    owner[i as usize] = u;
                };
                for &t in &cut.top {
                    claim(t, 0);
                    assert!(counts[t as usize] > k);
                }
                for (j, (&root, &inner)) in cut.roots.iter().zip(&cut.root_inner).enumerate() {
                    let members = walk(&bvh.nodes, root, None);
                    let member_inner = members.iter().filter(|&&i| !bvh.nodes[i as usize].is_leaf()).count();
                    assert_eq!(member_inner as u32, inner);
                    assert!(inner <= k, "K {k}: subtree of {root} has {inner} inner nodes");
                    let p = parents[root as usize];
                    if root == 0 {
                        assert!(cut.top.is_empty());
                    } else {
                        assert!(counts[p as usize] > k, "K {k}: parent of cut root {root} has ≤ K");
                        assert!(cut.top.contains(&p));
                    }
                    for i in members {
                        claim(i, 1 + j);
                    }
                }
                assert!(owner.iter().all(|&u| u != usize::MAX), "K {k}: a node in no unit");
                // the top's walk stops exactly at the cut roots
                if !cut.top.is_empty() {
                    let mut top = walk(&bvh.nodes, 0, Some(&cut));
                    top.retain(|&i| !cut.is_root(i));
                    let mut expect = cut.top.clone();
                    top.sort_unstable();
                    expect.sort_unstable();
                    assert_eq!(top, expect);
                }
                if k == 0 {
                    assert_eq!(cut.top.len(), bvh.inner_count());
                }
                if k == u32::MAX {
                    assert_eq!(cut.roots, vec![0]);
                }
            }
        }
    }

    #[test]
    fn extract_then_write_back_is_the_identity() {
        for bvh in trees() {
            for k in [0u32, 5, 64, u32::MAX] {
                let cut = Cut::new(&bvh.nodes, k);
                let mut units = 0;
                for u in 0..cut.unit_count() {
                    if cut.unit_inner(u) == 0 {
                        continue;
                    }
                    units += 1;
                    let local = cut.extract(&bvh.nodes, u);
                    // inner nodes first, in pre-order (every child after its parent), then leaves
                    for i in 0..local.nodes.len() as u32 {
                        let n = &local.nodes[i as usize];
                        assert_eq!(n.bounds, bvh.nodes[local.global[i as usize] as usize].bounds);
                        assert_eq!(n.is_leaf(), i >= local.inner);
                        if let Some([l, r]) = n.children() {
                            assert!(l > i && r > i);
                            let g = bvh.nodes[local.global[i as usize] as usize].children().unwrap();
                            assert_eq!([local.global[l as usize], local.global[r as usize]], g);
                        } else if local.is_stand_in(i) {
                            assert!(u == 0 && cut.is_root(local.global[i as usize]));
                        } else {
                            assert_eq!(*n, bvh.nodes[local.global[i as usize] as usize]);
                        }
                    }
                    let mut back = bvh.nodes.clone();
                    local.write_back(&mut back);
                    assert_eq!(back, bvh.nodes);
                }
                let mut all = bvh.nodes.clone();
                let seen = cut.for_each_unit(&mut all, true, |u, local| (u, local.inner));
                assert_eq!(seen.len(), units);
                assert!(seen.windows(2).all(|w| w[0].0 < w[1].0), "results in unit order");
                assert_eq!(all, bvh.nodes);
            }
        }
    }
}
