"""The cycle level: a free cycle time by Dinkelbach's iterations, infeasibility named, the time limit."""

import dataclasses

import numpy as np
import pytest

from solvers.errors import SolverFailure
from solvers.scheduling import (MILPSettings, SequencingMILP)
from scheduling_cases import full_from_plan


@pytest.fixture(scope="module")
def free_cycle(mimo_paper_case, mimo_paper_transitions):
    """The MIMO case with the paper's inventory costs and T_c free in [2, 8] h (continuous production):
    inventory grows with T_c and the transitions' cost shrinks with it, so the optimum is interior."""
    _, _, problem = mimo_paper_case
    free = dataclasses.replace(problem, cycle_time=None, cycle_time_bounds=(2.0, 8.0), production_step=None)
    settings = MILPSettings(mip_gap=0.0, inventory_segments=32)
    return free, settings, SequencingMILP(free, mimo_paper_transitions, settings).solve()


def _fixed_profit(free, transitions, settings, T):
    return SequencingMILP(dataclasses.replace(free, cycle_time=float(T)), transitions, settings).solve().profit


def test_free_cycle_time_is_the_best_of_a_fine_sweep_and_interior(free_cycle, mimo_paper_transitions):
    """The free optimum against a sweep of fixed cycle times (0.5 h, then 0.05 h around the best): no fixed
    T_c does better beyond the PWL's resolution of the inventory term, and the optimum lies strictly inside
    the bounds, so the first iteration (lambda = 0: the longest cycle) is not the answer."""
    free, settings, best = free_cycle
    coarse = {T: _fixed_profit(free, mimo_paper_transitions, settings, T) for T in np.arange(2.0, 8.01, 0.5)}
    top = max(coarse, key=coarse.get)
    fine = {T: _fixed_profit(free, mimo_paper_transitions, settings, T)
            for T in np.arange(top - 0.45, top + 0.451, 0.05) if 2.0 <= T <= 8.0}
    swept = max({**coarse, **fine}.values())
    # the inventory's squares are secants: per cycle at most c G / 8 (w_v^2 + w_T^2) / 4 from exact
    T_max, n = 8.0, settings.inventory_segments
    resolution = sum(q.inventory_cost * q.production_rate / 8 for q in free.products) * (
        (2 * T_max / (2 * n)) ** 2 + (T_max / (4 * n)) ** 2) / 4 / best.cycle_time
    assert swept - resolution <= best.profit
    assert best.profit >= max(coarse.values())
    assert 2.0 + 0.1 < best.cycle_time < 8.0 - 0.1
    assert best.profit > coarse[2.0] and best.profit > coarse[8.0]


def test_dinkelbach_ratios_rise_to_the_optimum_and_stop_by_the_rule(free_cycle, mimo_paper_transitions):
    """More than one iteration; lambda_k+1 is iteration k's N / T_c, strictly rising; the last iteration
    is the first with N - lambda T_c <= tol max(1, |N|); too few iterations fail with the status."""
    free, settings, best = free_cycle
    iterations = best.solver.dinkelbach
    assert len(iterations) > 1 and iterations[0]["lambda"] == 0.0
    rates = [it["profit_rate"] for it in iterations]
    assert all(later > earlier for earlier, later in zip(rates[:-2], rates[1:-1]))
    for it, following in zip(iterations, iterations[1:]):
        assert following["lambda"] == it["profit_rate"]
        assert (it["profit_rate"] - it["lambda"]) * it["cycle_time"] > 1e-6 * abs(it["profit_rate"] * it["cycle_time"])
    last = iterations[-1]
    scale = max(1.0, abs(last["profit_rate"]) * last["cycle_time"])
    assert (last["profit_rate"] - last["lambda"]) * last["cycle_time"] <= 1e-6 * scale
    sequencing = SequencingMILP(free, mimo_paper_transitions, settings)
    with pytest.raises(SolverFailure, match="Dinkelbach: not converged in 2 iterations") as failure:
        sequencing.level.dinkelbach(sequencing.profit_cost, max_iterations=2)
    assert failure.value.status == "not converged"


def test_infeasible_demand_names_the_groups(mimo_paper_case, mimo_paper_transitions):
    _, _, problem = mimo_paper_case
    greedy = (dataclasses.replace(problem.products[0], demand_rate=5000.0),) + problem.products[1:]
    with pytest.raises(SolverFailure, match="production and demand") as failure:
        SequencingMILP(dataclasses.replace(problem, products=greedy), mimo_paper_transitions).solve()
    rate = problem.products[0].production_rate  # the product, and the hours its demand needs, are named
    hours = 5000.0 * problem.cycle_time / rate
    message = str(failure.value)
    assert "the demands need" in message and f"{problem.products[0].name} {hours:.3g} h" in message


def test_time_limit_returns_the_best_schedule_marked(mimo_paper_case, mimo_paper_schedule):
    """Stopped at 0.05 s with a gap of 0 asked for, HiGHS still hands back its incumbent (here at
    least the plan it started from), with the status and the open gap."""
    _, model, problem = mimo_paper_case
    full, start = full_from_plan(problem, model, mimo_paper_schedule, MILPSettings(time_limit=0.05, mip_gap=0.0))
    result = full.level.optimize(full.profit_cost, start=start)
    assert result.status == "Time limit reached" and result.gap > 0
    schedule = full._schedule(result)
    assert schedule.solver.time_limited and schedule.solver.status == "Time limit reached"
    assert schedule.profit >= mimo_paper_schedule.profit * (1 - 1e-6)


