"""The diffraction effect's rule: where rendering without diffraction would be visibly wrong,
and what rendering it costs (issue 10 item 3).

Criterion. Without diffraction the renderer's point image is the geometric (ray-traced,
pupil-sampled) PSF; with it, the wave PSF (retinacl.psf), which the kick tables reproduce to
<= 0.01-0.03 in MTF (benchmarks/psf_kick.py sections 2-4). At each rendered eccentricity and
the eye's focus vergence: the largest difference between the geometric and the wave MTF along
the radial and tangential axes up to max_cpd (default 60 c/deg, the 20/10 letters' stroke
frequency; the renderer passes the image's Nyquist frequency when lower), evaluated at
N_FREQUENCIES frequencies from 0 to max_cpd, and the relative difference of their 50 %
encircled-energy radii (about the centroids). Diffraction is on where either exceeds its
tolerance at some rendered eccentricity: MTF_TOLERANCE = 0.05 (contrast; about the detection
threshold of gratings at 30-60 c/deg, where human contrast sensitivity is at most ~20,
Campbell & Robson 1968, J. Physiol. 197, 551) or EE50_TOLERANCE = 5 %. The EE50 test applies
only to images that resolve DEFAULT_MAX_CPD: a coarser image cannot show the PSF's core (the 3 mm
fovea's EE50 radius, 2.9 um, is 0.6 arcmin), and what it can show is its MTF up to its Nyquist
frequency. Measured (Navarro 3 mm, focus; MTF error up to 1.6 / 6.4 / 12.8 / 25.6 / 60 c/deg):
0 deg 0.019 / 0.041 / 0.046 / 0.118 / 0.117, 10 deg 0.020 / 0.056 / 0.097 / 0.103 / 0.202,
40 deg 0.011 / 0.029 / 0.051 / 0.051 / 0.049: at low frequencies the difference is about the
diffraction-limited MTF's own fall, 1 - MTF_dl(f) ~ 1.27 f / f_cutoff.

Why not the EE50 ratio alone. The ratio rho = EE50_diffraction / EE50_wave (reported too)
predicts the EE50 error of the geometric PSF (measured: <= 2.5 % wherever rho <= 0.1) but not
its MTF error, which stays 0.06-0.11 at 60 c/deg down to rho = 0.05 (Navarro 5 mm on axis and
at 10 deg): the geometric MTF lacks the diffraction MTF's fall toward the cutoff (Hopkins'
product). The direct error costs one geometric spot (a point-source ray grid, ~0.1 s) beside the
wave PSF (one pupil grid, ~0.3 s) per eccentricity.

The same criterion bounds the tables: zones up to the last eccentricity where it holds and object
vergences in the band about the focus where it holds (``vergence_band``); beyond them the renderer
samples the pupil geometrically, within tolerance by construction. Vergence nodes
(``vergence_nodes``) are spaced by VERGENCE_STEP_WAVES of peak defocus over the entrance pupil
(dV = 2 step lambda / r_ep^2), where the mixture of neighbouring tables errs by <= 0.02 in MTF
(measured for 2, 3 and 5 mm pupils at 0 to 1 D from focus; 0.12 waves: <= 0.008). Zones: 2 deg
apart, where the zone mixture errs by <= 0.01 (1 deg: <= 0.003; 5 deg: up to 0.05).

Cost of the rule: one pupil grid, one FFT PSF and one geometric spot per field, their rays
traced on the device (retinacl.trace64): ~0.07 s a field for the default 3 mm image (its 7
zones: ~0.5 s, the pupil grids shared with the PSF-kick tables), more at 4-5 mm and 20-40 deg
where W needs more pupil samples; the encircled energies (scipy.special.j1) only where the
criterion tests EE50. ``cached_blur_ratio`` keeps each (eye configuration, wavelength, field,
max_cpd) result on disk (cache_dir("diffraction_rule"); a cached field reads in ~1 ms).

Cost (``cost_estimate``; measured on this shared 2-core machine, benchmarks/psf_kick.py section 6).
Tables: per zone and band one traced pupil grid and the passing set's boundary (~0.4-0.6 s) plus ~0.05-0.09
s per vergence, cached on disk (a cached zone reads in ~3-5 ms); (size + size^2) * 4 bytes per
table (37 KB at size 96). Device, per sample: branch-free binary searches over zones, vergences
and the table's two CDFs and one vector exp, about 1.5 rays of the eye-trace kernel on PoCL
(loaded machine: 1.45-1.73 over runs), and one chief ray through the eye and the scene instead
of a pupil ray; per pixel and launch one depth-probe chief ray.
"""

