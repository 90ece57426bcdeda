"""Rendered retinal images checked against independent computations (issue 4)."""

import numpy as np
import pytest

from render_reference import half_plane_irradiance, uniform_field_irradiance
from render_reference import render_monochrome as render  # the RGB renderer's known answers
from retinacl import eye, spots

from retinacl.exr import read_exr, read_retina_points
from retinacl.retina import RetinaGeometry


def assert_valid_image(img):
    assert np.all(np.isfinite(img.irradiance)) and np.all(img.irradiance >= 0)
    assert np.all(np.isfinite(img.variance)) and np.all(img.variance >= 0)


# Seed Fig. 6: irradiance from a uniform unit radiance field, spherical and flat retinas.
# Model retina: the chief rays reach 81.2 deg (its edge for light); flat retina of the
# same size: 61.1 deg (retinacl/retina.py).
CASES = [("model", 0.0), ("model", 20.0), ("model", 40.0), ("model", 60.0), ("model", 81.0),
         ("flat", 0.0), ("flat", 20.0), ("flat", 40.0), ("flat", 60.0), ("flat", 61.0)]


@pytest.mark.parametrize("retina,field", CASES)
def test_uniform_radiance_matches_float64_reference(retina, field):
    model = eye.load("navarro")
    spp = 16384 if field > 70 else 4096  # 28% of the pupil is vignetted at 81 deg: noisier
    img = render("uniform_radiance", retina=retina, center=(field, 0.0), fov_deg=0.2, resolution=1, spp=spp,
                 progress=False)
    assert_valid_image(img)
    p = img.retina_points[0, 0]
    geo = RetinaGeometry.from_model(model, flat=(retina == "flat"))
    n = geo.normal(p[None])[0]
    expected = uniform_field_irradiance(model, p, n)
    got = float(img.irradiance[0, 0, 1])
    assert got == pytest.approx(expected, rel=0.01), (retina, field, got, expected)


def test_uniform_radiance_falls_faster_on_a_flat_retina():
    # Seed Fig. 6: the flat retina's irradiance decays with eccentricity, the spherical's barely.
    e = {r: [render("uniform_radiance", retina=r, center=(f, 0.0), fov_deg=0.2, resolution=1, spp=1024,
                    progress=False).irradiance[0, 0, 1] for f in (0.0, 40.0)] for r in ("model", "flat")}
    assert e["model"][1] / e["model"][0] > 0.97
    assert e["flat"][1] / e["flat"][0] < 0.6


@pytest.mark.parametrize("retina", ["model", "flat"])
def test_symmetric_scene_gives_symmetric_image(retina):
    # A rotationally symmetric scene and eye: the image equals its mirror images. At
    # 256 spp one pixel's noise is about 1% (the iris edge crosses the pupil samples),
    # so the test asks: the two halves of the image (left/right, top/bottom, the two
    # sides of the diagonal) agree to under 1%, and every pixel and its mirror pixel
    # agree within 5 standard deviations of the image's own variance channel.
    img = render("uniform_radiance", retina=retina, fov_deg=60.0, resolution=16, spp=256, progress=False)
    assert_valid_image(img)
    E = img.irradiance[..., 1].astype(np.float64)
    var = img.variance.astype(np.float64)
    assert np.all(E > 0)
    upper = np.triu(np.ones_like(E, bool), 1)
    for a, b in ((E[:, :8], E[:, 8:]), (E[:8], E[8:]), (E[upper], E.T[upper])):
        assert abs(a.mean() - b.mean()) / E.mean() < 0.01
    for flip in (lambda x: x[:, ::-1], lambda x: x[::-1, :], lambda x: x.T):
        assert np.max(np.abs(E - flip(E)) / np.sqrt(var + flip(var))) < 5.0
    if retina == "flat":  # and the image is not flat noise: on a flat retina E falls off (Fig. 6)
        assert E[0, 0] < 0.8 * E[8, 8]


