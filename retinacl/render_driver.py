"""Render driver: render() runs the stages, each in its own module so that an effect touches
only its stage:

1. settings, scene and eye (here): the eye configured for pupil and accommodation;
2. film (render_film): image size, projection, pixel filter, tiles, host accumulators;
   then the effects (retinacl.effects): each one on or off by its rule or an override,
   decided on the host from the scene, the eye and the film (``explain`` stops here), and
   the diffraction effect's wave-PSF tables (render_diffraction; cached);
3. pupil region (pupil_region): the passing-pupil table of the eye configuration, built
   on the device in a fraction of a second or read from the cache;
4. device scene (render_scene) and the kernel program (the effects' macros);
5. passes (render_passes): launches over tiles and passes, the time budget;
6. finish (render_output): channels and metadata -> RetinalImage.

Each effect touches only its stage: its entry in retinacl.effects (macro, rule), its macro
block in the kernels and, where it needs data on the device, its buffers in stage 4 keyed on
its macro (render_scene: the BVH with HAVE_SCENE, its 8-wide tree for the shadow rays with
HAVE_LIGHTS or HAVE_AREA_LIGHTS, the emitters with HAVE_AREA_LIGHTS, the texels with
HAVE_TEXTURES). The colour effects: the spectral decision is made in stage 1 (it sets the
wavelength the eye is configured at; retinacl.spectral.spectral_rule, the "dispersion"
effect reads it), the wavelength sampler and scene spectra are stage 4 buffers
(render_scene.spectral_kernel_args), the passing-pupil table of a spectral render holds the
set at every wavelength (spectral.containing_region, stage 3), the film holds X, Y, Z, L,
M, S (stage 2) and the finish writes them (render_output); media (media.py) and
interreflection (bounce.py, kernels/bounce.cl with the sampler's "bounce" pairs) are stage
4 buffers and macros. Diffraction is a dimension pair and a step between the pupil
direction and the eye trace (HAVE_DIFFRACTION; its tables at the end of stage 2, retinacl/
render_diffraction.py); adaptive sampling by a noise target a policy of render_passes over
the film's variance (render_noise.py).
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass

import numpy as np

from . import eye as eye_module

DEFAULT_SCENE = "eye_chart_6m"
# The default render frames the whole central chart of the default scene (its rows span
# 0 to 7.3 deg up and 4.6 deg to each side): centre 3.6 deg up, 10 deg wide.
DEFAULT_SCENE_CENTER = (0.0, 3.6)
ON_INTERRUPT = ("raise", "return")
_OTHER_TABLES = {}   # passing-pupil tables of a size other than the default (render(pupil_table=))
RENDER_PROGRAM = ("render.cl", "retina_fields.cl")   # the render pass and the field-angle channels: one build
SAMPLER_DESCRIPTIONS = {
    "stratified": "Owen-scrambled 2-D Sobol' (0,2)-sequence per pixel and dimension pair (footprint, pupil, light), "
                  "blocks of {block} samples, each a (0,m,2)-net, every prefix of 2^k blocks one too; the strata of "
                  "the pairs paired at random (retinacl/sample.py)",
    "blocks": "every block of {block} samples an Owen-scrambled Sobol' net of its own per pixel and dimension pair "
              "(independent blocks: the variance channel is unbiased; no stratification between blocks)",
    "independent": "independent uniform samples (Philox4x32-10), no stratification",
}
VARIANCE_ESTIMATE = ("variance of the pixel's mean luminance from the scatter between its K blocks of {block} "
                     "samples, M2 / (K - 1) / K: unbiased for the 'blocks' and 'independent' samplers, an upper bound "
                     "for 'stratified' (its blocks are stratified against each other: measured tight, 0.9-1.0 of the "
                     "scatter over seeds, where footprint, pupil and light all matter; loose where one pair carries "
                     "the pixel, e.g. the point filter); pixels of one block: the independent-sample value M2 / n^2 "
                     "(an upper bound under stratification)")


def accommodation_for(model, scene, accommodation):
    """Accommodation (D): as asked, else the scene's fixation distance where the model has a law."""
    if accommodation is not None:
        return accommodation
    d = getattr(scene.eye, "fixation_distance_m", None) if scene is not None else None
    if d is None or model.accommodation is None or not math.isfinite(d):
        return None
    a = model.accommodation
    return float(min(max(1.0 / d, a.min_D), a.max_D))


def centre_point_on_retina(model, geometry, pose, point):
    """Retina point (eye mm) of the chief ray of a scene point (m), seen from the entrance
    pupil centre."""
    from . import paraxial
    from .retina import RetinaError, field_of_direction
    from .scene import scene_to_eye

    p_eye = scene_to_eye(pose, np.asarray(point, dtype=np.float64))
    ep = np.array([0.0, 0.0, paraxial.analyse(model).entrance_pupil.z_mm])
    h, v = field_of_direction(p_eye - ep)
    p, _, st = geometry.point_of_field(float(h), float(v))
    if st != 0:
        raise RetinaError(f"center_point {list(point)!r} m is at ({float(h):.2f}, {float(v):.2f}) deg of visual field: "
                          f"its chief ray does not reach the retina")
    return (float(h), float(v)), p


