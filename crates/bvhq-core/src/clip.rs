//! Clipping a triangle to axis-aligned boxes and half-spaces: Sutherland–Hodgman in f64.
//!
//! One clipper serves both users of triangle ∩ box:
//! - the quality metrics (Aila, Karras & Laine 2013, Eq. 3): the exact area of a triangle
//!   inside a node box, [`triangle_box_area`] and [`ConvexPolygon::area`];
//! - the splitting builders (SBVH: Stich, Friedrich & Dietrich 2009; the STreelet pre-pass:
//!   Karras & Aila 2013): the tight, conservative f32 box of a fragment,
//!   [`ConvexPolygon::conservative_bounds`].
//!
//! Semantics: boxes and half-spaces are **closed**. A point on a box face is inside the box,
//! so a triangle lying in a face plane counts in full, and one lying in the shared face of two
//! boxes counts in both. This is what a ray–box slab test does (it accepts boundary points),
//! and it keeps A(Q(n)) ⊆ box(n) for flat boxes (planar geometry gives boxes of zero
//! thickness, which an open box would leave empty). An empty box holds nothing; a degenerate
//! (zero-area) triangle has area 0 in every box.
//!
//! One clipping step keeps the part of a polygon with `sign · (x_axis − plane) ≥ 0`: every
//! vertex on the kept side in order, and after a vertex, the crossing of the edge to the next
//! one when the edge changes sign strictly, put exactly on the plane. A box clip applies only
//! the planes that cut the polygon's vertex bounds, in the order x min, x max, y min, … .
//! Results are deterministic to the bit: the metrics and the builders rely on that.
//!
//! Polygons live on the stack with a fixed capacity `N`. A convex polygon cut by one plane
//! gains at most one vertex, so a triangle clipped by k planes has at most 3 + k vertices
//! ([`MAX_CLIPPED_VERTICES`] = 9 for a box). Numerically nearly-collinear vertices can in
//! principle give more; a step that would exceed the capacity reports it, keeping the first
//! `N` vertices, and callers choose: the metrics keep the truncated polygon, the builders
//! fall back to box-only bounds (still conservative).

use crate::{Aabb, Vec3};
use glam::DVec3;

/// The most vertices a triangle can have after clipping by the six planes of a box.
pub const MAX_CLIPPED_VERTICES: usize = 9;

/// A convex planar polygon of at most `N` vertices, in f64 (the part of a triangle inside
/// some box).
#[derive(Clone, Copy, Debug)]
pub struct ConvexPolygon<const N: usize> {
    vertices: [DVec3; N],
    len: usize,
}

impl<const N: usize> ConvexPolygon<N> {
    /// The polygon with no vertices (what clipping leaves of a triangle outside the box).
    pub const EMPTY: ConvexPolygon<N> = ConvexPolygon { vertices: [DVec3::ZERO; N], len: 0 };

    /// The triangle `tri` (f32 corners, converted exactly to f64).
    #[inline]
    pub fn triangle(tri: &[Vec3; 3]) -> ConvexPolygon<N> {
        let mut p = Self::EMPTY;
        p.vertices[0] = tri[0].as_dvec3();
        p.vertices[1] = tri[1].as_dvec3();
        p.vertices[2] = tri[2].as_dvec3();
        p.len = 3;
        p
    }

    /// The vertices in order around the polygon.
    #[inline]
    pub fn vertices(&self) -> &[DVec3] {
        &self.vertices[..self.len]
    }

    /// True when no vertex is left.
    #[inline]
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Area by fan triangulation from the first vertex: half the length of the summed cross
    /// products (the vector area, exact for a planar polygon).
    #[inline]
    pub fn area(&self) -> f64 {
        fan_area(self.vertices())
    }

    /// The bounds `(min, max)` of the vertices in f64 (`+inf`, `-inf` for an empty polygon).
    #[inline]
    pub fn bounds(&self) -> (DVec3, DVec3) {
        let (mut lo, mut hi) = (DVec3::INFINITY, DVec3::NEG_INFINITY);
        for v in self.vertices() {
            lo = lo.min(*v);
            hi = hi.max(*v);
        }
        (lo, hi)
    }

    /// The part of the polygon inside the closed box `b` (empty if `b` is empty); truncated
    /// to `N` vertices in the (not expected) case of overflow.
    pub fn clip_to_box(&self, b: &Aabb) -> ConvexPolygon<N> {
        let (lo, hi) = self.bounds();
        self.clip_to_box_within(lo, hi, b)
    }

