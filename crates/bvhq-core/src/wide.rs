//! Wide BVHs: every inner node has up to `width` (2, 4 or 8) children, as in the trees that
//! production tracers use (Embree's BVH4/BVH8; the compressed wide BVH of Ylitie, Karras and
//! Laine, "Efficient Incoherent Ray Traversal on GPUs Through Compressed Wide BVHs", HPG 2017).
//!
//! A wide tree is made by collapsing a binary [`Bvh`](crate::Bvh) (see `bvhq_build::wide`).
//! Like the binary tree it is a flat node array with the root at index 0, over a reference
//! array; a leaf names a contiguous range of references, so a collapse that merges several
//! binary leaves into one wide leaf needs the binary tree's references in depth-first order
//! ([`Bvh::reorder_depth_first`](crate::Bvh::reorder_depth_first)).

use crate::{Aabb, BuildInfo, Reference};
use serde::{Deserialize, Serialize};

/// The widest node bvhq handles (Embree's BVH8, the CWBVH).
pub const MAX_WIDTH: usize = 8;

/// The widths a wide tree may have.
pub const WIDTHS: [u32; 3] = [2, 4, 8];

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum WideKind {
    /// An inner node: `children[..count]` are node indices (2 ≤ count ≤ width); the rest unused.
    Inner { children: [u32; MAX_WIDTH], count: u8 },
    /// A leaf: references `first .. first + count`.
    Leaf { first: u32, count: u32 },
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct WideNode {
    pub bounds: Aabb,
    pub kind: WideKind,
}

impl WideNode {
    /// An inner node over the given children (at most [`MAX_WIDTH`]).
    pub fn inner(bounds: Aabb, children: &[u32]) -> WideNode {
        assert!(children.len() <= MAX_WIDTH, "a wide node has at most {MAX_WIDTH} children");
        let mut c = [u32::MAX; MAX_WIDTH];
        c[..children.len()].copy_from_slice(children);
        WideNode { bounds, kind: WideKind::Inner { children: c, count: children.len() as u8 } }
    }

    pub fn leaf(bounds: Aabb, first: u32, count: u32) -> WideNode {
        WideNode { bounds, kind: WideKind::Leaf { first, count } }
    }

    #[inline]
    pub fn is_leaf(&self) -> bool {
        matches!(self.kind, WideKind::Leaf { .. })
    }

    /// The children of an inner node (empty for a leaf).
    #[inline]
    pub fn children(&self) -> &[u32] {
        match &self.kind {
            WideKind::Inner { children, count } => &children[..*count as usize],
            WideKind::Leaf { .. } => &[],
        }
    }

    /// The reference range of a leaf, `None` for an inner node.
    #[inline]
    pub fn ref_range(&self) -> Option<std::ops::Range<usize>> {
        match self.kind {
            WideKind::Leaf { first, count } => Some(first as usize..first as usize + count as usize),
            WideKind::Inner { .. } => None,
        }
    }
}

/// A wide BVH and what made it: the binary tree's [`BuildInfo`] (builder, parameters) and the
/// collapse's own parameters (its name and settings, a JSON object), both written into every
/// result measured on it.
#[derive(Clone, Debug, PartialEq)]
pub struct WideBvh {
    /// The largest fan-out allowed (2, 4 or 8).
    pub width: u32,
    pub nodes: Vec<WideNode>,
    pub refs: Vec<Reference>,
    /// The binary tree's build record.
    pub info: BuildInfo,
    /// The collapse that made this tree from the binary one: `{"collapse": NAME, ...params}`.
    pub collapse: serde_json::Value,
}

impl WideBvh {
    #[inline]
    pub fn root(&self) -> &WideNode {
        &self.nodes[0]
    }

    pub fn leaf_count(&self) -> usize {
        self.nodes.iter().filter(|n| n.is_leaf()).count()
    }

    pub fn inner_count(&self) -> usize {
        self.nodes.len() - self.leaf_count()
    }

    /// The references of a leaf (empty for an inner node).
    #[inline]
    pub fn leaf_refs(&self, node: &WideNode) -> &[Reference] {
        match node.ref_range() {
            Some(r) => &self.refs[r],
            None => &[],
        }
    }
}
