//! Tree rotations: Kensler, *Tree Rotations for Improving Bounding Volume Hierarchies*
//! (IEEE RT 2008), by hill climbing (`hill_climb`) and by simulated annealing (`anneal`), both
//! started from LBVH and ended with the SAH leaf collapse. C_inn = 1.2, C_tri = 1.0.
//!
//! A rotation at node n swaps one child with one grandchild on the other side (L↔RL, L↔RR,
//! R↔LL, R↔LR), or two grandchildren (LL↔RL, LL↔RR; `grandchild_swaps`, on by default). Aila
//! et al. 2013 do not say which of the two sets they used; we use all six because that
//! reproduces their Table 3: on the Stanford dragon (871K triangles, LBVH start equal to
//! theirs: 71.99 vs 71.97) hill climbing ends at SAH 62.40 with six rotations and 64.74 with
//! four (paper: 62.04), annealing at 61.89 with six and 64.17 with four (paper: 63.28); the
//! same holds whatever the pass order (top-down passes: 61.91 vs 65.22). Only the boxes of n's
//! children change, so ΔSAH = C_inn·(ΣA_new − ΣA_old)/A_root is computed from the affected
//! boxes alone.
//!
//! Hill climbing: passes over the nodes bottom-up; at each node the rotation of largest SAH
//! decrease is applied; until a pass improves nothing (or `max_passes`).
//!
//! Annealing (Kensler's schedule is not given in enough detail; ours, documented as
//! parameters): `steps_per_node` × (inner nodes) steps, each a uniformly random inner node
//! and one of the rotations uniformly; accepted if ΔSAH < 0, else with probability
//! exp(−ΔSAH/T). T starts at `initial_temperature` × SAH(start) / (inner nodes) — a multiple
//! of the average SAH share of one inner node, so it means the same on every scene size — and
//! is multiplied by `cooling` after every sweep of (inner nodes) steps. Defaults: 0.3, 0.99,
//! 300 sweeps (T ends at 0.99^300 ≈ 5% of T0), seed 1, then a hill climb to the local
//! optimum (chosen on soups, clusters and spheres of 2K triangles: hotter starts end worse
//! than the LBVH start within this budget, colder ones are barely better than hill climbing).
//! Deterministic for a fixed seed. Both builders return the LBVH start (collapsed) instead of
//! the result in the rare case that the collapse makes the rotated tree the costlier one, and
//! record that in `BuildInfo::kept_start_tree` (`optimize::optimise_from_start`).

use crate::builders::lbvh::{Lbvh, LbvhParams};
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

