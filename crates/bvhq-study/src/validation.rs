//! Out-of-sample statistics for the study: do the metrics *predict* the time of a tree they
//! were not fitted on?
//!
//! The paper's per-scene correlations (Aila, Karras & Laine 2013, §4) are in-sample: the blend
//! weights are fitted on the same builders they are scored on, and the models are nested, so
//! SAH+EPO+LCV can never score below SAH+EPO. This module gives the honest counterparts:
//!
//! - [`nnls`]: least squares with non-negative coefficients on up to a few columns, optionally
//!   with a free intercept, solved exactly by enumerating the active sets. With an intercept it
//!   is the paper's centred blend (ns ≈ a·SAH + b·EPO + c); without, Wodniok's uncentred fit
//!   (ns ≈ a·SAH + b·EPO), which predicts a time, not only an order;
//! - [`leave_one_out`]: each sample predicted by the fit on all the others (leave one builder
//!   out), scored by the correlation of predictions with measurements and the mean absolute
//!   percentage error;
//! - [`bootstrap_interval`] (from `bvhq_core::stats`): a percentile bootstrap interval of any
//!   statistic of the samples, deterministic for a seed;
//! - [`ols`]: unconstrained least squares, for the step from counted work to time
//!   (ns ≈ a·inner visits + b·leaf visits + c·triangle tests + d).

use crate::analysis::{pearson, solve};
pub use bvhq_core::stats::bootstrap_interval;
use serde::{Deserialize, Serialize};

/// A linear model y ≈ intercept + Σ coef_j · x_j.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LinearFit {
    pub coef: Vec<f64>,
    /// 0 for a fit without intercept.
    pub intercept: f64,
}

impl LinearFit {
    /// The model's value at sample `i` of `columns`.
    pub fn predict(&self, columns: &[&[f64]], i: usize) -> f64 {
        self.intercept + self.coef.iter().zip(columns).map(|(c, col)| c * col[i]).sum::<f64>()
    }
    /// Sum of squared residuals over the samples `idx`.
    fn sse(&self, y: &[f64], columns: &[&[f64]], idx: &[usize]) -> f64 {
        idx.iter().map(|&i| (y[i] - self.predict(columns, i)).powi(2)).sum()
    }
}

/// Least squares of `y[idx]` on the columns in `active` (and an intercept when asked), by the
/// normal equations; `None` when they are singular.
fn least_squares(y: &[f64], columns: &[&[f64]], idx: &[usize], active: &[usize], intercept: bool) -> Option<LinearFit> {
    let k = active.len() + intercept as usize;
    if k == 0 || idx.len() < k {
        return None;
    }
    // Design row of sample i: the active columns, then 1 for the intercept.
    let row = |i: usize| -> Vec<f64> {
        let mut r: Vec<f64> = active.iter().map(|&j| columns[j][i]).collect();
        if intercept {
            r.push(1.0);
        }
        r
    };
    let mut a = vec![vec![0.0; k]; k];
    let mut b = vec![0.0; k];
    for &i in idx {
        let r = row(i);
        for p in 0..k {
            b[p] += r[p] * y[i];
            for q in 0..k {
                a[p][q] += r[p] * r[q];
            }
        }
    }
    let w = solve(a, b)?;
    if !w.iter().all(|v| v.is_finite()) {
        return None;
    }
    let mut coef = vec![0.0; columns.len()];
    for (&j, &v) in active.iter().zip(&w) {
        coef[j] = v;
    }
    Some(LinearFit { coef, intercept: if intercept { w[k - 1] } else { 0.0 } })
}

/// Non-negative least squares of `y` on `columns` over the samples `idx` (the intercept, when
/// asked, is free): the best of the unconstrained fits on every subset of columns whose
/// coefficients are all non-negative. Exact, since the optimum lies in the relative interior
/// of one face of the cone, where it is that face's unconstrained fit. `None` when no subset
/// gives a fit (too few samples, or degenerate columns).
pub fn nnls(y: &[f64], columns: &[&[f64]], idx: &[usize], intercept: bool) -> Option<LinearFit> {
    let k = columns.len();
    assert!(k <= 8, "nnls enumerates 2^k active sets");
    let mut best: Option<(f64, LinearFit)> = None;
    let first = if intercept { 0u32 } else { 1 };
    for mask in first..(1u32 << k) {
        let active: Vec<usize> = (0..k).filter(|j| mask & (1 << j) != 0).collect();
        let Some(fit) = least_squares(y, columns, idx, &active, intercept) else { continue };
        if fit.coef.iter().any(|&c| c < 0.0) {
            continue;
        }
        let sse = fit.sse(y, columns, idx);
        if best.as_ref().is_none_or(|(b, _)| sse < *b) {
            best = Some((sse, fit));
        }
    }
    best.map(|(_, f)| f)
}