from __future__ import annotations

import math

import numpy as np

from .blas_threads import single_threaded_blas
from . import psf
from .psf_kick import KickTableError
from .wavefront import FieldWavefront, field_wavefront, model_at_wavelength

MTF_TOLERANCE = 0.05             # contrast
EE50_TOLERANCE = 0.05            # relative
DEFAULT_MAX_CPD = 60.0
VERGENCE_STEP_WAVES = 0.2        # node spacing in peak defocus waves over the entrance pupil
ZONE_STEP_DEG = 2.0
GEOMETRIC_RAYS = 160             # per axis of the entrance-pupil grid of the geometric spot
N_FREQUENCIES = 64               # MTF comparison: frequencies from 0 to max_cpd
COARSE_FRACTION = 0.8            # resolution_bound below this x MTF_TOLERANCE: negligible without the PSFs
RULE_VERSION = 3                 # of the criterion (part of the rule cache's key)


def ee_radius(p: psf.PSF, fraction: float = 0.5) -> float:
    """Radius (mm) about the centroid holding `fraction` of the power (exact encircled energy):
    bracketed on 32 radii spaced geometrically from a quarter pixel to half the window, then
    linear interpolation between 16 radii across the bracket (one call each: the OTF is computed
    once per call)."""
    centre = p.centroid_mm()
    coarse = np.geomspace(0.25 * p.pixel_mm, 0.5 * p.window_mm, 32)
    ee = p.encircled_energy(coarse, centre=centre)
    k = int(np.searchsorted(ee, fraction))
    if k >= len(coarse):
        return math.inf
    lo = coarse[k - 1] if k > 0 else 0.0
    fine = np.linspace(lo, coarse[k], 16)
    ee = p.encircled_energy(fine, centre=centre)
    j = int(np.clip(np.searchsorted(ee, fraction), 1, len(fine) - 1))
    t = (fraction - ee[j - 1]) / (ee[j] - ee[j - 1]) if ee[j] > ee[j - 1] else 0.0
    return float(fine[j - 1] + t * (fine[j] - fine[j - 1]))


def focus_vergence(model, wavelength_nm=None) -> float:
    """Object vergence (D, >= 0) the eye focuses on axis: the object distance conjugate to the
    retina in the paraxial sense, 0 for an emmetropic or hyperopic eye."""
    from .paraxial import _system

    m = model_at_wavelength(model, wavelength_nm)
    last = len(m.surfaces) - 1
    (A, B), _ = _system(m, 0, last, end_gap=m.surfaces[last].thickness_mm)    # anterior cornea -> retina
    # An axial object s mm in front of the cornea sends (y, n0 u) = (s u, n0 u) there; its image
    # lies on the retina when A s u + B n0 u = 0.
    if A == 0.0:
        return 0.0
    s_mm = -B * m.object_index / A
    return 1000.0 / s_mm if s_mm > 0 else 0.0


