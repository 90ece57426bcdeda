"""Wave-PSF kick tables for diffraction in renders (host builder and float64 twin of
kernels/psf_kick.cl).

The estimator (issue 10 item 3; /work/notes/diffraction_proposal.md has the measurements)
----------------------------------------------------------------------------------------
For an incoherent scene the retinal irradiance is I(p) = integral E_ideal(q) h(p - q) dq:
E_ideal(q) = n_v^2 L(q) G(q) is the aberration-free image, L(q) the radiance along the chief
ray of the retina point q (the ray through the iris centre, traced out of the eye) and
G(q) = integral cos(theta) d omega over the directions from q that pass the iris (the
passing set's projected solid angle: the exact-irradiance renderer's E(p) of a uniform
field of unit radiance, over n_v^2); h(delta) is the normalised wave PSF (sum 1) of the
eccentricity, wavelength band and object vergence of q's chief ray: the fraction of the
power of the object point imaged at q that lands at q + delta. So with delta ~ h:

    I(p) = E_delta[ n_v^2 L(p - delta) G(p - delta) ]  ~  n_v^2 G(p) E_delta[ L(p - delta) ]

one chief ray per sample from q = p - delta, weighed by G at the sample's own retina point p
(G changes by < 1e-4 over a PSF). Its expectation for a uniform radiance field is n_v^2 L G(p),
exactly the exact-irradiance renderer's E(p): the tables carry G per zone and band, and the
PSF windows are normalised to 1 over the whole FFT period (nothing truncated or renormalised).
The PSF already holds the geometric aberration blur, so the kick *replaces* the pupil samples.
Under seed eq. 3 (IRRADIANCE_EXACT off) the weight is that mode's own factor (A_xp cos cos / R^2).

Depth. The PSF depends on the object's vergence V = 1 / distance (dioptres, measured along
the reverse-traced ray from where it leaves the first surface: V = 1 / t_hit in metres).
The tables have a vergence axis; each vergence's W is the distant-object W plus the point
source's spherical-wave term at the entrance pupil (``FieldWavefront.refocus``, measured
against a point-source trace to 0.002 waves RMS at 4 D). Between two tabulated vergences
(and two zones) the sampler picks one of the neighbouring tables with the linear weights: an
exact sample of the linearly interpolated PSF (a mixture), using no extra random dimension.
Measured (benchmarks/psf_kick.py): vergence nodes 0.2 waves of peak defocus apart (retinacl.
diffraction.vergence_nodes) err by <= 0.022 in MTF between nodes, 2 deg zones by <= 0.012, and
the sampled offsets of a size-96 table by <= 0.0033 (EE 0.003) against the exact PSF.
The renderer selects V from the first hit of the pixel's chief ray (a depth probe). Outside the
tabulated vergences or zones the sampler says "not covered" and the renderer samples the pupil
geometrically as without diffraction: the tables are built only where diffraction matters
(retinacl.diffraction), so that is within the rule's tolerance. A single tabulated vergence
or zone covers its whole axis (the fixed-focus shortcut). Where a depth edge lies
inside a PSF footprint, the PSF of the probed depth is applied to everything in the footprint
(the gather approximation of layered depth of field): the blurred side of an edge gets the
in-focus object's light blurred by the blurred side's PSF, a defocused foreground does not
spread over an in-focus background, and partial occlusion is not modelled; this affects a band
one PSF radius wide, small near focus where the tables are used.

Tables
------
Zones: retina points at the chief-ray retinal positions u_k of the given field angles (design
wavelength; u is retinacl.retina's position: the polar angle at the retina's conic centre,
or rho for a flat or open retina); each zone's PSF is computed in the vertical meridian (image
below the axis) in the local frame (e_s, e_m) of the retina's tangent plane at the chief
ray's retina point P': e_s = z x r (sagittal; +x of eye space there), e_m = -r projected on
the plane (meridional, toward the axis; +y there), r the point's radial unit vector. By
rotational symmetry a retina point at another azimuth uses the same table in its own frame.

PSF window: the FFT period of retinacl.psf (lambda / (n' d), d the pupil step in direction
cosines; >= 64 pupil samples keep it >= ~45 Airy radii wide), cut into size x size cells on
a per-axis sinh grid x = x0 sinh(A s), s in [-1, 1], A = asinh(L / (2 x0)): fine cells in the
core, coarse in the tails (x0 = WARP_AIRY * the Airy radius, at least WARP_EE50 * the PSF's
50 % encircled-energy radius). Cell masses are exact for the band-limited PSF: the integral
of its Fourier series over the cell (the OTF from the FFT). The sampled density is uniform in
s within a cell. Per table: the marginal CDF over rows (meridional) and each row's
conditional CDF over columns (sagittal), float32, each ending at exactly 1.

Device data (one float32 buffer, offsets in the header ``PsfKickHeader``):
  zone_u[n_zones]                  retinal position of each zone (increasing)
  vergence[n_vergences]            tabulated object vergences, D (increasing)
  zone[n_bands][n_zones] float4    (aim_r mm, G sr, field_deg, 0): aim_r is where the chief
                                   ray's vitreous line crosses the plane z = aim_plane_z (the
                                   paraxial exit pupil), along the point's radial direction
  warp[n_tables] float2            (x0 mm, A) per table
  cdf[n_tables][size + size^2]     marginal CDF then the conditional CDFs row by row
table index t = (band * n_zones + zone) * n_vergences + vergence.
"""

