"""Diffraction in renders (issue 10 item 3; retinacl/render_diffraction.py, kernels/
render_diffraction.cl): the rendered point image of the aberration-free eye is the Airy
pattern, the uniform field renders the same irradiance with diffraction on as off, pixels the
tables do not cover are the pupil-sampled ones, the switch and the rule, bad input."""

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.special import j0, j1

from retinacl import eye, psf_kick
from retinacl.render_diffraction import DiffractionError
from retinacl.render_driver import render
from retinacl.scene import from_dict
from retinacl.wavefront import FieldWavefront

OVAL = Path(__file__).parent / "eye_models" / "cartesian_oval.toml"
LAMBDA_MM = 589.3e-6
N_IMAGE = 1.333
Z_FOCUS_MM = 22.216666666666665         # the oval's focus behind its vertex (tests/eye_models/cartesian_oval.toml)
NA = N_IMAGE * math.sin(math.atan(1.5 / Z_FOCUS_MM))
R1_MM = 3.8317059702075125 / (2 * math.pi) * LAMBDA_MM / NA    # first zero of J1: 0.610 lambda / NA (4.00 um)
F_OBJECT_MM = Z_FOCUS_MM / N_IMAGE      # object-space focal length: image height = f tan(angle)
SOURCE_M = 1000.0


def _disc_scene(image_radius_mm, segments=64):
    """An emissive disc (radiance 1) SOURCE_M in front of the eye, on axis, whose geometric image
    has radius image_radius_mm (the polygon's area-equivalent radius); black surround."""
    k = math.sqrt(segments * math.sin(2 * math.pi / segments) / (2 * math.pi))     # polygon area = pi (k R)^2
    radius_m = image_radius_mm / F_OBJECT_MM * SOURCE_M / k
    return from_dict({"scene": {"name": "point_source"}, "eye": {"position": [0, 0, 0], "look_at": [0, 0, -1]},
                      "material": [{"name": "source", "emission": 1.0}],
                      "object": [{"type": "disk", "radius": radius_m, "segments": segments, "material": "source",
                                  "translate": [0.0, 0.0, -SOURCE_M]}]})


def _airy_disc(r_mm, a_mm, which):
    """Independent reference: the aberration-free circular pupil's PSF (Airy) convolved with a
    uniform disc of radius a, by Hankel transforms of MTF(nu) x 2 J1(2 pi a nu) / (2 pi a nu):
    intensity (per unit total power) or encircled energy at radii r."""
    nu_c = 2 * NA / LAMBDA_MM
    nu = np.linspace(0.0, nu_c, 8001)
    s = nu / nu_c
    mtf = (2 / np.pi) * (np.arccos(s) - s * np.sqrt(1 - s * s))
    x = 2 * np.pi * a_mm * nu
    f = mtf * np.where(x > 0, 2 * j1(x) / np.where(x > 0, x, 1.0), 1.0)
    arg = 2 * np.pi * np.outer(np.atleast_1d(r_mm), nu)
    if which == "intensity":
        return 2 * np.pi * np.trapezoid(f * j0(arg) * nu, nu, axis=1)
    return 2 * np.pi * np.atleast_1d(r_mm) * np.trapezoid(f * j1(arg), nu, axis=1)


def test_point_image_is_the_airy_pattern():
    # Must show (issue 10): on the aberration-free eye (a Cartesian oval focusing a distant axial
    # point perfectly) the rendered point image has its first dark ring at 0.610 lambda / NA -
    # the radius; the "1.22 lambda / NA" is its diameter - within 2 %, and its encircled
    # energy follows the Airy pattern's 1 - J0(v)^2 - J1(v)^2 within 2 %.
    # The source is a disc whose geometric image has radius a = 0.08 r1 (a point source's image
    # would take ~1e9 samples: the renderer gathers, and a sample sees the source only when its
    # kicked chief ray lands in the source's image); that disc moves the Airy zero out by 0.65 %
    # and the encircled energy by <= 0.5 % (the Airy-disc convolution below). Pixels are r1/20
    # (0.2 um), 4096 samples each: ~3e4 samples meet the source.
    ee, airy, airy_disc, ring, dark, meta = _point_image(seed=3)
    assert meta["on"] and meta["forced"] and meta["zones_deg"] == [0.0, 2.0]
    assert np.max(np.abs(ee - airy)) < 0.02
    assert np.max(np.abs(ee - airy_disc)) < 0.02
    assert ring == pytest.approx(1.0, abs=0.02)
    assert dark < 0.01            # it is dark (Airy-disc: 0.4 % of the peak there)


