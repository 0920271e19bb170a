//! The wide trace layout: a [`WideBvh`] (4 or 8 children per node, as Embree's BVH4/BVH8)
//! converted into the form the wide kernels ([`crate::wide_kernel`]) read.
//!
//! - **Nodes** hold their children's boxes as structure of arrays: six rows of `W` lanes
//!   (min x, min y, min z, max x, max y, max z), so one load per row gives one slab plane of
//!   all `W` children, followed by the children's indices and counts (as [`ChildRef`]: an
//!   inner node index, or a leaf's first triangle block and its triangle count with
//!   [`LEAF_BIT`]); child boxes are the wide tree's boxes unchanged. A node of width 8 is 256 bytes (four cache lines), of width 4 128 bytes.
//!   Unused lanes have the empty box (min +∞, max −∞), which no ray enters: every slab
//!   distance of such a lane is ±∞ (never NaN, because ∞ − org is ∞ for a finite origin), so
//!   its entry distance is +∞ and its exit −∞. Width-2 trees use the width-4 nodes.
//! - **Children are stored in the collapse's order**; the kernels order the hit children by
//!   their entry distance at run time, as Embree does for its BVH8. A precomputed per-octant
//!   order would save the sort but not the box tests, and the number of hit children is small
//!   (1 or 2 on most visits: no sort at all), so the sort costs a few compares per visit.
//! - **Leaves** hold their distinct triangles once (a leaf holding several references to one
//!   triangle, as splitting builders make, tests it once, as the binary [`crate::layout`]),
//!   pre-gathered in blocks of [`TRI_BLOCK`] triangles as structure of arrays
//!   (`v[corner][axis][lane]`), so the four-lane watertight test loads each coordinate row
//!   with one aligned load instead of gathering and transposing. The last block of a leaf is
//!   padded with copies of its last triangle; the kernels test only the leaf's count.
//! - Nodes are in depth-first order from the root (node 0), the children of a node in
//!   adjacent slots.
//!
//! The conversion checks the tree (every index in range, every node reached once, every
//! triangle in the scene), so that the kernels may read nodes and blocks without bounds
//! checks: the arrays are private, and every index in them was made by [`WideLayout::from_wide`].

use crate::layout::{ChildRef, LEAF_BIT};
use crate::triangle::TraceTri;
use bvhq_core::{Aabb, InputError, Scene, WideBvh, WideKind};

/// The child index of an unused lane (no node or block has this index).
pub const UNUSED: u32 = u32::MAX;

/// Triangles per leaf block (one SSE register per coordinate row).
pub const TRI_BLOCK: usize = 4;

/// One wide node: the boxes of its `W` children as six rows of `W` lanes (`planes[row][child]`,
/// rows min x, min y, min z, max x, max y, max z), and the children (`child[c]`, `count[c]` as
/// in [`ChildRef`]; unused lanes have the empty box and child [`UNUSED`]).
#[derive(Clone, Copy, Debug, PartialEq)]
#[repr(C, align(64))]
pub struct WideTraceNode<const W: usize> {
    /// `planes[row][child]`: rows 0–2 the minimum x, y, z of each child's box, rows 3–5 the
    /// maximum.
    pub planes: [[f32; W]; 6],
    /// Per child: an inner node index, or a leaf's first triangle block.
    pub child: [u32; W],
    /// Per child: 0 for an inner node, `LEAF_BIT | triangles` for a leaf.
    pub count: [u32; W],
}

impl<const W: usize> WideTraceNode<W> {
    /// A node with every lane unused.
    fn empty() -> Self {
        let mut planes = [[f32::INFINITY; W]; 6];
        for row in &mut planes[3..] {
            *row = [f32::NEG_INFINITY; W];
        }
        WideTraceNode { planes, child: [UNUSED; W], count: [0; W] }
    }

    /// Child `c` as a [`ChildRef`].
    #[inline(always)]
    pub fn child_ref(&self, c: usize) -> ChildRef {
        ChildRef { index: self.child[c], count: self.count[c] }
    }

