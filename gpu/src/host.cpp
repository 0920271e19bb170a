/* The host build of bvhq's GPU interface (libbvhq_gpu_host.so): the kernels' traversal code
 * (traverse.h) run on the CPU, one ray at a time, with a one-lane "warp" (any(p) == p). It
 * tests the traversal, the triangle test and the C interface without a GPU: its hits must be
 * bit-identical to bvhq's scalar kernel. Times are std::chrono wall-clock times of each
 * repetition on the calling thread; they measure the emulation, not a GPU.
 *
 * Compiled with -DBVHQ_GPU_HOST_WARP=32 (libbvhq_gpu_host_warp32.so), the SIMD mode instead
 * runs 32 lanes per warp in lockstep, as the GPU does: each lane is a coroutine (ucontext)
 * that runs until its next warp vote, and the vote's result is the OR (or count) over the
 * 32 lanes' values. That exercises the warp-level logic of the kernels (the uniform loops,
 * speculation across lanes, lanes without a ray in the last batch) on a CPU; it is slow
 * (a context switch per lane and vote) and meant for tests. The scalar mode stays one lane.
 *
 * Built by scripts/gpu_build.sh host OUTDIR (c++ -O2 -fPIC -shared -ffp-contract=off).
 */
#include <chrono>
#include <cstring>
#include <new>
#include <string>
#include <vector>

#include "traverse.h"

#ifndef BVHQ_GPU_HOST_WARP
#define BVHQ_GPU_HOST_WARP 1
#endif
#if BVHQ_GPU_HOST_WARP != 1 && BVHQ_GPU_HOST_WARP != 32
#error "BVHQ_GPU_HOST_WARP must be 1 or 32"
#endif
#if BVHQ_GPU_HOST_WARP == 32
#include <ucontext.h>
#endif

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

#if BVHQ_GPU_HOST_WARP == 32
/* 32 lanes as coroutines; a vote switches to the next lane, the last lane computes the
 * result and switches back to lane 0, so every lane resumes with that round's result. */
struct Fibers {
    ucontext_t main_ctx;
    ucontext_t lane_ctx[32];
    std::vector<char> stacks[32];
    bool vote[32];
    uint32_t result;
    void (*run)(void *job, int lane);
    void *job;
};

thread_local Fibers *current_fibers = 0;

struct FiberWarp {
    Fibers *f;
    int lane;
    uint32_t ballot(bool p) const {
        f->vote[lane] = p;
        if (lane == 31) {
            uint32_t m = 0;
            for (int l = 0; l < 32; l++) {
                m |= (f->vote[l] ? 1u : 0u) << l;
            }
            f->result = m;
            swapcontext(&f->lane_ctx[31], &f->lane_ctx[0]);
        } else {
            swapcontext(&f->lane_ctx[lane], &f->lane_ctx[lane + 1]);
        }
        return f->result;
    }
    bool any(bool p) const { return ballot(p) != 0; }
    uint32_t count(bool p) const { return (uint32_t)__builtin_popcount(ballot(p)); }
};

void fiber_entry(int lane) {
    Fibers *f = current_fibers;
    f->run(f->job, lane);
    swapcontext(&f->lane_ctx[lane], lane == 31 ? &f->main_ctx : &f->lane_ctx[lane + 1]);
}

/* Prepares lane l's coroutine (a function of its own: getcontext may "return twice"). */
__attribute__((noinline)) bool make_lane(Fibers &f, int l) {
    if (f.stacks[l].empty()) {
        f.stacks[l].resize(256 * 1024);
    }
    if (getcontext(&f.lane_ctx[l]) != 0) {
        return false;
    }
    f.lane_ctx[l].uc_stack.ss_sp = f.stacks[l].data();
    f.lane_ctx[l].uc_stack.ss_size = f.stacks[l].size();
    f.lane_ctx[l].uc_link = 0;
    makecontext(&f.lane_ctx[l], (void (*)())fiber_entry, 1, l);
    return true;
}

/* Runs run(job, lane) for the 32 lanes in lockstep; false when a context cannot be made. */
bool run_warp(Fibers &f, void (*run)(void *, int), void *job) {
    f.run = run;
    f.job = job;
    current_fibers = &f;
    for (int l = 0; l < 32; l++) {
        if (!make_lane(f, l)) {
            return false;
        }
    }
    return swapcontext(&f.main_ctx, &f.lane_ctx[0]) == 0;
}

template <bool SPECULATIVE, bool ANY, bool COUNT>
struct WarpJob {
    const BvhqGpuTree *tree;
    const BvhqGpuRay *rays;
    uint64_t base, ray_count;
    BvhqGpuHit *hits;
    BvhqGpuCounters *counters;
    std::vector<bvhq_gpu::StackEntry> *stacks; /* 32 */
    bvhq_gpu::WarpTally tally[32];
    bool overflow[32];

    static void run(void *p, int lane) {
        WarpJob &j = *static_cast<WarpJob *>(p);
        Fibers *f = current_fibers;
        const FiberWarp warp = {f, lane};
        const uint64_t i = j.base + (uint64_t)lane;
        const bool valid = i < j.ray_count;
        BvhqGpuRay ray = {{0.0f, 0.0f, 0.0f}, {0.0f, 0.0f, 1.0f}, 0.0f, 0.0f};
        if (valid) {
            ray = j.rays[i];
        }
        BvhqGpuCounters c = {0, 0, 0};
        std::vector<bvhq_gpu::StackEntry> &st = j.stacks[lane];
        const BvhqGpuHit h = bvhq_gpu::trace<FiberWarp, SPECULATIVE, ANY, COUNT>(
            warp, *j.tree, ray, valid, st.data(), (uint32_t)st.size(), c, j.tally[lane], &j.overflow[lane]);
        if (valid) {
            j.hits[i] = h;
            if (COUNT) {
                j.counters[i] = c;
            }
        }
    }
};

