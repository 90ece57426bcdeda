"""SAH BVH (retinacl/bvh.py) and its traversal (kernels/bvh.cl) vs brute force.

Closest hits must be the brute-force float64 ones (same triangle, t within 1e-5
relative) except where two triangles tie within float32 rounding; rays from inside a
closed mesh must always hit it, including rays aimed exactly at its vertices and edges
(watertight test, Woop et al. 2013, and the robust slab test, Ize 2013).
"""

from pathlib import Path

import numpy as np
import pytest
import trimesh

from retinacl import bvh as bvh_mod
from retinacl.bvh import BVH_MEDIAN_DEPTH, BVH_STACK_SIZE, build_bvh, intersect
from retinacl.triangle import _shear_frame, closest_hit_brute_force, intersect_triangles, offset_ray_origin

N_RAYS = 100_000


@pytest.fixture(autouse=True)
def cache_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("RETINACL_CACHE_DIR", str(tmp_path))
    return tmp_path


def soup(rng, m=100):
    centers = rng.uniform(-1, 1, (m, 1, 3))
    tri = centers + rng.normal(scale=0.25, size=(m, 3, 3))
    return tri.reshape(-1, 3), np.arange(3 * m).reshape(m, 3)


def random_rays(rng, n, lo=-1.5, hi=1.5):
    return rng.uniform(lo, hi, (n, 3)), rng.normal(size=(n, 3))


def check_against_brute_force(vertices, faces, o, d, hits):
    """Same triangle and t (1e-5 relative) as the float64 brute force, except ties: where
    the two differ, the BVH's triangle must be hit (in float64) at the same t."""
    v32 = np.asarray(vertices, np.float32).astype(np.float64)
    o32, d32 = (np.asarray(x, np.float32).astype(np.float64) for x in (o, d))
    t_ref, tri_ref, _ = closest_hit_brute_force(v32, faces, o32, d32)
    differ = hits.triangle != tri_ref
    # a ray the BVH misses while the reference hits (or the reverse) may only graze an edge
    miss_mismatch = (hits.triangle >= 0) != (tri_ref >= 0)
    assert miss_mismatch.mean() < 1e-4, np.flatnonzero(miss_mismatch)[:10]
    tie = differ & ~miss_mismatch
    if tie.any():
        f = np.asarray(faces)[hits.triangle[tie]]
        t_alt, _, _, hit_alt = intersect_triangles(o32[tie], d32[tie], v32[f[:, 0]], v32[f[:, 1]], v32[f[:, 2]])
        # in float64 the BVH's triangle is hit at the reference t, or just missed (at its edge)
        assert np.all(~hit_alt | (np.abs(t_alt - t_ref[tie]) <= 1e-5 * t_ref[tie]))
        assert np.all(np.abs(hits.t[tie] - t_ref[tie]) <= 1e-5 * t_ref[tie]), "different triangle, different t"
    assert tie.mean() < 1e-3
    same = ~differ & (tri_ref >= 0)
    # relative to t, or to 1% of the scene's reach for origins almost on the surface
    # (there the error is that of the float32 coordinates, not of t)
    reach = np.abs(o32[same]).max(1) + np.abs(v32).max()
    t_floor = 1e-2 * reach / np.linalg.norm(d32[same], axis=1)
    rel = np.abs(hits.t[same] - t_ref[same]) / np.maximum(t_ref[same], t_floor)
    # 1e-5 where the ray meets the triangle at more than 6 degrees; t's condition number
    # grows like 1 / cos for grazing rays, and so does the float32 error
    f = np.asarray(faces)[tri_ref[same]]
    nrm = np.cross(v32[f[:, 1]] - v32[f[:, 0]], v32[f[:, 2]] - v32[f[:, 0]])
    cos = np.abs((nrm * d32[same]).sum(1)) / (np.linalg.norm(nrm, axis=1) * np.linalg.norm(d32[same], axis=1))
    assert rel[cos > 0.1].max() < 1e-5, rel[cos > 0.1].max()
    assert (rel * cos).max() < 64 * np.finfo(np.float32).eps, (rel * cos).max()
    return t_ref, tri_ref


