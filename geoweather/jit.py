"""numba, configured once for the whole package: import `numba` from here in kernel modules.

Threading layer: numba's default OpenMP layer spin-waits between parallel regions (GNU OpenMP's
ACTIVE wait policy). On two cores shared with Embree's threads and other work that made a
40k-streak frame 3-4x slower (measured, interleaved runs at load ~2.8: median 104-124 ms vs
35-77 ms with the workqueue layer, which sleeps). The layer is process-wide and chosen at the
first parallel launch; an explicit NUMBA_THREADING_LAYER (or OMP_WAIT_POLICY=PASSIVE with omp)
wins. workqueue does not allow two Python threads to run parallel kernels at once: geoweather
runs its kernels on the rendering thread only (frame writing uses a second thread, no kernels).
"""
from __future__ import annotations

import os

import numba

if "NUMBA_THREADING_LAYER" not in os.environ:
    numba.config.THREADING_LAYER = "workqueue"

__all__ = ["numba"]
