//! The compact trace layout: the node format of Aila & Laine, *Understanding the Efficiency
//! of Ray Traversal on GPUs* (HPG 2009). Each inner node stores both children's boxes
//! (64 bytes, one cache line), so visiting a node is one load and two slab tests; a child is
//! an inner node index or a leaf, a range of the pre-gathered triangle array (40 bytes per
//! triangle, in leaf order, so a leaf is a contiguous run).
//!
//! Converted from the core [`Bvh`]: nodes in depth-first order from the root (siblings in
//! adjacent slots, the left subtree first), every reference becomes its triangle (a split
//! reference tests the whole triangle), and child boxes are the core node boxes unchanged, so
//! the counters measure the tree as built.
//!
//! Split references: a leaf holding several references to one triangle (SBVH, STreelet) gets
//! that triangle once, at its first reference, as production tracers do: testing it again
//! cannot change the hit. So a leaf costs what the metrics count (SAH and EPO take C_tri per
//! *distinct* triangle of a leaf, `bvhq_metrics::sah::distinct_triangles`), what the
//! builders' own SAH, their leaf-size limits and the SAH leaf collapse count, and the counted
//! kernels' triangle tests per leaf visit equal that count.

use crate::triangle::TraceTri;
use bvhq_core::{Aabb, Bvh, InputError, NodeKind, Scene};

/// Set in [`ChildRef::count`] for a leaf; the low bits are its triangle count.
pub const LEAF_BIT: u32 = 0x8000_0000;

/// A child: an inner node (`count == 0`, `index` into `nodes`) or a leaf
/// (`count == LEAF_BIT | n`, `index` = first triangle).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ChildRef {
    /// Index into [`TraceLayout::nodes`] (inner) or the first triangle of [`TraceLayout::tris`]
    /// (leaf).
    pub index: u32,
    /// 0 for an inner node, `LEAF_BIT | triangles` for a leaf.
    pub count: u32,
}

impl ChildRef {
    /// True for a leaf.
    #[inline(always)]
    pub fn is_leaf(&self) -> bool {
        self.count & LEAF_BIT != 0
    }
    /// A leaf's triangle count (0 for an inner node).
    #[inline(always)]
    pub fn leaf_len(&self) -> u32 {
        self.count & !LEAF_BIT
    }
}

/// One inner node, 64 bytes: `planes[axis][side][child]` (side 0 = min, 1 = max) and the two
/// children.
#[derive(Clone, Copy, Debug, PartialEq)]
#[repr(C, align(64))]
pub struct TraceNode {
    /// The two child boxes as slab planes: `planes[axis][side][child]`.
    pub planes: [[[f32; 2]; 2]; 3],
    /// [`ChildRef::index`] of each child.
    pub child: [u32; 2],
    /// [`ChildRef::count`] of each child.
    pub count: [u32; 2],
}

impl TraceNode {
    /// Child `c` (0 or 1) as a [`ChildRef`].
    #[inline(always)]
    pub fn child_ref(&self, c: usize) -> ChildRef {
        ChildRef { index: self.child[c], count: self.count[c] }
    }
    /// The box of child `c` (0 or 1).
    pub fn child_bounds(&self, c: usize) -> Aabb {
        let p = &self.planes;
        Aabb::new(
            glam::Vec3::new(p[0][0][c], p[1][0][c], p[2][0][c]),
            glam::Vec3::new(p[0][1][c], p[1][1][c], p[2][1][c]),
        )
    }
}

/// A tree ready to trace.
#[derive(Clone, Debug)]
pub struct TraceLayout {
    /// Inner nodes in depth-first order, the root's first.
    pub nodes: Vec<TraceNode>,
    /// Triangles in leaf order (each leaf a contiguous run, each distinct triangle once per leaf).
    pub tris: Vec<TraceTri>,
    /// The root: inner node 0, or a leaf when the whole tree is one leaf.
    pub root: ChildRef,
    /// The root's box (the tree's bounds).
    pub root_bounds: Aabb,
    /// The deepest leaf's depth (root = 0): a traversal stack of `max_depth + 1` never overflows.
    pub max_depth: u32,
    /// Content hash of the scene the tree was built for.
    pub scene_hash: String,
    /// Name of the builder, for reports.
    pub builder: String,
}

