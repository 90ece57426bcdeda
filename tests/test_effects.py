"""Effects by rule (retinacl/effects.py, issue 9 item 5): each rule is right, overrides and
their errors, the EXR header's list, --explain, and the program of an emissive-only scene.

Rule tests. For every effect a scene where its rule says off and one where it says on, each
rendered twice with the same seed: as the rules decide, and with that one effect flipped
(``effects={name: not on}``). The change is measured in noise units,
    z = rms over pixels of the luminance difference / rms of the variance channel's sigma,
the variance channel being the variance of the pixel's mean for independent samples: an upper
bound of the noise under the stratified sampler (tests/test_shading_known_answers.py::
test_variance_channel_matches_the_scatter_over_seeds measured the scatter at 0.45 of it), so
z > 5 is a change well above the noise and z < 1 one below it. Each "off" scene holds what the
effect works on but cannot use (a light and no albedo, an albedo texture nothing lights, a
checker of one colour, an eye without asphere terms, ...): a rule that switched off on the
scene's content alone, or too eagerly, would fail there or in the "on" twin. Renders are 8 x 8
pixels at 16-256 spp."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from retinacl import effects as fx_mod
from retinacl.effects import EFFECTS, NAMES, EffectError, RenderInputs, decide, effect
from retinacl.render_driver import explain, render
from retinacl.scene import from_dict

DATA = Path(__file__).parent / "data"
ASPHERIC = str(DATA / "navarro_aspheric.toml")
ON_MIN_Z, OFF_MAX_Z = 5.0, 1.0


def noise_units(a, b) -> float:
    d2 = float(np.mean((b.luminance.astype(np.float64) - a.luminance.astype(np.float64)) ** 2))
    var = float(np.mean(a.variance.astype(np.float64)))
    assert var > 0 or d2 == 0, "a noiseless image that changed"
    return float(np.sqrt(d2 / var)) if var > 0 else 0.0


# ------------------------------------------------------------------ scenes
LOOK = {"position": [0.0, 0.0, 0.0], "look_at": [0.0, 0.0, -1.0]}


def half_plane():
    """An emissive half-plane 0.5 m away, its edge on the line of sight (h = 0)."""
    return from_dict({"scene": {"name": "half_plane", "units": "relative"}, "eye": LOOK,
                      "material": [{"name": "e", "emission": 1.0}],
                      "object": [{"type": "quad", "size": [2.0, 2.0], "material": "e", "translate": [1.0, 0.0, -0.5]}]})


def far_half_plane():
    """The same half-plane 100 m away (0.01 D: in focus for the unaccommodated eye)."""
    return from_dict({"scene": {"name": "far_half_plane", "units": "relative"}, "eye": LOOK,
                      "material": [{"name": "e", "emission": 1.0}],
                      "object": [{"type": "quad", "size": [400.0, 400.0], "material": "e",
                                  "translate": [200.0, 0.0, -100.0]}]})


def lit_floor(floor=None, panel_emission=1.0, light=None):
    """A floor (albedo 0.5 unless given) under a 2 x 2 m panel 1 m up (albedo 0, emitting
    `panel_emission`), seen from 0.94 m; `light` an optional point/directional light."""
    d = {"scene": {"name": "lit_floor", "units": "relative"},
         "eye": {"position": [0.0, 0.5, 0.8], "look_at": [0.0, 0.0, 0.0]},
         "material": [floor or {"name": "floor", "albedo": 0.5},
                      {"name": "panel", "albedo": 0.0, "emission": panel_emission}],
         "object": [{"type": "quad", "size": [6.0, 6.0], "material": "floor", "rotate_deg": [-90.0, 0.0, 0.0]},
                    {"type": "quad", "size": [2.0, 2.0], "material": "panel", "rotate_deg": [90.0, 0.0, 0.0],
                     "translate": [0.0, 1.0, 0.0]}]}
    if light:
        d["light"] = [light]
    return from_dict(d, base_dir=_ASSETS)


POINT_LIGHT = {"type": "point", "position": [2.0, 2.0, 1.0], "intensity": 5.0}   # beside the panel, not under it


def ramp_panel(channel):
    """A 5 cm panel 1 m ahead whose `channel` is a 2 x 1 texel ramp (0.1 to 1, bilinear)."""
    mat = {"name": "r", channel: {"texture": "ramp.png", "srgb": False, "wrap": "clamp"}}
    return {"scene": {"name": "ramp", "units": "relative"}, "eye": LOOK, "material": [mat],
            "object": [{"type": "quad", "size": [0.05, 0.05], "material": "r", "translate": [0.0, 0.0, -1.0]}]}


def checker_panel(a, b):
    return from_dict({"scene": {"name": "checker", "units": "relative"}, "eye": LOOK,
                      "material": [{"name": "c", "emission": {"checker": [a, b], "uv_scale": 4.0}}],
                      "object": [{"type": "quad", "size": [1.0, 1.0], "material": "c",
                                  "translate": [0.0, 0.0, -1.0]}]})


def textured_floor_unlit():
    """lit_floor with an albedo texture on the (faintly emitting) floor; rendered with
    area_lights forced off, so nothing lights the floor and its texture cannot show."""
    return lit_floor(floor={"name": "floor", "albedo": {"texture": "ramp.png", "srgb": False}, "emission": 0.3})


_ASSETS = None


@pytest.fixture(scope="module", autouse=True)
def assets(tmp_path_factory):
    global _ASSETS
    _ASSETS = tmp_path_factory.mktemp("effects_assets")
    Image.fromarray(np.array([[[25, 25, 25], [255, 255, 255]]], np.uint8)).save(_ASSETS / "ramp.png")
    yield _ASSETS


def tilted_eye(tmp_path):
    from test_eye_model import write_variant

    def edit(d):
        by = {s["name"]: s for s in d["surface"]}
        by["lens_front"].update(tilt_deg=[2.0, -4.0], decentration_mm=[0.2, 0.1])
        by["lens_back"].update(tilt_deg=[2.0, -4.0], decentration_mm=[0.2, 0.1])
        by["pupil"].update(decentration_mm=[0.3, 0.0], thickness_mm=0.3)   # clear of the tilted lens (test_tilt.py)
        by["cornea_front"].update(tilt_deg=[0.0, 1.5])
    return str(write_variant(tmp_path, edit, "tilted.toml"))


def coloured_half_plane():
    """half_plane with a blue emission: not achromatic, so the dispersion rule renders it
    spectrally; blue light is ~1 D out of focus in an eye focused at 589 nm (the eye's
    chromatic blur at the edge)."""
    d = half_plane().to_dict()
    d["material"][0]["emission"] = [0.05, 0.2, 1.0]
    return from_dict(d)


def unlit_coloured_floor():
    """A coloured Lambertian floor and nothing that emits: black whatever the wavelengths."""
    return from_dict({"scene": {"name": "unlit", "units": "relative"}, "eye": {"position": [0.0, 0.5, 0.8],
                                                                            "look_at": [0.0, 0.0, 0.0]},
                      "material": [{"name": "floor", "albedo": [0.6, 0.3, 0.1]}],
                      "object": [{"type": "quad", "size": [6.0, 6.0], "material": "floor",
                                  "rotate_deg": [-90.0, 0.0, 0.0]}]})


def furnace(albedo=0.5):
    """The inside of a closed emitting sphere of albedo 0.5 around the eye (its surfaces see
    each other): radiance Le / (1 - rho) with interreflection, Le (1 + rho) without."""
    return from_dict({"scene": {"name": "furnace", "units": "relative"}, "eye": LOOK,
                      "material": [{"name": "wall", "albedo": albedo, "emission": 1.0}],
                      "object": [{"type": "sphere", "radius": 1.0, "segments": 48, "rings": 24, "material": "wall",
                                  "flip_normals": True}]})


def aged_eye_scene():
    """The ColorChecker seen by a 70-year-old eye ([eye] age_years): the media rule is on."""
    d = __import__("retinacl.scene", fromlist=["load_scene"]).load_scene("colorchecker_d65").to_dict()
    d["eye"]["age_years"] = 70
    from retinacl.resources import scenes_dir
    return from_dict(d, base_dir=scenes_dir())


EDGE_VIEW = dict(center=(0.15, 0.0), fov_deg=0.2)
FLOOR_VIEW = dict(center_point=[0.0, 0.0, 0.0], fov_deg=2.0)

# (effect, the rule's verdict, scene factory, render keywords): one row per case.
CASES = [
    ("scene", False, lambda: "uniform_radiance", {}),
    ("scene", True, half_plane, dict(center=(0.15, 0.0), fov_deg=1.0)),
    ("lights", False, lambda: lit_floor(floor={"name": "floor", "albedo": 0.0, "emission": 0.3}, light=POINT_LIGHT),
     FLOOR_VIEW),
    ("lights", True, lambda: lit_floor(panel_emission=0.0, light=POINT_LIGHT), FLOOR_VIEW),
    ("area_lights", False, lambda: lit_floor(floor={"name": "floor", "albedo": 0.0, "emission": 0.3}), FLOOR_VIEW),
    ("area_lights", True, lit_floor, dict(FLOOR_VIEW, spp=64)),
    ("textures", False, textured_floor_unlit, dict(FLOOR_VIEW, effects={"area_lights": False})),
    ("textures", True, lambda: from_dict(ramp_panel("emission"), base_dir=_ASSETS), dict(fov_deg=3.0)),
    ("checker", False, lambda: checker_panel(0.5, 0.5), dict(fov_deg=20.0)),
    ("checker", True, lambda: checker_panel(0.2, 1.0), dict(fov_deg=20.0)),
    ("asphere", False, half_plane, dict(EDGE_VIEW, pupil=6.0)),
    # the test terms change the sag by 0.04-0.08 mm at 3 mm from the axis: a 6 mm pupil sees them
    ("asphere", True, half_plane, dict(EDGE_VIEW, pupil=6.0, eye=ASPHERIC, spp=256)),
    ("grin", False, half_plane, EDGE_VIEW),
    ("grin", True, half_plane, dict(EDGE_VIEW, eye="atchison2006", spp=256)),
    ("tilt", False, half_plane, EDGE_VIEW),
    ("tilt", True, half_plane, dict(EDGE_VIEW, eye="<tilted>")),
    # eq. 3 is blind to the vignetting at 75 deg (seed Fig. 6)
    ("exact_irradiance", True, lambda: "uniform_radiance", dict(center=(75.0, 0.0), fov_deg=5.0)),
    # interreflection: off for the ColorChecker (coplanar patches: no bounce finds a surface,
    # the same image bit for bit), on inside a furnace
    ("interreflection", False, lambda: "colorchecker_d65", dict(fov_deg=8.0)),
    ("interreflection", True, furnace, dict(center=(2.0, 1.3), fov_deg=1.0, spp=64)),
    # dispersion: off where nothing emits (black either way); on for a coloured edge (the eye's
    # chromatic blur). Its other "off" reasons are conventions, not irrelevance: one
    # wavelength given; an achromatic scene (tests/test_spectral_render.py shows that forcing
    # it on there does change a grey edge)
    ("dispersion", False, unlit_coloured_floor, FLOOR_VIEW),
    ("dispersion", True, coloured_half_plane, dict(EDGE_VIEW, spp=16384)),   # the variance channel of a spectral pixel is a loose upper bound
    # media: off with no age and no macular density (forced on: T = 1, the same image); on for
    # a 70-year-old eye
    ("media", False, lambda: "colorchecker_d65", dict(fov_deg=8.0)),
    ("media", True, aged_eye_scene, dict(fov_deg=8.0, spp=1024)),
    # diffraction: on at the fovea, 3 mm pupil, an image resolving 40 c/deg of an edge in focus
    # (the edge's profile moves by 2-4 % of the white level: 16384 spp for ~7 sigma at 8 x 8 px);
    # negligible at 40 deg in a coarse image of a plane 2 D out of focus
    ("diffraction", True, far_half_plane, dict(center=(0.0, 0.0), fov_deg=0.1, pupil=3.0, spp=16384)),
    ("diffraction", False, half_plane, dict(center=(40.0, 0.0), fov_deg=2.0, pupil=3.0, spp=64)),
]


def _case_id(case):
    return f"{case[0]}-{'on' if case[1] else 'off'}"


@pytest.mark.parametrize("case", CASES, ids=_case_id)
def test_rule(case, tmp_path):
    name, rule_on, make_scene, kw = case
    assert fx_mod.available(effect(name)), f"this build's kernels have no {name} ({', '.join(effect(name).macros)})"
    kw = dict(kw)
    base_fx = kw.pop("effects", {})
    if kw.get("eye") == "<tilted>":
        kw["eye"] = tilted_eye(tmp_path)
    kw = {"resolution": 8, "spp": 16, "progress": False, **kw}
    a = render(make_scene(), effects=base_fx, **kw)
    state = a.metadata["effects"][name]
    assert state["on"] is rule_on and state["forced"] is False, state
    b = render(make_scene(), effects={**base_fx, name: not rule_on}, **kw)
    assert b.metadata["effects"][name]["on"] is (not rule_on) and b.metadata["effects"][name]["forced"]
    z = noise_units(a, b)
    if rule_on:
        assert z > ON_MIN_Z, f"{name}: forcing it off changed the image by only {z:.2f} sigma ({state['reason']})"
    else:
        assert z < OFF_MAX_Z, f"{name}: forcing it on changed the image by {z:.2f} sigma ({state['reason']})"


def test_irradiance_approx_is_the_effect_off():
    """--irradiance approx is exact_irradiance off (a user's choice of seed eq. 3, not a rule
    that finds eq. 2 unnecessary): forcing it on gives the exact render, bit for bit, and the
    metadata's irradiance_mode follows the effect."""
    kw = dict(resolution=8, spp=16, progress=False, center=(75.0, 0.0), fov_deg=5.0)
    approx = render("uniform_radiance", irradiance="approx", **kw)
    assert approx.metadata["effects"]["exact_irradiance"]["on"] is False
    forced = render("uniform_radiance", irradiance="approx", effects={"exact_irradiance": True}, **kw)
    exact = render("uniform_radiance", **kw)
    assert forced.metadata["irradiance_mode"] == "exact" and approx.metadata["irradiance_mode"] == "approx"
    assert np.array_equal(forced.irradiance, exact.irradiance)
    assert noise_units(exact, approx) > ON_MIN_Z


