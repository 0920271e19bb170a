//! Shared by the benches, the split_report and build_one examples and the split-builder
//! tests: the SAH of a tree computed directly (bvhq-metrics depends on this crate, so it
//! cannot be used here), and where the shared scenes are.

use bvhq_core::{Bvh, NodeKind};

/// SAH with C_inn 1.2, C_tri 1.0, distinct triangles per leaf.
#[allow(dead_code)] // not every target that includes this module scores trees
pub fn sah(bvh: &Bvh) -> f64 {
    let mut total = 0.0;
    for n in &bvh.nodes {
        let a = n.bounds.surface_area_f64();
        match n.kind {
            NodeKind::Inner { .. } => total += 1.2 * a,
            NodeKind::Leaf { .. } => {
                let mut ids: Vec<u32> = bvh.leaf_refs(n).iter().map(|r| r.tri).collect();
                ids.sort_unstable();
                ids.dedup();
                total += a * ids.len() as f64;
            }
        }
    }
    total / bvh.root().bounds.surface_area_f64()
}

/// The shared scenes folder: `$BVHQ_SHARED/scenes`, else `../shared/scenes` beside the
/// repository.
#[allow(dead_code)] // not every target that includes this module loads shared scenes
pub fn shared_scenes() -> std::path::PathBuf {
    match std::env::var("BVHQ_SHARED") {
        Ok(s) => std::path::PathBuf::from(s).join("scenes"),
        Err(_) => concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/scenes").into(),
    }
}
