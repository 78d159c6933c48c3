"""process_pool: workers start with one native thread each; this process's environment is restored."""

import os

from solvers.parallel import THREAD_VARIABLES, process_pool


def _thread_settings(_):
    return {name: os.environ.get(name) for name in THREAD_VARIABLES}


def test_workers_run_single_threaded_and_the_environment_is_restored(monkeypatch):
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "2")
    monkeypatch.delenv("NUMBA_NUM_THREADS", raising=False)
    with process_pool(2) as pool:
        seen = list(pool.map(_thread_settings, range(2)))
    assert all(settings == {name: "1" for name in THREAD_VARIABLES} for settings in seen)
    assert os.environ["OPENBLAS_NUM_THREADS"] == "2" and "NUMBA_NUM_THREADS" not in os.environ
