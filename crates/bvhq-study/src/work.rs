//! Time explained by counted work: why the paper's §4 metrics predict ray-tracing time, or
//! do not.
//!
//! The SAH models time as work (C_inn per inner-node visit, C_tri per triangle test). Per
//! scene × rotation × kernel, [`work_fits`] regresses ns/ray on the counted work of the scalar
//! kernel's counters (inner visits, leaf visits, triangle tests; ordinary least squares with an
//! intercept), in sample (scored on the builders it was fitted on) and out of sample (each
//! builder predicted by the fit on the others; in the global fit over all unrotated scenes of a
//! kernel, a builder's rows of every scene are left out together). Beside it: each metric's
//! correlation with the counted work and with time, an SAH recomputed with the C_inn / C_tri
//! ratio of the fitted costs ([`calibrated_sah`]), and a verdict per scene ([`diagnose`]):
//! is SAH wrong about the work, or does time depart from the work?

use crate::analysis::{finite, pearson};
use crate::summary::SceneFit;
use crate::validation::{leave_one_out, mape, ols, CrossValidation, LinearFit};
use serde::{Deserialize, Serialize};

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
    /// The paper's SAH+EPO blend fitted to the counted work (best non-negative blend with a
    /// free intercept, in-sample: the weights are fitted on the builders they are scored on).
    #[serde(default)]
    pub sah_epo_work_r: Option<f64>,
    pub lcv_work_r: Option<f64>,
    pub sah_time_r: Option<f64>,
    pub epo_time_r: Option<f64>,
    pub lcv_time_r: Option<f64>,
    /// Correlation with ns/ray of the SAH recomputed with C_inn / C_tri from the kernel's
    /// global fit ([`GlobalWorkFit::calibrated_ratio`]).
    pub calibrated_sah_time_r: Option<f64>,
    /// Whether SAH is wrong about the work or time departs from the work (see [`diagnose`]).
    pub diagnosis: String,
    /// Beyond the paper: the ray-distribution metrics' correlations with the counted work
    /// (RSAH, RSAH_open, REPO of [`crate::ray_distribution`]; none when the rows lack them).
    #[serde(default)]
    pub rsah_work_r: Option<f64>,
    #[serde(default)]
    pub rsah_open_work_r: Option<f64>,
    #[serde(default)]
    pub repo_work_r: Option<f64>,
    /// … and RSAH's correlation with time.
    #[serde(default)]
    pub rsah_time_r: Option<f64>,
}

/// How many statistics [`WorkFit::statistics`] lists.
pub const WORK_STATISTICS: usize = 16;

impl WorkFit {
    /// The per-operation costs (inner, leaf, triangle), fit scores and correlations, in the
    /// order of the report's per-scene work table.
    pub fn statistics(&self) -> [Option<f64>; WORK_STATISTICS] {
        let cost = |i: usize| self.costs.as_ref().map(|c| c.coef[i]);
        [
            cost(0),
            cost(1),
            cost(2),
            self.fit_r,
            self.fit_mape,
            self.loo_r,
            self.loo_mape,
            self.work_time_r,
            self.sah_work_r,
            self.epo_work_r,
            self.sah_epo_work_r,
            self.lcv_work_r,
            self.sah_time_r,
            self.epo_time_r,
            self.lcv_time_r,
            self.calibrated_sah_time_r,
        ]
    }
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

/// A metric column when it has one value per builder.
fn present(v: &[f64], n: usize) -> Option<&[f64]> {
    (v.len() == n && n > 0).then_some(v)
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
    (pearson(&p, y), finite(mape(&p, y)))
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
    Some(CrossValidation { correlation: pearson(&predictions, y), mape: mape(&predictions, y), predictions })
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
                sah_epo_work_r: crate::analysis::best_blend(&work, &[&f.sah, &f.epo]).map(|b| b.correlation),
                lcv_work_r: pearson(&f.lcv, &work),
                sah_time_r: pearson(&f.sah, y),
                epo_time_r: pearson(&f.epo, y),
                lcv_time_r: pearson(&f.lcv, y),
                calibrated_sah_time_r: ratio.and_then(|r| calibrated_sah(f, r)).and_then(|c| pearson(&c, y)),
                diagnosis: diagnose(sah_work_r, work_time_r),
                rsah_work_r: present(&f.rsah, y.len()).and_then(|m| pearson(m, &work)),
                rsah_open_work_r: present(&f.rsah_open, y.len()).and_then(|m| pearson(m, &work)),
                repo_work_r: present(&f.repo, y.len()).and_then(|m| pearson(m, &work)),
                rsah_time_r: present(&f.rsah, y.len()).and_then(|m| pearson(m, y)),
            }
        })
        .collect();
    (per_scene, global)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::record::ResultRow;
    use crate::summary::summarise;
    use crate::summary::tests::scene_rows;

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
        // rows without the ray-distribution metrics: no correlations for them
        assert_eq!((d("a").rsah_work_r, d("a").repo_work_r), (None, None));
    }

    /// The SAH+EPO blend against the work: exact when the work is 2·SAH + 0.5·EPO (neither
    /// alone is), and never below SAH alone (nested in-sample fits).
    #[test]
    fn sah_epo_blend_against_the_work() {
        let work = |r: &ResultRow| bvhq_core::C_INN * r.mean_inner_visited + bvhq_core::C_TRI * r.mean_triangles_tested;
        let mut rows = scene_rows("a", "scalar", 8, work);
        for (i, r) in rows.iter_mut().enumerate() {
            r.epo = [3.0, 9.0, 1.0, 7.0, 2.0, 8.0, 5.0, 4.0][i];
            r.sah = (work(r) - 0.5 * r.epo) / 2.0;
        }
        let s = summarise(&rows);
        let w = &s.work[0];
        assert!((w.sah_epo_work_r.unwrap() - 1.0).abs() < 1e-9, "{w:?}");
        assert!(w.sah_work_r.unwrap() < 0.999 && w.epo_work_r.unwrap() < 0.999, "{w:?}");
    }

    /// RSAH that is the counted work correlates 1 with it; REPO against it −1.
    #[test]
    fn ray_distribution_metrics_are_correlated_with_the_work() {
        let work = |r: &ResultRow| bvhq_core::C_INN * r.mean_inner_visited + bvhq_core::C_TRI * r.mean_triangles_tested;
        let mut rows = scene_rows("a", "scalar", 8, work);
        for r in &mut rows {
            r.rsah = Some(2.0 * work(r));
            r.rsah_open = Some(3.0 * work(r) + 1.0);
            r.repo = Some(100.0 - work(r));
        }
        let s = summarise(&rows);
        let w = &s.work[0];
        assert!((w.rsah_work_r.unwrap() - 1.0).abs() < 1e-12, "{w:?}");
        assert!((w.rsah_open_work_r.unwrap() - 1.0).abs() < 1e-12, "{w:?}");
        assert!((w.repo_work_r.unwrap() + 1.0).abs() < 1e-12, "{w:?}");
        assert!((w.rsah_time_r.unwrap() - 1.0).abs() < 1e-12, "{w:?}");
    }
}
