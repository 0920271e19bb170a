//! The watertight ray–triangle test of Woop, Benthin & Wald, *Watertight Ray/Triangle
//! Intersection* (JCGT 2(1), 2013), and the per-ray precomputation shared with the box test.
//!
//! The ray is translated to the origin and sheared so that it points along +z; the three edge
//! functions U, V, W are then evaluated in 2D. A point on an edge gives exactly 0 for every
//! triangle sharing the edge (the same products in the same order), so a ray through a shared
//! edge or vertex hits at least one of the triangles: no leaks. When an edge function is
//! exactly 0 in f32 it is recomputed in f64, as in the paper. Triangles are two-sided; a
//! degenerate triangle (determinant 0) is never hit.
//!
//! Every kernel (scalar, SIMD, brute force) calls [`intersect`], so hit distances are
//! bit-identical across kernels.

use crate::rays::Ray;

/// A triangle in trace order: its three corners and its scene triangle id (40 bytes).
#[derive(Clone, Copy, Debug, PartialEq)]
#[repr(C)]
pub struct TraceTri {
    pub v: [[f32; 3]; 3],
    pub id: u32,
}

/// Smallest |direction component| used to form the reciprocal: a zero (or tiny) component is
/// replaced by this value with its sign, so the slab test never computes 0·∞ = NaN.
pub const MIN_DIR_COMPONENT: f32 = 1e-30;

/// γ(3) of Pharr, Jakob & Humphreys (PBRT 3, §3.9): the far slab distance is scaled by
/// 1 + 2γ(3) so that the box test is conservative under f32 rounding (Ize 2013).
pub const GAMMA3: f32 = 3.0 * (f32::EPSILON * 0.5) / (1.0 - 3.0 * (f32::EPSILON * 0.5));
pub const FAR_SCALE: f32 = 1.0 + 2.0 * GAMMA3;

/// Slack when comparing a box's entry distance with the current hit distance: 1 + 64 ulps.
/// The hit distance of the watertight test carries its own rounding error (a few ulps), so a
/// triangle lying on its leaf box's face could otherwise be culled when its hit ties with (or
/// is an ulp closer than) the best so far. With the slack, closest hits are exact — the
/// smallest (t, id) over all triangles, whatever the tree — at the price of rarely entering a
/// box whose entry lies within 8·10⁻⁶ (relative) beyond the hit.
pub const HIT_SLACK: f32 = 1.0 + 64.0 * f32::EPSILON;

/// Everything a kernel precomputes once per ray.
#[derive(Clone, Copy, Debug)]
pub struct RayPre {
    pub org: [f32; 3],
    /// Reciprocal direction (zero components replaced, see [`MIN_DIR_COMPONENT`]).
    pub inv: [f32; 3],
    /// 1 where the reciprocal direction is negative: the index of the near slab plane.
    pub neg: [usize; 3],
    /// Woop's axis permutation: kz = the largest |direction| axis, then kx, ky.
    pub k: [usize; 3],
    /// Shear constants Sx, Sy, Sz.
    pub shear: [f32; 3],
    pub t_min: f32,
    pub t_max: f32,
}

impl RayPre {
    #[inline(always)]
    pub fn new(ray: &Ray) -> RayPre {
        let d = ray.dir;
        let mut inv = [0.0f32; 3];
        let mut neg = [0usize; 3];
        for a in 0..3 {
            let c = if d[a].abs() < MIN_DIR_COMPONENT { MIN_DIR_COMPONENT.copysign(d[a]) } else { d[a] };
            inv[a] = 1.0 / c;
            neg[a] = (inv[a] < 0.0) as usize;
        }
        let ad = [d[0].abs(), d[1].abs(), d[2].abs()];
        let kz = if ad[0] > ad[1] {
            if ad[0] > ad[2] {
                0
            } else {
                2
            }
        } else if ad[1] > ad[2] {
            1
        } else {
            2
        };
        let mut kx = (kz + 1) % 3;
        let mut ky = (kx + 1) % 3;
        if d[kz] < 0.0 {
            std::mem::swap(&mut kx, &mut ky);
        }
        let shear = [d[kx] / d[kz], d[ky] / d[kz], 1.0 / d[kz]];
        RayPre { org: ray.org, inv, neg, k: [kx, ky, kz], shear, t_min: ray.t_min, t_max: ray.t_max }
    }
}

/// A hit of [`intersect`]: the distance and the scaled barycentrics (u, v, w) with their sum.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TriHit {
    pub t: f32,
    pub u: f32,
    pub v: f32,
    pub w: f32,
    pub det: f32,
}

impl TriHit {
    /// Barycentric weights of the three corners (b0 for v0, ...): (U, V, W)/det.
    pub fn barycentrics(&self) -> [f32; 3] {
        let inv = 1.0 / self.det;
        [self.u * inv, self.v * inv, self.w * inv]
    }
}

