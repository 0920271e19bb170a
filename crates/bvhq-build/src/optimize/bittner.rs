//! Insertion-based optimisation: Bittner, Hapala & Havran, *Fast Insertion-Based Optimization
//! of Bounding Volume Hierarchies* (CGF 2013). Started from LBVH, ended with the SAH leaf
//! collapse. Defaults: batch 1% of the inner nodes per iteration, every 2nd batch round-robin,
//! stop after 50 iterations without a new best SAH (or 1000 iterations), C_inn = 1.2,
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
//! give the count, so we chose one as follows). A batch is 1% of the nodes and one iteration
//! moves the cost by up to ~1% either way, so a new best is a rare event long before convergence: the best
//! tree of zoo:scanned:100000:1 keeps improving for thousands of iterations (SAH 49.59 after
//! stopping at patience 10, 47.03 at 30, 45.83 at 300 with 3000 iterations; sweep SAH 45.58).
//! `patience = 50` (half the inner nodes reinserted without a new best) is our choice. The cost
//! has plateaus: on the Stanford dragon the best stands still for 30–40 iterations after about
//! 240, so patience 30 stopped there in one run (SAH 57.68 after 272 iterations) and went past
//! it in another whose searches broke cost ties differently (56.80 after 602); patience 50 gives
//! 56.81 after 658 (paper: 57.26, BBVH 56.74). zoo:scanned:100000:1 gives 46.87 (patience 30:
//! 47.03), zoo:atrium:100000:1 51.96 (runs to the cap either way). Selection by M alone
//! stalls: zoo:scanned:100000:1 with `round_robin_every = 0` ends at 50.59 (patience 10) and
//! 50.34 (patience 50).
//!
//! Speed. The removals and reinsertions are sequential (each search sees the tree the previous
//! one left); what is not: the pass that ranks the nodes (parallel, every iteration that selects
//! by M). The cost is kept up to date through the steps' box writes, in fixed point (`Work`), so
//! it is the same for any thread count and needs no pass. Refits stop at the first box that
//! does not change, the best tree is kept by copying only the slots written since it was last
//! copied, the ranking reads the areas from an array kept with the boxes and keeps only the
//! keys below a bound that holds a batch (`Tree::worst`), and the search queues
//! inner nodes whose two children it evaluates together (so leaves are never queued), keyed by
//! single integers. Reinserting a group's children in parallel against a tree missing the
//! group's other subtrees degrades the tree instead (docs/performance.md).

use crate::builders::lbvh::LbvhParams;
use crate::optimize::treelet::check_costs;
use crate::optimize::{optimise_lbvh, LeafCollapse};
use crate::params::{invalid, BuildError, Params};
use crate::{BuilderParams, ParamBuilder};
use bvhq_core::{Aabb, Bvh, Node, NodeKind, Scene, C_INN, C_TRI};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::cmp::Reverse;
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
            patience: 50,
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

/// Nodes per parallel task of the ranking pass.
const RANK_CHUNK: usize = 8192;

/// How many nodes ahead the ranking pass prefetches the children it will read.
const PREFETCH_AHEAD: usize = 16;

/// A tree: nodes with parent links and a root that may move.
#[derive(Clone)]
struct Tree {
    nodes: Vec<Node>,
    parent: Vec<u32>,
    root: u32,
}

/// The tree under edit, with the slots written since the best tree seen was last brought up to
/// date (the best tree is kept by copying only those, not the whole array, at every new best),
/// and the cost the optimisation lowers: Σ of inner-node areas, kept up to date through the
/// box writes of each step. Areas are summed in fixed point, each rounded to a multiple of
/// A_root / 2^50, so that the sum kept up to date equals a fresh one exactly, in any order
/// (and is the same for any thread count) without a pass over the nodes per iteration.
struct Work {
    tree: Tree,
    dirty: Vec<u32>,
    is_dirty: Vec<bool>,
    area_scale: f64,
    area_sum: u128,
    /// Every node's area (the ranking reads these instead of the children's 36-byte nodes).
    areas: Vec<f64>,
}

fn area(t: &Tree, i: u32) -> f64 {
    t.nodes[i as usize].bounds.surface_area_f64()
}

impl Tree {
    fn from_bvh(bvh: &Bvh) -> Tree {
        Tree { nodes: bvh.nodes.clone(), parent: bvh.parents(), root: 0 }
    }