def blur_ratio(model, field_deg: float, wavelength_nm=None, object_vergence_D: float | None = None,
               geometric: bool = False, pupil_samples: int | None = None, max_cpd: float = DEFAULT_MAX_CPD,
               ee50: bool = True) -> dict:
    """EE50 of the wave PSF and of the diffraction limit at one field and object vergence (the
    focus vergence unless given), their ratio; with geometric, also the ray-traced PSF's EE50 and
    its errors against the wave PSF (EE50, max MTF difference to CPD_MAX c/deg). Without ee50
    (geometric only) the row has the MTF error alone: what the criterion tests where the image
    does not resolve DEFAULT_MAX_CPD (no encircled energies, no scipy.special: ~0.3 s of a first render)."""
    V = focus_vergence(model, wavelength_nm) if object_vergence_D is None else float(object_vergence_D)
    return blur_ratios(model, field_deg, [V], wavelength_nm, geometric, pupil_samples, max_cpd, ee50)[0]


@single_threaded_blas()     # beside PoCL's threads (retinacl.blas_threads)
def blur_ratios(model, field_deg: float, vergences_D, wavelength_nm=None, geometric: bool = False,
                pupil_samples: int | None = None, max_cpd: float = DEFAULT_MAX_CPD, ee50: bool = True) -> list[dict]:
    """``blur_ratio`` at several object vergences from one traced pupil grid (refocused)."""
    from . import mtf, psf_kick

    if not (ee50 or geometric):
        raise ValueError("blur_ratios without ee50 needs geometric: the row would be empty")
    if not ee50 and max_cpd >= DEFAULT_MAX_CPD:
        raise ValueError(f"the criterion tests the EE50 at max_cpd >= {DEFAULT_MAX_CPD:g} c/deg (got {max_cpd:g})")
    fw = field_wavefront(model, field_deg, wavelength_nm)      # shared with the PSF-kick tables of its zone
    grid = psf_kick._pupil_samples(fw, list(vergences_D), pupil_samples)
    n_fft = psf.next_fast_len(2 * grid.samples)
    ee_limit = ee_radius(psf.compute(grid.without_aberration(), n_fft)) if ee50 else None
    rows = []
    for V in vergences_D:
        wave = psf.compute(fw.refocus(grid, V), n_fft)
        out = {"vergence_D": float(V), "strehl": wave.strehl, "pupil_samples": grid.samples}
        if ee50:
            out.update(ee50_wave_mm=ee_radius(wave), ee50_diffraction_mm=ee_limit)
            out["ratio"] = out["ee50_diffraction_mm"] / out["ee50_wave_mm"]
        if geometric:
            x, y, w = geometric_spot(model, field_deg, wavelength_nm, V, fw)
            if ee50:
                cx, cy = np.average(x, weights=w), np.average(y, weights=w)
                r = np.hypot(x - cx, y - cy)
                order = np.argsort(r)
                cum = np.cumsum(w[order]) / w.sum()
                out["ee50_geometric_mm"] = float(r[order][np.searchsorted(cum, 0.5)])
                out["geometric_ee50_rel_error"] = out["ee50_geometric_mm"] / out["ee50_wave_mm"] - 1
            # MTFs along the sagittal (x) and meridional (y) axes at N_FREQUENCIES frequencies from
            # 0 to max_cpd (continuous: an image's Nyquist frequency can lie below the FFT grid's
            # first step): the geometric one from the ray points, the wave one from the line spread
            # functions of the FFT PSF's pixels
            scale = mtf.retinal_scale(fw.model, field_deg)[0]
            f = np.linspace(0.0, max_cpd / scale, N_FREQUENCIES)
            wn = w / w.sum()
            c = wave.coordinates_mm
            intensity = wave.intensity / wave.intensity.sum()
            err = 0.0
            for points, lsf in ((x, intensity.sum(axis=0)), (y, intensity.sum(axis=1))):
                geo = np.abs(fourier_sums(f, points, wn))
                wav = np.abs(fourier_sums(f, c, lsf))
                err = max(err, float(np.max(np.abs(geo - wav))))
            out["geometric_max_mtf_error"] = err
            out["max_cpd"] = float(max_cpd)
            out["matters"] = bool(err > MTF_TOLERANCE or (max_cpd >= DEFAULT_MAX_CPD
                                                          and abs(out["geometric_ee50_rel_error"]) > EE50_TOLERANCE))
        rows.append(out)
    return rows


