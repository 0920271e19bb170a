//! Embree's greedy collapse: each wide node starts from its binary node's two children and
//! opens, while it has fewer than `width` children, the binary inner child with the largest
//! surface area (ties: the first in child order), replacing it in place by its two children.
//! Wide leaves are the binary leaves.

use super::{area, Prepared};
use crate::BuildError;
use bvhq_core::wide::WIDTHS;
use bvhq_core::{NodeKind, WideBvh};

/// The greedy collapse of `bvh` to `width` (2, 4 or 8). Recorded as
/// `{"collapse": "greedy", "width": W, "leaf_limit": L}` with L the largest binary leaf.
pub fn greedy(bvh: &bvhq_core::Bvh, width: u32) -> Result<WideBvh, BuildError> {
    if !WIDTHS.contains(&width) {
        return Err(crate::params::invalid("collapse", "width", width, "must be 2, 4 or 8"));
    }
    let prep = Prepared::of(bvh)?;
    let record = serde_json::json!({ "collapse": "greedy", "width": width, "leaf_limit": prep.largest_leaf });
    Ok(prep.emit(width, record, |p, b| {
        let NodeKind::Inner { left, right } = p.bvh.nodes[b as usize].kind else { return None };
        let mut kids = vec![left, right];
        while kids.len() < width as usize {
            let mut best: Option<(usize, f64)> = None;
            for (i, &k) in kids.iter().enumerate() {
                let n = &p.bvh.nodes[k as usize];
                if !n.is_leaf() {
                    let a = area(&n.bounds);
                    if !matches!(best, Some((_, ba)) if a <= ba) {
                        best = Some((i, a));
                    }
                }
            }
            let Some((i, _)) = best else { break };
            let Some([l, r]) = p.bvh.nodes[kids[i] as usize].children() else { unreachable!() };
            kids[i] = l;
            kids.insert(i + 1, r);
        }
        Some(kids)
    }))
}
