"""Schematic eye models as plain data, loaded from ``eye_models/NAME.toml``.

An :class:`EyeModel` holds the ordered surfaces from the anterior cornea to the
posterior lens (curvature radius, conic Q, even-asphere terms, thickness to the next
surface, semi-diameter, the medium after the surface), the aperture stop (iris) as a
plane surface with ``stop = true``, the retina (plane or conicoid) and optional
accommodation laws. Eye space is millimetres with the origin at the anterior corneal
vertex and +z into the eye. Loading validates everything and every error names the
file, the key and the value.
"""

from __future__ import annotations

import copy
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import dispersion as dispersion_laws
from . import grin as grin_media
from .dispersion import DispersionError
from .formula import Formula, FormulaError
from .resources import eye_models_dir
from . import structs


class ModelError(ValueError):
    """A bad eye-model file or a bad request on a model (names file, key and value)."""


MODEL_KEYS = {"name", "reference", "doi", "wavelength_nm", "object_index", "visual_axis_deg"}
SURFACE_KEYS = {"name", "radius_mm", "conic", "asphere", "thickness_mm", "semi_diameter_mm",
                "index", "medium", "dispersion", "stop", "decentration_mm", "tilt_deg"}
RETINA_KEYS = {"radius_mm", "conic", "extent_deg", "semi_diameter_mm"}
ACCOMMODATION_KEYS = {"min_D", "max_D", "reference", "surface"}
LAW_KEYS = {"radius_mm", "conic", "thickness_mm", "index"}
REFRACTION_KEYS = {"min_D", "max_D", "reference", "surface", "retina"}
RETINA_LAW_KEYS = {"radius_mm", "conic"}
TOP_KEYS = {"model", "surface", "retina", "accommodation", "refraction", "grin"}


@dataclass
class Surface:
    """A refracting surface (or the stop) of a schematic eye: its conicoid, aperture and the medium after it."""
    name: str
    radius_mm: float
    thickness_mm: float
    semi_diameter_mm: float
    conic: float = 0.0
    asphere: tuple = ()
    index: float | None = None      # medium after this surface; None for the stop (medium continues)
    medium: str = ""
    stop: bool = False
    decentration_mm: tuple = (0.0, 0.0)   # vertex offset (x, y); for the stop, the pupil centre
    tilt_deg: tuple = (0.0, 0.0)          # rotation of the surface about x, then about y, through its vertex
    dispersion: dict | None = None  # {model = LAW, coefficients = [...], medium = ...}: eye_models/dispersion/LAW.toml
    dispersion_default: bool = False  # True: no entry in the file, the default law for this medium (not written back)
    grin: "grin_media.Profile | None" = None  # gradient-index medium after this surface ([grin.NAME])

    @property
    def curvature(self) -> float:
        return 0.0 if math.isinf(self.radius_mm) else 1.0 / self.radius_mm

    @property
    def framed(self) -> bool:
        """Off the optical axis: tilted, or a decentred refracting surface (a decentred stop
        plane is only an offset aperture)."""
        return any(self.tilt_deg) or (any(self.decentration_mm) and not self.stop)

    def rotation(self) -> np.ndarray:
        """R = R_y(beta) R_x(alpha): local to eye space (its columns: the local axes)."""
        a, b = (math.radians(t) for t in self.tilt_deg)
        rx = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
        ry = np.array([[math.cos(b), 0, math.sin(b)], [0, 1, 0], [-math.sin(b), 0, math.cos(b)]])
        return ry @ rx


@dataclass
class Retina:
    """The retina: a conicoid (or a plane) and how far it extends."""
    radius_mm: float
    conic: float = 0.0
    extent_deg: float | None = None
    semi_diameter_mm: float | None = None

    @property
    def curvature(self) -> float:
        return 0.0 if math.isinf(self.radius_mm) or self.radius_mm == 0 else 1.0 / self.radius_mm

    @property
    def is_plane(self) -> bool:
        return self.curvature == 0.0


@dataclass
class Laws:
    """Formulas of one variable (A: accommodation, RE: refractive error, dioptres) for
    surface and retina keys, valid over [min_D, max_D]."""
    min_D: float
    max_D: float
    reference: str
    laws: dict  # surface name -> {key: Formula}
    retina: dict = field(default_factory=dict)  # retina key -> Formula
    variable: str = "A"

    def apply(self, model, value: float):
        by_name = {s.name: s for s in model.surfaces}
        for surface_name, laws in self.laws.items():
            for key, formula in laws.items():
                setattr(by_name[surface_name], key, formula(**{self.variable: float(value)}))
        for key, formula in self.retina.items():
            setattr(model.retina, key, formula(**{self.variable: float(value)}))

    def to_dict(self) -> dict:
        d = {"min_D": self.min_D, "max_D": self.max_D, "reference": self.reference,
             "surface": {n: {k: f.text for k, f in laws.items()} for n, laws in self.laws.items()}}
        if self.retina:
            d["retina"] = {k: f.text for k, f in self.retina.items()}
        return d


Accommodation = Laws