def test_same_seed_same_image_and_seed_matters():
    a = render("eye_chart_6m", fov_deg=2.0, resolution=16, spp=16, progress=False, seed=7)
    b = render("eye_chart_6m", fov_deg=2.0, resolution=16, spp=16, progress=False, seed=7)
    c = render("eye_chart_6m", fov_deg=2.0, resolution=16, spp=16, progress=False, seed=8)
    assert np.array_equal(a.irradiance, b.irradiance)
    assert not np.array_equal(a.irradiance, c.irradiance)


SOURCE_RADIUS_ARCMIN = 1.0


def _point_source_scene(field_deg, distance_m=1000.0):
    a = np.radians(field_deg)
    radius = distance_m * np.tan(np.radians(SOURCE_RADIUS_ARCMIN / 60))
    return {
        "scene": {"name": f"point_{field_deg}", "units": "relative", "background": 0.0},
        "eye": {"position": [0.0, 0.0, 0.0], "look_at": [0.0, 0.0, -1.0]},
        "material": [{"name": "lamp", "albedo": 0.0, "emission": 1.0}],
        # A small disc, 1 arcmin in radius: big enough that a good share of the pupil
        # samples of a pixel in the blur find it; its own image is accounted for below.
        "object": [{"type": "disk", "radius": float(radius), "segments": 64, "material": "lamp",
                    "rotate_deg": [0.0, -field_deg, 0.0],
                    "translate": [distance_m * np.sin(a), 0.0, -distance_m * np.cos(a)]}],
    }


@pytest.mark.parametrize("field,fov_mm", [(0.0, 0.06), (20.0, 0.16)])
def test_point_source_blur_matches_spot_size(field, fov_mm):
    from retinacl.scene import from_dict

    scene = from_dict(_point_source_scene(field))
    model = eye.load("navarro")
    # the ray-traced spot is the geometric PSF: diffraction off (its rule would turn it on here)
    img = render(scene, center=(field, 0.0), fov_mm=fov_mm, resolution=96, spp=256, progress=False,
                 effects={"diffraction": False})
    assert_valid_image(img)
    E = img.irradiance[..., 1].ravel()
    pts = img.retina_points.reshape(-1, 3)
    ok = np.isfinite(pts[:, 0])
    w = E[ok] / E[ok].sum()
    centroid = w @ pts[ok]
    rms_image_um = 1000 * np.sqrt(w @ np.sum((pts[ok] - centroid) ** 2, axis=1))
    # The image must hold the whole blur: little energy near the border.
    border = np.zeros((96, 96), bool)
    border[:4], border[-4:], border[:, :4], border[:, -4:] = True, True, True, True
    assert E[border.ravel()].sum() < 0.01 * E.sum()
    spot = spots.analyse_field(model, field, n_rays=4096).rms_spot_um
    # Image = blur (x) the disc's geometric image; second moments add. The disc's image is
    # a disc of radius rho (from the chief rays of its rim), whose RMS radius is rho / sqrt 2.
    delta = SOURCE_RADIUS_ARCMIN / 60
    rim = [spots.analyse_field(model, field + s, n_rays=1) for s in (-delta, delta)]
    rho_um = 500 * np.hypot(rim[1].chief_y_mm - rim[0].chief_y_mm, rim[1].chief_z_mm - rim[0].chief_z_mm)
    expected = np.sqrt(spot ** 2 + rho_um ** 2 / 2)
    assert rms_image_um == pytest.approx(expected, rel=0.10), (rms_image_um, expected, spot, rho_um)


def test_stopping_early_still_gives_a_valid_exr(tmp_path):
    img = render("eye_chart_6m", fov_deg=4.0, resolution=64, spp=256, progress=False, time_limit=0.0,
                 tile_pixels=1024)
    assert not img.complete and img.metadata["stopped_by"].startswith("time budget")
    assert 0 < img.samples.max() < 256
    assert_valid_image(img)
    path = img.save(tmp_path / "partial.exr")
    rgb, samples, variance, meta = read_exr(path)
    assert np.array_equal(rgb, img.irradiance) and meta["complete"] is False
    assert (tmp_path / "partial.png").exists()


