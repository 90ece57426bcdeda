"""The float64 device trace (kernels/eye_trace64.cl) against its numpy twin, eye_trace.trace_reference:
the same statuses, and points, directions and paths to rounding, on random and adversarial rays."""

from pathlib import Path

import numpy as np
import pytest

from retinacl import eye, trace64
from retinacl.aim import field_direction
from retinacl.eye_trace import trace_reference
from retinacl.status import Status

# Navarro with test asphere terms on the cornea and the lens back (tests/data; not a published model)
ASPHERIC = str(Path(__file__).parent / "data" / "navarro_aspheric.toml")
ELIGIBLE = [k for k in eye.available_models() if trace64.device_eligible(eye.load(k).surface_array(float64=True))]
MODELS = ELIGIBLE + [ASPHERIC]
# The kernel keeps numpy's operation order without FMA: bit for bit without asphere terms; their
# powers (pown against libm's pow) differ in the last bits, ~1e-16 relative
RELATIVE = 1e-13


def _close(a, b):
    both_nan = np.isnan(a) & np.isnan(b)
    return np.all(both_nan | (np.abs(a - b) <= RELATIVE * np.maximum(1.0, np.abs(b))))


def _compare(ref, dev, min_ok=100, exact=False):
    assert np.array_equal(ref.status, dev.status), {s.name: int(np.sum((ref.status == s) != (dev.status == s)))
                                                     for s in Status}
    assert np.all(np.isfinite(dev.position)) and np.all(np.isfinite(dev.direction))
    for a, b in ((dev.position, ref.position), (dev.direction, ref.direction)) + \
            (((dev.path, ref.path),) if ref.path is not None else ()):
        assert a.shape == b.shape
        assert np.array_equal(a, b) if exact else _close(a, b)
    if ref.path is not None:
        assert np.all(np.isnan(dev.segment_opl)) and dev.segment_opl.shape == ref.segment_opl.shape
    assert ref.ok.sum() >= min_ok


def _rows(name):
    return eye.load(name).surface_array(float64=True)


def _has_asphere(rows):
    return bool(np.any(np.asarray(rows["asphere"])[rows["n_asphere"] > 0] != 0.0))


def test_the_default_device_traces_in_float64():
    """The project's device (PoCL's CPU device, pocl-binary-distribution) has float64: every test
    here runs the device trace; a device without it would leave the wave optics on numpy."""
    assert trace64._device() is not None


def test_every_symmetric_model_is_eligible_and_the_test_model_has_asphere_terms():
    assert {"navarro", "lotmar", "arizona", "gullstrand_le_grand"} <= set(ELIGIBLE)
    assert _has_asphere(_rows(ASPHERIC)) and trace64.device_eligible(_rows(ASPHERIC))


@pytest.mark.parametrize("name", MODELS)
def test_forward_rays_with_paths(name, rng):
    """Beams at fields up to 70 deg over the whole cornea: most reach the retina, many are
    blocked by the iris or miss a lens edge; the iris opened (as the wave optics trace) too."""
    s = _rows(name)
    n = 20_000
    d = field_direction(rng.uniform(-70, 70, n))
    d[:, 0] = rng.normal(0, 0.05, n)
    xy = rng.uniform(-4.5, 4.5, (n, 2))
    o = np.column_stack([xy, np.full(n, -2.0)])
    o[:, :2] -= d[:, :2] / d[:, 2:3] * 5.0
    for rows in (s, _open_iris(s)):
        ref = trace_reference(rows, o, d, record_path=True)
        dev = trace64._trace_device(rows, o, d, False, True)
        _compare(ref, dev, min_ok=500, exact=not _has_asphere(rows))
        assert {Status.OK, Status.MISSED} <= set(ref.status.tolist())


def _open_iris(s):
    rows = s.copy()
    rows["semi_diameter2"][int(np.flatnonzero(rows["kind"] == 1)[0])] = np.inf
    return rows


@pytest.mark.parametrize("name", MODELS)
def test_reverse_rays_from_the_retina(name, rng):
    """From retina points out through the lens, at every angle into the eye's front half:
    blocked, missed and passing rays, and internal reflection at grazing incidence."""
    s = _rows(name)
    forward = trace_reference(s, np.array([[0.0, 0.0, -1.0], [0.0, 2.0, -1.0]]), [[0, 0, 1.0], [0, -0.3, 1.0]])
    points = np.repeat(forward.position, 5000, axis=0)
    d = rng.normal(size=(len(points), 3))
    d[:, 2] = -np.abs(d[:, 2]) * rng.uniform(0.05, 3.0, len(points))
    ref = trace_reference(s, points, d, reverse=True)
    dev = trace64._trace_device(s, points, d, True, False)
    _compare(ref, dev, min_ok=50, exact=not _has_asphere(s))
    assert {Status.OK, Status.MISSED, Status.BLOCKED} <= set(ref.status.tolist())


