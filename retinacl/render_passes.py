"""Render stage 4, the passes: launches of render_pass (kernels/render.cl) over the tiles,
pass after pass, each adding its samples to the film.

Order: passes outer, tiles inner, so a render stopped early is the whole image at fewer
samples. A pass is whole blocks of the sample sequence (retinacl.sample), sized so that a
launch is about PATHS_PER_LAUNCH samples; every pass is unbiased and the finished pixel is
fully stratified. The time budget (counted from the start of render(), set-up included)
is checked after every launch; the first launch always runs, so a stopped image has
samples. A render whose last launch finished is complete whatever the clock says.
Ctrl-C (KeyboardInterrupt) is let through to the caller (render() decides).
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass

import numpy as np

from . import structs

WORK_GROUP = 64
PROJECTIONS = {"orthographic": 0, "equidistant": 1}

PARAMS_DTYPE = np.dtype([
    ("width", np.int32), ("height", np.int32), ("pixel_begin", np.int32), ("n_pixels", np.int32),
    ("seed_lo", np.uint32), ("seed_hi", np.uint32), ("sample_begin", np.uint32), ("n_samples", np.uint32),
    ("spp", np.uint32), ("block_size", np.uint32), ("n_surfaces", np.int32), ("projection", np.int32),
    ("sampler", np.uint32), ("pixel_jobs", np.int32),
    ("n2_vitreous", np.float32), ("exit_pupil_z", np.float32), ("exit_pupil_area", np.float32),
    ("rot", np.float32, (9,)), ("eye", np.float32, (3,)), ("background", np.float32, (3,))])
structs.register_struct("RenderParams", PARAMS_DTYPE,
                        defines={f"RENDER_PROJECTION_{k.upper()}": v for k, v in PROJECTIONS.items()})


class BudgetExpired(Exception):
    """The time budget ran out (render() turns it into a partial image)."""


@dataclass
class Budget:
    """A render's time budget: the start time and the limit in seconds (None: none)."""
    start: float
    limit: float | None

    def elapsed(self) -> float:
        return time.perf_counter() - self.start

    def expired(self) -> bool:
        return self.limit is not None and self.elapsed() > self.limit


@dataclass
class PassStats:
    """The kernel time and launches of a render's passes."""
    kernel_seconds: float = 0.0
    first_launch_seconds: float = 0.0
    first_launch_paths: float = 0.0
    launches: int = 0


class Launcher:
    """The render kernel's buffers for a run of launches, each adding samples to the film:
    a tile of consecutive pixels from one first sample (tile()), or a list of pixels each
    from its own first sample (jobs(): the noise target's passes over the pixels still too
    noisy). `params` is a RenderParams record (the per-launch fields are filled in here);
    args_before / args_after are the kernel arguments before and after the params buffer."""

    def __init__(self, queue, render_kernel, params, args_before, args_after, film, ctx, stats, max_items: int):
        import pyopencl as cl

        self.cl, self.queue, self.kernel, self.params = cl, queue, render_kernel, params
        self.args_before, self.args_after, self.film, self.stats = args_before, args_after, film, stats
        self.ctx = ctx
        self.max_items = int(max_items)
        self.b_accum = cl.Buffer(ctx, cl.mem_flags.READ_WRITE, self.max_items * film.accum_stride * 4)
        self.b_params = cl.Buffer(ctx, cl.mem_flags.READ_ONLY, PARAMS_DTYPE.itemsize)
        self.b_jobs = None
        self.host = np.zeros((self.max_items, film.accum_stride), np.float32)
        # A fixed work-group size: PoCL compiles a kernel per work-group size on its first launch.
        self.local = min(WORK_GROUP, ctx.devices[0].max_work_group_size)

    def _run(self, n: int, n_samples: int, b_jobs) -> float:
        cl = self.cl
        t0 = time.perf_counter()
        self.params["n_pixels"], self.params["n_samples"] = n, n_samples
        cl.enqueue_copy(self.queue, self.b_params, self.params)
        cl.enqueue_fill_buffer(self.queue, self.b_accum, np.float32(0), 0, n * self.film.accum_stride * 4)
        self.kernel(self.queue, (-(-n // self.local) * self.local,), (self.local,), *self.args_before, self.b_params,
                    *self.args_after, b_jobs, self.b_accum)
        cl.enqueue_copy(self.queue, self.host[:n], self.b_accum)
        self.queue.finish()
        # kernel time: each launch from its enqueue to its result on the host, summed; the host's
        # merge of the results into the film (Film.add, ~4 ms a 256^2 tile) is host time
        seconds = time.perf_counter() - t0
        st = self.stats
        st.launches += 1
        if st.launches == 1:
            st.first_launch_seconds = seconds
            st.first_launch_paths = float(n) * n_samples
        st.kernel_seconds += seconds

    def tile(self, begin: int, n: int, sample_begin: int, n_samples: int) -> float:
        """Samples [sample_begin, + n_samples) of pixels [begin, begin + n); returns the paths."""
        if self.b_jobs is None:
            self.b_jobs = self.cl.Buffer(self.ctx, self.cl.mem_flags.READ_ONLY, 16)   # unused by tiles
        self.params["pixel_jobs"], self.params["pixel_begin"], self.params["sample_begin"] = 0, begin, sample_begin
        self._run(n, n_samples, self.b_jobs)
        self.film.add(begin, self.host[:n])
        return float(n) * n_samples

    def jobs(self, pixels: np.ndarray, sample_begins: np.ndarray, n_samples: np.ndarray) -> float:
        """Samples [sample_begins[i], + n_samples[i]) of pixels[i] (distinct; whole blocks);
        returns the paths."""
        n = len(pixels)
        jobs = np.zeros((n, 4), np.uint32)
        jobs[:, 0], jobs[:, 1], jobs[:, 2] = pixels, sample_begins, n_samples
        b_jobs = self.cl.Buffer(self.ctx, self.cl.mem_flags.READ_ONLY | self.cl.mem_flags.COPY_HOST_PTR, hostbuf=jobs)
        self.params["pixel_jobs"], self.params["pixel_begin"], self.params["sample_begin"] = 1, 0, 0
        self._run(n, 0, b_jobs)
        self.film.add(pixels, self.host[:n])
        return float(np.sum(n_samples, dtype=np.float64))


def progress_bar(total, progress: bool, desc="render"):
    if not progress:
        return None
    from .progress import bar

    return bar(total=total, unit="path", unit_scale=True, desc=desc, file=sys.stderr, disable=None)


def run_passes(launcher: Launcher, film, spp: int, block: int, budget: Budget, bar=None, last=True) -> bool:
    """Launch every (pass, tile) up to spp samples a pixel; True when all samples are done,
    False when the budget ran out (checked after every launch but the last one when `last`:
    a render whose last launch finished is complete)."""
    tiles = film.tiles()
    jobs = [(p, t) for p in film.passes(spp, block) for t in tiles]
    for k, ((first, n_samples), (begin, n)) in enumerate(jobs):
        paths = launcher.tile(begin, n, first, n_samples)
        if bar is not None:
            bar.update(paths)
        if (k + 1 < len(jobs) or not last) and budget.expired():
            return False
    return True
