"""Points exactly on breakpoints: every location path returns the documented cell (the one above).

The paths: `PWAModel.locate` (vectorized binary search), `PWAModel.locate_point` (the scalar hot
path), `DiscretePWA.locate`, and the compiled MPC step's own locator (seen through
`ControlInfo.piece` with the native backend).  Random points never land on a breakpoint, so
these cases are written out: each inner breakpoint, and the domain's two ends (the lower end in
the first cell, the upper end in the last).
"""

import itertools

import numpy as np
import pytest

from orchestrator import load_scenario
from orchestrator.pipeline.identification import identify_plant
from plant_models import open_plant
from solvers.mpc import FastMPC, MPCSettings
from solvers.pwa import PWAModel


def _expected_cell(model, z) -> int:
    """The documented rule written out: per partitioned axis, the number of inner breakpoints <= z_d."""
    index = 0
    for d, points in zip(model.partitioned, model.breakpoints):
        inner = np.asarray(points)[1:-1]
        interval = int(np.sum(inner <= z[d]))
        index = index * (len(points) - 1) + interval
    return index


def _edge_points(model, rng):
    """Every combination of breakpoints (inner and ends) on the partitioned axes; the rest random."""
    lo, hi = model.bounds[:, 0], model.bounds[:, 1]
    for values in itertools.product(*(list(points) for points in model.breakpoints)):
        z = rng.uniform(lo, hi)
        for d, v in zip(model.partitioned, values):
            z[d] = v
        yield z


def test_a_2d_grid_on_every_breakpoint():
    breakpoints = (np.array([0.0, 0.3, 0.5, 1.0]), np.array([-1.0, -0.2, 0.4, 2.0]))
    model = PWAModel(bounds=np.array([[0.0, 1.0], [-1.0, 2.0], [0.0, 5.0]]), partitioned=(0, 1),
                     breakpoints=breakpoints, coefficients=np.zeros((9, 1, 4)))
    rng = np.random.default_rng(0)
    points = np.array(list(_edge_points(model, rng)))
    expected = [_expected_cell(model, z) for z in points]
    assert model.locate(points).tolist() == expected
    assert [model.locate_point(z)[0] for z in points] == expected
    # the upper end of the domain is in the last cell, still inside
    assert model.locate_point(np.array([1.0, 2.0, 5.0])) == (8, True)
    assert model.locate_point(np.array([0.5, 0.4, 1.0])) == (8, True)  # both on inner breakpoints: cell above


@pytest.mark.parametrize("name", ["siso_paper", "mimo_paper"])
def test_the_paper_models_on_every_breakpoint(name):
    scenario = load_scenario(name)
    spec = scenario.plant
    with open_plant(spec) as plant:
        model = identify_plant(scenario, plant).model
    discrete = model.discretize(scenario.control.sample_time)
    nx = len(spec.state_names)
    x_bounds = np.column_stack([np.maximum(spec.x_min, model.bounds[:nx, 0]),
                                np.minimum(spec.x_max, model.bounds[:nx, 1])])
    u_bounds = np.column_stack([np.maximum(spec.u_min, model.bounds[nx:, 0]),
                                np.minimum(spec.u_max, model.bounds[nx:, 1])])
    native = FastMPC(discrete, x_bounds, u_bounds, spec.du_max, MPCSettings(backend="native"))
    rng = np.random.default_rng(1)
    points = np.array(list(_edge_points(model, rng)))
    expected = [_expected_cell(model, z) for z in points]
    assert len(points) == model.n_cells + 1
    assert model.locate(points).tolist() == expected
    assert [model.locate_point(z)[0] for z in points] == expected
    assert discrete.locate(points[:, :nx], points[:, nx:]).tolist() == expected
    target = spec.products[0].x
    for z, cell in zip(points, expected):
        native.reset()
        _, info = native.control(z[:nx], z[nx:], target)
        assert info.piece == cell, (z, info.piece, cell)
