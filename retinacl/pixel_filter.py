"""Pixel filters: where in its pixel's footprint each sample lands and with what weight
(float64 host twin of kernels/pixel_filter.cl).

A pixel's value is the filtered retinal image,

    I_pixel = integral f(x - x_c) E(x) dx / integral f,

x in continuous pixel coordinates of the image plane (x_c the pixel centre, x to the right,
y down), f a separable filter f(dx, dy) = f1(dx) f1(dy) of radius r. It is estimated by
*filter importance sampling* (pbrt-v4 Film/FilterSampler, Pharr, Jakob & Humphreys,
Physically Based Rendering 4th ed., sec. 5.4.3): each sample's offset (dx, dy) is drawn
with a density p(dx) p(dy), p proportional to |f1| (tabulated, piecewise constant over
N_BINS bins), and carries the weight w = f1(dx) f1(dy) / (p(dx) p(dy) I^2) with I the
integral of f1; the mean of w E over the samples is then unbiased for I_pixel. Every
sample belongs to one pixel (no splatting: no atomics, a work-item owns its pixel, and a
wider filter only widens the footprint, overlapping the neighbours'). The footprint offsets
are the sampler's dimension pair ``footprint`` (retinacl.sample), stratified with the
pupil samples.

Filters (pbrt-v4 filters.h):
* ``box`` (default): f1 = 1 on [-1/2, 1/2], the pixel's own square: the mean irradiance
  over the pixel; w = 1.
* ``gaussian``: radius 1.5 px, sigma 0.5 px, f1 = max(0, g(x) - g(r)) with g the normal
  density (pbrt's form: zero at the radius).
* ``mitchell``: radius 2 px, Mitchell-Netravali with B = C = 1/3 (negative lobes: those
  samples have w < 0).
* ``point``: every sample at the pixel centre (one retina point per pixel: the image as
  retinacl made it before footprints; aliases where the optical blur is below a pixel).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import structs

N_BINS = 64
KINDS = {"box": 0, "gaussian": 1, "mitchell": 2, "point": 3}
GAUSSIAN_RADIUS, GAUSSIAN_SIGMA = 1.5, 0.5
MITCHELL_RADIUS, MITCHELL_B, MITCHELL_C = 2.0, 1.0 / 3.0, 1.0 / 3.0

FILTER_DTYPE = np.dtype([("kind", np.int32), ("n_bins", np.int32), ("radius", np.float32),
                         ("inv_integral", np.float32), ("sigma", np.float32), ("g_radius", np.float32),
                         ("b", np.float32), ("c", np.float32)])
structs.register_struct("PixelFilter", FILTER_DTYPE, defines={f"PIXEL_FILTER_{k.upper()}": v for k, v in KINDS.items()})


class PixelFilterError(ValueError):
    pass


def _gaussian(x, sigma):
    return np.exp(-0.5 * (x / sigma) ** 2) / (math.sqrt(2 * math.pi) * sigma)


def _mitchell(x, b, c):
    """Mitchell-Netravali on |x| <= 2. The outer cubic has a double root at 2: written as
    s^2 ((b + 6c) s - 6c) / 6 with s = 2 - |x|, free of the cancellation (~50x the value)
    of its expanded form near the support's edge."""
    x = np.abs(np.asarray(x, dtype=np.float64))
    inner = ((12 - 9 * b - 6 * c) * x ** 3 + (-18 + 12 * b + 6 * c) * x ** 2 + (6 - 2 * b)) / 6
    s = 2.0 - x
    outer = s * s * ((b + 6 * c) * s - 6 * c) / 6
    return np.where(x <= 1, inner, np.where(x <= 2, outer, 0.0))


def _gaussian_above(x, r, sigma):
    """g(x) - g(r) = g(r) expm1((r - x)(r + x) / (2 sigma^2)): no cancellation near the radius."""
    return _gaussian(r, sigma) * np.expm1((r - np.abs(x)) * (r + np.abs(x)) / (2 * sigma * sigma))


