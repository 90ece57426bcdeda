"""The host's BLAS on one thread while a render builds its wave optics.

The float64 host work of the diffraction rule and the PSF-kick tables (retinacl.diffraction,
retinacl.psf_kick) multiplies small complex matrices (``cell_masses``: 97 x 133 by 133 x 133).
OpenBLAS splits such a product over every core, and its threads spin while they wait; on a CPU
device PoCL's worker threads, still spinning after the render's first kernel launches (the
BVH's depth probe), want the same cores. On this 2-core machine the products took ~0.14 s each
instead of ~2 ms (pyinstrument, cold start of the default render: cell_masses 0.99 s against
0.08 s with one BLAS thread). threadpoolctl limits the BLAS pool for the duration of a block;
the pool is the process's, so BLAS in other threads of the process is limited meanwhile too.
"""

from __future__ import annotations

from contextlib import contextmanager


@contextmanager
def single_threaded_blas():
    """Within the block, BLAS (numpy's and scipy's OpenBLAS or MKL) runs on one thread."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        yield
