"""8-wide BVH with SIMD leaves, for single rays: the binary SAH tree collapsed.

A single (incoherent) ray gains little from the binary tree's float8 packets, whose lanes
are other rays; it gains from testing eight child boxes at once in one float8 slab test,
and a leaf's triangles at once in one vector watertight test (the layout of Embree's
BVH8 with Triangle4 leaves: Wald et al. 2008, "Getting rid of packets"; Dammertz et al.
2008, "Shallow bounding volume hierarchies for fast SIMD ray tracing of incoherent
rays"; Wald et al. 2014, "Embree", TOG 33(4)).

Collapse: each wide node's children are grown from its binary node by repeatedly opening
the child of largest surface area until there are WIDTH of them (the SAH-guided collapse);
binary subtrees of at most WIDE_LEAF_MAX triangles are not opened but become one leaf
(their triangles are contiguous in leaf order), tested LEAF_WIDTH at a time. Should the
greedy tree need a deeper traversal stack than the kernel has (possible only for trees
deep in the builder's median-split regime) the fixed collapse is used instead, which
takes the descendants three binary levels down: the wide tree is then at most
ceil(48 / 3) = 16 levels deep and its stack at most 7 * 16 + 1 entries.

Node, 256 bytes (kernels/bvh_wide.cl): bounds[6][8], rows lo x, y, z, hi x, y, z with one
column per child (a row is one float8 load), child[8]: >= 0 a wide node, < 0 a leaf
~(block << 4 | count), `count` triangles in leaf blocks block, block + 1, ...; empty slots
have the empty box (+inf, -inf), which no ray enters, and child ~0 (no triangles). Nodes
in breadth-first order, the root first.

Leaf block, 320 bytes: v[9][LEAF_WIDTH], row 3 i + c holds coordinate c of vertex i of
the block's triangles, one per column (the face's own vertex order, as BvhTriangle), and
face[LEAF_WIDTH], their indices in the caller's faces (-1 in unused columns).

Stack: the traversal pushes at most (children - 1) entries per node on its way down, so
it needs max over root-to-leaf paths of the sum of (children - 1), plus one; the
collapse computes that and checks it against BVH_WIDE_STACK_SIZE.
"""

from __future__ import annotations

import numpy as np

from .structs import register_struct

WIDTH = 8
LEAF_WIDTH = 8
WIDE_LEAF_MAX = 8                    # binary subtrees of at most this many triangles: one leaf
LEVELS_PER_NODE = 3                  # fixed collapse: 2 ** 3 = WIDTH binary descendants
BVH_WIDE_STACK_SIZE = 128            # >= 7 * 16 + 1, the fixed collapse's bound
LEAF_COUNT_BITS = 4                  # leaf ref ~(block << 4 | count): count <= 15
MAX_LEAF_BLOCK = 2 ** (31 - LEAF_COUNT_BITS)

BVH_WIDE_NODE_DTYPE = np.dtype([("bounds", np.float32, (6, WIDTH)), ("child", np.int32, (WIDTH,)),
                                ("pad", np.int32, (WIDTH,))])  # pad: 256 bytes, four cache lines
BVH_LEAF_BLOCK_DTYPE = np.dtype([("v", np.float32, (9, LEAF_WIDTH)), ("face", np.int32, (LEAF_WIDTH,))])
register_struct("BvhWideNode", BVH_WIDE_NODE_DTYPE, {"BVH_WIDE_STACK_SIZE": BVH_WIDE_STACK_SIZE,
                                                     "BVH_LEAF_COUNT_BITS": LEAF_COUNT_BITS})
register_struct("BvhLeafBlock", BVH_LEAF_BLOCK_DTYPE, {"BVH_LEAF_WIDTH": LEAF_WIDTH})


def leaf_ref(block, count):
    return ~((np.asarray(block, np.int64) << LEAF_COUNT_BITS) | count)


def empty_wide():
    """The wide tree of an empty mesh: a root without children, and one unused block."""
    nodes = np.zeros(1, BVH_WIDE_NODE_DTYPE)
    nodes["bounds"][:, :3] = np.inf
    nodes["bounds"][:, 3:] = -np.inf
    nodes["child"] = ~0
    blocks = np.zeros(1, BVH_LEAF_BLOCK_DTYPE)
    blocks["face"] = -1
    return nodes, blocks


def _children_fixed(frontier, expandable, left, right, area, count):
    """The descendants LEVELS_PER_NODE levels below each frontier node (or the leaves
    met earlier), empty slots (-1) last."""
    slots = frontier[:, None]
    for _ in range(LEVELS_PER_NODE):
        sid = np.maximum(slots, 0)
        split = (slots >= 0) & expandable[sid]
        slots = np.stack([np.where(split, left[sid], slots), np.where(split, right[sid], -1)], axis=2)
        slots = slots.reshape(len(frontier), -1)
    return np.take_along_axis(slots, np.argsort(slots < 0, axis=1, kind="stable"), axis=1)


def _children_greedy(frontier, expandable, left, right, area, count):
    """Each frontier node's children grown to WIDTH by repeatedly opening the child of
    largest surface area (Wald et al. 2008; the usual SAH-guided collapse), among equal
    areas the one with the most triangles (boxes of equal area: median splits of
    coincident triangles); empty slots last."""
    k = len(frontier)
    slots = np.full((k, WIDTH), -1, np.int64)
    slots[:, 0] = frontier
    rows = np.arange(k)
    for used in range(1, WIDTH):  # a row that stops growing has nothing left to open
        sid = np.maximum(slots, 0)
        open_ = (slots >= 0) & expandable[sid]
        score = np.where(open_, area[sid], -1.0)
        best = score.max(axis=1, keepdims=True)
        j = np.argmax(np.where(open_ & (score == best), count[sid], -1), axis=1)
        grow = best[:, 0] >= 0
        if not grow.any():
            break
        r, jj = rows[grow], j[grow]
        node = slots[r, jj]
        slots[r, jj] = left[node]
        slots[r, used] = right[node]
    return slots


