"""Image textures: sRGB decoding to linear values and bilinear filtering (float64 twin).

Conventions (the same in the host twin and in any kernel that mirrors it):

* Texture coordinates (u, v): u runs left to right across the image, v bottom to top
  (OBJ / OpenGL / glTF-after-flip convention); image row 0 is the *top* row, so
  v = 1 is the top edge and v = 0 the bottom edge.
* Texel (i, j) (column i, row j from the top) has its centre at
  u = (i + 0.5) / W, v = 1 - (j + 0.5) / H.
* Bilinear filtering between the four nearest texel centres, in *linear* values:
  8-bit images are decoded from sRGB once, at load time, before any filtering
  (filtering encoded values would darken edges).
* Wrap modes: "repeat" (u and v reduced to [0, 1) first, so large |u| keeps its
  precision in float32) and "clamp" (u and v clamped to [0, 1], and texel indices to
  the image). Non-finite coordinates are read as 0: a NaN must not reach an index.

sRGB decoding follows IEC 61966-2-1:1999:
    c_lin = c / 12.92                      for c <= 0.04045
    c_lin = ((c + 0.055) / 1.055) ** 2.4   otherwise.

A scene's textures are packed into one :class:`TextureAtlas` for the device: all texels
in one float32 (T, 3) array, and per texture an offset, width, height and wrap mode.
"""

from __future__ import annotations

import hashlib
import io
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import cache
from .resources import cache_dir

WRAP_MODES = {"repeat": 0, "clamp": 1}


def srgb_to_linear(c) -> np.ndarray:
    """Decode sRGB-encoded values in [0, 1] to linear values (IEC 61966-2-1)."""
    c = np.asarray(c, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(c) -> np.ndarray:
    """Encode linear values in [0, 1] as sRGB (inverse of :func:`srgb_to_linear`)."""
    c = np.clip(np.asarray(c, dtype=np.float64), 0.0, 1.0)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1.0 / 2.4) - 0.055)


@dataclass
class Texture:
    """A decoded image: linear RGB texels, shape (H, W, 3), float64, row 0 on top (a grey
    image's: a read-only view of its plane, grey_texels)."""

    texels: np.ndarray
    wrap: str = "repeat"
    source: str = ""
    _mean: np.ndarray | None = field(default=None, init=False, repr=False, compare=False)

    @property
    def width(self) -> int:
        return int(self.texels.shape[1])

    @property
    def height(self) -> int:
        return int(self.texels.shape[0])

    def mean(self) -> np.ndarray:
        """The texels' mean linear RGB, computed once (the effect rules and the scene's
        emission ask for it per material and face group: 56 times for the eye chart)."""
        if self._mean is None:
            plane = grey_plane(self.texels)
            self._mean = self.texels.reshape(-1, 3).mean(axis=0) if plane is None else np.full(3, plane.mean())
        return self._mean.copy()

    def __getstate__(self):
        """Pickled (retinacl.scene_cache) with a grey texture's plane only, a third of the bytes."""
        state = dict(self.__dict__)
        plane = grey_plane(self.texels)
        if plane is not None:
            state["texels"] = ("grey", np.ascontiguousarray(plane))
        return state

    def __setstate__(self, state):
        if isinstance(state["texels"], tuple):
            state = {**state, "texels": grey_texels(state["texels"][1])}
        self.__dict__.update(state)

    def lookup(self, uv) -> np.ndarray:
        """Bilinear lookup at (N, 2) texture coordinates -> (N, 3) linear RGB."""
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        return bilinear(self.texels, uv[:, 0], uv[:, 1], self.wrap)


_SRGB8_TO_LINEAR = None   # srgb_to_linear of the 256 8-bit codes k / 255, made on first use


def srgb8_to_linear(codes) -> np.ndarray:
    """srgb_to_linear(codes / 255.0) of 8-bit codes, through a table of the 256 values (the
    same float64 values, looked up: the power law on every texel of an eye chart cost ~20 ms;
    indexing the table, ~2x faster than ndarray.take with numpy 2.4)."""
    global _SRGB8_TO_LINEAR
    if _SRGB8_TO_LINEAR is None:
        _SRGB8_TO_LINEAR = srgb_to_linear(np.arange(256, dtype=np.float64) / 255.0)
    return _SRGB8_TO_LINEAR[np.asarray(codes, dtype=np.uint8)]


