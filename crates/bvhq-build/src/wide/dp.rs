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
//! leaf limit has a lower one. Work O(nodes · W²). Ties go to the leaf, then to fewer roots,
//! then to the smallest k, so the result is deterministic.
//!
//! The table is filled by a [`Fold`] over the depth-first binary tree (in place when the
//! input is already depth-first, as the top-down builders make it; parallel over subtrees
//! when rayon has more than one thread, with the same result for any thread count): a node's
//! W costs live only on the fold's stack until its parent uses them, and what the emission
//! needs is kept per node in one `u64` ([`Row`]): the W choices, 4 bits each, and the
//! subtree's reference count. The width is a const parameter, so the W² loop is unrolled,
//! and it is skipped where a child's W costs are all one value (binary leaves, and subtrees
//! that gain nothing from more roots), whose D(n, j) and k follow in O(W), the same values
//! the loop would give. The wide nodes are then made in one pre-order walk ([`Optimum`]).

use super::{area, distinct, distinct_at_most, emit, CollapseParams, Fold, Plan, Prepared, Wide};
use crate::BuildError;
use bvhq_core::{Node, Reference, WideBvh};
use std::hint::select_unpredictable;

/// Choice "use i − 1 roots" for i ≥ 2.
const FEWER: u64 = 0;
/// Choice "leaf" for i = 1 (else the choice is the k of D(n, W)).
const LEAF: u64 = 0xF;
/// Distinct-triangle count of a subtree with more than `max_leaf` of them.
const TOO_MANY: u32 = u32::MAX;

/// Per node: bits 4(i − 1) .. 4i hold the choice for cost(n, i) (i = 1: [`LEAF`] or the k of
/// D(n, W), the left child's share of the W roots of an inner wide node; i ≥ 2: [`FEWER`] or
/// the k of D(n, i)), bits 32.. the subtree's reference count.
type Row = u64;

#[inline]
fn choice(row: Row, i: usize) -> u64 {
    (row >> (4 * (i - 1))) & 0xF
}

/// The DP collapse of `bvh` with `params` (width, `max_leaf`, costs; checked first). Recorded
/// as `{"collapse": "dp", "width", "max_leaf", "c_inn", "c_tri", "leaf_limit"}`.
pub fn dp(bvh: &bvhq_core::Bvh, params: &CollapseParams) -> Result<WideBvh, BuildError> {
    let p = CollapseParams { kind: super::CollapseKind::Dp, ..*params };
    p.check()?;
    match p.width {
        2 => dp_w::<2>(bvh, &p),
        4 => dp_w::<4>(bvh, &p),
        _ => dp_w::<8>(bvh, &p),
    }
}

/// The table's fold for width `W`.
struct Table<const W: usize> {
    max_leaf: u32,
    c_inn: f64,
    c_tri: f64,
}

/// What a subtree hands its parent: cost(n, 1..=W), whether those W costs are one value (the
/// same bits), T(n) (or [`TOO_MANY`]), and the largest binary leaf in it, in distinct
/// triangles.
struct Up<const W: usize> {
    cost: [f64; W],
    flat: bool,
    tris: u32,
    largest_leaf: u32,
}

impl<const W: usize> Fold for Table<W> {
    type Up = Up<W>;
    type Out = Row;

    #[inline]
    fn leaf(&self, node: &Node, refs: &[Reference]) -> (Up<W>, Row) {
        let t = distinct(refs);
        let c = self.c_tri * t as f64 * area(&node.bounds);
        let tris = if t <= self.max_leaf { t } else { TOO_MANY };
        (Up { cost: [c; W], flat: true, tris, largest_leaf: t }, LEAF | (refs.len() as u64) << 32)
    }

