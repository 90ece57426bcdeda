"""The float64 device trace (kernels/eye_trace64.cl) against its numpy twin, eye_trace.trace_reference:
the same statuses, and points, directions and paths to rounding, on random and adversarial rays."""

import numpy as np
import pytest

from retinacl import eye, trace64
from retinacl.aim import field_direction
from retinacl.eye_trace import trace_reference
from retinacl.status import Status

ELIGIBLE = [k for k in eye.available_models() if trace64.device_eligible(eye.load(k).surface_array(float64=True))]
TOLERANCE_MM = 1e-12      # the kernel keeps numpy's operation order without FMA: equal but for pown (aspheres)


def _compare(ref, dev, min_ok=100):
    assert np.array_equal(ref.status, dev.status), {s.name: int(np.sum((ref.status == s) != (dev.status == s)))
                                                     for s in Status}
    assert np.all(np.isfinite(dev.position)) and np.all(np.isfinite(dev.direction))
    assert np.max(np.abs(dev.position - ref.position)) <= TOLERANCE_MM
    assert np.max(np.abs(dev.direction - ref.direction)) <= TOLERANCE_MM
    if ref.path is not None:
        assert dev.path.shape == ref.path.shape
        assert np.max(np.abs(dev.path - ref.path)) <= TOLERANCE_MM
        assert np.all(np.isnan(dev.segment_opl)) and dev.segment_opl.shape == ref.segment_opl.shape
    assert ref.ok.sum() >= min_ok


def test_every_symmetric_model_is_eligible_and_lotmar_has_aspheres():
    assert {"navarro", "lotmar", "arizona", "gullstrand_le_grand"} <= set(ELIGIBLE)
    assert np.any(eye.load("lotmar").surface_array(float64=True)["n_asphere"] > 0)


@pytest.mark.parametrize("name", ELIGIBLE)
def test_forward_rays_with_paths(name, rng):
    """Beams at fields up to 70 deg over the whole cornea: most reach the retina, many are
    blocked by the iris or miss a lens edge; the iris opened (as the wave optics trace) too."""
    s = eye.load(name).surface_array(float64=True)
    n = 20_000
    d = field_direction(rng.uniform(-70, 70, n))
    d[:, 0] = rng.normal(0, 0.05, n)
    xy = rng.uniform(-4.5, 4.5, (n, 2))
    o = np.column_stack([xy, np.full(n, -2.0)])
    o[:, :2] -= d[:, :2] / d[:, 2:3] * 5.0
    for rows in (s, _open_iris(s)):
        ref = trace_reference(rows, o, d, record_path=True)
        dev = trace64._trace_device(rows, o, d / np.linalg.norm(d, axis=1, keepdims=True), False, True)
        _compare(ref, dev, min_ok=500)
        assert {Status.OK, Status.MISSED} <= set(ref.status.tolist())


def _open_iris(s):
    rows = s.copy()
    rows["semi_diameter2"][int(np.flatnonzero(rows["kind"] == 1)[0])] = np.inf
    return rows


@pytest.mark.parametrize("name", ELIGIBLE)
def test_reverse_rays_from_the_retina(name, rng):
    """From retina points out through the lens, at every angle into the eye's front half:
    blocked, missed and passing rays, and internal reflection at grazing incidence."""
    model = eye.load(name)
    s = model.surface_array(float64=True)
    forward = trace_reference(s, np.array([[0.0, 0.0, -1.0], [0.0, 2.0, -1.0]]), [[0, 0, 1.0], [0, -0.3, 1.0]])
    points = np.repeat(forward.position, 5000, axis=0)
    d = rng.normal(size=(len(points), 3))
    d[:, 2] = -np.abs(d[:, 2]) * rng.uniform(0.05, 3.0, len(points))
    ref = trace_reference(s, points, d, reverse=True)
    dev = trace64._trace_device(s, points, d / np.linalg.norm(d, axis=1, keepdims=True), True, False)
    _compare(ref, dev, min_ok=50)
    assert {Status.OK, Status.MISSED, Status.BLOCKED} <= set(ref.status.tolist())