def image_pixels(image) -> tuple[np.ndarray, bool]:
    """(pixels, linear) of a PIL image, as texels_from_pixels reads them: 8-bit codes (uint8
    (H, W, 3) RGB, alpha dropped, or (H, W) for an 8-bit grey image: a third of the bytes, and
    texels_from_pixels converts one plane), the values in [0, 1] of a 16- or 32-bit integer
    image, or a float image's values (linear: float images are not sRGB-encoded)."""
    mode = image.mode
    if mode == "L":
        return np.asarray(image), False
    if mode in ("I;16", "I;16B", "I;16L", "I"):
        return np.asarray(image, dtype=np.float64) / (65535.0 if mode.startswith("I;16") else 4294967295.0), False
    if mode == "F":
        return np.asarray(image, dtype=np.float64), True
    return np.asarray(image.convert("RGB")), False


def grey_texels(plane: np.ndarray) -> np.ndarray:
    """(H, W, 3) texels of a grey (H, W) plane: a read-only view that shows the plane in all three
    channels (its channel stride is 0), a third of the memory of a copy, made without copying."""
    return np.broadcast_to(plane[:, :, None], plane.shape + (3,))


def grey_plane(texels: np.ndarray) -> np.ndarray | None:
    """The (H, W) plane behind grey_texels' view, None for texels with channels of their own."""
    return texels[:, :, 0] if texels.ndim == 3 and texels.strides[2] == 0 else None


def texels_from_pixels(pixels: np.ndarray, linear: bool, srgb: bool = True) -> np.ndarray:
    """(H, W, 3) float64 linear texels from image_pixels' (pixels, linear); a grey (H, W) plane
    is converted, then shown in the three channels (grey_texels)."""
    if pixels.dtype == np.uint8:
        t = srgb8_to_linear(pixels) if srgb else pixels / 255.0
        return grey_texels(t) if t.ndim == 2 else t
    t = srgb_to_linear(pixels) if srgb and not linear else np.array(pixels, dtype=np.float64)
    return grey_texels(t) if t.ndim == 2 else t


def texels_from_image(image, srgb: bool = True) -> np.ndarray:
    """(H, W, 3) float64 linear texels from a PIL image (alpha dropped, grey replicated)."""
    return texels_from_pixels(*image_pixels(image), srgb)


PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
TEXTURE_CACHE_KEYS = ("pixels", "linear", "mean")


def load_texture(path: str | Path, srgb: bool = True, wrap: str = "repeat") -> Texture:
    """Read an image file (any format pillow reads) into a linear :class:`Texture`.

    A PNG's pixels and its texels' mean are cached (cache_dir("texture"), retinacl.cache: an
    unreadable entry is removed and rebuilt), keyed by the file's bytes, pillow's version and
    `srgb`: PNG is lossless, so those bytes decode to the same pixels every time, and a warm
    scene load skips importing pillow and decoding (~45 ms for the eye chart's 14 rows). Other
    formats (JPEG: the decoded values may depend on the decoder's build) are decoded each time."""
    import PIL    # the package only (~1 ms, for its version); PIL.Image costs ~25 ms to import

    data = Path(path).read_bytes()
    if not data.startswith(PNG_SIGNATURE):
        return Texture(texels_from_pixels(*_decoded_pixels(path), srgb), wrap, str(path))

    def build():
        pixels, linear = _decoded_pixels(io.BytesIO(data))
        return pixels, linear, Texture(texels_from_pixels(pixels, linear, srgb), wrap, str(path))

    def from_arrays(a):
        pixels, mean = a["pixels"], a["mean"]
        if pixels.dtype not in (np.uint8, np.float64) or pixels.ndim not in (2, 3) or a["linear"].shape != () \
                or mean.shape != (3,) or mean.dtype != np.float64:
            raise ValueError(f"pixels {pixels.dtype} {pixels.shape}, linear {a['linear'].shape}, mean {mean.dtype} "
                             f"{mean.shape}")
        t = Texture(texels_from_pixels(pixels, bool(a["linear"]), srgb), wrap, str(path))
        t._mean = mean
        return pixels, bool(a["linear"]), t

    def to_arrays(v):
        pixels, linear, t = v
        return {"pixels": pixels, "linear": np.bool_(linear), "mean": t.mean()}

    # "grey": an 8-bit grey PNG's pixels are cached as its one plane (image_pixels)
    key = hashlib.sha256(f"{PIL.__version__} srgb={bool(srgb)} grey ".encode() + data).hexdigest()[:32]
    (_, _, texture), _ = cache.load_or_build(cache_dir("texture") / f"{key}.npz", TEXTURE_CACHE_KEYS, build,
                                             to_arrays, from_arrays)
    return texture