    /// [`ConvexPolygon::clip_to_box`], `None` if a step would exceed the capacity.
    pub fn try_clip_to_box(&self, b: &Aabb) -> Option<ConvexPolygon<N>> {
        let (lo, hi) = self.bounds();
        let mut out = Self::EMPTY;
        self.clip_to_box_into(lo, hi, b, &mut out).then_some(out)
    }

    /// [`ConvexPolygon::clip_to_box`] for a polygon whose vertex bounds `lo..hi` are known
    /// ([`ConvexPolygon::bounds`]): only the planes of `b` that cut them are applied, so a
    /// polygon already clipped to a box around `b` costs only the planes the two boxes do not share.
    #[inline]
    pub fn clip_to_box_within(&self, lo: DVec3, hi: DVec3, b: &Aabb) -> ConvexPolygon<N> {
        let mut out = Self::EMPTY;
        self.clip_to_box_into(lo, hi, b, &mut out);
        out
    }

    /// [`ConvexPolygon::clip_to_box_within`] writing the result to `out` (no copies of
    /// whole polygons: for inner loops that keep polygons in place). False when a step would
    /// have exceeded the capacity (`out` then holds the truncated polygon).
    #[inline]
    pub fn clip_to_box_into(&self, lo: DVec3, hi: DVec3, b: &Aabb, out: &mut ConvexPolygon<N>) -> bool {
        if b.is_empty() || self.len == 0 {
            out.len = 0;
            return true;
        }
        let (len, complete) = clip_vertices_to_box(self.vertices(), lo, hi, b, &mut out.vertices);
        out.len = len;
        complete
    }

    /// The part with coordinate `axis` ≤ `pos` (`keep_below`) or ≥ `pos` (closed
    /// half-spaces); `None` if the capacity would overflow.
    pub fn try_clip_half_space(&self, axis: usize, pos: f64, keep_below: bool) -> Option<ConvexPolygon<N>> {
        let pts = self.vertices();
        let inside = |p: &DVec3| if keep_below { p[axis] <= pos } else { p[axis] >= pos };
        if pts.iter().all(inside) {
            return Some(*self);
        }
        let mut out = Self::EMPTY;
        let sign = if keep_below { -1.0 } else { 1.0 };
        let (len, complete) = clip_half_space(pts, &mut out.vertices, axis, pos, sign);
        out.len = len;
        complete.then_some(out)
    }

    /// True when some vertex lies strictly below (`below`) or above `pos` on `axis`.
    #[inline]
    pub fn reaches_beyond(&self, axis: usize, pos: f64, below: bool) -> bool {
        self.vertices().iter().any(|p| if below { p[axis] < pos } else { p[axis] > pos })
    }

    /// The f64 bounds, rounded outward to f32 and intersected with `within`
    /// (empty if the polygon is).
    pub fn conservative_bounds(&self, within: &Aabb) -> Aabb {
        if self.is_empty() {
            return Aabb::EMPTY;
        }
        let (lo, hi) = self.bounds();
        let b = Aabb::new(
            Vec3::new(round_down(lo.x), round_down(lo.y), round_down(lo.z)),
            Vec3::new(round_up(hi.x), round_up(hi.y), round_up(hi.z)),
        );
        b.intersection(within)
    }

    /// A point of the polygon from three uniform numbers in [0, 1): uniform by area
    /// (a fan triangle chosen by area with `u0`, then a uniform point in it).
    pub fn sample(&self, u0: f64, u1: f64, u2: f64) -> DVec3 {
        let v = &self.vertices;
        if self.len < 3 {
            return if self.len == 0 { DVec3::ZERO } else { v[0] };
        }
        let mut areas = [0.0f64; N];
        let mut total = 0.0;
        for i in 1..self.len - 1 {
            areas[i] = 0.5 * (v[i] - v[0]).cross(v[i + 1] - v[0]).length();
            total += areas[i];
        }
        let mut target = u0 * total;
        let mut k = self.len - 2;
        for (i, &a) in areas.iter().enumerate().take(self.len - 1).skip(1) {
            if target < a {
                k = i;
                break;
            }
            target -= a;
        }
        sample_triangle(v[0], v[k], v[k + 1], u1, u2)
    }
}

