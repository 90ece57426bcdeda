"""What makes a start fast must not change what is computed (issue 13 item 3): ray aiming's early
stops, the shared per-zone wavefronts, the faster sums of the diffraction rule and the
passing-pupil area, background program builds and the one-thread BLAS of the wave optics."""

import numpy as np
import pytest

from retinacl import aim, diffraction, eye, pupil_region, wavefront


@pytest.fixture(scope="module")
def navarro():
    return eye.load("navarro")


def test_aiming_stops_change_no_ray(navarro, monkeypatch):
    """Each ray stops at convergence, or after HOPELESS_STEPS failed traces: against all
    NEWTON_STEPS on every ray, the same converged flags and origins within 1e-13 mm, over
    fields up to and beyond the model's edge (81.x deg) and stop points inside and outside the iris."""
    rng = np.random.default_rng(7)
    R = navarro.stop.semi_diameter_mm
    fields = [0.0, 20.0, 45.0, 70.0, 80.5, 81.5, 84.0]
    points = rng.uniform(-1.3, 1.3, (40, 2)) * R
    fast = [aim.aim(navarro, aim.field_direction(f), points) for f in fields]
    monkeypatch.setattr(aim, "CONVERGED_MM", 0.0)
    monkeypatch.setattr(aim, "HOPELESS_STEPS", aim.NEWTON_STEPS + 1)
    full = [aim.aim(navarro, aim.field_direction(f), points) for f in fields]
    n_converged = 0
    for (o1, c1), (o2, c2) in zip(fast, full):
        np.testing.assert_array_equal(c1, c2)
        np.testing.assert_allclose(o1[c1], o2[c2], rtol=0, atol=1e-13)
        n_converged += int(c1.sum())
    assert 0 < n_converged < len(fields) * len(points)    # both kinds of ray were there


def test_field_wavefront_is_shared_per_configuration(navarro):
    a = wavefront.field_wavefront(navarro, 10.0)
    assert wavefront.field_wavefront(navarro, 10.0, navarro.wavelength_nm) is a
    assert wavefront.field_wavefront(eye.load("navarro"), 10.0) is a           # same surfaces, another object
    assert wavefront.field_wavefront(navarro, 12.0) is not a
    assert wavefront.field_wavefront(navarro, 10.0, 550.0) is not a
    assert wavefront.field_wavefront(navarro.configured(pupil_mm=4.0), 10.0) is not a
    assert wavefront.field_wavefront(navarro, 10.0, object_vergence_D=1.0) is not a
    assert a.pupil_grid(64) is a.pupil_grid(64) and a.rim() is a.rim()
    # the shared wavefront keeps its own model: editing the caller's object afterwards changes
    # what it asks for next, not the wavefront others get for the unedited configuration
    edited = eye.load("navarro")
    b = wavefront.field_wavefront(edited, 14.0)
    edited.stop.decentration_mm = (0.5, 0.0)
    assert wavefront.field_wavefront(eye.load("navarro"), 14.0) is b
    np.testing.assert_array_equal(b.model.surface_array(), eye.load("navarro").surface_array())
    assert wavefront.field_wavefront(edited, 14.0) is not b
    # a memoised grid is the grid a fresh instance traces
    fresh = wavefront.FieldWavefront(navarro, 10.0).pupil_grid(64)
    np.testing.assert_array_equal(fresh.opd_mm, a.pupil_grid(64).opd_mm)
    np.testing.assert_array_equal(fresh.amplitude, a.pupil_grid(64).amplitude)


def test_fourier_sums_equal_the_direct_sums():
    rng = np.random.default_rng(3)
    x = rng.normal(0.0, 0.01, 5000)
    w = rng.random(5000)
    f = np.linspace(0.0, 210.0, 64)
    direct = np.exp(-2j * np.pi * np.outer(f, x)) @ w
    np.testing.assert_allclose(diffraction.fourier_sums(f, x, w), direct, rtol=0, atol=1e-12 * w.sum())
    with pytest.raises(ValueError, match="equally spaced"):
        diffraction.fourier_sums(np.array([0.0, 1.0, 3.0]), x, w)
    with pytest.raises(ValueError, match="f\\[0\\] = 0"):
        diffraction.fourier_sums(np.array([1.0, 2.0]), x, w)


