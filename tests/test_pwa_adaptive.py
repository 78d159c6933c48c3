"""The structure probe and the adaptive per-cell fit (solvers.pwa.structure, solvers.pwa.adaptive), against
analytic functions and the Van de Vusse equations written out in tests/reference_models.py."""

import numpy as np
import pytest
from scipy.optimize import fsolve

from reference_models import vdv_rhs
from solvers.errors import SolverInputError
from solvers.pwa import (AdaptiveSettings, PWAModel, fit_cells, identify, identify_adaptive, model_steady_state)

NAMES = ("C_a", "C_b", "T_R", "T_K", "F", "Q_dot")
MARGIN = np.array([0.1, 0.02, 1.0, 1.5])


def test_per_cell_fit_recovers_a_piecewise_affine_function_and_holds_its_anchors():
    """A discontinuous PWA function on the same grid is recovered exactly; an anchor is met exactly."""
    bounds = np.array([[0.0, 2.0], [0.0, 1.0]])
    breakpoints = [np.array([0.0, 1.0, 2.0])]
    f = lambda z: np.where(z[:, :1] < 1.0, 3 * z[:, :1] - z[:, 1:] + 1, -z[:, :1] + 2 * z[:, 1:])
    points = np.random.default_rng(0).random((400, 2)) * [2.0, 1.0]
    coefficients = fit_cells(bounds, (0,), breakpoints, points, f(points), ridge=0.0)
    np.testing.assert_allclose(coefficients[:, 0], [[3, -1, 1], [-1, 2, 0]], atol=1e-9)
    g = lambda z: np.sin(3 * z[:, :1]) + z[:, 1:] ** 2
    anchor = np.array([[0.4, 0.7]])
    fitted = fit_cells(bounds, (0,), breakpoints, points, g(points), anchors=anchor, f_anchors=g(anchor))
    model = PWAModel(bounds=bounds, partitioned=(0,), breakpoints=tuple(breakpoints), coefficients=fitted,
                     continuity="none")
    assert model.evaluate(anchor[0])[0] == pytest.approx(g(anchor)[0, 0], abs=1e-10)


def _vdv_products():
    products = []
    for u in ((8.0, -1500.0), (14.0, -1100.0), (22.0, -2000.0)):
        x = fsolve(lambda x, u=u: vdv_rhs([[*x, *u]])[0], [2.1, 1.1, 114.0, 113.0], xtol=1e-12)
        products.append([*x, *u])
    return np.array(products)


@pytest.fixture(scope="module")
def vdv():
    products = _vdv_products()
    lo, hi = products.min(axis=0), products.max(axis=0)
    bounds = np.column_stack([lo - 0.25 * (hi - lo), hi + 0.25 * (hi - lo)])
    model = identify_adaptive(vdv_rhs, bounds, anchors=products, state_tolerance=MARGIN, input_names=NAMES,
                              output_names=[f"der({n})" for n in NAMES[:4]], n_states=4, progress=False)
    return products, bounds, model


def test_adaptive_fit_of_the_van_de_vusse_reactor_splits_what_the_physics_says(vdv):
    products, bounds, model = vdv
    metrics = model.metrics
    assert metrics["split"] == ["C_a", "C_b", "T_R", "F"]          # F x C_a, F x T_R, k(T_R) C_a, C_a^2
    assert [d for d in range(6) if d not in model.partitioned] == [3, 5]  # T_K and Q_dot enter affinely
    assert model.n_pieces <= AdaptiveSettings().piece_budget and metrics["stopped"].startswith("targets reached")
    assert metrics["path_defect_margins"] < 1.0
    # T_K's equation is affine: held to rounding
    assert metrics["rms"][3] < 1e-6


def test_adaptive_model_rests_at_every_product(vdv):
    """The model's steady state at each product's input equals the plant's, solved independently."""
    products, _, model = vdv
    for z in products:
        x, piece = model_steady_state(model, z[:4] + 0.01 * MARGIN, z[4:])
        assert piece is not None
        np.testing.assert_allclose(x, z[:4], atol=1e-6 * np.abs(z[:4]).max())


def test_adaptive_fit_beats_the_separable_grid_on_the_same_cells(vdv):
    """The paper's continuous rectangular grid on the same cells cannot hold the products F x T_R and
    k(T_R) x C_a: its error in der(T_R) is nearly twice the adaptive fit's (6 cells: 8.7 against 4.9 K/h),
    in der(C_a) several times."""
    products, bounds, model = vdv
    separable = identify(vdv_rhs, bounds, list(model.cells_shape), partitioned=model.partitioned, n_states=4,
                         optimize_breakpoints=False, validation_points=2000)
    assert model.metrics["rms"][2] < 0.6 * separable.metrics["rms"][2]
    assert model.metrics["rms"][0] < 0.5 * separable.metrics["rms"][0]


@pytest.mark.parametrize("settings, message", [
    (dict(piece_budget=1), "piece_budget"), (dict(target=0.0), "target"), (dict(probe_step=0.5), "probe_step"),
    (dict(validation_points=True), "validation_points"),
])
@pytest.mark.hostile
def test_bad_settings_are_named(settings, message):
    with pytest.raises(SolverInputError, match=message):
        identify_adaptive(vdv_rhs, [[1, 3]] * 6, anchors=[[2] * 6], n_states=4,
                          settings=AdaptiveSettings(**settings), progress=False)


@pytest.mark.hostile
def test_an_anchor_outside_the_box_is_named():
    with pytest.raises(SolverInputError, match=r"anchors\[1\]"):
        identify_adaptive(vdv_rhs, [[1, 3]] * 6, anchors=[[2] * 6, [2, 2, 2, 2, 9, 2]], n_states=4, progress=False)


def _curved(z):
    """Steady states x1 = u^3, x2 = x1 u: far from the straight line between the products in (x, u)."""
    z = np.atleast_2d(z)
    x1, x2, u = z[:, 0], z[:, 1], z[:, 2]
    return np.column_stack([-(x1 - u ** 3), -(x2 - x1 * u) - 0.5 * (x2 - x1 * u) ** 3])


def test_samples_where_the_plant_rests_between_products_bring_the_path_defect_down():
    """On a plant whose steady states curve between its products, the model's steady states along the input paths
    are more than halved in their distance from the plant's when the fit also samples the plant's steady states
    there (steady_path_points): the straight path in (x, u) passes far from them."""
    anchors = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [8.0, 16.0, 2.0]])
    bounds = np.array([[-1.0, 9.0], [-1.0, 17.0], [-0.2, 2.2]])
    defects = [identify_adaptive(_curved, bounds, anchors=anchors, state_tolerance=np.array([0.05, 0.05]), n_states=2,
                                 settings=AdaptiveSettings(steady_path_points=n, steady_path_retry=0), progress=False)
               .metrics["path_defect_margins"] for n in (0, 9)]
    assert defects[1] < 0.5 * defects[0], defects
    retried = identify_adaptive(_curved, bounds, anchors=anchors, state_tolerance=np.array([0.05, 0.05]), n_states=2,
                                progress=False)  # the default: the paths miss, so it fits again with 9 points
    assert retried.metrics["path_defect_margins"] == pytest.approx(defects[1])
    with pytest.raises(SolverInputError, match="steady_path_points: expected an integer >= 0, got -1"):
        AdaptiveSettings(steady_path_points=-1).check()
