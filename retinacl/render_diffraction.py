"""Render stage for diffraction (issue 10 item 3): whether this render needs it, and the
PSF-kick tables for the retina and object distances the image covers (kernel side:
kernels/render_diffraction.cl, macro HAVE_DIFFRACTION).

The estimator (retinacl/psf_kick.py's docstring): a kicked sample of retina point p draws an
offset delta from the wave PSF of p's zone, band and object vergence and traces ONE chief ray
from q = p - delta, weighed by G(p), the passing set's projected solid angle; the PSF already
holds the aberrations, so the pupil sample is not used. The kernel takes G(p) from the
passing-pupil table (the same A(p) the pupil samples' weights average to), so a uniform
radiance field renders exactly the same irradiance with diffraction on as off.

Steps, all before any kernel runs (so every bad input is reported before rendering):
1. the image's eccentricities: chief-ray fields of a lattice of film points (the pixel
   filter's reach included) and its Nyquist frequency in cycles per degree at the centre;
2. zones: fields ZONE_STEP_DEG apart bracketing those eccentricities (even for a small image:
   a zone's PSF is referred to its chief-ray point, and its centroid offset there (coma) grows
   with the field; the mixture of two zones interpolates it, one zone would shift every pixel's
   PSF by that zone's offset in the pixel's own frame - measured: a point image 0.03 deg across
   with one zone at 0.015 deg lost 1.5 % of its encircled energy); the rule
   (retinacl.diffraction, cached per eye configuration, field and frequency limit) at each zone,
   with the MTF compared up to min(60 c/deg, the Nyquist frequency); diffraction is on where it
   matters at some zone (or when forced), and the zones kept are the smallest run holding every
   zone where it matters (forced: every zone whose FFT PSF can be computed);
3. object vergences: from 0 (the background, far objects) to 1 / the scene's nearest distance
   from the eye, nodes 0.2 waves of peak defocus apart (retinacl.diffraction.vergence_nodes),
   cut to the band about focus where diffraction matters (vergence_band) when they would be
   more than MAX_VERGENCE_NODES; one node at the middle when the whole scene lies within
   SINGLE_VERGENCE_FRACTION of a node step (0.05 waves of peak defocus: distant scenes), which
   skips the kernel's depth probe and reweighting;
4. the tables (retinacl.psf_kick.kick_tables, cached per zone on disk).
Where the tables do not cover (retina points outside the zones, object vergences outside the
nodes) the kernel samples the pupil as without diffraction: the rule says that is within its
tolerance there.

Wavelength bands: one band at the model's wavelength (its design wavelength, or the one it was
configured at). The kernel's kick takes a band index per lane, so the spectral renderer will pass
each lane's band; `plan` takes the band wavelengths for that.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from .resources import cache_dir

LATTICE = 33               # film points per axis whose eccentricities bound the image's
MAX_VERGENCE_NODES = 8     # more nodes over the scene's depth: cut them to the band where diffraction matters
SINGLE_VERGENCE_FRACTION = 0.25   # a scene within this fraction of a node step (0.05 waves of defocus): one node


class DiffractionError(ValueError):
    """Bad input for the diffraction stage (says what to change)."""


@dataclass
class DiffractionPlan:
    """The stage's outcome: on/off and why, and (on) the tables and their kernel data."""
    on: bool
    reason: str
    forced: bool
    wavelengths_nm: list
    max_cpd: float
    image_fields_deg: tuple                 # (min, max) chief-ray field over the image
    zone_rows: list = field(default_factory=list)   # (field, rule row) per zone evaluated
    tables: object | None = None            # psf_kick.KickTables
    not_covered: str = ""
    rule_seconds: float = 0.0
    tables_seconds: float = 0.0

    def kernel_args(self, buf) -> list:
        """The HAVE_DIFFRACTION arguments of render_pass (header, data); `buf` makes a read-only buffer."""
        if not self.on:
            return []
        h, data = self.tables.device_arrays()
        return [buf(np.array([h])), buf(data)]

    def metadata(self) -> dict:
        def finite(x):      # strict JSON: an off plan that judged no image has no numbers (None, not NaN)
            return float(x) if x is not None and np.isfinite(x) else None

        out = {"on": self.on, "forced": self.forced, "reason": self.reason, "wavelengths_nm": [float(x) for x in self.wavelengths_nm],
               "max_cpd": finite(self.max_cpd), "image_fields_deg": [finite(x) for x in self.image_fields_deg],
               "rule_seconds": self.rule_seconds}
        if self.on:
            t = self.tables
            out.update({"zones_deg": [float(x) for x in t.fields_deg], "vergences_D": [float(x) for x in t.vergences_D],
                        "table_size": int(t.size), "table_bytes": int(t.nbytes), "tables_seconds": self.tables_seconds,
                        "not_covered": self.not_covered,
                        "method": "wave-PSF kick: per sample an offset from the FFT wave PSF of the retina point's "
                                  "zone and object vergence, one chief ray from the offset point (retinacl/psf_kick.py)"})
        return out


