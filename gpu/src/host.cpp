/* The host build of bvhq's GPU interface (libbvhq_gpu_host.so): the kernels' traversal code
 * (traverse.h) run on the CPU, one ray at a time, with a one-lane "warp" (any(p) == p). It
 * tests the traversal, the triangle test and the C interface without a GPU: its hits must be
 * bit-identical to bvhq's scalar kernel. Times are std::chrono wall-clock times of each
 * repetition on the calling thread; they measure the emulation, not a GPU.
 *
 * Built by scripts/gpu_build.sh host OUTDIR (c++ -O2 -fPIC -shared -ffp-contract=off).
 */
#include <chrono>
#include <cstring>
#include <new>
#include <string>
#include <vector>

#include "traverse.h"

namespace {

thread_local std::string last_error;

int32_t fail(const char *what) {
    last_error = what;
    return 1;
}

template <bool SPECULATIVE, bool ANY, bool COUNT>
void trace_all(const BvhqGpuTree &tree, const BvhqGpuRay *rays, uint64_t ray_count, BvhqGpuHit *hits,
               BvhqGpuCounters *counters, bvhq_gpu::WarpTally &tally, std::vector<bvhq_gpu::StackEntry> &stack,
               bool *overflow) {
    const bvhq_gpu::HostWarp warp;
    const uint32_t stack_size = (uint32_t)stack.size();
    for (uint64_t i = 0; i < ray_count; i++) {
        BvhqGpuCounters c = {0, 0, 0};
        hits[i] = bvhq_gpu::trace<bvhq_gpu::HostWarp, SPECULATIVE, ANY, COUNT>(
            warp, tree, rays[i], true, stack.data(), stack_size, c, tally, overflow);
        if (COUNT) {
            counters[i] = c;
        }
    }
}

template <bool COUNT>
void dispatch(const BvhqGpuTree &tree, const BvhqGpuRay *rays, uint64_t ray_count, const BvhqGpuParams &p,
              BvhqGpuHit *hits, BvhqGpuCounters *counters, bvhq_gpu::WarpTally &tally,
              std::vector<bvhq_gpu::StackEntry> &stack, bool *overflow) {
    const bool spec = p.variant == BVHQ_GPU_VARIANT_SPECULATIVE;
    const bool any = p.query == BVHQ_GPU_QUERY_ANY;
    if (spec && any) {
        trace_all<true, true, COUNT>(tree, rays, ray_count, hits, counters, tally, stack, overflow);
    } else if (spec) {
        trace_all<true, false, COUNT>(tree, rays, ray_count, hits, counters, tally, stack, overflow);
    } else if (any) {
        trace_all<false, true, COUNT>(tree, rays, ray_count, hits, counters, tally, stack, overflow);
    } else {
        trace_all<false, false, COUNT>(tree, rays, ray_count, hits, counters, tally, stack, overflow);
    }
}

} // namespace

extern "C" {

uint32_t bvhq_gpu_abi_version(void) { return BVHQ_GPU_ABI_VERSION; }

int32_t bvhq_gpu_device_info(BvhqGpuDeviceInfo *out) {
    if (!out) {
        return fail("bvhq_gpu_device_info: out is NULL");
    }
    std::memset(out, 0, sizeof(*out));
    std::strncpy(out->name, "host emulation (no GPU)", sizeof(out->name) - 1);
    out->is_emulation = 1;
    out->multiprocessors = 1;
    last_error.clear();
    return 0;
}

int32_t bvhq_gpu_trace(const BvhqGpuTree *tree, const BvhqGpuRay *rays, uint64_t ray_count,
                       const BvhqGpuParams *params, BvhqGpuHit *hits_out, double *times_ms_out,
                       BvhqGpuCounters *counters_out, BvhqGpuStats *stats_out) {
    try {
        const char *bad =
            bvhq_gpu::check_inputs(tree, rays, ray_count, params, hits_out, times_ms_out, counters_out, stats_out);
        if (bad) {
            return fail(bad);
        }
        std::vector<bvhq_gpu::StackEntry> stack((size_t)bvhq_gpu::stack_needed(*tree));
        bool overflow = false;
        bvhq_gpu::WarpTally tally = {0, 0};
        /* The scalar mode is the SIMD mode here: the host warp has one lane either way. */
        for (uint32_t r = 0; r < params->warmup; r++) {
            dispatch<false>(*tree, rays, ray_count, *params, hits_out, 0, tally, stack, &overflow);
        }
        for (uint32_t r = 0; r < params->repetitions; r++) {
            const auto t0 = std::chrono::steady_clock::now();
            dispatch<false>(*tree, rays, ray_count, *params, hits_out, 0, tally, stack, &overflow);
            const auto t1 = std::chrono::steady_clock::now();
            times_ms_out[r] = std::chrono::duration<double, std::milli>(t1 - t0).count();
        }
        if (params->counters == 1) {
            dispatch<true>(*tree, rays, ray_count, *params, hits_out, counters_out, tally, stack, &overflow);
            stats_out->warp_steps = tally.steps;
            stats_out->active_lane_steps = tally.active;
            stats_out->rays_per_launch = ray_count > 0xFFFFFFFFull ? 0xFFFFFFFFu : (uint32_t)ray_count;
            stats_out->grid_size = 1;
            stats_out->block_size = 1;
            stats_out->reserved = 0;
        }
        if (overflow) {
            return fail("the traversal stack overflowed: the tree is deeper than its max_depth says");
        }
        last_error.clear();
        return 0;
    } catch (const std::bad_alloc &) {
        return fail("out of host memory");
    } catch (...) {
        return fail("unexpected C++ exception in bvhq_gpu_trace");
    }
}

const char *bvhq_gpu_last_error(void) { return last_error.c_str(); }

} // extern "C"