def _point_image(seed, spp=4096):
    """(EE, Airy EE, Airy-disc EE at 0.1 .. 1.2 r1; ring radius / r1; darkness at the ring /
    the expected peak; diffraction metadata) of the rendered image of the test's disc."""
    a = 0.08 * R1_MM
    n = 50
    pixel = R1_MM / 20
    img = render(_disc_scene(a), eye=OVAL, fov_mm=n * pixel, resolution=n, spp=spp, effects={"diffraction": True},
                 progress=False, seed=seed)
    E = img.irradiance[..., 1].astype(np.float64)
    c = (np.arange(n) + 0.5 - n / 2) * pixel
    r = np.hypot(*np.meshgrid(c, c)).ravel()
    e = E.ravel()
    # total power: n_v^2 L G pi a^2 (L = 1), G the passing set's projected solid angle on axis
    # (psf_kick.passing_solid_angle: bisected boundary, checked against a grid in test_psf_kick)
    G = psf_kick.passing_solid_angle(FieldWavefront(eye.load(OVAL), 0.0))
    total = N_IMAGE ** 2 * G * math.pi * a * a
    # encircled energy about the axis (the image centre), 0.1 r1 .. 1.2 r1 (the image's inscribed
    # circle): each pixel's irradiance spread over its square, cut by the circle (16 x 16 points
    # per pixel; counting pixel centres inside the circle would be off by the Gauss circle problem:
    # +13 % of the area at 3 pixels)
    sub = (np.arange(16) + 0.5) / 16 - 0.5
    fine = (c[:, None] + sub[None, :] * pixel).ravel()
    rf = np.hypot(*np.meshgrid(fine, fine))
    weight = np.repeat(np.repeat(E, 16, axis=0), 16, axis=1) * (pixel / 16) ** 2 / total
    order = np.argsort(rf.ravel())
    radii = np.linspace(0.1, 1.2, 23) * R1_MM
    ee = np.cumsum(weight.ravel()[order])[np.searchsorted(rf.ravel()[order], radii) - 1]
    v = 2 * np.pi * NA * radii / LAMBDA_MM
    airy = 1 - j0(v) ** 2 - j1(v) ** 2
    # first dark ring: the minimum of the radial irradiance profile by a cubic fit over +-20 % of
    # r1 (on 2.5e4 draws from the Airy pattern this estimator scatters by 0.5 %)
    edges = np.linspace(0.8, 1.2, 21) * R1_MM
    s, _ = np.histogram(r, edges, weights=e)
    k, _ = np.histogram(r, edges)
    profile = s / k
    mid = 0.5 * (edges[1:] + edges[:-1]) / R1_MM - 1
    P = np.polynomial.polynomial
    coef = P.polyfit(mid, profile, 3)
    roots = P.polyroots(P.polyder(coef))
    roots = roots[np.isreal(roots)].real
    roots = roots[np.abs(roots) < 0.2]
    ring = 1 + roots[np.argmin(P.polyval(roots, coef))]
    peak = N_IMAGE ** 2 * G * _airy_disc([0.0], a, "intensity")[0] * math.pi * a * a
    return ee, airy, _airy_disc(radii, a, "ee"), ring, profile.min() / peak, img.metadata["diffraction"]


@pytest.mark.parametrize("irradiance", ["exact", "approx"])
def test_uniform_field_renders_the_same_irradiance_with_diffraction_on_and_off(irradiance):
    # The normalisation: a kicked sample weighs G(p), the passing set's projected solid angle,
    # taken from the same passing-pupil table whose pupil samples' weights average to it
    # (eq. 3: that mode's own factor), so a uniform radiance field gives the same irradiance
    # with diffraction on as off, to the pupil weights' own spread (~1e-5). Navarro 3 mm, zones
    # 0..4 deg and 20..24 deg.
    for centre in ((2.0, 0.0), (0.0, 22.0)):
        args = dict(center=centre, fov_deg=3.0, resolution=8, spp=16, irradiance=irradiance, progress=False)
        on = render("uniform_radiance", effects={"diffraction": True}, **args)
        off = render("uniform_radiance", effects={"diffraction": False}, **args)
        assert on.metadata["diffraction"]["on"] and not off.metadata["diffraction"]["on"]
        assert len(on.metadata["diffraction"]["zones_deg"]) >= 3
        np.testing.assert_allclose(on.irradiance, off.irradiance, rtol=2e-5)


