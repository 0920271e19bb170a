//! Wide trees in the study (beyond the paper): do the paper's metrics, computed on the binary
//! tree or on its 4-/8-wide collapse, predict the wide kernel's ns/ray as they predict the
//! binary kernels'? Which builder is fastest once collapsed, and does the builders' order
//! change with width?
//!
//! Per unrotated scene and width W (rows of kernel `wideW`, [`crate::runner::wide_kernel_name`]):
//! the in-sample and leave-one-builder-out correlation of ns/ray with SAH+EPO of the binary
//! tree and with SAH_W+EPO_W of the wide tree (the centred non-negative fit of
//! [`crate::out_of_sample`]); the fastest builder at W and with the binary scalar kernel (one
//! ray at a time, as the wide kernel); Spearman's rank correlation of the builders' ns/ray at
//! W with the binary scalar kernel's; the median speed-up over builders of the wide kernel
//! over the scalar kernel; and the median collapse time as a fraction of the build time.
//!
//! The wide rows also enter every other table as kernels `wide4` / `wide8` with the binary
//! tree's metrics, so *Out of sample* and *Time explained by work* cover them too.

use crate::analysis::{best_blend, pearson};
use crate::record::ResultRow;
use crate::validation::{leave_one_out, nnls};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// One unrotated scene at one width above 2.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WideRow {
    pub scene: String,
    pub width: u32,
    /// Builders measured at this width.
    pub builders: usize,
    /// SAH+EPO of the binary trees against the wide kernel's ns/ray: in-sample (best
    /// non-negative blend) and leave one builder out (correlation, MAPE).
    pub binary_r: Option<f64>,
    pub binary_loo_r: Option<f64>,
    pub binary_loo_mape: Option<f64>,
    /// The same with SAH_W and EPO_W of the wide trees.
    pub wide_r: Option<f64>,
    pub wide_loo_r: Option<f64>,
    pub wide_loo_mape: Option<f64>,
    /// The builder whose wide tree traces fastest, and whose binary tree traces fastest with
    /// the scalar kernel (empty when the scene has no scalar rows).
    pub fastest: String,
    pub fastest_binary: String,
    /// Spearman's rank correlation over builders of ns/ray at this width with the scalar
    /// kernel's on the binary trees (1: the same order).
    pub rank_r: Option<f64>,
    /// Median over builders of scalar ns/ray ÷ wide ns/ray.
    pub median_speedup: Option<f64>,
    /// Median over builders of collapse time ÷ build time.
    pub collapse_share: Option<f64>,
}

/// Ranks (1 = smallest) with ties given their mean rank.
pub fn ranks(v: &[f64]) -> Vec<f64> {
    let mut order: Vec<usize> = (0..v.len()).collect();
    order.sort_by(|&a, &b| v[a].total_cmp(&v[b]));
    let mut r = vec![0.0; v.len()];
    let mut i = 0;
    while i < order.len() {
        let mut j = i;
        while j + 1 < order.len() && v[order[j + 1]] == v[order[i]] {
            j += 1;
        }
        let mean_rank = (i + j) as f64 / 2.0 + 1.0;
        for &k in &order[i..=j] {
            r[k] = mean_rank;
        }
        i = j + 1;
    }
    r
}

/// Spearman's rank correlation: Pearson's of the ranks.
pub fn spearman(x: &[f64], y: &[f64]) -> Option<f64> {
    pearson(&ranks(x), &ranks(y))
}

fn median(mut v: Vec<f64>) -> Option<f64> {
    v.retain(|x| x.is_finite());
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 { v[n / 2] } else { (v[n / 2 - 1] + v[n / 2]) / 2.0 })
}

/// In-sample r and leave-one-builder-out (r, MAPE) of the centred SAH+EPO fit.
fn scores(ns: &[f64], sah: &[f64], epo: &[f64]) -> (Option<f64>, Option<f64>, Option<f64>) {
    let cols = [sah, epo];
    let r = best_blend(ns, &cols).map(|b| b.correlation);
    let cv = leave_one_out(ns, &cols, |y, c, idx| nnls(y, c, idx, true));
    (r, cv.as_ref().and_then(|c| c.correlation), cv.map(|c| c.mape))
}