def _check_choice(name, value, choices):
    if value not in choices:
        raise ValueError(f"{name} {value!r}: choose one of {', '.join(map(repr, choices))}")


def render(scene=None, eye="navarro", retina="model", center=None, center_point=None, fov_deg=None,
           fov_mm=None, resolution=256, spp=64, irradiance="exact", pupil=None, accommodation=None, device=None,
           seed=0, time_limit=None, projection="orthographic", progress=True, orientation="upright",
           pixel_filter="box", on_interrupt="raise", tile_pixels=None, effects=None, sampler="stratified", noise=None,
           noise_floor=None, max_spp=None, pupil_table=None, spectral=None, wavelength_nm=None, spectral_range=None,
           wavelength_pdf="xyz", age=None, macular_density=None, interreflection=None, max_bounces=5):
    """Render the retinal image of a scene.

    Parameters (units; default):
        scene: scene name (scenes/NAME.toml), path to a TOML file, or a retinacl.scene.Scene
            (default None: the eye chart at 6 m, ``eye_chart_6m``).
        eye: eye model name (eye_models/NAME.toml), path, or an EyeModel ("navarro").
        retina: "model" (the model's retina) or "flat" (a plane of the same meridional size).
        center: image centre as (h, v) degrees of visual field, right and up, from the optical
            axis (None: the fovea, i.e. the model's visual axis, else (0, 0); for the default
            scene its central chart, 3.6 deg above the line of sight). Give center or
            center_point, not both. An eye with a visual axis fixates the scene's line of sight
            with it (retinacl/fixation.py).
        center_point: image centre as the image of this scene point (x, y, z), metres (None).
        fov_deg: image width in degrees of visual field (None: 10 for the orthographic
            projection, 180 for the equidistant one). Give fov_deg or fov_mm, not both.
        fov_mm: image width on the retina's tangent plane, mm (orthographic only; None).
        resolution: pixels: N (N x N), (width, height) or "WIDTHxHEIGHT" (256).
        spp: samples per pixel (64); rounded up to a power of two below 16, else to a
            multiple of 16 (whole blocks of the sample sequence).
        irradiance: "exact" (seed eq. 2 per sample) or "approx" (eq. 3: the radiance averaged
            over the passing pupil times the paraxial exit pupil's A cos cos / R^2).
        pupil: iris (stop) diameter, mm (None: the model's).
        accommodation: dioptres (None: the scene's fixation distance where the model has an
            accommodation law, else the model's state).
        device: OpenCL device, "P:D" or part of its name (None: RETINACL_DEVICE, else PoCL's CPU).
        seed: integer in [0, 2^64) (0): the same seed gives the same image on every device.
        time_limit: budget in seconds from the call, set-up included (None: no limit). When it
            runs out after a launch, the image so far is returned with complete=False and
            metadata["stopped_by"]; the first launch always runs. A render that finished all
            its samples is complete whatever the time.
        projection: "orthographic" (onto the plane tangent to the retina at the centre, seed
            Figs 3-4) or "equidistant" (degrees of visual field per pixel, for views wider than
            a hemisphere of the retina).
        progress: a progress bar on stderr (True).
        orientation: "upright" (the scene as seen: right is right, up is up; the default) or
            "retinal" (the retina as seen from the pupil: the scene upside down).
        pixel_filter: "box" (the pixel's square, default), "gaussian" (radius 1.5 px, sigma
            0.5), "mitchell" (radius 2, B = C = 1/3) or "point" (every sample at the pixel
            centre: one retina point per pixel).
        sampler: "stratified" (the padded Owen-scrambled Sobol' sequence, default), "blocks"
            (every block of 16 samples scrambled afresh: independent blocks, so the variance
            channel is unbiased, at the cost of the stratification between blocks) or
            "independent" (Philox uniforms, no stratification; for comparison).
        on_interrupt: "raise" (Ctrl-C raises KeyboardInterrupt, nothing is returned; the
            default) or "return" (Ctrl-C returns the image so far, complete=False).
        tile_pixels: pixels per kernel launch (None: 65536).
        effects: {effect name: True/False} overriding the effects' rules (None: every effect
            by its rule; retinacl.effects.NAMES, ``explain`` tells what the rules decide);
            irradiance="approx" is effects={"exact_irradiance": False}, and the effect wins.
        noise: a noise target (None: every pixel gets spp samples): the relative standard error
            every pixel should reach, e.g. 0.005 or "0.5%". Every pixel gets spp samples first
            (at least 32: the estimate is the scatter between blocks of 16), then the pixels
            above the target get more, each continuing its own sequence, until none is above
            it, max_spp or time_limit (retinacl/render_noise.py; metadata["noise"] says what was
            reached).
        noise_floor: the darkest mean the noise target is relative to, as a fraction of the
            white level (the 99.5th percentile of the pixel luminances) (None: 0.1): darker
            pixels are held to the absolute error noise x noise_floor x white.
        max_spp: with noise, the most samples any pixel gets (None: 65536).
        pupil_table: (entries in u, entries in psi) of the passing-pupil table (None: the
            default, retinacl.pupil_region N_U x N_PSI, cached); another size is built for this
            render only (an accuracy knob: `retinacl bench accuracy`; monochrome renders only).
        spectral: True (force a spectral render), False (force monochrome) or None (the rule;
            the same as effects={"dispersion": ...}; retinacl.spectral.spectral_rule: spectral when the scene's light is not
            monochromatic and the model has dispersion data, unless wavelength_nm is given).
        wavelength_nm: render monochrome at this wavelength, nm (the eye's indices there;
            None: the model's design wavelength, or a monochromatic scene's wavelength).
        spectral_range: (low, high) nm of a spectral render's wavelengths (None: 380-780 nm
            within the model's dispersion range); a narrow band renders what that band forms.
        wavelength_pdf: the wavelengths' density, "xyz" (default: proportional to x + y + z),
            "visible" (pbrt-v4), "y" or "uniform" (retinacl/spectral.py).
        age: the eye's age in years, 20-80 (None: the scene's [eye] age_years, else the lens as
            the standard observer's): the lens's transmission relative to the standard
            observer (CIE 170-1, retinacl/media.py).
        macular_density: the macular pigment's peak optical density at 460 nm (None: the
            scene's [eye] macular_density, else as the standard observer's; 0.485 is CIE
            170-1's average eye), falling with eccentricity.
        interreflection: True / False forces light between surfaces on or off; None (default)
            the rule (retinacl.bounce.interreflection_rule: on when lit Lambertian surfaces
            face each other).
        max_bounces: bounces of an interreflection path, 1-16 (5).

    Returns a RetinalImage (irradiance (H, W, 3) float32 in the units of
    metadata["irradiance_quantity"], samples, variance, metadata; pixel <-> visual field
    helpers). Raises ValueError (or a subclass naming the bad value) for bad input, before
    any rendering."""
    from .render_film import TILE_PIXELS

    _check_choice("on_interrupt", on_interrupt, ON_INTERRUPT)
    state = _RenderState(t_start=time.perf_counter())
    colour = dict(spectral=spectral, wavelength_nm=wavelength_nm, spectral_range=spectral_range,
                  wavelength_pdf=wavelength_pdf, age=age, macular_density=macular_density,
                  interreflection=interreflection, max_bounces=max_bounces)
    try:
        return _render(state, scene, eye, retina, center, center_point, fov_deg, fov_mm, resolution, spp, irradiance,
                       pupil, accommodation, device, seed, time_limit, projection, progress, orientation, pixel_filter,
                       TILE_PIXELS if tile_pixels is None else int(tile_pixels), effects, sampler, noise, noise_floor,
                       max_spp, pupil_table, colour)
    except KeyboardInterrupt:
        if on_interrupt == "return" and state.stats is not None:    # rendering had begun (set-up is done)
            return state.finish(complete=False, stopped_by="interrupted (Ctrl-C)")
        raise


