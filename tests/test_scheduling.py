"""The integrated problem (43): data checks, the transition grid, reachability, the decomposition
against the full MILP (two encodings), Dinkelbach, infeasibility diagnosis and time limits."""

import dataclasses
import re

import numpy as np
import pytest

from orchestrator.pipeline.identification import identify_plant
from orchestrator.pipeline.planning import milp_settings, replay_plan, scheduling_problem
from orchestrator.config.scenario import load_scenario
from plant_models import open_plant
from solvers.errors import SolverFailure, SolverInputError
from solvers.scheduling import (IntegratedMILP, MILPSettings, ProductData, TransitionMILP, plan_transition, time_value,
                                SchedulingProblem, SequencingMILP,
                                TransitionGrid, cycle_economics, plan_transitions, solve_schedule)
from solvers.scheduling.transitions import heuristic_transition, reachable_boxes, simulate


@pytest.fixture(scope="module")
def mimo():
    scenario = load_scenario("mimo_paper")
    with open_plant(scenario.plant) as plant:
        model = identify_plant(scenario, plant).model
    problem = scheduling_problem(scenario, model)
    return scenario, model, problem


@pytest.fixture(scope="module")
def mimo_transitions(mimo):
    scenario, model, problem = mimo
    return plan_transitions(problem, model, milp_settings(scenario))


@pytest.fixture(scope="module")
def mimo_schedule(mimo):
    scenario, model, problem = mimo
    return solve_schedule(problem, model, milp_settings(scenario))


def _full_from_plan(problem, model, plan, settings):
    """The full MILP (43) and a start vector holding the decomposition's plan."""
    names = problem.product_names
    order = [names.index(n) for n in plan.sequence]
    production = np.zeros((len(names), problem.n_slots))
    for s, slot in enumerate(plan.slots):
        production[order[s], s] = slot.production_time
    full = IntegratedMILP(problem, model, settings)
    start = full.start_vector([(order[s], slot.x, slot.u, slot.end_index) for s, slot in enumerate(plan.slots)],
                              production)
    return full, start


# ---------------------------------------------------------------------- data


def test_grid_spans_max_time_geometrically():
    grid = TransitionGrid(0.02, 40, 40.0)
    h = grid.step_lengths
    assert h[0] == pytest.approx(0.02)
    assert np.allclose(h[1:] / h[:-1], grid.ratio)
    assert grid.times[-1] == pytest.approx(40.0, rel=1e-9)
    uniform = TransitionGrid(0.02, 20, 0.4)
    assert uniform.ratio == 1.0 and np.allclose(uniform.step_lengths, 0.02)


def test_grid_split_keeps_the_points_and_adds_parts():
    grid = TransitionGrid(0.02, 10, 4.0)
    fine = grid.split(6, 4, last=8)
    assert fine.steps == 8 - 1 + 4 and fine.sample_time == 0.02
    assert np.allclose(fine.times[:7], grid.times[:7]) and fine.times[-1] == pytest.approx(grid.times[8])
    assert np.allclose(np.diff(fine.times[6:11]), grid.step_lengths[6] / 4)
    with pytest.raises(SolverInputError, match="lengths"):
        TransitionGrid(0.02, 2, 1.0, (0.5, 0.4))


def test_refined_transition_ends_no_later_and_keeps_valid_bounds(mimo):
    """On a coarse grid (0.02, 0.054, 0.143, 0.383 h steps), the second pass ends C -> A earlier."""
    scenario, model, problem = mimo
    coarse = dataclasses.replace(problem, grid=TransitionGrid(0.02, 4, 0.6))
    mu = time_value(coarse)
    results = {}
    for refine in (False, True):
        settings = dataclasses.replace(milp_settings(scenario), refine_transition_ends=refine,
                                       transition_time_limit=5.0)
        results[refine] = plan_transition(coarse, model, settings, 2, 0)
    plain, refined = results[False], results[True]
    assert refined.transition_time <= plain.transition_time + 1e-9
    for r in (plain, refined):
        objective = mu * r.transition_time + r.input_cost
        assert r.objective_bound <= objective + 1e-6 and r.time_bound <= r.transition_time + 1e-9
        assert r.grid_times[-1] == pytest.approx(r.transition_time) and len(r.grid_times) == r.end_index + 1
        band = np.abs(r.x - problem.products[0].x_ss) <= problem.quality_margin * (1 + 1e-6)
        assert band[r.end_index].all() and not band[r.end_index - 1].all()
    assert plain.transition_time == pytest.approx(coarse.grid.times[2])
    assert refined.transition_time < plain.transition_time - 0.02  # between grid points 0.02 and 0.074 h


