"""FFT point-spread function on the retina's tangent plane, Strehl ratio, encircled energy.

The pupil function P(alpha, beta) = a exp(-i k W) of ``wavefront.PupilGrid`` (direction
cosines on the tangent-plane axes at the chief ray's retina point P') gives the field
U(x, y) = sum P exp(+i k n' (alpha x + beta y)) (Debye integral; Born & Wolf, Principles
of Optics, 8.8.1), k = 2 pi / lambda (vacuum). With pupil spacing d and an N x N FFT the
PSF pixel is lambda / (n' N d) and the window lambda / (n' d), centred on P'. N >= 2 x the
pupil samples keeps the intensity (whose spectrum is the pupil's autocorrelation, twice the
pupil wide) unaliased; the default is 4x.

Intensities are fractions of the power through the pupil per pixel (they sum to 1 over
the window). Axes: x sagittal (+x of eye space), y meridional (+y of eye space projected
onto the tangent plane); ``intensity[row, col]`` is (y, x).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .wavefront import FieldError, PupilGrid

OVERSAMPLING = 4


@dataclass
class PSF:
    """A sampled point-spread function (the FFT of the pupil function) on its image-plane grid."""
    intensity: np.ndarray   # (N, N), fftshifted: P' at [N // 2, N // 2]
    pixel_mm: float
    strehl: float           # sampled peak / peak of the same pupil without aberration
    wavelength_nm: float
    n_image: float
    pupil: PupilGrid

    @property
    def size(self) -> int:
        return self.intensity.shape[0]

    @property
    def coordinates_mm(self) -> np.ndarray:
        """Pixel centre coordinates (the same along x and y), 0 at P'."""
        return (np.arange(self.size) - self.size // 2) * self.pixel_mm

    @property
    def window_mm(self) -> float:
        return self.size * self.pixel_mm

    def centroid_mm(self) -> np.ndarray:
        c = self.coordinates_mm
        return np.array([np.sum(self.intensity.sum(axis=0) * c), np.sum(self.intensity.sum(axis=1) * c)])

    def rms_radius_mm(self, within_mm: float | None = None, centre=None) -> float:
        """Root-mean-square distance from `centre` (default: the centroid) over the pixels
        within `within_mm` of it (default: the whole window). The Airy pattern's tails fall as
        r^-3, so its second moment grows with the radius it is taken over; give `within_mm`."""
        c = self.coordinates_mm
        centre = self.centroid_mm() if centre is None else np.asarray(centre)
        X, Y = np.meshgrid(c - centre[0], c - centre[1], indexing="xy")
        r2 = X * X + Y * Y
        m = np.ones_like(r2, bool) if within_mm is None else r2 <= within_mm ** 2
        return float(np.sqrt(np.sum(self.intensity[m] * r2[m]) / np.sum(self.intensity[m])))

    def encircled_energy(self, radii_mm, centre=None) -> np.ndarray:
        """Fraction of the power within each radius of `centre` (default: the centroid).

        Exact for the band-limited PSF, not a pixel count: the disc's indicator has the
        Fourier transform r J1(2 pi r f) / f, so by Parseval EE(r) = sum over the OTF's
        frequencies f_k (spacing 1/window) of OTF_k exp(2 pi i f_k . c) r J1(2 pi r |f_k|)
        / (|f_k| window^2), the k = 0 term pi r^2 / window^2."""
        from scipy.special import j1    # here, not at import: scipy.special costs ~0.25 s

        radii = np.atleast_1d(np.asarray(radii_mm, dtype=np.float64))
        centre = self.centroid_mm() if centre is None else np.asarray(centre, dtype=np.float64)
        N, L = self.size, self.window_mm
        otf = np.fft.fft2(np.fft.ifftshift(self.intensity))
        k = np.fft.fftfreq(N, d=1.0 / N)
        KX, KY = np.meshgrid(k, k, indexing="xy")
        reach = self.pupil.samples + 2  # the OTF vanishes beyond the pupil's autocorrelation (its width)
        keep = (np.abs(KX) <= reach) & (np.abs(KY) <= reach)
        fx, fy = KX[keep] / L, KY[keep] / L
        coef = (otf[keep] * np.exp(2j * np.pi * (fx * centre[0] + fy * centre[1]))).real / L ** 2
        # The kernel depends on |f| only: sum the coefficients per integer |k|^2 first (a few
        # thousand distinct values against (2 reach + 1)^2 frequencies), then one J1 per value.
        k2 = np.rint(KX[keep] ** 2 + KY[keep] ** 2).astype(np.int64)
        per_k2 = np.bincount(k2, weights=coef)
        present = np.flatnonzero(np.bincount(k2))
        c, f = per_k2[present], np.sqrt(present) / L
        zero = f == 0
        out = np.empty(len(radii))
        for i, r in enumerate(radii):
            kern = np.where(zero, np.pi * r * r, r * j1(2 * np.pi * r * f) / np.where(zero, 1.0, f))
            out[i] = np.sum(c * kern)
        return out


def next_fast_len(target: int) -> int:
    """The least 11-smooth length >= target (2^a 3^b 5^c 7^d 11^e, the factors pocketfft
    transforms directly): scipy.fft.next_fast_len(target) for complex transforms, without
    importing scipy.fft (~0.25 s of a first render; numpy.fft is the same pocketfft)."""
    target = int(target)
    if target <= 1:
        return 1
    odd = {1}                       # the odd 11-smooth numbers below 2 target (a power of two is within it)
    for f in (3, 5, 7, 11):
        odd = {m * f ** k for m in odd for k in range(int(math.log(2 * target / m, f)) + 1)}
    # for each, the least m 2^a >= target: 2^a >= ceil(target / m)
    return min(m << (-(-target // m) - 1).bit_length() for m in odd)


def compute(grid: PupilGrid, size: int | None = None) -> PSF:
    """The FFT PSF of a pupil grid (size: FFT length, default OVERSAMPLING x the pupil samples)."""
    n = grid.samples
    size = next_fast_len(OVERSAMPLING * n) if size is None else int(size)
    if size < 2 * n:
        raise FieldError(f"PSF grid of {size} for {n} pupil samples aliases the intensity: use at least "
                         f"{2 * n} (--psf-size {2 * n}) or fewer pupil samples")
    lam_mm = grid.wavelength_nm * 1e-6
    P = grid.amplitude * np.exp(-2j * np.pi * grid.opd_mm / lam_mm)
    field = np.abs(np.fft.ifft2(P, s=(size, size)) * size * size) ** 2   # e^{+i k n' s.x}
    power = field.sum()
    perfect_peak = np.sum(grid.amplitude) ** 2
    intensity = np.fft.fftshift(field / power)
    return PSF(intensity=intensity, pixel_mm=lam_mm / (grid.n_image * size * grid.step),
               strehl=float(field.max() / perfect_peak), wavelength_nm=grid.wavelength_nm,
               n_image=grid.n_image, pupil=grid)


def intensity_at(grid: PupilGrid, points_mm) -> np.ndarray:
    """PSF (fraction of the pupil's power per mm^2) at arbitrary tangent-plane points (..., 2),
    by the direct Fourier sum over the pupil samples (no FFT grid)."""
    pts = np.asarray(points_mm, dtype=np.float64)
    flat = pts.reshape(-1, 2)
    lam_mm = grid.wavelength_nm * 1e-6
    k = 2 * np.pi / lam_mm
    A, B = np.meshgrid(grid.alpha, grid.beta, indexing="xy")
    m = grid.inside
    P = (grid.amplitude * np.exp(-1j * k * grid.opd_mm))[m]
    a, b = A[m], B[m]
    out = np.empty(len(flat))
    for s in range(0, len(flat), 256):
        chunk = flat[s:s + 256]
        phase = np.exp(1j * k * grid.n_image * (np.outer(chunk[:, 0], a) + np.outer(chunk[:, 1], b)))
        out[s:s + 256] = np.abs(phase @ P) ** 2
    # normalise: total power = sum |P|^2 d^2 (k n')^2 / (2 pi)^2 ... per unit area of the tangent plane
    scale = (grid.step * k * grid.n_image / (2 * math.pi)) ** 2 / np.sum(np.abs(P) ** 2)
    return (out * scale).reshape(pts.shape[:-1])
