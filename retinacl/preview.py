"""The PNG preview of a retinal image: tone mapping (white point, exposure, sRGB) and a PNG
written band by band, so an 8192 x 8192 preview needs a few MB beyond the image rather
than a full 8-bit copy and an encoder's buffers.

PNG layout (ISO/IEC 15948, the W3C PNG specification): the signature, an IHDR chunk (8-bit
RGB, no interlace), the IDAT chunks of one zlib stream of the scanlines (deflated by ISA-L,
the isal package, as the EXR's chunks: retinacl.exr), each a filter
byte and its bytes (filter 1, "Sub": each byte minus the byte 3 to its left, mod 256), IEND;
every chunk its length, type, data and CRC-32.
"""

from __future__ import annotations

import math
import struct
import zlib
from pathlib import Path

import numpy as np

WHITE_PERCENTILE = 99.5
PERCENTILE_SAMPLE = 1 << 20                 # pixels looked at for the automatic white point
LUT_BITS = 16
BAND_PIXELS = 1 << 20


def white_point(irradiance: np.ndarray) -> float:
    """The automatic white: the WHITE_PERCENTILE-th percentile of the positive channel values
    (of at most PERCENTILE_SAMPLE pixels, evenly strided)."""
    flat = irradiance.reshape(-1, irradiance.shape[-1]) if irradiance.ndim > 1 else irradiance.reshape(-1, 1)
    step = max(1, len(flat) // PERCENTILE_SAMPLE)
    values = flat[::step].ravel()
    positive = values[values > 0]
    return percentile_linear(positive, WHITE_PERCENTILE) if positive.size else 1.0


def percentile_linear(values: np.ndarray, q: float) -> float:
    """np.percentile(values, q) of a non-empty 1-D array without NaN, bit for bit (numpy's
    default "linear" method: the order statistics at floor and floor + 1 of (n - 1) q / 100,
    interpolated as numpy's _lerp does, in the array's dtype), through one np.partition:
    np.percentile calls np.unique, whose first use imports numpy.ma (~10 ms of every render)."""
    n = values.size
    virtual = (n - 1) * (q / 100)
    if virtual >= n - 1:      # numpy's bounds rule: both ends the last, gamma from index -1
        lo = hi = n - 1
        gamma = virtual + 1
    else:
        lo = math.floor(virtual)
        hi = lo + 1
        gamma = virtual - lo
    part = np.partition(values, (lo, hi))
    a, b = part[lo], part[hi]
    d = b - a
    return float(b - d * (1 - gamma) if gamma >= 0.5 else a + d * gamma)


def _srgb_lut() -> np.ndarray:
    """uint8 sRGB code of linear values k / (2^LUT_BITS - 1): finer than an 8-bit step everywhere
    (the steepest part, 12.92 per unit near black, is 5e-5 per entry)."""
    from .texture import linear_to_srgb

    return (255 * linear_to_srgb(np.arange(1 << LUT_BITS) / ((1 << LUT_BITS) - 1)) + 0.5).astype(np.uint8)


def _resolve_white(irradiance, white) -> float:
    if white is None or white == "auto":
        white = white_point(irradiance)
    elif white == "max":
        white = float(np.max(irradiance)) if irradiance.size else 1.0
    white = float(white)
    if not white > 0:
        raise ValueError(f"white {white!r} must be positive (irradiance mapped to white)")
    return white


class ToneMap:
    """Linear irradiance -> 8-bit sRGB: `white` (irradiance units; None or 'auto': the 99.5th
    percentile of the positive values; 'max': the largest) maps to white, times 2^exposure
    (stops); through a 16-bit table."""

    def __init__(self, irradiance, white=None, exposure: float = 0.0):
        self.scale = np.float32(2.0 ** float(exposure) / _resolve_white(irradiance, white) * ((1 << LUT_BITS) - 1))
        self.lut = _srgb_lut()

    def __call__(self, values: np.ndarray) -> np.ndarray:
        v = values * self.scale
        np.clip(v, 0, (1 << LUT_BITS) - 1, out=v)
        return self.lut[(v + 0.5).astype(np.uint32)]


def tone_map(irradiance: np.ndarray, white: float | str | None = None, exposure: float = 0.0) -> np.ndarray:
    """8-bit sRGB preview array of `irradiance` (see ToneMap), made in bands."""
    tm = ToneMap(irradiance, white, exposure)
    out = np.empty(irradiance.shape, np.uint8)
    flat, dest = irradiance.reshape(len(irradiance), -1), out.reshape(len(irradiance), -1)
    rows = max(1, BAND_PIXELS // max(1, flat.shape[1]))
    for s in range(0, len(flat), rows):
        dest[s:s + rows] = tm(flat[s:s + rows])
    return out


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def write_png(path, irradiance: np.ndarray, white=None, exposure: float = 0.0, level: int = 3):
    """The sRGB preview of irradiance (H, W, 3) as an 8-bit RGB PNG, band by band (level:
    isal's deflate level, 0-3)."""
    from isal import isal_zlib

    h, w = irradiance.shape[:2]
    tm = ToneMap(irradiance, white, exposure)
    z = isal_zlib.compressobj(level)
    rows = max(1, BAND_PIXELS // max(1, w))
    path = Path(path)
    with open(path, "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)))
        for s in range(0, h, rows):
            rgb = tm(irradiance[s:s + rows].reshape(-1, w * 3))            # (rows, 3 w) uint8
            sub = rgb.copy()
            sub[:, 3:] -= rgb[:, :-3]                                      # filter 1 (Sub), mod 256
            lines = np.concatenate([np.ones((len(sub), 1), np.uint8), sub], axis=1)
            data = z.compress(lines.tobytes())
            if data:
                f.write(_chunk(b"IDAT", data))
        f.write(_chunk(b"IDAT", z.flush()) + _chunk(b"IEND", b""))
