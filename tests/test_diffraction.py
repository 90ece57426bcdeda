"""The diffraction effect's rule (retinacl/diffraction.py): on where the geometric PSF's MTF or
EE50 differs from the wave PSF's beyond tolerance, the vergence band and nodes, the focus."""

import math
from pathlib import Path

import numpy as np
import pytest

from retinacl import diffraction, eye, zernike
from retinacl.paraxial import analyse
from retinacl.wavefront import FieldWavefront

OVAL = Path(__file__).parent / "eye_models" / "cartesian_oval.toml"


def test_on_for_the_aberration_free_eye_and_the_3mm_fovea():
    # The oval's geometric image of a point is a point: diffraction is everything.
    on, why = diffraction.diffraction_matters(eye.load(OVAL), [0.0])
    assert on and "EE50 by -100" in why and why.endswith("on")
    # Navarro, 3 mm, fovea (issue 10's motivating case; benchmarks/psf_kick.py section 5): the
    # geometric PSF is 27 % too wide in EE50 and its MTF off by 0.12.
    r = diffraction.blur_ratio(eye.load("navarro"), 0.0, geometric=True)
    assert r["matters"] and r["geometric_ee50_rel_error"] == pytest.approx(0.27, abs=0.03)
    assert r["geometric_max_mtf_error"] > 0.08 and 0.45 < r["ratio"] < 0.6


def test_off_deep_in_the_geometric_regime():
    # 6 mm pupil at 20 deg: W changes too fast for an FFT PSF of 512 samples (hundreds of waves):
    # the geometric PSF is exact there, and the rule says so without building the PSF.
    on, why = diffraction.diffraction_matters(eye.load("navarro").configured(pupil_mm=6.0), [20.0])
    assert not on and "geometric PSF is exact" in why


def test_vergence_band_ends_where_the_geometric_psf_is_within_tolerance():
    model = eye.load("navarro")
    band = diffraction.vergence_band(model, 0.0, step_D=0.5, max_D=2.0)
    assert band is not None
    lo, hi = band
    assert lo == pytest.approx(0.0, abs=1e-4) and 0.4 < hi < 2.0
    beyond = diffraction.blur_ratio(model, 0.0, object_vergence_D=hi + 0.5, geometric=True)
    assert not beyond["matters"]
    assert beyond["geometric_max_mtf_error"] <= diffraction.MTF_TOLERANCE
    assert abs(beyond["geometric_ee50_rel_error"]) <= diffraction.EE50_TOLERANCE


def test_focus_vergence_is_where_the_paraxial_defocus_vanishes():
    # Accommodated Navarro with a small pupil (spherical aberration negligible): the Zernike
    # defocus of an object at the paraxial focus vergence is ~0, and +-0.25 D away it is the
    # vergence's defocus -dV r^2 / (4 sqrt 3) over the entrance pupil.
    model = eye.load("navarro").configured(accommodation=2.0, pupil_mm=1.0)
    V0 = diffraction.focus_vergence(model)
    assert 1.5 < V0 < 3.0
    r = analyse(model).entrance_pupil.diameter_mm / 2
    x, y, w = zernike.disc_quadrature(8, 24)
    c20 = {}
    for dv in (-0.25, 0.0, 0.25):
        rays = FieldWavefront(model, 0.0, object_vergence_D=V0 + dv).rays_at_iris(np.stack([x, y], -1))
        c20[dv] = zernike.fit(x, y, rays.opd_mm * 1e3, w, 2)[0][zernike.j_of_nm(2, 0)]
    per_D = r * r / (4 * math.sqrt(3))
    assert abs(c20[0.0]) < 0.04 * 0.25 * per_D        # 0.01 D (measured 0.002 D: the residual spherical aberration)
    assert c20[0.25] - c20[0.0] == pytest.approx(-0.25 * per_D, rel=0.02)
    assert diffraction.focus_vergence(eye.load("navarro")) == pytest.approx(0.0, abs=1e-3)


def test_vergence_nodes_and_cost():
    model = eye.load("navarro")
    nodes = diffraction.vergence_nodes(model, 0.0, 1.0)
    r_m = analyse(model).entrance_pupil.diameter_mm / 2e3
    dv = 2 * diffraction.VERGENCE_STEP_WAVES * 589.3e-9 / r_m ** 2
    assert nodes[0] == 0.0 and nodes[-1] == 1.0 and np.all(np.diff(nodes) <= dv + 1e-12)
    assert len(nodes) == math.ceil(1.0 / dv) + 1
    c = diffraction.cost_estimate(n_zones=10, n_vergences=len(nodes), size=96)
    assert c["tables"] == 10 * len(nodes) and c["bytes"] == c["tables"] * (96 + 96 * 96) * 4


def test_rule_row_without_ee50_is_the_mtf_test_of_the_full_row():
    # Where the image does not resolve DEFAULT_MAX_CPD (the default render: 12.8 c/deg) the
    # criterion is the MTF error alone: the row without encircled energies gives the same error
    # and verdict as the full row, and refuses to drop the EE50 where the criterion tests it.
    model = eye.load("navarro")
    full = diffraction.blur_ratio(model, 10.0, geometric=True, max_cpd=12.8)
    mtf_only = diffraction.blur_ratio(model, 10.0, geometric=True, max_cpd=12.8, ee50=False)
    assert mtf_only["geometric_max_mtf_error"] == full["geometric_max_mtf_error"]
    assert mtf_only["matters"] == full["matters"] is True      # 0.104 against the tolerance 0.05
    assert "ee50_wave_mm" not in mtf_only and "ratio" not in mtf_only
    on, why = diffraction.rule_verdict(model, [(10.0, mtf_only)], max_cpd=12.8)
    assert on and "EE50 not tested" in why and why.endswith(": on")
    with pytest.raises(ValueError, match="EE50"):
        diffraction.blur_ratio(model, 10.0, geometric=True, ee50=False)