def _change(problem, **fields):
    return dataclasses.replace(problem, **fields)


@pytest.mark.hostile
def test_bad_data_names_the_field(mimo):
    _, _, problem = mimo
    first = problem.products[0]
    cases = [
        (dict(products=(dataclasses.replace(first, price=-1.0),) + problem.products[1:]), "products.A.price"),
        (dict(products=(dataclasses.replace(first, demand_rate=-5.0),) + problem.products[1:]),
         "products.A.demand_rate"),
        (dict(n_slots=2), "slots"),
        (dict(first_product="Z"), "first_product"),
        (dict(quality_margin=np.array([0.0, 1.0])), "quality_margin"),
        (dict(cycle_time=None, cycle_time_bounds=None), "cycle_time_bounds: needed"),
        (dict(cycle_time=None, cycle_time_bounds=(5.0, 5.0)), "cycle_time_bounds: expected 0 < min < max"),
        (dict(cycle_time=-1.0), "cycle_time"),
    ]
    for fields, text in cases:
        with pytest.raises(SolverInputError, match=text):
            _change(problem, **fields)


@pytest.mark.hostile
def test_bad_settings():
    for fields, text in ((dict(encoding="sos"), "encoding"), (dict(time_limit=0), "time_limit"),
                         (dict(mip_gap=1.5), "mip_gap"), (dict(workers=-1), "workers")):
        with pytest.raises(SolverInputError, match=text):
            MILPSettings(**fields).check()


def test_a_large_model_gets_big_m_and_two_processes_unless_the_settings_say_otherwise():
    """"auto" and 0 workers: the hull and one process while the hull's dynamics coefficients per step are at most
    LARGE_HULL_SIZE (the paper's cases: SISO 40 pieces x 1 x 2, MIMO 8 x 2 x 4; the four-state test plants), big-M
    and two processes above; given values are kept."""
    import os
    from types import SimpleNamespace

    from solvers.scheduling.problem import LARGE_HULL_SIZE

    def model(pieces, states, inputs):
        return SimpleNamespace(n_pieces=pieces, n_outputs=states, n_inputs=states + inputs)

    for small in (model(40, 1, 1), model(8, 2, 2), model(10, 4, 2), model(15, 4, 1)):
        assert (MILPSettings().for_model(small).encoding, MILPSettings().for_model(small).workers) == ("hull", 1)
    large = MILPSettings().for_model(model(36, 6, 2))
    assert (large.encoding, large.workers) == ("bigm", min(2, os.cpu_count() or 1)) and 36 * 6 * 8 > LARGE_HULL_SIZE
    given = MILPSettings(encoding="hull", workers=1).for_model(model(100, 6, 3))
    assert (given.encoding, given.workers) == ("hull", 1)


# ---------------------------------------------------------------------- transitions


def test_reachable_boxes_contain_simulated_trajectories(mimo):
    _, model, problem = mimo
    milp = TransitionMILP(problem, model, (0, 1), time_value=1.0)
    start = problem.products[2]
    L, U, uL, uU = reachable_boxes(problem, milp.discrete, milp.piece_lo, milp.piece_hi, start.x_ss, start.u_ss)
    rng = np.random.default_rng(0)
    for _ in range(20):
        u = np.empty((problem.grid.steps, 2))
        current = start.u_ss.copy()
        for k in range(len(u)):
            move = rng.uniform(-1, 1, 2) * problem.du_max
            current = np.clip(current + move, np.maximum(problem.u_min, uL[k]), np.minimum(problem.u_max, uU[k]))
            u[k] = current
        x = simulate(milp.discrete, start.x_ss, u)
        inside = np.all((x >= problem.x_min) & (x <= problem.x_max), axis=1)
        n = len(x) if inside.all() else int(np.argmin(inside))  # the boxes hold the trajectory within the bounds
        assert n > 1
        assert np.all(x[:n] >= L[:n] - 1e-9) and np.all(x[:n] <= U[:n] + 1e-9)


