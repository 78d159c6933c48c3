"""The inner loop's controllers as the run, the plant check and track build them: the plant's bounds narrowed to
the PWA model's domain, the estimator's d_hat in place of the controller's own, every explicit law offline."""

import numpy as np
import pytest

from orchestrator import load_scenario
from orchestrator.pipeline.controllers import EXPLICIT_SETTINGS, inner_controller
from orchestrator.pipeline.identification import identify_plant
from orchestrator.pipeline.planning import plant_bounds
from plant_models import open_plant
from solvers.mpc import ExplicitMPC, FastMPC


@pytest.fixture(scope="module")
def siso():
    scenario = load_scenario("siso_paper")
    with open_plant(scenario.plant) as plant:
        return scenario, identify_plant(scenario, plant).model


def test_the_fast_mpc_works_within_the_model_s_domain(siso):
    scenario, model = siso
    controller = inner_controller("fast", scenario, model)
    bounds = plant_bounds(scenario.plant, model)
    assert isinstance(controller, FastMPC) and controller.settings == scenario.control.mpc
    np.testing.assert_array_equal(controller.x_bounds, bounds.x)
    np.testing.assert_array_equal(controller.u_bounds, bounds.u)
    assert np.all(controller.x_bounds[:, 0] >= model.bounds[0, 0]) and np.all(controller.x_bounds[:, 1] <=
                                                                              model.bounds[0, 1])
    assert inner_controller("fast", scenario, model, estimator=True).settings.bias_gain == 0.0


def test_the_explicit_mpc_has_every_law_before_the_loop(siso, tmp_path):
    scenario, model = siso
    controller = inner_controller("explicit", scenario, model, cache_dir=tmp_path)
    assert isinstance(controller, ExplicitMPC) and controller.horizon == EXPLICIT_SETTINGS.horizon
    assert sorted(controller.laws) == list(range(model.n_pieces)) and any((tmp_path / "explicit").iterdir())
