//! bvhq-build: every BVH builder and optimiser, behind the [`Builder`] trait and the name
//! [`registry`](mod@registry). The CLI and the study see builders only through the registry.
//!
//! - `builders/`: top-down and bottom-up constructions (lbvh, sweep_sah, binned_sah, sbvh,
//!   agglo, ploc),
//! - `optimize/`: passes over an existing tree (leaf_collapse, rotations, anneal, bittner,
//!   treelet, reinsertion),
//! - `split/`: triangle splitting (the STreelet pre-pass),
//! - `wide/`: collapses of a binary tree into a 4- or 8-wide one (greedy, SAH-optimal DP),
//! - `params`: parameter parsing shared by all builders (`k=v` pairs over the defaults).
//!
//! Every builder returns a [`bvhq_core::Bvh`] that records its name and full parameter set;
//! the tree passes [`bvhq_core::Bvh::validate`] against the builder's own leaf-size limit.
//! Adding a builder of your own: docs/extending.md.
//!
//! ```
//! use bvhq_build::{make_builder, registry, BuildError};
//!
//! let scene = bvhq_core::testing::random_soup(500, 0.05, 1);
//! let over = [("max_leaf_size".to_string(), "4".to_string())];
//! let builder = make_builder("binned_sah", &over)?;
//! let bvh = builder.build(&scene)?;
//! bvh.validate(&scene)?;
//! assert_eq!(bvh.info.builder, "binned_sah");
//! assert_eq!(bvh.info.params["max_leaf_size"], 4);
//! assert!(bvh.nodes.iter().filter_map(|n| n.ref_range()).all(|r| r.len() <= 4));
//!
//! // Unknown names and out-of-range values are errors naming the parameter.
//! let bad = [("bins".to_string(), "1".to_string())];
//! assert!(matches!(make_builder("binned_sah", &bad), Err(BuildError::InvalidParam { .. })));
//! assert!(registry().iter().any(|e| e.name == "sbvh"));
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

#![deny(missing_docs)]

pub mod builders;
pub mod common;
pub mod optimize;
pub mod params;
pub mod registry;
pub mod split;
pub mod wide;

pub use params::{parse_params, BuildError, Params};
pub use registry::{make_builder, registry, BuilderEntry, PAPER_BUILDERS};

use bvhq_core::{Bvh, Scene};

/// A BVH construction algorithm with its parameters fixed.
///
/// `build` returns a tree whose `info` records the builder's name, its full parameter set,
/// the scene's name and hash, its leaf-size limit and whether it splits references, so that
/// `Bvh::validate` can check the tree against the builder's own limits.
pub trait Builder: Send + Sync {
    /// The registry name (`sweep_sah`).
    fn name(&self) -> &'static str;
    /// The full parameter set, defaults included, as a JSON object.
    fn params(&self) -> serde_json::Value;
    /// Builds the tree of `scene`; the tree passes `Bvh::validate` against `scene`. Parameters
    /// out of range are an error here, before any work.
    fn build(&self, scene: &Scene) -> Result<Bvh, BuildError>;
}

/// A builder's parameter set that also names the builder and builds with it. Every builder is
/// a [`ParamBuilder`] over its parameter set, so the name, the recorded parameters and the
/// range check before building are the same code for all of them.
pub trait BuilderParams: Params {
    /// The registry name (`sweep_sah`).
    const NAME: &'static str;

    /// Builds the tree of `scene` with these parameters, which have passed [`Params::check`].
    fn build_checked(&self, scene: &Scene) -> Result<Bvh, BuildError>;

    /// The full parameter set as the JSON object recorded in the tree's `BuildInfo`.
    fn to_json(&self) -> serde_json::Value {
        serde_json::to_value(self).expect("params serialise")
    }
}

/// The [`Builder`] of a parameter set: checks the parameters, then builds.
#[derive(Clone, Debug)]
pub struct ParamBuilder<P> {
    /// The parameter set every build uses.
    pub params: P,
}

impl<P> ParamBuilder<P> {
    /// The builder of `params` (checked when building, not here).
    pub fn new(params: P) -> Self {
        ParamBuilder { params }
    }
}

impl<P: BuilderParams> Builder for ParamBuilder<P> {
    fn name(&self) -> &'static str {
        P::NAME
    }

    fn params(&self) -> serde_json::Value {
        self.params.to_json()
    }

    fn build(&self, scene: &Scene) -> Result<Bvh, BuildError> {
        self.params.check(P::NAME)?;
        self.params.build_checked(scene)
    }
}
