"""Optics against literature values and an independent float64 computation.

The independent tracer below shares no code with retinacl's: it finds each surface by
bracketing and Brent root-finding on z - sag(r) along the ray (not the quadratic), and
refracts with the tangential form of Snell's law (n1 sin i = n2 sin t) instead of the
vector formula.
"""

import numpy as np
import pytest
from scipy.optimize import brentq

from retinacl import eye, paraxial, spots

# ----------------------------------------------------------------- paraxial data


def test_navarro_paraxial_focus_on_retina():
    # Escudero-Sanz & Navarro 1999, Table 1: the vitreous depth 16.40398 mm places the
    # paraxial focus of the 589.3 nm indices exactly on the retina (emmetropic model).
    par = paraxial.analyse(eye.load("navarro"))
    assert abs(par.defocus_at_retina_mm) < 1e-5


def test_navarro_power_independent():
    # Gullstrand's equation for each thick element, then for the two elements together.
    n0, nc, na, nl, nv = 1.0, 1.376, 1.3374, 1.42, 1.336
    F1, F2 = (nc - n0) / 7.72e-3, (na - nc) / 6.5e-3
    F3, F4 = (nl - na) / 10.2e-3, (nv - nl) / -6.0e-3
    cornea = F1 + F2 - 0.55e-3 / nc * F1 * F2
    lens = F3 + F4 - 4.0e-3 / nl * F3 * F4
    # Principal planes of each element, measured from its first vertex (metres).
    e_cornea_back = -(0.55e-3 / nc) * F1 / cornea * na       # P' of the cornea from its back vertex
    e_lens_front = (4.0e-3 / nl) * F4 / lens * na           # P of the lens from its front vertex
    separation = (3.05e-3 - e_cornea_back + e_lens_front) / na
    total = cornea + lens - separation * cornea * lens
    par = paraxial.analyse(eye.load("navarro"))
    assert par.power_D == pytest.approx(total, rel=1e-9)
    # Regression value: 60.416 D is this file's paraxial power (eye_models/REFERENCES.md,
    # tagged [CALC]: not yet found in a primary source).
    assert par.power_D == pytest.approx(60.416, abs=5e-4)
    assert par.efl_mm == pytest.approx(1000 / par.power_D)


def test_le_grand_published_power():
    # Le Grand full theoretical eye: 59.94 D is the textbook value (Le Grand & El Hage,
    # Physiological Optics, Springer 1980; Atchison & Smith, Optics of the Human Eye, 2000,
    # Appendix 3). eye_models/REFERENCES.md notes the table was not re-read this session.
    par = paraxial.analyse(eye.load("gullstrand_le_grand"))
    assert par.power_D == pytest.approx(59.94, abs=0.005)


def test_pupils_navarro():
    # Entrance pupil: the image of the 3 mm iris by the cornea. Independent check: image
    # the stop plane by the cornea with the vergence equation. The pinned numbers (3.042
    # mm, x1.133; exit pupil 3.682 mm, x1.041) are regression values of this file
    # (REFERENCES.md [CALC]), not yet checked against a primary source.
    model = eye.load("navarro")
    par = paraxial.analyse(model)
    # Reverse the light (z' = -z, radii change sign): the stop is an object 3.05 mm in
    # front of the corneal back surface; vergences L' = L + F, magnification L / L'.
    n_c, n_a = 1.376, 1.3374
    L1 = n_a / -3.05
    L1p = L1 + (n_c - n_a) / -6.5
    L2 = n_c / (n_c / L1p - 0.55)
    L2p = L2 + (1.0 - n_c) / -7.72
    img2 = -1.0 / L2p                      # back to eye z: the image lies behind the cornea
    m1, m2 = L1 / L1p, L2 / L2p
    assert par.entrance_pupil.z_mm == pytest.approx(img2, rel=1e-9)
    assert par.entrance_pupil.diameter_mm == pytest.approx(3.0 * m1 * m2, rel=1e-9)
    assert par.entrance_pupil.z_mm == pytest.approx(3.042, abs=5e-4)
    assert par.entrance_pupil.diameter_mm / 3.0 == pytest.approx(1.133, abs=5e-4)
    assert par.exit_pupil.z_mm == pytest.approx(3.682, abs=5e-4)
    assert par.exit_pupil.diameter_mm / 3.0 == pytest.approx(1.041, abs=5e-4)


# ----------------------------------------------------------- independent tracer


def _sag(r, R, Q):
    c = 1.0 / R
    return c * r * r / (1 + np.sqrt(1 - (1 + Q) * c * c * r * r))


