/* bvhq's CUDA kernels (libbvhq_gpu.so), in the style of Aila & Laine, "Understanding the
 * Efficiency of Ray Traversal on GPUs" (HPG 2009) and their Kepler/Fermi kernels (2012):
 *
 *   - persistent threads: a grid that just fills the GPU (multiprocessors x the blocks per
 *     multiprocessor the occupancy API allows); each warp fetches batches of 32 rays from a
 *     global atomic counter until every ray is done (the batch of a warp is fetched once all
 *     its lanes are done, as in the 2009 persistent kernel),
 *   - while-while or speculative while-while traversal (traverse.h) over the 64-byte
 *     two-child node (both child boxes in the parent), nodes and triangles read through the
 *     read-only data cache, a per-thread traversal stack in local memory,
 *   - closest hit and any hit, each with and without counters (per-ray inner / leaf / triangle
 *     counts, per-warp loop iterations and active lanes),
 *   - BVHQ_GPU_MODE_SCALAR: the same kernel with lanes 1..31 of each warp exited at launch
 *     (the "scalar" GPU kernel of Aila, Karras & Laine, "On Quality Metrics of Bounding
 *     Volume Hierarchies", HPG 2013); the remaining lane fetches one ray at a time.
 *
 * The arithmetic is that of bvhq's Rust scalar kernel, without fused multiply-add
 * (nvcc -fmad=false), so hits are bit-identical to it. Each timed launch is bracketed by CUDA
 * events after the warm-up launches; the counting launch is an extra, untimed one. Errors are
 * returned through bvhq_gpu_last_error; nothing here aborts the process.
 *
 * Default block size: 128 threads (4 warps), which keeps enough warps per multiprocessor for
 * latency hiding at the register count of this kernel; the caller may pass any multiple of 32.
 * Traversal stack: STACK_ENTRIES entries per thread (trees with max_depth + 2 > STACK_ENTRIES
 * are refused with a message).
 *
 * Built by scripts/gpu_build.sh cuda OUTDIR [ARCHS].
 */
#include <cuda_runtime.h>

#include <cstdio>
#include <cstring>
#include <new>
#include <string>
#include <vector>

#include "traverse.h"

