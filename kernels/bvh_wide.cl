#line 2 "bvh_wide.cl"
/* Single-ray traversal of the 8-wide BVH with SIMD leaves (retinacl/bvh_wide.py), float32.

   bvh_wide_closest_hit: nearest triangle with t_min < t < t_max; bvh_wide_any_hit: whether
   there is one (shadow rays), stopping at the first. One ray tests a node's eight child
   boxes in one float8 slab test (the slab test of bvh.cl: near plane chosen by the
   direction's sign, NaN-ignoring min/max so a ray in a slab's plane counts as inside, far
   distance widened by 1 + 2 gamma(3), Ize 2013) and a leaf's triangles BVH_LEAF_WIDTH at
   a time in one vector watertight test (triangle.cl's arithmetic lane by lane). The
   children hit are visited nearest first: one goes straight on, two are ordered, three or
   more are pushed and sorted on the stack by entry distance (the order of Embree's BVH8,
   Wald et al. 2014, "Embree: a kernel framework for efficient CPU ray tracing"); popped
   entries farther than the best hit are skipped.

   Box pruning is conservative, with the best t it prunes against widened by the far
   distance's factor (see bvh.cl), and every triangle is tested as triangle.cl tests it,
   so the closest t is the minimum of the watertight test's t over all triangles, bit for
   bit what the packet traversal of the binary tree (bvh.cl) gives; the triangle is the
   same except at exact ties in t, where the visiting order picks one.

   Stack entries are child refs (>= 0 wide node, < 0 leaf ~(block << BVH_LEAF_COUNT_BITS |
   count)); the
   builder checks that BVH_WIDE_STACK_SIZE entries suffice for its tree. PoCL notes:
   min/max/select are written as compares (the builtins become out-of-line calls), a
   node's child refs are loaded with its boxes (loading one after the box test put a
   second memory latency on every step), and the children pushed are prefetched. */
#ifndef RETINACL_BVH_WIDE_CL
#define RETINACL_BVH_WIDE_CL

#include "bvh.cl"

typedef struct {
    float ox, oy, oz;
    float ix, iy, iz;   /* 1 / direction, +inf for zero components */
    int nx, ny, nz;     /* bounds row of the near plane per axis: lo (0..2) where the inverse
                           is >= 0, else hi (3..5); the far row is the other one */
    int fx, fy, fz;
    WatertightRay w;
} BvhWideRay;

/* A ray with a zero direction, or a NaN or infinite coordinate, misses (false) without
   walking the tree (NaN boxes would let it into every node). x - x == 0 iff x is finite. */
inline bool bvh_wide_ray(float3 org, float3 dir, BvhWideRay* r)
{
    float3 zo = org - org, zd = dir - dir;
    if (!(zo.x == 0.0f && zo.y == 0.0f && zo.z == 0.0f && zd.x == 0.0f && zd.y == 0.0f && zd.z == 0.0f))
        return false;
    float3 inv = 1.0f / (dir + 0.0f);  /* -0 + 0 = +0: zero components give +inf */
    r->ox = org.x; r->oy = org.y; r->oz = org.z;
    r->ix = inv.x; r->iy = inv.y; r->iz = inv.z;
    r->nx = inv.x >= 0.0f ? 0 : 3;
    r->ny = inv.y >= 0.0f ? 1 : 4;
    r->nz = inv.z >= 0.0f ? 2 : 5;
    r->fx = 3 - r->nx; r->fy = 5 - r->ny; r->fz = 7 - r->nz;
    return watertight_ray(org, dir, &r->w);
}

/* Bit k set where lane k of the mask is true. */
inline int mask_bitsP(intP m)
{
    intP w = m & (intP)(1, 2, 4, 8, 16, 32, 64, 128);
    int4 a = w.lo | w.hi;
    int2 b = a.lo | a.hi;
    return b.x | b.y;
}

/* Index of the lowest set bit (bits != 0); OpenCL C 1.2 has clz but not ctz. */
inline int lowest_bitP(int bits) { return 31 - clz(bits & -bits); }

/* The children of node n whose boxes the ray meets within (t_min, t_max), t_max widened
   as the far distance (bvh.cl), as bits, and every child's entry distance. */