def explain(scene=None, eye="navarro", retina="model", center=None, center_point=None, fov_deg=None, fov_mm=None,
            resolution=256, irradiance="exact", pupil=None, accommodation=None, projection="orthographic",
            orientation="upright", effects=None, spectral=None, wavelength_nm=None, spectral_range=None,
            wavelength_pdf="xyz", age=None, macular_density=None, interreflection=None, max_bounces=5):
    """The effects a render with these settings would use (retinacl.effects.EffectSet: each
    effect on or off, forced or by its rule, and why), decided as render() decides them,
    without a device and without rendering. The parameters are render()'s."""
    _check_settings(irradiance, retina, projection, center, center_point, fov_deg, fov_mm)
    colour = dict(spectral=spectral, wavelength_nm=wavelength_nm, spectral_range=spectral_range,
                  wavelength_pdf=wavelength_pdf, age=age, macular_density=macular_density,
                  interreflection=interreflection, max_bounces=max_bounces)
    overrides = colour_overrides(effects, colour)
    sc, model, default_view, cs = _scene_and_eye(scene, eye, accommodation, pupil, colour, overrides)
    proj = _projection(model, sc, retina, center, center_point, fov_deg, fov_mm, resolution, projection, orientation,
                       default_view)
    return _effects(sc, proj, irradiance, overrides, cs)


