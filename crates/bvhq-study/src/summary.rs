//! From result rows to the paper's tables: per-scene correlations and fits (Table 1), their
//! aggregate over scenes with fixed weights (Table 2, §4.3), the rotated study (§4.4), the
//! top-down analysis (§5) and the layout test (§6).
//!
//! The paper's correlations are in-sample: each blend is fitted on the builders it is scored
//! on, and the models are nested, so SAH ≤ SAH+EPO ≤ SAH+EPO+LCV by construction. Beside them
//! this module computes what holds out of sample ([`validation_rows`]): leave-one-builder-out
//! predictions of each model (the centred fit with a free intercept and the uncentred one
//! without), leave-one-scene-out fixed weights (the honest form of §4.3) and a bootstrap
//! interval of every in-sample correlation; and why ([`work_fits`]): time regressed on the
//! counted work (inner visits, leaf visits, triangle tests), each metric's correlation with
//! that work, and an SAH whose C_inn / C_tri ratio comes from the fitted per-operation costs.

use crate::analysis::{best_blend, best_fixed_weights, combine, pearson, Blend, SceneSamples};
use crate::record::ResultRow;
use crate::validation::{bootstrap_interval, leave_one_out, nnls, ols, CrossValidation, LinearFit};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// The paper's fixed weights (§4.3): scalar α = 0.71; SIMD α = 0.14, β = 0.76.
pub const PAPER_FIXED_SCALAR: [f64; 3] = [0.29, 0.71, 0.0];
pub const PAPER_FIXED_SIMD: [f64; 3] = [0.10, 0.14, 0.76];

/// One scene × rotation × kernel: the builders' samples and what predicts them.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SceneFit {
    pub scene: String,
    pub triangles: u64,
    pub rotation_deg: f64,
    pub kernel: String,
    pub builders: Vec<String>,
    pub ns_per_ray: Vec<f64>,
    /// Relative measurement spread per builder: (q3 − q1) / median.
    pub rel_spread: Vec<f64>,
    pub sah: Vec<f64>,
    pub epo: Vec<f64>,
    pub lcv: Vec<f64>,
    /// Per builder: the optimiser kept its start tree (its own result was worse).
    #[serde(default)]
    pub kept_start_tree: Vec<bool>,
    pub corr_sah: Option<f64>,
    /// Best (1−α)·SAH + α·EPO: weights [1−α, α].
    pub sah_epo: Option<Blend>,
    /// Best (1−α−β)·SAH + α·EPO + β·LCV: weights [1−α−β, α, β].
    pub sah_epo_lcv: Option<Blend>,
    /// Counted work per ray (scalar kernel counters): inner nodes visited, leaves visited,
    /// triangles tested.
    #[serde(default)]
    pub inner_visited: Vec<f64>,
    #[serde(default)]
    pub leaves_visited: Vec<f64>,
    #[serde(default)]
    pub triangles_tested: Vec<f64>,
    /// SAH's inner-node and leaf parts (`None` for rows written before they were recorded).
    #[serde(default)]
    pub sah_inner: Vec<Option<f64>>,
    #[serde(default)]
    pub sah_leaf: Vec<Option<f64>>,
}

impl SceneFit {
    pub fn samples(&self) -> usize {
        self.builders.len()
    }
}

