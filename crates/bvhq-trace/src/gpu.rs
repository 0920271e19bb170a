//! The GPU kernels, loaded at run time: persistent-thread while-while and speculative
//! while-while traversal in the style of Aila & Laine, *Understanding the Efficiency of Ray
//! Traversal on GPUs* (HPG 2009), the GPU platform of Aila, Karras & Laine, *On Quality
//! Metrics of Bounding Volume Hierarchies* (HPG 2013).
//!
//! The kernels are CUDA code (`gpu/src/kernels.cu`) built into a shared library
//! (`libbvhq_gpu.so`, `scripts/gpu_build.sh cuda OUTDIR`) with the C interface of
//! `gpu/include/bvhq_gpu.h`. That library is optional: bvhq builds and runs without CUDA, and a
//! machine with a GPU only needs the library file. So it is opened with `dlopen` when asked
//! for ([`GpuLibrary::load`], [`GpuLibrary::find`]) rather than linked. The same interface is
//! also built for the host (`libbvhq_gpu_host.so`, `scripts/gpu_build.sh host OUTDIR`): the
//! kernels' traversal code run on the CPU with a one-lane warp, which tests the traversal,
//! the triangle test and this loader without a GPU ([`GpuDevice::is_emulation`] says so).
//!
//! The kernels repeat the arithmetic of the [`crate::scalar`] kernel operation by operation
//! without fused multiply-add, so their closest hits are bit-identical to it ray by ray; for
//! while-while, so are the per-ray counters. [`TraceLayout`]'s nodes, triangles, [`Ray`],
//! [`Hit`] and [`RayCounters`] are passed to the library as they lie in memory (`#[repr(C)]`,
//! their sizes and field offsets checked at compile time below).
//!
//! ```no_run
//! use bvhq_trace::gpu::{GpuLibrary, GpuParams};
//! # fn demo(layout: &bvhq_trace::TraceLayout, rays: &[bvhq_trace::Ray]) -> Result<(), Box<dyn std::error::Error>> {
//! let gpu = GpuLibrary::find()?;
//! println!("{}", gpu.device()?.name);
//! let run = gpu.trace(layout, rays, &GpuParams::default())?;
//! let ns_per_ray = run.times_ms[0] * 1e6 / rays.len() as f64;
//! # let _ = ns_per_ray; Ok(()) }
//! ```

use crate::counters::RayCounters;
use crate::layout::{TraceLayout, TraceNode};
use crate::rays::{Query, Ray};
use crate::scalar::Hit;
use crate::triangle::TraceTri;
use serde::{Deserialize, Serialize};
use std::ffi::{c_char, CStr};
use std::mem::{align_of, offset_of, size_of};
use std::path::{Path, PathBuf};

/// `BVHQ_GPU_ABI_VERSION` of `gpu/include/bvhq_gpu.h`: the library must report this value.
pub const ABI_VERSION: u32 = 1;

/// The environment variable naming the GPU library for [`GpuLibrary::find`].
pub const LIB_ENV: &str = "BVHQ_GPU_LIB";

/// The file name [`GpuLibrary::find`] looks for beside the running executable.
pub const LIB_NAME: &str = "libbvhq_gpu.so";

/// Which lanes of a warp trace rays.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GpuMode {
    /// One lane per warp (lanes 1..31 exit at launch): the paper's "scalar" GPU kernel.
    Scalar,
    /// All 32 lanes of every warp.
    Simd,
}

/// The traversal schedule of a warp (Aila & Laine 2009).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GpuVariant {
    /// Inner-node and leaf phases alternate for the whole warp.
    WhileWhile,
    /// A lane that reaches its first leaf parks it and keeps traversing until every lane of
    /// the warp has one.
    #[default]
    Speculative,
}

/// What to run: kernel, query, launches, block size, counting.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct GpuParams {
    /// Scalar (one lane per warp) or SIMD (32 lanes).
    pub mode: GpuMode,
    /// While-while or speculative while-while.
    pub variant: GpuVariant,
    /// Closest hit or any hit.
    pub query: Query,
    /// Untimed launches before the timed ones.
    pub warmup: u32,
    /// Timed launches (at least 1): one entry each in [`GpuRun::times_ms`].
    pub repetitions: u32,
    /// Threads per block, a multiple of 32; 0 = the library's default (128).
    pub block_size: u32,
    /// One extra, untimed launch that fills [`GpuRun::counters`] and [`GpuRun::stats`].
    pub counters: bool,
}