/// Sutherland–Hodgman step: keeps the part of `src` with `sign · (x_axis − plane) ≥ 0` (closed
/// half-space) in `dst`; returns its vertex count and false when it had to drop vertices
/// beyond the capacity. Crossing points are put exactly on the plane.
#[inline]
fn clip_half_space<const N: usize>(
    src: &[DVec3],
    dst: &mut [DVec3; N],
    axis: usize,
    plane: f64,
    sign: f64,
) -> (usize, bool) {
    let n = src.len();
    let mut complete = true;
    let mut len = 0;
    let dist = |p: &DVec3| sign * (p[axis] - plane);
    let mut d_next = dist(&src[0]);
    for i in 0..n {
        let j = if i + 1 == n { 0 } else { i + 1 };
        let d_i = d_next;
        let d_j = dist(&src[j]);
        d_next = d_j;
        if d_i >= 0.0 {
            if len < N {
                dst[len] = src[i];
                len += 1;
            } else {
                complete = false;
            }
        }
        // a strict sign change: the edge crosses the plane between its ends
        if (d_i > 0.0 && d_j < 0.0) || (d_i < 0.0 && d_j > 0.0) {
            if len < N {
                let t = d_i / (d_i - d_j);
                let mut p = src[i] + (src[j] - src[i]) * t;
                p[axis] = plane;
                dst[len] = p;
                len += 1;
            } else {
                complete = false;
            }
        }
    }
    (len, complete)
}

/// Clips the convex polygon `src`, whose bounds are `lo..hi`, to the closed box `b`, writing
/// the result to `out`; returns its vertex count and whether every step fitted the capacity.
/// Only the planes that cut the bounds are applied (a polygon inside a half-space stays
/// inside it when clipped further); the passes alternate between `out` and one scratch buffer
/// so that the last one lands in `out`.
fn clip_vertices_to_box<const N: usize>(
    src: &[DVec3],
    lo: DVec3,
    hi: DVec3,
    b: &Aabb,
    out: &mut [DVec3; N],
) -> (usize, bool) {
    let (blo, bhi) = (b.min.as_dvec3(), b.max.as_dvec3());
    if b.is_empty() || hi.cmplt(blo).any() || lo.cmpgt(bhi).any() {
        return (0, true);
    }
    // the planes to apply: (axis, plane, sign)
    let mut planes = [(0usize, 0.0f64, 0.0f64); 6];
    let mut count = 0;
    for axis in 0..3 {
        if lo[axis] < blo[axis] {
            planes[count] = (axis, blo[axis], 1.0);
            count += 1;
        }
        if hi[axis] > bhi[axis] {
            planes[count] = (axis, bhi[axis], -1.0);
            count += 1;
        }
    }
    if count == 0 {
        let n = src.len().min(N);
        out[..n].copy_from_slice(&src[..n]);
        return (n, n == src.len());
    }
    let mut scratch = [DVec3::ZERO; N];
    let mut len = src.len();
    let mut complete = true;
    for (i, &(axis, plane, sign)) in planes[..count].iter().enumerate() {
        // pass i writes to `out` when an odd number of passes remains, so the last one does
        let to_out = (count - i) % 2 == 1;
        let (n, ok) = match (i == 0, to_out) {
            (true, true) => clip_half_space(src, out, axis, plane, sign),
            (true, false) => clip_half_space(src, &mut scratch, axis, plane, sign),
            (false, true) => clip_half_space(&scratch[..len], out, axis, plane, sign),
            (false, false) => clip_half_space(&out[..len], &mut scratch, axis, plane, sign),
        };
        len = n;
        complete &= ok;
        if len == 0 {
            return (0, complete);
        }
    }
    (len, complete)
}

/// Area of the convex polygon `v` (vector area of the fan from `v[0]`).
#[inline]
fn fan_area(v: &[DVec3]) -> f64 {
    if v.len() < 3 {
        return 0.0;
    }
    let mut sum = DVec3::ZERO;
    for i in 1..v.len() - 1 {
        sum += (v[i] - v[0]).cross(v[i + 1] - v[0]);
    }
    0.5 * sum.length()
}

/// A uniform point of triangle (a, b, c) from two uniform numbers (square-root warping).
#[inline]
pub fn sample_triangle(a: DVec3, b: DVec3, c: DVec3, u1: f64, u2: f64) -> DVec3 {
    let s = u1.sqrt();
    a * (1.0 - s) + b * (s * (1.0 - u2)) + c * (s * u2)
}