#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct Aggregate {
    pub kernel: String,
    pub scenes: usize,
    pub mean_sah: Option<f64>,
    pub min_sah: Option<f64>,
    pub mean_sah_epo: Option<f64>,
    pub min_sah_epo: Option<f64>,
    pub mean_sah_epo_lcv: Option<f64>,
    pub min_sah_epo_lcv: Option<f64>,
    pub mean_alpha: Option<f64>,
    /// Best fixed weights shared by all scenes ([SAH, EPO] for scalar, [SAH, EPO, LCV] for
    /// SIMD) and the mean correlation they give.
    pub fixed: Option<Blend>,
    /// Mean correlation with the paper's fixed weights.
    pub paper_fixed_mean: Option<f64>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RotationRow {
    pub builder: String,
    pub scenes: usize,
    /// Mean over scenes of rotated / original.
    pub ns_ratio: f64,
    pub sah_ratio: f64,
    pub epo_ratio: f64,
    /// The composite (1−ᾱ)·SAH + ᾱ·EPO ratio, ᾱ the mean per-scene α of the unrotated scenes.
    pub predicted_ratio: f64,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TopDownRow {
    pub builder: String,
    pub scenes: usize,
    /// Mean over scenes of ((ns/ray)/SAH) relative to sweep_sah's, scalar kernel.
    pub ns_per_sah_vs_sweep: Option<f64>,
    pub epo_vs_lbvh: Option<f64>,
    pub lcv_vs_lbvh: Option<f64>,
    /// SAH relative to the lowest SAH of any non-splitting builder in the scene.
    pub sah_vs_best: Option<f64>,
    /// Scalar ns/ray ÷ SIMD ns/ray.
    pub simd_speedup: Option<f64>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct LayoutRow {
    pub builder: String,
    pub kernel: String,
    pub scenes: usize,
    /// Mean over scenes of permuted / depth-first ns/ray.
    pub ratio: f64,
    pub min_ratio: f64,
    pub max_ratio: f64,
}

#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct Summary {
    pub fits: Vec<SceneFit>,
    pub aggregates: Vec<Aggregate>,
    pub rotation: Vec<RotationRow>,
    pub top_down: Vec<TopDownRow>,
    pub layout: Vec<LayoutRow>,
    /// Out-of-sample statistics, one row per scene × rotation × kernel × model.
    #[serde(default)]
    pub validation: Vec<ValidationRow>,
    /// Their means over the unrotated scenes, per kernel × model.
    #[serde(default)]
    pub validation_means: Vec<ValidationMean>,
    /// Time explained by counted work, per scene × rotation × kernel.
    #[serde(default)]
    pub work: Vec<WorkFit>,
    /// One work-to-time fit per kernel over every unrotated scene.
    #[serde(default)]
    pub work_global: Vec<GlobalWorkFit>,
}

fn mean(v: &[f64]) -> Option<f64> {
    if v.is_empty() {
        None
    } else {
        Some(v.iter().sum::<f64>() / v.len() as f64)
    }
}

fn min(v: &[f64]) -> Option<f64> {
    v.iter().copied().reduce(f64::min)
}

/// Rows of the main (depth-first layout) measurement.
fn main_rows(rows: &[ResultRow]) -> impl Iterator<Item = &ResultRow> {
    rows.iter().filter(|r| r.layout == "depth_first")
}

/// Fits per scene × rotation × kernel.
pub fn scene_fits(rows: &[ResultRow]) -> Vec<SceneFit> {
    let mut groups: BTreeMap<(String, u64, String), Vec<&ResultRow>> = BTreeMap::new();
    for r in main_rows(rows) {
        groups.entry((r.scene.clone(), r.rotation_deg.to_bits(), r.kernel.clone())).or_default().push(r);
    }
    groups
        .into_iter()
        .map(|((scene, rot, kernel), rs)| {
            let ns: Vec<f64> = rs.iter().map(|r| r.ns_per_ray).collect();
            let sah: Vec<f64> = rs.iter().map(|r| r.sah).collect();
            let epo: Vec<f64> = rs.iter().map(|r| r.epo).collect();
            let lcv: Vec<f64> = rs.iter().map(|r| r.lcv).collect();
            SceneFit {
                scene,
                triangles: rs[0].triangles,
                rotation_deg: f64::from_bits(rot),
                kernel,
                builders: rs.iter().map(|r| r.builder.clone()).collect(),
                kept_start_tree: rs.iter().map(|r| r.kept_start_tree).collect(),
                rel_spread: rs.iter().map(|r| (r.ns_per_ray_q3 - r.ns_per_ray_q1) / r.ns_per_ray.max(1e-300)).collect(),
                corr_sah: pearson(&ns, &sah),
                sah_epo: best_blend(&ns, &[&sah, &epo]),
                sah_epo_lcv: best_blend(&ns, &[&sah, &epo, &lcv]),
                ns_per_ray: ns,
                sah,
                epo,
                lcv,
                inner_visited: rs.iter().map(|r| r.mean_inner_visited).collect(),
                leaves_visited: rs.iter().map(|r| r.mean_leaves_visited).collect(),
                triangles_tested: rs.iter().map(|r| r.mean_triangles_tested).collect(),
                sah_inner: rs.iter().map(|r| r.sah_inner).collect(),
                sah_leaf: rs.iter().map(|r| r.sah_leaf).collect(),
            }
        })
        .collect()
}

fn aggregate(fits: &[SceneFit], kernel: &str) -> Aggregate {
    let f: Vec<&SceneFit> = fits.iter().filter(|f| f.kernel == kernel && f.rotation_deg == 0.0).collect();
    let c_sah: Vec<f64> = f.iter().filter_map(|f| f.corr_sah).collect();
    let c_se: Vec<f64> = f.iter().filter_map(|f| f.sah_epo.as_ref().map(|b| b.correlation)).collect();
    let c_sel: Vec<f64> = f.iter().filter_map(|f| f.sah_epo_lcv.as_ref().map(|b| b.correlation)).collect();
    let alphas: Vec<f64> = f.iter().filter_map(|f| f.sah_epo.as_ref().map(|b| b.weights[1])).collect();
    // The paper fixes α for its scalar kernel and α, β for SIMD; the throughput kernel is a
    // scalar kernel (one thread, rays interleaved) and is treated as one.
    let simd = kernel == "simd";
    let samples: Vec<SceneSamples> = f
        .iter()
        .map(|f| SceneSamples {
            x: &f.ns_per_ray,
            columns: if simd { vec![&f.sah, &f.epo, &f.lcv] } else { vec![&f.sah, &f.epo] },
        })
        .collect();
    let k = if simd { 3 } else { 2 };
    let paper: Vec<f64> = if simd { PAPER_FIXED_SIMD.to_vec() } else { PAPER_FIXED_SCALAR[..2].to_vec() };
    let paper_rs: Vec<f64> = samples.iter().filter_map(|s| pearson(s.x, &combine(&s.columns, &paper))).collect();
    Aggregate {
        kernel: kernel.to_string(),
        scenes: f.len(),
        mean_sah: mean(&c_sah),
        min_sah: min(&c_sah),
        mean_sah_epo: mean(&c_se),
        min_sah_epo: min(&c_se),
        mean_sah_epo_lcv: mean(&c_sel),
        min_sah_epo_lcv: min(&c_sel),
        mean_alpha: mean(&alphas),
        fixed: best_fixed_weights(&samples, k, if simd { 50 } else { 100 }),
        paper_fixed_mean: mean(&paper_rs),
    }
}

/// Look-up of one row by (scene, rotation, builder, kernel) in the main layout.
fn index(rows: &[ResultRow]) -> BTreeMap<(String, u64, String, String), &ResultRow> {
    main_rows(rows)
        .map(|r| ((r.scene.clone(), r.rotation_deg.to_bits(), r.builder.clone(), r.kernel.clone()), r))
        .collect()
}

/// Original EPO below which a scene is left out of the mean rotated ÷ original EPO ratio.
pub const MIN_EPO_FOR_RATIO: f64 = 1e-3;

/// Rotated ÷ original: (ns/ray, SAH, EPO, composite prediction).
type Ratios = (f64, f64, f64, f64);

fn rotation(rows: &[ResultRow], fits: &[SceneFit]) -> Vec<RotationRow> {
    let idx = index(rows);
    let mut per_builder: BTreeMap<String, Vec<Ratios>> = BTreeMap::new();
    let alpha = mean(
        &fits
            .iter()
            .filter(|f| f.kernel == "simd" && f.rotation_deg == 0.0)
            .filter_map(|f| f.sah_epo.as_ref().map(|b| b.weights[1]))
            .collect::<Vec<_>>(),
    )
    .unwrap_or(0.5);
    for ((scene, rot, builder, kernel), r) in &idx {
        if f64::from_bits(*rot) == 0.0 || kernel != "simd" {
            continue;
        }
        if let Some(base) = idx.get(&(scene.clone(), 0f64.to_bits(), builder.clone(), kernel.clone())) {
            let pred = |x: &ResultRow| (1.0 - alpha) * x.sah + alpha * x.epo;
            per_builder.entry(builder.clone()).or_default().push((
                r.ns_per_ray / base.ns_per_ray,
                r.sah / base.sah,
                // A ratio to an EPO of (nearly) zero says nothing (e.g. `sizes`, whose ground
                // leaves hold no foreign geometry): such scenes are left out of the EPO mean.
                if base.epo >= MIN_EPO_FOR_RATIO { r.epo / base.epo } else { f64::NAN },
                pred(r) / pred(base),
            ));
        }
    }
    let mut per_builder: Vec<(String, Vec<Ratios>)> = per_builder.into_iter().collect();
    per_builder.sort_by_key(|(b, _)| (crate::store::builder_order(b), b.clone()));
    per_builder
        .into_iter()
        .map(|(builder, v)| RotationRow {
            builder,
            scenes: v.len(),
            ns_ratio: mean(&v.iter().map(|x| x.0).collect::<Vec<_>>()).unwrap_or(f64::NAN),
            sah_ratio: mean(&v.iter().map(|x| x.1).collect::<Vec<_>>()).unwrap_or(f64::NAN),
            epo_ratio: mean(&v.iter().map(|x| x.2).filter(|r| r.is_finite()).collect::<Vec<_>>()).unwrap_or(f64::NAN),
            predicted_ratio: mean(&v.iter().map(|x| x.3).collect::<Vec<_>>()).unwrap_or(f64::NAN),
        })
        .collect()
}

fn top_down(rows: &[ResultRow]) -> Vec<TopDownRow> {
    let idx = index(rows);
    let mut scenes: Vec<String> = main_rows(rows).filter(|r| r.rotation_deg == 0.0).map(|r| r.scene.clone()).collect();
    scenes.sort();
    scenes.dedup();
    let mut builders: Vec<String> = main_rows(rows).map(|r| r.builder.clone()).collect();
    crate::store::sort_builders(&mut builders);
    let get =
        |s: &str, b: &str, k: &str| idx.get(&(s.to_string(), 0f64.to_bits(), b.to_string(), k.to_string())).copied();
    builders
        .iter()
        .map(|b| {
            let (mut nps, mut epo, mut lcv, mut sah, mut spd) = (vec![], vec![], vec![], vec![], vec![]);
            for s in &scenes {
                let (Some(r), sweep, lbvh) =
                    (get(s, b, "scalar"), get(s, "sweep_sah", "scalar"), get(s, "lbvh", "scalar"))
                else {
                    continue;
                };
                if let Some(sw) = sweep {
                    nps.push((r.ns_per_ray / r.sah) / (sw.ns_per_ray / sw.sah));
                }
                if let Some(l) = lbvh {
                    if l.epo > 0.0 {
                        epo.push(r.epo / l.epo);
                    }
                }
                if let (Some(rs), Some(ls)) = (get(s, b, "simd"), lbvh.and_then(|_| get(s, "lbvh", "simd"))) {
                    if ls.lcv > 0.0 {
                        lcv.push(rs.lcv / ls.lcv);
                    }
                }
                let best = main_rows(rows)
                    .filter(|x| {
                        x.scene == *s && x.rotation_deg == 0.0 && x.kernel == "scalar" && x.duplicate_fraction == 0.0
                    })
                    .map(|x| x.sah)
                    .reduce(f64::min);
                if let Some(best) = best {
                    sah.push(r.sah / best);
                }
                if let Some(rs) = get(s, b, "simd") {
                    spd.push(r.ns_per_ray / rs.ns_per_ray);
                }
            }
            TopDownRow {
                builder: b.clone(),
                scenes: sah.len(),
                ns_per_sah_vs_sweep: mean(&nps),
                epo_vs_lbvh: mean(&epo),
                lcv_vs_lbvh: mean(&lcv),
                sah_vs_best: mean(&sah),
                simd_speedup: mean(&spd),
            }
        })
        .collect()
}

fn layout(rows: &[ResultRow]) -> Vec<LayoutRow> {
    let idx = index(rows);
    let mut per: BTreeMap<(String, String), Vec<f64>> = BTreeMap::new();
    for r in rows.iter().filter(|r| r.layout == "permuted") {
        if let Some(base) = idx.get(&(r.scene.clone(), r.rotation_deg.to_bits(), r.builder.clone(), r.kernel.clone())) {
            per.entry((r.builder.clone(), r.kernel.clone())).or_default().push(r.ns_per_ray / base.ns_per_ray);
        }
    }
    let mut per: Vec<((String, String), Vec<f64>)> = per.into_iter().collect();
    per.sort_by_key(|((b, k), _)| (crate::store::builder_order(b), b.clone(), k.clone()));
    per.into_iter()
        .map(|((builder, kernel), v)| LayoutRow {
            builder,
            kernel,
            scenes: v.len(),
            ratio: mean(&v).unwrap_or(f64::NAN),
            min_ratio: min(&v).unwrap_or(f64::NAN),
            max_ratio: v.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        })
        .collect()
}

/// Everything the report shows, computed from rows alone.
pub fn summarise(rows: &[ResultRow]) -> Summary {
    let fits = scene_fits(rows);
    let mut kernels: Vec<String> = main_rows(rows).map(|r| r.kernel.clone()).collect();
    kernels.sort();
    kernels.dedup();
    let validation = validation_rows(&fits);
    let (work, work_global) = work_fits(&fits, &kernels);
    Summary {
        aggregates: kernels.iter().map(|k| aggregate(&fits, k)).collect(),
        rotation: rotation(rows, &fits),
        top_down: top_down(rows),
        layout: layout(rows),
        validation_means: validation_means(&validation, &kernels),
        validation,
        work,
        work_global,
        fits,
    }
}

/// The nested models of the paper's Table 2, by the metric columns they use (SAH; SAH, EPO;
/// SAH, EPO, LCV).
pub const MODELS: [&str; 3] = ["SAH", "SAH+EPO", "SAH+EPO+LCV"];

/// Bootstrap resamples (of builders) for the interval of each in-sample correlation, and their
/// seed: the intervals are a deterministic function of the rows.
pub const BOOTSTRAP_RESAMPLES: usize = 1000;
pub const BOOTSTRAP_SEED: u64 = 2013;

/// Grid steps of the fixed-weight search (`best_fixed_weights`) for two and three columns, as
/// in Table 2's fixed weights.
fn fixed_grid(k: usize) -> usize {
    if k == 2 {
        100
    } else {
        50
    }
}

fn model_columns(f: &SceneFit, model: usize) -> Vec<&[f64]> {
    [f.sah.as_slice(), f.epo.as_slice(), f.lcv.as_slice()][..model + 1].to_vec()
}

/// The in-sample correlation of a model: Pearson for SAH alone, the exact best blend otherwise.
fn in_sample_correlation(x: &[f64], columns: &[&[f64]]) -> Option<f64> {
    if columns.len() == 1 {
        pearson(x, columns[0])
    } else {
        best_blend(x, columns).map(|b| b.correlation)
    }
}

fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

/// One model's statistics on one scene × rotation × kernel. `in_sample_*` and `fixed_in_sample_r`
/// score weights on the builders (scenes) they were fitted on; every other column scores a
/// prediction of builders (a scene) left out of the fit.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ValidationRow {
    pub scene: String,
    pub rotation_deg: f64,
    pub kernel: String,
    /// `SAH`, `SAH+EPO` or `SAH+EPO+LCV`.
    pub model: String,
    pub builders: usize,
    /// In-sample: the correlation of Table 1 (the best non-negative blend on these builders).
    pub in_sample_r: Option<f64>,
    /// Percentile bootstrap 95% interval of `in_sample_r`, builders resampled with replacement
    /// and the blend refitted on each resample ([`BOOTSTRAP_RESAMPLES`], [`BOOTSTRAP_SEED`]).
    pub in_sample_r_ci_low: Option<f64>,
    pub in_sample_r_ci_high: Option<f64>,
    /// Leave-one-builder-out, centred fit ns ≈ a·SAH + b·EPO + c·LCV + d (a, b, c ≥ 0, d
    /// free): correlation of the predictions with the measurements, and their mean absolute
    /// percentage error.
    pub loo_centred_r: Option<f64>,
    pub loo_centred_mape: Option<f64>,
    /// Leave-one-builder-out, uncentred fit (no intercept: Wodniok's form).
    pub loo_uncentred_r: Option<f64>,
    pub loo_uncentred_mape: Option<f64>,
    /// Fixed weights fitted on all unrotated scenes (this one included), scored on this scene
    /// (in-sample across scenes; §4.3 of the paper). Empty on rotated scenes.
    pub fixed_in_sample_r: Option<f64>,
    /// Fixed weights fitted on every other unrotated scene, scored on this one (leave one
    /// scene out). Empty with a single scene and on rotated scenes.
    pub fixed_out_of_sample_r: Option<f64>,
    /// Those weights (normalised, one per column of the model).
    pub fixed_out_of_sample_weights: Option<Vec<f64>>,
}

