"""Refractive index against wavelength: the dispersion laws of the ocular media.

A law lives in ``eye_models/dispersion/NAME.toml`` (its formula kind, parameters, valid
wavelength range, citation); a surface of an eye model names it in its ``dispersion``
entry, with the per-medium coefficients the law needs. Every law is written on one
fixed basis of functions of the wavelength lambda (micrometres),

    B(lambda) = [1, lambda, lambda^2, lambda^-2, lambda^-4, lambda^-6, L, L^2],
    L = 1 / (lambda^2 - POLE_UM2)        (the Herzberger pole, 0.028 um^2),

and a medium's index is affine in its design-wavelength index profile P (a constant for
homogeneous media, the polynomial of a gradient-index medium):

    n(lambda; x) = (a . B(lambda)) P(x) + (b . B(lambda)).

Homogeneous media fold everything into b (a = 0). The kernels evaluate the same two dot
products per lane (kernels/dispersion.cl), so each lane of a packet can carry its own
wavelength. How a law is tied to a model's own index n0 at its design wavelength lambda0
is the law's ``anchor``: ``shift`` gives n0 + f(lambda) - f(lambda0) (f the formula),
``scale`` gives n0 f(lambda) / f(lambda0). Either way the model's own indices hold
exactly at lambda0, and an accommodation law's change of n0 applies at every wavelength.

Kinds: ``herzberger`` (Navarro et al. 1985: sum of medium indices at four wavelengths with
medium-independent weights), ``cauchy`` (Atchison & Smith 2005: A + B/l^2 + C/l^4 + D/l^6
per medium, scaled), ``polynomial`` (Liou & Brennan 1997: c0 + c1 l + c2 l^2 added to
every medium), ``abbe_linear`` (n_d and V_d, a straight line through n_d).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from .resources import eye_models_dir

POLE_UM2 = 0.028          # Herzberger pole of the basis (um^2); kernels/dispersion.cl has the same
N_BASIS = 8
KINDS = {"herzberger", "cauchy", "polynomial", "abbe_linear"}
LAW_KEYS = {"name", "kind", "reference", "range_nm", "anchor", "pole_um2", "weights", "unit", "media"}
ENTRY_KEYS = {"model", "coefficients", "medium"}
# The law a medium gets when its surface has no `dispersion` entry (DESIGN: models without
# their own dispersion get a published chromatic model, scaled to their index).
DEFAULT_LAW = "atchison_smith2005"


class DispersionError(ValueError):
    """A bad dispersion law or entry, or a wavelength outside a law's range (names file, key, value)."""


def basis(wavelength_nm) -> np.ndarray:
    """B(lambda), shape (..., 8), float64."""
    lam = np.asarray(wavelength_nm, dtype=np.float64) * 1e-3
    inv2 = 1.0 / (lam * lam)
    pole = 1.0 / (lam * lam - POLE_UM2)
    return np.stack([np.ones_like(lam), lam, lam * lam, inv2, inv2 * inv2, inv2 ** 3, pole, pole * pole], axis=-1)


@dataclass(frozen=True)
class Law:
    """A dispersion law (eye_models/dispersion): its form, its media's coefficients, its range and its source."""
    key: str
    name: str
    kind: str
    reference: str
    range_nm: tuple
    anchor: str
    source: str
    weights: tuple = ()
    media: dict = field(default_factory=dict)
    unit: str = "nm"

    def check_range(self, wavelength_nm, where: str):
        """Raise DispersionError if any wavelength is outside the law's range."""
        lam = np.asarray(wavelength_nm, dtype=np.float64)
        lo, hi = self.range_nm
        bad = ~((lam >= lo) & (lam <= hi))
        if np.any(bad):
            value = float(lam[bad].flat[0]) if lam.ndim else float(lam)
            raise DispersionError(f"{where}: wavelength {value:g} nm is outside the range of dispersion law "
                                  f"{self.key!r}: {self.source}: key 'range_nm' = [{lo:g}, {hi:g}]")

    def raw(self, coefficients, medium: str, where: str) -> np.ndarray:
        """The law's own formula f(lambda) as an 8-vector on the basis (before anchoring)."""
        f = np.zeros(N_BASIS)
        c = tuple(coefficients or ())
        if self.kind == "herzberger":
            _count(c, 4, "[n(365), n(486.1), n(656.3), n(1014)]", where)
            w = np.asarray(self.weights)                   # (4 media indices, 4 terms)
            terms = w.T @ np.asarray(c)                    # sum_i w_ij n_i for each term j
            f[0], f[2], f[6], f[7] = terms                 # 1, lambda^2, L, L^2
        elif self.kind == "cauchy":
            if c:
                _count(c, 4, "[A, B, C, D]", where)
            else:
                if medium not in self.media:
                    raise DispersionError(f"{where}: dispersion law {self.key!r} ({self.source}) has no curve for "
                                          f"medium {medium!r}; give one of {', '.join(sorted(self.media))} as key "
                                          f"'medium' of the dispersion entry, or 'coefficients'")
                c = self.media[medium]
            scale = 1e-3 if self.unit == "nm" else 1.0    # B/lambda^2 with lambda in nm -> um
            f[0], f[3], f[4], f[5] = c[0], c[1] * scale ** 2, c[2] * scale ** 4, c[3] * scale ** 6
        elif self.kind == "polynomial":
            _count(c, 3, "[c0, c1, c2] (lambda in um)", where)
            f[0], f[1], f[2] = c
        return f

    def expansion(self, coefficients, medium: str, n0: float, wavelength0_nm: float, where: str):
        """(a, b): the medium's index n(lambda; x) = (a.B) P(x) + (b.B), anchored to n0 at lambda0.
        Remembered per law and arguments (`where` only names them in errors, which are not
        remembered): every EyeModel.surface_array asks for each medium's, ~30 times a warm render."""
        key = (self.key, self.source, repr(coefficients), medium, repr(n0), repr(wavelength0_nm))
        if key not in _EXPANSIONS:
            _EXPANSIONS[key] = self._expansion(coefficients, medium, n0, wavelength0_nm, where)
        a, b = _EXPANSIONS[key]
        return a.copy(), b.copy()

    def _expansion(self, coefficients, medium, n0, wavelength0_nm, where):
        self.check_range(wavelength0_nm, where + " (the model's design wavelength)")
        b0 = basis(wavelength0_nm)
        a = np.zeros(N_BASIS)
        if self.kind == "abbe_linear":
            c = tuple(coefficients or ())
            _count(c, 2, "[n_d, V_d]", where)
            n_d, v_d = c
            if not (v_d > 0):
                raise DispersionError(f"{where}: key 'dispersion': Abbe number V_d must be positive, got {v_d!r}")
            slope = (n0 - 1.0) / (v_d * (486.1 - 656.3))   # per nm (the design index stands for n_d)
            f = np.zeros(N_BASIS)
            f[0], f[1] = -slope * 589.3, slope * 1000.0     # basis lambda is in um
        else:
            f = self.raw(coefficients, medium, where)
        f0 = float(f @ b0)
        if self.anchor == "scale":
            a = f / f0
            return a, np.zeros(N_BASIS)
        a[0] = 1.0
        b = f.copy()
        b[0] -= f0
        return a, b


