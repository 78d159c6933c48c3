"""Sweeps on Dask distributed: the same 16-case sweep on 1 and 2 local workers, and the engine's overhead.

The sweep: siso_paper, one cycle per case, the disturbance's size (8 values) by its time (2
values); every case plans nothing (the nominal plan is one task, shared) and runs both loops on
the FMU, re-planning where the deviation crosses the threshold.  Measured in one run: wall time
with 1 and 2 workers, in all and after the shared plan (the plan is one task: on 2 cores the
whole sweep cannot reach 2x; the target, about 1.8x, is for the cases), and the engine's time
per case beyond the case's own (worker time after the plan less the cases' own, over the cases)
against the same case run directly in this process.  Medians of three interleaved rounds.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from orchestrator.sweep import Axis, SweepSpec, _fmu_blob, _identified, case_scenario, expand, plan_task, run_case, run_sweep
from orchestrator.scenario import scenario_source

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
    fmu, model = _fmu_blob(scenario), _identified(scenario)
    started = time.perf_counter()
    nominal = plan_task(fmu, scenario, model, "fast")
    plan_s = time.perf_counter() - started
    direct = [run_case(fmu, case_scenario(data, path, c), model, nominal, c, 1)["case_wall_s"] for c in cases[:4]]
    out = {"cases": len(cases), "plan_s": plan_s, "direct_case_s": float(np.mean(direct)), "rounds": ROUNDS}
    runs = {1: [], 2: []}
    for _ in range(ROUNDS):  # interleaved: both worker counts see the same machine
        for workers in (1, 2):
            with tempfile.TemporaryDirectory() as folder:
                outcome = run_sweep(SPEC, Path(folder) / "out", workers=workers)
            own = sum(r["case_wall_s"] for r in outcome.rows)
            cases_s = outcome.wall_s - outcome.plan_phase_s
            runs[workers].append({"wall_s": outcome.wall_s, "plan_phase_s": outcome.plan_phase_s,
                                  "cases_phase_s": cases_s, "failed": outcome.failed,
                                  "mean_case_s": own / len(outcome.rows),
                                  "engine_s_per_case": (cases_s * workers - own) / len(outcome.rows)})
    for workers, measured in runs.items():
        out[f"workers_{workers}"] = {"rounds": measured,
                                     **{key: float(np.median([m[key] for m in measured]))
                                        for key in ("wall_s", "cases_phase_s", "mean_case_s", "engine_s_per_case")}}
    out["speedup_2_over_1"] = out["workers_1"]["wall_s"] / out["workers_2"]["wall_s"]
    out["cases_speedup_2_over_1"] = out["workers_1"]["cases_phase_s"] / out["workers_2"]["cases_phase_s"]
    out["target_cases_speedup"] = 1.8
    out["met"] = bool(out["cases_speedup_2_over_1"] >= 0.95 * out["target_cases_speedup"])
    return out
