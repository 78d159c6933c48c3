"""The free cycle time against fixed ones: the profit per hour over T_c on the MIMO case.

The sequencing MILP on the model's planned transitions is solved for fixed cycle times over the free
scenario's bounds (the curve) and with T_c free (Dinkelbach's optimum, marked); the paper's 10 h is
marked too.  The table sets the paper's fixed cycle (``mimo_paper``) beside the free optimum
(``mimo_free_cycle``), each planned with the plant check and realized for one cycle on the FMU.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from solvers.errors import SolverFailure
from solvers.scheduling import SequencingMILP, plan_transitions

from orchestrator.pipeline import Pipeline
from orchestrator.pipeline.plant_check import plant_check
from viz.figures import plot_cycle_time_profit

from .tables import row
from .undisturbed import realized_cycle

__all__ = ["cycle_time_curve", "free_cycle_study"]

FREE_SCENARIO = "mimo_free_cycle"


def cycle_time_curve(problem, model, settings, cycle_times) -> dict:
    """The sequencing MILP's profit per hour at every fixed cycle time, and with T_c free, on the same transitions.

    Returns
    -------
    dict
        ``cycle_times`` and ``profit`` (the fixed-T_c curve; None where a T_c is infeasible),
        ``free`` (T_c, profit per hour and Dinkelbach's iterations of the free optimum).
    """
    transitions = plan_transitions(problem, model, settings)
    profits = []
    for T in cycle_times:
        fixed = dataclasses.replace(problem, cycle_time=float(T))
        try:
            profits.append(SequencingMILP(fixed, transitions, settings).solve().profit)
        except SolverFailure as failure:  # an infeasible T_c is a gap in the curve
            if failure.status != "Infeasible":
                raise
            profits.append(None)
    free = SequencingMILP(dataclasses.replace(problem, cycle_time=None), transitions, settings).solve()
    return {"cycle_times": [float(T) for T in cycle_times], "profit": profits,
            "free": {"cycle_time": free.cycle_time, "profit": free.profit, "dinkelbach": free.solver.dinkelbach}}


def free_cycle_study(out: Path, planned: dict, quick: bool, cache_dir: Path | None = None) -> dict:
    """The report's section: the curve (figure) and the paper's fixed cycle against the free optimum."""
    _, model, fixed_plan, _ = planned["mimo_paper"]
    pipeline = Pipeline(FREE_SCENARIO, model=model, cache_dir=cache_dir)
    scenario, problem = pipeline.scenario, pipeline.problem
    lo, hi = scenario.scheduling.cycle_time_bounds
    curve = cycle_time_curve(problem, model, pipeline.milp_settings,
                             np.arange(lo, hi + 1e-9, 2.0 if quick else 0.5))
    figure = "free_cycle_time.png"
    plot_cycle_time_profit(curve, out / figure, paper_cycle_time=fixed_plan.cycle_time)
    with plant_check(scenario, model, cache_dir=cache_dir) as check:
        free_plan = pipeline.plan(check=check)
    rows, numbers = [], {"curve": curve}
    for label, plan, case in (("paper's fixed 10 h", fixed_plan, "mimo_paper"),
                              ("free optimum", free_plan, FREE_SCENARIO)):
        realized = realized_cycle(Pipeline(case, model=model).scenario, model, plan, cache_dir)
        cycle = realized.cycles[0]
        rows.append(row(f"MIMO, {label}: cycle time (h), sequence", None,
                        f"{plan.cycle_time:.3g}, {'-'.join(plan.sequence)}",
                        f"{len(plan.solver.dinkelbach)} Dinkelbach iteration(s)" if plan.solver.dinkelbach
                        else "fixed"))
        rows.append(row(f"MIMO, {label}: profit planned / realized on the FMU ($/h)", None,
                        f"{plan.profit:.2f} / {cycle.profit:.2f}",
                        f"realized {(cycle.profit - plan.profit) / abs(plan.profit):+.2%}; least delivered on spec "
                        f"{realized.worst_delivery:.2%}"))
        numbers[case] = {"plan": plan.to_dict(), "realized": realized.to_dict()}
    return {"title": "Free cycle time: profit per hour against T_c (MIMO)", "rows": rows, "figures": [figure],
            "numbers": numbers}