/* The persistent-thread loop of one warp: batches of 32 rays until all are done. */
template <bool SPECULATIVE, bool ANY, bool COUNT>
bool trace_warps(const BvhqGpuTree &tree, const BvhqGpuRay *rays, uint64_t ray_count, BvhqGpuHit *hits,
                 BvhqGpuCounters *counters, bvhq_gpu::WarpTally &tally, size_t stack_size, bool *overflow) {
    Fibers f;
    std::vector<bvhq_gpu::StackEntry> stacks[32];
    for (int l = 0; l < 32; l++) {
        stacks[l].resize(stack_size);
    }
    for (uint64_t base = 0; base < ray_count; base += 32) {
        WarpJob<SPECULATIVE, ANY, COUNT> job;
        job.tree = &tree;
        job.rays = rays;
        job.base = base;
        job.ray_count = ray_count;
        job.hits = hits;
        job.counters = counters;
        job.stacks = stacks;
        for (int l = 0; l < 32; l++) {
            job.tally[l].steps = 0;
            job.tally[l].active = 0;
            job.overflow[l] = false;
        }
        if (!run_warp(f, &WarpJob<SPECULATIVE, ANY, COUNT>::run, &job)) {
            return false;
        }
        /* Every lane counted the same warp-wide totals; keep lane 0's. */
        tally.steps += job.tally[0].steps;
        tally.active += job.tally[0].active;
        for (int l = 0; l < 32; l++) {
            *overflow = *overflow || job.overflow[l];
        }
    }
    return true;
}
#endif

template <bool SPECULATIVE, bool ANY, bool COUNT>
bool trace_mode(const BvhqGpuParams &p, const BvhqGpuTree &tree, const BvhqGpuRay *rays, uint64_t ray_count,
                BvhqGpuHit *hits, BvhqGpuCounters *counters, bvhq_gpu::WarpTally &tally,
                std::vector<bvhq_gpu::StackEntry> &stack, bool *overflow) {
#if BVHQ_GPU_HOST_WARP == 32
    if (p.mode == BVHQ_GPU_MODE_SIMD) {
        return trace_warps<SPECULATIVE, ANY, COUNT>(tree, rays, ray_count, hits, counters, tally, stack.size(),
                                                    overflow);
    }
#else
    (void)p;
#endif
    trace_all<SPECULATIVE, ANY, COUNT>(tree, rays, ray_count, hits, counters, tally, stack, overflow);
    return true;
}

template <bool COUNT>
bool dispatch(const BvhqGpuTree &tree, const BvhqGpuRay *rays, uint64_t ray_count, const BvhqGpuParams &p,
              BvhqGpuHit *hits, BvhqGpuCounters *counters, bvhq_gpu::WarpTally &tally,
              std::vector<bvhq_gpu::StackEntry> &stack, bool *overflow) {
    const bool spec = p.variant == BVHQ_GPU_VARIANT_SPECULATIVE;
    const bool any = p.query == BVHQ_GPU_QUERY_ANY;
    if (spec && any) {
        return trace_mode<true, true, COUNT>(p, tree, rays, ray_count, hits, counters, tally, stack, overflow);
    } else if (spec) {
        return trace_mode<true, false, COUNT>(p, tree, rays, ray_count, hits, counters, tally, stack, overflow);
    } else if (any) {
        return trace_mode<false, true, COUNT>(p, tree, rays, ray_count, hits, counters, tally, stack, overflow);
    }
    return trace_mode<false, false, COUNT>(p, tree, rays, ray_count, hits, counters, tally, stack, overflow);
}

} // namespace

extern "C" {

uint32_t bvhq_gpu_abi_version(void) { return BVHQ_GPU_ABI_VERSION; }

int32_t bvhq_gpu_device_info(BvhqGpuDeviceInfo *out) {
    if (!out) {
        return fail("bvhq_gpu_device_info: out is NULL");
    }
    std::memset(out, 0, sizeof(*out));
    std::strncpy(out->name,
                 BVHQ_GPU_HOST_WARP == 32 ? "host emulation (no GPU), 32-lane warps in lockstep"
                                          : "host emulation (no GPU)",
                 sizeof(out->name) - 1);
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
        /* One lane per warp, except the SIMD mode of the 32-lane build. */
        for (uint32_t r = 0; r < params->warmup; r++) {
            if (!dispatch<false>(*tree, rays, ray_count, *params, hits_out, 0, tally, stack, &overflow)) {
                return fail("cannot create the lane coroutines of the warp emulation");
            }
        }
        for (uint32_t r = 0; r < params->repetitions; r++) {
            const auto t0 = std::chrono::steady_clock::now();
            if (!dispatch<false>(*tree, rays, ray_count, *params, hits_out, 0, tally, stack, &overflow)) {
                return fail("cannot create the lane coroutines of the warp emulation");
            }
            const auto t1 = std::chrono::steady_clock::now();
            times_ms_out[r] = std::chrono::duration<double, std::milli>(t1 - t0).count();
        }
        if (params->counters == 1) {
            if (!dispatch<true>(*tree, rays, ray_count, *params, hits_out, counters_out, tally, stack, &overflow)) {
                return fail("cannot create the lane coroutines of the warp emulation");
            }
            stats_out->warp_steps = tally.steps;
            stats_out->active_lane_steps = tally.active;
            stats_out->rays_per_launch = ray_count > 0xFFFFFFFFull ? 0xFFFFFFFFu : (uint32_t)ray_count;
            stats_out->grid_size = 1;
            stats_out->block_size = params->mode == BVHQ_GPU_MODE_SIMD ? BVHQ_GPU_HOST_WARP : 1;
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
