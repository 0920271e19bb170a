/* The C interface of bvhq's GPU kernels (libbvhq_gpu.so).
 *
 * The CUDA kernels of Aila & Laine, "Understanding the Efficiency of Ray Traversal on GPUs"
 * (HPG 2009; Kepler addendum 2012): persistent threads, while-while and speculative
 * while-while traversal over the 64-byte two-child node of bvhq's trace layout, and the same
 * watertight triangle test and f64 plane distance as the CPU kernels, so that closest hits are
 * bit-identical to bvhq's scalar kernel. The Rust side (bvhq-trace, module `gpu`) loads this
 * library at run time; every struct below has the layout of its Rust twin.
 *
 * The same interface is built twice from the same traversal code: for the GPU with nvcc
 * (libbvhq_gpu.so) and for the host with a C++ compiler (libbvhq_gpu_host.so, one ray at a time
 * with a one-lane "warp", which tests the traversal, the triangle test and this interface
 * without a GPU; its device_info says it is an emulation).
 */
#ifndef BVHQ_GPU_H
#define BVHQ_GPU_H

#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/* Bumped whenever a struct or a function below changes; the loader refuses another value. */
#define BVHQ_GPU_ABI_VERSION 1

/* Set in a child's count for a leaf; the low bits are its triangle count. */
#define BVHQ_GPU_LEAF_BIT 0x80000000u

/* One inner node (64 bytes, bvhq_trace::layout::TraceNode): planes[axis][side][child] with
 * side 0 = min, 1 = max; child[c] is an inner node index (count[c] == 0) or the first triangle
 * of a leaf (count[c] == BVHQ_GPU_LEAF_BIT | triangles). */
typedef struct BvhqGpuNode {
    float planes[3][2][2];
    uint32_t child[2];
    uint32_t count[2];
} BvhqGpuNode;

/* One triangle in leaf order (40 bytes, bvhq_trace::triangle::TraceTri). */
typedef struct BvhqGpuTri {
    float v[3][3];
    uint32_t id;
} BvhqGpuTri;

/* One ray (32 bytes, bvhq_trace::rays::Ray). */
typedef struct BvhqGpuRay {
    float org[3];
    float dir[3];
    float t_min;
    float t_max;
} BvhqGpuRay;

/* One result (8 bytes, bvhq_trace::scalar::Hit): tri == 0xFFFFFFFF for a miss, then t = t_max. */
typedef struct BvhqGpuHit {
    float t;
    uint32_t tri;
} BvhqGpuHit;

/* Per-ray counters (12 bytes, bvhq_trace::counters::RayCounters). */
typedef struct BvhqGpuCounters {
    uint32_t inner;  /* inner nodes visited (both child boxes tested) */
    uint32_t leaves; /* leaves visited */
    uint32_t tris;   /* ray-triangle tests */
} BvhqGpuCounters;

/* The tree: nodes (depth-first, root first) and triangles (leaf order). root_index/root_count
 * are the root child reference (an inner node 0, or a leaf when the whole tree is one leaf);
 * max_depth bounds the traversal stack (max_depth + 1 entries never overflow). */
typedef struct BvhqGpuTree {
    const BvhqGpuNode *nodes;
    uint32_t node_count;
    const BvhqGpuTri *tris;
    uint32_t tri_count;
    uint32_t root_index;
    uint32_t root_count;
    uint32_t max_depth;
} BvhqGpuTree;

/* Kernel modes. SIMD: every lane of a warp traces rays. SCALAR: as in Aila, Karras & Laine
 * (HPG 2013) Table 1, the same kernel with 31 of the 32 lanes of each warp exited at launch. */
#define BVHQ_GPU_MODE_SIMD 0
#define BVHQ_GPU_MODE_SCALAR 1
/* Traversal variants (Aila & Laine 2009): while-while, and speculative while-while (a lane
 * that found a leaf keeps traversing until every lane of the warp has one). */
