"""float64 eye traces on the device, for the host's wave optics.

The diffraction rule and the PSF-kick tables trace tens of thousands of rays per call
(pupil grids, geometric spots, passing sets): ``eye_trace.trace_reference`` spends about
400 ns per ray and surface there on numpy's temporaries, ~1 s of a first render. The same
trace in float64 on the OpenCL device (kernels/eye_trace64.cl, one ray per work-item, the
numpy twin's order of operations, no FMA contraction) takes a few milliseconds per call.

``trace`` is a drop-in for ``trace_reference`` on what the wave optics trace: one wavelength,
homogeneous media, centred untilted surfaces. It falls back to ``trace_reference`` for small
calls (below MIN_DEVICE_RAYS the launch, ~0.2 ms, costs more than numpy; at 8 rays and up the device is
faster: 0.21 against 1.0 ms for 24 rays through the eye, 0.38 against 1.5 ms for 300), for gradient-index or tilted
rows, on a device without float64, and when ``RETINACL_HOST_TRACE=numpy`` (A/B checks).
tests/test_trace64.py compares the two on random and adversarial rays.
"""

from __future__ import annotations

import os
import threading

import numpy as np

from .eye_trace import TraceResult, trace_reference

MIN_DEVICE_RAYS = 8
OPEN_RAYS = 512      # the least rays for which trace() opens the device (use_device)
STRIDE = 16     # doubles per packed surface row (SURFACE64_STRIDE in kernels/eye_trace64.cl)
PROGRAM = ["eye_trace64.cl"]
WORK_GROUP = 64


def source_fingerprint() -> str:
    """Hash of this module and its kernel: part of the keys of the on-disk results traced with it
    (chief-ray tables, the diffraction rule's rows, the PSF-kick tables), so that a change rebuilds them."""
    if not _FINGERPRINT:
        import hashlib
        from pathlib import Path

        from .resources import kernels_dir

        h = hashlib.sha1(Path(__file__).read_bytes())
        h.update((kernels_dir() / PROGRAM[0]).read_bytes())
        _FINGERPRINT.append(h.hexdigest()[:16])
    return _FINGERPRINT[0]


_FINGERPRINT: list[str] = []


def device_eligible(surfaces) -> bool:
    """Whether the device trace handles these rows: no gradient-index media, no tilted or
    decentred frames (those rows stay on the numpy twin, which traces them)."""
    return not (np.any(np.asarray(surfaces["grin_steps"]) > 0) or np.any(np.asarray(surfaces["frame"]) > 0))


def pack_rows(surfaces) -> np.ndarray:
    """The rows as the kernel reads them: STRIDE doubles each (kernels/eye_trace64.cl)."""
    s = np.asarray(surfaces)
    out = np.zeros((len(s), STRIDE), np.float64)
    for k, name in enumerate(("c", "conic", "z_vertex", "semi_diameter2", "n_before", "n_after", "decenter_x",
                              "decenter_y", "cos_extent", "kind", "n_asphere")):
        out[:, k] = s[name]
    out[:, 11:15] = np.asarray(s["asphere"], np.float64)[:, :4]
    return out


def _device():
    """(ctx, queue) of the default device when it has float64, else None (cached): no OpenCL
    platform at all leaves the wave optics on numpy, as before the device trace."""
    if not _DEVICE:
        import pyopencl as cl

        from .device import DeviceError, get_context

        try:
            ctx, queue, info = get_context()
        except (DeviceError, cl.Error):     # no platform, or a default device that fails to open
            info = None
        _DEVICE.append((ctx, queue) if info is not None and info.fp64 else None)
    return _DEVICE[0]


_DEVICE: list = []


def prebuild() -> None:
    """Start the kernel's build in the background (device.prebuild_program) when the device
    trace will be used."""
    if os.environ.get("RETINACL_HOST_TRACE", "").lower() == "numpy" or _device() is None:
        return
    from .device import prebuild_program

    prebuild_program(PROGRAM, ctx=_device()[0])


def use_device(surfaces, n_rays: int) -> bool:
    """Whether trace() runs these rays on the device. A call below OPEN_RAYS does not open the
    device itself (a context and the program cost ~0.13 s, ~0.7 s with PoCL's cache empty): a
    one-off aim of a few rays stays on numpy until something larger, or a render, has opened it."""
    if n_rays < MIN_DEVICE_RAYS or len(surfaces) == 0 or os.environ.get("RETINACL_HOST_TRACE", "").lower() == "numpy":
        return False
    if not _DEVICE and n_rays < OPEN_RAYS:
        return False
    return device_eligible(surfaces) and _device() is not None


def trace(surfaces, origins, directions, reverse: bool = False, record_path: bool = False) -> TraceResult:
    """``eye_trace.trace_reference(surfaces, origins, directions, reverse, record_path)`` (float64
    rows of EyeModel.surface_array(float64=True)), on the device where it can (module docstring)."""
    o = np.ascontiguousarray(np.array(origins, dtype=np.float64, ndmin=2))
    d = np.ascontiguousarray(np.array(np.broadcast_to(directions, o.shape), dtype=np.float64))
    if not use_device(surfaces, len(o)):
        return trace_reference(surfaces, o, d, reverse, record_path)
    with _LOCK:        # one kernel object per program: its arguments are set, then it is enqueued
        return _trace_device(surfaces, o, d, reverse, record_path)


_LOCK = threading.Lock()


def _trace_device(surfaces, o, d, reverse, record_path) -> TraceResult:
    import pyopencl as cl

    from .device import KernelBuildError, build_program, kernel

    ctx, queue = _device()
    n, rows = len(o), len(surfaces)
    steps = rows - 1 if reverse else rows
    try:
        program = build_program(PROGRAM, ctx=ctx)
    except KernelBuildError as exc:      # a driver that refuses the program: numpy from now on, said once
        import warnings

        warnings.warn(f"retinacl: the float64 device trace does not build on this device; the wave optics "
                      f"trace on the host (numpy) instead: {str(exc).splitlines()[0]}", RuntimeWarning)
        _DEVICE[0] = None
        return trace_reference(surfaces, o, d, reverse, record_path)
    mf = cl.mem_flags
    b_o = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=o)
    b_d = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=d)
    b_rows = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=pack_rows(surfaces))
    # one output buffer read back in one command (kernels/eye_trace64.cl): positions,
    # directions, statuses, then the path
    out = np.empty(7 * n + (3 * (steps + 1) * n if record_path else 0), np.float64)
    r_out = cl.Buffer(ctx, mf.WRITE_ONLY, out.nbytes)
    global_size = -(-n // WORK_GROUP) * WORK_GROUP       # one work-group size: PoCL specialises a kernel per size
    kernel(program, "trace_eye_rays64")(queue, (global_size,), (WORK_GROUP,), b_o, b_d, b_rows, np.int32(rows),
                                        np.int32(bool(reverse)), np.int32(n), np.int32(bool(record_path)), r_out)
    cl.enqueue_copy(queue, out, r_out)      # blocking: after the kernel (an in-order queue)
    out_o, out_d = out[:3 * n].reshape(n, 3), out[3 * n:6 * n].reshape(n, 3)
    out_s = out[6 * n:7 * n].astype(np.int32)
    if not record_path:
        return TraceResult(out_o, out_d, out_s)
    path = out[7 * n:].reshape(steps + 1, n, 3)
    return TraceResult(out_o, out_d, out_s, path, np.full((steps, n), np.nan))