/// Area of a triangle in f64 (the same formula as `Scene::triangle_area`).
#[inline]
pub fn triangle_area(tri: &[Vec3; 3]) -> f64 {
    let [a, b, c] = tri.map(|v| v.as_dvec3());
    0.5 * (b - a).cross(c - a).length()
}

/// The part of triangle `tri` inside the closed box `b`, as a convex polygon.
pub fn clip_triangle_to_box(tri: &[Vec3; 3], b: &Aabb) -> ConvexPolygon<MAX_CLIPPED_VERTICES> {
    ConvexPolygon::triangle(tri).clip_to_box(b)
}

/// Area of triangle `tri` inside the closed box `b`.
///
/// Fast paths: a triangle whose box lies inside `b` has its whole area (no clipping); one whose
/// box misses `b`, or only touches it in a face plane the triangle is not flat in, has 0;
/// otherwise only the planes that cut the triangle's box are clipped.
#[inline]
pub fn triangle_box_area(tri: &[Vec3; 3], b: &Aabb) -> f64 {
    let tb = Aabb::from_points(tri);
    if !tb.overlaps(b) {
        return 0.0;
    }
    if b.contains_aabb(&tb) {
        return triangle_area(tri);
    }
    for axis in 0..3 {
        let touching = tb.max[axis] == b.min[axis] || tb.min[axis] == b.max[axis];
        if touching && tb.min[axis] < tb.max[axis] {
            return 0.0; // the common part lies in a plane the triangle crosses: a segment at most
        }
    }
    let src = ConvexPolygon::<MAX_CLIPPED_VERTICES>::triangle(tri);
    let mut out = [DVec3::ZERO; MAX_CLIPPED_VERTICES];
    let (n, _) = clip_vertices_to_box(src.vertices(), tb.min.as_dvec3(), tb.max.as_dvec3(), b, &mut out);
    fan_area(&out[..n])
}

/// The largest f32 ≤ `x`. Branch-free (the nearest f32 is above `x` about half the time, a
/// badly predicted branch in the builders' chopping loops).
#[inline]
pub fn round_down(x: f64) -> f32 {
    let f = x as f32;
    let bits = f.to_bits();
    // the next f32 toward −∞ of a finite or infinite f (−0 and +0 step to the −tiny)
    let stepped = if f > 0.0 {
        bits - 1
    } else if f < 0.0 {
        bits + 1
    } else {
        0x8000_0001
    };
    if f as f64 > x {
        f32::from_bits(stepped)
    } else {
        f
    }
}

/// The smallest f32 ≥ `x`.
#[inline]
pub fn round_up(x: f64) -> f32 {
    -round_down(-x)
}

#[cfg(test)]
mod tests {
    use super::*;

    type Poly = ConvexPolygon<16>;

    fn tri() -> [Vec3; 3] {
        [Vec3::ZERO, Vec3::new(2.0, 0.0, 0.0), Vec3::new(0.0, 2.0, 1.0)]
    }

    #[test]
    fn unit_triangle_and_half_box() {
        let t = [Vec3::ZERO, Vec3::X, Vec3::Y];
        let b = Aabb::new(Vec3::splat(-1.0), Vec3::splat(1.0));
        assert_eq!(triangle_box_area(&t, &b), 0.5);
        // x ≤ 0.5 keeps the triangle minus the corner triangle of legs 0.5: 0.5 − 0.125
        let h = Aabb::new(Vec3::splat(-1.0), Vec3::new(0.5, 1.0, 1.0));
        assert!((triangle_box_area(&t, &h) - 0.375).abs() < 1e-15);
        assert!((clip_triangle_to_box(&t, &h).area() - 0.375).abs() < 1e-15);
    }

    #[test]
    fn rounding_is_outward() {
        for x in [0.1f64, -0.1, 1e-30, -1e-30, 3.0, 1.0 / 3.0, -7.7e20] {
            assert!((round_down(x) as f64) <= x && (round_up(x) as f64) >= x, "{x}");
            assert!(round_up(x) as f64 - round_down(x) as f64 <= 2.0 * x.abs() * f32::EPSILON as f64 + 1e-44);
        }
        assert_eq!(round_down(2.0), 2.0);
        assert_eq!(round_up(2.0), 2.0);
    }

    /// The next f32 toward +∞ (reference for the rounding test).
    fn next_up(f: f32) -> f32 {
        if f == 0.0 {
            return f32::from_bits(1);
        }
        let b = f.to_bits();
        f32::from_bits(if f > 0.0 { b + 1 } else { b - 1 })
    }