def test_exr_metadata_describes_the_image(tmp_path):
    img = render("eye_chart_6m", fov_deg=2.0, resolution=8, spp=16, progress=False, irradiance="approx")
    assert_valid_image(img)
    _, samples, _, meta = read_exr(img.save(tmp_path / "a.exr"))
    for key in ("eye_model", "retina", "projection", "pixel_size_mm", "projection_pixel_size_arcmin", "spp", "seed",
                "device", "render_seconds", "irradiance_quantity", "irradiance_mode"):
        assert key in meta
    assert meta["irradiance_mode"] == "approx" and meta["eye_model"] == "navarro"
    assert np.all(samples == 16)
    points = read_retina_points(tmp_path / "a.exr")
    assert np.allclose(points, img.retina_points, atol=1e-5)  # float32 channels of the pixel -> retina mapping


def _view_factor_corner(a, b, h):
    """View factor from a differential area to a parallel a x b rectangle at height h with
    a corner above it (e.g. Howell, A Catalog of Radiation Heat Transfer Configuration
    Factors, B-3; Modest, Radiative Heat Transfer, App. D)."""
    A, B = a / h, b / h
    return (A / np.sqrt(1 + A * A) * np.arctan(B / np.sqrt(1 + A * A))
            + B / np.sqrt(1 + B * B) * np.arctan(A / np.sqrt(1 + B * B))) / (2 * np.pi)


def test_area_light_on_lambertian_floor_known_answer():
    """A Lambertian floor (albedo 0.5) under a parallel emissive 2 m x 2 m ceiling panel
    (radiance 1) 1 m above: the floor below the panel's centre has radiance
    rho Le F (F = 4 F_corner(1, 1, 1) = 0.554), so its retinal image is rho Le F times the
    image of a uniform unit radiance field at the same retina point."""
    from retinacl.scene import from_dict

    scene = from_dict({
        "scene": {"name": "lit_floor", "units": "relative"},
        "eye": {"position": [0.0, 0.5, 0.8], "look_at": [0.0, 0.0, 0.0]},
        "material": [{"name": "floor", "albedo": 0.5}, {"name": "panel", "albedo": 0.0, "emission": 1.0}],
        "object": [{"type": "quad", "size": [6.0, 6.0], "material": "floor", "rotate_deg": [-90.0, 0.0, 0.0]},
                   {"type": "quad", "size": [2.0, 2.0], "material": "panel", "rotate_deg": [90.0, 0.0, 0.0],
                    "translate": [0.0, 1.0, 0.0]}],
    })
    img = render(scene, center_point=[0.0, 0.0, 0.0], fov_deg=0.1, resolution=1, spp=16384, progress=False)
    assert_valid_image(img)
    assert "HAVE_AREA_LIGHTS" in img.metadata["features"]
    model = eye.load("navarro")
    p = img.retina_points[0, 0]
    n = RetinaGeometry.from_model(model).normal(p[None])[0]
    floor_radiance = 0.5 * 1.0 * 4 * _view_factor_corner(1.0, 1.0, 1.0)
    expected = floor_radiance * uniform_field_irradiance(model, p, n)
    assert float(img.irradiance[0, 0, 1]) == pytest.approx(expected, rel=0.02)


@pytest.mark.parametrize("field", [0.0, 20.0, 40.0, 60.0])
def test_uniform_field_at_16_spp_is_free_of_pupil_edge_noise(field):
    # Issue 13: per-pixel noise of a uniform radiance field at 16 spp below 0.1 % at 0-60 deg
    # (3.8 % with the clipped-ellipse pupil bounds, whose iris-edge ring blocked 2.2 % of the
    # samples). The irradiance varies smoothly across the image: a quadratic fit takes it out.
    img = render("uniform_radiance", center=(field, 0.0), fov_deg=1.0, resolution=16, spp=16, progress=False)
    E = img.irradiance[..., 1].astype(np.float64)
    y, x = np.mgrid[0:16, 0:16] / 15.0 - 0.5
    A = np.stack([np.ones_like(x), x, y, x * x, x * y, y * y], -1).reshape(-1, 6)
    coef, *_ = np.linalg.lstsq(A, E.ravel(), rcond=None)
    noise = np.std(E.ravel() - A @ coef) / E.mean()
    assert noise < 1e-3, noise
    assert np.sqrt(img.variance.max()) / E.mean() < 1e-3   # the variance channel says so too
    assert img.metadata["pupil_samples_blocked_fraction"] < 1e-4


