"""Ray aiming: the object-space rays of a given direction that pass given stop points.

Because the cornea lies in front of the iris, a ray that is to cross the pupil at a
chosen point must be found iteratively. Start from the paraxial entrance pupil (the
stop's image), then Newton's method on the stop-plane crossing with a finite-difference
Jacobian, vectorised over rays (float64 traces: retinacl.trace64, on the device where it is open).
"""

from __future__ import annotations

import numpy as np

from . import trace64
from .paraxial import analyse

START_Z_MM = -2.0   # rays start on this plane in front of the cornea
NEWTON_STEPS = 25
STEP_MM = 1e-6
HOPELESS_STEPS = 3     # consecutive failed traces after which a ray is given up (not converged)
CONVERGED_MM = 1e-14   # stop-plane error (mm) at which a ray stops iterating (within ~1e-14 of 25 steps)


def field_direction(field_deg):
    """Unit direction of light from a distant object `field_deg` above the axis (+y).

    Positive field angles come from above; their image lies below the axis (y < 0)."""
    a = np.radians(np.asarray(field_deg, dtype=np.float64))
    return np.stack([np.zeros_like(a), -np.sin(a), np.cos(a)], axis=-1)


def sunflower(n: int, radius: float = 1.0):
    """n points spread uniformly over a disc's area (Vogel's spiral)."""
    k = np.arange(n) + 0.5
    r = radius * np.sqrt(k / n)
    phi = k * np.pi * (3.0 - np.sqrt(5.0))
    return np.stack([r * np.cos(phi), r * np.sin(phi)], axis=-1)


def _stop_crossing(front, z_stop, o, d):
    res = trace64.trace(front, o, d) if len(front) else None
    if res is not None:
        o, d, ok = res.position, res.direction, res.ok
    else:
        ok = np.ones(len(o), bool)
    t = (z_stop - o[:, 2]) / d[:, 2]
    return o[:, :2] + t[:, None] * d[:, :2], ok


def aim(model, direction, stop_points):
    """Origins on z = START_Z_MM of rays along `direction` ((3,), or (N, 3): one per ray)
    that cross the stop plane at `stop_points` ((N, 2), in mm, relative to the stop
    centre). Returns (origins, converged)."""
    direction = np.asarray(direction, dtype=np.float64)
    stop_points = np.asarray(stop_points, dtype=np.float64)
    n = len(stop_points)
    # one direction for every ray, or one per ray (N, 3)
    d = np.broadcast_to(direction / np.linalg.norm(direction, axis=-1, keepdims=True), (n, 3)).copy()
    surfaces = model.surface_array(float64=True)
    i_stop = model.stop_index
    front = surfaces[:i_stop]
    stop = model.stop
    z_stop = float(model.vertex_z[i_stop])
    target = stop_points + np.array(stop.decentration_mm)
    par = analyse(model)
    m = par.entrance_pupil.diameter_mm / (2 * stop.semi_diameter_mm)
    ep = np.column_stack([target * m, np.full(n, par.entrance_pupil.z_mm)])
    xy = (ep - d * ((par.entrance_pupil.z_mm - START_Z_MM) / d[:, 2])[:, None])[:, :2].copy()

    def crossing(xy, rows):
        o = np.column_stack([xy, np.full(len(rows), START_Z_MM)])
        return _stop_crossing(front, z_stop, o, d[rows])

    # Newton's method, each ray until it meets its stop point to CONVERGED_MM (quadratic
    # convergence: one more step would move it by ~1e-16 mm), or until its trace has failed
    # HOPELESS_STEPS steps in a row (it misses a surface or meets TIR: beyond the reachable
    # pupil or field, as at the chief-ray table's edge, where it once took all NEWTON_STEPS).
    live = np.arange(n)
    failed = np.zeros(n, np.int64)        # consecutive steps without a traced crossing
    # The crossing and its two finite-difference neighbours are traced in one call (rays are
    # independent: the same numbers as three calls on the same engine, a third of the per-call cost).
    for _ in range(NEWTON_STEPS):
        k = len(live)
        here = xy[live]
        f3, ok3 = crossing(np.concatenate([here, here + [STEP_MM, 0.0], here + [0.0, STEP_MM]]), np.tile(live, 3))
        f, ok, fx, fy = f3[:k], ok3[:k], f3[k:2 * k], f3[2 * k:]
        err = f - target[live]
        failed[live] = np.where(ok, 0, failed[live] + 1)
        done = (ok & (np.max(np.abs(err), axis=-1) < CONVERGED_MM)) | (failed[live] >= HOPELESS_STEPS)
        live, err, f, fx, fy = live[~done], err[~done], f[~done], fx[~done], fy[~done]
        if not len(live):
            break
        J = np.stack([(fx - f) / STEP_MM, (fy - f) / STEP_MM], axis=-1)  # J[:, i, j] = d f_i / d xy_j
        det = J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]
        det = np.where(np.abs(det) > 1e-12, det, 1e-12)
        dx = (J[:, 1, 1] * err[:, 0] - J[:, 0, 1] * err[:, 1]) / det
        dy = (-J[:, 1, 0] * err[:, 0] + J[:, 0, 0] * err[:, 1]) / det
        step = np.stack([dx, dy], axis=-1)
        step = np.where(np.isfinite(step), step, 0.0)
        xy[live] = xy[live] - np.clip(step, -2.0, 2.0)
    f, ok = crossing(xy, np.arange(n))
    converged = ok & (np.linalg.norm(f - target, axis=-1) < 1e-7)
    return np.column_stack([xy, np.full(n, START_Z_MM)]), converged