inline int bvh_wide_box(__global const BvhWideNode* n, const BvhWideRay* r, float t_min, float t_max,
                        floatP* t_near)
{
    __global const floatP* b = (__global const floatP*)n->bounds;
    floatP tnx = (b[r->nx] - r->ox) * r->ix;
    floatP tny = (b[r->ny] - r->oy) * r->iy;
    floatP tnz = (b[r->nz] - r->oz) * r->iz;
    floatP tfx = (b[r->fx] - r->ox) * r->ix;
    floatP tfy = (b[r->fy] - r->oy) * r->iy;
    floatP tfz = (b[r->fz] - r->oz) * r->iz;
    floatP t_in = fmaxP(fmaxP(tnx, tny), fmaxP(tnz, (floatP)(t_min)));
    floatP t_out = fminP(fminP(tfx, tfy), tfz) * BVH_ROBUST_FAR;
    t_out = fminP(t_out, (floatP)(t_max * BVH_ROBUST_FAR));
    *t_near = t_in;
    return mask_bitsP(t_in <= t_out);
}

/* ---------------------------------------------------------------- leaf blocks */

#if BVH_LEAF_WIDTH == 4
typedef float4 floatL;
typedef int4 intL;
#define LANES_L ((intL)(0, 1, 2, 3))
#define vstoreL vstore4
inline int bitsL(intL m) { intL w = m & (intL)(1, 2, 4, 8); int2 a = w.lo | w.hi; return a.x | a.y; }
inline float hminL(floatL v)
{
    float2 a = v.lo < v.hi ? v.lo : v.hi;
    return a.x < a.y ? a.x : a.y;
}
#elif BVH_LEAF_WIDTH == 8
typedef float8 floatL;
typedef int8 intL;
#define LANES_L ((intL)(0, 1, 2, 3, 4, 5, 6, 7))
#define vstoreL vstore8
inline int bitsL(intL m) { return mask_bitsP(m); }
inline float hminL(floatL v)
{
    float4 a = v.lo < v.hi ? v.lo : v.hi;
    float2 b = a.lo < a.hi ? a.lo : a.hi;
    return b.x < b.y ? b.x : b.y;
}
#else
#error "BVH_LEAF_WIDTH must be 4 or 8"
#endif

/* intersect_triangle_watertight (triangle.cl) for the first `count` (<= BVH_LEAF_WIDTH)
   triangles of a block at once, one per lane: the same operations in the same order (and
   FP_CONTRACT off), so each lane's t and barycentrics are bit for bit the scalar ones.
   Returns the lane of the nearest hit with t_min < t < t_max (the lowest lane among
   equal t, as the scalar loop over the leaf in order keeps the first) or -1. */
inline int intersect_block_watertight(const WatertightRay* r, __global const BvhLeafBlock* blk, int count,
                                      float t_min, float t_max, float* t_out, float* b1, float* b2)
{
    __global const floatL* v = (__global const floatL*)blk->v;
    const int kx = r->kx, ky = r->ky, kz = r->kz;
    floatL az = v[kz] - r->oz, bz = v[3 + kz] - r->oz, cz = v[6 + kz] - r->oz;
    floatL ax = (v[kx] - r->ox) - r->sx * az;
    floatL ay = (v[ky] - r->oy) - r->sy * az;
    floatL bx = (v[3 + kx] - r->ox) - r->sx * bz;
    floatL by = (v[3 + ky] - r->oy) - r->sy * bz;
    floatL cx = (v[6 + kx] - r->ox) - r->sx * cz;
    floatL cy = (v[6 + ky] - r->oy) - r->sy * cz;
    floatL u = cx * by - cy * bx;
    floatL w_v = ax * cy - ay * cx;
    floatL w = bx * ay - by * ax;
    intL mixed = ((u < 0.0f) | (w_v < 0.0f) | (w < 0.0f)) & ((u > 0.0f) | (w_v > 0.0f) | (w > 0.0f));
    intL ok = ~mixed & (LANES_L < count);
    floatL det = u + w_v + w;
    ok &= det != 0.0f;
    int bits = bitsL(ok);
    if (!bits)
        return -1;
    floatL big_t = u * (r->sz * az) + w_v * (r->sz * bz) + w * (r->sz * cz);
    floatL rcp = 1.0f / det;
    floatL t = big_t * rcp;
    ok &= (t > t_min) & (t < t_max);  /* also rejects NaN */
    floatL tt = ok ? t : (floatL)(INFINITY);
    float m = hminL(tt);
    bits = bitsL(ok & (tt == m));
    if (!bits)
        return -1;
    const int lane = lowest_bitP(bits);
    float l_t[BVH_LEAF_WIDTH], l_v[BVH_LEAF_WIDTH], l_w[BVH_LEAF_WIDTH];
    vstoreL(t, 0, l_t);
    vstoreL(w_v * rcp, 0, l_v);
    vstoreL(w * rcp, 0, l_w);
    *t_out = l_t[lane];
    *b1 = l_v[lane];
    *b2 = l_w[lane];
    return lane;
}