def test_a_decentred_pupil_turns_diffraction_off_with_its_reason():
    # Liou-Brennan's pupil is decentred 0.5 mm (eye_models/liou_brennan.toml); the PSF-kick tables
    # rotate one meridian's PSFs to every azimuth and need a rotationally symmetric eye. By rule the
    # effect is off with that reason - in a foveal image resolving 40 c/deg at 3 mm, where a
    # symmetric eye's rule turns it on (the next lines check that for Navarro) - and the render goes
    # on; forced on, the error names the file, the surface, the key and what to change.
    args = dict(fov_deg=0.1, resolution=8, spp=8, pupil=3.0, progress=False)
    img = render("eye_chart_6m", eye="liou_brennan", **args)
    state = img.metadata["effects"]["diffraction"]
    assert not state["on"] and not state["forced"], state
    assert "rotationally symmetric" in state["reason"] and "decentration_mm" in state["reason"], state
    assert not img.metadata["diffraction"]["on"] and "HAVE_DIFFRACTION" not in img.metadata["features"]
    assert np.all(np.isfinite(img.irradiance)) and img.irradiance.max() > 0
    from retinacl.render_driver import explain
    assert explain("eye_chart_6m", eye="navarro", fov_deg=0.1, resolution=8, pupil=3.0)["diffraction"].on
    with pytest.raises(DiffractionError, match=r"liou_brennan\.toml.*'pupil'.*decentration_mm.*diffraction=off"):
        render("eye_chart_6m", eye="liou_brennan", effects={"diffraction": True}, **args)


def test_pixels_outside_the_zones_are_the_pupil_sampled_ones(monkeypatch):
    # Tables for 0 and 2 deg only, the image reaching 4 deg: pixels whose footprint lies beyond
    # the last zone are sampled through the pupil exactly as without diffraction (same seed, same
    # numbers: the diffraction pair is a dimension of its own), and the others are kicked.
    from retinacl import render_diffraction

    monkeypatch.setattr(render_diffraction, "zone_fields", lambda lo, hi, top: np.array([0.0, 2.0]))
    args = dict(center=(2.0, 0.0), fov_deg=4.0, resolution=32, spp=16, progress=False, seed=5)
    on = render(None, effects={"diffraction": True}, **args)
    off = render(None, effects={"diffraction": False}, **args)
    assert on.metadata["diffraction"]["zones_deg"] == [0.0, 2.0]
    ecc = on.field_deg[..., 2]
    step = 4.0 / 32
    outside = ecc > 2.0 + step          # the whole box footprint beyond the last zone
    inside = ecc < 2.0 - step
    a, b = on.irradiance[..., 1], off.irradiance[..., 1]
    np.testing.assert_allclose(a[outside], b[outside], rtol=1e-5, atol=1e-9)
    assert np.abs(a[inside] - b[inside]).max() > 0.1 * b.max()     # kicked: the letters' edges move


def _annulus_contrast(rendered, ideal, f0_cpd, deg_per_px, bw_cpd=6.0):
    """Contrast transfer of an image against its ideal image at frequencies within bw of f0
    (cycles per degree): sum Re(R conj(I)) / sum |I|^2 over the annulus, R and I the Hann-windowed
    spectra (means removed). For R = OTF x I it is the |I|^2-weighted mean of Re(OTF) there.
    Returns (value, the annulus's (fy, fx) in cycles per pixel, its weights |I|^2)."""
    h, w = ideal.shape
    win = np.outer(np.hanning(h), np.hanning(w))
    spec = lambda a: np.fft.fft2((a - a.mean()) * win)    # noqa: E731
    R, I = spec(rendered), spec(ideal)
    fy, fx = np.meshgrid(np.fft.fftfreq(h), np.fft.fftfreq(w), indexing="ij")
    ring = np.abs(np.hypot(fx, fy) / deg_per_px - f0_cpd) < bw_cpd
    weight = np.abs(I[ring]) ** 2
    return float(np.sum((R * np.conj(I)).real[ring]) / np.sum(weight)), (fy[ring], fx[ring]), weight


