"""Command line: `retinacl eye|devices|render|view`.

Exit status: 0 done, 2 bad input (the message names it), 130 interrupted (Ctrl-C), and
141 when standard output is closed early (`retinacl eye navarro | head -1`): the output
stops quietly, without a traceback, and the status is what a shell reports for a Unix
tool ended by SIGPIPE (128 + 13), so `set -o pipefail` scripts see it as they would for
any other tool.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys

EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130
EXIT_BROKEN_PIPE = 141   # 128 + SIGPIPE


def _floats(text: str) -> list[float]:
    try:
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected numbers separated by commas, got {text!r}") from exc


def _model(args):
    from . import eye

    model = eye.load(args.model)
    return model.configured(accommodation=args.accommodation, pupil_mm=args.pupil,
                            wavelength_nm=getattr(args, "wavelength", None), refraction=getattr(args, "refraction", None))


# ------------------------------------------------------------------ eye
def eye_report(model, fields=(), engine="reference", device=None) -> dict:
    from . import paraxial

    par = paraxial.analyse(model)
    out = {
        "model": model.key, "name": model.name, "reference": model.reference, "doi": model.doi,
        "wavelength_nm": model.wavelength_nm, "design_wavelength_nm": model.design_wavelength_nm,
        "accommodation_D": model.accommodation_D, "refraction_D": model.refraction_D,
        "pupil_diameter_mm": 2 * model.stop.semi_diameter_mm, "engine": engine,
        "axial_length_mm": model.axial_length_mm, "anterior_chamber_depth_mm": model.anterior_chamber_depth_mm,
        "power_D": par.power_D, "efl_mm": par.efl_mm,
        "entrance_pupil": {"z_mm": par.entrance_pupil.z_mm, "diameter_mm": par.entrance_pupil.diameter_mm},
        "exit_pupil": {"z_mm": par.exit_pupil.z_mm, "diameter_mm": par.exit_pupil.diameter_mm},
        "paraxial": par.to_dict(),
        "surfaces": [
            {"name": s.name, "z_mm": float(z), "radius_mm": s.radius_mm, "conic": s.conic, "asphere": list(s.asphere),
             "thickness_mm": s.thickness_mm, "semi_diameter_mm": s.semi_diameter_mm,
             "index_after": model.index_after(i), "stop": s.stop}
            for i, (s, z) in enumerate(zip(model.surfaces, model.vertex_z))
        ],
        "retina": {"z_mm": model.retina_z, "radius_mm": model.retina.radius_mm, "conic": model.retina.conic,
                   "extent_deg": model.retina.extent_deg, "semi_diameter_mm": model.retina.semi_diameter_mm},
        "fields": [_field(model, f, engine, device) for f in fields],
    }
    if model.visual_axis_deg is not None:
        from . import spots

        out["fovea"] = {"visual_axis_deg": list(model.visual_axis_deg), "point_mm": spots.fovea(model).tolist()}
    return out


def _field(model, field_deg, engine, device) -> dict:
    """One field's chief ray and spots; a field the model cannot image is reported, not fatal."""
    from . import spots

    try:
        return spots.analyse_field(model, field_deg, engine=engine, device=device).to_dict()
    except ValueError as exc:
        return {"field_deg": float(field_deg), "chief_y_mm": None, "chief_z_mm": None, "rms_spot_um": None,
                "rms_spot_flat_um": None, "error": str(exc)}


