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
//! reference range of a binary subtree: the collapse works on the binary tree in depth-first
//! layout ([`Bvh::reorder_depth_first`]), whose subtrees are contiguous node and reference
//! ranges, so any builder's tree collapses, splitting ones (sbvh, streelet) included. Trees
//! already laid out so (the top-down builders make them so) are read in place, others through
//! a checked copy. The binary tree's [`BuildInfo`](bvhq_core::BuildInfo) travels with the
//! wide tree.
//!
//! Both collapses are two passes over the binary nodes, each in index order: a bottom-up
//! [`Fold`] (from the last node to the first) that checks the layout and computes what the
//! collapse decides with (the DP's cost table; the largest leaf), parallel over subtrees
//! when rayon has more than one thread, and a top-down pre-order walk, [`emit`], that makes
//! the wide nodes as a [`Plan`] groups the binary ones, beside a copy of the reference array.
//! The result is the same for any thread count.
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
use bvhq_core::wide::WIDTHS;
use bvhq_core::{Aabb, Bvh, Node, NodeKind, Reference, WideBvh, WideKind, WideNode};
use serde::{Deserialize, Serialize};
use std::borrow::Cow;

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

/// A bottom-up computation over a binary tree in depth-first pre-order, run by [`fold`]: each
/// node gets its children's results (`Up`) and the references of its subtree, hands its own
/// result up and leaves one `Out` behind in a per-node array.
pub(crate) trait Fold: Sync {
    /// What a subtree hands its parent.
    type Up: Send;
    /// What is kept per node; the array starts as `Out::default()` (zero for the integers,
    /// allocated zeroed).
    type Out: Copy + Default + Send + Sync;
    /// A binary leaf over `refs` (its own references, at least one).
    fn leaf(&self, node: &Node, refs: &[Reference]) -> (Self::Up, Self::Out);
    /// An inner node over `refs` (its subtree's), from its children's results.
    fn inner(&self, node: &Node, refs: &[Reference], left: &Self::Up, right: &Self::Up) -> (Self::Up, Self::Out);
}

/// A subtree folded so far: its root, its reference range, its [`Fold::Up`].
struct Folded<U> {
    root: u32,
    first: u32,
    count: u32,
    up: U,
}

/// Subtrees of at most this many nodes are folded on one thread.
const FOLD_GRAIN: usize = 1 << 14;
/// Recursion depth of the parallel split, after which a subtree is folded on one thread
/// whatever its size (very unbalanced trees).
const FOLD_SPLIT_DEPTH: u32 = 40;

/// Folds `bvh` bottom-up when it is already in the layout the collapses need, the one
/// [`Bvh::reorder_depth_first`] makes: every node reachable once from the root in pre-order
/// (node i's left child is i + 1, its right child follows the left subtree), and the leaves'
/// reference ranges, non-empty, tiling the whole reference array in that order. Such a tree
/// is its own depth-first copy, and every subtree is a contiguous node range and reference
/// range. `None` when the tree is not like that (another layout or an invalid tree: the
/// caller makes the checked copy and folds that).
///
/// Children have larger indices than their parent, so one pass from the last node to the
/// first with a stack of finished subtrees is a post-order walk; each inner node pops its two
/// children, checking that they are the subtrees it names. With more than one rayon thread,
/// the top of the tree is split at inner nodes into subtrees folded in parallel: each node's
/// result depends only on its subtree, so the result is the same for any thread count.
pub(crate) fn fold<F: Fold>(bvh: &Bvh, f: &F) -> Option<(F::Up, Vec<F::Out>)> {
    let n = bvh.nodes.len();
    let mut out = vec![F::Out::default(); n];
    let threads = rayon::current_num_threads();
    let grain = if threads > 1 { (n / (8 * threads)).max(FOLD_GRAIN) } else { usize::MAX };
    let top = fold_split(f, bvh, 0, &mut out, grain, FOLD_SPLIT_DEPTH)?;
    (top.first == 0 && top.count as usize == bvh.refs.len()).then_some((top.up, out))
}

