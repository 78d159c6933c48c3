"""The errors a user meets: one line, whatever the message held, and the solver errors' kinds."""

import pytest

from orchestrator.errors import UserError, one_line
from solvers.errors import SolverFailure, SolverInputError


def test_a_message_of_several_lines_is_one_line_with_its_kind():
    error = UserError("the FMU said:\n  error 3\n\tat step 7")
    assert one_line(error) == "the FMU said: error 3 at step 7"
    assert one_line(error, "RuntimeError") == "RuntimeError: the FMU said: error 3 at step 7"
    assert one_line(ValueError()) == "ValueError"


def test_solver_errors_are_value_and_runtime_errors_with_the_solver_s_status():
    assert issubclass(SolverInputError, ValueError)
    failure = SolverFailure("HiGHS: infeasible", "Infeasible")
    assert isinstance(failure, RuntimeError) and failure.status == "Infeasible" and str(failure) == "HiGHS: infeasible"
    with pytest.raises(SolverFailure):
        raise failure