@dataclass
class EyeModel:
    """A schematic eye: its surfaces in order, the retina, the media and the file's laws."""
    key: str
    name: str
    reference: str
    doi: str
    wavelength_nm: float           # the wavelength this model is traced at (configured(wavelength_nm=...))
    object_index: float
    surfaces: list
    retina: Retina
    accommodation: Laws | None = None
    grin: dict = field(default_factory=dict)
    source: str = "<dict>"
    accommodation_D: float = 0.0
    refraction: Laws | None = None  # refraction-dependent laws ([refraction], variable RE, dioptres)
    refraction_D: float | None = None
    visual_axis_deg: tuple | None = None  # field direction (h, v) of the fixation: the fovea images it
    design_wavelength_nm: float | None = None  # the file's [model] wavelength_nm: the indices hold there
    grin_steps: int = grin_media.DEFAULT_STEPS   # integration steps per gradient-index medium (accuracy knob)

    def __post_init__(self):
        if self.design_wavelength_nm is None:
            self.design_wavelength_nm = self.wavelength_nm

    # ---------------------------------------------------------------- geometry
    @property
    def vertex_z(self) -> np.ndarray:
        """z of each surface vertex (mm from the anterior corneal vertex)."""
        return np.concatenate([[0.0], np.cumsum([s.thickness_mm for s in self.surfaces])[:-1]])

    @property
    def retina_z(self) -> float:
        return float(sum(s.thickness_mm for s in self.surfaces))

    @property
    def axial_length_mm(self) -> float:
        return self.retina_z

    @property
    def stop_index(self) -> int:
        return next(i for i, s in enumerate(self.surfaces) if s.stop)

    @property
    def stop(self) -> Surface:
        return self.surfaces[self.stop_index]

    @property
    def anterior_chamber_depth_mm(self) -> float:
        """Anterior corneal vertex to anterior lens vertex."""
        names = [s.name for s in self.surfaces]
        if "lens_front" not in names:
            raise ModelError(f"{self.source}: no surface named 'lens_front' to measure the anterior chamber")
        return float(self.vertex_z[names.index("lens_front")])

    # ------------------------------------------------------------ media
    def medium_surface(self, i: int) -> int:
        """The surface whose medium fills the space after surface i (the stop continues the
        medium before it); -1 for object space."""
        for k in range(i, -1, -1):
            if self.surfaces[k].index is not None:
                return k
        return -1

    def _where(self, k: int) -> str:
        return f"{self.source}: [[surface]] {self.surfaces[k].name!r}"

    def medium_expansion(self, k: int):
        """(a, b): the index of the medium after surface k (one with an index) against
        wavelength, n(lambda; x) = (a . B(lambda)) P(x) + (b . B(lambda)) on the basis of
        retinacl.dispersion, P the design-wavelength index (profile); None without data."""
        s = self.surfaces[k]
        if not s.dispersion:
            return None
        law = dispersion_laws.load_law(str(s.dispersion["model"]))
        where = self._where(k) + f": key 'dispersion' (law {law.key!r})"
        return law.expansion(s.dispersion.get("coefficients"), str(s.dispersion.get("medium", s.medium)),
                             s.index, self.design_wavelength_nm, where)

    def check_wavelength(self, wavelength_nm):
        """Raise ModelError if some medium cannot be traced at these wavelengths (scalar or array)."""
        lam = np.asarray(wavelength_nm, dtype=np.float64)
        if not np.all(np.isfinite(lam)) or not np.all(lam > 0):
            bad = lam[~(np.isfinite(lam) & (lam > 0))] if lam.ndim else lam
            raise ModelError(f"{self.source}: wavelength {float(np.ravel(bad)[0])!r} nm must be positive and finite")
        if np.all(lam == self.design_wavelength_nm):
            return
        for k, s in enumerate(self.surfaces):
            if s.index is None:
                continue
            if not s.dispersion:
                raise ModelError(f"{self._where(k)} (medium {s.medium!r}): no key 'dispersion' and no default "
                                 f"curve for this medium, so it can only be traced at the design wavelength "
                                 f"{self.design_wavelength_nm:g} nm ([model] key 'wavelength_nm'), not "
                                 f"{float(np.ravel(lam[lam != self.design_wavelength_nm])[0]):g} nm")
            law = dispersion_laws.load_law(str(s.dispersion["model"]))
            try:
                law.check_range(lam, self._where(k) + f": key 'dispersion' = {s.dispersion!r}")
            except DispersionError as exc:
                raise ModelError(str(exc)) from exc

    def _index(self, k: int, wavelength_nm: float | None) -> float:
        if k < 0:
            return self.object_index  # air: its dispersion (3e-6 over the visible) is neglected
        s = self.surfaces[k]
        lam = self.wavelength_nm if wavelength_nm is None else wavelength_nm
        if lam == self.design_wavelength_nm:
            return s.index
        self.check_wavelength(lam)
        a, b = self.medium_expansion(k)
        B = dispersion_laws.basis(lam)
        return float((a @ B) * s.index + b @ B)

    def index_scale_shift(self, k: int, wavelength_nm: float | None = None) -> tuple[float, float]:
        """(scale, shift): the medium after surface k has n = scale P + shift at the wavelength,
        P its design-wavelength index (profile)."""
        lam = self.wavelength_nm if wavelength_nm is None else wavelength_nm
        if k < 0 or lam == self.design_wavelength_nm:
            return 1.0, 0.0
        self.check_wavelength(lam)
        a, b = self.medium_expansion(k)
        B = dispersion_laws.basis(lam)
        return float(a @ B), float(b @ B)

    def grin_axial_index(self, k: int, z_local: float, wavelength_nm: float | None = None) -> float:
        """Index on the axis of the gradient-index medium after surface k, z_local from its vertex."""
        scale, shift = self.index_scale_shift(k, wavelength_nm)
        return float(scale * self.surfaces[k].grin.axial(z_local)[0] + shift)

    def index_before(self, i: int, wavelength_nm: float | None = None) -> float:
        """Index of the medium in front of surface i (toward the cornea), at `wavelength_nm`
        (default: the wavelength the model is configured for)."""
        return self._index(self.medium_surface(i - 1) if i > 0 else -1, wavelength_nm)

    def index_after(self, i: int, wavelength_nm: float | None = None) -> float:
        return self._index(self.medium_surface(i), wavelength_nm)

    def asymmetry(self):
        """None for a rotationally symmetric eye, else (surface name, key, value) of the first
        decentration or tilt (for the errors of code that needs symmetry)."""
        for s in self.surfaces:
            for key in ("decentration_mm", "tilt_deg"):
                if any(getattr(s, key)):
                    return s.name, key, list(getattr(s, key))
        return None

    @property
    def vitreous_index(self) -> float:
        return self.index_after(len(self.surfaces) - 1)

    # ------------------------------------------------------------ variations
    def configured(self, accommodation: float | None = None, pupil_mm: float | None = None,
                   wavelength_nm: float | None = None, grin_steps: int | None = None,
                   refraction: float | None = None) -> "EyeModel":
        """This model at an accommodation (dioptres), with another pupil diameter, traced at
        another wavelength (nm; every index then comes from its dispersion law), with another
        number of integration steps per gradient-index medium and/or, for a refraction-
        dependent model ([refraction] laws), the eye of that refractive error (dioptres)."""
        model = copy.deepcopy(self)
        if refraction is not None:
            laws = self.refraction
            if laws is None:
                raise ModelError(f"{self.source}: model {self.key!r} has no [refraction] laws; refraction "
                                 f"{refraction} D cannot be applied")
            if not (laws.min_D <= refraction <= laws.max_D):
                raise ModelError(f"{self.source}: refraction {refraction} D is outside the laws' range "
                                 f"[{laws.min_D}, {laws.max_D}] D ([refraction] keys 'min_D', 'max_D'; "
                                 f"{laws.reference})")
            laws.apply(model, refraction)
            model.refraction_D = float(refraction)
        if grin_steps is not None:
            if isinstance(grin_steps, bool) or not isinstance(grin_steps, int) or not 1 <= grin_steps <= 4096:
                raise ModelError(f"grin_steps {grin_steps!r} must be an integer from 1 to 4096")
            model.grin_steps = grin_steps
        if wavelength_nm is not None:
            model.check_wavelength(float(wavelength_nm))
            model.wavelength_nm = float(wavelength_nm)
        if accommodation is not None and accommodation != 0.0:
            acc = self.accommodation
            if acc is None:
                raise ModelError(f"{self.source}: model {self.key!r} has no accommodation law; "
                                 f"accommodation {accommodation} D cannot be applied")
            if not (acc.min_D <= accommodation <= acc.max_D):
                raise ModelError(f"{self.source}: accommodation {accommodation} D is outside the law's "
                                 f"range [{acc.min_D}, {acc.max_D}] D ({acc.reference})")
        if accommodation is not None and self.accommodation is not None:
            self.accommodation.apply(model, accommodation)
            model.accommodation_D = float(accommodation)
        if pupil_mm is not None:
            if not (pupil_mm > 0 and math.isfinite(pupil_mm)):
                raise ModelError(f"pupil diameter {pupil_mm!r} mm must be positive and finite")
            model.stop.semi_diameter_mm = pupil_mm / 2.0
        validate(model)
        return model

    def with_flat_retina(self, semi_diameter_mm: float | None = None) -> "EyeModel":
        """The same eye with a plane retina through the retina vertex.

        Without a size, the plane is unbounded (for spot diagrams on the flat plane)."""
        model = copy.deepcopy(self)
        model.retina = Retina(radius_mm=math.inf, conic=0.0, semi_diameter_mm=semi_diameter_mm or 1e6)
        return model

    # ------------------------------------------------------------ device data
    def _dispersion_row(self, i: int) -> dict:
        """disp_a, disp_b of the medium after surface i for the per-lane wavelength kernels
        (homogeneous media folded into disp_b); zeros and the constant index without data."""
        k = self.medium_surface(i)
        a = np.zeros(dispersion_laws.N_BASIS)
        b = np.zeros(dispersion_laws.N_BASIS)
        exp = self.medium_expansion(k) if k >= 0 else None
        n0 = self.object_index if k < 0 else self.surfaces[k].index
        if exp is None:
            a[0] = 1.0 if (k >= 0 and self.surfaces[k].grin is not None) else 0.0
            b[0] = 0.0 if a[0] else n0
        elif k >= 0 and self.surfaces[k].grin is not None:
            a, b = exp                      # n = (a.B) P(x) + (b.B): the profile stays
        else:
            b = exp[0] * n0 + exp[1]
        return dict(disp_a=a, disp_b=b)

    def _grin_row(self, i: int, wavelength_nm: float) -> dict:
        s = self.surfaces[i]
        if s.grin is None:
            return dict(grin_steps=0, grin_scale=0.0, grin_shift=0.0, grin=np.zeros(grin_media.N_COEFF))
        scale, shift = self.index_scale_shift(i, wavelength_nm)
        return dict(grin_steps=self.grin_steps, grin_scale=scale, grin_shift=shift, grin=s.grin.flat)

    def surface_array(self, float64: bool = False, wavelength_nm: float | None = None) -> np.ndarray:
        """The surfaces then the retina as a SURFACE_DTYPE array (forward order), indices at
        `wavelength_nm` (default: the model's wavelength), and each medium's dispersion
        coefficients for the per-lane wavelength kernels; float64=True gives the same fields
        in double precision for the reference tracer."""
        lam = self.wavelength_nm if wavelength_nm is None else float(wavelength_nm)
        self.check_wavelength(lam)
        z = self.vertex_z
        rows = []
        for i, s in enumerate(self.surfaces):
            asph = list(s.asphere)[:4]
            rows.append(dict(c=s.curvature, conic=s.conic, z_vertex=z[i], semi_diameter2=s.semi_diameter_mm ** 2,
                             n_before=self.index_before(i, lam), n_after=self.index_after(i, lam),
                             decenter_x=s.decentration_mm[0], decenter_y=s.decentration_mm[1],
                             frame=int(s.framed), rot=s.rotation().T.ravel(),
                             cos_extent=-2.0, kind=structs.STOP if s.stop else structs.REFRACT,
                             n_asphere=len(asph), asphere=asph + [0.0] * (4 - len(asph)), **self._dispersion_row(i),
                             **self._grin_row(i, lam)))
        r = self.retina
        n_vitreous = self.index_after(len(self.surfaces) - 1, lam)
        rows.append(dict(c=r.curvature, conic=r.conic, z_vertex=self.retina_z,
                         semi_diameter2=(r.semi_diameter_mm ** 2 if r.semi_diameter_mm else np.inf),
                         n_before=n_vitreous, n_after=n_vitreous, decenter_x=0.0, decenter_y=0.0,
                         frame=0, rot=np.eye(3).ravel(),
                         cos_extent=(math.cos(math.radians(r.extent_deg)) if r.extent_deg is not None else -2.0),
                         kind=structs.RETINA, n_asphere=0, asphere=[0.0] * 4,
                         **self._dispersion_row(len(self.surfaces) - 1),
                         grin_steps=0, grin_scale=0.0, grin_shift=0.0, grin=np.zeros(grin_media.N_COEFF)))
        dtype = structs.float64_twin(structs.SURFACE_DTYPE) if float64 else structs.SURFACE_DTYPE
        out = np.zeros(len(rows), dtype)
        for name in rows[0]:           # a column at a time (per-record assignment cost ~0.5 ms a call)
            out[name] = [row[name] for row in rows]
        return out

    # ------------------------------------------------------------ dict form
    def to_dict(self) -> dict:
        d = {"model": {"name": self.name, "reference": self.reference, "doi": self.doi,
                       "wavelength_nm": self.design_wavelength_nm, "object_index": self.object_index},
             "surface": [], "retina": {}}
        for s in self.surfaces:
            e = {"name": s.name, "radius_mm": s.radius_mm, "thickness_mm": s.thickness_mm,
                 "semi_diameter_mm": s.semi_diameter_mm}
            if any(s.decentration_mm):
                e["decentration_mm"] = list(s.decentration_mm)
            if any(s.tilt_deg):
                e["tilt_deg"] = list(s.tilt_deg)
            if s.stop:
                e["stop"] = True
            else:
                e.update(conic=s.conic, index=s.index, medium=s.medium)
                if s.asphere:
                    e["asphere"] = list(s.asphere)
                if s.dispersion and not s.dispersion_default:
                    e["dispersion"] = copy.deepcopy(s.dispersion)
            d["surface"].append(e)
        r = self.retina
        d["retina"] = {"radius_mm": r.radius_mm, "conic": r.conic}
        if r.extent_deg is not None:
            d["retina"]["extent_deg"] = r.extent_deg
        if r.semi_diameter_mm is not None:
            d["retina"]["semi_diameter_mm"] = r.semi_diameter_mm
        if self.visual_axis_deg is not None:
            d["model"]["visual_axis_deg"] = list(self.visual_axis_deg)
        if self.accommodation:
            d["accommodation"] = self.accommodation.to_dict()
        if self.refraction:
            d["refraction"] = self.refraction.to_dict()
        if self.grin:
            d["grin"] = copy.deepcopy(self.grin)
        return d