def _print_eye(r: dict):
    print(f"{r['name']}  [{r['model']}]")
    print(f"  {r['reference']}" + (f"  doi:{r['doi']}" if r["doi"] else ""))
    print(f"  wavelength {r['wavelength_nm']} nm, accommodation {r['accommodation_D']} D, "
          f"pupil {r['pupil_diameter_mm']:.3f} mm, engine {r['engine']}")
    print()
    print(f"  {'surface':<14}{'z mm':>9}{'R mm':>10}{'Q':>9}{'d mm':>10}{'semi-d':>8}{'n after':>9}")
    for s in r["surfaces"]:
        R = "inf" if math.isinf(s["radius_mm"]) else f"{s['radius_mm']:.4f}"
        print(f"  {s['name'] + (' (stop)' if s['stop'] else ''):<14}{s['z_mm']:>9.4f}{R:>10}{s['conic']:>9.4f}"
              f"{s['thickness_mm']:>10.5f}{s['semi_diameter_mm']:>8.3f}{s['index_after']:>9.4f}")
    ret = r["retina"]
    R = "inf" if math.isinf(ret["radius_mm"]) else f"{ret['radius_mm']:.4f}"
    print(f"  {'retina':<14}{ret['z_mm']:>9.4f}{R:>10}{ret['conic']:>9.4f}")
    p = r["paraxial"]
    print()
    print(f"  axial length {r['axial_length_mm']:.4f} mm, anterior chamber depth {r['anterior_chamber_depth_mm']:.4f} mm")
    print(f"  power {r['power_D']:.3f} D, equivalent focal length {r['efl_mm']:.4f} mm "
          f"(f = {p['front_focal_length_mm']:.4f}, f' = {p['rear_focal_length_mm']:.4f} mm)")
    print(f"  F {p['focal_point_z_mm']:.4f}  F' {p['rear_focal_point_z_mm']:.4f}  P {p['principal_point_z_mm']:.4f}  "
          f"P' {p['rear_principal_point_z_mm']:.4f}  N {p['nodal_point_z_mm']:.4f}  N' {p['rear_nodal_point_z_mm']:.4f} mm")
    print(f"  entrance pupil z {r['entrance_pupil']['z_mm']:.4f} mm, diameter {r['entrance_pupil']['diameter_mm']:.4f} mm")
    print(f"  exit pupil     z {r['exit_pupil']['z_mm']:.4f} mm, diameter {r['exit_pupil']['diameter_mm']:.4f} mm")
    print(f"  retina vertex - paraxial focus: {p['defocus_at_retina_mm'] * 1000:.3f} um")
    if r.get("fovea"):
        f = r["fovea"]
        print(f"  fovea (visual axis {f['visual_axis_deg'][0]:g}, {f['visual_axis_deg'][1]:g} deg): "
              f"({f['point_mm'][0]:.4f}, {f['point_mm'][1]:.4f}, {f['point_mm'][2]:.4f}) mm")
    if r["fields"]:
        print()
        print(f"  {'field deg':>10}{'chief y mm':>12}{'chief z mm':>12}{'RMS spot um':>13}{'flat RMS um':>13}{'rays':>7}")
        for f in r["fields"]:
            if f.get("error"):
                print(f"  {f['field_deg']:>10.2f}  {f['error']}")
                continue
            print(f"  {f['field_deg']:>10.2f}{f['chief_y_mm']:>12.4f}{f['chief_z_mm']:>12.4f}"
                  f"{f['rms_spot_um']:>13.3f}{f['rms_spot_flat_um']:>13.3f}{f['rays_on_retina']:>7}")


def cmd_eye(args):
    from . import wave_cli

    model = _model(args)
    report = eye_report(model, args.field or (), engine=args.engine, device=args.device)
    if args.chromatic:
        from . import chromatic

        report["chromatic"] = chromatic.report(model, lca_nm=args.lca, fields_deg=args.field or chromatic.DEFAULT_TCA_FIELDS)
    if args.refraction_profile:
        from . import peripheral

        report["refraction_profile"] = peripheral.profile(model, args.profile_fields, vertex_mm=args.vertex_mm)
    if wave_cli.requested(args):
        report["wave"] = wave_cli.report(model, args)
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        _print_eye(report)
        if args.chromatic:
            chromatic.print_report(report["chromatic"])
        if args.refraction_profile:
            peripheral.print_profile(report["refraction_profile"])
        if "wave" in report:
            wave_cli.print_report(report["wave"])


def cmd_devices(args):
    from .device import get_context, list_devices

    default = get_context(None)[2] if not args.device else get_context(args.device)[2]
    for info, _ in list_devices():
        mark = "*" if info == default else " "
        print(f"{mark} {info.index:<5} {info.name}  [{info.platform}]  {info.kind}, {info.compute_units} compute units"
              f"{', fp64' if info.fp64 else ''}")
    print("(* = the device retinacl uses; choose with RETINACL_DEVICE or --device P:D or a name)")


