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
use std::fmt;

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

/// The first broken invariant found by [`WideBvh::validate`] (the binary tree's checks of
/// `validate.rs`, plus the fan-out and the collapse's leaf limit).
#[derive(Clone, Debug, PartialEq)]
pub enum WideValidationError {
    /// No nodes.
    Empty,
    /// A width other than 2, 4 or 8.
    BadWidth {
        /// The recorded width.
        width: u32,
    },
    /// The tree's record names another scene (content hash).
    SceneMismatch {
        /// The tree's scene hash.
        tree: String,
        /// The scene's hash.
        scene: String,
    },
    /// The recorded triangle count is not the scene's.
    SceneTriangles {
        /// Triangles the tree records.
        tree: u32,
        /// Triangles in the scene.
        scene: usize,
    },
    /// An inner node with fewer than 2 or more than `width` children.
    FanOut {
        /// The node.
        node: usize,
        /// Its child count.
        count: usize,
        /// The tree's width.
        width: u32,
    },
    /// A child index past the node array.
    ChildOutOfRange {
        /// The parent.
        node: usize,
        /// The child index.
        child: u32,
    },
    /// A node reached twice from the root (a cycle or a shared subtree).
    ReachedTwice {
        /// The node.
        node: usize,
    },
    /// A node not reached from the root.
    Unreachable {
        /// The node.
        node: usize,
    },
    /// A child box not inside its parent's.
    ChildOutsideParent {
        /// The parent.
        node: usize,
        /// The child.
        child: u32,
    },
    /// A leaf without references.
    EmptyLeaf {
        /// The leaf.
        node: usize,
    },
    /// A leaf whose reference range runs past the array.
    LeafRangeOutOfBounds {
        /// The leaf.
        node: usize,
    },
    /// A leaf with more distinct triangles than the collapse's `leaf_limit`.
    LeafTooLarge {
        /// The leaf.
        node: usize,
        /// Its distinct triangles.
        size: u32,
        /// The limit.
        max: u32,
    },
    /// A reference box not inside its leaf's.
    RefOutsideLeaf {
        /// The leaf.
        node: usize,
        /// The reference.
        reference: usize,
    },
    /// A reference in no leaf or in several.
    RefCoverage {
        /// The reference.
        reference: usize,
        /// Leaves holding it.
        times: u32,
    },
    /// A triangle id past the scene's.
    BadTriangleId {
        /// The reference.
        reference: usize,
        /// Its triangle id.
        tri: u32,
    },
    /// A reference box empty or not finite.
    RefBoundsBad {
        /// The reference.
        reference: usize,
    },
    /// A reference box not inside its triangle's box.
    RefOutsideTriangle {
        /// The reference.
        reference: usize,
        /// Its triangle.
        tri: u32,
    },
    /// A triangle without a reference.
    TriangleMissing {
        /// The triangle.
        tri: usize,
    },
    /// A triangle referenced several times though the binary builder does not split.
    TriangleDuplicated {
        /// The triangle.
        tri: usize,
        /// Its references.
        times: u32,
    },
    /// A node box empty or not finite.
    NonFiniteBounds {
        /// The node.
        node: usize,
    },
}

impl fmt::Display for WideValidationError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        use WideValidationError::*;
        match self {
            Empty => write!(f, "the wide tree has no nodes"),
            BadWidth { width } => write!(f, "width {width} is not 2, 4 or 8"),
            SceneMismatch { tree, scene } => write!(f, "tree was built for scene {tree}, not {scene}"),
            SceneTriangles { tree, scene } => {
                write!(f, "tree records {tree} scene triangles, but the scene has {scene}")
            }
            FanOut { node, count, width } => {
                write!(f, "node {node} has {count} children (must be 2..={width})")
            }
            ChildOutOfRange { node, child } => write!(f, "node {node}: child index {child} out of range"),
            ReachedTwice { node } => write!(f, "node {node} is reached more than once from the root"),
            Unreachable { node } => write!(f, "node {node} is not reachable from the root"),
            ChildOutsideParent { node, child } => write!(f, "node {node}: box of child {child} is not inside it"),
            EmptyLeaf { node } => write!(f, "leaf {node} has no references"),
            LeafRangeOutOfBounds { node } => write!(f, "leaf {node}: reference range past the array"),
            LeafTooLarge { node, size, max } => write!(f, "leaf {node} holds {size} triangles, limit {max}"),
            RefOutsideLeaf { node, reference } => {
                write!(f, "leaf {node}: box of reference {reference} is not inside it")
            }
            RefCoverage { reference, times } => {
                write!(f, "reference {reference} is in {times} leaves (must be exactly one)")
            }
            BadTriangleId { reference, tri } => write!(f, "reference {reference}: triangle id {tri} out of range"),
            RefBoundsBad { reference } => write!(f, "reference {reference}: box is empty or not finite"),
            RefOutsideTriangle { reference, tri } => {
                write!(f, "reference {reference}: box is not inside triangle {tri}'s box")
            }
            TriangleMissing { tri } => write!(f, "triangle {tri} is not referenced"),
            TriangleDuplicated { tri, times } => {
                write!(f, "triangle {tri} is referenced {times} times by a non-splitting builder")
            }
            NonFiniteBounds { node } => write!(f, "node {node}: box is empty or not finite"),
        }
    }
}