def test_soup_matches_brute_force(cl_context, rng):
    vertices, faces = soup(rng)
    b = build_bvh(vertices, faces)
    o, d = random_rays(rng, N_RAYS)
    hits = intersect(b, o, d)
    _, tri_ref = check_against_brute_force(vertices, faces, o, d, hits)
    assert 0.2 < (tri_ref >= 0).mean() < 0.9  # the test sees both hits and misses


@pytest.mark.parametrize("name", ["torus", "box"])
def test_mesh_matches_brute_force(cl_context, rng, name):
    if name == "torus":
        mesh = trimesh.creation.torus(major_radius=1.0, minor_radius=0.35, major_sections=16, minor_sections=8)
    else:
        mesh = trimesh.creation.box(extents=(2.0, 1.0, 0.5))
    b = build_bvh(mesh.vertices, mesh.faces)
    o, d = random_rays(rng, N_RAYS)
    hits = intersect(b, o, d)
    check_against_brute_force(mesh.vertices, mesh.faces, o, d, hits)
    # barycentrics reproduce the hit point o + t d
    h = hits.hit
    f = mesh.faces[hits.triangle[h]]
    v = mesh.vertices
    p = ((1 - hits.barycentric[h].sum(1))[:, None] * v[f[:, 0]] + hits.barycentric[h, :1] * v[f[:, 1]]
         + hits.barycentric[h, 1:] * v[f[:, 2]])
    np.testing.assert_allclose(p, o[h] + hits.t[h, None] * d[h], atol=1e-5)


@pytest.mark.parametrize("packet", [False, True])
@pytest.mark.parametrize("name", ["icosphere", "box", "torus_inside"])
def test_rays_from_inside_closed_mesh_never_leak(cl_context, rng, name, packet):
    """Rays from interior points aimed exactly at every vertex and at points of every edge."""
    if name == "icosphere":
        mesh = trimesh.creation.icosphere(3)
        inside = rng.uniform(-0.5, 0.5, (64, 3))
    elif name == "box":
        mesh = trimesh.creation.box(extents=(2.0, 2.0, 2.0))
        inside = np.vstack([np.zeros(3), rng.uniform(-0.9, 0.9, (63, 3))])  # centre: axis-aligned rays
    else:
        mesh = trimesh.creation.torus(major_radius=1.0, minor_radius=0.4, major_sections=24, minor_sections=12)
        ang = rng.uniform(0, 2 * np.pi, 64)
        inside = np.stack([np.cos(ang), np.sin(ang), np.zeros(64)], 1)  # on the core circle
    v = np.asarray(mesh.vertices, np.float32).astype(np.float64)
    edges = v[mesh.edges_unique]
    s = rng.uniform(0, 1, (len(edges), 1))
    targets = np.vstack([v, 0.5 * (edges[:, 0] + edges[:, 1]), edges[:, 0] + s * (edges[:, 1] - edges[:, 0])])
    o = np.repeat(inside, len(targets), 0)
    d = np.tile(targets, (len(inside), 1)) - o
    if name == "torus_inside":  # from the core circle, keep the rays that stay in its tube
        keep = np.linalg.norm(d, axis=1) < 0.4 * 1.2
        o, d = o[keep], d[keep]
    # (packets: consecutive rays share their origin and aim at neighbouring targets)
    b = build_bvh(mesh.vertices, mesh.faces)
    hits = intersect(b, o, d, packet=packet)
    if packet:  # every ray is aimed at a shared vertex or edge, where triangles tie exactly and
        # the two trees' visiting orders pick different ones (each tie is checked to be one)
        assert check_packet_equals_scalar(mesh.vertices, mesh.faces, o, d, hits, intersect(b, o, d)) < 0.1 * len(o)
    assert len(o) > 2_000
    assert hits.hit.all(), f"{(~hits.hit).sum()} of {len(o)} rays leaked"
    # they reach the surface about where they were aimed (t ~ 1), never pass it
    assert np.all(hits.t < 1 + 1e-4)
    if name != "torus_inside":  # convex: the first hit is the aimed point itself
        np.testing.assert_allclose(hits.t, 1.0, atol=1e-4)