def _check_settings(irradiance, retina, projection, center, center_point, fov_deg, fov_mm):
    from .render_passes import PROJECTIONS

    _check_choice("irradiance", irradiance, ("exact", "approx"))
    _check_choice("retina", retina, ("model", "flat"))
    _check_choice("projection", projection, tuple(PROJECTIONS))
    if center is not None and center_point is not None:
        raise ValueError(f"center {tuple(center)!r} and center_point {tuple(center_point)!r}: give one image centre, "
                         f"not both")
    if fov_deg is not None and fov_mm is not None:
        raise ValueError(f"fov_deg {fov_deg!r} and fov_mm {fov_mm!r}: give one field of view, not both")
    if center is not None and len(center) != 2:
        raise ValueError(f"center {center!r}: give (h, v) degrees")
    if center_point is not None and len(center_point) != 3:
        raise ValueError(f"center_point {center_point!r}: give (x, y, z) metres")


def colour_overrides(effects, colour) -> dict:
    """The effects overrides with render()'s spectral= and interreflection= folded in (as
    effects={"dispersion": ...} and {"interreflection": ...}); a contradiction is an error."""
    from .effects import EffectError, check_overrides

    out = dict(check_overrides(effects))
    for key, name in (("spectral", "dispersion"), ("interreflection", "interreflection")):
        v = colour[key]
        if v not in (None, True, False):
            raise ValueError(f"{key} {v!r}: give True, False or None (the rule)")
        if v is None:
            continue
        if name in out and out[name] != v:
            raise EffectError(f"{key}={v!r} and effects[{name!r}]={out[name]!r}: give one")
        out[name] = v
    return out


def _scene_and_eye(scene, eye, accommodation, pupil, colour, overrides):
    """Stage 1: (scene, the eye configured for accommodation, pupil and the render's
    wavelength, whether the view is the default one, the colour settings)."""
    from .scene import Scene, load_scene

    sc = scene if isinstance(scene, Scene) else load_scene(scene or DEFAULT_SCENE)
    base = eye if isinstance(eye, eye_module.EyeModel) else eye_module.load(eye)
    model, cs = _colour_settings(sc, base, accommodation, pupil, colour, overrides)
    return sc, model, scene is None, cs


@dataclass
class ColourSettings:
    """What stage 1 decided for colour: the spectral rule's verdict unforced (`rule`) and as
    rendered (`decision`, an override applied), the wavelength sampler, the ocular media,
    the interreflection rule's verdict and the bounce cap (read by retinacl.effects' rules)."""
    rule: object
    decision: object
    sampler: object
    ocular: object
    interreflection: object
    max_bounces: int


def _colour_settings(sc, base, accommodation, pupil, colour, overrides):
    """Stage 1's colour part: the spectral rule (an override applied), the configured eye,
    the wavelength sampler, the media and interreflection settings; every bad value raises
    here, before any work."""
    from . import bounce, media, spectral

    # the options, else the scene's [eye] age_years / macular_density (checked when it loaded)
    age = media.check_age(colour["age"]) if colour["age"] is not None else getattr(sc.eye, "age_years", None)
    macular = (media.check_macular(colour["macular_density"]) if colour["macular_density"] is not None
               else getattr(sc.eye, "macular_density", None))
    max_bounces = bounce.check_max_bounces(colour["max_bounces"])
    if colour["wavelength_pdf"] not in spectral.PDFS:
        raise spectral.SpectralError(f"wavelength_pdf {colour['wavelength_pdf']!r}: choose one of "
                                     f"{', '.join(map(repr, spectral.PDFS))}")
    lam = colour["wavelength_nm"]
    if lam is not None:
        try:
            lam = float(lam)
        except (TypeError, ValueError):
            raise ValueError(f"wavelength_nm {colour['wavelength_nm']!r}: give a wavelength in nm") from None
    rule = spectral.spectral_rule(sc, base, lam)
    forced = overrides.get("dispersion")
    decision = rule if forced is None else spectral.spectral_rule(sc, base, lam, forced)
    model = base.configured(accommodation=accommodation_for(base, sc, accommodation), pupil_mm=pupil,
                            wavelength_nm=decision.wavelength_nm)   # a bad wavelength names file, key, value
    sampler = None
    if decision.spectral:
        rng = spectral.spectral_range(model, colour["spectral_range"])
        sampler = spectral.WavelengthSampler.build(rng, colour["wavelength_pdf"], spectral.index_ratio2(model))
    elif colour["spectral_range"] is not None:
        raise spectral.SpectralError(f"spectral_range {colour['spectral_range']!r}: only for a spectral render "
                                     f"({decision.reason})")
    ocular = media.OcularMedia(age, macular)
    grid = spectral.GRID_LO_NM <= model.wavelength_nm < spectral.GRID_HI_NM
    if ocular.on and overrides.get("media") is not False and not decision.spectral and not grid:
        raise media.MediaError(f"ocular media at {model.wavelength_nm:g} nm: their tables cover "
                               f"{spectral.GRID_LO_NM:g}-{spectral.GRID_HI_NM:g} nm")
    inter = bounce.interreflection_rule(sc)
    return model, ColourSettings(rule, decision, sampler, ocular, inter, max_bounces)


