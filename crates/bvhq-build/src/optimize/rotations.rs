//! Tree rotations: Kensler, *Tree Rotations for Improving Bounding Volume Hierarchies*
//! (IEEE RT 2008), by hill climbing (`hill_climb`) and by simulated annealing (`anneal`), both
//! started from LBVH and ended with the SAH leaf collapse. C_inn = 1.2, C_tri = 1.0.
//!
//! A rotation at node n swaps one child with one grandchild on the other side (L↔RL, L↔RR,
//! R↔LL, R↔LR), or two grandchildren (LL↔RL, LL↔RR; `grandchild_swaps`, on by default). Aila
//! et al. 2013 do not say which of the two sets they used; we use all six because that
//! reproduces their Table 3: on the Stanford dragon (871K triangles, LBVH start equal to
//! theirs: 71.99 vs 71.97) hill climbing ends at SAH 62.40 with six rotations and 64.74 with four
//! (paper: 62.04), annealing at 61.87 with six and 64.13 with four (paper: 63.28); the
//! sequential versions before the decomposition below ended at 62.40 / 64.74 (hill climbing)
//! and 61.89 / 64.17 (annealing), and the sequential climb did so whatever the pass order
//! (top-down passes: 61.91 vs 65.22). Only the boxes of n's children change, so
//! ΔSAH = C_inn·(ΣA_new − ΣA_old)/A_root is computed from the affected boxes alone, and n's own
//! box never changes.
//!
//! Parallel decomposition (`optimize::subtrees`). Each step of either optimiser is a few
//! dependent loads at a random (annealing) or sweeping (climbing) place of a tree far larger
//! than the caches, on one core. Since a rotation at n relinks only n and the children of n it
//! changes, moves grandchildren with their whole subtrees and keeps n's box, the tree is cut
//! once: the cut roots are the nodes whose subtree holds at most K = `subtree_inner_nodes`
//! inner nodes while their parent's holds more; the top is the nodes above them. A rotation at
//! or below a cut root stays inside its subtree and keeps the cut root's box; a rotation at a
//! top node is allowed only if every child it relinks is a top node (a cut root may move as a
//! whole, never be relinked: in the top's copy the cut roots are stand-in leaves). So the cut
//! stays valid for the whole run, and the cut subtrees and the top are independent problems,
//! annealed in parallel (rayon), each on a compact copy of its nodes (renumbered, inner nodes
//! first, 32-byte packed nodes, so a unit of 2K inner nodes takes 128 KB and sits in L2) with
//! its own stream `Rng::fork(seed, u)`: u = 0 for the top, 1 + k for the k-th cut root in
//! depth-first order. Every unit runs the same schedule in the whole tree's SAH units (T0 and
//! ΔSAH as below, from the whole tree's SAH and root area), with steps and sweeps counted in
//! its own inner nodes; a unit's result depends only on its nodes and its seed, so the tree is
//! the same for any thread count (tested, tree bytes on 1, 2 and 3 threads). K = 0 makes the
//! whole tree one unit (sequential). Timings and what was tried: docs/performance.md.
//!
//! The final hill climb of `anneal`, and the `hill_climb` builder (same K): every cut subtree
//! is climbed to its local optimum on a local copy, in parallel, then the whole tree is
//! climbed sequentially to a local optimum (the top and the rotations that relink a cut
//! root). The sequential climb evaluates only the nodes whose neighbourhood changed since they
//! were last found without an improving rotation, which gives exactly the classic pass over
//! every node (tested against it) in a fraction of the time.
//!
//! K: default 2048, measured on the dragon (`anneal --threads 2`, SAH after the collapse,
//! build time): K = 1024: 62.04, 13.9 s; 2048: 61.87, 13.9 s; 4096: 61.86, 15.4 s; 8192:
//! 62.00, 16.2 s; seeds 1, 2, 3 at 2048 give 61.87, 61.90, 62.01, so the SAH differences are
//! about the spread of seeds. Smaller K grows the top and the boundaries (more whole-tree
//! passes of the final climb: 19 at 512, 11 at 2048); from 8192 on a unit (16K packed nodes,
//! 512 KB) no longer fits in L2 and the steps slow down.
//!
//! Hill climbing: passes over the nodes bottom-up; at each node the rotation of largest SAH
//! decrease is applied; until a pass improves nothing (or `max_passes`, per unit and for the
//! whole tree).
//!
//! Annealing (Kensler's schedule is not given in enough detail; ours, documented as
//! parameters): in every unit, `steps_per_node` × (the unit's inner nodes) steps, each a
//! uniformly random inner node of the unit and one of the rotations uniformly; accepted if
//! ΔSAH < 0, else with probability exp(−ΔSAH/T). T starts at `initial_temperature` ×
//! SAH(start) / (inner nodes of the whole tree) — a multiple of the average SAH share of one
//! inner node, so it means the same on every scene size — and is multiplied by `cooling` after
//! every sweep of (the unit's inner nodes) steps. Defaults: 0.3, 0.99, 300 sweeps (T ends at
//! 0.99^300 ≈ 5% of T0), seed 1, then a hill climb to the local optimum (chosen on soups,
//! clusters and spheres of 2K triangles with the whole-tree loop: hotter starts end worse than
//! the LBVH start within this budget, colder ones are barely better than hill climbing).
//! Deterministic for a fixed seed. Both builders return the LBVH start (collapsed) instead of
//! the result in the rare case that the collapse makes the rotated tree the costlier one, and
//! record that in `BuildInfo::kept_start_tree` (`optimize::optimise_from_start`).

use crate::builders::lbvh::{Lbvh, LbvhParams};
use crate::optimize::subtrees::{Cut, Local};
use crate::optimize::treelet::check_costs;
use crate::optimize::{optimise_from_start, LeafCollapse};
use crate::params::{invalid, BuildError, Params};
use crate::{Builder, BuilderParams, ParamBuilder};
use bvhq_core::{rng::Rng, Aabb, Bvh, Node, NodeKind, Scene, C_INN, C_TRI};
use serde::{Deserialize, Serialize};

/// One of Kensler's rotations at a node with children L and R.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Rotation {
    /// L ↔ RL
    LeftWithRightLeft,
    /// L ↔ RR
    LeftWithRightRight,
    /// R ↔ LL
    RightWithLeftLeft,
    /// R ↔ LR
    RightWithLeftRight,
    /// LL ↔ RL (grandchild swap)
    LeftLeftWithRightLeft,
    /// LL ↔ RR (grandchild swap)
    LeftLeftWithRightRight,
}

impl Rotation {
    /// Every rotation, the four child–grandchild swaps first.
    pub const ALL: [Rotation; 6] = [
        Rotation::LeftWithRightLeft,
        Rotation::LeftWithRightRight,
        Rotation::RightWithLeftLeft,
        Rotation::RightWithLeftRight,
        Rotation::LeftLeftWithRightLeft,
        Rotation::LeftLeftWithRightRight,
    ];

