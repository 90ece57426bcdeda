"""`retinacl bench accuracy`: the subcommand's flags and the benchmark's scenes, light to
import (`retinacl` registers every subcommand on each start); the sweep itself is
retinacl.bench_accuracy, imported when the command runs."""

from __future__ import annotations

from dataclasses import dataclass, field

DESCRIPTION = "`retinacl bench accuracy`: what accuracy costs in time (issue 11, item 1)."


@dataclass
class BenchScene:
    """A scene of the benchmark: render() arguments, the reference's settings, and whether
    the 20/20 letters are measured."""
    name: str
    render_args: dict
    reference_spp: int
    letters: bool = False
    quick_args: dict = field(default_factory=dict)
    quick_reference_spp: int = 256


SCENES: dict[str, BenchScene] = {}


def register_scene(scene: BenchScene):
    """Add a scene to the benchmark (the spectral scenes plug in here, e.g. the ColorChecker
    under D65 with the renderer's spectral mode in render_args)."""
    SCENES[scene.name] = scene


# The geometric renderer's knobs: diffraction (its own effect, benchmarks/diffraction_render.py) is off, so
# the float64 host twin (geometric) applies to every render of the sweep.
GEOMETRIC = {"effects": {"diffraction": False}}
register_scene(BenchScene(
    "eye_chart", dict(scene="eye_chart_6m", center=(0.0, 0.0), fov_deg=1.0, resolution=64, **GEOMETRIC),
    reference_spp=16384,
    letters=True, quick_args=dict(resolution=16, fov_deg=0.3), quick_reference_spp=512))
register_scene(BenchScene(
    "uniform_field", dict(scene="uniform_radiance", center=(20.0, 0.0), fov_deg=2.0, resolution=32, **GEOMETRIC),
    reference_spp=1024, quick_args=dict(resolution=8), quick_reference_spp=64))


def _run(args):
    from .bench_accuracy import main

    main(args.out, args.quick, args.scene)
    return 0


def register(sub):
    """`retinacl bench accuracy`."""
    p = sub.add_parser("bench", help="benchmarks: `retinacl bench accuracy` (accuracy against time)")
    bsub = p.add_subparsers(dest="bench", required=True)
    a = bsub.add_parser("accuracy", help="sweep every accuracy knob against a cached reference: JSON, Markdown, plot",
                        description=DESCRIPTION)
    a.add_argument("--out", default="benchmarks/results", help="folder for accuracy.json, .md and .png "
                                                               "(default: benchmarks/results)")
    a.add_argument("--quick", action="store_true", help="tiny images and spp up to 32: seconds, for tests "
                                                         "(default: the full sweep, a few minutes)")
    a.add_argument("--scene", action="append", choices=list(SCENES), default=None,
                   help="only this scene (repeatable; default: all)")
    a.set_defaults(func=_run)