def image_fields(proj, reach_px: float = 2.0):
    """(min, max) chief-ray field (deg) over the film, its filter's reach included, and the
    Nyquist frequency (cycles per degree) at the image centre."""
    (f_min, f_max), nyquist, _ = _lattice(proj, reach_px)
    return (f_min, f_max), nyquist


def _lattice(proj, reach_px: float = 2.0):
    """((min, max) field, Nyquist c/deg, the lattice's retina points on the retina)."""
    w, h = proj.width, proj.height
    x = np.linspace(-reach_px, w + reach_px, LATTICE)
    y = np.linspace(-reach_px, h + reach_px, LATTICE)
    pix = np.stack(np.meshgrid(x, y), -1).reshape(-1, 2)
    pix = np.concatenate([pix, [[0.5 * w, 0.5 * h]]])
    points, _, status = proj.retina_points(pix)
    ok = status == 0
    if not ok.any():
        raise DiffractionError("the image covers no retina point: nothing for diffraction to act on")
    ecc = proj.geometry.eccentricity_deg(points[ok])
    keep = np.isfinite(ecc)
    # Nyquist: 1 / (2 x the smaller angle between the chief-ray directions of neighbouring pixels)
    mid = np.array([0.5 * w, 0.5 * h])
    pts, _, st = proj.retina_points(np.array([mid - [0.5, 0], mid + [0.5, 0], mid - [0, 0.5], mid + [0, 0.5]]))
    d = proj.geometry.direction_of_point(pts)
    ang = [math.degrees(math.acos(float(np.clip(d[i] @ d[i + 1], -1, 1)))) for i in (0, 2)]
    ang = [a for a, s in zip(ang, (st[0] | st[1], st[2] | st[3])) if s == 0 and a > 0]
    nyquist = 0.5 / min(ang) if ang else math.inf
    return (float(ecc[keep].min()), float(ecc[keep].max())), nyquist, points[ok][keep]


def image_vergences(proj, scene):
    """(lo, hi) object vergences (D) the image sees: 1 / the distance along the chief rays of a
    lattice of film points (from the paraxial entrance pupil's centre into the scene, its BVH),
    0 where they miss into a background that is not black; None when they see nothing that
    shines (a black background only). Cached on disk (cache_dir("depth_probe"), _DepthProbe):
    a warm render reads it in ~1 ms instead of building the BVH and the BVH program (~40 ms)."""
    probe = _depth_probe(proj, scene)
    if probe.vergences is _UNKNOWN:
        probe.vergences = probe.cast()
        probe.write()
    return probe.vergences


def depth_probe_seen(scene, model) -> bool:
    """Whether the disk cache holds a depth probe of this scene seen by this eye (_probe_group)
    for some film: known before the film is made."""
    return any(cache_dir("depth_probe").glob(f"{_probe_group(scene, model)}-*.npz"))


def depth_probe_will_cast(proj, scene) -> bool:
    """Whether image_vergences(proj, scene) will cast through the BVH: not when its answer was
    read from the disk cache, nor for an image that covers no retina point (it raises
    DiffractionError)."""
    try:
        return _depth_probe(proj, scene).vergences is _UNKNOWN
    except DiffractionError:
        return False


_UNKNOWN = object()
PROBE_VERSION = 1     # of what _DepthProbe stores (part of its key)


def _shines(background) -> bool:
    return background is not None and float(np.max(background)) > 0


def _probe_group(scene, model) -> str:
    """The first parts of the probe's key: the scene (its triangles, whether its background
    shines, the device the cast runs on (bvh.intersect's default) and the source of the BVH
    kernels; kept for the last scene: a render asks up to three times), then the eye's optics
    (its surfaces but the retina: a flat retina sees through the same eye)."""
    import hashlib

    from .device import get_context
    from .resources import kernels_dir

    if not (_LAST_SCENE_KEY and _LAST_SCENE_KEY[0] is scene):
        info = get_context()[2]
        h = hashlib.sha1(f"depth probe v{PROBE_VERSION} {info.name} [{info.platform}] {_shines(scene.background)}"
                         .encode())
        for a in (scene.vertices, scene.faces):
            a = np.ascontiguousarray(a)
            h.update(f"{a.dtype} {a.shape}".encode() + a.tobytes())
        for f in sorted(kernels_dir().glob("*.cl")):    # the BVH kernels and what they include
            h.update(f.name.encode() + f.read_bytes())
        _LAST_SCENE_KEY[:] = [scene, h.hexdigest()[:24]]
    optics = hashlib.sha1(model.surface_array(float64=True)[:-1].tobytes()).hexdigest()[:16]
    return f"{_LAST_SCENE_KEY[1]}-{optics}"


