"""Wave-PSF kick tables and sampler (retinacl/psf_kick.py, kernels/psf_kick.cl): kernel vs
float64 twin, chi-square goodness of fit of the warp, the Airy pattern of the sampled
offsets on the aberration-free eye, the uniform-field normalisation (G), the vergence axis
(refocus vs a point-source trace), the cache and bad input."""

import math
import warnings
from pathlib import Path

import numpy as np
import pytest
from scipy import stats
from scipy.special import j0, j1

from retinacl import eye, psf_kick
from retinacl.retina import RetinaGeometry
from retinacl.eye_trace import trace_reference
from retinacl.status import Status
from retinacl.wavefront import FieldWavefront

CL_DIR = str(Path(__file__).parent / "cl")
OVAL = Path(__file__).parent / "eye_models" / "cartesian_oval.toml"
LAMBDA_MM = 589.3e-6


@pytest.fixture(scope="module")
def program(cl_context):
    from retinacl.device import build_program

    ctx, _, _ = cl_context
    return build_program(["test_psf_kick.cl"], ctx=ctx, extra_include=[CL_DIR])


@pytest.fixture(scope="module")
def navarro_tables():
    """Navarro (3 mm), zones at 0, 5 and 10 deg, vergences 0, 0.5 and 1 D (~2 s to build)."""
    return psf_kick.kick_tables(eye.load("navarro"), [0.0, 5.0, 10.0], vergences_D=[0.0, 0.5, 1.0])


@pytest.fixture(scope="module")
def oval_tables():
    return psf_kick.kick_tables(eye.load(OVAL), [0.0, 1.0], vergences_D=[0.0])


def _run(cl_context, program, name, n, args, out_shape, out_dtype=np.float32):
    import pyopencl as cl

    ctx, queue, _ = cl_context
    mf = cl.mem_flags
    out = np.empty(out_shape, out_dtype)
    b_out = cl.Buffer(ctx, mf.WRITE_ONLY, max(out.nbytes, 4))
    kargs = [cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(a))
             if isinstance(a, np.ndarray) else a for a in args]       # arrays by buffer, scalars by value
    cl.Kernel(program, name)(queue, (n,), None, *kargs, b_out)
    cl.enqueue_copy(queue, out, b_out)
    queue.finish()
    return out


