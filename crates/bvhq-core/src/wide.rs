//! Wide BVHs: every inner node has up to `width` (2, 4 or 8) children, as in the trees that
//! production tracers use (Embree's BVH4/BVH8; the compressed wide BVH of Ylitie, Karras and
//! Laine, "Efficient Incoherent Ray Traversal on GPUs Through Compressed Wide BVHs", HPG 2017).
//!
//! A wide tree is made by collapsing a binary [`Bvh`](crate::Bvh) (see `bvhq_build::wide`).
//! Like the binary tree it is a flat node array with the root at index 0, over a reference
//! array; a leaf names a contiguous range of references, so a collapse that merges several
//! binary leaves into one wide leaf needs the binary tree's references in depth-first order
//! ([`Bvh::reorder_depth_first`](crate::Bvh::reorder_depth_first)).

use crate::{Aabb, BuildInfo, Reference, Scene};
use serde::{Deserialize, Serialize};

/// The widest node bvhq handles (Embree's BVH8, the CWBVH).
pub const MAX_WIDTH: usize = 8;

/// The widths a wide tree may have.
pub const WIDTHS: [u32; 3] = [2, 4, 8];

/// What a wide node is: an inner node over up to [`MAX_WIDTH`] children, or a leaf.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum WideKind {
    /// An inner node: `children[..count]` are node indices (2 ≤ count ≤ width); the rest unused.
    Inner {
        /// Child node indices; the first `count` are used.
        children: [u32; MAX_WIDTH],
        /// Number of children.
        count: u8,
    },
    /// A leaf: references `first .. first + count`.
    Leaf {
        /// First reference.
        first: u32,
        /// Number of references.
        count: u32,
    },
}

/// A node of a [`WideBvh`]: its box and what it is.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct WideNode {
    /// The box of every reference in the node's subtree (the binary node's box it comes from).
    pub bounds: Aabb,
    /// Inner node or leaf.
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

    /// A leaf over references `first .. first + count`.
    pub fn leaf(bounds: Aabb, first: u32, count: u32) -> WideNode {
        WideNode { bounds, kind: WideKind::Leaf { first, count } }
    }

    /// True for a leaf.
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
    /// The nodes, root at index 0.
    pub nodes: Vec<WideNode>,
    /// The references; a leaf names a contiguous range of them.
    pub refs: Vec<Reference>,
    /// The binary tree's build record.
    pub info: BuildInfo,
    /// The collapse that made this tree from the binary one: `{"collapse": NAME, ...params}`.
    pub collapse: serde_json::Value,
}

impl WideBvh {
    /// The root node.
    #[inline]
    pub fn root(&self) -> &WideNode {
        &self.nodes[0]
    }

    /// Number of leaves.
    pub fn leaf_count(&self) -> usize {
        self.nodes.iter().filter(|n| n.is_leaf()).count()
    }

    /// Number of inner nodes.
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

/// The first broken invariant found by [`WideBvh::validate`]: the binary tree's error type,
/// whose `BadWidth` and `FanOut` only wide trees report.
pub type WideValidationError = crate::ValidationError;

impl crate::validate::CheckedTree for WideBvh {
    fn node_count(&self) -> usize {
        self.nodes.len()
    }
    fn bounds(&self, i: usize) -> &Aabb {
        &self.nodes[i].bounds
    }
    fn view(&self, i: usize) -> crate::validate::NodeView {
        match self.nodes[i].kind {
            WideKind::Inner { children, count } => crate::validate::NodeView::Inner(children, count as usize),
            WideKind::Leaf { first, count } => crate::validate::NodeView::Leaf(first, count),
        }
    }
    fn references(&self) -> &[Reference] {
        &self.refs
    }
    fn build_info(&self) -> &BuildInfo {
        &self.info
    }
    fn max_fan_out(&self) -> u32 {
        self.width.min(MAX_WIDTH as u32)
    }
}

impl WideBvh {
    /// The collapse's recorded leaf limit (`collapse["leaf_limit"]`, distinct triangles per
    /// leaf), `None` when it records none.
    pub fn leaf_limit(&self) -> Option<u32> {
        self.collapse.get("leaf_limit").and_then(|v| v.as_u64()).map(|v| v.min(u32::MAX as u64) as u32)
    }

    /// Checks the invariants that need no scene: a width in [`WIDTHS`], at least one node;
    /// from the root every child index in range, every node reached exactly once (no cycles,
    /// no shared subtrees, no unreachable nodes); every inner node with 2..=width children;
    /// every node box finite; leaves non-empty with their range inside the reference array;
    /// every reference in exactly one leaf, with a finite, non-empty box and a triangle id below
    /// `info.scene_triangles`. After this, walks from the root terminate.
    pub fn validate_structure(&self) -> Result<(), WideValidationError> {
        self.check_width()?;
        crate::validate::walk_structure(self).map(|_| ())
    }

    fn check_width(&self) -> Result<(), WideValidationError> {
        if WIDTHS.contains(&self.width) {
            Ok(())
        } else {
            Err(crate::ValidationError::BadWidth { width: self.width })
        }
    }

    /// Checks every invariant against `scene`: the tree was built for it (content hash and
    /// triangle count); the structure ([`WideBvh::validate_structure`]); child boxes inside
    /// their parent's; leaves within the collapse's `leaf_limit` (distinct triangles) and
    /// containing their references' boxes; each reference box inside its triangle's box; every
    /// triangle referenced, exactly once unless the binary builder splits references. With the
    /// structure's "every reference in exactly one leaf", this says the wide tree holds the
    /// binary tree's references, each once.
    pub fn validate(&self, scene: &Scene) -> Result<(), WideValidationError> {
        if !self.nodes.is_empty() {
            self.check_width()?;
        }
        crate::validate::validate_tree(self, scene, self.leaf_limit()).map(|_| ())
    }
}