# ---------------------------------------------------------------- loading
def available_models() -> list[str]:
    return sorted(p.stem for p in eye_models_dir().glob("*.toml"))


def load(name_or_path: str | Path) -> EyeModel:
    """Load a model by key (``navarro``) or by path to a TOML file."""
    path = Path(name_or_path)
    if path.suffix != ".toml":
        path = eye_models_dir() / f"{name_or_path}.toml"
        if not path.exists():
            raise ModelError(f"no eye model {str(name_or_path)!r}; available: {', '.join(available_models())}")
    if not path.exists():
        raise ModelError(f"{path}: file not found")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ModelError(f"{path}: not valid TOML: {exc}") from exc
    return from_dict(data, key=path.stem, source=str(path))


def _unknown(d: dict, allowed: set, where: str, source: str):
    for k in d:
        if k not in allowed:
            raise ModelError(f"{source}: {where}: unknown key {k!r} (value {d[k]!r}); allowed: {', '.join(sorted(allowed))}")


def _need(d: dict, key: str, where: str, source: str):
    if key not in d:
        raise ModelError(f"{source}: {where}: missing key {key!r}")
    return d[key]


def _number(d: dict, key: str, where: str, source: str, default=None, allow_inf=False):
    if key not in d:
        if default is None:
            raise ModelError(f"{source}: {where}: missing key {key!r}")
        return default
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ModelError(f"{source}: {where}: key {key!r} must be a number, got {v!r}")
    v = float(v)
    if math.isnan(v) or (math.isinf(v) and not allow_inf):
        raise ModelError(f"{source}: {where}: key {key!r} must be finite, got {v!r}")
    return v


