//! `Bvh::validate`: every structural invariant of a tree against its scene, reporting the
//! first one broken; `Bvh::validate_structure`: the invariants that need no scene, which the
//! tree file reader checks on every read. Wide trees ([`crate::WideBvh`]) go through the same
//! checks, with their fan-out and width in place of the binary node count.
//!
//! Both walk the tree from the root with an explicit stack and a visited flag per node, so a
//! corrupt file (a node that is its own child, a node shared by two parents) is reported
//! instead of sending later passes round a cycle, and memory stays O(nodes + references).

use crate::wide::MAX_WIDTH;
use crate::{Aabb, BuildInfo, Bvh, NodeKind, Reference, Scene};
use std::fmt;

/// The first broken invariant found by [`Bvh::validate`].
#[derive(Clone, Debug, PartialEq)]
pub enum ValidationError {
    /// The tree has no nodes.
    Empty,
    /// The tree's recorded scene hash is not the scene's.
    SceneMismatch {
        /// The scene hash the tree records.
        tree: String,
        /// The hash of the scene it was checked against.
        scene: String,
    },
    /// The tree records a different triangle count than the scene has.
    SceneTriangles {
        /// Triangles the tree records ([`crate::BuildInfo::scene_triangles`]).
        tree: u32,
        /// Triangles in the scene.
        scene: usize,
    },
    /// An inner node names a child past the node array.
    ChildOutOfRange {
        /// The inner node.
        node: usize,
        /// The child index it names.
        child: u32,
    },
    /// A node is reached twice from the root (a cycle or a shared subtree).
    ReachedTwice {
        /// The node reached twice.
        node: usize,
    },
    /// A node is not reachable from the root.
    Unreachable {
        /// The unreachable node.
        node: usize,
    },
    /// A child's box is not inside its parent's box.
    ChildOutsideParent {
        /// The parent.
        node: usize,
        /// The child.
        child: u32,
    },
    /// A leaf with no references.
    EmptyLeaf {
        /// The leaf.
        node: usize,
    },
    /// A leaf's reference range runs past the reference array.
    LeafRangeOutOfBounds {
        /// The leaf.
        node: usize,
    },
    /// A leaf holds more distinct triangles than the builder's recorded limit.
    LeafTooLarge {
        /// The leaf.
        node: usize,
        /// Its distinct triangles.
        size: u32,
        /// The limit ([`crate::BuildInfo::max_leaf_size`]).
        max: u32,
    },
    /// A reference's box is not inside its leaf's box.
    RefOutsideLeaf {
        /// The leaf.
        node: usize,
        /// The reference (index into [`crate::Bvh::refs`]).
        reference: usize,
    },
    /// A reference is in no leaf or in more than one.
    RefCoverage {
        /// The reference.
        reference: usize,
        /// How many leaves hold it (0, or 2 for the first repeat found).
        times: u32,
    },
    /// A reference names a triangle past the scene's.
    BadTriangleId {
        /// The reference.
        reference: usize,
        /// The triangle id it names.
        tri: u32,
    },
    /// A reference's box is empty or not finite.
    RefBoundsBad {
        /// The reference.
        reference: usize,
    },
    /// A reference's box is not inside its triangle's box.
    RefOutsideTriangle {
        /// The reference.
        reference: usize,
        /// Its triangle.
        tri: u32,
    },
    /// A scene triangle is referenced by no leaf.
    TriangleMissing {
        /// The triangle.
        tri: usize,
    },
    /// A triangle has several references in a tree whose builder does not split references.
    TriangleDuplicated {
        /// The triangle.
        tri: usize,
        /// How many references it has.
        times: u32,
    },
    /// The node count is not `2 · leaves − 1`.
    NodeCount {
        /// Nodes in the tree.
        nodes: usize,
        /// Leaves in the tree.
        leaves: usize,
    },
    /// A node's box is empty or not finite.
    NonFiniteBounds {
        /// The node.
        node: usize,
    },
    /// A wide tree's width is not 2, 4 or 8.
    BadWidth {
        /// The recorded width.
        width: u32,
    },
    /// A wide inner node with fewer than 2 or more than `width` children.
    FanOut {
        /// The node.
        node: usize,
        /// Its child count.
        count: usize,
        /// The tree's width.
        width: u32,
    },
}

