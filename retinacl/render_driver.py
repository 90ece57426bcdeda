"""Render driver: retina pixels -> pupil samples -> eye -> scene, in tiles and passes.

Memory stays bounded: the image is cut into tiles of at most ``tile_pixels`` pixels and
the samples into progressive passes of m x m stratified samples; each (pass, tile)
launch accumulates into a small device buffer that is added to float64 host sums. A
time budget or Ctrl-C stops after the launch in flight and the image made of what is
done is still returned (and saved by the CLI). The same seed gives the same image.
"""

from __future__ import annotations

import math
import os
import sys
import time

import numpy as np

from . import eye as eye_module
from . import paraxial
from .features import render_features
from .retina import RetinaGeometry, field_of_direction, pixel_centres
from .retinal_image import LUMA, RetinalImage
from .status import Status

DEFAULT_SCENE = "eye_chart_6m"
ACCUM_STRIDE = 6
SAMPLES_PER_PASS = 16     # progressive passes of 16 samples per pixel
TILE_PIXELS = 1 << 16
WORK_GROUP = 64


def strata_for(spp: int) -> tuple[int, int]:
    """(m, m*m): all of a pixel's samples are one m x m jittered stratification of the
    pupil, the samples in a random order of strata, so every progressive pass (and a
    render stopped early) is unbiased and the finished pixel is fully stratified."""
    if spp < 1:
        raise ValueError(f"spp {spp!r} must be at least 1")
    m = math.isqrt(spp - 1) + 1
    return m, m * m


def accommodation_for(model, scene, accommodation):
    """Accommodation (D): as asked, else the scene's fixation distance where the model has a law."""
    if accommodation is not None:
        return accommodation
    d = getattr(scene.eye, "fixation_distance_m", None) if scene is not None else None
    if d is None or model.accommodation is None or not math.isfinite(d):
        return None
    a = model.accommodation
    return float(min(max(1.0 / d, a.min_D), a.max_D))


def centre_field_of_point(model, pose, point) -> tuple[float, float]:
    """Field (h, v) degrees of a scene point, seen from the entrance pupil centre."""
    from .scene import scene_to_eye

    p_eye = scene_to_eye(pose, np.asarray(point, dtype=np.float64))
    ep = np.array([0.0, 0.0, paraxial.analyse(model).entrance_pupil.z_mm])
    h, v = field_of_direction(p_eye - ep)
    return float(h), float(v)


_BOUNDS_CACHE: dict = {}


def pupil_bounds_for(geometry):
    """PupilBounds of a retina geometry: built once per eye (a few seconds of tracing), kept
    in memory and on disk ($RETINACL_CACHE_DIR/pupil_bounds), keyed by the eye's surfaces
    and the source of retinacl/pupil_bounds.py (a change of the fitting code rebuilds)."""
    import hashlib
    import inspect

    from . import pupil_bounds
    from .pupil_bounds import PupilBounds
    from .resources import cache_dir

    h = hashlib.sha256(geometry.model.surface_array(float64=True).tobytes())
    h.update(inspect.getsource(pupil_bounds).encode())
    key = h.hexdigest()
    if key in _BOUNDS_CACHE:
        return _BOUNDS_CACHE[key]
    path = cache_dir("pupil_bounds") / f"{key}.npz"
    bounds = None
    if path.exists():
        try:
            with np.load(path) as f:
                bounds = PupilBounds(geometry, float(f["plane_z"]), float(f["u_step"]), np.array(f["entries"]),
                                     float(f["exit_pupil_area"]), float(f["exit_pupil_z"]))
        except (OSError, KeyError, ValueError):
            bounds = None  # a damaged cache file: rebuild
    if bounds is None:
        bounds = PupilBounds.build(geometry)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(path.stem + f".{os.getpid()}.tmp.npz")
            np.savez(tmp, plane_z=bounds.plane_z, u_step=bounds.u_step, entries=bounds.entries,
                     exit_pupil_area=bounds.exit_pupil_area, exit_pupil_z=bounds.exit_pupil_z)
            tmp.replace(path)
        except OSError:
            pass  # a read-only cache directory only costs time
    _BOUNDS_CACHE[key] = bounds
    return bounds