def test_batched_simulation_equals_one_trajectory_at_a_time(mimo):
    _, model, problem = mimo
    milp = TransitionMILP(problem, model, (0, 1), time_value=1.0, build=False)
    rng = np.random.default_rng(3)
    u = problem.u_min + rng.random((5, problem.grid.steps, 2)) * (problem.u_max - problem.u_min)
    batch = simulate(milp.discrete, problem.products[2].x_ss, u)
    for j in range(len(u)):
        single = problem.products[2].x_ss.copy()
        for k, disc in enumerate(milp.discrete):
            single = disc.step(single, u[j, k])
            np.testing.assert_allclose(batch[j, k + 1], single, rtol=1e-12, atol=1e-12)


def test_heuristic_transition_enters_the_band_first_time_at_its_end(mimo):
    _, model, problem = mimo
    milp = TransitionMILP(problem, model, (2, 0), time_value=1.0, build=False)
    x, u, end = heuristic_transition(problem, milp.discrete, 2, 0)
    np.testing.assert_allclose(simulate(milp.discrete, problem.products[2].x_ss, u), x)
    band = np.abs(x - problem.products[0].x_ss) <= problem.quality_margin
    assert band[end].all() and not band[end - 1].all()
    assert np.all(np.abs(np.diff(np.vstack([problem.products[2].u_ss, u]), axis=0)) <= problem.du_max * 1.000001
                  * np.concatenate([[1.0], problem.grid.step_lengths[1:]])[:, None] / problem.grid.sample_time + 1e-9)


def test_linear_model_rows_in_bulk_equal_rows_one_by_one():
    from solvers.scheduling.linear import INF, LinearModel

    rng = np.random.default_rng(5)
    cols, vals = rng.integers(0, 6, size=(4, 3)), rng.normal(size=(4, 3))
    lo, hi = np.array([0.0, -INF, 1.0, -2.0]), np.array([INF, 0.0, 1.0, 3.0])
    one, bulk = LinearModel(), LinearModel()
    for model in (one, bulk):
        model.variables(6)
    for r in range(4):
        one.row(cols[r], vals[r], lo[r], hi[r], "g")
    bulk.rows(cols, vals, lo, hi, "g")
    assert (one.matrix() != bulk.matrix()).nnz == 0
    assert (one.row_lo, one.row_hi, one.row_group) == (bulk.row_lo, bulk.row_hi, bulk.row_group)


def test_transitions_planned_in_two_processes_equal_one_process(mimo, mimo_transitions):
    scenario, model, problem = mimo
    parallel = plan_transitions(problem, model, dataclasses.replace(milp_settings(scenario), workers=2))
    assert list(parallel) == list(mimo_transitions)
    for pair, result in parallel.items():
        serial = mimo_transitions[pair]
        assert result.status == serial.status and result.end_index == serial.end_index
        assert result.transition_time == pytest.approx(serial.transition_time, rel=1e-9)
        assert result.input_cost == pytest.approx(serial.input_cost, rel=1e-6)


def test_highs_thread_pool_conflict_is_reported_not_swallowed(tmp_path):
    """HiGHS keeps one thread pool per process: a second solve with other threads fails with a message."""
    script = tmp_path / "threads.py"
    script.write_text(
        "import dataclasses\n"
        "from orchestrator.pipeline.identification import identify_plant\n"
        "from orchestrator.pipeline.planning import milp_settings, plan_cycle\n"
        "from orchestrator.config.scenario import load_scenario\n"
        "from plant_models import open_plant\n"
        "from solvers.errors import SolverFailure\n"
        "scenario = load_scenario('mimo_paper')\n"
        "with open_plant(scenario.plant) as plant:\n"
        "    model = identify_plant(scenario, plant).model\n"
        "plan_cycle(scenario, model, settings=dataclasses.replace(milp_settings(scenario), threads=2))\n"
        "try:\n"
        "    plan_cycle(scenario, model, settings=dataclasses.replace(milp_settings(scenario), threads=1))\n"
        "except SolverFailure as error:\n"
        "    print('FAILED:', error)\n")
    import subprocess
    import sys
    result = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert "FAILED: HiGHS refused to run" in result.stdout and "threads" in result.stdout


