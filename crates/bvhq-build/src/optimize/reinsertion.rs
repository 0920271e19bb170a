//! Parallel reinsertion: Meister & Bittner, *Parallel Reinsertion for Bounding Volume
//! Hierarchy Optimization* (Eurographics 2018), as a builder started from PLOC or LBVH.
//!
//! Each iteration takes the `batch_ratio` · (node count) nodes of largest area (ties by index)
//! as candidates and finds, in parallel, each one's best new position: the search climbs the
//! ancestors, tracking how much the ancestors shrink when the node leaves, and descends into
//! each ancestor's other child with branch and bound on the area the node's parent would gain
//! (the paper's search; as in madmann91/bvh and obvhs). Moves are then taken in decreasing
//! order of estimated gain; a move whose nodes (the node, its sibling and parent, the chosen
//! destination and its parent) were touched by an earlier move of the iteration is skipped (the paper's
//! conflict locks). Each move is applied and its exact change of the inner-node area sum is
//! recomputed in f64 on the current tree; a move that does not strictly lower it is undone, so
//! the SAH of the one-triangle-per-leaf tree never rises. Iterations stop after
//! `max_iterations` or when one lowers the inner-node area sum by less than `min_improvement`
//! (relative).
//! Finally the SAH leaf collapse; if the collapsed result is costlier than the collapsed start
//! tree, the start tree is returned and `BuildInfo::kept_start_tree` says so
//! (`optimize::optimise_from_start`).
//!
//! The search is parallel (rayon); moves are applied in one fixed order, so the result does
//! not depend on the thread count. Defaults: every node a candidate (`batch_ratio = 1`, as in
//! the paper; madmann91/bvh and obvhs take the 5% largest); C_inn = 1.2, C_tri = 1.0, no
//! leaf-size cap. The paper does not fix the start tree, the iteration count or the stopping
//! threshold; our choices are `start = ploc` (radius 14), `max_iterations = 16` and
//! `min_improvement = 1e-3`.

use crate::builders::agglo::check_collapse_params;
use crate::builders::lbvh::{lbvh_from_refs, LbvhParams};
use crate::builders::ploc::{check_search_radius, ploc_tree};
use crate::common::triangle_references;
use crate::optimize::{optimise_from_start, LeafCollapse};
use crate::params::{invalid, BuildError, Params};
use crate::{BuilderParams, ParamBuilder};
use bvhq_core::{Bvh, Node, NodeKind, Scene};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

const NONE: u32 = u32::MAX;

/// The tree the optimiser starts from (one triangle per leaf).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StartTree {
    /// The `ploc` builder's tree, before its leaf collapse.
    Ploc,
    /// The `lbvh` builder's tree.
    Lbvh,
}

/// Parameters of the `reinsertion` builder (Meister & Bittner 2018): the parallel reinsertion
/// optimiser, then the SAH leaf collapse.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReinsertionParams {
    /// The start tree: "ploc" or "lbvh" (with its default parameters, 30-bit codes for LBVH).
    pub start: StartTree,
    /// PLOC's search radius when `start = ploc`.
    pub search_radius: u32,
    /// Fraction of the nodes (those of largest area) that are candidates per iteration.
    pub batch_ratio: f64,
    /// Upper limit on iterations.
    pub max_iterations: u32,
    /// Stop when an iteration lowers the inner-node area sum by less than this fraction.
    pub min_improvement: f64,
    /// Cost of an inner node in the leaf collapse.
    pub c_inn: f64,
    /// Cost of a triangle test in the leaf collapse.
    pub c_tri: f64,
    /// Largest leaf the collapse may make; 0 = no cap, 1 = no collapse.
    pub max_leaf_size: u32,
}

impl Default for ReinsertionParams {
    fn default() -> Self {
        ReinsertionParams {
            start: StartTree::Ploc,
            search_radius: 14,
            batch_ratio: 1.0,
            max_iterations: 16,
            min_improvement: 1e-3,
            c_inn: bvhq_core::C_INN,
            c_tri: bvhq_core::C_TRI,
            max_leaf_size: 0,
        }
    }
}

