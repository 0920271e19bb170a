//! Ray-distribution-weighted SAH and EPO: the paper's metrics with its uniform ray model
//! replaced by a sample of the rays that are actually traced.
//!
//! The SAH (Aila, Karras & Laine 2013, Eq. 1) weighs every node by SA(n)/SA(root), the
//! probability that a uniformly distributed line hitting the root box also hits box(n).
//! Bittner & Havran (*RDH: ray distribution heuristics for construction of spatial data
//! structures*, 2009) replace that probability by the fraction of a ray sample that meets
//! the box. For a sample of R ray segments:
//!
//! - p(n) = (segments that meet box(n) and the box of every ancestor of n) / R — for trees
//!   whose boxes nest (every builder's) simply the segments that meet box(n);
//! - RSAH = Σ_inner C_inn·p(n) + Σ_leaf C_tri·T(n)·p(n), T(n) the distinct triangle ids of
//!   the leaf as in the SAH ([`crate::sah::distinct_triangles`]).
//!
//! Computed twice: [`RayWeightedMetrics::rsah`] with each segment clipped at the ray's
//! closest hit (what an ideal ordered traversal must visit), and
//! [`RayWeightedMetrics::rsah_open`] with the segment running to t_max (the SAH's own
//! assumption — every box along the whole ray is visited — with the sample's origins and
//! directions in place of uniform lines). Rays that miss the root box add nothing but count
//! in R, so RSAH is a cost per ray of the sample, not per ray that hits the scene.
//!
//! REPO replaces the EPO's uniform surface area (Eq. 3) by the sample's hit points:
//! REPO = Σ_n C(n) · (hit points inside box(n), and inside every ancestor's box, whose
//! triangle is not referenced in n's subtree) / H, with C(n) = C_inn for inner nodes and
//! C_tri·T(n) for leaves, and H the number of hit points. A hit point is origin + t·direction
//! in f64, clamped to its triangle's bounding box (so a point of an axis-aligned triangle lies
//! exactly in its plane, and closed boxes sharing that plane contain it, as the EPO's closed
//! clipping counts them).
//!
//! Cost: one walk per segment (both clip variants at once: the clipped segment meets a box
//! only where the unclipped one does) and one point location per hit point, O(rays × visited
//! nodes). "Is triangle t referenced in n's subtree" is a binary search of t's leaves in
//! pre-order against n's pre-order interval. Every sum is an integer count (visits, T(n)
//! per visit), so results are the same bit for bit for any thread count.

use crate::sah::{box_area, distinct_triangles};
use crate::CostModel;
use bvhq_core::{Aabb, Bvh, NodeKind, Scene};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::sync::atomic::{AtomicU64, Ordering};

/// One ray of the sample: a segment `org + t·dir`, t in [t_min, t_max], and the ray's closest
/// hit (distance, scene triangle id) if it has one.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SampledRay {
    /// Origin.
    pub org: [f32; 3],
    /// Direction (any finite length).
    pub dir: [f32; 3],
    /// Start of the segment.
    pub t_min: f32,
    /// End of the unclipped segment (may be infinite).
    pub t_max: f32,
    /// The closest hit: distance along the ray and scene triangle id.
    pub hit: Option<(f32, u32)>,
}

/// The ray-distribution metrics of one tree and one ray sample (see the module header).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RayWeightedMetrics {
    /// The cost constants used.
    pub cost: CostModel,
    /// R, the rays of the sample.
    pub rays: u64,
    /// H, the rays with a hit (the points REPO is averaged over).
    pub hit_points: u64,
    /// RSAH with segments clipped at the closest hit = `rsah_inner + rsah_leaf`.
    pub rsah: f64,
    /// The inner-node terms of `rsah`.
    pub rsah_inner: f64,
    /// The leaf terms of `rsah`.
    pub rsah_leaf: f64,
    /// RSAH with unclipped segments (to t_max) = `rsah_open_inner + rsah_open_leaf`.
    pub rsah_open: f64,
    /// The inner-node terms of `rsah_open`.
    pub rsah_open_inner: f64,
    /// The leaf terms of `rsah_open`.
    pub rsah_open_leaf: f64,
    /// REPO = `repo_inner + repo_leaf` (0 when no ray hits).
    pub repo: f64,
    /// The inner-node terms of `repo`.
    pub repo_inner: f64,
    /// The leaf terms of `repo`.
    pub repo_leaf: f64,
    /// Fraction of the rays whose (unclipped) segment misses the root box.
    pub root_miss_fraction: f64,
    /// Fraction of the rays whose clipped segment meets no leaf box.
    pub no_leaf_fraction: f64,
}

