//! Exact area of a triangle inside an axis-aligned box, the geometric kernel of EPO
//! (Aila, Karras & Laine 2013, Eq. 3): Sutherland–Hodgman clipping of the triangle against the
//! six box planes in f64, then the polygon's area by fan triangulation (vector area), f64.
//!
//! Semantics: boxes are **closed**. A point on a box face is inside the box, so a triangle
//! lying in a face plane counts in full, and one lying in the shared face of two boxes counts
//! in both. This is what a ray–box slab test does (it accepts boundary points, so a ray end
//! point on a shared face makes the traversal visit both boxes), and it is what keeps
//! A(Q(n)) ⊆ box(n) for flat boxes (planar geometry gives boxes of zero thickness, which an
//! open box would leave empty). An empty box holds nothing; a degenerate (zero-area) triangle
//! has area 0 in every box.
//!
//! A triangle clipped by six planes has at most 9 vertices, so polygons live on the stack.

use bvhq_core::{Aabb, Vec3};
use glam::DVec3;

/// The most vertices a triangle can have after clipping by the six planes of a box.
pub const MAX_CLIPPED_VERTICES: usize = 9;

type Vertices = [DVec3; MAX_CLIPPED_VERTICES];

/// A convex planar polygon of at most [`MAX_CLIPPED_VERTICES`] vertices, in f64.
#[derive(Clone, Copy, Debug)]
pub struct ConvexPolygon {
    vertices: Vertices,
    len: usize,
}

impl ConvexPolygon {
    pub const EMPTY: ConvexPolygon = ConvexPolygon { vertices: [DVec3::ZERO; MAX_CLIPPED_VERTICES], len: 0 };

    /// The triangle `tri` (f32 corners, converted exactly to f64).
    #[inline]
    pub fn triangle(tri: &[Vec3; 3]) -> ConvexPolygon {
        let mut p = ConvexPolygon::EMPTY;
        p.vertices[0] = tri[0].as_dvec3();
        p.vertices[1] = tri[1].as_dvec3();
        p.vertices[2] = tri[2].as_dvec3();
        p.len = 3;
        p
    }

    #[inline]
    pub fn vertices(&self) -> &[DVec3] {
        &self.vertices[..self.len]
    }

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

    /// The part of the polygon inside the closed box `b` (empty if `b` is empty).
    pub fn clip_to_box(&self, b: &Aabb) -> ConvexPolygon {
        let (lo, hi) = self.bounds();
        self.clip_to_box_within(lo, hi, b)
    }

    /// [`ConvexPolygon::clip_to_box`] for a polygon whose vertex bounds `lo..hi` are known
    /// ([`ConvexPolygon::bounds`]): only the planes of `b` that cut them are applied, so a
    /// polygon already clipped to a box around `b` costs only the planes the two boxes do not share.
    #[inline]
    pub fn clip_to_box_within(&self, lo: DVec3, hi: DVec3, b: &Aabb) -> ConvexPolygon {
        let mut out = ConvexPolygon::EMPTY;
        self.clip_to_box_into(lo, hi, b, &mut out);
        out
    }

    /// [`ConvexPolygon::clip_to_box_within`] writing the result to `out` (no copies of
    /// whole polygons: for inner loops that keep polygons in place).
    #[inline]
    pub fn clip_to_box_into(&self, lo: DVec3, hi: DVec3, b: &Aabb, out: &mut ConvexPolygon) {
        out.len = if b.is_empty() || self.len == 0 {
            0
        } else {
            clip_vertices_to_box(self.vertices(), lo, hi, b, &mut out.vertices)
        };
    }