_EXPANSIONS: dict = {}


def _count(c, n, form, where):
    if len(c) != n or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in c):
        raise DispersionError(f"{where}: key 'dispersion': 'coefficients' must be {n} numbers {form}, got {list(c)!r}")


def available_laws() -> list[str]:
    return sorted(p.stem for p in (eye_models_dir() / "dispersion").glob("*.toml"))


@lru_cache(maxsize=None)
def load_law(key: str) -> Law:
    path = eye_models_dir() / "dispersion" / f"{key}.toml"
    if not path.exists():
        raise DispersionError(f"no dispersion law {key!r} (eye_models/dispersion/{key}.toml); available: "
                              f"{', '.join(available_laws())}")
    source = str(path)
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise DispersionError(f"{source}: not valid TOML: {exc}") from exc
    law = data.get("law")
    if not isinstance(law, dict):
        raise DispersionError(f"{source}: missing table [law]")
    for k in law:
        if k not in LAW_KEYS:
            raise DispersionError(f"{source}: [law]: unknown key {k!r} (value {law[k]!r}); allowed: "
                                  f"{', '.join(sorted(LAW_KEYS))}")
    kind = law.get("kind")
    if kind not in KINDS:
        raise DispersionError(f"{source}: [law]: key 'kind' must be one of {', '.join(sorted(KINDS))}, got {kind!r}")
    anchor = law.get("anchor")
    if anchor not in ("shift", "scale"):
        raise DispersionError(f"{source}: [law]: key 'anchor' must be 'shift' or 'scale', got {anchor!r}")
    rng = law.get("range_nm")
    if (not isinstance(rng, list) or len(rng) != 2 or not all(isinstance(v, (int, float)) for v in rng)
            or not 0 < rng[0] < rng[1]):
        raise DispersionError(f"{source}: [law]: key 'range_nm' must be [low, high] nm with 0 < low < high, got {rng!r}")
    if kind == "herzberger":
        if law.get("pole_um2") != POLE_UM2:
            raise DispersionError(f"{source}: [law]: key 'pole_um2' = {law.get('pole_um2')!r}: the kernels' basis "
                                  f"has its Herzberger pole at {POLE_UM2} um^2")
        w = law.get("weights")
        if not (isinstance(w, list) and len(w) == 4 and all(isinstance(r, list) and len(r) == 4 for r in w)):
            raise DispersionError(f"{source}: [law]: key 'weights' must be 4 rows of 4 numbers, got {w!r}")
    media = law.get("media", {})
    for name, c in media.items():
        _count(tuple(c), 4, "[A, B, C, D]", f"{source}: [law.media] key {name!r}")
    return Law(key=key, name=str(law.get("name", key)), kind=kind, reference=str(law.get("reference", "")),
               range_nm=(float(rng[0]), float(rng[1])), anchor=anchor, source=source,
               weights=tuple(tuple(float(v) for v in r) for r in law.get("weights", ())),
               media={k: tuple(float(v) for v in c) for k, c in media.items()}, unit=str(law.get("unit", "nm")))


def check_entry(entry, where: str):
    """Validate a surface's `dispersion` table (law exists, keys known); returns the Law."""
    if not isinstance(entry, dict):
        raise DispersionError(f"{where}: key 'dispersion' must be a table {{ model = ..., coefficients = [...] }}, "
                              f"got {entry!r}")
    for k in entry:
        if k not in ENTRY_KEYS:
            raise DispersionError(f"{where}: key 'dispersion': unknown key {k!r} (value {entry[k]!r}); allowed: "
                                  f"{', '.join(sorted(ENTRY_KEYS))}")
    if "model" not in entry:
        raise DispersionError(f"{where}: key 'dispersion': missing key 'model' (one of {', '.join(available_laws())})")
    try:
        return load_law(str(entry["model"]))
    except DispersionError as exc:
        raise DispersionError(f"{where}: key 'dispersion': {exc}") from exc
