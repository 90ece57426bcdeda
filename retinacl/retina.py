"""Retina geometry and every pixel <-> retina point <-> eccentricity <-> visual angle mapping
(float64 host twin of kernels/retina.cl). No other module converts between them.

Conventions
-----------
* Eye space (mm, origin at the anterior corneal vertex, +z into the eye, +y up); the eye
  looks toward -z, so +x is the observer's right.
* Visual direction of a field point (h, v) in degrees (h to the right, v up): polar form,
  field angle theta = hypot(h, v) to the optical axis, azimuth phi = atan2(v, h),
  direction toward the object (sin theta cos phi, sin theta sin phi, -cos theta). The
  light travels along minus that (for (0, v) it is ``aim.field_direction(v)``). By
  rotational symmetry the chief ray of field angle theta lands at the retinal position
  u(theta) (the *chief-ray table*) on the opposite azimuth phi + pi (the image is
  inverted).
* Retinal position u: for a closed conicoid retina, the polar angle alpha (radians) at
  the conic's centre z_c = 1 / ((1 + Q) c) from the vertex, measured from the posterior
  pole (monotonic past the equator, where the radial distance rho is not); for a plane
  or open (Q <= -1) retina, rho (mm) from the axis. ``param_kind`` says which.
* Retina normal: unit, pointing into the eye (toward the lens; -z at the vertex).
* Pixels: continuous pixel coordinates (x, y), x to the right, y down; pixel (row i,
  column j) has its centre at (j + 0.5, i + 0.5); the image centre is (W / 2, H / 2).
* Orientation ``"upright"`` (default): the image looks like the scene (image right =
  observer's right, image up = up), i.e. image right ~ retina -x and image up ~ retina -y
  at the posterior pole. ``"retinal"``: the retina as seen from the pupil (image up ~
  retina +y; the scene appears upside down).

Projections
-----------
* Orthographic (seed Figs 3-4): the retina is projected orthographically onto the plane
  tangent to it at a centre point P0 (normal n0). Pixel (x, y) -> plane point
  q = P0 + s (x - W/2) e_right + s (H/2 - y) e_up (s = pixel size, mm) -> the first
  intersection of the line q + t n0 (t >= 0, into the eye) with the retina: the sheet
  that faces the tangent plane. When that first intersection lies outside the retina's
  extent or there is none, the pixel is RETINA_MISS (it is not looked through to a
  farther sheet). e_up is the projection of the image-up direction of eye space (-y
  upright, +y retinal) onto the tangent plane, e_right = n0 x e_up (upright) and the same
  e_right for retinal.
* Equidistant angular map (for views wider than a retinal hemisphere): degrees of visual
  field per pixel; pixel offset (a_x, a_y) from the image centre (radians) is the
  azimuthal-equidistant offset from the centre visual direction c with local axes e_x
  (observer's right) and e_y (up): d = cos|a| c + sin|a| (a_x e_x + a_y e_y) / |a|. Each
  direction maps to its chief-ray retina point through the chief-ray table.

Flat retina of the "same size"
------------------------------
``RetinaGeometry.from_model(model, flat=True)`` replaces the retina by a plane through
its vertex whose semi-diameter equals the curved retina's meridional arc length from the
posterior pole to its edge: rolled onto each other along a meridian they cover the same
retinal distance (same number of photoreceptors along a meridian). ``flat_semi_diameter_mm``
overrides it.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field

import numpy as np

from . import structs
from .conicoid import quadratic_roots
from .status import Status

f4, i4 = np.float32, np.int32
PARAM_ALPHA, PARAM_RHO = 0, 1          # meaning of the retinal position u
PARAM_NAMES = {PARAM_ALPHA: "alpha_rad", PARAM_RHO: "rho_mm"}
HIT_T_MIN = -1e-3                      # mm; the tangent-plane line may graze the centre

ORTHO_DTYPE = np.dtype([(n, f4) for n in (
    "centre_x", "centre_y", "centre_z", "right_x", "right_y", "right_z", "up_x", "up_y", "up_z",
    "normal_x", "normal_y", "normal_z", "pixel_size", "half_width", "half_height")])
ANGULAR_DTYPE = np.dtype([(n, f4) for n in (
    "dir_x", "dir_y", "dir_z", "ex_x", "ex_y", "ex_z", "ey_x", "ey_y", "ey_z",
    "rad_per_pixel", "half_width", "half_height", "table_step")] + [("table_n", i4), ("param_kind", i4)]
    + [("map_n_rho", i4), ("map_n_phi", i4), ("map_step", f4), ("map_u_max", f4)])
structs.register_struct("RetinaOrtho", ORTHO_DTYPE, defines={"RETINA_PARAM_ALPHA": PARAM_ALPHA,
                                                             "RETINA_PARAM_RHO": PARAM_RHO})
structs.register_struct("RetinaAngular", ANGULAR_DTYPE)

CHIEF_FIELD_STEP_DEG = 1.0             # aimed chief rays every degree, then PCHIP
CHIEF_FIELD_LIMIT_DEG = 89.5           # aim.py starts rays on a plane: fields below 90 deg
DEVICE_TABLE_STEP_DEG = 0.05           # resampled table for the kernel (linear interpolation)
DEVICE_INVERSE_TABLE_N = 8192         # field of u for the kernel (linear interpolation)


class RetinaError(ValueError):
    pass


def _unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


# ------------------------------------------------------------------ visual directions
def visual_direction(h_deg, v_deg):
    """Unit direction toward the object of field point (h, v) degrees (polar convention)."""
    h = np.radians(np.asarray(h_deg, dtype=np.float64))
    v = np.radians(np.asarray(v_deg, dtype=np.float64))
    theta = np.hypot(h, v)
    phi = np.arctan2(v, h)
    s = np.sin(theta)
    return np.stack([s * np.cos(phi), s * np.sin(phi), -np.cos(theta)], axis=-1)


def field_of_direction(d):
    """(h, v) degrees of unit visual directions d (inverse of :func:`visual_direction`)."""
    d = _unit(d)
    theta = np.arctan2(np.hypot(d[..., 0], d[..., 1]), -d[..., 2])
    phi = np.arctan2(d[..., 1], d[..., 0])
    return np.degrees(theta * np.cos(phi)), np.degrees(theta * np.sin(phi))


def direction_frame(c):
    """Local right/up axes (e_x, e_y) at visual direction c: e_y = +y projected, e_x = c x e_y."""
    c = _unit(c)
    up = np.array([0.0, 1.0, 0.0])
    e_y = up - np.dot(up, c) * c
    if np.linalg.norm(e_y) < 1e-9:      # looking straight up/down: use -z as "up"
        e_y = np.array([0.0, 0.0, -np.sign(c[1])])
    e_y = _unit(e_y)
    return np.cross(c, e_y), e_y


def offset_direction(c, e_x, e_y, ax, ay):
    """Azimuthal-equidistant offset (ax, ay radians) from direction c."""
    ax = np.asarray(ax, dtype=np.float64)
    ay = np.asarray(ay, dtype=np.float64)
    a = np.hypot(ax, ay)
    sinc = np.where(a > 1e-8, np.sin(a) / np.where(a > 1e-8, a, 1.0), 1.0 - a * a / 6.0)
    return (np.cos(a)[..., None] * c + (sinc * ax)[..., None] * e_x + (sinc * ay)[..., None] * e_y)


# ------------------------------------------------------------------ the chief-ray table
class Pchip:
    """Piecewise cubic Hermite interpolation preserving monotonicity (Fritsch & Carlson 1980;
    the slopes of scipy.interpolate.PchipInterpolator, Moler's pchip: weighted harmonic mean
    of the neighbouring secants inside, the three-point formula clipped at the ends); NaN
    outside [x[0], x[-1]]. Written out so that a render does not import scipy (0.5 s)."""

    def __init__(self, x, y):
        self.x = np.asarray(x, dtype=np.float64)
        self.y = np.asarray(y, dtype=np.float64)
        h = np.diff(self.x)
        delta = np.diff(self.y) / h
        d = np.zeros_like(self.y)
        if len(self.x) == 2:
            d[:] = delta[0]
        else:
            w1, w2 = 2 * h[1:] + h[:-1], h[1:] + 2 * h[:-1]
            same = (np.sign(delta[1:]) * np.sign(delta[:-1]) > 0)
            with np.errstate(divide="ignore", invalid="ignore"):
                harmonic = (w1 + w2) / (w1 / delta[:-1] + w2 / delta[1:])
            d[1:-1] = np.where(same, harmonic, 0.0)
            d[0] = self._edge(h[0], h[1], delta[0], delta[1])
            d[-1] = self._edge(h[-1], h[-2], delta[-1], delta[-2])
        self.d = d

    @staticmethod
    def _edge(h0, h1, m0, m1):
        d = ((2 * h0 + h1) * m0 - h0 * m1) / (h0 + h1)
        if np.sign(d) != np.sign(m0):
            return 0.0
        if np.sign(m0) != np.sign(m1) and abs(d) > abs(3 * m0):
            return 3 * m0
        return d

    def __call__(self, xq):
        xq = np.asarray(xq, dtype=np.float64)
        k = np.clip(np.searchsorted(self.x, xq, side="right") - 1, 0, len(self.x) - 2)
        h = self.x[k + 1] - self.x[k]
        t = (xq - self.x[k]) / h
        t2, t3 = t * t, t * t * t
        out = ((2 * t3 - 3 * t2 + 1) * self.y[k] + (t3 - 2 * t2 + t) * h * self.d[k]
               + (-2 * t3 + 3 * t2) * self.y[k + 1] + (t3 - t2) * h * self.d[k + 1])
        return np.where((xq >= self.x[0]) & (xq <= self.x[-1]), out, np.nan)


@dataclass
class ChiefRayTable:
    """Field angle (deg, object space) <-> retinal position u of the chief ray."""
    field_deg: np.ndarray
    u: np.ndarray
    param_kind: int

    def __post_init__(self):
        self.field_deg = np.asarray(self.field_deg, dtype=np.float64)
        self.u = np.asarray(self.u, dtype=np.float64)
        if len(self.field_deg) < 3:
            raise RetinaError(f"chief-ray table has only {len(self.field_deg)} entries (fields "
                              f"{self.field_deg.tolist()} deg reach the retina)")
        if not np.all(np.diff(self.u) > 0):
            k = int(np.argmin(np.diff(self.u)))
            raise RetinaError(f"chief-ray retinal position is not increasing with field angle near "
                              f"{self.field_deg[k]:.2f} deg ({PARAM_NAMES[self.param_kind]})")
        self._u_of_f = Pchip(self.field_deg, self.u)
        self._f_of_u = Pchip(self.u, self.field_deg)

    @property
    def max_field_deg(self) -> float:
        return float(self.field_deg[-1])

    def u_of_field(self, field_deg):
        """Retinal position of the chief ray of field angle(s) field_deg (NaN beyond the table)."""
        return self._u_of_f(np.asarray(field_deg, dtype=np.float64))

    def field_of_u(self, u):
        return self._f_of_u(np.asarray(u, dtype=np.float64))

    def device_table(self, step_deg: float = DEVICE_TABLE_STEP_DEG):
        """(float32 u at fields k * step, k = 0..n-1, step in radians) for the kernel."""
        n = int(math.floor(self.max_field_deg / step_deg)) + 1
        f = np.minimum(np.arange(n) * step_deg, self.max_field_deg)  # rounding must not step past the table
        return self.u_of_field(f).astype(np.float32), float(np.radians(step_deg))

    def device_inverse_table(self, n: int = DEVICE_INVERSE_TABLE_N):
        """(float32 field angle in radians at u = k * step, k = 0..n-1, step) for the kernel
        (kernels/retina_fields.cl): the field of a retina point by linear interpolation."""
        step = float(self.u[-1]) / (n - 1)
        u = np.minimum(np.arange(n) * step, self.u[-1])
        return np.radians(self.field_of_u(u)).astype(np.float32), step


_CHIEF_CACHE: dict[str, tuple] = {}


def _fingerprint(model) -> str:
    """Key of a model's chief-ray table: its float64 surfaces, the table's grid and the source
    of the reference tracer and aiming (a change of either rebuilds)."""
    from pathlib import Path

    from . import trace64

    h = hashlib.sha1(model.surface_array(float64=True).tobytes())
    h.update(f"{CHIEF_FIELD_STEP_DEG} {CHIEF_FIELD_LIMIT_DEG}".encode())
    here = Path(__file__).parent
    for name in ("aim.py", "eye_trace.py", "conicoid.py", "refract.py", "retina.py"):
        h.update((here / name).read_bytes())
    h.update(trace64.source_fingerprint().encode())     # aiming traces on the device
    return h.hexdigest()


_AIM_CACHE: dict[str, tuple] = {}


def _aimed_chief_rays(model, fields_deg):
    """Object-space origins (on aim.START_Z_MM) of the chief rays, and whether aiming
    converged; cached by the surfaces in front of the retina (a flat retina reuses them)."""
    from .aim import aim, field_direction

    fields_deg = np.asarray(fields_deg, dtype=np.float64)
    key = hashlib.sha1(model.surface_array(float64=True)[:-1].tobytes() + fields_deg.tobytes()).hexdigest()
    if key not in _AIM_CACHE:  # all fields aimed together: one vectorised Newton solve
        origins, ok = aim(model, field_direction(fields_deg), np.zeros((len(fields_deg), 2)))
        _AIM_CACHE[key] = (np.array(origins), np.array(ok, dtype=bool))
    return _AIM_CACHE[key]


# ------------------------------------------------------------------ the chief-ray map (eyes without symmetry)
CHIEF_MAP_AZIMUTHS = 72                 # azimuths of the 2-D chief-ray map (5 deg; Catmull-Rom, periodic)
CHIEF_MAP_KIND = "2-D chief-ray map"
CHIEF_MAP_NEWTON = 30                   # Newton steps of its inverse


def _catmull_rom_weights(t):
    t = np.asarray(t, dtype=np.float64)
    t2, t3 = t * t, t * t * t
    return np.stack([0.5 * (-t + 2 * t2 - t3), 0.5 * (2 - 5 * t2 + 3 * t3), 0.5 * (t + 4 * t2 - 3 * t3),
                     0.5 * (t3 - t2)], axis=-1)


@dataclass
class PolarMap:
    """A smooth 2-vector function of the polar coordinates (rho >= 0, phi) of a plane, tabulated
    at rho_i = i step (i < n_rho) and phi_j = j 2 pi / n_phi (n_phi even): bicubic Catmull-Rom
    interpolation, in rho with the ghost knot v(-rho, phi) = v(rho, phi + pi) (the function is
    smooth through the pole, where every phi_j holds the same value) and periodic in phi;
    defined where rho <= edge(phi) (linear in phi between the n_phi edge values; nodes past
    the edge hold extrapolated values so that the stencils near it stay smooth). Host twin of
    retina_polar_map in kernels/retina.cl."""
    step: float
    values: np.ndarray          # (n_rho, n_phi, 2)
    edge: np.ndarray            # (n_phi,) rho of the domain's edge at phi_j

    @property
    def n_rho(self) -> int:
        return self.values.shape[0]

    @property
    def n_phi(self) -> int:
        return self.values.shape[1]

    def edge_at(self, phi):
        f = np.mod(np.asarray(phi, dtype=np.float64), 2 * math.pi) / (2 * math.pi / self.n_phi)
        j = np.floor(f).astype(np.int64)
        t = f - j
        j = j % self.n_phi
        return (1 - t) * self.edge[j] + t * self.edge[(j + 1) % self.n_phi]

    def __call__(self, rho, phi):
        """(values (..., 2), inside) at polar coordinates (rho, phi)."""
        rho = np.asarray(rho, dtype=np.float64)
        phi = np.asarray(phi, dtype=np.float64)
        n_rho, n_phi = self.n_rho, self.n_phi
        f = rho / self.step
        i = np.clip(np.floor(f).astype(np.int64), 0, n_rho - 2)
        tr = f - i
        g = np.mod(phi, 2 * math.pi) / (2 * math.pi / n_phi)
        j = np.floor(g).astype(np.int64)
        tp = g - j
        wr, wp = _catmull_rom_weights(tr), _catmull_rom_weights(tp)
        out = np.zeros(np.shape(rho) + (2,))
        for a in range(4):
            ii = i + a - 1
            ghost = ii < 0                       # v(-rho_1, phi) = v(rho_1, phi + pi)
            ii = np.where(ghost, 1, np.minimum(ii, n_rho - 1))
            for b in range(4):
                jj = (j + b - 1 + np.where(ghost, n_phi // 2, 0)) % n_phi
                out += (wr[..., a] * wp[..., b])[..., None] * self.values[ii, jj]
        return out, rho <= self.edge_at(phi)

    def device_array(self) -> np.ndarray:
        """float32 values (n_rho n_phi 2, rho-major) then the n_phi edge values."""
        return np.concatenate([self.values.ravel(), self.edge]).astype(np.float32)


def _fill_past_edge(values, ok):
    """Nodes past the last good one of each azimuth: linear extrapolation along rho from the
    last two good nodes (in place on (n_rho, n_phi, 2))."""
    n_rho = values.shape[0]
    for j in range(values.shape[1]):
        good = np.flatnonzero(ok[:, j])
        last = good[-1] if len(good) else 0
        if last < 1:
            raise RetinaError(f"chief-ray map: no chief ray of azimuth {360.0 * j / values.shape[1]:g} deg reaches "
                              f"the retina beyond the axis")
        slope = values[last, j] - values[last - 1, j]
        for i in range(last + 1, n_rho):
            values[i, j] = values[last, j] + (i - last) * slope


@dataclass
class ChiefRayMap:
    """Field direction <-> retina point of the chief rays (through the centre of the pupil) of
    an eye without rotational symmetry: a map of the plane of field points (h, v) (the
    azimuthal-equidistant coordinates of the visual direction, retinacl's convention) onto the
    retina's chart w = u (cos phi_r, sin phi_r) (u the retinal position at azimuth phi_r).
    forward: polar grid of field points, rho = field angle (radians, 1 deg steps), values w;
    inverse: polar grid of the chart, rho = u, values (h, v) degrees, by Newton's method on
    the forward interpolant. Both PolarMaps (bicubic); the forward edge is the field angle,
    per azimuth, past which the chief ray no longer reaches the retina (bisected), the
    inverse edge that curve's image."""
    forward: PolarMap
    inverse: PolarMap
    param_kind: int

    @property
    def max_field_deg(self) -> float:
        return float(np.degrees(np.max(self.forward.edge)))

    def w_of_direction(self, d):
        """(w (..., 2), inside) of unit visual directions d (toward the object)."""
        d = _unit(d)
        theta = np.arctan2(np.hypot(d[..., 0], d[..., 1]), -d[..., 2])
        return self.forward(theta, np.arctan2(d[..., 1], d[..., 0]))

    def field_of_param(self, u, radial):
        """((h, v) degrees (..., 2), inside) of the chief rays landing at (u, radial)."""
        return self.inverse(u, np.arctan2(radial[..., 1], radial[..., 0]))

    @classmethod
    def build(cls, geometry: "RetinaGeometry", n_phi: int = CHIEF_MAP_AZIMUTHS) -> "ChiefRayMap":
        from .aim import aim
        from .eye_trace import trace

        model = geometry.model
        step = math.radians(CHIEF_FIELD_STEP_DEG)
        theta = np.arange(0.0, 90.0 + 1e-9, CHIEF_FIELD_STEP_DEG)
        phi = np.arange(n_phi) * (2 * math.pi / n_phi)

        def land(theta_deg, phi_rad):
            """w and success of the chief rays of field angles theta (deg) at azimuths phi."""
            th, ph = np.broadcast_arrays(np.asarray(theta_deg, np.float64), np.asarray(phi_rad, np.float64))
            d = -visual_direction(th * np.cos(ph), th * np.sin(ph)).reshape(-1, 3)     # the light's direction
            o, conv = aim(model, d, np.zeros((len(d), 2)))
            res = trace(model, o, d)
            u, radial = geometry.param_of_point(res.position)
            ok = conv & res.ok & (th.ravel() <= CHIEF_FIELD_LIMIT_DEG)
            return (u[:, None] * radial).reshape(th.shape + (2,)), ok.reshape(th.shape)

        w, ok = land(theta[:, None], phi[None, :])
        ok = np.cumprod(ok, axis=0).astype(bool)                        # up to the first failure
        if not ok[1].all():
            raise RetinaError(f"{model.source}: chief rays 1 deg off the axis miss the retina at some azimuth")
        last = ok.sum(axis=0) - 1                                         # last good node per azimuth
        lo, hi = theta[last], np.minimum(theta[np.minimum(last + 1, len(theta) - 1)], CHIEF_FIELD_LIMIT_DEG)
        for _ in range(8):                                                # the edge of the field, bisected
            mid = 0.5 * (lo + hi)
            _, okm = land(mid, phi)
            lo, hi = np.where(okm, mid, lo), np.where(okm, hi, mid)
        _fill_past_edge(w, ok)
        forward = PolarMap(step, w, np.radians(lo))
        # the inverse: the chart's polar grid, to the farthest landing point of the field's edge
        dense_phi = np.linspace(0.0, 2 * math.pi, 8 * n_phi, endpoint=False)
        b, _ = forward(forward.edge_at(dense_phi) * (1 - 1e-9), dense_phi)     # the edge's image, a closed curve
        b_u, b_phi = np.hypot(b[:, 0], b[:, 1]), np.mod(np.arctan2(b[:, 1], b[:, 0]), 2 * math.pi)
        order = np.argsort(b_phi)
        b_u, b_phi = b_u[order], b_phi[order]
        inv_edge = np.interp(phi, np.concatenate([b_phi - 2 * math.pi, b_phi, b_phi + 2 * math.pi]),
                             np.tile(b_u, 3))
        n_u = len(theta)
        u_step = float(np.max(b_u)) / (n_u - 3)
        U, P = np.meshgrid(np.arange(n_u) * u_step, phi, indexing="ij")
        target = np.stack([U * np.cos(P), U * np.sin(P)], -1).reshape(-1, 2)
        f_deg = _invert(forward, target, geometry.param_kind)
        good = np.cumprod(np.all(np.isfinite(f_deg), axis=-1).reshape(n_u, n_phi), axis=0).astype(bool)
        inside = U <= inv_edge[None, :]
        if np.any(inside & ~good):
            i, j = np.argwhere(inside & ~good)[0]
            raise RetinaError(f"{model.source}: the chief-ray map cannot be inverted at retinal position "
                              f"{U[i, j]:.4f} ({PARAM_NAMES[geometry.param_kind]}), azimuth {np.degrees(phi[j]):g} deg")
        values = np.where(good[..., None], f_deg.reshape(n_u, n_phi, 2), 0.0)
        _fill_past_edge(values, good)
        return cls(forward, PolarMap(u_step, values, inv_edge), geometry.param_kind)


def _invert(forward: PolarMap, target, param_kind):
    """Field points (h, v) degrees (N, 2) whose forward map is the chart points target (N, 2):
    Newton's method with a central-difference Jacobian, from the radially symmetric guess
    (the azimuth-averaged u(theta), the azimuth opposite); NaN where it does not converge."""
    u_mean = np.mean(np.hypot(forward.values[..., 0], forward.values[..., 1]), axis=1)
    theta = np.arange(forward.n_rho) * forward.step
    ut = np.hypot(target[:, 0], target[:, 1])
    g_theta = np.interp(ut, u_mean, theta)
    g_phi = np.arctan2(-target[:, 1], -target[:, 0])
    x = np.degrees(np.stack([g_theta * np.cos(g_phi), g_theta * np.sin(g_phi)], -1))    # (h, v) degrees

    def F(x):
        th = np.radians(np.hypot(x[:, 0], x[:, 1]))
        return forward(th, np.arctan2(x[:, 1], x[:, 0]))[0]

    h = 1e-5
    for _ in range(CHIEF_MAP_NEWTON):
        f = F(x) - target
        jx = (F(x + [h, 0.0]) - F(x - [h, 0.0])) / (2 * h)
        jy = (F(x + [0.0, h]) - F(x - [0.0, h])) / (2 * h)
        det = jx[:, 0] * jy[:, 1] - jy[:, 0] * jx[:, 1]
        det = np.where(np.abs(det) > 1e-300, det, 1e-300)
        dx = (jy[:, 1] * f[:, 0] - jy[:, 0] * f[:, 1]) / det
        dy = (-jx[:, 1] * f[:, 0] + jx[:, 0] * f[:, 1]) / det
        x = x - np.stack([dx, dy], -1)
    err = np.hypot(*(F(x) - target).T)
    return np.where((err < 1e-9)[:, None], x, np.nan)


# ------------------------------------------------------------------ geometry
@dataclass
class RetinaGeometry:
    """The retina surface of a model (or its flat stand-in) and its chief-ray table (a
    rotationally symmetric eye) or 2-D chief-ray map (an eye with a decentred or tilted
    surface or pupil: ``asymmetric``)."""
    model: object                   # EyeModel whose retina is this one (traced by the renderer)
    flat: bool
    surface: np.ndarray = field(repr=False)   # float64 SURFACE record of the retina (last row)
    _table: ChiefRayTable | None = field(default=None, repr=False)
    _map: ChiefRayMap | None = field(default=None, repr=False)

    @classmethod
    def from_model(cls, model, flat: bool = False, flat_semi_diameter_mm: float | None = None):
        if flat:
            sd = flat_semi_diameter_mm if flat_semi_diameter_mm is not None else retina_arc_length_mm(model)
            if not (sd > 0 and math.isfinite(sd)):
                raise RetinaError(f"{model.source}: flat retina semi-diameter {sd!r} mm must be positive")
            model = model.with_flat_retina(sd)
        return cls(model=model, flat=flat, surface=model.surface_array(float64=True)[-1])

    # -------------------------------------------------------------- surface data
    @property
    def c(self) -> float:
        return float(self.surface["c"])

    @property
    def conic(self) -> float:
        return float(self.surface["conic"])

    @property
    def z_vertex(self) -> float:
        return float(self.surface["z_vertex"])

    @property
    def closed(self) -> bool:
        return self.c != 0.0 and (1.0 + self.conic) > 0.0

    @property
    def param_kind(self) -> int:
        return PARAM_ALPHA if self.closed else PARAM_RHO

    @property
    def z_centre(self) -> float:
        """Local z (from the vertex) of the conic's centre (closed retinas)."""
        return 1.0 / ((1.0 + self.conic) * self.c)

    def on_retina(self, h):
        """Whether local points h (relative to the vertex, on the conicoid) lie within the retina."""
        h = np.asarray(h, dtype=np.float64)
        x, y, z = h[..., 0], h[..., 1], h[..., 2]
        cos_extent = float(self.surface["cos_extent"])
        if self.closed and cos_extent > -1.5:
            dz = z - self.z_centre
            length = np.sqrt(x * x + y * y + dz * dz)
            return -dz * np.sign(self.z_centre) / np.maximum(length, 1e-300) >= cos_extent
        return ((1.0 + self.conic) * self.c * z < 1.0) & (x * x + y * y <= float(self.surface["semi_diameter2"]))

    def normal(self, points):
        """Unit retina normal (into the eye) at eye-space points on the retina."""
        h = np.asarray(points, dtype=np.float64) - [0.0, 0.0, self.z_vertex]
        c, q = self.c, self.conic
        n = np.stack([c * h[..., 0], c * h[..., 1], (1.0 + q) * c * h[..., 2] - 1.0], axis=-1)
        return _unit(n)

    def point_from_param(self, u, radial):
        """Eye-space retina point at retinal position u along the unit radial direction
        `radial` (..., 2) (x, y) from the axis, and its normal."""
        u = np.asarray(u, dtype=np.float64)
        radial = np.asarray(radial, dtype=np.float64)
        c, q = self.c, self.conic
        if self.closed:
            s, co = np.sin(u), np.cos(u)
            length = 1.0 / (abs(c) * np.sqrt((1.0 + q) * (s * s + (1.0 + q) * co * co)))
            rho = length * s
            z = self.z_centre - np.sign(self.z_centre) * length * co
        else:
            rho = u
            root = np.sqrt(np.maximum(1.0 - (1.0 + q) * c * c * rho * rho, 0.0))
            z = c * rho * rho / (1.0 + root)
        p = np.stack([rho * radial[..., 0], rho * radial[..., 1], z + self.z_vertex], axis=-1)
        return p, self.normal(p)

    def param_of_point(self, points):
        """(u, unit radial direction (..., 2)) of eye-space retina points."""
        p = np.asarray(points, dtype=np.float64)
        rho = np.hypot(p[..., 0], p[..., 1])
        safe = np.where(rho > 0, rho, 1.0)
        radial = np.stack([np.where(rho > 0, p[..., 0] / safe, 1.0), np.where(rho > 0, p[..., 1] / safe, 0.0)], -1)
        if self.closed:
            dz = (p[..., 2] - self.z_vertex) - self.z_centre
            u = np.arctan2(rho, -dz * np.sign(self.z_centre))
        else:
            u = rho
        return u, radial

    def max_param(self) -> float:
        """u at the retina's edge."""
        cos_extent = float(self.surface["cos_extent"])
        if self.closed and cos_extent > -1.5:
            return math.acos(cos_extent)
        if self.closed:
            return math.pi
        return math.sqrt(float(self.surface["semi_diameter2"]))

    # -------------------------------------------------------------- chief rays
    @property
    def asymmetric(self) -> bool:
        """Whether the eye lacks rotational symmetry (its chief rays need the 2-D map)."""
        if self._map is not None:
            return True
        return self._table is None and self.model is not None and self.model.asymmetry() is not None

    @property
    def max_field_deg(self) -> float:
        """The largest field angle whose chief ray reaches the retina (at some azimuth)."""
        return self.chief_map.max_field_deg if self.asymmetric else self.chief_rays.max_field_deg

    @property
    def chief_map(self) -> ChiefRayMap:
        """The 2-D chief-ray map of an eye without rotational symmetry, cached like chief_rays
        ($RETINACL_CACHE_DIR/chief_ray_map)."""
        if self._map is None:
            if not self.asymmetric:
                raise RetinaError(f"{self.model.source}: a rotationally symmetric eye has a chief-ray table, no 2-D map")
            key = _fingerprint(self.model) + f"-map{CHIEF_MAP_AZIMUTHS}"
            if key not in _CHIEF_CACHE:
                from . import cache
                from .resources import cache_dir

                path = cache_dir("chief_ray_map") / f"{hashlib.sha1(key.encode()).hexdigest()}.npz"
                names = ("f_step", "f_values", "f_edge", "i_step", "i_values", "i_edge")
                a = cache.load_npz(path, names)
                if a is None:
                    m = ChiefRayMap.build(self)
                    a = dict(zip(names, (m.forward.step, m.forward.values, m.forward.edge, m.inverse.step,
                                         m.inverse.values, m.inverse.edge)))
                    cache.save_npz(path, **a)
                _CHIEF_CACHE[key] = ChiefRayMap(PolarMap(float(a["f_step"]), a["f_values"], a["f_edge"]),
                                                PolarMap(float(a["i_step"]), a["i_values"], a["i_edge"]),
                                                self.param_kind)
            self._map = _CHIEF_CACHE[key]
        return self._map

    @property
    def chief_rays(self) -> ChiefRayTable:
        """Field angle <-> retinal position of chief rays (aim + forward reference trace),
        cached per model in memory and on disk ($RETINACL_CACHE_DIR/chief_rays, healing:
        retinacl.cache). Rotationally symmetric eyes only (else chief_map)."""
        if self.asymmetric:
            asym = self.model.asymmetry()
            raise RetinaError(f"{self.model.source}: [[surface]] {asym[0]!r}: key {asym[1]!r} = {asym[2]!r}: an eye "
                              f"without rotational symmetry has a 2-D chief-ray map (chief_map), not a table of "
                              f"field angle")
        if self._table is None:
            key = _fingerprint(self.model)
            if key not in _CHIEF_CACHE:
                from . import cache
                from .resources import cache_dir

                path = cache_dir("chief_rays") / f"{key}.npz"
                arrays = cache.load_npz(path, ("field_deg", "u"))   # an unreadable entry: removed, a miss
                if arrays is None:
                    f, u, _ = self._build_chief_table()
                    arrays = {"field_deg": f, "u": u}
                    cache.save_npz(path, **arrays)
                _CHIEF_CACHE[key] = (arrays["field_deg"], arrays["u"], self.param_kind)
            f, u, kind = _CHIEF_CACHE[key]
            self._table = ChiefRayTable(f, u, kind)
        return self._table

    def _trace_chief(self, fields_deg):
        from .aim import field_direction
        from .eye_trace import trace

        fields_deg = np.atleast_1d(np.asarray(fields_deg, dtype=np.float64))
        origins, conv = _aimed_chief_rays(self.model, fields_deg)
        res = trace(self.model, origins, field_direction(fields_deg))
        ok = conv & res.ok
        u, _ = self.param_of_point(res.position)
        return u, ok

    def _build_chief_table(self):
        grid = np.arange(0.0, CHIEF_FIELD_LIMIT_DEG + 1e-9, CHIEF_FIELD_STEP_DEG)
        u, ok = self._trace_chief(grid)
        n_ok = int(np.argmin(ok)) if not ok.all() else len(ok)
        f, u = grid[:n_ok], u[:n_ok]
        if 0 < n_ok < len(grid):  # refine the edge of the field by bisection
            lo, hi = grid[n_ok - 1], grid[n_ok]
            u_lo = u[-1]
            for _ in range(8):
                mid = 0.5 * (lo + hi)
                um, okm = self._trace_chief([mid])
                if okm[0]:
                    lo, u_lo = mid, um[0]
                else:
                    hi = mid
            if lo - f[-1] > 1e-3:
                f, u = np.append(f, lo), np.append(u, u_lo)
        return f, u, self.param_kind

    def point_of_direction(self, d):
        """Chief-ray retina points, normals and statuses of unit visual directions d."""
        d = _unit(d)
        if self.asymmetric:
            w, inside = self.chief_map.w_of_direction(d)
            u = np.hypot(w[..., 0], w[..., 1])
            safe = np.where(u > 0, u, 1.0)
            radial = np.stack([np.where(u > 0, w[..., 0] / safe, 1.0), np.where(u > 0, w[..., 1] / safe, 0.0)], -1)
            miss = ~inside | (u > self.max_param())
            p, n = self.point_from_param(np.where(miss, 0.0, u), radial)
            return p, n, np.where(miss, int(Status.RETINA_MISS), int(Status.OK)).astype(np.int32)
        theta = np.degrees(np.arctan2(np.hypot(d[..., 0], d[..., 1]), -d[..., 2]))
        rr = np.hypot(d[..., 0], d[..., 1])
        safe = np.where(rr > 0, rr, 1.0)
        radial = np.stack([np.where(rr > 0, -d[..., 0] / safe, 1.0), np.where(rr > 0, -d[..., 1] / safe, 0.0)], -1)
        u = self.chief_rays.u_of_field(theta)
        miss = ~np.isfinite(u)
        p, n = self.point_from_param(np.where(miss, 0.0, u), radial)
        status = np.where(miss, int(Status.RETINA_MISS), int(Status.OK)).astype(np.int32)
        return p, n, status

    def point_of_field(self, h_deg, v_deg):
        """Chief-ray retina point, normal, status of field point (h, v) degrees."""
        return self.point_of_direction(visual_direction(h_deg, v_deg))

    def direction_of_point(self, points):
        """Visual directions (unit, toward the object) whose chief rays land on `points` (NaN beyond the table)."""
        if self.asymmetric:
            h, v = self.field_of_point(points)
            return visual_direction(h, v)
        u, radial = self.param_of_point(points)
        theta = np.radians(self.chief_rays.field_of_u(u))
        s = np.sin(theta)
        return np.stack([-s * radial[..., 0], -s * radial[..., 1], -np.cos(theta)], axis=-1)

    def field_of_point(self, points):
        """(h, v) degrees of visual field whose chief rays land on `points` (NaN beyond the map)."""
        if self.asymmetric:
            u, radial = self.param_of_point(points)
            f, inside = self.chief_map.field_of_param(u, radial)
            return np.where(inside, f[..., 0], np.nan)[()], np.where(inside, f[..., 1], np.nan)[()]   # scalars for one point
        return field_of_direction(self.direction_of_point(points))

    def eccentricity_deg(self, points):
        """Field angle (deg) of the chief ray landing on `points` (radial eccentricity in visual
        angle, from the optical axis)."""
        if self.asymmetric:
            return np.hypot(*self.field_of_point(points))
        u, _ = self.param_of_point(points)
        return self.chief_rays.field_of_u(u)

    # -------------------------------------------------------------- projections
    def _centre(self, centre_field, centre_point):
        if (centre_field is None) == (centre_point is None):
            if centre_field is None:
                centre_field = (0.0, 0.0)
            else:
                raise RetinaError("give the projection centre as centre_field (h, v) deg or centre_point, not both")
        if centre_field is not None:
            p, n, st = self.point_of_field(*centre_field)
            if st != Status.OK:
                raise RetinaError(f"centre_field {tuple(centre_field)!r} deg: its chief ray does not reach the retina "
                                  f"(chief rays reach up to {self.max_field_deg:.2f} deg)")
            return p, n, tuple(float(x) for x in centre_field)
        point = np.asarray(centre_point, dtype=np.float64)
        u, radial = self.param_of_point(point)
        p, n = self.point_from_param(u, radial)
        if np.linalg.norm(p - point) > 1e-3:
            raise RetinaError(f"centre_point {point.tolist()!r} mm is {np.linalg.norm(p - point):.3g} mm off the retina")
        if not self.on_retina(p - [0, 0, self.z_vertex]):
            raise RetinaError(f"centre_point {point.tolist()!r} mm lies outside the retina's extent")
        return p, n, None

    def orthographic(self, width: int, height: int | None = None, fov_mm: float | None = None,
                     fov_deg: float | None = None, centre_field=None, centre_point=None,
                     orientation: str = "upright") -> "OrthographicProjection":
        """Orthographic projection onto the plane tangent at the centre; the image is
        `fov_mm` wide on that plane, or `fov_deg` of visual field wide (the distance on the
        plane between the chief-ray points of the centre direction +- fov_deg / 2 along the
        image's horizontal)."""
        width, height = _size(width, height)
        _orientation(orientation)
        p0, n0, field0 = self._centre(centre_field, centre_point)
        sign = 1.0 if orientation == "upright" else -1.0
        up_world = np.array([0.0, -sign, 0.0])
        e_up = up_world - np.dot(up_world, n0) * n0
        if np.linalg.norm(e_up) < 1e-9:  # centre on the equator at +-y: the meridian runs along z
            e_up = np.array([0.0, 0.0, math.copysign(1.0, p0[1])]) * sign
        e_up = _unit(e_up)
        e_right = np.cross(n0, e_up) * sign
        if (fov_mm is None) == (fov_deg is None):
            raise RetinaError(f"give exactly one of fov_mm ({fov_mm!r}) and fov_deg ({fov_deg!r})")
        if fov_deg is not None:
            if not 0 < fov_deg < 360:
                raise RetinaError(f"fov_deg {fov_deg!r} must be in (0, 360)")
            c = self.direction_of_point(p0) if field0 is None else visual_direction(*field0)
            e_x, e_y = direction_frame(c)
            a = math.radians(fov_deg) / 2
            ends = offset_direction(c, e_x, e_y, np.array([-a, a]), np.zeros(2))
            pts, _, st = self.point_of_direction(ends)
            if np.any(st != Status.OK):
                raise RetinaError(f"fov_deg {fov_deg!r}: the chief rays of the image edges miss the retina "
                                  f"(they reach {self.max_field_deg:.2f} deg from the axis)")
            fov_mm = float(abs(np.dot(pts[1] - pts[0], e_right)))
        if not (fov_mm > 0 and math.isfinite(fov_mm)):
            raise RetinaError(f"fov_mm {fov_mm!r} must be positive and finite")
        return OrthographicProjection(self, width, height, p0, n0, e_right, e_up, fov_mm / width, orientation,
                                      field0, fov_deg)

    def equidistant(self, width: int, height: int | None = None, fov_deg: float = 180.0, centre_field=(0.0, 0.0),
                    orientation: str = "upright") -> "EquidistantMap":
        """Equidistant angular map: fov_deg of visual field across the image width."""
        width, height = _size(width, height)
        _orientation(orientation)
        if not 0 < fov_deg <= 360:
            raise RetinaError(f"fov_deg {fov_deg!r} must be in (0, 360]")
        c = visual_direction(*centre_field)
        e_x, e_y = direction_frame(c)
        return EquidistantMap(self, width, height, c, e_x, e_y, math.radians(fov_deg) / width, orientation,
                              tuple(float(x) for x in centre_field), fov_deg)

    def to_dict(self) -> dict:
        """The retina surface, with what from_dict needs to rebuild the mapping (strict JSON:
        a plane's radius is None, curvature 0)."""
        cos_extent = float(self.surface["cos_extent"])
        sd2 = float(self.surface["semi_diameter2"])
        d = {"flat": self.flat, "shape": "plane" if self.c == 0 else "conicoid",
             "radius_mm": None if self.c == 0 else 1.0 / self.c, "curvature_per_mm": self.c, "conic": self.conic,
             "z_vertex_mm": self.z_vertex, "param": PARAM_NAMES[self.param_kind], "max_param": self.max_param(),
             "cos_extent": cos_extent if cos_extent > -1.5 else None,
             "semi_diameter_mm": math.sqrt(sd2) if math.isfinite(sd2) else None}
        if cos_extent > -1.5:
            d["extent_deg"] = math.degrees(math.acos(cos_extent))
        return d

    @classmethod
    def from_dict(cls, d: dict, chief_ray_table: dict, model=None) -> "RetinaGeometry":
        """The mapping part of a geometry from to_dict() and a projection's chief_ray_table
        metadata (no eye model: enough to convert pixels, retina points and visual angles). An
        eye without rotational symmetry needs its (configured) model: its 2-D chief-ray map is
        rebuilt from it and checked against the metadata's fingerprint."""
        from .structs import SURFACE_DTYPE, RETINA, float64_twin

        if chief_ray_table.get("kind") == CHIEF_MAP_KIND:
            if model is None:
                raise RetinaError("the image's eye has no rotational symmetry: its chief-ray map is rebuilt from the "
                                  "eye model, and none was given")
            sd = d.get("semi_diameter_mm")
            geo = cls.from_model(model, flat=bool(d["flat"]), flat_semi_diameter_mm=sd if d["flat"] else None)
            if _fingerprint(geo.model) != chief_ray_table["fingerprint"]:
                raise RetinaError(f"eye model {model.source}: its surfaces are not those of the image's eye (chief-ray "
                                  f"map fingerprint {chief_ray_table['fingerprint'][:12]}...)")
            return geo

        surface = np.zeros((), float64_twin(SURFACE_DTYPE))
        surface["c"], surface["conic"], surface["z_vertex"] = d["curvature_per_mm"], d["conic"], d["z_vertex_mm"]
        sd = d.get("semi_diameter_mm")
        surface["semi_diameter2"] = math.inf if sd is None else sd * sd
        surface["cos_extent"] = -2.0 if d.get("cos_extent") is None else d["cos_extent"]
        surface["kind"] = RETINA
        geo = cls(model=None, flat=bool(d["flat"]), surface=surface)
        kind = PARAM_ALPHA if chief_ray_table["param"] == PARAM_NAMES[PARAM_ALPHA] else PARAM_RHO
        geo._table = ChiefRayTable(np.array(chief_ray_table["field_deg"]), np.array(chief_ray_table["u"]), kind)
        return geo


def retina_arc_length_mm(model, n: int = 4001) -> float:
    """Meridional arc length of the model's retina from the posterior pole to its edge."""
    geo = RetinaGeometry.from_model(model)
    u = np.linspace(0.0, geo.max_param(), n)
    p, _ = geo.point_from_param(u, np.stack([np.ones(n), np.zeros(n)], -1))
    return float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=-1)))