    /// The rotations in use: the four child–grandchild ones, plus the two grandchild swaps.
    pub fn enabled(grandchild_swaps: bool) -> &'static [Rotation] {
        if grandchild_swaps {
            &Self::ALL
        } else {
            &Self::ALL[..4]
        }
    }
}

fn children(nodes: &[Node], i: u32) -> Option<[u32; 2]> {
    nodes[i as usize].children()
}

fn area(b: &Aabb) -> f64 {
    b.surface_area_f64()
}

/// The new children of n's children after `rot`: (new left child's pair, new right child's
/// pair), `None` for a side that keeps its node untouched; `None` overall if `rot` does not
/// apply (a needed child is a leaf).
type NewPairs = (Option<[u32; 2]>, Option<[u32; 2]>);

fn rotated_pairs(nodes: &[Node], n: u32, rot: Rotation) -> Option<(u32, u32, NewPairs)> {
    let [l, r] = children(nodes, n)?;
    use Rotation::*;
    let pairs = match rot {
        LeftWithRightLeft => {
            let [_, rr] = children(nodes, r)?;
            // n = (RL, R'), R' = (L, RR)
            (None, Some([l, rr]))
        }
        LeftWithRightRight => {
            let [rl, _] = children(nodes, r)?;
            (None, Some([rl, l]))
        }
        RightWithLeftLeft => {
            let [_, lr] = children(nodes, l)?;
            (Some([r, lr]), None)
        }
        RightWithLeftRight => {
            let [ll, _] = children(nodes, l)?;
            (Some([ll, r]), None)
        }
        LeftLeftWithRightLeft => {
            let [ll, lr] = children(nodes, l)?;
            let [rl, rr] = children(nodes, r)?;
            (Some([rl, lr]), Some([ll, rr]))
        }
        LeftLeftWithRightRight => {
            let [ll, lr] = children(nodes, l)?;
            let [rl, rr] = children(nodes, r)?;
            (Some([rr, lr]), Some([rl, ll]))
        }
    };
    Some((l, r, pairs))
}

/// The change of Σ(inner areas) that `rot` at `n` would make, from the affected boxes only;
/// `None` if it does not apply. ΔSAH = C_inn · this / A_root.
pub fn rotation_area_delta(nodes: &[Node], n: u32, rot: Rotation) -> Option<f64> {
    let (l, r, (new_l, new_r)) = rotated_pairs(nodes, n, rot)?;
    let pair_area = |[a, b]: [u32; 2]| area(&nodes[a as usize].bounds.union(&nodes[b as usize].bounds));
    let mut delta = 0.0;
    if let Some(p) = new_l {
        delta += pair_area(p) - area(&nodes[l as usize].bounds);
    }
    if let Some(p) = new_r {
        delta += pair_area(p) - area(&nodes[r as usize].bounds);
    }
    Some(delta)
}

/// Applies `rot` at `n` (no effect if it does not apply): relinks and refits n's children.
pub fn apply_rotation(nodes: &mut [Node], n: u32, rot: Rotation) {
    let Some((l, r, (new_l, new_r))) = rotated_pairs(nodes, n, rot) else { return };
    // The side whose node is kept but relinked; the other side's child of n changes to the
    // grandchild that moved up.
    let set = |nodes: &mut [Node], at: u32, [a, b]: [u32; 2]| {
        let bounds = nodes[a as usize].bounds.union(&nodes[b as usize].bounds);
        nodes[at as usize] = Node::inner(bounds, a, b);
    };
    use Rotation::*;
    match rot {
        LeftWithRightLeft | LeftWithRightRight => {
            let [rl, rr] = children(nodes, r).expect("checked");
            let up = if rot == LeftWithRightLeft { rl } else { rr };
            set(nodes, r, new_r.expect("right side changes"));
            // the grandchild takes L's place
            nodes[n as usize].kind = NodeKind::Inner { left: up, right: r };
        }
        RightWithLeftLeft | RightWithLeftRight => {
            let [ll, lr] = children(nodes, l).expect("checked");
            let up = if rot == RightWithLeftLeft { ll } else { lr };
            set(nodes, l, new_l.expect("left side changes"));
            // the grandchild takes R's place
            nodes[n as usize].kind = NodeKind::Inner { left: l, right: up };
        }
        LeftLeftWithRightLeft | LeftLeftWithRightRight => {
            set(nodes, l, new_l.expect("both sides change"));
            set(nodes, r, new_r.expect("both sides change"));
        }
    }
}

/// The best rotation at `n` and its area change, if any decreases the area by more than a
/// rounding margin.
fn best_rotation(nodes: &[Node], n: u32, rotations: &[Rotation]) -> Option<(Rotation, f64)> {
    let margin = 1e-9 * area(&nodes[n as usize].bounds);
    let mut best: Option<(Rotation, f64)> = None;
    for &rot in rotations {
        if let Some(d) = rotation_area_delta(nodes, n, rot) {
            if d < -margin && best.is_none_or(|(_, b)| d < b) {
                best = Some((rot, d));
            }
        }
    }
    best
}

/// The nodes whose best rotation `rot` at `n` may change besides n and n's parent (see
/// [`climb`]): the children of n that it relinks.
fn relinked_children(nodes: &[Node], n: u32, rot: Rotation) -> [Option<u32>; 2] {
    let Some([l, r]) = children(nodes, n) else { return [None, None] };
    use Rotation::*;
    match rot {
        LeftWithRightLeft | LeftWithRightRight => [None, Some(r)],
        RightWithLeftLeft | RightWithLeftRight => [Some(l), None],
        LeftLeftWithRightLeft | LeftLeftWithRightRight => [Some(l), Some(r)],
    }
}

