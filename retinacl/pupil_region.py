"""The passing pupil: for every retina point, the exact set of directions through which rays
leave the eye past the iris (and the lens edges), tabulated per retinal position and
sampled so that a uniform radiance field carries no noise from the iris edge (float64 host
twin of kernels/pupil_region.cl, which builds the same table on the device).

Why exact. A sample that falls outside the passing set carries nothing; if a fraction p of
the samples does, in a ring thinner than a stratum, the relative error of a pixel of N
samples is about sqrt(p / N): 0.1 % at 16 samples needs p < 2e-5. So the region is the
passing set itself, to about 1e-6 of its radius, with no safety margin.

Where it lives: the Nusselt (projected-direction) disc of the retina point p. A direction d
(unit, into the eye) is the point q = (d . e_r, d . e_t) of the unit disc in the tangent
plane of the retina at p, with the normal n (into the eye), e_t the azimuthal tangent
(-sin phi, cos phi, 0) (phi the azimuth of p) and e_r = n x e_t; d = q_r e_r + q_t e_t +
sqrt(1 - |q|^2) n. By Nusselt's analogue the area element of q is cos(theta) d omega, so the
retinal irradiance is (seed eq. 2 in the vitreous)

    E(p) = integral over the passing set of L cos(theta) d omega = integral L dA_q,

and a sample drawn with density pdf(q) weighs L / pdf(q): uniform density would make every
sample of a uniform field weigh the same (the set's area).

Table: by rotational symmetry the set in (e_r, e_t) depends only on the retinal position u
(retinacl.retina: polar angle at the retina's centre, or the radius of a flat retina) and
is mirror-symmetric in e_t. For N_U positions u_k = k u_max / (N_U - 1) (retina point on
the +x axis) it holds an affine frame, centre c (on e_r), semi-axes a (along e_r) and b
(along e_t), and a polar residual R(psi): the boundary is c + R(psi) (a cos psi, b sin psi),
psi in [0, pi], at N_PSI angles. Built by bisection of "does this direction pass" (the
reverse eye trace): the passing interval of the e_r axis (a scan of N_SCAN points, both
ends bisected: c, a), the extent along e_t from c (b), then R at each angle; N_BISECT
halvings of brackets of at most 4 (R is about 1) give R to 2.4e-7, below the float32
tracer's own resolution (~1e-6) on the device. The passing set is star-shaped about
c (an intersection of near-convex sets: the iris's image and, past about 73 deg of field,
the lens edges' images), which the polar form needs.

Lookup and sampling (per sample, on the device): u of the sample's retina point, linear
interpolation between rows k and k + 1 (an invalid row, where nothing passes, lends its
neighbour's frame: conservative at the edge of the light), Catmull-Rom in psi (mirror ghost
knots at 0 and pi). Sample: the concentric map of the unit square gives a disc point
(r, phi); |phi| / pi becomes psi through the inverse CDF of a piecewise-linear density of
psi proportional to R(psi_j)^2 at the knots (the rows hold its cumulative trapezoid C_j
after the residual), so that the point r R(psi) (a cos psi, b sin psi) of the frame (angle
sign(phi) psi) is uniform in area up to R^2's curvature between knots; its weight
1 / pdf = a b R(psi)^2 C_last / g(psi) (g the interpolated density) is the set's area A to
~1e-5 and a uniform field's pixels carry almost no noise (measured ~1e-7..3e-6 relative
at 0-70 deg, 16 spp; 2e-4 at 80 deg where the kinks of the lens-edge vignetting are).
The map is continuous and area-preserving up to that weight, so the sequence's strata stay
strata. (Uniform angles psi with the weight pi a b R^2 would leave the R^2 variation as
noise: 0.1 % at 60 deg, ~10 % near the lens-edge kinks.) Measured interpolation error of
the boundary (navarro, 1025 x 64): < 1e-6 relative up to 60 deg, up to 2e-3 in the
vignetting past 73 deg (tests/test_pupil_region.py; benchmarks/render.py gives the blocked
fraction).

Area: A(u) = a b integral_0^pi R^2 dpsi (Simpson on the interpolant), the projected solid
angle of the passing set (E of a unit uniform field is n_v^2 A); seed eq. 3
(irradiance="approx") averages the radiance over the set with it (weights (1 / pdf) / A).

Eyes without rotational symmetry (a decentred pupil, decentred or tilted surfaces; issue 12):
the set depends on the retina point's azimuth phi too and has no mirror symmetry. The
azimuthal table (PUPIL_REGION_AZIMUTH in the kernels; header.n_az > 0) holds entries
(u_k, phi_m = m 2 pi / N_AZ) on an N_U_AZ x N_AZ grid, each built on the meridian of azimuth
phi_m in that meridian's frame (the pole too: one entry per azimuth, each in its own frame),
with a centre (c_r, c_t) off the e_r axis and R(psi) over [0, 2 pi) at N_PSI_AZ periodic
knots. Frame: the first of the lines q_t = 0, +-LINE_STEP, +-2 LINE_STEP, ... that meets the
set (N_SCAN points), the midpoint c0 of its chord, the extent along +-e_t from (c0, t0) (c_t,
b), then along +-e_r from (c0, c_t) (c_r, a), each by 5-section (N_SEARCH steps, 4 lanes a
ray); R by N_BISECT_AZ halvings. Lookup: the frame linear in u and Catmull-Rom in azimuth
(periodic: the centre moves with the azimuth as a first harmonic of amplitude ~0.3 of the
set's radius for a 0.5 mm decentration, which linear interpolation would need ~8x the
azimuths for); R (Catmull-Rom in psi), its squares at the knots and their cumulative
trapezoid C bilinear in u and azimuth (R changes little with azimuth; the same blend for R
and the sampler's density keeps the weight a b R^2 C_last / g(psi) nearly constant: a
positive, monotone blend). Where the eye has a mirror plane through the axis (a pupil
decentred along one axis: Liou-Brennan), half the azimuths are built and the others
mirrored (mirror_azimuth). Entries where nothing passes take the data of
the nearest entry of their meridian that has light (and stay flagged invalid): a point is
valid where one of its four bilinear entries is, and samples beyond the edge of the light
are blocked (conservative). The table sizes were chosen by measurement
(benchmarks/pupil_region_azimuth.py: boundary error and blocked fraction against N_U_AZ,
N_AZ, N_PSI_AZ).
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass

import numpy as np

from . import structs
from .eye_trace import trace_reference
from .retina import RetinaGeometry
from .sample import square_to_disc_polar
from .status import Status

N_U = 1025          # retinal positions (linear interpolation: < 1e-6 of the radius to 60 deg)
N_PSI = 64          # angles on [0, pi] (Catmull-Rom: < 1e-6)
N_SCAN = 256        # points of the e_r axis searched for the passing interval (the set is ~0.1 wide)
N_BISECT = 24       # halvings: R to 4 * 2^-24 = 2.4e-7 (the float32 tracer resolves ~1e-6)
R_BRACKET = 4.0     # first bracket of R (then the unit disc's edge)

# The azimuthal table (eyes without rotational symmetry): sizes measured in
# benchmarks/pupil_region_azimuth.py.
N_U_AZ = 129        # retinal positions
N_AZ = 32           # azimuths (Catmull-Rom, periodic)
N_PSI_AZ = 128      # angles on [0, 2 pi) (Catmull-Rom, periodic): the mirror-symmetric table's density
N_LINES = 9         # scan lines q_t = 0, +-LINE_STEP, ... tried until one meets the set
LINE_STEP = 0.02    # below the narrowest set's width (b ~ 0.025 for a 1 mm pupil)
N_SEARCH = 9        # 5-section steps of the frame (4 lanes a ray): 5^-9 = 5e-7 of the bracket
N_BISECT_AZ = 20    # halvings of R: 4 * 2^-20 = 3.8e-6 (below the table's interpolation error, ~1e-5)

HEADER_DTYPE = np.dtype([("u_step", np.float32), ("psi_step", np.float32), ("n_u", np.int32), ("n_psi", np.int32),
                         ("param_kind", np.int32), ("n_scan", np.int32), ("n_bisect", np.int32),
                         ("r_bracket", np.float32), ("n_az", np.int32), ("az_step", np.float32),
                         ("n_lines", np.int32), ("line_step", np.float32), ("n_search", np.int32),
                         ("az_first", np.int32), ("n_az_built", np.int32)])
structs.register_struct("PupilRegionHeader", HEADER_DTYPE)


class PupilRegionError(ValueError):
    pass


def needs_azimuth(surfaces) -> bool:
    """Whether an eye (its surface_array) needs the azimuthal table: a decentred or tilted
    surface or a decentred pupil (EyeModel.asymmetry(), read from the rows the kernels see;
    the table's kernel_macros() add PUPIL_REGION_AZIMUTH to the render program)."""
    return bool(np.any(surfaces["frame"] > 0) or np.any(surfaces["decenter_x"] != 0)
                or np.any(surfaces["decenter_y"] != 0))


def _check_symmetric(model):
    asym = model.asymmetry()   # a decentred or tilted surface or pupil
    if asym:
        raise PupilRegionError(f"{model.source}: [[surface]] {asym[0]!r}: key {asym[1]!r} = {asym[2]!r}; the "
                               f"mirror-symmetric passing-pupil table needs a rotationally symmetric eye (the "
                               f"azimuthal table, build_reference_azimuthal, takes any eye)")


def tangent_frame(points, normals):
    """(e_r, e_t) at eye-space retina points (..., 3) with unit normals (into the eye):
    e_t = (-sin phi, cos phi, 0), e_r = n x e_t (phi = 0 on the axis)."""
    p = np.asarray(points, dtype=np.float64)
    n = np.asarray(normals, dtype=np.float64)
    rho = np.hypot(p[..., 0], p[..., 1])
    safe = np.where(rho > 0, rho, 1.0)
    rx = np.where(rho > 0, p[..., 0] / safe, 1.0)
    ry = np.where(rho > 0, p[..., 1] / safe, 0.0)
    e_t = np.stack([-ry, rx, np.zeros_like(rx)], axis=-1)
    return np.cross(n, e_t), e_t


def direction_of(q, n, e_r, e_t):
    """Unit direction of Nusselt-disc points q (..., 2) (|q| < 1)."""
    q = np.asarray(q, dtype=np.float64)
    w = np.sqrt(np.maximum(1.0 - q[..., 0] ** 2 - q[..., 1] ** 2, 0.0))
    d = q[..., 0:1] * e_r + q[..., 1:2] * e_t + w[..., None] * n
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def catmull_rom(rows, psi, psi_step):
    """Catmull-Rom interpolation of padded rows (..., n_psi + 2) at psi (...) in [0, pi]."""
    n_psi = rows.shape[-1] - 2
    f = np.asarray(psi, dtype=np.float64) / psi_step
    j = np.clip(np.floor(f).astype(np.int64), 0, n_psi - 2)
    t = f - j
    idx = j[..., None] + np.arange(4)
    p0, p1, p2, p3 = np.moveaxis(np.take_along_axis(rows, idx, axis=-1), -1, 0)
    return 0.5 * (2 * p1 + (p2 - p0) * t + (2 * p0 - 5 * p1 + 4 * p2 - p3) * t ** 2 + (3 * (p1 - p2) + p3 - p0) * t ** 3)


def pad_rows(residual):
    """Ghost knots for the mirror symmetry: R(-h) = R(h), R(pi + h) = R(pi - h)."""
    return np.concatenate([residual[:, 1:2], residual, residual[:, -2:-1]], axis=1)


def integral_r2(residual, psi_step):
    """integral_0^pi R(psi)^2 dpsi of the Catmull-Rom interpolant, per row: Simpson's rule with
    8 steps per knot interval (R is smooth between knots). A = a b times this."""
    rows = pad_rows(residual)
    n, n_psi = residual.shape
    m = 8
    t = np.linspace(0.0, 1.0, m + 1)
    # catmull_rom at the m + 1 points of each knot interval: fixed weights of its four knots
    weights = 0.5 * np.stack([-t + 2 * t ** 2 - t ** 3, 2 - 5 * t ** 2 + 3 * t ** 3, t + 4 * t ** 2 - 3 * t ** 3,
                              t ** 3 - t ** 2])                               # (4, m + 1)
    r = sum(rows[:, j:j + n_psi - 1, None] * weights[j] for j in range(4))   # (n, n_psi - 1, m + 1)
    r2 = r * r
    w = np.ones(m + 1)
    w[1:-1:2], w[2:-1:2] = 4.0, 2.0
    return np.sum(r2 @ w, axis=1) * (psi_step / m) / 3.0


def cumulative_knots(residual, psi_step):
    """C_j: the cumulative trapezoid of g = R^2 at the knots (the sampler's piecewise-linear
    density of psi), per row (n, n_psi), C_0 = 0."""
    g = residual ** 2
    return np.concatenate([np.zeros((len(g), 1)), np.cumsum(0.5 * (g[:, 1:] + g[:, :-1]) * psi_step, axis=1)],
                          axis=1)


# ------------------------------------------------------------------ the build (float64 twin)
def _passes(surfaces, p, n, e_r, e_t, q):
    q2 = q[..., 0] ** 2 + q[..., 1] ** 2
    d = direction_of(q, n, e_r, e_t)
    return (trace_reference(surfaces, p, d, reverse=True).status == Status.OK) & (q2 < 1.0)


def _bisect(surfaces, p, n, e_r, e_t, origin, step, lo, hi, halvings=N_BISECT):
    """Largest passing s in [lo, hi] along origin + s step (lo passes, hi not), N_BISECT halvings."""
    for _ in range(halvings):
        mid = 0.5 * (lo + hi)
        ok = _passes(surfaces, p, n, e_r, e_t, origin + mid[..., None] * step)
        lo, hi = np.where(ok, mid, lo), np.where(ok, hi, mid)
    return lo


def _search(surfaces, p, n, e_r, e_t, origin, step, hi, steps=N_SEARCH):
    """Largest passing s in [0, hi] along origin + s step (0 passes, the passing part an
    interval) by 5-section: each step tests 4 points and keeps the fifth where passing ends
    (the kernel's 4 lanes a ray, pupil_region_search2)."""
    lo, w = np.zeros(len(hi)), np.asarray(hi, dtype=np.float64).copy()
    for _ in range(steps):
        n_ok = np.zeros(len(hi))
        for f in (0.2, 0.4, 0.6, 0.8):
            n_ok += _passes(surfaces, p, n, e_r, e_t, origin + (lo + f * w)[..., None] * step)
        w = w * 0.2
        lo = lo + n_ok * w
    return lo


def _disc_limit(origin, step):
    """s where origin + s step leaves the unit disc (origin inside)."""
    a = np.sum(step * step, axis=-1)
    b = np.sum(origin * step, axis=-1)
    c = np.sum(origin * origin, axis=-1) - 1.0
    return (-b + np.sqrt(np.maximum(b * b - a * c, 0.0))) / a


def build_reference(geometry: RetinaGeometry, n_u: int = N_U, n_psi: int = N_PSI, u=None):
    """(frames (n, 4): centre, a, b, valid; residual (n, n_psi)) in float64 by the reference
    tracer, at u_k = k u_max / (n_u - 1) or at the given retinal positions u."""
    _check_symmetric(geometry.model)
    surfaces = geometry.model.surface_array(float64=True)
    u = np.linspace(0.0, geometry.max_param(), n_u) if u is None else np.asarray(u, dtype=np.float64)
    m = len(u)
    p, n = geometry.point_from_param(u, np.tile([1.0, 0.0], (m, 1)))
    e_r, e_t = tangent_frame(p, n)
    # 1. the passing interval of the e_r axis
    qs = -1.0 + (np.arange(N_SCAN) + 0.5) * (2.0 / N_SCAN)
    rep = lambda a, k: np.repeat(a, k, axis=0)
    ok = _passes(surfaces, rep(p, N_SCAN), rep(n, N_SCAN), rep(e_r, N_SCAN), rep(e_t, N_SCAN),
                 np.stack([np.tile(qs, m), np.zeros(m * N_SCAN)], -1)).reshape(m, N_SCAN)
    valid = ok.any(axis=1)
    i_lo = np.argmax(ok, axis=1)
    i_hi = N_SCAN - 1 - np.argmax(ok[:, ::-1], axis=1)
    step = 2.0 / N_SCAN
    zero = np.zeros(m)
    ends = []
    for i_end, sign in ((i_hi, 1.0), (i_lo, -1.0)):   # bisect each end between the scan points
        origin = np.stack([qs[i_end], zero], -1)
        ends.append(qs[i_end] + sign * _bisect(surfaces, p, n, e_r, e_t, origin, np.array([sign, 0.0]), zero,
                                               np.full(m, step)))
    centre = 0.5 * (ends[0] + ends[1])
    a = 0.5 * (ends[0] - ends[1])
    # 2. the extent along e_t from the centre
    origin = np.stack([centre, zero], -1)
    b = _bisect(surfaces, p, n, e_r, e_t, origin, np.array([0.0, 1.0]), zero, np.sqrt(np.maximum(1 - centre ** 2, 0)))
    # 3. the polar residual
    psi = np.linspace(0.0, math.pi, n_psi)
    P, N, ER, ET = (rep(x, n_psi) for x in (p, n, e_r, e_t))
    origin = rep(origin, n_psi)
    d = np.stack([np.repeat(a, n_psi) * np.tile(np.cos(psi), m), np.repeat(b, n_psi) * np.tile(np.sin(psi), m)], -1)
    limit = _disc_limit(origin, d)
    hi = np.minimum(R_BRACKET, limit)
    hi = np.where(_passes(surfaces, P, N, ER, ET, origin + hi[:, None] * d), limit, hi)
    R = _bisect(surfaces, P, N, ER, ET, origin, d, np.zeros(len(hi)), hi).reshape(m, n_psi)
    frames = np.column_stack([centre, a, b, valid.astype(np.float64)])
    frames[~valid] = 0.0
    R[~valid] = 0.0
    return frames, R


# ------------------------------------------------------------------ the table
@dataclass
class PupilRegion:
    """The passing-pupil table of one retina geometry (an eye configuration)."""
    geometry: RetinaGeometry
    u_step: float
    frames: np.ndarray          # (n_u, 4): centre (on e_r), a, b, area A (a = 0: nothing passes)
    residual: np.ndarray        # (n_u, n_psi) R(psi_j), psi_j = j pi / (n_psi - 1)
    cdf: np.ndarray             # (n_u, n_psi) C_j: cumulative trapezoid of R^2 at the knots
    built_by: str = "reference"

    @property
    def n_u(self) -> int:
        return len(self.frames)

    @property
    def n_psi(self) -> int:
        return self.residual.shape[1]

    @property
    def psi_step(self) -> float:
        return math.pi / (self.n_psi - 1)

    @classmethod
    def from_build(cls, geometry, frames, residual, built_by):
        u_step = geometry.max_param() / (len(frames) - 1)
        frames = np.array(frames, dtype=np.float64)
        residual = np.asarray(residual, dtype=np.float64)
        psi_step = math.pi / (residual.shape[1] - 1)
        frames[:, 3] = np.where(frames[:, 1] > 0, frames[:, 1] * frames[:, 2] * integral_r2(residual, psi_step), 0.0)
        return cls(geometry, u_step, frames, residual, cumulative_knots(residual, psi_step), built_by)

    @classmethod
    def build(cls, geometry, n_u: int = N_U, n_psi: int = N_PSI) -> "PupilRegion":
        """The float64 reference build (seconds: the device build is what the renderer uses)."""
        frames, residual = build_reference(geometry, n_u, n_psi)
        return cls.from_build(geometry, frames, residual, "reference")

    # -------------------------------------------------------------- lookup
    def _rows(self, points):
        """(k, t, valid): rows k, k + 1 and the weight t of row k + 1 at retina points."""
        u, _ = self.geometry.param_of_point(points)
        f = u / self.u_step
        k = np.floor(f).astype(np.int64)
        inside = (k >= 0) & (k <= self.n_u - 1)
        last = k >= self.n_u - 1
        k = np.clip(np.where(last, self.n_u - 2, k), 0, self.n_u - 2)
        t = np.where(last, 1.0, f - k)
        v0, v1 = self.frames[k, 1] > 0, self.frames[k + 1, 1] > 0
        t = np.where(~v1, 0.0, np.where(~v0, 1.0, t))
        return k, t, inside & (v0 | v1)

    def _residual_at(self, k, t, psi):
        rows = pad_rows(self.residual)
        return (1 - t) * catmull_rom(rows[k], psi, self.psi_step) + t * catmull_rom(rows[k + 1], psi, self.psi_step)

    def lookup(self, points, psi):
        """(centre, a, b, R(psi), A, valid) at eye-space retina points (..., 3) and angles psi (...)
        in [0, pi]: the kernel's interpolation in float64."""
        k, t, valid = self._rows(points)
        fr = (1 - t)[..., None] * self.frames[k] + t[..., None] * self.frames[k + 1]
        psi = np.broadcast_to(np.asarray(psi, dtype=np.float64), t.shape)
        R = self._residual_at(k, t, psi)
        z = lambda x: np.where(valid, x, 0.0)
        return z(fr[..., 0]), z(fr[..., 1]), z(fr[..., 2]), z(R), z(fr[..., 3]), valid

    def sample(self, points, normals, u2):
        """Directions (..., 3) for unit-square samples u2 (..., 2) at retina points with their
        normals, the weight 1 / pdf (per unit Nusselt area), the area A and validity: the twin
        of pupil_region_sample (the construction is documented there)."""
        r, phi = square_to_disc_polar(u2)
        k, t, valid = self._rows(points)
        fr = (1 - t)[..., None] * self.frames[k] + t[..., None] * self.frames[k + 1]
        C = (1 - t)[..., None] * self.cdf[k] + t[..., None] * self.cdf[k + 1]                    # (..., n_psi)
        g = (1 - t)[..., None] * self.residual[k] ** 2 + t[..., None] * self.residual[k + 1] ** 2
        total = C[..., -1]
        target = np.abs(phi) / math.pi * total
        j = np.clip(np.sum(C[..., 1:-1] <= target[..., None], axis=-1), 0, self.n_psi - 2)
        take = lambda a, i: np.take_along_axis(a, i[..., None], -1)[..., 0]
        m = np.maximum(target - take(C, j), 0.0)
        g0, g1 = take(g, j), take(g, j + 1)
        h = self.psi_step
        disc = np.sqrt(np.maximum(g0 * g0 + 2.0 * (g1 - g0) * m / h, 0.0))
        x = np.clip(np.divide(2.0 * m, g0 + disc, out=np.zeros_like(m), where=(g0 + disc) > 0), 0.0, h)
        psi = j * h + x
        q_psi = g0 + (g1 - g0) * x / h
        R = self._residual_at(k, t, psi)
        a, b = fr[..., 1], fr[..., 2]
        weight = np.divide(a * b * R * R * total, q_psi, out=np.zeros_like(q_psi), where=q_psi > 0)
        ang = np.where(phi < 0, -psi, psi)
        q = np.stack([fr[..., 0] + R * r * a * np.cos(ang), R * r * b * np.sin(ang)], -1)
        e_r, e_t = tangent_frame(points, normals)
        z = lambda x: np.where(valid, x, 0.0)
        return direction_of(q, normals, e_r, e_t), z(weight), z(fr[..., 3]), valid

    def area(self, points):
        """A at retina points (projected solid angle of the passing set, sr)."""
        return self.lookup(points, np.zeros(np.shape(points)[:-1]))[4]

    # -------------------------------------------------------------- device form
    def header(self) -> np.ndarray:
        h = np.zeros((), HEADER_DTYPE)
        h["u_step"], h["psi_step"], h["n_u"], h["n_psi"] = self.u_step, self.psi_step, self.n_u, self.n_psi
        h["param_kind"], h["n_scan"], h["n_bisect"], h["r_bracket"] = (self.geometry.param_kind, N_SCAN, N_BISECT,
                                                                       R_BRACKET)
        return h

    def to_device(self):
        """(header, float32 frames (n_u, 4), float32 rows (n_u, 2 n_psi + 2): the padded
        residual, then C)."""
        rows = np.concatenate([pad_rows(self.residual), self.cdf], axis=1)
        return self.header(), np.ascontiguousarray(self.frames, np.float32), np.ascontiguousarray(rows, np.float32)

    def kernel_macros(self) -> dict:
        """The render program's macros for this table's sampler (render_driver adds them to the effects')."""
        return {"PUPIL_REGION_AZIMUTH": False}

    def to_dict(self) -> dict:
        return {"table": "passing pupil in the Nusselt disc (retinacl/pupil_region.py)", "n_u": self.n_u,
                "n_psi": self.n_psi, "u_step": self.u_step, "built_by": self.built_by,
                "param": "alpha_rad" if self.geometry.param_kind == 0 else "rho_mm"}

    # -------------------------------------------------------------- measurement
    def blocked_fraction(self, points, normals, n_samples: int = 4096, seed: int = 1):
        """Fraction of this sampler's directions that do not leave the eye (float64 trace), per point."""
        from .sample import sample_2d

        surfaces = self.geometry.model.surface_array(float64=True)
        out = np.empty(len(points))
        k = np.arange(n_samples)
        for i, (p, n) in enumerate(zip(points, normals)):
            u2 = sample_2d(seed, i, k, 0, n_samples)
            d, _, _, valid = self.sample(np.tile(p, (n_samples, 1)), np.tile(n, (n_samples, 1)), u2)
            ok = trace_reference(surfaces, np.tile(p, (n_samples, 1)), d, reverse=True).status == Status.OK
            out[i] = 1.0 - np.mean(ok) if valid[0] else np.nan
        return out


# ------------------------------------------------------------------ the azimuthal table (float64 twin)
def azimuthal_entries(n_u: int, n_az: int, u_max: float):
    """(u, phi) of the azimuthal table's entries, k-major (entry k n_az + m)."""
    u = np.linspace(0.0, u_max, n_u)
    phi = np.arange(n_az) * (2.0 * math.pi / n_az)
    return np.repeat(u, n_az), np.tile(phi, n_u)


def meridian_frame(geometry: RetinaGeometry, u, phi):
    """Retina points, normals and tangent frames (e_r, e_t) at (u, phi): on the meridian of
    azimuth phi, e_t = (-sin phi, cos phi, 0), e_r = n x e_t (at the pole too)."""
    u = np.asarray(u, dtype=np.float64)
    phi = np.asarray(phi, dtype=np.float64)
    p, n = geometry.point_from_param(u, np.stack([np.cos(phi), np.sin(phi)], -1))
    e_t = np.stack([-np.sin(phi), np.cos(phi), np.zeros_like(phi)], -1)
    return p, n, np.cross(n, e_t), e_t


def build_reference_azimuthal(geometry: RetinaGeometry, n_u: int = N_U_AZ, n_az: int = N_AZ, n_psi: int = N_PSI_AZ,
                              u=None, phi=None):
    """(frames (m, 6): c_r, c_t, a, b, 0, valid; residual (m, n_psi) at psi_j = j 2 pi / n_psi)
    in float64 by the reference tracer, at the table's entries or at the given (u, phi)."""
    surfaces = geometry.model.surface_array(float64=True)
    if u is None:
        u, phi = azimuthal_entries(n_u, n_az, geometry.max_param())
    u, phi = np.broadcast_arrays(np.asarray(u, dtype=np.float64), np.asarray(phi, dtype=np.float64))
    m = len(u)
    P, N, ER, ET = meridian_frame(geometry, u, phi)
    frames = np.zeros((m, 6))
    residual = np.zeros((m, n_psi))
    qs = -1.0 + (np.arange(N_SCAN) + 0.5) * (2.0 / N_SCAN)
    step = 2.0 / N_SCAN
    # 1. the first scan line q_t = t0 that meets the set, and its passing interval
    t0, i_lo, i_hi = np.zeros(m), np.zeros(m, np.int64), np.zeros(m, np.int64)
    found = np.zeros(m, bool)
    for line in range(N_LINES):
        todo = np.flatnonzero(~found)
        if not len(todo):
            break
        t_line = LINE_STEP * ((line + 1) // 2) * (1.0 if line % 2 else -1.0)
        rep = lambda a: np.repeat(a[todo], N_SCAN, axis=0)
        q = np.stack([np.tile(qs, len(todo)), np.full(len(todo) * N_SCAN, t_line)], -1)
        ok = _passes(surfaces, rep(P), rep(N), rep(ER), rep(ET), q).reshape(len(todo), N_SCAN)
        hit = ok.any(axis=1)
        idx = todo[hit]
        i_lo[idx] = np.argmax(ok[hit], axis=1)
        i_hi[idx] = N_SCAN - 1 - np.argmax(ok[hit][:, ::-1], axis=1)
        t0[idx] = t_line
        found[idx] = True
    v = np.flatnonzero(found)
    if not len(v):
        return frames, residual
    p, n, e_r, e_t, t0 = P[v], N[v], ER[v], ET[v], t0[v]
    k = len(v)
    zero = np.zeros(k)
    bis = lambda origin, d, hi: _search(surfaces, p, n, e_r, e_t, origin, d, hi)
    ends = []
    for i_end, sign in ((i_hi[v], 1.0), (i_lo[v], -1.0)):   # 2. the chord's ends between the scan points
        ends.append(qs[i_end] + sign * bis(np.stack([qs[i_end], t0], -1), np.array([sign, 0.0]), np.full(k, step)))
    c0 = 0.5 * (ends[0] + ends[1])
    o = np.stack([c0, t0], -1)
    t_hi = t0 + bis(o, np.array([0.0, 1.0]), _disc_limit(o, np.array([0.0, 1.0])))      # 3. along +-e_t
    t_lo = t0 - bis(o, np.array([0.0, -1.0]), _disc_limit(o, np.array([0.0, -1.0])))
    c_t, b = 0.5 * (t_hi + t_lo), 0.5 * (t_hi - t_lo)
    o = np.stack([c0, c_t], -1)
    r_hi = c0 + bis(o, np.array([1.0, 0.0]), _disc_limit(o, np.array([1.0, 0.0])))       # 4. along +-e_r
    r_lo = c0 - bis(o, np.array([-1.0, 0.0]), _disc_limit(o, np.array([-1.0, 0.0])))
    c_r, a = 0.5 * (r_hi + r_lo), 0.5 * (r_hi - r_lo)
    # 5. the polar residual about (c_r, c_t)
    psi = np.arange(n_psi) * (2.0 * math.pi / n_psi)
    rep = lambda x: np.repeat(x, n_psi, axis=0)
    origin = rep(np.stack([c_r, c_t], -1))
    d = np.stack([np.repeat(a, n_psi) * np.tile(np.cos(psi), k), np.repeat(b, n_psi) * np.tile(np.sin(psi), k)], -1)
    limit = _disc_limit(origin, d)
    hi = np.minimum(R_BRACKET, limit)
    Pp, Np, ERp, ETp = rep(p), rep(n), rep(e_r), rep(e_t)
    hi = np.where(_passes(surfaces, Pp, Np, ERp, ETp, origin + hi[:, None] * d), limit, hi)
    residual[v] = _bisect(surfaces, Pp, Np, ERp, ETp, origin, d, np.zeros(len(hi)), hi, N_BISECT_AZ).reshape(k, n_psi)
    frames[v] = np.column_stack([c_r, c_t, a, b, zero, np.ones(k)])
    return frames, residual


def pad_periodic(residual):
    """Ghost knots of a periodic row of n knots: R_{-1}, R_0 .. R_{n-1}, R_n = R_0, R_{n+1} = R_1."""
    return np.concatenate([residual[..., -1:], residual, residual[..., :2]], axis=-1)


def integral_r2_periodic(residual, psi_step):
    """integral_0^{2 pi} R(psi)^2 dpsi of the periodic Catmull-Rom interpolant (rows (..., n)):
    Simpson's rule, 8 steps per knot interval."""
    rows = pad_periodic(residual)
    n = residual.shape[-1]
    m = 8
    t = np.linspace(0.0, 1.0, m + 1)
    psi = (np.arange(n)[:, None] + t[None, :]) * psi_step                    # (n, m + 1)
    psi = psi.reshape((1,) * (residual.ndim - 1) + psi.shape)
    r2 = catmull_rom(rows[..., None, None, :], psi, psi_step) ** 2           # (..., n, m + 1)
    w = np.ones(m + 1)
    w[1:-1:2], w[2:-1:2] = 4.0, 2.0
    return np.sum(r2 @ w, axis=-1) * (psi_step / m) / 3.0


def cumulative_knots_periodic(residual, psi_step):
    """C_j, j = 0 .. n: the cumulative trapezoid of g = R^2 at the periodic knots (C_0 = 0,
    C_n the whole turn)."""
    g = np.concatenate([residual, residual[..., :1]], axis=-1) ** 2
    c = np.cumsum(0.5 * (g[..., 1:] + g[..., :-1]) * psi_step, axis=-1)
    return np.concatenate([np.zeros(residual.shape[:-1] + (1,)), c], axis=-1)


def fill_dark_entries(frames, residual):
    """Entries where nothing passes (frames[..., 5] == 0) take the frame and residual of the
    nearest entry with light on their meridian (lower u first) and stay flagged invalid, so
    that the interpolation near the edge of the light never mixes in an empty entry. In
    place on (n_u, n_az, 6) and (n_u, n_az, n_psi)."""
    n_u, n_az = frames.shape[:2]
    for m in range(n_az):
        lit = np.flatnonzero(frames[:, m, 5] > 0)
        if not len(lit):
            continue
        k = np.arange(n_u)
        below = np.searchsorted(lit, k, side="right") - 1          # last lit entry at or below k
        src = np.where(below >= 0, lit[np.maximum(below, 0)], lit[0])
        dark = frames[:, m, 5] <= 0
        frames[dark, m, :5] = frames[src[dark], m, :5]
        residual[dark, m] = residual[src[dark], m]


def catmull_rom_weights(t):
    """Weights of the knots j - 1, j, j + 1, j + 2 of Catmull-Rom interpolation at t in [0, 1]."""
    t = np.asarray(t, dtype=np.float64)
    t2, t3 = t * t, t * t * t
    return np.stack([0.5 * (-t + 2 * t2 - t3), 0.5 * (2 - 5 * t2 + 3 * t3), 0.5 * (t + 4 * t2 - 3 * t3),
                     0.5 * (t3 - t2)], axis=-1)


@dataclass
class AzimuthalPupilRegion:
    """The passing-pupil table of an eye without rotational symmetry (module docstring)."""
    geometry: RetinaGeometry
    u_step: float
    frames: np.ndarray          # (n_u, n_az, 6): c_r, c_t, a, b, I = integral of R^2 dpsi (area a b I / 2),
    #                             valid (0: nothing passes; data filled)
    residual: np.ndarray        # (n_u, n_az, n_psi) R(psi_j), psi_j = j 2 pi / n_psi
    cdf: np.ndarray             # (n_u, n_az, n_psi + 1) C_j: cumulative trapezoid of R^2
    built_by: str = "reference"

    @property
    def n_u(self) -> int:
        return self.frames.shape[0]

    @property
    def n_az(self) -> int:
        return self.frames.shape[1]

    @property
    def n_psi(self) -> int:
        return self.residual.shape[2]

    @property
    def psi_step(self) -> float:
        return 2.0 * math.pi / self.n_psi

    @property
    def az_step(self) -> float:
        return 2.0 * math.pi / self.n_az

    @classmethod
    def from_build(cls, geometry, frames, residual, built_by, n_u=None, n_az=None):
        """From build_reference_azimuthal's or the device's (m, 6) frames and (m, n_psi) residual
        (entries k-major on the grid n_u x n_az)."""
        n_az = N_AZ if n_az is None else n_az
        n_u = len(frames) // n_az if n_u is None else n_u
        frames = np.array(frames, dtype=np.float64).reshape(n_u, n_az, 6)
        residual = np.array(residual, dtype=np.float64).reshape(n_u, n_az, -1)
        fill_dark_entries(frames, residual)
        psi_step = 2.0 * math.pi / residual.shape[2]
        frames[..., 4] = integral_r2_periodic(residual, psi_step)
        return cls(geometry, geometry.max_param() / (n_u - 1), frames, residual,
                   cumulative_knots_periodic(residual, psi_step), built_by)

    @classmethod
    def build(cls, geometry, n_u: int = N_U_AZ, n_az: int = N_AZ, n_psi: int = N_PSI_AZ) -> "AzimuthalPupilRegion":
        """The float64 reference build (slow: the device build is what the renderer uses)."""
        frames, residual = build_reference_azimuthal(geometry, n_u, n_az, n_psi)
        return cls.from_build(geometry, frames, residual, "reference", n_u, n_az)

    # -------------------------------------------------------------- lookup
    def _cells(self, points):
        """(k, t_u, m, t_az, valid): rows k, k + 1 and the weight t_u of k + 1; azimuth knots m
        and m + 1 (mod n_az) and the weight t_az of m + 1, at eye-space retina points."""
        u, radial = self.geometry.param_of_point(points)
        f = u / self.u_step
        k = np.floor(f).astype(np.int64)
        inside = (k >= 0) & (k <= self.n_u - 1)
        last = k >= self.n_u - 1
        k = np.clip(np.where(last, self.n_u - 2, k), 0, self.n_u - 2)
        t_u = np.where(last, 1.0, f - k)
        phi = np.arctan2(radial[..., 1], radial[..., 0])
        fa = np.where(phi < 0, phi + 2 * math.pi, phi) / self.az_step
        m = np.floor(fa).astype(np.int64)
        t_az = fa - m
        m = m % self.n_az
        lit = self.frames[..., 5] > 0
        m1 = (m + 1) % self.n_az
        valid = inside & (lit[k, m] | lit[k + 1, m] | lit[k, m1] | lit[k + 1, m1])
        return k, t_u, m, t_az, valid

    def _blend(self, table, k, t_u, m, t_az, cubic: bool):
        """table (n_u, n_az, ...) at the cells: linear in u; Catmull-Rom (cubic) or linear in azimuth."""
        if cubic:
            w = catmull_rom_weights(t_az)
            js = [(m + j) % self.n_az for j in (-1, 0, 1, 2)]
        else:
            w = np.stack([1 - t_az, t_az], -1)
            js = [m, (m + 1) % self.n_az]
        extra = table.ndim - 2
        out = 0.0
        for i, j in enumerate(js):
            wi = w[..., i].reshape(w.shape[:-1] + (1,) * extra)
            tu = t_u.reshape(t_u.shape + (1,) * extra)
            out = out + wi * ((1 - tu) * table[k, j] + tu * table[k + 1, j])
        return out

    def _residual_at(self, k, t_u, m, t_az, psi):
        rows = pad_periodic(self.residual)                              # (n_u, n_az, n_psi + 3)
        w = np.stack([1 - t_az, t_az], -1)
        out = 0.0
        for i, dj in enumerate((0, 1)):
            j = (m + dj) % self.n_az
            r = ((1 - t_u) * catmull_rom(rows[k, j], psi, self.psi_step)
                 + t_u * catmull_rom(rows[k + 1, j], psi, self.psi_step))
            out = out + w[..., i] * r
        return out

    def lookup(self, points, psi):
        """(centre (..., 2), a, b, R(psi), A, valid) at eye-space retina points (..., 3) and
        angles psi (...) in [0, 2 pi): the kernel's interpolation in float64."""
        k, t_u, m, t_az, valid = self._cells(points)
        fr = self._blend(self.frames, k, t_u, m, t_az, cubic=True)
        area = 0.5 * fr[..., 2] * fr[..., 3] * self._blend(self.frames[..., 4], k, t_u, m, t_az, cubic=False)
        psi = np.broadcast_to(np.asarray(psi, dtype=np.float64), t_u.shape)
        R = self._residual_at(k, t_u, m, t_az, psi)
        z = lambda x: np.where(valid, x, 0.0)
        return (np.where(valid[..., None], fr[..., :2], 0.0), z(fr[..., 2]), z(fr[..., 3]), z(R), z(area), valid)

    def sample(self, points, normals, u2):
        """Directions (..., 3) for unit-square samples u2 (..., 2), the weight 1 / pdf (per
        unit Nusselt area), the area A and validity: the twin of the kernel's sampler."""
        r, theta = square_to_disc_polar(u2)
        k, t_u, m, t_az, valid = self._cells(points)
        fr = self._blend(self.frames, k, t_u, m, t_az, cubic=True)
        C = self._blend(self.cdf, k, t_u, m, t_az, cubic=False)                      # (..., n_psi + 1)
        g = self._blend(np.concatenate([self.residual, self.residual[..., :1]], -1) ** 2, k, t_u, m, t_az,
                        cubic=False)
        total = C[..., -1]
        target = np.where(theta < 0, theta + 2 * math.pi, theta) / (2 * math.pi) * total
        j = np.clip(np.sum(C[..., 1:-1] <= target[..., None], axis=-1), 0, self.n_psi - 1)
        take = lambda a, i: np.take_along_axis(a, i[..., None], -1)[..., 0]
        mm = np.maximum(target - take(C, j), 0.0)
        g0, g1 = take(g, j), take(g, j + 1)
        h = self.psi_step
        disc = np.sqrt(np.maximum(g0 * g0 + 2.0 * (g1 - g0) * mm / h, 0.0))
        x = np.clip(np.divide(2.0 * mm, g0 + disc, out=np.zeros_like(mm), where=(g0 + disc) > 0), 0.0, h)
        psi = j * h + x
        q_psi = g0 + (g1 - g0) * x / h
        R = self._residual_at(k, t_u, m, t_az, psi)
        a, b = fr[..., 2], fr[..., 3]
        # area element a b R^2 r dr dpsi; density of (r, psi): 2 r g(psi) / C_last (no mirror half)
        weight = np.divide(0.5 * a * b * R * R * total, q_psi, out=np.zeros_like(q_psi), where=q_psi > 0)
        q = np.stack([fr[..., 0] + R * r * a * np.cos(psi), fr[..., 1] + R * r * b * np.sin(psi)], -1)
        e_r, e_t = tangent_frame(points, normals)
        z = lambda x: np.where(valid, x, 0.0)
        area = 0.5 * a * b * self._blend(self.frames[..., 4], k, t_u, m, t_az, cubic=False)
        return direction_of(q, normals, e_r, e_t), z(weight), z(area), valid

    def area(self, points):
        """A at retina points (projected solid angle of the passing set, sr)."""
        return self.lookup(points, np.zeros(np.shape(points)[:-1]))[4]

    # -------------------------------------------------------------- device form
    def header(self) -> np.ndarray:
        return azimuthal_header(self.geometry, self.n_u, self.n_az, self.n_psi)

    def to_device(self):
        """(header, float32 frames (n_u n_az 2, 4): (c_r, c_t, a, b), (I, valid, 0, 0) per entry,
        float32 rows (n_u n_az, 2 n_psi + 4): the periodically padded residual, then C)."""
        n = self.n_u * self.n_az
        fr = np.zeros((n, 2, 4))
        fr[:, 0] = self.frames[..., :4].reshape(n, 4)
        fr[:, 1, :2] = self.frames[..., 4:6].reshape(n, 2)
        rows = np.concatenate([pad_periodic(self.residual), self.cdf], axis=-1).reshape(n, -1)
        return (self.header(), np.ascontiguousarray(fr.reshape(2 * n, 4), np.float32),
                np.ascontiguousarray(rows, np.float32))

    def kernel_macros(self) -> dict:
        """The render program's macros for this table's sampler: PUPIL_REGION_AZIMUTH. Not an
        effect (retinacl.effects): the table follows the eye, and the sampler must match it."""
        return {"PUPIL_REGION_AZIMUTH": True}

    def to_dict(self) -> dict:
        return {"table": "passing pupil in the Nusselt disc, per retinal position and azimuth "
                         "(retinacl/pupil_region.py)", "n_u": self.n_u, "n_az": self.n_az, "n_psi": self.n_psi,
                "u_step": self.u_step, "built_by": self.built_by,
                "param": "alpha_rad" if self.geometry.param_kind == 0 else "rho_mm"}

    blocked_fraction = PupilRegion.blocked_fraction


# ------------------------------------------------------------------ the device build
def source_fingerprint() -> str:
    """Hash of everything the device build and lookup depend on (kernels and this module)."""
    from pathlib import Path

    from .resources import kernels_dir

    h = hashlib.sha256(Path(__file__).read_bytes())
    for name in ("pupil_region.cl", "eye_trace.cl", "conicoid.cl", "refract.cl", "packet.cl", "retina.cl"):
        h.update((kernels_dir() / name).read_bytes())
    return h.hexdigest()[:16]


def tracer_features(surfaces) -> dict:
    """The trace's surface features as the render program has them (retinacl.features)."""
    return {"HAVE_ASPHERE": bool(np.any(surfaces["n_asphere"] > 0)),
            "HAVE_GRIN": bool(np.any(surfaces["grin_steps"] > 0)),
            "HAVE_TILT": bool(np.any(surfaces["frame"] > 0))}


def mirror_azimuth(surfaces, n_az: int):
    """The azimuth index m0 of a mirror plane of the eye (through the axis), or None: the
    plane y = 0 (m0 = 0) where no surface is decentred in y or tilted about x, the plane
    x = 0 (m0 = n_az / 4) where none is decentred in x or tilted about y (a pupil decentred
    nasally, like Liou-Brennan's, keeps y = 0). The entries of the azimuths m0 .. m0 + n_az / 2
    (from one side of the plane round to the other) then give the others by the mirror
    (complete_by_mirror): half the build."""
    rot = surfaces["rot"].reshape(-1, 3, 3)          # rows of R_x(alpha)^T R_y(beta)^T
    tilt_x = np.abs(rot[:, 2, 1]) > 0                # sin(alpha): a tilt about x
    tilt_y = np.abs(rot[:, 0, 2]) > 0                # sin(beta): a tilt about y
    if n_az % 4:
        return None
    if not (np.any(surfaces["decenter_y"] != 0) or np.any(tilt_x)):
        return 0
    if not (np.any(surfaces["decenter_x"] != 0) or np.any(tilt_y)):
        return n_az // 4
    return None


def complete_by_mirror(frames, residual, m0: int, first: int):
    """In place on (n_u, n_az, 6) frames and (n_u, n_az, n_psi) residuals of which the
    azimuths first .. first + n_az / 2 (mod n_az) are built: the others from their mirror
    images in the plane of azimuth m0 (azimuth 2 m0 - m). The mirror keeps e_r and turns e_t
    round, so the set's (q_r, q_t) becomes (q_r, -q_t): c_t -> -c_t, R(psi) -> R(-psi)."""
    n_az, n_psi = frames.shape[1], residual.shape[2]
    built = {(first + i) % n_az for i in range(n_az // 2 + 1)}
    flip = (-np.arange(n_psi)) % n_psi
    for m in range(n_az):
        if m in built:
            continue
        src = (2 * m0 - m) % n_az
        frames[:, m] = frames[:, src]
        frames[:, m, 1] = -frames[:, src, 1]
        residual[:, m] = residual[:, src][:, flip]


def azimuthal_header(geometry: RetinaGeometry, n_u: int, n_az: int, n_psi: int) -> np.ndarray:
    h = np.zeros((), HEADER_DTYPE)
    h["u_step"], h["psi_step"], h["n_u"], h["n_psi"] = geometry.max_param() / (n_u - 1), 2 * math.pi / n_psi, n_u, n_psi
    h["param_kind"], h["n_scan"], h["n_bisect"], h["r_bracket"] = geometry.param_kind, N_SCAN, N_BISECT, R_BRACKET
    h["n_az"], h["az_step"], h["n_lines"], h["line_step"] = n_az, 2 * math.pi / n_az, N_LINES, LINE_STEP
    h["n_search"], h["n_bisect"] = N_SEARCH, N_BISECT_AZ
    h["az_first"], h["n_az_built"] = 0, n_az
    return h


def build_program_arguments(surfaces) -> tuple:
    """(kernel files, features) of the table's build program for these float32 surfaces."""
    return ("pupil_region.cl",), tracer_features(surfaces)


def _run_build(geometry, ctx, queue, header, n_entries, n_frame, frames_kernel, residuals_kernel, n_psi):
    import pyopencl as cl

    from .device import build_program, kernel

    if n_psi % 8:
        raise PupilRegionError(f"n_psi = {n_psi} must be a multiple of 8 (one packet of angles per work-item)")
    surfaces = geometry.model.surface_array()
    program = build_program(*build_program_arguments(surfaces), ctx=ctx)
    mf = cl.mem_flags
    b_h = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.array([header]))
    b_s = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(surfaces))
    frames = np.zeros((n_entries, n_frame), np.float32)
    residual = np.zeros((n_entries, n_psi), np.float32)
    b_f = cl.Buffer(ctx, mf.READ_WRITE, frames.nbytes)
    b_r = cl.Buffer(ctx, mf.WRITE_ONLY, residual.nbytes)
    n_s = np.int32(len(surfaces))
    kernel(program, frames_kernel)(queue, (n_entries,), None, b_s, n_s, b_h, b_f)
    kernel(program, residuals_kernel)(queue, (n_entries * (n_psi // 8),), None, b_s, n_s, b_h, b_f, b_r)
    cl.enqueue_copy(queue, frames, b_f)
    cl.enqueue_copy(queue, residual, b_r)
    queue.finish()
    return frames.astype(np.float64), residual.astype(np.float64)


def build_on_device(geometry: RetinaGeometry, ctx, queue, n_u: int = N_U, n_psi: int = N_PSI):
    """(frames (n_u, 4), residual (n_u, n_psi)) of the mirror-symmetric table built by
    kernels/pupil_region.cl: one work-item per retinal position for the frame, one per 8
    angles of a position for the residual."""
    _check_symmetric(geometry.model)
    h = np.zeros((), HEADER_DTYPE)
    h["u_step"], h["psi_step"], h["n_u"], h["n_psi"] = geometry.max_param() / (n_u - 1), math.pi / (n_psi - 1), n_u, n_psi
    h["param_kind"], h["n_scan"], h["n_bisect"], h["r_bracket"] = geometry.param_kind, N_SCAN, N_BISECT, R_BRACKET
    return _run_build(geometry, ctx, queue, h, n_u, 4, "pupil_region_frames", "pupil_region_residuals", n_psi)


def build_on_device_azimuthal(geometry: RetinaGeometry, ctx, queue, n_u: int = N_U_AZ, n_az: int = N_AZ,
                              n_psi: int = N_PSI_AZ, mirror: bool = True):
    """(frames (n_u n_az, 6): c_r, c_t, a, b, 0, valid; residual (n_u n_az, n_psi)) of the
    azimuthal table built by kernels/pupil_region.cl (entries k-major), any eye; half of
    the azimuths and their mirror images where the eye has a mirror plane (mirror_azimuth)."""
    h = azimuthal_header(geometry, n_u, n_az, n_psi)
    m0 = mirror_azimuth(geometry.model.surface_array(), n_az) if mirror else None
    if m0 is not None:
        h["az_first"], h["n_az_built"] = m0, n_az // 2 + 1
    n_built = int(h["n_az_built"])
    frames, residual = _run_build(geometry, ctx, queue, h, n_u * n_built, 8, "pupil_region_frames_azimuthal",
                                  "pupil_region_residuals_azimuthal", n_psi)
    if m0 is None:
        return frames[:, :6], residual
    full_f, full_r = np.zeros((n_u, n_az, 6)), np.zeros((n_u, n_az, n_psi))
    ms = (int(h["az_first"]) + np.arange(n_built)) % n_az
    full_f[:, ms] = frames[:, :6].reshape(n_u, n_built, 6)
    full_r[:, ms] = residual.reshape(n_u, n_built, n_psi)
    complete_by_mirror(full_f, full_r, m0, int(h["az_first"]))
    return full_f.reshape(-1, 6), full_r.reshape(-1, n_psi)


_MEMORY: dict = {}


def _region_key(geometry: RetinaGeometry, device_name: str) -> tuple[str, bool]:
    """(cache key, azimuthal) of the table region_for gives: keyed by the float32 surfaces the
    tracer sees, the table size, the device and the source of the build."""
    surfaces = geometry.model.surface_array()
    azimuthal = needs_azimuth(surfaces)
    sizes = f"az {N_U_AZ} {N_AZ} {N_PSI_AZ} {N_LINES} {LINE_STEP} {N_SEARCH} {N_BISECT_AZ}" if azimuthal else \
        f"{N_U} {N_PSI}"
    h = hashlib.sha256(surfaces.tobytes())
    h.update(f"{sizes} {device_name} {source_fingerprint()}".encode())
    return h.hexdigest(), azimuthal


def region_is_cached(geometry: RetinaGeometry, device_name: str = "") -> bool:
    """Whether region_for has this table in memory or on disk (it then launches no build)."""
    from .resources import cache_dir

    key, _ = _region_key(geometry, device_name)
    return key in _MEMORY or (cache_dir("pupil_region") / f"{key}.npz").exists()


def start_build(geometry: RetinaGeometry, ctx, device_name: str = "") -> None:
    """Build the table region_for will ask for in the background when it is neither in memory
    nor on disk (device.run_in_background, on a queue of its own): its kernels (~0.1 s on 2
    cores) run while the host computes the diffraction rule and the PSF-kick tables, whose
    float64 traces are short launches on the default queue. region_for claims the result."""
    from .device import run_in_background

    key, azimuthal = _region_key(geometry, device_name)
    if key in _BUILDS or region_is_cached(geometry, device_name):
        return

    def build():
        import pyopencl as cl

        return _build_table(geometry, ctx, cl.CommandQueue(ctx), azimuthal)

    _BUILDS[key] = run_in_background(build)


_BUILDS: dict = {}       # key -> Future of start_build's table


def _build_table(geometry: RetinaGeometry, ctx, queue, azimuthal: bool):
    """The device-built table region_for gives (azimuthal or mirror-symmetric)."""
    if azimuthal:
        return AzimuthalPupilRegion.from_build(geometry, *build_on_device_azimuthal(geometry, ctx, queue),
                                               "device", N_U_AZ, N_AZ)
    return PupilRegion.from_build(geometry, *build_on_device(geometry, ctx, queue), "device")


def region_for(geometry: RetinaGeometry, ctx, queue, device_name: str = ""):
    """The table of an eye configuration (PupilRegion for a rotationally symmetric eye,
    AzimuthalPupilRegion otherwise): from memory, from the disk cache
    ($RETINACL_CACHE_DIR/pupil_region, healing: retinacl.cache), or built on the device
    (~0.15 s on 2 cores for a symmetric eye; see AzimuthalPupilRegion for the others). Keyed
    by the float32 surfaces the tracer sees, the table size, the device and the source of
    the build."""
    from . import cache
    from .resources import cache_dir

    key, azimuthal = _region_key(geometry, device_name)
    if key not in _MEMORY:
        path = cache_dir("pupil_region") / f"{key}.npz"
        pending = _BUILDS.pop(key, None)
        a = None if pending is not None else cache.load_npz(path, ("frames", "residual", "cdf"))  # unreadable: a miss
        if a is None:
            # start_build's (its errors raised here), else built now
            r = pending.result() if pending is not None else _build_table(geometry, ctx, queue, azimuthal)
            a = {"frames": r.frames, "residual": r.residual, "cdf": r.cdf}
            cache.save_npz(path, **a)
        cls = AzimuthalPupilRegion if azimuthal else PupilRegion
        _MEMORY[key] = cls(geometry, geometry.max_param() / (len(a["frames"]) - 1), a["frames"], a["residual"],
                           a["cdf"], "device")
    return _MEMORY[key]