impl fmt::Display for ValidationError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        use ValidationError::*;
        match self {
            Empty => write!(f, "the tree has no nodes"),
            SceneMismatch { tree, scene } => write!(f, "tree was built for scene {tree}, not {scene}"),
            SceneTriangles { tree, scene } => {
                write!(f, "tree records {tree} scene triangles, but the scene has {scene}")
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
            NodeCount { nodes, leaves } => write!(f, "{nodes} nodes for {leaves} leaves (must be 2·leaves − 1)"),
            NonFiniteBounds { node } => write!(f, "node {node}: box is empty or not finite"),
            BadWidth { width } => write!(f, "width {width} is not 2, 4 or 8"),
            FanOut { node, count, width } => write!(f, "node {node} has {count} children (must be 2..={width})"),
        }
    }
}

impl std::error::Error for ValidationError {}

/// What the checks read of one node, for binary and wide trees alike.
pub(crate) enum NodeView {
    /// An inner node: `children[..count]`.
    Inner([u32; MAX_WIDTH], usize),
    /// A leaf: references `first .. first + count`.
    Leaf(u32, u32),
}

/// A tree the checks can walk: the binary [`Bvh`] and the wide [`crate::WideBvh`].
pub(crate) trait CheckedTree {
    /// Nodes in the array.
    fn node_count(&self) -> usize;
    /// The box of node `i`.
    fn bounds(&self, i: usize) -> &Aabb;
    /// Node `i`'s children or reference range.
    fn view(&self, i: usize) -> NodeView;
    /// The reference array.
    fn references(&self) -> &[Reference];
    /// The build record (scene, leaf limit, splitting).
    fn build_info(&self) -> &BuildInfo;
    /// The largest fan-out allowed (2 for a binary tree).
    fn max_fan_out(&self) -> u32;
}

impl CheckedTree for Bvh {
    fn node_count(&self) -> usize {
        self.nodes.len()
    }
    fn bounds(&self, i: usize) -> &Aabb {
        &self.nodes[i].bounds
    }
    fn view(&self, i: usize) -> NodeView {
        match self.nodes[i].kind {
            NodeKind::Inner { left, right } => {
                let mut c = [u32::MAX; MAX_WIDTH];
                c[0] = left;
                c[1] = right;
                NodeView::Inner(c, 2)
            }
            NodeKind::Leaf { first, count } => NodeView::Leaf(first, count),
        }
    }
    fn references(&self) -> &[Reference] {
        &self.refs
    }
    fn build_info(&self) -> &BuildInfo {
        &self.info
    }
    fn max_fan_out(&self) -> u32 {
        2
    }
}

