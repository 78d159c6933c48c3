"""The quality outputs' map y ~= C_p x + d_p: its slopes are g's derivatives at each product, its value at a
product is g's, the nearest product's piece applies, and a malformed map is refused."""

import numpy as np
import pytest

from solvers.errors import SolverInputError
from solvers.pwa.output_map import OutputMap


def _g(z):
    """A purity-like output of two states (inputs ignored): y = x1 / (x1 + x2)."""
    z = np.atleast_2d(z)
    return (z[:, 0] / (z[:, 0] + z[:, 1]))[:, None]


def test_the_map_is_g_and_its_slope_at_every_product():
    anchors = np.array([[1.0, 3.0, 0.5], [3.0, 1.0, 0.5]])  # (x1, x2, u) of two products
    mapped = OutputMap.at_points(("purity",), _g, anchors, scale=np.array([4.0, 4.0]))
    for p, (x1, x2, _) in enumerate(anchors):
        exact = np.array([x2, -x1]) / (x1 + x2) ** 2
        np.testing.assert_allclose(mapped.C[p, 0], exact, rtol=1e-7)
        np.testing.assert_allclose(mapped.evaluate(anchors[p, :2]), _g(anchors[p])[0], atol=1e-12)
    assert mapped.piece(np.array([1.2, 2.9])) == 0 and mapped.piece(np.array([2.6, 1.3])) == 1
    to_first = anchors[0, :2] + np.array([0.01, -0.01])
    np.testing.assert_allclose(mapped.evaluate(to_first), _g(np.append(to_first, 0.5))[0], atol=1e-4)  # 1st order
    again = OutputMap.from_dict(mapped.to_dict())
    np.testing.assert_array_equal(again.C, mapped.C)


def test_a_malformed_map_is_refused_with_the_shapes():
    with pytest.raises(SolverInputError, match=r"output_map: expected C \(1, 1, 2\)"):
        OutputMap(("y",), np.zeros((1, 2)), np.zeros((1, 1, 3)), np.zeros((1, 1)), np.ones(2))
    with pytest.raises(SolverInputError, match="positive scales"):
        OutputMap(("y",), np.zeros((1, 2)), np.zeros((1, 1, 2)), np.zeros((1, 1)), np.array([1.0, 0.0]))