def test_letter_contrast_follows_the_wave_psf_with_diffraction():
    # Must show (issue 10): the 20/12.5 and 20/10 rows of the chart 6 m away at 0 deg (Navarro,
    # 3 mm, accommodated by its law for 6 m), rendered with and without diffraction. The letters'
    # contrast at their fundamental frequencies (48 and 60 c/deg: strokes of 0.625 and 0.5 arcmin)
    # against the ideal (chief-ray) image of the chart must be what the wave PSF's OTF passes with
    # diffraction, and what the ray-traced PSF's passes without. Independent references: the ideal
    # image from the chart's triangles and textures (tests/chart_reference.py), the white level from
    # a direction grid (tests/render_reference.py), the OTFs from the FFT wave PSF (retinacl.psf)
    # and from the ray-traced spot (retinacl.diffraction.geometric_spot), weighted over the same
    # frequencies as the images' spectra. Measured: diffraction on 0.047 / 0.019 against the wave
    # PSF's 0.044 / 0.015; off 0.108 / 0.085 against the ray-traced 0.105 / 0.082 (512 spp).
    from chart_reference import chief_ray_image
    from render_reference import uniform_field_irradiance

    from retinacl import diffraction, psf
    from retinacl.scene import load_scene

    scene = load_scene("eye_chart_6m")
    w, h = 120, 64
    deg_per_px = 0.25 / 60
    args = dict(center_point=(0.0, -0.033, -6.0), fov_deg=w * deg_per_px, resolution=(w, h), spp=128,
                progress=False, seed=1)
    on = render(scene, effects={"diffraction": True}, **args)
    off = render(scene, effects={"diffraction": False}, **args)
    assert on.metadata["diffraction"]["on"] and len(on.metadata["diffraction"]["vergences_D"]) > 1
    proj = on.projection
    model = proj.geometry.model
    centre = proj.retina_points(np.array([[w / 2, h / 2]]))
    white = uniform_field_irradiance(model, centre[0][0], centre[1][0])
    ideal = white * chief_ray_image(scene, proj)
    field = float(proj.geometry.eccentricity_deg(centre[0])[0])
    V = 1.0 / 6.0                                       # the chart's vergence (D)
    fw = FieldWavefront(model, field)
    wave = psf.compute(fw.refocus(fw.pupil_grid(96), V))
    c = wave.coordinates_mm
    xs, ys, ws = (a[::2] for a in diffraction.geometric_spot(model, field, None, V))   # 12 800 rays

    def otf(fy, fx, points_x, points_y, weights):
        """Re of the OTF at frequencies (cycles per mm on the tangent plane) by direct sums."""
        phase_x = np.exp(-2j * np.pi * np.outer(fx, points_x))
        phase_y = np.exp(-2j * np.pi * np.outer(fy, points_y))
        if weights.ndim == 2:         # a PSF on the grid points_x (columns) x points_y (rows)
            return np.einsum("fi,ij,fj->f", phase_y, weights, phase_x).real / weights.sum()
        return (phase_x * phase_y) @ weights / weights.sum()

    for f0 in (48.0, 60.0):
        m_on, (fy, fx), weight = _annulus_contrast(on.irradiance[..., 1], ideal, f0, deg_per_px)
        m_off, _, _ = _annulus_contrast(off.irradiance[..., 1], ideal, f0, deg_per_px)
        fy_mm, fx_mm = fy / proj.pixel_size_mm, fx / proj.pixel_size_mm
        expect_wave = float(np.sum(weight * otf(fy_mm, fx_mm, c, c, wave.intensity)) / np.sum(weight))
        expect_geo = float(np.sum(weight * otf(fy_mm, fx_mm, xs, ys, ws).real) / np.sum(weight))
        print(f"{f0:g} c/deg: on {m_on:.4f} (wave PSF {expect_wave:.4f}), off {m_off:.4f} (ray-traced {expect_geo:.4f})")
        assert expect_geo - expect_wave > 0.04           # the two PSFs differ here (near the cutoff)
        assert abs(m_on - expect_wave) < 0.012, (f0, m_on, expect_wave)
        assert abs(m_off - expect_geo) < 0.012, (f0, m_off, expect_geo)
        assert abs(m_on - expect_wave) < 0.25 * abs(m_off - expect_wave)