@pytest.mark.parametrize("name", ["icosphere", "box", "torus"])
def test_closest_t_is_the_float32_minimum_bit_for_bit(cl_context, rng, name):
    """Both traversals return, bit for bit, the smallest t the watertight test gives over
    all triangles (the float32 twin run on every triangle), even for rays aimed exactly at
    vertices and edges, where neighbouring triangles are hit ulps apart: box pruning has a
    few ulps of slack (BVH_ROBUST_FAR on the best t), so a box whose rounded entry distance
    lies just past the best t is still opened."""
    mesh = {"icosphere": trimesh.creation.icosphere(3), "box": trimesh.creation.box(extents=(2.0, 2.0, 2.0)),
            "torus": trimesh.creation.torus(1.0, 0.4)}[name]
    v = np.asarray(mesh.vertices, np.float32).astype(np.float64)
    e = v[mesh.edges_unique]
    targets = np.vstack([v, e.mean(1), e[:, 0] + rng.uniform(0, 1, (len(e), 1)) * (e[:, 1] - e[:, 0])])
    k = max(2, 40_000 // len(targets))
    o = np.repeat(rng.uniform(-0.9, 0.9, (k, 3)) * (2.0 if name == "torus" else 1.0), len(targets), 0)
    d = np.tile(targets, (k, 1)) - o
    o32, d32 = np.float32(o), np.float32(d)
    t_ref, _, _ = closest_hit_brute_force(mesh.vertices, mesh.faces, o32, d32, dtype=np.float32)
    b = build_bvh(mesh.vertices, mesh.faces)
    for packet in (False, True):
        np.testing.assert_array_equal(intersect(b, o32, d32, packet=packet).t, t_ref)
    assert np.isfinite(t_ref).mean() > 0.5


@pytest.mark.parametrize("packet", [False, True])
def test_rays_in_the_plane_of_box_faces(cl_context, packet):
    """Axis-aligned rays lying in a face plane of a box (the slab test sees 0 * inf) hit
    the perpendicular faces at their shared edges, and never the coplanar face."""
    mesh = trimesh.creation.box(extents=(2.0, 2.0, 2.0))
    b = build_bvh(mesh.vertices, mesh.faces)
    u = np.linspace(-1, 1, 41)
    o, d = [], []
    for axis in range(3):  # rays along axis, lying in the plane x_k = +-1 of another axis k
        for k in range(3):
            if k == axis:
                continue
            for side in (-1.0, 1.0):
                for sign in (-1.0, 1.0):
                    for w in u:
                        p = np.zeros(3)
                        p[k] = side
                        p[3 - axis - k] = w
                        p[axis] = -0.5 * sign
                        o.append(p)
                        dd = np.zeros(3)
                        dd[axis] = sign
                        d.append(dd)
    o, d = np.array(o), np.array(d)
    hits = intersect(b, o, d, packet=packet)
    assert hits.hit.all(), f"{(~hits.hit).sum()} of {len(o)} in-plane rays leaked"
    np.testing.assert_allclose(hits.t, 1.5, atol=1e-6)
    nrm = mesh.face_normals[hits.triangle]
    assert np.all(np.abs((nrm * d).sum(1)) > 0.99)  # the face across the ray, not the coplanar one


def test_spawned_rays_do_not_self_intersect(cl_context, rng):
    """Ray origins on the surface (from barycentrics) moved by offset_ray_origin: leaving
    a closed convex mesh they miss it; entering it they hit another triangle, farther on."""
    mesh = trimesh.creation.icosphere(4, radius=0.7)
    b = build_bvh(mesh.vertices, mesh.faces)
    v = np.asarray(mesh.vertices, np.float32)
    n = 50_000
    face = rng.integers(0, len(mesh.faces), n)
    w = rng.dirichlet([1, 1, 1], n).astype(np.float32)
    f = mesh.faces[face]
    p = w[:, :1] * v[f[:, 0]] + w[:, 1:2] * v[f[:, 1]] + w[:, 2:] * v[f[:, 2]]
    nrm = mesh.face_normals[face].astype(np.float32)
    d = rng.normal(size=(n, 3))
    out = np.einsum("ij,ij->i", d, nrm) > 0
    side = np.where(out, 1.0, -1.0)[:, None].astype(np.float32)
    o = offset_ray_origin(p, nrm * side)
    hits = intersect(b, o, d)
    assert not hits.hit[out].any(), f"{hits.hit[out].sum()} outgoing rays hit their own surface"
    inward = ~out
    assert hits.hit[inward].all()
    assert np.all(hits.triangle[inward] != face[inward])
    assert hits.t[inward].min() > 1e-4
    # without the offset, rays from p itself do hit their own surface (the test can fail)
    assert intersect(b, p, d).hit[out].sum() > 100


def test_empty_scene(cl_context, rng):
    b = build_bvh(np.zeros((0, 3)), np.zeros((0, 3), int))
    o, d = random_rays(rng, 1000)
    for any_hit in (False, True):
        hits = intersect(b, o, d, any_hit=any_hit)
        assert not hits.hit.any() and np.all(np.isinf(hits.t)) and np.all(hits.triangle == -1)
    # the kernel itself also copes with the empty root (for the renderer's direct calls)
    import pyopencl as cl

    from retinacl.device import kernel

    ctx, queue, _ = cl_context
    _, _, wide, blocks = b.device_buffers(ctx)
    mf = cl.mem_flags
    bufs = [cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(x, np.float32))
            for x in (o, d, np.full(len(o), np.inf))]
    for name in ("bvh_wide_closest_hit_rays", "bvh_wide_any_hit_rays"):
        out = np.ones(len(o), bvh_mod.BVH_HIT_DTYPE)
        bo = cl.Buffer(ctx, mf.WRITE_ONLY, out.nbytes)
        kernel(bvh_mod.bvh_program(ctx), name)(queue, (len(o),), None, wide, blocks, *bufs, np.float32(0),
                                               np.int32(len(o)), bo)
        cl.enqueue_copy(queue, out, bo)
        queue.finish()
        assert np.all(out["triangle"] == -1) and np.all(np.isinf(out["t"]))


