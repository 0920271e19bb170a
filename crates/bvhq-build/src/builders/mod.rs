//! Builders that construct a tree from triangles (or references).

pub mod agglo;
pub mod binned_sah;
pub mod lbvh;
pub mod ploc;
pub mod sbvh;
pub mod streelet;
pub mod sweep_sah;
