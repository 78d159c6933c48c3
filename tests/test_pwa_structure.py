"""The structure probe: which variables the right-hand side is nonlinear in and which interact."""

import numpy as np
import pytest

from solvers.pwa import (probe_structure)


def test_the_probe_finds_which_variables_are_nonlinear_and_which_interact():
    """f0 = z0 z1 + z2 (a product), f1 = z0^2 + 3 z3 (a curve), f2 = 2 z1 - z3 (affine)."""
    f = lambda z: np.column_stack([z[:, 0] * z[:, 1] + z[:, 2], z[:, 0] ** 2 + 3 * z[:, 3], 2 * z[:, 1] - z[:, 3]])
    s = probe_structure(f, [[0, 1], [1, 2], [-1, 1], [0, 5]], points=8)
    assert s.nonlinear == (0, 1) and s.affine == (2, 3)
    assert s.nonlinear_in(0) == (0, 1) and s.interacting(0) == [(0, 1)]
    assert s.nonlinear_in(1) == (0,) and s.interacting(1) == []
    assert s.nonlinear_in(2) == () and s.describe()[2] == "f2: affine"
    np.testing.assert_allclose(s.slope[:, [2, 3]], [[1, 0], [0, 3], [0, -1]], atol=1e-9)
    # z0^2 on [0, 1]: the chord's largest error is f'' L^2 / 8 = 1/4, against the spread 2 * 1 + 3 * 5 = 17 of f1
    assert s.curvature[1, 0] == pytest.approx(0.25 / 17, rel=0.05)
    assert s.evaluations == 8 * (1 + 2 * 4 + 6)