@pytest.mark.parametrize("packet", [False, True])
def test_non_finite_rays_miss(cl_context, rng, packet):
    """A NaN or infinite coordinate in a ray's origin or direction is a miss (closest and
    any hit), and does not disturb the finite rays beside it (same packet)."""
    mesh = trimesh.creation.icosphere(3)
    b = build_bvh(mesh.vertices, mesh.faces)
    o, d = random_rays(rng, 8000, -0.5, 0.5)
    bad = np.zeros(len(o), bool)
    bad[::3] = True
    o_bad, d_bad = o.copy(), d.copy()
    k = np.flatnonzero(bad)
    for j, value in enumerate((np.nan, np.inf, -np.inf)):
        sel = k[j::3]
        (o_bad if j % 2 else d_bad)[sel, rng.integers(0, 3, len(sel))] = value
    for any_hit in (False, True):
        ref = intersect(b, o, d, any_hit=any_hit, t_max=10.0)
        hits = intersect(b, o_bad, d_bad, any_hit=any_hit, t_max=10.0, packet=packet)
        assert not hits.hit[bad].any() and np.all(np.isinf(hits.t[bad]))
        np.testing.assert_array_equal(hits.t[~bad], ref.t[~bad])
        assert ref.hit[~bad].all()  # from inside the sphere every finite ray hits


def test_one_triangle_scene(cl_context, rng):
    vertices = np.array([[0, 0, 1], [1, 0, 1], [0, 1, 1]], float)
    b = build_bvh(vertices, [[0, 1, 2]])
    assert len(b.nodes) == 1 and b.nodes[0]["count"] == 1
    o, d = random_rays(rng, 20_000, -0.5, 0.5)
    d[:, 2] = np.abs(d[:, 2])
    hits = intersect(b, o, d)
    check_against_brute_force(vertices, [[0, 1, 2]], o, d, hits)
    assert 0.05 < hits.hit.mean() < 0.95
    h = intersect(b, [[0.2, 0.3, 0]], [[0, 0, 1]])
    assert h.triangle[0] == 0
    np.testing.assert_allclose(h.t, [1.0])
    np.testing.assert_allclose(h.barycentric, [[0.2, 0.3]], atol=1e-7)
    assert h["t"][0] == h.t[0]  # dict-style access


def test_any_hit_is_occlusion_before_t_max(cl_context, rng):
    vertices, faces = soup(rng, 200)
    b = build_bvh(vertices, faces)
    o, d = random_rays(rng, 50_000)
    closest = intersect(b, o, d)
    t_max = rng.uniform(0, 3, len(o))
    occ = intersect(b, o, d, any_hit=True, t_max=t_max)
    # not compared where the closest hit is within float32 rounding of t_max
    clear = np.abs(closest.t - t_max) > 1e-5 * np.maximum(t_max, 1)
    np.testing.assert_array_equal(occ.hit[clear], (closest.t < t_max)[clear])
    assert np.all(occ.t[occ.hit] < t_max[occ.hit]) and np.all(occ.t[occ.hit] >= closest.t[occ.hit] * (1 - 1e-6))


