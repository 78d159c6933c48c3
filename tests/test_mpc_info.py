"""A control step's report: ControlInfo's info vector in the compiled step's layout."""

import numpy as np

from solvers.mpc.info import (INFO_FALLBACK, INFO_FIELDS, INFO_FULL_QP, INFO_ITERATIONS, INFO_OUTSIDE, INFO_PIECE,
                              INFO_QP_FALLBACKS, INFO_SLACK, INFO_SOLVE_TIME, INFO_STATUS, INFO_STEP_TIME, ControlInfo)


def test_the_info_vector_puts_every_field_at_its_index():
    info = ControlInfo(piece=7, status="solved", solve_time_s=1e-5, step_time_s=3e-5, fallback="previous input",
                       outside_domain=True, slack=0.25, iterations=4, full_qp=True, qp_fallbacks=2)
    values = info.values
    assert len(values) == len(INFO_FIELDS)
    expected = {INFO_PIECE: 7, INFO_STATUS: 1, INFO_SOLVE_TIME: 1e-5, INFO_ITERATIONS: 4, INFO_SLACK: 0.25,
                INFO_OUTSIDE: 1, INFO_FALLBACK: 1, INFO_FULL_QP: 1, INFO_STEP_TIME: 3e-5, INFO_QP_FALLBACKS: 2}
    for index, value in expected.items():
        assert values[index] == value, INFO_FIELDS[index]
    assert ControlInfo(piece=0, status="max_iter", solve_time_s=0, step_time_s=0).values[INFO_STATUS] == 0
    assert np.count_nonzero(ControlInfo(piece=0, status="solved", solve_time_s=0, step_time_s=0).values) == 1