def from_dict(data: dict, key: str = "model", source: str = "<dict>") -> EyeModel:
    _unknown(data, TOP_KEYS, "top level", source)
    m = _need(data, "model", "top level", source)
    _unknown(m, MODEL_KEYS, "[model]", source)
    surfaces = []
    raw_surfaces = _need(data, "surface", "top level", source)
    if not isinstance(raw_surfaces, list) or not all(isinstance(s, dict) for s in raw_surfaces):
        raise ModelError(f"{source}: top level: key 'surface' must be an array of tables ([[surface]]), "
                         f"got {raw_surfaces!r}")
    for i, s in enumerate(raw_surfaces):
        where = f"[[surface]] #{i + 1} {s.get('name', '?')!r}"
        _unknown(s, SURFACE_KEYS, where, source)
        is_stop = s.get("stop", False)
        if not isinstance(is_stop, bool):
            raise ModelError(f"{source}: {where}: key 'stop' must be true or false, got {is_stop!r}")
        if is_stop and "index" in s:
            raise ModelError(f"{source}: {where}: the stop takes no 'index' (the medium continues), got {s['index']!r}")
        if not is_stop and "index" not in s:
            raise ModelError(f"{source}: {where}: missing key 'index'")
        asph = s.get("asphere", [])
        if (not isinstance(asph, list) or len(asph) > 4
                or not all(isinstance(a, (int, float)) and not isinstance(a, bool) and math.isfinite(a) for a in asph)):
            raise ModelError(f"{source}: {where}: key 'asphere' must be a list of up to 4 numbers (r^4..r^10), got {asph!r}")
        dec = s.get("decentration_mm", [0.0, 0.0])
        if (not isinstance(dec, list) or len(dec) != 2
                or not all(isinstance(a, (int, float)) and not isinstance(a, bool) and math.isfinite(a) for a in dec)):
            raise ModelError(f"{source}: {where}: key 'decentration_mm' must be [x, y] in mm, got {dec!r}")
        tilt = s.get("tilt_deg", [0.0, 0.0])
        if (not isinstance(tilt, list) or len(tilt) != 2
                or not all(isinstance(a, (int, float)) and not isinstance(a, bool) and math.isfinite(a) for a in tilt)
                or not all(abs(a) < 45 for a in tilt)):
            raise ModelError(f"{source}: {where}: key 'tilt_deg' must be [about x, about y] in degrees, each below "
                             f"45 in size, got {tilt!r}")
        entry, default = s.get("dispersion"), False
        if entry is not None:
            if is_stop:
                raise ModelError(f"{source}: {where}: the stop takes no 'dispersion' (the medium continues), got {entry!r}")
            try:
                dispersion_laws.check_entry(entry, f"{source}: {where}")
            except DispersionError as exc:
                raise ModelError(str(exc)) from exc
        elif not is_stop and str(s.get("medium", "")) in dispersion_laws.load_law(dispersion_laws.DEFAULT_LAW).media:
            entry, default = {"model": dispersion_laws.DEFAULT_LAW}, True
        surfaces.append(Surface(
            name=str(_need(s, "name", where, source)),
            radius_mm=_number(s, "radius_mm", where, source, allow_inf=True),
            conic=_number(s, "conic", where, source, default=0.0),
            asphere=tuple(float(a) for a in asph),
            thickness_mm=_number(s, "thickness_mm", where, source),
            semi_diameter_mm=_number(s, "semi_diameter_mm", where, source),
            index=None if is_stop else _number(s, "index", where, source),
            medium=str(s.get("medium", "")),
            stop=is_stop,
            decentration_mm=(float(dec[0]), float(dec[1])),
            tilt_deg=(float(tilt[0]), float(tilt[1])),
            dispersion=copy.deepcopy(entry),
            dispersion_default=default,
        ))
    r = _need(data, "retina", "top level", source)
    _unknown(r, RETINA_KEYS, "[retina]", source)
    retina = Retina(radius_mm=_number(r, "radius_mm", "[retina]", source, allow_inf=True),
                    conic=_number(r, "conic", "[retina]", source, default=0.0),
                    extent_deg=(_number(r, "extent_deg", "[retina]", source) if "extent_deg" in r else None),
                    semi_diameter_mm=(_number(r, "semi_diameter_mm", "[retina]", source) if "semi_diameter_mm" in r else None))
    accommodation = _laws(data, "accommodation", "A", surfaces, source) if "accommodation" in data else None
    refraction = _laws(data, "refraction", "RE", surfaces, source) if "refraction" in data else None
    grin = data.get("grin", {})
    by_name = {s.name: s for s in surfaces}
    for gname, table in grin.items():
        where = f"{source}: [grin.{gname}]"
        if gname not in by_name:
            raise ModelError(f"{where}: no surface named {gname!r}")
        if not isinstance(table, dict):
            raise ModelError(f"{where}: must be a table of coefficients nIJ, got {table!r}")
        if by_name[gname].stop:
            raise ModelError(f"{where}: the stop {gname!r} cannot start a gradient-index medium")
        try:
            by_name[gname].grin = grin_media.Profile.from_table(table, where)
        except grin_media.GrinError as exc:
            raise ModelError(str(exc)) from exc
    visual_axis = m.get("visual_axis_deg")
    if visual_axis is not None and (not isinstance(visual_axis, list) or len(visual_axis) != 2 or not all(
            isinstance(a, (int, float)) and not isinstance(a, bool) and math.isfinite(a) and abs(a) < 30
            for a in visual_axis)):
        raise ModelError(f"{source}: [model]: key 'visual_axis_deg' must be [h, v] degrees of visual field (each "
                         f"below 30 in size), got {visual_axis!r}")
    design_wavelength = _number(m, "wavelength_nm", "[model]", source, default=555.0)
    if not design_wavelength > 0:
        raise ModelError(f"{source}: [model]: key 'wavelength_nm' must be positive, got {design_wavelength!r}")
    model = EyeModel(key=key, name=str(_need(m, "name", "[model]", source)), reference=str(m.get("reference", "")),
                     doi=str(m.get("doi", "")), wavelength_nm=design_wavelength, design_wavelength_nm=design_wavelength,
                     object_index=_number(m, "object_index", "[model]", source, default=1.0),
                     surfaces=surfaces, retina=retina, accommodation=accommodation, grin=grin, source=source,
                     refraction=refraction,
                     visual_axis_deg=None if visual_axis is None else (float(visual_axis[0]), float(visual_axis[1])))
    if refraction is not None:  # the file's eye is the one of RE = 0: its values and the laws' must agree
        if not (refraction.min_D <= 0.0 <= refraction.max_D):
            raise ModelError(f"{source}: [refraction]: the range [{refraction.min_D:g}, {refraction.max_D:g}] D "
                             f"must contain 0 (the eye the file describes)")
        at0 = copy.deepcopy(model)
        refraction.apply(at0, 0.0)
        checks = [(f"[[surface]] {s.name!r}", s, s0, list(refraction.laws.get(s.name, {})))
                  for s, s0 in zip(model.surfaces, at0.surfaces)]
        checks.append(("[retina]", model.retina, at0.retina, list(refraction.retina)))
        for where, obj, obj0, keys in checks:
            for k in keys:
                if abs(getattr(obj, k) - getattr(obj0, k)) > 1e-9 * max(1.0, abs(getattr(obj, k))):
                    raise ModelError(f"{source}: {where}: key {k!r} = {getattr(obj, k)!r} differs from its "
                                     f"[refraction] law at RE = 0, {getattr(obj0, k)!r}")
        model.refraction_D = 0.0
    validate(model)
    for k, s in enumerate(model.surfaces):  # every dispersion entry must give an index curve
        try:
            model.medium_expansion(k)
        except DispersionError as exc:
            raise ModelError(str(exc)) from exc
    if accommodation is not None:  # every law must give a valid eye over its whole range
        for A in np.linspace(accommodation.min_D, accommodation.max_D, 5):
            try:
                model.configured(accommodation=float(A))
            except (ModelError, ValueError, ZeroDivisionError) as exc:
                raise ModelError(f"{source}: [accommodation]: the laws give an invalid eye at A = {A:g} D "
                                 f"(range [{accommodation.min_D:g}, {accommodation.max_D:g}] D): {exc}") from exc
    if refraction is not None:
        for RE in np.linspace(refraction.min_D, refraction.max_D, 5):
            try:
                model.configured(refraction=float(RE))
            except (ModelError, ValueError, ZeroDivisionError) as exc:
                raise ModelError(f"{source}: [refraction]: the laws give an invalid eye at RE = {RE:g} D "
                                 f"(range [{refraction.min_D:g}, {refraction.max_D:g}] D): {exc}") from exc
    return model


