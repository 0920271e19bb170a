//! Small statistics shared by the timing (bvhq-trace) and the study's analysis: quantiles and
//! a seeded percentile bootstrap, deterministic for a seed (built on [`crate::rng`]).

use crate::rng::Rng;

/// Quantile `q` in [0, 1] of sorted values, with linear interpolation; 0 for no values.
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let x = q.clamp(0.0, 1.0) * (sorted.len() - 1) as f64;
    let i = x.floor() as usize;
    let j = (i + 1).min(sorted.len() - 1);
    sorted[i] + (sorted[j] - sorted[i]) * (x - i as f64)
}

/// The median of `values` (any order); 0 for none.
pub fn median(values: &[f64]) -> f64 {
    let mut s = values.to_vec();
    s.sort_by(f64::total_cmp);
    quantile(&s, 0.5)
}

/// A percentile bootstrap interval: `stat` on `reps` resamples (with replacement) of the
/// sample indices 0..n, the `(1 − level)/2` and `(1 + level)/2` quantiles of the values it
/// returns (resamples where it returns `None` are dropped). Deterministic for `seed`. `None`
/// when n is 0 or fewer than half the resamples give a value.
pub fn bootstrap_interval(
    n: usize,
    reps: usize,
    level: f64,
    seed: u64,
    stat: impl Fn(&[usize]) -> Option<f64>,
) -> Option<(f64, f64)> {
    if n == 0 {
        return None;
    }
    let mut rng = Rng::new(seed);
    let mut values = Vec::with_capacity(reps);
    let mut idx = vec![0usize; n];
    for _ in 0..reps {
        for v in idx.iter_mut() {
            *v = rng.below(n as u64) as usize;
        }
        if let Some(s) = stat(&idx) {
            values.push(s);
        }
    }
    if values.is_empty() || values.len() * 2 < reps {
        return None;
    }
    values.sort_by(f64::total_cmp);
    Some((quantile(&values, (1.0 - level) / 2.0), quantile(&values, (1.0 + level) / 2.0)))
}

/// The bootstrap interval of the median of `samples` (`reps` resamples, seeded).
pub fn median_interval(samples: &[f64], reps: usize, level: f64, seed: u64) -> Option<(f64, f64)> {
    bootstrap_interval(samples.len(), reps, level, seed, |idx| {
        Some(median(&idx.iter().map(|&i| samples[i]).collect::<Vec<_>>()))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_hand_worked() {
        let v = [1.0, 2.0, 4.0, 8.0];
        assert_eq!(quantile(&v, 0.0), 1.0);
        assert_eq!(quantile(&v, 1.0), 8.0);
        assert_eq!(quantile(&v, 0.5), 3.0);
        assert_eq!(quantile(&v, 0.25), 1.75);
        assert_eq!(median(&[5.0, 1.0, 3.0]), 3.0);
        assert_eq!(quantile(&[], 0.5), 0.0);
    }

    #[test]
    fn median_interval_narrows_with_more_samples_and_is_seeded() {
        let mut r = Rng::new(4);
        let few: Vec<f64> = (0..8).map(|_| 100.0 + 10.0 * r.f64()).collect();
        let many: Vec<f64> = (0..400).map(|_| 100.0 + 10.0 * r.f64()).collect();
        let (a, b) = median_interval(&few, 300, 0.95, 1).unwrap();
        let (c, d) = median_interval(&many, 300, 0.95, 1).unwrap();
        assert!(a <= median(&few) && median(&few) <= b);
        assert!(c < 105.5 && d > 104.5 && d - c < b - a, "{c} {d} vs {a} {b}");
        assert_eq!(median_interval(&few, 300, 0.95, 1), Some((a, b)));
        // Identical samples: a zero-width interval.
        assert_eq!(median_interval(&[7.0; 5], 50, 0.95, 3), Some((7.0, 7.0)));
        assert_eq!(median_interval(&[], 50, 0.95, 3), None);
    }
}
