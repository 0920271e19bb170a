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

use crate::builders::agglo::{bvh_from_merges, check_collapse_params, collapse_one_per_leaf};
use crate::common::{build_info, triangle_references};
use crate::params::{invalid, BuildError, Params};
use crate::{BuilderParams, ParamBuilder};
use bvhq_core::{Aabb, Bvh, Reference, Scene};
use glam::Vec3A;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Parameters of the `ploc` builder (Meister & Bittner 2018): parallel locally-ordered
/// clustering over Morton order, then the SAH leaf collapse.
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

/// The `ploc` builder.
pub type Ploc = ParamBuilder<PlocParams>;

impl BuilderParams for PlocParams {
    const NAME: &'static str = "ploc";

    fn build_checked(&self, scene: &Scene) -> Result<Bvh, BuildError> {
        let tree = ploc_tree(scene, self.search_radius, Self::NAME, self.to_json());
        Ok(collapse_one_per_leaf(tree, self.c_inn, self.c_tri, self.max_leaf_size))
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

/// A box in 16-byte SIMD lanes for the distance loop.
#[derive(Clone, Copy)]
struct LaneBox {
    min: Vec3A,
    max: Vec3A,
}

impl LaneBox {
    #[inline]
    fn of(b: &Aabb) -> LaneBox {
        LaneBox { min: b.min.into(), max: b.max.into() }
    }
    #[inline]
    fn union(&self, o: &LaneBox) -> LaneBox {
        LaneBox { min: self.min.min(o.min), max: self.max.max(o.max) }
    }
    /// Half area of the union with `o`: the same value as `cluster_distance` on the `Aabb`s
    /// (same operations on the same f32 values).
    #[inline]
    fn distance(&self, o: &LaneBox) -> f32 {
        let d = self.max.max(o.max) - self.min.min(o.min);
        d.x * d.y + d.y * d.z + d.z * d.x
    }
}

/// Nearest neighbours (positions) of the clusters `chunk_start..chunk_start + out.len()`
/// within `radius` positions. Each pair's distance is computed once inside the chunk: a ring
/// of the last `radius + 1` rows of forward distances serves the backward look-ups.
fn nearest_in_chunk(boxes: &[LaneBox], radius: usize, chunk_start: usize, out: &mut [u32], ring: &mut Vec<f32>) {
    let count = boxes.len();
    let rows = radius + 1;
    ring.clear();
    ring.resize(rows * radius, f32::INFINITY);
    for (k, slot) in out.iter_mut().enumerate() {
        let i = chunk_start + k;
        let own = &boxes[i];
        let mut best = usize::MAX;
        let mut best_d = f32::INFINITY;
        let mut consider = |j: usize, d: f32| {
            if d < best_d || (d == best_d && pair_before(i, j, best)) {
                best = j;
                best_d = d;
            }
        };
        for j in i.saturating_sub(radius)..i {
            let d = if j >= chunk_start { ring[(j % rows) * radius + (i - j - 1)] } else { own.distance(&boxes[j]) };
            consider(j, d);
        }
        let row = (i % rows) * radius;
        for j in i + 1..(i + radius + 1).min(count) {
            let d = own.distance(&boxes[j]);
            ring[row + (j - i - 1)] = d;
            consider(j, d);
        }
        if best == usize::MAX {
            // Every distance is NaN (an infinite box extent times a zero one, boxes near
            // ±3e38): NaN ranks above every number, so the first pair in the tie order wins,
            // an adjacent cluster. This keeps the order on pairs total, so passes still merge.
            for j in [i.wrapping_sub(1), i + 1] {
                if j < count && (best == usize::MAX || pair_before(i, j, best)) {
                    best = j;
                }
            }
        }
        *slot = best as u32;
    }
}

/// One chunk's share of a pass: surviving cluster ids and boxes, and the merges it made.
type PassPart = (Vec<u32>, Vec<LaneBox>, Vec<(u32, u32)>);

/// Positions per parallel work item in a pass.
const CHUNK: usize = 8192;

/// PLOC over boxes in their given (Morton) order: the merge sequence, where cluster `i < n` is
/// box `i` and merge k makes cluster `n + k` (within a pass, merges are numbered left to right).
/// Each pair is (left cluster, right cluster) in sequence order.
pub fn ploc_merges(boxes: &[Aabb], radius: usize) -> Vec<(u32, u32)> {
    let n = boxes.len();
    let mut merges: Vec<(u32, u32)> = Vec::with_capacity(n.saturating_sub(1));
    let mut ids: Vec<u32> = (0..n as u32).collect();
    let mut current: Vec<LaneBox> = boxes.par_iter().map(LaneBox::of).collect();
    let mut neighbour: Vec<u32> = vec![0; n];
    while current.len() > 1 {
        let count = current.len();
        let nn = &mut neighbour[..count];
        nn.par_chunks_mut(CHUNK)
            .enumerate()
            .for_each_init(Vec::new, |ring, (c, out)| nearest_in_chunk(&current, radius, c * CHUNK, out, ring));
        let nn = &neighbour[..count];
        // merges per chunk, then each chunk's survivors with globally numbered merges
        let merges_in_chunk: Vec<usize> = (0..count.div_ceil(CHUNK))
            .into_par_iter()
            .map(|c| {
                (c * CHUNK..((c + 1) * CHUNK).min(count))
                    .filter(|&i| (nn[i] as usize) > i && nn[nn[i] as usize] as usize == i)
                    .count()
            })
            .collect();
        let mut first_merge = Vec::with_capacity(merges_in_chunk.len());
        let mut total = merges.len();
        for m in &merges_in_chunk {
            first_merge.push(total);
            total += m;
        }
        let parts: Vec<PassPart> = first_merge
            .par_iter()
            .enumerate()
            .map(|(c, &first)| {
                let range = c * CHUNK..((c + 1) * CHUNK).min(count);
                let mut part_ids = Vec::with_capacity(range.len());
                let mut part_boxes = Vec::with_capacity(range.len());
                let mut part_merges = Vec::new();
                for i in range {
                    let j = nn[i] as usize;
                    let mutual = nn[j] as usize == i;
                    if !mutual {
                        part_ids.push(ids[i]);
                        part_boxes.push(current[i]);
                    } else if i < j {
                        part_ids.push((n + first + part_merges.len()) as u32);
                        part_boxes.push(current[i].union(&current[j]));
                        part_merges.push((ids[i], ids[j]));
                    }
                }
                (part_ids, part_boxes, part_merges)
            })
            .collect();
        ids.clear();
        current.clear();
        for (part_ids, part_boxes, part_merges) in parts {
            ids.extend_from_slice(&part_ids);
            current.extend_from_slice(&part_boxes);
            merges.extend_from_slice(&part_merges);
        }
    }
    merges
}
