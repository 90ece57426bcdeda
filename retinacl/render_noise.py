"""The noise target (render(noise=...), `retinacl render --noise 0.5%`): keep sampling until
every pixel's relative standard error is below the target, the samples going where the
noise is.

A pixel's standard error is the square root of its variance channel (render_output: the
scatter between its K blocks of 16 samples / K; an upper bound for the stratified
sequence, so the target is met conservatively, and unbiased for sampler="blocks"). Its
relative error is that over max(mean, floor x white): white is the image's white level
(the 99.5th percentile of the positive pixel luminances, the PNG preview's automatic
white), so pixels darker than `floor` x white (the letters of a chart, a black
background) are held to the absolute error target x floor x white instead of a relative
error that is ill-defined near zero.

Policy (rounds after a first uniform pass of start_spp samples a pixel, at least 2 blocks
so that the scatter is defined):
1. every pixel's relative error e; the map is dilated by its 3 x 3 maximum, so a pixel
   whose own estimate came out low by chance (K - 1 degrees of freedom) is still sampled
   when a neighbour is noisy (edges run across pixels), and a noisy region's rim too;
2. pixels with e > target get n (e / target)^2 - n more samples (the variance of the mean
   falls as 1 / n), at most doubling a round, rounded down to a power of two of blocks (so
   one launch serves all pixels of one increment, and no pixel overshoots), at least one
   block, never past max_spp;
3. the pixels of each increment are launched as lists of (pixel, first sample) jobs, each
   continuing its own sequence: a pixel's samples are always a prefix of its sequence in
   whole blocks, so its stratification holds (every prefix of 2^k blocks is a net).
Until no pixel is above the target (or all above it are at max_spp), or the time budget
runs out (checked after every launch; the image so far is returned, complete=False).
"""

from __future__ import annotations

import math
import re
import time
from dataclasses import dataclass, field

import numpy as np

from .render_film import PATHS_PER_LAUNCH, TILE_PIXELS
from .sample import SOBOL_BLOCK

DEFAULT_FLOOR = 0.1          # of the white level
DEFAULT_MAX_SPP = 1 << 16
DEFAULT_START_SPP = 64       # 4 blocks


class NoiseTargetError(ValueError):
    pass


def parse_noise(value) -> float:
    """A relative noise target: 0.005, "0.005" or "0.5%" -> 0.005 (0 < target < 1)."""
    text = str(value).strip()
    m = re.fullmatch(r"([0-9.eE+-]+)\s*(%?)", text)
    try:
        target = float(m.group(1)) / (100.0 if m.group(2) else 1.0) if m else float("nan")
    except ValueError:
        target = float("nan")
    if not (0.0 < target < 1.0):
        raise NoiseTargetError(f"noise {value!r}: give a relative standard error between 0 and 1, "
                               f"e.g. 0.005 or 0.5%")
    return target


@dataclass
class NoiseTarget:
    """A per-pixel noise goal: the relative standard error to reach, its floor and the samples allowed."""
    target: float                       # relative standard error per pixel
    floor: float = DEFAULT_FLOOR        # of the white level: the darkest mean the error is relative to
    max_spp: int = DEFAULT_MAX_SPP
    start_spp: int = DEFAULT_START_SPP

    def __post_init__(self):
        self.target = parse_noise(self.target)
        if not (0.0 <= float(self.floor) <= 1.0):
            raise NoiseTargetError(f"noise_floor {self.floor!r}: give a fraction of the white level in [0, 1]")
        if int(self.start_spp) < 2 * SOBOL_BLOCK or int(self.start_spp) % SOBOL_BLOCK:
            raise NoiseTargetError(f"spp {self.start_spp!r} with a noise target: the first pass needs whole blocks "
                                   f"of {SOBOL_BLOCK} samples and at least 2 of them (the noise estimate is their "
                                   f"scatter); give a multiple of {SOBOL_BLOCK}, at least {2 * SOBOL_BLOCK}")
        if int(self.max_spp) < int(self.start_spp) or int(self.max_spp) % SOBOL_BLOCK or int(self.max_spp) > 1 << 24:
            raise NoiseTargetError(f"max_spp {self.max_spp!r}: give a multiple of {SOBOL_BLOCK} from spp "
                                   f"({self.start_spp}) to 2^24")


@dataclass
class NoiseReport:
    """What a noise-target render reached (metadata["noise"])."""
    target: float
    floor: float
    max_spp: int
    rounds: int = 0
    white: float = 0.0
    seconds: float = 0.0
    reached: bool = False
    history: list = field(default_factory=list)    # per round: pixels sampled, paths, max error

    def summary(self, film) -> dict:
        e, _ = relative_error(film, self.floor)
        n = film.count.astype(np.float64)
        q = np.percentile(e, [50, 90, 99], method="nearest") if e.size else [0.0] * 3   # inf: pixels of one block
        return {
            "target": self.target, "floor_of_white": self.floor, "floor_irradiance": self.floor * self.white,
            "white": self.white, "max_spp": self.max_spp, "reached": self.reached, "rounds": self.rounds,
            "seconds": self.seconds,
            "relative_error": {"max": float(e.max(initial=0.0)), "p50": float(q[0]), "p90": float(q[1]),
                               "p99": float(q[2])},
            "pixels_above_target": int(np.count_nonzero(e > self.target)),
            "spp": {"min": int(n.min()) if n.size else 0, "mean": float(n.mean()) if n.size else 0.0,
                    "max": int(n.max()) if n.size else 0},
            "rounds_detail": self.history,
            "definition": ("relative error = sqrt(variance channel) / max(mean luminance, floor_of_white x white), "
                           "white = the 99.5th percentile of the positive pixel luminances"),
        }


