"""The decomposition: pairs in two processes, the schedule, its certified bound, the fastest order."""

import dataclasses
import re

import numpy as np
import pytest

from orchestrator.pipeline.planning import milp_settings
from solvers.errors import SolverFailure
from solvers.scheduling import (MILPSettings, time_value,
                                SequencingMILP,
                                plan_transitions, solve_schedule)
from scheduling_cases import full_from_plan, two_product_problem


# ---------------------------------------------------------------------- data


# ---------------------------------------------------------------------- transitions


def test_transitions_planned_in_two_processes_equal_one_process(mimo_paper_case, mimo_paper_transitions):
    scenario, model, problem = mimo_paper_case
    parallel = plan_transitions(problem, model, dataclasses.replace(milp_settings(scenario), workers=2))
    assert list(parallel) == list(mimo_paper_transitions)
    for pair, result in parallel.items():
        serial = mimo_paper_transitions[pair]
        assert result.status == serial.status and result.end_index == serial.end_index
        assert result.transition_time == pytest.approx(serial.transition_time, rel=1e-9)
        assert result.input_cost == pytest.approx(serial.input_cost, rel=1e-6)


# ---------------------------------------------------------------------- the cycle


def test_mimo_schedule_is_consistent(mimo_paper_case, mimo_paper_schedule):
    _, _, problem = mimo_paper_case
    schedule = mimo_paper_schedule
    assert sorted(schedule.sequence) == sorted(problem.product_names)
    assert schedule.slots[-1].end <= problem.cycle_time + 1e-6
    econ = schedule.economics
    for q in problem.products:
        assert econ.amounts[q.name] >= q.demand_rate * problem.cycle_time - 1e-6
    # independent arithmetic of the objective (eqs. 39-41 and Table 6's inventory)
    revenue = sum(q.price * econ.amounts[q.name] for q in problem.products) / problem.cycle_time
    assert econ.revenue == pytest.approx(revenue)
    assert econ.profit == pytest.approx(econ.revenue - sum(econ.costs.values()) - econ.inventory)
    assert schedule.solver.mip_gap <= 0.01
    assert schedule.profit <= schedule.solver.profit_bound + 1e-6


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_decomposition_bound_holds_on_random_instances(mimo_paper_case, seed):
    """Random demands and prices (x0.7-1.3), continuous production: the full MILP, solved to 0.01 %
    from the decomposition's plan, never exceeds the decomposition's certified bound, and its own
    dual bound is never below the decomposition's plan."""
    _, model, problem = mimo_paper_case
    rng = np.random.default_rng(seed)
    products = tuple(dataclasses.replace(q, demand_rate=q.demand_rate * rng.uniform(0.7, 1.3),
                                         price=q.price * rng.uniform(0.7, 1.3)) for q in problem.products)
    instance = dataclasses.replace(problem, products=products, production_step=None)
    settings = MILPSettings(time_limit=30, mip_gap=1e-4)
    plan = solve_schedule(instance, model, settings)
    full, start = full_from_plan(instance, model, plan, settings)
    result = full.level.optimize(full.profit_cost, start=start)
    T = instance.cycle_time
    incumbent, dual = result.objective / T, result.bound / T
    assert plan.profit - 1e-6 <= incumbent <= plan.solver.profit_bound * (1 + 1e-9)
    assert dual >= plan.profit * (1 - 1e-9)


def test_the_certified_bound_covers_the_transitions_at_their_bounds(mimo_paper_case, mimo_paper_transitions):
    """Every transition replaced by its lower bounds (theta = tau, cost = its objective bound less mu tau) is a
    plan the relaxation admits: the certified bound is at least that plan's profit (a second route to it)."""
    scenario, _, problem = mimo_paper_case
    settings = milp_settings(scenario)
    mu = time_value(problem)
    at_bounds = {pair: dataclasses.replace(t, transition_time=t.time_bound,
                                           input_cost=max(0.0, t.objective_bound - mu * t.time_bound))
                 for pair, t in mimo_paper_transitions.items()}
    optimistic = SequencingMILP(problem, at_bounds, MILPSettings(mip_gap=1e-6)).solve().profit
    schedule = SequencingMILP(problem, mimo_paper_transitions, settings).solve()
    bound = SequencingMILP(problem, mimo_paper_transitions, settings, relaxation=True).profit_bound()
    assert optimistic > schedule.profit  # the bounds are looser than the plans here
    assert bound >= optimistic * (1 - 1e-6)


