//! Insertion-based optimisation: Bittner, Hapala & Havran, *Fast Insertion-Based Optimization
//! of Bounding Volume Hierarchies* (CGF 2013). Started from LBVH, ended with the SAH leaf
//! collapse. Defaults: batch 1% of the inner nodes per iteration, every 2nd batch round-robin,
//! stop after 30 iterations without a new best SAH (or 1000 iterations), C_inn = 1.2,
//! C_tri = 1.0.
//!
//! Each iteration ranks the inner nodes (root excluded) by the combined inefficiency
//! M = A³ / (ΣA_children · min A_child) (= M_area · M_sum · M_min of the paper; the smaller
//! child's area is floored at 1e-6·A so that a degenerate child does not give ∞), and for the
//! `batch_fraction` worst, in order: removes node N and its parent P (N's sibling takes P's
//! place), then reinserts N's two children, the larger first, each beside the node X that
//! minimises the cost increase, using the two freed nodes. The best X is found by branch and
//! bound: a priority queue on the induced cost C_I(X) (the area increase of X's ancestors);
//! inserting L beside X costs C_I(X) + A(X ∪ L); children are reached with
//! C_I' = C_I(X) + A(X ∪ L) − A(X), and a node is pruned when C_I + A(L) ≥ the best cost.
//! Selecting only by M stalls once the worst nodes' best positions are where they already are,
//! so every `round_robin_every`-th iteration (default 2) takes a round-robin window of the
//! inner nodes instead (0 = M only, the plain reading of the paper). The best tree seen (by
//! SAH before the collapse) is kept.
//!
//! Stopping (the paper: "when the cost no longer improves for a few iterations"; it does not
//! give the count, so we chose one as follows). A batch is 1% of the nodes and one iteration moves the cost
//! by up to ~1% either way, so a new best is a rare event long before convergence: the best
//! tree of zoo:scanned:100000:1 keeps improving for thousands of iterations (SAH 49.59 after
//! stopping at patience 10, 47.03 at 30, 45.83 at 300 with 3000 iterations; sweep SAH 45.58).
//! `patience = 30` (30% of the inner nodes reinserted without a new best) is our choice; on the
//! Stanford dragon it gives 56.80, ending at the 1000-iteration cap (patience 10: 57.79; paper:
//! 57.26, BBVH 56.74), and on zoo:atrium:100000:1 52.04 (10: 53.11). Selection by M alone
//! stalls: zoo:scanned:100000:1 with `round_robin_every = 0` ends at 50.59 (patience 10) and
//! 50.34 (patience 50).

use crate::builders::lbvh::{Lbvh, LbvhParams};
use crate::optimize::treelet::check_costs;
use crate::optimize::{optimise_from_start, LeafCollapse};
use crate::params::{invalid, BuildError, Params};
use crate::{Builder, BuilderParams, ParamBuilder};
use bvhq_core::{Bvh, Node, NodeKind, Scene, C_INN, C_TRI};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::cmp::Ordering;
use std::collections::BinaryHeap;

const NONE: u32 = u32::MAX;

/// Parameters of the `bittner` builder (Bittner, Hapala & Havran 2013): LBVH optimised by
/// removing and reinserting inefficient nodes, then the SAH leaf collapse.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BittnerParams {
    /// Fraction of the inner nodes removed and reinserted per iteration, in (0, 1].
    pub batch_fraction: f64,
    /// Every this many iterations the batch is a round-robin window of the inner nodes instead
    /// of the most inefficient ones (0 = never), so that the search does not keep picking the
    /// same nodes once their reinsertion no longer changes anything.
    pub round_robin_every: u32,
    /// Stop after this many iterations without a new best SAH (≥ 1).
    pub patience: u32,
    /// Iterations at most (≥ 1).
    pub max_iterations: u32,
    /// Leaf-size cap of the final SAH leaf collapse, 0 = uncapped.
    pub max_leaf_size: u32,
    /// SAH cost of an inner node (the paper's C_inn), for the optimisation and the collapse.
    pub c_inn: f64,
    /// SAH cost of one triangle test (the paper's C_tri), for the optimisation and the collapse.
    pub c_tri: f64,
    /// The LBVH start.
    pub lbvh: LbvhParams,
}