# ------------------------------------------------------------------ the registry
def test_every_effect_is_in_the_kernels_but_those_still_on_their_branches():
    """Each entry's macros are tested in some kernel file (a misspelt macro would be an effect
    that never changes anything)."""
    for e in EFFECTS:
        assert e.macros and e.summary and e.name == e.name.lower()
        assert fx_mod.available(e), e
    assert len(set(NAMES)) == len(NAMES)


def test_overrides_parse_and_refuse_bad_input():
    assert fx_mod.parse_overrides(["lights=on", "textures=OFF", "lights=off"]) == {"lights": False, "textures": False}
    for bad, fragment in (("lights", "NAME=on"), ("lights=maybe", "NAME=on"), ("light=on", "'light'")):
        with pytest.raises(EffectError, match=re.escape(fragment)):
            fx_mod.parse_override(bad)
    with pytest.raises(EffectError, match="area_lights"):    # the message lists the effects
        fx_mod.parse_override("nope=on")
    with pytest.raises(EffectError, match="True"):
        fx_mod.check_overrides({"lights": "on"})
    with pytest.raises(ValueError, match="'shadows'"):
        render("uniform_radiance", resolution=2, spp=1, progress=False, effects={"shadows": True})


def _inputs(scene, eye="navarro", irradiance="exact"):
    from retinacl import eye as eye_mod

    model = eye_mod.load(eye)
    return RenderInputs(scene, model, model.surface_array(), irradiance)