def test_planned_transitions_follow_the_pwa_model(mimo, mimo_transitions):
    _, model, problem = mimo
    milp = TransitionMILP(problem, model, (0, 1), time_value=1.0)
    for (a, b), result in mimo_transitions.items():
        assert result.x is not None, (a, b, result.status)
        # the MILP's states are the PWA model's response to its inputs (independent simulation)
        replayed = simulate(milp.discrete, problem.products[a].x_ss, result.u)
        assert np.allclose(replayed[: result.end_index + 1], result.x[: result.end_index + 1], atol=1e-5, rtol=1e-6)
        target, margin = problem.products[b].x_ss, problem.quality_margin
        assert np.all(np.abs(result.x[result.end_index] - target) <= margin + 1e-6)
        assert np.any(np.abs(result.x[result.end_index - 1] - target) >= margin - 1e-6)
        assert result.time_bound <= result.transition_time + 1e-9
        moves = np.abs(np.diff(np.vstack([problem.products[a].u_ss, result.u]), axis=0))
        assert np.all(moves <= problem.du_max * 1.0 + 1e-6)
        heuristic = heuristic_transition(problem, milp.discrete, a, b)
        if heuristic is not None:  # the MILP is never worse in time than the simulated first guess
            assert result.transition_time <= problem.grid.times[heuristic[2]] + 1e-9


# ---------------------------------------------------------------------- the cycle


def test_mimo_schedule_is_consistent(mimo, mimo_schedule):
    _, _, problem = mimo
    schedule = mimo_schedule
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


def test_full_milp_agrees_with_the_decomposition(mimo, mimo_schedule):
    """The full problem (43) in both encodings, started from the decomposition's plan, lies
    between the plan's profit and the decomposition's certified bound.

    The decomposition's production times here are on the control grid (integer steps), the full
    MILP's continuous, so the full problem may exceed the plan by the value of one step of
    production (the bound is for the grid-aligned problem); its incumbent is checked against the
    bound of the continuous decomposition in `test_decomposition_bound_holds_on_random_instances`.
    """
    _, model, problem = mimo
    profits = {}
    for encoding in ("hull", "bigm"):
        full, start = _full_from_plan(problem, model, mimo_schedule,
                                      MILPSettings(encoding=encoding, time_limit=30, mip_gap=0.01))
        result = full.level.optimize(full.profit_cost, start=start)
        assert result.values is not None
        profits[encoding] = result.objective / problem.cycle_time
        schedule = full._schedule(result)
        assert schedule.profit == pytest.approx(profits[encoding], rel=1e-3)
    step_value = time_value(problem) * problem.production_step * problem.n_slots / problem.cycle_time
    for profit in profits.values():
        assert mimo_schedule.profit - 1e-6 <= profit <= mimo_schedule.solver.profit_bound + step_value
    assert full.level.size()["constraints"] > 0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_decomposition_bound_holds_on_random_instances(mimo, seed):
    """Random demands and prices (x0.7-1.3), continuous production: the full MILP, solved to 0.01 %
    from the decomposition's plan, never exceeds the decomposition's certified bound, and its own
    dual bound is never below the decomposition's plan."""
    _, model, problem = mimo
    rng = np.random.default_rng(seed)
    products = tuple(dataclasses.replace(q, demand_rate=q.demand_rate * rng.uniform(0.7, 1.3),
                                         price=q.price * rng.uniform(0.7, 1.3)) for q in problem.products)
    instance = dataclasses.replace(problem, products=products, production_step=None)
    settings = MILPSettings(time_limit=30, mip_gap=1e-4)
    plan = solve_schedule(instance, model, settings)
    full, start = _full_from_plan(instance, model, plan, settings)
    result = full.level.optimize(full.profit_cost, start=start)
    T = instance.cycle_time
    incumbent, dual = result.objective / T, result.bound / T
    assert plan.profit - 1e-6 <= incumbent <= plan.solver.profit_bound * (1 + 1e-9)
    assert dual >= plan.profit * (1 - 1e-9)


@pytest.fixture(scope="module")
def free_cycle(mimo, mimo_transitions):
    """The MIMO case with the paper's inventory costs and T_c free in [2, 8] h (continuous production):
    inventory grows with T_c and the transitions' cost shrinks with it, so the optimum is interior."""
    _, _, problem = mimo
    free = dataclasses.replace(problem, cycle_time=None, cycle_time_bounds=(2.0, 8.0), production_step=None)
    settings = MILPSettings(mip_gap=0.0, inventory_segments=32)
    return free, settings, SequencingMILP(free, mimo_transitions, settings).solve()


def _fixed_profit(free, transitions, settings, T):
    return SequencingMILP(dataclasses.replace(free, cycle_time=float(T)), transitions, settings).solve().profit


