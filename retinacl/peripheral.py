"""Peripheral refraction: sphere, cylinder, axis and the power vector (M, J0, J45) of the
eye against horizontal and vertical field angle (``retinacl eye MODEL --refraction-profile``).

Method: first-order ray differentials of the traced eye (a generalised Coddington
calculation), no wavefront fit. For a distant object in the field direction, the chief
ray (through the centre of the iris) is aimed at the model's wavelength. Rays of the
pencil around it are parameterised at the plane perpendicular to the chief ray where it
leaves the reference point: a transverse offset p (mm, components along e_h and e_v, the
horizontal and vertical directions perpendicular to the ray) and a tilt theta (rad). The
float64 tracer gives, by central differences, the retinal displacement (in the retina's
tangent plane at the chief ray's image)

    dr = A dp + B dtheta.

An incident wavefront of vergence matrix V (mm^-1) has dtheta = -V dp, so the pencil
meets the retina in one point when (A - B V) = 0: V = B^-1 A, symmetrised (its
antisymmetric part is the finite-difference noise). V is the refraction at that plane: the
power matrix of the correcting lens placed there (negative: myopic). It is carried along
the chief ray to the reference point (V' = V (I - s V)^-1 over s mm), by default where the
chief ray meets the anterior cornea, or to a spectacle plane ``vertex_mm`` in front of it.

Power vector and sphero-cylinder (Thibos, Wheeler & Horner 1997, Optom. Vis. Sci. 74,
367): with F the refraction matrix in dioptres on axes u (the examiner's right as the
examiner faces the eye, i.e. -x of eye space) and v (up), F = [[M + J0, J45], [J45, M - J0]];
minus-cylinder form C = -2 sqrt(J0^2 + J45^2), S = M - C/2, axis = atan2(J45, J0) / 2 in
degrees from the examiner's right, counter-clockwise (TABO), in [0, 180).

Field angles: h to the right of the eye's own visual field (+x), v up (retinacl.retina
convention); positive h images on the eye's -x retina. For a rotationally symmetric eye the
principal meridians are the tangential (the field's meridian) and the sagittal one, and
the horizontal and vertical profiles mirror each other (J0 changes sign).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from .aim import aim
from .eye_trace import trace_reference
from .retina import visual_direction
from .status import Status

DEFAULT_FIELDS = tuple(float(f) for f in range(-40, 41, 5))
OFFSET_MM = 1e-3        # central differences: transverse offset of the pencil's rays
TILT_RAD = 1e-5         # and their tilt
GRIN_STEPS = 32         # integration steps for gradient-index lenses (derivatives of the trace)


@dataclass
class RefractionPoint:
    """The refraction at one field angle: sphere, cylinder, axis and the power vector (M, J0, J45)."""
    field_h_deg: float
    field_v_deg: float
    sphere_D: float
    cylinder_D: float
    axis_deg: float
    M_D: float
    J0_D: float
    J45_D: float
    relative_M_D: float          # M minus M on axis
    error: str | None = None

    def to_dict(self):
        return asdict(self)


def _frame(d):
    """e_h, e_v: the eye's +x and +y made perpendicular to the unit ray direction d."""
    y = np.array([0.0, 1.0, 0.0])
    e_v = y - (y @ d) * d
    e_v /= np.linalg.norm(e_v)
    e_h = np.cross(e_v, d)          # +x at normal incidence (d = +z)
    return e_h, e_v


def _retina_basis(surface, point):
    """Two unit vectors spanning the retina's tangent plane at `point` (eye space)."""
    from .conicoid import normal

    nrm = normal((point - [0.0, 0.0, float(surface["z_vertex"])])[None], surface)[0]
    t1 = np.cross(nrm, [0.0, 1.0, 0.0])
    if np.linalg.norm(t1) < 1e-9:
        t1 = np.cross(nrm, [1.0, 0.0, 0.0])
    t1 /= np.linalg.norm(t1)
    return t1, np.cross(nrm, t1)


def power_vector(F_hv: np.ndarray) -> dict:
    """Sphere, cylinder (minus form), axis (TABO), M, J0, J45 of a 2x2 refraction matrix on
    the eye's (h = +x, v = +y) axes, dioptres."""
    F = 0.5 * (F_hv + F_hv.T)
    Fuu, Fvv, Fuv = F[0, 0], F[1, 1], -F[0, 1]      # u = examiner's right = -x
    M = 0.5 * (Fuu + Fvv)
    J0 = 0.5 * (Fuu - Fvv)
    J45 = Fuv
    C = -2.0 * math.hypot(J0, J45)
    axis = (math.degrees(0.5 * math.atan2(J45, J0)) % 180.0) if C != 0.0 else 0.0
    if axis > 180.0 - 1e-6:          # -0 and rounding just below 0 deg: the same axis
        axis = 0.0
    return {"sphere_D": M - C / 2.0, "cylinder_D": C, "axis_deg": axis, "M_D": M, "J0_D": J0, "J45_D": J45}


