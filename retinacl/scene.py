"""Scenes as plain data: ``scenes/NAME.toml`` (or a Python dict with the same schema).

A scene places meshes (any format trimesh reads: OBJ+MTL, PLY, STL, glTF/GLB) and
primitives (quad, disk, sphere, box) with materials, lights, a background and the
eye's pose. Loading validates everything, applies the transforms and flattens the
result into the arrays the BVH and the renderer consume (:class:`Scene`). Every error
names the file, the key and the value. Lengths are metres.

Schema
------
::

    [scene]
    name = "demo"                     # optional, defaults to the file stem
    description = "..."               # optional
    units = "relative"                # "relative" or "W sr^-1 m^-2": the radiance unit
                                      # of every emission and of the background
    background = 0.0                  # constant radiance, a colour (below);
                                      # omit for none (rays that miss return nothing)

    [eye]
    position = [0, 0, 0]              # the anterior corneal vertex, metres
    look_at = [0, 0, -6]              # a point on the line of sight
    up = [0, 1, 0]                    # optional, default [0, 1, 0]
    fixation_distance_m = 6.0         # optional (> 0; "inf" allowed) distance the eye
    # age_years = 60                  # optional: the ocular media of an eye this old
    # macular_density = 0.485         #   (20-80) and this foveal macular pigment density
    #                                 #   (retinacl/media.py; render options override them)
                                      # accommodates to

    [[material]]
    name = "paper"                    # unique
    albedo = 0.8                      # Lambertian albedo: a colour (below), a texture
                                      # { texture = "assets/chart.png", scale = 1.0,
                                      #   srgb = true, wrap = "repeat" | "clamp",
                                      #   uv_scale = 1.0, uv_offset = [0, 0] }
                                      # or a checkerboard
                                      # { checker = [a, b], uv_scale = 8, uv_offset = [0, 0] }
                                      # (a, b colours: unit squares in uv' = uv * uv_scale
                                      # + uv_offset, so a square's side is 1 / uv_scale in
                                      # uv: uv_scale = 8 gives 8 x 8 squares on a quad;
                                      # the square at uv' in [0, 1)^2 is a)
    emission = 0.0                    # emitted radiance (scene units), same forms
    two_sided = false                 # optional, default false: a one-sided surface
                                      # reflects and emits only on its front (the side
                                      # its face normal points to) and is black behind

    [[object]]
    type = "quad"                     # quad | disk | sphere | box | mesh
    name = "chart"                    # optional
    material = "paper"                # a [[material]] name; optional for meshes whose
                                      # file carries materials (OBJ+MTL, glTF/GLB)
    size = [1.0, 1.0]                 # quad [w, h] (xy plane, front +z); box [sx, sy, sz]
    # radius = 0.5                    # disk (xy plane, front +z) and sphere (poles on y)
    # segments = 64, rings = 32       # tessellation of disk / sphere
    # file = "assets/bunny.ply"       # mesh (relative to the scene file)
    flip_normals = false              # optional: reverse the winding (inward boxes)
    scale = 1.0                       # number or [sx, sy, sz]
    rotate_deg = [0, 0, 0]            # extrinsic x, then y, then z: R = Rz Ry Rx;
                                      # or { axis = [0, 1, 0], angle = 30 } (right-hand rule)
    translate = [0, 0, -6]
    # matrix = [[...], [...], [...], [0, 0, 0, 1]]   # 4x4 row-major world-from-local,
                                      # instead of scale / rotate_deg / translate

    [[light]]
    type = "point"                    # point: position, intensity (radiant intensity,
    position = [0, 2, 0]              #   W sr^-1 when units are physical), a colour,
    intensity = 1.0                   #   default 1
    # type = "directional"            # directional: direction (the way the light
    # direction = [0, -1, 0]          #   travels) and irradiance (W m^-2 at normal
    # irradiance = 1.0                #   incidence when physical; default 1)

A colour (retinacl/scene_colour.py) is a number (grey) or [r, g, b] (linear sRGB); a
sampled spectrum { wavelengths = [nm, ...], values = [...], scale = 1.0 } or
{ file = "assets/x.csv", column = "name", scale = 1.0 } (a reflectance for albedo, a
spectral radiance per nm otherwise); or, for emission, lights and the background, an
illuminant by name { illuminant = "D65", scale = 1.0 } (normalised to Y = scale). The
RGB renderer uses spectra reduced to linear sRGB (albedo: the colour under D65; others:
the sRGB of their XYZ; out-of-gamut components clipped to 0); the spectra themselves
are kept for the spectral renderer (Scene.spectral_tables).

The transform is p_world = T R S p_local (scale first, then rotate, then translate);
normals use the inverse transpose, and a mirroring transform (det < 0) reverses the
winding so that front faces stay front faces. Emissive meshes are the area lights.

Mesh files keep their own uv, vertex normals (when the file has them; rows of zeros
otherwise, meaning "use the geometric normal") and vertex layout (loaded with
``process=False``). Without a ``material`` key, a mesh takes the materials in its file
(diffuse colour or glTF base colour factor times the texture, glTF emissive factor);
they appear in the material table as ``"<object name>/<material name>"``. Zero-area
triangles (by their own vertices: :func:`zero_area`) are dropped and counted in the log
(logger ``retinacl.scene``).

Eye space and scene space
-------------------------
Eye space is millimetres, origin at the anterior corneal vertex, +z along the optical
axis *into* the eye (cornea toward retina), +y up, right-handed; so the eye looks out
along its **-z** axis, and +x is to the eye's right as it looks out. The eye's pose maps
eye -z onto the line of sight (toward ``look_at``), eye +y onto ``up`` made orthogonal
to it, eye +x = y x z (= line of sight x up), and the corneal vertex onto ``position``.
:func:`eye_to_scene` (and :attr:`EyePose.world_from_eye`, a 4x4 matrix) is the one
conversion from eye millimetres to scene metres; :func:`scene_to_eye` its inverse.

A scene also converts back to a dict (:meth:`Scene.to_dict`, the dict it was built
from) and to TOML (:func:`to_toml`, :func:`save_scene`); ``tomllib.loads(to_toml(d))
== d`` for every valid scene dict.
"""

