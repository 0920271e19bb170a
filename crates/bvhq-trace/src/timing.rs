//! Measurement: warm-up, then repeated timed runs, reported as the median and the spread
//! (quartiles, min, max) of ns per ray. When several trees are compared, their runs are
//! interleaved (A B C A B C …) so that drift of the machine (frequency, other load) hits all
//! trees alike. The timing thread is pinned to its current CPU where the OS allows (Linux
//! `sched_setaffinity`) and unpinned afterwards. Defaults: 2 warm-up runs and 10 measured
//! runs per tree, as in the reference framework of Aila & Laine (2 warm-up + 10 launches).

use crate::layout::TraceLayout;
use crate::rays::RaySet;
use crate::scalar::{trace_rays, trace_scalar_parallel, TraceResult};
use crate::simd::{trace_simd_with, Isa, SimdVariant};
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// What to time.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kernel", rename_all = "snake_case")]
pub enum Kernel {
    /// Single-threaded scalar kernel (counters off).
    Scalar,
    /// Scalar kernel on every rayon thread over blocks of rays (throughput; ns/ray is wall
    /// time over rays).
    ScalarParallel,
    /// Single-threaded lockstep kernel (counters off).
    Simd { width: usize, variant: SimdVariant, isa: Isa },
    /// Single-threaded throughput kernel with `rays_in_flight` interleaved rays (counters off).
    Throughput { rays_in_flight: usize },
}

impl Kernel {
    pub fn name(&self) -> String {
        match self {
            Kernel::Scalar => "scalar".into(),
            Kernel::ScalarParallel => format!("scalar_parallel({} threads)", rayon::current_num_threads()),
            Kernel::Simd { width, variant, isa } => format!("simd{width}_{}_{}", variant.name(), isa.name()),
            Kernel::Throughput { rays_in_flight } => format!("throughput{rays_in_flight}"),
        }
    }

    /// Runs the kernel once without counters.
    pub fn run(&self, layout: &TraceLayout, rays: &RaySet) -> TraceResult {
        match *self {
            Kernel::Scalar => trace_rays(layout, &rays.rays, rays.query(), false),
            Kernel::ScalarParallel => trace_scalar_parallel(layout, rays, false),
            Kernel::Simd { width, variant, isa } => {
                trace_simd_with(layout, &rays.rays, rays.query(), width, variant, isa, false).0
            }
            Kernel::Throughput { rays_in_flight } => {
                crate::throughput::trace_throughput_with(layout, &rays.rays, rays.query(), rays_in_flight, false)
            }
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TimingParams {
    pub warmup: usize,
    pub reps: usize,
    /// Pin the timing thread to one CPU (single-threaded kernels only).
    pub pin: bool,
}

impl Default for TimingParams {
    fn default() -> Self {
        TimingParams { warmup: 2, reps: 10, pin: true }
    }
}

/// The timing of one tree: ns per ray of every measured run, and their summary.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Timing {
    pub builder: String,
    pub kernel: String,
    pub rays: usize,
    pub median_ns_per_ray: f64,
    /// First and third quartiles (linear interpolation), minimum and maximum.
    pub q1_ns_per_ray: f64,
    pub q3_ns_per_ray: f64,
    pub min_ns_per_ray: f64,
    pub max_ns_per_ray: f64,
    pub samples_ns_per_ray: Vec<f64>,
    /// Whether the thread was pinned to a CPU.
    pub pinned: bool,
}

impl Timing {
    pub fn mrays_per_s(&self) -> f64 {
        if self.median_ns_per_ray > 0.0 {
            1e3 / self.median_ns_per_ray
        } else {
            0.0
        }
    }
    /// (q3 − q1) / median.
    pub fn relative_iqr(&self) -> f64 {
        if self.median_ns_per_ray > 0.0 {
            (self.q3_ns_per_ray - self.q1_ns_per_ray) / self.median_ns_per_ray
        } else {
            0.0
        }
    }
}

/// Quantile with linear interpolation of sorted values.
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let x = q * (sorted.len() - 1) as f64;
    let i = x.floor() as usize;
    let j = (i + 1).min(sorted.len() - 1);
    sorted[i] + (sorted[j] - sorted[i]) * (x - i as f64)
}

/// Times `kernel` on every layout, interleaved: `warmup` rounds, then `reps` measured rounds
/// of one run per layout each. Returns one [`Timing`] per layout, in order.
pub fn measure_interleaved(
    layouts: &[&TraceLayout],
    rays: &RaySet,
    kernel: Kernel,
    params: &TimingParams,
) -> Vec<Timing> {
    let pinned = params.pin && kernel != Kernel::ScalarParallel && affinity::pin_current();
    let n = rays.len().max(1) as f64;
    let mut samples = vec![Vec::with_capacity(params.reps); layouts.len()];
    for round in 0..params.warmup + params.reps {
        for (i, layout) in layouts.iter().enumerate() {
            let start = Instant::now();
            let r = kernel.run(layout, rays);
            let ns = start.elapsed().as_nanos() as f64;
            std::hint::black_box(&r);
            if round >= params.warmup {
                samples[i].push(ns / n);
            }
        }
    }
    if pinned {
        affinity::unpin();
    }
    layouts
        .iter()
        .zip(samples)
        .map(|(layout, s)| {
            let mut sorted = s.clone();
            sorted.sort_by(|a, b| a.total_cmp(b));
            Timing {
                builder: layout.builder.clone(),
                kernel: kernel.name(),
                rays: rays.len(),
                median_ns_per_ray: quantile(&sorted, 0.5),
                q1_ns_per_ray: quantile(&sorted, 0.25),
                q3_ns_per_ray: quantile(&sorted, 0.75),
                min_ns_per_ray: sorted.first().copied().unwrap_or(0.0),
                max_ns_per_ray: sorted.last().copied().unwrap_or(0.0),
                samples_ns_per_ray: s,
                pinned,
            }
        })
        .collect()
}

/// The machine a measurement ran on.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MachineInfo {
    pub cpu: String,
    pub logical_cpus: usize,
    pub rayon_threads: usize,
    pub features: Vec<String>,
    pub simd_isa: Isa,
    pub os: String,
    pub arch: String,
}