impl ValidationRow {
    /// The CSV header of `validation.csv` (documented in docs/formats.md).
    pub const CSV_HEADER: &'static str = "scene,rotation_deg,kernel,model,builders,in_sample_r,in_sample_r_ci_low,\
in_sample_r_ci_high,loo_centred_r,loo_centred_mape,loo_uncentred_r,loo_uncentred_mape,fixed_in_sample_r,\
fixed_out_of_sample_r,fixed_out_of_sample_weights";

    /// One CSV line (text quoted, empty for none, weights joined by `;`).
    pub fn csv_line(&self) -> String {
        let o = |v: Option<f64>| v.map(|x| x.to_string()).unwrap_or_default();
        let q = |t: &str| format!("\"{}\"", t.replace('"', "\"\""));
        let w = self
            .fixed_out_of_sample_weights
            .as_ref()
            .map(|w| w.iter().map(|x| x.to_string()).collect::<Vec<_>>().join(";"))
            .unwrap_or_default();
        [
            q(&self.scene),
            self.rotation_deg.to_string(),
            q(&self.kernel),
            q(&self.model),
            self.builders.to_string(),
            o(self.in_sample_r),
            o(self.in_sample_r_ci_low),
            o(self.in_sample_r_ci_high),
            o(self.loo_centred_r),
            o(self.loo_centred_mape),
            o(self.loo_uncentred_r),
            o(self.loo_uncentred_mape),
            o(self.fixed_in_sample_r),
            o(self.fixed_out_of_sample_r),
            if w.is_empty() { w } else { q(&w) },
        ]
        .join(",")
    }
}