/* ---------------------------------------------------------------- traversal */

/* Start loading what visiting child `ref` reads: a wide node (four cache lines) or the
   first three of the five lines of a leaf's first block (192 of 320 bytes: prefetching
   all five was no faster). A hint: no effect on results. */
inline void bvh_wide_prefetch(__global const BvhWideNode* nodes, __global const BvhLeafBlock* blocks, int ref)
{
    if (ref >= 0) {
        __global const char* p = (__global const char*)&nodes[ref];
        PREFETCH_GLOBAL(p);
        PREFETCH_GLOBAL(p + 64);
        PREFETCH_GLOBAL(p + 128);
        PREFETCH_GLOBAL(p + 192);
    } else {
        __global const char* p = (__global const char*)&blocks[(~ref) >> BVH_LEAF_COUNT_BITS];
        PREFETCH_GLOBAL(p);
        PREFETCH_GLOBAL(p + 64);
        PREFETCH_GLOBAL(p + 128);
    }
}

/* *hit set to a miss, and the ray's traversal constants; false when nothing can be hit
   (no ray, or an empty (t_min, t_max)). */
inline bool bvh_wide_start(float3 org, float3 dir, float t_min, float t_max, BvhWideRay* ray, BvhHit* hit)
{
    hit->t = INFINITY;
    hit->triangle = -1;
    hit->u = 0.0f;
    hit->v = 0.0f;
    return bvh_wide_ray(org, dir, ray) && t_max > t_min;
}

/* The nearest hit with t_min < t < t_max among the triangles of leaf `ref` (a block at a
   time, each block's search bounded by the hits before it): written to *hit (t, face,
   barycentrics) if there is one. Returns whether there is. */
inline bool bvh_wide_leaf(__global const BvhLeafBlock* blocks, int ref, const WatertightRay* w, float t_min,
                          float t_max, BvhHit* hit)
{
    const int leaf = ~ref;
    int blk = leaf >> BVH_LEAF_COUNT_BITS;
    bool found = false;
    for (int left = leaf & ((1 << BVH_LEAF_COUNT_BITS) - 1); left > 0; left -= BVH_LEAF_WIDTH, ++blk) {
        float t, b1, b2;
        int lane = intersect_block_watertight(w, &blocks[blk], left, t_min, t_max, &t, &b1, &b2);
        if (lane >= 0) {
            hit->t = t_max = t;
            hit->triangle = blocks[blk].face[lane];
            hit->u = b1;
            hit->v = b2;
            found = true;
        }
    }
    return found;
}

inline bool bvh_wide_closest_hit(__global const BvhWideNode* nodes, __global const BvhLeafBlock* blocks, float3 org,
                                 float3 dir, float t_min, float t_max, BvhHit* hit)
{
    BvhWideRay ray;
    if (!bvh_wide_start(org, dir, t_min, t_max, &ray, hit))
        return false;
    float t_best = t_max;
    int stack_ref[BVH_WIDE_STACK_SIZE];
    float stack_t[BVH_WIDE_STACK_SIZE];
    int sp = 0;
    int ref = 0;
    for (;;) {
        if (ref >= 0) {
            __global const BvhWideNode* n = &nodes[ref];
            intP refs = *(__global const intP*)n->child;  /* loaded with the boxes, not after */
            floatP tn;
            int bits = bvh_wide_box(n, &ray, t_min, t_best, &tn);
            if (bits) {
                float t_in[8];
                int child[8];
                vstore8(tn, 0, t_in);
                vstore8(refs, 0, child);
                int k = lowest_bitP(bits);
                bits &= bits - 1;
                int r0 = child[k];
                float t0 = t_in[k];
                if (!bits) { ref = r0; continue; }
                k = lowest_bitP(bits);
                bits &= bits - 1;
                int r1 = child[k];
                float t1 = t_in[k];
                if (!bits) {
                    if (t1 < t0) {
                        int ti = r0; r0 = r1; r1 = ti;
                        float tt = t0; t0 = t1; t1 = tt;
                    }
                    bvh_wide_prefetch(nodes, blocks, r1);
                    stack_ref[sp] = r1;
                    stack_t[sp] = t1;
                    ++sp;
                    ref = r0;
                    continue;
                }
                /* three or more: push them all, insertion-sorted farthest first so the
                   nearest is on top, and go on with it */
                int base = sp;
                stack_ref[sp] = r0; stack_t[sp] = t0; ++sp;
                do {
                    int c = r1;
                    float tc = t1;
                    bvh_wide_prefetch(nodes, blocks, c);
                    int j = sp;
                    while (j > base && stack_t[j - 1] < tc) {
                        stack_ref[j] = stack_ref[j - 1];
                        stack_t[j] = stack_t[j - 1];
                        --j;
                    }
                    stack_ref[j] = c;
                    stack_t[j] = tc;
                    ++sp;
                    if (!bits)
                        break;
                    k = lowest_bitP(bits);
                    bits &= bits - 1;
                    r1 = child[k];
                    t1 = t_in[k];
                } while (true);
                --sp;
                ref = stack_ref[sp];
                continue;
            }
        } else if (bvh_wide_leaf(blocks, ref, &ray.w, t_min, t_best, hit)) {
            t_best = hit->t;
        }
        /* pop the next entry still in front of the best hit */
        bool found = false;
        while (sp > 0) {
            --sp;
            if (stack_t[sp] <= t_best * BVH_ROBUST_FAR) {
                ref = stack_ref[sp];
                found = true;
                break;
            }
        }
        if (!found)
            break;
    }
    return hit->triangle >= 0;
}

