//! Treelet restructuring: Karras & Aila, *Fast Parallel Construction of High-Quality Bounding
//! Volume Hierarchies* (HPG 2013), "TRBVH". Defaults: treelets of 7 leaves, 3 rounds, γ = 7
//! doubling each round, C_inn = 1.2, C_tri = 1.0; the `treelet` builder starts from LBVH and
//! ends with the SAH leaf collapse (returning the collapsed LBVH, with
//! `BuildInfo::kept_start_tree` set, should the restructured tree come out costlier).
//!
//! A treelet at root R is grown from R's two children by repeatedly expanding the treelet
//! leaf of largest surface area (tree leaves are never expanded: a multi-reference leaf is an
//! unsplittable unit). Dynamic programming over the 2^n subsets S of treelet leaves finds the
//! best binary topology:
//! C(S) = min(C_inn·A(S) + min_P [C(P) + C(S\P)], C_tri·A(S)·N(S)),
//! partitions enumerated as in the paper (δ = (S−1)&S, p = (−δ)&S, p ← (p−δ)&S). We follow
//! Karras & Aila exactly: node costs include the leaf option (so the DP favours topologies
//! that collapse well), treelet leaves carry their subtree's cost, the DP always yields a
//! binary topology, and the actual leaf decision is left to the SAH leaf collapse run after
//! all rounds. The treelet is rebuilt (reusing its inner nodes) only if cheaper.
//!
//! Nodes are processed bottom-up; only nodes with ≥ γ references below them become treelet
//! roots. Parallel: at the start of each round the tree is put in depth-first order, so every
//! subtree is a contiguous slice of the node array; restructuring keeps each subtree's set of
//! node indices, so the two children's slices are processed independently (`rayon::join`)
//! before their parent — deterministic, since disjoint subtrees do not interact.

use crate::builders::lbvh::LbvhParams;
use crate::optimize::{optimise_lbvh, LeafCollapse};
use crate::params::{invalid, BuildError, Params};
use crate::{BuilderParams, ParamBuilder};
use bvhq_core::{Aabb, Bvh, Node, NodeKind, Scene, C_INN, C_TRI};
use serde::{Deserialize, Serialize};

/// Parameters of treelet restructuring (Karras & Aila 2013), shared by `treelet` and
/// `streelet`.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TreeletParams {
    /// Leaves per treelet (3..=12; the paper uses 7).
    pub treelet_leaves: u32,
    /// Optimisation rounds over the whole tree (≥ 1; the paper uses 3).
    pub rounds: u32,
    /// Minimum references below a treelet root in the first round, doubled each round (≥ 1;
    /// the paper uses 7).
    pub gamma: u32,
    /// SAH cost of an inner node (the paper's C_inn).
    pub c_inn: f64,
    /// SAH cost of one triangle test (the paper's C_tri).
    pub c_tri: f64,
}

impl Default for TreeletParams {
    fn default() -> Self {
        TreeletParams { treelet_leaves: 7, rounds: 3, gamma: 7, c_inn: C_INN, c_tri: C_TRI }
    }
}

impl TreeletParams {
    /// Range checks, naming `builder` in the error.
    pub fn check(&self, builder: &str) -> Result<(), BuildError> {
        if !(3..=12).contains(&self.treelet_leaves) {
            return Err(invalid(builder, "treelet_leaves", self.treelet_leaves, "must be in 3..=12"));
        }
        if !(1..=64).contains(&self.rounds) {
            return Err(invalid(builder, "rounds", self.rounds, "must be in 1..=64"));
        }
        if self.gamma == 0 {
            return Err(invalid(builder, "gamma", self.gamma, "must be ≥ 1"));
        }
        check_costs(builder, self.c_inn, self.c_tri)
    }
}

/// Range check shared by the optimisers: finite, positive cost constants.
pub(crate) fn check_costs(builder: &str, c_inn: f64, c_tri: f64) -> Result<(), BuildError> {
    if !(c_inn.is_finite() && c_inn > 0.0) {
        return Err(invalid(builder, "c_inn", c_inn, "must be finite and > 0"));
    }
    if !(c_tri.is_finite() && c_tri > 0.0) {
        return Err(invalid(builder, "c_tri", c_tri, "must be finite and > 0"));
    }
    Ok(())
}

