//! bvhq-build: every BVH builder and optimiser, behind the [`Builder`] trait and the name
//! [`registry`]. The CLI and the study see builders only through the registry.
//!
//! - `builders/`: top-down and bottom-up constructions (lbvh, sweep_sah, binned_sah, sbvh,
//!   agglo, ploc),
//! - `optimize/`: passes over an existing tree (leaf_collapse, rotations, bittner, treelet,
//!   reinsertion),
//! - `split/`: triangle splitting (the STreelet pre-pass),
//! - `params`: parameter parsing shared by all builders (`k=v` pairs over the defaults).

pub mod builders;
pub mod common;
pub mod optimize;
pub mod params;
pub mod registry;
pub mod split;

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
    fn build(&self, scene: &Scene) -> Result<Bvh, BuildError>;
}