    #[test]
    fn rounding_gives_the_nearest_f32_on_the_outer_side() {
        let mut r = crate::rng::Rng::new(17);
        let mut xs = vec![0.0, -0.0, 1e-46, -1e-46, 1e-300, -1e-300, f32::MAX as f64, -(f32::MAX as f64), 1e39, -1e39];
        for _ in 0..20_000 {
            let m = (r.f32() as f64 - 0.5) * 2.0 + (r.f32() as f64) * 1e-9;
            xs.push(m * 10f64.powi((r.f32() * 80.0) as i32 - 40));
        }
        for x in xs {
            let d = round_down(x);
            assert!(d as f64 <= x && next_up(d) as f64 > x, "round_down({x:e}) = {d:e}");
            let u = round_up(x);
            assert!(u as f64 >= x && (-next_up(-u) as f64) < x, "round_up({x:e}) = {u:e}");
        }
    }

    #[test]
    fn clipping_to_box_is_tight_and_empty_when_apart() {
        let t = tri();
        let b = Aabb::new(Vec3::new(0.0, 1.5, -1.0), Vec3::new(5.0, 5.0, 5.0));
        let c = Poly::triangle(&t).try_clip_to_box(&b).unwrap().conservative_bounds(&b);
        // the tip above y = 1.5 reaches x ≤ 0.5 only
        assert!((c.max.x - 0.5).abs() < 1e-6 && c.min.y == 1.5, "{c:?}");
        let far = Aabb::new(Vec3::splat(10.0), Vec3::splat(11.0));
        assert!(Poly::triangle(&t).try_clip_to_box(&far).unwrap().conservative_bounds(&far).is_empty());
        assert_eq!(triangle_box_area(&t, &far), 0.0);
    }

    #[test]
    fn half_space_clips_keep_the_closed_side_and_split_the_area() {
        let t = tri();
        let p = Poly::triangle(&t);
        let below = p.try_clip_half_space(0, 1.0, true).unwrap();
        let above = p.try_clip_half_space(0, 1.0, false).unwrap();
        assert!(below.vertices().iter().all(|v| v.x <= 1.0));
        assert!(above.vertices().iter().all(|v| v.x >= 1.0));
        assert!((below.area() + above.area() - p.area()).abs() < 1e-12);
        // the right part is the corner triangle (1,0,0), (2,0,0), (1,1,0.5)
        assert_eq!(above.vertices().len(), 3);
        assert!(p.reaches_beyond(0, 1.0, true) && p.reaches_beyond(0, 1.0, false));
        assert!(!above.reaches_beyond(0, 1.0, true));
        // a half-space holding every vertex returns the polygon unchanged
        assert_eq!(p.try_clip_half_space(0, 5.0, true).unwrap().vertices(), p.vertices());
    }

    #[test]
    fn a_step_beyond_the_capacity_is_reported() {
        // a triangle cut by a box on every side needs more than 4 vertices
        let t = [Vec3::new(-1.0, -1.0, 0.0), Vec3::new(3.0, -1.0, 0.0), Vec3::new(-1.0, 3.0, 0.0)];
        let b = Aabb::new(Vec3::new(0.0, 0.0, -1.0), Vec3::new(1.5, 1.5, 1.0));
        assert!(ConvexPolygon::<4>::triangle(&t).try_clip_to_box(&b).is_none());
        let whole = ConvexPolygon::<16>::triangle(&t).try_clip_to_box(&b).unwrap();
        assert_eq!(whole.vertices().len(), 5);
        // the truncating form keeps the first vertices
        assert_eq!(ConvexPolygon::<4>::triangle(&t).clip_to_box(&b).vertices().len(), 4);
    }

    #[test]
    fn sampling_stays_inside_the_clipped_polygon() {
        let t = tri();
        let b = Aabb::new(Vec3::new(0.5, 0.2, -1.0), Vec3::new(1.5, 1.0, 1.0));
        let p = clip_triangle_to_box(&t, &b);
        let mut r = crate::rng::Rng::new(3);
        for _ in 0..1000 {
            let s = p.sample(r.f32() as f64, r.f32() as f64, r.f32() as f64);
            let tol = 1e-9;
            assert!(s.x >= 0.5 - tol && s.x <= 1.5 + tol && s.y >= 0.2 - tol && s.y <= 1.0 + tol, "{s:?}");
        }
    }
}
