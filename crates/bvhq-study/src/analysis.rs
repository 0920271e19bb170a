//! The analysis of Aila, Karras & Laine 2013 §4: how well does a metric, or a non-negative
//! blend of metrics, predict measured ns/ray across the builders of one scene?
//!
//! - [`pearson`]: the sample Pearson correlation (Eq. 5),
//! - [`best_blend`]: the exact optimum of corr(x, w·M) over w ≥ 0 (w not all zero), reported
//!   as α, β of (1−α−β)·SAH + α·EPO + β·LCV (Eq. 6, 7). Pearson ignores a positive scale, so the
//!   constrained α, β ∈ [0,1], α+β ≤ 1 are exactly the non-negative cone; the maximiser is the
//!   non-negative least-squares fit of the centred measurements on the centred metric columns,
//!   found here by enumerating the active sets (2–3 columns: at most 7 small solves),
//! - [`best_fixed_weights`]: one (α, β) shared by all scenes maximising the mean correlation
//!   (§4.3). Not convex: a grid over the simplex, then a pattern-search refinement.
//!
//! Builders are the samples (nine per scene in the paper): correlations over so few samples are
//! noisy; the report says so next to each.

use serde::{Deserialize, Serialize};

/// Sample Pearson correlation of `x` and `y`; `None` when either has zero variance or the
/// lengths differ or are below 2.
pub fn pearson(x: &[f64], y: &[f64]) -> Option<f64> {
    if x.len() != y.len() || x.len() < 2 {
        return None;
    }
    let n = x.len() as f64;
    let mx = x.iter().sum::<f64>() / n;
    let my = y.iter().sum::<f64>() / n;
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for (a, b) in x.iter().zip(y) {
        let (da, db) = (a - mx, b - my);
        sxy += da * db;
        sxx += da * da;
        syy += db * db;
    }
    if sxx <= 0.0 || syy <= 0.0 || !sxx.is_finite() || !syy.is_finite() {
        return None;
    }
    Some((sxy / (sxx.sqrt() * syy.sqrt())).clamp(-1.0, 1.0))
}

/// A blend w_0·M_0 + w_1·M_1 + … with w ≥ 0, normalised so Σw = 1, and the correlation it gives.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Blend {
    /// Normalised weights (Σ = 1), one per metric column.
    pub weights: Vec<f64>,
    pub correlation: f64,
}

/// Combines metric columns with weights.
pub fn combine(columns: &[&[f64]], weights: &[f64]) -> Vec<f64> {
    let n = columns[0].len();
    (0..n).map(|i| columns.iter().zip(weights).map(|(c, w)| c[i] * w).sum()).collect()
}

fn centred(v: &[f64]) -> Vec<f64> {
    let m = v.iter().sum::<f64>() / v.len() as f64;
    v.iter().map(|a| a - m).collect()
}

/// Solves the small symmetric system `a·w = b` by Gaussian elimination with partial pivoting;
/// `None` when singular.
pub(crate) fn solve(mut a: Vec<Vec<f64>>, mut b: Vec<f64>) -> Option<Vec<f64>> {
    let k = b.len();
    let scale = a.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs())).max(1e-300);
    for col in 0..k {
        let piv = (col..k).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if a[piv][col].abs() <= 1e-12 * scale {
            return None;
        }
        a.swap(col, piv);
        b.swap(col, piv);
        let (top, bottom) = a.split_at_mut(col + 1);
        let pivot_row = &top[col];
        for (r, row) in bottom.iter_mut().enumerate() {
            let f = row[col] / pivot_row[col];
            for (x, p) in row[col..].iter_mut().zip(&pivot_row[col..]) {
                *x -= f * p;
            }
            b[col + 1 + r] -= f * b[col];
        }
    }
    let mut w = vec![0.0; k];
    for row in (0..k).rev() {
        let s: f64 = (row + 1..k).map(|c| a[row][c] * w[c]).sum();
        w[row] = (b[row] - s) / a[row][row];
    }
    Some(w)
}

