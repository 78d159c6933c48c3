"""The Python step (backends "piqp" and "qpsolvers"): its moves against quadprog on the same QP, the screening of
the state bounds, the bias it filters from its own prediction error, and a failed QP's fallback."""

import numpy as np
import pytest

from reference_models import exact_input
from small_models import two_state_mixer
from solvers.mpc import FastMPC, MPCSettings

H = 0.1


def _controller(backend="piqp", x_max=4.0, **settings) -> FastMPC:
    model = two_state_mixer()
    bounds = np.array([[0.0, x_max], [0.0, x_max]])
    return FastMPC(model.discretize(H), bounds, model.bounds[2:], np.full(2, 0.3),
                   MPCSettings(backend=backend, horizon=8, control_horizon=3, **settings))


@pytest.mark.parametrize("backend", ["piqp", "qpsolvers"])
def test_the_moves_equal_quadprog_s_on_the_same_qp(backend):
    """At random points (bias off: each step's QP is the one step_qp gives), the applied input is quadprog's."""
    controller = _controller(backend, bias_gain=0.0)
    rng = np.random.default_rng(3)
    for _ in range(5):
        x, u_prev, target = rng.uniform(0.5, 2.0, 2), rng.uniform(0.2, 1.5, 2), rng.uniform(0.5, 2.0, 2)
        expected = exact_input(controller, x, u_prev, target)
        u, info = controller.control(x, u_prev, target)
        assert info.status == "solved" and info.fallback is None
        np.testing.assert_allclose(u, expected, atol=1e-6 * 2.0)


def test_loose_state_bounds_are_screened_and_tight_ones_solve_the_full_qp():
    """Far from the bounds the QP without them is optimal (``full_qp`` False); a target beyond x_max = 1.2 makes
    the predicted states press on the bound, so the full QP is solved and its slack reported."""
    x, u_prev = np.array([1.0, 1.0]), np.array([0.5, 0.5])
    _, loose = _controller().control(x, u_prev, np.array([1.1, 1.1]))
    _, tight = _controller(x_max=1.2).control(x, u_prev, np.array([3.0, 3.0]))
    assert not loose.full_qp and tight.full_qp


def test_the_bias_is_the_last_prediction_error_filtered_by_its_gain():
    """With gain 1 d_hat becomes x_measured - (A x + B u + C) of the last step; with gain 0.5 half of it."""
    for gain in (1.0, 0.5):
        controller = _controller(bias_gain=gain)
        discrete = controller.model
        x, u_prev = np.array([1.0, 1.0]), np.array([0.5, 0.5])
        u, _ = controller.control(x, u_prev, np.array([1.5, 1.5]))
        measured = discrete.A[0] @ x + discrete.B[0] @ u + discrete.C[0] + np.array([0.02, -0.01])
        controller.control(measured, u, np.array([1.5, 1.5]))
        np.testing.assert_allclose(controller.bias, gain * np.array([0.02, -0.01]), atol=1e-12)


def test_a_failed_qp_applies_the_previous_input_within_the_bounds():
    controller = _controller(max_iter=1)
    u, info = controller.control(np.array([1.0, 1.0]), np.array([2.5, 0.5]), np.array([3.0, 0.1]))
    assert info.fallback == "previous input" and info.status != "solved"
    np.testing.assert_allclose(u, [2.0, 0.5])  # u_prev 2.5 clipped to u_max 2