from __future__ import annotations

import json
import logging
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import primitives, structs
from .material import MATERIAL_DTYPE, Material, device_materials  # noqa: F401 (re-exported)
from .resources import scenes_dir
from .scene_colour import is_spectral, parse_colour
from .texture import WRAP_MODES, Texture, TextureAtlas, load_texture, texels_from_image

log = logging.getLogger("retinacl.scene")


class SceneError(ValueError):
    """A bad scene file or dict (the message names the file, the key and the value)."""


UNITS = ("relative", "W sr^-1 m^-2")
TOP_KEYS = {"scene", "eye", "material", "object", "light"}
SCENE_KEYS = {"name", "description", "units", "background"}
EYE_KEYS = {"position", "look_at", "up", "fixation_distance_m", "age_years", "macular_density"}
MATERIAL_KEYS = {"name", "albedo", "emission", "two_sided"}
UV_KEYS = {"uv_scale", "uv_offset"}
TEXTURE_KEYS = {"texture", "scale", "srgb", "wrap"} | UV_KEYS
CHECKER_KEYS = {"checker"} | UV_KEYS
TRANSFORM_KEYS = {"translate", "rotate_deg", "scale", "matrix"}
OBJECT_KEYS = {"type", "name", "material", "flip_normals"} | TRANSFORM_KEYS
SHAPE_KEYS = {
    "quad": {"size"},
    "disk": {"radius", "segments"},
    "sphere": {"radius", "segments", "rings"},
    "box": {"size"},
    "mesh": {"file"},
}
LIGHT_KEYS = {"point": {"type", "position", "intensity"},
              "directional": {"type", "direction", "irradiance"}}
LIGHT_POINT, LIGHT_DIRECTIONAL = 0, 1
MM = 1e-3   # metres per millimetre

f4, i4 = np.float32, np.int32
# Device struct (float32 twin of the float64 host array Scene.lights; the material
# struct is retinacl.material.MATERIAL_DTYPE).
LIGHT_DTYPE = np.dtype([
    ("position", f4, (3,)),    # point light, metres
    ("direction", f4, (3,)),   # directional light: unit vector the light travels along
    ("intensity", f4, (3,)),   # point: radiant intensity; directional: irradiance
    ("kind", i4),              # LIGHT_POINT or LIGHT_DIRECTIONAL
    ("spectrum", i4),          # row of the scene's spectral table, -1: up-sample intensity
])
structs.register_struct("SceneLight", LIGHT_DTYPE,
                        defines={"LIGHT_POINT": LIGHT_POINT, "LIGHT_DIRECTIONAL": LIGHT_DIRECTIONAL})


# ---------------------------------------------------------------- eye pose
@dataclass
class EyePose:
    """Where the eye is and where it looks, in scene metres."""

    position: np.ndarray
    look_at: np.ndarray
    up: np.ndarray
    fixation_distance_m: float | None = None
    age_years: float | None = None            # ocular media (retinacl/media.py), None: not asked
    macular_density: float | None = None

    @property
    def rotation(self) -> np.ndarray:
        """3x3 world-from-eye rotation; columns are the eye's x, y, z axes in the world."""
        sight = self.look_at - self.position
        sight = sight / np.linalg.norm(sight)
        y = self.up - np.dot(self.up, sight) * sight
        y = y / np.linalg.norm(y)
        z = -sight                  # eye +z points into the eye, against the line of sight
        x = np.cross(y, z)
        return np.column_stack([x, y, z])

    @property
    def line_of_sight(self) -> np.ndarray:
        """Unit world vector from the corneal vertex toward look_at (eye -z)."""
        return -self.rotation[:, 2]

    @property
    def world_from_eye(self) -> np.ndarray:
        """4x4 matrix taking homogeneous eye-space millimetres to scene metres."""
        m = np.eye(4)
        m[:3, :3] = self.rotation * MM
        m[:3, 3] = self.position
        return m

    @property
    def eye_from_world(self) -> np.ndarray:
        m = np.eye(4)
        m[:3, :3] = self.rotation.T / MM
        m[:3, 3] = -self.rotation.T @ self.position / MM
        return m


def eye_to_scene(pose: EyePose, p, direction: bool = False) -> np.ndarray:
    """Eye space (mm, origin at the corneal vertex, +z into the eye) -> scene (m).

    Points (..., 3) are scaled by 1e-3, rotated and moved to the pose's position;
    with ``direction=True`` vectors are only rotated (unit vectors stay unit)."""
    p = np.asarray(p, dtype=np.float64)
    r = pose.rotation
    if direction:
        return p @ r.T
    return (p * MM) @ r.T + pose.position


def scene_to_eye(pose: EyePose, p, direction: bool = False) -> np.ndarray:
    """Inverse of :func:`eye_to_scene`: scene metres -> eye millimetres."""
    p = np.asarray(p, dtype=np.float64)
    r = pose.rotation
    if direction:
        return p @ r
    return ((p - pose.position) @ r) / MM