/// Segments meeting each node (with all its ancestors): `open[n]` unclipped, `clipped[n]`
/// clipped at the closest hit; `rays` is R.
#[derive(Clone, Debug, PartialEq)]
pub struct NodeRayCounts {
    /// Per node, the unclipped segments meeting it.
    pub open: Vec<u64>,
    /// Per node, the segments clipped at the closest hit meeting it.
    pub clipped: Vec<u64>,
    /// R, the rays of the sample.
    pub rays: u64,
}

/// The parameter interval over which the segment [t0, t1] of `org + t·dir` lies in the
/// closed box `b`, in f64; `None` when it misses (or the box is empty). An axis with zero
/// direction keeps the segment when the origin lies within the slab.
pub fn segment_box_interval(org: [f64; 3], dir: [f64; 3], t0: f64, t1: f64, b: &Aabb) -> Option<(f64, f64)> {
    if b.is_empty() || t0.is_nan() || t1.is_nan() {
        return None;
    }
    let (mut lo, mut hi) = (t0, t1);
    for a in 0..3 {
        let (mn, mx) = (b.min[a] as f64, b.max[a] as f64);
        if dir[a] == 0.0 {
            if !(org[a] >= mn && org[a] <= mx) {
                return None;
            }
        } else {
            let inv = 1.0 / dir[a];
            let (ta, tb) = ((mn - org[a]) * inv, (mx - org[a]) * inv);
            let (near, far) = if ta <= tb { (ta, tb) } else { (tb, ta) };
            if near > lo {
                lo = near;
            }
            if far < hi {
                hi = far;
            }
            // NaN bounds (0·∞ cannot occur here: dir[a] ≠ 0) fail this test too
            if lo > hi || lo.is_nan() || hi.is_nan() {
                return None;
            }
        }
    }
    Some((lo, hi))
}

/// The hit point of `ray` in f64, clamped to the bounding box of its triangle (see the module
/// header); `None` for a ray without a hit.
pub fn hit_point(ray: &SampledRay, scene: &Scene) -> Option<[f64; 3]> {
    let (t, tri) = ray.hit?;
    let tb = scene.triangle_bounds(tri as usize);
    Some(std::array::from_fn(|a| {
        let x = ray.org[a] as f64 + t as f64 * ray.dir[a] as f64;
        x.clamp(tb.min[a] as f64, tb.max[a] as f64)
    }))
}

/// Whether the closed box `b` contains the point `p`.
pub fn box_contains(b: &Aabb, p: [f64; 3]) -> bool {
    (0..3).all(|a| p[a] >= b.min[a] as f64 && p[a] <= b.max[a] as f64)
}

/// Relative slack added to a hit distance where it clips a segment. Hit distances are f32
/// (rounded to nearest), while box entries are computed here in f64: a ray hitting an
/// axis-aligned wall enters the wall's flat leaf box exactly at its hit distance, and without
/// the slack half of such hits would fall just short of their own leaf (in the interiors, a
/// third of all rays). f32 rounding is below 6e-8 relative; the slack is 1e-6.
pub const CLIP_SLACK: f64 = 1e-6;

/// The clipped end of a ray's segment: the hit distance plus [`CLIP_SLACK`] (never beyond
/// t_max), else t_max.
pub fn clipped_end(ray: &SampledRay) -> f64 {
    match ray.hit {
        Some((t, _)) => (t as f64 * (1.0 + CLIP_SLACK)).min(ray.t_max as f64),
        None => ray.t_max as f64,
    }
}

fn as_f64(v: [f32; 3]) -> [f64; 3] {
    [v[0] as f64, v[1] as f64, v[2] as f64]
}