EDGE_PIXEL_MM = 0.02   # 4x the foveal RMS blur (spots.analyse_field: ~5 um): the blur is below a pixel


def _edge_scene(x_edge_m):
    from retinacl.scene import from_dict

    return from_dict({
        "scene": {"name": "edge", "units": "relative", "background": 0.0},
        "eye": {"position": [0.0, 0.0, 0.0], "look_at": [0.0, 0.0, -1.0], "fixation_distance_m": 6.0},
        "material": [{"name": "white", "albedo": 0.0, "emission": 1.0}],
        "object": [{"type": "quad", "size": [6.0, 6.0], "material": "white", "translate": [x_edge_m - 3.0, 0.0, -6.0]}],
    })


EDGE_SUB = 12          # reference points per pixel


_EDGE_IMAGES = {}


def _edge_image(model6, proj, x_edge_m):
    """E(x) of the edge at EDGE_SUB points a pixel along the row, +-2 px beyond it (shared by the
    filters' tests)."""
    key = (model6.accommodation_D, proj.width, round(x_edge_m, 12))
    if key not in _EDGE_IMAGES:
        xs = -2.0 + (np.arange(int((proj.width + 4) * EDGE_SUB)) + 0.5) / EDGE_SUB
        pts, nrm, _ = proj.retina_points(np.stack([xs, np.full_like(xs, 0.5)], -1))
        _EDGE_IMAGES[key] = xs, np.array([half_plane_irradiance(model6, p, n, x_edge_m * 1e3, -6000.0)
                                          for p, n in zip(pts, nrm)])
    return _EDGE_IMAGES[key]


@pytest.mark.parametrize("pixel_filter", ["box", "gaussian"])
def test_edge_profile_is_the_filtered_retinal_image(pixel_filter):
    # Issue 13 must-show: a black-white edge whose blur is below a pixel. The rendered row of
    # pixels equals the pixel filter applied to the edge's retinal image E(x), computed
    # independently: the float64 reference tracer follows a direction grid from each retina
    # point out of the eye to the half-plane (render_reference.half_plane_irradiance).
    from retinacl.pixel_filter import PixelFilter
    from retinacl.retina import RetinaGeometry

    model = eye.load("navarro")
    width = 12
    geo = RetinaGeometry.from_model(model.configured(accommodation=1 / 6.0))
    proj = geo.orthographic(width, 1, fov_mm=width * EDGE_PIXEL_MM, centre_field=(0.0, 0.0))
    h_edge, _ = proj.field_of_pixel(np.array([6.3, 0.5]))        # the edge 0.3 px into pixel 6
    x_edge_m = 6.0 * np.tan(np.radians(float(h_edge)))
    img = render(_edge_scene(x_edge_m), center=(0.0, 0.0), fov_mm=width * EDGE_PIXEL_MM, resolution=(width, 1),
                 spp=1024, pixel_filter=pixel_filter, progress=False)
    assert img.metadata["accommodation_D"] == pytest.approx(1 / 6.0)
    got = img.irradiance[0, :, 1].astype(np.float64)
    sigma = np.sqrt(img.variance[0].astype(np.float64))
    f = PixelFilter(pixel_filter)
    # E(x) along the row (upright: image right = observer's right = the dark side), by midpoint
    # quadrature of the filter over x; the edge is vertical, so E does not depend on y.
    model6 = model.configured(accommodation=img.metadata["accommodation_D"])
    xs, e = _edge_image(model6, proj, x_edge_m)
    expected = np.empty(width)
    for j in range(width):
        w = f.f1(xs - (j + 0.5))
        expected[j] = w @ e / w.sum()
    white = expected[0]   # far from the edge: the whole passing pupil sees the white half
    p0, n0, _ = proj.retina_points(np.array([[0.5, 0.5]]))
    assert white == pytest.approx(uniform_field_irradiance(model6, p0[0], n0[0]), rel=5e-3)
    assert got[0] == pytest.approx(white, rel=1e-2)     # the white level: as test_uniform_radiance_... (1 %)
    assert expected[-1] < 0.01 * white and 0.1 < expected[6] / white < 0.9
    # The profile relative to the white level (the reference's 120^2 direction grid misses ~0.4 %
    # of the pupil's area at its rim, the same for every point: the ratio keeps ~1e-4), within
    # the noise (variance channel) and 1e-3.
    assert np.all(np.abs(got / got[0] - expected / white) < 4 * sigma / got[0] + 1e-3), \
        np.column_stack([got / got[0], expected / white])
    print(f"\nedge profile ({pixel_filter}), rendered / reference: "
          + ", ".join(f"{a:.4f}/{b:.4f}" for a, b in zip(got / got[0], expected / white)))
    # The test has power: one retina point per pixel (the image before footprints) is not the box.
    if pixel_filter == "box":
        point = render(_edge_scene(x_edge_m), center=(0.0, 0.0), fov_mm=width * EDGE_PIXEL_MM, resolution=(width, 1),
                       spp=1024, pixel_filter="point", progress=False).irradiance[0, :, 1]
        assert np.max(np.abs(point - expected)) > 0.1 * white