_LAST_SCENE_KEY: list = []     # [scene, its key]


class _DepthProbe:
    """The depth probe's chief rays in scene space and its cache entry, read when there. The key
    holds everything the answer depends on: its group (_probe_group: the scene, the eye), then
    the rays (the lattice of film points, the fixating pose, the entrance pupil)."""

    def __init__(self, proj, scene):
        import hashlib

        from .fixation import fixating_pose
        from .paraxial import analyse
        from .scene import eye_to_scene

        self.scene = scene
        self.background = _shines(scene.background)
        points = _lattice(proj)[2]
        pose = fixating_pose(scene.eye, proj.geometry.model)    # the pose the kernel renders with (fixation.py)
        ep = np.array([0.0, 0.0, analyse(proj.geometry.model).entrance_pupil.z_mm])
        self.origin = eye_to_scene(pose, ep)
        d = eye_to_scene(pose, proj.geometry.direction_of_point(points), direction=True)
        self.directions = d / np.linalg.norm(d, axis=-1, keepdims=True)
        h = hashlib.sha1()
        for a in (self.origin, self.directions):
            h.update(f"{a.dtype} {a.shape}".encode() + np.ascontiguousarray(a).tobytes())
        self.path = cache_dir("depth_probe") / f"{_probe_group(scene, proj.geometry.model)}-{h.hexdigest()[:24]}.npz"
        self.vergences = self._read()

    def cast(self):
        """The answer, cast through the scene's BVH on the default device."""
        from .bvh import build_bvh, intersect

        v = []
        if len(self.scene.faces):
            d = self.directions
            hits = intersect(build_bvh(self.scene.vertices, self.scene.faces), np.broadcast_to(self.origin, d.shape), d)
            t = np.asarray(hits["t"], np.float64)
            hit = np.isfinite(t) & (t > 0)
            v = list(1.0 / t[hit])
            if self.background and not hit.all():
                v.append(0.0)
        elif self.background:
            v = [0.0]
        return (float(min(v)), float(max(v))) if v else None

    def _read(self):
        """The cached answer, or _UNKNOWN (no entry, or an unreadable one: removed, retinacl.cache)."""
        from . import cache

        arrays = cache.load_npz(self.path, ("vergences",))
        if arrays is None:
            return _UNKNOWN
        v = arrays["vergences"]
        if v.shape not in ((0,), (2,)) or v.dtype != np.float64:
            cache.discard(self.path, f"vergences of shape {v.shape} and dtype {v.dtype}")
            return _UNKNOWN
        return (float(v[0]), float(v[1])) if len(v) else None

    def write(self):
        from . import cache

        cache.save_npz(self.path, vergences=np.array(self.vergences or [], np.float64))


def _depth_probe(proj, scene) -> _DepthProbe:
    """The probe of this film and scene: the rule and the plan of one render (and the prebuild's
    check) ask for the same objects, so the last one is kept."""
    if not (_LAST_PROBE and _LAST_PROBE[0] is proj and _LAST_PROBE[1] is scene):
        _LAST_PROBE[:] = [proj, scene, _DepthProbe(proj, scene)]
    return _LAST_PROBE[2]


_LAST_PROBE: list = []     # [projection, scene, _DepthProbe] of the last render


def zone_fields(f_min: float, f_max: float, max_field: float) -> np.ndarray:
    """Zone fields bracketing [f_min, f_max] (retinacl.diffraction.ZONE_STEP_DEG apart: the mixture
    between neighbouring zones errs by <= 0.012 in MTF), within the chief-ray table."""
    from .diffraction import ZONE_STEP_DEG as step

    lo = step * math.floor(f_min / step + 1e-9)
    hi = min(step * math.ceil(f_max / step - 1e-9), max_field)
    fields = np.arange(lo, hi + 1e-9, step)
    if fields[-1] < hi - 1e-9:
        fields = np.append(fields, hi)
    return fields


