//! Per-ray traversal counters and their summary over a ray set.
//!
//! Counted as the paper's cost model counts: an inner node is *visited* when its two child
//! boxes are tested (the root always is), a leaf when its triangles are tested, and every
//! triangle test. The root of a tree that is a single leaf counts as one leaf visit. The
//! expected visits for rays that hit the root box are what the SAH predicts.

use serde::{Deserialize, Serialize};

/// What one ray's traversal did, counted as the paper's cost model counts.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[repr(C)]
pub struct RayCounters {
    /// Inner nodes visited (both child boxes tested).
    pub inner: u32,
    /// Leaves visited (their triangles tested).
    pub leaves: u32,
    /// Ray–triangle tests.
    pub tris: u32,
}

/// Mean and population standard deviation of one counter.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct MeanSd {
    /// Mean over the rays.
    pub mean: f64,
    /// Population standard deviation over the rays.
    pub sd: f64,
}

impl MeanSd {
    /// Mean and population standard deviation of `values` (both 0 for none).
    pub fn of(values: impl Iterator<Item = u32> + Clone) -> MeanSd {
        let n = values.clone().count();
        if n == 0 {
            return MeanSd::default();
        }
        let mean = values.clone().map(|v| v as f64).sum::<f64>() / n as f64;
        let var = values.map(|v| (v as f64 - mean).powi(2)).sum::<f64>() / n as f64;
        MeanSd { mean, sd: var.sqrt() }
    }
}

/// Counters over a ray set. `leaves.sd` is the paper's LCV (leaf count variability).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CounterSummary {
    /// Number of rays summarised.
    pub rays: usize,
    /// Inner nodes visited per ray.
    pub inner: MeanSd,
    /// Leaves visited per ray; its `sd` is the LCV.
    pub leaves: MeanSd,
    /// Triangle tests per ray.
    pub tris: MeanSd,
}

impl CounterSummary {
    /// Summarises the per-ray counters `c`.
    pub fn of(c: &[RayCounters]) -> CounterSummary {
        CounterSummary {
            rays: c.len(),
            inner: MeanSd::of(c.iter().map(|x| x.inner)),
            leaves: MeanSd::of(c.iter().map(|x| x.leaves)),
            tris: MeanSd::of(c.iter().map(|x| x.tris)),
        }
    }
    /// The measured cost in the units of the SAH: C_inn·inner + C_tri·triangles per ray.
    pub fn cost(&self, c_inn: f64, c_tri: f64) -> f64 {
        c_inn * self.inner.mean + c_tri * self.tris.mean
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn hand_worked_summary() {
        let c = [RayCounters { inner: 1, leaves: 1, tris: 2 }, RayCounters { inner: 3, leaves: 3, tris: 2 }];
        let s = CounterSummary::of(&c);
        assert_eq!(s.inner.mean, 2.0);
        assert_eq!(s.leaves.sd, 1.0);
        assert_eq!(s.tris.sd, 0.0);
        assert_eq!(s.cost(1.2, 1.0), 4.4);
        assert_eq!(CounterSummary::of(&[]).rays, 0);
    }
}
