//! Clipping a triangle to axis-aligned boxes and half-spaces, for the splitting builders
//! (SBVH: Stich, Friedrich & Dietrich 2009; the STreelet pre-pass: Karras & Aila 2013).
//!
//! A split reference stands for the *fragment* triangle ∩ reference box. Splitting a fragment
//! at a plane clips the actual triangle (the core's Sutherland–Hodgman clipper in f64,
//! [`bvhq_core::clip`], the one the metrics use; not just the box), takes
//! the bounds of each side's polygon, rounds them outward to f32 and intersects them with the
//! side's half of the old box, so every new box is conservative, lies inside its old box and
//! inside the triangle's box.
//!
//! The plane belongs to one side only: [`split_fragment`] reports a side only when the polygon
//! reaches *strictly* beyond the plane on that side. A fragment lying in the plane (or touching
//! it) therefore never gets a reference on both sides, and the fragments of a triangle keep
//! partitioning it: two boxes of one triangle meet at most in a split plane, which the triangle
//! crosses in a set of zero area.

use bvhq_core::{Aabb, Vec3};
use glam::DVec3;

pub use bvhq_core::clip::{round_down, round_up};

/// Vertex capacity of a clipped polygon. A triangle clipped by k planes has at most 3 + k
/// vertices; every caller clips by at most 8, so this is never reached in practice. When it
/// would be, clipping reports `None` and callers fall back to box-only bounds (still
/// conservative).
pub const MAX_POLYGON: usize = 16;

/// A convex polygon in f64 (the part of a triangle inside some box): the core's clipper
/// ([`bvhq_core::clip`]), the one the metrics use.
pub type Polygon = bvhq_core::clip::ConvexPolygon<MAX_POLYGON>;

/// A box in f64: chopped bins accumulate the exact f64 points of the polygon pieces and are
/// rounded outward to f32 once, when read ([`WideAabb::to_aabb`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WideAabb {
    /// The lower corner (`+inf` when empty).
    pub min: DVec3,
    /// The upper corner (`-inf` when empty).
    pub max: DVec3,
}

impl WideAabb {
    /// The empty box.
    pub const EMPTY: WideAabb = WideAabb { min: DVec3::splat(f64::INFINITY), max: DVec3::splat(f64::NEG_INFINITY) };

    /// Grows the box to contain `p`.
    #[inline]
    pub fn grow_point(&mut self, p: DVec3) {
        self.min = self.min.min(p);
        self.max = self.max.max(p);
    }

    /// Grows the box to contain the f32 box `b`.
    #[inline]
    pub fn grow_aabb(&mut self, b: &Aabb) {
        self.min = self.min.min(b.min.as_dvec3());
        self.max = self.max.max(b.max.as_dvec3());
    }

    /// Grows the box to contain `b`.
    #[inline]
    pub fn grow(&mut self, b: &WideAabb) {
        self.min = self.min.min(b.min);
        self.max = self.max.max(b.max);
    }

    /// The smallest f32 box holding this one (`Aabb::EMPTY` when empty).
    pub fn to_aabb(&self) -> Aabb {
        if self.min.x > self.max.x || self.min.y > self.max.y || self.min.z > self.max.z {
            return Aabb::EMPTY;
        }
        Aabb::new(
            Vec3::new(round_down(self.min.x), round_down(self.min.y), round_down(self.min.z)),
            Vec3::new(round_up(self.max.x), round_up(self.max.y), round_up(self.max.z)),
        )
    }
}