def _size(width, height):
    height = width if height is None else height
    for name, v in (("width", width), ("height", height)):
        if not (isinstance(v, (int, np.integer)) and v > 0):
            raise RetinaError(f"image {name} {v!r} must be a positive integer")
    return int(width), int(height)


def _orientation(orientation):
    if orientation not in ("upright", "retinal"):
        raise RetinaError(f"orientation {orientation!r}: choose 'upright' or 'retinal'")


def pixel_centres(width, height):
    """Continuous coordinates (x, y) of every pixel centre, shape (height, width, 2)."""
    x, y = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    return np.stack([x, y], axis=-1)


# ------------------------------------------------------------------ orthographic
@dataclass
class OrthographicProjection:
    """Pixels on the plane tangent to the retina at the image centre, projected orthographically."""
    geometry: RetinaGeometry
    width: int
    height: int
    centre: np.ndarray
    normal: np.ndarray
    right: np.ndarray
    up: np.ndarray
    pixel_size_mm: float
    orientation: str
    centre_field_deg: tuple | None = None
    fov_deg: float | None = None

    @property
    def fov_mm(self) -> float:
        return self.pixel_size_mm * self.width

    def plane_point(self, pixel):
        """Tangent-plane points of continuous pixel coordinates (..., 2)."""
        pixel = np.asarray(pixel, dtype=np.float64)
        x = (pixel[..., 0] - 0.5 * self.width) * self.pixel_size_mm
        y = (0.5 * self.height - pixel[..., 1]) * self.pixel_size_mm
        return self.centre + x[..., None] * self.right + y[..., None] * self.up

    def retina_points(self, pixel):
        """(points, normals, status) on the retina of continuous pixel coordinates (..., 2)."""
        q = self.plane_point(pixel)
        return project_to_retina(self.geometry, q, self.normal)

    def pixel_of_point(self, points):
        """Continuous pixel coordinates of eye-space points projected onto the tangent plane."""
        r = np.asarray(points, dtype=np.float64) - self.centre
        x = np.sum(r * self.right, axis=-1) / self.pixel_size_mm + 0.5 * self.width
        y = 0.5 * self.height - np.sum(r * self.up, axis=-1) / self.pixel_size_mm
        return np.stack([x, y], axis=-1)

    def field_of_pixel(self, pixel):
        """(h, v) degrees of visual field (right, up) of continuous pixel coordinates (..., 2):
        the chief-ray field of the retina point each maps to (NaN off the retina)."""
        points, _, status = self.retina_points(pixel)
        h, v = self.geometry.field_of_point(points)
        off = status != Status.OK
        return np.where(off, np.nan, h), np.where(off, np.nan, v)

    def pixel_of_field(self, h_deg, v_deg):
        """Continuous pixel coordinates (..., 2) of field points (h, v) degrees: the pixel whose
        retina point is the chief-ray image of (h, v) (NaN where that misses the retina or
        lies on a sheet this projection does not see)."""
        points, _, status = self.geometry.point_of_field(h_deg, v_deg)
        pixel = self.pixel_of_point(points)
        back, _, st = self.retina_points(pixel)
        good = (status == Status.OK) & (st == Status.OK) & (np.linalg.norm(back - points, axis=-1) < 1e-6)
        return np.where(good[..., None], pixel, np.nan)

    def to_struct(self) -> np.ndarray:
        s = np.zeros((), ORTHO_DTYPE)
        for name, v in (("centre", self.centre), ("right", self.right), ("up", self.up), ("normal", self.normal)):
            for k, axis in enumerate("xyz"):
                s[f"{name}_{axis}"] = v[k]
        s["pixel_size"], s["half_width"], s["half_height"] = self.pixel_size_mm, 0.5 * self.width, 0.5 * self.height
        return s

    def metadata(self) -> dict:
        mid = np.array([0.5 * self.width, 0.5 * self.height])
        px = [mid + [-0.5, 0], mid + [0.5, 0], mid + [0, -0.5], mid + [0, 0.5]]
        pts, _, st = self.retina_points(np.array(px))
        arcmin = _angle_arcmin(self.geometry, pts, st)
        return {
            "projection": "orthographic", "width": self.width, "height": self.height,
            "orientation": self.orientation, "retina": self.geometry.to_dict(),
            "centre_point_mm": self.centre.tolist(), "centre_normal": self.normal.tolist(),
            "centre_field_deg": (list(self.centre_field_deg) if self.centre_field_deg is not None
                                 else list(self.geometry.field_of_point(self.centre))),
            "plane_right": self.right.tolist(), "plane_up": self.up.tolist(),
            "fov_mm": self.fov_mm, "fov_deg": self.fov_deg,
            "pixel_size_mm": self.pixel_size_mm, "pixel_size_arcmin": arcmin,
            "mapping": "q = centre + pixel_size*((x - width/2)*plane_right + (height/2 - y)*plane_up); "
                       "retina point = first hit of q + t*centre_normal (t >= 0) with the retina; "
                       "pixel centres at (j + 0.5, i + 0.5)",
            "chief_ray_table": _table_dict(self.geometry),
        }