impl Default for GpuParams {
    fn default() -> GpuParams {
        GpuParams {
            mode: GpuMode::Simd,
            variant: GpuVariant::Speculative,
            query: Query::Closest,
            warmup: 2,
            repetitions: 5,
            block_size: 0,
            counters: false,
        }
    }
}

/// The device the library runs on.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GpuDevice {
    /// The device's name (e.g. "NVIDIA H100 80GB HBM3"; "host emulation (no GPU)").
    pub name: String,
    /// True for the host build: no GPU involved, times are CPU times.
    pub is_emulation: bool,
    /// Compute capability, "major.minor" (e.g. "9.0").
    pub compute_capability: String,
    /// Streaming multiprocessors.
    pub multiprocessors: i32,
    /// SM clock in MHz.
    pub clock_mhz: f64,
    /// Memory clock in MHz.
    pub memory_clock_mhz: f64,
    /// CUDA driver version (e.g. 13000 for 13.0).
    pub driver_version: i32,
    /// CUDA runtime version the library was built with.
    pub runtime_version: i32,
    /// Global memory in bytes.
    pub global_memory_bytes: u64,
}

/// Totals of the counting launch.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct GpuStats {
    /// Traversal loop iterations summed over warps.
    pub warp_steps: u64,
    /// Lanes doing work, summed over those iterations.
    pub active_lane_steps: u64,
    /// Rays traced by one launch.
    pub rays_per_launch: u32,
    /// Blocks launched.
    pub grid_size: u32,
    /// Threads per block.
    pub block_size: u32,
}

impl GpuStats {
    /// `active_lane_steps / (32 · warp_steps)`: the mean share of a warp's 32 lanes doing work
    /// in a traversal step (the SIMD efficiency; at most 1/32 for the scalar kernel). 0 when
    /// nothing ran.
    pub fn active_lane_fraction(&self) -> f64 {
        if self.warp_steps == 0 {
            return 0.0;
        }
        self.active_lane_steps as f64 / (32.0 * self.warp_steps as f64)
    }
}

/// The results of [`GpuLibrary::trace`].
#[derive(Clone, Debug, PartialEq)]
pub struct GpuRun {
    /// One hit per ray, in ray order.
    pub hits: Vec<Hit>,
    /// Kernel time of each timed launch in milliseconds (rays and tree already on the device).
    pub times_ms: Vec<f64>,
    /// Per-ray counters of the counting launch, when asked for.
    pub counters: Option<Vec<RayCounters>>,
    /// Warp totals of the counting launch, when asked for.
    pub stats: Option<GpuStats>,
}

/// Why the GPU kernels could not run.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum GpuError {
    /// No library file; says where it looked.
    NotFound(String),
    /// The file exists but could not be opened as the GPU library (with the loader's message).
    Load(String),
    /// The library found no usable device (with its message).
    NoDevice(String),
    /// The library was built for another version of the interface.
    Abi {
        /// The library's version.
        found: u32,
        /// This loader's version ([`ABI_VERSION`]).
        expected: u32,
    },
    /// Bad parameters, or the library failed while tracing (with its message).
    Trace(String),
}

impl std::fmt::Display for GpuError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            GpuError::NotFound(m) => write!(f, "GPU library not found: {m}"),
            GpuError::Load(m) => write!(f, "cannot load the GPU library: {m}"),
            GpuError::NoDevice(m) => write!(f, "no usable GPU: {m}"),
            GpuError::Abi { found, expected } => {
                write!(f, "the GPU library has interface version {found}, this program needs {expected}")
            }
            GpuError::Trace(m) => write!(f, "GPU trace failed: {m}"),
        }
    }
}

impl std::error::Error for GpuError {}

// The C structs of bvhq_gpu.h that have no Rust twin elsewhere.

#[repr(C)]
struct CTree {
    nodes: *const TraceNode,
    node_count: u32,
    tris: *const TraceTri,
    tri_count: u32,
    root_index: u32,
    root_count: u32,
    max_depth: u32,
}

