//! PLOC: Parallel Locally-Ordered Clustering, Meister & Bittner, *Parallel Locally-Ordered
//! Clustering for Bounding Volume Hierarchy Construction* (IEEE TVCG 2018).
//!
//! Clusters start as the triangles sorted by the 63-bit Morton codes of their box centres
//! (`lbvh::sorted_morton_codes`, ties by triangle id). Each pass, in parallel: every cluster
//! finds its nearest neighbour among the `search_radius` clusters before and after it in the
//! sequence, with the distance d(A, B) = half area of box(A ∪ B); mutual nearest neighbours
//! merge (the merged cluster takes the left one's place); the sequence is compacted. Passes
//! repeat until one cluster is left. Ties are broken by a total order on pairs — distance,
//! then positional gap |i − j|, then whether the pair starts at an even position, then the
//! position — so the closest pair is always mutual (every pass merges) and runs of coincident
//! boxes pair up as (2k, 2k + 1) (coincident boxes halve per pass instead of merging one by
//! one). The result does not depend on the thread count.
//!
//! Defaults: `search_radius = 14` (the value of madmann91/bvh and obvhs' default `Medium`; the
//! paper evaluates radii up to 100, public code uses 14…100), then the SAH leaf collapse with
//! C_inn = 1.2, C_tri = 1.0 and no leaf-size cap (`max_leaf_size = 0`; 1 keeps one triangle
//! per leaf).

use crate::builders::agglo::{bvh_from_merges, check_collapse_params, cluster_distance, collapse_one_per_leaf};
use crate::common::{build_info, triangle_references};
use crate::params::{invalid, BuildError, Params};
use crate::Builder;
use bvhq_core::{Aabb, Bvh, Reference, Scene};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlocParams {
    /// Clusters searched on each side of a cluster in the Morton-ordered sequence.
    pub search_radius: u32,
    /// Cost of an inner node in the leaf collapse.
    pub c_inn: f64,
    /// Cost of a triangle test in the leaf collapse.
    pub c_tri: f64,
    /// Largest leaf the collapse may make; 0 = no cap, 1 = no collapse.
    pub max_leaf_size: u32,
}

impl Default for PlocParams {
    fn default() -> Self {
        PlocParams { search_radius: 14, c_inn: bvhq_core::C_INN, c_tri: bvhq_core::C_TRI, max_leaf_size: 0 }
    }
}

/// Largest accepted search radius.
pub const MAX_SEARCH_RADIUS: u32 = 1024;

pub(crate) fn check_search_radius(builder: &str, radius: u32) -> Result<(), BuildError> {
    if radius == 0 || radius > MAX_SEARCH_RADIUS {
        return Err(invalid(builder, "search_radius", radius, format!("must be in 1..={MAX_SEARCH_RADIUS}")));
    }
    Ok(())
}

impl Params for PlocParams {
    fn check(&self, builder: &str) -> Result<(), BuildError> {
        check_search_radius(builder, self.search_radius)?;
        check_collapse_params(builder, self.c_inn, self.c_tri, self.max_leaf_size)
    }
}

pub struct Ploc {
    pub params: PlocParams,
}

impl Ploc {
    pub fn new(params: PlocParams) -> Self {
        Ploc { params }
    }
}

impl Builder for Ploc {
    fn name(&self) -> &'static str {
        "ploc"
    }

    fn params(&self) -> serde_json::Value {
        serde_json::to_value(&self.params).expect("params serialise")
    }

    fn build(&self, scene: &Scene) -> Result<Bvh, BuildError> {
        self.params.check(self.name())?;
        let tree = ploc_tree(scene, self.params.search_radius, self.name(), self.params());
        let p = &self.params;
        Ok(collapse_one_per_leaf(tree, p.c_inn, p.c_tri, p.max_leaf_size))
    }
}

/// The PLOC tree of `scene` with one triangle per leaf (before any leaf collapse), recorded
/// as made by `builder` with `params`.
pub fn ploc_tree(scene: &Scene, search_radius: u32, builder: &str, params: serde_json::Value) -> Bvh {
    let refs = triangle_references(scene);
    let (_, order) = crate::builders::lbvh::sorted_morton_codes(&refs, 21);
    let sorted: Vec<Reference> = order.par_iter().map(|&i| refs[i as usize]).collect();
    drop(refs);
    let boxes: Vec<Aabb> = sorted.par_iter().map(|r| r.bounds).collect();
    let merges = ploc_merges(&boxes, search_radius as usize);
    drop(boxes);
    let info = build_info(scene, builder, params, Some(1), false);
    bvh_from_merges(sorted, &merges, info)
}

/// True when pair (i, j) comes before pair (i, k) in the tie-breaking order on pairs of
/// positions (used only between pairs of equal distance).
#[inline]
fn pair_before(i: usize, j: usize, k: usize) -> bool {
    let key = |x: usize| {
        let lo = i.min(x);
        (i.abs_diff(x), lo & 1, lo)
    };
    key(j) < key(k)
}

/// The position of the nearest neighbour of cluster `i` within `radius` positions.
#[inline]
fn nearest_in_window(boxes: &[Aabb], i: usize, radius: usize) -> u32 {
    let lo = i.saturating_sub(radius);
    let hi = (i + radius).min(boxes.len() - 1);
    let own = &boxes[i];
    let mut best = usize::MAX;
    let mut best_d = f32::INFINITY;
    for j in lo..=hi {
        if j == i {
            continue;
        }
        let d = cluster_distance(own, &boxes[j]);
        if d < best_d || (d == best_d && pair_before(i, j, best)) {
            best = j;
            best_d = d;
        }
    }
    best as u32
}

/// Below this many clusters a pass runs on one thread (rayon's overhead dominates).
const PARALLEL_PASS_MIN: usize = 4096;

/// PLOC over boxes in their given (Morton) order: the merge sequence, where cluster `i < n` is
/// box `i` and merge k makes cluster `n + k` (within a pass, merges are numbered left to right).
/// Each pair is (left cluster, right cluster) in sequence order.
pub fn ploc_merges(boxes: &[Aabb], radius: usize) -> Vec<(u32, u32)> {
    let n = boxes.len();
    let mut merges: Vec<(u32, u32)> = Vec::with_capacity(n.saturating_sub(1));
    let mut ids: Vec<u32> = (0..n as u32).collect();
    let mut current: Vec<Aabb> = boxes.to_vec();
    let mut next_ids: Vec<u32> = Vec::with_capacity(n);
    let mut next_boxes: Vec<Aabb> = Vec::with_capacity(n);
    let mut neighbour: Vec<u32> = Vec::with_capacity(n);
    while current.len() > 1 {
        let count = current.len();
        neighbour.clear();
        if count >= PARALLEL_PASS_MIN {
            (0..count).into_par_iter().map(|i| nearest_in_window(&current, i, radius)).collect_into_vec(&mut neighbour);
        } else {
            neighbour.extend((0..count).map(|i| nearest_in_window(&current, i, radius)));
        }
        next_ids.clear();
        next_boxes.clear();
        for i in 0..count {
            let j = neighbour[i] as usize;
            let mutual = neighbour[j] as usize == i;
            if !mutual {
                next_ids.push(ids[i]);
                next_boxes.push(current[i]);
            } else if i < j {
                next_ids.push((n + merges.len()) as u32);
                next_boxes.push(current[i].union(&current[j]));
                merges.push((ids[i], ids[j]));
            }
        }
        std::mem::swap(&mut ids, &mut next_ids);
        std::mem::swap(&mut current, &mut next_boxes);
    }
    merges
}