def _projection(model, sc, retina, center, center_point, fov_deg, fov_mm, resolution, projection, orientation,
                default_view):
    """Stage 2's pixel -> retina projection of the image."""
    from .render_film import make_projection, parse_resolution
    from .retina import RetinaGeometry

    from .fixation import field_from_visual, fixating_pose

    width, height = parse_resolution(resolution)
    geometry = RetinaGeometry.from_model(model, flat=(retina == "flat"))
    if center_point is not None:
        field0, point0 = centre_point_on_retina(model, geometry, fixating_pose(sc.eye, model), center_point)
        return make_projection(geometry, width, height, projection, fov_deg, fov_mm, field0,
                               point0 if projection == "orthographic" else None, orientation)
    default = default_view and center is None
    va = model.visual_axis_deg                 # the default centre: the fovea (on the line of sight)
    if default:
        field0 = tuple(float(x) for x in field_from_visual(*DEFAULT_SCENE_CENTER, va)) if va is not None else \
            DEFAULT_SCENE_CENTER
    else:
        field0 = tuple(center) if center is not None else (tuple(va) if va is not None else (0.0, 0.0))
    return make_projection(geometry, width, height, projection, fov_deg, fov_mm, field0, None, orientation)


def _diffraction(geometry, proj, sc, fx, progress):
    """End of stage 2: the diffraction effect's wave-PSF tables for the zones and object
    vergences the image covers (retinacl.render_diffraction; cached), or an off plan."""
    from .render_diffraction import plan

    state = fx["diffraction"]
    return plan(geometry.model, proj, sc, state.on, state.forced, progress=progress)


def _effects(sc, proj, irradiance, overrides, colour=None):
    """End of stage 2: every effect on or off (retinacl.effects), from the scene, the eye, the
    film and the colour settings."""
    from .effects import RenderInputs, decide

    geometry = proj.geometry
    return decide(RenderInputs(sc, geometry.model, geometry.model.surface_array(), irradiance, proj, colour),
                  overrides)


def _colour_metadata(model, cs, fx, macros, region) -> dict:
    from .spectral import observer_weight_outside

    decision, sampler, ocular = cs.decision, cs.sampler, cs.ocular
    out = {
        "wavelength_nm": None if decision.spectral else model.wavelength_nm,
        "spectral": decision.spectral,
        "colour": ("spectral: one wavelength per sample; R, G, B = linear sRGB of X, Y, Z; extra channels X, Y, Z "
                   "(CIE 1931 2 deg) and L, M, S (Stockman & Sharpe 2 deg cone excitations, energy units, peak 1)"
                   if decision.spectral else
                   f"RGB: the scene's linear sRGB colours, the eye traced at {model.wavelength_nm:g} nm"),
    }
    if decision.spectral:
        out["spectral_sampling"] = {**sampler.to_dict(),
                                    "observer_weight_outside_range": observer_weight_outside(sampler.range_nm),
                                    "pupil_region": region.built_by}
    if fx.on("media"):
        out["ocular_media"] = ocular.to_dict()
    if macros.get("HAVE_INTERREFLECTION"):
        out["interreflection"] = {"max_bounces": macros["MAX_BOUNCES"], "russian_roulette": "from the second bounce",
                                  "method": "path tracing, cosine-weighted bounces, next-event estimation (bounce.cl)"}
    return out


class _RenderState:
    """What render() has built so far: enough to return a partial image at any moment."""

    def __init__(self, t_start):
        self.t_start = t_start
        self.film = None
        self.meta = {}
        self.device = None
        self.program = None
        self.stats = None
        self.timings = {}
        self.noise_report = None

    def mark(self, stage):
        self.timings[stage] = time.perf_counter() - self.t_start - sum(self.timings.values())

    def finish(self, complete, stopped_by):
        from .render_output import make_image
        from .render_passes import PassStats

        stats = self.stats or PassStats()
        paths = self.film.samples_drawn()
        t_finish = time.perf_counter()
        first_paths, first_s = stats.first_launch_paths, stats.first_launch_seconds
        rate = ((paths - first_paths) / (stats.kernel_seconds - first_s)
                if paths > first_paths and stats.kernel_seconds > first_s else paths / max(stats.kernel_seconds, 1e-9))
        self.meta.update({
            "kernel_seconds": stats.kernel_seconds, "paths": paths, "first_launch_seconds": first_s,
            "launches": stats.launches,
            # the rate after the first launch (which includes PoCL's compile for the work-group size)
            "paths_per_second": rate,
            # samples that do not leave the eye: the passing-pupil table is exact to ~1e-6, so
            # these are float32 rounding at the pupil's edge (and retina misses at the image's edge)
            "pupil_samples_blocked_fraction": float(1.0 - self.film.passed / paths) if paths else None,
            "complete": complete, "stopped_by": stopped_by,
            "setup_seconds": {k: v for k, v in self.timings.items()},
        })
        if self.noise_report is not None:
            self.meta["noise"] = self.noise_report.summary(self.film)
        image = make_image(self.film, self.meta, complete, self.device, self.program)
        self.meta["finish_seconds"] = time.perf_counter() - t_finish
        self.meta["render_seconds"] = time.perf_counter() - self.t_start
        return image