namespace {

const uint32_t DEFAULT_BLOCK = 128;
const uint32_t STACK_ENTRIES = 128;

thread_local std::string last_error;

int32_t fail(const std::string &what) {
    last_error = what;
    return 1;
}

bool cuda_failed(cudaError_t e, const char *what, std::string &msg) {
    if (e == cudaSuccess) {
        return false;
    }
    msg = std::string(what) + ": " + cudaGetErrorName(e) + " (" + cudaGetErrorString(e) + ")";
    return true;
}

/* The warp of a kernel: `mask` names the lanes that run (all 32, or lane 0 in scalar mode);
 * every named lane reaches every call (the loops of traverse.h have warp-uniform conditions). */
struct DeviceWarp {
    unsigned mask;
    __device__ __forceinline__ bool any(bool p) const { return __any_sync(mask, p) != 0; }
    __device__ __forceinline__ uint32_t count(bool p) const { return (uint32_t)__popc(__ballot_sync(mask, p)); }
};

struct KernelArgs {
    BvhqGpuTree tree; /* device pointers */
    const BvhqGpuRay *rays;
    unsigned long long ray_count;
    BvhqGpuHit *hits;
    BvhqGpuCounters *counters;
    unsigned long long *next_ray;
    unsigned long long *stats; /* [warp steps, active lane steps] */
    unsigned int *overflow;
};

template <bool SCALAR, bool SPECULATIVE, bool ANY, bool COUNT>
__global__ void trace_kernel(KernelArgs a) {
    const unsigned lane = threadIdx.x & 31u;
    if (SCALAR && lane != 0) {
        return;
    }
    const DeviceWarp warp = {SCALAR ? 1u : 0xFFFFFFFFu};
    const unsigned long long batch = SCALAR ? 1ull : 32ull;
    bvhq_gpu::StackEntry stack[STACK_ENTRIES];
    bvhq_gpu::WarpTally tally = {0, 0};
    bool overflow = false;
    for (;;) {
        unsigned long long base = 0;
        if (lane == 0) {
            base = atomicAdd(a.next_ray, batch);
        }
        base = __shfl_sync(warp.mask, base, 0);
        if (base >= a.ray_count) {
            break;
        }
        const unsigned long long i = base + lane;
        const bool valid = i < a.ray_count;
        BvhqGpuRay ray;
        if (valid) {
            const float4 *p = reinterpret_cast<const float4 *>(a.rays + i);
            const float4 r0 = __ldg(p), r1 = __ldg(p + 1);
            ray.org[0] = r0.x;
            ray.org[1] = r0.y;
            ray.org[2] = r0.z;
            ray.dir[0] = r0.w;
            ray.dir[1] = r1.x;
            ray.dir[2] = r1.y;
            ray.t_min = r1.z;
            ray.t_max = r1.w;
        } else {
            ray.org[0] = ray.org[1] = ray.org[2] = 0.0f;
            ray.dir[0] = ray.dir[1] = 0.0f;
            ray.dir[2] = 1.0f;
            ray.t_min = 0.0f;
            ray.t_max = 0.0f;
        }
        BvhqGpuCounters c = {0, 0, 0};
        const BvhqGpuHit h = bvhq_gpu::trace<DeviceWarp, SPECULATIVE, ANY, COUNT>(
            warp, a.tree, ray, valid, stack, STACK_ENTRIES, c, tally, &overflow);
        if (valid) {
            a.hits[i] = h;
            if (COUNT) {
                a.counters[i] = c;
            }
        }
    }
    if (COUNT && lane == 0) {
        atomicAdd(&a.stats[0], (unsigned long long)tally.steps);
        atomicAdd(&a.stats[1], (unsigned long long)tally.active);
    }
    if (overflow) {
        atomicExch(a.overflow, 1u);
    }
}

typedef void (*Kernel)(KernelArgs);

template <bool COUNT>
Kernel pick(const BvhqGpuParams &p) {
    const bool scalar = p.mode == BVHQ_GPU_MODE_SCALAR;
    const bool spec = p.variant == BVHQ_GPU_VARIANT_SPECULATIVE;
    const bool any = p.query == BVHQ_GPU_QUERY_ANY;
    const int k = (scalar ? 4 : 0) | (spec ? 2 : 0) | (any ? 1 : 0);
    switch (k) {
    case 0: return trace_kernel<false, false, false, COUNT>;
    case 1: return trace_kernel<false, false, true, COUNT>;
    case 2: return trace_kernel<false, true, false, COUNT>;
    case 3: return trace_kernel<false, true, true, COUNT>;
    case 4: return trace_kernel<true, false, false, COUNT>;
    case 5: return trace_kernel<true, false, true, COUNT>;
    case 6: return trace_kernel<true, true, false, COUNT>;
    default: return trace_kernel<true, true, true, COUNT>;
    }
}

/* Device buffers, freed on every exit path. */
struct Buffers {
    std::vector<void *> ptrs;
    cudaEvent_t start = 0, stop = 0;
    ~Buffers() {
        for (void *p : ptrs) {
            cudaFree(p);
        }
        if (start) {
            cudaEventDestroy(start);
        }
        if (stop) {
            cudaEventDestroy(stop);
        }
    }
    template <class T>
    bool alloc(T **out, size_t count, const char *what, std::string &msg) {
        void *p = 0;
        const size_t bytes = (count > 0 ? count : 1) * sizeof(T);
        if (cuda_failed(cudaMalloc(&p, bytes), what, msg)) {
            return false;
        }
        ptrs.push_back(p);
        *out = static_cast<T *>(p);
        return true;
    }
};

/* One launch on `stream` 0 with the ray counter reset first; with events, its kernel time. */
bool launch(Kernel k, const KernelArgs &args, uint32_t grid, uint32_t block, Buffers *ev, double *ms,
            std::string &msg) {
    if (cuda_failed(cudaMemsetAsync(args.next_ray, 0, sizeof(unsigned long long)), "resetting the ray counter",
                    msg)) {
        return false;
    }
    if (ev && cuda_failed(cudaEventRecord(ev->start), "cudaEventRecord", msg)) {
        return false;
    }
    k<<<grid, block>>>(args);
    if (cuda_failed(cudaGetLastError(), "kernel launch", msg)) {
        return false;
    }
    if (ev) {
        if (cuda_failed(cudaEventRecord(ev->stop), "cudaEventRecord", msg) ||
            cuda_failed(cudaEventSynchronize(ev->stop), "kernel", msg)) {
            return false;
        }
        float f = 0.0f;
        if (cuda_failed(cudaEventElapsedTime(&f, ev->start, ev->stop), "cudaEventElapsedTime", msg)) {
            return false;
        }
        *ms = (double)f;
        return true;
    }
    return !cuda_failed(cudaDeviceSynchronize(), "kernel", msg);
}

int32_t trace_impl(const BvhqGpuTree *tree, const BvhqGpuRay *rays, uint64_t ray_count, const BvhqGpuParams *params,
                   BvhqGpuHit *hits_out, double *times_ms_out, BvhqGpuCounters *counters_out,
                   BvhqGpuStats *stats_out) {
    const char *bad =
        bvhq_gpu::check_inputs(tree, rays, ray_count, params, hits_out, times_ms_out, counters_out, stats_out);
    if (bad) {
        return fail(bad);
    }
    if (bvhq_gpu::stack_needed(*tree) > STACK_ENTRIES) {
        char buf[160];
        std::snprintf(buf, sizeof(buf), "the tree is too deep for the GPU traversal stack: max_depth %u, at most %u",
                      tree->max_depth, STACK_ENTRIES - 2);
        return fail(buf);
    }
    const BvhqGpuParams &p = *params;
    std::string msg;
    if (cuda_failed(cudaSetDevice(0), "cudaSetDevice(0)", msg)) {
        return fail(msg);
    }
    const uint32_t block = p.block_size == 0 ? DEFAULT_BLOCK : p.block_size;
    const Kernel timed = pick<false>(p);
    const Kernel counted = pick<true>(p);
    int sms = 0, per_sm = 0, per_sm_counted = 0;
    if (cuda_failed(cudaDeviceGetAttribute(&sms, cudaDevAttrMultiProcessorCount, 0), "multiprocessor count", msg) ||
        cuda_failed(cudaOccupancyMaxActiveBlocksPerMultiprocessor(&per_sm, timed, (int)block, 0), "occupancy",
                    msg) ||
        cuda_failed(cudaOccupancyMaxActiveBlocksPerMultiprocessor(&per_sm_counted, counted, (int)block, 0),
                    "occupancy", msg)) {
        return fail(msg);
    }
    if (per_sm < 1 || per_sm_counted < 1) {
        return fail("the kernel does not fit on a multiprocessor with block_size " + std::to_string(block));
    }
    const uint32_t grid = (uint32_t)(sms * per_sm);
    const uint32_t grid_counted = (uint32_t)(sms * per_sm_counted);

    Buffers b;
    KernelArgs args;
    BvhqGpuNode *d_nodes = 0;
    BvhqGpuTri *d_tris = 0;
    BvhqGpuRay *d_rays = 0;
    BvhqGpuHit *d_hits = 0;
    BvhqGpuCounters *d_counters = 0;
    unsigned long long *d_next = 0, *d_stats = 0;
    unsigned int *d_overflow = 0;
    if (!b.alloc(&d_nodes, tree->node_count, "cudaMalloc (nodes)", msg) ||
        !b.alloc(&d_tris, tree->tri_count, "cudaMalloc (triangles)", msg) ||
        !b.alloc(&d_rays, ray_count, "cudaMalloc (rays)", msg) ||
        !b.alloc(&d_hits, ray_count, "cudaMalloc (hits)", msg) ||
        !b.alloc(&d_counters, p.counters ? ray_count : 0, "cudaMalloc (counters)", msg) ||
        !b.alloc(&d_next, 1, "cudaMalloc", msg) || !b.alloc(&d_stats, 2, "cudaMalloc", msg) ||
        !b.alloc(&d_overflow, 1, "cudaMalloc", msg)) {
        return fail(msg);
    }
    if ((tree->node_count &&
         cuda_failed(cudaMemcpy(d_nodes, tree->nodes, tree->node_count * sizeof(BvhqGpuNode), cudaMemcpyHostToDevice),
                     "copying the nodes", msg)) ||
        (tree->tri_count &&
         cuda_failed(cudaMemcpy(d_tris, tree->tris, tree->tri_count * sizeof(BvhqGpuTri), cudaMemcpyHostToDevice),
                     "copying the triangles", msg)) ||
        (ray_count &&
         cuda_failed(cudaMemcpy(d_rays, rays, ray_count * sizeof(BvhqGpuRay), cudaMemcpyHostToDevice),
                     "copying the rays", msg)) ||
        cuda_failed(cudaMemset(d_stats, 0, 2 * sizeof(unsigned long long)), "cudaMemset", msg) ||
        cuda_failed(cudaMemset(d_overflow, 0, sizeof(unsigned int)), "cudaMemset", msg) ||
        cuda_failed(cudaEventCreate(&b.start), "cudaEventCreate", msg) ||
        cuda_failed(cudaEventCreate(&b.stop), "cudaEventCreate", msg)) {
        return fail(msg);
    }
    args.tree = *tree;
    args.tree.nodes = d_nodes;
    args.tree.tris = d_tris;
    args.rays = d_rays;
    args.ray_count = ray_count;
    args.hits = d_hits;
    args.counters = d_counters;
    args.next_ray = d_next;
    args.stats = d_stats;
    args.overflow = d_overflow;

    if (ray_count == 0) {
        for (uint32_t r = 0; r < p.repetitions; r++) {
            times_ms_out[r] = 0.0;
        }
    } else {
        for (uint32_t r = 0; r < p.warmup; r++) {
            if (!launch(timed, args, grid, block, 0, 0, msg)) {
                return fail("warm-up launch: " + msg);
            }
        }
        for (uint32_t r = 0; r < p.repetitions; r++) {
            if (!launch(timed, args, grid, block, &b, &times_ms_out[r], msg)) {
                return fail("timed launch: " + msg);
            }
        }
        if (p.counters) {
            if (!launch(counted, args, grid_counted, block, 0, 0, msg)) {
                return fail("counting launch: " + msg);
            }
        }
    }
    unsigned int overflow = 0;
    if (cuda_failed(cudaMemcpy(&overflow, d_overflow, sizeof(overflow), cudaMemcpyDeviceToHost), "copying back",
                    msg) ||
        (ray_count &&
         cuda_failed(cudaMemcpy(hits_out, d_hits, ray_count * sizeof(BvhqGpuHit), cudaMemcpyDeviceToHost),
                     "copying the hits back", msg))) {
        return fail(msg);
    }
    if (overflow) {
        return fail("the traversal stack overflowed: the tree is deeper than its max_depth says");
    }
    if (p.counters) {
        unsigned long long st[2] = {0, 0};
        if ((ray_count && cuda_failed(cudaMemcpy(counters_out, d_counters, ray_count * sizeof(BvhqGpuCounters),
                                                 cudaMemcpyDeviceToHost),
                                      "copying the counters back", msg)) ||
            cuda_failed(cudaMemcpy(st, d_stats, sizeof(st), cudaMemcpyDeviceToHost), "copying the stats back",
                        msg)) {
            return fail(msg);
        }
        stats_out->warp_steps = st[0];
        stats_out->active_lane_steps = st[1];
        stats_out->rays_per_launch = ray_count > 0xFFFFFFFFull ? 0xFFFFFFFFu : (uint32_t)ray_count;
        stats_out->grid_size = grid_counted;
        stats_out->block_size = block;
        stats_out->reserved = 0;
    }
    last_error.clear();
    return 0;
}

} // namespace

