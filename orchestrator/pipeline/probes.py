"""f(x, u) of a plant for identification, on both cores when the FMU is slow.

`PlantDerivatives` is the callable identification samples: it evaluates blocks of points on the
plant's own instance, and once a block would take longer than `parallel_after` seconds on one core
(a slow Co-Simulation FMU, whose every probe initializes an instance), it starts `workers`
processes, each opening its own instance of the same FMU, and splits every later block between
them.  Workers return the same numbers as the plant's own instance (each probe starts a fresh
initialization at its point).
"""

from __future__ import annotations

import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from plant_models import FmuPlant, PlantSpec, open_plant

__all__ = ["PlantDerivatives", "PARALLEL_AFTER"]

#: A block of points projected to take longer than this on one core is split between the workers.
PARALLEL_AFTER = 2.0

_WORKER_PLANT: FmuPlant | None = None


def _open_worker(spec: PlantSpec) -> None:
    global _WORKER_PLANT
    _WORKER_PLANT = open_plant(spec)


def _worker_derivatives(z: np.ndarray) -> np.ndarray:
    nx = _WORKER_PLANT.n_states
    return np.reshape(_WORKER_PLANT.derivatives(z[:, :nx], z[:, nx:]), (len(z), nx))


class PlantDerivatives:
    """z = (x, u) rows -> dx/dt rows of `plant`, in worker processes once blocks are slow (see the module).

    Use as a context manager: the workers are stopped at exit.
    """

    def __init__(self, plant: FmuPlant, *, workers: int = 2, parallel_after: float = PARALLEL_AFTER):
        self.plant, self.workers, self.parallel_after = plant, int(workers), float(parallel_after)
        self.pool: ProcessPoolExecutor | None = None
        self.seconds_per_point: float | None = None
        """Measured on the plant's own instance, before any worker starts."""

    def __call__(self, z: np.ndarray) -> np.ndarray:
        z = np.atleast_2d(np.asarray(z, dtype=float))
        if self.pool is None and self._slow(len(z)):
            import multiprocessing

            self.pool = ProcessPoolExecutor(self.workers, mp_context=multiprocessing.get_context("spawn"),
                                            initializer=_open_worker, initargs=(self.plant.spec,))
        if self.pool is not None and len(z) >= self.workers:
            return np.vstack(list(self.pool.map(_worker_derivatives, np.array_split(z, self.workers))))
        started = time.perf_counter()
        nx = self.plant.n_states
        out = np.reshape(self.plant.derivatives(z[:, :nx], z[:, nx:]), (len(z), nx))
        if self.seconds_per_point is None:
            self.seconds_per_point = (time.perf_counter() - started) / len(z)
        return out

    def _slow(self, points: int) -> bool:
        return (self.workers > 1 and self.seconds_per_point is not None
                and self.seconds_per_point * points > self.parallel_after)

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown(cancel_futures=True)
            self.pool = None

    def __enter__(self) -> "PlantDerivatives":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