def fourier_sums(f, x, w) -> np.ndarray:
    """sum_j w_j exp(-2 pi i f_k x_j) at equally spaced frequencies f (f[0] = 0): the powers
    z_j^k of z_j = exp(-2 pi i (f[1] - f[0]) x_j), one complex product per point and frequency
    instead of an exponential (rounding grows as k: ~1e-14 at k = 64)."""
    if len(f) > 1 and not np.allclose(np.diff(f), f[1] - f[0], rtol=1e-12, atol=0.0):
        raise ValueError("fourier_sums needs equally spaced frequencies")
    if f[0] != 0.0:
        raise ValueError("fourier_sums needs f[0] = 0")
    z = np.exp(-2j * np.pi * (f[1] - f[0]) * np.asarray(x, dtype=np.float64)) if len(f) > 1 else None
    power = np.asarray(w, dtype=np.complex128).copy()
    out = np.empty(len(f), np.complex128)
    for k in range(len(f)):
        out[k] = power.sum()
        if k + 1 < len(f):
            power *= z
    return out


def geometric_spot(model, field_deg, wavelength_nm, vergence_D, fw0=None):
    """The ray-traced PSF (what the renderer computes without diffraction): rays on a square grid
    of the start plane over the entrance pupil, from the object at vergence_D, their retina points
    on the tangent plane at P' (x sagittal, y meridional, mm) and power weights."""
    fw = field_wavefront(model, field_deg, wavelength_nm, vergence_D)     # the rule's own at the focus vergence
    rim = (fw0 or fw).rim(64)
    e = rim.entrance[rim.ok]
    lo, hi = e.min(axis=0) - 0.02, e.max(axis=0) + 0.02
    a = np.linspace(lo[0], hi[0], GEOMETRIC_RAYS)
    b = np.linspace(lo[1], hi[1], GEOMETRIC_RAYS)
    P = np.stack(np.meshgrid(a, b), -1).reshape(-1, 2)
    points, keep = fw.retina_points_at_entrance(P)
    rel = points[keep] - fw.image_point
    return rel @ fw.axis_x, rel @ fw.axis_y, fw.start_irradiance(P[keep])


def cached_blur_ratio(model, field_deg: float, wavelength_nm=None, max_cpd: float = DEFAULT_MAX_CPD,
                      vergence_D: float | None = None) -> dict:
    """``blur_ratio(..., geometric=True)`` at an object vergence (None: the focus vergence),
    cached in memory and on disk per eye configuration (its float64 surfaces at the wavelength),
    field, max_cpd, vergence and the source of the modules that compute it (retinacl.cache: an
    unreadable entry is removed and rebuilt). A field whose wavefront is too steep for the FFT
    PSF, or one the model cannot image, gives {"skip": reason}."""
    import hashlib

    from . import cache
    from .resources import cache_dir

    m = model_at_wavelength(model, wavelength_nm)
    h = hashlib.sha1()
    h.update(m.surface_array(float64=True).tobytes())
    h.update(np.array([RULE_VERSION, m.wavelength_nm, field_deg, max_cpd, MTF_TOLERANCE, EE50_TOLERANCE,
                       GEOMETRIC_RAYS, N_FREQUENCIES, -1.0 if vergence_D is None else vergence_D],
                      np.float64).tobytes())
    h.update(_source_fingerprint().encode())
    key = h.hexdigest()[:24]
    if key in _RULE_MEMORY:
        return dict(_RULE_MEMORY[key])
    def build():
        try:
            return blur_ratio(m, float(field_deg), None, vergence_D, geometric=True, max_cpd=max_cpd,
                              ee50=max_cpd >= DEFAULT_MAX_CPD)     # the criterion's EE50 test (module docstring)
        except KickTableError as exc:      # W too steep for the FFT PSF: deep in the geometric regime
            return {"skip": f"the wavefront is too steep for an FFT PSF ({exc}); the geometric PSF is exact there"}
        except ValueError as exc:          # FieldError, or mtf.retinal_scale at the edge of the imaged field
            return {"skip": f"{exc}"}

    row, _ = cache.load_or_build_json(cache_dir("diffraction_rule") / f"{key}.npz", build)
    _RULE_MEMORY[key] = row
    return dict(row)