def _angle_arcmin(geometry, pts, st):
    """(horizontal, vertical) arcmin between the chief-ray directions of point pairs (0,1), (2,3)."""
    if np.any(st != Status.OK):
        return [None, None]
    d = geometry.direction_of_point(pts)
    out = []
    for a, b in ((0, 1), (2, 3)):
        cosang = np.clip(np.dot(d[a], d[b]), -1.0, 1.0)
        out.append(float(np.degrees(np.arctan2(np.linalg.norm(np.cross(d[a], d[b])), cosang)) * 60.0))
    return out


def _table_dict(geometry) -> dict:
    if geometry.asymmetric:
        m = geometry.chief_map
        return {"kind": CHIEF_MAP_KIND, "param": PARAM_NAMES[m.param_kind], "azimuths": m.forward.n_phi,
                "field_step_deg": math.degrees(m.forward.step), "interpolation": "bicubic Catmull-Rom (polar)",
                "max_field_deg": m.max_field_deg, "edge_field_deg": np.degrees(m.forward.edge).tolist(),
                "fingerprint": _fingerprint(geometry.model),
                "rebuild": "from the eye model (eye_model, accommodation_D, pupil_diameter_mm): the map is "
                           "too large for the metadata"}
    t = geometry.chief_rays
    return {"field_deg": t.field_deg.tolist(), "u": t.u.tolist(), "param": PARAM_NAMES[t.param_kind],
            "interpolation": "PCHIP", "max_field_deg": t.max_field_deg}