impl Params for ReinsertionParams {
    fn check(&self, builder: &str) -> Result<(), BuildError> {
        check_search_radius(builder, self.search_radius)?;
        if !(self.batch_ratio > 0.0 && self.batch_ratio <= 1.0) {
            return Err(invalid(builder, "batch_ratio", self.batch_ratio, "must be in (0, 1]"));
        }
        if self.max_iterations > 10_000 {
            return Err(invalid(builder, "max_iterations", self.max_iterations, "must be in 0..=10000"));
        }
        if !(self.min_improvement >= 0.0 && self.min_improvement < 1.0) {
            return Err(invalid(builder, "min_improvement", self.min_improvement, "must be in [0, 1)"));
        }
        check_collapse_params(builder, self.c_inn, self.c_tri, self.max_leaf_size)
    }
}

/// The `reinsertion` builder.
pub type Reinsertion = ParamBuilder<ReinsertionParams>;

impl BuilderParams for ReinsertionParams {
    const NAME: &'static str = "reinsertion";

    fn build_checked(&self, scene: &Scene) -> Result<Bvh, BuildError> {
        let p = self;
        let start = match p.start {
            StartTree::Ploc => ploc_tree(scene, p.search_radius, Self::NAME, self.to_json()),
            StartTree::Lbvh => {
                let refs = triangle_references(scene);
                lbvh_from_refs(scene, refs, &LbvhParams::default(), Self::NAME, self.to_json(), false)
            }
        };
        // As in the bottom-up builders: 0 = no cap, 1 = one triangle per leaf (no collapse).
        let collapse = LeafCollapse {
            keep_one_per_leaf: p.max_leaf_size == 1,
            ..LeafCollapse::capped(p.c_inn, p.c_tri, p.max_leaf_size)
        };
        Ok(optimise_from_start(scene, Self::NAME, self.to_json(), start, collapse, |start| {
            reinsertion_optimize(start, p.batch_ratio, p.max_iterations, p.min_improvement)
        }))
    }
}

/// The tree being optimised: `bvh`'s nodes with parent links and a movable root.
struct Tree {
    nodes: Vec<Node>,
    parent: Vec<u32>,
    root: u32,
}

/// A node's earlier state, to undo a rejected move.
enum Saved {
    Node(u32, Node),
    Parent(u32, u32),
    Root(u32),
}

/// A proposed move: take `from` out (its sibling replaces its parent) and make the parent the
/// sibling of `to`, with the estimated decrease of the inner-node half-area sum.
#[derive(Clone, Copy, Debug)]
struct Move {
    from: u32,
    to: u32,
    gain: f32,
}

impl Tree {
    #[inline]
    fn children(&self, i: u32) -> Option<[u32; 2]> {
        self.nodes[i as usize].children()
    }

    #[inline]
    fn sibling(&self, i: u32) -> u32 {
        let [l, r] = self.children(self.parent[i as usize]).expect("a parent is an inner node");
        if l == i {
            r
        } else {
            l
        }
    }

    #[inline]
    fn area(&self, i: u32) -> f32 {
        self.nodes[i as usize].bounds.half_area()
    }