def _laws(data: dict, table: str, variable: str, surfaces: list, source: str) -> Laws:
    """[accommodation] (formulas in A) or [refraction] (formulas in RE, also for the retina)."""
    a = data[table]
    _unknown(a, ACCOMMODATION_KEYS if table == "accommodation" else REFRACTION_KEYS, f"[{table}]", source)
    names = {s.name for s in surfaces}
    laws = {}
    for sname, entries in a.get("surface", {}).items():
        where = f"[{table}.surface.{sname}]"
        if sname not in names:
            raise ModelError(f"{source}: {where}: no surface named {sname!r}")
        _unknown(entries, LAW_KEYS, where, source)
        try:
            laws[sname] = {k: Formula(str(v), (variable,)) for k, v in entries.items()}
        except FormulaError as exc:
            raise ModelError(f"{source}: {where}: {exc}") from exc
    retina = {}
    if "retina" in a:
        _unknown(a["retina"], RETINA_LAW_KEYS, f"[{table}.retina]", source)
        try:
            retina = {k: Formula(str(v), (variable,)) for k, v in a["retina"].items()}
        except FormulaError as exc:
            raise ModelError(f"{source}: [{table}.retina]: {exc}") from exc
    out = Laws(min_D=_number(a, "min_D", f"[{table}]", source), max_D=_number(a, "max_D", f"[{table}]", source),
               reference=str(a.get("reference", "")), laws=laws, retina=retina, variable=variable)
    if out.min_D > out.max_D:
        raise ModelError(f"{source}: [{table}]: min_D {out.min_D} > max_D {out.max_D}")
    return out


