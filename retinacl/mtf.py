"""Modulation transfer function of the FFT PSF along the radial and tangential directions,
against spatial frequency on the retina and in cycles per degree of visual field.

The OTF is the Fourier transform of the PSF (``psf.PSF``, normalised to 1 at zero
frequency); on the FFT grid its samples are spaced 1 / window (cycles per mm on the
retina's tangent plane). *Radial* MTF: frequencies along the meridional axis (gratings
whose bars are tangent to the circles about the fovea); *tangential*: frequencies along
the sagittal axis (bars along the meridian). On axis the two coincide.

Cycles per degree use the exact retinal scale at the field, from aimed chief rays (not a
posterior nodal distance): radial, the retinal distance between the chief-ray points of
fields theta +- 0.01 deg per degree; tangential, rho / sin(theta) per radian, rho the chief
ray point's distance from the axis (an azimuthal turn by dphi moves it rho dphi on the
retina and the field point by sin(theta) dphi in visual angle); at theta = 0 both are the
radial derivative.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .aim import aim, field_direction
from .eye_trace import trace_reference
from .psf import PSF
from .status import Status

SCALE_STEP_DEG = 0.01


@dataclass
class MTF:
    """The radial and tangential MTF of one field, beside the diffraction limit of the same pupil."""
    frequency_cyc_per_mm: np.ndarray
    radial: np.ndarray
    tangential: np.ndarray
    radial_diffraction_limit: np.ndarray      # the same pupil without aberration
    tangential_diffraction_limit: np.ndarray
    scale_mm_per_deg: tuple                   # (radial, tangential)

    @property
    def radial_cyc_per_deg(self) -> np.ndarray:
        return self.frequency_cyc_per_mm * self.scale_mm_per_deg[0]

    @property
    def tangential_cyc_per_deg(self) -> np.ndarray:
        return self.frequency_cyc_per_mm * self.scale_mm_per_deg[1]


def otf(intensity: np.ndarray) -> np.ndarray:
    """OTF of an fftshifted PSF (index 0 = zero frequency, numpy FFT order), 1 at zero frequency."""
    o = np.fft.fft2(np.fft.ifftshift(intensity))
    return o / o[0, 0]


def axis_profiles(intensity: np.ndarray, n: int):
    """|OTF| along the meridional (y) and sagittal (x) frequency axes, frequencies 0 .. n - 1."""
    o = np.abs(otf(intensity))
    return o[:n, 0], o[0, :n]


def retinal_scale(model, field_deg: float) -> tuple[float, float]:
    """(radial, tangential) mm on the retina per degree of visual field at `field_deg`."""
    surfaces = model.surface_array(float64=True)
    h = SCALE_STEP_DEG
    fields = np.array([field_deg - h, field_deg, field_deg + h]) if field_deg >= h else np.array([0.0, h, 2 * h])
    d = field_direction(fields)
    origins, ok = aim(model, d, np.zeros((3, 2)))
    res = trace_reference(surfaces, origins, d)
    if not (ok.all() and np.all(res.status == Status.OK)):
        raise ValueError(f"field {field_deg:g} deg: chief rays near it do not reach the retina")
    p = res.position
    if field_deg >= h:
        radial = np.linalg.norm(p[2] - p[0]) / (2 * h)
        rho = math.hypot(p[1][0], p[1][1])
        tangential = rho / math.sin(math.radians(field_deg)) * math.pi / 180
    else:  # one-sided second-order derivative at the axis; tangential equals radial there
        radial = np.linalg.norm(-3 * p[0] + 4 * p[1] - p[2]) / (2 * h)
        tangential = radial
    return float(radial), float(tangential)


def compute(psf: PSF, perfect: PSF, scale_mm_per_deg) -> MTF:
    """MTF of `psf` and of `perfect` (the same pupil, W = 0) up to the pupil's cutoff."""
    n = min(psf.pupil.samples + 2, psf.size // 2)  # the grid spans the pupil: the cutoff lies within
    rad, tan = axis_profiles(psf.intensity, n)
    rad0, tan0 = axis_profiles(perfect.intensity, n)
    return MTF(frequency_cyc_per_mm=np.arange(n) / psf.window_mm, radial=rad, tangential=tan,
               radial_diffraction_limit=rad0, tangential_diffraction_limit=tan0,
               scale_mm_per_deg=tuple(scale_mm_per_deg))
