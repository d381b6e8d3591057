"""numba, configured once for the whole package: import `numba` from here in kernel modules.

Threading layer: numba's default OpenMP layer spin-waits between parallel regions (GNU OpenMP's
ACTIVE wait policy). On two cores shared with Embree's threads and other work that made a
40k-streak frame 3-4x slower (measured, interleaved runs at load ~2.8: median 104-124 ms vs
35-77 ms with the workqueue layer, which sleeps). The layer is process-wide and chosen at the
first parallel launch; an explicit NUMBA_THREADING_LAYER (or OMP_WAIT_POLICY=PASSIVE with omp)
wins. workqueue does not allow two Python threads to run parallel kernels at once: geoweather
runs its kernels on the rendering thread only (frame writing uses a second thread, no kernels).

Structured kernel arguments: kernels take namedtuples of arrays and scalars (numba reads them as
tuples) for their inputs, and their output arrays as separate arguments. numba 0.68.1 can silently
drop a parallel loop's writes into arrays unpacked from a tuple argument: found moving
`metaball_grid._evaluate` to structured arguments (side and attr came back all zero), and in

    @njit(parallel=True)
    def k(p, out):
        f, s = out
        for i in prange(p.shape[0]):
            f[i] = 1.0
            s[i] = 2.0 * p[i]

    k(np.arange(5.0), (np.zeros(5), np.zeros(5)))  # both arrays stay zero

(the same body inside an inner `for` loop writes). Not every such kernel loses them (the flood's
`screen_lookup` writes through its `LookupOut`, checked against its reference), which is what makes
it dangerous: outputs as separate arguments leave no question. Reads through tuples are unaffected.
"""
from __future__ import annotations

import os

import numba

if "NUMBA_THREADING_LAYER" not in os.environ:
    numba.config.THREADING_LAYER = "workqueue"

__all__ = ["numba"]


# --- thread budgets ------------------------------------------------------------------------------
# A process renders with numba's threads, torch's intra-op threads and Embree's (TBB, inside
# Open3D). One process uses every core; several workers on one machine (`distribute/`) each get
# a share, set here once at the worker's start, so that N workers on N cores do not run N x N
# threads. 0 means "each library's own default" (every core).
_EMBREE_THREADS = 0


def limit_threads(n: int) -> None:
    """Give this process n threads in each pool: numba's, torch's and Embree's (Open3D's
    RaycastingScene takes `nthreads` per call; `embree_threads()` is what the ray caster passes).
    BLAS is single-threaded already (geoweather's __init__ sets OPENBLAS_NUM_THREADS=1)."""
    global _EMBREE_THREADS
    n = int(n)
    if n < 1:
        raise ValueError(f"limit_threads: n must be >= 1, got {n}")
    numba.set_num_threads(min(n, numba.config.NUMBA_NUM_THREADS))
    try:
        import torch
    except ImportError:  # pragma: no cover - torch is a dependency; the limit is still kept for the rest
        torch = None
    if torch is not None:
        torch.set_num_threads(n)
    _EMBREE_THREADS = n


def embree_threads() -> int:
    """Threads for an Embree build or query: the limit of `limit_threads`, 0 (automatic) if none."""
    return _EMBREE_THREADS