    /// The node beside which inserting `x` costs least (branch and bound, see module notes).
    /// `queue` is scratch space.
    ///
    /// The queue holds inner nodes whose children are still to be evaluated, keyed by the
    /// children's induced cost; popping one evaluates both children at once (their boxes were
    /// prefetched when the node was queued), and only inner children that can still beat the
    /// best are queued. Nodes are evaluated in the order of the classic queue of single nodes
    /// keyed by their own induced cost (a node's two children share that key), and the search
    /// stops at the same point, so the result is the same but where two positions' costs are
    /// exactly equal; leaves, half the nodes, never enter the queue.
    fn best_sibling(&self, x: u32, queue: &mut SearchQueue) -> u32 {
        let bx = self.nodes[x as usize].bounds;
        let ax = bx.surface_area_f64();
        let root = &self.nodes[self.root as usize];
        let root_cost = root.bounds.union(&bx).surface_area_f64();
        let mut best = (root_cost, self.root);
        queue.clear();
        // the root's children, if they can beat it (as every node's below; the condition also
        // keeps out the NaN of an area that overflowed, ∞ − ∞)
        let root_children = root_cost - root.bounds.surface_area_f64();
        if root.children().is_some() && root_children + ax < best.0 {
            queue.push(root_children, self.root);
        }
        while let Some((induced, node)) = queue.pop() {
            if induced + ax >= best.0 {
                break;
            }
            let [l, r] = self.nodes[node as usize].children().expect("queued nodes are inner");
            for c in [l, r] {
                let n = &self.nodes[c as usize];
                let cost = induced + n.bounds.union(&bx).surface_area_f64();
                if cost < best.0 {
                    best = (cost, c);
                }
                if let Some([cl, cr]) = n.children() {
                    let child_induced = cost - n.bounds.surface_area_f64();
                    if child_induced + ax < best.0 {
                        // evaluated when popped, usually a few pops later
                        prefetch(&self.nodes[cl as usize]);
                        prefetch(&self.nodes[cr as usize]);
                        queue.push(child_induced, c);
                    }
                }
            }
        }
        best.1
    }

    /// Combined inefficiency of an inner node; `areas` are the nodes' areas. 0 where it is not
    /// a number (areas that overflowed: ∞ / ∞).
    fn inefficiency(&self, areas: &[f64], i: u32) -> f64 {
        let [l, r] = self.nodes[i as usize].children().expect("inner");
        let a = areas[i as usize];
        if a <= 0.0 {
            return 0.0;
        }
        let (al, ar) = (areas[l as usize], areas[r as usize]);
        let m = a * a * a / ((al + ar).max(1e-6 * a) * al.min(ar).max(1e-6 * a));
        if m.is_nan() {
            0.0
        } else {
            m
        }
    }

    /// One parallel pass over the nodes: fills `ranked` with every inner node but the root whose
    /// [`worst_first_key`] is at most `bound`, in index order, as those keys. Every node of the
    /// array is in the tree between iterations (removal reuses the slots it frees), so a pass in
    /// index order sees each inner node once.
    fn rank(&self, areas: &[f64], bound: u128, ranked: &mut Vec<u128>) {
        let parts: Vec<Vec<u128>> = self
            .nodes
            .par_chunks(RANK_CHUNK)
            .enumerate()
            .map(|(c, chunk)| {
                let mut part = Vec::new();
                for (k, node) in chunk.iter().enumerate() {
                    // the children of a node a few places ahead, read at random
                    if let Some([l, r]) = chunk.get(k + PREFETCH_AHEAD).and_then(|n| n.children()) {
                        prefetch(&areas[l as usize]);
                        prefetch(&areas[r as usize]);
                    }
                    let i = (c * RANK_CHUNK + k) as u32;
                    if !node.is_leaf() && i != self.root {
                        let key = worst_first_key(self.inefficiency(areas, i), i);
                        if key <= bound {
                            part.push(key);
                        }
                    }
                }
                part
            })
            .collect();
        ranked.clear();
        for part in parts {
            ranked.extend(part);
        }
    }