    /// The best position for `x` (Meister & Bittner's search): the node to become x's new
    /// sibling and the estimated decrease of the inner-node half-area sum (0: stay).
    fn best_move(&self, x: u32, stack: &mut Vec<(f32, u32)>) -> Move {
        let mut best = Move { from: x, to: NONE, gain: 0.0 };
        let parent = self.parent[x as usize];
        if parent == NONE {
            return best;
        }
        let own = self.nodes[x as usize].bounds;
        let own_area = own.half_area();
        // Decrease of the ancestors' areas when x leaves, for a target below the pivot.
        let mut area_decrease = self.area(parent);
        let mut sibling = self.sibling(x);
        let mut pivot = parent;
        let mut pivot_box = self.nodes[sibling as usize].bounds;
        loop {
            stack.clear();
            stack.push((area_decrease, sibling));
            while let Some((decrease, t)) = stack.pop() {
                if decrease - own_area <= best.gain {
                    continue;
                }
                let target = &self.nodes[t as usize];
                let gain = decrease - target.bounds.union(&own).half_area();
                if gain > best.gain {
                    best = Move { from: x, to: t, gain };
                }
                if let Some([l, r]) = target.children() {
                    // x inside t: t grows to t ∪ x
                    let child_decrease = gain + target.bounds.half_area();
                    stack.push((child_decrease, r));
                    stack.push((child_decrease, l));
                }
            }
            if pivot != parent {
                pivot_box = pivot_box.union(&self.nodes[sibling as usize].bounds);
                area_decrease += self.area(pivot) - pivot_box.half_area();
            }
            if pivot == self.root {
                break;
            }
            sibling = self.sibling(pivot);
            pivot = self.parent[pivot as usize];
        }
        if best.to == self.sibling(x) {
            best.to = NONE;
            best.gain = 0.0;
        }
        best
    }

    /// True when `a` is `b` or one of its ancestors.
    fn is_ancestor_or_self(&self, a: u32, b: u32) -> bool {
        let mut i = b;
        while i != NONE {
            if i == a {
                return true;
            }
            i = self.parent[i as usize];
        }
        false
    }

    fn set_node(&mut self, i: u32, node: Node, journal: &mut Vec<Saved>) {
        journal.push(Saved::Node(i, self.nodes[i as usize]));
        self.nodes[i as usize] = node;
    }

    fn set_parent(&mut self, i: u32, p: u32, journal: &mut Vec<Saved>) {
        journal.push(Saved::Parent(i, self.parent[i as usize]));
        self.parent[i as usize] = p;
    }

    fn replace_child(&mut self, p: u32, old: u32, new: u32, journal: &mut Vec<Saved>) {
        let mut node = self.nodes[p as usize];
        if let NodeKind::Inner { left, right } = &mut node.kind {
            if *left == old {
                *left = new;
            } else {
                debug_assert_eq!(*right, old);
                *right = new;
            }
        }
        self.set_node(p, node, journal);
    }

    /// Refits `i` and its ancestors; returns the change of their area sum (f64).
    fn refit_up(&mut self, mut i: u32, journal: &mut Vec<Saved>) -> f64 {
        let mut change = 0.0;
        while i != NONE {
            let node = self.nodes[i as usize];
            if let Some([l, r]) = node.children() {
                let bounds = self.nodes[l as usize].bounds.union(&self.nodes[r as usize].bounds);
                change += bounds.surface_area_f64() - node.bounds.surface_area_f64();
                self.set_node(i, Node { bounds, kind: node.kind }, journal);
            }
            i = self.parent[i as usize];
        }
        change
    }

    /// Applies `m` if it is still a valid move and strictly lowers the inner-node area sum
    /// (by more than `tolerance`); returns the change of the area sum (0 when not applied).
    fn try_move(&mut self, m: Move, tolerance: f64, journal: &mut Vec<Saved>) -> f64 {
        let (x, t) = (m.from, m.to);
        let p = self.parent[x as usize];
        if p == NONE || t == self.root || t == p || self.is_ancestor_or_self(t, x) || self.is_ancestor_or_self(x, t) {
            return 0.0;
        }
        let s = self.sibling(x);
        if t == s {
            return 0.0;
        }
        journal.clear();
        journal.push(Saved::Root(self.root));
        let g = self.parent[p as usize];
        let tp = self.parent[t as usize];
        // take p out: s replaces it
        if g == NONE {
            self.root = s;
        } else {
            self.replace_child(g, p, s, journal);
        }
        self.set_parent(s, g, journal);
        // p becomes the parent of t and x, in t's place
        self.replace_child(tp, t, p, journal);
        let p_node = Node::inner(self.nodes[p as usize].bounds, t, x);
        self.set_node(p, p_node, journal);
        self.set_parent(p, tp, journal);
        self.set_parent(t, p, journal);
        self.set_parent(x, p, journal);
        let mut change = self.refit_up(p, journal);
        if g != NONE {
            change += self.refit_up(g, journal);
        }
        if change < -tolerance {
            return change;
        }
        for saved in journal.drain(..).rev() {
            match saved {
                Saved::Node(i, node) => self.nodes[i as usize] = node,
                Saved::Parent(i, q) => self.parent[i as usize] = q,
                Saved::Root(r) => self.root = r,
            }
        }
        0.0
    }

