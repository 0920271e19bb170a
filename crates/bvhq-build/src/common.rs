//! Small helpers shared by builders.

use bvhq_core::{BuildInfo, Reference, Scene};
use rayon::prelude::*;

/// One reference per triangle, with the triangle's exact box, in triangle order.
pub fn triangle_references(scene: &Scene) -> Vec<Reference> {
    (0..scene.triangle_count())
        .into_par_iter()
        .map(|t| Reference { tri: t as u32, bounds: scene.triangle_bounds(t) })
        .collect()
}

/// The build record for a tree made by `builder` with `params`.
pub fn build_info(
    scene: &Scene,
    builder: &str,
    params: serde_json::Value,
    max_leaf_size: Option<u32>,
    splits_references: bool,
) -> BuildInfo {
    BuildInfo {
        builder: builder.to_string(),
        params,
        scene_name: scene.name.clone(),
        scene_hash: scene.hash().to_string(),
        scene_triangles: scene.triangle_count() as u32,
        max_leaf_size,
        splits_references,
    }
}