/// Hill climbing on a node array with its root at index 0 (a whole tree or a unit's copy):
/// bottom-up passes applying the best improving rotation at each node, until a pass improves
/// nothing or after `max_passes`. Returns the passes made and whether the last one improved
/// nothing.
///
/// `dirty[i]` false promises that node i has no improving rotation (it was found without one
/// and nothing it reads has changed since). A node's best rotation reads its own box and
/// children, its children's boxes and children, and its grandchildren's boxes; a rotation at n
/// changes n's children and the children and boxes of the children of n it relinks, so only n,
/// its parent and those children become dirty. Each pass visits the dirty nodes and their
/// ancestors in the post-order (left first) of the tree at the pass start, and evaluates the
/// dirty ones. That is exactly the classic pass over every node in that order, where clean
/// nodes find nothing: when a pass reaches node n, every rotation made so far in the pass was
/// inside a subtree that does not contain n's parent (post-order), and a rotation keeps the
/// node set of its node's subtree, so n's children and parent are those of the pass start; the
/// children n relinks come before n in the order and its parent, an ancestor of a visited
/// node, after it. The equality is tested against the classic loop.
fn climb(nodes: &mut [Node], rotations: &[Rotation], max_passes: u32, dirty: &mut [bool]) -> (u32, bool) {
    let mut parent = vec![u32::MAX; nodes.len()];
    for (i, node) in nodes.iter().enumerate() {
        if let Some([l, r]) = node.children() {
            parent[l as usize] = i as u32;
            parent[r as usize] = i as u32;
        }
    }
    // every dirty node is in `queue` at the start of a pass (and maybe some clean ones)
    let mut queue: Vec<u32> =
        (0..nodes.len() as u32).filter(|&i| dirty[i as usize] && !nodes[i as usize].is_leaf()).collect();
    let mut marked = vec![false; nodes.len()];
    let mut order = Vec::new();
    let mut stack = Vec::new();
    let mut passes = 0;
    while passes < max_passes {
        passes += 1;
        for &x in &queue {
            let mut y = x;
            while y != u32::MAX && !marked[y as usize] {
                marked[y as usize] = true;
                y = parent[y as usize];
            }
        }
        queue.clear();
        // the marked nodes (closed under ancestors) in post-order, left first
        order.clear();
        if marked[0] {
            stack.push(0u32);
        }
        while let Some(i) = stack.pop() {
            order.push(i);
            marked[i as usize] = false;
            if let Some([l, r]) = children(nodes, i) {
                for c in [l, r] {
                    if marked[c as usize] {
                        stack.push(c);
                    }
                }
            }
        }
        order.reverse();
        let mut improved = false;
        for &n in &order {
            if !std::mem::take(&mut dirty[n as usize]) {
                continue;
            }
            let Some((rot, _)) = best_rotation(nodes, n, rotations) else { continue };
            let relinked = relinked_children(nodes, n, rot);
            apply_rotation(nodes, n, rot);
            improved = true;
            for x in [Some(n), relinked[0], relinked[1]].into_iter().flatten() {
                let [a, b] = children(nodes, x).expect("inner");
                parent[a as usize] = x;
                parent[b as usize] = x;
            }
            let p = parent[n as usize];
            for x in [Some(n), relinked[0], relinked[1], (p != u32::MAX).then_some(p)].into_iter().flatten() {
                if !std::mem::replace(&mut dirty[x as usize], true) {
                    queue.push(x);
                }
            }
        }
        if !improved {
            return (passes, true);
        }
    }
    (passes, false)
}

/// Kensler's hill climbing in place: bottom-up passes applying the best improving rotation at
/// each node, until a pass changes nothing or after `max_passes`. Returns the passes made.
/// Sequential, over the whole tree.
pub fn hill_climb(bvh: &mut Bvh, grandchild_swaps: bool, max_passes: u32) -> u32 {
    if bvh.nodes.is_empty() {
        return 0;
    }
    let mut dirty = vec![true; bvh.nodes.len()];
    climb(&mut bvh.nodes, Rotation::enabled(grandchild_swaps), max_passes, &mut dirty).0
}

/// Climbs every subtree of the cut at `subtree_inner_nodes` on a local copy, in parallel.
/// Returns the nodes that may still have an improving rotation: the top, and every node of a
/// subtree whose climb `max_passes` stopped.
fn climb_subtrees(bvh: &mut Bvh, rotations: &[Rotation], max_passes: u32, subtree_inner_nodes: u32) -> Vec<bool> {
    let cut = Cut::new(&bvh.nodes, subtree_inner_nodes);
    let mut dirty = vec![false; bvh.nodes.len()];
    let unfinished = cut.for_each_unit(&mut bvh.nodes, false, |_, local| {
        let mut local_dirty = vec![true; local.nodes.len()];
        let (_, converged) = climb(&mut local.nodes, rotations, max_passes, &mut local_dirty);
        (!converged).then(|| local.global.clone())
    });
    for &t in &cut.top {
        dirty[t as usize] = true;
    }
    for i in unfinished.into_iter().flatten().flatten() {
        dirty[i as usize] = true;
    }
    dirty
}

/// Hill climbing by cut subtrees, then over the whole tree: every subtree of the cut at
/// `subtree_inner_nodes` (see `optimize::subtrees`) is climbed on a local copy, in parallel,
/// until a pass changes nothing (or `max_passes`); then [`hill_climb`] over the whole tree
/// finishes the top and the boundaries (the rotations that relink a cut root), skipping the
/// nodes the subtree climbs left at their optimum (exactly as if it evaluated them). The
/// result is a local optimum of the whole tree (unless `max_passes` stops a climb) and does
/// not depend on the thread count. `subtree_inner_nodes = 0`: exactly [`hill_climb`]. Returns
/// the passes of the whole-tree climb.
pub fn hill_climb_by_subtrees(bvh: &mut Bvh, grandchild_swaps: bool, max_passes: u32, subtree_inner_nodes: u32) -> u32 {
    if subtree_inner_nodes == 0 || bvh.nodes.is_empty() {
        return hill_climb(bvh, grandchild_swaps, max_passes);
    }
    let rotations = Rotation::enabled(grandchild_swaps);
    let mut dirty = climb_subtrees(bvh, rotations, max_passes, subtree_inner_nodes);
    climb(&mut bvh.nodes, rotations, max_passes, &mut dirty).0
}

/// The annealing schedule (see the module notes).
#[derive(Clone, Debug)]
pub struct AnnealSchedule {
    /// T0 as a multiple of SAH(start) / (inner nodes of the whole tree).
    pub initial_temperature: f64,
    /// Factor applied to T after every sweep, in (0, 1].
    pub cooling: f64,
    /// Steps as a multiple of the inner-node count (of each unit).
    pub steps_per_node: f64,
    /// Seed of the proposal and acceptance draws (unit u draws from `Rng::fork(seed, u)`).
    pub seed: u64,
    /// Also propose the two grandchild–grandchild swaps.
    pub grandchild_swaps: bool,
    /// The cut: units of at most this many inner nodes, annealed independently (0: one unit).
    pub subtree_inner_nodes: u32,
}

/// Simulated annealing over rotations in place (without the final hill climb), unit by unit
/// of the cut at `schedule.subtree_inner_nodes` (see the module notes), in parallel. Returns
/// the number of accepted rotations. The tree does not depend on the thread count.
pub fn anneal(bvh: &mut Bvh, schedule: &AnnealSchedule, c_inn: f64, c_tri: f64) -> u64 {
    anneal_stats(bvh, schedule, c_inn, c_tri).0
}

/// [`anneal`], returning (accepted rotations, Σ predicted ΔSAH of the accepted rotations).
fn anneal_stats(bvh: &mut Bvh, schedule: &AnnealSchedule, c_inn: f64, c_tri: f64) -> (u64, f64) {
    let inner = bvh.inner_count();
    if inner == 0 {
        return (0, 0.0);
    }
    let root_area = bvh.root().bounds.surface_area_f64();
    if root_area <= 0.0 {
        return (0, 0.0);
    }
    let sah = crate::optimize::leaf_collapse::sah(bvh, c_inn, c_tri);
    let unit = UnitSchedule {
        temperature: schedule.initial_temperature * sah / inner as f64,
        cooling: schedule.cooling,
        steps_per_node: schedule.steps_per_node,
        rotations: Rotation::enabled(schedule.grandchild_swaps),
        c_inn,
        root_area,
    };
    let cut = Cut::new(&bvh.nodes, schedule.subtree_inner_nodes);
    let results = cut
        .for_each_unit(&mut bvh.nodes, true, |u, local| anneal_unit(local, &unit, Rng::fork(schedule.seed, u as u64)));
    results.into_iter().fold((0, 0.0), |(a, d), (ua, ud)| (a + ua, d + ud))
}