/// Unconstrained least squares of `y` on all `columns` over the samples `idx`.
pub fn ols(y: &[f64], columns: &[&[f64]], idx: &[usize], intercept: bool) -> Option<LinearFit> {
    least_squares(y, columns, idx, &(0..columns.len()).collect::<Vec<_>>(), intercept)
}

/// Predictions of every sample by the fit on all the others.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CrossValidation {
    pub predictions: Vec<f64>,
    /// Pearson correlation of the predictions with the measurements.
    pub correlation: Option<f64>,
    /// Mean of |prediction − measurement| / measurement.
    pub mape: f64,
}

/// Leave-one-out: sample i is predicted by `fit` made on every other sample. `None` when a
/// fit fails for some held-out sample.
pub fn leave_one_out(
    y: &[f64],
    columns: &[&[f64]],
    fit: impl Fn(&[f64], &[&[f64]], &[usize]) -> Option<LinearFit>,
) -> Option<CrossValidation> {
    let n = y.len();
    let mut predictions = Vec::with_capacity(n);
    for i in 0..n {
        let rest: Vec<usize> = (0..n).filter(|&j| j != i).collect();
        predictions.push(fit(y, columns, &rest)?.predict(columns, i));
    }
    Some(CrossValidation { correlation: pearson(&predictions, y), mape: mape(&predictions, y), predictions })
}