impl Default for BittnerParams {
    fn default() -> Self {
        BittnerParams {
            batch_fraction: 0.01,
            round_robin_every: 2,
            patience: 30,
            max_iterations: 1000,
            max_leaf_size: 0,
            c_inn: C_INN,
            c_tri: C_TRI,
            lbvh: LbvhParams::default(),
        }
    }
}

impl Params for BittnerParams {
    fn check(&self, builder: &str) -> Result<(), BuildError> {
        if !(self.batch_fraction > 0.0 && self.batch_fraction <= 1.0) {
            return Err(invalid(builder, "batch_fraction", self.batch_fraction, "must be in (0, 1]"));
        }
        if self.patience == 0 {
            return Err(invalid(builder, "patience", self.patience, "must be ≥ 1"));
        }
        if self.max_iterations == 0 {
            return Err(invalid(builder, "max_iterations", self.max_iterations, "must be ≥ 1"));
        }
        check_costs(builder, self.c_inn, self.c_tri)?;
        self.lbvh.check(builder)
    }
}

/// A tree under edit: nodes with parent links and a root that may move.
struct Work {
    nodes: Vec<Node>,
    parent: Vec<u32>,
    root: u32,
}

impl Clone for Work {
    fn clone(&self) -> Self {
        Work { nodes: self.nodes.clone(), parent: self.parent.clone(), root: self.root }
    }

    /// Reuses the allocations (the best tree is copied often).
    fn clone_from(&mut self, source: &Self) {
        self.nodes.clone_from(&source.nodes);
        self.parent.clone_from(&source.parent);
        self.root = source.root;
    }
}

fn area(w: &Work, i: u32) -> f64 {
    w.nodes[i as usize].bounds.surface_area_f64()
}

impl Work {
    fn from_bvh(bvh: &Bvh) -> Work {
        Work { nodes: bvh.nodes.clone(), parent: bvh.parents(), root: 0 }
    }

    /// Σ of inner-node areas: the part of the SAH that insertion changes. Every node of the
    /// array is in the tree (removal reuses the two nodes it frees), so a pass in index order
    /// sees each inner node once.
    fn inner_area_sum(&self) -> f64 {
        self.nodes.iter().filter(|n| !n.is_leaf()).map(|n| n.bounds.surface_area_f64()).sum()
    }

    fn replace_child(&mut self, parent: u32, old: u32, new: u32) {
        if let NodeKind::Inner { left, right } = &mut self.nodes[parent as usize].kind {
            if *left == old {
                *left = new;
            } else {
                debug_assert_eq!(*right, old);
                *right = new;
            }
        }
    }

    /// Recomputes boxes from `i` up to the root.
    fn refit_up(&mut self, mut i: u32) {
        while i != NONE {
            if let Some([l, r]) = self.nodes[i as usize].children() {
                self.nodes[i as usize].bounds = self.nodes[l as usize].bounds.union(&self.nodes[r as usize].bounds);
            }
            i = self.parent[i as usize];
        }
    }

    /// The node beside which inserting `x` costs least (branch and bound, see module notes).
    fn best_sibling(&self, x: u32) -> u32 {
        let bx = self.nodes[x as usize].bounds;
        let ax = bx.surface_area_f64();
        let mut best = (f64::INFINITY, self.root);
        let mut queue = BinaryHeap::new();
        queue.push(Candidate { induced: 0.0, node: self.root });
        while let Some(Candidate { induced, node }) = queue.pop() {
            if induced + ax >= best.0 {
                break;
            }
            let nb = self.nodes[node as usize].bounds;
            let union_area = nb.union(&bx).surface_area_f64();
            let cost = induced + union_area;
            if cost < best.0 {
                best = (cost, node);
            }
            if let Some([l, r]) = self.nodes[node as usize].children() {
                let child_induced = cost - nb.surface_area_f64();
                if child_induced + ax < best.0 {
                    queue.push(Candidate { induced: child_induced, node: l });
                    queue.push(Candidate { induced: child_induced, node: r });
                }
            }
        }
        best.1
    }

