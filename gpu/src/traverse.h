/* The per-ray traversal and triangle code of bvhq's GPU kernels, shared by the CUDA build
 * (kernels.cu, compiled with nvcc -fmad=false) and the host build (host.cpp, compiled with
 * -ffp-contract=off): the same source, so the host build tests on a CPU what the GPU runs.
 *
 * Everything here repeats the arithmetic of bvhq's Rust scalar kernel operation by operation,
 * in the same order, without fused multiply-add, so that hits are bit-identical to it:
 *   - ray_pre:        bvhq_trace::triangle::RayPre::new,
 *   - test_node:      bvhq_trace::scalar::test_node / test_children (the slab test of both
 *                     children, the far distance scaled by FAR_SCALE through inv_far, the
 *                     far limit best_t * HIT_SLACK, max / min with the slab distance first so
 *                     that its NaN loses),
 *   - intersect:      bvhq_trace::triangle::intersect (Woop, Benthin & Wald's watertight test,
 *                     edge functions redone in f64 when one is exactly 0) with the f64
 *                     plane distance of bvhq_trace::triangle::plane_distance,
 *   - closer:         the (t, triangle id) order of closest hits.
 *
 * The traversal follows Aila & Laine, "Understanding the Efficiency of Ray Traversal on GPUs"
 * (HPG 2009): while-while (an inner-node phase until no lane of the warp holds an inner node,
 * then a leaf phase) and speculative while-while (a lane that reaches its first leaf parks it
 * and keeps traversing until every lane has parked one). Each lane does what the scalar kernel
 * does, in the scalar kernel's order for while-while (so its per-ray counters equal the scalar
 * kernel's), with leaves processed later for the speculative variant. The loops of a warp have
 * warp-uniform conditions (Warp::any), so every lane named in the warp's mask reaches every
 * warp operation: the code is correct under independent thread scheduling. The host build
 * uses a one-lane warp (any(p) == p).
 */
#ifndef BVHQ_GPU_TRAVERSE_H
#define BVHQ_GPU_TRAVERSE_H

#include <stdint.h>
#include <string.h>

#include "../include/bvhq_gpu.h"

#ifdef __CUDACC__
#define BVHQ_HD __host__ __device__
#define BVHQ_INLINE __forceinline__
#else
#define BVHQ_HD
#define BVHQ_INLINE inline
#endif