from __future__ import annotations

import hashlib
import math
import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from .blas_threads import single_threaded_blas
from . import paraxial, psf, structs, trace64
from .cache import save_npz
from .resources import cache_dir
from .retina import RetinaGeometry
from .status import Status
from .wavefront import FieldError, FieldWavefront, field_wavefront, model_at_wavelength

FORMAT_VERSION = 1
DEFAULT_SIZE = 96          # cells per axis: the Airy ring of the sampled offsets within 0.2 % (64: 1.4 %)
PUPIL_SAMPLES_STEP = 16   # pupil sample counts above the minimum are multiples of this
MIN_PUPIL_SAMPLES = 64     # FFT window >= ~45 Airy radii: the Airy tail beyond it (0.7 %) folds back inside
MAX_PUPIL_SAMPLES = 512
TARGET_STEP_WAVES = 0.35   # W changes by at most this between pupil samples at every tabulated vergence
WARP_AIRY = 0.5            # sinh-grid scale x0: this many Airy radii ...
WARP_EE50 = 0.5            # ... or this much of the PSF's EE50 radius, whichever is larger
N_DIRECTIONS = 128         # passing-set boundary: directions about the chief ray ...
N_BISECT = 32              # ... and bisection steps along each (done as SECTIONS-sections)
SECTIONS = 8               # a bracket is cut into this many parts per trace
ONE_MINUS_EPS = 1.0 - 2.0 ** -24

HEADER_DTYPE = np.dtype([("n_zones", np.int32), ("n_vergences", np.int32), ("n_bands", np.int32),
                         ("size", np.int32), ("stride", np.int32), ("param_kind", np.int32),
                         ("off_zone_u", np.int32), ("off_vergence", np.int32), ("off_zone", np.int32),
                         ("off_warp", np.int32), ("off_cdf", np.int32), ("aim_plane_z", np.float32)])
structs.register_struct("PsfKickHeader", HEADER_DTYPE)


class KickTableError(ValueError):
    """Bad input for the kick tables (says what to change)."""


# ------------------------------------------------------------------ one zone
@dataclass
class ZoneTables:
    """All vergences of one zone and band (what one cache file holds)."""
    field_deg: float
    wavelength_nm: float
    u: float                   # retinal position of P'
    aim_r_mm: float
    solid_angle_sr: float      # G
    vergences_D: np.ndarray
    cdf: np.ndarray            # (n_v, size + size^2) float32
    warp: np.ndarray           # (n_v, 2) float64: x0 (mm), A
    ee50_mm: np.ndarray        # (n_v,) of the exact PSF
    strehl: np.ndarray         # (n_v,)
    pupil_samples: int
    build_s: float = 0.0
    masses: np.ndarray | None = field(default=None, repr=False)   # (n_v, size, size), only when just built

    def arrays(self) -> dict:
        return {"scalars": np.array([self.field_deg, self.wavelength_nm, self.u, self.aim_r_mm, self.solid_angle_sr,
                                     self.pupil_samples, self.build_s]),
                "vergences_D": self.vergences_D, "cdf": self.cdf, "warp": self.warp, "ee50_mm": self.ee50_mm,
                "strehl": self.strehl, "version": np.array([FORMAT_VERSION])}

    @classmethod
    def from_arrays(cls, a) -> "ZoneTables":
        if int(a["version"][0]) != FORMAT_VERSION:
            raise ValueError(f"format version {int(a['version'][0])}, expected {FORMAT_VERSION}")
        f, lam, u, aim, g, n_p, t = (float(x) for x in a["scalars"])
        return cls(f, lam, u, aim, g, np.array(a["vergences_D"]), np.array(a["cdf"], np.float32), np.array(a["warp"]),
                   np.array(a["ee50_mm"]), np.array(a["strehl"]), int(n_p), t)


def sinh_edges(x0: float, A: float, size: int) -> np.ndarray:
    """Cell edges x0 sinh(A s) at s = -1 .. 1 in `size` steps (mm)."""
    return x0 * np.sinh(A * np.linspace(-1.0, 1.0, size + 1))


