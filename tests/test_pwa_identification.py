"""PWA identification on analytic functions in 1-D, 2-D and 3-D."""

import itertools

import numpy as np
import pytest

from solvers.errors import SolverFailure, SolverInputError
from solvers.pwa import identify


def cubic(z):
    return z[:, 0] ** 3


def test_fig2_cubic_matches_the_paper():
    """Formula 2: 7.431x + 7.495 on [-2, -1.123], 0.757x, 7.431x - 7.459 (OCR; symmetric) on [1.123, 2]."""
    model = identify(cubic, [[-2.0, 2.0]], 3)
    np.testing.assert_allclose(model.breakpoints[0], [-2, -1.123, 1.123, 2], atol=1e-3)
    slopes = model.coefficients[:, 0, 0]
    intercepts = model.coefficients[:, 0, 1]
    np.testing.assert_allclose(slopes, [7.431, 0.757, 7.431], atol=2e-3)
    np.testing.assert_allclose(intercepts, [7.495, 0.0, -7.495], atol=2e-3)
    assert model.metrics["ipopt_status"] == "Solve_Succeeded"


def test_fig2_cubic_matches_an_independent_optimum():
    """Scipy's Nelder-Mead on the exact integral of problem (1) finds the same breakpoint."""
    from scipy.integrate import quad
    from scipy.optimize import minimize

    def error(p):
        r, v = p[0], p[1:]
        return quad(lambda x: (x**3 - np.interp(x, [-2, -r, r, 2], v)) ** 2, -2, 2, points=[-r, r])[0]

    reference = minimize(error, [1.0, -7, -1, 1, 7], method="Nelder-Mead",
                         options=dict(xatol=1e-9, fatol=1e-12, maxiter=20000)).x[0]
    model = identify(cubic, [[-2.0, 2.0]], 3)
    assert abs(model.breakpoints[0][2] - reference) < 1e-3


CASES = {
    "1d": (lambda z: np.exp(z[:, 0]) - np.sin(3 * z[:, 0]), [[0.0, 2.0]], 5),
    "2d": (lambda z: np.exp(z[:, 0]) + z[:, 1] ** 3 - 0.5 * z[:, 0] * z[:, 1], [[0.0, 2.0], [-1.0, 1.0]], 4),
    "3d": (lambda z: np.exp(z[:, 0]) + z[:, 1] ** 3 + np.sin(2 * z[:, 2]), [[0.0, 2.0], [-1.0, 1.0], [0.0, 2.0]], 3),
}


@pytest.fixture(scope="module", params=list(CASES))
def fitted(request):
    f, bounds, cells = CASES[request.param]
    return request.param, f, identify(f, bounds, cells)


def test_continuity_at_every_vertex(fitted):
    _, _, model = fitted
    assert model.continuity_error() < 1e-8
    assert model.metrics["continuity_error"] < 1e-8


def test_continuity_by_brute_force_at_vertices(fitted):
    """Every piece that contains a vertex gives the same value there (independent of continuity_error)."""
    _, _, model = fitted
    for vertex in itertools.product(*model.breakpoints):
        values = []
        for piece in range(model.n_pieces):
            cell = np.unravel_index(piece, model.cells_shape)
            lo = [b[i] for b, i in zip(model.breakpoints, cell)]
            hi = [b[i + 1] for b, i in zip(model.breakpoints, cell)]
            if all(l - 1e-12 <= v <= h + 1e-12 for v, l, h in zip(vertex, lo, hi)):
                W = model.coefficients[piece, 0]
                values.append(W[:-1] @ np.array(vertex) + W[-1])
        assert max(values) - min(values) < 1e-8


def test_optimized_breakpoints_beat_uniform_ones(fitted):
    name, _, model = fitted
    assert model.metrics["optimized_breakpoints_accepted"], name
    assert model.metrics["rms"][0] < model.metrics["uniform"]["rms"][0], name


def _random_points(model, m, seed):
    lo, hi = model.bounds[:, 0], model.bounds[:, 1]
    return lo + np.random.default_rng(seed).random((m, model.n_inputs)) * (hi - lo)


def test_locate_agrees_with_brute_force(fitted):
    _, _, model = fitted
    points = _random_points(model, 500, 1)
    pieces = model.locate(points)
    for point, piece in zip(points, pieces):
        inside = []
        for cell in itertools.product(*(range(n) for n in model.cells_shape)):
            if all(b[i] <= x < b[i + 1] or (i == len(b) - 2 and x == b[-1])
                   for x, b, i in zip(point, model.breakpoints, cell)):
                inside.append(np.ravel_multi_index(cell, model.cells_shape))
        assert inside == [piece]