def build_parser() -> argparse.ArgumentParser:
    """The `retinacl` parser with its subcommands (every option says its default)."""
    parser = argparse.ArgumentParser(prog="retinacl", description="Retinal images through schematic eye models.",
                                     epilog="Exit status: 0 done, 2 bad input, 130 interrupted, 141 output pipe "
                                     "closed early (as a tool ended by SIGPIPE).")
    parser.add_argument("--device", default=None,
                        help="OpenCL device: P:D index or part of its name (default: $RETINACL_DEVICE, else the "
                        "PoCL CPU device)")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("eye", help="print an eye model, its paraxial data and per-field spots")
    p.add_argument("model", help="model name (eye_models/NAME.toml) or path to a TOML file")
    p.add_argument("--field", type=_floats,
                   help="field angles in degrees for chief rays and RMS spots, e.g. 0,10,20,40 (default: none)")
    p.add_argument("--pupil", type=float, help="stop (iris) diameter in mm (default: the model's)")
    p.add_argument("--accommodation", type=float,
                   help="accommodation in dioptres, for models with an accommodation law (default: the model "
                   "file's state)")
    p.add_argument("--refraction", type=float, help="refraction-dependent models (atchison2006): the eye of this "
                   "refractive error in dioptres, negative = myopic (default: the file's eye, 0 D)")
    p.add_argument("--wavelength", type=float, help="trace every analysis at this wavelength in nm (default: the "
                   "model's design wavelength, [model] wavelength_nm)")
    p.add_argument("--chromatic", action="store_true",
                   help="add chromatic aberration: refraction (D) at 400-700 nm, LCA between --lca, TCA of the "
                   "450/650 nm chief rays per --field (default 0,5,10,20,30,40); JSON key 'chromatic' with "
                   "'refraction' [{wavelength_nm, refraction_D, relative_D, ...}], 'lca' {wavelengths_nm, lca_D, "
                   "thibos1992_D}, 'tca' {fields [{field_deg, shift_um, shift_arcmin, ...}]} (README: Chromatic "
                   "aberration)")
    p.add_argument("--lca", type=_floats, default=[450.0, 650.0],
                   help="the two wavelengths (nm) of the LCA, R(second) - R(first) (default 450,650)")
    p.add_argument("--refraction-profile", action="store_true",
                   help="add peripheral refraction: sphere, cylinder, axis and M, J0, J45 (D) against horizontal and "
                   "vertical field angle (ray differentials of the traced eye); JSON key 'refraction_profile' with "
                   "'on_axis' and 'horizontal'/'vertical' [{field_h_deg, field_v_deg, sphere_D, cylinder_D, axis_deg, "
                   "M_D, J0_D, J45_D, relative_M_D}] (README: Peripheral refraction; default: off)")
    p.add_argument("--profile-fields", type=_floats, default=[float(f) for f in range(-40, 41, 5)],
                   help="field angles (deg) of the refraction profile, in each meridian (default -40,-35,...,40)")
    p.add_argument("--vertex-mm", type=float, default=0.0,
                   help="refraction at a spectacle plane this far in front of the cornea (default 0: at the cornea)")
    p.add_argument("--engine", choices=["reference", "opencl"], default="reference",
                   help="tracer for the spots: the float64 reference or the OpenCL kernels (default: reference)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the text report "
                   "(default: off)")
    from .wave_cli import add_arguments as add_wave_arguments   # light: the wave modules load when asked for

    add_wave_arguments(p)
    p.set_defaults(func=cmd_eye)

    p = sub.add_parser("devices", help="list OpenCL devices (the global --device chooses one)")
    p.set_defaults(func=cmd_devices)

    from .bench_cli import register as register_bench
    from .render_cli import register as register_render
    from .view_cli import register as register_view

    register_render(sub)
    register_view(sub)
    register_bench(sub)
    return parser


def _silence_stdout() -> None:
    """Point standard output at /dev/null, so that the interpreter's last flush of a
    closed pipe cannot raise again (the recipe of Python's signal module docs)."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):   # stdout replaced by an object without a file
        pass


def main(argv=None):
    args = build_parser().parse_args(argv)
    from .device import DeviceError
    from .eye import ModelError

    try:
        status = args.func(args)   # a command may return its exit status (render: 3 time budget, 130 Ctrl-C)
        sys.stdout.flush()   # inside the try: a closed pipe shows here, not at interpreter exit
    except BrokenPipeError:
        _silence_stdout()
        return EXIT_BROKEN_PIPE
    except (ModelError, ValueError, FileNotFoundError, DeviceError) as exc:
        print(f"retinacl: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:  # before any work was done (a render in progress saves what it has)
        print("retinacl: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    return status or 0


def run() -> None:
    """The `retinacl` console script: main(), its output flushed, then the process ends at
    once (os._exit with main's status). Everything is written and closed by then; what the
    interpreter's own shutdown would add (module teardown, the OpenCL driver's and its
    compiler's destructors) took 50-90 ms of every render's wall time, to free memory that
    the operating system frees anyway. Only the console script does this: main() called from
    Python returns as usual."""
    status = main()
    if sys.getprofile() is not None or sys.gettrace() is not None:
        sys.exit(status)    # a profiler, debugger or coverage tool writes its report at the normal exit
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):   # a pipe closed early (main reported it) or a closed stream
            pass
    if "logging" in sys.modules:        # its handlers flushed, as at a normal exit
        sys.modules["logging"].shutdown()
    if "retinacl.device" in sys.modules:  # no compiler cut off while it writes its cache
        sys.modules["retinacl.device"].finish_background_builds()
    os._exit(status)


if __name__ == "__main__":
    run()