def white_level(mean_y: np.ndarray) -> float:
    from .preview import white_point

    return white_point(mean_y.astype(np.float32))


def relative_error(film, floor: float, dilate: bool = False):
    """(relative standard error per pixel (n,), white level) from the film's sums (not yet
    finished): sqrt(M2_blocks / (K - 1) / K) / max(mean Y, floor x white); pixels of fewer
    than 2 blocks get inf (unknown). dilate: the 3 x 3 maximum of the map."""
    n = film.count.astype(np.float64)
    k = n / film.block
    mean = np.divide(film.rgb.astype(np.float64) @ np.array(film.luma), n, out=np.zeros_like(n), where=n > 0)
    var = np.divide(film.m2_blocks.astype(np.float64), (k - 1) * k, out=np.full_like(n, np.inf), where=k > 1.5)
    white = white_level(mean)
    denom = np.maximum(mean, floor * white)
    with np.errstate(divide="ignore", invalid="ignore"):
        e = np.sqrt(np.maximum(var, 0.0)) / denom
    e = np.where(denom > 0, e, np.where(var > 0, np.inf, 0.0))
    if dilate:
        e = dilate3(e.reshape(film.height, film.width)).ravel()
    return e, white


def dilate3(a: np.ndarray) -> np.ndarray:
    """3 x 3 maximum filter of a 2-D array (edges: the pixels that exist)."""
    p = np.pad(a, 1, mode="edge")
    out = a.copy()
    h, w = a.shape
    for dy in range(3):
        for dx in range(3):
            np.maximum(out, p[dy:dy + h, dx:dx + w], out=out)
    return out


DILATE = "top-up"


def increments(n: np.ndarray, e: np.ndarray, e_near: np.ndarray, target: float, max_spp: int) -> np.ndarray:
    """Samples to add to pixels of n samples, relative error e and e_near (the 3 x 3 maximum
    of e): where e > target enough for the target if the variance falls as 1 / n, at most
    doubling, rounded down to a power of two of blocks, at least one block; where only
    e_near > target one block (the pixel's own estimate gets more degrees of freedom while
    its neighbour is sampled); at most max_spp - n."""
    if DILATE == "full":
        e = e_near
    need = np.where(e > target, n * (np.minimum(e, 1e6) / target) ** 2 - n, 0.0)
    blocks = np.minimum(need, n) / SOBOL_BLOCK
    add_blocks = np.where(blocks >= 1, 2.0 ** np.floor(np.log2(np.maximum(blocks, 1.0))), 1.0)
    add = np.where(e > target, add_blocks * SOBOL_BLOCK, 0.0)
    if DILATE == "top-up":
        add = np.where((add == 0) & (e_near > target), SOBOL_BLOCK, add)
    return np.minimum(add, np.maximum(max_spp - n, 0.0)).astype(np.int64)


def run_noise_target(launcher, film, goal: NoiseTarget, budget, report: NoiseReport, bar=None) -> bool:
    """Rounds of the policy after the first pass (run_passes to goal.start_spp), recorded in
    `report`. Returns False when the budget ran out (the image so far stands), else True."""
    t0 = time.perf_counter()
    per_launch = min(TILE_PIXELS, film.tile_pixels)
    try:
        while True:
            e, report.white = relative_error(film, goal.floor)
            e_near = dilate3(e.reshape(film.height, film.width)).ravel()
            add = increments(film.count.astype(np.float64), e, e_near, goal.target, goal.max_spp)
            todo = np.flatnonzero(add > 0)
            if todo.size == 0:
                report.reached = not bool(np.any(e > goal.target))
                return True
            report.rounds += 1
            round_paths = 0.0
            # One launch per ~PATHS_PER_LAUNCH paths, the jobs sorted by their samples (the
            # work-groups get like work), each pixel continuing its own sequence.
            todo = todo[np.argsort(add[todo], kind="stable")]
            ends = np.cumsum(add[todo], dtype=np.float64)
            cuts = np.searchsorted(ends, np.arange(1, int(ends[-1] // PATHS_PER_LAUNCH) + 1) * PATHS_PER_LAUNCH)
            for part in np.split(todo, np.unique(np.concatenate([cuts, np.arange(per_launch, todo.size, per_launch)]))):
                if part.size == 0:
                    continue
                paths = launcher.jobs(part, film.count[part].astype(np.uint32), add[part])
                round_paths += paths
                if bar is not None:
                    bar.total = max(bar.total or 0, bar.n + paths)
                    bar.update(paths)
                if budget.expired():
                    report.history.append({"pixels": int(todo.size), "paths": round_paths,
                                           "max_error": float(e.max())})
                    return False
            report.history.append({"pixels": int(todo.size), "paths": round_paths, "max_error": float(e.max())})
    finally:
        report.seconds = time.perf_counter() - t0


def noise_metadata_line(summary: dict) -> str:
    """The final CLI line's noise part."""
    r, n = summary["relative_error"], summary["spp"]
    pct = lambda v: f"{100 * v:.3g} %" if math.isfinite(v) else "inf"
    state = "reached" if summary["reached"] else f"{summary['pixels_above_target']} pixels above it"
    return (f"noise target {pct(summary['target'])} {state}: relative error max {pct(r['max'])}, "
            f"p99 {pct(r['p99'])}, p50 {pct(r['p50'])}; spp min {n['min']} / mean {n['mean']:.0f} / max {n['max']}, "
            f"{summary['rounds']} rounds in {summary['seconds']:.1f} s")