def test_evaluate_is_the_located_affine_piece(fitted):
    _, f, model = fitted
    points = _random_points(model, 200, 2)
    pieces = model.locate(points)
    expected = np.array([model.coefficients[i, 0, :-1] @ z + model.coefficients[i, 0, -1] for z,
                         i in zip(points, pieces)])
    np.testing.assert_allclose(model.evaluate(points)[:, 0], expected, rtol=1e-12)
    assert np.sqrt(np.mean((model.evaluate(points)[:, 0] - f(points)) ** 2)) < 0.2


def test_unpartitioned_inputs_with_reference_continuity():
    """Paper eqs. 60-65: only the first input is split; the slopes in the others vary by piece."""
    f = lambda z: z[:, 0] * z[:, 1] - 0.5 * z[:, 0] ** 2 + z[:, 2]
    model = identify(f, [[0.0, 2.0], [0.0, 1.0], [-1.0, 1.0]], 3, partitioned=[0], continuity="reference")
    assert model.n_pieces == 3 and model.continuity_error() < 1e-8
    slopes_in_z1 = model.coefficients[:, 0, 1]
    assert np.all(np.diff(slopes_in_z1) > 0.3)  # the product term's slope grows with z0
    full = identify(f, [[0.0, 2.0], [0.0, 1.0], [-1.0, 1.0]], 3, partitioned=[0])
    assert np.ptp(full.coefficients[:, 0, 1]) < 1e-12  # full continuity forces one slope
    assert model.metrics["rms"][0] < full.metrics["rms"][0]


def test_simplicial_partition_captures_a_product_term():
    """cases.md section 5: the rectangular PWA is separable; the simplicial one is not."""
    f = lambda z: z[:, 0] * z[:, 1]
    bounds = [[0.0, 1.0], [0.0, 1.0]]
    rectangular = identify(f, bounds, 4)
    simplicial = identify(f, bounds, 4, partition="simplicial")
    assert simplicial.n_pieces == 2 * rectangular.n_pieces
    assert simplicial.continuity_error() < 1e-8
    assert simplicial.metrics["rms"][0] < 0.2 * rectangular.metrics["rms"][0]
    rng = np.random.default_rng(3)
    points = rng.random((300, 2))
    # a simplicial piece evaluated at its own points is the interpolant: check against brute force
    values = simplicial.evaluate(points)[:, 0]
    for point, value, piece in zip(points, values, simplicial.locate(points)):
        W = simplicial.coefficients[piece, 0]
        assert abs(W[:-1] @ point + W[-1] - value) < 1e-12
        cell, simplex = divmod(piece, 2)
        i, j = np.unravel_index(cell, simplicial.cells_shape)
        local = (point - [simplicial.breakpoints[0][i], simplicial.breakpoints[1][j]]) * 4
        assert (local[0] >= local[1]) == (simplex == 0)


def test_multiple_outputs_share_the_grid():
    f = lambda z: np.column_stack([z[:, 0] ** 3, np.exp(z[:, 0])])
    model = identify(f, [[-2.0, 2.0]], 3, output_names=("cube", "exp"))
    assert model.coefficients.shape == (3, 2, 2) and len(model.metrics["rms"]) == 2


@pytest.mark.parametrize("kwargs, message", [
    (dict(bounds=[[1.0, 1.0]]), r"bounds\[0\]: expected lo < hi"),
    (dict(bounds=[[0.0, 1.0], [2.0, -1.0]], cells=2), r"bounds\[1\]: expected lo < hi"),
    (dict(cells=0), r"cells\[0\]: expected an integer >= 1"),
    (dict(f=lambda z: np.full(len(z), np.nan)), r"f: returned .*\(not finite\) at z = "),
    (dict(f=lambda z: np.where(z[:, 0] > 0.5, np.inf, 0.0)), r"f: returned .*\(not finite\) at z = "),
    (dict(f=lambda z: np.zeros((len(z), 2, 2))), "f: returned shape"),
    (dict(f=lambda z: np.zeros(3)), "f: returned shape"),
    (dict(partitioned=[3]), "partitioned: expected distinct dimensions"),
    (dict(quadrature_pts=3), "unknown setting 'quadrature_pts'"),
    (dict(continuity="half"), "continuity: expected"),
])
@pytest.mark.hostile
def test_bad_input_names_the_argument(kwargs, message):
    arguments = dict(f=cubic, bounds=[[0.0, 1.0]], cells=2)
    arguments.update(kwargs)
    f, bounds, cells = arguments.pop("f"), arguments.pop("bounds"), arguments.pop("cells")
    with pytest.raises(SolverInputError, match=message):
        identify(f, bounds, cells, **arguments)


def test_ipopt_failure_is_reported_with_its_status():
    with pytest.raises(SolverFailure, match="Maximum_Iterations_Exceeded") as info:
        identify(lambda z: np.exp(3 * z[:, 0]), [[0.0, 2.0]], 6, max_iter=1)
    assert info.value.status == "Maximum_Iterations_Exceeded"
