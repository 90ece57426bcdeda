"""SAH bounding volume hierarchy over a triangle mesh, and ray casting through it.

    from retinacl.bvh import build_bvh, intersect
    bvh = build_bvh(vertices, faces)              # float (N, 3), int (M, 3)
    hits = intersect(bvh, origins, directions)    # hits.t (inf: miss), hits.triangle (-1), hits.barycentric
    hits = intersect(bvh, origins, directions, packet=True)   # 8 consecutive rays per float8 packet
    shadow = intersect(bvh, p, d, any_hit=True, t_max=dist)   # shadow.hit: occluded

Build (host, numpy): binned surface area heuristic (MacDonald & Booth 1990; binning as
in Wald 2007, "On fast construction of SAH-based bounding volume hierarchies"), built
breadth first: every node of a level is binned, costed and partitioned at once, with
4 to BVH_BINS bins per node along each axis over the centroid bounds (per level: about
the level's mean triangles per node; nodes over SAH_SAMPLE triangles are binned on a
strided sample), so the work is a few numpy passes over the primitives per level,
O(M log M) in all; the root's two subtrees are built in two threads. Leaves hold at most
BVH_MAX_LEAF triangles; a node becomes a leaf when that is cheaper than its best split
(traversal step cost 1, triangle test cost 1). Nodes whose centroids cannot be split, and
every node once depth + ceil(log2 n) reaches BVH_MEDIAN_DEPTH, are split at the median
of their triangle list, which halves them; so no leaf is deeper than BVH_MEDIAN_DEPTH
(48) and the kernel's traversal stack of BVH_STACK_SIZE (64) entries never overflows.

Layout for the kernel: nodes in depth-first order (the left child of node i is i + 1),
32-byte BvhNode {lo[3], offset, hi[3], count}: a leaf has count >= 0 triangles starting
at triangles[offset]; an inner node has count = -1 - split axis and offset = its right
child. Triangles are reordered into leaf order as BvhTriangle {v[9], face}, the three
float32 vertices (in the face's own vertex order) and the index of the face in the
original order, which is what intersect() reports. An empty mesh is one empty leaf.
That binary tree serves packets of coherent rays (kernels/bvh.cl); single rays use the
same tree collapsed 8-wide with its leaves' triangles in SIMD blocks (retinacl/bvh_wide.py,
kernels/bvh_wide.cl), which bounds and tests eight boxes or triangles at a time.

Bounds are computed from the float32 vertices, so they contain the triangles exactly;
the kernel's slab test widens its far distance by 1 + 2 gamma(3) (Ize 2013, "Robust BVH
ray traversal", JCGT 2(2)) and the triangle test is watertight (kernels/triangle.cl),
so no ray leaks through a shared edge or vertex.

Self-intersection: a ray spawned on a surface must not hit that surface again at t ~ 0.
Move its origin with ``offset_ray_origin(p, n)`` (retinacl.triangle and triangle.cl;
Wachter & Binder 2019), p computed from the hit's barycentrics and n the geometric
normal turned to the side the ray leaves to; then t_min = 0 is safe. ``t_min`` is also
accepted for callers that prefer a distance (it must exceed the error of p, about
1e-6 of the scene's extent in float32).

Cache: builds of meshes with at least CACHE_MIN_TRIANGLES (32) triangles are stored in
``$RETINACL_CACHE_DIR/bvh/<sha256>.npz`` (default ~/.cache/retinacl), keyed by the
float32 vertices, the int32 faces and the builder's parameters and version (both trees).
An unreadable entry (empty, truncated, garbage, wrong arrays) is removed with a one-line
warning and rebuilt (retinacl/cache.py).
"""

from __future__ import annotations

import hashlib
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from .bvh_wide import BVH_WIDE_STACK_SIZE, LEAF_WIDTH, WIDE_LEAF_MAX, WIDTH, collapse_wide, empty_wide
from .cache import load_or_build
from .resources import cache_dir
from .structs import register_struct

f4, i4 = np.float32, np.int32

