//! Exact area of a triangle inside an axis-aligned box, the geometric kernel of EPO
//! (Aila, Karras & Laine 2013, Eq. 3): the core's Sutherland–Hodgman clipper
//! ([`bvhq_core::clip`], closed boxes, f64), at the capacity a triangle clipped by the six
//! planes of a box needs, so polygons live on the stack.

pub use bvhq_core::clip::{
    clip_triangle_to_box, sample_triangle, triangle_area, triangle_box_area, MAX_CLIPPED_VERTICES,
};

/// A triangle clipped to a box: at most [`MAX_CLIPPED_VERTICES`] vertices.
pub type ConvexPolygon = bvhq_core::clip::ConvexPolygon<MAX_CLIPPED_VERTICES>;