    #[inline]
    fn inner(&self, node: &Node, refs: &[Reference], l: &Up<W>, r: &Up<W>) -> (Up<W>, Row) {
        let a = area(&node.bounds);
        let tris = if l.tris == TOO_MANY || r.tris == TOO_MANY {
            TOO_MANY
        } else {
            distinct_at_most(refs, self.max_leaf).unwrap_or(TOO_MANY)
        };
        // dist[j − 1] = D(n, j) and arg[j − 1] its k, for j = 2..=W.
        let mut dist = [f64::INFINITY; W];
        let mut arg = [0u64; W];
        let no_nan = |c: &[f64; W]| !c.iter().any(|c| c.is_nan());
        if l.flat && r.flat {
            // every sum is the same (a binary node over two binary leaves, say): the first k
            // takes it when it is below ∞
            let c = l.cost[0] + r.cost[0];
            if c < f64::INFINITY {
                (dist, arg) = ([c; W], [1; W]);
            }
        } else if l.flat && no_nan(&l.cost) && no_nan(&r.cost) {
            // Without NaN a cost row never increases (see below), and rounding keeps the
            // order of sums with one term fixed: the sums l + r[j − k] grow with k, the first
            // k = 1 takes the least
            for j in 2..W + 1 {
                let c = l.cost[0] + r.cost[j - 2];
                if c < f64::INFINITY {
                    (dist[j - 1], arg[j - 1]) = (c, 1);
                }
            }
        } else if r.flat && no_nan(&l.cost) && no_nan(&r.cost) {
            // likewise the sums l[k] + r fall with k: the least is the last, k = j − 1, and
            // the first k with that sum starts the last run of equal ones
            let (mut first, mut least) = (1, l.cost[0] + r.cost[0]);
            for j in 2..W + 1 {
                let c = l.cost[j - 2] + r.cost[0];
                if c != least {
                    (first, least) = (j - 1, c);
                }
                if least < f64::INFINITY {
                    (dist[j - 1], arg[j - 1]) = (least, first as u64);
                }
            }
        } else {
            // For each j the k are tried in increasing order, as the definition reads,
            // keeping the first least sum; the loops run over k outside so that the
            // comparisons of different j are independent, and the outcomes (data, not
            // predictable) are selects, not branches.
            for k in 1..W {
                let lk = l.cost[k - 1];
                for j in k + 1..W + 1 {
                    let c = lk + r.cost[j - k - 1];
                    let lt = c < dist[j - 1];
                    dist[j - 1] = select_unpredictable(lt, c, dist[j - 1]);
                    arg[j - 1] = select_unpredictable(lt, k as u64, arg[j - 1]);
                }
            }
        }
        let inner = self.c_inn * a + dist[W - 1];
        let leaf = if tris != TOO_MANY { self.c_tri * tris as f64 * a } else { f64::INFINITY };
        let to_leaf = leaf <= inner;
        let mut cost = [0.0f64; W];
        cost[0] = select_unpredictable(to_leaf, leaf, inner);
        let mut row = (refs.len() as u64) << 32 | select_unpredictable(to_leaf, LEAF, arg[W - 1]);
        // cost(n, j) = min(cost(n, j − 1), D(n, j)): never above cost(n, j − 1) unless NaN
        for j in 2..W + 1 {
            let (fewer, d) = (cost[j - 2], dist[j - 1]);
            let to_fewer = fewer <= d;
            cost[j - 1] = select_unpredictable(to_fewer, fewer, d);
            row |= select_unpredictable(to_fewer, FEWER, arg[j - 1]) << (4 * (j - 1));
        }
        let flat = cost.iter().all(|c| c.to_bits() == cost[0].to_bits());
        (Up { cost, flat, tris, largest_leaf: l.largest_leaf.max(r.largest_leaf) }, row)
    }
}

fn dp_w<const W: usize>(bvh: &bvhq_core::Bvh, p: &CollapseParams) -> Result<WideBvh, BuildError> {
    let table = Table::<W> { max_leaf: p.max_leaf, c_inn: p.c_inn, c_tri: p.c_tri };
    let Prepared { bvh, out: rows, up } = Prepared::of(bvh, &table)?;
    let leaf_limit = up.largest_leaf.max(p.max_leaf);
    let record = serde_json::json!({
        "collapse": "dp",
        "width": p.width,
        "max_leaf": p.max_leaf,
        "c_inn": p.c_inn,
        "c_tri": p.c_tri,
        "leaf_limit": leaf_limit,
    });
    Ok(emit(bvh, p.width, record, Optimum::<W> { rows: &rows }))
}

/// The wide nodes of the optimum, from the choices: a wide inner node's children are the
/// binary nodes whose subtrees represent its two binary children's with k and W − k roots.
struct Optimum<'a, const W: usize> {
    rows: &'a [Row],
}

impl<const W: usize> Plan for Optimum<'_, W> {
    /// The number of roots the binary node's subtree is represented by.
    type Part = usize;

    #[inline]
    fn root(&mut self, _: &[Node], n: u32) -> Wide<usize> {
        let row = self.rows[n as usize];
        match choice(row, 1) {
            LEAF => Wide::Leaf((row >> 32) as u32),
            k => Wide::Inner(k as usize, W - k as usize),
        }
    }

    #[inline]
    fn split(&mut self, _: &[Node], n: u32, mut i: usize) -> Option<(usize, usize)> {
        // a split into no roots is recorded only where the costs compared are NaN
        assert!(i > 0, "DP collapse: NaN costs (a box with NaN coordinates)");
        let row = self.rows[n as usize];
        while i > 1 && choice(row, i) == FEWER {
            i -= 1;
        }
        if i == 1 {
            return None;
        }
        let k = choice(row, i) as usize;
        Some((k, i - k))
    }
}