def test_random_asphere_terms(rng):
    """a4..a10 drawn at random on every refracting surface (sags of up to ~0.1 mm at 3 mm), forward
    with paths and in reverse: the Newton refinement, its restart from the farther root, the normals."""
    s = _rows("navarro")
    refracting = np.flatnonzero(s["kind"] == 0)
    n = 20_000
    for trial in range(4):
        rows = s.copy()
        k = int(rng.integers(1, 5))
        rows["n_asphere"][refracting] = k
        rows["asphere"][refracting] = 0.0
        rows["asphere"][refracting, :k] = rng.normal(0, 1, (len(refracting), k)) * [1e-3, 1e-5, 1e-7, 1e-9][:k]
        o = np.column_stack([rng.uniform(-4, 4, (n, 2)), np.full(n, -2.0)])
        d = np.column_stack([rng.normal(0, 0.1, (n, 2)), np.ones(n)])
        _compare(trace_reference(rows, o, d, record_path=True), trace64._trace_device(rows, o, d, False, True),
                 min_ok=1000)
        forward = trace_reference(rows, np.zeros((1, 3)) + [0, 0, -1.0], [[0, 0, 1.0]])
        p = np.repeat(forward.position, n, axis=0)
        back = np.column_stack([rng.normal(0, 0.06, (n, 2)), -np.ones(n)])
        _compare(trace_reference(rows, p, back, reverse=True), trace64._trace_device(rows, p, back, True, False),
                 min_ok=1000)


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
                 min_ok=1000, exact=True)


def test_trace_falls_back_to_numpy(monkeypatch):
    """Small calls, gradient-index or tilted rows and RETINACL_HOST_TRACE=numpy use the numpy twin."""
    s = eye.load("navarro").surface_array(float64=True)
    big = trace64.MIN_DEVICE_RAYS
    opened = trace64._device() is not None
    assert trace64.use_device(s, big) == opened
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
    assert np.array_equal(a.status, b.status) and np.array_equal(a.position, b.position)


def test_a_program_the_driver_refuses_leaves_the_wave_optics_on_numpy(monkeypatch):
    from retinacl import device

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


@pytest.mark.parametrize("name", ["navarro", ASPHERIC])
def test_the_diffraction_rule_row_is_the_same_with_either_engine(name, monkeypatch):
    """The rule's whole row at 10 deg (ray aiming, pupil grid, FFT PSF, geometric spot, MTF and EE50
    errors) from the device trace and from the numpy twin: equal (bit for bit without asphere terms)."""
    from retinacl import diffraction, wavefront

    model = eye.load(name)
    rows = []
    for engine in ("device", "numpy"):
        monkeypatch.setenv("RETINACL_HOST_TRACE", engine)
        monkeypatch.setattr(wavefront, "_FIELD_MEMO", type(wavefront._FIELD_MEMO)())   # no shared wavefronts
        rows.append(diffraction.blur_ratio(model, 10.0, geometric=True, max_cpd=30.0))
    assert rows[0].keys() == rows[1].keys() and "skip" not in rows[0]
    if name == "navarro":
        assert rows[0] == rows[1]
    else:
        assert all(rows[0][k] == pytest.approx(rows[1][k], rel=1e-9, abs=1e-12) for k in rows[0])
    assert rows[0]["geometric_max_mtf_error"] > 0.0 and rows[0]["pupil_samples"] >= 32


def test_a_zero_row_or_empty_call_takes_the_numpy_path():
    s = _rows("navarro")
    o = np.tile([0.0, 0.5, -3.0], (64, 1))
    assert not trace64.use_device(s[:0], 64)
    assert np.array_equal(trace64.trace(s[:0], o, [0.0, 0.0, 1.0]).position, o)
    assert len(trace64.trace(s, np.zeros((0, 3)), np.zeros((0, 3))).status) == 0


def test_concurrent_calls_from_threads_are_correct():
    """Two threads tracing at once (one kernel object per program: its arguments are set, then it is
    enqueued; trace holds a lock across both)."""
    from concurrent.futures import ThreadPoolExecutor

    s = _rows("navarro")
    rng = np.random.default_rng(5)
    jobs = []
    for _ in range(40):
        n = int(rng.integers(8, 3000))
        o = np.column_stack([rng.uniform(-3, 3, (n, 2)), np.full(n, -2.0)])
        jobs.append((o, np.tile([0.0, 0.0, 1.0], (n, 1))))
    with ThreadPoolExecutor(2) as pool:
        got = list(pool.map(lambda j: trace64.trace(s, *j), jobs))
    for (o, d), res in zip(jobs, got):
        assert np.array_equal(res.position, trace_reference(s, o, d).position)


def test_small_calls_do_not_open_the_device(monkeypatch):
    """A one-off aim of a few rays stays on numpy until a larger call (or a render's prebuild) has
    opened the device: opening it costs a context and a program build."""
    s = _rows("navarro")
    monkeypatch.setattr(trace64, "_DEVICE", [])
    assert not trace64.use_device(s, trace64.OPEN_RAYS - 1) and trace64._DEVICE == []
    opened = trace64.use_device(s, trace64.OPEN_RAYS)
    assert trace64._DEVICE != [] and opened == (trace64._DEVICE[0] is not None)
    assert trace64.use_device(s, trace64.MIN_DEVICE_RAYS) == opened
