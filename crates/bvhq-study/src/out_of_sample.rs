//! Out-of-sample statistics of the paper's §4 models (SAH; SAH+EPO; SAH+EPO+LCV).
//!
//! The paper's correlations (Table 1, Table 2) are in sample: each blend is fitted on the
//! builders it is scored on, and the models are nested, so SAH ≤ SAH+EPO ≤ SAH+EPO+LCV by
//! construction. Per scene × rotation × kernel × model, [`validation_rows`] computes:
//!
//! - in sample: Table 1's correlation with a seeded bootstrap interval (builders resampled,
//!   the blend refitted on each resample), and §4.3's fixed weights fitted on every unrotated
//!   scene, this one included;
//! - out of sample: each builder predicted by the centred (free intercept) and uncentred
//!   (no intercept) non-negative fits on the scene's other builders (leave one builder out:
//!   correlation and MAPE), and the fixed weights fitted on every other scene (leave one scene
//!   out, the honest form of §4.3).
//!
//! [`ValidationMean`] averages them over the unrotated scenes; [`compare`] gives |Δr| between
//! two runs. `validation.csv` is [`ValidationRow::csv_line`] per row.

use crate::analysis::{best_blend, best_fixed_weights, combine, finite, mean_of_present, pearson, Blend, SceneSamples};
use crate::summary::{SceneFit, Summary};
use crate::validation::{bootstrap_interval, leave_one_out, nnls, CrossValidation};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// The nested models of the paper's Table 2, by the metric columns they use (SAH; SAH, EPO;
/// SAH, EPO, LCV).
pub const MODELS: [&str; 3] = ["SAH", "SAH+EPO", "SAH+EPO+LCV"];

/// Beyond the paper: the same models with the ray-distribution metrics of
/// [`crate::ray_distribution`] (RSAH for SAH, REPO for EPO), computed from a ray sample
/// separate from the timed rays. In sample and leave one builder out only (no fixed weights
/// across scenes); present for the scenes whose every row has them.
pub const BEYOND_PAPER_MODELS: [&str; 3] = ["RSAH", "RSAH+REPO", "RSAH+REPO+LCV"];

/// Whether a model is one of [`BEYOND_PAPER_MODELS`].
pub fn is_beyond_paper(model: &str) -> bool {
    BEYOND_PAPER_MODELS.contains(&model)
}

/// The metric columns of a model on a scene fit (`None` when the fit lacks them).
fn named_columns<'a>(f: &'a SceneFit, model: &str) -> Option<Vec<&'a [f64]>> {
    if let Some(i) = MODELS.iter().position(|m| *m == model) {
        return Some(model_columns(f, i));
    }
    let i = BEYOND_PAPER_MODELS.iter().position(|m| *m == model)?;
    if f.rsah.len() != f.samples() || f.repo.len() != f.samples() {
        return None;
    }
    Some([f.rsah.as_slice(), f.repo.as_slice(), f.lcv.as_slice()][..i + 1].to_vec())
}

/// Bootstrap resamples (of builders) for the interval of each in-sample correlation, and their
/// seed: the intervals are a deterministic function of the rows.
pub const BOOTSTRAP_RESAMPLES: usize = 1000;
pub const BOOTSTRAP_SEED: u64 = 2013;

/// How many statistics [`ValidationRow::statistics`] lists.
pub const STATISTICS: usize = 9;

/// The statistics of a [`ValidationRow`] or a [`ValidationMean`] (same field names), in the
/// order of the report's columns.
macro_rules! statistics {
    ($v:expr) => {
        [
            $v.in_sample_r,
            $v.in_sample_r_ci_low,
            $v.in_sample_r_ci_high,
            $v.loo_centred_r,
            $v.loo_centred_mape,
            $v.loo_uncentred_r,
            $v.loo_uncentred_mape,
            $v.fixed_in_sample_r,
            $v.fixed_out_of_sample_r,
        ]
    };
}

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

