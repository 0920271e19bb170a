//! Axis-aligned bounding boxes in f32.
//!
//! An empty box has `min = +inf`, `max = -inf`; growing it by a point or box gives the exact
//! f32 bounds (min/max are exact operations, so boxes built from vertices are conservative).

use glam::Vec3;
use serde::{Deserialize, Serialize};

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
/// `repr(C)`: min then max, six consecutive f32s (the binned builder loads them as SIMD lanes).
#[repr(C)]
pub struct Aabb {
    /// The lower corner (`+inf` on every axis for [`Aabb::EMPTY`]).
    pub min: Vec3,
    /// The upper corner (`-inf` on every axis for [`Aabb::EMPTY`]); `min <= max` on every axis
    /// for a non-empty box.
    pub max: Vec3,
}

impl Default for Aabb {
    fn default() -> Self {
        Aabb::EMPTY
    }
}

impl Aabb {
    /// The empty box: the identity of [`Aabb::union`] and [`Aabb::grow`].
    pub const EMPTY: Aabb = Aabb { min: Vec3::splat(f32::INFINITY), max: Vec3::splat(f32::NEG_INFINITY) };

    /// The box from `min` to `max`, taken as given (no reordering of the corners).
    #[inline]
    pub fn new(min: Vec3, max: Vec3) -> Self {
        Aabb { min, max }
    }

    /// The degenerate box holding the single point `p`.
    #[inline]
    pub fn from_point(p: Vec3) -> Self {
        Aabb { min: p, max: p }
    }

    /// The exact bounds of `points` ([`Aabb::EMPTY`] for none).
    pub fn from_points(points: &[Vec3]) -> Self {
        let mut b = Aabb::EMPTY;
        for &p in points {
            b.grow(p);
        }
        b
    }

    /// Grows the box to contain the point `p`.
    #[inline]
    pub fn grow(&mut self, p: Vec3) {
        self.min = self.min.min(p);
        self.max = self.max.max(p);
    }

    /// Grows the box to contain the box `b` (an empty `b` changes nothing).
    #[inline]
    pub fn grow_aabb(&mut self, b: &Aabb) {
        self.min = self.min.min(b.min);
        self.max = self.max.max(b.max);
    }

    /// The smallest box containing both boxes.
    #[inline]
    pub fn union(&self, b: &Aabb) -> Aabb {
        Aabb { min: self.min.min(b.min), max: self.max.max(b.max) }
    }

    /// The intersection (may be empty).
    #[inline]
    pub fn intersection(&self, b: &Aabb) -> Aabb {
        Aabb { min: self.min.max(b.min), max: self.max.min(b.max) }
    }

    /// True when `min > max` on some axis (such as [`Aabb::EMPTY`]); a point box is not empty.
    #[inline]
    pub fn is_empty(&self) -> bool {
        self.min.x > self.max.x || self.min.y > self.max.y || self.min.z > self.max.z
    }

    /// `max - min`, or zero for an empty box.
    #[inline]
    pub fn extent(&self) -> Vec3 {
        if self.is_empty() {
            Vec3::ZERO
        } else {
            self.max - self.min
        }
    }

    /// The midpoint of the corners (meaningless for an empty box).
    #[inline]
    pub fn center(&self) -> Vec3 {
        (self.min + self.max) * 0.5
    }

    /// Surface area in f32 (0 for an empty box).
    #[inline]
    pub fn surface_area(&self) -> f32 {
        let d = self.extent();
        2.0 * (d.x * d.y + d.y * d.z + d.z * d.x)
    }

    /// Half the surface area in f32: the quantity sweep builders compare.
    #[inline]
    pub fn half_area(&self) -> f32 {
        let d = self.extent();
        d.x * d.y + d.y * d.z + d.z * d.x
    }

    /// Surface area computed in f64 (for metrics accumulated in f64).
    #[inline]
    pub fn surface_area_f64(&self) -> f64 {
        if self.is_empty() {
            return 0.0;
        }
        let d = (self.max - self.min).as_dvec3();
        2.0 * (d.x * d.y + d.y * d.z + d.z * d.x)
    }

    /// Index of the longest axis (0 = x, 1 = y, 2 = z; ties to the lower axis).
    #[inline]
    pub fn largest_axis(&self) -> usize {
        let d = self.extent();
        if d.x >= d.y && d.x >= d.z {
            0
        } else if d.y >= d.z {
            1
        } else {
            2
        }
    }

    /// True when `b` lies inside `self` (closed boxes). An empty `b` is inside anything.
    #[inline]
    pub fn contains_aabb(&self, b: &Aabb) -> bool {
        b.is_empty() || (self.min.cmple(b.min).all() && b.max.cmple(self.max).all())
    }

    /// True when `p` lies in the closed box.
    #[inline]
    pub fn contains_point(&self, p: Vec3) -> bool {
        self.min.cmple(p).all() && p.cmple(self.max).all()
    }

    /// True when the closed boxes share at least one point.
    #[inline]
    pub fn overlaps(&self, b: &Aabb) -> bool {
        self.min.cmple(b.max).all() && b.min.cmple(self.max).all()
    }

    /// True when every coordinate is finite (an empty box is not).
    pub fn is_finite(&self) -> bool {
        self.min.is_finite() && self.max.is_finite()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn area_of_unit_cube_and_empty() {
        let b = Aabb::new(Vec3::ZERO, Vec3::ONE);
        assert_eq!(b.surface_area(), 6.0);
        assert_eq!(b.half_area(), 3.0);
        assert_eq!(b.surface_area_f64(), 6.0);
        assert_eq!(Aabb::EMPTY.surface_area(), 0.0);
        assert_eq!(Aabb::EMPTY.surface_area_f64(), 0.0);
        assert!(Aabb::EMPTY.is_empty());
        let flat = Aabb::new(Vec3::ZERO, Vec3::new(2.0, 3.0, 0.0));
        assert_eq!(flat.surface_area(), 12.0);
    }

    #[test]
    fn union_contains_and_overlap() {
        let a = Aabb::new(Vec3::ZERO, Vec3::ONE);
        let b = Aabb::new(Vec3::splat(2.0), Vec3::splat(3.0));
        let u = a.union(&b);
        assert!(u.contains_aabb(&a) && u.contains_aabb(&b));
        assert!(!a.overlaps(&b));
        assert!(a.intersection(&b).is_empty());
        let c = Aabb::new(Vec3::splat(1.0), Vec3::splat(2.0));
        assert!(a.overlaps(&c) && b.overlaps(&c));
        assert_eq!(u.largest_axis(), 0);
        assert_eq!(Aabb::new(Vec3::ZERO, Vec3::new(1.0, 5.0, 2.0)).largest_axis(), 1);
    }
}
