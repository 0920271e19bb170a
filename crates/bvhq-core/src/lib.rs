//! bvhq-core: the small shared core every other bvhq crate depends on.
//!
//! - [`Aabb`]: conservative f32 boxes,
//! - [`Scene`]: an indexed triangle mesh with named viewpoints and metadata,
//! - [`Bvh`]: a binary BVH as a flat node array over a reference array, where a
//!   [`Reference`] is a (triangle id, bounds) pair so that splitting builders fit too,
//! - [`Bvh::validate`]: every structural invariant, reporting the first broken one,
//! - [`treefile`]: the versioned binary `.bvhq` tree format,
//! - [`output`]: how every output file is written (atomically, through symbolic links, directly
//!   into devices and FIFOs) and the check that an output is not one of the inputs,
//! - [`WideBvh`]: a 4- or 8-wide tree, made by collapsing a binary one,
//! - [`InputError`]: the one error type for bad input, naming the file and the place.
//!
//! Nothing here knows about builders, metrics or tracing; they all depend on this crate.

#![forbid(unsafe_code)]

pub mod aabb;
pub mod bvh;
pub mod clip;
pub mod error;
pub mod hash;
pub mod output;
pub mod rng;
pub mod scene;
pub mod stats;
pub mod testing;
pub mod treefile;
pub mod validate;
pub mod wide;

pub use aabb::Aabb;
pub use bvh::{BuildInfo, Bvh, Node, NodeKind, Reference};
pub use error::InputError;
pub use glam::{Mat3, Mat4, Quat, Vec3};
pub use scene::{Scene, SceneInfo, Viewpoint};
pub use validate::ValidationError;
pub use wide::{WideBvh, WideKind, WideNode};

/// Default cost of an inner node in the SAH and EPO (two ray–box tests), from the paper.
pub const C_INN: f64 = 1.2;
/// Default cost of one triangle test in the SAH and EPO, from the paper.
pub const C_TRI: f64 = 1.0;