def render(scene=None, eye="navarro", retina="model", center=(0.0, 0.0), center_point=None, fov_deg=None,
           fov_mm=None, resolution=256, spp=64, irradiance="exact", pupil=None, accommodation=None, device=None,
           seed=0, time_limit=None, projection="orthographic", progress=True, tile_pixels=TILE_PIXELS,
           orientation="upright") -> RetinalImage:
    """Render the retinal image of `scene` (name, path or Scene; default the eye chart)."""
    import pyopencl as cl
    import pyopencl.cltypes as clt

    from .device import build_program, get_context, kernel
    from .pupil_bounds import clipped_area, irradiance_weight_approx
    from .scene import Scene, load_scene

    t_start = time.perf_counter()
    if irradiance not in ("exact", "approx"):
        raise ValueError(f"irradiance {irradiance!r}: choose 'exact' (seed eq. 2) or 'approx' (eq. 3)")
    if retina not in ("model", "flat"):
        raise ValueError(f"retina {retina!r}: choose 'model' or 'flat'")
    if projection not in ("orthographic", "equidistant"):
        raise ValueError(f"projection {projection!r}: choose 'orthographic' or 'equidistant'")
    sc = scene if isinstance(scene, Scene) else load_scene(scene or DEFAULT_SCENE)
    base = eye if isinstance(eye, eye_module.EyeModel) else eye_module.load(eye)
    model = base.configured(accommodation=accommodation_for(base, sc, accommodation), pupil_mm=pupil)
    surfaces = model.surface_array()
    m, spp_eff = strata_for(int(spp))
    if spp_eff != spp:
        print(f"retinacl: spp {spp} rounded up to {spp_eff} ({m}x{m} stratified pupil samples)", file=sys.stderr)

    # ---------------------------------------------------------------- retina pixels
    geometry = RetinaGeometry.from_model(model, flat=(retina == "flat"))
    h, v = centre_field_of_point(model, sc.eye, center_point) if center_point is not None else center
    if projection == "orthographic":
        if fov_mm is None and fov_deg is None:
            fov_deg = 10.0
        proj = geometry.orthographic(resolution, fov_mm=fov_mm, fov_deg=fov_deg, centre_field=(h, v),
                                     orientation=orientation)
    else:
        if fov_mm is not None:
            raise ValueError(f"fov_mm {fov_mm!r}: the equidistant projection takes its field of view in degrees "
                             f"(fov_deg)")
        proj = geometry.equidistant(resolution, fov_deg=180.0 if fov_deg is None else fov_deg, centre_field=(h, v),
                                    orientation=orientation)
    width, height = proj.width, proj.height
    points, normals, status = proj.retina_points(pixel_centres(width, height).reshape(-1, 2))
    on_retina = np.flatnonzero(status == Status.OK)
    bounds = pupil_bounds_for(geometry)
    centre, axis, a, b, cut, reachable = bounds.lookup(points[on_retina])
    valid = on_retina[reachable]   # retina pixels that some ray from the pupil reaches
    # (n, 8): centre x, y, axis x, y, a, b, cut c (the region is s <= c a), area pi a b F(c)
    ellipses = np.column_stack([centre, axis, a, b, cut, clipped_area(a, b, cut)])[reachable]
    w_approx = irradiance_weight_approx(points[valid], normals[valid], np.array([0.0, 0.0, bounds.exit_pupil_z]),
                                        bounds.exit_pupil_area)

    # ---------------------------------------------------------------- device data
    ctx, queue, info = get_context(device)
    features = render_features(sc, surfaces, irradiance)
    program = build_program(["render.cl"], features, ctx=ctx)
    render_kernel = kernel(program, "render_pass")
    mf = cl.mem_flags

    max_alloc = ctx.devices[0].max_mem_alloc_size

    def buf(a, dtype=None):
        a = np.ascontiguousarray(a if dtype is None else np.asarray(a, dtype=dtype))
        if a.size == 0:
            a = np.zeros(1, a.dtype)
        if a.nbytes > max_alloc:
            raise ValueError(f"{sc.source}: a device buffer of {a.nbytes / 2**20:.0f} MiB (shape {a.shape}) exceeds "
                             f"the device's largest allocation of {max_alloc / 2**20:.0f} MiB ({info.name}); "
                             f"use smaller meshes or textures")
        return cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=a)

    # per-tile buffers: points, normals (3 floats), ellipses (8), pixel id (1), accumulators: 4 bytes each
    tile_pixels = max(1, min(tile_pixels, max_alloc // (4 * (3 + 3 + 8 + 1 + ACCUM_STRIDE))))

    scene_args = []
    if features["HAVE_SCENE"]:
        from .bvh import build_bvh

        bvh = build_bvh(sc.vertices, sc.faces)
        b_nodes, b_tris, b_wide, b_blocks = bvh.device_buffers(ctx)
        atlas = sc.texture_atlas()
        lights = sc.device_lights()
        scene_args = [b_nodes, b_tris, b_wide, b_blocks, buf(sc.vertices, np.float32), buf(sc.faces, np.int32),
                      buf(sc.face_material, np.int32), buf(sc.uv, np.float32), buf(sc.device_materials()),
                      buf(atlas.texels, np.float32), buf(atlas.info, np.int32), buf(lights),
                      np.int32(len(lights)), buf(sc.emissive_faces, np.int32), buf(sc.emissive_cdf, np.float32),
                      np.int32(len(sc.emissive_cdf))]
    rot = sc.eye.rotation
    pose_args = [clt.make_float3(*rot[k]) for k in range(3)] + [clt.make_float3(*sc.eye.position)]
    background = sc.background if sc.background is not None else np.zeros(3)
    n2 = (model.vitreous_index / model.object_index) ** 2   # L / n^2 is invariant along a ray
    key = np.uint64(seed) & np.uint64(0xFFFFFFFFFFFFFFFF)
    seed_lo, seed_hi = np.uint32(int(key) & 0xFFFFFFFF), np.uint32(int(key) >> 32)
    b_surfaces = buf(surfaces)

    n_valid = len(valid)
    accum = np.zeros((n_valid, ACCUM_STRIDE), np.float64)
    tiles = [(s, min(s + tile_pixels, n_valid)) for s in range(0, n_valid, tile_pixels)]
    tile_data = []
    for s, e in tiles:
        tile_data.append((buf(points[valid[s:e]], np.float32), buf(normals[valid[s:e]], np.float32),
                          buf(ellipses[s:e], np.float32), buf(valid[s:e], np.uint32)))
    b_accum = cl.Buffer(ctx, mf.READ_WRITE, max(1, min(tile_pixels, n_valid)) * ACCUM_STRIDE * 4)
    host_tile = np.zeros((max(1, min(tile_pixels, n_valid)), ACCUM_STRIDE), np.float32)

    passes = [(b, min(SAMPLES_PER_PASS, spp_eff - b)) for b in range(0, spp_eff, SAMPLES_PER_PASS)]
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_valid * spp_eff, unit="path", unit_scale=True, desc="render", file=sys.stderr,
                   disable=None)
    complete, stopped_by = True, None
    # A fixed work-group size: PoCL compiles a kernel per work-group size on its first
    # launch, so one size means one compile (its time is reported apart from the rate).
    local = min(WORK_GROUP, ctx.devices[0].max_work_group_size) if WORK_GROUP else None
    t_kernels = time.perf_counter()
    first_launch = None
    try:
        for sample_begin, pass_samples in passes:
            for (s, e), (b_p, b_n, b_e, b_id) in zip(tiles, tile_data):
                n = e - s
                cl.enqueue_fill_buffer(queue, b_accum, np.float32(0), 0, n * ACCUM_STRIDE * 4)
                render_kernel(queue, (-(-n // local) * local,) if local else (n,), (local,) if local else None, b_p, b_n, b_e, b_id, np.int32(n), b_surfaces,
                              np.int32(len(surfaces)), np.float32(bounds.plane_z), np.float32(n2), *pose_args,
                              clt.make_float3(*background), *scene_args, seed_lo, seed_hi,
                              np.uint32(sample_begin), np.uint32(pass_samples), np.uint32(m),
                              b_accum)
                cl.enqueue_copy(queue, host_tile[:n], b_accum)
                queue.finish()
                accum[s:e] += host_tile[:n]
                if first_launch is None:
                    first_launch = (time.perf_counter() - t_kernels, float(host_tile[:n, 4].sum()))
                if bar is not None:
                    bar.update(n * pass_samples)
                if time_limit is not None and time.perf_counter() - t_start > time_limit:
                    raise TimeoutError
    except KeyboardInterrupt:
        complete, stopped_by = False, "interrupted (Ctrl-C)"
    except TimeoutError:
        complete, stopped_by = False, f"time budget of {time_limit} s"
    finally:
        if bar is not None:
            bar.close()
    kernel_seconds = time.perf_counter() - t_kernels
    first_seconds, first_paths = first_launch or (0.0, 0.0)

    # ---------------------------------------------------------------- finish
    n_s = accum[:, 4]
    n_pass = accum[:, 5]
    rgb = np.zeros((n_valid, 3))
    var = np.zeros(n_valid)
    if irradiance == "exact":
        good = n_s > 0
        mean = accum[good, :3] / n_s[good, None]
        rgb[good] = mean
        y = mean @ LUMA
        var[good] = np.maximum(accum[good, 3] / n_s[good] - y ** 2, 0.0) / n_s[good]
    else:
        good = n_pass > 0
        mean = accum[good, :3] / n_pass[good, None]
        rgb[good] = w_approx[good, None] * mean
        y = mean @ LUMA
        var[good] = w_approx[good] ** 2 * np.maximum(accum[good, 3] / n_pass[good] - y ** 2, 0.0) / n_pass[good]
    image = np.zeros((height * width, 3), np.float32)
    samples = np.zeros(height * width, np.float32)
    variance = np.zeros(height * width, np.float32)
    image[valid] = rgb
    samples[valid] = n_s
    variance[valid] = var
    retina_pts = np.full((height * width, 3), np.nan)
    retina_pts[valid] = points[valid]
    total_paths = float(n_s.sum())
    seconds = time.perf_counter() - t_start
    meta = {
        "retinacl_version": __import__("retinacl").__version__,
        "scene": sc.name, "scene_source": sc.source, "scene_units": sc.units,
        "eye_model": model.key, "eye_model_name": model.name, "eye_reference": model.reference,
        "accommodation_D": model.accommodation_D, "pupil_diameter_mm": 2 * model.stop.semi_diameter_mm,
        "retina": retina, "projection": projection, **{f"projection_{k}": v for k, v in proj.metadata().items()},
        "pixel_size_mm": getattr(proj, "pixel_size_mm", None),
        "irradiance_mode": irradiance,
        "irradiance_quantity": ("retinal irradiance in the vitreous: (n_vitreous / n_object)^2 x the "
                                "projected-solid-angle integral of the scene radiance, i.e. scene radiance "
                                f"units x sr; n_vitreous = {model.vitreous_index}, n_object = {model.object_index}"),
        "spp": spp_eff, "spp_requested": int(spp), "strata": f"{m}x{m}", "samples_per_pass": SAMPLES_PER_PASS, "seed": int(seed),
        "device": f"{info.name} [{info.platform}]", "render_seconds": seconds, "kernel_seconds": kernel_seconds,
        "paths": total_paths, "first_launch_seconds": first_seconds,
        # the rate after the first launch (which includes PoCL's compile for the work-group size)
        "paths_per_second": ((total_paths - first_paths) / (kernel_seconds - first_seconds)
                             if total_paths > first_paths and kernel_seconds > first_seconds
                             else total_paths / max(kernel_seconds, 1e-9)),
        # samples that do not leave the eye: stopped by the iris, past a lens edge, or TIR
        "pupil_samples_blocked_fraction": float(1.0 - n_pass.sum() / max(total_paths, 1.0)),
        "features": {k: v for k, v in features.items() if v},
        "complete": complete, "stopped_by": stopped_by,
    }
    return RetinalImage(image.reshape(height, width, 3), samples.reshape(height, width),
                        variance.reshape(height, width), meta, retina_pts.reshape(height, width, 3), complete)
