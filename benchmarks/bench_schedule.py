"""The integrated problem (43) on both paper cases, and the full MILP against the decomposition.

For each case, in one run: the decomposition (transitions per pair + sequencing MILP, the
default; gap certified by the relaxed sequencing MILP) and, as the baseline, the full problem
(43) in both encodings with HiGHS, started from the decomposition's plan and given the same
wall time: its size, status, best profit and gap.  Targets (issue 4): SISO to a 1 % gap in
30 s or less; MIMO in 3 s or less.  The paper: 334.6 s at 1.19 % (SISO), 14.1 s (MIMO).
"""

from __future__ import annotations

import time

import numpy as np

from orchestrator import load_scenario
from orchestrator.identification import identify_plant
from orchestrator.planning import milp_settings, scheduling_problem
from plant_models import open_plant
from solvers.scheduling import IntegratedMILP, MILPSettings, solve_schedule

TARGETS = {"siso_paper": {"wall_s": 30.0, "gap": 0.01}, "mimo_paper": {"wall_s": 3.0, "gap": 0.01}}


def _full(problem, model, schedule, encoding: str, time_limit: float) -> dict:
    names = problem.product_names
    order = [names.index(n) for n in schedule.sequence]
    production = np.zeros((len(names), problem.n_slots))
    for s, slot in enumerate(schedule.slots):
        production[order[s], s] = slot.production_time
    started = time.perf_counter()
    full = IntegratedMILP(problem, model, MILPSettings(encoding=encoding, time_limit=time_limit))
    build = time.perf_counter() - started
    start = full.start_vector([(order[s], slot.x, slot.u, slot.end_index) for s, slot in enumerate(schedule.slots)],
                              production)
    result = full._run(full.profit_cost, start=start)
    T = problem.cycle_time
    return {"encoding": encoding, "model_size": full.size(), "build_s": build, "solve_s": result["time"],
            "status": result["status"], "profit": None if result["objective"] is None else float(result["objective"]) / T,
            "bound": float(result["bound"]) / T, "gap": float(result["gap"])}


def run() -> dict:
    out = {}
    for name in ("siso_paper", "mimo_paper"):
        scenario = load_scenario(name)
        started = time.perf_counter()
        with open_plant(scenario.plant) as plant:
            model = identify_plant(scenario, plant).model
        identification = time.perf_counter() - started
        problem = scheduling_problem(scenario, model)
        started = time.perf_counter()
        schedule = solve_schedule(problem, model, milp_settings(scenario))
        wall = time.perf_counter() - started
        gap = float(schedule.solver["mip_gap"])
        target = TARGETS[name]
        entry = {
            "identification_s": identification,
            "decomposition": {"wall_s": wall, "transitions_s": schedule.solver["transition_time"],
                              "sequencing_s": schedule.solver["solve_time"], "gap": gap,
                              "profit": float(schedule.profit), "profit_bound": float(schedule.solver["profit_bound"]),
                              "sequence": schedule.sequence,
                              "transition_times": [s.transition_time for s in schedule.slots],
                              "production_times": [s.production_time for s in schedule.slots],
                              "sequencing_model_size": schedule.solver["model_size"]},
            "targets": target,
            "met": {"wall": bool(wall <= target["wall_s"]), "gap": bool(gap <= target["gap"])},
            "full": [_full(problem, model, schedule, encoding, max(wall, 5.0)) for encoding in ("hull", "bigm")],
        }
        for full in entry["full"]:
            full["gap_ratio_vs_decomposition"] = full["gap"] / max(gap, 1e-12) if full["gap"] is not None else None
        out[name] = entry
    return out