/// Subtrees at least this many nodes large are split over two rayon tasks.
const PARALLEL_NODES: u32 = 1 << 13;

/// Restructures `bvh` in place by treelet rounds (see the module notes). Leaves and their
/// references are untouched; the result is in depth-first order. `params` must have passed
/// [`TreeletParams::check`].
pub fn optimize_treelets(bvh: &mut Bvh, _scene: &Scene, params: &TreeletParams) {
    let n_leaves = params.treelet_leaves.clamp(2, 12) as usize;
    for round in 0..params.rounds {
        bvh.reorder_depth_first();
        if bvh.nodes.len() < 5 {
            break;
        }
        let gamma = params.gamma.saturating_mul(1u32.checked_shl(round).unwrap_or(u32::MAX)).max(1);
        let (sizes, mut counts, mut costs) = subtree_tables(bvh, params.c_inn, params.c_tri);
        let ctx = Context { sizes: &sizes, gamma, n_leaves, c_inn: params.c_inn, c_tri: params.c_tri };
        let mut scratch = Scratch::new(n_leaves);
        process_subtree(&mut bvh.nodes, &mut counts, &mut costs, 0, &ctx, &mut scratch);
    }
    bvh.reorder_depth_first();
}

/// Per node: subtree size in nodes, references below, and the collapse-aware cost
/// C(n) = min(C_inn·A + C(l) + C(r), C_tri·A·N) (a leaf: C_tri·A·N).
fn subtree_tables(bvh: &Bvh, c_inn: f64, c_tri: f64) -> (Vec<u32>, Vec<u32>, Vec<f64>) {
    let n = bvh.nodes.len();
    let (mut sizes, mut counts, mut costs) = (vec![0u32; n], vec![0u32; n], vec![0f64; n]);
    for i in bvh.bottom_up_order() {
        let i = i as usize;
        let node = &bvh.nodes[i];
        let area = node.bounds.surface_area_f64();
        match node.kind {
            NodeKind::Leaf { count, .. } => {
                sizes[i] = 1;
                counts[i] = count;
                costs[i] = c_tri * area * count as f64;
            }
            NodeKind::Inner { left, right } => {
                let (l, r) = (left as usize, right as usize);
                sizes[i] = 1 + sizes[l] + sizes[r];
                counts[i] = counts[l] + counts[r];
                costs[i] = (c_inn * area + costs[l] + costs[r]).min(c_tri * area * counts[i] as f64);
            }
        }
    }
    (sizes, counts, costs)
}

struct Context<'a> {
    /// Subtree sizes at the start of the round (indexed globally).
    sizes: &'a [u32],
    gamma: u32,
    n_leaves: usize,
    c_inn: f64,
    c_tri: f64,
}

/// Work arrays of one treelet DP, indexed by leaf subset.
struct Scratch {
    boxes: Vec<Aabb>,
    areas: Vec<f64>,
    counts: Vec<u32>,
    costs: Vec<f64>,
    best_split: Vec<u32>,
}

impl Scratch {
    fn new(n_leaves: usize) -> Scratch {
        let m = 1usize << n_leaves;
        Scratch {
            boxes: vec![Aabb::EMPTY; m],
            areas: vec![0.0; m],
            counts: vec![0; m],
            costs: vec![0.0; m],
            best_split: vec![0; m],
        }
    }
}