/// Edge functions in f64 (the paper's fallback for exact zeros).
#[cold]
#[inline(never)]
fn edges_f64(ax: f32, ay: f32, bx: f32, by: f32, cx: f32, cy: f32) -> (f32, f32, f32) {
    let (ax, ay, bx, by, cx, cy) = (ax as f64, ay as f64, bx as f64, by as f64, cx as f64, cy as f64);
    ((cx * by - cy * bx) as f32, (ax * cy - ay * cx) as f32, (bx * ay - by * ax) as f32)
}

/// The watertight test. Returns the hit with t = T/det (any t: the caller checks the range),
/// or `None` when the ray's line misses the triangle or the triangle is degenerate.
#[inline(always)]
pub fn intersect(pre: &RayPre, tri: &TraceTri) -> Option<TriHit> {
    let [kx, ky, kz] = pre.k;
    let [sx, sy, sz] = pre.shear;
    let o = pre.org;
    let a = [tri.v[0][0] - o[0], tri.v[0][1] - o[1], tri.v[0][2] - o[2]];
    let b = [tri.v[1][0] - o[0], tri.v[1][1] - o[1], tri.v[1][2] - o[2]];
    let c = [tri.v[2][0] - o[0], tri.v[2][1] - o[1], tri.v[2][2] - o[2]];
    let ax = a[kx] - sx * a[kz];
    let ay = a[ky] - sy * a[kz];
    let bx = b[kx] - sx * b[kz];
    let by = b[ky] - sy * b[kz];
    let cx = c[kx] - sx * c[kz];
    let cy = c[ky] - sy * c[kz];
    let mut u = cx * by - cy * bx;
    let mut v = ax * cy - ay * cx;
    let mut w = bx * ay - by * ax;
    if u == 0.0 || v == 0.0 || w == 0.0 {
        (u, v, w) = edges_f64(ax, ay, bx, by, cx, cy);
    }
    if (u < 0.0 || v < 0.0 || w < 0.0) && (u > 0.0 || v > 0.0 || w > 0.0) {
        return None;
    }
    let det = u + v + w;
    if det == 0.0 {
        return None;
    }
    let az = sz * a[kz];
    let bz = sz * b[kz];
    let cz = sz * c[kz];
    let t_scaled = u * az + v * bz + w * cz;
    Some(TriHit { t: t_scaled / det, u, v, w, det })
}

/// True when a hit at `t` on triangle `id` replaces the best so far: closer, or as close with
/// a smaller triangle id (so the closest hit is unique and independent of the tree), and not
/// before `t_min`. `best_t` starts at the ray's t_max with `best_id = u32::MAX`, so a hit at
/// exactly t_max is accepted.
#[inline(always)]
pub fn closer(t: f32, id: u32, t_min: f32, best_t: f32, best_id: u32) -> bool {
    t >= t_min && (t < best_t || (t == best_t && id < best_id))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ray(o: [f32; 3], d: [f32; 3]) -> Ray {
        Ray { org: o, dir: d, t_min: 0.0, t_max: f32::INFINITY }
    }
    const TRI: TraceTri = TraceTri { v: [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], id: 0 };

    #[test]
    fn hand_worked_hit_and_miss() {
        let h = intersect(&RayPre::new(&ray([0.25, 0.25, 2.0], [0.0, 0.0, -1.0])), &TRI).unwrap();
        assert_eq!(h.t, 2.0);
        let b = h.barycentrics();
        assert!((b[1] - 0.25).abs() < 1e-6 && (b[2] - 0.25).abs() < 1e-6 && (b[0] - 0.5).abs() < 1e-6);
        // two-sided
        let h = intersect(&RayPre::new(&ray([0.25, 0.25, -3.0], [0.0, 0.0, 1.0])), &TRI).unwrap();
        assert_eq!(h.t, 3.0);
        assert!(intersect(&RayPre::new(&ray([0.75, 0.75, 2.0], [0.0, 0.0, -1.0])), &TRI).is_none());
        // the line hits behind the origin: t negative, the caller rejects it
        let h = intersect(&RayPre::new(&ray([0.25, 0.25, 2.0], [0.0, 0.0, 1.0])), &TRI).unwrap();
        assert_eq!(h.t, -2.0);
        // degenerate triangle
        let deg = TraceTri { v: [[0.0; 3], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]], id: 1 };
        assert!(intersect(&RayPre::new(&ray([0.5, 0.0, 1.0], [0.0, 0.0, -1.0])), &deg).is_none());
    }

    #[test]
    fn shared_edge_hits_exactly_one_side_or_both() {
        // Two triangles sharing the diagonal of the unit square; rays exactly on the diagonal.
        let t1 = TraceTri { v: [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0]], id: 0 };
        let t2 = TraceTri { v: [[0.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]], id: 1 };
        for i in 1..100 {
            let s = i as f32 / 100.0;
            let pre = RayPre::new(&ray([s - 0.013, s + 0.007, 1.0], [0.013, -0.007, -1.0]));
            let p = RayPre::new(&ray([s + 0.013, s - 0.007, 1.0], [-0.013, 0.007, -1.0]));
            assert!(intersect(&pre, &t1).is_some() || intersect(&pre, &t2).is_some(), "leak at {s}");
            assert!(intersect(&p, &t1).is_some() || intersect(&p, &t2).is_some(), "leak at {s}");
        }
    }
}
