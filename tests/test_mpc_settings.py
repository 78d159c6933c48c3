"""The MPC's settings: every invalid field is refused by name, with what was expected."""

import pytest

from solvers.errors import SolverInputError
from solvers.mpc import MPCSettings


@pytest.mark.parametrize("fields, message", [
    ({"horizon": 0}, "horizon: expected N >= 1"),
    ({"control_horizon": 30}, r"control_horizon: expected 1 <= Nc <= N = 20, got 30"),
    ({"state_weight": (1.0,)}, r"state_weight: expected 2 finite value\(s\)"),
    ({"move_weight": (1.0, 0.0)}, r"move_weight: weights must be positive semidefinite \(R positive definite\)"),
    ({"max_iter": 0}, "max_iter: expected an integer >= 1"),
    ({"state_constraint_stride": 0}, "state_constraint_stride: expected an integer >= 1"),
    ({"terminal": "lqr"}, "terminal: expected one of dare, stage, got 'lqr'"),
    ({"backend": "osqp"}, "backend: expected one of native, piqp, qpsolvers, got 'osqp'"),
    ({"qp_solver": "osqp"}, "qp_solver: expected one of piqp, daqp, got 'osqp'"),
    ({"tolerance": 1.5}, r"tolerance: expected a number in \(0, 1\)"),
    ({"slack_penalty": 0.0}, "slack_penalty: expected a positive number"),
    ({"bias_gain": 2.0}, r"bias_gain: expected a number in \[0, 1\]"),
])
def test_an_invalid_field_is_named(fields, message):
    with pytest.raises(SolverInputError, match=message):
        MPCSettings(**fields).check(2, 2)


def test_the_defaults_pass():
    MPCSettings().check(2, 2)
