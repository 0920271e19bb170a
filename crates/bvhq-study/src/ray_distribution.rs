//! Beyond the paper: the ray-distribution metrics of every tree (RSAH, RSAH_open, REPO;
//! [`bvhq_metrics::ray_weighted`]) and the SAH's ray model measured against the study's rays.
//!
//! The SAH assumes uniformly distributed lines through the root box, so that
//! P(hit child | hit parent) = SA(child)/SA(parent). The study's rays start on surfaces and
//! leave the scene; where they depart from that model the SAH (and the EPO, which weighs
//! surface area uniformly) can fail even at predicting counted work. The metrics here use a
//! *separate* sample of the study's rays — the same generator and kind, the seed plus
//! [`crate::runner::StudyConfig::metric_ray_seed_offset`] and width and height divided by
//! [`crate::runner::StudyConfig::metric_ray_divisor`] (a quarter of the rays by default) — so
//! that the rays that are timed are never the rays the metrics are computed from. Closest hits
//! for the clipped segments come from tracing that sample with the scalar kernel on the same
//! tree (for any-hit kinds, the first occluder found).
//!
//! Per scene, [`ray_model_rows`] takes the `binned_sah` tree (else the first builder in
//! name order) and states how far the sample departs from the SAH's model: the correlation of
//! the SAH's conditional probabilities with the measured ones, the fraction of rays that miss
//! the root box and that meet no leaf before their hit, and a one-line verdict.

use crate::record::ResultRow;
use bvhq_core::{Bvh, Scene};
use bvhq_metrics::ray_weighted::{
    node_ray_counts, ray_weighted_metrics, sah_probability_agreement, RayWeightedMetrics, SampledRay,
};
use bvhq_metrics::CostModel;
use bvhq_trace::{trace_scalar, RayParams, RaySet, TraceLayout};
use serde::{Deserialize, Serialize};

/// The generation parameters of the metric sample: `timed` with the seed plus `seed_offset`
/// and width and height divided by `divisor` (at least one pixel).
pub fn metric_ray_params(timed: &RayParams, seed_offset: u64, divisor: u32) -> RayParams {
    let d = divisor.max(1);
    RayParams {
        seed: timed.seed.wrapping_add(seed_offset),
        width: (timed.width / d).max(1),
        height: (timed.height / d).max(1),
        ..timed.clone()
    }
}

/// The sample's rays with the hits of the scalar kernel on `layout`.
pub fn sampled_rays(layout: &TraceLayout, rays: &RaySet) -> Vec<SampledRay> {
    let res = trace_scalar(layout, rays, false);
    rays.rays
        .iter()
        .zip(&res.hits)
        .map(|(r, h)| SampledRay {
            org: r.org,
            dir: r.dir,
            t_min: r.t_min,
            t_max: r.t_max,
            hit: h.is_hit().then_some((h.t, h.tri)),
        })
        .collect()
}

/// What the study records per tree from the metric sample.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RayDistributionCell {
    /// RSAH, RSAH_open, REPO and the miss fractions.
    pub metrics: RayWeightedMetrics,
    /// Correlation over the children of inner nodes of SA(child)/SA(parent) with the measured
    /// ratio (unclipped segments); NaN when undefined.
    pub sah_ratio_r: f64,
}

/// The ray-distribution metrics of `bvh` (traced as `layout`) for the sample `rays`.
pub fn ray_distribution_cell(
    bvh: &Bvh,
    scene: &Scene,
    layout: &TraceLayout,
    rays: &RaySet,
    cost: CostModel,
) -> Result<RayDistributionCell, String> {
    let sample = sampled_rays(layout, rays);
    let metrics = ray_weighted_metrics(bvh, scene, &sample, cost).map_err(|e| format!("{}: {e}", scene.name))?;
    let counts = node_ray_counts(bvh, &sample);
    let agree = sah_probability_agreement(bvh, &counts.open);
    Ok(RayDistributionCell { metrics, sah_ratio_r: agree.correlation })
}

/// Above this fraction of the sample missing the root box or meeting no leaf, the ray model
/// departs strongly: those rays cost work the SAH does not count, or none it does.
pub const MISS_FRACTION_STRONG: f64 = 0.3;
/// Below this correlation of the SAH's conditional probabilities with the measured ones (and
/// no strong departure) the ray model departs. The correlation alone never makes a strong
/// departure: rays that start on surfaces inside the scene (diffuse, shadow, AO) meet every box
/// around their origin whatever its area, so even a closed scanned model, whose metrics predict
/// its times well, correlates at 0.2–0.4.
pub const RATIO_R_WEAK: f64 = 0.8;

/// The SAH's ray model measured on one scene.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RayModelRow {
    /// Scene name.
    pub scene: String,
    /// The tree measured (`binned_sah` when present).
    pub builder: String,
    /// Rays in the metric sample.
    pub rays: Option<u64>,
    /// [`RayDistributionCell::sah_ratio_r`].
    pub sah_ratio_r: Option<f64>,
    /// Fraction of the sample missing the root box.
    pub root_miss: Option<f64>,
    /// Fraction of the sample meeting no leaf before its hit.
    pub no_leaf: Option<f64>,
    /// `departs strongly`, `departs` or `close`, with the reason.
    pub verdict: String,
    /// True for `departs strongly`.
    pub strong: bool,
}