def project_to_retina(geometry, q, n0):
    """First intersection of the lines q + t n0 (t >= HIT_T_MIN) with the retina: the sheet
    facing the tangent plane. Returns (points, normals, status); RETINA_MISS where the line
    misses the conicoid or its first hit lies outside the retina's extent."""
    vertex = np.array([0.0, 0.0, geometry.z_vertex])
    p = np.asarray(q, dtype=np.float64) - vertex
    d = np.broadcast_to(np.asarray(n0, dtype=np.float64), p.shape)
    lo, hi, _ = quadratic_roots(p, d, geometry.c, geometry.conic)
    t = np.where(lo > HIT_T_MIN, lo, hi)
    hit = np.isfinite(t) & (t > HIT_T_MIN)
    t = np.where(hit, t, 0.0)
    h = p + t[..., None] * d
    ok = hit & geometry.on_retina(h)
    points = h + vertex
    normals = geometry.normal(points)
    status = np.where(ok, int(Status.OK), int(Status.RETINA_MISS)).astype(np.int32)
    return points, normals, status


# ------------------------------------------------------------------ equidistant
@dataclass
class EquidistantMap:
    """Pixels at equal angles of visual field from a centre direction (the equidistant angular map)."""
    geometry: RetinaGeometry
    width: int
    height: int
    centre_dir: np.ndarray
    e_x: np.ndarray
    e_y: np.ndarray
    rad_per_pixel: float
    orientation: str
    centre_field_deg: tuple
    fov_deg: float

    def visual_directions(self, pixel):
        pixel = np.asarray(pixel, dtype=np.float64)
        sign = 1.0 if self.orientation == "upright" else -1.0
        ax = (pixel[..., 0] - 0.5 * self.width) * self.rad_per_pixel
        ay = (0.5 * self.height - pixel[..., 1]) * self.rad_per_pixel * sign
        return offset_direction(self.centre_dir, self.e_x, self.e_y, ax, ay)

    def retina_points(self, pixel):
        """(points, normals, status) of the chief rays of each pixel's visual direction."""
        return self.geometry.point_of_direction(self.visual_directions(pixel))

    def field_of_pixel(self, pixel):
        """(h, v) degrees of visual field of continuous pixel coordinates (..., 2): the pixel's
        direction (NaN where its chief ray misses the retina)."""
        d = self.visual_directions(pixel)
        _, _, status = self.geometry.point_of_direction(d)
        h, v = field_of_direction(d)
        off = status != Status.OK
        return np.where(off, np.nan, h), np.where(off, np.nan, v)

    def pixel_of_field(self, h_deg, v_deg):
        """Continuous pixel coordinates (..., 2) of field points (h, v) degrees (the inverse of
        the azimuthal-equidistant offset; NaN where the chief ray misses the retina)."""
        d = visual_direction(h_deg, v_deg)
        _, _, status = self.geometry.point_of_direction(d)
        cosang = np.clip(d @ self.centre_dir, -1.0, 1.0)
        x, y = d @ self.e_x, d @ self.e_y
        r = np.hypot(x, y)
        a = np.arctan2(r, cosang)
        scale = np.where(r > 0, a / np.where(r > 0, r, 1.0), 1.0)
        sign = 1.0 if self.orientation == "upright" else -1.0
        pixel = np.stack([x * scale / self.rad_per_pixel + 0.5 * self.width,
                          0.5 * self.height - sign * y * scale / self.rad_per_pixel], axis=-1)
        return np.where((status == Status.OK)[..., None], pixel, np.nan)

    def device_table(self):
        """float32 buffer: u (retinal position) of the chief ray at field angle k * table_step
        (radians), k = 0 .. n-1; linear interpolation, RETINA_MISS beyond the last entry. An
        eye without rotational symmetry: the forward polar map of its ChiefRayMap."""
        if self.geometry.asymmetric:
            return self.geometry.chief_map.forward.device_array()
        return self.geometry.chief_rays.device_table()[0]

    def to_struct(self) -> np.ndarray:
        s = np.zeros((), ANGULAR_DTYPE)
        if self.geometry.asymmetric:
            fwd = self.geometry.chief_map.forward
            s["map_n_rho"], s["map_n_phi"], s["map_step"] = fwd.n_rho, fwd.n_phi, fwd.step
            s["map_u_max"] = self.geometry.max_param()
            table, step = np.zeros(2, np.float32), 1.0
        else:
            table, step = self.geometry.chief_rays.device_table()
        for name, v in (("dir", self.centre_dir), ("ex", self.e_x), ("ey", self.e_y)):
            for k, axis in enumerate("xyz"):
                s[f"{name}_{axis}"] = v[k]
        sign = 1.0 if self.orientation == "upright" else -1.0
        s["ey_x"], s["ey_y"], s["ey_z"] = sign * self.e_y   # orientation folded into e_y
        s["rad_per_pixel"], s["half_width"], s["half_height"] = self.rad_per_pixel, 0.5 * self.width, 0.5 * self.height
        s["table_step"], s["table_n"], s["param_kind"] = step, len(table), self.geometry.param_kind
        return s

    def metadata(self) -> dict:
        mid = np.array([0.5 * self.width, 0.5 * self.height])
        pts, _, st = self.retina_points(np.array([mid + [-0.5, 0], mid + [0.5, 0], mid + [0, -0.5], mid + [0, 0.5]]))
        mm = [float(np.linalg.norm(pts[1] - pts[0])), float(np.linalg.norm(pts[3] - pts[2]))] \
            if np.all(st == Status.OK) else [None, None]
        return {
            "projection": "equidistant", "width": self.width, "height": self.height,
            "orientation": self.orientation, "retina": self.geometry.to_dict(),
            "centre_field_deg": list(self.centre_field_deg), "centre_direction": self.centre_dir.tolist(),
            "direction_right": self.e_x.tolist(), "direction_up": self.e_y.tolist(),
            "fov_deg": self.fov_deg, "deg_per_pixel": math.degrees(self.rad_per_pixel),
            "pixel_size_arcmin": [math.degrees(self.rad_per_pixel) * 60.0] * 2,
            "pixel_size_mm": mm,
            "mapping": "a = deg_per_pixel*((x - width/2), (height/2 - y)) [y flipped for 'retinal']; "
                       "direction = cos|a| centre + sin|a| (a_x right + a_y up)/|a|; retina point = chief-ray "
                       "landing point of that direction (chief_ray_table, azimuth + 180 deg)",
            "chief_ray_table": _table_dict(self.geometry),
        }