@dataclass(frozen=True)
class PixelFilter:
    """A pixel filter by name (box, gaussian, mitchell or point): its weights and its sampling table."""
    name: str = "box"

    def __post_init__(self):
        if self.name not in KINDS:
            raise PixelFilterError(f"pixel filter {self.name!r}: choose one of {', '.join(KINDS)}")

    @property
    def kind(self) -> int:
        return KINDS[self.name]

    @property
    def radius(self) -> float:
        return {"box": 0.5, "gaussian": GAUSSIAN_RADIUS, "mitchell": MITCHELL_RADIUS, "point": 0.0}[self.name]

    def f1(self, x):
        """The 1-D filter (unnormalised) at offsets x (pixels)."""
        x = np.asarray(x, dtype=np.float64)
        inside = np.abs(x) <= self.radius
        if self.name == "gaussian":
            v = np.maximum(_gaussian_above(x, self.radius, GAUSSIAN_SIGMA), 0.0)
        elif self.name == "mitchell":
            v = _mitchell(2.0 * x / self.radius, MITCHELL_B, MITCHELL_C)
        else:
            v = np.ones_like(x)
        return np.where(inside, v, 0.0)

    def integral(self) -> float:
        """I = integral of f1 (the box and point filters: 1)."""
        if self.name in ("box", "point"):
            return 1.0
        x, w = np.polynomial.legendre.leggauss(64)
        # f1 is smooth on each piece: integrate per unit interval.
        edges = np.linspace(-self.radius, self.radius, 9)
        total = 0.0
        for a, b in zip(edges[:-1], edges[1:]):
            total += 0.5 * (b - a) * np.sum(w * self.f1(0.5 * (b - a) * x + 0.5 * (a + b)))
        return float(total)

    def table(self) -> np.ndarray:
        """float32 CDF (N_BINS + 1) of the piecewise-constant density proportional to the bin
        means of |f1| over [-r, r] (box and point: a single unused entry pair)."""
        if self.name in ("box", "point"):
            return np.array([0.0, 1.0], np.float32)
        edges = np.linspace(-self.radius, self.radius, N_BINS + 1)
        m = 32
        t = (np.arange(m) + 0.5) / m
        x = edges[:-1, None] + t[None, :] * (edges[1] - edges[0])
        mass = np.abs(self.f1(x)).mean(axis=1)
        cdf = np.concatenate([[0.0], np.cumsum(mass)]) / mass.sum()
        cdf[-1] = 1.0
        return cdf.astype(np.float32)

    def to_struct(self) -> np.ndarray:
        s = np.zeros((), FILTER_DTYPE)
        s["kind"], s["radius"] = self.kind, self.radius
        s["n_bins"] = N_BINS if self.name in ("gaussian", "mitchell") else 1
        s["inv_integral"] = 1.0 / self.integral()
        s["sigma"], s["g_radius"] = GAUSSIAN_SIGMA, _gaussian(GAUSSIAN_RADIUS, GAUSSIAN_SIGMA)
        s["b"], s["c"] = MITCHELL_B, MITCHELL_C
        return s

    def sample(self, u):
        """Offsets (..., 2) from the pixel centre (pixels) and weights (...) of unit-square
        samples u (..., 2): the twin of pixel_filter_sample (float32 table, float64 math)."""
        u = np.asarray(u, dtype=np.float64)
        if self.name == "point":
            return np.zeros_like(u), np.ones(u.shape[:-1])
        if self.name == "box":
            return u - 0.5, np.ones(u.shape[:-1])
        cdf = self.table().astype(np.float64)
        width = 2.0 * self.radius / N_BINS
        b = np.clip(np.searchsorted(cdf, u, side="right") - 1, 0, N_BINS - 1)
        p = cdf[b + 1] - cdf[b]
        frac = np.clip((u - cdf[b]) / np.where(p > 0, p, 1.0), 0.0, 1.0)
        x = -self.radius + (b + frac) * width
        w = self.f1(x) / (p / width) / self.integral()
        return x, w[..., 0] * w[..., 1]

    def to_dict(self) -> dict:
        d = {"name": self.name, "radius_px": self.radius, "separable": True,
             "sampling": "filter importance sampling (pbrt-v4): offsets drawn proportional to |f1| (piecewise "
                         f"constant over {N_BINS} bins), weight f1(dx) f1(dy) / (p(dx) p(dy) I^2)"}
        if self.name == "gaussian":
            d["sigma_px"] = GAUSSIAN_SIGMA
        if self.name == "mitchell":
            d["B"], d["C"] = MITCHELL_B, MITCHELL_C
        return d