def validate(model: EyeModel):
    """Physical checks; raise ModelError naming the file, key and value."""
    from .conicoid import sag_defined, sag  # local import: conicoid imports nothing from here

    src = model.source
    if model.object_index <= 0:
        raise ModelError(f"{src}: [model]: key 'object_index' must be positive, got {model.object_index!r}")
    stops = [s for s in model.surfaces if s.stop]
    if len(stops) != 1:
        raise ModelError(f"{src}: exactly one surface must have 'stop = true' (the iris), found {len(stops)}")
    names = [s.name for s in model.surfaces]
    if len(set(names)) != len(names):
        raise ModelError(f"{src}: surface names must be unique, got {names}")
    for s in model.surfaces:
        where = f"[[surface]] {s.name!r}"
        if s.index is not None and not s.index > 0:
            raise ModelError(f"{src}: {where}: key 'index' must be positive, got {s.index!r}")
        if not s.semi_diameter_mm > 0:
            raise ModelError(f"{src}: {where}: key 'semi_diameter_mm' must be positive, got {s.semi_diameter_mm!r}")
        if s.thickness_mm < 0:
            raise ModelError(f"{src}: {where}: key 'thickness_mm' must not be negative, got {s.thickness_mm!r}")
        if s.radius_mm == 0:
            raise ModelError(f"{src}: {where}: key 'radius_mm' must not be 0 (use inf for a plane)")
        if s.stop and s.curvature != 0:
            raise ModelError(f"{src}: {where}: the stop must be a plane (radius_mm = inf), got {s.radius_mm!r}")
        if not sag_defined(s.curvature, s.conic, s.semi_diameter_mm):
            raise ModelError(f"{src}: {where}: key 'semi_diameter_mm' = {s.semi_diameter_mm} reaches past the edge "
                             f"of the conicoid (R {s.radius_mm}, Q {s.conic})")
    i_stop = model.stop_index
    stop = model.stop
    for j in (i_stop - 1, i_stop + 1):
        if not 0 <= j < len(model.surfaces):
            continue
        nb = model.surfaces[j]
        reach = stop.semi_diameter_mm + math.hypot(stop.decentration_mm[0] - nb.decentration_mm[0],
                                                   stop.decentration_mm[1] - nb.decentration_mm[1])
        if any(stop.decentration_mm) and reach > nb.semi_diameter_mm + 1e-12:
            raise ModelError(f"{src}: [[surface]] {stop.name!r}: key 'decentration_mm' = "
                             f"{list(stop.decentration_mm)!r} puts the pupil (radius {stop.semi_diameter_mm:g} mm) "
                             f"outside {nb.name!r} (semi-diameter {nb.semi_diameter_mm:g} mm about "
                             f"{list(nb.decentration_mm)!r}): it reaches {reach:g} mm from its centre")
        if reach > nb.semi_diameter_mm + 1e-12:
            raise ModelError(f"{src}: [[surface]] {stop.name!r}: stop radius + decentration {reach:g} mm (key "
                             f"'semi_diameter_mm' = {stop.semi_diameter_mm:g}) is larger than the semi-diameter "
                             f"{model.surfaces[j].semi_diameter_mm:g} mm of {model.surfaces[j].name!r}")
    r = model.retina
    if r.radius_mm == 0:
        raise ModelError(f"{src}: [retina]: key 'radius_mm' must not be 0 (use inf for a plane)")
    if r.is_plane:
        if r.semi_diameter_mm is None or not r.semi_diameter_mm > 0:
            raise ModelError(f"{src}: [retina]: a plane retina needs a positive 'semi_diameter_mm', got {r.semi_diameter_mm!r}")
    elif r.extent_deg is not None:
        if 1 + r.conic <= 0:
            raise ModelError(f"{src}: [retina]: key 'extent_deg' needs a closed retina (conic > -1), got conic {r.conic!r}")
        if not 0 < r.extent_deg <= 180:
            raise ModelError(f"{src}: [retina]: key 'extent_deg' must be in (0, 180], got {r.extent_deg!r}")
    elif r.semi_diameter_mm is None:
        raise ModelError(f"{src}: [retina]: give 'extent_deg' (closed retina) or 'semi_diameter_mm'")
    # Consecutive surfaces must not cross inside their common clear aperture.
    z = model.vertex_z
    profile = [(s.name, s.curvature, s.conic, s.asphere, z[i], s.semi_diameter_mm) for i, s in enumerate(model.surfaces)]
    retina_sd = r.semi_diameter_mm if r.semi_diameter_mm else model.surfaces[-1].semi_diameter_mm
    if not r.is_plane and r.extent_deg is not None:
        retina_sd = min(retina_sd, abs(r.radius_mm) / math.sqrt(1 + r.conic) * 0.999)
    profile.append(("retina", r.curvature, r.conic, (), model.retina_z, retina_sd))
    rows = model.surfaces + [None]
    for k, ((n1, c1, q1, a1, z1, sd1), (n2, c2, q2, a2, z2, sd2)) in enumerate(zip(profile, profile[1:])):
        if rows[k].framed or (rows[k + 1] is not None and rows[k + 1].framed):
            _check_framed_gap(model, k, z, retina_sd)
            continue
        rr = np.linspace(0.0, min(sd1, sd2), 65)
        gap = (z2 + sag(rr, c2, q2, a2)) - (z1 + sag(rr, c1, q1, a1))
        if np.nanmin(gap) < -1e-9:
            k = int(np.nanargmin(gap))
            raise ModelError(f"{src}: surfaces {n1!r} and {n2!r} cross inside their semi-diameters "
                             f"(at r = {rr[k]:.3f} mm, {n2!r} is {-gap[k]:.4f} mm in front of {n1!r}); "
                             f"check 'thickness_mm' of {n1!r} = {model.surfaces[[p[0] for p in profile].index(n1)].thickness_mm if n1 != 'retina' else ''}")
    for i, s in enumerate(model.surfaces):
        if s.grin is not None:
            _validate_grin(model, i)
            for b in (s, model.surfaces[i + 1] if i + 1 < len(model.surfaces) else None):
                if b is not None and b.framed:
                    key = "tilt_deg" if any(b.tilt_deg) else "decentration_mm"
                    raise ModelError(f"{src}: [[surface]] {b.name!r}: key {key!r} = {list(getattr(b, key))!r}: "
                                     f"a gradient-index medium between decentred or tilted surfaces is not "
                                     f"supported yet ([grin.{s.name}])")