def test_the_relaxation_uses_the_lower_bounds_not_the_plans():
    """Two products, each transition planned at 1 h with a proven lower bound of 0.5 h: the certified bound is
    the profit with 0.5 h transitions (written out), not the plan's."""
    from solvers.scheduling.transitions import TransitionResult

    problem = two_product_problem()
    mu = time_value(problem)  # 80 $ per hour of production (R: 8 x 10)
    table = {(a, b): TransitionResult(a, b, "Optimal", np.zeros((11, 1)), np.zeros((10, 1)), 10, 1.0, 0.0, 0.5,
                                      mu * 0.5, 0.0, np.linspace(0.0, 1.0, 11)) for a, b in ((0, 1), (1, 0))}
    plan = SequencingMILP(problem, table, MILPSettings(mip_gap=0.0)).solve()
    bound = SequencingMILP(problem, table, MILPSettings(mip_gap=0.0), relaxation=True).profit_bound()
    # P needs 1 h for its demand (10 units), R takes the rest: 10 - 2 theta - 1 hours
    assert plan.profit == pytest.approx((5 * 10 * 1 + 8 * 10 * (10 - 2 * 1.0 - 1)) / 10)
    assert bound == pytest.approx((5 * 10 * 1 + 8 * 10 * (10 - 2 * 0.5 - 1)) / 10)


def test_the_fastest_order_is_the_least_transition_time_over_every_order():
    """Four products, first and last fixed: the order fastest_order finds against every order enumerated here."""
    import itertools
    from types import SimpleNamespace

    from solvers.scheduling.decomposition import fastest_order

    rng = np.random.default_rng(3)
    names = ["start", "A", "B", "C"]
    times = rng.uniform(0.05, 1.0, (4, 4))
    table = {(a, b): SimpleNamespace(transition_time=0.0 if b == 0 else times[a, b], x=np.zeros(1))
             for a in range(4) for b in range(4) if a != b}
    problem = SimpleNamespace(product_names=names, first_product="start", last_product="B")
    hours, path = fastest_order(problem, table)
    orders = [(0, *rest, 0) for rest in itertools.permutations((1, 2, 3)) if rest[-1] == 2]
    cost = {order: sum(table[(a, b)].transition_time for a, b in zip(order, order[1:])) for order in orders}
    best = min(cost, key=cost.get)
    assert tuple(path) == best and hours == pytest.approx(cost[best])
    table[(1, 3)] = SimpleNamespace(transition_time=0.2, x=None)  # unplanned: no order through it
    _, path = fastest_order(problem, table)
    assert (1, 3) not in set(zip(path, path[1:]))


def test_a_replan_from_mid_transition_without_the_time_makes_what_the_time_allows(mimo_paper_case):
    """From a state halfway between A and B, every demand still due and the hours left just short of their
    production plus the fastest order's transitions: refused, naming the order, every transition's hours and the
    total against the time left; allowed a shortfall, planned short by just the hours missing (each missing unit at
    its shortfall price); with the time, planned in full."""

    from solvers.scheduling import replan

    scenario, model, problem = mimo_paper_case
    settings = milp_settings(scenario)
    a, b = problem.products[0], problem.products[1]
    x0, u0 = (a.x_ss + b.x_ss) / 2, (a.u_ss + b.u_ss) / 2
    remaining = {p.name: p.demand_rate * problem.cycle_time for p in problem.products}
    production = sum(p.demand_rate * problem.cycle_time / p.production_rate for p in problem.products)
    with pytest.raises(SolverFailure) as failure:
        replan(problem, model, x0, u0, remaining, production + 0.01, settings, last_product="C")
    message = str(failure.value)
    found = re.search(r"the fastest order, start -> (\w) -> (\w) -> C -> start, ([0-9.]+) h of transitions \((.*)\): "
                      r"([0-9.]+) h in the ([0-9.]+) h of the cycle", message)
    assert found, message
    hours, total, left = float(found[3]), float(found[5]), float(found[6])
    assert total == pytest.approx(production + hours, abs=1e-3) and left == pytest.approx(production + 0.01, abs=1e-3)
    assert total > left
    planned = replan(problem, model, x0, u0, remaining, production + hours + 0.2, settings, last_product="C")
    assert planned.sequence[-1] == "C"
    short = replan(problem, model, x0, u0, remaining, production + 0.01, settings, last_product="C",
                   allow_shortfall=True)
    rates = {p.name: p.production_rate for p in problem.products}
    missing = {n: remaining[n] - short.economics.amounts.get(n, 0.0) for n in remaining}
    hours_short = sum(m / rates[n] for n, m in missing.items())
    assert short.sequence[-1] == "C" and hours_short == pytest.approx(total - left, abs=0.02), missing
    assert short.economics.shortfall > 0