def _independent_trace(model, o, d, flat=False):
    """One ray at a time: Brent on z(t) - z_v - sag(r(t)) and tangential Snell."""
    z = list(model.vertex_z) + [model.retina_z]
    surfaces = [(s.radius_mm, s.conic, s.index, s.stop, s.semi_diameter_mm) for s in model.surfaces]
    ret = model.retina
    surfaces.append((np.inf if flat else ret.radius_mm, ret.conic, None, False, 1e9))
    n = 1.0
    o, d = np.array(o, float), np.array(d, float)
    for (R, Q, n_after, stop, sd), zv in zip(surfaces, z):
        def f(t):
            p = o + t * d
            r = np.hypot(p[0], p[1])
            return p[2] - zv - (0.0 if np.isinf(R) else _sag(min(r, abs(R) * 0.999999), R, Q))
        # Bracket the first sign change along the ray (coarse march, then Brent).
        ts = np.linspace(-1e-6, 40.0, 401)  # from just behind: the stop touches the lens vertex
        vals = np.array([f(t) for t in ts])
        k = np.flatnonzero(np.sign(vals[:-1]) != np.sign(vals[1:]))[0]
        t = brentq(f, ts[k], ts[k + 1], xtol=1e-14)
        o = o + t * d
        if stop:
            if np.hypot(o[0], o[1]) > sd:
                return None
            continue
        if n_after is None:
            return o
        # Surface normal from the sag gradient, z-component positive.
        r = np.hypot(o[0], o[1])
        if np.isinf(R) or r == 0:
            nrm = np.array([0, 0, 1.0])
        else:
            c = 1.0 / R
            dzdr = c * r / np.sqrt(1 - (1 + Q) * c * c * r * r)
            nrm = np.array([-dzdr * o[0] / r, -dzdr * o[1] / r, 1.0])
            nrm /= np.linalg.norm(nrm)
        cos_i = d @ nrm
        tangential = d - cos_i * nrm
        sin_t = n / n_after * np.linalg.norm(tangential)
        tdir = tangential / np.linalg.norm(tangential) if np.linalg.norm(tangential) > 0 else tangential
        d = sin_t * tdir + np.sqrt(1 - sin_t ** 2) * np.sign(cos_i) * nrm
        n = n_after
    raise AssertionError("unreachable")


@pytest.mark.parametrize("field", [0.0, 20.0, 40.0])
def test_chief_ray_and_spot_match_independent_tracer(field):
    model = eye.load("navarro")
    n_rays = 48
    origins, directions, converged = spots.field_rays(model, field, n_rays)
    assert converged.all()
    result = spots.analyse_field(model, field, n_rays=n_rays)
    hits = [_independent_trace(model, o, d) for o, d in zip(origins, directions)]
    flat = [_independent_trace(model, o, d, flat=True) for o, d in zip(origins, directions)]
    assert all(h is not None for h in hits)
    chief = hits[0]
    assert result.chief_y_mm == pytest.approx(chief[1], abs=1e-8)
    assert result.chief_z_mm == pytest.approx(chief[2], abs=1e-8)
    assert result.rms_spot_um == pytest.approx(1000 * spots.rms_radius(np.array(hits[1:])), rel=1e-6)
    assert result.rms_spot_flat_um == pytest.approx(1000 * spots.rms_radius(np.array(flat[1:])), rel=1e-6)


def test_spherical_retina_sharper_than_flat_in_periphery():
    # Seed paper, Sec. 4 and Figs 5, 7: a flat retina defocuses and magnifies the
    # periphery; a spherical one keeps peripheral images far sharper.
    model = eye.load("navarro")
    on_axis = spots.analyse_field(model, 0.0, n_rays=256)
    assert on_axis.rms_spot_um == pytest.approx(on_axis.rms_spot_flat_um, rel=1e-3)
    for field in (20.0, 40.0, 60.0):
        r = spots.analyse_field(model, field, n_rays=256)
        assert r.rms_spot_flat_um > 5 * r.rms_spot_um, r


def test_chief_ray_height_grows_with_field_and_is_below_axis():
    model = eye.load("navarro")
    ys = [spots.analyse_field(model, f, n_rays=16).chief_y_mm for f in (5, 10, 20, 40, 60)]
    assert all(y < 0 for y in ys) and all(np.diff(ys) < 0)
    # Paraxially, the retinal image height is about f' tan(field) / n' times n' ... i.e.
    # the nodal distance N'-retina times tan(field) for small fields.
    par = paraxial.analyse(model)
    nodal = model.retina_z - par.rear_nodal_point_z_mm
    assert ys[0] == pytest.approx(-nodal * np.tan(np.radians(5)), rel=0.01)


def test_engines_agree_for_fields():
    model = eye.load("navarro")
    for field in (0.0, 30.0, 60.0):
        a = spots.analyse_field(model, field, engine="reference", n_rays=512)
        b = spots.analyse_field(model, field, engine="opencl", n_rays=512)
        assert b.chief_y_mm == pytest.approx(a.chief_y_mm, abs=1e-4)
        assert b.rms_spot_um == pytest.approx(a.rms_spot_um, rel=1e-3, abs=0.05)
        assert b.rms_spot_flat_um == pytest.approx(a.rms_spot_flat_um, rel=1e-3, abs=0.05)


def test_next_fast_len_is_scipys_for_complex_transforms():
    # psf.next_fast_len stands in for scipy.fft.next_fast_len (complex: 11-smooth) so that a
    # render imports no scipy; the FFT lengths, and so the PSFs, stay what they were.
    import scipy.fft

    from retinacl.psf import next_fast_len

    assert [next_fast_len(n) for n in range(1, 5001)] == [scipy.fft.next_fast_len(n) for n in range(1, 5001)]
