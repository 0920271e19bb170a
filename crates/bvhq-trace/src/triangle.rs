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
//! The watertight test decides *whether* the ray hits; the reported distance comes from
//! [`plane_distance`]: the ray–plane distance of the accepted triangle in f64. The test's own
//! t = T/det is the quotient of two sums of products of sheared coordinates, which cancel when
//! a triangle is large against its distance from the origin (relative errors up to 10⁻³ were
//! seen on diffuse rays starting on big floor triangles); the f64 plane distance is accurate
//! to a few f32 ulps, so closest hits are decided on the true distances.
//!
//! Every kernel (scalar, SIMD, brute force) calls [`intersect`] or repeats its operations in
//! the same order ([`intersect4`]: four triangles of a leaf in SSE lanes; the SIMD kernel's
//! lanes) and takes the distance of every line hit from [`plane_distance`], so hit distances
//! are bit-identical across kernels. No fused multiply-add is used.

use crate::rays::Ray;

/// A triangle in trace order: its three corners and its scene triangle id (40 bytes).
#[derive(Clone, Copy, Debug, PartialEq)]
#[repr(C)]
pub struct TraceTri {
    /// The corners, in scene order.
    pub v: [[f32; 3]; 3],
    /// The scene triangle id (what a [`crate::scalar::Hit`] reports).
    pub id: u32,
}

/// γ(3) of Pharr, Jakob & Humphreys (PBRT 3, §3.9): the far slab distance is scaled by
/// 1 + 2γ(3) so that the box test is conservative under f32 rounding (Ize 2013). The kernels
/// fold the scale into the reciprocal ([`RayPre::inv_far`]): `(plane − org)·fl(inv·FAR_SCALE)`
/// carries the same four roundings as `fl((plane − org)·inv)·FAR_SCALE`, so the computed far
/// distance is still at least the exact one times (1 + 2γ(3))(1 − γ(4)) > 1, and the scaling
/// costs no operation per box.
pub const GAMMA3: f32 = 3.0 * (f32::EPSILON * 0.5) / (1.0 - 3.0 * (f32::EPSILON * 0.5));
/// 1 + 2γ(3): the factor the far slab distances are scaled by (see [`GAMMA3`]).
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
    /// The origin.
    pub org: [f32; 3],
    /// The direction as given (for [`plane_distance`]).
    pub dir: [f32; 3],
    /// Reciprocal direction in IEEE arithmetic: ±∞ for a zero component (the sign of the
    /// zero). A slab distance `(plane − org)·∞` is then ±∞ (the ray never crosses that plane)
    /// or, for a ray lying in the plane, 0·∞ = NaN; the box tests take max / min with the
    /// slab distance as the first operand, so a NaN loses and the ray counts as inside the
    /// closed slab: a ray in a box's face plane touches the box.
    pub inv: [f32; 3],
    /// `inv · FAR_SCALE`: the reciprocal the far slab distances are computed with.
    pub inv_far: [f32; 3],
    /// 1 where the reciprocal direction is negative: the index of the near slab plane.
    pub neg: [usize; 3],
    /// Woop's axis permutation: kz = the largest |direction| axis, then kx, ky (each < 3).
    pub k: [usize; 3],
    /// The origin in Woop's axis order: `org[kx], org[ky], org[kz]`.
    pub org_k: [f32; 3],
    /// Shear constants Sx, Sy, Sz.
    pub shear: [f32; 3],
    /// The ray's t_min.
    pub t_min: f32,
    /// The ray's t_max.
    pub t_max: f32,
}

impl RayPre {
    /// The reciprocal direction [`RayPre::inv`], [`RayPre::inv_far`] and the near-plane
    /// indices [`RayPre::neg`] alone (what a box test needs).
    #[inline(always)]
    pub fn reciprocal(ray: &Ray) -> ([f32; 3], [f32; 3], [usize; 3]) {
        let d = &ray.dir;
        let mut inv = [0.0f32; 3];
        let mut neg = [0usize; 3];
        for a in 0..3 {
            inv[a] = 1.0 / d[a];
            neg[a] = (inv[a] < 0.0) as usize;
        }
        (inv, inv.map(|i| i * FAR_SCALE), neg)
    }

