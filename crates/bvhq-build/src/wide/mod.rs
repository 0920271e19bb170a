//! Collapsing a binary BVH into a wide one (4 or 8 children per inner node; 2 gives a binary
//! tree back), the trees that production tracers traverse (Embree's BVH4/BVH8; the compressed
//! wide BVH of Ylitie, Karras & Laine, "Efficient Incoherent Ray Traversal on GPUs Through
//! Compressed Wide BVHs", HPG 2017).
//!
//! Two collapses, both deterministic and recorded in [`WideBvh::collapse`] as a JSON object
//! with every parameter that changes the result:
//!
//! - [`greedy`] (Embree's): a wide node starts from a binary inner node's two children and
//!   repeatedly opens the child with the largest surface area (replacing it by its two
//!   children) until it has `width` children or only binary leaves remain. Wide leaves are the
//!   binary leaves, unchanged.
//! - [`dp`] (Ylitie et al. 2017, §3.1): the SAH-optimal collapse by dynamic programming over
//!   the binary nodes and the number of subtree roots i ≤ width; a wide leaf may merge binary
//!   leaves up to `max_leaf` distinct triangles.
//!
//! Every wide node keeps the box of the binary node it comes from, and a wide leaf is the
//! reference range of a binary subtree: the collapse works on a depth-first copy of the binary
//! tree ([`Bvh::reorder_depth_first`]), whose subtrees are contiguous reference ranges, so any
//! builder's tree collapses, splitting ones (sbvh, streelet) included. The binary tree's
//! [`BuildInfo`](bvhq_core::BuildInfo) travels with the wide tree.
//!
//! The recorded `leaf_limit` is the largest wide leaf (in distinct triangles) the collapse may
//! produce: the largest binary leaf, or `max_leaf` when the DP merges leaves up to more.
//! [`WideBvh::validate`] checks it.

mod dp;
mod greedy;

pub use dp::dp;
pub use greedy::greedy;

use crate::params::invalid;
use crate::BuildError;
use bvhq_core::wide::{MAX_WIDTH, WIDTHS};
use bvhq_core::{Aabb, Bvh, NodeKind, WideBvh, WideNode};
use serde::{Deserialize, Serialize};

/// Which collapse makes the wide tree.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CollapseKind {
    /// Embree's greedy collapse: open the largest child until the node is full.
    Greedy,
    /// The SAH-optimal dynamic programme of Ylitie, Karras & Laine 2017.
    Dp,
}

impl CollapseKind {
    /// The name on the command line and in results (`greedy`, `dp`).
    pub fn name(self) -> &'static str {
        match self {
            CollapseKind::Greedy => "greedy",
            CollapseKind::Dp => "dp",
        }
    }
}

impl std::str::FromStr for CollapseKind {
    type Err = BuildError;
    fn from_str(s: &str) -> Result<Self, BuildError> {
        match s {
            "greedy" => Ok(CollapseKind::Greedy),
            "dp" => Ok(CollapseKind::Dp),
            _ => Err(invalid("collapse", "collapse", s, "must be 'dp' or 'greedy'")),
        }
    }
}

/// Default wide leaf limit of the DP collapse, in distinct triangles: the compressed wide BVH
/// of Ylitie et al. 2017 stores at most 3 triangles per leaf.
pub const DEFAULT_MAX_LEAF: u32 = 3;

/// Largest `max_leaf` accepted.
pub const MAX_LEAF_LIMIT: u32 = 64;

/// Every parameter of a collapse. `max_leaf`, `c_inn` and `c_tri` are used by the DP only
/// (the greedy collapse keeps the binary leaves and needs no cost model).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CollapseParams {
    /// The collapse.
    pub kind: CollapseKind,
    /// The largest fan-out (2, 4 or 8).
    pub width: u32,
    /// DP: the most distinct triangles in a wide leaf made by merging binary leaves (a binary
    /// leaf is kept whatever its size).
    pub max_leaf: u32,
    /// DP: cost of one wide-node visit (all its children's boxes tested), the wide SAH's
    /// C_inn; default the paper's 1.2, so a 2-wide tree costs what the binary SAH says.
    pub c_inn: f64,
    /// DP: cost of one triangle test; default the paper's 1.0.
    pub c_tri: f64,
}