    /// Makes `free` the parent of `sibling` and `x`, in `sibling`'s place.
    fn insert_beside(&mut self, x: u32, sibling: u32, free: u32) {
        let up = self.parent[sibling as usize];
        if up == NONE {
            self.root = free;
        } else {
            self.replace_child(up, sibling, free);
        }
        self.parent[free as usize] = up;
        self.parent[sibling as usize] = free;
        self.parent[x as usize] = free;
        let bounds = self.nodes[sibling as usize].bounds.union(&self.nodes[x as usize].bounds);
        self.nodes[free as usize] = Node::inner(bounds, sibling, x);
        self.refit_up(up);
    }

    /// Removes inner node `n` and its parent and reinserts n's children. No effect on the
    /// root or its children's parent-less cases that leave nothing to do.
    fn remove_and_reinsert(&mut self, n: u32) {
        let p = self.parent[n as usize];
        let Some([a, b]) = self.nodes[n as usize].children() else { return };
        if p == NONE {
            return;
        }
        let [pl, pr] = self.nodes[p as usize].children().expect("a parent is inner");
        let sibling = if pl == n { pr } else { pl };
        let g = self.parent[p as usize];
        if g == NONE {
            self.root = sibling;
        } else {
            self.replace_child(g, p, sibling);
        }
        self.parent[sibling as usize] = g;
        self.refit_up(g);
        let (first, second) = if area(self, a) >= area(self, b) { (a, b) } else { (b, a) };
        for (x, free) in [(first, n), (second, p)] {
            self.parent[x as usize] = NONE;
            let s = self.best_sibling(x);
            self.insert_beside(x, s, free);
        }
    }

    /// Combined inefficiency of an inner node.
    fn inefficiency(&self, i: u32) -> f64 {
        let [l, r] = self.nodes[i as usize].children().expect("inner");
        let a = area(self, i);
        if a <= 0.0 {
            return 0.0;
        }
        let (al, ar) = (area(self, l), area(self, r));
        a * a * a / ((al + ar).max(1e-6 * a) * al.min(ar).max(1e-6 * a))
    }

    /// Back to a `Bvh` node array: the root moved to index 0, then depth-first order.
    fn into_bvh(mut self, template: &Bvh) -> Bvh {
        if self.root != 0 {
            let r = self.root;
            let z_parent = self.parent[0];
            self.nodes.swap(0, r as usize);
            // links to the old node 0 now point to its new index r
            if z_parent == r {
                self.replace_child(0, 0, r);
            } else {
                self.replace_child(z_parent, 0, r);
            }
        }
        let mut bvh = Bvh { nodes: self.nodes, refs: template.refs.clone(), info: template.info.clone() };
        bvh.reorder_depth_first();
        bvh
    }
}

#[derive(PartialEq)]
struct Candidate {
    induced: f64,
    node: u32,
}

impl Eq for Candidate {}

impl Ord for Candidate {
    /// Max-heap order reversed: the smallest induced cost first, ties by node index.
    fn cmp(&self, other: &Self) -> Ordering {
        other.induced.total_cmp(&self.induced).then_with(|| other.node.cmp(&self.node))
    }
}

impl PartialOrd for Candidate {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

/// Bittner's optimisation of `bvh` (topology only; leaves untouched). Returns the best tree
/// found (by SAH before any collapse) and the number of iterations made.
pub fn optimize_by_insertion(
    bvh: &Bvh,
    batch_fraction: f64,
    round_robin_every: u32,
    patience: u32,
    max_iterations: u32,
) -> (Bvh, u32) {
    let mut work = Work::from_bvh(bvh);
    let inner_count = bvh.inner_count();
    if inner_count < 3 {
        return (bvh.clone(), 0);
    }
    let batch = ((batch_fraction * inner_count as f64).ceil() as usize).clamp(1, inner_count);
    let mut best = (work.inner_area_sum(), work.clone());
    let mut since_best = 0;
    let mut iterations = 0;
    let mut ranked: Vec<(f64, u32)> = Vec::with_capacity(inner_count);
    let mut cursor = 0usize;
    while iterations < max_iterations && since_best < patience {
        iterations += 1;
        let round_robin = round_robin_every > 0 && iterations % round_robin_every == 0;
        ranked.clear();
        let w = &work;
        // in index order whatever the thread count; a round-robin window needs no ranking
        ranked.par_extend(
            (0..w.nodes.len() as u32)
                .into_par_iter()
                .filter(|&i| i != w.root && !w.nodes[i as usize].is_leaf())
                .map(|i| (if round_robin { 0.0 } else { w.inefficiency(i) }, i)),
        );
        let take = batch.min(ranked.len());
        if take == 0 {
            break;
        }
        if round_robin {
            // a window of the inner nodes in index order, moving on each time
            let start = cursor % ranked.len();
            cursor = start + take;
            ranked.rotate_left(start);
        } else {
            let by_worst = |a: &(f64, u32), b: &(f64, u32)| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1));
            if take < ranked.len() {
                ranked.select_nth_unstable_by(take - 1, by_worst);
            }
            ranked[..take].sort_unstable_by(by_worst);
        }
        for &(_, node) in &ranked[..take] {
            work.remove_and_reinsert(node);
        }
        let cost = work.inner_area_sum();
        if cost < best.0 {
            best.0 = cost;
            best.1.clone_from(&work);
            since_best = 0;
        } else {
            since_best += 1;
        }
    }
    (best.1.into_bvh(bvh), iterations)
}

