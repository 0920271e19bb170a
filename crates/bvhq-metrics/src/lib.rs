//! bvhq-metrics: the quality metrics of Aila, Karras & Laine 2013.
//!
//! - [`sah`]: surface area heuristic cost (C_inn = 1.2, C_tri = 1.0), and tree statistics,
//! - [`epo`]: end-point overlap (Eq. 3), exact, with split references, plus a Monte Carlo
//!   estimate; built on [`clip`] (triangle ∩ box area, the core's clipper),
//! - [`lcv`]: leaf count variability, the standard deviation of leaves visited per ray,
//! - [`ray_weighted`]: beyond the paper, the SAH and EPO weighted by a sample of traced rays
//!   (RSAH, REPO, after Bittner & Havran's ray distribution heuristics),
//! - [`wide`]: SAH and EPO of wide (4-/8-wide) trees, one C_inn per wide-node visit.
//!
//! All metrics are in f64 and normalised as in the paper: SAH by the root box's area, EPO by
//! the scene's total triangle area A(S); both weight inner nodes by C_inn and triangle tests by
//! C_tri ([`CostModel`], 1.2 and 1.0 by default).
//!
//! ```
//! use bvhq_metrics::{tree_metrics, CostModel};
//!
//! let scene = bvhq_scenes::open_scene("zoo:city:2000:1")?;
//! let cost = CostModel::default();
//! let sah_tree = bvhq_build::make_builder("sweep_sah", &[])?.build(&scene)?;
//! let lbvh = bvhq_build::make_builder("lbvh", &[])?.build(&scene)?;
//! let (a, b) = (tree_metrics(&sah_tree, &scene, cost), tree_metrics(&lbvh, &scene, cost));
//! // The SAH and EPO are sums of their inner-node and leaf terms (Eq. 1 and Eq. 3).
//! assert!((a.sah - (a.sah_inner + a.sah_leaf)).abs() <= 1e-9 * a.sah);
//! assert!((a.epo - (a.epo_inner + a.epo_leaf)).abs() <= 1e-9 * a.epo);
//! // A top-down SAH build beats one triangle per Morton leaf on the SAH it minimises.
//! assert!(a.sah < b.sah, "sweep_sah {} vs lbvh {}", a.sah, b.sah);
//! println!("SAH {:.1} vs {:.1}, EPO {:.1} vs {:.1}", a.sah, b.sah, a.epo, b.epo);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

#![forbid(unsafe_code)]
#![deny(missing_docs)]

pub mod clip;
pub mod epo;
pub mod lcv;
pub mod ray_weighted;
pub mod sah;
pub mod wide;

/// Cost constants shared by SAH and EPO; the defaults are the paper's.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CostModel {
    /// C_inn: cost of visiting an inner node (two ray–box tests); 1.2 in the paper.
    pub c_inn: f64,
    /// C_tri: cost of one ray–triangle test; 1.0 in the paper.
    pub c_tri: f64,
}

impl Default for CostModel {
    fn default() -> Self {
        CostModel { c_inn: bvhq_core::C_INN, c_tri: bvhq_core::C_TRI }
    }
}

/// Every scene-independent and scene-dependent metric of a tree, as printed by
/// `bvhq metrics` and stored in results. LCV needs rays and is measured by the tracer.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TreeMetrics {
    /// The cost constants the SAH and EPO were computed with.
    pub cost: CostModel,
    /// SAH cost (Eq. 1 of the paper) = `sah_inner + sah_leaf`, normalised by the root's area.
    pub sah: f64,
    /// The inner-node terms of the SAH: C_inn · Σ A(n) / A(root).
    pub sah_inner: f64,
    /// The leaf terms of the SAH: C_tri · Σ A(l) · T(l) / A(root), T the distinct triangles.
    pub sah_leaf: f64,
    /// EPO (Eq. 3 of the paper, exact: [`epo::end_point_overlap`]) = `epo_inner + epo_leaf`.
    #[serde(default)]
    pub epo: f64,
    /// The inner-node terms of EPO.
    #[serde(default)]
    pub epo_inner: f64,
    /// The leaf terms of EPO.
    #[serde(default)]
    pub epo_leaf: f64,
    /// Eq. 2 of the paper: the EPO sum without removing each node's own geometry.
    #[serde(default)]
    pub eq2: f64,
    /// Size and shape of the tree.
    pub stats: sah::TreeStats,
}

/// Computes [`TreeMetrics`] for `bvh` over `scene` (EPO included: seconds for millions of
/// triangles; see [`tree_metrics_with_progress`]).
pub fn tree_metrics(bvh: &bvhq_core::Bvh, scene: &bvhq_core::Scene, cost: CostModel) -> TreeMetrics {
    tree_metrics_with_progress(bvh, scene, cost, None)
}

/// [`tree_metrics`] reporting the progress of the EPO computation (in nodes).
pub fn tree_metrics_with_progress(
    bvh: &bvhq_core::Bvh,
    scene: &bvhq_core::Scene,
    cost: CostModel,
    progress: Option<epo::Progress>,
) -> TreeMetrics {
    let parts = sah::sah_parts(bvh, cost);
    let e = epo::end_point_overlap(bvh, scene, cost, progress);
    TreeMetrics {
        cost,
        sah: parts.inner + parts.leaf,
        sah_inner: parts.inner,
        sah_leaf: parts.leaf,
        epo: e.total,
        epo_inner: e.inner,
        epo_leaf: e.leaf,
        eq2: e.eq2_total,
        stats: sah::tree_stats(bvh),
    }
}
