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
//!
//! A tree made by hand over a two-triangle scene, checked, written to bytes and read back:
//!
//! ```
//! use bvhq_core::{treefile, Aabb, BuildInfo, Bvh, Node, Reference, Scene, ValidationError, Vec3};
//!
//! let positions = vec![
//!     Vec3::new(0.0, 0.0, 0.0), Vec3::new(1.0, 0.0, 0.0), Vec3::new(0.0, 1.0, 0.0),
//!     Vec3::new(4.0, 0.0, 0.0), Vec3::new(5.0, 0.0, 0.0), Vec3::new(4.0, 1.0, 0.0),
//! ];
//! let scene = Scene::new("two", "<example>", positions, vec![[0, 1, 2], [3, 4, 5]])?;
//! let refs: Vec<Reference> =
//!     (0..2).map(|t| Reference { tri: t, bounds: scene.triangle_bounds(t as usize) }).collect();
//! let nodes = vec![
//!     Node::inner(scene.bounds(), 1, 2),
//!     Node::leaf(refs[0].bounds, 0, 1),
//!     Node::leaf(refs[1].bounds, 1, 1),
//! ];
//! let mut bvh = Bvh { nodes, refs, info: BuildInfo::manual(&scene) };
//! bvh.validate(&scene)?;
//! assert_eq!((bvh.leaf_count(), bvh.inner_count()), (2, 1));
//!
//! let bytes = treefile::to_bytes(&bvh, serde_json::json!({}));
//! let (back, _extra) = treefile::from_bytes(&bytes, "<memory>")?;
//! assert_eq!(back, bvh);
//!
//! // A leaf box that no longer holds its triangle is the first broken invariant reported.
//! bvh.nodes[2].bounds = Aabb::new(Vec3::new(4.0, 0.0, 0.0), Vec3::new(4.5, 1.0, 0.0));
//! assert_eq!(bvh.validate(&scene), Err(ValidationError::RefOutsideLeaf { node: 2, reference: 1 }));
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

#![forbid(unsafe_code)]
#![deny(missing_docs)]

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
pub use bvh::{parents_of, BuildInfo, Bvh, Node, NodeKind, Reference};
pub use error::InputError;
pub use glam::{Mat3, Mat4, Quat, Vec3};
pub use scene::{Scene, SceneInfo, Viewpoint};
pub use validate::ValidationError;
pub use wide::{WideBvh, WideKind, WideNode, WideValidationError};

/// Default cost of an inner node in the SAH and EPO (two ray–box tests), from the paper.
pub const C_INN: f64 = 1.2;
/// Default cost of one triangle test in the SAH and EPO, from the paper.
pub const C_TRI: f64 = 1.0;