# ---------------------------------------------------------------- the loaded scene
@dataclass
class Scene:
    """A loaded scene: world-space flat arrays for the BVH and the renderer.

    vertices (N,3) float64 m; faces (M,3) int32 (counter-clockwise seen from the front);
    face_material (M,) int32 into ``materials``; normals (N,3) unit shading normals or
    zero rows (use the geometric normal); uv (N,2) (zeros where the mesh had none)."""

    name: str
    units: str
    source: str
    vertices: np.ndarray
    faces: np.ndarray
    face_material: np.ndarray
    normals: np.ndarray
    uv: np.ndarray
    materials: list
    textures: list
    lights: np.ndarray            # structured, float64 twin of LIGHT_DTYPE
    background: np.ndarray | None  # (3,) radiance, or None for no background
    eye: EyePose
    spec: dict
    object_faces: list = field(default_factory=list)   # (name, first face, face count)
    light_spectra: list = field(default_factory=list)  # per light: (N,) spectrum or None
    background_spectrum: np.ndarray | None = None

    # ------------------------------------------------------------ material table
    @property
    def material_albedo(self) -> np.ndarray:
        return np.array([m.albedo for m in self.materials]).reshape(-1, 3)

    @property
    def material_emission(self) -> np.ndarray:
        return np.array([m.emission for m in self.materials]).reshape(-1, 3)

    @property
    def material_albedo_tex(self) -> np.ndarray:
        return np.array([m.albedo_tex for m in self.materials], dtype=np.int32)

    @property
    def material_emission_tex(self) -> np.ndarray:
        return np.array([m.emission_tex for m in self.materials], dtype=np.int32)

    @property
    def material_two_sided(self) -> np.ndarray:
        return np.array([m.two_sided for m in self.materials], dtype=bool)

    def material_index(self, name: str) -> int:
        return next(i for i, m in enumerate(self.materials) if m.name == name)

    # ------------------------------------------------------------ geometry
    @property
    def face_areas(self) -> np.ndarray:
        v = self.vertices[self.faces]
        return 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1)

    @property
    def face_normals(self) -> np.ndarray:
        v = self.vertices[self.faces]
        n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
        return n / np.linalg.norm(n, axis=1, keepdims=True)

    def _material_mean_emission(self) -> np.ndarray:
        return np.array([m.mean("emission", self.textures) for m in self.materials]).reshape(-1, 3)

    @property
    def has_checker(self) -> bool:
        return any(m.albedo_alt is not None or m.emission_alt is not None for m in self.materials)

    @property
    def emissive_faces(self) -> np.ndarray:
        """Indices of the faces whose material emits (the area lights)."""
        emits = np.any(self._material_mean_emission() > 0, axis=1)
        return np.flatnonzero(emits[self.face_material]).astype(np.int32) if len(emits) else \
            np.zeros(0, np.int32)

    @property
    def emissive_areas(self) -> np.ndarray:
        return self.face_areas[self.emissive_faces]

    @property
    def emissive_power(self) -> np.ndarray:
        """Flux of each emissive face, pi A mean(L) (x2 when two-sided), scene units x m^2.

        Textured and checkered emitters use the pattern's mean: a weight for choosing a face in
        proportion to its power, not an exact flux."""
        f = self.emissive_faces
        mats = self.face_material[f]
        mean_l = self._material_mean_emission()[mats].mean(axis=1)
        sides = np.where(self.material_two_sided[mats], 2.0, 1.0)
        return np.pi * self.face_areas[f] * mean_l * sides

    @property
    def emissive_cdf(self) -> np.ndarray:
        """Normalised cumulative emissive power (ends at 1); empty without emitters."""
        p = self.emissive_power
        if len(p) == 0 or p.sum() <= 0:
            return np.zeros(0)
        c = np.cumsum(p)
        return c / c[-1]

    # ------------------------------------------------------------ device views
    def _spectrum_rows(self):
        """(rows, material ids, light ids): every spectrum the scene gives, in table order."""
        rows, material_ids, light_ids = [], {}, []
        for k, m in enumerate(self.materials):
            for c in ("albedo", "emission"):
                for f in (f"{c}_spectrum", f"{c}_alt_spectrum"):
                    s = getattr(m, f)
                    if s is not None:
                        material_ids[(k, f)] = len(rows)
                        rows.append(s)
        for s in self.light_spectra:
            light_ids.append(-1 if s is None else len(rows))
            if s is not None:
                rows.append(s)
        return rows, material_ids, light_ids

    def device_materials(self) -> np.ndarray:
        return device_materials(self.materials, self._spectrum_rows()[1])

    def device_lights(self) -> np.ndarray:
        out = np.zeros(len(self.lights), dtype=LIGHT_DTYPE)
        for name in ("position", "direction", "intensity", "kind"):
            out[name] = self.lights[name]
        out["spectrum"] = self._spectrum_rows()[2] if len(self.lights) else []
        return out

    def spectral_tables(self):
        """retinacl.spectrum.SpectralTables for the spectral kernel: observer and basis
        tables, and the scene's spectra in the rows device_materials / device_lights name
        (the background's spectrum, if any, is the last row: background_spectrum_id)."""
        from .spectrum import SpectralTables

        rows = self._spectrum_rows()[0]
        if self.background_spectrum is not None:
            rows = rows + [self.background_spectrum]
        return SpectralTables.build(rows)

    @property
    def background_spectrum_id(self) -> int:
        return len(self._spectrum_rows()[0]) if self.background_spectrum is not None else -1

    def texture_atlas(self) -> TextureAtlas:
        return TextureAtlas.pack(self.textures)

    def to_dict(self) -> dict:
        import copy
        return copy.deepcopy(self.spec)


# ---------------------------------------------------------------- loading
def available_scenes() -> list[str]:
    return sorted(p.stem for p in scenes_dir().glob("*.toml"))


def resolve_scene_path(name_or_path: str | Path) -> Path:
    path = Path(name_or_path)
    if path.suffix != ".toml":
        path = scenes_dir() / f"{name_or_path}.toml"
        if not path.exists():
            raise SceneError(f"no scene {str(name_or_path)!r}; available: {', '.join(available_scenes())}")
    if not path.exists():
        raise SceneError(f"{path}: file not found")
    return path


def load_scene(name_or_path: str | Path) -> Scene:
    """Load a packaged scene by name (``load_scene("textured_obj")``) or a TOML path; a scene
    loaded before, whose file, assets and loader are unchanged, is read back from its cache
    entry (retinacl.scene_cache)."""
    from . import scene_cache

    path = resolve_scene_path(name_or_path)
    text = path.read_bytes()

    def build(assets: list) -> Scene:
        try:
            data = tomllib.loads(text.decode())
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise SceneError(f"{path}: not valid TOML: {exc}") from exc
        return from_dict(data, base_dir=path.parent, source=str(path), default_name=path.stem, assets=assets)

    return scene_cache.load(path, text, build)