/// The exact maximum of corr(x, Σ w_j·columns_j) over w ≥ 0, w ≠ 0.
///
/// Every active set S (non-empty subset of columns) gives a candidate: the least-squares fit
/// of the centred `x` on the centred columns in S, kept if all its coefficients are positive.
/// The optimum over the cone lies in the relative interior of one face, where it is that face's
/// fit, so the best candidate is the optimum. If no candidate exists (every column
/// anti-correlated), the best single column is returned (a negative correlation).
/// Returns `None` when `x` has zero variance or fewer than 3 samples.
pub fn best_blend(x: &[f64], columns: &[&[f64]]) -> Option<Blend> {
    let n = x.len();
    if n < 3 || columns.is_empty() || columns.iter().any(|c| c.len() != n) {
        return None;
    }
    let xc = centred(x);
    if xc.iter().all(|v| *v == 0.0) {
        return None;
    }
    let cc: Vec<Vec<f64>> = columns.iter().map(|c| centred(c)).collect();
    let k = columns.len();
    let mut best: Option<Blend> = None;
    let consider = |best: &mut Option<Blend>, w: Vec<f64>| {
        let s: f64 = w.iter().sum();
        if s <= 0.0 {
            return;
        }
        let w: Vec<f64> = w.iter().map(|v| v / s).collect();
        if let Some(r) = pearson(x, &combine(columns, &w)) {
            if best.as_ref().is_none_or(|b| r > b.correlation + 1e-15) {
                *best = Some(Blend { weights: w, correlation: r });
            }
        }
    };
    for mask in 1u32..(1 << k) {
        let idx: Vec<usize> = (0..k).filter(|j| mask & (1 << j) != 0).collect();
        let a: Vec<Vec<f64>> = idx.iter().map(|&i| idx.iter().map(|&j| dot(&cc[i], &cc[j])).collect()).collect();
        let b: Vec<f64> = idx.iter().map(|&i| dot(&cc[i], &xc)).collect();
        if let Some(ws) = solve(a, b) {
            if ws.iter().all(|&v| v > 0.0) {
                let mut w = vec![0.0; k];
                for (&i, &v) in idx.iter().zip(&ws) {
                    w[i] = v;
                }
                consider(&mut best, w);
            }
        }
    }
    if best.is_none() {
        for j in 0..k {
            let mut w = vec![0.0; k];
            w[j] = 1.0;
            consider(&mut best, w);
        }
    }
    best
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// One scene's samples for the fixed-weight search: measured times and metric columns.
pub struct SceneSamples<'a> {
    pub x: &'a [f64],
    pub columns: Vec<&'a [f64]>,
}

/// Mean correlation over scenes for fixed normalised weights (scenes where it is undefined
/// are skipped; `None` if none is defined).
pub fn mean_correlation(scenes: &[SceneSamples], weights: &[f64]) -> Option<f64> {
    let rs: Vec<f64> = scenes.iter().filter_map(|s| pearson(s.x, &combine(&s.columns, weights))).collect();
    if rs.is_empty() {
        None
    } else {
        Some(rs.iter().sum::<f64>() / rs.len() as f64)
    }
}

/// The weights (on the simplex, one per column) shared by all scenes that maximise the mean
/// correlation: a grid of step `1/grid` over the simplex, then pattern search from the best
/// few grid points down to step 1e-6.
pub fn best_fixed_weights(scenes: &[SceneSamples], k: usize, grid: usize) -> Option<Blend> {
    if scenes.is_empty() || k == 0 || grid == 0 {
        return None;
    }
    let mut points: Vec<(f64, Vec<f64>)> = Vec::new();
    let mut w = vec![0usize; k];
    simplex_grid(k, 0, grid, &mut w, &mut |p| {
        let wf: Vec<f64> = p.iter().map(|&v| v as f64 / grid as f64).collect();
        if let Some(r) = mean_correlation(scenes, &wf) {
            points.push((r, wf));
        }
    });
    points.sort_by(|a, b| b.0.total_cmp(&a.0));
    let mut best: Option<Blend> = None;
    for (r0, start) in points.into_iter().take(5) {
        let (r, w) = refine(scenes, start, r0, 1.0 / grid as f64);
        if best.as_ref().is_none_or(|b| r > b.correlation) {
            best = Some(Blend { weights: w, correlation: r });
        }
    }
    best
}

fn simplex_grid(k: usize, i: usize, left: usize, w: &mut Vec<usize>, f: &mut dyn FnMut(&[usize])) {
    if i == k - 1 {
        w[i] = left;
        f(w);
        return;
    }
    for v in 0..=left {
        w[i] = v;
        simplex_grid(k, i + 1, left - v, w, f);
    }
}

/// Pattern search on the simplex: move weight `step` from one column to another while the
/// mean correlation improves; halve the step when nothing improves.
fn refine(scenes: &[SceneSamples], mut w: Vec<f64>, mut r: f64, mut step: f64) -> (f64, Vec<f64>) {
    let k = w.len();
    while step > 1e-6 {
        let mut improved = false;
        for from in 0..k {
            for to in 0..k {
                if from == to || w[from] <= 0.0 {
                    continue;
                }
                let d = step.min(w[from]);
                let mut c = w.clone();
                c[from] -= d;
                c[to] += d;
                if let Some(rc) = mean_correlation(scenes, &c) {
                    if rc > r + 1e-12 {
                        r = rc;
                        w = c;
                        improved = true;
                    }
                }
            }
        }
        if !improved {
            step *= 0.5;
        }
    }
    (r, w)
}

/// The mean of `v`; `None` when it is empty.
pub fn mean(v: &[f64]) -> Option<f64> {
    if v.is_empty() {
        None
    } else {
        Some(v.iter().sum::<f64>() / v.len() as f64)
    }
}

/// The mean of the values present (a column averaged over the scenes where it exists).
pub fn mean_of_present(values: impl IntoIterator<Item = Option<f64>>) -> Option<f64> {
    mean(&values.into_iter().flatten().collect::<Vec<f64>>())
}