/// Processes the subtree whose root has global index `base`; `nodes`, `counts` and `costs`
/// are the slices of exactly that subtree's (contiguous, depth-first) index range.
fn process_subtree(
    nodes: &mut [Node],
    counts: &mut [u32],
    costs: &mut [f64],
    base: u32,
    ctx: &Context,
    scratch: &mut Scratch,
) {
    let NodeKind::Inner { .. } = nodes[0].kind else { return };
    // Depth-first order: the left child follows its parent, the right child follows the
    // left subtree. Sizes are from the start of the round: nothing in this range changed yet.
    let left_size = ctx.sizes[base as usize + 1] as usize;
    let (_, rest) = nodes.split_at_mut(1);
    let (left_nodes, right_nodes) = rest.split_at_mut(left_size);
    let (_, rest_counts) = counts.split_at_mut(1);
    let (left_counts, right_counts) = rest_counts.split_at_mut(left_size);
    let (_, rest_costs) = costs.split_at_mut(1);
    let (left_costs, right_costs) = rest_costs.split_at_mut(left_size);
    let left_base = base + 1;
    let right_base = base + 1 + left_size as u32;
    if ctx.sizes[base as usize] >= PARALLEL_NODES {
        rayon::join(
            || process_subtree(left_nodes, left_counts, left_costs, left_base, ctx, scratch),
            || {
                let mut own = Scratch::new(ctx.n_leaves);
                process_subtree(right_nodes, right_counts, right_costs, right_base, ctx, &mut own)
            },
        );
    } else {
        process_subtree(left_nodes, left_counts, left_costs, left_base, ctx, scratch);
        process_subtree(right_nodes, right_counts, right_costs, right_base, ctx, scratch);
    }
    if counts[0] >= ctx.gamma {
        restructure_treelet(nodes, counts, costs, base, ctx, scratch);
    }
}

/// Forms the treelet rooted at `base` and rebuilds it with the DP's topology if cheaper.
fn restructure_treelet(
    nodes: &mut [Node],
    counts: &mut [u32],
    costs: &mut [f64],
    base: u32,
    ctx: &Context,
    scratch: &mut Scratch,
) {
    let local = |g: u32| (g - base) as usize;
    let [l, r] = nodes[0].children().expect("treelet root is inner");
    let mut leaves: Vec<u32> = vec![l, r];
    let mut inner: Vec<u32> = vec![base];
    while leaves.len() < ctx.n_leaves {
        // the expandable treelet leaf of largest area (first on ties)
        let mut pick: Option<(usize, f64)> = None;
        for (k, &g) in leaves.iter().enumerate() {
            let node = &nodes[local(g)];
            if !node.is_leaf() {
                let a = node.bounds.surface_area_f64();
                if pick.is_none_or(|(_, best)| a > best) {
                    pick = Some((k, a));
                }
            }
        }
        let Some((k, _)) = pick else { break };
        let g = leaves[k];
        let [a, b] = nodes[local(g)].children().expect("expanded node is inner");
        leaves[k] = a;
        leaves.push(b);
        inner.push(g);
    }
    if leaves.len() < 3 {
        return;
    }
    let leaf_boxes: Vec<Aabb> = leaves.iter().map(|&g| nodes[local(g)].bounds).collect();
    let leaf_costs: Vec<f64> = leaves.iter().map(|&g| costs[local(g)]).collect();
    let leaf_counts: Vec<u32> = leaves.iter().map(|&g| counts[local(g)]).collect();
    let best = treelet_dp(&leaf_boxes, &leaf_costs, &leaf_counts, ctx.c_inn, ctx.c_tri, scratch);
    let old = costs[0];
    if best.is_nan() || best >= old - 1e-12 * old.abs() {
        return;
    }
    // Rebuild: the root keeps its index, the other inner nodes are reused in order.
    let full = (1u32 << leaves.len()) - 1;
    let mut free = inner[1..].iter().copied();
    let mut stack: Vec<(u32, u32)> = vec![(full, base)];
    while let Some((set, g)) = stack.pop() {
        let part = scratch.best_split[set as usize];
        let mut child = [0u32; 2];
        for (c, sub) in [part, set ^ part].into_iter().enumerate() {
            child[c] = if sub.count_ones() == 1 {
                leaves[sub.trailing_zeros() as usize]
            } else {
                let h = free.next().expect("a binary treelet of k leaves has k − 1 inner nodes");
                stack.push((sub, h));
                h
            };
        }
        let i = local(g);
        nodes[i] = Node::inner(scratch.boxes[set as usize], child[0], child[1]);
        counts[i] = scratch.counts[set as usize];
        costs[i] = scratch.costs[set as usize];
    }
}