impl CollapseParams {
    /// The defaults for a collapse and a width: `max_leaf` = [`DEFAULT_MAX_LEAF`], the SAH
    /// constants of Aila, Karras & Laine 2013 (C_inn = 1.2, C_tri = 1.0).
    pub fn new(kind: CollapseKind, width: u32) -> CollapseParams {
        CollapseParams { kind, width, max_leaf: DEFAULT_MAX_LEAF, c_inn: bvhq_core::C_INN, c_tri: bvhq_core::C_TRI }
    }

    /// Range checks, naming the parameter: width in {2, 4, 8}, `max_leaf` in
    /// 1..=[`MAX_LEAF_LIMIT`], costs in (0, 1e6].
    pub fn check(&self) -> Result<(), BuildError> {
        if !WIDTHS.contains(&self.width) {
            return Err(invalid("collapse", "width", self.width, "must be 2, 4 or 8"));
        }
        if !(1..=MAX_LEAF_LIMIT).contains(&self.max_leaf) {
            return Err(invalid("collapse", "max_leaf", self.max_leaf, format!("must be in 1..={MAX_LEAF_LIMIT}")));
        }
        for (name, c) in [("c_inn", self.c_inn), ("c_tri", self.c_tri)] {
            if !(c > 0.0 && c <= 1e6) {
                return Err(invalid("collapse", name, c, "must be a cost in (0, 1e6]"));
            }
        }
        Ok(())
    }
}

/// Collapses `bvh` as `params` say (checked first). A binary tree whose indices are not
/// sound (a child index out of range, a node reached twice from the root, a leaf range past
/// the reference array or empty; [`Bvh::validate_structure`] rejects all of them) is an error.
pub fn collapse(bvh: &Bvh, params: &CollapseParams) -> Result<WideBvh, BuildError> {
    params.check()?;
    match params.kind {
        CollapseKind::Greedy => greedy(bvh, params.width),
        CollapseKind::Dp => dp(bvh, params),
    }
}

/// The binary tree in depth-first order with, per node, its subtree's reference range and the
/// distinct triangles of its leaves; shared by both collapses.
pub(crate) struct Prepared {
    pub bvh: Bvh,
    /// First reference of each node's subtree.
    pub first: Vec<u32>,
    /// References in each node's subtree.
    pub count: Vec<u32>,
    /// The largest binary leaf, in distinct triangles.
    pub largest_leaf: u32,
}

impl Prepared {
    /// The depth-first copy of `bvh` (as [`Bvh::reorder_depth_first`] makes it, in the same
    /// walk that checks what the collapse relies on: child indices in range, no node reached
    /// twice, leaf ranges inside the reference array; an error otherwise).
    pub fn of(bvh: &Bvh) -> Result<Prepared, BuildError> {
        let bad = |what: String| BuildError::Other(format!("collapse: the binary tree is invalid: {what}"));
        let n_old = bvh.nodes.len();
        if n_old == 0 {
            return Err(bad("it has no nodes".into()));
        }
        let mut seen = vec![false; n_old];
        let mut nodes: Vec<bvhq_core::Node> = Vec::with_capacity(n_old);
        let mut refs = Vec::with_capacity(bvh.refs.len());
        // (old index, (new parent, is right child))
        let mut stack: Vec<(u32, Option<(usize, bool)>)> = vec![(0, None)];
        seen[0] = true;
        while let Some((old, patch)) = stack.pop() {
            let here = nodes.len() as u32;
            if let Some((p, is_right)) = patch {
                if let NodeKind::Inner { left, right } = &mut nodes[p].kind {
                    *(if is_right { right } else { left }) = here;
                }
            }
            let node = &bvh.nodes[old as usize];
            match node.kind {
                NodeKind::Inner { left, right } => {
                    for c in [left, right] {
                        if c as usize >= n_old {
                            return Err(bad(format!("node {old}: child index {c} out of range")));
                        }
                        if std::mem::replace(&mut seen[c as usize], true) {
                            return Err(bad(format!("node {c} is reached more than once from the root")));
                        }
                    }
                    nodes.push(bvhq_core::Node::inner(node.bounds, u32::MAX, u32::MAX));
                    stack.push((right, Some((here as usize, true))));
                    stack.push((left, Some((here as usize, false))));
                }
                NodeKind::Leaf { first, count } => {
                    if count == 0 || first as u64 + count as u64 > bvh.refs.len() as u64 {
                        return Err(bad(format!("leaf {old}: empty or past the reference array")));
                    }
                    let start = refs.len() as u32;
                    refs.extend_from_slice(&bvh.refs[first as usize..(first + count) as usize]);
                    nodes.push(bvhq_core::Node::leaf(node.bounds, start, count));
                }
            }
        }
        let b = Bvh { nodes, refs, info: bvh.info.clone() };
        let n = b.nodes.len();
        let (mut first, mut count) = (vec![0u32; n], vec![0u32; n]);
        let mut largest_leaf = 0;
        // Pre-order: children have larger indices than their parent.
        for i in (0..n).rev() {
            match b.nodes[i].kind {
                NodeKind::Leaf { first: f, count: c } => {
                    first[i] = f;
                    count[i] = c;
                    largest_leaf = largest_leaf.max(distinct(&b, f, c));
                }
                NodeKind::Inner { left, right } => {
                    first[i] = first[left as usize];
                    count[i] = count[left as usize] + count[right as usize];
                }
            }
        }
        Ok(Prepared { bvh: b, first, count, largest_leaf })
    }