def test_passing_pupil_area_integral_is_simpson_of_the_catmull_rom_interpolant():
    """integral_r2 weights the knots directly; here Simpson's rule on pupil_region.catmull_rom."""
    rng = np.random.default_rng(5)
    residual = 0.5 + rng.random((6, pupil_region.N_PSI))
    step = np.pi / (pupil_region.N_PSI - 1)
    m = 8
    psi = np.linspace(0.0, np.pi, (pupil_region.N_PSI - 1) * m + 1)
    r2 = pupil_region.catmull_rom(pupil_region.pad_rows(residual)[:, None, :], psi[None, :], step) ** 2
    w = np.ones(len(psi))
    w[1:-1:2], w[2:-1:2] = 4.0, 2.0
    simpson = (r2 @ w) * (step / m) / 3.0
    np.testing.assert_allclose(pupil_region.integral_r2(residual, step), simpson, rtol=1e-14)


def test_a_prebuilt_program_is_the_one_built_and_its_error_is_raised_by_build_program(tmp_path):
    from retinacl import device
    from retinacl.device import KernelBuildError, build_program, finish_background_builds, prebuild_program

    good = tmp_path / "startup_good.cl"
    good.write_text("__kernel void twice(__global float *x) { x[get_global_id(0)] *= 2.0f; }\n")
    prebuild_program(["startup_good.cl"], {"STARTUP_TEST": 1}, extra_include=[tmp_path])
    program = build_program(["startup_good.cl"], {"STARTUP_TEST": 1}, extra_include=[tmp_path])
    assert program is build_program(["startup_good.cl"], {"STARTUP_TEST": 1}, extra_include=[tmp_path])
    assert "twice" in program.get_info(__import__("pyopencl").program_info.KERNEL_NAMES)
    bad = tmp_path / "startup_bad.cl"
    bad.write_text("__kernel void broken(__global float *x) { x[0] = undefined_name; }\n")
    prebuild_program(["startup_bad.cl"], extra_include=[tmp_path])      # returns at once
    finish_background_builds()                                            # waits, raises nothing
    assert all(f.done() for f in device._PENDING.values())
    with pytest.raises(KernelBuildError, match="undefined_name"):
        build_program(["startup_bad.cl"], extra_include=[tmp_path])


def test_wave_optics_run_on_one_blas_thread():
    import threadpoolctl
    from retinacl.blas_threads import single_threaded_blas

    blas = [p for p in threadpoolctl.threadpool_info() if p["user_api"] == "blas"]
    assert blas, "numpy's BLAS is not visible to threadpoolctl"
    with single_threaded_blas():
        assert all(p["num_threads"] == 1 for p in threadpoolctl.threadpool_info() if p["user_api"] == "blas")


def test_a_render_uses_the_program_it_prebuilt(monkeypatch):
    """The render program's background build is the one the render uses: its arguments (the
    effects' macros and the pupil table's kind) are guessed right, so it is built once and
    nothing is left pending (a symmetric and an asymmetric eye)."""
    from retinacl import device, render
    from retinacl.render_driver import RENDER_PROGRAM

    calls = []
    real = device._build

    def counting(ctx, source, options, includes=()):
        calls.append((source, options))
        return real(ctx, source, options, includes)

    monkeypatch.setattr(device, "_build", counting)
    monkeypatch.setattr(device, "_PENDING", {})     # not the builds other tests' renders left unclaimed
    render_source = device.program_source(RENDER_PROGRAM)
    for eye_name in ("navarro", "liou_brennan"):
        calls.clear()
        render(eye=eye_name, resolution=16, spp=1, progress=False, effects={"diffraction": False})
        built = [options for source, options in calls if source == render_source]
        assert len(built) == 1, built
        # every background build was claimed: none was started that this render did not need
        # (the BVH's is not: diffraction is off; the table's only for a table not cached)
        assert not device._PENDING, (eye_name, [a[1][-80:] for a in device._PENDING])