# ------------------------------------------------------------------ pixels -> fields, both projections
def pixel_fields(projection, pixel):
    """(retina points (..., 3) mm, h, v, eccentricity (...) deg) of continuous pixel
    coordinates, NaN off the retina: the EXR's mapping channels (host twin of
    kernels/retina_fields.cl)."""
    points, _, status = projection.retina_points(pixel)
    if isinstance(projection, EquidistantMap):
        h, v = field_of_direction(projection.visual_directions(pixel))
    else:
        h, v = projection.geometry.field_of_point(points)
    off = (status != Status.OK) | ~np.isfinite(h)
    nan = lambda a: np.where(off, np.nan, a)
    return np.where(off[..., None], np.nan, points), nan(h), nan(v), nan(np.hypot(h, v))


def projection_from_metadata(meta: dict):
    """The projection of an image from its metadata (RetinalImage.metadata or an EXR's):
    pixels <-> retina points <-> visual field without the eye model."""
    p = {k[len("projection_"):]: v for k, v in meta.items() if k.startswith("projection_")}
    if not p:
        raise RetinaError("metadata has no projection_* keys: not an image rendered by retinacl")
    model = None
    if p["chief_ray_table"].get("kind") == CHIEF_MAP_KIND:
        from . import eye as eye_module

        try:
            model = eye_module.load(meta["eye_model"]).configured(accommodation=meta.get("accommodation_D"),
                                                                   pupil_mm=meta.get("pupil_diameter_mm"))
        except (OSError, ValueError, KeyError) as e:
            raise RetinaError(f"metadata eye_model {meta.get('eye_model')!r}: the image's eye has no rotational "
                              f"symmetry and its chief-ray map is rebuilt from the model, which failed: {e}") from e
    geo = RetinaGeometry.from_dict(p["retina"], p["chief_ray_table"], model)
    kind = meta.get("projection")
    arr = lambda key: np.array(p[key], dtype=np.float64)
    if kind == "orthographic":
        return OrthographicProjection(geo, int(p["width"]), int(p["height"]), arr("centre_point_mm"),
                                      arr("centre_normal"), arr("plane_right"), arr("plane_up"),
                                      float(p["pixel_size_mm"]), p["orientation"],
                                      tuple(p["centre_field_deg"]) if p.get("centre_field_deg") else None,
                                      p.get("fov_deg"))
    if kind == "equidistant":
        return EquidistantMap(geo, int(p["width"]), int(p["height"]), arr("centre_direction"), arr("direction_right"),
                              arr("direction_up"), math.radians(float(p["deg_per_pixel"])), p["orientation"],
                              tuple(p["centre_field_deg"]), float(p["fov_deg"]))
    raise RetinaError(f"metadata projection {kind!r}: expected 'orthographic' or 'equidistant'")


