//! The triangle-splitting pre-pass of STreelet (Karras & Aila, "Fast Parallel Construction of
//! High-Quality Bounding Volume Hierarchies", HPG 2013, §5), usable before any builder that
//! takes references.
//!
//! Each triangle t gets a priority p_t = (2^i · (A_box − A_ideal))^(1/3): A_box the surface
//! area of its box, A_ideal = |c_x| + |c_y| + |c_z| with c = (v0 − v1) × (v0 − v2) (the least
//! box area a triangle of that orientation could have), and i = ⌊bit/3⌋ − 21 from the highest
//! differing bit of the 63-bit Morton codes of the box corners (in the scene bounds; i = −22
//! when the corners share a cell). Split counts s_t = ⌊D·p_t⌋, with D found by bisection
//! (default 6 rounds) so that Σ s_t ≤ quota · N (default quota 0.3; the paper used 0.1 on its
//! largest scene).
//!
//! A triangle with s splits is cut recursively at the Morton plane of its box (axis = bit mod 3;
//! the box centre on that axis if the plane misses the box; the longest axis's centre if the
//! corners share a cell), clipping the actual triangle for tight boxes ([`crate::split::clip`]),
//! and the remaining s − 1 splits are shared between the two sides in proportion to their
//! largest extent. The fragments of each triangle partition it.

use crate::split::clip::split_fragment;
use crate::{params::invalid, BuildError, Params};
use bvhq_core::{Aabb, Reference, Scene};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Bits per axis of the Morton codes (63-bit codes).
const MORTON_BITS: u32 = 21;

/// Parameters of the STreelet triangle-splitting pre-pass (Karras & Aila 2013).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PresplitParams {
    /// Split budget as a fraction of the triangle count: Σ s_t ≤ split_quota · N. In [0, 1].
    pub split_quota: f64,
    /// Bisection rounds for the split-count scale D. In 1..=64.
    pub bisection_rounds: u32,
}

impl Default for PresplitParams {
    fn default() -> Self {
        PresplitParams { split_quota: 0.3, bisection_rounds: 6 }
    }
}

impl Params for PresplitParams {
    fn check(&self, builder: &str) -> Result<(), BuildError> {
        if !(0.0..=1.0).contains(&self.split_quota) {
            return Err(invalid(builder, "split_quota", self.split_quota, "must be in [0, 1] (a fraction of N)"));
        }
        if !(1..=64).contains(&self.bisection_rounds) {
            return Err(invalid(builder, "bisection_rounds", self.bisection_rounds, "must be in 1..=64"));
        }
        Ok(())
    }
}

/// Quantises points to the 2^21 cells per axis of the scene bounds.
struct MortonGrid {
    min: glam::DVec3,
    /// cells per unit length (0 on a flat axis)
    scale: glam::DVec3,
    /// unit length per cell
    cell: glam::DVec3,
}

impl MortonGrid {
    fn new(bounds: &Aabb) -> MortonGrid {
        let min = bounds.min.as_dvec3();
        let ext = bounds.extent().as_dvec3();
        let cells = (1u64 << MORTON_BITS) as f64;
        let scale = glam::DVec3::select(ext.cmpgt(glam::DVec3::ZERO), cells / ext, glam::DVec3::ZERO);
        MortonGrid { min, scale, cell: ext / cells }
    }

    fn quantise(&self, p: glam::Vec3) -> [u64; 3] {
        let max = ((1u64 << MORTON_BITS) - 1) as f64;
        let q = ((p.as_dvec3() - self.min) * self.scale).floor().clamp(glam::DVec3::ZERO, glam::DVec3::splat(max));
        [q.x as u64, q.y as u64, q.z as u64]
    }

    /// Interleaves with axis a at bits 3k + a, so that a code bit's axis is `bit % 3`.
    fn code(&self, p: glam::Vec3) -> u64 {
        let q = self.quantise(p);
        (spread_bits(q[0])) | (spread_bits(q[1]) << 1) | (spread_bits(q[2]) << 2)
    }

    /// The highest differing bit of the corner codes of `b`, if any.
    fn highest_differing_bit(&self, b: &Aabb) -> Option<u32> {
        let x = self.code(b.min) ^ self.code(b.max);
        (x != 0).then(|| 63 - x.leading_zeros())
    }

    /// The Morton plane of `bit` through `b`: the cell boundary where `b.max`'s coordinate
    /// on axis `bit % 3` has its bit `bit / 3` (the corners agree above it).
    fn plane(&self, b: &Aabb, bit: u32) -> (usize, f64) {
        let axis = (bit % 3) as usize;
        let level = bit / 3;
        let q = (self.quantise(b.max)[axis] >> level) << level;
        (axis, self.min[axis] + q as f64 * self.cell[axis])
    }
}