def test_adversarial_rays(rng):
    """Rays tangent to the cornea, grazing a lens edge, parallel to the vertex planes, starting
    on a vertex, and exactly along the axis."""
    s = eye.load("navarro").surface_array(float64=True)
    r_cornea = 1.0 / float(s["c"][0])
    sd = float(np.sqrt(s["semi_diameter2"][0]))
    n = 4000
    o = np.concatenate([
        np.column_stack([np.full(n, sd), np.zeros(n), np.full(n, -5.0)]) + rng.normal(0, 1e-9, (n, 3)),   # edge
        np.column_stack([rng.uniform(-3, 3, n), rng.uniform(-3, 3, n), np.full(n, float(s["z_vertex"][2]))]),
        np.zeros((n, 3)),                                                                                  # vertex
        np.column_stack([np.zeros(n), np.zeros(n), np.linspace(-10, -1e-6, n)]),                           # axis
    ])
    d = np.concatenate([
        np.tile([0.0, 0.0, 1.0], (n, 1)) + rng.normal(0, 1e-3, (n, 3)),
        np.column_stack([rng.normal(size=n), rng.normal(size=n), rng.normal(0, 1e-9, n)]),               # parallel
        rng.normal(size=(n, 3)) * [1.0, 1.0, 0.0] + [0.0, 0.0, 1.0],
        np.tile([0.0, 0.0, 1.0], (n, 1)),
    ])
    tangent = np.column_stack([np.zeros(n), np.full(n, r_cornea), np.linspace(-5, 0, n)])   # at the sphere's edge
    o = np.concatenate([o, tangent])
    d = np.concatenate([d, np.tile([0.0, 0.0, 1.0], (n, 1))])
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    for rows in (s, _open_iris(s)):
        _compare(trace_reference(rows, o, d, record_path=True), trace64._trace_device(rows, o, d, False, True),
                 min_ok=1000)


def test_trace_falls_back_to_numpy(monkeypatch):
    """Small calls, gradient-index or tilted rows and RETINACL_HOST_TRACE=numpy use the numpy twin."""
    s = eye.load("navarro").surface_array(float64=True)
    big = trace64.MIN_DEVICE_RAYS
    assert trace64.use_device(s, big) == (trace64._device() is not None)
    assert not trace64.use_device(s, big - 1)
    monkeypatch.setenv("RETINACL_HOST_TRACE", "numpy")
    assert not trace64.use_device(s, big)
    monkeypatch.delenv("RETINACL_HOST_TRACE")
    for field, value in (("grin_steps", 8), ("frame", 1)):
        rows = s.copy()
        rows[field][1] = value
        assert not trace64.device_eligible(rows)
    o = np.tile([0.0, 0.5, -3.0], (big, 1))
    a = trace64.trace(s, o, [0.0, 0.0, 1.0])
    b = trace_reference(s, o, np.tile([0.0, 0.0, 1.0], (big, 1)))
    assert np.array_equal(a.status, b.status) and np.max(np.abs(a.position - b.position)) <= TOLERANCE_MM


def test_a_program_the_driver_refuses_leaves_the_wave_optics_on_numpy(monkeypatch):
    from retinacl import device

    if trace64._device() is None:
        pytest.skip("no float64 OpenCL device")

    def refuse(*args, **kwargs):
        raise device.KernelBuildError("OpenCL build failed (options -I...):\nno double here")

    monkeypatch.setattr(device, "build_program", refuse)
    monkeypatch.setattr(trace64, "_DEVICE", list(trace64._DEVICE))
    s = eye.load("navarro").surface_array(float64=True)
    o = np.tile([0.0, 0.5, -3.0], (trace64.MIN_DEVICE_RAYS, 1))
    with pytest.warns(RuntimeWarning, match="float64 device trace does not build"):
        a = trace64.trace(s, o, [0.0, 0.0, 1.0])
    assert trace64._device() is None and not trace64.use_device(s, 10 ** 6)
    b = trace_reference(s, o, np.tile([0.0, 0.0, 1.0], (len(o), 1)))
    assert np.array_equal(a.position, b.position) and np.array_equal(a.status, b.status)


def test_the_diffraction_rule_row_is_the_same_with_either_engine(monkeypatch):
    """The rule's whole row at 10 deg (pupil grid, FFT PSF, geometric spot, MTF and EE50 errors) from
    the device trace and from the numpy twin: equal (Navarro has no asphere terms: bit for bit)."""
    from retinacl import diffraction, wavefront

    if trace64._device() is None:
        pytest.skip("no float64 OpenCL device")
    model = eye.load("navarro")
    rows = []
    for engine in ("device", "numpy"):
        monkeypatch.setenv("RETINACL_HOST_TRACE", engine)
        monkeypatch.setattr(wavefront, "_FIELD_MEMO", type(wavefront._FIELD_MEMO)())   # no shared wavefronts
        rows.append(diffraction.blur_ratio(model, 10.0, geometric=True, max_cpd=30.0))
    assert rows[0] == rows[1]
    assert rows[0]["geometric_max_mtf_error"] > 0.0 and rows[0]["pupil_samples"] >= 32