def _decoded_pixels(source) -> tuple[np.ndarray, bool]:
    """image_pixels of the image in a file (a path or a file object)."""
    from PIL import Image

    with Image.open(source) as im:
        im.load()
        return image_pixels(im)


def _wrap_coordinate(t: np.ndarray, wrap: str) -> np.ndarray:
    t = np.where(np.isfinite(t), t, 0.0)
    if wrap == "repeat":
        return t - np.floor(t)
    return np.clip(t, 0.0, 1.0)


def _wrap_index(i: np.ndarray, n: int, wrap: str) -> np.ndarray:
    if wrap == "repeat":
        return np.mod(i, n)
    return np.clip(i, 0, n - 1)


def bilinear(texels: np.ndarray, u, v, wrap: str = "repeat") -> np.ndarray:
    """Bilinearly filtered lookup of (H, W, C) texels at coordinates u, v (arrays).

    The reference that kernels/texture.cl mirrors; see the module docstring for the
    coordinate and wrap conventions."""
    if wrap not in WRAP_MODES:
        raise ValueError(f"wrap mode {wrap!r} is not one of {', '.join(WRAP_MODES)}")
    h, w = texels.shape[:2]
    u = _wrap_coordinate(np.asarray(u, dtype=np.float64), wrap)
    v = _wrap_coordinate(np.asarray(v, dtype=np.float64), wrap)
    x = u * w - 0.5                 # continuous column, texel centres at integers
    y = (1.0 - v) * h - 0.5         # continuous row from the top
    x0 = np.floor(x)
    y0 = np.floor(y)
    fx = (x - x0)[..., None]
    fy = (y - y0)[..., None]
    x0 = x0.astype(np.int64)
    y0 = y0.astype(np.int64)
    i0, i1 = _wrap_index(x0, w, wrap), _wrap_index(x0 + 1, w, wrap)
    j0, j1 = _wrap_index(y0, h, wrap), _wrap_index(y0 + 1, h, wrap)
    top = texels[j0, i0] * (1.0 - fx) + texels[j0, i1] * fx
    bottom = texels[j1, i0] * (1.0 - fx) + texels[j1, i1] * fx
    return top * (1.0 - fy) + bottom * fy


@dataclass
class TextureAtlas:
    """All of a scene's textures in flat arrays for the device.

    texels: (T, 3) float32, texture k's texels at rows offset_k .. offset_k + W_k H_k,
    row-major from the image's top row. info: (K, 4) int32 rows (offset, width, height,
    wrap) with wrap 0 = repeat, 1 = clamp."""

    texels: np.ndarray
    info: np.ndarray

    @classmethod
    def pack(cls, textures: list[Texture]) -> "TextureAtlas":
        info = np.zeros((len(textures), 4), dtype=np.int32)
        offset = 0
        for k, t in enumerate(textures):
            info[k] = (offset, t.width, t.height, WRAP_MODES[t.wrap])
            offset += t.width * t.height
        # each texture rounded to float32 straight into its rows (no float64 copy of them all)
        texels = np.zeros((max(offset, 1), 3), np.float32)
        for (off, w, h, _), t in zip(info, textures):
            texels[off:off + w * h].reshape(h, w, 3)[...] = t.texels    # a grey view is not copied first
        return cls(texels, info)

    def lookup(self, tex_id: int, uv) -> np.ndarray:
        """float64 lookup in texture tex_id, the twin of the kernel's atlas lookup."""
        off, w, h, wrap = (int(x) for x in self.info[tex_id])
        texels = self.texels[off:off + w * h].astype(np.float64).reshape(h, w, 3)
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        return bilinear(texels, uv[:, 0], uv[:, 1], "repeat" if wrap == 0 else "clamp")