impl std::error::Error for WideValidationError {}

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
        self.walk_structure().map(|_| ())
    }

    /// [`WideBvh::validate_structure`]; on success, the nodes in the order its walk visits them.
    fn walk_structure(&self) -> Result<Vec<usize>, WideValidationError> {
        use WideValidationError::*;
        if !WIDTHS.contains(&self.width) {
            return Err(BadWidth { width: self.width });
        }
        let n = self.nodes.len();
        if n == 0 {
            return Err(Empty);
        }
        let mut seen = vec![false; n];
        let mut ref_seen = vec![false; self.refs.len()];
        let mut stack = vec![0usize];
        let mut order = Vec::with_capacity(n);
        seen[0] = true;
        while let Some(i) = stack.pop() {
            order.push(i);
            let node = &self.nodes[i];
            if !node.bounds.is_finite() || node.bounds.is_empty() {
                return Err(NonFiniteBounds { node: i });
            }
            match node.kind {
                WideKind::Inner { children, count } => {
                    let count = count as usize;
                    if count < 2 || count > self.width as usize || count > MAX_WIDTH {
                        return Err(FanOut { node: i, count, width: self.width });
                    }
                    for &c in children[..count].iter().rev() {
                        let ci = c as usize;
                        if ci >= n {
                            return Err(ChildOutOfRange { node: i, child: c });
                        }
                        if seen[ci] {
                            return Err(ReachedTwice { node: ci });
                        }
                        seen[ci] = true;
                        stack.push(ci);
                    }
                }
                WideKind::Leaf { first, count } => {
                    if count == 0 {
                        return Err(EmptyLeaf { node: i });
                    }
                    if first as u64 + count as u64 > self.refs.len() as u64 {
                        return Err(LeafRangeOutOfBounds { node: i });
                    }
                    let range = first as usize..first as usize + count as usize;
                    for (r, s) in ref_seen[range.clone()].iter_mut().enumerate() {
                        if *s {
                            return Err(RefCoverage { reference: range.start + r, times: 2 });
                        }
                        *s = true;
                    }
                }
            }
        }
        if let Some(i) = seen.iter().position(|&s| !s) {
            return Err(Unreachable { node: i });
        }
        if let Some(r) = ref_seen.iter().position(|&s| !s) {
            return Err(RefCoverage { reference: r, times: 0 });
        }
        for (ri, r) in self.refs.iter().enumerate() {
            if r.tri >= self.info.scene_triangles {
                return Err(BadTriangleId { reference: ri, tri: r.tri });
            }
            if r.bounds.is_empty() || !r.bounds.is_finite() {
                return Err(RefBoundsBad { reference: ri });
            }
        }
        Ok(order)
    }

    /// Checks every invariant against `scene`: the tree was built for it (content hash and
    /// triangle count); the structure ([`WideBvh::validate_structure`]); child boxes inside
    /// their parent's; leaves within the collapse's `leaf_limit` (distinct triangles) and
    /// containing their references' boxes; each reference box inside its triangle's box; every
    /// triangle referenced, exactly once unless the binary builder splits references. With the
    /// structure's "every reference in exactly one leaf", this says the wide tree holds the
    /// binary tree's references, each once.
    pub fn validate(&self, scene: &Scene) -> Result<(), WideValidationError> {
        use WideValidationError::*;
        if self.nodes.is_empty() {
            return Err(Empty);
        }
        if self.info.scene_hash != scene.hash() {
            return Err(SceneMismatch { tree: self.info.scene_hash.clone(), scene: scene.hash().to_string() });
        }
        if self.info.scene_triangles as usize != scene.triangle_count() {
            return Err(SceneTriangles { tree: self.info.scene_triangles, scene: scene.triangle_count() });
        }
        let order = self.walk_structure()?;
        let limit = self.leaf_limit();
        for i in order {
            let node = &self.nodes[i];
            match node.kind {
                WideKind::Inner { .. } => {
                    for &c in node.children() {
                        if !node.bounds.contains_aabb(&self.nodes[c as usize].bounds) {
                            return Err(ChildOutsideParent { node: i, child: c });
                        }
                    }
                }
                WideKind::Leaf { first, count } => {
                    let range = first as usize..(first + count) as usize;
                    if let Some(max) = limit {
                        if count > max {
                            let mut ids: Vec<u32> = self.refs[range.clone()].iter().map(|r| r.tri).collect();
                            ids.sort_unstable();
                            ids.dedup();
                            let size = ids.len() as u32;
                            if size > max {
                                return Err(LeafTooLarge { node: i, size, max });
                            }
                        }
                    }
                    for (r, reference) in self.refs[range.clone()].iter().enumerate() {
                        if !node.bounds.contains_aabb(&reference.bounds) {
                            return Err(RefOutsideLeaf { node: i, reference: range.start + r });
                        }
                    }
                }
            }
        }
        let mut tri_times = vec![0u32; scene.triangle_count()];
        for (ri, r) in self.refs.iter().enumerate() {
            if !scene.triangle_bounds(r.tri as usize).contains_aabb(&r.bounds) {
                return Err(RefOutsideTriangle { reference: ri, tri: r.tri });
            }
            tri_times[r.tri as usize] += 1;
        }
        for (t, &times) in tri_times.iter().enumerate() {
            if times == 0 {
                return Err(TriangleMissing { tri: t });
            }
            if times > 1 && !self.info.splits_references {
                return Err(TriangleDuplicated { tri: t, times });
            }
        }
        Ok(())
    }
}
