//! LCV, leaf count variability (Aila, Karras & Laine 2013, §4.2): the population standard
//! deviation, over a ray set, of the number of leaves each ray processes:
//! LCV = sqrt(E\[N_l²\] − E\[N_l\]²). Computed in f64 with a two-pass formula for stability.

/// Population standard deviation of per-ray leaf counts (0 for an empty set).
pub fn leaf_count_variability(leaves_per_ray: &[u32]) -> f64 {
    if leaves_per_ray.is_empty() {
        return 0.0;
    }
    let n = leaves_per_ray.len() as f64;
    let mean = leaves_per_ray.iter().map(|&x| x as f64).sum::<f64>() / n;
    let var = leaves_per_ray.iter().map(|&x| (x as f64 - mean).powi(2)).sum::<f64>() / n;
    var.sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hand_worked() {
        assert_eq!(leaf_count_variability(&[]), 0.0);
        assert_eq!(leaf_count_variability(&[3, 3, 3]), 0.0);
        // mean 2, deviations ±1 -> sd 1
        assert!((leaf_count_variability(&[1, 3, 1, 3]) - 1.0).abs() < 1e-12);
        // E[x²] − E[x]² for [0, 0, 6]: 12 − 4 = 8
        assert!((leaf_count_variability(&[0, 0, 6]) - 8f64.sqrt()).abs() < 1e-12);
    }
}
