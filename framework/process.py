"""Process settings, applied by the command line and by every worker it starts (never on import).

* BLAS threads: our matrices are small (at most a few hundred rows by a hundred columns) and studies run in
  parallel processes, so a multi-threaded BLAS only adds contention (measured: 5x slower maximum likelihood
  on 2 busy cores). One thread, unless the environment sets ``OPENBLAS_NUM_THREADS``, ``OMP_NUM_THREADS`` or
  ``MKL_NUM_THREADS`` (a value there wins). Applied at run time by ``threadpoolctl``, so it holds whenever
  NumPy was loaded.
* Matplotlib draws to files (the ``Agg`` backend), with no screen needed.
"""

from __future__ import annotations

import os

import matplotlib
from threadpoolctl import threadpool_limits

THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def configure() -> None:
    """Apply the settings to this process (idempotent)."""
    if not any(name in os.environ for name in THREAD_VARIABLES):
        threadpool_limits(1)
    matplotlib.use("Agg")
