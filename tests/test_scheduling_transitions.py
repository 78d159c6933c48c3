"""Transitions on the PWA model: reachable boxes, batched simulation, the heuristic, the move limits (eq. 26)."""

import dataclasses

import numpy as np
import pytest

from orchestrator.pipeline.identification import identify_plant
from orchestrator.pipeline.planning import milp_settings, scheduling_problem
from orchestrator.config.scenario import load_scenario
from plant_models import open_plant
from solvers.scheduling import (TransitionMILP, plan_transition, time_value,
                                TransitionGrid)
from solvers.scheduling.transitions import heuristic_transition, reachable_boxes, simulate
from scheduling_cases import two_product_problem


def test_refined_transition_ends_no_later_and_keeps_valid_bounds(mimo_paper_case):
    """On a coarse grid (0.02, 0.054, 0.143, 0.383 h steps), the second pass ends C -> A earlier."""
    scenario, model, problem = mimo_paper_case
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


def test_reachable_boxes_contain_simulated_trajectories(mimo_paper_case):
    _, model, problem = mimo_paper_case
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


def test_batched_simulation_equals_one_trajectory_at_a_time(mimo_paper_case):
    _, model, problem = mimo_paper_case
    milp = TransitionMILP(problem, model, (0, 1), time_value=1.0, build=False)
    rng = np.random.default_rng(3)
    u = problem.u_min + rng.random((5, problem.grid.steps, 2)) * (problem.u_max - problem.u_min)
    batch = simulate(milp.discrete, problem.products[2].x_ss, u)
    for j in range(len(u)):
        single = problem.products[2].x_ss.copy()
        for k, disc in enumerate(milp.discrete):
            single = disc.step(single, u[j, k])
            np.testing.assert_allclose(batch[j, k + 1], single, rtol=1e-12, atol=1e-12)


def test_heuristic_transition_enters_the_band_first_time_at_its_end(mimo_paper_case):
    _, model, problem = mimo_paper_case
    milp = TransitionMILP(problem, model, (2, 0), time_value=1.0, build=False)
    x, u, end = heuristic_transition(problem, milp.discrete, 2, 0)
    np.testing.assert_allclose(simulate(milp.discrete, problem.products[2].x_ss, u), x)
    band = np.abs(x - problem.products[0].x_ss) <= problem.quality_margin
    assert band[end].all() and not band[end - 1].all()
    assert np.all(np.abs(np.diff(np.vstack([problem.products[2].u_ss, u]), axis=0)) <= problem.du_max * 1.000001
                  * np.concatenate([[1.0], problem.grid.step_lengths[1:]])[:, None] / problem.grid.sample_time + 1e-9)


def test_planned_transitions_follow_the_pwa_model(mimo_paper_case, mimo_paper_transitions):
    _, model, problem = mimo_paper_case
    milp = TransitionMILP(problem, model, (0, 1), time_value=1.0)
    for (a, b), result in mimo_paper_transitions.items():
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


def test_move_limits_follow_eq_26_on_the_grid():
    from solvers.scheduling.transitions import move_limits

    problem = dataclasses.replace(two_product_problem(), grid=TransitionGrid(0.1, 5, 2.0), du_max=np.array([3.0]))
    h = problem.grid.step_lengths
    expected = [3.0 * h[0] / 0.1] + [3.0 * (h[k - 1] + h[k]) / (2 * 0.1) for k in range(1, 5)]
    np.testing.assert_allclose(move_limits(problem)[:, 0], expected, rtol=1e-12)
    assert h[-1] > 1.5 * h[0]  # a growing grid: the average differs from either step