def kernel_sample(cl_context, program, tables, u, vergence, xi, band=0, with_aim=False):
    """The render kernel's packet sampler (8 samples a work-item; the inputs padded to a multiple)."""
    h, data = tables.device_arrays()
    n = len(u)
    m = -(-n // 8) * 8

    def pad(a, shape):
        out = np.zeros((m,) + shape, np.float32)
        out[:n] = a
        return out

    out = _run(cl_context, program, "test_psf_kick_sample", m // 8,
               [np.array([h]), data, pad(u, ()), pad(vergence, ()), np.int32(band), pad(xi, (2,))], (m, 4))[:n]
    delta, ok = out[:, :2].astype(np.float64), out[:, 2] > 0
    return (delta, ok, out[:, 3].astype(np.float64)) if with_aim else (delta, ok)


# ------------------------------------------------------------------ device vs twin
def test_header_layout_matches_compiler(cl_context, program):
    out = _run(cl_context, program, "test_psf_kick_header_layout", 1, [], (3,), np.int32)
    dt = psf_kick.HEADER_DTYPE
    assert out.tolist() == [dt.itemsize, dt.fields["off_cdf"][1], dt.fields["aim_plane_z"][1]]


def test_kernel_sample_matches_twin(cl_context, program, navarro_tables, rng):
    kt = navarro_tables
    zu = kt._section("off_zone_u", 3)
    n = 100_000
    u = rng.uniform(-0.01, zu[-1] + 0.02, n).astype(np.float32)            # some outside the zones
    V = rng.uniform(-0.1, 1.1, n).astype(np.float32)                        # and the vergences
    xi = rng.random((n, 2)).astype(np.float32)
    # adversarial: at the nodes (no mixture), xi on the CDF values themselves, 0 and 1 - 2^-24
    k = n // 4
    u[:k] = zu[rng.integers(0, 3, k)].astype(np.float32)
    V[:k] = np.array([0.0, 0.5, 1.0], np.float32)[rng.integers(0, 3, k)]
    marg = kt.data[int(kt.header["off_cdf"]):][:kt.size]
    xi[:k // 2, 0] = marg[rng.integers(0, kt.size, k // 2)]
    xi[k // 2:k, 1] = kt.data[int(kt.header["off_cdf"]) + kt.size:][rng.integers(0, kt.size ** 2, k - k // 2)]
    xi[k:k + 100] = [0.0, 0.0]
    xi[k + 100:k + 200] = psf_kick.ONE_MINUS_EPS
    u[k + 200:k + 210] = np.nan                     # never NaN out: not covered
    V[k + 210:k + 220] = [np.nan, np.inf] * 5
    dev, dev_ok, dev_aim = kernel_sample(cl_context, program, kt, u, V, xi, with_aim=True)
    host, host_ok = kt.sample(u.astype(np.float64), V.astype(np.float64), 0, xi.astype(np.float64))
    assert np.allclose(dev_aim[dev_ok], kt.zone_data(u[dev_ok].astype(np.float64))[0], atol=1e-6)
    assert np.all(dev_aim[~dev_ok] == 0)
    assert np.array_equal(dev_ok, host_ok)
    assert 0.5 < host_ok.mean() < 0.95
    assert np.all(np.isfinite(dev)) and np.all(dev[~dev_ok] == 0) and not dev_ok[k + 200:k + 220].any()
    err = np.max(np.abs(dev - host), axis=1)
    # float32 rounding of the mixture's rescaled uniform moves a sample within its cell (measured:
    # 99.9 % within 1e-6 mm, the largest 6e-5 mm); at the nodes the cells are the same
    assert np.mean(err > 1e-6) < 5e-3
    assert np.mean(err > 1e-4) < 2e-4
    assert np.max(err[:k]) < 1e-6


def test_a_single_node_covers_its_whole_axis(cl_context, program, oval_tables, rng):
    # One vergence: every V is covered (the fixed-focus shortcut); NaN never is.
    u = np.zeros(6)
    V = np.array([0.0, 0.7, 3.0, -1.0, np.inf, np.nan])
    dev, ok = kernel_sample(cl_context, program, oval_tables, u, V, rng.random((6, 2)))
    host, host_ok = oval_tables.sample(u, V, 0, rng.random((6, 2)))
    assert ok.tolist() == host_ok.tolist() == [True] * 5 + [False]


def test_kernel_geometry_matches_twin(cl_context, program, navarro_tables, rng):
    kt = navarro_tables
    geo = RetinaGeometry.from_model(eye.load("navarro"))
    n = 2000
    zu = kt._section("off_zone_u", 3)
    u = rng.uniform(0.0, zu[-1] * 1.2, n)
    phi = rng.uniform(0, 2 * np.pi, n)
    radial = np.stack([np.cos(phi), np.sin(phi)], -1)
    p, nr = geo.point_from_param(u, radial)
    delta = rng.normal(scale=0.01, size=(n, 2))
    out = _run(cl_context, program, "test_psf_kick_geometry", n // 8,
               [np.array([kt.header]), kt.data, u.astype(np.float32), np.int32(0), p.astype(np.float32),
                nr.astype(np.float32), radial.astype(np.float32), delta.astype(np.float32)], (n, 8))
    aim, G = kt.zone_data(u.astype(np.float32).astype(np.float64))
    q = psf_kick.source_point(p, nr, radial, delta)
    d = psf_kick.chief_direction(q, aim, kt.aim_plane_z)
    assert np.allclose(out[:, 0], aim, atol=1e-6)
    assert np.allclose(out[:, 1], G, rtol=1e-5)
    assert np.allclose(out[:, 2:5], q, atol=2e-5)
    assert np.allclose(out[:, 5:8], d, atol=1e-5)
    # the source point lies on the tangent plane, |delta| from p
    assert np.allclose(np.sum((q - p) * nr, axis=-1), 0, atol=1e-12)
    assert np.allclose(np.linalg.norm(q - p, axis=-1), np.linalg.norm(delta, axis=-1), rtol=1e-12)


def test_chief_direction_is_the_chief_ray(navarro_tables):
    # The ray from a zone's retina point toward its aim point is the chief ray: reverse-traced
    # it crosses the iris at its centre and leaves along the field direction.
    model = eye.load("navarro")
    for k, field in enumerate((5.0, 10.0)):
        fw = FieldWavefront(model, field)
        aim, _ = navarro_tables.zone_data([navarro_tables.zones[0][k + 1].u])
        d = psf_kick.chief_direction(fw.image_point[None], aim, navarro_tables.aim_plane_z)
        res = trace_reference(model.surface_array(float64=True), fw.image_point[None], d, reverse=True, record_path=True)
        assert res.status[0] == Status.OK
        i_stop = model.stop_index
        assert np.linalg.norm(res.path[len(model.surface_array()) - 1 - i_stop, 0, :2]) < 1e-6   # mm from the iris centre
        assert np.allclose(-res.direction[0], fw.direction, atol=1e-8)


# ------------------------------------------------------------------ the warp
def _chi_square(counts, expected, min_expected=5.0):
    big = expected >= min_expected
    obs = np.append(counts[big], counts[~big].sum())
    exp = np.append(expected[big], expected[~big].sum())
    if exp[-1] == 0:
        obs, exp = obs[:-1], exp[:-1]
    return stats.chisquare(obs, exp * obs.sum() / exp.sum()).pvalue


@pytest.mark.parametrize("zone,vergence", [(0, 0), (2, 2)])
def test_warp_chi_square_at_a_node(navarro_tables, rng, zone, vergence):
    kt = navarro_tables
    t = kt.table_index(0, zone, vergence)
    n = 400_000
    u = np.full(n, kt._section("off_zone_u", 3)[zone])
    d, ok = kt.sample(u, np.full(n, kt.vergences_D[vergence]), 0, rng.random((n, 2)))
    assert ok.all()
    e = kt.table_edges(t)
    col = np.clip(np.searchsorted(e, d[:, 0]) - 1, 0, kt.size - 1)
    row = np.clip(np.searchsorted(e, d[:, 1]) - 1, 0, kt.size - 1)
    counts = np.bincount(row * kt.size + col, minlength=kt.size ** 2).astype(float)
    expected = kt.table_masses(t).ravel() * n
    assert _chi_square(counts, expected) > 1e-3
    # within a cell the density is uniform in the sinh coordinate s
    x0, A = kt._section("off_warp", kt.n_tables, 2)[t]
    frac = (np.arcsinh(d[:, 0] / x0) / A + 1) / 2 * kt.size - col
    busy = counts[row * kt.size + col] > 200
    assert busy.sum() > 10_000 and stats.kstest(frac[busy], "uniform").pvalue > 1e-3


def test_cell_masses_are_the_integrals_of_the_psf():
    # Cell masses from the Fourier series against Gauss-Legendre quadrature of the PSF
    # evaluated by the direct Fourier sum over the pupil (psf.intensity_at), on a coma-laden
    # field so that the PSF is asymmetric.
    from retinacl import psf

    fw = FieldWavefront(eye.load("navarro"), 20.0)
    grid = fw.pupil_grid(24)
    p = psf.compute(grid, 48)
    edges = psf_kick.sinh_edges(2e-3, math.asinh(p.window_mm / 2 / 2e-3), 12)
    m = psf_kick.cell_masses(p, edges)
    assert m.sum() == pytest.approx(1.0, abs=1e-12)
    x, w = np.polynomial.legendre.leggauss(24)
    for i, j in ((6, 6), (5, 7), (3, 6), (7, 2)):
        ya, yb, xa, xb = edges[i], edges[i + 1], edges[j], edges[j + 1]
        X, Y = np.meshgrid(xa + (x + 1) / 2 * (xb - xa), ya + (x + 1) / 2 * (yb - ya))
        W = np.outer(w, w) * (xb - xa) * (yb - ya) / 4
        exact = np.sum(W * psf.intensity_at(grid, np.stack([X, Y], -1)))
        assert m[i, j] == pytest.approx(exact, rel=1e-6, abs=1e-10)


def test_mixture_between_zones_and_vergences_is_the_interpolated_psf(navarro_tables, rng):
    # Between nodes the sample is one of the four neighbouring tables with the bilinear
    # weights: counts in a common grid of bins against the exact mixture of the tables' masses.
    kt = navarro_tables
    zu = kt._section("off_zone_u", 3)
    tz, tv = 0.3, 0.6
    u0 = zu[1] + tz * (zu[2] - zu[1])
    v0 = 0.5 + tv * 0.5
    n = 400_000
    d, ok = kt.sample(np.full(n, u0), np.full(n, v0), 0, rng.random((n, 2)))
    assert ok.all()
    edges = np.concatenate([[-1.0], np.linspace(-0.02, 0.02, 41), [1.0]])
    counts, _, _ = np.histogram2d(d[:, 1], d[:, 0], [edges, edges])
    expected = np.zeros_like(counts)
    for kz, wz in ((1, 1 - tz), (2, tz)):
        for kv, wv in ((1, 1 - tv), (2, tv)):
            expected += wz * wv * kt.binned_masses(kt.table_index(0, kz, kv), edges, edges)
    assert expected.sum() == pytest.approx(1.0, abs=1e-6)
    assert _chi_square(counts.ravel(), expected.ravel() * n) > 1e-3


# ------------------------------------------------------------------ density
def test_density_is_the_sampled_density_and_the_kernel_matches_twin(cl_context, program, navarro_tables, rng):
    # psf_kick_density (the depth reweighting's h_V(delta)) must be the pdf of what the sampler
    # draws, mixtures between zones and vergences included: for delta ~ the sampler at (u, V),
    # E[1_B(delta) / h(delta)] = the area of B (importance-sampling identity), B a box about the core.
    kt = navarro_tables
    zu = kt._section("off_zone_u", 3)
    n = 400_000
    for u0, V0 in ((zu[0], 0.0), (0.4 * zu[1] + 0.6 * zu[2], 0.3), (zu[2], 0.77)):
        d, ok = kt.sample(np.full(n, u0), np.full(n, V0), 0, rng.random((n, 2)))
        h = kt.density(np.full(n, u0), np.full(n, V0), 0, d)
        assert ok.all() and np.all(h > 0)
        half = 0.006                                   # mm: +-1.5 Airy radii
        inside = np.all(np.abs(d) < half, axis=-1)
        assert np.mean(inside / h) == pytest.approx((2 * half) ** 2, rel=0.01)
    # kernel vs twin, random and adversarial (outside the window, outside the zones, V clamped)
    m = 20_000
    u = rng.uniform(-0.01, zu[-1] * 1.1, m)
    V = rng.uniform(-0.5, 1.5, m)
    delta = rng.normal(scale=0.01, size=(m, 2)) * rng.choice([0.1, 1.0, 30.0], size=(m, 1))
    h, data = kt.device_arrays()
    dev = _run(cl_context, program, "test_psf_kick_density", m,
               [np.array([h]), data, u.astype(np.float32), V.astype(np.float32), np.int32(0),
                delta.astype(np.float32)], (m,))
    host = kt.density(u.astype(np.float32), V.astype(np.float32), 0, delta.astype(np.float32))
    assert np.all(np.isfinite(dev)) and np.all(dev >= 0)
    near = np.isclose(dev, host, rtol=1e-3, atol=1e-6 * host.max())
    assert np.mean(near) > 0.999          # float32 cell edges: a delta on a cell boundary may change cell
    assert np.array_equal(dev == 0, host == 0) or np.mean((dev == 0) != (host == 0)) < 1e-3


# ------------------------------------------------------------------ Airy
def test_sampled_offsets_are_the_airy_pattern(cl_context, program, oval_tables):
    # Must show (issue 10): on the aberration-free eye the point image has its first dark ring
    # at 0.610 lambda / NA (radius; "1.22 lambda / NA" is its diameter) within 2 % and the Airy
    # encircled energy 1 - J0(v)^2 - J1^2(v), v = 2 pi NA r / lambda, within 2 %. The samples
    # come from the device kernel. Measured (2e6 samples): ring -0.2 %, EE 0.5 % (the oval's
    # 1.3 % apodisation and the Airy tail beyond the FFT window folded inside).
    kt = oval_tables
    na = 1.333 * math.sin(math.atan(1.5 / 22.216666666666665))
    r1 = 3.8317059702075125 * LAMBDA_MM / (2 * np.pi * na)
    n = 2_000_000
    rng = np.random.default_rng(7)
    d, ok = kernel_sample(cl_context, program, kt, np.zeros(n), np.zeros(n), rng.random((n, 2)))
    assert ok.all()
    r = np.sort(np.hypot(d[:, 0], d[:, 1]))
    radii = np.linspace(0.1, 10.0, 100) * r1
    v = 2 * np.pi * na * radii / LAMBDA_MM
    ee = np.searchsorted(r, radii) / n
    assert np.max(np.abs(ee - (1 - j0(v) ** 2 - j1(v) ** 2))) < 0.02
    # ring: minimum of the radial density (per unit area) by a cubic fit over +-15 % of r1
    # (this estimator finds the exact Airy zero to 0.02 %)
    edges = np.linspace(0.85, 1.15, 41) * r1
    counts, _ = np.histogram(r, edges)
    mid = 0.5 * (edges[1:] + edges[:-1]) / r1 - 1
    density = counts / (np.pi * np.diff(edges ** 2))
    P = np.polynomial.polynomial
    c = P.polyfit(mid, density, 3)
    roots = P.polyroots(P.polyder(c))
    roots = roots[np.isreal(roots)].real
    roots = roots[np.abs(roots) < 0.15]
    ring = 1 + roots[np.argmin(P.polyval(roots, c))]
    assert ring == pytest.approx(1.0, abs=0.02)
    assert density.min() < 2e-3 * np.sum(r < 0.2 * r1) / (np.pi * (0.2 * r1) ** 2)   # it is dark


# ------------------------------------------------------------------ normalisation
def _solid_angle_grid(model, p, nr, n=160):
    """Independent G of retina point p: the area in direction cosines on the tangent plane of
    the directions whose reverse-traced rays leave the eye, by the midpoint rule on an n x n
    grid over a box around them (no bisection, no wavefront code)."""
    surfaces = model.surface_array(float64=True)
    e1 = np.cross(nr, [0.0, 0.0, 1.0]) if abs(nr[2]) < 0.999 else np.array([1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(nr, e1)

    def passes(a, b):
        d = a[:, None] * e1 + b[:, None] * e2 + np.sqrt(np.maximum(1 - a * a - b * b, 0))[:, None] * nr
        return trace_reference(surfaces, np.broadcast_to(p, d.shape), d, reverse=True).status == Status.OK

    g = np.linspace(-0.99, 0.99, 199)
    A, B = np.meshgrid(g, g)
    ok = passes(A.ravel(), B.ravel())
    a, b = A.ravel()[ok], B.ravel()[ok]
    pad = 1.5 * (g[1] - g[0])
    lo, hi = np.array([a.min(), b.min()]) - pad, np.array([a.max(), b.max()]) + pad
    step = (hi - lo) / n
    ca = lo[0] + (np.arange(n) + 0.5) * step[0]
    cb = lo[1] + (np.arange(n) + 0.5) * step[1]
    A, B = np.meshgrid(ca, cb)
    return float(passes(A.ravel(), B.ravel()).sum() * step[0] * step[1])


def test_uniform_field_renders_the_same_irradiance_with_diffraction(navarro_tables, rng):
    # A uniform radiance field L: the kicked estimator's every sample is n_v^2 L G(u(p)), so its
    # mean is n_v^2 L G_table(p); without diffraction the exact-irradiance renderer converges to
    # n_v^2 L G(p), G the passing set's projected solid angle. Tables vs an independent grid
    # integration at random retina points between the zones: within 0.3 %.
    model = eye.load("navarro")
    geo = RetinaGeometry.from_model(model)
    kt = navarro_tables
    zu = kt._section("off_zone_u", 3)
    u = np.concatenate([zu, rng.uniform(0, zu[-1], 3)])
    phi = rng.uniform(0, 2 * np.pi, len(u))
    p, nr = geo.point_from_param(u, np.stack([np.cos(phi), np.sin(phi)], -1))
    _, G = kt.zone_data(u)
    G_exact = np.array([_solid_angle_grid(model, p[i], nr[i]) for i in range(len(u))])
    assert np.allclose(G, G_exact, rtol=3e-3)
    # a sample whose offset leaves the weight alone: mean over kicks = G exactly
    n = 10_000
    d, ok = kt.sample(np.full(n, u[-1]), np.zeros(n), 0, rng.random((n, 2)))
    assert ok.all() and np.mean(np.where(ok, kt.zone_data(np.full(n, u[-1]))[1], 0)) == pytest.approx(G[-1], rel=1e-12)
    # every table holds the whole normalised PSF
    for t in range(kt.n_tables):
        assert kt.table_masses(t).sum() == pytest.approx(1.0, abs=1e-6)


def test_vignetted_passing_solid_angle():
    # Far periphery: the lens edge clips the pupil (Navarro, 75 deg). The bisected boundary's
    # area against the grid integration, and it is smaller than the unclipped iris image's.
    model = eye.load("navarro")
    fw = FieldWavefront(model, 75.0)
    G = psf_kick.passing_solid_angle(fw)
    G_grid = _solid_angle_grid(model, fw.image_point, fw.normal)
    assert G == pytest.approx(G_grid, rel=3e-3)
    rim = fw.rim(64)
    assert not rim.ok.all()          # the clip is real here


# ------------------------------------------------------------------ cache and input
def test_cache_reuses_and_rebuilds_unreadable_entries(tmp_path, monkeypatch):
    monkeypatch.setenv("RETINACL_CACHE_DIR", str(tmp_path))
    model = eye.load(OVAL)
    a = psf_kick.zone_tables(model, 0.0, None, [0.0], size=16)
    files = list((tmp_path / "psf_kick").glob("*.npz"))
    assert len(files) == 1
    b = psf_kick.zone_tables(model, 0.0, None, [0.0], size=16)
    assert b.masses is None and np.array_equal(a.cdf, b.cdf) and b.solid_angle_sr == a.solid_angle_sr
    files[0].write_bytes(b"not a table")
    with pytest.warns(UserWarning, match="unreadable PSF-kick cache entry .*rebuilding"):
        c = psf_kick.zone_tables(model, 0.0, None, [0.0], size=16)
    assert np.array_equal(a.cdf, c.cdf)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        psf_kick.zone_tables(model, 0.0, None, [0.0], size=16)       # rebuilt entry reads cleanly


def test_bad_input_names_what_to_change():
    model = eye.load(OVAL)
    with pytest.raises(psf_kick.KickTableError, match="fields_deg .* increasing"):
        psf_kick.kick_tables(model, [1.0, 0.0])
    with pytest.raises(psf_kick.KickTableError, match="vergences_D .* >= 0"):
        psf_kick.kick_tables(model, [0.0], vergences_D=[-1.0, 0.0])
    with pytest.raises(psf_kick.KickTableError, match="size = 4"):
        psf_kick.kick_tables(model, [0.0], size=4)
    import dataclasses

    decentred = dataclasses.replace(model, surfaces=[dataclasses.replace(s, decentration_mm=(0.2, 0.0)) if s.stop else s
                                                     for s in model.surfaces])
    with pytest.raises(psf_kick.KickTableError, match="decentration_mm.*rotationally symmetric"):
        psf_kick.kick_tables(decentred, [0.0])
    with pytest.raises(eye.ModelError, match="dispersion"):
        psf_kick.kick_tables(model, [0.0], wavelengths_nm=[589.3, 480.0])
