"""The integrated MILP (43): against the decomposition, its start vector, its bound on the SISO case."""

import dataclasses

import numpy as np
import pytest

from orchestrator.pipeline.identification import identify_plant
from orchestrator.pipeline.planning import milp_settings, scheduling_problem
from orchestrator.config.scenario import load_scenario
from plant_models import open_plant
from solvers.scheduling import (MILPSettings, TransitionMILP, plan_transition, time_value,
                                TransitionGrid, solve_schedule)
from solvers.scheduling.transitions import simulate
from scheduling_cases import full_from_plan


def test_full_milp_agrees_with_the_decomposition(mimo_paper_case, mimo_paper_schedule):
    """The full problem (43) in both encodings, started from the decomposition's plan, lies
    between the plan's profit and the decomposition's certified bound.

    The decomposition's production times here are on the control grid (integer steps), the full
    MILP's continuous, so the full problem may exceed the plan by the value of one step of
    production (the bound is for the grid-aligned problem); its incumbent is checked against the
    bound of the continuous decomposition in `test_decomposition_bound_holds_on_random_instances`.
    """
    _, model, problem = mimo_paper_case
    profits = {}
    for encoding in ("hull", "bigm"):
        full, start = full_from_plan(problem, model, mimo_paper_schedule,
                                      MILPSettings(encoding=encoding, time_limit=30, mip_gap=0.01))
        result = full.level.optimize(full.profit_cost, start=start)
        assert result.values is not None
        profits[encoding] = result.objective / problem.cycle_time
        schedule = full._schedule(result)
        assert schedule.profit == pytest.approx(profits[encoding], rel=1e-3)
    step_value = time_value(problem) * problem.production_step * problem.n_slots / problem.cycle_time
    for profit in profits.values():
        assert mimo_paper_schedule.profit - 1e-6 <= profit <= mimo_paper_schedule.solver.profit_bound + step_value
    assert full.level.size()["constraints"] > 0


def test_start_vector_resamples_a_plan_on_another_grid(mimo_paper_case):
    scenario, model, problem = mimo_paper_case
    coarse = dataclasses.replace(problem, grid=TransitionGrid(0.02, 4, 0.6))
    settings = dataclasses.replace(milp_settings(scenario), refine_transition_ends=True, transition_time_limit=5.0)
    refined = plan_transition(coarse, model, settings, 2, 0)
    full = TransitionMILP(coarse, model, (2, 0), settings, time_value=time_value(coarse))
    x, u, end = full._on_this_grid(refined.x, refined.u, refined.end_index, refined.grid_times,
                                   problem.products[0])
    assert u.shape == (4, 2) and x.shape == (5, 2) and 1 <= end <= 4
    np.testing.assert_allclose(u[0], refined.u[0])  # held from the plan's step that covers t = 0
    np.testing.assert_allclose(x, simulate(full.discrete, refined.x[0], u))
    start = full.start_vector([(0, refined.x, refined.u, refined.end_index, refined.grid_times)])
    assert start.shape == (full.lm.n_cols,)


def test_decomposition_bound_holds_on_the_siso_case():
    """The SISO case with perturbed prices and demands, continuous production: the full MILP (25,000 columns),
    started from the decomposition's plan and stopped after 10 s, stays at or below the certified bound."""
    scenario = load_scenario("siso_paper")
    with open_plant(scenario.plant) as plant:
        model = identify_plant(scenario, plant).model
    problem = scheduling_problem(scenario, model)
    rng = np.random.default_rng(5)
    products = tuple(dataclasses.replace(q, demand_rate=q.demand_rate * rng.uniform(0.8, 1.2),
                                         price=q.price * rng.uniform(0.8, 1.2)) for q in problem.products)
    instance = dataclasses.replace(problem, products=products, production_step=None)
    plan = solve_schedule(instance, model, milp_settings(scenario))
    full, start = full_from_plan(instance, model, plan, MILPSettings(time_limit=10, mip_gap=1e-4))
    result = full.level.optimize(full.profit_cost, start=start)
    incumbent = result.objective / instance.cycle_time
    # HiGHS repairs the start within its feasibility tolerance (3e-5 of the profit here)
    assert plan.profit * (1 - 1e-4) <= incumbent <= plan.solver.profit_bound * (1 + 1e-9)