/// Checks that every hit names a triangle of `scene` at a finite distance.
pub fn check_sample(rays: &[SampledRay], scene: &Scene) -> Result<(), String> {
    for (i, r) in rays.iter().enumerate() {
        if let Some((t, tri)) = r.hit {
            if tri as usize >= scene.triangle_count() {
                return Err(format!(
                    "ray {i}: hit triangle {tri} out of range (the scene has {})",
                    scene.triangle_count()
                ));
            }
            if !t.is_finite() {
                return Err(format!("ray {i}: hit distance {t} is not finite"));
            }
        }
    }
    Ok(())
}

/// Per-node T(n) (distinct triangles of a leaf, 0 for inner nodes).
fn leaf_sizes(bvh: &Bvh) -> Vec<u64> {
    bvh.nodes
        .iter()
        .map(|n| match n.kind {
            NodeKind::Leaf { first, count } => distinct_triangles(bvh, first, count) as u64,
            NodeKind::Inner { .. } => 0,
        })
        .collect()
}

/// Pre-order position and subtree end of every node reachable from the root, and per
/// triangle the sorted pre-order positions of the leaves referencing it (CSR: `offsets`).
struct Ownership {
    pre: Vec<u32>,
    end: Vec<u32>,
    offsets: Vec<u32>,
    leaves: Vec<u32>,
}

impl Ownership {
    fn new(bvh: &Bvh, triangles: usize) -> Ownership {
        let n = bvh.nodes.len();
        let (mut pre, mut end) = (vec![u32::MAX; n], vec![0u32; n]);
        let mut counter = 0u32;
        // Iterative pre-order with an explicit exit marker.
        let mut stack: Vec<(u32, bool)> = vec![(0, false)];
        let mut pairs: Vec<(u32, u32)> = Vec::new();
        while let Some((i, exit)) = stack.pop() {
            let node = &bvh.nodes[i as usize];
            if exit {
                end[i as usize] = counter - 1;
                continue;
            }
            pre[i as usize] = counter;
            counter += 1;
            stack.push((i, true));
            match node.kind {
                NodeKind::Inner { left, right } => {
                    stack.push((right, false));
                    stack.push((left, false));
                }
                NodeKind::Leaf { .. } => {
                    for r in bvh.leaf_refs(node) {
                        pairs.push((r.tri, pre[i as usize]));
                    }
                }
            }
        }
        pairs.sort_unstable();
        pairs.dedup();
        let mut offsets = vec![0u32; triangles + 1];
        for &(t, _) in &pairs {
            if (t as usize) < triangles {
                offsets[t as usize + 1] += 1;
            }
        }
        for t in 0..triangles {
            offsets[t + 1] += offsets[t];
        }
        let leaves = pairs.iter().filter(|(t, _)| (*t as usize) < triangles).map(|p| p.1).collect();
        Ownership { pre, end, offsets, leaves }
    }

    /// Whether triangle `tri` is referenced in node `n`'s subtree.
    fn owns(&self, n: usize, tri: u32) -> bool {
        let l = &self.leaves[self.offsets[tri as usize] as usize..self.offsets[tri as usize + 1] as usize];
        let (a, b) = (self.pre[n], self.end[n]);
        let k = l.partition_point(|&x| x < a);
        k < l.len() && l[k] <= b
    }
}

/// Integer sums of one ray's walks.
#[derive(Clone, Copy, Default)]
struct Sums {
    open_inner: u64,
    open_leaf: u64,
    clip_inner: u64,
    clip_leaf: u64,
    repo_inner: u64,
    repo_leaf: u64,
    root_miss: u64,
    no_leaf: u64,
    hits: u64,
}

impl Sums {
    fn add(mut self, o: Sums) -> Sums {
        self.open_inner += o.open_inner;
        self.open_leaf += o.open_leaf;
        self.clip_inner += o.clip_inner;
        self.clip_leaf += o.clip_leaf;
        self.repo_inner += o.repo_inner;
        self.repo_leaf += o.repo_leaf;
        self.root_miss += o.root_miss;
        self.no_leaf += o.no_leaf;
        self.hits += o.hits;
        self
    }
}

