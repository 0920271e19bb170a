//! Per-ray traversal counters and their summary over a ray set.
//!
//! Counted as the paper's cost model counts: an inner node is *visited* when its two child
//! boxes are tested (the root always is), a leaf when its triangles are tested, and every
//! triangle test. The root of a tree that is a single leaf counts as one leaf visit. The
//! expected visits for rays that hit the root box are what the SAH predicts.

use serde::{Deserialize, Serialize};

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct RayCounters {
    pub inner: u32,
    pub leaves: u32,
    pub tris: u32,
}

/// Mean and population standard deviation of one counter.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct MeanSd {
    pub mean: f64,
    pub sd: f64,
}

impl MeanSd {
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
    pub rays: usize,
    pub inner: MeanSd,
    pub leaves: MeanSd,
    pub tris: MeanSd,
}

impl CounterSummary {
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