def _zone_rows(model, proj, vergences, wavelength_nm):
    """(fields, rows, (f_min, f_max), max_cpd): the rule's row (diffraction.zone_rule, cached) at
    every zone field of the image, at the vergence the image sees nearest the eye's focus (the
    focus itself when it lies within `vergences`, (lo, hi) D)."""
    from . import diffraction as rule

    (f_min, f_max), nyquist = image_fields(proj)
    max_cpd = float(min(rule.DEFAULT_MAX_CPD, nyquist))
    fields = zone_fields(f_min, f_max, proj.geometry.chief_rays.max_field_deg)
    v0 = rule.focus_vergence(model, wavelength_nm)
    lo, hi = vergences
    V = None if lo - 1e-3 <= v0 <= hi + 1e-3 else round(min(max(v0, lo), hi), 2)   # to 0.01 D: shared cache rows
    # The image's rows as a set, besides each zone's own cache entry: a render asks twice (the
    # effect's rule, then the plan), the second time answered from memory; a warm render's first
    # ask reads one entry instead of the zones' seven (with their keys, ~5 ms -> ~1.5 ms).
    lam = float(model.wavelength_nm if wavelength_nm is None else wavelength_nm)   # the rule passes None, the plan its band
    key = (model.surface_array(float64=True).tobytes(), model.source, lam, tuple(fields), max_cpd, V,
           rule.MTF_TOLERANCE, rule.EE50_TOLERANCE, rule.COARSE_FRACTION)
    if _LAST_ROWS and _LAST_ROWS[0] == key:
        rows = _LAST_ROWS[1]
    else:
        rows = _cached_rows(key, lambda: [(float(f), rule.zone_rule(model, float(f), wavelength_nm, max_cpd, V))
                                          for f in fields])
        _LAST_ROWS[:] = [key, rows]
    return fields, [(f, dict(r)) for f, r in rows], (f_min, f_max), max_cpd


_LAST_ROWS: list = []      # [key, rows] of the last _zone_rows


def _cached_rows(key: tuple, build) -> list:
    """The rows of _zone_rows' `key` from their cache entry (cache_dir("diffraction_rows"),
    retinacl.cache: keyed also by the rule's version and the source behind a row), else build()."""
    import hashlib

    from . import cache
    from . import diffraction as rule

    h = hashlib.sha1(key[0])
    h.update(repr((key[1:], rule.RULE_VERSION, rule._source_fingerprint())).encode())
    rows, _ = cache.load_or_build_json(cache_dir("diffraction_rows") / f"{h.hexdigest()[:24]}.npz", build)
    return [(float(f), dict(r)) for f, r in rows]


def _not_applicable(model, scene):
    """Why the rule is off before looking at the image (None: it must look)."""
    asym = model.asymmetry()
    if asym is not None:
        name, key, value = asym
        return (f"the PSF-kick tables need a rotationally symmetric eye ([[surface]] {name!r} key {key!r} = "
                f"{value!r})")
    if scene is None or len(scene.faces) == 0:
        return "the scene has no geometry: its image is a uniform field, which diffraction leaves as it is"
    return None


def rule(model, proj, scene, wavelength_nm=None) -> tuple[bool, str]:
    """The effect's rule for this image (retinacl.effects' "diffraction"): on where the geometric
    PSF differs from the wave PSF beyond tolerance (retinacl.diffraction) at some zone of the image's
    eccentricities, up to its Nyquist frequency; off for an asymmetric eye (the tables need
    rotational symmetry) and a scene without geometry (a uniform field). Each zone's verdict is
    cached in memory and on disk per eye configuration, field and frequency limit: the first render
    of a configuration pays ~0.07-0.2 s per zone (2 deg apart) where the image resolves enough to
    need the PSFs, later ones ~1 ms."""
    from . import diffraction as rule_module

    why = _not_applicable(model, scene)
    if why is not None:
        return False, why
    vergences = image_vergences(proj, scene)
    if vergences is None:
        return False, "the image's chief rays see nothing that shines (a black background)"
    fields, rows, _, max_cpd = _zone_rows(model, proj, vergences, wavelength_nm)
    return rule_module.rule_verdict(model, rows, wavelength_nm, max_cpd)