    /// The constants of `ray`.
    #[inline(always)]
    pub fn new(ray: &Ray) -> RayPre {
        // Read through the reference: a local copy of `dir` is spilled to the stack (it is
        // indexed by the computed axes below) by two integer stores that the 8-byte loads
        // of its components then straddle, which stalls every ray on a failed
        // store-to-load forward.
        let d = &ray.dir;
        let (inv, inv_far, neg) = Self::reciprocal(ray);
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
        let o = &ray.org;
        RayPre {
            org: *o,
            dir: *d,
            inv,
            inv_far,
            neg,
            k: [kx, ky, kz],
            org_k: [o[kx], o[ky], o[kz]],
            shear,
            t_min: ray.t_min,
            t_max: ray.t_max,
        }
    }
}

/// A hit of [`intersect`]: the distance and the scaled barycentrics (u, v, w) with their sum.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TriHit {
    /// Hit distance along the ray (the plane distance, [`plane_distance`]).
    pub t: f32,
    /// Scaled barycentric U (weight of v0 times `det`).
    pub u: f32,
    /// Scaled barycentric V (weight of v1 times `det`).
    pub v: f32,
    /// Scaled barycentric W (weight of v2 times `det`).
    pub w: f32,
    /// U + V + W, the determinant the scaled barycentrics divide by.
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

/// The distance along the ray to the plane of `tri`, in f64: with n = (v1 − v0) × (v2 − v0),
/// t = n·(v0 − org) / n·dir. The differences and products of f32 inputs are exact or rounded
/// once in f64, so the result is within a few f32 ulps of the exact distance unless the ray
/// is nearly parallel to the plane (then the watertight test rarely accepts the triangle).
/// `fallback` (the test's T/det) is returned when the plane distance is not finite.
#[inline(always)]
pub fn plane_distance(pre: &RayPre, tri: &TraceTri, fallback: f32) -> f32 {
    let p = |c: usize| [tri.v[c][0] as f64, tri.v[c][1] as f64, tri.v[c][2] as f64];
    let (v0, v1, v2) = (p(0), p(1), p(2));
    let e1 = [v1[0] - v0[0], v1[1] - v0[1], v1[2] - v0[2]];
    let e2 = [v2[0] - v0[0], v2[1] - v0[1], v2[2] - v0[2]];
    let n = [e1[1] * e2[2] - e1[2] * e2[1], e1[2] * e2[0] - e1[0] * e2[2], e1[0] * e2[1] - e1[1] * e2[0]];
    let o = [pre.org[0] as f64, pre.org[1] as f64, pre.org[2] as f64];
    let w = [v0[0] - o[0], v0[1] - o[1], v0[2] - o[2]];
    let num = n[0] * w[0] + n[1] * w[1] + n[2] * w[2];
    let den = n[0] * pre.dir[0] as f64 + n[1] * pre.dir[1] as f64 + n[2] * pre.dir[2] as f64;
    let t = (num / den) as f32;
    if t.is_finite() {
        t
    } else {
        fallback
    }
}

/// The watertight test. Returns the hit with its distance from [`plane_distance`] (any t:
/// the caller checks the range), or `None` when the ray's line misses the triangle or the
/// triangle is degenerate.
///
/// The corners are read in the ray's axis order straight from the triangle (no temporary
/// copy): `a[k] = v0[k] - org[k]`, the same subtraction in the same order as the paper's
/// `A = v0 - org` followed by the permutation, so every kernel gets bit-identical results.
#[inline(always)]
pub fn intersect(pre: &RayPre, tri: &TraceTri) -> Option<TriHit> {
    // `min(2)` is a no-op (RayPre::new makes every k < 3); it lets the compiler drop the
    // bounds checks of the nine loads below.
    let kx = pre.k[0].min(2);
    let ky = pre.k[1].min(2);
    let kz = pre.k[2].min(2);
    let [okx, oky, okz] = pre.org_k;
    let [sx, sy, sz] = pre.shear;
    let v = &tri.v;
    let (akx, aky, akz) = (v[0][kx] - okx, v[0][ky] - oky, v[0][kz] - okz);
    let (bkx, bky, bkz) = (v[1][kx] - okx, v[1][ky] - oky, v[1][kz] - okz);
    let (ckx, cky, ckz) = (v[2][kx] - okx, v[2][ky] - oky, v[2][kz] - okz);
    let ax = akx - sx * akz;
    let ay = aky - sy * akz;
    let bx = bkx - sx * bkz;
    let by = bky - sy * bkz;
    let cx = ckx - sx * ckz;
    let cy = cky - sy * ckz;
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
    let az = sz * akz;
    let bz = sz * bkz;
    let cz = sz * ckz;
    let t_scaled = u * az + v * bz + w * cz;
    Some(TriHit { t: plane_distance(pre, tri, t_scaled / det), u, v, w, det })
}