def _check_structure(b, m):
    nodes = b.nodes
    leaves = nodes["count"] >= 0
    # every triangle in exactly one leaf; leaf ranges tile the triangle array
    assert sorted(b.triangles["face"][:m].tolist()) == list(range(m))
    assert nodes["count"][leaves].sum() == m
    inner = np.flatnonzero(~leaves)
    left, right = inner + 1, nodes["offset"][inner]
    for child in (left, right):  # children inside their parent
        assert np.all(nodes["lo"][child] >= nodes["lo"][inner]) and np.all(nodes["hi"][child] <= nodes["hi"][inner])
    # triangles inside their leaf's box
    leaf_of = np.repeat(np.flatnonzero(leaves), nodes["count"][leaves])
    order = np.argsort(nodes["offset"][leaves], kind="stable")
    leaf_of = np.repeat(np.flatnonzero(leaves)[order], nodes["count"][leaves][order])
    tv = b.triangles["v"][:m].reshape(m, 3, 3)
    assert np.all(tv.min(1) >= nodes["lo"][leaf_of]) and np.all(tv.max(1) <= nodes["hi"][leaf_of])
    assert b.depth <= BVH_MEDIAN_DEPTH < BVH_STACK_SIZE


def test_structure_and_depth_bound(rng):
    mesh = trimesh.creation.icosphere(4)
    b = build_bvh(mesh.vertices, mesh.faces)
    _check_structure(b, len(mesh.faces))
    assert np.all(b.nodes["count"][b.nodes["count"] >= 0] <= bvh_mod.BVH_MAX_LEAF)
    # adversarial: triangles at exponentially growing distances (a SAH chain) and many
    # triangles with one and the same centroid (cannot be split by position)
    m = 3000
    x = 1.02 ** np.arange(m)
    chain = np.stack([np.stack([x, np.zeros(m), np.zeros(m)], 1), np.stack([x, np.ones(m), np.zeros(m)], 1),
                      np.stack([x, np.zeros(m), np.ones(m)], 1)], 1)
    same = np.broadcast_to(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float), (m, 3, 3))
    for tri in (chain, same):
        b = build_bvh(tri.reshape(-1, 3), np.arange(3 * m).reshape(m, 3))
        _check_structure(b, m)


@pytest.mark.parametrize("mesh", ["icosphere", "unbalanced"])
def test_two_thread_build_equals_sequential(monkeypatch, rng, mesh):
    """Large meshes have their root subtrees built in two threads: the same trees, also
    when the two subtrees differ in size and depth (their levels' bin counts, which depend
    on the whole level, must be those of the one-thread build)."""
    if mesh == "icosphere":
        mesh = trimesh.creation.icosphere(5)
    else:  # a dense cluster and a small far one
        c = np.concatenate([rng.normal(scale=0.1, size=(8000, 1, 3)), 5 + rng.normal(scale=2, size=(100, 1, 3))])
        tri = (c + rng.normal(scale=0.02, size=(8100, 3, 3))).reshape(-1, 3)
        mesh = trimesh.Trimesh(tri, np.arange(len(tri)).reshape(-1, 3), process=False)
    monkeypatch.setattr(bvh_mod, "PARALLEL_MIN_TRIANGLES", 10**9)
    seq = build_bvh(mesh.vertices, mesh.faces, cache=False)
    monkeypatch.setattr(bvh_mod, "PARALLEL_MIN_TRIANGLES", 1000)
    calls = []
    split = bvh_mod._build_root_subtrees
    monkeypatch.setattr(bvh_mod, "_build_root_subtrees", lambda *a: calls.append(1) or split(*a))
    par = build_bvh(mesh.vertices, mesh.faces, cache=False)
    assert calls == [1]
    for key in ("nodes", "triangles", "wide", "leaf_blocks"):
        np.testing.assert_array_equal(getattr(par, key), getattr(seq, key))
    assert (par.depth, par.sah_cost) == (seq.depth, seq.sah_cost)