def test_eq3_approximation_on_axis_and_its_blindness_to_vignetting():
    # Seed eq. 3 (irradiance="approx"): the radiance averaged over the passing pupil times the
    # paraxial exit pupil's A cos cos / R^2. On axis the exit pupil stands for the passing set
    # (within a few %); at 80 deg the lens edges vignette the set, which eq. 3 does not see.
    e = {m: [float(render("uniform_radiance", center=(f, 0.0), fov_deg=0.1, resolution=1, spp=64, irradiance=m,
                          progress=False).irradiance[0, 0, 1]) for f in (0.0, 80.0)] for m in ("exact", "approx")}
    assert e["approx"][0] == pytest.approx(e["exact"][0], rel=0.03)
    assert e["approx"][1] / e["approx"][0] > 1.2 * e["exact"][1] / e["exact"][0]   # measured 0.86 vs 0.64


def test_damaged_caches_heal_in_a_render(monkeypatch, tmp_path, caplog):
    # Issue 14: an unreadable cache entry (empty, truncated, garbage) is removed with a warning
    # and rebuilt; the render is the same. Every cache the renderer keeps: pupil-region and
    # chief-ray tables, and program binaries on drivers without a kernel cache of their own
    # (not PoCL, whose cache answers rebuilds: device._stores_binaries).
    from retinacl import device, pupil_region, retina

    monkeypatch.setenv("RETINACL_CACHE_DIR", str(tmp_path))

    def fresh():
        monkeypatch.setattr(pupil_region, "_MEMORY", {})
        monkeypatch.setattr(retina, "_CHIEF_CACHE", {})
        device._build.cache_clear()

    args = dict(fov_deg=1.0, resolution=4, spp=16, progress=False)
    fresh()
    good = render(**args).irradiance
    fresh()
    render(**args)
    entries = sorted(tmp_path.glob("*/*.npz"))
    kinds = {"pupil_region", "chief_rays"} | ({"programs"} if device._stores_binaries(device.get_context()[0]) else set())
    assert {e.parent.name for e in entries} >= kinds
    for damage in (lambda b: b"", lambda b: b[: len(b) // 3], lambda b: b"\x00garbage" * 50):
        for e in entries:
            if e.exists():
                e.write_bytes(damage(e.read_bytes()))
        fresh()
        caplog.clear()
        with caplog.at_level("WARNING", logger="retinacl.cache"):
            assert np.array_equal(render(**args).irradiance, good)
        assert caplog.text.count("is unreadable") >= len(kinds)
