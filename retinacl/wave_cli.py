"""`retinacl eye MODEL --wavefront/--psf/--mtf [--plot OUT.png]`: the wave-optics flags of
the `eye` subcommand and their report (retinacl.wave_analysis)."""

from __future__ import annotations

import argparse
import math
import sys
import warnings

# The flags' defaults (retinacl.wave_analysis uses these): here, so that registering the flags
# does not import the wave-optics modules (numpy, the tracers) on every `retinacl` command.
DEFAULT_ORDER = 6
MIN_PUPIL_SAMPLES = 128
MAX_PUPIL_SAMPLES = 512
CPD_SHOWN = (5, 10, 20, 30, 60)


def add_arguments(p: argparse.ArgumentParser):
    g = p.add_argument_group("wave optics (per --field; default field 0)")
    g.add_argument("--wavefront", action="store_true",
                   help="Zernike coefficients (OSA/ANSI, um, over the iris-normalised pupil), RMS, refraction, coma "
                   "(default: off)")
    g.add_argument("--psf", action="store_true",
                   help="FFT PSF on the retina: Strehl ratio, encircled energy, RMS radius (default: off)")
    g.add_argument("--mtf", action="store_true", help="radial and tangential MTF against cycles per degree (default: off)")
    g.add_argument("--plot", metavar="OUT.png", help="plot wavefront, PSF, MTF and encircled energy (default: none)")
    g.add_argument("--zernike-order", type=int, default=DEFAULT_ORDER,
                   help="highest radial order n of the Zernike fit (default: %(default)s)")
    g.add_argument("--pupil-samples", type=int, default=None,
                   help="pupil samples across the exit pupil for the FFT (default: enough for the wavefront's slope, "
                        f"{MIN_PUPIL_SAMPLES}-{MAX_PUPIL_SAMPLES})")
    g.add_argument("--psf-size", type=int, default=None,
                   help="FFT size (default: 4 x the pupil samples; at least 2 x)")
    if "--wavelength" not in p._option_string_actions:  # the media flags may already define it
        g.add_argument("--wavelength", type=float, default=None,
                       help="wavelength in nm (default: the model's design wavelength)")


def requested(args) -> bool:
    return bool(args.wavefront or args.psf or args.mtf or args.plot)


def report(model, args) -> list[dict]:
    from . import wave_analysis

    fields = args.field or [0.0]
    want_psf = args.psf or bool(args.plot)
    out = []
    for f in fields:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            r = wave_analysis.analyse_field(model, f, wavelength_nm=getattr(args, "wavelength", None),
                                            order=args.zernike_order, want_psf=want_psf or args.mtf, want_mtf=args.mtf,
                                            pupil_samples=args.pupil_samples, psf_size=args.psf_size,
                                            keep_arrays=bool(args.plot))
        r["warnings"] = [str(w.message) for w in caught]
        for w in caught:
            print(f"retinacl: warning: {w.message}", file=sys.stderr)
        out.append(r)
    if args.plot:
        from .viz_wave import plot_fields

        plot_fields(out, args.plot, title=f"{model.name}, pupil {2 * model.stop.semi_diameter_mm:g} mm")
        for r in out:
            r.pop("_objects", None)
    return out


def _mtf_at(cpd, freq, values):
    import numpy as np

    return float(np.interp(cpd, freq, values)) if cpd <= freq[-1] else math.nan


def print_report(results: list[dict]):
    for r in results:
        print()
        ep = r["exit_pupil"]
        print(f"  field {r['field_deg']:g} deg, {r['wavelength_nm']:g} nm: exit pupil semi-axes "
              f"{ep['semi_axis_sagittal_mm']:.3f} (sagittal) x {ep['semi_axis_meridional_mm']:.3f} (meridional) mm, "
              f"reference sphere R {r['reference_sphere']['radius_mm']:.3f} mm")
        print(f"    W RMS {r['rms_um']:.4f} um ({r['rms_waves']:.3f} waves), without tilt {r['rms_without_tilt_um']:.4f} um, "
              f"higher order {r['rms_higher_order_um']:.4f} um, fit residual {r['fit_residual_rms_um']:.1e} um")
        rf = r["refraction"]
        print(f"    refraction M {rf['M_D']:+.3f} D, J0 {rf['J0_D']:+.3f} D, J45 {rf['J45_D']:+.3f} D = "
              f"{rf['sphere_D']:+.3f} / {rf['cylinder_D']:+.3f} x {rf['axis_deg']:.0f}")
        print(f"    coma RMS {r['coma']['rms_um']:.4f} um (axis {r['coma']['axis_deg']:.0f} deg), "
              f"spherical c(4,0) {r['spherical_c40_um']:+.4f} um")
        terms = [z for z in r["zernike_um"] if abs(z["c_um"]) >= 5e-5]
        print("    " + "  ".join(f"j{z['j']}({z['n']},{z['m']:+d}) {z['c_um']:+.4f}" for z in terms))
        if "psf" in r:
            p = r["psf"]
            ee = p["encircled_energy"]
            import numpy as np

            r50 = float(np.interp(0.5, ee["fraction"], ee["radius_um"])) if ee["fraction"][-1] >= 0.5 else math.nan
            print(f"    PSF Strehl {p['strehl']:.4f} (diffraction limit {p['diffraction_limited_strehl']:.4f}), RMS radius "
                  f"{p['rms_radius_um']:.2f} um, 50% energy within {r50:.2f} um, centroid "
                  f"({p['centroid_um'][0]:.2f}, {p['centroid_um'][1]:.2f}) um; {r['pupil_samples']} pupil samples, "
                  f"window {p['window_um']:.0f} um")
        if "mtf" in r:
            m = r["mtf"]
            rad = [_mtf_at(c, m["radial_cyc_per_deg"], m["radial"]) for c in CPD_SHOWN]
            tan = [_mtf_at(c, m["tangential_cyc_per_deg"], m["tangential"]) for c in CPD_SHOWN]
            print("    MTF at " + ", ".join(f"{c}" for c in CPD_SHOWN) + " c/deg: radial "
                  + " ".join(f"{v:.3f}" for v in rad) + "; tangential " + " ".join(f"{v:.3f}" for v in tan))
