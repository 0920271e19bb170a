//! STreelet: Karras & Aila, *Fast Parallel Construction of High-Quality Bounding Volume
//! Hierarchies* (HPG 2013), TRBVH with triangle splitting.
//!
//! The pipeline: the splitting pre-pass ([`crate::split::presplit`]: split quota 30% of N,
//! 6 bisection rounds), an LBVH over the fragments (10-bit Morton codes), treelet
//! restructuring ([`crate::optimize::treelet`]: 7 leaves, 3 rounds, γ = 7 doubling), then the
//! SAH leaf collapse (C_inn 1.2, C_tri 1.0, no leaf-size cap by default, as for `treelet`).
//! With `split_quota = 0` this is the `treelet` builder.
//!
//! Parameters are flat (`split_quota=0.1 rounds=2`): the pre-pass's, the LBVH's, the
//! optimiser's, and the collapse's leaf cap.

use crate::builders::lbvh::{lbvh_from_refs, LbvhParams};
use crate::optimize::treelet::{optimize_treelets, TreeletParams};
use crate::optimize::{optimise_from_start, LeafCollapse};
use crate::params::{invalid, BuildError, Params};
use crate::split::presplit::{presplit_references, PresplitParams};
use crate::{BuilderParams, ParamBuilder};
use bvhq_core::{Bvh, Scene};
use serde::{Deserialize, Serialize};

/// Parameters of the `streelet` builder (Karras & Aila 2013): the triangle-splitting pre-pass,
/// LBVH, treelet restructuring, SAH leaf collapse.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StreeletParams {
    /// Pre-pass split budget as a fraction of N (in [0, 1]; 0.3, the paper's 0.1 on its
    /// largest scene).
    pub split_quota: f64,
    /// Pre-pass bisection rounds for the split-count scale (1..=64).
    pub bisection_rounds: u32,
    /// LBVH Morton bits per axis (10 or 21).
    pub morton_bits: u32,
    /// Leaves per treelet (3..=12).
    pub treelet_leaves: u32,
    /// Treelet optimisation rounds (1..=64).
    pub rounds: u32,
    /// Minimum references below a treelet root in the first round, doubled each round (≥ 1).
    pub gamma: u32,
    /// SAH cost of an inner node (treelet optimisation and leaf collapse).
    pub c_inn: f64,
    /// SAH cost of one triangle test (treelet optimisation and leaf collapse).
    pub c_tri: f64,
    /// Leaf-size cap of the final SAH leaf collapse, in distinct triangles (null: none).
    pub max_leaf_size: Option<u32>,
}

impl Default for StreeletParams {
    fn default() -> Self {
        let pre = PresplitParams::default();
        let lbvh = LbvhParams::default();
        let t = TreeletParams::default();
        StreeletParams {
            split_quota: pre.split_quota,
            bisection_rounds: pre.bisection_rounds,
            morton_bits: lbvh.morton_bits,
            treelet_leaves: t.treelet_leaves,
            rounds: t.rounds,
            gamma: t.gamma,
            c_inn: t.c_inn,
            c_tri: t.c_tri,
            max_leaf_size: None,
        }
    }
}

impl StreeletParams {
    /// The parameters of the splitting pre-pass.
    pub fn presplit(&self) -> PresplitParams {
        PresplitParams { split_quota: self.split_quota, bisection_rounds: self.bisection_rounds }
    }

    /// The parameters of the LBVH start.
    #[allow(clippy::needless_update)]
    pub fn lbvh(&self) -> LbvhParams {
        LbvhParams { morton_bits: self.morton_bits, ..LbvhParams::default() }
    }

    /// The parameters of the treelet restructuring.
    #[allow(clippy::needless_update)]
    pub fn treelet(&self) -> TreeletParams {
        TreeletParams {
            treelet_leaves: self.treelet_leaves,
            rounds: self.rounds,
            gamma: self.gamma,
            c_inn: self.c_inn,
            c_tri: self.c_tri,
            ..TreeletParams::default()
        }
    }
}

impl Params for StreeletParams {
    fn check(&self, builder: &str) -> Result<(), BuildError> {
        self.presplit().check(builder)?;
        Params::check(&self.lbvh(), builder)?;
        self.treelet().check(builder)?;
        if let Some(m) = self.max_leaf_size {
            if !(1..=1024).contains(&m) {
                return Err(invalid(builder, "max_leaf_size", m, "must be in 1..=1024 (or null for no cap)"));
            }
        }
        Ok(())
    }
}

/// The `streelet` builder.
pub type Streelet = ParamBuilder<StreeletParams>;

impl BuilderParams for StreeletParams {
    const NAME: &'static str = "streelet";

    fn build_checked(&self, scene: &Scene) -> Result<Bvh, BuildError> {
        let refs = presplit_references(scene, &self.presplit());
        let start = lbvh_from_refs(scene, refs, &self.lbvh(), Self::NAME, self.to_json(), true);
        let collapse = LeafCollapse {
            c_inn: self.c_inn,
            c_tri: self.c_tri,
            max_leaf: self.max_leaf_size,
            keep_one_per_leaf: false,
        };
        let treelet = self.treelet();
        Ok(optimise_from_start(scene, Self::NAME, self.to_json(), start, collapse, |s| {
            let mut tree = s.clone();
            optimize_treelets(&mut tree, scene, &treelet);
            tree
        }))
    }
}