/// The out-of-sample statistics of every scene fit (see [`ValidationRow`]).
pub fn validation_rows(fits: &[SceneFit]) -> Vec<ValidationRow> {
    // Fixed weights per kernel × model: on all unrotated scenes, and leaving each one out.
    let mut fixed_all: BTreeMap<(String, usize), Option<Blend>> = BTreeMap::new();
    let mut fixed_loso: BTreeMap<(String, String, usize), Option<Blend>> = BTreeMap::new();
    let mut kernels: Vec<&str> = fits.iter().map(|f| f.kernel.as_str()).collect();
    kernels.sort_unstable();
    kernels.dedup();
    for kernel in kernels {
        let base: Vec<&SceneFit> = fits.iter().filter(|f| f.kernel == kernel && f.rotation_deg == 0.0).collect();
        for model in 1..MODELS.len() {
            let k = model + 1;
            let samples = |skip: Option<&str>| -> Vec<SceneSamples> {
                base.iter()
                    .filter(|f| Some(f.scene.as_str()) != skip)
                    .map(|f| SceneSamples { x: &f.ns_per_ray, columns: model_columns(f, model) })
                    .collect()
            };
            fixed_all.insert((kernel.to_string(), model), best_fixed_weights(&samples(None), k, fixed_grid(k)));
            if base.len() > 1 {
                for f in &base {
                    let w = best_fixed_weights(&samples(Some(&f.scene)), k, fixed_grid(k));
                    fixed_loso.insert((kernel.to_string(), f.scene.clone(), model), w);
                }
            }
        }
    }
    let mut out = Vec::new();
    for f in fits {
        let x = &f.ns_per_ray;
        for (model, name) in MODELS.iter().enumerate() {
            let cols = model_columns(f, model);
            let ci = bootstrap_interval(x.len(), BOOTSTRAP_RESAMPLES, 0.95, BOOTSTRAP_SEED, |idx| {
                let xr: Vec<f64> = idx.iter().map(|&i| x[i]).collect();
                let cr: Vec<Vec<f64>> = cols.iter().map(|c| idx.iter().map(|&i| c[i]).collect()).collect();
                in_sample_correlation(&xr, &cr.iter().map(|c| c.as_slice()).collect::<Vec<_>>())
            });
            let centred = leave_one_out(x, &cols, |y, c, i| nnls(y, c, i, true));
            let uncentred = leave_one_out(x, &cols, |y, c, i| nnls(y, c, i, false));
            let score = |w: &[f64]| pearson(x, &combine(&cols, w));
            let (fixed_in, fixed_out, fixed_w) = if f.rotation_deg != 0.0 {
                (None, None, None)
            } else if model == 0 {
                // One column: every positive weight is the same predictor.
                (pearson(x, &f.sah), fixed_loso_exists(&fixed_loso, f).then(|| pearson(x, &f.sah)).flatten(), None)
            } else {
                let all = fixed_all.get(&(f.kernel.clone(), model)).cloned().flatten();
                let loso = fixed_loso.get(&(f.kernel.clone(), f.scene.clone(), model)).cloned().flatten();
                (
                    all.and_then(|b| score(&b.weights)),
                    loso.as_ref().and_then(|b| score(&b.weights)),
                    loso.map(|b| b.weights),
                )
            };
            let cv = |c: &Option<CrossValidation>| {
                (c.as_ref().and_then(|c| c.correlation), c.as_ref().and_then(|c| finite(c.mape)))
            };
            let (lc_r, lc_m) = cv(&centred);
            let (lu_r, lu_m) = cv(&uncentred);
            out.push(ValidationRow {
                scene: f.scene.clone(),
                rotation_deg: f.rotation_deg,
                kernel: f.kernel.clone(),
                model: name.to_string(),
                builders: f.samples(),
                in_sample_r: in_sample_correlation(x, &cols),
                in_sample_r_ci_low: ci.map(|c| c.0),
                in_sample_r_ci_high: ci.map(|c| c.1),
                loo_centred_r: lc_r,
                loo_centred_mape: lc_m,
                loo_uncentred_r: lu_r,
                loo_uncentred_mape: lu_m,
                fixed_in_sample_r: fixed_in,
                fixed_out_of_sample_r: fixed_out,
                fixed_out_of_sample_weights: fixed_w,
            });
        }
    }
    out
}

/// Whether the leave-one-scene-out fits exist for this scene (there are other scenes).
fn fixed_loso_exists(loso: &BTreeMap<(String, String, usize), Option<Blend>>, f: &SceneFit) -> bool {
    loso.contains_key(&(f.kernel.clone(), f.scene.clone(), 1))
}

/// Means over the unrotated scenes of every column of [`ValidationRow`], per kernel × model
/// (each mean over the scenes where the value exists).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ValidationMean {
    pub kernel: String,
    pub model: String,
    pub scenes: usize,
    pub in_sample_r: Option<f64>,
    pub in_sample_r_ci_low: Option<f64>,
    pub in_sample_r_ci_high: Option<f64>,
    pub loo_centred_r: Option<f64>,
    pub loo_centred_mape: Option<f64>,
    pub loo_uncentred_r: Option<f64>,
    pub loo_uncentred_mape: Option<f64>,
    pub fixed_in_sample_r: Option<f64>,
    pub fixed_out_of_sample_r: Option<f64>,
}

fn validation_means(rows: &[ValidationRow], kernels: &[String]) -> Vec<ValidationMean> {
    let mut out = Vec::new();
    for kernel in kernels {
        for model in MODELS {
            let v: Vec<&ValidationRow> =
                rows.iter().filter(|r| &r.kernel == kernel && r.model == model && r.rotation_deg == 0.0).collect();
            let m = |get: &dyn Fn(&ValidationRow) -> Option<f64>| {
                mean(&v.iter().filter_map(|r| get(r)).collect::<Vec<_>>())
            };
            out.push(ValidationMean {
                kernel: kernel.clone(),
                model: model.to_string(),
                scenes: v.len(),
                in_sample_r: m(&|r| r.in_sample_r),
                in_sample_r_ci_low: m(&|r| r.in_sample_r_ci_low),
                in_sample_r_ci_high: m(&|r| r.in_sample_r_ci_high),
                loo_centred_r: m(&|r| r.loo_centred_r),
                loo_centred_mape: m(&|r| r.loo_centred_mape),
                loo_uncentred_r: m(&|r| r.loo_uncentred_r),
                loo_uncentred_mape: m(&|r| r.loo_uncentred_mape),
                fixed_in_sample_r: m(&|r| r.fixed_in_sample_r),
                fixed_out_of_sample_r: m(&|r| r.fixed_out_of_sample_r),
            });
        }
    }
    out
}