/// `v` when it is finite.
pub fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pearson_hand_computed() {
        // x = 1,2,3 ; y = 2,4,7: means 2, 13/3; dx = -1,0,1; dy = -7/3,-1/3,8/3
        // sxy = 7/3 + 8/3 = 5; sxx = 2; syy = (49+1+64)/9 = 114/9
        let want = 5.0 / (2f64.sqrt() * (114.0f64 / 9.0).sqrt());
        assert!((pearson(&[1.0, 2.0, 3.0], &[2.0, 4.0, 7.0]).unwrap() - want).abs() < 1e-12);
        assert!((pearson(&[1.0, 2.0, 3.0], &[3.0, 2.0, 1.0]).unwrap() + 1.0).abs() < 1e-12);
        assert_eq!(pearson(&[1.0, 1.0, 1.0], &[1.0, 2.0, 3.0]), None);
        assert_eq!(pearson(&[1.0], &[1.0]), None);
    }

    #[test]
    fn exact_blend_recovers_a_planted_mix() {
        // x = 0.3·a + 0.7·b exactly: the fit finds α = 0.7 with correlation 1.
        let a = [1.0, 4.0, 2.0, 8.0, 5.0, 7.0];
        let b = [3.0, 1.0, 6.0, 2.0, 9.0, 4.0];
        let x: Vec<f64> = a.iter().zip(&b).map(|(p, q)| 0.3 * p + 0.7 * q).collect();
        let bl = best_blend(&x, &[&a, &b]).unwrap();
        assert!((bl.correlation - 1.0).abs() < 1e-12);
        assert!((bl.weights[1] - 0.7).abs() < 1e-9, "{:?}", bl.weights);
    }

    #[test]
    fn anti_correlated_column_gets_zero_weight() {
        let a = [1.0, 2.0, 3.0, 4.0, 5.0];
        let b = [5.0, 4.0, 3.0, 2.0, 1.0]; // exactly 6 − a: no part of x it could explain
        let x = [1.1, 2.0, 2.9, 4.2, 5.0];
        let bl = best_blend(&x, &[&a, &b]).unwrap();
        assert_eq!(bl.weights[1], 0.0);
        assert!((bl.correlation - pearson(&x, &a).unwrap()).abs() < 1e-12);
    }

    /// The exact fit equals a fine brute-force search over the simplex (and is never worse).
    #[test]
    fn exact_blend_matches_brute_force_on_random_data() {
        let mut rng = bvhq_core::rng::Rng::new(5);
        for trial in 0..200 {
            let n = 4 + trial % 8;
            let cols: Vec<Vec<f64>> = (0..3).map(|_| (0..n).map(|_| rng.f64() * 10.0).collect()).collect();
            let x: Vec<f64> = (0..n)
                .map(|i| cols[0][i] * rng.f64() + cols[1][i] * rng.f64() * 0.5 + rng.f64() * 3.0 - cols[2][i] * 0.2)
                .collect();
            let refs: Vec<&[f64]> = cols.iter().map(|c| c.as_slice()).collect();
            let exact = best_blend(&x, &refs).unwrap();
            let steps = 200;
            let mut brute = f64::NEG_INFINITY;
            for i in 0..=steps {
                for j in 0..=steps - i {
                    let w = [i as f64 / steps as f64, j as f64 / steps as f64, (steps - i - j) as f64 / steps as f64];
                    if let Some(r) = pearson(&x, &combine(&refs, &w)) {
                        brute = brute.max(r);
                    }
                }
            }
            assert!(exact.correlation >= brute - 1e-9, "trial {trial}: exact {} < brute {brute}", exact.correlation);
            assert!(exact.correlation - brute < 2e-3, "trial {trial}: exact {} ≫ brute {brute}", exact.correlation);
            assert!((exact.weights.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        }
    }

    #[test]
    fn fixed_weights_match_grid_search() {
        let mut rng = bvhq_core::rng::Rng::new(9);
        let data: Vec<(Vec<f64>, Vec<f64>, Vec<f64>)> = (0..4)
            .map(|_| {
                let a: Vec<f64> = (0..9).map(|_| rng.f64() * 10.0).collect();
                let b: Vec<f64> = (0..9).map(|_| rng.f64() * 10.0).collect();
                let x: Vec<f64> = a.iter().zip(&b).map(|(p, q)| 0.4 * p + 0.6 * q + rng.f64()).collect();
                (x, a, b)
            })
            .collect();
        let scenes: Vec<SceneSamples> =
            data.iter().map(|(x, a, b)| SceneSamples { x, columns: vec![a.as_slice(), b.as_slice()] }).collect();
        let best = best_fixed_weights(&scenes, 2, 20).unwrap();
        let mut brute = f64::NEG_INFINITY;
        for i in 0..=2000 {
            let w = [i as f64 / 2000.0, 1.0 - i as f64 / 2000.0];
            brute = brute.max(mean_correlation(&scenes, &w).unwrap());
        }
        assert!(best.correlation >= brute - 1e-7, "{} vs {brute}", best.correlation);
        assert!((best.weights[1] - 0.6).abs() < 0.2, "{:?}", best.weights);
    }
}