/// One verdict from the three numbers (thresholds [`MISS_FRACTION_STRONG`], [`RATIO_R_WEAK`]).
pub fn verdict(ratio_r: Option<f64>, root_miss: Option<f64>, no_leaf: Option<f64>) -> (String, bool) {
    let r = ratio_r.filter(|r| r.is_finite());
    let mut why = Vec::new();
    if let Some(m) = root_miss.filter(|&m| m > MISS_FRACTION_STRONG) {
        why.push(format!("{:.0}% of rays miss the root box", 100.0 * m));
    }
    if let Some(m) = no_leaf.filter(|&m| m > MISS_FRACTION_STRONG) {
        why.push(format!("{:.0}% of rays meet no leaf", 100.0 * m));
    }
    if !why.is_empty() {
        if let Some(r) = r {
            why.push(format!("SA ratios against measured ones r {r:.2}"));
        }
        return (format!("departs strongly: {}", why.join("; ")), true);
    }
    match r {
        None => ("unknown: too few nodes or rays".into(), false),
        Some(r) if r < RATIO_R_WEAK => {
            (format!("departs: SA ratios predict the measured ones loosely (r {r:.2})"), false)
        }
        Some(r) => (format!("close: SA ratios follow the measured ones (r {r:.2})"), false),
    }
}

/// One [`RayModelRow`] per unrotated scene, from its depth-first rows (any kernel: the
/// numbers depend on the tree and the sample only).
pub fn ray_model_rows(rows: &[ResultRow]) -> Vec<RayModelRow> {
    let mut scenes: Vec<&str> =
        rows.iter().filter(|r| r.rotation_deg == 0.0 && r.layout == "depth_first").map(|r| r.scene.as_str()).collect();
    scenes.sort_unstable();
    scenes.dedup();
    let mut out = Vec::new();
    for scene in scenes {
        let mut of: Vec<&ResultRow> = rows
            .iter()
            .filter(|r| {
                r.scene == scene && r.rotation_deg == 0.0 && r.layout == "depth_first" && r.sah_ratio_r.is_some()
            })
            .collect();
        if of.is_empty() {
            continue;
        }
        of.sort_by(|a, b| {
            (a.builder != "binned_sah", &a.builder, &a.kernel).cmp(&(b.builder != "binned_sah", &b.builder, &b.kernel))
        });
        let r = of[0];
        let ratio = r.sah_ratio_r.filter(|x| x.is_finite());
        let (verdict, strong) = verdict(ratio, r.metric_root_miss, r.metric_no_leaf);
        out.push(RayModelRow {
            scene: scene.to_string(),
            builder: r.builder.clone(),
            rays: r.metric_rays,
            sah_ratio_r: ratio,
            root_miss: r.metric_root_miss,
            no_leaf: r.metric_no_leaf,
            verdict,
            strong,
        });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metric_sample_is_another_seed_and_a_quarter_of_the_pixels() {
        let timed = RayParams { width: 256, height: 192, seed: 1, ..RayParams::default() };
        let m = metric_ray_params(&timed, 1000, 2);
        assert_eq!((m.width, m.height, m.seed, m.spp, m.kind), (128, 96, 1001, timed.spp, timed.kind));
        let tiny = metric_ray_params(&RayParams { width: 1, height: 1, ..timed.clone() }, 1000, 2);
        assert_eq!((tiny.width, tiny.height), (1, 1));
    }

    #[test]
    fn verdicts() {
        // a low correlation alone is no strong departure (rays starting inside boxes)
        let (v, strong) = verdict(Some(0.3), Some(0.0), Some(0.1));
        assert!(!strong && v.starts_with("departs:"), "{v}");
        let (v, strong) = verdict(Some(0.9), Some(0.4), Some(0.0));
        assert!(strong && v.contains("40% of rays miss the root box") && v.contains("r 0.90"), "{v}");
        let (v, strong) = verdict(Some(0.95), Some(0.0), Some(0.55));
        assert!(strong && v.contains("55% of rays meet no leaf"), "{v}");
        let (v, strong) = verdict(Some(0.7), Some(0.0), Some(0.0));
        assert!(!strong && v.starts_with("departs:"), "{v}");
        assert!(verdict(Some(0.9), Some(0.0), Some(0.0)).0.starts_with("close"));
        assert!(verdict(None, None, None).0.starts_with("unknown"));
    }

    #[test]
    fn ray_model_rows_take_binned_sah() {
        let mut a = ResultRow::example();
        a.builder = "lbvh".into();
        a.sah_ratio_r = Some(0.99);
        let mut b = ResultRow::example();
        b.builder = "binned_sah".into();
        b.sah_ratio_r = Some(0.2);
        b.metric_no_leaf = Some(0.5);
        let rows = ray_model_rows(&[a, b]);
        assert_eq!(rows.len(), 1);
        assert_eq!((rows[0].builder.as_str(), rows[0].sah_ratio_r, rows[0].strong), ("binned_sah", Some(0.2), true));
    }
}
