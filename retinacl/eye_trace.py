"""Sequential ray tracing through an eye model.

The float64 reference tracer (numpy, vectorised over rays) and the OpenCL engine
(kernels/eye_trace.cl) take the same inputs and give the same outputs:

* forward: rays in object space (eye mm) -> refracted by every surface, clipped by the
  iris -> hit point on the retina;
* reverse: rays leaving a retina point toward the lens -> point and direction on
  leaving the anterior cornea.

One wavelength for all rays (the indices of the surface rows), or one wavelength per ray
(each ray's indices from the rows' dispersion coefficients, as the kernel's
trace_eye_packet_spectral does lane by lane).

Every ray ends with a :class:`~retinacl.status.Status`; a ray that fails keeps the
position and direction it had when it failed, never NaN.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import conicoid, dispersion, grin, structs
from .refract import refract
from .status import Status

T_MIN = -1e-4  # mm; sequential surfaces may touch (the stop on a lens vertex)


@dataclass
class TraceResult:
    """Where traced rays end: final points, directions and statuses, and every surface point when asked for."""
    position: np.ndarray   # (N, 3) final point (retina hit, or on the anterior cornea)
    direction: np.ndarray  # (N, 3) final unit direction
    status: np.ndarray     # (N,) int32 Status
    path: np.ndarray | None = None  # (steps + 1, N, 3) every surface point, if asked for
    # (steps, N) optical path (integral of n ds, mm) of each gradient-index segment of the
    # path, NaN for homogeneous segments (n |path[k+1] - path[k]|; retinacl.wavefront)
    segment_opl: np.ndarray | None = None

    @property
    def ok(self) -> np.ndarray:
        return self.status == Status.OK


def _normalize(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _order(n_rows: int, reverse: bool):
    return list(range(n_rows - 2, -1, -1)) if reverse else list(range(n_rows))


def _lane_indices(surfaces, wavelength_nm, n):
    """(n_before, n_after, scale, shift) per ray and row from the rows' dispersion
    coefficients: homogeneous indices, and n = scale P + shift for gradient-index rows."""
    B = dispersion.basis(np.broadcast_to(np.asarray(wavelength_nm, dtype=np.float64), (n,)))
    after = B @ np.asarray(surfaces["disp_b"], dtype=np.float64).T          # (N, rows)
    scale = B @ np.asarray(surfaces["disp_a"], dtype=np.float64).T
    before = np.concatenate([np.full((n, 1), float(surfaces[0]["n_before"])), after[:, :-1]], axis=1)
    return before, after, scale, after


def _framed_intersect(p_world, d, s):
    """intersect for a decentred/tilted row: in its local frame, the hit back in eye space.
    Returns (t, status, h_local, rot) with rot the world-to-local rotation."""
    rot = np.asarray(s["rot"], dtype=np.float64).reshape(3, 3)
    offset = np.array([float(s["decenter_x"]), float(s["decenter_y"]), float(s["z_vertex"])])
    local = s.copy()
    local["decenter_x"] = local["decenter_y"] = 0.0
    pl = (p_world - offset) @ rot.T
    dl = d @ rot.T
    t, st = conicoid.intersect(pl, dl, local, t_min=T_MIN)
    return t, st, pl + t[:, None] * dl, rot, local


def _grin_index(surfaces, row, points, scale, shift):
    n, _ = grin.index_and_gradient(np.asarray(surfaces[row]["grin"], np.float64),
                                   points - [0.0, 0.0, float(surfaces[row]["z_vertex"])], scale, shift)
    return n


def trace_reference(surfaces: np.ndarray, origins, directions, reverse: bool = False, record_path: bool = False,
                    wavelength_nm=None):
    """float64 reference trace; `surfaces` is EyeModel.surface_array(). With `wavelength_nm`
    (a number or one per ray) the indices come from the rows' dispersion coefficients, as in
    the kernel's trace_eye_packet_spectral; without, from the rows' n_before / n_after.
    Gradient-index media (rows with grin_steps > 0) are crossed by retinacl.grin.propagate."""
    o = np.array(origins, dtype=np.float64, ndmin=2).copy()
    d = _normalize(np.array(directions, dtype=np.float64, ndmin=2))
    status = np.full(len(o), int(Status.OK), dtype=np.int32)
    lanes = _lane_indices(surfaces, wavelength_nm, len(o)) if wavelength_nm is not None else None
    is_grin = np.asarray(surfaces["grin_steps"]) > 0
    path = [o.copy()] if record_path else None
    segment_opl = [] if record_path else None

    def scale_shift(row, idx):
        if lanes is not None:
            return lanes[2][idx, row], lanes[3][idx, row]
        return float(surfaces[row]["grin_scale"]), float(surfaces[row]["grin_shift"])

    def homogeneous(row, idx):
        """Index of the homogeneous medium after `row` (-1: object space) for rays idx."""
        if row < 0:
            return float(surfaces[0]["n_before"])
        return lanes[1][idx, row] if lanes is not None else float(surfaces[row]["n_after"])

    for i in _order(len(surfaces), reverse):
        s = surfaces[i]
        alive = np.flatnonzero(status == Status.OK)
        seg = np.full(len(o), np.nan) if record_path else None
        if alive.size:
            vertex = np.array([0.0, 0.0, float(s["z_vertex"])])
            m_in, m_out = (i, i - 1) if reverse else (i - 1, i)   # medium travelled in, entered
            if m_in >= 0 and is_grin[m_in]:
                lo, hi = (m_in, m_in + 1)
                limit = max(float(surfaces[lo]["semi_diameter2"]), float(surfaces[hi]["semi_diameter2"]))
                o_new, d_new, n1, st, opl = grin.propagate(
                    o[alive], d[alive], surfaces[m_in], s, *scale_shift(m_in, alive), int(surfaces[m_in]["grin_steps"]),
                    lambda p, dd, t_min=T_MIN: conicoid.intersect(p, dd, s, t_min=t_min), limit)
                hit = st == Status.OK
                idx = alive[hit]
                o[idx], d[idx], n1 = o_new[hit], d_new[hit], n1[hit]
                if record_path:
                    seg[idx] = opl[hit]
                h = o[idx] - vertex
            else:
                if int(s["frame"]):
                    t, st, h_all, rot, local = _framed_intersect(o[alive], d[alive], s)
                    hit = st == Status.OK
                    idx = alive[hit]
                    h = h_all[hit]
                    o[idx] = o[idx] + t[hit, None] * d[idx]
                else:
                    p = o[alive] - vertex
                    t, st = conicoid.intersect(p, d[alive], s, t_min=T_MIN)
                    hit = st == Status.OK
                    idx = alive[hit]
                    h = p[hit] + t[hit, None] * d[idx]
                    o[idx] = h + vertex
                if lanes is None:
                    n1 = float(s["n_after"]) if reverse else float(s["n_before"])
                else:
                    n1 = homogeneous(m_in, idx)
            if int(s["kind"]) == structs.REFRACT and idx.size:
                if m_out >= 0 and is_grin[m_out]:
                    n2 = _grin_index(surfaces, m_out, o[idx], *scale_shift(m_out, idx))
                elif lanes is None:
                    n2 = float(s["n_before"]) if reverse else float(s["n_after"])
                else:
                    n2 = homogeneous(m_out, idx)
                if int(s["frame"]):       # the local normal back to eye space
                    normal = conicoid.normal(h, local) @ rot
                else:
                    normal = conicoid.normal(h, s)
                new_d, tir = refract(d[idx], normal, n1, n2)
                d[idx] = new_d
                status[idx[tir]] = Status.TIR
            status[alive[~hit]] = st[~hit]
        if record_path:
            path.append(o.copy())
            segment_opl.append(seg)
    return TraceResult(o, d, status, np.stack(path) if record_path else None,
                       np.stack(segment_opl) if record_path else None)


def trace_opencl(surfaces: np.ndarray, origins, directions, reverse: bool = False, device=None, wavelength_nm=None):
    """The same trace with the float32 kernel trace_eye_rays, or with trace_eye_rays_spectral
    when `wavelength_nm` (a number or one per ray) is given."""
    import pyopencl as cl

    from .device import build_program, get_context, kernel

    ctx, queue, _ = get_context(device)
    features = {"HAVE_ASPHERE": bool(np.any(surfaces["n_asphere"] > 0)), "HAVE_GRIN": bool(np.any(surfaces["grin_steps"] > 0)),
                "HAVE_TILT": bool(np.any(surfaces["frame"] > 0)), "HAVE_DISPERSION": True}   # trace_eye_rays_spectral
    program = build_program(["eye_trace.cl"], features, ctx=ctx)
    o = np.ascontiguousarray(np.array(origins, dtype=np.float32, ndmin=2))
    d = np.ascontiguousarray(np.array(directions, dtype=np.float32, ndmin=2))
    n = len(o)
    out_o = np.empty_like(o)
    out_d = np.empty_like(d)
    out_s = np.empty(n, dtype=np.int32)
    if n == 0:
        return TraceResult(out_o, out_d, out_s)
    mf = cl.mem_flags
    b_o = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=o)
    b_d = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=d)
    b_s = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(surfaces))
    r_o = cl.Buffer(ctx, mf.WRITE_ONLY, out_o.nbytes)
    r_d = cl.Buffer(ctx, mf.WRITE_ONLY, out_d.nbytes)
    r_s = cl.Buffer(ctx, mf.WRITE_ONLY, out_s.nbytes)
    packets = -(-n // 8)  # PACKET_WIDTH rays per work-item (kernels/packet.cl)
    tail = (np.int32(len(surfaces)), np.int32(bool(reverse)), np.int32(n), r_o, r_d, r_s)
    if wavelength_nm is None:
        kernel(program, "trace_eye_rays")(queue, (packets,), None, b_o, b_d, b_s, *tail)
    else:
        lam = np.ascontiguousarray(np.broadcast_to(np.asarray(wavelength_nm, dtype=np.float32), (n,)))
        b_l = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=lam)
        kernel(program, "trace_eye_rays_spectral")(queue, (packets,), None, b_o, b_d, b_l, b_s, *tail)
    cl.enqueue_copy(queue, out_o, r_o)
    cl.enqueue_copy(queue, out_d, r_d)
    cl.enqueue_copy(queue, out_s, r_s)
    queue.finish()
    return TraceResult(out_o.astype(np.float64), out_d.astype(np.float64), out_s)


def trace(model, origins, directions, reverse: bool = False, engine: str = "reference", device=None,
          record_path: bool = False, wavelength_nm=None) -> TraceResult:
    """Trace rays through `model` (an EyeModel) with the chosen engine, at the model's
    wavelength, at `wavelength_nm` (nm), or at one wavelength per ray ((N,) array)."""
    per_ray = wavelength_nm is not None and np.ndim(wavelength_nm) > 0
    if wavelength_nm is not None:
        model.check_wavelength(wavelength_nm)
    mono = None if per_ray else wavelength_nm
    lanes = wavelength_nm if per_ray else None
    if engine == "reference":
        return trace_reference(model.surface_array(float64=True, wavelength_nm=mono), origins, directions, reverse,
                               record_path, wavelength_nm=lanes)
    if engine == "opencl":
        surfaces = model.surface_array(wavelength_nm=mono)
        if record_path:
            raise ValueError("record_path is only available with engine='reference'")
        return trace_opencl(surfaces, origins, directions, reverse, device, wavelength_nm=lanes)
    raise ValueError(f"engine {engine!r}: choose 'reference' or 'opencl'")