/// Spreads the low 21 bits of `v` to every third bit.
fn spread_bits(v: u64) -> u64 {
    let mut x = v & 0x1f_ffff;
    x = (x | (x << 32)) & 0x1f00000000ffff;
    x = (x | (x << 16)) & 0x1f0000ff0000ff;
    x = (x | (x << 8)) & 0x100f00f00f00f00f;
    x = (x | (x << 4)) & 0x10c30c30c30c30c3;
    x = (x | (x << 2)) & 0x1249249249249249;
    x
}

/// The splitting priority of triangle `t` (≥ 0, f64).
fn priority(scene: &Scene, grid: &MortonGrid, t: usize) -> f64 {
    let [v0, v1, v2] = scene.triangle(t).map(|v| v.as_dvec3());
    let b = scene.triangle_bounds(t);
    let c = (v0 - v1).cross(v0 - v2);
    let ideal = c.x.abs() + c.y.abs() + c.z.abs();
    let excess = (b.surface_area_f64() - ideal).max(0.0);
    let i = match grid.highest_differing_bit(&b) {
        Some(bit) => (bit / 3) as i32 - MORTON_BITS as i32,
        None => -(MORTON_BITS as i32) - 1,
    };
    (2f64.powi(i) * excess).cbrt()
}

/// A deterministic sum (fixed chunks, summed in order), independent of the thread count.
fn ordered_sum(values: &[f64]) -> f64 {
    let partial: Vec<f64> = values.par_chunks(4096).map(|c| c.iter().sum::<f64>()).collect();
    partial.iter().sum()
}

fn split_total(priorities: &[f64], d: f64) -> u64 {
    priorities.par_iter().map(|&p| (d * p).floor() as u64).sum()
}