def refraction_matrix(model, field_h_deg: float, field_v_deg: float, vertex_mm: float = 0.0) -> np.ndarray:
    """The 2x2 refraction matrix (D) on the (e_h, e_v) axes for the field (h, v)."""
    if model.grin:
        model = model.configured(grin_steps=max(model.grin_steps, GRIN_STEPS))
    surfaces = model.surface_array(float64=True)
    d = -visual_direction(field_h_deg, field_v_deg)            # the light's direction, into the eye
    origin, converged = aim(model, d, np.zeros((1, 2)))
    if not converged[0]:
        raise ValueError(f"field ({field_h_deg:g}, {field_v_deg:g}) deg: the chief ray cannot be aimed through the "
                         f"pupil centre")
    o = origin[0]
    e_h, e_v = _frame(d)
    o_list, d_list = [], []
    for e in (e_h, e_v):
        for sgn in (1.0, -1.0):
            o_list.append(o + sgn * OFFSET_MM * e)
            d_list.append(d)
    for e in (e_h, e_v):
        for sgn in (1.0, -1.0):
            t = d + sgn * TILT_RAD * e
            o_list.append(o)
            d_list.append(t / np.linalg.norm(t))
    o_list.append(o)
    d_list.append(d)
    res = trace_reference(surfaces, np.array(o_list), np.array(d_list))
    if not np.all(res.status == Status.OK):
        bad = Status(int(res.status[res.status != Status.OK][0])).name
        raise ValueError(f"field ({field_h_deg:g}, {field_v_deg:g}) deg: the pencil around the chief ray does not "
                         f"reach the retina ({bad})")
    p = res.position
    t1, t2 = _retina_basis(surfaces[-1], p[-1])
    T = np.stack([t1, t2])                                         # (2, 3)
    A = np.column_stack([T @ (p[0] - p[1]), T @ (p[2] - p[3])]) / (2 * OFFSET_MM)
    B = np.column_stack([T @ (p[4] - p[5]), T @ (p[6] - p[7])]) / (2 * TILT_RAD)
    V = np.linalg.solve(B, A)                                      # mm^-1, at the plane through o
    V = 0.5 * (V + V.T)
    # to the reference point: where the chief ray meets the anterior cornea, then vertex_mm in front
    cornea = trace_reference(surfaces[:1], o[None], d[None]).position[0]
    s = float(np.dot(cornea - o, d)) - vertex_mm
    V = V @ np.linalg.inv(np.eye(2) - s * V)
    return 1000.0 * V


def profile(model, fields_deg=DEFAULT_FIELDS, vertex_mm: float = 0.0) -> dict:
    """The ``refraction_profile`` block of ``retinacl eye --json --refraction-profile``."""
    axis = power_vector(refraction_matrix(model, 0.0, 0.0, vertex_mm))
    out = {"method": "first-order ray differentials (generalised Coddington), chief ray through the pupil centre",
           "reference": "anterior cornea" if vertex_mm == 0 else f"spectacle plane {vertex_mm:g} mm in front of the cornea",
           "wavelength_nm": model.wavelength_nm, "on_axis": axis}
    for meridian, make in (("horizontal", lambda f: (f, 0.0)), ("vertical", lambda f: (0.0, f))):
        rows = []
        for f in fields_deg:
            h, v = make(float(f))
            try:
                pv = power_vector(refraction_matrix(model, h, v, vertex_mm))
                rows.append(RefractionPoint(h, v, relative_M_D=pv["M_D"] - axis["M_D"], **pv).to_dict())
            except ValueError as exc:
                nan = math.nan
                rows.append(RefractionPoint(h, v, nan, nan, nan, nan, nan, nan, nan, error=str(exc)).to_dict())
        out[meridian] = rows
    return out


def print_profile(p: dict):
    print()
    print(f"  peripheral refraction at the {p['reference']} ({p['method']}), {p['wavelength_nm']:g} nm")
    for meridian in ("horizontal", "vertical"):
        print(f"  {meridian:<10}{'field':>7}{'S D':>9}{'C D':>9}{'axis':>7}{'M D':>9}{'J0 D':>9}{'J45 D':>9}"
              f"{'rel M D':>9}")
        for r in p[meridian]:
            f = r["field_h_deg"] if meridian == "horizontal" else r["field_v_deg"]
            if r.get("error"):
                print(f"  {'':<10}{f:>7.1f}  {r['error']}")
                continue
            print(f"  {'':<10}{f:>7.1f}{r['sphere_D']:>9.3f}{r['cylinder_D']:>9.3f}{r['axis_deg']:>7.1f}"
                  f"{r['M_D']:>9.3f}{r['J0_D']:>9.3f}{r['J45_D']:>9.3f}{r['relative_M_D']:>9.3f}")
