"""BVH benchmark: build time and closest-hit throughput on the default OpenCL device.

    python benchmarks/bvh.py [--sizes 3,6,8] [--rays 1000000]

Meshes: icospheres (subdivisions 3, 6, 8: 1 280, 81 920, 1 310 720 triangles) and a
1 004 000-triangle UV sphere (the build target's size), all with a little radial noise. Rays: 1M coherent (a 1000 x 1000 pinhole camera looking at the
mesh from outside) and 1M incoherent (random directions from random points inside the
bounds). Reported: build seconds (both trees, no cache; the best of two builds for
meshes of 100k triangles or more, as the machine is noisy), Mrays/s for numpy rays in ->
numpy hits out (retinacl.bvh.intersect) and for the kernel alone (rays already on the
device), and, when `embreex` imports, Embree's Mrays/s on the same mesh and rays (rays
split over one Python thread per core) and the ratio, by wall time and by CPU time.

Kernels: "kernel" is the single-ray traversal of the 8-wide tree (kernels/bvh_wide.cl,
one ray per work-item, what intersect() runs by default); "packet" the packet traversal
of the binary tree (kernels/bvh.cl bvh_closest_hit_packets, 8 rays per work-item in
float8 lanes, intersect(packet=True)), with the packet / single-ray ratio and the best
of the two over Embree. The coherent rays are ordered by 2 x 4 pixel tiles (one tile per
packet); a third ray set, "pupil", is what the renderer traces: packets of 8 rays from
points spread over a 3 mm disc (a pupil, in scene metres) 0.5 m in front of the mesh
toward one point of it (pixels' scene points jittered over the view), and
"pupil_eyechart" the same rays on a 112-triangle eye-chart-like scene (a textured wall
of letter quads at 6 m). The packet results are checked against the single-ray ones (t
bit for bit, the triangle except exact ties). Writes benchmarks/results/bvh.json and
bvh.md. Not a test; a few minutes on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pyopencl as cl
import trimesh

from retinacl.bvh import BVH_HIT_DTYPE, PACKET_WIDTH, build_bvh, bvh_program, intersect
from retinacl.device import get_context, kernel

RESULTS = Path(__file__).parent / "results"


def noisy_icosphere(subdivisions, rng):
    return noisy(trimesh.creation.icosphere(subdivisions), rng)


def noisy(m, rng):
    v = m.vertices * (1.0 + 0.01 * rng.uniform(-1, 1, (len(m.vertices), 1)))
    return v, np.asarray(m.faces)


def coherent_rays(n):
    """Pinhole camera, pixels in 2 x 4 tiles: rays 8k .. 8k + 7 are one tile (a packet)."""
    side = int(round(np.sqrt(n))) // 4 * 4
    u = (np.arange(side) + 0.5) / side * 2 - 1
    y, x = np.mgrid[0:side, 0:side]
    tile = ((y // 2) * (side // 4) + x // 4) * 8 + (y % 2) * 4 + x % 4
    order = np.argsort(tile.ravel())
    x, y = x.ravel()[order], y.ravel()[order]
    d = np.stack([u[x] * 0.45, u[y] * 0.45, np.ones(side * side)], 1)  # ~48 deg field
    o = np.broadcast_to([0.0, 0.0, -3.0], d.shape)
    return np.ascontiguousarray(o, np.float32), np.ascontiguousarray(d, np.float32)


def pupil_rays(n, targets_fn, eye, rng, pupil_radius=1.5e-3):
    """Packets of 8 rays from a 3 mm disc around `eye` (facing +z) to one target point each:
    the pupil samples of one retina pixel converging on its scene point."""
    k = n // PACKET_WIDTH
    target = targets_fn(k)
    r = pupil_radius * np.sqrt(rng.uniform(size=(k, PACKET_WIDTH)))
    a = rng.uniform(0, 2 * np.pi, (k, PACKET_WIDTH))
    o = np.zeros((k, PACKET_WIDTH, 3))
    o[..., 0], o[..., 1] = r * np.cos(a), r * np.sin(a)
    o += eye
    d = target[:, None, :] - o
    return o.reshape(-1, 3).astype(np.float32), d.reshape(-1, 3).astype(np.float32)


def eye_chart_scene():
    """112 triangles: a wall (2 triangles) at z = 6 m with 55 letter quads on it (110)."""
    quads = [((-2.0, -1.5), (2.0, 1.5), 6.0)]
    for row in range(5):
        for col in range(11):
            x, y, s = -1.1 + 0.2 * col, 0.8 - 0.35 * row, 0.06 + 0.02 * row
            quads.append(((x, y), (x + s, y + s), 5.999))
    v, f = [], []
    for (x0, y0), (x1, y1), z in quads:
        i = len(v)
        v += [(x0, y0, z), (x1, y0, z), (x1, y1, z), (x0, y1, z)]
        f += [(i, i + 1, i + 2), (i, i + 2, i + 3)]
    return np.array(v), np.array(f)


def incoherent_rays(n, lo, hi, rng):
    o = rng.uniform(lo, hi, (n, 3))
    d = rng.normal(size=(n, 3))
    return o.astype(np.float32), (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)


def time_kernel(bvh, o, d, repeats=2, name="bvh_wide_closest_hit_rays"):
    ctx, queue, _ = get_context()
    program = bvh_program(ctx)
    nodes, tris, wide, blocks = bvh.device_buffers(ctx)
    mf = cl.mem_flags
    n = len(o)
    bufs = [cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=x) for x in (o, d, np.full(n, np.inf, np.float32))]
    out = cl.Buffer(ctx, mf.WRITE_ONLY, n * BVH_HIT_DTYPE.itemsize)
    k = kernel(program, name)
    items = -(-n // PACKET_WIDTH) if name.endswith("_packets") else n
    best, best_cpu = np.inf, np.inf
    for _ in range(repeats):
        queue.finish()
        t0, c0 = time.perf_counter(), time.process_time()
        tree = (wide, blocks) if "_wide_" in name else (nodes, tris)
        k(queue, (items,), None, *tree, *bufs, np.float32(0), np.int32(n), out)
        queue.finish()
        best, best_cpu = min(best, time.perf_counter() - t0), min(best_cpu, time.process_time() - c0)
    return best, best_cpu


def time_embree(vertices, faces, o, d, threads):
    try:
        from embreex import rtcore_scene as rtcs
        from embreex.mesh_construction import TriangleMesh
    except ImportError:
        return None
    t0 = time.perf_counter()
    scene = rtcs.EmbreeScene()
    TriangleMesh(scene, np.asarray(vertices, np.float32)[faces])
    scene.run(o[:1], d[:1])  # commit (builds Embree's BVH)
    build = time.perf_counter() - t0
    chunks = np.array_split(np.arange(len(o)), threads * 8)
    with ThreadPoolExecutor(threads) as pool:
        t0, c0 = time.perf_counter(), time.process_time()
        res = list(pool.map(lambda c: scene.run(o[c], d[c], output=1), chunks))
        dt, cpu = time.perf_counter() - t0, time.process_time() - c0
    prim = np.concatenate([r["primID"] for r in res])
    tfar = np.concatenate([r["tfar"] for r in res])
    return dict(build_s=build, seconds=dt, cpu_seconds=cpu, triangle=prim, t=tfar)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="3,6,8", help="icosphere subdivisions")
    ap.add_argument("--rays", type=int, default=1_000_000)
    ap.add_argument("--no-million", dest="million", action="store_false",
                    help="skip the 1M-triangle UV sphere (build target)")
    args = ap.parse_args()
    rng = np.random.default_rng(7)
    ctx, queue, info = get_context()
    threads = os.cpu_count() or 1
    rows = []
    meshes = [("icosphere", sub, *noisy_icosphere(sub, rng)) for sub in [int(s) for s in args.sizes.split(",")]]
    if args.million:  # the build target's size exactly: a 1.004M-triangle UV sphere
        meshes.append(("uvsphere", None, *noisy(trimesh.creation.uv_sphere(1.0, count=[501, 501]), rng)))
    meshes.append(("eyechart", None, *eye_chart_scene()))
    for mesh, sub, v, f in meshes:
        bvh = min((build_bvh(v, f, cache=False) for _ in range(2 if len(f) >= 100_000 else 1)),
                  key=lambda b: b.build_seconds)
        lo, hi = v.min(0) * 0.9, v.max(0) * 0.9
        if mesh == "eyechart":  # eye 6 m before the chart, looking at it
            sets = [("pupil", pupil_rays(args.rays, lambda k: np.stack(
                [rng.uniform(-1.2, 1.2, k), rng.uniform(-0.9, 1.0, k), np.full(k, 6.0)], 1), [0, 0, 0], rng))]
        else:  # pupil 0.5 m in front of the sphere, scene points spread over its visible half
            def on_sphere(k):
                w = rng.normal(size=(k, 3))
                w[:, 2] = -np.abs(w[:, 2])
                return w / np.linalg.norm(w, axis=1, keepdims=True)
            sets = [("coherent", coherent_rays(args.rays)), ("incoherent", incoherent_rays(args.rays, lo, hi, rng)),
                    ("pupil", pupil_rays(args.rays, on_sphere, [0, 0, -1.5], rng))][:2 if mesh == "uvsphere" else 3]
        for kind, (o, d) in sets:
            n = len(o)
            intersect(bvh, o[:1000], d[:1000])  # compile and upload outside the timing
            t0 = time.perf_counter()
            hits = intersect(bvh, o, d)
            total = time.perf_counter() - t0
            k_s, k_cpu = time_kernel(bvh, o, d)
            packet_hits = intersect(bvh, o, d, packet=True)
            p_s, _ = time_kernel(bvh, o, d, name="bvh_closest_hit_packets")
            same_t = np.array_equal(packet_hits.t, hits.t)
            row = dict(mesh=mesh, triangles=len(f), nodes=len(bvh.nodes), wide_nodes=len(bvh.wide), depth=bvh.depth,
                       sah_cost=round(bvh.sah_cost, 2),
                       build_s=round(bvh.build_seconds, 3), rays=kind, n_rays=n,
                       hit_fraction=round(float(hits.hit.mean()), 3),
                       mrays_s_numpy=round(n / total / 1e6, 3), mrays_s_kernel=round(n / k_s / 1e6, 3),
                       mrays_s_packet=round(n / p_s / 1e6, 3), packet_over_scalar=round(k_s / p_s, 2),
                       packet_same_t=bool(same_t),
                       packet_same_triangle=round(float((packet_hits.triangle == hits.triangle).mean()), 6))
            emb = time_embree(v, f, o, d, threads)
            if emb is not None:
                row["embree_mrays_s"] = round(n / emb["seconds"] / 1e6, 3)
                row["embree_build_s"] = round(emb["build_s"], 3)
                row["kernel_over_embree"] = round(row["mrays_s_kernel"] / row["embree_mrays_s"], 3)
                row["best_over_embree"] = round(max(row["mrays_s_kernel"], row["mrays_s_packet"])
                                                / row["embree_mrays_s"], 3)
                row["kernel_over_embree_cpu"] = round(emb["cpu_seconds"] / k_cpu, 3)
                agree = (emb["triangle"].astype(np.int64) == np.where(hits.hit, hits.triangle, -1))
                row["same_triangle_as_embree"] = round(float(agree.mean()), 5)
            rows.append(row)
            print(row, flush=True)
    RESULTS.mkdir(exist_ok=True)
    meta = dict(device=f"{info.name} [{info.platform}]", compute_units=info.compute_units,
                cpu=platform.processor() or platform.machine(), python_threads_for_embree=threads,
                embree="embreex" if rows and "embree_mrays_s" in rows[0] else "embreex not importable")
    (RESULTS / "bvh.json").write_text(json.dumps(dict(meta=meta, rows=rows), indent=1))
    cols = ["mesh", "triangles", "build_s", "depth", "wide_nodes", "sah_cost", "rays", "hit_fraction", "mrays_s_numpy",
            "mrays_s_kernel", "mrays_s_packet", "packet_over_scalar", "packet_same_t", "embree_mrays_s",
            "kernel_over_embree", "kernel_over_embree_cpu", "best_over_embree", "same_triangle_as_embree"]
    lines = [f"# BVH benchmark\n\nDevice: {meta['device']} ({info.compute_units} compute units); "
             f"Embree: {meta['embree']} ({threads} threads).\n",
             "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        lines.append("| " + " | ".join(str(r.get(c, "n/a")) for c in cols) + " |")
    (RESULTS / "bvh.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