    /// The box of child `c` (empty for an unused lane).
    pub fn child_bounds(&self, c: usize) -> Aabb {
        let p = &self.planes;
        Aabb::new(glam::Vec3::new(p[0][c], p[1][c], p[2][c]), glam::Vec3::new(p[3][c], p[4][c], p[5][c]))
    }

    /// The number of used lanes (children).
    pub fn child_count(&self) -> usize {
        self.child.iter().filter(|&&c| c != UNUSED).count()
    }
}

/// [`TRI_BLOCK`] triangles as structure of arrays: `v[corner][axis][lane]` and the scene
/// triangle ids (160 bytes).
#[derive(Clone, Copy, Debug, PartialEq)]
#[repr(C, align(16))]
pub struct TriBlock {
    /// `v[corner][axis][lane]`.
    pub v: [[[f32; TRI_BLOCK]; 3]; 3],
    /// Scene triangle id per lane.
    pub id: [u32; TRI_BLOCK],
}

impl TriBlock {
    /// Lane `l` as a [`TraceTri`].
    #[inline(always)]
    pub fn tri(&self, l: usize) -> TraceTri {
        let v = &self.v;
        TraceTri { v: [0, 1, 2].map(|c| [v[c][0][l], v[c][1][l], v[c][2][l]]), id: self.id[l] }
    }
}

/// `v` copied into memory the kernel is asked to back with transparent huge pages (Linux
/// `madvise(MADV_HUGEPAGE)` before the copy first touches it; elsewhere, or where the kernel
/// declines, `v` as it is). The kernels read nodes and blocks at random places of arrays of
/// many megabytes, so with 4 KB pages most reads also miss the TLB; Embree backs its trees
/// with huge pages too. No effect on results.
fn on_huge_pages<T: Copy>(v: Vec<T>) -> Vec<T> {
    const HUGE: usize = 2 << 20;
    let bytes = std::mem::size_of_val(&v[..]);
    if !cfg!(target_os = "linux") || bytes < 2 * HUGE {
        return v;
    }
    let mut out: Vec<T> = Vec::with_capacity(v.len());
    #[cfg(target_os = "linux")]
    {
        // the whole 2 MB extents inside the new buffer, not yet touched
        let start = (out.as_ptr() as usize).next_multiple_of(HUGE);
        let end = (out.as_ptr() as usize + bytes) / HUGE * HUGE;
        if end > start {
            // SAFETY: the range lies inside `out`'s allocation; the advice changes how the
            // kernel backs the pages, never their contents.
            unsafe { libc::madvise(start as *mut libc::c_void, end - start, libc::MADV_HUGEPAGE) };
        }
    }
    out.extend_from_slice(&v);
    out
}

/// The nodes of a wide layout, by lane count.
#[derive(Clone, Debug)]
pub enum WideNodes {
    /// Width 2 and 4 trees.
    W4(Vec<WideTraceNode<4>>),
    /// Width 8 trees.
    W8(Vec<WideTraceNode<8>>),
}

/// A wide tree ready to trace (see the module notes).
#[derive(Clone, Debug)]
pub struct WideLayout {
    /// The tree's width (2, 4 or 8).
    pub width: u32,
    nodes: WideNodes,
    blocks: Vec<TriBlock>,
    /// The root: inner node 0, or a leaf when the whole tree is one leaf.
    pub root: ChildRef,
    /// The root's box.
    pub root_bounds: Aabb,
    /// The deepest leaf's depth (root = 0).
    pub max_depth: u32,
    /// Distinct triangles over all leaves (the sum of the leaves' counts).
    pub tri_count: usize,
    /// Wide nodes that are inner nodes.
    pub inner_count: usize,
    /// The scene the tree was built for.
    pub scene_hash: String,
    /// Name of the binary tree's builder, for reports.
    pub builder: String,
    /// The collapse's record (`{"collapse": NAME, ...}`), for reports.
    pub collapse: serde_json::Value,
}