_RULE_MEMORY: dict[str, dict] = {}


def _source_fingerprint() -> str:
    """Hash of the source of the modules behind a rule row (a change there rebuilds the cache)."""
    if not _FINGERPRINT:
        import hashlib
        from pathlib import Path

        from . import trace64

        here = Path(__file__).parent     # the files, not the modules (not imported until needed)
        h = hashlib.sha1()
        for name in ("psf", "mtf", "psf_kick", "wavefront"):
            h.update((here / f"{name}.py").read_bytes())
        h.update(Path(__file__).read_bytes())
        h.update(trace64.source_fingerprint().encode())
        _FINGERPRINT.append(h.hexdigest()[:16])
    return _FINGERPRINT[0]


_FINGERPRINT: list[str] = []


def diffraction_matters(model, fields_deg, wavelength_nm=None, max_cpd: float = DEFAULT_MAX_CPD) -> tuple[bool, str]:
    """(on, reason): on where the geometric PSF's MTF differs from the wave PSF's by more than
    MTF_TOLERANCE up to max_cpd, or its EE50 by more than EE50_TOLERANCE (images resolving
    DEFAULT_MAX_CPD), at some of the rendered eccentricities `fields_deg`, at the eye's focus
    vergence (module docstring). Each field costs ~0.07-0.2 s the first time (then it is read from
    the cache): pass a few."""
    fields = np.atleast_1d(np.asarray(fields_deg, dtype=np.float64))
    rows = [(float(f), zone_rule(model, float(f), wavelength_nm, max_cpd)) for f in fields]
    return rule_verdict(model, rows, wavelength_nm, max_cpd)


def zone_rule(model, field_deg: float, wavelength_nm=None, max_cpd: float = DEFAULT_MAX_CPD,
              vergence_D: float | None = None) -> dict:
    """The rule's row at one field and object vergence (None: the focus vergence): where the image is too coarse to show diffraction (max_cpd
    below DEFAULT_MAX_CPD and ``resolution_bound`` below COARSE_FRACTION x MTF_TOLERANCE) a cheap
    {"coarse_bound": b, "matters": False} (microseconds from the paraxial bound, ~0.15 s from the
    traced one), else ``cached_blur_ratio``."""
    from .wavefront import FieldError

    if max_cpd < DEFAULT_MAX_CPD:
        b = paraxial_resolution_bound(model, field_deg, wavelength_nm, max_cpd)
        if COARSE_FRACTION * MTF_TOLERANCE <= b < 2 * COARSE_FRACTION * MTF_TOLERANCE:   # the traced pupil is wider
            try:
                b = resolution_bound(model, field_deg, wavelength_nm, max_cpd)
            except FieldError as exc:
                return {"skip": str(exc)}
        if b < COARSE_FRACTION * MTF_TOLERANCE:
            return {"coarse_bound": b, "matters": False, "max_cpd": float(max_cpd)}
    return cached_blur_ratio(model, field_deg, wavelength_nm, max_cpd, vergence_D)


def rule_score(row: dict) -> float:
    """How far a field's row is past the rule's tolerances (> 1: diffraction matters there)."""
    if "skip" in row:
        return -1.0
    if "coarse_bound" in row:
        return row["coarse_bound"] / MTF_TOLERANCE
    ee = abs(row["geometric_ee50_rel_error"]) / EE50_TOLERANCE if row["max_cpd"] >= DEFAULT_MAX_CPD else 0.0
    return max(row["geometric_max_mtf_error"] / MTF_TOLERANCE, ee)


