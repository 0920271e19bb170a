//! Passes over an existing tree: optimisers started from another builder's output, and the
//! SAH leaf collapse used by most of them.
//!
//! Every optimiser builder runs the same pipeline, `optimise_from_start`: build the start
//! tree, optimise it, collapse both trees into SAH-optimal leaves, and return the optimised
//! tree unless it came out worse than the start; then the collapsed start tree is returned
//! and `BuildInfo::kept_start_tree` says so.

pub mod anneal;
pub mod bittner;
pub mod leaf_collapse;
pub mod reinsertion;
pub mod rotations;
pub mod subtrees;
pub mod treelet;

use crate::builders::lbvh::{Lbvh, LbvhParams};
use crate::common::build_info;
use crate::params::BuildError;
use crate::Builder;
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

/// [`optimise_from_start`] from the LBVH start that Aila et al. 2013 use for Bittner, hill
/// climbing, annealing and treelets: builds the LBVH of `scene` with `lbvh`, then optimises a
/// copy of it in place with `optimise`.
pub(crate) fn optimise_lbvh(
    scene: &Scene,
    builder: &str,
    params: serde_json::Value,
    lbvh: &LbvhParams,
    collapse: LeafCollapse,
    optimise: impl FnOnce(&mut Bvh),
) -> Result<Bvh, BuildError> {
    let start = Lbvh::new(lbvh.clone()).build(scene)?;
    Ok(optimise_from_start(scene, builder, params, start, collapse, |start| {
        let mut tree = start.clone();
        optimise(&mut tree);
        tree
    }))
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::builders::agglo::bvh_from_merges;
    use crate::builders::lbvh::{Lbvh, LbvhParams};
    use crate::Builder;
    use bvhq_core::testing::random_soup;

    /// A caterpillar over `start`'s references in their order (merge k joins the tree so far
    /// and reference k + 1): far worse than the LBVH on a random soup.
    fn caterpillar(start: &Bvh) -> Bvh {
        let n = start.refs.len() as u32;
        let merges: Vec<(u32, u32)> = (0..n - 1).map(|k| (if k == 0 { 0 } else { n + k - 1 }, k + 1)).collect();
        bvh_from_merges(start.refs.clone(), &merges, start.info.clone())
    }

    #[test]
    fn the_start_tree_is_returned_and_recorded_only_when_the_optimised_tree_is_worse() {
        let scene = random_soup(400, 0.05, 3);
        let start = Lbvh::new(LbvhParams::default()).build(&scene).unwrap();
        let collapse = LeafCollapse::capped(1.2, 1.0, 0);
        let collapsed_start = collapse_leaves(&start, 1.2, 1.0, None);
        let params = serde_json::json!({"k": 1});

        let worse = caterpillar(&start);
        assert!(sah_sum(&collapse.apply(worse.clone()), 1.2, 1.0) > 1.5 * sah_sum(&collapsed_start, 1.2, 1.0));
        let kept = optimise_from_start(&scene, "opt", params.clone(), start.clone(), collapse, |_| worse.clone());
        kept.validate(&scene).unwrap();
        assert!(kept.info.kept_start_tree);
        assert_eq!((&kept.nodes, &kept.refs), (&collapsed_start.nodes, &collapsed_start.refs));
        assert_eq!((kept.info.builder.as_str(), &kept.info.params), ("opt", &params));

        // A tie keeps the optimiser's own tree.
        let same = optimise_from_start(&scene, "opt", params.clone(), start.clone(), collapse, |s| s.clone());
        assert!(!same.info.kept_start_tree);

        // A better tree (the start as the worse tree's optimisation) is returned as it is.
        let better = optimise_from_start(&scene, "opt", params, worse.clone(), collapse, |_| start.clone());
        assert!(!better.info.kept_start_tree);
        assert_eq!(better.nodes, collapsed_start.nodes);
    }
}
