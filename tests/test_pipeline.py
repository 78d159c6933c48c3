"""Pipeline: the chain scenario -> PWA model -> problem -> controllers, each part built once."""

import numpy as np
import pytest

from orchestrator import load_scenario
from orchestrator.errors import UserError
from orchestrator.pipeline import Pipeline
from orchestrator.planning import plant_bounds, scheduling_problem


def test_each_part_is_built_once_from_the_parts_before_it(tmp_path):
    pipeline = Pipeline("mimo_paper", cache_dir=tmp_path / "pwa", gap=0.02)
    model = pipeline.model
    assert pipeline.model is model and pipeline.identify() is model
    assert pipeline.problem is pipeline.problem and pipeline.milp_settings.mip_gap == 0.02
    fast = pipeline.controller("fast")
    assert pipeline.controller("fast") is fast and fast.model.model is model
    x_bounds, u_bounds, _ = plant_bounds(pipeline.scenario.plant, model)  # the one domain-bounds function
    np.testing.assert_array_equal(fast.x_bounds, x_bounds)
    np.testing.assert_array_equal(fast.u_bounds, u_bounds)
    np.testing.assert_array_equal(pipeline.problem.x_min, x_bounds[:, 0])
    reference = scheduling_problem(pipeline.scenario, model)
    np.testing.assert_array_equal(pipeline.problem.u_max, reference.u_max)
    schedule = pipeline.plan()
    assert set(schedule.sequence) == {"A", "B", "C"} and set(pipeline.timings) == {"identification", "first_schedule"}


def test_a_scenario_without_scheduling_has_no_problem(tmp_path):
    path = tmp_path / "track_only.toml"
    text = (load_scenario("siso_paper").path.read_text()).split("[scheduling]")[0]
    path.write_text(text)
    pipeline = Pipeline(path, cache_dir=tmp_path / "pwa")
    with pytest.raises(UserError, match=r"no \[scheduling\] table"):
        _ = pipeline.problem
