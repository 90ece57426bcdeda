"""The rendered retinal image: irradiance, sample counts, variance, metadata and the pixel
<-> retina point <-> visual field mapping; saving (EXR + PNG preview) and loading.

Orientation: images are *upright* by default: the scene as the observer sees it (image
right = the observer's right, image up = up), which is the retinal image rotated by 180
degrees (the eye's optics invert it). ``render(..., orientation="retinal")`` gives the
retina as seen from the pupil (the scene upside down): image up = retina +y.

Pixel coordinates are continuous: x to the right, y down, pixel (row i, column j) centred
at (j + 0.5, i + 0.5). Visual field (h, v) in degrees: h to the right, v up, in the polar
convention of retinacl.retina (field angle hypot(h, v), azimuth atan2(v, h)); the
eccentricity is the field angle.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .exr import FIELD_CHANNELS, RETINA_CHANNELS, read_channels, write_exr
from .preview import tone_map, white_point, write_png  # noqa: F401  (tone_map, white_point: public here too)

LUMA = np.array([0.2126, 0.7152, 0.0722])  # Rec. 709 / sRGB luminance weights (as spectral.cl's colour_accumulate)
BAND_PIXELS = 1 << 20                       # mapping channels computed at once when saving

CHANNELS = {
    "R, G, B": "retinal irradiance (see metadata irradiance_quantity), float32",
    "samples": "samples drawn for the pixel (half precision when every count is at most 2048, where it is exact; "
               "float32 otherwise)",
    "variance": "variance of the pixel's luminance estimate (Rec. 709 weights), float32: the scatter between the "
                "pixel's K blocks of samples / K (metadata variance_estimate); unbiased for the 'blocks' and "
                "'independent' samplers, an upper bound for the default 'stratified' one",
    "retina_x_mm, retina_y_mm, retina_z_mm": "eye-space retina point of the pixel centre (mm), NaN off the retina",
    "field_h_deg, field_v_deg": "visual field of the pixel centre, degrees right and up (polar convention: field "
                                "angle hypot(h, v), azimuth atan2(v, h)), NaN off the retina",
    "eccentricity_deg": "field angle of the pixel centre (degrees from the optical axis), NaN off the retina",
}
# Spectral renders (metadata "colour"): R, G, B are then linear sRGB of X, Y, Z, and these follow.
SPECTRAL_CHANNELS = ("X", "Y", "Z", "L", "M", "S")
SPECTRAL_CHANNEL_DOC = {
    "R, G, B": "linear sRGB (IEC 61966-2-1, D65 white) of X, Y, Z; negative outside the sRGB gamut, float32",
    "X, Y, Z": "CIE 1931 2 deg tristimulus values of the retinal spectral irradiance, sum E(lambda) x(lambda) "
               "dlambda over 1 nm bins (no 683 lm/W: Y of the white emission [1, 1, 1] = D65 is 1 x the "
               "radiometric factor), float32",
    "L, M, S": "Stockman & Sharpe (2000) 2 deg cone excitations, sum E(lambda) l(lambda) dlambda with the "
               "energy-unit fundamentals each peaking at 1, float32",
    "variance": "variance of the pixel's Y estimate (CIE Y of a spectral render), float32: the scatter between the "
                "pixel's K blocks of samples / K (metadata variance_estimate); an upper bound for the default "
                "'stratified' sampler",
}


class RetinalImage:
    """A rendered (or loaded) retinal image.

    irradiance (H, W, 3) float32, samples (H, W), variance (H, W), metadata (dict, strict
    JSON when saved), complete (False when stopped early: time budget or Ctrl-C).
    retina_points (H, W, 3) mm and field_deg (H, W, 3: h, v, eccentricity) are computed
    from the projection on first use (float64) or read from the EXR."""

    def __init__(self, irradiance, samples, variance, metadata=None, retina_points=None, complete=True,
                 projection=None, device=None, fields=None, program=None, extra_channels=None):
        self.irradiance = irradiance
        self.extra_channels = {} if extra_channels is None else extra_channels   # name -> (H, W): X, Y, Z, L, M, S
        self.samples = samples
        self.variance = variance
        self.metadata = {} if metadata is None else metadata
        self.complete = complete
        self._retina_points = retina_points
        self._fields = fields
        self._projection = projection
        self._device = device
        self._program = program     # a built program holding retina_pixel_fields (the renderer's)

    # -------------------------------------------------------------- mapping
    @property
    def projection(self):
        """The pixel -> retina projection (retinacl.retina), rebuilt from the metadata if need be."""
        if self._projection is None:
            from .retina import projection_from_metadata

            self._projection = projection_from_metadata(self.metadata)
        return self._projection

    @property
    def shape(self) -> tuple[int, int]:
        return self.irradiance.shape[:2]

    def _centres(self):
        h, w = self.shape
        x, y = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
        return np.stack([x, y], axis=-1)

    @property
    def retina_points(self) -> np.ndarray:
        """(H, W, 3) eye-space retina point of each pixel centre, mm (NaN off the retina)."""
        if self._retina_points is None:
            from .retina import pixel_fields

            self._retina_points = pixel_fields(self.projection, self._centres())[0]
        return self._retina_points

    @property
    def field_deg(self) -> np.ndarray:
        """(H, W, 3): h, v and eccentricity (degrees of visual field) of each pixel centre."""
        if self._fields is None:
            from .retina import pixel_fields

            _, h, v, e = pixel_fields(self.projection, self._centres())
            self._fields = np.stack([h, v, e], axis=-1)
        return self._fields

    def pixel_to_field(self, x, y):
        """(h, v) degrees of visual field of continuous pixel coordinates x, y (NaN off the retina)."""
        pixel = np.stack(np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float)), axis=-1)
        return self.projection.field_of_pixel(pixel)

    def field_to_pixel(self, h_deg, v_deg):
        """Continuous pixel coordinates (x, y) of the field point (h, v) degrees (NaN where
        its chief ray misses the retina); may lie outside the image."""
        pixel = self.projection.pixel_of_field(h_deg, v_deg)
        return pixel[..., 0], pixel[..., 1]

    @property
    def luminance(self) -> np.ndarray:
        if "Y" in self.extra_channels:
            return np.asarray(self.extra_channels["Y"])
        return self.irradiance @ LUMA.astype(np.float32)

    @property
    def xyz(self) -> np.ndarray | None:
        """(H, W, 3) X, Y, Z of a spectral render (None for an RGB one)."""
        if "X" not in self.extra_channels:
            return None
        return np.stack([self.extra_channels[c] for c in "XYZ"], axis=-1)

    @property
    def lms(self) -> np.ndarray | None:
        """(H, W, 3) L, M, S cone excitations of a spectral render (None for an RGB one)."""
        if "L" not in self.extra_channels:
            return None
        return np.stack([self.extra_channels[c] for c in "LMS"], axis=-1)

    # -------------------------------------------------------------- files
    def save(self, path, png: bool = True, exposure: float = 0.0, white=None, compression: str | None = None) -> Path:
        """Write the image; returns the EXR's path.

        path: OUT.exr (a missing or other suffix becomes .exr); its folder is made.
        png: also write OUT.png beside it, an 8-bit sRGB preview (True).
        exposure: the preview's exposure in stops, 2^exposure times brighter (0.0).
        white: the irradiance (EXR units) shown as white in the preview: a number, "auto" or
            None (the 99.5th percentile of the positive values; default) or "max".
        compression: the EXR's, "zip" or "none" (None: zip up to 4 M pixels, none above,
            where zlib would take a minute).
        Channels: CHANNELS; the metadata goes into the header as strict JSON. Both files are
        written band by band (a few MB beyond the image) and renamed into place."""
        path = Path(path)
        if path.suffix.lower() != ".exr":
            path = path.with_suffix(".exr")
        path.parent.mkdir(parents=True, exist_ok=True)
        h, w = self.shape
        if compression is None:
            compression = "zip" if h * w <= 1 << 22 else "none"
        # Sample counts are exact in half precision up to 2048: stored as half when they fit.
        # Variance (scene units, down to ~1e-15), retina points (1.5 um pixels at 8192^2 need
        # float32's 1e-6 mm) and field angles (0.001 deg pixels) stay float32.
        samples = (self.samples, "half") if float(np.max(self.samples, initial=0)) <= 2048 else self.samples
        channels = {"R": self.irradiance[..., 0], "G": self.irradiance[..., 1], "B": self.irradiance[..., 2],
                    "samples": samples, "variance": self.variance}
        channels.update(self.extra_channels)
        channels.update(self._mapping_channels())
        write_exr(path, w, h, channels, self.metadata, compression)
        if png:
            tmp = path.with_name(path.stem + ".partial.png")
            write_png(tmp, self.irradiance, white, exposure, level=3 if h * w <= 1 << 22 else 1)
            tmp.replace(path.with_suffix(".png"))
        return path

    def _mapping_channels(self) -> dict:
        names = RETINA_CHANNELS + FIELD_CHANNELS
        if self._retina_points is not None and self._fields is not None:
            stacked = [self._retina_points[..., k] for k in range(3)] + [self._fields[..., k] for k in range(3)]
            return dict(zip(names, stacked))
        bands = _MappingBands(self, BAND_PIXELS)
        return {name: (lambda y0, y1, k=k: bands.rows(y0, y1)[k]) for k, name in enumerate(names)}

    @classmethod
    def load(cls, path) -> "RetinalImage":
        """An image saved by save() (or written by `retinacl render`)."""
        ch, meta = read_channels(path)
        points = np.stack([ch[n] for n in RETINA_CHANNELS], -1).astype(np.float64) \
            if all(n in ch for n in RETINA_CHANNELS) else None
        fields = np.stack([ch[n] for n in FIELD_CHANNELS], -1).astype(np.float64) \
            if all(n in ch for n in FIELD_CHANNELS) else None
        extra = {c: ch[c] for c in SPECTRAL_CHANNELS if c in ch}
        return cls(ch["RGB"], ch["samples"], ch["variance"], meta, points, bool(meta.get("complete", True)),
                   fields=fields, extra_channels=extra)


class _MappingBands:
    """Mapping channels (retina x, y, z, h, v, eccentricity) band by band: on the device
    (kernels/retina_fields.cl) for a rendered image, the next band computed while the
    current one is written; else by the float64 host twin."""

    def __init__(self, image: RetinalImage, band_pixels: int):
        self.image = image
        h, w = image.shape
        self.band_rows = max(16, band_pixels // max(1, w))
        self.y0 = self.y1 = 0
        self.band = None
        self.device = None
        self.next = None
        if image._device is not None:
            from .retina import mapping_program

            self.device = mapping_program(image.projection, image._device or None, image._program)

    def _range(self, y0):
        return y0, min(self.image.shape[0], y0 + self.band_rows)

    def rows(self, y0, y1):
        if not (self.y0 <= y0 and y1 <= self.y1):
            self.y0, self.y1 = self._range(y0)
            self.y1 = max(self.y1, y1)
            if self.device is not None:
                if self.next is not None and self.next[0] == (self.y0, self.y1):
                    self.band = self.next[1]()
                else:
                    self.band = self.device.start(self.y0, self.y1)()
                following = self._range(self.y1)
                self.next = (following, self.device.start(*following)) if following[0] < following[1] else None
            else:
                from .retina import pixel_fields

                w = self.image.shape[1]
                x, y = np.meshgrid(np.arange(w) + 0.5, np.arange(self.y0, self.y1) + 0.5)
                p, fh, fv, e = pixel_fields(self.image.projection, np.stack([x, y], -1))
                self.band = np.stack([p[..., 0], p[..., 1], p[..., 2], fh, fv, e]).astype(np.float32)
        return self.band[:, y0 - self.y0:y1 - self.y0]
