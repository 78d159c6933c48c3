"""ExplicitMPC's compiled online step: its moves equal the exact QP's on a small model, and the packed state (bias,
last piece) survives a repack and is cleared by a reset."""

import numpy as np

from reference_models import exact_input
from small_models import two_piece_tank
from solvers.mpc import ExplicitMPC, FastMPC, MPCSettings, explicit_step

H = 0.1
SETTINGS = MPCSettings(horizon=3, control_horizon=1, bias_gain=0.0)


def _arguments():
    model = two_piece_tank()
    return model.discretize(H), model.bounds[:1], model.bounds[1:], np.array([0.4])


def test_the_compiled_step_gives_the_exact_qp_s_move_on_both_pieces(tmp_path):
    explicit = ExplicitMPC(*_arguments(), SETTINGS)
    explicit.prepare(cache_dir=tmp_path)
    exact = FastMPC(*_arguments(), MPCSettings(horizon=3, control_horizon=1, bias_gain=0.0, backend="piqp"))
    pieces = set()
    for x, u_prev, target in ((0.3, 0.5, 0.9), (1.6, 1.0, 1.2), (0.9, 0.2, 0.1), (1.2, 1.8, 1.9)):
        u, info = explicit.control(np.array([x]), np.array([u_prev]), np.array([target]))
        pieces.add(info.piece)
        expected = exact_input(exact, np.array([x]), np.array([u_prev]), np.array([target]))
        np.testing.assert_allclose(u, expected, atol=1e-6 * 2.0)
    assert pieces == {0, 1} and explicit.counts.law_solves_in_loop == 0


def test_a_repack_keeps_the_bias_and_a_reset_clears_it(tmp_path):
    """:func:`explicit_step.pack` with the previous arrays carries their bias over (a law added later repacks);
    a reset zeroes it."""
    explicit = ExplicitMPC(*_arguments(), SETTINGS)
    explicit.prepare(cache_dir=tmp_path)
    F, I = explicit_step.pack(explicit)
    explicit_step.set_bias(F, I, np.array([0.03]))
    F, I = explicit_step.pack(explicit, (F, I))
    np.testing.assert_array_equal(explicit_step.bias(F, I), [0.03])
    explicit_step.reset(F, I)
    np.testing.assert_array_equal(explicit_step.bias(F, I), [0.0])


def test_the_pending_bias_is_the_one_the_next_step_uses(tmp_path):
    explicit = ExplicitMPC(*_arguments(), MPCSettings(horizon=3, control_horizon=1, bias_gain=1.0))
    explicit.prepare(cache_dir=tmp_path)
    x, u = np.array([0.5]), np.array([0.5])
    u, _ = explicit.control(x, u, np.array([0.9]))
    measured = explicit.fast.model.step(x, u) + 0.01  # the plant 0.01 above the model's step
    pending = explicit.pending_bias(measured)
    explicit.control(measured, u, np.array([0.9]))
    np.testing.assert_allclose(pending, explicit.bias, atol=1e-12)
    np.testing.assert_allclose(pending, [0.01], atol=1e-9)