impl WideLayout {
    /// Converts a wide tree. Fails (naming the node) when the width is not 2, 4 or 8, the tree
    /// was built for another scene, a node has more children than the width or none, a child
    /// index is out of range or reached twice (not a tree), a leaf's references lie outside
    /// the reference array, or a reference names a triangle the scene lacks.
    pub fn from_wide(wide: &WideBvh, scene: &Scene) -> Result<WideLayout, InputError> {
        let src = format!("wide tree ({}, width {})", wide.info.builder, wide.width);
        if !bvhq_core::wide::WIDTHS.contains(&wide.width) {
            return Err(InputError::new(&src, format!("width {} is not one of 2, 4, 8", wide.width)));
        }
        if wide.nodes.is_empty() {
            return Err(InputError::new(&src, "tree has no nodes"));
        }
        if wide.info.scene_hash != scene.hash() {
            return Err(InputError::new(
                &src,
                format!("built for scene hash {}, but the scene has hash {}", wide.info.scene_hash, scene.hash()),
            ));
        }
        let mut b = Builder {
            wide,
            scene,
            src: &src,
            seen: vec![false; wide.nodes.len()],
            last_leaf: vec![u32::MAX; scene.triangle_count()],
            blocks: Vec::new(),
            tri_count: 0,
            max_depth: 0,
        };
        let (nodes, root) = if wide.width == 8 {
            let (n, r) = b.convert::<8>()?;
            (WideNodes::W8(on_huge_pages(n)), r)
        } else {
            let (n, r) = b.convert::<4>()?;
            (WideNodes::W4(on_huge_pages(n)), r)
        };
        let inner_count = match &nodes {
            WideNodes::W4(n) => n.len(),
            WideNodes::W8(n) => n.len(),
        };
        Ok(WideLayout {
            width: wide.width,
            nodes,
            blocks: on_huge_pages(b.blocks),
            root,
            root_bounds: wide.nodes[0].bounds,
            max_depth: b.max_depth,
            tri_count: b.tri_count,
            inner_count,
            scene_hash: scene.hash().to_string(),
            builder: wide.info.builder.clone(),
            collapse: wide.collapse.clone(),
        })
    }

    /// The nodes.
    pub fn nodes(&self) -> &WideNodes {
        &self.nodes
    }

    /// The triangle blocks; leaf `r` holds blocks `r.index .. r.index + ⌈r.leaf_len() / 4⌉`.
    pub fn blocks(&self) -> &[TriBlock] {
        &self.blocks
    }

    /// The triangles of a leaf, in test order.
    pub fn leaf_tris(&self, leaf: ChildRef) -> Vec<TraceTri> {
        let n = leaf.leaf_len() as usize;
        (0..n).map(|i| self.blocks[leaf.index as usize + i / TRI_BLOCK].tri(i % TRI_BLOCK)).collect()
    }

    /// Stack entries a traversal needs: at most `W − 1` pending siblings per level of the
    /// current path, plus the `W` pushed at the deepest node before one is popped.
    pub fn stack_size(&self) -> usize {
        let lanes = match self.nodes {
            WideNodes::W4(_) => 4,
            WideNodes::W8(_) => 8,
        };
        (lanes - 1) * self.max_depth as usize + 2
    }

    /// Bytes used by nodes and triangle blocks.
    pub fn memory_bytes(&self) -> usize {
        let nodes = match &self.nodes {
            WideNodes::W4(n) => std::mem::size_of_val(&n[..]),
            WideNodes::W8(n) => std::mem::size_of_val(&n[..]),
        };
        nodes + std::mem::size_of_val(&self.blocks[..])
    }
}

/// The conversion's state.
struct Builder<'a> {
    wide: &'a WideBvh,
    scene: &'a Scene,
    src: &'a str,
    seen: Vec<bool>,
    /// `last_leaf[t]`: the last leaf that took triangle t (dedupes a leaf's references).
    last_leaf: Vec<u32>,
    blocks: Vec<TriBlock>,
    tri_count: usize,
    max_depth: u32,
}