#[repr(C)]
struct CParams {
    mode: u32,
    variant: u32,
    query: u32,
    warmup: u32,
    repetitions: u32,
    block_size: u32,
    counters: u32,
    reserved: u32,
}

#[repr(C)]
#[derive(Default)]
struct CStats {
    warp_steps: u64,
    active_lane_steps: u64,
    rays_per_launch: u32,
    grid_size: u32,
    block_size: u32,
    reserved: u32,
}

#[repr(C)]
struct CDeviceInfo {
    name: [c_char; 256],
    is_emulation: i32,
    compute_major: i32,
    compute_minor: i32,
    multiprocessors: i32,
    clock_khz: i32,
    memory_clock_khz: i32,
    driver_version: i32,
    runtime_version: i32,
    global_memory_bytes: u64,
}

// The layouts the C header describes (BvhqGpuNode, BvhqGpuTri, BvhqGpuRay, BvhqGpuHit,
// BvhqGpuCounters and the structs above), checked at compile time.
const _: () = {
    assert!(size_of::<TraceNode>() == 64);
    assert!(offset_of!(TraceNode, planes) == 0 && offset_of!(TraceNode, child) == 48);
    assert!(offset_of!(TraceNode, count) == 56);
    assert!(size_of::<TraceTri>() == 40 && offset_of!(TraceTri, v) == 0 && offset_of!(TraceTri, id) == 36);
    assert!(size_of::<Ray>() == 32 && align_of::<Ray>() == 4);
    assert!(offset_of!(Ray, org) == 0 && offset_of!(Ray, dir) == 12);
    assert!(offset_of!(Ray, t_min) == 24 && offset_of!(Ray, t_max) == 28);
    assert!(size_of::<Hit>() == 8 && offset_of!(Hit, t) == 0 && offset_of!(Hit, tri) == 4);
    assert!(size_of::<RayCounters>() == 12 && offset_of!(RayCounters, inner) == 0);
    assert!(offset_of!(RayCounters, leaves) == 4 && offset_of!(RayCounters, tris) == 8);
    assert!(size_of::<CTree>() == 40 && offset_of!(CTree, tris) == 16 && offset_of!(CTree, max_depth) == 36);
    assert!(size_of::<CParams>() == 32);
    assert!(size_of::<CStats>() == 32 && offset_of!(CStats, rays_per_launch) == 16);
    assert!(size_of::<CDeviceInfo>() == 296 && offset_of!(CDeviceInfo, global_memory_bytes) == 288);
};

type AbiVersionFn = unsafe extern "C" fn() -> u32;
type DeviceInfoFn = unsafe extern "C" fn(*mut CDeviceInfo) -> i32;
type TraceFn = unsafe extern "C" fn(
    *const CTree,
    *const Ray,
    u64,
    *const CParams,
    *mut Hit,
    *mut f64,
    *mut RayCounters,
    *mut CStats,
) -> i32;
type LastErrorFn = unsafe extern "C" fn() -> *const c_char;

/// An opened GPU library (`libbvhq_gpu.so` or the host build), its interface version checked.
pub struct GpuLibrary {
    path: PathBuf,
    device_info: DeviceInfoFn,
    trace: TraceFn,
    last_error: LastErrorFn,
    // Keeps the library mapped while the function pointers above are in use (dropped last).
    _lib: libloading::Library,
}

impl std::fmt::Debug for GpuLibrary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpuLibrary").field("path", &self.path).finish()
    }
}