/// Kensler's hill climbing in place: bottom-up passes applying the best improving rotation at
/// each node, until a pass changes nothing or after `max_passes`. Returns the passes made.
pub fn hill_climb(bvh: &mut Bvh, grandchild_swaps: bool, max_passes: u32) -> u32 {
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

/// The annealing schedule (see the module notes).
#[derive(Clone, Debug)]
pub struct AnnealSchedule {
    /// T0, in SAH units.
    pub initial_temperature: f64,
    /// Factor applied to T after every sweep, in (0, 1].
    pub cooling: f64,
    /// Steps as a multiple of the inner-node count.
    pub steps_per_node: f64,
    /// Seed of the proposal and acceptance draws.
    pub seed: u64,
    /// Also propose the two grandchild–grandchild swaps.
    pub grandchild_swaps: bool,
}

/// Simulated annealing over rotations in place (without the final hill climb). Returns the
/// number of accepted rotations.
///
/// Each step is a few dependent loads at a random place of a tree far larger than the caches
/// (node, children, grandchildren), so the loop is bound by memory latency. The random stream
/// does not depend on the tree, only on how many draws each step takes (two, or three when a
/// worsening rotation is tested for acceptance), so `Lookahead` draws the stream ahead and
/// prefetches the node (and its children) that every future position would pick if it were a
/// node draw. The draws and their use are exactly those of the plain loop (tested against it).
pub fn anneal(bvh: &mut Bvh, schedule: &AnnealSchedule, c_inn: f64, c_tri: f64) -> u64 {
    let inner: Vec<u32> = (0..bvh.nodes.len() as u32).filter(|&i| !bvh.nodes[i as usize].is_leaf()).collect();
    let root_area = bvh.root().bounds.surface_area_f64();
    if inner.is_empty() || root_area <= 0.0 {
        return 0;
    }
    let sah = crate::optimize::leaf_collapse::sah(bvh, c_inn, c_tri);
    let per_sweep = inner.len() as u64;
    let total = (schedule.steps_per_node * per_sweep as f64).round() as u64;
    let rotations = Rotation::enabled(schedule.grandchild_swaps);
    let mut temperature = schedule.initial_temperature * sah / per_sweep as f64;
    let mut stream = Lookahead::new(Rng::new(schedule.seed), &inner, rotations);
    let mut accepted = 0;
    for step in 0..total {
        if step > 0 && step % per_sweep == 0 {
            temperature *= schedule.cooling;
        }
        let n = inner[Rng::below_of(stream.next(&bvh.nodes), per_sweep) as usize];
        let rot = rotations[Rng::below_of(stream.next(&bvh.nodes), rotations.len() as u64) as usize];
        let Some(d) = rotation_area_delta(&bvh.nodes, n, rot) else { continue };
        let dsah = c_inn * d / root_area;
        let accept = dsah < 0.0
            || (temperature > 0.0 && Rng::unit_f64_of(stream.next(&bvh.nodes)) < (-dsah / temperature).exp());
        if accept {
            apply_rotation(&mut bvh.nodes, n, rot);
            accepted += 1;
        }
    }
    accepted
}

/// Raw draws handed out in `Rng` order while the stream runs `LOOKAHEAD` draws ahead; for every
/// future draw, read as a node draw, the `inner` entry is prefetched `LOOKAHEAD` ahead, the node
/// halfway, its children a quarter and the grandchildren the following rotation draw would read
/// an eighth ahead (hints only: a rotation in between can make them stale; results never
/// change). `LOOKAHEAD = 32` measured best on the dragon (16: 2.2×, 64: 1.5×, 128: 1.7× the
/// time of 32, on a noisy shared machine).
struct Lookahead<'a> {
    rng: Rng,
    ring: [u64; LOOKAHEAD],
    /// Ring slot of the next draw to hand out.
    head: usize,
    inner: &'a [u32],
    /// Rotations in use (the next draw after a node draw picks one of them).
    rotation_count: u64,
}

const LOOKAHEAD: usize = 32;

impl<'a> Lookahead<'a> {
    fn new(mut rng: Rng, inner: &'a [u32], rotations: &[Rotation]) -> Self {
        let ring = std::array::from_fn(|_| rng.next_u64());
        Lookahead { rng, ring, head: 0, inner, rotation_count: rotations.len() as u64 }
    }

    #[inline]
    fn node_of(&self, raw: u64) -> u32 {
        self.inner[Rng::below_of(raw, self.inner.len() as u64) as usize]
    }

    /// The next raw draw of the stream.
    #[inline]
    fn next(&mut self, nodes: &[Node]) -> u64 {
        let value = self.ring[self.head];
        let far = self.rng.next_u64();
        self.ring[self.head] = far;
        self.head = (self.head + 1) % LOOKAHEAD;
        prefetch(&self.inner[Rng::below_of(far, self.inner.len() as u64) as usize]);
        let half = self.node_of(self.ring[(self.head + LOOKAHEAD / 2) % LOOKAHEAD]);
        prefetch_node(nodes, half);
        let quarter = self.node_of(self.ring[(self.head + LOOKAHEAD / 4) % LOOKAHEAD]);
        if let Some([l, r]) = nodes[quarter as usize].children() {
            prefetch_node(nodes, l);
            prefetch_node(nodes, r);
        }
        // an eighth ahead: the grandchildren the rotation drawn next would read
        let at = (self.head + LOOKAHEAD / 8) % LOOKAHEAD;
        let eighth = self.node_of(self.ring[at]);
        if let Some([l, r]) = nodes[eighth as usize].children() {
            let rotation = Rng::below_of(self.ring[(at + 1) % LOOKAHEAD], self.rotation_count);
            let sides: &[u32] = match rotation {
                0 | 1 => &[r],
                2 | 3 => &[l],
                _ => &[l, r],
            };
            for &side in sides {
                if let Some([a, b]) = nodes[side as usize].children() {
                    prefetch_node(nodes, a);
                    prefetch_node(nodes, b);
                }
            }
        }
        value
    }
}