/// Chopped binning of one polygon (SBVH): for every slab j in `first..=last` between
/// `planes[j]` and `planes[j + 1]` on `axis`, grows `bins[j]` by the polygon's part in that
/// closed slab, clamped to `within`. The polygon must lie within
/// `planes[first]..=planes[last + 1]` (up to rounding). Each part is given by the polygon's vertices in the slab and its
/// edges' crossings with the two slab planes, so one pass over the edges serves every slab;
/// the points are clamped to `within` and grow the f64 bins directly (rounded outward once,
/// when the bins are read: the same f32 box as rounding every part, since outward rounding
/// is monotone and `within` is f32).
pub fn chop_into_slabs(
    poly: &Polygon,
    axis: usize,
    planes: &[f32],
    (first, last): (usize, usize),
    within: &Aabb,
    bins: &mut [WideAabb],
) {
    let (lo, hi) = (within.min.as_dvec3(), within.max.as_dvec3());
    let inner = &planes[first + 1..=last];
    let bins = &mut bins[first..=last];
    let pts = poly.vertices();
    for &v in pts {
        let s = inner.partition_point(|&q| q as f64 <= v[axis]);
        let c = v.max(lo).min(hi);
        bins[s].grow_point(c);
        if s > 0 && v[axis] == inner[s - 1] as f64 {
            bins[s - 1].grow_point(c); // on the plane: in both slabs
        }
    }
    for i in 0..pts.len() {
        let (mut a, mut b) = (pts[i], pts[(i + 1) % pts.len()]);
        if a[axis] > b[axis] {
            std::mem::swap(&mut a, &mut b);
        }
        if a[axis] == b[axis] {
            continue;
        }
        let d = b - a;
        let mut j = inner.partition_point(|&q| q as f64 <= a[axis]);
        while j < inner.len() && (inner[j] as f64) < b[axis] {
            let q = inner[j] as f64;
            let mut x = a + d * ((q - a[axis]) / d[axis]);
            x[axis] = q;
            let c = x.max(lo).min(hi);
            bins[j].grow_point(c);
            bins[j + 1].grow_point(c);
            j += 1;
        }
    }
}

/// Slab planes `planes[0..=K]` in f64 (exact images of f32 planes, non-decreasing) at
/// roughly even spacing from `lo`, `scale` slabs per unit length, so that the planes below a
/// coordinate are counted from a first guess instead of a binary search.
pub struct SlabPlanes<'a> {
    /// The K + 1 planes.
    pub planes: &'a [f64],
    /// The first plane.
    pub lo: f64,
    /// Slabs per unit length.
    pub scale: f64,
}

impl SlabPlanes<'_> {
    /// The number of inner planes (`planes[1..K]`) at or below `x` (`strict`: below).
    #[inline]
    pub fn count_inner(&self, x: f64, strict: bool) -> usize {
        let planes = self.planes;
        let k = planes.len() - 1;
        let below = |q: f64| if strict { q < x } else { q <= x };
        // the last plane of 0..K below x (0 when none is): the planes before it are below x
        // too (they are sorted), so it is the count of inner ones
        let mut g = (((x - self.lo) * self.scale).max(0.0) as usize).min(k - 1);
        while g + 1 < k && below(planes[g + 1]) {
            g += 1;
        }
        while g > 0 && !below(planes[g]) {
            g -= 1;
        }
        g
    }
}

/// [`chop_into_slabs`] into bins kept as arrays, for the SBVH's inner loop: `bins` holds
/// `6 · K` f64 (K = `planes.len() − 1`), the lower corners' x, y, z of the K bins, then the
/// upper corners', each coordinate's K values in a row; `slabs` are the slab planes. Every
/// bin receives the same points as [`chop_into_slabs`] gives it (the same f64 operations on
/// each), so the bins are the same (up to the sign of a zero, which does not change a box's
/// area); per edge each bin takes its two crossings at once, the previous one kept in
/// registers, so a bin is read and written once per edge, and the planes below a vertex are
/// counted from a guess, not searched.
pub fn chop_into_slab_arrays(
    poly: &Polygon,
    axis: usize,
    slabs: &SlabPlanes,
    range: (usize, usize),
    within: &Aabb,
    bins: &mut [f64],
) {
    // one compilation per axis: every coordinate index below is then a constant (indexing a
    // vector by a variable is a branch per access)
    match axis {
        0 => chop_axis::<0>(poly, slabs, range, within, bins),
        1 => chop_axis::<1>(poly, slabs, range, within, bins),
        _ => chop_axis::<2>(poly, slabs, range, within, bins),
    }
}

