"""The condensed QP (49): its predictions against the model rolled out, its layout, its terminal weight against
python-control's DARE, the reference's padding, the input a solution gives."""

import numpy as np
import pytest

from small_models import two_piece_tank, two_state_mixer
from solvers.errors import SolverInputError
from solvers.mpc import MPCSettings
from solvers.mpc.qp import CondensedProblem, reference_vector

H = 0.1


def _problem(model, **settings) -> CondensedProblem:
    discrete = model.discretize(H)
    nx = discrete.A.shape[1]
    bounds = model.bounds
    return CondensedProblem(discrete, bounds[:nx], bounds[nx:], np.full(len(bounds) - nx, 0.5), MPCSettings(**settings))


@pytest.mark.parametrize("model", [two_piece_tank(), two_state_mixer()], ids=["tank", "mixer"])
def test_the_prediction_is_the_piece_rolled_out_with_the_held_inputs(model):
    """F v + S w equals x_k+1 = A x_k + B u_k + C + d on the piece, with u_k = u_prev + range w_min(k, Nc-1)."""
    problem = _problem(model, horizon=6, control_horizon=3)
    nx, nu, discrete = problem.nx, problem.nu, problem.model
    rng = np.random.default_rng(0)
    x, u_prev, d = rng.uniform(0.2, 0.8, nx), rng.uniform(0.2, 1.0, nu), rng.normal(0, 0.01, nx)
    w = rng.normal(0, 0.1, problem.Nc * nu)
    piece = int(discrete.locate(x, u_prev))
    prediction = problem.predict(piece, np.concatenate([x, u_prev, discrete.C[piece] + d]), w)
    state = x
    for k in range(problem.N):
        u = u_prev + problem.u_scale * w.reshape(problem.Nc, nu)[min(k, problem.Nc - 1)]
        np.testing.assert_allclose(prediction.u[k], u, atol=1e-12)
        state = discrete.A[piece] @ state + discrete.B[piece] @ u + discrete.C[piece] + d
        np.testing.assert_allclose(prediction.x[k], state, atol=1e-12)


def test_the_layout_bounds_every_stride_th_step_and_the_last():
    """Stride 4 on N = 10: the states of steps 4, 8 and 10 (indices 3, 7, 9) are bounded; Nc - 1 move rows per input."""
    problem = _problem(two_state_mixer(), horizon=10, control_horizon=3, state_constraint_stride=4)
    layout = problem.layout
    assert layout.bounded_rows.tolist() == [6, 7, 14, 15, 18, 19]
    assert layout.n_moves == 6 and layout.n_move_rows == 4 and layout.move_bounded
    lower, upper = layout.move_row_bounds()
    np.testing.assert_allclose(upper, np.tile(0.5 / 2.0, 4))
    np.testing.assert_allclose(lower, -upper)
    assert problem.condense([0] * 10).G.shape == (4 + 2 * 6, 6 + 2)


def test_the_terminal_weight_is_python_control_s_dare_on_the_incremental_system():
    import control

    problem = _problem(two_state_mixer(), horizon=5)
    A, B = problem.model.A[0], problem.model.B[0] * problem.u_scale
    nx, nu = problem.nx, problem.nu
    A_aug = np.block([[A, B], [np.zeros((nu, nx)), np.eye(nu)]])
    B_aug = np.vstack([B, np.eye(nu)])
    Q_aug = np.zeros((nx + nu, nx + nu))
    Q_aug[:nx, :nx], Q_aug[nx:, nx:] = problem.Q, 1e-6 * np.eye(nu)
    X, _, _ = control.dare(A_aug, B_aug, Q_aug, problem.R)
    np.testing.assert_allclose(problem.terminal_weight(0), X[:nx, :nx], rtol=1e-8)
    assert np.array_equal(_problem(two_state_mixer(), terminal="stage").terminal_weight(0), problem.Q)


def test_a_short_reference_is_padded_with_its_last_row_and_a_wrong_width_is_named():
    rows = np.array([[1.0, 2.0], [3.0, 4.0]])
    np.testing.assert_array_equal(reference_vector(rows, 2, 4), [1, 2, 3, 4, 3, 4, 3, 4])
    np.testing.assert_array_equal(reference_vector([5.0, 6.0], 2, 4), [5.0, 6.0])  # one row: a constant reference
    with pytest.raises(SolverInputError, match=r"x_ref: expected rows of 2 values, got shape \(2, 3\)"):
        reference_vector(np.ones((2, 3)), 2, 4)


def test_the_input_of_a_solution_keeps_the_move_and_input_bounds():
    problem = _problem(two_piece_tank())
    np.testing.assert_allclose(problem.input_from([0.9, 0.0], [1.0]), [1.5])  # move 0.9 * 2 clipped to 0.5
    np.testing.assert_allclose(problem.input_from([0.2, 0.0], [1.9]), [2.0])  # input clipped to its bound
    with pytest.raises(SolverInputError, match="du_max: expected positive move bounds"):
        CondensedProblem(two_piece_tank().discretize(H), [[0, 2]], [[0, 2]], [0.0], MPCSettings())