def mapping_program(projection, device=None, program=None):
    """A function (y0, y1) -> (6, y1 - y0, width) float32 mapping channels (retina x, y, z mm;
    h, v, eccentricity deg) of the pixel rows y0 .. y1, computed by kernels/retina_fields.cl
    (of `program` when given: the renderer's program holds it too)."""
    import pyopencl as cl

    from .device import build_program, get_context, kernel

    ctx, queue, _ = get_context(device)
    if program is None:
        program = build_program(["retina_fields.cl"], ctx=ctx)
    geo = projection.geometry
    equidistant = isinstance(projection, EquidistantMap)
    ortho = np.zeros(1, ORTHO_DTYPE) if equidistant else np.array([projection.to_struct()])
    angular = np.array([projection.to_struct()]) if equidistant else np.zeros(1, ANGULAR_DTYPE)
    table = projection.device_table() if equidistant else np.zeros(1, np.float32)
    if geo.asymmetric:      # the inverse polar map: (u, azimuth) -> (h, v) degrees
        inv = geo.chief_map.inverse
        inverse, inverse_n, step, n_phi = inv.device_array(), inv.n_rho, inv.step, inv.n_phi
    else:
        inverse, step = geo.chief_rays.device_inverse_table()
        inverse_n, n_phi = len(inverse), 0
    mf = cl.mem_flags
    buf = lambda a: cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(a))
    surface = np.zeros(1, structs.SURFACE_DTYPE)
    for name in structs.SURFACE_DTYPE.names:
        surface[name] = geo.surface[name]
    args = [np.int32(1 if equidistant else 0), buf(ortho), buf(angular), buf(table), buf(surface),
            np.int32(geo.param_kind), buf(inverse), np.int32(inverse_n), np.float32(step), np.int32(n_phi),
            np.int32(projection.width)]
    k = kernel(program, "retina_pixel_fields")

    def start(y0, y1):
        """Enqueue rows y0 .. y1; returns a function that waits for them and returns the array."""
        n = (y1 - y0) * projection.width
        out = np.empty((6, n), np.float32)
        b_out = cl.Buffer(ctx, mf.WRITE_ONLY, out.nbytes)
        items = -(-n // 8)      # 8 pixels an item; one work-group size: PoCL compiles one per size
        k(queue, (-(-items // 64) * 64,), (64,), *args, np.int32(y0 * projection.width), np.int32(n), b_out)
        event = cl.enqueue_copy(queue, out, b_out, is_blocking=False)

        def wait():
            event.wait()
            return out.reshape(6, y1 - y0, projection.width)

        return wait

    def rows(y0, y1):
        return start(y0, y1)()

    rows.start = start
    return rows