/// What every unit of one annealing run shares: T0 and ΔSAH in the whole tree's SAH units.
struct UnitSchedule {
    temperature: f64,
    cooling: f64,
    steps_per_node: f64,
    rotations: &'static [Rotation],
    c_inn: f64,
    root_area: f64,
}

/// A unit's node for annealing: its box and children in 32 bytes (two to a cache line, where
/// a `Node` takes 36). Inner nodes are the indices below the unit's inner count, as in a
/// [`Local`]; a leaf (stand-ins included) names itself as both children, so every index read is
/// in bounds and a rotation that needs a leaf's children is told apart by the index alone.
#[derive(Clone, Copy, Debug, PartialEq)]
#[repr(C, align(32))]
struct Packed {
    min: [f32; 3],
    max: [f32; 3],
    child: [u32; 2],
}

impl Packed {
    fn of(local: &Local) -> Vec<Packed> {
        let node = |(i, n): (usize, &Node)| Packed {
            min: n.bounds.min.to_array(),
            max: n.bounds.max.to_array(),
            child: n.children().unwrap_or([i as u32; 2]),
        };
        local.nodes.iter().enumerate().map(node).collect()
    }

    /// Writes the inner nodes' boxes and children back into `local`.
    fn store(packed: &[Packed], local: &mut Local) {
        for (n, p) in local.nodes[..local.inner as usize].iter_mut().zip(packed) {
            *n = Node::inner(Aabb::new(p.min.into(), p.max.into()), p.child[0], p.child[1]);
        }
    }

    /// `Aabb::surface_area_f64` of a non-empty box (bit for bit).
    #[inline(always)]
    fn area_of(min: [f32; 3], max: [f32; 3]) -> f64 {
        let d = [(max[0] - min[0]) as f64, (max[1] - min[1]) as f64, (max[2] - min[2]) as f64];
        2.0 * (d[0] * d[1] + d[1] * d[2] + d[2] * d[0])
    }

    #[inline(always)]
    fn area(&self) -> f64 {
        Self::area_of(self.min, self.max)
    }

    #[inline(always)]
    fn union_area(&self, b: &Packed) -> f64 {
        let min = [self.min[0].min(b.min[0]), self.min[1].min(b.min[1]), self.min[2].min(b.min[2])];
        let max = [self.max[0].max(b.max[0]), self.max[1].max(b.max[1]), self.max[2].max(b.max[2])];
        Self::area_of(min, max)
    }

    #[inline(always)]
    fn set_union(&mut self, a: &Packed, b: &Packed, children: [u32; 2]) {
        for k in 0..3 {
            self.min[k] = a.min[k].min(b.min[k]);
            self.max[k] = a.max[k].max(b.max[k]);
        }
        self.child = children;
    }
}

/// [`rotation_area_delta`] on a unit's packed nodes, `rot` an index into [`Rotation::ALL`]
/// (bit for bit the same value; tested).
#[inline(always)]
fn packed_delta(p: &[Packed], inner: u32, n: u32, rot: usize) -> Option<f64> {
    let [l, r] = p[n as usize].child;
    if rot < 4 {
        // the child relinked (R for 0, 1; L for 2, 3), the other child moving down beside the
        // relinked child's grandchild that stays (RR, RL, LR, LL)
        let (s, o) = if rot < 2 { (r, l) } else { (l, r) };
        if s >= inner {
            return None;
        }
        let keep = p[s as usize].child[1 - (rot & 1)];
        // the new pair in the order `apply_rotation` makes it: (o, keep) for 0, 2, else (keep, o)
        let (a, b) = if rot & 1 == 0 { (o, keep) } else { (keep, o) };
        Some(p[a as usize].union_area(&p[b as usize]) - p[s as usize].area())
    } else {
        if l >= inner || r >= inner {
            return None;
        }
        let [ll, lr] = p[l as usize].child;
        let [rl, rr] = p[r as usize].child;
        // LL swaps with x; y stays in R
        let (x, y) = if rot == 4 { (rl, rr) } else { (rr, rl) };
        let (px, py, pll) = (&p[x as usize], &p[y as usize], &p[ll as usize]);
        let new_r = if rot == 4 { pll.union_area(py) } else { py.union_area(pll) };
        Some((px.union_area(&p[lr as usize]) - p[l as usize].area()) + (new_r - p[r as usize].area()))
    }
}

/// [`apply_rotation`] on a unit's packed nodes, for a rotation [`packed_delta`] found to apply.
#[inline(always)]
fn packed_apply(p: &mut [Packed], n: u32, rot: usize) {
    let [l, r] = p[n as usize].child;
    let set = |p: &mut [Packed], at: u32, [a, b]: [u32; 2]| {
        let (pa, pb) = (p[a as usize], p[b as usize]);
        p[at as usize].set_union(&pa, &pb, [a, b]);
    };
    match rot {
        0 | 1 => {
            let [rl, rr] = p[r as usize].child;
            let (up, pair) = if rot == 0 { (rl, [l, rr]) } else { (rr, [rl, l]) };
            set(p, r, pair);
            p[n as usize].child = [up, r];
        }
        2 | 3 => {
            let [ll, lr] = p[l as usize].child;
            let (up, pair) = if rot == 2 { (ll, [r, lr]) } else { (lr, [ll, r]) };
            set(p, l, pair);
            p[n as usize].child = [l, up];
        }
        _ => {
            let [ll, lr] = p[l as usize].child;
            let [rl, rr] = p[r as usize].child;
            let (new_l, new_r) = if rot == 4 { ([rl, lr], [ll, rr]) } else { ([rr, lr], [rl, ll]) };
            set(p, l, new_l);
            set(p, r, new_r);
        }
    }
}