/// Walks one segment down the tree, calling `visit(node, clipped_too)` for every node the
/// unclipped segment meets (with its ancestors).
fn walk_segment(bvh: &Bvh, ray: &SampledRay, stack: &mut Vec<(u32, bool)>, mut visit: impl FnMut(usize, bool)) {
    let (o, d) = (as_f64(ray.org), as_f64(ray.dir));
    let (t0, t1, tc) = (ray.t_min as f64, ray.t_max as f64, clipped_end(ray));
    stack.clear();
    stack.push((0, true));
    while let Some((i, alive)) = stack.pop() {
        let node = &bvh.nodes[i as usize];
        let Some((lo, _)) = segment_box_interval(o, d, t0, t1, &node.bounds) else { continue };
        let clipped = alive && lo <= tc;
        visit(i as usize, clipped);
        if let NodeKind::Inner { left, right } = node.kind {
            stack.push((right, clipped));
            stack.push((left, clipped));
        }
    }
}

/// Walks one hit point down the tree, calling `visit(node)` for every node whose closed box
/// (and every ancestor's) contains it.
fn walk_point(bvh: &Bvh, p: [f64; 3], stack: &mut Vec<(u32, bool)>, mut visit: impl FnMut(usize)) {
    stack.clear();
    stack.push((0, true));
    while let Some((i, _)) = stack.pop() {
        let node = &bvh.nodes[i as usize];
        if !box_contains(&node.bounds, p) {
            continue;
        }
        visit(i as usize);
        if let NodeKind::Inner { left, right } = node.kind {
            stack.push((right, true));
            stack.push((left, true));
        }
    }
}

/// RSAH (clipped and open) and REPO of `bvh` for the ray sample `rays` (see the module header).
/// Errors when a hit names a triangle outside `scene` or lies at a non-finite distance.
pub fn ray_weighted_metrics(
    bvh: &Bvh,
    scene: &Scene,
    rays: &[SampledRay],
    cost: CostModel,
) -> Result<RayWeightedMetrics, String> {
    check_sample(rays, scene)?;
    let sizes = leaf_sizes(bvh);
    let own = Ownership::new(bvh, scene.triangle_count());
    let sums = rays
        .par_chunks(256)
        .map(|chunk| {
            let mut stack = Vec::new();
            let mut s = Sums::default();
            for ray in chunk {
                let mut any_leaf = false;
                let mut met_root = false;
                walk_segment(bvh, ray, &mut stack, |n, clipped| {
                    met_root |= n == 0;
                    let leaf = bvh.nodes[n].is_leaf();
                    if leaf {
                        s.open_leaf += sizes[n];
                    } else {
                        s.open_inner += 1;
                    }
                    if clipped {
                        if leaf {
                            s.clip_leaf += sizes[n];
                            any_leaf = true;
                        } else {
                            s.clip_inner += 1;
                        }
                    }
                });
                s.root_miss += u64::from(!met_root);
                s.no_leaf += u64::from(!any_leaf);
                if let (Some(p), Some((_, tri))) = (hit_point(ray, scene), ray.hit) {
                    s.hits += 1;
                    walk_point(bvh, p, &mut stack, |n| {
                        if !own.owns(n, tri) {
                            if bvh.nodes[n].is_leaf() {
                                s.repo_leaf += sizes[n];
                            } else {
                                s.repo_inner += 1;
                            }
                        }
                    });
                }
            }
            s
        })
        .reduce(Sums::default, Sums::add);
    let r = (rays.len() as f64).max(1.0);
    let h = (sums.hits as f64).max(1.0);
    let (ci, ct) = (cost.c_inn, cost.c_tri);
    let m = RayWeightedMetrics {
        cost,
        rays: rays.len() as u64,
        hit_points: sums.hits,
        rsah_inner: ci * sums.clip_inner as f64 / r,
        rsah_leaf: ct * sums.clip_leaf as f64 / r,
        rsah: ci * sums.clip_inner as f64 / r + ct * sums.clip_leaf as f64 / r,
        rsah_open_inner: ci * sums.open_inner as f64 / r,
        rsah_open_leaf: ct * sums.open_leaf as f64 / r,
        rsah_open: ci * sums.open_inner as f64 / r + ct * sums.open_leaf as f64 / r,
        repo_inner: ci * sums.repo_inner as f64 / h,
        repo_leaf: ct * sums.repo_leaf as f64 / h,
        repo: ci * sums.repo_inner as f64 / h + ct * sums.repo_leaf as f64 / h,
        root_miss_fraction: sums.root_miss as f64 / r,
        no_leaf_fraction: sums.no_leaf as f64 / r,
    };
    Ok(m)
}

