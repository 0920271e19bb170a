//! Tree rotations: Kensler, *Tree Rotations for Improving Bounding Volume Hierarchies*
//! (IEEE RT 2008), by hill climbing (`hill_climb`, here) and by simulated annealing (`anneal`,
//! in `optimize::anneal`), both started from LBVH and ended with the SAH leaf collapse.
//! C_inn = 1.2, C_tri = 1.0. This module holds the rotations, the climbs and the `hill_climb`
//! builder; `optimize::anneal` uses its rotations and climbs.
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
//! ΔSAH as in `optimize::anneal`, from the whole tree's SAH and root area), with steps and
//! sweeps counted in its own inner nodes; a unit's result depends only on its nodes and its
//! seed, so the tree is the same for any thread count (tested, tree bytes on 1, 2 and 3
//! threads). K = 0 makes the whole tree one unit (sequential). Timings and what was tried:
//! docs/performance.md.
//!
//! The final hill climb of `anneal`, and the `hill_climb` builder (same K): every cut subtree
//! is climbed to its local optimum on a local copy, in parallel, then the whole tree is
//! climbed sequentially to a local optimum (the top and the rotations that relink a cut
//! root). The sequential climb evaluates only the nodes whose neighbourhood changed since they
//! were last found without an improving rotation, which gives exactly the classic pass over
//! every node (tested against it) in a fraction of the time.
//!
//! K: default 2048 (`DEFAULT_SUBTREE_INNER_NODES`, for both builders); its measurements on the
//! dragon, with annealing, are in the module notes of `optimize::anneal`.
//!
//! Hill climbing: passes over the nodes bottom-up; at each node the rotation of largest SAH
//! decrease is applied; until a pass improves nothing (or `max_passes`, per unit and for the
//! whole tree).
//!
//! Both builders return the LBVH start (collapsed) instead of the result in the rare case that
//! the collapse makes the rotated tree the costlier one, and record that in
//! `BuildInfo::kept_start_tree` (`optimize::optimise_from_start`).

use crate::builders::lbvh::LbvhParams;
use crate::optimize::subtrees::Cut;
use crate::optimize::treelet::check_costs;
use crate::optimize::{optimise_lbvh, LeafCollapse};
use crate::params::{invalid, BuildError, Params};
use crate::{BuilderParams, ParamBuilder};
use bvhq_core::{parents_of, Aabb, Bvh, Node, NodeKind, Scene, C_INN, C_TRI};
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
    let mut parent = parents_of(nodes);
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

pub(crate) fn check_subtree_inner_nodes(builder: &str, k: u32) -> Result<(), BuildError> {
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
        let collapse = LeafCollapse::capped(p.c_inn, p.c_tri, p.max_leaf_size);
        optimise_lbvh(scene, Self::NAME, self.to_json(), &p.lbvh, collapse, |tree| {
            hill_climb_by_subtrees(tree, p.grandchild_swaps, p.max_passes, p.subtree_inner_nodes);
        })
    }
}

/// Trees and costs shared by the tests of the rotation optimisers (here and `optimize::anneal`).
#[cfg(test)]
pub(crate) mod test_support {
    use crate::builders::lbvh::{Lbvh, LbvhParams};
    use crate::Builder;
    use bvhq_core::{rng::Rng, Aabb, BuildInfo, Bvh, Node, NodeKind, Reference, Scene};

    /// A random tree over random boxes: random splits of a shuffled list.
    pub(crate) fn random_tree(n: usize, seed: u64) -> Bvh {
        random_tree_over(&bvhq_core::testing::random_soup(n, 0.2, seed), seed)
    }

    /// A random tree over the triangles of `scene` (random splits of the triangle list).
    pub(crate) fn random_tree_over(scene: &Scene, seed: u64) -> Bvh {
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

    pub(crate) fn lbvh_of(scene: &Scene) -> Bvh {
        Lbvh::new(LbvhParams::default()).build(scene).unwrap()
    }

    pub(crate) fn sah(bvh: &Bvh) -> f64 {
        crate::optimize::leaf_collapse::sah(bvh, 1.2, 1.0)
    }
}

#[cfg(test)]
mod tests {
    use super::test_support::{lbvh_of, random_tree, random_tree_over, sah};
    use super::*;
    use crate::optimize::leaf_collapse::sah_sum;
    use bvhq_core::{BuildInfo, Reference, Vec3};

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
    fn params_are_range_checked() {
        assert!(HillClimbParams::default().check("hill_climb").is_ok());
        assert!(HillClimbParams { max_passes: 0, ..Default::default() }.check("hill_climb").is_err());
        let too_big = MAX_SUBTREE_INNER_NODES + 1;
        let e = HillClimbParams { subtree_inner_nodes: too_big, ..Default::default() }.check("hill_climb");
        assert!(e.unwrap_err().to_string().contains("subtree_inner_nodes"));
        for k in [0, 1, MAX_SUBTREE_INNER_NODES] {
            assert!(HillClimbParams { subtree_inner_nodes: k, ..Default::default() }.check("hill_climb").is_ok());
        }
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
}