/// Annealing of one unit's copy (inner nodes at `0..inner`, root at 0): `steps_per_node` ×
/// `inner` steps, each a uniformly random inner node and a uniformly random rotation, accepted
/// if ΔSAH < 0 or else with probability exp(−ΔSAH/T); T starts at the shared T0 and is
/// multiplied by `cooling` after every `inner` steps. Returns (accepted, Σ accepted ΔSAH).
fn anneal_unit(local: &mut Local, s: &UnitSchedule, mut rng: Rng) -> (u64, f64) {
    let inner = local.inner;
    let mut p = Packed::of(local);
    let per_sweep = inner as u64;
    let total = (s.steps_per_node * per_sweep as f64).round() as u64;
    let choices = s.rotations.len() as u64;
    let mut temperature = s.temperature;
    let (mut accepted, mut change) = (0u64, 0.0f64);
    let mut done = 0u64;
    while done < total {
        if done > 0 {
            temperature *= s.cooling;
        }
        let steps = per_sweep.min(total - done);
        for _ in 0..steps {
            let n = rng.below(per_sweep) as u32;
            let rot = rng.below(choices) as usize;
            let Some(d) = packed_delta(&p, inner, n, rot) else { continue };
            let dsah = s.c_inn * d / s.root_area;
            let accept = dsah < 0.0 || (temperature > 0.0 && accept_worse(rng.next_u64(), dsah / temperature));
            if accept {
                packed_apply(&mut p, n, rot);
                accepted += 1;
                change += dsah;
            }
        }
        done += steps;
    }
    Packed::store(&p, local);
    (accepted, change)
}

/// Whether the uniform draw `raw` (read as `Rng::unit_f64_of`) falls below exp(−x), x ≥ 0.
/// The draw is k·2⁻⁵³ and exp(−x) < 2⁻⁵² for x ≥ 40, so then only k < 2 can pass: the
/// exponential is skipped for the rest, with the same answer.
#[inline(always)]
fn accept_worse(raw: u64, x: f64) -> bool {
    if x >= 40.0 && raw >> 11 >= 2 {
        return false;
    }
    Rng::unit_f64_of(raw) < (-x).exp()
}

fn check_max_passes(builder: &str, max_passes: u32) -> Result<(), BuildError> {
    if max_passes == 0 {
        return Err(invalid(builder, "max_passes", max_passes, "must be ≥ 1"));
    }
    Ok(())
}

/// The default cut (see the module notes): units of at most 2048 inner nodes.
pub const DEFAULT_SUBTREE_INNER_NODES: u32 = 2048;

/// The largest `subtree_inner_nodes` accepted (larger values would mean one unit anyway).
pub const MAX_SUBTREE_INNER_NODES: u32 = 1 << 26;

fn check_subtree_inner_nodes(builder: &str, k: u32) -> Result<(), BuildError> {
    if k > MAX_SUBTREE_INNER_NODES {
        return Err(invalid(
            builder,
            "subtree_inner_nodes",
            k,
            format!("must be in [0, {MAX_SUBTREE_INNER_NODES}] (0: no cut)"),
        ));
    }
    Ok(())
}

/// Parameters of the `hill_climb` builder (Kensler 2008): LBVH optimised by greedy tree
/// rotations, then the SAH leaf collapse.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HillClimbParams {
    /// Passes over the tree at most (≥ 1); climbing stops earlier when a pass improves nothing.
    pub max_passes: u32,
    /// Also try the two grandchild–grandchild swaps.
    pub grandchild_swaps: bool,
    /// Climb the subtrees of the cut at this many inner nodes first, in parallel, then the whole
    /// tree, in [0, 2^26]; 0 = the whole tree only (sequential).
    pub subtree_inner_nodes: u32,
    /// Leaf-size cap of the final SAH leaf collapse, 0 = uncapped.
    pub max_leaf_size: u32,
    /// SAH cost of an inner node (the paper's C_inn), for the rotations and the collapse.
    pub c_inn: f64,
    /// SAH cost of one triangle test (the paper's C_tri), for the rotations and the collapse.
    pub c_tri: f64,
    /// The LBVH start.
    pub lbvh: LbvhParams,
}

impl Default for HillClimbParams {
    fn default() -> Self {
        HillClimbParams {
            max_passes: 1000,
            grandchild_swaps: true,
            subtree_inner_nodes: DEFAULT_SUBTREE_INNER_NODES,
            max_leaf_size: 0,
            c_inn: C_INN,
            c_tri: C_TRI,
            lbvh: LbvhParams::default(),
        }
    }
}

impl Params for HillClimbParams {
    fn check(&self, builder: &str) -> Result<(), BuildError> {
        check_max_passes(builder, self.max_passes)?;
        check_subtree_inner_nodes(builder, self.subtree_inner_nodes)?;
        check_costs(builder, self.c_inn, self.c_tri)?;
        self.lbvh.check(builder)
    }
}

/// The `hill_climb` builder.
pub type HillClimb = ParamBuilder<HillClimbParams>;

impl BuilderParams for HillClimbParams {
    const NAME: &'static str = "hill_climb";

    fn build_checked(&self, scene: &Scene) -> Result<Bvh, BuildError> {
        let p = self;
        let start = Lbvh::new(p.lbvh.clone()).build(scene)?;
        let collapse = LeafCollapse::capped(p.c_inn, p.c_tri, p.max_leaf_size);
        Ok(optimise_from_start(scene, Self::NAME, self.to_json(), start, collapse, |start| {
            let mut tree = start.clone();
            hill_climb_by_subtrees(&mut tree, p.grandchild_swaps, p.max_passes, p.subtree_inner_nodes);
            tree
        }))
    }
}

/// Parameters of the `anneal` builder (Kensler 2008): LBVH optimised by tree rotations under
/// simulated annealing, then the SAH leaf collapse.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AnnealParams {
    /// T0 as a multiple of SAH(start)/(inner nodes), ≥ 0 (0 = accept only improvements).
    pub initial_temperature: f64,
    /// Factor applied to T after every sweep of (inner nodes) steps, in (0, 1].
    pub cooling: f64,
    /// Steps as a multiple of the inner-node count (= sweeps), in [0, 10000].
    pub steps_per_node: f64,
    /// Seed of the proposal and acceptance draws (the tree is a function of it).
    pub seed: u64,
    /// Also try the two grandchild–grandchild swaps.
    pub grandchild_swaps: bool,
    /// The cut: subtrees of at most this many inner nodes (and the top above them) are
    /// annealed independently, in parallel, in [0, 2^26]; 0 = the whole tree as one unit.
    pub subtree_inner_nodes: u32,
    /// Hill-climb to the local optimum after annealing (by subtrees, then the whole tree).
    pub final_hill_climb: bool,
    /// Leaf-size cap of the final SAH leaf collapse, 0 = uncapped.
    pub max_leaf_size: u32,
    /// SAH cost of an inner node (the paper's C_inn), for the rotations and the collapse.
    pub c_inn: f64,
    /// SAH cost of one triangle test (the paper's C_tri), for the rotations and the collapse.
    pub c_tri: f64,
    /// The LBVH start.
    pub lbvh: LbvhParams,
}

impl Default for AnnealParams {
    fn default() -> Self {
        AnnealParams {
            initial_temperature: 0.3,
            cooling: 0.99,
            steps_per_node: 300.0,
            seed: 1,
            grandchild_swaps: true,
            subtree_inner_nodes: DEFAULT_SUBTREE_INNER_NODES,
            final_hill_climb: true,
            max_leaf_size: 0,
            c_inn: C_INN,
            c_tri: C_TRI,
            lbvh: LbvhParams::default(),
        }
    }
}