def test_free_cycle_time_is_the_best_of_a_fine_sweep_and_interior(free_cycle, mimo_transitions):
    """The free optimum against a sweep of fixed cycle times (0.5 h, then 0.05 h around the best): no fixed
    T_c does better beyond the PWL's resolution of the inventory term, and the optimum lies strictly inside
    the bounds, so the first iteration (lambda = 0: the longest cycle) is not the answer."""
    free, settings, best = free_cycle
    coarse = {T: _fixed_profit(free, mimo_transitions, settings, T) for T in np.arange(2.0, 8.01, 0.5)}
    top = max(coarse, key=coarse.get)
    fine = {T: _fixed_profit(free, mimo_transitions, settings, T) for T in np.arange(top - 0.45, top + 0.451, 0.05)
            if 2.0 <= T <= 8.0}
    swept = max({**coarse, **fine}.values())
    # the inventory's squares are secants: per cycle at most c G / 8 (w_v^2 + w_T^2) / 4 from exact
    T_max, n = 8.0, settings.inventory_segments
    resolution = sum(q.inventory_cost * q.production_rate / 8 for q in free.products) * (
        (2 * T_max / (2 * n)) ** 2 + (T_max / (4 * n)) ** 2) / 4 / best.cycle_time
    assert swept - resolution <= best.profit
    assert best.profit >= max(coarse.values())
    assert 2.0 + 0.1 < best.cycle_time < 8.0 - 0.1
    assert best.profit > coarse[2.0] and best.profit > coarse[8.0]


def test_dinkelbach_ratios_rise_to_the_optimum_and_stop_by_the_rule(free_cycle, mimo_transitions):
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
    sequencing = SequencingMILP(free, mimo_transitions, settings)
    with pytest.raises(SolverFailure, match="Dinkelbach: not converged in 2 iterations") as failure:
        sequencing.level.dinkelbach(sequencing.profit_cost, max_iterations=2)
    assert failure.value.status == "not converged"


def test_infeasible_demand_names_the_groups(mimo, mimo_transitions):
    _, _, problem = mimo
    greedy = (dataclasses.replace(problem.products[0], demand_rate=5000.0),) + problem.products[1:]
    with pytest.raises(SolverFailure, match="production and demand") as failure:
        SequencingMILP(dataclasses.replace(problem, products=greedy), mimo_transitions).solve()
    rate = problem.products[0].production_rate  # the product, and the hours its demand needs, are named
    hours = 5000.0 * problem.cycle_time / rate
    message = str(failure.value)
    assert "the demands need" in message and f"{problem.products[0].name} {hours:.3g} h" in message


def test_time_limit_returns_the_best_schedule_marked(mimo, mimo_schedule):
    """Stopped at 0.05 s with a gap of 0 asked for, HiGHS still hands back its incumbent (here at
    least the plan it started from), with the status and the open gap."""
    _, model, problem = mimo
    full, start = _full_from_plan(problem, model, mimo_schedule, MILPSettings(time_limit=0.05, mip_gap=0.0))
    result = full.level.optimize(full.profit_cost, start=start)
    assert result.status == "Time limit reached" and result.gap > 0
    schedule = full._schedule(result)
    assert schedule.solver.time_limited and schedule.solver.status == "Time limit reached"
    assert schedule.profit >= mimo_schedule.profit * (1 - 1e-6)


def test_references_cover_the_cycle(mimo, mimo_schedule):
    _, _, problem = mimo
    h = 0.02
    refs = mimo_schedule.references(h)
    assert len(refs.time) == round(problem.cycle_time / h)
    assert not refs.producing[0]
    for s, slot in enumerate(mimo_schedule.slots):
        j = int(round((slot.start + slot.transition_time + 0.5 * slot.production_time) / h))
        assert refs.slot[j] == s and refs.producing[j]
        assert np.allclose(refs.x_ref[j], mimo_schedule.x_ss[slot.product])
    assert np.all(refs.u_ref >= problem.u_min - 1e-9) and np.all(refs.u_ref <= problem.u_max + 1e-9)
    data = mimo_schedule.to_dict(h)
    assert len(data["references"]["x_ref"]) == len(refs.time)


def test_plan_replayed_on_the_fmu_ends_every_slot_in_band(mimo, mimo_schedule):
    scenario, _, problem = mimo
    with open_plant(scenario.plant) as plant:
        replay = replay_plan(mimo_schedule, plant, scenario.control.sample_time, problem)
    assert [r.product for r in replay] == mimo_schedule.sequence
    for r in replay:  # open loop: the transition ends may miss the band (PWA mismatch); production settles
        assert np.all(r.production_end_excess <= 1e-3)