/// Mean absolute percentage error of `predictions` of `measured`: mean |p − m| ÷ m.
pub fn mape(predictions: &[f64], measured: &[f64]) -> f64 {
    predictions.iter().zip(measured).map(|(p, m)| ((p - m) / m).abs()).sum::<f64>() / measured.len() as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use bvhq_core::rng::Rng;

    fn all(n: usize) -> Vec<usize> {
        (0..n).collect()
    }

    /// A deterministic pseudo-random sequence for synthetic data.
    fn noise(seed: u64, n: usize) -> Vec<f64> {
        let mut r = Rng::new(seed);
        (0..n).map(|_| r.f64() - 0.5).collect()
    }

    #[test]
    fn nnls_recovers_planted_coefficients_and_clamps_negative_ones() {
        let a: Vec<f64> = (0..12).map(|i| 40.0 + 3.0 * i as f64 + 5.0 * (i % 3) as f64).collect();
        let b: Vec<f64> = (0..12).map(|i| 2.0 + ((i * 7) % 5) as f64).collect();
        // y = 2·a + 7·b + 11, no noise: recovered exactly with an intercept.
        let y: Vec<f64> = a.iter().zip(&b).map(|(a, b)| 2.0 * a + 7.0 * b + 11.0).collect();
        let f = nnls(&y, &[&a, &b], &all(12), true).unwrap();
        assert!((f.coef[0] - 2.0).abs() < 1e-9 && (f.coef[1] - 7.0).abs() < 1e-9, "{f:?}");
        assert!((f.intercept - 11.0).abs() < 1e-7, "{f:?}");
        // Without intercept and with a planted negative weight on b the constraint binds.
        let y: Vec<f64> = a.iter().zip(&b).map(|(a, b)| 3.0 * a - 4.0 * b).collect();
        let f = nnls(&y, &[&a, &b], &all(12), false).unwrap();
        assert_eq!(f.coef[1], 0.0);
        assert_eq!(f.intercept, 0.0);
        // Against a brute-force grid over c ≥ 0: nothing on the grid fits better.
        let sse = |c0: f64, c1: f64| -> f64 { (0..12).map(|i| (y[i] - c0 * a[i] - c1 * b[i]).powi(2)).sum() };
        let best = sse(f.coef[0], f.coef[1]);
        for g0 in 0..=400 {
            for g1 in 0..=40 {
                assert!(sse(g0 as f64 * 0.01, g1 as f64 * 0.05) >= best - 1e-9);
            }
        }
    }

    #[test]
    fn leave_one_out_equals_refitting_by_hand() {
        let n = 9;
        let x: Vec<f64> = (0..n).map(|i| 10.0 + i as f64).collect();
        let e = noise(3, n);
        let y: Vec<f64> = x.iter().zip(&e).map(|(x, e)| 5.0 + 2.0 * x + e).collect();
        let cv = leave_one_out(&y, &[&x], |y, c, idx| ols(y, c, idx, true)).unwrap();
        // A straightforward reference: the closed-form simple regression on the other points.
        for i in 0..n {
            let pts: Vec<(f64, f64)> = (0..n).filter(|&j| j != i).map(|j| (x[j], y[j])).collect();
            let m = pts.len() as f64;
            let (mx, my) = (pts.iter().map(|p| p.0).sum::<f64>() / m, pts.iter().map(|p| p.1).sum::<f64>() / m);
            let slope = pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum::<f64>()
                / pts.iter().map(|p| (p.0 - mx).powi(2)).sum::<f64>();
            let pred = my + slope * (x[i] - mx);
            assert!((cv.predictions[i] - pred).abs() < 1e-9, "sample {i}: {} vs {pred}", cv.predictions[i]);
        }
        let mape: f64 = (0..n).map(|i| ((cv.predictions[i] - y[i]) / y[i]).abs()).sum::<f64>() / n as f64;
        assert!((cv.mape - mape).abs() < 1e-15);
        assert!(cv.correlation.unwrap() > 0.99);
    }

    /// An extra free column fitted to noise raises the in-sample fit but not the
    /// out-of-sample one: the reason the study reports both.
    #[test]
    fn a_noise_column_helps_in_sample_only() {
        let n = 10;
        let x: Vec<f64> = (0..n).map(|i| 50.0 + 4.0 * i as f64).collect();
        let y: Vec<f64> = x.iter().zip(noise(8, n)).map(|(x, e)| x + 12.0 * e).collect();
        let junk: Vec<f64> = noise(99, n).iter().map(|v| 10.0 + v).collect();
        let fit1 = nnls(&y, &[&x], &all(n), true).unwrap();
        let fit2 = nnls(&y, &[&x, &junk], &all(n), true).unwrap();
        assert!(fit2.sse(&y, &[&x, &junk], &all(n)) <= fit1.sse(&y, &[&x], &all(n)));
        let cv1 = leave_one_out(&y, &[&x], |y, c, i| nnls(y, c, i, true)).unwrap();
        let cv2 = leave_one_out(&y, &[&x, &junk], |y, c, i| nnls(y, c, i, true)).unwrap();
        assert!(cv2.mape >= cv1.mape * 0.9, "noise column: out-of-sample MAPE {} vs {}", cv2.mape, cv1.mape);
    }

    #[test]
    fn ols_recovers_planted_per_operation_costs() {
        // ns = 1.7·inner + 0.4·leaves + 0.9·tris + 20 with small noise.
        let n = 40;
        let inner: Vec<f64> = (0..n).map(|i| 10.0 + (i * 37 % 23) as f64).collect();
        let leaves: Vec<f64> = (0..n).map(|i| 1.0 + (i * 11 % 7) as f64).collect();
        let tris: Vec<f64> = (0..n).map(|i| 3.0 + (i * 5 % 13) as f64).collect();
        let e = noise(5, n);
        let y: Vec<f64> =
            (0..n).map(|i| 1.7 * inner[i] + 0.4 * leaves[i] + 0.9 * tris[i] + 20.0 + 0.01 * e[i]).collect();
        let f = ols(&y, &[&inner, &leaves, &tris], &all(n), true).unwrap();
        for (got, want) in f.coef.iter().zip([1.7, 0.4, 0.9]) {
            assert!((got - want).abs() < 0.01, "{f:?}");
        }
        assert!((f.intercept - 20.0).abs() < 0.1, "{f:?}");
    }

    #[test]
    fn bootstrap_interval_covers_the_truth_and_is_deterministic() {
        let n = 200;
        let x: Vec<f64> = noise(1, n);
        let y: Vec<f64> = x.iter().zip(noise(2, n)).map(|(x, e)| x + 0.5 * e).collect();
        let stat = |idx: &[usize]| {
            let (a, b): (Vec<f64>, Vec<f64>) = idx.iter().map(|&i| (x[i], y[i])).unzip();
            pearson(&a, &b)
        };
        let r = stat(&all(n)).unwrap();
        let (lo, hi) = bootstrap_interval(n, 400, 0.95, 7, stat).unwrap();
        assert!(lo < r && r < hi && hi - lo < 0.2, "{lo} {r} {hi}");
        assert_eq!(bootstrap_interval(n, 400, 0.95, 7, stat), Some((lo, hi)));
        let small = bootstrap_interval(12, 400, 0.95, 7, |idx| {
            let (a, b): (Vec<f64>, Vec<f64>) = idx.iter().map(|&i| (x[i], y[i])).unzip();
            pearson(&a, &b)
        })
        .unwrap();
        assert!(small.1 - small.0 > hi - lo, "fewer samples, wider interval");
    }
}