/// Split counts s_t = ⌊D·p_t⌋ with Σ s_t ≤ ⌊quota · N⌋, D from `rounds` bisection steps.
pub fn split_counts(scene: &Scene, params: &PresplitParams) -> Vec<u32> {
    let n = scene.triangle_count();
    let grid = MortonGrid::new(&scene.bounds());
    let priorities: Vec<f64> = (0..n).into_par_iter().map(|t| priority(scene, &grid, t)).collect();
    let budget = (params.split_quota * n as f64).floor() as u64;
    let total = ordered_sum(&priorities);
    if budget == 0 || total <= 0.0 || !total.is_finite() {
        return vec![0; n];
    }
    // Σ⌊D·p⌋ ≤ D·Σp, so D = budget/Σp is feasible; Σ⌊D·p⌋ > D·Σp − N, so (budget + N)/Σp is not.
    let mut lo = budget as f64 / total;
    while lo > 0.0 && split_total(&priorities, lo) > budget {
        lo *= 0.5; // only against rounding in Σp
    }
    let mut hi = (budget + n as u64) as f64 / total;
    for _ in 0..params.bisection_rounds {
        let mid = 0.5 * (lo + hi);
        if split_total(&priorities, mid) <= budget {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    priorities.par_iter().map(|&p| ((lo * p).floor() as u64).min(u32::MAX as u64) as u32).collect()
}

/// The fragments of triangle `t` split `splits` times, depth first (lower side first).
fn split_triangle(scene: &Scene, grid: &MortonGrid, t: usize, splits: u32, out: &mut Vec<Reference>) {
    let tri = scene.triangle(t);
    let mut stack = vec![(scene.triangle_bounds(t), splits)];
    while let Some((b, s)) = stack.pop() {
        if s == 0 {
            out.push(Reference { tri: t as u32, bounds: b });
            continue;
        }
        let strictly_inside = |axis: usize, pos: f32| b.min[axis] < pos && pos < b.max[axis];
        let centre = |axis: usize| 0.5 * (b.min[axis] + b.max[axis]);
        let mut plane = match grid.highest_differing_bit(&b) {
            Some(bit) => {
                let (axis, pos) = grid.plane(&b, bit);
                let pos = pos as f32;
                if strictly_inside(axis, pos) {
                    (axis, pos)
                } else {
                    (axis, centre(axis))
                }
            }
            None => {
                let axis = b.largest_axis();
                (axis, centre(axis))
            }
        };
        if !strictly_inside(plane.0, plane.1) {
            let axis = b.largest_axis();
            plane = (axis, centre(axis));
        }
        if !strictly_inside(plane.0, plane.1) {
            out.push(Reference { tri: t as u32, bounds: b }); // a point (or f32-thin) box
            continue;
        }
        let halves = split_fragment(&tri, &b, plane.0, plane.1);
        let rest = s - 1;
        match (halves.below, halves.above) {
            (Some(l), Some(r)) => {
                let (el, er) = (l.extent().max_element() as f64, r.extent().max_element() as f64);
                let left_share =
                    if el + er > 0.0 { ((rest as f64) * el / (el + er)).round() as u32 } else { rest / 2 }.min(rest);
                stack.push((r, rest - left_share));
                stack.push((l, left_share));
            }
            // the fragment reaches only one side: tighten to it, the split is spent
            (Some(one), None) | (None, Some(one)) => stack.push((one, rest)),
            (None, None) => out.push(Reference { tri: t as u32, bounds: b }),
        }
    }
}

/// The pre-pass: the fragments of every triangle, in triangle order, with tight boxes.
/// With `split_quota = 0` this is one reference per triangle with its exact box.
pub fn presplit_references(scene: &Scene, params: &PresplitParams) -> Vec<Reference> {
    let counts = split_counts(scene, params);
    let grid = MortonGrid::new(&scene.bounds());
    counts
        .par_iter()
        .enumerate()
        .flat_map_iter(|(t, &s)| {
            let mut out = Vec::with_capacity(s as usize + 1);
            split_triangle(scene, &grid, t, s, &mut out);
            out
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use bvhq_core::Vec3;

    #[test]
    fn morton_bits_follow_axes() {
        assert_eq!(spread_bits(1), 1);
        assert_eq!(spread_bits(0b11), 0b1001);
        assert_eq!(spread_bits((1 << 21) - 1), 0x1249249249249249);
        let grid = MortonGrid::new(&Aabb::new(Vec3::ZERO, Vec3::ONE));
        // corners differing only in y across the middle: the top bit of y = bit 3·20 + 1
        let b = Aabb::new(Vec3::new(0.1, 0.4, 0.1), Vec3::new(0.1, 0.6, 0.1));
        assert_eq!(grid.highest_differing_bit(&b), Some(61));
        let (axis, pos) = grid.plane(&b, 61);
        assert_eq!((axis, pos), (1, 0.5));
        let b = Aabb::new(Vec3::new(0.3, 0.1, 0.1), Vec3::new(0.3, 0.1, 0.2));
        let bit = grid.highest_differing_bit(&b).unwrap();
        assert_eq!(bit % 3, 2);
        let (_, pos) = grid.plane(&b, bit);
        assert!(pos > 0.1 && pos <= 0.2, "{pos}");
    }

    fn big_and_small() -> Scene {
        // one long diagonal triangle (poorly boxed) and nine tiny axis-aligned ones
        let mut p = vec![Vec3::ZERO, Vec3::new(1.0, 1.0, 1.0), Vec3::new(1.0, 1.0, 0.98)];
        let mut idx = vec![[0, 1, 2]];
        for k in 0..9 {
            let o = Vec3::new(0.1 * k as f32, 0.9, 0.0);
            let v = p.len() as u32;
            p.extend([o, o + Vec3::X * 0.01, o + Vec3::Y * 0.01]);
            idx.push([v, v + 1, v + 2]);
        }
        Scene::new("bs", "<test>", p, idx).unwrap()
    }

    #[test]
    fn budget_goes_to_the_poorly_boxed_triangle() {
        let s = big_and_small();
        let counts = split_counts(&s, &PresplitParams { split_quota: 0.5, bisection_rounds: 6 });
        assert!(counts[0] >= 2, "{counts:?}");
        assert!(counts[1..].iter().all(|&c| c == 0), "{counts:?}");
        assert!(counts.iter().sum::<u32>() <= 5);
        let refs = presplit_references(&s, &PresplitParams { split_quota: 0.5, bisection_rounds: 6 });
        assert_eq!(refs.len(), 10 + counts[0] as usize);
        // the fragment boxes of the diagonal triangle are much smaller than its box
        let whole = s.triangle_bounds(0).surface_area_f64();
        let parts: f64 = refs.iter().filter(|r| r.tri == 0).map(|r| r.bounds.surface_area_f64()).sum();
        assert!(parts < 0.75 * whole, "{parts} vs {whole}");
    }

    #[test]
    fn zero_quota_gives_the_triangles() {
        let s = big_and_small();
        let refs = presplit_references(&s, &PresplitParams { split_quota: 0.0, bisection_rounds: 6 });
        assert_eq!(refs, crate::common::triangle_references(&s));
    }

    #[test]
    fn params_are_range_checked() {
        let e = crate::parse_params::<PresplitParams>("x", &[("split_quota".into(), "1.5".into())]).unwrap_err();
        assert!(e.to_string().contains("split_quota"), "{e}");
        let e = crate::parse_params::<PresplitParams>("x", &[("split_quota".into(), "-0.1".into())]).unwrap_err();
        assert!(e.to_string().contains("split_quota"), "{e}");
        let e = crate::parse_params::<PresplitParams>("x", &[("bisection_rounds".into(), "0".into())]).unwrap_err();
        assert!(e.to_string().contains("bisection_rounds"), "{e}");
    }
}