BVH_BINS = 16
BVH_MAX_LEAF = 8
BVH_MEDIAN_DEPTH = 48
BVH_STACK_SIZE = 64
PACKET_WIDTH = 8        # rays per packet (kernels/packet.cl)
BUILDER_VERSION = 2  # 2: the 8-wide tree is cached too
# Reading a cached tree takes ~0.8 ms; building one ~3 ms at 32 triangles, ~4 ms at the eye
# chart's 112 and ~1.5 ms below 10 (this 2-core machine).
CACHE_MIN_TRIANGLES = 32
# build_bvh(cache=None) keeps the last few trees below RECENT_MAX_TRIANGLES in memory, keyed by
# content (as on disk): a render asks for its scene's tree up to three times (the diffraction
# rule's chief rays, its plan, the device scene). A bigger tree is read from its disk cache each
# time (which heals a damaged entry); explicit cache=True/False always loads or builds.
RECENT_MAX_TRIANGLES = 50_000
RECENT_BVHS = 2
_RECENT: OrderedDict = OrderedDict()

# count >= 0: leaf of `count` triangles from triangles[offset];
# count < 0: inner node split along axis -1 - count, left child next, right child at offset.
BVH_NODE_DTYPE = np.dtype([("lo", f4, (3,)), ("offset", i4), ("hi", f4, (3,)), ("count", i4)])
# Vertices v0, v1, v2 of the face (its own vertex order) and its index in the input faces.
BVH_TRIANGLE_DTYPE = np.dtype([("v", f4, (9,)), ("face", i4)])
# Result of a cast: t (INFINITY on a miss), the original face (-1), barycentrics of v1, v2.
BVH_HIT_DTYPE = np.dtype([("t", f4), ("triangle", i4), ("u", f4), ("v", f4)])

register_struct("BvhNode", BVH_NODE_DTYPE, {"BVH_STACK_SIZE": BVH_STACK_SIZE})
register_struct("BvhTriangle", BVH_TRIANGLE_DTYPE)
register_struct("BvhHit", BVH_HIT_DTYPE)


@dataclass
class Bvh:
    """A flattened binned-SAH BVH: the binary tree for packets, its 8-wide form for single rays, build statistics."""
    nodes: np.ndarray       # BVH_NODE_DTYPE, depth-first
    triangles: np.ndarray   # BVH_TRIANGLE_DTYPE, in leaf order (at least one entry)
    n_triangles: int
    depth: int              # deepest leaf (root = 0)
    sah_cost: float         # expected cost of a random ray, in triangle tests
    wide: np.ndarray        # BVH_WIDE_NODE_DTYPE: the same tree 8-wide, for single rays (bvh_wide.py)
    leaf_blocks: np.ndarray  # BVH_LEAF_BLOCK_DTYPE: the wide tree's leaves' triangles
    build_seconds: float = 0.0
    from_cache: bool = False
    _device: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def bounds(self) -> np.ndarray:
        return np.array([self.nodes[0]["lo"], self.nodes[0]["hi"]], np.float64)

    def device_buffers(self, ctx):
        """(nodes, triangles, wide nodes, leaf blocks) as OpenCL buffers on ctx, uploaded once
        per context."""
        key = id(ctx)
        if key not in self._device:
            import pyopencl as cl

            mf = cl.mem_flags
            self._device[key] = (
                ctx,
                cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(self.nodes)),
                cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(self.triangles)),
                cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(self.wide)),
                cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(self.leaf_blocks)),
            )
        return self._device[key][1:]


@dataclass
class Hits:
    """The closest hits of a batch of rays (the float64 reference traversal)."""
    t: np.ndarray            # (n,) float64, inf on a miss
    triangle: np.ndarray     # (n,) int64, index into the input faces, -1 on a miss
    barycentric: np.ndarray  # (n, 2) weights of the face's 2nd and 3rd vertices

    @property
    def hit(self) -> np.ndarray:
        return self.triangle >= 0

    def __getitem__(self, key):  # dict-style access: hits["t"]
        return getattr(self, key)

    def __len__(self):
        return len(self.t)


# ---------------------------------------------------------------------------- build

def _half_area(lo, hi):
    e = np.maximum(hi - lo, 0.0)
    return e[0] * e[1] + e[1] * e[2] + e[2] * e[0]


def _half_area_raw(lo, hi):
    """_half_area of boxes that are either valid (lo <= hi) or empty (garbage, even NaN:
    the caller discards those), without the clamp."""
    e = hi - lo
    out = e[0] * e[1]
    out += e[1] * e[2]
    out += e[2] * e[0]
    return out