def surface_z(s, z_vertex: float, x, y):
    """z where the vertical lines through (x, y) meet surface s (decentred/tilted by its frame),
    NaN where they miss its conicoid; the aperture is not applied."""
    from . import conicoid

    x, y = np.broadcast_arrays(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64))
    rot_t = s.rotation().T
    offset = np.array([s.decentration_mm[0], s.decentration_mm[1], z_vertex]) if s.framed else \
        np.array([0.0, 0.0, z_vertex])
    p = np.stack([x.ravel(), y.ravel(), np.full(x.size, z_vertex - 50.0)], axis=-1)
    d = np.tile(rot_t @ [0.0, 0.0, 1.0], (x.size, 1))
    row = dict(c=s.curvature, conic=s.conic, semi_diameter2=np.inf, kind=structs.REFRACT, cos_extent=-2.0,
               n_asphere=len(s.asphere), asphere=list(s.asphere) + [0.0] * (4 - len(s.asphere)),
               decenter_x=0.0, decenter_y=0.0)
    t, st = conicoid.intersect((p - offset) @ rot_t.T, d, row, t_min=0.0)
    return np.where(st == 0, z_vertex - 50.0 + t, np.nan).reshape(x.shape)


def _check_framed_gap(model: EyeModel, k: int, z, retina_sd: float):
    """Surfaces k and k+1 (one decentred or tilted) must not cross inside both apertures."""
    src = model.source
    s1 = model.surfaces[k]
    last = k + 1 == len(model.surfaces)
    c1 = np.array(s1.decentration_mm)
    if last:
        r = model.retina
        s2 = Surface("retina", r.radius_mm, 0.0, retina_sd, conic=r.conic)
        z2 = model.retina_z
    else:
        s2, z2 = model.surfaces[k + 1], z[k + 1]
    c2 = np.array(s2.decentration_mm)
    sd = min(s1.semi_diameter_mm, s2.semi_diameter_mm)
    centre = c1 if s1.semi_diameter_mm <= s2.semi_diameter_mm else c2
    g = np.linspace(-sd, sd, 41)
    x, y = np.meshgrid(centre[0] + g, centre[1] + g)
    inside = (np.hypot(x - c1[0], y - c1[1]) <= s1.semi_diameter_mm) & (np.hypot(x - c2[0], y - c2[1]) <= s2.semi_diameter_mm)
    gap = surface_z(s2, z2, x, y) - surface_z(s1, z[k], x, y)
    gap = np.where(inside, gap, np.inf)
    if np.nanmin(gap) < -1e-9:
        i = np.unravel_index(np.nanargmin(gap), gap.shape)
        keys = [f"{key!r} = {list(getattr(s, key))!r} of {s.name!r}" for s in (s1, s2) for key in ("tilt_deg", "decentration_mm")
                if any(getattr(s, key))]
        raise ModelError(f"{src}: surfaces {s1.name!r} and {s2.name!r} cross inside their semi-diameters (at x = "
                         f"{x[i]:.3f}, y = {y[i]:.3f} mm, {s2.name!r} is {-gap[i]:.4f} mm in front of {s1.name!r}); "
                         f"check {', '.join(keys)}")