/// The treelet DP over the leaf subsets: fills `scratch` (boxes, areas, counts, costs and the
/// best split of every subset) and returns the cost of the whole set.
fn treelet_dp(
    leaf_boxes: &[Aabb],
    leaf_costs: &[f64],
    leaf_counts: &[u32],
    c_inn: f64,
    c_tri: f64,
    scratch: &mut Scratch,
) -> f64 {
    let m = leaf_boxes.len();
    let full = (1u32 << m) - 1;
    let s = scratch;
    for set in 1..=full {
        let low = set.trailing_zeros() as usize;
        let rest = set & (set - 1);
        let i = set as usize;
        if rest == 0 {
            s.boxes[i] = leaf_boxes[low];
            s.counts[i] = leaf_counts[low];
            s.areas[i] = leaf_boxes[low].surface_area_f64();
            s.costs[i] = leaf_costs[low];
            continue;
        }
        s.boxes[i] = s.boxes[rest as usize].union(&leaf_boxes[low]);
        s.counts[i] = s.counts[rest as usize] + leaf_counts[low];
        s.areas[i] = s.boxes[i].surface_area_f64();
        // Karras & Aila's enumeration: every nonempty subset p of δ (S without its lowest
        // element) once, so each unordered partition {p, S\p} is seen exactly once.
        let delta = rest;
        let mut p = delta.wrapping_neg() & set;
        let (mut best, mut best_p) = (f64::INFINITY, delta);
        while p != 0 {
            let c = s.costs[p as usize] + s.costs[(set ^ p) as usize];
            if c < best {
                best = c;
                best_p = p;
            }
            p = p.wrapping_sub(delta) & set;
        }
        let area = s.areas[i];
        s.costs[i] = (c_inn * area + best).min(c_tri * area * s.counts[i] as f64);
        s.best_split[i] = best_p;
    }
    s.costs[full as usize]
}

/// Parameters of the `treelet` builder: LBVH start, [`TreeletParams`], SAH leaf collapse.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TreeletBuilderParams {
    /// Leaves per treelet (see [`TreeletParams::treelet_leaves`]).
    pub treelet_leaves: u32,
    /// Optimisation rounds (see [`TreeletParams::rounds`]).
    pub rounds: u32,
    /// Minimum references below a treelet root (see [`TreeletParams::gamma`]).
    pub gamma: u32,
    /// Leaf-size cap of the final SAH leaf collapse, 0 = uncapped.
    pub max_leaf_size: u32,
    /// SAH cost of an inner node (the paper's C_inn), for the restructuring and the collapse.
    pub c_inn: f64,
    /// SAH cost of one triangle test (the paper's C_tri), for the restructuring and the collapse.
    pub c_tri: f64,
    /// The LBVH start.
    pub lbvh: LbvhParams,
}

impl Default for TreeletBuilderParams {
    fn default() -> Self {
        let t = TreeletParams::default();
        TreeletBuilderParams {
            treelet_leaves: t.treelet_leaves,
            rounds: t.rounds,
            gamma: t.gamma,
            max_leaf_size: 0,
            c_inn: t.c_inn,
            c_tri: t.c_tri,
            lbvh: LbvhParams::default(),
        }
    }
}

impl TreeletBuilderParams {
    /// The parameters of the restructuring itself.
    pub fn treelet(&self) -> TreeletParams {
        TreeletParams {
            treelet_leaves: self.treelet_leaves,
            rounds: self.rounds,
            gamma: self.gamma,
            c_inn: self.c_inn,
            c_tri: self.c_tri,
        }
    }
}

impl Params for TreeletBuilderParams {
    fn check(&self, builder: &str) -> Result<(), BuildError> {
        self.treelet().check(builder)?;
        self.lbvh.check(builder)
    }
}

/// The `treelet` builder.
pub type Treelet = ParamBuilder<TreeletBuilderParams>;

impl BuilderParams for TreeletBuilderParams {
    const NAME: &'static str = "treelet";