impl TraceLayout {
    /// Converts a core tree. Fails (naming the node) when the tree is not a tree (a node
    /// reached twice), an index is out of range, or a reference names a triangle the scene
    /// lacks, so that a corrupt tree file never gives a measurement.
    #[allow(clippy::needless_range_loop)]
    pub fn from_bvh(bvh: &Bvh, scene: &Scene) -> Result<TraceLayout, InputError> {
        let src = format!("tree ({})", bvh.info.builder);
        if bvh.nodes.is_empty() {
            return Err(InputError::new(&src, "tree has no nodes"));
        }
        if bvh.info.scene_hash != scene.hash() {
            return Err(InputError::new(
                &src,
                format!("built for scene hash {}, but the scene has hash {}", bvh.info.scene_hash, scene.hash()),
            ));
        }
        let n = bvh.nodes.len();
        let ntri = scene.triangle_count();
        let mut seen = vec![false; n];
        let mut nodes: Vec<TraceNode> = Vec::with_capacity(bvh.inner_count());
        let mut tris: Vec<TraceTri> = Vec::with_capacity(bvh.refs.len());
        let mut max_depth = 0u32;

        // last_leaf[t]: the last leaf that took triangle t (linear in the leaf size, whatever it is)
        let mut last_leaf = vec![u32::MAX; ntri];
        let mut gather = |leaf: usize, tris: &mut Vec<TraceTri>| -> Result<ChildRef, InputError> {
            let node = &bvh.nodes[leaf];
            let range = node.ref_range().expect("leaf");
            if range.end > bvh.refs.len() {
                return Err(InputError::at(&src, format!("node {leaf}"), "reference range out of range"));
            }
            let first = tris.len() as u32;
            for r in &bvh.refs[range] {
                if r.tri as usize >= ntri {
                    return Err(InputError::at(
                        &src,
                        format!("node {leaf}"),
                        format!("reference to triangle {} but the scene has {ntri}", r.tri),
                    ));
                }
                if std::mem::replace(&mut last_leaf[r.tri as usize], leaf as u32) == leaf as u32 {
                    continue; // the triangle is already in this leaf
                }
                let [a, b, c] = scene.triangle(r.tri as usize);
                tris.push(TraceTri { v: [a.to_array(), b.to_array(), c.to_array()], id: r.tri });
            }
            let count = tris.len() as u32 - first;
            if count >= LEAF_BIT {
                return Err(InputError::at(&src, format!("node {leaf}"), "leaf too large"));
            }
            Ok(ChildRef { index: first, count: LEAF_BIT | count })
        };

        seen[0] = true;
        let root = if bvh.nodes[0].is_leaf() {
            gather(0, &mut tris)?
        } else {
            // Depth-first: (core node, its new index, depth); the new node's children are
            // patched when they are created.
            nodes.push(placeholder());
            let mut stack: Vec<(usize, usize, u32)> = vec![(0, 0, 0)];
            while let Some((core, new, depth)) = stack.pop() {
                let NodeKind::Inner { left, right } = bvh.nodes[core].kind else { unreachable!() };
                let mut planes = [[[0.0f32; 2]; 2]; 3];
                let mut child = [0u32; 2];
                let mut count = [0u32; 2];
                let mut inner_children = Vec::new();
                for (c, &k) in [left, right].iter().enumerate() {
                    let k = k as usize;
                    if k >= n || seen[k] {
                        return Err(InputError::at(
                            &src,
                            format!("node {core}"),
                            format!("child {k} is out of range or reached twice: not a tree"),
                        ));
                    }
                    seen[k] = true;
                    let b = bvh.nodes[k].bounds;
                    for a in 0..3 {
                        planes[a][0][c] = b.min[a];
                        planes[a][1][c] = b.max[a];
                    }
                    max_depth = max_depth.max(depth + 1);
                    if bvh.nodes[k].is_leaf() {
                        let r = gather(k, &mut tris)?;
                        child[c] = r.index;
                        count[c] = r.count;
                    } else {
                        inner_children.push((c, k));
                    }
                }
                // Inner children get adjacent slots; the left subtree is laid out first.
                let mut slots = Vec::new();
                for &(c, k) in &inner_children {
                    let idx = nodes.len();
                    nodes.push(placeholder());
                    child[c] = idx as u32;
                    slots.push((k, idx));
                }
                nodes[new] = TraceNode { planes, child, count };
                for &(k, idx) in slots.iter().rev() {
                    stack.push((k, idx, depth + 1));
                }
            }
            ChildRef { index: 0, count: 0 }
        };
        Ok(TraceLayout {
            nodes,
            tris,
            root,
            root_bounds: bvh.nodes[0].bounds,
            max_depth,
            scene_hash: scene.hash().to_string(),
            builder: bvh.info.builder.clone(),
        })
    }

    /// Bytes used by nodes and triangles.
    pub fn memory_bytes(&self) -> usize {
        self.nodes.len() * std::mem::size_of::<TraceNode>() + self.tris.len() * std::mem::size_of::<TraceTri>()
    }

    /// Stack entries a traversal needs.
    pub fn stack_size(&self) -> usize {
        self.max_depth as usize + 2
    }
}

fn placeholder() -> TraceNode {
    TraceNode { planes: [[[0.0; 2]; 2]; 3], child: [0; 2], count: [0; 2] }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bvhq_core::{BuildInfo, Node, Reference};

    #[test]
    fn node_is_one_cache_line_and_triangles_are_40_bytes() {
        assert_eq!(std::mem::size_of::<TraceNode>(), 64);
        assert_eq!(std::mem::align_of::<TraceNode>(), 64);
        assert_eq!(std::mem::size_of::<TraceTri>(), 40);
    }

    #[test]
    fn rejects_cycles_and_bad_triangles() {
        let scene = bvhq_core::testing::random_soup(4, 0.1, 1);
        let r = |t: u32| Reference { tri: t, bounds: scene.triangle_bounds(t as usize) };
        let b = scene.bounds();
        let mut bvh = Bvh {
            nodes: vec![Node::inner(b, 1, 2), Node::leaf(b, 0, 2), Node::leaf(b, 2, 2)],
            refs: vec![r(0), r(1), r(2), r(3)],
            info: BuildInfo::manual(&scene),
        };
        let l = TraceLayout::from_bvh(&bvh, &scene).unwrap();
        assert_eq!(l.nodes.len(), 1);
        assert_eq!(l.tris.len(), 4);
        assert_eq!(l.max_depth, 1);
        bvh.nodes[0] = Node::inner(b, 1, 1);
        assert!(TraceLayout::from_bvh(&bvh, &scene).is_err());
        bvh.nodes[0] = Node::inner(b, 1, 2);
        bvh.refs[3].tri = 99;
        assert!(TraceLayout::from_bvh(&bvh, &scene).is_err());
    }
}