extern "C" {

uint32_t bvhq_gpu_abi_version(void) { return BVHQ_GPU_ABI_VERSION; }

int32_t bvhq_gpu_device_info(BvhqGpuDeviceInfo *out) {
    if (!out) {
        return fail("bvhq_gpu_device_info: out is NULL");
    }
    try {
        std::memset(out, 0, sizeof(*out));
        std::string msg;
        int count = 0;
        const cudaError_t e = cudaGetDeviceCount(&count);
        if (e != cudaSuccess) {
            return fail(std::string("no CUDA device: ") + cudaGetErrorName(e) + " (" + cudaGetErrorString(e) + ")");
        }
        if (count < 1) {
            return fail("no CUDA device");
        }
        cudaDeviceProp prop;
        int clock = 0, mem_clock = 0, driver = 0, runtime = 0;
        if (cuda_failed(cudaGetDeviceProperties(&prop, 0), "cudaGetDeviceProperties", msg) ||
            cuda_failed(cudaDeviceGetAttribute(&clock, cudaDevAttrClockRate, 0), "clock rate", msg) ||
            cuda_failed(cudaDeviceGetAttribute(&mem_clock, cudaDevAttrMemoryClockRate, 0), "memory clock rate",
                        msg) ||
            cuda_failed(cudaDriverGetVersion(&driver), "cudaDriverGetVersion", msg) ||
            cuda_failed(cudaRuntimeGetVersion(&runtime), "cudaRuntimeGetVersion", msg)) {
            return fail(msg);
        }
        std::strncpy(out->name, prop.name, sizeof(out->name) - 1);
        out->is_emulation = 0;
        out->compute_major = prop.major;
        out->compute_minor = prop.minor;
        out->multiprocessors = prop.multiProcessorCount;
        out->clock_khz = clock;
        out->memory_clock_khz = mem_clock;
        out->driver_version = driver;
        out->runtime_version = runtime;
        out->global_memory_bytes = (uint64_t)prop.totalGlobalMem;
        last_error.clear();
        return 0;
    } catch (...) {
        return fail("unexpected C++ exception in bvhq_gpu_device_info");
    }
}

int32_t bvhq_gpu_trace(const BvhqGpuTree *tree, const BvhqGpuRay *rays, uint64_t ray_count,
                       const BvhqGpuParams *params, BvhqGpuHit *hits_out, double *times_ms_out,
                       BvhqGpuCounters *counters_out, BvhqGpuStats *stats_out) {
    try {
        return trace_impl(tree, rays, ray_count, params, hits_out, times_ms_out, counters_out, stats_out);
    } catch (const std::bad_alloc &) {
        return fail("out of host memory");
    } catch (...) {
        return fail("unexpected C++ exception in bvhq_gpu_trace");
    }
}

const char *bvhq_gpu_last_error(void) { return last_error.c_str(); }

} // extern "C"