/// The structural check of [`Bvh::validate_structure`] and `WideBvh::validate_structure`; on
/// success, the nodes in the order its depth-first walk visits them (so that [`validate_tree`]
/// reports the first violation of its further checks in the same order).
pub(crate) fn walk_structure<T: CheckedTree>(t: &T) -> Result<Vec<usize>, ValidationError> {
    use ValidationError::*;
    let n = t.node_count();
    if n == 0 {
        return Err(Empty);
    }
    let refs = t.references();
    let mut seen = vec![false; n];
    let mut ref_seen = vec![false; refs.len()];
    let mut stack = vec![0usize];
    let mut order = Vec::with_capacity(n);
    seen[0] = true;
    while let Some(i) = stack.pop() {
        order.push(i);
        let b = t.bounds(i);
        if !b.is_finite() || b.is_empty() {
            return Err(NonFiniteBounds { node: i });
        }
        match t.view(i) {
            NodeView::Inner(children, count) => {
                let width = t.max_fan_out();
                if count < 2 || count > width as usize {
                    return Err(FanOut { node: i, count, width });
                }
                for &c in &children[..count] {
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
            NodeView::Leaf(first, count) => {
                if count == 0 {
                    return Err(EmptyLeaf { node: i });
                }
                if first as u64 + count as u64 > refs.len() as u64 {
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
    let scene_triangles = t.build_info().scene_triangles;
    for (ri, r) in refs.iter().enumerate() {
        if r.tri >= scene_triangles {
            return Err(BadTriangleId { reference: ri, tri: r.tri });
        }
        if r.bounds.is_empty() || !r.bounds.is_finite() {
            return Err(RefBoundsBad { reference: ri });
        }
    }
    Ok(order)
}

/// Every check of [`Bvh::validate`] but the binary node count, with `leaf_limit` distinct
/// triangles per leaf; returns the number of leaves.
pub(crate) fn validate_tree<T: CheckedTree>(
    t: &T,
    scene: &Scene,
    leaf_limit: Option<u32>,
) -> Result<usize, ValidationError> {
    use ValidationError::*;
    if t.node_count() == 0 {
        return Err(Empty);
    }
    let info = t.build_info();
    if info.scene_hash != scene.hash() {
        return Err(SceneMismatch { tree: info.scene_hash.clone(), scene: scene.hash().to_string() });
    }
    if info.scene_triangles as usize != scene.triangle_count() {
        return Err(SceneTriangles { tree: info.scene_triangles, scene: scene.triangle_count() });
    }
    // The structure holds from here on: every child and leaf range is in range, every node
    // is reached once and every reference lies in exactly one leaf.
    let order = walk_structure(t)?;
    let all_refs = t.references();
    let mut leaves = 0usize;
    for i in order {
        let bounds = t.bounds(i);
        match t.view(i) {
            NodeView::Inner(children, count) => {
                for &c in &children[..count] {
                    if !bounds.contains_aabb(t.bounds(c as usize)) {
                        return Err(ChildOutsideParent { node: i, child: c });
                    }
                }
            }
            NodeView::Leaf(first, count) => {
                leaves += 1;
                let range = first as usize..(first + count) as usize;
                let refs = &all_refs[range.clone()];
                if let Some(max) = leaf_limit {
                    // The limit counts distinct triangles (as the SAH does): fragments of one
                    // split triangle in one leaf count once.
                    let size = if count > max {
                        let mut ids: Vec<u32> = refs.iter().map(|r| r.tri).collect();
                        ids.sort_unstable();
                        ids.dedup();
                        ids.len() as u32
                    } else {
                        count
                    };
                    if size > max {
                        return Err(LeafTooLarge { node: i, size, max });
                    }
                }
                for (r, reference) in refs.iter().enumerate() {
                    if !bounds.contains_aabb(&reference.bounds) {
                        return Err(RefOutsideLeaf { node: i, reference: range.start + r });
                    }
                }
            }
        }
    }
    let mut tri_times = vec![0u32; scene.triangle_count()];
    // triangle ids are below `info.scene_triangles`, which equals the scene's count
    for (ri, r) in all_refs.iter().enumerate() {
        if !scene.triangle_bounds(r.tri as usize).contains_aabb(&r.bounds) {
            return Err(RefOutsideTriangle { reference: ri, tri: r.tri });
        }
        tri_times[r.tri as usize] += 1;
    }
    for (tri, &times) in tri_times.iter().enumerate() {
        if times == 0 {
            return Err(TriangleMissing { tri });
        }
        if times > 1 && !info.splits_references {
            return Err(TriangleDuplicated { tri, times });
        }
    }
    Ok(leaves)
}

impl Bvh {
    /// Checks the invariants that need no scene: at least one node; from the root, every
    /// child index in range and every node reached exactly once (no cycles, no shared
    /// subtrees, no unreachable nodes); every node box finite and non-empty; leaves non-empty
    /// with their reference range inside the array; every reference in exactly one leaf, with
    /// a finite, non-empty box and a triangle id below `info.scene_triangles`. After this,
    /// walks from the root terminate and every index is safe to use.
    pub fn validate_structure(&self) -> Result<(), ValidationError> {
        walk_structure(self).map(|_| ())
    }

    /// Checks every invariant against `scene`; limits come from `self.info`
    /// (`max_leaf_size`, `splits_references`).
    ///
    /// Checks: the tree was built for this scene (content hash and triangle count); the
    /// structure ([`Bvh::validate_structure`]); child boxes inside the parent's; leaves within
    /// the leaf size limit (in distinct triangles) and containing their references' boxes;
    /// each reference box inside its triangle's box; every triangle referenced (exactly once
    /// unless the builder splits references); node count = 2·leaves − 1.
    pub fn validate(&self, scene: &Scene) -> Result<(), ValidationError> {
        let leaves = validate_tree(self, scene, self.info.max_leaf_size)?;
        let n = self.nodes.len();
        if n != 2 * leaves - 1 {
            return Err(ValidationError::NodeCount { nodes: n, leaves });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use crate::{Aabb, BuildInfo, Bvh, Node, Reference, Scene, ValidationError, Vec3};

    fn two_tris() -> Scene {
        let p = vec![
            Vec3::ZERO,
            Vec3::X,
            Vec3::Y,
            Vec3::new(5.0, 0.0, 0.0),
            Vec3::new(6.0, 0.0, 0.0),
            Vec3::new(5.0, 1.0, 0.0),
        ];
        Scene::new("t", "<test>", p, vec![[0, 1, 2], [3, 4, 5]]).unwrap()
    }

    fn good(scene: &Scene) -> Bvh {
        let r0 = Reference { tri: 0, bounds: scene.triangle_bounds(0) };
        let r1 = Reference { tri: 1, bounds: scene.triangle_bounds(1) };
        Bvh {
            nodes: vec![
                Node::inner(r0.bounds.union(&r1.bounds), 1, 2),
                Node::leaf(r0.bounds, 0, 1),
                Node::leaf(r1.bounds, 1, 1),
            ],
            refs: vec![r0, r1],
            info: BuildInfo::manual(scene),
        }
    }

    #[test]
    fn accepts_good_and_reports_each_break() {
        let s = two_tris();
        let b = good(&s);
        assert_eq!(b.validate(&s), Ok(()));

        let mut t = b.clone();
        t.nodes[0].bounds = Aabb::new(Vec3::ZERO, Vec3::ONE);
        assert!(matches!(t.validate(&s), Err(ValidationError::ChildOutsideParent { .. })));

        let mut t = b.clone();
        t.nodes[0] = Node::inner(t.nodes[0].bounds, 1, 1);
        assert!(matches!(t.validate(&s), Err(ValidationError::ReachedTwice { node: 1 })));

        let mut t = b.clone();
        t.nodes[2] = Node::leaf(t.nodes[2].bounds, 0, 1);
        t.nodes[2].bounds = t.nodes[0].bounds;
        assert!(matches!(t.validate(&s), Err(ValidationError::RefCoverage { .. })));

        let mut t = b.clone();
        t.refs[1].tri = 0;
        assert!(t.validate(&s).is_err());

        let mut t = b.clone();
        t.info.max_leaf_size = Some(1);
        t.nodes = vec![Node::leaf(t.nodes[0].bounds, 0, 2)];
        assert!(matches!(t.validate(&s), Err(ValidationError::LeafTooLarge { .. })));
        t.info.max_leaf_size = Some(2);
        assert_eq!(t.validate(&s), Ok(()));

        let mut t = b.clone();
        t.nodes.push(Node::leaf(t.nodes[1].bounds, 0, 1));
        assert!(matches!(t.validate(&s), Err(ValidationError::Unreachable { node: 3 })));

        let mut t = b.clone();
        t.info.scene_triangles = 3;
        assert!(matches!(t.validate(&s), Err(ValidationError::SceneTriangles { tree: 3, scene: 2 })));

        let mut t = b.clone();
        t.nodes[1] = Node::inner(t.nodes[1].bounds, 1, 2);
        assert!(matches!(t.validate_structure(), Err(ValidationError::ReachedTwice { node: 1 })));
        assert!(matches!(t.validate(&s), Err(ValidationError::ReachedTwice { node: 1 })));

        let mut t = b.clone();
        t.refs[0].bounds.max.x = 3.0;
        t.nodes[1].bounds.max.x = 3.0;
        assert!(matches!(t.validate(&s), Err(ValidationError::RefOutsideTriangle { .. })));
    }

    #[test]
    fn reorder_and_refit_keep_validity() {
        let s = two_tris();
        let mut b = good(&s);
        b.nodes.swap(0, 2);
        // fix indices after the swap: root now at 2 -> put it back through a manual relabel
        b.nodes.swap(0, 2);
        b.nodes[0].bounds = Aabb::new(Vec3::splat(-1.0), Vec3::splat(9.0));
        b.refit();
        assert_eq!(b.nodes[0].bounds, s.bounds());
        b.reorder_depth_first();
        assert_eq!(b.validate(&s), Ok(()));
        assert_eq!(b.bottom_up_order().last(), Some(&0));
        assert_eq!(b.max_depth(), 1);
    }
}
