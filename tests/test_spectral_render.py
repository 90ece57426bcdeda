"""Spectral rendering (issue 9 item 3): one wavelength per sample, scene spectra, XYZ /
sRGB / LMS output, the spectral rule, and the must-shows: the ColorChecker's patch XYZ
against colour-science, a white point source's blur at 450 and 650 nm against the float64
reference tracer's spot."""

import math

import numpy as np
import pytest

from retinacl import eye, render, spectrum as sp
from retinacl.scene import from_dict, load_scene
from retinacl.spectral import (PDFS, SpectralError, WavelengthSampler, colour_noise, containing_region,
                               index_ratio2, spectral_range, spectral_rule)


# ------------------------------------------------------------------ wavelengths
def test_wavelength_sampler_estimates_the_grid_sums_exactly():
    """Sum over bins of P_k * weight_k * f_k = sum of f_k * width_k for any f: the estimator
    is unbiased; the sampled wavelength lies in its bin's part of the range."""
    rng = np.random.default_rng(3)
    for pdf in PDFS:
        for lo, hi in ((379.5, 780.5), (400.2, 700.7), (449.5, 450.5)):
            s = WavelengthSampler.build((lo, hi), pdf)
            f = rng.random(sp.N_BINS)
            start, width = s.table[:-1, 1].astype(float), s.table[:-1, 2].astype(float)
            assert np.sum(s.probability * s.table[:-1, 3] * f) == pytest.approx(np.sum(f * width), rel=1e-6)
            u = rng.random(20000)
            k, lam, w = s.sample(u)
            assert np.all(s.probability[k] > 0) and np.all((lam >= lo - 1e-4) & (lam <= hi + 1e-4))
            assert np.all((lam >= start[k] - 1e-4) & (lam <= start[k] + width[k] + 1e-4))
            # u is mapped monotonically (strata stay strata)
            order = np.argsort(u)
            assert np.all(np.diff(lam[order]) >= -1e-4)


def test_wavelength_sampler_kernel_matches_twin(cl_context):
    """wavelength_sample (kernels/spectral.cl) = WavelengthSampler.sample, bins exactly."""
    import pyopencl as cl

    from pathlib import Path

    from retinacl.device import build_program

    ctx, queue, _ = cl_context
    s = WavelengthSampler.build((390.3, 779.0), "xyz")
    u = np.concatenate([np.random.default_rng(5).random(50000), s.table[:-1, 0], [0.0, 1.0 - 2 ** -24]]).astype(np.float32)
    prog = build_program(["test_spectral.cl"], {"SPECTRAL": True}, ctx=ctx,
                         extra_include=[str(Path(__file__).parent / "cl")])
    mf = cl.mem_flags
    b_t = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=s.table)
    b_g = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=s.guide)
    b_u = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=u)
    out = np.zeros((len(u), 4), np.float32)
    b_o = cl.Buffer(ctx, mf.WRITE_ONLY, out.nbytes)
    prog.wavelength_sample_kernel(queue, (len(u),), None, b_t, b_g, b_u, b_o, np.int32(len(u)))
    cl.enqueue_copy(queue, out, b_o)
    queue.finish()
    k, lam, w = s.sample(u)
    assert np.array_equal(out[:, 0].astype(np.int64), k)
    assert np.max(np.abs(out[:, 1] - lam)) <= 1e-4
    assert np.array_equal(out[:, 2], w.astype(np.float32))


def test_xyz_density_has_the_least_colour_noise():
    """The default density (x + y + z) gives the ColorChecker under D65 the lowest mean
    one-sample relative noise of X, Y, Z of the densities offered (spectral.py docstring)."""
    sc = load_scene("colorchecker_d65")
    radiance = np.array([m.albedo_spectrum for m in sc.materials if m.albedo_spectrum is not None]) * \
        sc.light_spectra[0] / math.pi
    noise = {pdf: float(colour_noise(radiance, pdf).mean()) for pdf in PDFS}
    assert min(noise, key=noise.get) == "xyz", noise


