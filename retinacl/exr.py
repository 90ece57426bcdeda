"""OpenEXR output, written as a stream of scanline chunks, and input (through OpenEXR).

Channels (all float32; retinacl.retinal_image.CHANNELS describes them): ``R``, ``G``, ``B``
(irradiance), ``samples`` (samples per pixel), ``variance`` (of the pixel's luminance
estimate, from the scatter between its blocks of samples), ``retina_x_mm``, ``retina_y_mm``, ``retina_z_mm`` (the eye-space retina point of
the pixel centre) and ``field_h_deg``, ``field_v_deg``, ``eccentricity_deg`` (the visual
field of the pixel centre: horizontal (right +), vertical (up +) and the field angle),
NaN off the retina. Header: ``retinacl`` holds the whole metadata as strict JSON (no NaN
or Infinity: non-finite numbers are written as null); a few keys are repeated as plain
attributes for tools that show them.

Why a writer of our own: the OpenEXR binding writes whole images, so an 8192 x 8192 image
with its eleven channels would need 3 GB of channel arrays at once. Here every chunk of 16
scanlines (ZIP) or one scanline (no compression) is made, compressed and written on its
own, its mapping channels computed on the fly: the writer needs a few MB beyond the image
itself. The format (OpenEXR file layout, "Technical Introduction to OpenEXR" and
"OpenEXR File Layout", openexr.com; the ZIP predictor and byte interleave of ImfZip.cpp):
magic, version 2 (single-part scanline), the header attributes, the chunk offset table,
then per chunk its first y, its byte size and its data (per scanline, the channels in
name order, little-endian). ZIP: the chunk's bytes split into even and odd halves, each
byte replaced by its difference to the previous one (+128, mod 256), then a zlib stream
(deflated by ISA-L, the isal package: 7x faster than zlib's fastest level on these chunks,
35 -> 4.7 ms for the default 256^2 image, 3 % larger); a chunk that does not shrink is
stored raw. The tests read the files back with OpenEXR itself.
"""

from __future__ import annotations

import json
import math
import os
import struct
from collections import deque
from pathlib import Path

import numpy as np

PLAIN_KEYS = ("eye_model", "retina", "projection", "irradiance_mode", "irradiance_quantity", "spp", "seed",
              "device", "render_seconds", "pixel_size_mm")
RETINA_CHANNELS = ("retina_x_mm", "retina_y_mm", "retina_z_mm")
FIELD_CHANNELS = ("field_h_deg", "field_v_deg", "eccentricity_deg")
COMPRESSIONS = {"none": (0, 1), "zip": (3, 16)}   # EXR compression code, scanlines per chunk
ZIP_LEVEL = 2                                     # isal's 0-3 (3 +2 % smaller, 40 % slower; 0: +18 %)
EXR_TYPES = {"half": 1, "float": 2}
NUMPY_TYPES = {"half": "<f2", "float": "<f4"}


def strict_json(value):
    """A copy of `value` that strict JSON accepts: non-finite floats become None, numpy
    scalars and arrays plain numbers and lists, paths strings."""
    if isinstance(value, dict):
        return {str(k): strict_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [strict_json(v) for v in value]
    if isinstance(value, np.ndarray):
        return strict_json(value.tolist())
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, (np.integer, int)):
        return int(value)
    if isinstance(value, (np.floating, float)):
        v = float(value)
        return v if math.isfinite(v) else None
    if isinstance(value, Path):
        return str(value)
    return value


def metadata_json(metadata: dict) -> str:
    return json.dumps(strict_json(metadata), allow_nan=False)


def _attr(name: str, kind: str, payload: bytes) -> bytes:
    return name.encode() + b"\0" + kind.encode() + b"\0" + struct.pack("<i", len(payload)) + payload


def _header(width, height, names, types, compression_code, metadata):
    chlist = b"".join(n.encode() + b"\0" + struct.pack("<iB3xii", EXR_TYPES[t], 0, 1, 1)
                      for n, t in zip(names, types)) + b"\0"
    box = struct.pack("<iiii", 0, 0, width - 1, height - 1)
    out = [_attr("channels", "chlist", chlist), _attr("compression", "compression", bytes([compression_code])),
           _attr("dataWindow", "box2i", box), _attr("displayWindow", "box2i", box),
           _attr("lineOrder", "lineOrder", bytes([0])), _attr("pixelAspectRatio", "float", struct.pack("<f", 1.0)),
           _attr("screenWindowCenter", "v2f", struct.pack("<ff", 0.0, 0.0)),
           _attr("screenWindowWidth", "float", struct.pack("<f", 1.0)),
           _attr("retinacl", "string", metadata_json(metadata).encode())]
    for key in PLAIN_KEYS:
        value = strict_json(metadata.get(key))
        if isinstance(value, str):
            out.append(_attr(key, "string", value.encode()))
        elif isinstance(value, float):
            out.append(_attr(key, "double", struct.pack("<d", value)))
        elif isinstance(value, int) and not isinstance(value, bool) and -2 ** 31 <= value < 2 ** 31:
            out.append(_attr(key, "int", struct.pack("<i", value)))
    return b"".join(out) + b"\0"


