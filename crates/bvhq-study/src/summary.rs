//! From result rows to the paper's tables: per-scene correlations and fits (Table 1), their
//! aggregate over scenes with fixed weights (Table 2, §4.3), the rotated study (§4.4), the
//! top-down analysis (§5) and the layout test (§6).
//!
//! The paper's correlations are in-sample: each blend is fitted on the builders it is scored
//! on. [`summarise`] also carries what holds out of sample ([`crate::out_of_sample`]) and the
//! fits of time to counted work ([`crate::work`]), computed from the same scene fits.

use crate::analysis::{best_blend, best_fixed_weights, combine, mean, pearson, Blend, SceneSamples};
use crate::out_of_sample::{validation_means, validation_rows, ValidationMean, ValidationRow};
use crate::record::ResultRow;
use crate::work::{work_fits, GlobalWorkFit, WorkFit};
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
    /// Beyond the paper: RSAH, RSAH_open and REPO per builder (the separate metric ray sample;
    /// [`crate::ray_distribution`]); empty unless every row of the scene has them.
    #[serde(default)]
    pub rsah: Vec<f64>,
    #[serde(default)]
    pub rsah_open: Vec<f64>,
    #[serde(default)]
    pub repo: Vec<f64>,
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
    /// Beyond the paper: the SAH's ray model measured per unrotated scene.
    #[serde(default)]
    pub ray_model: Vec<crate::ray_distribution::RayModelRow>,
    /// Beyond the paper: the wide trees per unrotated scene and width.
    #[serde(default)]
    pub wide: Vec<crate::wide_trees::WideRow>,
}

fn min(v: &[f64]) -> Option<f64> {
    v.iter().copied().reduce(f64::min)
}

/// Rows of the main (depth-first layout) measurement.
fn main_rows(rows: &[ResultRow]) -> impl Iterator<Item = &ResultRow> {
    rows.iter().filter(|r| r.layout == "depth_first")
}

/// Every value when all are present and finite, else none.
fn all_present(v: impl Iterator<Item = Option<f64>>) -> Vec<f64> {
    v.map(|x| x.filter(|x| x.is_finite())).collect::<Option<Vec<f64>>>().unwrap_or_default()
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
                rsah: all_present(rs.iter().map(|r| r.rsah)),
                rsah_open: all_present(rs.iter().map(|r| r.rsah_open)),
                repo: all_present(rs.iter().map(|r| r.repo)),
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
    // The paper fixes α for its scalar kernel and α, β for SIMD (the CPU's lockstep packets and
    // the GPU's warps); the throughput kernel is a scalar kernel (one thread, rays interleaved)
    // and is treated as one.
    let simd = crate::runner::is_simd_kernel(kernel);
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
        ray_model: crate::ray_distribution::ray_model_rows(rows),
        wide: crate::wide_trees::wide_rows(rows),
        fits,
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// Rows for 2 scenes × 4 builders × 2 kernels where ns/ray = 2·SAH + 3·EPO (+ LCV for SIMD).
    pub(crate) fn planted_rows() -> Vec<ResultRow> {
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
    pub(crate) fn scene_rows(scene: &str, kernel: &str, n: usize, ns: impl Fn(&ResultRow) -> f64) -> Vec<ResultRow> {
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