def test_degenerate_same_centroid_scene_is_intersected(cl_context, rng):
    m = 500
    tri = np.broadcast_to(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float), (m, 3, 3)).copy()
    tri[:, :, 2] = rng.uniform(0, 1, (m, 1))  # stacked copies at different heights
    b = build_bvh(tri.reshape(-1, 3), np.arange(3 * m).reshape(m, 3))
    o = np.array([[0.2, 0.2, -1.0]] * 10)
    hits = intersect(b, o, [[0, 0, 1]] * 10)
    assert np.all(hits.triangle == np.argmin(tri[:, 0, 2]))


def test_cache_round_trip(cache_dir, rng):
    mesh = trimesh.creation.icosphere(2)
    b1 = build_bvh(mesh.vertices, mesh.faces, cache=True)
    files = list((cache_dir / "bvh").glob("*.npz"))
    assert len(files) == 1 and not b1.from_cache
    b2 = build_bvh(mesh.vertices, mesh.faces, cache=True)
    assert b2.from_cache
    np.testing.assert_array_equal(b1.nodes, b2.nodes)
    np.testing.assert_array_equal(b1.triangles, b2.triangles)
    np.testing.assert_array_equal(b1.wide, b2.wide)
    np.testing.assert_array_equal(b1.leaf_blocks, b2.leaf_blocks)
    moved = mesh.vertices + 1e-3
    assert not build_bvh(moved, mesh.faces, cache=True).from_cache  # keyed by content
    assert len(list((cache_dir / "bvh").glob("*.npz"))) == 2


def test_bad_input_names_the_value():
    with pytest.raises(ValueError, match=r"out of range"):
        build_bvh(np.zeros((3, 3)), [[0, 1, 3]])
    with pytest.raises(ValueError, match=r"\(M, 3\)"):
        build_bvh(np.zeros((3, 3)), [[0, 1]])
    b = build_bvh(np.eye(3), [[0, 1, 2]])
    for bad in (-1e-3, np.nan):
        with pytest.raises(ValueError, match=r"t_min must be >= 0, got"):
            intersect(b, [[0, 0, 0]], [[1, 1, 1]], t_min=bad)


# ---------------------------------------------------------------------------- packets

CL_DIR = str(Path(__file__).parent / "cl")


def check_packet_equals_scalar(vertices, faces, o, d, packet_hits, scalar_hits):
    """Lane by lane the single-ray answer: t bit for bit, and the same triangle and
    barycentrics except at exact ties: rays through a shared vertex or edge can hit two
    triangles at the same float32 t, and each traversal order keeps the first it meets.
    There the packet's triangle must be a float32 hit at exactly that t. Returns the
    number of such lanes."""
    np.testing.assert_array_equal(packet_hits.hit, scalar_hits.hit)
    np.testing.assert_array_equal(packet_hits.t, scalar_hits.t)
    same = packet_hits.triangle == scalar_hits.triangle
    np.testing.assert_array_equal(packet_hits.barycentric[same], scalar_hits.barycentric[same])
    tie = ~same
    if tie.any():
        v = np.asarray(vertices, np.float32)
        f = np.asarray(faces)[packet_hits.triangle[tie]]
        t32, _, _, hit = intersect_triangles(np.float32(o[tie]), np.float32(d[tie]), v[f[:, 0]], v[f[:, 1]],
                                             v[f[:, 2]], dtype=np.float32)
        assert hit.all()
        np.testing.assert_array_equal(t32, np.float32(packet_hits.t[tie]))
    return int(tie.sum())


def pupil_packets(rng, n_packets, eye, targets, radius):
    """8 rays per packet from a disc of `radius` around `eye` (normal +z) to one target each."""
    r = radius * np.sqrt(rng.uniform(size=(n_packets, 8)))
    a = rng.uniform(0, 2 * np.pi, (n_packets, 8))
    o = np.zeros((n_packets, 8, 3))
    o[..., 0], o[..., 1] = r * np.cos(a), r * np.sin(a)
    o += eye
    return o.reshape(-1, 3), (np.asarray(targets)[:, None, :] - o).reshape(-1, 3)


