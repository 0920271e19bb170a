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
    Simd {
        /// Lanes per packet (one of [`crate::simd::WIDTHS`]).
        width: usize,
        /// While-while or speculative.
        variant: SimdVariant,
        /// The instruction set of the lane loops.
        isa: Isa,
    },
    /// Single-threaded throughput kernel with `rays_in_flight` interleaved rays (counters off).
    Throughput {
        /// Rays traversed together by the one thread.
        rays_in_flight: usize,
    },
}

impl Kernel {
    /// The kernel's name in results (`scalar`, `simd32_while_while_avx2`, `throughput8`).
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

/// How a timing is measured (recorded with every result).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TimingParams {
    /// Unmeasured runs per layout before the measured ones.
    pub warmup: usize,
    /// Measured runs per layout (the minimum when the repetitions adapt).
    pub reps: usize,
    /// Pin the timing thread to one CPU (single-threaded kernels only).
    pub pin: bool,
    /// Adaptive repetitions: after `reps` runs, layouts whose median's bootstrap 95% interval
    /// is wider than ± this fraction of the median get more runs (interleaved among them)
    /// until it is not, or until `max_reps`. 0 turns adapting off.
    #[serde(default)]
    pub target_ci: f64,
    /// The cap on measured runs per layout when adapting (at least `reps`).
    #[serde(default)]
    pub max_reps: usize,
}

impl Default for TimingParams {
    fn default() -> Self {
        TimingParams { warmup: 2, reps: 10, pin: true, target_ci: 0.0, max_reps: 10 }
    }
}

/// Bootstrap resamples for the interval of a median, and their seed (fixed: the interval is a
/// deterministic function of the samples).
pub const CI_RESAMPLES: usize = 400;
const CI_SEED: u64 = 0x5eed;

/// The bootstrap 95% interval of the median of `samples`.
pub fn median_ci(samples: &[f64]) -> (f64, f64) {
    bvhq_core::stats::median_interval(samples, CI_RESAMPLES, 0.95, CI_SEED).unwrap_or((0.0, 0.0))
}

/// Whether `samples` are precise enough: half the interval's width at most `width`
/// times the median.
fn converged(samples: &[f64], width: f64) -> bool {
    let m = bvhq_core::stats::median(samples);
    let (lo, hi) = median_ci(samples);
    m > 0.0 && (hi - lo) * 0.5 <= width * m
}

/// The timing of one tree: ns per ray of every measured run, and their summary.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Timing {
    /// The tree's builder.
    pub builder: String,
    /// [`Kernel::name`] of the kernel timed.
    pub kernel: String,
    /// Rays per run.
    pub rays: usize,
    /// Median over the measured runs of wall time per ray, in nanoseconds.
    pub median_ns_per_ray: f64,
    /// First and third quartiles (linear interpolation), minimum and maximum.
    pub q1_ns_per_ray: f64,
    /// Third quartile (see `q1_ns_per_ray`).
    pub q3_ns_per_ray: f64,
    /// Fastest run.
    pub min_ns_per_ray: f64,
    /// Slowest run.
    pub max_ns_per_ray: f64,
    /// Every measured run, in the order measured.
    pub samples_ns_per_ray: Vec<f64>,
    /// The bootstrap 95% interval of the median ([`median_ci`]).
    #[serde(default)]
    pub ci_low_ns_per_ray: f64,
    /// Upper end of the interval.
    #[serde(default)]
    pub ci_high_ns_per_ray: f64,
    /// Whether the interval is as narrow as asked (always true when not adapting).
    #[serde(default)]
    pub converged: bool,
    /// Whether the thread was pinned to a CPU.
    pub pinned: bool,
}