    /// Back to a `Bvh` with the root at node 0, in depth-first order.
    fn into_bvh(mut self, template: &Bvh) -> Bvh {
        if self.root != 0 {
            // swap the root into slot 0 and relink the node that was there
            let r = self.root;
            let zero_parent = self.parent[0];
            self.nodes.swap(0, r as usize);
            if zero_parent != NONE {
                let pp = if zero_parent == r { 0 } else { zero_parent };
                if let NodeKind::Inner { left, right } = &mut self.nodes[pp as usize].kind {
                    if *left == 0 {
                        *left = r;
                    } else if *right == 0 {
                        *right = r;
                    }
                }
            }
            // children that pointed at slot 0 (none: 0 was not the root's child unless
            // zero_parent == r, handled above) or at r (none: r was the root)
        }
        let mut bvh = Bvh { nodes: self.nodes, refs: template.refs.clone(), info: template.info.clone() };
        bvh.reorder_depth_first();
        bvh
    }
}

/// Runs the parallel reinsertion optimiser on `bvh` (any binary tree; leaves are kept as they
/// are) and returns the optimised tree, in depth-first order.
pub fn reinsertion_optimize(bvh: &Bvh, batch_ratio: f64, max_iterations: u32, min_improvement: f64) -> Bvh {
    let mut tree = Tree { nodes: bvh.nodes.clone(), parent: bvh.parents(), root: 0 };
    let node_count = tree.nodes.len();
    if node_count < 5 {
        return tree.into_bvh(bvh);
    }
    let root_area = bvh.root().bounds.surface_area_f64();
    let tolerance = 1e-12 * root_area;
    let batch = ((node_count as f64 * batch_ratio).ceil() as usize).clamp(1, node_count - 1);
    let mut inner_area: f64 = tree.nodes.par_iter().filter(|n| !n.is_leaf()).map(|n| n.bounds.surface_area_f64()).sum();
    let mut touched = vec![0u32; node_count];
    let mut journal: Vec<Saved> = Vec::new();
    for iteration in 1..=max_iterations {
        // candidates: the non-root nodes of largest area (ties by index)
        let mut candidates: Vec<(f32, u32)> =
            (0..node_count as u32).into_par_iter().filter(|&i| i != tree.root).map(|i| (tree.area(i), i)).collect();
        let by_area = |a: &(f32, u32), b: &(f32, u32)| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1));
        if batch < candidates.len() {
            candidates.select_nth_unstable_by(batch - 1, by_area);
            candidates.truncate(batch);
        }
        let tree_ref = &tree;
        let mut moves: Vec<Move> = candidates
            .par_iter()
            .map_init(Vec::new, |stack, &(_, x)| tree_ref.best_move(x, stack))
            .filter(|m| m.to != NONE && m.gain > 0.0)
            .collect();
        moves.par_sort_unstable_by(|a, b| b.gain.total_cmp(&a.gain).then(a.from.cmp(&b.from)).then(a.to.cmp(&b.to)));
        let mut change = 0.0;
        for m in moves {
            let (x, t) = (m.from, m.to);
            let px = tree.parent[x as usize];
            let pt = tree.parent[t as usize];
            if px == NONE || pt == NONE {
                continue;
            }
            let locks = [x, t, tree.sibling(x), px, pt];
            if locks.iter().any(|&k| touched[k as usize] == iteration) {
                continue;
            }
            let c = tree.try_move(m, tolerance, &mut journal);
            if c < 0.0 {
                change += c;
                for k in locks {
                    touched[k as usize] = iteration;
                }
            }
        }
        let before = inner_area;
        inner_area += change;
        if -change < min_improvement * before {
            break;
        }
    }
    tree.into_bvh(bvh)
}

