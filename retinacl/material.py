"""Materials: Lambertian albedo and emission, each a constant, an image texture or a
procedural checkerboard, with a uv transform (float64 twin of kernels/material.cl).

A channel (albedo or emission) of a material at a hit point with texture coordinates
uv is evaluated in three steps, the same on the host and in the kernel:

1. uv' = uv * uv_scale + uv_offset (per channel; pbrt's UVMapping su, sv, du, dv);
2. the pattern at uv':
   * constant: the channel's colour ``base``;
   * texture: ``base`` times the bilinearly filtered texel (retinacl/texture.py);
   * checker: ``base`` (colour a) on the squares where floor(u') + floor(v') is even
     (the square [0, 1)^2 is colour a), ``alt`` (colour b) on the others: unit squares in
     uv', so ``uv_scale`` = n gives n x n squares over a primitive's [0, 1]^2 uv;
3. non-finite uv' reads as uv' = 0, so no NaN reaches an index or a colour.

Colours are linear sRGB; a channel given as a spectrum also keeps that spectrum (for
the spectral renderer: ``*_spectrum`` rows on the grid of retinacl/spectrum.py) and its
sRGB reduction (for the RGB renderer, retinacl/scene_colour.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import structs

PATTERN_CONSTANT, PATTERN_TEXTURE, PATTERN_CHECKER = 0, 1, 2
IDENTITY_UV = (1.0, 1.0, 0.0, 0.0)

f4, i4 = np.float32, np.int32
# Device struct (float32 twin of Material). Spectrum ids index the scene's spectral
# table (retinacl.spectrum.SpectralTables.spectra); -1: up-sample the rgb colour.
MATERIAL_DTYPE = np.dtype([
    ("albedo", f4, (3,)),      # Lambertian albedo (multiplies the texture; checker colour a)
    ("emission", f4, (3,)),    # emitted radiance, scene units (likewise)
    ("albedo_tex", i4),        # texture id in the atlas, -1 for none
    ("emission_tex", i4),
    ("two_sided", i4),         # 1: both sides reflect and emit; 0: front only
    ("albedo_alt", f4, (3,)),  # checker colour b
    ("emission_alt", f4, (3,)),
    ("albedo_uv", f4, (4,)),   # uv transform: scale u, scale v, offset u, offset v
    ("emission_uv", f4, (4,)),
    ("albedo_pattern", i4),    # PATTERN_CONSTANT, PATTERN_TEXTURE or PATTERN_CHECKER
    ("emission_pattern", i4),
    ("albedo_spectrum", i4),   # spectrum ids of base and alt, -1 for none
    ("albedo_alt_spectrum", i4),
    ("emission_spectrum", i4),
    ("emission_alt_spectrum", i4),
])
structs.register_struct("SceneMaterial", MATERIAL_DTYPE, defines={
    "PATTERN_CONSTANT": PATTERN_CONSTANT, "PATTERN_TEXTURE": PATTERN_TEXTURE, "PATTERN_CHECKER": PATTERN_CHECKER})

CHANNELS = ("albedo", "emission")


@dataclass
class Material:
    """A Lambertian material: albedo and emission (colours, textures, checker colours, spectra), one- or two-sided."""
    name: str
    albedo: np.ndarray            # (3,) linear, multiplies the albedo texture; checker colour a
    emission: np.ndarray          # (3,) scene radiance units, multiplies the emission texture
    albedo_tex: int = -1
    emission_tex: int = -1
    two_sided: bool = False
    albedo_alt: np.ndarray | None = None      # checker colour b (None: no checker)
    emission_alt: np.ndarray | None = None
    albedo_uv: tuple = IDENTITY_UV            # (scale u, scale v, offset u, offset v)
    emission_uv: tuple = IDENTITY_UV
    # spectral forms on the spectrum grid (None: the rgb colour is up-sampled)
    albedo_spectrum: np.ndarray | None = None
    albedo_alt_spectrum: np.ndarray | None = None
    emission_spectrum: np.ndarray | None = None
    emission_alt_spectrum: np.ndarray | None = None

    def pattern(self, channel: str) -> int:
        if getattr(self, f"{channel}_alt") is not None:
            return PATTERN_CHECKER
        return PATTERN_TEXTURE if getattr(self, f"{channel}_tex") >= 0 else PATTERN_CONSTANT

    def mean(self, channel: str, textures) -> np.ndarray:
        """Area mean of a channel over its pattern: texture mean, or the checker's two
        colours averaged (a whole number of squares)."""
        base = np.asarray(getattr(self, channel), dtype=np.float64)
        kind = self.pattern(channel)
        if kind == PATTERN_CHECKER:
            return 0.5 * (base + getattr(self, f"{channel}_alt"))
        if kind == PATTERN_TEXTURE:
            return base * textures[getattr(self, f"{channel}_tex")].mean()
        return base


def device_materials(materials: list, spectrum_ids: dict | None = None) -> np.ndarray:
    """The MATERIAL_DTYPE array of a material list; spectrum_ids maps (material index,
    field name) to a row of the scene's spectral table."""
    out = np.zeros(len(materials), dtype=MATERIAL_DTYPE)
    ids = spectrum_ids or {}
    for k, m in enumerate(materials):
        for c in CHANNELS:
            out[k][c] = getattr(m, c)
            out[k][f"{c}_tex"] = getattr(m, f"{c}_tex")
            alt = getattr(m, f"{c}_alt")
            out[k][f"{c}_alt"] = alt if alt is not None else 0.0
            out[k][f"{c}_uv"] = getattr(m, f"{c}_uv")
            out[k][f"{c}_pattern"] = m.pattern(c)
            for s in (f"{c}_spectrum", f"{c}_alt_spectrum"):
                out[k][s] = ids.get((k, s), -1)
        out[k]["two_sided"] = m.two_sided
    return out


# ------------------------------------------------------------------ float64 twin
def uv_transform(uv, t) -> np.ndarray:
    """uv' = uv * (t0, t1) + (t2, t3); non-finite results read as 0."""
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    t = np.asarray(t, dtype=np.float64)
    with np.errstate(invalid="ignore", over="ignore"):
        st = uv * t[:2] + t[2:]
    return np.where(np.isfinite(st), st, 0.0)


def checker_odd(st) -> np.ndarray:
    """True where floor(u') + floor(v') is odd (colour b); st (n, 2) finite.

    The parity of floor(s) is floor(s) - 2 floor(floor(s) / 2), as the kernel computes
    it in float32 (exact below 2^24; beyond, float32 has no odd integers)."""
    f = np.floor(np.asarray(st, dtype=np.float64))
    parity = f - 2.0 * np.floor(0.5 * f)
    return (parity[:, 0] + parity[:, 1]) == 1.0


def device_channel(m, channel: str, uv, atlas) -> np.ndarray:
    """(n, 3) float64 value of a channel of one MATERIAL_DTYPE record at uv (n, 2),
    twin of material_albedo / material_emission in kernels/material.cl."""
    base = np.asarray(m[channel], dtype=np.float64)
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    kind = int(m[f"{channel}_pattern"])
    if kind == PATTERN_CONSTANT:
        return np.broadcast_to(base, (len(uv), 3)).copy()
    st = uv_transform(uv, m[f"{channel}_uv"])
    if kind == PATTERN_CHECKER:
        alt = np.asarray(m[f"{channel}_alt"], dtype=np.float64)
        return np.where(checker_odd(st)[:, None], alt, base)
    return base * atlas.lookup(int(m[f"{channel}_tex"]), st)
