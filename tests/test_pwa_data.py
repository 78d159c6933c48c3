"""Trajectory data (solvers.pwa.data): derivative estimates and multi-step prediction, against exact solutions."""

import numpy as np
import pytest

from solvers.errors import SolverInputError
from solvers.pwa import PWAModel
from solvers.pwa.data import Run, derivative_samples, prediction_error


def _linear_run(h=0.01, hold=50):
    """x' = -2 x + u with u stepping 1 -> 3 -> 0, sampled exactly (the zero-order-hold solution)."""
    levels = np.repeat([1.0, 3.0, 0.0], hold)
    x = [0.2]
    for u in levels[:-1]:
        x.append(u / 2 + (x[-1] - u / 2) * np.exp(-2 * h))
    t = h * np.arange(len(levels))
    return Run(name="r", t=t, x=np.array(x)[:, None], u=levels[:, None])


def test_derivative_samples_match_the_equation_and_skip_input_changes():
    run = _linear_run()
    points, derivatives = derivative_samples([run])
    assert len(points) == len(run.t) - 2 - 2  # a stencil across each of the two input changes is dropped
    # the three-point formula errs by h^2 x''' / 3 = 1e-4 * 8 * |x - u / 2| / 3: below 4e-4 here
    np.testing.assert_allclose(derivatives[:, 0], -2 * points[:, 0] + points[:, 1], atol=4e-4)


def test_an_exact_model_predicts_a_run_exactly():
    run = _linear_run()
    model = PWAModel(bounds=np.array([[-1.0, 3.0], [0.0, 3.0]]), partitioned=(0,), breakpoints=(np.array([-1.0, 3.0]),),
                     coefficients=np.array([[[-2.0, 1.0, 0.0]]]), n_states=1, continuity="none")
    error = prediction_error(model, [run], [0.01])
    assert error["worst_margins"] < 1e-8 and error["steps"] == len(run.t)
    biased = PWAModel(bounds=model.bounds, partitioned=(0,), breakpoints=model.breakpoints,
                      coefficients=np.array([[[-2.0, 1.0, 0.02]]]), n_states=1, continuity="none")
    # a constant error of 0.02 in f shifts the steady state by 0.01 = one margin, approached with time
    assert 0.3 < prediction_error(biased, [run], [0.01])["worst_margins"] < 1.0


@pytest.mark.hostile
def test_a_run_with_times_out_of_order_is_refused():
    with pytest.raises(SolverInputError, match="run r: expected at least 3 strictly increasing times"):
        Run(name="r", t=np.array([0.0, 0.2, 0.1]), x=np.zeros((3, 1)), u=np.zeros((3, 1)))