def _sweep(a, op, step, copy=True):
    """Running op over axis 1 of a (3, bins, k), forward (step 1) or backward (-1), one
    vectorised op per bin (numpy's accumulate along a middle axis is much slower).
    copy=False overwrites a."""
    out = a.copy() if copy else a
    n = a.shape[1]
    idx = range(1, n) if step > 0 else range(n - 2, -1, -1)
    for i in idx:
        op(out[:, i - step], out[:, i], out=out[:, i])
    return out


def _sah_axis(b, node_of, k, n_bins, lo, hi):
    """Binned SAH along one axis for the k nodes of a level at once.

    b: bin (0..n_bins-1) of each primitive, node_of: its node; lo, hi: its bounds (3, n).
    Bins are laid out (bin, node), so the prefix and suffix sweeps are one vectorised op
    per bin over all nodes.
    Returns the cost (n_bins - 1, k) of splitting after each bin (inf: one side empty)."""
    key = b * np.int32(k) + node_of
    size = n_bins * k
    # np.add.at, not np.bincount: with this (bin, node) layout of the keys bincount is
    # several times slower (numpy 2.4)
    cnt = np.zeros(size, np.int64)
    np.add.at(cnt, key, 1)
    cnt = cnt.reshape(n_bins, k)
    blo = np.full((3, size), np.inf, np.float32)
    bhi = np.full((3, size), -np.inf, np.float32)
    for j in range(3):
        np.minimum.at(blo[j], key, lo[j])
        np.maximum.at(bhi[j], key, hi[j])
    blo = blo.reshape(3, n_bins, k)
    bhi = bhi.reshape(3, n_bins, k)
    n_left = np.cumsum(cnt, axis=0)[:-1]
    n_right = n_left[-1:] + cnt[-1:] - n_left
    a_left = _half_area_raw(_sweep(blo, np.minimum, 1)[:, :-1], _sweep(bhi, np.maximum, 1)[:, :-1])
    a_right = _half_area_raw(_sweep(blo, np.minimum, -1, copy=False)[:, 1:],
                             _sweep(bhi, np.maximum, -1, copy=False)[:, 1:])
    with np.errstate(invalid="ignore"):  # empty sides (inf - inf), discarded below
        cost = a_left.astype(np.float64) * n_left + a_right.astype(np.float64) * n_right
    cost[(n_left == 0) | (n_right == 0)] = np.inf
    return cost


# Nodes with more triangles than this are binned on an evenly strided sample of this
# many (about): the split they choose is the same to within the binning's own coarseness.
SAH_SAMPLE = 4096
PARALLEL_MIN_TRIANGLES = 100_000   # _build_tree: root subtrees built in two threads


def _bin_of(pc_axis, cmin_axis, scale_axis, n_bins):
    x = pc_axis - cmin_axis
    x *= scale_axis
    b = x.astype(np.int32)
    np.clip(b, 0, n_bins - 1, out=b)
    return b


