"""8-wide BVH (retinacl/bvh_wide.py, kernels/bvh_wide.cl): the collapse's structure, its
stack bound, its fallback, and the leaf block's vector triangle test against the scalar
one. (Its hits against float64 brute force are in test_bvh.py: intersect() without
packet=True runs this traversal.)"""

from pathlib import Path

import numpy as np
import pytest
import trimesh

from retinacl import bvh as bvh_mod
from retinacl import bvh_wide
from retinacl.bvh import BVH_MAX_LEAF, BVH_TRIANGLE_DTYPE, build_bvh, intersect
from retinacl.bvh_wide import LEAF_WIDTH, WIDE_LEAF_MAX, collapse_wide
from retinacl.triangle import closest_hit_brute_force

CL_DIR = str(Path(__file__).parent / "cl")


def chain_mesh(m=3000):
    """Triangles at exponentially growing distances: a SAH chain, the deepest binary tree."""
    x = 1.02 ** np.arange(m)
    z = np.zeros(m)
    tri = np.stack([np.stack([x, z, z], 1), np.stack([x, z + 1, z], 1), np.stack([x, z, z + 1], 1)], 1)
    return tri.reshape(-1, 3), np.arange(3 * m).reshape(m, 3)


def same_centroid_mesh(m=3000):
    tri = np.broadcast_to(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float), (m, 3, 3))
    return tri.reshape(-1, 3), np.arange(3 * m).reshape(m, 3)


def meshes():
    ico, torus = trimesh.creation.icosphere(4), trimesh.creation.torus(1.0, 0.4)
    return {"icosphere": (ico.vertices, ico.faces), "torus": (torus.vertices, torus.faces),
            "chain": chain_mesh(), "same_centroid": same_centroid_mesh(),
            "one_triangle": (np.array([[0, 0, 1], [1, 0, 1], [0, 1, 1.0]]), np.array([[0, 1, 2]]))}


def binary_tree(vertices, faces):
    """retinacl.bvh's binary tree and leaf-order triangles, as build_bvh makes them."""
    tri = np.asarray(vertices, np.float32)[faces]
    tree, _, order = bvh_mod._build_tree(tri.min(1).T.copy(), tri.max(1).T.copy())
    triangles = np.zeros(len(faces), BVH_TRIANGLE_DTYPE)
    triangles["v"] = tri[order].reshape(-1, 9)
    triangles["face"] = order
    return tree, triangles