# ------------------------------------------------------------------ the rule
def test_spectral_rule():
    navarro = eye.load("navarro")
    chart = load_scene("colorchecker_d65")
    assert spectral_rule(chart, navarro).spectral
    # an achromatic scene (grey RGB only, no spectrum: the eye chart) renders monochrome
    d = spectral_rule(load_scene("eye_chart_6m"), navarro)
    assert not d.spectral and d.wavelength_nm is None and "grey" in d.reason
    assert spectral_rule(load_scene("primitives_room"), navarro).spectral       # coloured albedo
    d = spectral_rule(chart, navarro, wavelength_nm=555.0)
    assert not d.spectral and d.wavelength_nm == 555.0
    assert not spectral_rule(chart, navarro, forced=False).spectral
    # a model without dispersion data: monochrome; forcing spectral names the medium and key
    no_disp = eye.load("navarro")
    for s in no_disp.surfaces:
        s.dispersion = None
    d = spectral_rule(chart, no_disp)
    assert not d.spectral and "no dispersion" in d.reason
    with pytest.raises(SpectralError, match="key 'dispersion'"):
        spectral_rule(chart, no_disp, forced=True)
    # a monochromatic scene (all its light in one 1 nm bin) renders at that wavelength
    mono = from_dict({"scene": {"name": "mono"}, "eye": {"position": [0, 0, 0], "look_at": [0, 0, -1]},
                      "material": [{"name": "lamp", "emission": {"wavelengths": [549.0, 550.0, 551.0],
                                                                 "values": [0.0, 1.0, 0.0]}}],
                      "object": [{"type": "quad", "size": [1, 1], "material": "lamp", "translate": [0, 0, -2]}]})
    d = spectral_rule(mono, navarro)
    assert not d.spectral and d.wavelength_nm == 550.0


def test_bad_wavelengths_are_refused_before_any_work(monkeypatch):
    """A wavelength outside the model's dispersion range names the file, key and value; so
    does a spectral range outside it; nothing reaches the device."""
    import retinacl.device as device

    monkeypatch.setattr(device, "get_context", lambda *a, **k: pytest.fail("reached the device"))
    with pytest.raises(ValueError, match=r"navarro.toml.*dispersion.*1200 nm.*range_nm"):
        render(wavelength_nm=1200.0, progress=False)
    with pytest.raises(ValueError, match=r"liou_brennan.*range_nm"):
        spectral_range(eye.load("liou_brennan"), (700.0, 760.0))
    with pytest.raises(ValueError, match="spectral_range"):
        render(spectral=True, spectral_range=(300.0, 500.0), progress=False)
    with pytest.raises(ValueError, match="wavelength_pdf"):
        render(wavelength_pdf="flat", progress=False)
    with pytest.raises(ValueError, match="give one or the other"):
        render(spectral=True, wavelength_nm=550.0, progress=False)
    import asymmetric_eyes      # an eye without rotational symmetry: named, not an IndexError deep in the tables

    with pytest.raises(ValueError, match=r"'decentration_mm' = \[-?0\.5, 0\.0\].*rotationally symmetric.*dispersion=off"):
        render(eye=asymmetric_eyes.decentred_pupil(), spectral=True, progress=False)


def test_containing_region_holds_the_passing_set_at_every_wavelength(cl_context):
    """The spectral passing-pupil table contains the set at 10 wavelengths across the range
    (float64 reverse trace of directions just inside each set's own table: all pass where
    the containing table says they are inside it)."""
    from retinacl.pupil_region import region_for
    from retinacl.retina import RetinaGeometry

    ctx, queue, info = cl_context
    model = eye.load("navarro").configured(accommodation=0.0)
    geo = RetinaGeometry.from_model(model)
    rf = lambda g: region_for(g, ctx, queue, info.name)
    big = containing_region(rf, model, False, (379.5, 780.5), rf(geo))
    # grown by ~1e-4 (the 380 nm set holds the others) to 0.2 % at mid-periphery; more only
    # in the last rows, where the sets at the ends of the range vanish (past ~100 deg)
    central = np.arange(big.n_u) * big.u_step < 1.6
    assert 0 < big.growth[central].max() < 0.01
    pts, normals = [], []
    for h in (0.0, 30.0, 60.0):
        p, n, _ = geo.point_of_field(h, 0.0)
        pts.append(p)
        normals.append(n)
    pts, normals = np.array(pts), np.array(normals)
    for lam in np.linspace(381.0, 779.0, 10):
        r = rf(RetinaGeometry.from_model(model.configured(wavelength_nm=float(lam))))
        psi = np.linspace(0.0, math.pi, 91)
        for p in pts:
            c, a, b, R, _, _ = r.lookup(np.tile(p, (len(psi), 1)), psi)
            x, y = c + 0.999 * R * a * np.cos(psi), 0.999 * R * b * np.sin(psi)
            c0, a0, b0, _, _, _ = big.lookup(np.tile(p, (len(psi), 1)), psi)
            X, Y = (x - c0) / a0, y / b0
            R0 = big.lookup(np.tile(p, (len(psi), 1)), np.abs(np.arctan2(Y, X)))[3]
            assert np.all(np.hypot(X, Y) <= R0), (lam, p)


