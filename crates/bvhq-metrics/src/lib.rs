//! bvhq-metrics: the quality metrics of Aila, Karras & Laine 2013.
//!
//! - [`sah`]: surface area heuristic cost (C_inn = 1.2, C_tri = 1.0), and tree statistics,
//! - [`epo`]: end-point overlap (Eq. 3), exact, with split references, plus a Monte Carlo
//!   estimate; built on [`clip`] (triangle ∩ box area),
//! - [`lcv`]: leaf count variability, the standard deviation of leaves visited per ray.

pub mod clip;
pub mod epo;
pub mod lcv;
pub mod sah;

/// Cost constants shared by SAH and EPO; the defaults are the paper's.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CostModel {
    pub c_inn: f64,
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
    pub cost: CostModel,
    pub sah: f64,
    pub sah_inner: f64,
    pub sah_leaf: f64,
    pub stats: sah::TreeStats,
}

/// Computes [`TreeMetrics`] for `bvh` over `scene`.
pub fn tree_metrics(bvh: &bvhq_core::Bvh, _scene: &bvhq_core::Scene, cost: CostModel) -> TreeMetrics {
    let parts = sah::sah_parts(bvh, cost);
    TreeMetrics {
        cost,
        sah: parts.inner + parts.leaf,
        sah_inner: parts.inner,
        sah_leaf: parts.leaf,
        stats: sah::tree_stats(bvh),
    }
}