impl Builder<'_> {
    /// Packs leaf `leaf`'s distinct triangles into blocks; its [`ChildRef`].
    fn leaf(&mut self, leaf: usize, first: u32, count: u32) -> Result<ChildRef, InputError> {
        let (start, end) = (first as usize, first as usize + count as usize);
        if end > self.wide.refs.len() {
            return Err(InputError::at(self.src, format!("node {leaf}"), "reference range out of range"));
        }
        let ntri = self.scene.triangle_count();
        let mut tris: Vec<TraceTri> = Vec::new();
        for r in &self.wide.refs[start..end] {
            if r.tri as usize >= ntri {
                return Err(InputError::at(
                    self.src,
                    format!("node {leaf}"),
                    format!("reference to triangle {} but the scene has {ntri}", r.tri),
                ));
            }
            if std::mem::replace(&mut self.last_leaf[r.tri as usize], leaf as u32) == leaf as u32 {
                continue; // already in this leaf
            }
            let [a, b, c] = self.scene.triangle(r.tri as usize);
            tris.push(TraceTri { v: [a.to_array(), b.to_array(), c.to_array()], id: r.tri });
        }
        if tris.len() as u64 >= LEAF_BIT as u64 || self.blocks.len() + tris.len() / TRI_BLOCK + 1 >= u32::MAX as usize {
            return Err(InputError::at(self.src, format!("node {leaf}"), "leaf too large"));
        }
        let index = self.blocks.len() as u32;
        for chunk in tris.chunks(TRI_BLOCK) {
            let mut blk = TriBlock { v: [[[0.0; TRI_BLOCK]; 3]; 3], id: [0; TRI_BLOCK] };
            for l in 0..TRI_BLOCK {
                let t = &chunk[l.min(chunk.len() - 1)];
                for c in 0..3 {
                    for a in 0..3 {
                        blk.v[c][a][l] = t.v[c][a];
                    }
                }
                blk.id[l] = t.id;
            }
            self.blocks.push(blk);
        }
        self.tri_count += tris.len();
        Ok(ChildRef { index, count: LEAF_BIT | tris.len() as u32 })
    }

    /// Depth-first conversion into nodes of `W` lanes.
    fn convert<const W: usize>(&mut self) -> Result<(Vec<WideTraceNode<W>>, ChildRef), InputError> {
        let wide = self.wide;
        let n = wide.nodes.len();
        self.seen[0] = true;
        if let WideKind::Leaf { first, count } = wide.nodes[0].kind {
            let root = self.leaf(0, first, count)?;
            return Ok((Vec::new(), root));
        }
        let mut nodes: Vec<WideTraceNode<W>> = vec![WideTraceNode::empty()];
        // (core node, its new index, depth)
        let mut stack: Vec<(usize, usize, u32)> = vec![(0, 0, 0)];
        while let Some((core, new, depth)) = stack.pop() {
            let children = wide.nodes[core].children();
            if children.is_empty() || children.len() > wide.width as usize {
                return Err(InputError::at(
                    self.src,
                    format!("node {core}"),
                    format!("{} children; a node of this tree has 1 to {}", children.len(), wide.width),
                ));
            }
            let mut node = WideTraceNode::<W>::empty();
            let mut inner = Vec::new();
            for (c, &k) in children.iter().enumerate() {
                let k = k as usize;
                if k >= n || self.seen[k] {
                    return Err(InputError::at(
                        self.src,
                        format!("node {core}"),
                        format!("child {k} is out of range or reached twice: not a tree"),
                    ));
                }
                self.seen[k] = true;
                let b = wide.nodes[k].bounds;
                for a in 0..3 {
                    node.planes[a][c] = b.min[a];
                    node.planes[a + 3][c] = b.max[a];
                }
                self.max_depth = self.max_depth.max(depth + 1);
                match wide.nodes[k].kind {
                    WideKind::Leaf { first, count } => {
                        let r = self.leaf(k, first, count)?;
                        node.child[c] = r.index;
                        node.count[c] = r.count;
                    }
                    WideKind::Inner { .. } => inner.push((c, k)),
                }
            }
            let mut slots = Vec::with_capacity(inner.len());
            for &(c, k) in &inner {
                let idx = nodes.len();
                nodes.push(WideTraceNode::empty());
                node.child[c] = idx as u32;
                slots.push((k, idx));
            }
            nodes[new] = node;
            for &(k, idx) in slots.iter().rev() {
                stack.push((k, idx, depth + 1));
            }
        }
        Ok((nodes, ChildRef { index: 0, count: 0 }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bvhq_core::{BuildInfo, Reference, WideNode};

    #[test]
    fn node_and_block_sizes() {
        assert_eq!(std::mem::size_of::<WideTraceNode<8>>(), 256);
        assert_eq!(std::mem::size_of::<WideTraceNode<4>>(), 128);
        assert_eq!(std::mem::size_of::<TriBlock>(), 160);
    }

    #[test]
    fn converts_and_rejects_bad_trees() {
        let scene = bvhq_core::testing::random_soup(6, 0.1, 1);
        let r = |t: u32| Reference { tri: t, bounds: scene.triangle_bounds(t as usize) };
        let b = scene.bounds();
        let mut wide = WideBvh {
            width: 4,
            nodes: vec![
                WideNode::inner(b, &[1, 2, 3]),
                WideNode::leaf(b, 0, 2),
                WideNode::leaf(b, 2, 3),
                WideNode::leaf(b, 5, 2),
            ],
            // leaf 3 holds triangle 5 twice: it is stored once
            refs: vec![r(0), r(1), r(2), r(3), r(4), r(5), r(5)],
            info: BuildInfo::manual(&scene),
            collapse: serde_json::json!({"collapse": "manual"}),
        };
        let l = WideLayout::from_wide(&wide, &scene).unwrap();
        assert_eq!(l.tri_count, 6);
        assert_eq!(l.inner_count, 1);
        assert_eq!(l.blocks().len(), 3);
        assert_eq!(l.max_depth, 1);
        let WideNodes::W4(nodes) = l.nodes() else { panic!("width 4 has 4 lanes") };
        assert_eq!(nodes[0].child_count(), 3);
        let leaf = nodes[0].child_ref(1);
        assert_eq!(l.leaf_tris(leaf).iter().map(|t| t.id).collect::<Vec<_>>(), vec![2, 3, 4]);
        assert_eq!(l.leaf_tris(nodes[0].child_ref(2)).len(), 1);
        // the unused lane is the empty box
        assert!(nodes[0].child_bounds(3).is_empty());

        wide.nodes[0] = WideNode::inner(b, &[1, 2, 2]);
        assert!(WideLayout::from_wide(&wide, &scene).unwrap_err().to_string().contains("node 0"));
        wide.nodes[0] = WideNode::inner(b, &[1, 2, 9]);
        assert!(WideLayout::from_wide(&wide, &scene).is_err());
        wide.nodes[0] = WideNode::inner(b, &[1, 2, 3]);
        wide.refs[6].tri = 99;
        assert!(WideLayout::from_wide(&wide, &scene).unwrap_err().to_string().contains("triangle 99"));
        wide.refs[6].tri = 5;
        wide.nodes[3] = WideNode::leaf(b, 5, 9);
        assert!(WideLayout::from_wide(&wide, &scene).unwrap_err().to_string().contains("out of range"));
        wide.nodes[3] = WideNode::leaf(b, 5, 2);
        wide.width = 3;
        assert!(WideLayout::from_wide(&wide, &scene).is_err());
        wide.width = 2;
        assert!(WideLayout::from_wide(&wide, &scene).unwrap_err().to_string().contains("3 children"));
    }

    /// The copy onto huge pages keeps every element, in order, for arrays above and below its
    /// size threshold.
    #[test]
    fn huge_page_copy_keeps_the_contents() {
        for n in [0usize, 3, 1 << 20, (5 << 20) + 7] {
            let v: Vec<u32> = (0..n as u32).map(|i| i.wrapping_mul(2_654_435_761)).collect();
            assert_eq!(on_huge_pages(v.clone()), v, "{n} elements");
        }
    }
}