impl Timing {
    /// Millions of rays per second at the median (0 when the median is 0).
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

pub use bvhq_core::stats::quantile;

/// Times `kernel` on every layout, interleaved: `warmup` rounds, then `reps` measured rounds
/// of one run per layout each; when adapting (`target_ci` > 0), further rounds over the layouts
/// whose median is not yet known to ± `target_ci` (bootstrap 95% interval), up to `max_reps`.
/// Returns one [`Timing`] per layout, in order.
pub fn measure_interleaved(
    layouts: &[&TraceLayout],
    rays: &RaySet,
    kernel: Kernel,
    params: &TimingParams,
) -> Vec<Timing> {
    let pin = params.pin && kernel != Kernel::ScalarParallel;
    let names: Vec<(&str, String)> = layouts.iter().map(|l| (l.builder.as_str(), kernel.name())).collect();
    interleaved(&names, rays, pin, params, |i| {
        std::hint::black_box(kernel.run(layouts[i], rays));
    })
}

/// [`measure_interleaved`] for wide layouts: the wide kernel ([`crate::wide_kernel`], counters
/// off) with instruction set `isa` (an unsupported one is replaced by [`Isa::best`]), every
/// layout timed in interleaved rounds with the same warm-up, repetitions, adaptation and
/// pinning. The kernel name is `wide{W}_{isa}`, W the layout's width.
pub fn measure_interleaved_wide(
    layouts: &[&crate::wide_layout::WideLayout],
    rays: &RaySet,
    isa: Isa,
    params: &TimingParams,
) -> Vec<Timing> {
    let isa = if isa.supported() { isa } else { Isa::best() };
    let names: Vec<(&str, String)> =
        layouts.iter().map(|l| (l.builder.as_str(), format!("wide{}_{}", l.width, isa.name()))).collect();
    interleaved(&names, rays, params.pin, params, |i| {
        std::hint::black_box(crate::wide_kernel::trace_wide_with(layouts[i], &rays.rays, rays.query(), isa, false));
    })
}

/// The interleaved timing loop of [`measure_interleaved`]: `run(i)` traces `rays` once through
/// tree `i`, whose builder and kernel names are `names[i]`.
fn interleaved(
    names: &[(&str, String)],
    rays: &RaySet,
    pin: bool,
    params: &TimingParams,
    mut run: impl FnMut(usize),
) -> Vec<Timing> {
    let pinned = pin && affinity::pin_current();
    let n = rays.len().max(1) as f64;
    let mut samples = vec![Vec::with_capacity(params.reps); names.len()];
    let mut active: Vec<usize> = (0..names.len()).collect();
    let cap = params.max_reps.max(params.reps);
    let mut round = 0usize;
    while !active.is_empty() {
        for &i in &active {
            let start = Instant::now();
            run(i);
            let ns = start.elapsed().as_nanos() as f64;
            if round >= params.warmup {
                samples[i].push(ns / n);
            }
        }
        round += 1;
        if round >= params.warmup + params.reps {
            active.retain(|&i| {
                params.target_ci > 0.0 && samples[i].len() < cap && !converged(&samples[i], params.target_ci)
            });
        }
    }
    if pinned {
        affinity::unpin();
    }
    let converged_all = |s: &[f64]| params.target_ci <= 0.0 || converged(s, params.target_ci);
    names
        .iter()
        .zip(samples)
        .map(|((builder, kernel), s)| {
            let ok = converged_all(&s);
            Timing::from_samples(builder, kernel, rays.len(), s, ok, pinned)
        })
        .collect()
}

impl Timing {
    /// The summary of measured runs `samples` (ns per ray, in the order measured) of `kernel`
    /// on the tree of `builder`: median, quartiles, extremes and the median's bootstrap
    /// interval.
    pub fn from_samples(
        builder: &str,
        kernel: &str,
        rays: usize,
        samples: Vec<f64>,
        converged: bool,
        pinned: bool,
    ) -> Timing {
        let mut sorted = samples.clone();
        sorted.sort_by(|a, b| a.total_cmp(b));
        let (ci_low_ns_per_ray, ci_high_ns_per_ray) = median_ci(&samples);
        Timing {
            ci_low_ns_per_ray,
            ci_high_ns_per_ray,
            converged,
            builder: builder.to_string(),
            kernel: kernel.to_string(),
            rays,
            median_ns_per_ray: quantile(&sorted, 0.5),
            q1_ns_per_ray: quantile(&sorted, 0.25),
            q3_ns_per_ray: quantile(&sorted, 0.75),
            min_ns_per_ray: sorted.first().copied().unwrap_or(0.0),
            max_ns_per_ray: sorted.last().copied().unwrap_or(0.0),
            samples_ns_per_ray: samples,
            pinned,
        }
    }
}

/// The machine a measurement ran on.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MachineInfo {
    /// CPU model name (`/proc/cpuinfo`).
    pub cpu: String,
    /// Logical CPUs the OS reports.
    pub logical_cpus: usize,
    /// Threads of the rayon pool the parallel kernels use.
    pub rayon_threads: usize,
    /// The SIMD-relevant CPU features detected.
    pub features: Vec<String>,
    /// The ISA the SIMD kernel runs with ([`Isa::best`]).
    pub simd_isa: Isa,
    /// Operating system (`std::env::consts::OS`).
    pub os: String,
    /// CPU architecture (`std::env::consts::ARCH`).
    pub arch: String,
}

