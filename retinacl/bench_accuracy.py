"""`retinacl bench accuracy`: what accuracy costs in time (issue 11, item 1).

For each scene (SCENES: the eye chart framed on its 20/20 row, the uniform radiance field;
spectral scenes plug in through register_scene once the renderer has them) a high-sample
reference is rendered once and cached (healing cache: retinacl.cache, under
$RETINACL_CACHE_DIR/bench_accuracy, keyed by the scene, the settings and the kernels'
source), then every accuracy knob the renderer has is swept (KNOBS):

- samples per pixel, 1 to 1024, for the stratified sequence, independent blocks
  (sampler="blocks") and independent samples (sampler="independent"), with the fitted
  convergence order of the RMS error against spp;
- exact against approximate irradiance (seed eq. 2 / eq. 3);
- the pixel filter (each against a reference of its own filter: a filter changes what a
  pixel is), the point filter with a full spp sweep (there one dimension pair, the pupil,
  carries the pixel and stratification pays most);
- the passing-pupil table's resolution (entries in u and psi);
- GRIN integration steps (EyeModel.configured(grin_steps=)) for a GRIN eye (atchison2006);
- float32 kernels against the float64 host twin (retinacl.render_host: the same samples
  through float64 twins of every stage: the difference is the float32 error alone);
- the noise target (render(noise=)) against uniform sampling: the time each needs to reach
  the same maximum pixel error, in one run;
- wavelength sampling and diffraction: not swept (the sweep is geometric and monochrome;
  benchmarks/spectral.py and benchmarks/diffraction_render.py measure them), listed as skipped.

Deterministic knobs (irradiance formula, table size, GRIN steps, float32 vs float64) are
also measured at equal samples (same seed and spp as their baseline): that difference is
the knob's bias, free of sampling noise.

Errors are relative to the reference's white level (the 99.5th percentile of its pixel
luminances): RMSE over pixels (the reference's own error included: its bound is listed),
maximum |error|, the noise target's relative maximum (|error| / max(reference, 0.1 white)),
and for the eye chart the RMSE inside the
20/20 letters (pixels whose centre's line of sight meets one of the five letter boxes of the
chart's logMAR 0.0 row, found from the scene file's object and its texture). Times are wall
seconds of render() warm (programs built, pupil tables cached), set-up included, and paths
per second of kernel time. Writes accuracy.json, accuracy.md and accuracy.png (error against
time, log-log, the Pareto front marked).
"""

from __future__ import annotations

import hashlib
import json
import math
import platform
import sys
import time
from pathlib import Path

import numpy as np

LUMA = np.array([0.2126, 0.7152, 0.0722])
SPPS = (1, 2, 4, 8, 16, 32, 64, 128, 256, 512, 1024)
REL_FLOOR = 0.1          # as render_noise.DEFAULT_FLOOR
QUICK_SPPS = (1, 2, 4, 8, 16, 32)


# the scenes (BenchScene, SCENES, register_scene, GEOMETRIC) live in retinacl.bench_cli, which
# `retinacl` imports to register the subcommand without this module's imports
from .bench_cli import GEOMETRIC, SCENES, BenchScene, register_scene  # noqa: F401  (the scenes' API, here too)


# ------------------------------------------------------------------ the reference
def _kernel_fingerprint() -> str:
    from .resources import kernels_dir

    h = hashlib.sha256()
    for p in sorted(Path(kernels_dir()).glob("*.cl")):
        h.update(p.name.encode() + p.read_bytes())
    return h.hexdigest()[:16]