/// Below this correlation a metric is called wrong about the work, or time said to depart
/// from the work (the diagnosis of [`WorkFit`]).
pub const WORK_THRESHOLD: f64 = 0.9;

/// Time explained by counted work on one scene × rotation × kernel.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WorkFit {
    pub scene: String,
    pub rotation_deg: f64,
    pub kernel: String,
    pub builders: usize,
    /// ns/ray ≈ coef[0]·inner visits + coef[1]·leaf visits + coef[2]·triangle tests +
    /// intercept (ordinary least squares over the builders): ns per operation.
    pub costs: Option<LinearFit>,
    /// The fit scored on the builders it was fitted on (in-sample) …
    pub fit_r: Option<f64>,
    pub fit_mape: Option<f64>,
    /// … and leaving each builder out (out-of-sample).
    pub loo_r: Option<f64>,
    pub loo_mape: Option<f64>,
    /// Correlation of counted work (C_inn·inner + C_tri·triangles per ray, the SAH's own
    /// constants [`bvhq_core::C_INN`], [`bvhq_core::C_TRI`]) with ns/ray.
    pub work_time_r: Option<f64>,
    /// Each metric's correlation with the counted work, and with time.
    pub sah_work_r: Option<f64>,
    pub epo_work_r: Option<f64>,
    pub lcv_work_r: Option<f64>,
    pub sah_time_r: Option<f64>,
    pub epo_time_r: Option<f64>,
    pub lcv_time_r: Option<f64>,
    /// Correlation with ns/ray of the SAH recomputed with C_inn / C_tri from the kernel's
    /// global fit ([`GlobalWorkFit::calibrated_ratio`]).
    pub calibrated_sah_time_r: Option<f64>,
    /// Whether SAH is wrong about the work or time departs from the work (see [`diagnose`]).
    pub diagnosis: String,
}

/// One work-to-time fit per kernel over the builders of every unrotated scene.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GlobalWorkFit {
    pub kernel: String,
    pub scenes: usize,
    pub samples: usize,
    pub costs: Option<LinearFit>,
    pub fit_r: Option<f64>,
    pub fit_mape: Option<f64>,
    /// Leave one builder out: every scene's row of that builder predicted by the fit on the
    /// other builders' rows.
    pub loo_r: Option<f64>,
    pub loo_mape: Option<f64>,
    /// Fitted cost of an inner visit ÷ cost of a triangle test: the C_inn / C_tri the SAH of
    /// `calibrated_sah_time_r` uses (none unless both costs are positive).
    pub calibrated_ratio: Option<f64>,
}

/// The verdict on one scene: `sah_wrong_about_work` when SAH correlates with the counted work
/// below [`WORK_THRESHOLD`]; else `time_departs_from_work` when the work correlates with time
/// below it; else `work_explains_time`; `unknown` when a correlation is undefined.
pub fn diagnose(sah_work_r: Option<f64>, work_time_r: Option<f64>) -> String {
    match (sah_work_r, work_time_r) {
        (Some(s), _) if s < WORK_THRESHOLD => "sah_wrong_about_work",
        (Some(_), Some(w)) if w < WORK_THRESHOLD => "time_departs_from_work",
        (Some(_), Some(_)) => "work_explains_time",
        _ => "unknown",
    }
    .to_string()
}

/// Counted work per ray with the SAH's constants.
fn counted_work(f: &SceneFit) -> Vec<f64> {
    f.inner_visited.iter().zip(&f.triangles_tested).map(|(i, t)| bvhq_core::C_INN * i + bvhq_core::C_TRI * t).collect()
}

/// SAH recomputed from its parts with C_inn / C_tri = `ratio` (C_tri = 1); `None` when a row
/// lacks the parts.
pub fn calibrated_sah(f: &SceneFit, ratio: f64) -> Option<Vec<f64>> {
    f.sah_inner
        .iter()
        .zip(&f.sah_leaf)
        .map(|(i, l)| Some(ratio * i.as_ref()? / bvhq_core::C_INN + l.as_ref()? / bvhq_core::C_TRI))
        .collect()
}

/// MAPE of a fit's predictions of samples `idx`.
fn fit_scores(fit: &LinearFit, y: &[f64], cols: &[&[f64]]) -> (Option<f64>, Option<f64>) {
    let p: Vec<f64> = (0..y.len()).map(|i| fit.predict(cols, i)).collect();
    let mape = p.iter().zip(y).map(|(p, m)| ((p - m) / m).abs()).sum::<f64>() / y.len() as f64;
    (pearson(&p, y), finite(mape))
}

/// Leave-one-group-out: every sample of group g predicted by the fit on the samples of the
/// other groups.
fn leave_group_out(y: &[f64], cols: &[&[f64]], groups: &[usize]) -> Option<CrossValidation> {
    let mut predictions = vec![0.0; y.len()];
    let mut names: Vec<usize> = groups.to_vec();
    names.sort_unstable();
    names.dedup();
    for g in names {
        let rest: Vec<usize> = (0..y.len()).filter(|&i| groups[i] != g).collect();
        let fit = ols(y, cols, &rest, true)?;
        for i in (0..y.len()).filter(|&i| groups[i] == g) {
            predictions[i] = fit.predict(cols, i);
        }
    }
    let mape = predictions.iter().zip(y).map(|(p, m)| ((p - m) / m).abs()).sum::<f64>() / y.len() as f64;
    Some(CrossValidation { correlation: pearson(&predictions, y), predictions, mape })
}

