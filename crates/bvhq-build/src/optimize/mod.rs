//! Passes over an existing tree: optimisers started from another builder's output, and the
//! SAH leaf collapse used by most of them.

pub mod bittner;
pub mod leaf_collapse;
pub mod reinsertion;
pub mod rotations;
pub mod treelet;
