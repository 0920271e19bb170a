//! The binary BVH every builder produces and every metric and kernel reads.
//!
//! A flat node array with the root at index 0. An inner node names its two children; a leaf
//! names a range of the reference array. A [`Reference`] is a (triangle id, bounds) pair, so
//! builders that split triangles (SBVH, STreelet) give several references to one triangle,
//! each with the bounds of its fragment.

use crate::Aabb;
use serde::{Deserialize, Serialize};

/// One entry of a tree's reference array: a triangle of the scene and the bounds of the part
/// of it that this reference stands for (the whole triangle's box, or a fragment's box for
/// splitting builders).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Reference {
    /// Index of the triangle in [`crate::Scene::indices`].
    pub tri: u32,
    /// Bounds of the referenced triangle or fragment; inside the triangle's own box.
    pub bounds: Aabb,
}

/// What a [`Node`] is: an inner node with two children or a leaf over a reference range.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum NodeKind {
    /// An inner node: exactly two children.
    Inner {
        /// Index of the first child in [`Bvh::nodes`].
        left: u32,
        /// Index of the second child in [`Bvh::nodes`].
        right: u32,
    },
    /// A leaf: the references `first..first + count` of [`Bvh::refs`].
    Leaf {
        /// Index of the leaf's first reference in [`Bvh::refs`].
        first: u32,
        /// Number of references (at least one in a valid tree).
        count: u32,
    },
}

/// One node of a [`Bvh`]: its box and what it is.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Node {
    /// Bounds of everything below the node (contains every child box or reference box).
    pub bounds: Aabb,
    /// Inner node (children) or leaf (reference range).
    pub kind: NodeKind,
}

impl Node {
    /// An inner node with box `bounds` and children `left` and `right`.
    #[inline]
    pub fn inner(bounds: Aabb, left: u32, right: u32) -> Node {
        Node { bounds, kind: NodeKind::Inner { left, right } }
    }
    /// A leaf with box `bounds` over the references `first..first + count`.
    #[inline]
    pub fn leaf(bounds: Aabb, first: u32, count: u32) -> Node {
        Node { bounds, kind: NodeKind::Leaf { first, count } }
    }
    /// True for a leaf.
    #[inline]
    pub fn is_leaf(&self) -> bool {
        matches!(self.kind, NodeKind::Leaf { .. })
    }
    /// The children of an inner node, `None` for a leaf.
    #[inline]
    pub fn children(&self) -> Option<[u32; 2]> {
        match self.kind {
            NodeKind::Inner { left, right } => Some([left, right]),
            NodeKind::Leaf { .. } => None,
        }
    }
    /// The reference range of a leaf, `None` for an inner node.
    #[inline]
    pub fn ref_range(&self) -> Option<std::ops::Range<usize>> {
        match self.kind {
            NodeKind::Leaf { first, count } => Some(first as usize..first as usize + count as usize),
            NodeKind::Inner { .. } => None,
        }
    }
}

/// What made a tree: the builder, its full parameter set, and the scene it was built for.
/// Written into every tree file and every result.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BuildInfo {
    /// Registry name of the builder (`sweep_sah`).
    pub builder: String,
    /// Every parameter that changed the result, defaults included (a JSON object).
    pub params: serde_json::Value,
    /// Name of the scene the tree was built for ([`crate::Scene::name`]).
    pub scene_name: String,
    /// Content hash of that scene ([`crate::Scene::hash`]); `validate` checks it against the scene
    /// a tree is used with.
    pub scene_hash: String,
    /// Triangles in the scene (references may be more for splitting builders).
    pub scene_triangles: u32,
    /// The largest leaf the builder may produce, in distinct triangles (fragments of one split
    /// triangle in a leaf count once, as the SAH and the trace layout count them); checked by
    /// `validate`.
    pub max_leaf_size: Option<u32>,
    /// True for builders that split triangles into several references.
    pub splits_references: bool,
    /// True when the optimiser's own result was worse (by SAH) than its collapsed start tree
    /// and the start tree was returned; false for every other tree.
    #[serde(default)]
    pub kept_start_tree: bool,
}

impl BuildInfo {
    /// A minimal record for trees made by hand (tests, tools).
    pub fn manual(scene: &crate::Scene) -> BuildInfo {
        BuildInfo {
            builder: "manual".into(),
            params: serde_json::json!({}),
            scene_name: scene.name.clone(),
            scene_hash: scene.hash().to_string(),
            scene_triangles: scene.triangle_count() as u32,
            max_leaf_size: None,
            splits_references: false,
            kept_start_tree: false,
        }
    }
}

/// A binary BVH: nodes (root at index 0), the reference array its leaves index, and the
/// record of what built it. Every builder returns one; [`Bvh::validate`] checks it.
#[derive(Clone, Debug, PartialEq)]
pub struct Bvh {
    /// The nodes, root first; a tree of `L` leaves has `2L - 1` nodes.
    pub nodes: Vec<Node>,
    /// The references, each in exactly one leaf's range.
    pub refs: Vec<Reference>,
    /// The builder, its parameters and the scene (written into tree files and result rows).
    pub info: BuildInfo,
}

impl Bvh {
    /// The root node (index 0); panics on a tree with no nodes, which `validate` rejects.
    #[inline]
    pub fn root(&self) -> &Node {
        &self.nodes[0]
    }