/// Per node, the segments of `rays` meeting it (with its ancestors), unclipped and clipped at
/// the closest hit: the p(n)·R of the module header, for measuring the SAH's conditional
/// probabilities ([`sah_probability_agreement`]).
pub fn node_ray_counts(bvh: &Bvh, rays: &[SampledRay]) -> NodeRayCounts {
    let open: Vec<AtomicU64> = (0..bvh.nodes.len()).map(|_| AtomicU64::new(0)).collect();
    let clipped: Vec<AtomicU64> = (0..bvh.nodes.len()).map(|_| AtomicU64::new(0)).collect();
    rays.par_chunks(256).for_each(|chunk| {
        let mut stack = Vec::new();
        for ray in chunk {
            walk_segment(bvh, ray, &mut stack, |n, c| {
                open[n].fetch_add(1, Ordering::Relaxed);
                if c {
                    clipped[n].fetch_add(1, Ordering::Relaxed);
                }
            });
        }
    });
    NodeRayCounts {
        open: open.into_iter().map(|a| a.into_inner()).collect(),
        clipped: clipped.into_iter().map(|a| a.into_inner()).collect(),
        rays: rays.len() as u64,
    }
}

/// How well the SAH's conditional probability P(hit child | hit parent) = SA(child)/SA(parent)
/// matches a ray sample's measured p(child)/p(parent).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SahAgreement {
    /// Child nodes compared (those whose parent some segment meets, children of
    /// zero-area parents left out).
    pub pairs: u64,
    /// Pearson correlation over those children of SA(child)/SA(parent) with the measured
    /// ratio (NaN when fewer than two pairs or either side is constant).
    pub correlation: f64,
    /// Mean of measured ratio − SA ratio over those children.
    pub mean_difference: f64,
}

/// [`SahAgreement`] of `counts` (one of [`NodeRayCounts::open`] or [`NodeRayCounts::clipped`])
/// over the inner nodes of `bvh`.
pub fn sah_probability_agreement(bvh: &Bvh, counts: &[u64]) -> SahAgreement {
    let (mut xs, mut ys) = (Vec::new(), Vec::new());
    for (i, n) in bvh.nodes.iter().enumerate() {
        let NodeKind::Inner { left, right } = n.kind else { continue };
        let pa = box_area(&n.bounds);
        let cp = counts[i];
        if pa <= 0.0 || cp == 0 {
            continue;
        }
        for c in [left, right] {
            let c = c as usize;
            xs.push(box_area(&bvh.nodes[c].bounds) / pa);
            ys.push(counts[c] as f64 / cp as f64);
        }
    }
    let k = xs.len();
    let mean_difference =
        if k == 0 { f64::NAN } else { ys.iter().zip(&xs).map(|(y, x)| y - x).sum::<f64>() / k as f64 };
    SahAgreement { pairs: k as u64, correlation: pearson(&xs, &ys), mean_difference }
}

/// Pearson correlation; NaN for fewer than two values or a constant side.
pub fn pearson(x: &[f64], y: &[f64]) -> f64 {
    let n = x.len().min(y.len());
    if n < 2 {
        return f64::NAN;
    }
    let (mx, my) = (x[..n].iter().sum::<f64>() / n as f64, y[..n].iter().sum::<f64>() / n as f64);
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for i in 0..n {
        let (a, b) = (x[i] - mx, y[i] - my);
        sxy += a * b;
        sxx += a * a;
        syy += b * b;
    }
    if sxx <= 0.0 || syy <= 0.0 {
        return f64::NAN;
    }
    sxy / (sxx * syy).sqrt()
}