def cell_masses(p: psf.PSF, edges_mm: np.ndarray) -> np.ndarray:
    """Power fraction in each cell [y_i, y_i+1] x [x_j, x_j+1] (rows y, columns x) of the
    band-limited PSF: its Fourier series a_k = OTF_k / L^2 (period L = the FFT window)
    integrated over the cell, B_k = integral of exp(2 pi i k x / L) dx, mass = Re(B_y OTF B_x^T) / L^2.
    Exact for the discretised pupil (the intensity is a trigonometric polynomial of degree
    below the pupil samples)."""
    L = p.window_mm
    otf = np.fft.fft2(np.fft.ifftshift(p.intensity))
    reach = p.pupil.samples + 1
    k = np.concatenate([np.arange(0, reach + 1), np.arange(-reach, 0)])
    sub = otf[np.ix_(k % p.size, k % p.size)]
    w = 2j * np.pi * k / L
    safe = np.where(k == 0, 1.0, w)
    E = np.exp(np.outer(edges_mm, w))                           # (size + 1, nk)
    B = np.where(k == 0, np.diff(edges_mm)[:, None], (E[1:] - E[:-1]) / safe)
    m = (B @ sub @ B.T).real / (L * L)
    m = np.maximum(m, 0.0)
    return m / m.sum()


def cdfs(masses: np.ndarray) -> np.ndarray:
    """Marginal CDF over rows then each row's conditional CDF over columns (float32, each
    ending at exactly 1; an empty row gets a uniform conditional CDF)."""
    n = masses.shape[0]
    rows = masses.sum(axis=1)
    marginal = np.cumsum(rows) / rows.sum()
    cond = np.cumsum(masses, axis=1)
    total = cond[:, -1:]
    uniform = np.broadcast_to(np.arange(1, n + 1) / n, masses.shape)
    cond = np.where(total > 0, cond / np.where(total > 0, total, 1.0), uniform)
    out = np.concatenate([marginal, cond.ravel()]).astype(np.float32)
    out[n - 1] = 1.0
    out[n + n - 1::n] = 1.0
    return out


def ee50_mm(p: psf.PSF) -> float:
    """50 % encircled-energy radius about P' from the FFT pixels (to a pixel; sets the warp only)."""
    c = p.coordinates_mm
    r = np.hypot(*np.meshgrid(c, c)).ravel()
    order = np.argsort(r)
    cum = np.cumsum(p.intensity.ravel()[order])
    return float(r[order][np.searchsorted(cum, 0.5)])


def passing_solid_angle(fw: FieldWavefront, n_dir: int = N_DIRECTIONS, n_bisect: int = N_BISECT) -> float:
    """G of the chief ray's retina point P': the area, in direction cosines (alpha, beta) on
    the tangent-plane axes, of the directions from P' whose reverse-traced rays leave the eye
    through the real iris and every lens edge (d omega cos theta = d alpha d beta). The region
    is star-shaped about the chief ray's direction; its boundary by bisection along n_dir
    directions, area = 1/2 sum r^2 d phi."""
    surfaces = fw.model.surface_array(float64=True)
    chief = -(fw.image_point - fw.sphere_vertex) / fw.radius_mm     # outward chief direction
    c0 = np.array([-(chief @ fw.axis_x), -(chief @ fw.axis_y)])    # in the (alpha, beta) of s = -direction
    phi = 2 * np.pi * (np.arange(n_dir) + 0.5) / n_dir
    u = np.stack([np.cos(phi), np.sin(phi)], -1)

    def passes(r):
        """Whether the ray at radius r[i, ...] along direction i leaves the eye (r's shape)."""
        ab = (c0 + r.reshape(n_dir, -1)[..., None] * u[:, None, :]).reshape(-1, 2)
        s2 = np.sum(ab * ab, axis=-1)
        ok = s2 < 1.0
        d = (-ab[:, :1] * fw.axis_x - ab[:, 1:] * fw.axis_y
             + np.sqrt(np.maximum(1.0 - s2, 0.0))[:, None] * fw.normal)
        res = trace64.trace(surfaces, np.broadcast_to(fw.image_point, d.shape), d, reverse=True)
        return (ok & (res.status == Status.OK)).reshape(r.shape)

    if not passes(np.zeros((n_dir, 1)))[0, 0]:
        raise FieldError(f"field {fw.field_deg:g} deg: the chief ray's reverse trace does not leave the eye")
    lo, hi = np.zeros(n_dir), np.full(n_dir, 0.05)
    for _ in range(20):
        ok = passes(hi)
        if not ok.any():
            break
        lo, hi = np.where(ok, hi, lo), np.where(ok, hi * 2.0, hi)
    # n_bisect halvings of each bracket, SECTIONS - 1 radii a trace (each trace costs about as
    # much for 128 rays as for 900: numpy's per-call overhead): the bracket's first failing radius
    frac = np.arange(1, SECTIONS) / SECTIONS
    for _ in range(math.ceil(n_bisect / math.log2(SECTIONS))):
        r = lo[:, None] + (hi - lo)[:, None] * frac
        ok = passes(r)
        first_fail = np.where(ok.all(axis=1), len(frac), np.argmin(ok, axis=1))
        rows = np.arange(n_dir)
        lo = np.where(first_fail > 0, r[rows, np.maximum(first_fail - 1, 0)], lo)
        hi = np.where(first_fail < len(frac), r[rows, np.minimum(first_fail, len(frac) - 1)], hi)
    r = 0.5 * (lo + hi)
    return float(0.5 * np.sum(r * r) * 2 * np.pi / n_dir)


