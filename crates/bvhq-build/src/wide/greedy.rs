//! Embree's greedy collapse: each wide node starts from its binary node's two children and
//! opens, while it has fewer than `width` children, the binary inner child with the largest
//! surface area (ties: the first in child order), replacing it in place by its two children.
//! Wide leaves are the binary leaves.
//!
//! The only bottom-up work is the checking [`Fold`] of the binary tree (in place when it is
//! already depth-first) and the largest leaf. Each wide node's opened binary nodes are then
//! chosen where the pre-order walk reaches its binary node ([`Opening`]), from a fixed-size
//! array of children whose areas are computed once; the walk goes on into the opened nodes
//! and makes wide nodes of the children below them.

use super::{area, distinct, emit, Fold, Plan, Prepared, Wide};
use crate::BuildError;
use bvhq_core::wide::{MAX_WIDTH, WIDTHS};
use bvhq_core::{Node, NodeKind, Reference, WideBvh};

/// The greedy collapse of `bvh` to `width` (2, 4 or 8). Recorded as
/// `{"collapse": "greedy", "width": W, "leaf_limit": L}` with L the largest binary leaf.
pub fn greedy(bvh: &bvhq_core::Bvh, width: u32) -> Result<WideBvh, BuildError> {
    if !WIDTHS.contains(&width) {
        return Err(crate::params::invalid("collapse", "width", width, "must be 2, 4 or 8"));
    }
    let Prepared { bvh, up: largest_leaf, .. } = Prepared::of(bvh, &LargestLeaf)?;
    let record = serde_json::json!({ "collapse": "greedy", "width": width, "leaf_limit": largest_leaf });
    Ok(emit(bvh, width, record, Opening { width: width as usize }))
}

/// The binary inner nodes a wide inner node opens below its own binary node (at most
/// `MAX_WIDTH` − 2), `u32::MAX` past them.
type Opened = [u32; MAX_WIDTH];

/// The greedy choice of each wide node's children.
struct Opening {
    width: usize,
}

impl Plan for Opening {
    /// The binary nodes opened by the wide node being walked.
    type Part = Opened;

    fn root(&mut self, nodes: &[Node], b: u32) -> Wide<Opened> {
        let (left, right) = match nodes[b as usize].kind {
            NodeKind::Leaf { count, .. } => return Wide::Leaf(count),
            NodeKind::Inner { left, right } => (left, right),
        };
        let kid = |id: u32| {
            let n = &nodes[id as usize];
            Kid { id, open: !n.is_leaf(), area: if n.is_leaf() { 0.0 } else { area(&n.bounds) } }
        };
        // the children so far, left to right
        let mut cur = [Kid { id: u32::MAX, open: false, area: 0.0 }; MAX_WIDTH];
        (cur[0], cur[1]) = (kid(left), kid(right));
        let mut len = 2;
        let mut opened = [u32::MAX; MAX_WIDTH];
        while len < self.width {
            let mut best: Option<(usize, f64)> = None;
            for (i, k) in cur[..len].iter().enumerate() {
                if k.open && !matches!(best, Some((_, ba)) if k.area <= ba) {
                    best = Some((i, k.area));
                }
            }
            let Some((i, _)) = best else { break };
            let Some([l, r]) = nodes[cur[i].id as usize].children() else { unreachable!("only inner nodes open") };
            opened[len - 2] = cur[i].id;
            // cur[i] becomes l and r goes in after it; a fixed-length shift (no memmove call)
            for s in (1..MAX_WIDTH).rev() {
                if s > i + 1 {
                    cur[s] = cur[s - 1];
                }
            }
            (cur[i], cur[i + 1]) = (kid(l), kid(r));
            len += 1;
        }
        Wide::Inner(opened, opened)
    }

    #[inline]
    fn split(&mut self, _: &[Node], n: u32, opened: Opened) -> Option<(Opened, Opened)> {
        opened.contains(&n).then_some((opened, opened))
    }
}

/// A wide node's child while the greedy collapse opens them: the binary node, whether it can
/// be opened (an inner node) and then its area.
#[derive(Clone, Copy)]
struct Kid {
    id: u32,
    open: bool,
    area: f64,
}

/// The checking fold of the greedy collapse: the largest binary leaf, in distinct triangles.
struct LargestLeaf;

impl Fold for LargestLeaf {
    type Up = u32;
    type Out = ();

    #[inline]
    fn leaf(&self, _: &Node, refs: &[Reference]) -> (u32, ()) {
        (distinct(refs), ())
    }

    #[inline]
    fn inner(&self, _: &Node, _: &[Reference], l: &u32, r: &u32) -> (u32, ()) {
        (*l.max(r), ())
    }
}