    /// Number of leaves.
    pub fn leaf_count(&self) -> usize {
        self.nodes.iter().filter(|n| n.is_leaf()).count()
    }

    /// Number of inner nodes (`leaf_count() - 1` in a valid tree).
    pub fn inner_count(&self) -> usize {
        self.nodes.len() - self.leaf_count()
    }

    /// The references of a leaf (empty for an inner node).
    #[inline]
    pub fn leaf_refs(&self, node: &Node) -> &[Reference] {
        match node.ref_range() {
            Some(r) => &self.refs[r],
            None => &[],
        }
    }

    /// Parent index of every node (`u32::MAX` for the root and for unreachable nodes):
    /// [`parents_of`] over the tree's nodes.
    pub fn parents(&self) -> Vec<u32> {
        parents_of(&self.nodes)
    }

    /// Depth of every node (root = 0), by a walk from the root.
    pub fn depths(&self) -> Vec<u32> {
        let mut depth = vec![0u32; self.nodes.len()];
        let mut stack = vec![0u32];
        while let Some(i) = stack.pop() {
            if let Some([l, r]) = self.nodes[i as usize].children() {
                depth[l as usize] = depth[i as usize] + 1;
                depth[r as usize] = depth[i as usize] + 1;
                stack.push(l);
                stack.push(r);
            }
        }
        depth
    }

    /// Nodes in an order where every child comes before its parent (post-order from the root),
    /// for bottom-up passes.
    pub fn bottom_up_order(&self) -> Vec<u32> {
        let mut order = Vec::with_capacity(self.nodes.len());
        let mut stack = vec![0u32];
        while let Some(i) = stack.pop() {
            order.push(i);
            if let Some([l, r]) = self.nodes[i as usize].children() {
                stack.push(l);
                stack.push(r);
            }
        }
        order.reverse();
        order
    }

    /// Recomputes every inner node's box as the union of its children's (leaves keep theirs:
    /// the union of their reference boxes). For optimisers that change topology.
    pub fn refit(&mut self) {
        for i in self.bottom_up_order() {
            let n = self.nodes[i as usize];
            let b = match n.kind {
                NodeKind::Inner { left, right } => {
                    self.nodes[left as usize].bounds.union(&self.nodes[right as usize].bounds)
                }
                NodeKind::Leaf { .. } => {
                    let mut b = Aabb::EMPTY;
                    for r in self.leaf_refs(&n) {
                        b.grow_aabb(&r.bounds);
                    }
                    b
                }
            };
            self.nodes[i as usize].bounds = b;
        }
    }

    /// Renumbers nodes in depth-first pre-order (left child right after its parent) and
    /// drops unreachable nodes; the reference array is reordered to follow the leaves.
    pub fn reorder_depth_first(&mut self) {
        let mut nodes: Vec<Node> = Vec::with_capacity(self.nodes.len());
        let mut refs = Vec::with_capacity(self.refs.len());
        // (old index, slot in new array to patch with our new index as child)
        let mut stack: Vec<(u32, Option<(usize, bool)>)> = vec![(0, None)];
        while let Some((old, patch)) = stack.pop() {
            let new_index = nodes.len() as u32;
            if let Some((p, is_right)) = patch {
                if let NodeKind::Inner { left, right } = &mut nodes[p].kind {
                    if is_right {
                        *right = new_index;
                    } else {
                        *left = new_index;
                    }
                }
            }
            let n = self.nodes[old as usize];
            match n.kind {
                NodeKind::Inner { left, right } => {
                    nodes.push(Node::inner(n.bounds, u32::MAX, u32::MAX));
                    let me = new_index as usize;
                    stack.push((right, Some((me, true))));
                    stack.push((left, Some((me, false))));
                }
                NodeKind::Leaf { .. } => {
                    let first = refs.len() as u32;
                    refs.extend_from_slice(self.leaf_refs(&n));
                    nodes.push(Node::leaf(n.bounds, first, refs.len() as u32 - first));
                }
            }
        }
        self.nodes = nodes;
        self.refs = refs;
    }

    /// Depth of the deepest leaf (a root leaf has depth 0).
    pub fn max_depth(&self) -> u32 {
        self.depths().into_iter().max().unwrap_or(0)
    }
}

/// Parent index of every node of a bare node array (a whole tree's, or a copy of part of one):
/// `u32::MAX` for every node that is no inner node's child, so for the root and for unreachable
/// nodes. [`Bvh::parents`] is this over a tree's nodes.
///
/// ```
/// use bvhq_core::{parents_of, Aabb, Node};
///
/// let e = Aabb::EMPTY;
/// let nodes =
///     [Node::inner(e, 1, 2), Node::leaf(e, 0, 1), Node::inner(e, 3, 4), Node::leaf(e, 1, 1), Node::leaf(e, 2, 1)];
/// assert_eq!(parents_of(&nodes), vec![u32::MAX, 0, 0, 2, 2]);
/// ```
pub fn parents_of(nodes: &[Node]) -> Vec<u32> {
    let mut parent = vec![u32::MAX; nodes.len()];
    for (i, n) in nodes.iter().enumerate() {
        if let Some([l, r]) = n.children() {
            parent[l as usize] = i as u32;
            parent[r as usize] = i as u32;
        }
    }
    parent
}