    /// The `take` (≥ 1, at most the inner nodes but the root) most inefficient inner nodes but
    /// the root into `out`, the worst first (ties: the lower index first); `ranked` is scratch
    /// space. The ranking pass keeps only the keys up to `bound`: while at least `take` keys
    /// pass it, the `take` smallest among them are those among all nodes. `bound` is the key of
    /// rank 2 · take in the last pass over all keys, made again whenever too few pass (0 at
    /// first: none pass). On the dragon, 3 of the first 50 passes are full ones.
    fn worst(&self, areas: &[f64], take: usize, bound: &mut u128, ranked: &mut Vec<u128>, out: &mut Vec<u32>) {
        if *bound > 0 {
            self.rank(areas, *bound, ranked);
        }
        if *bound == 0 || ranked.len() < take {
            self.rank(areas, u128::MAX, ranked);
            let wide = (2 * take).min(ranked.len());
            ranked.select_nth_unstable(wide - 1);
            *bound = ranked[wide - 1];
            ranked.truncate(wide);
        }
        if take < ranked.len() {
            ranked.select_nth_unstable(take - 1);
        }
        ranked[..take].sort_unstable();
        out.clear();
        out.extend(ranked[..take].iter().map(|&k| k as u32));
    }

    /// Back to a `Bvh` node array: the root moved to index 0, then depth-first order.
    fn into_bvh(mut self, template: &Bvh) -> Bvh {
        if self.root != 0 {
            let r = self.root;
            let z_parent = self.parent[0];
            self.nodes.swap(0, r as usize);
            // links to the old node 0 now point to its new index r
            let at = if z_parent == r { 0 } else { z_parent };
            if let NodeKind::Inner { left, right } = &mut self.nodes[at as usize].kind {
                if *left == 0 {
                    *left = r;
                } else {
                    *right = r;
                }
            }
        }
        let mut bvh = Bvh { nodes: self.nodes, refs: template.refs.clone(), info: template.info.clone() };
        bvh.reorder_depth_first();
        bvh
    }
}

impl Work {
    fn new(tree: Tree) -> Work {
        let n = tree.nodes.len();
        let root_area = area(&tree, tree.root);
        let area_scale = if root_area > 0.0 { (1u64 << 50) as f64 / root_area } else { 1.0 };
        let areas = tree.nodes.iter().map(|n| n.bounds.surface_area_f64()).collect();
        let mut w = Work { tree, dirty: Vec::new(), is_dirty: vec![false; n], area_scale, area_sum: 0, areas };
        w.area_sum = w.fresh_area_sum();
        w
    }

    /// An area in the fixed point of `area_sum`.
    fn fixed_area(&self, area: f64) -> u128 {
        (area * self.area_scale).round() as u128
    }

    /// Σ of the inner nodes' fixed-point areas, summed afresh.
    fn fresh_area_sum(&self) -> u128 {
        self.tree.nodes.iter().filter(|n| !n.is_leaf()).map(|n| self.fixed_area(n.bounds.surface_area_f64())).sum()
    }

    /// Writes a box of an inner node in the tree, keeping `area_sum` up to date.
    fn set_bounds(&mut self, i: u32, bounds: Aabb) {
        // the old area is `areas[i]`, kept with the box
        let new = bounds.surface_area_f64();
        self.area_sum += self.fixed_area(new);
        self.area_sum -= self.fixed_area(self.areas[i as usize]);
        self.tree.nodes[i as usize].bounds = bounds;
        self.areas[i as usize] = new;
    }

    fn touch(&mut self, i: u32) {
        if !self.is_dirty[i as usize] {
            self.is_dirty[i as usize] = true;
            self.dirty.push(i);
        }
    }

    fn set_parent(&mut self, i: u32, p: u32) {
        self.tree.parent[i as usize] = p;
        self.touch(i);
    }

    /// Brings `best` (equal to this tree when last synced) up to date with it.
    fn sync(&mut self, best: &mut Tree) {
        for &i in &self.dirty {
            best.nodes[i as usize] = self.tree.nodes[i as usize];
            best.parent[i as usize] = self.tree.parent[i as usize];
            self.is_dirty[i as usize] = false;
        }
        self.dirty.clear();
        best.root = self.tree.root;
    }

    fn replace_child(&mut self, parent: u32, old: u32, new: u32) {
        if let NodeKind::Inner { left, right } = &mut self.tree.nodes[parent as usize].kind {
            if *left == old {
                *left = new;
            } else {
                debug_assert_eq!(*right, old);
                *right = new;
            }
        }
        self.touch(parent);
    }