/// Up to four triangles of a leaf at once (x86-64 SSE): lane `l` computes exactly what
/// [`intersect`] computes for `quad[l]` (the same operations in the same order; a lane with an
/// exact zero edge function is redone by [`intersect`] itself), so the hits are bit-identical.
/// Only the first `valid` lanes count (pad the others with any triangle). Returns the mask of
/// lanes whose line hits their triangle and each hit lane's [`plane_distance`].
#[cfg(target_arch = "x86_64")]
#[inline(always)]
pub fn intersect4(pre: &RayPre, quad: [&TraceTri; 4], valid: usize) -> (u32, [f32; 4]) {
    use std::arch::x86_64::*;
    // SAFETY: SSE is part of the x86-64 baseline; the loads: see `row`, the store: see `t`.
    unsafe {
        let valid_mask = (1u32 << valid.min(4)) - 1;
        // Corner `v` of the four triangles as (x, y, z) registers: load each triangle's row
        // (x, y, z, next float) and transpose.
        let corner = |v: usize| -> [__m128; 3] {
            // SAFETY: the 16 bytes read start at corner v (offset 12·v ≤ 24) of a 40-byte
            // TraceTri, so they lie inside it; the pointer is derived from the whole triangle.
            let row = |t: &TraceTri| _mm_loadu_ps((t as *const TraceTri as *const f32).add(3 * v));
            let (r0, r1, r2, r3) = (row(quad[0]), row(quad[1]), row(quad[2]), row(quad[3]));
            let t0 = _mm_unpacklo_ps(r0, r1); // x0 x1 y0 y1
            let t1 = _mm_unpacklo_ps(r2, r3); // x2 x3 y2 y3
            let t2 = _mm_unpackhi_ps(r0, r1); // z0 z1 . .
            let t3 = _mm_unpackhi_ps(r2, r3); // z2 z3 . .
            [_mm_movelh_ps(t0, t1), _mm_movehl_ps(t1, t0), _mm_movelh_ps(t2, t3)]
        };
        let kx = pre.k[0].min(2);
        let ky = pre.k[1].min(2);
        let kz = pre.k[2].min(2);
        let (okx, oky, okz) = (_mm_set1_ps(pre.org_k[0]), _mm_set1_ps(pre.org_k[1]), _mm_set1_ps(pre.org_k[2]));
        let (sx, sy, sz) = (_mm_set1_ps(pre.shear[0]), _mm_set1_ps(pre.shear[1]), _mm_set1_ps(pre.shear[2]));
        let rel = |c: [__m128; 3]| (_mm_sub_ps(c[kx], okx), _mm_sub_ps(c[ky], oky), _mm_sub_ps(c[kz], okz));
        let (akx, aky, akz) = rel(corner(0));
        let (bkx, bky, bkz) = rel(corner(1));
        let (ckx, cky, ckz) = rel(corner(2));
        let ax = _mm_sub_ps(akx, _mm_mul_ps(sx, akz));
        let ay = _mm_sub_ps(aky, _mm_mul_ps(sy, akz));
        let bx = _mm_sub_ps(bkx, _mm_mul_ps(sx, bkz));
        let by = _mm_sub_ps(bky, _mm_mul_ps(sy, bkz));
        let cx = _mm_sub_ps(ckx, _mm_mul_ps(sx, ckz));
        let cy = _mm_sub_ps(cky, _mm_mul_ps(sy, ckz));
        let u = _mm_sub_ps(_mm_mul_ps(cx, by), _mm_mul_ps(cy, bx));
        let v = _mm_sub_ps(_mm_mul_ps(ax, cy), _mm_mul_ps(ay, cx));
        let w = _mm_sub_ps(_mm_mul_ps(bx, ay), _mm_mul_ps(by, ax));
        let zero = _mm_setzero_ps();
        let any_zero = _mm_or_ps(_mm_or_ps(_mm_cmpeq_ps(u, zero), _mm_cmpeq_ps(v, zero)), _mm_cmpeq_ps(w, zero));
        let any_neg = _mm_or_ps(_mm_or_ps(_mm_cmplt_ps(u, zero), _mm_cmplt_ps(v, zero)), _mm_cmplt_ps(w, zero));
        let any_pos = _mm_or_ps(_mm_or_ps(_mm_cmpgt_ps(u, zero), _mm_cmpgt_ps(v, zero)), _mm_cmpgt_ps(w, zero));
        let exact_zero = _mm_movemask_ps(any_zero) as u32 & valid_mask;
        let outside = _mm_and_ps(any_neg, any_pos);
        let det = _mm_add_ps(_mm_add_ps(u, v), w);
        let miss = _mm_or_ps(outside, _mm_cmpeq_ps(det, zero));
        let t_scaled = _mm_add_ps(
            _mm_add_ps(_mm_mul_ps(u, _mm_mul_ps(sz, akz)), _mm_mul_ps(v, _mm_mul_ps(sz, bkz))),
            _mm_mul_ps(w, _mm_mul_ps(sz, ckz)),
        );
        let mut hit = !(_mm_movemask_ps(miss) as u32) & valid_mask;
        let mut t = [0.0f32; 4];
        // `t` has room for four f32s (unaligned store).
        _mm_storeu_ps(t.as_mut_ptr(), _mm_div_ps(t_scaled, det));
        if exact_zero != 0 {
            for l in 0..4 {
                if exact_zero & (1 << l) != 0 {
                    match intersect(pre, quad[l]) {
                        Some(h) => {
                            hit |= 1 << l;
                            t[l] = h.t;
                        }
                        None => hit &= !(1 << l),
                    }
                }
            }
        }
        // The distances of the other hit lanes (the redone lanes have theirs from `intersect`).
        let mut rest = hit & !exact_zero;
        while rest != 0 {
            let l = rest.trailing_zeros() as usize;
            rest &= rest - 1;
            t[l] = plane_distance(pre, quad[l], t[l]);
        }
        (hit, t)
    }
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

    /// The four-lane test against the one-triangle test: random, degenerate, axis-aligned
    /// and edge-sharing triangles (exact-zero edge functions), random rays, every lane count.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn four_lane_test_equals_one_triangle_test() {
        let mut rng = bvhq_core::rng::Rng::new(5);
        let c = |rng: &mut bvhq_core::rng::Rng| ((rng.f32() - 0.5) * 8.0).round() * 0.25;
        let mut tris = Vec::new();
        for i in 0..64u32 {
            let mut v = [[0.0f32; 3]; 3];
            for corner in v.iter_mut() {
                *corner = [c(&mut rng), c(&mut rng), c(&mut rng)];
            }
            if i % 9 == 0 {
                v[2] = v[1]; // degenerate
            }
            if i % 4 == 1 {
                v[0][2] = 0.0; // shares the plane z = 0 (exact zeros on its edges)
                v[1][2] = 0.0;
                v[2][2] = 0.0;
            }
            tris.push(TraceTri { v, id: i });
        }
        let (mut hits, mut zeros) = (0, 0);
        for i in 0..3000 {
            let o = [c(&mut rng), c(&mut rng), c(&mut rng) + 1.0];
            let mut d = [rng.f32() - 0.5, rng.f32() - 0.5, rng.f32() - 0.5];
            if i % 5 == 0 {
                d = [0.0, 0.0, -1.0]; // through grid points: exact zeros
            }
            let pre = RayPre::new(&ray(o, d));
            let first = (i * 4) % 60;
            let valid = 1 + i % 4;
            let quad = [0, 1, 2, 3].map(|l| &tris[first + l.min(valid - 1)]);
            let (mask, t) = intersect4(&pre, quad, valid);
            for l in 0..4 {
                let expect = if l < valid { intersect(&pre, quad[l]) } else { None };
                assert_eq!(mask & (1 << l) != 0, expect.is_some(), "ray {i} lane {l}");
                if let Some(h) = expect {
                    assert_eq!(h.t.to_bits(), t[l].to_bits(), "ray {i} lane {l}");
                    hits += 1;
                    zeros += (h.u == 0.0 || h.v == 0.0 || h.w == 0.0) as u32;
                }
            }
        }
        assert!(hits > 300 && zeros > 20, "too few cases: {hits} hits, {zeros} on edges");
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
