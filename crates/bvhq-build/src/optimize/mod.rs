//! Passes over an existing tree: optimisers started from another builder's output, and the
//! SAH leaf collapse used by most of them.
//!
//! Every optimiser builder runs the same pipeline, [`optimise_from_start`]: build the start
//! tree, optimise it, collapse both trees into SAH-optimal leaves, and return the optimised
//! tree unless it came out worse than the start; then the collapsed start tree is returned
//! and `BuildInfo::kept_start_tree` says so.

pub mod bittner;
pub mod leaf_collapse;
pub mod reinsertion;
pub mod rotations;
pub mod treelet;

use crate::common::build_info;
use bvhq_core::{Bvh, Scene};
use leaf_collapse::{collapse_leaves, sah_sum};

/// The final SAH leaf collapse of an optimiser builder.
#[derive(Clone, Copy, Debug)]
pub(crate) struct LeafCollapse {
    /// Cost of an inner node.
    pub c_inn: f64,
    /// Cost of a triangle test.
    pub c_tri: f64,
    /// Largest leaf, in distinct triangles (`None`: no cap).
    pub max_leaf: Option<u32>,
    /// Return the trees as they are, without a collapse.
    pub keep_one_per_leaf: bool,
}

impl LeafCollapse {
    /// A leaf-size cap where 0 means none.
    pub fn capped(c_inn: f64, c_tri: f64, max_leaf_size: u32) -> LeafCollapse {
        LeafCollapse { c_inn, c_tri, max_leaf: (max_leaf_size > 0).then_some(max_leaf_size), keep_one_per_leaf: false }
    }

    fn apply(&self, tree: Bvh) -> Bvh {
        if self.keep_one_per_leaf {
            tree
        } else {
            collapse_leaves(&tree, self.c_inn, self.c_tri, self.max_leaf)
        }
    }
}

/// Optimises `start` with `optimise`, collapses both trees with `collapse`, and returns the
/// collapsed optimised tree unless its SAH sum (with the collapse's costs) is strictly above
/// the collapsed start tree's; then it returns the collapsed start tree with
/// `kept_start_tree = true`. Either way the result is recorded as made by `builder` with
/// `params`, with the collapse's leaf-size limit and `start`'s `splits_references`.
pub(crate) fn optimise_from_start(
    scene: &Scene,
    builder: &str,
    params: serde_json::Value,
    start: Bvh,
    collapse: LeafCollapse,
    optimise: impl FnOnce(&Bvh) -> Bvh,
) -> Bvh {
    let splits_references = start.info.splits_references;
    let optimised = collapse.apply(optimise(&start));
    let start = collapse.apply(start);
    let kept_start_tree =
        sah_sum(&optimised, collapse.c_inn, collapse.c_tri) > sah_sum(&start, collapse.c_inn, collapse.c_tri);
    let mut out = if kept_start_tree { start } else { optimised };
    out.info = build_info(scene, builder, params, out.info.max_leaf_size, splits_references);
    out.info.kept_start_tree = kept_start_tree;
    out
}