impl Params for AnnealParams {
    fn check(&self, builder: &str) -> Result<(), BuildError> {
        if !(self.initial_temperature >= 0.0 && self.initial_temperature <= 1e3) {
            return Err(invalid(builder, "initial_temperature", self.initial_temperature, "must be in [0, 1000]"));
        }
        if !(self.cooling > 0.0 && self.cooling <= 1.0) {
            return Err(invalid(builder, "cooling", self.cooling, "must be in (0, 1]"));
        }
        if !(0.0..=10000.0).contains(&self.steps_per_node) {
            return Err(invalid(builder, "steps_per_node", self.steps_per_node, "must be in [0, 10000]"));
        }
        check_subtree_inner_nodes(builder, self.subtree_inner_nodes)?;
        check_costs(builder, self.c_inn, self.c_tri)?;
        self.lbvh.check(builder)
    }
}

/// The `anneal` builder.
pub type Anneal = ParamBuilder<AnnealParams>;

impl BuilderParams for AnnealParams {
    const NAME: &'static str = "anneal";

    fn build_checked(&self, scene: &Scene) -> Result<Bvh, BuildError> {
        let p = self;
        let start = Lbvh::new(p.lbvh.clone()).build(scene)?;
        let schedule = AnnealSchedule {
            initial_temperature: p.initial_temperature,
            cooling: p.cooling,
            steps_per_node: p.steps_per_node,
            seed: p.seed,
            grandchild_swaps: p.grandchild_swaps,
            subtree_inner_nodes: p.subtree_inner_nodes,
        };
        let collapse = LeafCollapse::capped(p.c_inn, p.c_tri, p.max_leaf_size);
        Ok(optimise_from_start(scene, Self::NAME, self.to_json(), start, collapse, |start| {
            let mut tree = start.clone();
            anneal(&mut tree, &schedule, p.c_inn, p.c_tri);
            if p.final_hill_climb {
                hill_climb_by_subtrees(&mut tree, p.grandchild_swaps, 1000, p.subtree_inner_nodes);
            }
            tree
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::optimize::leaf_collapse::sah_sum;
    use bvhq_core::{BuildInfo, Reference, Vec3};

    /// A random tree over random boxes: random splits of a shuffled list.
    fn random_tree(n: usize, seed: u64) -> Bvh {
        random_tree_over(&bvhq_core::testing::random_soup(n, 0.2, seed), seed)
    }

    /// A random tree over the triangles of `scene` (random splits of the triangle list).
    fn random_tree_over(scene: &Scene, seed: u64) -> Bvh {
        let n = scene.triangle_count();
        let mut rng = Rng::new(seed);
        let refs: Vec<Reference> =
            (0..n).map(|t| Reference { tri: t as u32, bounds: scene.triangle_bounds(t) }).collect();
        let mut nodes = vec![Node::leaf(Aabb::EMPTY, 0, n as u32)];
        let mut stack = vec![0usize];
        while let Some(i) = stack.pop() {
            let NodeKind::Leaf { first, count } = nodes[i].kind else { unreachable!() };
            if count > 1 {
                let k = 1 + rng.below(count as u64 - 1) as u32;
                let l = nodes.len();
                nodes.push(Node::leaf(Aabb::EMPTY, first, k));
                nodes.push(Node::leaf(Aabb::EMPTY, first + k, count - k));
                nodes[i] = Node::inner(Aabb::EMPTY, l as u32, l as u32 + 1);
                stack.extend([l, l + 1]);
            }
        }
        let mut bvh = Bvh { nodes, refs, info: BuildInfo::manual(scene) };
        bvh.refit();
        bvh
    }

    #[test]
    fn predicted_delta_equals_full_recomputation() {
        let mut checked = 0;
        for seed in 0..20 {
            let bvh = random_tree(40, seed);
            for n in 0..bvh.nodes.len() as u32 {
                for rot in Rotation::ALL {
                    let Some(d) = rotation_area_delta(&bvh.nodes, n, rot) else { continue };
                    let mut t = bvh.clone();
                    apply_rotation(&mut t.nodes, n, rot);
                    // the rotated tree is a valid tree with refitted boxes
                    let mut refitted = t.clone();
                    refitted.refit();
                    assert_eq!(refitted.nodes, t.nodes, "seed {seed} node {n} {rot:?}: boxes not refitted");
                    assert_eq!(t.nodes[0].bounds, bvh.nodes[0].bounds);
                    let full = sah_sum(&t, 1.2, 1.0) - sah_sum(&bvh, 1.2, 1.0);
                    let tol = 1e-9 * sah_sum(&bvh, 1.2, 1.0);
                    assert!((full - 1.2 * d).abs() <= tol, "seed {seed} node {n} {rot:?}: {full} vs {}", 1.2 * d);
                    checked += 1;
                }
            }
        }
        assert!(checked > 1000);
    }

    /// Hand-worked: four small triangles A, B, C, D at x = 0, 10, 0.1, 10.1 in the tree
    /// ((A, B), (C, D)). Every child–grandchild rotation makes a child as large as the root, so
    /// the four rotations leave the tree as it is; the grandchild swap LL↔RR pairs the
    /// neighbours, ((D, B), (C, A)), the optimal topology (brute force over the three pairings).
    #[test]
    fn grandchild_swap_pairs_neighbours_that_child_rotations_cannot() {
        let xs = [0.0f32, 10.0, 0.1, 10.1];
        let mut positions = Vec::new();
        let mut indices = Vec::new();
        for (k, &x) in xs.iter().enumerate() {
            let b = 3 * k as u32;
            positions.extend([Vec3::new(x, 0.0, 0.0), Vec3::new(x + 0.05, 0.0, 0.0), Vec3::new(x, 0.05, 0.05)]);
            indices.push([b, b + 1, b + 2]);
        }
        let scene = Scene::new("four", "test", positions, indices).unwrap();
        let refs: Vec<Reference> =
            (0..4).map(|t| Reference { tri: t as u32, bounds: scene.triangle_bounds(t) }).collect();
        let e = Aabb::EMPTY;
        let nodes = vec![
            Node::inner(e, 1, 2),
            Node::inner(e, 3, 4),
            Node::inner(e, 5, 6),
            Node::leaf(e, 0, 1), // A
            Node::leaf(e, 1, 1), // B
            Node::leaf(e, 2, 1), // C
            Node::leaf(e, 3, 1), // D
        ];
        let mut start = Bvh { nodes, refs, info: BuildInfo::manual(&scene) };
        start.refit();
        let pair_cost = |a: usize, b: usize, c: usize, d: usize| {
            let bx = |k: usize| scene.triangle_bounds(k);
            area(&bx(a).union(&bx(b))) + area(&bx(c).union(&bx(d)))
        };
        let best_pairing = [pair_cost(0, 1, 2, 3), pair_cost(0, 2, 1, 3), pair_cost(0, 3, 1, 2)]
            .into_iter()
            .fold(f64::INFINITY, f64::min);

        let mut four = start.clone();
        hill_climb(&mut four, false, 100);
        assert_eq!(four.nodes, start.nodes, "no child–grandchild rotation improves this tree");

        let mut six = start.clone();
        hill_climb(&mut six, true, 100);
        six.validate(&scene).unwrap();
        let [l, r] = six.nodes[0].children().unwrap();
        let got = area(&six.nodes[l as usize].bounds) + area(&six.nodes[r as usize].bounds);
        assert!((got - best_pairing).abs() <= 1e-9 * best_pairing, "{got} vs the best pairing {best_pairing}");
        let leaf_tri = |i: u32| six.leaf_refs(&six.nodes[i as usize])[0].tri;
        let mut pairs: Vec<[u32; 2]> = [l, r]
            .iter()
            .map(|&c| {
                let [a, b] = six.nodes[c as usize].children().unwrap();
                let mut p = [leaf_tri(a), leaf_tri(b)];
                p.sort_unstable();
                p
            })
            .collect();
        pairs.sort_unstable();
        assert_eq!(pairs, vec![[0, 2], [1, 3]]);
    }

    #[test]
    fn hill_climb_never_increases_and_reaches_a_local_optimum() {
        for seed in 0..5 {
            let mut bvh = random_tree(200, seed);
            let before = sah_sum(&bvh, 1.2, 1.0);
            let passes = hill_climb(&mut bvh, seed % 2 == 0, 1000);
            let after = sah_sum(&bvh, 1.2, 1.0);
            assert!(after < before, "seed {seed}: {after} !< {before}");
            assert!(passes < 1000);
            let rotations = Rotation::enabled(seed % 2 == 0);
            for n in 0..bvh.nodes.len() as u32 {
                assert!(best_rotation(&bvh.nodes, n, rotations).is_none());
            }
        }
    }

    #[test]
    fn anneal_is_deterministic_and_improves_a_random_tree() {
        let schedule = AnnealSchedule {
            initial_temperature: 1.0,
            cooling: 0.9,
            steps_per_node: 30.0,
            seed: 5,
            grandchild_swaps: true,
            subtree_inner_nodes: 16,
        };
        let start = random_tree(300, 3);
        let mut a = start.clone();
        let mut b = start.clone();
        anneal(&mut a, &schedule, 1.2, 1.0);
        anneal(&mut b, &schedule, 1.2, 1.0);
        assert_eq!(a.nodes, b.nodes);
        assert!(sah_sum(&a, 1.2, 1.0) < sah_sum(&start, 1.2, 1.0));
        let mut c = start.clone();
        anneal(&mut c, &AnnealSchedule { seed: 6, ..schedule }, 1.2, 1.0);
        assert_ne!(a.nodes, c.nodes);
    }

    #[test]
    fn params_are_range_checked() {
        assert!(AnnealParams::default().check("anneal").is_ok());
        assert!(HillClimbParams::default().check("hill_climb").is_ok());
        for p in [
            AnnealParams { initial_temperature: -1.0, ..Default::default() },
            AnnealParams { cooling: 0.0, ..Default::default() },
            AnnealParams { cooling: 1.5, ..Default::default() },
            AnnealParams { steps_per_node: -1.0, ..Default::default() },
            AnnealParams { c_inn: 0.0, ..Default::default() },
            AnnealParams { subtree_inner_nodes: MAX_SUBTREE_INNER_NODES + 1, ..Default::default() },
        ] {
            assert!(p.check("anneal").is_err(), "{p:?}");
        }
        assert!(HillClimbParams { max_passes: 0, ..Default::default() }.check("hill_climb").is_err());
        let too_big = MAX_SUBTREE_INNER_NODES + 1;
        let e = HillClimbParams { subtree_inner_nodes: too_big, ..Default::default() }.check("hill_climb");
        assert!(e.unwrap_err().to_string().contains("subtree_inner_nodes"));
        for k in [0, 1, MAX_SUBTREE_INNER_NODES] {
            assert!(AnnealParams { subtree_inner_nodes: k, ..Default::default() }.check("anneal").is_ok());
            assert!(HillClimbParams { subtree_inner_nodes: k, ..Default::default() }.check("hill_climb").is_ok());
        }
    }

    /// The node set of every cut subtree (its root's whole subtree), sorted.
    fn subtree_node_sets(nodes: &[Node], cut: &Cut) -> Vec<Vec<u32>> {
        cut.roots
            .iter()
            .map(|&root| {
                let mut set = Vec::new();
                let mut stack = vec![root];
                while let Some(i) = stack.pop() {
                    set.push(i);
                    if let Some([l, r]) = nodes[i as usize].children() {
                        stack.extend([l, r]);
                    }
                }
                set.sort_unstable();
                set
            })
            .collect()
    }

    fn lbvh_of(scene: &Scene) -> Bvh {
        Lbvh::new(LbvhParams::default()).build(scene).unwrap()
    }

    /// Annealing by units keeps a valid, refitted tree, never relinks a cut root from the top
    /// (every cut subtree keeps its nodes, hence its leaves), changes the SAH by exactly the
    /// sum of the ΔSAH it predicted, and improves poor start trees.
    #[test]
    fn anneal_by_units_keeps_the_cut_and_predicts_its_sah_change() {
        let soup = bvhq_core::testing::random_soup(2500, 0.1, 7);
        let clusters = bvhq_core::testing::clustered(10, 150, 8);
        let starts = [
            ("random soup", random_tree_over(&soup, 1), &soup),
            ("random clusters", random_tree_over(&clusters, 2), &clusters),
            ("lbvh soup", lbvh_of(&soup), &soup),
        ];
        for (name, start, scene) in &starts {
            for k in [0u32, 16, 100, u32::MAX >> 6] {
                let schedule = AnnealSchedule {
                    initial_temperature: 0.3,
                    cooling: 0.9,
                    steps_per_node: 30.0,
                    seed: 3,
                    grandchild_swaps: k % 2 == 0,
                    subtree_inner_nodes: k,
                };
                let cut = Cut::new(&start.nodes, k);
                if k == 16 {
                    assert!(cut.roots.len() > 50 && cut.top.len() > 20, "{name}: too few units");
                }
                let before_sets = subtree_node_sets(&start.nodes, &cut);
                let mut tree = start.clone();
                let (accepted, predicted) = anneal_stats(&mut tree, &schedule, 1.2, 1.0);
                assert!(accepted > 100, "{name} K {k}: the case tests nothing");
                tree.validate(scene).unwrap();
                let mut refitted = tree.clone();
                refitted.refit();
                assert_eq!(refitted.nodes, tree.nodes, "{name} K {k}: boxes not refitted");
                assert_eq!(subtree_node_sets(&tree.nodes, &cut), before_sets, "{name} K {k}: a cut subtree changed");
                for (&root, &inner) in cut.roots.iter().zip(&cut.root_inner) {
                    assert_eq!(tree.nodes[root as usize].bounds, start.nodes[root as usize].bounds);
                    assert_eq!(crate::optimize::subtrees::subtree_inner_counts(&tree.nodes)[root as usize], inner);
                }
                let (sah_before, sah_after) = (sah(start), sah(&tree));
                let full = sah_after - sah_before;
                assert!(
                    (full - predicted).abs() <= 1e-9 * sah_before,
                    "{name} K {k}: SAH changed by {full}, predicted {predicted}"
                );
                if name.starts_with("random") {
                    assert!(sah_after < 0.8 * sah_before, "{name} K {k}: {sah_after} vs {sah_before}");
                }
            }
        }
    }

    fn sah(bvh: &Bvh) -> f64 {
        crate::optimize::leaf_collapse::sah(bvh, 1.2, 1.0)
    }

    #[test]
    fn anneal_does_not_depend_on_the_thread_count() {
        let start = random_tree(3000, 4);
        let schedule = AnnealSchedule {
            initial_temperature: 0.5,
            cooling: 0.9,
            steps_per_node: 10.0,
            seed: 9,
            grandchild_swaps: true,
            subtree_inner_nodes: 32,
        };
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| {
                let mut t = start.clone();
                let accepted = anneal(&mut t, &schedule, 1.2, 1.0);
                let passes = hill_climb_by_subtrees(&mut t, true, 1000, 32);
                (t.nodes, accepted, passes)
            })
        };
        let one = run(1);
        assert_eq!(run(2), one);
        assert_eq!(run(3), one);
    }

    /// Climbing by subtrees ends at a local optimum of the whole tree (no improving rotation at
    /// any node, top included), better than a random start; with no cut it is `hill_climb`.
    #[test]
    fn hill_climb_by_subtrees_ends_at_a_local_optimum_of_the_whole_tree() {
        for seed in 0..4 {
            let scene = bvhq_core::testing::random_soup(1500, 0.1, seed);
            let start = random_tree_over(&scene, seed);
            let swaps = seed % 2 == 0;
            for k in [0u32, 8, 64, 5000] {
                let mut tree = start.clone();
                let passes = hill_climb_by_subtrees(&mut tree, swaps, 1000, k);
                assert!(passes < 1000);
                tree.validate(&scene).unwrap();
                assert!(sah(&tree) < 0.8 * sah(&start), "seed {seed} K {k}");
                let rotations = Rotation::enabled(swaps);
                for n in 0..tree.nodes.len() as u32 {
                    assert!(best_rotation(&tree.nodes, n, rotations).is_none(), "seed {seed} K {k}: node {n}");
                }
                if k == 0 {
                    let mut plain = start.clone();
                    hill_climb(&mut plain, swaps, 1000);
                    assert_eq!(plain.nodes, tree.nodes);
                }
            }
        }
    }

    /// Hill climbing as first written: every node of every pass is evaluated.
    fn plain_hill_climb(bvh: &mut Bvh, grandchild_swaps: bool, max_passes: u32) -> u32 {
        let rotations = Rotation::enabled(grandchild_swaps);
        let mut passes = 0;
        while passes < max_passes {
            passes += 1;
            let mut improved = false;
            for n in bvh.bottom_up_order() {
                if let Some((rot, _)) = best_rotation(&bvh.nodes, n, rotations) {
                    apply_rotation(&mut bvh.nodes, n, rot);
                    improved = true;
                }
            }
            if !improved {
                break;
            }
        }
        passes
    }

    /// Skipping clean nodes changes nothing: the dirty-tracking climb equals the plain one,
    /// alone and after the subtree climbs (which mark only the top and unfinished subtrees).
    #[test]
    fn skipping_clean_nodes_equals_evaluating_every_node() {
        for seed in 0..6 {
            let scene = bvhq_core::testing::random_soup(800, 0.1, seed);
            let starts = [random_tree_over(&scene, seed), lbvh_of(&scene)];
            for (s, start) in starts.iter().enumerate() {
                let swaps = seed % 2 == 0;
                for max_passes in [1, 2, 1000] {
                    let (mut a, mut b) = (start.clone(), start.clone());
                    assert_eq!(
                        hill_climb(&mut a, swaps, max_passes),
                        plain_hill_climb(&mut b, swaps, max_passes),
                        "seed {seed} start {s}"
                    );
                    assert_eq!(a.nodes, b.nodes, "seed {seed} start {s} max_passes {max_passes}");
                    for k in [8u32, 50] {
                        let (mut c, mut d) = (start.clone(), start.clone());
                        let passes_c = hill_climb_by_subtrees(&mut c, swaps, max_passes, k);
                        climb_subtrees(&mut d, Rotation::enabled(swaps), max_passes, k);
                        let passes_d = plain_hill_climb(&mut d, swaps, max_passes);
                        assert_eq!((passes_c, &c.nodes), (passes_d, &d.nodes), "seed {seed} start {s} K {k}");
                    }
                }
            }
        }
    }

    /// The annealing kernel's packed rotations are the `Node` rotations, bit for bit, in whole
    /// trees and in a top unit (whose stand-in leaves must not be relinked).
    #[test]
    fn packed_rotations_equal_the_node_rotations() {
        let mut checked = 0;
        for seed in 0..10 {
            let bvh = random_tree(80, seed);
            let cut = Cut::new(&bvh.nodes, 6);
            assert!(cut.top.len() > 2);
            for local in [Local::extract(&bvh.nodes, 0, |_| false), cut.extract(&bvh.nodes, 0)] {
                let packed = Packed::of(&local);
                for n in 0..local.inner {
                    for (k, rot) in Rotation::ALL.into_iter().enumerate() {
                        let a = rotation_area_delta(&local.nodes, n, rot);
                        let b = packed_delta(&packed, local.inner, n, k);
                        assert_eq!(a.map(f64::to_bits), b.map(f64::to_bits), "seed {seed} node {n} {rot:?}");
                        if a.is_none() {
                            continue;
                        }
                        let mut by_nodes = local.clone();
                        apply_rotation(&mut by_nodes.nodes, n, rot);
                        let mut p = packed.clone();
                        packed_apply(&mut p, n, k);
                        let mut by_packed = local.clone();
                        Packed::store(&p, &mut by_packed);
                        assert_eq!(by_packed.nodes, by_nodes.nodes, "seed {seed} node {n} {rot:?}");
                        checked += 1;
                    }
                }
            }
        }
        assert!(checked > 1000, "{checked}");
    }

    #[test]
    fn skipping_the_exponential_gives_the_same_answer() {
        let mut rng = Rng::new(11);
        for k in 0..200_000u64 {
            let raw = if k % 3 == 0 { rng.next_u64() >> (rng.below(64)) } else { rng.next_u64() };
            let x = [0.0, 1e-3, 1.0, 20.0, 36.0, 37.0, 39.99, 40.0, 45.0, 700.0, 800.0][k as usize % 11];
            assert_eq!(accept_worse(raw, x), Rng::unit_f64_of(raw) < (-x).exp(), "raw {raw} x {x}");
        }
    }
}
