"""The pair table's disk cache (solvers.scheduling.transition_cache): read back exactly, keyed by what plans it."""

import dataclasses

import numpy as np
import pytest

from orchestrator.pipeline import Pipeline
from solvers.pwa import PWAModel
from solvers.scheduling import plan_transitions, solve_schedule
from solvers.scheduling import transition_cache
from solvers.scheduling.transition_cache import load_table, save_table, table_file


@pytest.fixture(scope="module")
def mimo():
    pipeline = Pipeline("mimo_paper")
    return pipeline.problem, pipeline.model, pipeline.milp_settings


def test_a_table_reads_back_field_for_field(tmp_path, mimo):
    problem, model, settings = mimo
    table = plan_transitions(problem, model, settings)
    path = table_file(tmp_path, problem, model, settings)
    save_table(path, table)
    read = load_table(path)
    assert list(read) == list(table)
    for pair, planned in table.items():
        for field in dataclasses.fields(planned):
            mine, theirs = getattr(planned, field.name), getattr(read[pair], field.name)
            if isinstance(mine, np.ndarray):
                assert theirs.dtype == mine.dtype and np.array_equal(mine, theirs), (pair, field.name)
            else:
                assert theirs == mine, (pair, field.name)


def test_the_second_plan_reads_the_table_and_plans_the_same(tmp_path, mimo):
    problem, model, settings = mimo
    alone = solve_schedule(problem, model, settings)
    first = solve_schedule(problem, model, settings, cache_dir=tmp_path)
    second = solve_schedule(problem, model, settings, cache_dir=tmp_path)
    assert alone.solver.transition_cache is None and first.solver.transition_cache is None
    assert second.solver.transition_cache == str(table_file(tmp_path, problem, model, settings))
    planned = {k: v for k, v in alone.to_dict().items() if k != "solver"}  # every slot, trajectory and figure
    for plan in (first, second):
        assert {k: v for k, v in plan.to_dict().items() if k != "solver"} == planned


def test_the_key_follows_what_plans_the_table(tmp_path, mimo, monkeypatch):
    problem, model, settings = mimo
    path = table_file(tmp_path, problem, model, settings)
    assert table_file(tmp_path, problem, model, dataclasses.replace(settings, time_limit=5.0, verbose=True)) == path
    pricier = dataclasses.replace(problem, products=(dataclasses.replace(problem.products[0],
                                                                         price=problem.products[0].price + 1.0),
                                                     *problem.products[1:]))
    assert table_file(tmp_path, pricier, model, settings) != path  # mu, the pair MILPs' time value, moves
    assert table_file(tmp_path, problem, model, dataclasses.replace(settings, transition_node_limit=21)) != path
    refit = PWAModel.from_dict({**model.to_dict(), "metrics": {"wall_time_s": 1.0}, "provenance": {"fmu": "/else"}})
    assert table_file(tmp_path, problem, refit, settings) == path  # the same model fitted again elsewhere
    nudged = model.to_dict()
    nudged["coefficients"][0][0][0] += 1e-9
    assert table_file(tmp_path, problem, PWAModel.from_dict(nudged), settings) != path
    monkeypatch.setattr(transition_cache, "PLANNING_MODULES", transition_cache.PLANNING_MODULES[:-1])
    assert table_file(tmp_path, problem, model, settings) != path  # other code: planned afresh


def test_an_unreadable_table_is_planned_again_and_replaced(tmp_path, mimo):
    problem, model, settings = mimo
    path = table_file(tmp_path, problem, model, settings)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text('{"pairs": [')  # a half-written file (which save_table's atomic write never leaves)
    assert load_table(path) is None
    plan = solve_schedule(problem, model, settings, cache_dir=tmp_path)
    assert plan.solver.transition_cache is None and len(load_table(path)) == len(plan.solver.transitions)