/// [`chop_into_slab_arrays`] on the axis `AXIS`.
#[inline(never)]
fn chop_axis<const AXIS: usize>(
    poly: &Polygon,
    slabs: &SlabPlanes,
    (first, last): (usize, usize),
    within: &Aabb,
    bins: &mut [f64],
) {
    let axis = AXIS;
    let planes = slabs.planes;
    let k = planes.len() - 1;
    // the number of planes of `inner` at or below x, in O(1)
    let inner_count = |x: f64| slabs.count_inner(x, false).clamp(first, last) - first;
    let (lo, hi) = (within.min.as_dvec3(), within.max.as_dvec3());
    let inner = &planes[first + 1..=last];
    let (bin_lo, bin_hi) = bins.split_at_mut(3 * k);
    let (lx, rest) = bin_lo.split_at_mut(k);
    let (ly, lz) = rest.split_at_mut(k);
    let (hx, rest) = bin_hi.split_at_mut(k);
    let (hy, hz) = rest.split_at_mut(k);
    // the slabs first..=last, indexed from 0
    let mut bin_lo = [&mut lx[first..=last], &mut ly[first..=last], &mut lz[first..=last]];
    let mut bin_hi = [&mut hx[first..=last], &mut hy[first..=last], &mut hz[first..=last]];
    let pts = poly.vertices();
    // per vertex: the inner planes at or below it (its slab) and strictly below it, which
    // are also the ends of the plane ranges its edges cross
    let (mut at_or_below, mut below) = ([0usize; MAX_POLYGON], [0usize; MAX_POLYGON]);
    for (i, &v) in pts.iter().enumerate() {
        let s = inner_count(v[axis]);
        let mut strictly = s;
        while strictly > 0 && inner[strictly - 1] == v[axis] {
            strictly -= 1;
        }
        (at_or_below[i], below[i]) = (s, strictly);
        let c = [0, 1, 2].map(|i| fmin(fmax(v[i], lo[i]), hi[i]));
        for i in 0..3 {
            bin_lo[i][s] = fmin(bin_lo[i][s], c[i]);
            bin_hi[i][s] = fmax(bin_hi[i][s], c[i]);
        }
        if s > 0 && v[axis] == inner[s - 1] {
            // on the plane: in both slabs
            for i in 0..3 {
                bin_lo[i][s - 1] = fmin(bin_lo[i][s - 1], c[i]);
                bin_hi[i][s - 1] = fmax(bin_hi[i][s - 1], c[i]);
            }
        }
    }
    let (u, w) = ((AXIS + 1) % 3, (AXIS + 2) % 3);
    for i in 0..pts.len() {
        let (mut ia, mut ib) = (i, (i + 1) % pts.len());
        if pts[ia][axis] > pts[ib][axis] {
            std::mem::swap(&mut ia, &mut ib);
        }
        let (a, b) = (pts[ia], pts[ib]);
        if a[axis] == b[axis] {
            continue;
        }
        // the planes strictly between the edge's ends: inner[j0..j1]
        let (j0, j1) = (at_or_below[ia], below[ib]);
        if j0 == j1 {
            continue;
        }
        let d = b - a;
        let (a_axis, d_axis) = (a[axis], d[axis]);
        let (au, du, aw, dw) = (a[u], d[u], a[w], d[w]);
        // the crossing with plane q, as `a + d·t` with t = (q − a)/d on the axis, clamped
        let crossing = |q: f64| {
            let t = (q - a_axis) / d_axis;
            (
                fmin(fmax(q, lo[axis]), hi[axis]),
                fmin(fmax(au + du * t, lo[u]), hi[u]),
                fmin(fmax(aw + dw * t, lo[w]), hi[w]),
            )
        };
        // slab j0 takes the first crossing, slab j1 the last, each slab between the two
        // crossings on its planes (kept in registers from one plane to the next)
        let mut p = crossing(inner[j0]);
        grow_slab(&mut bin_lo, &mut bin_hi, j0, [axis, u, w], p, p);
        for (s, &q) in inner.iter().enumerate().take(j1).skip(j0 + 1) {
            let c = crossing(q);
            let (min, max) =
                ((fmin(p.0, c.0), fmin(p.1, c.1), fmin(p.2, c.2)), (fmax(p.0, c.0), fmax(p.1, c.1), fmax(p.2, c.2)));
            grow_slab(&mut bin_lo, &mut bin_hi, s, [axis, u, w], min, max);
            p = c;
        }
        grow_slab(&mut bin_lo, &mut bin_hi, j1, [axis, u, w], p, p);
    }
}

/// Grows slab `s` by the box `min..max`, whose coordinates are given in the order `coords`.
#[inline(always)]
fn grow_slab(
    bin_lo: &mut [&mut [f64]; 3],
    bin_hi: &mut [&mut [f64]; 3],
    s: usize,
    coords: [usize; 3],
    min: (f64, f64, f64),
    max: (f64, f64, f64),
) {
    let [x, y, z] = coords;
    bin_lo[x][s] = fmin(bin_lo[x][s], min.0);
    bin_hi[x][s] = fmax(bin_hi[x][s], max.0);
    bin_lo[y][s] = fmin(bin_lo[y][s], min.1);
    bin_hi[y][s] = fmax(bin_hi[y][s], max.1);
    bin_lo[z][s] = fmin(bin_lo[z][s], min.2);
    bin_hi[z][s] = fmax(bin_hi[z][s], max.2);
}