    /// Recomputes boxes from `i` upwards, stopping at the first box that does not change (its
    /// ancestors, unions of the same boxes, do not change either).
    fn refit_up(&mut self, mut i: u32) {
        while i != NONE {
            let [l, r] = self.tree.nodes[i as usize].children().expect("a parent is inner");
            let bounds = self.tree.nodes[l as usize].bounds.union(&self.tree.nodes[r as usize].bounds);
            if bounds == self.tree.nodes[i as usize].bounds {
                break;
            }
            self.set_bounds(i, bounds);
            self.touch(i);
            i = self.tree.parent[i as usize];
        }
    }

    /// Hangs `new` where `old` hung below `up` (as the root when `up` is `NONE`).
    fn take_place(&mut self, up: u32, old: u32, new: u32) {
        if up == NONE {
            self.tree.root = new;
        } else {
            self.replace_child(up, old, new);
        }
        self.set_parent(new, up);
    }

    /// Makes `free` the parent of `sibling` and `x`, in `sibling`'s place.
    fn insert_beside(&mut self, x: u32, sibling: u32, free: u32) {
        let up = self.tree.parent[sibling as usize];
        self.take_place(up, sibling, free);
        self.set_parent(sibling, free);
        self.set_parent(x, free);
        let bounds = self.tree.nodes[sibling as usize].bounds.union(&self.tree.nodes[x as usize].bounds);
        // `free` was an inner node of the tree (N or P of the step), its area still counted
        self.set_bounds(free, bounds);
        self.tree.nodes[free as usize].kind = NodeKind::Inner { left: sibling, right: x };
        self.refit_up(up);
    }

    /// Removes inner node `n` and its parent (n's sibling takes the parent's place) and
    /// reinserts n's children, the larger first, each beside the node where it costs least,
    /// using the two freed slots. Nothing to do for the root. `queue` is scratch space.
    fn remove_and_reinsert(&mut self, n: u32, queue: &mut SearchQueue) {
        let p = self.tree.parent[n as usize];
        let Some([a, b]) = self.tree.nodes[n as usize].children() else { return };
        if p == NONE {
            return;
        }
        let [pl, pr] = self.tree.nodes[p as usize].children().expect("a parent is inner");
        let sibling = if pl == n { pr } else { pl };
        let g = self.tree.parent[p as usize];
        self.take_place(g, p, sibling);
        self.refit_up(g);
        let (first, second) = if self.areas[a as usize] >= self.areas[b as usize] { (a, b) } else { (b, a) };
        for (x, free) in [(first, n), (second, p)] {
            self.set_parent(x, NONE);
            let s = self.tree.best_sibling(x, queue);
            self.insert_beside(x, s, free);
        }
    }
}

/// A cache hint; no effect on results.
#[inline(always)]
fn prefetch<T>(p: *const T) {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{_mm_prefetch, _MM_HINT_T0};
        // SAFETY: a prefetch never faults and reads nothing the program sees.
        unsafe { _mm_prefetch::<_MM_HINT_T0>(p as *const i8) };
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = p;
}

/// The search's priority queue: the smallest induced cost first, ties to the smallest node
/// index. Induced costs are sums of area increases, never negative (nor −0, NaN or ∞), so
/// their f64 bit patterns order as the values do, and each entry is one `u128` key (the bits
/// above the node index): a key compare is two integer compares, where comparing (f64, u32)
/// pairs with `total_cmp` took most of the search's time. The smallest key pushed since the
/// last pop waits outside the heap (most searches pop next what they pushed last), so a pop
/// that returns it costs one compare. The order is strict (a node is queued at most once per
/// search), so the pops are those of any queue with that order.
#[derive(Default)]
struct SearchQueue {
    heap: BinaryHeap<Reverse<u128>>,
    held: Option<u128>,
}

impl SearchQueue {
    fn clear(&mut self) {
        self.heap.clear();
        self.held = None;
    }

    fn push(&mut self, induced: f64, node: u32) {
        debug_assert!(induced >= 0.0 && induced.is_finite() && induced.to_bits() >> 63 == 0, "{induced}");
        let key = (induced.to_bits() as u128) << 32 | node as u128;
        match self.held {
            None => self.held = Some(key),
            Some(h) => {
                self.heap.push(Reverse(h.max(key)));
                self.held = Some(h.min(key));
            }
        }
    }

