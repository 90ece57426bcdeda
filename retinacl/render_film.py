"""Render stage 1, the film: image size, the pixel -> retina projection, the pixel filter,
the tiles and the host accumulators.

Memory is bounded by the image, not by a per-pixel precompute: the kernel maps every
sample's footprint point to the retina itself (kernels/retina.cl), so the host holds only
the accumulators, float32 and in place: the sums of the colour channels (r, g, b: 12 bytes a
pixel; spectral renders X, Y, Z, L, M, S: 24), the sum of squared deviations of the
luminance (4) and the sample count (4): 20 (32) bytes a pixel, which finish() turns into the
irradiance, the variance and the samples channels without a copy. float32 sums
are exact enough: each launch adds one pass (16 samples per pixel first, then doubling to
about PATHS_PER_LAUNCH a launch; summed per packet of 8 in the kernel), so a pixel sums a
few dozen terms (the rounding is ~1e-7 of the value per term, far below the sampling
noise); the squared deviations merge by Chan's formula. Sample counts are exact in float32
up to 2^24.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

import numpy as np

from .pixel_filter import PixelFilter
from .retina import RetinaGeometry

TILE_PIXELS = 1 << 16         # pixels per launch (at most)
PATHS_PER_LAUNCH = 1 << 20    # target samples per launch: ~0.1-0.2 s on 2 cores
RGB_LUMA = (0.2126, 0.7152, 0.0722)                  # Rec. 709 (kernels/spectral.cl colour_accumulate)
XYZ_LMS_LUMA = (0.0, 1.0, 0.0, 0.0, 0.0, 0.0)        # a spectral film's luminance is its Y

DEFAULT_FOV_DEG = 10.0
DEFAULT_EQUIDISTANT_FOV_DEG = 180.0


class FilmError(ValueError):
    pass


def parse_resolution(resolution) -> tuple[int, int]:
    """(width, height) of an int N (N x N), a pair (W, H) or a string 'N' / 'WxH'."""
    value = resolution
    if isinstance(resolution, str):
        m = re.fullmatch(r"\s*(\d+)\s*(?:[xX]\s*(\d+))?\s*", resolution)
        if not m:
            raise FilmError(f"resolution {resolution!r}: give N (square) or WIDTHxHEIGHT, e.g. 640x480")
        value = (int(m.group(1)), int(m.group(2) or m.group(1)))
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        value = (int(value), int(value))
    try:
        w, h = (int(v) for v in value)
        if w != value[0] or h != value[1]:
            raise ValueError
    except (TypeError, ValueError):
        raise FilmError(f"resolution {resolution!r}: give N (square), (width, height) or 'WIDTHxHEIGHT'") from None
    if w < 1 or h < 1:
        raise FilmError(f"resolution {resolution!r}: width and height must be at least 1")
    if w * h >= 2 ** 32:
        raise FilmError(f"resolution {resolution!r}: at most 2^32 - 1 pixels (the pixel index is 32-bit)")
    return w, h


def make_projection(geometry: RetinaGeometry, width, height, projection, fov_deg, fov_mm, centre_field,
                    centre_point_mm=None, orientation="upright"):
    """The pixel -> retina projection of the image (retinacl.retina)."""
    if projection == "orthographic":
        if fov_mm is None and fov_deg is None:
            fov_deg = DEFAULT_FOV_DEG
        if centre_point_mm is not None:
            return geometry.orthographic(width, height, fov_mm=fov_mm, fov_deg=fov_deg, centre_point=centre_point_mm,
                                         orientation=orientation)
        return geometry.orthographic(width, height, fov_mm=fov_mm, fov_deg=fov_deg, centre_field=centre_field,
                                     orientation=orientation)
    if projection == "equidistant":
        if fov_mm is not None:
            raise FilmError(f"fov_mm {fov_mm!r}: the equidistant projection takes its field of view in degrees "
                            f"(fov_deg)")
        return geometry.equidistant(width, height, fov_deg=DEFAULT_EQUIDISTANT_FOV_DEG if fov_deg is None else fov_deg,
                                    centre_field=centre_field, orientation=orientation)
    raise FilmError(f"projection {projection!r}: choose 'orthographic' or 'equidistant'")


@dataclass
class Film:
    """A render's film: its projection, pixel filter and tiles, and the running sums of every pixel."""
    projection: object                 # OrthographicProjection or EquidistantMap
    pixel_filter: PixelFilter
    tile_pixels: int = TILE_PIXELS
    luma: tuple = RGB_LUMA                                   # weights of the colour sums giving the luminance
    rgb: np.ndarray = field(default=None, repr=False)       # (n, C) float32 colour sums (C = len(luma)), then the mean
    y2: np.ndarray = field(default=None, repr=False)        # (n,) M2 of the samples' Y
    m2_blocks: np.ndarray = field(default=None, repr=False)  # (n,) M2 of the blocks' mean Y, then the variance
    count: np.ndarray = field(default=None, repr=False)     # (n,) samples
    block: int = 16                                          # samples a block (the sequence's)
    passed: float = 0.0                                      # samples that left the eye (all pixels)
    touched: int = 0                                         # pixels [0, touched) have samples

    def __post_init__(self):
        n = self.n_pixels
        # np.zeros maps zero pages lazily: untouched tiles of a stopped render cost no memory.
        self.rgb = np.zeros((n, len(self.luma)), np.float32)
        self.y2 = np.zeros(n, np.float32)
        self.m2_blocks = np.zeros(n, np.float32)
        self.count = np.zeros(n, np.float32)

    @property
    def width(self) -> int:
        return self.projection.width

    @property
    def height(self) -> int:
        return self.projection.height

    @property
    def n_pixels(self) -> int:
        return self.width * self.height

    @property
    def colour_channels(self) -> int:
        return len(self.luma)

    @property
    def accum_stride(self) -> int:
        """Floats per pixel of a launch's accumulators: the colour sums, M2 of Y, samples, passed, M2 of the blocks' mean Y."""
        return self.colour_channels + 4

    @property
    def geometry(self) -> RetinaGeometry:
        return self.projection.geometry

    @property
    def is_equidistant(self) -> bool:
        return hasattr(self.projection, "rad_per_pixel")

    def tiles(self) -> list[tuple[int, int]]:
        """(first pixel, pixel count) of each tile: runs of consecutive pixel indices (row-major)."""
        step = max(1, min(self.tile_pixels, self.n_pixels))
        return [(s, min(step, self.n_pixels - s)) for s in range(0, self.n_pixels, step)]

    def passes(self, spp: int, block: int) -> list[tuple[int, int]]:
        """(first sample, samples) of each pass: one block first (a quick whole image), then
        doubling up to about PATHS_PER_LAUNCH samples per launch, in whole blocks."""
        per_tile = max(1, min(self.tile_pixels, self.n_pixels))
        cap = max(block, (PATHS_PER_LAUNCH // per_tile) // block * block)
        out, begin, size = [], 0, block
        while begin < spp:
            n = min(size, spp - begin)
            out.append((begin, n))
            begin += n
            if len(out) > 1:
                size = min(2 * size, cap)
        return out

    def device_projection(self):
        """(RetinaOrtho record, RetinaAngular record, float32 chief-ray table) for render.cl;
        the unused projection gets a zero record."""
        from .retina import ANGULAR_DTYPE, ORTHO_DTYPE

        if self.is_equidistant:
            return np.zeros(1, ORTHO_DTYPE), np.array([self.projection.to_struct()]), self.projection.device_table()
        return np.array([self.projection.to_struct()]), np.zeros(1, ANGULAR_DTYPE), np.zeros(1, np.float32)

    def add(self, pixels, tile: np.ndarray):
        """Merge one launch's accumulators (n, accum_stride) float32 into `pixels` (the first
        pixel of a tile, or an index array of distinct pixels): sums add; the sums of squared
        deviations (of the samples' Y, and of the blocks' mean Y, whose counts are the sample
        counts / block) merge by Chan, Golub & LeVeque's pairwise formula,
        M2 = M2_a + M2_b + (mean_b - mean_a)^2 n_a n_b / (n_a + n_b)."""
        if isinstance(pixels, (int, np.integer)):
            idx = slice(int(pixels), int(pixels) + len(tile))
            end = int(pixels) + len(tile)
        else:
            idx = np.asarray(pixels, np.int64)
            end = int(idx.max()) + 1 if len(idx) else 0
        c = self.colour_channels
        n_a = self.count[idx].astype(np.float64)
        if n_a.any():        # pixels with samples already: the pairwise merge's cross term
            luma = np.array(self.luma)
            n_b = tile[:, c + 1].astype(np.float64)
            n = n_a + n_b
            mean_a = np.divide(self.rgb[idx] @ luma, n_a, out=np.zeros_like(n_a), where=n_a > 0)
            mean_b = np.divide(tile[:, :c] @ luma, n_b, out=np.zeros_like(n_b), where=n_b > 0)
            cross = np.divide((mean_b - mean_a) ** 2 * n_a * n_b, n, out=np.zeros_like(n), where=n > 0)
            self.y2[idx] += tile[:, c] + cross.astype(np.float32)
            self.m2_blocks[idx] += tile[:, c + 3] + (cross / self.block).astype(np.float32)
        else:                # a first pass: the sums of squares are the launch's (cross term 0)
            self.y2[idx] += tile[:, c]
            self.m2_blocks[idx] += tile[:, c + 3]
        self.rgb[idx] += tile[:, :c]
        self.count[idx] += tile[:, c + 1]
        self.passed += float(tile[:, c + 2].sum(dtype=np.float64))
        self.touched = max(self.touched, end)

    def samples_drawn(self) -> float:
        return float(self.count.sum(dtype=np.float64))


def bytes_per_pixel(colour_channels: int = 3) -> int:
    """Host bytes a pixel of the film holds (the accumulators that become the image)."""
    return 4 * (colour_channels + 1 + 1 + 1)


def fov_keys(projection) -> dict:
    """Every field-of-view key, whichever way the field was given (metadata): horizontal and
    vertical, degrees of visual field and mm on the retina; None only where undefined (an
    image edge off the retina)."""
    geo = projection.geometry
    w, h = projection.width, projection.height
    mid = np.array([0.5 * w, 0.5 * h])
    ends = np.array([[0.0, mid[1]], [w, mid[1]], [mid[0], 0.0], [mid[0], h]])
    pts, _, st = projection.retina_points(ends)
    out = {}
    for axis, (a, b) in (("", (0, 1)), ("_vertical", (2, 3))):
        ok = st[a] == 0 and st[b] == 0
        if hasattr(projection, "rad_per_pixel"):
            n_px = w if axis == "" else h
            out[f"fov_deg{axis}"] = math.degrees(projection.rad_per_pixel) * n_px
            out[f"fov_mm{axis}"] = float(np.linalg.norm(pts[b] - pts[a])) if ok else None
        else:
            n_px = w if axis == "" else h
            out[f"fov_mm{axis}"] = projection.pixel_size_mm * n_px
            if ok:
                d = geo.direction_of_point(pts[[a, b]])
                cosang = float(np.clip(np.dot(d[0], d[1]), -1.0, 1.0))
                ang = math.degrees(math.atan2(float(np.linalg.norm(np.cross(d[0], d[1]))), cosang))
                out[f"fov_deg{axis}"] = ang if math.isfinite(ang) else None
            else:
                out[f"fov_deg{axis}"] = None
    if not hasattr(projection, "rad_per_pixel") and projection.fov_deg is not None:
        out["fov_deg"] = float(projection.fov_deg)   # as asked (the chord of the centre row's edges)
    return out