def walk(nodes, blocks, vertices, faces):
    """Visit the wide tree from the root as the any-hit traversal does when every box is
    hit (push every child, pop one); check each slot's box bounds what is below it.
    Returns (times each node was reached, faces found in leaves, the stack's peak in
    this order)."""
    v32 = np.asarray(vertices, np.float32)
    reached = np.zeros(len(nodes), int)
    found = []
    stack, peak = [(0, None)], 1
    while stack:
        ref, box = stack.pop()
        if ref >= 0:
            reached[ref] += 1
            b = nodes[ref]["bounds"]
            valid = np.isfinite(b[0])
            assert np.all(valid[:valid.sum()]) and not valid[valid.sum():].any()  # empty slots last
            assert np.all(np.isinf(b[:, ~valid])) and np.all(nodes[ref]["child"][~valid] == ~0)
            if box is not None:  # the children's boxes lie in the box of the slot that led here
                assert np.all(b[:3, valid].min(1) >= box[0]) and np.all(b[3:, valid].max(1) <= box[1])
            for k in np.flatnonzero(valid):
                stack.append((int(nodes[ref]["child"][k]), (b[:3, k], b[3:, k])))
            peak = max(peak, len(stack))
        else:
            first, count = (~ref) >> 4, (~ref) & 15
            assert 1 <= count <= max(WIDE_LEAF_MAX, BVH_MAX_LEAF)
            blk = blocks[first:first + -(-count // LEAF_WIDTH)]
            face = blk["face"].ravel()
            assert np.all(face[:count] >= 0) and np.all(face[count:] == -1)
            tv = blk["v"].transpose(0, 2, 1).reshape(-1, 9)[:count]  # (count, 9) as BvhTriangle.v
            np.testing.assert_array_equal(tv.reshape(-1, 3, 3), v32[np.asarray(faces)[face[:count]]])
            assert np.all(tv.reshape(-1, 3, 3).min(1) >= box[0]) and np.all(tv.reshape(-1, 3, 3).max(1) <= box[1])
            found.append(face[:count])
    return reached, np.concatenate(found) if found else np.zeros(0, int), peak


def worst_stack(nodes, ref=0):
    """Peak stack entries of a traversal that hits every box and visits the children in
    the worst order: a node pushes its c children (c entries), and each child's subtree
    may be visited while the other c - 1 wait."""
    if ref < 0:
        return 0
    children = nodes[ref]["child"][np.isfinite(nodes[ref]["bounds"][0])]
    c = len(children)
    return max(c, c - 1 + max(worst_stack(nodes, int(k)) for k in children)) if c else 0


@pytest.mark.parametrize("name", ["icosphere", "torus", "chain", "same_centroid", "one_triangle"])
def test_wide_tree_structure(name):
    vertices, faces = meshes()[name]
    b = build_bvh(vertices, faces, cache=False)
    reached, found, peak = walk(b.wide, b.leaf_blocks, vertices, faces)
    assert np.all(reached == 1), "every wide node is reached exactly once (a tree)"
    np.testing.assert_array_equal(np.sort(found), np.arange(len(faces)))  # every face, once
    tree, triangles = binary_tree(vertices, faces)
    _, _, stack = collapse_wide(tree, triangles)
    assert peak <= worst_stack(b.wide) == stack <= bvh_wide.BVH_WIDE_STACK_SIZE
    # a wide node stands for up to 7 binary inner nodes (more with the small subtrees
    # that became leaves)
    assert len(b.wide) <= max(1, (b.nodes["count"] < 0).sum() / 4)


def test_greedy_collapse_falls_back_to_fixed_when_its_stack_is_too_deep():
    """The SAH chain's greedy collapse needs more stack than the kernel has; the builder
    then uses the fixed three-level collapse, whose stack stays within 7 * 16 + 1, and
    the traversal still finds the brute-force hits."""
    vertices, faces = chain_mesh()
    tree, triangles = binary_tree(vertices, faces)
    expandable = (tree["left"] >= 0) & (tree["count"] > WIDE_LEAF_MAX)
    greedy = bvh_wide._wide_arrays(tree, expandable, bvh_wide._wide_levels(tree, expandable,
                                                                            bvh_wide._children_greedy), triangles)
    assert greedy[2] > bvh_wide.BVH_WIDE_STACK_SIZE
    nodes, blocks, stack = collapse_wide(tree, triangles)
    fixed = collapse_wide(tree, triangles, greedy=False)
    np.testing.assert_array_equal(nodes, fixed[0])
    np.testing.assert_array_equal(blocks, fixed[1])
    assert stack <= 7 * 16 + 1
    rng = np.random.default_rng(3)
    o = np.stack([rng.uniform(1, 400, 4000), rng.uniform(0.05, 0.5, 4000), np.full(4000, 0.1)], 1)
    d = np.stack([np.where(rng.uniform(size=4000) < 0.5, -1.0, 1.0), *rng.normal(scale=0.05, size=(2, 4000))], 1)
    b = build_bvh(vertices, faces, cache=False)
    hits = intersect(b, o, d)
    np.testing.assert_array_equal(hits.t, intersect(b, o, d, packet=True).t)  # the binary tree's answer
    v32 = np.asarray(vertices, np.float32).astype(np.float64)
    t_ref, tri_ref, _ = closest_hit_brute_force(v32, faces, np.float32(o).astype(float), np.float32(d).astype(float))
    # (beyond x ~ 1e15 the chain's float32 boxes and rays are too coarse for either tree)
    near = t_ref < 1e3
    assert near.mean() > 0.5
    assert np.mean(hits.triangle[near] == tri_ref[near]) > 0.999
    same = near & (hits.triangle == tri_ref)
    np.testing.assert_allclose(hits.t[same], t_ref[same], rtol=1e-5)


@pytest.mark.parametrize("leaf_max", [1, 15])
def test_leaves_of_one_and_of_two_blocks(cl_context, rng, leaf_max):
    """Leaves of up to 15 triangles span two blocks (the builder's 8 fit one): the kernel
    walks them block by block; one-triangle leaves make the deepest wide tree. Same t as
    the binary tree's packets, bit for bit, and the same occlusion."""
    mesh = trimesh.creation.icosphere(4)
    b = build_bvh(mesh.vertices, mesh.faces, cache=False)
    tree, triangles = binary_tree(mesh.vertices, mesh.faces)
    b.wide, b.leaf_blocks, _ = collapse_wide(tree, triangles, leaf_max=leaf_max)
    b._device.clear()
    counts = (~b.wide["child"][b.wide["child"] < 0]) & 15
    binary_max = tree["count"][tree["left"] < 0].max()  # SAH leaves are not split further
    assert counts.max() == (binary_max if leaf_max == 1 else 15) and (leaf_max == 1 or binary_max <= LEAF_WIDTH)
    o = rng.uniform(-0.6, 0.6, (40_000, 3))
    d = rng.normal(size=(40_000, 3))
    np.testing.assert_array_equal(intersect(b, o, d).t, intersect(b, o, d, packet=True).t)
    t_max = rng.uniform(0.0, 1.5, len(o))
    occluded = intersect(b, o, d, any_hit=True, t_max=t_max).hit
    np.testing.assert_array_equal(occluded, intersect(b, o, d, any_hit=True, t_max=t_max, packet=True).hit)
    assert 0.2 < occluded.mean() < 0.9


def test_stack_budget_too_small_is_an_error(monkeypatch):
    tree, triangles = binary_tree(*meshes()["icosphere"])
    monkeypatch.setattr(bvh_wide, "BVH_WIDE_STACK_SIZE", 3)
    with pytest.raises(ValueError, match=r"stack of \d+ > BVH_WIDE_STACK_SIZE 3"):
        collapse_wide(tree, triangles)
    with pytest.raises(ValueError, match=r"leaf_max must be in \[1, 15\], got 16"):
        collapse_wide(tree, triangles, leaf_max=16)


def test_empty_mesh_wide_tree():
    b = build_bvh(np.zeros((0, 3)), np.zeros((0, 3), int))
    assert len(b.wide) == 1 and np.all(np.isinf(b.wide["bounds"])) and np.all(b.wide["child"] == ~0)


def test_leaf_block_test_equals_scalar_triangle_test(cl_context, rng):
    """intersect_block_watertight: the nearest of a block's first `count` triangles, bit
    for bit the t and barycentrics of the scalar test, and the lowest lane among equal t
    (the scalar loop keeps the first). Random rays and triangles, rays aimed at an edge or
    vertex of one, coincident triangles (exact ties) and degenerate ones."""
    import pyopencl as cl

    from retinacl.device import build_program, kernel

    n = 40_000
    tri = rng.uniform(-1, 1, (n, LEAF_WIDTH, 3, 3)).astype(np.float32)
    tri[: n // 8, 1] = tri[: n // 8, 0]                       # exact duplicates: ties
    tri[n // 8: n // 4, :, 2] = tri[n // 8: n // 4, :, 1]     # degenerate (two equal vertices)
    count = rng.integers(1, LEAF_WIDTH + 1, n).astype(np.int32)
    o = rng.uniform(-2, 2, (n, 3)).astype(np.float32)
    w = rng.dirichlet([1, 1, 1], n).astype(np.float32)
    k = n // 2
    w[k: k + n // 8] = [0.5, 0.5, 0.0]                        # through an edge of triangle 0
    w[k + n // 8: k + n // 4] = [1.0, 0.0, 0.0]               # through its vertex 0
    target = np.einsum("ij,ijk->ik", w, tri[:, 0])
    d = (target - o).astype(np.float32)
    d[3 * n // 4:] = rng.normal(size=(n - 3 * n // 4, 3))      # and some not aimed at all
    blocks = np.zeros(n, bvh_wide.BVH_LEAF_BLOCK_DTYPE)
    blocks["v"] = tri.reshape(n, LEAF_WIDTH, 9).transpose(0, 2, 1)
    blocks["face"] = np.arange(LEAF_WIDTH)
    ctx, queue, _ = cl_context
    prg = build_program(["bvh_test_kernels.cl"], ctx=ctx, extra_include=[CL_DIR])
    mf = cl.mem_flags
    bufs = [cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(x))
            for x in (blocks, tri.reshape(-1), count, o, d)]
    lanes = np.zeros((n, 2), np.int32)
    res = np.zeros((n, 2, 3), np.float32)
    bl, br = cl.Buffer(ctx, mf.WRITE_ONLY, lanes.nbytes), cl.Buffer(ctx, mf.WRITE_ONLY, res.nbytes)
    for t_min, t_max in ((0.3, 1.0), (0.0, np.inf)):  # a window that cuts hits off, and the whole ray
        kernel(prg, "test_leaf_block")(queue, (n,), None, *bufs, np.float32(t_min), np.float32(t_max), bl, br)
        cl.enqueue_copy(queue, lanes, bl)
        cl.enqueue_copy(queue, res, br)
        queue.finish()
        np.testing.assert_array_equal(lanes[:, 0], lanes[:, 1])
        np.testing.assert_array_equal(res[:, 0], res[:, 1])
        hit = lanes[:, 0] >= 0
        assert np.all((res[hit, 0, 0] > t_min) & (res[hit, 0, 0] < t_max))
    assert np.all(lanes[:, 0] < count)
    hit = lanes[:, 0] >= 0
    assert 0.5 < hit.mean() < 0.95
    assert 0.3 < hit[k: k + n // 4].mean() < 1.0  # rays at an edge or vertex (rounded: either side)
    tie = hit[: n // 8] & (count[: n // 8] >= 2)
    assert tie.sum() > 1000 and np.all(lanes[: n // 8][tie, 0] != 1)  # the duplicate never wins