def test_forced_states_keep_the_rules_verdict_and_requirements_hold():
    sc = lit_floor(panel_emission=0.0, light=POINT_LIGHT)
    fx = decide(_inputs(sc), {"textures": True})
    assert fx["textures"].on and fx["textures"].forced and fx["textures"].rule_on is False
    assert "forced on; the rule says off: no image textures" in fx["textures"].reason
    # scene forced off: the lights the rule would switch on go off, and say why
    fx = decide(_inputs(sc), {"scene": False})
    assert not fx.on("lights") and fx["lights"].reason.startswith("needs scene (off)")
    assert fx.macros()["HAVE_SCENE"] is False and fx.macros()["HAVE_LIGHTS"] is False
    with pytest.raises(EffectError, match="lights=on needs scene"):
        decide(_inputs(sc), {"scene": False, "lights": True})
    # an effect whose macro no kernel tests cannot be forced on
    ghost = fx_mod.Effect("ghost", ("HAVE_NO_SUCH_THING",), lambda i, on: (True, "always"), "a test entry")
    saved = fx_mod.EFFECTS
    try:
        fx_mod.EFFECTS = saved + (ghost,)
        assert decide(_inputs(sc))["ghost"].on is False
        with pytest.raises(EffectError, match="HAVE_NO_SUCH_THING"):
            decide(_inputs(sc), {"ghost": True})
    finally:
        fx_mod.EFFECTS = saved