def _prebuild_rule_programs(sc, model, cs, overrides, device, proj=None):
    """Start compiling, in the background, the programs of the diffraction rule and plan when they
    will run (a scene with geometry, a monochrome render, diffraction not forced off, a rotationally
    symmetric eye) and their depth probe will cast: the BVH's, which casts the probe, and the
    float64 eye trace of their wave optics and ray aiming (retinacl.trace64; used only where the
    rule's rows, the PSF-kick tables and the chief-ray tables are not cached). Called twice: before
    the film is made (proj None) when the probe's cache has never seen this scene through this eye
    (a cold start: the builds overlap the film's chief-ray table too), then with the film when its
    own probe is not cached (a new film of a scene and eye seen before; a build already started is
    not started again). A cached
    probe was written by a render of this scene, eye and film, which cached the rule's rows and
    tables too: a warm render builds neither program (a wrong guess builds the eye trace's when it
    is first used). OpenCL builds release the GIL: the compiles (0.6-0.9 s and 0.5 s with PoCL,
    cold) overlap the host's work. Called once the scene and the eye have been read and checked:
    bad settings are refused before anything reaches the device."""
    from . import trace64
    from .bvh import BVH_PROGRAM
    from .device import get_context, prebuild_program
    from .render_diffraction import depth_probe_seen, depth_probe_will_cast

    if not (len(sc.faces) and not cs.decision.spectral and overrides.get("diffraction") is not False
            and model.asymmetry() is None):
        return
    if (not depth_probe_seen(sc, model)) if proj is None else depth_probe_will_cast(proj, sc):
        trace64.prebuild()      # first (one build thread): the film's chief-ray table traces with it at once
        prebuild_program(*BVH_PROGRAM, ctx=get_context(device)[0])     # the depth probe casts a little later


def _start_table_build(geometry, device):
    """Start building the passing-pupil table in the background when it is not cached (a new
    eye configuration): its program's compile and its kernels overlap the diffraction rule
    (pupil_region.start_build)."""
    from .device import get_context
    from .pupil_region import start_build

    ctx, _, info = get_context(device)
    start_build(geometry, ctx, f"{info.name} [{info.platform}]")


def _prebuild_render_program(macros, geometry, device):
    """Start compiling the render program while the host builds the diffraction and passing-pupil
    tables (a cold start). Its macros are the effects' and the pupil table's kind (region_for's
    choice, needs_azimuth); a pupil_table= of another size is symmetric: a wrong guess only
    wastes the background build."""
    from .device import get_context, prebuild_program
    from .pupil_region import needs_azimuth

    prebuild_program(RENDER_PROGRAM, {**macros, "PUPIL_REGION_AZIMUTH": needs_azimuth(geometry.model.surface_array())},
                     ctx=get_context(device)[0])