    fn build_checked(&self, scene: &Scene) -> Result<Bvh, BuildError> {
        let collapse = LeafCollapse::capped(self.c_inn, self.c_tri, self.max_leaf_size);
        let treelet = self.treelet();
        optimise_lbvh(scene, Self::NAME, self.to_json(), &self.lbvh, collapse, |tree| {
            optimize_treelets(tree, scene, &treelet);
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bvhq_core::{rng::Rng, Vec3};

    /// The cost of the best topology by explicit enumeration of every binary tree over the
    /// leaf set (no shared subproblems).
    fn brute_force(set: u32, boxes: &[Aabb], costs: &[f64], counts: &[u32], c_inn: f64, c_tri: f64) -> f64 {
        if set.count_ones() == 1 {
            return costs[set.trailing_zeros() as usize];
        }
        let mut bounds = Aabb::EMPTY;
        let mut n = 0;
        for k in 0..boxes.len() {
            if set >> k & 1 == 1 {
                bounds.grow_aabb(&boxes[k]);
                n += counts[k];
            }
        }
        let area = bounds.surface_area_f64();
        let mut best = f64::INFINITY;
        // every ordered split (each unordered one twice): plain, no tricks
        for p in 1..set {
            if p & set == p {
                let c = brute_force(p, boxes, costs, counts, c_inn, c_tri)
                    + brute_force(set ^ p, boxes, costs, counts, c_inn, c_tri);
                best = best.min(c);
            }
        }
        (c_inn * area + best).min(c_tri * area * n as f64)
    }

    #[test]
    fn dp_equals_brute_force_on_up_to_five_leaves() {
        let mut rng = Rng::new(11);
        for trial in 0..300 {
            let m = 2 + trial % 4; // 2..=5 leaves
            let boxes: Vec<Aabb> = (0..m)
                .map(|_| {
                    let c = Vec3::new(rng.f32(), rng.f32(), rng.f32()) * 4.0;
                    let e = Vec3::new(rng.f32(), rng.f32(), rng.f32()) * if trial % 3 == 0 { 0.1 } else { 2.0 };
                    Aabb::new(c, c + e)
                })
                .collect();
            let counts: Vec<u32> = (0..m).map(|_| 1 + rng.below(4) as u32).collect();
            // subtree costs: between a single-leaf cost and something larger
            let costs: Vec<f64> =
                (0..m).map(|k| boxes[k].surface_area_f64() * counts[k] as f64 * (0.5 + rng.f64())).collect();
            let (c_inn, c_tri) = if trial % 2 == 0 { (1.2, 1.0) } else { (0.3, 2.0) };
            let mut scratch = Scratch::new(5);
            let dp = treelet_dp(&boxes, &costs, &counts, c_inn, c_tri, &mut scratch);
            let bf = brute_force((1 << m) - 1, &boxes, &costs, &counts, c_inn, c_tri);
            assert!((dp - bf).abs() <= 1e-9 * bf.abs().max(1.0), "trial {trial}: dp {dp} vs brute force {bf}");
        }
    }

    #[test]
    fn partition_enumeration_sees_each_split_once() {
        for set in 1u32..64 {
            if set.count_ones() < 2 {
                continue;
            }
            let delta = set & (set - 1);
            let mut p = delta.wrapping_neg() & set;
            let mut seen = Vec::new();
            while p != 0 {
                assert_eq!(p & set, p);
                assert!(p != set);
                seen.push(p.min(set ^ p));
                p = p.wrapping_sub(delta) & set;
            }
            let n = seen.len();
            seen.sort_unstable();
            seen.dedup();
            assert_eq!(seen.len(), n);
            assert_eq!(n, (1usize << (set.count_ones() - 1)) - 1);
        }
    }

    #[test]
    fn params_are_range_checked() {
        assert!(TreeletParams::default().check("treelet").is_ok());
        let bad = [
            TreeletParams { treelet_leaves: 2, ..Default::default() },
            TreeletParams { treelet_leaves: 13, ..Default::default() },
            TreeletParams { rounds: 0, ..Default::default() },
            TreeletParams { gamma: 0, ..Default::default() },
            TreeletParams { c_inn: -1.0, ..Default::default() },
            TreeletParams { c_tri: f64::NAN, ..Default::default() },
        ];
        for p in bad {
            assert!(p.check("treelet").is_err(), "{p:?}");
        }
    }
}
