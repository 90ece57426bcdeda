"""Effects by rule: every optional part of the renderer, the kernel macros that build it in,
the rule that switches it on, the reason the rule gives and the cost the benchmark measured
(issue 9 item 5). What is off costs nothing: the render program is built with only the
macros of the effects that are on (retinacl.device caches one build per macro set).

    fx = decide(RenderInputs(scene, model, surfaces, "exact", projection), {"lights": False})
    fx.macros()       # {"HAVE_SCENE": True, "HAVE_LIGHTS": False, ...}: the render program's -D options
    fx.on("textures") # one effect's state
    fx.metadata()     # {"scene": {"on": True, "forced": False, "reason": "...", "macros": [...]}, ...}
    explain_text(fx)  # what `retinacl render --explain` prints, with the measured costs

A rule is a function (inputs, on) -> (bool, reason): `inputs` the RenderInputs of this
render (scene, configured eye, its surface rows, the irradiance mode asked, the film's
projection), `on` the states of the effects above it in EFFECTS (a rule may depend on them:
albedo textures matter only if something lights the surfaces). The reason is one line that
names what the rule saw. An override (``--effect NAME=on|off``; ``render(effects={NAME: bool})``)
replaces the rule's verdict; the rule still runs and its verdict is kept in the reason.
An effect is on only if the effects it ``requires`` are on: one the rule would turn on
is turned off with the reason, one forced on is refused (EffectError). Otherwise forcing an
effect on where its rule says off is harmless, by design of each block: the code runs and
finds nothing to do (an empty BVH that every ray misses, a loop over no lights, a pattern
never read, asphere terms of zero), so the image is the same within float rounding (the
rule tests check it). An effect whose macros no kernel file tests (``#ifdef``/``defined``)
is not in this build of the renderer: it stays off and cannot be forced on. The eye's
effects forced off change the render program only: the passing-pupil table
(retinacl/pupil_region.py) is still built for the eye as it is, so such a render is a
diagnostic (what the code costs, whether it matters), not the image of another eye.

Adding an effect is one entry in EFFECTS, e.g.

    Effect("media", ("HAVE_MEDIA",), media_rule, "spectral transmission of the lens and macular pigment")

plus its macro block in the kernels, its stage's host work keyed on ``fx.on("media")``, a
rule test (tests/test_effects.py: where the rule says off, forcing it on changes the image by
less than the noise; where it says on, forcing it off changes it by more) and its A/B case in
benchmarks/effects.py. The cost column is data: benchmarks/effects.py writes
benchmarks/results/effects.json (installed as retinacl.benchmark_results) and
``measured_costs`` reads it.

Not effects: the pixel filter (the kernel branches on the filter's kind at run time, the box
a fast path; no macro), the projection and the retina shape (run-time parameters), and the
passing-pupil table's kind (PUPIL_REGION_AZIMUTH for an eye without rotational symmetry:
the sampler must match the table, which follows the eye; render_driver adds the table's
kernel_macros(), retinacl/pupil_region.py).
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Callable

import numpy as np


class EffectError(ValueError):
    pass


@dataclass(frozen=True)
class RenderInputs:
    """What the rules read: the scene, the configured eye and its surface rows (the last one
    the retina), the irradiance mode asked for and the image's pixel -> retina projection
    (None: no film, e.g. a rule unit test)."""
    scene: object
    model: object
    surfaces: np.ndarray
    irradiance: str = "exact"
    projection: object = None
    colour: object = None     # render_driver.ColourSettings: the spectral, media and interreflection settings


@dataclass(frozen=True)
class Effect:
    """A simulated effect: its kernel macros, the rule that says when a scene calls for it, its dependencies."""
    name: str
    macros: tuple
    rule: Callable
    summary: str
    requires: tuple = ()     # effects that must be on for this one's code to be built
    excludes: tuple = ()     # effects this one cannot be on with (not yet implemented together), and why
    costly_rule: bool = False  # a rule that costs seconds (wave optics): not evaluated when the effect is forced off


@dataclass(frozen=True)
class EffectState:
    """One effect in one render: on or off, forced or by its rule, why, and the macros it adds."""
    name: str
    on: bool
    forced: bool
    reason: str
    macros: tuple
    rule_on: bool | None = None     # the rule's verdict (None: not in this build's kernels, or a costly rule
                                    # not evaluated because the effect was forced off)

    def to_dict(self) -> dict:
        return {"on": self.on, "forced": self.forced, "reason": self.reason, "macros": list(self.macros)}


# ------------------------------------------------------------------ scene rules
def _used_materials(scene) -> list:
    if scene is None or len(scene.faces) == 0:
        return []
    # the materials' indices in ascending order, as np.unique gives them (np.unique imports numpy.ma: 14 ms)
    return [scene.materials[i] for i in np.flatnonzero(np.bincount(np.asarray(scene.face_material)))]


def _lit_materials(scene) -> list:
    """Materials on some face whose albedo is positive somewhere (texture or checker mean > 0)."""
    return [m for m in _used_materials(scene) if float(np.max(m.mean("albedo", scene.textures))) > 0]


def _plural(n: int, word: str) -> str:
    return f"{n} {word}{'' if n == 1 else 's'}"


def scene_rule(inputs, on):
    n = 0 if inputs.scene is None else len(inputs.scene.faces)
    if n == 0:
        return False, "no triangles: every ray sees the background (no BVH is built)"
    return True, f"{_plural(n, 'triangle')}: rays are intersected through their BVH"


def lights_rule(inputs, on):
    n = 0 if inputs.scene is None else len(inputs.scene.lights)
    if n == 0:
        return False, "no point or directional lights"
    lit = _lit_materials(inputs.scene)
    if not lit:
        return False, f"{_plural(n, 'point/directional light')}, but no surface has albedo > 0 (nothing reflects them)"
    return True, (f"{_plural(n, 'point/directional light')} on {_plural(len(lit), 'diffuse material')}: one shadow "
                  f"ray per light and hit")


def area_lights_rule(inputs, on):
    n = 0 if inputs.scene is None or len(inputs.scene.faces) == 0 else len(inputs.scene.emissive_cdf)
    if n == 0:
        return False, "no emissive triangles"
    lit = _lit_materials(inputs.scene)
    if not lit:
        return False, f"{_plural(n, 'emissive triangle')}, but no surface has albedo > 0 (nothing reflects them)"
    return True, (f"{_plural(n, 'emissive triangle')} light {_plural(len(lit), 'diffuse material')}: one "
                  f"next-event sample (and shadow ray) per hit")


def _patterned(inputs, on, varies):
    """(emitting, reflecting) materials on faces whose channel has a pattern that `varies`
    (a texture, a checker of two colours); reflecting counts only while something lights the
    surfaces (lights or area_lights on)."""
    lighting = on.get("lights", False) or on.get("area_lights", False)
    emitting, reflecting, unlit = [], [], []
    for m in _used_materials(inputs.scene):
        if varies(m, "emission"):
            emitting.append(m.name)
        if varies(m, "albedo"):
            (reflecting if lighting else unlit).append(m.name)
    return emitting, reflecting, unlit


def _pattern_reason(what, emitting, reflecting, unlit):
    if emitting or reflecting:
        parts = ([f"{_plural(len(emitting), 'material')} emit{'s' if len(emitting) == 1 else ''} through {what}"]
                 if emitting else []) + \
                ([f"{_plural(len(reflecting), 'lit material')} reflect{'s' if len(reflecting) == 1 else ''} through "
                  f"{what}"] if reflecting else [])
        return True, " and ".join(parts)
    if unlit:
        return False, (f"{what} only on the albedo of {_plural(len(unlit), 'material')}, and nothing lights the "
                       f"surfaces (lights and area_lights off)")
    return False, f"no {what} on any surface's emission or albedo"


def textures_rule(inputs, on):
    def varies(m, channel):
        return getattr(m, f"{channel}_tex") >= 0 and getattr(m, f"{channel}_alt") is None and \
            float(np.max(getattr(m, channel))) > 0
    return _pattern_reason("image textures", *_patterned(inputs, on, varies))


def checker_rule(inputs, on):
    def varies(m, channel):
        alt = getattr(m, f"{channel}_alt")
        return alt is not None and not np.array_equal(np.asarray(alt), np.asarray(getattr(m, channel)))
    return _pattern_reason("checkerboards of two colours", *_patterned(inputs, on, varies))


# ------------------------------------------------------------------ eye rules
def _surface_names(inputs, rows) -> list[str]:
    names = [s.name for s in inputs.model.surfaces] + ["retina"]
    return [names[i] if i < len(names) else f"row {i}" for i in rows]


def _eye_rule(inputs, rows, have, none):
    rows = np.flatnonzero(rows)
    if len(rows) == 0:
        return False, none
    return True, f"{have}: {', '.join(_surface_names(inputs, rows))}"


def asphere_rule(inputs, on):
    return _eye_rule(inputs, inputs.surfaces["n_asphere"] > 0, "even-asphere terms on",
                     "no surface has even-asphere terms")


def grin_rule(inputs, on):
    return _eye_rule(inputs, inputs.surfaces["grin_steps"] > 0, "gradient-index media after",
                     "every medium is homogeneous")


def tilt_rule(inputs, on):
    return _eye_rule(inputs, inputs.surfaces["frame"] > 0, "decentred or tilted", "every surface is centred and "
                     "untilted")


# ------------------------------------------------------------------ settings
def exact_irradiance_rule(inputs, on):
    if inputs.irradiance == "exact":
        return True, "seed eq. 2 per sample (--irradiance exact, the default)"
    return False, ("--irradiance approx: seed eq. 3, the radiance averaged over the passing pupil times the paraxial "
                   "exit pupil's A cos cos / R^2 (blind to vignetting)")


# ------------------------------------------------------------------ colour (retinacl/spectral.py, media.py, bounce.py)
def dispersion_rule(inputs, on):
    """retinacl.spectral.spectral_rule: spectral (a wavelength per sample, the eye's
    dispersion) when the scene's light is not monochromatic and the model has dispersion
    data, unless one wavelength is given. Without render settings (a rule unit test) the
    rule on the scene and the eye alone."""
    from .spectral import spectral_rule

    d = inputs.colour.rule if inputs.colour is not None else spectral_rule(inputs.scene, inputs.model)
    return d.spectral, d.reason.removeprefix("on: ").removeprefix("off: ")


def media_rule(inputs, on):
    """retinacl.media.media_rule: on when an age (lens) or a macular density is asked (render
    options or the scene's [eye])."""
    from .media import media_rule as rule

    ocular = inputs.colour.ocular if inputs.colour is not None else None
    age = getattr(ocular, "age", None) if ocular is not None else getattr(inputs.scene.eye, "age_years", None)
    mac = (getattr(ocular, "macular_density", None) if ocular is not None
           else getattr(inputs.scene.eye, "macular_density", None))
    lens, macular, reason = rule(age, mac)
    return lens or macular, reason


def interreflection_rule(inputs, on):
    """retinacl.bounce.interreflection_rule: on when lit Lambertian surfaces face each other."""
    from .bounce import interreflection_rule as rule

    d = inputs.colour.interreflection if inputs.colour is not None else rule(inputs.scene)
    if d.on and not (on.get("lights") or on.get("area_lights")):
        return False, "lights and area_lights off: nothing to interreflect"
    return d.on, d.reason.removeprefix("on: ").removeprefix("off: ")


# ------------------------------------------------------------------ diffraction
def diffraction_rule(inputs, on):
    """retinacl.render_diffraction.rule: on where the geometric PSF's MTF (up to the image's
    Nyquist frequency, at most 60 c/deg) differs from the wave PSF's beyond tolerance at some zone
    of the image's eccentricities (2 deg apart); each zone's verdict cached in memory and on disk
    per eye configuration (~0.07-0.2 s a zone the first time, ~1 ms after)."""
    if inputs.projection is None:
        return False, "no image to judge (no film)"
    from .render_diffraction import rule

    return rule(inputs.model, inputs.projection, inputs.scene)


# ------------------------------------------------------------------ the registry
EFFECTS: tuple[Effect, ...] = (
    Effect("scene", ("HAVE_SCENE",), scene_rule, "scene geometry: triangles and their BVH (off: the background only)"),
    Effect("lights", ("HAVE_LIGHTS",), lights_rule, "point and directional lights on Lambertian surfaces, with "
           "shadow rays", requires=("scene",)),
    Effect("area_lights", ("HAVE_AREA_LIGHTS",), area_lights_rule, "emissive triangles lighting Lambertian surfaces "
           "(next-event estimation, shadow rays)", requires=("scene",)),
    Effect("textures", ("HAVE_TEXTURES",), textures_rule, "image textures on emission and albedo",
           requires=("scene",)),
    Effect("checker", ("HAVE_CHECKER",), checker_rule, "procedural checkerboard materials", requires=("scene",)),
    Effect("asphere", ("HAVE_ASPHERE",), asphere_rule, "even-asphere terms of the eye's surfaces"),
    Effect("grin", ("HAVE_GRIN",), grin_rule, "gradient-index media in the eye (the lens)"),
    Effect("tilt", ("HAVE_TILT",), tilt_rule, "decentred and tilted eye surfaces"),
    Effect("interreflection", ("HAVE_INTERREFLECTION",), interreflection_rule, "light between Lambertian surfaces: "
           "path tracing with next-event estimation and Russian roulette (bounce.cl)", requires=("scene",)),
    Effect("dispersion", ("SPECTRAL", "HAVE_DISPERSION"), dispersion_rule, "spectral rendering: a wavelength per "
           "sample through the eye's dispersion, XYZ / LMS output (spectral.cl)"),
    Effect("media", ("HAVE_MEDIA",), media_rule, "ocular media: the lens by age, the macular pigment, relative to "
           "the standard observer (media.cl)"),
    Effect("exact_irradiance", ("IRRADIANCE_EXACT",), exact_irradiance_rule, "seed eq. 2 per sample (off: eq. 3)"),
    Effect("diffraction", ("HAVE_DIFFRACTION",), diffraction_rule, "diffraction at the pupil (wave-PSF kicks, "
           "render_diffraction.cl)",
           excludes=(("dispersion", "the PSF-kick tables hold one wavelength band, not one per lane of a spectral "
                      "render (not yet); give --wavelength NM or --effect dispersion=off for diffraction"),),
           costly_rule=True),
)

NAMES = tuple(e.name for e in EFFECTS)


def effect(name: str) -> Effect:
    for e in EFFECTS:
        if e.name == name:
            return e
    raise EffectError(f"effect {name!r}: unknown; the effects are {', '.join(NAMES)}")


@lru_cache(maxsize=None)
def kernel_macros() -> frozenset:
    """Every macro some kernel file tests with #ifdef, #ifndef or defined(): what the kernels
    of this build can switch."""
    from .resources import kernels_dir

    found = set()
    for path in kernels_dir().glob("*.cl"):
        text = path.read_text()
        found.update(re.findall(r"#\s*if(?:n?def)\s+(\w+)", text))
        found.update(re.findall(r"defined\s*\(\s*(\w+)\s*\)", text))
    return frozenset(found)


def available(e: Effect) -> bool:
    return all(m in kernel_macros() for m in e.macros)


# ------------------------------------------------------------------ overrides
_ON, _OFF = ("on", "true", "1", "yes"), ("off", "false", "0", "no")


def parse_override(text: str) -> tuple[str, bool]:
    """'NAME=on' / 'NAME=off' -> (NAME, bool); EffectError naming the text otherwise."""
    name, sep, value = str(text).partition("=")
    name, value = name.strip(), value.strip().lower()
    if not sep or value not in _ON + _OFF:
        raise EffectError(f"--effect {text!r}: give NAME=on or NAME=off (effects: {', '.join(NAMES)})")
    if name not in NAMES:
        raise EffectError(f"--effect {text!r}: unknown effect {name!r}; the effects are {', '.join(NAMES)}")
    return name, value in _ON


def parse_overrides(items) -> dict:
    """The --effect options (a list of 'NAME=on|off'; a later one wins) as {name: bool}."""
    out = {}
    for item in items or ():
        name, value = parse_override(item)
        out[name] = value
    return out


def check_overrides(overrides) -> dict:
    """{name: bool} checked: every name an effect, every value a bool."""
    if overrides is None:
        return {}
    if not isinstance(overrides, dict):
        raise EffectError(f"effects {overrides!r}: give a dict {{name: True/False}} (effects: {', '.join(NAMES)})")
    out = {}
    for name, value in overrides.items():
        effect(name)
        if not isinstance(value, (bool, np.bool_)):
            raise EffectError(f"effects[{name!r}] = {value!r}: give True (on) or False (off)")
        out[name] = bool(value)
    return out


# ------------------------------------------------------------------ deciding
@dataclass
class EffectSet:
    """Every effect's state for one render (decide()), looked up by name."""
    states: list = field(default_factory=list)

    def __iter__(self):
        return iter(self.states)

    def __getitem__(self, name: str) -> EffectState:
        for s in self.states:
            if s.name == name:
                return s
        raise KeyError(name)

    def on(self, name: str) -> bool:
        return self[name].on

    def macros(self) -> dict:
        """{macro: on} of every effect: the -D options of the render program are the True ones."""
        return {m: s.on for s in self.states for m in s.macros}

    def metadata(self) -> dict:
        return {s.name: s.to_dict() for s in self.states}


def _onoff(v: bool) -> str:
    return "on" if v else "off"


def decide(inputs: RenderInputs, overrides: dict | None = None) -> EffectSet:
    """Every effect's state for this render: its rule's verdict, or the override, subject to
    what it requires; EffectError for an unknown name or value, an effect forced on that
    needs an effect which is off or that this build's kernels do not have."""
    overrides = check_overrides(overrides)
    states, on = [], {}
    for e in EFFECTS:
        forced = e.name in overrides
        if not available(e):
            if forced and overrides[e.name]:
                raise EffectError(f"--effect {e.name}=on: this build's kernels have no {e.name} "
                                  f"({', '.join(e.macros)} is tested in no kernels/*.cl file)")
            reason = f"not in this build's kernels (no {', '.join(e.macros)} in kernels/*.cl)"
            states.append(EffectState(e.name, False, forced, reason, e.macros, None))
            on[e.name] = False
            continue
        if e.costly_rule:     # seconds of wave optics: not evaluated where its verdict cannot matter
            clash = [x for x, _ in e.excludes if on.get(x, False)]
            skip = None
            if forced and not overrides[e.name]:
                skip = "forced off (its rule, float64 wave optics, was not evaluated)"
            elif clash and not forced:
                why = "; ".join(w for x, w in e.excludes if x in clash)
                skip = f"{', '.join(clash)} is on: {why} (its rule, float64 wave optics, was not evaluated)"
            if skip is not None:
                states.append(EffectState(e.name, False, forced, skip, e.macros, None))
                on[e.name] = False
                continue
        rule_on, rule_reason = e.rule(inputs, dict(on))
        value = overrides[e.name] if forced else bool(rule_on)
        reason = (f"forced {_onoff(value)}; the rule says {_onoff(rule_on)}: {rule_reason}" if forced
                  else rule_reason)
        clash = [x for x, _ in e.excludes if on.get(x, False)]
        if value and clash:
            why = "; ".join(w for x, w in e.excludes if x in clash)
            if forced:
                raise EffectError(f"--effect {e.name}=on with {', '.join(clash)} on: {why}")
            value = False
            reason = f"{', '.join(clash)} is on: {why}; the rule says on: {rule_reason}"
        missing = [r for r in e.requires if not on.get(r, False)]
        if value and missing:
            if forced:
                raise EffectError(f"--effect {e.name}=on needs {', '.join(missing)}, which is off "
                                  f"({'; '.join(states[NAMES.index(r)].reason for r in missing)})")
            value = False
            reason = f"needs {', '.join(missing)} (off); the rule says on: {rule_reason}"
        states.append(EffectState(e.name, value, forced, reason, e.macros, bool(rule_on)))
        on[e.name] = value
    return EffectSet(states)


# ------------------------------------------------------------------ costs
COSTS_FILE = "effects.json"


def costs_path():
    from .resources import benchmark_results_dir

    return benchmark_results_dir() / COSTS_FILE


def measured_costs(path=None) -> dict:
    """benchmarks/results/effects.json (benchmarks/effects.py) as a dict; {} when it is missing."""
    p = costs_path() if path is None else path
    try:
        return json.loads(p.read_text())
    except FileNotFoundError:
        return {}


def cost_text(name: str, costs: dict) -> str:
    """'+12 % (eye chart), +3 % (ColorChecker)': the kernel time with the effect on over the
    time with it forced off, minus one, per benchmark scene where its rule turned it on;
    'not timed (...)' where it was off on both."""
    if not costs:
        return "not measured (run python benchmarks/effects.py)"
    rows = costs.get("effects", {}).get(name)
    if not rows:
        return "not measured"
    label = lambda key: costs.get("scenes", {}).get(key, {}).get("label", key)   # noqa: E731
    parts = [f"{100 * (r['ratio'] - 1):+.0f} % ({label(key)})" for key, r in rows.items() if r.get("ratio")]
    if parts:
        return ", ".join(parts)
    notes = {key: str(r.get("note", "rule off")).split(" (")[0].split(":")[0] for key, r in rows.items()}
    return "not timed (" + "; ".join(f"{label(key)}: {note}" for key, note in notes.items()) + ")"


def explain_text(fx: EffectSet, costs: dict | None = None, header: str = "") -> str:
    """The table `retinacl render --explain` prints: each effect on or off, its macros, why,
    and its measured cost."""
    costs = measured_costs() if costs is None else costs
    w = max(len(s.name) for s in fx)
    lines = [header] if header else []
    for s in fx:
        flag = _onoff(s.on) + ("*" if s.forced else " ")
        lines.append(f"{s.name:<{w}}  {flag:<4} {s.reason}")
        lines.append(f"{'':<{w}}       {', '.join(s.macros)}; cost {cost_text(s.name, costs)}")
    if costs:
        lines.append(f"(* forced by --effect. Cost: kernel time with the effect on over forced off, "
                     f"{costs.get('summary', 'benchmarks/results/effects.json')})")
    else:
        lines.append("(* forced by --effect. Costs: no benchmarks/results/effects.json; run python benchmarks/effects.py)")
    return "\n".join(lines)