def test_texture_and_checker_rules_follow_the_lighting():
    """An albedo texture matters only while something lights it; an emission texture always."""
    sc = textured_floor_unlit()   # the panel lights the floor: area_lights on, so the texture shows
    fx = decide(_inputs(sc))
    assert fx.on("area_lights") and fx.on("textures") and "lit material" in fx["textures"].reason
    fx = decide(_inputs(sc), {"area_lights": False})
    assert not fx.on("textures") and "nothing lights" in fx["textures"].reason
    assert not decide(_inputs(checker_panel(0.5, 0.5))).on("checker")
    assert decide(_inputs(checker_panel(0.5, 0.4))).on("checker")


def test_effects_are_in_the_exr_header(tmp_path):
    from retinacl.exr import read_exr

    img = render("uniform_radiance", resolution=2, spp=1, progress=False, effects={"scene": True})
    meta = read_exr(img.save(tmp_path / "u.exr", png=False))[3]
    assert set(meta["effects"]) == set(NAMES)
    scene = meta["effects"]["scene"]
    assert scene["on"] is True and scene["forced"] is True and "the rule says off" in scene["reason"]
    assert scene["macros"] == ["HAVE_SCENE"]
    assert meta["effects"]["lights"] == {"on": False, "forced": False, "reason": "no point or directional lights",
                                         "macros": ["HAVE_LIGHTS"]}
    assert meta["features"] == {"HAVE_SCENE": True, "IRRADIANCE_EXACT": True}