def _zip(raw: bytes) -> bytes:
    b = np.frombuffer(raw, np.uint8)
    t = np.concatenate([b[0::2], b[1::2]])     # ImfZip: interleave, then the predictor
    d = np.empty_like(t)
    d[0] = t[0]
    np.subtract(t[1:], t[:-1], out=d[1:])      # uint8 wraps: (t[i] - t[i-1]) mod 256 ...
    d[1:] += np.uint8(128)                      # ... + 128
    from isal import isal_zlib

    return isal_zlib.compress(d.tobytes(), ZIP_LEVEL)


def write_exr(path, width: int, height: int, channels: dict, metadata: dict, compression: str = "zip"):
    """Write a scanline EXR. `channels` maps each name to a function rows(y0, y1) ->
    (y1 - y0, width) values or an (height, width) array, or to a pair (that, "half") for a
    16-bit channel (float32 otherwise). ZIP chunks are compressed by a pool of threads (isal
    releases the GIL), a few chunks ahead of the writes. Written to OUT.partial.exr and
    renamed, so a reader never sees a half-written file."""
    from concurrent.futures import ThreadPoolExecutor

    if compression not in COMPRESSIONS:
        raise ValueError(f"compression {compression!r}: choose one of {', '.join(COMPRESSIONS)}")
    code, lines = COMPRESSIONS[compression]
    names = sorted(channels)
    specs = [channels[n] if isinstance(channels[n], tuple) else (channels[n], "float") for n in names]
    types = [t for _, t in specs]
    getters = [g if callable(g) else (lambda y0, y1, a=g: a[y0:y1]) for g, _ in specs]
    path = Path(path)
    tmp = path.with_name(path.name + ".partial.exr")
    n_chunks = -(-height // lines)
    header = struct.pack("<ii", 20000630, 2) + _header(width, height, names, types, code, metadata)

    def chunk(c):
        """Bytes of scanlines y0 .. y1: per line, every channel in name order."""
        y0, y1 = c * lines, min(height, (c + 1) * lines)
        parts = [np.ascontiguousarray(get(y0, y1), NUMPY_TYPES[t]).view(np.uint8).reshape(y1 - y0, -1)
                 for get, t in zip(getters, types)]
        return y0, np.concatenate(parts, axis=1).tobytes()

    def pack(y0, raw):
        if code == 3:
            packed = _zip(raw)
            if len(packed) < len(raw):
                return y0, packed
        return y0, raw

    workers = os.cpu_count() or 1
    with open(tmp, "wb") as f, ThreadPoolExecutor(max_workers=workers) as pool:
        f.write(header)
        table_at = f.tell()
        f.write(b"\0" * (8 * n_chunks))
        offsets = np.zeros(n_chunks, np.uint64)

        def emit(c, y0, data):
            offsets[c] = f.tell()
            f.write(struct.pack("<ii", y0, len(data)))
            f.write(data)

        window = deque()       # chunks are made here (in order), compressed in the pool
        for c in range(n_chunks):
            if code == 3:
                window.append((c, pool.submit(pack, *chunk(c))))
                if len(window) > 4 * workers:
                    done, future = window.popleft()
                    emit(done, *future.result())
            else:
                emit(c, *chunk(c))
        while window:
            done, future = window.popleft()
            emit(done, *future.result())
        f.seek(table_at)
        f.write(offsets.astype("<u8").tobytes())
    tmp.replace(path)


def read_exr(path):
    """(irradiance (H, W, 3), samples (H, W), variance (H, W), metadata dict)."""
    channels, metadata = read_channels(path)
    return channels["RGB"], channels["samples"], channels["variance"], metadata


def read_channels(path) -> tuple[dict, dict]:
    """({channel: float32 array}, metadata) of an EXR written by retinacl (RGB as (H, W, 3))."""
    import OpenEXR

    path = Path(path)
    with OpenEXR.File(str(path)) as f:
        header = dict(f.header())  # before channels(): loading the pixels re-reads a bare header
        ch = f.channels()
        out = {name: np.array(c.pixels, dtype=np.float32) for name, c in ch.items()}   # half -> float32
    if "retinacl" not in header:
        raise ValueError(f"{path}: no 'retinacl' header attribute: not an EXR written by retinacl render")
    return out, json.loads(header["retinacl"])


def read_retina_points(path) -> np.ndarray:
    """(H, W, 3) eye-space retina point of each pixel, mm (NaN off the retina)."""
    channels, _ = read_channels(path)
    missing = [n for n in RETINA_CHANNELS if n not in channels]
    if missing:
        raise ValueError(f"{path}: no channel {missing[0]!r}: not an EXR written by retinacl render")
    return np.stack([channels[n].astype(np.float64) for n in RETINA_CHANNELS], axis=-1)