    fn pop(&mut self) -> Option<(f64, u32)> {
        let key = match (self.held, self.heap.peek()) {
            (Some(h), Some(&Reverse(top))) if top < h => self.heap.pop().map(|Reverse(k)| k),
            (Some(h), _) => {
                self.held = None;
                Some(h)
            }
            (None, _) => self.heap.pop().map(|Reverse(k)| k),
        }?;
        Some((f64::from_bits((key >> 32) as u64), key as u32))
    }
}

/// Bittner's optimisation of `bvh` (topology only; leaves untouched). Returns the best tree found (by SAH before any collapse) and
/// the number of iterations made.
pub fn optimize_by_insertion(
    bvh: &Bvh,
    batch_fraction: f64,
    round_robin_every: u32,
    patience: u32,
    max_iterations: u32,
) -> (Bvh, u32) {
    let inner_count = bvh.inner_count();
    if inner_count < 3 {
        return (bvh.clone(), 0);
    }
    let mut work = Work::new(Tree::from_bvh(bvh));
    let mut best = work.tree.clone();
    let batch = ((batch_fraction * inner_count as f64).ceil() as usize).clamp(1, inner_count);
    // inner slots stay inner and leaves stay leaves (removal reuses the slots it frees)
    let inner: Vec<u32> = (0..bvh.nodes.len() as u32).filter(|&i| !bvh.nodes[i as usize].is_leaf()).collect();
    let mut best_cost = u128::MAX;
    let mut since_best = 0;
    let mut iterations = 0;
    let mut ranked: Vec<u128> = Vec::with_capacity(inner_count);
    let mut nodes: Vec<u32> = Vec::with_capacity(batch);
    let mut queue = SearchQueue::default();
    let mut cursor = 0usize;
    // the keys the ranking pass keeps (`Tree::worst`)
    let mut bound = 0u128;
    loop {
        let round_robin = round_robin_every > 0 && (iterations + 1) % round_robin_every == 0;
        let cost = work.area_sum;
        if cost < best_cost {
            best_cost = cost;
            work.sync(&mut best);
            since_best = 0;
        } else {
            since_best += 1;
        }
        if iterations >= max_iterations || since_best >= patience {
            break;
        }
        iterations += 1;
        // the inner nodes but the root
        let candidates = inner_count - 1;
        let take = batch.min(candidates);
        if round_robin {
            // a window of the inner nodes but the root in index order, moving on each time
            let start = cursor % candidates;
            cursor = start + take;
            round_robin_window(&inner, work.tree.root, start, take, &mut nodes);
        } else {
            work.tree.worst(&work.areas, take, &mut bound, &mut ranked, &mut nodes);
        }
        for &node in &nodes {
            work.remove_and_reinsert(node, &mut queue);
        }
    }
    (best.into_bvh(bvh), iterations)
}

/// The `take` inner nodes from place `start` on (cyclically) of the list of inner slots `inner`
/// (sorted) without `root`, into `out`.
fn round_robin_window(inner: &[u32], root: u32, start: usize, take: usize, out: &mut Vec<u32>) {
    let r = inner.binary_search(&root).expect("the root is an inner slot");
    let len = inner.len() - 1;
    out.clear();
    out.extend((start..start + take).map(|j| {
        let j = j % len;
        inner[j + usize::from(j >= r)]
    }));
}

/// The ranking key of node `i` with inefficiency `m` (≥ 0, possibly ∞): keys in increasing order
/// are the nodes by decreasing `m`, then increasing index. (The complement of a non-negative
/// f64's bits orders as its value, reversed; one integer compare, not a `total_cmp` and an
/// index compare, in the selection.)
fn worst_first_key(m: f64, i: u32) -> u128 {
    debug_assert!(m >= 0.0 && m.to_bits() >> 63 == 0, "{m}");
    (!m.to_bits() as u128) << 32 | i as u128
}

/// The `bittner` builder.
pub type Bittner = ParamBuilder<BittnerParams>;

impl BuilderParams for BittnerParams {
    const NAME: &'static str = "bittner";