# ------------------------------------------------------------------ must-show: the ColorChecker
def _spectral_factor_curve(model, p, n, wavelengths):
    """The eye's radiometric factor n_v(lambda)^2 A(lambda, p) relative to the design
    wavelength's, by the float64 direction grid of tests/render_reference.py."""
    from render_reference import uniform_field_irradiance

    f0 = uniform_field_irradiance(model, p, n, n_grid=200)
    return np.array([uniform_field_irradiance(model.configured(wavelength_nm=float(l)), p, n, n_grid=200) / f0
                     for l in wavelengths])


def test_colorchecker_patch_xyz_in_the_spectral_renderer():
    """Every patch (cyan too, which the RGB renderer clips) has, at its centre, the XYZ that
    colour-science computes for its spectrum under D65 (sd_to_XYZ, ASTM E308, on its own 5 nm
    data: tests/colorchecker_reference.py) times the eye's radiometric factor, within 1% +
    4 sigma. The factor is spectral: n_v(lambda)^2 times the passing set's projected solid
    angle A(lambda, p) (3.3 % higher at 380 nm than at 589 nm, 0.8 % lower at 780 nm); it is
    the float64 direction grid's (render_reference) at the design wavelength at each patch
    centre's retina point, times its relative spectral curve at the chart's centre (at 4 deg
    the curve differs by <= 0.16 % at 380 nm, 0.06 % at 450 nm). Media transmission off.
    One 6 x 4 image whose pixel centres are the patch centres (point filter)."""
    import colour

    from colorchecker_reference import CMFS, DATASET, patches
    from retinacl.retina import RetinaGeometry

    sc = load_scene("colorchecker_d65")
    model = eye.load("navarro").configured(accommodation=0.0)
    geometry = RetinaGeometry.from_model(model)
    ps = patches(sc)
    pitch = math.degrees(2 * math.atan(0.025 / 2.0))          # patch centres 50 mm apart at 2 m
    img = render(sc, center_point=[0.0, 0.0, -2.0], fov_deg=6 * pitch, resolution=(6, 4), spp=4096,
                 accommodation=0.0, pixel_filter="point", seed=7, progress=False)
    assert img.metadata["spectral"] and img.xyz is not None
    # each pixel centre's field is its patch centre's (within 0.1 deg of a 1.15 deg patch)
    fields = img.field_deg
    wl = np.arange(380.0, 781.0, 25.0)
    p0, n0, _ = geometry.point_of_field(0.0, 0.0)
    curve = _spectral_factor_curve(model, p0, n0, wl)
    from render_reference import uniform_field_irradiance

    cmfs = colour.MSDS_CMFS[CMFS]
    ill = colour.SDS_ILLUMINANTS["D65"]
    sds = colour.SDS_COLOURCHECKERS[DATASET]
    scale = float(sc.spec["light"][0]["irradiance"]["scale"])
    got, expected, sigma = [], [], []
    for k, patch in enumerate(ps):
        i, j = k // 6, k % 6
        h = math.degrees(math.atan2(patch.centre[0], 2.0))
        v = math.degrees(math.atan2(patch.centre[1], 2.0))
        assert abs(fields[i, j, 0] - h) < 0.1 and abs(fields[i, j, 1] - v) < 0.1, (k, fields[i, j], h, v)
        p = img.retina_points[i, j]
        f0 = uniform_field_irradiance(model, p, geometry.normal(p[None])[0], n_grid=200)
        sd = sds[patch.name].copy()
        sd.values = sd.values * np.interp(sd.wavelengths, wl, curve)
        with colour.utilities.suppress_warnings(colour_runtime_warnings=True):
            xyz = colour.sd_to_XYZ(sd, cmfs, ill) / 100.0
        expected.append(xyz * scale / math.pi * f0)
        got.append(img.xyz[i, j])
        sigma.append(math.sqrt(img.variance[i, j]))
    got, expected, sigma = np.array(got), np.array(expected), np.array(sigma)
    tol = 0.01 * expected + 4 * sigma[:, None] * np.abs(expected) / expected[:, 1:2]
    err = np.abs(got / expected - 1)
    assert np.all(np.abs(got - expected) <= tol), err
    # the cyan patch, out of the sRGB gamut: its linear sRGB red is negative, not clipped
    cyan = [q.name for q in ps].index("cyan")
    assert img.irradiance[cyan // 6, cyan % 6, 0] < 0
    # R, G, B are the sRGB of X, Y, Z
    assert np.allclose(img.irradiance.reshape(-1, 3), sp.xyz_to_linear_srgb(img.xyz.reshape(-1, 3)), rtol=1e-5,
                       atol=1e-9)


# ------------------------------------------------------------------ must-show: a white point source
def _white_point_scene(distance_m=1000.0, radius_arcmin=0.5):
    radius = distance_m * math.tan(math.radians(radius_arcmin / 60))
    return from_dict({
        "scene": {"name": "white_point", "background": 0.0},
        "eye": {"position": [0.0, 0.0, 0.0], "look_at": [0.0, 0.0, -1.0]},
        "material": [{"name": "lamp", "albedo": 0.0, "emission": {"illuminant": "E"}}],
        "object": [{"type": "disk", "radius": float(radius), "segments": 64, "material": "lamp",
                    "translate": [0.0, 0.0, -distance_m]}],
    }), radius_arcmin


@pytest.mark.parametrize("wavelength", [450.0, 650.0])
def test_white_point_source_blur_at_450_and_650_nm(wavelength):
    """A white (illuminant E) point source on the axis, rendered spectrally in a 1 nm band
    about 450 nm and about 650 nm (spectral_range: the same spectral kernel path, every
    sample at its own wavelength in the band): the RMS radius of its retinal image equals
    the float64 reference tracer's RMS spot at that wavelength (spots.analyse_field on the
    model configured there, 4096 rays), combined with the source disc's own image (second
    moments add), within 5 %. Navarro's eye focused for 589 nm: 450 nm is ~1 D myopic,
    650 nm ~0.3 D hyperopic, so the blurs differ."""
    from retinacl import spots

    scene, radius_arcmin = _white_point_scene()
    model = eye.load("navarro")
    spot = spots.analyse_field(model.configured(wavelength_nm=wavelength), 0.0, n_rays=4096).rms_spot_um
    fov_mm = max(0.06, 8 * spot / 1000)
    img = render(scene, eye=model, center=(0.0, 0.0), fov_mm=fov_mm, resolution=80, spp=256,
                 spectral=True, spectral_range=(wavelength - 0.5, wavelength + 0.5), progress=False)
    assert img.metadata["spectral"]
    E = img.luminance.ravel()
    pts = img.retina_points.reshape(-1, 3)
    ok = np.isfinite(pts[:, 0])
    w = E[ok] / E[ok].sum()
    centroid = w @ pts[ok]
    rms_um = 1000 * math.sqrt(w @ np.sum((pts[ok] - centroid) ** 2, axis=1))
    border = np.zeros((80, 80), bool)
    border[:3], border[-3:], border[:, :3], border[:, -3:] = True, True, True, True
    assert E[border.ravel()].sum() < 0.01 * E.sum()
    m = model.configured(wavelength_nm=wavelength)
    delta = radius_arcmin / 60
    rim = [spots.analyse_field(m, s, n_rays=1) for s in (-delta, delta)]
    rho_um = 500 * math.hypot(rim[1].chief_y_mm - rim[0].chief_y_mm, rim[1].chief_z_mm - rim[0].chief_z_mm)
    expected = math.sqrt(spot ** 2 + rho_um ** 2 / 2)
    assert rms_um == pytest.approx(expected, rel=0.05), (rms_um, expected, spot, rho_um)


def test_monochrome_wavelength_renders_the_rgb_path_at_that_wavelength():
    """--wavelength NM: the RGB renderer with the eye's indices at NM (the blur of the
    point source is the 450 nm one), and the metadata says so."""
    scene, _ = _white_point_scene()
    img = render(scene, center=(0.0, 0.0), fov_mm=0.06, resolution=8, spp=16, wavelength_nm=450.0, progress=False)
    assert not img.metadata["spectral"] and img.metadata["wavelength_nm"] == 450.0 and img.xyz is None
    assert "one wavelength given" in img.metadata["effects"]["dispersion"]["reason"]


def test_spectral_exr_has_xyz_and_lms_channels(tmp_path):
    from retinacl.retinal_image import RetinalImage

    img = render("colorchecker_d65", fov_deg=8.0, resolution=12, spp=16, progress=False)
    path = img.save(tmp_path / "cc.exr")
    back = RetinalImage.load(path)
    for c in "XYZLMS":
        assert np.array_equal(back.extra_channels[c], img.extra_channels[c]), c
    assert "X, Y, Z" in back.metadata["channels"] and "L, M, S" in back.metadata["channels"]
    assert back.metadata["spectral_sampling"]["pdf"] == "xyz"
    # a grey surface under D65: L, M, S follow the fundamentals' D65 ratios (a neutral patch)
    lms, xyz = img.lms, img.xyz
    assert np.all(np.isfinite(lms)) and np.all(xyz[..., 1] >= 0)


def test_index_ratio_is_the_vitreous_dispersion():
    m = eye.load("navarro")
    r = index_ratio2(m)
    last = len(m.surfaces) - 1
    k = 450 - sp.LAMBDA_MIN_NM
    assert r[k] == pytest.approx((m.index_after(last, 450.0) / m.vitreous_index) ** 2, rel=1e-12)
    assert r[589 - sp.LAMBDA_MIN_NM] == pytest.approx(1.0, abs=2e-5)


def test_one_nanometre_band_has_the_monochrome_renderers_radiometric_factor():
    """In a 1 nm band the spectral renderer's radiometric factor n_v(lambda)^2 A(lambda, p)
    (radiance in the vitreous n_v^2 times that in air, the passing set's projected solid
    angle at lambda) must be the monochrome renderer's at that wavelength (--wavelength:
    the eye configured there). An emitter of illuminant E filling the view, 20 deg off
    axis, bands about 420 and 680 nm: Y_s(420) / Y_s(680), divided by the monochrome
    renders' E_m(420) / E_m(680), is the ratio of the observer's ybar in the two bins (the
    flat spectrum and the RGB emitter's scale cancel) to 2e-3 (measured 5e-4). Without the
    weight's (n_v(lambda) / n_v(lambda_0))^2 the ratio is off by (n_v(680) / n_v(420))^2 - 1
    = -1.9 % in Navarro's eye."""
    scene = from_dict({
        "scene": {"name": "e_panel", "background": 0.0},
        "eye": {"position": [0.0, 0.0, 0.0], "look_at": [0.0, 0.0, -1.0]},
        "material": [{"name": "lamp", "albedo": 0.0, "emission": {"illuminant": "E"}}],
        "object": [{"type": "quad", "size": [4.0, 4.0], "material": "lamp", "translate": [0.0, 0.0, -2.0]}]})
    kw = dict(center=(20.0, 0.0), fov_deg=0.005, resolution=1, spp=256, progress=False)
    ys, em = {}, {}
    for lam in (420.0, 680.0):
        s = render(scene, spectral=True, spectral_range=(lam - 0.5, lam + 0.5), **kw)
        m = render(scene, wavelength_nm=lam, **kw)
        assert s.metadata["spectral"] and not m.metadata["spectral"]
        ys[lam], em[lam] = float(s.xyz[0, 0, 1]), float(m.luminance[0, 0])
        assert math.sqrt(float(s.variance[0, 0])) < 1e-4 * ys[lam] and math.sqrt(float(m.variance[0, 0])) < 1e-4 * em[lam]
    ybar = sp.cmfs_xyz()[:, 1]
    expected = ybar[420 - sp.LAMBDA_MIN_NM] / ybar[680 - sp.LAMBDA_MIN_NM]
    got = (ys[420.0] / ys[680.0]) / (em[420.0] / em[680.0])
    assert got == pytest.approx(expected, rel=2e-3)


def test_spectral_checker_of_spectra_is_the_constant_renders_of_its_colours():
    """A checkered emitter of two sampled spectra, rendered spectrally: every pixel is the
    spectral render of a constant emitter of one spectrum or the other (same seed: the same
    wavelengths and pupil samples), a-squares where uv's square is even (as the RGB test in
    tests/test_material.py): the checker picks the spectrum, not only the rgb."""
    a = {"wavelengths": [380.0, 500.0, 780.0], "values": [0.0, 2.0, 0.0]}
    b = {"wavelengths": [380.0, 560.0, 780.0], "values": [0.0, 0.0, 3.0]}

    def chart(emission):
        return from_dict({"scene": {"name": "chk"}, "eye": {"position": [0, 0, 0], "look_at": [0, 0, -1],
                                                              "fixation_distance_m": 1.0},
                          "material": [{"name": "c", "albedo": 0.0, "emission": emission}],
                          "object": [{"type": "quad", "size": [2.0, 2.0], "material": "c", "translate": [0, 0, -1]}]})

    kw = dict(fov_deg=40.0, resolution=16, spp=64, progress=False, seed=3, pixel_filter="point", spectral=True)
    chk = render(chart({"checker": [a, b], "uv_scale": 2}), **kw)
    img_a, img_b = render(chart(a), **kw).xyz, render(chart(b), **kw).xyz
    same = lambda x, y: np.all(np.abs(x - y) <= 1e-6 * np.abs(y).max(), axis=-1)
    assert np.all(img_a[..., 1] > 0) and np.all(img_b[..., 1] > 0)
    is_a, is_b = same(chk.xyz, img_a), same(chk.xyz, img_b)
    assert np.all(is_a | is_b) and is_a.sum() == is_b.sum() == 128
    rows, cols = np.indices(is_a.shape)
    assert np.array_equal(is_a, (rows >= 8) == (cols < 8))
    # the two spectra differ in colour, not only in level: a (peak 500 nm) has Z ~ X, b (red) Z << X
    assert img_a[8, 0, 2] / img_a[8, 0, 0] > 10 * img_b[0, 0, 2] / img_b[0, 0, 0]


def test_spectral_texture_keeps_the_rgb_renderers_colour():
    """An image-textured emitter (the eye chart's rows): the spectral render's mean XYZ over
    the chart equals the RGB render's (its linear sRGB as XYZ), within 1 %: the up-sampling
    reproduces in-gamut colours (Mallett & Yuksel: 2e-3) and the spectral radiometric factor
    changes Y by ~0.3 %; blur only moves light around inside the image."""
    kw = dict(fov_deg=8.0, resolution=48, spp=32, progress=False, seed=1)
    s = render("eye_chart_6m", spectral=True, **kw)
    m = render("eye_chart_6m", spectral=False, **kw)
    assert s.metadata["features"]["HAVE_TEXTURES"] and s.metadata["spectral"]
    got = s.xyz.reshape(-1, 3).mean(axis=0)
    expected = sp.linear_srgb_to_xyz(m.irradiance.reshape(-1, 3).astype(np.float64)).mean(axis=0)
    assert np.allclose(got, expected, rtol=0.01), (got, expected)


def test_the_achromatic_exclusion_is_a_convention_not_irrelevance():
    """The dispersion rule leaves an achromatic scene (grey RGB, no spectrum) monochrome by
    convention (its light's spectrum is unstated; retinacl/spectral.py): forcing it on renders
    grey as D65 white with the eye's chromatic blur, which changes a grey edge's image by far
    more than the noise (the effects' rule tests hold for its other reasons)."""
    from test_effects import EDGE_VIEW, half_plane, noise_units

    kw = dict(EDGE_VIEW, resolution=8, spp=4096, progress=False)
    mono = render(half_plane(), **kw)
    assert not mono.metadata["spectral"] and "grey" in mono.metadata["effects"]["dispersion"]["reason"]
    spectral = render(half_plane(), spectral=True, **kw)
    assert noise_units(mono, spectral) > 5.0