/// Describes this machine ([`MachineInfo`]).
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
    fn adaptive_repetitions_stop_when_precise_enough_or_at_the_cap() {
        let scene = bvhq_core::testing::random_soup(200, 0.1, 1);
        let bvh = crate::brute::median_split_tree(&scene);
        let layout = TraceLayout::from_bvh(&bvh, &scene).unwrap();
        let rays =
            RaySet::generate(&scene, &bvh, &crate::RayParams { width: 16, height: 12, ..Default::default() }).unwrap();
        let layouts = [&layout, &layout];
        let base = TimingParams { warmup: 0, reps: 4, pin: false, target_ci: 0.0, max_reps: 9 };
        // Not adapting: exactly `reps` runs, whatever the cap.
        for t in measure_interleaved(&layouts, &rays, Kernel::Scalar, &base) {
            assert_eq!(t.samples_ns_per_ray.len(), 4);
            assert!(t.converged);
            assert!(t.ci_low_ns_per_ray <= t.median_ns_per_ray && t.median_ns_per_ray <= t.ci_high_ns_per_ray);
        }
        // A loose width is met at once; an impossible one runs to the cap (unless the runs are
        // all equal, when the interval has zero width and is narrow enough).
        let loose = TimingParams { target_ci: 10.0, ..base };
        for t in measure_interleaved(&layouts, &rays, Kernel::Scalar, &loose) {
            assert_eq!(t.samples_ns_per_ray.len(), 4);
        }
        let tight = TimingParams { target_ci: 1e-12, ..base };
        for t in measure_interleaved(&layouts, &rays, Kernel::Scalar, &tight) {
            let n = t.samples_ns_per_ray.len();
            assert!(n == 9 || (t.converged && t.ci_low_ns_per_ray == t.ci_high_ns_per_ray), "{n} runs");
            assert_eq!(t.converged, t.ci_high_ns_per_ray - t.ci_low_ns_per_ray <= 2e-12 * t.median_ns_per_ray);
        }
    }

    #[test]
    fn wide_timing_runs_every_layout_reps_times() {
        let scene = bvhq_core::testing::random_soup(200, 0.1, 1);
        let bvh = crate::brute::median_split_tree(&scene);
        let rays =
            RaySet::generate(&scene, &bvh, &crate::RayParams { width: 16, height: 12, ..Default::default() }).unwrap();
        let wide = bvhq_core::WideBvh {
            width: 4,
            nodes: vec![bvhq_core::WideNode::leaf(scene.bounds(), 0, bvh.refs.len() as u32)],
            refs: bvh.refs.clone(),
            info: bvh.info.clone(),
            collapse: serde_json::json!({"collapse": "manual"}),
        };
        let layout = crate::wide_layout::WideLayout::from_wide(&wide, &scene).unwrap();
        let params = TimingParams { warmup: 1, reps: 3, pin: false, target_ci: 0.0, max_reps: 3 };
        let t = measure_interleaved_wide(&[&layout, &layout], &rays, Isa::Portable, &params);
        assert_eq!(t.len(), 2);
        for t in t {
            assert_eq!(t.samples_ns_per_ray.len(), 3);
            assert_eq!(t.kernel, "wide4_portable");
            assert!(t.median_ns_per_ray > 0.0);
        }
    }

    #[test]
    fn quantiles_hand_worked() {
        let v = [1.0, 2.0, 3.0, 4.0, 5.0];
        assert_eq!(quantile(&v, 0.5), 3.0);
        assert_eq!(quantile(&v, 0.25), 2.0);
        assert_eq!(quantile(&[1.0, 2.0], 0.5), 1.5);
        assert_eq!(quantile(&[], 0.5), 0.0);
    }
}