namespace bvhq_gpu {

/* HIT_SLACK = 1 + 64 ulps of 1 (bvhq_trace::triangle::HIT_SLACK), FAR_SCALE = 1 + 2 gamma(3)
 * (bvhq_trace::triangle::FAR_SCALE), as exact bit patterns. */
static const float HIT_SLACK = 0x1.00008p+0f;
static const float FAR_SCALE = 0x1.000006p+0f;
static const uint32_t NO_HIT = 0xFFFFFFFFu;

/* a > b ? a : b and a < b ? a : b: a NaN first operand gives the second (not fmaxf's rule). */
BVHQ_HD BVHQ_INLINE float fmax_first(float a, float b) { return a > b ? a : b; }
BVHQ_HD BVHQ_INLINE float fmin_first(float a, float b) { return a < b ? a : b; }
BVHQ_HD BVHQ_INLINE float abs_f(float a) { return a < 0.0f ? -a : (a == 0.0f ? 0.0f : a); }
BVHQ_HD BVHQ_INLINE bool finite_f(float a) { return a - a == 0.0f; }

/* The per-ray constants (bvhq_trace::triangle::RayPre). */
struct RayPre {
    float org[3];
    float dir[3];
    float inv[3];
    float inv_far[3];
    int neg[3];
    int k[3];
    float org_k[3];
    float shear[3];
    float t_min;
    float t_max;
};

BVHQ_HD BVHQ_INLINE RayPre ray_pre(const BvhqGpuRay &ray) {
    RayPre p;
    for (int a = 0; a < 3; a++) {
        p.org[a] = ray.org[a];
        p.dir[a] = ray.dir[a];
        p.inv[a] = 1.0f / ray.dir[a];
        p.neg[a] = p.inv[a] < 0.0f ? 1 : 0;
        p.inv_far[a] = p.inv[a] * FAR_SCALE;
    }
    const float ad0 = abs_f(ray.dir[0]), ad1 = abs_f(ray.dir[1]), ad2 = abs_f(ray.dir[2]);
    int kz;
    if (ad0 > ad1) {
        kz = ad0 > ad2 ? 0 : 2;
    } else {
        kz = ad1 > ad2 ? 1 : 2;
    }
    int kx = kz + 1 == 3 ? 0 : kz + 1;
    int ky = kx + 1 == 3 ? 0 : kx + 1;
    if (ray.dir[kz] < 0.0f) {
        const int s = kx;
        kx = ky;
        ky = s;
    }
    p.k[0] = kx;
    p.k[1] = ky;
    p.k[2] = kz;
    p.shear[0] = ray.dir[kx] / ray.dir[kz];
    p.shear[1] = ray.dir[ky] / ray.dir[kz];
    p.shear[2] = 1.0f / ray.dir[kz];
    p.org_k[0] = ray.org[kx];
    p.org_k[1] = ray.org[ky];
    p.org_k[2] = ray.org[kz];
    p.t_min = ray.t_min;
    p.t_max = ray.t_max;
    return p;
}

/* The slab test of both children (bvhq_trace::scalar::test_node): bit c of the result is set
 * when child c is hit, bit 2 when child 1's entry is nearer; t[c] are the entry distances. */
BVHQ_HD BVHQ_INLINE uint32_t test_node(const RayPre &p, const BvhqGpuNode &node, float far_limit,
                                       float t[2]) {
    uint32_t mask = 0;
    for (int c = 0; c < 2; c++) {
        float near_t = p.t_min;
        float far_t = far_limit;
        for (int a = 0; a < 3; a++) {
            const int s = p.neg[a];
            const float tn = (node.planes[a][s][c] - p.org[a]) * p.inv[a];
            const float tf = (node.planes[a][s ^ 1][c] - p.org[a]) * p.inv_far[a];
            near_t = fmax_first(tn, near_t);
            far_t = fmin_first(tf, far_t);
        }
        t[c] = near_t;
        mask |= (near_t <= far_t ? 1u : 0u) << c;
    }
    mask |= (t[1] < t[0] ? 1u : 0u) << 2;
    return mask;
}

/* bvhq_trace::triangle::plane_distance: the ray-plane distance in f64, else `fallback`. */
BVHQ_HD BVHQ_INLINE float plane_distance(const RayPre &p, const BvhqGpuTri &tri, float fallback) {
    double v0[3], v1[3], v2[3];
    for (int a = 0; a < 3; a++) {
        v0[a] = (double)tri.v[0][a];
        v1[a] = (double)tri.v[1][a];
        v2[a] = (double)tri.v[2][a];
    }
    const double e1[3] = {v1[0] - v0[0], v1[1] - v0[1], v1[2] - v0[2]};
    const double e2[3] = {v2[0] - v0[0], v2[1] - v0[1], v2[2] - v0[2]};
    const double n[3] = {e1[1] * e2[2] - e1[2] * e2[1], e1[2] * e2[0] - e1[0] * e2[2],
                         e1[0] * e2[1] - e1[1] * e2[0]};
    const double w[3] = {v0[0] - (double)p.org[0], v0[1] - (double)p.org[1], v0[2] - (double)p.org[2]};
    const double num = n[0] * w[0] + n[1] * w[1] + n[2] * w[2];
    const double den = n[0] * (double)p.dir[0] + n[1] * (double)p.dir[1] + n[2] * (double)p.dir[2];
    const float t = (float)(num / den);
    return finite_f(t) ? t : fallback;
}

/* bvhq_trace::triangle::intersect: true when the ray's line hits the triangle; *t_out is then
 * the plane distance (any t: the caller checks the range). */
BVHQ_HD BVHQ_INLINE bool intersect(const RayPre &p, const BvhqGpuTri &tri, float *t_out) {
    const int kx = p.k[0], ky = p.k[1], kz = p.k[2];
    const float okx = p.org_k[0], oky = p.org_k[1], okz = p.org_k[2];
    const float sx = p.shear[0], sy = p.shear[1], sz = p.shear[2];
    const float akx = tri.v[0][kx] - okx, aky = tri.v[0][ky] - oky, akz = tri.v[0][kz] - okz;
    const float bkx = tri.v[1][kx] - okx, bky = tri.v[1][ky] - oky, bkz = tri.v[1][kz] - okz;
    const float ckx = tri.v[2][kx] - okx, cky = tri.v[2][ky] - oky, ckz = tri.v[2][kz] - okz;
    const float ax = akx - sx * akz;
    const float ay = aky - sy * akz;
    const float bx = bkx - sx * bkz;
    const float by = bky - sy * bkz;
    const float cx = ckx - sx * ckz;
    const float cy = cky - sy * ckz;
    float u = cx * by - cy * bx;
    float v = ax * cy - ay * cx;
    float w = bx * ay - by * ax;
    if (u == 0.0f || v == 0.0f || w == 0.0f) {
        const double dax = ax, day = ay, dbx = bx, dby = by, dcx = cx, dcy = cy;
        u = (float)(dcx * dby - dcy * dbx);
        v = (float)(dax * dcy - day * dcx);
        w = (float)(dbx * day - dby * dax);
    }
    if ((u < 0.0f || v < 0.0f || w < 0.0f) && (u > 0.0f || v > 0.0f || w > 0.0f)) {
        return false;
    }
    const float det = u + v + w;
    if (det == 0.0f) {
        return false;
    }
    const float az = sz * akz;
    const float bz = sz * bkz;
    const float cz = sz * ckz;
    const float t_scaled = u * az + v * bz + w * cz;
    *t_out = plane_distance(p, tri, t_scaled / det);
    return true;
}

/* bvhq_trace::triangle::closer. */
BVHQ_HD BVHQ_INLINE bool closer(float t, uint32_t id, float t_min, float best_t, uint32_t best_id) {
    return t >= t_min && (t < best_t || (t == best_t && id < best_id));
}

/* One stack entry: a child reference and the ray's entry distance into its box. */
struct StackEntry {
    uint32_t index;
    uint32_t count;
    float t;
};

/* Totals of one warp's traversal loops (the counting launch). */
struct WarpTally {
    uint64_t steps;
    uint64_t active;
};

/* The one-lane warp of the host build. */
struct HostWarp {
    BVHQ_HD BVHQ_INLINE bool any(bool p) const { return p; }
    BVHQ_HD BVHQ_INLINE uint32_t count(bool p) const { return p ? 1u : 0u; }
};

/* A node and a triangle as the kernels read them: on the GPU through the read-only data
 * cache in 16-byte (node) and 8-byte (triangle) pieces, on the host a plain copy. */
BVHQ_HD BVHQ_INLINE BvhqGpuNode load_node(const BvhqGpuNode *nodes, uint32_t i) {
#ifdef __CUDA_ARCH__
    const float4 *p = reinterpret_cast<const float4 *>(nodes + i);
    float4 q[4] = {__ldg(p), __ldg(p + 1), __ldg(p + 2), __ldg(p + 3)};
    BvhqGpuNode n;
    memcpy(&n, q, sizeof(n));
    return n;
#else
    return nodes[i];
#endif
}

BVHQ_HD BVHQ_INLINE BvhqGpuTri load_tri(const BvhqGpuTri *tris, uint32_t i) {
#ifdef __CUDA_ARCH__
    const float2 *p = reinterpret_cast<const float2 *>(tris + i);
    float2 q[5] = {__ldg(p), __ldg(p + 1), __ldg(p + 2), __ldg(p + 3), __ldg(p + 4)};
    BvhqGpuTri t;
    memcpy(&t, q, sizeof(t));
    return t;
#else
    return tris[i];
#endif
}

/* Whether a child reference is a leaf, and its triangle count. */
BVHQ_HD BVHQ_INLINE bool is_leaf(uint32_t count) { return (count & BVHQ_GPU_LEAF_BIT) != 0; }
BVHQ_HD BVHQ_INLINE uint32_t leaf_len(uint32_t count) { return count & ~BVHQ_GPU_LEAF_BIT; }

/* One lane's traversal state. */
struct Lane {
    RayPre pre;
    float best_t;
    uint32_t best_id;
    float far_limit; /* best_t * HIT_SLACK: boxes entered up to this distance */
    uint32_t sp;
    uint32_t cur_index, cur_count; /* the node or leaf the lane holds ... */
    bool has_cur;                  /* ... if any */
    bool has_leaf;                 /* a leaf being (or waiting to be) tested: */
    uint32_t leaf_next, leaf_left; /* its next triangle and the triangles left */
    bool done;
    bool overflow; /* the stack would have overflowed (a malformed tree): the ray stops */
};

/* Pops the next entry not farther than the current hit (bvhq_trace::scalar::trace_ray's pop
 * rule e.t <= far_limit); no entry left: the lane holds nothing. */
BVHQ_HD BVHQ_INLINE void pop(Lane &L, const StackEntry *stack) {
    while (L.sp > 0) {
        L.sp--;
        const StackEntry e = stack[L.sp];
        if (e.t <= L.far_limit) {
            L.cur_index = e.index;
            L.cur_count = e.count;
            L.has_cur = true;
            return;
        }
    }
    L.has_cur = false;
}

/* Takes the held leaf as the leaf to test. */
template <bool COUNT>
BVHQ_HD BVHQ_INLINE void park(Lane &L, BvhqGpuCounters &c) {
    L.has_leaf = true;
    L.leaf_next = L.cur_index;
    L.leaf_left = leaf_len(L.cur_count);
    L.has_cur = false;
    if (COUNT) {
        c.leaves++;
    }
}

/* One inner node: both child boxes tested, the nearer hit child entered (child 0 on a tie),
 * the other pushed when both are hit, a pop when neither is. */
template <bool COUNT>
BVHQ_HD BVHQ_INLINE void inner_step(Lane &L, const BvhqGpuTree &tree, StackEntry *stack,
                                    uint32_t stack_size, BvhqGpuCounters &c) {
    const BvhqGpuNode node = load_node(tree.nodes, L.cur_index);
    if (COUNT) {
        c.inner++;
    }
    float t[2];
    const uint32_t mask = test_node(L.pre, node, L.far_limit, t);
    if ((mask & 3u) == 0) {
        pop(L, stack);
        return;
    }
    const bool swap = (mask & 3u) == 2u || mask == 7u;
    const int n = swap ? 1 : 0;
    if ((mask & 3u) == 3u) {
        if (L.sp >= stack_size) {
            L.overflow = true;
            L.done = true;
            return;
        }
        stack[L.sp].index = node.child[1 - n];
        stack[L.sp].count = node.count[1 - n];
        stack[L.sp].t = t[1 - n];
        L.sp++;
    }
    L.cur_index = node.child[n];
    L.cur_count = node.count[n];
    L.has_cur = true;
}

/* Traces one lane's ray through the tree; every lane of `warp` calls it together (lanes
 * without a ray with valid == false). SPECULATIVE selects the variant, ANY the query, COUNT
 * the counters (c) and the warp's loop totals (tally, accumulated by every lane with the
 * same warp-wide values; the caller keeps one lane's). Returns the hit. */
template <class Warp, bool SPECULATIVE, bool ANY, bool COUNT>
BVHQ_HD BVHQ_INLINE BvhqGpuHit trace(const Warp &warp, const BvhqGpuTree &tree, const BvhqGpuRay &ray,
                                     bool valid, StackEntry *stack, uint32_t stack_size, BvhqGpuCounters &c,
                                     WarpTally &tally, bool *overflow) {
    Lane L;
    L.pre = ray_pre(ray);
    L.best_t = ray.t_max;
    L.best_id = NO_HIT;
    L.far_limit = L.best_t * HIT_SLACK;
    L.sp = 0;
    L.cur_index = tree.root_index;
    L.cur_count = tree.root_count;
    L.has_cur = valid;
    L.has_leaf = false;
    L.leaf_next = 0;
    L.leaf_left = 0;
    L.done = !valid;
    L.overflow = false;

    while (warp.any(!L.done)) {
        /* Speculative: a held leaf with none parked is parked, and the lane goes on. */
        if (SPECULATIVE && !L.done && L.has_cur && is_leaf(L.cur_count) && !L.has_leaf) {
            park<COUNT>(L, c);
            pop(L, stack);
        }
        /* Inner phase. */
        for (;;) {
            const bool on_inner = !L.done && L.has_cur && !is_leaf(L.cur_count);
            const bool searching = on_inner && !L.has_leaf;
            if (!warp.any(SPECULATIVE ? searching : on_inner)) {
                break;
            }
            if (COUNT) {
                tally.steps++;
                tally.active += warp.count(on_inner);
            }
            if (on_inner) {
                inner_step<COUNT>(L, tree, stack, stack_size, c);
                if (SPECULATIVE && !L.done && L.has_cur && is_leaf(L.cur_count) && !L.has_leaf) {
                    park<COUNT>(L, c);
                    pop(L, stack);
                }
                if (!L.done && !L.has_cur && !L.has_leaf) {
                    L.done = true;
                }
            }
        }
        /* While-while: the held leaf becomes the leaf to test (the pop comes after it). */
        if (!SPECULATIVE && !L.done && L.has_cur && is_leaf(L.cur_count)) {
            park<COUNT>(L, c);
        }
        /* Leaf phase: one triangle per lane and step. */
        for (;;) {
            const bool working = !L.done && L.has_leaf;
            if (!warp.any(working)) {
                break;
            }
            if (COUNT) {
                tally.steps++;
                tally.active += warp.count(working && L.leaf_left > 0);
            }
            if (!working) {
                continue;
            }
            if (L.leaf_left > 0) {
                const BvhqGpuTri tri = load_tri(tree.tris, L.leaf_next);
                L.leaf_next++;
                L.leaf_left--;
                if (COUNT) {
                    c.tris++;
                }
                float t;
                if (intersect(L.pre, tri, &t) && closer(t, tri.id, L.pre.t_min, L.best_t, L.best_id)) {
                    L.best_t = t;
                    L.best_id = tri.id;
                    L.far_limit = L.best_t * HIT_SLACK;
                    if (ANY) {
                        L.done = true;
                        L.has_leaf = false;
                        continue;
                    }
                }
            }
            if (L.leaf_left == 0) {
                L.has_leaf = false;
                if (SPECULATIVE) {
                    /* A second leaf held while the first was parked: park it too. */
                    if (L.has_cur && is_leaf(L.cur_count)) {
                        park<COUNT>(L, c);
                        pop(L, stack);
                    }
                } else {
                    pop(L, stack);
                    if (L.has_cur && is_leaf(L.cur_count)) {
                        park<COUNT>(L, c);
                    }
                }
                if (!L.has_cur && !L.has_leaf) {
                    L.done = true;
                }
            }
        }
    }
    if (L.overflow) {
        *overflow = true;
    }
    BvhqGpuHit h;
    h.t = L.best_t;
    h.tri = L.best_id;
    return h;
}

/* The traversal stack a tree needs: max_depth + 2 entries (as the Rust kernels allocate). */
BVHQ_INLINE uint64_t stack_needed(const BvhqGpuTree &tree) { return (uint64_t)tree.max_depth + 2; }

/* Checks the tree's references (every child in range, inner children after their parent, so
 * the traversal ends) and the parameters shared by both builds; returns a message or NULL. */
BVHQ_INLINE const char *check_child(const BvhqGpuTree &tree, uint64_t parent, uint32_t index, uint32_t count,
                                    bool root) {
    if (is_leaf(count)) {
        if ((uint64_t)index + leaf_len(count) > tree.tri_count) {
            return "a leaf's triangles lie outside the triangle array";
        }
    } else {
        if (count != 0) {
            return "a child's count is neither 0 (inner node) nor a leaf's";
        }
        if (index >= tree.node_count) {
            return "a child index lies outside the node array";
        }
        if (!root && index <= parent) {
            return "an inner child does not come after its parent (the nodes must be depth-first)";
        }
    }
    return 0;
}

BVHQ_INLINE const char *check_inputs(const BvhqGpuTree *tree, const BvhqGpuRay *rays, uint64_t ray_count,
                                     const BvhqGpuParams *params, const BvhqGpuHit *hits_out,
                                     const double *times_ms_out, const BvhqGpuCounters *counters_out,
                                     const BvhqGpuStats *stats_out) {
    if (!tree || !params || !hits_out || !times_ms_out || (ray_count > 0 && !rays)) {
        return "a required pointer is NULL (tree, params, rays, hits_out or times_ms_out)";
    }
    if (params->mode > BVHQ_GPU_MODE_SCALAR) {
        return "unknown mode (0 = SIMD, 1 = scalar)";
    }
    if (params->variant > BVHQ_GPU_VARIANT_SPECULATIVE) {
        return "unknown variant (0 = while-while, 1 = speculative)";
    }
    if (params->query > BVHQ_GPU_QUERY_ANY) {
        return "unknown query (0 = closest, 1 = any)";
    }
    if (params->repetitions < 1) {
        return "repetitions must be at least 1";
    }
    if (params->block_size % 32 != 0 || params->block_size > 1024) {
        return "block_size must be 0 (the default) or a multiple of 32 up to 1024";
    }
    if (params->counters > 1) {
        return "counters must be 0 or 1";
    }
    if (params->counters == 1 && (!counters_out || !stats_out)) {
        return "counters == 1 needs counters_out and stats_out";
    }
    if (tree->node_count > 0 && !tree->nodes) {
        return "tree->nodes is NULL";
    }
    if (tree->tri_count > 0 && !tree->tris) {
        return "tree->tris is NULL";
    }
    if (tree->root_count == 0 && tree->node_count == 0) {
        return "the tree is empty (no nodes and the root is not a leaf)";
    }
    const char *e = check_child(*tree, 0, tree->root_index, tree->root_count, true);
    if (e) {
        return e;
    }
    if (!is_leaf(tree->root_count) && tree->root_index != 0) {
        return "an inner root must be node 0";
    }
    for (uint64_t i = 0; i < tree->node_count; i++) {
        for (int c = 0; c < 2; c++) {
            e = check_child(*tree, i, tree->nodes[i].child[c], tree->nodes[i].count[c], false);
            if (e) {
                return e;
            }
        }
    }
    return 0;
}

} // namespace bvhq_gpu

#endif /* BVHQ_GPU_TRAVERSE_H */