def _validate_grin(model: EyeModel, i: int):
    """A gradient-index medium: it starts at its surface's index, ends at a refracting
    surface, keeps its index >= 1 (and radially monotonic where the file asks) inside."""
    from .conicoid import sag

    src, s = model.source, model.surfaces[i]
    where = f"{src}: [grin.{s.name}]"
    n00 = float(s.grin.coefficients[0, 0])
    if abs(n00 - s.index) > 1e-12:
        raise ModelError(f"{where}: key 'n00' = {n00!r} must equal the index at the vertex, key 'index' = "
                         f"{s.index!r} of [[surface]] {s.name!r}")
    if i + 1 >= len(model.surfaces) or model.surfaces[i + 1].stop:
        nxt = model.surfaces[i + 1].name if i + 1 < len(model.surfaces) else "the retina"
        raise ModelError(f"{where}: a gradient-index medium must end at a refracting surface, not at {nxt!r}")
    nxt = model.surfaces[i + 1]
    table = model.grin.get(s.name, {})
    try:
        grin_media.check_profile(
            s.grin, table.get("monotonic"),
            lambda r: float(sag(r, s.curvature, s.conic, s.asphere)),
            lambda r: float(s.thickness_mm + sag(r, nxt.curvature, nxt.conic, nxt.asphere)),
            min(s.semi_diameter_mm, nxt.semi_diameter_mm), where)
    except grin_media.GrinError as exc:
        raise ModelError(str(exc)) from exc