/// One model's statistics on one scene × rotation × kernel. `in_sample_*` and `fixed_in_sample_r`
/// score weights on the builders (scenes) they were fitted on; every other column scores a
/// prediction of builders (a scene) left out of the fit.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ValidationRow {
    pub scene: String,
    pub rotation_deg: f64,
    pub kernel: String,
    /// `SAH`, `SAH+EPO` or `SAH+EPO+LCV`; beyond the paper `RSAH`, `RSAH+REPO`,
    /// `RSAH+REPO+LCV` ([`BEYOND_PAPER_MODELS`]).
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

    /// The statistics averaged over scenes and shown in the report, in [`ValidationMean`]'s
    /// field order.
    pub fn statistics(&self) -> [Option<f64>; STATISTICS] {
        statistics!(self)
    }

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
        for name in MODELS.iter().chain(&BEYOND_PAPER_MODELS) {
            let Some(cols) = named_columns(f, name) else { continue };
            let paper = MODELS.iter().position(|m| m == name);
            let ci = bootstrap_interval(x.len(), BOOTSTRAP_RESAMPLES, 0.95, BOOTSTRAP_SEED, |idx| {
                let xr: Vec<f64> = idx.iter().map(|&i| x[i]).collect();
                let cr: Vec<Vec<f64>> = cols.iter().map(|c| idx.iter().map(|&i| c[i]).collect()).collect();
                in_sample_correlation(&xr, &cr.iter().map(|c| c.as_slice()).collect::<Vec<_>>())
            });
            let centred = leave_one_out(x, &cols, |y, c, i| nnls(y, c, i, true));
            let uncentred = leave_one_out(x, &cols, |y, c, i| nnls(y, c, i, false));
            let score = |w: &[f64]| pearson(x, &combine(&cols, w));
            // No fixed weights on rotated scenes, nor for the models beyond the paper.
            let (fixed_in, fixed_out, fixed_w) = if f.rotation_deg != 0.0 || paper.is_none() {
                (None, None, None)
            } else if paper == Some(0) {
                // One column: every positive weight is the same predictor.
                (pearson(x, &f.sah), fixed_loso_exists(&fixed_loso, f).then(|| pearson(x, &f.sah)).flatten(), None)
            } else {
                let model = paper.unwrap_or(0);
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

impl ValidationMean {
    /// The means of [`ValidationRow::statistics`], in its order.
    fn from_statistics(kernel: &str, model: &str, scenes: usize, s: [Option<f64>; STATISTICS]) -> ValidationMean {
        let [in_sample_r, in_sample_r_ci_low, in_sample_r_ci_high, loo_centred_r, loo_centred_mape, loo_uncentred_r, loo_uncentred_mape, fixed_in_sample_r, fixed_out_of_sample_r] =
            s;
        ValidationMean {
            kernel: kernel.to_string(),
            model: model.to_string(),
            scenes,
            in_sample_r,
            in_sample_r_ci_low,
            in_sample_r_ci_high,
            loo_centred_r,
            loo_centred_mape,
            loo_uncentred_r,
            loo_uncentred_mape,
            fixed_in_sample_r,
            fixed_out_of_sample_r,
        }
    }

    /// The same order as [`ValidationRow::statistics`].
    pub fn statistics(&self) -> [Option<f64>; STATISTICS] {
        statistics!(self)
    }
}

pub(crate) fn validation_means(rows: &[ValidationRow], kernels: &[String]) -> Vec<ValidationMean> {
    let mut out = Vec::new();
    for kernel in kernels {
        for model in MODELS.iter().chain(&BEYOND_PAPER_MODELS).copied() {
            let v: Vec<[Option<f64>; STATISTICS]> = rows
                .iter()
                .filter(|r| &r.kernel == kernel && r.model == model && r.rotation_deg == 0.0)
                .map(ValidationRow::statistics)
                .collect();
            if v.is_empty() && is_beyond_paper(model) {
                continue;
            }
            let means = std::array::from_fn(|i| mean_of_present(v.iter().map(|s| s[i])));
            out.push(ValidationMean::from_statistics(kernel, model, v.len(), means));
        }
    }
    out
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
    use crate::summary::summarise;
    use crate::summary::tests::scene_rows;

    fn val<'a>(s: &'a Summary, scene: &str, kernel: &str, model: &str) -> &'a ValidationRow {
        s.validation.iter().find(|v| v.scene == scene && v.kernel == kernel && v.model == model).unwrap()
    }

    /// Beyond the paper: with RSAH and REPO in the rows, ns = 3·RSAH + 2·REPO + 5 is predicted
    /// exactly by the centred RSAH+REPO fit out of sample, the models are labelled, have no
    /// fixed weights, and a scene without the columns has no such rows.
    #[test]
    fn ray_distribution_models_are_scored_out_of_sample() {
        let mut rows = scene_rows("a", "scalar", 8, |r| r.sah);
        for (i, r) in rows.iter_mut().enumerate() {
            r.rsah = Some(10.0 + ((i * 5) % 7) as f64 + 0.3 * i as f64);
            r.repo = Some(1.0 + ((i * 3) % 4) as f64);
            r.ns_per_ray = 3.0 * r.rsah.unwrap() + 2.0 * r.repo.unwrap() + 5.0;
        }
        rows.extend(scene_rows("bb", "scalar", 8, |r| r.sah));
        let s = summarise(&rows);
        let v = val(&s, "a", "scalar", "RSAH+REPO");
        assert!((v.loo_centred_r.unwrap() - 1.0).abs() < 1e-9 && v.loo_centred_mape.unwrap() < 1e-9, "{v:?}");
        assert!(val(&s, "a", "scalar", "RSAH").loo_centred_mape.unwrap() > 1e-3);
        assert_eq!((v.fixed_in_sample_r, v.fixed_out_of_sample_r), (None, None));
        assert!(s.validation.iter().all(|v| v.scene != "bb" || !is_beyond_paper(&v.model)));
        let m = s.validation_means.iter().find(|m| m.model == "RSAH+REPO").unwrap();
        assert_eq!(m.scenes, 1);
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
}
