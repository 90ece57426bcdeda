"""Chromatic aberration of an eye model: refraction against wavelength, longitudinal and
transverse chromatic aberration (``retinacl eye MODEL --chromatic``).

Refraction R(lambda), dioptres, at the corneal vertex: the vergence of the light from an
axial object that the eye focuses on its retina vertex (negative: the eye is myopic at
that wavelength, it focuses a near object). Two ways, which must agree:

* paraxial: the 2x2 system matrix [[A, B], [C, D]] from the corneal vertex plane to the
  retina vertex (retinacl.paraxial) images an object of vergence L onto the retina when
  y_r = (A - B L) y = 0, so R = A / B;
* traced: a real ray at height ``height_mm`` (default 10 um, where spherical aberration is
  below 1e-5 D) from the axial object at vergence L, traced by the float64 reference
  tracer at that wavelength; R is the L (secant iteration) at which it meets the retina
  on the axis.

Longitudinal chromatic aberration between two wavelengths: LCA(l1, l2) = R(l2) - R(l1)
(positive when l2 is the longer one, for normal dispersion). Transverse chromatic
aberration at a field angle: the chief rays (through the centre of the iris) of the two
wavelengths land apart on the retina; the shift in um, and in arcmin of visual field (the
shift over the retinal magnification ds/dtheta of the chief ray at the design
wavelength).

For comparison: the "chromatic eye" of L. N. Thibos, M. Ye, X. Zhang and A. Bradley, The
chromatic eye: a new reduced-eye model of ocular chromatic aberration in humans, Applied
Optics 31, 3594-3600 (1992), doi:10.1364/AO.31.003594, fitted to measured human LCA:
R(lambda) = p - q / (lambda - c) with p = 1.68524 D, q = 0.63346 D um, c = 0.21410 um
(zero at 590 nm); the constants are those of isetbio/isetcam humanWaveDefocus.m and
wvfLCAFromWavelengthDifference.m, which cite the paper.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from .eye_trace import trace, trace_reference
from .paraxial import _system
from .spots import field_rays
from .status import Status

THIBOS_1992 = {"p_D": 1.68524, "q_D_um": 0.63346, "c_um": 0.21410}
CURVE_NM = tuple(float(w) for w in range(400, 701, 10))
DEFAULT_LCA_NM = (450.0, 650.0)
DEFAULT_TCA_NM = (450.0, 650.0)
DEFAULT_TCA_FIELDS = (0.0, 5.0, 10.0, 20.0, 30.0, 40.0)
RAY_HEIGHT_MM = 0.01
START_Z_MM = -1.0        # traced rays start here (in air, in front of the cornea)


def thibos_refraction_D(wavelength_nm, reference_nm: float | None = None):
    """Thibos et al. 1992 chromatic eye: refraction (D) at wavelength_nm, relative to
    reference_nm if given (else to 590 nm, where the formula is zero)."""
    lam = np.asarray(wavelength_nm, dtype=np.float64) * 1e-3
    t = THIBOS_1992
    r = t["p_D"] - t["q_D_um"] / (lam - t["c_um"])
    if reference_nm is not None:
        r = r - thibos_refraction_D(reference_nm)
    return r


def refraction_paraxial_D(model, wavelength_nm: float) -> float:
    """R = A / B of the corneal-vertex-to-retina-vertex system matrix at that wavelength."""
    m = model.configured(wavelength_nm=wavelength_nm)
    vitreous = m.retina_z - m.vertex_z[-1]
    (A, B), _ = _system(m, 0, len(m.surfaces) - 1, end_gap=vitreous)
    return float(1000.0 * A / B)


def _axial_ray_height(surfaces, vergence_D: float, height_mm: float) -> tuple[float, int]:
    """Retina height of the ray from the axial object at `vergence_D` through (0, h) at z = 0."""
    d = np.array([0.0, -height_mm * vergence_D / 1000.0, 1.0])
    d /= np.linalg.norm(d)
    o = np.array([0.0, height_mm, 0.0]) + d * (START_Z_MM / d[2])
    res = trace_reference(surfaces, o[None], d[None])
    return float(res.position[0, 1]), int(res.status[0])


def refraction_traced_D(model, wavelength_nm: float, height_mm: float = RAY_HEIGHT_MM) -> float:
    """The object vergence (D) whose ray at `height_mm` meets the retina on the axis."""
    m = model.configured(wavelength_nm=wavelength_nm)
    surfaces = m.surface_array(float64=True)
    L0 = refraction_paraxial_D(m, wavelength_nm)
    L1 = L0 + 0.01
    y0, s0 = _axial_ray_height(surfaces, L0, height_mm)
    y1, s1 = _axial_ray_height(surfaces, L1, height_mm)
    for _ in range(30):
        if s0 != Status.OK or s1 != Status.OK:
            raise ValueError(f"{model.source}: the axial ray at {height_mm} mm does not reach the retina at "
                             f"{wavelength_nm:g} nm ({Status(s0 if s0 != Status.OK else s1).name})")
        if y1 == y0:
            break
        L0, y0, L1 = L1, y1, L1 - y1 * (L1 - L0) / (y1 - y0)
        y1, s1 = _axial_ray_height(surfaces, L1, height_mm)
        if abs(L1 - L0) < 1e-10:
            break
    return float(L1)


@dataclass
class TcaResult:
    """Transverse chromatic aberration at one field: the two wavelengths' chief-ray images and their separation."""
    field_deg: float
    chief_mm: dict            # wavelength (str, nm) -> [x, y, z] of the chief ray on the retina
    shift_um: float           # distance between the two chief-ray images
    shift_y_um: float         # signed along y (the meridian of the field): second minus first wavelength
    magnification_mm_per_deg: float
    shift_arcmin: float
    error: str | None = None

    def to_dict(self):
        return asdict(self)