def test_a_warm_render_builds_only_the_render_program(monkeypatch):
    """Rendered again (every cache warm: the depth probe, the rule's rows, the PSF-kick and
    passing-pupil tables), a render with the diffraction rule builds neither the BVH program (the
    probe is read from the disk cache) nor the float64 eye trace's (no wave optics run), in the
    background or otherwise: only the render program, and nothing is left pending."""
    from retinacl import device, render
    from retinacl.render_driver import RENDER_PROGRAM

    calls = []
    real = device._build

    def counting(ctx, source, options, includes=()):
        calls.append(source)
        return real(ctx, source, options, includes)

    monkeypatch.setattr(device, "_build", counting)
    monkeypatch.setattr(device, "_PENDING", {})
    settings = dict(resolution=16, spp=1, progress=False)
    render(**settings)
    device.finish_background_builds()
    calls.clear()
    monkeypatch.setattr(device, "_PENDING", {})    # what the first render prebuilt and did not need
    image = render(**settings)
    assert "diffraction" in image.metadata["effects"] and "forced" not in image.metadata["effects"]["diffraction"]["reason"]
    assert calls == [device.program_source(RENDER_PROGRAM)]
    assert not device._PENDING


def test_region_is_cached_tells_whether_region_for_would_build(cl_context):
    from retinacl import pupil_region
    from retinacl.retina import RetinaGeometry

    ctx, queue = cl_context[:2]
    geometry = RetinaGeometry.from_model(eye.load("navarro").configured(pupil_mm=3.21))
    assert not pupil_region.region_is_cached(geometry, "startup-test device")
    pupil_region.region_for(geometry, ctx, queue, "startup-test device")
    assert pupil_region.region_is_cached(geometry, "startup-test device")


def test_a_table_built_in_the_background_is_the_one_built_in_place(cl_context):
    """pupil_region.start_build's table (its own queue, the build thread) is claimed by
    region_for and equals the table region_for builds itself; a table in memory starts nothing."""
    from retinacl import pupil_region
    from retinacl.retina import RetinaGeometry

    ctx, queue = cl_context[:2]
    for model in (eye.load("navarro").configured(pupil_mm=3.37), eye.load("liou_brennan").configured(pupil_mm=3.37)):
        geometry = RetinaGeometry.from_model(model)
        in_place = pupil_region.region_for(geometry, ctx, queue, "in-place device")
        pupil_region.start_build(geometry, ctx, "background device")
        key, _ = pupil_region._region_key(geometry, "background device")
        assert key in pupil_region._BUILDS
        background = pupil_region.region_for(geometry, ctx, queue, "background device")
        assert key not in pupil_region._BUILDS                      # claimed
        assert type(background) is type(in_place)
        for name in ("frames", "residual", "cdf"):
            np.testing.assert_array_equal(getattr(background, name), getattr(in_place, name))
        pupil_region.start_build(geometry, ctx, "background device")
        assert key not in pupil_region._BUILDS                      # in memory: nothing to build


def test_a_cold_default_render_imports_no_scipy(tmp_path):
    """scipy's import costs a first render ~0.3 s (scipy.fft and scipy.special): the default
    image (12.8 c/deg, EE50 not tested) computes its rule and tables with numpy's FFT, so a
    cold render at the default framing, with every cache empty, leaves scipy unimported. A
    rule that tests EE50 still gets its exact encircled energies (scipy.special.j1)."""
    import json
    import os
    import subprocess
    import sys

    code = ("import sys, json; from retinacl import render; "
            "im = render(spp=1, progress=False); "
            "print(json.dumps([im.metadata['effects']['diffraction']['reason'], "
            "sorted(m for m in sys.modules if m.split('.')[0] == 'scipy')]))")
    env = dict(os.environ, RETINACL_CACHE_DIR=str(tmp_path))
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    reason, scipy_modules = json.loads(out.stdout.strip().splitlines()[-1])
    assert "MTF is off by" in reason and reason.endswith(": on")    # the rule ran, from empty caches
    assert scipy_modules == []