@pytest.mark.parametrize("rays", ["coherent", "incoherent", "mixed_axes"])
def test_packets_equal_scalar_and_brute_force(cl_context, rng, rays):
    """(a) pupil-like coherent packets, (b) random rays (the union traversal must not lose
    a lane's hit), (c) lanes of one packet along different dominant axes and signs."""
    mesh = trimesh.creation.torus(major_radius=1.0, minor_radius=0.35, major_sections=24, minor_sections=12)
    vertices, faces = mesh.vertices, mesh.faces
    b = build_bvh(vertices, faces)
    k = N_RAYS // 8
    if rays == "coherent":  # a 3 mm pupil 3 m away (scene units), converging on surface points
        targets = trimesh.sample.sample_surface(mesh, k, seed=1)[0]
        o, d = pupil_packets(rng, k, [0.0, 0.3, -3.0], targets, 1.5e-3)
    elif rays == "incoherent":
        o, d = random_rays(rng, 8 * k)
    else:  # one origin per packet, the lanes toward +-x, +-y, +-z and two random ones
        o = np.repeat(rng.uniform(-1.5, 1.5, (k, 3)), 8, axis=0)
        axes = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1], [0, 0, 0], [0, 0, 0]])
        d = np.tile(axes, (k, 1)) * 1.2 + rng.normal(size=(8 * k, 3)) * 0.5
        cls = _shear_frame(np.float32(d)).reshape(k, 8)
        assert (cls != cls[:, :1]).any(axis=1).mean() > 0.99  # nearly every packet is mixed
    scalar = intersect(b, o, d)
    packet = intersect(b, o, d, packet=True)
    assert check_packet_equals_scalar(vertices, faces, o, d, packet, scalar) < 1e-4 * len(o)
    m = 16_000  # the float64 brute force (every ray against every triangle) on a part
    check_against_brute_force(vertices, faces, o[:m], d[:m],
                              bvh_mod.Hits(packet.t[:m], packet.triangle[:m], packet.barycentric[:m]))
    assert 0.2 < packet.hit.mean() <= 1.0


