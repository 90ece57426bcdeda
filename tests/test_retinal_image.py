"""Readable outputs (issue 14): the EXR round trip, the mapping channels and the pixel <->
visual field helpers against the geometry, strict JSON metadata with every field-of-view
key, non-square images, honest stops from the API, documented parameters."""

import inspect
import json
import math
import threading
import _thread

import numpy as np
import pytest

import retinacl
from render_reference import render_monochrome as render  # the RGB renderer's outputs
from retinacl.exr import FIELD_CHANNELS, RETINA_CHANNELS, read_channels
from retinacl.retinal_image import RetinalImage, tone_map


def strict(text):
    def refuse(constant):
        raise ValueError(f"non-finite constant {constant} in metadata")

    return json.loads(text, parse_constant=refuse)


@pytest.fixture(scope="module")
def chart(tmp_path_factory):
    img = render("eye_chart_6m", center=(10.0, 2.0), fov_deg=3.0, resolution=(24, 16), spp=16, progress=False)
    path = img.save(tmp_path_factory.mktemp("chart") / "chart.exr")
    return img, path


def test_round_trip(chart):
    img, path = chart
    loaded = RetinalImage.load(path)
    assert np.array_equal(loaded.irradiance, img.irradiance) and loaded.irradiance.shape == (16, 24, 3)
    assert np.array_equal(loaded.samples, img.samples) and np.array_equal(loaded.variance, img.variance)
    assert loaded.metadata == strict(json.dumps(loaded.metadata)) and loaded.complete
    assert loaded.metadata["spp"] == img.metadata["spp"] and loaded.metadata["eye_model"] == "navarro"
    # The mapping channels (float32, device) against the float64 host mapping of the pixel centres.
    np.testing.assert_allclose(loaded.retina_points, img.retina_points, atol=1e-5)
    np.testing.assert_allclose(loaded.field_deg, img.field_deg, atol=2e-5)
    channels, _ = read_channels(path)
    assert set(RETINA_CHANNELS + FIELD_CHANNELS) <= set(channels)


def test_pixel_field_helpers_agree_with_the_geometry(chart):
    img, path = chart
    loaded = RetinalImage.load(path)          # rebuilt from the metadata alone, no eye model
    h, w = img.shape
    # The image centre is the asked centre; the eccentricity channel is the field angle.
    for image in (img, loaded):
        x, y = image.field_to_pixel(10.0, 2.0)
        assert (float(x), float(y)) == pytest.approx((w / 2, h / 2), abs=1e-6)
        fh, fv = image.pixel_to_field(w / 2, h / 2)
        assert (float(fh), float(fv)) == pytest.approx((10.0, 2.0), abs=1e-6)
    f = img.field_deg
    np.testing.assert_allclose(f[..., 2], np.hypot(f[..., 0], f[..., 1]), atol=1e-9)
    # Upright: right in the image is right in the field, down is down.
    assert f[8, 20, 0] > f[8, 3, 0] and f[2, 12, 1] > f[14, 12, 1]
    # Round trip of random pixels, and against the retina points through the chief-ray table.
    rng = np.random.default_rng(3)
    px = rng.uniform(0, w, 200), rng.uniform(0, h, 200)
    fh, fv = loaded.pixel_to_field(*px)
    back = loaded.field_to_pixel(fh, fv)
    np.testing.assert_allclose(np.stack(back), np.stack(px), atol=1e-6)
    geo = img.projection.geometry
    np.testing.assert_allclose(np.stack(geo.field_of_point(img.retina_points)), np.stack([f[..., 0], f[..., 1]]),
                               atol=1e-9)


def test_equidistant_and_flat_mapping_round_trip(tmp_path):
    img = render("uniform_radiance", retina="flat", projection="equidistant", fov_deg=140.0, resolution=(20, 12),
                 spp=1, progress=False)
    loaded = RetinalImage.load(img.save(tmp_path / "eq.exr"))
    fh, fv = loaded.pixel_to_field(np.array([3.3, 10.0]), np.array([5.5, 6.0]))
    assert (float(fh[1]), float(fv[1])) == pytest.approx((0.0, 0.0), abs=1e-9)
    x, y = loaded.field_to_pixel(fh, fv)
    np.testing.assert_allclose([x, y], [[3.3, 10.0], [5.5, 6.0]], atol=1e-9)
    off = np.isnan(loaded.field_deg[..., 2])       # a flat retina reaches 61 deg: the corners are off
    assert off[0, 0] and not off[6, 10] and np.all(np.isnan(loaded.retina_points[off]))
    assert np.all(loaded.irradiance[0, 0] == 0)     # a footprint wholly off the retina gets nothing
    assert np.all(loaded.irradiance[3:9, 4:16] > 0)


@pytest.mark.parametrize("kwargs", [dict(fov_deg=2.0), dict(fov_mm=0.5), dict(projection="equidistant", fov_deg=60.0),
                                    dict(retina="flat", fov_mm=20.0), dict(center_point=(0.5, 0.2, -6.0))])