#define BVHQ_GPU_VARIANT_WHILE_WHILE 0
#define BVHQ_GPU_VARIANT_SPECULATIVE 1
/* Queries. */
#define BVHQ_GPU_QUERY_CLOSEST 0
#define BVHQ_GPU_QUERY_ANY 1

typedef struct BvhqGpuParams {
    uint32_t mode;        /* BVHQ_GPU_MODE_* */
    uint32_t variant;     /* BVHQ_GPU_VARIANT_* */
    uint32_t query;       /* BVHQ_GPU_QUERY_* */
    uint32_t warmup;      /* untimed launches before the timed ones (>= 1 recommended) */
    uint32_t repetitions; /* timed launches (>= 1); times_ms receives one entry each */
    uint32_t block_size;  /* threads per block, a multiple of 32; 0 = the library's default */
    uint32_t counters;    /* 1: one extra, untimed, counting launch fills counters_out and the
                             lane statistics; 0: neither is touched */
    uint32_t reserved;    /* 0 */
} BvhqGpuParams;

/* Totals of the counting launch (zero when counters == 0). active_lane_fraction =
 * active_lane_steps / (32 * warp_steps): the mean share of a warp's 32 lanes that did work in a
 * traversal step (the paper's SIMD efficiency). */
typedef struct BvhqGpuStats {
    uint64_t warp_steps;        /* loop iterations summed over warps */
    uint64_t active_lane_steps; /* lanes doing work, summed over those iterations */
    uint32_t rays_per_launch;   /* rays traced by one launch */
    uint32_t grid_size;         /* blocks launched */
    uint32_t block_size;        /* threads per block used */
    uint32_t reserved;
} BvhqGpuStats;

/* What the library runs on. */
typedef struct BvhqGpuDeviceInfo {
    char name[256];                /* e.g. "NVIDIA H100 80GB HBM3"; the emulation says so */
    int32_t is_emulation;          /* 1: the host build, no GPU involved */
    int32_t compute_major;
    int32_t compute_minor;
    int32_t multiprocessors;
    int32_t clock_khz;             /* SM clock (cudaDevAttrClockRate) */
    int32_t memory_clock_khz;
    int32_t driver_version;        /* cudaDriverGetVersion, e.g. 13000 */
    int32_t runtime_version;       /* cudaRuntimeGetVersion */
    uint64_t global_memory_bytes;
} BvhqGpuDeviceInfo;

/* BVHQ_GPU_ABI_VERSION of the library. */
uint32_t bvhq_gpu_abi_version(void);

/* Fills *out for device 0. Returns 0, or non-zero when no usable device exists (then
 * bvhq_gpu_last_error() says why, e.g. "no CUDA device" or the driver's message). */
int32_t bvhq_gpu_device_info(BvhqGpuDeviceInfo *out);

/* Traces rays[0..ray_count) through tree. hits_out receives one hit per ray (closest: the
 * nearest hit in [t_min, t_max], ties to the smallest triangle id; any: some occluder in
 * [t_min, t_max]); times_ms_out receives params->repetitions launch times in milliseconds
 * (CUDA events around each launch: kernel time only, rays and tree already on the device);
 * counters_out (ray_count entries) and stats_out are filled when params->counters == 1 and may
 * be NULL otherwise. Returns 0, or non-zero with bvhq_gpu_last_error() saying why (bad
 * parameters, out of memory, a CUDA error). Never aborts the process. */
int32_t bvhq_gpu_trace(const BvhqGpuTree *tree, const BvhqGpuRay *rays, uint64_t ray_count,
                       const BvhqGpuParams *params, BvhqGpuHit *hits_out, double *times_ms_out,
                       BvhqGpuCounters *counters_out, BvhqGpuStats *stats_out);

/* The message of the last failure on this thread ("" when none). */
const char *bvhq_gpu_last_error(void);

#ifdef __cplusplus
}
#endif

#endif /* BVHQ_GPU_H */
