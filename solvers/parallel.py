"""Process pools for independent solves, with one thread per worker process.

A spawned worker that imports NumPy starts OpenBLAS (and OpenMP, numba) with one thread per
core; several such workers, each also running HiGHS, oversubscribe the cores, and the libraries'
busy-waiting threads slow every solve (docs/architecture.md, "Native threads").  The pool's
workers therefore start with those libraries limited to one thread each.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor

__all__ = ["process_pool"]

#: Environment variables that size the native thread pools of a fresh process.
THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")


@contextlib.contextmanager
def process_pool(workers: int):
    """A spawn-context ProcessPoolExecutor whose workers run single-threaded native libraries.

    The variables are set in this process's environment while the pool is open (workers are
    spawned on the first submissions and inherit them) and restored afterwards.
    """
    saved = {name: os.environ.get(name) for name in THREAD_VARIABLES}
    os.environ.update({name: "1" for name in THREAD_VARIABLES})
    try:
        with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn")) as pool:
            yield pool
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value