pub fn machine_info() -> MachineInfo {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|s| s.trim().to_string())
        })
        .unwrap_or_else(|| "unknown".into());
    #[allow(unused_mut)]
    let mut features = Vec::new();
    #[cfg(target_arch = "x86_64")]
    {
        macro_rules! f {
            ($($name:tt),*) => {$(if is_x86_feature_detected!($name) { features.push($name.to_string()); })*};
        }
        f!("sse4.2", "avx", "avx2", "fma", "bmi2", "avx512f", "avx512bw", "avx512vl");
    }
    MachineInfo {
        cpu,
        logical_cpus: std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1),
        rayon_threads: rayon::current_num_threads(),
        features,
        simd_isa: Isa::best(),
        os: std::env::consts::OS.into(),
        arch: std::env::consts::ARCH.into(),
    }
}

/// Thread pinning (Linux only; elsewhere a no-op that reports "not pinned").
mod affinity {
    #[cfg(target_os = "linux")]
    thread_local! {
        static SAVED: std::cell::RefCell<Option<libc::cpu_set_t>> = const { std::cell::RefCell::new(None) };
    }

    /// Pins the calling thread to the CPU it runs on; true on success.
    #[cfg(target_os = "linux")]
    pub fn pin_current() -> bool {
        // SAFETY: plain libc calls on a zeroed cpu_set_t owned by this frame.
        unsafe {
            let cpu = libc::sched_getcpu();
            if cpu < 0 {
                return false;
            }
            let mut old: libc::cpu_set_t = std::mem::zeroed();
            if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut old) != 0 {
                return false;
            }
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            libc::CPU_SET(cpu as usize, &mut set);
            if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) != 0 {
                return false;
            }
            SAVED.with(|s| *s.borrow_mut() = Some(old));
            true
        }
    }

    #[cfg(target_os = "linux")]
    pub fn unpin() {
        SAVED.with(|s| {
            if let Some(old) = s.borrow_mut().take() {
                // SAFETY: restores the mask saved by `pin_current`.
                unsafe {
                    libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &old);
                }
            }
        });
    }

    #[cfg(not(target_os = "linux"))]
    pub fn pin_current() -> bool {
        false
    }
    #[cfg(not(target_os = "linux"))]
    pub fn unpin() {}
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn quantiles_hand_worked() {
        let v = [1.0, 2.0, 3.0, 4.0, 5.0];
        assert_eq!(quantile(&v, 0.5), 3.0);
        assert_eq!(quantile(&v, 0.25), 2.0);
        assert_eq!(quantile(&[1.0, 2.0], 0.5), 1.5);
        assert_eq!(quantile(&[], 0.5), 0.0);
    }
}