def rule_verdict(model, rows, wavelength_nm=None, max_cpd: float = DEFAULT_MAX_CPD) -> tuple[bool, str]:
    """(on, reason) from (field, cached_blur_ratio row) pairs: the worst field decides."""
    lam = model.wavelength_nm if wavelength_nm is None else wavelength_nm
    f, r = max(rows, key=lambda fr: rule_score(fr[1]))
    if "skip" in r:
        return False, f"at {f:g} deg {r['skip']}: negligible"
    if "coarse_bound" in r:
        return False, (f"at {f:g} deg the image resolves at most {max_cpd:.3g} c/deg, where the diffraction-limited "
                       f"MTF falls by only {r['coarse_bound']:.3f} (below {COARSE_FRACTION:g} x the tolerance "
                       f"{MTF_TOLERANCE:g}): negligible")
    on = r["matters"]
    reason = (f"at {f:g} deg ({lam:g} nm, object at {r['vergence_D']:.2f} D) the geometric PSF's MTF is off by "
              f"{r['geometric_max_mtf_error']:.3f} (to {max_cpd:.3g} c/deg; tolerance {MTF_TOLERANCE:g})")
    if "geometric_ee50_rel_error" in r:
        ee_note = "" if max_cpd >= DEFAULT_MAX_CPD else "; the image does not resolve the core, EE50 not tested"
        reason += (f" and its EE50 by {100 * r['geometric_ee50_rel_error']:+.1f} % (tolerance {100 * EE50_TOLERANCE:g} "
                   f"%{ee_note}); diffraction EE50 {1e3 * r['ee50_diffraction_mm']:.2f} um is {100 * r['ratio']:.0f} % "
                   f"of the wave PSF's {1e3 * r['ee50_wave_mm']:.2f} um")
    else:
        reason += "; the image does not resolve the PSF's core (EE50 not tested)"
    return on, reason + f": {'on' if on else 'negligible'}"


def vergence_band(model, field_deg: float, wavelength_nm=None, step_D: float = 0.25, max_D: float = 4.0,
                  max_cpd: float = DEFAULT_MAX_CPD):
    """Object vergences (lo, hi) in D about the focus where diffraction matters at field_deg (the
    rule's criterion), scanned in steps of step_D within [0, max_D]; None where it does not matter
    even in focus. Beyond the band the geometric PSF is within tolerance."""
    V0 = focus_vergence(model, wavelength_nm)
    below = np.arange(V0, -1e-9, -step_D)
    above = np.arange(V0 + step_D, max_D + 1e-9, step_D)
    rows = blur_ratios(model, field_deg, np.concatenate([below, above]), wavelength_nm, geometric=True,
                       max_cpd=max_cpd)
    on = [r["matters"] for r in rows]
    if not on[0]:
        return None
    lo_i = next((i for i in range(len(below)) if not on[i]), len(below))
    hi_i = next((i for i in range(len(above)) if not on[len(below) + i]), len(above))
    lo = below[lo_i - 1]
    hi = above[hi_i - 1] if hi_i > 0 else V0
    return float(lo), float(hi)


def vergence_step(model, wavelength_nm=None, step_waves: float = VERGENCE_STEP_WAVES) -> float:
    """dV (D) of step_waves of peak defocus over the paraxial entrance pupil: 2 step lambda / r_ep^2."""
    from .paraxial import analyse

    m = model_at_wavelength(model, wavelength_nm)
    r_ep_m = analyse(m).entrance_pupil.diameter_mm / 2 * 1e-3
    return 2 * step_waves * m.wavelength_nm * 1e-9 / r_ep_m ** 2


