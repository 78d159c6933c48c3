"""Pipeline: the chain scenario -> PWA model -> problem -> controllers, each part built once."""

import numpy as np
import pytest

from orchestrator import load_scenario
from orchestrator.errors import UserError
from orchestrator.pipeline import Pipeline
from orchestrator.pipeline.planning import plant_bounds, scheduling_problem


def test_each_part_is_built_once_from_the_parts_before_it(tmp_path):
    pipeline = Pipeline("mimo_paper", cache_dir=tmp_path / "pwa", gap=0.02)
    model = pipeline.model
    assert pipeline.model is model and pipeline.identify() is model
    assert pipeline.problem is pipeline.problem and pipeline.milp_settings.mip_gap == 0.02
    fast = pipeline.controller("fast")
    assert pipeline.controller("fast") is fast and fast.model.model is model
    bounds = plant_bounds(pipeline.scenario.plant, model)  # the one domain-bounds function
    x_bounds, u_bounds = bounds.x, bounds.u
    np.testing.assert_array_equal(fast.x_bounds, x_bounds)
    np.testing.assert_array_equal(fast.u_bounds, u_bounds)
    np.testing.assert_array_equal(pipeline.problem.x_min, x_bounds[:, 0])
    reference = scheduling_problem(pipeline.scenario, model)
    np.testing.assert_array_equal(pipeline.problem.u_max, reference.u_max)
    schedule = pipeline.plan()
    assert set(schedule.sequence) == {"A", "B", "C"}
    assert pipeline.timings.identification > 0 and pipeline.timings.first_schedule > 0


def test_a_scenario_without_scheduling_has_no_problem(tmp_path):
    path = tmp_path / "track_only.toml"
    text = (load_scenario("siso_paper").path.read_text()).split("[scheduling]")[0]
    path.write_text(text)
    pipeline = Pipeline(path, cache_dir=tmp_path / "pwa")
    with pytest.raises(UserError, match=r"no \[scheduling\] table"):
        _ = pipeline.problem


def test_a_given_model_is_used_and_runs_reuse_one_controller(tmp_path):
    """A worker's pipeline takes the model it is handed (no identification) and HiGHS's thread override; two runs
    through one pipeline share its controller, which each loop resets (bias, prediction, DAQP's workspaces): the
    same trajectory twice, bit for bit, and the same as run_cycles with a fresh controller."""
    from orchestrator.loops.run import run_cycles
    from orchestrator.pipeline.controllers import inner_controller

    first = Pipeline("mimo_paper", cache_dir=tmp_path / "pwa")
    model = first.model
    pipeline = Pipeline(first.scenario, model=model)
    assert pipeline.model is model and pipeline.identification is None and pipeline.timings.identification is None
    assert Pipeline(first.scenario, model=model, threads=1).milp_settings.threads == 1  # not solved with: one pool
    assert first.milp_settings.threads == first.scenario.scheduling.milp.threads
    nominal = pipeline.plan()
    runs = []
    for _ in range(2):
        with pipeline.open_plant() as plant:
            runs.append(pipeline.run(plant, nominal))
    with pipeline.open_plant() as plant:
        fresh = run_cycles(pipeline.scenario, plant, model, inner_controller("fast", pipeline.scenario, model), nominal,
                           pipeline.problem, pipeline.milp_settings, known_transitions=nominal.transitions)
    for run in runs[1:] + [fresh]:
        np.testing.assert_array_equal(run.x, runs[0].x)
        np.testing.assert_array_equal(run.u, runs[0].u)
    assert runs[0].realized.profit == fresh.realized.profit


def test_identify_reports_the_cache(tmp_path):
    pipeline = Pipeline("siso_paper", cache_dir=tmp_path / "pwa")
    pipeline.identify()
    again = Pipeline("siso_paper", cache_dir=tmp_path / "pwa")
    again.identify()
    assert not pipeline.identification.cached and again.identification.cached
    assert again.identification.cache_file == pipeline.identification.cache_file
    fresh = Pipeline("siso_paper", cache_dir=tmp_path / "pwa", use_cache=False)
    fresh.identify()
    assert not fresh.identification.cached