def _key(args: dict) -> str:
    def norm(v):
        if hasattr(v, "key") and hasattr(v, "surface_array"):       # an EyeModel
            return f"eye:{v.key}:" + hashlib.sha256(v.surface_array(float64=True).tobytes()).hexdigest()
        if hasattr(v, "faces") and hasattr(v, "source"):             # a Scene
            return f"scene:{v.name}:{v.source}:" + hashlib.sha256(np.asarray(v.vertices).tobytes()).hexdigest()
        return repr(v)

    text = json.dumps({k: norm(v) for k, v in sorted(args.items())}) + _kernel_fingerprint()
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def reference(args: dict, spp: int, log=print) -> dict:
    """{"luminance", "variance"} (H, W) float64 of a render of `args` at spp (seed 2^40 + 1,
    apart from the sweep's seeds), from the cache or rendered and cached."""
    from . import cache, render
    from .resources import cache_dir

    full = dict(args, spp=spp, seed=(1 << 40) + 1)
    path = cache_dir("bench_accuracy") / f"{_key(full)}.npz"
    hit = cache.load_npz(path, ("luminance", "variance", "seconds"))
    if hit is not None:
        return hit
    log(f"  reference: {spp} spp ...")
    t0 = time.perf_counter()
    img = render(**full, progress=False)
    out = {"luminance": img.luminance.astype(np.float64), "variance": img.variance.astype(np.float64),
           "seconds": np.float64(time.perf_counter() - t0)}
    cache.save_npz(path, **out)
    return out