def vergence_nodes(model, lo_D: float, hi_D: float, wavelength_nm=None, step_waves: float = VERGENCE_STEP_WAVES):
    """Increasing object vergences from lo_D to hi_D (both included) spaced by at most step_waves of
    peak defocus over the paraxial entrance pupil: dV = 2 step_waves lambda / r_ep^2."""
    dv = vergence_step(model, wavelength_nm, step_waves)
    n = max(1, int(math.ceil((hi_D - lo_D) / dv - 1e-9)))
    return np.linspace(lo_D, hi_D, n + 1) if hi_D > lo_D else np.array([lo_D])


COLD_BUILD_S_PER_ZONE = 0.5       # benchmarks/psf_kick.py section 6, this machine, loaded
COLD_BUILD_S_PER_VERGENCE = 0.08


def cost_estimate(n_zones: int, n_vergences: int, n_bands: int = 1, size: int | None = None) -> dict:
    """Memory of the tables, their cold build time (cached reads: ~5 ms per zone) and the per-sample
    device work (module docstring)."""
    from . import psf_kick

    size = psf_kick.DEFAULT_SIZE if size is None else size
    tables = n_zones * n_vergences * n_bands
    return {"tables": tables, "bytes": tables * (size + size * size) * 4,
            "cold_build_s": n_zones * n_bands * (COLD_BUILD_S_PER_ZONE + COLD_BUILD_S_PER_VERGENCE * n_vergences),
            "per_sample": "binary searches over zones, vergences and two CDFs, one exp (~1.5 eye-trace kernel rays on "
                          "PoCL); one chief ray through eye and scene instead of a pupil ray; one depth-probe chief ray "
                          "per pixel and launch"}


def _mtf_fall(s: float) -> float:
    """1 - the diffraction-limited MTF of a circular pupil at s = frequency / cutoff."""
    s = min(max(s, 0.0), 1.0)
    return float(1.0 - (2.0 / math.pi) * (math.acos(s) - s * math.sqrt(1.0 - s * s)))


def paraxial_resolution_bound(model, field_deg: float, wavelength_nm=None, max_cpd: float = DEFAULT_MAX_CPD) -> float:
    """``resolution_bound`` with the pupil's width taken as the paraxial entrance pupil's diameter
    times cos(field): narrower than the real pupil seen off axis (Navarro 3 mm at 50 deg: 0.64 of
    the axial width against the traced 0.74), so a larger, safe bound, without tracing."""
    from .paraxial import analyse

    m = model_at_wavelength(model, wavelength_nm)
    width_mm = analyse(m).entrance_pupil.diameter_mm * math.cos(math.radians(min(abs(field_deg), 90.0)))
    if width_mm <= 0:
        return 1.0
    return _mtf_fall(max_cpd / (width_mm / (m.wavelength_nm * 1e-6) * math.pi / 180.0))


def resolution_bound(model, field_deg: float, wavelength_nm=None, max_cpd: float = DEFAULT_MAX_CPD) -> float:
    """About the largest difference between the geometric and the wave MTF up to max_cpd: the
    diffraction-limited MTF's own fall, 1 - MTF_dl(max_cpd), of the field's entrance pupil (its
    narrower width seen along the field direction; MTF_dl of a circular pupil of that width). With
    Hopkins' product MTF_wave ~ MTF_geo MTF_dl the difference is MTF_geo (1 - MTF_dl) <= 1 - MTF_dl;
    measured (Navarro 2-5 mm, 0-40 deg, to 1.6-12.8 c/deg) the difference stays below it."""
    fw = FieldWavefront(model, field_deg, wavelength_nm)
    rim = fw.rim(32)
    e = rim.entrance[rim.ok]
    if len(e) < 8:
        return 1.0
    width_mm = float(min(np.ptp(e[:, 0]), np.ptp(e[:, 1])))
    cutoff_cpd = width_mm / (fw.wavelength_nm * 1e-6) * math.pi / 180.0     # cycles per degree of visual field
    return _mtf_fall(max_cpd / cutoff_cpd)