def chief_aim_radius(fw: FieldWavefront, plane_z: float) -> float:
    """Radial coordinate (along P's outward radial direction) where the chief ray's vitreous
    line crosses z = plane_z."""
    d = (fw.image_point - fw.sphere_vertex) / fw.radius_mm        # toward the retina
    point = fw.image_point - (fw.image_point[2] - plane_z) / d[2] * d
    rho = math.hypot(fw.image_point[0], fw.image_point[1])
    radial = fw.image_point[:2] / rho if rho > 0 else np.array([0.0, -1.0])
    return float(point[:2] @ radial)


def _pupil_samples(fw: FieldWavefront, vergences, pupil_samples):
    if pupil_samples is not None:
        return fw.pupil_grid(int(pupil_samples))
    n = MIN_PUPIL_SAMPLES
    for _ in range(3):
        grid = fw.pupil_grid(n)
        step = max(fw.refocus(grid, v).max_step_waves() for v in vergences)
        if step <= TARGET_STEP_WAVES * 1.0001:
            return grid
        need = int(math.ceil(n * step / TARGET_STEP_WAVES))
        if need > MAX_PUPIL_SAMPLES:
            raise KickTableError(f"{fw.model.source}: field {fw.field_deg:g} deg, vergences up to "
                                 f"{max(vergences):g} D: the wavefront needs {need} pupil samples (at most "
                                 f"{MAX_PUPIL_SAMPLES}); diffraction is negligible there: leave those vergences "
                                 f"or fields out (retinacl.diffraction gives the range)")
        # up to a multiple of PUPIL_SAMPLES_STEP: the rule and the tables of a zone, asking for
        # nearby counts at their vergences, then share one grid (wavefront.field_wavefront)
        n = min(MAX_PUPIL_SAMPLES, PUPIL_SAMPLES_STEP * math.ceil(need / PUPIL_SAMPLES_STEP))
    return grid


@single_threaded_blas()     # beside PoCL's threads (retinacl.blas_threads)
def build_zone(model, field_deg: float, wavelength_nm: float, vergences_D, size: int = DEFAULT_SIZE,
               pupil_samples: int | None = None) -> ZoneTables:
    """Tables of one zone and band at every vergence (see the module docstring)."""
    t0 = time.perf_counter()
    fw = field_wavefront(model, field_deg, wavelength_nm)      # shared with the diffraction rule of its zone
    vergences = np.asarray(vergences_D, dtype=np.float64)
    grid0 = _pupil_samples(fw, vergences, pupil_samples)
    n_fft = psf.next_fast_len(2 * grid0.samples)
    A_ab = (np.ptp(np.meshgrid(grid0.alpha, grid0.beta)[0][grid0.inside]) / 2,
            np.ptp(np.meshgrid(grid0.alpha, grid0.beta)[1][grid0.inside]) / 2)
    airy = 3.8317059702075125 * fw.wavelength_nm * 1e-6 / (2 * np.pi * fw.n_image * math.sqrt(A_ab[0] * A_ab[1]))
    n_v = len(vergences)
    cdf = np.empty((n_v, size + size * size), np.float32)
    warp, ee50, strehl = np.empty((n_v, 2)), np.empty(n_v), np.empty(n_v)
    masses = np.empty((n_v, size, size))
    for j, v in enumerate(vergences):
        g = fw.refocus(grid0, v)
        g.check_sampling()
        p = psf.compute(g, n_fft)
        ee50[j], strehl[j] = ee50_mm(p), p.strehl
        x0 = max(WARP_AIRY * airy, WARP_EE50 * ee50[j])
        A = math.asinh(p.window_mm / 2 / x0)
        warp[j] = (x0, A)
        masses[j] = cell_masses(p, sinh_edges(x0, A, size))
        cdf[j] = cdfs(masses[j])
    geo = RetinaGeometry.from_model(fw.model)
    u, _ = geo.param_of_point(fw.image_point)
    plane_z = paraxial.analyse(fw.model).exit_pupil.z_mm
    return ZoneTables(float(field_deg), float(fw.wavelength_nm), float(u), chief_aim_radius(fw, plane_z),
                      passing_solid_angle(fw), vergences, cdf, warp, ee50, strehl, grid0.samples,
                      time.perf_counter() - t0, masses)