# ------------------------------------------------------------------ the 20/20 letters
def letter_mask(image, scene) -> np.ndarray:
    """(H, W) bool: pixels whose centre's line of sight (from the eye position) meets one of
    the letter boxes of the central chart's logMAR 0.0 row (object chart0_logmar+0.0 of the
    scene file; the boxes are the runs of dark texel columns of its texture)."""
    from .fixation import fixating_pose
    from .retina import visual_direction
    from .scene import eye_to_scene

    spec = next(o for o in scene.spec["object"] if o.get("name") == "chart0_logmar+0.0")
    mat = scene.materials[scene.material_index(spec["material"])]
    tex = scene.textures[int(mat.emission_tex)].texels
    dark = tex.mean(-1) < 0.5
    cols = dark.any(0)
    rows = np.flatnonzero(dark.any(1))
    edges = np.flatnonzero(np.diff(np.concatenate([[0], cols.astype(int), [0]])))
    runs = edges.reshape(-1, 2)                      # [first, end) columns of each letter
    th, tw = dark.shape
    w, h = spec["size"]
    cx, cy, cz = spec["translate"]
    if any(abs(a) > 1e-9 for a in spec.get("rotate_deg", [0.0, 0.0, 0.0])):
        raise ValueError("letter_mask expects the unrotated central chart")
    f = image.field_deg
    pose = fixating_pose(scene.eye, image.projection.geometry.model)
    d = eye_to_scene(pose, visual_direction(f[..., 0], f[..., 1]), direction=True)
    o = np.asarray(scene.eye.position, np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        t = (cz - o[2]) / d[..., 2]
        x = o[0] + t * d[..., 0]
        y = o[1] + t * d[..., 1]
    u = (x - cx) / w + 0.5                           # texture column / width
    v = 0.5 - (y - cy) / h                           # texture row / height (row 0 on top)
    inside_rows = (v * th >= rows[0]) & (v * th < rows[-1] + 1)
    mask = np.zeros(u.shape, bool)
    for a, b in runs:
        mask |= inside_rows & (u * tw >= a) & (u * tw < b)
    return mask & np.isfinite(u) & (t > 0)


# ------------------------------------------------------------------ one setting
def errors(lum, ref, letters=None) -> dict:
    y, r = lum.astype(np.float64), ref["luminance"]
    white = float(np.percentile(r, 99.5)) or 1.0
    e = y - r
    out = {"rmse": math.sqrt(float(np.mean(e * e))) / white, "max_error": float(np.abs(e).max()) / white, "white": white,
           # the noise target's measure: relative to max(reference, REL_FLOOR x white)
           "max_rel_error": float(np.max(np.abs(e) / np.maximum(r, REL_FLOOR * white)))}
    if letters is not None and letters.any():
        out["rmse_letters"] = math.sqrt(float(np.mean(e[letters] ** 2))) / white
    return out


def run_setting(args: dict, ref, letters, label: str, knob: str, log=print, **extra) -> dict:
    from . import render

    render(**dict(args, resolution=2, spp=16, noise=None), progress=False)   # warm: its program and table
    t0 = time.perf_counter()
    img = render(**args, progress=False)
    wall = time.perf_counter() - t0
    for _ in range(2 if wall < 0.25 else 0):      # short renders: the best of three (timer noise)
        t0 = time.perf_counter()
        render(**args, progress=False)
        wall = min(wall, time.perf_counter() - t0)
    m = img.metadata
    row = {"knob": knob, "setting": label, "wall_s": wall, "kernel_s": m["kernel_seconds"], "paths": m["paths"],
           "paths_per_s": m["paths"] / max(m["kernel_seconds"], 1e-9),
           "spp": float(np.mean(img.samples)), **errors(img.luminance, ref, letters), **extra}
    if "noise" in m:
        row["noise"] = {k: m["noise"][k] for k in ("target", "reached", "relative_error", "spp")}
    row["_image"] = img
    log(f"  {knob:>12} {label:<34} {wall:7.2f} s  rmse {100 * row['rmse']:.3g} %  max {100 * row['max_error']:.3g} %")
    return row


def fit_order(rows, lo=1, hi=1 << 30, floor=0.0) -> dict | None:
    """RMSE ~ spp^-order over the rows with spp in [lo, hi], up to the first whose RMSE is
    within 3x the float32 floor (the float64 twin's float32 - float64 rms: from there the
    error is rounding, not sampling); Theil-Sen (the median of the pairwise slopes), so that
    one pixel's rare event (a sample blocked by float32 rounding at the pupil's rim, ~1e-6 of
    the samples: that pixel reads 1/spp low) does not tilt the fit."""
    from scipy.stats import theilslopes

    pts = []
    for r in sorted((r for r in rows if lo <= r["spp"] <= hi), key=lambda r: r["spp"]):
        if r["rmse"] <= 3 * floor:
            break
        pts.append((r["spp"], r["rmse"]))
    if len(pts) < 3:
        return None
    slope = float(theilslopes(np.log([p[1] for p in pts]), np.log([p[0] for p in pts]))[0])
    return {"order": -slope, "spp_range": [int(pts[0][0]), int(pts[-1][0])]}


def pareto(rows) -> list[int]:
    """Indices of the rows not dominated in (wall time, rmse) by another row (rows measured
    on a subset of the pixels, the float64 twin, take no part)."""
    whole = [r for r in rows if not r.get("subset")]
    keep = []
    for i, a in enumerate(rows):
        if a.get("subset"):
            continue
        if not any((b["wall_s"] <= a["wall_s"] and b["rmse"] <= a["rmse"]) and
                   (b["wall_s"] < a["wall_s"] or b["rmse"] < a["rmse"]) for b in whole):
            keep.append(i)
    return keep


# ------------------------------------------------------------------ the knobs
def sweep_scene(bs: BenchScene, quick: bool, log=print) -> dict:
    from .render_host import HostTwinError, render_pixels_float64
    from .scene import load_scene

    args = dict(bs.render_args, **(bs.quick_args if quick else {}))
    spps = QUICK_SPPS if quick else SPPS
    sc = load_scene(args.pop("scene"))
    args["scene"] = sc
    ref_spp = bs.quick_reference_spp if quick else bs.reference_spp
    log(f"{bs.name}: {args['resolution']}^2 pixels, reference {ref_spp} spp")
    ref = reference(args, ref_spp, log)
    from . import render

    render(**dict(args, spp=16), progress=False)              # warm: programs, pupil table
    probe = render(**dict(args, spp=1), progress=False)
    letters = letter_mask(probe, sc) if bs.letters else None
    rows, skipped = [], []
    base_spp = 16 if quick else 64

    # samples per pixel x sampler
    for sampler in ("stratified", "blocks", "independent"):
        for spp in spps:
            rows.append(run_setting(dict(args, spp=spp, sampler=sampler, seed=spp), ref, letters,
                                    f"{sampler}, {spp} spp", "spp", log, sampler=sampler))
    # exact vs approximate irradiance (eq. 2 / eq. 3), and its bias at equal samples
    base = next(r for r in rows if r["sampler"] == "stratified" and r["spp"] == base_spp)
    for spp in (base_spp, spps[-1]):
        r = run_setting(dict(args, spp=spp, seed=spp, irradiance="approx"), ref, letters,
                        f"eq. 3 (approx), {spp} spp", "irradiance", log)
        if spp == base_spp:
            r["bias_vs_baseline"] = _bias(r["_image"], base["_image"], base["white"])
        rows.append(r)
    # the passing-pupil table's resolution, at equal samples
    for table in ((257, 32), (65, 16), (17, 8)):
        r = run_setting(dict(args, spp=base_spp, seed=base_spp, pupil_table=table), ref, letters,
                        f"pupil table {table[0]} x {table[1]}, {base_spp} spp", "pupil_table", log)
        r["bias_vs_baseline"] = _bias(r["_image"], base["_image"], base["white"])
        rows.append(r)
    # float32 kernels vs the float64 host twin, same samples, a subset of the pixels
    try:
        step = 4 if not quick else 2
        h, w = base["_image"].shape
        pix = np.stack(np.meshgrid(np.arange(0, w, step), np.arange(0, h, step)), -1).reshape(-1, 2)
        t0 = time.perf_counter()
        y64 = render_pixels_float64(base["_image"], sc, pix) @ LUMA
        t_host = time.perf_counter() - t0
        y32 = base["_image"].luminance[pix[:, 1], pix[:, 0]].astype(np.float64)
        r_sub = {"luminance": ref["luminance"][pix[:, 1], pix[:, 0]], "variance": ref["variance"][pix[:, 1], pix[:, 0]]}
        e64 = errors(y64, r_sub)
        e32 = errors(y32, r_sub)
        d = y32 - y64
        rows.append({"knob": "float64", "subset": True, "setting": f"float64 host twin, {base_spp} spp, {len(pix)} pixels",
                     "wall_s": t_host, "kernel_s": t_host, "paths": float(len(pix) * base_spp),
                     "paths_per_s": len(pix) * base_spp / t_host, "spp": float(base_spp), **e64,
                     "float32_rmse_same_pixels": e32["rmse"],
                     "float32_minus_float64": {"rms": float(np.sqrt(np.mean(d * d))) / base["white"],
                                               "max": float(np.abs(d).max()) / base["white"]}})
        log(f"  {'float64':>12} host twin: float32 - float64 rms {rows[-1]['float32_minus_float64']['rms']:.2g}, "
            f"max {rows[-1]['float32_minus_float64']['max']:.2g} of white ({t_host:.1f} s)")
    except HostTwinError as exc:
        skipped.append({"knob": "float64", "why": str(exc)})
    # the sweep is of the geometric monochrome renderer: the colour and wave effects have their own benchmarks
    skipped.append({"knob": "wavelength_sampling", "why": "spectral rendering: excluded from this geometric "
                    "monochrome sweep (benchmarks/spectral.py measures its cost and colour noise)"})
    skipped.append({"knob": "diffraction", "why": "diffraction: off in this sweep (GEOMETRIC); "
                    "benchmarks/diffraction_render.py and the effects table measure it"})
    white = float(np.percentile(ref["luminance"], 99.5)) or 1.0
    out = {"scene": bs.name, "render_args": _jsonable(args), "reference_spp": ref_spp,
           "reference_seconds": float(ref["seconds"]), "rows": rows, "skipped": skipped,
           # the reference's own RMS error, at most (its variance channel: an upper bound, stratified)
           "reference_rmse_at_most": math.sqrt(float(np.mean(ref["variance"]))) / white}
    if bs.letters:
        out["letter_pixels"] = int(letters.sum())
        out.update(_filters(args, sc, quick, spps, letters, log))
        out.update(_noise_vs_uniform(args, ref, letters, quick, log))
        out.update(_grin(args, quick, log))
    _orders(out)
    return out


def _bias(img, base_img, white) -> dict:
    d = img.luminance.astype(np.float64) - base_img.luminance.astype(np.float64)
    return {"rms": float(np.sqrt(np.mean(d * d))) / white, "max": float(np.abs(d).max()) / white}


def _jsonable(args):
    out = {}
    for k, v in args.items():
        out[k] = getattr(v, "name", None) if k == "scene" else (list(v) if isinstance(v, tuple) else v)
    return out


def _filters(args, sc, quick, spps, letters, log) -> dict:
    """Each pixel filter against a reference of its own; the point filter over the spp sweep."""
    rows = []
    ref_spp = 256 if quick else 4096
    for name in ("gaussian", "mitchell", "point"):
        fargs = dict(args, pixel_filter=name)
        ref = reference(fargs, ref_spp if name != "point" else ref_spp * 4, log)
        counts = spps if name == "point" else spps[-5:-3]
        samplers = ("stratified", "independent") if name == "point" else ("stratified",)
        for sampler in samplers:
            for spp in counts:
                rows.append(run_setting(dict(fargs, spp=spp, sampler=sampler, seed=spp), ref, letters,
                                        f"{name} filter, {sampler}, {spp} spp", "filter", log, sampler=sampler,
                                        pixel_filter=name))
    return {"filter_rows": rows}


def _grin(args, quick, log) -> dict:
    """GRIN integration steps of atchison2006 on the eye chart's 20/20 letter "L" (the
    uniform field barely sees them: its irradiance changes by < 1e-6 from 2 to 256 steps), at
    equal samples against 128 steps."""
    from . import eye

    gargs = dict(scene="eye_chart_6m", center=(0.0, 0.0), fov_deg=0.16, resolution=8 if quick else 48,
                 spp=16 if quick else 128, seed=5, **GEOMETRIC)    # the GRIN steps' own error, not diffraction's
    model = eye.load("atchison2006")
    rows = []
    imgs = {}
    from . import render

    counts = (8, 32) if quick else (2, 4, 8, 16, 32, 128)
    top = counts[-1]
    for steps in counts:
        m = model.configured(grin_steps=steps)
        render(**dict(gargs, eye=m, spp=16, resolution=4), progress=False)      # warm: the pupil table
        t0 = time.perf_counter()
        img = render(**dict(gargs, eye=m), progress=False)
        wall = time.perf_counter() - t0
        imgs[steps] = img
        rows.append({"knob": "grin_steps", "setting": f"atchison2006, {steps} GRIN steps", "steps": steps,
                     "wall_s": wall, "kernel_s": img.metadata["kernel_seconds"], "paths": img.metadata["paths"],
                     "paths_per_s": img.metadata["paths"] / max(img.metadata["kernel_seconds"], 1e-9)})
    white = float(np.percentile(imgs[top].luminance, 99.5)) or 1.0
    for r in rows:
        r["bias_vs_most_steps"] = _bias(imgs[r["steps"]], imgs[top], white)
        log(f"  {'grin_steps':>12} {r['setting']:<34} {r['wall_s']:7.2f} s  bias rms "
            f"{100 * r['bias_vs_most_steps']['rms']:.3g} %  max {100 * r['bias_vs_most_steps']['max']:.3g} %")
    return {"grin_rows": rows, "grin_args": _jsonable(gargs), "grin_reference_steps": top}


def _noise_vs_uniform(args, ref, letters, quick, log) -> dict:
    """The noise target against uniform sampling in one run: render with noise=T, measure its
    maximum pixel error M against the reference, then the least uniform spp (whole blocks,
    doubling then bisection) whose maximum error is at most M, and compare the times. Two
    measures of a pixel's error, each with the target that aims at it: relative
    (|error| / max(reference, 0.1 white): the default noise target) and absolute (|error| /
    white: the target with noise_floor=1)."""
    rows = []
    targets = ("5%",) if quick else ("5%", "2%", "1%")
    comparisons = []
    for (target, floor, measure) in [(t, 0.1, "max_rel_error") for t in targets] + \
            [(t, 1.0, "max_error") for t in targets[-1:]]:
        label = f"noise target {target}" + (", noise_floor 1 (absolute)" if floor == 1.0 else "")
        r = run_setting(dict(args, noise=target, noise_floor=floor, seed=7), ref, letters, label, "noise", log)
        rows.append(r)
        goal = r[measure]
        cache = {}

        def uniform(spp):
            if spp not in cache:
                cache[spp] = run_setting(dict(args, spp=spp, seed=spp + 1), ref, letters, f"uniform {spp} spp",
                                         "noise_vs_uniform", lambda *a: None)
            return cache[spp]

        lo, hi = 16, 64
        top = 1 << 15 if not quick else 1 << 10
        while uniform(hi)[measure] > goal and hi < top:
            lo, hi = hi, hi * 2
        base = {"target": target, "noise_floor": floor, "measure": measure, "max_error": goal,
                "noise_wall_s": r["wall_s"], "noise_paths": r["paths"]}
        if uniform(hi)[measure] <= goal:
            while hi - lo > max(16, hi // 4):
                mid = (lo + hi) // 32 * 16
                if uniform(mid)[measure] <= goal:
                    hi = mid
                else:
                    lo = mid
            u = uniform(hi)
            comparisons.append(dict(base, uniform_spp=hi, uniform_wall_s=u["wall_s"], uniform_paths=u["paths"],
                                    uniform_max_error=u[measure], speedup=u["wall_s"] / r["wall_s"]))
        else:
            u = uniform(hi)
            comparisons.append(dict(base, uniform_spp=None, why=f"uniform sampling did not reach it by {hi} spp",
                                    uniform_max_error=u[measure], uniform_wall_s=u["wall_s"], uniform_paths=u["paths"],
                                    speedup_at_least=u["wall_s"] / r["wall_s"]))
        c = comparisons[-1]
        log(f"  {label}: {measure} {100 * goal:.3g} % in {r['wall_s']:.2f} s; uniform "
            f"{c.get('uniform_spp') or hi} spp: {100 * c['uniform_max_error']:.3g} % in {c['uniform_wall_s']:.2f} s")
        rows.extend(v for v in cache.values())
    return {"noise_rows": rows, "noise_vs_uniform": comparisons}


def _orders(out):
    fits = {}
    f64 = [r for r in out["rows"] if r["knob"] == "float64"]
    floor = f64[0]["float32_minus_float64"]["rms"] if f64 else 0.0
    out["float32_floor_rms"] = floor
    for group, rows in (("box", out["rows"]), ("point", out.get("filter_rows", []))):
        for sampler in ("stratified", "blocks", "independent"):
            rs = [r for r in rows if r.get("sampler") == sampler and r["knob"] in ("spp", "filter")
                  and r.get("pixel_filter", "box") == group]
            if len(rs) >= 3:
                fits[f"{group} {sampler}"] = {"all": fit_order(rs, floor=floor),
                                              "one_block": fit_order(rs, hi=16, floor=floor),
                                              "from_16_spp": fit_order(rs, lo=16, floor=floor)}
    out["convergence_order"] = fits


# ------------------------------------------------------------------ reports
def all_rows(s) -> list:
    """The settings that estimate the same image (the box filter's): the spp sweep, the
    irradiance formula, the table sizes, the float64 twin, the noise target."""
    return s["rows"] + [r for r in s.get("noise_rows", []) if r["knob"] == "noise"]


def write_reports(result: dict, out_dir: Path):
    out_dir.mkdir(parents=True, exist_ok=True)
    clean = json.loads(json.dumps(result, default=lambda o: None))
    for s in clean["scenes"]:
        for key in ("rows", "filter_rows", "noise_rows"):
            for r in s.get(key, []):
                r.pop("_image", None)
    (out_dir / "accuracy.json").write_text(json.dumps(clean, indent=1) + "\n")
    (out_dir / "accuracy.md").write_text(markdown(clean))
    plot(clean, out_dir / "accuracy.png")


def pct(v):
    return "—" if v is None else f"{100 * v:.3g} %"


def markdown(result: dict) -> str:
    lines = ["# Accuracy against time (`retinacl bench accuracy`)", "",
             f"{result['machine']}; {'quick run' if result['quick'] else 'full run'} in {result['seconds']:.0f} s. "
             "Errors relative to the reference's white level (99.5th percentile); wall = render() warm, set-up "
             "included (best of three below 0.25 s); ★ = on the Pareto front of (wall, RMSE). Bias at equal samples: "
             "the difference from the baseline (stratified, same seed and spp) or, for float64, float32 − float64, "
             "relative to white.", ""]
    for s in result["scenes"]:
        rows = all_rows(s)
        front = set(pareto(rows))
        lines += [f"## {s['scene']}", "",
                  f"render args {s['render_args']}; reference {s['reference_spp']} spp "
                  f"({s['reference_seconds']:.0f} s, cached; its own RMS error at most "
                  f"{pct(s['reference_rmse_at_most'])}, included in the RMSEs)" +
                  (f"; 20/20 letters: {s['letter_pixels']} pixels" if "letter_pixels" in s else ""), "",
                  "| knob | setting | wall s | M paths/s | RMSE | max error |" +
                  (" RMSE 20/20 letters |" if "letter_pixels" in s else "") + " bias at equal samples (rms / max) |",
                  "|---|---|---|---|---|---|" + ("---|" if "letter_pixels" in s else "") + "---|"]
        for i, r in enumerate(rows):
            bias = r.get("bias_vs_baseline") or r.get("float32_minus_float64")
            lines.append(f"| {r['knob']} | {r['setting']}{' ★' if i in front else ''} | {r['wall_s']:.2f} | "
                         f"{r['paths_per_s'] / 1e6:.2f} | {pct(r['rmse'])} | {pct(r['max_error'])} |" +
                         (f" {pct(r.get('rmse_letters'))} |" if "letter_pixels" in s else "") +
                         (f" {bias['rms']:.2g} / {bias['max']:.2g} |" if bias else " |"))
        if s.get("filter_rows"):
            lines += ["", "Other pixel filters, each against a reference of its own filter (a filter changes what a "
                          "pixel is; not on the front above):", "",
                      "| setting | wall s | M paths/s | RMSE | max error | RMSE 20/20 letters |", "|---|---|---|---|---|---|"]
            for r in s["filter_rows"]:
                lines.append(f"| {r['setting']} | {r['wall_s']:.2f} | {r['paths_per_s'] / 1e6:.2f} | {pct(r['rmse'])} | "
                             f"{pct(r['max_error'])} | {pct(r.get('rmse_letters'))} |")
        lines += ["", "Fitted convergence order p (RMSE ~ spp^-p):", ""]
        for k, v in s["convergence_order"].items():
            parts = [f"{f['order']:.2f} over {f['spp_range'][0]}–{f['spp_range'][1]} spp"
                     for f in (v["all"], v.get("one_block"), v["from_16_spp"]) if f]
            lines.append(f"- {k}: p = " + "; ".join(parts))
        lines.append(f"- (points with RMSE below 3x the float32 floor, {s['float32_floor_rms']:.2g} of white rms, are "
                     f"left out of the fits)")
        if s.get("noise_vs_uniform"):
            lines += ["", "Noise target against uniform sampling, the same maximum pixel error (one run; relative: "
                          "|error| / max(reference, 0.1 white), the default target's measure; absolute: |error| / "
                          "white, the target with noise_floor 1):", "",
                      "| target | measure | max error reached | noise: wall s (M paths) | uniform: spp, wall s (M paths) "
                      "| uniform / noise: time, paths |", "|---|---|---|---|---|---|"]
            for c in s["noise_vs_uniform"]:
                m = "relative" if c["measure"] == "max_rel_error" else "absolute"
                if c.get("uniform_spp"):
                    lines.append(f"| {c['target']} | {m} | {pct(c['max_error'])} | {c['noise_wall_s']:.2f} "
                                 f"({c['noise_paths'] / 1e6:.1f}) | {c['uniform_spp']}, {c['uniform_wall_s']:.2f} "
                                 f"({c['uniform_paths'] / 1e6:.1f}) | {c['speedup']:.1f}, "
                                 f"{c['uniform_paths'] / c['noise_paths']:.1f} |")
                else:
                    lines.append(f"| {c['target']} | {m} | {pct(c['max_error'])} | {c['noise_wall_s']:.2f} "
                                 f"({c['noise_paths'] / 1e6:.1f}) | {c['why']} ({pct(c['uniform_max_error'])} in "
                                 f"{c['uniform_wall_s']:.2f} s, {c['uniform_paths'] / 1e6:.0f} M paths) | "
                                 f"> {c['speedup_at_least']:.1f}, > {c['uniform_paths'] / c['noise_paths']:.0f} |")
            lines.append("")
        for r in s.get("grin_rows", []):
            lines.append(f"- {r['setting']}: {r['wall_s']:.2f} s, {r['paths_per_s'] / 1e6:.2f} M paths/s, bias vs "
                         f"{s['grin_reference_steps']} steps at equal samples: rms {pct(r['bias_vs_most_steps']['rms'])}, "
                         f"max {pct(r['bias_vs_most_steps']['max'])}")
        for k in s["skipped"]:
            lines.append(f"- {k['knob']}: {k['why']}")
        lines += ["", "Which setting for an error budget (the fastest on the front that reaches it):", ""]
        for budget in (0.1, 0.03, 0.01, 0.003, 0.001, 1e-4, 1e-5, 1e-6):
            ok = [rows[i] for i in front if rows[i]["rmse"] <= budget]
            best = min(ok, key=lambda r: r["wall_s"]) if ok else None
            lines.append(f"- RMSE ≤ {pct(budget)}: " + (f"{best['setting']} ({best['wall_s']:.2f} s)" if best
                                                        else "not reached by any setting measured"))
        lines.append("")
    return "\n".join(lines) + "\n"


def plot(result: dict, path: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenes = result["scenes"]
    fig, axes = plt.subplots(1, len(scenes), figsize=(6.5 * len(scenes), 5), squeeze=False)
    style = {"spp": "o", "irradiance": "s", "pupil_table": "^", "float64": "D", "filter": "v", "noise": "*"}
    for ax, s in zip(axes[0], scenes):
        rows = [r for r in all_rows(s) if r["rmse"] > 0]
        pts = [r for r in s.get("filter_rows", []) if r.get("pixel_filter") == "point" and r["rmse"] > 0]
        for sampler, marker in (("stratified", "x"), ("independent", "+")):
            sel = [r for r in pts if r["sampler"] == sampler]
            if sel:
                ax.loglog([r["wall_s"] for r in sel], [r["rmse"] for r in sel], marker, ms=5, alpha=0.6,
                          label=f"point filter ({sampler}; own reference)")
        for knob, marker in style.items():
            for sampler in ("stratified", "blocks", "independent", None):
                pts = [r for r in rows if r["knob"] == knob and r.get("sampler") == sampler]
                if pts:
                    lab = f"{knob}" + (f" ({sampler})" if sampler else "")
                    ax.loglog([r["wall_s"] for r in pts], [r["rmse"] for r in pts], marker, ms=5, alpha=0.75,
                              label=lab)
        front = sorted((rows[i] for i in pareto(rows)), key=lambda r: r["wall_s"])
        ax.loglog([r["wall_s"] for r in front], [r["rmse"] for r in front], "k-", lw=1, label="Pareto front")
        from matplotlib.ticker import NullFormatter

        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_xlabel("wall time (s, warm)")
        ax.set_ylabel("RMSE / white")
        ax.set_title(s["scene"])
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def machine() -> str:
    from .device import get_context

    _, _, info = get_context(None)
    return f"{platform.node() or 'this machine'}: {info.name} [{info.platform}], {platform.python_version()}"


def main(out_dir: str | Path, quick: bool = False, scenes=None, log=None) -> dict:
    log = log or (lambda *a: print(*a, file=sys.stderr, flush=True))
    t0 = time.perf_counter()
    names = list(scenes) if scenes else list(SCENES)
    for n in names:
        if n not in SCENES:
            raise ValueError(f"scene {n!r}: choose from {', '.join(SCENES)}")
    result = {"quick": quick, "machine": machine(), "scenes": [sweep_scene(SCENES[n], quick, log) for n in names]}
    result["seconds"] = time.perf_counter() - t0
    write_reports(result, Path(out_dir))
    return result
