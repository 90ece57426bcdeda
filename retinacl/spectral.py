"""Spectral paths: the wavelength each sample carries, its density, and the rule that
switches spectral rendering on (float64 twin of kernels/spectral.cl).

Each sample of a pixel carries one wavelength. The eye is dispersive from its first
surface on, so a path is refracted at its own wavelength all the way (each lane of a
packet through trace_eye_packet_spectral at its own wavelength): pbrt-v4's "terminate the
secondary wavelengths at the first dispersive interface" is the whole path here, and no
hero-wavelength rotation is needed, because the wavelength is a dimension of the pixel's
own sample sequence: the first coordinate of the sampler's "wavelength" pair
(retinacl/sample.py), stratified over the pixel's samples (every block of 16 samples is
one sample in each of 16 equal-probability strata of the wavelength's distribution) and
paired at random with the footprint and pupil strata by the sequence's padding (pbrt-v4's
PaddedSobolSampler). A pixel is then a stratified estimate of

    XYZ = sum_k E_k (x_k, y_k, z_k) dlambda_k,   LMS likewise,

with E_k the retinal spectral irradiance in the 1 nm bin k of retinacl/spectrum.py's grid
and dlambda_k the part of the bin inside the rendered range.

Sampling (:class:`WavelengthSampler`). The density is piecewise constant on the grid's
bins, proportional to a weight w_k per bin (the ``pdf`` choice below) times the bin's
width inside the range [lo, hi]: a bin is chosen by its cumulative probability P (a binary
search on the device), the wavelength is uniform inside the bin's part of the range (that
is where the eye trace refracts), and the sample weighs

    weight_k = dlambda_k / P_k * (n_v(lambda_k) / n_v(lambda_0))^2,

so that the lane's radiance times weight_k times the observer row of bin k is an unbiased
estimate of the sums above. The last factor is the radiometric one: the radiance in the
vitreous is n_v^2 times the radiance in air (L / n^2 is invariant), and the vitreous index
depends on the wavelength (n_v^2 varies by ~1 % over 380-780 nm for Navarro's eye); the
renderer already multiplies by n_v(lambda_0)^2 at the design wavelength lambda_0, so the
table holds the ratio, at the bin's centre (within a bin n_v^2 changes by < 2e-5).
Table rows (float32 x 4, N_BINS + 1 rows): (P_k cumulative before bin k, the bin's first
wavelength inside the range, its width inside the range, weight_k); row N_BINS holds
P = 1. Bins of zero probability (outside the range) are never chosen: the search finds
the first k with P_(k+1) > u, starting from a guide table of WAVELENGTH_GUIDE cutpoints
(the bin of u = j / WAVELENGTH_GUIDE; Chen & Asau 1974), so ~1 table row is read per lane.

The density (``pdf``), chosen by measured colour noise (benchmarks/spectral.py, README):
``"xyz"`` (default), w = x + y + z (the sum of the CIE 1931 colour matching functions);
``"visible"``, pbrt-v4's SampleVisibleWavelengths density 1 / cosh^2(0.0072 (lambda - 538))
(per bin at its centre); ``"y"``, w = y; ``"uniform"``. Over the 24 ColorChecker patches
under D65, the single-sample relative standard deviations of X, Y, Z (patch means; exact
sums on the grid, spectral.colour_noise) are: xyz 0.77/0.91/1.18 (mean 0.96), visible
1.06/0.93/1.83 (1.28), uniform 1.32/1.35/2.00 (1.56), y 1.86/0.39/6.70 (2.98). "xyz" has
the lowest mean and the lowest worst channel; the y-proportional density, the best for Y
alone, makes Z almost six times noisier. (Rendered pixels are far less noisy: the
sequence stratifies the wavelength, benchmarks/spectral.py.)

The rule (:func:`spectral_rule`): spectral when the scene's light is not monochromatic and
the eye model has dispersion data, unless a wavelength is given (a monochrome render at
that wavelength) or spectral is forced. Two kinds of scene count as monochromatic:

* one whose every emitted spectrum lies in one 1 nm bin: rendered at that wavelength,
  where the model can be traced there;
* an achromatic one: every colour grey RGB (r = g = b: materials, textures' texels,
  lights, background) and no spectrum or illuminant given anywhere. Its light has no
  stated spectrum (RGB is a colour, not a spectrum), so it is rendered as the seed paper
  renders, at the model's design wavelength; ``--spectral`` renders it as D65 white (the
  up-sampling of grey), with the eye's chromatic blur. (This is the reading of issue 9
  that makes a grey, emissive-only scene's program free of dispersion code, as its
  must-show asks; a stated choice.)

retinacl/effects.py's "dispersion" effect calls it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import spectrum as sp
from . import structs

PDFS = ("xyz", "visible", "y", "uniform")
DEFAULT_PDF = "xyz"
GRID_LO_NM = sp.LAMBDA_MIN_NM - 0.5 * sp.LAMBDA_STEP_NM    # 379.5: the first bin's lower edge
GRID_HI_NM = sp.LAMBDA_MAX_NM + 0.5 * sp.LAMBDA_STEP_NM    # 780.5
WAVELENGTH_GUIDE = 1024     # guide-table entries (kernels/spectral.cl wavelength_bin_of)
structs.register_defines({"WAVELENGTH_GUIDE": WAVELENGTH_GUIDE})


class SpectralError(ValueError):
    """A spectral render that cannot be done as asked (names the file, key and value)."""


# ------------------------------------------------------------------ the model's range
def model_dispersion_range(model) -> tuple[float, float]:
    """(lo, hi) nm where every medium of the model has a dispersion law (the intersection of
    the laws' range_nm); SpectralError naming the surface and key where a medium has none."""
    from . import dispersion

    lo, hi = 0.0, math.inf
    for k, s in enumerate(model.surfaces):
        if s.index is None:
            continue
        if not s.dispersion:
            raise SpectralError(f"{model.source}: [[surface]] {s.name!r} (medium {s.medium!r}): no key 'dispersion', "
                                f"so the model can only be traced at its design wavelength "
                                f"{model.design_wavelength_nm:g} nm ([model] key 'wavelength_nm'): no spectral render")
        law = dispersion.load_law(str(s.dispersion["model"]))
        lo, hi = max(lo, law.range_nm[0]), min(hi, law.range_nm[1])
    return lo, hi


def has_dispersion(model) -> bool:
    try:
        model_dispersion_range(model)
        return True
    except SpectralError:
        return False


def spectral_range(model, requested=None) -> tuple[float, float]:
    """The wavelength range of a spectral render: the grid [379.5, 780.5] nm within the
    model's dispersion range, or `requested` (lo, hi) nm, which must lie inside both."""
    m_lo, m_hi = model_dispersion_range(model)
    lo, hi = max(GRID_LO_NM, m_lo), min(GRID_HI_NM, m_hi)
    if requested is None:
        return lo, hi
    try:
        r_lo, r_hi = (float(v) for v in requested)
    except (TypeError, ValueError):
        raise SpectralError(f"spectral_range {requested!r}: give (low, high) nm") from None
    if not (math.isfinite(r_lo) and math.isfinite(r_hi) and r_lo < r_hi):
        raise SpectralError(f"spectral_range {requested!r}: give (low, high) nm with low < high")
    if r_lo < lo or r_hi > hi:
        raise SpectralError(f"spectral_range {list(requested)!r} nm: outside {lo:g}-{hi:g} nm, where the observer "
                            f"tables ({GRID_LO_NM:g}-{GRID_HI_NM:g} nm) and {model.source}'s dispersion laws "
                            f"(key 'range_nm': {m_lo:g}-{m_hi:g} nm) both hold")
    return r_lo, r_hi


# ------------------------------------------------------------------ the density
def pdf_weights(pdf: str) -> np.ndarray:
    """(N,) weight w_k per grid bin of a density choice (PDFS)."""
    lam = sp.wavelengths()
    if pdf == "xyz":
        return sp.cmfs_xyz().sum(axis=1)
    if pdf == "y":
        return sp.cmfs_xyz()[:, 1].copy()
    if pdf == "visible":
        return 1.0 / np.cosh(0.0072 * (lam - 538.0)) ** 2     # pbrt-v4 VisibleWavelengthsPDF
    if pdf == "uniform":
        return np.ones_like(lam)
    raise SpectralError(f"wavelength pdf {pdf!r}: choose one of {', '.join(map(repr, PDFS))}")


def bin_widths(range_nm) -> tuple[np.ndarray, np.ndarray]:
    """(first wavelength inside the range, width inside the range) of every grid bin (nm)."""
    lo, hi = range_nm
    edges = GRID_LO_NM + sp.LAMBDA_STEP_NM * np.arange(sp.N_BINS + 1, dtype=np.float64)
    a = np.clip(edges[:-1], lo, hi)
    b = np.clip(edges[1:], lo, hi)
    return a, b - a


@dataclass
class WavelengthSampler:
    """The wavelength table of a render (module docstring); `table` is what the kernel reads."""

    range_nm: tuple
    pdf: str
    table: np.ndarray        # (N_BINS + 1, 4) float32: cumulative P, first wavelength, width, weight
    probability: np.ndarray  # (N_BINS,) float64 P_k
    guide: np.ndarray = None  # (WAVELENGTH_GUIDE,) int32: the bin of u = j / WAVELENGTH_GUIDE

    @classmethod
    def build(cls, range_nm, pdf: str = DEFAULT_PDF, index_ratio2=None) -> "WavelengthSampler":
        """index_ratio2: (N,) (n_v(lambda_k) / n_v(lambda_0))^2 per bin centre (None: 1)."""
        start, width = bin_widths(range_nm)
        w = pdf_weights(pdf) * width
        if not np.any(w > 0):
            raise SpectralError(f"wavelength range {list(range_nm)!r} nm: the {pdf!r} density is zero there")
        P = w / w.sum()
        ratio = np.ones(sp.N_BINS) if index_ratio2 is None else np.asarray(index_ratio2, dtype=np.float64)
        weight = np.divide(width, P, out=np.zeros_like(P), where=P > 0) * ratio
        table = np.zeros((sp.N_BINS + 1, 4), np.float32)
        cdf = np.concatenate([[0.0], np.cumsum(P)])
        cdf[-1] = 1.0
        # float32 rounding must not make a later zero-probability bin look positive
        cdf32 = cdf.astype(np.float32)
        cdf32[1:][P == 0] = cdf32[:-1][P == 0]
        cdf32 = np.maximum.accumulate(cdf32)
        cdf32[-1] = 1.0
        table[:, 0] = cdf32
        table[:-1, 1] = start
        table[:-1, 2] = width
        table[:-1, 3] = weight
        out = cls((float(range_nm[0]), float(range_nm[1])), pdf, table, P)
        out.guide = out.bins_of(np.arange(WAVELENGTH_GUIDE, dtype=np.float32) / np.float32(WAVELENGTH_GUIDE)) \
            .astype(np.int32)
        return out

    def bins_of(self, u) -> np.ndarray:
        """The bin of each uniform u: the first k with cdf[k + 1] > u."""
        u = np.asarray(u, dtype=np.float32)
        k = np.searchsorted(self.table[1:, 0], u, side="right").astype(np.int64)
        return np.minimum(k, sp.N_BINS - 1)

    def sample(self, u):
        """(bin, wavelength nm, weight) of uniforms u in [0, 1): the twin of
        wavelength_sample in kernels/spectral.cl, in float32 arithmetic as there."""
        u = np.asarray(u, dtype=np.float32)
        cdf = self.table[:, 0]
        k = self.bins_of(u)
        c0, c1 = cdf[k], cdf[k + 1]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(c1 > c0, (u - c0) / (c1 - c0), np.float32(0.0)).astype(np.float32)
        t = np.clip(t, np.float32(0.0), np.float32(1.0))
        lam = self.table[k, 1] + self.table[k, 2] * t
        return k, lam.astype(np.float32), self.table[k, 3].astype(np.float64)

    def to_dict(self) -> dict:
        return {"range_nm": list(self.range_nm), "pdf": self.pdf, "grid": "1 nm bins 380-780 nm (retinacl/spectrum.py)",
                "sequence": "first coordinate of the sampler's 'wavelength' pair (retinacl/sample.py)"}


def index_ratio2(model) -> np.ndarray:
    """(n_v(lambda_k) / n_v(lambda_0))^2 at every grid bin centre inside the model's
    dispersion range (1 elsewhere: those bins are never sampled)."""
    lo, hi = model_dispersion_range(model)
    lam = sp.wavelengths()
    last = len(model.surfaces) - 1
    n0 = model.index_after(last)
    out = np.ones(sp.N_BINS)
    for k, l in enumerate(lam):
        if lo <= l <= hi:
            out[k] = (model.index_after(last, float(l)) / n0) ** 2
    return out


def observer_weight_outside(range_nm) -> float:
    """Fraction of the sum of the CIE 1931 x + y + z over the grid that lies outside the range."""
    _, width = bin_widths(range_nm)
    w = sp.cmfs_xyz().sum(axis=1)
    return float(1.0 - (w * width).sum() / w.sum())


def colour_noise(radiance, pdf: str, range_nm=(GRID_LO_NM, GRID_HI_NM)) -> np.ndarray:
    """Relative standard deviation of a one-sample estimate of X, Y, Z of spectral radiances
    (..., N) with wavelengths drawn from a density: sqrt(sum (L c dl)^2 / P - C^2) / C per
    channel (exact on the grid; the sequence's stratification only lowers it)."""
    start, width = bin_widths(range_nm)
    w = pdf_weights(pdf) * width
    P = w / w.sum()
    f = np.asarray(radiance, dtype=np.float64)[..., None] * sp.cmfs_xyz() * width[:, None]   # (..., N, 3)
    C = f.sum(axis=-2)
    second = np.sum(np.divide(f ** 2, P[:, None], out=np.zeros_like(f), where=P[:, None] > 0), axis=-2)
    return np.sqrt(np.maximum(second - C ** 2, 0.0)) / C


# ------------------------------------------------------------------ the rule
def emitted_spectra(scene) -> list:
    """Every spectrum the scene emits (materials' emission, lights, background): (N,) rows,
    or None for an RGB colour (up-sampled: broadband)."""
    out = []
    for m in scene.materials:
        if np.any(m.mean("emission", scene.textures) > 0):
            for s, alt in ((m.emission_spectrum, False), (m.emission_alt_spectrum, True)):
                if alt and m.emission_alt is None:
                    continue
                out.append(s)
    spectra = scene.light_spectra if scene.light_spectra else [None] * len(scene.lights)
    out.extend(spectra[:len(scene.lights)])
    if scene.background is not None and np.any(np.asarray(scene.background) > 0):
        out.append(scene.background_spectrum)
    return out


def _grey(rgb) -> bool:
    a = np.asarray(rgb, dtype=np.float64).reshape(-1, 3)
    return bool(np.all(a[:, 0] == a[:, 1]) and np.all(a[:, 1] == a[:, 2]))


def achromatic(scene) -> bool:
    """Every colour of the scene grey RGB and no spectrum given (module docstring)."""
    for m in scene.materials:
        for c in ("albedo", "emission"):
            if getattr(m, f"{c}_spectrum") is not None or getattr(m, f"{c}_alt_spectrum") is not None:
                return False
            if not _grey(getattr(m, c)) or (getattr(m, f"{c}_alt") is not None and not _grey(getattr(m, f"{c}_alt"))):
                return False
    if any(s is not None for s in (scene.light_spectra or [])) or scene.background_spectrum is not None:
        return False
    if len(scene.lights) and not _grey(scene.lights["intensity"]):
        return False
    if scene.background is not None and not _grey(scene.background):
        return False
    return all(_grey(t.texels) for t in scene.textures)


def monochromatic_wavelength(scene):
    """The wavelength (nm, a bin centre) of a scene whose light is all in one 1 nm bin; None
    if it has broadband light (any RGB colour, or spectra over more than one bin) or none."""
    bins = set()
    spectra = emitted_spectra(scene)
    if not spectra:
        return None
    for s in spectra:
        if s is None:
            return None
        bins.update(np.flatnonzero(np.asarray(s) > 0).tolist())
    if len(bins) != 1:
        return None
    return float(sp.wavelengths()[bins.pop()])


@dataclass
class SpectralDecision:
    """The dispersion effect's verdict: a spectral or a monochrome render (at which wavelength), and why."""
    spectral: bool
    wavelength_nm: float | None   # the monochrome render's wavelength (None: the model's)
    reason: str


def spectral_rule(scene, model, wavelength_nm=None, forced=None) -> SpectralDecision:
    """Whether to render spectrally (module docstring): forced (True / False) wins, then a
    given wavelength (monochrome there), then a monochromatic scene (monochrome at its
    wavelength), then dispersion data (spectral when the model has it)."""
    if forced is True:
        if wavelength_nm is not None:
            raise SpectralError(f"spectral forced on and wavelength_nm {wavelength_nm!r} given: a spectral render "
                                f"draws its own wavelengths; give one or the other")
        model_dispersion_range(model)       # raises, naming the medium without dispersion
        return SpectralDecision(True, None, "forced on (--spectral)")
    if wavelength_nm is not None:
        return SpectralDecision(False, float(wavelength_nm), f"off: one wavelength given ({float(wavelength_nm):g} nm)")
    if forced is False:
        return SpectralDecision(False, None, "forced off")
    mono = monochromatic_wavelength(scene)
    if mono is not None:
        try:
            model.check_wavelength(mono)
            return SpectralDecision(False, mono, f"off: the scene's light is monochromatic ({mono:g} nm), rendered at "
                                                 f"that wavelength")
        except ValueError:
            return SpectralDecision(False, None, f"off: the scene's light is monochromatic ({mono:g} nm) but "
                                                 f"{model.source} cannot be traced there: rendered at the model's "
                                                 f"wavelength")
    if achromatic(scene):
        return SpectralDecision(False, None, "off: every colour is grey RGB and no spectrum is given (no stated "
                                             "spectrum): rendered at the model's design wavelength, "
                                             f"{model.wavelength_nm:g} nm")
    if not has_dispersion(model):
        return SpectralDecision(False, None, f"off: {model.source} has no dispersion data (one wavelength, "
                                             f"{model.design_wavelength_nm:g} nm)")
    if not emitted_spectra(scene):
        return SpectralDecision(False, None, "off: nothing in the scene emits light")
    return SpectralDecision(True, None, "on: the scene's light is not monochromatic and the model has dispersion data")


# ------------------------------------------------------------------ the passing pupil
def containing_region(region_for_geometry, model, flat: bool, range_nm, design_region):
    """A passing-pupil table (retinacl.pupil_region) that contains the passing set at every
    wavelength of the range: the sets shrink smoothly from short to long wavelengths
    (Navarro on axis: the area is 0.6 % larger at 380 nm than at 589 nm, 0.08 % smaller at
    780 nm), so the table of the largest of the sets at the range's ends and the design
    wavelength is grown, row by row, about its frame centre by the most any of the others
    reaches past it (polar check at 181 angles, plus 1e-4). Samples outside a wavelength's
    own set are blocked by the eye trace and carry nothing: unbiased, at the price of the
    blocked samples (~2 x the growth). The frames' area column (eq. 3's average over the
    set) is the largest set's. region_for_geometry(geometry) returns a table; design_region
    is the table at the design wavelength."""
    from .pupil_region import PupilRegion, catmull_rom, pad_rows
    from .retina import RetinaGeometry

    lo, hi = range_nm
    design = model.wavelength_nm
    regions = [design_region]
    for lam in (lo, hi):
        lam = float(min(max(lam, lo), hi))
        if lam != design:
            g = RetinaGeometry.from_model(model.configured(wavelength_nm=lam), flat=flat)
            regions.append(region_for_geometry(g))
    base = max(regions, key=lambda r: float(np.sum(r.frames[:, 3])))
    psi = np.linspace(0.0, math.pi, 181)
    growth = np.zeros(base.n_u)
    rows0 = pad_rows(base.residual)
    for r in regions:
        if r is base:
            continue
        rows = pad_rows(r.residual)
        for s in range(0, base.n_u, 64):
            k = np.arange(s, min(s + 64, base.n_u))
            ok = (r.frames[k, 1] > 0) & (base.frames[k, 1] > 0)
            k = k[ok]
            if len(k) == 0:
                continue
            P = np.broadcast_to(psi, (len(k), len(psi)))
            R = catmull_rom(np.broadcast_to(rows[k][:, None, :], (len(k), len(psi), rows.shape[1])), P, r.psi_step)
            c, a, b = (r.frames[k, j][:, None] for j in range(3))
            c0, a0, b0 = (base.frames[k, j][:, None] for j in range(3))
            X = (c + R * a * np.cos(P) - c0) / a0
            Y = R * b * np.sin(P) / b0
            ang = np.abs(np.arctan2(Y, X))
            R0 = catmull_rom(np.broadcast_to(rows0[k][:, None, :], (len(k), len(psi), rows0.shape[1])), ang,
                             base.psi_step)
            growth[k] = np.maximum(growth[k], np.max(np.hypot(X, Y) / R0, axis=1) - 1.0)
    growth = np.where(base.frames[:, 1] > 0, growth + 1e-4, 0.0)
    frames = base.frames.copy()
    frames[:, 1:3] *= (1.0 + growth)[:, None]
    out = PupilRegion(design_region.geometry, base.u_step, frames, base.residual, base.cdf,
                      f"{base.built_by}; spectral: contains {lo:g}-{hi:g} nm (growth <= {float(growth.max()):.2e})")
    out.growth = growth
    return out