def plan(model, proj, scene, on: bool, forced: bool = False, wavelengths_nm=None,
         progress: bool = True) -> DiffractionPlan:
    """The tables for this render (module docstring), given the effect's state: off, on by the
    rule (the zones where it matters), or forced on (every zone whose FFT PSF can be computed).
    `model` is the eye configuration the kernel traces (retina included)."""
    from . import diffraction as rule_module
    from .psf_kick import KickTableError, kick_tables, zone_tables
    from .wavefront import FieldError

    lams = [model.wavelength_nm] if wavelengths_nm is None else [float(x) for x in wavelengths_nm]
    if not on:
        return DiffractionPlan(False, "off", forced, lams, math.nan, (math.nan, math.nan))
    for lam in lams:
        model.check_wavelength(lam)     # a band outside the model's dispersion data: ModelError naming it
    asym = model.asymmetry()
    if asym is not None:
        name, key, value = asym
        raise DiffractionError(f"{model.source}: diffraction on: [[surface]] {name!r} key {key!r} = {value!r}: the "
                               f"PSF-kick tables rotate one meridian's PSFs to every azimuth and need a rotationally "
                               f"symmetric eye; render with --effect diffraction=off")
    seen = image_vergences(proj, scene) or (0.0, 0.0)
    dv = rule_module.vergence_step(model, lams[0])
    if seen[1] - seen[0] < SINGLE_VERGENCE_FRACTION * dv:
        vergences = np.array([0.5 * (seen[0] + seen[1])])   # one depth, to a few hundredths of a wave of defocus
    else:      # a node step beyond what the lattice saw on both sides: depths between its rays
        vergences = rule_module.vergence_nodes(model, max(0.0, seen[0] - dv), seen[1] + dv, lams[0])
    v_lo, v_hi = float(vergences[0]), float(vergences[-1])
    t0 = time.perf_counter()
    if not forced:
        fields, rows, (f_min, f_max), max_cpd = _zone_rows(model, proj, seen, lams[0])
        reason = rule_module.rule_verdict(model, rows, lams[0], max_cpd)[1]
        keep = [("skip" not in r) and r["matters"] for _, r in rows]
        computable = ["skip" not in r for _, r in rows]
    else:
        # forced on: every zone whose FFT PSF can be computed at these vergences (built now, read
        # back from the cache below); the rule's rows are not needed
        (f_min, f_max), nyquist = image_fields(proj)
        max_cpd = float(min(rule_module.DEFAULT_MAX_CPD, nyquist))
        fields = zone_fields(f_min, f_max, proj.geometry.chief_rays.max_field_deg)
        rows, reason, computable, errors = [], "on (forced)", [], []
        for f in fields:
            try:
                zone_tables(model, float(f), lams[0], vergences)
                computable.append(True)
            except (KickTableError, FieldError) as exc:
                computable.append(False)
                errors.append(f"{f:g} deg: {exc}")
        keep = computable
    if not any(keep):
        raise DiffractionError(f"{model.source}: diffraction on, but no field of the image ({f_min:.3g} to "
                               f"{f_max:.3g} deg) has an FFT wave PSF"
                               + (f" ({errors[0]})" if forced else "")
                               + "; the geometric PSF is exact there: render with --effect diffraction=off")
    rule_s = time.perf_counter() - t0
    first = keep.index(True)
    last = len(keep) - 1 - keep[::-1].index(True)
    if not all(computable[first:last + 1]):       # a gap the FFT cannot fill: keep the run from the first zone
        last = first + computable[first:].index(False) - 1
    if first == last and len(fields) > 1:         # one table covers every u: give it a neighbour to end at
        if last + 1 < len(fields) and computable[last + 1]:
            last += 1
        elif first > 0 and computable[first - 1]:
            first -= 1
    zones = fields[first:last + 1]
    notes = []
    if first > 0 or last < len(fields) - 1:
        notes.append(f"fields outside {zones[0]:g} to {zones[-1]:g} deg are rendered geometrically"
                     + (" (no FFT PSF there)" if forced else " (the rule: negligible there)"))
    if len(vergences) > MAX_VERGENCE_NODES:
        band = rule_module.vergence_band(model, float(zones[0]), lams[0], max_cpd=max_cpd)
        lo, hi = (0.0, 0.0) if band is None else band
        lo, hi = max(v_lo, lo), min(v_hi, hi)
        vergences = rule_module.vergence_nodes(model, lo, max(lo, hi), lams[0])
        notes.append(f"object vergences outside {lo:.3g} to {max(lo, hi):.3g} D (the image sees {seen[0]:.3g} to "
                     f"{seen[1]:.3g} D) are rendered geometrically (the rule: negligible there)")
    t1 = time.perf_counter()
    try:
        tables = kick_tables(model, zones, lams, vergences, progress=progress)
    except (KickTableError, FieldError) as exc:
        raise DiffractionError(f"diffraction: {exc}") from exc
    plan_ = DiffractionPlan(True, reason, forced, lams, max_cpd, (f_min, f_max), rows, tables, "; ".join(notes),
                            rule_s, time.perf_counter() - t1)
    if progress and notes:
        print(f"retinacl: diffraction: {'; '.join(notes)}", file=sys.stderr)
    return plan_
