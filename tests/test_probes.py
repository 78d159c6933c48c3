"""orchestrator.pipeline.probes: f of the plant on worker processes gives the plant's own numbers."""

import numpy as np

from orchestrator import load_scenario
from orchestrator.pipeline.probes import PlantDerivatives
from plant_models import open_plant


def test_workers_return_the_plants_own_derivatives():
    scenario = load_scenario("mimo_paper")
    rng = np.random.default_rng(3)
    with open_plant(scenario.plant) as plant:
        lo = np.array([[0.8, 285.0, 500.0, 100.0]])
        z = lo + rng.random((40, 4)) * np.array([1.4, 50.0, 1500.0, 700.0])
        serial = np.reshape(plant.derivatives(z[:, :2], z[:, 2:]), (40, 2))
        with PlantDerivatives(plant, workers=2, parallel_after=0.0) as f:
            first = f(z[:20])            # measured on the plant's own instance
            assert f.pool is None and f.seconds_per_point > 0
            second = f(z[20:])           # every block now projected slow: split between two workers
            assert f.pool is not None
        assert f.pool is None  # stopped at exit
    np.testing.assert_array_equal(np.vstack([first, second]), serial)


def test_one_worker_never_starts_a_pool():
    scenario = load_scenario("siso_paper")
    with open_plant(scenario.plant) as plant, PlantDerivatives(plant, workers=1, parallel_after=0.0) as f:
        f(np.array([[0.5, 100.0], [0.4, 200.0]]))
        f(np.array([[0.5, 100.0], [0.4, 200.0]]))
        assert f.pool is None