# ------------------------------------------------------------------ cache
def _zone_key(model, field_deg, wavelength_nm, vergences, size, pupil_samples) -> str:
    m = model_at_wavelength(model, wavelength_nm)
    h = hashlib.sha1()
    h.update(m.surface_array(float64=True).tobytes())
    h.update(np.array([FORMAT_VERSION, field_deg, m.wavelength_nm, size, pupil_samples or 0, MIN_PUPIL_SAMPLES,
                       TARGET_STEP_WAVES, WARP_AIRY, WARP_EE50, N_DIRECTIONS, PUPIL_SAMPLES_STEP], np.float64).tobytes())
    h.update(np.asarray(vergences, np.float64).tobytes())
    h.update(trace64.source_fingerprint().encode())      # the zone's rays are traced on the device
    return h.hexdigest()[:24]


def zone_tables(model, field_deg, wavelength_nm, vergences_D, size=DEFAULT_SIZE, pupil_samples=None, cache=True) -> ZoneTables:
    """One zone's tables from the on-disk cache (cache_dir('psf_kick')), built on a miss; an
    unreadable entry is removed and rebuilt with a one-line warning."""
    if not cache:
        return build_zone(model, field_deg, wavelength_nm, vergences_D, size, pupil_samples)
    path = cache_dir("psf_kick") / (_zone_key(model, field_deg, wavelength_nm, vergences_D, size, pupil_samples) + ".npz")
    if path.exists():
        try:
            with np.load(path) as a:
                z = ZoneTables.from_arrays(a)
            if z.cdf.shape != (len(vergences_D), size + size * size):
                raise ValueError(f"table shape {z.cdf.shape}")
            return z
        except Exception as exc:  # noqa: BLE001 - any unreadable entry is rebuilt
            warnings.warn(f"retinacl: unreadable PSF-kick cache entry {path} ({type(exc).__name__}: {exc}); "
                          f"rebuilding it", stacklevel=2)
            path.unlink(missing_ok=True)
    z = build_zone(model, field_deg, wavelength_nm, vergences_D, size, pupil_samples)
    save_npz(path, **z.arrays())    # atomic, per process; a folder that cannot be written only costs time
    return z