def run_masked(cl_context, b, o, d, t_max, active, any_hit=False):
    """test_bvh_packets_masked: 8 rays per work-item with an explicit active mask."""
    import pyopencl as cl

    from retinacl.device import build_program, kernel

    ctx, queue, _ = cl_context
    prg = build_program(["bvh_test_kernels.cl"], ctx=ctx, extra_include=[CL_DIR])
    nodes, tris, _, _ = b.device_buffers(ctx)
    n = len(o)
    assert n % 8 == 0
    mf = cl.mem_flags
    bufs = [cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(x, dt))
            for x, dt in ((o, np.float32), (d, np.float32), (t_max, np.float32), (active, np.int32))]
    hits = np.zeros(n, bvh_mod.BVH_HIT_DTYPE)
    occ = np.zeros(n, np.int32)
    bh, bo = cl.Buffer(ctx, mf.WRITE_ONLY, hits.nbytes), cl.Buffer(ctx, mf.WRITE_ONLY, occ.nbytes)
    kernel(prg, "test_bvh_packets_masked")(queue, (n // 8,), None, nodes, tris, *bufs, np.float32(0),
                                           np.int32(any_hit), bh, bo)
    cl.enqueue_copy(queue, hits, bh)
    cl.enqueue_copy(queue, occ, bo)
    queue.finish()
    return hits, occ


def test_partially_active_packets(cl_context, rng):
    """(d) Inactive lanes (with NaN inputs) report a miss and do not disturb the active
    ones; lanes with t_max <= t_min or a zero direction miss, as in the scalar."""
    vertices, faces = soup(rng, 200)
    b = build_bvh(vertices, faces)
    k = 4000
    o, d = pupil_packets(rng, k, [0.0, 0.0, -3.0], rng.uniform(-1, 1, (k, 3)), 0.05)
    n = len(o)
    active = rng.uniform(size=n) < 0.6
    active[:64] = False                        # whole packets off
    active[64:128] = np.arange(64) % 8 == 3    # one lane on
    t_max = np.where(rng.uniform(size=n) < 0.05, 0.0, np.inf).astype(np.float32)
    d[rng.uniform(size=n) < 0.02] = 0.0
    o_in, d_in = o.copy(), d.copy()
    o_in[~active] = np.nan
    d_in[~active & (np.arange(n) % 2 == 0)] = np.nan
    hits, _ = run_masked(cl_context, b, o_in, d_in, t_max, np.where(active, -1, 0))
    scalar = intersect(b, o, d, t_max=t_max)
    assert np.all(hits["triangle"][~active] == -1) and np.all(np.isinf(hits["t"][~active]))
    assert np.all(hits["u"][~active] == 0) and np.all(hits["v"][~active] == 0)
    np.testing.assert_array_equal(hits["triangle"][active], scalar.triangle[active])
    np.testing.assert_array_equal(np.where(active, hits["t"], np.inf), np.where(active, scalar.t, np.inf))
    assert 0.2 < scalar.hit[active].mean() < 0.95
    # any-hit with the same lanes, flagged 1 instead of -1 (any nonzero flag is true)
    _, occ = run_masked(cl_context, b, o_in, d_in, t_max, active.astype(np.int32), any_hit=True)
    occ_scalar = intersect(b, o, d, t_max=t_max, any_hit=True).hit
    np.testing.assert_array_equal(occ != 0, occ_scalar & active)
    assert np.all(np.isin(occ, [0, -1]))  # -1 for true, as OpenCL vector comparisons give
    # a tail packet through intersect() (n not a multiple of 8): lanes past n inactive
    m = 8 * 17 + 5
    tail = intersect(b, o[:m], d[:m], packet=True)
    check_packet_equals_scalar(vertices, faces, o[:m], d[:m], tail, intersect(b, o[:m], d[:m]))


def test_packets_on_empty_and_one_triangle_scenes(cl_context, rng):
    """(e) The kernels cope with an empty root (the renderer's direct calls) and one leaf."""
    empty = build_bvh(np.zeros((0, 3)), np.zeros((0, 3), int))
    o, d = random_rays(rng, 800)
    for any_hit in (False, True):
        hits, occ = run_masked(cl_context, empty, o, d, np.full(len(o), np.inf), np.full(len(o), -1), any_hit)
        assert (any_hit or np.all(hits["triangle"] == -1)) and not occ.any()
        assert not intersect(empty, o, d, packet=True, any_hit=any_hit).hit.any()
    vertices = np.array([[0, 0, 1], [1, 0, 1], [0, 1, 1]], float)
    b = build_bvh(vertices, [[0, 1, 2]])
    o, d = random_rays(rng, 20_000, -0.5, 0.5)
    d[:, 2] = np.abs(d[:, 2])
    packet = intersect(b, o, d, packet=True)
    check_packet_equals_scalar(vertices, [[0, 1, 2]], o, d, packet, intersect(b, o, d))
    assert 0.05 < packet.hit.mean() < 0.95
    h = intersect(b, [[0.2, 0.3, 0]], [[0, 0, 1]], packet=True)
    assert h.triangle[0] == 0 and h.t[0] == 1.0


def test_packet_any_hit_equals_scalar_any_hit(cl_context, rng):
    vertices, faces = soup(rng, 200)
    b = build_bvh(vertices, faces)
    k = 6000
    o1, d1 = pupil_packets(rng, k, [0.0, 0.0, -3.0], rng.uniform(-1, 1, (k, 3)), 0.01)  # coherent
    o2, d2 = random_rays(rng, 8 * k)                                                      # incoherent
    o, d = np.vstack([o1, o2]), np.vstack([d1, d2])
    t_max = rng.uniform(0, 4, len(o))
    scalar = intersect(b, o, d, any_hit=True, t_max=t_max)
    packet = intersect(b, o, d, any_hit=True, t_max=t_max, packet=True)
    np.testing.assert_array_equal(packet.hit, scalar.hit)
    assert 0.2 < packet.hit.mean() < 0.8
    # the reported hit is a real one before t_max (not necessarily the scalar's triangle)
    h = packet.hit
    v = np.asarray(vertices, np.float32)
    f = np.asarray(faces)[packet.triangle[h]]
    t32, _, _, ok = intersect_triangles(np.float32(o[h]), np.float32(d[h]), v[f[:, 0]], v[f[:, 1]], v[f[:, 2]],
                                        dtype=np.float32)
    assert ok.all() and np.all(t32 < np.float32(t_max[h]))
    np.testing.assert_array_equal(np.float32(packet.t[h]), t32)