def test_light_spreads_by_its_own_objects_psf_across_a_silhouette():
    # The chart's lower edge against the surround at infinity: a pixel just outside the chart
    # probes the background (V = 0, 0.24 D from focus: a wider PSF) and draws its kicks from that
    # PSF, but the chart's light it gathers must spread by the chart's own PSF (V = 1/6 D). The
    # reweighting h_V(q)(delta) / h_V(p)(delta) does that: the image matches the same chart with a
    # backdrop of the surround's radiance right behind it (every probe at the chart's depth), within
    # the noise. Measured over the 2 arcmin below the edge: -0.2 % of the white level (mean), RMS
    # 0.9x the noise; without the reweighting the chart's light spilt further: +5.5 %, 2.7x.
    import tomllib

    from retinacl.resources import scenes_dir

    data = tomllib.loads((scenes_dir() / "eye_chart_6m.toml").read_text())
    plain = from_dict(data, base_dir=scenes_dir())
    data["material"].append({"name": "surround", "albedo": 0.0, "emission": 0.02})
    data["object"].append({"type": "quad", "name": "backdrop", "material": "surround", "size": [2.0, 2.0],
                           "translate": [0.0, 0.0, -6.002]})
    backdrop = from_dict(data, base_dir=scenes_dir())
    args = dict(center_point=(0.0, -0.0424, -6.0), fov_deg=120 * 0.25 / 60, resolution=(120, 32), spp=64,
                progress=False, effects={"diffraction": True})
    a = [render(plain, seed=s, **args).irradiance[..., 1] for s in (1, 2)]
    b = render(backdrop, seed=1, **args).irradiance[..., 1]
    noise = np.std(a[0] - a[1]) / math.sqrt(2)
    band = slice(17, 26)                 # rows just below the edge (row 16), 2 arcmin
    diff = a[0][band] - b[band]
    assert np.sqrt(np.mean(diff ** 2)) < 1.6 * noise * math.sqrt(2), (np.sqrt(np.mean(diff ** 2)), noise)
    assert abs(np.mean(diff)) < 0.01 * a[0].max()


def _quad_scene(distance_m):
    """An emissive 0.2 x 0.2 m quad on the line of sight, distance_m away, in a dim surround."""
    return from_dict({"scene": {"name": "quad", "units": "relative", "background": 0.02},
                      "eye": {"position": [0, 0, 0], "look_at": [0, 0, -1]},
                      "material": [{"name": "e", "emission": 1.0}],
                      "object": [{"type": "quad", "size": [0.2, 0.2], "material": "e",
                                  "translate": [0.0, 0.0, -distance_m]}]})


def test_the_depth_probe_is_cached_on_disk_and_misses_when_the_scene_changes(tmp_path, monkeypatch, caplog):
    """image_vergences casts once per scene and film: a new process (memory cleared) reads the
    answer from the disk cache without casting; a scene whose triangles moved casts again (a new
    answer); an unreadable entry is removed with a warning and cast again (the same answer). The
    render's prebuild checks say whether it will cast (depth_probe_will_cast) and, before the
    film is made, whether the scene was ever probed through this eye (depth_probe_seen)."""
    import logging

    from retinacl import bvh, render_diffraction
    from retinacl.render_film import make_projection
    from retinacl.retina import RetinaGeometry

    monkeypatch.setenv("RETINACL_CACHE_DIR", str(tmp_path))
    casts = []
    real = bvh.intersect
    monkeypatch.setattr(bvh, "intersect", lambda *a, **k: casts.append(1) or real(*a, **k))
    proj = make_projection(RetinaGeometry.from_model(eye.load("navarro")), 64, 64, "orthographic", 10.0, None,
                           (0.0, 0.0))

    def ask(scene):
        monkeypatch.setattr(render_diffraction, "_LAST_PROBE", [])    # as in a new process
        monkeypatch.setattr(render_diffraction, "_LAST_SCENE_KEY", [])
        will_cast = render_diffraction.depth_probe_will_cast(proj, scene)
        n = len(casts)
        v = render_diffraction.image_vergences(proj, scene)
        assert will_cast == (len(casts) > n)
        return v, len(casts) > n

    model = proj.geometry.model
    assert not render_diffraction.depth_probe_seen(_quad_scene(2.0), model)
    v2, cast = ask(_quad_scene(2.0))
    assert render_diffraction.depth_probe_seen(_quad_scene(2.0), model)
    assert not render_diffraction.depth_probe_seen(_quad_scene(4.0), model)
    assert not render_diffraction.depth_probe_seen(_quad_scene(2.0), model.configured(pupil_mm=2.5))
    assert cast and v2 == pytest.approx((0.0, 0.5), abs=0.01)      # the surround at 0 D, the quad at 0.5 D
    assert ask(_quad_scene(2.0)) == (v2, False)
    v4, cast = ask(_quad_scene(4.0))
    assert cast and v4 == pytest.approx((0.0, 0.25), abs=0.01)
    entry = render_diffraction._DepthProbe(proj, _quad_scene(4.0)).path
    assert len(list(entry.parent.glob("*.npz"))) == 2
    entry.write_bytes(b"not a cache entry")
    with caplog.at_level(logging.WARNING, logger="retinacl.cache"):
        assert ask(_quad_scene(4.0)) == (v4, True)
    assert any(str(entry) in r.getMessage() and "unreadable" in r.getMessage() for r in caplog.records)
    assert ask(_quad_scene(4.0)) == (v4, False)