def test_cycle_economics_matches_table_6_arithmetic():
    """With Table 6's own times the economics reproduce its revenue and inventory (docs/scheduling.md)."""
    scenario = load_scenario("mimo_paper")
    spec = scenario.plant
    data = tuple(ProductData(p.name, p.x, p.u, production_rate=scenario.products[p.name].production_rate,
                             demand_rate=scenario.products[p.name].demand_rate, price=scenario.products[p.name].price,
                             inventory_cost=scenario.products[p.name].inventory_cost) for p in spec.products)
    problem = SchedulingProblem(products=data, n_slots=3, state_names=tuple(spec.state_names),
                                input_names=tuple(spec.input_names), x_min=spec.x_min, x_max=spec.x_max,
                                u_min=spec.u_min,
                                u_max=spec.u_max, du_max=spec.du_max, quality_margin=np.array([0.05, 2.0]),
                                grid=TransitionGrid(0.02, 1, 0.02), cycle_time=10.0)
    from solvers.scheduling import SlotPlan
    plans = [SlotPlan(name, 0.0, 0.0, theta, 0.0, np.array([0.0, 0.02]), np.zeros((2, 2)), np.zeros((1, 2)), 0)
             for name, theta in (("C", 1.15), ("A", 0.60), ("B", 7.93))]
    econ = cycle_economics(problem, plans, 10.0)
    assert econ.revenue == pytest.approx(29211.73, rel=2e-3)
    assert econ.inventory == pytest.approx(3513.85, rel=2e-3)


def test_start_vector_resamples_a_plan_on_another_grid(mimo):
    scenario, model, problem = mimo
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


def test_the_certified_bound_covers_the_transitions_at_their_bounds(mimo, mimo_transitions):
    """Every transition replaced by its lower bounds (theta = tau, cost = its objective bound less mu tau) is a
    plan the relaxation admits: the certified bound is at least that plan's profit (a second route to it)."""
    scenario, _, problem = mimo
    settings = milp_settings(scenario)
    mu = time_value(problem)
    at_bounds = {pair: dataclasses.replace(t, transition_time=t.time_bound,
                                           input_cost=max(0.0, t.objective_bound - mu * t.time_bound))
                 for pair, t in mimo_transitions.items()}
    optimistic = SequencingMILP(problem, at_bounds, MILPSettings(mip_gap=1e-6)).solve().profit
    schedule = SequencingMILP(problem, mimo_transitions, settings).solve()
    bound = SequencingMILP(problem, mimo_transitions, settings, relaxation=True).profit_bound()
    assert optimistic > schedule.profit  # the bounds are looser than the plans here
    assert bound >= optimistic * (1 - 1e-6)


def test_siso_transitions_keep_the_move_bound_of_the_geometric_grid():
    """Eq. 26 on the grid: |u_k - u_k-1| <= du_max (h_k-1 + h_k) / (2 h_0), and |u_0 - u_ss,p| <= du_max."""
    scenario = load_scenario("siso_paper")
    with open_plant(scenario.plant) as plant:
        model = identify_plant(scenario, plant).model
    problem = scheduling_problem(scenario, model)
    settings = milp_settings(scenario)
    names = problem.product_names
    h = problem.grid.step_lengths
    allowed = np.concatenate([[h[0]], 0.5 * (h[:-1] + h[1:])]) / problem.grid.sample_time * problem.du_max[0]
    for a, b in (("B", "E"), ("A", "E"), ("E", "A")):
        result = plan_transition(problem, model, settings, names.index(a), names.index(b))
        u = np.concatenate([[problem.products[names.index(a)].u_ss[0]], result.u[: result.end_index, 0]])
        assert np.all(np.abs(np.diff(u)) <= allowed[: result.end_index] * (1 + 1e-6) + 1e-6), (a, b)
        assert np.max(np.abs(np.diff(u)) / allowed[: result.end_index]) > 0.99, (a, b)  # the bound is reached