fn fastest<'a>(rows: impl Iterator<Item = &'a ResultRow>) -> String {
    rows.min_by(|a, b| a.ns_per_ray.total_cmp(&b.ns_per_ray)).map(|r| r.builder.clone()).unwrap_or_default()
}

/// The wide-tree table of the study's rows (empty when no row is wider than 2).
pub fn wide_rows(rows: &[ResultRow]) -> Vec<WideRow> {
    let main = || rows.iter().filter(|r| r.layout == "depth_first" && r.rotation_deg == 0.0);
    let mut groups: BTreeMap<(String, u32), Vec<&ResultRow>> = BTreeMap::new();
    for r in main().filter(|r| r.wide.tree_width > 2) {
        groups.entry((r.scene.clone(), r.wide.tree_width)).or_default().push(r);
    }
    let mut out = Vec::new();
    for ((scene, width), rs) in groups {
        let scalar: BTreeMap<&str, &ResultRow> = main()
            .filter(|r| r.scene == scene && r.kernel == "scalar" && r.wide.tree_width == 2)
            .map(|r| (r.builder.as_str(), r))
            .collect();
        let ns: Vec<f64> = rs.iter().map(|r| r.ns_per_ray).collect();
        let sah: Vec<f64> = rs.iter().map(|r| r.sah).collect();
        let epo: Vec<f64> = rs.iter().map(|r| r.epo).collect();
        let (binary_r, binary_loo_r, binary_loo_mape) = scores(&ns, &sah, &epo);
        let wide_present = rs.iter().all(|r| r.wide.wide_sah.is_some() && r.wide.wide_epo.is_some());
        let (wide_r, wide_loo_r, wide_loo_mape) = if wide_present {
            let wsah: Vec<f64> = rs.iter().map(|r| r.wide.wide_sah.unwrap_or(f64::NAN)).collect();
            let wepo: Vec<f64> = rs.iter().map(|r| r.wide.wide_epo.unwrap_or(f64::NAN)).collect();
            scores(&ns, &wsah, &wepo)
        } else {
            (None, None, None)
        };
        // builders measured both ways, for the order and the speed-up
        let paired: Vec<(f64, f64)> =
            rs.iter().filter_map(|r| scalar.get(r.builder.as_str()).map(|s| (s.ns_per_ray, r.ns_per_ray))).collect();
        let (bin, wide): (Vec<f64>, Vec<f64>) = paired.iter().copied().unzip();
        out.push(WideRow {
            scene,
            width,
            builders: rs.len(),
            binary_r,
            binary_loo_r,
            binary_loo_mape,
            wide_r,
            wide_loo_r,
            wide_loo_mape,
            fastest: fastest(rs.iter().copied()),
            fastest_binary: fastest(scalar.values().copied()),
            rank_r: if paired.len() >= 3 { spearman(&bin, &wide) } else { None },
            median_speedup: median(paired.iter().map(|(b, w)| b / w).collect()),
            collapse_share: median(
                rs.iter()
                    .filter(|r| r.build_seconds > 0.0)
                    .filter_map(|r| r.wide.collapse_seconds.map(|c| c / r.build_seconds))
                    .collect(),
            ),
        });
    }
    out
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    #[test]
    fn ranks_and_spearman_by_hand() {
        assert_eq!(ranks(&[3.0, 1.0, 2.0]), [3.0, 1.0, 2.0]);
        // ties share their mean rank
        assert_eq!(ranks(&[5.0, 1.0, 5.0, 0.0]), [3.5, 2.0, 3.5, 1.0]);
        // any increasing map keeps the order: ρ = 1; reversed: −1
        let x = [1.0, 4.0, 2.0, 8.0, 3.0];
        let y: Vec<f64> = x.iter().map(|v: &f64| v.powi(3) + 7.0).collect();
        assert!((spearman(&x, &y).unwrap() - 1.0).abs() < 1e-12);
        let z: Vec<f64> = x.iter().map(|v| -v).collect();
        assert!((spearman(&x, &z).unwrap() + 1.0).abs() < 1e-12);
        // one swapped pair of 4: ρ = 1 − 6·Σd²/(n(n²−1)) = 1 − 6·2/60 = 0.8
        assert!((spearman(&[1.0, 2.0, 3.0, 4.0], &[2.0, 1.0, 3.0, 4.0]).unwrap() - 0.8).abs() < 1e-12);
    }

    /// Rows of one scene: binary scalar rows, and wide rows whose time is planted as
    /// 2·SAH_W + 5·EPO_W + 1 while the binary SAH runs against it.
    pub(crate) fn planted() -> Vec<ResultRow> {
        let mut rows = Vec::new();
        for i in 0..6 {
            let f = i as f64;
            let mut scalar = ResultRow::example();
            scalar.builder = format!("b{i}");
            scalar.sah = 100.0 - 7.0 * f;
            scalar.epo = 10.0 + (f * 1.7).sin();
            scalar.ns_per_ray = 300.0 - 10.0 * f;
            scalar.build_seconds = 2.0;
            let mut w4 = scalar.clone();
            w4.kernel = "wide4".into();
            w4.wide.tree_width = 4;
            w4.wide.wide_sah = Some(40.0 + 3.0 * f);
            w4.wide.wide_epo = Some(5.0 + (f * 2.3).cos());
            w4.ns_per_ray = 2.0 * w4.wide.wide_sah.unwrap() + 5.0 * w4.wide.wide_epo.unwrap() + 1.0;
            w4.wide.collapse_seconds = Some(0.1 * (f + 1.0));
            rows.push(scalar);
            rows.push(w4);
        }
        rows
    }

    #[test]
    fn planted_wide_relationship_is_recovered() {
        let rows = planted();
        let w = wide_rows(&rows);
        assert_eq!(w.len(), 1);
        let w = &w[0];
        assert_eq!((w.scene.as_str(), w.width, w.builders), ("s", 4, 6));
        // the wide metrics explain the planted time exactly, in and out of sample
        assert!((w.wide_r.unwrap() - 1.0).abs() < 1e-9, "{w:?}");
        assert!((w.wide_loo_r.unwrap() - 1.0).abs() < 1e-9 && w.wide_loo_mape.unwrap() < 1e-9, "{w:?}");
        assert!(w.binary_loo_mape.unwrap() > 1e-3, "{w:?}");
        // scalar: time falls with i, b5 fastest. Wide times 111.0, 108.7, 117.4, 128.1, 125.1,
        // 138.6: b1 fastest, ranks 2 1 3 5 4 6 against the scalar ranks 6 5 4 3 2 1, so
        // Σd² = 66 and ρ = 1 − 6·66 / (6·35) = −0.8857.
        assert_eq!((w.fastest.as_str(), w.fastest_binary.as_str()), ("b1", "b5"));
        assert!((w.rank_r.unwrap() - (1.0 - 6.0 * 66.0 / 210.0)).abs() < 1e-12, "{w:?}");
        // speed-up per builder (300 − 10i)/(2(40 + 3i) + 5 EPO_W + 1); median of six
        let mut s: Vec<f64> = (0..6)
            .map(|i| {
                let f = i as f64;
                (300.0 - 10.0 * f) / (2.0 * (40.0 + 3.0 * f) + 5.0 * (5.0 + (f * 2.3).cos()) + 1.0)
            })
            .collect();
        s.sort_by(f64::total_cmp);
        assert!((w.median_speedup.unwrap() - (s[2] + s[3]) / 2.0).abs() < 1e-12);
        // collapse shares 0.05 … 0.30: median (0.15 + 0.20) / 2
        assert!((w.collapse_share.unwrap() - 0.175).abs() < 1e-12);
    }

    #[test]
    fn no_wide_rows_no_table_and_missing_wide_metrics_are_empty() {
        let rows: Vec<ResultRow> = planted().into_iter().filter(|r| r.wide.tree_width == 2).collect();
        assert!(wide_rows(&rows).is_empty());
        let mut rows = planted();
        rows[1].wide.wide_epo = None;
        let w = &wide_rows(&rows)[0];
        assert_eq!((w.wide_r, w.wide_loo_r), (None, None));
        assert!(w.binary_r.is_some());
    }
}
