"""The MILPs' shared encodings: a slot's PWA dynamics (hull and big-M) give the located piece's step, and the
squares' PWL is the chord of v^2 between its breakpoints."""

import numpy as np
import pytest

from small_models import two_piece_tank
from solvers.scheduling import MILPSettings
from solvers.scheduling.encoding import PiecewiseDynamics, SlotVariables, SquarePWL
from solvers.scheduling.highs import run_highs
from solvers.scheduling.linear import LinearModel

STEPS = (0.1, 0.25, 0.25)


@pytest.mark.parametrize("encoding", ["hull", "bigm"])
def test_the_slot_dynamics_step_on_the_piece_of_each_point(encoding):
    """Inputs fixed, the states the MILP leaves feasible are the PWA model's steps on the grid (crossing x = 1)."""
    model = two_piece_tank()
    discrete = [model.discretize(h) for h in STEPS]
    dynamics = PiecewiseDynamics(model, discrete, model.bounds[:, 0], model.bounds[:, 1], model.bounds[:1, 0],
                                 model.bounds[:1, 1], encoding)
    lm = LinearModel()
    K = len(STEPS)
    slot = SlotVariables(x=lm.variables((K + 1, 1), 0.0, 2.0), u=lm.variables((K, 1), 0.0, 2.0), y4=lm.binaries(K),
                         y5=lm.binaries((1, 2)), theta=int(lm.variables((), 0.0, 1.0)), w=np.empty((K, 0), int),
                         selection=[])
    dynamics.rows(lm, slot)
    u = np.array([2.0, 2.0, 0.0])
    lm.fix(slot.x[0, 0], 0.8)
    for k in range(K):
        lm.fix(slot.u[k, 0], u[k])
    run = run_highs(lm, np.zeros(lm.n_cols), MILPSettings(mip_gap=0.0))
    expected, pieces = [0.8], []
    for k, d in enumerate(discrete):
        pieces.append(int(d.locate(np.array([expected[-1]]), u[k:k + 1])))
        expected.append(float(d.step(np.array([expected[-1]]), u[k:k + 1])[0]))
    assert pieces == [0, 0, 1]  # from x = 0.8 on the first piece into the second
    np.testing.assert_allclose(run.values[slot.x[:, 0]], expected, atol=1e-7)
    start = np.zeros(lm.n_cols)
    dynamics.start(start, slot, np.array(expected)[:, None], u[:, None])  # a start selects the solution's pieces
    binaries = np.concatenate([np.ravel(sel[0]) if encoding == "hull" else np.concatenate(sel)
                               for sel in slot.selection])
    np.testing.assert_allclose(start[binaries], np.round(run.values[binaries]), atol=0)


def test_the_square_s_pwl_is_the_chord_between_breakpoints():
    """v = 0.3 on [0, 1] in 4 segments: the PWL of v^2 is 0.0625 + 0.2 (0.25 - 0.0625) = 0.1 (the chord), and
    fill() gives the solution's segment fill."""
    lm = LinearModel()
    v = lm.variables((), 0.0, 1.0)
    square = SquarePWL.build(lm, [v], [1.0], 0.0, 1.0, 4)
    lm.fix(v, 0.3)
    cost = np.zeros(lm.n_cols)
    cost[square.delta] = -square.slopes  # maximize -(PWL of v^2)
    run = run_highs(lm, cost, MILPSettings(mip_gap=0.0))
    assert square.start ** 2 - run.objective == pytest.approx(0.1)
    filled = run.values.copy()
    square.fill(filled)
    np.testing.assert_allclose(filled[square.delta], run.values[square.delta], atol=1e-9)
    np.testing.assert_allclose(filled[square.delta], [1.0, 0.2, 0.0, 0.0], atol=1e-9)