def test_metadata_is_strict_json_with_every_fov_key(tmp_path, kwargs):
    img = render("eye_chart_6m", resolution=(6, 4), spp=1, progress=False, **kwargs)
    path = img.save(tmp_path / "m.exr")
    import OpenEXR

    with OpenEXR.File(str(path)) as f:
        meta = strict(f.header()["retinacl"])
    for key in ("projection_fov_deg", "projection_fov_mm", "projection_fov_deg_vertical", "projection_fov_mm_vertical"):
        assert key in meta and isinstance(meta[key], float) and meta[key] > 0, (key, meta.get(key))
    assert meta["projection_width"] == 6 and meta["projection_height"] == 4
    if "fov_mm" in kwargs:
        assert meta["projection_fov_mm"] == pytest.approx(kwargs["fov_mm"])
    if "fov_deg" in kwargs:
        assert meta["projection_fov_deg"] == pytest.approx(kwargs["fov_deg"])
    assert meta["projection_fov_deg_vertical"] < meta["projection_fov_deg"]   # 4 rows against 6 columns


def test_partial_metadata_is_strict_json_too():
    img = render(resolution=64, spp=4096, time_limit=0.0, progress=False, tile_pixels=256)
    assert not img.complete
    meta = strict(json.dumps(retinacl.exr.strict_json(img.metadata), allow_nan=False))
    assert meta["stopped_by"].startswith("time budget")


def test_default_render_frames_the_whole_central_chart():
    img = render(resolution=32, spp=1, progress=False)
    w, h = 32, 32
    # The chart spans 0.96 m x 0.77 m (its top 0.772 m above the 20/20 row) at 6 m.
    top = math.degrees(math.atan(0.7722 / 6.0))
    side = math.degrees(math.atan(0.48 / 6.0))
    for fh, fv in ((-side, top), (side, top), (-side, 0.0), (side, -0.2)):
        x, y = img.field_to_pixel(fh, fv)
        assert 0 < x < w and 0 < y < h, (fh, fv, x, y)


def test_api_raises_keyboard_interrupt_unless_asked(monkeypatch):
    def interrupt_soon():
        timer = threading.Timer(1.5, _thread.interrupt_main)
        timer.start()
        return timer

    timer = interrupt_soon()
    with pytest.raises(KeyboardInterrupt):
        render(resolution=64, spp=1 << 20, progress=False)
    timer.cancel()
    timer = interrupt_soon()
    img = render(resolution=64, spp=1 << 20, progress=False, on_interrupt="return")
    timer.cancel()
    assert not img.complete and img.metadata["stopped_by"] == "interrupted (Ctrl-C)"
    assert np.all(np.isfinite(img.irradiance))


def test_contradictory_arguments_are_refused():
    with pytest.raises(ValueError, match="not both"):
        render(center=(1.0, 2.0), center_point=(0.0, 0.0, -6.0), resolution=2, spp=1, progress=False)
    with pytest.raises(ValueError, match="not both"):
        render(fov_deg=2.0, fov_mm=1.0, resolution=2, spp=1, progress=False)
    with pytest.raises(ValueError, match="resolution"):
        render(resolution="640by480", spp=1, progress=False)
    with pytest.raises(ValueError, match="on_interrupt"):
        render(on_interrupt="ignore")


def test_tone_map_white_and_exposure():
    e = np.ones((40, 40, 3), np.float32)
    e[0, 0] = 10.0          # a small bright object: the 99.5th percentile is the background
    auto = tone_map(e)
    assert auto[2, 2, 0] == 255 and auto[0, 0, 0] == 255          # washed out: no difference left
    assert tone_map(e, white="max")[2, 2, 0] < 255 == tone_map(e, white="max")[0, 0, 0]
    assert tone_map(e, white=4.0)[2, 2, 0] == tone_map(e, white=2.0, exposure=-1)[2, 2, 0]
    with pytest.raises(ValueError, match="white"):
        tone_map(e, white=0.0)


def test_public_functions_document_every_parameter():
    from retinacl import render_driver

    doc = render_driver.render.__doc__
    for name in inspect.signature(render_driver.render).parameters:
        assert f"{name}:" in doc, name
    for method in (RetinalImage.save, RetinalImage.load, RetinalImage.pixel_to_field, RetinalImage.field_to_pixel):
        assert method.__doc__ and len(method.__doc__) > 40
    assert retinacl.render.__doc__ == render_driver.render.__doc__


def test_readme_says_images_are_upright_and_how_to_get_the_retinal_orientation():
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    assert "Images are *upright*" in text and "--orientation retinal" in text


def test_preview_percentile_is_numpys_bit_for_bit():
    """The PNG preview's white point takes numpy's linear percentile through one partition
    (np.percentile would import numpy.ma): the same float on random, tied, infinite and tiny
    arrays, float32 and float64, at the ends and inside."""
    from retinacl.preview import percentile_linear

    rng = np.random.default_rng(7)
    for dtype in (np.float32, np.float64):
        for n in (1, 2, 3, 7, 200, 1001, 65536):
            for kind in range(4):
                v = rng.exponential(size=n).astype(dtype)
                if kind == 1:
                    v = rng.integers(1, 4, size=n).astype(dtype)        # ties
                elif kind == 2:
                    v[rng.integers(0, n)] = np.inf
                elif kind == 3:
                    v = (v * 1e30).astype(dtype)
                for q in (99.5, 50.0, 37.3, 0.0, 100.0):
                    with np.errstate(invalid="ignore"):
                        got, want = percentile_linear(v.copy(), q), float(np.percentile(v, q))
                    assert got == want or (math.isnan(got) and math.isnan(want)), (dtype, n, kind, q, got, want)
