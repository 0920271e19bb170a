//! Simulated annealing over tree rotations, and the `anneal` builder: Kensler, *Tree Rotations
//! for Improving Bounding Volume Hierarchies* (IEEE RT 2008), annealing as used by Aila, Karras
//! & Laine 2013 (*On Quality Metrics of Bounding Volume Hierarchies*): LBVH start, annealing,
//! a final hill climb, then the SAH leaf collapse. C_inn = 1.2, C_tri = 1.0. The rotations,
//! their ΔSAH, the climbs and how both optimisers run unit by unit: rotations.rs
//! (`optimize::rotations`, module notes); the decomposition into units: `optimize::subtrees`.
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
//! Deterministic for a fixed seed. Like `hill_climb`, the builder returns the LBVH start
//! (collapsed) when the collapse makes the rotated tree the costlier one (`optimize::rotations`).
//!
//! K: default 2048, measured on the dragon (`anneal --threads 2`, SAH after the collapse,
//! build time): K = 1024: 62.04, 13.9 s; 2048: 61.87, 13.9 s; 4096: 61.86, 15.4 s; 8192:
//! 62.00, 16.2 s; seeds 1, 2, 3 at 2048 give 61.87, 61.90, 62.01, so the SAH differences are
//! about the spread of seeds. Smaller K grows the top and the boundaries (more whole-tree
//! passes of the final climb: 19 at 512, 11 at 2048); from 8192 on a unit (16K packed nodes,
//! 512 KB) no longer fits in L2 and the steps slow down.

use crate::builders::lbvh::LbvhParams;
use crate::optimize::rotations::{
    check_subtree_inner_nodes, hill_climb_by_subtrees, Rotation, DEFAULT_SUBTREE_INNER_NODES,
};
use crate::optimize::subtrees::{Cut, Local};
use crate::optimize::treelet::check_costs;
use crate::optimize::{optimise_lbvh, LeafCollapse};
use crate::params::{invalid, BuildError, Params};
use crate::{BuilderParams, ParamBuilder};
use bvhq_core::{rng::Rng, Aabb, Bvh, Node, Scene, C_INN, C_TRI};
use serde::{Deserialize, Serialize};

/// Simulated annealing over rotations in place (without the final hill climb), unit by unit
/// of the cut at `p.subtree_inner_nodes` (see the module notes), in parallel, with the schedule,
/// seed, rotations and costs of `p` (its start tree, final climb and collapse are the
/// builder's). Returns the number of accepted rotations. The tree does not depend on the thread
/// count.
pub fn anneal(bvh: &mut Bvh, p: &AnnealParams) -> u64 {
    anneal_stats(bvh, p).0
}

/// [`anneal`], returning (accepted rotations, Σ predicted ΔSAH of the accepted rotations).
fn anneal_stats(bvh: &mut Bvh, schedule: &AnnealParams) -> (u64, f64) {
    let (c_inn, c_tri) = (schedule.c_inn, schedule.c_tri);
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

/// [`rotation_area_delta`](crate::optimize::rotations::rotation_area_delta) on a unit's packed nodes, `rot` an index into [`Rotation::ALL`]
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

/// [`apply_rotation`](crate::optimize::rotations::apply_rotation) on a unit's packed nodes, for a rotation [`packed_delta`] found to apply.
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
        let collapse = LeafCollapse::capped(p.c_inn, p.c_tri, p.max_leaf_size);
        optimise_lbvh(scene, Self::NAME, self.to_json(), &p.lbvh, collapse, |tree| {
            anneal(tree, p);
            if p.final_hill_climb {
                hill_climb_by_subtrees(tree, p.grandchild_swaps, 1000, p.subtree_inner_nodes);
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::optimize::leaf_collapse::sah_sum;
    use crate::optimize::rotations::test_support::{lbvh_of, random_tree, random_tree_over, sah};
    use crate::optimize::rotations::{apply_rotation, rotation_area_delta, MAX_SUBTREE_INNER_NODES};

    #[test]
    fn anneal_is_deterministic_and_improves_a_random_tree() {
        let schedule = AnnealParams {
            initial_temperature: 1.0,
            cooling: 0.9,
            steps_per_node: 30.0,
            seed: 5,
            grandchild_swaps: true,
            subtree_inner_nodes: 16,
            ..AnnealParams::default()
        };
        let start = random_tree(300, 3);
        let mut a = start.clone();
        let mut b = start.clone();
        anneal(&mut a, &schedule);
        anneal(&mut b, &schedule);
        assert_eq!(a.nodes, b.nodes);
        assert!(sah_sum(&a, 1.2, 1.0) < sah_sum(&start, 1.2, 1.0));
        let mut c = start.clone();
        anneal(&mut c, &AnnealParams { seed: 6, ..schedule.clone() });
        assert_ne!(a.nodes, c.nodes);
    }

    #[test]
    fn params_are_range_checked() {
        assert!(AnnealParams::default().check("anneal").is_ok());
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
        for k in [0, 1, MAX_SUBTREE_INNER_NODES] {
            assert!(AnnealParams { subtree_inner_nodes: k, ..Default::default() }.check("anneal").is_ok());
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
                let schedule = AnnealParams {
                    initial_temperature: 0.3,
                    cooling: 0.9,
                    steps_per_node: 30.0,
                    seed: 3,
                    grandchild_swaps: k % 2 == 0,
                    subtree_inner_nodes: k,
                    ..AnnealParams::default()
                };
                let cut = Cut::new(&start.nodes, k);
                if k == 16 {
                    assert!(cut.roots.len() > 50 && cut.top.len() > 20, "{name}: too few units");
                }
                let before_sets = subtree_node_sets(&start.nodes, &cut);
                let mut tree = start.clone();
                let (accepted, predicted) = anneal_stats(&mut tree, &schedule);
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

    #[test]
    fn anneal_does_not_depend_on_the_thread_count() {
        let start = random_tree(3000, 4);
        let schedule = AnnealParams {
            initial_temperature: 0.5,
            cooling: 0.9,
            steps_per_node: 10.0,
            seed: 9,
            grandchild_swaps: true,
            subtree_inner_nodes: 32,
            ..AnnealParams::default()
        };
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| {
                let mut t = start.clone();
                let accepted = anneal(&mut t, &schedule);
                let passes = hill_climb_by_subtrees(&mut t, true, 1000, 32);
                (t.nodes, accepted, passes)
            })
        };
        let one = run(1);
        assert_eq!(run(2), one);
        assert_eq!(run(3), one);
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