class _Ctx:
    """Where we are in the file, for error messages."""

    def __init__(self, source: str, base_dir: Path, assets: list | None = None):
        self.source = source
        self.base_dir = base_dir
        self.assets = [] if assets is None else assets   # every asset file opened (retinacl.scene_cache)

    def error(self, where: str, key: str, value, why: str) -> SceneError:
        return SceneError(f"{self.source}: {where}: key {key!r} = {value!r}: {why}")

    def unknown(self, d: dict, allowed: set, where: str):
        if not isinstance(d, dict):
            raise SceneError(f"{self.source}: {where} must be a table, got {d!r}")
        for k in d:
            if k not in allowed:
                raise SceneError(f"{self.source}: {where}: unknown key {k!r} (value {d[k]!r}); "
                                 f"allowed: {', '.join(sorted(allowed))}")

    def need(self, d: dict, key: str, where: str):
        if key not in d:
            raise SceneError(f"{self.source}: {where}: missing key {key!r}")
        return d[key]

    def number(self, d, key, where, default=None, positive=False, allow_inf=False):
        if key not in d:
            if default is None:
                raise SceneError(f"{self.source}: {where}: missing key {key!r}")
            return default
        v = d[key]
        if v == "inf" and allow_inf:
            return math.inf
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.error(where, key, v, "must be a number")
        raw, v = v, float(v)
        if math.isnan(v) or (math.isinf(v) and not allow_inf):
            raise self.error(where, key, raw, "must be finite")
        if positive and not v > 0:
            raise self.error(where, key, raw, "must be positive")
        return v

    def integer(self, d, key, where, default, minimum):
        v = d.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int) or v < minimum:
            raise self.error(where, key, v, f"must be an integer >= {minimum}")
        return v

    def boolean(self, d, key, where, default):
        v = d.get(key, default)
        if not isinstance(v, bool):
            raise self.error(where, key, v, "must be true or false")
        return v

    def vector(self, d, key, where, n=3, default=None, nonneg=False, positive=False):
        if key not in d:
            if default is None:
                raise SceneError(f"{self.source}: {where}: missing key {key!r}")
            return np.array(default, dtype=np.float64)
        v = d[key]
        ok = (isinstance(v, list) and len(v) == n
              and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v))
        if not ok:
            raise self.error(where, key, v, f"must be a list of {n} numbers")
        a = np.array(v, dtype=np.float64)
        if not np.all(np.isfinite(a)):
            raise self.error(where, key, v, "must be finite")
        if nonneg and np.any(a < 0):
            raise self.error(where, key, v, "must not be negative")
        if positive and np.any(a <= 0):
            raise self.error(where, key, v, "must be positive")
        return a

    def color(self, d, key, where, default=0.0):
        """A number or [r, g, b], finite and >= 0 -> (3,) float64."""
        v = d.get(key, default)
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            a = np.full(3, float(v))
        elif isinstance(v, list) and len(v) == 3 and all(
                isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
            a = np.array(v, dtype=np.float64)
        else:
            raise self.error(where, key, v, "must be a number or [r, g, b]")
        if not np.all(np.isfinite(a)) or np.any(a < 0):
            raise self.error(where, key, v, "must be finite and not negative")
        return a

    def asset(self, where: str, key: str, value) -> Path:
        if not isinstance(value, str) or not value:
            raise self.error(where, key, value, "must be a file name")
        p = Path(value)
        if not p.is_absolute():
            p = self.base_dir / p
        if not p.is_file():
            raise self.error(where, key, value, f"asset file not found (looked for {p})")
        self.assets.append(p)
        return p


class _Builder:
    """Accumulates world-space geometry, materials and textures."""

    def __init__(self, ctx: _Ctx):
        self.ctx = ctx
        self.vertices, self.faces, self.normals, self.uv, self.face_material = [], [], [], [], []
        self.n_vertices = 0
        self.materials: list[Material] = []
        self.textures: list[Texture] = []
        self._texture_ids: dict = {}
        self.object_faces = []

    # ------------------------------------------------------------ materials
    def texture_id(self, key, make) -> int:
        if key not in self._texture_ids:
            self._texture_ids[key] = len(self.textures)
            self.textures.append(make())
        return self._texture_ids[key]

    def channel(self, m: dict, key: str, where: str) -> dict:
        """albedo / emission: a colour (number, rgb, spectrum, illuminant), a texture table
        or a checker table -> the Material fields of that channel."""
        v = m.get(key, 0.0)
        kind = "albedo" if key == "albedo" else "emission"
        sub = f"{where} {key}"
        if not isinstance(v, dict) or is_spectral(v):
            c = parse_colour(self.ctx, m, key, where, kind)
            return {key: c.rgb, f"{key}_spectrum": c.spectrum}
        if "checker" in v:
            self.ctx.unknown(v, CHECKER_KEYS, sub)
            pair = v["checker"]
            if not isinstance(pair, list) or len(pair) != 2:
                raise self.ctx.error(sub, "checker", pair, "must be a list of two colours [a, b] (numbers, "
                                     "[r, g, b] or spectrum tables)")
            a, b = (parse_colour(self.ctx, {"checker": x}, "checker", sub, kind) for x in pair)
            return {key: a.rgb, f"{key}_spectrum": a.spectrum, f"{key}_alt": b.rgb, f"{key}_alt_spectrum": b.spectrum,
                    f"{key}_uv": self.uv_transform(v, sub)}
        if "texture" not in v:
            raise self.ctx.error(where, key, v, "a table must be a texture ({ texture = ... }), a checker "
                                 "({ checker = [a, b] }), a spectrum ({ wavelengths, values } or { file }) "
                                 "or an illuminant ({ illuminant = ... })")
        self.ctx.unknown(v, TEXTURE_KEYS, sub)
        path = self.ctx.asset(sub, "texture", self.ctx.need(v, "texture", sub))
        scale = self.ctx.color(v, "scale", sub, default=1.0)
        srgb = self.ctx.boolean(v, "srgb", sub, True)
        wrap = v.get("wrap", "repeat")
        if wrap not in WRAP_MODES:
            raise self.ctx.error(sub, "wrap", wrap, f"must be one of {', '.join(WRAP_MODES)}")

        def make():
            try:
                return load_texture(path, srgb=srgb, wrap=wrap)
            except Exception as exc:   # pillow's errors do not name our key
                raise self.ctx.error(sub, "texture", v["texture"], f"cannot read image: {exc}") from exc

        return {key: scale, f"{key}_tex": self.texture_id((str(path.resolve()), srgb, wrap), make),
                f"{key}_uv": self.uv_transform(v, sub)}

    def uv_transform(self, v: dict, where: str) -> tuple:
        """(scale u, scale v, offset u, offset v) from uv_scale (number or [su, sv]) and uv_offset."""
        s = v.get("uv_scale", 1.0)
        if isinstance(s, (int, float)) and not isinstance(s, bool):
            s = self.ctx.number(v, "uv_scale", where, default=1.0) * np.ones(2)
        else:
            s = self.ctx.vector(v, "uv_scale", where, n=2)
        o = self.ctx.vector(v, "uv_offset", where, n=2, default=[0.0, 0.0])
        return (float(s[0]), float(s[1]), float(o[0]), float(o[1]))

    def add_material(self, m: dict, where: str) -> None:
        self.ctx.unknown(m, MATERIAL_KEYS, where)
        name = self.ctx.need(m, "name", where)
        if not isinstance(name, str) or not name:
            raise self.ctx.error(where, "name", name, "must be a non-empty string")
        if any(x.name == name for x in self.materials):
            raise self.ctx.error(where, "name", name, "material defined twice")
        fields = {**self.channel(m, "albedo", where), **self.channel(m, "emission", where)}
        two_sided = self.ctx.boolean(m, "two_sided", where, False)
        self.materials.append(Material(name, two_sided=two_sided, **fields))

    def material_by_name(self, name, where: str) -> int:
        for i, m in enumerate(self.materials):
            if m.name == name:
                return i
        raise self.ctx.error(where, "material", name, "unknown material; defined: "
                             + (", ".join(m.name for m in self.materials) or "none"))

    def file_material(self, mesh, object_name: str, index: int) -> int | None:
        """Material carried by a trimesh mesh (None when the file has none)."""
        import trimesh

        visual = mesh.visual
        mat = getattr(visual, "material", None)
        if mat is None:
            return None
        if isinstance(mat, trimesh.visual.material.PBRMaterial):
            base = mat.baseColorFactor
            image = mat.baseColorTexture
            albedo = np.ones(3) if base is None else np.asarray(base[:3], float) / 255.0
            em = mat.emissiveFactor
            emission = np.zeros(3) if em is None else np.asarray(em[:3], float)
            emission_image = mat.emissiveTexture
            two_sided = bool(getattr(mat, "doubleSided", False))
        else:
            image = getattr(mat, "image", None)
            # trimesh gives uv-only files (PLY without TextureFile) a placeholder material
            if mat.name is None and (image is None or image.size[0] * image.size[1] <= 4):
                return None
            albedo = np.asarray(mat.diffuse[:3], float) / 255.0
            emission, emission_image, two_sided = np.zeros(3), None, False
        mname = f"{object_name}/{mat.name if mat.name else index}"
        tex = -1
        if image is not None:
            tex = self.texture_id(("file", mname, "albedo"),
                                  lambda: Texture(texels_from_image(image), "repeat", mname))
        etex = -1
        if emission_image is not None and np.any(emission > 0):
            etex = self.texture_id(("file", mname, "emission"),
                                   lambda: Texture(texels_from_image(emission_image), "repeat", mname))
        self.materials.append(Material(mname, albedo, emission, tex, etex, two_sided))
        return len(self.materials) - 1

    # ------------------------------------------------------------ geometry
    def add_geometry(self, v, f, n, uv, material: int, name: str, where: str, what: str):
        v = np.asarray(v, dtype=np.float64)
        f = np.asarray(f, dtype=np.int64).reshape(-1, 3)
        if len(f) == 0 or len(v) == 0:
            raise SceneError(f"{self.ctx.source}: {where}: {what}: the mesh is empty "
                             f"({len(v)} vertices, {len(f)} triangles)")
        if not np.all(np.isfinite(v)):
            bad = int(np.flatnonzero(~np.all(np.isfinite(v), axis=1))[0])
            raise SceneError(f"{self.ctx.source}: {where}: {what}: non-finite vertex {bad}: {v[bad].tolist()}")
        if f.min() < 0 or f.max() >= len(v):
            raise SceneError(f"{self.ctx.source}: {where}: {what}: face index {int(f.max())} out of range "
                             f"(0..{len(v) - 1})")
        keep = ~zero_area(v, f)
        dropped = int(np.count_nonzero(~keep))
        if dropped:
            log.warning("%s: %s: %s: dropped %d degenerate (zero-area) triangles of %d",
                        self.ctx.source, where, what, dropped, len(f))
            f = f[keep]
            if len(f) == 0:
                raise SceneError(f"{self.ctx.source}: {where}: {what}: the mesh is empty "
                                 f"(all {dropped} triangles have zero area)")
        self.object_faces.append((name, sum(len(x) for x in self.faces), len(f)))
        self.vertices.append(v)
        self.faces.append(f + self.n_vertices)
        self.normals.append(np.zeros_like(v) if n is None else np.asarray(n, dtype=np.float64))
        self.uv.append(np.zeros((len(v), 2)) if uv is None else np.asarray(uv, dtype=np.float64))
        self.face_material.append(np.full(len(f), material, dtype=np.int32))
        self.n_vertices += len(v)


def zero_area(vertices, faces) -> np.ndarray:
    """(M,) bool: triangles whose area is zero by their own vertices, in float64.

    Twice the area is |e1 x e2| for the two edges at the vertex opposite the longest edge
    (the most accurate choice); a triangle is zero-area when that is within float64
    rounding of zero, |e1 x e2| <= 16 eps |e1| |e2|: a repeated vertex, collinear
    vertices, or a height below float64's resolution at the triangle's own size. Only
    the triangle's own vertices enter: the size or position of the rest
    of the mesh does not (a far vertex at 1e15 m leaves the ordinary triangles alone)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    p = v[f]                                                   # (M, 3 vertices, 3)
    with np.errstate(over="ignore", invalid="ignore"):
        opposite = np.linalg.norm(p[:, [1, 2, 0]] - p[:, [2, 0, 1]], axis=2)   # edge opposite vertex k
        k = np.argmax(opposite, axis=1)
        rows = np.arange(len(f))
        apex = p[rows, k]
        e1, e2 = p[rows, (k + 1) % 3] - apex, p[rows, (k + 2) % 3] - apex
        area2 = np.linalg.norm(np.cross(e1, e2), axis=1)
        bound = 16 * np.finfo(np.float64).eps * np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1)
    return ~(area2 > bound)


def _rotation(ctx: _Ctx, o: dict, where: str) -> np.ndarray:
    r = o.get("rotate_deg")
    if r is None:
        return np.eye(3)
    if isinstance(r, dict):
        sub = f"{where} rotate_deg"
        ctx.unknown(r, {"axis", "angle"}, sub)
        axis = ctx.vector(r, "axis", sub)
        if not np.linalg.norm(axis) > 0:
            raise ctx.error(sub, "axis", r["axis"], "must not be the zero vector")
        return _axis_angle(axis / np.linalg.norm(axis), math.radians(ctx.number(r, "angle", sub)))
    rx, ry, rz = (math.radians(a) for a in ctx.vector(o, "rotate_deg", where))
    ex, ey, ez = np.eye(3)
    return _axis_angle(ez, rz) @ _axis_angle(ey, ry) @ _axis_angle(ex, rx)


def _axis_angle(k: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues: rotation by angle (radians) about unit axis k, right-hand rule."""
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * kx + (1 - math.cos(angle)) * kx @ kx


def object_transform(ctx: _Ctx, o: dict, where: str) -> np.ndarray:
    """4x4 world-from-local matrix of an [[object]]: its matrix, or T R S."""
    if "matrix" in o:
        others = [k for k in ("translate", "rotate_deg", "scale") if k in o]
        if others:
            raise ctx.error(where, "matrix", o["matrix"], f"cannot be combined with {', '.join(others)}")
        m = o["matrix"]
        ok = (isinstance(m, list) and len(m) == 4 and all(
            isinstance(r, list) and len(r) == 4 and all(
                isinstance(x, (int, float)) and not isinstance(x, bool) for x in r) for r in m))
        if not ok:
            raise ctx.error(where, "matrix", m, "must be 4 rows of 4 numbers")
        a = np.array(m, dtype=np.float64)
        if not np.all(np.isfinite(a)):
            raise ctx.error(where, "matrix", m, "must be finite")
        if not np.allclose(a[3], [0, 0, 0, 1]):
            raise ctx.error(where, "matrix", m, "last row must be [0, 0, 0, 1] (affine)")
    else:
        s = o.get("scale", 1.0)
        if isinstance(s, (int, float)) and not isinstance(s, bool):
            s = ctx.number(o, "scale", where, default=1.0) * np.ones(3)
        else:
            s = ctx.vector(o, "scale", where)
        a = np.eye(4)
        a[:3, :3] = _rotation(ctx, o, where) @ np.diag(s)
        a[:3, 3] = ctx.vector(o, "translate", where, default=[0.0, 0.0, 0.0])
    if abs(np.linalg.det(a[:3, :3])) < 1e-300 or not np.isfinite(np.linalg.det(a[:3, :3])):
        raise ctx.error(where, "matrix" if "matrix" in o else "scale", o.get("matrix", o.get("scale")),
                        "the transform is singular")
    return a


def _transform(m: np.ndarray, v, f, n, flip: bool):
    v = v @ m[:3, :3].T + m[:3, 3]
    f = np.asarray(f).copy()
    if n is not None:
        n = n @ np.linalg.inv(m[:3, :3])   # (M^-T n) as row vectors
        norm = np.linalg.norm(n, axis=1, keepdims=True)
        n = np.where(norm > 0, n / np.where(norm > 0, norm, 1), 0.0)
    if (np.linalg.det(m[:3, :3]) < 0) != flip:
        f = f[:, [0, 2, 1]]
    if flip and n is not None:
        n = -n
    return v, f, n


def _recording_resolver(path: Path, assets: list):
    """trimesh's file resolver for a mesh file, noting in `assets` every file trimesh looks for
    on its own (an OBJ's MTL and textures, a glTF's buffers and images), found or not: what the
    scene's cache entry must check besides the files the scene names (retinacl.scene_cache)."""
    import os

    from trimesh.resolvers import FilePathResolver

    class Recording(FilePathResolver):
        def get(self, name):
            # the places trimesh's FilePathResolver.get tries, in its order
            for candidate in dict.fromkeys((name.strip(), name.strip().lstrip("/"), os.path.split(name)[-1])):
                assets.append(Path(os.path.normpath(os.path.join(self.parent, candidate))))
            return super().get(name)

        def namespaced(self, namespace):
            return Recording(os.path.join(self.parent, namespace))

    return Recording(str(path))


def _load_mesh_file(ctx: _Ctx, path: Path, where: str, value):
    """[(mesh, 4x4 file-from-mesh transform)] for the meshes in a file (glTF and OBJ
    files may hold several, placed by the file's scene graph)."""
    import trimesh

    try:
        loaded = trimesh.load(str(path), force="scene", process=False,
                              resolver=_recording_resolver(path, ctx.assets))
    except Exception as exc:
        raise ctx.error(where, "file", value, f"trimesh cannot read it: {exc}") from exc
    # Not Scene.dump(): it re-creates the meshes and loses the file's vertex normals.
    meshes = []
    for node in loaded.graph.nodes_geometry:
        transform, geometry = loaded.graph[node]
        g = loaded.geometry.get(geometry)
        if isinstance(g, trimesh.Trimesh):
            meshes.append((g, np.asarray(transform, dtype=np.float64)))
    if not meshes or all(len(g.faces) == 0 for g, _ in meshes):
        raise ctx.error(where, "file", value, "the mesh is empty (no triangles)")
    return meshes


def _add_object(b: _Builder, o: dict, where: str) -> None:
    ctx = b.ctx
    if not isinstance(o, dict):
        raise SceneError(f"{ctx.source}: {where} must be a table, got {o!r}")
    kind = ctx.need(o, "type", where)
    if kind not in SHAPE_KEYS:
        raise ctx.error(where, "type", kind, f"must be one of {', '.join(SHAPE_KEYS)}")
    ctx.unknown(o, OBJECT_KEYS | SHAPE_KEYS[kind], where)
    name = o.get("name", f"{kind}_{where.rsplit('#', 1)[-1]}")
    if not isinstance(name, str):
        raise ctx.error(where, "name", name, "must be a string")
    m = object_transform(ctx, o, where)
    flip = ctx.boolean(o, "flip_normals", where, False)
    material = b.material_by_name(o["material"], where) if "material" in o else None

    if kind != "mesh":
        if material is None:
            raise SceneError(f"{ctx.source}: {where}: missing key 'material'")
        if kind == "quad":
            args = (ctx.vector(o, "size", where, n=2, default=[1.0, 1.0], positive=True),)
        elif kind == "box":
            args = (ctx.vector(o, "size", where, default=[1.0, 1.0, 1.0], positive=True),)
        elif kind == "disk":
            args = (ctx.number(o, "radius", where, default=1.0, positive=True),
                    ctx.integer(o, "segments", where, 64, 3))
        else:
            args = (ctx.number(o, "radius", where, default=1.0, positive=True),
                    ctx.integer(o, "segments", where, 64, 3), ctx.integer(o, "rings", where, 32, 2))
        v, f, n, uv = primitives.PRIMITIVES[kind](*args)
        v, f, n = _transform(m, v, f, n, flip)
        b.add_geometry(v, f, n, uv, material, name, where, kind)
        return

    value = ctx.need(o, "file", where)
    path = ctx.asset(where, "file", value)
    if "name" not in o:
        name = path.stem
    what = f"file {value!r}"
    for i, (g, node_transform) in enumerate(_load_mesh_file(ctx, path, where, value)):
        v = np.asarray(g.vertices, dtype=np.float64)
        if not np.all(np.isfinite(v)):
            bad = int(np.flatnonzero(~np.all(np.isfinite(v), axis=1))[0])
            raise ctx.error(where, "file", value, f"non-finite vertex {bad}: {v[bad].tolist()}")
        n = None
        if "vertex_normals" in g._cache:
            n = np.asarray(g.vertex_normals, dtype=np.float64)
            n = np.where(np.isfinite(n), n, 0.0)
        uv = getattr(g.visual, "uv", None)
        if uv is not None:
            uv = np.asarray(uv, dtype=np.float64)
            if len(uv) != len(v):
                uv = None
            elif not np.all(np.isfinite(uv)):
                raise ctx.error(where, "file", value, "non-finite texture coordinates")
        mat = material
        if mat is None:
            mat = b.file_material(g, name, i)
            if mat is None:
                raise SceneError(f"{ctx.source}: {where}: missing key 'material' "
                                 f"(file {value!r} carries no material)")
        vw, f, nw = _transform(m @ node_transform, v, np.asarray(g.faces), n, flip)
        b.add_geometry(vw, f, nw, uv, mat, name if i == 0 else f"{name}.{i}", where, what)


def _lights(ctx: _Ctx, data: list) -> tuple[np.ndarray, list]:
    """(float64 light records, per light its spectrum or None)."""
    dt = np.dtype([(k, np.float64, (3,)) for k in ("position", "direction", "intensity")] + [("kind", np.int32)])
    out = np.zeros(len(data), dtype=dt)
    spectra = []
    for i, li in enumerate(data):
        where = f"[[light]] #{i + 1}"
        if not isinstance(li, dict):
            raise SceneError(f"{ctx.source}: {where} must be a table, got {li!r}")
        kind = ctx.need(li, "type", where)
        if kind not in LIGHT_KEYS:
            raise ctx.error(where, "type", kind, f"must be one of {', '.join(LIGHT_KEYS)}")
        ctx.unknown(li, LIGHT_KEYS[kind], where)
        if kind == "point":
            out[i]["kind"] = LIGHT_POINT
            out[i]["position"] = ctx.vector(li, "position", where)
            c = parse_colour(ctx, li, "intensity", where, "emission", default=1.0)
        else:
            d = ctx.vector(li, "direction", where)
            if not np.linalg.norm(d) > 0:
                raise ctx.error(where, "direction", li["direction"], "must not be the zero vector")
            out[i]["kind"] = LIGHT_DIRECTIONAL
            out[i]["direction"] = d / np.linalg.norm(d)
            c = parse_colour(ctx, li, "irradiance", where, "emission", default=1.0)
        out[i]["intensity"] = c.rgb
        spectra.append(c.spectrum)
    return out, spectra


def _eye(ctx: _Ctx, e: dict) -> EyePose:
    where = "[eye]"
    ctx.unknown(e, EYE_KEYS, where)
    position = ctx.vector(e, "position", where)
    look_at = ctx.vector(e, "look_at", where)
    up = ctx.vector(e, "up", where, default=[0.0, 1.0, 0.0])
    sight = look_at - position
    if not np.linalg.norm(sight) > 0:
        raise ctx.error(where, "look_at", e["look_at"], f"equals 'position' {e['position']!r}; "
                        "the line of sight is undefined")
    sight = sight / np.linalg.norm(sight)
    if not np.linalg.norm(np.cross(up, sight)) > 1e-9 * max(np.linalg.norm(up), 1e-300):
        raise ctx.error(where, "up", e.get("up", [0.0, 1.0, 0.0]),
                        "is zero or parallel to the line of sight (look_at - position)")
    fix = None
    if "fixation_distance_m" in e:
        fix = ctx.number(e, "fixation_distance_m", where, positive=True, allow_inf=True)
    from .media import MediaError, check_age, check_macular

    media = {}
    for key, check in (("age_years", check_age), ("macular_density", check_macular)):
        if key in e:
            v = e[key]
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ctx.error(where, key, v, "must be a number")
            try:
                media[key] = check(v, where=f"key {key!r} =")
            except MediaError as exc:
                raise SceneError(f"{ctx.source}: {where}: {exc}") from None
    return EyePose(position, look_at, up, fix, **media)


def from_dict(data: dict, base_dir: str | Path | None = None, source: str = "<dict>",
              default_name: str = "scene", assets: list | None = None) -> Scene:
    """Build a :class:`Scene` from a dict with the TOML schema (asset paths relative to
    ``base_dir``, default the working directory); the Path of every asset file it opens is
    appended to `assets` when given."""
    import copy

    ctx = _Ctx(source, Path(base_dir) if base_dir is not None else Path.cwd(), assets)
    ctx.unknown(data, TOP_KEYS, "top level")
    s = data.get("scene", {})
    ctx.unknown(s, SCENE_KEYS, "[scene]")
    name = s.get("name", default_name)
    if not isinstance(name, str):
        raise ctx.error("[scene]", "name", name, "must be a string")
    units = s.get("units", "relative")
    if units not in UNITS:
        raise ctx.error("[scene]", "units", units, f"must be one of {', '.join(map(repr, UNITS))}")
    background = parse_colour(ctx, s, "background", "[scene]", "emission") if "background" in s else None
    eye = _eye(ctx, ctx.need(data, "eye", "top level"))

    b = _Builder(ctx)
    for kind, items in (("material", data.get("material", [])), ("object", data.get("object", [])),
                        ("light", data.get("light", []))):
        if not isinstance(items, list):
            raise SceneError(f"{source}: top level: key {kind!r} must be an array of tables "
                             f"([[{kind}]]), got {items!r}")
    for i, m in enumerate(data.get("material", [])):
        if not isinstance(m, dict):
            raise SceneError(f"{source}: [[material]] #{i + 1} must be a table, got {m!r}")
        b.add_material(m, f"[[material]] #{i + 1} ({m.get('name', '?')!r})")
    for i, o in enumerate(data.get("object", [])):
        _add_object(b, o, f"[[object]] #{i + 1}")
    lights, light_spectra = _lights(ctx, data.get("light", []))

    if b.vertices:
        vertices = np.vstack(b.vertices)
        faces = np.vstack(b.faces).astype(np.int32)
        normals = np.vstack(b.normals)
        uv = np.vstack(b.uv)
        face_material = np.concatenate(b.face_material)
    else:
        vertices, faces = np.zeros((0, 3)), np.zeros((0, 3), np.int32)
        normals, uv, face_material = np.zeros((0, 3)), np.zeros((0, 2)), np.zeros(0, np.int32)
    return Scene(name=name, units=units, source=source, vertices=vertices, faces=faces,
                 face_material=face_material, normals=normals, uv=uv, materials=b.materials,
                 textures=b.textures, lights=lights, background=background.rgb if background else None, eye=eye,
                 spec=copy.deepcopy(data), object_faces=b.object_faces, light_spectra=light_spectra,
                 background_spectrum=background.spectrum if background else None)


# ---------------------------------------------------------------- TOML writing
def _toml_key(k: str) -> str:
    if k and all(c.isalnum() or c in "_-" for c in k):
        return k
    return _toml_string(k)


def _toml_string(s: str) -> str:
    # JSON string escapes (\" \\ \n \t \uXXXX) are valid TOML basic-string escapes.
    return json.dumps(s, ensure_ascii=False)


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)   # shortest round-tripping form; always has '.' or 'e'
    if isinstance(v, str):
        return _toml_string(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + " }"
    if isinstance(v, np.generic):
        return _toml_value(v.item())
    if isinstance(v, np.ndarray):
        return _toml_value(v.tolist())
    raise TypeError(f"cannot write {v!r} ({type(v).__name__}) as TOML")


def _table_body(d: dict) -> list[str]:
    return [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in d.items()]


def to_toml(data: dict) -> str:
    """Write a scene dict as TOML (tables, arrays of tables, inline tables, arrays).

    The subset emitted is what the scene schema uses; ``tomllib.loads`` of the result
    equals ``data``."""
    lines: list[str] = []
    scalars = {k: v for k, v in data.items()
               if not isinstance(v, dict) and not (isinstance(v, list) and v and all(isinstance(x, dict) for x in v))}
    lines += _table_body(scalars)
    for k, v in data.items():
        if k in scalars:
            continue
        if isinstance(v, dict):
            lines += ["", f"[{_toml_key(k)}]"] + _table_body(v)
        else:
            for item in v:
                lines += ["", f"[[{_toml_key(k)}]]"] + _table_body(item)
    return "\n".join(lines).lstrip("\n") + "\n"


def save_scene(data: dict | Scene, path: str | Path) -> Path:
    """Write a scene (dict or loaded Scene) to a TOML file."""
    if isinstance(data, Scene):
        data = data.to_dict()
    path = Path(path)
    path.write_text(to_toml(data))
    return path