def _build_tree(lo, hi, max_leaf=BVH_MAX_LEAF, n_bins=BVH_BINS, depth0=0, split_root_min=None,
                level_means=None):
    """Breadth-first binned SAH build. lo, hi: (3, M) float32 triangle bounds; depth0: the
    depth of this (sub)tree's root; level_means: a _LevelMeans shared with the subtrees
    built beside this one.

    A tree of split_root_min (default PARALLEL_MIN_TRIANGLES) triangles or more has its two
    root subtrees built in two threads (numpy releases the GIL in most of the per-level
    passes: about 1.3x on two cores), level by level in step, as the bin count of a level
    depends on the whole level: the tree is the one-thread tree exactly.

    Returns per-node arrays (in creation order), the node ids of each level, and the
    primitive order (leaf order)."""
    m = lo.shape[1]
    cap = max(1, 2 * m - 1)
    t_lo = np.zeros((cap, 3), np.float32)
    t_hi = np.zeros((cap, 3), np.float32)
    t_left = np.full(cap, -1, np.int64)
    t_right = np.full(cap, -1, np.int64)
    t_start = np.zeros(cap, np.int64)
    t_count = np.zeros(cap, np.int64)
    t_axis = np.zeros(cap, np.int64)
    t_depth = np.zeros(cap, np.int64)
    order = np.empty(m, np.int32)

    ids = np.arange(m, dtype=np.int32)
    data = np.concatenate([lo, hi]).astype(np.float32)  # (6, active) bounds of active primitives

    # active nodes of the current level
    node_id = np.array([0], np.int64)
    seg = np.array([0], np.int32)        # start in the active arrays
    cnt = np.array([m], np.int32)
    gstart = np.array([0], np.int64)     # start in the final primitive order
    n_nodes = 1
    depth = depth0
    levels = []
    while len(node_id):
        levels.append(node_id)
        k = len(node_id)
        n_act = data.shape[1]
        plo, phi = data[:3], data[3:]
        pc = plo + phi  # twice the centroid: binning is scale-free
        node_of = np.repeat(np.arange(k, dtype=np.int32), cnt)
        local = np.arange(n_act, dtype=np.int32) - seg[node_of]
        nlo = np.minimum.reduceat(plo, seg, axis=1)
        nhi = np.maximum.reduceat(phi, seg, axis=1)
        t_lo[node_id] = nlo.T
        t_hi[node_id] = nhi.T
        t_start[node_id] = gstart
        t_count[node_id] = cnt
        t_depth[node_id] = depth
        area = _half_area(nlo.astype(np.float64), nhi.astype(np.float64))
        cmin = np.minimum.reduceat(pc, seg, axis=1)
        cmax = np.maximum.reduceat(pc, seg, axis=1)
        ext = cmax - cmin
        scale = (np.where(ext > 0, 1.0 / np.where(ext > 0, ext, 1.0), 0.0)).astype(np.float32)

        # --- best binned SAH split of every node; bins per level: about the mean primitive
        # count (4 to n_bins), so the bin arrays never outgrow the primitive arrays
        mean = n_act / k if level_means is None else level_means.mean(depth, n_act, k)
        bins_level = int(np.clip(2 ** np.floor(np.log2(max(mean, 1.0))), 4, n_bins))
        scale *= np.float32(bins_level)
        stride = np.maximum(cnt // SAH_SAMPLE, 1)
        sampled = bool((stride > 1).any())
        if sampled:
            pick = np.flatnonzero(local % stride[node_of] == 0)
            s_node, s_lo, s_hi, s_pc = node_of[pick], plo[:, pick], phi[:, pick], pc[:, pick]
        else:
            s_node, s_lo, s_hi, s_pc = node_of, plo, phi, pc
        best_cost = np.full(k, np.inf)
        best_axis = np.zeros(k, np.int64)
        best_bin = np.zeros(k, np.int64)
        bins = []
        for a in range(3):
            b = _bin_of(s_pc[a], cmin[a][s_node], scale[a][s_node], bins_level)
            bins.append(b)
            cost = _sah_axis(b, s_node, k, bins_level, s_lo, s_hi)
            arg = np.argmin(cost, axis=0)
            c = cost[arg, np.arange(k)]
            better = c < best_cost
            best_cost = np.where(better, c, best_cost)
            best_axis = np.where(better, a, best_axis)
            best_bin = np.where(better, arg, best_bin)

        split_cost = 1.0 + best_cost / np.where(area > 0, area, 1.0)
        sah_ok = np.isfinite(best_cost) & (area > 0)
        log2n = np.ceil(np.log2(np.maximum(cnt, 1)))
        median = (depth + log2n >= BVH_MEDIAN_DEPTH) | ~sah_ok
        leaf = (cnt <= 1) | ((cnt <= max_leaf) & (median | (cnt <= split_cost)))
        median &= ~leaf

        # --- leaves: their primitives take their final places
        pleaf = leaf[node_of]
        order[gstart[node_of[pleaf]] + local[pleaf]] = ids[pleaf]
        t_axis[node_id] = np.where(median, np.argmax(ext, axis=0), best_axis)

        split = ~leaf
        if not split.any():
            break
        # --- partition every split node's primitives, stably, left part first
        ax_of = best_axis[node_of]
        if sampled:
            ar_k = np.arange(k)
            goes_left = _bin_of(pc[ax_of, np.arange(n_act)], cmin[best_axis, ar_k][node_of],
                                scale[best_axis, ar_k][node_of], bins_level) <= best_bin[node_of]
        else:
            bb = best_bin[node_of]
            goes_left = np.where(ax_of == 0, bins[0] <= bb, np.where(ax_of == 1, bins[1] <= bb, bins[2] <= bb))
        if median.any():
            goes_left = np.where(median[node_of], local < (cnt // 2)[node_of], goes_left)
        gl = goes_left.astype(np.int32)
        csum = np.cumsum(gl, dtype=np.int32)
        excl = csum[seg] - gl[seg]
        n_left = csum[seg + cnt - 1] - excl
        inclusive = csum - excl[node_of]
        new_local = np.where(goes_left, inclusive - 1, n_left[node_of] + local - inclusive)

        s_cnt = cnt[split]
        s_seg = (np.cumsum(s_cnt) - s_cnt).astype(np.int32)
        if split.all():  # s_seg = seg: new position = seg + new_local = index - local + new_local
            kept = None
            new_pos = np.arange(n_act, dtype=np.int32) - local + new_local
        else:
            s_index = (np.cumsum(split) - 1).astype(np.int32)  # index among split nodes
            kept = np.flatnonzero(split[node_of])
            new_pos = s_seg[s_index[node_of[kept]]] + new_local[kept]
        src = np.empty(len(new_pos), np.intp)  # intp: np.take would convert it per call
        src[new_pos] = np.arange(n_act, dtype=np.intp) if kept is None else kept
        ids = ids[src]
        data = np.take(data, src, axis=1)
        split_root = PARALLEL_MIN_TRIANGLES if split_root_min is None else split_root_min
        if depth == depth0 and split[0] and m >= split_root:
            return _build_root_subtrees(t_lo[0], t_hi[0], t_axis[0], depth0, ids, data, int(n_left[0]),
                                        max_leaf, n_bins)

        ks = int(split.sum())
        sl = n_left[split]
        child = n_nodes + np.arange(2 * ks)
        t_left[node_id[split]] = child[0::2]
        t_right[node_id[split]] = child[1::2]
        n_nodes += 2 * ks
        new_seg = np.empty(2 * ks, np.int32)
        new_cnt = np.empty(2 * ks, np.int32)
        new_g = np.empty(2 * ks, np.int64)
        new_seg[0::2], new_seg[1::2] = s_seg, s_seg + sl
        new_cnt[0::2], new_cnt[1::2] = sl, s_cnt - sl
        g = gstart[split]
        new_g[0::2], new_g[1::2] = g, g + sl
        node_id, seg, cnt, gstart = child, new_seg, new_cnt, new_g
        depth += 1
    tree = dict(lo=t_lo[:n_nodes], hi=t_hi[:n_nodes], left=t_left[:n_nodes], right=t_right[:n_nodes],
                start=t_start[:n_nodes], count=t_count[:n_nodes], axis=t_axis[:n_nodes],
                depth=t_depth[:n_nodes])
    return tree, levels, order


class _LevelMeans:
    """Mean triangles per node of each level, over subtrees built in parallel threads (what
    the one-thread build sees): each thread reports its level and waits for the others'
    report of the same level, or for their end."""

    def __init__(self, parties: int):
        self._cv = threading.Condition()
        self._parties = parties
        self._finished = 0
        self._levels: dict[int, list[int]] = {}

    def mean(self, depth: int, n_active: int, n_nodes: int) -> float:
        with self._cv:
            level = self._levels.setdefault(depth, [0, 0, 0])  # triangles, nodes, reports
            level[0] += n_active
            level[1] += n_nodes
            level[2] += 1
            self._cv.notify_all()
            self._cv.wait_for(lambda: level[2] + self._finished >= self._parties)
            return level[0] / level[1]

    def finish(self):
        with self._cv:
            self._finished += 1
            self._cv.notify_all()


def _build_root_subtrees(root_lo, root_hi, root_axis, depth0, ids, data, n_left, max_leaf, n_bins):
    """The rest of _build_tree once the root is split (its primitives ids / bounds data
    partitioned, the first n_left going left): both subtrees built in two threads, then
    joined under the root (left subtree's nodes from 1, the right's after them)."""
    from concurrent.futures import ThreadPoolExecutor

    parts = [(ids[:n_left], data[:, :n_left]), (ids[n_left:], data[:, n_left:])]
    means = _LevelMeans(len(parts))

    def build(part):
        try:
            return _build_tree(part[1][:3], part[1][3:], max_leaf, n_bins, depth0 + 1, np.inf, means)
        finally:
            means.finish()

    with ThreadPoolExecutor(len(parts)) as pool:
        subs = list(pool.map(build, parts))
    (tl, lv_l, ord_l), (tr, lv_r, ord_r) = subs
    off_r = 1 + len(tl["left"])

    def join(key, shift_l=0, shift_r=0, root=None):
        a, b = tl[key], tr[key]
        if shift_l:
            a, b = np.where(a >= 0, a + shift_l, a), np.where(b >= 0, b + shift_r, b)
        return np.concatenate([np.asarray([root], a.dtype).reshape((1,) + a.shape[1:]), a, b])

    tree = dict(lo=join("lo", root=root_lo), hi=join("hi", root=root_hi), left=join("left", 1, off_r, 1),
                right=join("right", 1, off_r, off_r), axis=join("axis", root=root_axis),
                depth=join("depth", root=depth0), count=join("count", root=len(ids)))
    tree["start"] = np.concatenate([[0], tl["start"], tr["start"] + n_left])
    levels = [np.array([0], np.int64)]
    for d in range(max(len(lv_l), len(lv_r))):
        levels.append(np.concatenate([lv[d] + off for lv, off in ((lv_l, 1), (lv_r, off_r)) if d < len(lv)]))
    order = np.concatenate([parts[0][0][ord_l], parts[1][0][ord_r]])
    return tree, levels, order


def _flatten(tree, levels):
    """Depth-first node array from the breadth-first tree (left child = parent + 1)."""
    n = len(tree["left"])
    inner = tree["left"] >= 0
    size = np.ones(n, np.int64)
    for lvl in reversed(levels):
        i = lvl[inner[lvl]]
        size[i] = 1 + size[tree["left"][i]] + size[tree["right"][i]]
    dfs = np.zeros(n, np.int64)
    for lvl in levels:
        i = lvl[inner[lvl]]
        dfs[tree["left"][i]] = dfs[i] + 1
        dfs[tree["right"][i]] = dfs[i] + 1 + size[tree["left"][i]]
    nodes = np.zeros(n, BVH_NODE_DTYPE)
    nodes["lo"][dfs] = tree["lo"]
    nodes["hi"][dfs] = tree["hi"]
    nodes["offset"][dfs] = np.where(inner, dfs[np.maximum(tree["right"], 0)], tree["start"])
    nodes["count"][dfs] = np.where(inner, -1 - tree["axis"], tree["count"])
    return nodes


def _sah_cost(tree):
    area = _half_area(tree["lo"].T.astype(np.float64), tree["hi"].T.astype(np.float64))
    root = area[0] if len(area) and area[0] > 0 else 1.0
    inner = tree["left"] >= 0
    return float((area[inner].sum() + (area[~inner] * tree["count"][~inner]).sum()) / root)


def _cache_path(vertices32, faces32):
    return cache_dir("bvh") / f"{_content_key(vertices32, faces32)}.npz"


def _content_key(vertices32, faces32) -> str:
    h = hashlib.sha256()
    h.update(f"retinacl-bvh v{BUILDER_VERSION} bins={BVH_BINS} leaf={BVH_MAX_LEAF} "
             f"median={BVH_MEDIAN_DEPTH} wide={WIDTH},{WIDE_LEAF_MAX},{LEAF_WIDTH},{BVH_WIDE_STACK_SIZE} "
             f"{vertices32.shape} {faces32.shape}".encode())
    h.update(vertices32.tobytes())
    h.update(faces32.tobytes())
    return h.hexdigest()


def build_bvh(vertices, faces, cache: bool | None = None) -> Bvh:
    """Binned-SAH BVH of the triangles `faces` (int (M, 3)) over `vertices` (float (N, 3)).

    cache: None caches meshes of CACHE_MIN_TRIANGLES triangles or more, True always,
    False never."""
    v = np.ascontiguousarray(np.asarray(vertices, dtype=np.float64).reshape(-1, 3), dtype=np.float32)
    f = np.asarray(faces)
    if f.size == 0:
        f = np.zeros((0, 3), np.int32)
    if f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"build_bvh: faces must be (M, 3), got shape {f.shape}")
    if not np.issubdtype(f.dtype, np.integer):
        raise ValueError(f"build_bvh: faces must be integers, got dtype {f.dtype}")
    if len(f) and (f.min() < 0 or f.max() >= len(v)):
        raise ValueError(f"build_bvh: face vertex index out of range [0, {len(v)}): "
                         f"min {f.min()}, max {f.max()}")
    if not np.all(np.isfinite(v)):
        raise ValueError("build_bvh: vertices contain NaN or inf")
    f = np.ascontiguousarray(f, dtype=np.int32)
    m = len(f)
    use_cache = (m >= CACHE_MIN_TRIANGLES) if cache is None else bool(cache)
    recent = cache is None and m < RECENT_MAX_TRIANGLES   # a small mesh: kept in memory too
    key = _content_key(v, f) if recent else None
    if key in _RECENT:   # the same mesh again in this process (a render asks up to 3 times)
        _RECENT.move_to_end(key)
        return _RECENT[key]
    t0 = time.perf_counter()
    if use_cache:   # an unreadable entry is removed, warned about and rebuilt (retinacl/cache.py)
        bvh, _ = load_or_build(_cache_path(v, f), CACHE_KEYS, lambda: _build(v, f), _to_arrays,
                               lambda z: _from_arrays(z, m))
    else:
        bvh = _build(v, f)
    bvh.build_seconds = time.perf_counter() - t0
    if recent:
        _RECENT[key] = bvh
        while len(_RECENT) > RECENT_BVHS:
            _RECENT.popitem(last=False)
    return bvh


CACHE_KEYS = ("nodes", "triangles", "n_triangles", "depth", "sah_cost", "wide", "leaf_blocks")


def _to_arrays(bvh: Bvh) -> dict:
    return {"nodes": bvh.nodes, "triangles": bvh.triangles, "n_triangles": bvh.n_triangles, "depth": bvh.depth,
            "sah_cost": bvh.sah_cost, "wide": bvh.wide, "leaf_blocks": bvh.leaf_blocks}


def _from_arrays(z: dict, n_triangles: int) -> Bvh:
    """A cached Bvh, checked: the arrays' layouts and the triangle count must be this build's."""
    from .bvh_wide import BVH_LEAF_BLOCK_DTYPE, BVH_WIDE_NODE_DTYPE

    for key, dtype in (("nodes", BVH_NODE_DTYPE), ("triangles", BVH_TRIANGLE_DTYPE), ("wide", BVH_WIDE_NODE_DTYPE),
                       ("leaf_blocks", BVH_LEAF_BLOCK_DTYPE)):
        if z[key].dtype != dtype or z[key].ndim != 1 or len(z[key]) == 0:
            raise ValueError(f"array {key!r} has dtype {z[key].dtype} and shape {z[key].shape}")
    if int(z["n_triangles"]) != n_triangles:
        raise ValueError(f"{int(z['n_triangles'])} triangles, expected {n_triangles}")
    return Bvh(z["nodes"], z["triangles"], int(z["n_triangles"]), int(z["depth"]), float(z["sah_cost"]), z["wide"],
               z["leaf_blocks"], from_cache=True)


def _build(v: np.ndarray, f: np.ndarray) -> Bvh:
    m = len(f)
    tri = v[f]  # (m, 3, 3) float32
    if m == 0:
        nodes = np.zeros(1, BVH_NODE_DTYPE)
        nodes["lo"], nodes["hi"] = np.inf, -np.inf
        triangles = np.zeros(1, BVH_TRIANGLE_DTYPE)
        triangles["face"] = -1
        bvh = Bvh(nodes, triangles, 0, 0, 0.0, *empty_wide())
    else:
        v0, v1, v2 = tri[:, 0].T, tri[:, 1].T, tri[:, 2].T  # (3, m) each (min over axis 1 is slower)
        lo = np.minimum(np.minimum(v0, v1), v2)
        hi = np.maximum(np.maximum(v0, v1), v2)
        tree, levels, order = _build_tree(lo, hi)
        nodes = _flatten(tree, levels)
        triangles = np.zeros(m, BVH_TRIANGLE_DTYPE)
        triangles["v"] = tri[order].reshape(m, 9)
        triangles["face"] = order
        wide, blocks, _ = collapse_wide(tree, triangles)
        bvh = Bvh(nodes, triangles, m, int(tree["depth"].max()), _sah_cost(tree), wide, blocks)
    return bvh


# ---------------------------------------------------------------------------- cast

BVH_PROGRAM = (("bvh_wide.cl",), {"BVH_ANY_HIT": True})   # includes bvh.cl, with its any-hit packets


def bvh_program(ctx):
    from .device import build_program

    return build_program(*BVH_PROGRAM, ctx=ctx)


def _rays(origins, directions):
    o = np.asarray(origins, dtype=np.float32)  # straight to float32 (one rounding, as via float64)
    d = np.asarray(directions, dtype=np.float32)
    if o.shape[-1:] != (3,) or d.shape[-1:] != (3,):
        raise ValueError(f"intersect: origins and directions must be (n, 3), got {o.shape} and {d.shape}")
    o, d = np.broadcast_arrays(o.reshape(-1, 3), d.reshape(-1, 3))
    return np.ascontiguousarray(o, np.float32), np.ascontiguousarray(d, np.float32)


def intersect(bvh: Bvh, origins, directions, device=None, any_hit: bool = False, t_min: float = 0.0,
              t_max=np.inf, packet: bool = False) -> Hits:
    """Cast rays origins + t directions (t in units of |direction|) through the BVH.

    Closest hit by default. any_hit=True reports some hit with t_min < t < t_max (for
    shadow rays; its triangle need not be the closest). t_max: scalar or one per ray.
    Rays with a zero direction miss. Returns Hits (t inf / triangle -1 on a miss).

    Each ray is traced alone through the 8-wide tree (kernels/bvh_wide.cl) by default;
    packet=True traces PACKET_WIDTH (8) consecutive rays together in float8 lanes
    (bvh_closest_hit_packets / bvh_any_hit_packets of kernels/bvh.cl): the same answers
    (bit for bit t; the same triangle except exact ties in t), faster when consecutive
    rays are coherent (pupil samples of one pixel: 1.4-2x, benchmarks/README.md)."""
    import pyopencl as cl

    from .device import get_context, kernel

    if not t_min >= 0.0:  # the slab test widens far distances by a factor: they must not be negative
        raise ValueError(f"intersect: t_min must be >= 0, got {t_min}")
    o, d = _rays(origins, directions)
    n = len(o)
    tmax = np.ascontiguousarray(np.broadcast_to(np.asarray(t_max, np.float32), (n,)))
    out = np.zeros(n, BVH_HIT_DTYPE)
    if n and bvh.n_triangles:
        ctx, queue, _ = get_context(device)
        program = bvh_program(ctx)
        b_nodes, b_tris, b_wide, b_blocks = bvh.device_buffers(ctx)
        mf = cl.mem_flags
        b_o = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=o)
        b_d = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=d)
        b_t = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=tmax)
        b_h = cl.Buffer(ctx, mf.WRITE_ONLY, out.nbytes)
        if packet:
            name = "bvh_any_hit_packets" if any_hit else "bvh_closest_hit_packets"
            tree, items = (b_nodes, b_tris), -(-n // PACKET_WIDTH)
        else:
            name = "bvh_wide_any_hit_rays" if any_hit else "bvh_wide_closest_hit_rays"
            tree, items = (b_wide, b_blocks), n
        kernel(program, name)(queue, (items,), None, *tree, b_o, b_d, b_t, np.float32(t_min), np.int32(n), b_h)
        cl.enqueue_copy(queue, out, b_h)
        queue.finish()
    else:
        out["triangle"] = -1
        out["t"] = np.inf
    tri = out["triangle"].astype(np.int64)
    t = np.where(tri >= 0, out["t"].astype(np.float64), np.inf)
    bary = np.empty((n, 2))
    bary[:, 0], bary[:, 1] = out["u"], out["v"]
    bary[tri < 0] = 0.0
    return Hits(t, tri, bary)