    fn build_checked(&self, scene: &Scene) -> Result<Bvh, BuildError> {
        let p = self;
        let collapse = LeafCollapse::capped(p.c_inn, p.c_tri, p.max_leaf_size);
        optimise_lbvh(scene, Self::NAME, self.to_json(), &p.lbvh, collapse, |tree| {
            *tree = optimize_by_insertion(tree, p.batch_fraction, p.round_robin_every, p.patience, p.max_iterations).0;
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::optimize::leaf_collapse::sah_sum;
    use bvhq_core::{BuildInfo, Reference};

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
    fn brute_best_cost(w: &Tree, x: u32) -> f64 {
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
        let mut queue = SearchQueue::default();
        let mut searches = 0;
        for seed in 0..10 {
            let (_, bvh) = shuffled_tree(60, seed);
            let leaves: Vec<u32> = (1..bvh.nodes.len() as u32).filter(|&i| bvh.nodes[i as usize].is_leaf()).collect();
            for &leaf in &leaves {
                // detach the leaf: its sibling takes its parent's place
                let mut w = Work::new(Tree::from_bvh(&bvh));
                let p = w.tree.parent[leaf as usize];
                let [a, b] = w.tree.nodes[p as usize].children().unwrap();
                let sibling = if a == leaf { b } else { a };
                let g = w.tree.parent[p as usize];
                w.take_place(g, p, sibling);
                w.refit_up(g);
                let s = w.tree.best_sibling(leaf, &mut queue);
                let t = &w.tree;
                let bx = t.nodes[leaf as usize].bounds;
                // cost of the chosen position, recomputed along its ancestors
                let mut cost = t.nodes[s as usize].bounds.union(&bx).surface_area_f64();
                let mut up = t.parent[s as usize];
                while up != NONE {
                    let nb = t.nodes[up as usize].bounds;
                    cost += nb.union(&bx).surface_area_f64() - nb.surface_area_f64();
                    up = t.parent[up as usize];
                }
                assert_ne!(s, p, "the freed parent is not in the tree");
                let brute = brute_best_cost(t, leaf);
                assert!((cost - brute).abs() <= 1e-9 * brute, "seed {seed}, leaf {leaf}: {cost} vs {brute}");
                searches += 1;
            }
        }
        assert!(searches > 300, "{searches} searches");
    }

    /// The queue pops the smallest (induced cost, node) first, as a sorted list does, with
    /// pushes and pops interleaved and many equal costs.
    #[test]
    fn the_search_queue_pops_in_order() {
        let mut rng = bvhq_core::rng::Rng::new(7);
        let mut queue = SearchQueue::default();
        for round in 0..200 {
            queue.clear();
            let mut reference: Vec<(f64, u32)> = Vec::new();
            let mut next_node = 0u32;
            let mut last = 0.0f64;
            for _ in 0..rng.below(60) + 1 {
                if rng.below(3) > 0 || reference.is_empty() {
                    // costs from a small set (ties), never below the last popped (as in the search)
                    let induced = last + rng.below(4) as f64 * 0.25;
                    let node = (next_node * 7919) % 1000;
                    next_node += 1;
                    queue.push(induced, node);
                    reference.push((induced, node));
                } else {
                    let (i, &min) = reference
                        .iter()
                        .enumerate()
                        .min_by(|a, b| a.1 .0.total_cmp(&b.1 .0).then(a.1 .1.cmp(&b.1 .1)))
                        .unwrap();
                    reference.swap_remove(i);
                    assert_eq!(queue.pop(), Some(min), "round {round}");
                    last = min.0;
                }
            }
            reference.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            for &e in &reference {
                assert_eq!(queue.pop(), Some(e), "round {round}, draining");
            }
            assert_eq!(queue.pop(), None);
        }
    }

    #[test]
    fn insertion_improves_a_poor_tree_and_keeps_it_valid() {
        for seed in 0..4 {
            let (scene, bvh) = shuffled_tree(300, seed);
            let (out, iterations) = optimize_by_insertion(&bvh, 0.05, 2, 3, 50);
            out.validate(&scene).unwrap();
            assert!(iterations >= 1);
            assert!(sah_sum(&out, 1.2, 1.0) < 0.8 * sah_sum(&bvh, 1.2, 1.0), "seed {seed}");
            let (again, _) = optimize_by_insertion(&bvh, 0.05, 2, 3, 50);
            assert_eq!(again.nodes, out.nodes);
        }
    }

    /// The paper's step written plainly: remove `n` and its parent, refit to the root, reinsert
    /// the larger child and then the smaller beside their best siblings, refitting to the root.
    fn plain_remove_and_reinsert(t: &mut Tree, n: u32) {
        fn refit_to_root(t: &mut Tree, mut i: u32) {
            while i != NONE {
                let [l, r] = t.nodes[i as usize].children().unwrap();
                t.nodes[i as usize].bounds = t.nodes[l as usize].bounds.union(&t.nodes[r as usize].bounds);
                i = t.parent[i as usize];
            }
        }
        // `new` hangs where `old` hung below `up` (as the root when `up` is NONE)
        fn hang(t: &mut Tree, up: u32, old: u32, new: u32) {
            if up == NONE {
                t.root = new;
            } else {
                let [l, r] = t.nodes[up as usize].children().unwrap();
                let b = t.nodes[up as usize].bounds;
                t.nodes[up as usize] = if l == old { Node::inner(b, new, r) } else { Node::inner(b, l, new) };
            }
            t.parent[new as usize] = up;
        }
        let p = t.parent[n as usize];
        let Some([a, b]) = t.nodes[n as usize].children() else { return };
        if p == NONE {
            return;
        }
        let [pl, pr] = t.nodes[p as usize].children().unwrap();
        let sibling = if pl == n { pr } else { pl };
        let g = t.parent[p as usize];
        hang(t, g, p, sibling);
        refit_to_root(t, g);
        let (first, second) = if area(t, a) >= area(t, b) { (a, b) } else { (b, a) };
        for (x, free) in [(first, n), (second, p)] {
            t.parent[x as usize] = NONE;
            let s = t.best_sibling(x, &mut SearchQueue::default());
            let up = t.parent[s as usize];
            hang(t, up, s, free);
            t.parent[s as usize] = free;
            t.parent[x as usize] = free;
            t.nodes[free as usize] = Node::inner(t.nodes[s as usize].bounds.union(&t.nodes[x as usize].bounds), s, x);
            refit_to_root(t, up);
        }
    }

    /// The step as implemented (refits that stop at the first unchanged box, the slots written
    /// recorded for the best-tree copy) equals the plain step, node for node.
    #[test]
    fn the_step_equals_the_plain_step() {
        for seed in 0..4 {
            let (_, bvh) = shuffled_tree(200, seed);
            let mut w = Work::new(Tree::from_bvh(&bvh));
            let mut plain = Tree::from_bvh(&bvh);
            let inner: Vec<u32> =
                (1..plain.nodes.len() as u32).filter(|&i| !plain.nodes[i as usize].is_leaf()).collect();
            let mut queue = SearchQueue::default();
            for &n in inner.iter().cycle().take(2 * inner.len()) {
                plain_remove_and_reinsert(&mut plain, n);
                w.remove_and_reinsert(n, &mut queue);
                assert_eq!(w.tree.nodes, plain.nodes, "seed {seed}, node {n}");
                assert_eq!(w.tree.parent, plain.parent, "seed {seed}, node {n}");
                assert_eq!(w.tree.root, plain.root);
            }
        }
    }

    /// The batch from the bounded ranking pass equals the `take` worst of a full ranking sorted
    /// by the key, through a run of reinsertions that changes the inefficiencies, both with the
    /// bound reused and with it made anew.
    #[test]
    fn the_bounded_ranking_selects_the_worst() {
        let (mut reused, mut renewed) = (0, 0);
        for (seed, take) in [(0, 1), (1, 5), (2, 37), (3, 99)] {
            let (_, bvh) = shuffled_tree(200, seed);
            let mut w = Work::new(Tree::from_bvh(&bvh));
            let mut queue = SearchQueue::default();
            let (mut bound, mut ranked, mut batch) = (0u128, Vec::new(), Vec::new());
            for _ in 0..30 {
                let before = bound;
                w.tree.worst(&w.areas, take, &mut bound, &mut ranked, &mut batch);
                if before == bound {
                    reused += 1;
                } else {
                    renewed += 1;
                }
                let mut keys: Vec<u128> = (0..w.tree.nodes.len() as u32)
                    .filter(|&i| !w.tree.nodes[i as usize].is_leaf() && i != w.tree.root)
                    .map(|i| worst_first_key(w.tree.inefficiency(&w.areas, i), i))
                    .collect();
                keys.sort_unstable();
                let expected: Vec<u32> = keys[..take].iter().map(|&k| k as u32).collect();
                assert_eq!(batch, expected, "seed {seed}, take {take}");
                for &n in &batch {
                    w.remove_and_reinsert(n, &mut queue);
                }
            }
        }
        assert!(reused > 0 && renewed > 0, "both paths taken ({reused} reused, {renewed} renewed)");
    }

    /// The ranking pass in index order presumes that removal and reinsertion keep every node of
    /// the array in the tree: check it against a walk from the root after many moves, that the
    /// area sum kept through the steps equals a fresh one (exactly) and the walk's (to rounding),
    /// that the tree stays valid, and that the best-tree copy kept by syncing the written slots
    /// equals the tree.
    #[test]
    fn reinsertion_keeps_every_node_in_the_tree() {
        for seed in 0..4 {
            let (scene, bvh) = shuffled_tree(200, seed);
            for moves in [1, 10, 3] {
                let mut w = Work::new(Tree::from_bvh(&bvh));
                let mut synced = w.tree.clone();
                let inner: Vec<u32> =
                    (1..w.tree.nodes.len() as u32).filter(|&i| !w.tree.nodes[i as usize].is_leaf()).collect();
                let mut queue = SearchQueue::default();
                for &n in inner.iter().cycle().take(moves * inner.len()) {
                    w.remove_and_reinsert(n, &mut queue);
                }
                let mut reached = 0;
                let mut walked = 0.0;
                let mut stack = vec![w.tree.root];
                while let Some(i) = stack.pop() {
                    reached += 1;
                    if let Some([l, r]) = w.tree.nodes[i as usize].children() {
                        walked += area(&w.tree, i);
                        stack.extend([l, r]);
                    }
                }
                assert_eq!(reached, w.tree.nodes.len(), "seed {seed}, {moves} rounds: a node fell out of the tree");
                assert_eq!(w.area_sum, w.fresh_area_sum(), "seed {seed}, {moves} rounds: the kept sum");
                let areas: Vec<f64> = w.tree.nodes.iter().map(|n| n.bounds.surface_area_f64()).collect();
                assert_eq!(w.areas, areas, "seed {seed}, {moves} rounds: the kept areas");
                let sum = w.area_sum as f64 / w.area_scale;
                assert!((sum - walked).abs() <= 1e-9 * walked, "seed {seed}, {moves} rounds: {sum} vs {walked}");
                w.sync(&mut synced);
                assert_eq!(synced.nodes, w.tree.nodes);
                assert_eq!(synced.parent, w.tree.parent);
                assert_eq!(synced.root, w.tree.root);
                w.tree.into_bvh(&bvh).validate(&scene).unwrap();
            }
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

    /// The ranking key orders as the comparison it replaces: larger inefficiency first, then
    /// the lower index.
    #[test]
    fn the_ranking_key_puts_the_worst_first() {
        let ms = [0.0, 1e-300, 0.5, 1.0, 1.0, 3.0, 1e300, f64::INFINITY];
        let mut entries: Vec<(f64, u32)> = Vec::new();
        for (k, &m) in ms.iter().enumerate() {
            for i in [7u32, 0, 3] {
                entries.push((m, i * 10 + k as u32));
            }
        }
        let mut by_compare = entries.clone();
        by_compare.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        let mut by_key = entries.clone();
        by_key.sort_by_key(|&(m, i)| worst_first_key(m, i));
        assert_eq!(by_key, by_compare);
    }

    /// The window equals the list without the root, rotated to `start`, cut to `take`.
    #[test]
    fn the_round_robin_window_skips_the_root() {
        let inner: Vec<u32> = vec![0, 3, 4, 8, 9, 12, 20];
        let mut out = Vec::new();
        for &root in &inner {
            let others: Vec<u32> = inner.iter().copied().filter(|&i| i != root).collect();
            for start in 0..others.len() {
                for take in 1..=others.len() {
                    let mut rotated = others.clone();
                    rotated.rotate_left(start);
                    round_robin_window(&inner, root, start, take, &mut out);
                    assert_eq!(out, rotated[..take], "root {root}, start {start}, take {take}");
                }
            }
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