def _chief_point(model, field_deg: float, wavelength_nm: float) -> np.ndarray:
    m = model.configured(wavelength_nm=wavelength_nm)
    o, d, converged = field_rays(m, field_deg, n_rays=0)
    res = trace(m, o, d)
    if not (converged[0] and res.status[0] == Status.OK):
        raise ValueError(f"field {field_deg:g} deg at {wavelength_nm:g} nm: the chief ray does not reach the retina "
                         f"({Status(int(res.status[0])).name})")
    return res.position[0]


def transverse(model, field_deg: float, wavelengths_nm=DEFAULT_TCA_NM, step_deg: float = 0.5) -> TcaResult:
    """The shift between the chief-ray images of two wavelengths at one field angle."""
    w1, w2 = (float(w) for w in wavelengths_nm)
    try:
        p1, p2 = _chief_point(model, field_deg, w1), _chief_point(model, field_deg, w2)
        lo, hi = max(field_deg - step_deg, -89.0), min(field_deg + step_deg, 89.0)
        ds = np.linalg.norm(_chief_point(model, hi, model.wavelength_nm) - _chief_point(model, lo, model.wavelength_nm))
    except ValueError as exc:
        return TcaResult(float(field_deg), {}, math.nan, math.nan, math.nan, math.nan, error=str(exc))
    mag = float(ds / (hi - lo))
    shift = float(np.linalg.norm(p2 - p1))
    return TcaResult(field_deg=float(field_deg), chief_mm={f"{w1:g}": p1.tolist(), f"{w2:g}": p2.tolist()},
                     shift_um=1000.0 * shift, shift_y_um=1000.0 * float(p2[1] - p1[1]),
                     magnification_mm_per_deg=mag, shift_arcmin=60.0 * shift / mag)


def report(model, lca_nm=DEFAULT_LCA_NM, tca_nm=DEFAULT_TCA_NM, fields_deg=DEFAULT_TCA_FIELDS,
           curve_nm=CURVE_NM) -> dict:
    """The ``chromatic`` block of ``retinacl eye --json --chromatic`` (keys in README.md)."""
    ref = model.design_wavelength_nm
    curve = []
    for lam in curve_nm:
        curve.append({"wavelength_nm": float(lam), "refraction_D": refraction_traced_D(model, lam),
                      "refraction_paraxial_D": refraction_paraxial_D(model, lam),
                      "thibos1992_relative_D": float(thibos_refraction_D(lam, reference_nm=ref))})
    r_ref = refraction_traced_D(model, ref)
    for row in curve:
        row["relative_D"] = row["refraction_D"] - r_ref
    l1, l2 = (float(w) for w in lca_nm)
    lca = refraction_traced_D(model, l2) - refraction_traced_D(model, l1)
    return {
        "design_wavelength_nm": ref,
        "refraction_at_design_D": r_ref,
        "refraction": curve,
        "lca": {"wavelengths_nm": [l1, l2], "lca_D": lca,
                "lca_paraxial_D": refraction_paraxial_D(model, l2) - refraction_paraxial_D(model, l1),
                "thibos1992_D": float(thibos_refraction_D(l2) - thibos_refraction_D(l1))},
        "tca": {"wavelengths_nm": [float(w) for w in tca_nm],
                "fields": [transverse(model, f, tca_nm).to_dict() for f in fields_deg]},
    }


def print_report(c: dict):
    print()
    print(f"  chromatic: refraction at the corneal vertex (traced axial ray), relative to "
          f"{c['design_wavelength_nm']:g} nm, and the Thibos et al. 1992 chromatic eye")
    print(f"  {'nm':>6}{'R D':>10}{'relative D':>12}{'Thibos D':>10}")
    for row in c["refraction"]:
        print(f"  {row['wavelength_nm']:>6.0f}{row['refraction_D']:>10.4f}{row['relative_D']:>12.4f}"
              f"{row['thibos1992_relative_D']:>10.4f}")
    lca = c["lca"]
    w1, w2 = lca["wavelengths_nm"]
    print(f"  LCA R({w2:g}) - R({w1:g}) = {lca['lca_D']:.4f} D (paraxial {lca['lca_paraxial_D']:.4f} D; "
          f"Thibos 1992: {lca['thibos1992_D']:.4f} D)")
    t1, t2 = c["tca"]["wavelengths_nm"]
    print(f"  TCA, chief rays {t1:g} vs {t2:g} nm: {'field deg':>10}{'shift um':>10}{'arcmin':>9}")
    for f in c["tca"]["fields"]:
        if f.get("error"):
            print(f"  {'':>36}{f['field_deg']:>10.2f}  {f['error']}")
        else:
            print(f"  {'':>36}{f['field_deg']:>10.2f}{f['shift_um']:>10.3f}{f['shift_arcmin']:>9.3f}")