/// The smaller of two numbers that are not NaN (one instruction; `f64::min` also handles
/// NaN). Which zero comes out of (−0, +0) does not matter to the bins' users.
#[inline(always)]
fn fmin(a: f64, b: f64) -> f64 {
    if a < b {
        a
    } else {
        b
    }
}

/// The larger of two numbers that are not NaN (see [`fmin`]).
#[inline(always)]
fn fmax(a: f64, b: f64) -> f64 {
    if a > b {
        a
    } else {
        b
    }
}

/// The tight (conservative) box of `tri ∩ b`, or `Aabb::EMPTY` when they do not meet.
pub fn clip_triangle_to_box(tri: &[Vec3; 3], b: &Aabb) -> Aabb {
    match Polygon::triangle(tri).try_clip_to_box(b) {
        Some(p) => p.conservative_bounds(b),
        None => b.intersection(&Aabb::from_points(tri)),
    }
}

/// The area of `tri ∩ b` (f64), e.g. to check that fragments partition a triangle.
pub fn fragment_area(tri: &[Vec3; 3], b: &Aabb) -> f64 {
    if b.is_empty() {
        return 0.0;
    }
    Polygon::triangle(tri).try_clip_to_box(b).map_or(0.0, |p| p.area())
}

/// The two sides of a fragment split at a plane: the box of each side's part, `None` for a
/// side the fragment does not reach strictly beyond the plane.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FragmentSplit {
    /// Part with coordinate ≤ pos.
    pub below: Option<Aabb>,
    /// Part with coordinate ≥ pos.
    pub above: Option<Aabb>,
}