# ------------------------------------------------------------------ costs and --explain
def test_costs_come_from_the_benchmark_results():
    costs = fx_mod.measured_costs()
    path = Path(__file__).parents[1] / "benchmarks" / "results" / "effects.json"
    assert costs == json.loads(path.read_text())
    measured = [n for n in NAMES if any(r.get("ratio") for r in costs["effects"].get(n, {}).values())]
    assert {"scene", "lights", "textures", "exact_irradiance"} <= set(measured)
    for name in measured:
        text = fx_mod.cost_text(name, costs)
        for key, row in costs["effects"][name].items():
            if row.get("ratio"):
                assert f"{100 * (row['ratio'] - 1):+.0f} % ({costs['scenes'][key]['label']})" in text
    fake = {"scenes": {"a": {"label": "Scene A"}}, "effects": {"lights": {"a": {"ratio": 1.25}}}}
    assert fx_mod.cost_text("lights", fake) == "+25 % (Scene A)"
    assert fx_mod.cost_text("grin", fake) == "not measured"
    assert "run python benchmarks/effects.py" in fx_mod.cost_text("grin", {})


def test_explain_prints_every_effect_and_renders_nothing(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "retinacl.cli", "render", "colorchecker_d65", "--explain",
                           "--effect", "textures=on", "--effect", "area_lights=off", "-o", str(tmp_path / "x.exr")],
                          capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert list(tmp_path.iterdir()) == []
    lines = proc.stdout.splitlines()
    for name in NAMES:
        row = next(line for line in lines if line.startswith(name + " "))
        assert re.match(rf"{name}\s+(on|off)\*?\s+\S", row), row
    assert re.search(r"^lights\s+on\s+1 point/directional light on 25 diffuse materials", proc.stdout, re.M)
    assert re.search(r"^textures\s+on\*\s+forced on; the rule says off", proc.stdout, re.M)
    assert "cost " in proc.stdout and "% (ColorChecker)" in proc.stdout
    bad = subprocess.run([sys.executable, "-m", "retinacl.cli", "render", "--explain", "--effect", "lights=maybe"],
                         capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert bad.returncode == 2 and "NAME=on" in bad.stderr and "Traceback" not in bad.stderr


def test_explain_api_matches_the_render():
    sc = lit_floor(light=POINT_LIGHT)
    fx = explain(sc, resolution=2, **FLOOR_VIEW)     # the same film: diffraction's rule reads its resolution
    img = render(sc, resolution=2, spp=1, progress=False, **FLOOR_VIEW)
    assert fx.metadata() == img.metadata["effects"]


# ------------------------------------------------------------------ the diffraction rule
def test_diffraction_rule_reads_the_image_and_caches(monkeypatch, tmp_path):
    """The rule (retinacl.render_diffraction.rule) judges the image's zones (2 deg apart over its
    eccentricities) up to its Nyquist frequency (60 c/deg at most), at the object vergence its
    chief rays see nearest the eye's focus: on at the fovea with a 3 mm pupil in an image resolving
    60 c/deg of a distant half-plane, negligible for the same half-plane 0.5 m away (2 D from
    focus) there and at 40 deg in a 10 deg image (12.8 c/deg); a second ask is answered from memory, a third
    (memory cleared) from the disk cache; a scene without geometry is a uniform field: off."""
    from retinacl import diffraction
    from retinacl import eye as eye_mod
    from retinacl.render_diffraction import image_fields, image_vergences
    from retinacl.render_film import make_projection
    from retinacl.retina import RetinaGeometry

    model = eye_mod.load("navarro").configured(pupil_mm=3.0)
    geo = RetinaGeometry.from_model(model)
    fovea = make_projection(geo, 256, 256, "orthographic", 2.0, None, (0.0, 0.0))
    (lo, hi), nyq = image_fields(fovea)
    assert lo < 0.05 and 1.0 < hi < 1.6 and nyq == pytest.approx(64.0, rel=0.01)
    far = make_projection(geo, 256, 256, "orthographic", 10.0, None, (40.0, 0.0))
    (lo, hi), nyq = image_fields(far)
    assert 34.0 < lo < 36.0 and 44.0 < hi < 46.0 and nyq == pytest.approx(12.8, rel=0.01)
    distant = far_half_plane()
    near = half_plane()
    assert image_vergences(fovea, distant) == pytest.approx((0.01, 0.01), rel=0.01)
    assert image_vergences(fovea, near) == pytest.approx((2.0, 2.0), rel=0.02)

    monkeypatch.setenv("RETINACL_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(diffraction, "_RULE_MEMORY", {})
    calls = []
    real = diffraction.blur_ratio
    monkeypatch.setattr(diffraction, "blur_ratio", lambda *a, **k: calls.append(a[1]) or real(*a, **k))
    inputs = lambda proj, sc: RenderInputs(sc, model, model.surface_array(), "exact", proj)   # noqa: E731
    on, why = fx_mod.diffraction_rule(inputs(fovea, distant), {})
    assert on and "at 0 deg" in why and "to 60 c/deg" in why, why
    off, why = fx_mod.diffraction_rule(inputs(far, near), {})
    assert not off and "negligible" in why, why
    off, why_near = fx_mod.diffraction_rule(inputs(fovea, near), {})
    assert not off and re.search(r"object at (1.99|2.00) D", why_near), why_near
    n = len(calls)
    assert n >= 2 and fx_mod.diffraction_rule(inputs(fovea, distant), {})[0] is True and len(calls) == n   # memory
    diffraction._RULE_MEMORY.clear()
    assert fx_mod.diffraction_rule(inputs(fovea, near), {}) == (False, why_near) and len(calls) == n      # disk
    assert len(list(tmp_path.glob("diffraction_rule/*.npz"))) == n
    uniform = from_dict({"scene": {"name": "uniform", "background": 1.0}, "eye": LOOK})
    off, why = fx_mod.diffraction_rule(inputs(fovea, uniform), {})
    assert not off and "uniform field" in why


def test_an_images_rule_rows_are_read_back_as_one_entry(monkeypatch, tmp_path, caplog):
    """The rows of an image's zones are cached together too (render_diffraction._cached_rows): a
    new process (memory cleared) reads them without asking any zone, a damaged entry is rebuilt."""
    import logging

    from retinacl import diffraction
    from retinacl import eye as eye_mod
    from retinacl import render_diffraction as rd
    from retinacl.render_film import make_projection
    from retinacl.retina import RetinaGeometry

    monkeypatch.setenv("RETINACL_CACHE_DIR", str(tmp_path))
    model = eye_mod.load("navarro").configured(pupil_mm=3.0)
    proj = make_projection(RetinaGeometry.from_model(model), 64, 64, "orthographic", 10.0, None, (20.0, 0.0))
    monkeypatch.setattr(rd, "_LAST_ROWS", [])
    monkeypatch.setattr(diffraction, "_RULE_MEMORY", {})
    fields, rows, span, max_cpd = rd._zone_rows(model, proj, (0.5, 0.5), None)
    assert len(fields) >= 3 and len(list(tmp_path.glob("diffraction_rows/*.npz"))) == 1

    def asked(*a, **k):
        raise AssertionError("a zone's row was asked for")
    real = diffraction.zone_rule
    rd._LAST_ROWS.clear()
    diffraction._RULE_MEMORY.clear()
    monkeypatch.setattr(diffraction, "zone_rule", asked)
    again = rd._zone_rows(model, proj, (0.5, 0.5), None)
    assert np.array_equal(again[0], fields) and again[1] == rows and again[2:] == (span, max_cpd)
    (entry,) = tmp_path.glob("diffraction_rows/*.npz")
    entry.write_bytes(b"not a zip")
    rd._LAST_ROWS.clear()
    monkeypatch.setattr(diffraction, "zone_rule", real)
    with caplog.at_level(logging.WARNING, logger="retinacl.cache"):
        assert rd._zone_rows(model, proj, (0.5, 0.5), None)[1] == rows
    assert any("unreadable" in r.getMessage() for r in caplog.records) and entry.exists()


# ------------------------------------------------------------------ what an emissive scene's program holds
def _functions(cl_file: str) -> set:
    from retinacl.resources import kernels_dir

    text = (kernels_dir() / cl_file).read_text()
    return set(re.findall(r"^(?:inline|__kernel)\s+[\w\s\*]*?\b(\w+)\s*\(", text, re.M))


SHADOW_FUNCTIONS = {"lambert_direct", "area_light_sample", "bvh_any_hit_packet", "bvh_any_hit_packet_hits",
                    "bvh_any_hit_packets"}


def _preprocess(options: str, entry_files) -> str:
    import shlex

    from retinacl.device import program_source

    cc = shutil.which("gcc") or shutil.which("cpp")
    tokens, flags = shlex.split(options), []
    for i, o in enumerate(tokens):     # -DNAME, -Ipath, or "-I path" (PoCL adds its own include folder)
        if o in ("-I", "-D") and i + 1 < len(tokens):
            flags.append(o + tokens[i + 1])
        elif o.startswith(("-I", "-D")) and len(o) > 2:
            flags.append(o)
    cmd = [cc, "-E", "-P", "-x", "c", *flags, "-"] if cc.endswith("gcc") else [cc, "-P", "-x", "c", *flags, "-"]
    out = subprocess.run(cmd, input=program_source(tuple(entry_files)), capture_output=True, text=True, check=True)
    return out.stdout


def _identifiers(source: str) -> set:
    return set(re.findall(r"\b[A-Za-z_]\w*\b", source))


@pytest.fixture(scope="module")
def grey_emissive_program():
    """The program a grey, emissive-only, texture-less scene was rendered with, and its options."""
    import pyopencl as cl

    sc = from_dict({"scene": {"name": "grey", "units": "relative"}, "eye": LOOK,
                    "material": [{"name": "grey", "albedo": 0.0, "emission": 0.4}],
                    "object": [{"type": "quad", "size": [1.0, 1.0], "material": "grey", "translate": [0, 0, -1.0]}]})
    img = render(sc, resolution=4, spp=1, progress=False)
    program = img._program
    options = program.get_build_info(program.devices[0], cl.program_build_info.OPTIONS)
    return img, program, options


def test_emissive_program_has_no_texture_shadow_or_dispersion_macros(grey_emissive_program):
    img, program, options = grey_emissive_program
    macros = set(re.findall(r"-D(\w+)", options))
    assert macros == {"HAVE_SCENE", "IRRADIANCE_EXACT"}, options
    assert img.metadata["features"] == {"HAVE_SCENE": True, "IRRADIANCE_EXACT": True}
    kernels = set(program.get_info(__import__("pyopencl").program_info.KERNEL_NAMES).split(";"))
    assert "render_pass" in kernels
    assert not {k for k in kernels if "any_hit" in k or "spectral" in k or "texture" in k}, kernels


@pytest.mark.skipif(not (shutil.which("gcc") or shutil.which("cpp")), reason="no C preprocessor (gcc/cpp)")
def test_emissive_program_source_has_no_texture_shadow_or_dispersion_code(grey_emissive_program):
    """The render program's source after the C preprocessor with its own build options (what
    PoCL compiled) defines and calls no function of texture.cl, dispersion.cl or bvh_wide.cl,
    no shadow-ray shading (lambert_direct, area_light_sample) and no any-hit traversal. The
    same preprocessing with the texture, light and dispersion macros added finds every one of
    them (so the check can fail)."""
    _, _, options = grey_emissive_program
    entry = ("render.cl", "retina_fields.cl")
    banned = {"texture": _functions("texture.cl"), "dispersion": _functions("dispersion.cl") |
              {"trace_eye_packet_spectral", "trace_eye_rays_spectral"},
              "shadow": SHADOW_FUNCTIONS | _functions("bvh_wide.cl")}
    assert all(len(v) >= 3 for v in banned.values()), banned
    found = _identifiers(_preprocess(options, entry))
    for what, names in banned.items():
        assert not names & found, f"{what} code in the emissive-only program: {sorted(names & found)}"
    control = _identifiers(_preprocess(options + " -DHAVE_TEXTURES -DHAVE_LIGHTS -DHAVE_AREA_LIGHTS "
                                                 "-DHAVE_DISPERSION -DBVH_ANY_HIT", entry))
    for what, names in banned.items():
        assert names <= control, f"the control program lacks {what} code: {sorted(names - control)}"


def test_diffraction_is_off_in_spectral_renders_with_its_reason():
    # The PSF-kick tables hold one wavelength band: where the diffraction rule says on (the fovea,
    # 3 mm pupil, 40 c/deg of a distant edge) but the scene's light is coloured (dispersion on),
    # diffraction is off and says why; forcing it on is refused, naming both effects.
    d = far_half_plane().to_dict()
    d["material"][0]["emission"] = [0.05, 0.2, 1.0]
    sc = from_dict(d)
    view = dict(center=(0.0, 0.0), fov_deg=0.1, pupil=3.0, resolution=8)
    fx = explain(sc, **view)
    assert fx["dispersion"].on
    assert not fx["diffraction"].on and fx["diffraction"].rule_on is None    # its costly rule is not run for nothing
    assert "dispersion is on" in fx["diffraction"].reason and "--wavelength" in fx["diffraction"].reason
    with pytest.raises(EffectError, match="diffraction=on with dispersion on"):
        explain(sc, effects={"diffraction": True}, **view)
    mono = explain(sc, effects={"dispersion": False}, **view)     # monochrome: the rule decides again
    assert mono["diffraction"].on and mono["diffraction"].rule_on


def test_diffraction_forced_off_skips_its_costly_rule():
    # The diffraction rule is float64 wave optics (seconds per zone the first time): forced off,
    # it is not evaluated (a geometric render pays nothing for it) and the state says so.
    view = dict(center=(0.0, 0.0), fov_deg=0.1, pupil=3.0, resolution=8)
    fx = explain(far_half_plane(), effects={"diffraction": False}, **view)
    d = fx["diffraction"]
    assert not d.on and d.forced and d.rule_on is None and "not evaluated" in d.reason
    assert explain(far_half_plane(), **view)["diffraction"].rule_on is True     # the rule, where it runs, says on