/// A cache hint for the node (both ends: a node may straddle two cache lines).
#[inline(always)]
fn prefetch_node(nodes: &[Node], i: u32) {
    let node = &nodes[i as usize];
    prefetch(node);
    prefetch((node as *const Node as *const u8).wrapping_add(std::mem::size_of::<Node>() - 1));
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

fn check_max_passes(builder: &str, max_passes: u32) -> Result<(), BuildError> {
    if max_passes == 0 {
        return Err(invalid(builder, "max_passes", max_passes, "must be ≥ 1"));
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
            hill_climb(&mut tree, p.grandchild_swaps, p.max_passes);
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
    /// Hill-climb to the local optimum after annealing.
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
        };
        let collapse = LeafCollapse::capped(p.c_inn, p.c_tri, p.max_leaf_size);
        Ok(optimise_from_start(scene, Self::NAME, self.to_json(), start, collapse, |start| {
            let mut tree = start.clone();
            anneal(&mut tree, &schedule, p.c_inn, p.c_tri);
            if p.final_hill_climb {
                hill_climb(&mut tree, p.grandchild_swaps, 1000);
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
        let scene = bvhq_core::testing::random_soup(n, 0.2, seed);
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
        let mut bvh = Bvh { nodes, refs, info: BuildInfo::manual(&scene) };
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

    /// The annealing loop as written first (draws straight from `Rng`, no lookahead).
    fn plain_anneal(bvh: &mut Bvh, schedule: &AnnealSchedule, c_inn: f64, c_tri: f64) -> u64 {
        let inner: Vec<u32> = (0..bvh.nodes.len() as u32).filter(|&i| !bvh.nodes[i as usize].is_leaf()).collect();
        let root_area = bvh.root().bounds.surface_area_f64();
        let sah = crate::optimize::leaf_collapse::sah(bvh, c_inn, c_tri);
        let per_sweep = inner.len() as u64;
        let total = (schedule.steps_per_node * per_sweep as f64).round() as u64;
        let rotations = Rotation::enabled(schedule.grandchild_swaps);
        let mut temperature = schedule.initial_temperature * sah / per_sweep as f64;
        let mut rng = Rng::new(schedule.seed);
        let mut accepted = 0;
        for step in 0..total {
            if step > 0 && step % per_sweep == 0 {
                temperature *= schedule.cooling;
            }
            let n = inner[rng.below(per_sweep) as usize];
            let rot = rotations[rng.below(rotations.len() as u64) as usize];
            let Some(d) = rotation_area_delta(&bvh.nodes, n, rot) else { continue };
            let dsah = c_inn * d / root_area;
            if dsah < 0.0 || (temperature > 0.0 && rng.f64() < (-dsah / temperature).exp()) {
                apply_rotation(&mut bvh.nodes, n, rot);
                accepted += 1;
            }
        }
        accepted
    }

    #[test]
    fn raw_draw_helpers_equal_rng() {
        let mut a = Rng::new(42);
        let mut b = a.clone();
        for k in 1..2000u64 {
            assert_eq!(Rng::below_of(a.next_u64(), k * 7919), b.below(k * 7919));
            assert_eq!(Rng::unit_f64_of(a.next_u64()).to_bits(), b.f64().to_bits());
        }
    }

    #[test]
    fn prefetching_anneal_equals_the_plain_loop() {
        for (seed, n, t0, swaps) in
            [(1u64, 50usize, 0.3, false), (2, 300, 1.0, true), (3, 700, 0.0, false), (4, 5, 2.0, true)]
        {
            let schedule = AnnealSchedule {
                initial_temperature: t0,
                cooling: 0.95,
                steps_per_node: 20.0,
                seed,
                grandchild_swaps: swaps,
            };
            let start = random_tree(n, seed);
            let (mut a, mut b) = (start.clone(), start.clone());
            let accepted_a = anneal(&mut a, &schedule, 1.2, 1.0);
            let accepted_b = plain_anneal(&mut b, &schedule, 1.2, 1.0);
            assert_eq!(accepted_a, accepted_b, "seed {seed}");
            assert!(accepted_a > 0, "seed {seed}: the case tests nothing");
            assert_eq!(a.nodes, b.nodes, "seed {seed}");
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
        ] {
            assert!(p.check("anneal").is_err(), "{p:?}");
        }
        assert!(HillClimbParams { max_passes: 0, ..Default::default() }.check("hill_climb").is_err());
    }
}
