"""Where a plant and its model rest between the products: the plant's steady states on the input paths (against
the closed form of a curved plant), the model's own, and the path defect between them (written out)."""

import numpy as np
import pytest

from solvers.pwa import PWAModel
from solvers.pwa.resting import boxes_around, model_steady_state, path_defect, steady_states_between


def _curved(z, what=""):
    """Steady states x1 = u^3, x2 = x1 u."""
    z = np.atleast_2d(z)
    x1, x2, u = z[:, 0], z[:, 1], z[:, 2]
    return np.column_stack([-(x1 - u ** 3), -(x2 - x1 * u) - 0.5 * (x2 - x1 * u) ** 3])


def test_the_plant_s_steady_states_between_two_products_are_on_its_curve():
    anchors = np.array([[0.0, 0.0, 0.0], [8.0, 16.0, 2.0]])
    bounds = np.array([[-1.0, 9.0], [-1.0, 17.0], [-0.2, 2.2]])
    rests = steady_states_between(bounds, anchors, 2, 5, _curved)
    u = rests[:, 2]
    np.testing.assert_allclose(u, np.linspace(0, 2, 7)[1:-1])
    np.testing.assert_allclose(rests[:, 0], u ** 3, atol=1e-8)
    np.testing.assert_allclose(rests[:, 1], u ** 4, atol=1e-8)
    boxes = boxes_around(bounds, rests, 4, 0, 0.1)
    assert boxes.shape == (20, 3) and np.all(np.abs(boxes - np.repeat(rests, 4, axis=0)) <= 0.1 * np.ptp(bounds, 1))


def test_the_path_defect_is_the_distance_of_the_model_s_rest_from_the_plant_s_in_margins():
    """Model dx/dt = -(x - u) on one piece; the plant rests 0.1 higher (dx/dt = -(x - u - 0.1)): one Newton step
    from the model's rest finds the plant's, 0.1 away, 2 margins of 0.05."""
    model = PWAModel(bounds=np.array([[0.0, 3.0], [0.0, 2.0]]), partitioned=(0,), breakpoints=(np.array([0.0, 3.0]),),
                     coefficients=np.array([[[-1.0, 1.0, 0.0]]]), input_names=("x", "u"), output_names=("der(x)",),
                     n_states=1)
    x, piece = model_steady_state(model, np.array([0.0]), np.array([1.5]))
    assert piece == 0 and x[0] == pytest.approx(1.5)

    def plant(z, what=""):
        return -(z[:, :1] - z[:, 1:] - 0.1)

    anchors = np.array([[0.5, 0.5], [1.5, 1.5]])
    defect = path_defect(model, anchors, 1, lambda step, nearer: np.abs(step[:, 0]) / 0.05, plant)
    assert defect == pytest.approx(2.0)