/* Some hit with t_min < t < t_max (not necessarily the closest); *hit tells which. */
inline bool bvh_wide_any_hit(__global const BvhWideNode* nodes, __global const BvhLeafBlock* blocks, float3 org,
                             float3 dir, float t_min, float t_max, BvhHit* hit)
{
    BvhWideRay ray;
    if (!bvh_wide_start(org, dir, t_min, t_max, &ray, hit))
        return false;
    int stack_ref[BVH_WIDE_STACK_SIZE];
    int sp = 0;
    int ref = 0;
    for (;;) {
        if (ref >= 0) {
            __global const BvhWideNode* n = &nodes[ref];
            intP refs = *(__global const intP*)n->child;
            floatP tn;
            int bits = bvh_wide_box(n, &ray, t_min, t_max, &tn);
            if (bits) {
                int child[8];
                vstore8(refs, 0, child);
                do {  /* any order will do */
                    stack_ref[sp++] = child[lowest_bitP(bits)];
                    bits &= bits - 1;
                } while (bits);
            }
        } else if (bvh_wide_leaf(blocks, ref, &ray.w, t_min, t_max, hit)) {
            return true;
        }
        if (sp == 0)
            return false;
        ref = stack_ref[--sp];
    }
}

/* One work-item per ray: origins, directions are n x 3 floats, t_max one per ray; the
   results BvhHit {t, triangle (index in the caller's faces), u, v (barycentrics of the
   face's 2nd and 3rd vertices)}, t = INFINITY and triangle = -1 on a miss. */
inline void bvh_wide_rays(bool any_hit, __global const BvhWideNode* nodes, __global const BvhLeafBlock* blocks,
                          __global const float* origins, __global const float* directions,
                          __global const float* t_max, float t_min, int n, __global BvhHit* hits)
{
    int i = get_global_id(0);
    if (i >= n)
        return;
    BvhHit h;
    if (any_hit)
        bvh_wide_any_hit(nodes, blocks, vload3(i, origins), vload3(i, directions), t_min, t_max[i], &h);
    else
        bvh_wide_closest_hit(nodes, blocks, vload3(i, origins), vload3(i, directions), t_min, t_max[i], &h);
    hits[i] = h;
}

__kernel void bvh_wide_closest_hit_rays(__global const BvhWideNode* nodes, __global const BvhLeafBlock* blocks,
                                        __global const float* origins, __global const float* directions,
                                        __global const float* t_max, float t_min, int n, __global BvhHit* hits)
{
    bvh_wide_rays(false, nodes, blocks, origins, directions, t_max, t_min, n, hits);
}

__kernel void bvh_wide_any_hit_rays(__global const BvhWideNode* nodes, __global const BvhLeafBlock* blocks,
                                    __global const float* origins, __global const float* directions,
                                    __global const float* t_max, float t_min, int n, __global BvhHit* hits)
{
    bvh_wide_rays(true, nodes, blocks, origins, directions, t_max, t_min, n, hits);
}

#endif