/// The per-scene and global work-to-time fits (see [`WorkFit`], [`GlobalWorkFit`]).
pub fn work_fits(fits: &[SceneFit], kernels: &[String]) -> (Vec<WorkFit>, Vec<GlobalWorkFit>) {
    let mut global = Vec::new();
    for kernel in kernels {
        let base: Vec<&SceneFit> = fits.iter().filter(|f| &f.kernel == kernel && f.rotation_deg == 0.0).collect();
        let cat = |get: &dyn Fn(&SceneFit) -> &Vec<f64>| {
            base.iter().flat_map(|f| get(f).iter().copied()).collect::<Vec<f64>>()
        };
        let (y, inner, leaves, tris) = (
            cat(&|f| &f.ns_per_ray),
            cat(&|f| &f.inner_visited),
            cat(&|f| &f.leaves_visited),
            cat(&|f| &f.triangles_tested),
        );
        let mut names: Vec<&str> = Vec::new();
        let groups: Vec<usize> = base
            .iter()
            .flat_map(|f| f.builders.iter())
            .map(|b| match names.iter().position(|n| n == b) {
                Some(i) => i,
                None => {
                    names.push(b);
                    names.len() - 1
                }
            })
            .collect();
        let cols: [&[f64]; 3] = [&inner, &leaves, &tris];
        let all: Vec<usize> = (0..y.len()).collect();
        let costs = if y.len() == inner.len() && !y.is_empty() { ols(&y, &cols, &all, true) } else { None };
        let (fit_r, fit_mape) = costs.as_ref().map(|c| fit_scores(c, &y, &cols)).unwrap_or((None, None));
        let loo = if costs.is_some() { leave_group_out(&y, &cols, &groups) } else { None };
        let calibrated_ratio =
            costs.as_ref().and_then(|c| (c.coef[0] > 0.0 && c.coef[2] > 0.0).then(|| c.coef[0] / c.coef[2]));
        global.push(GlobalWorkFit {
            kernel: kernel.clone(),
            scenes: base.len(),
            samples: y.len(),
            costs,
            fit_r,
            fit_mape,
            loo_r: loo.as_ref().and_then(|l| l.correlation),
            loo_mape: loo.as_ref().and_then(|l| finite(l.mape)),
            calibrated_ratio,
        });
    }
    let per_scene = fits
        .iter()
        .map(|f| {
            let y = &f.ns_per_ray;
            let cols: [&[f64]; 3] = [&f.inner_visited, &f.leaves_visited, &f.triangles_tested];
            let all: Vec<usize> = (0..y.len()).collect();
            let costs = if cols.iter().all(|c| c.len() == y.len()) { ols(y, &cols, &all, true) } else { None };
            let (fit_r, fit_mape) = costs.as_ref().map(|c| fit_scores(c, y, &cols)).unwrap_or((None, None));
            let loo = costs.as_ref().and_then(|_| leave_one_out(y, &cols, |y, c, i| ols(y, c, i, true)));
            let work = counted_work(f);
            let sah_work_r = pearson(&f.sah, &work);
            let work_time_r = pearson(&work, y);
            let ratio = global.iter().find(|g| g.kernel == f.kernel).and_then(|g| g.calibrated_ratio);
            WorkFit {
                scene: f.scene.clone(),
                rotation_deg: f.rotation_deg,
                kernel: f.kernel.clone(),
                builders: f.samples(),
                costs,
                fit_r,
                fit_mape,
                loo_r: loo.as_ref().and_then(|l| l.correlation),
                loo_mape: loo.as_ref().and_then(|l| finite(l.mape)),
                work_time_r,
                sah_work_r,
                epo_work_r: pearson(&f.epo, &work),
                lcv_work_r: pearson(&f.lcv, &work),
                sah_time_r: pearson(&f.sah, y),
                epo_time_r: pearson(&f.epo, y),
                lcv_time_r: pearson(&f.lcv, y),
                calibrated_sah_time_r: ratio.and_then(|r| calibrated_sah(f, r)).and_then(|c| pearson(&c, y)),
                diagnosis: diagnose(sah_work_r, work_time_r),
            }
        })
        .collect();
    (per_scene, global)
}

/// |Δr| between two runs for one scene × kernel × model: in-sample (Table 1's correlation)
/// and out-of-sample (leave-one-builder-out, centred fit).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CompareRow {
    pub scene: String,
    pub kernel: String,
    pub model: String,
    pub in_sample_a: Option<f64>,
    pub in_sample_b: Option<f64>,
    pub in_sample_delta: Option<f64>,
    pub loo_a: Option<f64>,
    pub loo_b: Option<f64>,
    pub loo_delta: Option<f64>,
}