def _two_product_problem():
    products = (ProductData("P", np.array([0.0]), np.array([1.0]), production_rate=10.0, demand_rate=1.0, price=5.0),
                ProductData("R", np.array([1.0]), np.array([1.0]), production_rate=10.0, demand_rate=1.0, price=8.0))
    return SchedulingProblem(products=products, n_slots=2, state_names=("x",), input_names=("u",),
                             x_min=np.array([-1.0]), x_max=np.array([2.0]), u_min=np.array([0.0]),
                             u_max=np.array([2.0]), du_max=np.array([np.inf]), quality_margin=np.array([0.1]),
                             grid=TransitionGrid(0.1, 10, 1.0), cycle_time=10.0)


def test_the_relaxation_uses_the_lower_bounds_not_the_plans():
    """Two products, each transition planned at 1 h with a proven lower bound of 0.5 h: the certified bound is
    the profit with 0.5 h transitions (written out), not the plan's."""
    from solvers.scheduling.transitions import TransitionResult

    problem = _two_product_problem()
    mu = time_value(problem)  # 80 $ per hour of production (R: 8 x 10)
    table = {(a, b): TransitionResult(a, b, "Optimal", np.zeros((11, 1)), np.zeros((10, 1)), 10, 1.0, 0.0, 0.5,
                                      mu * 0.5, 0.0, np.linspace(0.0, 1.0, 11)) for a, b in ((0, 1), (1, 0))}
    plan = SequencingMILP(problem, table, MILPSettings(mip_gap=0.0)).solve()
    bound = SequencingMILP(problem, table, MILPSettings(mip_gap=0.0), relaxation=True).profit_bound()
    # P needs 1 h for its demand (10 units), R takes the rest: 10 - 2 theta - 1 hours
    assert plan.profit == pytest.approx((5 * 10 * 1 + 8 * 10 * (10 - 2 * 1.0 - 1)) / 10)
    assert bound == pytest.approx((5 * 10 * 1 + 8 * 10 * (10 - 2 * 0.5 - 1)) / 10)


def test_move_limits_follow_eq_26_on_the_grid():
    from solvers.scheduling.transitions import move_limits

    problem = dataclasses.replace(_two_product_problem(), grid=TransitionGrid(0.1, 5, 2.0), du_max=np.array([3.0]))
    h = problem.grid.step_lengths
    expected = [3.0 * h[0] / 0.1] + [3.0 * (h[k - 1] + h[k]) / (2 * 0.1) for k in range(1, 5)]
    np.testing.assert_allclose(move_limits(problem)[:, 0], expected, rtol=1e-12)
    assert h[-1] > 1.5 * h[0]  # a growing grid: the average differs from either step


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
    full, start = _full_from_plan(instance, model, plan, MILPSettings(time_limit=10, mip_gap=1e-4))
    result = full.level.optimize(full.profit_cost, start=start)
    incumbent = result.objective / instance.cycle_time
    # HiGHS repairs the start within its feasibility tolerance (3e-5 of the profit here)
    assert plan.profit * (1 - 1e-4) <= incumbent <= plan.solver.profit_bound * (1 + 1e-9)


def test_an_unreachable_transition_says_which_state_stays_how_far_from_the_band(mimo):
    """On a grid of one 0.02 h step no transition of the MIMO plant (35 s to hours) reaches its band: the pair's status
    names the time the model's reachable sets need (a lower bound on the planned transition), the state and its
    distance, and the schedule's failure names every pair."""
    from solvers.scheduling import TransitionGrid
    from solvers.scheduling.decomposition import plan_transition

    _, model, problem = mimo
    short = dataclasses.replace(problem, grid=TransitionGrid(0.02, 1, 0.02))
    result = plan_transition(short, model, MILPSettings(), 0, 2)
    assert result.x is None and result.status.startswith("Unreachable: ")
    found = re.search(r"cannot end in C's band within max_transition_time 0.02 h \(the model's reachable states first "
                      r"meet it at ([0-9.]+) h; (C_b|T_l) stays [0-9.e+-]+ outside the band\)", result.status)
    assert found, result.status
    planned = plan_transition(problem, model, MILPSettings(), 0, 2)  # on the scenario's own grid
    assert float(found.group(1)) <= planned.transition_time + 1e-9  # a lower bound, as the message says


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


def test_a_replan_from_mid_transition_without_the_time_is_refused_with_the_order_and_its_hours(mimo):
    """From a state halfway between A and B, every demand still due and the hours left just short of their
    production plus the fastest order's transitions: refused, naming the order, every transition's hours and the
    total against the time left; with the time, planned."""
    import re

    from solvers.scheduling import replan

    scenario, model, problem = mimo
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