def _render(state, scene, eye, retina, center, center_point, fov_deg, fov_mm, resolution, spp, irradiance, pupil,
            accommodation, device, seed, time_limit, projection, progress, orientation, pixel_filter, tile_pixels,
            effects, sampler, noise, noise_floor, max_spp, pupil_table, colour):
    from .pixel_filter import PixelFilter
    from .render_film import Film, fov_keys, parse_resolution
    from .render_noise import DEFAULT_FLOOR, DEFAULT_MAX_SPP, NoiseReport, NoiseTarget, run_noise_target
    from .render_passes import PARAMS_DTYPE, PROJECTIONS, Budget, Launcher, PassStats, progress_bar
    from .sample import SAMPLERS, SOBOL_BLOCK, block_size, samples_per_pixel, seed_key

    # ---------------------------------------------------------------- 1. settings, scene, eye
    _check_settings(irradiance, retina, projection, center, center_point, fov_deg, fov_mm)
    _check_choice("sampler", sampler, tuple(SAMPLERS))
    overrides = colour_overrides(effects, colour)
    if time_limit is not None and not (time_limit >= 0):
        raise ValueError(f"time_limit {time_limit!r} must be a number of seconds >= 0")
    width, height = parse_resolution(resolution)
    spp_eff = samples_per_pixel(spp)
    goal = None
    if noise is not None:
        goal = NoiseTarget(noise, DEFAULT_FLOOR if noise_floor is None else noise_floor,
                           DEFAULT_MAX_SPP if max_spp is None else max_spp, spp_eff)
    key = seed_key(seed)
    filt = PixelFilter(pixel_filter)
    if spp_eff != int(spp):
        print(f"retinacl: spp {spp} rounded up to {spp_eff} (whole blocks of {min(SOBOL_BLOCK, spp_eff)} samples of the "
              f"sample sequence)", file=sys.stderr)
    sc, model, default_view, cs = _scene_and_eye(scene, eye, accommodation, pupil, colour, overrides)
    state.mark("scene_and_eye")
    if cs.decision.spectral and model.asymmetry() is not None:
        name, key, value = model.asymmetry()
        raise ValueError(f"{model.source}: [[surface]] {name!r} key {key!r} = {value!r}: spectral rendering needs a "
                         f"rotationally symmetric eye (its passing-pupil table for every wavelength is the symmetric "
                         f"one); render this eye monochrome (--effect dispersion=off, or --wavelength NM)")
    _prebuild_rule_programs(sc, model, cs, overrides, device)

    # ---------------------------------------------------------------- 2. film, effects
    from .fixation import fixating_pose

    pose = fixating_pose(sc.eye, model)        # an eye with a visual axis fixates with it (the fovea)
    proj = _projection(model, sc, retina, center, center_point, fov_deg, fov_mm, resolution, projection, orientation,
                       default_view)
    geometry = proj.geometry
    _prebuild_rule_programs(sc, model, cs, overrides, device, proj)
    _start_table_build(geometry, device)
    from .render_film import RGB_LUMA, XYZ_LMS_LUMA

    fx = _effects(sc, proj, irradiance, overrides, cs)
    spectral_on = fx.on("dispersion")
    assert spectral_on == cs.decision.spectral, (fx["dispersion"], cs.decision)   # one decision, two views
    film = Film(proj, filt, tile_pixels, luma=XYZ_LMS_LUMA if spectral_on else RGB_LUMA, block=block_size(spp_eff))
    state.film = film
    state.mark("film")
    macros = fx.macros()
    if macros.get("HAVE_INTERREFLECTION"):
        macros["MAX_BOUNCES"] = cs.max_bounces       # a valued macro: the bounce cap
    state.mark("effects")
    _prebuild_render_program(macros, geometry, device)
    dplan = _diffraction(geometry, proj, sc, fx, progress)   # its tables, before any kernel
    state.mark("diffraction")

    # ---------------------------------------------------------------- 3. device, pupil region
    from .device import build_program, get_context, kernel
    from .paraxial import analyse
    from .pupil_region import region_for
    from .render_passes import run_passes
    from .render_scene import pose_and_background, read_only_buffer, scene_kernel_args

    ctx, queue, info = get_context(device)
    state.device = device if device is not None else ""   # "": the default device
    if pupil_table is None:
        region = region_for(geometry, ctx, queue, f"{info.name} [{info.platform}]")
        if spectral_on:   # the passing set changes with the wavelength: a table that holds them all
            from .spectral import containing_region

            region = containing_region(lambda g: region_for(g, ctx, queue, f"{info.name} [{info.platform}]"), model,
                                       retina == "flat", cs.sampler.range_nm, region)
    else:
        from .pupil_region import PupilRegion, build_on_device

        n_u, n_psi = (int(v) for v in pupil_table)
        if n_u < 2 or n_psi < 8:
            raise ValueError(f"pupil_table {tuple(pupil_table)!r}: give (entries in u >= 2, entries in psi >= 8)")
        if spectral_on:
            raise ValueError(f"pupil_table {tuple(pupil_table)!r} is for monochrome renders (a spectral render needs "
                             "the table that holds the passing set at every wavelength): give spectral=False")
        table_key = (geometry.model.surface_array().tobytes(), geometry.param_kind, n_u, n_psi, info.name)
        if table_key not in _OTHER_TABLES:     # kept for the process (the bench renders each size several times)
            _OTHER_TABLES[table_key] = PupilRegion.from_build(
                geometry, *build_on_device(geometry, ctx, queue, n_u, n_psi), "device")
        region = _OTHER_TABLES[table_key]
    macros = {**macros, **region.kernel_macros()}     # the table's kind (not an effect: it follows the eye)
    state.mark("pupil_region")

    # ---------------------------------------------------------------- 4. device scene, program
    surfaces = geometry.model.surface_array()   # the last row is the retina the kernel maps onto (flat or not)
    buf = lambda a, dtype=None: read_only_buffer(ctx, a, dtype, sc.source, info)
    ortho, angular, table = film.device_projection()
    r_header, r_frames, r_rows = region.to_device()
    args_before = []
    args_after = [buf(surfaces), buf(ortho), buf(angular), buf(table), buf(np.array([filt.to_struct()])),
                  buf(filt.table()), buf(np.array([r_header])), buf(r_frames), buf(r_rows),
                  *scene_kernel_args(ctx, sc, macros, info)]
    if spectral_on:
        from .render_scene import spectral_kernel_args

        args_after += spectral_kernel_args(ctx, sc, cs.sampler, info)[0]
    if fx.on("media"):
        from .render_scene import media_kernel_args

        fovea_field = tuple(model.visual_axis_deg) if model.visual_axis_deg is not None else (0.0, 0.0)
        args_after += media_kernel_args(ctx, cs.ocular, geometry, fovea_field,
                                        None if spectral_on else model.wavelength_nm, sc.source, info)
    args_after += dplan.kernel_args(buf)   # after the spectral and media buffers, as render.cl declares them
    rot, eye_position, background = pose_and_background(sc)
    rot = pose.rotation.reshape(-1)             # the fixating eye's (retinacl/fixation.py)
    par = analyse(model)
    params = np.zeros(1, PARAMS_DTYPE)
    params["width"], params["height"] = width, height
    params["seed_lo"], params["seed_hi"] = key[0], key[1]
    params["spp"], params["block_size"] = spp_eff, block_size(spp_eff)
    params["sampler"] = SAMPLERS[sampler]
    params["n_surfaces"], params["projection"] = len(surfaces), PROJECTIONS[projection]
    params["n2_vitreous"] = (model.vitreous_index / model.object_index) ** 2   # L / n^2 is invariant along a ray
    params["exit_pupil_z"] = par.exit_pupil.z_mm
    params["exit_pupil_area"] = math.pi * (0.5 * par.exit_pupil.diameter_mm) ** 2
    params["rot"], params["eye"], params["background"] = rot, eye_position, background
    # last in the stage: the program's background build (started once the effects were known)
    # runs while the device scene is set up, instead of ahead of it
    program = build_program(RENDER_PROGRAM, macros, ctx=ctx)   # one build: both kernels
    state.program = program
    render_kernel = kernel(program, "render_pass")
    state.mark("device_scene")

    from . import spots
    from .fixation import describe as fixation_describe

    fovea = spots.fovea(model)
    state.meta = {
        "retinacl_version": __import__("retinacl").__version__,
        "scene": sc.name, "scene_source": sc.source, "scene_units": sc.units,
        "eye_model": model.key, "eye_model_name": model.name, "eye_reference": model.reference,
        "accommodation_D": model.accommodation_D, "pupil_diameter_mm": 2 * model.stop.semi_diameter_mm,
        "retina": retina, "projection": projection,
        "fixation": fixation_describe(model), "visual_axis_deg": model.visual_axis_deg,
        "fovea_mm": None if fovea is None else fovea.tolist(),
        "field_reference": "optical axis: field_h_deg, field_v_deg, eccentricity_deg and the projection's centre "
                           "are measured from the eye's optical axis (retinacl.fixation.visual_from_field gives them "
                           "from the visual axis)",
        **{f"projection_{k}": v for k, v in proj.metadata().items()},
        **{f"projection_{k}": v for k, v in fov_keys(proj).items()},
        "pixel_size_mm": getattr(proj, "pixel_size_mm", None),
        "image_orientation": ("upright: the scene as seen (image right = the observer's right, up = up)"
                              if orientation == "upright" else
                              "retinal: the retina seen from the pupil (the scene upside down)"),
        "irradiance_mode": "exact" if fx.on("exact_irradiance") else "approx",
        "irradiance_quantity": ("retinal irradiance in the vitreous: (n_vitreous / n_object)^2 x the "
                                "projected-solid-angle integral of the scene radiance, i.e. scene radiance "
                                f"units x sr; n_vitreous = {model.vitreous_index}, n_object = {model.object_index}"),
        "spp": spp_eff, "spp_requested": int(spp), "passes": [n for _, n in film.passes(spp_eff, block_size(spp_eff))],
        "sampler": sampler, "sampler_description": SAMPLER_DESCRIPTIONS[sampler].format(block=block_size(spp_eff)),
        "variance_estimate": VARIANCE_ESTIMATE.format(block=block_size(spp_eff)),
        "pixel_filter": filt.to_dict(),
        "pupil_region": region.to_dict(),
        "seed": int(seed), "device": f"{info.name} [{info.platform}]",
        "effects": fx.metadata(),   # each effect: on, forced, reason, macros (retinacl.effects)
        "diffraction": dplan.metadata(),   # zones, vergences, tables (retinacl/render_diffraction.py)
        "features": {k: v for k, v in macros.items() if v},   # the macros the program was built with
        "time_limit_s": time_limit,
        **_colour_metadata(model, cs, fx, macros, region),
    }

    # ---------------------------------------------------------------- 5. passes
    budget = Budget(state.t_start, time_limit)
    state.stats = PassStats()
    per_launch = max(n for _, n in film.tiles())
    launcher = Launcher(queue, render_kernel, params, args_before, args_after, film, ctx, state.stats, per_launch)
    bar = progress_bar(film.n_pixels * spp_eff, progress, "render" if goal is None else "render (first pass)")
    if goal is not None:
        state.noise_report = NoiseReport(goal.target, goal.floor, goal.max_spp)
    try:
        complete = run_passes(launcher, film, spp_eff, block_size(spp_eff), budget, bar, last=goal is None)
        if goal is not None and complete:
            if bar is not None:
                bar.set_description("render (noise target)")
            complete = run_noise_target(launcher, film, goal, budget, state.noise_report, bar)
    finally:
        if bar is not None:
            bar.close()

    # ---------------------------------------------------------------- 6. finish
    return state.finish(complete, None if complete else f"time budget of {time_limit} s")