# ------------------------------------------------------------------ all zones
@dataclass
class KickTables:
    """The tables of a set of zones x bands x vergences, their device form and the float64
    twin of kernels/psf_kick.cl."""
    zones: list[list[ZoneTables]]     # [band][zone]
    fields_deg: np.ndarray
    wavelengths_nm: np.ndarray
    vergences_D: np.ndarray
    size: int
    param_kind: int
    aim_plane_z: float
    header: np.ndarray = field(init=False, repr=False)
    data: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        self.header, self.data = self._pack()

    @property
    def n_tables(self) -> int:
        return len(self.wavelengths_nm) * len(self.fields_deg) * len(self.vergences_D)

    @property
    def build_seconds(self) -> np.ndarray:
        return np.array([[z.build_s for z in band] for band in self.zones])

    def _pack(self):
        nz, nv, nb, n = len(self.fields_deg), len(self.vergences_D), len(self.wavelengths_nm), self.size
        stride = n + n * n
        zone_u = np.array([z.u for z in self.zones[0]], np.float32)
        zone = np.array([[(z.aim_r_mm, z.solid_angle_sr, z.field_deg, 0.0) for z in band] for band in self.zones],
                        np.float32).reshape(-1)
        warp = np.concatenate([z.warp for band in self.zones for z in band]).astype(np.float32).reshape(-1)
        cdf = np.concatenate([z.cdf for band in self.zones for z in band]).reshape(-1)
        parts = [zone_u, self.vergences_D.astype(np.float32), zone, warp, cdf]
        offsets = np.cumsum([0] + [len(a) for a in parts])
        h = np.zeros((), HEADER_DTYPE)
        h["n_zones"], h["n_vergences"], h["n_bands"], h["size"], h["stride"] = nz, nv, nb, n, stride
        h["param_kind"], h["aim_plane_z"] = self.param_kind, self.aim_plane_z
        for name, off in zip(("off_zone_u", "off_vergence", "off_zone", "off_warp", "off_cdf"), offsets[:-1]):
            h[name] = off
        return h, np.concatenate(parts).astype(np.float32)

    def _section(self, name, count, width=1):
        off = int(self.header[name])
        return self.data[off:off + count * width].astype(np.float64).reshape((count, width) if width > 1 else count)

    def device_arrays(self):
        """(header record, float32 data) for kernels/psf_kick.cl."""
        return self.header, self.data

    @property
    def nbytes(self) -> int:
        return int(self.data.nbytes + self.header.nbytes)

    # -------------------------------------------------------------- twin
    def zone_data(self, u, band: int = 0):
        """(aim_r mm, G sr) at retinal positions u, linear in u between zones (twin of
        psf_kick_zone); u outside the zones takes the nearest zone."""
        nz = int(self.header["n_zones"])
        zu = self._section("off_zone_u", nz)
        z = self._section("off_zone", int(self.header["n_bands"]) * nz, 4)[band * nz:(band + 1) * nz]
        k, t, _ = _interval(zu, np.clip(np.asarray(u, np.float64), zu[0], zu[-1]))
        k1 = np.minimum(k + 1, nz - 1)
        return (1 - t) * z[k, 0] + t * z[k1, 0], (1 - t) * z[k, 1] + t * z[k1, 1]

    def sample(self, u, vergence, band, xi):
        """Twin of psf_kick_sample: (delta (..., 2) mm in (e_s, e_m), covered (...)) for retinal
        positions u, object vergences (D), band index and uniform pairs xi (..., 2)."""
        h = self.header
        nz, nv, n = int(h["n_zones"]), int(h["n_vergences"]), int(h["size"])
        zu = self._section("off_zone_u", nz)
        vg = self._section("off_vergence", nv)
        warp = self._section("off_warp", self.n_tables, 2)
        xi = np.asarray(xi, np.float64)
        u, vergence = np.broadcast_arrays(np.asarray(u, np.float64), np.asarray(vergence, np.float64), xi[..., 0])[:2]
        shape = u.shape
        u, vergence = u.ravel(), vergence.ravel()
        x, y2 = xi[..., 0].ravel().copy(), xi[..., 1].ravel()
        kz, tz, okz = _interval(zu, u)
        kv, tv, okv = _interval(vg, vergence)
        kz, x = _choose(kz, tz, x)
        kv, x = _choose(kv, tv, x)
        x = np.minimum(x, ONE_MINUS_EPS)
        t = (int(band) * nz + kz) * nv + kv
        seg = t * (n + 1)                       # the marginal's segment; row r's is seg + 1 + r
        rows, fy = self._search(seg, x)
        cols, fx = self._search(seg + 1 + rows, np.asarray(y2, np.float64))
        x0, A = warp[t, 0], warp[t, 1]
        sy = A * (2.0 * (rows + fy) / n - 1.0)
        sx = A * (2.0 * (cols + fx) / n - 1.0)
        delta = np.stack([x0 * np.sinh(sx), x0 * np.sinh(sy)], -1)
        ok = okz & okv
        delta = np.where(ok[:, None], delta, 0.0)
        return delta.reshape(shape + (2,)), ok.reshape(shape)

    def density(self, u, vergence, band, delta):
        """Twin of psf_kick_density: density (per mm^2) of the interpolated PSF that ``sample``
        draws from, at offsets delta (..., 2) mm, for retinal positions u and vergences V
        (clamped to the tabulated ones); 0 where u is outside the zones or delta outside the window."""
        h = self.header
        nz, nv, n, stride = int(h["n_zones"]), int(h["n_vergences"]), int(h["size"]), int(h["stride"])
        zu = self._section("off_zone_u", nz)
        vg = self._section("off_vergence", nv)
        warp = self._section("off_warp", self.n_tables, 2)
        delta = np.asarray(delta, np.float64)
        u, v = np.broadcast_arrays(np.asarray(u, np.float64), np.asarray(vergence, np.float64), delta[..., 0])[:2]
        shape = u.shape
        u, v, d = u.ravel(), np.clip(v.ravel(), vg[0], vg[-1]), delta.reshape(-1, 2)
        kz, tz, okz = _interval(zu, u)
        kv, tv, _ = _interval(vg, v)
        cdf = self.data[int(h["off_cdf"]):].astype(np.float64)
        total = np.zeros(len(u))
        for a in (0, 1):
            for b in (0, 1):
                w = (tz if a else 1 - tz) * (tv if b else 1 - tv)
                live = w > 0
                t = (int(band) * nz + np.minimum(kz + a, nz - 1)) * nv + np.minimum(kv + b, nv - 1)
                x0, A = warp[t, 0], warp[t, 1]
                c = (np.arcsinh(d / x0[:, None]) / A[:, None] + 1) * 0.5 * n
                inside = np.all((c >= 0) & (c < n), axis=-1)
                col, row = (np.clip(np.floor(c), 0, n - 1).astype(np.int64)[:, k] for k in (0, 1))
                base = t * stride
                p_row = cdf[base + row] - np.where(row > 0, cdf[base + np.maximum(row - 1, 0)], 0.0)
                cond = base + n + row * n
                p_col = cdf[cond + col] - np.where(col > 0, cdf[cond + np.maximum(col - 1, 0)], 0.0)
                ds = 2.0 / n
                s0 = -1.0 + ds * np.stack([col, row], -1)
                width = x0[:, None] * (np.sinh(A[:, None] * (s0 + ds)) - np.sinh(A[:, None] * s0))
                total += np.where(live & inside, w * p_row * p_col / (width[:, 0] * width[:, 1]), 0.0)
        return np.where(okz, total, 0.0).reshape(shape)

    def _search(self, segment, x):
        """First index i with x < c[i] in CDF segments c (each `size` values: a table's marginal,
        then its rows) and the fraction of x within [c[i-1], c[i]) (twin of psf_kick_search).
        One global search: segment s's values offset by 2 s are increasing over all segments."""
        n = self.size
        if getattr(self, "_keys", None) is None:
            c = self.data[int(self.header["off_cdf"]):].astype(np.float64)
            self._cdf = c
            self._keys = c + 2.0 * (np.arange(len(c)) // n)
        i = np.minimum(np.searchsorted(self._keys, x + 2.0 * segment, side="right") - segment * n, n - 1)
        base = segment * n
        lo = np.where(i > 0, self._cdf[base + np.maximum(i - 1, 0)], 0.0)
        hi = self._cdf[base + i]
        return i, np.clip((x - lo) / np.where(hi > lo, hi - lo, 1.0), 0.0, 1.0)

    def table_masses(self, table: int) -> np.ndarray:
        """(size, size) cell probabilities of one table from its float32 CDFs (rows y, cols x)."""
        n, off = self.size, int(self.header["off_cdf"]) + table * int(self.header["stride"])
        c = self.data[off:off + n + n * n].astype(np.float64)
        rows = np.diff(np.concatenate([[0.0], c[:n]]))
        cond = np.diff(np.concatenate([np.zeros((n, 1)), c[n:].reshape(n, n)], axis=1), axis=1)
        return rows[:, None] * cond

    def binned_masses(self, table: int, x_edges, y_edges) -> np.ndarray:
        """Probability of one table's sampled density in the bins [y_i, y_i+1] x [x_j, x_j+1]
        (mm): the density is uniform in the sinh coordinate within each cell, so a bin takes
        each cell's mass times its overlap fraction in s along each axis."""
        x0, A = self._section("off_warp", self.n_tables, 2)[table]
        n = self.size

        def overlap(edges):
            s = np.clip((np.arcsinh(np.asarray(edges, np.float64) / x0) / A + 1) / 2 * n, 0, n)   # in cells
            cells = np.arange(n)
            lo = np.clip(s[:-1, None] - cells[None, :], 0, 1)
            hi = np.clip(s[1:, None] - cells[None, :], 0, 1)
            return hi - lo                                                    # (bins, cells)

        return overlap(y_edges) @ self.table_masses(table) @ overlap(x_edges).T

    def table_edges(self, table: int) -> np.ndarray:
        x0, A = self._section("off_warp", self.n_tables, 2)[table]
        return sinh_edges(x0, A, self.size)

    def table_index(self, band: int, zone: int, vergence: int) -> int:
        return (band * len(self.fields_deg) + zone) * len(self.vergences_D) + vergence


def source_point(p, n, radial, delta):
    """q = p - delta_s e_s - delta_m e_m on the tangent plane at p (twin of psf_kick_source_point_packet)."""
    p, n, radial, delta = (np.asarray(a, np.float64) for a in (p, n, radial, delta))
    zero = np.zeros(radial.shape[:-1])
    e_s = np.stack([-radial[..., 1], radial[..., 0], zero], -1)
    m = np.stack([-radial[..., 0], -radial[..., 1], zero], -1)
    e_m = m - np.sum(m * n, axis=-1, keepdims=True) * n
    e_m /= np.linalg.norm(e_m, axis=-1, keepdims=True)
    return p - delta[..., :1] * e_s - delta[..., 1:] * e_m


def chief_direction(q, aim_r, aim_z):
    """Unit direction from q toward the aim point (twin of psf_kick_chief_direction and its packet form)."""
    q = np.asarray(q, np.float64)
    rho = np.hypot(q[..., 0], q[..., 1])
    safe = np.where(rho > 0, rho, 1.0)
    radial = np.stack([np.where(rho > 0, q[..., 0] / safe, 1.0), np.where(rho > 0, q[..., 1] / safe, 0.0)], -1)
    aim = np.concatenate([np.asarray(aim_r)[..., None] * radial, np.broadcast_to(aim_z, rho.shape)[..., None]], -1)
    to = aim - q
    return to / np.linalg.norm(to, axis=-1, keepdims=True)


def _interval(x, v):
    """Interval k (x[k] <= v < x[k+1], the last node in the last interval), weight t, and
    whether x[0] <= v <= x[-1]; a single node covers every v but NaN (twin of psf_kick_interval)."""
    n = len(x)
    ok = (v >= x[0]) & (v <= x[-1])
    if n == 1:
        return np.zeros(v.shape, np.int64), np.zeros(v.shape), ~np.isnan(v)
    k = np.clip(np.searchsorted(x, v, side="right") - 1, 0, n - 2)
    t = np.clip((v - x[k]) / (x[k + 1] - x[k]), 0.0, 1.0)
    return k, np.where(ok, t, 0.0), ok


def _choose(k, t, x):
    """Mixture choice reusing x: node k with probability 1 - t (x rescaled into [0, 1))."""
    keep = 1.0 - t
    hi = x >= keep
    x = np.where(hi, (x - keep) / np.where(t > 0, t, 1.0), x / np.where(keep > 0, keep, 1.0))
    return k + hi, np.minimum(x, ONE_MINUS_EPS)




def kick_tables(model, fields_deg, wavelengths_nm=None, vergences_D=(0.0,), size: int = DEFAULT_SIZE,
                pupil_samples: int | None = None, cache: bool = True, progress: bool = False) -> KickTables:
    """PSF-kick tables of `model` for zones at the chief-ray retina points of `fields_deg`
    (increasing, design wavelength), bands `wavelengths_nm` (None: the design wavelength; others
    need the model's dispersion, ``EyeModel.configured(wavelength_nm=...)``) and object vergences
    `vergences_D` (increasing, dioptres >= 0). Zones are built (or read from the cache) one at a
    time: pass only the fields the image covers."""
    fields = np.asarray(fields_deg, dtype=np.float64).ravel()
    vergences = np.asarray(vergences_D, dtype=np.float64).ravel()
    lams = np.array([model.wavelength_nm] if wavelengths_nm is None else wavelengths_nm, dtype=np.float64).ravel()
    for name, a in (("fields_deg", fields), ("vergences_D", vergences)):
        if len(a) == 0 or np.any(np.diff(a) <= 0) or not np.all(np.isfinite(a)):
            raise KickTableError(f"{model.source}: {name} = {a.tolist()} must be a non-empty increasing list")
    if vergences[0] < 0:
        raise KickTableError(f"{model.source}: vergences_D = {vergences.tolist()}: object vergences are >= 0 "
                             f"(1 / distance in metres)")
    if any(model.stop.decentration_mm):
        raise KickTableError(f"{model.source}: [[surface]] {model.stop.name!r}: key 'decentration_mm' = "
                             f"{list(model.stop.decentration_mm)!r}; the kick tables rotate one meridian's PSFs to "
                             f"every azimuth and need a rotationally symmetric eye")
    if not (isinstance(size, (int, np.integer)) and 8 <= size <= 256):
        raise KickTableError(f"size = {size!r}: use an integer from 8 to 256 (cells per axis)")
    geo = RetinaGeometry.from_model(model)
    zones = []
    items = [(b, f) for b in range(len(lams)) for f in fields]
    bar = None
    if progress:
        from .progress import bar as progress_bar

        # shown after 0.3 s only: zones read from the cache (a warm render, ~1 ms each) show nothing
        bar = progress_bar(total=len(items), desc="PSF-kick tables", unit="zone", leave=False, delay=0.3)
    for b, lam in enumerate(lams):
        row = []
        for f in fields:
            field_b = f if b == 0 and math.isclose(lam, model.wavelength_nm) else _field_at_u(model, geo, f, lam)
            row.append(zone_tables(model, field_b, lam, vergences, size, pupil_samples, cache))
            if bar is not None:
                bar.update()
        zones.append(row)
    if bar is not None:
        bar.close()
    return KickTables(zones, fields, lams, vergences, int(size), geo.param_kind,
                      float(paraxial.analyse(model).exit_pupil.z_mm))


def _field_at_u(model, geo, field_deg, wavelength_nm):
    """Field angle whose chief ray lands, at wavelength_nm, where the design wavelength's chief
    ray of field_deg lands (the zones are retina points; chromatic magnification moves the field)."""
    target, _ = geo.param_of_point(FieldWavefront(model, field_deg).image_point)
    f = float(field_deg)
    for _ in range(8):
        u0, _ = geo.param_of_point(FieldWavefront(model, f, wavelength_nm).image_point)
        if abs(u0 - target) < 1e-10 or f == 0.0:
            break
        u1, _ = geo.param_of_point(FieldWavefront(model, f + 1e-3, wavelength_nm).image_point)
        f -= (u0 - target) / ((u1 - u0) / 1e-3)
    return f