/// The unrotated scene × kernel × model cells present in both summaries, with |Δr|.
pub fn compare(a: &Summary, b: &Summary) -> Vec<CompareRow> {
    let d = |x: Option<f64>, y: Option<f64>| Some((x? - y?).abs());
    a.validation
        .iter()
        .filter(|r| r.rotation_deg == 0.0)
        .filter_map(|ra| {
            let rb = b.validation.iter().find(|rb| {
                rb.rotation_deg == 0.0 && rb.scene == ra.scene && rb.kernel == ra.kernel && rb.model == ra.model
            })?;
            Some(CompareRow {
                scene: ra.scene.clone(),
                kernel: ra.kernel.clone(),
                model: ra.model.clone(),
                in_sample_a: ra.in_sample_r,
                in_sample_b: rb.in_sample_r,
                in_sample_delta: d(ra.in_sample_r, rb.in_sample_r),
                loo_a: ra.loo_centred_r,
                loo_b: rb.loo_centred_r,
                loo_delta: d(ra.loo_centred_r, rb.loo_centred_r),
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Rows for 2 scenes × 4 builders × 2 kernels where ns/ray = 2·SAH + 3·EPO (+ LCV for SIMD).
    pub fn planted_rows() -> Vec<ResultRow> {
        let mut rows = Vec::new();
        let builders = ["lbvh", "sweep_sah", "agglo", "bittner"];
        for (si, scene) in ["a", "b"].iter().enumerate() {
            for (bi, b) in builders.iter().enumerate() {
                for kernel in ["scalar", "simd"] {
                    let mut r = ResultRow::example();
                    r.scene = scene.to_string();
                    r.builder = b.to_string();
                    r.kernel = kernel.to_string();
                    r.sah = 50.0 + 10.0 * ((bi * 7 + si * 3) % 5) as f64;
                    r.epo = 5.0 + 4.0 * ((bi * 3 + si) % 4) as f64;
                    r.lcv = 1.0 + ((bi * 5 + si * 2) % 3) as f64;
                    r.ns_per_ray = 2.0 * r.sah + 3.0 * r.epo + if kernel == "simd" { 20.0 * r.lcv } else { 0.0 };
                    r.ns_per_ray_q1 = r.ns_per_ray * 0.99;
                    r.ns_per_ray_q3 = r.ns_per_ray * 1.01;
                    rows.push(r);
                }
            }
        }
        rows
    }

    #[test]
    fn planted_relationship_is_recovered() {
        let s = summarise(&planted_rows());
        assert_eq!(s.fits.len(), 4);
        for f in &s.fits {
            let se = f.sah_epo.as_ref().unwrap();
            if f.kernel == "scalar" {
                // ns = 2 SAH + 3 EPO: α = 3/5
                assert!((se.correlation - 1.0).abs() < 1e-9);
                assert!((se.weights[1] - 0.6).abs() < 1e-9);
            } else {
                let sel = f.sah_epo_lcv.as_ref().unwrap();
                assert!((sel.correlation - 1.0).abs() < 1e-9);
                assert!((sel.weights[2] - 20.0 / 25.0).abs() < 1e-9, "{:?}", sel.weights);
            }
        }
        let scalar = s.aggregates.iter().find(|a| a.kernel == "scalar").unwrap();
        assert!((scalar.mean_sah_epo.unwrap() - 1.0).abs() < 1e-9);
        assert!((scalar.fixed.as_ref().unwrap().weights[1] - 0.6).abs() < 1e-3);
    }

    /// The Table 2 and §5 numbers of the planted rows, worked out by hand from the planted
    /// values (scene a / b, scalar ns = 2·SAH + 3·EPO, SIMD adds 20·LCV):
    ///
    /// | builder   | SAH a, b | EPO a, b | LCV a, b | scalar ns a, b |
    /// |-----------|----------|----------|----------|----------------|
    /// | lbvh      | 50, 80   | 5, 9     | 1, 3     | 115, 187       |
    /// | sweep_sah | 70, 50   | 17, 5    | 3, 2     | 191, 115       |
    /// | agglo     | 90, 70   | 13, 17   | 2, 1     | 219, 191       |
    /// | bittner   | 60, 90   | 9, 13    | 1, 3     | 147, 219       |
    #[test]
    fn planted_tables_match_hand_computed_values() {
        let s = summarise(&planted_rows());
        let close = |got: Option<f64>, want: f64, what: &str| {
            let got = got.unwrap_or_else(|| panic!("{what}: missing"));
            assert!((got - want).abs() < 1e-9, "{what}: {got} != {want}");
        };
        // Pearson(ns, SAH), scalar: scene a Sxy = 2290, Sxx = 875, Syy = 6380;
        // scene b Sxy = 2170, Sxx = 875, Syy = 5900.
        let ra = 2290.0 / (875.0f64 * 6380.0).sqrt();
        let rb = 2170.0 / (875.0f64 * 5900.0).sqrt();
        let scalar = s.aggregates.iter().find(|a| a.kernel == "scalar").unwrap();
        assert_eq!(scalar.scenes, 2);
        close(scalar.mean_sah, (ra + rb) / 2.0, "scalar mean SAH correlation");
        close(scalar.min_sah, rb, "scalar min SAH correlation");
        close(scalar.mean_alpha, 0.6, "scalar mean alpha");
        let td = |b: &str| s.top_down.iter().find(|t| t.builder == b).unwrap();
        // agglo: ((219/90) / (191/70) + (191/70) / (115/50)) / 2
        close(
            td("agglo").ns_per_sah_vs_sweep,
            (219.0 * 70.0 / (90.0 * 191.0) + 191.0 * 50.0 / (70.0 * 115.0)) / 2.0,
            "agglo (ns/ray)/SAH vs sweep_sah",
        );
        close(td("bittner").epo_vs_lbvh, (9.0 / 5.0 + 13.0 / 9.0) / 2.0, "bittner EPO vs lbvh");
        close(td("sweep_sah").lcv_vs_lbvh, (3.0 / 1.0 + 2.0 / 3.0) / 2.0, "sweep_sah LCV vs lbvh");
        // lowest SAH per scene: 50 (lbvh in a, sweep_sah in b)
        close(td("lbvh").sah_vs_best, (50.0 / 50.0 + 80.0 / 50.0) / 2.0, "lbvh SAH vs best");
        close(td("agglo").sah_vs_best, (90.0 / 50.0 + 70.0 / 50.0) / 2.0, "agglo SAH vs best");
        // scalar ÷ SIMD ns, SIMD = scalar + 20·LCV
        close(td("lbvh").simd_speedup, (115.0 / 135.0 + 187.0 / 247.0) / 2.0, "lbvh scalar/SIMD");
        assert_eq!(td("lbvh").scenes, 2);
    }

    /// `n` builders of one scene and kernel with varied metrics and counters; `ns` makes the
    /// time of each row from it.
    fn scene_rows(scene: &str, kernel: &str, n: usize, ns: impl Fn(&ResultRow) -> f64) -> Vec<ResultRow> {
        (0..n)
            .map(|i| {
                let mut r = ResultRow::example();
                r.scene = scene.into();
                r.kernel = kernel.into();
                r.builder = format!("b{i}");
                r.sah = 50.0 + 10.0 * ((i * 7 + scene.len() * 3) % 5) as f64 + i as f64;
                r.epo = 5.0 + 4.0 * ((i * 3 + scene.len()) % 4) as f64 + 0.5 * i as f64;
                r.lcv = 1.0 + ((i * 5 + 2) % 3) as f64 + 0.1 * i as f64;
                r.sah_inner = Some(0.6 * r.sah);
                r.sah_leaf = Some(0.4 * r.sah);
                r.mean_inner_visited = 20.0 + ((i * 5) % 7) as f64 + 0.3 * i as f64;
                r.mean_leaves_visited = 3.0 + ((i * 3) % 5) as f64;
                r.mean_triangles_tested = 8.0 + ((i * 11) % 9) as f64 + 0.2 * i as f64;
                r.ns_per_ray = ns(&r);
                r.ns_per_ray_q1 = r.ns_per_ray;
                r.ns_per_ray_q3 = r.ns_per_ray;
                r
            })
            .collect()
    }

    fn val<'a>(s: &'a Summary, scene: &str, kernel: &str, model: &str) -> &'a ValidationRow {
        s.validation.iter().find(|v| v.scene == scene && v.kernel == kernel && v.model == model).unwrap()
    }

    /// ns = 2·SAH + 3·EPO + 10 exactly: the centred fit predicts every left-out builder
    /// exactly; the uncentred fit cannot (no intercept), nor can SAH alone.
    #[test]
    fn leave_one_builder_out_recovers_a_planted_centred_model() {
        let rows = scene_rows("a", "scalar", 8, |r| 2.0 * r.sah + 3.0 * r.epo + 10.0);
        let s = summarise(&rows);
        let se = val(&s, "a", "scalar", "SAH+EPO");
        assert!((se.loo_centred_r.unwrap() - 1.0).abs() < 1e-9, "{se:?}");
        assert!(se.loo_centred_mape.unwrap() < 1e-9, "{se:?}");
        assert!(se.loo_uncentred_mape.unwrap() > 1e-3, "{se:?}");
        let sah = val(&s, "a", "scalar", "SAH");
        assert!(sah.loo_centred_r.unwrap() < 0.999, "{sah:?}");
        assert!(sah.loo_centred_mape.unwrap() > 1e-3, "{sah:?}");
        assert_eq!(se.in_sample_r, s.fits[0].sah_epo.as_ref().map(|b| b.correlation));
        assert_eq!(sah.in_sample_r, s.fits[0].corr_sah);
        // a single scene: no leave-one-scene-out weights
        assert_eq!(se.fixed_out_of_sample_r, None);
        assert!((se.fixed_in_sample_r.unwrap() - 1.0).abs() < 1e-6, "{se:?}");
        // the SAH+EPO+LCV model puts no weight on LCV it does not need: still exact
        let sel = val(&s, "a", "scalar", "SAH+EPO+LCV");
        assert!(sel.loo_centred_mape.unwrap() < 1e-9, "{sel:?}");
    }

    /// ns = 2·SAH + 30 + a wobble LCV tracks exactly: in-sample, adding LCV raises the
    /// correlation (nested), and the bootstrap interval is seeded and holds the estimate.
    #[test]
    fn bootstrap_intervals_hold_the_in_sample_correlation() {
        let rows = scene_rows("a", "simd", 10, |r| 2.0 * r.sah + 30.0 + 5.0 * (r.lcv * 7.0).sin());
        let s = summarise(&rows);
        for m in MODELS {
            let v = val(&s, "a", "simd", m);
            let (lo, r, hi) = (v.in_sample_r_ci_low.unwrap(), v.in_sample_r.unwrap(), v.in_sample_r_ci_high.unwrap());
            assert!(lo <= r + 1e-12 && r <= hi + 1e-12 && lo < hi, "{m}: {lo} {r} {hi}");
        }
        assert_eq!(summarise(&rows).validation, s.validation, "deterministic");
        let (a, b) = (val(&s, "a", "simd", "SAH"), val(&s, "a", "simd", "SAH+EPO+LCV"));
        assert!(b.in_sample_r.unwrap() >= a.in_sample_r.unwrap());
    }

    /// Scenes a, b: ns = SAH + 4·EPO; scene c: ns = SAH only, and its EPO runs against SAH.
    /// Weights fitted on all three score c better than the weights fitted on a and b alone
    /// (α ≈ 0.8), which is what leave-one-scene-out reports for c.
    #[test]
    fn leave_one_scene_out_fixed_weights_are_fitted_without_the_scene() {
        let mut rows = scene_rows("a", "scalar", 8, |r| r.sah + 4.0 * r.epo);
        rows.extend(scene_rows("bb", "scalar", 8, |r| r.sah + 4.0 * r.epo));
        let mut c = scene_rows("ccc", "scalar", 8, |r| r.sah);
        for r in &mut c {
            r.epo = 200.0 - 2.0 * r.sah;
        }
        rows.extend(c);
        let s = summarise(&rows);
        let vc = val(&s, "ccc", "scalar", "SAH+EPO");
        let w = vc.fixed_out_of_sample_weights.as_ref().unwrap();
        assert!((w[1] - 0.8).abs() < 1e-3, "{w:?}");
        let (fin, fout) = (vc.fixed_in_sample_r.unwrap(), vc.fixed_out_of_sample_r.unwrap());
        assert!(fout < fin - 0.05, "in {fin} out {fout}");
        // a's weights are those fitted on bb and ccc alone
        let va = val(&s, "a", "scalar", "SAH+EPO");
        let others: Vec<SceneSamples> =
            s.fits[1..].iter().map(|f| SceneSamples { x: &f.ns_per_ray, columns: vec![&f.sah, &f.epo] }).collect();
        let want = best_fixed_weights(&others, 2, 100).unwrap();
        assert_eq!(va.fixed_out_of_sample_weights.as_ref(), Some(&want.weights));
        assert_eq!(s.fits[0].scene, "a");
        // the means are the means of the scenes
        let m = s.validation_means.iter().find(|m| m.kernel == "scalar" && m.model == "SAH+EPO").unwrap();
        assert_eq!(m.scenes, 3);
        let rs: Vec<f64> = ["a", "bb", "ccc"]
            .iter()
            .map(|sc| val(&s, sc, "scalar", "SAH+EPO").fixed_out_of_sample_r.unwrap())
            .collect();
        assert!((m.fixed_out_of_sample_r.unwrap() - rs.iter().sum::<f64>() / 3.0).abs() < 1e-12);
    }

    /// ns = 1.5·inner + 0.5·leaves + 2·tris + 5 exactly on two scenes: the per-operation costs,
    /// an exact out-of-sample fit, the global fit and its C_inn / C_tri = 0.75.
    #[test]
    fn work_fit_recovers_planted_per_operation_costs() {
        let ns = |r: &ResultRow| {
            1.5 * r.mean_inner_visited + 0.5 * r.mean_leaves_visited + 2.0 * r.mean_triangles_tested + 5.0
        };
        let mut rows = scene_rows("a", "scalar", 8, ns);
        rows.extend(scene_rows("bb", "scalar", 8, ns));
        let s = summarise(&rows);
        for w in &s.work {
            let c = w.costs.as_ref().unwrap();
            for (got, want) in c.coef.iter().zip([1.5, 0.5, 2.0]) {
                assert!((got - want).abs() < 1e-6, "{w:?}");
            }
            assert!((c.intercept - 5.0).abs() < 1e-5, "{w:?}");
            assert!(w.loo_mape.unwrap() < 1e-9 && (w.fit_r.unwrap() - 1.0).abs() < 1e-12, "{w:?}");
        }
        let g = &s.work_global[0];
        assert_eq!((g.scenes, g.samples), (2, 16));
        assert!((g.calibrated_ratio.unwrap() - 0.75).abs() < 1e-6, "{g:?}");
        assert!(g.loo_mape.unwrap() < 1e-9, "{g:?}");
        // calibrated SAH: 0.75 · (0.6·SAH / 1.2) + 0.4·SAH = 0.775·SAH, so the same order as SAH
        let f = &s.fits[0];
        let cal = calibrated_sah(f, 0.75).unwrap();
        assert!((cal[0] - 0.775 * f.sah[0]).abs() < 1e-9);
        assert!((s.work[0].calibrated_sah_time_r.unwrap() - s.work[0].sah_time_r.unwrap()).abs() < 1e-12);
    }

    /// The diagnosis: SAH that is the work itself; SAH unrelated to the work; time unrelated
    /// to the work.
    #[test]
    fn diagnosis_tells_metric_errors_from_time_departing_from_work() {
        let work = |r: &ResultRow| bvhq_core::C_INN * r.mean_inner_visited + bvhq_core::C_TRI * r.mean_triangles_tested;
        let mut good = scene_rows("a", "scalar", 8, work);
        for r in &mut good {
            r.sah = 3.0 * work(r);
        }
        let mut wrong = scene_rows("bb", "scalar", 8, work);
        for (i, r) in wrong.iter_mut().enumerate() {
            r.sah = [5.0, 1.0, 4.0, 4.0, 2.0, 1.0, 5.0, 3.0][i];
        }
        let mut departs = scene_rows("ccc", "scalar", 8, |r| r.lcv * 100.0);
        for r in &mut departs {
            r.sah = 3.0 * work(r);
        }
        let mut rows = good;
        rows.extend(wrong);
        rows.extend(departs);
        let s = summarise(&rows);
        let d = |sc: &str| s.work.iter().find(|w| w.scene == sc).unwrap();
        assert_eq!(d("a").diagnosis, "work_explains_time", "{:?}", d("a"));
        assert!(d("bb").sah_work_r.unwrap() < WORK_THRESHOLD);
        assert_eq!(d("bb").diagnosis, "sah_wrong_about_work", "{:?}", d("bb"));
        assert_eq!(d("ccc").diagnosis, "time_departs_from_work", "{:?}", d("ccc"));
        assert!((d("ccc").sah_work_r.unwrap() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn compare_gives_absolute_differences_per_scene_kernel_and_model() {
        let rows = scene_rows("a", "scalar", 8, |r| 2.0 * r.sah + 3.0 * r.epo + 10.0);
        let noisy = scene_rows("a", "scalar", 8, |r| 2.0 * r.sah + 3.0 * r.epo + 10.0 + 9.0 * (r.sah * 3.0).sin());
        let (a, b) = (summarise(&rows), summarise(&noisy));
        let c = compare(&a, &b);
        assert_eq!(c.len(), 3);
        for row in &c {
            let (va, vb) = (val(&a, "a", "scalar", &row.model), val(&b, "a", "scalar", &row.model));
            assert_eq!(row.in_sample_delta, Some((va.in_sample_r.unwrap() - vb.in_sample_r.unwrap()).abs()));
            assert_eq!(row.loo_delta, Some((va.loo_centred_r.unwrap() - vb.loo_centred_r.unwrap()).abs()));
        }
        assert!(c[1].loo_delta.unwrap() > 1e-3, "{c:?}");
        assert!(compare(&a, &a).iter().all(|r| r.in_sample_delta == Some(0.0) && r.loo_delta == Some(0.0)));
    }

    #[test]
    fn throughput_kernel_uses_the_scalar_fixed_weights() {
        let mut rows = planted_rows();
        for r in rows.clone().iter().filter(|r| r.kernel == "scalar") {
            let mut t = r.clone();
            t.kernel = "throughput".into();
            t.rays_in_flight = 4;
            rows.push(t);
        }
        let s = summarise(&rows);
        let t = s.aggregates.iter().find(|a| a.kernel == "throughput").unwrap();
        assert_eq!(t.fixed.as_ref().unwrap().weights.len(), 2);
        assert!(s.validation.iter().any(|v| v.kernel == "throughput"));
    }
}