/// Folds the subtree rooted at `root` that spans the `out.len()` nodes from `root` on,
/// splitting it over rayon while it is larger than `grain`.
fn fold_split<F: Fold>(
    f: &F,
    bvh: &Bvh,
    root: usize,
    out: &mut [F::Out],
    grain: usize,
    depth: u32,
) -> Option<Folded<F::Up>> {
    if out.len() <= grain || depth == 0 {
        return fold_run(f, bvh, root, out);
    }
    let node = &bvh.nodes[root];
    let NodeKind::Inner { left, right } = node.kind else { return None };
    let (left, right) = (left as usize, right as usize);
    if left != root + 1 || right <= left || right >= root + out.len() {
        return None;
    }
    let (mine, kids) = out.split_at_mut(1);
    let (lout, rout) = kids.split_at_mut(right - left);
    let (l, r) = rayon::join(
        || fold_split(f, bvh, left, lout, grain, depth - 1),
        || fold_split(f, bvh, right, rout, grain, depth - 1),
    );
    let (folded, o) = fold_inner(f, bvh, root, node, &l?, &r?)?;
    mine[0] = o;
    Some(folded)
}

/// Folds the subtree rooted at `root` that spans the `out.len()` nodes from `root` on, in one
/// pass from its last node back to `root`.
fn fold_run<F: Fold>(f: &F, bvh: &Bvh, root: usize, out: &mut [F::Out]) -> Option<Folded<F::Up>> {
    // finished subtrees, the last one rooted at the node after the current one
    let mut stack: Vec<Folded<F::Up>> = Vec::with_capacity(64);
    for (i, o) in out.iter_mut().enumerate().rev() {
        let i = root + i;
        let node = &bvh.nodes[i];
        match node.kind {
            NodeKind::Leaf { first, count } => {
                let range = first as usize..first as usize + count as usize;
                let refs = bvh.refs.get(range).filter(|r| !r.is_empty())?;
                let (up, leaf_out) = f.leaf(node, refs);
                *o = leaf_out;
                stack.push(Folded { root: i as u32, first, count, up });
            }
            NodeKind::Inner { left, right } => {
                // the children are the last two subtrees: l rooted at i + 1, r after it
                let [.., r, l] = &mut stack[..] else { return None };
                if left != l.root || right != r.root {
                    return None;
                }
                let (folded, inner_out) = fold_inner(f, bvh, i, node, l, r)?;
                *o = inner_out;
                *r = folded;
                stack.pop();
            }
        }
    }
    let top = stack.pop()?;
    stack.is_empty().then_some(top)
}

/// An inner node from its two folded children, whose reference ranges must be adjacent.
#[inline]
fn fold_inner<F: Fold>(
    f: &F,
    bvh: &Bvh,
    root: usize,
    node: &Node,
    l: &Folded<F::Up>,
    r: &Folded<F::Up>,
) -> Option<(Folded<F::Up>, F::Out)> {
    if l.first as usize + l.count as usize != r.first as usize {
        return None;
    }
    let (first, count) = (l.first, l.count.checked_add(r.count)?);
    let (up, o) = f.inner(node, bvh.refs.get(first as usize..first as usize + count as usize)?, &l.up, &r.up);
    Some((Folded { root: root as u32, first, count, up }, o))
}

/// The depth-first copy of `bvh` (as [`Bvh::reorder_depth_first`] makes it), in the same walk
/// that checks what the collapse relies on: child indices in range, no node reached twice,
/// leaf ranges inside the reference array and not empty; an error otherwise.
fn depth_first_copy(bvh: &Bvh) -> Result<Bvh, BuildError> {
    let n_old = bvh.nodes.len();
    if n_old == 0 {
        return Err(invalid_tree("it has no nodes".into()));
    }
    let mut seen = vec![false; n_old];
    let mut nodes: Vec<Node> = Vec::with_capacity(n_old);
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
                        return Err(invalid_tree(format!("node {old}: child index {c} out of range")));
                    }
                    if std::mem::replace(&mut seen[c as usize], true) {
                        return Err(invalid_tree(format!("node {c} is reached more than once from the root")));
                    }
                }
                nodes.push(Node::inner(node.bounds, u32::MAX, u32::MAX));
                stack.push((right, Some((here as usize, true))));
                stack.push((left, Some((here as usize, false))));
            }
            NodeKind::Leaf { first, count } => {
                if count == 0 || first as u64 + count as u64 > bvh.refs.len() as u64 {
                    return Err(invalid_tree(format!("leaf {old}: empty or past the reference array")));
                }
                let start = refs.len() as u32;
                refs.extend_from_slice(&bvh.refs[first as usize..(first + count) as usize]);
                nodes.push(Node::leaf(node.bounds, start, count));
            }
        }
    }
    Ok(Bvh { nodes, refs, info: bvh.info.clone() })
}

