"""Render benchmark: throughput, noise against time end to end, start-up, blocked pupil samples.

    python benchmarks/render.py [--quick]

1. Throughput: the eye chart and the uniform radiance field (the same eye with no scene
   geometry, a peer in the same run) at 512 x 512 and 64 spp, exact and approximate
   irradiance, each warmed up once (PoCL compiles a kernel per work-group size on its first
   launch); M shaded paths per second of kernel time and per CPU second of the process.
2. Per-pixel noise against samples: the eye chart (the default framing, 128 x 128 of its
   middle) and a white plane (an emissive quad filling the view at 6 m) rendered with
   SEEDS seeds at each spp; noise = RMS over pixels of the scatter across seeds, relative
   to the white level. The uniform field's noise (a quadratic fit taken out) too.
3. Time to 1 % and 0.1 % noise, end to end: `retinacl render` at the least spp that reaches
   each, in a fresh process (process start to EXR + PNG written), with the kernel / host split
   from the image's metadata.
4. Start-up of the default `retinacl render`: cold A (retinacl's caches and PoCL's kernel
   cache empty: POCL_CACHE_DIR set to an empty folder), cold B (retinacl's caches empty,
   PoCL's warm) and, as its peer in the same run, cold B with the wave optics traced by the numpy
   twin (RETINACL_HOST_TRACE=numpy, retinacl.trace64), warm; then a new eye configuration with
   every other cache warm (--pupil 3.5, 3.6, ..., --accommodation 0.5, 0.6, ...: what changing
   them costs) and the warm render with diffraction off (what the effect costs); the host
   overhead is the process's wall time less the kernel time. Each case is run several times,
   interleaved round by round, and its median run reported with the spread.
   retinacl's bytecode is compiled first (as `pip install` leaves it): with
   PYTHONDONTWRITEBYTECODE set, an edited checkout's stale bytecode is recompiled at every
   start, ~0.1 s that no installed copy pays.
5. Pupil samples blocked (directions the sampler draws that do not leave the eye), by
   field angle, traced in float64: now, and before the exact passing pupil (clipped-ellipse
   pupil bounds, benchmarks/results/render.json of commit bbf27b3).

Writes benchmarks/results/render.json and render.md. Timings on a shared machine vary by
tens of percent; the CPU-second rates vary less. Not a test.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).parent / "results"
SEEDS = 4
# Before this benchmark's passing-pupil table (commit bbf27b3, clipped-ellipse bounds):
BLOCKED_BEFORE = {"0": 0.0225, "20": 0.0226, "40": 0.0234, "60": 0.0243, "70": 0.0313, "80": 0.1379}
UNIFORM_NOISE_16SPP_BEFORE = {"0": 0.0375, "20": 0.0375, "40": 0.0384, "60": 0.0398, "70": 0.0463, "80": 0.0694}
WHITE_PLANE = """[scene]
name = "white_plane"
units = "relative"
background = 0.0
[eye]
position = [0.0, 0.0, 0.0]
look_at = [0.0, 0.0, -6.0]
fixation_distance_m = 6.0
[[material]]
name = "white"
albedo = 0.0
emission = 1.0
[[object]]
type = "quad"
size = [20.0, 20.0]
material = "white"
translate = [0.0, 0.0, -6.0]
"""


def cpu_seconds() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def throughput(scene, irradiance, resolution, spp):
    from retinacl import render

    render(scene, resolution=32, spp=16, irradiance=irradiance, progress=False)  # warm-up
    c0 = cpu_seconds()
    img = render(scene, resolution=resolution, spp=spp, irradiance=irradiance, progress=False)
    m = img.metadata
    return {"scene": scene, "irradiance": irradiance, "resolution": resolution, "spp": spp, "paths": m["paths"],
            "kernel_seconds": m["kernel_seconds"], "render_seconds": m["render_seconds"],
            "mpaths_per_second": m["paths_per_second"] / 1e6,
            "mpaths_per_cpu_second": m["paths"] / (cpu_seconds() - c0) / 1e6,
            "blocked_fraction": m["pupil_samples_blocked_fraction"]}


def noise_curve(scene, spps, resolution, fov, center):
    """{spp: RMS over pixels of the scatter across SEEDS seeds / white level}."""
    from retinacl import render

    out = {}
    for spp in spps:
        imgs = np.stack([render(scene, resolution=resolution, spp=spp, fov_deg=fov, center=center, seed=s,
                                progress=False).irradiance[..., 1] for s in range(SEEDS)]).astype(np.float64)
        white = np.percentile(imgs.mean(0), 99)
        out[spp] = float(np.sqrt(np.mean(imgs.var(axis=0, ddof=1))) / white)
    return out


def uniform_noise(fields, spps):
    """Relative noise of the uniform field (16 x 16 px over 1 deg, a quadratic fit removed)."""
    from retinacl import render

    y, x = np.mgrid[0:16, 0:16] / 15.0 - 0.5
    A = np.stack([np.ones_like(x), x, y, x * x, x * y, y * y], -1).reshape(-1, 6)
    out = {}
    for f in fields:
        out[str(f)] = {}
        for spp in spps:
            E = render("uniform_radiance", center=(f, 0.0), fov_deg=1.0, resolution=16, spp=spp,
                       progress=False).irradiance[..., 1].astype(np.float64).ravel()
            coef, *_ = np.linalg.lstsq(A, E, rcond=None)
            out[str(f)][str(spp)] = float(np.std(E - A @ coef) / E.mean())
    return out


def extrapolated_spp(curve, target):
    """(spp, slope) where a power law through the last three points reaches target."""
    spps = sorted(curve)[-3:]
    slope, icpt = np.polyfit(np.log(spps), np.log([curve[s] for s in spps]), 1)
    return float(np.exp((np.log(target) - icpt) / slope)), float(slope)


def least_spp(curve, target):
    for spp in sorted(curve):
        if curve[spp] <= target:
            return spp
    return None


def timed_cli(args, env=None):
    """Wall and CPU seconds of `retinacl render ARGS` in a fresh process, and its metadata."""
    from retinacl.exr import read_channels

    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "b.exr"
        t0 = time.perf_counter()
        r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        proc = subprocess.run([sys.executable, "-m", "retinacl.cli", "render", *args, "-o", str(out)],
                              capture_output=True, text=True, env=env)
        wall = time.perf_counter() - t0
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        if proc.returncode != 0:
            raise RuntimeError(proc.stderr)
        meta = read_channels(out)[1]
    cpu = (r1.ru_utime + r1.ru_stime) - (r0.ru_utime + r0.ru_stime)
    return {"wall_seconds": wall, "cpu_seconds": cpu, "kernel_seconds": meta["kernel_seconds"],
            "host_seconds": wall - meta["kernel_seconds"], "render_seconds": meta["render_seconds"],
            "setup_seconds": meta["setup_seconds"], "spp": meta["spp"], "resolution": meta["projection_width"]}


def _summary(runs):
    """The median run (by wall time) of a case, with every run's wall and host seconds: one
    cold start on this machine moves by ~0.3 s, so a case is sampled several times."""
    runs = sorted(runs, key=lambda r: r["wall_seconds"])
    out = dict(runs[len(runs) // 2])
    out["runs"] = len(runs)
    out["wall_samples"] = [r["wall_seconds"] for r in runs]
    out["host_samples"] = sorted(r["host_seconds"] for r in runs)
    return out


def startup(repeats):
    """Each case `repeats` times (cold A twice), the cases interleaved round by round so that
    the machine's slow spells fall on all of them; a new pupil and a new accommodation take
    another value each round (each a configuration the cache has not seen)."""
    import retinacl

    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    subprocess.run([sys.executable, "-m", "compileall", "-q", "-f", str(Path(retinacl.__file__).parent)], check=True, env=env)
    runs = {k: [] for k in ("cold_A_all_caches_empty", "cold_B_retinacl_caches_empty_pocl_warm",
                            "cold_B_host_trace_numpy", "warm", "new_pupil", "new_accommodation",
                            "warm_diffraction_off")}
    with tempfile.TemporaryDirectory() as cache, tempfile.TemporaryDirectory() as pocl:
        base = dict(os.environ)
        warm_env = dict(base, RETINACL_CACHE_DIR=cache + "/warm")
        timed_cli([], warm_env)                                    # fills the warm cache
        timed_cli(["--effect", "diffraction=off"], warm_env)
        for i in range(repeats):
            if i < 2:
                runs["cold_A_all_caches_empty"].append(
                    timed_cli([], dict(base, RETINACL_CACHE_DIR=f"{cache}/a{i}", POCL_CACHE_DIR=f"{pocl}/{i}")))
            runs["cold_B_retinacl_caches_empty_pocl_warm"].append(
                timed_cli([], dict(base, RETINACL_CACHE_DIR=f"{cache}/b{i}")))
            # the same with the wave optics traced by the numpy twin (retinacl.trace64's peer)
            runs["cold_B_host_trace_numpy"].append(
                timed_cli([], dict(base, RETINACL_CACHE_DIR=f"{cache}/n{i}", RETINACL_HOST_TRACE="numpy")))
            runs["warm"] += [timed_cli([], warm_env) for _ in range(2)]
            # a new eye configuration, every other cache warm (what changing the pupil or the
            # accommodation costs), and the warm render without diffraction (what the effect costs)
            runs["new_pupil"].append(timed_cli(["--pupil", f"{3.5 + 0.1 * i:.1f}"], warm_env))
            runs["new_accommodation"].append(timed_cli(["--accommodation", f"{0.5 + 0.1 * i:.1f}"], warm_env))
            runs["warm_diffraction_off"].append(timed_cli(["--effect", "diffraction=off"], warm_env))
    return {k: _summary(v) for k, v in runs.items()}


def blocked_by_field(fields):
    from retinacl import eye
    from retinacl.device import get_context
    from retinacl.pupil_region import region_for
    from retinacl.retina import RetinaGeometry

    ctx, queue, info = get_context()
    model = eye.load("navarro").configured(accommodation=1 / 6.0)
    geometry = RetinaGeometry.from_model(model)
    region = region_for(geometry, ctx, queue, f"{info.name} [{info.platform}]")
    pts = [geometry.point_of_field(0.0, float(f)) for f in fields]
    b = region.blocked_fraction(np.array([p[0] for p in pts]), np.array([p[1] for p in pts]), n_samples=1 << 16)
    return {str(f): float(v) for f, v in zip(fields, b)}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smaller cases (a minute)")
    args = ap.parse_args()
    from retinacl.device import get_context

    _, _, info = get_context()
    t0 = time.perf_counter()
    res = 256 if args.quick else 512
    rows = [throughput(s, irr, res, 64) for s in ("eye_chart_6m", "uniform_radiance") for irr in ("exact", "approx")]
    spps = [16, 64, 256] if args.quick else [16, 64, 256, 1024]
    with tempfile.TemporaryDirectory() as d:
        plane = Path(d) / "white_plane.toml"
        plane.write_text(WHITE_PLANE)
        chart = noise_curve("eye_chart_6m", spps, 128, 5.0, (0.0, 3.6))
        white = noise_curve(str(plane), [1, 4, 16], 64, 10.0, (0.0, 0.0))
        to_target = {}
        for name, scene, curve in (("eye_chart_6m", [], chart), ("white_plane", [str(plane)], white)):
            to_target[name] = {}
            for target in (0.01, 0.001):
                spp = least_spp(curve, target)
                if spp is not None:
                    to_target[name][str(target)] = dict(timed_cli(scene + ["--spp", str(spp)]), spp_needed=spp)
                else:   # beyond the measured range: a power law through the last points, and the time
                    need, slope = extrapolated_spp(curve, target)   # of the largest measured render scaled
                    last = max(curve)
                    r = timed_cli(scene + ["--spp", str(last)])
                    kernel = r["kernel_seconds"] * need / last
                    to_target[name][str(target)] = dict(r, spp_needed=None, spp_extrapolated=need, slope=slope,
                                                        wall_seconds=r["host_seconds"] + kernel,
                                                        kernel_seconds=kernel, extrapolated=True)
    uniform = uniform_noise([0, 20, 40, 60, 70, 80], [16, 64, 256, 1024])
    start = startup(2 if args.quick else 5)
    fields = (0, 20, 40, 60, 70, 80)
    blocked = blocked_by_field(fields)
    by = {(r["scene"], r["irradiance"]): r for r in rows}
    result = {
        "device": f"{info.name} [{info.platform}], {info.compute_units} compute units",
        "machine": platform.machine(), "date": time.strftime("%Y-%m-%d %H:%M"),
        "load_average_at_end": os.getloadavg(), "rows": rows,
        "scene_cost_ratio": {irr: by[("eye_chart_6m", irr)]["mpaths_per_second"] /
                             by[("uniform_radiance", irr)]["mpaths_per_second"] for irr in ("exact", "approx")},
        "noise_vs_spp": {"eye_chart_6m": chart, "white_plane": white, "seeds": SEEDS},
        "time_to_noise": to_target,
        "uniform_field_noise": uniform, "uniform_field_noise_16spp_before": UNIFORM_NOISE_16SPP_BEFORE,
        "startup": start,
        "blocked_fraction_by_field_deg": blocked, "blocked_fraction_by_field_deg_before": BLOCKED_BEFORE,
        "benchmark_seconds": time.perf_counter() - t0,
    }
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "render.json").write_text(json.dumps(result, indent=2))
    pct = lambda v: "-" if v is None else f"{100 * v:.3g}%"
    lines = [f"# Render benchmark ({result['device']}, {result['date']}, load average at the end "
             f"{result['load_average_at_end'][0]:.1f})", "",
             "| scene | irradiance | resolution | spp | M paths | kernel s | M paths/s | M paths / CPU s | blocked |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['scene']} | {r['irradiance']} | {r['resolution']} | {r['spp']} | {r['paths'] / 1e6:.1f} | "
                     f"{r['kernel_seconds']:.2f} | {r['mpaths_per_second']:.2f} | {r['mpaths_per_cpu_second']:.2f} | "
                     f"{pct(r['blocked_fraction'])} |")
    lines += ["", "Eye chart / uniform field throughput: " +
              ", ".join(f"{k} {v:.2f}" for k, v in result["scene_cost_ratio"].items()), "",
              f"Per-pixel noise (RMS over pixels of the scatter over {SEEDS} seeds, / white level):", "",
              "| scene | " + " | ".join(f"{s} spp" for s in chart) + " |", "|---|" + "---|" * len(chart),
              "| eye chart (128^2 of its middle) | " + " | ".join(pct(v) for v in chart.values()) + " |", "",
              "| scene | " + " | ".join(f"{s} spp" for s in white) + " |", "|---|" + "---|" * len(white),
              "| white plane | " + " | ".join(pct(v) for v in white.values()) + " |", "",
              "Time to a noise level, end to end (`retinacl render` in a fresh process, default 256^2 framing "
              "for the chart, 256^2 for the plane; wall s = host + kernel):", "",
              "| scene | noise | spp | wall s | kernel s | host s | CPU s |", "|---|---|---|---|---|---|---|"]
    for name, targets in to_target.items():
        for target, r in targets.items():
            if r.get("extrapolated"):
                lines.append(f"| {name} | {pct(float(target))} | ~{r['spp_extrapolated']:.0f} (extrapolated, noise ~ "
                             f"spp^{r['slope']:.2f}) | ~{r['wall_seconds']:.0f} | ~{r['kernel_seconds']:.0f} | "
                             f"{r['host_seconds']:.2f} | |")
            else:
                lines.append(f"| {name} | {pct(float(target))} | {r['spp_needed']} | {r['wall_seconds']:.2f} | "
                             f"{r['kernel_seconds']:.2f} | {r['host_seconds']:.2f} | {r['cpu_seconds']:.2f} |")
    lines += ["", "Uniform radiance field, relative per-pixel noise (a quadratic fit removed):", "",
              "| field deg | before, 16 spp | 16 spp | 64 spp | 256 spp | 1024 spp |", "|---|---|---|---|---|---|"]
    for f, row in uniform.items():
        lines.append(f"| {f} | {pct(UNIFORM_NOISE_16SPP_BEFORE[f])} | " + " | ".join(pct(v) for v in row.values())
                     + " |")
    lines += ["", "Start-up of the default `retinacl render` (256^2, 64 spp, process start to EXR + PNG; each case's "
              "median run of n, interleaved; new pupil: 3.5, 3.6, ... mm, new accommodation: 0.5, 0.6, ... D):", "",
              "| case | n | wall s, median (min-max) | kernel s | host s, median (min) | CPU s |", "|---|---|---|---|---|---|"]
    for name, r in start.items():
        w, h = r["wall_samples"], r["host_samples"]
        lines.append(f"| {name} | {r['runs']} | {r['wall_seconds']:.2f} ({w[0]:.2f}-{w[-1]:.2f}) | "
                     f"{r['kernel_seconds']:.2f} | {r['host_seconds']:.2f} ({h[0]:.2f}) | {r['cpu_seconds']:.2f} |")
    lines += ["", "Pupil samples blocked (drawn directions that do not leave the eye; Navarro, 3 mm pupil, 65536 "
              "samples, float64 trace):", "",
              "| field deg | " + " | ".join(blocked) + " |", "|---|" + "---|" * len(blocked),
              "| before (clipped-ellipse bounds) | " + " | ".join(pct(BLOCKED_BEFORE[f]) for f in blocked) + " |",
              "| now (exact passing pupil) | " + " | ".join(pct(v) for v in blocked.values()) + " |"]
    (RESULTS / "render.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