/// The `bittner` builder.
pub type Bittner = ParamBuilder<BittnerParams>;

impl BuilderParams for BittnerParams {
    const NAME: &'static str = "bittner";

    fn build_checked(&self, scene: &Scene) -> Result<Bvh, BuildError> {
        let p = self;
        let start = Lbvh::new(p.lbvh.clone()).build(scene)?;
        let collapse = LeafCollapse::capped(p.c_inn, p.c_tri, p.max_leaf_size);
        Ok(optimise_from_start(scene, Self::NAME, self.to_json(), start, collapse, |start| {
            optimize_by_insertion(start, p.batch_fraction, p.round_robin_every, p.patience, p.max_iterations).0
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::optimize::leaf_collapse::sah_sum;
    use bvhq_core::{Aabb, BuildInfo, Reference};

    /// A poor tree: references in random order, split in halves (so siblings are far apart).
    fn shuffled_tree(n: usize, seed: u64) -> (Scene, Bvh) {
        let scene = bvhq_core::testing::random_soup(n, 0.05, seed);
        let mut order: Vec<u32> = (0..n as u32).collect();
        let mut rng = bvhq_core::rng::Rng::new(seed);
        for i in (1..n).rev() {
            order.swap(i, rng.below(i as u64 + 1) as usize);
        }
        let refs: Vec<Reference> =
            order.iter().map(|&t| Reference { tri: t, bounds: scene.triangle_bounds(t as usize) }).collect();
        let mut nodes = vec![Node::leaf(Aabb::EMPTY, 0, n as u32)];
        let mut stack = vec![0usize];
        while let Some(i) = stack.pop() {
            let NodeKind::Leaf { first, count } = nodes[i].kind else { unreachable!() };
            if count > 1 {
                let k = count / 2;
                let l = nodes.len();
                nodes.push(Node::leaf(Aabb::EMPTY, first, k));
                nodes.push(Node::leaf(Aabb::EMPTY, first + k, count - k));
                nodes[i] = Node::inner(Aabb::EMPTY, l as u32, l as u32 + 1);
                stack.extend([l, l + 1]);
            }
        }
        let mut bvh = Bvh { nodes, refs, info: BuildInfo::manual(&scene) };
        bvh.refit();
        (scene, bvh)
    }

    /// Exhaustive best sibling: the cost of inserting x beside every node.
    fn brute_best_cost(w: &Work, x: u32) -> f64 {
        let bx = w.nodes[x as usize].bounds;
        let mut best = f64::INFINITY;
        let mut stack = vec![(w.root, 0.0f64)];
        while let Some((i, induced)) = stack.pop() {
            let nb = w.nodes[i as usize].bounds;
            let cost = induced + nb.union(&bx).surface_area_f64();
            best = best.min(cost);
            if let Some([l, r]) = w.nodes[i as usize].children() {
                let next = cost - nb.surface_area_f64();
                stack.extend([(l, next), (r, next)]);
            }
        }
        best
    }

    #[test]
    fn branch_and_bound_finds_the_cheapest_position() {
        for seed in 0..10 {
            let (_, bvh) = shuffled_tree(60, seed);
            let mut w = Work::from_bvh(&bvh);
            // detach a leaf by removing its parent's subtree root relation: use a removal
            let leaf = (0..w.nodes.len() as u32).find(|&i| w.nodes[i as usize].is_leaf() && i > 10).unwrap();
            let p = w.parent[leaf as usize];
            let [a, b] = w.nodes[p as usize].children().unwrap();
            let sibling = if a == leaf { b } else { a };
            let g = w.parent[p as usize];
            w.replace_child(g, p, sibling);
            w.parent[sibling as usize] = g;
            w.refit_up(g);
            let s = w.best_sibling(leaf);
            let bx = w.nodes[leaf as usize].bounds;
            // cost of the chosen position, recomputed along its ancestors
            let mut cost = w.nodes[s as usize].bounds.union(&bx).surface_area_f64();
            let mut up = w.parent[s as usize];
            while up != NONE {
                let nb = w.nodes[up as usize].bounds;
                cost += nb.union(&bx).surface_area_f64() - nb.surface_area_f64();
                up = w.parent[up as usize];
            }
            let brute = brute_best_cost(&w, leaf);
            assert!((cost - brute).abs() <= 1e-9 * brute, "seed {seed}: {cost} vs {brute}");
        }
    }

    #[test]
    fn insertion_improves_a_poor_tree_and_keeps_it_valid() {
        for seed in 0..4 {
            let (scene, bvh) = shuffled_tree(300, seed);
            let (out, iterations) = optimize_by_insertion(&bvh, 0.05, 2, 3, 50);
            out.validate(&scene).unwrap();
            assert!(iterations >= 1);
            assert!(sah_sum(&out, 1.2, 1.0) < 0.8 * sah_sum(&bvh, 1.2, 1.0));
            let (again, _) = optimize_by_insertion(&bvh, 0.05, 2, 3, 50);
            assert_eq!(again.nodes, out.nodes);
        }
    }

    /// The area sum in index order (used every iteration) presumes that removal and
    /// reinsertion keep every node of the array in the tree: check it against a walk from the
    /// root after many moves, and that the tree stays valid.
    #[test]
    fn reinsertion_keeps_every_node_in_the_tree() {
        for seed in 0..4 {
            let (scene, bvh) = shuffled_tree(200, seed);
            let mut w = Work::from_bvh(&bvh);
            let inner: Vec<u32> = (1..w.nodes.len() as u32).filter(|&i| !w.nodes[i as usize].is_leaf()).collect();
            for &n in inner.iter().cycle().take(3 * inner.len()) {
                w.remove_and_reinsert(n);
            }
            let mut reached = 0;
            let mut walked = 0.0;
            let mut stack = vec![w.root];
            while let Some(i) = stack.pop() {
                reached += 1;
                if let Some([l, r]) = w.nodes[i as usize].children() {
                    walked += area(&w, i);
                    stack.extend([l, r]);
                }
            }
            assert_eq!(reached, w.nodes.len(), "seed {seed}: a node fell out of the tree");
            assert!((w.inner_area_sum() - walked).abs() <= 1e-9 * walked, "seed {seed}");
            w.into_bvh(&bvh).validate(&scene).unwrap();
        }
    }

    #[test]
    fn the_result_does_not_depend_on_the_thread_count() {
        let (_, bvh) = shuffled_tree(1000, 9);
        let (reference, _) = optimize_by_insertion(&bvh, 0.05, 2, 5, 20);
        for threads in [1, 2, 3] {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            let (out, _) = pool.install(|| optimize_by_insertion(&bvh, 0.05, 2, 5, 20));
            assert_eq!(out.nodes, reference.nodes, "{threads} threads");
        }
    }

    #[test]
    fn params_are_range_checked() {
        assert!(BittnerParams::default().check("bittner").is_ok());
        for p in [
            BittnerParams { batch_fraction: 0.0, ..Default::default() },
            BittnerParams { batch_fraction: 1.5, ..Default::default() },
            BittnerParams { patience: 0, ..Default::default() },
            BittnerParams { max_iterations: 0, ..Default::default() },
            BittnerParams { c_tri: -1.0, ..Default::default() },
        ] {
            assert!(p.check("bittner").is_err(), "{p:?}");
        }
    }
}