    /// Emits the wide tree in depth-first pre-order from the binary root: `children(n)` gives
    /// the binary nodes that become the wide children of the wide node made from `n`, or
    /// `None` when that wide node is a leaf over `n`'s subtree.
    pub fn emit(
        self,
        width: u32,
        collapse: serde_json::Value,
        mut children: impl FnMut(&Prepared, u32) -> Option<Vec<u32>>,
    ) -> WideBvh {
        let mut nodes: Vec<WideNode> = Vec::with_capacity(self.bvh.nodes.len());
        let mut stack: Vec<(u32, Option<(usize, usize)>)> = vec![(0, None)];
        while let Some((b, patch)) = stack.pop() {
            let here = nodes.len() as u32;
            if let Some((p, slot)) = patch {
                if let bvhq_core::WideKind::Inner { children, .. } = &mut nodes[p].kind {
                    children[slot] = here;
                }
            }
            let bounds: Aabb = self.bvh.nodes[b as usize].bounds;
            match children(&self, b) {
                Some(kids) => {
                    debug_assert!((2..=width as usize).contains(&kids.len()) && kids.len() <= MAX_WIDTH);
                    nodes.push(WideNode::inner(bounds, &[u32::MAX; MAX_WIDTH][..kids.len()]));
                    for (slot, &k) in kids.iter().enumerate().rev() {
                        stack.push((k, Some((here as usize, slot))));
                    }
                }
                None => nodes.push(WideNode::leaf(bounds, self.first[b as usize], self.count[b as usize])),
            }
        }
        WideBvh { width, nodes, refs: self.bvh.refs, info: self.bvh.info, collapse }
    }
}

/// Distinct triangle ids among references `first .. first + count` of `bvh`.
pub(crate) fn distinct(bvh: &Bvh, first: u32, count: u32) -> u32 {
    let refs = &bvh.refs[first as usize..(first + count) as usize];
    if refs.len() <= 32 {
        // small ranges (every leaf, every subtree the DP may merge): no allocation
        return (0..refs.len()).filter(|&i| !refs[..i].iter().any(|r| r.tri == refs[i].tri)).count() as u32;
    }
    let mut ids: Vec<u32> = refs.iter().map(|r| r.tri).collect();
    ids.sort_unstable();
    ids.dedup();
    ids.len() as u32
}

/// Surface area in f64, as the metrics take it (`bvhq_metrics::sah::box_area`): the f32
/// extent unless it overflows, then the f64 one; 0 for an empty box.
pub(crate) fn area(b: &Aabb) -> f64 {
    if b.is_empty() {
        return 0.0;
    }
    let d32 = b.max - b.min;
    let d = if d32.is_finite() { d32.as_dvec3() } else { b.max.as_dvec3() - b.min.as_dvec3() };
    2.0 * (d.x * d.y + d.y * d.z + d.z * d.x)
}
