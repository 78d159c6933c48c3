"""Sweeps on Dask distributed: the same 16-case sweep on 1 and 2 local workers, and the engine's overhead.

The sweep: siso_paper, one cycle per case, the disturbance's size (8 values) by its time (2
values); every case plans nothing (the nominal plan is one task, shared) and runs both loops on
the FMU, re-planning where the deviation crosses the threshold.  Measured in one run: wall time
with 1 and 2 workers, in all and for the cases (from the shared plan's end to the last case's
row: the plan is one task, and starting the workers, writing the summary figure and table and
shutting down are fixed costs, so the whole sweep cannot reach 2x; the target, about 1.8x, is
for the cases, and the fixed costs are reported apart), and the engine's time
per case beyond the case's own (worker time after the plan less the cases' own, over the cases)
against the same case run directly in this process.  Medians of three interleaved rounds.

The baseline in the same rounds: the same 16 cases, after the same plan, on a plain process pool
(``concurrent.futures``, 1 and 2 fresh processes): what two processes gain on this
machine without any engine. Two processes here slow each other by 5-30 % (shared virtual cores:
even two pure-Python loops do), so the pool's own speed-up bounds any engine's; the engine's
efficiency is its cases speed-up over the pool's.
"""

from __future__ import annotations

import os
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from orchestrator.app.sweep import fmu_blob, identified_model, plan_task, run_case, run_sweep
from orchestrator.config.scenario import scenario_source
from orchestrator.config.sweep import Axis, SweepSpec, case_scenario, expand

ROUNDS = 3
"""Sweeps per worker count (medians reported): one 16-case sweep varies by 0.2x between runs here."""

SPEC = SweepSpec(name="bench", base="siso_paper",
                 grid=(Axis(("disturbances[0].size",), tuple((s,) for s in (-0.09, -0.06, -0.03, -0.01, 0.01, 0.03,
                                                                              0.06, 0.09))),
                       Axis(("disturbances[0].time",), ((0.7,), (2.6,)))))


def run() -> dict:
    cases = expand(SPEC)
    data, path = scenario_source(SPEC.base_path())
    scenario = case_scenario(data, path, cases[0])
    fmu, model = fmu_blob(scenario), identified_model(scenario)
    started = time.perf_counter()
    nominal = plan_task(fmu, scenario, model, "fast")
    plan_s = time.perf_counter() - started
    direct = [run_case(fmu, case_scenario(data, path, c), model, nominal, c, 1)["case_wall_s"] for c in cases[:4]]
    out = {"cases": len(cases), "plan_s": plan_s, "direct_case_s": float(np.mean(direct)), "rounds": ROUNDS}
    runs, pool = {1: [], 2: []}, {1: [], 2: []}
    for _ in range(ROUNDS):  # interleaved: both worker counts and both runners see the same machine
        for workers in (1, 2):
            pool[workers].append(_pool_cases_s(workers, (fmu, model, nominal, data, path), cases))
            with tempfile.TemporaryDirectory() as folder:
                outcome = run_sweep(SPEC, Path(folder) / "out", workers=workers)
            own = sum(r["case_wall_s"] for r in outcome.rows)
            cases_s = outcome.cases_done_s - outcome.plan_phase_s
            runs[workers].append({"wall_s": outcome.wall_s, "plan_phase_s": outcome.plan_phase_s,
                                  "cases_phase_s": cases_s, "failed": outcome.failed,
                                  "start_up_s": outcome.ready_s, "finish_s": outcome.wall_s - outcome.cases_done_s,
                                  "mean_case_s": own / len(outcome.rows),
                                  "engine_s_per_case": (cases_s * workers - own) / len(outcome.rows)})
    for workers, measured in runs.items():
        out[f"workers_{workers}"] = {"rounds": measured,
                                     **{key: float(np.median([m[key] for m in measured]))
                                        for key in ("wall_s", "cases_phase_s", "mean_case_s", "engine_s_per_case",
                                                    "start_up_s", "finish_s")}}
    out["speedup_2_over_1"] = out["workers_1"]["wall_s"] / out["workers_2"]["wall_s"]
    out["cases_speedup_2_over_1"] = out["workers_1"]["cases_phase_s"] / out["workers_2"]["cases_phase_s"]
    out["pool_cases_s"] = {str(w): float(np.median(t)) for w, t in pool.items()}
    out["pool_cases_speedup_2_over_1"] = out["pool_cases_s"]["1"] / out["pool_cases_s"]["2"]
    out["engine_efficiency"] = out["cases_speedup_2_over_1"] / out["pool_cases_speedup_2_over_1"]
    out["target_cases_speedup"] = 1.8
    out["met"] = bool(out["cases_speedup_2_over_1"] >= 0.95 * out["target_cases_speedup"])
    return out


_POOL_STATE: tuple = ()


def _pool_init(state) -> None:
    global _POOL_STATE
    _POOL_STATE = state


def _pool_case(case) -> float:
    fmu, model, nominal, data, path = _POOL_STATE
    return run_case(fmu, case_scenario(data, path, case), model, nominal, case, 1)["case_wall_s"]


def _pool_cases_s(processes: int, state: tuple, cases) -> float:
    """Wall time of the cases on a plain pool of `processes` fresh processes (one thread each, warmed)."""
    import multiprocessing

    from solvers.parallel import THREAD_VARIABLES

    os.environ.update({name: "1" for name in THREAD_VARIABLES})
    with ProcessPoolExecutor(processes, mp_context=multiprocessing.get_context("spawn"), initializer=_pool_init,
                             initargs=(state,)) as executor:
        list(executor.map(_pool_case, cases[:processes]))  # started and warm, as the engine's workers are
        started = time.perf_counter()
        list(executor.map(_pool_case, cases))
        return time.perf_counter() - started