impl GpuLibrary {
    /// Opens the library at `path` and checks its interface version: [`GpuError::NotFound`]
    /// when there is no such file, [`GpuError::Load`] when it cannot be opened or lacks a
    /// function, [`GpuError::Abi`] for another interface version.
    pub fn load(path: &Path) -> Result<GpuLibrary, GpuError> {
        if !path.is_file() {
            return Err(GpuError::NotFound(format!("no file {}", path.display())));
        }
        // SAFETY: opening a library runs its initialisers; the GPU library's are the CUDA
        // runtime's (or none, for the host build), which have no preconditions. On Linux the
        // library stays mapped after it is closed (RTLD_NODELETE): the statically linked CUDA
        // runtime registers exit handlers that must still find their code at process exit.
        #[cfg(target_os = "linux")]
        let lib = unsafe {
            libloading::os::unix::Library::open(Some(path), libc::RTLD_NOW | libc::RTLD_LOCAL | libc::RTLD_NODELETE)
        }
        .map(libloading::Library::from);
        #[cfg(not(target_os = "linux"))]
        let lib = unsafe { libloading::Library::new(path) };
        let lib = lib.map_err(|e| GpuError::Load(format!("{}: {e}", path.display())))?;
        let missing = |name: &str, e: libloading::Error| {
            GpuError::Load(format!("{}: no function {name} ({e}); is it bvhq's GPU library?", path.display()))
        };
        // SAFETY: the symbols have the types of bvhq_gpu.h (the version is checked before any
        // other is called); the pointers are used only while `lib` is kept alive in the result.
        unsafe {
            let abi: AbiVersionFn =
                *lib.get::<AbiVersionFn>(b"bvhq_gpu_abi_version\0").map_err(|e| missing("bvhq_gpu_abi_version", e))?;
            let device_info: DeviceInfoFn =
                *lib.get::<DeviceInfoFn>(b"bvhq_gpu_device_info\0").map_err(|e| missing("bvhq_gpu_device_info", e))?;
            let trace: TraceFn = *lib.get::<TraceFn>(b"bvhq_gpu_trace\0").map_err(|e| missing("bvhq_gpu_trace", e))?;
            let last_error: LastErrorFn =
                *lib.get::<LastErrorFn>(b"bvhq_gpu_last_error\0").map_err(|e| missing("bvhq_gpu_last_error", e))?;
            let found = abi();
            if found != ABI_VERSION {
                return Err(GpuError::Abi { found, expected: ABI_VERSION });
            }
            Ok(GpuLibrary { path: path.to_path_buf(), device_info, trace, last_error, _lib: lib })
        }
    }

    /// Opens the library named by `$BVHQ_GPU_LIB`, else `libbvhq_gpu.so` beside the running
    /// executable; [`GpuError::NotFound`] lists the places tried.
    pub fn find() -> Result<GpuLibrary, GpuError> {
        let mut tried = Vec::new();
        if let Some(p) = std::env::var_os(LIB_ENV).filter(|p| !p.is_empty()) {
            let p = PathBuf::from(p);
            if p.is_file() {
                return GpuLibrary::load(&p);
            }
            tried.push(format!("{} (${LIB_ENV})", p.display()));
        } else {
            tried.push(format!("${LIB_ENV} (not set)"));
        }
        match std::env::current_exe() {
            Ok(exe) => {
                let p = exe.parent().unwrap_or(Path::new(".")).join(LIB_NAME);
                if p.is_file() {
                    return GpuLibrary::load(&p);
                }
                tried.push(format!("{} (beside the executable)", p.display()));
            }
            Err(e) => tried.push(format!("beside the executable (its path is unknown: {e})")),
        }
        Err(GpuError::NotFound(format!(
            "tried {}; build it with scripts/gpu_build.sh cuda OUTDIR and set ${LIB_ENV}",
            tried.join(", ")
        )))
    }

    /// The file the library was opened from.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The library's last error message on this thread.
    fn error_message(&self) -> String {
        // SAFETY: the function returns a NUL-terminated string owned by the library (valid
        // until the next call on this thread), copied out at once; NULL is handled.
        unsafe {
            let p = (self.last_error)();
            if p.is_null() {
                return "(no message)".into();
            }
            let s = CStr::from_ptr(p).to_string_lossy().into_owned();
            if s.is_empty() {
                "(no message)".into()
            } else {
                s
            }
        }
    }

    /// The device the library runs on ([`GpuError::NoDevice`] when it finds none).
    pub fn device(&self) -> Result<GpuDevice, GpuError> {
        // SAFETY: CDeviceInfo is plain data (all-zero is a valid value).
        let mut info: CDeviceInfo = unsafe { std::mem::zeroed() };
        // SAFETY: `info` is a valid, writable BvhqGpuDeviceInfo.
        let rc = unsafe { (self.device_info)(&mut info) };
        if rc != 0 {
            return Err(GpuError::NoDevice(self.error_message()));
        }
        let bytes: Vec<u8> = info.name.iter().take_while(|&&c| c != 0).map(|&c| c as u8).collect();
        Ok(GpuDevice {
            name: String::from_utf8_lossy(&bytes).into_owned(),
            is_emulation: info.is_emulation != 0,
            compute_capability: format!("{}.{}", info.compute_major, info.compute_minor),
            multiprocessors: info.multiprocessors,
            clock_mhz: info.clock_khz as f64 / 1000.0,
            memory_clock_mhz: info.memory_clock_khz as f64 / 1000.0,
            driver_version: info.driver_version,
            runtime_version: info.runtime_version,
            global_memory_bytes: info.global_memory_bytes,
        })
    }