def collapse_wide(tree, triangles, greedy: bool = True, leaf_max: int = WIDE_LEAF_MAX):
    """(wide nodes, leaf blocks, traversal stack needed) of the binary tree
    (retinacl.bvh._build_tree's per-node arrays) over `triangles` (BVH_TRIANGLE_DTYPE, in
    leaf order). Vectorised per wide level."""
    if not 1 <= leaf_max < 2 ** LEAF_COUNT_BITS:
        raise ValueError(f"collapse_wide: leaf_max must be in [1, {2 ** LEAF_COUNT_BITS - 1}], got {leaf_max}")
    inner = tree["left"] >= 0
    leaf = ~inner
    if int(tree["count"][leaf].max()) >= 2 ** LEAF_COUNT_BITS:
        raise ValueError(f"collapse_wide: binary leaves hold more than {2 ** LEAF_COUNT_BITS - 1} triangles")
    expandable = inner & (tree["count"] > leaf_max)
    for children in ([_children_greedy] if greedy else []) + [_children_fixed]:
        levels = _wide_levels(tree, expandable, children)
        nodes, blocks, stack = _wide_arrays(tree, expandable, levels, triangles)
        if stack <= BVH_WIDE_STACK_SIZE:
            return nodes, blocks, stack
    raise ValueError(f"collapse_wide: traversal needs a stack of {stack} > BVH_WIDE_STACK_SIZE "
                     f"{BVH_WIDE_STACK_SIZE} (binary tree deeper than its depth limit?)")


def _wide_levels(tree, expandable, children):
    """Per wide level, the (k, WIDTH) binary node ids of its nodes' children (-1 empty)."""
    area = _half_area(tree["lo"], tree["hi"])
    levels = []
    frontier = np.array([0], np.int64)
    while len(frontier):
        slots = children(frontier, expandable, tree["left"], tree["right"], area, tree["count"])
        levels.append(slots)
        frontier = slots[(slots >= 0) & expandable[np.maximum(slots, 0)]]  # row-major: next level's order
    return levels


def _leaf_blocks(triangles, start, count):
    """Blocks of LEAF_WIDTH triangles for leaves (start, count), which partition the
    leaf-order triangle array: each leaf in ceil(count / LEAF_WIDTH) consecutive blocks,
    the blocks in triangle order. Returns the blocks and each leaf's first block."""
    n_blocks = -(-count // LEAF_WIDTH)
    total = int(n_blocks.sum())
    if total >= MAX_LEAF_BLOCK:
        raise ValueError(f"collapse_wide: {total} leaf blocks exceed the leaf encoding's {MAX_LEAF_BLOCK}")
    rank = np.argsort(start, kind="stable")
    first_sorted = np.cumsum(n_blocks[rank]) - n_blocks[rank]
    first = np.empty_like(first_sorted)
    first[rank] = first_sorted
    leaf_of = np.repeat(np.arange(len(rank)), count[rank])      # per triangle, its leaf (sorted)
    j = np.arange(len(leaf_of)) - start[rank][leaf_of]            # its place in the leaf
    block = first_sorted[leaf_of] + j // LEAF_WIDTH
    lane = j % LEAF_WIDTH
    blocks = np.zeros(max(total, 1), BVH_LEAF_BLOCK_DTYPE)
    blocks["face"] = -1
    blocks["v"][block, :, lane] = triangles["v"][:len(leaf_of)]
    blocks["face"][block, lane] = triangles["face"][:len(leaf_of)]
    return blocks, first


def _wide_arrays(tree, expandable, levels, triangles):
    n = sum(len(s) for s in levels)
    nodes = np.zeros(n, BVH_WIDE_NODE_DTYPE)
    first = np.cumsum([0] + [len(s) for s in levels])
    all_slots = np.concatenate(levels)
    sid = np.maximum(all_slots, 0)
    is_leaf = (all_slots >= 0) & ~expandable[sid]
    blocks, leaf_block = _leaf_blocks(triangles, tree["start"][sid[is_leaf]], tree["count"][sid[is_leaf]])
    refs = np.full(all_slots.shape, ~0, np.int64)
    refs[is_leaf] = leaf_ref(leaf_block, tree["count"][sid[is_leaf]])
    need = [None] * len(levels)   # per wide node: stack entries its subtree's traversal adds
    for lvl in range(len(levels) - 1, -1, -1):
        s = levels[lvl]
        valid = s >= 0
        sid = np.maximum(s, 0)
        is_inner = valid & expandable[sid]
        rows = nodes[first[lvl]:first[lvl + 1]]
        rows["bounds"][:, :3] = np.where(valid[..., None], tree["lo"][sid], np.inf).transpose(0, 2, 1)
        rows["bounds"][:, 3:] = np.where(valid[..., None], tree["hi"][sid], -np.inf).transpose(0, 2, 1)
        child = refs[first[lvl]:first[lvl + 1]]
        child_need = np.zeros(s.shape, np.int64)
        if is_inner.any():
            child[is_inner] = first[lvl + 1] + np.arange(int(is_inner.sum()))
            child_need[is_inner] = need[lvl + 1]
        rows["child"] = child
        need[lvl] = (valid.sum(axis=1) - 1) + child_need.max(axis=1)
    return nodes, blocks, int(need[0][0]) + 1


def _half_area(lo, hi):
    e = np.maximum(hi.astype(np.float64) - lo, 0.0)
    return e[:, 0] * e[:, 1] + e[:, 1] * e[:, 2] + e[:, 2] * e[:, 0]
