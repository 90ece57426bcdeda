"""Per-field wave-optics analysis: Zernike coefficients, RMS, clinical refraction, PSF, MTF.

``analyse_field`` gathers, for one field of one eye model, what `retinacl eye MODEL
--wavefront/--psf/--mtf` reports (JSON keys in ``retinacl eye --help`` and README):

* Zernike coefficients c_j (OSA/ANSI, um) of W over the iris-normalised pupil
  (``wavefront`` module docstring), fitted by quadrature on a Gauss-Legendre x uniform
  polar grid of rays (the orthogonal projection); RMS of W (piston removed), RMS without
  tilt, higher-order RMS (radial order >= 3), the fit residual.
* Clinical terms. Refraction: the power vector (M, J0, J45) of the second-order terms
  (Thibos, Wheeler & Horner 1997; ANSI Z80.28: M = -4 sqrt(3) c(2,0) / r^2, J0 = -2
  sqrt(6) c(2,2) / r^2, J45 = -2 sqrt(6) c(2,-2) / r^2), referred to the entrance pupil in
  object space: the Hessian of the second-order W with respect to the start-plane
  coordinates p (mm), F = -H, in dioptres (um / mm^2 = 1/m). On axis r is the entrance
  pupil radius; off axis the entrance pupil is an ellipse and the Hessian uses its own
  axes (the affine map from the iris to the start plane, fitted over the rays), which is
  the peripheral refraction along the chief ray. Sphere, minus cylinder and axis
  (counter-clockwise from the OSA x axis as the examiner sees the eye). Coma: c(3,+-1),
  their RMS and axis. Equivalent defocus 4 sqrt(3) RMS / r^2 of the higher orders.
* PSF (``psf``): Strehl ratio, centroid (from the chief ray's retina point), RMS radius
  within the window, encircled energy curve, window and pixel size.
* MTF (``mtf``): radial and tangential MTF and the diffraction limit against cycles per
  mm and per degree (exact retinal scale at the field).
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from . import zernike
from .wave_cli import DEFAULT_ORDER, MAX_PUPIL_SAMPLES, MIN_PUPIL_SAMPLES  # defined where the CLI shows them
from .wavefront import FieldWavefront, WavefrontWarning

TARGET_STEP_WAVES = 0.35   # automatic pupil sampling: W changes by at most this much per sample
EE_POINTS = 40


def quadrature_for(order: int):
    """A polar quadrature exact for polynomials well above `order` (W's smooth higher terms)."""
    return zernike.disc_quadrature(n_radial=max(12, order + 6), n_azimuth=max(32, 2 * order + 16))


def refraction(coef_um: np.ndarray, iris_to_entrance: np.ndarray) -> dict:
    """Power vector and sphero-cylinder (D) of the second-order Zernike terms, referred to
    the entrance-pupil plane through the 2x2 map (mm per unit iris coordinate)."""
    c3, c4, c5 = coef_um[3], coef_um[4], coef_um[5]
    s3, s6 = math.sqrt(3.0), math.sqrt(6.0)
    H_uv = np.array([[4 * s3 * c4 + 2 * s6 * c5, 2 * s6 * c3], [2 * s6 * c3, 4 * s3 * c4 - 2 * s6 * c5]])
    Ainv = np.linalg.inv(iris_to_entrance)
    F = -(Ainv.T @ H_uv @ Ainv)        # um / mm^2 = dioptres
    M = 0.5 * (F[0, 0] + F[1, 1])
    J0 = 0.5 * (F[0, 0] - F[1, 1])
    J45 = F[0, 1]
    C = -2.0 * math.hypot(J0, J45)
    axis = (0.5 * math.degrees(math.atan2(J45, J0))) % 180.0 if C != 0 else 0.0
    axis = 180.0 if axis < 1e-9 else axis      # clinical axes run 1..180
    return {"M_D": M, "J0_D": J0, "J45_D": J45, "sphere_D": M - C / 2, "cylinder_D": C, "axis_deg": axis}


def pupil_samples_for(fw: FieldWavefront) -> int:
    """Pupil samples keeping W's change between neighbours at TARGET_STEP_WAVES or less."""
    probe = 32
    step = fw.pupil_grid(probe).max_step_waves()
    need = int(math.ceil(probe * step / TARGET_STEP_WAVES))
    return int(min(max(need, MIN_PUPIL_SAMPLES), MAX_PUPIL_SAMPLES))


def analyse_field(model, field_deg: float, wavelength_nm=None, order: int = DEFAULT_ORDER, want_psf=False,
                  want_mtf=False, pupil_samples=None, psf_size=None, keep_arrays=False) -> dict:
    """The wave-optics report of one field (a JSON-ready dict; with keep_arrays the PSF,
    pupil grid and MTF objects are returned under "_objects" for plotting)."""
    fw = FieldWavefront(model, field_deg, wavelength_nm)
    lam_um = fw.wavelength_nm * 1e-3
    x, y, w = quadrature_for(order)
    rays = fw.rays_at_iris(np.stack([x, y], axis=-1))
    ok = rays.ok
    out = {"field_deg": fw.field_deg, "wavelength_nm": fw.wavelength_nm,
           "reference_sphere": {"centre_mm": fw.image_point.tolist(), "vertex_mm": fw.sphere_vertex.tolist(),
                                "radius_mm": fw.radius_mm},
           "exit_pupil": fw.exit_pupil()}
    vignetted = float(np.sum(w[~ok]))
    if vignetted > 0:
        warnings.warn(f"field {fw.field_deg:g} deg: {100 * vignetted:.1f}% of the pupil is vignetted by a lens edge; "
                      f"the Zernike fit covers the rest only (a smaller --pupil avoids it)", WavefrontWarning, stacklevel=2)
    if ok.sum() < zernike.count(order) + 1:
        raise ValueError(f"field {fw.field_deg:g} deg: too few rays reach the retina for a Zernike fit of order {order}")
    W_um = rays.opd_mm[ok] * 1e3
    wk = w[ok]
    coef, resid = zernike.fit(x[ok], y[ok], W_um, wk, order)
    mean = np.sum(wk * W_um) / np.sum(wk)
    rms = math.sqrt(np.sum(wk * (W_um - mean) ** 2) / np.sum(wk))
    hoa = math.sqrt(float(np.sum(coef[6:] ** 2)))
    # iris -> start-plane (entrance pupil, object space) affine map
    X = np.hstack([rays.iris[ok], np.ones((ok.sum(), 1))])
    A, *_ = np.linalg.lstsq(X, rays.entrance[ok], rcond=None)
    iris_to_entrance = A[:2].T
    semi = np.sqrt(np.abs(np.linalg.det(iris_to_entrance)))
    out.update({
        "zernike_order": order,
        "zernike_um": [{"j": j, "n": zernike.nm_of_j(j)[0], "m": zernike.nm_of_j(j)[1], "name": zernike.name(j),
                        "c_um": float(coef[j])} for j in range(len(coef))],
        "rms_um": rms, "rms_waves": rms / lam_um,
        "rms_without_tilt_um": math.sqrt(max(rms ** 2 - coef[1] ** 2 - coef[2] ** 2, 0.0)),
        "rms_higher_order_um": hoa, "fit_residual_rms_um": resid, "vignetted_fraction": vignetted,
        "entrance_pupil": {"semi_axes_mm": np.linalg.svd(iris_to_entrance, compute_uv=False).tolist(),
                           "mean_radius_mm": float(semi)},
        "refraction": refraction(coef, iris_to_entrance),
        "coma": {"c31_um": float(coef[zernike.j_of_nm(3, 1)]), "c3m1_um": float(coef[zernike.j_of_nm(3, -1)]),
                 "rms_um": float(math.hypot(coef[zernike.j_of_nm(3, 1)], coef[zernike.j_of_nm(3, -1)])),
                 "axis_deg": float(math.degrees(math.atan2(coef[zernike.j_of_nm(3, -1)],
                                                           coef[zernike.j_of_nm(3, 1)])) % 360.0)},
        "spherical_c40_um": float(coef[zernike.j_of_nm(4, 0)]),
        "equivalent_defocus_higher_order_D": 4 * math.sqrt(3) * hoa / semi ** 2,
    })
    objects = {"wavefront": fw, "coefficients": coef}
    if want_psf or want_mtf:
        samples = pupil_samples or pupil_samples_for(fw)
        grid = fw.pupil_grid(samples)
        out["pupil_samples"] = samples
        out["max_step_waves"] = grid.check_sampling(strict=pupil_samples is None)
        from . import psf as psf_module   # here: scipy.fft costs every `retinacl` start 0.2 s

        p = psf_module.compute(grid, psf_size)
        perfect = psf_module.compute(grid.without_aberration(), p.size)
        centroid = p.centroid_mm()
        # EE out to the farther of 5 Airy-like radii and 3 RMS radii, within the window
        airy = 0.61 * fw.wavelength_nm * 1e-6 / (fw.n_image * grid.step * samples / 2)
        rms_psf = p.rms_radius_mm()
        reach = min(max(5 * airy, 3 * rms_psf), 0.45 * p.window_mm)
        radii = np.linspace(reach / EE_POINTS, reach, EE_POINTS)
        ee = p.encircled_energy(radii, centre=centroid)
        out["psf"] = {"strehl": p.strehl, "centroid_um": (centroid * 1e3).tolist(),
                      "rms_radius_um": rms_psf * 1e3, "window_um": p.window_mm * 1e3, "pixel_um": p.pixel_mm * 1e3,
                      "size": p.size, "encircled_energy": {"radius_um": (radii * 1e3).tolist(), "fraction": ee.tolist()},
                      "diffraction_limited_strehl": perfect.strehl}
        objects.update(psf=p, perfect=perfect, grid=grid)
        if want_mtf:
            from . import mtf as mtf_module

            scale = mtf_module.retinal_scale(fw.model, fw.field_deg)
            m = mtf_module.compute(p, perfect, scale)
            out["mtf"] = {"scale_mm_per_deg": {"radial": scale[0], "tangential": scale[1]},
                          "frequency_cyc_per_mm": m.frequency_cyc_per_mm.tolist(),
                          "radial_cyc_per_deg": m.radial_cyc_per_deg.tolist(),
                          "tangential_cyc_per_deg": m.tangential_cyc_per_deg.tolist(),
                          "radial": m.radial.tolist(), "tangential": m.tangential.tolist(),
                          "radial_diffraction_limit": m.radial_diffraction_limit.tolist(),
                          "tangential_diffraction_limit": m.tangential_diffraction_limit.tolist()}
            objects["mtf"] = m
    if keep_arrays:
        out["_objects"] = objects
    return out
