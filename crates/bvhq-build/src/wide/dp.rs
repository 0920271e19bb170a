//! The SAH-optimal collapse of Ylitie, Karras & Laine 2017 (§3.1), by dynamic programming.
//!
//! For every binary node n and i = 1..=W, cost(n, i) is the least cost of representing n's
//! subtree by at most i wide subtrees (roots), with areas un-normalised:
//!
//! - cost(n, 1) = min(C_leaf(n), C_inner(n)),
//!   C_leaf(n) = C_tri · T(n) · A(n) when n's subtree has T(n) ≤ `max_leaf` distinct triangles
//!   or n is a binary leaf (kept whatever its size), else ∞;
//!   C_inner(n) = C_inn · A(n) + D(n, W);
//! - cost(n, i) = min(cost(n, i − 1), D(n, i)) for i ≥ 2, with
//!   D(n, j) = min_{1 ≤ k < j} cost(left, k) + cost(right, j − k) (∞ for a binary leaf).
//!
//! cost(root, 1) / A(root) is then the wide SAH of the result (`bvhq_metrics::wide`), with
//! C_inn paid once per wide inner node, so no collapse of this binary tree to this width and
//! leaf limit has a lower one. Work O(nodes · W²), memory W costs and W choices per node.
//! Ties go to the leaf, then to fewer roots, then to the smallest k, so the result is
//! deterministic.

use super::{area, distinct, CollapseParams, Prepared};
use crate::BuildError;
use bvhq_core::wide::MAX_WIDTH;
use bvhq_core::{NodeKind, WideBvh};

/// Marks "use i − 1 roots" in the choice table.
const FEWER: u8 = 0;
/// Distinct-triangle count of a subtree with more than `max_leaf` of them.
const TOO_MANY: u32 = u32::MAX;

/// The DP collapse of `bvh` with `params` (width, `max_leaf`, costs; checked first). Recorded
/// as `{"collapse": "dp", "width", "max_leaf", "c_inn", "c_tri", "leaf_limit"}`.
pub fn dp(bvh: &bvhq_core::Bvh, params: &CollapseParams) -> Result<WideBvh, BuildError> {
    let p = CollapseParams { kind: super::CollapseKind::Dp, ..*params };
    p.check()?;
    let prep = Prepared::of(bvh)?;
    let w = p.width as usize;
    let b = &prep.bvh;
    let n = b.nodes.len();
    // cost[n·W + i − 1] = cost(n, i); choice: for i = 1, 1 = leaf and 0 = inner; for i ≥ 2,
    // FEWER or k (left gets k roots); inner_k[n] = the k of D(n, W).
    let mut cost = vec![0.0f64; n * w];
    let mut choice = vec![0u8; n * w];
    let mut inner_k = vec![0u8; n];
    let mut tris = vec![0u32; n];
    for i in (0..n).rev() {
        let node = &b.nodes[i];
        let a = area(&node.bounds);
        let row = i * w;
        match node.kind {
            NodeKind::Leaf { first, count } => {
                let t = distinct(b, first, count);
                tris[i] = if t <= p.max_leaf { t } else { TOO_MANY };
                let c = p.c_tri * t as f64 * a;
                cost[row..row + w].fill(c);
                choice[row] = 1;
                choice[row + 1..row + w].fill(FEWER);
            }
            NodeKind::Inner { left, right } => {
                let (l, r) = (left as usize, right as usize);
                tris[i] = if tris[l] == TOO_MANY || tris[r] == TOO_MANY {
                    TOO_MANY
                } else {
                    let t = distinct(b, prep.first[i], prep.count[i]);
                    if t <= p.max_leaf {
                        t
                    } else {
                        TOO_MANY
                    }
                };
                let mut dist = [(f64::INFINITY, 0u8); MAX_WIDTH + 1];
                for (j, d) in dist.iter_mut().enumerate().take(w + 1).skip(2) {
                    for k in 1..j {
                        let c = cost[l * w + k - 1] + cost[r * w + (j - k) - 1];
                        if c < d.0 {
                            *d = (c, k as u8);
                        }
                    }
                }
                let inner = p.c_inn * a + dist[w].0;
                inner_k[i] = dist[w].1;
                let leaf = if tris[i] != TOO_MANY { p.c_tri * tris[i] as f64 * a } else { f64::INFINITY };
                if leaf <= inner {
                    cost[row] = leaf;
                    choice[row] = 1;
                } else {
                    cost[row] = inner;
                    choice[row] = 0;
                }
                for j in 2..=w {
                    let fewer = cost[row + j - 2];
                    if fewer <= dist[j].0 {
                        cost[row + j - 1] = fewer;
                        choice[row + j - 1] = FEWER;
                    } else {
                        cost[row + j - 1] = dist[j].0;
                        choice[row + j - 1] = dist[j].1;
                    }
                }
            }
        }
    }
    let leaf_limit = prep.largest_leaf.max(p.max_leaf);
    let record = serde_json::json!({
        "collapse": "dp",
        "width": p.width,
        "max_leaf": p.max_leaf,
        "c_inn": p.c_inn,
        "c_tri": p.c_tri,
        "leaf_limit": leaf_limit,
    });
    Ok(prep.emit(p.width, record, |prep, node| {
        let i = node as usize;
        if choice[i * w] == 1 {
            return None;
        }
        let NodeKind::Inner { left, right } = prep.bvh.nodes[i].kind else { unreachable!("a binary leaf is a leaf") };
        let k = inner_k[i] as usize;
        let mut kids = Vec::with_capacity(w);
        roots(prep, &choice, w, left, k, &mut kids);
        roots(prep, &choice, w, right, w - k, &mut kids);
        Some(kids)
    }))
}

/// Appends the at most `i` binary nodes whose subtrees represent `node`'s subtree in the
/// optimum of cost(node, i), left to right.
fn roots(prep: &Prepared, choice: &[u8], w: usize, node: u32, mut i: usize, out: &mut Vec<u32>) {
    let n = node as usize;
    while i > 1 && choice[n * w + i - 1] == FEWER {
        i -= 1;
    }
    if i == 1 {
        out.push(node);
        return;
    }
    let k = choice[n * w + i - 1] as usize;
    let Some([l, r]) = prep.bvh.nodes[n].children() else { unreachable!("only inner nodes split their roots") };
    roots(prep, choice, w, l, k, out);
    roots(prep, choice, w, r, i - k, out);
}