    /// Traces `rays` through `layout` on the device: [`GpuParams::warmup`] untimed launches,
    /// [`GpuParams::repetitions`] timed ones, and with [`GpuParams::counters`] one counting
    /// launch. [`GpuError::Trace`] for bad parameters (no repetition, a block size that is not
    /// a multiple of 32, an empty layout, too many nodes or triangles) or a failure in the
    /// library, with its message.
    pub fn trace(&self, layout: &TraceLayout, rays: &[Ray], params: &GpuParams) -> Result<GpuRun, GpuError> {
        if params.repetitions < 1 {
            return Err(GpuError::Trace("repetitions must be at least 1".into()));
        }
        if !params.block_size.is_multiple_of(32) || params.block_size > 1024 {
            return Err(GpuError::Trace(format!(
                "block size {} is not a multiple of 32 up to 1024 (0 = the default)",
                params.block_size
            )));
        }
        if layout.tris.is_empty() || (layout.nodes.is_empty() && !layout.root.is_leaf()) {
            return Err(GpuError::Trace("the layout is empty (no triangles or no nodes)".into()));
        }
        let count32 = |n: usize, what: &str| {
            u32::try_from(n).map_err(|_| GpuError::Trace(format!("too many {what} for the GPU interface: {n}")))
        };
        let tree = CTree {
            nodes: layout.nodes.as_ptr(),
            node_count: count32(layout.nodes.len(), "nodes")?,
            tris: layout.tris.as_ptr(),
            tri_count: count32(layout.tris.len(), "triangles")?,
            root_index: layout.root.index,
            root_count: layout.root.count,
            max_depth: layout.max_depth,
        };
        let c_params = CParams {
            mode: match params.mode {
                GpuMode::Simd => 0,
                GpuMode::Scalar => 1,
            },
            variant: match params.variant {
                GpuVariant::WhileWhile => 0,
                GpuVariant::Speculative => 1,
            },
            query: match params.query {
                Query::Closest => 0,
                Query::Any => 1,
            },
            warmup: params.warmup,
            repetitions: params.repetitions,
            block_size: params.block_size,
            counters: params.counters as u32,
            reserved: 0,
        };
        let n = rays.len();
        let mut hits = vec![Hit { t: 0.0, tri: Hit::NONE }; n];
        let mut times = vec![0.0f64; params.repetitions as usize];
        let mut counters = if params.counters { vec![RayCounters::default(); n] } else { Vec::new() };
        let mut stats = CStats::default();
        let (counters_ptr, stats_ptr) = if params.counters {
            (counters.as_mut_ptr(), &mut stats as *mut CStats)
        } else {
            (std::ptr::null_mut(), std::ptr::null_mut())
        };
        // SAFETY: every pointer is valid for the extent bvhq_gpu.h gives it: the tree's arrays
        // (node_count, tri_count), rays and hits (n each), times (repetitions), counters (n)
        // and stats when counting, NULL otherwise; the structs have the C layouts (checked at
        // compile time above). The library reads the inputs and writes only the outputs.
        let rc = unsafe {
            (self.trace)(
                &tree,
                rays.as_ptr(),
                n as u64,
                &c_params,
                hits.as_mut_ptr(),
                times.as_mut_ptr(),
                counters_ptr,
                stats_ptr,
            )
        };
        if rc != 0 {
            return Err(GpuError::Trace(self.error_message()));
        }
        Ok(GpuRun {
            hits,
            times_ms: times,
            counters: params.counters.then_some(counters),
            stats: params.counters.then_some(GpuStats {
                warp_steps: stats.warp_steps,
                active_lane_steps: stats.active_lane_steps,
                rays_per_launch: stats.rays_per_launch,
                grid_size: stats.grid_size,
                block_size: stats.block_size,
            }),
        })
    }
}