    /// A point of the polygon from three uniform numbers in [0, 1): uniform by area
    /// (a fan triangle chosen by area with `u0`, then a uniform point in it).
    pub fn sample(&self, u0: f64, u1: f64, u2: f64) -> DVec3 {
        let v = &self.vertices;
        if self.len < 3 {
            return if self.len == 0 { DVec3::ZERO } else { v[0] };
        }
        let mut areas = [0.0f64; MAX_CLIPPED_VERTICES];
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
/// half-space) in `dst`; returns its vertex count. Crossing points are put exactly on the plane.
#[inline]
fn clip_half_space(src: &[DVec3], dst: &mut Vertices, axis: usize, plane: f64, sign: f64) -> usize {
    let n = src.len();
    let mut d = [0.0f64; MAX_CLIPPED_VERTICES];
    for i in 0..n {
        d[i] = sign * (src[i][axis] - plane);
    }
    let mut len = 0;
    for i in 0..n {
        let j = if i + 1 == n { 0 } else { i + 1 };
        // A convex polygon cut by one plane gains at most one vertex, so 3 + 6 = 9 bounds the
        // count; the `len` guards only protect against a (theoretically impossible) overflow.
        if d[i] >= 0.0 && len < MAX_CLIPPED_VERTICES {
            dst[len] = src[i];
            len += 1;
        }
        // a strict sign change: the edge crosses the plane between its ends
        if ((d[i] > 0.0 && d[j] < 0.0) || (d[i] < 0.0 && d[j] > 0.0)) && len < MAX_CLIPPED_VERTICES {
            let t = d[i] / (d[i] - d[j]);
            let mut p = src[i] + (src[j] - src[i]) * t;
            p[axis] = plane;
            dst[len] = p;
            len += 1;
        }
    }
    len
}

/// Clips the convex polygon `src`, whose bounds are `lo..hi`, to the closed box `b`, writing
/// the result to `out`; returns its vertex count. Only the planes that cut the bounds are
/// applied (a polygon inside a half-space stays inside it when clipped further); the passes
/// alternate between `out` and one scratch buffer so that the last one lands in `out`.
fn clip_vertices_to_box(src: &[DVec3], lo: DVec3, hi: DVec3, b: &Aabb, out: &mut Vertices) -> usize {
    let (blo, bhi) = (b.min.as_dvec3(), b.max.as_dvec3());
    if b.is_empty() || hi.cmplt(blo).any() || lo.cmpgt(bhi).any() {
        return 0;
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
        out[..src.len()].copy_from_slice(src);
        return src.len();
    }
    let mut scratch = [DVec3::ZERO; MAX_CLIPPED_VERTICES];
    let mut len = src.len();
    for (i, &(axis, plane, sign)) in planes[..count].iter().enumerate() {
        // pass i writes to `out` when an odd number of passes remains, so the last one does
        let to_out = (count - i) % 2 == 1;
        len = match (i == 0, to_out) {
            (true, true) => clip_half_space(src, out, axis, plane, sign),
            (true, false) => clip_half_space(src, &mut scratch, axis, plane, sign),
            (false, true) => clip_half_space(&scratch[..len], out, axis, plane, sign),
            (false, false) => {
                let n = len;
                clip_half_space(&out[..n], &mut scratch, axis, plane, sign)
            }
        };
        if len == 0 {
            return 0;
        }
    }
    len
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
pub fn clip_triangle_to_box(tri: &[Vec3; 3], b: &Aabb) -> ConvexPolygon {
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
    let src = ConvexPolygon::triangle(tri);
    let mut out = [DVec3::ZERO; MAX_CLIPPED_VERTICES];
    let n = clip_vertices_to_box(src.vertices(), tb.min.as_dvec3(), tb.max.as_dvec3(), b, &mut out);
    fan_area(&out[..n])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unit_triangle_and_half_box() {
        let t = [Vec3::ZERO, Vec3::X, Vec3::Y];
        let b = Aabb::new(Vec3::splat(-1.0), Vec3::splat(1.0));
        assert_eq!(triangle_box_area(&t, &b), 0.5);
        // x ≤ 0.5 keeps the triangle minus the corner triangle of legs 0.5: 0.5 − 0.125
        let h = Aabb::new(Vec3::splat(-1.0), Vec3::new(0.5, 1.0, 1.0));
        assert!((triangle_box_area(&t, &h) - 0.375).abs() < 1e-15);
    }
}