/// Splits the fragment `tri ∩ fragment_box` at the plane `axis = pos`.
///
/// Each side's box is the conservative bounds of the clipped triangle, inside that side's half
/// of `fragment_box`. A side is reported only when the fragment reaches strictly beyond the
/// plane on it, so a fragment in the plane or touching it goes to one side. Both sides are
/// `None` only when clipping finds no part of the triangle in the box (a numerically empty
/// fragment); callers then keep the reference whole.
pub fn split_fragment(tri: &[Vec3; 3], fragment_box: &Aabb, axis: usize, pos: f32) -> FragmentSplit {
    let mut below_box = *fragment_box;
    below_box.max[axis] = below_box.max[axis].min(pos);
    let mut above_box = *fragment_box;
    above_box.min[axis] = above_box.min[axis].max(pos);
    let p = pos as f64;
    let Some(poly) = Polygon::triangle(tri).try_clip_to_box(fragment_box) else {
        // capacity overflow (not expected): box-only bounds, still conservative
        return FragmentSplit {
            below: (fragment_box.min[axis] < pos).then_some(below_box),
            above: (fragment_box.max[axis] > pos).then_some(above_box),
        };
    };
    let side = |below: bool, within: &Aabb| -> Option<Aabb> {
        if !poly.reaches_beyond(axis, p, below) {
            return None;
        }
        let b = match poly.try_clip_half_space(axis, p, below) {
            Some(part) => part.conservative_bounds(within),
            None => *within,
        };
        (!b.is_empty()).then_some(b)
    };
    FragmentSplit { below: side(true, &below_box), above: side(false, &above_box) }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tri() -> [Vec3; 3] {
        [Vec3::ZERO, Vec3::new(2.0, 0.0, 0.0), Vec3::new(0.0, 2.0, 1.0)]
    }

    #[test]
    fn halves_partition_area_and_boxes_are_tight() {
        let t = tri();
        let tb = Aabb::from_points(&t);
        let s = split_fragment(&t, &tb, 0, 1.0);
        let (l, r) = (s.below.unwrap(), s.above.unwrap());
        assert_eq!(l.max.x, 1.0);
        assert_eq!(r.min.x, 1.0);
        // the right part is the corner triangle (1,0,0), (2,0,0), (1,1,0.5): y ≤ 1
        assert!((r.max.y - 1.0).abs() < 1e-6 && (r.max.z - 0.5).abs() < 1e-6, "{r:?}");
        assert!(tb.contains_aabb(&l) && tb.contains_aabb(&r));
        let a = fragment_area(&t, &l) + fragment_area(&t, &r);
        let full = 0.5 * (t[1] - t[0]).as_dvec3().cross((t[2] - t[0]).as_dvec3()).length();
        assert!((a - full).abs() < 1e-9 * full, "{a} vs {full}");
        assert!(fragment_area(&t, &l.intersection(&r)) < 1e-12);
    }

    #[test]
    fn plane_belongs_to_one_side() {
        // a triangle in the plane x = 1: only one side holds it
        let t = [Vec3::new(1.0, 0.0, 0.0), Vec3::new(1.0, 1.0, 0.0), Vec3::new(1.0, 0.0, 1.0)];
        let tb = Aabb::from_points(&t);
        let s = split_fragment(&t, &tb, 0, 1.0);
        assert_eq!(s, FragmentSplit { below: None, above: None });
        // touching the plane with one vertex: one side only
        let t = tri();
        let s = split_fragment(&t, &Aabb::from_points(&t), 0, 0.0);
        assert!(s.below.is_none() && s.above.is_some());
        let s = split_fragment(&t, &Aabb::from_points(&t), 0, 2.0);
        assert!(s.below.is_some() && s.above.is_none());
    }

    #[test]
    fn clipping_to_box_is_tight_and_empty_when_apart() {
        let t = tri();
        let b = Aabb::new(Vec3::new(0.0, 1.5, -1.0), Vec3::new(5.0, 5.0, 5.0));
        let c = clip_triangle_to_box(&t, &b);
        // the tip above y = 1.5 reaches x ≤ 0.5 only
        assert!((c.max.x - 0.5).abs() < 1e-6 && c.min.y == 1.5, "{c:?}");
        let far = Aabb::new(Vec3::splat(10.0), Vec3::splat(11.0));
        assert!(clip_triangle_to_box(&t, &far).is_empty());
        assert_eq!(fragment_area(&t, &far), 0.0);
    }

    #[test]
    fn chopping_matches_clipping_slab_by_slab() {
        let t = [Vec3::new(0.1, 0.0, 0.0), Vec3::new(3.7, 1.0, 2.0), Vec3::new(1.0, 2.5, -1.0)];
        let planes = [0.0f32, 1.0, 2.0, 3.0, 4.0];
        let tb = Aabb::from_points(&t);
        let poly = Polygon::triangle(&t);
        let mut wide = [WideAabb::EMPTY; 4];
        chop_into_slabs(&poly, 0, &planes, (0, 3), &tb, &mut wide);
        let bins = wide.map(|b| b.to_aabb());
        for j in 0..4 {
            let mut slab = tb;
            slab.min.x = slab.min.x.max(planes[j]);
            slab.max.x = slab.max.x.min(planes[j + 1]);
            let clipped = clip_triangle_to_box(&t, &slab);
            assert!(!clipped.is_empty());
            let d =
                (bins[j].min - clipped.min).abs().max_element().max((bins[j].max - clipped.max).abs().max_element());
            assert!(d <= 1e-6, "slab {j}: {:?} vs {clipped:?}", bins[j]);
        }
    }

    #[test]
    fn plane_counts_equal_binary_search() {
        // uneven planes with repeats, and a guess scale that is off
        let planes = [0.0, 0.5, 0.5, 0.5, 1.0, 2.5, 2.5, 3.0, 4.0];
        for scale in [2.0, 0.3, 9.0] {
            let slabs = SlabPlanes { planes: &planes, lo: 0.0, scale };
            for i in -4..=36 {
                let x = i as f64 * 0.125;
                let inner = &planes[1..8];
                assert_eq!(slabs.count_inner(x, false), inner.partition_point(|&q| q <= x), "{x} {scale}");
                assert_eq!(slabs.count_inner(x, true), inner.partition_point(|&q| q < x), "{x} {scale}");
            }
        }
    }

    #[test]
    fn degenerate_triangles_clip_without_trouble() {
        let seg = [Vec3::ZERO, Vec3::new(1.0, 1.0, 0.0), Vec3::new(2.0, 2.0, 0.0)];
        let s = split_fragment(&seg, &Aabb::from_points(&seg), 0, 0.5);
        let (l, r) = (s.below.unwrap(), s.above.unwrap());
        assert!(l.max.y <= 0.5 + 1e-6 && r.min.y >= 0.5 - 1e-6, "{l:?} {r:?}");
        let point = [Vec3::ONE; 3];
        let s = split_fragment(&point, &Aabb::from_points(&point), 0, 1.0);
        assert_eq!(s, FragmentSplit { below: None, above: None });
    }
}