/// Surface-area sum of the inner nodes (the quantity the optimiser lowers), for tests.
pub fn inner_area_sum(bvh: &Bvh) -> f64 {
    bvh.nodes.iter().filter(|n| !n.is_leaf()).map(|n| n.bounds.surface_area_f64()).sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use bvhq_core::testing::random_soup;

    fn lbvh_tree(n: usize, seed: u64) -> (Scene, Bvh) {
        let scene = random_soup(n, 0.2, seed);
        let refs = triangle_references(&scene);
        let bvh = lbvh_from_refs(&scene, refs, &LbvhParams::default(), "lbvh", serde_json::json!({}), false);
        (scene, bvh)
    }

    #[test]
    fn search_finds_the_best_move_by_brute_force() {
        for seed in 0..6 {
            let (_, bvh) = lbvh_tree(12 + 5 * seed as usize, seed);
            let mut tree = Tree { nodes: bvh.nodes.clone(), parent: bvh.parents(), root: 0 };
            let mut journal = Vec::new();
            let mut stack = Vec::new();
            for x in 1..tree.nodes.len() as u32 {
                let found = tree.best_move(x, &mut stack);
                // brute force: the exact change of every move, applied and undone
                let mut best = 0.0f64;
                for t in 0..tree.nodes.len() as u32 {
                    let before: f64 = tree.nodes.iter().map(|n| n.bounds.surface_area_f64()).sum();
                    let snapshot = (tree.nodes.clone(), tree.parent.clone(), tree.root);
                    let change = tree.try_move(Move { from: x, to: t, gain: 1.0 }, -f64::INFINITY, &mut journal);
                    if change != 0.0 || tree.nodes != snapshot.0 {
                        let after: f64 = tree.nodes.iter().map(|n| n.bounds.surface_area_f64()).sum();
                        assert!((after - before - change).abs() < 1e-9 * before, "change is exact");
                        best = best.max(-(after - before) / 2.0);
                    }
                    (tree.nodes, tree.parent, tree.root) = snapshot;
                }
                let scale = tree.nodes[0].bounds.half_area() as f64;
                assert!(
                    (found.gain as f64 - best).abs() <= 1e-4 * scale,
                    "seed {seed} node {x}: search {} vs brute force {best}",
                    found.gain
                );
            }
        }
    }

    #[test]
    fn moving_a_child_of_the_root_changes_the_root_and_stays_valid() {
        for seed in 0..4 {
            let (scene, bvh) = lbvh_tree(20, seed);
            let mut tree = Tree { nodes: bvh.nodes.clone(), parent: bvh.parents(), root: 0 };
            let [x, s] = tree.children(0).unwrap();
            // a target deep inside the sibling's subtree
            let mut t = s;
            while let Some([l, _]) = tree.children(t) {
                t = l;
            }
            let mut journal = Vec::new();
            tree.try_move(Move { from: x, to: t, gain: 1.0 }, -f64::INFINITY, &mut journal);
            assert_eq!(tree.root, s, "the sibling replaced the old root");
            let moved = tree.into_bvh(&bvh);
            moved.validate(&scene).unwrap();
            assert_eq!(moved.nodes[0].bounds, bvh.nodes[0].bounds);
        }
    }
}
