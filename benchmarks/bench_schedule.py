"""The integrated problem (43) on both paper cases, and the full MILP against the decomposition.

For each case, in one run: the decomposition (transitions per pair + sequencing MILP, the
default; gap certified by the relaxed sequencing MILP) and, as the baseline, the full problem
(43) in both encodings with HiGHS, started from the decomposition's plan and given the same
wall time: its size, status, best profit and gap.  Targets (issues 4 and 13): SISO to a 1 %
gap in 30 s or less; MIMO in 3 s or less, the plant check included (its time reported apart:
every transition closed loop on the FMU, then the cycle replayed).  The accepted plan is run
for one undisturbed cycle on the FMU: its realized profit against the plan's (target: within
1 %, every product delivered to 99.5 %).  The paper: 334.6 s at 1.19 % (SISO), 14.1 s (MIMO).
"""

from __future__ import annotations

import time

import numpy as np

from orchestrator.pipeline import Pipeline
from orchestrator.pipeline.plant_check import plant_check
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
    start = full.start_vector([(order[s], slot.x, slot.u, slot.end_index, slot.grid_times)
                               for s, slot in enumerate(schedule.slots)], production)
    result = full.level.optimize(full.profit_cost, start=start)
    T = problem.cycle_time
    return {"encoding": encoding, "model_size": full.level.size(), "build_s": build, "solve_s": result.time,
            "status": result.status,
            "profit": None if result.objective is None else float(result.objective) / T,
            "bound": float(result.bound) / T, "gap": float(result.gap)}


def run() -> dict:
    out = {}
    for name in ("siso_paper", "mimo_paper"):
        pipeline = Pipeline(name)
        scenario, model, problem = pipeline.scenario, pipeline.model, pipeline.problem
        identification = pipeline.timings.identification
        with plant_check(scenario, model) as check:
            started = time.perf_counter()
            schedule = solve_schedule(problem, model, pipeline.milp_settings, realize=check)
            wall = time.perf_counter() - started
        gap = float(schedule.solver.mip_gap)
        target = TARGETS[name]
        entry = {
            "identification_s": identification,
            "plant_check": _check_figures(scenario, model, schedule, wall),
            "decomposition": {"wall_s": wall, "transitions_s": schedule.solver.transition_time,
                              "sequencing_s": schedule.solver.solve_time, "gap": gap,
                              "profit": float(schedule.profit), "profit_bound": float(schedule.solver.profit_bound),
                              "sequence": schedule.sequence,
                              "transition_times": [s.transition_time for s in schedule.slots],
                              "production_times": [s.production_time for s in schedule.slots],
                              "sequencing_model_size": schedule.solver.model_size},
            "targets": target,
            "met": {"wall": bool(wall <= target["wall_s"]), "gap": bool(gap <= target["gap"])},
            "full": [_full(problem, model, schedule, encoding, max(wall, 5.0)) for encoding in ("hull", "bigm")],
        }
        for full in entry["full"]:
            full["gap_ratio_vs_decomposition"] = full["gap"] / max(gap, 1e-12) if full["gap"] is not None else None
        out[name] = entry
    return out


def _check_figures(scenario, model, schedule, wall: float) -> dict:
    """What the plant check cost (time, profit) and what the plant then made of the accepted plan."""
    from studies.undisturbed import realized_cycle

    check = schedule.solver.plant_check
    realized = realized_cycle(scenario, model, schedule)
    cycle = realized.cycles[0]
    return {"check_s": check.check_time_s,
            "check_over_planning_without_it": check.check_time_s / (wall - check.check_time_s),
            "rounds": check.rounds, "confirmed": check.confirmed,
            "unchecked": {"profit": check.planned_profit, "gap": check.planned_gap, "sequence": check.planned_sequence},
            "accepted_over_unchecked_profit": schedule.profit / check.planned_profit,
            "realized_profit": cycle.profit, "realized_over_planned_profit": cycle.profit / schedule.profit,
            "worst_delivery": realized.worst_delivery,
            "met": {"realized_within_1pc": bool(abs(cycle.profit / schedule.profit - 1) <= 0.01),
                    "delivered_99_5pc": bool(realized.worst_delivery >= 0.995)}}


def run_minlp() -> dict:
    """The PWA MILP against the original MINLP (Bonmin on the FMU's f) in the same run.

    Cases: siso_paper, mimo_paper, and siso_fine (the SISO case planned on a finer PWA model
    with refined transition ends, compared with the same MINLP: both problems hold the same
    data, checked).  Targets: profits within 1 % of each other, the MILP 10 times
    faster or more (the paper: 2.3 times, 334.6 s against 785.7 s).  Every plan is also replayed
    open loop on the FMU (how far each transition ends from its band).
    """
    from orchestrator.pipeline.planning import plan_cycle, plan_cycle_original

    out, originals = {}, {}
    for name, original in (("siso_paper", "siso_paper"), ("mimo_paper", "mimo_paper"), ("siso_fine", "siso_paper")):
        pipeline = Pipeline(name)
        scenario, model = pipeline.scenario, pipeline.model
        entry = {"milp": _timed_plan(scenario, model, plan_cycle)}
        if original not in originals:
            originals[original] = _timed_plan(scenario, model, plan_cycle_original)
            originals[original]["problem"] = pipeline.problem
        minlp = originals[original]
        _check_same_data(pipeline.problem, minlp["problem"], name)
        entry["minlp"] = {k: v for k, v in minlp.items() if k != "problem"}
        entry["minlp_from"] = original
        milp = entry["milp"]
        entry["profit_difference"] = (minlp["profit"] - milp["profit"]) / abs(minlp["profit"])
        entry["minlp_over_milp_time"] = minlp["wall_s"] / milp["wall_s"]
        entry["met"] = {"profits_within_1pc": bool(abs(entry["profit_difference"]) <= 0.01),
                        "milp_10x_faster": bool(entry["minlp_over_milp_time"] >= 10.0)}
        out[name] = entry
    return out


def _timed_plan(scenario, model, solve) -> dict:
    from orchestrator.pipeline.planning import replay_plan

    started = time.perf_counter()
    schedule = solve(scenario, model)
    wall = time.perf_counter() - started
    pipeline = Pipeline(scenario, model=model)
    with pipeline.open_plant() as plant:
        replay = replay_plan(schedule, plant, scenario.control.sample_time, pipeline.problem)
    return {"wall_s": wall, "profit": float(schedule.profit), "sequence": schedule.sequence,
            "transition_times": [s.transition_time for s in schedule.slots],
            "production_times": [s.production_time for s in schedule.slots],
            "status": schedule.solver.status, "gap": schedule.solver.mip_gap,
            "model_size": schedule.solver.model_size,
            "replay_transition_end_excess": [r.transition_end_excess.tolist() for r in replay]}


def _check_same_data(a, b, name: str) -> None:
    same = (a.product_names == b.product_names and a.cycle_time == b.cycle_time
            and all(np.allclose(getattr(a, f), getattr(b, f)) for f in ("x_min", "x_max", "u_min", "u_max",
                                                                        "quality_margin")))
    if not same:
        raise AssertionError(f"{name}: its scheduling data differ from the MINLP's; the comparison would not be fair")