fn invalid_tree(what: String) -> BuildError {
    BuildError::Other(format!("collapse: the binary tree is invalid: {what}"))
}

/// The binary tree a collapse reads, in depth-first order: the input itself when it is
/// already laid out so, else its checked copy; with `F`'s per-node results and its result for
/// the root.
pub(crate) struct Prepared<'a, F: Fold> {
    pub bvh: Cow<'a, Bvh>,
    pub out: Vec<F::Out>,
    pub up: F::Up,
}

impl<'a, F: Fold> Prepared<'a, F> {
    /// Folds `bvh` with `f` in place when it is depth-first; otherwise makes the depth-first
    /// copy (which rejects a malformed tree with an error) and folds that.
    pub fn of(bvh: &'a Bvh, f: &F) -> Result<Prepared<'a, F>, BuildError> {
        if let Some((up, out)) = fold(bvh, f) {
            return Ok(Prepared { bvh: Cow::Borrowed(bvh), out, up });
        }
        let copy = depth_first_copy(bvh)?;
        let (up, out) = fold(&copy, f).ok_or_else(|| invalid_tree("its depth-first copy is not depth-first".into()))?;
        Ok(Prepared { bvh: Cow::Owned(copy), out, up })
    }
}

/// What a binary node becomes when it roots a wide node ([`Plan::root`]).
pub(crate) enum Wide<P> {
    /// A wide leaf over the node's subtree, this many references.
    Leaf(u32),
    /// A wide inner node whose children are found below the node's two binary children, with
    /// these parts.
    Inner(P, P),
}

/// How [`emit`] groups binary nodes into wide nodes. A wide inner node made from binary node
/// b stands for a part of b's subtree: b, the binary inner nodes [`Plan::split`] opens below
/// it, and the subtrees below those that become its children.
pub(crate) trait Plan {
    /// What the walk carries into a binary node inside a wide inner node.
    type Part: Copy;
    /// What the binary node `n` becomes as a wide node.
    fn root(&mut self, nodes: &[Node], n: u32) -> Wide<Self::Part>;
    /// A binary node reached inside a wide inner node with `part`: `None` when it is a child
    /// of that wide node, else the parts of its two children (it is an inner node).
    fn split(&mut self, nodes: &[Node], n: u32, part: Self::Part) -> Option<(Self::Part, Self::Part)>;
}

/// The wide tree as `plan` groups the depth-first binary tree `bvh` (made by [`Prepared::of`])
/// into wide nodes, in depth-first pre-order with children left to right: the order of the
/// binary nodes they come from. So one pre-order walk over the binary nodes makes them in
/// order, each wide node appended as its binary node is reached and entered into its wide
/// parent's next child slot, and the binary nodes are read in increasing index order (a
/// wide leaf's subtree is skipped), which the hardware prefetches well. The wide leaves come
/// in the order of the binary leaves, so each one's references start where the previous
/// one's end. The reference array is copied beside the walk (moved, for a copied tree).
pub(crate) fn emit<P: Plan + Send>(bvh: Cow<'_, Bvh>, width: u32, collapse: serde_json::Value, plan: P) -> WideBvh {
    match bvh {
        Cow::Borrowed(b) => {
            let (refs, nodes) = rayon::join(|| b.refs.clone(), || emit_nodes(&b.nodes, width, plan));
            WideBvh { width, nodes, refs, info: b.info.clone(), collapse }
        }
        Cow::Owned(b) => {
            let nodes = emit_nodes(&b.nodes, width, plan);
            WideBvh { width, nodes, refs: b.refs, info: b.info, collapse }
        }
    }
}

/// The wide nodes of [`emit`].
fn emit_nodes<P: Plan>(bnodes: &[Node], width: u32, mut plan: P) -> Vec<WideNode> {
    /// No wide parent (the root).
    const NONE: u32 = u32::MAX;
    let mut nodes: Vec<WideNode> = Vec::with_capacity(bnodes.len());
    // binary right children still to walk: (node, its wide node or parent, its part when it
    // is inside a wide inner node)
    let mut pending: Vec<(u32, u32, Option<P::Part>)> = Vec::with_capacity(64);
    let mut at = Some((0u32, NONE, None));
    let mut next_ref = 0u32;
    while let Some((b, wide, part)) = at.take().or_else(|| pending.pop()) {
        if let Some(part) = part {
            if let Some((lp, rp)) = plan.split(bnodes, b, part) {
                let NodeKind::Inner { left, right } = bnodes[b as usize].kind else {
                    unreachable!("only inner nodes split")
                };
                pending.push((right, wide, Some(rp)));
                at = Some((left, wide, Some(lp)));
                continue;
            }
        }
        // b makes the next wide node, the next child of its wide parent
        let here = nodes.len() as u32;
        if wide != NONE {
            if let WideKind::Inner { children, count } = &mut nodes[wide as usize].kind {
                children[*count as usize] = here;
                *count += 1;
            }
        }
        let node = &bnodes[b as usize];
        match plan.root(bnodes, b) {
            Wide::Leaf(count) => {
                debug_assert!(node.ref_range().is_none_or(|r| r.start == next_ref as usize));
                nodes.push(WideNode::leaf(node.bounds, next_ref, count));
                next_ref += count;
            }
            Wide::Inner(lp, rp) => {
                let NodeKind::Inner { left, right } = node.kind else { unreachable!("only inner nodes split") };
                nodes.push(WideNode::inner(node.bounds, &[]));
                pending.push((right, here, Some(rp)));
                at = Some((left, here, Some(lp)));
            }
        }
    }
    debug_assert!(nodes.iter().all(|n| n.is_leaf() || (2..=width as usize).contains(&n.children().len())));
    nodes
}

/// Distinct triangle ids among `refs`.
#[inline]
pub(crate) fn distinct(refs: &[Reference]) -> u32 {
    if refs.len() <= 32 {
        // small ranges (every leaf, every subtree the DP may merge): no allocation
        return (0..refs.len()).filter(|&i| !refs[..i].iter().any(|r| r.tri == refs[i].tri)).count() as u32;
    }
    let mut ids: Vec<u32> = refs.iter().map(|r| r.tri).collect();
    ids.sort_unstable();
    ids.dedup();
    ids.len() as u32
}

/// Distinct triangle ids among `refs` when they are at most `cap` (≤ [`MAX_LEAF_LIMIT`]),
/// else `None`; stops as soon as there are more.
#[inline]
pub(crate) fn distinct_at_most(refs: &[Reference], cap: u32) -> Option<u32> {
    let cap = cap as usize;
    let mut n = 0;
    if refs.len() <= 32 {
        // the subtrees the DP may merge are small: no table to clear
        for (i, r) in refs.iter().enumerate() {
            if !refs[..i].iter().any(|q| q.tri == r.tri) {
                if n == cap {
                    return None;
                }
                n += 1;
            }
        }
    } else {
        let mut seen = [0u32; MAX_LEAF_LIMIT as usize];
        for r in refs {
            if !seen[..n].contains(&r.tri) {
                if n == cap {
                    return None;
                }
                seen[n] = r.tri;
                n += 1;
            }
        }
    }
    Some(n as u32)
}

/// Surface area in f64, as the metrics take it (`bvhq_metrics::sah::box_area`): the f32
/// extent unless it overflows, then the f64 one; 0 for an empty box.
#[inline]
pub(crate) fn area(b: &Aabb) -> f64 {
    if b.is_empty() {
        return 0.0;
    }
    let d32 = b.max - b.min;
    let d = if d32.is_finite() { d32.as_dvec3() } else { b.max.as_dvec3() - b.min.as_dvec3() };
    2.0 * (d.x * d.y + d.y * d.z + d.z * d.x)
}
